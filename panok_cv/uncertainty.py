"""Projection uncertainty of panok_cv's own models (the kind of answer mrcal gives for its models).

The fit stores the covariance of its pose and free intrinsics (fitting.parameter_covariance: the
measurement noise, estimated from the residuals, propagated through the optimiser with its priors);
a room point's projection inherits it through the projection jacobian.
"""
import numpy as np

from ._checks import as_points
from .errors import InputError


def projection_uncertainty(model, objectPoints):
    """1-sigma uncertainty of projected room points: (sigma (N,) px, RMS per axis; cov (N, 2, 2) px^2)."""
    cov = (model.info or {}).get("covariance")
    if not cov:
        raise InputError(f"{model.name} model: it carries no fit covariance (fit it with panok_cv.calibrate())")
    p = as_points(objectPoints, 3, "objectPoints")
    names = ["rvec.x", "rvec.y", "rvec.z", "tvec.x", "tvec.y", "tvec.z"] + model.intrinsic_names()
    index = {n: i for i, n in enumerate(names)}
    try:
        cols = [index[n] for n in cov["names"]]
    except KeyError as e:
        raise InputError(f"{model.name} model: covariance names parameter {e} the model does not have") from None
    C = np.asarray(cov["matrix"], dtype=np.float64)
    _, J = model.project_world(p, jacobian=True)
    Js = J[:, :, cols]
    S = np.einsum("nij,jk,nlk->nil", Js, C, Js)
    sigma = np.sqrt(np.clip(0.5 * (S[:, 0, 0] + S[:, 1, 1]), 0, None))
    return sigma, S


def uncertainty_map(model, step_px=32, depth=None):
    """sigma (px) over the panorama, for room points at ``depth`` m along each pixel's ray (default:
    the model's default depth, or 3 m for central models)."""
    w, h = model.image_size
    uu, vv = np.meshgrid(np.arange(step_px / 2, w, step_px), np.arange(step_px / 2, h, step_px))
    q = np.column_stack([uu.ravel(), vv.ravel()])
    d = depth if depth is not None else (model.default_depth() or 3.0)
    p_head = model.point_at_depth(q, d)
    if model.central:
        p_head = p_head * d
    R = __import__("cv2").Rodrigues(model.rvec.reshape(3, 1))[0]
    p_world = (p_head - model.tvec) @ R
    sigma, _ = projection_uncertainty(model, p_world)
    return sigma.reshape(uu.shape), (uu, vv)
