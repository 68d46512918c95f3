"""calibrate(): fit a model to one panorama's control points; ``model="auto"`` picks by k-fold CV."""
import time
import warnings

import numpy as np

from ._checks import as_points, as_image_size
from .errors import InputError, CalibrationError, DegenerateGeometryError, PanokWarning
from .geometry import pano
from .models import model_class, model_names

DEFAULT_FOLDS = 5


def check_image_size(image_size):
    w, h = as_image_size(image_size)
    if w != 2 * h:
        raise InputError(f"image size: an equirectangular panorama is 2:1 (width = 2 x height), got {w}x{h}")
    return w, h


def check_pixels(q, image_size, ids=None):
    w, h = image_size
    bad = ~((q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        name = ids[i] if ids is not None else f"#{i}"
        raise InputError(f"image points: point {name} at ({q[i, 0]:.6g}, {q[i, 1]:.6g}) is outside the "
                         f"{w}x{h} image (expected -0.5 <= u <= {w - 0.5}, -0.5 <= v <= {h - 0.5}); "
                         f"{int(bad.sum())} point(s) outside")


def _validate(object_points, image_points, image_size, ids):
    p = as_points(object_points, 3, "object_points")
    q = as_points(image_points, 2, "image_points")
    if len(p) != len(q):
        raise InputError(f"calibrate: {len(p)} object points but {len(q)} image points")
    for arr, name in ((p, "object_points"), (q, "image_points")):
        if not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
            raise InputError(f"{name}: point {ids[i] if ids else i} is not finite")
    size = check_image_size(image_size)
    check_pixels(q, size, ids)
    ids = list(ids) if ids is not None else [f"P{i + 1}" for i in range(len(p))]
    if len(set(ids)) != len(ids):
        raise InputError("ids: expected unique point ids")
    return p, q, size, ids


def fit_model(name, p, q, image_size, **options):
    """One model's fit on these points -> FitResult."""
    cls = model_class(name)
    if len(p) < cls.min_points:
        raise DegenerateGeometryError(f"{name}: needs at least {cls.min_points} control points, got {len(p)}")
    return cls.fit(p, q, image_size, **options)


def fold_indices(n, folds, seed):
    rng = np.random.default_rng(seed)
    order = rng.permutation(n)
    return [np.sort(order[k::folds]) for k in range(folds)]


def cross_validate(name, p, q, image_size, folds=DEFAULT_FOLDS, seed=0, **options):
    """k-fold held-out RMS (px) of one model; inf where a fold's fit fails."""
    w = image_size[0]
    errs = []
    for test in fold_indices(len(p), folds, seed):
        train = np.setdiff1d(np.arange(len(p)), test)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PanokWarning)
                m = fit_model(name, p[train], q[train], image_size, seed=seed, covariance=False, **options).model
            errs.append(pano.wrapped_pixel_error(m.project_world(p[test]), q[test], w))
        except (CalibrationError, DegenerateGeometryError, InputError):
            return float("inf")
    e = np.concatenate(errs)
    e = np.where(np.isfinite(e), e, 1e6)
    return float(np.sqrt(np.mean(e ** 2)))


def calibrate(object_points, image_points, image_size=(2048, 1024), model="auto", ids=None, clusters=11,
              head="ladybug2", seed=0, robust=False, fix=(), folds=DEFAULT_FOLDS, noise_px=0.3,
              distance="euclidean", progress=None):
    """Fit a camera model to control points of one panorama.

    object_points (N, 3) room metres, image_points (N, 2) pixels (docs/conventions.md), image_size (w, h).
    model: a registered name or "auto" (every model, k-fold cross-validated; lowest held-out RMS wins).
    Returns (model, report); report holds the per-model table, residuals, warnings and outliers.
    """
    p, q, size, ids = _validate(object_points, image_points, image_size, ids)
    options = dict(clusters=clusters, head=head, robust=robust, fix=tuple(fix), noise_px=noise_px,
                   distance=distance)
    names = model_names() if model == "auto" else [model]
    for n in names:
        model_class(n)
    table = {}
    if model == "auto":
        for i, n in enumerate(names):
            if progress:
                progress(f"cross-validating {n} ({i + 1}/{len(names)})")
            t0 = time.perf_counter()
            held = cross_validate(n, p, q, size, folds=folds, seed=seed, **options)
            table[n] = {"heldout_rms_px": held, "seconds": time.perf_counter() - t0}
        finite = {n: r["heldout_rms_px"] for n, r in table.items() if np.isfinite(r["heldout_rms_px"])}
        if not finite:
            raise CalibrationError("auto: no model could be fitted in cross-validation; check the control points")
        chosen = min(finite, key=finite.get)
    else:
        chosen = model
    if progress:
        progress(f"fitting {chosen} on all {len(p)} points")
    fit = fit_model(chosen, p, q, size, seed=seed, **options)
    m = fit.model
    err = np.hypot(fit.residuals[:, 0], fit.residuals[:, 1])
    order = np.argsort(-err)
    worst = [{"id": ids[i], "error_px": float(err[i])} for i in order[:5]]
    warn = []
    expected = noise_px * np.sqrt(2)
    if fit.rms_px > 3 * expected:
        msg = (f"{chosen}: residual RMS {fit.rms_px:.2f} px is far above the expected noise ({expected:.2f} px); "
               f"worst points: " + ", ".join(f"{w['id']} ({w['error_px']:.1f} px)" for w in worst[:3]))
        warn.append(msg)
        warnings.warn(msg, PanokWarning, stacklevel=2)
    report = {"model": chosen, "n_points": len(p), "train_rms_px": fit.rms_px, "n_parameters": 6 + m.n_intrinsics,
              "selection": "k-fold cross-validation" if model == "auto" else "given",
              "folds": folds if model == "auto" else None,
              "cross_validation": {n: {"heldout_rms_px": r["heldout_rms_px"]} for n, r in table.items()},
              "worst_points": worst, "warnings": warn + list(m.info.get("warnings", [])),
              "outliers": [ids[i] for i in np.flatnonzero(fit.outliers)], "seed": seed, "robust": robust,
              "noise_px": noise_px}
    m.info = {**m.info, **{k: v for k, v in report.items()}}
    if fit.covariance is not None:
        m.info["covariance"] = fit.covariance
    m.control = {"ids": ids, "p_world": p, "q": q}
    report["residuals"] = fit.residuals
    report["seconds"] = {n: r["seconds"] for n, r in table.items()}
    return m, report
