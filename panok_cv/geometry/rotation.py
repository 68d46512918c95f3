"""Rotations as OpenCV Rodrigues vectors, with derivatives (cv2.Rodrigues does the work)."""
import cv2
import numpy as np


def rotation_and_jacobian(rvec):
    """rvec (3,) -> R (3, 3) and dR/drvec as (3, 3, 3) with [i, j, k] = d R_ij / d r_k."""
    R, J = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    # OpenCV's jacobian is (3, 9): row k is d vec(R) / d r_k with vec row-major
    return R, J.reshape(3, 3, 3).transpose(1, 2, 0)


def rotate(R, p):
    """Apply R (3, 3) to (..., 3) points."""
    return np.asarray(p, dtype=np.float64) @ R.T


def pose_jacobian(dR, p_world):
    """d p_head / d [rvec, tvec] for p_head = R p_world + t: (..., 3, 6)."""
    p = np.asarray(p_world, dtype=np.float64)
    out = np.empty(p.shape[:-1] + (3, 6))
    out[..., :, :3] = np.einsum("ijk,...j->...ik", dR, p)
    out[..., :, 3:] = np.eye(3)
    return out
