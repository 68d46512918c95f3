"""The COLMAP and mrcal adapters, checked with pycolmap and mrcal themselves."""
import warnings

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.cli import main
from conftest import assert_same_text_and_numbers

import mrcal
import pycolmap   # hard dependencies: a missing one fails these tests, it does not skip them
from panok_adapters.colmap import (colmap_from_panok_pixels, panok_from_colmap_pixels, to_reconstruction,
                                   from_reconstruction, rig_reconstruction, write_reconstruction)


@pytest.fixture(scope="module")
def room():
    return pk.datasets.ladybug2_room()


@pytest.fixture(scope="module")
def equirect_exact(room):
    """An equirect model and noise-free observations it explains exactly."""
    m = pk.model_class("equirect")(room.image_size, [0.1, -1.2, 0.3], [0.2, 1.4, -0.1])
    q = m.project_world(room.control.p_world)
    m.control = {"ids": room.control.ids, "p_world": room.control.p_world, "q": q}
    return m


@pytest.fixture(scope="module")
def rig(room):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig",
                            ids=room.control.ids)
    return m


def test_pixel_convention_round_trip():
    q = np.array([[0.0, 0.0], [2047.0, 1023.0]])
    np.testing.assert_array_equal(colmap_from_panok_pixels(q), q + 0.5)
    np.testing.assert_array_equal(panok_from_colmap_pixels(colmap_from_panok_pixels(q)), q)


@pytest.mark.parametrize("text", [False, True])
def test_written_folder_loads_with_pycolmap(tmp_path, equirect_exact, text):
    write_reconstruction(equirect_exact, tmp_path, text=text)
    rec = pycolmap.Reconstruction(str(tmp_path))
    assert rec.num_cameras() == 1 and rec.num_images() == 1 and rec.num_rigs() == 1 and rec.num_frames() == 1
    assert rec.num_points3D() == 92
    assert rec.compute_mean_reprojection_error() < 1e-4   # noise-free points: explained exactly


def test_exported_points_carry_their_errors(rig):
    """The EQUIRECTANGULAR export of a non-central model stores each point's error (pycolmap used to show a
    mean of 0: none was stored) and says what it approximates."""
    from panok_adapters.colmap.export import central_approximation_note
    rec = to_reconstruction(rig)
    central = pk.model_class("equirect")(rig.image_size, rig.rvec, rig.tvec)
    ours = pk.geometry.wrapped_pixel_error(central.project_world(rig.control["p_world"]), rig.control["q"], 2048)
    # COLMAP weighs a spherical camera's errors its own way (away from the equator they come out a few %
    # smaller than the plain pixel difference): the same size, not the same number
    assert rec.compute_mean_reprojection_error() == pytest.approx(np.mean(ours), rel=0.1)
    assert np.mean(ours) > 1.0
    note = central_approximation_note(rig)
    assert "central approximation" in note and "DIR/rig/" in note and f"{np.sqrt(np.mean(ours ** 2)):.2f} px" in note


def test_pycolmap_projects_like_panok(room, equirect_exact):
    rec = to_reconstruction(equirect_exact)
    img = rec.images[1]
    cam = img.camera
    p_cam = np.array([img.cam_from_world() * x for x in room.check.p_world])
    q_colmap = cam.img_from_cam(p_cam)
    q_panok = equirect_exact.project_world(room.check.p_world)
    assert np.max(pk.geometry.wrapped_pixel_error(panok_from_colmap_pixels(q_colmap), q_panok, 2048)) < 1e-6
    back = from_reconstruction(rec)
    np.testing.assert_allclose(back.project_world(room.check.p_world), q_panok, atol=1e-9)


def test_pycolmap_recovers_the_exported_pose(equirect_exact):
    rec = to_reconstruction(equirect_exact)
    img = rec.images[1]
    xy = np.array([p.xy for p in img.points2D])
    xyz = np.array([rec.points3D[p.point3D_id].xyz for p in img.points2D])
    est = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, img.camera)
    assert est is not None
    np.testing.assert_allclose(est["cam_from_world"].matrix(), img.cam_from_world().matrix(), atol=1e-6)
    # a bundle adjustment with the points held constant keeps the pose. COLMAP's Ceres bundle adjuster
    # refuses tracks of one observation (one panorama sees each point once), so this is COLMAP's pose
    # refinement with the points and intrinsics fixed: the same problem for a single image.
    before = img.cam_from_world()
    refined = pycolmap.refine_absolute_pose(before, xy, xyz, np.ones(len(xy), bool), img.camera)
    np.testing.assert_allclose(refined["cam_from_world"].matrix(), before.matrix(), atol=1e-6)


def test_rig_export_generalized_pose(rig, tmp_path):
    rec, config, info = rig_reconstruction(rig)
    assert rec.num_cameras() == 6 and rec.num_images() == 6 and rec.num_rigs() == 1
    assert max(info["fisheye_fit_max_px"]) < 0.5
    pts2d, pts3d, idx, cams, cfr = [], [], [], [], []
    rig_obj = rec.rigs[1]
    for k, (iid, img) in enumerate(sorted(rec.images.items())):
        cams.append(img.camera)
        sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=img.camera_id)
        cfr.append(pycolmap.Rigid3d() if rig_obj.is_ref_sensor(sensor) else rig_obj.sensor_from_rig(sensor))
        for p in img.points2D:
            pts2d.append(p.xy)
            pts3d.append(rec.points3D[p.point3D_id].xyz)
            idx.append(k)
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = 1.0  # px; the data are noise-free
    est = pycolmap.estimate_and_refine_generalized_absolute_pose(np.array(pts2d), np.array(pts3d), idx, cfr, cams,
                                                                 estimation_options=ransac)
    assert est is not None
    truth = rec.frames[1].rig_from_world.matrix()
    np.testing.assert_allclose(est["rig_from_world"].matrix(), truth, atol=1e-6)
    # the rig's cameras reproduce what the model says each raw camera sees
    p_head = rig.head_from_world(rig.control["p_world"])
    own = rig._owners_for(p_head)
    for i, cam in enumerate(cams):
        R, c = rig.head_from_sensor(i)
        m = own == i
        q_colmap = cam.img_from_cam((p_head[m] - c) @ R)
        assert np.max(np.hypot(*(q_colmap - rig.raw_from_head(p_head[m], i)).T)) < 0.5
    # rig_config.json is what pycolmap reads
    write_reconstruction(rig, tmp_path)
    configs = pycolmap.read_rig_config(str(tmp_path / "rig_config.json"))
    assert len(configs) == 1 and len(configs[0].cameras) == 6
    assert pycolmap.Reconstruction(str(tmp_path / "rig")).num_images() == 6


def test_export_cli(tmp_path, rig):
    pk.save_model(rig, tmp_path / "rig.json")
    assert main(["export", "colmap", str(tmp_path / "rig.json"), "-o", str(tmp_path / "col")]) == 0
    assert (tmp_path / "col" / "rig_config.json").exists()
    assert main(["export", "mrcal", str(tmp_path / "rig.json"), "-o", str(tmp_path / "rig.cameramodel")]) == 0
    assert "best central approximation" in (tmp_path / "rig.cameramodel").read_text()


def test_mrcal_lonlat_round_trip(tmp_path, room, equirect_exact):
    from panok_adapters.mrcal import write_cameramodel, from_cameramodel
    path = tmp_path / "pano.cameramodel"
    write_cameramodel(equirect_exact, path)
    cm = mrcal.cameramodel(str(path))
    lens, intr = cm.intrinsics()
    assert lens == "LENSMODEL_LONLAT"
    rt = cm.rt_cam_ref() if hasattr(cm, "rt_cam_ref") else cm.extrinsics_rt_fromref()
    p_cam = mrcal.transform_point_rt(rt, np.ascontiguousarray(room.check.p_world))
    q = mrcal.project(p_cam, lens, intr)
    q_panok = equirect_exact.project_world(room.check.p_world)
    assert np.max(pk.geometry.wrapped_pixel_error(q, q_panok, 2048)) < 1e-6
    back = from_cameramodel(path)
    assert np.max(pk.geometry.wrapped_pixel_error(back.project_world(room.check.p_world), q_panok, 2048)) < 1e-6


def test_compare_lists_panok_and_mrcal_rows_reproducibly(tmp_path):
    room = pk.datasets.simulate_room(51, n_check=10)
    csv_path = tmp_path / "c.csv"
    pk.io.write_points_csv(csv_path, ["id", "X", "Y", "Z", "u", "v"], room.control.ids,
                           np.column_stack([room.control.p_world, room.control.q]))
    for out in ("a", "b"):
        assert main(["compare", str(csv_path), "--image-size", "2048x1024", "-o", str(tmp_path / out),
                     "--folds", "3", "--seed", "4"]) == 0
    import csv
    rows = list(csv.DictReader((tmp_path / "a" / "compare.csv").open()))
    names = [r["model"] for r in rows]
    assert set(pk.model_names()) <= set(names)
    assert any(n.startswith("mrcal LONLAT") for n in names) and any(n.startswith("mrcal splined") for n in names)
    assert all(np.isfinite(float(r["heldout_rms_px"])) for r in rows)
    strip = lambda text: "\n".join(ln.rsplit(",", 1)[0] for ln in text.splitlines())  # fit times differ run to run
    assert_same_text_and_numbers(strip((tmp_path / "a" / "compare.csv").read_text()),
                                 strip((tmp_path / "b" / "compare.csv").read_text()))
    assert (tmp_path / "a" / "compare.png").exists() and "mrcal" in (tmp_path / "a" / "compare.md").read_text()
