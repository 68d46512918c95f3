"""The ``panok`` command line. Bad input: exit 2 with one line on stderr; a fit that does not converge:
exit 3. Outputs are written atomically, so a failed run leaves no file and keeps an existing one."""
import argparse
import sys
import warnings

import numpy as np

from . import __version__
from .errors import PanokError, InputError, CalibrationError, PanokWarning, FileFormatError

EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3


def _progress(msg):
    print(f"panok: {msg}", file=sys.stderr, flush=True)


def parse_size(text, name="--image-size"):
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
        if w <= 0 or h <= 0:
            raise ValueError
    except ValueError:
        raise InputError(f"{name}: expected WIDTHxHEIGHT such as 2048x1024, got {text!r}") from None
    return w, h


def _out_folder(path):
    from .io import check_output_folder
    p = check_output_folder(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileFormatError(f"{p}: cannot create the output folder ({e.strerror})") from None
    return p


# ---- commands ---------------------------------------------------------------------------------------
def cmd_calibrate(a):
    from .calibration import calibrate, check_image_size
    from .io import read_points_csv, check_output_file
    from .model_io import save_model
    clusters = a.clusters if a.clusters in (None, "auto") else _int_arg(a.clusters, "--clusters")
    if a.list_params:
        return list_params(a.list_params, head=a.head, clusters=clusters)
    missing = [flag for flag, v in (("POINTS.csv", a.points), ("--image-size", a.image_size), ("-o", a.output))
               if v is None]
    if missing:
        raise InputError(f"calibrate: {', '.join(missing)} required (see 'panok calibrate --help')")
    check_output_file(a.output)
    size = check_image_size(parse_size(a.image_size))
    t = read_points_csv(a.points, ("X", "Y", "Z", "u", "v"), what="control points")
    fix = [f for f in (a.fix or "").split(",") if f]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PanokWarning)
        model, report = calibrate(t.array("X", "Y", "Z"), t.array("u", "v"), size, model=a.model, ids=t.ids,
                                  clusters=clusters, head=a.head, seed=a.seed, robust=a.robust, fix=fix,
                                  noise_px=a.noise, progress=_progress)
    save_model(model, a.output)
    print(format_calibration_summary(report))
    for w in caught:
        print(f"panok: warning: {w.message}", file=sys.stderr)
    print(f"wrote {a.output}")
    return 0


def list_params(name, head=None, clusters=None):
    from .calibration import fit_options
    from .models import model_class
    cls = model_class(name)
    opts = {k: v for k, v in (("head", head), ("clusters", clusters)) if v is not None and k in fit_options(name)}
    names = cls.parameter_names_for(**opts)
    print(f"{name}: {len(names)} intrinsic parameters (--fix takes these names or shell patterns such as 'cam*.k1')")
    for n in names:
        print(n)
    return 0


def format_calibration_summary(report):
    lines = [f"model: {report['model']} ({report['selection']}), {report['n_points']} control points, "
             f"{report['n_parameters']} parameters, fit RMS {report['train_rms_px']:.3f} px (its own control points)"]
    cv = report.get("cross_validation") or {}
    if cv:
        lines.append(f"{'model':<14} {'cross-validated RMS px':>23}   ({report['folds']}-fold: each control point "
                     "predicted by a fit without it, against its observed pixel)")
        key = lambda kv: (kv[1]["heldout_rms_px"] is None, kv[1]["heldout_rms_px"] or 0.0)
        for n, r in sorted(cv.items(), key=key):
            mark = "  <- chosen" if n == report["model"] else ""
            value = f"{r['heldout_rms_px']:>23.3f}" if r["heldout_rms_px"] is not None else \
                f"{'failed':>23}  ({r.get('failed', '')})"
            lines.append(f"{n:<14} {value}{mark}")
        e, k = (cv.get(n, {}).get("heldout_rms_px") for n in ("equirect", "kmeans-grid"))
        if e and k:
            lines.append(f"kmeans-grid vs equirect (cross-validated): {k:.3f} vs {e:.3f} px ({100 * (1 - k / e):+.1f} %)")
    if report.get("outliers"):
        lines.append("robust fit down-weighted: " + ", ".join(report["outliers"]))
    if report.get("camera_drift"):
        pm = lambda v, sd, f: f"{v:{f}}" + (f" +- {sd:{f}}" if sd is not None else "")
        lines.append("moved from the factory file (1 sigma; what all cameras share is the head's pose):")
        lines.append(f"{'camera':<8} {'rotation deg':>18} {'centre mm':>16} {'lens at edge px':>18}")
        for r in report["camera_drift"]:
            lines.append(f"{r['camera']:<8} {pm(r['rotation_deg'], r['rotation_sigma_deg'], '.3f'):>18} "
                         f"{pm(r['centre_mm'], r['centre_sigma_mm'], '.2f'):>16} "
                         f"{pm(r['lens_edge_px'], r['lens_edge_sigma_px'], '.2f'):>18}")
    return "\n".join(lines)


def _int_arg(text, name):
    try:
        return int(text)
    except ValueError:
        raise InputError(f"{name}: expected an integer or 'auto', got {text!r}") from None


def cmd_project(a):
    from .io import read_points_csv, write_points_csv, check_output_file
    from .model_io import load_model
    check_output_file(a.output)
    m = load_model(a.model)
    t = read_points_csv(a.objects, ("X", "Y", "Z"), what="object points")
    p = t.array("X", "Y", "Z")
    q = m.projectPoints(p, jacobian=False)[0].reshape(-1, 2)
    p_head = m.head_from_world(p)
    columns, header = [q, m.in_domain(p_head)[:, None]], ["id", "u", "v", "shown"]
    camera = m.camera_of_point(p_head)
    if camera is not None:
        columns.append(camera[:, None])
        header.append("camera")
    decimals = [None, None, 0] + ([0] if camera is not None else [])
    write_points_csv(a.output, header, t.ids, np.hstack(columns).astype(float), decimals=decimals)
    unprojectable = int(np.sum(~np.all(np.isfinite(q), axis=1)))
    print(f"wrote {a.output} ({len(t)} points, {unprojectable} not projectable, "
          f"{int(np.sum(~columns[1]))} not shown by the panorama (shown = 0))")
    return 0


def cmd_unproject(a):
    from .io import read_points_csv, write_points_csv, check_output_file
    from .model_io import load_model
    from .calibration import check_pixels
    check_output_file(a.output)
    m = load_model(a.model)
    t = read_points_csv(a.pixels, ("u", "v"), allow_blank=("u", "v"), what="pixels")
    q = t.array("u", "v")
    ok = np.all(np.isfinite(q), axis=1)
    blank_one = np.isfinite(q[:, 0]) != np.isfinite(q[:, 1])
    if np.any(blank_one):
        i = int(np.flatnonzero(blank_one)[0])
        raise FileFormatError(f"{a.pixels}, line {t.lines[i]}: u and v must both be given or both be empty")
    check_pixels(q[ok], m.image_size, [t.ids[i] for i in np.flatnonzero(ok)])
    rays = np.full((len(q), 6), np.nan)
    o, d = m.unproject_world(q[ok])
    rays[ok] = np.hstack([o, d])
    write_points_csv(a.output, ["id", "ox", "oy", "oz", "dx", "dy", "dz"], t.ids, rays)
    print(f"wrote {a.output} ({len(t)} rays, room frame)")
    return 0


def cmd_evaluate(a):
    from .evaluate import evaluate_file
    summary = evaluate_file(a.model, a.check, a.output, progress=_progress)
    print(f"{summary['n_points']} check points, against {summary['against']}: RMS {summary['rms_px']:.3f} px, "
          f"median {summary['median_px']:.3f} px, max {summary['max_px']:.3f} px (worst {summary['worst'][0]['id']})")
    if a.output:
        print(f"wrote {a.output}/evaluation.json and the plots")
    return 0


DATASETS = ("ladybug2-room", "ladybug2-sequence", "ladybug5p-shots")


def cmd_dataset(a):
    from .datasets import ladybug2_room, write_room
    if a.name not in DATASETS:
        raise InputError(f"dataset: expected one of {', '.join(DATASETS)}, got {a.name!r}")
    if a.name == "ladybug2-sequence":
        return dataset_sequence(a)
    if a.name == "ladybug5p-shots":
        return dataset_shots(a)
    if a.panoramas is not None:
        raise InputError("dataset: --panoramas is for ladybug2-sequence and ladybug5p-shots")
    room = ladybug2_room(seed=a.seed, noise_px=a.noise) if (a.seed is not None or a.noise != 0.3) else ladybug2_room()
    folder = write_room(room, _out_folder(a.output))
    print(f"wrote {folder}/control.csv ({len(room.control.ids)} control points), check.csv "
          f"({len(room.check.ids)} check points), room.json")
    return 0


def _rendered_count(a, default, least):
    """--panoramas of a rendered dataset (default, at least ``least``); --noise is the bundled room's."""
    n = default if a.panoramas is None else a.panoramas
    if n < least:
        raise InputError(f"dataset: --panoramas must be at least {least}, got {n}")
    if a.noise != 0.3:
        raise InputError("dataset: --noise is for ladybug2-room (the rendered datasets' rooms have the default noise)")
    return n


def dataset_shots(a):
    from .datasets.raw_shots import render_raw_shots, write_raw_shots
    n = _rendered_count(a, default=4, least=1)
    if a.reduction < 1:
        raise InputError(f"dataset: --reduction must be a positive integer, got {a.reduction}")
    size = parse_size(a.size, "--size")
    folder = _out_folder(a.output)
    shots = render_raw_shots(seed=7 if a.seed is None else a.seed, n_shots=n, reduction=a.reduction, image_size=size)
    write_raw_shots(shots, folder)
    print(f"wrote {folder}: {n} shot(s) of {len(shots.raws[0])} raw images (shot_00/cam0.png ...), the renderer's "
          "stitched panoramas (pano_00.png ...), poses.csv, ladybug.conf, truth.json")
    return 0


def dataset_sequence(a):
    from .datasets.sequence import render_sequence, write_sequence
    from tqdm import tqdm
    n = _rendered_count(a, default=8, least=2)
    folder = _out_folder(a.output)
    with tqdm(total=n, desc="panok dataset: rendering", unit="pano", file=sys.stderr) as bar:
        seq = render_sequence(seed=7 if a.seed is None else a.seed, n_panoramas=n,
                              progress=lambda k, total: bar.update(1))
    write_sequence(seq, folder)
    print(f"wrote {folder}/pano_00.png ... pano_{n - 1:02d}.png, control.csv ({len(seq.room.control.ids)} control "
          "points of the same head's calibration room), check.csv, room.json, poses.csv (the true head poses)")
    return 0


def cmd_sfm(a):
    from .model_io import load_model
    from panok_adapters.colmap.sfm import reconstruct, reconstruct_raw, ReconstructionError
    try:
        if a.raw:
            from .factory import read_ladybug_calibration
            for flag, given in (("--views", a.views != "auto"), ("--mask", a.mask is not None)):
                if given:
                    raise InputError(f"sfm --raw: {flag} is for panoramas (the raw route's views are the real cameras)")
            result = reconstruct_raw(read_ladybug_calibration(a.raw), a.inputs, a.output, matcher=a.matcher,
                                     max_features=a.max_features, refine_rig=a.refine_rig is not False, seed=a.seed,
                                     scheduler=a.scheduler, workers=a.workers)
        else:
            if len(a.inputs) < 2:
                raise InputError("sfm: expected MODEL.json PANORAMA... (or --raw FILE FRAME_DIR...)")
            result = reconstruct(load_model(a.inputs[0]), a.inputs[1:], a.output, views=a.views, matcher=a.matcher,
                                 max_features=a.max_features, mask=a.mask, refine_rig=a.refine_rig, seed=a.seed,
                                 scheduler=a.scheduler, workers=a.workers)
    except ReconstructionError as e:
        print(f"panok: sfm failed: {e}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    s = result.stats
    print(f"{s['registered']} of {s['panoramas']} panoramas registered ({result.views} views), {s['points']} points, "
          f"reprojection {s['mean_reprojection_px']:.3f} px, scale {'metric' if result.metric else 'arbitrary'}")
    print(f"wrote {a.output}/sparse, panoramas.csv, report.md" +
          (", model-refined.json" if result.refined_model is not None else ""))
    return 0


def _batch_arguments(parser, default):
    parser.add_argument("--scheduler", default=None, metavar="none|local|ADDRESS",
                        help="where the per-image tasks run: none (this process), local (a Dask LocalCluster on this "
                        f"machine) or a Dask scheduler's address (tcp://host:8786); default: {default} (docs/batch.md)")
    parser.add_argument("--workers", type=int, default=None, help="the local cluster's worker processes (default: one "
                        "per core); alone, it means --scheduler local")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), as every other bad input."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def cmd_demo(a):
    import time
    from .datasets import ladybug2_room, simulate_room
    from .pipeline import run_paper_pipeline
    from .report import write_report
    from .rig_accuracy import rig_accuracy_table, rig_accuracy_markdown
    t0 = time.perf_counter()
    out = _out_folder(a.output)
    if a.seed is None:
        _progress("loading the bundled Ladybug2 room")
        room = ladybug2_room()
    else:
        _progress(f"simulating a Ladybug2 room, seed {a.seed}")
        room = simulate_room(a.seed, n_check=a.check_points)
    res = run_paper_pipeline(room, clusters=11, progress=_progress)
    extra = []
    if not a.quick:
        extra.append(rig_accuracy_markdown(rig_accuracy_table(progress=_progress)))
    files = write_report(res, out, progress=_progress, extra_sections=extra)
    m = res.models
    print(f"wrote {out / 'report.md'} and {len(files) - 1} figures in {time.perf_counter() - t0:.1f} s")
    if m:
        print("held-out RMS (px): " + ", ".join(f"{n} {v['heldout_rms_px']:.3f}" for n, v in
                                                 sorted(m.items(), key=lambda kv: kv[1]["heldout_rms_px"])))
    return 0


def cmd_export(a):
    from .io import check_output_file, check_output_folder
    from .model_io import load_model
    (check_output_folder if a.target == "colmap" else check_output_file)(a.output)
    m = load_model(a.model)
    if a.target == "colmap":
        from panok_adapters.colmap import write_reconstruction  # adapters load lazily, only here
        written, notes = write_reconstruction(m, a.output, text=a.text)
        print("wrote " + ", ".join(written))
    else:
        from panok_adapters.mrcal import write_cameramodel
        notes = [write_cameramodel(m, a.output)]
        print(f"wrote {a.output}")
    for note in notes:
        print(f"panok: note: {note}", file=sys.stderr)
    return 0


def cmd_remap(a):
    from .model_io import load_model
    from .remap import remap_files
    m = load_model(a.model)
    size = parse_size(a.size, "--size") if a.size else None
    if a.seams and m.camera_of_pixel(np.zeros((1, 2))) is None:
        raise InputError(f"--seams: the {m.name} model has no physical cameras, so its panoramas have no seams")
    out = a.output        # remap_files checks every option before it creates the folder
    result = remap_files(m, a.images, out, view=a.view, size=size, yaw=a.yaw, pitch=a.pitch, fov=a.fov,
                         depth=a.depth, seams=a.seams, scheduler=a.scheduler, workers=a.workers)
    for path, why in result.failed:
        print(f"panok: skipped {path}: {why}", file=sys.stderr)
    print(f"wrote {result.written} image(s) to {out}; {len(result.failed)} of {len(a.images)} input(s) failed" +
          (f"; {result.skipped} already done (kept)" if result.skipped else ""))
    return 0 if not result.failed else EXIT_BAD_INPUT


def cmd_head_import(a):
    from .factory import import_head
    from .model_io import save_model
    from .io import check_output_file
    check_output_file(a.output)
    size = parse_size(a.image_size, "--image-size")
    if a.sphere_radius is not None and not (a.sphere_radius > 0):
        raise InputError(f"--sphere-radius: expected a positive radius in metres (inf: at infinity), got {a.sphere_radius}")
    m = import_head(a.file, size, a.sphere_radius)
    save_model(m, a.output)
    r = m.stitch_radius
    print(f"wrote {a.output}: ladybug-rig of {len(m.layout.cameras)} cameras from {a.file}, {size[0]}x{size[1]} "
          f"panoramas, stitching sphere {r:g} m")
    return 0


def cmd_stitch(a):
    import cv2
    from .factory import read_ladybug_calibration
    from .io import atomic_write_bytes, check_output_file
    from .remap import read_image
    from .stitch import stitch
    cal = read_ladybug_calibration(a.file)
    if len(a.raws) != len(cal.cameras):
        raise InputError(f"stitch: {len(a.raws)} raw image(s) given; {a.file} has {len(cal.cameras)} cameras "
                         "(one raw image each, in the file's order)")
    for path in [a.output] + ([a.seams] if a.seams else []):
        if not str(path).lower().endswith(".png"):
            raise InputError(f"{path}: the panorama and the seams are written as PNG (name it .png)")
        check_output_file(path)
    raws = []
    for path in a.raws:
        img, why = read_image(path)
        if img is None:
            raise InputError(f"{path}: {why}")
        raws.append(img)
    size = parse_size(a.size, "--size")
    if a.sphere_radius is not None and not (np.isfinite(a.sphere_radius) and a.sphere_radius > 0):
        raise InputError(f"--sphere-radius: expected a positive radius in metres, got {a.sphere_radius}")
    if a.blend is not None and not (np.isfinite(a.blend) and a.blend >= 0):
        raise InputError(f"--blend: expected a width >= 0 in panorama pixels, got {a.blend}")
    try:
        result = stitch(cal, raws, size, a.sphere_radius, a.blend, falloff=not a.no_falloff)
    except InputError as e:
        raise InputError(f"{e} ({', '.join(a.raws)})") from None
    encoded = [(a.output, cv2.imencode(".png", result.image)[1].tobytes())]
    if a.seams:
        encoded.append((a.seams, cv2.imencode(".png", np.where(result.owner >= 0, result.owner, 255).astype(np.uint8))[1].tobytes()))
    for path, data in encoded:
        atomic_write_bytes(path, data)
    seen = float(np.mean(result.owner >= 0))
    print(f"wrote {a.output} ({size[0]}x{size[1]}, {100 * seen:.1f} % seen by a camera)" +
          (f" and {a.seams}" if a.seams else ""))
    return 0


def cmd_compare(a):
    from .calibration import check_image_size, check_pixels
    from .io import read_points_csv
    from panok_adapters.mrcal.compare import compare, write_compare, mrcal_uncertainty_note  # lazily, here only
    size = check_image_size(parse_size(a.image_size))
    t = read_points_csv(a.points, ("X", "Y", "Z", "u", "v"), what="control points")
    p, q = t.array("X", "Y", "Z"), t.array("u", "v")
    check_pixels(q, size, t.ids)
    out = _out_folder(a.output)
    rows = compare(p, q, size, folds=a.folds, seed=a.seed, progress=_progress, head=a.head)
    write_compare(rows, out, size, note=mrcal_uncertainty_note(p, q, size), seed=a.seed, folds=a.folds)
    for r in sorted(rows, key=lambda r: r["heldout_rms_px"]):
        print(f"{r['model']:<40} {r['n_parameters']:>5} params  train {r['train_rms_px']:8.3f}  "
              f"held-out {r['heldout_rms_px']:8.3f} px  {r['fit_seconds']:.3f} s")
    print(f"wrote {out / 'compare.md'}, compare.csv, compare.png")
    return 0


def build_parser():
    p = _Parser(prog="panok", description="Calibrate 360-degree multi-camera panoramic cameras "
                                "(the K-Means non-uniform image coordinate system, DLT, a non-central rig model).")
    p.add_argument("--version", action="version", version=f"panok {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("calibrate", help="fit a model to one panorama's control points",
                       description="Fit a camera model to control points (CSV id,X,Y,Z,u,v). With --model auto "
                       "(default) every registered model is k-fold cross-validated and the lowest held-out error wins.")
    from .models import builtin_names
    names = ", ".join(builtin_names())
    c.add_argument("points", nargs="?", help="control points CSV: id,X,Y,Z,u,v (room metres, panorama pixels; "
                   "header names in any case)")
    c.add_argument("--image-size", help="panorama size WIDTHxHEIGHT, e.g. 2048x1024 (2:1); required")
    c.add_argument("-o", "--output", help="model file to write (JSON; missing folders are created); required")
    c.add_argument("--model", default="auto", help=f"a registered model ({names}) or 'auto' (default: every "
                   "model cross-validated, the lowest error wins)")
    c.add_argument("--clusters", default=None, help="kmeans-grid only: K-Means clusters, an integer (default 11, "
                   "the paper's) or 'auto' (silhouette)")
    c.add_argument("--head", default=None, help="ladybug-rig only: the nominal head the fit starts from, "
                   "ladybug2 (default), ladybug5p, or a vendor ladybug.conf / layout .json file")
    c.add_argument("--seed", type=int, default=0, help="seed for K-Means and the CV folds (default 0)")
    c.add_argument("--robust", action="store_true", help="robust loss: survive gross errors, name them "
                   "(equirect, kmeans-grid, ladybug-rig)")
    c.add_argument("--fix", default="", help="comma-separated parameter names (or shell patterns) held at their "
                   "nominal values (kmeans-grid, ladybug-rig); --list-params MODEL lists them")
    c.add_argument("--noise", type=float, default=0.3, help="expected measurement noise, px per axis (default 0.3)")
    c.add_argument("--list-params", metavar="MODEL", default=None, help="print MODEL's parameter names (with "
                   "--head / --clusters as given) and exit")
    c.set_defaults(func=cmd_calibrate)

    for name, help_, description, arg, arg_help, out_help, required, func in (
            ("project", "project room points with a calibrated model",
             "Write id,u,v for each row of OBJECT.csv (id,X,Y,Z); unprojectable points get empty u, v.",
             "objects", "object points CSV: id,X,Y,Z", "pixels CSV to write: id,u,v", True, cmd_project),
            ("unproject", "pixels to rays in the room frame",
             "Write id,ox,oy,oz,dx,dy,dz (origin, unit direction; room frame) for each pixel row.",
             "pixels", "pixels CSV: id,u,v (empty u, v give an empty row)", "rays CSV to write", True, cmd_unproject),
            ("evaluate", "residuals on check points not used in the fit",
             "RMS, median, max and per-point residuals of a model on check points (CSV id,X,Y,Z,u,v); with -o, "
             "evaluation.json, residual and uncertainty plots.",
             "check", "check points CSV: id,X,Y,Z,u,v", "folder for evaluation.json and PNG plots", False, cmd_evaluate)):
        x = sub.add_parser(name, help=help_, description=description)
        x.add_argument("model", help="model file (JSON)")
        x.add_argument(arg, help=arg_help)
        x.add_argument("-o", "--output", required=required, help=out_help)
        x.set_defaults(func=func)

    d = sub.add_parser("dataset", help="write the bundled calibration room, or render a panorama sequence",
                       description="ladybug2-room: the bundled simulated Ladybug2 room (control.csv, check.csv, "
                       "room.json). ladybug2-sequence: stitched panoramas of a textured room along a 1.2 m loop, "
                       "rendered through a simulated head (pano_00.png ...), the same head's calibration room "
                       "(control.csv, check.csv, room.json) and the true head poses (poses.csv). ladybug5p-shots: "
                       "the six raw images of each shot (shot_00/cam0.png ...) of a drifted Ladybug5+ from its real "
                       "factory file, along the same loop, with the renderer's own stitched panoramas (pano_00.png "
                       "...), poses.csv, ladybug.conf and truth.json.")
    d.add_argument("name", help="ladybug2-room, ladybug2-sequence or ladybug5p-shots")
    d.add_argument("-o", "--output", required=True, help="folder to write")
    d.add_argument("--seed", type=int, default=None, help="simulate with this seed (room default: the bundled one; "
                   "sequence default 7)")
    d.add_argument("--noise", type=float, default=0.3, help="ladybug2-room: measurement noise px per axis for a new room")
    d.add_argument("--panoramas", type=int, default=None, help="ladybug2-sequence: number of panoramas (default 8); "
                   "ladybug5p-shots: number of shots (default 4)")
    d.add_argument("--reduction", type=int, default=4, help="ladybug5p-shots: the raw images' resolution divided by "
                   "this (default 4: 512x616)")
    d.add_argument("--size", default="1024x512", help="ladybug5p-shots: the rendered panoramas' WIDTHxHEIGHT "
                   "(default 1024x512)")
    d.set_defaults(func=cmd_dataset)

    sf = sub.add_parser("sfm", help="a sequence of panoramas from the calibrated head -> a COLMAP reconstruction",
                        description="Re-sample each panorama into virtual views through the calibrated model, then "
                        "pycolmap (CPU): SIFT with masks, the views as a rig, matching with rig verification, "
                        "incremental mapping with the rig and intrinsics held; for rig views the rig is then refined "
                        "on the sequence, each camera held to its calibration by a prior (the scale stays metric). "
                        "Writes DIR/sparse (COLMAP binary), DIR/panoramas.csv, DIR/report.md, DIR/model-refined.json "
                        "(refined rig), DIR/images, DIR/masks, DIR/database.db; DIR is replaced as a whole when done. "
                        "Exit 2 on bad input (nothing written), 3 when no reconstruction comes out. INPUT: "
                        "MODEL.json PANORAMA... ; with --raw FILE: FRAME_DIR... (the raw images of each shot).")
    sf.add_argument("inputs", nargs="+", metavar="INPUT",
                    help="the model file (JSON, from panok calibrate or panok head import) and the stitched panoramas "
                    "of its image size, in sequence order; with --raw, one folder per shot holding its raw images "
                    "cam0.* ... (the file's camera order), in sequence order")
    sf.add_argument("--raw", default=None, metavar="FILE", help="a factory calibration: reconstruct from the raw "
                    "images, the head's real cameras as the rig (their own centres, rotations and lenses)")
    sf.add_argument("-o", "--output", required=True, help="output folder")
    sf.add_argument("--views", default="auto", choices=["auto", "rig", "perspective", "colmap", "spherical"],
                    help="auto (default): rig for a model with physical cameras (one virtual camera per camera at its "
                    "own centre), perspective otherwise (12 views through the model); colmap: COLMAP's own recipe "
                    "(12 views, ideal equirectangular, one centre); spherical: COLMAP's EQUIRECTANGULAR camera")
    sf.add_argument("--matcher", default="sequential", choices=["sequential", "exhaustive"],
                    help="sequential (default, each frame with the next 10, no loop detection) or exhaustive")
    sf.add_argument("--max-features", type=int, default=8192, help="SIFT features per panorama, split over its "
                    "views by the area each keeps (default 8192)")
    sf.add_argument("--mask", default=None, help="panorama-sized image, white = use: hides the vehicle or tripod")
    sf.add_argument("--refine-rig", dest="refine_rig", action="store_true", default=None,
                    help="refine the rig on the sequence (default for rig views and --raw)")
    sf.add_argument("--no-refine-rig", dest="refine_rig", action="store_false",
                    help="keep the calibrated rig (with --raw: the factory file's)")
    sf.add_argument("--seed", type=int, default=0, help="seed of COLMAP's random choices (default 0)")
    _batch_arguments(sf, "this process (COLMAP's extractor already runs one image a core)")
    sf.set_defaults(func=cmd_sfm)
    rm = sub.add_parser("remap", help="apply a calibration to panorama images",
                        description="Write corrected equirectangular panoramas, perspective views in any direction, "
                        "or cube maps of each IMAGE into DIR (same names; _front, _right, ... for cube faces). Maps "
                        "are computed once per view (once per worker on Dask). One task per image, in-process or on "
                        "Dask (--scheduler); DIR keeps a log of the images done, so a rerun with the same model and "
                        "options skips them. Exit 0 if every image was done, 2 if some could not be read "
                        "(each named on stderr; the others are written).")
    rm.add_argument("model", help="model file (JSON)")
    rm.add_argument("images", nargs="+", help="panorama image files")
    rm.add_argument("-o", "--output", required=True, help="output folder")
    rm.add_argument("--view", default="equirect", choices=["equirect", "perspective", "cube"], help="default equirect")
    rm.add_argument("--yaw", type=float, default=0.0, help="view direction, degrees right of the panorama centre "
                    "(default 0)")
    rm.add_argument("--pitch", type=float, default=0.0, help="view direction, degrees up (default 0)")
    rm.add_argument("--fov", type=float, default=90.0, help="perspective: horizontal field of view, degrees "
                    "(default 90)")
    rm.add_argument("--seams", action="store_true", help="also write NAME_seams.png: the input panorama with the "
                    "model's camera regions outlined (models with physical cameras)")
    rm.add_argument("--size", default=None, help="output WIDTHxHEIGHT (default: the panorama's, 1280x960 "
                    "perspective, 1024x1024 cube faces)")
    rm.add_argument("--depth", type=float, default=None, help="non-central models: depth (m) the correction is "
                    "made for (default: the model's, e.g. its stitching sphere)")
    _batch_arguments(rm, "local for 200 images or more on 4 cores or more, else this process")
    rm.set_defaults(func=cmd_remap)

    hd = sub.add_parser("head", help="heads from factory calibration files",
                        description="panok head import FILE -o MODEL.json: the calibrated model of the head's "
                        "stitched panoramas from its factory calibration alone (no control points).")
    hsub = hd.add_subparsers(dest="head_command", metavar="COMMAND")
    hi = hsub.add_parser("import", help="a factory calibration (ladybug.conf / *.cal) -> a ladybug-rig model",
                         description="The non-central model of the head's stitched panoramas from its factory file "
                         "alone: the cameras' real poses, their lenses' extent, the file's stitching sphere; pose "
                         "identity (room frame = head frame). docs/formats.md, 'A model from the file'.")
    hi.add_argument("file", help="the factory calibration (ladybug.conf / *.cal)")
    hi.add_argument("-o", "--output", required=True, help="the model (JSON)")
    hi.add_argument("--image-size", default="2048x1024", help="the panoramas' WIDTHxHEIGHT (default 2048x1024)")
    hi.add_argument("--sphere-radius", type=float, default=None, help="stitching sphere radius, m, as the "
                    "stitcher used (default: the file's SurfaceParameter; inf: at infinity)")
    hi.set_defaults(func=cmd_head_import)
    hd.set_defaults(func=lambda a: (hd.print_help(), EXIT_BAD_INPUT)[1])

    st = sub.add_parser("stitch", help="stitch one shot's raw images into a panorama through a factory calibration",
                        description="The raw images of one shot (upright portrait as the camera delivers them, full "
                        "or integer-reduced resolution, in the file's camera order) -> an equirectangular panorama "
                        "(docs/conventions.md) with an alpha channel (0 where no camera sees): seams by the "
                        "nearest axis from the head origin among the cameras that see the sphere point, feathered, "
                        "the file's falloff correction applied.")
    st.add_argument("file", help="the factory calibration (ladybug.conf / *.cal)")
    st.add_argument("raws", nargs="+", help="the raw images, camera 0 first")
    st.add_argument("-o", "--output", required=True, help="the panorama (PNG, BGRA)")
    st.add_argument("--size", default="2048x1024", help="panorama WIDTHxHEIGHT (default 2048x1024)")
    st.add_argument("--sphere-radius", type=float, default=None, help="stitching sphere radius, m (default: the "
                    "file's SurfaceParameter)")
    st.add_argument("--blend", type=float, default=None, help="feathering width across seams, panorama px "
                    "(default: the file's MaxBlendingWidth at 2048 px wide, scaled; 0: hard seams)")
    st.add_argument("--no-falloff", action="store_true", help="do not apply the file's falloff correction")
    st.add_argument("--seams", default=None, help="also write this PNG: each pixel's camera index (255: none)")
    st.set_defaults(func=cmd_stitch)

    ex = sub.add_parser("export", help="export a calibration to COLMAP or mrcal",
                        description="colmap: a COLMAP reconstruction (pycolmap; binary, or text with --text) with "
                        "the panorama's EQUIRECTANGULAR camera, rig, frame, image and the control points; for a "
                        "ladybug-rig model also the six-camera rig (DIR/rig) and DIR/rig_config.json. mrcal: a "
                        "LENSMODEL_LONLAT .cameramodel (exact for equirect, the best central approximation otherwise).")
    ex.add_argument("target", choices=["colmap", "mrcal"], help="colmap or mrcal")
    ex.add_argument("model", help="model file (JSON)")
    ex.add_argument("-o", "--output", required=True, help="folder (colmap) or FILE.cameramodel (mrcal)")
    ex.add_argument("--text", action="store_true", help="colmap: write the text format instead of binary")
    ex.set_defaults(func=cmd_export)

    co = sub.add_parser("compare", help="cross-validated comparison of panok's models and mrcal baselines",
                        description="k-fold cross-validation on the same splits for every registered panok model "
                        "and every mrcal baseline (mrcal LONLAT; mrcal splined, one per camera region); writes "
                        "DIR/compare.md, DIR/compare.csv and DIR/compare.png.")
    co.add_argument("points", help="control points CSV: id,X,Y,Z,u,v")
    co.add_argument("--image-size", required=True, help="panorama size WIDTHxHEIGHT, e.g. 2048x1024")
    co.add_argument("-o", "--output", default="panok-compare", help="output folder (default ./panok-compare)")
    co.add_argument("--folds", type=int, default=5, help="number of folds (default 5)")
    co.add_argument("--seed", type=int, default=0, help="seed of the splits (default 0)")
    co.add_argument("--head", default="ladybug2", help="nominal head for the rig model and mrcal's regions")
    co.set_defaults(func=cmd_compare)

    dm = sub.add_parser("demo", help="the whole paper pipeline on the bundled room, report with tables and figures",
                        description="Run the paper's method (elliptic coordinates, SVD, K-Means non-uniform grid, "
                        "DLT with IOP/EOP, both systems) and every registered model on the bundled Ladybug2 room; "
                        "write DIR/report.md with Tables 1-6 and PNG figures.")
    dm.add_argument("-o", "--output", default="panok-demo", help="output folder (default ./panok-demo)")
    dm.add_argument("--seed", type=int, default=None, help="simulate a room with this seed instead of the bundled one")
    dm.add_argument("--check-points", type=int, default=400, help="check points of a simulated room (with --seed)")
    dm.add_argument("--quick", action="store_true", help="skip the rig-accuracy table over other simulated rooms")
    dm.set_defaults(func=cmd_demo)
    return p


def main(argv=None):
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code) if e.code is not None else 0
    if not getattr(a, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return a.func(a)
    except CalibrationError as e:
        print(f"panok: calibration failed: {e}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    except (PanokError, ValueError) as e:
        if not isinstance(e, PanokError):
            raise
        print(f"panok: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("panok: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
