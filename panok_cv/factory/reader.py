"""The Ladybug SDK's factory calibration text format (``ladybug.conf`` / ``*.cal``), read line by line.

The format (docs/formats.md has the whole of it): header lines ``Key value...``; one
``BeginCamera ... EndCamera`` block a camera (Id, focalLength, RectifiedSpline / DistortedSpline /
3DSurfaceSpline / falloffCorrection warp ids, CamToLadybugEulerZYX, the Center and corner rows); one
``BeginWarp ... EndWarp`` block a bicubic tensor B-spline (Id, NumberKnots, KnotsX, KnotsY, NumberCoefs
nx ny, then nx * ny Coefs). ``#`` starts a comment line; the SDK ends the file with NUL bytes.
Every problem raises FileFormatError naming the file and line.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FileFormatError

SPLINE_DEGREE = 3
# camera keys: how many numbers each carries (the ones panok_cv uses must be there)
CAMERA_FIELDS = {"Id": 1, "focalLength": 2, "RectifiedSpline": 2, "DistortedSpline": 2, "CamToLadybugEulerZYX": 6,
                 "Center": 5, "TopLeft": 5, "BottomLeft": 5, "TopRight": 5, "BottomRight": 5, "3DSurfaceSpline": 3,
                 "falloffCorrection": 1, "falloffRed": 1, "falloffGreen": 1, "falloffBlue": 1, "crosstalk": 1}
REQUIRED_CAMERA = ("Id", "focalLength", "RectifiedSpline", "DistortedSpline", "CamToLadybugEulerZYX", "Center")
HEADER_NUMBERS = {"Resolution": 2, "NumCameras": 1, "SurfaceParameter": 1, "MaxBlendingWidth": 1}
MAX_FILE_BYTES = 64 * 1024 * 1024


@dataclass
class Warp:
    """A bicubic tensor B-spline on [0, 1]^2: clamped knots along x (first index) and y, coefs (nx, ny)."""
    id: int
    knots_x: np.ndarray
    knots_y: np.ndarray
    coefs: np.ndarray
    line: int = 0


@dataclass
class CalibrationText:
    """What a factory file says, checked for form (counts, finite numbers) but not yet interpreted."""
    path: str
    header: dict
    cameras: list                      # dicts of key -> tuple of numbers, plus "_line"
    warps: dict = field(default_factory=dict)   # id -> Warp


def _numbers(path, lineno, key, fields, count):
    if count is not None and len(fields) != count:
        raise FileFormatError(f"{path}, line {lineno}: {key} needs {count} number(s), got {len(fields)}")
    try:
        values = tuple(float(x) for x in fields)
    except ValueError:
        raise FileFormatError(f"{path}, line {lineno}: {key}: expected numbers, got {' '.join(fields)!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise FileFormatError(f"{path}, line {lineno}: {key}: expected finite numbers, got {' '.join(fields)!r}")
    return values


def _text(path):
    p = Path(path)
    if not p.exists():
        raise FileFormatError(f"{p}: no such factory calibration file")
    if not p.is_file():
        raise FileFormatError(f"{p}: is not a file, expected a Ladybug factory calibration (ladybug.conf)")
    raw = p.read_bytes()
    if len(raw) > MAX_FILE_BYTES:
        raise FileFormatError(f"{p}: {len(raw)} bytes is more than a factory calibration file can be")
    raw = raw.rstrip(b"\0")                       # the SDK writes a NUL byte at the end
    if b"\0" in raw:
        raise FileFormatError(f"{p}: binary data (NUL bytes before the end), expected the SDK's text format")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FileFormatError(f"{p}: not text (byte {e.start}), expected the SDK's text format") from None


def parse_calibration_text(path):
    """Read a factory file into a :class:`CalibrationText`; every problem raises FileFormatError."""
    text = _text(path)
    header, cameras, warps = {}, [], {}
    block, current, lines = None, None, text.splitlines()
    i = 0
    while i < len(lines):
        lineno, line = i + 1, lines[i].strip()
        i += 1
        if not line or line.startswith("#"):
            continue
        key, *fields = line.split()
        if block is None:
            if key == "BeginCamera":
                block, current = "camera", {"_line": lineno}
            elif key == "BeginWarp":
                block, current = "warp", {"_line": lineno}
            elif key in ("EndCamera", "EndWarp"):
                raise FileFormatError(f"{path}, line {lineno}: {key} without its Begin")
            elif key in HEADER_NUMBERS:
                header[key] = _numbers(path, lineno, key, fields, HEADER_NUMBERS[key])
            else:
                header[key] = " ".join(fields)
            continue
        if block == "camera":
            if key == "EndCamera":
                missing = [k for k in REQUIRED_CAMERA if k not in current]
                if missing:
                    raise FileFormatError(f"{path}, line {lineno}: camera block from line {current['_line']} has no "
                                          f"{', '.join(missing)}")
                cameras.append(current)
                block = None
            elif key in ("BeginCamera", "BeginWarp"):
                raise FileFormatError(f"{path}, line {lineno}: {key} inside the camera block from line "
                                      f"{current['_line']} (EndCamera missing)")
            elif key in CAMERA_FIELDS:
                current[key] = _numbers(path, lineno, key, fields, CAMERA_FIELDS[key])
            continue
        # warp block
        if key == "EndWarp":
            warps_id = _finish_warp(path, lineno, current)
            if warps_id.id in warps:
                raise FileFormatError(f"{path}, line {current['_line']}: warp Id {warps_id.id} appears twice")
            warps[warps_id.id] = warps_id
            block = None
        elif key in ("BeginCamera", "BeginWarp"):
            raise FileFormatError(f"{path}, line {lineno}: {key} inside the warp block from line "
                                  f"{current['_line']} (EndWarp missing)")
        elif key == "Coefs":
            values = list(fields)
            while i < len(lines) and lines[i].strip() and lines[i].split()[0] != "EndWarp":
                values += lines[i].split()
                i += 1
            current["Coefs"] = (lineno, _numbers(path, lineno, "Coefs", values, None))
        elif key in ("Id", "NumberKnots", "KnotsX", "KnotsY", "NumberCoefs"):
            current[key] = (lineno, _numbers(path, lineno, key, fields, {"Id": 1, "NumberKnots": 1,
                                                                         "NumberCoefs": 2}.get(key)))
    if block is not None:
        raise FileFormatError(f"{path}: the file ends inside the {block} block from line {current['_line']} "
                              f"(truncated?)")
    for key in ("Resolution", "SurfaceParameter"):
        if key not in header:
            raise FileFormatError(f"{path}: no {key} line, expected a Ladybug factory calibration (ladybug.conf)")
    n_cam = int(header.get("NumCameras", (len(cameras),))[0])
    if n_cam != len(cameras):
        raise FileFormatError(f"{path}: NumCameras {n_cam} but {len(cameras)} camera blocks")
    if len(cameras) < 2:
        raise FileFormatError(f"{path}: {len(cameras)} camera block(s), expected a multi-camera head")
    for cam in cameras:
        for key in ("RectifiedSpline", "DistortedSpline", "3DSurfaceSpline", "falloffCorrection"):
            for wid in cam.get(key, ()):
                if int(wid) not in warps:
                    raise FileFormatError(f"{path}, line {cam['_line']}: camera {int(cam['Id'][0])} names warp "
                                          f"{int(wid)} ({key}), which the file does not hold")
    return CalibrationText(str(path), header, cameras, warps)


def _finish_warp(path, lineno, w):
    for key in ("Id", "NumberKnots", "KnotsX", "KnotsY", "NumberCoefs", "Coefs"):
        if key not in w:
            raise FileFormatError(f"{path}, line {lineno}: warp block from line {w['_line']} has no {key}")
    n_knots = int(w["NumberKnots"][1][0])
    kx, ky = np.array(w["KnotsX"][1]), np.array(w["KnotsY"][1])
    for name, k in (("KnotsX", kx), ("KnotsY", ky)):
        if len(k) != n_knots:
            raise FileFormatError(f"{path}, line {w[name][0]}: {name} has {len(k)} knots, NumberKnots says {n_knots}")
        if np.any(np.diff(k) < 0):
            raise FileFormatError(f"{path}, line {w[name][0]}: {name} must not decrease")
    nx, ny = (int(v) for v in w["NumberCoefs"][1])
    if (nx, ny) != (len(kx) - SPLINE_DEGREE - 1, len(ky) - SPLINE_DEGREE - 1):
        raise FileFormatError(f"{path}, line {w['NumberCoefs'][0]}: NumberCoefs {nx} {ny} does not fit the knots of a "
                              f"bicubic spline ({len(kx) - 4} {len(ky) - 4})")
    coefs = np.array(w["Coefs"][1])
    if len(coefs) != nx * ny:
        raise FileFormatError(f"{path}, line {w['Coefs'][0]}: {len(coefs)} Coefs, NumberCoefs says {nx} x {ny} = "
                              f"{nx * ny}")
    return Warp(int(w["Id"][1][0]), kx, ky, coefs.reshape(nx, ny), w["_line"])
