"""Branch-free sin, cos and atan2 that LLVM vectorises across runs (internal).

The engine's step calls :func:`fatan2` for every atan2 it takes (the FK's θ_c and β_c, the
tangent headings q_id, the IK's angles): its chain of dependent operations is a third shorter
than glibc's atan2 (19 against 28 ns a dependent call, ``/tmp`` micro-benchmark of 2·10⁶
calls), which made the closed loop about 5 % faster (docs/performance.md, stop 21). sin and cos
stay glibc's (``__sincos_fma``: 18 ns a dependent call, against 23 ns for :func:`fsincos`
written with fused multiply-adds).

numba lowers ``math.sin``/``math.cos``/``math.atan2`` to scalar libm calls: a loop over the
runs of a structure-of-arrays state that calls them cannot be vectorised. The kernels here
are plain float64 arithmetic (polynomials, one division, ``floor``, ``copysign``, compares
that become selects), inlined into the caller (``inline="always"``), so the loop vectoriser
turns a loop over runs into packed AVX2/AVX-512 code. ``math.sqrt`` needs no replacement:
it is the ``sqrtsd``/``vsqrtpd`` instruction and vectorises as it is.

Accuracy, against 80-bit ``long double`` libm (``benchmarks/fastmath.py --accuracy 1e8``
measures it per band of arguments; ``tests/test_fastmath.py`` checks 10⁶ and the edge cases):

* :func:`fsin`, :func:`fcos`, :func:`fsincos`: < 1 ulp (0.9 measured) for
  ``|x| ≤ TRIG_EXACT_LIMIT`` = 2²⁰·π/2 ≈ 1.65e6 rad, including the doubles nearest to
  multiples of π/2; sin(±0) = ±0, sin x = x below 2⁻²⁶, NaN for ±inf and NaN.
* :func:`fatan2`: ≤ 1.5 ulp (1.499 the largest of 4·10⁸ pairs in four bands) for every pair of
  float64, subnormals and infinities included
  (the rounding of the quotient t = min/max decides it where the result lies just below a
  power of two), with the C99 special cases.

numpy's float64 libm (glibc) is within 0.52 and 0.8 ulp on the same arguments.

Range reduction (sin, cos). ``k = rint(x·2/π)`` by the round-to-nearest trick
``(v + 1.5·2⁵²) − 1.5·2⁵²``, then Cody–Waite: ``r + rr = x − k·P1 − k·P2 − k·P3 − k·P4``,
summed exactly (TwoSum) into a head ``r`` and a tail ``rr`` that the polynomials take into
account. P1, P2, P3 carry 33 significant bits of π/2 each (their products with k are exact
while ``|k| < 2²⁰``), P4 the next 53; together they equal π/2 to 7e-49. Within
``|x| ≤ TRIG_EXACT_LIMIT`` the reduced argument is exact to ~1e-31 absolute, enough even for
the doubles closest to a multiple of π/2 (where x − kπ/2 ≈ 1e-16). Beyond it ``k·P1`` rounds:
the error grows to about ``|x|·2⁻⁵³`` absolute, that of the sine of a double an ulp or so
from ``x`` (tested below 2·ulp(x); the result stays in [−1, 1]). From ``TRIG_MEANINGLESS`` =
2⁵⁰ (1.1e15) on, one ulp of ``x`` exceeds 0.25 rad and only a Payne–Hanek reduction could
help: the kernels return NaN there rather than a number that looks valid. A fallback to
``math.sin`` for large ``|x|`` would be a libm call inside the loop (LLVM cannot vectorise
it, see ``benchmarks/fastmath.py``). The engine's angles are wrapped headings and ``ω·t`` of
trajectories up to t ~ 1e5 s, far inside the exact domain.

Polynomials. ``sin r = r + r³·S(r²)`` and ``cos r = 1 − r²/2 + r⁴·C(r²)`` on |r| ≤ π/4,
``atan u = u + u³·A(u²)`` on |u| ≤ 7/16 (A by Estrin's scheme in fused multiply-adds, see
below): minimax fits (relative error of S, C, A 1.9e-16,
5.6e-17, 6.1e-17 after rounding the coefficients to float64) by ``tools/fit_fastmath.py``, a
Remez exchange in long double against the Taylor series, which prints every constant of this
module as written here. ``cos`` is evaluated as ``w + (((1 − w) − r²/2) + r⁴·C)`` with
``w = 1 − r²/2``, which recovers the rounding of the large term.

atan2. ``t = min(|x|, |y|)/max(|x|, |y|) ∈ [0, 1]`` is reduced as
``atan t = atan c + atan u``, ``u = (t − c)/(1 + c·t)`` with c = 0, 1/2 or 1 (breakpoints 7/16
and 11/16, fdlibm's), in one division ``u = num/den`` with an exact numerator. The octant is
unfolded as ``base ± (atan c + atan u)``, base = 0, π/2 or π, the constants held as head and
tail, and the sign is taken from ``y`` (``copysign``). The C99 special cases come out of the
same arithmetic (two zeros → ±0 or ±π by the sign bit of ``x``; two infinities → ±π/4 or
±3π/4; one infinity → 0, ±π or ±π/2); NaN propagates.

Bit reproducibility and numba's ``fastmath``. These kernels need **no** fastmath flag to
vectorise, and the structure-of-arrays kernels should not use one:

* An element-wise loop over runs (what the engine's step is) vectorises with strict IEEE
  semantics: every lane computes exactly what the scalar loop computes, so the vector body
  and the scalar remainder agree bit for bit and results do not depend on the batch size,
  on the chunking over threads, or on where a run falls in a vector.
* ``contract`` (fused multiply–add) would make results depend on the CPU (FMA or not) and on
  which expressions LLVM happens to fuse in the vector body versus the scalar remainder:
  a run could get different bits at a different batch size. Where a fused multiply–add is
  wanted it is written out: :func:`fma` is ``llvm.fma.f64``, one rounding by definition,
  so every CPU, lane and remainder computes the same bits (the FMA instruction where the CPU
  has it, libm's exact ``fma`` where it does not). ``reassoc``/``fast`` are needed
  only for reductions *across* runs (a sum over the vectorised axis), which the step does
  not have (its reductions run over robots and fields, the outer loops); such a reduction,
  if ever needed, should stay strict and be written as a pairwise or per-lane sum.
* ``nnan``/``ninf`` would let LLVM delete the NaN and infinity handling here (the
  ``x != x`` tests, the select on infinities), and ``afn`` lets it swap these formulas.

So: keep ``error_model="numpy"`` (no zero-division branch, which would block the
vectoriser) and no fastmath flags.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba.core import types as nbtypes
from numba.extending import intrinsic

from ._jit import kernel

_h = float.fromhex  # the constants are exact binary values, written in hex

# --- exact constants: `python tools/fit_fastmath.py` derives and prints every one -------------
TWO_OVER_PI = _h("0x1.45f306dc9c883p-1")  # 2/π rounded
ROUND_MAGIC = 1.5 * 2.0**52  # (v + M) − M rounds v to the nearest integer for |v| < 2⁵¹
PIO2_1 = _h("0x1.921fb54400000p+0")  # π/2, first 33 bits
PIO2_2 = _h("0x1.0b4611a600000p-34")  # the next 33 bits
PIO2_3 = _h("0x1.3198a2e000000p-69")  # the next 33 bits
PIO2_4 = _h("0x1.b839a252049c1p-104")  # the next 53: P1 + … + P4 = π/2 to 7e-49
TRIG_EXACT_LIMIT = 2.0**20 * 1.5707963267948966  # |k| < 2²⁰: k·P1, k·P2, k·P3 are exact
TINY = 2.0**-26  # |x| below it: sin x = x − x³/6 rounds to x
TRIG_MEANINGLESS = 2.0**50  # ulp(x) ≥ 0.25 rad: the kernels return NaN from here on
PIO2_HI = _h("0x1.921fb54442d18p+0")  # π/2 rounded (2·PIO2_HI is exact)
PIO2_LO = _h("0x1.1a62633145c07p-54")  # π/2 − PIO2_HI
PIO4_HI = _h("0x1.921fb54442d18p-1")  # π/4, 51 bits
PIO4_LO = _h("0x1.1a62633145c07p-55")  # π/4 − PIO4_HI
ATAN_HALF_HI = _h("0x1.dac670561bb4fp-2")  # atan(1/2) rounded
ATAN_HALF_LO = _h("0x1.a2b7f222f65e2p-56")  # atan(1/2) − ATAN_HALF_HI

# --- minimax polynomials in z = r² (fitted and printed by tools/fit_fastmath.py) -----------
# sin r = r + r³·S(z) on |r| ≤ π/4: relative error of S 1.9e-16 (≤ 0.11 of it reaches sin)
S0 = _h("-0x1.5555555555555p-3")  # -1.66666666666666657e-01  z^0
S1 = _h("0x1.1111111110ba5p-7")  # +8.33333333333092542e-03  z^1
S2 = _h("-0x1.a01a019e80e55p-13")  # -1.98412698367278012e-04  z^2
S3 = _h("0x1.71de3793663f6p-19")  # +2.75573160886084724e-06  z^3
S4 = _h("-0x1.ae60081b04153p-26")  # -2.50511292647912925e-08  z^4
S5 = _h("0x1.5e0a2909cf31ap-33")  # +1.59179621139189495e-10  z^5
# cos r = 1 − z/2 + z²·C(z) on |r| ≤ π/4: relative error of C 5.6e-17
C0 = _h("0x1.5555555555555p-5")  # +4.16666666666666644e-02  z^0
C1 = _h("-0x1.6c16c16c16962p-10")  # -1.38888888888873867e-03  z^1
C2 = _h("0x1.a01a019f4dce2p-16")  # +2.48015872987534410e-05  z^2
C3 = _h("-0x1.27e4fa16db72bp-22")  # -2.75573172662092399e-07  z^3
C4 = _h("0x1.1eeb67fe40df0p-29")  # +2.08761452493459502e-09  z^4
C5 = _h("-0x1.907d0b5bf6d21p-37")  # -1.13825664862522942e-11  z^5
# atan u = u + u³·A(z) on |u| ≤ 7/16: relative error of A 6.1e-17
A0 = _h("-0x1.5555555555555p-2")  # -3.33333333333333315e-01  z^0
A1 = _h("0x1.99999999998cap-3")  # +1.99999999999994238e-01  z^1
A2 = _h("-0x1.249249248591bp-3")  # -1.42857142855697145e-01  z^2
A3 = _h("0x1.c71c71bd54bd6p-4")  # +1.11111110968791976e-01  z^3
A4 = _h("-0x1.745d15532bb66p-4")  # -9.09090836528157753e-02  z^4
A5 = _h("0x1.3b13766f198a4p-4")  # +7.69228578879813107e-02  z^5
A6 = _h("-0x1.110ca66217f76p-4")  # -6.66624545424364390e-02  z^6
A7 = _h("0x1.e17138139e347p-5")  # +5.87698073622449566e-02  z^7
A8 = _h("-0x1.ab5e3114571b5p-5")  # -5.21689375479782794e-02  z^8
A9 = _h("0x1.7012eb250503dp-5")  # +4.49308960598106891e-02  z^9
A10 = _h("-0x1.0f88ee7dfa11dp-5")  # -3.31463487671632487e-02  z^10
A11 = _h("0x1.e4a74160cef97p-7")  # +1.47904462079322795e-02  z^11


@intrinsic
def fma(typingctx, a, b, c):
    """a·b + c rounded once (kernel intrinsic: LLVM's ``llvm.fma.f64``).

    The FMA instruction where the CPU has one, libm's exact ``fma`` otherwise: the same
    bits everywhere, unlike numba's ``fastmath={"contract"}``, which lets LLVM fuse where
    it likes.

    Parameters
    ----------
    a, b, c : float
        Operands.

    Returns
    -------
    float
        The exact a·b + c, rounded to float64.
    """
    sig = nbtypes.float64(nbtypes.float64, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)
    return sig, codegen


@kernel(inline="always")
def _two_sum(a, b):
    """(s, e) with s = fl(a + b) and s + e = a + b exactly (Knuth's TwoSum, any magnitudes)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@kernel(inline="always")
def _reduce(x):
    """(r, rr, k): r + rr = x − k·π/2 to ~2⁻¹¹⁰, |r| ≤ π/4 + ε, k integer-valued; NaN past 2⁵⁰."""
    k = (x * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC
    hi, e1 = _two_sum(x - k * PIO2_1, -(k * PIO2_2))  # x − k·P1, k·P2, k·P3 are exact
    hi, e2 = _two_sum(hi, -(k * PIO2_3))
    r, rr = _two_sum(hi, (e1 + e2) - k * PIO2_4)
    r = r if abs(x) < TRIG_MEANINGLESS else math.nan
    return r, rr, k


@kernel(inline="always")
def _sin_poly(r, rr, z):
    """sin(r + rr) for |r| ≤ π/4, z = r², |rr| ≤ ulp(r) (keeps the sign of r = ±0)."""
    p = z * (S0 + z * (S1 + z * (S2 + z * (S3 + z * (S4 + z * S5)))))
    return r + (r * p + rr * (1.0 - 0.5 * z))


@kernel(inline="always")
def _cos_poly(r, rr, z):
    """cos(r + rr) for |r| ≤ π/4, z = r²; the rounding of 1 − z/2 is recovered."""
    hz = 0.5 * z
    w = 1.0 - hz
    tail = z * z * (C0 + z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * C5)))))
    return w + (((1.0 - w) - hz) + (tail - r * rr))


@kernel(inline="always")
def _quadrant(k):
    """(odd, neg) of the quadrant k mod 4: whether it swaps sin/cos, whether it negates sin."""
    q = k - 4.0 * np.floor(k * 0.25)  # 0, 1, 2, 3 (also for negative k); float floor: vroundpd
    return q == 1.0 or q == 3.0, q >= 2.0


@kernel(inline="always")
def fsincos(x):
    """sin x and cos x with one shared range reduction.

    Parameters
    ----------
    x : float
        Angle, rad. Accurate for ``|x| ≤ TRIG_EXACT_LIMIT`` (≈ 1.65e6); NaN for
        ``|x| ≥ 2⁵⁰`` (see the module docstring).

    Returns
    -------
    s, c : float
        sin x and cos x (sin(±0) = ±0; NaN for inf or NaN).
    """
    r, rr, k = _reduce(x)
    z = r * r
    s = _sin_poly(r, rr, z)
    c = _cos_poly(r, rr, z)
    odd, neg = _quadrant(k)
    sin_x = c if odd else s
    cos_x = s if odd else c
    sin_x = -sin_x if neg else sin_x
    sin_x = x if abs(x) < TINY else sin_x  # sin x rounds to x; keeps sin(±0) = ±0
    cos_x = -cos_x if (neg != odd) else cos_x  # cos is negative in quadrants 1 and 2
    return sin_x, cos_x


@kernel(inline="always")
def fsin(x):
    """sin x, branch-free (see :func:`fsincos` for the domain).

    Parameters
    ----------
    x : float
        Angle, rad.

    Returns
    -------
    float
        sin x.
    """
    r, rr, k = _reduce(x)
    z = r * r
    odd, neg = _quadrant(k)
    v = _cos_poly(r, rr, z) if odd else _sin_poly(r, rr, z)
    v = -v if neg else v
    return x if abs(x) < TINY else v  # sin x rounds to x; keeps sin(±0) = ±0


@kernel(inline="always")
def fcos(x):
    """cos x, branch-free (see :func:`fsincos` for the domain).

    Parameters
    ----------
    x : float
        Angle, rad.

    Returns
    -------
    float
        cos x.
    """
    r, rr, k = _reduce(x)
    z = r * r
    odd, neg = _quadrant(k)
    v = _sin_poly(r, rr, z) if odd else _cos_poly(r, rr, z)
    return -v if (neg != odd) else v


@kernel(inline="always")
def fatan2(y, x):
    """atan2(y, x) over all float64 pairs, branch-free, with the C99 special cases.

    Parameters
    ----------
    y, x : float
        Coordinates (any units, the same for both).

    Returns
    -------
    float
        The angle of (x, y) from +x, counter-clockwise, rad, in [−π, π]; its sign is that of
        ``y`` (also for ``y = ±0``). NaN if either input is NaN.
    """
    ax = abs(x)
    ay = abs(y)
    both_inf = ax == math.inf and ay == math.inf
    ax = 1.0 if both_inf else ax  # atan2(±inf, ±inf): the octant of t = 1
    ay = 1.0 if both_inf else ay
    swap = ay > ax
    mx = ay if swap else ax
    mn = ax if swap else ay
    # t = mn/mx in [0, 1]: atan t = atan c + atan u, u = (t − c)/(1 + c·t), c = 0, 1/2 or 1
    # scaled (exactly, when it matters) so that 16·m and 2·n + m stay finite; unscaled below 1,
    # where 0.4375·mx would round among subnormals and send t = 1/2 to the wrong interval
    sc = 0.0625 if mx > 1.0 else 1.0
    m, n = mn * sc, mx * sc
    half = 16.0 * m > 7.0 * n  # t > 7/16; strict: two zeros stay in c = 0
    one = 16.0 * m > 11.0 * n  # t > 11/16
    num = (m - n if one else 2.0 * m - n) if half else mn  # exact (Sterbenz)
    den = (m + n if one else 2.0 * n + m) if half else mx
    den = 1.0 if den == 0.0 else den  # atan2(±0, ±0)
    u = num / den
    # atan u = u + u³·A(z): A by Estrin's scheme in fused multiply-adds, a chain of 6 (Horner's
    # would be 12 multiplications and 12 additions, each waiting on the last)
    z = u * u
    z2 = z * z
    z4 = z2 * z2
    q0 = fma(fma(A3, z, A2), z2, fma(A1, z, A0))
    q1 = fma(fma(A7, z, A6), z2, fma(A5, z, A4))
    q2 = fma(fma(A11, z, A10), z2, fma(A9, z, A8))
    p = fma(u * z, fma(q2, z4 * z4, fma(q1, z4, q0)), u)
    off_hi = (PIO4_HI if one else ATAN_HALF_HI) if half else 0.0
    off_lo = (PIO4_LO if one else ATAN_HALF_LO) if half else 0.0
    # unfold: atan2 = base + sgn·(off + p); base = 0, π/2 or π, held as head + tail
    xneg = math.copysign(1.0, x) < 0.0
    nb = 1.0 if swap else (2.0 if xneg else 0.0)  # base = nb·π/2
    sgn = 1.0 if (swap == xneg) else -1.0
    h, e = _two_sum(nb * PIO2_HI, sgn * off_hi)
    a = h + (e + (nb * PIO2_LO + sgn * (off_lo + p)))
    a = (x + y) if (x != x or y != y) else a  # NaN in, NaN out
    return math.copysign(a, y)


# --- array forms: the vectorised loops that tests/test_fastmath.py and benchmarks/fastmath.py
# measure (the engine inlines the scalar kernels into its own loops instead)


@kernel
def sin_array(x, out):
    """``out[i] = fsin(x[i])``; one loop that LLVM vectorises.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Angles, rad (float64, contiguous).
    out : ndarray, shape (n,)
        Written with sin x.
    """
    for i in range(x.size):
        out[i] = fsin(x[i])


@kernel
def cos_array(x, out):
    """``out[i] = fcos(x[i])`` (see :func:`sin_array`).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Angles, rad.
    out : ndarray, shape (n,)
        Written with cos x.
    """
    for i in range(x.size):
        out[i] = fcos(x[i])


@kernel
def sincos_array(x, s, c):
    """``s[i], c[i] = fsincos(x[i])`` (see :func:`sin_array`).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Angles, rad.
    s, c : ndarray, shape (n,)
        Written with sin x and cos x.
    """
    for i in range(x.size):
        s[i], c[i] = fsincos(x[i])


@kernel
def atan2_array(y, x, out):
    """``out[i] = fatan2(y[i], x[i])`` (see :func:`sin_array`).

    Parameters
    ----------
    y, x : ndarray, shape (n,)
        Coordinates.
    out : ndarray, shape (n,)
        Written with atan2(y, x), rad.
    """
    for i in range(x.size):
        out[i] = fatan2(y[i], x[i])


def ulp_error(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Error of float64 results in units in the last place of the correctly rounded result.

    Parameters
    ----------
    got : ndarray
        float64 results.
    ref : ndarray
        The exact values, at least as precise as float64 (``np.longdouble`` from libm's
        ``sinl``/``atan2l`` has 11 more bits).

    Returns
    -------
    ndarray of float
        ``|got − ref| / ulp(ref)``, with ulp the spacing of float64 at ``ref`` (the smallest
        subnormal near 0). 0 where both are NaN or equal infinities, inf where only one is NaN.
    """
    ref = np.asarray(ref)
    got = np.asarray(got).astype(ref.dtype)
    with np.errstate(invalid="ignore", over="ignore"):
        spacing = np.spacing(np.abs(ref.astype(np.float64))).astype(ref.dtype)
        err = np.abs(got - ref) / spacing
    same = (np.isnan(got) & np.isnan(ref)) | (got == ref)
    return np.where(same, 0.0, np.where(np.isnan(err), np.inf, err)).astype(np.float64)
