"""Refine the rig of a reconstruction from rig views on the sequence's own observations.

The calibration from one room leaves each camera a little off: its rotation (hundredths of a degree),
its centre (a few mm) and its lens (the radial mismatch). The sequence observes every camera thousands of
times, so one bundle adjustment refines them all: per view a rotation, a centre shift and a radial lens
term (k0, k1 about the camera's own axis, as the model's lens mismatch), with every registered frame's
head pose and every 3-D point (scipy least squares, sparse, soft-L1). COLMAP's own adjustment refines
a sensor's pose in the rig only as a whole, and with the translations free the metric scale is lost;
here each view's parameters are held to their calibrated values by Gaussian priors (PRIOR_SIGMA), so the
directions the data cannot see stay where the calibration put them: the overall scale (the baselines
are metric), the head frame's origin and its orientation. The refined views go back into the
reconstruction (frames, rig, points) and into the model (model-refined.json).

Views here are the rig views of panok_cv.views (equidistant fisheye, one per physical camera) or the raw
route's raw views (one per real camera of a factory file); each re-samples its source by its own `sample`.
"""
from copy import copy

import numpy as np
import scipy.optimize
import scipy.sparse
from scipy.spatial.transform import Rotation

from panok_cv.models.ladybug_rig import lens_mismatch
from panok_cv.views import view_pixels, view_rays, MAX_FISHEYE_THETA

from .export import rigid_from_pose

# 1-sigma of a view's parameters about the calibration: rotation (rad), centre (m, per axis), k0, k1
PRIOR_SIGMA = np.array([np.deg2rad(0.2)] * 3 + [0.003] * 3 + [0.01, 0.03])
PER_VIEW = 8
PIXEL_SIGMA = 0.5            # residual scale of an observation, px
ROBUST_SIGMAS = 3.0          # soft-L1 loss beyond this many sigmas
MAX_EVALUATIONS = 20       # function evaluations: the cost is within 1e-5 of its minimum by then


def _observations(rec, views):
    """Registered frames, points, the view of each camera id, and per observation (frame index, view
    index, point index, xy in OpenCV's pixel convention)."""
    view_of_camera = {}
    for image in rec.images.values():
        prefix = image.name.split("/", 1)[0]
        for k, v in enumerate(views):
            if v.name == prefix:
                view_of_camera[image.camera_id] = k
    frame_ids = sorted({im.frame_id for im in rec.images.values() if im.has_pose})
    frame_index = {f: i for i, f in enumerate(frame_ids)}
    point_ids = list(rec.points3D.keys())
    fr, vw, pt, xy = [], [], [], []
    for j, pid in enumerate(point_ids):
        for el in rec.points3D[pid].track.elements:
            image = rec.images[el.image_id]
            fr.append(frame_index[image.frame_id])
            vw.append(view_of_camera[image.camera_id])
            pt.append(j)
            xy.append(image.points2D[el.point2D_idx].xy)
    return frame_ids, point_ids, view_of_camera, np.array(fr), np.array(vw), np.array(pt), np.array(xy) - 0.5


def refine_rig(rec, views, model):
    """Refine the rig views of ``rec`` on its observations. Returns (the refined model or None, the
    refined views, what changed per view: rotation (deg), centre shift (mm), k0, k1); ``rec`` is updated
    in place: frames, rig, points, and every keypoint moved to its
    refined view (``refined_view``), so images rendered through the refined views match it."""
    frame_ids, point_ids, view_of_camera, fr, vw, pt, xy = _observations(rec, views)
    F, K, P = len(frame_ids), len(views), len(point_ids)
    R0, t0 = np.empty((F, 3, 3)), np.empty((F, 3))
    for i, f in enumerate(frame_ids):
        m = rec.frames[f].rig_from_world.matrix()            # rig = view 0
        R0[i], t0[i] = views[0].head_from_view @ m[:, :3], views[0].head_from_view @ m[:, 3] + views[0].centre
    X0 = np.array([rec.points3D[p].xyz for p in point_ids])
    V0 = np.array([v.head_from_view for v in views])
    C0 = np.array([v.centre for v in views])
    A = np.array([v.lens_frame for v in views])                            # each camera's own frame (its axis)
    focal, principal = np.array([v.focal for v in views]), np.array([v.principal for v in views])

    def unpack(x):
        R = Rotation.from_rotvec(x[:3 * F].reshape(F, 3)).as_matrix() @ R0
        t = t0 + x[3 * F:6 * F].reshape(F, 3)
        g = x[6 * F:6 * F + PER_VIEW * K].reshape(K, PER_VIEW)
        return R, t, g, X0 + x[6 * F + PER_VIEW * K:].reshape(P, 3)

    # observations sorted by (frame, view): each run shares one frame pose and one view, so the chain
    # world -> head -> camera frame is one 3x3 product per run
    order = np.lexsort((vw, fr))
    fr, vw, pt, xy = fr[order], vw[order], pt[order], xy[order]
    runs = np.flatnonzero(np.r_[True, (np.diff(fr) != 0) | (np.diff(vw) != 0), True])
    view_from_camera = np.einsum("kji,kjl->kil", V0, A)                    # V0^T A per view

    def residuals(x):
        R, t, g, X = unpack(x)
        E = Rotation.from_rotvec(g[:, :3]).as_matrix()
        C = C0 + g[:, 3:6]
        rays = np.empty((len(fr), 3))
        for a, b in zip(runs[:-1], runs[1:]):
            f, k = fr[a], vw[a]
            M = A[k].T @ E[k].T                                           # head -> camera frame
            d_cam = X[pt[a:b]] @ (M @ R[f]).T + M @ (t[f] - C[k])
            rays[a:b] = lens_mismatch(d_cam, g[k, 6], g[k, 7]) @ view_from_camera[k].T
        q = view_pixels("OPENCV_FISHEYE", (1.0, 1.0), (0.0, 0.0), rays) * focal[vw] + principal[vw]
        return np.concatenate([((q - xy) / PIXEL_SIGMA).ravel(), (g / PRIOR_SIGMA).ravel()])

    n_obs = len(fr)
    obs_rows = np.arange(2 * n_obs)
    obs = obs_rows // 2
    rows, cols = [], []
    for start, index, width in ((0, fr, 3), (3 * F, fr, 3), (6 * F, vw, PER_VIEW), (6 * F + PER_VIEW * K, pt, 3)):
        for c in range(width):
            rows.append(obs_rows)
            cols.append(start + width * index[obs] + c)
    rows.append(2 * n_obs + np.arange(PER_VIEW * K))
    cols.append(6 * F + np.arange(PER_VIEW * K))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n_x = 6 * F + PER_VIEW * K + 3 * P
    sparsity = scipy.sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * n_obs + PER_VIEW * K, n_x)).tocsc()
    free = np.ones(n_x, bool)
    free[[0, 1, 2, 3 * F, 3 * F + 1, 3 * F + 2]] = False      # the first frame's pose fixes the world frame
    x = np.zeros(n_x)

    def free_residuals(y):
        x[free] = y
        return residuals(x)

    sol = scipy.optimize.least_squares(free_residuals, x[free], jac_sparsity=sparsity[:, free], method="trf",
                                       tr_solver="lsmr", loss="soft_l1", f_scale=ROBUST_SIGMAS, x_scale="jac",
                                       max_nfev=MAX_EVALUATIONS, ftol=1e-8)
    x[free] = sol.x
    R, t, g, X = unpack(x)
    new_views = [refined_view(v, g[k], A[k]) for k, v in enumerate(views)]
    _write_back(rec, views, new_views, view_of_camera, frame_ids, point_ids, R, t, g, X, A)
    changes = [{"view": v.name, "rotation_deg": float(np.rad2deg(np.linalg.norm(g[k, :3]))),
                "centre_shift_mm": float(1000.0 * np.linalg.norm(g[k, 3:6])), "k0": float(g[k, 6]), "k1": float(g[k, 7])}
               for k, v in enumerate(views)]
    return refined_model(model, views, g), new_views, changes


def _inverse_lens(d_cam, k0, k1, iterations=8):
    """The inverse of the model's lens_mismatch (Newton on theta)."""
    rho = np.hypot(d_cam[:, 0], d_cam[:, 1])
    tp = np.arctan2(rho, d_cam[:, 2])
    th = tp / (1.0 + k0)
    for _ in range(iterations):
        th -= (th * (1.0 + k0 + k1 * th * th) - tp) / (1.0 + k0 + 3.0 * k1 * th * th)
    e = d_cam[:, :2] / np.where(rho > 0, rho, 1.0)[:, None]
    return np.column_stack([np.sin(th)[:, None] * e, np.cos(th)])


def refined_view(view, g, A):
    """The view a refinement g (rotation, centre shift, k0, k1 of camera frame A) makes of ``view``: turned
    by the refined rotation, at the refined centre, an ideal camera of the refined rays. Its pixel x' shows
    the source pixel (panorama or raw image) whose calibrated ray is A L(A^T R_old d(x')) (the rotation
    turns ray and view alike), sampled by the view's own ``sample`` exactly as the first views were."""
    new = copy(view)
    new.head_from_view = Rotation.from_rotvec(g[:3]).as_matrix() @ view.head_from_view
    new.centre = view.centre + g[3:6]
    own = view.rays()                                                       # the pixels' rays, view frame
    new.sample(new, lens_mismatch(own @ view.head_from_view.T @ A, g[6], g[7]) @ A.T, view.centre)
    theta = np.arccos(np.clip(own[:, 2], -1.0, 1.0)).reshape(new.mask.shape)
    new.mask[theta >= MAX_FISHEYE_THETA] = 0                                # the refined view's own axis
    return new


def refined_pixels(view, xy, g, A):
    """Where the keypoints xy (N, 2, OpenCV convention) of ``view`` lie in its refined view."""
    R = view.head_from_view
    d_cam = view_rays(view.colmap_model, view.focal, view.principal, xy) @ R.T @ A
    return view.pixels(_inverse_lens(d_cam, g[6], g[7]) @ A.T @ R)


def _write_back(rec, views, new_views, view_of_camera, frame_ids, point_ids, R, t, g, X, A):
    """Put the refined frames, rig, points and keypoints into ``rec``."""
    for image in rec.images.values():
        k = view_of_camera[image.camera_id]
        n = image.num_points2D()
        if n:
            xy = np.array([image.points2D[i].xy for i in range(n)]) - 0.5
            moved = refined_pixels(views[k], xy, g[k], A[k]) + 0.5
            for i in range(n):
                image.points2D[i].xy = moved[i]
    views = new_views
    V0, C0 = views[0].head_from_view, views[0].centre
    for i, f in enumerate(frame_ids):   # rig_from_world = view0_from_world
        rec.frames[f].rig_from_world = rigid_from_pose(V0.T @ R[i], V0.T @ (t[i] - C0))
    for rig in rec.rigs.values():
        for sensor in list(rig.non_ref_sensors.keys()):
            v = views[view_of_camera[sensor.id]]
            rig.set_sensor_from_rig(sensor, rigid_from_pose(v.head_from_view.T @ V0, v.head_from_view.T @ (C0 - v.centre)))
    for j, pid in enumerate(point_ids):
        rec.points3D[pid].xyz = X[j]


def refined_model(model, views, g):
    """``model`` with each view's refinement g (rotation, centre shift, k0, k1) in its camera's parameters:
    rays turned by exp(g_rot) make the rotation mismatch E_i E_i exp(-g_rot) (rays d = A L^-1(A^T E^T w)),
    the centre deviation moves by the shift, the lens mismatch adds (k0, k1) (first order; the parts left
    out are of order |g| k, below 1e-5 rad). A model without these parameters (a simulator's true head, the
    raw route's factory file) gives None."""
    names = model.intrinsic_names() if hasattr(model, "intrinsic_names") else []
    if not names:
        return None
    params = np.array(model.intrinsics, float)
    for k, v in enumerate(views):
        cam = model.layout.cameras[v.camera].name
        keys = [f"{cam}.{a}" for a in ("rx", "ry", "rz", "x", "y", "z", "k0", "k1")]
        if not all(key in names for key in keys):
            return None
        idx = [names.index(key) for key in keys]
        params[idx[:3]] = (Rotation.from_rotvec(params[idx[:3]]) * Rotation.from_rotvec(-g[k, :3])).as_rotvec()
        params[idx[3:6]] += g[k, 3:6]
        params[idx[6:]] += g[k, 6:]
    return model.copy_with(intrinsics=params)
