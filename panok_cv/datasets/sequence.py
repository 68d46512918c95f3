"""A rendered sequence of stitched panoramas: a textured room seen by a simulated head along a loop.

Each panorama pixel is rendered as the head's stitcher made it (datasets.simulator): its direction's
stitching-sphere point, the camera that owns it, the ray that camera really saw (from its TRUE centre,
through its TRUE lens and pose), and the scene where that ray lands. The panoramas therefore carry the
stitching parallax a real head's do. Shares no code with the models, like the room simulator.

Scene (world frame X east, Y north, Z up, metres): a room 7.2 x 5.6 x 2.9 m and boxes standing in it at
0.9-3 m from the path; every surface has its own grey texture fixed to the surface's own coordinates
(multi-scale noise, 8 mm texels), so every view of a surface agrees and SIFT finds the same blobs on it.
Pixels are averaged over 2 x 2 samples, then 1.5 grey levels of noise are added.

The head's calibration room (control.csv) is the room simulator's, with the same simulated head.
"""
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from . import render_kernel
from .room import simulate_room
from .simulator import _direction_from_pixel

ROOM_LO = np.array([-3.2, -2.6, 0.0])
ROOM_HI = np.array([4.0, 3.0, 2.9])
# (centre x, y; half sizes x, y; height) of boxes standing on the floor
BOXES = ((1.3, 0.9, 0.25, 0.2, 1.1), (-1.4, 1.2, 0.3, 0.3, 1.6), (0.2, -1.5, 0.45, 0.2, 0.8),
         (-0.9, -0.9, 0.2, 0.25, 2.0), (2.6, -1.2, 0.35, 0.35, 1.3), (2.2, 1.9, 0.3, 0.2, 2.2))
PATH_CENTRE = np.array([0.3, 0.1, 1.45])
PATH_RADIUS_M = 0.19        # a 1.2 m loop
TEXEL_M = 0.008
SUPERSAMPLE = 2
NOISE_GREY = 1.5


@dataclass
class Sequence:
    """panoramas: list of (H, W) uint8 images; head_from_world: list of (R (3, 3), t (3,)); room: the
    head's calibration room (datasets.Room, its head the truth that rendered the panoramas)."""
    panoramas: list
    head_from_world: list
    room: object

    @property
    def names(self):
        return [f"pano_{i:02d}.png" for i in range(len(self.panoramas))]


def _texture(rng, width_m, height_m):
    """A grey texture (float32, 0-255) for a face width_m x height_m: multi-scale noise, contrast squashed."""
    w, h = int(np.ceil(width_m / TEXEL_M)) + 2, int(np.ceil(height_m / TEXEL_M)) + 2
    acc = np.zeros((h, w), np.float32)
    for sigma, weight in ((1.0, 0.35), (2.5, 0.6), (6.0, 0.8), (15.0, 0.8), (40.0, 0.5)):
        layer = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), sigma)
        acc += weight * layer / max(float(layer.std()), 1e-6)
    acc /= float(acc.std())
    return (128.0 + 70.0 * np.tanh(0.9 * acc)).astype(np.float32)


@dataclass
class _Face:
    lo: np.ndarray     # (2,) its corner on the two axes it spans
    texture: np.ndarray


def _box_faces(rng, lo, hi):
    faces = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        size = hi[others] - lo[others]
        for _ in range(2):   # low side, high side
            faces.append(_Face(lo[others].copy(), _texture(rng, size[0], size[1])))
    return faces


class Scene:
    """The textured room and its boxes, packed for the compiled renderer (render_kernel.shade)."""

    def __init__(self, rng):
        boxes = [(np.array([x - hx, y - hy, 0.0]), np.array([x + hx, y + hy, hz])) for x, y, hx, hy, hz in BOXES]
        faces = _box_faces(rng, ROOM_LO, ROOM_HI) + [f for lo, hi in boxes for f in _box_faces(rng, lo, hi)]
        self.box_lo = np.array([lo for lo, _ in boxes])
        self.box_hi = np.array([hi for _, hi in boxes])
        self.face_lo = np.array([f.lo for f in faces])
        self.tex_size = np.array([f.texture.shape[::-1] for f in faces], np.int64)
        self.tex_offset = np.concatenate([[0], np.cumsum([f.texture.size for f in faces])[:-1]]).astype(np.int64)
        self.atlas = np.concatenate([f.texture.ravel() for f in faces]).astype(np.float64)

    def shade(self, o_head, d_head, R, t, out, hits=False):
        """out += the grey value each head-frame ray (float32 (N, 3) origins, unit directions) meets, for
        the head at head_from_world (R, t); with hits, also return where: (distance (N,), face (N,); faces
        numbered room 0-5, then 6 per box, each 2 * axis + 1 on the high side)."""
        n = len(o_head) if hits else 0
        t_out, face_out = np.zeros(n), np.zeros(n, np.int64)
        render_kernel.shade(o_head, d_head, np.asarray(R, float), -np.asarray(R, float).T @ t, ROOM_LO, ROOM_HI,
                            self.box_lo, self.box_hi, self.face_lo, self.tex_offset, self.tex_size, TEXEL_M,
                            self.atlas, out, t_out, face_out)
        return (t_out, face_out) if hits else None


def loop_poses(rng, n, radius_m=PATH_RADIUS_M):
    """head_from_world (R, t) of n heads along a horizontal circle about PATH_CENTRE: heading turning
    +-25 deg, height +-3 cm, tilt about 1.5 deg; head frame x right, y down, z forward (docs/conventions)."""
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = PATH_CENTRE + np.array([radius_m * np.cos(a), radius_m * np.sin(a), 0.03 * np.sin(2 * a)])
        yaw = np.deg2rad(40.0) + np.deg2rad(25.0) * np.sin(a) + np.deg2rad(3.0) * rng.normal()
        z_h = np.array([np.sin(yaw), np.cos(yaw), 0.0])
        y_h = np.array([0.0, 0.0, -1.0])
        R = np.vstack([np.cross(y_h, z_h), y_h, z_h])
        R = Rotation.from_rotvec(np.deg2rad(1.5) * np.append(rng.normal(size=2), 0.0)).as_matrix() @ R
        poses.append((R, -R @ centre))
    return poses


def _pixel_directions(image_size, offsets):
    """Unit head-frame directions of every panorama pixel shifted by each sub-pixel offset: (S, H*W, 3)."""
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    q = np.column_stack([u.ravel(), v.ravel()])
    return [_direction_from_pixel(q + np.array(offset), image_size) for offset in offsets]


def render_panoramas(head, poses, scene, image_size=(2048, 1024), rng=None, progress=None):
    """Stitched panoramas (uint8, H x W) of ``scene`` from a simulated head at each head_from_world pose."""
    rng = np.random.default_rng(0) if rng is None else rng
    w, h = image_size
    step = 1.0 / SUPERSAMPLE
    offsets = [(-0.5 + step * (i + 0.5), -0.5 + step * (j + 0.5)) for i in range(SUPERSAMPLE) for j in range(SUPERSAMPLE)]
    rays = []
    for v in _pixel_directions(image_size, offsets):     # the head is rigid: its rays are the same in every shot
        o, d = head.rays_from_pano(v)
        rays.append((np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)))
    out = []
    for k, (R, t) in enumerate(poses):
        acc = np.zeros(w * h, np.float64)
        for o, d in rays:
            scene.shade(o, d, R, t, acc)
        img = acc / len(rays) + NOISE_GREY * rng.normal(size=acc.shape).astype(np.float32)
        out.append(np.clip(np.round(img), 0, 255).astype(np.uint8).reshape(h, w))
        if progress:
            progress(k + 1, len(poses))
    return out


def render_sequence(seed=7, n_panoramas=8, head="ladybug2", offset_m=None, image_size=(2048, 1024),
                    progress=None):
    """A :class:`Sequence`: the calibration room of a simulated head (simulate_room with this seed, head
    and offset_m) and n_panoramas stitched panoramas of the textured scene from that same head."""
    if n_panoramas < 1:
        raise ValueError("n_panoramas must be >= 1")
    room = simulate_room(seed, head=head, offset_m=offset_m, image_size=image_size)
    rng = np.random.default_rng([seed, 1])
    scene = Scene(rng)
    poses = loop_poses(rng, n_panoramas)
    panos = render_panoramas(room.head, poses, scene, image_size, rng, progress)
    return Sequence(panos, poses, room)


class TrueHead:
    """The simulator's TRUE head seen as a calibrated model with cameras, for the views of ``panok sfm``
    (panok_cv.views.rig_views): what a perfect calibration would give, the floor of any real one."""
    central = False
    name = "true-head"

    def __init__(self, head):
        self.head = head
        self.image_size = tuple(head.image_size)
        self.layout = head.nominal

    def head_from_sensor(self, i):
        c = self.head.true_cameras[i]
        return np.asarray(c.head_from_camera, float), np.asarray(c.centre, float)

    def camera_of_pixel(self, q):
        return self.head.owner(_direction_from_pixel(np.asarray(q, float), self.image_size))

    def unproject_head(self, q):
        return self.head.rays_from_pano(_direction_from_pixel(np.asarray(q, float), self.image_size))

    def project_through_camera(self, p_head, i):
        return self.head.pano_through_camera(p_head, i)


def write_sequence(seq, folder):
    """Write pano_00.png ..., control.csv, check.csv, room.json (the head's calibration room) and
    poses.csv (the true head_from_world of each panorama, panoramas.csv's columns) into ``folder``."""
    from ..io import atomic_write_bytes
    from ..poses import write_poses_csv
    from .room import write_room
    folder = Path(folder)
    write_room(seq.room, folder)
    for name, image in zip(seq.names, seq.panoramas):
        ok, data = cv2.imencode(".png", image)
        if not ok:
            raise OSError(f"cannot encode {name}")
        atomic_write_bytes(folder / name, data.tobytes())
    write_poses_csv(folder / "poses.csv", seq.names, seq.head_from_world)
    return folder
