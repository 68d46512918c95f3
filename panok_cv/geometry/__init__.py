"""Pure NumPy geometry of panoramas: pixels, longitude/latitude, spheres, elliptic coordinates, rotations.

Every function is vectorised over leading dimensions (..., k) and works in float64. Frames, axes and the
pixel origin are defined once in docs/conventions.md.
"""
from .pano import (
    sphere_radius_px, lonlat_from_pano, pano_from_lonlat, sphere_from_lonlat, lonlat_from_sphere,
    sphere_from_pano, pano_from_sphere, pano_from_head, wrap_du, wrapped_pixel_error, sphere_pixel_error,
)
from .elliptic import elliptic_from_sphere, sphere_from_elliptic, zenith_frame_from_head, head_from_zenith_frame
from .image_coords import photo_from_pano, pano_from_photo, cylinder_from_pano, PIXEL_SIZE_MM
from .rotation import rotation_and_jacobian, rotate, chain_pose
from .rays import point_on_ray_at_distance

__all__ = [n for n in dir() if not n.startswith("_")]
