import numpy as np

from ..errors import DegenerateGeometryError


def require_points(p, minimum, what):
    if p.shape[0] < minimum:
        raise DegenerateGeometryError(f"{what}: needs at least {minimum} points, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise DegenerateGeometryError(f"{what}: points must be finite")


def require_not_coplanar(p_world, what, why="DLT is undefined for a planar point set: use points on at least two planes",
                         rtol=1e-9):
    """Refuse points that lie on one plane (or line): their centred SVD has a vanishing singular value."""
    c = p_world - p_world.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0 or s[-1] <= rtol * s[0]:
        raise DegenerateGeometryError(
            f"{what}: all {len(p_world)} are coplanar (singular values {s[0]:.3g}, {s[1]:.3g}, {s[-1]:.3g}); {why}")
