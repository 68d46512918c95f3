"""panok_cv models as mrcal .cameramodel files (LENSMODEL_LONLAT) and back.

mrcal's LONLAT with fx = W/2pi, fy = H/pi, cx = W/2 - 1/2, cy = H/2 - 1/2 is panok_cv's equirect
projection (same pixel origin, same camera frame); extrinsics are rt_fromref = (rvec, tvec), the pose.
A non-central model has no exact central equivalent: its export is the best central approximation (a
LONLAT pose and intrinsics fitted to the model's own projections of its control points) and the file's
note says so and how far it is from the model.
"""
import io

import numpy as np

from panok_cv.errors import InputError, ModelFileError
from panok_cv.geometry import wrapped_pixel_error
from panok_cv.io import atomic_write_text
from panok_cv.models.equirect import EquirectModel


def _mrcal():
    try:
        import mrcal
    except ImportError:
        raise InputError("mrcal is not installed: run scripts/setup.sh (it installs mrcal with --no-deps)") from None
    return mrcal


def lonlat_intrinsics(image_size):
    w, h = image_size
    return np.array([w / (2 * np.pi), h / np.pi, w / 2 - 0.5, h / 2 - 0.5])


def _central_approximation(model):
    """(rvec, tvec, RMS px): the equirect pose that best reproduces a non-central model's projections of
    its reference points (its control points; a model from a factory file: points at 1-30 m all round)."""
    p = model.reference_points()
    q_model = model.project_world(p)
    ok = np.all(np.isfinite(q_model), axis=1)
    fit = EquirectModel.fit(p[ok], q_model[ok], model.image_size, covariance=False)
    err = wrapped_pixel_error(fit.model.project_world(p[ok]), q_model[ok], model.image_size[0])
    return fit.model.rvec, fit.model.tvec, float(np.sqrt(np.mean(err ** 2)))


def to_cameramodel(model):
    """A mrcal.cameramodel of ``model`` (LENSMODEL_LONLAT) and the note written with it."""
    mrcal = _mrcal()
    if model.name == "equirect":
        rvec, tvec, note = model.rvec, model.tvec, "panok_cv equirect model: exact (LENSMODEL_LONLAT)"
    else:
        rvec, tvec, rms = _central_approximation(model)
        note = (f"panok_cv {model.name} model is {'non-central' if not model.central else 'not equirectangular'}: "
                f"this is its best central approximation (LONLAT pose fitted to the model's projections of "
                f"{'its control points' if model.control is not None else 'points at 1-30 m all round'}), "
                f"{rms:.3f} px RMS from the model there")
    cm = mrcal.cameramodel(intrinsics=("LENSMODEL_LONLAT", lonlat_intrinsics(model.image_size)),
                           imagersize=np.array(model.image_size, dtype=np.int32),
                           rt_cam_ref=np.concatenate([rvec, tvec]).astype(float))
    return cm, note


def write_cameramodel(model, path):
    cm, note = to_cameramodel(model)
    buf = io.StringIO()
    cm.write(buf, note=note)
    atomic_write_text(path, buf.getvalue())
    return note


def from_cameramodel(path_or_model):
    """An ``equirect`` panok model from a LENSMODEL_LONLAT .cameramodel (its intrinsics must be the
    full-sphere ones, fx = W/2pi, fy = H/pi, cx = W/2 - 1/2, cy = H/2 - 1/2)."""
    mrcal = _mrcal()
    try:
        cm = path_or_model if isinstance(path_or_model, mrcal.cameramodel) else mrcal.cameramodel(str(path_or_model))
    except Exception as e:  # mrcal raises bare Exceptions for unreadable files
        raise ModelFileError(f"{path_or_model}: not a readable .cameramodel ({e})") from None
    lensmodel, intr = cm.intrinsics()
    if lensmodel != "LENSMODEL_LONLAT":
        raise InputError(f"{path_or_model}: expected LENSMODEL_LONLAT, got {lensmodel}")
    size = tuple(int(v) for v in cm.imagersize())
    if not np.allclose(intr, lonlat_intrinsics(size), rtol=1e-9, atol=1e-9):
        raise InputError(f"{path_or_model}: LONLAT intrinsics {np.round(intr, 6).tolist()} are not the full-sphere "
                         f"panorama's {np.round(lonlat_intrinsics(size), 6).tolist()} for {size[0]}x{size[1]}")
    rt = cm.rt_cam_ref() if hasattr(cm, "rt_cam_ref") else cm.extrinsics_rt_fromref()
    return EquirectModel(size, rt[:3], rt[3:])
