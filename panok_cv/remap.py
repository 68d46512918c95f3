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


def remap_files(model, images, out_dir, view="equirect", progress=None, **view_options):
    """Remap each image file into out_dir (same names, a suffix per cube face). Returns (written, failed)
    where failed lists (path, reason) of images that could not be read or written; the others are done."""
    out = Path(out_dir)
    maps = view_maps(model, view, **view_options)
    written, failed = [], []
    for k, path in enumerate(images):
        if progress:
            progress(f"remapping {k + 1}/{len(images)}: {path}")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            failed.append((str(path), "cannot be read as an image"))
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
    return written, failed
