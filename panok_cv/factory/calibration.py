"""A Ladybug factory calibration as cameras: raw pixels <-> rays in the panok head frame.

Conventions (checked numerically on the real Ladybug5+ file; docs/formats.md):
- Pose: X_ladybug = Rz(rz) Ry(ry) Rx(rx) X_camera + T (``CamToLadybugEulerZYX rx ry rz tx ty tz``, radians,
  metres). Ladybug's head frame (x along camera 0, z up, y left) becomes panok's (x right, y down,
  z forward) by x = -y_lb, y = -z_lb, z = x_lb.
- Camera frame: z the optical axis, x along increasing raw column, y along increasing row.
- Rectified (ideal pinhole) coordinates, normalised: u = cu + fu x / z, v = cv + fv y / z, u by the width
  (2464), v by the height (2048); (cu, cv) is the 2-D part of ``Center``.
- ``DistortedSpline`` maps raw -> rectified, ``RectifiedSpline`` rectified -> raw (the names suggest the
  opposite; the file's own ``3DSurfaceSpline``, raw -> a point on the stitching sphere, settles it).
- Raw pixels in the FILE's frame: column = u * 2464 - 0.5, row = v * 2048 - 0.5 (pixel centres at
  integers). The splines are defined on [0, 1]^2: outside either domain a camera sees nothing (NaN).
- The camera delivers its images upright, in portrait (2048 x 2464, or reduced by an integer k): the
  file's frame is the sensor's sideways read-out, x_portrait = 2047 - row, y_portrait = column at full
  resolution (a reduced pixel x covers full pixels k x ... k x + k - 1). Established on the real camera-3
  image (tests/test_factory.py: of the frame's readings, only this one rectifies its long edges straight).
"""
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import NdBSpline

from ..errors import FileFormatError, InputError
from .reader import parse_calibration_text, SPLINE_DEGREE

PANOK_FROM_LADYBUG = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
# the upright view's axes (x right, y down, z the optical axis) in the camera frame (x along the file's
# columns: down the portrait image; y along its rows: to the portrait's left)
UPRIGHT_FROM_CAMERA = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx(rx, ry, rz):
    """Rz(rz) Ry(ry) Rx(rx): the factory file's camera-to-head rotation."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    return Rz @ Ry @ Rx


class SplineWarp:
    """One scalar warp of the file: a bicubic tensor B-spline on [0, 1]^2, evaluated at (N, 2) points
    (NaN outside the unit square, where the file defines nothing)."""

    def __init__(self, warp):
        self.id = warp.id
        self._spline = NdBSpline((warp.knots_x, warp.knots_y), warp.coefs, SPLINE_DEGREE)

    def __call__(self, xy):
        xy = np.asarray(xy, dtype=np.float64)
        out = np.full(len(xy), np.nan)
        inside = np.all((xy >= 0.0) & (xy <= 1.0), axis=1)
        if inside.any():
            out[inside] = self._spline(xy[inside])
        return out


@dataclass(frozen=True)
class FactoryCamera:
    """One camera of a factory file. raw_size: (columns, rows) of the file's raw frame; head_from_camera,
    centre: pose in the panok head frame (m); focal, principal: rectified pinhole, normalised."""
    index: int
    raw_size: tuple
    head_from_camera: np.ndarray
    centre: np.ndarray
    focal: tuple
    principal: tuple
    to_raw: tuple          # RectifiedSpline: rectified (u, v) -> raw u, raw v
    to_rectified: tuple    # DistortedSpline: raw (u, v) -> rectified u, rectified v
    surface: tuple = None  # 3DSurfaceSpline: raw (u, v) -> x, y, z (m, Ladybug frame) on the stitching sphere
    falloff: object = None  # falloffCorrection: raw (u, v) -> gain

    @property
    def axis(self):
        """Optical axis (unit, panok head frame)."""
        return self.head_from_camera[:, 2]

    # ---- the steps, each one way and back --------------------------------------------------------------
    def _normalised_from_raw(self, uv):
        return (np.asarray(uv, dtype=np.float64) + 0.5) / np.asarray(self.raw_size, float)

    def _raw_from_normalised(self, n):
        return n * np.asarray(self.raw_size, float) - 0.5

    def rectified_from_camera(self, d_cam):
        """Camera-frame directions (N, 3) -> normalised rectified coordinates (N, 2); NaN behind the camera."""
        d = np.asarray(d_cam, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]
        r = np.column_stack([self.principal[0] + self.focal[0] * x, self.principal[1] + self.focal[1] * y])
        r[d[:, 2] <= 0] = np.nan
        return r

    def camera_from_rectified(self, r):
        """Normalised rectified coordinates (N, 2) -> unit camera-frame directions (N, 3)."""
        r = np.asarray(r, dtype=np.float64)
        d = np.column_stack([(r[:, 0] - self.principal[0]) / self.focal[0], (r[:, 1] - self.principal[1]) / self.focal[1],
                             np.ones(len(r))])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    # ---- the contract's two calls ----------------------------------------------------------------------
    def project_raw(self, p_head):
        """Head-frame points (N, 3) -> raw pixels (N, 2) in the file's frame; NaN where the camera sees
        nothing (behind it, or outside the rectified spline's domain). A returned pixel may still lie off
        the sensor: ``in_raw_image`` tells."""
        p = np.asarray(p_head, dtype=np.float64).reshape(-1, 3)
        r = self.rectified_from_camera((p - self.centre) @ self.head_from_camera)
        n = np.column_stack([self.to_raw[0](r), self.to_raw[1](r)])
        return self._raw_from_normalised(n)

    def unproject_raw(self, uv):
        """Raw pixels (N, 2), file frame -> (origins (N, 3), unit directions (N, 3)), head frame; NaN off the
        sensor."""
        n = self._normalised_from_raw(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
        r = np.column_stack([self.to_rectified[0](n), self.to_rectified[1](n)])
        d = self.camera_from_rectified(r) @ self.head_from_camera.T
        return np.broadcast_to(self.centre, d.shape).copy(), d

    # ---- the upright portrait images the camera delivers ---------------------------------------------
    def reduction(self, image_size):
        """The integer k of an upright portrait image of (width, height) = (rows, columns of the file's
        frame) / k; InputError for any other size."""
        w, h = (int(v) for v in image_size)
        cols, rows = self.raw_size
        k = rows // w if w > 0 else 0
        if k < 1 or w * k != rows or h * k != cols:
            raise InputError(f"camera {self.index}: a raw image of {w}x{h} is not this camera's upright "
                             f"portrait ({rows}x{cols}, or that divided by an integer)")
        return k

    def raw_from_portrait(self, xy, k=1):
        """Pixels (N, 2) of an upright portrait image reduced by k -> raw pixels (N, 2) in the file's frame."""
        full = np.asarray(xy, dtype=np.float64).reshape(-1, 2) * k + 0.5 * (k - 1)
        return np.column_stack([full[:, 1], self.raw_size[1] - 1 - full[:, 0]])

    def portrait_from_raw(self, uv, k=1):
        """Raw pixels (N, 2), file frame -> pixels of the upright portrait image reduced by k."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        full = np.column_stack([self.raw_size[1] - 1 - uv[:, 1], uv[:, 0]])
        return (full - 0.5 * (k - 1)) / k

    def upright_view_map(self, K, size, image_size):
        """(mapx, mapy) float32 for cv2.remap: the ideal pinhole view K (3 x 3) of ``size`` (w, h), upright
        (x right, y down, along the optical axis), sampled from this camera's upright portrait image of
        image_size. NaN (remap's border) where the camera sees nothing."""
        k = self.reduction(image_size)
        w, h = size
        x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        rays = np.column_stack([x.ravel(), y.ravel(), np.ones(x.size)]) @ np.linalg.inv(np.asarray(K, float)).T
        head = rays @ UPRIGHT_FROM_CAMERA @ self.head_from_camera.T      # upright -> camera -> head
        q = self.portrait_from_raw(self.project_raw(self.centre + head), k)
        return q[:, 0].reshape(h, w).astype(np.float32), q[:, 1].reshape(h, w).astype(np.float32)

    def in_raw_image(self, uv):
        """(N,) bool: raw pixels on the sensor (pixel centres from 0 to size - 1, edges half a pixel out)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        w, h = self.raw_size
        with np.errstate(invalid="ignore"):
            return (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)

    def surface_point(self, uv):
        """The file's own 3DSurfaceSpline: raw pixels (N, 2) -> points (N, 3) on its stitching sphere, head frame."""
        if self.surface is None:
            raise FileFormatError(f"camera {self.index}: the file gives no 3DSurfaceSpline")
        n = self._normalised_from_raw(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
        return np.column_stack([w(n) for w in self.surface]) @ PANOK_FROM_LADYBUG.T

    def falloff_gain(self, uv):
        """The file's falloff (vignetting) correction at raw pixels (N, 2): multiply a raw value by it."""
        if self.falloff is None:
            return np.ones(len(np.asarray(uv).reshape(-1, 2)))
        return self.falloff(self._normalised_from_raw(np.asarray(uv, dtype=np.float64).reshape(-1, 2)))

    def equidistant_lens(self):
        """(focal_px, k1, principal point (x, y) raw px): r = f (theta + k1 theta^3) fitted over the sensor,
        the central approximation of this camera's real lens (for nominal layouts and exports)."""
        w, h = self.raw_size
        cu, cv = np.meshgrid(np.linspace(0.05, 0.95, 31) * w, np.linspace(0.05, 0.95, 31) * h)
        uv = np.column_stack([cu.ravel(), cv.ravel()])
        _, d = self.unproject_raw(uv)
        d_cam = d @ self.head_from_camera
        ok = np.all(np.isfinite(d_cam), axis=1)
        pp = self.project_raw(self.centre + self.axis)[0]
        theta = np.arccos(np.clip(d_cam[ok, 2], -1.0, 1.0))
        r = np.hypot(uv[ok, 0] - pp[0], uv[ok, 1] - pp[1])
        (f, fk1), *_ = np.linalg.lstsq(np.column_stack([theta, theta ** 3]), r, rcond=None)
        return float(f), float(fk1 / f), (float(pp[0]), float(pp[1]))


@dataclass(frozen=True)
class LadybugCalibration:
    """A factory calibration file: its cameras (in the file's order), the stitching sphere's radius (m,
    SurfaceParameter), the blending width (px, MaxBlendingWidth), and what the header says."""
    path: str
    cameras: tuple
    stitch_radius_m: float
    max_blending_width_px: float
    header: dict

    @property
    def serial(self):
        return self.header.get("SerialNumber", "")

    @cached_property
    def axes(self):
        return np.array([c.axis for c in self.cameras])


def read_ladybug_calibration(path):
    """Read a Ladybug factory calibration file (``ladybug.conf`` / ``*.cal``) -> :class:`LadybugCalibration`.

    Raises FileFormatError (naming the file and line) for a file that is missing, not the SDK's text
    format, truncated, or whose counts or numbers are wrong."""
    text = parse_calibration_text(path)
    w, h = (int(v) for v in text.header["Resolution"])
    if w <= 0 or h <= 0:
        raise FileFormatError(f"{path}: Resolution {w} {h}: expected positive sizes")
    radius = float(text.header["SurfaceParameter"][0])
    if not radius > 0:
        raise FileFormatError(f"{path}: SurfaceParameter {radius}: expected the stitching radius in metres (> 0)")
    warp = {i: SplineWarp(wp) for i, wp in text.warps.items()}
    cams = []
    for c in text.cameras:
        rx, ry, rz, tx, ty, tz = c["CamToLadybugEulerZYX"]
        fu, fv = c["focalLength"]
        if not (fu > 0 and fv > 0):
            raise FileFormatError(f"{path}, line {c['_line']}: camera {int(c['Id'][0])}: focalLength must be positive")
        R = PANOK_FROM_LADYBUG @ euler_zyx(rx, ry, rz)
        surface = tuple(warp[int(i)] for i in c["3DSurfaceSpline"]) if "3DSurfaceSpline" in c else None
        falloff = warp[int(c["falloffCorrection"][0])] if "falloffCorrection" in c else None
        cams.append(FactoryCamera(int(c["Id"][0]), (w, h), R, PANOK_FROM_LADYBUG @ np.array([tx, ty, tz]), (fu, fv),
                                  tuple(c["Center"][3:5]), tuple(warp[int(i)] for i in c["RectifiedSpline"]),
                                  tuple(warp[int(i)] for i in c["DistortedSpline"]), surface, falloff))
    ids = [c.index for c in cams]
    if sorted(ids) != list(range(len(ids))):
        raise FileFormatError(f"{path}: camera Ids {ids}, expected 0 to {len(ids) - 1}")
    cams.sort(key=lambda c: c.index)
    blend = float(text.header.get("MaxBlendingWidth", (0.0,))[0])
    return LadybugCalibration(str(path), tuple(cams), radius, blend, dict(text.header))
