"""Maps for cv2.remap: initUndistortRectifyMap of every model, one interpolation path and exact pixels.

The output view (MapView: the ideal equirectangular panorama or a perspective view, rotated) is cut into
cells of MAP_CELL_PX pixels; the model's exact map is sampled at the cells' corners, edge midpoints and
centres. A cell is filled by bilinear interpolation of its corners (or of their directions, for a model
whose pixels are a panorama's) where every pixel of it goes through one camera (the model's
``one_camera_cells``: proven per cell for the rig; models without seams: everywhere) and the
interpolation is within MAP_TOLERANCE_PX / 2 of the exact map at the five inner samples
(kernels.maps.fill); every other pixel is the exact map (the model's projection). docs/kernels.md
("Maps") gives the error bound and how it is tested.
"""
import functools

import numpy as np

from .geometry import pano
from .kernels import maps as map_kernel

MAP_CELL_PX = 8             # cells of this many pixels a side are interpolated ...
MAP_TOLERANCE_PX = 1 / 64   # ... where that is within this of the exact map (half cv2.remap's 1/32 px step)
EXACT_BLOCK_PIXELS = 1 << 16  # exact pixels are computed this many at a time: the temporaries stay small and
                              # are reused (a large fresh array costs a page fault every 4 KiB)


class MapView:
    """The output of initUndistortRectifyMap: w x h pixels of the ideal equirectangular panorama (Kinv
    None) or of a perspective view, rotated by R (head direction = R^T view direction)."""

    def __init__(self, w, h, Kinv, R):
        self.w, self.h, self.Kinv, self.R = w, h, Kinv, R

    def directions(self, qo):
        """(N, 2) output pixels -> (N, 3) unit head-frame directions."""
        if self.Kinv is None:
            d = pano.sphere_from_pano(qo, (self.w, self.h), radius=1.0)
        else:
            d = np.column_stack([qo, np.ones(len(qo))]) @ self.Kinv.T
            d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ self.R  # R^T d, row-wise

    @functools.cached_property
    def kernel_arguments(self):
        """(equirect, Kinv, R, cos_lon, sin_lon, cos_lat, sin_lat): the view for kernels.maps (once a view)."""
        lon = ((np.arange(self.w) + 0.5) / self.w - 0.5) * (2 * np.pi)
        lat = ((np.arange(self.h) + 0.5) / self.h - 0.5) * np.pi
        Kinv = np.eye(3) if self.Kinv is None else np.ascontiguousarray(self.Kinv, dtype=np.float64)
        return (self.Kinv is None, Kinv, np.ascontiguousarray(self.R, dtype=np.float64), np.cos(lon), np.sin(lon),
                np.cos(lat), np.sin(lat))


def cell_corners(n):
    """The corner pixels of the cells along an axis of n pixels: every MAP_CELL_PX, and the last pixel."""
    c = np.arange(0, n - 1, MAP_CELL_PX)
    return np.append(c, n - 1).astype(np.int64)


def exact_map(model, view, depth):
    """(mapx, mapy) float32: every pixel of the view through the model's projection (at depth m for
    non-central models)."""
    mapx, mapy = np.empty((view.h, view.w), np.float32), np.empty((view.h, view.w), np.float32)
    rows = max(1, EXACT_BLOCK_PIXELS // view.w)
    for y0 in range(0, view.h, rows):
        uu, vv = np.meshgrid(np.arange(view.w), np.arange(y0, min(view.h, y0 + rows)))
        _exact_pixels(model, view, depth, uu.ravel(), vv.ravel(), mapx, mapy)
    return mapx, mapy


def interpolated_map(model, view, depth):
    """(mapx, mapy) float32 of the view: cells interpolated where kernels.maps.fill allows it (within
    MAP_TOLERANCE_PX of the exact map), the other pixels exact."""
    w, h, W = view.w, view.h, float(model.image_size[0])
    if w < 2 or h < 2:
        return exact_map(model, view, depth)
    X, Y = cell_corners(w), cell_corners(h)
    xs = np.empty(2 * len(X) - 1, np.int64)     # corners and the cells' midpoints
    xs[0::2], xs[1::2] = X, (X[:-1] + X[1:]) // 2
    ys = np.empty(2 * len(Y) - 1, np.int64)
    ys[0::2], ys[1::2] = Y, (Y[:-1] + Y[1:]) // 2
    GX, GY = np.meshgrid(xs, ys)
    args = view.kernel_arguments
    samples = _samples(model, depth, map_kernel.view_directions(GX.ravel(), GY.ravel(), *args))
    samples = samples.reshape(len(ys), len(xs), 2)
    cell_ok = model.one_camera_cells(view, depth, X, Y) >= 0
    mapx, mapy = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    filled = np.empty(cell_ok.shape, np.int8)
    samples = np.ascontiguousarray(samples)
    map_kernel.fill(samples, xs, ys, cell_ok, model.image_size, MAP_TOLERANCE_PX, model.smooth_map,
                    model.panorama_pixels, mapx, mapy, filled)
    # a map whose slopes jump (kmeans-grid's table): cells beyond their 3 x 3 samples' rule judged again as
    # half cells on their own samples
    cy, cx, ex, ey = map_kernel.refine_pixels(filled, xs, ys)
    if len(cy):
        extra = _samples(model, depth, map_kernel.view_directions(ex, ey, *view.kernel_arguments))
        map_kernel.fill_refined(cy, cx, samples, extra, xs, ys, W, MAP_TOLERANCE_PX, mapx, mapy, filled)
    # the other pixels exact, EXACT_BLOCK_PIXELS or more at a time (a call of fewer runs on one thread),
    # gathered from bands of cell rows
    band = max(1, EXACT_BLOCK_PIXELS // (MAP_CELL_PX * w))      # rows of cells at a time
    rest, n_rest = [], 0
    for cy in range(0, len(Y) - 1, band):
        rest_x, rest_y = map_kernel.unfilled_pixels(filled[cy:cy + band], xs, ys[2 * cy:], w, h)
        rest.append((rest_x, rest_y))
        n_rest += len(rest_x)
        if n_rest >= EXACT_BLOCK_PIXELS or cy + band >= len(Y) - 1:
            if n_rest:
                _exact_pixels(model, view, depth, np.concatenate([x for x, _ in rest]),
                              np.concatenate([y for _, y in rest]), mapx, mapy)
            rest, n_rest = [], 0
    return mapx, mapy


def _exact_pixels(model, view, depth, x, y, mapx, mapy):
    """mapx[y, x], mapy[y, x] = the exact map of the pixels (x, y) (M,) int64."""
    q = _samples(model, depth, map_kernel.view_directions(x, y, *view.kernel_arguments))
    map_kernel.scatter(mapx, mapy, x, y, np.ascontiguousarray(q, dtype=np.float64))


def _samples(model, depth, d):
    """The exact map (N, 2) of head-frame unit directions d (N, 3): their points at depth, projected."""
    return model.project_head(d if depth is None else depth * d)
