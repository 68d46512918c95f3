"""``panok sfm``: a sequence of stitched panoramas from a calibrated head -> a COLMAP reconstruction.

Steps (pycolmap, CPU): the panoramas are re-sampled into virtual views (panok_cv.views: one central
camera per physical camera for ``rig``); SIFT on each view with its mask (prepare.py: these per-panorama
stages are one batch task a panorama, in this process or on Dask); the views become a COLMAP rig
(each view's calibrated pose in the head, its translation metric) and each panorama a frame; sequential
or exhaustive matching with rig verification; incremental mapping with the rig and the intrinsics held
fixed; for rig views the rig is then refined on the sequence's own observations (rig_refinement.py:
rotations, centres and lens terms, each held to the calibration by a prior, so the scale stays metric).
Everything is built in a temporary folder beside the output, which then replaces it in one rename.
"""
import contextlib
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from tqdm import tqdm

from panok_cv import batch
from panok_cv.errors import InputError, PanokError
from panok_cv.io import check_output_folder, atomic_write_text
from panok_cv.poses import poses_csv_text
from panok_cv.views import build_views

from .export import rigid_from_pose
from .prepare import (COLMAP_LOG_LEVEL, ViewsJob, extract_view, prepare_panorama, read_grey, render_panorama,
                      write_features, write_layout)

DEFAULT_MAX_FEATURES = 8192        # per panorama, split over its views by the area each keeps
SEQUENTIAL_OVERLAP = 10            # frames each frame is matched with (sequential matching)
MATCHERS = ("sequential", "exhaustive")


class ReconstructionError(PanokError, RuntimeError):
    """The panoramas gave no reconstruction (too few matches, no initial pair...)."""


@dataclass
class SfmResult:
    """reconstruction: the largest pycolmap.Reconstruction; names: panorama base names in input order;
    poses: head_from_world (R, t) of each, None if not registered; views: the mode used; metric: whether
    the reconstruction's unit is the metre; refined_model: the model with the refined rig (or None);
    seconds: per stage; stats: the report's numbers."""
    reconstruction: object
    names: list
    poses: list
    views: str
    metric: bool
    refined_model: object = None
    seconds: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def check_panoramas(paths, image_size):
    """(names, paths) of panorama files, all checked before anything is written: readable images of the
    model's image size, unique base names, at least two. Each is read here and again when its views are
    rendered, so memory does not grow with the length of the sequence."""
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise InputError(f"sfm: {len(paths)} panorama given, at least 2 needed")
    names = [p.name for p in paths]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"sfm: panorama names must be unique without their folders: {', '.join(dup)} repeats")
    for p in paths:
        if not p.is_file():
            raise InputError(f"{p}: no such panorama file")
        img = read_grey(p)
        if img is None:
            raise InputError(f"{p}: cannot be read as an image")
        if (img.shape[1], img.shape[0]) != tuple(image_size):
            raise InputError(f"{p}: is {img.shape[1]}x{img.shape[0]}, the model is for {image_size[0]}x{image_size[1]} "
                             "panoramas")
    return names, paths


def check_shots(folders, calibration):
    """(names, shots) of raw shots, all checked before anything is written: each folder holds one image
    per camera of the factory file, cam0.* ... camN.* (the file's order), readable, each camera's the same
    upright portrait size in every shot (its sensor's, or that divided by an integer); unique folder
    names; at least two shots. shots: per shot the tuple of its raw images' paths."""
    folders = [Path(f) for f in folders]
    if len(folders) < 2:
        raise InputError(f"sfm --raw: {len(folders)} shot given, at least 2 needed")
    names = [f"{f.name}.png" for f in folders]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"sfm --raw: shot folder names must be unique: {', '.join(n[:-4] for n in dup)} repeats")
    shots, sizes = [], None
    for f in folders:
        if not f.is_dir():
            raise InputError(f"{f}: not a folder of one shot's raw images (cam0.png ...)")
        paths = []
        for k in range(len(calibration.cameras)):
            found = sorted(f.glob(f"cam{k}.*"))
            if len(found) != 1:
                raise InputError(f"{f}: expected one image cam{k}.* (camera {k} of {len(calibration.cameras)}), "
                                 f"found {len(found)}")
            paths.append(found[0])
        shape = []
        for k, p in enumerate(paths):
            img = read_grey(p)
            if img is None:
                raise InputError(f"{p}: cannot be read as an image")
            calibration.cameras[k].reduction((img.shape[1], img.shape[0]))     # refuses a wrong size, naming it
            shape.append((img.shape[1], img.shape[0]))
        if sizes is not None and shape != sizes:
            raise InputError(f"{f}: its raw images' sizes {shape} differ from the first shot's {sizes}")
        sizes = shape
        shots.append(tuple(paths))
    return names, shots, sizes


def reconstruct_raw(calibration, shots, output, matcher="sequential", max_features=DEFAULT_MAX_FEATURES,
                    refine_rig=True, seed=0, progress=True, scheduler=None, workers=None):
    """Reconstruct a sequence of raw shots (folders of one shot's raw images each, cam0.* ...) of the head
    whose factory calibration is ``calibration`` into ``output``, as :func:`reconstruct` does for
    panoramas: the views are the real cameras (views.raw_views: ideal equidistant fisheyes at their own
    centres and rotations, the real lenses mapped through the file's splines), a rig with the file's
    poses, held in mapping and then refined on the sequence (``refine_rig``, as for panoramas: per camera
    a rotation, a centre shift and a radial lens term, held to the file by the priors, so what the head
    drifted since its factory calibration comes out of the sequence; the raw images are re-sampled
    through the refined views; the file itself is not rewritten). Metric. panoramas.csv holds the head
    poses, one row per shot. scheduler, workers: where the per-shot stages run, as for :func:`reconstruct`."""
    from panok_cv.views import raw_views
    if matcher not in MATCHERS:
        raise InputError(f"sfm: --matcher must be one of {', '.join(MATCHERS)}, got {matcher!r}")
    if int(max_features) < 100:
        raise InputError(f"sfm: --max-features must be at least 100, got {max_features}")
    scheduler, workers = batch.check_scheduler(scheduler, workers)
    output = check_output_folder(output)
    names, inputs, sizes = check_shots(shots, calibration)
    vs = raw_views(calibration, sizes)
    source = SimpleNamespace(name=f"the factory file {calibration.path} (serial {calibration.serial}), raw images",
                             image_size=sizes[0])
    stages = _Stages(progress)
    return _built_into(output, lambda work: _reconstruct_in(work, source, names, inputs, "raw", vs, matcher,
                                                            int(max_features), bool(refine_rig), seed, stages,
                                                            scheduler, workers))


def _built_into(output, build):
    """build(work) in a new folder beside ``output`` (COLMAP's log quiet meanwhile), then that folder
    renamed over ``output``; on any failure it is removed and ``output`` left as it was."""
    output.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{output.name}.", dir=output.parent))
    log_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = COLMAP_LOG_LEVEL
    try:
        result = build(work)
        _replace_folder(work, output)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    finally:
        pycolmap.logging.minloglevel = log_level
    return result


def read_mask(path, image_size):
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: the mask cannot be read as an image")
    if (img.shape[1], img.shape[0]) != tuple(image_size):
        raise InputError(f"{path}: the mask is {img.shape[1]}x{img.shape[0]}, the panoramas {image_size[0]}x{image_size[1]}")
    return img


def _feature_budget(views, max_features):
    area = np.array([max(int((v.mask > 0).sum()), 1) for v in views], float)
    return [max(64, int(round(max_features * a / area.sum()))) for a in area]


def rig_config(views):
    """COLMAP's rig of the views: view 0 the reference sensor; view k's cam_from_rig from the views'
    poses in the head frame (x_head = R_k x_k + c_k)."""
    R0, c0 = views[0].head_from_view, views[0].centre
    cams = []
    for k, v in enumerate(views):
        if k == 0:
            cams.append(pycolmap.RigConfigCamera(ref_sensor=True, image_prefix=f"{v.name}/"))
            continue
        R = v.head_from_view.T @ R0
        t = v.head_from_view.T @ (c0 - v.centre)
        cams.append(pycolmap.RigConfigCamera(ref_sensor=False, image_prefix=f"{v.name}/", cam_from_rig=rigid_from_pose(R, t)))
    return pycolmap.RigConfig(cameras=cams)


def head_poses(rec, views, names):
    """head_from_world (R, t) of each panorama from the reconstruction (None where not registered)."""
    out = []
    for name in names:
        pose = None
        for v in views:
            image = rec.find_image_with_name(f"{v.name}/{name}")
            if image is not None and image.has_pose:
                m = image.cam_from_world().matrix()
                R = v.head_from_view @ m[:, :3]
                pose = (R, v.head_from_view @ m[:, 3] + v.centre)
                break
        out.append(pose)
    return out


class _Stages:
    """Stage timing and one progress bar per stage (tqdm on stderr)."""

    def __init__(self, enabled):
        self.enabled, self.seconds = enabled, {}

    @contextlib.contextmanager
    def stage(self, name, total=1, unit="stage"):
        """Time the block as stage ``name``; yields its progress bar (one step unless ``total``)."""
        t0 = time.perf_counter()
        with tqdm(total=total, desc=f"panok sfm: {name}", unit=unit, disable=not self.enabled, file=sys.stderr,
                  leave=True, dynamic_ncols=True) as bar:
            yield bar
            if total == 1 and bar.n == 0:
                bar.update(1)
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def run(self, name, fn):
        with self.stage(name):
            return fn()


def reconstruct(model, panoramas, output, views="auto", matcher="sequential", max_features=DEFAULT_MAX_FEATURES,
                mask=None, refine_rig=None, seed=0, progress=True, scheduler=None, workers=None):
    """Reconstruct a sequence of panoramas (file paths) taken with the calibrated head ``model`` into
    the folder ``output`` (replaced as a whole when done): sparse/ (COLMAP binary, rigs and frames),
    panoramas.csv, report.md, model-refined.json (rig refined), images/, masks/, database.db.
    refine_rig: None = yes for rig views. scheduler, workers: where the per-panorama stages (views, masks,
    SIFT) run (panok_cv.batch: none, local or a Dask scheduler's address; default none: in this process
    COLMAP's extractor already runs one image a core, and a local cluster was slower, benchmarks/BATCH.md;
    the features go into the database from here; matching and mapping are COLMAP's, here).
    Returns an :class:`SfmResult`; raises InputError for bad input (nothing written) and
    ReconstructionError when no reconstruction comes out."""
    if matcher not in MATCHERS:
        raise InputError(f"sfm: --matcher must be one of {', '.join(MATCHERS)}, got {matcher!r}")
    if int(max_features) < 100:
        raise InputError(f"sfm: --max-features must be at least 100, got {max_features}")
    scheduler, workers = batch.check_scheduler(scheduler, workers)
    output = check_output_folder(output)
    names, paths = check_panoramas(panoramas, model.image_size)
    pano_mask = read_mask(mask, model.image_size) if mask is not None else None
    mode, vs = build_views(model, views, pano_mask)
    refine = (mode == "rig") if refine_rig is None else bool(refine_rig)
    if refine and mode != "rig":
        raise InputError(f"sfm: --refine-rig needs rig views, not {mode}")
    stages = _Stages(progress)
    return _built_into(output, lambda work: _reconstruct_in(work, model, names, paths, mode, vs, matcher,
                                                            int(max_features), refine, seed, stages, scheduler,
                                                            workers))


def _prepare(work, names, inputs, vs, max_features, stages, client):
    """Views, masks and SIFT features of every input into work/images, work/masks, work/database.db:
    one batch task an input on ``client`` (a Dask client), or in this process (None: there COLMAP's
    extractor runs one image a core, one call a view)."""
    image_dir, mask_dir, db = work / "images", work / "masks", work / "database.db"
    ids = write_layout(db, vs, names)
    budget = _feature_budget(vs, max_features)
    items = list(zip(names, inputs))
    if client is None:
        _render(work, items, vs, stages, None)
        with stages.stage("features", len(vs), "view") as b:
            for v, n in zip(vs, budget):
                extract_view(db, image_dir, mask_dir, v, names, n)
                b.update(1)
        return
    job = ViewsJob.of(vs, image_dir, mask_dir, budget)
    with stages.stage("views and features", len(items), "pano") as b:
        for (name, _), features in batch.run(prepare_panorama, job, items, client=client, progress=False):
            write_features(db, ids, vs, name, features)
            b.update(1)
    unseen = [f"{v.name}/{name}" for v in vs for name in names if not (image_dir / v.name / name).is_file()]
    if unseen:
        raise InputError(f"sfm: the workers wrote views this machine cannot see ({unseen[0]} and {len(unseen) - 1} more "
                         f"missing in {image_dir}): they need the output folder's parent at the same path")


def _render(work, items, vs, stages, client):
    """The views and masks of every input (name, source) into work/images and work/masks."""
    job = ViewsJob.of(vs, work / "images", work / "masks")
    with stages.stage("views", len(items), "pano") as b:
        for _ in batch.run(render_panorama, job, items, "none" if client is None else None, client=client,
                           progress=False):
            b.update(1)


def _reconstruct_in(work, model, names, paths, mode, vs, matcher, max_features, refine, seed, stages, scheduler,
                    workers):
    with contextlib.ExitStack() as stack:
        where = scheduler or "none"         # by default here: COLMAP's extractor already runs one image a core
        client = None if where == "none" else stack.enter_context(batch.connect(where, workers))
        pycolmap.set_random_seed(int(seed))
        _prepare(work, names, paths, vs, max_features, stages, client)
        return _reconstruct_prepared(work, model, names, paths, mode, vs, matcher, refine, seed, stages, client)


def _reconstruct_prepared(work, model, names, paths, mode, vs, matcher, refine, seed, stages, client):
    image_dir, db = work / "images", work / "database.db"
    rigged = len(vs) > 1
    with pycolmap.Database.open(str(db)) as d:      # the frames (a single view: a rig of one)
        pycolmap.apply_rig_config([rig_config(vs)], d)

    def match():
        mo = pycolmap.FeatureMatchingOptions()
        mo.use_gpu = False
        if rigged:
            mo.rig_verification = True
            mo.skip_image_pairs_in_same_frame = True
        if matcher == "sequential":
            po = pycolmap.SequentialPairingOptions(overlap=SEQUENTIAL_OVERLAP, loop_detection=False,
                                                   expand_rig_images=rigged)
            pycolmap.match_sequential(db, matching_options=mo, pairing_options=po, device=pycolmap.Device.cpu)
        else:
            pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    stages.run("matching", match)

    def mapping():
        opts = pycolmap.IncrementalPipelineOptions(ba_refine_sensor_from_rig=False, ba_refine_focal_length=False,
                                                   ba_refine_principal_point=False, ba_refine_extra_params=False)
        opts.random_seed = int(seed)
        sparse = work / "mapping"
        sparse.mkdir()
        return pycolmap.incremental_mapping(db, image_dir, sparse, opts)
    recs = stages.run("mapping", mapping)
    if not recs:
        raise ReconstructionError("no reconstruction: the mapper found no initial pair (too few matches between "
                                  "the panoramas' views; more features, more overlap, or exhaustive matching may help)")
    rec = max(recs.values(), key=lambda r: (r.num_reg_frames(), r.num_points3D()))
    refined, changes = None, None
    if refine:
        from .rig_refinement import refine_rig
        before = float(rec.compute_mean_reprojection_error())
        try:
            refined, vs, changes = stages.run("refinement", lambda: refine_rig(rec, vs, model))
        except (ValueError, np.linalg.LinAlgError) as e:
            raise ReconstructionError(f"the rig refinement failed ({e}); --no-refine-rig keeps the calibrated rig") \
                from None
        _render(work, list(zip(names, paths)), vs, stages, client)     # again, through the refined views
    poses = head_poses(rec, vs, names)
    if sum(p is not None for p in poses) < 2:
        raise ReconstructionError(f"no reconstruction: {sum(p is not None for p in poses)} of {len(names)} panoramas "
                                  "registered")
    rec.update_point_3d_errors()
    shutil.rmtree(work / "mapping")
    (work / "sparse").mkdir()
    rec.write(str(work / "sparse"))
    result = SfmResult(rec, names, poses, mode, metric=mode in ("rig", "raw"), refined_model=refined,
                       seconds=stages.seconds)
    result.stats = reconstruction_stats(rec, names, poses, vs)
    if changes is not None:
        result.stats["refinement"] = {"reprojection_before_px": before, "views": changes}
    atomic_write_text(work / "panoramas.csv", poses_csv_text(names, poses))
    if refined is not None:
        from panok_cv.model_io import save_model
        save_model(refined, work / "model-refined.json")
    atomic_write_text(work / "report.md", report_text(result, model))
    return result


def reconstruction_stats(rec, names, poses, views):
    return {"panoramas": len(names), "registered": sum(p is not None for p in poses),
            "images": rec.num_reg_images(), "views_per_panorama": len(views), "points": rec.num_points3D(),
            "mean_reprojection_px": float(rec.compute_mean_reprojection_error()),
            "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0}


def _refined_where(result):
    if result.refined_model is not None:
        return "yes, model-refined.json"
    return "yes, in sparse/ (the rig of the reconstruction)" if "refinement" in result.stats else "no"


def report_text(result, model):
    s = result.stats
    scale = ("metric: the rig's baselines are the calibrated camera centres (metres)" if result.metric else
             "arbitrary: every view shares one centre, nothing in the data fixes the scale")
    lines = ["# panok sfm report", "",
             f"- model: {model.name} ({model.image_size[0]}x{model.image_size[1]})",
             f"- views: {result.views} ({s['views_per_panorama']} per panorama)",
             f"- registered panoramas: {s['registered']} of {s['panoramas']}",
             f"- registered images: {s['images']}",
             f"- 3-D points: {s['points']}",
             f"- mean reprojection error: {s['mean_reprojection_px']:.3f} px",
             f"- mean track length: {s['mean_track_length']:.2f}",
             f"- scale: {scale}",
             f"- rig refined: {_refined_where(result)}",
             ""]
    if "refinement" in s:
        r = s["refinement"]
        lines += ["## Rig refinement", "",
                  f"Mean reprojection error {r['reprojection_before_px']:.3f} px with the calibrated rig, "
                  f"{s['mean_reprojection_px']:.3f} px refined. Per view, what the sequence changed (centres held to "
                  "the calibration by their priors, so the scale stays metric):", "",
                  "| view | rotation (deg) | centre shift (mm) | k0 | k1 |", "|---|---|---|---|---|"]
        lines += [f"| {c['view']} | {c['rotation_deg']:.4f} | {c['centre_shift_mm']:.2f} | {c['k0']:+.5f} | {c['k1']:+.5f} |"
                  for c in r["views"]]
        lines.append("")
    lines += ["| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in result.seconds.items()]
    lines += [f"| total | {sum(result.seconds.values()):.1f} |", ""]
    return "\n".join(lines)


def _replace_folder(work, output):
    """Put the finished ``work`` folder at ``output``: an existing output folder is moved aside first and
    deleted after, so ``output`` is either the old folder or the new one, never a half-written one."""
    old = None
    if output.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{output.name}.old.", dir=output.parent))
        os.rename(output, old / "previous")
    os.rename(work, output)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
