"""The camera-model interface: a small NumPy core per model, one OpenCV-style layer for all.

A model maps head-frame points to panorama pixels (``project_head``) and pixels to rays
(``unproject_head``); the pose (``rvec``, ``tvec``: world -> head, as cv2.projectPoints) is shared. Every
model declares ``name``, its intrinsic parameter names, and implements the same few methods; the
OpenCV-compatible methods below only reshape and chain the pose in. Conventions: docs/conventions.md.
"""
import copy
import math

import cv2
import numpy as np

from .._checks import as_points, as_vector, as_image_size, as_matrix
from ..errors import InputError
from ..geometry import pano, rotation, point_on_ray_at_distance
from ..kernels.pose import MAX_COORDINATE
from ..maps import MapView, interpolated_map


def rows_within(a, limit):
    """(...,) whether every entry of the last axis of a is finite and below limit in size (NaN compares
    false): the rule of the points and pixels a model takes (docs/conventions.md)."""
    return np.all(np.abs(a) < limit, axis=-1)


IDENTITY, ZERO = np.eye(3), np.zeros(3)   # the pose of head-frame points, for kernels that take one
NO_TURN = np.zeros((3, 3, 3))             # ... and its rotation's derivatives (unused: the tvec columns are d/dp_head)
BUILD_AFTER_POINTS = 4096   # a model's derived kernel data is built once its calls with the same values reach this


class CameraModel:
    """Base class. Subclasses set ``name``, ``central``, ``description`` and implement the core methods."""

    name = None
    central = True
    description = ""
    min_points = 6
    # points per project_world call in projectPoints' batches, so that its working memory stays constant in
    # N: numpy chains hold several arrays of the block's size; a model whose compiled kernels allocate only
    # their outputs takes larger blocks (each block's outputs are copied into the caller's arrays)
    batch_points = 1 << 16

    def __init__(self, image_size, rvec=(0.0, 0.0, 0.0), tvec=(0.0, 0.0, 0.0), params=None):
        self.image_size = as_image_size(image_size)
        self.rvec = as_vector(rvec, 3, "rvec")
        self.tvec = as_vector(tvec, 3, "tvec")
        names = self.intrinsic_names()
        values = np.zeros(len(names)) if params is None else np.asarray(
            [params[n] for n in names] if isinstance(params, dict) else params, dtype=np.float64)
        if values.shape != (len(names),):
            raise InputError(f"{self.name}: expected {len(names)} intrinsic parameters, got {values.shape}")
        self.intrinsics = values
        self.info = {}        # fit report, stored with the model
        self.control = None   # the control points it was fitted on: dict(ids, p_world, q)
        self._cache = {}      # derived data (kernel constants, cells, tables), rebuilt when the intrinsics change

    # ---- what each model implements -------------------------------------------------------------
    def intrinsic_names(self):
        """Names of the intrinsic parameters, in jacobian column order."""
        raise NotImplementedError

    def project_head(self, p_head, jacobian=False):
        """(N, 3) head-frame points -> q (N, 2); with jacobian also dq/dp (N, 2, 3), dq/dintrinsics (N, 2, n)."""
        raise NotImplementedError

    def unproject_head(self, q):
        """(N, 2) pixels -> origins (N, 3), unit directions (N, 3), head frame."""
        raise NotImplementedError

    def in_domain(self, p_head):
        """(N,) bool: points whose pixel unprojects to a ray pointing at them (for most models all that they
        project: finite coordinates within kernels.pose.MAX_COORDINATE, docs/conventions.md)."""
        return rows_within(p_head, MAX_COORDINATE)

    def camera_of_point(self, p_head):
        """(N,) index of the physical camera each head-frame point reaches the panorama through, or None
        for a model without physical cameras."""
        return None

    def camera_of_pixel(self, q):
        """(N,) index of the physical camera whose region of the panorama holds each pixel (N, 2) (the
        seams), or None for a model without physical cameras."""
        return None

    # maps (maps.interpolated_map): within one camera the projection's slopes are continuous, so a map
    # cell's bilinear error scales with the square of its size (False: they jump somewhere, as at a lookup
    # table's cell edges, and half cells are judged on samples of their own)
    smooth_map = True
    # maps: the model's pixels are those of an equirectangular panorama of image_size (longitude and
    # latitude linear in u and v: docs/conventions.md), so a map cell may be interpolated in directions
    panorama_pixels = True

    def one_camera_cells(self, view, depth, X, Y):
        """For maps (maps.interpolated_map): (ncy, ncx) the camera through which every pixel of each map
        cell (corners X, Y) goes, -1 where that is not proven. Models without seams: camera 0 everywhere."""
        return np.zeros((len(Y) - 1, len(X) - 1), np.int64)

    def _worth_building(self, what, n):
        """Whether derived data ``what`` (a cache name) pays for the current values: once calls with the same
        intrinsics have asked for BUILD_AFTER_POINTS points in all (one call of that many at once; a fit's
        evaluations each have new values and never reach it)."""
        key = self.intrinsics.tobytes()
        count = self._cache.get(what + "_count")
        total = (count[1] if count is not None and count[0] == key else 0) + n
        self._cache[what + "_count"] = (key, total)
        return total >= BUILD_AFTER_POINTS

    def structure(self):
        """Non-parameter data that defines the model (nodes, layout...): JSON-ready dict."""
        return {}

    @classmethod
    def from_structure(cls, image_size, rvec, tvec, params, structure):
        return cls(image_size, rvec, tvec, params)

    def default_depth(self):
        """Depth (m) used by undistortPoints / maps of non-central models when none is given."""
        return None

    # ---- fitting: each model's ``fit(p_world, q, image_size, **options)`` names the options it takes ----
    @classmethod
    def check_options(cls, n_points, **options):
        """Raise InputError for options this model cannot honour with n_points control points (before
        any fit). The default: nothing to check beyond min_points (calibrate checks that)."""

    @classmethod
    def parameter_names_for(cls, **options):
        """The intrinsic parameter names a fit with these options has (for --fix and --list-params)."""
        return cls((2, 1)).intrinsic_names()

    # ---- common core --------------------------------------------------------------------------------
    @property
    def n_intrinsics(self):
        return len(self.intrinsics)

    @property
    def parameters(self):
        return dict(zip(self.intrinsic_names(), self.intrinsics.tolist()))

    def copy_with(self, rvec=None, tvec=None, intrinsics=None):
        """The same model (structure shared, not rebuilt: fits call this every evaluation) with another
        pose and/or intrinsics; no fit report or control points."""
        m = copy.copy(self)
        if rvec is not None:
            m.rvec = as_vector(rvec, 3, "rvec")
        if tvec is not None:
            m.tvec = as_vector(tvec, 3, "tvec")
        if intrinsics is not None:
            values = np.array(intrinsics, dtype=np.float64)
            if values.shape != self.intrinsics.shape:
                raise InputError(f"{self.name}: expected {self.n_intrinsics} intrinsic parameters, got {values.shape}")
            m.intrinsics = values
        m.info = {}
        m.control = None
        m._cache = {}
        return m

    def reference_points(self, n=1500, depths=(1.0, 3.0, 10.0, 30.0)):
        """Room points (M, 3) that show what the model does: its control points, or, for a model without
        (one made from a factory file), n directions spread evenly over the sphere at each depth (m) from
        the head, in the room frame (exports fit their approximations on these)."""
        if self.control is not None:
            return np.asarray(self.control["p_world"], dtype=np.float64)
        k = np.arange(n) + 0.5
        z = 1.0 - 2.0 * k / n
        phi = np.pi * (3.0 - np.sqrt(5.0)) * k                 # a Fibonacci sphere
        d = np.column_stack([np.sqrt(1.0 - z * z) * np.cos(phi), np.sqrt(1.0 - z * z) * np.sin(phi), z])
        p_head = np.concatenate([r * d for r in depths])
        R = rotation.rotation_and_jacobian(self.rvec)[0]
        return (p_head - self.tvec) @ R                          # p_world = R^T (p_head - t)

    def _pose(self, rvec=None, tvec=None):
        """(R, dR/drvec, t) of a pose given to project_world (None: the model's own), checked; R and dR
        (rotation.rotation_and_jacobian) of the last rvec are kept: the calls of a script, or of a fit's
        jacobian and residual at one pose, share them. t is float64 and contiguous, as the kernels take it."""
        r = self.rvec if rvec is None else as_vector(rvec, 3, "rvec")
        t = self.tvec if tvec is None else as_vector(tvec, 3, "tvec")
        key = r.tobytes()
        kept = self._cache.get("rotation")
        if kept is None or kept[0] != key:
            kept = self._cache["rotation"] = (key,) + rotation.rotation_and_jacobian(r)
        return kept[1], kept[2], np.ascontiguousarray(t, dtype=np.float64)

    def head_from_world(self, p_world, rvec=None, tvec=None):
        R = cv2.Rodrigues(np.asarray(self.rvec if rvec is None else rvec, dtype=np.float64).reshape(3, 1))[0]
        t = np.asarray(self.tvec if tvec is None else tvec, dtype=np.float64)
        return p_world @ R.T + t

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """(N, 3) room points -> q (N, 2), and with jacobian dq/d[rvec, tvec, intrinsics] (N, 2, 6 + n).

        ``jacobian`` may be True (all columns) or "pose" (the 6 pose columns only). Always exact.
        """
        R, dR, t = self._pose(rvec, tvec)
        p_head = p_world @ R.T + t
        if not jacobian:
            return self.project_head(p_head)
        q, J_p, J_i = self.project_head(p_head, jacobian=True)
        J_pose = rotation.chain_pose(J_p, dR, p_world)
        if jacobian == "pose":
            return q, J_pose
        return q, np.concatenate([J_pose, J_i], axis=2)

    def unproject_world(self, q):
        """Pixels (N, 2) -> rays in the ROOM frame (the calibrated pose applied): origins (N, 3), unit
        directions (N, 3). unprojectPoints gives them in the head frame."""
        o, d = self.unproject_head(q)
        R = cv2.Rodrigues(self.rvec.reshape(3, 1))[0]
        return (o - self.tvec) @ R, d @ R

    def residuals(self, p_world, q_observed):
        """(N, 2) observed - projected, du wrapped across the seam."""
        d = q_observed - self.project_world(p_world)
        d[:, 0] = pano.wrap_du(d[:, 0], self.image_size[0])
        return d

    def point_at_depth(self, q, depth):
        """Head-frame point of each pixel's ray at distance ``depth`` from the head centre."""
        o, d = self.unproject_head(q)
        if depth is None:
            return d
        return point_on_ray_at_distance(o, d, depth)

    # ---- the OpenCV-compatible layer ----------------------------------------------------------------
    def projectPoints(self, objectPoints, rvec=None, tvec=None, jacobian=True):
        """cv2.projectPoints-style: -> (imagePoints (N,1,2) float64, jacobian (2N, 6 + n) or None).

        rvec, tvec default to the calibrated pose. Rows of the jacobian alternate u, v per point as in
        OpenCV; columns are rvec (3), tvec (3), then the intrinsics. jacobian: True, "pose" or False:
        pass False when only the pixels are wanted (a script that drops the jacobian, as many do with
        cv2.projectPoints): the full jacobian of a model with many intrinsics costs far more than its
        pixels (kmeans-grid with k nodes: 2 x (6 + 6 k) numbers a point). Points the model cannot project
        come back NaN. Exact (each model's compiled kernel); memory beyond the output stays constant in N.
        """
        p = as_points(objectPoints, 3, "objectPoints")
        if not jacobian:
            return self._chunked(lambda a: self.project_world(a, rvec, tvec), p, (2,)).reshape(-1, 1, 2), None
        if jacobian == "pose":
            q, J = self._chunked(lambda a: self.project_world(a, rvec, tvec, jacobian="pose"), p, (2,), (2, 6))
            return q.reshape(-1, 1, 2), J.reshape(-1, 6)
        q, J = self.project_world(p, rvec, tvec, jacobian=jacobian)
        return q.reshape(-1, 1, 2), J.reshape(-1, J.shape[2])

    def unprojectPoints(self, imagePoints):
        """Pixels (N,2)/(N,1,2)/(1,N,2) -> (origins (N,3), directions (N,3) unit) in the HEAD frame (as
        OpenCV's undistortPoints answers in the camera's frame); ``unproject_world`` (and ``panok
        unproject``) give the same rays in the room frame."""
        q = as_points(imagePoints, 2, "imagePoints")
        o, d = self.unproject_head(q)
        return o, d

    def undistortPoints(self, distorted, R=None, P=None, depth=None):
        """Raw panorama pixels -> (N,1,2): the ideal central equirectangular pixels (P None) or the
        pixels of the perspective view P (3x3), after rotating by R (3x3, None = identity).
        Non-central models place each ray's point at ``depth`` m (default: their stitching sphere)."""
        q = as_points(distorted, 2, "distorted")
        X = self.point_at_depth(q, self._depth(depth))
        if R is not None:
            X = X @ as_matrix(R, (3, 3), "R").T
        if P is None:
            out = pano.pano_from_sphere(X, self.image_size)
        else:
            K = np.asarray(P, dtype=np.float64)
            if K.shape == (3, 4):
                K = K[:, :3]
            K = as_matrix(K, (3, 3), "P")
            with np.errstate(divide="ignore", invalid="ignore"):
                h = X @ K.T
                out = h[:, :2] / h[:, 2:3]
            out[X[:, 2] <= 0] = np.nan
        return out.reshape(-1, 1, 2)

    def initUndistortRectifyMap(self, R, newCameraMatrix, size, m1type, depth=None):
        """Maps for cv2.remap (use borderMode=cv2.BORDER_WRAP on panoramas).

        newCameraMatrix None: the corrected equirectangular panorama of ``size`` (w, h); a 3x3 matrix: a
        perspective view of ``size``. R rotates the output view (None = identity), as in OpenCV the output
        ray d maps to R^T d in the head frame. m1type: cv2.CV_32FC1 (map1 = u, map2 = v), CV_32FC2 or
        CV_16SC2. Non-central models take depth= (m). Cells of 8 pixels inside one camera's region are
        interpolated where that is within MAP_TOLERANCE_PX (1/64 px) of the exact map, every other pixel
        is exact (maps.interpolated_map; maps.exact_map computes every pixel).
        """
        w, h = as_image_size(size, "size")
        if m1type not in (cv2.CV_32FC1, cv2.CV_16SC2, cv2.CV_32FC2):
            raise InputError(f"m1type: expected cv2.CV_32FC1, cv2.CV_32FC2 or cv2.CV_16SC2, got {m1type!r}")
        Rm = np.eye(3) if R is None else as_matrix(R, (3, 3), "R")
        Kinv = None if newCameraMatrix is None else np.linalg.inv(as_matrix(newCameraMatrix, (3, 3), "newCameraMatrix"))
        mapx, mapy = interpolated_map(self, MapView(w, h, Kinv, Rm), self._depth(depth))
        if m1type == cv2.CV_32FC1:
            return mapx, mapy
        if m1type == cv2.CV_32FC2:
            return np.dstack([mapx, mapy]), None
        return cv2.convertMaps(mapx, mapy, cv2.CV_16SC2)

    # ---- helpers --------------------------------------------------------------------------------
    def _depth(self, depth):
        """The depth (m) at which undistortPoints and the maps place each ray's point: ``depth``, or the
        model's default (its stitching sphere) for None; None for a central model (every depth gives the
        same pixels). A depth must be a distance, finite and > 0 (InputError otherwise: NaN gave maps of
        NaN, 0 or a negative one maps of points the rays do not reach or the mirror's)."""
        if depth is not None:
            try:
                d = float(depth)
            except (TypeError, ValueError):
                d = math.nan
            if not (math.isfinite(d) and d > 0.0):
                raise InputError(f"depth: expected a distance in metres, finite and > 0 (a far scene: a large one, "
                                 f"such as 1e6), got {depth!r}")
        if self.central:
            return None
        return self.default_depth() if depth is None else d

    def _chunked(self, fn, p, *shapes):
        """fn over blocks of p, its results (one per shape: the per-point shape) into preallocated arrays."""
        c = self.batch_points
        if len(p) <= c:
            return fn(p)
        outs = [np.empty((len(p),) + s) for s in shapes]
        for s in range(0, len(p), c):
            r = fn(p[s:s + c])
            for o, v in zip(outs, r if len(shapes) > 1 else (r,)):
                o[s:s + c] = v
        return outs[0] if len(shapes) == 1 else tuple(outs)

    def __repr__(self):
        return f"<panok_cv {self.name} model {self.image_size[0]}x{self.image_size[1]}, {self.n_intrinsics} intrinsics>"

