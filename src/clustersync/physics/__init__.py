"""The MuJoCo plant: TurtleBot3 rigid-body models under the same controller and sensing.

A scenario with ``plant = "mujoco"`` runs here instead of on exact unicycles
(:data:`clustersync.sim.PLANTS` names this driver). Everything but the plant is the engine's
stage kernels: kicks (:func:`clustersync.disturbances.kick_due`), motion capture, the control
step, saturation and accounting (:func:`clustersync.engine.sense_and_control`), the command
delay, wheel targets, motor lag and blocks/slips/drifts
(:func:`~clustersync.engine.delayed_command`, :func:`~clustersync.engine.wheel_targets`,
:func:`~clustersync.engine.motor_lag_decay`, :func:`~clustersync.disturbances.disturbance_effects`),
so a physics run is a :class:`~clustersync.results.SimulationResult` like a kinematic one and
writes the same result directory.

The model (:func:`build_mjcf`), one world for all robots of a run
    Per robot a free-floating chassis (a box of the robot's ``size``, with its mass minus
    the wheels' at 25 % of the length behind the axle and 40 % of the height), two driven
    wheels on hinges ``wheel_separation`` apart with sphere collision geometry of radius
    ``wheel_radius`` (cylinders scrub when turning), and a frictionless ball caster of
    radius r_w/4 at 60 % of the robot's length behind the axle (where the ROBOTIS models
    put it, within 1 cm). Each wheel has a velocity actuator (gain ``physics.actuator_kv``,
    torque within ±``physics.torque_limit``, target within ± the wheel speed limit
    ``v_max / wheel_radius`` when ``actuation.limits``). Elliptic friction cones with
    ``physics.impratio``, the implicit-in-velocity integrator, step ``physics.timestep``.
    Every robot–robot pair collides (chassis boxes with each other and with the other
    robots' wheels and casters; wheels and casters with each other), for any number of
    robots in the world, and the chassis with the floor. Each wheel joint carries the
    gear motor's reflected rotor inertia ``physics.wheel_armature``: without it a 30 g
    sphere wheel under a kv = 3 servo stick-slips on the floor (wheel speeds spiking to
    40 rad/s against a 6.7 rad/s limit). The wheel–ground contact is stiffened to
    ``physics.contact_timeconst`` (MuJoCo's default 20 ms lets a wheel sink 0.3 mm, which
    shortens its rolling radius by 1 %).
The loop, per control step of period dt (an integer number of physics steps)
    kicks are applied to the bodies; the true poses (x, y of the chassis frame at the axle
    midpoint, yaw from the body quaternion) go through the sensing model; the controller
    computes (v, ω); after the command delay these become wheel-speed targets
    (v ± ω b/2)/r_w (clipped to the wheel limit when ``actuation.limits``, scaled by an
    active wheel slip, through the first-order ``actuation.motor_lag``), ramped linearly
    from the previous target over ``physics.command_ramp``, and the physics advances dt.
    A blocked robot is held where it was (its wheels stopped); an additive-velocity
    disturbance moves its chassis by (vx, vy, ω)·h every physics step. The substep history
    the sensing model samples between control instants is filled from the physics steps:
    each record is a physics state and the velocity to the next one (exact at the physics
    steps, linear in between).

Obstacles and contacts
    The world of a run holds its obstacle table (the one the safety filter sees): static
    circles as fixed cylinders, walls as vertical planes (the half-space behind the line),
    moving circles as mocap bodies set from the table before every physics step. After
    every physics step MuJoCo's contact list is classified by geom (robot, obstacle,
    floor): :func:`simulate_physics` returns a :class:`PhysicsResult` whose ``contacts``
    hold per run the robot–robot and robot–obstacle touching events, contact-steps and the
    first event's time and pair (:class:`ContactStats`); robot–floor contacts do not count.

Runs are deterministic: the same scenario and seed give identical results.

Rendering (:func:`clustersync.render.render_video`) is headless (``MUJOCO_GL=egl`` unless
set otherwise, before ``mujoco`` is first imported).


Layer: drivers, beside :mod:`clustersync.sim`. The package holds the model (``model``), the
world (``world``) and the closed-loop driver (``driver``). It may import the core math, the
scenario package, the engine and the batch lowering; never the outputs, hardware or CLI.
"""

from __future__ import annotations

import os
import platform

if platform.system() == "Linux":  # headless rendering; respect an explicit choice
    os.environ.setdefault("MUJOCO_GL", "egl")

from .driver import PhysicsResult, real_time_factor, simulate_physics
from .model import build_mjcf, check_model, check_obstacles
from .world import ContactStats, OpenLoopResult, PhysicsWorld, open_loop

__all__ = [
    "ContactStats",
    "OpenLoopResult",
    "PhysicsResult",
    "PhysicsWorld",
    "build_mjcf",
    "check_model",
    "check_obstacles",
    "open_loop",
    "real_time_factor",
    "simulate_physics",
]
