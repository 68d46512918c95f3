"""kmeans-grid in numpy, point by point as arrays: an independent reference for its compiled kernels
(panok_cv/kernels/kmeans_grid.py), written from the model's definition (docs/method.md, the model's
docstring): the K-Means nodes' values spread by normalised Gaussian weights with a background weight,
sampled at the nodes of a table of TABLE_STEP_DEG in longitude and latitude, read bilinearly in a
direction's table cell; the projection's fixed point v = normalize(p - o(v)) and the unprojection's
v + t(v) parallel to the pixel's bearing, both by plain iteration; the full jacobian by its chain."""
import numpy as np

from panok_cv.geometry import pano
from panok_cv.models.kmeans_grid import (BACKGROUND_WIDTHS, FIXED_POINT_TOL, TABLE_STEP_DEG, table_directions,
                                         table_shape)


def node_weights(m, v):
    """The nodes' Gaussian weights (N, k) at unit directions v (N, 3), normalised with the background's."""
    s2 = m.kernel_width ** 2
    e = np.concatenate([v @ m.nodes.T, np.full((len(v), 1), np.cos(BACKGROUND_WIDTHS * m.kernel_width))], axis=1) / s2
    g = np.exp(e - e.max(axis=1, keepdims=True))
    return (g / g.sum(axis=1, keepdims=True))[:, :-1]


def table_cells(v, derivative=False):
    """Each direction's table cell: its four corners' node indices (N, 4), bilinear weights (N, 4) and,
    with derivative, d weight / d v (N, 4, 3)."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    rho2 = x * x + z * z
    rho = np.sqrt(rho2)
    h = np.deg2rad(TABLE_STEP_DEG)
    n_lon, n_lat = table_shape()
    fu = (np.arctan2(x, z) + np.pi) / h
    fv = np.clip((np.arctan2(y, rho) + 0.5 * np.pi) / h, 0.0, n_lat - 1 - 1e-9)
    i0, j0 = np.floor(fu).astype(np.intp), np.floor(fv).astype(np.intp)
    f, g = fu - i0, fv - j0
    i0 %= n_lon
    i1 = (i0 + 1) % n_lon
    idx = np.column_stack([j0 * n_lon + i0, j0 * n_lon + i1, (j0 + 1) * n_lon + i0, (j0 + 1) * n_lon + i1])
    w = np.column_stack([(1 - f) * (1 - g), f * (1 - g), (1 - f) * g, f * g])
    if not derivative:
        return idx, w
    dfv = np.column_stack([z, np.zeros_like(z), -x]) / (h * np.where(rho2 > 0, rho2, 1.0))[:, None]
    dgv = np.column_stack([-x * y / np.where(rho > 0, rho, 1.0), rho, -z * y / np.where(rho > 0, rho, 1.0)]) / \
        (h * (rho2 + y * y))[:, None]
    dw = np.stack([-(1 - g)[:, None] * dfv - (1 - f)[:, None] * dgv, (1 - g)[:, None] * dfv - f[:, None] * dgv,
                   -g[:, None] * dfv + (1 - f)[:, None] * dgv, g[:, None] * dfv + f[:, None] * dgv], axis=1)
    return idx, w, dw


def field(m, v, derivative=False):
    """(W (N, k), t (N, 3), o (N, 3)[, dt/dv, do/dv (N, 3, 3)]) of model m at unit directions v."""
    values = m.intrinsics.reshape(-1, 6)
    cells = table_cells(v, derivative)
    idx, w = cells[0], cells[1]
    corner_w = node_weights(m, table_directions()[idx.ravel()]).reshape(idx.shape + (-1,))   # (N, 4, k)
    corners = corner_w @ values                                                              # (N, 4, 6)
    W = np.einsum("nc,nck->nk", w, corner_w)
    t, o = np.einsum("nc,ncd->nd", w, corners[:, :, :3]), np.einsum("nc,ncd->nd", w, corners[:, :, 3:])
    if not derivative:
        return W, t, o
    return W, t, o, np.einsum("ncd,nce->nde", corners[:, :, :3], cells[2]), \
        np.einsum("ncd,nce->nde", corners[:, :, 3:], cells[2])


def direction(m, p, iterations=200):
    """The direction v of head-frame points p: v = normalize(p - o(v)), iterated."""
    v = p / np.linalg.norm(p, axis=1, keepdims=True)
    for _ in range(iterations):
        g = p - field(m, v)[2]
        v_new = g / np.linalg.norm(g, axis=1, keepdims=True)
        done = np.max(np.abs(v_new - v)) < FIXED_POINT_TOL
        v = v_new
        if done:
            break
    return v


def project_head(m, p, jacobian=False):
    """Pixels (N, 2) of head-frame points p; with jacobian also dq/dp (N, 2, 3) and dq/d intrinsics
    (N, 2, 6 k): dq/dt_j = J_pano(v + t) W_j, dq/do_j = -J_pano (I + dt/dv) (I + N do/dv)^-1 N W_j."""
    v = direction(m, p)
    if not jacobian:
        return pano.pano_from_head(v + field(m, v)[1], m.image_size)
    W, t, o, t_v, o_v = field(m, v, derivative=True)
    q, J_P = pano.pano_from_head(v + t, m.image_size, jacobian=True)
    N = (np.eye(3) - v[:, :, None] * v[:, None, :]) / np.linalg.norm(p - o, axis=1)[:, None, None]
    MN = np.linalg.inv(np.eye(3) + N @ o_v) @ N
    Jv = J_P @ (np.eye(3) + t_v)
    J_i = np.concatenate([np.einsum("ncd,nj->ncjd", J_P, W), -np.einsum("ncd,nde,nj->ncje", Jv, MN, W)], axis=3)
    return q, Jv @ MN, J_i.reshape(len(p), 2, -1)


def unproject_head(m, q, iterations=200):
    """(origins, unit directions) (N, 3) of pixels q: v + t(v) parallel to the pixel's bearing d."""
    d = pano.sphere_from_pano(q, m.image_size, radius=1.0)
    v = d
    for _ in range(iterations):
        t = field(m, v)[1]
        dt = np.einsum("ij,ij->i", d, t)
        v_new = (dt + np.sqrt(dt * dt - np.einsum("ij,ij->i", t, t) + 1.0))[:, None] * d - t
        done = np.max(np.abs(v_new - v)) < FIXED_POINT_TOL
        v = v_new
        if done:
            break
    return field(m, v)[2], v
