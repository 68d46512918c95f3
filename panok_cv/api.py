"""OpenCV-style module-level functions (thin wrappers over the model methods)."""
from .models.base import CameraModel
from .errors import InputError


def projectPoints(objectPoints, rvec, tvec, model, jacobian=True):
    """cv2.projectPoints argument order with a panok_cv model in place of cameraMatrix, distCoeffs."""
    if not isinstance(model, CameraModel):
        raise InputError(f"model: expected a panok_cv camera model, got {type(model).__name__}")
    return model.projectPoints(objectPoints, rvec, tvec, jacobian=jacobian)


def undistortPoints(distorted, model, R=None, P=None, depth=None):
    return model.undistortPoints(distorted, R, P, depth=depth)


def initUndistortRectifyMap(model, R, newCameraMatrix, size, m1type, depth=None):
    return model.initUndistortRectifyMap(R, newCameraMatrix, size, m1type, depth=depth)
