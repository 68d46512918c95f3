"""panok sfm: the rendered sequence, the virtual views, panoramas.csv and trajectory errors, the rig
refinement's geometry, and a short sequence end to end through the CLI (rig views against COLMAP's recipe)."""
import warnings

import cv2
import numpy as np
import pycolmap
import pytest
from scipy.spatial.transform import Rotation

import panok_cv as pk
from panok_cv.cli import main
from panok_cv.datasets import simulate_room
from panok_cv.datasets.sequence import Scene, render_sequence, write_sequence, loop_poses, ROOM_HI
from panok_cv.geometry import pano
from panok_cv.models.equirect import EquirectModel
from panok_cv.poses import (align_sim3, poses_csv_text, read_poses_csv, trajectory_errors, write_poses_csv,
                            centre_of)
from panok_cv.views import build_views, recipe_rotations, View, view_rays, view_pixels
from panok_adapters.colmap.rig_refinement import _inverse_lens, refined_view, refined_pixels
from panok_cv.models.ladybug_rig import lens_mismatch

SMALL = (1024, 512)


# ---- the renderer --------------------------------------------------------------------------------
def test_rays_of_panorama_pixels_pass_through_the_points_the_simulator_puts_there(rng):
    head = simulate_room(3).head
    p = rng.normal(size=(4000, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(0.8, 6.0, (4000, 1))
    q = head.pano_from_head(p)
    ok = np.all(np.isfinite(q), axis=1)
    own = head.owner(pano.sphere_from_pano(q[ok], head.image_size, radius=1.0))
    # the pixel's owner must be the camera the point went through: compare with each camera's own image
    mine = np.array([np.allclose(head.pano_through_camera(p[ok][i:i + 1], own[i]), q[ok][i], atol=1e-6)
                     for i in range(len(own))])
    o, d = head.rays_from_pano(pano.sphere_from_pano(q[ok][mine], head.image_size, radius=1.0))
    x = p[ok][mine] - o
    miss = np.linalg.norm(x - np.sum(x * d, axis=1)[:, None] * d, axis=1)
    assert mine.mean() > 0.95 and miss.max() < 1e-6


def test_scene_hits_known_surfaces_and_the_texture_belongs_to_the_surface():
    scene = Scene(np.random.default_rng(0))
    R = np.diag([1.0, -1.0, -1.0])                       # a head at (0.3, 0.1, 1.45), its z looking down
    t = -R @ np.array([0.3, 0.1, 1.45])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], np.float32)   # up, down, east
    dist, face = scene.shade(np.zeros((3, 3), np.float32), d, R, t, np.zeros(3), hits=True)
    assert np.allclose(dist, [ROOM_HI[2] - 1.45, 1.45, ROOM_HI[0] - 0.3]) and list(face) == [5, 4, 1]
    # one ceiling point seen from two head poses gets the same grey value
    (R1, t1), (R2, t2) = loop_poses(np.random.default_rng(1), 2)
    X = np.array([0.7, -0.4, ROOM_HI[2]])
    values = []
    for R, t in ((R1, t1), (R2, t2)):
        c = -R.T @ t
        dh = (R @ (X - c))[None]
        out = np.zeros(1)
        scene.shade(np.zeros((1, 3), np.float32), (dh / np.linalg.norm(dh)).astype(np.float32), R, t, out)
        values.append(out[0])
    assert abs(values[0] - values[1]) < 1e-3 and 10 < values[0] < 245


# ---- views -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rig_model():
    room = simulate_room(4, image_size=SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        model, _ = pk.calibrate(room.control.p_world, room.control.q, SMALL, model="ladybug-rig")
    return model


def test_rig_views_are_central_cameras_of_the_model_inside_their_masks(rig_model):
    _, views = build_views(rig_model, "rig")
    assert [v.camera for v in views] == list(range(len(rig_model.layout.cameras)))
    for v in views:
        keep = v.mask.ravel() > 0
        rays = v.rays()[keep][::97] @ v.head_from_view.T
        near = rig_model.project_through_camera(v.centre + 1.5 * rays, v.camera)
        far = rig_model.project_through_camera(v.centre + 60.0 * rays, v.camera)
        mapped = v.panorama_map.reshape(-1, 2)[keep][::97]
        assert np.max(pano.wrapped_pixel_error(near, far, SMALL[0])) < 1e-6      # central from its centre
        assert np.max(pano.wrapped_pixel_error(near, mapped, SMALL[0])) < 1e-3
        assert np.all(rig_model.camera_of_pixel(mapped) == v.camera)            # masked to its own region


def test_a_panorama_mask_hides_what_it_covers_in_every_view(rig_model):
    mask = np.full(SMALL[::-1], 255, np.uint8)
    mask[int(0.75 * SMALL[1]):] = 0                               # the tripod: the bottom quarter
    for mode in ("rig", "colmap", "spherical"):
        _, plain = build_views(rig_model, mode)
        _, masked = build_views(rig_model, mode, panorama_mask=mask)
        for a, b in zip(plain, masked):
            v_pano = (a.panorama_map[..., 1] if a.panorama_map is not None else
                      np.broadcast_to(np.arange(SMALL[1])[:, None], a.mask.shape))
            low = v_pano > 0.75 * SMALL[1] + 1
            assert not np.any(b.mask[low]) and np.all(b.mask[~low & (v_pano < 0.75 * SMALL[1] - 2)] == a.mask[~low & (v_pano < 0.75 * SMALL[1] - 2)])


def test_recipe_views_keep_each_panorama_pixel_once_in_the_view_of_the_nearest_axis(rng):
    _, views = build_views(EquirectModel(SMALL), "colmap")
    assert len(views) == 12 and views[0].size == (256, 256)        # W/4 x H/2, as COLMAP's recipe
    q = rng.uniform([0, 0], [SMALL[0], SMALL[1]], (3000, 2))
    d = pano.sphere_from_pano(q, SMALL, radius=1.0)
    axes = np.array([R[:, 2] for R in recipe_rotations()])
    cos = np.sort(d @ axes.T, axis=1)
    clear = cos[:, -1] - cos[:, -2] > 0.02                            # not on a boundary between two views
    kept = []
    for v in views:
        local = d @ v.head_from_view
        front = local[:, 2] > 0
        xy = v.pixels(np.where(front[:, None], local, 1.0))
        inside = front & np.all((xy >= 0) & (xy <= np.array(v.size) - 1), axis=1)
        ij = np.round(xy[inside]).astype(int)
        k = np.zeros(len(d), bool)
        k[inside] = v.mask[ij[:, 1], ij[:, 0]] > 0
        kept.append(k)
    kept = np.array(kept)
    assert np.all(kept[:, clear].sum(axis=0) <= 1)
    equator = clear & (np.abs(d[:, 1]) < 0.5)                         # within 30 deg of the horizon: covered
    assert np.all(kept[:, equator].sum(axis=0) == 1)
    held = clear & kept.any(axis=0)
    assert np.all(np.argmax(kept[:, held], axis=0) == np.argmax(d[held] @ axes.T, axis=1))


@pytest.mark.parametrize("model_name, params", [("OPENCV_FISHEYE", None), ("PINHOLE", None), ("SIMPLE_PINHOLE", None)])
def test_view_pixels_agree_with_pycolmap_cameras(model_name, params, rng):
    v = View("v", model_name, (300.0, 300.0) if model_name == "SIMPLE_PINHOLE" else (300.0, 310.0), (200.5, 180.25),
             (400, 360), np.eye(3), np.zeros(3), None, None)
    cam = pycolmap.Camera.create_from_model_id(1, getattr(pycolmap.CameraModelId, model_name), 300.0, 400, 360)
    cam.params = v.colmap_params()
    xy = rng.uniform(0, 360, (200, 2))
    ours = view_rays(model_name, v.focal, v.principal, xy)
    theirs = np.asarray(cam.cam_ray_from_img(xy + 0.5))
    theirs /= np.linalg.norm(theirs, axis=1, keepdims=True)
    assert np.max(np.abs(ours - theirs)) < 1e-9
    assert np.max(np.abs(view_pixels(model_name, v.focal, v.principal, ours) - xy)) < 1e-7


def test_panorama_frame_is_colmaps_equirectangular_frame(rng):
    cam = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.EQUIRECTANGULAR, 0.0, *SMALL)
    q = rng.uniform([0, 5], [SMALL[0], SMALL[1] - 5], (300, 2))
    theirs = np.asarray(cam.cam_ray_from_img(q + 0.5))
    theirs /= np.linalg.norm(theirs, axis=1, keepdims=True)
    assert np.max(np.abs(pano.sphere_from_pano(q, SMALL, radius=1.0) - theirs)) < 1e-9


# ---- poses ------------------------------------------------------------------------------------------
def _random_poses(rng, n):
    return [(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3)) for _ in range(n)]


def test_panoramas_csv_round_trip_and_refusals(tmp_path, rng):
    poses = _random_poses(rng, 3)
    poses[1] = None
    write_poses_csv(tmp_path / "p.csv", ["a.png", "b.png", "c.png"], poses)
    names, back = read_poses_csv(tmp_path / "p.csv")
    assert names == ["a.png", "b.png", "c.png"] and back[1] is None
    for p, b in ((poses[0], back[0]), (poses[2], back[2])):
        assert np.allclose(p[0], b[0], atol=1e-8) and np.allclose(p[1], b[1], atol=1e-8)
    text = (tmp_path / "p.csv").read_text().splitlines()
    assert text[0] == "name,registered,qw,qx,qy,qz,tx,ty,tz" and text[2] == "b.png,0,,,,,,,"
    (tmp_path / "bad.csv").write_text(text[0] + "\na.png,1,2,0,0,0,0,0,0\n")
    with pytest.raises(pk.errors.FileFormatError, match="unit quaternion"):
        read_poses_csv(tmp_path / "bad.csv")


def test_sim3_and_trajectory_errors_against_a_known_transform(rng):
    truth = _random_poses(rng, 8)
    s, W, t = 2.5, Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), np.array([1.0, -2.0, 0.5])
    est = []   # the same poses in a world x_est = W^T (x_true - t) / s, scaled by 1/s
    for R, tt in truth:
        c = centre_of((R, tt))
        ce = W.T @ (c - t) / s
        Re = R @ W
        est.append((Re, -Re @ ce))
    ss, WW, t2 = align_sim3([centre_of(p) for p in est], [centre_of(p) for p in truth])
    assert np.isclose(ss, s) and np.allclose(WW, W) and np.allclose(t2, t)
    e = trajectory_errors(est, truth)
    assert e["centre_rms_m"] < 1e-9 and e["rotation_rms_deg"] < 1e-6 and np.isclose(e["scale"], s)
    # a head frame turned in the head (R -> G R) and a lever arm leave relative rotations alone
    G = Rotation.from_rotvec([0.002, -0.001, 0.003]).as_matrix()
    p = np.array([0.003, 0.0, -0.002])
    turned = [(G @ R, G @ (tt - p)) for R, tt in truth]     # head origin moved by p in the head
    e = trajectory_errors(turned, truth)
    assert e["rotation_rms_deg"] < 1e-6 and e["centre_rms_m"] > 1e-4
    assert e["centre_rms_lever_m"] < 1e-8 and np.isclose(e["lever_arm_m"], np.linalg.norm(p), rtol=1e-3)


# ---- rig refinement geometry ---------------------------------------------------------------------
def _moved_keypoints_read(view, g, step):
    """Keypoints of ``view`` (every ``step``-th kept pixel), where the refinement g moves them, the source
    pixels the view maps them to before, and those the refined view maps the moved ones to (an exact
    bilinear read of its map: cv2.remap rounds to 1/32 px)."""
    new = refined_view(view, g, view.lens_frame)
    ij = np.argwhere(view.mask > 0)[::step]
    xy = ij[:, ::-1].astype(float)
    moved = refined_pixels(view, xy, g, view.lens_frame)
    before = view.panorama_map[ij[:, 0], ij[:, 1]]
    i0 = np.clip(np.floor(moved).astype(int), 0, np.array(view.size) - 2)
    f = moved - i0
    m = new.panorama_map.astype(np.float64)
    after = ((1 - f[:, :1]) * (1 - f[:, 1:]) * m[i0[:, 1], i0[:, 0]] + f[:, :1] * (1 - f[:, 1:]) * m[i0[:, 1], i0[:, 0] + 1] +
             (1 - f[:, :1]) * f[:, 1:] * m[i0[:, 1] + 1, i0[:, 0]] + f[:, :1] * f[:, 1:] * m[i0[:, 1] + 1, i0[:, 0] + 1])
    inside = np.all((moved > 1) & (moved < np.array(view.size) - 2), axis=1)
    return new, inside, before, after


G = np.array([1e-3, -5e-4, 2e-4, 0.001, 0.0, -0.002, 0.004, -0.01])


def test_lens_correction_inverts_and_moved_keypoints_sample_the_same_panorama_pixel(rig_model, rng):
    d = rng.normal(size=(500, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.max(np.abs(_inverse_lens(lens_mismatch(d, 0.004, -0.01), 0.004, -0.01) - d)) < 1e-12
    _, views = build_views(rig_model, "rig")
    v, g = views[1], G
    assert np.array_equal(v.lens_frame, rig_model.head_from_sensor(v.camera)[0])
    new, inside, before, after = _moved_keypoints_read(v, g, 211)
    assert inside.mean() > 0.95
    # reading the map bilinearly is exact to ~0.01 px away from the poles (there u turns fast)
    off_pole = inside & (np.abs(before[:, 1] - SMALL[1] / 2) < 0.35 * SMALL[1])
    assert off_pole.sum() > 100
    assert np.max(pano.wrapped_pixel_error(before[off_pole], after[off_pole], SMALL[0])) < 0.01
    assert np.allclose(new.centre, v.centre + g[3:6])


def test_a_refined_raw_view_samples_the_raw_image_where_its_moved_keypoints_came_from():
    """The raw route's refinement re-samples the raw images through the file's splines (the view's own
    ``sample``): a keypoint moved into the refined view reads the raw pixel it was found at."""
    from panok_cv.factory import read_ladybug_calibration
    from panok_cv.heads import factory_file
    from panok_cv.views import raw_views
    cal = read_ladybug_calibration(factory_file("ladybug5p"))
    views = raw_views(cal, [(256, 308)] * len(cal.cameras))
    for v in views[::3]:
        assert np.array_equal(v.lens_frame, cal.cameras[v.camera].head_from_camera)
        new, inside, before, after = _moved_keypoints_read(v, G, 37)
        ok = inside & np.all(before >= 0, axis=1) & np.all(after >= 0, axis=1)
        assert ok.sum() > 300 and ok.mean() > 0.9
        assert np.max(np.linalg.norm(before[ok] - after[ok], axis=1)) < 0.01
        assert np.allclose(new.centre, v.centre + G[3:6]) and not np.allclose(new.head_from_view, v.head_from_view)


# ---- end to end -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    d = tmp_path_factory.mktemp("sequence")
    seq = render_sequence(seed=5, n_panoramas=4, image_size=SMALL)
    write_sequence(seq, d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        assert main(["calibrate", str(d / "control.csv"), "--image-size", "1024x512", "-o", str(d / "model.json"),
                     "--model", "ladybug-rig"]) == 0
    return d, seq


def _sfm(d, seq, out, *extra):
    args = ["sfm", str(d / "model.json")] + [str(d / n) for n in seq.names] + ["-o", str(out), "--max-features", "3000"]
    return main(args + list(extra))


def test_sfm_rig_views_register_every_panorama_metric_and_beat_colmaps_recipe(sequence, tmp_path):
    d, seq = sequence
    assert _sfm(d, seq, tmp_path / "rig") == 0
    assert _sfm(d, seq, tmp_path / "colmap", "--views", "colmap") == 0
    names, rig = read_poses_csv(tmp_path / "rig" / "panoramas.csv")
    _, base = read_poses_csv(tmp_path / "colmap" / "panoramas.csv")
    _, truth = read_poses_csv(d / "poses.csv")
    assert names == seq.names and all(p is not None for p in rig)
    e_rig, e_base = trajectory_errors(rig, truth), trajectory_errors(base, truth)
    assert e_rig["centre_rms_m"] < 0.001 and e_rig["rotation_rms_deg"] < 0.03        # 0.2 mm, 0.009 deg here
    assert abs(e_rig["scale"] - 1.0) < 0.05                     # metric with no control point in the sequence
    # COLMAP's recipe on the same panoramas: 1.5 mm, 0.12 deg here
    assert 2 * e_rig["centre_rms_m"] < e_base["centre_rms_m"] and 2 * e_rig["rotation_rms_deg"] < e_base["rotation_rms_deg"]
    assert (tmp_path / "rig" / "model-refined.json").exists() and not (tmp_path / "colmap" / "model-refined.json").exists()
    refined = pk.load_model(tmp_path / "rig" / "model-refined.json")
    assert refined.name == "ladybug-rig"
    report = (tmp_path / "rig" / "report.md").read_text()
    assert "4 of 4" in report and "metric" in report and "mean reprojection error" in report


def _assert_same_sfm_outputs(a, b):
    """Two ``panok sfm`` output folders of one input, one run in this process and one with the per-panorama
    stages on Dask: the same files; the database's cameras, images, rigs, frames, keypoints and descriptors
    equal (read through pycolmap: SQLite's pages depend on the order rows were written); images/ and
    masks/ byte for byte (runs without the rig refinement: refined, they are rendered through each
    run's refined rig, which carries the mapping's noise); the head poses relative to the first panorama
    within 2e-3 (rotation entries; metres, after the scales' ratio). COLMAP's mapping itself is multi-threaded and not reproducible
    from one run to the next even on one database in one process: usually the poses differ by ~1e-7, but
    one fresh-clone run in a few triangulated one point more (1962 against 1961) and the poses moved by
    3e-4, and another started from a different pair (1962 against 1949 points), which puts COLMAP's world
    frame (its gauge: the first pair's) elsewhere; and a fresh-clone run's two mappings found metric
    scales 1 % apart (the rig views' centimetre baselines set the scale: the rig accuracy test allows
    5 %). So the features are compared exactly, the poses relative to each other (what the
    reconstruction determines) to COLMAP's own repeatability, their translations after the two
    scales' ratio (within the 5 %), not the bytes of sparse/."""
    import filecmp
    from pathlib import Path
    a, b = Path(a), Path(b)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    rendered = [f for f in files if f.parts[0] in ("images", "masks")]
    assert rendered
    differ = [f for f in rendered if not filecmp.cmp(a / f, b / f, shallow=False)]
    assert not differ, differ
    with pycolmap.Database.open(str(a / "database.db")) as da, pycolmap.Database.open(str(b / "database.db")) as db:
        for table in ("cameras", "rigs", "frames"):
            assert [str(x) for x in getattr(da, f"read_all_{table}")()] == \
                   [str(x) for x in getattr(db, f"read_all_{table}")()], table
        images = [(i.image_id, i.name, i.camera_id, i.frame_id) for i in da.read_all_images()]
        assert images == [(i.image_id, i.name, i.camera_id, i.frame_id) for i in db.read_all_images()]
        for image_id, *_ in images:
            assert np.array_equal(da.read_keypoints(image_id), db.read_keypoints(image_id))
            assert np.array_equal(da.read_descriptors(image_id).data, db.read_descriptors(image_id).data)
    (names_a, poses_a), (names_b, poses_b) = read_poses_csv(a / "panoramas.csv"), read_poses_csv(b / "panoramas.csv")
    assert names_a == names_b
    assert [p is None for p in poses_a] == [p is None for p in poses_b]
    (ra, ta), (rb, tb) = [_relative_to_first(poses) for poses in (poses_a, poses_b)]
    scale = np.sum(ta * tb) / np.sum(tb * tb)          # the metric scale each mapping found, relative
    assert np.allclose(ra, rb, atol=2e-3) and abs(scale - 1.0) < 0.05, scale
    assert np.allclose(ta, scale * tb, atol=2e-3)


def _relative_to_first(poses):
    """Each registered panorama's head pose in the first registered one's head frame (head_i_from_head_0):
    free of the reconstruction's gauge, metric in rig views."""
    registered = [p for p in poses if p is not None]
    r0, t0 = registered[0]
    relative = [(r @ r0.T, t - r @ r0.T @ t0) for r, t in registered]
    return np.array([r for r, _ in relative]), np.array([t for _, t in relative])


def test_a_central_model_goes_through_perspective_views(sequence, tmp_path):
    d, seq = sequence
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        assert main(["calibrate", str(d / "control.csv"), "--image-size", "1024x512", "-o", str(tmp_path / "eq.json"),
                     "--model", "equirect"]) == 0
    args = ["sfm", str(tmp_path / "eq.json")] + [str(d / n) for n in seq.names]
    assert main(args + ["-o", str(tmp_path / "out"), "--max-features", "2000", "--matcher", "exhaustive"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    assert "views: perspective (12 per panorama)" in report and "4 of 4" in report and "arbitrary" in report
    assert main(args + ["-o", str(tmp_path / "no"), "--views", "rig"]) == 2          # no physical cameras
    assert main(args + ["-o", str(tmp_path / "no"), "--refine-rig"]) == 2            # nothing to refine
    assert not (tmp_path / "no").exists()


def test_panoramas_csv_agrees_with_the_sparse_model_read_by_pycolmap_and_a_cluster_writes_the_same(sequence, tmp_path):
    """panoramas.csv against the sparse model; then the per-panorama stages (views, masks, SIFT) as Dask
    tasks on a LocalCluster of 2 real worker processes, the features written into the database by the
    driver: the same images, masks and database features, byte for byte, as in this process (the image
    ids fixed before any feature), and the same head poses within COLMAP's own run-to-run noise
    (test_batch runs remap on 1 and 2 workers)."""
    d, seq = sequence
    assert _sfm(d, seq, tmp_path / "out", "--no-refine-rig") == 0
    assert _sfm(d, seq, tmp_path / "local2", "--scheduler", "local", "--workers", "2", "--no-refine-rig") == 0
    _assert_same_sfm_outputs(tmp_path / "out", tmp_path / "local2")
    assert "| views and features |" in (tmp_path / "local2" / "report.md").read_text()
    assert "| features |" in (tmp_path / "out" / "report.md").read_text()
    rec = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse"))
    assert rec.num_rigs() >= 1 and rec.num_frames() >= 4 and rec.num_reg_images() == 4 * 6
    _, poses = read_poses_csv(tmp_path / "out" / "panoramas.csv")
    # each camera's pose is a fixed transform of the panorama's head pose, the same in every frame
    for cam in ("cam0", "cam3"):
        offsets = []
        for name, (R, t) in zip(seq.names, poses):
            m = rec.find_image_with_name(f"{cam}/{name}").cam_from_world().matrix()
            H = np.eye(4)
            H[:3, :3], H[:3, 3] = R, t
            C = np.eye(4)
            C[:3] = m
            offsets.append(C @ np.linalg.inv(H))
        assert np.max(np.abs(np.array(offsets) - offsets[0])) < 1e-6
    assert not (tmp_path / "out" / "model-refined.json").exists()
    assert (tmp_path / "out" / "database.db").exists() and (tmp_path / "out" / "images" / "cam0").is_dir()


def test_sfm_bad_input_exits_2_and_writes_nothing(sequence, tmp_path, capsys):
    d, seq = sequence
    model, panos = str(d / "model.json"), [str(d / n) for n in seq.names]
    (tmp_path / "not-an-image.png").write_text("hello")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((100, 200), np.uint8))
    (tmp_path / "a-file").write_text("x")
    cases = {"unreadable": [model, panos[0], str(tmp_path / "not-an-image.png")],
             "missing": [model, panos[0], str(tmp_path / "nope.png")],
             "wrong size": [model, panos[0], str(tmp_path / "small.png")],
             "one panorama": [model, panos[0]],
             "mask size": [model] + panos[:2] + ["--mask", str(tmp_path / "small.png")],
             "views": [model] + panos[:2] + ["--views", "cube"],
             "scheduler": [model] + panos[:2] + ["--scheduler", "nowhere"],
             "workers": [model] + panos[:2] + ["--workers", "0"],
             "workers of a cluster": [model] + panos[:2] + ["--scheduler", "none", "--workers", "2"]}
    for what, args in cases.items():
        out = tmp_path / f"out-{what.replace(' ', '-')}"
        assert main(["sfm"] + args + ["-o", str(out)]) == 2, what
        assert not out.exists(), what
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, (what, err)
    assert main(["sfm", model] + panos[:2] + ["-o", str(tmp_path / "a-file")]) == 2
    assert (tmp_path / "a-file").read_text() == "x"
    assert main(["sfm", str(d / "check.csv")] + panos[:2] + ["-o", str(tmp_path / "o")]) == 2


def test_sfm_without_a_reconstruction_exits_3_and_keeps_the_old_output(sequence, tmp_path, capsys):
    d, _ = sequence
    grey = []
    for k in range(2):
        grey.append(tmp_path / f"grey{k}.png")
        cv2.imwrite(str(grey[-1]), np.full(SMALL[::-1], 128, np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    assert main(["sfm", str(d / "model.json")] + [str(g) for g in grey] + ["-o", str(out)]) == 3
    assert "sfm failed" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grey0.png", "grey1.png", "out"]
