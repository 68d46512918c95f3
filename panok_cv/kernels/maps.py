"""initUndistortRectifyMap's one interpolation path, compiled (numba): caps of the map cells' directions
(for the models that prove which cells lie inside one camera's region), and the bilinear fill of the
cells whose exact samples allow it (docs/kernels.md, "Maps").

A map cell spans the pixels between two corner columns and two corner rows of a grid (MAP_CELL_PX
apart); the model is sampled exactly at the corners, at the edges' midpoints and at the centre (a grid at
half the spacing). A cell is filled by bilinear interpolation (of its corners, of its four half cells'
corners, or, for a model whose pixels are a panorama's, of its corners' directions) when every one of
its pixels goes through one camera (proven, for models with seams) and the interpolation's error at its
five inner samples allows it (``fill``); every other pixel is computed exactly by the caller.
"""
import math

import numpy as np

from . import pano
from .jit import helper, kernel
from .rig import CELL_SAFETY
from .threads import run_blocks

DIRECTION_BLOCK = 1024
HALVES_BELOW = 2.0   # a cell whose error is at most this many tolerances may pass as its half cells (a
                     # smooth map's error a quarter of the cell's; others': sampled and judged on their own)


@helper
def _perspective_ray(Kinv, x, y):
    """K^-1 (x, y, 1), normalised."""
    d0 = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
    d1 = Kinv[1, 0] * x + Kinv[1, 1] * y + Kinv[1, 2]
    d2 = Kinv[2, 0] * x + Kinv[2, 1] * y + Kinv[2, 2]
    n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / n, d1 / n, d2 / n


@helper
def _head_from_view(R, d0, d1, d2):
    """R^T d: a view direction in the head frame."""
    return (R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2, R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2,
            R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2)


@helper
def _view_direction(x, y, equirect, Kinv, R, cos_lon, sin_lon, cos_lat, sin_lat):
    """The head-frame unit direction R^T d of the view's pixel (x, y): d from the ideal panorama's
    longitude and latitude tables (equirect) or K^-1 (x, y, 1) normalised."""
    if equirect:
        d0, d1, d2 = cos_lat[y] * sin_lon[x], sin_lat[y], cos_lat[y] * cos_lon[x]
    else:
        d0, d1, d2 = _perspective_ray(Kinv, x, y)
    return _head_from_view(R, d0, d1, d2)


@helper
def _view_direction_at(x, y, equirect, Kinv, R, w, h):
    """_view_direction at a point (x, y) between pixels (the trigonometry itself, not the pixels' tables)."""
    if equirect:
        lon, lat = ((x + 0.5) / w - 0.5) * (2.0 * math.pi), ((y + 0.5) / h - 0.5) * math.pi
        d0, d1, d2 = math.cos(lat) * math.sin(lon), math.sin(lat), math.cos(lat) * math.cos(lon)
    else:
        d0, d1, d2 = _perspective_ray(Kinv, x, y)
    return _head_from_view(R, d0, d1, d2)


@kernel(nogil=True)
def _cell_caps_blocks(b0, b1, X, Y, cx, cy, equirect, Kinv, R, w, h, caps):
    """cell_caps's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    row, width, eps = -1, -1.0, 0.0
    for i in range(b0, b1):
        xa, xb, ya, yb = float(X[cx[i]]), float(X[cx[i] + 1]), float(Y[cy[i]]), float(Y[cy[i] + 1])
        c0, c1, c2 = _view_direction_at(0.5 * (xa + xb), 0.5 * (ya + yb), equirect, Kinv, R, w, h)
        # an equirectangular view's cells of one row and width are one cap turned about the pole: its angle
        # is the one of the row's cell of that width at x = 0 (not of the first cell a run meets: the caps
        # would then depend on where the runs start, so on the thread count, by rounding)
        if not (equirect and cy[i] == row and xb - xa == width):
            row, width, chord2 = cy[i], xb - xa, 0.0
            x0, x1, m0, m1, m2 = xa, xb, c0, c1, c2
            if equirect:
                x0, x1 = 0.0, width
                m0, m1, m2 = _view_direction_at(0.5 * width, 0.5 * (ya + yb), equirect, Kinv, R, w, h)
            for y in (ya, yb):
                for x in (x0, x1):
                    e0, e1, e2 = _view_direction_at(x, y, equirect, Kinv, R, w, h)
                    chord2 = max(chord2, (e0 - m0) ** 2 + (e1 - m1) ** 2 + (e2 - m2) ** 2)
            eps = 2.0 * math.asin(min(1.0, 0.5 * math.sqrt(chord2)))     # the angle of the longest chord
        caps[i, 0], caps[i, 1], caps[i, 2], caps[i, 3] = c0, c1, c2, eps + CELL_SAFETY


def cell_caps(X, Y, cx, cy, equirect, Kinv, R, w, h):
    """(M, 4): per map cell (cx, cy) (M,), a cap holding the head-frame directions of all its points: the
    unit direction of its middle and the largest angle to its corners, plus CELL_SAFETY. (The largest
    angle from the middle over a cell of the equirectangular view, a longitude-latitude rectangle, is at a
    corner: along a meridian and along a parallel the angle to a fixed direction has no inner maximum; a
    perspective view's cell is a spherical quadrilateral of great-circle arcs, the same.)"""
    caps = np.empty((len(cx), 4))
    run_blocks(_cell_caps_blocks, len(cx), 1, X, Y, np.ascontiguousarray(cx, dtype=np.int64),
               np.ascontiguousarray(cy, dtype=np.int64), equirect, Kinv, R, float(w), float(h), caps)
    return caps


@kernel(inline="always")
def _near(u, ref, W):
    """u moved by whole panorama widths next to ref (W = 0: not a panorama coordinate)."""
    if W > 0.0:
        return u - W * math.floor((u - ref) / W + 0.5)
    return u


@kernel(inline="always")
def _bilinear(fx, fy, a00, a10, a01, a11):
    return (1 - fy) * ((1 - fx) * a00 + fx * a10) + fy * ((1 - fx) * a01 + fx * a11)


@helper
def _fill_rect(mapx, mapy, x0, x1, x_end, y0, y1, y_end, u00, u10, u01, u11, v00, v10, v01, v11, W):
    """Pixels x0 .. x_end - 1, y0 .. y_end - 1 bilinear between the corners (x0, y0) .. (x1, y1): per row
    the two edges' values, then a step per pixel. u is a convex combination of the corners' values, so
    it is wrapped into [-0.5, W - 0.5) pixel by pixel only in a cell whose corners come within half a
    pixel of the panorama's edges."""
    near_edge = W > 0.0 and (min(u00, u10, u01, u11) < 0.0 or max(u00, u10, u01, u11) > W - 1.0)
    for y in range(y0, y_end):
        fy = (y - y0) / (y1 - y0)
        u_left, u_right = u00 + fy * (u01 - u00), u10 + fy * (u11 - u10)
        v_left, v_right = v00 + fy * (v01 - v00), v10 + fy * (v11 - v10)
        du, dv = (u_right - u_left) / (x1 - x0), (v_right - v_left) / (x1 - x0)
        if near_edge:
            for x in range(x0, x_end):
                u = u_left + du * (x - x0)
                if not -0.5 <= u < W - 0.5:
                    u -= W * math.floor((u + 0.5) / W)
                mapx[y, x] = u
                mapy[y, x] = v_left + dv * (x - x0)
        else:
            for x in range(x0, x_end):
                mapx[y, x] = u_left + du * (x - x0)
                mapy[y, x] = v_left + dv * (x - x0)


@helper
def _cell_error(u, v, r0, c0, xs, ys, i0, j0):
    """The bilinear interpolation's error, at the five inner samples, of the cell whose 3 x 3 samples are
    u, v[r0:r0 + 3, c0:c0 + 3], at the pixels xs[i0:i0 + 3] x ys[j0:j0 + 3] (NaN if one is not finite)."""
    x0, x1, y0, y1 = xs[i0], xs[i0 + 2], ys[j0], ys[j0 + 2]
    err = 0.0
    for a in range(3):
        for b in range(3):
            if not (math.isfinite(u[r0 + a, c0 + b]) and math.isfinite(v[r0 + a, c0 + b])):
                return np.nan
            if a == 1 or b == 1:        # an inner sample: the interpolation's error there
                fx, fy = (xs[i0 + b] - x0) / (x1 - x0), (ys[j0 + a] - y0) / (y1 - y0)
                err = max(err, abs(_bilinear(fx, fy, u[r0, c0], u[r0, c0 + 2], u[r0 + 2, c0], u[r0 + 2, c0 + 2]) -
                                   u[r0 + a, c0 + b]),
                          abs(_bilinear(fx, fy, v[r0, c0], v[r0, c0 + 2], v[r0 + 2, c0], v[r0 + 2, c0 + 2]) -
                              v[r0 + a, c0 + b]))
    return err


@helper
def _fill_cell(u, v, r0, c0, xs, ys, i0, j0, W, last_x, last_y, mapx, mapy):
    """Fill the cell of _cell_error's arguments bilinearly from its corners. last_x, last_y: the cell is
    the view's last along x (y): its right (bottom) edge's pixels are its own."""
    x0, x1, y0, y1 = xs[i0], xs[i0 + 2], ys[j0], ys[j0 + 2]
    _fill_rect(mapx, mapy, x0, x1, x1 + 1 if last_x else x1, y0, y1, y1 + 1 if last_y else y1,
               u[r0, c0], u[r0, c0 + 2], u[r0 + 2, c0], u[r0 + 2, c0 + 2], v[r0, c0], v[r0, c0 + 2],
               v[r0 + 2, c0], v[r0 + 2, c0 + 2], W)


@helper
def _fill_halves(u, v, xs, ys, ix, iy, W, last_x, last_y, mapx, mapy):
    """Fill a cell as its four half cells, each bilinearly from its own corners among the cell's 3 x 3
    samples u, v at the pixels xs[ix:ix + 3] x ys[iy:iy + 3]."""
    for a in range(2):
        for b in range(2):
            hx0, hx1, hy0, hy1 = xs[ix + b], xs[ix + b + 1], ys[iy + a], ys[iy + a + 1]
            if hx1 == hx0 or hy1 == hy0:
                continue
            _fill_rect(mapx, mapy, hx0, hx1, hx1 + 1 if last_x and b == 1 else hx1, hy0, hy1,
                       hy1 + 1 if last_y and a == 1 else hy1, u[a, b], u[a, b + 1], u[a + 1, b], u[a + 1, b + 1],
                       v[a, b], v[a, b + 1], v[a + 1, b], v[a + 1, b + 1], W)


@kernel(inline="always")
def _horizontal(s, a, b):
    """The horizontal part of s[a, b] (x, z) as a unit vector and its length r (0, 0, 0 at a pole)."""
    r = math.sqrt(s[a, b, 0] * s[a, b, 0] + s[a, b, 2] * s[a, b, 2])
    return (s[a, b, 0] / r, s[a, b, 2] / r, r) if r > 0.0 else (0.0, 0.0, 0.0)


@helper
def _directions_error(u, v, s, xs, ys, i0, j0, W, H):
    """The cell of _cell_error's 3 x 3 samples u, v (pixels of a W x H panorama) as directions: s (3, 3, 3)
    their unit directions, and the error, at the five inner samples, of the pixels of the corners'
    directions interpolated bilinearly (u compared across the panorama's seam), times r_hi / r_lo: a
    pixel's longitude is 1 / r as sensitive to its direction (r = sqrt(s0^2 + s2^2), its horizontal
    radius), so the direction's error, at most the inner samples' error times the largest r among the
    nine (r_hi), makes at most 1 / r_lo times that in pixels, r_lo a lower bound of r over the cell: the
    corners' horizontal parts lie within an angle a of their mean direction, so every bilinear mix of them
    has at least cos(a) times the smallest corner's r (a cell whose corners spread beyond 60 degrees,
    around a pole, is refused). NaN if a sample is not finite, infinite if refused."""
    x0, x1, y0, y1 = xs[i0], xs[i0 + 2], ys[j0], ys[j0 + 2]
    r_hi = 0.0
    for a in range(3):
        for b in range(3):
            if not (math.isfinite(u[a, b]) and math.isfinite(v[a, b])):
                return np.nan
            s[a, b, 0], s[a, b, 1], s[a, b, 2] = pano.direction(u[a, b], v[a, b], W, H)
            r_hi = max(r_hi, math.sqrt(s[a, b, 0] * s[a, b, 0] + s[a, b, 2] * s[a, b, 2]))
    # the corners' horizontal unit vectors (x, z) and radii r, their mean's direction, the widest angle to it
    ax, az, ar = _horizontal(s, 0, 0)
    bx, bz, br = _horizontal(s, 0, 2)
    cx, cz, cr = _horizontal(s, 2, 0)
    dx, dz, dr = _horizontal(s, 2, 2)
    m0, m2, r_corner = ax + bx + cx + dx, az + bz + cz + dz, min(ar, br, cr, dr)
    m = math.sqrt(m0 * m0 + m2 * m2)
    if not (r_corner > 0.0 and m > 0.0):
        return np.inf
    cos_a = min(ax * m0 + az * m2, bx * m0 + bz * m2, cx * m0 + cz * m2, dx * m0 + dz * m2) / m
    if cos_a < 0.5:
        return np.inf
    r_lo = cos_a * r_corner
    err = 0.0
    for a in range(3):
        for b in range(3):
            if a == 1 or b == 1:
                fx, fy = (xs[i0 + b] - x0) / (x1 - x0), (ys[j0 + a] - y0) / (y1 - y0)
                c0 = _bilinear(fx, fy, s[0, 0, 0], s[0, 2, 0], s[2, 0, 0], s[2, 2, 0])
                c1 = _bilinear(fx, fy, s[0, 0, 1], s[0, 2, 1], s[2, 0, 1], s[2, 2, 1])
                c2 = _bilinear(fx, fy, s[0, 0, 2], s[0, 2, 2], s[2, 0, 2], s[2, 2, 2])
                pu, pv = pano.pixel(c0, c1, c2, W, H)
                err = max(err, abs(_near(pu, u[a, b], W) - u[a, b]), abs(pv - v[a, b]))
    return err * r_hi / r_lo


@helper
def _fill_directions(s, xs, ys, i0, j0, W, H, last_x, last_y, mapx, mapy):
    """Fill the cell of _directions_error's arguments: each pixel's direction bilinear between the
    corners' directions s, and its panorama pixel (u in [-0.5, W - 0.5))."""
    x0, x1, y0, y1 = xs[i0], xs[i0 + 2], ys[j0], ys[j0 + 2]
    for y in range(y0, y1 + 1 if last_y else y1):
        fy = (y - y0) / (y1 - y0)
        l0, l1, l2 = s[0, 0, 0] + fy * (s[2, 0, 0] - s[0, 0, 0]), s[0, 0, 1] + fy * (s[2, 0, 1] - s[0, 0, 1]), \
            s[0, 0, 2] + fy * (s[2, 0, 2] - s[0, 0, 2])
        r0, r1, r2 = s[0, 2, 0] + fy * (s[2, 2, 0] - s[0, 2, 0]), s[0, 2, 1] + fy * (s[2, 2, 1] - s[0, 2, 1]), \
            s[0, 2, 2] + fy * (s[2, 2, 2] - s[0, 2, 2])
        for x in range(x0, x1 + 1 if last_x else x1):
            fx = (x - x0) / (x1 - x0)
            pu, pv = pano.pixel(l0 + fx * (r0 - l0), l1 + fx * (r1 - l1), l2 + fx * (r2 - l2), W, H)
            mapx[y, x] = pu - W if pu >= W - 0.5 else pu
            mapy[y, x] = pv


@kernel(nogil=True)
def _fill_rows(b0, b1, samples, xs, ys, cell_ok, W, H, tolerance, smooth, panorama, mapx, mapy, filled):
    ncx, ncy = (len(xs) - 1) // 2, (len(ys) - 1) // 2
    for cy in range(b0, b1):
        u = np.empty((3, 3))
        v = np.empty((3, 3))
        s = np.empty((3, 3, 3))
        for cx in range(ncx):
            filled[cy, cx] = 0
            if not cell_ok[cy, cx]:
                continue
            iy, ix = 2 * cy, 2 * cx
            ref = samples[iy, ix, 0]
            for a in range(3):
                for b in range(3):
                    u[a, b] = _near(samples[iy + a, ix + b, 0], ref, W)
                    v[a, b] = samples[iy + a, ix + b, 1]
            err = _cell_error(u, v, 0, 0, xs, ys, ix, iy)
            if err <= 0.5 * tolerance:
                _fill_cell(u, v, 0, 0, xs, ys, ix, iy, W, cx == ncx - 1, cy == ncy - 1, mapx, mapy)
                filled[cy, cx] = 1
            elif err <= HALVES_BELOW * tolerance and smooth:
                # a smooth map's error scales with the square of the cell: its half cells' is err / 4
                _fill_halves(u, v, xs, ys, ix, iy, W, cx == ncx - 1, cy == ncy - 1, mapx, mapy)
                filled[cy, cx] = 1
            elif err <= HALVES_BELOW * tolerance and not smooth:
                if xs[ix + 2] - xs[ix] >= 4 and ys[iy + 2] - ys[iy] >= 4:
                    filled[cy, cx] = 2      # its half cells may pass on their own samples (fill_refined)
            elif panorama and _directions_error(u, v, s, xs, ys, ix, iy, W, H) <= 0.5 * tolerance:
                # near the poles a panorama's pixels curve (the longitude's 1 / cos(lat)), its directions not
                _fill_directions(s, xs, ys, ix, iy, W, H, cx == ncx - 1, cy == ncy - 1, mapx, mapy)
                filled[cy, cx] = 1


def fill(samples, xs, ys, cell_ok, image_size, tolerance, smooth, panorama, mapx, mapy, filled):
    """Fill mapx, mapy (h, w) float32 in the cells that allow it: filled[cy, cx] = 1; 2 where the cell's
    error is at most HALVES_BELOW tolerances and the map is not smooth (its half cells may pass on their
    own samples: fill_refined); else 0 and the cell's pixels untouched (``unfilled_pixels``).

    samples (2 ncy + 1, 2 ncx + 1, 2): the exact map at the pixels xs (2 ncx + 1,) x ys (2 ncy + 1,): the
    cells' corners (even indices), edge midpoints and centres (odd); cell_ok (ncy, ncx): the cells that
    may be interpolated (one camera). The bilinear interpolation of a cell's four corners (u taken across
    the panorama's seam, W = image_size[0] its width) errs at its five inner samples by e: a cell with
    e <= tolerance / 2 is filled from its corners; with e <= HALVES_BELOW tolerances, if the map is smooth
    inside one camera (``smooth``: its slopes continuous), as four half cells, each from its own corners
    among the 3 x 3 samples, their error e / 4; else, if the model's pixels are those of an
    image_size panorama (``panorama``), from its corners' directions where _directions_error allows it."""
    ncy = (len(ys) - 1) // 2
    W, H = float(image_size[0]), float(image_size[1])
    run_blocks(_fill_rows, ncy, 1, samples, xs, ys, cell_ok, W, H, float(tolerance), bool(smooth), bool(panorama),
               mapx, mapy, filled, min_items=2)


@helper
def _grid5(X0, X1):
    """The five pixels of a cell's half cells' corners and midpoints along an axis (cell X0 .. X1)."""
    Xm = (X0 + X1) // 2
    return X0, (X0 + Xm) // 2, Xm, (Xm + X1) // 2, X1


@kernel()
def refine_pixels(filled, xs, ys):
    """The cells ``fill`` marked 2: (cy, cx) (M,), and their half cells' samples not on the cells' own
    3 x 3 grid: (x, y) (16 M,), per cell row by row of its 5 x 5 grid (``fill_refined`` reads them so)."""
    cy, cx = np.nonzero(filled == 2)
    x, y = np.empty(16 * len(cy), np.int64), np.empty(16 * len(cy), np.int64)
    k = 0
    for c in range(len(cy)):
        x5 = _grid5(xs[2 * cx[c]], xs[2 * cx[c] + 2])
        y5 = _grid5(ys[2 * cy[c]], ys[2 * cy[c] + 2])
        for a in range(5):
            for b in range(5):
                if a % 2 == 1 or b % 2 == 1:
                    x[k], y[k] = x5[b], y5[a]
                    k += 1
    return cy.astype(np.int64), cx.astype(np.int64), x, y


@kernel(nogil=True)
def _fill_refined_blocks(b0, b1, cy, cx, samples, extra, xs, ys, W, tolerance, mapx, mapy, filled):
    ncy, ncx = filled.shape
    u, v = np.empty((5, 5)), np.empty((5, 5))
    x5, y5 = np.empty(5, np.int64), np.empty(5, np.int64)
    for c in range(b0, b1):
        iy, ix = 2 * cy[c], 2 * cx[c]
        x5[0], x5[1], x5[2], x5[3], x5[4] = _grid5(xs[ix], xs[ix + 2])
        y5[0], y5[1], y5[2], y5[3], y5[4] = _grid5(ys[iy], ys[iy + 2])
        ref = samples[iy, ix, 0]
        k = 16 * c
        for a in range(5):
            for b in range(5):
                if a % 2 == 1 or b % 2 == 1:
                    u[a, b], v[a, b] = _near(extra[k, 0], ref, W), extra[k, 1]
                    k += 1
                else:
                    u[a, b], v[a, b] = _near(samples[iy + a // 2, ix + b // 2, 0], ref, W), \
                        samples[iy + a // 2, ix + b // 2, 1]
        ok = True
        for a in range(2):
            for b in range(2):
                ok = ok and _cell_error(u, v, 2 * a, 2 * b, x5, y5, 2 * b, 2 * a) <= 0.5 * tolerance  # (NaN: no)
        filled[cy[c], cx[c]] = 1 if ok else 0
        if ok:
            for a in range(2):
                for b in range(2):
                    _fill_cell(u, v, 2 * a, 2 * b, x5, y5, 2 * b, 2 * a, W, cx[c] == ncx - 1 and b == 1,
                               cy[c] == ncy - 1 and a == 1, mapx, mapy)


def fill_refined(cy, cx, samples, extra, xs, ys, W, tolerance, mapx, mapy, filled):
    """The cells (cy, cx) ``fill`` marked 2, on their 5 x 5 grids (``samples`` and their 16 more samples
    each, ``extra`` (16 M, 2), in refine_pixels' order): each half cell judged by the same rule on its own
    3 x 3 samples (its error at its edges' midpoints and centre at most tolerance / 2: filled from its
    corners); a cell is filled (filled 1) when all four half cells pass, else left to the exact pixels (0)."""
    run_blocks(_fill_refined_blocks, len(cy), 1, cy, cx, samples, np.ascontiguousarray(extra, dtype=np.float64), xs,
               ys, float(W), float(tolerance), mapx, mapy, filled, min_items=256)


@helper
def _cell_span(c, corners, n):
    """The pixels [lo, hi) of cell c along an axis of n pixels (the last cell holds the last pixel too)."""
    lo, hi = corners[2 * c], corners[2 * c + 2]
    return lo, (n if hi == n - 1 else hi)


@kernel()
def unfilled_pixels(filled, xs, ys, w, h):
    """(x, y) (M,) int64: the pixels of the cells ``fill`` left (filled 0), row by row of cells."""
    ncy, ncx = filled.shape
    m = 0
    for cy in range(ncy):
        y0, y1 = _cell_span(cy, ys, h)
        for cx in range(ncx):
            if filled[cy, cx] == 0:
                x0, x1 = _cell_span(cx, xs, w)
                m += (x1 - x0) * (y1 - y0)
    x, y = np.empty(m, np.int64), np.empty(m, np.int64)
    k = 0
    for cy in range(ncy):
        y0, y1 = _cell_span(cy, ys, h)
        for cx in range(ncx):
            if filled[cy, cx] == 0:
                x0, x1 = _cell_span(cx, xs, w)
                for yy in range(y0, y1):
                    for xx in range(x0, x1):
                        x[k], y[k] = xx, yy
                        k += 1
    return x, y


@kernel(nogil=True)
def scatter(mapx, mapy, x, y, q):
    """mapx[y, x], mapy[y, x] = q (M, 2) (memory-bound: one thread)."""
    for i in range(len(x)):
        mapx[y[i], x[i]], mapy[y[i], x[i]] = q[i, 0], q[i, 1]


@kernel(nogil=True)
def _view_direction_blocks(b0, b1, x, y, equirect, Kinv, R, cos_lon, sin_lon, cos_lat, sin_lat, d):
    for i in range(b0 * DIRECTION_BLOCK, min(len(x), b1 * DIRECTION_BLOCK)):
        d[i, 0], d[i, 1], d[i, 2] = _view_direction(x[i], y[i], equirect, Kinv, R, cos_lon, sin_lon, cos_lat,
                                                    sin_lat)


def view_directions(x, y, equirect, Kinv, R, cos_lon, sin_lon, cos_lat, sin_lat):
    """(N, 3) head-frame unit directions of the view's pixels (x, y) (N,) int."""
    d = np.empty((len(x), 3))
    run_blocks(_view_direction_blocks, len(x), DIRECTION_BLOCK, x, y, equirect, Kinv, R, cos_lon, sin_lon, cos_lat,
               sin_lat, d)
    return d
