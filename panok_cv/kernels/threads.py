"""How a kernel runs in parallel: its blocks split into one contiguous run per thread, the runs on a pool
of Python threads, each a call of a compiled function that releases the GIL (``nogil=True``).

Why not numba's own parallel loops (``parallel=True`` and ``prange``): a loop body that calls a helper
with many arrays compiles for minutes (LLVM's SROA pass on the loop's generated gufunc; measured with
numba 0.67: 2 s with 20 arrays passed, 26 s with 30, 220 s with 40; the rig's projection passed 33), and
numba's default threading layer (workqueue) must not be entered from two threads at once, which a
threaded caller (a Dask worker, a user's thread pool) does. Here the compiled functions are plain, their
machine code cached like every kernel's, and any number of threads may call them at once.

Small calls run in the calling thread: handing work to a pool thread costs 45-160 us on the README's
machine (its idle virtual processor woken), more than MIN_PARALLEL_ITEMS items take; kernels that take
less time a point pass a larger ``min_items`` (MIN_PARALLEL_ITEMS_FAST, or the rig's own). Measured in
developer session 19, one thread against two in one process, ratios to cv2.fisheye.projectPoints:
equirect's projection 0.14 against 0.58x at 5000 points, 0.13 against 0.16x at 50 000; the rig's 0.75
against 0.89x at 5000, even at 10 000; kmeans-grid's at 5000 in two measurements 0.88 and 0.81x on one
thread against 0.85 and 1.05x on two, its pose jacobian 1.15 and 1.11x against 0.94 and 1.29x: it keeps
4096. The thread count is numba's (``numba.get_num_threads()``: NUMBA_NUM_THREADS, or
``numba.set_num_threads``), so one setting governs every kernel."""
import itertools
from concurrent.futures import ThreadPoolExecutor

import numba

MIN_PARALLEL_ITEMS = 4096
MIN_PARALLEL_ITEMS_FAST = 65_536   # for kernels of 10-40 ns a point (equirect's, dlt's)
CHUNKS_PER_THREAD = 4
_pool = None


def _executor():
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=numba.config.NUMBA_NUM_THREADS, thread_name_prefix="panok-kernel")
    return _pool


def run_blocks(kernel, n_items, block, *args, min_items=MIN_PARALLEL_ITEMS):
    """kernel(b0, b1, *args) over the blocks 0 .. ceil(n_items / block) - 1 of a call (in the calling
    thread alone for a call of fewer than ``min_items`` items: an item is a point, or for maps a row of
    cells); returns when all are done, the first exception raised again.

    The blocks go in CHUNKS_PER_THREAD runs a thread, taken in turn by whichever thread is free, the
    calling thread among them: a thread that starts late (a core busy elsewhere; on a virtual machine,
    an idle virtual processor woken up) takes fewer runs instead of the call waiting for its half."""
    n_blocks = -(-n_items // block)
    if n_items < min_items:
        kernel(0, n_blocks, *args)
        return
    threads = min(numba.get_num_threads(), n_blocks)
    if threads <= 1:
        kernel(0, n_blocks, *args)
        return
    per_run = -(-n_blocks // (threads * CHUNKS_PER_THREAD))
    n_runs = -(-n_blocks // per_run)
    runs = itertools.count()          # next() on it is atomic (the GIL): each run is taken once

    def work():
        r = next(runs)
        while r < n_runs:
            kernel(r * per_run, min(n_blocks, (r + 1) * per_run), *args)
            r = next(runs)

    pending = [_executor().submit(work) for _ in range(threads - 1)]
    try:
        work()
    finally:
        for f in pending:
            f.result()
