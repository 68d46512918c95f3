"""11-parameter Direct Linear Transformation with IOP and EOP (docs/method.md step 9; paper Tables 3-6).

    x = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    y = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

The linear solution is Hartley-normalised (points centred, scaled to mean distance sqrt(3) in 3-D and
sqrt(2) in 2-D); the optional refinement minimises the image residuals (Levenberg-Marquardt). The
parameter covariance is sigma0^2 (J^T J)^-1 with sigma0^2 = |r|^2 / (2N - 11), J the jacobian of the
image coordinates with respect to L at the solution.
"""
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from ._degeneracy import require_not_coplanar, require_points


@dataclass(frozen=True)
class DLTResult:
    """A DLT fit. Shapes: L (11,), residuals (N, 2) observed - computed, covariance (11, 11)."""
    L: np.ndarray
    residuals: np.ndarray
    covariance: np.ndarray
    sigma0: float

    @property
    def parameter_rmse(self):
        """1-sigma of L1..L11 from the least-squares covariance (paper Table 4)."""
        return np.sqrt(np.diag(self.covariance))

    @property
    def rmse(self):
        """RMS of the residuals per axis, (2,)."""
        return np.sqrt(np.mean(self.residuals ** 2, axis=0))

    @property
    def rms(self):
        """RMS Euclidean residual."""
        return float(np.sqrt(np.mean(np.sum(self.residuals ** 2, axis=1))))


def _normalising_transform(p):
    """Similarity T (d+1, d+1) that centres p (N, d) and scales its mean distance to sqrt(d)."""
    d = p.shape[1]
    c = p.mean(axis=0)
    s = np.sqrt(d) / np.mean(np.linalg.norm(p - c, axis=1))
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def projection_matrix_from_dlt(L):
    """L (11,) -> the 3x4 projection matrix [L1..L4; L5..L8; L9 L10 L11 1]."""
    return np.append(np.asarray(L, dtype=np.float64), 1.0).reshape(3, 4)


def dlt_from_projection_matrix(P):
    """3x4 P -> L (11,), scaled so that P[2, 3] = 1 (undefined if P[2, 3] = 0)."""
    P = np.asarray(P, dtype=np.float64)
    return (P / P[2, 3]).reshape(-1)[:11]


def dlt_project(L, p_world):
    """Image coordinates (N, 2) of (N, 3) points under DLT parameters L (11,)."""
    P = projection_matrix_from_dlt(L)
    h = np.asarray(p_world, dtype=np.float64) @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3]


def dlt_jacobian(L, p_world):
    """d(x, y)/dL (N, 2, 11) of :func:`dlt_project`."""
    p = np.asarray(p_world, dtype=np.float64)
    xy = dlt_project(L, p)
    n = p.shape[0]
    den = p @ np.asarray(L[8:11]) + 1.0
    ph = np.hstack([p, np.ones((n, 1))]) / den[:, None]
    J = np.zeros((n, 2, 11))
    J[:, 0, 0:4] = ph
    J[:, 1, 4:8] = ph
    J[:, 0, 8:11] = -xy[:, 0:1] * ph[:, :3]
    J[:, 1, 8:11] = -xy[:, 1:2] * ph[:, :3]
    return J


def _linear_dlt(p_world, xy):
    T3 = _normalising_transform(p_world)
    T2 = _normalising_transform(xy)
    X = p_world @ T3[:3, :3].T + T3[:3, 3]
    x = xy @ T2[:2, :2].T + T2[:2, 2]
    n = X.shape[0]
    Xh = np.hstack([X, np.ones((n, 1))])
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -x[:, 0:1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -x[:, 1:2] * Xh
    Pn = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 4)
    P = np.linalg.solve(T2, Pn @ T3)
    if abs(P[2, 3]) < 1e-12 * np.abs(P).max():
        raise np.linalg.LinAlgError("P[2,3] = 0: the 11-parameter form cannot represent this camera")
    return dlt_from_projection_matrix(P)


def dlt_solve(p_world, xy, refine=True):
    """Fit L1..L11 to (N, 3) object points and (N, 2) image coordinates.

    Raises DegenerateGeometryError for fewer than 6 points or coplanar points (DLT is undefined there).
    """
    p = np.asarray(p_world, dtype=np.float64)
    x = np.asarray(xy, dtype=np.float64)
    require_points(p, 6, "DLT")
    require_not_coplanar(p, "DLT")
    L = _linear_dlt(p, x)
    if refine:
        def residual(Lv):
            return (dlt_project(Lv, p) - x).ravel()

        def jac(Lv):
            return dlt_jacobian(Lv, p).reshape(-1, 11)

        L = scipy.optimize.least_squares(residual, L, jac=jac, method="lm", xtol=1e-15, ftol=1e-15,
                                         gtol=1e-15, max_nfev=200).x
    r = x - dlt_project(L, p)
    J = dlt_jacobian(L, p).reshape(-1, 11)
    dof = max(2 * p.shape[0] - 11, 1)
    sigma0 = float(np.sqrt(np.sum(r ** 2) / dof))
    cov = sigma0 ** 2 * np.linalg.pinv(J.T @ J)
    return DLTResult(L=L, residuals=r, covariance=cov, sigma0=sigma0)


def dlt_iop(L):
    """Interior orientation from L (paper Table 5).

        L = -1 / sqrt(L9^2 + L10^2 + L11^2),  x0 = L^2 (L1 L9 + L2 L10 + L3 L11),
        y0 = L^2 (L5 L9 + L6 L10 + L7 L11),   cx = sqrt(L^2 (L1^2 + L2^2 + L3^2) - x0^2), cy likewise
    cx, cy are the principal distances (scales) along x and y, in the units of the image coordinates.
    """
    L = np.asarray(L, dtype=np.float64)
    l9 = L[8:11]
    scale = -1.0 / np.linalg.norm(l9)
    x0 = scale ** 2 * np.dot(L[0:3], l9)
    y0 = scale ** 2 * np.dot(L[4:7], l9)
    cx = np.sqrt(max(scale ** 2 * np.dot(L[0:3], L[0:3]) - x0 ** 2, 0.0))
    cy = np.sqrt(max(scale ** 2 * np.dot(L[4:7], L[4:7]) - y0 ** 2, 0.0))
    return {"L": scale, "x0": x0, "y0": y0, "cx": cx, "cy": cy}


def dlt_decompose(L):
    """L -> (K, R, C): P ~ K [R | -R C], K upper triangular with K[2, 2] = 1 and K[0, 0] > 0, det R = +1.

    Of the two signs of P, the one that puts the majority of space in front is ambiguous; this picks the
    sign that puts the world origin in front (t_z > 0).
    """
    P = projection_matrix_from_dlt(L)
    M = P[:, :3]
    C = -np.linalg.solve(M, P[:, 3])
    K0, R0 = scipy.linalg.rq(M)
    # M = (K0 D)(D R0) for D = diag(d1, d2, d3): need det D = det R0 and K[0,0] > 0; d3 picks the sign of P
    for d3 in (1.0, -1.0):
        d1 = np.sign(K0[0, 0]) * np.sign(K0[2, 2]) * d3
        d2 = np.sign(np.linalg.det(R0)) / (d1 * d3)
        D = np.diag([d1, d2, d3])
        K, R = K0 @ D, D @ R0
        if (R @ -C)[2] > 0:
            break
    return K / K[2, 2], R, C


def matrix_from_opk(omega, phi, kappa):
    """Rotation M = M_kappa M_phi M_omega (object -> image, Wolf's omega-phi-kappa)."""
    co, so, cp, sp, ck, sk = np.cos(omega), np.sin(omega), np.cos(phi), np.sin(phi), np.cos(kappa), np.sin(kappa)
    Mo = np.array([[1, 0, 0], [0, co, so], [0, -so, co]])
    Mp = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])
    Mk = np.array([[ck, sk, 0], [-sk, ck, 0], [0, 0, 1]])
    return Mk @ Mp @ Mo


def opk_from_matrix(M):
    """Inverse of :func:`matrix_from_opk`: phi = asin(m31), omega = atan2(-m32, m33), kappa = atan2(-m21, m11)."""
    phi = np.arcsin(np.clip(M[2, 0], -1.0, 1.0))
    omega = np.arctan2(-M[2, 1], M[2, 2])
    kappa = np.arctan2(-M[1, 0], M[0, 0])
    return omega, phi, kappa


def dlt_eop(L):
    """Exterior orientation from L (paper Table 6): projection centre and omega, phi, kappa (radians).

    The centre solves [L1 L2 L3; L5 L6 L7; L9 L10 L11] [X0 Y0 Z0]^T = -[L4 L8 1]^T; the rotation is the
    R of :func:`dlt_decompose` written as omega-phi-kappa (:func:`matrix_from_opk`).
    """
    K, R, C = dlt_decompose(L)
    omega, phi, kappa = opk_from_matrix(R)
    return {"X0": C[0], "Y0": C[1], "Z0": C[2], "omega": omega, "phi": phi, "kappa": kappa, "R": R}
