"""The ladybug-rig projection tabulated: the same model, fast, within TABLE_TOLERANCE_PX of the exact one.

Through camera i a head-frame point p lands where the direction from that camera's centre, d = p - C_i,
puts it; nothing else about p matters (the stitcher's ray, its sphere and the seams depend on d only).
The stitched direction S_i(d) (from the head centre to the point on the stitching sphere) differs from
d's by a small smooth correction (rotation and lens mismatch, the stitch from the nominal centre), kept as
the change of longitude and latitude:

    (lon, lat)(S_i(d)) = (lon, lat)(d) + Delta_i(d),      q = pano(S_i(d))

Each camera has tiles of Delta_i (2 channels) and its derivatives along the tile's two axes (4), and
one of two margins read only at seams: the seam margin of S_i(d) (camera i's seam score there less the
best other camera's, > 0 where i owns it) and the sensor margin of d (model.sensor_margin: raw pixels
inside what camera i sees, > 0 where it sees the point), on a longitude/latitude grid of CELL_PX-pixel
cells, read with cv2.remap (bilinear): one tile indexed in the head frame, one in a frame that puts the
head's poles on its equator (the top camera's view and the bottom, where the head frame's longitude is
singular). Which camera a point goes through depends on its direction from the head centre and its
depth: an ownership grid over the head-frame direction names, for each cell, the cameras that own any
of its corners or its neighbours' at depths 1 / W_MAX and beyond (the two rows at each pole: every
camera of their row): one (most cells), or several (a seam, a junction). There the model's own
ownership rule picks one camera, the first in the layout's order that sees the point and owns its
result: each such point goes through all its cell's cameras in the same pass, and the margins decide
(a seam margin within its read's error of zero is computed exactly from the tabulated S; a sensor
margin within SENSOR_MARGIN_PX of zero, by the model); if none owns it, the camera whose axis is
nearest. The cell's word also says which cameras see all of it (only cells a sensor edge passes near
read the sensor margin), and a cell none of whose cameras sees any of it (a stitching gap: the nadir)
takes the nearest axis before any tile is read. Nearer points, points whose computed margin is within
the table's error of zero, and any point that reads a tile cell that failed its test (those cells are
NaN in the tiles, and the bilinear read carries the NaN) take the exact projection.

Tile test: in every tile cell, where cv2.remap's 1/32-cell rounding of the weights is largest, the read
must match the exact projection through that camera within TABLE_TOLERANCE_PX (in pixels for
projectPoints; a second set of tiles in the maps' measure, geometry.map_pixel_error, for maps), and each
margin its exact value within half its threshold where that could flip its sign. Fits never use the
table.
"""
import cv2
import numpy as np

from ..geometry.fast_angles import fast_atan2, fast_hypot
from ..geometry.pano import map_pixel_error

CELL_PX = 8
W_MAX = 2.0               # 1/m: the table covers points 0.5 m from the head and farther
W_SAMPLES = 9             # depths (evenly in 1/depth over [0, W_MAX]) at which ownership is sampled
TABLE_TOLERANCE_PX = 0.01
CAP_LATITUDE = np.deg2rad(55.0)  # beyond it (head frame) the tiles of the pole frame are read
PAD = 2                   # node columns beyond each side of a tile (longitude wraps)
_REMAP_COLS = 1024        # cv2.remap wants maps with sides < 32767
_BUILD_BLOCK = 1 << 15    # points per block of the exact projections that build the table
# seam margin (score difference, cosine units) of the margin tiles below which the margin is computed
# from the tabulated S instead: the bilinear read is off by up to ~1.5e-3 near seams (measured; 99 %
# within 5.5e-4)
TILE_SEAM_MARGIN = 2e-3
# raw pixels of the sensor-margin tile within which whether a camera sees a point is computed exactly
# (the tile's bilinear read; cells off by more than half of it where that could flip the sign go exact)
SENSOR_MARGIN_PX = 1.0
# computed seam margins within this many times their worst error of zero go to the exact path: the
# table's S is within 2 TABLE_TOLERANCE_PX of the exact one (tested to half that), and a seam score
# moves by at most L = 1 / (1 - rho max |B|) per radian of S (RigTable.seam_margin)
SEAM_MARGIN_SAFETY = 2.0
_TWO_PI = 2.0 * np.pi
_LOWEST_CAMERA = np.array([(m & -m).bit_length() - 1 if m else 0 for m in range(64)], np.intp)
_HIGHEST_CAMERA = np.array([m.bit_length() - 1 if m else 0 for m in range(64)], np.intp)
_CAMERAS = np.array([bin(m).count("1") for m in range(64)])
MAX_CAMERAS = 6            # a cell word holds one bit per camera in each of its fields: no table beyond
_RANK = np.array([[bin(m & ((1 << j) - 1)).count("1") for j in range(6)] for m in range(64)], np.intp)  # of camera j in m
_SEEN, _UNSURE = 8, 16     # cell word bits: camera k sees the whole cell (8 + k), or may not (16 + k)


def _remap_points(table, x, y):
    """Bilinear reads of table (rows, cols, C) float32 at table coordinates x, y (N,) -> (rows, cols, C)
    float32 holding the N reads first (the rest pads the last row); NaN outside the table."""
    n = len(x)
    rows = max(1, -(-n // _REMAP_COLS))
    if rows * _REMAP_COLS == n:
        mx, my = np.asarray(x, np.float32), np.asarray(y, np.float32)
    else:
        mx = np.zeros(rows * _REMAP_COLS, np.float32)
        my = np.zeros(rows * _REMAP_COLS, np.float32)
        mx[:n], my[:n] = x, y
    return cv2.remap(table, mx.reshape(rows, _REMAP_COLS), my.reshape(rows, _REMAP_COLS), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan,) * 4)


class RigTable:
    """Built once per fitted model (``LadybugRigModel.table()``, about 1.2 s); ``project_block`` answers a
    block of points as the model's exact projection would, within the tolerance, and names those it
    leaves to it. n_exact_cells, n_seam_cells, bad_cells: how much of the grid it hands on, and why."""

    def __init__(self, model, cell_px=CELL_PX, w_max=W_MAX, tolerance_px=TABLE_TOLERANCE_PX):
        self.model = model
        self.W, self.H = model.image_size
        self.w_max, self.tolerance_px = w_max, tolerance_px
        self.nx, self.ny = -(-self.W // cell_px), -(-self.H // cell_px)
        self.kx, self.ky = self.nx / _TWO_PI, self.ny / np.pi    # grid cells per radian
        self.ncol = self.nx + 2 * PAD + 1
        self.n_cam = len(model.frames)
        self.C = np.ascontiguousarray(model._unpack()[1])
        self._C_columns = [np.ascontiguousarray(self.C[:, k]) for k in range(3)]   # for np.take, per point
        self.axes = np.ascontiguousarray(model.frames[:, :, 2])
        # tile t = camera + n_cam * (pole frame) starts at column t * ncol; PAD columns lead each tile
        self._offsets = np.arange(2 * self.n_cam) * float(self.ncol) + PAD
        rho = model.inv_stitch_radius
        lipschitz = 1.0 / max(1e-6, 1.0 - rho * float(np.max(np.linalg.norm(model.stitch_origins(), axis=1))))
        direction_error = 2.0 * tolerance_px * _TWO_PI / self.W      # rad: a pixel in u is at most this
        self.seam_margin = SEAM_MARGIN_SAFETY * 2.0 * lipschitz * direction_error   # two scores move
        self._ownership()
        self._cells_flat = self.cells.ravel()
        # per cell, what project_block reads for every point, in one byte (one gather): the kind (bits
        # 0-1; 0: one camera; 1: several; 2: exact; 3: several, none of which sees any of the cell, a
        # stitching gap, where the rule falls back to the nearest axis before any tile is read), the
        # frame (bit 2: the pole frame) and the first camera (bits 3-5)
        cameras = self._cells_flat & 63
        blind = (((self._cells_flat >> _SEEN) | (self._cells_flat >> _UNSURE)) & cameras) == 0
        several = _CAMERAS[cameras] >= 2
        kind = np.where((self._cells_flat & 64) != 0, 2, np.where(several & blind, 3, np.where(several, 1, 0)))
        pole = (self._cells_flat & 128) != 0
        self._cell_code = (kind | (pole << 2) | (_LOWEST_CAMERA[cameras] << 3)).astype(np.uint8)
        self._tiles()

    # ---- grids ------------------------------------------------------------------------------------
    def _grid_directions(self, x, y, pole=False):
        """Unit head-frame directions of grid coordinates x (columns, incl. PAD), y (rows)."""
        lon = (np.asarray(x, float) - PAD) / self.kx
        lat = np.asarray(y, float) / self.ky - 0.5 * np.pi
        a, b, c = np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)
        return np.column_stack([a, c, b] if pole else [a, b, c])

    # ---- build ------------------------------------------------------------------------------------
    def _ownership(self):
        """The exact owner at every grid node and sampled depth; per cell the cameras among its corners at
        all sampled depths and its 4 neighbours', packed as a bit per camera | exact << 6 | pole frame << 7."""
        J, I = np.meshgrid(np.arange(self.ncol), np.arange(self.ny + 1))
        dirs = self._grid_directions(J.ravel(), I.ravel())
        ws = np.linspace(0.0, self.w_max, W_SAMPLES)
        P = np.concatenate([dirs / max(w, 1e-9) for w in ws])
        # in blocks (the exact projection's temporaries are a few (N, n_cam) arrays): owner, and whether
        # each camera sees the point
        chosen = np.empty(len(P), np.intp)
        seen_all = np.empty((len(P), self.n_cam), bool)
        for s in range(0, len(P), _BUILD_BLOCK):
            b = P[s:s + _BUILD_BLOCK]
            chosen[s:s + _BUILD_BLOCK] = self.model._project_by_owner(b)[0]
            cosines = self.model._axis_cosines(b)
            for i in range(self.n_cam):
                seen_all[s:s + _BUILD_BLOCK, i] = self.model.sees(b, i, cosines[:, i])
        chosen = chosen.reshape(W_SAMPLES, self.ny + 1, self.ncol)
        bits = np.bitwise_or.reduce(np.left_shift(1, chosen).astype(np.int64), axis=0)
        cell = bits[:-1, :-1] | bits[:-1, 1:] | bits[1:, :-1] | bits[1:, 1:]
        # next to the head's poles a grid row spans all longitudes in a degree or so, where the cameras'
        # fitted rotations (tenths of a degree) decide the nearest axis, not the longitude: the cells of
        # the two rows at each pole take every camera that owns a node of their row
        for r in (0, 1, -2, -1):
            cell[r] = np.bitwise_or.reduce(cell[r])
        # a seam can cut a cell between corners that one camera owns (it runs close to an edge, or
        # curves, toward the poles): every cell takes its 4 edge neighbours' cameras as well
        up, down = np.r_[0, np.arange(cell.shape[0] - 1)], np.r_[np.arange(1, cell.shape[0]), cell.shape[0] - 1]
        cell = cell | cell[up] | cell[down] | np.roll(cell, 1, axis=1) | np.roll(cell, -1, axis=1)
        count = np.zeros(cell.shape, int)
        for i in range(self.n_cam):
            count += (cell >> i) & 1
        exact = count == 0
        lat = (np.arange(self.ny) + 0.5) / self.ky - 0.5 * np.pi
        pole = np.broadcast_to((np.abs(lat) > CAP_LATITUDE)[:, None], cell.shape)
        # which cameras see the cell (on their sensor): per camera, seen at all its corners and depths (bit
        # SEEN + k), or a sensor edge near it (bit UNSURE + k: also its 4 neighbours'), where sees decides
        seen_bits = np.zeros(cell.shape, np.int64)
        unsure_bits = np.zeros(cell.shape, np.int64)
        edge_of_own, sees_some = [], []
        for i in range(self.n_cam):
            seen = seen_all[:, i].reshape(W_SAMPLES, self.ny + 1, self.ncol)
            all_seen, any_seen = seen.all(axis=0), seen.any(axis=0)
            all_c = all_seen[:-1, :-1] & all_seen[:-1, 1:] & all_seen[1:, :-1] & all_seen[1:, 1:]
            any_c = any_seen[:-1, :-1] | any_seen[:-1, 1:] | any_seen[1:, :-1] | any_seen[1:, 1:]
            unsure = any_c & ~all_c
            unsure = unsure | unsure[up] | unsure[down] | np.roll(unsure, 1, axis=1) | np.roll(unsure, -1, axis=1)
            seen_bits |= all_c.astype(np.int64) << (_SEEN + i)
            unsure_bits |= unsure.astype(np.int64) << (_UNSURE + i)
            edge_of_own.append(unsure & (((cell >> i) & 1) != 0))
            sees_some.append(any_c | unsure)
        # where a sensor edge of one of its cameras passes near a cell that another camera sees some of, the
        # seam rule can hand a point to a camera the cell's samples never saw own anything (a sliver
        # between that edge and the seam): such cells take the exact projection (at the nadir gap's edge
        # no other camera sees anything, and the table's own rule holds)
        for i in range(self.n_cam):
            others = np.zeros(cell.shape, bool)
            for j in range(self.n_cam):
                if j != i:
                    others |= sees_some[j]
            exact |= edge_of_own[i] & others
        self.cells = (cell | (exact.astype(np.int64) << 6) | (pole.astype(np.int64) << 7) | seen_bits
                      | unsure_bits).astype(np.uint32)
        self.n_exact_cells = int(exact[:, PAD:PAD + self.nx].sum())
        self.n_seam_cells = int((count > 1)[:, PAD:PAD + self.nx].sum())

    def _tiles(self):
        """Per camera and indexing frame: Delta at the grid nodes within the model's view_limit of its
        axis (on its sensor or not: which cameras see a point is decided apart), its central differences
        along x and y, and two margins (self.margins): the seam margin and the sensor margin
        (model.sensor_margin: > 0 where the camera sees d); NaN elsewhere and around cells that fail the
        test (tiles_maps: in the maps' measure; the margins: where the maps' tile fails, or the margin
        itself, when the seam margin is computed from S, the sensor's from the model; where only the
        pixel tile fails its read is NaN anyway)."""
        J, I = np.meshgrid(np.arange(self.ncol), np.arange(self.ny + 1))
        shape = J.shape
        lon_n = (J - PAD) / self.kx
        lat_n = I / self.ky - 0.5 * np.pi
        self.tiles = np.full((shape[0], 2 * self.n_cam * self.ncol, 6), np.nan, np.float32)
        self.tiles_maps = self.tiles.copy()
        self.margins = np.full((shape[0], 2 * self.n_cam * self.ncol, 2), np.nan, np.float32)
        self.bad_cells = 0
        for f, pole in enumerate((False, True)):
            dirs = self._grid_directions(J.ravel(), I.ravel(), pole)
            for i in range(self.n_cam):
                near = np.flatnonzero(dirs @ self.axes[i] > np.cos(self.model.view_limit))
                S = self.model._through_camera(self.C[i] + dirs[near], i)[1]
                a, b, c = (S[:, 0], S[:, 2], S[:, 1]) if pole else (S[:, 0], S[:, 1], S[:, 2])
                delta = np.full((len(dirs), 2), np.nan)
                delta[near, 0] = np.arctan2(a, c) - lon_n.ravel()[near]
                delta[near, 0] = (delta[near, 0] + np.pi) % _TWO_PI - np.pi
                delta[near, 1] = np.arctan2(b, np.hypot(a, c)) - lat_n.ravel()[near]
                delta = delta.reshape(shape + (2,))
                gx = np.full_like(delta, np.nan)
                gy = np.full_like(delta, np.nan)
                gx[:, 1:-1] = 0.5 * (delta[:, 2:] - delta[:, :-2])
                gy[1:-1] = 0.5 * (delta[2:] - delta[:-2])
                margin = np.full((len(dirs), 2), np.nan)
                margin[near, 0] = self._margin(S, i)
                margin[near, 1] = self.model.sensor_margin(self.C[i] + dirs[near], i)
                t = f * self.n_cam + i
                cols = slice(t * self.ncol, (t + 1) * self.ncol)
                self.tiles[:, cols] = np.concatenate([delta, gx, gy], axis=2)
                self.margins[:, cols] = margin.reshape(shape + (2,))
                self.tiles_maps[:, cols] = self.tiles[:, cols]
                bad, bad_maps, bad_margin = self._tile_test(i, pole)
                self.bad_cells += int(bad.sum())
                tile, tile_maps, margins = self.tiles[:, cols], self.tiles_maps[:, cols], self.margins[:, cols]
                for dy in (0, 1):
                    for dx in (0, 1):
                        tile[dy:dy + bad.shape[0], dx:dx + bad.shape[1]][bad] = np.nan
                        tile_maps[dy:dy + bad.shape[0], dx:dx + bad.shape[1]][bad_maps] = np.nan
                        for c in (0, 1):
                            margins[dy:dy + bad.shape[0], dx:dx + bad.shape[1], c][bad_maps | bad_margin[..., c]] = np.nan

    def _tile_test(self, i, pole):
        """(ny, ncol - 1) bool twice and (ny, ncol - 1, 2): tile cells whose read (as the runtime reads
        it) misses the exact projection through camera i by more than half the tolerance (a cell's worst
        point is off by more than its test points) at either of two test points, both where cv2.remap's
        rounding of the weights is largest (1/64 of a cell off its 1/32 steps), one near the centre, one
        near a corner: in pixels, and in the maps' measure (geometry.map_pixel_error: beyond 60 deg of
        latitude du counts less, so cells near the poles pass);
        and per margin those where it is off by more than half its threshold (TILE_SEAM_MARGIN,
        SENSOR_MARGIN_PX) where that could flip its sign."""
        t = (self.n_cam if pole else 0) + i
        v = self.tiles[:, t * self.ncol:(t + 1) * self.ncol, 0]
        corners = np.isfinite(v[:-1, :-1]) & np.isfinite(v[1:, 1:]) & np.isfinite(v[1:, :-1]) & np.isfinite(v[:-1, 1:])
        valid = np.flatnonzero(corners.ravel())
        bad = np.zeros(corners.size, bool)
        bad_maps = np.zeros(corners.size, bool)
        bad_margin = np.zeros((corners.size, 2), bool)
        # near the head's poles a direction error moves u by 1 / cos(latitude): weigh each test point's
        # error by the cell's worst latitude (over its corners) against its own
        J, I = np.meshgrid(np.arange(self.ncol), np.arange(self.ny + 1))
        node_cos = np.sqrt(1.0 - self._grid_directions(J.ravel(), I.ravel(), pole)[:, 1] ** 2).reshape(J.shape)
        cell_cos = np.minimum.reduce([node_cos[:-1, :-1], node_cos[1:, :-1], node_cos[:-1, 1:], node_cos[1:, 1:]])
        cell_cos = np.maximum(cell_cos.ravel()[valid], 1e-6)
        for off in (0.5 + 1.0 / 64, 0.125 + 1.0 / 64):
            J, I = np.meshgrid(np.arange(self.ncol - 1) + off, np.arange(self.ny) + off)
            d = self._grid_directions(J.ravel()[valid], I.ravel()[valid], pole)
            exact, S = self.model._through_camera(self.C[i] + d, i)
            cam = np.full(len(d), i, np.intp)
            u, v, _, margin = self._through(*(np.ascontiguousarray(d[:, k]) for k in range(3)), cam,
                                            np.full(len(d), pole), margin_rows=slice(None), refine_margin=False)
            du = np.abs(u - exact[:, 0])
            du = np.minimum(du, self.W - du)
            err = np.hypot(du, v - exact[:, 1])
            err *= np.sqrt(1.0 - d[:, 1] ** 2) / cell_cos
            bad[valid[~(err <= 0.5 * self.tolerance_px)]] = True
            for_maps = map_pixel_error(np.column_stack([u, v]), exact, (self.W, self.H))
            bad_maps[valid[~(for_maps <= 0.5 * self.tolerance_px)]] = True
            # the margins: off by more than half their threshold where that could flip their sign
            truth = (self._margin(S, i), self.model.sensor_margin(self.C[i] + d, i))
            for c, threshold in enumerate((TILE_SEAM_MARGIN, SENSOR_MARGIN_PX)):
                m_err = np.abs(margin[:, c] - truth[c])
                could_flip = ~(np.abs(margin[:, c]) > 2.0 * m_err + threshold)
                bad_margin[valid[~(m_err <= 0.5 * threshold) & could_flip], c] = True
        return bad.reshape(corners.shape), bad_maps.reshape(corners.shape), bad_margin.reshape(corners.shape + (2,))

    # ---- evaluation -------------------------------------------------------------------------------
    def _pano_uv(self, X, Y, Z):
        """Panorama pixels of head-frame directions (components, any length), to ~1e-7 rad."""
        h = fast_hypot(X, Z)
        lon = fast_atan2(-X, -Z, h)                   # = lon + pi, in [0, 2 pi)
        colat = fast_atan2(h, -Y, fast_hypot(h, Y))   # = lat + pi / 2, in [0, pi]
        u = lon * (self.W / _TWO_PI) - 0.5
        u -= self.W * (u >= self.W - 0.5)
        return u, colat * (self.H / np.pi) - 0.5

    def _through(self, dX, dY, dZ, cam, pole, jacobian=False, margin_rows=None, refine_margin=True, maps=False):
        """Pixels (u, v) of points d = p - C_cam (components) through camera ``cam`` (N,) from the tiles
        (NaN where they cannot say), with jacobian dq/dd (N, 2, 3), and for margin_rows (indices or a
        slice) its margins (k, 2): the seam margin of the result for that camera (> 0 where it owns it),
        the margin tile's or, where that is within TILE_SEAM_MARGIN of zero or NaN (and refine_margin;
        an array: also at the margin rows it marks),
        computed from the tabulated S; and the sensor margin (> 0 where the camera sees the point).
        maps: the tiles tested in the maps' measure (map_pixel_error) rather than in pixels."""
        any_pole = bool(pole.any())
        if any_pole:
            a, b, c = dX, np.where(pole, dZ, dY), np.where(pole, dY, dZ)
        else:
            a, b, c = dX, dY, dZ
        h = fast_hypot(a, c)
        lon = fast_atan2(a, c, h)                   # [0, 2 pi)
        colat = fast_atan2(h, -b, fast_hypot(h, b))  # lat + pi / 2
        x = lon * self.kx + self._offsets[cam + self.n_cam * pole]
        y = colat * self.ky
        x32, y32 = x.astype(np.float32), y.astype(np.float32)
        vals = _remap_points(self.tiles_maps if maps else self.tiles, x32, y32)
        # cv2.remap weighs at the coordinates rounded to 1/32 of a cell; the tile's derivatives take
        # the read back to the exact coordinates (which leaves bilinear interpolation's own error).
        # The correction is small: float32 holds it to 1e-9 rad.
        rx = (x - np.rint(x32 * np.float32(32)) * (1.0 / 32)).astype(np.float32)
        ry = (y - np.rint(y32 * np.float32(32)) * (1.0 / 32)).astype(np.float32)
        n = len(x)
        d_lon, d_lat, gx_lon, gx_lat, gy_lon, gy_lat = (t.reshape(-1)[:n] for t in cv2.split(vals))
        margin = None if margin_rows is None else \
            _remap_points(self.margins, x32[margin_rows], y32[margin_rows]).reshape(-1, 2)[:len(x32[margin_rows])]
        if jacobian:
            # d(lon, lat)_out / d(lon, lat)_d = G = I + the tile's derivatives (per cell) times cells per radian
            g00, g01 = 1.0 + gx_lon * self.kx, gy_lon * self.ky
            g10, g11 = gx_lat * self.kx, 1.0 + gy_lat * self.ky
        gx_lon *= rx
        gy_lon *= ry
        d_lon += gx_lon
        d_lon += gy_lon
        lon_out = lon + d_lon
        gx_lat *= rx
        gy_lat *= ry
        d_lat += gx_lat
        d_lat += gy_lat
        lat_out = colat + d_lat        # still + pi / 2
        u = lon_out * (self.W / _TWO_PI) + (0.5 * self.W - 0.5)
        u -= self.W * (u >= self.W - 0.5)
        v = lat_out * (self.H / np.pi) - 0.5
        if any_pole:
            k = np.flatnonzero(pole)
            cl, sl = (t.reshape(-1) for t in cv2.polarToCart(None, lat_out[k] - 0.5 * np.pi))
            co, so = (t.reshape(-1) for t in cv2.polarToCart(None, lon_out[k]))
            Sa, Sb, Sc = cl * so, sl, cl * co      # the pole frame's (x, z, y) of S
            u[k], v[k] = self._pano_uv(Sa, Sc, Sb)
            trig = cl, sl, co, so
        if margin is not None and refine_margin is not False:
            close = ~(np.abs(margin[:, 0]) >= TILE_SEAM_MARGIN)        # NaN too: its cell failed
            if isinstance(refine_margin, np.ndarray):
                close |= refine_margin
            close = np.flatnonzero(close)
            # where the camera surely does not see the point its margin does not matter (the nadir's
            # gap, where every margin is near zero): NaN, which the choice asks sees about
            blind = margin[close, 1] <= -SENSOR_MARGIN_PX
            margin[close[blind], 0] = np.nan
            close = close[~blind]
            if len(close):
                rows = close if isinstance(margin_rows, slice) else margin_rows[close]
                margin[close, 0] = self._tabulated_margin(lon_out, lat_out, cam, pole, rows)
        if not jacobian:
            return u, v, None, margin
        # d(lon, lat)_d / d(a, b, c) = A; all per component (small matrices per point cost numpy dearly)
        h2 = h * h
        inv_h2 = 1.0 / h2
        kk = 1.0 / (h * (h2 + b * b))
        A0 = (c * inv_h2, 0.0, -a * inv_h2)
        A1 = (-a * b * kk, h2 * kk, -c * b * kk)
        GA0 = [g00 * x0 + g01 * x1 for x0, x1 in zip(A0, A1)]
        GA1 = [g10 * x0 + g11 * x1 for x0, x1 in zip(A0, A1)]
        # component-major storage: J[:, a, i] is contiguous, which is how chain_pose reads it
        Jc = np.empty((2, 3, n))
        su, sv = self.W / _TWO_PI, self.H / np.pi
        for j in range(3):
            np.multiply(GA0[j], su, out=Jc[0, j])
            np.multiply(GA1[j], sv, out=Jc[1, j])
        J = Jc.transpose(2, 0, 1)
        if any_pole:
            cl, sl, co, so = trig
            x, y, z = cl * so, cl * co, sl                     # S in the head frame (unit)
            rho2 = x * x + z * z
            ku, kv = su / rho2, sv / np.sqrt(rho2)
            ju = (ku * z, 0.0, -ku * x)
            jv = (-kv * x * y, kv * rho2, -kv * z * y)
            d_lon = (cl * co, -cl * so, 0.0)                   # dS / d lon_out, dS / d lat_out
            d_lat = (-sl * so, -sl * co, cl)
            dot = lambda f, g: f[0] * g[0] + f[1] * g[1] + f[2] * g[2]
            P = ((dot(ju, d_lon), dot(ju, d_lat)), (dot(jv, d_lon), dot(jv, d_lat)))
            head_col = (0, 2, 1)   # columns (a, b, c) = (x, z, y) back to (x, y, z)
            for j in range(3):
                ga0, ga1 = GA0[j][k], GA1[j][k]
                Jc[0, head_col[j], k] = P[0][0] * ga0 + P[0][1] * ga1
                Jc[1, head_col[j], k] = P[1][0] * ga0 + P[1][1] * ga1
        return u, v, J, margin

    def _tabulated_margin(self, lon_out, colat_out, cam, pole, rows):
        """Seam margins (see _margin) of the tabulated S (its frame's longitude and colatitude) at rows."""
        cl, sl = (t.reshape(-1) for t in cv2.polarToCart(None, colat_out[rows] - 0.5 * np.pi))
        co, so = (t.reshape(-1) for t in cv2.polarToCart(None, lon_out[rows]))
        a, b, c = cl * so, sl, cl * co
        pr = pole[rows]
        S = np.column_stack([a, np.where(pr, c, b), np.where(pr, b, c)])   # the pole frame's (x, z, y)
        return self._margin(S, cam[rows])

    def _margin(self, S, cam):
        """(N,): camera cam's (an index, or one per point) seam score at the unit directions S (N, 3)
        less the best other camera's, of those that see its sphere point (> 0: cam owns the direction)."""
        return self.model.regions(S, cam)[1]

    def _sees(self, X, Y, Z, cams, word, sensor):
        """model.sees for points (components) each with its own camera cams (N,), from their cells'
        words where the cell says, else from the sensor margins read (sensor) where they are at least
        SENSOR_MARGIN_PX from zero, else computed."""
        seen = ((word >> (_SEEN + cams)) & 1).astype(bool)
        unsure = ((word >> (_UNSURE + cams)) & 1).astype(bool)
        seen |= unsure & (sensor >= SENSOR_MARGIN_PX)
        ask = np.flatnonzero(unsure & ~(np.abs(sensor) >= SENSOR_MARGIN_PX))
        if len(ask):
            seen[ask] = self.model.sees(np.column_stack([X[ask], Y[ask], Z[ask]]), cams[ask])
        return seen

    def _choose_owner(self, multi, X, Y, Z, word, slot_row, slot_pos, slot_cam, u, v, J, margin, owner=None):
        """The model's rule (_project_by_owner's) for the points multi whose cell several cameras own
        (seams, junctions): the first camera in the layout's order that owns its result (sees the point,
        and its seam margin is positive); if none does (a stitching gap), the exact path. Per point multi[i], its cell's cameras in the layout's order: slot_cam[i, r] (-1 past
        the last), the row of u, v, J holding the point through it slot_row[i, r], and its row of
        margin (k, 2) slot_pos[i, r]; word the cells' words. A camera tried before the owner that sees
        the point but whose margin is within seam_margin of zero (or a tile that cannot say) leaves the
        point to the exact path (u = NaN). Writes the points' own rows of u, v, J (and owner, if given:
        the camera taken) in place."""
        k, ranks = slot_cam.shape
        first = np.full(k, -1)           # the owner's rank, once found
        open_ = np.ones(k, bool)         # neither an owner nor an undecided camera yet
        for r in range(ranks):
            has = np.flatnonzero(open_ & (slot_cam[:, r] >= 0)) if r > 1 else \
                (np.arange(k) if r == 0 else np.flatnonzero(open_))     # every point has two cameras
            if not len(has):
                break
            pos = slot_pos[has, r]
            m_r = margin[pos, 0]
            # a camera that does not see the point cannot own it, whatever its margin (in a stitching gap
            # all the margins can be near zero: the cameras' scores meet at the head's nadir)
            cand = np.flatnonzero(~(m_r <= -self.seam_margin))     # NaN too
            if not len(cand):
                continue
            c, p = has[cand], multi[has[cand]]
            seen = self._sees(X[p], Y[p], Z[p], slot_cam[c, r], word[c], margin[pos[cand], 1])
            m_c = m_r[cand]
            owns = seen & (m_c >= self.seam_margin)
            first[c[owns]] = r
            open_[c[seen & ~(np.abs(m_c) >= self.seam_margin)]] = False   # undecided
            open_[c[owns]] = False
        own = np.flatnonzero(first >= 0)
        if len(own):
            self._take_rows(multi[own], slot_row[own, first[own]], u, v, J)
            if owner is not None:
                owner[multi[own]] = slot_cam[own, first[own]]
        # undecided, or no camera owns it (a stitching gap, where the model's rule compares the seeing
        # cameras' margins): the exact path
        u[multi[first < 0]] = np.nan

    def _nearest_axis(self, X, Y, Z, mask):
        """(N,): of the cameras in each point's mask (bits), the one whose axis is nearest the point's
        direction from its centre."""
        best, best_cos = np.zeros(len(X), np.intp), np.full(len(X), -np.inf)
        for j in range(self.n_cam):
            has = np.flatnonzero((mask >> j) & 1)
            dx, dy, dz = X[has] - self.C[j, 0], Y[has] - self.C[j, 1], Z[has] - self.C[j, 2]
            cos = (dx * self.axes[j, 0] + dy * self.axes[j, 1] + dz * self.axes[j, 2]) / np.sqrt(dx * dx + dy * dy + dz * dz)
            better = cos > best_cos[has]
            best[has[better]], best_cos[has[better]] = j, cos[better]
        return best

    @staticmethod
    def _take_rows(to, frm, u, v, J):
        u[to], v[to] = u[frm], v[frm]
        if J is not None:
            J[to] = J[frm]

    def project_block(self, p, jacobian=False):
        """Table projection of a block (best ~32k points): q (N, 2), dq/dp (N, 2, 3) or None, and the
        indices the exact path must redo (their rows are NaN; non-finite points stay NaN, unlisted)."""
        return self._block(p, jacobian)[:3]

    def map_block(self, p):
        """For maps: q (N, 2) within the tolerance in the maps' measure (geometry.map_pixel_error: pixels
        but beyond 60 deg of latitude), the camera each point went through (N,), and the indices the
        exact path must redo (as project_block)."""
        q, _, rest, owner = self._block(p, False, maps=True, owners=True)
        return q, owner, rest

    def _block(self, p, jacobian, maps=False, owners=False):
        n = len(p)
        # room for the seam points' other cameras after the n points (one _through call for all)
        spare = n // 8 + 16
        X, Y, Z = (np.empty(n + spare) for _ in range(3))
        for k, A in enumerate((X, Y, Z)):
            A[:n] = p[:, k]
        X0, Y0, Z0 = X[:n], Y[:n], Z[:n]
        # the ownership cell, from cv2.phase (its 2e-4 rad only matter at a cell's edge, and the cells'
        # camera sets include their neighbours')
        h = cv2.magnitude(X0, Z0).reshape(-1)
        x = cv2.phase(Z0, X0).reshape(-1) * self.kx + PAD
        y = cv2.phase(-Y0, h).reshape(-1) * self.ky
        r2 = h * h + Y0 * Y0
        ok = (r2 > 1.0 / (self.w_max * self.w_max)) & (r2 < np.inf)   # False for NaN too
        if not ok.all():
            off = np.flatnonzero(~ok)
            x[off], y[off] = PAD, 0.0
            X[off], Y[off], Z[off] = 1.0, 1.0, 1.0   # placeholders (X, Y, Z are copies), redone exactly
        ix = x.astype(np.int32)
        iy = np.minimum(y.astype(np.int32), self.ny - 1)
        cell = iy * (self.ncol - 1) + ix
        code = self._cell_code[cell]
        kind = code & 3
        ok &= kind != 2
        multi = np.flatnonzero((kind == 1) & ok)
        nm = len(multi)
        c1 = (code >> 3).astype(np.intp)
        gap = np.flatnonzero(kind == 3)
        if len(gap):
            c1[gap] = self._nearest_axis(X[gap], Y[gap], Z[gap], self._cells_flat[cell[gap]] & 63)
        word = self._cells_flat[cell[multi]]
        # the points of several cameras' cells through each of them after the n points (one _through
        # call for all): per point its cameras by rank (their order in the layout), and where each
        # (point, camera) is among the rows / margins
        mask = word & 63
        ranks = int(_CAMERAS[mask].max()) if nm else 0
        slot_row = np.full((nm, ranks), -1)
        slot_pos = np.full((nm, ranks), -1)
        slot_cam = np.full((nm, ranks), -1)
        at = np.arange(nm)
        if nm:
            slot_row[:, 0], slot_pos[:, 0], slot_cam[:, 0] = multi, at, c1[multi]
        above_first = mask & (mask - 1)          # the cameras after the first (its lowest bit cleared)
        extra = [np.flatnonzero((above_first >> j) & 1) for j in range(self.n_cam)]
        ep = np.concatenate(extra)
        ec = np.repeat(np.arange(self.n_cam), [len(x) for x in extra])
        e = len(ep)
        rank = _RANK[mask[ep], ec]
        slot_row[ep, rank], slot_pos[ep, rank], slot_cam[ep, rank] = n + np.arange(e), nm + np.arange(e), ec
        if e > spare:
            X, Y, Z = (np.concatenate([A[:n], np.empty(e)]) for A in (X, Y, Z))
        m = n + e
        cam = np.empty(m, np.intp)
        pole = np.empty(m, bool)
        cam[:n] = c1
        cam[n:] = ec
        np.not_equal(code & 4, 0, out=pole[:n])
        pole[n:] = pole[multi[ep]]
        for A in (X, Y, Z):
            np.take(A, multi[ep], out=A[n:m])
        X, Y, Z = X[:m], Y[:m], Z[:m]
        # every point goes through the table (no compaction: gathers cost more than the arithmetic);
        # those it does not hold are redone exactly below
        rows = np.concatenate([multi, np.arange(n, m)])
        # at junctions (three or more cameras) the seam margin is not smooth (its best other camera
        # changes): computed from S there, whatever its tile says
        junction = _CAMERAS[mask] >= 3
        Cx, Cy, Cz = (np.take(self._C_columns[k], cam) for k in range(3))
        u, v, J, margin = self._through(X - Cx, Y - Cy, Z - Cz, cam, pole,
                                        jacobian, margin_rows=rows, maps=maps,
                                        refine_margin=np.concatenate([junction, junction[ep]]))
        owner = cam[:n].copy() if owners else None
        if nm:
            self._choose_owner(multi, X, Y, Z, word, slot_row, slot_pos, slot_cam, u, v, J, margin, owner)
        u, v = u[:n], v[:n]
        if jacobian:
            J = J[:n]
        q = np.column_stack([u, v])
        done = ok & np.isfinite(u + v)
        if jacobian:
            done &= np.isfinite(J.reshape(n, 6) @ np.ones(6))   # NaN and inf carry through the sum
        rest = np.flatnonzero(~done)
        if len(rest):
            q[rest] = np.nan
            if jacobian:
                J[rest] = np.nan
            rest = rest[np.all(np.isfinite(p[rest]), axis=1)]
        return q, J, rest, owner
