"""Panorama pixel <-> longitude/latitude <-> sphere (paper sec. 2; docs/conventions.md).

A W x H equirectangular panorama (W = 2 H) covers longitude [-pi, pi) and latitude [-pi/2, pi/2]:

    u = W (lon / (2 pi) + 1/2) - 1/2,    v = H (lat / pi + 1/2) - 1/2,
    lon = atan2(x, z),  lat = atan2(y, hypot(x, z))          (head frame: x right, y down, z forward)

The seam is at lon = +-pi (u = -1/2 = W - 1/2, behind the head). At the poles (x = z = 0) longitude is
undefined; the canonical value returned there is lon = 0.
"""
import numpy as np

TWO_PI = 2.0 * np.pi


def sphere_radius_px(width):
    """Radius R of the panorama's sphere in pixels: image length a = 2 pi R (paper sec. 2)."""
    return width / TWO_PI


def lonlat_from_pano(q_pano, image_size):
    """(..., 2) pixels -> (..., 2) [lon, lat] radians. Inverse of :func:`pano_from_lonlat`."""
    w, h = image_size
    q = np.asarray(q_pano, dtype=np.float64)
    lon = ((q[..., 0] + 0.5) / w - 0.5) * TWO_PI
    lat = ((q[..., 1] + 0.5) / h - 0.5) * np.pi
    return np.stack([lon, lat], axis=-1)


def pano_from_lonlat(lonlat, image_size):
    """(..., 2) [lon, lat] -> (..., 2) pixels: u = W (lon/2pi + 1/2) - 1/2, v = H (lat/pi + 1/2) - 1/2."""
    w, h = image_size
    ll = np.asarray(lonlat, dtype=np.float64)
    u = w * (ll[..., 0] / TWO_PI + 0.5) - 0.5
    v = h * (ll[..., 1] / np.pi + 0.5) - 0.5
    return np.stack([u, v], axis=-1)


def sphere_from_lonlat(lonlat, radius=1.0):
    """(..., 2) [lon, lat] -> (..., 3) point on the sphere of ``radius`` in the head frame."""
    ll = np.asarray(lonlat, dtype=np.float64)
    lon, lat = ll[..., 0], ll[..., 1]
    c = np.cos(lat)
    return radius * np.stack([c * np.sin(lon), np.sin(lat), c * np.cos(lon)], axis=-1)


def lonlat_from_sphere(p_head):
    """(..., 3) head-frame points (any nonzero length) -> (..., 2) [lon, lat]. lon = 0 at the poles."""
    p = np.asarray(p_head, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho = np.hypot(x, z)
    return np.stack([np.arctan2(x, z), np.arctan2(y, rho)], axis=-1)


def sphere_from_pano(q_pano, image_size, radius=None):
    """(..., 2) pixels -> (..., 3) points on the sphere; default radius R = W / (2 pi) pixels (paper sec. 2)."""
    r = sphere_radius_px(image_size[0]) if radius is None else radius
    return sphere_from_lonlat(lonlat_from_pano(q_pano, image_size), r)


def pano_from_sphere(p_head, image_size):
    """(..., 3) head-frame points -> (..., 2) pixels. NaN for the zero vector."""
    p = np.asarray(p_head, dtype=np.float64)
    q = pano_from_lonlat(lonlat_from_sphere(p), image_size)
    zero = ~np.any(p != 0, axis=-1)
    if np.any(zero):
        q = np.where(zero[..., None], np.nan, q)
    return q


def pano_from_head(p_head, image_size, jacobian=False):
    """Equirectangular projection of head-frame points, with d(u,v)/d(x,y,z) if ``jacobian``.

    Returns q (..., 2) and, if asked, J (..., 2, 3):
        du/dx = W/(2pi) z/rho^2,  du/dz = -W/(2pi) x/rho^2,  dv/dy = H/pi rho/r^2,
        dv/dx = -H/pi x y/(rho r^2),  dv/dz = -H/pi z y/(rho r^2)      (rho = hypot(x, z), r = |p|)
    On the polar axis (rho = 0) the jacobian is NaN.
    """
    p = np.asarray(p_head, dtype=np.float64)
    q = pano_from_sphere(p, image_size)
    if not jacobian:
        return q
    w, h = image_size
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho2 = x * x + z * z
    r2 = rho2 + y * y
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.sqrt(rho2)
        ku = w / TWO_PI / rho2
        kv = h / np.pi / (rho * r2)
        J = np.zeros(p.shape[:-1] + (2, 3))
        J[..., 0, 0] = ku * z
        J[..., 0, 2] = -ku * x
        J[..., 1, 0] = -kv * x * y
        J[..., 1, 1] = kv * rho2
        J[..., 1, 2] = -kv * z * y
    J[rho2 == 0] = np.nan
    return q, J


def wrap_du(du, width):
    """Wrap a u difference into [-W/2, W/2): the seam is no error."""
    return (np.asarray(du) + width / 2.0) % width - width / 2.0


def sphere_pixel_error(q_a, q_b, image_size):
    """Distance (...,) between panorama pixels (..., 2) on the panorama's sphere, in pixels at the
    equator: du wrapped across the seam and scaled by cos(latitude of q_b) (a u pixel near a pole spans
    that much less of the scene), dv as it is."""
    w, h = image_size
    d = np.asarray(q_a, dtype=np.float64) - np.asarray(q_b, dtype=np.float64)
    lat = ((np.asarray(q_b, dtype=np.float64)[..., 1] + 0.5) / h - 0.5) * np.pi
    return np.hypot(wrap_du(d[..., 0], w) * np.cos(lat), d[..., 1])


def wrapped_pixel_error(q_a, q_b, width):
    """Euclidean pixel distance (...,) between two (..., 2) pixel arrays, du wrapped across the seam."""
    d = np.asarray(q_a, dtype=np.float64) - np.asarray(q_b, dtype=np.float64)
    du = wrap_du(d[..., 0], width)
    return np.hypot(du, d[..., 1])
