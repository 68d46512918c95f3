"""The ``kmeans-grid`` projection, per point, compiled (numba): the ray-origin offset o(v) and the
direction correction t(v) read bilinearly from the model's lookup table (KMeansGridModel.table:
TABLE_STEP_DEG in longitude and latitude, longitude wrapping, the poles' rows included), here in its
cells' form (``cell_table``: each cell's bilinear polynomial per column, one row a cell), the direction
v = normalize(p - o(v)) (``_directions``), the pixel q = pano(v + t(v)); ``project`` and ``jacobian``
(the pose's columns, or all) take room points and the pose, ``unproject`` pixels. Both fixed points are
solved by Newton's step in the table's coordinates (``_solve``), stage by stage over blocks of points."""
import math

import numpy as np

from . import pano
from .elementary import atan2, exp
from .jit import helper, kernel, prefetch, scratch
from .pose import projectable
from .threads import run_blocks

BLOCK = 512   # points per block: each stage of the fixed point runs over the block's points (256: 1-7 % slower, 1024 no faster)
COEFFICIENTS = 4   # a cell's column m is a + b f + c g + d f g: cells[cell, 4 m: 4 m + 4] = (a, b, c, d)
COLUMNS = 6        # the table's columns: t (3), then o (3)
NO_CELLS = np.empty((0, COEFFICIENTS * COLUMNS))   # the cells of a call without the table: from the nodes
NO_STARTS = np.empty((0, COEFFICIENTS * 2), dtype=np.float32)   # an unprojection without start offsets (start_cells)


def cell_table(table, n_lon, n_lat):
    """The lookup table (n_lat * n_lon, columns) as its cells ((n_lat - 1) * n_lon, 4 columns): row
    j * n_lon + i the cell between the nodes (i, j) and (i + 1, j + 1) (longitude wrapping), in it column
    m's bilinear interpolant as a polynomial of the position (f, g) in [0, 1]^2: a = t00, b = t10 - t00,
    c = t01 - t00, d = t11 - t10 - t01 + t00. One cell, one row, one index per point and fewer operations
    than weighting four corners (the same values to rounding). Its rows start at cache lines (64 bytes):
    a row of 192 bytes is then three lines, not four (numpy's large arrays start 16 bytes past one)."""
    t = np.asarray(table, dtype=np.float64).reshape(n_lat, n_lon, -1)
    east = np.roll(t, -1, axis=1)
    t00, t10, t01, t11 = t[:-1], east[:-1], t[1:], east[1:]
    cells = np.stack([t00, t10 - t00, t01 - t00, t11 - t10 - t01 + t00], axis=-1).reshape((n_lat - 1) * n_lon, -1)
    return line_aligned(cells)


def line_aligned(a, line=64):
    """A C-contiguous copy of a whose first element starts at a multiple of line bytes."""
    buffer = np.empty(a.nbytes + line, dtype=np.uint8)
    start = -buffer.ctypes.data % line
    out = buffer[start:start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


@kernel(inline="always")
def _coordinates(g0, g1, g2, n_lat, per_step):
    """The table coordinates (fu, fv) of the direction of g (any length): longitude and latitude in table
    steps (per_step = 1 / the step) from (-180, -90) deg, fv clipped into the last row of cells."""
    fu = (atan2(g0, g2) + math.pi) * per_step
    fv = (atan2(g1, math.sqrt(g0 * g0 + g2 * g2)) + 0.5 * math.pi) * per_step
    return fu, min(max(fv, 0.0), n_lat - 1 - 1e-9)


@kernel(inline="always")
def _cell(fu, fv, n_lon, n_lat):
    """The cell at table coordinates (fu, fv) (fu in [-1, n_lon], as _coordinates gives to rounding): its
    row in cell_table and the position (f, g) inside it. The longitude wraps by a compare, not an integer
    division (tens of cycles). Whatever the coordinates (NaN, far off), the row is one of the table's:
    the indices are clamped, as a memory read must be."""
    i, j = int(math.floor(fu)), int(math.floor(fv))
    f, g = fu - i, fv - j
    i = i - n_lon if i >= n_lon else i + n_lon if i < 0 else i
    return min(max(j, 0), n_lat - 2) * n_lon + min(max(i, 0), n_lon - 1), f, g


@helper
def _value(cells, m, c, f, g):
    k = COEFFICIENTS * m
    return cells[c, k] + cells[c, k + 1] * f + (cells[c, k + 2] + cells[c, k + 3] * f) * g


@helper
def _value_and_slopes(cells, m, c, f, g):
    """Column m's bilinear value in cell c at (f, g), its d/dfu, d/dfv and its cross coefficient d (its
    only second derivative, d^2 / dfu dfv: the value at (f + du, g + dv) is value + du d/dfu + dv d/dfv
    + d du dv, exactly)."""
    k = COEFFICIENTS * m
    a, b, cc, d = cells[c, k], cells[c, k + 1], cells[c, k + 2], cells[c, k + 3]
    slope_v = cc + d * f
    return a + b * f + slope_v * g, b + d * g, slope_v, d


# Rows of a block's scratch (SCRATCH_ROWS x BLOCK, one column a point: the stages' loops run over
# contiguous rows, which the compiler vectorises). Both fixed points solve F(z) = z for the table
# coordinates z of a direction, F(z) = the coordinates of a vector g(z) read through the table at z: X the
# point (or the pixel's bearing), Z = z, G = g(z), GU / GV = dg/dzu, dg/dzv, FU / FV = F(z), DONE (0: not
# done, 1: done at z, 2: at z + DZ, the Newton step, which needs no evaluation: _newton_step); CROSS: the
# cross coefficients of the three table columns read, then (_origins, _bearings) g's, E = d^2 g / dzu dzv,
# CURV / CURV2: a bound of g's second-order remainder in z's cell, |g(z + dz) - g(z) - dg/dz dz| <=
# CURV |du dv| + CURV2 |dz|^2 (the bilinear columns' cross term, lam's curvature),
# LAM / LU / LV / LC: the unprojection's lam, its slopes and its cross term's part grad lam . d_t (from
# them and g, t and its slopes again; g's own cross coefficient is LC d - d_t, the projection's -d_o).
# _solve keeps the points not yet done in the first columns (ORDER: a column's point) and writes each
# point's answer, g and F at its fixed point, into the rows OUT_G, OUT_F at the point's own column. VALID:
# 1 for a point that can be projected (kernels.pose.projectable; the unprojection: a pixel with a finite
# bearing), else 0: such a point is solved as the direction (0, 0, 1) instead, and its answers are NaN.
# AT_C, AT_F, AT_G: the cells the last _locate found (their rows, as floats) and the positions in them.
(X0, X1, X2, ZU, ZV, G0, G1, G2, GU0, GU1, GU2, GV0, GV1, GV2, FU, FV, DONE, ORDER, CROSS, CURV, CURV2, DU,
 DV, LAM, LU, LV, OUT_G, OUT_F, VALID, LC, AT_C, AT_F, AT_G) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
                                                              16, 17, 18, 21, 22, 23, 24, 25, 26, 27, 28, 31, 33,
                                                              34, 35, 36, 37)
SCRATCH_ROWS = AT_G + 1
CARRIED = (X0, X1, X2, ZU, ZV, ORDER)   # what a point not yet done carries to its next evaluation
MAX_LANDING_STEP = 1e-3   # table steps: a Newton step longer than this is always followed by an evaluation


@helper
def _locate(S, row_u, row_v, m, n_lon, n_lat):
    """The cells of m points at table coordinates (S[row_u], S[row_v]) and their positions in them (_cell)
    into the rows AT_C, AT_F, AT_G: once, in a loop that vectorises, for the loops that read the cells
    (gathers, point by point: _located)."""
    for j in range(m):
        c, f, g = _cell(S[row_u, j], S[row_v, j], n_lon, n_lat)
        S[AT_C, j], S[AT_F, j], S[AT_G, j] = c, f, g


@kernel(inline="always")
def _located(S, j):
    """Point j's cell and position in it, as _locate left them (_cell's answer)."""
    return int(S[AT_C, j]), S[AT_F, j], S[AT_G, j]


@helper
def _prefetch_cells(S, m, cells):
    """The cache lines of the m points' cells (located) asked for at once, ahead of the loop that reads
    them (a cell's row is 192 bytes: three lines, all asked for: the columns read later, at the answer,
    are mostly in the same cell). Read one point after another, a table that is not in the caches
    (12.4 MB; at random) costs a miss at a time."""
    for j in range(m):
        c = int(S[AT_C, j])
        for k in range(0, cells.shape[1], 8):
            prefetch(cells, (c, k))


@kernel()
def _node_scratch(cells, nodal, weights):
    """A thread's scratch for the nodes (e: k numbers) and, without the table, the block's cells computed
    from them (buf: BLOCK rows of cell_table's width; else none). weights: the nodes' weights are wanted
    even with the table (the full jacobian's columns)."""
    k = nodal[1].shape[0]
    without = cells.shape[0] == 0
    return np.empty(k if without or weights else 0), np.empty((BLOCK if without else 0, COEFFICIENTS * COLUMNS))


@kernel(inline="always")
def _corner(c, corner, n_lon):
    """The table node at corner 0-3 of cell c, in cell_table's order (t00, t10, t01, t11: east, then north;
    the longitude wrapping)."""
    row, col = c // n_lon, c % n_lon
    east = col + 1 if col + 1 < n_lon else 0
    return (row + corner // 2) * n_lon + (east if corner % 2 else col)


@helper
def _node_value(node, column, nodal, e, weigh):
    """Column `column` of the table at its node `node`: the K-Means nodes' values weighted by their
    Gaussian weights there (nodal: the table's node directions, the nodes, their values (k, 6), s^2 and
    the background's exponent), the weights into e first if weigh (else e holds this node's already)."""
    directions, nodes, values, width2, e_bg = nodal
    if weigh:
        _node_weights(directions[node, 0], directions[node, 1], directions[node, 2], nodes, width2, e_bg, e)
    value = 0.0
    for i in range(nodes.shape[0]):
        value += e[i] * values[i, column]
    return value


@kernel(nogil=True)
def _table_blocks(b0, b1, directions, nodes, values, width2, e_bg, table):
    """table_values' work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    nodal = (directions, nodes, values, width2, e_bg)
    e = np.empty(nodes.shape[0])
    n = directions.shape[0]
    for block in range(b0, b1):
        for node in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            for column in range(COLUMNS):
                table[node, column] = _node_value(node, column, nodal, e, column == 0)


def table_values(nodal):
    """The lookup table (the table's nodes, COLUMNS): at each of its node directions (nodal[0]) the K-Means
    nodes' values weighted by their Gaussian weights (_node_value; KMeansGridModel's table)."""
    table = np.empty((nodal[0].shape[0], COLUMNS))
    run_blocks(_table_blocks, nodal[0].shape[0], BLOCK, *nodal, table)
    return table


@helper
def _cell_from_nodes(c, n_lon, nodal, e, buf, j):
    """buf[j] = cell c's row of cell_table computed from the K-Means nodes (nodal, e: _node_value): the
    table's values at the cell's four corners, their bilinear polynomial. The same numbers as the table's
    row, without the table."""
    for corner in range(4):
        node = _corner(c, corner, n_lon)
        for column in range(COLUMNS):
            buf[j, COEFFICIENTS * column + corner] = _node_value(node, column, nodal, e, column == 0)
    for column in range(COLUMNS):
        at = COEFFICIENTS * column
        t00, t10, t01, t11 = buf[j, at], buf[j, at + 1], buf[j, at + 2], buf[j, at + 3]
        buf[j, at + 1], buf[j, at + 2], buf[j, at + 3] = t10 - t00, t01 - t00, t11 - t10 - t01 + t00


@helper
def _cells_at(S, row_u, row_v, m, cells, n_lon, n_lat, nodal, e, buf, ahead):
    """The cells of m points at table coordinates (S[row_u], S[row_v]) located (_locate) and made ready to
    read: with the table (cells not empty) their cache lines asked for if ahead (_prefetch_cells);
    without it (a model whose values change each call: a fit's) computed from the nodes into buf[j]
    (_cell_from_nodes). Point j's cell is then read from _source(cells, buf) at row _row(j, c, cells),
    (c, f, g) = _located(S, j). (A helper returns no array: it is compiled without reference counts.)"""
    _locate(S, row_u, row_v, m, n_lon, n_lat)
    if cells.shape[0] > 0:
        if ahead:
            _prefetch_cells(S, m, cells)
        return
    for j in range(m):
        _cell_from_nodes(int(S[AT_C, j]), n_lon, nodal, e, buf, j)


@kernel(inline="always")
def _source(cells, buf):
    """Where _cells_at left the cells: the table, or without it the nodes' buffer."""
    return cells if cells.shape[0] > 0 else buf


@kernel(inline="always")
def _row(j, c, cells):
    """Point j's row in _source for its cell c: c in the table, j in the nodes' buffer."""
    return c if cells.shape[0] > 0 else j


@helper
def _read_cells(S, m, cells, n_lon, n_lat, first, nodal, e, buf):
    """Columns first .. first + 2 of the table at z, bilinear in z's cell, with their slopes d/dzu, d/dzv
    and cross coefficients, into the rows G, GU, GV, CROSS of m points: a loop that reads the table
    (gathers: not vectorised), kept apart from the arithmetic after it (vectorised)."""
    _cells_at(S, ZU, ZV, m, cells, n_lon, n_lat, nodal, e, buf, True)
    source = _source(cells, buf)
    for j in range(m):
        c, f, g = _located(S, j)
        r = _row(j, c, cells)
        S[G0, j], S[GU0, j], S[GV0, j], S[CROSS, j] = _value_and_slopes(source, first, r, f, g)
        S[G1, j], S[GU1, j], S[GV1, j], S[CROSS + 1, j] = _value_and_slopes(source, first + 1, r, f, g)
        S[G2, j], S[GU2, j], S[GV2, j], S[CROSS + 2, j] = _value_and_slopes(source, first + 2, r, f, g)


@helper
def _origins(S, m, cells, n_lon, n_lat, nodal, e, buf):
    """Projection's g: g(z) = x - o(z) (o bilinear in the table cell at z) and its slopes, for m points."""
    _read_cells(S, m, cells, n_lon, n_lat, 3, nodal, e, buf)
    for j in range(m):
        for k in range(3):
            S[G0 + k, j] = S[X0 + k, j] - S[G0 + k, j]
            S[GU0 + k, j], S[GV0 + k, j], S[CROSS + k, j] = -S[GU0 + k, j], -S[GV0 + k, j], -S[CROSS + k, j]
        c0, c1, c2 = S[CROSS, j], S[CROSS + 1, j], S[CROSS + 2, j]
        S[CURV, j], S[CURV2, j] = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 0.0   # g's remainder: -d_o du dv


@helper
def _bearings(S, m, cells, n_lon, n_lat, nodal, e, buf):
    """Unprojection's g: the unit g(z) = lam d - t(z) with g + t(z) parallel to the pixel's bearing d
    (lam = d.t + sqrt((d.t)^2 - |t|^2 + 1)), its slopes and cross coefficient, for m pixels. Three
    loops: the one that writes lam, its slopes and CURV, CURV2, then the one that writes g and its
    slopes, then g's cross coefficient into CROSS (one loop writing all sixteen rows would run point
    by point: the compiler does not vectorise a loop with that many stores into one array)."""
    _read_cells(S, m, cells, n_lon, n_lat, 0, nodal, e, buf)
    for j in range(m):
        t0, t1, t2 = S[G0, j], S[G1, j], S[G2, j]
        tu0, tu1, tu2 = S[GU0, j], S[GU1, j], S[GU2, j]
        tv0, tv1, tv2 = S[GV0, j], S[GV1, j], S[GV2, j]
        d0, d1, d2 = S[X0, j], S[X1, j], S[X2, j]
        dt = d0 * t0 + d1 * t1 + d2 * t2
        tn2 = t0 * t0 + t1 * t1 + t2 * t2
        root = math.sqrt(dt * dt - tn2 + 1.0)
        # dlam/dt = d + (dt d - t) / root
        inv = 1.0 / root
        l0, l1, l2 = d0 + (dt * d0 - t0) * inv, d1 + (dt * d1 - t1) * inv, d2 + (dt * d2 - t2) * inv
        S[LAM, j] = dt + root
        S[LU, j], S[LV, j] = l0 * tu0 + l1 * tu1 + l2 * tu2, l0 * tv0 + l1 * tv1 + l2 * tv2
        c0, c1, c2 = S[CROSS, j], S[CROSS + 1, j], S[CROSS + 2, j]
        S[LC, j] = l0 * c0 + l1 * c1 + l2 * c2
        # g's remainder over a step dz (|dz| <= MAX_LANDING_STEP), t's cross term d_t du dv through g = lam d - t
        # and lam's curvature: (d grad lam^T - I) d_t du dv + (hess lam [dt, dt] / 2) d, |d grad lam^T - I| <=
        # 1 + |t| / root (grad lam = d - t_perp / root), |hess lam| <= 1 / root + |t|^2 / root^3, |dt| <=
        # (|dt/dz| + |d_t| MAX_LANDING_STEP / 2) |dz| (|t| <= its 1-norm, (a + b)^2 <= 2 a^2 + 2 b^2: one
        # square root, not three)
        tn1 = abs(t0) + abs(t1) + abs(t2)
        slopes2 = tu0 * tu0 + tu1 * tu1 + tu2 * tu2 + tv0 * tv0 + tv1 * tv1 + tv2 * tv2
        dn2 = c0 * c0 + c1 * c1 + c2 * c2
        dt_bound2 = 2.0 * slopes2 + 0.5 * MAX_LANDING_STEP * MAX_LANDING_STEP * dn2
        S[CURV, j] = (1.0 + tn1 * inv) * math.sqrt(dn2)
        S[CURV2, j] = 0.5 * (inv + tn1 * tn1 * inv * inv * inv) * dt_bound2
    for j in range(m):   # g = lam d - t; dg/dz = d (dlam/dt . dt/dz) - dt/dz
        lam, lu, lv = S[LAM, j], S[LU, j], S[LV, j]
        d0, d1, d2 = S[X0, j], S[X1, j], S[X2, j]
        S[G0, j], S[G1, j], S[G2, j] = lam * d0 - S[G0, j], lam * d1 - S[G1, j], lam * d2 - S[G2, j]
        S[GU0, j], S[GU1, j], S[GU2, j] = lu * d0 - S[GU0, j], lu * d1 - S[GU1, j], lu * d2 - S[GU2, j]
        S[GV0, j], S[GV1, j], S[GV2, j] = lv * d0 - S[GV0, j], lv * d1 - S[GV1, j], lv * d2 - S[GV2, j]
    for j in range(m):   # CROSS: t's cross coefficient d_t -> g's, E = (grad lam . d_t) d - d_t
        lc = S[LC, j]
        for k in range(3):
            S[CROSS + k, j] = lc * S[X0 + k, j] - S[CROSS + k, j]


@helper
def _newton_step(S, m, n_lon, n_lat, step, tol):
    """Stage: F(z) = the coordinates of g(z); a point with |F(z) - z| < tol (as an angle) is done (at z),
    the others take Newton's step with the cell's cross term: in the cell g(z + dz) = g + dg/dz dz
    + E du dv + L exactly, E = g's cross coefficient (CROSS: the projection's -d_o, the unprojection's
    (grad lam . d_t) d - d_t) and |L| <= CURV2 |dz|^2 (lam's curvature), so F(z + dz) - (z + dz) =
    r + (J - I) dz + C du dv + dF/dg L + the coordinates' curvature, r = F(z) - z, J = dF/dz,
    C = dF/dg E. The step: Newton's, (I - J) dz1 = r, then (I - J) dz = r + C du1 dv1, which leaves
    C (du dv - du1 dv1) of the cross term (third order) where Newton's alone left C du dv. Where a bound
    of what is left (that, CURV2's and the coordinates' curvature) is below tol / 2 and z + dz is in
    z's cell, the point is done at z + dz (DONE 2, F = z + dz; g there: _land_*) without the evaluation
    that would only confirm it. Returns how many are not done."""
    left = 0
    per_step, per_lon = 1.0 / step, 1.0 / n_lon
    for j in range(m):
        g0, g1, g2 = S[G0, j], S[G1, j], S[G2, j]
        fu, fv = _coordinates(g0, g1, g2, n_lat, per_step)
        zu, zv = S[ZU, j], S[ZV, j]
        ru, rv = fu - zu, fv - zv
        ru -= n_lon * np.floor(ru * per_lon + 0.5)          # longitude wraps
        rho2 = g0 * g0 + g2 * g2
        gg = rho2 + g1 * g1
        rho, gn = math.sqrt(rho2), math.sqrt(gg)
        q = 1.0 / (rho * gn)                                # one division for 1 / rho, 1 / |g| and their powers
        ir, ign = q * gn, q * rho
        done = max(abs(ru) * rho * ign, abs(rv)) * step < tol
        su, sv = ir * ir * per_step, ign * ign * ir * per_step   # 1 / (rho^2 step), 1 / (|g|^2 rho step)
        j00 = su * (g2 * S[GU0, j] - g0 * S[GU2, j])
        j01 = su * (g2 * S[GV0, j] - g0 * S[GV2, j])
        j10 = sv * (-g0 * g1 * S[GU0, j] + rho2 * S[GU1, j] - g2 * g1 * S[GU2, j])
        j11 = sv * (-g0 * g1 * S[GV0, j] + rho2 * S[GV1, j] - g2 * g1 * S[GV2, j])
        cu = su * (g2 * S[CROSS, j] - g0 * S[CROSS + 2, j])
        cv = sv * (-g0 * g1 * S[CROSS, j] + rho2 * S[CROSS + 1, j] - g2 * g1 * S[CROSS + 2, j])
        det = (1.0 - j00) * (1.0 - j11) - j01 * j10
        newton = abs(det) > 0.5                             # else (never seen) the plain step z <- F(z)
        idet = 1.0 / det
        du1 = ((1.0 - j11) * ru + j01 * rv) * idet
        dv1 = (j10 * ru + (1.0 - j00) * rv) * idet
        ru2, rv2 = ru + cu * (du1 * dv1), rv + cv * (du1 * dv1)
        du = ((1.0 - j11) * ru2 + j01 * rv2) * idet if newton else ru
        dv = (j10 * ru2 + (1.0 - j00) * rv2) * idet if newton else rv
        zu_new, zv_new = zu + du, zv + dv
        # F(z + dz) - (z + dz) <= |dF/dg| |what is left of g's remainder| + |d2F/dg2| |g's step|^2 / 2, as an angle
        e0 = S[GU0, j] * du + S[GV0, j] * dv
        e1 = S[GU1, j] * du + S[GV1, j] * dv
        e2 = S[GU2, j] * du + S[GV2, j] * dv
        dz2 = du * du + dv * dv
        rem = S[CURV, j] * abs(du * dv) + S[CURV2, j] * dz2          # g's whole remainder over the step
        left_over = S[CURV, j] * abs(du * dv - du1 * dv1) + S[CURV2, j] * dz2
        moved2 = 2.0 * (e0 * e0 + e1 * e1 + e2 * e2 + rem * rem)   # >= (|g's linear step| + rem)^2
        after = left_over * ign + 0.5 * moved2 * max(ir * ign, (1.0 + abs(g1) * ir) * ign * ign)
        landed = (newton & (dz2 < MAX_LANDING_STEP * MAX_LANDING_STEP) & (2.0 * after < tol)
                  & (np.floor(zu_new) == np.floor(zu)) & (np.floor(zv_new) == np.floor(zv)) & (not done))
        zu_new -= n_lon * np.floor(zu_new * per_lon)
        zv_new = min(max(zv_new, 0.0), n_lat - 1 - 1e-9)
        S[ZU, j], S[ZV, j] = zu_new, zv_new
        S[DU, j], S[DV, j] = du, dv
        S[FU, j] = zu_new if landed else fu      # (selects, not a branch: the loop stays vectorised)
        S[FV, j] = zv_new if landed else fv
        S[DONE, j] = 2.0 if landed else 1.0 if done else 0.0
        left += 0 if done | landed else 1
    return left


@kernel(inline="always")
def _in_cell(value, slope_u, slope_v, cross, du, dv):
    """A bilinear table column at (f + du, g + dv) of the cell whose value, slopes and cross coefficient at
    (f, g) are given: exactly value + du d/dfu + dv d/dfv + d du dv."""
    return value + slope_u * du + slope_v * dv + cross * (du * dv)


@helper
def _land_origins(S, m):
    """g at z + dz for the m points done there (DONE 2), from what the evaluation at z read: in the cell
    a table column is value + du d/dfu + dv d/dfv + d du dv exactly (g = x - o), not g's linear step."""
    for j in range(m):
        du, dv = S[DU, j], S[DV, j]
        here = S[DONE, j] == 2.0
        for k in range(3):
            g = _in_cell(S[G0 + k, j], S[GU0 + k, j], S[GV0 + k, j], S[CROSS + k, j], du, dv)
            S[G0 + k, j] = g if here else S[G0 + k, j]


@helper
def _land_bearings(S, m):
    """As _land_origins for the unprojection's g = lam d - t: t and its slopes again from g's (t = lam d
    - g), t at z + dz exactly, then g = lam d - t there (lam again)."""
    for j in range(m):
        du, dv = S[DU, j], S[DV, j]
        lam, lu, lv = S[LAM, j], S[LU, j], S[LV, j]
        d0, d1, d2 = S[X0, j], S[X1, j], S[X2, j]
        lc = S[LC, j]
        t0 = _in_cell(lam * d0 - S[G0, j], lu * d0 - S[GU0, j], lv * d0 - S[GV0, j], lc * d0 - S[CROSS, j], du, dv)
        t1 = _in_cell(lam * d1 - S[G1, j], lu * d1 - S[GU1, j], lv * d1 - S[GV1, j], lc * d1 - S[CROSS + 1, j], du, dv)
        t2 = _in_cell(lam * d2 - S[G2, j], lu * d2 - S[GU2, j], lv * d2 - S[GV2, j], lc * d2 - S[CROSS + 2, j], du, dv)
        dt = d0 * t0 + d1 * t1 + d2 * t2
        lam = dt + math.sqrt(dt * dt - (t0 * t0 + t1 * t1 + t2 * t2) + 1.0)
        here = S[DONE, j] == 2.0
        S[G0, j] = lam * d0 - t0 if here else S[G0, j]
        S[G1, j] = lam * d1 - t1 if here else S[G1, j]
        S[G2, j] = lam * d2 - t2 if here else S[G2, j]


@helper
def _retire(S, active):
    """The answers (g, F) of the done points among columns 0 .. active - 1 written to their own columns of
    OUT_G, OUT_F (ORDER), the others moved to the front (in their order), with only what they carry to
    their next evaluation (CARRIED: an evaluation sets the rest); returns how many are not done. A
    branch on each column: most points are done after each evaluation (nine in ten pixels after their
    first), so it is predicted (one thread, 1000 pixels: 6 % of an unprojection's time against the
    branch-free copy of every column, which paid when a third to a quarter were left)."""
    w = 0
    for c in range(active):
        if S[DONE, c] > 0.0:
            home = int(S[ORDER, c])
            for k in range(3):
                S[OUT_G + k, home] = S[G0 + k, c]
            S[OUT_F, home], S[OUT_F + 1, home] = S[FU, c], S[FV, c]
        else:
            for r in CARRIED:
                S[r, w] = S[r, c]
            w += 1
    return w


@helper
def _start(S, m, n_lat, step):
    """Where _solve starts m columns: z = the coordinates of X, each column its own point (ORDER)."""
    for j in range(m):
        S[ZU, j], S[ZV, j] = _coordinates(S[X0, j], S[X1, j], S[X2, j], n_lat, 1.0 / step)
        S[ORDER, j] = j


@helper
def _start_at_pixels(S, m, W, H, n_lon, n_lat, step):
    """As _start for the unprojection's m pixels (FU, FV) and their bearings (X): z = the bearing's
    coordinates from the pixel's longitude and latitude (pano.lonlat, no arc tangents), where every
    pixel of the block lies on the panorama (its longitudes and rows); else through the bearings (_start:
    a row beyond the panorama's is a bearing past a pole; a pixel not finite, (0, 0, 1))."""
    per_step, on = 1.0 / step, 0
    for j in range(m):
        lon, lat = pano.lonlat(S[FU, j], S[FV, j], W, H)
        fu, fv = (lon + math.pi) * per_step, (lat + 0.5 * math.pi) * per_step
        on += 1 if (fu >= 0.0) & (fu <= n_lon) & (fv >= 0.0) & (fv <= n_lat - 1) else 0
        S[ZU, j], S[ZV, j] = fu, min(fv, n_lat - 1 - 1e-9)
        S[ORDER, j] = j
    if on < m:
        _start(S, m, n_lat, step)


@helper
def _start_near(S, m, starts, n_lon, n_lat):
    """z of the m pixels moved from their bearing's coordinates to near their answer: by the answer's
    offset at the bearing (start_cells, bilinear in the bearing's cell: one cache line a pixel, all asked
    for first), its eastward part divided by the cosine of the bearing's latitude (its rho, at least
    1e-3: at the poles' rows the offsets are 0)."""
    _locate(S, ZU, ZV, m, n_lon, n_lat)
    for j in range(m):
        prefetch(starts, (int(S[AT_C, j]), 0))
    for j in range(m):
        c, f, g = _located(S, j)
        S[DU, j], S[DV, j] = _value(starts, 0, c, f, g), _value(starts, 1, c, f, g)
    for j in range(m):
        zu = S[ZU, j] + S[DU, j] / max(math.sqrt(S[X0, j] * S[X0, j] + S[X2, j] * S[X2, j]), 1e-3)
        S[ZU, j] = zu - n_lon * np.floor(zu * (1.0 / n_lon))
        S[ZV, j] = min(max(S[ZV, j] + S[DV, j], 0.0), n_lat - 1 - 1e-9)


@helper
def _solve(S, m, bearings, cells, n_lon, n_lat, step, tol, max_iterations, nodal, e, buf):
    """F(z) = z for the block's m columns from their z (_start: the coordinates of X; the unprojection's
    the same from its pixels, _start_at_pixels, then near their answers, _start_near) (the projection's
    g: _origins, the unprojection's: _bearings), answers in OUT_G, OUT_F. Newton's step with the cell's
    slopes: 2-3
    evaluations where the plain iteration z <- F(z) takes 7-10 (it contracts by |dg/dz| / |g|); the same
    fixed point. After each step the columns not yet done move to the front and only they are evaluated
    again (after the second evaluation 99 % of a room's points are done; of a panorama's pixels, started
    near their answers (starts), nine in ten after the first and 99 % after the second).
    Each column's steps depend on that column alone: the answer does not depend on the block's other
    points. After max_iterations evaluations a point's answer is its last evaluation's."""
    active = m
    for it in range(max(1, max_iterations)):   # one evaluation at least: it sets G and F
        if bearings:
            _bearings(S, active, cells, n_lon, n_lat, nodal, e, buf)
        else:
            _origins(S, active, cells, n_lon, n_lat, nodal, e, buf)
        left = _newton_step(S, active, n_lon, n_lat, step, tol)
        if left < active and bearings:
            _land_bearings(S, active)
        elif left < active:
            _land_origins(S, active)
        if it == max_iterations - 1:
            for c in range(active):
                S[DONE, c] = max(S[DONE, c], 1.0)
            left = 0
        if left < active:
            active = _retire(S, active)
        if active == 0:
            break


@helper
def _mark_valid(S, m):
    """VALID for the m points in X (kernels.pose.projectable: finite, within MAX_COORDINATE), and X the
    direction (0, 0, 1) for the others, so that the fixed point only meets numbers it solves (a NaN would
    iterate to the end; the outputs make their answers NaN)."""
    for j in range(m):
        ok = projectable(S[X0, j], S[X1, j], S[X2, j])
        S[VALID, j] = 1.0 if ok else 0.0
        S[X0, j] = S[X0, j] if ok else 0.0
        S[X1, j] = S[X1, j] if ok else 0.0
        S[X2, j] = S[X2, j] if ok else 1.0


@helper
def _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations, nodal, e, buf):
    """For the points p[lo:hi] (head frame x = R p + T, into S[X0:X2]): the direction v =
    normalize(x - o(v)) to |v_new - v| < tol, as g = x - o(v) (S[OUT_G:OUT_G + 3]: v = g / |g|) and
    the table coordinates of v (S[OUT_F], S[OUT_F + 1]) (_solve)."""
    pb = p[lo:hi]   # the block as a view, indexed from 0 (docs/kernels.md: an index lo + j stays scalar)
    for j in range(hi - lo):
        for k in range(3):
            S[X0 + k, j] = R[k, 0] * pb[j, 0] + R[k, 1] * pb[j, 1] + R[k, 2] * pb[j, 2] + T[k]
    _mark_valid(S, hi - lo)
    _start(S, hi - lo, n_lat, step)
    _solve(S, hi - lo, False, cells, n_lon, n_lat, step, tol, max_iterations, nodal, e, buf)


@kernel(nogil=True)
def _project_blocks(b0, b1, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, directions, nodes, values,
                    width2, e_bg, q):
    """project's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    nodal = (directions, nodes, values, width2, e_bg)
    n = p.shape[0]
    S = scratch(SCRATCH_ROWS, BLOCK)
    e, buf = _node_scratch(cells, nodal, False)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        qb = q[lo:hi]
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations, nodal, e, buf)
        _cells_at(S, OUT_F, OUT_F + 1, hi - lo, cells, n_lon, n_lat, nodal, e, buf, False)
        source = _source(cells, buf)
        for j in range(hi - lo):   # s = v + t(v) (into S[X0:X2])
            c, f, g = _located(S, j)
            g0, g1, g2 = S[OUT_G, j], S[OUT_G + 1, j], S[OUT_G + 2, j]
            r = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            for k in range(3):
                S[X0 + k, j] = S[OUT_G + k, j] / r + _value(source, k, _row(j, c, cells), f, g)
        for j in range(hi - lo):   # the pixels into two rows (a loop that vectorises), then out
            S[FU, j], S[FV, j] = pano.pixel(S[X0, j], S[X1, j], S[X2, j], W, H)
        for j in range(hi - lo):
            ok = S[VALID, j] == 1.0
            qb[j, 0], qb[j, 1] = (S[FU, j], S[FV, j]) if ok else (np.nan, np.nan)


def project(p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, nodal):
    """(N, 2) pixels of points p (N, 3) whose head-frame points are R p + T, per block of BLOCK points:
    through the table's cells, or with cells empty (0 rows) from the nodes (nodal: _cell_from_nodes)."""
    n = p.shape[0]
    q = np.empty((n, 2))
    run_blocks(_project_blocks, n, BLOCK, p, R, T, cells, n_lon, n_lat, step, W, H, tol, max_iterations, *nodal, q)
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
PANO_AT = 39            # 5 rows: the panorama pixel's jacobian at s, du/ds (0, 2) and dv/ds (0, 1, 2) (du/ds1 = 0)
CHAIN_ROWS = 44


@kernel(inline="always")
def _along(a, b, du0, du2, dv0, dv1, dv2):
    """A table column's gradient along v from its slopes a = d/dfu, b = d/dfv (rows 3 c + 1, 3 c + 2 of
    the table's reads): a du + b dv, du = (du0, 0, du2)."""
    return a * du0 + b * dv0, b * dv1, a * du2 + b * dv2


@helper
def _node_weights(u0, u1, u2, nodes, width2, e_bg, e):
    """e[:k] = the k K-Means nodes' normalised Gaussian weights at the unit direction u, as
    KMeansGridModel's W_j: exp(u . n_j / s^2) over their sum and the background's exp(e_bg), each
    exponent less the largest (no overflow). Loops of their own (the exponentials vectorise: elementary.exp)
    and the sum in four parts (one sum waits on each addition in turn)."""
    k = nodes.shape[0]
    top = e_bg
    for j in range(k):
        e[j] = (u0 * nodes[j, 0] + u1 * nodes[j, 1] + u2 * nodes[j, 2]) / width2
        top = max(top, e[j])
    for j in range(k):
        e[j] = exp(e[j] - top)
    s0, s1, s2, s3 = exp(e_bg - top), 0.0, 0.0, 0.0
    for j in range(0, k - 3, 4):
        s0, s1, s2, s3 = s0 + e[j], s1 + e[j + 1], s2 + e[j + 2], s3 + e[j + 3]
    for j in range(k - k % 4, k):
        s0 += e[j]
    total = (s0 + s1) + (s2 + s3)
    for j in range(k):
        e[j] /= total


@helper
def _intrinsic_columns(S, D, m, Jb, n_lon, n_lat, nodal, e, w):
    """The intrinsics' columns of m points' jacobians (Jb[:, :, 6:], node j's six at 6 + 6 j: t_j's
    three, o_j's three), from the chain's rows: the table is linear in the nodes' values, t(v) = sum_j
    W_j(v) t_j and o(v) = sum_j W_j(v) o_j with W(v) the nodes' weights at the four corners of v's cell
    (nodal: the table's node directions, the nodes, ...: _cell_from_nodes), bilinearly; so dq/dt_j =
    J_pano(s) W_j(v) and dq/do_j = -dq/dp W_j(v) (v = normalize(p - o(v)) moves with o as with -p). Per
    point: its 4 k exponentials."""
    directions, nodes, _, width2, e_bg = nodal
    k = nodes.shape[0]
    for j in range(m):
        c, f, g = _located(S, j)
        for i in range(k):
            w[i] = 0.0
        for corner in range(4):
            node = _corner(c, corner, n_lon)
            bilinear = (f if corner % 2 else 1.0 - f) * (g if corner // 2 else 1.0 - g)
            _node_weights(directions[node, 0], directions[node, 1], directions[node, 2], nodes, width2, e_bg, e)
            for i in range(k):
                w[i] += bilinear * e[i]
        ok = S[VALID, j] == 1.0
        for r in range(2):
            x0, x1, x2 = (D[PANO_AT, j], 0.0, D[PANO_AT + 1, j]) if r == 0 else \
                (D[PANO_AT + 2, j], D[PANO_AT + 3, j], D[PANO_AT + 4, j])
            o = JAC_AT + 6 * r + 3      # dq/dp: the tvec columns
            y0, y1, y2 = -D[o, j], -D[o + 1, j], -D[o + 2, j]
            for i in range(k):
                wi = w[i] if ok else np.nan
                at = 6 + 6 * i
                Jb[j, r, at], Jb[j, r, at + 1], Jb[j, r, at + 2] = x0 * wi, x1 * wi, x2 * wi
                Jb[j, r, at + 3], Jb[j, r, at + 4], Jb[j, r, at + 5] = y0 * wi, y1 * wi, y2 * wi


@kernel(nogil=True)
def _jacobian_blocks(b0, b1, p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, directions, nodes,
                     values, width2, e_bg, q, J):
    """jacobian's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks), stage by stage
    over each block's points: the fixed point, the table at it (gathers), the chain (vectorised), the
    pixels, and with J's intrinsics columns (J.shape[2] > 6) the nodes' weights."""
    nodal = (directions, nodes, values, width2, e_bg)
    n = p.shape[0]
    S = scratch(SCRATCH_ROWS, BLOCK)
    D = scratch(CHAIN_ROWS, BLOCK)
    full = J.shape[2] > 6
    exps, buf = _node_scratch(cells, nodal, full)
    weights = np.empty(exps.shape[0] if full else 0)
    fu, fv = W / (2.0 * math.pi), H / math.pi
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        m = hi - lo
        pb, qb, Jb = p[lo:hi], q[lo:hi], J[lo:hi]
        _directions(p, lo, hi, R, T, S, cells, n_lon, n_lat, step, tol, max_iterations, nodal, exps, buf)
        _cells_at(S, OUT_F, OUT_F + 1, m, cells, n_lon, n_lat, nodal, exps, buf, False)
        source = _source(cells, buf)
        for j in range(m):
            c, f, g = _located(S, j)
            for col in range(COLUMNS):
                k = TABLE_AT + 3 * col
                D[k, j], D[k + 1, j], D[k + 2, j], _ = _value_and_slopes(source, col, _row(j, c, cells), f, g)
            for e in range(3):
                D[POINT_AT + e, j], D[GAP_AT + e, j] = pb[j, e], S[OUT_G + e, j]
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
            D[PANO_AT, j], D[PANO_AT + 1, j] = pu0, pu2
            D[PANO_AT + 2, j], D[PANO_AT + 3, j], D[PANO_AT + 4, j] = pv0, pv1, pv2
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
            ok = S[VALID, j] == 1.0                              # else NaN rows: a point that is not projectable
            qb[j, 0], qb[j, 1] = (S[FU, j], S[FV, j]) if ok else (np.nan, np.nan)
            for c in range(6):
                Jb[j, 0, c] = D[JAC_AT + c, j] if ok else np.nan
                Jb[j, 1, c] = D[JAC_AT + 6 + c, j] if ok else np.nan
        if full:
            _intrinsic_columns(S, D, m, Jb, n_lon, n_lat, nodal, exps, weights)


def jacobian(p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, nodal, full):
    """(q (N, 2), J) of points p (N, 3) (head frame R p + T; dR (3, 3, 3), [i, j, k] = dR_ij / dr_k): J =
    d q / d(rvec, tvec) (N, 2, 6), and with full the intrinsics' columns after them (N, 2, 6 + 6 k: the
    k nodes' t then o, KMeansGridModel.intrinsic_names' order; _intrinsic_columns). KMeansGridModel.
    project_head's analytic chain per point, dq/dp = J_pano(v + t) (I + dt/dv) (I + N do/dv)^-1 N, N =
    (I - v v^T) / |p - o|, with t, o and their slopes from the table's bilinear cell (or from the nodes:
    project), then the pose."""
    n = p.shape[0]
    q = np.empty((n, 2))
    J = np.empty((n, 2, 6 + COLUMNS * nodal[1].shape[0] if full else 6))
    run_blocks(_jacobian_blocks, n, BLOCK, p, R, T, dR, cells, n_lon, n_lat, step, W, H, tol, max_iterations, *nodal,
               q, J)
    return q, J


@kernel(nogil=True)
def _unproject_blocks(b0, b1, q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, directions, nodes, values, width2,
                      e_bg, starts, origins, dirs):
    """unproject's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks; the node data
    apart, not as the tuple nodal: numba types a tuple argument at each call, 0.8 us)."""
    nodal = (directions, nodes, values, width2, e_bg)
    n = q.shape[0]
    S = scratch(SCRATCH_ROWS, BLOCK)
    e, buf = _node_scratch(cells, nodal, False)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        qb, ob, db = q[lo:hi], origins[lo:hi], dirs[lo:hi]
        for j in range(hi - lo):   # the pixels into two rows, then their bearings (a loop that vectorises)
            S[FU, j], S[FV, j] = qb[j, 0], qb[j, 1]
        for j in range(hi - lo):
            S[X0, j], S[X1, j], S[X2, j] = pano.direction(S[FU, j], S[FV, j], W, H)
        _mark_valid(S, hi - lo)   # a pixel not finite, or beyond sincos's range: NaN
        _start_at_pixels(S, hi - lo, W, H, n_lon, n_lat, step)
        if starts.shape[0] > 0:
            _start_near(S, hi - lo, starts, n_lon, n_lat)
        _solve(S, hi - lo, True, cells, n_lon, n_lat, step, tol, max_iterations, nodal, e, buf)
        _cells_at(S, OUT_F, OUT_F + 1, hi - lo, cells, n_lon, n_lat, nodal, e, buf, False)
        source = _source(cells, buf)
        for j in range(hi - lo):
            c, f, g = _located(S, j)
            ok = S[VALID, j] == 1.0
            for k in range(3):
                db[j, k] = S[OUT_G + k, j] if ok else np.nan
                ob[j, k] = _value(source, 3 + k, _row(j, c, cells), f, g) if ok else np.nan


def unproject(q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, nodal, starts=NO_STARTS):
    """(origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2): the direction v with
    v + t(v) parallel to the pixel's bearing d (v = lam d - t(v), |v| = 1: _bearings, _solve), and o(v).
    starts: start_cells for these cells (each pixel's fixed point then starts near its answer:
    _start_near), or NO_STARTS."""
    n = q.shape[0]
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    run_blocks(_unproject_blocks, n, BLOCK, q, cells, n_lon, n_lat, step, W, H, tol, max_iterations, *nodal,
               starts, origins, dirs)
    return origins, dirs


def start_cells(offsets, n_lon, n_lat):
    """The unprojection's start offsets (table nodes, 2) in cell_table's form, float32 (32 bytes a cell,
    2 MB; their rounding, 1e-7 of an offset, is far below a start's own distance from its answer), as
    _start_near reads them. offsets: at each table node, the table coordinates of the answer to that
    node's bearing less the node's own, eastward as an angle (the longitude's offset times the cosine
    of the node's latitude: near the poles a longitude's offset grows as 1 / cos and interpolates
    badly, an angle does not) and northward, in table steps; 0 on the poles' rows (a pole's bearing has
    every longitude). KMeansGridModel makes them from its table (_start_offsets)."""
    return line_aligned(cell_table(offsets, n_lon, n_lat).astype(np.float32))
