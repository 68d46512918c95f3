"""The equirectangular panorama's two formulas for the kernels, per point (docs/conventions.md, "The
equirectangular panorama"; geometry.pano's pano_from_head and sphere_from_pano for arrays): the pixel of
a direction (or its column and row apart, for kernels that compute them in stages of their own) and the
unit direction of a pixel of a W x H panorama (and the longitude and latitude it is made from)."""
import math

import numpy as np

from .elementary import atan2, sincos
from .jit import kernel


@kernel(inline="always")
def pixel_u(s0, s2, W):
    """The column u of the direction s (its longitude; any length)."""
    return W * (atan2(s0, s2) / (2.0 * math.pi) + 0.5) - 0.5


@kernel(inline="always")
def pixel_v(s0, s1, s2, H):
    """The row v of the direction s (its latitude; any length)."""
    return H * (atan2(s1, math.sqrt(s0 * s0 + s2 * s2)) / math.pi + 0.5) - 0.5


@kernel(inline="always")
def pixel(s0, s1, s2, W, H):
    """The pixel (u, v) of the direction s (any length)."""
    return pixel_u(s0, s2, W), pixel_v(s0, s1, s2, H)


@kernel(inline="always")
def lonlat(u, v, W, H):
    """The longitude and latitude of the pixel (u, v) (beyond the panorama's rows, latitudes past a pole)."""
    return ((u + 0.5) / W - 0.5) * (2.0 * math.pi), ((v + 0.5) / H - 0.5) * math.pi


@kernel(inline="always")
def direction(u, v, W, H):
    """The unit direction of the pixel (u, v); NaN where u or v is not finite or beyond sincos's range."""
    lon, lat = lonlat(u, v, W, H)
    s_lon, c_lon = sincos(lon)
    s_lat, c_lat = sincos(lat)
    return c_lat * s_lon, s_lat if s_lon == s_lon else np.nan, c_lat * c_lon
