"""Apply a calibration to panorama images: corrected equirectangular panoramas or perspective views.

Maps come from the model's initUndistortRectifyMap, once per view, and are reused for every image;
cv2.remap does the resampling (BORDER_WRAP on panoramas, so the seam is continuous).
"""
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError
from .io import atomic_write_bytes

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


def remap_files(model, images, out_dir, view="equirect", progress=None, seams=False, **view_options):
    """Remap each image file into out_dir (same names, a suffix per cube face; with seams also
    NAME_seams.png, the input with the model's camera regions outlined). Returns (written, failed)
    where failed lists (path, reason) of images that could not be read or written; the others are done."""
    out = Path(out_dir)
    maps = view_maps(model, view, **view_options)
    cams = panorama_cameras(model) if seams else None
    written, failed = [], []
    for k, path in enumerate(images):
        if progress:
            progress(f"remapping {k + 1}/{len(images)}: {path}")
        img, why = read_image(path)
        if img is None:
            failed.append((str(path), why))
            continue
        h, w = img.shape[:2]
        if (w, h) != tuple(model.image_size):
            failed.append((str(path), f"is {w}x{h}, the model is for {model.image_size[0]}x{model.image_size[1]}"))
            continue
        stem, ext = Path(path).stem, Path(path).suffix or ".png"
        for suffix, m1, m2 in maps:
            ok, data = cv2.imencode(ext, remap_image(img, m1, m2))
            if not ok:
                failed.append((str(path), f"cannot be encoded as {ext}"))
                break
            target = out / f"{stem}{suffix}{ext}"
            atomic_write_bytes(target, data.tobytes())
            written.append(str(target))
        if cams is not None:
            ok, data = cv2.imencode(".png", seam_overlay(img, cams))
            target = out / f"{stem}_seams.png"
            atomic_write_bytes(target, data.tobytes())
            written.append(str(target))
    return written, failed
