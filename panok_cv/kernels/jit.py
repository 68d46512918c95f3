"""How a kernel's per-point helpers are compiled.

numba counts references to every array it passes to a compiled function: a helper that takes arrays pays
an atomic increment and decrement of each array's count at every call (inlined or not: numba's own
inlining keeps them). Measured with numba 0.67 on the README's machine: a pixel's view direction through
a helper taking six arrays cost 100-120 ns, the same arithmetic 7 ns; and threads sharing the arrays
contend on their counters. A helper that allocates nothing needs no counting: ``helper`` compiles it
without numba's reference counting (NRT); LLVM still inlines it where that pays. The entry points a
model calls (``*_blocks``) keep numba's defaults: they allocate their outputs and scratch."""
from numba import njit


def helper(fn):
    """A per-point helper (no array allocated inside): compiled, cached, without reference counting."""
    return njit(cache=True, error_model="numpy", _nrt=False)(fn)
