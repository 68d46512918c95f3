"""The one registry of camera models: name -> class. Adding a model is one file and one line in
BUILTIN. The model modules are imported on first use, so that naming them (``panok --help``) is cheap."""
import importlib

from ..errors import UnknownModelError

BUILTIN = {"equirect": "equirect", "dlt": "dlt", "kmeans-grid": "kmeans_grid", "ladybug-rig": "ladybug_rig"}
MODELS = {}


def register(cls):
    MODELS[cls.name] = cls
    return cls


def _load_builtin():
    for module in BUILTIN.values():
        importlib.import_module(f"panok_cv.models.{module}")


def model_class(name):
    if name not in MODELS:
        _load_builtin()
    try:
        return MODELS[name]
    except KeyError:
        raise UnknownModelError(f"model: expected one of {', '.join(sorted(MODELS))}, got {name!r}") from None


def model_names():
    """The registered models' names, the built-in ones first in BUILTIN's order."""
    _load_builtin()
    return [n for n in BUILTIN if n in MODELS] + [n for n in MODELS if n not in BUILTIN]


def builtin_names():
    """The built-in models' names, without importing them."""
    return list(BUILTIN)
