"""Raw shots of a Ladybug head from its factory file: the six raw images of each shot, rendered.

The truth is the file's head drifted (datasets.factory_head, a Drift), moving along the sequence
renderer's loop through its textured room (datasets.sequence). Each camera's raw image is upright
portrait at the sensor's resolution divided by ``reduction``; each raw pixel is the average of
SUPERSAMPLE^2 true rays through it (FactoryHead.true_rays) into the scene, vignetted by the file's
falloff (divided by its correction gain), plus the sequence's grey noise. With each shot also the renderer's own stitched panorama (FactoryHead.rays_from_pano: what an
exact stitcher of the file shows, 0 where no camera sees) and the true head poses, so that
``panok stitch`` and ``panok sfm --raw`` can be checked against them.
"""
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .factory_head import Drift, factory_head
from .sequence import NOISE_GREY, SUPERSAMPLE, Scene, loop_poses
from .simulator import _direction_from_pixel


@dataclass
class RawShots:
    raws: list          # per shot, the cameras' raw images (uint8, upright portrait)
    panoramas: list     # per shot, the renderer's stitched panorama (uint8, H x W; 0 where no camera sees)
    head_from_world: list
    head: object        # the FactoryHead: the file and its drifted truth


def _shade(scene, rays, R, t, n, rng, gain=None):
    """Mean grey value of the valid rays of each of n samples (rays: list of (origins, dirs, valid)), divided
    by ``gain`` (n,) where given (a raw image's vignetting: the file's falloff correction undoes it)."""
    acc = np.zeros(n)
    count = np.zeros(n)
    for o, d, ok in rays:
        part = np.zeros(int(ok.sum()))
        scene.shade(np.ascontiguousarray(o[ok], np.float32), np.ascontiguousarray(d[ok], np.float32), R, t, part)
        acc[ok] += part
        count[ok] += 1
    img = acc / np.maximum(count, 1) / (1.0 if gain is None else gain)
    img = np.where(count > 0, img + NOISE_GREY * rng.normal(size=n), 0.0)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _offsets():
    step = 1.0 / SUPERSAMPLE
    return [(-0.5 + step * (i + 0.5), -0.5 + step * (j + 0.5)) for i in range(SUPERSAMPLE) for j in range(SUPERSAMPLE)]


def render_raw_shots(seed=7, n_shots=4, reduction=4, image_size=(1024, 512), drift=Drift(), path=None):
    """A :class:`RawShots` of n_shots along the loop, from the factory file ``path`` (default the real
    Ladybug5+) drifted by ``drift`` (seeded)."""
    if n_shots < 1 or reduction < 1:
        raise ValueError("n_shots and reduction must be >= 1")
    rng = np.random.default_rng([seed, 5])
    head = factory_head(rng, path, drift, image_size)
    scene = Scene(rng)
    poses = loop_poses(rng, n_shots)
    raw_rays = []
    for i, cam in enumerate(head.calibration.cameras):
        cols, rows = cam.raw_size
        w, h = rows // reduction, cols // reduction
        x, y = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        xy = np.column_stack([x.ravel(), y.ravel()])
        rays = []
        for dx, dy in _offsets():
            uv = cam.raw_from_portrait(xy + (dx, dy), reduction)
            o, d = head.true_rays(i, uv)
            rays.append((o, d, np.all(np.isfinite(d), axis=1) & cam.in_raw_image(uv)))
        gain = np.nan_to_num(cam.falloff_gain(cam.raw_from_portrait(xy, reduction)), nan=1.0)
        raw_rays.append((rays, (h, w), gain))
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    q = np.column_stack([u.ravel(), v.ravel()])
    pano_rays = []
    for dx, dy in _offsets():
        o, d = head.rays_from_pano(_direction_from_pixel(q + (dx, dy), image_size))
        pano_rays.append((o, d, np.all(np.isfinite(d), axis=1)))
    raws, panos = [], []
    for R, t in poses:
        raws.append([_shade(scene, rays, R, t, hw[0] * hw[1], rng, gain).reshape(hw) for rays, hw, gain in raw_rays])
        panos.append(_shade(scene, pano_rays, R, t, w * h, rng).reshape(h, w))
    return RawShots(raws, panos, poses, head)


def write_raw_shots(shots, folder):
    """shot_00/cam0.png ... (the raw images), pano_00.png ... (the renderer's stitched panoramas),
    poses.csv (the true head_from_world of each shot, panoramas.csv's columns), ladybug.conf (the
    factory file) and truth.json (the drifted cameras) into ``folder``."""
    from ..io import atomic_write_bytes, atomic_write_text
    from ..poses import write_poses_csv
    folder = Path(folder)
    names = []
    for k, (raws, pano) in enumerate(zip(shots.raws, shots.panoramas)):
        for i, raw in enumerate(raws):
            atomic_write_bytes(folder / f"shot_{k:02d}" / f"cam{i}.png", cv2.imencode(".png", raw)[1].tobytes())
        names.append(f"pano_{k:02d}.png")
        atomic_write_bytes(folder / names[-1], cv2.imencode(".png", pano)[1].tobytes())
    write_poses_csv(folder / "poses.csv", names, shots.head_from_world)
    shutil.copyfile(shots.head.calibration.path, folder / "ladybug.conf")
    truth = {"stitch_radius_m": shots.head.stitch_radius_m,
             "cameras": [{"head_from_camera": np.asarray(c.head_from_camera).tolist(), "centre": np.asarray(c.centre).tolist(),
                          "lens_scale": c.lens_scale} for c in shots.head.true_cameras]}
    atomic_write_text(folder / "truth.json", json.dumps(truth, indent=1) + "\n")
    return folder
