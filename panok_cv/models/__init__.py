"""Camera models and their registry. Each module registers one model; registry.BUILTIN names them."""
from .registry import MODELS, register, model_class, model_names, builtin_names


def __getattr__(name):
    if name == "CameraModel":
        from .base import CameraModel
        return CameraModel
    raise AttributeError(f"module 'panok_cv.models' has no attribute {name!r}")


__all__ = ["MODELS", "register", "model_class", "model_names", "builtin_names", "CameraModel"]
