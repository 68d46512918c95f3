"""``kmeans-grid``: the paper's non-uniform image coordinate system as a lookup-and-interpolate model.

Nodes: the K-Means cluster centres of the control points' SVD-normalised elliptic coordinates
(method.md steps 3, 5-7), placed on the sphere at the mean direction of their members (with the mean
depth kept for the grid figures). At node j the model stores
  - a_j = (du, dv): a correction of panorama position, pixels;
  - o_j = (ox, oy, oz): an offset of the ray origin from the head centre, metres: the depth-dependent
    part (a point at depth d is displaced by about |o_perp| / d), which the paper's residuals, grouped
    by depth, show and which no 2-D grid can hold.
Between nodes both are interpolated with normalised Gaussian weights on the sphere,
    W_j(v) = exp(v . n_j / s^2) / sum_k exp(v . n_k / s^2),  a(v) = sum W_j a_j,  o(v) = sum W_j o_j,
which is smooth everywhere, seam and poles included. The model is a generalized camera: direction v
has the ray o(v) + t v and the pixel q = pano(v) + a(v). Projection solves v = normalize(p - o(v)) by
fixed-point iteration; unprojection solves pano(v) + a(v) = q. Both are exact inverses of each other.
"""
import numpy as np

from ..errors import InputError
from ..fitting import refine
from ..geometry import pano, elliptic_from_sphere
from ..kmeans import kmeans_segmentation, choose_k
from ..photogrammetry import principal_frame
from .base import CameraModel
from .equirect import EquirectModel
from .registry import register

PER_NODE = ("du", "dv", "ox", "oy", "oz")
# Weak Gaussian priors about zero: a few px of correction, ray offsets of the size of a head (cm).
# Measured on simulated rooms (seeds 2024, 1-4): these beat 1/10 px and 2/10 cm; see docs/kmeans-grid.md.
PRIOR_SIGMA = {"du": 3.0, "dv": 3.0, "ox": 0.05, "oy": 0.05, "oz": 0.05}  # px, px, m, m, m
KERNEL_WIDTH_FACTOR = 1.3  # kernel width s = factor x median angle to the nearest node


def elliptic_features(p_head, focal_half_distance):
    """SVD-normalised elliptic coordinates (N, 3) of head-frame points (method.md steps 2-3, 6)."""
    e = elliptic_from_sphere(p_head, focal_half_distance)
    frame = principal_frame(e)
    return frame.normalised(e), e, frame


@register
class KMeansGridModel(CameraModel):
    name = "kmeans-grid"
    central = False
    description = "the paper's K-Means non-uniform grid: per-node pixel corrections and ray offsets (depth)"

    def __init__(self, image_size, rvec=(0, 0, 0), tvec=(0, 0, 0), params=None, nodes=None, kernel_width=0.3,
                 node_depth=None, default_depth_m=3.0, segmentation=None):
        self.nodes = np.array([[0.0, 0.0, 1.0]]) if nodes is None else np.asarray(nodes, dtype=np.float64)
        self.kernel_width = float(kernel_width)
        self.node_depth = np.full(len(self.nodes), np.nan) if node_depth is None else np.asarray(node_depth, float)
        self.default_depth_m = float(default_depth_m)
        self.segmentation = segmentation or {}
        super().__init__(image_size, rvec, tvec, params)

    def intrinsic_names(self):
        return [f"n{j}.{p}" for j in range(len(self.nodes)) for p in PER_NODE]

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
    def _values(self):
        t = self.intrinsics.reshape(-1, 5)
        return t[:, 0:2], t[:, 2:5]

    def weights(self, v):
        """(N, 3) directions -> normalised node weights W (N, k)."""
        e = (v @ self.nodes.T) / self.kernel_width ** 2
        e -= e.max(axis=1, keepdims=True)
        g = np.exp(e)
        return g / g.sum(axis=1, keepdims=True)

    def _field(self, v, derivative=False):
        A, O = self._values()
        W = self.weights(v)
        a, o = W @ A, W @ O
        if not derivative:
            return W, a, o
        nbar = W @ self.nodes
        s2 = self.kernel_width ** 2
        a_v = (np.einsum("nj,jc,jd->ncd", W, A, self.nodes) - a[:, :, None] * nbar[:, None, :]) / s2
        o_v = (np.einsum("nj,jc,jd->ncd", W, O, self.nodes) - o[:, :, None] * nbar[:, None, :]) / s2
        return W, a, o, a_v, o_v

    def correction(self, v):
        """Pixel correction a(v) (N, 2) and ray origin o(v) (N, 3) at head directions v."""
        _, a, o = self._field(v)
        return a, o

    # ---- core -----------------------------------------------------------------------------------
    def _direction(self, p):
        v = p / np.linalg.norm(p, axis=1, keepdims=True)
        for _ in range(50):
            _, _, o = self._field(v)
            g = p - o
            v_new = g / np.linalg.norm(g, axis=1, keepdims=True)
            step = np.max(np.abs(v_new - v)) if len(v) else 0.0
            v = v_new
            if step < 1e-15:
                break
        return v

    def project_head(self, p_head, jacobian=False):
        p = np.asarray(p_head, dtype=np.float64)
        v = self._direction(p)
        if not jacobian:
            _, a, _ = self._field(v)
            return pano.pano_from_head(v, self.image_size) + a
        W, a, o, a_v, o_v = self._field(v, derivative=True)
        q0, J_P = pano.pano_from_head(v, self.image_size, jacobian=True)
        g = p - o
        gn = np.linalg.norm(g, axis=1)
        N = (np.eye(3) - v[:, :, None] * v[:, None, :]) / gn[:, None, None]
        Minv = np.linalg.inv(np.eye(3) + N @ o_v)
        MN = Minv @ N
        Jv = J_P + a_v                                  # dq/dv (N, 2, 3)
        J_p = Jv @ MN                                   # dq/dp
        k = len(self.nodes)
        J_i = np.zeros((len(p), 2, k, 5))
        J_i[:, 0, :, 0] = W
        J_i[:, 1, :, 1] = W
        J_i[:, :, :, 2:5] = -np.einsum("ncd,nde,nj->ncje", Jv, MN, W)
        return q0 + a, J_p, J_i.reshape(len(p), 2, 5 * k)

    def unproject_head(self, q):
        q = np.asarray(q, dtype=np.float64)
        v = pano.sphere_from_pano(q, self.image_size, radius=1.0)
        for _ in range(60):
            _, a, _ = self._field(v)
            v_new = pano.sphere_from_pano(q - a, self.image_size, radius=1.0)
            step = np.max(np.abs(v_new - v)) if len(v) else 0.0
            v = v_new
            if step < 1e-15:
                break
        _, _, o = self._field(v)
        return o, v

    # ---- fit --------------------------------------------------------------------------------------
    @classmethod
    def fit(cls, p_world, q, image_size, clusters=11, distance="euclidean", seed=0, robust=False,
            noise_px=0.3, replicates=10, **_):
        """The paper's pipeline as a model fit: equirect pose, elliptic coordinates, K-Means, grid fit."""
        base = EquirectModel.fit(p_world, q, image_size, robust=robust, noise_px=noise_px).model
        p_head = base.head_from_world(p_world)
        depth = np.linalg.norm(p_head, axis=1)
        f = 0.5 * float(np.median(depth))
        feats, _, _ = elliptic_features(p_head, f)
        if clusters == "auto":
            k, _ = choose_k(feats, seed=seed, distance=distance)
        else:
            k = int(clusters)
        max_k = len(p_world) // 5
        if k > max_k:
            raise InputError(f"clusters: {k} clusters need at least {5 * k} control points "
                             f"(5 parameters a node), got {len(p_world)}; use at most {max(max_k, 1)}")
        seg = kmeans_segmentation(feats, k, distance, replicates=replicates, seed=seed)
        v = p_head / depth[:, None]
        nodes, node_depth = [], []
        for j in range(k):
            m = seg.labels == j
            c = v[m].mean(axis=0)
            nodes.append(c / np.linalg.norm(c))
            node_depth.append(float(depth[m].mean()))
        nodes = np.array(nodes)
        cosang = np.clip(nodes @ nodes.T, -1, 1)
        np.fill_diagonal(cosang, -1)
        nn = np.arccos(cosang.max(axis=1)) if k > 1 else np.array([1.0])
        width = float(np.clip(KERNEL_WIDTH_FACTOR * np.median(nn), 0.1, 1.0))
        segmentation = {"k": k, "distance": distance, "sse": seg.sse, "replicate_sse": list(seg.replicate_sse),
                        "labels": seg.labels.tolist(), "focal_half_distance_m": f}
        model = cls(image_size, base.rvec, base.tvec, np.zeros(5 * k), nodes, width, node_depth,
                    float(np.median(depth)), segmentation)
        sigma = np.tile([PRIOR_SIGMA[p] for p in PER_NODE], k)
        return refine(model, p_world, q, prior_sigma=sigma, prior_mean=np.zeros(5 * k), robust=robust,
                      noise_px=noise_px)
