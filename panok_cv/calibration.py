"""calibrate(): fit a model to one panorama's control points; ``model="auto"`` picks by k-fold CV.

Options. A model takes the keyword options its ``fit`` names (its signature is the one list). The options
a user gives (USER_OPTIONS) are refused by name for a model that does not take them; under ``auto`` an
option applies to the candidates that take it, and one that no candidate takes is refused. Every option
is checked before any fit (``check_options`` of each model), so an impossible one costs nothing.
"""
import fnmatch
import inspect
import math
import time
import warnings

import numpy as np

from ._checks import as_points, as_image_size
from .errors import InputError, CalibrationError, DegenerateGeometryError, PanokWarning
from .geometry import pano
from .models import model_class, model_names
from .photogrammetry._degeneracy import require_not_coplanar

DEFAULT_FOLDS = 5
# what a user may give, with the command-line flag that gives it
USER_OPTIONS = {"clusters": "--clusters", "head": "--head", "robust": "--robust", "fix": "--fix",
                "distance": "--distance"}
# auto refuses a pick whose cross-validated error is beyond both (px; times the expected Euclidean noise)
NO_FIT_PX, NO_FIT_NOISE_FACTOR = 10.0, 20.0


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


def fit_options(name):
    """The keyword options model ``name``'s fit takes (from its signature)."""
    return set(inspect.signature(model_class(name).fit).parameters) - {"p_world", "q", "image_size"}


def given_options(**options):
    """The user options actually given: not None, False or empty."""
    return {k: v for k, v in options.items() if k in USER_OPTIONS and v is not None and v is not False and v != ()}


def options_for(name, options):
    """The options of ``options`` that model ``name`` takes (seed, noise_px and covariance, which tune
    rather than choose a fit, are passed this way to every model that takes them, never refused)."""
    takes = fit_options(name)
    return {k: v for k, v in options.items() if k in takes}


def _describe(keys):
    return ", ".join(f"{USER_OPTIONS.get(k, k)}" for k in sorted(keys))


def plan_fits(names, n_points, options, folds=None):
    """{model name: its options} for the candidates ``names``, every option checked before any fit.

    One model (folds None): a given option it does not take, or that it cannot honour with n_points
    points, is refused by name. Several (auto, folds given): the fits run on folds' training sets;
    an option applies to the candidates that take it (a --fix pattern to those with a matching
    parameter), one that no candidate takes is refused, and a candidate that cannot be fitted on so
    few points is left out. Returns (plan, left_out: {name: why}). Raises InputError."""
    given = given_options(**options)
    n_fit = n_points if folds is None else n_points - math.ceil(n_points / folds)
    plan, left_out, left_errors, taken, matched = {}, {}, {}, set(), set()
    for name in names:
        cls = model_class(name)
        takes = fit_options(name)
        if folds is None:
            refused = set(given) - takes
            if refused:
                raise InputError(f"{name} does not take {_describe(refused)}; its options: "
                                 f"{_describe(takes & set(USER_OPTIONS)) or 'none'}")
        opts = options_for(name, options)
        if n_fit < cls.min_points:
            needed = cls.min_points if folds is None else _points_for_folds(cls.min_points, folds)
            msg = f"{n_points} control points, at least {needed} needed for {name}"
            if folds is None:
                raise DegenerateGeometryError(msg)
            left_out[name] = msg
            continue
        patterns = list(given.get("fix", ())) if "fix" in takes else []
        if patterns:
            names_ = cls.parameter_names_for(**{k: v for k, v in opts.items() if k != "fix"})
            mine = [f for f in patterns if any(fnmatch.fnmatchcase(n, f) for n in names_)]
            matched |= set(mine)
            if folds is None and len(mine) < len(patterns):
                bad = [f for f in patterns if f not in mine][0]
                raise InputError(f"--fix: no parameter of {name} matches {bad!r}; its parameters: "
                                 f"{_name_summary(names_)} (panok calibrate --list-params {name})")
            opts["fix"] = tuple(mine)
        try:
            cls.check_options(n_fit, **opts)
        except InputError as e:
            if folds is None:
                raise
            try:   # under auto: with its defaults too few points? then it is left out
                cls.check_options(n_fit, **{k: v for k, v in opts.items() if k not in given})
            except InputError:
                left_out[name] = f"{n_points} control points are too few for {name} ({e})"
                left_errors[name] = e
                continue
            raise   # the option the user gave it is what it cannot honour
        taken |= set(given) & takes
        plan[name] = opts
    if folds is not None:
        refused = set(given) - taken
        for name, e in left_errors.items():
            if refused & fit_options(name):
                raise e   # the option was for a candidate that these points cannot fit with it
        if refused:
            raise InputError(f"no candidate model takes {_describe(refused)} (auto tried {', '.join(names)})")
        unmatched = [f for f in given.get("fix", ()) if f not in matched]
        if unmatched:
            raise InputError(f"--fix: no parameter of any candidate model matches {unmatched[0]!r} "
                             "(panok calibrate --list-params MODEL lists them)")
        if not plan:
            needed = min(_points_for_folds(model_class(n).min_points, folds) for n in names)
            raise DegenerateGeometryError(f"{n_points} control points, at least {needed} needed "
                                          f"({folds}-fold cross-validation fits on {n_fit} of them)")
    return plan, left_out


def _points_for_folds(min_points, folds):
    n = min_points
    while n - math.ceil(n / folds) < min_points:
        n += 1
    return n


def _name_summary(names, shown=8):
    names = list(names)
    return ", ".join(names[:shown]) + (f", ... ({len(names)} in all)" if len(names) > shown else "") if names \
        else "none (this model has no intrinsic parameters)"


def fit_model(name, p, q, image_size, **options):
    """One model's fit on these points -> FitResult (options: those it takes, see fit_options)."""
    cls = model_class(name)
    if len(p) < cls.min_points:
        raise DegenerateGeometryError(f"{len(p)} control points, at least {cls.min_points} needed for {name}")
    return cls.fit(p, q, image_size, **options)


def fold_indices(n, folds, seed):
    rng = np.random.default_rng(seed)
    order = rng.permutation(n)
    return [np.sort(order[k::folds]) for k in range(folds)]


def cross_validate(name, p, q, image_size, folds=DEFAULT_FOLDS, seed=0, **options):
    """k-fold held-out RMS (px) of one model against the held-out points' observed pixels; inf where a
    fold's fit fails. options: as for calibrate (those the model takes are used)."""
    w = image_size[0]
    errs = []
    opts = options_for(name, {**options, "seed": seed, "covariance": False})
    for test in fold_indices(len(p), folds, seed):
        train = np.setdiff1d(np.arange(len(p)), test)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PanokWarning)
                m = fit_model(name, p[train], q[train], image_size, **opts).model
            errs.append(pano.wrapped_pixel_error(m.project_world(p[test]), q[test], w))
        except (CalibrationError, DegenerateGeometryError, InputError):
            return float("inf")
    e = np.concatenate(errs)
    e = np.where(np.isfinite(e), e, 1e6)
    return float(np.sqrt(np.mean(e ** 2)))


def calibrate(object_points, image_points, image_size=(2048, 1024), model="auto", ids=None, clusters=None,
              head=None, seed=0, robust=False, fix=(), folds=DEFAULT_FOLDS, noise_px=0.3, distance=None,
              progress=None):
    """Fit a camera model to control points of one panorama.

    object_points (N, 3) room metres, image_points (N, 2) pixels (docs/conventions.md), image_size (w, h).
    model: a registered name or "auto" (every model, k-fold cross-validated; lowest held-out RMS wins).
    clusters, head, robust, fix, distance: options of the models that take them (None / False / () =
    not given: the model's default); a named model refuses one it does not take (module docstring).
    Returns (model, report); report holds the per-model table, residuals, warnings and outliers.
    Raises InputError (bad points or options, before any fit) or CalibrationError (no model fits).
    """
    p, q, size, ids = _validate(object_points, image_points, image_size, ids)
    options = dict(clusters=clusters, head=head, robust=robust, fix=tuple(fix or ()), distance=distance)
    options = {k: v for k, v in options.items() if k in given_options(**options)}
    names = model_names() if model == "auto" else [model]
    for n in names:
        model_class(n)
    plan, left_out = plan_fits(names, len(p), options, folds if model == "auto" else None)
    require_not_coplanar(p, "control points", "a calibration needs points off that plane (walls, floor, ceiling "
                         "and posts at several depths)")
    common = {"seed": seed, "noise_px": noise_px}
    table = {}
    if model == "auto":
        for i, n in enumerate(plan):
            if progress:
                progress(f"cross-validating {n} ({i + 1}/{len(plan)})")
            t0 = time.perf_counter()
            held = cross_validate(n, p, q, size, folds=folds, **common, **plan[n])
            table[n] = {"heldout_rms_px": held if np.isfinite(held) else None, "seconds": time.perf_counter() - t0}
            if not np.isfinite(held):
                table[n]["failed"] = "a fold's fit failed or could not project its held-out points"
        for n, why in left_out.items():
            table[n] = {"heldout_rms_px": None, "failed": why, "seconds": 0.0}
        finite = {n: r["heldout_rms_px"] for n, r in table.items() if r["heldout_rms_px"] is not None}
        if not finite:
            raise CalibrationError("auto: no model could be fitted in cross-validation; check the control points "
                                   "(u and v columns, units: metres and pixels, the image size)")
        chosen = min(finite, key=finite.get)
        limit = max(NO_FIT_PX, NO_FIT_NOISE_FACTOR * noise_px * np.sqrt(2))
        if finite[chosen] > limit:
            raise CalibrationError(
                f"auto: no model fits these control points: the best, {chosen}, is {finite[chosen]:.1f} px off "
                f"held-out points (expected noise {noise_px * np.sqrt(2):.2f} px); check that u and v are not "
                f"swapped, the units (metres, pixels) and --image-size", finite[chosen])
    else:
        chosen = model
    if progress:
        progress(f"fitting {chosen} on all {len(p)} points")
    fit = fit_model(chosen, p, q, size, **options_for(chosen, common), **plan[chosen])
    m = fit.model
    if not (np.isfinite(fit.rms_px) and np.all(np.isfinite(m.intrinsics))):
        raise CalibrationError(f"{chosen}: the fit did not reach finite parameters; check the control points", fit.rms_px)
    err = np.hypot(fit.residuals[:, 0], fit.residuals[:, 1])
    order = np.argsort(-err)
    worst = [{"id": ids[i], "error_px": float(err[i])} for i in order[:5]]
    warn = []
    expected = noise_px * np.sqrt(2)
    if fit.rms_px > 3 * expected:
        warn.append(f"{chosen}: residual RMS {fit.rms_px:.2f} px is far above the expected noise ({expected:.2f} px); "
                    f"worst points: " + ", ".join(f"{w['id']} ({w['error_px']:.1f} px)" for w in worst[:3]))
    warn += plausibility_warnings(m, p, q, size)
    for msg in warn:
        warnings.warn(msg, PanokWarning, stacklevel=2)
    report = {"model": chosen, "n_points": len(p), "train_rms_px": fit.rms_px, "n_parameters": 6 + m.n_intrinsics,
              "selection": "k-fold cross-validation" if model == "auto" else "given",
              "folds": folds if model == "auto" else None,
              "cross_validation": {n: {k: v for k, v in r.items() if k != "seconds"} for n, r in table.items()},
              "options": {k: list(v) if isinstance(v, tuple) else v for k, v in plan[chosen].items()},
              "worst_points": worst, "warnings": warn + list(m.info.get("warnings", [])),
              "outliers": [ids[i] for i in np.flatnonzero(fit.outliers)], "seed": seed, "robust": bool(robust),
              "noise_px": noise_px}
    if getattr(getattr(m, "layout", None), "measured", False):   # a factory file's head: how far it moved
        report["camera_drift"] = m.drift_from_layout(fit.covariance)
    m.info = {**m.info, **{k: v for k, v in report.items()}}
    if fit.covariance is not None:
        m.info["covariance"] = fit.covariance
    m.control = {"ids": ids, "p_world": p, "q": q}
    report["residuals"] = fit.residuals
    report["seconds"] = {n: r["seconds"] for n, r in table.items()}
    return m, report


# a room's control points lie within these distances of the head (m); beyond, the units are likely wrong
ROOM_DISTANCE_M = (0.2, 200.0)


def plausibility_warnings(model, p_world, q, image_size):
    """What is likely wrong when a fit succeeded on implausible data: every point in one half of the image
    (the image size is not the panorama's?), head-to-point distances no room has (not metres?)."""
    w, h = image_size
    out = []
    for inside, where in ((q[:, 0] < w / 2, "left"), (q[:, 0] >= w / 2, "right"), (q[:, 1] < h / 2, "top"),
                          (q[:, 1] >= h / 2, "bottom")):
        if np.all(inside):
            out.append(f"every control point lies in the {where} half of the {w}x{h} image: is {w}x{h} the "
                       "panorama's size (--image-size), and are the pixels the panorama's?")
    d = float(np.median(np.linalg.norm(model.head_from_world(p_world), axis=1)))
    if not ROOM_DISTANCE_M[0] <= d <= ROOM_DISTANCE_M[1]:
        unit = "millimetres (divide by 1000)" if d > ROOM_DISTANCE_M[1] else "kilometres or another unit"
        out.append(f"the control points are a median {d:.4g} m from the fitted head centre, not what a calibration "
                   f"room's are ({ROOM_DISTANCE_M[0]}-{ROOM_DISTANCE_M[1]:.0f} m): are the coordinates in {unit}? "
                   "panok expects metres")
    return out
