"""``panok compare``: k-fold cross-validation on the same splits for every registered panok model and
every mrcal baseline; compare.md, compare.csv and a plot."""
import csv
import io
import time
import warnings
from pathlib import Path

import numpy as np

from panok_cv import geometry as g
from panok_cv.calibration import fold_indices, fit_model, options_for, DEFAULT_FOLDS
from panok_cv.errors import PanokWarning, CalibrationError, DegenerateGeometryError, InputError
from panok_cv.io import atomic_write_text
from panok_cv.models import model_names
from .baseline import BASELINES, fit_baseline


def _panok_fitter(name, **options):
    def fit(p, q, size):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PanokWarning)
            m = fit_model(name, p, q, size, **options).model
        return m, time.perf_counter() - t0, 6 + m.n_intrinsics
    return fit


def _mrcal_fitter(cls):
    def fit(p, q, size):
        b, seconds = fit_baseline(cls, p, q, size)
        return b, seconds, b.n_parameters
    return fit


def compare(p_world, q, image_size, folds=DEFAULT_FOLDS, seed=0, progress=None, clusters=11, head="ladybug2"):
    """Rows {model, n_parameters, train_rms_px, heldout_rms_px, fit_seconds} on the same k-fold splits."""
    options = dict(seed=seed, clusters=clusters, head=head, covariance=False)
    fitters = [(n, _panok_fitter(n, **options_for(n, options))) for n in model_names()]
    fitters += [(cls.name, _mrcal_fitter(cls)) for cls in BASELINES]
    splits = fold_indices(len(p_world), folds, seed)
    rows = []
    w = image_size[0]
    for k, (name, fit) in enumerate(fitters):
        if progress:
            progress(f"comparing {name} ({k + 1}/{len(fitters)}), {folds} folds")
        train_err, test_err, seconds, npar = [], [], [], 0
        failed = None
        for test in splits:
            train = np.setdiff1d(np.arange(len(p_world)), test)
            try:
                m, sec, npar = fit(p_world[train], q[train], image_size)
            except (CalibrationError, DegenerateGeometryError, InputError) as e:
                failed = str(e)
                break
            seconds.append(sec)
            train_err.append(g.wrapped_pixel_error(m.project_world(p_world[train]), q[train], w))
            test_err.append(g.wrapped_pixel_error(m.project_world(p_world[test]), q[test], w))
        if failed:
            rows.append({"model": name, "n_parameters": npar, "train_rms_px": float("nan"),
                         "heldout_rms_px": float("nan"), "fit_seconds": float("nan"), "note": failed})
            continue
        tr, te = np.concatenate(train_err), np.concatenate(test_err)
        rows.append({"model": name, "n_parameters": int(npar),
                     "train_rms_px": float(np.sqrt(np.nanmean(tr ** 2))),
                     "heldout_rms_px": float(np.sqrt(np.nanmean(te ** 2))),
                     "unprojectable": int(np.isnan(te).sum()), "fit_seconds": float(np.median(seconds)), "note": ""})
    return rows


def mrcal_uncertainty_note(p_world, q, image_size):
    """mrcal's own projection uncertainty for its LONLAT fit on all points, where it applies."""
    try:
        import mrcal
        from .baseline import MrcalLonlat
        b = MrcalLonlat().fit(p_world, q, image_size)
        n = len(p_world)
        inputs = dict(intrinsics=b.intrinsics.copy(), rt_cam_ref=b.rt.copy(), points=np.array(p_world, float),
                      rt_ref_frame=None, observations_board=None, indices_frame_camintrinsics_camextrinsics=None,
                      observations_point=np.column_stack([q, np.ones(n)]),
                      indices_point_camintrinsics_camextrinsics=np.column_stack(
                          [np.arange(n), np.zeros(n, int), np.zeros(n, int)]).astype(np.int32),
                      lensmodel="LENSMODEL_LONLAT", imagersizes=np.array([image_size], np.int32), Npoints_fixed=n,
                      do_optimize_intrinsics_core=True, do_optimize_intrinsics_distortions=False,
                      do_optimize_extrinsics=True, do_optimize_frames=False, do_apply_outlier_rejection=False,
                      do_apply_regularization=False, point_min_range=0.05, point_max_range=1000.0)
        mrcal.optimize(**inputs, verbose=False)
        cm = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
        v = g.sphere_from_pano(q[:20], image_size, radius=1.0)
        sigma = mrcal.projection_uncertainty(3.0 * v, model=cm, what="rms-stdev")
        return (f"mrcal.projection_uncertainty of the mrcal LONLAT fit (all points, 3 m): median "
                f"{np.median(sigma):.3f} px over the first 20 control directions.")
    except Exception as e:  # mrcal raises bare Exceptions; this is a report line, not a result
        return f"mrcal.projection_uncertainty: not available for this problem ({type(e).__name__}: {e})."


def write_compare(rows, folder, image_size, note="", seed=0, folds=DEFAULT_FOLDS):
    from panok_cv import plots
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["model", "n_parameters", "train_rms_px", "heldout_rms_px", "fit_seconds"])
    for r in rows:
        wr.writerow([r["model"], r["n_parameters"], f"{r['train_rms_px']:.6f}", f"{r['heldout_rms_px']:.6f}",
                     f"{r['fit_seconds']:.4f}"])
    atomic_write_text(folder / "compare.csv", buf.getvalue())
    ranked = sorted(rows, key=lambda r: (np.isnan(r["heldout_rms_px"]), r["heldout_rms_px"]))
    md = [f"# panok compare: {folds}-fold cross-validation on the same splits (seed {seed})", "",
          f"Panorama {image_size[0]}x{image_size[1]}. Held-out: the points of each fold, predicted by the model "
          "fitted on the other folds (RMS of the Euclidean pixel error).", "",
          "| model | parameters | train RMS (px) | held-out RMS (px) | fit time (s) |", "|---|---|---|---|---|"]
    for r in ranked:
        md.append(f"| {r['model']} | {r['n_parameters']} | {r['train_rms_px']:.3f} | {r['heldout_rms_px']:.3f} | "
                  f"{r['fit_seconds']:.3f} |" + (f" {r['note']}" if r.get("note") else ""))
    md += ["", note, "", "![held-out RMS](compare.png)", ""]
    atomic_write_text(folder / "compare.md", "\n".join(md))
    fig, ax = plots.plt.subplots(figsize=(8, 3.8))
    names = [r["model"] for r in ranked]
    ax.barh(names, [r["heldout_rms_px"] for r in ranked], color=["C1" if n.startswith("mrcal") else "C0" for n in names])
    ax.set_xscale("log")
    ax.set_xlabel("held-out RMS (px, log scale)")
    ax.set_title("panok models (blue) and mrcal baselines (orange), same splits")
    plots.save(fig, folder / "compare.png")
    return folder
