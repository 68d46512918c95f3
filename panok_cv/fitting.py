"""Least-squares refinement shared by the models: pose + intrinsics, priors, a robust option.

Residuals are pixels (du wrapped across the seam); prior terms (theta - theta0) / sigma keep weakly
observed parameters near their nominal values. The jacobian comes from the models' analytic ones.
"""
import fnmatch
import functools
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.linalg
import scipy.optimize

from .errors import CalibrationError, DegenerateGeometryError, InputError
from .geometry import pano


OUTLIER_SIGMAS = 5.0  # a robust fit names points whose residual exceeds this many (Euclidean) noise sigmas
LM_ABOVE_PARAMS = 150  # least_squares' trf takes an SVD of the jacobian a step (30 ms at ~400 parameters)


@dataclass
class _Solution:
    x: np.ndarray
    cost: float
    nfev: int
    status: int


def levenberg_marquardt(fun, jac, x0, max_nfev=200, tol=1e-12, prior=None):
    """Unbounded least squares min |fun(x)|^2 / 2 by Levenberg-Marquardt on the normal equations
    (J^T J + lam diag(J^T J)) dx = -J^T r, a Cholesky a step (of an m x m matrix when J has fewer rows
    than columns: _few_rows_solver): for many parameters this is what scipy's trf costs an SVD for.
    Stops when a step changes the cost or x by less than tol (relative), or after max_nfev evaluations.
    status: 1 converged, 0 out of evaluations.
    prior (columns, weights): fun's last len(columns) residuals are weights * x[columns] less their
    means, and jac gives only the rows before them (their part of J^T J is diagonal: it is added as
    such, not multiplied out)."""
    x = np.asarray(x0, dtype=np.float64).copy()
    r = fun(x)
    cost = 0.5 * float(r @ r)
    lam, nfev = 1e-3, 1
    cols, weights = prior if prior is not None else (np.zeros(0, np.intp), np.zeros(0))
    m = len(r) - len(cols)
    prior_diag = np.zeros(len(x))
    prior_diag[cols] = weights ** 2
    while nfev < max_nfev:
        J = jac(x)
        g = J.T @ r[:m]
        g[cols] += weights * r[m:]
        squares = np.einsum("ij,ij->j", J, J)            # J^T J's diagonal
        solve = _few_rows_solver(J, prior_diag, squares) if m < len(x) else _normal_solver(J, prior_diag)
        diag = squares + prior_diag
        d = np.maximum(diag, 1e-12 * max(1.0, float(np.max(diag))))
        while nfev < max_nfev:
            step = solve(lam * d, -g)
            if step is None:
                lam *= 10.0
                continue
            x_new = x + step
            r_new = fun(x_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                done = (cost - cost_new) <= tol * max(cost, 1e-300) or \
                    np.linalg.norm(step) <= tol * (np.linalg.norm(x) + tol)
                x, r, cost = x_new, r_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                if done:
                    return _Solution(x, cost, nfev, 1)
                break
            lam *= 4.0
            if lam > 1e16:
                return _Solution(x, cost, nfev, 1)   # no step lowers the cost: a minimum
    return _Solution(x, cost, nfev, 0)


def _normal_solver(J, prior_diag):
    """solve(damping, b): x with (J^T J + diag(prior_diag + damping)) x = b, by a Cholesky of the normal
    matrix (n x n); None if it is not positive definite."""
    A = J.T @ J
    A[np.diag_indices_from(A)] += prior_diag

    def solve(damping, b):
        try:
            return scipy.linalg.cho_solve(scipy.linalg.cho_factor(A + np.diag(damping)), b)
        except np.linalg.LinAlgError:
            return None
    return solve


def _few_rows_solver(J, prior_diag, squares):
    """solve(damping, b) as _normal_solver's, for a J (m, n) with fewer rows than columns, by a Cholesky of
    an m x m matrix instead of the n x n one (kmeans-grid's fits: 184 rows, ~700 parameters, all but the
    pose's six with a prior). The columns P whose diagonal D_P = prior_diag + damping holds a prior go
    through the Woodbury identity, (J_P^T J_P + D_P)^-1 = D_P^-1 - D_P^-1 J_P^T K^-1 J_P D_P^-1 with
    K = I + J_P D_P^-1 J_P^T; the few others F (no prior) are eliminated by their Schur complement, which
    reduces to D_F + J_F^T K^-1 J_F (as J_P (J_P^T J_P + D_P)^-1 J_P^T = I - K^-1): x_F from
    (D_F + J_F^T K^-1 J_F) x_F = b_F - J_F^T K^-1 J_P D_P^-1 b_P, then x_P = (J_P^T J_P + D_P)^-1
    (b_P - J_P^T J_F x_F). D_P >= the prior's weight squared keeps K's inverse well scaled (a prior far
    weaker than its column's data, below 1e-8 of its J^T J diagonal, counts as none); the answer is the
    normal equations' to rounding (tests/test_photogrammetry.py). squares: J^T J's diagonal."""
    strong = prior_diag > 1e-8 * squares
    P, F = np.flatnonzero(strong), np.flatnonzero(~strong)
    JP, JF = J[:, P], J[:, F]
    eye = np.eye(J.shape[0])

    def solve(damping, b):
        DP, DF = prior_diag[P] + damping[P], damping[F]
        JPD = JP / DP
        try:
            K = scipy.linalg.cho_factor(eye + JPD @ JP.T)
            xF, w = np.zeros(0), b[P]
            if len(F):
                KJF = scipy.linalg.cho_solve(K, JF)
                S = JF.T @ KJF
                S[np.diag_indices_from(S)] += DF
                xF = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), b[F] - KJF.T @ (JPD @ b[P]))
                w = b[P] - JP.T @ (JF @ xF)
            x = np.empty(len(b))
            x[F], x[P] = xF, w / DP - JPD.T @ scipy.linalg.cho_solve(K, JPD @ w)
            return x
        except np.linalg.LinAlgError:
            return None
    return solve


MIN_NOISE_PX = 0.01  # floor of the noise used to weight residuals (noise-free data still has rounding)


def free_mask(names, fix, where="--fix"):
    """(n,) bool: the parameters not named by ``fix`` (names or shell patterns such as 'cam*.k1')."""
    free = np.ones(len(names), bool)
    for pattern in fix or ():
        hit = np.array([fnmatch.fnmatchcase(n, pattern) for n in names], bool)
        if not hit.any():
            raise InputError(f"{where}: no parameter matches {pattern!r}; parameters are "
                             f"{', '.join(names[:8])}{', ...' if len(names) > 8 else ''}")
        free &= ~hit
    return free


@dataclass
class FitResult:
    model: object
    residuals: np.ndarray  # (N, 2) observed - projected
    rms_px: float
    cost: float
    nfev: int
    outliers: np.ndarray   # (N,) bool, points the robust loss down-weighted
    covariance: dict = None  # see parameter_covariance


def spherical_pose(p_world, v_head, _flipped=False):
    """Closed-form pose of a central spherical camera: v ~ R p + t for unit bearings v (N, 3).

    Solves [v]_x [R | t] (p, 1) = 0 linearly (12 unknowns, SVD, points normalised), projects onto SO(3)
    and fixes the sign so that the points lie in front of their bearings. Returns rvec, tvec.
    """
    p = np.asarray(p_world, dtype=np.float64)
    v = np.asarray(v_head, dtype=np.float64)
    if len(p) < 6:
        raise DegenerateGeometryError(f"pose: needs at least 6 points, got {len(p)}")
    c = p.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((p - c) ** 2, axis=1)))
    if not s > 0:
        raise DegenerateGeometryError("pose: all control points are at one position")
    X = np.hstack([(p - c) / s, np.ones((len(p), 1))])
    A = np.zeros((3 * len(p), 12))
    vx = np.zeros((len(p), 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx -= vx.transpose(0, 2, 1)
    A[:] = np.einsum("nij,nk->nijk", vx, X).reshape(3 * len(p), 12)
    M = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 4)
    U, S, Vt = np.linalg.svd(M[:, :3])
    if np.linalg.det(U @ Vt) < 0:
        M = -M
        U, S, Vt = np.linalg.svd(M[:, :3])
    R = U @ Vt
    t_n = M[:, 3] / S.mean()
    if np.sum(np.einsum("ij,ij->i", v, X[:, :3] @ R.T + t_n)) < 0:
        # the other sign of M is the same plane of solutions rotated by pi: refit with -v, once (points
        # behind their bearings both ways: no pose, e.g. coplanar points whose solutions are not unique)
        if _flipped or np.allclose(v, 0):
            raise DegenerateGeometryError("pose: no pose puts the control points in front of their bearings; "
                                          "are they coplanar, or are u and v swapped?")
        return spherical_pose(p, -v, _flipped=True)
    t = s * t_n - R @ c
    return cv2.Rodrigues(R)[0].ravel(), t


def parameter_covariance(model, p_world, q_obs, free=None, prior_sigma=None, fix_pose=False, noise_px=1.0):
    """Covariance of the fitted pose and free intrinsics under the measurement noise, as mrcal computes it.

    With J the jacobian of the residuals as the fit weighed them (pixels / noise_px, the noise the fit
    assumed; priors / their sigma), A = J^T J and J_d its data rows, the estimate moves with the input
    noise as Cov = A^-1 (J_d^T J_d) A^-1 s^2, s^2 = sigma^2 / noise_px^2 and sigma^2 the noise (px^2 per
    axis) estimated from the residuals: |r|^2 / (2N - 2 tr H + tr H^2), H the hat matrix. (Weighing the
    data rows by anything but the fit's own 1/noise_px misstates how much the priors hold.)
    Returns {"names", "matrix", "noise_px"} (names: rvec/tvec components, then the free intrinsics).
    """
    n = model.n_intrinsics
    free = np.ones(n, bool) if free is None else np.asarray(free, bool)
    sig = np.full(n, np.inf) if prior_sigma is None else np.asarray(prior_sigma, dtype=np.float64)
    _, J = model.project_world(p_world, jacobian=True)
    J = J.reshape(-1, 6 + n)
    cols = ([] if fix_pose else list(range(6))) + list(6 + np.flatnonzero(free))
    weight = 1.0 / max(float(noise_px), MIN_NOISE_PX)
    Jd = weight * J[:, cols]
    has = free & np.isfinite(sig)
    Jp = np.zeros((int(has.sum()), len(cols)))
    off = 0 if fix_pose else 6
    Jp[np.arange(Jp.shape[0]), off + np.searchsorted(np.flatnonzero(free), np.flatnonzero(has))] = 1.0 / sig[has]
    r = weight * model.residuals(p_world, q_obs).ravel()
    ok = np.isfinite(r) & np.all(np.isfinite(Jd), axis=1)
    Jd, r = Jd[ok], r[ok]
    A = Jd.T @ Jd + Jp.T @ Jp
    Ainv = np.linalg.pinv(A)
    # residual degrees of freedom of a regularised fit: n - 2 tr(H) + tr(H^2), H = Jd A^-1 Jd^T the hat
    # matrix (n - tr(H) holds only without priors); both traces in parameter space, H never formed
    G = Jd.T @ Jd
    AG = Ainv @ G
    dof = max(len(r) - 2.0 * float(np.trace(AG)) + float(np.sum(AG * AG.T)), 1.0)
    noise2 = float(r @ r) / dof          # in units of noise_px^2
    cov = AG @ Ainv * noise2
    noise2 /= weight * weight
    names = ([] if fix_pose else ["rvec.x", "rvec.y", "rvec.z", "tvec.x", "tvec.y", "tvec.z"]) + \
        [model.intrinsic_names()[i] for i in np.flatnonzero(free)]
    return {"names": names, "matrix": cov.tolist(), "noise_px": float(np.sqrt(noise2))}


@functools.lru_cache(maxsize=1)
def _blas_threads():
    """The process's BLAS thread pools (threadpoolctl), found once (the first fit)."""
    from threadpoolctl import ThreadpoolController
    return ThreadpoolController()


def refine(model, p_world, q_obs, **options):
    """Refine pose and intrinsics of ``model`` to observed pixels (``_refine`` has the options). Returns a
    :class:`FitResult`. BLAS runs on one thread meanwhile: a fit's matrices are small (at most a few
    hundred parameters), and BLAS threads there only contend with each other and with the compiled
    kernels' threads (calibrate --model auto on 92 points took 4.5 s with them, 2.1 s without, here)."""
    with _blas_threads().limit(limits=1, user_api="blas"):
        return _refine(model, p_world, q_obs, **options)


def _refine(model, p_world, q_obs, free=None, prior_sigma=None, prior_mean=None, robust=False,
            noise_px=0.3, max_nfev=200, fix_pose=False, bounds=None, covariance=True):
    """Refine pose and intrinsics of ``model`` to observed pixels. Returns a :class:`FitResult`.

    free: (n,) bool mask of intrinsics to fit (default all). prior_sigma: (n,) 1-sigma of a Gaussian
    prior on each intrinsic (inf = none) about prior_mean (default: the model's current values).
    Residuals are weighted by 1/noise_px (MAP with the priors). robust: Cauchy loss at 3 noise_px.
    bounds: (lower, upper) (n,) on the intrinsics.
    covariance: compute the parameter covariance (skip it for intermediate stages of a fit).
    """
    n = model.n_intrinsics
    free = np.ones(n, bool) if free is None else np.asarray(free, bool)
    sig = np.full(n, np.inf) if prior_sigma is None else np.asarray(prior_sigma, dtype=np.float64)
    mean = model.intrinsics.copy() if prior_mean is None else np.asarray(prior_mean, dtype=np.float64)
    has_prior = free & np.isfinite(sig)
    # MAP: pixel residuals in units of the measurement noise, priors in units of their sigma
    pixel_weight = 1.0 / max(float(noise_px), MIN_NOISE_PX)
    idx_free = np.flatnonzero(free)
    w = model.image_size[0]
    npose = 0 if fix_pose else 6

    def unpack(x):
        intr = model.intrinsics.copy()
        intr[idx_free] = x[npose:]
        if fix_pose:
            return model.rvec, model.tvec, intr
        return x[:3], x[3:6], intr

    def fun(x):
        r, t, intr = unpack(x)
        m = model.copy_with(r, t, intr)
        q = m.project_world(p_world)
        d = q - q_obs
        d[:, 0] = pano.wrap_du(d[:, 0], w)
        prior = (intr[has_prior] - mean[has_prior]) / sig[has_prior]
        return np.concatenate([pixel_weight * d.ravel(), prior])

    cols = ([] if fix_pose else list(range(6))) + list(6 + idx_free)
    prior_cols = npose + np.searchsorted(idx_free, np.flatnonzero(has_prior))   # the prior rows' columns
    prior_weights = 1.0 / sig[has_prior]

    def pixel_jac(x):
        r, t, intr = unpack(x)
        m = model.copy_with(r, t, intr)
        _, J = m.project_world(p_world, jacobian=True)
        return pixel_weight * J.reshape(-1, 6 + n)[:, cols]

    def jac(x):
        Jp = np.zeros((len(prior_cols), len(cols)))
        Jp[np.arange(len(prior_cols)), prior_cols] = prior_weights
        return np.vstack([pixel_jac(x), Jp])

    x0 = np.concatenate([[] if fix_pose else np.concatenate([model.rvec, model.tvec]), model.intrinsics[idx_free]])
    if not np.all(np.isfinite(fun(x0))):
        raise CalibrationError(f"{model.name}: the starting model cannot project every control point; "
                               "check the control points' coordinates and the image size")
    kw = dict(loss="cauchy", f_scale=3.0) if robust else {}  # 3 sigma, residuals are in sigma units
    if bounds is not None:
        lo = np.concatenate([np.full(npose, -np.inf), np.asarray(bounds[0], float)[idx_free]])
        hi = np.concatenate([np.full(npose, np.inf), np.asarray(bounds[1], float)[idx_free]])
        x0 = np.clip(x0, lo, hi)
        kw["bounds"] = (lo, hi)
    try:
        if len(x0) > LM_ABOVE_PARAMS and not kw:   # many parameters, no bounds, no robust loss
            sol = levenberg_marquardt(fun, pixel_jac, x0, max_nfev=max_nfev, prior=(prior_cols, prior_weights))
        else:
            sol = scipy.optimize.least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", max_nfev=max_nfev,
                                               xtol=1e-12, ftol=1e-12, gtol=1e-12, **kw)
    except (ValueError, np.linalg.LinAlgError) as e:
        raise CalibrationError(f"{model.name}: the least-squares fit failed ({e})") from None
    r, t, intr = unpack(sol.x)
    fitted = model.copy_with(r, t, intr)
    res = fitted.residuals(p_world, q_obs)
    err = np.hypot(res[:, 0], res[:, 1])
    rms = float(np.sqrt(np.mean(err ** 2)))
    if not np.isfinite(rms) or (sol.status <= 0 and rms > 10 * max(noise_px, 0.1)):
        raise CalibrationError(f"{model.name}: the fit did not converge (RMS {rms:.3g} px after {sol.nfev} "
                               "evaluations); check the image size, the control points' ids and units", rms)
    outliers = err > OUTLIER_SIGMAS * max(noise_px, 1e-6) * np.sqrt(2) if robust else np.zeros(len(err), bool)
    cov = parameter_covariance(fitted, p_world, q_obs, free, sig, fix_pose, noise_px) if covariance else None
    return FitResult(fitted, res, rms, float(sol.cost), int(sol.nfev), outliers, cov)
