"""``dlt``: the paper's conventional system, an 11-parameter DLT on the panorama's pixels.

The DLT is a perspective camera: P ~ K [R | t] with K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]; the
pose is the DLT-derived EOP. On a 360-degree panorama it is a poor model (points behind its principal
plane project through the mirror point; ``in_domain`` is z > 0), which is what the paper measures.
"""
import cv2
import numpy as np

from ..fitting import FitResult, parameter_covariance
from ..kernels import dlt as dlt_kernel
from ..photogrammetry import dlt_decompose, dlt_solve
from .base import IDENTITY, NO_TURN, ZERO, CameraModel
from .registry import register


@register
class DLTModel(CameraModel):
    name = "dlt"
    central = True
    description = "11-parameter DLT (perspective) on the panorama pixels: the paper's conventional system"
    panorama_pixels = False     # a perspective camera's pixels (maps: no interpolation in directions)

    def intrinsic_names(self):
        return ["fx", "fy", "skew", "cx", "cy"]

    def K(self):
        fx, fy, s, cx, cy = self.intrinsics
        return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def project_head(self, p_head, jacobian=False):
        """The compiled kernel with the head frame as the pose (I, 0): its tvec columns are d/dp_head."""
        p = np.ascontiguousarray(p_head, dtype=np.float64).reshape(-1, 3)
        if not jacobian:
            return dlt_kernel.project_world(p, IDENTITY, ZERO, self.intrinsics.tolist())
        q, J = dlt_kernel.jacobian(p, IDENTITY, ZERO, NO_TURN, self.intrinsics.tolist(), True)
        return q, J[:, :, 3:6], J[:, :, 6:]

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """In the compiled kernel (kernels/dlt.py), with the pose's jacobian or the full one."""
        R, dR, t = self._pose(rvec, tvec)
        p = np.ascontiguousarray(p_world, dtype=np.float64).reshape(-1, 3)
        if jacobian:
            return dlt_kernel.jacobian(p, R, t, dR, self.intrinsics.tolist(), jacobian is True)
        return dlt_kernel.project_world(p, R, t, self.intrinsics.tolist())

    def unproject_head(self, q):
        return dlt_kernel.unproject(np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2), self.intrinsics.tolist())

    def in_domain(self, p_head):
        return (p_head[..., 2] > 0) & super().in_domain(p_head)

    @classmethod
    def fit(cls, p_world, q, image_size, covariance=True):
        fit = dlt_solve(p_world, q, refine=True)
        K, R, C = dlt_decompose(fit.L)
        rvec = cv2.Rodrigues(R)[0].ravel()
        model = cls(image_size, rvec, -R @ C, [K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]])
        model.info["dlt_L"] = fit.L.tolist()
        res = model.residuals(p_world, q)
        rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))
        return FitResult(model, res, rms, 0.5 * float(np.sum(res ** 2)), 0, np.zeros(len(q), bool),
                         parameter_covariance(model, p_world, q) if covariance else None)
