"""Angle helpers: every angle difference in clustersync goes through :func:`wrap_angle`.

Angles are radians inside the package. Degrees appear only at the edges (CLI, plots) and
only through an explicit conversion.
"""

from __future__ import annotations

import math

import numpy as np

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
    a = np.asarray(angle, dtype=np.float64)
    # :func:`wrap` in numpy, number for number (np.remainder is Python's floored modulo, as
    # numba's): no compiled ufunc to load at import (100 ms a process) or to compile cold
    with np.errstate(invalid="ignore"):
        r = math.pi - np.remainder(math.pi - a, TWO_PI)
        r = np.where(r <= -math.pi, r + TWO_PI, r)
        out = np.where((a > -math.pi) & (a <= math.pi), a, r)
    return float(out) if out.ndim == 0 else out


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


def yaw_to_quaternion(yaw: np.ndarray | float) -> tuple[np.ndarray | float, ...]:
    """Unit quaternion of a rotation by ``yaw`` about +z (REP-103: counter-clockwise from +x).

    The one yaw → quaternion conversion of the package (ROS messages, bags, MuJoCo bodies).

    Parameters
    ----------
    yaw : array_like or float
        Heading (rad), any shape.

    Returns
    -------
    tuple of (w, x, y, z)
        Components, each of the shape of ``yaw``: (cos(yaw/2), 0, 0, sin(yaw/2)). Order them
        as the consumer wants (ROS: x, y, z, w; MuJoCo: w, x, y, z).
    """
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    w, z = np.cos(half), np.sin(half)
    zero = np.zeros_like(half)
    if half.ndim == 0:
        return float(w), 0.0, 0.0, float(z)
    return w, zero, zero.copy(), z


def quaternion_to_yaw(w, x, y, z) -> np.ndarray | float:
    """Heading of a quaternion: the yaw of its z-y-x Euler decomposition (rad, in (−π, π]).

    The one quaternion → yaw conversion of the package; correct for tilted bodies too (the
    yaw of the z-y-x decomposition, not 2·atan2(z, w), which holds only for pure yaw).

    Parameters
    ----------
    w, x, y, z : array_like or float
        Quaternion components (need not be normalised), broadcastable.

    Returns
    -------
    ndarray or float
        atan2(2(wz + xy), 1 − 2(y² + z²)) scaled by the norm, wrapped to (−π, π].
    """
    w, x, y, z = (np.asarray(a, dtype=np.float64) for a in (w, x, y, z))
    n2 = w * w + x * x + y * y + z * z
    yaw = np.arctan2(2.0 * (w * z + x * y), n2 - 2.0 * (y * y + z * z))
    return wrap_angle(yaw)
