"""A simulated head built from a REAL factory calibration file, drifted as a head is years after it.

The stitcher knows the file: each camera's raw pixel goes back through the file's DistortedSpline and
pinhole to a ray from the file's camera centre, onto the file's stitching sphere; each panorama pixel
shows, of the cameras whose raw image holds its sphere point, the one whose optical axis is nearest to
that point in angle (seen from the head origin, or from each camera's centre: ``seam_origin``). The
TRUE cameras have drifted: small rotations, centre shifts and a radial lens change, which the stitcher
does not know. The real lenses (the file's B-spline warps) and the real domains (a camera sees nothing
outside its splines, about 70 deg off axis) come with the file. Shares no code with the models.
"""
import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..factory import read_ladybug_calibration
from ..heads import factory_file, from_ladybug_conf
from .simulator import _sphere_hit, _pixel_from_direction as _pixel


@dataclass(frozen=True)
class Drift:
    """Largest drift of each camera from its factory state (drawn uniformly within +-): rotation per
    axis (deg), centre per axis (m), and the radial lens change at the sensor's edge (px)."""
    rotation_deg: float = 0.2
    centre_m: float = 0.002
    lens_edge_px: float = 0.5


@dataclass(frozen=True)
class TrueCamera:
    head_from_camera: np.ndarray
    centre: np.ndarray
    lens_scale: float    # theta_true = theta (1 + lens_scale): the radial change


@dataclass
class FactoryHead:
    """calibration: what the stitcher knows (a LadybugCalibration); true_cameras: the drifted truth."""
    calibration: object
    true_cameras: tuple
    stitch_radius_m: float
    image_size: tuple = (2048, 1024)
    seam_origin: str = "head"

    @property
    def nominal(self):
        """The file's head as a layout (heads.from_ladybug_conf), named as the room simulator records it,
        with this stitcher's sphere."""
        layout = from_ladybug_conf(self.calibration.path)
        return dataclasses.replace(layout, name=f"factory-{self.calibration.serial}", stitch_radius_m=self.stitch_radius_m)

    def owner(self, S):
        """(N,) camera each stitching-sphere point S (N, 3) shows, -1 where no camera's raw image holds it."""
        cams = self.calibration.cameras
        score = np.full((len(S), len(cams)), -np.inf)
        for i, c in enumerate(cams):
            seen = c.in_raw_image(c.project_raw(S))
            d = S if self.seam_origin == "head" else S - c.centre
            cos = (d @ c.axis) / np.linalg.norm(d, axis=1)
            score[seen, i] = cos[seen]
        best = np.argmax(score, axis=1)
        best[~np.isfinite(score.max(axis=1))] = -1
        return best

    def images_from_head(self, p_head):
        """(N, n_cam, 2): every image of each head-frame point the panorama shows (one per camera that
        shows it; NaN for the others). Near a seam parallax shows a point twice or not at all."""
        p = np.asarray(p_head, dtype=np.float64)
        cams = self.calibration.cameras
        q = np.full((len(p), len(cams), 2), np.nan)
        for i, (c, t) in enumerate(zip(cams, self.true_cameras)):
            d = (p - t.centre) @ t.head_from_camera
            theta = np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])
            tp = theta * (1.0 + t.lens_scale)
            psi = np.arctan2(d[:, 1], d[:, 0])
            d_true = np.column_stack([np.sin(tp) * np.cos(psi), np.sin(tp) * np.sin(psi), np.cos(tp)])
            raw = c.project_raw(c.centre + d_true @ c.head_from_camera.T)   # through the file's real lens
            seen = c.in_raw_image(raw) & (theta < np.pi / 2)
            if not seen.any():
                continue
            o, ray = c.unproject_raw(raw[seen])                           # the stitcher's ray
            S = _sphere_hit(c.centre, ray, self.stitch_radius_m)
            mine = self.owner(S) == i
            idx = np.flatnonzero(seen)[mine]
            q[idx, i] = _pixel(S[mine], self.image_size)
        return q

    def true_rays(self, i, uv):
        """(origins, unit directions) (N, 3), head frame, of camera i's raw pixels uv (N, 2, the file's
        frame) as the drifted truth sees them: the file's lens gives a pixel its angle off the file
        camera's axis and its azimuth; the drift rescales the angle and turns and moves the camera
        (the inverse of images_from_head's way)."""
        c, t = self.calibration.cameras[i], self.true_cameras[i]
        _, d_head = c.unproject_raw(uv)
        e = d_head @ c.head_from_camera
        theta = np.arccos(np.clip(e[:, 2], -1.0, 1.0)) / (1.0 + t.lens_scale)
        psi = np.arctan2(e[:, 1], e[:, 0])
        d_cam = np.column_stack([np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi), np.cos(theta)])
        return np.broadcast_to(t.centre, d_cam.shape).copy(), d_cam @ t.head_from_camera.T

    def rays_from_pano(self, v):
        """(origins, unit directions) (N, 3) of what the stitched panorama shows in directions v (N, 3,
        unit): the stitcher's sphere point, the camera that owns it, that camera's raw pixel there (the
        file's lens), that pixel's true ray. NaN where no camera's raw image holds the point."""
        S = self.stitch_radius_m * np.asarray(v, dtype=np.float64)
        own = self.owner(S)
        o, d = np.full(S.shape, np.nan), np.full(S.shape, np.nan)
        for i, c in enumerate(self.calibration.cameras):
            m = own == i
            if m.any():
                o[m], d[m] = self.true_rays(i, c.project_raw(S[m]))
        return o, d

    def pano_from_head(self, p_head):
        """(N, 2): the image of the first camera (file order) that shows each point; NaN in a gap."""
        q = self.images_from_head(p_head)
        shown = np.all(np.isfinite(q), axis=2)
        first = np.argmax(shown, axis=1)
        out = q[np.arange(len(q)), first]
        out[~shown.any(axis=1)] = np.nan
        return out


def factory_head(rng, path=None, drift=Drift(), image_size=(2048, 1024), stitch_radius_m=None, seam_origin="head"):
    """A :class:`FactoryHead` from a factory file (default: the real Ladybug5+ shipped with panok_cv),
    each camera drifted at random within ``drift``."""
    cal = read_ladybug_calibration(path or factory_file("ladybug5p"))
    true = []
    for c in cal.cameras:
        dR = Rotation.from_rotvec(np.deg2rad(rng.uniform(-drift.rotation_deg, drift.rotation_deg, 3))).as_matrix()
        f, _, _ = c.equidistant_lens()
        edge = 0.5 * np.hypot(*c.raw_size) / f                       # the sensor corner's angle off axis
        scale = rng.uniform(-drift.lens_edge_px, drift.lens_edge_px) / (f * edge)
        true.append(TrueCamera(c.head_from_camera @ dR, c.centre + rng.uniform(-drift.centre_m, drift.centre_m, 3),
                               float(scale)))
    radius = cal.stitch_radius_m if stitch_radius_m is None else float(stitch_radius_m)
    return FactoryHead(cal, tuple(true), radius, tuple(image_size), seam_origin)
