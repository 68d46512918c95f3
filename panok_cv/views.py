"""Virtual cameras that re-sample stitched panoramas for structure from motion (``panok sfm``).

A view is a central camera (its centre and rotation in the head frame, an ideal lens) with a map: for
each of its pixels, the panorama pixel that shows its ray; and a mask of the pixels it keeps. Pixels
follow OpenCV's convention (0, 0 the centre of the top-left pixel); ``colmap_params`` adds COLMAP's 0.5.

Modes (docs/sfm.md):
- ``rig``: one view per PHYSICAL camera of a non-central model, at that camera's calibrated centre,
  masked to the panorama region it owns. Inside its region each panorama pixel is a ray from that
  centre, so the view is exactly central: an equidistant fisheye (COLMAP OPENCV_FISHEYE, no distortion)
  aimed at the middle of the region, sampling the panorama's angular resolution (W / 2 pi px/rad).
- ``perspective``: 12 pinhole views from the head centre (COLMAP's layout: 4 yaws x pitch -35, 0, +35,
  90 deg) through the calibrated model at its default depth, each pixel kept in the view whose axis is
  nearest; the panorama's angular resolution at the centre.
- ``colmap``: COLMAP's own recipe (python/examples/panorama_sfm.py, perspective_overlapping): the same 12
  views through the IDEAL equirectangular mapping, W/4 x H/2 px, SIMPLE_PINHOLE.
- ``spherical``: the panorama itself as COLMAP's EQUIRECTANGULAR camera (its frame is the panorama's).
- ``raw`` (``raw_views``): no panorama: one view per real camera of a factory file, from its raw images.
"""
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from .errors import InputError
from .geometry import pano

MODES = ("rig", "perspective", "colmap", "spherical")
MAX_FISHEYE_THETA = np.deg2rad(88.0)   # COLMAP's fisheye models divide by z: keep rays in front
REGION_SAMPLE_STEP = 4                  # panorama pixels between the samples that size a rig view


@dataclass
class View:
    """name: the image folder (``cam0``, ``view03``, ``pano``); colmap_model: COLMAP's camera model name;
    focal (fx, fy), principal (cx, cy) OpenCV convention; size (w, h); head_from_view (3, 3) and centre
    (3,) head frame; panorama_map (h, w, 2) float32 panorama pixels (None: the view is the panorama);
    mask (h, w) uint8, 255 where the view keeps a pixel. A view of a physical camera (rig, raw) also has
    ``camera`` (its index), ``lens_frame`` (3, 3: the camera's frame in the head, z its lens' axis) and
    ``sample(view, rays_head, origin)``, which fills a view's panorama_map and mask from its pixels'
    head-frame rays (h*w, 3) from ``origin`` through that camera (the rig refinement re-samples with it)."""
    name: str
    colmap_model: str
    focal: tuple
    principal: tuple
    size: tuple
    head_from_view: np.ndarray
    centre: np.ndarray
    panorama_map: object
    mask: np.ndarray
    camera: int = -1
    lens_frame: np.ndarray = None
    sample: object = None

    def colmap_params(self):
        """COLMAP's params list for this view's camera (pixel centres at +0.5)."""
        (fx, fy), (cx, cy) = self.focal, self.principal
        if self.colmap_model == "EQUIRECTANGULAR":
            return [float(self.size[0]), float(self.size[1])]
        if self.colmap_model == "SIMPLE_PINHOLE":
            return [fx, cx + 0.5, cy + 0.5]
        if self.colmap_model == "PINHOLE":
            return [fx, fy, cx + 0.5, cy + 0.5]
        return [fx, fy, cx + 0.5, cy + 0.5, 0.0, 0.0, 0.0, 0.0]   # OPENCV_FISHEYE, no distortion

    def render(self, panorama):
        """The view's image of one panorama (same dtype and channels)."""
        if self.panorama_map is None:
            return panorama
        return cv2.remap(panorama, self.panorama_map, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def rays(self):
        """Unit rays (h*w, 3) of the view's pixels in its own frame (row-major)."""
        w, h = self.size
        x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        return view_rays(self.colmap_model, self.focal, self.principal, np.column_stack([x.ravel(), y.ravel()]))

    def pixels(self, rays):
        """View pixels (N, 2) of unit rays (N, 3) in its frame (the inverse of ``rays``)."""
        return view_pixels(self.colmap_model, self.focal, self.principal, rays)


def view_rays(colmap_model, focal, principal, xy):
    """Unit rays (N, 3) of view pixels (N, 2): pinhole x = f X/Z + c, fisheye r = f theta."""
    a = (xy[:, 0] - principal[0]) / focal[0]
    b = (xy[:, 1] - principal[1]) / focal[1]
    if colmap_model == "OPENCV_FISHEYE":
        theta = np.hypot(a, b)
        s = np.where(theta > 0, np.sin(theta) / np.where(theta > 0, theta, 1.0), 1.0)
        return np.column_stack([a * s, b * s, np.cos(theta)])
    d = np.column_stack([a, b, np.ones_like(a)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def view_pixels(colmap_model, focal, principal, rays):
    """View pixels (N, 2) of rays (N, 3) in the view frame (the inverse of :func:`view_rays`)."""
    x, y, z = rays[:, 0], rays[:, 1], rays[:, 2]
    if colmap_model == "OPENCV_FISHEYE":
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        s = np.where(rho > 0, theta / np.where(rho > 0, rho, 1.0), 1.0)
        a, b = x * s, y * s
    else:
        a, b = x / z, y / z
    return np.column_stack([focal[0] * a + principal[0], focal[1] * b + principal[1]])


def angular_resolution(image_size):
    """The panorama's pixels per radian along the equator, W / (2 pi)."""
    return image_size[0] / (2.0 * np.pi)


def recipe_rotations():
    """head_from_view of COLMAP's 12 overlapping views: pitch -35, 0, +35 deg (up is +), 4 yaws each,
    the upper ring turned by 45 deg. Head frame x right, y down, z forward."""
    out = []
    for pitch in (-35.0, 0.0, 35.0):
        for k in range(4):
            yaw = np.deg2rad(90.0 * k + (45.0 if pitch > 0 else 0.0))
            p = np.deg2rad(pitch)
            Ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
            Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
            out.append(Ry @ Rx)
    return out


def _nearest_axis_mask(rays_head, rotations, k):
    axes = np.array([R[:, 2] for R in rotations])
    return np.argmax(rays_head @ axes.T, axis=1) == k


def _perspective_views(image_size, sample, size, focal, colmap_model):
    """12 recipe views: ``sample`` maps head-frame unit rays (N, 3) to panorama pixels (N, 2)."""
    rotations = recipe_rotations()
    views = []
    for k, R in enumerate(rotations):
        v = View(f"view{k:02d}", colmap_model, (focal, focal), ((size[0] - 1) / 2.0, (size[1] - 1) / 2.0),
                 tuple(size), R, np.zeros(3), None, None)
        rays_head = v.rays() @ R.T
        q = sample(rays_head)
        keep = _nearest_axis_mask(rays_head, rotations, k) & np.all(np.isfinite(q), axis=1)
        v.panorama_map = np.nan_to_num(q, nan=-1.0).astype(np.float32).reshape(size[1], size[0], 2)
        v.mask = (255 * keep).astype(np.uint8).reshape(size[1], size[0])
        views.append(v)
    return views


def colmap_views(image_size):
    """COLMAP's recipe: 12 views of W/4 x H/2 px, f = (W/4)/2, through the ideal equirectangular mapping."""
    w = int(image_size[0] * 90 / 360)
    h = int(image_size[1] * 90 / 180)
    return _perspective_views(image_size, lambda d: pano.pano_from_sphere(d, image_size), (w, h), w / 2.0,
                              "SIMPLE_PINHOLE")


def perspective_views(model):
    """12 views from the head centre through the calibrated model (a non-central one at its default
    depth; any depth for a central one)."""
    f = angular_resolution(model.image_size)
    n = int(round(2 * f))           # 90 deg at f px/rad at the centre
    depth = model.default_depth() or 10.0
    return _perspective_views(model.image_size, lambda d: model.project_head(depth * d), (n, n), f, "PINHOLE")


def spherical_view(image_size):
    """The panorama itself as COLMAP's EQUIRECTANGULAR camera."""
    w, h = image_size
    return [View("pano", "EQUIRECTANGULAR", (0.0, 0.0), (0.0, 0.0), tuple(image_size), np.eye(3), np.zeros(3),
                 None, np.full((h, w), 255, np.uint8))]


def _aim(frame, axis):
    """frame (3, 3, columns x, y, z) turned by the smallest rotation that takes its z onto ``axis``."""
    z = frame[:, 2]
    c = float(np.clip(z @ axis, -1.0, 1.0))
    k = np.cross(z, axis)
    s = np.linalg.norm(k)
    if s < 1e-12:
        return frame.copy()
    rot = cv2.Rodrigues((k / s * np.arctan2(s, c)).reshape(3, 1))[0]
    return rot @ frame


def rig_views(model):
    """One fisheye view per physical camera of a model with cameras (``head_from_sensor``, ``owner``,
    ``project_through_camera``): at the camera's centre, aimed at the middle of the panorama region it
    owns, just large enough for that region."""
    w, h = model.image_size
    f = angular_resolution(model.image_size)
    step = REGION_SAMPLE_STEP
    u, v = np.meshgrid(np.arange(0, w, step, dtype=np.float64), np.arange(0, h, step, dtype=np.float64))
    q = np.column_stack([u.ravel(), v.ravel()])
    owner = model.camera_of_pixel(q)
    origins, dirs = model.unproject_head(q)
    views = []
    for i in range(len(model.layout.cameras)):
        R_cam, centre = model.head_from_sensor(i)
        mine = dirs[owner == i]
        if len(mine) == 0:
            continue
        axis = mine.mean(axis=0)
        R = _aim(R_cam, axis / np.linalg.norm(axis))
        xy = view_pixels("OPENCV_FISHEYE", (f, f), (0.0, 0.0), mine @ R)
        margin = 2.0 * step
        lo, hi = xy.min(axis=0) - margin, xy.max(axis=0) + margin
        size = tuple(int(np.ceil(x)) for x in hi - lo)
        view = View(f"cam{i}", "OPENCV_FISHEYE", (f, f), (float(-lo[0]), float(-lo[1])), size, R,
                    np.asarray(centre, float), None, None, camera=i, lens_frame=R_cam,
                    sample=partial(sample_camera, model))
        view.sample(view, view.rays() @ R.T, centre)
        views.append(view)
    return views


def sample_camera(model, view, rays_head, origin):
    """Fill a rig view's panorama_map and mask: its pixels' head-frame rays (h*w, 3) from ``origin`` (the
    camera's centre in the model) through the model's camera ``view.camera``, kept where that camera owns
    the panorama pixel and the ray is within MAX_FISHEYE_THETA of the view's axis."""
    w, h = view.size
    theta = np.arccos(np.clip(rays_head @ view.head_from_view[:, 2], -1.0, 1.0))
    q = model.project_through_camera(np.asarray(origin, float) + 10.0 * rays_head, view.camera)
    keep = (theta < MAX_FISHEYE_THETA) & np.all(np.isfinite(q), axis=1)
    keep[keep] = model.camera_of_pixel(q[keep]) == view.camera
    view.panorama_map = np.nan_to_num(q, nan=-1.0).astype(np.float32).reshape(h, w, 2)
    view.mask = (255 * keep).astype(np.uint8).reshape(h, w)
    return view


def raw_views(calibration, raw_sizes):
    """One view per real camera of a factory calibration, for its raw images (upright portrait, of
    raw_sizes[k]): an ideal equidistant fisheye (COLMAP OPENCV_FISHEYE, no distortion) at the camera's
    centre along its axis, upright, at the raw image's own scale (the file's lens' equidistant focal
    length / the reduction), its pixels mapped through the file's splines into the raw image (so the view
    is exactly central: the real lens' distortion is in the map, not in COLMAP's camera), kept where the
    raw image holds them and within MAX_FISHEYE_THETA of the axis. ``panorama_map`` samples the raw image."""
    from .factory.calibration import UPRIGHT_FROM_CAMERA
    views = []
    for i, (cam, raw_size) in enumerate(zip(calibration.cameras, raw_sizes)):
        k = cam.reduction(raw_size)
        f = cam.equidistant_lens()[0] / k
        w, h = raw_size
        R = cam.head_from_camera @ UPRIGHT_FROM_CAMERA.T          # head_from_view, the view upright
        view = View(f"cam{i}", "OPENCV_FISHEYE", (f, f), ((w - 1) / 2.0, (h - 1) / 2.0), (w, h), R,
                    np.asarray(cam.centre, float), None, None, camera=i, lens_frame=cam.head_from_camera,
                    sample=partial(sample_raw, cam, k))
        view.sample(view, view.rays() @ R.T, cam.centre)
        views.append(view)
    return views


def sample_raw(cam, k, view, rays_head, origin):
    """Fill a raw view's panorama_map (here: raw-image pixels, upright portrait reduced by ``k``) and mask
    from its pixels' head-frame rays (h*w, 3) from ``origin`` through the factory camera ``cam``'s
    splines, kept where the raw image holds them and within MAX_FISHEYE_THETA of the view's axis."""
    w, h = view.size
    theta = np.arccos(np.clip(rays_head @ view.head_from_view[:, 2], -1.0, 1.0))
    uv = cam.project_raw(np.asarray(origin, float) + rays_head)
    keep = (theta < MAX_FISHEYE_THETA) & np.all(np.isfinite(uv), axis=1) & cam.in_raw_image(uv)
    view.panorama_map = np.nan_to_num(cam.portrait_from_raw(uv, k), nan=-1.0).astype(np.float32).reshape(h, w, 2)
    view.mask = (255 * keep).astype(np.uint8).reshape(h, w)
    return view


def has_cameras(model):
    """True for a model with physical cameras (rig views apply)."""
    return not model.central and hasattr(model, "head_from_sensor")


def build_views(model, mode="auto", panorama_mask=None):
    """The views of ``mode`` (``auto``: rig for a model with physical cameras, else perspective) for
    panoramas of the model's image size; ``panorama_mask`` (H, W) uint8, nonzero = use, hides what it
    covers in every view. Returns (mode, views)."""
    if mode == "auto":
        mode = "rig" if has_cameras(model) else "perspective"
    if mode not in MODES:
        raise InputError(f"views: expected auto or one of {', '.join(MODES)}, got {mode!r}")
    if mode == "rig" and not has_cameras(model):
        raise InputError(f"views rig: the {model.name} model has no physical cameras (use perspective)")
    views = {"rig": rig_views, "perspective": perspective_views}.get(mode)
    views = views(model) if views else (colmap_views if mode == "colmap" else spherical_view)(model.image_size)
    if panorama_mask is not None:
        for v in views:
            v.mask = np.where(v.render(panorama_mask) > 127, v.mask, 0).astype(np.uint8)
    return mode, views
