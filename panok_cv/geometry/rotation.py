"""Rotations as OpenCV Rodrigues vectors, with derivatives (cv2.Rodrigues does the work)."""
import cv2
import numpy as np

_BLOCK = 1 << 15


def rotation_and_jacobian(rvec):
    """rvec (3,) -> R (3, 3) and dR/drvec as (3, 3, 3) with [i, j, k] = d R_ij / d r_k."""
    R, J = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    # OpenCV's jacobian is (3, 9): row k is d vec(R) / d r_k with vec row-major
    return R, J.reshape(3, 3, 3).transpose(1, 2, 0)


def rotate(R, p):
    """Apply R (3, 3) to (..., 3) points."""
    return np.asarray(p, dtype=np.float64) @ R.T


def chain_pose(J_p, dR, p_world):
    """dq/d[rvec, tvec] (N, 2, 6) from dq/dp_head J_p (N, 2, 3), p_head = R p_world + t, dR as from
    rotation_and_jacobian: the tvec columns are J_p, the rvec column k is J_p (dR_k p_world)."""
    p = np.asarray(p_world, dtype=np.float64)
    M = dR.transpose(1, 0, 2).reshape(3, 9)
    out = np.empty(J_p.shape[:-1] + (6,))
    for s in range(0, len(p), _BLOCK):   # blocks that stay in cache; per component (broadcasting
        V = M.T @ p[s:s + _BLOCK].T        # small axes costs numpy dearly); V[3 i + k, n] = (dR_k p)_i
        Jb = J_p[s:s + _BLOCK]
        cols = []
        for a in range(J_p.shape[1]):
            j = [np.ascontiguousarray(Jb[:, a, i]) for i in range(3)]
            cols += [j[0] * V[k] + j[1] * V[3 + k] + j[2] * V[6 + k] for k in range(3)] + j
        np.stack(cols, axis=1, out=out[s:s + _BLOCK].reshape(len(V[0]), -1))
    return out
