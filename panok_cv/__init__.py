"""panok_cv: calibration of 360-degree multi-camera panoramic cameras.

Conventions (frames, pixel origin, names) are in docs/conventions.md.
"""
__version__ = "0.1.0"

from .errors import (PanokError, InputError, ShapeError, FileFormatError, ModelFileError,
                     DegenerateGeometryError, UnknownModelError, CalibrationError, PanokWarning)
from .models import MODELS, model_class, model_names, CameraModel
from .model_io import load_model, save_model, FORMAT_VERSION
from .calibrate import calibrate
from .api import projectPoints, undistortPoints, initUndistortRectifyMap
from .uncertainty import projection_uncertainty
from . import datasets, geometry, photogrammetry, heads, io
from .factory import read_ladybug_calibration
from . import remap
