"""clustersync — synchronized cluster-space formation control of differential-drive robots.

Implements Arteaga-Escamilla, Castro-Linares & Álvarez-Gallegos, "Synchronization Approach
to Formation Control of Mobile Robots from the Cluster Space Perspective", J Intell Robot
Syst 103, 56 (2021), to the project's specification (``spec/controller.md``).

Conventions (used by every function in the package)
----------------------------------------------------
Arrays
    Robots on axis -2, coordinates on axis -1; any leading axes are a batch. Poses are
    ``(..., n, 3)`` = batch × robot × (x, y, q); cluster vectors are ``(..., 3n)``; robot
    positions and velocities are ``(..., n, 2)``. n is 3 (triangle) or 2 (pair).
Units
    SI and radians everywhere. Degrees only at the user-facing edges, on request.
Angles
    Every angle difference is wrapped to (-pi, pi] (:func:`clustersync.angles.wrap_angle`).
    Robot headings q_i follow REP-103: counter-clockwise from +x.
Cluster angle θ_c
    The spec's convention (§2.3): θ_c = atan2(x1 − x_c, y1 − y_c), measured from +y
    towards +x (clockwise); θ_c = 0 when robot 1 is due north of the centroid.
Shape angle β_c
    Signed by default (positive for counter-clockwise robot order 1→2→3). The paper's
    S_G gains β, β̄ are called ``beta_g``, ``beta_bar`` to avoid the clash.
Errors
    desired − actual (e_c = c_d − c, e_i = r_id − r_i, e_qi = wrap(q_id − q_i)).

Bad input raises a :class:`clustersync.errors.ClusterSyncError` (a ``ValueError``) whose
message names the argument, the expected shape or range, and the value received.

Layers (imports point down only; ``lint-imports`` checks the contract in pyproject.toml)
-------------------------------------------------------------------------------------
cli → outputs (io, plotting, robotstyle, render, report, gainmap, sweep) and hardware, as
siblings → drivers (sim, physics, monodromy) → batch and results → engine → scenario →
core math (floquet → ltv → period; stability, metrics, controllers, formations,
trajectories; conditioning; kinematics, frame, robots, gains; angles; _jit, errors). This
top-level module re-exports the public API of all of them and is imported by none.
"""

from __future__ import annotations

from typing import Any

from ._version import __version__ as __version__
from .angles import angle_difference, wrap_angle
from .conditioning import (
    ConditioningReport,
    OperationalLimits,
    check_operational_limits,
    formation_conditioning,
)
from .controllers import (
    ControllerConfig,
    ControllerState,
    Diagnostics,
    StepResult,
    controller_init,
    controller_step,
)
from .defaults import DEFAULTS
from .errors import (
    ChiralityError,
    ClusterSyncError,
    RangeError,
    ShapeError,
    SingularFormationError,
)
from .gains import Gains
from .io import write_run
from .kinematics import (
    cluster_error,
    cluster_forward,
    cluster_inverse,
    cluster_jacobian,
    cluster_jacobian_inverse,
    robot_positions_jet,
)
from .metrics import Metrics, MetricsTable
from .results import SimulationResult
from .robots import (
    BURGER,
    WAFFLE_PI,
    RobotParams,
    body_velocity,
    robot_params,
    saturate,
    unicycle_step,
    wheel_speeds,
)
from .scenario import (
    Scenario,
    ScenarioError,
    default_scenario,
    list_scenarios,
    load_scenario,
    with_overrides,
)
from .sim import simulate
from .stability import GainCertificate, admissible_beta_bar, certify_gains
from .sweep import SweepResult, SweepSpec, load_sweep, run_sweep
from .trajectories import (
    ClusterTrajectory,
    FeasibilityReport,
    RobotReferences,
    Signal,
    check_feasibility,
    circle,
    lemniscate,
    paper_trajectory,
    robot_references,
    rotating_formation,
    straight_line,
    time_varying_shape,
)

# clustersync.hardware (the bag reader, the bridge) costs ~0.4 s to import: loaded on use.
_LAZY = {"read_bag": "clustersync.hardware.bag"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'clustersync' has no attribute {name!r}")


__all__ = [
    "BURGER",
    "DEFAULTS",
    "WAFFLE_PI",
    "ChiralityError",
    "ClusterSyncError",
    "ClusterTrajectory",
    "ConditioningReport",
    "ControllerConfig",
    "ControllerState",
    "Diagnostics",
    "FeasibilityReport",
    "GainCertificate",
    "Gains",
    "Metrics",
    "MetricsTable",
    "OperationalLimits",
    "RangeError",
    "RobotParams",
    "RobotReferences",
    "Scenario",
    "ScenarioError",
    "ShapeError",
    "Signal",
    "SimulationResult",
    "SingularFormationError",
    "StepResult",
    "SweepResult",
    "SweepSpec",
    "admissible_beta_bar",
    "angle_difference",
    "body_velocity",
    "certify_gains",
    "check_feasibility",
    "check_operational_limits",
    "circle",
    "cluster_error",
    "cluster_forward",
    "cluster_inverse",
    "cluster_jacobian",
    "cluster_jacobian_inverse",
    "controller_init",
    "controller_step",
    "default_scenario",
    "formation_conditioning",
    "lemniscate",
    "list_scenarios",
    "load_scenario",
    "load_sweep",
    "paper_trajectory",
    "read_bag",
    "robot_params",
    "robot_positions_jet",
    "robot_references",
    "rotating_formation",
    "run_sweep",
    "saturate",
    "simulate",
    "straight_line",
    "time_varying_shape",
    "unicycle_step",
    "wheel_speeds",
    "with_overrides",
    "wrap_angle",
    "write_run",
]
