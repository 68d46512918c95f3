"""The kernels' threads (kernels/threads.py): every block done exactly once, the answers independent of
the thread count, and calls from several Python threads at once (a Dask worker's, a user's pool) safe;
and their caches on disk (kernels/jit.py) dropped when a kernel source changed."""
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import cv2
import numba
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.heads import factory_file
from panok_cv.kernels import maps as map_kernel
from panok_cv.kernels.threads import CHUNKS_PER_THREAD, MIN_PARALLEL_ITEMS, run_blocks


@pytest.fixture(scope="module")
def rig():
    return pk.import_head(factory_file("ladybug5p"), (1024, 512))


def _room_points(n, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 40.0, (n, 1))


def test_every_block_is_done_once_and_a_failing_run_raises_in_the_caller():
    seen, lock = [], threading.Lock()

    def kernel(b0, b1, out):
        with lock:
            seen.append((b0, b1, threading.get_ident()))
        out[b0:b1] += 1

    for n in (1, 255, 256, 4095, MIN_PARALLEL_ITEMS, 100_003):
        seen.clear()
        out = np.zeros(-(-n // 256), int)
        run_blocks(kernel, n, 256, out)
        assert np.all(out == 1), n
        if n < MIN_PARALLEL_ITEMS:
            assert len(seen) == 1 and seen[0][2] == threading.get_ident()     # small calls stay in the caller
        else:   # contiguous runs, at most CHUNKS_PER_THREAD a thread, each taken by whichever thread is free
            runs = sorted(seen)
            assert runs[0][0] == 0 and runs[-1][1] == len(out) and all(a[1] == b[0] for a, b in zip(runs, runs[1:]))
            assert 1 < len(runs) <= CHUNKS_PER_THREAD * min(numba.get_num_threads(), len(out))

    def failing(b0, b1):
        if b1 == -(-100_000 // 256):
            raise ValueError("the last run fails")

    with pytest.raises(ValueError, match="last run"):
        run_blocks(failing, 100_000, 256)


def test_a_thread_that_starts_late_leaves_its_runs_to_the_others():
    """A pool thread held up in its first run (a core busy elsewhere): the calling thread takes every
    other run instead of waiting for a fixed share."""
    if numba.get_num_threads() < 2:
        pytest.skip("one kernel thread")
    caller, done, lock = threading.get_ident(), [], threading.Lock()
    released = threading.Event()
    n_runs = CHUNKS_PER_THREAD * numba.get_num_threads()

    def kernel(b0, b1):
        if threading.get_ident() != caller:
            assert released.wait(timeout=30)
        with lock:
            done.append((b0, threading.get_ident()))
            if sum(t == caller for _, t in done) >= n_runs - (numba.get_num_threads() - 1):
                released.set()

    run_blocks(kernel, n_runs * MIN_PARALLEL_ITEMS, MIN_PARALLEL_ITEMS)   # one block a run
    assert len(done) == n_runs
    assert sum(t == caller for _, t in done) >= n_runs - (numba.get_num_threads() - 1)


def test_rig_answers_do_not_depend_on_the_thread_count(rig):
    p = _room_points(30_000, 1)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = rig.project_world(p), rig.unproject_head(rig.project_world(p)[::7])
    finally:
        numba.set_num_threads(threads)
    many = rig.project_world(p), rig.unproject_head(rig.project_world(p)[::7])
    assert np.array_equal(one[0], many[0])
    for a, b in zip(one[1], many[1]):
        assert np.array_equal(a, b)


def test_maps_do_not_depend_on_the_thread_count(rig):
    """initUndistortRectifyMap's cells are shared out like points: the same maps to the bit from one
    thread and from all (a corrected panorama and a turned perspective view)."""
    K = np.array([[300.0, 0, 319.5], [0, 300.0, 239.5], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.1, 0.4, -0.05]))[0]
    calls = [(None, None, (1024, 512)), (R, K, (640, 480))]
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = [rig.initUndistortRectifyMap(r, k, size, cv2.CV_32FC1, depth=5.0) for r, k, size in calls]
    finally:
        numba.set_num_threads(threads)
    many = [rig.initUndistortRectifyMap(r, k, size, cv2.CV_32FC1, depth=5.0) for r, k, size in calls]
    for a, b in zip(one, many):
        assert np.array_equal(a[0], b[0], equal_nan=True) and np.array_equal(a[1], b[1], equal_nan=True)


def test_a_map_cells_cap_does_not_depend_on_the_cells_computed_before_it():
    """cell_caps reuses a cap's angle along a row of an equirectangular view: the angle must be the row's
    own, not that of the first cell a run of cells met (the cells taken in another order: the same caps)."""
    w, h = 2048, 1024
    X, Y = np.arange(0, w + 1, 8), np.arange(0, h + 1, 8)
    cy, cx = np.divmod(np.arange((len(Y) - 1) * (len(X) - 1)), len(X) - 1)
    R = cv2.Rodrigues(np.array([0.2, -0.3, 0.1]))[0]
    caps = map_kernel.cell_caps(X, Y, cx, cy, True, np.eye(3), R, float(w), float(h))
    order = np.random.default_rng(1).permutation(len(cx))
    shuffled = np.empty_like(caps)
    shuffled[order] = map_kernel.cell_caps(X, Y, cx[order], cy[order], True, np.eye(3), R, float(w), float(h))
    assert np.array_equal(caps, shuffled)


@pytest.mark.parametrize("model_name", ["ladybug-rig", "kmeans-grid", "equirect"])
def test_calls_from_several_python_threads_at_once_give_the_serial_answers(rig, model_name):
    if model_name == "ladybug-rig":
        model = rig
    else:
        room = pk.datasets.ladybug2_room()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", pk.PanokWarning)
            model, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=model_name)
    batches = [_room_points(n, seed) for seed, n in enumerate((6000, 20_000, 9000, 30_000, 5000, 12_000))]
    serial = [model.project_world(p) for p in batches]
    with ThreadPoolExecutor(4) as pool:
        for _ in range(3):
            concurrent = list(pool.map(model.project_world, batches))
            for a, b in zip(serial, concurrent):
                assert np.array_equal(a, b, equal_nan=True)


def test_kernel_caches_are_dropped_when_any_kernel_source_changes(tmp_path):
    """numba checks a kernel's cache against its own file only; jit.drop_stale_caches drops the folder's
    caches when any source changed (a helper inlined from another file), and keeps them otherwise."""
    import os
    from panok_cv.kernels import jit
    sources, cache = tmp_path / "kernels", tmp_path / "kernels" / "__pycache__"
    sources.mkdir()
    for name in ("rig.py", "elementary.py"):
        (sources / name).write_text("x = 1\n")
    cache.mkdir()

    def cached(name):
        for ext in (".nbi", ".nbc"):
            (cache / (name + ext)).write_bytes(b"code")

    cached("rig.project-1.py312")
    (cache / "rig.cpython-312.pyc").write_bytes(b"pyc")
    assert jit.drop_stale_caches(sources, cache)                      # no stamp yet: dropped
    assert sorted(p.name for p in cache.iterdir()) == ["panok-kernel-sources.sha1", "rig.cpython-312.pyc"]
    cached("rig.project-1.py312")
    assert not jit.drop_stale_caches(sources, cache)                  # nothing changed: kept
    assert (cache / "rig.project-1.py312.nbc").exists()
    (sources / "elementary.py").write_text("x = 22\n")                # a helper's file alone
    assert jit.drop_stale_caches(sources, cache)
    assert not (cache / "rig.project-1.py312.nbc").exists() and (cache / "rig.cpython-312.pyc").exists()
    cached("rig.project-1.py312")
    st = (sources / "rig.py").stat()
    os.utime(sources / "rig.py", ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))   # touched: same size
    assert jit.drop_stale_caches(sources, cache) and not (cache / "rig.project-1.py312.nbi").exists()
    assert not jit.drop_stale_caches(sources, cache)
    assert jit.kernels_cache_folder() is not None                     # this numba says where its caches are
