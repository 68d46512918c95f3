"""The kernels' threads (kernels/threads.py): every block done exactly once, the answers independent of
the thread count, and calls from several Python threads at once (a Dask worker's, a user's pool) safe;
and their caches on disk (kernels/jit.py) dropped when a kernel source changed."""
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import cv2
import numba
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.heads import factory_file
from panok_cv.kernels import maps as map_kernel
from panok_cv.kernels.threads import MIN_SHARED_ITEMS, blocks, run_blocks, run_length


@pytest.fixture(scope="module")
def rig():
    return pk.import_head(factory_file("ladybug5p"), (1024, 512))


def _room_points(n, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 40.0, (n, 1))


def test_every_block_is_done_once_and_a_failing_block_raises_in_the_caller():
    seen, lock = [], threading.Lock()

    def kernel(work, out):
        for block in blocks(work):
            with lock:
                seen.append((block, threading.get_ident()))
            out[block] += 1

    for n in (1, 255, 256, MIN_SHARED_ITEMS - 1, MIN_SHARED_ITEMS, 4095, 100_003):
        seen.clear()
        out = np.zeros(-(-n // 256), int)
        run_blocks(kernel, n, 256, out)
        assert np.all(out == 1), n
        if n < MIN_SHARED_ITEMS:
            assert {t for _, t in seen} == {threading.get_ident()}     # small calls stay in the caller

    def failing(work):
        for block in blocks(work):
            if block == 7:
                raise ValueError("block 7 fails")

    for _ in range(20):   # whichever thread takes block 7
        with pytest.raises(ValueError, match="block 7"):
            run_blocks(failing, 100_000, 256)
    out = np.zeros(400, int)
    run_blocks(kernel, 400 * 256, 256, out)   # and the pool still works
    assert np.all(out == 1)


def test_pool_threads_help_a_call_also_after_they_slept():
    """A pool thread takes blocks of a call while the calling thread is held up in its first block, both
    while the pool still waits for calls (spinning) and after it has gone to sleep (the call wakes it)."""
    if numba.get_num_threads() < 2:
        pytest.skip("one kernel thread")
    caller = threading.get_ident()
    for pause in (0.0, 0.2):   # after 0.2 s the pool threads sleep
        time.sleep(pause)
        helped, done = threading.Event(), []

        def kernel(work):
            for block in blocks(work):
                if threading.get_ident() != caller:
                    helped.set()
                elif not done:
                    helped.wait(timeout=30)
                done.append(block)

        run_blocks(kernel, 64 * MIN_SHARED_ITEMS, MIN_SHARED_ITEMS)
        assert sorted(done) == list(range(64)) and helped.is_set(), pause


def test_a_thread_that_starts_late_leaves_its_blocks_to_the_others():
    """A pool thread held up in its first block (a core busy elsewhere): the calling thread takes every
    other block instead of waiting for a fixed share."""
    if numba.get_num_threads() < 2:
        pytest.skip("one kernel thread")
    caller, done, lock = threading.get_ident(), [], threading.Lock()
    released = threading.Event()
    n_blocks = 64
    held = (numba.get_num_threads() - 1) * run_length(n_blocks, numba.get_num_threads())   # the first runs of the others

    def kernel(work):
        for block in blocks(work):
            if threading.get_ident() != caller:
                assert released.wait(timeout=30)
            with lock:
                done.append((block, threading.get_ident()))
                if sum(t == caller for _, t in done) >= n_blocks - held:
                    released.set()

    run_blocks(kernel, n_blocks * MIN_SHARED_ITEMS, MIN_SHARED_ITEMS)
    assert sorted(b for b, _ in done) == list(range(n_blocks))
    assert sum(t == caller for _, t in done) >= n_blocks - held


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
    for _ in range(2):
        many = [rig.initUndistortRectifyMap(r, k, size, cv2.CV_32FC1, depth=5.0) for r, k, size in calls]
        for a, b in zip(one, many):
            assert np.array_equal(a[0], b[0], equal_nan=True) and np.array_equal(a[1], b[1], equal_nan=True)


def test_a_map_cells_cap_does_not_depend_on_the_cells_its_thread_did_before():
    """cell_caps reuses a cap's angle along a row of an equirectangular view: the angle must be the row's
    own, not the first cell's a thread met (the cells taken in another order give the same caps)."""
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
