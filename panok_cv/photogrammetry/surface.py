"""SVD principal frame (eq. 4, Table 1) and the hyperbolic-paraboloid projection surface (eq. 5)."""
from dataclasses import dataclass

import numpy as np

from ._degeneracy import require_points


@dataclass(frozen=True)
class PrincipalFrame:
    """A = U S V^T of the centred points (eq. 4). axes: rows are the right singular vectors (V^T)."""
    centroid: np.ndarray
    singular_values: np.ndarray
    axes: np.ndarray
    n_points: int

    def to_frame(self, p):
        """(..., 3) points -> coordinates in the principal frame."""
        return (np.asarray(p, dtype=np.float64) - self.centroid) @ self.axes.T

    def from_frame(self, c):
        return np.asarray(c, dtype=np.float64) @ self.axes + self.centroid

    def normalised(self, p):
        """Principal coordinates divided by the RMS spread along each axis, s_i / sqrt(N) (whitened)."""
        spread = self.singular_values / np.sqrt(self.n_points)
        return self.to_frame(p) / np.where(spread > 0, spread, 1.0)


def principal_frame(p):
    """SVD of the centred (N, 3) points: A = U S V^T (eq. 4). Axes are ordered by singular value, right-handed."""
    a = np.asarray(p, dtype=np.float64)
    require_points(a, 3, "SVD principal frame")
    c = a.mean(axis=0)
    _, s, vt = np.linalg.svd(a - c, full_matrices=False)
    if np.linalg.det(vt) < 0:
        vt[2] *= -1
    return PrincipalFrame(centroid=c, singular_values=s, axes=vt, n_points=a.shape[0])


@dataclass(frozen=True)
class ParaboloidFit:
    """z / c = x^2 / a^2 - y^2 / b^2 (eq. 5); residuals along z, (N,)."""
    a: float
    b: float
    c: float
    residuals: np.ndarray

    @property
    def rmse(self):
        return float(np.sqrt(np.mean(self.residuals ** 2)))

    def z(self, x, y):
        return self.c * (np.asarray(x) ** 2 / self.a ** 2 - np.asarray(y) ** 2 / self.b ** 2)


def fit_hyperbolic_paraboloid(p, c=None):
    """Fit z / c = x^2 / a^2 - y^2 / b^2 (eq. 5) to (N, 3) points given in the surface's frame.

    a, b, c are not separately determined by the surface (only c/a^2 and c/b^2 are). With ``c`` given,
    alpha = c/a^2 and beta = c/b^2 come from linear least squares. With ``c=None`` the homogeneous
    system alpha' x^2 - beta' y^2 - gamma' z = 0 is solved by SVD (unit-norm (alpha', beta', gamma'),
    gamma' > 0), and a = alpha'^-1/2, b = beta'^-1/2, c = 1/gamma': the normalisation
    a^-4 + b^-4 + c^-2 = 1. Where a coefficient has the other sign than eq. 5 assumes (the surface is
    then not a hyperbolic paraboloid in this frame) that axis comes back NaN.
    """
    q = np.asarray(p, dtype=np.float64)
    require_points(q, 3, "hyperbolic paraboloid")
    x2, y2, z = q[:, 0] ** 2, q[:, 1] ** 2, q[:, 2]
    if c is None:
        A = np.stack([x2, -y2, -z], axis=1)
        alpha, beta, gamma = np.linalg.svd(A)[2][-1]
        if gamma < 0:
            alpha, beta, gamma = -alpha, -beta, -gamma
        c = 1.0 / gamma
        ca, cb = alpha * c, beta * c
    else:
        (ca, cb), *_ = np.linalg.lstsq(np.stack([x2, -y2], axis=1), z, rcond=None)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = float(np.sqrt(c / ca)) if c / ca > 0 else float("nan")
        b = float(np.sqrt(c / cb)) if c / cb > 0 else float("nan")
    res = z - (ca * x2 - cb * y2)
    return ParaboloidFit(a=a, b=b, c=float(c), residuals=res)
