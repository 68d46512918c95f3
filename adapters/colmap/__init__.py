"""COLMAP through pycolmap: exports of panok_cv calibrations (export.py) and calibrated panorama
sequences into reconstructions (sfm.py: ``reconstruct(model, panoramas, output, ...)``, the ``panok sfm`` command)."""
from .export import colmap_from_panok_pixels, panok_from_colmap_pixels, to_reconstruction, from_reconstruction, \
    write_reconstruction, rig_reconstruction, fisheye_camera_for
from .sfm import reconstruct, SfmResult, ReconstructionError

__all__ = ["colmap_from_panok_pixels", "panok_from_colmap_pixels", "to_reconstruction", "from_reconstruction",
           "write_reconstruction", "rig_reconstruction", "fisheye_camera_for", "reconstruct", "SfmResult", "ReconstructionError"]
