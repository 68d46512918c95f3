"""The kernels' threads (kernels/threads.py): every block done exactly once, the answers independent of
the thread count, and calls from several Python threads at once (a Dask worker's, a user's pool) safe."""
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.heads import factory_file
from panok_cv.kernels.threads import run_blocks, MIN_PARALLEL_ITEMS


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
        else:
            assert len(seen) == min(numba.get_num_threads(), len(out))

    def failing(b0, b1):
        if b1 == -(-100_000 // 256):
            raise ValueError("the last run fails")

    with pytest.raises(ValueError, match="last run"):
        run_blocks(failing, 100_000, 256)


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
