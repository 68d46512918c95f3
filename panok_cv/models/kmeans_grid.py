"""``kmeans-grid``: the paper's non-uniform image coordinate system as a lookup-and-interpolate model.

Nodes: the non-uniform grid of the paper (docs/method.md steps 3, 5-7, Fig. 9b): K-Means clusters the
control points' SVD-normalised elliptic coordinates, each cluster centre sits at the mean direction of
its members, and the grid lines through the centres (their longitudes and latitudes) cross at the nodes
(k^2 of them, fewer where lines nearly coincide). ``grid="clusters"`` keeps the k centres alone. At
node j the model stores
  - t_j = (tx, ty, tz): a correction of the viewing direction (radians, a small 3-vector added to the
    unit bearing; unlike a pixel correction it stays regular at the poles, where u degenerates);
  - o_j = (ox, oy, oz): an offset of the ray origin from the head centre, metres: the depth-dependent
    part (a point at depth d is displaced by about |o_perp| / d), which the paper's residuals, grouped
    by depth, show and which no 2-D grid can hold.
The model is a lookup table and its interpolation: the nodes' values spread over the sphere with
normalised Gaussian weights,
    W_j(u) = exp(u . n_j / s^2) / (sum_k exp(u . n_k / s^2) + exp(cos(2 s) / s^2)),
are stored at the nodes u of a table of TABLE_STEP_DEG in longitude and latitude (``table``), and a
direction's t(v) and o(v) are read bilinearly from its table cell. Smooth but at the cell edges,
continuous everywhere, seam and poles included (the pole rows are single directions). A direction v has
the ray o(v) + l v and the pixel q = pano(v + t(v)). Projection solves v = normalize(p - o(v)),
unprojection v + t(v) || sphere_from_pano(q); they invert each other. Every call runs in the compiled
kernels (kernels/kmeans_grid.py), which read a cell from the table once its values are reused
(``_kernel_args``: the table and its unprojection starts cost 0.04 s), else compute it from the nodes
(the table is linear in the nodes' values: a fit's evaluations, and its jacobian's node columns, W_j
at the cell's corners).
"""
import functools

import numpy as np

from ..errors import InputError
from ..fitting import refine, free_mask
from ..geometry import elliptic_from_sphere, lonlat_from_sphere, pano_from_lonlat, sphere_from_lonlat
from ..kmeans import kmeans_segmentation, choose_k, DISTANCES
from ..photogrammetry import principal_frame
from .base import IDENTITY, NO_TURN, ZERO, CameraModel
from .equirect import EquirectModel
from .registry import register
from ..kernels import kmeans_grid as grid_kernel

PER_NODE = ("tx", "ty", "tz", "ox", "oy", "oz")
# Weak Gaussian priors about zero: a few px of correction, ray offsets of the size of a head (cm), and the
# kernel width, chosen by held-out error on simulated rooms (docs/paper-reproduction.md, "The K-Means grid:
# what limits it"): the priors among 0.012-0.015 rad on seeds 2024, 1-4 and 7; the kernel width in developer
# session 23 among 2.25-3.25 node spacings on 20 rooms each of the Ladybug2, the nominal and the factory
# Ladybug5+ (gain over equirect 27.5, 25.7, 25.0 % at the mean), checked on 20 more each (22.1, 22.9, 25.9 %).
PRIOR_SIGMA = {"tx": 0.012, "ty": 0.012, "tz": 0.012, "ox": 0.015, "oy": 0.015, "oz": 0.015}  # rad (0.01 ~ 3 px), m
KERNEL_WIDTH_FACTOR = 2.75  # kernel width s = factor x median angle to the nearest node
GRIDS = ("lines", "clusters")
MERGE_ANGLE = 0.05          # rad: grid-line crossings nearer than this to a kept node are dropped
BACKGROUND_WIDTHS = 2.0    # the correction fades beyond this many kernel widths from every node
FIXED_POINT_TOL = 1e-13    # rad: projection and unprojection iterate to this (3e-11 px)
PROJECTION_ITERATIONS, UNPROJECTION_ITERATIONS = 50, 60   # at most (they take 2-3)
TABLE_STEP_DEG = 1.0        # the lookup table's spacing in longitude and latitude (poles included)


def table_shape():
    """(n_lon, n_lat) of the lookup table: longitudes -180 .. 179 deg (wrapping), latitudes -90 .. 90."""
    return int(round(360 / TABLE_STEP_DEG)), int(round(180 / TABLE_STEP_DEG)) + 1


@functools.lru_cache(maxsize=4)
def _table_lonlat(step):
    n_lon, n_lat = table_shape()
    lon, lat = np.meshgrid(-np.pi + np.deg2rad(step) * np.arange(n_lon), -0.5 * np.pi + np.deg2rad(step) * np.arange(n_lat))
    ll = np.column_stack([lon.ravel(), lat.ravel()])
    ll.flags.writeable = False
    return ll


@functools.lru_cache(maxsize=4)
def _table_directions(step):
    d = sphere_from_lonlat(_table_lonlat(step), radius=1.0)
    d.flags.writeable = False
    return d


def table_lonlat():
    """[lon, lat] (n_lat * n_lon, 2) radians of the lookup table's nodes, row-major in latitude (read-only)."""
    return _table_lonlat(TABLE_STEP_DEG)


def table_directions():
    """Unit directions (n_lat * n_lon, 3) of the lookup table's nodes, row-major in latitude (read-only)."""
    return _table_directions(TABLE_STEP_DEG)


def elliptic_features(p_head, focal_half_distance):
    """SVD-normalised elliptic coordinates (N, 3) of head-frame points (docs/method.md steps 2-3, 6)."""
    e = elliptic_from_sphere(p_head, focal_half_distance)
    frame = principal_frame(e)
    return frame.normalised(e), e, frame


@register
class KMeansGridModel(CameraModel):
    name = "kmeans-grid"
    central = False
    description = "the paper's K-Means non-uniform grid: per-node pixel corrections and ray offsets (depth)"
    smooth_map = False          # the table's bilinear cells: the slopes jump at their edges
    batch_points = 1 << 20      # projectPoints' blocks: the kernels allocate only their outputs

    def __init__(self, image_size, rvec=(0, 0, 0), tvec=(0, 0, 0), params=None, nodes=None, kernel_width=0.3,
                 node_depth=None, default_depth_m=3.0, segmentation=None):
        self.nodes = np.array([[0.0, 0.0, 1.0]]) if nodes is None else np.asarray(nodes, dtype=np.float64)
        self.kernel_width = float(kernel_width)
        self.node_depth = np.full(len(self.nodes), np.nan) if node_depth is None else np.asarray(node_depth, float)
        self.default_depth_m = float(default_depth_m)
        self.segmentation = segmentation or {}
        super().__init__(image_size, rvec, tvec, params)

    def intrinsic_names(self):
        if getattr(self, "_names", None) is None or len(self._names) != 6 * len(self.nodes):
            self._names = [f"n{j}.{p}" for j in range(len(self.nodes)) for p in PER_NODE]
        return self._names

    def structure(self):
        return {"nodes": self.nodes.tolist(), "kernel_width": self.kernel_width,
                "node_depth": self.node_depth.tolist(), "default_depth_m": self.default_depth_m,
                "segmentation": self.segmentation}

    @classmethod
    def from_structure(cls, image_size, rvec, tvec, params, structure):
        s = structure
        return cls(image_size, rvec, tvec, params, np.array(s["nodes"]), s["kernel_width"],
                   np.array(s["node_depth"], dtype=float), s["default_depth_m"], s.get("segmentation"))

    def default_depth(self):
        return self.default_depth_m

    # ---- interpolation --------------------------------------------------------------------------
    def table(self):
        """The lookup table (n_lat * n_lon, 6): direction correction and ray origin at each table node,
        the Gaussian field of the K-Means nodes' values sampled there (cached for the current values)."""
        if not self._table_built():
            self._build_table()
        return self._cache["table"]

    def _build_table(self):
        """The table for the current values, its cells and the kernels' arguments (_kernel_args) into the
        cache."""
        nodal = self._nodal()
        table = grid_kernel.table_values(nodal)
        n_lon, n_lat = table_shape()
        cells = grid_kernel.cell_table(table, n_lon, n_lat)
        self._cache["table"], self._cache["cells"] = table, cells
        self._cache["kernel_args"] = (cells,) + self._table_args(), nodal
        self._cache["starts"] = grid_kernel.start_cells(self._start_offsets(self._cache["kernel_args"]),
                                                        *table_shape())
        self._cache["table_key"] = self.intrinsics.tobytes()

    def _table_built(self):
        """The table is built for the current values."""
        return self._cache.get("table_key") == self.intrinsics.tobytes()

    def _table_args(self):
        """The kernels' arguments after the cells: n_lon, n_lat, step, W, H, tol."""
        n_lon, n_lat = table_shape()
        return (n_lon, n_lat, np.deg2rad(TABLE_STEP_DEG), float(self.image_size[0]), float(self.image_size[1]),
                FIXED_POINT_TOL)

    def _nodal(self):
        """The kernels' node data (kernels.kmeans_grid._cell_from_nodes, _intrinsic_columns): the table's
        node directions, the nodes, their values (k, 6), s^2 and the background's exponent: the module's
        docstring's W_j)."""
        s2 = self.kernel_width ** 2
        return (table_directions(), np.ascontiguousarray(self.nodes, dtype=np.float64),
                np.ascontiguousarray(self.intrinsics.reshape(-1, 6)), s2,
                np.cos(BACKGROUND_WIDTHS * self.kernel_width) / s2)

    def _kernel_args(self, n):
        """(the kernels' arguments after the points and the pose (the table's cells, n_lon, n_lat, step, W,
        H, tol), their node data) for a call of n points: through the table when it is built or pays
        (base._worth_building: calls of 4096 points with the same values), else without cells
        (kernels.kmeans_grid.NO_CELLS: each cell a point meets computed from the nodes, 4-5 us a point with
        67 nodes against 0.07 through the table; a fit's evaluations, each with new values)."""
        if self._table_built() or self._worth_building("table", n):
            if not self._table_built():
                self._build_table()
            return self._cache["kernel_args"]
        return (grid_kernel.NO_CELLS,) + self._table_args(), self._nodal()

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """As the base class, in the compiled kernels with the pose applied there (kernels.kmeans_grid.project,
        jacobian: the pixels, the pose jacobian or the full one): through the table once it pays, else
        from the nodes (_kernel_args)."""
        p = np.ascontiguousarray(p_world, dtype=np.float64).reshape(-1, 3)
        args, nodal = self._kernel_args(len(p))
        R, dR, t = self._pose(rvec, tvec)
        if not jacobian:
            return grid_kernel.project(p, R, t, *args, PROJECTION_ITERATIONS, nodal)
        return grid_kernel.jacobian(p, R, t, np.ascontiguousarray(dR), *args, PROJECTION_ITERATIONS, nodal,
                                    jacobian != "pose")

    def project_head(self, p_head, jacobian=False):
        p = np.ascontiguousarray(p_head, dtype=np.float64).reshape(-1, 3)
        args, nodal = self._kernel_args(len(p))
        if not jacobian:
            return grid_kernel.project(p, IDENTITY, ZERO, *args, PROJECTION_ITERATIONS, nodal)
        q, J = grid_kernel.jacobian(p, IDENTITY, ZERO, NO_TURN, *args, PROJECTION_ITERATIONS, nodal, True)
        return q, J[:, :, 3:6], J[:, :, 6:]      # the head pose's tvec columns: d/dp_head

    def unproject_head(self, q):
        """As the base class, in the compiled kernel (kernels.kmeans_grid.unproject); through the table,
        each pixel's fixed point starts from the table's start offsets (built with it: _start_offsets,
        0.01 s)."""
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
        args, nodal = self._kernel_args(len(q))
        starts = self._cache["starts"] if args[0].shape[0] > 0 else grid_kernel.NO_STARTS
        return grid_kernel.unproject(q, *args, UNPROJECTION_ITERATIONS, nodal, starts)

    def _start_offsets(self, kernel_args):
        """At each table node, where the answer to its bearing lies from it, eastward (as an angle) and
        northward, in table steps (kernels.kmeans_grid.start_cells; through the table's kernel_args, from
        the bearings); the poles' rows 0."""
        args, nodal = kernel_args
        node = table_lonlat()
        answer = lonlat_from_sphere(grid_kernel.unproject(pano_from_lonlat(node, self.image_size), *args,
                                                          UNPROJECTION_ITERATIONS, nodal)[1])
        east = (answer[:, 0] - node[:, 0] + np.pi) % (2 * np.pi) - np.pi
        offsets = np.column_stack([east * np.cos(node[:, 1]), answer[:, 1] - node[:, 1]]) / np.deg2rad(TABLE_STEP_DEG)
        offsets.reshape(table_shape()[1], -1, 2)[[0, -1]] = 0.0
        return offsets

    # ---- fit --------------------------------------------------------------------------------------
    @classmethod
    def check_options(cls, n_points, clusters=11, distance="euclidean", grid="lines", **_):
        """clusters: 'auto' or an integer from 1 to n_points // 3 (a node has 6 parameters, a point gives 2
        observations); distance and grid: the names kmeans and GRIDS know."""
        if clusters != "auto":
            if isinstance(clusters, bool) or not isinstance(clusters, (int, np.integer)):
                raise InputError(f"--clusters: expected an integer or 'auto', got {clusters!r}")
            k = int(clusters)
            if not 1 <= k <= max(n_points // 3, 1):
                raise InputError(f"--clusters {k}: kmeans-grid needs 3 control points a cluster (6 parameters a "
                                 f"node, 2 observations a point): at most {max(n_points // 3, 1)} with {n_points} "
                                 "points in each fit")
        if distance not in DISTANCES:
            raise InputError(f"--distance: expected one of {', '.join(DISTANCES)}, got {distance!r}")
        if grid not in GRIDS:
            raise InputError(f"grid: expected one of {', '.join(GRIDS)}, got {grid!r}")

    @classmethod
    def parameter_names_for(cls, clusters=11, **_):
        """Node parameters n<j>.<tx|ty|tz|ox|oy|oz>, j up to k^2 - 1 (the grid has at most k^2 nodes)."""
        k = 20 if clusters == "auto" else int(clusters)   # choose_k tries at most 20
        return [f"n{j}.{p}" for j in range(k * k) for p in PER_NODE]

    @classmethod
    def fit(cls, p_world, q, image_size, clusters=11, distance="euclidean", seed=0, robust=False,
            noise_px=0.3, replicates=10, fix=(), grid="lines", covariance=True):
        """The paper's pipeline as a model fit: equirect pose, elliptic coordinates, K-Means, grid fit."""
        base = EquirectModel.fit(p_world, q, image_size, robust=robust, noise_px=noise_px).model
        p_head = base.head_from_world(p_world)
        depth = np.linalg.norm(p_head, axis=1)
        f = 0.5 * float(np.median(depth))
        feats, _, _ = elliptic_features(p_head, f)
        cls.check_options(len(p_world), clusters=clusters, distance=distance, grid=grid)
        k = choose_k(feats, seed=seed, distance=distance)[0] if clusters == "auto" else int(clusters)
        seg = kmeans_segmentation(feats, k, distance, replicates=replicates, seed=seed)
        v = p_head / depth[:, None]
        centres, centre_depth = [], []
        for j in range(k):
            m = seg.labels == j
            c = v[m].mean(axis=0)
            centres.append(c / np.linalg.norm(c))
            centre_depth.append(float(depth[m].mean()))
        centres = np.array(centres)
        nodes, node_depth = (centres, np.array(centre_depth)) if grid == "clusters" else \
            grid_line_nodes(centres, np.array(centre_depth))
        cosang = np.clip(nodes @ nodes.T, -1, 1)
        np.fill_diagonal(cosang, -1)
        nn = np.arccos(cosang.max(axis=1)) if k > 1 else np.array([1.0])
        width = float(np.clip(KERNEL_WIDTH_FACTOR * np.median(nn), 0.1, 1.0))
        segmentation = {"k": k, "distance": distance, "sse": seg.sse, "replicate_sse": list(seg.replicate_sse),
                        "labels": seg.labels.tolist(), "focal_half_distance_m": f, "grid": grid,
                        "centres": centres.tolist(), "centre_depth_m": centre_depth}
        model = cls(image_size, base.rvec, base.tvec, np.zeros(6 * len(nodes)), nodes, width, node_depth,
                    float(np.median(depth)), segmentation)
        n_nodes = len(nodes)
        sigma = np.tile([PRIOR_SIGMA[p] for p in PER_NODE], n_nodes)
        free = free_mask(model.intrinsic_names(), fix)
        # The grid cannot hold everything (it is smooth, the truth is per camera), so its residuals stay
        # above the measurement noise. Weighting them by the noise would let the data overrule the priors
        # and overfit: weight them by the residual level the grid reaches instead (one re-fit).
        fit = refine(model, p_world, q, free=free, prior_sigma=sigma, prior_mean=np.zeros(6 * n_nodes), robust=robust,
                     noise_px=max(noise_px, 1.0), covariance=False)
        level = max(noise_px, fit.rms_px / np.sqrt(2.0))
        return refine(fit.model, p_world, q, free=free, prior_sigma=sigma, prior_mean=np.zeros(6 * n_nodes),
                      robust=robust, noise_px=level, covariance=covariance)


def grid_line_nodes(centres, centre_depth):
    """The crossings of the grid lines through the cluster centres (N, 3) unit: every centre's longitude
    with every centre's latitude, crossings within MERGE_ANGLE of a kept one dropped (near-equal lines,
    the poles). Returns nodes (M, 3) and their depths (for the figures: the nearest centre's)."""
    ll = lonlat_from_sphere(centres)
    lon, lat = np.meshgrid(ll[:, 0], ll[:, 1])
    cand = sphere_from_lonlat(np.column_stack([lon.ravel(), lat.ravel()]), radius=1.0)
    kept = []
    for i, n in enumerate(cand):
        if not kept or np.max(cand[kept] @ n) < np.cos(MERGE_ANGLE):
            kept.append(i)
    nodes = cand[kept]
    return nodes, np.asarray(centre_depth, float)[np.argmax(nodes @ centres.T, axis=1)]
