"""Maps from initUndistortRectifyMap, applied with cv2.remap to a synthetic panorama with drawn targets,
put each target where the model projects it; `panok remap` writes the views and reports bad images."""
import warnings

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.batch import MANIFEST
from panok_cv.cli import main
from panok_cv.maps import MAP_TOLERANCE_PX, MapView, cell_corners, exact_map
from panok_cv.remap import view_rotation, perspective_matrix, view_maps

DEPTH = 3.0


@pytest.fixture(scope="module")
def models():
    room = pk.datasets.ladybug2_room()
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        for name in ("equirect", "ladybug-rig", "kmeans-grid"):
            out[name] = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=name)[0]
    return out


def _targets(rng, n=60):
    v = rng.normal(size=(n, 3))
    v[:, 1] *= 0.5  # mostly away from the poles
    return DEPTH * v / np.linalg.norm(v, axis=1, keepdims=True)


def _draw(size, q, sigma=1.5):
    w, h = size
    img = np.zeros((h, w), np.float32)
    r = int(4 * sigma) + 1
    for u, v in q:
        us, vs = np.arange(int(u) - r, int(u) + r + 2), np.arange(int(v) - r, int(v) + r + 2)
        uu, vv = np.meshgrid(us, vs)
        blob = np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma ** 2)).astype(np.float32)
        ok = (vv >= 0) & (vv < h)
        img[vv[ok], np.mod(uu[ok], w)] += blob[ok]
    return img


def _centroid(img, q, r=6):
    h, w = img.shape
    u0, v0 = int(round(q[0])), int(round(q[1]))
    us, vs = np.arange(u0 - r, u0 + r + 1), np.arange(v0 - r, v0 + r + 1)
    uu, vv = np.meshgrid(us, vs)
    patch = img[np.clip(vv, 0, h - 1), np.mod(uu, w)]
    patch = np.clip(patch - 0.02, 0, None)
    return np.array([np.sum(patch * uu), np.sum(patch * vv)]) / np.sum(patch)


def _away_from_seams(m, p_head, radius=0.03):
    """Targets whose neighbourhood (+-radius rad) one camera owns: across a rig seam the corrected image
    jumps by the parallax between two cameras (physical), so a blob on a seam is cut."""
    if m.name != "ladybug-rig":
        return np.ones(len(p_head), bool)
    own = m._owners_for(p_head)
    ok = np.ones(len(p_head), bool)
    r = np.linalg.norm(p_head, axis=1, keepdims=True)
    for axis in np.eye(3):
        for sgn in (-1, 1):
            moved = p_head + sgn * radius * r * np.cross(p_head / r, axis)
            ok &= m._owners_for(moved) == own
    return ok


def _isolated(q, min_dist=14.0):
    d = np.linalg.norm(q[:, None] - q[None], axis=2) + np.eye(len(q)) * 1e9
    return d.min(axis=1) > min_dist


@pytest.mark.parametrize("name", ["equirect", "ladybug-rig"])
def test_corrected_panorama_puts_targets_where_the_model_says(name, models, rng):
    m = models[name]
    p_head = _targets(rng)
    raw = m.project_head(p_head)
    ideal = pk.geometry.pano_from_sphere(p_head, m.image_size)
    ok = _isolated(raw) & (np.abs(ideal[:, 1] - 511.5) < 400) & m.in_domain(p_head) & _away_from_seams(m, p_head)
    img = _draw(m.image_size, raw[ok])
    map1, map2 = m.initUndistortRectifyMap(None, None, m.image_size, cv2.CV_32FC1, depth=DEPTH)
    out = cv2.remap(img, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    found = np.array([_centroid(out, q) for q in ideal[ok]])
    err = pk.geometry.wrapped_pixel_error(found, ideal[ok], m.image_size[0])
    assert ok.sum() > 20 and np.max(err) < 0.5, np.max(err)
    # the CV_16SC2 maps agree
    m16a, m16b = m.initUndistortRectifyMap(None, None, m.image_size, cv2.CV_16SC2, depth=DEPTH)
    out16 = cv2.remap(img, m16a, m16b, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    found16 = np.array([_centroid(out16, q) for q in ideal[ok]])
    assert np.max(pk.geometry.wrapped_pixel_error(found16, ideal[ok], m.image_size[0])) < 0.5


@pytest.mark.parametrize("name", ["equirect", "ladybug-rig"])
def test_perspective_view_puts_targets_where_the_model_says(name, models, rng):
    m = models[name]
    size = (800, 800)
    K = perspective_matrix(size, 100.0)
    R = view_rotation(130.0, 20.0)
    p_head = _targets(rng, 400)
    cam = p_head @ R.T
    front = cam[:, 2] > 0
    expected = (cam[front] @ K.T)[:, :2] / cam[front][:, 2:3]
    inside = np.all((expected > 15) & (expected < 785), axis=1)
    p_vis, expected = p_head[front][inside], expected[inside]
    raw = m.project_head(p_vis)
    ok = _isolated(raw) & _isolated(expected) & m.in_domain(p_vis) & _away_from_seams(m, p_vis)
    img = _draw(m.image_size, raw[ok])
    map1, map2 = m.initUndistortRectifyMap(R, K, size, cv2.CV_32FC1, depth=DEPTH)
    out = cv2.remap(img, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    found = np.array([_centroid(out, q) for q in expected[ok]])
    err = np.hypot(*(found - expected[ok]).T)
    assert ok.sum() >= 8 and np.max(err) < 0.5, np.max(err)
    # undistortPoints agrees with the maps
    np.testing.assert_allclose(m.undistortPoints(raw[ok], R, K, depth=DEPTH).reshape(-1, 2), expected[ok], atol=1e-6)


def test_remap_command_skips_unreadable_images(tmp_path, models):
    m = models["equirect"]
    pk.save_model(m, tmp_path / "m.json")
    pano = (np.random.default_rng(1).uniform(0, 255, (1024, 2048, 3))).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), pano)
    cv2.imwrite(str(tmp_path / "b.png"), pano[:, :, ::-1])
    (tmp_path / "broken.png").write_bytes(b"not an image")
    out = tmp_path / "out"
    code = main(["remap", str(tmp_path / "m.json"), str(tmp_path / "a.png"), str(tmp_path / "broken.png"),
                 str(tmp_path / "b.png"), "-o", str(out), "--view", "cube", "--size", "256x256"])
    assert code == 2   # the contract's batch rule: every good image written, the bad ones named, exit 2
    names = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)   # and the log of the images done
    assert len(names) == 12 and "a_front.png" in names and "b_down.png" in names and (out / MANIFEST).exists()
    assert not any(n.startswith("broken") for n in names)
    assert main(["remap", str(tmp_path / "m.json"), str(tmp_path / "a.png"), "-o", str(tmp_path / "eq")]) == 0
    assert cv2.imread(str(tmp_path / "eq" / "a.png")).shape == (1024, 2048, 3)
    assert len(view_maps(m, "cube", size=(64, 64))) == 6


def test_a_process_makes_a_jobs_maps_once_for_every_batch_of_the_same_model_and_options(tmp_path, models):
    """A worker (or a script) running several batches of one model and options makes their maps once:
    a new job of the same work finds them (the same arrays, equal to the view's maps); other options or
    another model make their own; the process keeps the last MAPS_KEPT."""
    import pickle
    from panok_cv import remap
    m = models["equirect"]
    first = remap.RemapJob(m, tmp_path / "a", view="perspective", size=(64, 48))
    maps, _ = first.maps()
    again = pickle.loads(pickle.dumps(remap.RemapJob(m, tmp_path / "b", view="perspective", size=(64, 48))))
    assert again.maps()[0] is maps      # another output folder, shipped to a worker: the same work
    (_, m1, m2), = view_maps(m, "perspective", size=(64, 48))
    assert np.array_equal(maps[0][1], m1) and np.array_equal(maps[0][2], m2)
    other = remap.RemapJob(m, tmp_path / "a", view="perspective", size=(64, 48), yaw=10.0)
    assert other.maps()[0] is not maps and not np.array_equal(other.maps()[0][0][1], m1)
    for yaw in range(remap.MAPS_KEPT):
        remap.RemapJob(models["ladybug-rig"], tmp_path, view="perspective", size=(32, 24), yaw=float(yaw)).maps()
    assert len(remap._MADE) == remap.MAPS_KEPT and first.key not in remap._MADE


def _exact_map(m, R, P, size, depth):
    """Every pixel through the model's projection (maps.exact_map)."""
    w, h = size
    Kinv = None if P is None else np.linalg.inv(P)
    view = MapView(w, h, Kinv, np.eye(3) if R is None else R)
    return exact_map(m, view, m._depth(depth))


def _assert_map_equals_exact(m, R, P, size, depth):
    """The map within MAP_TOLERANCE_PX of the exact one at every pixel, in plain panorama pixels (du wrapped
    across the seam), the poles included; NaN where the exact map is NaN."""
    fast = m.initUndistortRectifyMap(R, P, size, cv2.CV_32FC1, depth=depth)
    exact = _exact_map(m, R, P, size, depth)
    assert np.array_equal(np.isnan(fast[0]), np.isnan(exact[0]))
    err = np.hypot(pk.geometry.wrap_du(fast[0].astype(float) - exact[0], m.image_size[0]), fast[1] - exact[1])
    assert np.nanmax(err) <= MAP_TOLERANCE_PX, (size, depth, np.nanmax(err))
    return fast


@pytest.mark.parametrize("name", ["equirect", "ladybug-rig", "kmeans-grid"])
def test_maps_equal_exact_maps(name, models):
    m = models[name]
    K = perspective_matrix((640, 480), 100.0)
    for R, P, size in [(None, None, m.image_size), (view_rotation(-60.0, 35.0), K, (640, 480)),
                       (None, None, (1024, 512)),                         # upright, another size than the model's
                       (view_rotation(180.0, -20.0), K, (640, 480)),      # looking back: the panorama's seam inside
                       (view_rotation(10.0, 85.0), K, (640, 480)),        # at the zenith
                       (view_rotation(30.0, 50.0), None, (1024, 512))]:   # a turned panorama: the poles inside
        _assert_map_equals_exact(m, R, P, size, DEPTH)


def test_rig_maps_interpolate_most_cells(models):
    """The interpolation path is taken: at the stitching sphere most of a corrected panorama's cells are
    proven inside one camera and filled (the rest exact)."""
    m = models["ladybug-rig"]
    X, Y = cell_corners(m.image_size[0]), cell_corners(m.image_size[1])
    view = MapView(*m.image_size, None, np.eye(3))
    one = m.one_camera_cells(view, m.default_depth(), X, Y)
    assert 0.7 < np.mean(one >= 0) < 1.0          # seams are never proven: exact there
    assert set(np.unique(one[one >= 0])) == set(range(len(m.layout.cameras)))


@pytest.mark.parametrize("head, seed, options", [("ladybug5p", 21, {}),
                                                 ("ladybug2", 31, dict(offset_m=0.08, stitch_radius_m=5.0))])
def test_rig_maps_equal_exact_maps_at_seams_corners_and_junctions(head, seed, options):
    """Where a sensor's edge meets a seam the seam has a corner that can reach into a map cell between
    its samples, and at a junction of three cameras the seam margin is not smooth: both once put map
    pixels through the wrong camera (6-14 px off). A Ladybug5+ room and a wide-offset Ladybug2 room,
    an upright panorama at the stitching sphere and a steep perspective view."""
    from panok_cv.datasets import simulate_room
    from panok_cv.models.ladybug_rig import LadybugRigModel
    room = simulate_room(seed, head=head, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size).model
    _assert_map_equals_exact(m, None, None, m.image_size, None)
    _assert_map_equals_exact(m, view_rotation(30.0, -70.0), perspective_matrix((640, 480), 100.0), (640, 480), None)


@pytest.mark.parametrize("name", ["ladybug-rig", "kmeans-grid"])
def test_wide_steep_view_map_equals_exact_map(name):
    """A 150 deg view pitched 80 deg: curvatures of opposite signs along the two axes, where an error
    peaks at a cell's edges (the edge midpoints are checked for that); kmeans-grid's lookup has kinks."""
    room = pk.datasets.ladybug2_room()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=name)[0]
    _assert_map_equals_exact(m, view_rotation(-90.0, 80.0), perspective_matrix((300, 200), 150.0), (300, 200), 4.0)


def _turned_panorama_map(size, degrees):
    """An independent exact map near the poles: the W x H panorama seen through a rotation by ``degrees``
    about the x axis (numpy's trigonometry, not the kernels'), at every pixel (h, w, 2)."""
    w, h = size
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    lon, lat = ((uu + 0.5) / w - 0.5) * 2 * np.pi, ((vv + 0.5) / h - 0.5) * np.pi
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)
    c, s = np.cos(np.deg2rad(degrees)), np.sin(np.deg2rad(degrees))
    e = d @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]).T
    return np.stack([w * (np.arctan2(e[..., 0], e[..., 2]) / (2 * np.pi) + 0.5) - 0.5,
                     h * (np.arctan2(e[..., 1], np.hypot(e[..., 0], e[..., 2])) / np.pi + 0.5) - 0.5], axis=-1)


def test_map_cells_near_the_poles_interpolate_directions():
    """Near a panorama's poles its longitude is 1 / cos(lat) as sensitive to a direction, so a map there
    curves in pixels and its cells fail the pixels' bilinear rule; a panorama's cells pass as their
    corners' directions interpolated (kernels.maps.fill, ``panorama``), within the tolerance of the
    exact map at every pixel, except around the pole itself (refused: its corners spread around it)."""
    from panok_cv.kernels import maps as map_kernel
    size, tol = (2048, 1024), MAP_TOLERANCE_PX
    exact = _turned_panorama_map(size, 0.4)
    X, Y = cell_corners(size[0]), cell_corners(size[1])
    xs = np.empty(2 * len(X) - 1, np.int64)
    xs[0::2], xs[1::2] = X, (X[:-1] + X[1:]) // 2
    ys = np.empty(2 * len(Y) - 1, np.int64)
    ys[0::2], ys[1::2] = Y, (Y[:-1] + Y[1:]) // 2
    samples = np.ascontiguousarray(exact[np.ix_(ys, xs)])
    ok = np.ones((len(Y) - 1, len(X) - 1), bool)
    lat = np.rad2deg(((Y[:-1] + 4.5) / size[1] - 0.5) * np.pi)
    polar = (np.abs(lat) > 80) & (np.abs(lat) < 87)
    filled = {}
    for panorama in (False, True):
        mapx, mapy = np.full(size[::-1], np.nan, np.float32), np.full(size[::-1], np.nan, np.float32)
        filled[panorama] = np.empty(ok.shape, np.int8)
        map_kernel.fill(samples, xs, ys, ok, size, tol, True, panorama, mapx, mapy, filled[panorama])
        done = np.isfinite(mapx)
        err = np.hypot(pk.geometry.wrap_du(mapx[done] - exact[..., 0][done], size[0]), mapy[done] - exact[..., 1][done])
        assert err.max() <= tol, (panorama, err.max())
    assert np.mean(filled[False][polar] == 1) < 0.3           # the pixels' rule fails there ...
    assert np.mean(filled[True][polar] == 1) > 0.95           # ... their directions' passes
    assert np.mean(filled[True][~polar] == 1) >= np.mean(filled[False][~polar] == 1) > 0.9
