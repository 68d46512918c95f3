"""Bad input and failure (issue 9): clear errors, nothing lost, fuzzed."""
import json
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

import panok_cv as pk
from panok_cv.cli import main
from panok_cv.io import read_points_csv
from panok_cv.model_io import model_from_dict
from conftest import assert_same_text_and_numbers

HEADER = "id,X,Y,Z,u,v\n"


@pytest.fixture(scope="module")
def room():
    return pk.datasets.ladybug2_room()


@pytest.fixture(scope="module")
def good_csv(tmp_path_factory, room):
    d = tmp_path_factory.mktemp("good")
    pk.io.write_points_csv(d / "control.csv", ["id", "X", "Y", "Z", "u", "v"], room.control.ids,
                           np.column_stack([room.control.p_world, room.control.q]))
    return d / "control.csv"


@pytest.fixture(scope="module")
def good_model(tmp_path_factory, good_csv):
    d = tmp_path_factory.mktemp("model")
    assert main(["calibrate", str(good_csv), "--image-size", "2048x1024", "-o", str(d / "m.json"),
                 "--model", "equirect"]) == 0
    return d / "m.json"


def _rows(room, n=None, edit=None):
    lines = [HEADER]
    for i, (pid, p, q) in enumerate(zip(room.control.ids, room.control.p_world, room.control.q)):
        if n is not None and i >= n:
            break
        fields = [pid, *(repr(float(x)) for x in p), *(repr(float(x)) for x in q)]
        if edit:
            fields = edit(i, fields)
        lines.append(",".join(fields) + "\n")
    return "".join(lines)


def _case_files(tmp, room, good_model):
    """name -> (argv builder, expected words in the message)."""
    cases = {}

    def write(name, data):
        p = tmp / name
        (p.write_bytes if isinstance(data, bytes) else p.write_text)(data)
        return p

    def calib(path, *extra, size="2048x1024"):
        return ["calibrate", str(path), "--image-size", size, "-o", str(tmp / "out.json"), *extra]

    cases["missing file"] = (calib(tmp / "nope.csv"), ["nope.csv", "no such file"])
    cases["empty file"] = (calib(write("empty.csv", "")), ["empty"])
    cases["binary file"] = (calib(write("bin.csv", b"id,X\x00\x01\x02")), ["binary"])
    cases["non-UTF-8"] = (calib(write("latin.csv", HEADER.encode() + b"C1,1,2,3,4,5\xe9\n")), ["UTF-8"])
    cases["missing columns"] = (calib(write("cols.csv", "id,X,Y,u,v\nC1,1,2,3,4\n")), ["missing column", "Z"])
    cases["non-numeric"] = (calib(write("nonnum.csv", _rows(room, edit=lambda i, f: f if i != 3 else f[:2] + ["abc"] + f[3:]))),
                            ["line 5", "column Y", "abc"])
    cases["NaN"] = (calib(write("nan.csv", _rows(room, edit=lambda i, f: f if i != 2 else f[:4] + ["nan"] + f[5:]))),
                    ["line 4", "column u", "finite"])
    cases["inf"] = (calib(write("inf.csv", _rows(room, edit=lambda i, f: f if i != 2 else f[:1] + ["inf"] + f[2:]))),
                    ["column X", "finite"])
    cases["blank coordinate"] = (calib(write("blank.csv", _rows(room, edit=lambda i, f: f if i != 1 else f[:3] + [""] + f[4:]))),
                                 ["line 3", "column Z"])
    cases["duplicate ids"] = (calib(write("dup.csv", _rows(room, edit=lambda i, f: ["C001"] + f[1:] if i == 5 else f))),
                              ["duplicate id", "C001"])
    cases["too few points"] = (calib(write("few.csv", _rows(room, n=5)), "--model", "dlt"), ["at least 6"])
    flat = _rows(room, edit=lambda i, f: f[:3] + ["1.5"] + f[4:])
    cases["coplanar"] = (calib(write("flat.csv", flat), "--model", "dlt"), ["coplanar"])
    cases["malformed size"] = (calib(write("ok1.csv", _rows(room)), size="2048by1024"), ["--image-size", "WIDTHxHEIGHT"])
    cases["not 2:1"] = (calib(write("ok2.csv", _rows(room)), size="2048x1000"), ["2:1"])
    cases["pixel outside"] = (calib(write("out.csv", _rows(room, edit=lambda i, f: f if i != 7 else f[:4] + ["5000"] + f[5:]))),
                              ["C008", "outside"])
    cases["unknown model"] = (calib(write("ok3.csv", _rows(room)), "--model", "fisheye9"), ["fisheye9", "expected one of"])
    cases["too many clusters"] = (calib(write("ok4.csv", _rows(room, n=30)), "--model", "kmeans-grid", "--clusters", "25"),
                                  ["clusters", "25"])
    good = json.loads(Path(good_model).read_text())
    cases["corrupt model"] = (["project", str(write("corrupt.json", "{not json")), str(write("obj.csv", _rows(room))),
                               "-o", str(tmp / "px.csv")], ["corrupt"])
    cases["truncated model"] = (["project", str(write("trunc.json", Path(good_model).read_text()[:200])),
                                 str(tmp / "obj.csv"), "-o", str(tmp / "px.csv")], ["truncated"])
    newer = dict(good, format_version=99)
    cases["newer format"] = (["project", str(write("newer.json", json.dumps(newer))), str(tmp / "obj.csv"),
                              "-o", str(tmp / "px.csv")], ["format_version 99", "newer"])
    cases["unwritable output"] = (["calibrate", str(tmp / "ok1.csv"), "--image-size", "2048x1024", "-o",
                                   str(tmp / "ok1.csv" / "dir" / "m.json"), "--model", "equirect"], ["is a file"])
    # project reads X, Y, Z only: a NaN in u is no concern of it, a NaN in Z is
    nan_z = write("nanz.csv", _rows(room, edit=lambda i, f: f if i != 2 else f[:3] + ["nan"] + f[4:]))
    cases["project NaN object"] = (["project", str(good_model), str(nan_z), "-o", str(tmp / "px.csv")],
                                   ["line 4", "column Z", "finite"])
    # every control point on one plane (Z = 1.0), the default model (auto): refused before any fit
    cases["all on one plane, auto"] = (calib(write("plane.csv", _rows(room, edit=lambda i, f: f[:3] + ["1.0"] + f[4:]))),
                                       ["coplanar", "92"])
    cases["impossible clusters, auto"] = (calib(tmp / "ok1.csv", "--clusters", "500"), ["--clusters 500", "at most"])
    cases["five points, auto"] = (calib(write("five.csv", _rows(room, n=5))), ["5 control points", "at least"])
    cases["--fix for dlt"] = (calib(tmp / "ok1.csv", "--model", "dlt", "--fix", "nope"), ["dlt does not take --fix"])
    cases["--robust for dlt"] = (calib(tmp / "ok1.csv", "--model", "dlt", "--robust"), ["dlt does not take --robust"])
    cases["--fix for equirect"] = (calib(tmp / "ok1.csv", "--model", "equirect", "--fix", "nope"),
                                   ["equirect does not take --fix"])
    cases["--fix matching nothing, auto"] = (calib(tmp / "ok1.csv", "--fix", "nope"), ["--fix", "nope", "no parameter"])
    cases["--clusters for the rig"] = (calib(tmp / "ok1.csv", "--model", "ladybug-rig", "--clusters", "8"),
                                       ["ladybug-rig does not take --clusters"])
    (tmp / "folder.json").mkdir(exist_ok=True)
    cases["calibrate -o a folder"] = (["calibrate", str(tmp / "ok1.csv"), "--image-size", "2048x1024", "-o",
                                       str(tmp / "folder.json"), "--model", "equirect"], ["is a folder"])
    cases["project -o a folder"] = (["project", str(good_model), str(tmp / "obj.csv"), "-o", str(tmp / "folder.json")],
                                    ["is a folder"])
    cases["semicolons"] = (calib(write("semi.csv", _rows(room).replace(",", ";"))), ["missing column", "semicolon"])
    cases["calibrate without -o"] = (["calibrate", str(tmp / "ok1.csv"), "--image-size", "2048x1024"], ["-o", "required"])
    return cases


CASE_NAMES = ["missing file", "empty file", "binary file", "non-UTF-8", "missing columns", "non-numeric", "NaN", "inf",
              "blank coordinate", "duplicate ids", "too few points", "coplanar", "malformed size", "not 2:1",
              "pixel outside", "unknown model", "too many clusters", "corrupt model", "truncated model", "newer format",
              "unwritable output", "project NaN object", "all on one plane, auto", "impossible clusters, auto",
              "five points, auto", "--fix for dlt", "--robust for dlt", "--fix for equirect",
              "--fix matching nothing, auto", "--clusters for the rig", "calibrate -o a folder", "project -o a folder",
              "semicolons", "calibrate without -o"]


def test_every_case_runs(cases):
    """A case built but not listed never runs: the two lists are one."""
    assert sorted(cases[1]) == sorted(CASE_NAMES)


@pytest.fixture(scope="module")
def cases(tmp_path_factory, room, good_model):
    tmp = tmp_path_factory.mktemp("bad")
    return tmp, _case_files(tmp, room, good_model)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_cli_bad_input(name, cases):
    tmp, table = cases
    argv, words = table[name]
    for f in ("out.json", "px.csv"):
        (tmp / f).unlink(missing_ok=True)
    r = subprocess.run([sys.executable, "-m", "panok_cv.cli", *argv], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    # bad input is refused before any work: not even a progress line
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w.lower() in lines[0].lower(), (w, lines[0])
    assert not (tmp / "out.json").exists() and not (tmp / "px.csv").exists()
    assert not [p for p in tmp.iterdir() if p.name.endswith(".tmp")]


def test_existing_output_survives_a_failed_run(tmp_path, good_csv):
    out = tmp_path / "m.json"
    out.write_text("precious")
    bad = tmp_path / "bad.csv"
    bad.write_text("id,X,Y,Z,u,v\nC1,1,2,3,4,x\n")
    assert main(["calibrate", str(bad), "--image-size", "2048x1024", "-o", str(out)]) == 2
    assert out.read_bytes() == b"precious"


def test_api_errors_are_value_errors(room, tmp_path):
    p, q = room.control.p_world, room.control.q
    with pytest.raises(pk.InputError, match="2:1"):
        pk.calibrate(p, q, (2048, 1000))
    with pytest.raises(pk.UnknownModelError):
        pk.calibrate(p, q, (2048, 1024), model="nope")
    with pytest.raises(pk.DegenerateGeometryError, match="coplanar"):
        pk.calibrate(np.column_stack([p[:, :2], np.ones(len(p))]), q, (2048, 1024), model="dlt")
    with pytest.raises(pk.InputError, match="outside"):
        pk.calibrate(p, q + [0, 2000], (2048, 1024))
    with pytest.raises(pk.InputError, match="not finite"):
        pk.calibrate(np.where(np.arange(len(p))[:, None] == 3, np.nan, p), q, (2048, 1024))
    with pytest.raises(pk.InputError, match="clusters"):
        pk.calibrate(p[:20], q[:20], (2048, 1024), model="kmeans-grid", clusters=15)
    m = pk.model_class("equirect")((2048, 1024))
    with pytest.raises(pk.ShapeError, match=r"objectPoints"):
        m.projectPoints(np.zeros((4, 2)))
    with pytest.raises(pk.ShapeError, match="dtype"):
        m.projectPoints(np.array([["a", "b", "c"]]))
    for err in (pk.InputError, pk.ShapeError, pk.FileFormatError, pk.ModelFileError, pk.UnknownModelError,
                pk.DegenerateGeometryError):
        assert issubclass(err, ValueError) and issubclass(err, pk.PanokError)
    assert issubclass(pk.CalibrationError, RuntimeError)
    # batch calls return NaN for points a model cannot project, never raise
    q_nan, _ = m.projectPoints(np.array([[0.0, 0, 0], [0, 0, 1]]), jacobian=False)
    assert np.all(np.isnan(q_nan[0])) and np.all(np.isfinite(q_nan[1]))
    # a depth is a distance (it gave maps of NaN, or of points the rays do not reach), central models too
    non_central = pk.model_class("kmeans-grid")((2048, 1024))
    assert not non_central.central
    for model in (m, non_central):
        for depth in (0.0, -1.0, np.nan, np.inf, "far"):
            with pytest.raises(pk.InputError, match="depth"):
                model.initUndistortRectifyMap(None, None, (64, 32), cv2.CV_32FC1, depth=depth)
            with pytest.raises(pk.InputError, match="depth"):
                model.undistortPoints(np.array([[5.0, 7.0]]), depth=depth)
        assert np.all(np.isfinite(model.initUndistortRectifyMap(None, None, (64, 32), cv2.CV_32FC1, depth=2.5)[0]))


def test_non_convergence_is_exit_3(room, tmp_path, monkeypatch):
    import panok_cv.models.equirect as eq
    real = eq.refine
    monkeypatch.setattr(eq, "refine", lambda *a, **k: real(*a, **{**k, "max_nfev": 1}))
    rng = np.random.default_rng(0)
    scrambled = rng.permutation(room.control.q)
    with pytest.raises(pk.CalibrationError) as e:
        pk.calibrate(room.control.p_world, scrambled, (2048, 1024), model="equirect")
    assert np.isfinite(e.value.rms_px) and "check" in str(e.value)
    csv = tmp_path / "s.csv"
    pk.io.write_points_csv(csv, ["id", "X", "Y", "Z", "u", "v"], room.control.ids,
                           np.column_stack([room.control.p_world, scrambled]))
    assert main(["calibrate", str(csv), "--image-size", "2048x1024", "-o", str(tmp_path / "m.json"),
                 "--model", "equirect"]) == 3
    assert not (tmp_path / "m.json").exists()


def test_robust_survives_gross_errors_and_names_them(room):
    rng = np.random.default_rng(7)
    q = room.control.q.copy()
    bad = rng.choice(len(q), 9, replace=False)
    direction = rng.normal(size=(9, 2))
    q[bad] += direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(5, 50, (9, 1))
    q[:, 0] = np.mod(q[:, 0] + 0.5, 2048) - 0.5
    q[:, 1] = np.clip(q[:, 1], 0, 1023)
    ids = room.control.ids
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, rep = pk.calibrate(room.control.p_world, q, (2048, 1024), model="ladybug-rig", ids=ids, robust=True)
    named = set(rep["outliers"])
    assert {ids[i] for i in bad} <= named and len(named) <= 12
    e = pk.geometry.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q_true, 2048)
    assert np.sqrt(np.mean(e ** 2)) < 0.6
    with pytest.warns(pk.PanokWarning, match="far above the expected noise") as rec:
        pk.calibrate(room.control.p_world, q, (2048, 1024), model="ladybug-rig", ids=ids)
    worst = next(str(w.message) for w in rec if "far above the expected noise" in str(w.message))
    assert any(ids[i] in worst for i in bad)


def test_same_input_and_seed_give_identical_model_files(tmp_path, good_csv):
    for k in (1, 2):
        assert main(["calibrate", str(good_csv), "--image-size", "2048x1024", "-o", str(tmp_path / f"m{k}.json"),
                     "--seed", "5"]) == 0
    assert_same_text_and_numbers((tmp_path / "m1.json").read_text(), (tmp_path / "m2.json").read_text())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300),
                 st.lists(st.lists(st.sampled_from(["id", "X", "Y", "Z", "u", "v", "1", "-2.5", "nan", "", "x", "#",
                                                    "1e308", "1e999", "\"", "C1"]), max_size=8), max_size=6)
                 .map(lambda rows: "\n".join(",".join(r) for r in rows))))
def test_fuzz_csv_reader(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("fz") / "f.csv"
    (p.write_bytes if isinstance(data, bytes) else p.write_text)(data)
    try:
        t = read_points_csv(p, ("X", "Y", "Z", "u", "v"))
    except pk.FileFormatError:
        return
    arr = t.array("X", "Y", "Z", "u", "v")
    assert np.all(np.isfinite(arr)) and len(set(t.ids)) == len(t.ids)


@settings(max_examples=150, deadline=None)
@given(st.recursive(st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=10)),
                    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(st.sampled_from(
                        ["format_version", "model", "image_size", "parameters", "rvec", "tvec", "structure",
                         "control_points", "x"]), kids, max_size=6)), max_leaves=20))
def test_fuzz_model_loader(obj):
    """A model file either loads as a whole, usable model or is refused with ModelFileError."""
    try:
        m = model_from_dict(obj)
    except pk.ModelFileError:
        return
    assert isinstance(m, pk.CameraModel) and m.name == obj["model"]
    assert len(m.image_size) == 2 and all(isinstance(x, int) and x > 0 for x in m.image_size)
    assert m.rvec.shape == (3,) and m.tvec.shape == (3,) and np.all(np.isfinite(m.intrinsics))
    q, _ = m.projectPoints(np.array([[0.3, -0.2, 2.0]]), jacobian=False)
    assert q.shape == (1, 1, 2)


def test_spherical_pose_refuses_instead_of_recursing():
    """Bearings no pose can explain (here random, on one plane) used to recurse forever with -v."""
    from panok_cv.fitting import spherical_pose
    rng = np.random.default_rng(1)
    refused = 0
    for _ in range(120):
        p = rng.normal(size=(20, 3))
        p[:, 2] = 1.0
        v = rng.normal(size=(20, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        try:
            rvec, tvec = spherical_pose(p, v)
            assert np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))
        except pk.DegenerateGeometryError as e:
            assert "in front" in str(e)
            refused += 1
    assert refused > 0


def test_uv_swapped_in_half_the_rows_is_exit_3(room, tmp_path, capsys):
    """No model fits: exit 3 with a line that says so; no model file, no inf anywhere."""
    q = room.control.q.copy()
    rows = np.flatnonzero(q[:, 0] < 1023)[:44]   # swapped pixels that stay inside the image
    q[rows] = q[rows, ::-1]
    csv = tmp_path / "swapped.csv"
    pk.io.write_points_csv(csv, ["id", "X", "Y", "Z", "u", "v"], room.control.ids,
                           np.column_stack([room.control.p_world, q]))
    assert main(["calibrate", str(csv), "--image-size", "2048x1024", "-o", str(tmp_path / "m.json")]) == 3
    err = capsys.readouterr().err
    assert "no model fits" in err and "swapped" in err and "Traceback" not in err
    assert not (tmp_path / "m.json").exists()


def test_implausible_data_is_named(room):
    """Millimetres instead of metres, and an image size twice the panorama's, fit without error: the
    calibration says what is likely wrong."""
    p, q = room.control.p_world, room.control.q
    with pytest.warns(pk.PanokWarning, match="millimetres"):
        pk.calibrate(p * 1000.0, q, (2048, 1024), model="equirect")
    with pytest.warns(pk.PanokWarning, match="left half of the 4096x2048 image"):
        pk.calibrate(p, q, (4096, 2048), model="equirect")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", pk.PanokWarning)
        pk.calibrate(p, q, (2048, 1024), model="equirect")   # the good room: no such warning
    assert not [w for w in caught if "half of" in str(w.message) or "millimetres" in str(w.message)]


def test_auto_gives_each_option_to_the_models_that_take_it():
    from panok_cv.calibration import plan_fits
    plan, left_out = plan_fits(pk.model_names(), 92, {"robust": True, "clusters": 8, "fix": ("cam*.k1",)}, folds=5)
    assert left_out == {}
    assert plan["dlt"] == {} and plan["equirect"] == {"robust": True}
    assert plan["kmeans-grid"] == {"robust": True, "clusters": 8, "fix": ()}   # no kmeans-grid parameter is cam*.k1
    assert plan["ladybug-rig"] == {"robust": True, "fix": ("cam*.k1",)}
    with pytest.raises(pk.InputError, match="no candidate model takes --distance"):
        plan_fits(["equirect", "ladybug-rig"], 92, {"distance": "correlation"}, folds=5)
    # too few points for some candidates only: those are left out and named
    plan, left_out = plan_fits(pk.model_names(), 9, {}, folds=5)
    assert set(left_out) == {"kmeans-grid"} and "too few" in left_out["kmeans-grid"]
    assert set(plan) == set(pk.model_names()) - {"kmeans-grid"}
    with pytest.raises(pk.InputError, match="--clusters 4"):   # given, impossible: refused, not left out
        plan_fits(pk.model_names(), 9, {"clusters": 4}, folds=5)
    with pytest.raises(pk.DegenerateGeometryError, match="7 control points, at least 8 needed"):
        plan_fits(pk.model_names(), 7, {}, folds=5)


def test_outputs_one_rule(tmp_path, good_csv, good_model):
    """-o FILE: missing folders are created; -o DIR: created too; a folder where a file is wanted, or a
    file where a folder is wanted, is refused (exit 2) before any work."""
    deep = tmp_path / "a" / "b" / "m.json"
    assert main(["calibrate", str(good_csv), "--image-size", "2048x1024", "-o", str(deep), "--model", "equirect"]) == 0
    assert deep.exists()
    px = tmp_path / "c" / "px.csv"
    assert main(["project", str(good_model), str(good_csv), "-o", str(px)]) == 0 and px.exists()
    assert main(["export", "mrcal", str(good_model), "-o", str(tmp_path / "d" / "m.cameramodel")]) == 0
    assert main(["export", "mrcal", str(good_model), "-o", str(tmp_path / "a")]) == 2
    assert main(["export", "colmap", str(good_model), "-o", str(deep)]) == 2
    assert main(["evaluate", str(good_model), str(good_csv), "-o", str(deep)]) == 2
