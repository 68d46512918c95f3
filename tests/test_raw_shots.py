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


def test_panok_sfm_raw_reconstructs_rendered_raw_shots_metrically(tmp_path):
    """panok sfm --raw: four rendered raw shots of a drifted Ladybug5+ (raw images at 1/4 of the sensor)
    into a COLMAP reconstruction with the file's six real cameras as the rig: every shot registered, the
    head's trajectory metric (scale within 3 %) and within 2 mm and 0.15 deg of the truth (the rig is the
    file's, the truth drifted from it by up to 0.2 deg and 2 mm a camera); bad input refused."""
    from panok_cv.poses import read_poses_csv, trajectory_errors
    data = tmp_path / "shots"
    run = lambda *a: subprocess.run([sys.executable, "-m", "panok_cv.cli", *a], capture_output=True, text=True)
    r = run("dataset", "ladybug5p-shots", "-o", str(data), "--panoramas", "4", "--size", "256x128")
    assert r.returncode == 0, r.stderr
    shots = [str(data / f"shot_{k:02d}") for k in range(4)]
    r = run("sfm", "--raw", str(data / "ladybug.conf"), *shots, "-o", str(tmp_path / "sfm"))
    assert r.returncode == 0, r.stderr
    _, truth = read_poses_csv(data / "poses.csv")
    names, est = read_poses_csv(tmp_path / "sfm" / "panoramas.csv")
    assert names == [f"shot_{k:02d}.png" for k in range(4)]
    e = trajectory_errors(est, truth)
    assert e["registered"] == 4 and abs(e["scale"] - 1) < 0.03
    assert e["centre_rms_m"] < 0.002 and e["rotation_rms_deg"] < 0.15, e
    import pycolmap
    rec = pycolmap.Reconstruction(str(tmp_path / "sfm" / "sparse"))
    assert len(rec.cameras) == 6 and rec.num_reg_images() == 24
    for bad, why in (([shots[0]], "at least 2"), ([shots[0], str(tmp_path / "none")], "not a folder")):
        r = run("sfm", "--raw", str(data / "ladybug.conf"), *bad, "-o", str(tmp_path / "bad"))
        assert r.returncode == 2 and why in r.stderr and not (tmp_path / "bad").exists()
    r = run("sfm", "--raw", str(data / "ladybug.conf"), *shots, "-o", str(tmp_path / "bad"), "--views", "rig")
    assert r.returncode == 2 and "--views" in r.stderr
