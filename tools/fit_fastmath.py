"""Minimax coefficients of ``clustersync._fastmath``: a Remez exchange in 80-bit arithmetic.

    python tools/fit_fastmath.py    # prints the constants of _fastmath.py as they are written there

The kernels of ``_fastmath`` evaluate, after range reduction,

    sin r  = r + r³·S(r²)              |r| ≤ π/4
    cos r  = 1 − r²/2 + r⁴·C(r²)       |r| ≤ π/4
    atan u = u + u³·A(u²)              |u| ≤ 7/16

with S, C, A polynomials in z = r² (or u²). Each is fitted here to the exact remainder

    S*(z) = (sin √z − √z) / z^{3/2},   C*(z) = (cos √z − 1 + z/2) / z²,
    A*(z) = (atan √z − √z) / z^{3/2}

summed from its Taylor series in ``np.longdouble`` (x87 extended, 64-bit significand: no libm,
no cancellation at small z), minimising the relative error max |P/F* − 1| over z ∈ [0, z_max]
by the classic Remez exchange (n + 2 alternation points, a dense grid to find the new extrema,
the linear systems solved by Gaussian elimination with partial pivoting in long double, which
``numpy.linalg`` cannot do). The coefficients are then rounded to float64 and the rounded
polynomial's relative error is measured again on the grid: that is the figure printed.

A relative error ε of the remainder polynomial costs at most z_max·|F*|·ε of the final result
(≤ 0.11 ε for sin, ≤ 0.026 ε for cos, ≤ 0.06 ε for atan), so ε ≈ 1e-16 keeps the approximation
error far below the ½ ulp of rounding the result.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

LD = np.longdouble


def _series(z: np.ndarray, term, n_terms: int) -> np.ndarray:
    """Σ_{k<n_terms} term(k)·z^k in long double, smallest terms first."""
    z = np.asarray(z, dtype=LD)
    acc = np.zeros_like(z)
    for k in reversed(range(n_terms)):
        acc = acc * z + term(k)
    return acc


def _fact(n: int) -> LD:
    out = LD(1)
    for i in range(2, n + 1):
        out *= LD(i)
    return out


def sin_rem(z):
    """(sin r − r)/r³ with z = r²: Σ_{k≥0} (−1)^{k+1} z^k / (2k+3)!"""
    return _series(z, lambda k: LD((-1) ** (k + 1)) / _fact(2 * k + 3), 30)


def cos_rem(z):
    """(cos r − 1 + r²/2)/r⁴ with z = r²: Σ_{k≥0} (−1)^k z^k / (2k+4)!"""
    return _series(z, lambda k: LD((-1) ** k) / _fact(2 * k + 4), 30)


def atan_rem(z):
    """(atan u − u)/u³ with z = u²: Σ_{k≥0} (−1)^{k+1} z^k / (2k+3)"""
    return _series(z, lambda k: LD((-1) ** (k + 1)) / LD(2 * k + 3), 160)


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gaussian elimination with partial pivoting, in the arrays' dtype (long double)."""
    a, b = a.copy(), b.copy()
    n = len(b)
    for i in range(n):
        p = i + int(np.argmax(np.abs(a[i:, i])))
        a[[i, p]], b[[i, p]] = a[[p, i]], b[[p, i]]
        f = a[i + 1:, i] / a[i, i]
        a[i + 1:] -= f[:, None] * a[i]
        b[i + 1:] -= f * b[i]
    x = np.zeros(n, dtype=a.dtype)
    for i in reversed(range(n)):
        x[i] = (b[i] - a[i, i + 1:] @ x[i + 1:]) / a[i, i]
    return x


def _horner(c: np.ndarray, z: np.ndarray) -> np.ndarray:
    acc = np.zeros_like(z) + c[-1]
    for ck in c[-2::-1]:
        acc = acc * z + ck
    return acc


def remez(f, z_max: float, degree: int, grid: int = 40_001, iters: int = 30):
    """Minimax polynomial of ``degree`` in z for f on [0, z_max], relative error.

    Returns
    -------
    coeffs : long double array, lowest order first
    err : float
        The levelled relative error |E| of the last exchange.
    """
    zs = (LD(z_max) / 2) * (1 - np.cos(np.linspace(0, np.pi, grid).astype(LD)))  # Chebyshev-dense
    fz = f(zs)
    m = degree + 2
    ref = np.round(np.linspace(0, grid - 1, m)).astype(int)  # Chebyshev points: zs is
    err = LD(0)
    for _ in range(iters):
        z, fr = zs[ref], fz[ref]
        a = np.empty((m, m), dtype=LD)
        a[:, :degree + 1] = z[:, None] ** np.arange(degree + 1)
        a[:, degree + 1] = (-1.0) ** np.arange(m) * np.abs(fr)  # relative weight: E·|f|
        sol = _solve(a, fr.copy())
        c, err = sol[:degree + 1], sol[degree + 1]
        e = _horner(c, zs) / fz - 1
        # new reference: the extremum of e in each run of constant sign (n + 2 runs)
        sign = np.sign(e)
        cuts = np.flatnonzero(np.diff(sign) != 0) + 1
        runs = np.split(np.arange(grid), cuts)
        if len(runs) < m:
            break
        ext = [r[np.argmax(np.abs(e[r]))] for r in runs]
        while len(ext) > m:  # drop the smallest extremum (rounding noise at a zero crossing)
            i = min(range(len(ext)), key=lambda j: abs(e[ext[j]]))
            del ext[i]
            if 0 < i < len(ext) and sign[ext[i - 1]] == sign[ext[i]]:  # keep alternation
                del ext[i - 1 if abs(e[ext[i - 1]]) < abs(e[ext[i]]) else i]
        if len(ext) < m:  # the error is at the noise level of long double: done
            break
        new = np.array(ext)
        if np.array_equal(new, ref):
            break
        ref = new
    return c, float(abs(err))


def rounded_error(f, c: np.ndarray, z_max: float, grid: int = 200_001) -> float:
    """Max relative error of the polynomial with float64-rounded coefficients."""
    zs = np.linspace(0, LD(z_max), grid)
    c64 = c.astype(np.float64).astype(LD)
    return float(np.max(np.abs(_horner(c64, zs) / f(zs) - 1)))


FITS = {  # name: (remainder, z_max, degree)
    "SIN": (sin_rem, float((LD(np.pi) / 4) ** 2), 5),
    "COS": (cos_rem, float((LD(np.pi) / 4) ** 2), 5),
    "ATAN": (atan_rem, (7 / 16) ** 2, 11),
}


# π to 100 digits: the one input of the exact constants below
PI = Fraction("3.14159265358979323846264338327950288419716939937510"
              "58209749445923078164062862089986280348253421170679")


def _round_bits(v: Fraction, bits: int) -> Fraction:
    """v rounded to ``bits`` significant bits (to nearest)."""
    e = math.floor(math.log2(abs(v)))
    scale = Fraction(2) ** (bits - 1 - e)
    return Fraction(round(v * scale)) / scale


def _atan_series(v: Fraction, terms: int = 200) -> Fraction:
    return sum(Fraction((-1) ** k) * v ** (2 * k + 1) / (2 * k + 1) for k in range(terms))


def constants() -> dict[str, float]:
    """The range-reduction and octant constants, each an exact float64, from exact rationals.

    ``PIO2_1``, ``PIO2_2``, ``PIO2_3`` hold 33 bits of π/2 each (``k·PIO2_i`` is exact for
    |k| < 2²⁰), and ``PIO2_4`` the next 53; the heads ``*_HI`` are π/2, π/4 (51 bits) and
    atan(½) rounded, the tails ``*_LO`` the rest rounded.
    """
    pio2, pio4, ath = PI / 2, PI / 4, _atan_series(Fraction(1, 2))
    p1 = _round_bits(pio2, 33)
    p2 = _round_bits(pio2 - p1, 33)
    p3 = _round_bits(pio2 - p1 - p2, 33)
    p4 = _round_bits(pio2 - p1 - p2 - p3, 53)
    out = {"TWO_OVER_PI": 2 / PI, "PIO2_1": p1, "PIO2_2": p2, "PIO2_3": p3, "PIO2_4": p4}
    for name, v, bits in (("PIO2", pio2, 53), ("PIO4", pio4, 51), ("ATAN_HALF", ath, 53)):
        hi = _round_bits(v, bits)
        out[name + "_HI"], out[name + "_LO"] = hi, v - hi
    return {k: float(v) for k, v in out.items()}


def main() -> None:
    for name, v in constants().items():
        print(f"{name} = _h(\"{v.hex()}\")  # {v!r}")
    for name, (f, z_max, degree) in FITS.items():
        # a hair beyond the nominal interval: the reduced argument's own rounding
        c, err = remez(f, z_max * (1 + 1e-6), degree)
        print(f"# {name}: degree {degree} in z on [0, {z_max:.6g}], Remez |E| = {err:.3g}, "
              f"after rounding to float64 {rounded_error(f, c, z_max):.3g}")
        for k, ck in enumerate(c.astype(np.float64)):
            print(f"{name[0]}{k} = _h(\"{float(ck).hex()}\")  # {float(ck):+.17e}  z^{k}")


if __name__ == "__main__":
    main()
