"""The ``equirect`` projection, per point, compiled (numba): room point -> head frame (the pose) ->
longitude, latitude -> pixel (docs/conventions.md, "The equirectangular panorama"). NaN for a point at
the head centre, as geometry.pano.pano_from_sphere. Below PARALLEL_FROM points one thread does it all
(starting the thread pool costs about 50 us, as much as 1000 points take)."""
import math

import numpy as np
from numba import njit, prange

from .elementary import atan2

BLOCK = 1024
PARALLEL_FROM = 2048


@njit(cache=True, error_model="numpy", inline="always")
def _project_range(p, R, t, W, H, q, start, stop):
    for i in range(start, stop):
        x0, x1, x2 = p[i, 0], p[i, 1], p[i, 2]
        x = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2 + t[0]
        y = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2 + t[1]
        z = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2 + t[2]
        if x == 0.0 and y == 0.0 and z == 0.0:
            q[i, 0] = np.nan
            q[i, 1] = np.nan
            continue
        q[i, 0] = W * (atan2(x, z) / (2.0 * math.pi) + 0.5) - 0.5
        q[i, 1] = H * (atan2(y, math.hypot(x, z)) / math.pi + 0.5) - 0.5


@njit(cache=True, error_model="numpy")
def _serial(p, R, t, W, H):
    q = np.empty((p.shape[0], 2))
    _project_range(p, R, t, W, H, q, 0, p.shape[0])
    return q


@njit(cache=True, error_model="numpy", parallel=True)
def _parallel(p, R, t, W, H):
    n = p.shape[0]
    q = np.empty((n, 2))
    for block in prange((n + BLOCK - 1) // BLOCK):
        _project_range(p, R, t, W, H, q, block * BLOCK, min(n, (block + 1) * BLOCK))
    return q


def project_world(p, R, t, W, H):
    """(N, 2) pixels of room points p (N, 3, float64, C order) for the pose p_head = R p + t, panorama W x H."""
    return (_parallel if len(p) >= PARALLEL_FROM else _serial)(p, R, t, W, H)
