"""The paper's pipeline on one panorama of a calibration room (docs/method.md steps 1-10), both systems.

- conventional system: the control points' measured pixels in conventional photogrammetric image
  coordinates (centred, mm, y up) and, for 3-D work, the central equirectangular rays of those pixels;
- K-Means system: the paper's non-uniform image coordinate system, i.e. the ``kmeans-grid`` model fitted
  to the same points: its corrected (non-uniform) image coordinates and its rays.

Our reading where the paper is silent (docs/paper-reproduction.md): the 3-D coordinates compared by
the 3-D affine transform (Table 2) are each system's ray of the control point placed at the point's
distance from the head (both systems get the same depths, so the comparison is of their rays alone).
Returns plain numbers; the report (panok_cv.report) only formats them.
"""
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import griddata

from . import geometry as g
from .calibration import calibrate, cross_validate, options_for
from .models import model_names
from .models.equirect import EquirectModel
from .models.kmeans_grid import KMeansGridModel, elliptic_features
from .photogrammetry import (dlt_solve, dlt_iop, dlt_eop, fit_affine_2d, fit_affine_3d, principal_frame,
                             fit_hyperbolic_paraboloid, apply_affine)


@dataclass
class SystemResult:
    """Everything the paper reports for one image coordinate system."""
    name: str
    svd_singular_values: np.ndarray
    svd_axes: np.ndarray
    paraboloid: dict
    affine3d_rmse_axis: np.ndarray
    affine3d_rmse: float
    affine3d_residuals: np.ndarray
    image_xy_mm: np.ndarray
    dlt_L: np.ndarray
    dlt_parameter_rmse: np.ndarray
    dlt_residuals_mm: np.ndarray
    dlt_rms_mm: float
    iop: dict
    eop: dict


@dataclass
class PaperResults:
    image_size: tuple
    n_control: int
    conventional: SystemResult
    kmeans: SystemResult
    affine2d_matrix: np.ndarray
    affine2d_rmse_mm: float
    segmentation: dict
    nodes_px: np.ndarray
    node_depth: np.ndarray
    depth_grid: np.ndarray
    control_px: np.ndarray
    control_depth: np.ndarray
    elliptic_pixels: np.ndarray     # (N, 3) elliptic coordinates from the pixels (paper's eq. 1 use)
    elliptic_points: np.ndarray     # (N, 3) elliptic coordinates of the 3-D head-frame points
    claims: dict
    models: dict = field(default_factory=dict)  # name -> {train, cv, heldout px, heldout mm, n_params}
    kmeans_model: object = None
    equirect_model: object = None
    rig_model: object = None


def _system(name, elliptic, p_world, rays_o, rays_d, depth, xy_mm):
    frame = principal_frame(elliptic)
    surf = fit_hyperbolic_paraboloid(frame.to_frame(elliptic))
    # each system's ray of the control point at the point's distance from the head (docs/method.md step 4)
    aff = fit_affine_3d(g.point_on_ray_at_distance(rays_o, rays_d, depth), p_world)
    dlt = dlt_solve(p_world, xy_mm, refine=True)
    return SystemResult(
        name=name, svd_singular_values=frame.singular_values, svd_axes=frame.axes,
        paraboloid={"a": surf.a, "b": surf.b, "c": surf.c, "rmse": surf.rmse},
        affine3d_rmse_axis=aff.rmse_axis, affine3d_rmse=aff.rmse, affine3d_residuals=aff.residuals,
        image_xy_mm=xy_mm, dlt_L=dlt.L, dlt_parameter_rmse=dlt.parameter_rmse, dlt_residuals_mm=dlt.residuals,
        dlt_rms_mm=dlt.rms, iop=dlt_iop(dlt.L), eop={k: v for k, v in dlt_eop(dlt.L).items() if k != "R"})


def run_paper_pipeline(room, clusters=11, seed=0, progress=None, with_models=True, folds=5):
    """Run the whole method on a :class:`~panok_cv.datasets.Room`; returns :class:`PaperResults`."""
    say = progress or (lambda msg: None)
    size = room.image_size
    p, q = room.control.p_world, room.control.q
    w, h = size

    say("step 1-2: pixels -> sphere -> elliptic coordinates")
    R_px = g.sphere_radius_px(w)
    ell_pix = g.elliptic_from_sphere(g.sphere_from_pano(q, size), R_px / 2.0)

    say("steps 3-7: equirect pose, K-Means non-uniform grid (kmeans-grid fit)")
    eq = EquirectModel.fit(p, q, size).model
    km_fit = KMeansGridModel.fit(p, q, size, clusters=clusters, seed=seed)
    km = km_fit.model
    p_head = eq.head_from_world(p)
    depth = np.linalg.norm(p_head, axis=1)
    f_metric = km.segmentation["focal_half_distance_m"]
    _, ell_pts, _ = elliptic_features(km.head_from_world(p), f_metric)

    say("step 5: depth field")
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 256), np.linspace(0, h - 1, 128))
    depth_grid = griddata(q, depth, (gu, gv), method="linear")

    say("step 8: conventional and non-uniform image coordinates, 2-D affine")
    xy_conv = g.photo_from_pano(q, size)
    depth_km = np.linalg.norm(km.head_from_world(p), axis=1)
    # the non-uniform coordinates of each control point: its pixel with the grid's correction removed,
    # for its own depth (the grid is depth-dependent)
    o, d = km.unproject_head(q)
    ideal = g.pano_from_sphere(g.point_on_ray_at_distance(o, d, depth_km), size)
    xy_km = g.photo_from_pano(ideal, size)
    aff2 = fit_affine_2d(xy_conv, xy_km)

    say("steps 9-10: DLT (IOP/EOP) and 3-D affine for both systems")
    o_c, d_c = eq.unproject_head(q)
    conv = _system("conventional", ell_pix, p, o_c, d_c, depth, xy_conv)
    kms = _system("K-Means", ell_pts, p, o, d, depth_km, apply_affine(aff2.matrix, xy_conv))

    nodes_px = g.pano_from_sphere(km.nodes, size)
    claims = {
        "affine3d_improvement_pct": 100.0 * (1.0 - kms.affine3d_rmse / conv.affine3d_rmse),
        "dlt_residual_improvement_pct": 100.0 * (1.0 - kms.dlt_rms_mm / conv.dlt_rms_mm),
        "principal_point_conv_mm": float(np.hypot(conv.iop["x0"], conv.iop["y0"])),
        "principal_point_kmeans_mm": float(np.hypot(kms.iop["x0"], kms.iop["y0"])),
        "L_difference": float(conv.iop["L"] - kms.iop["L"]),
    }
    pc, pk = claims["principal_point_conv_mm"], claims["principal_point_kmeans_mm"]
    claims["principal_point_reduction_pct"] = 100.0 * (1.0 - pk / pc)
    claims["principal_point_change_rel_kmeans_pct"] = 100.0 * (pc - pk) / pk if pk > 0 else float("inf")
    res = PaperResults(size, len(p), conv, kms, aff2.matrix, aff2.rmse, dict(km.segmentation), nodes_px,
                       km.node_depth, depth_grid, q, depth, ell_pix, ell_pts, claims,
                       kmeans_model=km, equirect_model=eq)
    if with_models:
        res.models = evaluate_registered_models(room, seed=seed, folds=folds, progress=say, clusters=clusters)
        res.rig_model = res.models.pop("_rig_model", None)
    return res


def evaluate_registered_models(room, seed=0, folds=5, progress=None, clusters=11):
    """Every registered model: train RMS, k-fold CV RMS on the control points, held-out RMS on the check
    points against their noise-free positions (px and mm on the panorama sphere)."""
    import warnings
    from .errors import PanokWarning
    size = room.image_size
    p, q = room.control.p_world, room.control.q
    out = {}
    for name in model_names():
        if progress:
            progress(f"model {name}: fit, {folds}-fold cross-validation, check points")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PanokWarning)
            opts = options_for(name, {"clusters": clusters})
            m, rep = calibrate(p, q, size, model=name, ids=room.control.ids, seed=seed, **opts)
            cv = cross_validate(name, p, q, size, folds=folds, seed=seed, **opts)
        e = g.wrapped_pixel_error(m.project_world(room.check.p_world), room.check.q_true, size[0])
        e = e[np.isfinite(e)]
        held = float(np.sqrt(np.mean(e ** 2)))
        out[name] = {"train_rms_px": rep["train_rms_px"], "cv_rms_px": cv, "heldout_rms_px": held,
                     "heldout_rms_mm": held * g.PIXEL_SIZE_MM, "n_parameters": 6 + m.n_intrinsics}
        if name == "ladybug-rig":
            out["_rig_model"] = m
    return out
