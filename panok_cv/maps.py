"""Maps for cv2.remap from a model's samples: initUndistortRectifyMap's interpolation.

The raw pixel is sampled (CameraModel.map_samples: through the model's table, if it has one, with the
camera each sample went through) on a grid of MAP_CELL_PX cells of the output view, and each cell
filled the cheapest way its test allows (interpolated_map): bilinear in the raw pixels between
curvature-refined nodes; bilinear in the raw direction less the output pixel's own; at seams and next
to them in half cells with sampled corners, and pixel by pixel for the rest. The result is within
MAP_TOLERANCE_PX of the exact map in geometry.map_pixel_error's measure (tested).
"""
import cv2
import numpy as np

from .geometry import pano
from .geometry.fast_angles import fast_atan2, fast_hypot

MAP_CELL_PX = 8           # maps are sampled on this grid and interpolated inside a cell ...
MAP_TOLERANCE_PX = 1 / 32  # ... where that is within this of the exact map (cv2.remap interpolates in 1/32 px steps)
HALF_CELL_LATITUDE = np.deg2rad(75.0)   # seams' half cells interpolate raw pixels only this far from the equator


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

    def row_directions(self, r0, r1):
        """Directions of all pixels of rows r0..r1-1 as three (n,) component arrays (row-major)."""
        x = np.arange(self.w, dtype=np.float64)
        y = np.arange(r0, r1, dtype=np.float64)
        if self.Kinv is None:   # separable: longitude by column, latitude by row
            lon = ((x + 0.5) / self.w - 0.5) * (2 * np.pi)
            lat = ((y + 0.5) / self.h - 0.5) * np.pi
            cl, sl = np.cos(lat)[:, None], np.sin(lat)[:, None]
            d = (cl * np.sin(lon)[None, :], np.broadcast_to(sl, (len(y), self.w)), cl * np.cos(lon)[None, :])
        else:
            K = self.Kinv
            X, Y = x[None, :], y[:, None]
            d = tuple(K[i, 0] * X + K[i, 1] * Y + K[i, 2] for i in range(3))
            norm = 1.0 / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            d = tuple(di * norm for di in d)
        R = self.R
        return [(d[0] * R[0, k] + d[1] * R[1, k] + d[2] * R[2, k]).ravel() for k in range(3)]


def interpolated_map(image_size, samples_of, view):
    """(mapx, mapy) float32 of the w x h view from samples_of(output pixels (N, 2)) -> (raw pixels
    (N, 2), camera (N,)) at the corners of MAP_CELL_PX cells (nodes), each cell filled by the first of
    these that its test allows:

    1. bilinear in the raw pixels themselves (u unwrapped across the panorama's seam; in an upright
       panorama u's correction times cos(latitude)) between nodes refined to half cells by their
       curvature (_half_cell_nodes; cv2.resize, float weights): where the cell's 4 x 4 nodes went
       through one camera, their differences bound its error (_way1_error) within a quarter of the
       tolerance and its centre pixel's sample agrees within half of it;
    2. bilinear in S - d, d the output pixel's own direction and S the raw pixel's (small and smooth
       also next to the poles, where u is not), d exact per pixel: where the same holds but the
       bound, and the centre pixel agrees;
    3. the rest (seams, and cells next to them: a seam's corner, where a sensor's edge meets it, can
       reach into a cell between its nodes) in half cells (_half_cells), pixel by pixel where those
       cannot say."""
    c = MAP_CELL_PX
    w, h = view.w, view.h
    W, H = image_size
    nx, ny = -(-w // c) + 2, -(-h // c) + 2       # a node beyond each border, cropped below
    gx = np.arange(nx) * c - c + (c - 1) / 2.0     # node k sits at pixel c (k - 1) + (c - 1) / 2,
    gy = np.arange(ny) * c - c + (c - 1) / 2.0     # where cv2.resize's pixel-centre convention puts it
    GX, GY = np.meshgrid(gx, gy)
    q_node = np.column_stack([GX.ravel(), GY.ravel()])
    node, node_cam = samples_of(q_node)
    node, node_cam = node.reshape(ny, nx, 2), node_cam.reshape(ny, nx)
    finite = np.all(np.isfinite(node), axis=2)
    # way 1, everywhere: the nodes refined to half cells by their curvature, then bilinear. In an
    # upright corrected panorama u is interpolated as its correction times cos(latitude), which
    # stays smooth toward the poles (u itself does not), and divided by it per pixel row
    upright = view.Kinv is None and np.array_equal(view.R, np.eye(3))
    if upright:
        u_ref = lambda x: (x + 0.5) * (W / w) - 0.5                   # the output pixel's own u
        cos_ref = lambda y: np.maximum(np.abs(np.cos(((y + 0.5) / h - 0.5) * np.pi)), 1e-6)
        U = np.where(finite, pano.wrap_du(node[..., 0] - u_ref(gx)[None, :], W), 0.0) * cos_ref(gy)[:, None]
    else:
        U = _unwrapped_u(np.where(finite, node[..., 0], 0.0), W)
    s = c // 2
    refined = np.dstack([_half_cell_nodes(U), _half_cell_nodes(np.where(finite, node[..., 1], 0.0))])
    crop_x, crop_y = int(round(s / 2 - 0.5 - gx[0])), int(round(s / 2 - 0.5 - gy[0]))   # node 0's pixel
    mapx, mapy = (cv2.resize(np.ascontiguousarray(refined[..., k], dtype=np.float32),
                             (refined.shape[1] * s, refined.shape[0] * s),
                             interpolation=cv2.INTER_LINEAR)[crop_y:crop_y + h, crop_x:crop_x + w] for k in (0, 1))
    if upright:
        mapx = mapx * (1.0 / cos_ref(np.arange(h))).astype(np.float32)[:, None] \
            + u_ref(np.arange(w)).astype(np.float32)[None, :]
    _wrap_u(mapx, W)
    delta = pano.sphere_from_pano(node.reshape(-1, 2), image_size, radius=1.0) - view.directions(q_node)
    delta = np.nan_to_num(delta, nan=0.0).reshape(ny, nx, 3)
    # the test: every cell between nodes (pixels c k - c/2 ... c k + c/2 - 1) at its centre (way 1's
    # refined centre node, way 2's largest error) against the sample there; way 1's error between
    # its refined nodes is bounded from the nodes' differences below
    half = c // 2
    kx, ky = np.arange(nx - 1), np.arange(ny - 1)
    ok1 = finite[:-1, :-1] & finite[1:, 1:] & finite[1:, :-1] & finite[:-1, 1:]
    ok2 = ok1.copy()
    # way 1's own error, from the nodes' differences (u weighed as map_pixel_error weighs it), within a
    # quarter of the tolerance: next to the poles u is far from quadratic
    lat = ((np.where(finite, node[..., 1], 0.0) + 0.5) / H - 0.5) * np.pi
    u_weight = np.minimum(1.0, np.cos(lat) / np.cos(pano.MAP_FULL_LATITUDE))
    u_weight = np.maximum.reduce([u_weight[:-1, :-1], u_weight[1:, :-1], u_weight[:-1, 1:], u_weight[1:, 1:]])
    if upright:   # U is u's correction times cos(latitude): its error in u, the largest in the cell
        u_weight = u_weight / np.minimum(cos_ref(gy[:-1]), cos_ref(gy[1:]))[:, None]
    ok1 &= np.hypot(u_weight * _way1_error(U), _way1_error(np.where(finite, node[..., 1], 0.0))) \
        <= 0.25 * MAP_TOLERANCE_PX
    # the refinement reads the 4 x 4 nodes around a cell: all finite, all through one camera
    kernel = np.ones((4, 4), np.uint8)
    ok1 &= cv2.erode(finite.astype(np.uint8), kernel, anchor=(1, 1), borderType=cv2.BORDER_REPLICATE)[:-1, :-1] > 0
    cam32 = node_cam.astype(np.float32)
    block_one_camera = (cv2.erode(cam32, kernel, anchor=(1, 1), borderType=cv2.BORDER_REPLICATE)
                        == cv2.dilate(cam32, kernel, anchor=(1, 1), borderType=cv2.BORDER_REPLICATE))[:-1, :-1]
    ok1 &= block_one_camera
    one_camera = (node_cam[:-1, :-1] == node_cam[1:, 1:]) & (node_cam[1:, :-1] == node_cam[:-1, 1:]) \
        & (node_cam[:-1, :-1] == node_cam[1:, :-1])
    cx, cy = np.clip(kx * c, 0, w - 1), np.clip(ky * c, 0, h - 1)
    CX, CY = np.meshgrid(cx, cy)
    truth, cam = samples_of(np.column_stack([CX.ravel(), CY.ravel()]).astype(np.float64))
    truth, cam = truth.reshape(CX.shape + (2,)), cam.reshape(CX.shape)
    one_camera &= cam == node_cam[:-1, :-1]
    ok1 &= one_camera & (pano.map_pixel_error(np.stack([mapx[CY, CX], mapy[CY, CX]], axis=-1), truth, (W, H))
                         <= 0.5 * MAP_TOLERANCE_PX)
    ok2 &= one_camera & block_one_camera & ~ok1      # next to a seam: way 3's half cells
    # way 2's own bound from the curvature of S - d at the nodes (its centre test misses an error that
    # peaks at the edges, with opposite curvatures along the axes): a direction error of e rad moves a
    # map pixel by at most e W / (2 pi) min(1 / cos(latitude), 2) in map_pixel_error's measure
    lat_cell = np.maximum.reduce([np.abs(lat[:-1, :-1]), np.abs(lat[1:, :-1]), np.abs(lat[:-1, 1:]), np.abs(lat[1:, 1:])])
    px_per_rad = (W / (2 * np.pi)) * np.minimum(1.0 / np.maximum(np.cos(lat_cell), 1e-6), 2.0)
    ok2 &= _bilinear_bound(np.linalg.norm(_second_differences(delta, 1), axis=-1),
                           np.linalg.norm(_second_differences(delta, 0), axis=-1)) * px_per_rad \
        <= 0.25 * MAP_TOLERANCE_PX
    # way 2's test, where way 1 failed: S - d bilinear at the test pixel (its place in its cell)
    ty, tx = np.nonzero(ok2)
    if len(ty):
        fx, fy = ((cx[tx] - gx[tx]) / c)[:, None], ((cy[ty] - gy[ty]) / c)[:, None]
        d_cell = (1 - fy) * ((1 - fx) * delta[ty, tx] + fx * delta[ty, tx + 1]) \
            + fy * ((1 - fx) * delta[ty + 1, tx] + fx * delta[ty + 1, tx + 1])
        way2 = _from_sphere_delta(image_size, view.directions(np.column_stack([cx[tx], cy[ty]]).astype(np.float64)), d_cell)
        ok2[ty, tx] = pano.map_pixel_error(way2, truth[ty, tx], (W, H)) <= 0.5 * MAP_TOLERANCE_PX
    # way 2 where it is needed: over whole rows of cells where they are many (next to the poles;
    # cv2.resize of S - d over the band), else pixel by pixel from each cell's four nodes
    dense = ok2.mean(axis=1) >= 0.25
    for k0, k1 in _runs(np.flatnonzero(dense)):
        r0, r1 = max(0, k0 * c - half), min(h, (k1 + 1) * c - half)
        band = cv2.resize(delta[k0:k1 + 2].astype(np.float32), (nx * c, (k1 - k0 + 2) * c),
                          interpolation=cv2.INTER_LINEAR)
        first = (k0 - 1) * c                            # the band's first row: node row k0's place
        band = band[r0 - first:r1 - first, c:c + w]
        uv2 = _from_sphere_delta(image_size, np.column_stack(view.row_directions(r0, r1)),
                                      band.reshape(-1, 3).astype(np.float64))
        top = k0 * c - half                             # the first cell row's first pixel row
        take = np.repeat(np.repeat(ok2[k0:k1 + 1], c, axis=0), c, axis=1)[r0 - top:r1 - top, half:half + w]
        mapx[r0:r1][take] = uv2[:, 0].reshape(r1 - r0, w)[take]
        mapy[r0:r1][take] = uv2[:, 1].reshape(r1 - r0, w)[take]
    by, bx = np.nonzero(ok2 & ~dense[:, None])
    if len(by):
        Up, Vp = _cell_pixels(by, bx, c, w, h)
        q = np.column_stack([Up, Vp]).astype(np.float64)
        cell_x, cell_y = (Up + half) // c, (Vp + half) // c      # pixel -> the cell it lies in
        fx, fy = ((Up - gx[cell_x]) / c)[:, None], ((Vp - gy[cell_y]) / c)[:, None]
        flat = delta.reshape(-1, 3)
        i00 = cell_y * nx + cell_x
        d_px = (1 - fy) * ((1 - fx) * np.take(flat, i00, axis=0) + fx * np.take(flat, i00 + 1, axis=0)) \
            + fy * ((1 - fx) * np.take(flat, i00 + nx, axis=0) + fx * np.take(flat, i00 + nx + 1, axis=0))
        uv2 = _from_sphere_delta(image_size, view.directions(q), d_px)
        mapx[Vp, Up], mapy[Vp, Up] = uv2[:, 0], uv2[:, 1]
    # way 3: the rest; at seams and next to them in half cells, pixel by pixel where they cannot say
    # (and where ways 1 and 2 failed for accuracy alone: a half cell would be no better)
    by, bx = np.nonzero(~(ok1 | ok2) & ~(one_camera & block_one_camera))
    if len(by):
        Up, Vp = _half_cells(image_size, samples_of, node, node_cam, by, bx, gx, gy, c, w, h, mapx, mapy)
        q = samples_of(np.column_stack([Up, Vp]).astype(np.float64), cameras=False)[0]
        mapx[Vp, Up], mapy[Vp, Up] = q[:, 0], q[:, 1]
    by, bx = np.nonzero(~(ok1 | ok2) & one_camera & block_one_camera)
    if len(by):
        Up, Vp = _cell_pixels(by, bx, c, w, h)
        q = samples_of(np.column_stack([Up, Vp]).astype(np.float64), cameras=False)[0]
        mapx[Vp, Up], mapy[Vp, Up] = q[:, 0], q[:, 1]
    return np.ascontiguousarray(mapx, dtype=np.float32), np.ascontiguousarray(mapy, dtype=np.float32)


def _half_cells(image_size, samples_of, node, node_cam, by, bx, gx, gy, c, w, h, mapx, mapy):
    """Way 3's first step for the cells (by, bx): samples at their edges' midpoints and centres, so
    that each cell is four half cells with sampled corners, and at a test pixel in each half cell
    (5/8 of it along both axes). A half cell is filled by bilinear interpolation between its corners
    (u unwrapped from the first) where its corners and test pixel went through one camera, the test
    agrees within MAP_TOLERANCE_PX / 2 (geometry.map_pixel_error), and the curvature along each axis,
    from the cell's samples on a line of three through one camera at its edges (second difference
    D2: bilinear's error along that axis at most D2 / 8), bounds the error within a quarter of it:
    with opposite curvatures along the two axes the error peaks at the edges, where no single test
    pixel sees it. Returns the pixels (columns, rows) of the other half cells."""
    W, H = image_size
    s = c // 2
    t = (s * 5) // 8
    k = len(by)
    grid = np.empty((k, 3, 3, 2))
    cams = np.empty((k, 3, 3))
    for a in (0, 2):
        for b in (0, 2):
            grid[:, a, b] = node[by + a // 2, bx + b // 2]
            cams[:, a, b] = node_cam[by + a // 2, bx + b // 2]
    new = [(0, 1), (1, 0), (1, 1), (1, 2), (2, 1)]
    quarters = [(a, b) for a in (0, 1) for b in (0, 1)]
    x0 = np.concatenate([bx * c - c // 2 + b * s for a, b in quarters])      # half cells' first pixels
    y0 = np.concatenate([by * c - c // 2 + a * s for a, b in quarters])
    px = np.concatenate([gx[bx] + s * b for a, b in new] + [x0 + t])
    py = np.concatenate([gy[by] + s * a for a, b in new] + [y0 + t])
    q, cam = samples_of(np.column_stack([px, py]).astype(np.float64))
    for j, (a, b) in enumerate(new):
        grid[:, a, b], cams[:, a, b] = q[j * k:(j + 1) * k], cam[j * k:(j + 1) * k]
    tq, tcam = q[5 * k:], cam[5 * k:]
    corners = np.concatenate([grid[:, a:a + 2, b:b + 2].reshape(k, 4, 2) for a, b in quarters])
    corner_cams = np.concatenate([cams[:, a:a + 2, b:b + 2].reshape(k, 4) for a, b in quarters])
    corners[:, 1:, 0] = corners[:, :1, 0] + pano.wrap_du(corners[:, 1:, 0] - corners[:, :1, 0], W)
    f = (np.arange(s) + 0.5) / s
    weights = lambda fx, fy: np.stack([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx], axis=-1)
    guess = np.einsum("k,nkd->nd", weights(f[t], f[t]), corners)
    # not next to the poles, where u is far from bilinear (way 2's ground): within HALF_CELL_LATITUDE
    lat = np.abs(((corners[..., 1] + 0.5) / H - 0.5) * np.pi)
    with np.errstate(invalid="ignore"):
        fill = np.flatnonzero(np.all(corner_cams == corner_cams[:, :1], axis=1) & (tcam == corner_cams[:, 0])
                              & np.all(lat <= HALF_CELL_LATITUDE, axis=1)
                              & (pano.map_pixel_error(guess, tq, (W, H)) <= 0.5 * MAP_TOLERANCE_PX)
                              & (_half_cell_curvature_bound(grid, cams, W, H) <= 0.25 * MAP_TOLERANCE_PX))
    FX, FY = np.meshgrid(f, f)
    vals = np.matmul(weights(FX.ravel(), FY.ravel()), corners[fill])       # (n, s^2, 2)
    dx, dy = np.meshgrid(np.arange(s), np.arange(s))
    U = x0[fill][:, None] + dx.ravel()[None, :]
    V = y0[fill][:, None] + dy.ravel()[None, :]
    inside = (U >= 0) & (U < w) & (V >= 0) & (V < h)
    u = vals[..., 0][inside]
    mapx[V[inside], U[inside]] = u - W * np.floor((u + 0.5) / W)
    mapy[V[inside], U[inside]] = vals[..., 1][inside]
    rest = np.ones(len(corners), bool)
    rest[fill] = False
    return _cell_pixels_at(x0[rest], y0[rest], s, w, h)


def _unwrapped_u(U, W):
    """Node u (ny, nx) unwrapped across the panorama's seam: along each row, then each row shifted by
    whole turns to follow the one above (a shift per row keeps the rows' own unwrapping)."""
    U = np.unwrap(U, period=W, axis=1)
    turns = np.rint(np.median(np.diff(U, axis=0), axis=1) / W)
    U = U - W * np.concatenate([[0.0], np.cumsum(turns)])[:, None]
    return U - W * np.floor((np.median(U) + 0.5) / W)      # most of it in [-0.5, W - 0.5), as maps are


def _from_sphere_delta(image_size, d, delta):
    """Raw pixels (N, 2) of the directions d + delta (N, 3 each; the sum need not be unit)."""
    W, H = image_size
    S = d + delta
    u = fast_atan2(-S[:, 0], -S[:, 2]) * (W / (2 * np.pi)) - 0.5     # lon + pi, so u in [-0.5, W - 0.5)
    u -= W * (u >= W - 0.5)
    v = fast_atan2(fast_hypot(S[:, 0], S[:, 2]), -S[:, 1]) * (H / np.pi) - 0.5   # lat + pi / 2
    return np.column_stack([u, v])


def _half_cell_curvature_bound(grid, cams, W, H):
    """(4 k,) in the order of _half_cells' quarters: a bound of bilinear interpolation's error in each
    half cell of the cells' 3 x 3 samples grid (k, 3, 3, 2) (cams (k, 3, 3)), in map_pixel_error's
    measure: along each axis an eighth of the largest second difference over the lines of three at the
    half cell's two edges that went through one camera (inf where neither did), summed over the axes."""
    def second_difference(g, axis):
        a, b, c = (np.take(g, i, axis=axis) for i in range(3))
        du = pano.wrap_du(a[..., 0] - b[..., 0], W) + pano.wrap_du(c[..., 0] - b[..., 0], W)
        return np.abs(np.stack([du, a[..., 1] - 2.0 * b[..., 1] + c[..., 1]], axis=-1))
    clean = lambda cc, axis: np.all(cc == np.take(cc, [0], axis=axis), axis=axis)
    d2x = np.where(clean(cams, 2)[..., None], second_difference(grid, 2), np.inf)   # (k, 3 rows, 2)
    d2y = np.where(clean(cams, 1)[..., None], second_difference(grid, 1), np.inf)   # (k, 3 columns, 2)
    lat = ((grid[:, 1, 1, 1] + 0.5) / H - 0.5) * np.pi
    u_weight = np.minimum(1.0, np.cos(lat) / np.cos(pano.MAP_FULL_LATITUDE))[:, None]
    out = []
    for a in (0, 1):
        for b in (0, 1):
            ex = np.minimum(d2x[:, a], d2x[:, a + 1]) / 8.0          # the cleaner of its two edge lines
            ey = np.minimum(d2y[:, b], d2y[:, b + 1]) / 8.0
            ex[np.isinf(ex)], ey[np.isinf(ey)] = 0.0, 0.0   # no line through one camera: the test alone
            e = ex + ey
            out.append(np.hypot(u_weight[:, 0] * e[:, 0], e[:, 1]))
    return np.concatenate(out)


def _second_differences(F, axis):
    """F's second differences along axis (node grid, any trailing dims), the ends their neighbours'."""
    F = np.moveaxis(F, axis, 0)
    D = np.empty_like(F)
    D[1:-1] = F[2:] - 2.0 * F[1:-1] + F[:-2]
    D[0], D[-1] = D[1], D[-2]
    return np.moveaxis(D, 0, axis)


def _bilinear_bound(d2x, d2y):
    """(ny - 1, nx - 1): bilinear interpolation's error bound in each cell from the second differences
    (ny, nx) along x and y at its corners: an eighth of the largest along each axis, summed."""
    corner_max = lambda d: np.maximum.reduce([d[:-1, :-1], d[1:, :-1], d[:-1, 1:], d[1:, 1:]])
    return (corner_max(np.abs(d2x)) + corner_max(np.abs(d2y))) / 8.0


def _half_cell_nodes(F):
    """Node values F (ny, nx) on a grid twice as fine (2 ny - 1, 2 nx - 1): the nodes kept, the midpoints
    the mean of their neighbours less an eighth of the second difference there (exact for quadratics),
    along x, then along y; bilinear interpolation between these is ~4x closer to a smooth function
    than between the nodes (its error goes with the cell's square)."""
    def along(F, axis):
        D = np.moveaxis(_second_differences(F, axis), axis, -1)
        F = np.moveaxis(F, axis, -1)
        out = np.empty(F.shape[:-1] + (2 * F.shape[-1] - 1,))
        out[..., ::2] = F
        out[..., 1::2] = 0.5 * (F[..., :-1] + F[..., 1:]) - (D[..., :-1] + D[..., 1:]) / 16.0
        return np.moveaxis(out, -1, axis)
    return along(along(F, 1), 0)


def _cell_pixels(by, bx, c, w, h):
    """Pixel columns and rows (flat) of the cells (by, bx) between map nodes (cell k: pixels
    c k - c/2 ... c k + c/2 - 1), those inside the w x h image."""
    return _cell_pixels_at(bx * c - c // 2, by * c - c // 2, c, w, h)


def _cell_pixels_at(x0, y0, size, w, h):
    """Pixel columns and rows (flat) of squares of size x size pixels from (x0, y0), inside w x h."""
    dx, dy = np.meshgrid(np.arange(size), np.arange(size))
    U = x0[:, None] + dx.ravel()[None, :]
    V = y0[:, None] + dy.ravel()[None, :]
    keep = (U >= 0) & (U < w) & (V >= 0) & (V < h)
    return U[keep], V[keep]


def _way1_error(F):
    """(ny - 1, nx - 1): a bound of way 1's error in each cell of F (ny, nx) from the nodes' differences:
    the half-cell midpoints (_half_cell_nodes: exact for cubics, for quartics off by 3/128 of the
    fourth difference D4), along x and along y and their sum at the centre, plus bilinear interpolation
    between half-cell nodes (an eighth of the second difference D2 over a half cell, D2 / 32), per axis."""
    def along(F, axis):
        D2 = _second_differences(F, axis)
        D4 = np.abs(np.moveaxis(_second_differences(D2, axis), axis, -1))
        D2 = np.abs(np.moveaxis(D2, axis, -1))
        D4[..., :2], D4[..., -2:] = D4[..., 2:3], D4[..., -3:-2]     # the ends: their neighbours'
        seg = (3.0 / 128.0) * np.maximum(D4[..., :-1], D4[..., 1:]) + np.maximum(D2[..., :-1], D2[..., 1:]) / 32.0
        return np.moveaxis(seg, -1, axis)
    ex, ey = along(F, 1), along(F, 0)            # (ny, nx - 1), (ny - 1, nx)
    ex = np.maximum(ex[:-1], ex[1:])             # a cell's two edges along x
    ey = np.maximum(ey[:, :-1], ey[:, 1:])
    return ex + ey


def _runs(idx):
    """Runs of consecutive integers in the sorted idx: [(first, last), ...]."""
    if not len(idx):
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    return list(zip(idx[np.r_[0, breaks + 1]], idx[np.r_[breaks, len(idx) - 1]]))


def _wrap_u(u, W):
    """u (float32 (h, w), in place, a view will do) back into [-0.5, W - 0.5) by whole turns, touching
    only the pixels outside (few: the unwrapped nodes are shifted to lie mostly inside)."""
    out = (u < -0.5) | (u >= W - 0.5)
    if out.any():
        u[out] -= W * np.floor((u[out] + 0.5) / W)
