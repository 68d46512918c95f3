"""One-line argument checks that raise :class:`~panok_cv.errors.ShapeError` with expected and actual."""
import math

import numpy as np

from .errors import InputError, ShapeError


def as_points(x, dim, name):
    """``x`` as float64 (N, dim), accepting (N, dim), (N, 1, dim) and (1, N, dim) like OpenCV."""
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":        # floats, signed and unsigned integers (a kind, not issubdtype: 2 us)
        raise ShapeError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim == 3 and a.shape[1] == 1 and a.shape[2] == dim:
        a = a[:, 0, :]
    elif a.ndim == 3 and a.shape[0] == 1 and a.shape[2] == dim:
        a = a[0]
    elif a.ndim == 1 and a.shape[0] == dim:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ShapeError(f"{name}: expected shape (N,{dim}), (N,1,{dim}) or (1,N,{dim}), got {np.shape(x)}")
    return np.ascontiguousarray(a, dtype=np.float64)


def as_vector(x, n, name):
    """``x`` as a float64 vector of length ``n`` (accepts (n,), (n,1), (1,n))."""
    a = np.asarray(x, dtype=np.float64).reshape(-1) if x is not None else None
    if a is None or a.shape != (n,):
        raise ShapeError(f"{name}: expected {n} numbers, got shape {None if x is None else np.shape(x)}")
    values = a.tolist()
    if not all(map(math.isfinite, values)):   # a few numbers: in Python, a fraction of numpy's call cost
        raise InputError(f"{name}: expected finite numbers, got {values}")
    return a


def as_image_size(size, name="image_size"):
    """(width, height) as two positive ints."""
    try:
        w, h = (int(v) for v in size)
        ok = w > 0 and h > 0 and all(float(v) == int(v) for v in size)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"{name}: expected (width, height) as two positive integers, got {size!r}")
    return w, h


def as_matrix(x, shape, name):
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise ShapeError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: expected finite numbers")
    return a
