"""How a kernel runs in parallel: the threads of a call take its blocks one run at a time from a shared
board (an int64 array: the next block, by an atomic add), each thread calling the compiled kernel once;
the kernel iterates ``blocks(work)``, which yields the blocks its thread takes, until none is left.

Why this shape (measured on the README's machine, a 2-core KVM guest, docs/kernels.md "Threads"):
- numba's own parallel loops (``parallel=True``, ``prange``) compile for minutes when the loop body calls
  helpers with many arrays (LLVM's SROA pass on the generated gufunc: 2 s with 20 arrays passed, 26 s
  with 30, 220 s with 40 on numba 0.67; the rig's projection passes 33), and numba's default threading
  layer must not be entered from two threads at once, which a threaded caller (a Dask worker) does. Here
  the kernels are plain compiled functions (``nogil=True``), cached like every kernel.
- A thread that waits for the GIL sleeps in the kernel's futex, and waking a sleeping virtual processor
  took 30-45 us: a pool thread handed a call of 1000 points through a Python queue started after the
  caller had finished most of it. So a pool thread, after its work, waits for the next call spinning in
  compiled code without the GIL (``_await_call``, about a millisecond, then it sleeps on a condition);
  it takes the GIL only once the calling thread is inside its own kernel (the GIL is then free), calls
  the kernel once, and the caller waits for it without the GIL too (``_settle``). The calls of a busy
  script then share from two blocks up; one that finds the pool asleep wakes it and does not wait for it.
- Blocks are taken by whichever thread is free (a thread that starts late takes fewer), so the call
  never waits for a fixed share; a block's answer does not depend on which thread computes it, so the
  results are the same for any thread count.

The thread count is numba's (``numba.get_num_threads()``: NUMBA_NUM_THREADS, or
``numba.set_num_threads``), so one setting governs every kernel. One call at a time shares the pool;
a call made while another (from another Python thread) has it runs in its own thread alone."""
import os
import threading
import time

import numba
import numpy as np
from numba import njit

from .jit import fetch_add, load_acquire, spin_pause, store_release

MIN_SHARED_ITEMS = 512      # a call of fewer items (points, or rows) runs in the calling thread alone
RUNS_PER_THREAD = 16        # a call's blocks are taken in runs of about 1 / (threads x this) of them
SETTLE_SLEEP = 1e-4         # s: the calling thread's polls of a long run's end, after a millisecond's spin
SPIN_ROUNDS = 25_000        # a pool thread's wait for the next call before it sleeps (about 1 ms: a PAUSE is ~40 ns here)

# The board's fields (int64; the ones written by different threads on cache lines of their own)
BLOCKS, GRAIN, WANTED = 0, 1, 2     # the call's blocks, the blocks a run, the pool threads wanted
NEXT = 8                            # the first block not yet taken
CALL = 16                           # the number of calls posted so far (the pool's)
ENTERED, LEFT = 24, 32              # pool threads that took part in a call so far, and came back
BOARD_SIZE = 40


@njit(nogil=True)   # not cache=True: numba 0.67 cannot compile a kernel that uses a generator loaded from its cache
def blocks(work):
    """The blocks of a call that this thread takes from the board ``work``, run by run, until none is left
    (a kernel's loop: ``for block in blocks(work)``)."""
    n, grain = work[BLOCKS], work[GRAIN]
    while True:
        b0 = fetch_add(work, NEXT, grain)
        if b0 >= n:
            return
        for block in range(b0, min(n, b0 + grain)):
            yield block


def own_board(n_blocks):
    """A board for a call that one thread runs alone: all its blocks in one run."""
    work = np.zeros(BOARD_SIZE, dtype=np.int64)
    work[BLOCKS], work[GRAIN] = n_blocks, max(1, n_blocks)
    return work


@njit(cache=True, nogil=True)
def _post(board, n_blocks, grain, wanted):
    """The call's fields, then the call's number, released (a pool thread that sees it sees them)."""
    board[BLOCKS], board[GRAIN], board[WANTED] = n_blocks, grain, wanted
    store_release(board, NEXT, 0)
    store_release(board, CALL, load_acquire(board, CALL) + 1)


@njit(cache=True, nogil=True)
def _await_call(board, seen, index, back, rounds):
    """A pool thread's wait (without the GIL) for a call after ``seen`` that wants it (its index below the
    call's WANTED) and has blocks left; first, if ``back``, it counts itself back from the last one.
    Returns (the last call seen, whether this thread takes part in it). Taking part it counts itself in
    before it returns, and returns once the calling thread is in its kernel (it has taken a block): until
    then that thread holds the GIL, which this one is about to take."""
    if back:
        fetch_add(board, LEFT, 1)
    for _ in range(rounds):
        call = load_acquire(board, CALL)
        if call == seen:
            spin_pause()
            continue
        seen = call
        if index < board[WANTED] and load_acquire(board, NEXT) < board[BLOCKS]:
            fetch_add(board, ENTERED, 1)
            for _ in range(rounds):
                if load_acquire(board, NEXT) > 0:
                    break
                spin_pause()
            return seen, True
    return seen, False


@njit(cache=True, nogil=True)
def _settle(board, rounds):
    """Wait (without the GIL) until every pool thread that took part in a call is back; whether they are
    (False after ``rounds`` rounds: ask again)."""
    for _ in range(rounds):
        if load_acquire(board, LEFT) == load_acquire(board, ENTERED):
            return True
        spin_pause()
    return False


def run_length(n_blocks, threads):
    """How many blocks a thread takes at a time from a call of n_blocks shared by this many threads."""
    return max(1, n_blocks // (threads * RUNS_PER_THREAD))


class _Call:
    __slots__ = ("kernel", "args", "errors")

    def __init__(self, kernel, args):
        self.kernel, self.args, self.errors = kernel, args, []


class _Pool:
    """numba's thread count less one threads that help the calls posted on ``board``."""

    def __init__(self, size):
        self.board = np.zeros(BOARD_SIZE, dtype=np.int64)
        self.lock = threading.Lock()            # held by the call that shares the pool
        self.wake = threading.Condition()
        self.sleeping = 0
        self.call = None
        for index in range(size):
            threading.Thread(target=self._serve, args=(index,), daemon=True, name=f"panok-kernel-{index}").start()

    def _serve(self, index):
        board, seen, back = self.board, 0, False
        while True:
            seen, back = _await_call(board, seen, index, back, SPIN_ROUNDS)
            if back:
                call = self.call   # None: the call ended before this thread came (it would find no block)
                try:
                    if call is not None:
                        call.kernel(board, *call.args)
                except BaseException as e:   # raised again in the calling thread
                    call.errors.append(e)
                continue
            with self.wake:
                self.sleeping += 1
                while board[CALL] == seen:
                    self.wake.wait()
                self.sleeping -= 1

    def settle(self):
        """Wait until every pool thread that took part in the call is back: spinning for about a
        millisecond (a block's time, usually), then in short sleeps (a long run's end)."""
        if _settle(self.board, SPIN_ROUNDS):
            return
        while not _settle(self.board, 1):
            time.sleep(SETTLE_SLEEP)

    def run(self, kernel, n_blocks, args, helpers):
        call = _Call(kernel, args)
        try:
            self.settle()   # no pool thread is still in a call before (it would read this one's board)
            self.call = call
            _post(self.board, n_blocks, run_length(n_blocks, helpers + 1), helpers)
            if self.sleeping:
                with self.wake:
                    self.wake.notify_all()
            kernel(self.board, *args)
        finally:
            self.settle()
            self.call = None   # its arrays not kept past the call
        if call.errors:
            raise call.errors[0]


_pool = None
_pool_lock = threading.Lock()


def _shared_pool():
    global _pool
    if _pool is None:
        with _pool_lock:
            if _pool is None:
                _pool = _Pool(max(0, numba.config.NUMBA_NUM_THREADS - 1))
    return _pool


def _forget_pool():
    global _pool, _pool_lock
    _pool, _pool_lock = None, threading.Lock()   # a forked child has none of its parent's threads


os.register_at_fork(after_in_child=_forget_pool)


def run_blocks(kernel, n_items, block, *args, min_items=MIN_SHARED_ITEMS):
    """kernel(work, *args) over the blocks 0 .. ceil(n_items / block) - 1 of a call, the kernel iterating
    ``blocks(work)``; returns when all are done, an exception of any thread raised again. A call of fewer
    than ``min_items`` items (a point, or for maps a row of cells), or made while another call shares the
    pool, runs in the calling thread alone."""
    n_blocks = -(-n_items // block)
    if n_items >= min_items and n_blocks > 1:
        helpers = numba.get_num_threads() - 1
        pool = _shared_pool() if helpers > 0 else None
        if pool is not None and pool.lock.acquire(blocking=False):
            try:
                pool.run(kernel, n_blocks, args, helpers)
            finally:
                pool.lock.release()
            return
    kernel(own_board(n_blocks), *args)
