"""The camera-model interface: a small NumPy core per model, one OpenCV-style layer for all.

A model maps head-frame points to panorama pixels (``project_head``) and pixels to rays
(``unproject_head``); the pose (``rvec``, ``tvec``: world -> head, as cv2.projectPoints) is shared. Every
model declares ``name``, its intrinsic parameter names, and implements the same few methods; the
OpenCV-compatible methods below only reshape and chain the pose in. Conventions: docs/conventions.md.
"""
import copy

import cv2
import numpy as np

from .._checks import as_points, as_vector, as_image_size, as_matrix
from ..errors import InputError
from ..geometry import pano, rotation, point_on_ray_at_distance
from ..geometry.fast_angles import fast_atan2, fast_hypot

_CHUNK = 1 << 16  # points per block in batch calls: memory stays constant in N
TABLE_BLOCK = 1 << 16  # points per block through a model's table (its temporaries stay in cache)
MAP_CELL_PX = 8           # maps are exact on this grid and bilinear inside a cell ...
MAP_TOLERANCE_PX = 1 / 32  # ... where that is within this of the exact map (cv2.remap interpolates in 1/32 px steps)
HALF_CELL_LATITUDE = np.deg2rad(75.0)   # seams' half cells interpolate raw pixels only this far from the equator


class _MapView:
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


class CameraModel:
    """Base class. Subclasses set ``name``, ``central``, ``description`` and implement the core methods."""

    name = None
    central = True
    description = ""
    min_points = 6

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
        self._cache = {}      # derived data (tables), rebuilt when the intrinsics change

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
        """(N,) bool: points whose pixel unprojects to a ray pointing at them (all, for most models)."""
        return np.all(np.isfinite(p_head), axis=-1)

    def project_head_table(self, p_head, jacobian=False):
        """A model with a tabulated projection (within ``fast_tolerance_px`` of project_head) answers a
        block of points from it: q (N, 2), dq/dp (N, 2, 3) if jacobian (else None), and the indices of
        the points it leaves to project_head (their rows are NaN). Models without one: exact, none left."""
        if jacobian:
            q, J_p, _ = self.project_head(p_head, jacobian=True)
            return q, J_p, np.zeros(0, np.intp)
        return self.project_head(p_head), None, np.zeros(0, np.intp)

    def map_samples(self, p_head, exact=False):
        """For maps: raw pixels (N, 2) of head-frame points, and the camera (N,) each went through
        (None for models of one camera: nothing in their maps jumps). Models with a table answer from it
        unless exact, within ``fast_tolerance_px`` in the maps' measure (geometry.map_pixel_error)."""
        return self.project_head(p_head), None

    fast_tolerance_px = 0.0   # how far project_head_table may be from project_head
    fast_min_points = None    # calls with at least this many points use project_head_table (None: never)

    def structure(self):
        """Non-parameter data that defines the model (nodes, layout...): JSON-ready dict."""
        return {}

    @classmethod
    def from_structure(cls, image_size, rvec, tvec, params, structure):
        return cls(image_size, rvec, tvec, params)

    def default_depth(self):
        """Depth (m) used by undistortPoints / maps of non-central models when none is given."""
        return None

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

    def head_from_world(self, p_world, rvec=None, tvec=None):
        R = cv2.Rodrigues(np.asarray(self.rvec if rvec is None else rvec, dtype=np.float64).reshape(3, 1))[0]
        t = np.asarray(self.tvec if tvec is None else tvec, dtype=np.float64)
        return p_world @ R.T + t

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """(N, 3) room points -> q (N, 2), and with jacobian dq/d[rvec, tvec, intrinsics] (N, 2, 6 + n).

        ``jacobian`` may be True (all columns) or "pose" (the 6 pose columns only). Always exact.
        """
        r = self.rvec if rvec is None else as_vector(rvec, 3, "rvec")
        t = self.tvec if tvec is None else as_vector(tvec, 3, "tvec")
        R, dR = rotation.rotation_and_jacobian(r)
        p_head = p_world @ R.T + t
        if not jacobian:
            return self.project_head(p_head)
        q, J_p, J_i = self.project_head(p_head, jacobian=True)
        J_pose = rotation.chain_pose(J_p, dR, p_world)
        if jacobian == "pose":
            return q, J_pose
        return q, np.concatenate([J_pose, J_i], axis=2)

    def _project_world_table(self, p_world, rvec, tvec, pose_jacobian):
        """project_world through the model's table in cache-sized blocks (the pose chain per block too),
        then the exact path, in blocks as well, for every point the table left."""
        r = self.rvec if rvec is None else as_vector(rvec, 3, "rvec")
        t = self.tvec if tvec is None else as_vector(tvec, 3, "tvec")
        R, dR = rotation.rotation_and_jacobian(r)
        Rt = np.hstack([R, np.reshape(t, (3, 1))])
        n = len(p_world)
        q = np.empty((n, 2))
        J = np.empty((n, 2, 6)) if pose_jacobian else None
        left = []
        for s in range(0, n, TABLE_BLOCK):
            pw = np.ascontiguousarray(p_world[s:s + TABLE_BLOCK], dtype=np.float64)
            # R p + t: cv2.transform (float64) costs a tenth of numpy's (N, 3) @ (3, 3) here
            p_head = cv2.transform(pw.reshape(-1, 1, 3), Rt).reshape(-1, 3)
            qb, Jb, lb = self.project_head_table(p_head, pose_jacobian)
            q[s:s + TABLE_BLOCK] = qb
            if pose_jacobian:
                J[s:s + TABLE_BLOCK] = rotation.chain_pose(Jb, dR, pw)
            if len(lb):
                left.append(lb + s)
        if left:
            left = np.concatenate(left)
            exact = lambda a: self.project_world(a, r, t, jacobian="pose" if pose_jacobian else False)
            if pose_jacobian:
                q[left], J[left] = self._chunked(exact, p_world[left], (2,), (2, 6))
            else:
                q[left] = self._chunked(exact, p_world[left], (2,))
        return (q, J) if pose_jacobian else q

    def unproject_world(self, q):
        """Pixels -> rays in the room frame: origins (N, 3), unit directions (N, 3)."""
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
    def projectPoints(self, objectPoints, rvec=None, tvec=None, jacobian=True, exact=False):
        """cv2.projectPoints-style: -> (imagePoints (N,1,2) float64, jacobian (2N, 6 + n) or None).

        rvec, tvec default to the calibrated pose. Rows of the jacobian alternate u, v per point as in
        OpenCV; columns are rvec (3), tvec (3), then the intrinsics. jacobian: True, "pose" or False.
        Points the model cannot project come back NaN. Batches of at least ``fast_min_points`` points
        (models with a tabulated projection: see ``fast_tolerance_px``) without the intrinsics columns
        use the table unless ``exact``. Large batches run in blocks (memory stays constant in N).
        """
        p = as_points(objectPoints, 3, "objectPoints")
        table = self._use_table(len(p), exact)
        if not jacobian:
            if table:
                q = self._project_world_table(p, rvec, tvec, False)
            else:
                q = self._chunked(lambda a: self.project_world(a, rvec, tvec), p, (2,))
            return q.reshape(-1, 1, 2), None
        if jacobian == "pose":
            if table:
                q, J = self._project_world_table(p, rvec, tvec, True)
            else:
                q, J = self._chunked(lambda a: self.project_world(a, rvec, tvec, jacobian="pose"), p, (2,), (2, 6))
            return q.reshape(-1, 1, 2), J.reshape(-1, 6)
        q, J = self.project_world(p, rvec, tvec, jacobian=jacobian)
        return q.reshape(-1, 1, 2), J.reshape(-1, J.shape[2])

    def _use_table(self, n, exact):
        return (not exact) and self.fast_min_points is not None and n >= self.fast_min_points

    def unprojectPoints(self, imagePoints):
        """Pixels (N,2)/(N,1,2)/(1,N,2) -> (origins (N,3), directions (N,3) unit), head frame."""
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

    def initUndistortRectifyMap(self, R, newCameraMatrix, size, m1type, depth=None, exact=False):
        """Maps for cv2.remap (use borderMode=cv2.BORDER_WRAP on panoramas).

        newCameraMatrix None: the corrected equirectangular panorama of ``size`` (w, h); a 3x3 matrix: a
        perspective view of ``size``. R rotates the output view (None = identity), as in OpenCV the output
        ray d maps to R^T d in the head frame. m1type: cv2.CV_32FC1 (map1 = u, map2 = v), CV_32FC2 or
        CV_16SC2. Non-central models take depth= (m). The raw pixel is sampled on a grid of 8-pixel
        cells (through the model's table, if it has one) and each cell filled by bilinear interpolation
        of the raw pixels, or of the raw direction's difference from the output pixel's own, or pixel by
        pixel, whichever is the cheapest that its test at two pixels finds within MAP_TOLERANCE_PX / 2
        (_interpolated_map): the map is within MAP_TOLERANCE_PX (1/32 px, cv2.remap's own step) of the
        exact one (tested), in geometry.map_pixel_error's measure: plain pixels up to 60 deg of
        latitude, beyond that du counting cos(latitude) / cos(60 deg) of itself (a u pixel next to a
        pole spans next to nothing of the scene). exact=True computes every pixel through the exact
        projection.
        """
        w, h = as_image_size(size, "size")
        if m1type not in (cv2.CV_32FC1, cv2.CV_16SC2, cv2.CV_32FC2):
            raise InputError(f"m1type: expected cv2.CV_32FC1, cv2.CV_32FC2 or cv2.CV_16SC2, got {m1type!r}")
        Rm = np.eye(3) if R is None else as_matrix(R, (3, 3), "R")
        Kinv = None if newCameraMatrix is None else np.linalg.inv(as_matrix(newCameraMatrix, (3, 3), "newCameraMatrix"))
        D = self._depth(depth)
        view = _MapView(w, h, Kinv, Rm)

        def samples_of(qo):
            d = view.directions(qo)
            return self._chunked(lambda a: self._map_samples_or_none(a if D is None else D * a, exact), d, (2,), ())

        if exact or w * h <= 4 * MAP_CELL_PX ** 2:
            uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            q = samples_of(np.column_stack([uu.ravel(), vv.ravel()]))[0]
            mapx, mapy = q[:, 0].reshape(h, w).astype(np.float32), q[:, 1].reshape(h, w).astype(np.float32)
        else:
            mapx, mapy = self._interpolated_map(samples_of, view)
        if m1type == cv2.CV_32FC1:
            return mapx, mapy
        if m1type == cv2.CV_32FC2:
            return np.dstack([mapx, mapy]), None
        return cv2.convertMaps(mapx, mapy, cv2.CV_16SC2)

    def _interpolated_map(self, samples_of, view):
        """The map from samples at the corners of MAP_CELL_PX cells (nodes), each cell filled by the
        cheapest of three ways that its test says is within MAP_TOLERANCE_PX / 2 of the samples
        (geometry.map_pixel_error) at two pixels:

        1. bilinear in the raw pixels themselves (u unwrapped across the panorama's seam; cv2.resize,
           float weights) between nodes refined to half cells by their curvature (_half_cell_nodes):
           the map is smooth inside one camera's part of the panorama;
        2. bilinear in S - d, d the output pixel's own direction and S the raw pixel's (the difference
           is small and smooth also next to the poles, where u is not), d exact per pixel, the raw
           pixel S's equirectangular position (per pixel of the cells that need it);
        3. pixel by pixel, through the samples: cells that neither fits (a seam), and those whose
           corners and test pixels went through more than one camera (whatever their test says: a
           seam that only grazes a cell is a jump the test points may miss)."""
        c = MAP_CELL_PX
        w, h = view.w, view.h
        W, H = self.image_size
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
            U = self._unwrapped_u(np.where(finite, node[..., 0], 0.0), W)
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
        delta = pano.sphere_from_pano(node.reshape(-1, 2), self.image_size, radius=1.0) - view.directions(q_node)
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
        # way 2's test, where way 1 failed: S - d bilinear at the test pixel (its place in its cell)
        ty, tx = np.nonzero(ok2)
        if len(ty):
            fx, fy = ((cx[tx] - gx[tx]) / c)[:, None], ((cy[ty] - gy[ty]) / c)[:, None]
            d_cell = (1 - fy) * ((1 - fx) * delta[ty, tx] + fx * delta[ty, tx + 1]) \
                + fy * ((1 - fx) * delta[ty + 1, tx] + fx * delta[ty + 1, tx + 1])
            way2 = self._from_sphere_delta(view.directions(np.column_stack([cx[tx], cy[ty]]).astype(np.float64)), d_cell)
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
            uv2 = self._from_sphere_delta(np.column_stack(view.row_directions(r0, r1)),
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
            uv2 = self._from_sphere_delta(view.directions(q), d_px)
            mapx[Vp, Up], mapy[Vp, Up] = uv2[:, 0], uv2[:, 1]
        # way 3: the rest (seams and their neighbours: a seam's corner, where a sensor's edge meets it,
        # can reach into a cell between its corners), in half cells: bilinear between samples at their
        # corners where these went through one camera and their test pixels agree, else pixel by pixel
        by, bx = np.nonzero(~(ok1 | ok2))
        if len(by):
            Up, Vp = self._half_cells(samples_of, node, node_cam, by, bx, gx, gy, c, w, h, mapx, mapy)
            q = samples_of(np.column_stack([Up, Vp]).astype(np.float64))[0]
            mapx[Vp, Up], mapy[Vp, Up] = q[:, 0], q[:, 1]
        return np.ascontiguousarray(mapx, dtype=np.float32), np.ascontiguousarray(mapy, dtype=np.float32)

    def _half_cells(self, samples_of, node, node_cam, by, bx, gx, gy, c, w, h, mapx, mapy):
        """Way 3's first step for the cells (by, bx): samples at their edges' midpoints and centres, so
        that each cell is four half cells with sampled corners, and at a test pixel in each half cell
        (5/8 of it along both axes: bilinear's error there is 94 % of its largest at the centre; a half
        cell's is a quarter of a cell's); a half cell whose corners and test pixel went through one
        camera, and whose bilinear interpolation between its corners (u unwrapped from the first) is
        within MAP_TOLERANCE_PX / 2 of the test's sample (geometry.map_pixel_error), is filled so.
        Returns the pixels (columns, rows) of the other half cells."""
        W, H = self.image_size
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
                                  & (pano.map_pixel_error(guess, tq, (W, H)) <= 0.5 * MAP_TOLERANCE_PX))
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

    @staticmethod
    def _unwrapped_u(U, W):
        """Node u (ny, nx) unwrapped across the panorama's seam: along each row, then each row shifted by
        whole turns to follow the one above (a shift per row keeps the rows' own unwrapping)."""
        U = np.unwrap(U, period=W, axis=1)
        turns = np.rint(np.median(np.diff(U, axis=0), axis=1) / W)
        U = U - W * np.concatenate([[0.0], np.cumsum(turns)])[:, None]
        return U - W * np.floor((np.median(U) + 0.5) / W)      # most of it in [-0.5, W - 0.5), as maps are

    def _from_sphere_delta(self, d, delta):
        """Raw pixels (N, 2) of the directions d + delta (N, 3 each; the sum need not be unit)."""
        W, H = self.image_size
        S = d + delta
        u = fast_atan2(-S[:, 0], -S[:, 2]) * (W / (2 * np.pi)) - 0.5     # lon + pi, so u in [-0.5, W - 0.5)
        u -= W * (u >= W - 0.5)
        v = fast_atan2(fast_hypot(S[:, 0], S[:, 2]), -S[:, 1]) * (H / np.pi) - 0.5   # lat + pi / 2
        return np.column_stack([u, v])

    def _map_samples_or_none(self, p_head, exact):
        q, cam = self.map_samples(p_head, exact)
        return q, (np.zeros(len(q)) if cam is None else cam)

    # ---- helpers --------------------------------------------------------------------------------
    def _depth(self, depth):
        if self.central:
            return None
        return self.default_depth() if depth is None else float(depth)

    def _chunked(self, fn, p, *shapes):
        """fn over blocks of p, its results (one per shape: the per-point shape) into preallocated arrays."""
        c = _CHUNK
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


def _half_cell_nodes(F):
    """Node values F (ny, nx) on a grid twice as fine (2 ny - 1, 2 nx - 1): the nodes kept, the midpoints
    the mean of their neighbours less an eighth of the second difference there (exact for quadratics),
    along x, then along y; bilinear interpolation between these is ~4x closer to a smooth function
    than between the nodes (its error goes with the cell's square)."""
    def along(F, axis):
        F = np.moveaxis(F, axis, -1)
        D = np.empty_like(F)
        D[..., 1:-1] = F[..., 2:] - 2.0 * F[..., 1:-1] + F[..., :-2]
        D[..., 0], D[..., -1] = D[..., 1], D[..., -2]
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
        F = np.moveaxis(F, axis, -1)
        D4 = np.zeros_like(F)
        D4[..., 2:-2] = np.abs(F[..., 4:] - 4.0 * F[..., 3:-1] + 6.0 * F[..., 2:-2] - 4.0 * F[..., 1:-3] + F[..., :-4])
        D4[..., :2], D4[..., -2:] = D4[..., 2:3], D4[..., -3:-2]     # the ends: their neighbours'
        D2 = np.zeros_like(F)
        D2[..., 1:-1] = np.abs(F[..., 2:] - 2.0 * F[..., 1:-1] + F[..., :-2])
        D2[..., 0], D2[..., -1] = D2[..., 1], D2[..., -2]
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
