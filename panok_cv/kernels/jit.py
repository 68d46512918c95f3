"""How the kernels are compiled: every one with the same options (``kernel``), its per-point helpers
without reference counting (``helper``).

``kernel``'s options (docs/kernels.md, "Compile options"): cached on disk, numpy's error model, and
multiplies and adds contracted into fused instructions (FMA).

numba counts references to every array it passes to a compiled function: a helper that takes arrays pays
an atomic increment and decrement of each array's count at every call (inlined or not: numba's own
inlining keeps them). Measured with numba 0.67 on the README's machine: a pixel's view direction through
a helper taking six arrays cost 100-120 ns, the same arithmetic 7 ns; and threads sharing the arrays
contend on their counters. A helper that allocates nothing needs no counting: ``helper`` compiles it
without numba's reference counting (NRT); LLVM still inlines it where that pays. The entry points a
model calls (``*_blocks``) keep numba's defaults: they allocate their outputs and scratch.

``prefetch`` asks the processor for an array element's cache line ahead of its use (LLVM's prefetch
intrinsic; numba has none): a loop that gathers from a table at random (kmeans-grid's cells) waits for
one miss after another, while a loop of prefetches over the same rows first has them all in flight."""
import hashlib
import os
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

# float64s added to every row of a block's scratch array: with rows of 256 (2 KiB) every other row has the
# same address modulo 4 KiB, which is what the processor compares a load with earlier stores by (the
# rig's jacobian gathering loop, 26 stores a point into rows, ran 3x slower: 60 against 20 us for 1024
# points; other kernels' loops store to fewer rows and did not measurably change either way)
ROW_PAD = 8


OPTIONS = dict(cache=True, error_model="numpy", fastmath={"contract"})


def kernel(**options):
    """numba.njit with the kernels' OPTIONS and these (nogil=True for the entry points threads run,
    inline="always" for the small formulas)."""
    return njit(**OPTIONS, **options)


def helper(fn):
    """A per-point helper (no array allocated inside): a kernel without reference counting."""
    return kernel(_nrt=False)(fn)


@kernel()
def scratch(rows, columns):
    """A block's scratch: rows x columns float64 (one column a point), each row ROW_PAD longer."""
    return np.empty((rows, columns + ROW_PAD))


@intrinsic
def prefetch(typingctx, array, index):
    """Prefetch the cache line of array[index] (index an integer for a 1-D array, a tuple of integers
    otherwise; for reading, kept in every cache level). No effect on results; an address outside the array
    is not an error (the processor drops it)."""
    if not isinstance(array, types.Array):
        return None
    scalar = isinstance(index, types.Integer)
    if not (scalar and array.ndim == 1 or isinstance(index, types.UniTuple) and len(index) == array.ndim and
            isinstance(index.dtype, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        ary_type, index_type = signature.args
        ary = context.make_array(ary_type)(context, builder, args[0])
        indices = [args[1]] if scalar else cgutils.unpack_tuple(builder, args[1], ary_type.ndim)
        indices = [context.cast(builder, v, index_type if scalar else index_type.dtype, types.intp) for v in indices]
        ptr = cgutils.get_item_pointer(context, builder, ary_type, ary, indices, wraparound=False)
        byte = ir.IntType(8).as_pointer()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(
            ir.VoidType(), [byte, ir.IntType(32), ir.IntType(32), ir.IntType(32)]), "llvm.prefetch.p0")
        i32 = lambda v: ir.Constant(ir.IntType(32), v)
        builder.call(fn, [builder.bitcast(ptr, byte), i32(0), i32(3), i32(1)])   # read, high locality, data
        return context.get_dummy_value()
    return types.void(array, index), codegen


@intrinsic
def float_from_bits(typingctx, bits):
    """The float64 whose IEEE-754 bits are the int64 bits (a reinterpretation, no conversion: the
    compiler's bitcast, which vectorises; elementary.exp builds its 2^k with it)."""
    if not isinstance(bits, types.Integer) or bits.bitwidth != 64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(bits), codegen


def drop_stale_caches(sources, cache):
    """Delete the numba caches (``*.nbi``, ``*.nbc``) in the folder ``cache`` unless the kernels' sources
    (the ``*.py`` files in the folder ``sources``) are as they were when the stamp file beside them was
    written; then write it. Why: numba keys a kernel's cached machine code on its own source file's time
    and size alone, not on the helpers it inlines from the other files (elementary.py's sincos in the
    rig's kernels): after one of those changes alone (a ``git pull`` into the README's editable install),
    a kernel would load code compiled from the old helper. Returns whether it deleted. A cache folder
    that cannot be written is left alone (numba writes none there either)."""
    sources, cache = Path(sources), Path(cache)
    files = sorted(sources.glob("*.py"))
    stamp = hashlib.sha1(repr([(f.name, f.stat().st_mtime_ns, f.stat().st_size) for f in files]).encode()).hexdigest()
    mark = cache / "panok-kernel-sources.sha1"
    try:
        if mark.read_text() == stamp:
            return False
    except OSError:
        pass
    try:
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        cache.mkdir(parents=True, exist_ok=True)
        part = mark.with_name(f"{mark.name}.{os.getpid()}")   # whole or not at all (several processes at once)
        part.write_text(stamp)
        os.replace(part, mark)
    except OSError:
        return False
    return True


def kernels_cache_folder():
    """Where numba keeps this folder's kernels' caches (next to them, or under NUMBA_CACHE_DIR), or None
    if this numba does not say."""
    try:
        return Path(scratch._cache._cache_path)
    except AttributeError:
        return None
