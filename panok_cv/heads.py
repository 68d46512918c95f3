"""Nominal layouts of multi-camera panoramic heads: where each camera sits, where it looks, its lens.

A layout is data only (no projection code): it is the prior of the rig model and the input of the room
simulator. Frames as in docs/conventions.md: head x right, y down, z forward; camera z optical axis,
x along raw columns, y along raw rows. Lenses are equidistant fisheyes r = f (theta + k1 theta^3).

- ``ladybug2``: FLIR/Point Grey Ladybug2. Five side cameras 72 deg apart and one zenith camera, Sony
  ICX204AK 1024 x 768 sensors (side cameras portrait), 0.00465 mm pixels. The ring radius (4.2 cm) and
  the top camera's height (6.2 cm) are those of the Ladybug3 head the Ladybug2 shares its housing with
  (NCLT's Ladybug3 extrinsics: ring 4.17-4.19 cm, top camera 6.24 cm up). The paper does not give the
  lenses; ours are chosen so that every camera covers its nearest-axis part of the sphere with a margin
  of a few degrees (the seam rule ranks only the cameras that see a point, so a camera that does not
  cover its part would leave it to a neighbour): the side cameras f = 2.15 mm (462 px/rad equidistant),
  the top camera f = 1.86 mm (F_TOP, 400 px/rad): between two side cameras its part reaches 51 deg from
  the zenith, which the 768-pixel side of its sensor must cover (55 deg). FLIR's default stitching
  sphere: 20 m.
- ``ladybug5p``: a real Ladybug5+ (serial 18408834), from its factory ladybug.conf (shipped,
  layouts/factory; MIT-licensed, see NOTICE): side cameras on a 6.1 cm ring, top camera 7.5 cm up, the
  raw frame of 2464 x 2048, equidistant lenses of about 1232 px/rad fitted to the file's real lenses about
  the raw image of each axis, 20 m stitching sphere. layouts/ladybug5p.json is ``from_ladybug_conf`` of
  that file (scripts/make_ladybug5p_layout.py).
"""
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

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
    measured: bool = False   # a calibration of this very head (a factory file), not a nominal design

    def to_dict(self):
        return {"name": self.name, "stitch_radius_m": self.stitch_radius_m, "source": self.source,
                "measured": self.measured,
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
                   source=d.get("source", ""), measured=bool(d.get("measured", False)))


def _side_camera_frame(azimuth):
    """Camera frame of a side camera looking horizontally at ``azimuth`` (rad, towards +x from +z)."""
    z = np.array([np.sin(azimuth), 0.0, np.cos(azimuth)])
    y = np.array([0.0, 1.0, 0.0])
    return np.column_stack([np.cross(y, z), y, z])


F_TOP = 400.0   # px/rad: the top camera's 768-pixel side must reach 51 deg from the zenith (see the docstring)


def ladybug2():
    """The nominal Ladybug2 layout (values and their sources in the module docstring)."""
    f, ring, top = 462.0, 0.042, 0.062
    cams = []
    for k in range(5):
        R = _side_camera_frame(np.deg2rad(72.0 * k))
        cams.append(CameraSpec(f"cam{k}", R, ring * R[:, 2], f, (383.5, 511.5), (768, 1024)))
    R_top = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # x right, y forward, z up
    cams.append(CameraSpec("cam5", R_top, np.array([0.0, -top, 0.0]), F_TOP, (511.5, 383.5), (1024, 768)))
    return HeadLayout("ladybug2", tuple(cams), 20.0, "nominal Ladybug2 (panok_cv.heads docstring)")


def from_ladybug_conf(path):
    """A vendor factory calibration (``ladybug.conf`` / ``*.cal``) as a :class:`HeadLayout`: each camera's
    pose, and the equidistant lens r = f (theta + k1 theta^3) fitted to its real lens about the raw image
    of its axis (FactoryCamera.equidistant_lens); the raw frame's size; the file's stitching radius."""
    from .factory import read_ladybug_calibration
    cal = read_ladybug_calibration(path)
    cams = []
    for c in cal.cameras:
        f, k1, pp = c.equidistant_lens()
        cams.append(CameraSpec(f"cam{c.index}", c.head_from_camera, c.centre, f, pp, c.raw_size, k1))
    stem = Path(path).stem
    return HeadLayout(stem if stem != "ladybug" else "ladybug-conf", tuple(cams), cal.stitch_radius_m, str(path),
                      measured=True)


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
