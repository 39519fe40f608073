"""The compiled control step of :mod:`clustersync.controllers` (kernels, spec §2.8–2.13).

One control step of one run, as kernels on arrays: the measured cluster (FK), the cluster
law and J⁻¹ (§2.8), the reference clamp, the tangent headings q_id = atan2(ẏ_id, ẋ_id) and
their rates, and the synchronized inner law (§2.9), then the saturation (§2.13). The laws
and modes are documented in :mod:`clustersync.controllers`, which calls these kernels over
any batch; the engine (:mod:`clustersync.engine`) calls them from its own loop — there is
no second copy.

Without recording, the engine asks the step for only the diagnostics its metrics read
(``log``): Δ, the raw commands, c, e_c and the relative headings are for logs.

θ_c in every cluster vector here is the spec's clockwise-from-+y angle (§2.3).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._fastmath import fatan2
from ._jit import kernel
from .angles import wrap
from .kinematics import fk_position_kernel, ik_jet_kernel, jinv_apply_kernel
from .robots import saturate_kernel, wheel_from_body

MODE_A, MODE_B, MODE_C, MODE_CLASSIC = 0, 1, 2, 3


class Workspace(NamedTuple):
    """Scratch arrays reused across calls of :func:`step_kernel` (make with
    :func:`make_workspace`; kernel storage).

    Attributes
    ----------
    cpos : ndarray, shape (2n,)
        Position cluster variables of the measured poses.
    cv : ndarray, shape (2n,)
        Virtual cluster c_v = FK(r_v) (mode C); scratch for the metric signals.
    ecp : ndarray, shape (2n,)
        Position-cluster error c_d − c.
    u : ndarray, shape (2n,)
        Position-cluster rates fed to J⁻¹; scratch for the metric signals.
    pos, vel, acc : ndarray, shape (n, 2)
        Reference positions (m), velocities (m/s) and accelerations (m/s², mode B). The
        inner law then leaves S_G e in ``acc`` (m, before the division by n): the metric
        signals read it when the measured poses are the true ones.
    trig : ndarray, shape (4,)
        sin θ_c, cos θ_c, sin β_c, cos β_c of the last FK, for J⁻¹ at that c.
    heading : ndarray, shape (n, 3)
        Each robot's measured heading q of the last step and its sin and cos (the inner
        law's): the plant reuses them when the true heading is the same number.
    """

    cpos: np.ndarray
    cv: np.ndarray
    ecp: np.ndarray
    u: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    trig: np.ndarray
    heading: np.ndarray


@kernel
def make_workspace(n):
    """Allocate the scratch arrays of :func:`step_kernel` for ``n`` robots (kernel).

    Parameters
    ----------
    n : int
        Robots per run.

    Returns
    -------
    Workspace
        Its ``heading`` NaN (no heading equals it).
    """
    m = 2 * n
    return Workspace(np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty((n, 2)),
                     np.empty((n, 2)), np.empty((n, 2)), np.empty(4),
                     np.full((n, 3), np.nan))  # NaN: no heading equals it


@kernel
def cluster_error_positions(cd0, c, defn, out):
    """e = c_d − c over the position cluster variables, θ_c (and the triangle's β_c) wrapped.

    Parameters
    ----------
    cd0, c : ndarray, shape (2n,)
        Desired and actual position cluster variables (m, rad).
    defn : int
        Cluster definition code (0 = triangle).
    out : ndarray, shape (2n,)
        Receives the error.
    """
    for j in range(c.shape[0]):
        out[j] = cd0[j] - c[j]
    out[2] = wrap(out[2])
    if defn == 0:  # triangle: β_c is an angle
        out[5] = wrap(out[5])


@kernel(inline="always")
def _resolved_rate(cd1, c, e, K, defn, ws):
    """ṙ_r = J⁻¹(c)(ċ_d + K e) into ws.vel (before the clamp), e = c_d − c; ``c`` is the FK
    that left ``ws.trig``."""
    m = c.shape[0]
    for j in range(m):
        ws.u[j] = cd1[j] + K[j] * e[j]
    jinv_apply_kernel(c, defn, ws.u, ws.vel, ws.trig)


@kernel(inline="always")
def step_kernel(b, poses, cd, P, state, new_state, cmd, D, d, ws, log):
    """One control step of run ``b``: references and the synchronized inner law (kernel).

    The commands it leaves in ``cmd`` are raw; :func:`saturate_step` (the next stage)
    brings them within the robot's limits.

    Parameters
    ----------
    b : int
        Run index into ``poses``, ``cd``, ``state``, ``new_state``, ``cmd`` and ``P``
        (row 0 of ``P`` when it holds one configuration).
    poses : ndarray, shape (B, n, 3)
        Measured poses (m, m, rad).
    cd : ndarray, shape (B, 3, m)
        Desired position-cluster jets (value, first, second derivative).
    P : ControllerParams
        Controller configuration(s).
    state, new_state : ndarray, shape (B, 5n)
        Controller state in, and out.
    cmd : ndarray, shape (B, n, 2)
        Raw commands out (v m/s, ω rad/s).
    D : Diagnostics
        Row ``d`` receives the step's signals.
    d : int
        Row of ``D`` to write (b for a single step, b + B·k when recording step k).
    ws : Workspace
        Scratch arrays (:func:`make_workspace`).
    log : bool
        Also write the diagnostics only a log reads: Δ, the raw commands, ``c`` and the
        cluster error e_c, the relative headings φ of ``c_d`` and the reference-clamp flags
        (the engine's recording; the Python API always). The metrics read the rest: the
        position entries of ``c_d``, r_id, q_id (and the controller's FK from
        ``ws.cpos``).
    """
    n = poses.shape[1]
    m = 2 * n
    p = b if P.k.shape[0] > 1 else 0
    mode = P.mode[p]
    inv_dt = 1.0 / P.dt  # once a step, not a division per robot
    defn = P.definition[p]
    # measured cluster (position part) and its error
    fk_position_kernel(poses[b], defn, ws.cpos, ws.trig)
    cluster_error_positions(cd[b, 0], ws.cpos, defn, ws.ecp)
    # reference velocities and positions
    if log:
        for i in range(n):
            D.ref_clamped[d, i] = False
    if mode == MODE_B:
        ik_jet_kernel(cd[b, 0], cd[b, 1], cd[b, 2], defn, ws.pos, ws.vel, ws.acc)
    else:
        for i in range(n):
            ws.pos[i, 0] = state[b, 2 * i]
            ws.pos[i, 1] = state[b, 2 * i + 1]
        if mode == MODE_C:
            fk_position_kernel(ws.pos, defn, ws.cv, ws.trig)  # virtual cluster c_v = FK(r_v)
            cluster_error_positions(cd[b, 0], ws.cv, defn, ws.u)
            _resolved_rate(cd[b, 1], ws.cv, ws.u, P.K[p], defn, ws)
        else:
            _resolved_rate(cd[b, 1], ws.cpos, ws.ecp, P.K[p], defn, ws)
        vmax_ref = P.ref_speed_max[p]
        for i in range(n):
            sp2 = ws.vel[i, 0] ** 2 + ws.vel[i, 1] ** 2
            if sp2 > vmax_ref * vmax_ref:  # squared: the sqrt only when the clamp acts
                s = vmax_ref / math.sqrt(sp2)
                ws.vel[i, 0] *= s
                ws.vel[i, 1] *= s
                if log:
                    D.ref_clamped[d, i] = True
    v_min = P.v_min[p]
    for i in range(n):
        vx, vy = ws.vel[i, 0], ws.vel[i, 1]
        sp2 = vx * vx + vy * vy  # the speed squared: no sqrt (v_min > 0, validated)
        qprev = state[b, 2 * n + i]
        valid = state[b, 4 * n + i] > 0.5
        wf = state[b, 3 * n + i]
        if sp2 >= v_min * v_min:
            qd = fatan2(vy, vx)
            if mode == MODE_B:
                wd = (vx * ws.acc[i, 1] - vy * ws.acc[i, 0]) / sp2
            else:
                raw = wrap(qd - qprev) * inv_dt if valid else 0.0
                wf += P.omega_alpha[p] * (raw - wf)
                wd = wf
        else:
            qd = qprev if valid else poses[b, i, 2]
            wf -= P.omega_alpha[p] * wf
            wd = 0.0
        new_state[b, 2 * n + i] = qd
        new_state[b, 3 * n + i] = wf
        new_state[b, 4 * n + i] = 1.0
        D.q_d[d, i] = qd
        D.omega_d[d, i] = wd
        D.e_q[d, i] = wrap(qd - poses[b, i, 2])
        for k in range(2):
            D.r_d[d, i, k] = ws.pos[i, k]
            if log:
                D.rdot_d[d, i, k] = ws.vel[i, k]
            D.e[d, i, k] = 0.0 if mode == MODE_CLASSIC else ws.pos[i, k] - poses[b, i, k]
            new_state[b, 2 * i + k] = ws.pos[i, k] + (0.0 if mode == MODE_B else
                                                      ws.vel[i, k] * P.dt)
        leash = P.leash[p]
        if leash > 0 and mode != MODE_B:  # anti-windup: keep the reference near its robot
            dx = new_state[b, 2 * i] - poses[b, i, 0]
            dy = new_state[b, 2 * i + 1] - poses[b, i, 1]
            dist = math.sqrt(dx * dx + dy * dy)  # hypot is a slow libm call
            if dist > leash:
                new_state[b, 2 * i] = poses[b, i, 0] + dx * (leash / dist)
                new_state[b, 2 * i + 1] = poses[b, i, 1] + dy * (leash / dist)
    # synchronization errors Δ = S_G e / n and the inner law
    k_sync = P.k[p]
    for i in range(n):
        dx = 0.0
        dy = 0.0
        for j in range(n):
            dx += P.S_G[p, i, j] * D.e[d, j, 0]
            dy += P.S_G[p, i, j] * D.e[d, j, 1]
        ws.acc[i, 0] = dx  # S_G e, for the metrics (the references are done with ws.acc)
        ws.acc[i, 1] = dy
        dx /= n
        dy /= n
        q = poses[b, i, 2]
        cq, sq = math.cos(q), math.sin(q)
        ws.heading[i, 0], ws.heading[i, 1], ws.heading[i, 2] = q, sq, cq
        ux = ws.vel[i, 0] + k_sync * dx
        uy = ws.vel[i, 1] + k_sync * dy
        v = ux * cq + uy * sq
        w = D.omega_d[d, i] + P.k_q[p, i] * D.e_q[d, i]
        if log:
            D.delta[d, i, 0] = dx
            D.delta[d, i, 1] = dy
            D.v_raw[d, i] = v
            D.omega_raw[d, i] = w
        cmd[b, i, 0] = v  # the raw command: saturate_step (or a safety filter) comes next
        cmd[b, i, 1] = w
    # the position entries of c_d (the metrics read them); with the log, c, e_c and the
    # relative headings too (φ_id = q_id + θ_cd)
    for j in range(3):
        D.c_d[d, j] = cd[b, 0, j]
    for j in range(3, m):
        D.c_d[d, n + j] = cd[b, 0, j]
    if not log:
        return
    th, thd = ws.cpos[2], cd[b, 0, 2]
    for j in range(3):
        D.c[d, j] = ws.cpos[j]
        D.e_c[d, j] = ws.ecp[j]
    for j in range(3, m):
        D.c[d, n + j] = ws.cpos[j]
        D.e_c[d, n + j] = ws.ecp[j]
    for i in range(n):
        D.c[d, 3 + i] = wrap(poses[b, i, 2] + th)
        D.c_d[d, 3 + i] = wrap(D.q_d[d, i] + thd)
        D.e_c[d, 3 + i] = wrap(D.c_d[d, 3 + i] - D.c[d, 3 + i])


@kernel(inline="always")
def saturate_step(b, P, cmd, D, d, log):
    """Bring run ``b``'s commands within the robot's limits (stage kernel after the control step).

    The control step (:func:`step_kernel`) leaves the raw commands in ``cmd``; this stage
    saturates them in place (``P.saturation``: curvature, clip or none) and logs what was
    sent. A safety filter, acting on the same (v, ω) currency, would sit between the two.

    Parameters
    ----------
    b : int
        Run index into ``cmd`` (and into ``P`` when it holds one row per run).
    P : ControllerParams
        Limits, wheel geometry and saturation mode.
    cmd : ndarray, shape (B, n, 2)
        Commands (v m/s, ω rad/s): raw in, saturated out.
    D : Diagnostics
        Receives wheels (ω_R, ω_L rad/s) and the saturated flags at row ``d`` (the metrics
        read them), and with ``log`` v and omega.
    d : int
        Row of ``D`` to write.
    log : bool
        Write v and omega too (see :func:`step_kernel`).
    """
    p = b if P.k.shape[0] > 1 else 0
    # the limits once, in locals: the stores below could alias P's arrays for the compiler
    v_max, w_max, wheel_max = P.v_max[p], P.omega_max[p], P.wheel_max[p]
    r_w, sep, mode = P.wheel_radius[p], P.wheel_separation[p], P.saturation[p]
    for i in range(cmd.shape[1]):
        v, w, sat = saturate_kernel(cmd[b, i, 0], cmd[b, i, 1], v_max, w_max, wheel_max, r_w,
                                    sep, mode)
        if log:
            D.v[d, i] = v
            D.omega[d, i] = w
        D.saturated[d, i] = sat
        D.wheels[d, i, 0], D.wheels[d, i, 1] = wheel_from_body(v, w, r_w, sep)
        cmd[b, i, 0] = v
        cmd[b, i, 1] = w


@kernel
def _step_batch(poses, cd, P, state, new_state, cmd, D):
    ws = make_workspace(poses.shape[1])
    for b in range(poses.shape[0]):
        step_kernel(b, poses, cd, P, state, new_state, cmd, D, b, ws, True)
        saturate_step(b, P, cmd, D, b, True)


@kernel
def _init_batch(poses, state):
    n = poses.shape[1]
    for b in range(poses.shape[0]):
        for i in range(n):
            state[b, 2 * i] = poses[b, i, 0]
            state[b, 2 * i + 1] = poses[b, i, 1]
            state[b, 2 * n + i] = poses[b, i, 2]
            state[b, 3 * n + i] = 0.0
            state[b, 4 * n + i] = 0.0
