"""Closed-loop simulation of scenarios: batched, seeded, bit-for-bit reproducible.

:func:`simulate` compiles a list of :class:`~clustersync.scenario.Scenario` into arrays and
advances them with the compiled engine (``clustersync._engine``): per control step, the
motion-capture model (noise, latency, capture rate, dropouts) feeds the controller of
:mod:`clustersync.controllers`, whose commands pass through the actuation model (command
delay, wheel-speed limits, first-order motor lag) to the unicycle plant, integrated exactly
under zero-order hold, with the scenario's disturbances (kick, blocked robot, wheel slip,
additive velocity).

Time series are recorded at every control step (``record=True``) or only the metrics of
:mod:`clustersync.metrics` are accumulated (``record=False``, memory bounded by the batch).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import _engine as E
from . import metrics as M
from .controllers import (
    Diagnostics,
    controller_init,
    empty_diagnostics,
    make_workspace,
    stack_params,
    state_size,
)
from .errors import ChiralityError, RangeError
from .gains import N_POSITION_VARS
from .kinematics import cluster_forward
from .scenario import BlockSpec, KickSpec, Scenario, SlipSpec, VelocitySpec

LAG_SUBSTEP = 0.002  # s: plant substep when a motor lag is simulated
#: Peak memory of writing one run's time series (DataFrame, Arrow table and Parquet
#: buffers), as a multiple of its recorded arrays; measured 2.6× at 10^5 steps, rounded up.
TIMESERIES_WRITE_FACTOR = 3.5
#: Share of the available memory a run may plan to use.
MEMORY_SHARE = 0.7


def available_memory() -> int:
    """Memory (bytes) the system can give this process now without swapping.

    Returns
    -------
    int
        ``MemAvailable`` of ``/proc/meminfo`` on Linux, else the free physical pages.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):  # pragma: no cover - not POSIX
        return 2**62


def recorded_bytes_per_step(n: int) -> int:
    """Bytes one recorded control step of one run of ``n`` robots occupies.

    Parameters
    ----------
    n : int
        Robots per run.

    Returns
    -------
    int
        The time stamp, true and measured poses and every diagnostic (782 B for n = 3).
    """
    return 8 + 2 * n * 3 * 8 + sum(a.nbytes for a in empty_diagnostics((1,), n))


def check_memory(scenarios: Sequence[Scenario], record: bool = True,
                 writes_timeseries: bool = False, available: int | None = None) -> int:
    """Refuse, before it starts, a batch whose recording would not fit in memory.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The batch (its runs' steps are counted).
    record : bool
        Whether every step is kept (:func:`simulate`'s ``record``).
    writes_timeseries : bool
        Whether one run's series will then be written to Parquet (adds its write buffers).
    available : int, optional
        Bytes available; default :func:`available_memory`.

    Returns
    -------
    int
        The planned peak (bytes).

    Raises
    ------
    RangeError
        The plan exceeds 70 % of the available memory; the message names ``duration`` and
        what to change.
    """
    scen = list(scenarios)
    if not scen or not record:
        return 0
    n = scen[0].robots.count
    steps = [round(s.duration * s.controller.rate_hz) + 1 for s in scen]
    per_step = recorded_bytes_per_step(n)
    need = sum(steps) * per_step
    if writes_timeseries:
        need += int(TIMESERIES_WRITE_FACTOR * max(steps) * per_step)
    have = available_memory() if available is None else int(available)
    if need > MEMORY_SHARE * have:
        gib = 2.0**30
        s0 = scen[0]
        raise RangeError(
            f"duration: recording {len(scen)} run(s) of {max(steps):,} control steps "
            f"({s0.duration:g} s at {s0.controller.rate_hz:g} Hz) needs about "
            f"{need / gib:.2g} GiB, more than {MEMORY_SHARE:.0%} of the {have / gib:.2g} GiB "
            "available; shorten the run, lower controller.rate_hz, or keep only the metrics "
            "(outputs.timeseries = false with --no-figures, or simulate(..., record=False))")
    return need


@dataclass(frozen=True)
class CompiledBatch:
    """A batch of scenarios as the engine's arrays (see :func:`compile_batch`).

    Attributes
    ----------
    scenarios : tuple of Scenario
        One per run.
    seeds : ndarray of int64, (B,)
        Seed of each run.
    n, n_steps : int
        Robots per run and control steps (including t = 0).
    n_sub : ndarray of int64, (B,)
        Plant substeps per control step of each run (1, or dt / 2 ms with a motor lag);
        per run, so a run integrates the same whatever its batch mates.
    dt : float
        Control period (s).
    coeffs : ndarray, (B, m, W)
        Desired-trajectory coefficients.
    params : ControllerParams
        One configuration per run.
    plant, sensing, dists : ndarray
        Engine parameter tables (B, ...).
    delay : ndarray of int64, (B,)
        Command delay in control steps.
    keys : ndarray of uint64, (B,)
        Random-number keys derived from the seeds.
    initial_poses : ndarray, (B, n, 3)
        Start poses (m, m, rad).
    history_len, ring_len : int
        Sizes of the engine's sample-history and command-delay buffers.
    """

    scenarios: tuple[Scenario, ...]
    seeds: np.ndarray
    n: int
    n_steps: int
    n_sub: np.ndarray
    dt: float
    coeffs: np.ndarray
    params: object
    plant: np.ndarray
    sensing: np.ndarray
    dists: np.ndarray
    delay: np.ndarray
    keys: np.ndarray
    initial_poses: np.ndarray
    history_len: int
    ring_len: int


def seed_key(seed: int) -> np.uint64:
    """The engine's 64-bit random key for a seed (via :class:`numpy.random.SeedSequence`).

    Parameters
    ----------
    seed : int
        Non-negative seed.

    Returns
    -------
    numpy.uint64
    """
    return np.random.SeedSequence(int(seed)).generate_state(1, dtype=np.uint64)[0]


def _disturbance_rows(s: Scenario) -> list[list[float]]:
    rows = []
    for d in s.disturbances:
        i = d.robot - 1
        if isinstance(d, KickSpec):
            rows.append([E.DIST_KICK, i, d.time, d.time, d.dx, d.dy, d.dtheta])
        elif isinstance(d, BlockSpec):
            rows.append([E.DIST_BLOCK, i, d.start, d.end, 0.0, 0.0, 0.0])
        elif isinstance(d, SlipSpec):
            rows.append([E.DIST_SLIP, i, d.start, d.end, 0.0 if d.wheel == "right" else 1.0,
                         d.factor, 0.0])
        elif isinstance(d, VelocitySpec):
            rows.append([E.DIST_VELOCITY, i, d.start, d.end, d.vx, d.vy, d.omega])
        else:  # pragma: no cover - the scenario schema admits nothing else
            raise RangeError(f"disturbances: unknown disturbance {d!r}")
    return rows


def _check_chirality(s: Scenario, poses: np.ndarray) -> None:
    if s.controller.signed_beta or poses.shape[0] != 3:
        return
    if cluster_forward(poses)[8] < 0:
        raise ChiralityError(
            f"{s.name}: the robots start in clockwise order 1→2→3 but controller.signed_beta "
            "= false (the paper's unsigned β) only handles counter-clockwise formations; "
            "renumber the robots or set signed_beta = true")


def compile_batch(scenarios: Sequence[Scenario], seeds: Sequence[int] | None = None
                  ) -> CompiledBatch:
    """Turn scenarios into the engine's arrays.

    Parameters
    ----------
    scenarios : sequence of Scenario
        One per run; all with the same robot count, control rate and duration.
    seeds : sequence of int, optional
        One per run; default each scenario's own ``seed``.

    Returns
    -------
    CompiledBatch

    Raises
    ------
    RangeError
        Empty batch, mismatched robot count / rate / duration, or wrong number of seeds.
    ChiralityError
        A clockwise start with ``controller.signed_beta = false``.
    """
    scen = tuple(scenarios)
    if not scen:
        raise RangeError("scenarios: expected at least one scenario, got none")
    s0 = scen[0]
    n, rate, dur = s0.robots.count, s0.controller.rate_hz, s0.duration
    for s in scen:
        if (s.robots.count, s.controller.rate_hz, s.duration) != (n, rate, dur):
            raise RangeError(
                "scenarios: a batch needs one robot count, control rate and duration; got "
                f"{s.name!r} with ({s.robots.count}, {s.controller.rate_hz} Hz, {s.duration} s) "
                f"beside ({n}, {rate} Hz, {dur} s)")
    raw = [s.seed for s in scen] if seeds is None else list(seeds)
    if len(raw) != len(scen):
        raise RangeError(f"seeds: expected {len(scen)} seeds (one per scenario), got {len(raw)}")
    for x in raw:
        if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not 0 <= x < 2**63:
            raise RangeError(f"seeds: expected integers in [0, 2**63), got {x!r}")
    sd = np.array(raw, dtype=np.int64)
    # the scenarios carry the seed actually used, so a saved scenario.toml reproduces the run
    scen = tuple(s if s.seed == x else replace(s, seed=int(x)) for s, x in zip(scen, sd,
                                                                             strict=True))
    dt = 1.0 / rate
    n_steps = round(dur / dt) + 1
    n_sub = np.array([max(1, math.ceil(dt / LAG_SUBSTEP)) if s.actuation.motor_lag > 0 else 1
                      for s in scen], dtype=np.int64)
    robots = [s.robot() for s in scen]
    configs = [s.controller.config(n, r) for s, r in zip(scen, robots, strict=True)]
    coeff_rows = [s.trajectory_object().coefficients() for s in scen]
    W = max(c.shape[1] for c in coeff_rows)
    m = N_POSITION_VARS[n]
    coeffs = np.zeros((len(scen), m, W))
    for b, c in enumerate(coeff_rows):
        coeffs[b, :, : c.shape[1]] = c
    plant = np.array([[r.wheel_speed_max, r.wheel_radius, r.wheel_separation,
                       1.0 if s.actuation.limits else 0.0, s.actuation.motor_lag]
                      for s, r in zip(scen, robots, strict=True)])
    sensing = np.array([[s.sensing.position_noise, s.sensing.heading_noise, s.sensing.latency,
                         1.0 / (s.sensing.capture_rate_hz or rate), s.sensing.dropout]
                        for s in scen])
    rows = [_disturbance_rows(s) for s in scen]
    dists = np.zeros((len(scen), max(1, max(len(r) for r in rows)), E.DIST_COLS))
    for b, r in enumerate(rows):
        if r:
            dists[b, : len(r)] = r
    steps = [s.actuation.command_delay / dt for s in scen]
    for s, x in zip(scen, steps, strict=True):
        if abs(x - round(x)) > 1e-6:
            raise RangeError(
                f"actuation.command_delay: expected a multiple of the control period "
                f"{dt:g} s, got {s.actuation.command_delay:g} s (in {s.name}); the engine "
                "applies commands at control instants")
    delay = np.array([round(x) for x in steps], dtype=np.int64)
    poses = np.stack([s.initial_poses() for s in scen])
    for s, p in zip(scen, poses, strict=True):
        _check_chirality(s, p)
    max_latency = max(s.sensing.latency for s in scen)
    max_capture = float(sensing[:, E.S_CAPTURE_PERIOD].max())
    nmax = int(n_sub.max())
    history = math.ceil((max_latency + max_capture + 2 * dt) / (dt / nmax)) + 2 * nmax
    return CompiledBatch(scen, sd, n, n_steps, n_sub, dt, coeffs, stack_params(configs),
                         plant, sensing, dists, delay,
                         np.array([seed_key(x) for x in sd], dtype=np.uint64), poses,
                         history, int(delay.max()) + 1)


def new_state(batch: CompiledBatch, record_rows: int) -> tuple[E.EngineState, Diagnostics]:
    """Fresh engine state and a diagnostics buffer of ``record_rows`` rows.

    Parameters
    ----------
    batch : CompiledBatch
    record_rows : int
        B·n_steps when recording every step, else B.

    Returns
    -------
    EngineState, Diagnostics
    """
    B, n = len(batch.scenarios), batch.n
    m = N_POSITION_VARS[n]
    cfg0 = batch.scenarios[0].controller.config(n, batch.scenarios[0].robot())
    st = E.EngineState(
        poses=batch.initial_poses.copy(), wheels=np.zeros((B, n, 2)),
        measured=batch.initial_poses.copy(), next_capture=np.zeros(B, dtype=np.int64),
        ctrl=controller_init(batch.initial_poses, cfg0), ctrl_next=np.zeros((B, state_size(n))),
        cmd=np.zeros((B, n, 2)), cmd_ring=np.zeros((B, batch.ring_len, n, 2)),
        history=np.zeros((B, batch.history_len, n, E.H_COLS)), cd=np.zeros((B, 3, m)),
        acc=M.empty_accumulators(B))
    return st, empty_diagnostics((record_rows,), n)


@dataclass(frozen=True)
class SimulationResult:
    """Time series and metrics of a batch of simulated runs.

    Attributes
    ----------
    scenarios : tuple of Scenario
        The scenario of each run (B runs).
    seeds : ndarray of int64, (B,)
        Seed of each run.
    t : ndarray, (T,)
        Control instants (s).
    poses : ndarray, (B, T, n, 3) or None
        True poses (m, m, rad), None when not recorded.
    measured : ndarray, (B, T, n, 3) or None
        Motion-capture poses the controller used.
    diagnostics : Diagnostics or None
        Every controller signal, arrays of shape (B, T, ...).
    metrics : tuple of dict
        One dict of :func:`clustersync.metrics.finalize` per run.
    """

    scenarios: tuple[Scenario, ...]
    seeds: np.ndarray
    t: np.ndarray
    poses: np.ndarray | None
    measured: np.ndarray | None
    diagnostics: Diagnostics | None
    metrics: tuple[dict[str, float], ...]

    @property
    def n_runs(self) -> int:
        """Number of runs B."""
        return len(self.scenarios)

    @property
    def n_robots(self) -> int:
        """Robots per run n."""
        return self.scenarios[0].robots.count

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return 1.0 / self.scenarios[0].controller.rate_hz

    def run(self, i: int) -> SimulationResult:
        """The single-run result of run ``i``.

        Parameters
        ----------
        i : int
            Run index, 0 ≤ i < B.

        Returns
        -------
        SimulationResult
        """
        if not -self.n_runs <= i < self.n_runs:
            raise RangeError(f"run: expected an index in [0, {self.n_runs}), got {i}")
        sl = slice(i, i + 1) if i != -1 else slice(-1, None)

        def pick(a):
            return None if a is None else a[sl]

        diag = None if self.diagnostics is None else Diagnostics(
            *(a[sl] for a in self.diagnostics))
        return replace(self, scenarios=self.scenarios[sl], seeds=self.seeds[sl],
                       poses=pick(self.poses), measured=pick(self.measured), diagnostics=diag,
                       metrics=self.metrics[sl])

    def metrics_table(self):
        """Metrics as a pandas DataFrame, one row per run (index: scenario name).

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        df = pd.DataFrame(list(self.metrics))
        df.insert(0, "seed", self.seeds)
        df.insert(0, "scenario", [s.name for s in self.scenarios])
        return df

    def to_dataframe(self, run: int = 0):
        """Every recorded time series of one run as a wide DataFrame (one row per step).

        Parameters
        ----------
        run : int
            Run index.

        Returns
        -------
        pandas.DataFrame
            Columns ``t``, true poses ``x_i, y_i, q_i``, measured ``x_meas_i`` …, and every
            diagnostic (``c_<name>``, ``c_d_<name>``, ``e_c_<name>``, ``e_x_i``, ``e_y_i``,
            ``e_q_i``, ``delta_x_i``, ``v_i``, ``omega_i``, ``wheel_right_i``,
            ``saturated_i`` …); robots numbered from 1.
        """
        from .io import timeseries_frame

        return timeseries_frame(self, run)

    def plot(self, run: int = 0, kinds: Sequence[str] | None = None):
        """Figures like the paper's for one run (see :func:`clustersync.plotting.figures`).

        Parameters
        ----------
        run : int
            Run index.
        kinds : sequence of str, optional
            Subset of the figure names; default all.

        Returns
        -------
        dict of str to matplotlib.figure.Figure
        """
        from .plotting import figures

        return figures(self, run=run, kinds=kinds)


def simulate_stepwise(scenarios: Scenario | Sequence[Scenario],
                      seeds: Sequence[int] | None = None) -> SimulationResult:
    """The same closed loop driven one run and one control step at a time from Python.

    The reference (and benchmark baseline) for :func:`simulate`: a plain Python loop over
    runs and steps calling the engine's per-run step function, so results must be equal.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
    seeds : sequence of int, optional

    Returns
    -------
    SimulationResult
        Recorded.
    """
    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    batch = compile_batch(scen, seeds)
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T)
    rec_p, rec_m = np.zeros((B, T, batch.n, 3)), np.zeros((B, T, batch.n, 3))
    sig = np.empty(6)
    ws = make_workspace(batch.n)
    for b in range(B):
        args = (batch.n_sub[b], batch.coeffs[b], batch.params, batch.plant[b],
                batch.sensing[b], batch.dists[b], batch.delay[b], batch.keys[b])
        for k in range(T):
            E.run_steps(b, k, k + 1, T, batch.dt, *args, st, D, True, rec_p, rec_m, sig, ws)
    return _result(batch, st, D, True, rec_p, rec_m)


def _result(batch: CompiledBatch, st, D, record: bool, rec_p, rec_m) -> SimulationResult:
    B, T = len(batch.scenarios), batch.n_steps
    duration = (T - 1) * batch.dt
    mets = tuple(M.finalize(st.acc[b], batch.dt, duration) for b in range(B))
    t = np.arange(T) * batch.dt
    if not record:
        return SimulationResult(batch.scenarios, batch.seeds, t, None, None, None, mets)
    diag = Diagnostics(*(a.reshape(B, T, *a.shape[1:]) for a in D))
    return SimulationResult(batch.scenarios, batch.seeds, t, rec_p, rec_m, diag, mets)


def simulate(scenarios: Scenario | Sequence[Scenario], seeds: Sequence[int] | None = None, *,
             record: bool = True, progress: bool | None = None, parallel: bool | None = None,
             chunk_steps: int = 1500) -> SimulationResult:
    """Simulate scenarios in closed loop.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        One per run (same robot count, control rate and duration). Those with
        ``plant = "mujoco"`` run on the physics plant (:mod:`clustersync.physics`).
    seeds : sequence of int, optional
        One per run; default each scenario's ``seed``. Same seed ⇒ identical results.
    record : bool
        Keep every time series (memory B·T·~100 floats); False keeps only the metrics.
    progress : bool, optional
        Show a progress bar; default when the run is long (B·T > 200,000 steps).
    parallel : bool, optional
        Spread runs over the CPU cores; default when B ≥ 64.
    chunk_steps : int
        Control steps per compiled call (granularity of the progress bar).

    Returns
    -------
    SimulationResult

    Raises
    ------
    RangeError, ChiralityError
        See :func:`compile_batch`; also a recording that would not fit in memory
        (:func:`check_memory`).
    """
    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    check_memory(scen, record=record)
    # --- plant dispatch (issue 6): plant = "mujoco" runs go to clustersync.physics ---
    if any(s.plant == "mujoco" for s in scen):
        from .physics import simulate_mixed

        return simulate_mixed(scen, seeds, record=record, progress=progress,
                              parallel=parallel, chunk_steps=chunk_steps)
    # --- end plant dispatch ---
    batch = compile_batch(scen, seeds)
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T if record else B)
    rec_p = np.zeros((B, T, batch.n, 3)) if record else np.zeros((1, 1, batch.n, 3))
    rec_m = np.zeros_like(rec_p)
    par = B >= 64 if parallel is None else parallel
    advance = E.advance_parallel if par else E.advance_serial
    show = B * T > 200_000 if progress is None else progress
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=B * T, unit="step", unit_scale=True, desc="simulating",
                   disable=not show)
    for k0 in range(0, T, max(1, int(chunk_steps))):
        k1 = min(T, k0 + int(chunk_steps))
        advance(k0, k1, T, batch.dt, batch.n_sub, batch.coeffs, batch.params, batch.plant,
                batch.sensing, batch.dists, batch.delay, batch.keys, st, D, record, rec_p,
                rec_m)
        if bar is not None:
            bar.update(B * (k1 - k0))
    if bar is not None:
        bar.close()
    return _result(batch, st, D, record, rec_p, rec_m)
