"""The physics driver: the closed loop with the MuJoCo plant (:func:`simulate_physics`), which
returns a :class:`PhysicsResult`: a :class:`~clustersync.results.SimulationResult` with the
contacts MuJoCo saw in every run (:class:`~clustersync.physics.world.ContactStats`).

The world of a run holds the run's obstacle table, the same one the safety filter sees.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from .. import disturbances as Dist
from .. import engine as E
from ..controllers import make_workspace
from ..errors import RangeError
from ..metrics import note_applied_wheels
from ..results import SimulationResult
from ..scenario import (
    Scenario,
)
from .model import check_model
from .world import ContactStats, PhysicsWorld


@dataclass(frozen=True)
class PhysicsResult(SimulationResult):
    """A result of the MuJoCo plant: a :class:`~clustersync.results.SimulationResult` and
    the contacts of each run.

    Attributes
    ----------
    contacts : tuple of ContactStats
        One per run: robot–robot and robot–obstacle touching events and contact-steps
        counted from MuJoCo's contact list after every physics step, the first event's
        time and pair (:class:`~clustersync.physics.world.ContactStats`).
    """

    contacts: tuple[ContactStats, ...] = ()

    def run(self, i: int) -> PhysicsResult:
        """The single-run result of run ``i``, its contacts included.

        Parameters
        ----------
        i : int
            Run index, 0 ≤ i < B.

        Returns
        -------
        PhysicsResult
        """
        one = super().run(i)
        sl = slice(i, i + 1) if i != -1 else slice(-1, None)
        return replace(one, contacts=self.contacts[sl])

    @property
    def contacts_robot_robot(self) -> np.ndarray:
        """Robot–robot touching events per run, shape (B,)."""
        return np.array([c.robot_robot for c in self.contacts], dtype=np.int64)

    @property
    def contacts_robot_obstacle(self) -> np.ndarray:
        """Robot–obstacle touching events per run, shape (B,)."""
        return np.array([c.robot_obstacle for c in self.contacts], dtype=np.int64)

    @property
    def first_contact_time(self) -> np.ndarray:
        """Time (s) of each run's first contact, shape (B,); NaN without contact."""
        return np.array([c.first_time for c in self.contacts], dtype=float)

    @property
    def first_contact_pair(self) -> list[tuple[str, str] | None]:
        """Each run's first touching pair (MJCF names, e.g. ``("robot1", "obstacle2")``)."""
        return [c.first_pair for c in self.contacts]

    def metrics_table(self):
        """Metrics as a pandas DataFrame, one row per run, with the contact counts.

        Returns
        -------
        pandas.DataFrame
            :meth:`SimulationResult.metrics_table` plus ``contacts_robot_robot``,
            ``contacts_robot_obstacle``, ``contact_steps_robot_robot``,
            ``contact_steps_robot_obstacle`` and ``first_contact_time`` (s; NaN: none).
        """
        df = super().metrics_table()
        for k in ("contacts_robot_robot", "contacts_robot_obstacle",
                  "contact_steps_robot_robot", "contact_steps_robot_obstacle"):
            df[k] = [c.as_dict()[k] for c in self.contacts]
        df["first_contact_time"] = self.first_contact_time
        return df


def _obstacles(batch, b: int) -> np.ndarray:
    """Run b's obstacle table: the batch's (the safety filter's), else the scenario's."""
    tables = getattr(batch, "obstacles", None)
    return batch.scenarios[b].obstacle_table() if tables is None else tables[b]


def _physics_batch(scen: Sequence[Scenario], seeds):
    """compile_batch with the physics substeps (one per physics step) and history size."""
    from ..batch import compile_batch, history_length

    batch = compile_batch(scen, seeds)
    dt = batch.dt
    for s in batch.scenarios:
        try:
            check_model(s.robot(), s.physics, dt)
        except RangeError as exc:
            raise RangeError(f"{exc} (in scenario {s.name!r})") from None
    n_sub = np.array([round(dt / s.physics.timestep) for s in batch.scenarios], dtype=np.int64)
    return replace(batch, n_sub=n_sub, history_len=history_length(batch.scenarios, dt, n_sub))


def _busy(dists: np.ndarray, t0: float, t1: float) -> bool:
    """Whether a block, slip or drift of the disturbance table acts during [t0, t1)."""
    kind = dists[:, 0].astype(int)
    lasting = (kind == Dist.DIST_BLOCK) | (kind == Dist.DIST_SLIP) | (kind == Dist.DIST_VELOCITY)
    overlap = (dists[:, 2] - Dist.EPS_T < t1) & (t0 < dists[:, 3] - Dist.EPS_T)
    return bool(np.any(lasting & overlap))


def _run_one(batch, b: int, st, D, record: bool, rec_p, rec_m, bar, sf) -> ContactStats:
    """Advance run b of a physics batch from t = 0 to the end.

    The control side is the engine's: :func:`clustersync.engine.sense_and_control` each
    step, kicks by :func:`~clustersync.disturbances.kick_due`, the command delay by
    :func:`~clustersync.engine.delayed_command`, wheel targets and their limit by
    :func:`~clustersync.engine.wheel_targets`, the motor lag by
    :func:`~clustersync.engine.motor_lag_decay` and blocks, slips and drifts by
    :func:`~clustersync.disturbances.disturbance_effects`. Only the plant is MuJoCo's.

    Returns the contacts MuJoCo saw.
    """
    s = batch.scenarios[b]
    robot = s.robot()
    n, T, dt = batch.n, batch.n_steps, batch.dt
    n_sub = int(batch.n_sub[b])
    world = PhysicsWorld(robot, batch.initial_poses[b], s.physics, limits=s.actuation.limits,
                         obstacles=_obstacles(batch, b))
    h = world.h
    plant, dists = batch.plant[b], batch.dists[b]
    r_w, sep, wmax = plant[E.P_RW], plant[E.P_B], E.wheel_limit(plant)
    lag = plant[E.P_LAG]
    decay = E.motor_lag_decay(h, lag)
    ramp = s.physics.command_ramp
    delay = int(batch.delay[b])
    ctrl = np.zeros((n, 2))  # the target sent to MuJoCo (after ramp)
    lagged = np.zeros((n, 2))  # the motor-lag filter state
    held: dict[int, np.ndarray] = {}
    H = st.history.shape[1]
    qbuf = np.empty((n_sub, world.model.nq))
    alpha = (np.ones(n_sub) if ramp <= 0 else
             np.minimum(1.0, (np.arange(n_sub) + 1.0) * h / ramp))
    sig = np.empty(6)
    ws = make_workspace(n)
    from ..batch import filter_workspace

    fws = filter_workspace(batch)
    coeffs, params, sensing, key = (batch.coeffs[b], batch.params, batch.sensing[b],
                                    batch.keys[b])
    for k in range(T):
        t = k * dt
        for row in dists:
            if Dist.kick_due(row, t, dt):
                world.displace(int(row[1]), row[4], row[5], row[6])
        st.poses[b] = world.poses()
        E.sense_and_control(b, k, T, dt, n_sub, coeffs, params, sensing, key, st, D, record,
                            rec_p, rec_m, sig, ws, sf, fws)
        if bar is not None:
            bar.update(1)
        if k == T - 1:
            break
        slot = E.delayed_command(st, b, k, delay)
        cmd = st.cmd_ring[b, slot] if slot >= 0 else np.zeros((n, 2))
        target = np.array([E.wheel_targets(v, w, r_w, sep, wmax) for v, w in cmd])
        # the motor target after the plant's limit, as the kinematic plant counts it
        note_applied_wheels(st.acc[b], float(np.abs(target).max()))
        start = ctrl.copy()
        busy = _busy(dists, t, t + dt)
        pose0 = st.poses[b].copy()
        if not busy and lag <= 0:  # fast path: the ramp as one array, then plain steps
            U = start[None] + (target - start)[None] * alpha[:, None, None]
            ctrl = U[-1].copy()
            world.drive(U.reshape(n_sub, -1), qbuf)
        for j in range(n_sub) if busy or lag > 0 else ():
            ctrl = start + (target - start) * alpha[j]
            u = ctrl
            if lag > 0:
                lagged = u + (lagged - u) * decay
                u = lagged
            u = u.copy()
            tj = (k * n_sub + j) * h
            drift = []
            for i in range(n) if busy else ():
                blocked, fr, fl, vx, vy, wa = Dist.disturbance_effects(dists, i, tj)
                u[i, 0] *= fr  # a slip scales the wheel after its motor, as in the engine
                u[i, 1] *= fl
                if blocked:  # held where it was when the block began, wheels stopped
                    a = world.qadr[i]
                    held.setdefault(i, world.data.qpos[a:a + 7].copy())
                    u[i] = 0.0
                    ctrl[i] = 0.0
                    lagged[i] = 0.0
                else:
                    held.pop(i, None)
                    if vx or vy or wa:
                        drift.append((i, vx, vy, wa))
            world.set_targets(u)
            world.step()
            for i in held:
                world.hold(i, held[i])
            for i, vx, vy, wa in drift:
                world.displace(i, vx * h, vy * h, wa * h)
            qbuf[j] = world.data.qpos
        # the substep history the sensing model samples between control instants: each
        # record is a physics state and the constant velocity that reaches the next one
        after = world.poses(qbuf)  # (n_sub, n, 3)
        before = np.concatenate([pose0[None], after[:-1]], axis=0)
        subs = k * n_sub + np.arange(n_sub)
        rec = st.history[b]
        slots = subs % H
        dq = after[..., 2] - before[..., 2]
        rec[slots, :, E.H_X:E.H_Q + 1] = before
        rec[slots, :, E.H_V:E.H_W + 1] = 0.0
        rec[slots, :, E.H_VX:E.H_VY + 1] = (after[..., :2] - before[..., :2]) / h
        rec[slots, :, E.H_WA] = np.arctan2(np.sin(dq), np.cos(dq)) / h
        rec[slots, :, E.H_T] = (subs * h)[:, None]
    return world.contact_stats()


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
    PhysicsResult
        As from the kinematic plant (``scenarios`` carry ``plant = "mujoco"``), plus
        ``contacts``: per run the robot–robot and robot–obstacle contacts
        (``result.contacts[b].robot_obstacle`` …, or ``result.contacts_robot_obstacle``
        over the runs).

    Raises
    ------
    RangeError
        See :func:`clustersync.batch.compile_batch` and :func:`check_model`.
    """
    from ..batch import new_state, safety_inputs
    from ..results import _result

    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    scen = [x if x.plant == "mujoco" else replace(x, plant="mujoco") for x in scen]
    batch = _physics_batch(scen, seeds)
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T if record else B)
    rec_p = np.zeros((B, T, batch.n, 3)) if record else np.zeros((1, 1, batch.n, 3))
    rec_m = np.zeros_like(rec_p)
    sf = safety_inputs(batch, record)
    show = B * T > 20_000 if progress is None else progress
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=B * T, unit="step", unit_scale=True, desc="simulating (MuJoCo)")
    contacts = []
    try:
        for b in range(B):
            contacts.append(_run_one(batch, b, st, D, record, rec_p, rec_m, bar, sf))
    finally:
        if bar is not None:
            bar.close()
    res = _result(batch, st, D, record, rec_p, rec_m, sf)
    return PhysicsResult(**{f.name: getattr(res, f.name) for f in fields(res)},
                         contacts=tuple(contacts))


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
