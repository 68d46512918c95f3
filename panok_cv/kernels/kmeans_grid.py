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

from . import pano
from .elementary import atan2
from .jit import helper, prefetch, scratch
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
# ORDER: the point's column in the block (_solve moves the points not yet done to the front).
X0, X1, X2, ZU, ZV, G0, G1, G2, GU0, GU1, GU2, GV0, GV1, GV2, FU, FV, DONE, ORDER = range(18)
SCRATCH_ROWS = 18


@helper
def _prefetch_cells(S, m, cells, n_lon):
    """The cache lines of the m points' cells at z asked for at once, ahead of the loop that reads them (a
    cell's row is 192 bytes: three or four lines). Read one point after another, a table that is not in
    the caches (12.4 MB; at random) costs a miss at a time."""
    for j in range(m):
        c = _cell(S[ZU, j], S[ZV, j], n_lon)[0]
        for k in range(0, cells.shape[1], 8):
            prefetch(cells, (c, k))
        prefetch(cells, (c, cells.shape[1] - 1))


@helper
def _read_cells(S, m, cells, n_lon, first):
    """Columns first .. first + 2 of the table at z, bilinear in z's cell, with their slopes d/dzu, d/dzv,
    into the rows G, GU, GV of m points: a loop that reads the table (gathers: not vectorised), kept
    apart from the arithmetic after it (_bearings': square root and division, vectorised)."""
    _prefetch_cells(S, m, cells, n_lon)
    for j in range(m):
        c, f, g = _cell(S[ZU, j], S[ZV, j], n_lon)
        S[G0, j], S[GU0, j], S[GV0, j] = _value_and_slopes(cells, first, c, f, g)
        S[G1, j], S[GU1, j], S[GV1, j] = _value_and_slopes(cells, first + 1, c, f, g)
        S[G2, j], S[GU2, j], S[GV2, j] = _value_and_slopes(cells, first + 2, c, f, g)


@helper
def _origins(S, m, cells, n_lon):
    """Projection's g: g(z) = x - o(z) (o bilinear in the table cell at z) and its slopes, for m points."""
    _prefetch_cells(S, m, cells, n_lon)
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
def _swap_columns(S, a, b):
    for r in range(SCRATCH_ROWS):
        S[r, a], S[r, b] = S[r, b], S[r, a]


@helper
def _compact(S, active):
    """The columns 0 .. active - 1 not done moved to the front (in their order), the done ones after
    them; returns how many are not done."""
    w = 0
    for c in range(active):
        if S[DONE, c] == 0.0:
            if c != w:
                _swap_columns(S, c, w)
            w += 1
    return w


@helper
def _solve(S, m, bearings, cells, n_lon, n_lat, step, tol, max_iterations):
    """F(z) = z for the block's m columns from z = the coordinates of X (the projection's g: _origins,
    the unprojection's: _bearings). Newton's step with the cell's slopes: 3-4 evaluations where the plain
    iteration z <- F(z) takes 7-10 (it contracts by |dg/dz| / |g|); the same fixed point. After each step
    the columns not yet done move to the front and only they are evaluated again (after the third
    evaluation 96 % of the bundled model's pixels are done: a fourth over the whole block cost 13 ns a
    pixel), and at the end every column goes back to its place. Each column's steps depend on that column
    alone: the answer does not depend on the block's other points."""
    for j in range(m):
        S[ZU, j], S[ZV, j] = _coordinates(S[X0, j], S[X1, j], S[X2, j], n_lat, step)
        S[DONE, j], S[ORDER, j] = 0.0, j
    active = m
    for _ in range(max(1, max_iterations)):   # one evaluation at least: it sets G and F
        if bearings:
            _bearings(S, active, cells, n_lon)
        else:
            _origins(S, active, cells, n_lon)
        left = _newton_step(S, active, n_lon, n_lat, step, tol)
        if left == 0:
            break
        if left < active:
            active = _compact(S, active)
    for c in range(m):
        while S[ORDER, c] != c:
            _swap_columns(S, c, int(S[ORDER, c]))


@helper
def _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations):
    """For the points p[lo:hi] (head frame x = R p + T, into S[X0:X2]): the direction v =
    normalize(x - o(v)) to |v_new - v| < tol, as g = x - o(v) (S[G0:G2]: v = g / |g|) and the table
    coordinates of v (S[FU], S[FV]) (_solve)."""
    pb = p[lo:hi]   # the block as a view, indexed from 0 (docs/kernels.md: an index lo + j stays scalar)
    for j in range(hi - lo):
        for k in range(3):
            S[X0 + k, j] = R[k, 0] * pb[j, 0] + R[k, 1] * pb[j, 1] + R[k, 2] * pb[j, 2] + T[k]
    _solve(S, hi - lo, False, cells, n_lon, n_lat, step, tol, max_iterations)


@njit(cache=True, error_model="numpy", nogil=True)
def _project_blocks(b0, b1, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q):
    """project's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = p.shape[0]
    S = scratch(SCRATCH_ROWS, BLOCK)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        qb = q[lo:hi]
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(hi - lo):   # s = v + t(v) (into S[X0:X2])
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            r = math.sqrt(S[G0, j] * S[G0, j] + S[G1, j] * S[G1, j] + S[G2, j] * S[G2, j])
            for k in range(3):
                S[X0 + k, j] = S[G0 + k, j] / r + _value(cells, k, c, f, g)
        for j in range(hi - lo):   # the pixels into two rows (a loop that vectorises), then out
            S[FU, j], S[FV, j] = pano.pixel(S[X0, j], S[X1, j], S[X2, j], W, H)
        for j in range(hi - lo):
            qb[j, 0], qb[j, 1] = S[FU, j], S[FV, j]


def project(p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(N, 2) pixels of points p (N, 3) whose head-frame points are R p + T, per block of BLOCK points."""
    n = p.shape[0]
    q = np.empty((n, 2))
    run_blocks(_project_blocks, n, BLOCK, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q)
    return q


# Rows of the pose jacobian's second scratch (CHAIN_ROWS x BLOCK, one column a point): what its chain
# reads (t, o and their slopes in the cell at the fixed point, the room point, g = x - o) and what it
# writes (s = v + t, dq/d(rvec, tvec)). The chain's loop reads and writes this one array only: so the
# compiler vectorises it (with the room points or the first scratch in it too, it cannot prove the
# accesses apart and runs the ~350 operations a point one by one: 1.6x the whole kernel's time).
TABLE_AT = 0            # 18 rows: table column c's value, d/dfu, d/dfv at 3 c .. 3 c + 2 (t: c = 0..2, o: 3..5)
POINT_AT = 18           # 3 rows: the room point p
GAP_AT = 21             # 3 rows: g = x - o(v)
SUM_AT = 24             # 3 rows: s = v + t(v)
JAC_AT = 27             # 12 rows: dq/d(rvec, tvec), row u then row v
CHAIN_ROWS = 39


@njit(cache=True, error_model="numpy", inline="always")
def _along(a, b, du0, du2, dv0, dv1, dv2):
    """A table column's gradient along v from its slopes a = d/dfu, b = d/dfv (rows 3 c + 1, 3 c + 2 of
    the table's reads): a du + b dv, du = (du0, 0, du2)."""
    return a * du0 + b * dv0, b * dv1, a * du2 + b * dv2


@njit(cache=True, error_model="numpy", nogil=True)
def _pose_jacobian_blocks(b0, b1, p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, q, J):
    """pose_jacobian's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks), stage by
    stage over each block's points: the fixed point, the table at it (gathers), the chain (vectorised),
    the pixels."""
    n = p.shape[0]
    S = scratch(SCRATCH_ROWS, BLOCK)
    D = scratch(CHAIN_ROWS, BLOCK)
    fu, fv = W / (2.0 * math.pi), H / math.pi
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        m = hi - lo
        pb, qb, Jb = p[lo:hi], q[lo:hi], J[lo:hi]
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(m):
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            for col in range(6):
                k = TABLE_AT + 3 * col
                D[k, j], D[k + 1, j], D[k + 2, j] = _value_and_slopes(cells, col, c, f, g)
            for e in range(3):
                D[POINT_AT + e, j], D[GAP_AT + e, j] = pb[j, e], S[G0 + e, j]
        # point j's chain, written in the loop (a helper call, not inlined, would keep it point by point):
        # dq/dp = J_pano(s) (I + dt/dv) (I + N do/dv)^-1 N, N = (I - v v^T) / |g|, v = g / |g|, s = v + t;
        # then the pose: dq/dtvec = dq/dp, dq/drvec_k = dq/dp (dR_k p). Scalars only (registers)
        for j in range(m):
            g0, g1, g2 = D[GAP_AT, j], D[GAP_AT + 1, j], D[GAP_AT + 2, j]
            ig = 1.0 / math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            v0, v1, v2 = g0 * ig, g1 * ig, g2 * ig
            # the cell coordinates' gradients (|v| = 1), then t's (T) and o's (O) jacobians along v
            rho2 = v0 * v0 + v2 * v2
            rho = math.sqrt(rho2)
            a_u = 1.0 / (step * rho2)
            du0, du2 = v2 * a_u, -v0 * a_u
            a_v = v1 / (rho * step)
            dv0, dv1, dv2 = -v0 * a_v, rho / step, -v2 * a_v
            k = TABLE_AT
            T00, T01, T02 = _along(D[k + 1, j], D[k + 2, j], du0, du2, dv0, dv1, dv2)
            T10, T11, T12 = _along(D[k + 4, j], D[k + 5, j], du0, du2, dv0, dv1, dv2)
            T20, T21, T22 = _along(D[k + 7, j], D[k + 8, j], du0, du2, dv0, dv1, dv2)
            O00, O01, O02 = _along(D[k + 10, j], D[k + 11, j], du0, du2, dv0, dv1, dv2)
            O10, O11, O12 = _along(D[k + 13, j], D[k + 14, j], du0, du2, dv0, dv1, dv2)
            O20, O21, O22 = _along(D[k + 16, j], D[k + 17, j], du0, du2, dv0, dv1, dv2)
            s0, s1, s2 = v0 + D[k, j], v1 + D[k + 3, j], v2 + D[k + 6, j]
            D[SUM_AT, j], D[SUM_AT + 1, j], D[SUM_AT + 2, j] = s0, s1, s2
            # A = I + N do/dv, N do/dv = (O - v (O^T v)^T) / |g|; y = A^-T jv below by its adjugate
            w0, w1, w2 = O00 * v0 + O10 * v1 + O20 * v2, O01 * v0 + O11 * v1 + O21 * v2, O02 * v0 + O12 * v1 + O22 * v2
            A00, A01, A02 = 1.0 + (O00 - v0 * w0) * ig, (O01 - v0 * w1) * ig, (O02 - v0 * w2) * ig
            A10, A11, A12 = (O10 - v1 * w0) * ig, 1.0 + (O11 - v1 * w1) * ig, (O12 - v1 * w2) * ig
            A20, A21, A22 = (O20 - v2 * w0) * ig, (O21 - v2 * w1) * ig, 1.0 + (O22 - v2 * w2) * ig
            C00, C01, C02 = A11 * A22 - A12 * A21, A12 * A20 - A10 * A22, A10 * A21 - A11 * A20   # cofactors
            C10, C11, C12 = A02 * A21 - A01 * A22, A00 * A22 - A02 * A20, A01 * A20 - A00 * A21
            C20, C21, C22 = A01 * A12 - A02 * A11, A02 * A10 - A00 * A12, A00 * A11 - A01 * A10
            idet = 1.0 / (A00 * C00 + A01 * C01 + A02 * C02)
            # the panorama pixel's jacobian at s (not unit): rows (pu0, 0, pu2) and (pv0, pv1, pv2)
            hxz2 = s0 * s0 + s2 * s2
            hxz = math.sqrt(hxz2)
            a_p = fv / (hxz * (hxz2 + s1 * s1))
            pu0, pu2 = fu * s2 / hxz2, -fu * s0 / hxz2
            pv0, pv1, pv2 = -s0 * s1 * a_p, hxz2 * a_p, -s2 * s1 * a_p
            # dR_k p (column k), for dq/drvec_k
            P0, P1, P2 = D[POINT_AT, j], D[POINT_AT + 1, j], D[POINT_AT + 2, j]
            r00 = dR[0, 0, 0] * P0 + dR[0, 1, 0] * P1 + dR[0, 2, 0] * P2
            r01 = dR[1, 0, 0] * P0 + dR[1, 1, 0] * P1 + dR[1, 2, 0] * P2
            r02 = dR[2, 0, 0] * P0 + dR[2, 1, 0] * P1 + dR[2, 2, 0] * P2
            r10 = dR[0, 0, 1] * P0 + dR[0, 1, 1] * P1 + dR[0, 2, 1] * P2
            r11 = dR[1, 0, 1] * P0 + dR[1, 1, 1] * P1 + dR[1, 2, 1] * P2
            r12 = dR[2, 0, 1] * P0 + dR[2, 1, 1] * P1 + dR[2, 2, 1] * P2
            r20 = dR[0, 0, 2] * P0 + dR[0, 1, 2] * P1 + dR[0, 2, 2] * P2
            r21 = dR[1, 0, 2] * P0 + dR[1, 1, 2] * P1 + dR[1, 2, 2] * P2
            r22 = dR[2, 0, 2] * P0 + dR[2, 1, 2] * P1 + dR[2, 2, 2] * P2
            for row in range(2):
                x0, x2 = (pu0, pu2) if row == 0 else (pv0, pv2)
                x1 = 0.0 if row == 0 else pv1
                # jv = (I + dt/dv)^T x; y = A^-T jv = C jv / det (C the cofactors); dq/dp = N y
                jv0 = x0 * (1.0 + T00) + x1 * T10 + x2 * T20
                jv1 = x0 * T01 + x1 * (1.0 + T11) + x2 * T21
                jv2 = x0 * T02 + x1 * T12 + x2 * (1.0 + T22)
                y0 = (C00 * jv0 + C01 * jv1 + C02 * jv2) * idet
                y1 = (C10 * jv0 + C11 * jv1 + C12 * jv2) * idet
                y2 = (C20 * jv0 + C21 * jv1 + C22 * jv2) * idet
                vy = v0 * y0 + v1 * y1 + v2 * y2
                e0, e1, e2 = (y0 - v0 * vy) * ig, (y1 - v1 * vy) * ig, (y2 - v2 * vy) * ig
                o = JAC_AT + 6 * row
                D[o, j] = e0 * r00 + e1 * r01 + e2 * r02
                D[o + 1, j] = e0 * r10 + e1 * r11 + e2 * r12
                D[o + 2, j] = e0 * r20 + e1 * r21 + e2 * r22
                D[o + 3, j], D[o + 4, j], D[o + 5, j] = e0, e1, e2
        for j in range(m):   # the pixels of s into two rows (a loop that vectorises), then out
            S[FU, j], S[FV, j] = pano.pixel(D[SUM_AT, j], D[SUM_AT + 1, j], D[SUM_AT + 2, j], W, H)
        for j in range(m):
            qb[j, 0], qb[j, 1] = S[FU, j], S[FV, j]
            for e in range(6):
                Jb[j, 0, e], Jb[j, 1, e] = D[JAC_AT + e, j], D[JAC_AT + 6 + e, j]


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
    S = scratch(SCRATCH_ROWS, BLOCK)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        qb, ob, db = q[lo:hi], origins[lo:hi], dirs[lo:hi]
        for j in range(hi - lo):   # the pixels into two rows, then their bearings (a loop that vectorises)
            S[FU, j], S[FV, j] = qb[j, 0], qb[j, 1]
        for j in range(hi - lo):
            S[X0, j], S[X1, j], S[X2, j] = pano.direction(S[FU, j], S[FV, j], W, H)
        _solve(S, hi - lo, True, cells, n_lon, n_lat, step, tol, max_iterations)
        for j in range(hi - lo):
            c, f, g = _cell(S[FU, j], S[FV, j], n_lon)
            for k in range(3):
                db[j, k] = S[G0 + k, j]
                ob[j, k] = _value(cells, 3 + k, c, f, g)


def unproject(q, cells, n_lon, n_lat, step, W, H, tol, max_iterations):
    """(origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2): the direction v with
    v + t(v) parallel to the pixel's bearing d (v = lam d - t(v), |v| = 1: _bearings, _solve), and o(v)."""
    n = q.shape[0]
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    run_blocks(_unproject_blocks, n, BLOCK, q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, origins, dirs)
    return origins, dirs
