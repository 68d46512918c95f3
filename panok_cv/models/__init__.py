"""Camera models and their registry. Each module registers one model."""
from .registry import MODELS, register, model_class, model_names
from .base import CameraModel
from . import equirect, dlt, kmeans_grid, ladybug_rig  # noqa: F401  (registration)

__all__ = ["MODELS", "register", "model_class", "model_names", "CameraModel"]
