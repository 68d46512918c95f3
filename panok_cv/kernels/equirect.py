"""The ``equirect`` projection, per point, compiled (numba): room point -> head frame (the pose) ->
longitude, latitude -> pixel (docs/conventions.md, "The equirectangular panorama"), and its jacobian
(the pose's six columns: the model has no intrinsics), and the pixels' unit bearings (kernels.pano). NaN
for a point at the head centre, as geometry.pano.pano_from_sphere, and for one that is not projectable
(kernels.pose.projectable); a NaN jacobian on the polar axis, as geometry.pano.pano_from_head."""
import math

import numpy as np

from . import pano
from .jit import kernel
from .pose import chain_pose, projectable
from .threads import MIN_PARALLEL_ITEMS_FAST, run_blocks

BLOCK = 1024


@kernel(nogil=True)
def _project_blocks(b0, b1, p, R, t, W, H, q):
    """Block by block, stage by stage: the head-frame points, then each angle in a loop of its own over the
    block (those loops vectorise), then the pixels."""
    x, y, z = np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK)
    centre = np.empty(BLOCK, np.bool_)
    for b in range(b0, b1):
        lo = b * BLOCK
        m = min(p.shape[0] - lo, BLOCK)
        for j in range(m):
            x0, x1, x2 = p[lo + j, 0], p[lo + j, 1], p[lo + j, 2]
            x[j] = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2 + t[0]
            y[j] = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2 + t[1]
            z[j] = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2 + t[2]
            centre[j] = (x[j] == 0.0 and y[j] == 0.0 and z[j] == 0.0) or not projectable(x[j], y[j], z[j])
        for j in range(m):   # the latitude (into y), then the longitude (into x)
            y[j] = pano.pixel_v(x[j], y[j], z[j], H)
        for j in range(m):
            x[j] = pano.pixel_u(x[j], z[j], W)
        for j in range(m):
            q[lo + j, 0] = np.nan if centre[j] else x[j]
            q[lo + j, 1] = np.nan if centre[j] else y[j]


def project_world(p, R, t, W, H):
    """(N, 2) pixels of room points p (N, 3, float64, C order) for the pose p_head = R p + t, panorama W x H."""
    q = np.empty((p.shape[0], 2))
    run_blocks(_project_blocks, p.shape[0], BLOCK, p, R, t, float(W), float(H), q, min_items=MIN_PARALLEL_ITEMS_FAST)
    return q


@kernel(nogil=True)
def _pose_jacobian_blocks(b0, b1, p, R, t, dR, W, H, J):
    """dq/d[rvec, tvec] per point: dq/dp_head (geometry.pano.pano_from_head's), chained through the pose."""
    ku0, kv0 = W / (2.0 * math.pi), H / math.pi
    for i in range(b0 * BLOCK, min(p.shape[0], b1 * BLOCK)):
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        x = R[0, 0] * p0 + R[0, 1] * p1 + R[0, 2] * p2 + t[0]
        y = R[1, 0] * p0 + R[1, 1] * p1 + R[1, 2] * p2 + t[1]
        z = R[2, 0] * p0 + R[2, 1] * p1 + R[2, 2] * p2 + t[2]
        rho2 = x * x + z * z
        if rho2 == 0.0 or not projectable(x, y, z):
            for a in range(2):
                for k in range(6):
                    J[i, a, k] = np.nan
            continue
        rho = math.sqrt(rho2)
        ku, kv = ku0 / rho2, kv0 / (rho * (rho2 + y * y))
        chain_pose(J, i, ku * z, 0.0, -ku * x, -kv * x * y, kv * rho2, -kv * z * y, dR, p0, p1, p2)


def pose_jacobian(p, R, t, dR, W, H):
    """(q (N, 2), dq/d[rvec, tvec] (N, 2, 6)) of room points p (N, 3, float64, C order) for the pose
    p_head = R p + t (dR (3, 3, 3): dR/dr_k in [:, :, k]), panorama W x H."""
    J = np.empty((p.shape[0], 2, 6))
    run_blocks(_pose_jacobian_blocks, p.shape[0], BLOCK, p, R, t, np.ascontiguousarray(dR), float(W), float(H), J,
               min_items=MIN_PARALLEL_ITEMS_FAST)
    return project_world(p, R, t, W, H), J


@kernel(nogil=True)
def _unproject_blocks(b0, b1, q, W, H, o, d):
    for i in range(b0 * BLOCK, min(q.shape[0], b1 * BLOCK)):
        d[i, 0], d[i, 1], d[i, 2] = pano.direction(q[i, 0], q[i, 1], W, H)
        origin = 0.0 if d[i, 1] == d[i, 1] else np.nan     # a pixel pano.direction does not take: NaN
        o[i, 0], o[i, 1], o[i, 2] = origin, origin, origin


def unproject(q, W, H):
    """(origins (N, 3): the head centre, unit head-frame bearings (N, 3)) of panorama pixels q (N, 2,
    float64, C order) of a W x H panorama (geometry.pano.sphere_from_pano's); NaN rows for pixels not
    finite or beyond sincos's range."""
    o, d = np.empty((q.shape[0], 3)), np.empty((q.shape[0], 3))
    run_blocks(_unproject_blocks, q.shape[0], BLOCK, q, float(W), float(H), o, d, min_items=MIN_PARALLEL_ITEMS_FAST)
    return o, d
