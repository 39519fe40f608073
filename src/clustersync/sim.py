"""Closed-loop simulation of scenarios: batched, seeded, bit-for-bit reproducible.

:func:`simulate` compiles a list of :class:`~clustersync.scenario.Scenario` into arrays and
advances them with the compiled engine (``clustersync.engine``): per control step, the
motion-capture model (noise, latency, capture rate, dropouts) feeds the controller of
:mod:`clustersync.controllers`, whose commands pass through the actuation model (command
delay, wheel-speed limits, first-order motor lag) to the unicycle plant, integrated exactly
under zero-order hold, with the scenario's disturbances (kick, blocked robot, wheel slip,
additive velocity).

Time series are recorded at every control step (``record=True``) or only the metrics of
:mod:`clustersync.metrics` are accumulated (``record=False``, memory bounded by the batch).

Layer: drivers. :func:`simulate` dispatches each scenario to its plant: the kinematic
engine here, ``plant = "mujoco"`` to :mod:`clustersync.physics`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from . import engine as E
from .batch import (
    CompiledBatch,
    check_memory,
    compile_batch,
    filter_shape,
    filter_workspace,
    new_state,
    safety_inputs,
)
from .controllers import (
    make_workspace,
)
from .errors import RangeError
from .results import SimulationResult, _result, merge_results
from .scenario import Scenario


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
    sf = safety_inputs(batch, True)
    fws = filter_workspace(batch)
    args = (batch.n_sub, batch.coeffs, batch.params, batch.plant, batch.sensing, batch.dists,
            batch.delay, batch.keys, st, D, True, rec_p, rec_m, sig, ws, sf, fws)
    for b in range(B):
        for k in range(T):
            E.run_steps(b, b + 1, k, k + 1, T, batch.dt, *args)
    return _result(batch, st, D, True, rec_p, rec_m, sf)


#: The plants :func:`simulate` drives: scenario ``plant`` name → driver, a function or a
#: ``"module:function"`` path imported on first use (so this module imports no driver).
#: A driver takes (scenarios, seeds, *, record, progress) and returns a SimulationResult.
PLANTS: dict[str, Callable[..., SimulationResult] | str] = {
    "mujoco": "clustersync.physics:simulate_physics",
}


def register_plant(name: str, driver: Callable[..., SimulationResult] | str) -> None:
    """Register (or replace) the driver of scenarios with ``plant = name``.

    Parameters
    ----------
    name : str
        The scenario's ``plant`` value.
    driver : callable or str
        ``driver(scenarios, seeds, *, record, progress)``, or its ``"module:function"``.
    """
    PLANTS[str(name)] = driver


def _driver(name: str) -> Callable[..., SimulationResult]:
    target = PLANTS.get(name)
    if target is None:
        raise RangeError(f"plant: no driver for {name!r}; known: kinematic, "
                         f"{', '.join(sorted(PLANTS))}")
    if isinstance(target, str):
        module, _, func = target.partition(":")
        target = getattr(importlib.import_module(module), func)
        PLANTS[name] = target
    return target


def simulate(scenarios: Scenario | Sequence[Scenario], seeds: Sequence[int] | None = None, *,
             record: bool = True, progress: bool | None = None, parallel: bool | None = None,
             chunk_steps: int = 1500) -> SimulationResult:
    """Simulate scenarios in closed loop.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        One per run (same robot count, control rate and duration). Each runs on its
        ``plant``: ``"kinematic"`` here (:func:`simulate_kinematic`), others through
        :data:`PLANTS` (``"mujoco"``: :func:`clustersync.physics.simulate_physics`); a batch
        of several plants is split and merged back in order.
    seeds : sequence of int, optional
        One per run; default each scenario's ``seed``. Same seed ⇒ identical results.
    record : bool
        Keep every time series (memory B·T·~100 floats); False keeps only the metrics.
    progress : bool, optional
        Show a progress bar; default when the run is long (B·T > 200,000 steps).
    parallel : bool, optional
        Kinematic runs: spread runs over the CPU cores; default when B ≥ 64.
    chunk_steps : int
        Kinematic runs: control steps per compiled call (granularity of the progress bar).

    Returns
    -------
    SimulationResult

    Raises
    ------
    RangeError
        See :func:`clustersync.batch.compile_batch`; also a recording that would not fit
        in memory (:func:`clustersync.batch.check_memory`), or a plant without a driver.
    """
    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    check_memory(scen, record=record)
    plants = {s.plant for s in scen}
    if plants == {"kinematic"}:
        return simulate_kinematic(scen, seeds, record=record, progress=progress,
                                  parallel=parallel, chunk_steps=chunk_steps)
    batch = compile_batch(scen, seeds)  # validates the whole batch, resolves the seeds
    sd = [int(x) for x in batch.seeds]
    parts, where = [], {}
    for plant in sorted(plants):
        idx = [i for i, s in enumerate(batch.scenarios) if s.plant == plant]
        group, group_seeds = [batch.scenarios[i] for i in idx], [sd[i] for i in idx]
        if plant == "kinematic":
            part = simulate_kinematic(group, group_seeds, record=record, progress=progress,
                                      parallel=parallel, chunk_steps=chunk_steps)
        else:
            part = _driver(plant)(group, group_seeds, record=record, progress=progress)
        parts.append(part)
        where |= {i: (len(parts) - 1, j) for j, i in enumerate(idx)}
    if len(parts) == 1:
        return parts[0]
    return merge_results(parts, [where[i] for i in range(len(scen))])


def simulate_kinematic(scenarios: Sequence[Scenario], seeds: Sequence[int] | None = None, *,
                       record: bool = True, progress: bool | None = None,
                       parallel: bool | None = None, chunk_steps: int = 1500
                       ) -> SimulationResult:
    """The kinematic plant's driver: the compiled engine over a batch.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Runs with ``plant = "kinematic"``.
    seeds : sequence of int, optional
        One per run.
    record, progress, parallel, chunk_steps
        As for :func:`simulate`.

    Returns
    -------
    SimulationResult
    """
    scen = list(scenarios)
    return simulate_compiled(compile_batch(scen, seeds), record=record, progress=progress,
                             parallel=parallel, chunk_steps=chunk_steps)


def simulate_compiled(batch: CompiledBatch, *, record: bool = True,
                      progress: bool | None = None, parallel: bool | None = None,
                      chunk_steps: int = 1500) -> SimulationResult:
    """The kinematic engine over a batch already lowered to arrays
    (:func:`clustersync.batch.compile_batch`, or a sweep's array lowering).

    Parameters
    ----------
    batch : CompiledBatch
        The runs' arrays.
    record, progress, parallel, chunk_steps
        As for :func:`simulate`.

    Returns
    -------
    SimulationResult
    """
    st, D, rec_p, rec_m, sf = _advance_all(batch, record, progress, parallel, chunk_steps)
    return _result(batch, st, D, record, rec_p, rec_m, sf)


def batch_accumulators(batch: CompiledBatch, *, parallel: bool | None = None) -> np.ndarray:
    """The metric accumulators of a lowered batch, metrics only: what
    ``simulate_compiled(batch, record=False)`` finalizes into its metrics, without a result
    or one :class:`clustersync.metrics.Metrics` per run (a sweep writes
    :func:`clustersync.metrics.finalize_columns` of them).

    Parameters
    ----------
    batch : CompiledBatch
        The runs' arrays.
    parallel : bool, optional
        As for :func:`simulate`.

    Returns
    -------
    ndarray, shape (B, metrics.SIZE)
    """
    return _advance_all(batch, False, False, parallel, 1500)[0].acc


def _advance_all(batch, record, progress, parallel, chunk_steps):
    """Every step of every run of ``batch``: (state, diagnostics, recorded poses, recorded
    measured poses, safety inputs)."""
    B, T = len(batch.scenarios), batch.n_steps
    st, D, rec_p, rec_m, sf, fshape = _engine_inputs(batch, record)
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
                rec_m, sf, fshape)
        if bar is not None:
            bar.update(B * (k1 - k0))
    if bar is not None:
        bar.close()
    return st, D, rec_p, rec_m, sf


def _engine_inputs(batch: CompiledBatch, record: bool) -> tuple:
    """Fresh loop state and buffers of a batch: (state, diagnostics, recorded true and
    measured poses, safety inputs, filter scratch shape), as the engine takes them."""
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T if record else B)
    rec_p = np.zeros((B, T, batch.n, 3)) if record else np.zeros((1, 1, batch.n, 3))
    rec_m = np.zeros_like(rec_p)
    return st, D, rec_p, rec_m, safety_inputs(batch, record), filter_shape(batch)


def _tail_compiler(s: Scenario, record: bool):
    """Fork a process that compiles the engine's tail stages for ``s`` into the cache
    (:func:`clustersync.engine.precompile_tail`) and exits; None where it cannot help or
    may not: one core, a plant other than the kinematic engine's, no ``fork``, or a
    daemonic process (a Dask or ``Pool`` worker may not have children)."""
    import multiprocessing as mp

    from ._platform import can_fork, usable_cores

    if usable_cores() < 2 or s.plant != "kinematic" or not can_fork():
        return None
    proc = mp.get_context("fork").Process(target=_compile_tail, args=(s, record),
                                          name="clustersync-compile", daemon=True)
    proc.start()
    return proc


def _compile_tail(s: Scenario, record: bool) -> None:
    """The forked process of :func:`_tail_compiler` (quiet: it only writes cache files).

    A failure here is not reported: the first process then compiles these kernels itself
    and meets the same error, if any, where it is reported once."""
    import os

    try:
        _compile_tail_stages(s, record)
    except BaseException:  # see above: the first process reports it
        os._exit(1)


def _compile_tail_stages(s: Scenario, record: bool) -> None:
    batch = compile_batch([s])
    st, D, rec_p, rec_m, sf, fshape = _engine_inputs(batch, record)
    T = batch.n_steps
    E.precompile_tail(0, T, T, batch.dt, batch.n_sub, batch.coeffs, batch.params,
                      batch.plant, batch.sensing, batch.dists, batch.delay, batch.keys, st,
                      D, record, rec_p, rec_m, sf, fshape)
    # then what the figures call from Python that the run does not: the IK of the desired
    # formation (plotting.formation_positions), else each figure worker compiles it apart
    from .kinematics import cluster_forward, cluster_inverse

    kw = {"definition": s.definition, "signed_beta": s.controller.signed_beta}
    cluster_inverse(cluster_forward(batch.initial_poses[:1], **kw), **kw)


def _tail_kernels(exclude) -> list:
    """The kernels only the tail stages reach: those the forked compile provides
    (what the rest of the loop, the lowering and the result also reach, this process
    compiles first itself)."""
    from ._jit import _reachable

    rest = {id(d) for d in _reachable([compile_batch, new_state, safety_inputs, filter_shape,
                                       E.apply_kicks, E.capture, E.control_step,
                                       E._serial_arguments, _result], exclude)}
    return [d for d in _reachable(E.TAIL_STAGES, exclude) if id(d) not in rest]


def warm_up(scenario: Scenario | None = None, *, parallel: bool = False,
            progress: bool | None = None, stream: TextIO | None = None) -> list[str]:
    """Compile the simulation kernels before a run, saying so, if the cache is cold.

    A warm cache (the usual case after the first run of an install) costs a look at
    numba's index files (milliseconds) and prints nothing. A cold one — first run, a new
    numba or Python, or a changed package source (:func:`_invalidate_stale_cache`) —
    prints one line and a progress bar while a few steps of ``scenario`` are simulated,
    which compiles every kernel its full run needs (~15 s).

    Parameters
    ----------
    scenario : Scenario, optional
        The scenario about to run (its plant and options select the kernels); default
        :func:`clustersync.scenario.default_scenario`.
    parallel : bool
        Also compile the multi-core engine (batches of ≥ 64 runs, e.g. ``gains --map``).
    progress : bool, optional
        Show the bar; default when ``stream`` is a terminal.
    stream : text file, optional
        Default ``sys.stderr``.

    Returns
    -------
    list of str
        The kernels compiled (``"module.function"``); empty when the cache was warm.
    """
    from ._jit import cache_from, cold_kernels, compile_notice
    from .scenario import MIN_STEPS, default_scenario, load_scenario, with_duration

    roots: list[object] = [simulate, default_scenario, load_scenario]
    if scenario is not None and scenario.plant == "mujoco":
        roots.append(_driver("mujoco"))
    from .safety import FILTER_ONLY_KERNELS

    # the filter's kernels compile only for a scenario that filters (numba prunes the stage;
    # the default scenario does not filter)
    filters = scenario is not None and scenario.safety.enabled
    exclude = () if filters else FILTER_ONLY_KERNELS
    cold = cold_kernels(roots, parallel=parallel, exclude=exclude)
    if not cold:
        return []
    s = default_scenario() if scenario is None else scenario  # loading compiles, too
    # the shortest valid run compiles all that a full run uses (the types do not change)
    s = with_duration(s, MIN_STEPS * s.controller.dt)
    # a second core compiles the loop's tail stages while this process compiles the rest,
    # which then loads them from the cache (docs/performance.md, "Cold start")
    helper = _tail_compiler(s, record=True)
    try:
        with compile_notice(len(cold), progress=progress, stream=stream) as compiled, \
                cache_from(_tail_kernels(exclude) if helper else (),
                           helper.is_alive if helper else bool):
            simulate(s, record=True, progress=False, parallel=parallel)
    finally:
        if helper is not None:
            helper.join(timeout=30.0)
            if helper.is_alive():  # pragma: no cover - a wedged compile: do not wait on it
                helper.kill()
    return compiled


@dataclass(frozen=True)
class SafetyCost:
    """What safety costs one run's formation: the same scenario with and without it.

    Attributes
    ----------
    scenario : str
        Scenario name.
    shape_iae_safe, shape_iae_unsafe : float
        Shape IAE with the scenario's safety settings, and with the filter and the cluster
        policy off.
    tracking_iae_safe, tracking_iae_unsafe : float
        The same for the tracking error (m·s).
    collisions_safe, collisions_unsafe : float
        Body overlaps that began, with and without safety.
    """

    scenario: str
    shape_iae_safe: float
    shape_iae_unsafe: float
    tracking_iae_safe: float
    tracking_iae_unsafe: float
    collisions_safe: float
    collisions_unsafe: float

    @property
    def shape_ratio(self) -> float:
        """Shape IAE with safety over without (> 1: safety costs formation accuracy)."""
        return self.shape_iae_safe / self.shape_iae_unsafe if self.shape_iae_unsafe else \
            float("nan")


def safety_cost(scenarios: Scenario | Sequence[Scenario], *,
                safe: SimulationResult | None = None) -> list[SafetyCost]:
    """The formation-error cost of safety: each scenario as given and with ``[safety]`` off
    (filter and cluster policy), same seeds, same plant.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        Runs, usually with the filter on.
    safe : SimulationResult, optional
        Their result if already simulated (then only the unsafe twins run).

    Returns
    -------
    list of SafetyCost
    """
    from dataclasses import replace

    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    if safe is None:
        safe = simulate(scen, record=False, progress=False)
    elif safe.n_runs != len(scen):
        raise RangeError(f"safe: expected a result of {len(scen)} runs, got {safe.n_runs}")
    off = [replace(s, safety=replace(s.safety, enabled=False,
                                     cluster=replace(s.safety.cluster, enabled=False)))
           for s in scen]
    unsafe = simulate(off, seeds=[int(x) for x in safe.seeds], record=False, progress=False)
    return [SafetyCost(s.name, a.shape_iae, b.shape_iae, a.tracking_iae, b.tracking_iae,
                       a.collisions, b.collisions)
            for s, a, b in zip(scen, safe.metrics, unsafe.metrics, strict=True)]
