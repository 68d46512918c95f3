"""Projection uncertainty against Monte Carlo refits, and `panok evaluate` against direct numbers."""
import json
import warnings

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.cli import main


def _mc_spread(model_name, p_ctrl, q_true, p_check, size, noise, n, seed=0):
    rng = np.random.default_rng(seed)
    qs = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        for _ in range(n):
            m, _ = pk.calibrate(p_ctrl, q_true + rng.normal(0, noise, q_true.shape), size, model=model_name)
            qs.append(m.project_world(p_check))
    d = np.array(qs) - np.mean(qs, axis=0)
    d[..., 0] = pk.geometry.wrap_du(d[..., 0], size[0])
    return np.sqrt(0.5 * np.mean(np.sum(d ** 2, axis=2), axis=0))


def test_uncertainty_matches_monte_carlo_where_the_model_holds(rng):
    """A well-specified model (central data for the central model): within 25 %."""
    room = pk.datasets.ladybug2_room()
    truth = pk.model_class("equirect")(room.image_size, room.rvec, room.tvec)
    q_true = truth.project_world(room.control.p_world)
    q = q_true + rng.normal(0, 0.3, q_true.shape)
    m, _ = pk.calibrate(room.control.p_world, q, room.image_size, model="equirect")
    sigma, cov = pk.projection_uncertainty(m, room.check.p_world)
    assert cov.shape == (len(room.check.p_world), 2, 2)
    mc = _mc_spread("equirect", room.control.p_world, q_true, room.check.p_world, room.image_size, 0.3, 80)
    assert abs(np.mean(sigma) / np.mean(mc) - 1) < 0.25


@pytest.mark.parametrize("seed", [41, 7])
def test_rig_uncertainty_matches_monte_carlo(seed):
    """The non-central rig with its priors: the propagated 1-sigma agrees with refits on re-noised control
    points within 25 % (mean over check points; measured 1.03-1.10 with 25-40 refits)."""
    room = pk.datasets.simulate_room(seed, n_check=60)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig")
    sigma, _ = pk.projection_uncertainty(m, room.check.p_world)
    mc = _mc_spread("ladybug-rig", room.control.p_world, room.control.q_true, room.check.p_world,
                    room.image_size, 0.3, 25)
    assert abs(np.mean(sigma) / np.mean(mc) - 1) < 0.25


def test_evaluate_numbers_equal_direct(tmp_path):
    room = pk.datasets.ladybug2_room()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig")
    pk.save_model(m, tmp_path / "m.json")
    chk = tmp_path / "check.csv"
    pk.io.write_points_csv(chk, ["id", "X", "Y", "Z", "u", "v"], room.check.ids,
                           np.column_stack([room.check.p_world, room.check.q]))
    assert main(["evaluate", str(tmp_path / "m.json"), str(chk), "-o", str(tmp_path / "ev")]) == 0
    ev = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    e = pk.geometry.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q, 2048)
    assert ev["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert ev["median_px"] == pytest.approx(np.median(e), rel=1e-12)
    assert ev["max_px"] == pytest.approx(np.max(e), rel=1e-12)
    assert ev["worst"][0]["id"] == room.check.ids[int(np.argmax(e))]
    assert (tmp_path / "ev" / "residuals.png").exists() and (tmp_path / "ev" / "uncertainty.png").exists()
    sig, _ = pk.projection_uncertainty(m, room.check.p_world)
    assert ev["points"][0]["sigma_px"] == pytest.approx(sig[0], rel=1e-9)
