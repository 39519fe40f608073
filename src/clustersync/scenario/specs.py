"""The sections of a scenario and :class:`Scenario` itself: frozen dataclasses whose fields carry
their checker and range, validated when constructed (see :mod:`clustersync.scenario`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from ..angles import wrap_angle
from ..avoidance import ClearancePlan
from ..conditioning import pair_distances
from ..controllers import MODES, ControllerConfig
from ..defaults import DEFAULTS as _D
from ..errors import ChiralityError, SingularFormationError
from ..formations import MIN_DISTANCE
from ..gains import (
    CLUSTER_GAIN_MAX,
    K_MAX,
    MAX_ROBOTS,
    MIN_ROBOTS,
    SYNC_ENTRY_MAX,
    Gains,
    n_position_vars,
)
from ..kinematics import cluster_forward, shape_names
from ..robots import ROBOT_MODELS, SATURATION_MODES, RobotParams
from ..trajectories import ClusterTrajectory, Signal, paper_trajectory, robot_references
from ._schema import (
    ScenarioError,
    _at,
    _build,
    _choice,
    _describe,
    _field,
    _flag,
    _formats,
    _integer,
    _listing,
    _name,
    _num,
    _number,
    _number_or_numbers,
    _optional,
    _Range,
    _Spec,
    _string,
    _suggest,
    _table,
    _translated,
    _triples,
)
from .disturbances import Disturbance, _disturbances
from .formation import CouplingSpec, FormationSpec
from .plants import PhysicsSpec, RosSpec
from .safety import (
    Obstacle,
    SafetySpec,
    _obstacles,
    check_start_obstacles,
    cluster_plan,
    obstacle_table,
)

#: Offsets (dx m, dy m, dheading rad) added to the desired formation at t = 0 when a
#: scenario gives neither ``initial_poses`` nor ``initial_offset`` (spec §3.5: "about
#: 0.1–0.2 m off and 0.4 rad off in heading"); the first ``count`` rows are used.
DEFAULT_INITIAL_OFFSET: tuple[tuple[float, float, float], ...] = (
    (0.1, 0.15, 0.4), (-0.15, 0.1, 0.4), (0.2, -0.1, 0.4))


def default_offsets(n: int) -> tuple[tuple[float, float, float], ...]:
    """The default start offsets of ``n`` robots: :data:`DEFAULT_INITIAL_OFFSET` repeated.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    tuple of (float, float, float)
        (dx m, dy m, dheading rad) per robot.
    """
    return tuple(DEFAULT_INITIAL_OFFSET[i % 3] for i in range(n))

#: Half distance d (m) of a 2-robot formation flying a paper preset (the presets are
#: triangles; for n = 2 their p, q, β_c are replaced by this constant d).
PAIR_HALF_DISTANCE = 0.25

def _position_variables(n: int, definition: str | None = None) -> tuple[str, ...]:
    """Position cluster variables a trajectory of ``n`` robots defines."""
    return ("x_c", "y_c", "theta_c", *shape_names(n, definition))


#: Every variable name a [trajectory.variables] table may hold (the frame's a_i, b_i for
#: robots 2 … 49 included).
_ALL_VARIABLES = ("x_c", "y_c", "theta_c", "p", "q", "beta_c", "d", "d_1",
                  *(f"{ab}_{i}" for i in range(2, MAX_ROBOTS) for ab in "ab"))

#: The names shown in messages (the a_i, b_i are summarised).
_SHOWN_VARIABLES = ("x_c", "y_c", "theta_c", "p", "q", "beta_c", "d", "d_1", "a_2", "b_2",
                    "…")

_PRESETS = ("S1", "S2", "S3", "S4", "S5", "S6")

_NO_PRESET = "none"  # TOML has no null: this word means preset = None

#: Bounds of a trajectory signal's parameters, in the variable's unit (m or rad) and s. A
#: lab arena is a few metres wide; 1 km of offset and 100 m of amplitude leave room for
#: outdoor fields, while 1e300 would overflow the references.
_SIGNAL_OFFSET = _Range(-1e3, 1e3)

_SIGNAL_RATE = _Range(-10.0, 10.0)

_SIGNAL_AMPLITUDE = _Range(-100.0, 100.0)

_SIGNAL_PERIOD = _Range(0.1, 1e6)

_SIGNAL_PHASE = _Range(-2.0 * math.pi, 2.0 * math.pi)


def _terms(value: Any) -> tuple[tuple[float, float, float], ...]:
    """Sinusoid terms [[amplitude, period s, phase rad], ...] within the signal bounds."""
    terms = _triples(value, "[amplitude, period s, phase rad] (3 numbers)")
    for i, term in enumerate(terms):
        for j, rng in enumerate((_SIGNAL_AMPLITUDE, _SIGNAL_PERIOD, _SIGNAL_PHASE)):
            with _at(f"{i}.{j}"):
                _number(term[j], rng)
    return terms


def _preset(value: Any) -> str | None:
    """A paper preset S1..S6 (case-insensitive), or None / "none"."""
    if value is None or (isinstance(value, str) and value.lower() == _NO_PRESET):
        return None
    if isinstance(value, str) and value.upper() in _PRESETS:
        return value.upper()
    hint = _suggest(value, _PRESETS) if isinstance(value, str) else ""
    raise ScenarioError(f"expected one of {_listing(_PRESETS)} or {_NO_PRESET!r} (every "
                        f"variable given), got {_describe(value)}{hint}")


def _variables(value: Any) -> dict[str, SignalSpec]:
    """A table {variable name: SignalSpec or table}, in the canonical variable order."""
    if not isinstance(value, Mapping):
        raise ScenarioError(f"expected a table of cluster variables, got {_describe(value)}")
    for name in value:
        if name not in _ALL_VARIABLES:
            raise ScenarioError(f"unknown cluster variable{_suggest(name, _ALL_VARIABLES)}; "
                                f"allowed: {', '.join(_SHOWN_VARIABLES)}", str(name))
    out = {}
    for name in _ALL_VARIABLES:
        if name in value:
            with _at(name):
                out[name] = _build(SignalSpec, value[name])
    return out


#: Bounds of a start: positions within 1 km of the origin, offsets within 100 m of the
#: desired formation, headings within two turns (rad, after any degree conversion).
_START_REACH = {"initial_poses": _Range(-1e3, 1e3), "initial_offset": _Range(-100.0, 100.0)}

_START_HEADING = _Range(-4.0 * math.pi, 4.0 * math.pi)


@dataclass(frozen=True)
class RobotsSpec(_Spec):
    """``[robots]``: robot model, count and start.

    Parameters
    ----------
    model : str
        A key of :data:`clustersync.robots.ROBOT_MODELS` (``"burger"``, ``"waffle_pi"``).
    count : int
        Number of robots, 2 … 50.
    initial_poses : tuple of (float, float, float), optional
        Explicit start (x m, y m, heading rad counter-clockwise from +x), one per robot;
        |x|, |y| ≤ 1000 m, |heading| ≤ 4π.
    initial_offset : tuple of (float, float, float), optional
        Used when ``initial_poses`` is None: (dx m, dy m, dheading rad) added per robot to
        the desired formation at t = 0, |dx|, |dy| ≤ 100 m, |dheading| ≤ 4π. None means
        :data:`DEFAULT_INITIAL_OFFSET` (repeated for more than 3 robots).
    heading_degrees : bool
        If true, the headings given in ``initial_poses`` / ``initial_offset`` are in
        degrees. They are converted at construction, so the stored headings are in radians
        and the stored flag is False.

    Raises
    ------
    ScenarioError
        A field has the wrong type or range, a pose list does not have ``count`` entries,
        or both ``initial_poses`` and ``initial_offset`` are given.
    """

    model: str = _field("burger", partial(_choice, options=tuple(ROBOT_MODELS)))
    count: int = _field(3, partial(_integer, rng=_Range(MIN_ROBOTS, MAX_ROBOTS)))
    initial_poses: tuple[tuple[float, float, float], ...] | None = _field(
        None, _optional(partial(_triples, what="[x m, y m, heading] (3 numbers)")))
    initial_offset: tuple[tuple[float, float, float], ...] | None = _field(
        None, _optional(partial(_triples, what="[dx m, dy m, dheading] (3 numbers)")))
    heading_degrees: bool = _flag(False)

    def _check(self) -> None:
        if self.initial_poses is not None and self.initial_offset is not None:
            raise ScenarioError("give initial_poses or initial_offset, not both (the offset "
                                "applies to the desired formation)", "initial_offset")
        for name in ("initial_poses", "initial_offset"):
            rows = getattr(self, name)
            if rows is None:
                continue
            if len(rows) != self.count:
                what = "poses" if name == "initial_poses" else "offsets"
                raise ScenarioError(f"expected {self.count} {what} (robots.count), got "
                                    f"{len(rows)}", name)
            if self.heading_degrees:
                rows = tuple((x, y, math.radians(h)) for x, y, h in rows)
                object.__setattr__(self, name, rows)
            reach = _START_REACH[name]
            for i, (x, y, h) in enumerate(rows):
                for j, (v, rng) in enumerate(((x, reach), (y, reach), (h, _START_HEADING))):
                    if v not in rng:
                        unit = "rad" if j == 2 else "m"
                        hint = ("" if j != 2 else " (given in degrees)" if self.heading_degrees
                                else "; headings in degrees need robots.heading_degrees = true")
                        raise ScenarioError(f"expected a value {rng} {unit}, got {v:g} "
                                            f"{unit}{hint}", f"{name}.{i}.{j}")
        object.__setattr__(self, "heading_degrees", False)


@dataclass(frozen=True)
class SignalSpec(_Spec):
    """One cluster variable s(t) = offset + rate·t + Σ amplitude·sin(2πt/period + phase).

    Parameters
    ----------
    offset : float
        Value at t = 0 of the polynomial part (m for x_c, y_c, p, q, d; rad for θ_c, β_c),
        in [−1000, 1000].
    rate : float
        Constant slope (unit of the variable per s), in [−10, 10].
    terms : tuple of (float, float, float)
        Sinusoids: amplitude in the variable's unit, in [−100, 100]; period (s), in
        [0.1, 1e6]; phase (rad), in [−2π, 2π].

    Raises
    ------
    ScenarioError
        A number is not finite or outside its range.
    """

    offset: float = _num(0.0, _SIGNAL_OFFSET)
    rate: float = _num(0.0, _SIGNAL_RATE)
    terms: tuple[tuple[float, float, float], ...] = _field((), _terms)

    def signal(self) -> Signal:
        """The :class:`clustersync.trajectories.Signal` this describes.

        Returns
        -------
        Signal
            With angular frequencies ω = 2π/period (rad/s).
        """
        return Signal(self.offset, self.rate,
                      tuple((a, 2.0 * math.pi / period, ph) for a, period, ph in self.terms))


@dataclass(frozen=True)
class TrajectorySpec(_Spec):
    """``[trajectory]``: the desired cluster trajectory, a paper preset and/or variables.

    Parameters
    ----------
    preset : str or None
        ``"S1"`` … ``"S6"`` (spec §3.5, :func:`clustersync.trajectories.paper_trajectory`;
        case-insensitive, stored upper-case), or None (written ``"none"`` in TOML) when
        ``variables`` defines every variable. The presets are triangles: with 2 robots their
        x_c, y_c, θ_c are kept and p, q, β_c are replaced by d = :data:`PAIR_HALF_DISTANCE`.
    variables : dict of str to SignalSpec
        Per-variable replacements of the preset's signals (a whole signal, not an addition),
        or the full definition when ``preset`` is None. Keys: x_c, y_c, theta_c, p, q,
        beta_c (3 robots) or x_c, y_c, theta_c, d (2 robots); θ_c is clockwise from +y
        (spec §2.3). Tables are converted to :class:`SignalSpec`.

    Raises
    ------
    ScenarioError
        Bad preset name or unknown variable. Whether the variables fit the robot count and
        give a valid formation is checked by :meth:`build`.
    """

    preset: str | None = _field("S1", _preset, null=_NO_PRESET)
    variables: dict[str, SignalSpec] = field(default_factory=dict,
                                             metadata={"check": _variables})

    def __hash__(self) -> int:
        return hash((self.preset, tuple(self.variables.items())))

    def build(self, n: int, definition: str | None = None) -> ClusterTrajectory:
        """Build the desired trajectory for ``n`` robots.

        Parameters
        ----------
        n : int
            Robot count.
        definition : {"triangle", "pair", "frame"}, optional
            Cluster definition whose shape variables ``variables`` may name; default
            triangle (3 robots), pair (2), frame (more). For more than 3 robots without
            shape variables the shape is a placeholder that ``[formation]`` replaces.

        Returns
        -------
        ClusterTrajectory

        Raises
        ------
        ScenarioError
            A variable does not belong to an n-robot formation, a variable is missing
            without a preset, or the formation is invalid (e.g. p can reach 0); the message
            names ``trajectory.variables.<name>``.
        """
        with _at("trajectory"):
            if not MIN_ROBOTS <= n <= MAX_ROBOTS:
                raise ScenarioError(f"robot count must be in [{MIN_ROBOTS}, {MAX_ROBOTS}], "
                                    f"got {n!r}")
            dfn = definition or ("triangle" if n == 3 else "pair" if n == 2 else "frame")
            names = _position_variables(n, dfn)
            shape_given = [v for v in names[3:] if v in self.variables]
            for name in self.variables:
                if name not in names:
                    raise ScenarioError(f"not a variable of a {n}-robot formation under the "
                                        f"{dfn!r} definition; allowed: "
                                        f"{', '.join(names[:12])}"
                                        f"{', …' if len(names) > 12 else ''}",
                                        f"variables.{name}")
            if self.preset is None:
                need = names if shape_given or n <= 3 else names[:3]
                missing = [v for v in need if v not in self.variables]
                if missing:
                    raise ScenarioError(f"preset = {_NO_PRESET!r} needs every variable of a "
                                        f"{n}-robot formation ({', '.join(need[:12])}); "
                                        f"missing: {', '.join(missing[:12])}", "variables")
                signals: dict[str, Signal] = {}
            else:
                base = paper_trajectory(self.preset)
                signals = {v: getattr(base, v) for v in ("x_c", "y_c", "theta_c")}
                if dfn == "triangle":
                    signals.update(p=base.p, q=base.q, beta_c=base.beta_c)
                elif dfn == "pair":
                    signals["d"] = Signal(PAIR_HALF_DISTANCE)
            signals.update({name: spec.signal() for name, spec in self.variables.items()})
            with _translated("variables"):
                if dfn == "frame":
                    shape = _frame_shape(n, signals, names)
                    return ClusterTrajectory(signals["x_c"], signals["y_c"], signals["theta_c"],
                                             shape=shape)
                return ClusterTrajectory(**signals)


def _frame_shape(n: int, signals: dict[str, Signal], names: tuple[str, ...]
                 ) -> tuple[Signal, ...]:
    """The frame shape signals: as given, or (no shape variable given) a placeholder regular
    polygon of side 0.5 m that [formation] replaces."""
    if any(v in signals for v in names[3:]):
        missing = [v for v in names[3:] if v not in signals]
        if missing:
            raise ScenarioError(f"give every frame shape variable or none; missing: "
                                f"{', '.join(missing[:12])}", missing[0])
        return tuple(signals[v] for v in names[3:])
    from ..formations import formation_shape, preset_positions

    _, s = formation_shape(preset_positions("polygon", n), "frame")
    return tuple(Signal(float(v)) for v in s)


_GAIN = _Range(0.0, K_MAX, lo_open=True)

_CLUSTER_GAIN = _Range(0.0, CLUSTER_GAIN_MAX, lo_open=True)

_SYNC_ENTRY = _Range(-SYNC_ENTRY_MAX, SYNC_ENTRY_MAX)

#: Control rate (Hz): a TurtleBot3's motor loop runs at 30 Hz; below 1 Hz a robot at top
#: speed moves 0.2 m blind between commands, above 1 kHz no DDS link keeps up.
_RATE = _Range(1.0, 1000.0)

#: Fewest control steps a run may have: below this, IAE and settling times mean nothing.
MIN_STEPS = 10


@dataclass(frozen=True)
class ControllerSpec(_Spec):
    """``[controller]``: controller mode, gains (spec §3.4) and implementation settings.

    Parameters
    ----------
    mode : str
        Joining mode (spec §2.10): ``"A"`` (cascade), ``"B"``, ``"C"`` or ``"classic"``.
    k : float
        Inner-loop gain (1/s), in (0, 1000].
    mu, mu_bar, beta_g, beta_bar : float
        Entries μ, μ̄, β, β̄ of the synchronization matrix S_G (32), dimensionless, either
        sign, in [−100, 100] (the gain certificate judges them; it is not run here). For
        n robots see ``coupling``.
    k_q : float or tuple of float
        Heading gains k_qi (1/s), in (0, 1000]: one for all robots, or one per robot.
    K : float or tuple of float
        Cluster gain diagonal (1/s), in (0, 100]: one value, or 2n values in the order of
        the position cluster variables, e.g. (x_c, y_c, θ_c, p, q, β_c) for the triangle.
    rate_hz : float
        Control rate (Hz), in [1, 1000]; a run needs at least 10 control steps.
    saturation : str
        ``"curvature"`` (scale v and ω together), ``"clip"`` or ``"none"``.
    ref_speed_fraction : float
        Reference speed clamp as a fraction of v_max, in (0, 1].
    omega_filter_tau : float
        Time constant (s) of the ω_id derivative filter, in [0, 10]; 0 disables it.
    v_min : float
        Reference speed (m/s) below which the tangent heading is held, in (0, 0.1].
    reference_leash : float
        Anti-windup of modes A and C (m), in [0, 10]; 0 disables it: the integrated
        references stay within this distance of the measured robots.
    signed_beta : bool
        Signed shape angle (default). False is the paper's unsigned β, which refuses
        clockwise starts and clockwise desired formations.
    L : float
        The paper's scaling factor in ω̄ = Lkβ/(2n), in (1, 3], for the gain certificate.
    coupling : CouplingSpec
        ``[controller.coupling]``: how S_G is built for n robots (paper pattern, a coupling
        graph or a full matrix; :class:`~clustersync.scenario.formation.CouplingSpec`).

    Raises
    ------
    ScenarioError
        A field has the wrong type or range (vector lengths are checked against the robot
        count by :class:`Scenario`).
    """

    mode: str = _field(_D["mode"], partial(_choice, options=tuple(MODES)))
    k: float = _num(_D["k"], _GAIN)
    mu: float = _num(_D["mu"], _SYNC_ENTRY)
    mu_bar: float = _num(_D["mu_bar"], _SYNC_ENTRY)
    beta_g: float = _num(_D["beta_g"], _SYNC_ENTRY)
    beta_bar: float = _num(_D["beta_bar"], _SYNC_ENTRY)
    k_q: float | tuple[float, ...] = _field(_D["k_q"], partial(_number_or_numbers, rng=_GAIN))
    K: float | tuple[float, ...] = _field(_D["K"], partial(_number_or_numbers, rng=_CLUSTER_GAIN))
    rate_hz: float = _num(_D["rate_hz"], _RATE)
    saturation: str = _field(_D["saturation"], partial(_choice, options=tuple(SATURATION_MODES)))
    ref_speed_fraction: float = _num(_D["ref_speed_fraction"], _Range(0.0, 1.0, lo_open=True))
    omega_filter_tau: float = _num(_D["omega_filter_tau"], _Range(0.0, 10.0))
    v_min: float = _num(_D["v_min"], _Range(0.0, 0.1, lo_open=True))
    reference_leash: float = _num(_D["reference_leash"], _Range(0.0, 10.0))
    signed_beta: bool = _flag(_D["signed_beta"])
    L: float = _num(_D["L"], _Range(1.0, 3.0, lo_open=True))
    coupling: CouplingSpec = field(default_factory=CouplingSpec,
                                   metadata=_table(CouplingSpec))

    @property
    def dt(self) -> float:
        """Control period 1/rate_hz (s)."""
        return 1.0 / self.rate_hz

    def gains(self, n: int) -> Gains:
        """The controller gains for ``n`` robots (:meth:`Scenario.gains` passes the count).

        Parameters
        ----------
        n : int
            Robot count (S_G of a ``graph``, ``matrix`` or scaled ``auto`` coupling depends
            on it).

        Returns
        -------
        Gains
            k, μ, μ̄, β, β̄, k_q and K as given, and the explicit S_G when the coupling is
            not the paper pattern as is.
        """
        with _at("controller"):
            S = self.coupling.sync_matrix(n, self.mu, self.mu_bar, self.beta_g, self.beta_bar)
        with _translated("controller"):
            return Gains(k=self.k, mu=self.mu, mu_bar=self.mu_bar, beta_g=self.beta_g,
                         beta_bar=self.beta_bar, k_q=self.k_q, K=self.K, S_G=S)

    def config(self, n: int, robot: RobotParams,
               definition: str | None = None) -> ControllerConfig:
        """The controller configuration for ``n`` robots of model ``robot``.

        Parameters
        ----------
        n : int
            Robot count.
        robot : RobotParams
            Robot model (limits for saturation and the reference clamp).
        definition : {"triangle", "pair", "frame"}, optional
            Cluster definition of the desired trajectory (default as
            :func:`clustersync.kinematics.default_definition`).

        Returns
        -------
        ControllerConfig
            With dt = 1/rate_hz (s).

        Raises
        ------
        ScenarioError
            ``k_q`` or ``K`` does not fit ``n`` (named ``controller.k_q`` / ``controller.K``).
        """
        gains = self.gains(n)
        with _translated("controller"):
            return ControllerConfig(mode=self.mode, gains=gains, n=n, robot=robot, dt=self.dt,
                                    ref_speed_fraction=self.ref_speed_fraction,
                                    v_min=self.v_min, omega_filter_tau=self.omega_filter_tau,
                                    saturation=self.saturation,
                                    reference_leash=self.reference_leash,
                                    definition=definition)


@dataclass(frozen=True)
class SensingSpec(_Spec):
    """``[sensing]``: motion-capture imperfections.

    Parameters
    ----------
    position_noise : float
        Standard deviation (m) of Gaussian noise on x and y, in [0, 1).
    heading_noise : float
        Standard deviation (rad) of Gaussian noise on the heading, in [0, π).
    latency : float
        Measurement delay (s), in [0, 5).
    capture_rate_hz : float or None
        Motion-capture rate (Hz), in [1, 10000]; None means the control rate.
    dropout : float
        Probability that a capture sample of a robot is lost, in [0, 1).

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    position_noise: float = _num(0.0, _Range(0.0, 1.0, hi_open=True))
    heading_noise: float = _num(0.0, _Range(0.0, math.pi, hi_open=True))
    latency: float = _num(0.0, _Range(0.0, 5.0, hi_open=True))
    capture_rate_hz: float | None = _field(
        None, _optional(partial(_number, rng=_Range(1.0, 1e4))))
    dropout: float = _num(0.0, _Range(0.0, 1.0, hi_open=True))


@dataclass(frozen=True)
class ActuationSpec(_Spec):
    """``[actuation]``: the plant's actuation.

    Parameters
    ----------
    limits : bool
        Apply the robot's wheel, v and ω limits in the plant.
    motor_lag : float
        Time constant (s) of a first-order lag on the wheel speeds, in [0, 5); 0 = none.
    command_delay : float
        Delay (s) between a command and its effect, in [0, 5), a multiple of the control
        period 1/controller.rate_hz (checked by :class:`Scenario`).

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    limits: bool = _flag(True)
    motor_lag: float = _num(0.0, _Range(0.0, 5.0, hi_open=True))
    command_delay: float = _num(0.0, _Range(0.0, 5.0, hi_open=True))


@dataclass(frozen=True)
class OutputsSpec(_Spec):
    """``[outputs]``: what a run writes.

    Parameters
    ----------
    figures : bool
        Write figures.
    formats : tuple of str
        Figure formats, a subset of ``"png"``, ``"svg"``, ``"pdf"``.
    timeseries : bool
        Write the logged time series.
    video : bool
        Write an animation.

    Raises
    ------
    ScenarioError
        A field has the wrong type or an unknown format.
    """

    figures: bool = _flag(True)
    formats: tuple[str, ...] = _field(("png", "svg"), _formats)
    timeseries: bool = _flag(True)
    video: bool = _flag(False)


def _length(value: float | tuple[float, ...], size: int, what: str) -> None:
    if isinstance(value, tuple) and len(value) != size:
        raise ScenarioError(f"expected a number or {size} values ({what}), got {len(value)} "
                            "values")


@dataclass(frozen=True)
class Scenario(_Spec):
    """A complete, validated experiment description.

    Construct with :func:`scenario_from_dict`, :func:`load_scenario` or directly (sections
    may be given as spec instances or as tables). Construction checks every field, then the
    cross-field rules: gain vector lengths against the robot count, the desired trajectory
    (:meth:`TrajectorySpec.build`), disturbance robots and times, a non-singular start
    (clockwise starts refused with ``controller.signed_beta = false``), no robot body
    touching an obstacle at t = 0 (of radius :attr:`robot_radius`) and, with the safety
    filter on, γ·dt <= 1 and no two bodies overlapping at the start.

    Parameters
    ----------
    name : str
        Short name (letters, digits, ``_ . -``); names output folders.
    description : str
        One-line description.
    duration : float
        Simulated time (s), in (0, 1e5], and at least 10 control periods.
    seed : int
        Random seed, in [0, 2**63 − 1], for noise and dropout.
    robots : RobotsSpec
        Robot model, count and start.
    trajectory : TrajectorySpec
        Desired cluster trajectory (centroid path, cluster angle and, for 2–3 robots, shape).
    formation : FormationSpec
        Desired formation of the robots, its cluster definition and its morphs
        (:class:`~clustersync.scenario.formation.FormationSpec`).
    controller : ControllerSpec
        Controller mode, gains and settings.
    sensing : SensingSpec
        Measurement noise, latency, capture rate and dropout.
    actuation : ActuationSpec
        Plant limits, motor lag and command delay.
    disturbances : tuple of KickSpec, BlockSpec, SlipSpec or VelocitySpec
        Disturbances, in any order.
    outputs : OutputsSpec
        What a run writes.
    plant : str
        ``"kinematic"`` (exact unicycles, default) or ``"mujoco"`` (physics, see
        ``[physics]``).
    physics : PhysicsSpec
        MuJoCo plant settings.
    ros : RosSpec
        DDS bridge settings (namespaces, topics, safety limits).
    obstacles : tuple of CircleObstacle or WallObstacle
        ``[[obstacles]]``: at most 200 circles and walls; none may touch a robot's body at
        the start (:meth:`obstacle_table` lowers them).
    safety : SafetySpec
        ``[safety]``: the safety filter and the cluster-level policy
        (:class:`~clustersync.scenario.safety.SafetySpec`).

    Raises
    ------
    ScenarioError
        Any field or rule fails; the message names the dotted field path.
    """

    name: str = _field("paper", _name)
    description: str = _field("", _string)
    duration: float = _num(150.0, _Range(0.0, 1e5, lo_open=True))
    seed: int = _field(0, partial(_integer, rng=_Range(0, 2.0**63, hi_open=True)))
    robots: RobotsSpec = field(default_factory=RobotsSpec, metadata=_table(RobotsSpec))
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec,
                                       metadata=_table(TrajectorySpec))
    formation: FormationSpec = field(default_factory=FormationSpec,
                                     metadata=_table(FormationSpec))
    controller: ControllerSpec = field(default_factory=ControllerSpec,
                                       metadata=_table(ControllerSpec))
    sensing: SensingSpec = field(default_factory=SensingSpec, metadata=_table(SensingSpec))
    actuation: ActuationSpec = field(default_factory=ActuationSpec, metadata=_table(ActuationSpec))
    disturbances: tuple[Disturbance, ...] = _field((), _disturbances)
    outputs: OutputsSpec = field(default_factory=OutputsSpec, metadata=_table(OutputsSpec))
    plant: str = _field("kinematic", partial(_choice, options=("kinematic", "mujoco")))
    physics: PhysicsSpec = field(default_factory=PhysicsSpec, metadata=_table(PhysicsSpec))
    ros: RosSpec = field(default_factory=RosSpec, metadata=_table(RosSpec))
    obstacles: tuple[Obstacle, ...] = _field((), _obstacles)
    safety: SafetySpec = field(default_factory=SafetySpec, metadata=_table(SafetySpec))

    def _check(self) -> None:
        n, c = self.robots.count, self.controller
        steps = self.duration * c.rate_hz
        if steps < MIN_STEPS * (1.0 - 1e-9):
            raise ScenarioError(f"expected at least {MIN_STEPS} control periods "
                                f"({MIN_STEPS / c.rate_hz:g} s at controller.rate_hz = "
                                f"{c.rate_hz:g} Hz), got {self.duration:g} s = {steps:.3g} "
                                "periods", "duration")
        with _at("safety"):
            self.safety.check_against(c.rate_hz)
        if self.ros.namespaces is not None and len(self.ros.namespaces) != n:
            raise ScenarioError(f"expected {n} namespaces (robots.count), got "
                                f"{len(self.ros.namespaces)}", "ros.namespaces")
        with _at("controller.k_q"):
            _length(c.k_q, n, f"one per robot, robots.count = {n}")
        dfn = self.formation.resolved_definition(n)
        if dfn in ("triangle", "pair") and n != (3 if dfn == "triangle" else 2):
            raise ScenarioError(f"{dfn!r} needs {3 if dfn == 'triangle' else 2} robots, "
                                f"robots.count = {n}; use 'frame' or 'auto'",
                                "formation.definition")
        with _at("controller.K"):
            names = _position_variables(n, dfn)
            _length(c.K, n_position_vars(n),
                    f"one per cluster variable {', '.join(names[:8])}"
                    f"{', …' if len(names) > 8 else ''}")
        c.gains(n)  # a coupling that does not fit n fails here, named
        delay = self.actuation.command_delay * c.rate_hz
        if abs(delay - round(delay)) > 1e-6:
            raise ScenarioError(f"expected a multiple of the control period {c.dt:g} s "
                                f"(controller.rate_hz = {c.rate_hz:g} Hz), got "
                                f"{self.actuation.command_delay:g} s; commands take effect at "
                                "control instants", "actuation.command_delay")
        for i, step in enumerate(self.formation.morph):
            if step.at >= self.duration:
                raise ScenarioError(f"expected a time in [0, {self.duration:g}) s (duration), "
                                    f"got {step.at:g} s: the morph would start after the run "
                                    "ends", f"formation.morph.{i}.at")
        traj = self.trajectory_object()
        for i, dist in enumerate(self.disturbances):
            with _at(f"disturbances.{i}"):
                dist.check_against(n, self.duration)
        if not c.signed_beta and traj.beta_c is not None and traj.beta_c.bounds()[1] < 0:
            raise ScenarioError("false (the paper's unsigned β) refuses a clockwise desired "
                                "formation (trajectory beta_c < 0); use signed_beta = true",
                                "controller.signed_beta")
        start = "robots.initial_poses" if self.robots.initial_poses else "robots.initial_offset"
        poses = self._start(traj)
        try:
            cluster_forward(poses, signed_beta=c.signed_beta, definition=traj.definition)
        except ChiralityError:
            raise ScenarioError("false (the paper's unsigned β) refuses a clockwise start "
                                "(robots in clockwise order 1→2→3 at t = 0); use signed_beta "
                                "= true or renumber the robots",
                                "controller.signed_beta") from None
        except SingularFormationError as exc:
            detail = str(exc).partition(": ")[2].replace(" at batch index ()", "")
            raise ScenarioError(f"the start is singular: {detail}", start) from None
        self._check_start_spacing(poses, start)
        self._check_start_clearance(poses, start)

    def robot(self) -> RobotParams:
        """The robot model.

        Returns
        -------
        RobotParams
            ``ROBOT_MODELS[robots.model]``.
        """
        return ROBOT_MODELS[self.robots.model]

    def trajectory_object(self) -> ClusterTrajectory:
        """The desired cluster trajectory for ``robots.count`` robots, in the formation's
        cluster definition (``[trajectory]`` gives the path, ``[formation]`` the shape).

        Returns
        -------
        ClusterTrajectory
        """
        cached = self.__dict__.get("_trajectory")  # built once: validation, lowering, start
        if cached is not None:
            return cached
        n = self.robots.count
        dfn = self.formation.resolved_definition(n)
        shape_given = any(v in self.trajectory.variables for v in shape_names(n, dfn)) and (
            n > 3 or dfn == "frame")
        base = self.trajectory.build(n, dfn if shape_given else None)
        traj = self.formation.build(base, n, shape_given, allow_close=self.safety.enabled)
        plan = self._plan(traj)
        if plan is not None:
            traj = plan.trajectory
        object.__setattr__(self, "_plan_cache", plan)
        object.__setattr__(self, "_trajectory", traj)  # frozen, so the cache never goes stale
        return traj

    def _plan(self, traj):
        return cluster_plan(self.safety, self.obstacles, traj, self.robot_radius,
                            self.duration)

    def clearance_plan(self) -> ClearancePlan | None:
        """The cluster-level policy's plan (κ(t), ψ(t), the events), when
        ``[safety.cluster]`` is on and there are obstacles; else None.

        Returns
        -------
        clustersync.avoidance.ClearancePlan or None
        """
        self.trajectory_object()
        return self.__dict__.get("_plan_cache")

    @property
    def robot_radius(self) -> float:
        """Body radius r (m) of the robots: ``safety.robot_radius``, else the robot model's
        (:meth:`SafetySpec.radius_for`)."""
        return self.safety.radius_for(self.robot())

    def obstacle_table(self) -> np.ndarray:
        """The obstacles as the rows of the obstacle table (:mod:`clustersync.obstacles`).

        Returns
        -------
        ndarray, shape (R, OB_COLS)
            The rows of ``obstacles[0]``, then ``obstacles[1]`` …, each with ``OB_ID`` = its
            index in ``obstacles``: one row per static or moving circle and per wall, K + 1
            rows per path of K waypoints. R = 0 without obstacles. A new array every call.
        """
        return obstacle_table(self.obstacles)

    def gains(self) -> Gains:
        """The controller gains for ``robots.count`` robots (S_G as the coupling builds it).

        Returns
        -------
        Gains
        """
        return self.controller.gains(self.robots.count)

    @property
    def definition(self) -> str:
        """The cluster definition: ``"triangle"``, ``"pair"`` or ``"frame"``."""
        return self.formation.resolved_definition(self.robots.count)

    def controller_config(self) -> ControllerConfig:
        """The controller configuration for this scenario's robots.

        Returns
        -------
        ControllerConfig
            :meth:`ControllerSpec.config` with ``robots.count`` and :meth:`robot`.
        """
        return self.controller.config(self.robots.count, self.robot(), self.definition)

    def initial_poses(self) -> np.ndarray:
        """Robot poses at t = 0.

        Returns
        -------
        ndarray, shape (count, 3)
            (x m, y m, heading rad counter-clockwise from +x) per robot:
            ``robots.initial_poses`` as given, else the desired formation at t = 0 (exact
            IK; heading = the desired tangent heading q_id(0)) plus ``robots.initial_offset``
            (default :data:`DEFAULT_INITIAL_OFFSET`), headings wrapped to (−π, π].
        """
        return self._start(self.trajectory_object())

    def _start(self, traj: ClusterTrajectory) -> np.ndarray:
        rob = self.robots
        if rob.initial_poses is not None:
            return np.array(rob.initial_poses, dtype=np.float64)
        ref = robot_references(traj, 0.0)
        poses = np.column_stack([ref.positions, ref.heading])
        if rob.initial_offset is not None:
            poses += np.array(rob.initial_offset)
        else:  # the default offsets, shrunk if a tight formation would start too close
            offset = np.array(default_offsets(rob.count))
            for scale in (1.0, 0.5, 0.25, 0.0):
                trial = poses[:, :2] + scale * offset[:, :2]
                if float(pair_distances(trial)[0]) >= MIN_DISTANCE or scale == 0.0:
                    break
            poses[:, :2] = trial
            poses[:, 2] += offset[:, 2]
        poses[:, 2] = wrap_angle(poses[:, 2])
        return poses

    def _check_start_clearance(self, start: np.ndarray, where: str) -> None:
        """Refuse a start whose robot bodies touch an obstacle at t = 0 (or, with the
        safety filter on, each other)."""
        radius = self.robot_radius
        if self.safety.enabled:
            dist, pair = pair_distances(start)
            if float(dist) <= 2.0 * radius:
                i, j = (int(v) + 1 for v in pair)
                raise ScenarioError(f"robots {i} and {j} start {float(dist):.3g} m apart: "
                                    f"their bodies (radius {radius:g} m, safety.robot_radius "
                                    "or the robot model's) overlap", where)
        check_start_obstacles(self.obstacles, start, radius,
                              "robots.initial_poses.{i}" if where == "robots.initial_poses"
                              else "desired formation + offset")

    def _check_start_spacing(self, start: np.ndarray, where: str) -> None:
        """Refuse a start with two robots closer than the operational minimum (0.3 m)."""
        dist, pair = pair_distances(start)
        if float(dist) < MIN_DISTANCE:
            i, j = (int(v) + 1 for v in pair)
            raise ScenarioError(f"robots {i} and {j} start {float(dist):.3g} m apart, closer "
                                f"than the operational minimum {MIN_DISTANCE:g} m (bodies "
                                "0.21 m wide; the bridge refuses such a start)", where)
