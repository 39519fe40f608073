"""Scenario files: an experiment described in TOML, validated into frozen dataclasses.

A scenario says which robots start where, which desired cluster trajectory they fly, which
controller and gains drive them, how sensing and actuation are degraded, which disturbances
hit them and what is written out. It is a TOML file (a user edits it instead of code) or a
plain dict; :func:`scenario_from_dict` turns either into a :class:`Scenario`, checking every
field. Units are SI and radians throughout (headings may be given in degrees on request,
``robots.heading_degrees = true``; they are converted at load and stored in radians).

Layout of a file (every key optional; unknown keys are rejected at every level)::

    name = "paper"          description = "..."     duration = 150.0    seed = 0
    [robots]                model, count, initial_poses | initial_offset, heading_degrees
    [trajectory]            preset = "S1" .. "S6" | "none"
    [trajectory.variables.p] offset, rate, terms = [[amplitude, period, phase], ...]
    [controller]            mode, k, mu, mu_bar, beta_g, beta_bar, k_q, K, rate_hz, ...
    [sensing]               position_noise, heading_noise, latency, capture_rate_hz, dropout
    [actuation]             limits, motor_lag, command_delay
    [[disturbances]]        type = "kick" | "block" | "slip" | "velocity", robot (1-based), ...
    [outputs]               figures, formats, timeseries, video
    [safety]                enabled, lookahead, margin, gamma, stall_time, robot_radius
    [safety.cluster]        enabled, kappa_min, horizon, rotate
    [[obstacles]]           type = "circle" (center, radius, velocity | path) | "wall"
                            (point, normal)

The shipped scenarios live in ``clustersync/scenarios/*.toml`` (:func:`list_scenarios`);
``paper.toml`` equals :func:`default_scenario`. Copy one as a template.

Layer: scenario, above the core math. The package holds the schema kit (``_schema``), the
section specs and :class:`Scenario` (``specs``), the safety settings, obstacles and the
cluster policy's plan (``safety``), the ``[ros]`` and ``[physics]`` plant settings
(``plants``), file I/O and the shipped scenarios (``files``) and the override language
(``overrides``). It may import the core math modules (angles, robots, kinematics, gains,
trajectories, controllers, obstacles, avoidance, errors), never the engine,
the drivers, the outputs, the hardware or the CLI.

Errors are :class:`ScenarioError`: one line naming the field by its dotted path, the value
and the allowed range, e.g. ``controller.k: expected a number > 0, got -1.0 (in s1.toml)``.

Examples
--------
>>> from clustersync.scenario import load_scenario, with_overrides
>>> s = load_scenario("s3")
>>> s.trajectory.preset, s.robots.count, s.duration
('S3', 3, 150.0)
>>> with_overrides(s, {"controller.mu_bar": 0.0}).controller.mu_bar
0.0
"""

from __future__ import annotations

from ._schema import (
    ScenarioError,
)
from .disturbances import BlockSpec, KickSpec, SlipSpec, VelocitySpec
from .files import (
    default_scenario,
    dump_scenario,
    list_scenarios,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from .formation import CouplingSpec, FormationSpec, MorphSpec, ShapeSpec
from .overrides import (
    parse_override,
    with_duration,
    with_overrides,
)
from .safety import (
    MAX_OBSTACLES,
    OBSTACLE_SPEED_MAX,
    CircleObstacle,
    ClusterPolicySpec,
    SafetySpec,
    WallObstacle,
)
from .specs import (
    DEFAULT_INITIAL_OFFSET,
    MIN_STEPS,
    PAIR_HALF_DISTANCE,
    ActuationSpec,
    ControllerSpec,
    OutputsSpec,
    PhysicsSpec,
    RobotsSpec,
    RosSpec,
    Scenario,
    SensingSpec,
    SignalSpec,
    TrajectorySpec,
)

__all__ = [
    "DEFAULT_INITIAL_OFFSET",
    "MAX_OBSTACLES",
    "MIN_STEPS",
    "OBSTACLE_SPEED_MAX",
    "PAIR_HALF_DISTANCE",
    "ActuationSpec",
    "BlockSpec",
    "CircleObstacle",
    "ClusterPolicySpec",
    "ControllerSpec",
    "CouplingSpec",
    "FormationSpec",
    "KickSpec",
    "MorphSpec",
    "OutputsSpec",
    "PhysicsSpec",
    "RobotsSpec",
    "RosSpec",
    "SafetySpec",
    "Scenario",
    "ScenarioError",
    "SensingSpec",
    "ShapeSpec",
    "SignalSpec",
    "SlipSpec",
    "TrajectorySpec",
    "VelocitySpec",
    "WallObstacle",
    "default_scenario",
    "dump_scenario",
    "list_scenarios",
    "load_scenario",
    "parse_override",
    "scenario_from_dict",
    "scenario_to_dict",
    "with_duration",
    "with_overrides",
]
