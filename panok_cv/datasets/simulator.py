"""A simulated multi-camera panoramic head in a 360-degree calibration room.

This is the ground truth the models are measured against, so it shares no projection code with them:
everything from a room point to its panorama pixel is written here, once, from the physics.

How a room point reaches the panorama (what a vendor stitcher does):
1. The point is seen by each camera through its TRUE pose (centre a few cm off the head centre, small
   rotation errors) and TRUE lens (equidistant fisheye with focal, cubic and principal-point errors):
   a raw pixel per camera.
2. The stitcher knows only the NOMINAL layout: it maps the raw pixel back to a ray with the nominal
   lens and pose, intersects the ray from the nominal camera centre with the stitching sphere (one
   radius, FLIR's default 20 m) and writes the pixel at that sphere point's longitude/latitude.
3. Each panorama direction belongs to one camera (the seams): the camera whose nominal optical axis is
   nearest to the direction from its nominal centre to the sphere point.
Because of 2, a point's panorama position depends on its depth: no central model can hold it.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..heads import CameraSpec, HeadLayout, load_head


@dataclass(frozen=True)
class CameraErrors:
    """How a true camera differs from its nominal spec (what the stitcher does not know).

    Defaults (1-sigma): rotation 0.15 deg per axis, centre 1.5 mm per axis, focal 0.4 %, cubic lens
    term 0.01, principal point 0.8 px: the size of a good factory calibration's residual errors.
    """
    rotation_deg: float = 0.15
    centre_m: float = 0.0015
    focal_rel: float = 0.004
    k1: float = 0.01
    principal_px: float = 0.8


def perturbed_camera(spec, rng, errors, offset_scale=1.0):
    """The TRUE camera: the nominal ``spec`` with random errors; offset_scale scales its centre."""
    dR = Rotation.from_rotvec(np.deg2rad(errors.rotation_deg) * rng.normal(size=3)).as_matrix()
    return CameraSpec(
        name=spec.name,
        head_from_camera=spec.head_from_camera @ dR,
        centre=offset_scale * np.asarray(spec.centre) + errors.centre_m * rng.normal(size=3),
        focal_px=spec.focal_px * (1.0 + errors.focal_rel * rng.normal()),
        principal_point=tuple(np.asarray(spec.principal_point) + errors.principal_px * rng.normal(size=2)),
        sensor_size=spec.sensor_size,
        k1=spec.k1 + errors.k1 * rng.normal(),
    )


def _raw_from_direction(cam, d_cam):
    """Camera-frame directions (N, 3) -> raw pixels (N, 2) through r = f (theta + k1 theta^3)."""
    theta = np.arctan2(np.hypot(d_cam[:, 0], d_cam[:, 1]), d_cam[:, 2])
    psi = np.arctan2(d_cam[:, 1], d_cam[:, 0])
    r = cam.focal_px * (theta + cam.k1 * theta ** 3)
    return np.column_stack([cam.principal_point[0] + r * np.cos(psi), cam.principal_point[1] + r * np.sin(psi)]), theta


def _direction_from_raw(cam, raw):
    """Inverse of :func:`_raw_from_direction` (Newton on theta)."""
    dx = raw[:, 0] - cam.principal_point[0]
    dy = raw[:, 1] - cam.principal_point[1]
    r = np.hypot(dx, dy) / cam.focal_px
    theta = r.copy()
    for _ in range(30):
        theta -= (theta + cam.k1 * theta ** 3 - r) / (1.0 + 3.0 * cam.k1 * theta ** 2)
    psi = np.arctan2(dy, dx)
    s = np.sin(theta)
    return np.column_stack([s * np.cos(psi), s * np.sin(psi), np.cos(theta)])


def _sphere_hit(origin, w, radius):
    """Points where rays origin + s w (unit w, |origin| < radius) meet the sphere |x| = radius."""
    b = w @ origin
    s = -b + np.sqrt(b * b - origin @ origin + radius * radius)
    return origin + s[:, None] * w


def _direction_from_pixel(q, size):
    """Unit head-frame directions (N, 3) of panorama pixels q (N, 2): the inverse of _pixel_from_direction."""
    w, h = size
    lon = ((q[:, 0] + 0.5) / w - 0.5) * 2 * np.pi
    lat = ((q[:, 1] + 0.5) / h - 0.5) * np.pi
    return np.column_stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)])


def _pixel_from_direction(v, size):
    w, h = size
    lon = np.arctan2(v[:, 0], v[:, 2])
    lat = np.arctan2(v[:, 1], np.hypot(v[:, 0], v[:, 2]))
    return np.column_stack([w * (lon / (2 * np.pi) + 0.5) - 0.5, h * (lat / np.pi + 0.5) - 0.5])


@dataclass
class SimulatedHead:
    """A head with true cameras, the nominal layout its stitcher assumes, and its stitching radius."""
    nominal: HeadLayout
    true_cameras: tuple
    stitch_radius_m: float
    image_size: tuple = (2048, 1024)
    max_theta: float = np.deg2rad(100.0)

    def owner(self, v_head):
        """The camera each panorama direction (N, 3) belongs to (step 3): of the cameras whose raw image (as
        the stitcher knows them: nominal) holds its sphere point, the nearest nominal axis; the nearest
        of all where none does."""
        S = self.stitch_radius_m * v_head
        scores, seen = [], []
        for cam in self.nominal.cameras:
            d = S - cam.centre
            scores.append(np.einsum("ij,j->i", d, cam.axis) / np.linalg.norm(d, axis=1))
            raw, theta = _raw_from_direction(cam, d @ cam.head_from_camera)
            w, h = cam.sensor_size
            seen.append((theta < self.max_theta) & (raw[:, 0] >= -0.5) & (raw[:, 0] <= w - 0.5) &
                        (raw[:, 1] >= -0.5) & (raw[:, 1] <= h - 0.5))
        scores, seen = np.array(scores), np.array(seen)
        visible = np.where(seen, scores, -np.inf)
        return np.where(seen.any(axis=0), np.argmax(visible, axis=0), np.argmax(scores, axis=0))

    def rays_from_pano(self, v_head):
        """The ray each panorama direction v_head (N, 3) really shows: (origins (N, 3), unit directions
        (N, 3)) in the head frame, from the owning camera's TRUE centre. The stitcher wrote the pixel from
        the raw pixel where its nominal camera sees the sphere point; the true camera saw, at that raw
        pixel, its own ray. In a gap (no camera sees the point) the nearest axis's camera is followed past
        its sensor, as a stitcher that fills the gap from it would."""
        v = np.asarray(v_head, dtype=np.float64)
        S = self.stitch_radius_m * v / np.linalg.norm(v, axis=1, keepdims=True)
        own = self.owner(v)
        origins, dirs = np.empty_like(S), np.empty_like(S)
        for i, (true, nom) in enumerate(zip(self.true_cameras, self.nominal.cameras)):
            m = own == i
            raw, _ = _raw_from_direction(nom, (S[m] - nom.centre) @ nom.head_from_camera)
            dirs[m] = _direction_from_raw(true, raw) @ true.head_from_camera.T
            origins[m] = true.centre
        return origins, dirs

    def pano_through_camera(self, p_head, i):
        """(N, 2) panorama pixels where camera i's raw pixels of head-frame points (N, 3) are stitched, in
        or out of its region (nowhere the stitcher would not look: NaN beyond max_theta)."""
        true, nom = self.true_cameras[i], self.nominal.cameras[i]
        raw, theta = _raw_from_direction(true, (np.asarray(p_head, float) - true.centre) @ true.head_from_camera)
        S = _sphere_hit(np.asarray(nom.centre), _direction_from_raw(nom, raw) @ nom.head_from_camera.T,
                        self.stitch_radius_m)
        q = _pixel_from_direction(S / np.linalg.norm(S, axis=1, keepdims=True), self.image_size)
        q[theta >= self.max_theta] = np.nan
        return q

    def pano_from_head(self, p_head):
        """(N, 3) head-frame points -> (N, 2) panorama pixels; NaN where no camera's image holds it."""
        p = np.asarray(p_head, dtype=np.float64)
        n = p.shape[0]
        q = np.full((n, 2), np.nan)
        found = np.zeros(n, bool)
        for i, (true, nom) in enumerate(zip(self.true_cameras, self.nominal.cameras)):
            d_cam = (p - true.centre) @ true.head_from_camera
            raw, theta = _raw_from_direction(true, d_cam)
            w, h = true.sensor_size
            seen = (theta < self.max_theta) & (raw[:, 0] >= -0.5) & (raw[:, 0] <= w - 0.5) & \
                   (raw[:, 1] >= -0.5) & (raw[:, 1] <= h - 0.5)
            ray = _direction_from_raw(nom, raw) @ nom.head_from_camera.T
            S = _sphere_hit(np.asarray(nom.centre), ray, self.stitch_radius_m)
            v = S / np.linalg.norm(S, axis=1, keepdims=True)
            mine = seen & (self.owner(v) == i) & ~found
            q[mine] = _pixel_from_direction(v[mine], self.image_size)
            found |= mine
        return q


def simulated_head(rng, head="ladybug2", stitch_radius_m=None, offset_m=None, errors=CameraErrors(),
                   image_size=(2048, 1024)):
    """A :class:`SimulatedHead` from a nominal layout; offset_m rescales the side cameras' ring radius
    (the truth AND the stitcher's nominal layout, as a different head model would)."""
    layout = load_head(head)
    if offset_m is not None:
        ring = np.median([np.linalg.norm(np.asarray(c.centre)) for c in layout.cameras])
        scale = offset_m / ring
        layout = HeadLayout(layout.name, tuple(CameraSpec(c.name, c.head_from_camera, scale * np.asarray(c.centre),
                                                          c.focal_px, c.principal_point, c.sensor_size, c.k1)
                                               for c in layout.cameras), layout.stitch_radius_m, layout.source)
    true = tuple(perturbed_camera(c, rng, errors) for c in layout.cameras)
    radius = layout.stitch_radius_m if stitch_radius_m is None else float(stitch_radius_m)
    return SimulatedHead(layout, true, radius, tuple(image_size))
