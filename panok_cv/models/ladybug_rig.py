"""``ladybug-rig``: the non-central stitched-rig model. It models why a Ladybug panorama is not central.

Each panorama direction belongs to one camera i (the seams: the camera whose optical axis is nearest
to the direction from its centre to the stitching-sphere point); a point that two cameras put in their
own regions appears twice, and the first of them in the layout's order is returned (docs/conventions.md).
A room point p (head frame) seen by camera i reaches the panorama as the stitcher put it there:

    d  = A_i^T (p - c_i)                     camera frame of the nominal layout A_i, centre c_i
    theta' = theta (1 + k0_i + k1_i theta^2) the lens mismatch between the true lens and the stitcher's
    w  = exp(r_i) A_i d'(theta', psi)        and the rotation mismatch r_i (Rodrigues)
    S  = b_i + s w,  |S| = R                 the stitcher casts the ray from its nominal centre b_i
                                             (= s c_i,nominal) onto the stitching sphere of radius R
    q  = pano(S)                             its longitude/latitude in the panorama

Parameters: per camera r_i (3, rad), the centre's deviation (x, y, z)_i (m) from s times its nominal
position, k0_i, k1_i; the head scale s (``centre_scale``); the stitching sphere as its inverse
radius ``inv_stitch_radius`` = 1/R (1/m: the parallax is linear in it, and it stays well-behaved for a
far sphere); the pose.
The nominal layout (``--head``) gives A_i and the prior means; Gaussian priors are weak (0.5 deg, 5 mm
about the scaled layout, 1 %, 0.03; s free, 1/R within 0.1/m) so that one panorama's 92 points suffice
and a Ladybug5+ room converges from the Ladybug2 prior. The model does not need the lenses' focal lengths: only the mismatch is fitted.
A layout read from a factory file is this very head ("measured"): the priors are then the drift years
of use bring (FACTORY_DRIFT) and the scale is held (docs/formats.md, "The file as the fit's prior").
Derivatives are analytic (chain of the steps above). The projection, its jacobians (the pose's and
every intrinsic's) and the unprojection are compiled kernels (kernels/rig.py), exact for any number of
cameras.
"""
import collections
import functools
import warnings

import cv2
import numpy as np

from ..errors import PanokWarning, CalibrationError
from ..fitting import refine, free_mask, OUTLIER_SIGMAS
from ..geometry import pano, rotation
from ..heads import load_head, HeadLayout
from .base import IDENTITY, ZERO, CameraModel
from .equirect import EquirectModel
from .registry import register
from ..kernels import maps as map_kernel, rig as rig_kernel

PER_CAMERA = ("rx", "ry", "rz", "x", "y", "z", "k0", "k1")
# Priors (1-sigma) about the nominal layout. Camera centres are c_i = s c_i,nominal + (x, y, z)_i: one free
# head scale s (heads differ mostly in size: Ladybug2/3 ring 4.2 cm, Ladybug5+ 6.1 cm) and per-camera
# deviations of mm (the real Ladybug5+ ring radii differ by < 0.3 mm; the largest deviation from a
# scaled layout is a top camera's height, 1.5 cm for a Ladybug5+ seen through the Ladybug2 prior).
# Rotation and lens mismatches are those of a factory calibration's residuals. Chosen on 22 simulated
# rooms (benchmarks/rig_accuracy.py) among 5-25 mm, 0.25-0.7 deg, k0 0.005-0.01, k1 0.01-0.03.
PRIOR_SIGMA = {"rx": np.deg2rad(0.5), "ry": np.deg2rad(0.5), "rz": np.deg2rad(0.5),
               "x": 0.005, "y": 0.005, "z": 0.005, "k0": 0.01, "k1": 0.03}
# a factory file's head years on: how far its cameras drift (1 sigma of the fit's priors about the file;
# issue #19's stress grid draws drifts up to these), and its scale, which the file knows
FACTORY_DRIFT = {"rotation_deg": 0.2, "centre_m": 0.002, "lens_edge_px": 0.5}
FACTORY_SCALE_SIGMA = 1e-4
GLOBAL = ("centre_scale", "inv_stitch_radius")
SCALE, INV_RADIUS = (GLOBAL.index(g) - len(GLOBAL) for g in GLOBAL)   # their places at the vector's end
MIN_POINTS_PER_CAMERA = 4
HEAD_SCALE_STARTS = (0.6, 1.0, 1.5, 2.2)
# 1/R is nearly interchangeable with the lens scale k0 (for a side camera the stitch term is a radial
# scaling); a weak prior (0.1/m about the nominal 1/R) keeps it from wandering without fixing it.
INV_RADIUS_SIGMA = 0.1
# A camera sees no farther than this off its axis (Ladybug lenses about 100 deg): it owns no point beyond.
VIEW_LIMIT = np.deg2rad(110.0)
_GATHER_MAX_POINTS = 8192   # below it, per-point cameras go in one gathered pass, above it per camera
# a control point this far off a fit (the larger of: px; times the Euclidean noise) says the fit is wrong there
WRONG_BASIN_MIN_PX, WRONG_BASIN_SIGMAS = 2.0, 8.0
FAR_SPHERE_M = 1e4          # a stitching sphere at infinity is taken at this radius for what a camera sees
OWNER_CELLS = 64            # owner cells per cube face side (about 1.4 deg; kernels.rig.owner_cells)
DIRECTION_CELLS = 256       # direction cells per cube face side (about 0.35 deg; kernels.rig.direction_cells)
# the owner cells' ladder of depths (m), each exact in float32 (the cells store them so)
CELL_DEPTHS = np.array([0.125, 0.1875, 0.25, 0.375, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.5, 7.0, 10.0, 20.0, 50.0, 200.0,
                        np.inf])
NO_CELLS = (0, np.empty(0, np.int8), np.empty(0, np.float32), np.empty((0, rig_kernel.MAX_CANDIDATES), np.int64),
            np.empty((0, rig_kernel.MAX_CANDIDATES), np.int64), np.empty((0, rig_kernel.MAX_CANDIDATES), np.float32),
            np.empty((0, rig_kernel.MAX_CANDIDATES)), np.empty(0, np.float32), 0,
            np.empty(0, np.int8))   # the kernels without cells
NO_ROTATION_DERIVATIVES = np.empty((0, 3, 3, 3))   # kernels.rig.jacobians without the camera columns


def _unit_sphere_hit(b, w, rho):
    """Direction U (unit) of the point where the ray b + s w (unit w) meets the sphere of radius 1/rho:
    U = rho b + t w with t = -rho (b.w) + sqrt(1 - rho^2 (|b|^2 - (b.w)^2)); exact at rho = 0 (U = w).
    b: (N, 3), or (3,) for one origin (the kernels' _stitched, per point)."""
    b = np.asarray(b, dtype=np.float64)
    beta = w @ b if b.ndim == 1 else np.einsum("ij,ij->i", b, w)
    bb = b @ b if b.ndim == 1 else np.einsum("ij,ij->i", b, b)
    t = np.sqrt(1.0 - rho * rho * (bb - beta * beta)) - rho * beta
    return rho * b + t[:, None] * w


def lens_mismatch(d, k0, k1):
    """Remap the angle from the camera axis: theta' = theta (1 + k0 + k1 theta^2), azimuth kept.
    d (N,3) any length -> d' (N,3) unit (the kernels' _bent, per point)."""
    rho = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(rho, d[:, 2])
    tp = theta * (1.0 + k0 + k1 * theta * theta)
    safe = np.where(rho > 0, rho, 1.0)
    e = np.where(rho[:, None] > 0, d[:, :2] / safe[:, None], np.array([1.0, 0.0]))
    return np.column_stack([np.sin(tp)[:, None] * e, np.cos(tp)])


def _nominal_angle(r, k1):
    """The angle theta off a camera's axis with theta + k1 theta^3 = r (its nominal lens; Newton)."""
    theta = r
    for _ in range(20):
        theta -= (theta + k1 * theta ** 3 - r) / (1.0 + 3.0 * k1 * theta ** 2)
    return theta


def _rownorm(x):
    return np.sqrt(np.einsum("ij,ij->i", x, x))


# kernels.rig.project_by_owner's constant arguments, in order (unproject takes the same)
KernelConstants = collections.namedtuple(
    "KernelConstants", "C A EA M K0 K1 B axis rho rho_far rho_B rho_B_axis rho2_BB rot_norm focal lens_k1 principal "
                       "sensor surely_cos view_cos W H")


@register
class LadybugRigModel(CameraModel):
    name = "ladybug-rig"
    central = False
    description = "non-central stitched rig: per-camera centre, rotation and lens mismatch, stitching sphere"
    batch_points = 1 << 20   # the kernels allocate only their outputs (25 bytes a point; 121 with the pose's jacobian)

    def __init__(self, image_size, rvec=(0, 0, 0), tvec=(0, 0, 0), params=None, layout=None):
        self.layout = load_head("ladybug2") if layout is None else layout
        self.frames = np.array([np.asarray(c.head_from_camera, float) for c in self.layout.cameras])
        self.nominal_centres = np.array([np.asarray(c.centre, float) for c in self.layout.cameras])
        self.fixed_owners = None   # (p_world, owners (N,)): a fit's cameras for its control points
        super().__init__(image_size, rvec, tvec, params if params is not None else self.nominal_parameters())

    # ---- parameters ---------------------------------------------------------------------------
    def intrinsic_names(self):
        return [f"{c.name}.{p}" for c in self.layout.cameras for p in PER_CAMERA] + list(GLOBAL)

    def nominal_parameters(self):
        return np.array([0.0] * (8 * len(self.layout.cameras)) + [1.0, 1.0 / self.layout.stitch_radius_m])

    def prior_sigma(self):
        """The fit's Gaussian priors about the layout. A nominal layout (a design): PRIOR_SIGMA per camera,
        the head's scale free. A measured one (a factory file: this very head): the drift years of use
        bring (FACTORY_DRIFT: per axis rotation and centre, the lens' radial change at the edge of the
        sensor's inscribed circle), the scale held (the file knows the head's size)."""
        if not self.layout.measured:
            return np.array([PRIOR_SIGMA[p] for _ in self.layout.cameras for p in PER_CAMERA] + [np.inf, INV_RADIUS_SIGMA])
        rot, centre, lens_px = np.deg2rad(FACTORY_DRIFT["rotation_deg"]), FACTORY_DRIFT["centre_m"], FACTORY_DRIFT["lens_edge_px"]
        lay = self._layout_constants
        per = []
        for theta, f in zip(lay["inscribed"], lay["focal"]):   # k0: lens_px at the edge; k1 the same alone
            per += [rot] * 3 + [centre] * 3 + [lens_px / (f * theta), lens_px / (f * theta ** 3)]
        return np.array(per + [FACTORY_SCALE_SIGMA, INV_RADIUS_SIGMA])

    def parameter_bounds(self):
        """(lower, upper) of each intrinsic: 0 <= 1/R <= 1/(2 m) (0: a sphere at infinity), 0.2 <= s <= 5."""
        n = self.n_intrinsics
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        lo[SCALE], hi[SCALE] = 0.2, 5.0
        lo[INV_RADIUS], hi[INV_RADIUS] = 0.0, 0.5
        return lo, hi

    def structure(self):
        return {"layout": self.layout.to_dict()}

    @classmethod
    def from_structure(cls, image_size, rvec, tvec, params, structure):
        layout = HeadLayout.from_dict(structure["layout"]) if structure and "layout" in structure else None
        return cls(image_size, rvec, tvec, params, layout)

    # named views of the parameter vector (intrinsic_names' order)
    @property
    def per_camera(self):
        """(n_cam, 8) view of each camera's PER_CAMERA parameters."""
        return self.intrinsics[:SCALE].reshape(len(self.frames), len(PER_CAMERA))

    @property
    def centre_scale(self):
        return float(self.intrinsics[SCALE])

    @property
    def inv_stitch_radius(self):
        return float(self.intrinsics[INV_RADIUS])

    def _unpack(self):
        t = self.per_camera
        C = self.centre_scale * self.nominal_centres + t[:, 3:6]
        return t[:, 0:3], C, t[:, 6], t[:, 7], self.stitch_radius

    def stitch_origins(self):
        """Where the stitcher casts each camera's rays from: its nominal centres, s c_i,nominal (m)."""
        return self.centre_scale * self.nominal_centres

    def default_depth(self):
        """The stitching sphere (capped at 1 km for a sphere at infinity)."""
        return min(self.stitch_radius, 1000.0)

    @property
    def stitch_radius(self):
        """Radius R (m) of the stitching sphere: 1 / inv_stitch_radius (inf for 0)."""
        rho = self.inv_stitch_radius
        return 1.0 / rho if rho > 0 else float("inf")

    # ---- seams ------------------------------------------------------------------------------------
    def _seam_scores(self, v_head, unit=False):
        """(N, n_cam): how near each camera's axis a_k the panorama directions v_head (N, 3; unit=True:
        already unit) lie, seen from its stitch origin: cos of the angle between a_k and S - rho B_k for
        the unit S along v_head (the stitcher's seam rule; S is the sphere point in units of R)."""
        k = self._camera_constants()
        S = v_head if unit else v_head / np.linalg.norm(v_head, axis=1, keepdims=True)
        num = S @ k["axis"].T
        num -= k["rho_B_axis"]
        num /= np.sqrt(1.0 - 2.0 * (S @ k["rho_B"].T) + k["rho2_BB"])
        return num

    def _axis_cosines(self, p):
        """(N, n_cam): cos of the angle between each camera's axis and the direction to p from its centre."""
        _, C, _, _, _ = self._unpack()
        a = self.frames[:, :, 2]
        pp = np.einsum("ij,ij->i", p, p)[:, None]
        return (p @ a.T - np.einsum("ij,ij->i", C, a)) / np.sqrt(pp - 2.0 * (p @ C.T) + np.einsum("ij,ij->i", C, C))

    def regions(self, v_head, cams=None):
        """(owner (N,), margin (N,)) of panorama directions v_head (N, 3): the camera whose region holds
        each (of the cameras that see its stitching-sphere point, the one whose axis is nearest, seen
        from its stitch origin; where none sees it, a gap such as the nadir, the nearest axis of all),
        and with cams (N,) that camera's seam margin there (its score less the best other camera's that
        sees the point; > 0 where it owns the direction). The seam rule in kernels/rig.py, written once."""
        S = np.ascontiguousarray(v_head, dtype=np.float64).reshape(-1, 3)
        S = S / np.linalg.norm(S, axis=1, keepdims=True)
        cams = np.full(len(S), -1, np.int64) if cams is None else \
            np.ascontiguousarray(np.broadcast_to(np.asarray(cams, np.int64), (len(S),)))
        k = self._kernel_constants()
        return rig_kernel.regions(S, cams, k.C, k.A, k.M, k.K0, k.K1, k.axis, k.rho_far, k.rho_B, k.rho_B_axis,
                                  k.rho2_BB, k.focal, k.lens_k1, k.principal, k.sensor, k.surely_cos, k.view_cos)

    def owner(self, v_head):
        """Camera index owning each panorama direction (N,3) (``regions``)."""
        return self.regions(v_head)[0]

    def camera_of_point(self, p_head):
        return self._project_by_owner(np.asarray(p_head, dtype=np.float64))[0]

    def camera_of_pixel(self, q):
        return self.owner(pano.sphere_from_pano(np.asarray(q, dtype=np.float64), self.image_size, radius=1.0))

    def project_through_camera(self, p_head, i):
        """Panorama pixels (N, 2) where camera i's pixels put head-frame points (N, 3), whether or not i
        owns them there (inside i's region of the panorama, a central projection from its centre)."""
        return self._through_camera(np.asarray(p_head, dtype=np.float64).reshape(-1, 3), i)[0]

    # ---- core ---------------------------------------------------------------------------------------
    def _through_camera(self, p, i):
        """(pixels (N, 2), stitched directions S (N, 3)) of head-frame points through camera i (numpy; the
        kernels' _through per point)."""
        rot, C, K0, K1, _ = self._unpack()
        A = self.frames[i]
        E = rotation.rotation_and_jacobian(rot[i])[0]
        w = lens_mismatch((p - C[i]) @ A, K0[i], K1[i]) @ (E @ A).T
        S = _unit_sphere_hit(self.stitch_origins()[i], w, self.inv_stitch_radius)
        return pano.pano_from_head(S, self.image_size), S

    def _owners_for(self, p, with_consistency=False):
        """The camera each head-frame point goes through (see _project_by_owner); with_consistency: also
        whether exactly one camera owns it (False in a stitching gap, and where it appears twice at a seam)."""
        chosen, _, consistent = self._project_by_owner(p, count_owners=with_consistency)
        if not with_consistency:
            return chosen
        return chosen, consistent

    def _project_by_owner(self, p, count_owners=False, R=None, t=None):
        """(owner (N,), pixels (N, 2), consistent (N,) or None) by the stitcher's seam rule, per point in
        the compiled kernel (kernels/rig.py, whose docstring states the rule); p head-frame points, or
        room points with the pose R (3, 3), t (3,).

        Each point goes through every camera that could own it (its owner cell, or a bound on how far its
        image can move, prunes the rest); a camera owns the point when it sees it (on its sensor, within
        VIEW_LIMIT) and its image lands in that camera's region of the panorama (of the cameras that see
        the sphere point, the nearest axis). A point near a seam can land in two cameras' regions (it
        appears twice: each is where that camera's pixels put it): the first owning camera in the
        layout's order is returned. A point no camera owns (a stitching gap) takes the camera that sees it
        whose image comes nearest its own region; one no camera sees, the axis nearest its direction from
        that camera's centre. count_owners: also flag the points that exactly one camera owns."""
        p = np.ascontiguousarray(p, dtype=np.float64).reshape(-1, 3)
        R = IDENTITY if R is None else np.ascontiguousarray(R, dtype=np.float64)
        t = ZERO if t is None else np.ascontiguousarray(t, dtype=np.float64)
        chosen, q, consistent = rig_kernel.project_by_owner(p, R, t, bool(count_owners), *self._owner_cells(len(p)),
                                                            *self._kernel_constants())
        return chosen, q, consistent if count_owners else None

    def _owner_cells(self, n):
        """(F, sure_cam, sure_r, cand, cand_seen, cand_r, cand_gap, blind_r, FD, dir_owner): kernels.rig.owner_cells
        (F = OWNER_CELLS per cube face side) and direction_cells (FD = DIRECTION_CELLS) of this model, once they
        pay (base._worth_building: calls of 4096 points with the same values; about 40 ms to build); until
        then F = FD = 0 (none). Exact either way: the cells only spare the kernels work."""
        key = self.intrinsics.tobytes()
        if self._cache.get("cells_key") != key:
            if len(self.frames) > rig_kernel.MAX_CELL_CAMERAS or not self._worth_building("cells", n):
                return NO_CELLS
            k = self._kernel_constants()
            self._cache["cells"] = ((OWNER_CELLS,) + rig_kernel.owner_cells(OWNER_CELLS, CELL_DEPTHS, *k) +
                                    (DIRECTION_CELLS, rig_kernel.direction_cells(
                                        DIRECTION_CELLS, k.C, k.A, k.M, k.K0, k.K1, k.axis, k.rho_far, k.rho_B,
                                        k.rho_B_axis, k.rho2_BB, k.rot_norm, k.focal, k.lens_k1, k.principal,
                                        k.sensor, k.surely_cos, k.view_cos)))
            self._cache["cells_key"] = key
        return self._cache["cells"]

    def _kernel_constants(self):
        """The per-camera constants of kernels.rig.project_by_owner, in its argument order, by name
        (KernelConstants; cached)."""
        key = self.intrinsics.tobytes()
        if self._cache.get("kernel_constants_key") != key:
            k = self._camera_constants()
            rot = self._unpack()[0]
            rho = self.inv_stitch_radius
            c = lambda a: np.ascontiguousarray(a, dtype=np.float64)
            self._cache["kernel_constants"] = KernelConstants(
                c(k["C"]), c(k["A"]), c(k["EA"]), c(k["M"]), c(k["K0"]), c(k["K1"]), c(k["B"]), c(k["axis"]), rho,
                max(rho, 1.0 / FAR_SPHERE_M), c(k["rho_B"]), c(k["rho_B_axis"]), c(k["rho2_BB"]),
                c(np.linalg.norm(rot, axis=1)), c(k["focal"]), c(k["k1"]), c(k["principal"]), c(k["sensor"]),
                c(k["surely_cos"]), c(k["view_cos"]), float(self.image_size[0]),
                float(self.image_size[1]))
            self._cache["kernel_constants_key"] = key
        return self._cache["kernel_constants"]

    # ---- maps ---------------------------------------------------------------------------------------
    def one_camera_cells(self, view, depth, X, Y):
        """For maps: the camera through which every pixel of each map cell goes at ``depth``, -1 where that
        is not proven. Per cell, a cap holding the directions of its points (kernels.maps.cell_caps) is
        looked up in the owner cells' sure tier (kernels.rig.sure_cap_cameras), and the caps that leaves
        are proven at that very depth (kernels.rig.cap_owners)."""
        if depth is None:
            return np.full((len(Y) - 1, len(X) - 1), -1, np.int64)
        cy, cx = (a.ravel() for a in np.meshgrid(np.arange(len(Y) - 1), np.arange(len(X) - 1), indexing="ij"))
        caps = map_kernel.cell_caps(X, Y, cx, cy, *view.kernel_arguments[:3], view.w, view.h)
        cells = self._owner_cells(view.w * view.h)
        own = rig_kernel.sure_cap_cameras(caps, depth, *cells[:3]) if cells[0] else np.full(len(caps), -1, np.int64)
        left = np.flatnonzero(own < 0)
        own[left] = rig_kernel.cap_owners(caps[left], depth, *self._kernel_constants())
        return own.reshape(len(Y) - 1, len(X) - 1)

    # ---- the raw cameras (for exports) ------------------------------------------------------------
    def head_from_sensor(self, i):
        """Rotation (3,3) and centre (3,) of camera i as the fitted model places it in the head frame.

        The stitcher casts the ray A_i d_n for a raw pixel's nominal direction d_n, and the model says that
        ray is exp(r_i) A_i L(.) of the true one: so the true camera is exp(r_i)^T A_i (lens mismatch aside)."""
        rot, C, _, _, _ = self._unpack()
        return cv2.Rodrigues(rot[i].reshape(3, 1))[0].T @ self.frames[i], C[i]

    def raw_from_head(self, p_head, i):
        """Raw pixels (N, 2) of head-frame points in camera i (an index, or one per point): the fitted
        geometry and lens mismatch, then the layout's nominal lens (the one the stitcher inverts),
        r = f (theta + k1 theta^3). Few points go in one pass whatever their cameras (per-camera
        constants gathered per point: a loop over cameras costs more than their arithmetic), many in a
        pass per camera."""
        p = np.asarray(p_head, dtype=np.float64)
        cams = np.asarray(i, np.intp)
        k = self._camera_constants()
        if cams.ndim:
            cams = np.broadcast_to(cams, (len(p),))
            if len(p) > _GATHER_MAX_POINTS:
                raw = np.empty((len(p), 2))
                for cam in np.unique(cams):
                    m = np.flatnonzero(cams == cam)
                    raw[m] = self.raw_from_head(p[m], cam)
                return raw
        A, M = k["A"][cams], k["M"][cams]
        if cams.ndim:   # per-point matrices
            d = np.einsum("ni,nij->nj", p - k["C"][cams], A)
            dn = np.einsum("nj,nkj->nk", lens_mismatch(d, k["K0"][cams], k["K1"][cams]), M)
        else:
            dn = lens_mismatch((p - k["C"][cams]) @ A, k["K0"][cams], k["K1"][cams]) @ M.T
        radial = np.hypot(dn[:, 0], dn[:, 1])
        theta = np.arctan2(radial, dn[:, 2])
        r = k["focal"][cams] * (theta + k["k1"][cams] * theta ** 3)
        safe = np.where(radial > 0, radial, 1.0)
        raw = np.empty((len(p), 2))
        raw[:, 0] = np.where(radial > 0, dn[:, 0] / safe, 1.0)
        raw[:, 1] = np.where(radial > 0, dn[:, 1] / safe, 0.0)
        raw *= r[:, None]
        raw += k["principal"][cams]
        return raw

    @functools.cached_property
    def _layout_constants(self):
        """The layout's per-camera constants, which no intrinsic changes (computed once; a model's copies
        share them): A (its frame), its axis, the nominal lens and sensor, and the angles off the axis of
        the nominal lens' circle inscribed in the sensor and of the sensor's farthest corner (inf where
        the lens folds back before 180 deg)."""
        cams = self.layout.cameras
        A = np.asarray(self.frames, dtype=np.float64)
        inscribed, corner = [], []
        for cam in cams:
            (w, h), (cx, cy) = cam.sensor_size, cam.principal_point
            r_in = min(cx + 0.5, w - 0.5 - cx, cy + 0.5, h - 0.5 - cy) / cam.focal_px
            r_out = max(np.hypot(x - cx, y - cy) for x in (-0.5, w - 0.5) for y in (-0.5, h - 0.5)) / cam.focal_px
            inscribed.append(_nominal_angle(r_in, cam.k1))
            corner.append(_nominal_angle(r_out, cam.k1) if 1.0 + 3.0 * cam.k1 * np.pi ** 2 > 0 else np.inf)
        return {"A": A, "axis": np.ascontiguousarray(A[:, :, 2]),
                "focal": np.array([c.focal_px for c in cams], float), "k1": np.array([c.k1 for c in cams], float),
                "principal": np.array([c.principal_point for c in cams], float),
                "sensor": np.array([c.sensor_size for c in cams], float), "inscribed": np.array(inscribed),
                "corner": np.array(corner)}

    def _camera_constants(self):
        """Per camera (arrays over cameras): the layout's (_layout_constants), M = A^T E A (its fitted
        rotation in its frame), C, the lens mismatch K0, K1, the seam scores' constants (stitch origins
        B) and the sight bounds (_sight_bounds); cached for the current intrinsics (small calls are many)."""
        key = self.intrinsics.tobytes()
        if self._cache.get("camera_constants_key") != key:
            rot, C, K0, K1, _ = self._unpack()
            lay = self._layout_constants
            A, axis = lay["A"], lay["axis"]
            B, rho = self.stitch_origins(), self.inv_stitch_radius
            E = np.array([cv2.Rodrigues(r.reshape(3, 1))[0] for r in rot])
            surely_cos, view_cos = self._sight_bounds()
            self._cache["camera_constants"] = {
                **lay, "M": np.einsum("kji,kjl,klm->kim", A, E, A), "EA": E @ A, "C": C, "K0": K0, "K1": K1,
                "B": B, "rho_B": rho * B, "rho_B_axis": rho * np.einsum("ij,ij->i", B, axis),
                "rho2_BB": rho * rho * np.einsum("ij,ij->i", B, B), "surely_cos": surely_cos, "view_cos": view_cos}
            self._cache["camera_constants_key"] = key
        return self._cache["camera_constants"]

    def _sight_bounds(self):
        """(surely_cos, view_cos) (n_cam,) each: cos of the angles off each camera's axis (seen from its
        centre) within which every point lands on its sensor, and beyond which none does (VIEW_LIMIT or
        nearer), whatever its rotation and lens mismatch (rotation |r|, lens theta' = theta (1 + k0 +
        k1 theta^2)): the nominal lens' inscribed circle less |r| + theta (|k0| + |k1| theta^2) there; the
        angle past which theta (1 - |k0| - |k1| theta^2) - |r| exceeds the sensor's farthest corner's
        angle (it grows with theta there)."""
        rot, _, K0, K1, _ = self._unpack()
        rot_norm, a0, a1 = np.linalg.norm(rot, axis=1), np.abs(K0), np.abs(K1)
        inscribed, corner = self._layout_constants["inscribed"], self._layout_constants["corner"]
        surely = inscribed - (rot_norm + inscribed * (a0 + a1 * inscribed ** 2) + 1e-6)
        usable = np.isfinite(corner) & (1.0 - a0 - 3.0 * a1 * VIEW_LIMIT ** 2 > 0.0)
        target = np.where(usable, corner, 0.0) + rot_norm
        theta = target.copy()
        for _ in range(60):   # theta (1 - a0 - a1 theta^2) = corner + |r|, from below (a contraction)
            new = target / (1.0 - a0 - a1 * np.minimum(theta, VIEW_LIMIT) ** 2)
            if np.all(np.abs(new - theta) < 1e-12):
                break
            theta = new
        theta = new + 1e-6
        proven = usable & (theta * (1.0 - a0 - a1 * theta ** 2) - rot_norm > np.where(usable, corner, np.inf))
        return (np.cos(np.clip(surely, 0.0, np.pi)),
                np.cos(np.where(proven, np.minimum(theta, VIEW_LIMIT), VIEW_LIMIT)))

    def sees(self, p_head, i, cos_axis=None):
        """bool (N,): camera i (an index, or one per point) sees the head-frame points: within VIEW_LIMIT
        of its axis and on its sensor (the layout's sensor, through raw_from_head). A camera owns no
        point it does not see. cos_axis: the points' cosines off that camera's axis, if known."""
        p = np.asarray(p_head, dtype=np.float64)
        cams = np.broadcast_to(np.asarray(i, np.intp), (len(p),))
        k = self._camera_constants()
        if cos_axis is None:   # only each point's own camera
            d = p - k["C"][cams]
            cos_axis = np.einsum("ij,ij->i", d, k["axis"][cams]) / _rownorm(d)
        seen = cos_axis > np.cos(VIEW_LIMIT)
        check = np.flatnonzero(seen & (cos_axis < k["surely_cos"][cams]))
        if len(check):
            raw = self.raw_from_head(p[check], cams[check])
            size = k["sensor"][cams[check]]
            seen[check] = np.all((raw >= -0.5) & (raw <= size - 0.5), axis=1)
        return seen

    def sensor_margin(self, p_head, i):
        """(N,) how far, in camera i's raw pixels (an index, or one per point), p's image lies inside what
        the camera sees: its sensor's edge (raw_from_head), and VIEW_LIMIT (as the lens' focal length
        times the angle to it). > 0 where ``sees``; smooth but at the sensor's corners, for tabulating."""
        p = np.asarray(p_head, dtype=np.float64)
        cams = np.asarray(i, np.intp)
        k = self._camera_constants()
        raw = self.raw_from_head(p, cams)
        size = np.broadcast_to(k["sensor"][cams], raw.shape)
        edge = np.minimum(np.minimum(raw[:, 0] + 0.5, size[:, 0] - 0.5 - raw[:, 0]),
                          np.minimum(raw[:, 1] + 0.5, size[:, 1] - 0.5 - raw[:, 1]))
        cos_axis = self._axis_cosines(p)[np.arange(len(p)), np.broadcast_to(cams, (len(p),))]
        view = k["focal"][cams] * (VIEW_LIMIT - np.arccos(np.clip(cos_axis, -1.0, 1.0)))
        return np.minimum(edge, view)

    def drift_from_layout(self, covariance=None):
        """How far each camera has moved from its layout (for a layout read from a factory file: from the
        factory state): per camera its rotation (deg), the move of its centre (mm; its own offset and the
        head scale's share), and the radial change of its lens at the sensor's inscribed circle (px), each
        with its 1-sigma from ``covariance`` (the fit's, docs/uncertainty) where given. A rotation or move
        common to every camera is the head's pose, not drift: the layout's frame is held by the priors."""
        names = self.intrinsic_names()
        index = {n: i for i, n in enumerate(names)}
        lay = self._layout_constants
        x = self.intrinsics
        cov, where = None, {}
        if covariance is not None:
            where = {n: i for i, n in enumerate(covariance["names"])}
            cov = np.asarray(covariance["matrix"], dtype=np.float64)

        def sigma(gradient):   # gradient: {parameter name: d value / d parameter}
            if cov is None or not all(n in where for n in gradient):
                return None
            g = np.zeros(len(where))
            for n, v in gradient.items():
                g[where[n]] = v
            return float(np.sqrt(max(g @ cov @ g, 0.0)))

        s = x[SCALE]
        rows = []
        for k, cam in enumerate(self.layout.cameras):
            p = {q: f"{cam.name}.{q}" for q in PER_CAMERA}
            r = np.array([x[index[p[q]]] for q in ("rx", "ry", "rz")])
            angle = float(np.linalg.norm(r))
            move = (s - 1.0) * self.nominal_centres[k] + np.array([x[index[p[q]]] for q in ("x", "y", "z")])
            dist = float(np.linalg.norm(move))
            theta, f = lay["inscribed"][k], lay["focal"][k]
            k0, k1 = x[index[p["k0"]]], x[index[p["k1"]]]
            u_r = r / angle if angle > 0 else np.zeros(3)
            u_m = move / dist if dist > 0 else np.zeros(3)
            rot_grad = {p[q]: u_r[i] for i, q in enumerate(("rx", "ry", "rz"))}
            move_grad = {**{p[q]: u_m[i] for i, q in enumerate(("x", "y", "z"))},
                         "centre_scale": float(u_m @ self.nominal_centres[k])}
            rows.append({"camera": cam.name,
                         "rotation_deg": float(np.degrees(angle)),
                         "rotation_sigma_deg": None if (v := sigma(rot_grad)) is None else float(np.degrees(v)),
                         "centre_mm": 1000.0 * dist,
                         "centre_sigma_mm": None if (v := sigma(move_grad)) is None else 1000.0 * v,
                         "lens_edge_px": float(f * theta * (k0 + k1 * theta * theta)),
                         "lens_edge_sigma_px": sigma({p["k0"]: f * theta, p["k1"]: f * theta ** 3})})
        return rows

    def best_owners(self, p_head, q_obs, candidates=2):
        """For fitting: each control point's camera among the ``candidates`` whose axes are nearest its
        observed direction, the one that predicts its observed pixel best. Near a seam the owner from
        the observed direction alone depends on the very parameters being fitted."""
        score = self._seam_scores(pano.sphere_from_pano(q_obs, self.image_size, radius=1.0))
        order = np.argsort(-score, axis=1)[:, :candidates]
        err = np.full(order.shape, np.inf)
        for rank in range(order.shape[1]):
            for i in range(len(self.frames)):
                m = order[:, rank] == i
                if m.any():
                    qi = self._through_camera(p_head[m], i)[0]
                    err[m, rank] = pano.wrapped_pixel_error(qi, q_obs[m], self.image_size[0])
        return order[np.arange(len(order)), np.argmin(err, axis=1)]

    def project_head(self, p_head, jacobian=False):
        if not jacobian:
            return self._project_by_owner(p_head)[1]
        q, J = self.project_world(p_head, ZERO, ZERO, jacobian=True)   # the head pose: d/dt = d/dp_head
        return q, J[:, :, 3:6], J[:, :, 6:]

    def _rotation_derivatives(self):
        """dEA (n_cam, 3, 3, 3): d(E_k A_k)_ij / d(rotation mismatch_k)_m, for kernels.rig.jacobians."""
        rot = self._unpack()[0]
        return np.ascontiguousarray(np.stack([np.einsum("acm,cb->abm", rotation.rotation_and_jacobian(r)[1], A)
                                              for r, A in zip(rot, self.frames)]))

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """As the base class, in the compiled kernels (kernels.rig.project_by_owner, project_through,
        jacobians: the pose applied there, the pose's and the intrinsics' jacobians chained per point). Each
        point goes through its owner by the seam rule, or, for the very array a fit fixed them for
        (``fixed_owners``: (p_world, owners)), through those."""
        R, dR, t = self._pose(rvec, tvec)
        fixed = self.fixed_owners
        own = fixed[1] if fixed is not None and fixed[0] is p_world else None
        p = np.ascontiguousarray(p_world, dtype=np.float64).reshape(-1, 3)
        k = self._kernel_constants()
        if own is None:
            own, q, _ = self._project_by_owner(p, R=R, t=t)
        else:
            own = np.ascontiguousarray(own, dtype=np.int64)
            q = rig_kernel.project_through(p, R, t, own, k.C, k.A, k.EA, k.K0, k.K1, k.B, k.rho, k.W, k.H)
        if not jacobian:
            return q
        full = jacobian is True
        J, Jc = rig_kernel.jacobians(p, R, t, np.ascontiguousarray(dR), own, k.C, k.A, k.EA,
                                     self._rotation_derivatives() if full else NO_ROTATION_DERIVATIVES, k.K0, k.K1,
                                     k.B, k.rho, k.W, k.H, full)
        if not full:
            return q, J
        n = self.n_intrinsics   # the camera columns placed: the model's parameter vector's layout
        return q, rig_kernel.full_jacobian(J, Jc, own, len(PER_CAMERA), n + SCALE, n + INV_RADIUS,
                                           np.ascontiguousarray(self.nominal_centres, dtype=np.float64), n)

    def unproject_head(self, q):
        """Rays (origins, unit directions; head frame) of panorama pixels q (N, 2): the owning camera's
        centre and the ray its pixels put there (kernels.rig.unproject)."""
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
        FD, dir_owner = self._owner_cells(len(q))[-2:]
        _, origins, dirs = rig_kernel.unproject(q, FD, dir_owner, *self._kernel_constants())
        return origins, dirs

    def in_domain(self, p_head):
        """Points away from the camera centres that exactly one camera's panorama region holds (near
        points at seams can fall in a stitching gap or appear twice)."""
        _, C, _, _, _ = self._unpack()
        p = np.asarray(p_head, dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):   # points it cannot project: not in it (below)
            r = np.linalg.norm(p, axis=-1)
        _, consistent = self._owners_for(p, with_consistency=True)
        return (r > 2.0 * np.max(np.linalg.norm(C, axis=1))) & consistent & super().in_domain(p)

    # ---- fit --------------------------------------------------------------------------------------
    @classmethod
    def _settle(cls, model, p_world, q, noise_px, robust, covariance, opts, candidates):
        """From ``model``: a robust fit at 1 px noise, each control point's camera chosen by residual among
        the ``candidates`` cameras nearest its observed direction, then the fit at the real noise;
        residuals and RMS by the fitted model's own ownership rule."""
        fit = refine(model, p_world, q, robust=True, noise_px=max(noise_px, 1.0), covariance=False, **opts)
        m = fit.model
        m.fixed_owners = (p_world, m.best_owners(m.head_from_world(p_world), q, candidates=candidates))
        fit = refine(m, p_world, q, robust=robust, noise_px=noise_px, covariance=covariance, **opts)
        fit.model.fixed_owners = None
        fit.residuals = fit.model.residuals(p_world, q)
        fit.rms_px = float(np.sqrt(np.mean(np.sum(fit.residuals ** 2, axis=1))))
        return fit

    @classmethod
    def check_options(cls, n_points, head="ladybug2", **_):
        """The head must load (a registered name, a layout JSON or a factory calibration file)."""
        load_head(head)

    @classmethod
    def parameter_names_for(cls, head="ladybug2", **_):
        return cls((2, 1), layout=load_head(head)).intrinsic_names()

    @classmethod
    def fit(cls, p_world, q, image_size, head="ladybug2", robust=False, noise_px=0.3, fix=(), covariance=True):
        """Fit to control points from the nominal ``head``: a name, a layout JSON or a factory file."""
        layout = load_head(head)
        base = EquirectModel.fit(p_world, q, image_size, robust=robust, noise_px=noise_px).model
        model = cls(image_size, base.rvec, base.tvec, None, layout)
        names = model.intrinsic_names()
        free = free_mask(names, fix)
        depth = np.linalg.norm(base.head_from_world(p_world), axis=1)
        warn = []
        spread = np.std(1.0 / depth) / np.mean(1.0 / depth)
        if spread < 0.05:
            msg = (f"ladybug-rig: the control points are all at about one depth ({np.median(depth):.2f} m, "
                   f"1/depth spread {100 * spread:.1f} %): the camera offsets and the stitching radius cannot "
                   "be told apart from rotations; they are held at their nominal values")
            warnings.warn(msg, PanokWarning, stacklevel=3)
            warn.append(msg)
            free &= ~np.array([n.endswith((".x", ".y", ".z")) or n == "inv_stitch_radius" for n in names])
        # seams from the observations, then once more from the fitted model
        v_obs = pano.sphere_from_pano(q, image_size, radius=1.0)
        model.fixed_owners = (p_world, model.owner(v_obs))
        counts = np.bincount(model.fixed_owners[1], minlength=len(layout.cameras))
        for cam, n in zip(layout.cameras, counts):
            if n < MIN_POINTS_PER_CAMERA:
                msg = (f"ladybug-rig: {cam.name} sees only {n} control point(s); its parameters rest on the prior "
                       f"(expect errors of pixels in its part of the panorama): add targets in its view")
                warnings.warn(msg, PanokWarning, stacklevel=3)
                warn.append(msg)
        sigma, mean = model.prior_sigma(), model.nominal_parameters()
        bounds = model.parameter_bounds()
        # a global step: the head's size is the one thing far from the prior (4 to 8 cm rings); try a few
        # scales with only the pose, s and 1/R free (robust: gross errors must not pick it), start from the best
        coarse = np.array([n in GLOBAL for n in names]) & free
        best = None
        for s0 in (1.0,) if layout.measured else HEAD_SCALE_STARTS:
            start = model.copy_with(intrinsics=np.where(np.array(names) == "centre_scale", s0, model.intrinsics))
            try:
                trial = refine(start, p_world, q, free=coarse, prior_sigma=sigma, prior_mean=mean, robust=True,
                               noise_px=max(noise_px, 1.0), bounds=bounds, max_nfev=30, covariance=False)
            except CalibrationError:
                continue
            if best is None or trial.cost < best.cost:
                best = trial
        if best is not None:
            model = best.model
            model.fixed_owners = (p_world, model.owner(v_obs))
        # continuation: a well-conditioned, robust first fit (residuals weighted as 1 px noise, Cauchy so
        # that a seam point given the wrong camera cannot drag it), each control point's camera re-chosen
        # from it by residual, then the MAP fit at the real noise
        opts = dict(free=free, prior_sigma=sigma, prior_mean=mean, bounds=bounds)
        fit = cls._settle(model, p_world, q, noise_px, robust, covariance, opts, candidates=2)
        limit = max(WRONG_BASIN_MIN_PX, WRONG_BASIN_SIGMAS * noise_px * np.sqrt(2))
        off = np.hypot(*fit.residuals.T) > limit
        if off.any():
            # a second chance: every point's camera among three, from a robust fit of the first result (a
            # point given the wrong camera, or a camera pulled into a wrong basin by one, shows as residuals
            # far above the noise); kept if fewer points are that far off
            retry = cls._settle(fit.model, p_world, q, noise_px, robust, covariance, opts, candidates=3)
            if np.sum(np.hypot(*retry.residuals.T) > limit) < off.sum():
                fit = retry
        err = np.hypot(*fit.residuals.T)
        off = np.flatnonzero(err > limit)
        if len(off) and not robust:
            cams = fit.model.camera_of_point(fit.model.head_from_world(p_world[off]))
            msg = (f"ladybug-rig: {len(off)} control point(s) are more than {limit:.1f} px off the fitted model "
                   f"(worst {err[off].max():.1f} px, through {', '.join(sorted({layout.cameras[c].name for c in cams}))}):"
                   " the fit may have settled in a wrong basin there, or those points are mismeasured; look at the "
                   "residual map (panok evaluate MODEL CONTROL.csv -o DIR) and try --robust")
            warnings.warn(msg, PanokWarning, stacklevel=3)
            warn.append(msg)
        fit.model.info["warnings"] = warn
        if robust:
            fit.outliers = err > OUTLIER_SIGMAS * max(noise_px, 1e-6) * np.sqrt(2)
        return fit
