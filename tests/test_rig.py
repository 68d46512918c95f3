"""The non-central rig model (issue: reach the measurement noise on held-out points)."""
import warnings

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.datasets import simulate_room
from panok_cv.models.ladybug_rig import LadybugRigModel
from panok_cv.rig_accuracy import ROOMS, rig_accuracy_table


def _heldout(model, room):
    e = pk.geometry.wrapped_pixel_error(model.project_world(room.check.p_world), room.check.q_true, 2048)
    return float(np.sqrt(np.mean(e ** 2)))


def test_noise_free_bundled_simulator_reproduced():
    room = simulate_room(pk.datasets.DEFAULT_SEED, noise_px=0.0)
    fit = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, noise_px=0.0)
    assert fit.rms_px < 0.05
    assert _heldout(fit.model, room) < 0.05


def test_noisy_rooms_reach_the_noise():
    rows = rig_accuracy_table(rooms=[r for r in ROOMS if r[0] in (11, 12, 14)])
    for r in rows:
        # within 1.7 x the noise (0.3 px per axis), and far below the central model
        assert r["rig_heldout_px"] <= 1.7 * 0.3, r
        assert r["rig_heldout_px"] < 0.3 * r["equirect_heldout_px"], r


def test_ladybug5p_room_converges_from_default_prior():
    room = simulate_room(21, head="ladybug5p")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, rep = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig")
    assert rep["train_rms_px"] < 0.6
    assert _heldout(m, room) < 0.5
    assert m.parameters["centre_scale"] == pytest.approx(0.061 / 0.042, rel=0.15)  # the head's real size


def test_one_depth_warns_and_holds_offsets():
    room = simulate_room(22, n_check=10)
    ph = pk.model_class("equirect")(room.image_size, room.rvec, room.tvec).head_from_world(room.control.p_world)
    R = pk.geometry.rotation.rotation_and_jacobian(room.rvec)[0]
    on_sphere = ph / np.linalg.norm(ph, axis=1, keepdims=True) * 3.0
    p_world = (on_sphere - room.tvec) @ R
    q = room.head.pano_from_head(on_sphere)
    ok = np.all(np.isfinite(q), axis=1)
    with pytest.warns(pk.PanokWarning, match="one depth"):
        fit = LadybugRigModel.fit(p_world[ok], q[ok], room.image_size)
    names = fit.model.intrinsic_names()
    nominal = fit.model.nominal_parameters()
    for n, v, v0 in zip(names, fit.model.intrinsics, nominal):
        if n.endswith((".x", ".y", ".z")) or n == "inv_stitch_radius":
            assert v == v0, n


def test_head_option_and_fix():
    room = simulate_room(23, n_check=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig",
                            head="ladybug5p", fix=["inv_stitch_radius"])
    assert m.layout.name == "ladybug5p"
    assert m.parameters["inv_stitch_radius"] == pytest.approx(1 / 20.0)
    with pytest.raises(pk.InputError, match="no parameter matches"):
        pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig", fix=["nope"])
