"""Stitch the raw images of one shot into an equirectangular panorama through a factory calibration.

Every panorama pixel (docs/conventions.md: the equirectangular convention) is a direction d from the
head origin and a point R d on the stitching sphere (R: the file's SurfaceParameter, or given). Each
camera's raw pixel of that point comes from the file (FactoryCamera.project_raw, then the upright
portrait the camera delivers: portrait_from_raw). The seam rule is the contract's, from the head origin:
of the cameras whose raw image holds the point, the one whose optical axis is nearest to d. Across a
seam the images are feathered over ``blend_px`` panorama pixels (weights from each camera's signed
distance to its region's edge; 0: hard seams), the file's falloff (vignetting) correction is applied,
and the alpha channel is 0 where no camera sees.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError
from .geometry import pano

VIEW_COS = 0.17     # cameras are looked up for directions within 80 deg of their axis (the splines reach 74)


@dataclass
class Stitched:
    image: np.ndarray      # (H, W, 4): the panorama (BGR; grey raws repeated) and its alpha (0 where no camera sees)
    owner: np.ndarray      # (H, W) int: the camera each pixel shows by the seam rule, -1 none


def camera_maps(calibration, size, raw_sizes, sphere_radius=None):
    """Per camera k: (pixel indices (M,) into the H x W panorama, portrait x, y (M,) in its raw image of
    raw_sizes[k], raw pixels (M, 2) in the file's frame) of the panorama pixels whose sphere point its raw
    image holds."""
    w, h = size
    radius = calibration.stitch_radius_m if sphere_radius is None else float(sphere_radius)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = pano.sphere_from_pano(np.column_stack([u.ravel(), v.ravel()]), size, radius=1.0)
    out = []
    for cam, raw_size in zip(calibration.cameras, raw_sizes):
        k = cam.reduction(raw_size)
        near = np.flatnonzero(d @ cam.axis > VIEW_COS)
        uv = cam.project_raw(radius * d[near])
        seen = np.all(np.isfinite(uv), axis=1) & cam.in_raw_image(uv)
        xy = cam.portrait_from_raw(uv[seen], k)
        out.append((near[seen], xy[:, 0], xy[:, 1], uv[seen]))
    return d, out


def feather_weights(owner, n_cameras, seen, blend_px):
    """(n_cameras, H, W) weights summing to 1 where some camera sees: camera k's weight rises from 0 to 1
    over blend_px across its region's edge (0.5 on the edge), only where k sees; blend_px 0: the owner
    alone. The panorama wraps in longitude (its distances too)."""
    n, (h, w) = n_cameras, owner.shape
    if blend_px <= 0:
        return np.stack([(owner == k).astype(np.float32) for k in range(n)])
    pad = min(w, int(np.ceil(blend_px)) + 1)
    weights = np.zeros((n, h, w), np.float32)
    for k in range(n):
        region = np.concatenate([(owner == k)[:, -pad:], owner == k, (owner == k)[:, :pad]], axis=1).astype(np.uint8)
        inside = cv2.distanceTransform(region, cv2.DIST_L2, 5)[:, pad:pad + w]
        outside = cv2.distanceTransform(1 - region, cv2.DIST_L2, 5)[:, pad:pad + w]
        signed = np.where(owner == k, inside - 0.5, 0.5 - outside)
        weights[k] = np.clip(0.5 + signed / blend_px, 0.0, 1.0) * seen[k]
    total = weights.sum(axis=0)
    return np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)


def sample(image, x, y, width=1024):
    """Bilinear values (N, channels) float64 of ``image`` at pixels (x, y) (N,), edges replicated (cv2.remap,
    the points laid out in rows of ``width``: remap's sizes stop at 32767)."""
    n = len(x)
    rows = max(1, -(-n // width))
    mx, my = np.zeros(rows * width, np.float32), np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(image, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * width, -1)[:n].astype(np.float64)


def stitch(calibration, raws, size=(2048, 1024), sphere_radius=None, blend_px=None, falloff=True):
    """The raw images of one shot (a sequence in the file's camera order, each upright portrait as the
    camera delivers it, at full or an integer-reduced resolution; grey or colour, 8 or 16 bit) ->
    :class:`Stitched` of ``size`` (w, h). blend_px: the feathering width in panorama pixels (default the
    file's MaxBlendingWidth, scaled from a 2048 px wide panorama to this one; 0: hard seams)."""
    cams = calibration.cameras
    if len(raws) != len(cams):
        raise InputError(f"stitch: {len(raws)} raw image(s) for a file of {len(cams)} cameras")
    first = raws[0]
    for k, raw in enumerate(raws):
        if raw.dtype != first.dtype or raw.shape[2:] != first.shape[2:]:
            raise InputError(f"stitch: raw image {k} is {raw.dtype} with shape {raw.shape}; image 0 is "
                             f"{first.dtype} with shape {first.shape} (one shot's images are alike)")
    w, h = size
    if blend_px is None:
        blend_px = calibration.max_blending_width_px * w / 2048.0
    d, maps = camera_maps(calibration, size, [(r.shape[1], r.shape[0]) for r in raws], sphere_radius)
    n = len(cams)
    # the seam rule: the nearest axis among the cameras that see the point
    best = np.full(w * h, -np.inf)
    owner = np.full(w * h, -1)
    seen = np.zeros((n, h * w), bool)
    for k, (idx, _, _, _) in enumerate(maps):
        seen[k, idx] = True
        c = d[idx] @ cams[k].axis
        nearer = c > best[idx]
        best[idx[nearer]], owner[idx[nearer]] = c[nearer], k
    owner = owner.reshape(h, w)
    weights = feather_weights(owner, n, seen.reshape(n, h, w), blend_px).reshape(n, -1)
    channels = 1 if first.ndim == 2 else first.shape[2]
    acc = np.zeros((h * w, channels))
    for k, (idx, x, y, uv) in enumerate(maps):
        use = weights[k, idx] > 0
        if not use.any():
            continue
        i = idx[use]
        values = sample(raws[k], x[use], y[use]).reshape(len(i), channels)
        if falloff:
            values *= cams[k].falloff_gain(uv[use])[:, None]
        acc[i] += weights[k, i][:, None] * values
    top = np.iinfo(first.dtype).max if np.issubdtype(first.dtype, np.integer) else 1.0
    alpha = np.where(owner.ravel() >= 0, top, 0)
    out = np.concatenate([acc, alpha[:, None]], axis=1)
    if np.issubdtype(first.dtype, np.integer):
        out = np.clip(np.rint(out), 0, top)
    out = out.astype(first.dtype).reshape(h, w, channels + 1)
    if channels == 1:
        out = out[:, :, [0, 0, 0, 1]]
    return Stitched(out, owner)
