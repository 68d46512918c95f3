"""Elliptic (prolate spheroidal) coordinates of head-frame points (paper eqs. 1-3; docs/method.md step 2).

The focal axis is the head's zenith axis. In the head frame (y down) zenith is -y, so points are first
expressed in the zenith frame (x_e, y_e, z_e) = (x, z, -y) (right-handed, z_e up), and then, with the
foci at z_e = -f and z_e = +f (f the focal half-distance; f = R/2 in the paper's setting):

    r1 = |p - (0,0,-f)|,  r2 = |p - (0,0,+f)|,
    mu = (r1 + r2) / (2 f) >= 1,   nu = (r1 - r2) / (2 f) in [-1, 1],   phi = atan2(y_e, x_e)
    x_e = f sqrt((mu^2 - 1)(1 - nu^2)) cos phi,  y_e = ... sin phi,  z_e = f mu nu

nu > 0 above the head's equator (towards the zenith). phi = 0 on the focal axis, where it is undefined.
The paper prints Z = -(1/2) R mu nu and mu = (r1 + r2)/2; this normalised form is the one whose round
trip holds (docs/method.md). Near the focal axis nu -> +-1 carries the distance from the axis only to
sqrt(eps): see docs/conventions.md.
"""
import numpy as np


def zenith_frame_from_head(p_head):
    """(..., 3) head frame (x right, y down, z forward) -> zenith frame (x, z, -y)."""
    p = np.asarray(p_head, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def head_from_zenith_frame(p_zen):
    """Inverse of :func:`zenith_frame_from_head`."""
    p = np.asarray(p_zen, dtype=np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def elliptic_from_sphere(p_head, focal_half_distance):
    """(..., 3) head-frame points -> (..., 3) [mu, nu, phi] (eqs. 2-3, normalised).

    mu^2 - 1 and nu^2 are computed from the forms of the quadratics' roots that do not cancel, so that
    mu near 1 and nu near 0 keep full precision.
    """
    f = float(focal_half_distance)
    pz = zenith_frame_from_head(p_head)
    x, y, z = pz[..., 0], pz[..., 1], pz[..., 2]
    rho2 = x * x + y * y
    r2 = rho2 + z * z
    a = r2 - f * f
    disc = np.sqrt(a * a + 4.0 * f * f * rho2)  # = sqrt((r^2 + f^2)^2 - 4 f^2 z^2)
    # mu^2 - 1 and 1 - nu^2 are the roots of f^2 s^2 -/+ (r^2 - f^2) s - rho^2 = 0; nu^2 that of
    # f^2 t^2 - (r^2 + f^2) t + z^2 = 0: each from the form without cancellation
    with np.errstate(divide="ignore", invalid="ignore"):
        big = (np.abs(a) + disc) / (2.0 * f * f)
        small = np.where(big > 0, rho2 / (f * f * big), 0.0)
        nu2 = np.where(z != 0, 2.0 * z * z / (r2 + f * f + disc), 0.0)
    s_mu = np.where(a >= 0, big, small)
    mu = np.sqrt(1.0 + s_mu)
    nu = np.copysign(np.sqrt(np.clip(nu2, 0.0, 1.0)), z)
    phi = np.arctan2(y, x)
    return np.stack([mu, nu, phi], axis=-1)


def sphere_from_elliptic(mu_nu_phi, focal_half_distance):
    """(..., 3) [mu, nu, phi] -> (..., 3) head-frame points (eq. 1, normalised)."""
    f = float(focal_half_distance)
    e = np.asarray(mu_nu_phi, dtype=np.float64)
    mu, nu, phi = e[..., 0], e[..., 1], e[..., 2]
    rho = f * np.sqrt(np.clip((mu * mu - 1.0) * (1.0 - nu * nu), 0.0, None))
    pz = np.stack([rho * np.cos(phi), rho * np.sin(phi), f * mu * nu], axis=-1)
    return head_from_zenith_frame(pz)
