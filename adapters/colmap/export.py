"""Calibrated panoramas and the Ladybug rig as COLMAP reconstructions, through pycolmap.

COLMAP's data model (3.12+): cameras, rigs (sensors with sensor_from_rig), frames (rig_from_world),
images (one per sensor and frame) and points3D with tracks. Pixels: COLMAP puts the centre of the
top-left pixel at (0.5, 0.5), panok_cv at (0, 0): :func:`colmap_from_panok_pixels` is the one converter.
"""
import json
from pathlib import Path

import numpy as np
import pycolmap
import scipy.optimize

from panok_cv.errors import InputError, FileFormatError
from panok_cv.io import atomic_write_text
from panok_cv.models.equirect import EquirectModel
from panok_cv.geometry import rotation, wrapped_pixel_error

CAMERA = pycolmap.SensorType.CAMERA


def colmap_from_panok_pixels(q):
    """(..., 2) panok_cv / OpenCV pixels -> COLMAP pixels: + 0.5 (docs/conventions.md)."""
    return np.asarray(q, dtype=np.float64) + 0.5


def panok_from_colmap_pixels(q):
    """Inverse of :func:`colmap_from_panok_pixels`."""
    return np.asarray(q, dtype=np.float64) - 0.5


def rigid_from_pose(R, t):
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R, dtype=np.float64)), np.asarray(t, dtype=np.float64))


def pose_from_rigid(rigid):
    m = rigid.matrix()
    return m[:, :3], m[:, 3]


def _sensor(camera_id):
    return pycolmap.sensor_t(type=CAMERA, id=camera_id)


def _control(model):
    """The model's control points, or none (a model from a factory file): its export has no 3-D points."""
    if model.control is None:
        return {"ids": [], "p_world": np.zeros((0, 3)), "q": np.zeros((0, 2))}
    return model.control


def _add_points(rec, p_world, observations):
    """observations: list over points of [(image_id, point2D_idx), ...]."""
    for x, obs in zip(p_world, observations):
        if not obs:
            continue
        track = pycolmap.Track()
        for image_id, idx in obs:
            track.add_element(image_id, idx)
        rec.add_point3D(np.asarray(x, dtype=np.float64), track, np.zeros(3, np.uint8))


def to_reconstruction(model, image_name="panorama.jpg"):
    """The calibrated panorama as a COLMAP reconstruction: an EQUIRECTANGULAR camera, a one-sensor rig, a
    frame with cam_from_world = the model's pose (for ``dlt`` its DLT-derived EOP; for a non-central model
    its central approximation), one image whose 2-D points are the observed control pixels, and the
    control points as points3D."""
    ctrl = _control(model)
    w, h = model.image_size
    rec = pycolmap.Reconstruction()
    rec.add_camera(pycolmap.Camera(model="EQUIRECTANGULAR", width=w, height=h, params=[w, h], camera_id=1))
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(_sensor(1))
    rec.add_rig(rig)
    R = rotation.rotation_and_jacobian(model.rvec)[0]
    frame = pycolmap.Frame(frame_id=1, rig_id=1)
    frame.rig_from_world = rigid_from_pose(R, model.tvec)
    frame.add_data_id(pycolmap.data_t(sensor_id=_sensor(1), id=1))
    rec.add_frame(frame)
    image = pycolmap.Image(name=image_name, keypoints=colmap_from_panok_pixels(ctrl["q"]), camera_id=1, image_id=1)
    image.frame_id = 1
    rec.add_image(image)
    rec.register_frame(1)
    _add_points(rec, ctrl["p_world"], [[(1, i)] for i in range(len(ctrl["q"]))])
    rec.update_point_3d_errors()   # each point's reprojection error through the EQUIRECTANGULAR camera
    return rec


def central_approximation_note(model):
    """What the panorama-level EQUIRECTANGULAR camera costs for this model: None for equirect (exact),
    else its RMS from the control points against the model's own, and where the exact export is."""
    if model.name == "equirect":
        return None
    w = model.image_size[0]
    central = EquirectModel(model.image_size, model.rvec, model.tvec)
    where = ("DIR/rig/ holds the six real cameras as a COLMAP rig (rig_config.json)" if model.name == "ladybug-rig"
             else "no COLMAP camera model holds it exactly")
    if model.control is None:   # from a factory file: against the model's own projections all round
        p = model.reference_points()
        q = model.project_world(p)
        rms = float(np.sqrt(np.nanmean(wrapped_pixel_error(central.project_world(p), q, w) ** 2)))
        return (f"the panorama's EQUIRECTANGULAR camera is a central approximation of the {model.name} model: "
                f"{rms:.2f} px RMS from the model's own projections of points at 1-30 m all round; {where}")
    ctrl = model.control
    rms = lambda m: float(np.sqrt(np.nanmean(wrapped_pixel_error(m.project_world(ctrl["p_world"]), ctrl["q"], w) ** 2)))
    return (f"the panorama's EQUIRECTANGULAR camera is a central approximation of the {model.name} model: "
            f"{rms(central):.2f} px RMS from the control points (the model itself: {rms(model):.2f} px); {where}")


def from_reconstruction(rec, image_id=None):
    """An ``equirect`` panok model from a COLMAP reconstruction's EQUIRECTANGULAR image (the reverse of
    :func:`to_reconstruction` for the central case), with its observed points as control points."""
    ids = [i for i in rec.images if rec.images[i].camera.model == pycolmap.CameraModelId.EQUIRECTANGULAR]
    if image_id is None:
        if not ids:
            raise InputError("COLMAP reconstruction: no image of an EQUIRECTANGULAR camera")
        image_id = ids[0]
    img = rec.images[image_id]
    cam = img.camera
    R, t = pose_from_rigid(img.cam_from_world())
    import cv2
    model = EquirectModel((cam.width, cam.height), cv2.Rodrigues(R)[0].ravel(), t)
    ids_, p, q = [], [], []
    for k, pt in enumerate(img.points2D):
        if pt.has_point3D():
            ids_.append(f"P{pt.point3D_id}")
            p.append(rec.points3D[pt.point3D_id].xyz)
            q.append(panok_from_colmap_pixels(pt.xy))
    if ids_:
        model.control = {"ids": ids_, "p_world": np.array(p), "q": np.array(q)}
    return model


# ---- the rig -----------------------------------------------------------------------------------------
def _fisheye_project(params, d_cam):
    """COLMAP / OpenCV OPENCV_FISHEYE (fx, fy, cx, cy, k1..k4) of camera-frame directions (N, 3)."""
    fx, fy, cx, cy, k1, k2, k3, k4 = params
    r = np.hypot(d_cam[:, 0], d_cam[:, 1])
    theta = np.arctan2(r, d_cam[:, 2])
    t2 = theta * theta
    td = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    s = np.where(r > 0, td / np.where(r > 0, r, 1.0), 1.0)
    return np.column_stack([fx * s * d_cam[:, 0] + cx, fy * s * d_cam[:, 1] + cy])


def fisheye_camera_for(model, i, max_theta=np.deg2rad(70.0), n=40):
    """The OPENCV_FISHEYE camera that best reproduces camera i's raw pixels, and its max error (px)."""
    R, c = model.head_from_sensor(i)
    spec = model.layout.cameras[i]
    th, ps = np.meshgrid(np.linspace(0.0, max_theta, n), np.linspace(-np.pi, np.pi, n, endpoint=False))
    d_cam = np.column_stack([np.sin(th.ravel()) * np.cos(ps.ravel()), np.sin(th.ravel()) * np.sin(ps.ravel()),
                             np.cos(th.ravel())])
    raw = model.raw_from_head(c + 3.0 * d_cam @ R.T, i)
    x0 = [spec.focal_px, spec.focal_px, *spec.principal_point, 0, 0, 0, 0]
    sol = scipy.optimize.least_squares(lambda x: (_fisheye_project(x, d_cam) - raw).ravel(), x0, method="lm")
    err = np.hypot(*(_fisheye_project(sol.x, d_cam) - raw).T)
    w, h = spec.sensor_size
    return pycolmap.Camera(model="OPENCV_FISHEYE", width=int(w), height=int(h), params=list(sol.x),
                           camera_id=i + 1), float(err.max())


def rig_reconstruction(model, frame_name="frame0000"):
    """The ``ladybug-rig`` model as a COLMAP rig: one OPENCV_FISHEYE camera per Ladybug camera (sensor_from_rig
    from the calibrated offsets and rotations; the rig frame is the head frame), one frame at the calibrated
    pose, one image per camera whose 2-D points are the control points as that camera sees them.
    Returns (reconstruction, rig_config (list for rig_config.json), info)."""
    if model.name != "ladybug-rig":
        raise InputError(f"rig export: needs a ladybug-rig model, got {model.name}")
    ctrl = _control(model)
    rec = pycolmap.Reconstruction()
    rig = pycolmap.Rig(rig_id=1)
    cams, cam_from_rig, errors = [], [], []
    for i in range(len(model.layout.cameras)):
        cam, err = fisheye_camera_for(model, i)
        rec.add_camera(cam)
        R, c = model.head_from_sensor(i)
        cfr = rigid_from_pose(R.T, -R.T @ c)  # cam_from_rig: p_cam = R^T (p_head - c)
        cams.append(cam)
        cam_from_rig.append(cfr)
        errors.append(err)
    # COLMAP's reference sensor has the identity sensor_from_rig: the rig frame is camera 0's frame
    ref = cam_from_rig[0]
    rig.add_ref_sensor(_sensor(1))
    for i in range(1, len(cams)):
        rig.add_sensor(_sensor(i + 1), cam_from_rig[i] * ref.inverse())
    rec.add_rig(rig)
    Rw = rotation.rotation_and_jacobian(model.rvec)[0]
    frame = pycolmap.Frame(frame_id=1, rig_id=1)
    frame.rig_from_world = ref * rigid_from_pose(Rw, model.tvec)
    p_head = model.head_from_world(ctrl["p_world"])
    owner = model._owners_for(p_head)
    observations = [[] for _ in range(len(p_head))]
    config_cams = []
    for i in range(len(cams)):
        frame.add_data_id(pycolmap.data_t(sensor_id=_sensor(i + 1), id=i + 1))
    rec.add_frame(frame)
    for i, cam in enumerate(cams):
        mine = np.flatnonzero(owner == i)
        R, c = model.head_from_sensor(i)
        xy = cam.img_from_cam((p_head[mine] - c) @ R)
        image = pycolmap.Image(name=f"cam{i}/{frame_name}.jpg", keypoints=xy, camera_id=i + 1, image_id=i + 1)
        image.frame_id = 1
        rec.add_image(image)
        for k, j in enumerate(mine):
            observations[j].append((i + 1, k))
        entry = {"image_prefix": f"cam{i}/"}
        if i == 0:
            entry["ref_sensor"] = True
        else:
            srf = cam_from_rig[i] * ref.inverse()
            qx, qy, qz, qw = srf.rotation.quat
            entry["cam_from_rig_rotation"] = [float(qw), float(qx), float(qy), float(qz)]
            entry["cam_from_rig_translation"] = [float(v) for v in srf.translation]
        entry["camera_model_name"] = "OPENCV_FISHEYE"
        entry["camera_params"] = [float(v) for v in cam.params]
        config_cams.append(entry)
    rec.register_frame(1)
    _add_points(rec, ctrl["p_world"], observations)
    rec.update_point_3d_errors()
    info = {"fisheye_fit_max_px": errors, "note": "OPENCV_FISHEYE fitted to each camera's raw pixels as the "
            "rig model predicts them (nominal lens from the layout, fitted mismatch) over 0-70 deg off axis"}
    return rec, [{"cameras": config_cams}], info


def write_reconstruction(model, folder, text=False):
    """Write ``model`` as a COLMAP reconstruction into ``folder`` (binary, or text with text=True); for a
    ladybug-rig model also ``folder/rig/`` (the six-camera rig) and ``folder/rig_config.json``.
    Returns (written paths, notes): what the export approximates, for the user to read."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileFormatError(f"{folder}: cannot create the output folder ({e.strerror})") from None
    rec = to_reconstruction(model)
    (rec.write_text if text else rec.write_binary)(str(folder))
    written = [str(folder)]
    if model.name == "ladybug-rig":
        rig_rec, config, info = rig_reconstruction(model)
        (folder / "rig").mkdir(exist_ok=True)
        (rig_rec.write_text if text else rig_rec.write_binary)(str(folder / "rig"))
        atomic_write_text(folder / "rig_config.json", json.dumps(config, indent=1) + "\n")
        atomic_write_text(folder / "rig" / "export_info.json", json.dumps(info, indent=1) + "\n")
        written += [str(folder / "rig"), str(folder / "rig_config.json")]
    note = central_approximation_note(model)
    return written, [note] if note else []
