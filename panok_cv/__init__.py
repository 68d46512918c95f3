"""panok_cv: calibration of 360-degree multi-camera panoramic cameras.

Conventions (frames, pixel origin, names) are in docs/conventions.md. The names below are imported on
first use (PEP 562), so that ``import panok_cv`` and ``panok --help`` stay fast.
"""
import importlib

__version__ = "0.1.0"

from .errors import (PanokError, InputError, ShapeError, FileFormatError, ModelFileError,  # noqa: E402
                     DegenerateGeometryError, UnknownModelError, CalibrationError, PanokWarning)

_NAMES = {  # public name -> the submodule that defines it
    "MODELS": "models", "model_class": "models", "model_names": "models", "CameraModel": "models",
    "load_model": "model_io", "save_model": "model_io", "FORMAT_VERSION": "model_io",
    "calibrate": "calibration", "projectPoints": "api", "undistortPoints": "api",
    "initUndistortRectifyMap": "api", "projection_uncertainty": "uncertainty",
    "read_ladybug_calibration": "factory", "import_head": "factory", "stitch": "stitch",
}
_SUBMODULES = ("datasets", "geometry", "photogrammetry", "heads", "io", "remap", "models", "factory", "views",
               "poses", "kernels")
__all__ = ["__version__", "PanokError", "InputError", "ShapeError", "FileFormatError", "ModelFileError",
           "DegenerateGeometryError", "UnknownModelError", "CalibrationError", "PanokWarning",
           *_NAMES, *_SUBMODULES]


def __getattr__(name):
    if name in _NAMES:
        module = importlib.import_module(f".{_NAMES[name]}", __name__)
        if name == "MODELS":
            module.model_names()          # the registry fills as the model modules load
        value = getattr(module, name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'panok_cv' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
