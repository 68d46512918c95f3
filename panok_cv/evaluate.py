"""Check a calibrated model on points that were not used in the fit."""
from pathlib import Path

import numpy as np

from .calibration import check_pixels
from .geometry import pano
from .io import read_points_csv, atomic_write_text, json_text, check_output_folder
from .model_io import load_model


def evaluate_points(model, p_world, q_obs, ids):
    """Residual statistics of ``model`` on (N, 3) points observed at (N, 2) pixels."""
    q = model.projectPoints(p_world, jacobian=False)[0].reshape(-1, 2)
    d = q_obs - q
    d[:, 0] = pano.wrap_du(d[:, 0], model.image_size[0])
    err = np.hypot(d[:, 0], d[:, 1])
    finite = np.isfinite(err)
    e = err[finite]
    order = np.argsort(-np.where(finite, err, np.inf))
    return {
        "model": model.name, "n_points": int(len(err)), "n_unprojectable": int((~finite).sum()),
        "rms_px": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
        "median_px": float(np.median(e)) if e.size else float("nan"),
        "max_px": float(np.max(e)) if e.size else float("nan"),
        "worst": [{"id": ids[i], "error_px": float(err[i]) if finite[i] else None} for i in order[:10]],
        "points": [{"id": ids[i], "du": float(d[i, 0]), "dv": float(d[i, 1]), "error_px": float(err[i])}
                   for i in range(len(err)) if finite[i]],
    }, q, d


def evaluate_file(model_path, check_path, out_dir=None, progress=None):
    """Residuals of a model file on a check-point CSV: against the points' true pixels when the CSV has
    u_true, v_true columns (a simulated room's), else against their observed (noisy) u, v."""
    if out_dir:
        check_output_folder(out_dir)
    model = load_model(model_path)
    t = read_points_csv(check_path, ("X", "Y", "Z", "u", "v"), optional=("u_true", "v_true"), what="check points")
    truth = "u_true" in t.columns and "v_true" in t.columns
    q_obs = t.array("u_true", "v_true") if truth else t.array("u", "v")
    check_pixels(q_obs, model.image_size, t.ids)
    summary, q, d = evaluate_points(model, t.array("X", "Y", "Z"), q_obs, t.ids)
    summary["against"] = "their true pixels (u_true, v_true)" if truth else "their observed pixels (u, v, with noise)"
    if out_dir:
        from . import plots
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if progress:
            progress("plotting residuals")
        ok = np.all(np.isfinite(d), axis=1)
        plots.residual_plot(q_obs[ok], d[ok], model.image_size, out / "residuals.png",
                            f"{model.name}: check-point residuals (RMS {summary['rms_px']:.2f} px)")
        summary["files"] = ["residuals.png"]
        if (model.info or {}).get("covariance"):
            from .uncertainty import uncertainty_map, projection_uncertainty
            sigma_map, _ = uncertainty_map(model)
            plots.scalar_map(sigma_map, model.image_size, out / "uncertainty.png",
                             f"{model.name}: 1-sigma projection uncertainty (px) from the fit", "sigma (px, log scale)",
                             points=model.control["q"] if model.control else None, log=True)
            sig, _ = projection_uncertainty(model, t.array("X", "Y", "Z"))
            summary["uncertainty_px"] = {"median": float(np.median(sig)), "max": float(np.max(sig)),
                                         "noise_estimate_px": model.info["covariance"]["noise_px"]}
            for row, s_i in zip(summary["points"], sig[np.isfinite(q[:, 0])]):
                row["sigma_px"] = float(s_i)
            summary["files"].append("uncertainty.png")
        if model.camera_of_pixel(np.zeros((1, 2))) is not None:
            plots.seam_map(model, out / "seams.png", f"{model.name}: camera regions (seams) and check-point errors",
                           points=q_obs[ok], errors=np.hypot(d[ok, 0], d[ok, 1]))
            summary["files"].append("seams.png")
        atomic_write_text(out / "evaluation.json", json_text(summary))
    return summary
