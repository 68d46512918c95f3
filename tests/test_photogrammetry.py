import numpy as np
import pytest

from panok_cv.errors import DegenerateGeometryError
from panok_cv.photogrammetry import (dlt_solve, dlt_project, dlt_iop, dlt_eop, dlt_decompose, dlt_jacobian,
                                     dlt_from_projection_matrix, matrix_from_opk, opk_from_matrix,
                                     fit_affine_2d, fit_affine_3d, apply_affine, principal_frame,
                                     fit_hyperbolic_paraboloid)

K_TRUE = np.array([[800.0, 0, 320], [0, 780.0, 240], [0, 0, 1]])
OPK_TRUE = (0.1, -0.2, 0.3)
C_TRUE = np.array([0.5, -0.3, -4.0])


def _camera_points(rng, n=40):
    R = matrix_from_opk(*OPK_TRUE)
    # points in front of the camera, in a 3-D volume (not coplanar)
    p_cam = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(3, 6, n)])
    p_world = (p_cam @ R) + C_TRUE  # p_cam = R (p_world - C)
    P = K_TRUE @ np.hstack([R, (-R @ C_TRUE)[:, None]])
    return p_world, P


def test_dlt_recovers_known_camera_exactly(rng):
    p, P = _camera_points(rng)
    h = p @ P[:, :3].T + P[:, 3]
    xy = h[:, :2] / h[:, 2:]
    fit = dlt_solve(p, xy)
    np.testing.assert_allclose(fit.L, dlt_from_projection_matrix(P), rtol=1e-8, atol=1e-10)
    assert fit.rms < 1e-8
    K, R, C = dlt_decompose(fit.L)
    np.testing.assert_allclose(K, K_TRUE, atol=1e-6)
    np.testing.assert_allclose(C, C_TRUE, atol=1e-9)
    iop = dlt_iop(fit.L)
    assert iop["x0"] == pytest.approx(320, abs=1e-6) and iop["y0"] == pytest.approx(240, abs=1e-6)
    assert iop["cx"] == pytest.approx(800, abs=1e-6) and iop["cy"] == pytest.approx(780, abs=1e-6)
    assert iop["L"] == pytest.approx(-1 / np.linalg.norm(fit.L[8:11]))
    eop = dlt_eop(fit.L)
    np.testing.assert_allclose([eop["X0"], eop["Y0"], eop["Z0"]], C_TRUE, atol=1e-9)
    np.testing.assert_allclose([eop["omega"], eop["phi"], eop["kappa"]], OPK_TRUE, atol=1e-9)


def test_linear_dlt_alone_is_exact_without_noise(rng):
    p, P = _camera_points(rng, 12)
    h = p @ P[:, :3].T + P[:, 3]
    fit = dlt_solve(p, h[:, :2] / h[:, 2:], refine=False)
    np.testing.assert_allclose(fit.L, dlt_from_projection_matrix(P), rtol=1e-7, atol=1e-9)


def test_dlt_covariance_matches_monte_carlo(rng):
    p, P = _camera_points(rng, 30)
    h = p @ P[:, :3].T + P[:, 3]
    xy = h[:, :2] / h[:, 2:]
    sigma = 0.5
    Ls, reported = [], []
    for _ in range(400):
        fit = dlt_solve(p, xy + rng.normal(0, sigma, xy.shape))
        Ls.append(fit.L)
        reported.append(fit.parameter_rmse)
    spread = np.std(Ls, axis=0)
    ratio = np.mean(reported, axis=0) / spread
    assert np.all(np.abs(ratio - 1) < 0.2), ratio


def test_dlt_jacobian_finite_differences(rng):
    p, P = _camera_points(rng, 10)
    L = dlt_from_projection_matrix(P)
    J = dlt_jacobian(L, p)
    for k in range(11):
        d = np.zeros(11)
        d[k] = 1e-6 * max(abs(L[k]), 1e-3)
        num = (dlt_project(L + d, p) - dlt_project(L - d, p)) / (2 * d[k])
        np.testing.assert_allclose(J[:, :, k], num, rtol=1e-5, atol=1e-6)


def test_dlt_refuses_too_few_and_coplanar(rng):
    p, P = _camera_points(rng, 5)
    with pytest.raises(DegenerateGeometryError, match="at least 6"):
        dlt_solve(p, np.zeros((5, 2)))
    flat = np.column_stack([rng.uniform(size=(20, 2)), np.full(20, 2.0)])
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        dlt_solve(flat, rng.uniform(size=(20, 2)))
    with pytest.raises(ValueError):  # the errors are ValueErrors too
        dlt_solve(flat, rng.uniform(size=(20, 2)))


def test_opk_round_trip(rng):
    for _ in range(50):
        a = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        M = matrix_from_opk(*a)
        np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(opk_from_matrix(M), a, atol=1e-12)


def test_affine_fits_recover_known_transforms(rng):
    A3 = np.hstack([rng.normal(size=(3, 3)), rng.normal(size=(3, 1))])
    src = rng.normal(size=(40, 3))
    fit = fit_affine_3d(src, apply_affine(A3, src))
    np.testing.assert_allclose(fit.matrix, A3, atol=1e-12)
    assert fit.rmse < 1e-12 and fit.rmse_axis.shape == (3,)
    A2 = np.hstack([rng.normal(size=(2, 2)), rng.normal(size=(2, 1))])
    src2 = rng.normal(size=(20, 2))
    noise = rng.normal(0, 0.1, (20, 2))
    fit2 = fit_affine_2d(src2, apply_affine(A2, src2) + noise)
    assert fit2.matrix.shape == (2, 3)
    np.testing.assert_allclose(fit2.residuals, apply_affine(A2, src2) + noise - apply_affine(fit2.matrix, src2))
    assert fit2.rmse == pytest.approx(np.sqrt(np.mean(np.sum(fit2.residuals ** 2, axis=1))))
    with pytest.raises(DegenerateGeometryError):
        fit_affine_3d(np.zeros((10, 3)), np.zeros((10, 3)))


def test_principal_frame_and_paraboloid(rng):
    a, b = 2.0, 3.0
    x, y = rng.uniform(-2, 2, 300), rng.uniform(-2, 2, 300)
    # eq. 5 with the SVD normalisation a^-4 + b^-4 + c^-2 = 1
    c = 1.0 / np.sqrt(1 - a ** -4 - b ** -4)
    z = c * (x ** 2 / a ** 2 - y ** 2 / b ** 2)
    fit = fit_hyperbolic_paraboloid(np.column_stack([x, y, z]))
    assert (fit.a, fit.b, fit.c) == pytest.approx((a, b, c), rel=1e-9)
    assert fit.rmse < 1e-12
    fit_c = fit_hyperbolic_paraboloid(np.column_stack([x, y, 5.0 * (x ** 2 / a ** 2 - y ** 2 / b ** 2)]), c=5.0)
    assert (fit_c.a, fit_c.b) == pytest.approx((a, b), rel=1e-9)
    # SVD frame: an anisotropic cloud, rotated; singular values sorted, frame right-handed, round trip
    R = matrix_from_opk(0.3, 0.2, -0.5)
    cloud = rng.normal(size=(500, 3)) * [5, 2, 0.5] @ R + [1, 2, 3]
    fr = principal_frame(cloud)
    assert np.all(np.diff(fr.singular_values) < 0)
    assert np.linalg.det(fr.axes) == pytest.approx(1.0)
    np.testing.assert_allclose(fr.from_frame(fr.to_frame(cloud)), cloud, atol=1e-12)
    assert abs(abs(fr.axes[0] @ R[0]) - 1) < 1e-2
    np.testing.assert_allclose(np.std(fr.normalised(cloud), axis=0), 1.0, rtol=1e-9)


def test_levenberg_marquardt_with_fewer_rows_than_parameters_matches_scipy(rng):
    """With fewer data rows than parameters (kmeans-grid's fits: priors on all but the pose) the LM step
    is solved through an m x m system (fitting._few_rows_solver): the same steps as the normal equations
    to rounding, and the optimum scipy finds on the same residuals (data rows and prior rows)."""
    import scipy.optimize
    from panok_cv.fitting import _few_rows_solver, _normal_solver, levenberg_marquardt
    m, n, free = 60, 240, 5                       # the first ``free`` parameters have no prior
    J = rng.normal(size=(m, n)) * rng.uniform(0.1, 300.0, n)
    prior_diag = np.where(np.arange(n) < free, 0.0, rng.uniform(1.0, 5000.0, n))
    b = rng.normal(size=n)
    squares = np.einsum("ij,ij->j", J, J)
    for lam in (1e-12, 1e-3, 10.0):
        damping = lam * (squares + prior_diag)
        x, ref = _few_rows_solver(J, prior_diag, squares)(damping, b), _normal_solver(J, prior_diag)(damping, b)
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    c = rng.normal(size=(m, 3))
    cols = np.arange(free, n)
    weights, mean = np.sqrt(prior_diag[cols]), rng.normal(size=n - free) * 1e-3
    model = lambda x: np.exp(-c @ x[:3]) * x[3] - np.cos(c[:, 0] * x[4]) + J[:, 5:] @ x[5:] * 1e-3
    truth = np.concatenate([[0.3, -0.1, 0.2, 1.5, 0.8], mean])
    observed = model(truth) + rng.normal(0.0, 0.01, m)
    data = lambda x: model(x) - observed
    fun = lambda x: np.concatenate([data(x), weights * (x[cols] - mean)])

    def jac_data(x):
        e = np.exp(-c @ x[:3])
        return np.column_stack([-(c * (e * x[3])[:, None]), e, c[:, 0] * np.sin(c[:, 0] * x[4]), J[:, 5:] * 1e-3])
    x0 = np.concatenate([[0.1, -0.2, 0.05, 1.0, 0.5], np.zeros(n - free)])
    ours = levenberg_marquardt(fun, jac_data, x0, prior=(cols, weights))
    jac = lambda x: np.vstack([jac_data(x), np.eye(n)[cols] * weights[:, None]])
    ref = scipy.optimize.least_squares(fun, x0, jac=jac, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert ours.status == 1 and ours.cost <= ref.cost * (1 + 1e-9)
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-6)


def test_levenberg_marquardt_matches_scipy(rng):
    """The normal-equations LM used for many-parameter fits reaches scipy's optimum (and the exact one
    of a linear problem)."""
    import scipy.optimize
    from panok_cv.fitting import levenberg_marquardt
    A, b = rng.normal(size=(400, 200)), rng.normal(size=400)
    sol = levenberg_marquardt(lambda x: A @ x - b, lambda x: A, np.zeros(200))
    np.testing.assert_allclose(sol.x, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-8)
    c = rng.normal(size=(300, 3))
    f = lambda x: np.exp(-c @ x[:3]) * x[3] - np.cos(c[:, 0] * x[4])
    jac = lambda x: np.column_stack([-(c * (np.exp(-c @ x[:3]) * x[3])[:, None]), np.exp(-c @ x[:3]),
                                     c[:, 0] * np.sin(c[:, 0] * x[4])])
    x0 = np.array([0.1, -0.2, 0.05, 1.0, 0.5])
    ours = levenberg_marquardt(f, jac, x0)
    ref = scipy.optimize.least_squares(f, x0, jac=jac, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert ours.status == 1 and ours.cost <= ref.cost * (1 + 1e-9)
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-6)
