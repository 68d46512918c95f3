import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from panok_cv import geometry as g
from conftest import random_directions, seam_and_pole_directions

SIZE = (2048, 1024)
lon_st = st.floats(-np.pi, np.pi, allow_nan=False)
lat_st = st.floats(-np.pi / 2, np.pi / 2, allow_nan=False)


def test_known_pixels():
    W, H = SIZE
    # the centre column looks along +z; pixel (0,0) is the centre of the top-left pixel
    np.testing.assert_allclose(g.pano_from_sphere([0, 0, 1.0], SIZE), [W / 2 - 0.5, H / 2 - 0.5])
    np.testing.assert_allclose(g.pano_from_sphere([1.0, 0, 0], SIZE), [3 * W / 4 - 0.5, H / 2 - 0.5])
    np.testing.assert_allclose(g.pano_from_sphere([0, -1.0, 0], SIZE), [W / 2 - 0.5, -0.5])  # zenith: top edge
    np.testing.assert_allclose(g.pano_from_sphere([0, 0, -1.0], SIZE), [W - 0.5, H / 2 - 0.5])  # seam
    assert g.sphere_radius_px(2048) == pytest.approx(2048 / (2 * np.pi))
    assert np.all(np.isnan(g.pano_from_sphere([0, 0, 0.0], SIZE)))


@settings(max_examples=300, deadline=None)
@given(lon_st, lat_st)
def test_round_trip_lonlat_sphere_pano(lon, lat):
    ll = np.array([lon, lat])
    p = g.sphere_from_lonlat(ll, radius=g.sphere_radius_px(SIZE[0]))
    q = g.pano_from_sphere(p, SIZE)
    p2 = g.sphere_from_pano(q, SIZE)
    assert np.linalg.norm(p2 - p) <= 1e-12 * np.linalg.norm(p)
    ll2 = g.lonlat_from_sphere(p2)
    if abs(abs(lat) - np.pi / 2) > 1e-6:  # longitude exists
        assert abs(g.wrap_du(ll2[0] - lon, 2 * np.pi)) <= 1e-12 * np.pi
    assert abs(ll2[1] - lat) <= 1e-12 * np.pi


def test_poles_canonical_longitude():
    ll = g.lonlat_from_sphere(np.array([[0, -1.0, 0], [0, 1.0, 0]]))
    np.testing.assert_array_equal(ll[:, 0], [0.0, 0.0])
    np.testing.assert_allclose(ll[:, 1], [-np.pi / 2, np.pi / 2])


def _elliptic_tolerance(p_head, f):
    # float64 limit near the focal axis: there mu^2 - 1 (between the foci) or 1 - nu^2 (beyond them) is
    # O(rho^2), rho the distance from the axis, so rho is only known to ~eps (r^2 + f^2) / rho in
    # absolute terms (eps / theta relative for far points, theta the angle off the axis)
    pz = g.zenith_frame_from_head(p_head)
    rho = np.hypot(pz[..., 0], pz[..., 1])
    r = np.linalg.norm(pz, axis=-1)
    return 1e-12 + 4e-16 * (r * r + f * f) / np.maximum(rho * r, 1e-300)


@settings(max_examples=300, deadline=None)
@given(lon_st, lat_st, st.floats(0.05, 20.0))
def test_round_trip_sphere_elliptic(lon, lat, radius):
    f = g.sphere_radius_px(SIZE[0]) / 2
    p = g.sphere_from_lonlat(np.array([lon, lat]), radius=radius * 2 * f)
    e = g.elliptic_from_sphere(p, f)
    assert e[0] >= 1.0 and -1.0 <= e[1] <= 1.0
    p2 = g.sphere_from_elliptic(e, f)
    assert np.linalg.norm(p2 - p) <= _elliptic_tolerance(p, f) * np.linalg.norm(p)


def test_round_trip_pano_sphere_elliptic_whole_sphere(rng):
    f = g.sphere_radius_px(SIZE[0]) / 2
    v = np.vstack([random_directions(rng, 20000), seam_and_pole_directions()])
    p = v * 2 * f
    e = g.elliptic_from_sphere(p, f)
    err = np.linalg.norm(g.sphere_from_elliptic(e, f) - p, axis=1) / np.linalg.norm(p, axis=1)
    assert np.all(err <= _elliptic_tolerance(p, f))
    # and through pixels: pano -> sphere -> elliptic -> sphere -> pano
    q = g.pano_from_sphere(p, SIZE)
    q2 = g.pano_from_sphere(g.sphere_from_elliptic(g.elliptic_from_sphere(g.sphere_from_pano(q, SIZE), f), f), SIZE)
    lat = g.lonlat_from_sphere(p)[:, 1]
    away = np.abs(np.abs(lat) - np.pi / 2) > 1e-3
    assert np.max(g.wrapped_pixel_error(q, q2, SIZE[0])[away]) < 1e-9


def test_elliptic_known_values():
    f = 1.0
    # on the equator, at distance r: r1 = r2 = sqrt(r^2 + f^2), nu = 0, mu = sqrt(r^2+f^2)/f
    e = g.elliptic_from_sphere([3.0, 0, 0], f)
    np.testing.assert_allclose(e, [np.sqrt(10.0), 0.0, 0.0], atol=1e-15)
    # zenith (-y in the head frame) at distance 2: r1 = 3, r2 = 1 -> mu = 2, nu = +1
    np.testing.assert_allclose(g.elliptic_from_sphere([0, -2.0, 0], f), [2.0, 1.0, 0.0], atol=1e-15)
    # between the foci on the axis: mu = 1, nu = z/f; phi = 0 canonical
    np.testing.assert_allclose(g.elliptic_from_sphere([0, 0.5, 0], f), [1.0, -0.5, 0.0], atol=1e-15)
    # forward (+z head) is phi = pi/2 in the zenith frame (x, z, -y)
    assert g.elliptic_from_sphere([0, 0, 3.0], f)[2] == pytest.approx(np.pi / 2)


def test_equirect_matches_mrcal_lonlat(rng):
    import mrcal
    W, H = SIZE
    v = np.vstack([random_directions(rng, 5000), seam_and_pole_directions()])
    lat = g.lonlat_from_sphere(v)[:, 1]
    # within 1e-3 rad of a pole mrcal's asin-based latitude loses ~sqrt(eps) (1e-8 px); ours uses atan2
    keep = np.abs(np.abs(lat) - np.pi / 2) > 1e-3
    intr = np.array([W / (2 * np.pi), H / np.pi, W / 2 - 0.5, H / 2 - 0.5])
    q_mrcal = mrcal.project(np.ascontiguousarray(v[keep]), "LENSMODEL_LONLAT", intr)
    assert np.max(g.wrapped_pixel_error(g.pano_from_sphere(v[keep], SIZE), q_mrcal, W)) < 1e-9
    back = mrcal.unproject(np.ascontiguousarray(g.pano_from_sphere(v[keep], SIZE)), "LENSMODEL_LONLAT", intr,
                           normalize=True)
    np.testing.assert_allclose(back, v[keep], atol=1e-12)


def test_equirect_matches_pycolmap(rng):
    import pycolmap
    W, H = SIZE
    cam = pycolmap.Camera(model="EQUIRECTANGULAR", width=W, height=H, params=[W, H])  # no summary(): crashes
    v = random_directions(rng, 5000)
    q_colmap = cam.img_from_cam(v)
    np.testing.assert_allclose(g.pano_from_sphere(v, SIZE) + 0.5, q_colmap, atol=1e-9, rtol=0)
    rays = cam.cam_ray_from_img(g.pano_from_sphere(v, SIZE) + 0.5)
    rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, v, atol=1e-12)


def test_pano_jacobian_against_finite_differences(rng):
    p = random_directions(rng, 200) * rng.uniform(0.5, 10, size=(200, 1))
    _, J = g.pano_from_head(p, SIZE, jacobian=True)
    h = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num = (g.pano_from_head(p + d, SIZE) - g.pano_from_head(p - d, SIZE)) / (2 * h)
        num[:, 0] = g.wrap_du(num[:, 0] * 2 * h, SIZE[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], num, rtol=1e-6, atol=1e-6)


def test_photo_and_cylinder_coordinates():
    W, H = SIZE
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    np.testing.assert_allclose(g.photo_from_pano(c, SIZE), [0, 0], atol=1e-15)
    np.testing.assert_allclose(g.photo_from_pano(c + [100, 100], SIZE), [0.465, -0.465])  # y up, mm
    q = np.array([[10.0, 20.0], [2000.0, 1000.0]])
    np.testing.assert_allclose(g.pano_from_photo(g.photo_from_pano(q, SIZE), SIZE), q)
    cyl = g.cylinder_from_pano(q, SIZE)
    np.testing.assert_allclose(np.hypot(cyl[:, 0], cyl[:, 2]), W * g.PIXEL_SIZE_MM / (2 * np.pi))


def test_rotation_jacobian(rng):
    r = rng.normal(size=3)
    R, dR = g.rotation_and_jacobian(r)
    h = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num = (g.rotation_and_jacobian(r + d)[0] - g.rotation_and_jacobian(r - d)[0]) / (2 * h)
        np.testing.assert_allclose(dR[:, :, k], num, atol=1e-7)


def test_sphere_pixel_error_scales_du_by_latitude():
    size = (2048, 1024)
    # the equator: a plain pixel distance; du wrapped across the seam
    assert g.sphere_pixel_error([2047.0, 511.5], [1.0, 511.5], size) == pytest.approx(2.0)
    assert g.sphere_pixel_error([3.0, 515.5], [0.0, 511.5], size) == pytest.approx(5.0)
    # latitude 60 deg (row (60/180 + 1/2) 1024 - 1/2): a u pixel spans half an equator pixel
    v60 = (60.0 / 180.0 + 0.5) * 1024 - 0.5
    assert g.sphere_pixel_error([104.0, v60], [100.0, v60], size) == pytest.approx(2.0)
    # the same arc as a great-circle distance, small offsets: agrees with the directions' angle
    q_a, q_b = np.array([[700.3, v60 + 0.2]]), np.array([[700.0, v60]])
    d_a, d_b = g.sphere_from_pano(q_a, size, radius=1.0), g.sphere_from_pano(q_b, size, radius=1.0)
    ang = np.arccos(np.clip(np.sum(d_a * d_b), -1.0, 1.0))
    assert g.sphere_pixel_error(q_a, q_b, size)[0] == pytest.approx(ang * 2048 / (2 * np.pi), rel=1e-3)


