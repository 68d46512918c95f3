"""The kernels' elementary functions (panok_cv/kernels/elementary.py) against numpy's, which call the C
library: within a few ulp over many magnitudes, and the special values exactly."""
import numpy as np
from numba import njit

from panok_cv.kernels import elementary
from panok_cv.kernels.elementary import atan2, sincos


@njit(error_model="numpy")
def _atan2_all(y, x):
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = atan2(y[i], x[i])
    return out


def test_atan_coefficients_are_the_derived_ones():
    assert elementary.atan_coefficients() == elementary.ATAN_COEFFICIENTS


def ulp_error(mine, reference):
    return np.abs(mine - reference) / np.spacing(np.maximum(np.abs(reference), np.finfo(float).tiny))


def test_atan2_within_three_ulp_of_the_c_library(rng):
    n = 400_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n)
    # near the octant boundaries too (|y| = |x|, tan(pi/8)) and along the axes
    t = np.tan(np.pi / 8)
    y = np.concatenate([y, x * (1 + rng.normal(0, 1e-12, n)), x * t * (1 + rng.normal(0, 1e-9, n)), x * 1e-300])
    x = np.concatenate([x, x, x, x])
    assert np.max(ulp_error(_atan2_all(y, x), np.arctan2(y, x))) <= 3.0


def test_atan2_special_values_as_the_c_library():
    s = np.array([0.0, -0.0, 1.0, -1.0, 5e-324, np.inf, -np.inf, np.nan])
    y, x = (a.ravel() for a in np.meshgrid(s, s))
    mine, ref = _atan2_all(y, x), np.arctan2(y, x)
    np.testing.assert_array_equal(np.isnan(mine), np.isnan(ref))
    ok = ~np.isnan(ref)
    assert np.max(ulp_error(mine[ok], ref[ok])) <= 1.0
    np.testing.assert_array_equal(np.signbit(mine[ok]), np.signbit(ref[ok]))


@njit(error_model="numpy")
def _sincos_all(x):
    s, c = np.empty(len(x)), np.empty(len(x))
    for i in range(len(x)):
        s[i], c[i] = sincos(x[i])
    return s, c


def test_sin_and_cos_coefficients_are_the_derived_ones():
    assert elementary.sin_coefficients() == elementary.SIN_COEFFICIENTS
    assert elementary.cos_coefficients() == elementary.COS_COEFFICIENTS


def test_sincos_within_two_ulp_and_1e16_of_the_c_library(rng):
    x = np.concatenate([rng.uniform(-7.0, 7.0, 300_000), rng.uniform(-1e5, 1e5, 100_000),
                        np.arange(-8, 9) * np.pi / 4, np.nextafter(np.arange(-8, 9) * np.pi / 4, np.inf),
                        10.0 ** rng.uniform(-300, 0, 1000), [0.0, -0.0]])
    s, c = _sincos_all(x)
    for mine, ref in ((s, np.sin(x)), (c, np.cos(x))):
        assert np.max(np.abs(mine - ref)) <= 1.2e-16
        away = np.abs(ref) > 1e-3          # near a zero, ulps of the value measure pi's last bits
        assert np.max(ulp_error(mine[away], ref[away])) <= 2.0
    tiny = np.abs(x) < 1e-8
    np.testing.assert_array_equal(s[tiny], x[tiny])          # sin x = x to the last bit, signed zeros too
    with np.errstate(invalid="ignore"):
        for bad in (np.nan, np.inf, -np.inf, elementary.SINCOS_MAX, -1e300):   # beyond its range too
            assert np.all(np.isnan(_sincos_all(np.array([bad]))))
    assert np.all(np.isfinite(_sincos_all(np.nextafter(elementary.SINCOS_MAX, 0) * np.array([-1.0, 1.0]))))


@njit(error_model="numpy")
def _exp_all(x):
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = elementary.exp(x[i])
    return out


def test_exp_within_two_ulp_of_the_c_library(rng):
    """exp over its whole range (EXP_MIN .. EXP_MAX), densely near 0 (the Gaussian weights' exponents
    of kmeans-grid's jacobian), at the reduction's boundaries (odd multiples of ln 2 / 2) and its
    special values: 0 below the range, inf above, NaN in NaN out, exp(0) = 1 exactly."""
    half_ln2 = np.log(2.0) / 2
    x = np.concatenate([rng.uniform(-40.0, 0.0, 300_000), rng.uniform(elementary.EXP_MIN, elementary.EXP_MAX, 100_000),
                        -(10.0 ** rng.uniform(-300, 0, 1000)), np.arange(-41, 42, 2) * half_ln2,
                        np.nextafter(np.arange(-41, 42, 2) * half_ln2, np.inf), [elementary.EXP_MIN, elementary.EXP_MAX]])
    assert np.max(ulp_error(_exp_all(x), np.exp(x))) <= 2.0
    assert _exp_all(np.array([0.0, -0.0])).tolist() == [1.0, 1.0]
    special = _exp_all(np.array([np.nan, -np.inf, np.nextafter(elementary.EXP_MIN, -np.inf), -1e300,
                                 np.inf, np.nextafter(elementary.EXP_MAX, np.inf), 1e300]))
    assert np.isnan(special[0]) and special[1:4].tolist() == [0.0] * 3 and special[4:].tolist() == [np.inf] * 3
