"""The vectorisable transcendentals of ``clustersync._fastmath`` against libm.

The reference is libm in 80-bit ``long double`` (``np.sin`` etc. on ``np.longdouble`` call
``sinl``/``cosl``/``atan2l``: 64-bit significand, their own exact range reduction), so an
error of the float64 kernels is measured to ~1/2000 ulp. 10⁶ arguments per function here;
``benchmarks/fastmath.py --accuracy`` runs 10⁸.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from numba import njit

from clustersync import _fastmath as F

LD = np.longdouble
N = 10**6
# the max errors measured over 10⁸ arguments (benchmarks/fastmath.py), with a little margin
SIN_COS_ULP = 1.0
ATAN2_ULP = 1.6


def _sincos(x):
    s, c = np.empty_like(x), np.empty_like(x)
    F.sincos_array(x, s, c)
    return s, c


def _fsin(x):
    out = np.empty_like(x)
    F.sin_array(x, out)
    return out


def _fcos(x):
    out = np.empty_like(x)
    F.cos_array(x, out)
    return out


def _fatan2(y, x):
    out = np.empty_like(x)
    F.atan2_array(y, x, out)
    return out


def _angles(rng, n, hi):
    """n angles: half uniform on [−hi, hi], half log-uniform in magnitude on [1e-300, hi]."""
    uni = rng.uniform(-hi, hi, n // 2)
    mag = 10.0 ** rng.uniform(-300, np.log10(hi), n - n // 2)
    return np.concatenate([uni, mag * rng.choice([-1.0, 1.0], mag.size)])


@pytest.mark.parametrize("hi", [2 * math.pi, pytest.param(1e3, marks=pytest.mark.slow),
                                pytest.param(F.TRIG_EXACT_LIMIT, marks=pytest.mark.slow)])
def test_sin_cos_agree_with_libm_within_an_ulp(hi):
    x = _angles(np.random.default_rng(7), N, hi)
    xl = x.astype(LD)
    s, c = _sincos(x)
    assert F.ulp_error(s, np.sin(xl)).max() <= SIN_COS_ULP
    assert F.ulp_error(c, np.cos(xl)).max() <= SIN_COS_ULP
    # the single-function kernels give the same bits as the shared reduction
    assert np.array_equal(_fsin(x), s) and np.array_equal(_fcos(x), c)


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_sin_cos_at_the_doubles_nearest_to_multiples_of_half_pi():
    """The hardest arguments for the reduction: x − k·π/2 cancels to a few ulp of x."""
    k = np.arange(-(2**20) + 1, 2**20, dtype=LD)
    pio2 = LD(F.PIO2_HI) + LD(F.PIO2_LO)
    x = (k * pio2).astype(np.float64)
    x = x[np.abs(x) <= F.TRIG_EXACT_LIMIT]
    s, c = _sincos(x)
    xl = x.astype(LD)
    assert F.ulp_error(s, np.sin(xl)).max() <= SIN_COS_ULP
    assert F.ulp_error(c, np.cos(xl)).max() <= SIN_COS_ULP


def test_sin_cos_edge_cases():
    s, c = _sincos(np.array([0.0, -0.0]))
    assert s[0] == 0.0 and not np.signbit(s[0]) and np.signbit(s[1]) and s[1] == 0.0
    assert np.all(c == 1.0)
    tiny = np.array([5e-324, -5e-324, 1e-310, 1e-300, -1e-200, 1e-9])
    s, c = _sincos(tiny)
    assert np.array_equal(s, np.sin(tiny)) and np.all(c == np.cos(tiny))
    assert np.array_equal(s[:5], tiny[:5])  # sin x = x below ~1e-8, to the bit
    special = np.array([math.pi, -math.pi, math.pi / 2, -math.pi / 2, 2 * math.pi, 3 * math.pi / 2])
    s, c = _sincos(special)
    xl = special.astype(LD)
    assert F.ulp_error(s, np.sin(xl)).max() <= SIN_COS_ULP
    assert F.ulp_error(c, np.cos(xl)).max() <= SIN_COS_ULP
    assert s[2] == 1.0 and s[3] == -1.0 and c[0] == -1.0 and c[1] == -1.0
    bad = np.array([math.inf, -math.inf, math.nan, 2.0**50, -(2.0**60), 1e300])
    s, c = _sincos(bad)
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))


def test_sin_cos_beyond_the_exact_domain_degrade_gracefully():
    """Past 2²⁰·π/2 the error is that of an argument perturbed by about an ulp of x."""
    rng = np.random.default_rng(3)
    x = 10.0 ** rng.uniform(np.log10(F.TRIG_EXACT_LIMIT), 15, N // 10)
    x = x[x < 2.0**50]
    s, c = _sincos(x)
    xl = x.astype(LD)
    bound = 2 * np.spacing(x)  # absolute, rad
    assert np.all(np.abs(s - np.sin(xl)) <= bound) and np.all(np.abs(c - np.cos(xl)) <= bound)
    assert np.all(np.abs(s) <= 1.0) and np.all(np.abs(c) <= 1.0)


def test_atan2_agrees_with_libm():
    rng = np.random.default_rng(11)
    n = N // 2
    y, x = rng.standard_normal(n), rng.standard_normal(n)  # every octant, every ratio
    # magnitudes 1e-300 … 1e300 independently: overflow and underflow of the ratio
    ym = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-300, 300, n)
    xm = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-300, 300, n)
    y, x = np.concatenate([y, ym]), np.concatenate([x, xm])
    got = _fatan2(y, x)
    assert F.ulp_error(got, np.arctan2(y.astype(LD), x.astype(LD))).max() <= ATAN2_ULP


SPECIAL = [0.0, -0.0, 5e-324, -5e-324, 1e-323, 1e-310, 1.0, -1.0, 0.75, 1e300, -1e300,
           1.7e308, -1.7e308, math.inf, -math.inf, math.nan]


def test_atan2_special_cases_follow_c99():
    """Every pair of zeros, subnormals, ordinary, huge and infinite values, and NaN."""
    y, x = (a.ravel() for a in np.meshgrid(SPECIAL, SPECIAL))
    got = _fatan2(y, x)
    ref = np.arctan2(y.astype(LD), x.astype(LD))
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    assert np.array_equal(np.signbit(got[ok]), np.signbit(ref[ok]))  # ±0 and the ± of ±π
    assert F.ulp_error(got, ref).max() <= ATAN2_ULP
    exact = [((0.0, -0.0), math.pi), ((-0.0, -0.0), -math.pi), ((0.0, -1.0), math.pi),
             ((1.0, 0.0), math.pi / 2), ((-1.0, -0.0), -math.pi / 2), ((1.0, -math.inf), math.pi),
             ((math.inf, math.inf), math.pi / 4), ((-math.inf, -math.inf), -3 * math.pi / 4),
             ((math.inf, 1.0), math.pi / 2), ((1.0, 1.0), math.pi / 4)]  # a list: 0.0 == -0.0
    for (yy, xx), want in exact:
        assert _fatan2(np.array([yy]), np.array([xx]))[0] == want, (yy, xx)


@njit(cache=True, error_model="numpy")
def _scalar_sin(x):
    return F.fsin(x)


def test_vector_lanes_give_the_scalar_bits():
    """No fastmath: the vectorised body, its remainder loop and a scalar call agree to the bit."""
    x = _angles(np.random.default_rng(5), 1003, 100.0)
    vec = _fsin(x)
    assert np.array_equal(vec, [_scalar_sin(v) for v in x])
    assert np.array_equal(_fsin(x[3:]), vec[3:])  # another alignment, another remainder


def _probe(sincos, atan2):
    """A fresh (uncached: numba shows no IR of cached code) loop over runs using the kernels."""
    @njit(cache=False, error_model="numpy")
    def loop(x, y, s, c, a):
        for i in range(x.size):
            s[i], c[i] = sincos(x[i])
            a[i] = atan2(y[i], x[i])

    v = np.ones(8)
    loop(v, v, v.copy(), v.copy(), v.copy())
    return loop.inspect_llvm(loop.signatures[0])


@njit(inline="always")
def _libm_sincos(x):
    return math.sin(x), math.cos(x)


LIBM_CALL = re.compile(r"call[^\n]*@\"?(llvm\.)?(sin|cos|sincos|atan2)\b")


def test_the_loops_vectorise_without_libm_calls():
    """LLVM turns the loop into packed code (<N x double>); libm's loop calls sin/cos/atan2."""
    ir = _probe(F.fsincos, F.fatan2)
    assert re.search(r"<\d+ x double>", ir) and not LIBM_CALL.search(ir)
    assert LIBM_CALL.search(_probe(_libm_sincos, math.atan2))  # the probe can see a call


@njit
def _fused(a, b, c):
    return F.fma(a, b, c)


def test_fma_rounds_once():
    """(1 + 2⁻³⁰)(1 − 2⁻³⁰) − 1 = −2⁻⁶⁰ exactly; a product rounded first gives 0."""
    a, b = 1.0 + 2.0**-30, 1.0 - 2.0**-30
    assert a * b - 1.0 == 0.0
    assert _fused(a, b, -1.0) == -(2.0**-60)
    assert _fused(3.0, 0.5, 0.25) == 1.75
    assert math.isnan(_fused(math.inf, 0.0, 1.0))


def test_ulp_error_measures_ulps():
    ref = np.array([1.0, 1.0, 0.0, math.nan, math.inf], dtype=LD)
    got = np.array([1.0 + 2**-52, 1.0 - 2**-53, 5e-324, math.nan, math.inf])
    assert F.ulp_error(got, ref).tolist() == [1.0, 0.5, 1.0, 0.0, 0.0]
    assert F.ulp_error(np.array([math.nan]), np.array([1.0], dtype=LD))[0] == math.inf
