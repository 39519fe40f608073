"""The closed loop, once: the stage kernels every driver calls, and the kinematic loop.

One control step of one run is a sequence of stages, each a compiled kernel here:

1. **disturbances** — :func:`~clustersync.disturbances.apply_kicks` (a kick acts at the
   first step at or after its time, :func:`~clustersync.disturbances.kick_due`); held,
   slipping or drifting robots act inside the plant
   (:func:`~clustersync.disturbances.disturbance_effects`);
2. **capture** — :func:`capture`: the motion-capture samples available after the latency,
   with noise and dropouts, at the capture rate;
3. **control step** — :func:`control_step`: the desired trajectory's jets and the
   controller (:func:`clustersync.control_step.step_kernel`), leaving *raw* commands (v, ω)
   in ``st.cmd``;
4. **safety filter** — :func:`safety_step`: the control-barrier-function QP of
   :mod:`clustersync.safety` on the raw commands, when the run's filter is on;
5. **saturation** — :func:`clustersync.control_step.saturate_step`, on the same (v, ω)
   currency;
6. **accounting** — :func:`account_step`: the metric signals from the true poses and the
   metric accumulation (:func:`clustersync.metrics.update`), and :func:`account_safety`
   (distances, clearances, collisions, the filter's activity);
7. **plant step** — :func:`plant_step`: the command delay (:func:`delayed_command`), the
   wheel mapping and limit (:func:`wheel_targets`), the motor lag (:func:`motor_lag_decay`)
   and the exact unicycle arc.

:func:`sense_and_control` runs stages 2–6 (the part every plant shares);
:func:`run_steps` adds 1 and 7 for the kinematic plant. The MuJoCo driver
(:mod:`clustersync.physics`) calls :func:`sense_and_control`,
:func:`~clustersync.disturbances.kick_due`, :func:`delayed_command`, :func:`wheel_targets`
and :func:`motor_lag_decay` around its own physics; the virtual robots and the bag replay
call :func:`~clustersync.disturbances.kick_due` and :func:`account_step`. A kick, a motor
lag or a command delay therefore means one thing in every driver.

:func:`run_steps` steps runs of a batch from control step ``k0`` to ``k1``;
:func:`advance_serial` calls it once for all the runs, :func:`advance_parallel` once per run
on every core, each thread claiming blocks of runs as it finishes the last (a slowed core
takes fewer). All loop state lives in explicit arrays
(:class:`EngineState`) so long runs can be advanced in chunks (progress bars, checkpoints).
Runs never interact and every path runs the same compiled :func:`run_steps`, so a batch of B
runs equals B single runs bit for bit, whatever the thread count.

Compilation (:mod:`clustersync._jit`): the stage kernels here are inlined by numba into
:func:`run_steps` (``inline="numba"``, thin wrappers); the math they call (controller step,
kinematics, trajectories, angles) by LLVM (``inline="always"``), each compiled and cached
once on its own. Inside :func:`run_steps` the arrays are borrowed views without reference
counts (:func:`clustersync._jit.borrowed`).

Layer: engine, above the core math and the scenario package (it imports the core only);
the batch lowering (:mod:`clustersync.batch`) builds its tables.

Random numbers come from a counter-based generator (splitmix64 of the run's key and the
sample's index), so a run's noise depends only on its seed, never on the batch it is in,
the chunking or the executor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import prange

from . import metrics as M
from . import obstacles as O
from ._jit import borrowed as _borrowed
from ._jit import fetch_add, kernel
from .angles import wrap
from .control_step import MODE_CLASSIC, make_workspace, saturate_step, step_kernel
from .disturbances import EPS_T, apply_kicks, disturbance_effects
from .kinematics import fk_position_kernel
from .robots import unicycle_arc, unicycle_arc_turned, wheel_from_body
from .safety import (
    F_ACTIVE,
    F_INFEASIBLE,
    F_STALLED,
    SF_ENABLED,
    SF_MARGIN,
    SF_RADIUS,
    filter_kernel,
    fresh_filter_workspace,
)
from .trajectories import eval_trajectory_kernel

# plant parameter columns
P_WHEEL_MAX, P_RW, P_B, P_LIMITS, P_LAG = range(5)
PLANT_COLS = 5
# sensing parameter columns
S_POS_NOISE, S_HEAD_NOISE, S_LATENCY, S_CAPTURE_PERIOD, S_DROPOUT = range(5)
SENSING_COLS = 5
# history record columns: pose at the substep's start, its body velocity, the additive
# world-frame velocity, and the substep's start time
H_X, H_Y, H_Q, H_V, H_W, H_VX, H_VY, H_WA, H_T = range(9)
H_COLS = 9


class EngineState(NamedTuple):
    """Every array the loop carries between steps (kernel storage; see
    :func:`clustersync.batch.new_state`).

    Attributes
    ----------
    poses : ndarray, shape (B, n, 3)
        True plant poses (m, m, rad).
    wheels : ndarray, shape (B, n, 2)
        Actual wheel speeds (rad/s): the motor-lag state.
    measured : ndarray, shape (B, n, 3)
        Last motion-capture sample per robot.
    next_capture : ndarray of int64, shape (B,)
        Index of the next capture sample.
    ctrl, ctrl_next : ndarray, shape (B, 5n)
        Controller state and the scratch for its next value.
    cmd : ndarray, shape (B, n, 2)
        Commands (v m/s, ω rad/s) of the current step.
    cmd_ring : ndarray, shape (B, R, n, 2)
        Commands waiting out the command delay of D steps; R ≥ D + 1 is a power of two
        (:func:`clustersync.batch.ring_size`), and so is H below: the kernels index both
        rings with a mask.
    history : ndarray, shape (B, H, n, H_COLS)
        Plant substeps, for sampling the pose between control instants.
    cd : ndarray, shape (B, 3, m)
        Desired position-cluster jets (value, first and second derivative) of the step.
    acc : ndarray, shape (B, metrics.SIZE)
        Metric accumulators.
    stall : ndarray, shape (B, n)
        The safety filter's stall clocks (s).
    filt : ndarray, shape (B, n, safety.F_COLS)
        The safety filter's outputs of the current step (:func:`safety_step`).
    """

    poses: np.ndarray
    wheels: np.ndarray
    measured: np.ndarray
    next_capture: np.ndarray
    ctrl: np.ndarray
    ctrl_next: np.ndarray
    cmd: np.ndarray
    cmd_ring: np.ndarray
    history: np.ndarray
    cd: np.ndarray
    acc: np.ndarray
    stall: np.ndarray
    filt: np.ndarray


class SafetyInputs(NamedTuple):
    """The safety stage's tables (kernel storage; :func:`clustersync.batch.safety_inputs`).

    Attributes
    ----------
    params : ndarray, shape (B, safety.SAFETY_COLS)
        Per run: filter on/off, ℓ, margin, γ, robot radius, stall time.
    obstacles : ndarray, shape (B, R, obstacles.OB_COLS)
        Per run obstacle table (padding rows ``OB_NONE``).
    record : ndarray, shape (B, T, n, safety.F_COLS)
        The filter's outputs of every step (written when recording; else (1, 1, n, F_COLS)).
    """

    params: np.ndarray
    obstacles: np.ndarray
    record: np.ndarray


@kernel(inline="always")
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@kernel(inline="always")
def _uniform(key, counter):
    """U[0, 1) from (key, counter): splitmix64, 53-bit mantissa."""
    z = _mix(key + np.uint64(counter) * np.uint64(0x9E3779B97F4A7C15))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel(inline="always")
def _normal(key, counter):
    """Standard normal from two uniforms (Box–Muller) at counters 2c and 2c + 1."""
    u1 = 1.0 - _uniform(key, 2 * counter)
    u2 = _uniform(key, 2 * counter + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@kernel(inline="always")
def _pose_at(st, b, i, tau, h, sub_now):
    """True pose of robot i at time tau ≤ now, exact from the substep history."""
    s = math.floor(tau / h + EPS_T)
    if s >= sub_now:
        return st.poses[b, i, 0], st.poses[b, i, 1], st.poses[b, i, 2]
    H = st.history.shape[1]
    if s < 0 or s < sub_now - H:
        s = max(0, sub_now - H)  # before the start (or the buffer): the oldest known pose
        tau = s * h
    rec = st.history[b, s & (H - 1), i]  # H is a power of two (batch.ring_size)
    dtau = tau - rec[H_T]
    x, y, q = unicycle_arc(rec[H_X], rec[H_Y], rec[H_Q], rec[H_V], rec[H_W], dtau)
    return x + rec[H_VX] * dtau, y + rec[H_VY] * dtau, wrap(q + rec[H_WA] * dtau)


@kernel(inline="always")
def history_needed(sensing, dt):
    """Whether :func:`capture` can read a past pose from the substep history.

    Without latency and with one capture per control period, every sample is taken at the
    control instant itself, from the current pose (:func:`_pose_at`), provided capture
    keeps pace with the steps from step 0 (the engine's loop does): the plant need not
    record its substeps.

    Parameters
    ----------
    sensing : ndarray, shape (SENSING_COLS,)
        The run's sensing parameters.
    dt : float
        Control period (s).

    Returns
    -------
    bool
    """
    return sensing[S_LATENCY] > 0 or sensing[S_CAPTURE_PERIOD] != dt


@kernel(inline="numba")
def capture(st, b, k, dt, h, n_sub, sensing, key):
    """Process every motion-capture sample available at control step ``k`` (stage 2).

    Samples are taken every capture period from the exact substep history, arrive after
    the latency, carry Gaussian noise and may be dropped (the last one is then held).

    Parameters
    ----------
    st : EngineState
        Reads ``poses``, ``history``; writes ``measured`` and ``next_capture``.
    b, k : int
        Run and control step.
    dt, h : float
        Control period and plant substep (s).
    n_sub : int
        Plant substeps per control step.
    sensing : ndarray, shape (SENSING_COLS,)
        Noise (m, rad), latency (s), capture period (s) and dropout probability.
    key : uint64
        The run's random key.
    """
    n = st.poses.shape[1]
    Tc = sensing[S_CAPTURE_PERIOD]
    if not history_needed(sensing, dt) and st.next_capture[b] == k and \
            sensing[S_DROPOUT] <= 0 and sensing[S_POS_NOISE] <= 0 and \
            sensing[S_HEAD_NOISE] <= 0:
        # exact sensing, in step: the one sample due is the current pose, as it is
        for i in range(n):
            for c in range(3):
                st.measured[b, i, c] = st.poses[b, i, c]
        st.next_capture[b] = k + 1
        return
    t_avail = k * dt - sensing[S_LATENCY]
    sub_now = k * n_sub
    while st.next_capture[b] * Tc <= t_avail + EPS_T:
        j = st.next_capture[b]
        tau = j * Tc
        for i in range(n):
            base = (j * n + i) * 4
            if sensing[S_DROPOUT] > 0 and _uniform(key, 2 * base + 7) < sensing[S_DROPOUT]:
                continue  # lost sample: hold the last one
            x, y, q = _pose_at(st, b, i, tau, h, sub_now)
            if sensing[S_POS_NOISE] > 0:
                x += sensing[S_POS_NOISE] * _normal(key, base)
                y += sensing[S_POS_NOISE] * _normal(key, base + 1)
            if sensing[S_HEAD_NOISE] > 0:
                q = wrap(q + sensing[S_HEAD_NOISE] * _normal(key, base + 2))
            st.measured[b, i, 0] = x
            st.measured[b, i, 1] = y
            st.measured[b, i, 2] = q
        st.next_capture[b] = j + 1


@kernel(inline="numba")
def control_step(b, t, coeffs, P, st, D, d, ws, log):
    """The desired trajectory at ``t`` and one controller step on the measured poses (stage 3).

    Parameters
    ----------
    b : int
        Run index.
    t : float
        Time of the control step (s).
    coeffs : ndarray, shape (m, W)
        The run's desired-trajectory coefficients.
    P : ControllerParams
        Controller configuration(s).
    st : EngineState
        Reads ``measured``; writes ``cd``, ``ctrl`` (advanced) and the raw ``cmd``.
    D : Diagnostics
        Row ``d`` receives the step's signals.
    d : int
        Row of ``D``.
    ws : Workspace
        Controller scratch arrays.
    log : bool
        Write the diagnostics only a log reads too (see
        :func:`clustersync.control_step.step_kernel`): the engine passes ``record``.
    """
    eval_trajectory_kernel(coeffs, t, st.cd[b, 0], st.cd[b, 1], st.cd[b, 2])
    step_kernel(b, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, d, ws, log)
    for j in range(st.ctrl.shape[1]):
        st.ctrl[b, j] = st.ctrl_next[b, j]


@kernel(inline="always")
def _signals(b, d, poses, D, P, out, ws, measured_true):
    """Metric signals of run b from the true poses and the step's references (uses the
    controller workspace's cv, u and acc as scratch: the step is done with them).
    ``measured_true``: the controller measured these very poses, so its c_d − c (``ws.ecp``),
    e_i, e_qi and S_G e (``ws.acc``) are the signals' numbers, bit for bit."""
    n = poses.shape[1]
    m = 2 * n
    p = b if P.k.shape[0] > 1 else 0
    defn = P.definition[p]
    tr = 0.0
    hd = 0.0
    sy = 0.0
    if measured_true:
        # the controller's own numbers: its c_d − c, e_i, e_qi and S_G e were computed from
        # these very poses, in the same order
        ec = ws.ecp
        for i in range(n):
            ex, ey = D.e[d, i, 0], D.e[d, i, 1]
            tr += ex * ex + ey * ey
            hd = max(hd, abs(D.e_q[d, i]))
            sy += ws.acc[i, 0] * ws.acc[i, 0] + ws.acc[i, 1] * ws.acc[i, 1]
    else:
        cpos = ws.cv
        fk_position_kernel(poses[b], defn, cpos, ws.trig)  # the controller is done with it
        ec = ws.u
        for j in range(3):
            ec[j] = D.c_d[d, j] - cpos[j]
        for j in range(3, m):
            ec[j] = D.c_d[d, n + j] - cpos[j]
        ec[2] = wrap(ec[2])
        if defn == 0:  # the triangle's β_c is an angle
            ec[5] = wrap(ec[5])
        classic = P.mode[p] == MODE_CLASSIC  # no reference positions, only velocities
        err = ws.acc  # the tracking errors e_i, once (the controller is done with ws.acc)
        for i in range(n):
            ex = 0.0 if classic else D.r_d[d, i, 0] - poses[b, i, 0]
            ey = 0.0 if classic else D.r_d[d, i, 1] - poses[b, i, 1]
            err[i, 0] = ex
            err[i, 1] = ey
            tr += ex * ex + ey * ey
            hd = max(hd, abs(wrap(D.q_d[d, i] - poses[b, i, 2])))
        for i in range(n):
            dx = 0.0
            dy = 0.0
            for j in range(n):
                dx += P.S_G[p, i, j] * err[j, 0]
                dy += P.S_G[p, i, j] * err[j, 1]
            sy += dx * dx + dy * dy
    sy /= n * n
    shape = 0.0
    for j in range(3, m):
        shape += ec[j] * ec[j]
    out[0] = math.sqrt(tr)
    out[1] = math.sqrt(ec[0] * ec[0] + ec[1] * ec[1])  # hypot is a slow libm call
    out[2] = abs(ec[2])
    out[3] = math.sqrt(shape)
    out[4] = hd
    out[5] = math.sqrt(sy)
    return 0.5 * tr


@kernel(inline="numba")
def account_step(b, d, t, dt, poses, D, P, sig, ws, acc, measured_true=False):
    """The step's metric signals, added to the run's accumulator (stage 6).

    The one measurement of a step, shared by the kinematic engine, the physics driver and
    the bag replay, so every plant is measured the same way.

    Parameters
    ----------
    b : int
        Run index into ``poses`` (and into ``P`` when it holds one row per run).
    d : int
        Row of ``D`` holding the step's diagnostics.
    t, dt : float
        Time of the step and control period (s).
    poses : ndarray, shape (B, n, 3)
        True poses (m, m, rad).
    D : Diagnostics
        The step's references, commands and flags.
    P : ControllerParams
        Mode and S_G.
    sig : ndarray, shape (6,)
        Scratch for the group signals.
    ws : Workspace
        Controller scratch arrays.
    acc : ndarray, shape (metrics.SIZE,)
        The run's accumulator.
    measured_true : bool
        The controller's step measured ``poses[b]`` itself (exact sensing): its cluster
        error, tracking and heading errors and S_G e are taken from the workspace and ``D``
        instead of the FK and the errors being computed again.
    """
    V = _signals(b, d, poses, D, P, sig, ws, measured_true)
    sat = D.saturated[d, 0]  # not the literal False: that types (and compiles) update twice
    wpk = 0.0
    for i in range(poses.shape[1]):
        sat = sat or D.saturated[d, i]
        wpk = max(wpk, abs(D.wheels[d, i, 0]), abs(D.wheels[d, i, 1]))
    M.update(acc, t, dt, sig, sat, wpk, V)


@kernel  # its own kernel: with fws None (no run filters) it compiles to nothing
def safety_step(b, k, t, dt, P, st, sf, record, fws):
    """The safety filter on run ``b``'s raw commands of step ``k`` (stage 3½).

    Between the control step and the saturation, on the same (v, ω) currency: the QP of
    :mod:`clustersync.safety` on the measured poses, the obstacles at ``t`` and the robot's
    limits. Runs whose filter is off pass unchanged (their ``st.filt`` rows stay as made).

    Parameters
    ----------
    b, k : int
        Run and control step.
    t, dt : float
        Time of the step and control period (s).
    P : ControllerParams
        The robot's limits and wheel geometry.
    st : EngineState
        Reads ``measured``; changes ``cmd``, ``stall`` and ``filt``.
    sf : SafetyInputs
        Parameters, obstacles and the record of the filter's outputs.
    record : bool
        Keep the step's outputs in ``sf.record[b, k]``.
    fws : safety.FilterWorkspace or None
        Scratch; None when no run of the batch filters (numba then prunes the stage, and
        the QP is never compiled for a batch without the filter).
    """
    if fws is None:
        return
    if sf.params[b, SF_ENABLED] > 0:
        p = b if P.k.shape[0] > 1 else 0
        filter_kernel(st.measured[b], st.cmd[b], t, sf.obstacles[b], sf.params[b], P.v_max[p],
                      P.omega_max[p], P.wheel_max[p], P.wheel_radius[p],
                      P.wheel_separation[p], st.stall[b], dt, st.filt[b], fws)
        if record:
            for i in range(st.filt.shape[1]):
                for c in range(st.filt.shape[2]):
                    sf.record[b, k, i, c] = st.filt[b, i, c]


@kernel(inline="numba")
def account_safety(t, dt, poses, params, table, filt, acc):
    """The step's safety measurements from the true poses, added to the run's accumulator
    (stage 6, beside :func:`account_step`).

    The smallest centre distance of two robots, the smallest body clearance to an obstacle
    (circle rim or wall, minus the robot radius), body overlaps, steps closer than the
    margin, and the filter's activity, infeasible and stalled steps.

    Parameters
    ----------
    t, dt : float
        Time of the step and control period (s).
    poses : ndarray, shape (n, 3)
        The run's true poses (m, m, rad).
    params : ndarray, shape (safety.SAFETY_COLS,)
        The run's safety parameters (robot radius, margin).
    table : ndarray, shape (R, obstacles.OB_COLS)
        The run's obstacles.
    filt : ndarray, shape (n, safety.F_COLS)
        The filter's outputs of the step.
    acc : ndarray, shape (metrics.SIZE,)
        The run's accumulator.
    """
    n = poses.shape[0]
    radius = params[SF_RADIUS]
    pair2 = math.inf  # the smallest squared distance: sqrt is monotone, so one sqrt at the end
    for i in range(n):
        for j in range(i + 1, n):
            pair2 = min(pair2, (poses[i, 0] - poses[j, 0]) ** 2
                        + (poses[i, 1] - poses[j, 1]) ** 2)
    pair = math.sqrt(pair2)
    clear = math.inf
    for i in range(n):
        clear = min(clear, O.point_clearance_kernel(table, poses[i, 0], poses[i, 1], t)
                    - radius)
    active = False
    infeasible = False
    stalled = False
    if params[SF_ENABLED] > 0:  # without the filter its rows stay as made: zeros
        for i in range(n):
            active = active or filt[i, F_ACTIVE] > 0
            infeasible = infeasible or filt[i, F_INFEASIBLE] > 0
            stalled = stalled or filt[i, F_STALLED] > 0
    M.update_safety(acc, dt, pair, clear, 2.0 * radius, params[SF_MARGIN], active,
                    infeasible, stalled)


# a step's first arguments and the loop buffers every stage wrapper passes on, documented once
_STEP_ARGS = """\
    b, k, n_steps : int
        Run, control step and the run's number of steps.
    dt : float
        Control period (s).
"""
_STAGE_BUFFERS = """\
    st : EngineState
        Loop state.
    D : Diagnostics
        Diagnostics buffer: row b·n_steps + k when recording, else b.
    record : bool
        Keep every step (poses, measured poses, diagnostics).
    rec_poses, rec_measured : ndarray, shape (B, T, n, 3)
        Recorded true and measured poses (written when ``record``).
    sig : ndarray, shape (6,)
        Scratch for the metric signals.
    ws : Workspace
        Controller scratch arrays.
    sf : SafetyInputs
        The safety filter's tables.
    fws : safety.FilterWorkspace or None
        The safety filter's scratch; None when no run of the batch filters.
"""


def _stage_doc(func):
    """Fill the ``{step}`` and ``{buffers}`` of a stage wrapper's docstring with
    :data:`_STEP_ARGS` and :data:`_STAGE_BUFFERS`."""
    func.__doc__ = func.__doc__.replace("{step}", _STEP_ARGS).replace("{buffers}",
                                                                      _STAGE_BUFFERS)
    return func


@kernel(inline="numba")
@_stage_doc
def sense_and_control(b, k, n_steps, dt, n_sub, coeffs, P, sensing, key, st, D, record,
                      rec_poses, rec_measured, sig, ws, sf, fws):
    """Stages 2–6 of control step ``k`` of run ``b``: what every plant shares.

    Parameters
    ----------
{step}    n_sub : int
        Plant substeps per control step.
    coeffs : ndarray, shape (m, W)
        The run's desired-trajectory coefficients.
    P : ControllerParams
        Controller configuration(s).
    sensing : ndarray, shape (SENSING_COLS,)
        The run's sensing parameters.
    key : uint64
        The run's random key.
{buffers}
    Returns
    -------
    int
        The diagnostics row written.
    """
    t = k * dt
    capture(st, b, k, dt, dt / n_sub, n_sub, sensing, key)
    d = b * n_steps + k if record else b
    control_step(b, t, coeffs, P, st, D, d, ws, record)
    after_control(b, k, n_steps, dt, P, st, D, record, rec_poses, rec_measured, sig, ws, sf,
                  fws)
    return d


@kernel(inline="numba")
@_stage_doc
def after_control(b, k, n_steps, dt, P, st, D, record, rec_poses, rec_measured, sig, ws, sf,
                  fws):
    """Stages 3½–6 of control step ``k`` of run ``b``: what follows the control step.

    The safety filter, the saturation, the metrics and the recording
    (:func:`sense_and_control` calls it after :func:`control_step`; :func:`precompile_tail`
    compiles it alone).

    Parameters
    ----------
{step}    P : ControllerParams
        Controller configuration(s).
{buffers}    """
    t = k * dt
    d = b * n_steps + k if record else b
    safety_step(b, k, t, dt, P, st, sf, record, fws)
    saturate_step(b, P, st.cmd, D, d, record)
    # with exact sensing the controller's FK (of the measured poses) is that of the true ones
    account_step(b, d, t, dt, st.poses, D, P, sig, ws, st.acc[b],
                 _same_poses(st.measured, st.poses, b))
    account_safety(t, dt, st.poses[b], sf.params[b], sf.obstacles[b], st.filt[b], st.acc[b])
    if record:
        for i in range(st.poses.shape[1]):
            for c in range(3):
                rec_poses[b, k, i, c] = st.poses[b, i, c]
                rec_measured[b, k, i, c] = st.measured[b, i, c]


@kernel(inline="always")
def _same_poses(first, second, b):
    """Whether run ``b``'s poses in ``first`` and ``second`` (B, n, 3) are equal, value for
    value."""
    for i in range(first.shape[1]):
        for c in range(3):
            if first[b, i, c] != second[b, i, c]:
                return False
    return True


@kernel(inline="always")
def delayed_command(st, b, k, delay):
    """Queue run ``b``'s command of step ``k`` and return the slot of the one to apply.

    Parameters
    ----------
    st : EngineState
        Reads ``cmd``; writes ``cmd_ring``.
    b, k : int
        Run and control step.
    delay : int
        Command delay in control steps.

    Returns
    -------
    int
        Index into ``st.cmd_ring[b]`` of the command that acts now, or −1 while the first
        command is still on its way (the robots then stand still).
    """
    R = st.cmd_ring.shape[1]  # a power of two (batch.ring_size): a mask, not a division
    slot = k & (R - 1)
    for i in range(st.cmd.shape[1]):
        st.cmd_ring[b, slot, i, 0] = st.cmd[b, i, 0]
        st.cmd_ring[b, slot, i, 1] = st.cmd[b, i, 1]
    return (k - delay) & (R - 1) if k - delay >= 0 else -1


@kernel(inline="always")
def wheel_limit(plant):
    """The plant's wheel-speed limit (rad/s): inf when ``actuation.limits`` is off.

    Parameters
    ----------
    plant : ndarray, shape (PLANT_COLS,)
        Wheel limit (rad/s), wheel radius and separation (m), limits flag, motor lag (s).

    Returns
    -------
    float
    """
    return plant[P_WHEEL_MAX] if plant[P_LIMITS] > 0 else math.inf


@kernel(inline="always")
def wheel_targets(v, w, r_w, b, wheel_max):
    """Wheel-speed targets of a command, within the plant's wheel limit.

    Parameters
    ----------
    v, w : float
        Command (m/s, rad/s).
    r_w, b : float
        Wheel radius and separation (m).
    wheel_max : float
        Wheel-speed limit (rad/s), inf for none (:func:`wheel_limit`).

    Returns
    -------
    tuple of float
        (ω_R, ω_L) in rad/s.
    """
    wr, wl = wheel_from_body(v, w, r_w, b)
    if wheel_max < math.inf:
        wr = min(max(wr, -wheel_max), wheel_max)
        wl = min(max(wl, -wheel_max), wheel_max)
    return wr, wl


@kernel(inline="always")
def motor_lag_decay(h, lag):
    """Per-substep decay of the first-order motor lag: exp(−h/lag), 0 without a lag.

    Parameters
    ----------
    h : float
        Substep (s).
    lag : float
        Lag time constant (s), 0 for none.

    Returns
    -------
    float
    """
    return math.exp(-h / lag) if lag > 0 else 0.0


@kernel(inline="numba")
def plant_step(st, b, k, dt, n_sub, plant, dists, delay, ws, keep_history):
    """Integrate run ``b``'s kinematic plant over [t_k, t_k + dt) (stage 7).

    Parameters
    ----------
    st : EngineState
        Reads ``cmd``; writes ``cmd_ring``, ``wheels``, ``history``, ``poses`` and the
        applied wheel-speed peak in ``acc``.
    b, k : int
        Run and control step.
    dt : float
        Control period (s).
    n_sub : int
        Plant substeps per control step.
    plant : ndarray, shape (PLANT_COLS,)
        The run's plant parameters.
    dists : ndarray, shape (R, DIST_COLS)
        The run's disturbance table.
    delay : int
        Command delay in control steps.
    ws : Workspace
        The controller's scratch: its ``heading`` (sin and cos of each measured heading of
        this step) spares the first substep's sin and cos where the true heading is the
        same number (exact sensing).
    keep_history : bool
        Record the substeps in ``st.history`` (:func:`history_needed`; a driver whose
        capture may start behind the plant keeps it always).
    """
    n = st.poses.shape[1]
    h = dt / n_sub
    applied = delayed_command(st, b, k, delay)
    rw, wb, wmax = plant[P_RW], plant[P_B], wheel_limit(plant)
    rw_per_wb = rw / wb  # once: a division per robot-substep is a long-latency instruction
    decay = motor_lag_decay(h, plant[P_LAG])
    H = st.history.shape[1]
    applied_peak = 0.0
    for s in range(n_sub):
        sub = k * n_sub + s
        t = sub * h
        for i in range(n):
            v_cmd = st.cmd_ring[b, applied, i, 0] if applied >= 0 else 0.0
            w_cmd = st.cmd_ring[b, applied, i, 1] if applied >= 0 else 0.0
            wr, wl = wheel_targets(v_cmd, w_cmd, rw, wb, wmax)
            # the motor target after the plant's limit (slip changes ground speed, not it)
            applied_peak = max(applied_peak, abs(wr), abs(wl))
            wr = wr + (st.wheels[b, i, 0] - wr) * decay
            wl = wl + (st.wheels[b, i, 1] - wl) * decay
            st.wheels[b, i, 0] = wr
            st.wheels[b, i, 1] = wl
            blocked, fr, fl, vx, vy, wa = disturbance_effects(dists, i, t)
            wr *= fr
            wl *= fl
            v = 0.5 * rw * (wr + wl)
            w = rw_per_wb * (wr - wl)
            if blocked:  # held by hand: the wheels stand still too
                v = w = vx = vy = wa = 0.0
                st.wheels[b, i, 0] = 0.0
                st.wheels[b, i, 1] = 0.0
            x, y, q = st.poses[b, i, 0], st.poses[b, i, 1], st.poses[b, i, 2]
            if keep_history:
                rec = st.history[b, sub & (H - 1), i]
                rec[H_X], rec[H_Y], rec[H_Q], rec[H_V], rec[H_W] = x, y, q, v, w
                rec[H_VX], rec[H_VY], rec[H_WA], rec[H_T] = vx, vy, wa, t
            if s == 0 and q == ws.heading[i, 0]:  # the inner law's sin and cos of this q
                sq, cq = ws.heading[i, 1], ws.heading[i, 2]
            else:  # the same numbers, computed (so a plant's result never depends on it)
                sq, cq = math.sin(q), math.cos(q)
            x, y, q = unicycle_arc_turned(x, y, q, sq, cq, v, w, h)
            st.poses[b, i, 0] = x + vx * h
            st.poses[b, i, 1] = y + vy * h
            st.poses[b, i, 2] = wrap(q + wa * h)
    M.note_applied_wheels(st.acc[b], applied_peak)


@kernel(nogil=True)  # the sweep's threads step chunks side by side
@_stage_doc
def run_steps(b0, b1, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay,
              keys, st, D, record, rec_poses, rec_measured, sig, ws, sf, fws):
    """Advance runs ``b0 … b1 − 1`` of the kinematic plant from control step ``k0`` to ``k1``.

    Each step is stages 1–7 (module notes): kicks, :func:`sense_and_control`, and
    :func:`plant_step` (except after the last step). Runs one after another, each over its
    steps; a run's result never depends on the others.

    Parameters
    ----------
    b0, b1 : int
        First run and end run (exclusive).
    k0, k1, n_steps : int
        First step, end step (exclusive) and the runs' number of steps.
    dt : float
        Control period (s).
    n_sub : ndarray of int64, shape (B,)
        Plant substeps per control step of each run.
    coeffs : ndarray, shape (B, m, W)
        Desired-trajectory coefficients.
    P : ControllerParams
        Controller configuration(s).
    plant, sensing, dists : ndarray
        Per-run plant, sensing and disturbance tables, shapes (B, ...).
    delay : ndarray of int64, shape (B,)
        Command delay of each run (control steps).
    keys : ndarray of uint64, shape (B,)
        Random keys.
{buffers}    """
    # The caller holds every argument for the whole call, so the loop can use borrowed views
    # (no reference count): a counted array costs two atomic operations per view, NamedTuple
    # member or call argument, which made the step 2× slower (docs/performance.md).
    n_sub, coeffs, P, plant, sensing, dists, delay, keys, st, D, rec_poses, rec_measured, \
        sig, ws, sf, fws = _borrowed((n_sub, coeffs, P, plant, sensing, dists, delay, keys, st,
                                      D, rec_poses, rec_measured, sig, ws, sf, fws))
    for b in range(b0, b1):
        keep_history = history_needed(sensing[b], dt)  # a run's sensing is fixed
        for k in range(k0, k1):
            apply_kicks(st.poses, b, k * dt, dt, dists[b])
            sense_and_control(b, k, n_steps, dt, n_sub[b], coeffs[b], P, sensing[b], keys[b],
                              st, D, record, rec_poses, rec_measured, sig, ws, sf, fws)
            if k < n_steps - 1:
                plant_step(st, b, k, dt, n_sub[b], plant[b], dists[b], delay[b], ws,
                           keep_history)


_ADVANCE_PARAMETERS = """

    Parameters
    ----------
    k0, k1, n_steps : int
        First step, end step (exclusive) and the runs' number of steps.
    dt : float
        Control period (s).
    n_sub : ndarray of int64, shape (B,)
        Plant substeps per control step of each run.
    coeffs : ndarray, shape (B, m, W)
        Desired-trajectory coefficients.
    P : ControllerParams
        Controller configurations.
    plant, sensing, dists : ndarray
        Per-run plant, sensing and disturbance tables, shapes (B, ...).
    delay : ndarray of int64, shape (B,)
        Command delay of each run (control steps).
    keys : ndarray of uint64, shape (B,)
        Random keys.
    st : EngineState
        Loop state.
    D : Diagnostics
        Diagnostics buffer.
    record : bool
        Keep every step.
    rec_poses, rec_measured : ndarray, shape (B, T, n, 3)
        Recorded true and measured poses.
    sf : SafetyInputs
        The safety filter's tables.
    filter_shape : ndarray of int64 or None
        (n, obstacle rows) of the filter's scratch (:func:`clustersync.batch.filter_shape`),
        None when no run of the batch filters: the engine is then compiled without the
        filter stage.
    """


def _advance_doc(summary: str):
    """Give an advance function ``summary`` and the parameters both share."""
    def document(func):
        func.__doc__ = summary + _ADVANCE_PARAMETERS
        return func
    return document


@_advance_doc("""Advance every run of a batch from control step ``k0`` to ``k1`` on one core.

    One compiled call of :func:`run_steps` over all the runs.""")
def advance_serial(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay, keys,
                   st, D, record, rec_poses, rec_measured, sf, filter_shape):
    run_steps(*_serial_arguments(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists,
                                 delay, keys, st, D, record, rec_poses, rec_measured, sf,
                                 filter_shape))


def _serial_arguments(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay,
                      keys, st, D, record, rec_poses, rec_measured, sf, filter_shape):
    """:func:`run_steps`' arguments for every run of the batch, with fresh scratch."""
    return (0, st.poses.shape[0], k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing,
            dists, delay, keys, st, D, record, rec_poses, rec_measured, np.empty(6),
            make_workspace(st.poses.shape[1]), sf, fresh_filter_workspace(filter_shape))


@kernel
def _tail_steps(b0, b1, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay,
                keys, st, D, record, rec_poses, rec_measured, sig, ws, sf, fws):
    """The stages of :func:`run_steps` after the control step, and the plant: compiled by
    :func:`precompile_tail`, never run. Its callees are typed exactly as in
    :func:`run_steps` (same arguments, same inlined stage bodies), so their cache entries
    are the ones :func:`run_steps` loads."""
    n_sub, coeffs, P, plant, sensing, dists, delay, keys, st, D, rec_poses, rec_measured, \
        sig, ws, sf, fws = _borrowed((n_sub, coeffs, P, plant, sensing, dists, delay, keys, st,
                                      D, rec_poses, rec_measured, sig, ws, sf, fws))
    for b in range(b0, b1):
        keep_history = history_needed(sensing[b], dt)
        for k in range(k0, k1):
            after_control(b, k, n_steps, dt, P, st, D, record, rec_poses, rec_measured, sig, ws,
                          sf, fws)
            plant_step(st, b, k, dt, n_sub[b], plant[b], dists[b], delay[b], ws, keep_history)


#: The stage wrappers whose kernels :func:`precompile_tail` compiles.
TAIL_STAGES = (after_control, plant_step)


@_advance_doc("""Compile, without running, the kernels of the stages after the control step
    (:data:`TAIL_STAGES`) for the arguments :func:`advance_serial` would take, into numba's
    on-disk cache.

    A cold start runs it in a second process (:func:`clustersync.sim.warm_up`) while the
    first compiles the rest of :func:`run_steps`, which then loads these kernels from the
    cache instead of compiling them.""")
def precompile_tail(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay, keys,
                    st, D, record, rec_poses, rec_measured, sf, filter_shape):
    import numba

    args = _serial_arguments(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists,
                             delay, keys, st, D, record, rec_poses, rec_measured, sf,
                             filter_shape)
    _tail_steps.compile(tuple(numba.typeof(a) for a in args))


@kernel(nogil=True)
def _claimed_runs(counter, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists,
                  delay, keys, st, D, record, rec_poses, rec_measured, sf, filter_shape):
    """Step blocks of runs claimed through ``counter`` until none is left:
    :func:`advance_parallel`'s work on one thread.

    ``counter`` (int64, 4) counts the threads, the blocks taken, and those taken from the
    front and from the back (:func:`clustersync._jit.fetch_add`). Threads take turns at
    starting from the front and from the back of the batch, so two threads step runs far
    apart until they meet: neighbouring runs on two threads would write the same cache lines
    of the state at every step (one run's poses are 72 bytes, its saturation flags 3), which
    made the loop 3× slower when every thread took runs from the front one at a time."""
    B = st.poses.shape[0]
    block = max(1, min(32, B // 16))
    blocks = (B + block - 1) // block
    from_back = fetch_add(counter, 0, 1) % 2 == 1
    while fetch_add(counter, 1, 1) < blocks:  # a block is left: take the next at our end
        j = blocks - 1 - fetch_add(counter, 3, 1) if from_back else fetch_add(counter, 2, 1)
        for b in range(j * block, min((j + 1) * block, B)):
            run_steps(b, b + 1, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists,
                      delay, keys, st, D, record, rec_poses, rec_measured, np.empty(6),
                      make_workspace(st.poses.shape[1]), sf,
                      fresh_filter_workspace(filter_shape))


@kernel(parallel=True)
@_advance_doc("""Advance every run of a batch from control step ``k0`` to ``k1``, runs spread
    over the CPU cores.

    Each thread claims blocks of up to 32 runs, from the front or from the back of the
    batch, as it finishes the last (:func:`_claimed_runs`), so a core that another process
    slows takes fewer runs and the threads finish together (``benchmarks/balance.py``).
    Each run is one call of :func:`run_steps` (the same compiled code as
    :func:`advance_serial`), so a batch's results do not depend on the thread count or on
    which thread stepped which run.""")
def advance_parallel(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay,
                     keys, st, D, record, rec_poses, rec_measured, sf, filter_shape):
    # Runs are claimed in blocks through a shared counter, not split in equal halves up
    # front: a thread on a core that someone else slows takes fewer runs, and the threads
    # finish together. A thread's first iteration claims blocks until none is left; its
    # other iterations find none. The prange body only calls _claimed_runs: parfor
    # transforms nothing inside it.
    counter = np.zeros(4, np.int64)
    for _ in prange(st.poses.shape[0]):
        _claimed_runs(counter, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists,
                      delay, keys, st, D, record, rec_poses, rec_measured, sf, filter_shape)
