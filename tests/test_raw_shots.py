"""Rendered raw shots of a drifted Ladybug5+ from its real factory file (panok dataset ladybug5p-shots),
and panok stitch of them against the renderer's own stitched panorama."""
import subprocess
import sys

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.datasets.raw_shots import render_raw_shots

SIZE = (512, 256)


@pytest.fixture(scope="module")
def shots():
    return render_raw_shots(seed=3, n_shots=1, reduction=4, image_size=SIZE)


def test_a_raw_pixels_true_ray_comes_back_to_it_through_the_truths_forward_map(shots):
    """FactoryHead.true_rays (raw pixel -> the drifted camera's ray) inverts the truth's forward map of
    images_from_head (a point -> its angle off the drifted camera, rescaled by the lens drift -> the file's
    lens): a point 3 m along a pixel's true ray comes back to that raw pixel."""
    head = shots.head
    for i, cam in enumerate(head.calibration.cameras):
        true = head.true_cameras[i]
        uv = np.random.default_rng(i).uniform([400, 300], [2000, 1700], (200, 2))
        o, d = head.true_rays(i, uv)
        np.testing.assert_allclose(o, np.broadcast_to(true.centre, o.shape))
        d_cam = (o + 3.0 * d - true.centre) @ true.head_from_camera
        theta = np.arctan2(np.hypot(d_cam[:, 0], d_cam[:, 1]), d_cam[:, 2]) * (1.0 + true.lens_scale)
        psi = np.arctan2(d_cam[:, 1], d_cam[:, 0])
        d_file = np.column_stack([np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi), np.cos(theta)])
        np.testing.assert_allclose(cam.project_raw(cam.centre + d_file @ cam.head_from_camera.T), uv, atol=0.2)


def test_stitching_the_raw_shot_gives_the_renderers_panorama(shots):
    cal = shots.head.calibration
    raws = shots.raws[0]
    assert [r.shape for r in raws] == [(616, 512)] * 6
    pano = shots.panoramas[0].astype(float)
    blur = lambda img: cv2.blur(img.astype(float), (5, 5))
    for radius, expect in ((None, "same"), (2.0, "different")):
        out = pk.stitch(cal, raws, SIZE, sphere_radius=radius, blend_px=0)   # the file's falloff undone
        both = (out.image[:, :, 3] > 0) & (pano > 0)
        inner = cv2.erode(both.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        diff = np.abs(blur(out.image[:, :, 0]) - blur(pano))[inner]
        if expect == "same":   # interpolation (raw at 1/4 of the sensor, panorama pixels 2x2 rays) and noise
            assert inner.mean() > 0.8 and np.median(diff) < 1.0 and np.percentile(diff, 99) < 8.0
        else:                  # stitched on another sphere: the seams' parallax shows
            assert np.percentile(diff, 99) > 15.0


def test_panok_dataset_ladybug5p_shots_writes_what_panok_stitch_reads(tmp_path):
    out = tmp_path / "shots"
    run = lambda *a: subprocess.run([sys.executable, "-m", "panok_cv.cli", *a], capture_output=True, text=True)
    r = run("dataset", "ladybug5p-shots", "-o", str(out), "--panoramas", "1", "--reduction", "8", "--size", "256x128")
    assert r.returncode == 0, r.stderr
    raws = [str(out / "shot_00" / f"cam{i}.png") for i in range(6)]
    assert all(cv2.imread(p, cv2.IMREAD_UNCHANGED).shape == (308, 256) for p in raws)
    assert (out / "pano_00.png").exists() and (out / "poses.csv").exists() and (out / "truth.json").exists()
    r = run("stitch", str(out / "ladybug.conf"), *raws, "-o", str(tmp_path / "p.png"), "--size", "256x128")
    assert r.returncode == 0, r.stderr
    r = run("dataset", "ladybug5p-shots", "-o", str(tmp_path / "bad"), "--reduction", "0")
    assert r.returncode == 2 and not (tmp_path / "bad").exists()


def _rig_rotation_errors_deg(rig_from_camera, truth):
    """Per camera k > 0, the angle (deg) between its rotation relative to camera 0 in ``rig_from_camera``
    (head_from_camera matrices) and in the truth's."""
    rel = lambda R: [R[k].T @ R[0] for k in range(1, len(R))]
    return np.array([np.rad2deg(np.linalg.norm(cv2.Rodrigues(a @ b.T)[0]))
                     for a, b in zip(rel(rig_from_camera), rel(truth))])


def test_panok_sfm_raw_reconstructs_rendered_raw_shots_metrically_and_finds_the_heads_drift(tmp_path, capsys):
    """panok sfm --raw: four rendered raw shots of a drifted Ladybug5+ (raw images at 1/4 of the sensor)
    into a COLMAP reconstruction with the file's six real cameras as the rig, refined on the sequence:
    every shot registered, the head's trajectory metric (scale within 3 %) and within 1 mm and 0.01 deg of
    the truth (the truth drifted from the file by up to 0.2 deg and 2 mm a camera: the file's rig alone
    leaves 0.05 deg); the refined rig's cameras (relative to camera 0) within 0.03 deg of the truth's, which
    is 0.1-0.45 deg from the file's; bad input refused."""
    import json
    from panok_cv.factory.calibration import UPRIGHT_FROM_CAMERA
    from panok_cv.poses import read_poses_csv, trajectory_errors
    from panok_cv.cli import main
    data = tmp_path / "shots"
    assert main(["dataset", "ladybug5p-shots", "-o", str(data), "--panoramas", "4", "--size", "256x128"]) == 0
    shots = [str(data / f"shot_{k:02d}") for k in range(4)]
    assert main(["sfm", "--raw", str(data / "ladybug.conf"), *shots, "-o", str(tmp_path / "sfm")]) == 0
    _, truth = read_poses_csv(data / "poses.csv")
    names, est = read_poses_csv(tmp_path / "sfm" / "panoramas.csv")
    assert names == [f"shot_{k:02d}.png" for k in range(4)]
    e = trajectory_errors(est, truth)
    assert e["registered"] == 4 and abs(e["scale"] - 1) < 0.03
    assert e["centre_rms_m"] < 0.001 and e["rotation_rms_deg"] < 0.01, e
    import pycolmap
    rec = pycolmap.Reconstruction(str(tmp_path / "sfm" / "sparse"))
    assert len(rec.cameras) == 6 and rec.num_reg_images() == 24
    (rig,) = rec.rigs.values()
    view_from_rig = {rig.ref_sensor_id.id: np.eye(3)}
    view_from_rig.update({s.id: t.rotation.matrix() for s, t in rig.non_ref_sensors.items()})
    camera_of = {im.camera_id: int(im.name.split("/")[0][3:]) for im in rec.images.values()}
    refined = np.empty((6, 3, 3))
    for cid, R in view_from_rig.items():      # a view is its camera turned upright: camera = view U
        refined[camera_of[cid]] = R.T @ UPRIGHT_FROM_CAMERA
    truth_rig = np.array([c["head_from_camera"] for c in json.loads((data / "truth.json").read_text())["cameras"]])
    factory = np.array([c.head_from_camera for c in pk.read_ladybug_calibration(data / "ladybug.conf").cameras])
    drift, left = _rig_rotation_errors_deg(factory, truth_rig), _rig_rotation_errors_deg(refined, truth_rig)
    assert drift.min() > 0.1 and left.max() < 0.03, (drift, left)     # 0.12-0.44 deg -> under 0.01 here
    assert "## Rig refinement" in (tmp_path / "sfm" / "report.md").read_text()
    capsys.readouterr()
    for bad, why in (([shots[0]], "at least 2"), ([shots[0], str(tmp_path / "none")], "not a folder")):
        assert main(["sfm", "--raw", str(data / "ladybug.conf"), *bad, "-o", str(tmp_path / "bad")]) == 2
        assert why in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main(["sfm", "--raw", str(data / "ladybug.conf"), *shots, "-o", str(tmp_path / "bad"),
                 "--views", "rig"]) == 2
    assert "--views" in capsys.readouterr().err
