"""Second-order forward-mode jets (internal).

A jet ``(f, f', f'')`` carries a value with its first and second time derivatives. Pushing
the cluster trajectory's jets through the inverse kinematics gives robot positions,
velocities and accelerations exactly (to rounding): IK is written once, on jets, and the
plain IK is the jet IK with zero derivatives.
"""

from __future__ import annotations

import math

from ._fastmath import fatan2
from ._jit import kernel


@kernel(inline="always")
def jadd(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@kernel(inline="always")
def jsub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel(inline="always")
def jscale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


@kernel(inline="always")
def jmul(a, b):
    return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2])


@kernel(inline="always")
def jsin(a):
    s, c = math.sin(a[0]), math.cos(a[0])
    return (s, c * a[1], c * a[2] - s * a[1] * a[1])


@kernel(inline="always")
def jcos(a):
    s, c = math.sin(a[0]), math.cos(a[0])
    return (c, -s * a[1], -s * a[2] - c * a[1] * a[1])


@kernel(inline="always")
def jsqrt(a):
    s = math.sqrt(a[0])
    s1 = a[1] / (2.0 * s)
    return (s, s1, (a[2] - 2.0 * s1 * s1) / (2.0 * s))


@kernel(inline="always")
def jatan2(y, x):
    r2 = x[0] * x[0] + y[0] * y[0]
    d1 = (x[0] * y[1] - y[0] * x[1]) / r2
    d2 = (x[0] * y[2] - y[0] * x[2]) / r2 - d1 * 2.0 * (x[0] * x[1] + y[0] * y[1]) / r2
    return (fatan2(y[0], x[0]), d1, d2)
