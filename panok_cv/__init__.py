"""panok_cv: calibration of 360-degree multi-camera panoramic cameras.

Conventions (frames, pixel origin, names) are in docs/conventions.md.
"""
__version__ = "0.1.0"

from .errors import (PanokError, InputError, ShapeError, FileFormatError, ModelFileError,
                     DegenerateGeometryError, UnknownModelError, CalibrationError, PanokWarning)
