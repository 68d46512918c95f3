"""``equirect``: the ideal central equirectangular panorama plus a pose (mrcal LENSMODEL_LONLAT with
fx = W/2pi, fy = H/pi, cx = W/2 - 1/2, cy = H/2 - 1/2; COLMAP EQUIRECTANGULAR). No intrinsics."""
import numpy as np

from ..fitting import refine, spherical_pose
from ..geometry import pano
from ..kernels import equirect as equirect_kernel
from .base import IDENTITY, NO_TURN, ZERO, CameraModel
from .registry import register


@register
class EquirectModel(CameraModel):
    name = "equirect"
    central = True
    description = "ideal central equirectangular panorama + pose (mrcal LONLAT, COLMAP EQUIRECTANGULAR)"

    def intrinsic_names(self):
        return []

    def project_head(self, p_head, jacobian=False):
        """The compiled kernel with the head frame as the pose (I, 0): its tvec columns are d/dp_head."""
        p = np.ascontiguousarray(p_head, dtype=np.float64).reshape(-1, 3)
        W, H = float(self.image_size[0]), float(self.image_size[1])
        if not jacobian:
            return equirect_kernel.project_world(p, IDENTITY, ZERO, W, H)
        q, J = equirect_kernel.pose_jacobian(p, IDENTITY, ZERO, NO_TURN, W, H)
        return q, J[:, :, 3:6], np.zeros((len(p), 2, 0))

    def project_world(self, p_world, rvec=None, tvec=None, jacobian=False):
        """In the compiled kernel (kernels/equirect.py), the jacobian too (the pose's columns: all there are)."""
        R, dR, t = self._pose(rvec, tvec)
        p = np.ascontiguousarray(p_world, dtype=np.float64).reshape(-1, 3)
        W, H = float(self.image_size[0]), float(self.image_size[1])
        if jacobian:
            return equirect_kernel.pose_jacobian(p, R, t, dR, W, H)
        return equirect_kernel.project_world(p, R, t, W, H)

    def unproject_head(self, q):
        return equirect_kernel.unproject(np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2), *self.image_size)

    @classmethod
    def fit(cls, p_world, q, image_size, robust=False, noise_px=0.3, covariance=True):
        v = pano.sphere_from_pano(q, image_size, radius=1.0)
        rvec, tvec = spherical_pose(p_world, v)
        return refine(cls(image_size, rvec, tvec), p_world, q, robust=robust, noise_px=noise_px, covariance=covariance)
