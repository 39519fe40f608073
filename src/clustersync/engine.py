"""The compiled closed loop (internal): sensing → controller → actuation → plant, per run.

One function, :func:`advance`, steps every run of a batch from control step ``k0`` to
``k1``; all loop state lives in explicit arrays (:class:`EngineState`) so long runs can be
advanced in chunks (progress bars, checkpoints). It is compiled twice from the same Python
source: serially, and with ``parallel=True`` where ``prange`` spreads runs over cores. Runs
never interact, so a batch of B runs equals B single runs bit for bit.

Random numbers come from a counter-based generator (splitmix64 of the run's key and the
sample's index), so a run's noise depends only on its seed, never on the batch it is in,
the chunking or the executor.
"""

from __future__ import annotations

import math
import types
from typing import NamedTuple

import numpy as np
from numba import prange

from . import metrics as M
from ._jit import kernel
from .angles import wrap
from .controllers import make_workspace, step_kernel
from .kinematics import fk_position_kernel
from .robots import unicycle_arc
from .trajectories import eval_trajectory_kernel

# disturbance table columns: type, robot (0-based), t0, t1, a, b, c
DIST_NONE, DIST_KICK, DIST_BLOCK, DIST_SLIP, DIST_VELOCITY = 0, 1, 2, 3, 4
DIST_COLS = 7
# plant parameter columns
P_WHEEL_MAX, P_RW, P_B, P_LIMITS, P_LAG = range(5)
PLANT_COLS = 5
# sensing parameter columns
S_POS_NOISE, S_HEAD_NOISE, S_LATENCY, S_CAPTURE_PERIOD, S_DROPOUT = range(5)
SENSING_COLS = 5
# history record columns: x, y, q, v, w, vx, vy, wa, t_start
H_COLS = 9

_EPS_T = 1e-9  # s: tolerance when comparing sample instants


class EngineState(NamedTuple):
    """Every array the loop carries between steps (see :func:`new_state`)."""

    poses: np.ndarray  # (B, n, 3) true plant poses
    wheels: np.ndarray  # (B, n, 2) actual wheel speeds (motor lag state)
    measured: np.ndarray  # (B, n, 3) last motion-capture sample per robot
    next_capture: np.ndarray  # (B,) int64 index of the next capture sample
    ctrl: np.ndarray  # (B, S) controller state
    ctrl_next: np.ndarray  # (B, S) scratch for the controller's new state
    cmd: np.ndarray  # (B, n, 2) commands of the current step
    cmd_ring: np.ndarray  # (B, D + 1, n, 2) commands waiting out the command delay
    history: np.ndarray  # (B, H, n, H_COLS) plant substeps, for sampling between steps
    cd: np.ndarray  # (B, 3, m) desired jets of the current step
    acc: np.ndarray  # (B, metrics.SIZE) metric accumulators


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
def _active(dist, t):
    return dist[2] - _EPS_T <= t < dist[3] - _EPS_T


@kernel(inline="always")
def _pose_at(st, b, i, tau, h, sub_now):
    """True pose of robot i at time tau ≤ now, exact from the substep history."""
    s = math.floor(tau / h + _EPS_T)
    if s >= sub_now:
        return st.poses[b, i, 0], st.poses[b, i, 1], st.poses[b, i, 2]
    H = st.history.shape[1]
    if s < 0 or s < sub_now - H:
        s = max(0, sub_now - H)  # before the start (or the buffer): the oldest known pose
        tau = s * h
    rec = st.history[b, s % H, i]
    dtau = tau - rec[8]
    x, y, q = unicycle_arc(rec[0], rec[1], rec[2], rec[3], rec[4], dtau)
    return x + rec[5] * dtau, y + rec[6] * dtau, wrap(q + rec[7] * dtau)


@kernel(inline="always")
def _capture(st, b, k, dt, h, n_sub, sensing, key):
    """Process every capture sample available at control step k (after the latency)."""
    n = st.poses.shape[1]
    Tc = sensing[S_CAPTURE_PERIOD]
    t_avail = k * dt - sensing[S_LATENCY]
    sub_now = k * n_sub
    while st.next_capture[b] * Tc <= t_avail + _EPS_T:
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


@kernel(inline="always")
def _signals(b, d, st, D, P, out, ws):
    """Metric signals of run b from the true poses and the step's references (uses the
    controller workspace's cv and u as scratch: the step is done with them)."""
    n = st.poses.shape[1]
    m = 2 * n
    p = b if P.k.shape[0] > 1 else 0
    cpos = ws.cv
    fk_position_kernel(st.poses[b], cpos)
    ec = ws.u
    for j in range(3):
        ec[j] = D.c_d[d, j] - cpos[j]
    for j in range(3, m):
        ec[j] = D.c_d[d, n + j] - cpos[j]
    ec[2] = wrap(ec[2])
    if n == 3:
        ec[5] = wrap(ec[5])
    tr = 0.0
    hd = 0.0
    sy = 0.0
    for i in range(n):
        ex = D.r_d[d, i, 0] - st.poses[b, i, 0]
        ey = D.r_d[d, i, 1] - st.poses[b, i, 1]
        if P.mode[p] == 3:  # classic: no reference positions, only velocities
            ex = 0.0
            ey = 0.0
        tr += ex * ex + ey * ey
        hd = max(hd, abs(wrap(D.q_d[d, i] - st.poses[b, i, 2])))
        dx = 0.0
        dy = 0.0
        for j in range(n):
            ejx = D.r_d[d, j, 0] - st.poses[b, j, 0]
            ejy = D.r_d[d, j, 1] - st.poses[b, j, 1]
            if P.mode[p] == 3:
                ejx = 0.0
                ejy = 0.0
            dx += P.S_G[p, i, j] * ejx
            dy += P.S_G[p, i, j] * ejy
        sy += (dx * dx + dy * dy) / (n * n)
    shape = 0.0
    for j in range(3, m):
        shape += ec[j] * ec[j]
    out[0] = math.sqrt(tr)
    out[1] = math.hypot(ec[0], ec[1])
    out[2] = abs(ec[2])
    out[3] = math.sqrt(shape)
    out[4] = hd
    out[5] = math.sqrt(sy)
    return 0.5 * tr


@kernel(inline="always")
def account_step(b, d, t, dt, st, D, P, sig, ws, acc):
    """The step's metric signals (true poses of run b, diagnostics row d) added to the
    accumulator row ``acc`` — shared by the kinematic engine, the physics plant and the bag
    replay, so every plant is measured the same way."""
    V = _signals(b, d, st, D, P, sig, ws)
    sat = False
    wpk = 0.0
    for i in range(st.poses.shape[1]):
        sat = sat or D.saturated[d, i]
        wpk = max(wpk, abs(D.wheels[d, i, 0]), abs(D.wheels[d, i, 1]))
    M.update(acc, t, dt, sig, sat, wpk, V)


@kernel(inline="always")
def _plant(st, b, k, dt, n_sub, plant, dists, delay):
    """Integrate run b's plant over [t_k, t_k + dt) with the delayed command."""
    n = st.poses.shape[1]
    h = dt / n_sub
    R = st.cmd_ring.shape[1]
    slot = k % R
    for i in range(n):
        st.cmd_ring[b, slot, i, 0] = st.cmd[b, i, 0]
        st.cmd_ring[b, slot, i, 1] = st.cmd[b, i, 1]
    applied = (k - delay) % R
    have_cmd = k - delay >= 0
    rw, wb = plant[P_RW], plant[P_B]
    lag = plant[P_LAG]
    decay = math.exp(-h / lag) if lag > 0 else 0.0
    H = st.history.shape[1]
    applied_peak = 0.0
    for s in range(n_sub):
        sub = k * n_sub + s
        t = sub * h
        for i in range(n):
            v_cmd = st.cmd_ring[b, applied, i, 0] if have_cmd else 0.0
            w_cmd = st.cmd_ring[b, applied, i, 1] if have_cmd else 0.0
            wr = (v_cmd + 0.5 * wb * w_cmd) / rw
            wl = (v_cmd - 0.5 * wb * w_cmd) / rw
            if plant[P_LIMITS] > 0:
                wmax = plant[P_WHEEL_MAX]
                wr = min(max(wr, -wmax), wmax)
                wl = min(max(wl, -wmax), wmax)
            # the motor target after the plant's limit (slip changes ground speed, not it)
            applied_peak = max(applied_peak, abs(wr), abs(wl))
            wr = wr + (st.wheels[b, i, 0] - wr) * decay
            wl = wl + (st.wheels[b, i, 1] - wl) * decay
            st.wheels[b, i, 0] = wr
            st.wheels[b, i, 1] = wl
            vx = 0.0
            vy = 0.0
            wa = 0.0
            blocked = False
            for r in range(dists.shape[0]):
                dist = dists[r]
                if int(dist[1]) != i or not _active(dist, t):
                    continue
                kind = int(dist[0])
                if kind == DIST_BLOCK:
                    blocked = True
                elif kind == DIST_SLIP:
                    if dist[4] < 0.5:
                        wr *= dist[5]
                    else:
                        wl *= dist[5]
                elif kind == DIST_VELOCITY:
                    vx += dist[4]
                    vy += dist[5]
                    wa += dist[6]
            v = 0.5 * rw * (wr + wl)
            w = rw * (wr - wl) / wb
            if blocked:  # held by hand: the wheels stand still too
                v = w = vx = vy = wa = 0.0
                st.wheels[b, i, 0] = 0.0
                st.wheels[b, i, 1] = 0.0
            rec = st.history[b, sub % H, i]
            x, y, q = st.poses[b, i, 0], st.poses[b, i, 1], st.poses[b, i, 2]
            rec[0], rec[1], rec[2], rec[3], rec[4] = x, y, q, v, w
            rec[5], rec[6], rec[7], rec[8] = vx, vy, wa, t
            x, y, q = unicycle_arc(x, y, q, v, w, h)
            st.poses[b, i, 0] = x + vx * h
            st.poses[b, i, 1] = y + vy * h
            st.poses[b, i, 2] = wrap(q + wa * h)
    M.note_applied_wheels(st.acc[b], applied_peak)


@kernel
def run_steps(b, k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay, key,
               st, D, record, rec_poses, rec_measured, sig, ws):
    """Advance run b from step k0 to k1 (the whole closed loop of one run)."""
    h = dt / n_sub
    for k in range(k0, k1):
        t = k * dt
        for r in range(dists.shape[0]):  # kicks act at the first step at or after t0
            dist = dists[r]
            if int(dist[0]) == DIST_KICK and t >= dist[2] - _EPS_T > t - dt:
                i = int(dist[1])
                st.poses[b, i, 0] += dist[4]
                st.poses[b, i, 1] += dist[5]
                st.poses[b, i, 2] = wrap(st.poses[b, i, 2] + dist[6])
        _capture(st, b, k, dt, h, n_sub, sensing, key)
        eval_trajectory_kernel(coeffs, t, st.cd[b, 0], st.cd[b, 1], st.cd[b, 2])
        d = b * n_steps + k if record else b
        step_kernel(b, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, d, ws)
        st.ctrl[b, :] = st.ctrl_next[b, :]
        account_step(b, d, t, dt, st, D, P, sig, ws, st.acc[b])
        if record:
            rec_poses[b, k] = st.poses[b]
            rec_measured[b, k] = st.measured[b]
        if k < n_steps - 1:
            _plant(st, b, k, dt, n_sub, plant, dists, delay)


def _advance_py(k0, k1, n_steps, dt, n_sub, coeffs, P, plant, sensing, dists, delay, keys,
                st, D, record, rec_poses, rec_measured):
    # the prange body only calls compiled helpers: parfor transforms nothing inside them
    for run in prange(st.poses.shape[0]):
        b = np.int64(run)  # prange may index with uint64; keep index arithmetic integral
        run_steps(b, k0, k1, n_steps, dt, n_sub[b], coeffs[b], P, plant[b], sensing[b],
                   dists[b], delay[b], keys[b], st, D, record, rec_poses, rec_measured,
                   np.empty(6), make_workspace(st.poses.shape[1]))


def _renamed(func, name: str):
    """The same function under another name: numba's on-disk cache keys entries by the
    function's qualified name and signature, not by the compile flags, so the serial and
    the parallel build of one source need distinct names or they overwrite each other."""
    f = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__,
                           func.__closure__)
    f.__qualname__ = name
    f.__module__ = func.__module__
    return f


#: The loop compiled for one core, and with runs spread over cores by ``prange``.
advance_serial = kernel(_renamed(_advance_py, "advance_serial"))
advance_parallel = kernel(_renamed(_advance_py, "advance_parallel"), parallel=True)
