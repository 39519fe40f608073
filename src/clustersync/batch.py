"""Lowering a batch of scenarios to the engine's arrays, and planning its memory.

Layer: batch lowering and results, above the engine. :func:`compile_batch` turns
scenarios into a :class:`CompiledBatch` (trajectory coefficients, controller parameters,
plant, sensing and disturbance tables, random keys); :func:`new_state` allocates the
engine state; :func:`check_memory` refuses, before it starts, a recording that would not
fit. It may import the core math, the scenario package and the engine.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import disturbances as Dist
from . import engine as E
from . import metrics as M
from . import safety as SF
from .controllers import (
    Diagnostics,
    _init_flat,
    empty_diagnostics,
    stack_params,
    state_size,
)
from .errors import RangeError
from .gains import n_position_vars
from .obstacles import OB_COLS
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
    safety : ndarray, (B, safety.SAFETY_COLS)
        Safety filter parameters of each run (:func:`clustersync.safety.safety_params`).
    obstacles : ndarray, (B, R, obstacles.OB_COLS)
        Obstacle table of each run, padded with ``OB_NONE`` rows.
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
    safety: np.ndarray
    obstacles: np.ndarray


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


def seed_keys(seeds: Sequence[int]) -> np.ndarray:
    """:func:`seed_key` of every seed, each distinct seed once (a SeedSequence costs ~6 µs;
    a sweep's runs often share their seeds).

    Parameters
    ----------
    seeds : sequence of int
        Non-negative seeds.

    Returns
    -------
    ndarray of uint64, shape (len(seeds),)
    """
    distinct, inv = np.unique(np.asarray(seeds, dtype=np.int64), return_inverse=True)
    keys = np.array([seed_key(x) for x in distinct.tolist()], dtype=np.uint64)
    return keys[inv.reshape(-1)]


def _disturbance_rows(s: Scenario) -> list[list[float]]:
    rows = []
    for d in s.disturbances:
        i = d.robot - 1
        if isinstance(d, KickSpec):
            rows.append([Dist.DIST_KICK, i, d.time, d.time, d.dx, d.dy, d.dtheta])
        elif isinstance(d, BlockSpec):
            rows.append([Dist.DIST_BLOCK, i, d.start, d.end, 0.0, 0.0, 0.0])
        elif isinstance(d, SlipSpec):
            rows.append([Dist.DIST_SLIP, i, d.start, d.end, 0.0 if d.wheel == "right" else 1.0,
                         d.factor, 0.0])
        elif isinstance(d, VelocitySpec):
            rows.append([Dist.DIST_VELOCITY, i, d.start, d.end, d.vx, d.vy, d.omega])
        else:  # pragma: no cover - the scenario schema admits nothing else
            raise RangeError(f"disturbances: unknown disturbance {d!r}")
    return rows


def history_length(scenarios: Sequence[Scenario], dt: float, n_sub: np.ndarray) -> int:
    """Plant substeps the engine keeps so that capture can sample the pose in the past.

    The sensing model reads the pose up to latency + one capture period + two control
    periods back; every plant (kinematic or MuJoCo) sizes its history with this.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The batch (their latencies and capture rates).
    dt : float
        Control period (s).
    n_sub : ndarray of int64, shape (B,)
        Plant substeps per control step of each run.

    Returns
    -------
    int
        Length of the substep history ring (a power of two, :func:`ring_size`).
    """
    nmax = int(np.max(n_sub))
    max_latency = max(s.sensing.latency for s in scenarios)
    max_capture = max(1.0 / (s.sensing.capture_rate_hz or s.controller.rate_hz)
                      for s in scenarios)
    return ring_size(math.ceil((max_latency + max_capture + 2 * dt) / (dt / nmax)) + 2 * nmax)


def ring_size(length: int) -> int:
    """The length of an engine ring buffer that holds ``length`` entries: the smallest power
    of two ≥ it, so the kernels index it with a mask instead of an integer division.

    Parameters
    ----------
    length : int
        Entries the ring must hold (≥ 1).

    Returns
    -------
    int
        A power of two ≥ ``length``.
    """
    return 1 << max(int(length) - 1, 0).bit_length()


def batch_key(scenario: Scenario) -> tuple[int, float, float, str]:
    """What runs of one engine batch share (:func:`compile_batch`).

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    tuple
        (robot count, control rate Hz, duration s, cluster definition): a sweep's chunk is
        simulated as one batch per distinct key, so a sweep may vary any of them.
    """
    return (scenario.robots.count, scenario.controller.rate_hz, scenario.duration,
            scenario.definition)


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
        (A clockwise start with ``controller.signed_beta = false`` never gets here: the
        :class:`~clustersync.scenario.Scenario` refuses it when it is built.)
    """
    scen = tuple(scenarios)
    if not scen:
        raise RangeError("scenarios: expected at least one scenario, got none")
    # Lowering does not read the seed (only the engine's random key does): each distinct
    # scenario object is checked and lowered once and its rows repeated, so a Monte-Carlo of
    # one scenario over many seeds pays one lowering, not one per run. ``uniq`` holds the
    # distinct objects in the order of their first runs (so a batch of distinct objects
    # needs no reindexing), ``inv`` every run's row among them.
    ids = np.fromiter(map(id, scen), dtype=np.uint64, count=len(scen))
    _, firsts, inv = np.unique(ids, return_index=True, return_inverse=True)
    order = np.argsort(firsts)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    inv = rank[inv.reshape(-1)]
    uniq = [scen[b] for b in firsts[order]]
    s0 = scen[0]
    n, rate, dur = s0.robots.count, s0.controller.rate_hz, s0.duration
    for s in uniq:
        if (s.robots.count, s.controller.rate_hz, s.duration) != (n, rate, dur):
            raise RangeError(
                "scenarios: a batch needs one robot count, control rate and duration; got "
                f"{s.name!r} with ({s.robots.count}, {s.controller.rate_hz} Hz, {s.duration} s) "
                f"beside ({n}, {rate} Hz, {dur} s)")
    if seeds is None:  # the scenarios' own seeds, validated when they were built
        raw = [s.seed for s in uniq]
        sd = np.array(raw, dtype=np.int64)[inv]
    else:
        raw = list(seeds)
        if len(raw) != len(scen):
            raise RangeError(f"seeds: expected {len(scen)} seeds (one per scenario), got "
                             f"{len(raw)}")
        for x in raw:
            if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or \
                    not 0 <= x < 2**63:
                raise RangeError(f"seeds: expected integers in [0, 2**63), got {x!r}")
        sd = np.array(raw, dtype=np.int64)
        # the scenarios carry the seed actually used, so a saved scenario.toml reproduces
        # the run
        scen = tuple(s if s.seed == x else replace(s, seed=int(x))
                     for s, x in zip(scen, sd, strict=True))
    dt = 1.0 / rate
    n_steps = round(dur / dt) + 1
    n_sub = np.array([max(1, math.ceil(dt / LAG_SUBSTEP)) if s.actuation.motor_lag > 0 else 1
                      for s in uniq], dtype=np.int64)
    robots = [s.robot() for s in uniq]
    configs = [s.controller.config(n, r, s.definition) for s, r in zip(uniq, robots, strict=True)]
    coeff_rows = [s.trajectory_object().coefficients() for s in uniq]
    W = max(c.shape[1] for c in coeff_rows)
    m = n_position_vars(n)
    coeffs = np.zeros((len(uniq), m, W))
    for b, c in enumerate(coeff_rows):
        coeffs[b, :, : c.shape[1]] = c
    plant = np.array([[r.wheel_speed_max, r.wheel_radius, r.wheel_separation,
                       1.0 if s.actuation.limits else 0.0, s.actuation.motor_lag]
                      for s, r in zip(uniq, robots, strict=True)])
    sensing = np.array([[s.sensing.position_noise, s.sensing.heading_noise, s.sensing.latency,
                         1.0 / (s.sensing.capture_rate_hz or rate), s.sensing.dropout]
                        for s in uniq])
    rows = [_disturbance_rows(s) for s in uniq]
    dists = np.zeros((len(uniq), max(1, max(len(r) for r in rows)), Dist.DIST_COLS))
    for b, r in enumerate(rows):
        if r:
            dists[b, : len(r)] = r
    steps = [s.actuation.command_delay / dt for s in uniq]
    for s, x in zip(uniq, steps, strict=True):
        if abs(x - round(x)) > 1e-6:
            raise RangeError(
                f"actuation.command_delay: expected a multiple of the control period "
                f"{dt:g} s, got {s.actuation.command_delay:g} s (in {s.name}); the engine "
                "applies commands at control instants")
    delay = np.array([round(x) for x in steps], dtype=np.int64)
    poses = np.stack([s.initial_poses() for s in uniq])
    history = history_length(uniq, dt, n_sub)
    safety, obstacles = safety_tables(uniq, robots)
    params = stack_params(configs)
    if len(uniq) < len(scen):
        n_sub, coeffs, plant, sensing, dists, delay, poses, safety, obstacles = (
            np.ascontiguousarray(a[inv]) for a in (n_sub, coeffs, plant, sensing, dists, delay,
                                                   poses, safety, obstacles))
        params = params._replace(**{f: np.ascontiguousarray(getattr(params, f)[inv])
                                    for f in params._fields
                                    if isinstance(getattr(params, f), np.ndarray)})
    return CompiledBatch(scen, sd, n, n_steps, n_sub, dt, coeffs, params,
                         plant, sensing, dists, delay,
                         seed_keys(sd), poses,
                         history, ring_size(int(delay.max()) + 1), safety, obstacles)


def safety_tables(scen: Sequence[Scenario], robots: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Per-run safety parameters and obstacle tables of scenarios.

    Parameters
    ----------
    scen : sequence of Scenario
    robots : sequence of RobotParams
        Each scenario's robot model (its radius is the default robot radius).

    Returns
    -------
    params : ndarray, shape (B, safety.SAFETY_COLS)
    obstacles : ndarray, shape (B, R, obstacles.OB_COLS)
        Padded with ``OB_NONE`` rows to the longest table.
    """
    params = np.zeros((len(scen), SF.SAFETY_COLS))
    tables = []
    for b, (s, r) in enumerate(zip(scen, robots, strict=True)):
        sp = s.safety
        params[b] = SF.safety_params(lookahead=sp.lookahead, margin=sp.margin, gamma=sp.gamma,
                                     radius=sp.radius_for(r), stall_time=sp.stall_time,
                                     infeasible=sp.infeasible)
        params[b, SF.SF_ENABLED] = 1.0 if sp.enabled else 0.0
        tables.append(s.obstacle_table())
    R = max(t.shape[0] for t in tables)
    obstacles = np.zeros((len(scen), R, OB_COLS))
    for b, t in enumerate(tables):
        obstacles[b, : t.shape[0]] = t
    return params, obstacles


def filter_shape(batch: CompiledBatch) -> np.ndarray | None:
    """(n, obstacle rows) of the safety filter's scratch for the engine's advance functions,
    or None when none of the batch's runs filters.

    Parameters
    ----------
    batch : CompiledBatch

    Returns
    -------
    ndarray of int64, shape (2,), or None
    """
    if not np.any(batch.safety[:, SF.SF_ENABLED] > 0):
        return None
    return np.array([batch.n, batch.obstacles.shape[1]], dtype=np.int64)


def filter_workspace(batch: CompiledBatch):
    """The safety filter's scratch for a batch, or None when none of its runs filters (the
    engine then compiles and runs without the filter stage).

    Parameters
    ----------
    batch : CompiledBatch

    Returns
    -------
    safety.FilterWorkspace or None
    """
    if not np.any(batch.safety[:, SF.SF_ENABLED] > 0):
        return None
    return SF.make_filter_workspace(batch.n, batch.obstacles.shape[1])


def safety_inputs(batch: CompiledBatch, record: bool) -> E.SafetyInputs:
    """The safety stage's tables for a batch, with room for every step's filter outputs
    when ``record``.

    Parameters
    ----------
    batch : CompiledBatch
    record : bool

    Returns
    -------
    EngineState.SafetyInputs
    """
    B, T = (len(batch.scenarios), batch.n_steps) if record else (1, 1)
    rec = np.zeros((B, T, batch.n, SF.F_COLS))
    rec[..., SF.F_BARRIER] = np.inf
    return E.SafetyInputs(batch.safety, batch.obstacles, rec)


def _filter_outputs(B: int, n: int) -> np.ndarray:
    out = np.zeros((B, n, SF.F_COLS))
    out[..., SF.F_BARRIER] = np.inf  # no constraint yet (and none while the filter is off)
    return out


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
    m = n_position_vars(n)
    st = E.EngineState(
        poses=batch.initial_poses.copy(), wheels=np.zeros((B, n, 2)),
        measured=batch.initial_poses.copy(), next_capture=np.zeros(B, dtype=np.int64),
        ctrl=_init_flat(batch.initial_poses, n), ctrl_next=np.zeros((B, state_size(n))),
        cmd=np.zeros((B, n, 2)), cmd_ring=np.zeros((B, batch.ring_len, n, 2)),
        history=np.zeros((B, batch.history_len, n, E.H_COLS)), cd=np.zeros((B, 3, m)),
        acc=M.empty_accumulators(B), stall=np.zeros((B, n)), filt=_filter_outputs(B, n))
    return st, empty_diagnostics((record_rows,), n)
