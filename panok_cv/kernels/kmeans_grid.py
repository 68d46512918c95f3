"""The ``kmeans-grid`` projection, per point, compiled (numba): the ray-origin offset o(v) and the
direction correction t(v) read bilinearly from the model's lookup table (KMeansGridModel.table:
TABLE_STEP_DEG in longitude and latitude, longitude wrapping, the poles' rows included), the direction
v = normalize(p - o(v)) by fixed-point iteration (``_directions``), the pixel q = pano(v + t(v));
``project`` and ``pose_jacobian`` take room points and the pose, ``unproject`` pixels."""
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


@njit(cache=True, error_model="numpy")
def _directions(p, lo, hi, R, T, x, v, moving, table, n_lon, n_lat, step, tol, max_iterations):
    """x[:m] = the head-frame points R p + T of p[lo:hi] (m = hi - lo), v[:m] their fixed points
    v = normalize(x - o(v)), each iteration over the points still moving (independent lookups overlap in
    the processor)."""
    m = hi - lo
    for j in range(m):
        for k in range(3):
            x[j, k] = R[k, 0] * p[lo + j, 0] + R[k, 1] * p[lo + j, 1] + R[k, 2] * p[lo + j, 2] + T[k]
    for j in range(m):
        r = math.sqrt(x[j, 0] * x[j, 0] + x[j, 1] * x[j, 1] + x[j, 2] * x[j, 2])
        v[j, 0], v[j, 1], v[j, 2] = x[j, 0] / r, x[j, 1] / r, x[j, 2] / r
        moving[j] = True
    for _ in range(max_iterations):
        left = 0
        for j in range(m):
            if not moving[j]:
                continue
            a, b, c, d, wa, wb, wc, wd = _cell(v[j, 0], v[j, 1], v[j, 2], n_lon, n_lat, step)
            g0 = x[j, 0] - _read(table, 3, a, b, c, d, wa, wb, wc, wd)
            g1 = x[j, 1] - _read(table, 4, a, b, c, d, wa, wb, wc, wd)
            g2 = x[j, 2] - _read(table, 5, a, b, c, d, wa, wb, wc, wd)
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


@njit(cache=True, error_model="numpy", inline="always")
def _pixel(s0, s1, s2, W, H):
    return (W * (math.atan2(s0, s2) / (2.0 * math.pi) + 0.5) - 0.5,
            H * (math.atan2(s1, math.sqrt(s0 * s0 + s2 * s2)) / math.pi + 0.5) - 0.5)


@njit(cache=True, error_model="numpy", parallel=True)
def project(p, R, T, table, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(N, 2) pixels of points p (N, 3) whose head-frame points are R p + T, per block of BLOCK points."""
    n = p.shape[0]
    q = np.empty((n, 2))
    n_blocks = (n + BLOCK - 1) // BLOCK
    n_chunks = min(n_blocks, CHUNKS)
    for chunk in prange(n_chunks):
        x, v = np.empty((BLOCK, 3)), np.empty((BLOCK, 3))
        moving = np.empty(BLOCK, np.bool_)
        for block in range(chunk * n_blocks // n_chunks, (chunk + 1) * n_blocks // n_chunks):
            lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
            _directions(p, lo, hi, R, T, x, v, moving, table, n_lon, n_lat, step, tol, max_iterations)
            for j in range(hi - lo):
                a, b, c, d, wa, wb, wc, wd = _cell(v[j, 0], v[j, 1], v[j, 2], n_lon, n_lat, step)
                q[lo + j, 0], q[lo + j, 1] = _pixel(v[j, 0] + _read(table, 0, a, b, c, d, wa, wb, wc, wd),
                                                    v[j, 1] + _read(table, 1, a, b, c, d, wa, wb, wc, wd),
                                                    v[j, 2] + _read(table, 2, a, b, c, d, wa, wb, wc, wd), W, H)
    return q


@njit(cache=True, error_model="numpy", inline="always")
def _cell_slopes(table, m, a, b, c, d, f, g):
    """d/dfu and d/dfv of column m's bilinear value in the cell (a, b, c, d) at (f, g)."""
    return ((1 - g) * (table[b, m] - table[a, m]) + g * (table[d, m] - table[c, m]),
            (1 - f) * (table[c, m] - table[a, m]) + f * (table[d, m] - table[b, m]))


@njit(cache=True, error_model="numpy", inline="always")
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


@njit(cache=True, error_model="numpy", parallel=True)
def pose_jacobian(p, R, T, dR, table, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(q (N, 2), d q / d(rvec, tvec) (N, 2, 6)) of points p (N, 3) (head frame R p + T; dR (3, 3, 3),
    [i, j, k] = dR_ij / dr_k): KMeansGridModel.project_head's analytic chain per point, dq/dp =
    J_pano(v + t) (I + dt/dv) (I + N do/dv)^-1 N, N = (I - v v^T) / |p - o|, with t, o and their slopes
    from the table's bilinear cell, then the pose."""
    n = p.shape[0]
    q = np.empty((n, 2))
    J = np.empty((n, 2, 6))
    n_blocks = (n + BLOCK - 1) // BLOCK
    n_chunks = min(n_blocks, CHUNKS)
    for chunk in prange(n_chunks):
        x, v = np.empty((BLOCK, 3)), np.empty((BLOCK, 3))
        moving = np.empty(BLOCK, np.bool_)
        tv, ov = np.empty((3, 3)), np.empty((3, 3))
        A, B = np.empty((3, 3)), np.empty((3, 3))
        for block in range(chunk * n_blocks // n_chunks, (chunk + 1) * n_blocks // n_chunks):
            lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
            _directions(p, lo, hi, R, T, x, v, moving, table, n_lon, n_lat, step, tol, max_iterations)
            for j in range(hi - lo):
                i = lo + j
                v0, v1, v2 = v[j, 0], v[j, 1], v[j, 2]
                a, b, c, d, wa, wb, wc, wd = _cell(v0, v1, v2, n_lon, n_lat, step)
                s0 = v0 + _read(table, 0, a, b, c, d, wa, wb, wc, wd)
                s1 = v1 + _read(table, 1, a, b, c, d, wa, wb, wc, wd)
                s2 = v2 + _read(table, 2, a, b, c, d, wa, wb, wc, wd)
                g0 = x[j, 0] - _read(table, 3, a, b, c, d, wa, wb, wc, wd)
                g1 = x[j, 1] - _read(table, 4, a, b, c, d, wa, wb, wc, wd)
                g2 = x[j, 2] - _read(table, 5, a, b, c, d, wa, wb, wc, wd)
                gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                q[i, 0], q[i, 1] = _pixel(s0, s1, s2, W, H)
                # the cell coordinates' gradients (|v| = 1) and the slopes of t and o along them
                f, g = wb + wd, wc + wd
                rho2 = v0 * v0 + v2 * v2
                rho = math.sqrt(rho2)
                du = (v2 / (step * rho2), 0.0, -v0 / (step * rho2))
                dv = (-v0 * v1 / (rho * step), rho / step, -v2 * v1 / (rho * step))
                for m in range(3):
                    tu, tvv = _cell_slopes(table, m, a, b, c, d, f, g)
                    ou, ovv = _cell_slopes(table, 3 + m, a, b, c, d, f, g)
                    for k in range(3):
                        tv[m, k] = tu * du[k] + tvv * dv[k]
                        ov[m, k] = ou * du[k] + ovv * dv[k]
                # A = I + N do/dv, B = N; dv/dp = A^-1 B (Cramer, column by column)
                vv = (v0, v1, v2)
                for r in range(3):
                    for k in range(3):
                        B[r, k] = ((1.0 if r == k else 0.0) - vv[r] * vv[k]) / gn
                for r in range(3):
                    for k in range(3):
                        A[r, k] = (1.0 if r == k else 0.0) + B[r, 0] * ov[0, k] + B[r, 1] * ov[1, k] + \
                            B[r, 2] * ov[2, k]
                det = _det3(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2])
                # the panorama pixel's jacobian at s (not unit)
                hxz2 = s0 * s0 + s2 * s2
                hxz = math.sqrt(hxz2)
                rr = hxz2 + s1 * s1
                fu, fv = W / (2.0 * math.pi), H / math.pi
                P = ((fu * s2 / hxz2, 0.0, -fu * s0 / hxz2),
                     (-fv * s0 * s1 / (hxz * rr), fv * hxz / rr, -fv * s2 * s1 / (hxz * rr)))
                for row in range(2):
                    # Jv = P (I + dt/dv)
                    jv0 = P[row][0] * (1.0 + tv[0, 0]) + P[row][1] * tv[1, 0] + P[row][2] * tv[2, 0]
                    jv1 = P[row][0] * tv[0, 1] + P[row][1] * (1.0 + tv[1, 1]) + P[row][2] * tv[2, 1]
                    jv2 = P[row][0] * tv[0, 2] + P[row][1] * tv[1, 2] + P[row][2] * (1.0 + tv[2, 2])
                    # y^T = jv^T A^-1 (solve A^T y = jv), then dq/dp = y^T B
                    y0 = _det3(jv0, A[1, 0], A[2, 0], jv1, A[1, 1], A[2, 1], jv2, A[1, 2], A[2, 2]) / det
                    y1 = _det3(A[0, 0], jv0, A[2, 0], A[0, 1], jv1, A[2, 1], A[0, 2], jv2, A[2, 2]) / det
                    y2 = _det3(A[0, 0], A[1, 0], jv0, A[0, 1], A[1, 1], jv1, A[0, 2], A[1, 2], jv2) / det
                    for k in range(3):
                        J[i, row, 3 + k] = y0 * B[0, k] + y1 * B[1, k] + y2 * B[2, k]
                    for k in range(3):   # dq/dr_k = dq/dp_head (dR_k p)
                        w0 = dR[0, 0, k] * p[i, 0] + dR[0, 1, k] * p[i, 1] + dR[0, 2, k] * p[i, 2]
                        w1 = dR[1, 0, k] * p[i, 0] + dR[1, 1, k] * p[i, 1] + dR[1, 2, k] * p[i, 2]
                        w2 = dR[2, 0, k] * p[i, 0] + dR[2, 1, k] * p[i, 1] + dR[2, 2, k] * p[i, 2]
                        J[i, row, k] = J[i, row, 3] * w0 + J[i, row, 4] * w1 + J[i, row, 5] * w2
    return q, J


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
