"""The ``kmeans-grid`` projection, per point, compiled (numba): the ray-origin offset o(v) and the
direction correction t(v) read bilinearly from the model's lookup table (KMeansGridModel.table:
TABLE_STEP_DEG in longitude and latitude, longitude wrapping, the poles' rows included), here in its
cells' form (``cell_table``: each cell's bilinear polynomial per column, one row a cell), the direction
v = normalize(p - o(v)) (``_directions``), the pixel q = pano(v + t(v)); ``project`` and
``pose_jacobian`` take room points and the pose, ``unproject`` pixels. Both fixed points are solved by
Newton's step in the table's coordinates (``_solve``), stage by stage over blocks of points."""
import math

import numpy as np
from numba import njit

from .elementary import atan2, sincos
from .jit import helper
from .threads import run_blocks

BLOCK = 256   # points per block: each stage of the fixed point runs over the block's points
COEFFICIENTS = 4   # a cell's column m is a + b f + c g + d f g: cells[cell, 4 m: 4 m + 4] = (a, b, c, d)


def cell_table(table, n_lon, n_lat):
    """The lookup table (n_lat * n_lon, columns) as its cells ((n_lat - 1) * n_lon, 4 columns): row
    j * n_lon + i the cell between the nodes (i, j) and (i + 1, j + 1) (longitude wrapping), in it column
    m's bilinear interpolant as a polynomial of the position (f, g) in [0, 1]^2: a = t00, b = t10 - t00,
    c = t01 - t00, d = t11 - t10 - t01 + t00. One cell, one row, one index per point and fewer operations
    than weighting four corners (the same values to rounding)."""
    t = np.asarray(table, dtype=np.float64).reshape(n_lat, n_lon, -1)
    east = np.roll(t, -1, axis=1)
    t00, t10, t01, t11 = t[:-1], east[:-1], t[1:], east[1:]
    cells = np.stack([t00, t10 - t00, t01 - t00, t11 - t10 - t01 + t00], axis=-1)
    return np.ascontiguousarray(cells.reshape((n_lat - 1) * n_lon, -1))


@njit(cache=True, error_model="numpy", inline="always")
def _coordinates(g0, g1, g2, n_lat, step):
    """The table coordinates (fu, fv) of the direction of g (any length): longitude and latitude in table
    steps from (-180, -90) deg, fv clipped into the last row of cells."""
    fu = (atan2(g0, g2) + math.pi) / step
    fv = (atan2(g1, math.sqrt(g0 * g0 + g2 * g2)) + 0.5 * math.pi) / step
    return fu, min(max(fv, 0.0), n_lat - 1 - 1e-9)


@njit(cache=True, error_model="numpy", inline="always")
def _cell(fu, fv, n_lon):
    """The cell at table coordinates (fu, fv) (fu in [-1, n_lon], as _coordinates gives to rounding): its
    row in cell_table and the position (f, g) inside it. The longitude wraps by a compare, not an integer
    division (tens of cycles)."""
    i, j = int(math.floor(fu)), int(math.floor(fv))
    f, g = fu - i, fv - j
    i = i - n_lon if i >= n_lon else i + n_lon if i < 0 else i
    return j * n_lon + i, f, g


@helper
def _value(cells, m, c, f, g):
    k = COEFFICIENTS * m
    return cells[c, k] + cells[c, k + 1] * f + (cells[c, k + 2] + cells[c, k + 3] * f) * g


@helper
def _value_and_slopes(cells, m, c, f, g):
    """Column m's bilinear value in cell c at (f, g) and its d/dfu, d/dfv."""
    k = COEFFICIENTS * m
    a, b, cc, d = cells[c, k], cells[c, k + 1], cells[c, k + 2], cells[c, k + 3]
    slope_v = cc + d * f
    return a + b * f + slope_v * g, b + d * g, slope_v


# Rows of a block's scratch (SCRATCH_ROWS x BLOCK, one column a point: the stages' loops run over
# contiguous rows, which the compiler vectorises). Both fixed points solve F(z) = z for the table
# coordinates z of a direction, F(z) = the coordinates of a vector g(z) read through the table at z: X the
# point (or the pixel's bearing), Z = z, G = g(z), GU / GV = dg/dzu, dg/dzv, FC = F(z), DONE.
X0, X1, X2, ZU, ZV, G0, G1, G2, GU0, GU1, GU2, GV0, GV1, GV2, FU, FV, DONE = range(17)
SCRATCH_ROWS = 17


@helper
def _read_cells(S, m, cells, n_lon, first):
    """Columns first .. first + 2 of the table at z, bilinear in z's cell, with their slopes d/dzu, d/dzv,
    into the rows G, GU, GV of m points: a loop that reads the table (gathers: not vectorised), kept
    apart from the arithmetic after it (_bearings': square root and division, vectorised)."""
    for j in range(m):
        c, f, g = _cell(S[ZU, j], S[ZV, j], n_lon)
        S[G0, j], S[GU0, j], S[GV0, j] = _value_and_slopes(cells, first, c, f, g)
        S[G1, j], S[GU1, j], S[GV1, j] = _value_and_slopes(cells, first + 1, c, f, g)
        S[G2, j], S[GU2, j], S[GV2, j] = _value_and_slopes(cells, first + 2, c, f, g)


@helper
def _origins(S, m, cells, n_lon):
    """Projection's g: g(z) = x - o(z) (o bilinear in the table cell at z) and its slopes, for m points."""
    for j in range(m):   # (little arithmetic: in the loop that reads the table)
        c, f, g = _cell(S[ZU, j], S[ZV, j], n_lon)
        o0, ou0, ov0 = _value_and_slopes(cells, 3, c, f, g)
        o1, ou1, ov1 = _value_and_slopes(cells, 4, c, f, g)
        o2, ou2, ov2 = _value_and_slopes(cells, 5, c, f, g)
        S[G0, j], S[G1, j], S[G2, j] = S[X0, j] - o0, S[X1, j] - o1, S[X2, j] - o2
        S[GU0, j], S[GU1, j], S[GU2, j] = -ou0, -ou1, -ou2
        S[GV0, j], S[GV1, j], S[GV2, j] = -ov0, -ov1, -ov2


@helper
def _bearings(S, m, cells, n_lon):
    """Unprojection's g: the unit g(z) = lam d - t(z) with g + t(z) parallel to the pixel's bearing d
    (lam = d.t + sqrt((d.t)^2 - |t|^2 + 1)), and its slopes, for m pixels."""
    _read_cells(S, m, cells, n_lon, 0)
    for j in range(m):
        t0, t1, t2 = S[G0, j], S[G1, j], S[G2, j]
        tu0, tu1, tu2 = S[GU0, j], S[GU1, j], S[GU2, j]
        tv0, tv1, tv2 = S[GV0, j], S[GV1, j], S[GV2, j]
        d0, d1, d2 = S[X0, j], S[X1, j], S[X2, j]
        dt = d0 * t0 + d1 * t1 + d2 * t2
        root = math.sqrt(dt * dt - (t0 * t0 + t1 * t1 + t2 * t2) + 1.0)
        lam = dt + root
        S[G0, j], S[G1, j], S[G2, j] = lam * d0 - t0, lam * d1 - t1, lam * d2 - t2
        # dlam/dt = d + (dt d - t) / root; dg/dz = d (dlam/dt . dt/dz) - dt/dz
        inv = 1.0 / root
        l0, l1, l2 = d0 + (dt * d0 - t0) * inv, d1 + (dt * d1 - t1) * inv, d2 + (dt * d2 - t2) * inv
        lu, lv = l0 * tu0 + l1 * tu1 + l2 * tu2, l0 * tv0 + l1 * tv1 + l2 * tv2
        S[GU0, j], S[GU1, j], S[GU2, j] = lu * d0 - tu0, lu * d1 - tu1, lu * d2 - tu2
        S[GV0, j], S[GV1, j], S[GV2, j] = lv * d0 - tv0, lv * d1 - tv1, lv * d2 - tv2


@helper
def _newton_step(S, m, n_lon, n_lat, step, tol):
    """Stage: F(z) = the coordinates of g(z); a point with |F(z) - z| < tol (as an angle) is done (its z,
    hence its g and F, frozen), the others take Newton's step (I - dF/dz) dz = F(z) - z, dF/dz =
    dF/dg dg/dz. Returns how many are not done."""
    left = 0
    for j in range(m):
        g0, g1, g2 = S[G0, j], S[G1, j], S[G2, j]
        fu, fv = _coordinates(g0, g1, g2, n_lat, step)
        S[FU, j], S[FV, j] = fu, fv
        zu, zv = S[ZU, j], S[ZV, j]
        ru, rv = fu - zu, fv - zv
        ru -= n_lon * np.floor(ru / n_lon + 0.5)          # longitude wraps
        rho2 = g0 * g0 + g2 * g2
        gg = rho2 + g1 * g1
        rho = math.sqrt(rho2)
        done = (S[DONE, j] > 0.0) | (max(abs(ru) * rho / math.sqrt(gg), abs(rv)) * step < tol)
        su, sv = 1.0 / (rho2 * step), 1.0 / (gg * rho * step)
        j00 = su * (g2 * S[GU0, j] - g0 * S[GU2, j])
        j01 = su * (g2 * S[GV0, j] - g0 * S[GV2, j])
        j10 = sv * (-g0 * g1 * S[GU0, j] + rho2 * S[GU1, j] - g2 * g1 * S[GU2, j])
        j11 = sv * (-g0 * g1 * S[GV0, j] + rho2 * S[GV1, j] - g2 * g1 * S[GV2, j])
        det = (1.0 - j00) * (1.0 - j11) - j01 * j10
        newton = abs(det) > 0.5                             # else (never seen) the plain step z <- F(z)
        du = ((1.0 - j11) * ru + j01 * rv) / det if newton else ru
        dv = (j10 * ru + (1.0 - j00) * rv) / det if newton else rv
        zu_new = zu + du
        zu_new -= n_lon * np.floor(zu_new / n_lon)
        S[ZU, j] = zu if done else zu_new
        S[ZV, j] = zv if done else min(max(zv + dv, 0.0), n_lat - 1 - 1e-9)
        S[DONE, j] = 1.0 if done else 0.0
        left += 0 if done else 1
    return left


@helper
def _solve(S, m, bearings, cells, n_lon, n_lat, step, tol, max_iterations):
    """F(z) = z for the block's m columns from z = the coordinates of X (the projection's g: _origins,
    the unprojection's: _bearings). Newton's step with the cell's slopes: 3-4 evaluations where the plain
    iteration z <- F(z) takes 7-10 (it contracts by |dg/dz| / |g|); the same fixed point. Each column's
    steps depend on that column alone: the answer does not depend on the block's other points."""
    for j in range(m):
        S[ZU, j], S[ZV, j] = _coordinates(S[X0, j], S[X1, j], S[X2, j], n_lat, step)
        S[DONE, j] = 0.0
    for _ in range(max(1, max_iterations)):   # one evaluation at least: it sets G and F
        if bearings:
            _bearings(S, m, cells, n_lon)
        else:
            _origins(S, m, cells, n_lon)
        if _newton_step(S, m, n_lon, n_lat, step, tol) == 0:
            break


@helper
def _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations):
    """For the points p[lo:hi] (head frame x = R p + T, into S[X0:X2]): the direction v =
    normalize(x - o(v)) to |v_new - v| < tol, as g = x - o(v) (S[G0:G2]: v = g / |g|) and the table
    coordinates of v (S[FU], S[FV]) (_solve)."""
    for j in range(hi - lo):
        for k in range(3):
            S[X0 + k, j] = R[k, 0] * p[lo + j, 0] + R[k, 1] * p[lo + j, 1] + R[k, 2] * p[lo + j, 2] + T[k]
    _solve(S, hi - lo, False, cells, n_lon, n_lat, step, tol, max_iterations)


@njit(cache=True, error_model="numpy", inline="always")
def _pixel(s0, s1, s2, W, H):
    return (W * (atan2(s0, s2) / (2.0 * math.pi) + 0.5) - 0.5,
            H * (atan2(s1, math.sqrt(s0 * s0 + s2 * s2)) / math.pi + 0.5) - 0.5)


@njit(cache=True, error_model="numpy", nogil=True)
def _project_blocks(b0, b1, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q):
    """project's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = p.shape[0]
    S = np.empty((SCRATCH_ROWS, BLOCK))
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(hi - lo):   # s = v + t(v) (into S[X0:X2])
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            r = math.sqrt(S[G0, j] * S[G0, j] + S[G1, j] * S[G1, j] + S[G2, j] * S[G2, j])
            for k in range(3):
                S[X0 + k, j] = S[G0 + k, j] / r + _value(cells, k, c, f, g)
        for j in range(hi - lo):   # the pixels into two rows (a loop that vectorises), then out
            S[FU, j], S[FV, j] = _pixel(S[X0, j], S[X1, j], S[X2, j], W, H)
        for j in range(hi - lo):
            q[lo + j, 0], q[lo + j, 1] = S[FU, j], S[FV, j]


def project(p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(N, 2) pixels of points p (N, 3) whose head-frame points are R p + T, per block of BLOCK points."""
    n = p.shape[0]
    q = np.empty((n, 2))
    run_blocks(_project_blocks, n, BLOCK, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q)
    return q


@njit(cache=True, error_model="numpy", inline="always")
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


@njit(cache=True, error_model="numpy", nogil=True)
def _pose_jacobian_blocks(b0, b1, p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q, J):
    """pose_jacobian's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = p.shape[0]
    S = np.empty((SCRATCH_ROWS, BLOCK))
    tv, ov = np.empty((3, 3)), np.empty((3, 3))
    t_at, o_at = np.empty(3), np.empty(3)
    A, B, Ai, Wk = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(hi - lo):
            i = lo + j
            r = math.sqrt(S[G0, j] * S[G0, j] + S[G1, j] * S[G1, j] + S[G2, j] * S[G2, j])
            v0, v1, v2 = S[G0, j] / r, S[G1, j] / r, S[G2, j] / r
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            # the cell coordinates' gradients (|v| = 1); t, o and their slopes along them in the cell
            rho2 = v0 * v0 + v2 * v2
            rho = math.sqrt(rho2)
            du = (v2 / (step * rho2), 0.0, -v0 / (step * rho2))
            dv = (-v0 * v1 / (rho * step), rho / step, -v2 * v1 / (rho * step))
            for m in range(3):
                t_at[m], tu, tvv = _value_and_slopes(cells, m, c, f, g)
                o_at[m], ou, ovv = _value_and_slopes(cells, 3 + m, c, f, g)
                for k in range(3):
                    tv[m, k] = tu * du[k] + tvv * dv[k]
                    ov[m, k] = ou * du[k] + ovv * dv[k]
            s0, s1, s2 = v0 + t_at[0], v1 + t_at[1], v2 + t_at[2]
            g0, g1, g2 = S[X0, j] - o_at[0], S[X1, j] - o_at[1], S[X2, j] - o_at[2]
            gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            S[GU0, j], S[GU1, j], S[GU2, j] = s0, s1, s2       # the pixel after the loop (the slopes' rows)
            # A = I + N do/dv, B = N; dv/dp = A^-1 B (Cramer, column by column)
            vv = (v0, v1, v2)
            for r in range(3):
                for k in range(3):
                    B[r, k] = ((1.0 if r == k else 0.0) - vv[r] * vv[k]) / gn
            for r in range(3):
                for k in range(3):
                    A[r, k] = (1.0 if r == k else 0.0) + B[r, 0] * ov[0, k] + B[r, 1] * ov[1, k] + \
                        B[r, 2] * ov[2, k]
            # A^-1 once (its adjugate over its determinant) for both pixel rows
            det = _det3(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2])
            for r in range(3):
                r1, r2 = (r + 1) % 3, (r + 2) % 3
                for k in range(3):
                    k1, k2 = (k + 1) % 3, (k + 2) % 3
                    Ai[k, r] = (A[r1, k1] * A[r2, k2] - A[r1, k2] * A[r2, k1]) / det
            for k in range(3):   # dR_k p, for dq/dr_k = dq/dp_head (dR_k p)
                for e in range(3):
                    Wk[k, e] = dR[e, 0, k] * p[i, 0] + dR[e, 1, k] * p[i, 1] + dR[e, 2, k] * p[i, 2]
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
                # y^T = jv^T A^-1, then dq/dp = y^T B
                y0 = jv0 * Ai[0, 0] + jv1 * Ai[1, 0] + jv2 * Ai[2, 0]
                y1 = jv0 * Ai[0, 1] + jv1 * Ai[1, 1] + jv2 * Ai[2, 1]
                y2 = jv0 * Ai[0, 2] + jv1 * Ai[1, 2] + jv2 * Ai[2, 2]
                for k in range(3):
                    J[i, row, 3 + k] = y0 * B[0, k] + y1 * B[1, k] + y2 * B[2, k]
                for k in range(3):
                    J[i, row, k] = J[i, row, 3] * Wk[k, 0] + J[i, row, 4] * Wk[k, 1] + J[i, row, 5] * Wk[k, 2]
        for j in range(hi - lo):   # the pixels of s into two rows (a loop that vectorises), then out
            S[FU, j], S[FV, j] = _pixel(S[GU0, j], S[GU1, j], S[GU2, j], W, H)
        for j in range(hi - lo):
            q[lo + j, 0], q[lo + j, 1] = S[FU, j], S[FV, j]


def pose_jacobian(p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(q (N, 2), d q / d(rvec, tvec) (N, 2, 6)) of points p (N, 3) (head frame R p + T; dR (3, 3, 3),
    [i, j, k] = dR_ij / dr_k): KMeansGridModel.project_head's analytic chain per point, dq/dp =
    J_pano(v + t) (I + dt/dv) (I + N do/dv)^-1 N, N = (I - v v^T) / |p - o|, with t, o and their slopes
    from the table's bilinear cell, then the pose."""
    n = p.shape[0]
    q = np.empty((n, 2))
    J = np.empty((n, 2, 6))
    run_blocks(_pose_jacobian_blocks, n, BLOCK, p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q, J)
    return q, J


@njit(cache=True, error_model="numpy", nogil=True)
def _unproject_blocks(b0, b1, q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, origins, dirs):
    """unproject's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = q.shape[0]
    S = np.empty((SCRATCH_ROWS, BLOCK))
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        for j in range(hi - lo):   # the pixels into two rows, then their bearings (a loop that vectorises)
            S[FU, j], S[FV, j] = q[lo + j, 0], q[lo + j, 1]
        for j in range(hi - lo):
            lon = ((S[FU, j] + 0.5) / W - 0.5) * 2.0 * math.pi
            lat = ((S[FV, j] + 0.5) / H - 0.5) * math.pi
            s_lon, c_lon = sincos(lon)
            s_lat, c_lat = sincos(lat)
            S[X0, j], S[X1, j], S[X2, j] = c_lat * s_lon, s_lat, c_lat * c_lon
        _solve(S, hi - lo, True, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(hi - lo):
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            for k in range(3):
                dirs[lo + j, k] = S[G0 + k, j]
                origins[lo + j, k] = _value(cells, 3 + k, c, f, g)


def unproject(q, cells, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2): the direction v with
    v + t(v) parallel to the pixel's bearing d (v = lam d - t(v), |v| = 1: _bearings, _solve), and o(v)."""
    n = q.shape[0]
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    run_blocks(_unproject_blocks, n, BLOCK, q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, origins, dirs)
    return origins, dirs
