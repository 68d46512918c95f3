"""The ``kmeans-grid`` projection, per point, compiled (numba): the ray-origin offset o(v) and the
direction correction t(v) read bilinearly from the model's lookup table (KMeansGridModel.table:
TABLE_STEP_DEG in longitude and latitude, longitude wrapping, the poles' rows included), the direction
v = normalize(p - o(v)) by fixed-point iteration, the pixel q = pano(v + t(v))."""
import math

import numpy as np
from numba import njit, prange

BLOCK = 256


@njit(cache=True, error_model="numpy", inline="always")
def _lookup(v0, v1, v2, table, n_lon, n_lat, step, out):
    """out[:] = the table's six values at unit direction v, bilinear in its cell."""
    fu = (math.atan2(v0, v2) + math.pi) / step
    fv = (math.atan2(v1, math.hypot(v0, v2)) + 0.5 * math.pi) / step
    fv = min(max(fv, 0.0), n_lat - 1 - 1e-9)
    i0, j0 = int(math.floor(fu)), int(math.floor(fv))
    f, g = fu - i0, fv - j0
    i0 %= n_lon
    i1 = (i0 + 1) % n_lon
    a, b, c, d = j0 * n_lon + i0, j0 * n_lon + i1, (j0 + 1) * n_lon + i0, (j0 + 1) * n_lon + i1
    wa, wb, wc, wd = (1 - f) * (1 - g), f * (1 - g), (1 - f) * g, f * g
    for m in range(6):
        out[m] = wa * table[a, m] + wb * table[b, m] + wc * table[c, m] + wd * table[d, m]


@njit(cache=True, error_model="numpy", parallel=True)
def project_head(p, table, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(N, 2) pixels of head-frame points p (N, 3)."""
    n = p.shape[0]
    q = np.empty((n, 2))
    for block in prange((n + BLOCK - 1) // BLOCK):
        val = np.empty(6)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            x0, x1, x2 = p[i, 0], p[i, 1], p[i, 2]
            r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            v0, v1, v2 = x0 / r, x1 / r, x2 / r
            for _ in range(max_iterations):
                _lookup(v0, v1, v2, table, n_lon, n_lat, step, val)
                g0, g1, g2 = x0 - val[3], x1 - val[4], x2 - val[5]
                gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                n0, n1, n2 = g0 / gn, g1 / gn, g2 / gn
                moved = max(abs(n0 - v0), abs(n1 - v1), abs(n2 - v2))
                v0, v1, v2 = n0, n1, n2
                if moved < tol:
                    break
            _lookup(v0, v1, v2, table, n_lon, n_lat, step, val)
            s0, s1, s2 = v0 + val[0], v1 + val[1], v2 + val[2]
            q[i, 0] = W * (math.atan2(s0, s2) / (2.0 * math.pi) + 0.5) - 0.5
            q[i, 1] = H * (math.atan2(s1, math.hypot(s0, s2)) / math.pi + 0.5) - 0.5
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
