"""What a new user meets with the README in hand: help, headers, seams, outputs, the README's own code."""
import re
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ux")
    room = pk.datasets.ladybug2_room()
    pk.io.write_points_csv(d / "control.csv", ["id", "X", "Y", "Z", "u", "v"], room.control.ids,
                           np.column_stack([room.control.p_world, room.control.q]))
    pk.io.write_points_csv(d / "check.csv", ["id", "X", "Y", "Z", "u", "v", "u_true", "v_true"], room.check.ids,
                           np.column_stack([room.check.p_world, room.check.q, room.check.q_true]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        assert main(["calibrate", str(d / "control.csv"), "--image-size", "2048x1024", "-o", str(d / "rig.json"),
                     "--model", "ladybug-rig"]) == 0
    return d, room


def test_readme_python_blocks_run_as_written(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", pk.PanokWarning)
            exec(compile(code, "README.md", "exec"), {})


def test_help_lists_models_defaults_and_parameters(capsys):
    r = subprocess.run([sys.executable, "-m", "panok_cv.cli", "calibrate", "--help"], capture_output=True, text=True)
    for name in pk.model_names():
        assert name in r.stdout
    r = subprocess.run([sys.executable, "-m", "panok_cv.cli", "remap", "--help"], capture_output=True, text=True)
    assert "(default 90)" in " ".join(r.stdout.split()) and "(default 0)" in r.stdout
    assert main(["calibrate", "--list-params", "ladybug-rig"]) == 0
    out = capsys.readouterr().out
    assert "cam0.rx" in out and "inv_stitch_radius" in out and "50 intrinsic parameters" in out
    assert main(["calibrate", "--list-params", "equirect"]) == 0
    assert "0 intrinsic parameters" in capsys.readouterr().out


def test_headers_in_any_case(tmp_path, files):
    d, room = files
    text = (d / "control.csv").read_text().replace("id,X,Y,Z,u,v", "ID,x,y,z,U,V")
    (tmp_path / "c.csv").write_text(text)
    t = pk.io.read_points_csv(tmp_path / "c.csv", ("X", "Y", "Z", "u", "v"))
    np.testing.assert_array_equal(t.array("X", "Y", "Z"), room.control.p_world.round(6))


def test_project_writes_shown_and_camera(tmp_path, files):
    d, room = files
    assert main(["project", str(d / "rig.json"), str(d / "check.csv"), "-o", str(tmp_path / "px.csv")]) == 0
    lines = (tmp_path / "px.csv").read_text().splitlines()
    assert lines[0] == "id,u,v,shown,camera"
    t = pk.io.read_points_csv(tmp_path / "px.csv", ("u", "v", "shown", "camera"))
    m = pk.load_model(d / "rig.json")
    p_head = m.head_from_world(room.check.p_world)
    np.testing.assert_array_equal(t.columns["camera"], m.camera_of_point(p_head))
    np.testing.assert_array_equal(t.columns["shown"], m.in_domain(p_head))
    assert set(np.unique(t.columns["camera"])) == set(range(6))
    # a central model has no cameras: no camera column
    assert main(["calibrate", str(d / "control.csv"), "--image-size", "2048x1024", "-o", str(tmp_path / "e.json"),
                 "--model", "equirect"]) == 0
    assert main(["project", str(tmp_path / "e.json"), str(d / "check.csv"), "-o", str(tmp_path / "pe.csv")]) == 0
    assert (tmp_path / "pe.csv").read_text().splitlines()[0] == "id,u,v,shown"


def test_evaluate_uses_truth_columns_and_draws_the_seams(tmp_path, files, capsys):
    d, room = files
    assert main(["evaluate", str(d / "rig.json"), str(d / "check.csv"), "-o", str(tmp_path / "ev")]) == 0
    out = capsys.readouterr().out
    assert "against their true pixels" in out
    m = pk.load_model(d / "rig.json")
    e = pk.geometry.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q_true, 2048)
    rms = float(out.split("RMS ")[1].split(" px")[0])
    assert rms == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=1e-3)
    seams = cv2.imread(str(tmp_path / "ev" / "seams.png"))
    assert seams is not None and seams.shape[1] > 500
    noisy = tmp_path / "noisy.csv"
    pk.io.write_points_csv(noisy, ["id", "X", "Y", "Z", "u", "v"], room.check.ids,
                           np.column_stack([room.check.p_world, room.check.q]))
    assert main(["evaluate", str(d / "rig.json"), str(noisy)]) == 0
    assert "against their observed pixels" in capsys.readouterr().out


def test_remap_seams_outlines_the_camera_regions(tmp_path, files):
    d, _ = files
    pano = np.full((1024, 2048, 3), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "p.png"), pano)
    assert main(["remap", str(d / "rig.json"), str(tmp_path / "p.png"), "-o", str(tmp_path / "out"), "--seams"]) == 0
    img = cv2.imread(str(tmp_path / "out" / "p_seams.png"))
    red = np.all(img == [0, 0, 255], axis=2)
    m = pk.load_model(d / "rig.json")
    cams = pk.remap.panorama_cameras(m)
    edge = np.zeros(cams.shape, bool)
    edge[:, :-1] |= cams[:, :-1] != cams[:, 1:]
    edge[:-1] |= cams[:-1] != cams[1:]
    np.testing.assert_array_equal(red, edge)
    assert 1000 < red.sum() < 0.05 * red.size
    assert main(["remap", str(tmp_path / "e.json") if (tmp_path / "e.json").exists() else str(d / "rig.json"),
                 str(tmp_path / "p.png"), "-o", str(tmp_path / "o2")]) == 0


def test_missing_image_is_one_line_without_opencv_noise(tmp_path, files):
    d, _ = files
    r = subprocess.run([sys.executable, "-m", "panok_cv.cli", "remap", str(d / "rig.json"), str(tmp_path / "no.png"),
                        "-o", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "WARN" not in r.stderr and "findDecoder" not in r.stderr
    assert [ln for ln in r.stderr.splitlines() if "skipped" in ln] == [f"panok: skipped {tmp_path / 'no.png'}: no such file"]


def test_uncertainty_colours_span_the_bulk_not_the_poles():
    from panok_cv.plots import colour_norm
    values = np.concatenate([np.random.default_rng(0).uniform(0.05, 0.5, 10000), [800.0, 1000.0]])
    norm = colour_norm(values)
    assert norm.vmax < 1.0 and norm.vmin > 0.04          # the two huge values are clipped, not the scale
    assert 0.3 < norm(0.15) < 0.7                        # the bulk of the map spans the colours


def test_colmap_export_notes_the_central_approximation(tmp_path, files, capsys):
    d, _ = files
    assert main(["export", "colmap", str(d / "rig.json"), "-o", str(tmp_path / "col")]) == 0
    err = capsys.readouterr().err
    assert "central approximation" in err and "rig" in err
