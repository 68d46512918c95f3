"""How a kernel's per-point helpers are compiled.

numba counts references to every array it passes to a compiled function: a helper that takes arrays pays
an atomic increment and decrement of each array's count at every call (inlined or not: numba's own
inlining keeps them). Measured with numba 0.67 on the README's machine: a pixel's view direction through
a helper taking six arrays cost 100-120 ns, the same arithmetic 7 ns; and threads sharing the arrays
contend on their counters. A helper that allocates nothing needs no counting: ``helper`` compiles it
without numba's reference counting (NRT); LLVM still inlines it where that pays. The entry points a
model calls (``*_blocks``) keep numba's defaults: they allocate their outputs and scratch."""
import numpy as np
from numba import njit

# float64s added to every row of a block's scratch array: with rows of 256 (2 KiB) every other row has the
# same address modulo 4 KiB, which is what the processor compares a load with earlier stores by (the
# rig's jacobian gathering loop, 26 stores a point into rows, ran 3x slower: 60 against 20 us for 1024
# points; other kernels' loops store to fewer rows and did not measurably change either way)
ROW_PAD = 8


def helper(fn):
    """A per-point helper (no array allocated inside): compiled, cached, without reference counting."""
    return njit(cache=True, error_model="numpy", _nrt=False)(fn)


@njit(cache=True)
def scratch(rows, columns):
    """A block's scratch: rows x columns float64 (one column a point), each row ROW_PAD longer."""
    return np.empty((rows, columns + ROW_PAD))
