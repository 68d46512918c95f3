"""The ``dlt`` projection, per point, compiled (numba): room point -> head frame (the pose) -> the
perspective pixel (fx x + skew y + cx, fy y + cy), x = X / Z, y = Y / Z (models/dlt.py; a point behind
the principal plane projects through its mirror point, one on it to infinity, as the numpy path), and
its jacobian: the pose's six columns, and with them the intrinsics' (fx, fy, skew, cx, cy); and the
pixels' unit rays K^-1 (u, v, 1) / |K^-1 (u, v, 1)|."""
import math

import numpy as np

from .jit import kernel
from .pose import MAX_COORDINATE, chain_pose, projectable
from .threads import MIN_PARALLEL_ITEMS_FAST, run_blocks

BLOCK = 1024


@kernel(nogil=True)
def _project_blocks(b0, b1, p, R, t, fx, fy, skew, cx, cy, q):
    for i in range(b0 * BLOCK, min(p.shape[0], b1 * BLOCK)):
        x0, x1, x2 = p[i, 0], p[i, 1], p[i, 2]
        X = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2 + t[0]
        Y = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2 + t[1]
        Z = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2 + t[2]
        x, y = (X / Z, Y / Z) if projectable(X, Y, Z) else (np.nan, np.nan)
        q[i, 0] = fx * x + skew * y + cx
        q[i, 1] = fy * y + cy


def project_world(p, R, t, intrinsics):
    """(N, 2) pixels of room points p (N, 3, float64, C order) for the pose p_head = R p + t and the
    intrinsics (fx, fy, skew, cx, cy: floats, the model's order; K = [[fx, skew, cx], [0, fy, cy], [0, 0,
    1]])."""
    q = np.empty((p.shape[0], 2))
    run_blocks(_project_blocks, p.shape[0], BLOCK, p, R, t, *intrinsics, q, min_items=MIN_PARALLEL_ITEMS_FAST)
    return q


@kernel(nogil=True)
def _jacobian_blocks(b0, b1, p, R, t, dR, fx, fy, skew, cx, cy, full, q, J):
    for i in range(b0 * BLOCK, min(p.shape[0], b1 * BLOCK)):
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        X = R[0, 0] * p0 + R[0, 1] * p1 + R[0, 2] * p2 + t[0]
        Y = R[1, 0] * p0 + R[1, 1] * p1 + R[1, 2] * p2 + t[1]
        Z = R[2, 0] * p0 + R[2, 1] * p1 + R[2, 2] * p2 + t[2]
        # one: 1 for a projectable point, else NaN (so that its whole rows are NaN, the constant columns too)
        x, y, iz, one = (X / Z, Y / Z, 1.0 / Z, 1.0) if projectable(X, Y, Z) else (np.nan, np.nan, np.nan, np.nan)
        zero = 0.0 * one
        q[i, 0] = fx * x + skew * y + cx
        q[i, 1] = fy * y + cy
        chain_pose(J, i, fx * iz, skew * iz, -(fx * x + skew * y) * iz, zero, fy * iz, -fy * y * iz, dR, p0, p1, p2)
        if full:
            J[i, 0, 6], J[i, 0, 7], J[i, 0, 8], J[i, 0, 9], J[i, 0, 10] = x, zero, y, one, zero
            J[i, 1, 6], J[i, 1, 7], J[i, 1, 8], J[i, 1, 9], J[i, 1, 10] = zero, y, zero, zero, one


def jacobian(p, R, t, dR, intrinsics, full):
    """(q (N, 2), J (N, 2, 6) or, full, (N, 2, 11)): the pixels of room points p (N, 3, float64, C order)
    for the pose p_head = R p + t and the intrinsics (fx, fy, skew, cx, cy: project_world's), with
    dq/d[rvec, tvec] (dR (3, 3, 3): dR/dr_k in [:, :, k]) and, full, dq/d[fx, fy, skew, cx, cy] after it."""
    q = np.empty((p.shape[0], 2))
    J = np.empty((p.shape[0], 2, 11 if full else 6))
    run_blocks(_jacobian_blocks, p.shape[0], BLOCK, p, R, t, np.ascontiguousarray(dR), *intrinsics, bool(full), q, J,
               min_items=MIN_PARALLEL_ITEMS_FAST)
    return q, J


@kernel(nogil=True)
def _unproject_blocks(b0, b1, q, fx, fy, skew, cx, cy, o, d):
    for i in range(b0 * BLOCK, min(q.shape[0], b1 * BLOCK)):
        # K^-1 (u, v, 1) of the upper triangular K: the projection's two lines solved, y first
        d1 = (q[i, 1] - cy) / fy
        d0, d2 = (q[i, 0] - cx - skew * d1) / fx, 1.0
        a = max(abs(d0), abs(d1), abs(d2))
        s = 1.0 / a if a > MAX_COORDINATE else 1.0          # a pixel that far: its squares would overflow
        d0, d1, d2 = d0 * s, d1 * s, d2 * s
        n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        d[i, 0], d[i, 1], d[i, 2] = d0 / n, d1 / n, d2 / n
        origin = 0.0 if n == n and n < np.inf else np.nan    # a pixel not finite: NaN
        o[i, 0], o[i, 1], o[i, 2] = origin, origin, origin


def unproject(q, intrinsics):
    """(origins (N, 3): the camera centre, unit head-frame rays (N, 3)) of pixels q (N, 2, float64, C
    order) through the intrinsics (fx, fy, skew, cx, cy: project_world's); NaN rows for pixels not finite."""
    o, d = np.empty((q.shape[0], 3)), np.empty((q.shape[0], 3))
    run_blocks(_unproject_blocks, q.shape[0], BLOCK, q, *intrinsics, o, d, min_items=MIN_PARALLEL_ITEMS_FAST)
    return o, d
