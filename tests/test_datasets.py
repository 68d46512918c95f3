import json
from importlib import resources

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.datasets import simulate_room, room_files_text, ladybug2_room, DEFAULT_SEED, LAYERS
from panok_cv.heads import from_ladybug_conf, ladybug5p, factory_file


def _csv_values(text):
    rows = [ln.split(",") for ln in text.splitlines() if ln and not ln.startswith("#")]
    return rows[0], [r[0] for r in rows[1:]], np.array([[float(x) for x in r[1:]] for r in rows[1:]])


def _assert_json_close(a, b, path="room.json"):
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), path
        for k in a:
            _assert_json_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_json_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-8, abs=2e-9), path
    else:
        assert a == b, path


def test_bundled_files_are_the_generator_output():
    """The shipped room is what the generator makes, to the files' stated precision (1e-6 m and px;
    the last digit may differ on another processor: values compared, not text)."""
    texts = room_files_text(simulate_room(DEFAULT_SEED))
    folder = resources.files("panok_cv").joinpath("datasets/data/ladybug2-room")
    for name in ("control.csv", "check.csv"):
        shipped, fresh = folder.joinpath(name).read_text(encoding="utf-8"), texts[name]
        (h1, ids1, v1), (h2, ids2, v2) = _csv_values(shipped), _csv_values(fresh)
        assert h1 == h2 and ids1 == ids2, name
        np.testing.assert_allclose(v1, v2, rtol=0, atol=2.000001e-6, err_msg=name)
        # the stated precision: six decimals for every coordinate and pixel, integers for the layer
        first = shipped.splitlines()[2].split(",")
        assert all(len(x.split(".")[1]) == 6 for x in first[1:-1]) and "." not in first[-1], first
    _assert_json_close(json.loads(folder.joinpath("room.json").read_text(encoding="utf-8")),
                       json.loads(texts["room.json"]))


def test_bundled_room_content():
    room = ladybug2_room()
    assert len(room.control.ids) == 92 and len(set(room.control.ids)) == 92
    assert len(room.check.ids) == 400
    assert sorted(set(room.control.layer.tolist())) == list(range(11)) and len(LAYERS) == 11
    assert not set(room.control.ids) & set(room.check.ids)
    noise = room.check.q - room.check.q_true
    noise[:, 0] = pk.geometry.wrap_du(noise[:, 0], 2048)
    assert np.std(noise) == pytest.approx(0.3, rel=0.15)
    w, h = room.image_size
    assert (w, h) == (2048, 1024)
    assert np.all((room.control.q >= -0.5) & (room.control.q <= [w - 0.5, h - 0.5]))


def test_simulation_is_deterministic_and_seeded():
    a, b, c = simulate_room(3, n_check=20), simulate_room(3, n_check=20), simulate_room(4, n_check=20)
    np.testing.assert_array_equal(a.control.q, b.control.q)
    assert not np.allclose(a.control.q, c.control.q)


def test_room_is_not_central():
    """The reason for the project: with the TRUE pose a central model is pixels off, depth-dependent."""
    room = simulate_room(5, n_check=200, noise_px=0.0)
    m = pk.model_class("equirect")(room.image_size, room.rvec, room.tvec)
    e = pk.geometry.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q_true, 2048)
    assert np.sqrt(np.mean(e ** 2)) > 1.5
    depth = np.linalg.norm(m.head_from_world(room.check.p_world), axis=1)
    near, far = depth < np.percentile(depth, 30), depth > np.percentile(depth, 70)
    assert np.mean(e[near]) > 1.5 * np.mean(e[far])


def test_ladybug5p_layout_from_the_real_factory_file():
    conf = factory_file("ladybug5p")
    h = from_ladybug_conf(conf)
    assert len(h.cameras) == 6 and h.stitch_radius_m == 20.0
    ring = [np.hypot(c.centre[0], c.centre[2]) for c in h.cameras[:5]]
    np.testing.assert_allclose(ring, 0.061, atol=0.0005)
    assert h.cameras[5].centre[1] == pytest.approx(-0.075, abs=0.001)  # 7.5 cm up (y down)
    for c in h.cameras:
        assert c.focal_px == pytest.approx(1235, abs=8)
        np.testing.assert_allclose(c.head_from_camera.T @ c.head_from_camera, np.eye(3), atol=1e-9)
    # the Center rows are the optical axes: camera 0 looks forward (+z), camera 5 up (-y)
    np.testing.assert_allclose(h.cameras[0].axis, [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(h.cameras[5].axis, [0, -1, 0], atol=3e-3)
    shipped = ladybug5p()
    for a, b in zip(h.cameras, shipped.cameras):
        np.testing.assert_allclose(a.centre, b.centre)
        np.testing.assert_allclose(a.head_from_camera, b.head_from_camera)


def test_dataset_command_writes_contract_csv(tmp_path):
    from panok_cv.cli import main
    assert main(["dataset", "ladybug2-room", "-o", str(tmp_path / "room")]) == 0
    t = pk.io.read_points_csv(tmp_path / "room" / "control.csv", ("X", "Y", "Z", "u", "v"))
    assert len(t) == 92
    meta = json.loads((tmp_path / "room" / "room.json").read_text())
    assert meta["seed"] == DEFAULT_SEED and meta["noise_px"] == 0.3
