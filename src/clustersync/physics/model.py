"""The TurtleBot3 MuJoCo model: geometry rules, parameter checks and the MJCF text.
"""

from __future__ import annotations

import colorsys
import math

import numpy as np

from .._validate import positive
from ..angles import yaw_to_quaternion
from ..errors import RangeError
from ..robots import RobotParams
from ..scenario import (
    PhysicsSpec,
)

#: Geometry rules (fractions of the robot's length / wheel radius), see the module notes.
CASTER_BACK = 0.60  # caster centre behind the axle, × length

CASTER_RADIUS = 0.25  # × wheel radius

COM_BACK = 0.25  # chassis centre of mass behind the axle, × length

COM_UP = 0.40  # chassis centre of mass above the ground, × height

CLEARANCE = 0.30  # chassis bottom above the ground, × wheel radius

BOX_BACK = 0.10  # chassis box centre behind the axle, × length (plus the caster radius)

WHEEL_WIDTH = 0.018  # m, visual only

_COLORS = ((0.12, 0.47, 0.71), (0.84, 0.15, 0.16), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74),
           (1.0, 0.5, 0.05), (0.55, 0.34, 0.29))

#: Collision bits: wheels and casters are contype 1 (they touch the floor and every other
#: robot's geoms), chassis boxes contype 2; conaffinity 3 on the chassis and the floor makes
#: every robot–robot pair collide (chassis–chassis, wheel or caster–chassis, wheel–wheel).
#: MuJoCo skips a body's own geoms and its parent–child pairs, so a robot never hits itself.
CHASSIS_CONTYPE, CHASSIS_CONAFFINITY = 2, 3


def _color(i: int) -> tuple[float, float, float]:
    """Chassis colour of robot i (1-based): the six of the table, then hues spaced by the
    golden angle (distinct for any n)."""
    if i <= len(_COLORS):
        return _COLORS[i - 1]
    return colorsys.hsv_to_rgb((0.618033988749895 * i) % 1.0, 0.65, 0.85)


def check_model(robot: RobotParams, physics: PhysicsSpec, dt: float | None = None) -> None:
    """Check that a robot and the physics settings make a valid MuJoCo model.

    Parameters
    ----------
    robot : RobotParams
        The robot (its own positivity checks are repeated, for objects built around them).
    physics : PhysicsSpec
        MuJoCo settings.
    dt : float, optional
        Control period (s); when given it must be a whole number of physics steps.

    Raises
    ------
    RangeError
        The message names the parameter (``burger.wheel_radius``, ``physics.wheel_mass``
        …), what it must satisfy and the value.
    """
    name = getattr(robot, "name", "robot")
    for f in ("v_max", "omega_max", "wheel_radius", "wheel_separation", "robot_radius",
              "mass"):
        positive(getattr(robot, f), f"{name}.{f}")
    size = tuple(robot.size)
    if len(size) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0
                                 for x in size):
        raise RangeError(f"{name}.size: expected (length, width, height) > 0 m, got {size!r}")
    H = size[2]
    r, b = robot.wheel_radius, robot.wheel_separation
    if r >= H:
        raise RangeError(f"{name}.wheel_radius: expected less than the height size[2] = "
                         f"{H:g} m, got {r:g} m")
    if b > 2 * robot.robot_radius:
        raise RangeError(f"{name}.wheel_separation: expected at most 2 × robot_radius = "
                         f"{2 * robot.robot_radius:g} m (the wheels lie inside the robot), "
                         f"got {b:g} m")
    if 2 * physics.wheel_mass >= robot.mass:
        raise RangeError(f"physics.wheel_mass: two wheels of {physics.wheel_mass:g} kg leave "
                         f"no mass for the chassis of {name} (mass = {robot.mass:g} kg); "
                         f"expected < {robot.mass / 2:g} kg")
    if physics.contact_timeconst < 2 * physics.timestep - 1e-12:
        raise RangeError(f"physics.contact_timeconst: expected at least 2 × timestep = "
                         f"{2 * physics.timestep:g} s (MuJoCo's stability rule), got "
                         f"{physics.contact_timeconst:g} s")
    if dt is not None:
        steps = dt / physics.timestep
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise RangeError(f"physics.timestep: expected a divisor of the control period "
                             f"{dt:g} s (a whole number of physics steps per control step), "
                             f"got {physics.timestep:g} s")


def _quat_yaw(q: float) -> str:
    """MJCF ``quat`` attribute (w x y z) of a heading ``q`` (rad)."""
    w, x, y, z = yaw_to_quaternion(q)
    return f"{w:.12g} {x:g} {y:g} {z:.12g}"


def build_mjcf(robot: RobotParams, poses: np.ndarray, physics: PhysicsSpec | None = None, *,
               limits: bool = True, markers: bool = False) -> str:
    """The MJCF (MuJoCo XML) of a world with one robot per start pose.

    Parameters
    ----------
    robot : RobotParams
        Robot model (every robot of the world is one).
    poses : array_like, shape (n, 3)
        Start poses (x m, y m, heading rad counter-clockwise from +x).
    physics : PhysicsSpec, optional
        Settings; default ``PhysicsSpec()``.
    limits : bool
        Limit the wheel-speed targets to ± ``robot.wheel_speed_max``.
    markers : bool
        Add (non-colliding) mocap markers ``desired{i}`` for rendering.

    Returns
    -------
    str
        Bodies ``robot{i}`` (free joint ``robot{i}``), wheel joints ``wheel_right{i}``,
        ``wheel_left{i}`` and actuators ``right{i}``, ``left{i}``, i = 1 … n.

    Raises
    ------
    RangeError
        See :func:`check_model`.
    """
    ph = PhysicsSpec() if physics is None else physics
    check_model(robot, ph)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(poses)):
        raise RangeError(f"poses: expected finite start poses, got {poses.tolist()!r}")
    L, W, H = robot.size
    r, b = robot.wheel_radius, robot.wheel_separation
    rc = CASTER_RADIUS * r
    clear = CLEARANCE * r
    m_ch = robot.mass - 2 * ph.wheel_mass
    xb = -BOX_BACK * L - rc
    hz = 0.5 * (H - clear)
    zb = 0.5 * (H + clear) - r
    com = (-COM_BACK * L, 0.0, COM_UP * H - r)
    # box inertia of the chassis mass (its own dimensions)
    ixx, iyy, izz = (m_ch / 12 * (W * W + H * H), m_ch / 12 * (L * L + H * H),
                     m_ch / 12 * (L * L + W * W))
    wmax = robot.wheel_speed_max
    solref = f'solref="{ph.contact_timeconst:g} 1"'
    fr = f'friction="{ph.friction:g} 0 0"'
    bodies, acts, marks = [], [], []
    for i, (x, y, q) in enumerate(poses, start=1):
        rgba = "{:.3g} {:.3g} {:.3g} 1".format(*_color(i))
        wheels = []
        for side, sy in (("right", -1.0), ("left", 1.0)):
            wheels.append(f"""
      <body name="wheel_{side}{i}" pos="0 {sy * b / 2:.12g} 0">
        <joint name="wheel_{side}{i}" type="hinge" axis="0 1 0" armature="{ph.wheel_armature:g}"/>
        <geom name="wheel_{side}{i}" type="sphere" size="{r:g}" mass="{ph.wheel_mass:g}"
              condim="3" {fr} {solref} group="3"/>
        <geom type="cylinder" size="{r:g} {WHEEL_WIDTH / 2:g}" euler="90 0 0" mass="0"
              contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>
      </body>""")
            ctrl = f'ctrllimited="true" ctrlrange="{-wmax:.12g} {wmax:.12g}"' if limits \
                else 'ctrllimited="false"'
            acts.append(f'    <velocity name="{side}{i}" joint="wheel_{side}{i}" '
                        f'kv="{ph.actuator_kv:g}" {ctrl} forcelimited="true" '
                        f'forcerange="{-ph.torque_limit:g} {ph.torque_limit:g}"/>')
        wheel_xml = "".join(wheels)
        bodies.append(f"""
    <body name="robot{i}" pos="{x:.12g} {y:.12g} {r:g}" quat="{_quat_yaw(q)}">
      <freejoint name="robot{i}"/>
      <inertial pos="{com[0]:g} {com[1]:g} {com[2]:g}" mass="{m_ch:g}"
                diaginertia="{ixx:g} {iyy:g} {izz:g}"/>
      <geom name="chassis{i}" type="box" size="{L / 2:g} {W / 2:g} {hz:g}"
            pos="{xb:g} 0 {zb:g}" contype="{CHASSIS_CONTYPE}"
            conaffinity="{CHASSIS_CONAFFINITY}" condim="3" rgba="{rgba}"/>
      <geom type="box" size="{0.12 * L:g} {0.1 * W:g} 0.001" pos="{xb + 0.32 * L:g} 0 {zb + hz:g}"
            contype="0" conaffinity="0" mass="0" rgba="1 1 1 1"/>
      <geom name="caster{i}" type="sphere" size="{rc:g}" pos="{-CASTER_BACK * L:g} 0 {rc - r:g}"
            condim="1" priority="1" friction="0 0 0" {solref} rgba="0.7 0.7 0.7 1"/>{wheel_xml}
    </body>""")
        if markers:
            marks.append(f"""
    <body name="desired{i}" mocap="true" pos="{x:.12g} {y:.12g} 0">
      <geom type="cylinder" size="{robot.robot_radius:g} 0.0005" contype="0" conaffinity="0"
            rgba="{rgba[:-1]}0.3"/>
    </body>""")
    return f"""<mujoco model="clustersync-{robot.name}-x{len(poses)}">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{ph.timestep:g}" integrator="implicitfast" cone="elliptic"
          impratio="{ph.impratio:g}"/>
  <visual>
    <global offwidth="1280" offheight="1280"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.92 0.92 0.92" rgb2="0.85 0.85 0.85"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="1"
          conaffinity="3" condim="3" {fr}/>{"".join(bodies)}{"".join(marks)}
  </worldbody>
  <actuator>
{chr(10).join(acts)}
  </actuator>
</mujoco>
"""
