"""The tabulated ladybug-rig projection (large batches, maps) against the exact one it stands in for."""
import warnings

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.geometry.fast_angles import fast_atan2, FAST_ATAN2_ERROR_RAD
from panok_cv.models.rig_table import TABLE_TOLERANCE_PX, W_MAX


@pytest.fixture(scope="module", params=["ladybug2", "ladybug5p"])
def rig(request):
    seed = 2024 if request.param == "ladybug2" else 21
    room = pk.datasets.simulate_room(seed, head=request.param, n_check=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig")
    return m


def _random_points(rng, n, near=0.3, far=50.0):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.exp(rng.uniform(np.log(near), np.log(far), (n, 1)))


def test_fast_atan2_matches_numpy(rng):
    x, y = rng.normal(size=(2, 200_000)) * np.exp(rng.uniform(-20, 20, (2, 200_000)))
    x[:4], y[:4] = [1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, -1.0]
    got = fast_atan2(y, x)
    want = np.mod(np.arctan2(y, x), 2 * np.pi)
    err = np.abs(np.mod(got - want + np.pi, 2 * np.pi) - np.pi)
    assert err.max() <= FAST_ATAN2_ERROR_RAD
    assert got.min() > -FAST_ATAN2_ERROR_RAD and got.max() < 2 * np.pi + FAST_ATAN2_ERROR_RAD
    assert np.isnan(fast_atan2(np.array([np.nan]), np.array([1.0])))[0]
    with_r = fast_atan2(y, x, np.hypot(x, y))       # the step's denominator given as the radius
    err = np.abs(np.mod(with_r - want + np.pi, 2 * np.pi) - np.pi)
    assert err.max() <= FAST_ATAN2_ERROR_RAD


def test_table_matches_exact_projection(rig, rng):
    """Everywhere: all directions, depths 0.3-50 m (nearer than 0.5 m goes exact), seams and poles."""
    p = _random_points(rng, 300_000)
    q_fast, _, left = rig.project_head_table(p)
    q_fast[left] = rig.project_head(p[left])
    q_exact = rig.project_head(p)
    err = pk.geometry.wrapped_pixel_error(q_fast, q_exact, rig.image_size[0])
    assert np.all(np.isfinite(err))
    assert err.max() <= rig.fast_tolerance_px
    assert np.quantile(err, 0.999) <= TABLE_TOLERANCE_PX
    near = np.mean(np.linalg.norm(p, axis=1) < 1.0 / W_MAX)    # 10 % of these points
    # the table does the rest but 2-6 %: points at seams within the table's error of them, and in cells a
    # sensor edge crosses where another camera can take over (the seam rule ranks only seeing cameras)
    assert len(left) / len(p) < near + 0.07


def test_table_pose_jacobian_matches_exact(rig, rng):
    p = _random_points(rng, 50_000, near=0.6)
    q, J, left = rig.project_head_table(p, jacobian=True)
    keep = np.setdiff1d(np.arange(len(p)), left)
    q_exact, J_exact, _ = rig.project_head(p[keep], jacobian=True)
    rel = np.linalg.norm((J[keep] - J_exact).reshape(-1, 6), axis=1) / np.linalg.norm(J_exact.reshape(-1, 6), axis=1)
    assert rel.max() < 1e-3
    assert np.median(rel) < 1e-5


def test_project_points_uses_the_table_for_large_batches_only(rig, rng):
    p_world = (_random_points(rng, rig.fast_min_points, near=1.0) - rig.tvec) @ cv2.Rodrigues(rig.rvec)[0]
    big, _ = rig.projectPoints(p_world, jacobian=False)
    exact, _ = rig.projectPoints(p_world, jacobian=False, exact=True)
    small, _ = rig.projectPoints(p_world[:100], jacobian=False)
    np.testing.assert_allclose(small, exact[:100], rtol=0, atol=1e-9)   # small batches: exact (to rounding; the table is ~1e-3 off)
    np.testing.assert_allclose(exact.reshape(-1, 2), rig.project_world(p_world), rtol=0, atol=1e-9)
    err = pk.geometry.wrapped_pixel_error(big.reshape(-1, 2), exact.reshape(-1, 2), rig.image_size[0])
    assert 0 < err.max() <= rig.fast_tolerance_px             # the table, within its tolerance
    q, J = rig.projectPoints(p_world, jacobian="pose")
    q_e, J_e = rig.projectPoints(p_world[:2000], jacobian="pose", exact=True)
    np.testing.assert_allclose(J[:4000], J_e, rtol=1e-3, atol=1e-3 * np.abs(J_e).max())


def test_table_keeps_nan_and_follows_the_intrinsics(rig, rng):
    p = _random_points(rng, 1000, near=1.0)
    p[5] = np.nan
    q, _, left = rig.project_head_table(p)
    assert np.all(np.isnan(q[5])) and 5 not in left
    moved = rig.copy_with(intrinsics=rig.intrinsics + np.where(np.arange(rig.n_intrinsics) == 6, 0.002, 0.0))
    assert moved.table() is not rig.table()
    q2, _, left2 = moved.project_head_table(p)
    ok = np.setdiff1d(np.arange(1000), np.concatenate([left, left2, [5]]))
    exact = moved.project_head(p[ok])
    assert pk.geometry.wrapped_pixel_error(q2[ok], exact, moved.image_size[0]).max() <= moved.fast_tolerance_px
