"""Elementary functions for the kernels, to the last few bits of float64 and about ten times faster than
the C library's (numba calls libm's ``atan2`` at about 30 ns; this one inlines into the loop at 2 ns and
vectorises). docs/kernels.md, "Elementary functions", states the accuracy and how it is tested.

``atan2(y, x)``: the octant reduction a = min(|x|, |y|) / max(|x|, |y|) in [0, 1], then
atan(a) = pi/4 + atan((a - 1) / (a + 1)) for a > tan(pi/8), so the polynomial only meets |z| <= tan(pi/8)
(one division: (a - 1) / (a + 1) = (min - max) / (min + max)),
where atan(z) = z h(z^2) with h the degree-11 polynomial ATAN_COEFFICIENTS (derived, not copied: the
Taylor series of atan(sqrt t) / sqrt t, economised on [0, 0.172] by Chebyshev in exact rational
arithmetic, ``atan_coefficients``). Within 3 ulp of numpy's arctan2 (tests/test_kernels_elementary.py);
signed zeros as C's atan2; NaN in, NaN out.

``exp(x)``: x = k ln 2 + r with |r| <= ln 2 / 2 (ln 2 in two parts), exp(r) by its Taylor polynomial of
degree 13 (``EXP_COEFFICIENTS``), 2^k made from its exponent bits (jit.float_from_bits); for EXP_MIN <= x
<= EXP_MAX, 0 below, inf above. Within 2 ulp of numpy's exp.
"""
import math
from fractions import Fraction

import numpy as np

from .jit import float_from_bits, kernel

ATAN_COEFFICIENTS = (1.0, -0.3333333333333312, 0.19999999999941018, -0.14285714279252076, 0.1111111074455775,
                     -0.09090896787175635, 0.07692044757287382, -0.06662943379594273, 0.05846804104101468,
                     -0.050347146166132485, 0.037954137517975745, -0.017791924028290575)
SIN_COEFFICIENTS = (1.0, -0.16666666666666616, 0.008333333333320033, -0.00019841269828393862, 2.7557313287451983e-06, -2.5050702898810087e-08, 1.589390843444246e-10)
COS_COEFFICIENTS = (1.0, -0.5, 0.04166666666666645, -0.0013888888888860386, 2.480158728352034e-05, -2.755731300438111e-07, 2.0875570473895186e-09, -1.1352786953432143e-11)
TAN_PI_8 = math.sqrt(2.0) - 1.0
# pi / 2 = PIO2_HI + PIO2_LO: PIO2_HI has 33 significant bits, so k PIO2_HI is exact for |k| < 2^20
PIO2_HI = 1.5707963267341256
PIO2_LO = 6.077100506506192e-11
TWO_OVER_PI = 0.6366197723675814
SINCOS_MAX = 1e5          # sincos's range: |k| < 2^20 keeps k PIO2_HI exact
# ln 2 = LN2_HI + LN2_LO: LN2_HI has 32 significant bits, so k LN2_HI is exact for |k| < 2^21
LN2_HI = 0.6931471803691238
LN2_LO = 1.9082149292705877e-10
EXP_MIN, EXP_MAX = -708.0, 709.0   # exp's range: its 2^k then a normal number (-1021 <= k <= 1023)
# exp(r) on |r| <= ln 2 / 2: its Taylor polynomial of degree 13, 1 / k! rounded once (the next term is below
# 4e-18 there, a fiftieth of an ulp)
EXP_COEFFICIENTS = tuple(float(Fraction(1, math.factorial(k))) for k in range(14))
_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11 = ATAN_COEFFICIENTS
_S0, _S1, _S2, _S3, _S4, _S5, _S6 = SIN_COEFFICIENTS
_K0, _K1, _K2, _K3, _K4, _K5, _K6, _K7 = COS_COEFFICIENTS
_E0, _E1, _E2, _E3, _E4, _E5, _E6, _E7, _E8, _E9, _E10, _E11, _E12, _E13 = EXP_COEFFICIENTS


def economised(taylor, degree, bound):
    """The monomial coefficients (low to high, float64) of the polynomial of ``degree`` that economises the
    power series with rational coefficients ``taylor`` (in t) on 0 <= t <= bound: the terms above degree
    removed by Chebyshev economisation on the interval (each drops by |its coefficient| / 2^(k-1) at
    most), in exact rationals, rounded once at the end."""
    terms, half = len(taylor), Fraction(bound) / 2
    in_s = [Fraction(0)] * terms   # in s, t = half (1 + s), -1 <= s <= 1
    for k in range(terms):
        c = Fraction(taylor[k]) * half ** k
        for j in range(k + 1):
            in_s[j] += c * math.comb(k, j)
    chebyshev = [[Fraction(1)], [Fraction(0), Fraction(1)]]
    while len(chebyshev) < terms:
        a, b = chebyshev[-2], chebyshev[-1]
        nxt = [Fraction(0)] + [2 * x for x in b]
        for i, x in enumerate(a):
            nxt[i] -= x
        chebyshev.append(nxt)
    for k in range(terms - 1, degree, -1):   # drop s^k by subtracting its share of T_k (|T_k| <= 1)
        share = in_s[k] / chebyshev[k][k]
        for i, x in enumerate(chebyshev[k]):
            in_s[i] -= share * x
    in_t = [Fraction(0)] * (degree + 1)
    for k in range(degree + 1):   # s = t / half - 1
        for j in range(k + 1):
            in_t[j] += in_s[k] * math.comb(k, j) * (1 / half) ** j * (-1) ** (k - j)
    return tuple(float(c) for c in in_t)


def atan_coefficients():
    """h(t) ~ atan(sqrt t) / sqrt t on 0 <= t <= 0.172 (> tan^2(pi/8)): its series sum (-1)^k t^k / (2k + 1)
    to 48 terms (the rest below 1e-36 there), economised to degree 11."""
    return economised([Fraction((-1) ** k, 2 * k + 1) for k in range(48)], 11, Fraction(172, 1000))


def sin_coefficients():
    """sin(r) / r as a polynomial in t = r^2 on t <= 0.62 (> (pi/4)^2): sum (-1)^k t^k / (2k + 1)!, 20
    terms, economised to degree 6."""
    return economised([Fraction((-1) ** k, math.factorial(2 * k + 1)) for k in range(20)], 6, Fraction(62, 100))


def cos_coefficients():
    """cos(r) as a polynomial in t = r^2 on t <= 0.62: sum (-1)^k t^k / (2k)!, 20 terms, economised to
    degree 7."""
    return economised([Fraction((-1) ** k, math.factorial(2 * k)) for k in range(20)], 7, Fraction(62, 100))


@kernel(inline="always")
def _atan_ratio(lo, hi):
    """atan(lo / hi) for 0 <= lo <= hi (0 / 0 -> 0, inf / inf -> pi / 4). One division, the argument
    reduced with it: z = lo / hi, or (lo - hi) / (lo + hi) = (a - 1) / (a + 1) above tan(pi/8), where
    atan(a) = pi/4 + atan(z); the polynomial only meets |z| <= tan(pi/8). Branch-free (selects by arithmetic
    on 0/1 flags): mispredicted branches in a scalar loop cost more than the polynomial."""
    both_infinite = lo == math.inf
    above = (lo > TAN_PI_8 * hi) | both_infinite
    z = (lo - hi if above else lo) / max(hi + lo if above else hi, 5e-324)   # (selects: 0 * inf is NaN)
    z = 0.0 if both_infinite else z           # inf / inf -> pi / 4
    big = 1.0 if above else 0.0
    t = z * z
    h = _C11 * t + _C10
    h = h * t + _C9
    h = h * t + _C8
    h = h * t + _C7
    h = h * t + _C6
    h = h * t + _C5
    h = h * t + _C4
    h = h * t + _C3
    h = h * t + _C2
    h = h * t + _C1
    h = h * t + _C0
    return z * h + big * (0.25 * math.pi)


@kernel(inline="always")
def atan2(y, x):
    """The angle of (x, y) in [-pi, pi], as C's atan2 (signed zeros included)."""
    if x != x or y != y:
        return x + y
    ax, ay = abs(x), abs(y)
    r = _atan_ratio(min(ax, ay), max(ax, ay))
    swap = 1.0 if ay > ax else 0.0
    r = swap * (0.5 * math.pi) + (1.0 - 2.0 * swap) * r
    west = 1.0 if math.copysign(1.0, x) < 0.0 else 0.0
    r = west * math.pi + (1.0 - 2.0 * west) * r
    return math.copysign(r, y)


@kernel(inline="always")
def sincos(x):
    """(sin x, cos x) for |x| < 1e5 (angles: the kernels' are within a few pi): x = k pi/2 + r with
    |r| <= pi/4 (Cody and Waite's two-part pi/2), the polynomials SIN_COEFFICIENTS and COS_COEFFICIENTS in
    r^2, the quadrant k mod 4 by selects. Within 2 ulp of the C library's, and within 1e-16 absolute
    (tests/test_kernels_elementary.py). NaN or infinity in, or |x| >= SINCOS_MAX (beyond which the
    reduction loses its exactness: a kernel's angle that large is no direction), NaN out."""
    x = x if abs(x) < SINCOS_MAX else np.nan
    k = np.floor(x * TWO_OVER_PI + 0.5)
    r = (x - k * PIO2_HI) - k * PIO2_LO
    t = r * r
    sr = _S6 * t + _S5
    sr = sr * t + _S4
    sr = sr * t + _S3
    sr = sr * t + _S2
    sr = sr * t + _S1
    sr = r * (sr * t + _S0)
    cr = _K7 * t + _K6
    cr = cr * t + _K5
    cr = cr * t + _K4
    cr = cr * t + _K3
    cr = cr * t + _K2
    cr = cr * t + _K1
    cr = cr * t + _K0
    quadrant = k - 4.0 * np.floor(0.25 * k)        # k mod 4, as a float (NaN stays NaN)
    odd = quadrant == 1.0 or quadrant == 3.0
    s_abs, c_abs = (cr if odd else sr), (sr if odd else cr)
    return (-s_abs if quadrant >= 2.0 else s_abs), (-c_abs if quadrant == 1.0 or quadrant == 2.0 else c_abs)


@kernel(inline="always")
def exp(x):
    """e^x: 2^k exp(r), x = k ln 2 + r, |r| <= ln 2 / 2; branch-free, vectorises. For EXP_MIN <= x <=
    EXP_MAX (e^x from 3.3e-308 to 8.2e307); 0 below, inf above (the last 0.8 of the float64 range at
    either end left out: the kernels' exponents are the Gaussian weights', at most 0); NaN in, NaN out."""
    y = EXP_MIN if x < EXP_MIN else EXP_MAX if x > EXP_MAX else x    # (NaN stays NaN)
    k = np.floor(y * (1.0 / math.log(2.0)) + 0.5)
    r = (y - k * LN2_HI) - k * LN2_LO
    h = _E13 * r + _E12
    h = h * r + _E11
    h = h * r + _E10
    h = h * r + _E9
    h = h * r + _E8
    h = h * r + _E7
    h = h * r + _E6
    h = h * r + _E5
    h = h * r + _E4
    h = h * r + _E3
    h = h * r + _E2
    h = h * r + _E1
    h = h * r + _E0
    two_k = float_from_bits((np.int64(k if k == k else 0.0) + 1023) << 52)
    value = h * two_k
    return 0.0 if x < EXP_MIN else math.inf if x > EXP_MAX else value
