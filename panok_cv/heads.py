"""Nominal layouts of multi-camera panoramic heads: where each camera sits, where it looks, its lens.

A layout is data only (no projection code): it is the prior of the rig model and the input of the room
simulator. Frames as in docs/conventions.md: head x right, y down, z forward; camera z optical axis,
x along raw columns, y along raw rows. Lenses are equidistant fisheyes r = f (theta + k1 theta^3).

- ``ladybug2``: FLIR/Point Grey Ladybug2. Five side cameras 72 deg apart and one zenith camera, Sony
  ICX204AK 1024 x 768 sensors (side cameras portrait), 0.00465 mm pixels. The ring radius (4.2 cm) and
  the top camera's height (6.2 cm) are those of the Ladybug3 head the Ladybug2 shares its housing with
  (NCLT's Ladybug3 extrinsics: ring 4.17-4.19 cm, top camera 6.24 cm up). The lens (f = 2.15 mm, 462
  px/rad equidistant) is chosen so that every camera covers its nearest-axis part of the sphere with a
  margin of a few degrees; the paper does not give the lens. FLIR's default stitching sphere: 20 m.
- ``ladybug5p``: a real Ladybug5+ (serial 18408834), from its factory ladybug.conf (MIT-licensed, see
  NOTICE): side cameras on a 6.1 cm ring, top camera 7.5 cm up, 2464 x 2048 sensors, equidistant lenses
  of about 1235 px/rad (fitted to the file's DistortedSpline warps), 20 m stitching sphere.
"""
import json
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.interpolate import bisplev

from .errors import FileFormatError, InputError


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a head. head_from_camera: (3, 3) rotation; centre: (3,) metres in the head frame."""
    name: str
    head_from_camera: np.ndarray
    centre: np.ndarray
    focal_px: float
    principal_point: tuple
    sensor_size: tuple
    k1: float = 0.0

    @property
    def axis(self):
        """Optical axis (unit, head frame)."""
        return self.head_from_camera[:, 2]


@dataclass(frozen=True)
class HeadLayout:
    name: str
    cameras: tuple
    stitch_radius_m: float = 20.0
    source: str = ""

    def to_dict(self):
        return {"name": self.name, "stitch_radius_m": self.stitch_radius_m, "source": self.source,
                "cameras": [{"name": c.name, "head_from_camera": np.asarray(c.head_from_camera).tolist(),
                             "centre": np.asarray(c.centre).tolist(), "focal_px": c.focal_px,
                             "principal_point": list(c.principal_point), "sensor_size": list(c.sensor_size),
                             "k1": c.k1} for c in self.cameras]}

    @classmethod
    def from_dict(cls, d):
        cams = tuple(CameraSpec(name=c["name"], head_from_camera=np.array(c["head_from_camera"], float),
                                centre=np.array(c["centre"], float), focal_px=float(c["focal_px"]),
                                principal_point=tuple(c["principal_point"]), sensor_size=tuple(c["sensor_size"]),
                                k1=float(c.get("k1", 0.0))) for c in d["cameras"])
        return cls(name=d["name"], cameras=cams, stitch_radius_m=float(d.get("stitch_radius_m", 20.0)),
                   source=d.get("source", ""))


def _side_camera_frame(azimuth):
    """Camera frame of a side camera looking horizontally at ``azimuth`` (rad, towards +x from +z)."""
    z = np.array([np.sin(azimuth), 0.0, np.cos(azimuth)])
    y = np.array([0.0, 1.0, 0.0])
    return np.column_stack([np.cross(y, z), y, z])


def ladybug2():
    """The nominal Ladybug2 layout (values and their sources in the module docstring)."""
    f, ring, top = 462.0, 0.042, 0.062
    cams = []
    for k in range(5):
        R = _side_camera_frame(np.deg2rad(72.0 * k))
        cams.append(CameraSpec(f"cam{k}", R, ring * R[:, 2], f, (383.5, 511.5), (768, 1024)))
    R_top = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # x right, y forward, z up
    cams.append(CameraSpec("cam5", R_top, np.array([0.0, -top, 0.0]), f, (511.5, 383.5), (1024, 768)))
    return HeadLayout("ladybug2", tuple(cams), 20.0, "nominal Ladybug2 (panok_cv.heads docstring)")


# Ladybug's own head frame (x along camera 0, z up, y left) -> panok head frame (x right, y down, z forward)
_PANOK_FROM_LADYBUG = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])


def _euler_zyx(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _fit_lens(warp_u, warp_v, f_rect, centre_uv, size):
    """Equidistant lens r = f (theta + k1 theta^3) from a DistortedSpline (raw -> rectified) pair."""
    w, h = size
    grid = np.linspace(0.15, 0.85, 25)
    uu, vv = np.meshgrid(grid, grid, indexing="ij")
    ru = bisplev(grid, grid, warp_u)
    rv = bisplev(grid, grid, warp_v)
    x = (ru - centre_uv[0]) / f_rect[0]
    y = (rv - centre_uv[1]) / f_rect[1]
    theta = np.arctan(np.hypot(x, y)).ravel()
    r = np.hypot((uu - centre_uv[0]) * w, (vv - centre_uv[1]) * h).ravel()
    A = np.column_stack([theta, theta ** 3])
    (f, fk1), *_ = np.linalg.lstsq(A, r, rcond=None)
    return float(f), float(fk1 / f)


def from_ladybug_conf(path):
    """Parse a vendor ``ladybug.conf`` (Ladybug SDK calibration file) into a :class:`HeadLayout`.

    Reads each camera's CamToLadybugEulerZYX pose (X_head = Rz Ry Rx X_cam + T), its Center (principal
    point), the Resolution, SurfaceParameter (stitching radius) and fits the lens to DistortedSpline.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such head file") from None
    except (UnicodeDecodeError, IsADirectoryError, PermissionError) as e:
        raise FileFormatError(f"{path}: cannot read a ladybug.conf text file ({e.__class__.__name__})") from None

    def need(pattern, block, what):
        m = re.search(r"(?m)^[ \t]*" + pattern, block)  # at a line's start: '#' comment lines name the fields too
        if not m:
            raise FileFormatError(f"{path}: expected {what} in a ladybug.conf, found none")
        return m

    w, h = (int(v) for v in need(r"Resolution\s+(\d+)\s+(\d+)", text, "'Resolution W H'").groups())
    radius = float(need(r"SurfaceParameter\s+(\S+)", text, "'SurfaceParameter R'").group(1))
    warps = {}
    for m in re.finditer(r"BeginWarp(.*?)EndWarp", text, re.S):
        b = m.group(1)
        try:
            wid = int(re.search(r"Id\s+(\d+)", b).group(1))
            kx = np.array(re.search(r"KnotsX([^\n]*)", b).group(1).split(), float)
            ky = np.array(re.search(r"KnotsY([^\n]*)", b).group(1).split(), float)
            coefs = np.array(b[b.index("Coefs", b.index("NumberCoefs") + 11) + 5:].split(), float)
        except (AttributeError, ValueError) as e:
            raise FileFormatError(f"{path}: malformed BeginWarp block ({e})") from None
        warps[wid] = (kx, ky, coefs, 3, 3)
    cams = []
    for block in re.findall(r"BeginCamera(.*?)EndCamera", text, re.S):
        cid = int(need(r"Id\s+(\d+)", block, "camera 'Id'").group(1))
        e = [float(v) for v in need(r"CamToLadybugEulerZYX" + r"\s+(\S+)" * 6, block, "CamToLadybugEulerZYX").groups()]
        centre = [float(v) for v in need(r"Center" + r"\s+(\S+)" * 5, block, "Center").groups()]
        f_rect = [float(v) for v in need(r"focalLength\s+(\S+)\s+(\S+)", block, "focalLength").groups()]
        du, dv = (int(v) for v in need(r"DistortedSpline\s+(\d+)\s+(\d+)", block, "DistortedSpline").groups())
        R = _PANOK_FROM_LADYBUG @ _euler_zyx(*e[:3])
        c = _PANOK_FROM_LADYBUG @ np.array(e[3:])
        if du not in warps or dv not in warps:
            raise FileFormatError(f"{path}: camera {cid} names warps {du}, {dv} that the file does not hold")
        f, k1 = _fit_lens(warps[du], warps[dv], f_rect, centre[3:5], (w, h))
        pp = (centre[3] * w - 0.5, centre[4] * h - 0.5)
        cams.append(CameraSpec(f"cam{cid}", R, c, f, pp, (w, h), k1))
    if len(cams) < 2:
        raise FileFormatError(f"{path}: expected BeginCamera ... EndCamera blocks, found {len(cams)}")
    return HeadLayout(path.stem if path.stem != "ladybug" else "ladybug-conf", tuple(cams), radius, str(path))


FACTORY_FILES = {"ladybug5p": "ladybug5p-18408834.conf"}


def factory_file(name="ladybug5p"):
    """Path of a real factory calibration file shipped with the package (layouts/factory/README.md)."""
    return Path(str(resources.files("panok_cv").joinpath("layouts/factory").joinpath(FACTORY_FILES[name])))


def ladybug5p():
    """The nominal Ladybug5+ layout shipped with the package (derived from a real factory ladybug.conf)."""
    data = resources.files("panok_cv").joinpath("layouts/ladybug5p.json").read_text(encoding="utf-8")
    return HeadLayout.from_dict(json.loads(data))


HEADS = {"ladybug2": ladybug2, "ladybug5p": ladybug5p}


def load_head(name_or_path):
    """A registered head name ('ladybug2', 'ladybug5p'), a ladybug.conf, or a layout JSON file."""
    if isinstance(name_or_path, HeadLayout):
        return name_or_path
    key = str(name_or_path)
    if key in HEADS:
        return HEADS[key]()
    p = Path(key)
    if p.suffix == ".json" and p.exists():
        try:
            return HeadLayout.from_dict(json.loads(p.read_text(encoding="utf-8")))
        except (ValueError, KeyError, TypeError) as e:
            raise FileFormatError(f"{p}: not a head layout JSON ({e})") from None
    if p.exists():
        return from_ladybug_conf(p)
    raise InputError(f"--head: expected one of {sorted(HEADS)} or a ladybug.conf / layout .json file, got {key!r}")
