"""The head-frame point of a room point, per point, compiled (numba): which points a kernel projects
(``projectable``), and the pose's columns of a projection's jacobian: a model's kernel computes dq/dp_head
(2 x 3) and ``chain_pose`` chains it through p_head = R p + t (rotation.chain_pose, per point)."""
from .jit import kernel

# m: a head-frame point with a coordinate beyond this, or not finite, projects to NaN in every model (its
# pixel and jacobian rows; docs/conventions.md, "Points a model cannot project"): the squares of its norm,
# which every model's formulas take, would overflow (1e150^2 = 1e300 < 1.8e308)
MAX_COORDINATE = 1e150


@kernel(inline="always")
def projectable(x0, x1, x2):
    """Whether the head-frame point x has finite coordinates within MAX_COORDINATE (NaN compares false;
    no branch: the kernels' loops stay vectorised)."""
    return (abs(x0) < MAX_COORDINATE) & (abs(x1) < MAX_COORDINATE) & (abs(x2) < MAX_COORDINATE)


@kernel(inline="always")
def chain_pose(J, i, a00, a01, a02, a10, a11, a12, dR, p0, p1, p2):
    """J[i, :, 0:6] = dq/d[rvec, tvec] from dq/dp_head = [[a00, a01, a02], [a10, a11, a12]] at the room point
    p: the tvec columns are dq/dp_head, rvec column k is dq/dp_head (dR_k p), dR[:, :, k] = dR/dr_k."""
    for k in range(3):
        v0 = dR[0, 0, k] * p0 + dR[0, 1, k] * p1 + dR[0, 2, k] * p2
        v1 = dR[1, 0, k] * p0 + dR[1, 1, k] * p1 + dR[1, 2, k] * p2
        v2 = dR[2, 0, k] * p0 + dR[2, 1, k] * p1 + dR[2, 2, k] * p2
        J[i, 0, k] = a00 * v0 + a01 * v1 + a02 * v2
        J[i, 1, k] = a10 * v0 + a11 * v1 + a12 * v2
    J[i, 0, 3], J[i, 0, 4], J[i, 0, 5] = a00, a01, a02
    J[i, 1, 3], J[i, 1, 4], J[i, 1, 5] = a10, a11, a12
