"""Cluster-space kinematics of n-robot formations (spec §2.3–2.6, formations spec §1).

A *cluster definition* maps robot poses r = (x_1, y_1, q_1, …, x_n, y_n, q_n) to the cluster
vector c, shape ``(..., 3n)``::

    (x_c, y_c, θ_c, φ_1 … φ_n, s_1 … s_{2n−3})

with (x_c, y_c) the centroid, φ_i = q_i + θ_c each robot's heading relative to the cluster
frame and s the 2n − 3 shape variables of the definition:

* ``"triangle"`` (n = 3, the paper's; the default for n = 3): s = (p, q, β_c), p = |P1 − P2|,
  q = |P3 − P1|, β_c the shape angle at robot 1;
* ``"pair"`` (n = 2, the default for n = 2): s = (d), half the distance between the robots;
* ``"frame"`` (any n ≥ 2, the default for n ≥ 4): s = (d_1, a_2, b_2, …, a_{n−1}, b_{n−1}),
  the local coordinates in the cluster frame (:mod:`clustersync.frame`). For n = 2 it
  is the pair; for n = 3 it describes the same robots as the triangle with other shape
  variables.

All three share x_c, y_c, θ_c and φ_i, so centroid, orientation and heading errors mean the
same in each. The *position* cluster variables (x_c, y_c, θ_c, s) — 2n values — are the
controlled ones (spec §2.8); :func:`position_index` locates them in c.

**θ_c convention (spec §2.3).** θ_c = atan2(x1 − x_c, y1 − y_c) is measured from +y towards
+x, i.e. *clockwise*; θ_c = 0 when robot 1 is due "north" of the centroid. It is the spec's
(Mas–Kitts) convention and differs from the robots' REP-103 headings q_i (counter-clockwise
from +x). The cluster frame's counter-clockwise rotation angle is −θ_c.

**Shape angle.** By default β_c is signed, β_c = atan2(v2 × v3, v2 · v3) ∈ (−π, π] with
v2 = P2 − P1 and v3 = P3 − P1: positive for counter-clockwise order 1→2→3, negative for
clockwise, so one formula set covers both. ``signed_beta=False`` gives the paper's unsigned
β ∈ [0, π] and refuses clockwise formations (:class:`~clustersync.errors.ChiralityError`),
because the unsigned IK cannot tell a clockwise triangle from its mirror image.

The inverse kinematics is the exact one (spec §2.4), not the β/2 approximation, and is
written once on second-order jets so it also yields the robots' desired velocities and
accelerations. Jacobians are in closed form (§2.5); det J = 1/(pq) for the triangle.

All functions accept any leading batch axes and loop in compiled code.
"""

from __future__ import annotations

import math

import numpy as np

from ._fastmath import fatan2
from ._jets import jadd, jatan2, jcos, jmul, jscale, jsin, jsqrt, jsub
from ._jit import kernel
from ._validate import as_cluster, as_poses
from .angles import wrap
from .cluster_layout import (  # noqa: F401 - the layout of c, re-exported
    CLUSTER_NAMES,
    DEF_FRAME,
    DEF_PAIR,
    DEF_TRIANGLE,
    DEFINITIONS,
    PHI_INDEX,
    POSITION_INDEX,
    cluster_names,
    default_definition,
    definition_code,
    phi_index,
    position_index,
    shape_names,
)
from .errors import ChiralityError, RangeError, ShapeError, SingularFormationError
from .frame import (
    frame_fk_kernel,
    frame_ik_jet_kernel,
    frame_jacobian_kernel,
    frame_jinv_apply_kernel,
    frame_jinv_kernel,
)
from .gains import check_robot_count


def kernel_code(code: int) -> np.integer:
    """A definition code as the kernels take it: its integer type says whether the frame
    kernels can be called.

    ``int64`` for :data:`DEF_FRAME`, ``int32`` for the closed forms (triangle, pair). A
    kernel compiled for an ``int32`` code does not type, compile or link the frame
    definition's kernels (:func:`_frames_only`), which a triangle run never calls: about
    1 s of a cold start. Arrays of codes follow the same rule
    (:func:`clustersync.controllers.stack_params`).

    Parameters
    ----------
    code : int
        :data:`DEF_TRIANGLE`, :data:`DEF_PAIR` or :data:`DEF_FRAME`.

    Returns
    -------
    numpy.int32 or numpy.int64
    """
    return np.int64(code) if code == DEF_FRAME else np.int32(code)


def _closed_form_only(defn) -> bool:
    """Whether a definition code's numba type is :func:`kernel_code`'s int32 (no frame run)."""
    from numba.core import types

    return isinstance(defn, types.Integer) and defn.bitwidth == 32


def _frames_only(frame_kernel):
    """``call(defn, *args)``: ``frame_kernel(*args)`` inside a kernel, typed and compiled only
    when ``defn``'s type admits the frame definition (see :func:`kernel_code`); nothing for an
    ``int32`` code, whose branch to it is never taken. Inlined into the caller (numba's IR
    inlining; a call would pack and reference-count its array arguments), hence the fixed
    arity of ``frame_kernel`` (2, 3 or 6 arguments): numba does not inline star-arguments."""
    import inspect

    from numba.extending import overload

    arity = len(inspect.signature(frame_kernel.py_func).parameters)
    if arity not in (2, 3, 6):
        raise TypeError(f"_frames_only: {frame_kernel.py_func.__name__} takes {arity} "
                        "arguments; 2, 3 or 6 are implemented")

    def call(defn, a, b, c=None, d=None, e=None, f=None):  # pragma: no cover - kernel only
        raise NotImplementedError("kernel only")

    @overload(call, inline="always")
    def _call(defn, a, b, c=None, d=None, e=None, f=None):
        if _closed_form_only(defn):
            return lambda defn, a, b, c=None, d=None, e=None, f=None: None
        if arity == 2:
            return lambda defn, a, b, c=None, d=None, e=None, f=None: frame_kernel(a, b)
        if arity == 3:
            return lambda defn, a, b, c=None, d=None, e=None, f=None: frame_kernel(a, b, c)
        return lambda defn, a, b, c=None, d=None, e=None, f=None: frame_kernel(a, b, c, d, e,
                                                                               f)

    return call


_frame_fk = _frames_only(frame_fk_kernel)
_frame_ik_jet = _frames_only(frame_ik_jet_kernel)
_frame_jinv = _frames_only(frame_jinv_kernel)
_frame_jinv_apply = _frames_only(frame_jinv_apply_kernel)
_frame_jacobian = _frames_only(frame_jacobian_kernel)


_COINCIDENT_TOL = 1e-9  # m; below this two robots are "the same point"


# ---------------------------------------------------------------------------------------
# kernels on one formation. ``X`` is (n, >=2): poses or bare positions.

@kernel(inline="always")
def fk_position_kernel(X, defn, out, trig):
    """Position cluster variables of one formation (kernel).

    Parameters
    ----------
    X : ndarray, shape (n, ≥ 2)
        Robot positions (m) in the first two columns.
    defn : int
        Cluster definition code (:data:`DEF_TRIANGLE`, :data:`DEF_PAIR`, :data:`DEF_FRAME`).
    out : ndarray, shape (2n,)
        Receives (x_c, y_c, θ_c, shape).
    trig : ndarray, shape (4,)
        Receives (sin θ_c, cos θ_c, sin β_c, cos β_c) of the triangle (the first two of
        the pair; nothing for the frame definition), from the positions by division, as
        :func:`jinv_position_kernel` takes them: J⁻¹ at this c then needs no sin or cos.
        Always an array (one compiled specialisation; the division costs less).
    """
    if defn == DEF_FRAME:
        _frame_fk(defn, X, out)
    elif defn == DEF_TRIANGLE:
        x1, y1, x2, y2, x3, y3 = X[0, 0], X[0, 1], X[1, 0], X[1, 1], X[2, 0], X[2, 1]
        xc = (x1 + x2 + x3) / 3.0
        yc = (y1 + y2 + y3) / 3.0
        ax, ay, bx, by = x2 - x1, y2 - y1, x3 - x1, y3 - y1
        ux, uy = x1 - xc, y1 - yc
        cross, dot = ax * by - ay * bx, ax * bx + ay * by
        out[0] = xc
        out[1] = yc
        out[2] = wrap(fatan2(ux, uy))
        out[3] = math.sqrt(ax * ax + ay * ay)
        out[4] = math.sqrt(bx * bx + by * by)
        out[5] = wrap(fatan2(cross, dot))
        _unit(ux, uy, math.sqrt(ux * ux + uy * uy), trig, 0)
        _unit(cross, dot, out[3] * out[4], trig, 2)
    else:
        x1, y1, x2, y2 = X[0, 0], X[0, 1], X[1, 0], X[1, 1]
        out[0] = 0.5 * (x1 + x2)
        out[1] = 0.5 * (y1 + y2)
        ux, uy = x1 - x2, y1 - y2
        dist = math.sqrt(ux * ux + uy * uy)  # not hypot: a slow libm call
        out[2] = wrap(fatan2(ux, uy))
        out[3] = 0.5 * dist
        _unit(ux, uy, dist, trig, 0)


@kernel(inline="always")
def _unit(y, x, r, trig, j):
    """trig[j], trig[j + 1] = sin, cos of atan2(y, x), r = |(x, y)|: (0, 1) where r = 0, as
    atan2(0, 0) = 0 gives; NaN stays NaN."""
    if r > 0:
        trig[j] = y / r
        trig[j + 1] = x / r
    elif r == 0:
        trig[j] = 0.0
        trig[j + 1] = 1.0
    else:  # a non-finite pose: its trig says so too
        trig[j] = math.nan
        trig[j + 1] = math.nan


@kernel
def fk_kernel(P, defn, out):
    """Full cluster vector of one formation (kernel).

    Parameters
    ----------
    P : ndarray, shape (n, 3)
        Poses (m, m, rad).
    defn : int
        Cluster definition code.
    out : ndarray, shape (3n,)
        Receives c.
    """
    n = P.shape[0]
    pos = np.empty(2 * n)
    fk_position_kernel(P, defn, pos, np.empty(4))
    th = pos[2]
    out[0], out[1], out[2] = pos[0], pos[1], th
    for i in range(n):
        out[3 + i] = wrap(P[i, 2] + th)
    for j in range(3, 2 * n):
        out[n + j] = pos[j]


@kernel(inline="always")
def ik_jet_kernel(c0, c1, c2, defn, pos, vel, acc):
    """Exact IK of one formation on jets (kernel).

    Parameters
    ----------
    c0, c1, c2 : ndarray, shape (2n,)
        Position cluster variables and their first and second time derivatives.
    defn : int
        Cluster definition code.
    pos, vel, acc : ndarray, shape (n, 2)
        Receive robot positions (m), velocities (m/s) and accelerations (m/s²).
    """
    if defn == DEF_FRAME:
        _frame_ik_jet(defn, c0, c1, c2, pos, vel, acc)
        return
    xc = (c0[0], c1[0], c2[0])
    yc = (c0[1], c1[1], c2[1])
    th = (c0[2], c1[2], c2[2])
    st, ct = jsin(th), jcos(th)
    if defn == DEF_TRIANGLE:
        p = (c0[3], c1[3], c2[3])
        q = (c0[4], c1[4], c2[4])
        b = (c0[5], c1[5], c2[5])
        sb, cb = jsin(b), jcos(b)
        pcb, qcb = jmul(p, cb), jmul(q, cb)
        r2 = jadd(jadd(jmul(p, p), jmul(q, q)), jscale(jmul(p, qcb), 2.0))
        R3 = jscale(jsqrt(r2), 1.0 / 3.0)
        a2 = jatan2(jmul(q, sb), jadd(p, qcb))
        a3 = jatan2(jmul(p, sb), jadd(q, pcb))
        x1 = jadd(xc, jmul(R3, st))
        y1 = jadd(yc, jmul(R3, ct))
        t2, t3 = jadd(th, a2), jsub(th, a3)
        pts = (x1, y1,
               jsub(x1, jmul(p, jsin(t2))), jsub(y1, jmul(p, jcos(t2))),
               jsub(x1, jmul(q, jsin(t3))), jsub(y1, jmul(q, jcos(t3))))
    else:
        d = (c0[3], c1[3], c2[3])
        dx, dy = jmul(d, st), jmul(d, ct)
        pts = (jadd(xc, dx), jadd(yc, dy), jsub(xc, dx), jsub(yc, dy),
               xc, yc)  # last pair unused for n = 2
    n = pos.shape[0]
    for i in range(n):
        for k in range(2):
            j = pts[2 * i + k]
            pos[i, k] = j[0]
            vel[i, k] = j[1]
            acc[i, k] = j[2]


@kernel(inline="always")
def _closed_jinv_apply(c, defn, u, vel, sth, cth, sb, cb):
    """ṙ = J⁻¹(c)·u of the triangle or the pair, in closed form (kernel).

    The only implementation of their J⁻¹: :func:`jinv_position_kernel` applies it to the
    unit vectors. (sth, cth) are sin and cos of θ_c, (sb, cb) of the triangle's β_c.
    """
    th_rate = u[2]
    if defn == DEF_PAIR:
        d = c[3]
        ax = d * cth * th_rate + sth * u[3]
        ay = -d * sth * th_rate + cth * u[3]
        vel[0, 0], vel[0, 1] = u[0] + ax, u[1] + ay
        vel[1, 0], vel[1, 1] = u[0] - ax, u[1] - ay
        return
    p, q = c[3], c[4]
    R = math.sqrt(p * p + q * q + 2.0 * p * q * cb)
    inv_R = 1.0 / R  # one division: they are long-latency instructions
    inv_R2 = inv_R * inv_R
    # ∂R/∂(p, q, β) and ∂a2/∂(p, q, β), ∂a3/∂(p, q, β) (a2, a3: the triangle's angles at
    # robot 1 between the median and the sides p and q)
    g = ((p + q * cb) * u[3] + (q + p * cb) * u[4] - p * q * sb * u[5]) * inv_R
    da2 = (-q * sb * u[3] + p * sb * u[4] + q * (q + p * cb) * u[5]) * inv_R2
    da3 = (q * sb * u[3] - p * sb * u[4] + p * (p + q * cb) * u[5]) * inv_R2
    # a2 = atan2(q sin β, p + q cos β) and a3 = atan2(p sin β, q + p cos β) have the
    # hypotenuse R, so sin(θ_c ± a) follows by angle addition: no atan2, sin or cos here
    ca2, sa2 = (p + q * cb) * inv_R, q * sb * inv_R
    ca3, sa3 = (q + p * cb) * inv_R, p * sb * inv_R
    s2, k2 = sth * ca2 + cth * sa2, cth * ca2 - sth * sa2  # sin, cos of θ_c + a2
    s3, k3 = sth * ca3 - cth * sa3, cth * ca3 + sth * sa3  # sin, cos of θ_c − a3
    r3 = R / 3.0
    x1 = u[0] + r3 * cth * th_rate + sth / 3.0 * g
    y1 = u[1] - r3 * sth * th_rate + cth / 3.0 * g
    h2, h3 = th_rate + da2, th_rate - da3
    vel[0, 0], vel[0, 1] = x1, y1
    vel[1, 0], vel[1, 1] = x1 - p * k2 * h2 - s2 * u[3], y1 + p * s2 * h2 - k2 * u[3]
    vel[2, 0], vel[2, 1] = x1 - q * k3 * h3 - s3 * u[4], y1 + q * s3 * h3 - k3 * u[4]


@kernel(inline="always")
def _closed_trig(c, defn, trig):
    """(sin θ_c, cos θ_c, sin β_c, cos β_c): from ``trig`` when given, else from ``c``."""
    if trig is not None:
        return trig[0], trig[1], trig[2], trig[3]
    sth, cth = math.sin(c[2]), math.cos(c[2])
    if defn == DEF_PAIR:
        return sth, cth, 0.0, 1.0
    return sth, cth, math.sin(c[5]), math.cos(c[5])


@kernel(inline="always")
def jinv_position_kernel(c, defn, out, trig=None):
    """Closed-form ∂(robot positions)/∂(position cluster variables) (kernel).

    Parameters
    ----------
    c : ndarray, shape (2n,)
        Position cluster variables.
    defn : int
        Cluster definition code.
    out : ndarray, shape (2n, 2n)
        Receives the block: rows (x1, y1, x2, y2, …); columns the position cluster
        variables, e.g. (x_c, y_c, θ_c, p, q, β_c) for the triangle.
    trig : ndarray, shape (4,), optional
        (sin θ_c, cos θ_c, sin β_c, cos β_c) of this ``c``, as :func:`fk_position_kernel`
        leaves them; computed from ``c`` when omitted.
    """
    if defn == DEF_FRAME:
        _frame_jinv(defn, c, out)
        return
    m = c.shape[0]
    sth, cth, sb, cb = _closed_trig(c, defn, trig)
    unit = np.zeros(m)
    vel = np.empty((m // 2, 2))
    for j in range(m):  # column j is J⁻¹ applied to the j-th unit vector
        unit[j] = 1.0
        _closed_jinv_apply(c, defn, unit, vel, sth, cth, sb, cb)
        unit[j] = 0.0
        for r in range(m):
            out[r, j] = vel[r // 2, r % 2]


@kernel(inline="always")
def jinv_apply_kernel(c, defn, u, vel, trig=None):
    """ṙ = J⁻¹(c)·u: robot velocities from position-cluster rates (kernel).

    O(n), in closed form for every definition: no matrix is formed.

    Parameters
    ----------
    c : ndarray, shape (2n,)
        Position cluster variables where J⁻¹ is evaluated.
    defn : int
        Cluster definition code.
    u : ndarray, shape (2n,)
        Position-cluster rates.
    vel : ndarray, shape (n, 2)
        Receives the robot velocities (m/s).
    trig : ndarray, shape (4,), optional
        As :func:`jinv_position_kernel`.
    """
    if defn == DEF_FRAME:
        _frame_jinv_apply(defn, c, u, vel)
        return
    sth, cth, sb, cb = _closed_trig(c, defn, trig)
    _closed_jinv_apply(c, defn, u, vel, sth, cth, sb, cb)


@kernel
def _jacobian_kernel(P, defn, out):
    """Full J = ∂c/∂r (3n, 3n) of one formation; rows c order, columns (x1, y1, q1, ...)."""
    if defn == DEF_FRAME:
        _frame_jacobian(defn, P, out)
        return
    out[:, :] = 0.0
    if defn == DEF_TRIANGLE:
        x1, y1 = P[0, 0], P[0, 1]
        ax, ay = P[1, 0] - x1, P[1, 1] - y1
        bx, by = P[2, 0] - x1, P[2, 1] - y1
        xc = (x1 + P[1, 0] + P[2, 0]) / 3.0
        yc = (y1 + P[1, 1] + P[2, 1]) / 3.0
        rho = math.hypot(x1 - xc, y1 - yc)  # = R/3, robot 1 to centroid
        c_, s_ = (y1 - yc) / rho, (x1 - xc) / rho  # cos θ_c, sin θ_c
        gx, gy = c_ / rho / 3.0, -s_ / rho / 3.0  # ∂θ_c/∂x_j, ∂θ_c/∂y_j for j = 2, 3, negated
        p2, q2 = ax * ax + ay * ay, bx * bx + by * by
        p, q = math.sqrt(p2), math.sqrt(q2)
        for i in range(3):
            out[0, 3 * i] = 1.0 / 3.0
            out[1, 3 * i + 1] = 1.0 / 3.0
        trow = ((2.0 * gx, 2.0 * gy), (-gx, -gy), (-gx, -gy))
        for i in range(3):
            for r in range(2, 6):
                out[r, 3 * i] = trow[i][0]
                out[r, 3 * i + 1] = trow[i][1]
            out[3 + i, 3 * i + 2] = 1.0
        out[6, 0], out[6, 1], out[6, 3], out[6, 4] = -ax / p, -ay / p, ax / p, ay / p
        out[7, 0], out[7, 1], out[7, 6], out[7, 7] = -bx / q, -by / q, bx / q, by / q
        out[8, 3], out[8, 4] = ay / p2, -ax / p2
        out[8, 6], out[8, 7] = -by / q2, bx / q2
        out[8, 0], out[8, 1] = -(out[8, 3] + out[8, 6]), -(out[8, 4] + out[8, 7])
    else:
        ux, uy = P[0, 0] - P[1, 0], P[0, 1] - P[1, 1]
        dist = math.hypot(ux, uy)
        ux, uy = ux / dist, uy / dist  # (sin θ_c, cos θ_c)
        gx, gy = uy / dist, -ux / dist  # ∂θ_c/∂(x1, y1)
        for i, sg in ((0, 1.0), (1, -1.0)):
            out[0, 3 * i] = 0.5
            out[1, 3 * i + 1] = 0.5
            for r in (2, 3, 4):
                out[r, 3 * i] = sg * gx
                out[r, 3 * i + 1] = sg * gy
            out[3 + i, 3 * i + 2] = 1.0
            out[5, 3 * i] = sg * 0.5 * ux
            out[5, 3 * i + 1] = sg * 0.5 * uy


# ---------------------------------------------------------------------------------------
# batch loops

@kernel
def _fk_batch(P, defn, out):
    for b in range(P.shape[0]):
        fk_kernel(P[b], defn, out[b])


@kernel
def _ik_batch(c, defn, pos_idx, phi_idx, out):
    n = out.shape[1]
    m = pos_idx.shape[0]
    c0 = np.empty(m)
    zero = np.zeros(m)
    pos = np.empty((n, 2))
    scratch = np.empty((n, 2))
    for b in range(c.shape[0]):
        for k in range(m):
            c0[k] = c[b, pos_idx[k]]
        ik_jet_kernel(c0, zero, zero, defn, pos, scratch, scratch)
        for i in range(n):
            out[b, i, 0] = pos[i, 0]
            out[b, i, 1] = pos[i, 1]
            out[b, i, 2] = wrap(c[b, phi_idx[i]] - c[b, 2])


@kernel
def _ik_jet_batch(c0, c1, c2, defn, pos, vel, acc):
    for b in range(c0.shape[0]):
        ik_jet_kernel(c0[b], c1[b], c2[b], defn, pos[b], vel[b], acc[b])


@kernel
def _jacobian_batch(P, defn, out):
    for b in range(P.shape[0]):
        _jacobian_kernel(P[b], defn, out[b])


@kernel
def _jinv_batch(c, defn, pos_idx, phi_idx, out):
    n = phi_idx.shape[0]
    m = pos_idx.shape[0]
    blk = np.empty((m, m))
    cp = np.empty(m)
    for b in range(c.shape[0]):
        for k in range(m):
            cp[k] = c[b, pos_idx[k]]
        jinv_position_kernel(cp, defn, blk)
        out[b, :, :] = 0.0
        for i in range(n):
            for k in range(2):
                for j in range(m):
                    out[b, 3 * i + k, pos_idx[j]] = blk[2 * i + k, j]
            out[b, 3 * i + 2, phi_idx[i]] = 1.0
            out[b, 3 * i + 2, 2] = -1.0


# ---------------------------------------------------------------------------------------
# public API

def pair_distances(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest robot-to-robot distance of each formation and the pair that has it.

    Parameters
    ----------
    positions : ndarray, shape (..., n, ≥ 2)
        Robot positions (m) in the first two columns.

    Returns
    -------
    distance : ndarray, shape (...)
        min over pairs i < j of ‖P_i − P_j‖ (m).
    pair : ndarray of int, shape (..., 2)
        The 0-based (i, j), i < j, of that pair.
    """
    xy = np.asarray(positions, dtype=np.float64)[..., :2]
    n = xy.shape[-2]
    diff = xy[..., :, None, :] - xy[..., None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    dist[..., np.arange(n), np.arange(n)] = np.inf
    flat = dist.reshape(*dist.shape[:-2], n * n)
    k = np.argmin(flat, axis=-1)
    i, j = np.divmod(k, n)
    return (np.take_along_axis(flat, k[..., None], -1)[..., 0],
            np.stack([np.minimum(i, j), np.maximum(i, j)], axis=-1))



def _check_configuration(poses: np.ndarray, code: int, signed_beta: bool, name: str) -> None:
    """Raise on coincident robots, robot 1 at the centroid, or CW order with unsigned β."""
    xy = poses[..., :2]
    n = poses.shape[-2]
    if xy.size:
        dist, pair = pair_distances(xy)
        if np.any(dist < _COINCIDENT_TOL):
            idx = np.unravel_index(int(np.argmin(dist)), dist.shape)
            i, j = (int(v) for v in pair[idx])
            raise SingularFormationError(
                f"{name}: robots {i + 1} and {j + 1} coincide (distance "
                f"{float(dist[idx]):.3g} m at batch index {idx}); cluster variables are "
                "undefined for coincident robots"
            )
    if n >= 3:
        rho = np.linalg.norm(xy[..., 0, :] - xy.mean(axis=-2), axis=-1)
        if np.any(rho < _COINCIDENT_TOL):
            idx = np.unravel_index(int(np.argmin(rho)), rho.shape)
            where = "midpoint of robots 2 and 3" if n == 3 else "mean of the others"
            raise SingularFormationError(
                f"{name}: robot 1 lies on the centroid ({where}) at batch index {idx}; θ_c "
                "is undefined there (spec §2.6)"
            )
    if code == DEF_TRIANGLE and not signed_beta:
        v2 = xy[..., 1, :] - xy[..., 0, :]
        v3 = xy[..., 2, :] - xy[..., 0, :]
        cross = v2[..., 0] * v3[..., 1] - v2[..., 1] * v3[..., 0]
        if np.any(cross < 0):
            idx = np.unravel_index(int(np.argmin(cross)), cross.shape)
            raise ChiralityError(
                f"{name}: robots are in clockwise order 1→2→3 at batch index {idx}, but "
                "signed_beta=False (the paper's unsigned β) only describes "
                "counter-clockwise formations; renumber the robots or use signed_beta=True"
            )


def _flat_poses(poses, name: str, definition: str | None,
                signed_beta: bool) -> tuple[np.ndarray, tuple[int, ...], int]:
    P = as_poses(poses, name)
    code = definition_code(P.shape[-2], definition)
    _check_configuration(P, code, signed_beta, name)
    return P.reshape(-1, P.shape[-2], 3), P.shape[:-2], code


def cluster_forward(poses: np.ndarray, *, definition: str | None = None,
                    signed_beta: bool = True) -> np.ndarray:
    """Forward kinematics c = FK(r) (spec §2.3, formations §1).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        (x, y, q) per robot in m, m, rad; 2 ≤ n ≤ 50; q counter-clockwise from +x.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; default ``triangle`` for n = 3, ``pair`` for n = 2, ``frame``
        otherwise.
    signed_beta : bool
        Signed shape angle β_c ∈ (−π, π] (default). With False the paper's unsigned
        β ∈ [0, π] is returned and clockwise formations are refused (triangle only).

    Returns
    -------
    ndarray, shape (..., 3n)
        (x_c, y_c, θ_c, φ_1 … φ_n, shape) in m and rad, angles wrapped to (−π, π]: shape
        (p, q, β_c), (d) or (d_1, a_2, b_2, …) (:func:`cluster_names`). θ_c is clockwise
        from +y (spec §2.3).

    Raises
    ------
    ShapeError, RangeError
        Wrong shape, NaN/inf in ``poses``, or a definition that does not fit n.
    SingularFormationError
        Two robots coincide, or (n ≥ 3) robot 1 is on the centroid.
    ChiralityError
        ``signed_beta=False`` and the robots are in clockwise order.

    Examples
    --------
    >>> import numpy as np, clustersync as cs
    >>> c = cs.cluster_forward([[0.0, 1.0, 0.0], [-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    >>> np.round(c[[0, 1, 2, 6, 7]], 3).tolist()
    [0.0, 0.333, 0.0, 1.118, 1.118]
    """
    P, batch, code = _flat_poses(poses, "poses", definition, signed_beta)
    n = P.shape[1]
    out = np.empty((P.shape[0], 3 * n))
    _fk_batch(P, kernel_code(code), out)
    return out.reshape(*batch, 3 * n)


def _count(c: np.ndarray, name: str) -> int:
    """Robot count of cluster vectors (..., 3n)."""
    size = c.shape[-1]
    if size % 3 or not 2 <= size // 3:
        raise ShapeError(f"{name}: expected cluster vectors of shape (..., 3n), got shape "
                         f"{c.shape}")
    return check_robot_count(size // 3)


def _check_cluster(c: np.ndarray, name: str, code: int, signed_beta: bool) -> None:
    """Validate the shape variables of cluster vectors (..., 3n) of definition ``code``."""
    n = c.shape[-1] // 3
    s0 = 3 + n  # first shape variable
    if code == DEF_TRIANGLE:
        for k, var in ((6, "p"), (7, "q")):
            if np.any(c[..., k] <= 0):
                raise RangeError(f"{name}[..., {k}] ({var}): expected a distance in (0, inf) m, "
                                 f"got {float(np.min(c[..., k]))!r}")
        beta = c[..., 8]
        lo = -np.pi if signed_beta else 0.0
        if np.any((beta < lo) | (beta > np.pi)):
            bad = float(beta[(beta < lo) | (beta > np.pi)].ravel()[0])
            raise (RangeError if signed_beta else ChiralityError)(
                f"{name}[..., 8] (beta_c): expected a shape angle in "
                f"{'[-pi, pi]' if signed_beta else '[0, pi] (signed_beta=False)'}, got {bad!r}"
            )
        R2 = c[..., 6] ** 2 + c[..., 7] ** 2 + 2 * c[..., 6] * c[..., 7] * np.cos(beta)
        if np.any(R2 < _COINCIDENT_TOL**2):
            raise SingularFormationError(
                f"{name}: p = q and beta_c = ±pi put robot 1 on the centroid; θ_c is "
                "undefined there (spec §2.6)"
            )
    elif np.any(c[..., s0] <= 0):
        var = "d" if code == DEF_PAIR else "d_1"
        what = "a half-distance" if code == DEF_PAIR else "robot 1's distance to the centroid"
        raise RangeError(f"{name}[..., {s0}] ({var}): expected {what} in (0, inf) m, "
                         f"got {float(np.min(c[..., s0]))!r}")


def _cluster_input(c, name: str, definition: str | None,
                   signed_beta: bool) -> tuple[np.ndarray, int, int]:
    c = as_cluster(c, name)
    n = _count(c, name)
    code = definition_code(n, definition)
    _check_cluster(c, name, code, signed_beta)
    return c, n, code


def cluster_inverse(c: np.ndarray, *, definition: str | None = None,
                    signed_beta: bool = True) -> np.ndarray:
    """Exact inverse kinematics r = IK(c) (spec §2.4, formations §1.1).

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors as returned by :func:`cluster_forward`.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition of ``c``; the default as in :func:`cluster_forward`.
    signed_beta : bool
        With True (default) a negative β_c gives the clockwise (mirror) formation; with False
        β_c must lie in [0, π].

    Returns
    -------
    ndarray, shape (..., n, 3)
        Robot poses (x, y, q): m, m, rad; q_i = wrap(φ_i − θ_c).

    Raises
    ------
    RangeError
        p, q, d or d_1 ≤ 0, or β_c outside its range; NaN/inf.
    ChiralityError
        β_c < 0 with ``signed_beta=False``.
    SingularFormationError
        p = q with β_c = ±π (robot 1 on the centroid).
    """
    c, n, code = _cluster_input(c, "c", definition, signed_beta)
    flat = c.reshape(-1, 3 * n)
    out = np.empty((flat.shape[0], n, 3))
    _ik_batch(flat, kernel_code(code), np.array(POSITION_INDEX[n]), np.array(PHI_INDEX[n]),
              out)
    return out.reshape(*c.shape[:-1], n, 3)


def cluster_jacobian(poses: np.ndarray, *, definition: str | None = None,
                     signed_beta: bool = True) -> np.ndarray:
    """Closed-form Jacobian J(r) = ∂c/∂r (spec §2.5, formations §1.1).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Robot poses (m, m, rad).
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; the default as in :func:`cluster_forward`.
    signed_beta : bool
        As in :func:`cluster_forward` (the formulas are the same for CCW formations).

    Returns
    -------
    ndarray, shape (..., 3n, 3n)
        Rows in cluster order (see :func:`cluster_forward`), columns
        (x1, y1, q1, x2, y2, q2, …). det J = 1/(pq) for the triangle.
    """
    P, batch, code = _flat_poses(poses, "poses", definition, signed_beta)
    n = P.shape[1]
    out = np.empty((P.shape[0], 3 * n, 3 * n))
    _jacobian_batch(P, kernel_code(code), out)
    return out.reshape(*batch, 3 * n, 3 * n)


def cluster_jacobian_inverse(c: np.ndarray, *, definition: str | None = None,
                             signed_beta: bool = True) -> np.ndarray:
    """Closed-form inverse Jacobian J⁻¹(c) = ∂IK/∂c (spec §2.5, formations §1.1).

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition of ``c``; the default as in :func:`cluster_forward`.
    signed_beta : bool
        As in :func:`cluster_inverse`.

    Returns
    -------
    ndarray, shape (..., 3n, 3n)
        Rows (x1, y1, q1, ...), columns in cluster order; J(IK(c)) · J⁻¹(c) = I.
    """
    c, n, code = _cluster_input(c, "c", definition, signed_beta)
    flat = c.reshape(-1, 3 * n)
    out = np.empty((flat.shape[0], 3 * n, 3 * n))
    _jinv_batch(flat, kernel_code(code), np.array(POSITION_INDEX[n]), np.array(PHI_INDEX[n]),
                out)
    return out.reshape(*c.shape[:-1], 3 * n, 3 * n)


def robot_positions_jet(
    c_pos: np.ndarray, c_pos_dot: np.ndarray, c_pos_ddot: np.ndarray, *,
    definition: str | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robot positions, velocities and accelerations from a position-cluster trajectory.

    Exact second-order forward differentiation of the IK: ṙ = J⁻¹(c)ċ and
    r̈ = J⁻¹(c)c̈ + (d/dt J⁻¹)ċ, without finite differences.

    Parameters
    ----------
    c_pos, c_pos_dot, c_pos_ddot : array_like, shape (..., 2n)
        Position cluster variables (x_c, y_c, θ_c, shape) and their first and second time
        derivatives (SI units per second and per second squared).
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; the default as in :func:`cluster_forward`.

    Returns
    -------
    pos, vel, acc : ndarray, shape (..., n, 2)
        Robot positions (m), velocities (m/s) and accelerations (m/s²).
    """
    c0 = as_cluster_positions(c_pos, "c_pos")
    m = c0.shape[-1]
    # copies, writeable: a read-only view (broadcast_to) would compile the kernels again
    c1 = np.array(np.broadcast_to(as_cluster_positions(c_pos_dot, "c_pos_dot", m), c0.shape))
    c2 = np.array(np.broadcast_to(as_cluster_positions(c_pos_ddot, "c_pos_ddot", m), c0.shape))
    n = m // 2
    code = definition_code(n, definition)
    full = np.zeros((*c0.shape[:-1], 3 * n))
    full[..., list(POSITION_INDEX[n])] = c0
    _check_cluster(full, "c_pos", code, True)
    B = int(np.prod(c0.shape[:-1], dtype=np.int64))
    pos, vel, acc = (np.empty((B, n, 2)) for _ in range(3))
    _ik_jet_batch(c0.reshape(B, m), c1.reshape(B, m), c2.reshape(B, m), kernel_code(code), pos,
                  vel, acc)
    shape = (*c0.shape[:-1], n, 2)
    return pos.reshape(shape), vel.reshape(shape), acc.reshape(shape)


def as_cluster_positions(value, name: str, m: int | None = None) -> np.ndarray:
    """Validate position cluster variables of shape ``(..., m)``, m = 2n even, 4 ≤ m ≤ 100."""
    from ._validate import as_float_array, require_finite

    arr = as_float_array(value, name)
    ok = arr.ndim >= 1 and (arr.shape[-1] == m if m is not None else
                            arr.shape[-1] % 2 == 0 and 4 <= arr.shape[-1] <= 100)
    if not ok:
        want = "2n, 2 ≤ n ≤ 50" if m is None else str(m)
        raise ShapeError(f"{name}: expected position cluster variables of shape (..., {want}), "
                         f"got shape {arr.shape}")
    require_finite(arr, name)
    return arr


def position_part(c: np.ndarray) -> np.ndarray:
    """Select the position cluster variables (..., 2n) from full cluster vectors c (..., 3n)."""
    c = as_cluster(c, "c")
    return c[..., list(POSITION_INDEX[_count(c, "c")])]


def cluster_error(c_desired: np.ndarray, c: np.ndarray, *,
                  definition: str | None = None) -> np.ndarray:
    """Cluster error e_c = c_d − c (24), angles (θ_c, φ_i, β_c) wrapped to (−π, π].

    Parameters
    ----------
    c_desired, c : array_like, shape (..., 3n)
        Desired and actual cluster vectors (broadcastable).
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; only the triangle has an angular shape variable (β_c).

    Returns
    -------
    ndarray, shape (..., 3n)
    """
    from .angles import wrap_angle

    cd = as_cluster(c_desired, "c_desired")
    n = _count(cd, "c_desired")
    ca = as_cluster(c, "c", n=n)
    code = definition_code(n, definition)
    e = cd - ca
    ang = [2, *PHI_INDEX[n]] + ([8] if code == DEF_TRIANGLE else [])
    e[..., ang] = wrap_angle(e[..., ang])
    return e
