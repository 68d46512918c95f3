"""The ``kmeans-grid`` projection, per point, compiled (numba): the ray-origin offset o(v) and the
direction correction t(v) read bilinearly from the model's lookup table (KMeansGridModel.table:
TABLE_STEP_DEG in longitude and latitude, longitude wrapping, the poles' rows included), the direction
v = normalize(p - o(v)) by fixed-point iteration, the pixel q = pano(v + t(v))."""
import math

import numpy as np
from numba import njit, prange

BLOCK = 256   # points per block: each iteration runs over the block's points still moving
CHUNKS = 64   # parallel tasks of a call (each a run of blocks, its scratch allocated once)


@njit(cache=True, error_model="numpy", inline="always")
def _cell(v0, v1, v2, n_lon, n_lat, step):
    """The table cell of unit direction v: its four rows and their bilinear weights."""
    fu = (math.atan2(v0, v2) + math.pi) / step
    fv = (math.atan2(v1, math.sqrt(v0 * v0 + v2 * v2)) + 0.5 * math.pi) / step
    fv = min(max(fv, 0.0), n_lat - 1 - 1e-9)
    i0, j0 = int(math.floor(fu)), int(math.floor(fv))
    f, g = fu - i0, fv - j0
    i0 %= n_lon
    i1 = (i0 + 1) % n_lon
    return (j0 * n_lon + i0, j0 * n_lon + i1, (j0 + 1) * n_lon + i0, (j0 + 1) * n_lon + i1,
            (1 - f) * (1 - g), f * (1 - g), (1 - f) * g, f * g)


@njit(cache=True, error_model="numpy", inline="always")
def _read(table, m, a, b, c, d, wa, wb, wc, wd):
    return wa * table[a, m] + wb * table[b, m] + wc * table[c, m] + wd * table[d, m]


@njit(cache=True, error_model="numpy", inline="always")
def _lookup(v0, v1, v2, table, n_lon, n_lat, step, out):
    """out[:] = the table's six values at unit direction v, bilinear in its cell."""
    a, b, c, d, wa, wb, wc, wd = _cell(v0, v1, v2, n_lon, n_lat, step)
    for m in range(6):
        out[m] = _read(table, m, a, b, c, d, wa, wb, wc, wd)


@njit(cache=True, error_model="numpy", parallel=True)
def project_head(p, table, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(N, 2) pixels of head-frame points p (N, 3). Per block of points, each iteration over the points
    still moving (independent lookups overlap in the processor)."""
    n = p.shape[0]
    q = np.empty((n, 2))
    n_blocks = (n + BLOCK - 1) // BLOCK
    n_chunks = min(n_blocks, CHUNKS)
    for chunk in prange(n_chunks):
        v = np.empty((BLOCK, 3))
        moving = np.empty(BLOCK, np.bool_)
        for block in range(chunk * n_blocks // n_chunks, (chunk + 1) * n_blocks // n_chunks):
            lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
            for j in range(hi - lo):
                x0, x1, x2 = p[lo + j, 0], p[lo + j, 1], p[lo + j, 2]
                r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
                v[j, 0], v[j, 1], v[j, 2] = x0 / r, x1 / r, x2 / r
                moving[j] = True
            for _ in range(max_iterations):
                left = 0
                for j in range(hi - lo):
                    if not moving[j]:
                        continue
                    a, b, c, d, wa, wb, wc, wd = _cell(v[j, 0], v[j, 1], v[j, 2], n_lon, n_lat, step)
                    g0 = p[lo + j, 0] - _read(table, 3, a, b, c, d, wa, wb, wc, wd)
                    g1 = p[lo + j, 1] - _read(table, 4, a, b, c, d, wa, wb, wc, wd)
                    g2 = p[lo + j, 2] - _read(table, 5, a, b, c, d, wa, wb, wc, wd)
                    gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                    n0, n1, n2 = g0 / gn, g1 / gn, g2 / gn
                    moved = max(abs(n0 - v[j, 0]), abs(n1 - v[j, 1]), abs(n2 - v[j, 2]))
                    v[j, 0], v[j, 1], v[j, 2] = n0, n1, n2
                    if moved < tol:
                        moving[j] = False
                    else:
                        left += 1
                if left == 0:
                    break
            for j in range(hi - lo):
                a, b, c, d, wa, wb, wc, wd = _cell(v[j, 0], v[j, 1], v[j, 2], n_lon, n_lat, step)
                s0 = v[j, 0] + _read(table, 0, a, b, c, d, wa, wb, wc, wd)
                s1 = v[j, 1] + _read(table, 1, a, b, c, d, wa, wb, wc, wd)
                s2 = v[j, 2] + _read(table, 2, a, b, c, d, wa, wb, wc, wd)
                q[lo + j, 0] = W * (math.atan2(s0, s2) / (2.0 * math.pi) + 0.5) - 0.5
                q[lo + j, 1] = H * (math.atan2(s1, math.sqrt(s0 * s0 + s2 * s2)) / math.pi + 0.5) - 0.5
    return q


@njit(cache=True, error_model="numpy", parallel=True)
def unproject(q, table, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2): the direction v with
    v + t(v) parallel to the pixel's bearing d (fixed point v = lam d - t(v), |v| = 1), and o(v)."""
    n = q.shape[0]
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    for block in prange((n + BLOCK - 1) // BLOCK):
        val = np.empty(6)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            lon = ((q[i, 0] + 0.5) / W - 0.5) * 2.0 * math.pi
            lat = ((q[i, 1] + 0.5) / H - 0.5) * math.pi
            d0, d1, d2 = math.cos(lat) * math.sin(lon), math.sin(lat), math.cos(lat) * math.cos(lon)
            v0, v1, v2 = d0, d1, d2
            for _ in range(max_iterations):
                _lookup(v0, v1, v2, table, n_lon, n_lat, step, val)
                dt = d0 * val[0] + d1 * val[1] + d2 * val[2]
                lam = dt + math.sqrt(dt * dt - (val[0] * val[0] + val[1] * val[1] + val[2] * val[2]) + 1.0)
                n0, n1, n2 = lam * d0 - val[0], lam * d1 - val[1], lam * d2 - val[2]
                moved = max(abs(n0 - v0), abs(n1 - v1), abs(n2 - v2))
                v0, v1, v2 = n0, n1, n2
                if moved < tol:
                    break
            _lookup(v0, v1, v2, table, n_lon, n_lat, step, val)
            dirs[i, 0], dirs[i, 1], dirs[i, 2] = v0, v1, v2
            origins[i, 0], origins[i, 1], origins[i, 2] = val[3], val[4], val[5]
    return origins, dirs
