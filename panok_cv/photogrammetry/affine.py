"""Affine transforms by linear least squares: 2-D (6 parameters) and 3-D (12 parameters, eq. 8).

    X' = a0 + a1 X + a2 Y + a3 Z,  Y' = b0 + b1 X + b2 Y + b3 Z,  Z' = c0 + c1 X + c2 Y + c3 Z   (eq. 8)
"""
from dataclasses import dataclass

import numpy as np

from ._degeneracy import require_points
from ..errors import DegenerateGeometryError


@dataclass(frozen=True)
class AffineFit:
    """matrix (d, d+1) = [A | t] mapping src to dst; residuals (N, d) = dst - fitted."""
    matrix: np.ndarray
    residuals: np.ndarray

    @property
    def rmse_axis(self):
        """RMS residual per axis (d,)."""
        return np.sqrt(np.mean(self.residuals ** 2, axis=0))

    @property
    def rmse(self):
        """Total RMS: sqrt(mean of squared Euclidean residuals)."""
        return float(np.sqrt(np.mean(np.sum(self.residuals ** 2, axis=1))))


def apply_affine(matrix, p):
    """Apply a (d, d+1) affine matrix to (..., d) points."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.asarray(p, dtype=np.float64) @ m[:, :-1].T + m[:, -1]


def fit_affine(src, dst):
    """Least-squares affine map src (N, d) -> dst (N, d), any d."""
    s = np.asarray(src, dtype=np.float64)
    t = np.asarray(dst, dtype=np.float64)
    d = s.shape[1]
    require_points(s, d + 1, f"{d}-D affine")
    A = np.hstack([s, np.ones((s.shape[0], 1))])
    if np.linalg.matrix_rank(A) < d + 1:
        raise DegenerateGeometryError(f"{d}-D affine: the source points do not span {d} dimensions")
    sol, *_ = np.linalg.lstsq(A, t, rcond=None)
    matrix = np.hstack([sol[:d].T, sol[d:].T])
    return AffineFit(matrix=matrix, residuals=t - apply_affine(matrix, s))


def fit_affine_2d(src, dst):
    """2-D affine (6 parameters): conventional -> non-uniform image coordinates (docs/method.md step 8)."""
    return fit_affine(src, dst)


def fit_affine_3d(src, dst):
    """3-D affine (12 parameters, eq. 8): computed -> reference object coordinates (Table 2)."""
    return fit_affine(src, dst)
