"""The numerical monodromy of the full closed loop, through the compiled engine (formations §2.2).

The exact certificate (:mod:`clustersync.floquet`) covers mode B without saturation, where
the error dynamics are a linear periodic system. For modes A, C and classic, saturated
loops, motor lags and any plant state beyond the poses, :func:`numerical_monodromy`
estimates the Floquet multipliers of the loop that actually runs: every state coordinate
on the converged periodic orbit is perturbed by ±ε, all 2·dim copies (and one
unperturbed) run as one batch through :func:`clustersync.engine.advance_serial` (the same
stage code as :func:`clustersync.simulate`) for one period map (an integer number of
control steps, :func:`clustersync.period.control_horizon`), and the central-difference
Jacobian of that map gives the multipliers.

State coordinates: poses x_i, y_i (m) and q_i (rad, REP-103: counter-clockwise from +x),
the controller's integrated references (m), previous reference headings (rad) and filtered
turn rates (rad/s) in modes A, C and classic, and wheel speeds (rad/s) with a motor lag.
Angles are perturbed and differenced wrapped to (−π, π].

Layer: a driver, beside :mod:`clustersync.sim` (it runs the engine on lowered batches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ._format import fmt, frozen, plain
from ._validate import positive
from .angles import wrap_angle
from .batch import compile_batch, filter_shape, new_state, safety_inputs
from .engine import EngineState, advance_serial
from .errors import RangeError
from .period import _horizon_or_period, control_horizon
from .scenario import Scenario

__all__ = ["NumericalMonodromy", "numerical_monodromy"]


def _rate(rho: float, horizon: float) -> float:
    if rho <= 0.0:
        return math.inf
    return -math.log(rho) / horizon


@dataclass(frozen=True, eq=False)
class NumericalMonodromy:
    """Floquet multipliers of the full closed loop, from one batch through the engine.

    Attributes
    ----------
    scenario : str
        Name of the scenario.
    mode : str
        Joining mode.
    n : int
        Robot count.
    period : float
        Reference period T_p (s).
    horizon : float
        Length of the period map (s): m·T_p, an integer number of control steps.
    control_steps : int
        Control steps of the period map.
    t0 : float
        Time (s) on the converged orbit where the state is perturbed.
    eps : float
        Perturbation (m, rad, m/s or rad/s by coordinate).
    state_names : tuple of str
        The perturbed coordinates, in Jacobian order: ``x_i``, ``y_i``, ``q_i`` (poses),
        ``ref_x_i``, ``ref_y_i``, ``ref_heading_i``, ``omega_filter_i`` (controller state,
        modes A, C, classic), ``wheel_R_i``, ``wheel_L_i`` (with a motor lag).
    jacobian : ndarray, shape (dim, dim)
        Central-difference Jacobian of the period map (angles differenced wrapped).
    multipliers : ndarray of complex, shape (dim,)
        Its eigenvalues, by modulus descending.
    rho : float
        Largest modulus.
    rate : float
        −ln ρ / horizon (1/s).
    marginal : tuple of (complex, tuple of str)
        Each multiplier with |λ| ≥ 1 − 1e-6 and the states that dominate its eigenvector
        (components ≥ 30 % of the largest).
    orbit_residual : float
        Change (m) of the unperturbed copy's tracking errors over the horizon: small on a
        converged periodic orbit.
    notes : tuple of str
        Caveats (state the perturbation cannot reach, such as a latency's history).
    """

    scenario: str
    mode: str
    n: int
    period: float
    horizon: float
    control_steps: int
    t0: float
    eps: float
    state_names: tuple[str, ...]
    jacobian: np.ndarray
    multipliers: np.ndarray
    rho: float
    rate: float
    marginal: tuple[tuple[complex, tuple[str, ...]], ...]
    orbit_residual: float
    notes: tuple[str, ...]

    def summary(self) -> str:
        """A readable block of the numerical monodromy.

        Returns
        -------
        str
        """
        lines = [f"Numerical monodromy (engine, mode {self.mode}): {self.scenario}, n = "
                 f"{self.n}, {len(self.state_names)} states, horizon {fmt(self.horizon)} s "
                 f"({self.control_steps} control steps) from t0 = {fmt(self.t0)} s",
                 f"  |multipliers| {', '.join(fmt(abs(z)) for z in self.multipliers[:12])}"
                 + (" …" if len(self.multipliers) > 12 else ""),
                 f"  ρ = {fmt(self.rho)}, rate = {fmt(self.rate)} 1/s, orbit residual "
                 f"{fmt(self.orbit_residual)} m"]
        for z, names in self.marginal:
            lines.append(f"  |λ| = {fmt(abs(z))} ≥ 1 along {', '.join(names)}")
        lines += [f"  - {x}" for x in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable plain types (complex as [re, im]).

        Returns
        -------
        dict
        """
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}


def _state_layout(n: int, mode: str, lag: bool) -> list[tuple[str, str, int, bool]]:
    """(name, EngineState field, flat index in the run's row, is an angle)."""
    rows = []
    for i in range(n):
        for c, nm in enumerate(("x", "y", "q")):
            rows.append((f"{nm}_{i + 1}", "poses", 3 * i + c, nm == "q"))
    if mode != "B":
        for i in range(n):
            rows.append((f"ref_x_{i + 1}", "ctrl", 2 * i, False))
            rows.append((f"ref_y_{i + 1}", "ctrl", 2 * i + 1, False))
        rows += [(f"ref_heading_{i + 1}", "ctrl", 2 * n + i, True) for i in range(n)]
        rows += [(f"omega_filter_{i + 1}", "ctrl", 3 * n + i, False) for i in range(n)]
    if lag:
        for i in range(n):
            rows.append((f"wheel_R_{i + 1}", "wheels", 2 * i, False))
            rows.append((f"wheel_L_{i + 1}", "wheels", 2 * i + 1, False))
    return rows


def _advance(batch, st, D, k0: int, k1: int) -> None:
    n = batch.n
    rec = np.zeros((1, 1, n, 3))
    advance_serial(k0, k1, batch.n_steps, batch.dt, batch.n_sub, batch.coeffs,
                     batch.params, batch.plant, batch.sensing, batch.dists, batch.delay,
                     batch.keys, st, D, False, rec, rec.copy(), safety_inputs(batch, False),
                     filter_shape(batch))


def numerical_monodromy(scenario, *, settle: float | None = None, eps: float = 1e-6,
                        period: float | None = None) -> NumericalMonodromy:
    """Floquet multipliers of a scenario's full closed loop (any mode, saturation included).

    The scenario (without its disturbances) runs to ``t0`` ≈ ``settle`` on the converged
    orbit; its engine state is copied into a batch of 2·dim + 1 runs, coordinate j of copy
    2j+1 (2j+2) is moved by +ε (−ε), and the whole batch advances one horizon (an integer
    number of control steps, :func:`control_horizon`) through the compiled engine
    (:func:`clustersync.engine.advance_serial`, the same stage code as
    :func:`clustersync.simulate`). The central differences of the final states give the
    Jacobian of the period map, whose eigenvalues are the Floquet multipliers.

    Parameters
    ----------
    scenario : Scenario
        A kinematic-plant scenario with a periodic reference.
    settle : float, optional
        Time (s) to converge onto the periodic orbit before perturbing; default five
        horizons.
    eps : float
        Perturbation size (m for positions, rad for angles), in (0, 1e-2].
    period : float, optional
        Reference period (s); default the detected one.

    Returns
    -------
    NumericalMonodromy

    Raises
    ------
    RangeError
        A non-kinematic plant, no period, or bad ``settle`` / ``eps``.

    Notes
    -----
    The state is the true poses (3n), in modes A, C and classic also the controller's
    integrated references, previous reference headings and filtered turn rates (4n), and
    with a motor lag the wheel speeds (2n). With a sensing latency, a capture rate below
    the control rate or a command delay, past samples and queued commands are state too;
    they are not perturbed (a note says so) and the multipliers are then approximate.
    Sensing noise has the same seed in every copy, so it cancels in the differences.
    """
    if not isinstance(scenario, Scenario):
        raise RangeError(f"scenario: expected a clustersync Scenario, got "
                         f"{type(scenario).__name__}")
    if scenario.plant != "kinematic":
        raise RangeError(f"plant: the numerical monodromy drives the kinematic engine, got "
                         f"{scenario.plant!r}")
    eps = positive(eps, "eps")
    if eps > 1e-2:
        raise RangeError(f"eps: expected a perturbation in (0, 0.01], got {eps!r}")
    c = scenario.controller
    dt = c.dt
    traj = scenario.trajectory_object()
    n = scenario.robots.count
    T = _horizon_or_period(traj, period, c.v_min)
    _, P, exact = control_horizon(T, dt)
    notes = []
    if not exact:
        notes.append(f"the period {fmt(T)} s is not a whole number of control steps; the "
                     f"map spans {P} steps ({fmt(P * dt)} s)")
    settle = 5.0 * P * dt if settle is None else positive(settle, "settle")
    k0 = max(1, round(settle / dt))
    base = replace(scenario, disturbances=(), duration=(k0 + P) * dt)
    if scenario.disturbances:
        notes.append("disturbances removed: the monodromy is that of the undisturbed loop")
    if scenario.sensing.latency > 0 or (scenario.sensing.capture_rate_hz or c.rate_hz) < c.rate_hz:
        notes.append("sensing latency or a slow capture rate: past motion-capture samples are "
                     "state that is not perturbed; the multipliers are approximate")
    if scenario.actuation.command_delay > 0:
        notes.append("command delay: queued commands are state that is not perturbed; the "
                     "multipliers are approximate")
    lag = scenario.actuation.motor_lag > 0
    layout = _state_layout(n, c.mode, lag)
    dim = len(layout)
    B = 2 * dim + 1

    one = compile_batch([base])
    st1, D1 = new_state(one, 1)
    _advance(one, st1, D1, 0, k0)
    e_before = np.array(D1.e[0])

    big = compile_batch([base] * B)
    st, D = new_state(big, B)
    for name in EngineState._fields:
        getattr(st, name)[...] = getattr(st1, name)[0]

    def gather(state) -> np.ndarray:
        cols = [getattr(state, f).reshape(B, -1)[:, j] for _, f, j, _ in layout]
        return np.stack(cols, axis=1)

    x0 = gather(st)
    delta = np.zeros((B, dim))
    delta[1 + 2 * np.arange(dim), np.arange(dim)] = eps
    delta[2 + 2 * np.arange(dim), np.arange(dim)] = -eps
    x = x0 + delta
    for col, (_, f, j, angle) in enumerate(layout):
        arr = getattr(st, f).reshape(B, -1)
        arr[:, j] = wrap_angle(x[:, col]) if angle else x[:, col]
    _advance(big, st, D, k0, k0 + P)
    x1 = gather(st)
    diff = x1[1::2] - x1[2::2]  # (dim, dim): row j = copy +e_j minus copy −e_j
    is_angle = np.array([a for *_, a in layout])
    diff[:, is_angle] = wrap_angle(diff[:, is_angle])
    J = (diff / (2.0 * eps)).T
    lam, vec = np.linalg.eig(J)
    order = np.lexsort((np.angle(lam), -np.abs(lam)))
    lam, vec = lam[order].astype(np.complex128), vec[:, order]
    rho = float(np.abs(lam).max())
    names = [nm for nm, *_ in layout]
    marginal = []
    for z, v in zip(lam, vec.T, strict=True):
        if abs(z) >= 1.0 - 1e-6:
            a = np.abs(v)
            marginal.append((complex(z), tuple(nm for nm, ai in zip(names, a, strict=True)
                                               if ai >= 0.3 * a.max())))
    residual = float(np.abs(np.array(D.e[0]) - e_before).max())
    return NumericalMonodromy(
        scenario=scenario.name, mode=c.mode, n=n, period=T, horizon=P * dt, control_steps=P,
        t0=k0 * dt, eps=eps, state_names=tuple(names), jacobian=frozen(J),
        multipliers=frozen(lam), rho=rho, rate=_rate(rho, P * dt),
        marginal=tuple(marginal), orbit_residual=residual, notes=tuple(notes))
