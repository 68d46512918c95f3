"""The ``equirect`` projection, per point, compiled (numba): room point -> head frame (the pose) ->
longitude, latitude -> pixel (docs/conventions.md, "The equirectangular panorama"). NaN for a point at
the head centre, as geometry.pano.pano_from_sphere."""
import math

import numpy as np
from numba import njit

from .elementary import atan2
from .threads import run_blocks

BLOCK = 1024


@njit(cache=True, error_model="numpy", nogil=True)
def _project_blocks(b0, b1, p, R, t, W, H, q):
    for i in range(b0 * BLOCK, min(p.shape[0], b1 * BLOCK)):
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


def project_world(p, R, t, W, H):
    """(N, 2) pixels of room points p (N, 3, float64, C order) for the pose p_head = R p + t, panorama W x H."""
    q = np.empty((p.shape[0], 2))
    run_blocks(_project_blocks, p.shape[0], BLOCK, p, R, t, float(W), float(H), q)
    return q
