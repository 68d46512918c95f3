"""Export panok_cv calibrations to COLMAP through pycolmap (see panok_adapters.colmap.export)."""
from .export import colmap_from_panok_pixels, panok_from_colmap_pixels, to_reconstruction, from_reconstruction, \
    write_reconstruction, rig_reconstruction, fisheye_camera_for

__all__ = ["colmap_from_panok_pixels", "panok_from_colmap_pixels", "to_reconstruction", "from_reconstruction",
           "write_reconstruction", "rig_reconstruction", "fisheye_camera_for"]
