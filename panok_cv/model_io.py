"""Model files: JSON with ``format_version``, ``model``, ``image_size``, parameters by name, the pose,
the structure the model needs, and the control points it was fitted on. Written atomically; the same
model gives byte-identical files."""
import json
from pathlib import Path

import numpy as np

from .errors import ModelFileError, UnknownModelError, InputError
from .io import atomic_write_text, json_text
from .models import model_class, CameraModel

FORMAT_VERSION = 1


def model_to_dict(model):
    d = {"format_version": FORMAT_VERSION, "model": model.name, "image_size": list(model.image_size),
         "parameters": model.parameters, "rvec": model.rvec.tolist(), "tvec": model.tvec.tolist(),
         "structure": model.structure(), "info": model.info}
    if model.control is not None:
        c = model.control
        d["control_points"] = {"id": list(c["ids"]), "X": c["p_world"][:, 0].tolist(), "Y": c["p_world"][:, 1].tolist(),
                               "Z": c["p_world"][:, 2].tolist(), "u": c["q"][:, 0].tolist(), "v": c["q"][:, 1].tolist()}
    return d


def model_from_dict(d, where="model"):
    if not isinstance(d, dict):
        raise ModelFileError(f"{where}: expected a JSON object with format_version and model, got {type(d).__name__}")
    try:
        version = d["format_version"]
        if not isinstance(version, int):
            raise ModelFileError(f"{where}: format_version must be an integer, got {version!r}")
        if version > FORMAT_VERSION:
            raise ModelFileError(f"{where}: format_version {version} is newer than this panok_cv reads "
                                 f"({FORMAT_VERSION}); upgrade panok_cv")
        name = d["model"]
        try:
            cls = model_class(name)
        except UnknownModelError as e:
            raise ModelFileError(f"{where}: {e}") from None
        structure = d.get("structure", {})
        params = d["parameters"]
        if not isinstance(params, dict):
            raise ModelFileError(f"{where}: 'parameters' must be an object of name: value")
        probe = cls.from_structure(d["image_size"], d["rvec"], d["tvec"], None, structure)
        names = probe.intrinsic_names()
        missing = [n for n in names if n not in params]
        if missing:
            raise ModelFileError(f"{where}: parameters {', '.join(missing[:5])} missing for model {name}")
        values = [float(params[n]) for n in names]
        if not np.all(np.isfinite(values)):
            raise ModelFileError(f"{where}: non-finite parameter values")
        model = cls.from_structure(d["image_size"], d["rvec"], d["tvec"], values, structure)
        model.info = d.get("info", {})
        cp = d.get("control_points")
        if cp is not None:
            p = np.column_stack([cp["X"], cp["Y"], cp["Z"]]).astype(float)
            q = np.column_stack([cp["u"], cp["v"]]).astype(float)
            model.control = {"ids": list(cp["id"]), "p_world": p, "q": q}
        return model
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as e:
        what = f"missing field {e}" if isinstance(e, KeyError) else str(e)
        raise ModelFileError(f"{where}: not a valid panok_cv model file ({what})") from None


def save_model(model, path):
    """Write ``model`` to ``path`` as JSON (temporary file + rename)."""
    if not isinstance(model, CameraModel):
        raise InputError(f"save_model: expected a panok_cv camera model, got {type(model).__name__}")
    atomic_write_text(path, json_text(model_to_dict(model)))


def load_model(path):
    """Read a model file written by :func:`save_model`."""
    p = Path(path)
    if not p.exists():
        raise ModelFileError(f"{p}: no such model file")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ModelFileError(f"{p}: is not a UTF-8 JSON model file") from None
    except OSError as e:
        raise ModelFileError(f"{p}: cannot be read ({e.strerror})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{p}: corrupt or truncated model file (JSON error at line {e.lineno}, column {e.colno})") from None
    return model_from_dict(d, str(p))
