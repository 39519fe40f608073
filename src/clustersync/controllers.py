"""Synchronized cluster-space controllers as explicit-state step functions (spec §2.8–2.13).

One control step maps *(measured poses, desired cluster jets, state)* to *(commands, new
state, diagnostics)*. The math lives in one compiled kernel,
:func:`clustersync.control_step.step_kernel`, which handles one run;
:func:`controller_step` calls it over any batch of runs, and the simulator calls its parts
from its own compiled loop — there is no second copy.

Laws (errors are desired − actual, angles wrapped to (−π, π]):

* cluster level (§2.8): ċ_r = ċ_d + K e_c, ṙ_r = J⁻¹(c) ċ_r, each robot's
  ‖(ẋ_ir, ẏ_ir)‖ clamped to ``ref_speed_max`` (anti-windup);
* synchronized inner law (§2.9): e_i = r_id − r_i, Δ = S_G e / n for x and y separately,
  v_i = (ẋ_id + kΔx_i) cos q_i + (ẏ_id + kΔy_i) sin q_i, ω_i = ω_id + k_qi e_qi,
  which gives the closed loop (44)–(46) exactly;
* saturation (§2.13 step 6): curvature-preserving scaling (default) or clipping.

Joining modes (§2.10):

* ``"A"`` cascade (default): the cluster law generates r_id = r_i(0) + ∫ṙ_r dt and ṙ_id = ṙ_r;
  q_id = atan2(ẏ_ir, ẋ_ir) and ω_id is its low-pass-filtered discrete derivative.
* ``"B"`` IK feed-forward: r_id = IK(c_d), ṙ_id = J⁻¹(c_d)ċ_d, with q_id and ω_id analytic
  from the exact second-order IK jets; K is unused (reproduces Appendices A and B).
* ``"C"`` virtual cluster: the cluster law runs on virtual points r_v with c_v = FK(r_v),
  r_v(0) = r(0); the robots track r_v.
* ``"classic"``: Mas–Kitts cluster control with no inner tracking loop, v_i = ṙ_irᵀ(cos q_i,
  sin q_i), ω_i = ω_id + k_qi e_qi (baseline).

The uncoupled baseline is the synchronized law with μ̄ = β̄ = 0 (:meth:`Gains.uncoupled`).

θ_c in every cluster vector here is the spec's clockwise-from-+y angle (§2.3).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ._validate import as_float_array, as_poses, positive, require_finite
from .control_step import (  # noqa: F401 - the compiled step, re-exported
    MODE_A,
    MODE_B,
    MODE_C,
    MODE_CLASSIC,
    Workspace,
    _init_batch,
    _step_batch,
    cluster_error_positions,
    make_workspace,
    saturate_step,
    step_kernel,
)
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError
from .gains import Gains, check_robot_count, n_position_vars
from .kinematics import DEFINITIONS, definition_code, kernel_code
from .robots import BURGER, SATURATION_MODES, RobotParams

#: Controller modes by name.
MODES = {"A": MODE_A, "B": MODE_B, "C": MODE_C, "classic": MODE_CLASSIC}


class ControllerParams(NamedTuple):
    """Numeric controller parameters for a batch of R configurations, as the compiled
    kernel takes them (build with :meth:`ControllerConfig.params` or :func:`stack_params`).

    Every field but ``dt`` has a leading axis of length R; run b of a batch uses row b, or
    row 0 when R = 1 (one configuration shared by the whole batch).

    Attributes
    ----------
    mode : ndarray of int64, (R,)
        Joining mode code (:data:`MODES`).
    k : ndarray, (R,)
        Inner gain k (1/s).
    S_G : ndarray, (R, n, n)
        Synchronization matrix.
    k_q : ndarray, (R, n)
        Heading gains (1/s).
    K : ndarray, (R, m)
        Cluster gains (1/s).
    dt : float
        Control period (s), common to the batch.
    ref_speed_max : ndarray, (R,)
        Reference speed clamp (m/s).
    v_min : ndarray, (R,)
        Reference speed below which the heading is held (m/s).
    omega_alpha : ndarray, (R,)
        Filter coefficient 1 − exp(−dt/τ) of the ω_id filter.
    v_max, omega_max, wheel_max, wheel_radius, wheel_separation : ndarray, (R,)
        Robot limits (m/s, rad/s, rad/s) and geometry (m).
    saturation : ndarray of int64, (R,)
        Saturation mode code.
    leash : ndarray, (R,)
        Reference leash radius (m); 0 = off.
    definition : ndarray of int64, (R,)
        Cluster definition code (:data:`clustersync.kinematics.DEFINITIONS` index).
    """

    mode: np.ndarray
    k: np.ndarray
    S_G: np.ndarray
    k_q: np.ndarray
    K: np.ndarray
    dt: float
    ref_speed_max: np.ndarray
    v_min: np.ndarray
    omega_alpha: np.ndarray
    v_max: np.ndarray
    omega_max: np.ndarray
    wheel_max: np.ndarray
    wheel_radius: np.ndarray
    wheel_separation: np.ndarray
    saturation: np.ndarray
    leash: np.ndarray
    definition: np.ndarray


class Diagnostics(NamedTuple):
    """Every signal the paper plots, for a batch of runs (leading axes = batch).

    Attributes
    ----------
    c, c_d, e_c : ndarray, shape (..., 3n)
        Measured and desired cluster vectors and e_c = c_d − c (24), angles wrapped. The
        desired φ_id is q_id + θ_cd. θ_c is clockwise from +y (spec §2.3).
    r_d, rdot_d : ndarray, shape (..., n, 2)
        Robot reference positions (m) and velocities (m/s).
    q_d, omega_d : ndarray, shape (..., n)
        Reference headings q_id (rad, CCW from +x) and turn rates ω_id (rad/s).
    e : ndarray, shape (..., n, 2)
        Tracking errors (e_xi, e_yi) (m).
    e_q : ndarray, shape (..., n)
        Heading errors e_qi (rad).
    delta : ndarray, shape (..., n, 2)
        Synchronization errors (Δx_i, Δy_i) = (S_G e_x / n, S_G e_y / n) (m).
    v_raw, omega_raw : ndarray, shape (..., n)
        Commands before saturation (m/s, rad/s).
    v, omega : ndarray, shape (..., n)
        Commands sent (m/s, rad/s).
    wheels : ndarray, shape (..., n, 2)
        Wheel speeds (ω_R, ω_L) of the sent commands (rad/s).
    saturated : ndarray of bool, shape (..., n)
        True where saturation changed the command.
    ref_clamped : ndarray of bool, shape (..., n)
        True where the reference speed clamp acted (modes A, C, classic).

    Notes
    -----
    Fields may be added in later versions: do not unpack a Diagnostics positionally or
    rebuild one field by field; use :meth:`map` (and the names) instead. Inside the compiled
    kernels it is a NamedTuple of arrays.
    """

    c: np.ndarray
    c_d: np.ndarray
    e_c: np.ndarray
    r_d: np.ndarray
    rdot_d: np.ndarray
    q_d: np.ndarray
    omega_d: np.ndarray
    e: np.ndarray
    e_q: np.ndarray
    delta: np.ndarray
    v_raw: np.ndarray
    omega_raw: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    wheels: np.ndarray
    saturated: np.ndarray
    ref_clamped: np.ndarray

    def map(self, f: Callable[[np.ndarray], np.ndarray]) -> Diagnostics:
        """The same diagnostics with ``f`` applied to every field.

        Parameters
        ----------
        f : callable
            Takes one field's array and returns its replacement (e.g. a slice, a reshape or
            ``np.asarray``); it is called once per field, in field order.

        Returns
        -------
        Diagnostics
            Of the same type, field ``x`` being ``f(self.x)``.

        Examples
        --------
        >>> import numpy as np
        >>> d = empty_diagnostics((4,), 3).map(np.zeros_like)
        >>> d.map(lambda a: a[:2]).v.shape
        (2, 3)
        """
        return type(self)._make(f(a) for a in self)


def state_size(n: int) -> int:
    """Length of one run's controller state vector: 5n.

    Layout: reference/virtual positions (x, y) per robot (2n) | previous reference heading
    (n) | filtered ω_id (n) | heading-valid flags (n).
    """
    return 5 * check_robot_count(n)


def empty_diagnostics(batch: tuple[int, ...], n: int) -> Diagnostics:
    """Allocate uninitialised diagnostics for ``batch`` runs of ``n`` robots."""
    f = lambda *s: np.empty((*batch, *s))  # noqa: E731
    b = lambda *s: np.empty((*batch, *s), dtype=np.bool_)  # noqa: E731
    return Diagnostics(f(3 * n), f(3 * n), f(3 * n), f(n, 2), f(n, 2), f(n), f(n), f(n, 2),
                       f(n), f(n, 2), f(n), f(n), f(n), f(n), f(n, 2), b(n), b(n))


@dataclass(frozen=True)
class ControllerConfig:
    """Configuration of one controller (validated; see the module docstring for the laws).

    Defaults come from :data:`clustersync.defaults.DEFAULTS` (dt = 1 / ``rate_hz``).

    Parameters
    ----------
    mode : {"A", "B", "C", "classic"}
        Joining mode (§2.10); "A" is the cascade default.
    gains : Gains
        k, S_G, k_q and K.
    n : int
        Number of robots, 2 … 50.
    robot : RobotParams
        Limits used for saturation and the reference clamp (default TurtleBot3 Burger).
    dt : float
        Control period T_s (s); default 0.02 (50 Hz).
    ref_speed_fraction : float
        Reference clamp ‖ṙ_ir‖ ≤ ref_speed_fraction · v_max, in (0, 1]; default 0.9.
    v_min : float
        Below this reference speed (m/s) the tangent heading is undefined: q_id is held and
        ω_id = 0. Default 5e-3.
    omega_filter_tau : float
        Time constant (s) of the first-order filter on the discrete derivative of q_id in
        modes A, C and classic; 0 disables filtering. Default 0.2.
    saturation : {"curvature", "clip", "none"}
        Saturation mode (see :func:`clustersync.robots.saturate`).
    reference_leash : float
        Anti-windup of the integrated references of modes A and C (m, ≥ 0; 0 disables):
        after each step a reference farther than this from its measured robot is pulled
        back onto the circle of that radius. Without it a blocked robot's reference keeps
        running at the clamp speed (2 m in 10 s) and the team needs minutes to recover.
        Default 0.3 m, far above the errors of normal tracking. [D] (not in the paper.)
    definition : {"triangle", "pair", "frame"} or None
        Cluster definition of the desired jets (:mod:`clustersync.kinematics`); None (the
        default) resolves to ``triangle`` for n = 3, ``pair`` for n = 2, ``frame`` else.
    """

    mode: str = DEFAULTS["mode"]
    gains: Gains = field(default_factory=Gains)
    n: int = 3
    robot: RobotParams = BURGER
    dt: float = 1.0 / DEFAULTS["rate_hz"]
    ref_speed_fraction: float = DEFAULTS["ref_speed_fraction"]
    v_min: float = DEFAULTS["v_min"]
    omega_filter_tau: float = DEFAULTS["omega_filter_tau"]
    saturation: str = DEFAULTS["saturation"]
    reference_leash: float = DEFAULTS["reference_leash"]
    definition: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise RangeError(f"mode: expected one of {list(MODES)}, got {self.mode!r}")
        if self.saturation not in SATURATION_MODES:
            raise RangeError(f"saturation: expected one of {sorted(SATURATION_MODES)}, "
                             f"got {self.saturation!r}")
        if not isinstance(self.gains, Gains):
            raise RangeError(f"gains: expected a clustersync.Gains, got {type(self.gains)}")
        check_robot_count(self.n)
        code = definition_code(self.n, self.definition)
        object.__setattr__(self, "definition", DEFINITIONS[code])
        positive(self.dt, "dt")
        f = positive(self.ref_speed_fraction, "ref_speed_fraction")
        if f > 1:
            raise RangeError(f"ref_speed_fraction: expected a value in (0, 1], got {f!r}")
        positive(self.v_min, "v_min")
        positive(self.omega_filter_tau, "omega_filter_tau", allow_zero=True)
        positive(self.reference_leash, "reference_leash", allow_zero=True)
        # resolve per-robot / per-variable gain vectors now so a bad length fails here
        self.gains.heading_gains(self.n)
        self.gains.cluster_gains(self.n)

    def params(self) -> ControllerParams:
        """Pack the configuration for :func:`step_kernel` (R = 1).

        Returns
        -------
        ControllerParams
        """
        return stack_params([self])


def stack_params(configs: list[ControllerConfig]) -> ControllerParams:
    """Pack R configurations into one :class:`ControllerParams` (one row per configuration).

    Parameters
    ----------
    configs : list of ControllerConfig
        Same robot count n and control period dt.

    Returns
    -------
    ControllerParams

    Raises
    ------
    RangeError
        Empty list, or configurations that differ in n, dt or cluster definition.
    """
    if not configs:
        raise RangeError("configs: expected at least one ControllerConfig, got none")
    n, dt, dfn = configs[0].n, configs[0].dt, configs[0].definition
    for c in configs:
        if c.n != n or c.dt != dt or c.definition != dfn:
            raise RangeError(f"configs: all configurations in a batch need the same n, dt and "
                             f"cluster definition, got n = {c.n}, dt = {c.dt}, "
                             f"{c.definition!r} beside n = {n}, dt = {dt}, {dfn!r}")

    def col(f, dtype=np.float64):
        return np.ascontiguousarray(np.array([f(c) for c in configs], dtype=dtype))

    def alpha(c):
        return 1.0 if c.omega_filter_tau == 0 else 1.0 - math.exp(-c.dt / c.omega_filter_tau)

    return ControllerParams(
        col(lambda c: MODES[c.mode], np.int64), col(lambda c: c.gains.k),
        col(lambda c: c.gains.sync_matrix(n)), col(lambda c: c.gains.heading_gains(n)),
        col(lambda c: c.gains.cluster_gains(n)), float(dt),
        col(lambda c: c.ref_speed_fraction * c.robot.v_max), col(lambda c: c.v_min),
        col(alpha), col(lambda c: c.robot.v_max), col(lambda c: c.robot.omega_max),
        col(lambda c: c.robot.wheel_speed_max), col(lambda c: c.robot.wheel_radius),
        col(lambda c: c.robot.wheel_separation),
        col(lambda c: SATURATION_MODES[c.saturation], np.int64),
        col(lambda c: c.reference_leash),
        # the codes' integer type tells the kernels whether frame runs can come: a triangle
        # batch compiles no frame kernel
        col(lambda c: DEFINITIONS.index(c.definition),
            type(kernel_code(DEFINITIONS.index(dfn)))))


# ---------------------------------------------------------------------------------------
# public API

@dataclass(frozen=True, eq=False)
class ControllerState:
    """The controller's memory between two steps, for a batch of runs (leading axes).

    Make one with :func:`controller_init`; :func:`controller_step` returns the next one.
    The arrays are the state's own copies: treat them as read-only.

    Parameters
    ----------
    references : ndarray, shape (..., n, 2)
        Reference positions r_id (modes A, classic) or virtual points r_v (mode C) for
        the next step (m); unused by mode B.
    heading : ndarray, shape (..., n)
        Previous reference heading q_id (rad, CCW from +x), held while the reference is
        slower than ``v_min``.
    omega : ndarray, shape (..., n)
        Filtered reference turn rate ω_id (rad/s) of modes A, C and classic.
    heading_valid : ndarray of bool, shape (..., n)
        Whether ``heading`` holds a reference heading yet (False before the first step).

    Raises
    ------
    ShapeError
        If the arrays' shapes do not agree, or n is not 2 or 3.
    """

    references: np.ndarray
    heading: np.ndarray
    omega: np.ndarray
    heading_valid: np.ndarray

    def __post_init__(self) -> None:
        r = as_float_array(self.references, "references")
        if r.ndim < 2 or r.shape[-1] != 2:
            raise ShapeError(f"references: expected shape (..., n, 2), got {r.shape}")
        check_robot_count(r.shape[-2])
        h = as_float_array(self.heading, "heading")
        w = as_float_array(self.omega, "omega")
        v = np.asarray(self.heading_valid, dtype=np.bool_)
        for name, a in (("heading", h), ("omega", w), ("heading_valid", v)):
            if a.shape != r.shape[:-1]:
                raise ShapeError(f"{name}: expected shape {r.shape[:-1]} (the batch and robot "
                                 f"axes of references {r.shape}), got {a.shape}")
        for name, a in (("references", r), ("heading", h), ("omega", w),
                        ("heading_valid", v)):
            object.__setattr__(self, name, a)

    @property
    def n(self) -> int:
        """Number of robots n."""
        return int(self.references.shape[-2])

    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape (the leading axes; ``()`` for one run)."""
        return tuple(self.references.shape[:-2])

    def __getitem__(self, index) -> ControllerState:
        """The state of part of the batch, ``index`` applied to the batch axes."""
        if not self.shape:
            raise ShapeError("ControllerState: a single run's state has no batch axes to index")
        idx = index if isinstance(index, tuple) else (index,)
        return ControllerState(self.references[(*idx, Ellipsis, slice(None), slice(None))],
                               self.heading[(*idx, Ellipsis, slice(None))],
                               self.omega[(*idx, Ellipsis, slice(None))],
                               self.heading_valid[(*idx, Ellipsis, slice(None))])

    def is_finite(self) -> bool:
        """Whether every number of the state is finite.

        Returns
        -------
        bool
        """
        return bool(np.all(np.isfinite(self.references)) and np.all(np.isfinite(self.heading))
                    and np.all(np.isfinite(self.omega)))


# The kernels keep a run's state as one flat vector of 5n floats (see state_size):
# (x, y) per robot | heading | omega | heading-valid flag (1.0 / 0.0).

def _state_to_flat(state: ControllerState) -> np.ndarray:
    """The kernel's (..., 5n) vector of ``state``."""
    r = state.references
    return np.concatenate([r.reshape(*r.shape[:-2], -1), state.heading, state.omega,
                           state.heading_valid.astype(np.float64)], axis=-1)


def _state_from_flat(flat: np.ndarray, n: int) -> ControllerState:
    """A :class:`ControllerState` of the kernel's (..., 5n) vector(s)."""
    batch = flat.shape[:-1]
    return ControllerState(flat[..., : 2 * n].reshape(*batch, n, 2).copy(),
                           flat[..., 2 * n: 3 * n].copy(), flat[..., 3 * n: 4 * n].copy(),
                           flat[..., 4 * n: 5 * n] > 0.5)


@dataclass(frozen=True, eq=False)
class StepResult:
    """Output of :func:`controller_step`.

    Parameters
    ----------
    commands : ndarray, shape (..., n, 2)
        Saturated (v, ω) per robot (m/s, rad/s), ready for cmd_vel: the package's one
        command currency (the same layout the simulator and the bridge use).
    state : ControllerState
        The controller state for the next step.
    diagnostics : Diagnostics
        Every internal signal, with the same leading batch axes.
    """

    commands: np.ndarray
    state: ControllerState
    diagnostics: Diagnostics


def _init_flat(poses: np.ndarray, n: int) -> np.ndarray:
    """The kernel's initial (..., 5n) state vectors at ``poses`` (the engine's path)."""
    P = as_poses(poses, "poses", n=n)
    flat = P.reshape(-1, n, 3)
    state = np.empty((flat.shape[0], state_size(n)))
    _init_batch(flat, state)
    return state.reshape(*P.shape[:-2], state.shape[-1])


def controller_init(poses: np.ndarray, config: ControllerConfig | Sequence[ControllerConfig]
                    ) -> ControllerState:
    """Initial controller state for runs starting at ``poses``.

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Measured initial poses (m, m, rad).
    config : ControllerConfig or sequence of ControllerConfig
        The controller (only its n is used), or one per run as for :func:`controller_step`.

    Returns
    -------
    ControllerState
        With the batch shape of ``poses``. References start at the robots' positions
        (modes A, C: r_d(0) = r(0)); no reference heading is known yet, so the first step
        uses the tangent heading without a derivative.
    """
    n = _configs(config)[0].n
    return _state_from_flat(_init_flat(poses, n), n)


def _configs(config) -> tuple[ControllerConfig, ...]:
    cfgs = (config,) if isinstance(config, ControllerConfig) else tuple(config)
    if not cfgs or not all(isinstance(c, ControllerConfig) for c in cfgs):
        raise RangeError("config: expected a ControllerConfig or a non-empty sequence of "
                         f"them, got {config!r}")
    return cfgs


_PARAMS_CACHE: dict[tuple[int, ...], tuple[tuple[ControllerConfig, ...], ControllerParams]] = {}


def _params(cfgs: tuple[ControllerConfig, ...]) -> ControllerParams:
    """:func:`stack_params` of ``cfgs``, cached by identity (a control loop passes the same
    configuration objects every period; the cache keeps them alive, so ids stay valid)."""
    key = tuple(map(id, cfgs))
    hit = _PARAMS_CACHE.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], cfgs, strict=True)):
        return hit[1]
    prm = stack_params(list(cfgs))
    if len(_PARAMS_CACHE) >= 32:
        _PARAMS_CACHE.clear()
    _PARAMS_CACHE[key] = (cfgs, prm)
    return prm


def _desired_jets(desired, m: int) -> np.ndarray:
    if isinstance(desired, (tuple, list)):
        if len(desired) != 3:
            raise ShapeError("desired: expected (c_d, c_d_dot, c_d_ddot), got a sequence of "
                             f"length {len(desired)}")
        parts = [as_float_array(d, f"desired[{i}]") for i, d in enumerate(desired)]
        try:
            shape = np.broadcast_shapes(*(p.shape for p in parts))
        except ValueError:
            raise ShapeError("desired: c_d, c_d_dot and c_d_ddot shapes "
                             f"{[p.shape for p in parts]} do not broadcast") from None
        arr = np.stack([np.broadcast_to(p, shape) for p in parts], axis=-2)
    else:
        arr = as_float_array(desired, "desired")
    if arr.ndim < 2 or arr.shape[-2:] != (3, m):
        raise ShapeError(f"desired: expected position-cluster jets of shape (..., 3, {m}) "
                         f"(value, rate, acceleration of {m} variables), got {arr.shape}")
    require_finite(arr, "desired")
    return arr


def controller_step(
    poses: np.ndarray,
    desired: np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray],
    state: ControllerState,
    config: ControllerConfig | Sequence[ControllerConfig],
) -> StepResult:
    """Run one control step for a batch of runs.

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Measured poses (x, y, q): m, m, rad (q CCW from +x).
    desired : array_like, shape (..., 3, m), or a tuple (c_d, c_d_dot, c_d_ddot) of (..., m)
        Desired position cluster variables (x_c, y_c, θ_c, p, q, β_c) (m = 6) or
        (x_c, y_c, θ_c, d) (m = 4) at this instant, with first and second time derivatives,
        e.g. from :meth:`clustersync.trajectories.ClusterTrajectory.evaluate`. Broadcast
        against the batch of ``poses``.
    state : ControllerState
        From :func:`controller_init` or the previous step; its batch shape broadcasts
        against that of ``poses``.
    config : ControllerConfig or sequence of ControllerConfig
        One controller for the whole batch, or one per run of the (flattened) batch, all
        with the same n and dt. Passing the same object again is cheap: its packed
        parameters are cached.

    Returns
    -------
    StepResult
        ``commands`` (..., n, 2) as (v, ω) (m/s, rad/s), the next ``state`` and
        ``diagnostics``, all with the broadcast batch shape.

    Raises
    ------
    ShapeError
        Shapes that do not agree with n or do not broadcast, or a number of configurations
        other than 1 or the batch size.
    RangeError
        No configuration, or configurations that differ in n or dt.

    Notes
    -----
    Poses are not checked for singular formations here (a controller must keep running);
    :func:`clustersync.conditioning.formation_conditioning` reports them.
    """
    cfgs = _configs(config)
    n = cfgs[0].n
    if not isinstance(state, ControllerState):
        raise ShapeError("state: expected a ControllerState (from controller_init or the "
                         f"previous step), got {type(state).__name__}")
    if state.n != n:
        raise ShapeError(f"state: expected the state of n = {n} robots, got n = {state.n}")
    commands, flat, D = _step_flat(poses, desired, _state_to_flat(state), _params(cfgs))
    return StepResult(commands, _state_from_flat(flat, n), D)


def _step_flat(poses, desired, state: np.ndarray, prm: ControllerParams
               ) -> tuple[np.ndarray, np.ndarray, Diagnostics]:
    """One step on the kernel's flat (..., 5n) state and packed parameters (private path:
    returns commands (..., n, 2), the next flat state and the diagnostics)."""
    n = prm.S_G.shape[1]
    m = n_position_vars(n)
    P = as_poses(poses, "poses", n=n)
    cd = _desired_jets(desired, m)
    st = as_float_array(state, "state")
    if st.ndim < 1 or st.shape[-1] != state_size(n):
        raise ShapeError(f"state: expected shape (..., {state_size(n)}) for n = {n}, "
                         f"got {st.shape}")
    require_finite(st, "state")
    try:
        batch = np.broadcast_shapes(P.shape[:-2], cd.shape[:-2], st.shape[:-1])
    except ValueError:
        raise ShapeError(f"poses {P.shape}, desired {cd.shape} and state {st.shape[:-1]} "
                         "have batch shapes that do not broadcast") from None
    B = int(np.prod(batch, dtype=np.int64))
    Pf = np.ascontiguousarray(np.broadcast_to(P, (*batch, n, 3))).reshape(B, n, 3)
    cdf = np.ascontiguousarray(np.broadcast_to(cd, (*batch, 3, m))).reshape(B, 3, m)
    sf = np.ascontiguousarray(np.broadcast_to(st, (*batch, st.shape[-1]))).reshape(B, -1)
    if prm.k.shape[0] not in (1, B):
        raise ShapeError(f"config: expected 1 or {B} configurations (one per run of the "
                         f"batch {batch}), got {prm.k.shape[0]}")
    new_state = np.empty_like(sf)
    cmd = np.empty((B, n, 2))
    D = empty_diagnostics((B,), n)
    _step_batch(Pf, cdf, prm, sf, new_state, cmd, D)
    D = D.map(lambda a: a.reshape(*batch, *a.shape[1:]))
    return cmd.reshape(*batch, n, 2), new_state.reshape(*batch, -1), D
