"""panok head import: the model of a head's stitched panoramas from its factory file alone, against an
exact stitcher of the file written here from the reader's raw projections (independent of the model's
code), and the model's exports and SfM views."""
import json
import subprocess
import sys

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.geometry import pano, wrapped_pixel_error
from panok_cv.heads import factory_file

CONF = factory_file("ladybug5p")
SIZE = (2048, 1024)


def exact_stitcher(cal, p_head, radius, rule):
    """Panorama pixels (N, 2) where an exact stitcher of the file shows head-frame points (NaN: nowhere):
    camera k sees p at the raw pixel of its ray from the real centre c_k, the stitcher puts that pixel at
    the ray's point P on the sphere, and shows it there if k owns P: of the cameras whose raw image holds
    P, the nearest axis (rule "centre": from each camera's centre; "origin": from the head origin).
    The first owning camera in the file's order wins (a point seen twice)."""
    C, axes = np.array([c.centre for c in cal.cameras]), cal.axes
    q = np.full((len(p_head), 2), np.nan)
    for k in range(len(C)):
        u = p_head - C[k]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        b = u @ C[k]
        P = C[k] + (-b + np.sqrt(b * b - C[k] @ C[k] + radius ** 2))[:, None] * u
        holds = np.zeros((len(P), len(C)), bool)
        score = np.empty((len(P), len(C)))
        for j, cam in enumerate(cal.cameras):
            uv = cam.project_raw(P)
            holds[:, j] = np.all(np.isfinite(uv), axis=1) & cam.in_raw_image(uv)
            towards = P - (C[j] if rule == "centre" else 0.0)
            score[:, j] = towards @ axes[j] / np.linalg.norm(towards, axis=1)
        owner = np.argmax(np.where(holds, score, -np.inf), axis=1)
        take = holds[:, k] & (owner == k) & np.isnan(q[:, 0])
        q[take] = pano.pano_from_head(P[take], SIZE)
    return q


@pytest.fixture(scope="module")
def cal():
    return pk.read_ladybug_calibration(CONF)


@pytest.mark.parametrize("radius", [None, 5.0])
def test_the_imported_model_is_the_exact_stitcher_of_the_file(cal, radius):
    m = pk.import_head(CONF, SIZE, sphere_radius=radius)
    r = cal.stitch_radius_m if radius is None else radius
    assert m.name == "ladybug-rig" and m.stitch_radius == pytest.approx(r)
    np.testing.assert_allclose(np.concatenate([m.rvec, m.tvec]), 0.0)
    rng = np.random.default_rng(4)
    d = rng.normal(size=(12000, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.0, 30.0, (12000, 1))
    q_model = m.project_head(p)
    for rule in ("centre", "origin"):       # the model's seam rule; a vendor's stitcher may use the other
        q_exact = exact_stitcher(cal, p, r, rule)
        shown = np.all(np.isfinite(q_exact), axis=1)
        assert 0.85 < shown.mean() < 0.95                           # all but the nadir
        err = wrapped_pixel_error(q_model[shown], q_exact[shown], SIZE[0])
        if rule == "centre":
            assert np.max(err) < 1e-6                               # the same stitcher, to rounding
        else:   # the rules differ by the parallax of the centres (6 cm) at the sphere: a thin band at seams
            assert np.mean(err > 0.1) < 0.002 and np.percentile(err, 99.9) < 0.1
    # what no camera shows is out of the model's domain but at the edge of the nadir's hole, where the
    # layout's lens (the equidistant fit to the splines, a few px off at the sensor's edge) decides
    assert np.mean(m.in_domain(p[~shown])) < 0.005


def test_panok_head_import_writes_a_model_whose_exports_and_views_work(cal, tmp_path):
    out = tmp_path / "head.json"
    r = subprocess.run([sys.executable, "-m", "panok_cv.cli", "head", "import", str(CONF), "-o", str(out),
                        "--image-size", "4096x2048"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = pk.load_model(out)
    assert m.image_size == (4096, 2048) and len(m.layout.cameras) == 6 and m.control is None
    np.testing.assert_allclose([c.centre for c in m.layout.cameras], [c.centre for c in cal.cameras])
    col = subprocess.run([sys.executable, "-m", "panok_cv.cli", "export", "colmap", str(out), "-o",
                          str(tmp_path / "colmap")], capture_output=True, text=True)
    assert col.returncode == 0, col.stderr
    import pycolmap
    rig = pycolmap.Reconstruction(str(tmp_path / "colmap" / "rig"))
    assert len(rig.cameras) == 6 and len(rig.points3D) == 0
    assert len(json.loads((tmp_path / "colmap" / "rig_config.json").read_text())[0]["cameras"]) == 6
    mr = subprocess.run([sys.executable, "-m", "panok_cv.cli", "export", "mrcal", str(out), "-o",
                         str(tmp_path / "head.cameramodel")], capture_output=True, text=True)
    assert mr.returncode == 0 and "central approximation" in (tmp_path / "head.cameramodel").read_text()
    from panok_cv.views import build_views
    mode, views = build_views(m, "auto")
    assert mode == "rig" and [v.camera for v in views] == list(range(6))
    for bad in (["--image-size", "2048"], ["--sphere-radius", "-2"]):
        r = subprocess.run([sys.executable, "-m", "panok_cv.cli", "head", "import", str(CONF), "-o",
                            str(tmp_path / "bad.json"), *bad], capture_output=True, text=True)
        assert r.returncode == 2 and not (tmp_path / "bad.json").exists() and "Traceback" not in r.stderr
