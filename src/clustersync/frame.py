"""The ``frame`` cluster definition for any n ≥ 2 (formations spec §1.1): compiled kernels.

Cluster frame: origin at the centroid C, unit axes e_y = (sin θ_c, cos θ_c) from C towards
robot 1 and e_x = (cos θ_c, −sin θ_c). θ_c = atan2(x_1 − x_c, y_1 − y_c) is the spec's cluster
angle, **clockwise from +y** (controller spec §2.3), shared with the triangle and the pair.
Each robot's local coordinates are (a_i, b_i) = ((P_i − C)·e_x, (P_i − C)·e_y); robot 1 has
a_1 = 0, b_1 = d_1 = |P_1 − C| > 0, and the local coordinates sum to zero, so robot n's follow
from the others. Position cluster variables (2n values)::

    (x_c, y_c, θ_c, d_1, a_2, b_2, …, a_{n−1}, b_{n−1})

Every kernel here is O(n): each robot's reference velocity depends on the centroid, θ_c and
at most its own shape rates, except robot n, which takes the sum. The only singular set is
d_1 → 0 (robot 1 on the centroid). The public functions are in
:mod:`clustersync.kinematics` (``definition="frame"``).
"""

from __future__ import annotations

import math

from ._fastmath import fatan2
from ._jets import jadd, jcos, jmul, jscale, jsin, jsub
from ._jit import kernel
from .angles import wrap


@kernel(inline="always")
def centroid(X):
    """Mean of the robots' positions (x_c, y_c) (m) of one formation X (n, ≥ 2).

    Parameters
    ----------
    X : ndarray, shape (n, ≥ 2)
        Robot positions (m) in the first two columns.

    Returns
    -------
    (float, float)
    """
    n = X.shape[0]
    xc = 0.0
    yc = 0.0
    for i in range(n):
        xc += X[i, 0]
        yc += X[i, 1]
    return xc / n, yc / n


@kernel(inline="always")
def frame_fk_kernel(X, out):
    """Position cluster variables of one formation.

    Parameters
    ----------
    X : ndarray, shape (n, ≥ 2)
        Robot positions (m) in the first two columns (poses work).
    out : ndarray, shape (2n,)
        Receives (x_c, y_c, θ_c, d_1, a_2, b_2, …) (m, rad).
    """
    n = X.shape[0]
    xc, yc = centroid(X)
    ux, uy = X[0, 0] - xc, X[0, 1] - yc
    d1 = math.hypot(ux, uy)
    st, ct = ux / d1, uy / d1  # sin θ_c, cos θ_c without a trig call
    out[0] = xc
    out[1] = yc
    out[2] = wrap(fatan2(ux, uy))
    out[3] = d1
    for i in range(1, n - 1):
        dx, dy = X[i, 0] - xc, X[i, 1] - yc
        out[2 + 2 * i] = dx * ct - dy * st
        out[3 + 2 * i] = dx * st + dy * ct


@kernel(inline="always")
def frame_ik_jet_kernel(c0, c1, c2, pos, vel, acc):
    """Exact IK of one formation on jets.

    Parameters
    ----------
    c0, c1, c2 : ndarray, shape (2n,)
        Position cluster variables and their first and second time derivatives.
    pos, vel, acc : ndarray, shape (n, 2)
        Receive robot positions (m), velocities (m/s) and accelerations (m/s²).
    """
    n = pos.shape[0]
    xc = (c0[0], c1[0], c2[0])
    yc = (c0[1], c1[1], c2[1])
    th = (c0[2], c1[2], c2[2])
    st, ct = jsin(th), jcos(th)
    mst = jscale(st, -1.0)
    d1 = (c0[3], c1[3], c2[3])
    # robot 1: C + d1·e_y
    _store(0, jadd(xc, jmul(d1, st)), jadd(yc, jmul(d1, ct)), pos, vel, acc)
    sa = (0.0, 0.0, 0.0)  # Σ a_i and d1 + Σ b_i, for robot n
    sb = d1
    for i in range(1, n - 1):
        a = (c0[2 + 2 * i], c1[2 + 2 * i], c2[2 + 2 * i])
        b = (c0[3 + 2 * i], c1[3 + 2 * i], c2[3 + 2 * i])
        sa = jadd(sa, a)
        sb = jadd(sb, b)
        # C + a·e_x + b·e_y, e_x = (cos θ, −sin θ), e_y = (sin θ, cos θ)
        _store(i, jadd(xc, jadd(jmul(a, ct), jmul(b, st))),
               jadd(yc, jadd(jmul(a, mst), jmul(b, ct))), pos, vel, acc)
    _store(n - 1, jsub(xc, jadd(jmul(sa, ct), jmul(sb, st))),
           jsub(yc, jadd(jmul(sa, mst), jmul(sb, ct))), pos, vel, acc)


@kernel(inline="always")
def _store(i, x, y, pos, vel, acc):
    pos[i, 0], vel[i, 0], acc[i, 0] = x[0], x[1], x[2]
    pos[i, 1], vel[i, 1], acc[i, 1] = y[0], y[1], y[2]


@kernel(inline="always")
def frame_jinv_apply_kernel(c, u, vel):
    """ṙ = J⁻¹(c)·u in O(n), without forming J⁻¹.

    ∂P_i/∂C = I₂, ∂P_i/∂θ_c = b_i e_x − a_i e_y, ∂P_1/∂d_1 = e_y, ∂P_i/∂(a_i, b_i) =
    (e_x, e_y) and robot n takes minus the sum of the others' shape columns.

    Parameters
    ----------
    c : ndarray, shape (2n,)
        Position cluster variables where J⁻¹ is evaluated.
    u : ndarray, shape (2n,)
        Position-cluster rates (m/s, rad/s).
    vel : ndarray, shape (n, 2)
        Receives the robot velocities (m/s).
    """
    n = vel.shape[0]
    th = c[2]
    st, ct = math.sin(th), math.cos(th)
    ux, uy, uth, ud = u[0], u[1], u[2], u[3]
    d1 = c[3]
    # robot 1: a = 0, b = d1
    vel[0, 0] = ux + uth * d1 * ct + ud * st
    vel[0, 1] = uy - uth * d1 * st + ud * ct
    sa = 0.0
    sb = d1
    sua = 0.0
    sub = ud
    for i in range(1, n - 1):
        a, b = c[2 + 2 * i], c[3 + 2 * i]
        ua, ub = u[2 + 2 * i], u[3 + 2 * i]
        sa += a
        sb += b
        sua += ua
        sub += ub
        vel[i, 0] = ux + uth * (b * ct - a * st) + ua * ct + ub * st
        vel[i, 1] = uy + uth * (-b * st - a * ct) - ua * st + ub * ct
    # robot n: a_n = −Σa, b_n = −(d1 + Σb)
    an, bn = -sa, -sb
    vel[n - 1, 0] = ux + uth * (bn * ct - an * st) - sua * ct - sub * st
    vel[n - 1, 1] = uy + uth * (-bn * st - an * ct) + sua * st - sub * ct


@kernel(inline="always")
def frame_jinv_kernel(c, out):
    """Dense ∂(robot positions)/∂(position cluster variables).

    Parameters
    ----------
    c : ndarray, shape (2n,)
        Position cluster variables.
    out : ndarray, shape (2n, 2n)
        Receives the block: rows (x1, y1, …, xn, yn); columns (x_c, y_c, θ_c, d_1, a_2, …).
    """
    n = out.shape[0] // 2
    th = c[2]
    st, ct = math.sin(th), math.cos(th)
    out[:, :] = 0.0
    sa = 0.0
    sb = 0.0
    for i in range(n):
        if i == 0:
            a, b = 0.0, c[3]
        elif i < n - 1:
            a, b = c[2 + 2 * i], c[3 + 2 * i]
        else:
            a, b = -sa, -sb
        sa += a
        sb += b
        r = 2 * i
        out[r, 0] = 1.0
        out[r + 1, 1] = 1.0
        out[r, 2] = b * ct - a * st
        out[r + 1, 2] = -b * st - a * ct
    out[0, 3], out[1, 3] = st, ct
    rn = 2 * (n - 1)
    out[rn, 3], out[rn + 1, 3] = -st, -ct
    for i in range(1, n - 1):
        r, j = 2 * i, 2 + 2 * i
        out[r, j], out[r + 1, j] = ct, -st  # ∂P_i/∂a_i = e_x
        out[r, j + 1], out[r + 1, j + 1] = st, ct  # ∂P_i/∂b_i = e_y
        out[rn, j], out[rn + 1, j] = -ct, st
        out[rn, j + 1], out[rn + 1, j + 1] = -st, -ct


@kernel(inline="always")
def frame_jacobian_kernel(P, out):
    """Full Jacobian J = ∂c/∂r of one formation.

    Parameters
    ----------
    P : ndarray, shape (n, 3)
        Poses (m, m, rad).
    out : ndarray, shape (3n, 3n)
        Receives J: rows in cluster order (x_c, y_c, θ_c, φ_1…φ_n, d_1, a_2, b_2, …),
        columns (x1, y1, q1, …).
    """
    n = P.shape[0]
    out[:, :] = 0.0
    xc, yc = centroid(P)
    ux, uy = P[0, 0] - xc, P[0, 1] - yc
    d2 = ux * ux + uy * uy
    d1 = math.sqrt(d2)
    st, ct = ux / d1, uy / d1
    gx, gy = uy / d2, -ux / d2  # ∂θ_c/∂u
    inv = 1.0 / n
    for j in range(n):
        w = (1.0 if j == 0 else 0.0) - inv  # ∂u/∂P_j = w·I₂
        cx, cy = 3 * j, 3 * j + 1
        out[0, cx] = inv
        out[1, cy] = inv
        tx, ty = w * gx, w * gy  # ∂θ_c/∂P_j
        out[2, cx], out[2, cy] = tx, ty
        for i in range(n):
            out[3 + i, cx], out[3 + i, cy] = tx, ty
        r = n + 3  # d_1
        out[r, cx], out[r, cy] = w * st, w * ct
        for i in range(1, n - 1):
            dx, dy = P[i, 0] - xc, P[i, 1] - yc
            a = dx * ct - dy * st
            b = dx * st + dy * ct
            wi = (1.0 if i == j else 0.0) - inv
            ra = n + 2 + 2 * i
            # a_i = (P_i − C)·e_x(θ_c), ∂e_x/∂θ_c = −e_y; b_i alike with ∂e_y/∂θ_c = e_x
            out[ra, cx] = wi * ct - b * tx
            out[ra, cy] = -wi * st - b * ty
            out[ra + 1, cx] = wi * st + a * tx
            out[ra + 1, cy] = wi * ct + a * ty
    for i in range(n):
        out[3 + i, 3 * i + 2] = 1.0
