"""atan2 for large arrays in a few ns per element, to about 1e-7 rad (numpy's costs ~25 ns here).

cv2.phase gives the angle to about 2e-4 rad; one step against cv2.polarToCart's cosine and sine of it,
theta = theta0 + atan(t) ~ theta0 + t, t = (y c - x s) / (x c + y s) (t^3 / 3 < 3e-12), brings it to the
accuracy of those (about 7e-8). Both run in float32 (theta0 is whatever float32 angle cv2.phase gives:
the step is exact for any theta0 whose cosine and sine it uses); the step itself in float64. Used by
tabulated projections, never by fits or exact paths.
"""
import cv2
import numpy as np

FAST_ATAN2_ERROR_RAD = 2e-7  # bound of the error, tested


def fast_atan2(y, x, r=None):
    """Angle of (x, y) in [0, 2 pi) (up to the error, so possibly just outside) for 1-D float64 arrays;
    NaN at the origin, where the angle is undefined (np.arctan2 says 0). r: hypot(x, y), if known: it
    stands for the step's denominator x c + y s = r cos(theta - theta0), off by (2e-4)^2 / 2 of itself."""
    y = np.asarray(y, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    theta0 = cv2.phase(x.astype(np.float32), y.astype(np.float32))
    c, s = cv2.polarToCart(None, theta0)
    c, s = c.reshape(-1), s.reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = y * c
        t -= x * s
        if r is None:
            den = x * c
            den += y * s
            t /= den
        else:
            t /= r
    t += theta0.reshape(-1)
    return t



def fast_hypot(x, y):
    """sqrt(x^2 + y^2) for 1-D float64 arrays (cv2.magnitude: exact to rounding, unlike its phase)."""
    return cv2.magnitude(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)).reshape(-1)
