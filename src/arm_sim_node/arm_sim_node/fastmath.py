"""Branch-free elementary functions for the numba hot loop (ROS-free).

libm's sin, cos, exp, log and log1p are opaque calls: they cost 5-15 ns each and stop
LLVM from vectorising the plant kernel over the batch (no SVML here). These versions
are straight-line arithmetic and selects (range reduction + polynomials), so the kernel
loop vectorises (AVX2/AVX-512), and are accurate to a few ulp on the ranges stated
(tested against numpy in test/test_fastmath.py).
"""
from __future__ import annotations

import math

import numba

# Taylor coefficients, exact to double rounding
S1, S2, S3, S4, S5, S6, S7, S8 = (
    (-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9))        # sin: x^3 .. x^17
C1, C2, C3, C4, C5, C6, C7, C8, C9 = (
    (-1) ** k / math.factorial(2 * k) for k in range(1, 10))           # cos: x^2 .. x^18
E2, E3, E4, E5, E6, E7, E8, E9, E10, E11, E12, E13 = (
    1.0 / math.factorial(k) for k in range(2, 14))                     # exp: r^2 .. r^13
A1, A2, A3, A4, A5, A6, A7, A8, A9, A10, A11 = (
    1.0 / (2 * k + 1) for k in range(1, 12))                           # atanh: s^3 .. s^23

PIO2_HI = 1.57079632673412561417e+00   # first 33 bits of pi/2: k * PIO2_HI is exact
PIO2_LO = 6.07710050650619224932e-11   # pi/2 - PIO2_HI
TWO_OVER_PI = 2.0 / math.pi
PIO2 = math.pi / 2
LN2_HI = 6.93147180369123816490e-01    # ln 2, high bits (k * LN2_HI exact)
LN2_LO = 1.90821492927058770002e-10
INV_LN2 = 1.0 / math.log(2.0)
SQRT2M1 = math.sqrt(2.0) - 1.0
SQRT_HALF = math.sqrt(0.5)


@numba.njit(cache=True, error_model='numpy', inline='always')
def _sincos_kernel(t):
    """(sin t, cos t) for |t| <= pi/4."""
    z = t * t
    s = t + t * z * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * (S6 + z * (S7 + z * S8)))))))
    c = 1.0 + z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * (C6 + z * (C7 + z * (C8 + z * C9))))))))
    return s, c


@numba.njit(cache=True, error_model='numpy', inline='always')
def _quadrant(s, c, k):
    """(sin, cos) of t + k pi/2 from (sin t, cos t); k a float integer."""
    q = k - 4.0 * math.floor(k * 0.25)        # k mod 4 in {0, 1, 2, 3}
    odd = (q == 1.0) | (q == 3.0)
    s1 = c if odd else s
    c1 = s if odd else c
    s1 = -s1 if q >= 2.0 else s1
    c1 = -c1 if (q == 1.0) | (q == 2.0) else c1
    return s1, c1


@numba.njit(cache=True, error_model='numpy', inline='always')
def sincos(x):
    """(sin x, cos x) [rad]: a few ulp for |x| <= 8, absolute error ~1e-16 |x| beyond."""
    k = math.floor(x * TWO_OVER_PI + 0.5)
    s, c = _sincos_kernel((x - k * PIO2_HI) - k * PIO2_LO)
    return _quadrant(s, c, k)


@numba.njit(cache=True, error_model='numpy', inline='always')
def sincos_2pi(u):
    """(sin 2 pi u, cos 2 pi u) for u in [0, 1) (the reduction 4u - k is exact)."""
    v = 4.0 * u
    k = math.floor(v + 0.5)
    s, c = _sincos_kernel((v - k) * PIO2)
    return _quadrant(s, c, k)


@numba.njit(cache=True, error_model='numpy', inline='always')
def exp_neg(a):
    """exp(-a) for 0 <= a <= 700."""
    k = math.floor(a * INV_LN2 + 0.5)
    r = (k * LN2_HI - a) + k * LN2_LO          # -a + k ln 2, |r| <= ln2 / 2
    p = 1.0 + r * (1.0 + r * (E2 + r * (E3 + r * (E4 + r * (E5 + r * (E6 + r * (E7 + r * (
        E8 + r * (E9 + r * (E10 + r * (E11 + r * (E12 + r * E13))))))))))))
    # p * 2^-k without bit tricks: binary expansion of k, one select per bit, written
    # out (a loop would stop the caller's vectorisation, helpers slow numba's inliner)
    h = k >= 512.0
    p, k = (p * 2.0 ** -512 if h else p), (k - 512.0 if h else k)
    h = k >= 256.0
    p, k = (p * 2.0 ** -256 if h else p), (k - 256.0 if h else k)
    h = k >= 128.0
    p, k = (p * 2.0 ** -128 if h else p), (k - 128.0 if h else k)
    h = k >= 64.0
    p, k = (p * 2.0 ** -64 if h else p), (k - 64.0 if h else k)
    h = k >= 32.0
    p, k = (p * 2.0 ** -32 if h else p), (k - 32.0 if h else k)
    h = k >= 16.0
    p, k = (p * 2.0 ** -16 if h else p), (k - 16.0 if h else k)
    h = k >= 8.0
    p, k = (p * 2.0 ** -8 if h else p), (k - 8.0 if h else k)
    h = k >= 4.0
    p, k = (p * 0.0625 if h else p), (k - 4.0 if h else k)
    h = k >= 2.0
    p, k = (p * 0.25 if h else p), (k - 2.0 if h else k)
    p = p * 0.5 if k >= 1.0 else p
    return p


@numba.njit(cache=True, error_model='numpy', inline='always')
def _log_atanh(s):
    """2 atanh(s) = log((1 + s) / (1 - s)) for |s| <= 0.1716 (= 3 - 2 sqrt 2)."""
    z = s * s
    return 2.0 * (s + s * z * (A1 + z * (A2 + z * (A3 + z * (A4 + z * (A5 + z * (A6 + z * (
        A7 + z * (A8 + z * (A9 + z * (A10 + z * A11)))))))))))


@numba.njit(cache=True, error_model='numpy', inline='always')
def log1p_unit(y):
    """log(1 + y) for 0 <= y <= 1, accurate also for tiny y."""
    big = y > SQRT2M1
    s = (y - 1.0) / (y + 3.0) if big else y / (2.0 + y)   # big: log((1+y)/2) + ln 2
    return _log_atanh(s) + (LN2_HI + LN2_LO if big else 0.0)


@numba.njit(cache=True, error_model='numpy', inline='always')
def log_unit(u):
    """log(u) for 2^-63 <= u <= 1."""
    h = u < 2.0 ** -32
    u, e = (u * 2.0 ** 32 if h else u), (32.0 if h else 0.0)
    h = u < 2.0 ** -16
    u, e = (u * 2.0 ** 16 if h else u), (e + 16.0 if h else e)
    h = u < 2.0 ** -8
    u, e = (u * 256.0 if h else u), (e + 8.0 if h else e)
    h = u < 0.0625
    u, e = (u * 16.0 if h else u), (e + 4.0 if h else e)
    h = u < 0.25
    u, e = (u * 4.0 if h else u), (e + 2.0 if h else e)
    h = u < 0.5
    u, e = (u * 2.0 if h else u), (e + 1.0 if h else e)
    low = u < SQRT_HALF                         # u in [1/sqrt2, sqrt2)
    u = u + u if low else u
    e = e + 1.0 if low else e
    return _log_atanh((u - 1.0) / (u + 1.0)) - e * LN2_HI - e * LN2_LO
