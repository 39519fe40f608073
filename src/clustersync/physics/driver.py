"""The physics driver: the closed loop with the MuJoCo plant (:func:`simulate_physics`) and the
dispatch of mixed batches (:func:`simulate_mixed`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from .. import engine as E
from .._jit import kernel
from ..controllers import make_workspace, step_kernel
from ..errors import RangeError
from ..metrics import note_applied_wheels
from ..scenario import (
    BlockSpec,
    KickSpec,
    Scenario,
    SlipSpec,
    VelocitySpec,
)
from ..trajectories import eval_trajectory_kernel
from .model import check_model
from .world import PhysicsWorld


@kernel
def _control_step(b, k, n_steps, dt, n_sub, coeffs, P, sensing, key, st, D, record,
                  rec_poses, rec_measured, sig, ws):
    """Sensing → controller → metrics of run b at control step k (the kinematic engine's
    ``run_steps`` without its plant: the same kernels in the same order)."""
    t = k * dt
    h = dt / n_sub
    E._capture(st, b, k, dt, h, n_sub, sensing, key)
    eval_trajectory_kernel(coeffs, t, st.cd[b, 0], st.cd[b, 1], st.cd[b, 2])
    d = b * n_steps + k if record else b
    step_kernel(b, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, d, ws)
    st.ctrl[b, :] = st.ctrl_next[b, :]
    E.account_step(b, d, t, dt, st, D, P, sig, ws, st.acc[b])
    if record:
        rec_poses[b, k] = st.poses[b]
        rec_measured[b, k] = st.measured[b]


@dataclass
class _Disturbances:
    """A run's disturbances in the shape the physics loop uses."""

    kicks: list[KickSpec]
    other: list[BlockSpec | SlipSpec | VelocitySpec]

    @classmethod
    def of(cls, s: Scenario) -> _Disturbances:
        kicks = [d for d in s.disturbances if isinstance(d, KickSpec)]
        return cls(kicks, [d for d in s.disturbances if not isinstance(d, KickSpec)])

    @staticmethod
    def active(d, t: float) -> bool:
        return d.start - E._EPS_T <= t < d.end - E._EPS_T

    def any_active(self, t0: float, t1: float) -> bool:
        return any(d.start - E._EPS_T < t1 and t0 < d.end - E._EPS_T for d in self.other)


def _physics_batch(scen: Sequence[Scenario], seeds):
    """compile_batch with the physics substeps (one per physics step) and history size."""
    from ..batch import compile_batch

    batch = compile_batch(scen, seeds)
    dt = batch.dt
    for s in batch.scenarios:
        try:
            check_model(s.robot(), s.physics, dt)
        except RangeError as exc:
            raise RangeError(f"{exc} (in scenario {s.name!r})") from None
    n_sub = np.array([round(dt / s.physics.timestep) for s in batch.scenarios], dtype=np.int64)
    nmax = int(n_sub.max())
    max_latency = max(s.sensing.latency for s in batch.scenarios)
    max_capture = float(batch.sensing[:, E.S_CAPTURE_PERIOD].max())
    history = math.ceil((max_latency + max_capture + 2 * dt) / (dt / nmax)) + 2 * nmax
    return replace(batch, n_sub=n_sub, history_len=history)


def _run_one(batch, b: int, st, D, record: bool, rec_p, rec_m, bar=None) -> None:
    """Advance run b of a physics batch from t = 0 to the end."""
    s = batch.scenarios[b]
    robot = s.robot()
    n, T, dt = batch.n, batch.n_steps, batch.dt
    n_sub = int(batch.n_sub[b])
    world = PhysicsWorld(robot, batch.initial_poses[b], s.physics, limits=s.actuation.limits)
    h = world.h
    r, wb = robot.wheel_radius, robot.wheel_separation
    wmax = robot.wheel_speed_max
    limits = s.actuation.limits
    lag = s.actuation.motor_lag
    decay = math.exp(-h / lag) if lag > 0 else 0.0
    ramp = s.physics.command_ramp
    dists = _Disturbances.of(s)
    delay = int(batch.delay[b])
    ring = np.zeros((delay + 1, n, 2))
    ctrl = np.zeros((n, 2))  # the target sent to MuJoCo (after ramp)
    lagged = np.zeros((n, 2))  # the motor-lag filter state
    held: dict[int, np.ndarray] = {}
    H = st.history.shape[1]
    qbuf = np.empty((n_sub, world.model.nq))
    alpha = (np.ones(n_sub) if ramp <= 0 else
             np.minimum(1.0, (np.arange(n_sub) + 1.0) * h / ramp))
    sig = np.empty(6)
    ws = make_workspace(n)
    coeffs, params, sensing, key = (batch.coeffs[b], batch.params, batch.sensing[b],
                                    batch.keys[b])
    for k in range(T):
        t = k * dt
        for kick in dists.kicks:  # at the first step at or after its time, like the engine
            if t >= kick.time - E._EPS_T > t - dt:
                world.displace(kick.robot - 1, kick.dx, kick.dy, kick.dtheta)
        st.poses[b] = world.poses()
        _control_step(b, k, T, dt, n_sub, coeffs, params, sensing, key, st, D, record,
                      rec_p, rec_m, sig, ws)
        if bar is not None:
            bar.update(1)
        if k == T - 1:
            break
        ring[k % (delay + 1)] = st.cmd[b]
        cmd = ring[(k - delay) % (delay + 1)] if k >= delay else np.zeros((n, 2))
        v, w = cmd[:, 0], cmd[:, 1]
        target = np.column_stack([(v + 0.5 * wb * w) / r, (v - 0.5 * wb * w) / r])
        if limits:
            np.clip(target, -wmax, wmax, out=target)
        # the motor target after the plant's limit, as the kinematic plant counts it
        note_applied_wheels(st.acc[b], float(np.abs(target).max()))
        start = ctrl.copy()
        busy = dists.any_active(t, t + dt)
        pose0 = st.poses[b].copy()
        if not busy and lag <= 0:  # fast path: the ramp as one array, then plain steps
            U = start[None] + (target - start)[None] * alpha[:, None, None]
            ctrl = U[-1].copy()
            _steps(world, U.reshape(n_sub, -1), qbuf)
        for j in range(n_sub) if busy or lag > 0 else ():
            u = start + (target - start) * alpha[j]
            blocked: list[int] = []
            if busy:
                tj = (k * n_sub + j) * h
                u = u.copy()
                for d in dists.other:
                    if not dists.active(d, tj):
                        continue
                    if isinstance(d, SlipSpec):
                        u[d.robot - 1, 0 if d.wheel == "right" else 1] *= d.factor
                    elif isinstance(d, BlockSpec):
                        blocked.append(d.robot - 1)
            ctrl = u
            if lag > 0:
                lagged = u + (lagged - u) * decay
                u = lagged
            if busy:
                for i in list(held):
                    if i not in blocked:
                        del held[i]
                for i in blocked:  # held where it was when the block began, wheels stopped
                    a = world.qadr[i]
                    held.setdefault(i, world.data.qpos[a:a + 7].copy())
                    u[i] = 0.0
                    ctrl[i] = 0.0
            world.set_targets(u)
            world.step()
            if busy:
                for i in blocked:
                    world.hold(i, held[i])
                for d in dists.other:
                    if isinstance(d, VelocitySpec) and dists.active(d, tj):
                        world.displace(d.robot - 1, d.vx * h, d.vy * h, d.omega * h)
            qbuf[j] = world.data.qpos
        # the substep history the sensing model samples between control instants: each
        # record is a physics state and the constant velocity that reaches the next one
        after = world.poses(qbuf)  # (n_sub, n, 3)
        before = np.concatenate([pose0[None], after[:-1]], axis=0)
        subs = k * n_sub + np.arange(n_sub)
        rec = st.history[b]
        slots = subs % H
        dq = after[..., 2] - before[..., 2]
        rec[slots, :, 0:3] = before
        rec[slots, :, 3:5] = 0.0
        rec[slots, :, 5:7] = (after[..., :2] - before[..., :2]) / h
        rec[slots, :, 7] = np.arctan2(np.sin(dq), np.cos(dq)) / h
        rec[slots, :, 8] = (subs * h)[:, None]


def _steps(world: PhysicsWorld, controls: np.ndarray, qbuf: np.ndarray) -> None:
    """One physics step per row of ``controls`` (actuator order), qpos after each in qbuf."""
    m, d = world.model, world.data
    ctrl, qpos, act = d.ctrl, d.qpos, world._act_flat
    step = mujoco.mj_step
    ordered = np.array_equal(act, np.arange(m.nu))
    for j in range(controls.shape[0]):
        if ordered:
            ctrl[:] = controls[j]
        else:  # pragma: no cover - build_mjcf declares the actuators in order
            ctrl[act] = controls[j]
        step(m, d)
        qbuf[j] = qpos


def simulate_physics(scenarios: Scenario | Sequence[Scenario],
                     seeds: Sequence[int] | None = None, *, record: bool = True,
                     progress: bool | None = None):
    """Simulate scenarios in closed loop on the MuJoCo plant.

    :func:`clustersync.sim.simulate` sends scenarios with ``plant = "mujoco"`` here; call
    it directly to run any scenario under physics whatever its ``plant``.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        One per run (same robot count, control rate and duration).
    seeds : sequence of int, optional
        One per run; default each scenario's ``seed``. Same seed ⇒ identical results.
    record : bool
        Keep every time series; False keeps only the metrics.
    progress : bool, optional
        Progress bar; default when the batch has more than 20,000 control steps.

    Returns
    -------
    SimulationResult
        As from the kinematic plant; ``scenarios`` carry ``plant = "mujoco"``.

    Raises
    ------
    RangeError, ChiralityError
        See :func:`clustersync.batch.compile_batch` and :func:`check_model`.
    """
    from ..batch import new_state
    from ..results import _result

    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    scen = [x if x.plant == "mujoco" else replace(x, plant="mujoco") for x in scen]
    batch = _physics_batch(scen, seeds)
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T if record else B)
    rec_p = np.zeros((B, T, batch.n, 3)) if record else np.zeros((1, 1, batch.n, 3))
    rec_m = np.zeros_like(rec_p)
    show = B * T > 20_000 if progress is None else progress
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=B * T, unit="step", unit_scale=True, desc="simulating (MuJoCo)")
    try:
        for b in range(B):
            _run_one(batch, b, st, D, record, rec_p, rec_m, bar)
    finally:
        if bar is not None:
            bar.close()
    return _result(batch, st, D, record, rec_p, rec_m)


def _merge(parts, order: list[tuple[int, int]]):
    """One SimulationResult from several, run i taken from parts[order[i][0]] run
    order[i][1]."""
    from ..controllers import Diagnostics
    from ..results import SimulationResult

    def pick(get):
        arrs = [get(parts[p])[j:j + 1] for p, j in order]
        return np.concatenate(arrs, axis=0)

    rec = all(p.poses is not None for p in parts)
    diag = Diagnostics(*(pick(lambda r, f=f: getattr(r.diagnostics, f))
                         for f in Diagnostics._fields)) if rec else None
    return SimulationResult(
        tuple(parts[p].scenarios[j] for p, j in order),
        np.array([parts[p].seeds[j] for p, j in order], dtype=np.int64), parts[0].t,
        pick(lambda r: r.poses) if rec else None, pick(lambda r: r.measured) if rec else None,
        diag, tuple(parts[p].metrics[j] for p, j in order))


def simulate_mixed(scen: Sequence[Scenario], seeds: Sequence[int] | None = None, *,
                   record: bool = True, progress: bool | None = None, **kinematic_options):
    """Simulate a batch whose scenarios may use either plant (the dispatch of
    :func:`clustersync.sim.simulate`); results in the given order.

    Parameters
    ----------
    scen : sequence of Scenario
    seeds : sequence of int, optional
    record, progress : see :func:`clustersync.sim.simulate`
    **kinematic_options
        Passed to the kinematic simulator (``parallel``, ``chunk_steps``).

    Returns
    -------
    SimulationResult
    """
    from ..batch import compile_batch
    from ..sim import simulate

    scen = list(scen)
    batch = compile_batch(scen, seeds)  # validates the whole batch, resolves the seeds
    phys = [i for i, s in enumerate(batch.scenarios) if s.plant == "mujoco"]
    kin = [i for i, s in enumerate(batch.scenarios) if s.plant != "mujoco"]
    sd = [int(x) for x in batch.seeds]
    parts, where = [], {}
    if phys:
        parts.append(simulate_physics([batch.scenarios[i] for i in phys], [sd[i] for i in phys],
                                      record=record, progress=progress))
        where |= {i: (len(parts) - 1, j) for j, i in enumerate(phys)}
    if not kin:
        return parts[0]
    parts.append(simulate([batch.scenarios[i] for i in kin], [sd[i] for i in kin],
                          record=record, progress=progress, **kinematic_options))
    where |= {i: (len(parts) - 1, j) for j, i in enumerate(kin)}
    return _merge(parts, [where[i] for i in range(len(scen))])


def real_time_factor(scenario: Scenario, duration: float = 20.0) -> dict[str, float]:
    """Measure the physics plant's speed on one scenario.

    Parameters
    ----------
    scenario : Scenario
        Run under physics for ``duration`` seconds (no recording).
    duration : float
        Simulated time (s).

    Returns
    -------
    dict
        ``simulated`` (s), ``wall`` (s), ``real_time_factor`` (simulated / wall),
        ``physics_steps_per_s``.
    """
    from ..scenario import with_duration

    s = with_duration(replace(scenario, plant="mujoco"), duration)
    t0 = time.perf_counter()
    simulate_physics(s, record=False, progress=False)
    wall = time.perf_counter() - t0
    return {"simulated": duration, "wall": wall, "real_time_factor": duration / wall,
            "physics_steps_per_s": duration / s.physics.timestep / wall}
