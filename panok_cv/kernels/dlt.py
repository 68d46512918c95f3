"""The ``dlt`` projection, per point, compiled (numba): room point -> head frame (the pose) -> the
perspective pixel (fx x + skew y + cx, fy y + cy), x = X / Z, y = Y / Z (models/dlt.py; a point behind
the principal plane projects through its mirror point, one on it to infinity, as the numpy path)."""
import numpy as np
from numba import njit

from .threads import run_blocks

BLOCK = 1024


@njit(cache=True, error_model="numpy", nogil=True)
def _project_blocks(b0, b1, p, R, t, fx, fy, skew, cx, cy, q):
    for i in range(b0 * BLOCK, min(p.shape[0], b1 * BLOCK)):
        x0, x1, x2 = p[i, 0], p[i, 1], p[i, 2]
        X = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2 + t[0]
        Y = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2 + t[1]
        Z = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2 + t[2]
        x, y = X / Z, Y / Z
        q[i, 0] = fx * x + skew * y + cx
        q[i, 1] = fy * y + cy


def project_world(p, R, t, K):
    """(N, 2) pixels of room points p (N, 3, float64, C order) for the pose p_head = R p + t and the
    intrinsics K (3, 3, upper triangular)."""
    q = np.empty((p.shape[0], 2))
    run_blocks(_project_blocks, p.shape[0], BLOCK, p, R, t, float(K[0, 0]), float(K[1, 1]), float(K[0, 1]),
               float(K[0, 2]), float(K[1, 2]), q)
    return q
