"""Cluster-space kinematics of a 2- or 3-robot formation (spec §2.3–2.6).

Cluster vector c, shape ``(..., 3n)``:

* n = 3: ``(x_c, y_c, θ_c, φ1, φ2, φ3, p, q, β_c)``
* n = 2: ``(x_c, y_c, θ_c, φ1, φ2, d)``

with (x_c, y_c) the centroid, p = |P1 − P2|, q = |P3 − P1|, β_c the shape angle at robot 1,
d half the distance between two robots, and φ_i = q_i + θ_c each robot's heading relative to
the cluster frame.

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
accelerations. Jacobians are in closed form (§2.5); det J = 1/(pq) for n = 3.

All functions accept any leading batch axes and loop in compiled code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._jets import jadd, jatan2, jcos, jmul, jscale, jsin, jsqrt, jsub
from ._jit import kernel
from ._validate import as_cluster, as_poses
from .angles import wrap
from .errors import ChiralityError, RangeError, SingularFormationError

#: Indices of the position cluster variables inside c: (x_c, y_c, θ_c, p, q, β_c) for n = 3,
#: (x_c, y_c, θ_c, d) for n = 2. These are the controlled variables (spec §2.8).
POSITION_INDEX = {3: (0, 1, 2, 6, 7, 8), 2: (0, 1, 2, 5)}
#: Indices of the relative headings φ_i inside c.
PHI_INDEX = {3: (3, 4, 5), 2: (3, 4)}
#: Names of the cluster variables, in order.
CLUSTER_NAMES = {
    3: ("x_c", "y_c", "theta_c", "phi_1", "phi_2", "phi_3", "p", "q", "beta_c"),
    2: ("x_c", "y_c", "theta_c", "phi_1", "phi_2", "d"),
}

_COINCIDENT_TOL = 1e-9  # m; below this two robots are "the same point"


# ---------------------------------------------------------------------------------------
# kernels on one formation. ``X`` is (n, >=2): poses or bare positions.

@kernel(inline="always")
def fk_position_kernel(X, out):
    """Position cluster variables of one formation into ``out`` (4 or 6,)."""
    n = X.shape[0]
    if n == 3:
        x1, y1, x2, y2, x3, y3 = X[0, 0], X[0, 1], X[1, 0], X[1, 1], X[2, 0], X[2, 1]
        xc = (x1 + x2 + x3) / 3.0
        yc = (y1 + y2 + y3) / 3.0
        ax, ay, bx, by = x2 - x1, y2 - y1, x3 - x1, y3 - y1
        out[0] = xc
        out[1] = yc
        out[2] = wrap(math.atan2(x1 - xc, y1 - yc))
        out[3] = math.sqrt(ax * ax + ay * ay)
        out[4] = math.sqrt(bx * bx + by * by)
        out[5] = wrap(math.atan2(ax * by - ay * bx, ax * bx + ay * by))
    else:
        x1, y1, x2, y2 = X[0, 0], X[0, 1], X[1, 0], X[1, 1]
        out[0] = 0.5 * (x1 + x2)
        out[1] = 0.5 * (y1 + y2)
        out[2] = wrap(math.atan2(x1 - x2, y1 - y2))
        out[3] = 0.5 * math.hypot(x1 - x2, y1 - y2)


@kernel
def fk_kernel(P, out):
    """Full cluster vector (3n,) of one formation of poses P (n, 3) into ``out``."""
    n = P.shape[0]
    pos = np.empty(2 * n)
    fk_position_kernel(P, pos)
    th = pos[2]
    out[0], out[1], out[2] = pos[0], pos[1], th
    for i in range(n):
        out[3 + i] = wrap(P[i, 2] + th)
    for j in range(3, 2 * n):
        out[n + j] = pos[j]


@kernel(inline="always")
def ik_jet_kernel(c0, c1, c2, pos, vel, acc):
    """Exact IK of one formation on jets.

    ``c0, c1, c2`` are the position cluster variables (4 or 6,) and their first and second
    time derivatives; ``pos, vel, acc`` (n, 2) receive robot positions and derivatives.
    """
    xc = (c0[0], c1[0], c2[0])
    yc = (c0[1], c1[1], c2[1])
    th = (c0[2], c1[2], c2[2])
    st, ct = jsin(th), jcos(th)
    if c0.shape[0] == 6:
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
def jinv_position_kernel(c, out):
    """Closed-form ∂(robot positions)/∂(position cluster variables) into ``out`` (2n, 2n).

    Rows (x1, y1, x2, y2[, x3, y3]); columns (x_c, y_c, θ_c, p, q, β_c) or (x_c, y_c, θ_c, d).
    """
    th = c[2]
    sth, cth = math.sin(th), math.cos(th)
    out[:, :] = 0.0
    if c.shape[0] == 4:
        d = c[3]
        for r, sg in ((0, 1.0), (2, -1.0)):
            out[r, 0] = 1.0
            out[r, 2] = sg * d * cth
            out[r, 3] = sg * sth
            out[r + 1, 1] = 1.0
            out[r + 1, 2] = -sg * d * sth
            out[r + 1, 3] = sg * cth
        return
    p, q, b = c[3], c[4], c[5]
    sb, cb = math.sin(b), math.cos(b)
    R = math.sqrt(p * p + q * q + 2.0 * p * q * cb)
    R2 = R * R
    dR = ((p + q * cb) / R, (q + p * cb) / R, -p * q * sb / R)
    da2 = (-q * sb / R2, p * sb / R2, q * (q + p * cb) / R2)
    da3 = (q * sb / R2, -p * sb / R2, p * (p + q * cb) / R2)
    a2 = math.atan2(q * sb, p + q * cb)
    a3 = math.atan2(p * sb, q + p * cb)
    # robot 1, then robots 2 and 3 start from robot 1's rows
    for r in (0, 2, 4):
        out[r, 0] = 1.0
        out[r, 2] = R / 3.0 * cth
        out[r + 1, 1] = 1.0
        out[r + 1, 2] = -R / 3.0 * sth
        for k in range(3):
            out[r, 3 + k] = sth / 3.0 * dR[k]
            out[r + 1, 3 + k] = cth / 3.0 * dR[k]
    s2, k2 = math.sin(th + a2), math.cos(th + a2)
    s3, k3 = math.sin(th - a3), math.cos(th - a3)
    out[2, 2] -= p * k2
    out[3, 2] += p * s2
    out[4, 2] -= q * k3
    out[5, 2] += q * s3
    for k in range(3):
        out[2, 3 + k] -= p * k2 * da2[k]
        out[3, 3 + k] += p * s2 * da2[k]
        out[4, 3 + k] += q * k3 * da3[k]
        out[5, 3 + k] -= q * s3 * da3[k]
    out[2, 3] -= s2
    out[3, 3] -= k2
    out[4, 4] -= s3
    out[5, 4] -= k3


@kernel
def _jacobian_kernel(P, out):
    """Full J = ∂c/∂r (3n, 3n) of one formation; rows c order, columns (x1, y1, q1, ...)."""
    n = P.shape[0]
    out[:, :] = 0.0
    if n == 3:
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
def _fk_batch(P, out):
    for b in range(P.shape[0]):
        fk_kernel(P[b], out[b])


@kernel
def _ik_batch(c, pos_idx, phi_idx, out):
    n = out.shape[1]
    m = pos_idx.shape[0]
    c0 = np.empty(m)
    zero = np.zeros(m)
    pos = np.empty((n, 2))
    scratch = np.empty((n, 2))
    for b in range(c.shape[0]):
        for k in range(m):
            c0[k] = c[b, pos_idx[k]]
        ik_jet_kernel(c0, zero, zero, pos, scratch, scratch)
        for i in range(n):
            out[b, i, 0] = pos[i, 0]
            out[b, i, 1] = pos[i, 1]
            out[b, i, 2] = wrap(c[b, phi_idx[i]] - c[b, 2])


@kernel
def _ik_jet_batch(c0, c1, c2, pos, vel, acc):
    for b in range(c0.shape[0]):
        ik_jet_kernel(c0[b], c1[b], c2[b], pos[b], vel[b], acc[b])


@kernel
def _jacobian_batch(P, out):
    for b in range(P.shape[0]):
        _jacobian_kernel(P[b], out[b])


@kernel
def _jinv_batch(c, pos_idx, phi_idx, out):
    n = phi_idx.shape[0]
    m = pos_idx.shape[0]
    blk = np.empty((m, m))
    cp = np.empty(m)
    for b in range(c.shape[0]):
        for k in range(m):
            cp[k] = c[b, pos_idx[k]]
        jinv_position_kernel(cp, blk)
        out[b, :, :] = 0.0
        for i in range(n):
            for k in range(2):
                for j in range(m):
                    out[b, 3 * i + k, pos_idx[j]] = blk[2 * i + k, j]
            out[b, 3 * i + 2, phi_idx[i]] = 1.0
            out[b, 3 * i + 2, 2] = -1.0


# ---------------------------------------------------------------------------------------
# public API

def _check_configuration(poses: np.ndarray, signed_beta: bool, name: str) -> None:
    """Raise on coincident robots, robot 1 at the centroid, or CW order with unsigned β."""
    xy = poses[..., :2]
    n = poses.shape[-2]
    for i in range(n):
        for j in range(i + 1, n):
            dist = np.linalg.norm(xy[..., i, :] - xy[..., j, :], axis=-1)
            if np.any(dist < _COINCIDENT_TOL):
                idx = np.unravel_index(int(np.argmin(dist)), dist.shape)
                raise SingularFormationError(
                    f"{name}: robots {i + 1} and {j + 1} coincide (distance "
                    f"{float(dist[idx]):.3g} m at batch index {idx}); cluster variables are "
                    "undefined for coincident robots"
                )
    if n == 3:
        rho = np.linalg.norm(xy[..., 0, :] - xy.mean(axis=-2), axis=-1)
        if np.any(rho < _COINCIDENT_TOL):
            idx = np.unravel_index(int(np.argmin(rho)), rho.shape)
            raise SingularFormationError(
                f"{name}: robot 1 lies on the centroid (midpoint of robots 2 and 3) at batch "
                f"index {idx}; θ_c is undefined there (spec §2.6)"
            )
        if not signed_beta:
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


def _flat_poses(poses, name: str, signed_beta: bool) -> tuple[np.ndarray, tuple[int, ...]]:
    P = as_poses(poses, name)
    _check_configuration(P, signed_beta, name)
    return P.reshape(-1, P.shape[-2], 3), P.shape[:-2]


def cluster_forward(poses: np.ndarray, *, signed_beta: bool = True) -> np.ndarray:
    """Forward kinematics c = FK(r) (spec §2.3).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        (x, y, q) per robot in m, m, rad; n = 2 or 3; q counter-clockwise from +x.
    signed_beta : bool
        Signed shape angle β_c ∈ (−π, π] (default). With False the paper's unsigned
        β ∈ [0, π] is returned and clockwise formations are refused.

    Returns
    -------
    ndarray, shape (..., 3n)
        ``(x_c, y_c, θ_c, φ1, φ2, φ3, p, q, β_c)`` for n = 3 or ``(x_c, y_c, θ_c, φ1, φ2, d)``
        for n = 2; m and rad, angles wrapped to (−π, π]. θ_c is clockwise from +y (spec §2.3).

    Raises
    ------
    ShapeError, RangeError
        Wrong shape, or NaN/inf in ``poses``.
    SingularFormationError
        Two robots coincide, or (n = 3) robot 1 is on the centroid.
    ChiralityError
        ``signed_beta=False`` and the robots are in clockwise order.

    Examples
    --------
    >>> import numpy as np, clustersync as cs
    >>> c = cs.cluster_forward([[0.0, 1.0, 0.0], [-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    >>> np.round(c[[0, 1, 2, 6, 7]], 3).tolist()
    [0.0, 0.333, 0.0, 1.118, 1.118]
    """
    P, batch = _flat_poses(poses, "poses", signed_beta)
    n = P.shape[1]
    out = np.empty((P.shape[0], 3 * n))
    _fk_batch(P, out)
    return out.reshape(*batch, 3 * n)


def _check_cluster(c: np.ndarray, name: str, signed_beta: bool) -> int:
    """Validate the shape variables of cluster vectors; return n."""
    n = 3 if c.shape[-1] == 9 else 2
    if n == 3:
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
    elif np.any(c[..., 5] <= 0):
        raise RangeError(f"{name}[..., 5] (d): expected a half-distance in (0, inf) m, "
                         f"got {float(np.min(c[..., 5]))!r}")
    return n


def cluster_inverse(c: np.ndarray, *, signed_beta: bool = True) -> np.ndarray:
    """Exact inverse kinematics r = IK(c) (spec §2.4).

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors as returned by :func:`cluster_forward` (n = 2 or 3).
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
        p, q or d ≤ 0, or β_c outside its range; NaN/inf.
    ChiralityError
        β_c < 0 with ``signed_beta=False``.
    SingularFormationError
        p = q with β_c = ±π (robot 1 on the centroid).
    """
    c = as_cluster(c, "c")
    n = _check_cluster(c, "c", signed_beta)
    flat = c.reshape(-1, 3 * n)
    out = np.empty((flat.shape[0], n, 3))
    _ik_batch(flat, np.array(POSITION_INDEX[n]), np.array(PHI_INDEX[n]), out)
    return out.reshape(*c.shape[:-1], n, 3)


def cluster_jacobian(poses: np.ndarray, *, signed_beta: bool = True) -> np.ndarray:
    """Closed-form Jacobian J(r) = ∂c/∂r (spec §2.5).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Robot poses (m, m, rad).
    signed_beta : bool
        As in :func:`cluster_forward` (the formulas are the same for CCW formations).

    Returns
    -------
    ndarray, shape (..., 3n, 3n)
        Rows in cluster order (see :func:`cluster_forward`), columns
        (x1, y1, q1, x2, y2, q2[, x3, y3, q3]). det J = 1/(pq) for n = 3.
    """
    P, batch = _flat_poses(poses, "poses", signed_beta)
    n = P.shape[1]
    out = np.empty((P.shape[0], 3 * n, 3 * n))
    _jacobian_batch(P, out)
    return out.reshape(*batch, 3 * n, 3 * n)


def cluster_jacobian_inverse(c: np.ndarray, *, signed_beta: bool = True) -> np.ndarray:
    """Closed-form inverse Jacobian J⁻¹(c) = ∂IK/∂c (spec §2.5).

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors.
    signed_beta : bool
        As in :func:`cluster_inverse`.

    Returns
    -------
    ndarray, shape (..., 3n, 3n)
        Rows (x1, y1, q1, ...), columns in cluster order; J(IK(c)) · J⁻¹(c) = I.
    """
    c = as_cluster(c, "c")
    n = _check_cluster(c, "c", signed_beta)
    flat = c.reshape(-1, 3 * n)
    out = np.empty((flat.shape[0], 3 * n, 3 * n))
    _jinv_batch(flat, np.array(POSITION_INDEX[n]), np.array(PHI_INDEX[n]), out)
    return out.reshape(*c.shape[:-1], 3 * n, 3 * n)


def robot_positions_jet(
    c_pos: np.ndarray, c_pos_dot: np.ndarray, c_pos_ddot: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robot positions, velocities and accelerations from a position-cluster trajectory.

    Exact second-order forward differentiation of the IK: ṙ = J⁻¹(c)ċ and
    r̈ = J⁻¹(c)c̈ + (d/dt J⁻¹)ċ, without finite differences.

    Parameters
    ----------
    c_pos, c_pos_dot, c_pos_ddot : array_like, shape (..., m)
        Position cluster variables (x_c, y_c, θ_c, p, q, β_c) (m = 6, n = 3) or
        (x_c, y_c, θ_c, d) (m = 4, n = 2) and their first and second time derivatives
        (SI units per second and per second squared).

    Returns
    -------
    pos, vel, acc : ndarray, shape (..., n, 2)
        Robot positions (m), velocities (m/s) and accelerations (m/s²).
    """
    c0 = as_cluster_positions(c_pos, "c_pos")
    m = c0.shape[-1]
    c1 = np.ascontiguousarray(np.broadcast_to(as_cluster_positions(c_pos_dot, "c_pos_dot", m),
                                              c0.shape))
    c2 = np.ascontiguousarray(np.broadcast_to(as_cluster_positions(c_pos_ddot, "c_pos_ddot", m),
                                              c0.shape))
    n = m // 2
    full = np.zeros((*c0.shape[:-1], 3 * n))
    full[..., list(POSITION_INDEX[n])] = c0
    _check_cluster(full, "c_pos", True)
    B = int(np.prod(c0.shape[:-1], dtype=np.int64))
    pos, vel, acc = (np.empty((B, n, 2)) for _ in range(3))
    _ik_jet_batch(c0.reshape(B, m), c1.reshape(B, m), c2.reshape(B, m), pos, vel, acc)
    shape = (*c0.shape[:-1], n, 2)
    return pos.reshape(shape), vel.reshape(shape), acc.reshape(shape)


def as_cluster_positions(value, name: str, m: int | None = None) -> np.ndarray:
    """Validate position cluster variables of shape ``(..., m)``, m = 6 (n = 3) or 4 (n = 2)."""
    from ._validate import as_float_array, require_finite
    from .errors import ShapeError

    arr = as_float_array(value, name)
    ok = (4, 6) if m is None else (m,)
    if arr.ndim < 1 or arr.shape[-1] not in ok:
        want = "6 (n = 3) or 4 (n = 2)" if m is None else str(m)
        raise ShapeError(f"{name}: expected position cluster variables of shape (..., {want}), "
                         f"got shape {arr.shape}")
    require_finite(arr, name)
    return arr


def position_part(c: np.ndarray) -> np.ndarray:
    """Select the position cluster variables (..., 6) or (..., 4) from full c (..., 3n)."""
    c = as_cluster(c, "c")
    n = 3 if c.shape[-1] == 9 else 2
    return c[..., list(POSITION_INDEX[n])]


def cluster_error(c_desired: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Cluster error e_c = c_d − c (24), angles (θ_c, φ_i, β_c) wrapped to (−π, π].

    Parameters
    ----------
    c_desired, c : array_like, shape (..., 3n)
        Desired and actual cluster vectors (broadcastable).

    Returns
    -------
    ndarray, shape (..., 3n)
    """
    from .angles import wrap_angle

    cd = as_cluster(c_desired, "c_desired")
    ca = as_cluster(c, "c", n=3 if cd.shape[-1] == 9 else 2)
    e = cd - ca
    n = 3 if cd.shape[-1] == 9 else 2
    ang = [2, *PHI_INDEX[n]] + ([8] if n == 3 else [])
    e[..., ang] = wrap_angle(e[..., ang])
    return e


# ---------------------------------------------------------------------------------------
# singularity and conditioning (spec §2.6)

@dataclass(frozen=True)
class OperationalLimits:
    """Operational limits a formation should respect (spec §2.6, [D]).

    Parameters
    ----------
    min_side : float
        Minimum robot-to-robot distance p, q (n = 3) or 2d (n = 2), in m. Default 0.3 m
        (a Burger's radius is 0.105 m).
    beta_min, beta_max : float
        Allowed range of |β_c| in rad, default [0.35, π − 0.35], away from collinear
        (sin β_c = 0) and from robot 1 at the midpoint (β_c → π).
    max_condition : float
        Largest acceptable cond(J) (2-norm). Default 150: cond(J) ≈ 10 for a well-shaped
        triangle and 133 at β_c = π − 0.3 (p = 0.5, q = 0.6).
    """

    min_side: float = 0.3
    beta_min: float = 0.35
    beta_max: float = math.pi - 0.35
    max_condition: float = 150.0


@dataclass(frozen=True)
class ConditioningReport:
    """What is close to singular in a batch of formations (arrays have the batch shape).

    Attributes
    ----------
    sides : dict of str to ndarray
        ``{"p": ..., "q": ...}`` (n = 3) or ``{"2d": ...}`` (n = 2), m.
    sin_beta : ndarray or None
        |sin β_c| (n = 3).
    median : ndarray or None
        Distance from robot 1 to the midpoint of robots 2 and 3, R/2 (m) (n = 3).
    condition : ndarray
        cond(J) in the 2-norm.
    margins : dict of str to ndarray
        Signed margin of each check against :class:`OperationalLimits` (positive = inside).
    near_singular : ndarray of bool
        True where any margin is negative.
    """

    sides: dict[str, np.ndarray]
    sin_beta: np.ndarray | None
    median: np.ndarray | None
    condition: np.ndarray
    margins: dict[str, np.ndarray] = field(default_factory=dict)
    near_singular: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def reasons(self) -> list[str]:
        """Human-readable list of the checks that fail anywhere in the batch (worst value)."""
        out = []
        for key, margin in self.margins.items():
            worst = float(np.min(margin))
            if worst < 0:
                out.append(f"{key}: margin {worst:.4g} (outside the operational limits)")
        return out


def formation_conditioning(
    poses: np.ndarray, limits: OperationalLimits | None = None
) -> ConditioningReport:
    """Report how close formations are to the cluster-space singularities (spec §2.6).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Robot poses (m, m, rad).
    limits : OperationalLimits, optional
        Thresholds; defaults to :class:`OperationalLimits()`.

    Returns
    -------
    ConditioningReport
        Distances, |sin β_c|, the robot-1-to-midpoint distance, cond(J) and signed margins;
        ``near_singular`` flags formations outside the limits.
    """
    lim = limits or OperationalLimits()
    c = cluster_forward(poses)
    J = cluster_jacobian(poses)
    cond = np.linalg.cond(J)
    batch = c.shape[:-1]
    if c.shape[-1] == 9:
        p, q, beta = c[..., 6], c[..., 7], c[..., 8]
        sides = {"p": p, "q": q}
        sinb = np.abs(np.sin(beta))
        median = 0.5 * np.sqrt(p**2 + q**2 + 2 * p * q * np.cos(beta))
        ab = np.abs(beta)
        margins = {
            "p": p - lim.min_side,
            "q": q - lim.min_side,
            "beta_c": np.minimum(ab - lim.beta_min, lim.beta_max - ab),
            "median": median - 0.5 * lim.min_side,
        }
    else:
        sides = {"2d": 2 * c[..., 5]}
        sinb = median = None
        margins = {"2d": 2 * c[..., 5] - lim.min_side}
    margins["condition"] = lim.max_condition - cond
    near = np.zeros(batch, dtype=bool)
    for m in margins.values():
        near |= m < 0
    return ConditioningReport(sides, sinb, median, cond, margins, near)


def check_operational_limits(
    c: np.ndarray, limits: OperationalLimits | None = None, name: str = "c"
) -> list[str]:
    """List violations of the operational limits by (desired) formations.

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors, e.g. a desired trajectory sampled in time.
    limits : OperationalLimits, optional
        Thresholds; defaults to :class:`OperationalLimits()`.
    name : str
        Name used in the messages.

    Returns
    -------
    list of str
        One message per violated limit with the worst value, empty if all hold.

    Raises
    ------
    RangeError, SingularFormationError
        p, q or d ≤ 0 or at the singular set: no formation exists there at all.
    """
    c = as_cluster(c, name)
    _check_cluster(c, name, True)
    lim = limits or OperationalLimits()
    out = []
    if c.shape[-1] == 9:
        for k, var in ((6, "p"), (7, "q")):
            lo = float(np.min(c[..., k]))
            if lo < lim.min_side:
                out.append(f"{name}: {var} = {lo:.4g} m is below min_side = {lim.min_side} m")
        ab = np.abs(c[..., 8])
        if float(ab.min()) < lim.beta_min or float(ab.max()) > lim.beta_max:
            out.append(f"{name}: |beta_c| spans [{float(ab.min()):.4g}, {float(ab.max()):.4g}] "
                       f"rad, outside [{lim.beta_min:.4g}, {lim.beta_max:.4g}]")
    else:
        lo = 2 * float(np.min(c[..., 5]))
        if lo < lim.min_side:
            out.append(f"{name}: robot distance 2d = {lo:.4g} m is below min_side = "
                       f"{lim.min_side} m")
    return out
