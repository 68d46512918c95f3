"""The one registry of camera models: name -> class. Adding a model is one file and one line here."""
from ..errors import UnknownModelError

MODELS = {}


def register(cls):
    MODELS[cls.name] = cls
    return cls


def model_class(name):
    try:
        return MODELS[name]
    except KeyError:
        raise UnknownModelError(f"model: expected one of {', '.join(sorted(MODELS))}, got {name!r}") from None


def model_names():
    return list(MODELS)
