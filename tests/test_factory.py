"""The open reader of Ladybug factory calibration files, checked against the file's own 3-D lookup, and
the rig model on rooms simulated from the REAL Ladybug5+ factory file (drifted)."""
import warnings
from pathlib import Path

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.datasets import simulate_room, Drift
from panok_cv.factory import read_ladybug_calibration
from panok_cv.heads import factory_file, from_ladybug_conf, ladybug5p
from panok_cv.models.ladybug_rig import LadybugRigModel
from panok_cv.rig_accuracy import FACTORY_GRID, heldout_errors

CONF = factory_file("ladybug5p")


@pytest.fixture(scope="module")
def cal():
    return read_ladybug_calibration(CONF)


def _raw_samples(cam, n=4000, seed=0):
    w, h = cam.raw_size
    return np.random.default_rng(seed).uniform([-0.4, -0.4], [w - 0.6, h - 0.6], (n, 2))


def test_the_real_file_reads(cal):
    assert CONF.read_bytes().endswith(b"\0")                  # the SDK's trailing NUL
    assert len(cal.cameras) == 6 and cal.stitch_radius_m == 20.0 and cal.max_blending_width_px == 100
    assert cal.serial == "18408834" and all(c.raw_size == (2464, 2048) for c in cal.cameras)
    ring = [np.hypot(c.centre[0], c.centre[2]) for c in cal.cameras[:5]]
    np.testing.assert_allclose(ring, 0.061, atol=0.0005)
    np.testing.assert_allclose(cal.cameras[0].axis, [0, 0, 1], atol=1e-3)    # camera 0 looks forward
    np.testing.assert_allclose(cal.cameras[5].axis, [0, -1, 0], atol=3e-3)   # camera 5 up (y down)


def test_rays_agree_with_the_files_own_surface_lookup(cal):
    """DistortedSpline then the pinhole ray from the camera centre onto the 20 m sphere equals the file's
    3DSurfaceSpline (raw -> sphere point) to 0.0002 deg median, 0.003 deg at most."""
    for cam in cal.cameras:
        uv = _raw_samples(cam)
        o, d = cam.unproject_raw(uv)
        b = np.einsum("ij,ij->i", o, d)
        P = o + (-b + np.sqrt(b * b - np.einsum("ij,ij->i", o, o) + cal.stitch_radius_m ** 2))[:, None] * d
        S = cam.surface_point(uv)
        cos = np.einsum("ij,ij->i", P, S) / np.linalg.norm(P, axis=1) / np.linalg.norm(S, axis=1)
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert np.median(angle) < 5e-4 and np.max(angle) < 5e-3, (cam.index, np.median(angle), np.max(angle))
        np.testing.assert_allclose(np.linalg.norm(S, axis=1), 20.0, rtol=2e-3)


def test_the_two_splines_invert_each_other(cal):
    """raw -> ray (DistortedSpline) -> raw (RectifiedSpline) within 0.16 px inside both domains."""
    for cam in cal.cameras:
        uv = _raw_samples(cam, seed=cam.index)
        o, d = cam.unproject_raw(uv)
        back = cam.project_raw(o + 3.0 * d)
        ok = np.all(np.isfinite(back), axis=1)
        assert ok.mean() > 0.99
        assert np.max(np.linalg.norm(back[ok] - uv[ok], axis=1)) < 0.16
        # off the sensor and behind the camera: nothing
        assert np.all(np.isnan(cam.unproject_raw(np.array([[-50.0, 10.0], [10.0, 2100.0]]))[1]))
        assert np.all(np.isnan(cam.project_raw(cam.centre - cam.axis)))


def test_layout_is_the_file_and_its_principal_points_are_the_axes_raw_images(cal):
    """The nominal ladybug5p layout is read from the file; each camera's principal point is where its axis
    lands in its raw image (it was once taken from the rectified Center row: 39 px off for camera 3, and
    the seams near its sensor edges went through the wrong camera)."""
    shipped, fresh = ladybug5p(), from_ladybug_conf(CONF)
    for a, b, cam in zip(shipped.cameras, fresh.cameras, cal.cameras):
        np.testing.assert_allclose(a.head_from_camera, b.head_from_camera, atol=1e-12)
        np.testing.assert_allclose(a.principal_point, b.principal_point, atol=1e-6)
        axis_raw = cam.project_raw(cam.centre + cam.axis)[0]
        np.testing.assert_allclose(a.principal_point, axis_raw, atol=1e-6)
        assert a.focal_px == pytest.approx(1232, abs=6) and abs(a.k1) < 2e-3
        # the equidistant lens reproduces the real one within a few raw pixels over the sensor
        uv = _raw_samples(cam, 500)
        _, d = cam.unproject_raw(uv)
        dc = d @ cam.head_from_camera
        theta = np.arccos(dc[:, 2])
        r = a.focal_px * (theta + a.k1 * theta ** 3)
        e = np.hypot(dc[:, 0], dc[:, 1])
        model_uv = np.asarray(a.principal_point) + r[:, None] * dc[:, :2] / e[:, None]
        assert np.percentile(np.linalg.norm(model_uv - uv, axis=1), 95) < 3.0


@pytest.mark.parametrize("edit, words", [
    (lambda t: t[: len(t) // 2], ["ends inside", "truncated"]),
    (lambda t: t.replace("focalLength 0.183942 0.221305", "focalLength nan 0.221305"), ["line 14", "finite"]),
    (lambda t: t.replace("NumberCoefs 23 23", "NumberCoefs 23 22", 1), ["NumberCoefs", "line"]),
    (lambda t: t.replace("NumCameras 6", "NumCameras 7"), ["NumCameras 7", "6 camera blocks"]),
    (lambda t: t.replace("DistortedSpline 2 3", "DistortedSpline 2 999"), ["warp 999"]),
    (lambda t: t.replace("CamToLadybugEulerZYX 1.900436 1.569641", "CamToLadybugEulerZYX 1.900436"), ["line 20", "6 number"]),
    (lambda t: "hello\n", ["Resolution"]),
])
def test_malformed_files_are_refused_naming_the_line(tmp_path, edit, words):
    text = CONF.read_bytes().rstrip(b"\0").decode()
    bad = tmp_path / "bad.conf"
    bad.write_text(edit(text))
    with pytest.raises(pk.FileFormatError) as e:
        read_ladybug_calibration(bad)
    for w in words:
        assert w.lower() in str(e.value).lower(), (w, str(e.value))


def test_the_rig_fits_every_room_of_the_factory_stress_grid():
    """Rooms simulated from the real file (its lenses, domains, poses; drifted; seams from the head origin
    or the cameras' centres; stitching radii 5-20 m): within 0.5 px held-out (against the nearest image of
    each check point), from the default head (ladybug2) and from --head ladybug5p. benchmarks/RIG_ACCURACY.md has
    the whole grid; here four of its rooms."""
    for seed, drift, radius, origin in FACTORY_GRID[1:5]:
        room = simulate_room(seed, head="ladybug5p-factory", drift=drift, stitch_radius_m=radius, seam_origin=origin,
                             n_check=300)
        for head in ("ladybug2", "ladybug5p"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", pk.PanokWarning)
                fit = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, head=head)
            e = heldout_errors(room, fit.model)
            e = e[np.isfinite(e)]
            assert len(e) > 250 and np.sqrt(np.mean(e ** 2)) <= 0.5, (seed, head, np.sqrt(np.mean(e ** 2)))


def test_the_simulated_panorama_shows_seam_points_twice_or_not_at_all():
    room = simulate_room(3, head="ladybug5p-factory", n_check=50)
    rng = np.random.default_rng(0)
    v = rng.normal(size=(20000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    near = np.all(np.isfinite(room.head.images_from_head(1.2 * v)), axis=2).sum(axis=1)
    far = np.all(np.isfinite(room.head.images_from_head(60.0 * v)), axis=2).sum(axis=1)
    lat_down = np.degrees(np.arcsin(v[:, 1]))
    # the nadir is the stitching gap: nothing below about 55 deg down
    assert np.all(near[lat_down > 60] == 0) and np.all(far[lat_down > 60] == 0)
    up = lat_down < 50
    # inside the sphere (1.2 m) the cameras' rays diverge: seam gaps; beyond it (60 m) they cross: doubles
    assert (near[up] == 0).sum() > 2 * (far[up] == 0).sum() > 0 and not (near == 2).any() and (far == 2).any()
    assert np.mean(near[up] == 1) > 0.85


def test_a_fit_in_a_wrong_basin_warns():
    """One control point 25 px off (a mislabelled target): the fit says which points are far off and
    through which camera, instead of settling silently."""
    room = simulate_room(501, head="ladybug5p-factory", n_check=10, drift=Drift())
    q = room.control.q.copy()
    q[10, 0] += 25.0
    with pytest.warns(pk.PanokWarning, match=r"control point\(s\) are more than .* px off .* wrong basin"):
        LadybugRigModel.fit(room.control.p_world, q, room.image_size)


REAL_RAW = Path(__file__).parent / "data" / "libbeam-ladybug5p" / "ladybug_camera_3_image2.png"


def test_portrait_pixels_and_the_files_frame_round_trip(cal):
    cam = cal.cameras[3]
    assert cam.reduction((2048, 2464)) == 1 and cam.reduction((1024, 1232)) == 2 and cam.reduction((512, 616)) == 4
    for bad in ((2464, 2048), (1000, 1232), (1024, 1231), (0, 0)):
        with pytest.raises(pk.InputError, match="portrait"):
            cam.reduction(bad)
    uv = _raw_samples(cam)
    for k in (1, 2, 4):
        np.testing.assert_allclose(cam.raw_from_portrait(cam.portrait_from_raw(uv, k), k), uv, atol=1e-9)
    # full resolution: the portrait's top-left pixel is the file's last row, first column; a reduced
    # pixel's centre is the centre of the k x k full pixels it covers
    np.testing.assert_allclose(cam.raw_from_portrait([[0, 0], [2047, 2463]]), [[0, 2047], [2463, 0]])
    np.testing.assert_allclose(cam.raw_from_portrait([[0, 0]], 2), [[0.5, 2046.5]])


def _upright_view(cam, img, K, size, reading=None):
    import cv2
    from panok_cv.factory.calibration import FactoryCamera
    if reading is None:
        mx, my = cam.upright_view_map(K, size, (img.shape[1], img.shape[0]))
    else:   # another reading of the file's frame in the portrait image (to show it fails)
        original = FactoryCamera.portrait_from_raw
        FactoryCamera.portrait_from_raw = lambda self, uv, k=1: (reading(np.asarray(uv, float).reshape(-1, 2)) - 0.5 * (k - 1)) / k
        try:
            mx, my = cam.upright_view_map(K, size, (img.shape[1], img.shape[0]))
        finally:
            FactoryCamera.portrait_from_raw = original
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR)


def _long_segments(view):
    """(M, 4) line segments of at least 150 px (Canny, probabilistic Hough)."""
    import cv2
    lines = cv2.HoughLinesP(cv2.Canny(view, 60, 150), 1, np.pi / 720, 60, minLineLength=150, maxLineGap=4)
    return np.zeros((0, 4)) if lines is None else lines.reshape(-1, 4).astype(float)


def test_the_real_camera_3_image_rectifies_straight_and_upright(cal):
    """The real raw image of this head's camera 3 (half resolution, upright portrait) through the file:
    a 97 deg pinhole view shows its long edges (railings, ceiling, floor lines) straight, and near the
    principal point the same picture as the raw image (upright as it, at its scale).
    The other readings of the file's frame in the portrait (transposed, turned, mirrored) fail."""
    import cv2
    cam = cal.cameras[3]
    img = cv2.imread(str(REAL_RAW), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (1232, 1024)
    K = np.array([[350.0, 0, 399.5], [0, 350.0, 399.5], [0, 0, 1]])
    others = {"transposed": lambda uv: np.column_stack([uv[:, 1], uv[:, 0]]),
              "turned": lambda uv: np.column_stack([2047 - uv[:, 1], 2463 - uv[:, 0]]),
              "mirrored": lambda uv: np.column_stack([uv[:, 1], 2463 - uv[:, 0]])}
    length = lambda s: float(np.sum(np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])))
    right = _long_segments(_upright_view(cam, img, K, (800, 800)))
    for name, reading in others.items():
        assert length(right) > 1.1 * length(_long_segments(_upright_view(cam, img, K, (800, 800), reading))), name
    # near the principal point a pinhole view at the lens' own focal length is the raw image itself
    k = cam.reduction((img.shape[1], img.shape[0]))
    f = cam.equidistant_lens()[0] / k
    cx, cy = np.round(cam.portrait_from_raw(cam.project_raw(cam.centre + cam.axis), k)[0]).astype(int)
    half = 160
    Kc = np.array([[f, 0, half - 0.5], [0, f, half - 0.5], [0, 0, 1]])
    crop = img[cy - half:cy + half, cx - half:cx + half].astype(float)

    def correlation(view):
        a, b = crop - crop.mean(), view.astype(float) - view.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))
    assert correlation(_upright_view(cam, img, Kc, (2 * half, 2 * half))) > 0.9
    for name, reading in others.items():
        assert correlation(_upright_view(cam, img, Kc, (2 * half, 2 * half), reading)) < 0.6, name


def _rotation_angle_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("seed, radius, origin", [(800, None, "head"), (801, 5.0, "camera"), (806, 8.0, "head")])
def test_head_file_fit_holds_the_drifted_head_and_reports_its_drift(seed, radius, origin):
    """--head FILE: the fit starts from the file's real geometry and is held toward it by the drift a head
    takes in years (0.2 deg, 2 mm, 0.5 px at the lens' edge a camera): on rooms from the real file so
    drifted, held-out within 0.35 px, and how far each camera moved (with its sigma) close to the truth."""
    from panok_cv.cli import format_calibration_summary
    room = simulate_room(seed, head="ladybug5p-factory", drift=Drift(), n_check=300, stitch_radius_m=radius,
                         seam_origin=origin)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, rep = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig", head=str(CONF))
    e = heldout_errors(room, m)
    e = e[np.isfinite(e)]
    assert len(e) > 250 and np.sqrt(np.mean(e ** 2)) <= 0.35
    drift = rep["camera_drift"]
    assert [r["camera"] for r in drift] == [f"cam{k}" for k in range(6)]
    import cv2
    pairs = list(zip(room.head.true_cameras, room.head.calibration.cameras))
    # the truth's drift less what all its cameras share (the head's pose: no panorama tells it apart, and
    # the fit's priors, zero-mean per camera, give it to the pose)
    rotvec = np.array([cv2.Rodrigues(t.head_from_camera @ f.head_from_camera.T)[0].ravel() for t, f in pairs])
    move = np.array([t.centre - f.centre for t, f in pairs])
    true_rot = np.degrees(np.linalg.norm(rotvec - rotvec.mean(axis=0), axis=1))
    true_move = 1000 * np.linalg.norm(move - move.mean(axis=0), axis=1)
    rot_err = np.abs(np.array([r["rotation_deg"] for r in drift]) - true_rot)
    move_err = np.abs(np.array([r["centre_mm"] for r in drift]) - true_move)
    sig_rot = np.array([r["rotation_sigma_deg"] for r in drift])
    sig_move = np.array([r["centre_sigma_mm"] for r in drift])
    assert np.all(rot_err < 4 * sig_rot + 0.03) and np.all(move_err < 4 * sig_move + 0.3), (rot_err, move_err)
    for r in drift:
        assert all(0 < r[k] < 1.0 for k in ("rotation_sigma_deg", "centre_sigma_mm", "lens_edge_sigma_px"))
    text = format_calibration_summary(rep)
    assert "moved from the factory file" in text and text.count("cam") >= 6
