"""Apply a calibration to panorama images: corrected equirectangular panoramas or perspective views.

Maps come from the model's initUndistortRectifyMap, once per view, and are reused for every image;
cv2.remap does the resampling (BORDER_WRAP on panoramas, so the seam is continuous).
"""
import json
import os
from collections import Counter, OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import FileFormatError, InputError
from .io import atomic_write_bytes, check_output_folder

CUBE_FACES = {"front": (0.0, 0.0), "right": (90.0, 0.0), "back": (180.0, 0.0), "left": (-90.0, 0.0),
              "up": (0.0, 90.0), "down": (0.0, -90.0)}


def view_rotation(yaw_deg, pitch_deg):
    """R for initUndistortRectifyMap: the output view looks yaw_deg to the right of the panorama centre
    and pitch_deg up (head frame: x right, y down, z forward)."""
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    Ry = cv2.Rodrigues(np.array([0.0, yaw, 0.0]))[0]     # about head y (down): +yaw turns right
    Rx = cv2.Rodrigues(np.array([pitch, 0.0, 0.0]))[0]   # about head x: +pitch looks up (towards -y)
    head_from_view = Ry @ Rx
    return head_from_view.T


def perspective_matrix(size, fov_deg):
    w, h = size
    if not 1.0 <= fov_deg < 179.0:
        raise InputError(f"--fov: expected a horizontal field of view between 1 and 179 degrees, got {fov_deg}")
    f = (w / 2.0) / np.tan(np.deg2rad(fov_deg) / 2.0)
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def view_maps(model, view="equirect", size=None, yaw=0.0, pitch=0.0, fov=90.0, depth=None):
    """[(suffix, map1, map2, border)] for the requested view; view 'cube' gives the six faces."""
    if view == "equirect":
        size = size or model.image_size
        R = view_rotation(yaw, pitch) if (yaw or pitch) else None
        m1, m2 = model.initUndistortRectifyMap(R, None, size, cv2.CV_32FC1, depth=depth)
        return [("", m1, m2)]
    if view in ("perspective", "cube"):
        size = size or ((1024, 1024) if view == "cube" else (1280, 960))
        K = perspective_matrix(size, 90.0 if view == "cube" else fov)
        views = CUBE_FACES.items() if view == "cube" else [("", (yaw, pitch))]
        out = []
        for name, (y, p) in views:
            m1, m2 = model.initUndistortRectifyMap(view_rotation(y, p), K, size, cv2.CV_32FC1, depth=depth)
            out.append((f"_{name}" if name else "", m1, m2))
        return out
    raise InputError(f"--view: expected equirect, perspective or cube, got {view!r}")


def remap_image(image, map1, map2):
    return cv2.remap(image, map1, map2, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def seam_overlay(image, cams):
    """``image`` (H, W[, C], uint8 or uint16) with the boundaries of the camera-index map ``cams`` (H, W)
    drawn in red (BGR): where a pixel's camera differs from its right or lower neighbour's."""
    edge = np.zeros(cams.shape, bool)
    edge[:, :-1] |= cams[:, :-1] != cams[:, 1:]
    edge[:-1, :] |= cams[:-1, :] != cams[1:, :]
    out = np.repeat(image[:, :, None], 3, axis=2) if image.ndim == 2 else image.copy()
    top = np.iinfo(out.dtype).max if out.dtype.kind in "ui" else 1.0
    red = np.zeros(out.shape[2], out.dtype)
    red[2] = top
    if out.shape[2] == 4:
        red[3] = top
    out[edge] = red
    return out


def panorama_cameras(model):
    """(H, W) camera index of every pixel of the model's panorama (its seams), or None."""
    w, h = model.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    cams = model.camera_of_pixel(np.column_stack([u.ravel(), v.ravel()]))
    return None if cams is None else cams.reshape(h, w)


def read_image(path):
    """An image file as cv2 reads it, or None with the reason (OpenCV's own warning kept off stderr)."""
    p = Path(path)
    if not p.is_file():
        return None, "no such file" if not p.exists() else "is not a file"
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    finally:
        cv2.utils.logging.setLogLevel(previous)
    return img, None if img is not None else "cannot be read as an image"


MAPS_KEPT = 2                  # jobs whose maps a process keeps (a cube's six 1024x1024 faces: 50 MB)
_MADE = OrderedDict()          # job key -> (maps, seam map)


class RemapJob:
    """What every image of a remap batch needs: the model (as its JSON text: small, and the same bytes on
    every worker), the view and its options, and the output folder. Its maps (and the seam map) are
    made on first use, once in each process that runs its images (batch.run ships one job a worker)."""

    def __init__(self, model, out_dir, view="equirect", seams=False, **view_options):
        from .model_io import model_to_dict
        self.model_text = json.dumps(model_to_dict(model), sort_keys=True)
        self.out_dir, self.view, self.seams, self.view_options = str(out_dir), view, bool(seams), view_options
        view_maps(model, view, **{**view_options, "size": (8, 8)})     # a bad view fails here, not per image
        from .batch import job_key
        self.key = job_key(self.model_text, self.view, self.seams, self.view_options)   # batch.Manifest's
        self._model = model

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_model"}

    def __setstate__(self, state):
        self.__dict__.update(state, _model=None)

    @property
    def model(self):
        if self._model is None:
            from .model_io import model_from_dict
            self._model = model_from_dict(json.loads(self.model_text))
        return self._model

    def maps(self):
        """(maps, seam map) of this job: made once a process for each model and options (the last
        MAPS_KEPT kept), so a worker that ran a batch of this job runs the next without making them again."""
        if self.key not in _MADE:
            _MADE[self.key] = (view_maps(self.model, self.view, **self.view_options),
                               panorama_cameras(self.model) if self.seams else None)
            while len(_MADE) > MAPS_KEPT:
                _MADE.popitem(last=False)
        _MADE.move_to_end(self.key)
        return _MADE[self.key]


def remap_one(job, path):
    """Remap one image file of ``job`` into its folder. Returns (written paths, None) or ([], why) for an
    image that cannot be read, has the wrong size or cannot be encoded; nothing of it is written then."""
    img, why = read_image(path)
    if img is None:
        return [], why
    h, w = img.shape[:2]
    model = job.model
    if (w, h) != tuple(model.image_size):
        return [], f"is {w}x{h}, the model is for {model.image_size[0]}x{model.image_size[1]}"
    maps, cams = job.maps()
    stem, ext = Path(path).stem, Path(path).suffix or ".png"
    encoded = []
    for suffix, m1, m2 in maps:
        ok, data = cv2.imencode(ext, remap_image(img, m1, m2))
        if not ok:
            return [], f"cannot be encoded as {ext}"
        encoded.append((f"{stem}{suffix}{ext}", data))
    if cams is not None:
        encoded.append((f"{stem}_seams.png", cv2.imencode(".png", seam_overlay(img, cams))[1]))
    written = []
    for name, data in encoded:
        target = Path(job.out_dir) / name
        atomic_write_bytes(target, data.tobytes())
        written.append(str(target))
    return written, None


@dataclass
class RemapSummary:
    """What a remap batch did: ``done`` images remapped (``written`` files), ``skipped`` images the
    folder's log had done for the same model and options, ``failed`` the (path, reason) of the images that
    could not be read or written, in the inputs' order. Counts, not names: a survey's run holds no list
    that grows with its images (the outputs are named from the inputs, the log lists them)."""
    done: int
    written: int
    skipped: int
    failed: list


def remap_files(model, images, out_dir, view="equirect", seams=False, scheduler=None, workers=None, progress=True,
                **view_options):
    """Remap each image file into out_dir (same names, a suffix per cube face; with seams also
    NAME_seams.png, the input with the model's camera regions outlined), one task per image on
    ``scheduler`` (batch.run: none, local or an address; default by the batch's size). Images the
    folder's manifest lists as done for the same model and options are skipped. ``images``: a sequence of
    paths (read twice: once to check the names, once as the tasks go out). Returns a RemapSummary."""
    from .batch import Manifest, check_scheduler, run
    scheduler, workers = check_scheduler(scheduler, workers)
    job = RemapJob(model, out_dir, view=view, seams=seams, **view_options)
    out_dir = check_output_folder(out_dir)
    images = images if isinstance(images, Sequence) else list(images)
    repeated = repeated_names(images)
    if repeated:
        raise InputError(f"remap: input names must be unique in one output folder: {', '.join(repeated)} repeats")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileFormatError(f"{out_dir}: cannot create the output folder ({e.strerror})") from None
    manifest = Manifest(out_dir, job.key)
    done_before = np.fromiter((manifest.done(Path(p).name) for p in images), dtype=bool, count=len(images))
    skipped = int(done_before.sum())       # (a byte an image: the log asked once)
    todo = (str(p) for p, was in zip(images, done_before) if not was)
    done, written, failed = 0, 0, []
    for path, (out, why) in run(remap_one, job, todo, scheduler, workers, progress=progress,
                                total=len(images) - skipped):
        if why is not None:
            failed.append((path, why))
            continue
        manifest.record(Path(path).name, out)
        done, written = done + 1, written + len(out)
    _remove_leftovers(out_dir)
    if failed:
        bad = {path for path, _ in failed}
        order = {p: k for k, p in enumerate(map(str, images)) if p in bad}
        failed.sort(key=lambda f: order[f[0]])
    return RemapSummary(done, written, skipped, failed)


def repeated_names(paths):
    """The file names that occur more than once among ``paths``, sorted. Found by the names' hashes (8
    bytes a path held, not the names); only names whose hash repeats are then compared themselves."""
    hashes = np.fromiter((hash(Path(p).name) for p in paths), dtype=np.int64, count=len(paths))
    hashes.sort()
    twice = set(hashes[1:][hashes[1:] == hashes[:-1]].tolist())
    if not twice:
        return []
    counts = Counter(Path(p).name for p in paths if hash(Path(p).name) in twice)
    return sorted(name for name, k in counts.items() if k > 1)


def _remove_leftovers(out_dir):
    """Remove the temporary files (io.atomic_write_bytes' .NAME.XXXX.tmp) beside a whole NAME: what a
    worker killed mid-write left when its image was then written elsewhere (or by an earlier run)."""
    with os.scandir(out_dir) as entries:
        for entry in entries:
            name = entry.name
            if not (name.startswith(".") and name.endswith(".tmp")):
                continue
            if (Path(out_dir) / name[1:].rsplit(".", 2)[0]).is_file():
                Path(entry.path).unlink(missing_ok=True)
