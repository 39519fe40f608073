"""Angle helpers: every angle difference in clustersync goes through :func:`wrap_angle`.

Angles are radians inside the package. Degrees appear only at the edges (CLI, plots) and
only through an explicit conversion.
"""

from __future__ import annotations

import math

import numpy as np
from numba import vectorize

from ._jit import kernel

TWO_PI = 2.0 * math.pi


@kernel(inline="always")
def wrap(a: float) -> float:
    """Wrap a scalar angle to (-pi, pi] (numba kernel; use :func:`wrap_angle` from Python)."""
    if -math.pi < a <= math.pi:  # the common case: no modulo (and no rounding) needed
        return a
    r = math.pi - ((math.pi - a) % TWO_PI)
    if r <= -math.pi:  # rounding of the modulo can land exactly on -pi
        r += TWO_PI
    return r


@vectorize(["float64(float64)"], cache=True)
def _wrap_ufunc(a):  # pragma: no cover - compiled
    return wrap(a)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to the half-open interval (-pi, pi].

    Parameters
    ----------
    angle : array_like or float
        Angles in radians, any shape.

    Returns
    -------
    ndarray or float
        ``angle + 2*pi*k`` for the integer ``k`` that puts it in (-pi, pi]; same shape.
        pi maps to pi and -pi maps to pi.
    """
    out = _wrap_ufunc(np.asarray(angle, dtype=np.float64))
    return float(out) if np.ndim(out) == 0 else out


def angle_difference(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """Signed angle from ``b`` to ``a``: ``wrap_angle(a - b)``.

    Parameters
    ----------
    a, b : array_like or float
        Angles in radians, broadcastable.

    Returns
    -------
    ndarray or float
        a − b wrapped to (-pi, pi] (rad).
    """
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
