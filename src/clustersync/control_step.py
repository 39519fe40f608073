"""The compiled control step of :mod:`clustersync.controllers` (kernels, spec §2.8–2.13).

One control step of one run, as kernels on arrays: the measured cluster (FK), the cluster
law and J⁻¹ (§2.8), the reference clamp, the tangent headings q_id = atan2(ẏ_id, ẋ_id) and
their rates, and the synchronized inner law (§2.9), then the saturation (§2.13). The laws
and modes are documented in :mod:`clustersync.controllers`, which calls these kernels over
any batch; the engine (:mod:`clustersync.engine`) calls them from its own loop — there is
no second copy.

The step comes in parts around its transcendentals: :func:`step_arguments` (what the FK
angles and the heading sines and cosines need), :func:`reference_step` (FK and the
references), :func:`tangent_arguments` and :func:`inner_law_step`. Between the parts a
caller evaluates every atan2 and sin/cos of a group of runs in one vectorised loop
(:func:`clustersync._fastmath.atan2_rows`): the engine over :data:`LANES` runs at a time,
:func:`step_kernel` over one. Both use :mod:`clustersync._fastmath`, scalar or vectorised,
so a run's numbers do not depend on the path or on its place in a group.

θ_c in every cluster vector here is the spec's clockwise-from-+y angle (§2.3).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._fastmath import atan2_rows, sincos_rows
from ._jit import kernel
from .angles import wrap
from .kinematics import (
    DEF_FRAME,
    DEF_TRIANGLE,
    fk_angle_arguments,
    fk_position_angles,
    ik_jet_kernel,
    jinv_apply_kernel,
)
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
        Reference positions (m), velocities (m/s) and accelerations (m/s²).
    trig : ndarray, shape (4,)
        sin θ_c, cos θ_c, sin β_c, cos β_c of the last FK, for J⁻¹ at that c.
    heading : ndarray, shape (n, 3)
        Each robot's measured heading q of the last step and its sin and cos (the inner
        law's): the plant reuses them when the true heading is the same number.
    lane : ndarray, shape (TR_ROWS, C)
        A transcendental buffer (:func:`transcendental_buffer`) of :data:`LANES` runs:
        the engine's group, and run 0 of :func:`step_kernel`.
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
    lane: np.ndarray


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
        Its ``heading`` NaN (no heading equals it), its ``lane`` of :data:`LANES` runs.
    """
    m = 2 * n
    return Workspace(np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty((n, 2)),
                     np.empty((n, 2)), np.empty((n, 2)), np.empty(4),
                     np.full((n, 3), np.nan),  # NaN: no heading equals it
                     transcendental_buffer(LANES, n))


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
def _resolved_rate(cd0, cd1, c, K, defn, ws):
    """ṙ_r = J⁻¹(c)(ċ_d + K(c_d − c)) into ws.vel (before the clamp); ``c`` is the FK that
    left ``ws.trig``."""
    m = c.shape[0]
    cluster_error_positions(cd0, c, defn, ws.u)
    for j in range(m):
        ws.u[j] = cd1[j] + K[j] * ws.u[j]
    jinv_apply_kernel(c, defn, ws.u, ws.vel, ws.trig)


#: Rows of a transcendental buffer (:func:`transcendental_buffer`): the step's atan2 and
#: sin/cos arguments and results, one segment per run of a group, so that the engine
#: evaluates each kind for every run of the group in one vectorised loop
#: (:func:`clustersync._fastmath.atan2_rows`). FK angles: ``TR_AY``, ``TR_AX`` → ``TR_A``;
#: measured headings ``TR_HQ`` → ``TR_HS``, ``TR_HC``; tangent headings ``TR_TY``,
#: ``TR_TX`` → ``TR_T``; ``TR_FIRST``: each run's first FK column (an integer).
TR_AY, TR_AX, TR_A, TR_HQ, TR_HS, TR_HC, TR_TY, TR_TX, TR_T, TR_FIRST = range(10)
TR_ROWS = 10
#: FK angles per run in ``TR_A``: the measured formation's and (mode C) the virtual one's.
TR_ANGLES = 4
#: Runs the engine steps together (:func:`clustersync.engine.run_steps`): every atan2 and
#: sin/cos of a step is one loop over the group's runs, which LLVM vectorises
#: (:mod:`clustersync._fastmath`). 16 measured best (4: −3 %, 64: −1 %, 1: −26 %).
LANES = 16


@kernel(inline="always")
def transcendental_buffer(runs, n):
    """A transcendental buffer for ``runs`` runs of ``n`` robots (kernel storage).

    Parameters
    ----------
    runs, n : int
        Runs of the group and robots per run.

    Returns
    -------
    ndarray, shape (TR_ROWS, runs · max(TR_ANGLES, n) + 4)
        Zeros. Spare columns: a run writes both FK argument pairs even when it uses one,
        and :func:`clustersync._fastmath.atan2_rows` rounds its count up to whole vectors.
    """
    return np.zeros((TR_ROWS, runs * max(TR_ANGLES, n) + 4))


@kernel(inline="always")
def _fk_count(defn):
    """atan2 calls of one FK (:func:`clustersync.kinematics.fk_angle_arguments`)."""
    return 2 if defn == DEF_TRIANGLE else 0 if defn == DEF_FRAME else 1


@kernel(inline="always")
def _fk_arguments(X, defn, buf, j):
    y0, x0, y1, x1, count = fk_angle_arguments(X, defn)
    buf[TR_AY, j], buf[TR_AX, j], buf[TR_AY, j + 1], buf[TR_AX, j + 1] = y0, x0, y1, x1
    return j + count


@kernel(inline="always")
def step_arguments(b, poses, P, state, ws, buf, j, h):
    """The transcendental arguments of run ``b``'s step known before it starts (kernel).

    The FK angles of the measured formation (and, mode C, of the virtual positions r_v)
    into ``buf[TR_AY], buf[TR_AX]`` from column ``j``, and the measured headings into
    ``buf[TR_HQ, h : h + n]``.

    Parameters
    ----------
    b : int
        Run index.
    poses : ndarray, shape (B, n, 3)
        Measured poses (m, m, rad).
    P : ControllerParams
        Controller configuration(s).
    state : ndarray, shape (B, 5n)
        Controller state.
    ws : Workspace
        Scratch (``pos`` holds r_v afterwards, in mode C).
    buf : ndarray, shape (TR_ROWS, C)
        Transcendental buffer.
    j, h : int
        First column of the run's FK arguments and of its headings.

    Returns
    -------
    int
        The column after the run's FK arguments.
    """
    n = poses.shape[1]
    p = b if P.k.shape[0] > 1 else 0
    defn = P.definition[p]
    j = _fk_arguments(poses[b], defn, buf, j)
    if P.mode[p] == MODE_C:
        for i in range(n):
            ws.pos[i, 0] = state[b, 2 * i]
            ws.pos[i, 1] = state[b, 2 * i + 1]
        j = _fk_arguments(ws.pos, defn, buf, j)
    for i in range(n):
        buf[TR_HQ, h + i] = poses[b, i, 2]
    return j


@kernel(inline="always")
def _angles(buf, j, count):
    """θ and β of one FK from ``buf[TR_A, j:]`` (0 where the definition has none)."""
    return (buf[TR_A, j] if count > 0 else 0.0), (buf[TR_A, j + 1] if count > 1 else 0.0)


@kernel(inline="always")
def reference_step(b, poses, cd, P, state, D, d, ws, buf, j, log):
    """First half of a control step: the measured cluster and the references (kernel).

    The FK from the angles in ``buf[TR_A, j:]`` (:func:`step_arguments`), the cluster
    error, and each robot's reference position and velocity (``D.r_d``, ``D.rdot_d``,
    clamped) and, in mode B, ω_id: what :func:`inner_law_step` takes once the tangent
    headings atan2(ẏ_id, ẋ_id) are known. Also the position entries of ``D.c`` and
    ``D.c_d`` (the metrics read them), and with ``log`` those of ``D.e_c`` and the
    reference-clamp flags.

    Parameters
    ----------
    b : int
        Run index into ``poses``, ``cd``, ``state`` and ``P``.
    poses : ndarray, shape (B, n, 3)
        Measured poses (m, m, rad).
    cd : ndarray, shape (B, 3, m)
        Desired position-cluster jets (value, first, second derivative).
    P : ControllerParams
        Controller configuration(s).
    state : ndarray, shape (B, 5n)
        Controller state.
    D : Diagnostics
        Row ``d`` receives the references.
    d : int
        Row of ``D``.
    ws : Workspace
        Scratch arrays.
    buf : ndarray, shape (TR_ROWS, C)
        Transcendental buffer with the FK angles of the run at ``j``.
    j : int
        The run's first FK column.
    log : bool
        Write the diagnostics only a log reads (the engine's recording; the Python API
        always): without it they are left as they were, and a step costs ~7 % less.
    """
    n = poses.shape[1]
    m = 2 * n
    p = b if P.k.shape[0] > 1 else 0
    mode = P.mode[p]
    defn = P.definition[p]
    count = _fk_count(defn)
    # measured cluster (position part) and its error
    theta, beta = _angles(buf, j, count)
    fk_position_angles(poses[b], defn, ws.cpos, ws.trig, theta, beta)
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
            theta, beta = _angles(buf, j + count, count)
            fk_position_angles(ws.pos, defn, ws.cv, ws.trig, theta, beta)  # c_v = FK(r_v)
            _resolved_rate(cd[b, 0], cd[b, 1], ws.cv, P.K[p], defn, ws)
        else:
            _resolved_rate(cd[b, 0], cd[b, 1], ws.cpos, P.K[p], defn, ws)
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
    for i in range(n):  # the inner law's inputs, through the diagnostics row
        vx, vy = ws.vel[i, 0], ws.vel[i, 1]
        for k in range(2):
            D.r_d[d, i, k] = ws.pos[i, k]
            D.rdot_d[d, i, k] = ws.vel[i, k]
        if mode == MODE_B:
            sp2 = vx * vx + vy * vy
            D.omega_d[d, i] = ((vx * ws.acc[i, 1] - vy * ws.acc[i, 0]) / sp2
                               if sp2 >= v_min * v_min else 0.0)
    for c in range(3):
        D.c[d, c] = ws.cpos[c]
        D.c_d[d, c] = cd[b, 0, c]
    for c in range(3, m):
        D.c[d, n + c] = ws.cpos[c]
        D.c_d[d, n + c] = cd[b, 0, c]
    if log:
        for c in range(3):
            D.e_c[d, c] = ws.ecp[c]
        for c in range(3, m):
            D.e_c[d, n + c] = ws.ecp[c]


@kernel(inline="always")
def tangent_arguments(D, d, buf, h):
    """The tangent headings' atan2 arguments (ẏ_id, ẋ_id) of one run's references into
    ``buf[TR_TY], buf[TR_TX]`` at ``h : h + n`` (kernel).

    Parameters
    ----------
    D : Diagnostics
        Row ``d`` holds the references (:func:`reference_step`).
    d : int
        Row of ``D``.
    buf : ndarray, shape (TR_ROWS, C)
        Transcendental buffer.
    h : int
        The run's first column.
    """
    for i in range(D.rdot_d.shape[1]):
        buf[TR_TY, h + i] = D.rdot_d[d, i, 1]
        buf[TR_TX, h + i] = D.rdot_d[d, i, 0]


@kernel(inline="always")
def inner_law_step(b, poses, cd, P, state, new_state, cmd, D, d, ws, buf, h, log):
    """Second half of a control step: headings, state and the synchronized inner law
    (kernel).

    Takes :func:`reference_step`'s references from row ``d`` of ``D``, the tangent
    headings atan2(ẏ_id, ẋ_id) from ``buf[TR_T, h:]`` and the sines and cosines of the
    measured headings from ``buf[TR_HS, h:]``, ``buf[TR_HC, h:]``.

    Parameters
    ----------
    b : int
        Run index into ``poses``, ``cd``, ``state``, ``new_state``, ``cmd`` and ``P``.
    poses : ndarray, shape (B, n, 3)
        Measured poses (m, m, rad).
    cd : ndarray, shape (B, 3, m)
        Desired position-cluster jets.
    P : ControllerParams
        Controller configuration(s).
    state, new_state : ndarray, shape (B, 5n)
        Controller state in, and out.
    cmd : ndarray, shape (B, n, 2)
        Raw commands out (v m/s, ω rad/s).
    D : Diagnostics
        Row ``d`` receives the step's signals.
    d : int
        Row of ``D``.
    ws : Workspace
        Scratch arrays; ``heading`` receives each robot's (q, sin q, cos q).
    buf : ndarray, shape (TR_ROWS, C)
        Transcendental buffer.
    h : int
        The run's first column of headings.
    log : bool
        Also write Δ, the raw commands and the relative headings φ of ``D.c``, ``D.c_d``
        and ``D.e_c``, which only a log reads (see :func:`reference_step`).
    """
    n = poses.shape[1]
    p = b if P.k.shape[0] > 1 else 0
    mode = P.mode[p]
    inv_dt = 1.0 / P.dt  # once a step, not a division per robot
    v_min = P.v_min[p]
    for i in range(n):
        vx, vy = D.rdot_d[d, i, 0], D.rdot_d[d, i, 1]
        sp2 = vx * vx + vy * vy  # the speed squared: no sqrt (v_min > 0, validated)
        qprev = state[b, 2 * n + i]
        valid = state[b, 4 * n + i] > 0.5
        wf = state[b, 3 * n + i]
        if sp2 >= v_min * v_min:
            qd = buf[TR_T, h + i]
            if mode == MODE_B:
                wd = D.omega_d[d, i]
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
            D.e[d, i, k] = 0.0 if mode == MODE_CLASSIC else D.r_d[d, i, k] - poses[b, i, k]
            new_state[b, 2 * i + k] = D.r_d[d, i, k] + (0.0 if mode == MODE_B else
                                                        D.rdot_d[d, i, k] * P.dt)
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
        dx /= n
        dy /= n
        q = poses[b, i, 2]
        sq, cq = buf[TR_HS, h + i], buf[TR_HC, h + i]
        ws.heading[i, 0], ws.heading[i, 1], ws.heading[i, 2] = q, sq, cq
        ux = D.rdot_d[d, i, 0] + k_sync * dx
        uy = D.rdot_d[d, i, 1] + k_sync * dy
        v = ux * cq + uy * sq
        w = D.omega_d[d, i] + P.k_q[p, i] * D.e_q[d, i]
        if log:
            D.delta[d, i, 0] = dx
            D.delta[d, i, 1] = dy
            D.v_raw[d, i] = v
            D.omega_raw[d, i] = w
        cmd[b, i, 0] = v  # the raw command: saturate_step (or a safety filter) comes next
        cmd[b, i, 1] = w
    if not log:
        return
    # the relative headings of the cluster vectors for the log: φ_id = q_id + θ_cd
    th, thd = D.c[d, 2], cd[b, 0, 2]
    for i in range(n):
        D.c[d, 3 + i] = wrap(poses[b, i, 2] + th)
        D.c_d[d, 3 + i] = wrap(D.q_d[d, i] + thd)
        D.e_c[d, 3 + i] = wrap(D.c_d[d, 3 + i] - D.c[d, 3 + i])


@kernel(inline="always")
def step_kernel(b, poses, cd, P, state, new_state, cmd, D, d, ws):
    """One control step of run ``b``: references and the synchronized inner law (kernel).

    :func:`step_arguments`, :func:`reference_step`, :func:`tangent_arguments` and
    :func:`inner_law_step`, each transcendental by :mod:`clustersync._fastmath` on the
    one-run buffer ``ws.lane``: the numbers of the engine, which runs the same stages over
    a group of runs. The commands it leaves in ``cmd`` are raw; :func:`saturate_step` (the
    next stage) brings them within the robot's limits.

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
    """
    n = poses.shape[1]
    buf = ws.lane
    count = step_arguments(b, poses, P, state, ws, buf, 0, 0)
    atan2_rows(buf, TR_AY, TR_AX, TR_A, count)
    sincos_rows(buf, TR_HQ, TR_HS, TR_HC, n)
    reference_step(b, poses, cd, P, state, D, d, ws, buf, 0, True)
    tangent_arguments(D, d, buf, 0)
    atan2_rows(buf, TR_TY, TR_TX, TR_T, n)
    inner_law_step(b, poses, cd, P, state, new_state, cmd, D, d, ws, buf, 0, True)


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
        Write v and omega too (see :func:`reference_step`).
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
        step_kernel(b, poses, cd, P, state, new_state, cmd, D, b, ws)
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
