"""A head's stitched panoramas as a calibrated model from its factory file alone (``panok head import``).

An exact stitcher of the file (docs/formats.md, "Stitching raw images") shows a room point p seen by
camera k at raw pixel uv where camera k's ray of uv meets the stitching sphere: the ray from the camera's
real centre c_k through p, whatever the lens (the lens only decides which raw pixel that is, and so
whether the camera sees p at all). That is ``ladybug-rig`` with the file's real poses as its layout,
every camera's fitted mismatch zero, the stitch origins at the real centres (head scale 1) and the
file's sphere: what the model needs of the real lenses is where each camera's sensor ends, which the
layout's lens (the equidistant fit to the file's splines, within 3 px over the sensor) carries. So no
new model: the import is that rig model, pose identity (room frame = head frame).
"""
import numpy as np

from ..errors import InputError
from ..heads import from_ladybug_conf


def import_head(path, image_size=(2048, 1024), sphere_radius=None):
    """The ``ladybug-rig`` model of the stitched panoramas (image_size (w, h)) of the head whose factory
    file is ``path``: its cameras' real poses and lenses' extent, the stitching sphere of the file (or
    sphere_radius m; inf: at infinity), pose identity."""
    from ..models.ladybug_rig import LadybugRigModel, INV_RADIUS
    layout = from_ladybug_conf(path)
    model = LadybugRigModel(tuple(int(v) for v in image_size), layout=layout)
    if sphere_radius is not None:
        r = float(sphere_radius)
        if not r > 0:
            raise InputError(f"sphere radius: expected a positive radius in metres (inf for infinity), got {r}")
        params = model.intrinsics.copy()
        params[INV_RADIUS] = 0.0 if np.isinf(r) else 1.0 / r
        model = model.copy_with(intrinsics=params)
    model.info["source"] = f"panok head import {path}"
    return model
