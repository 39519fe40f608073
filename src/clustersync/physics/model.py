"""The TurtleBot3 MuJoCo model: geometry rules, parameter checks and the MJCF text, with the
obstacles of an obstacle table (:mod:`clustersync.obstacles`).

Obstacles in the world
    A static circle is a fixed cylinder of its radius and :data:`OBSTACLE_HEIGHT`; a wall is
    a vertical plane along its line, facing the free side (a MuJoCo plane collides as the
    half-space behind it, exactly the wall's half-plane, so nothing tunnels through it).
    A circle that moves (constant velocity or a piecewise path), or any obstacle whose rows
    hold only for a while, is a mocap body the world moves every physics step
    (:class:`~clustersync.physics.world.PhysicsWorld`). Obstacles touch the robots only:
    not the floor, not each other.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np

from .._validate import positive
from ..angles import yaw_to_quaternion
from ..errors import RangeError, ShapeError
from ..obstacles import (
    OB_CIRCLE,
    OB_COLS,
    OB_ID,
    OB_KIND,
    OB_NONE,
    OB_R,
    OB_T0,
    OB_T1,
    OB_VX,
    OB_VY,
    OB_WALL,
    OB_X,
    OB_Y,
    clearance,
)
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

#: Obstacles are contype 4, conaffinity 0; every robot geom also carries the affinity bit 4,
#: which neither the floor nor an obstacle has: obstacles touch robots only.
OBSTACLE_CONTYPE = 4

OBSTACLE_HEIGHT = 0.30  # m: cylinders and walls, taller than either TurtleBot3

PARK_DEPTH = 10.0  # m below the floor: a circle whose rows do not hold at t

PARK_BEHIND = 1e6  # m behind its line: a wall whose rows do not hold at t

_OBSTACLE_RGBA = "0.45 0.45 0.5 1"


@dataclass(frozen=True)
class ObstacleBody:
    """How one obstacle of the table appears in the MuJoCo world.

    Attributes
    ----------
    ident : int
        ``OB_ID`` (0-based).
    name : str
        Geom (and, when moving, mocap body) name ``obstacle{ident + 1}``.
    kind : int
        ``OB_CIRCLE`` or ``OB_WALL``.
    rows : ndarray of int
        Its rows in the table.
    moving : bool
        A mocap body placed every physics step; else a fixed geom.
    radius : float
        Circle radius (m); 0 for a wall.
    """

    ident: int
    name: str
    kind: int
    rows: np.ndarray
    moving: bool
    radius: float


def check_obstacles(table) -> np.ndarray:
    """Validate an obstacle table for the MuJoCo world.

    Parameters
    ----------
    table : array_like, shape (R, OB_COLS), or None
        Obstacle rows (:mod:`clustersync.obstacles`); None for none.

    Returns
    -------
    ndarray, shape (R, OB_COLS)
        The table as floats (R = 0 without obstacles).

    Raises
    ------
    ShapeError, RangeError
        A wrong shape; an unknown kind, a non-finite position, velocity or radius, a circle
        radius outside (0, 20] m, a wall normal not of unit length, times with t1 ≤ t0, or
        the rows of one obstacle mixing kinds or radii. The message names the row.
    """
    if table is None:
        return np.zeros((0, OB_COLS))
    tab = np.asarray(table, dtype=float)
    if tab.ndim != 2 or tab.shape[1] != OB_COLS:
        raise ShapeError(f"obstacles: expected a table of shape (R, {OB_COLS}), got shape "
                         f"{tab.shape}")
    tab = tab[tab[:, OB_KIND] != OB_NONE]
    for j, row in enumerate(tab):
        what = f"obstacles: row {j} (obstacle {row[OB_ID]:g})"
        if row[OB_KIND] not in (OB_CIRCLE, OB_WALL):
            raise RangeError(f"{what}: expected kind {OB_CIRCLE} (circle) or {OB_WALL} (wall), "
                             f"got {row[OB_KIND]:g}")
        if not (row[OB_ID] >= 0 and row[OB_ID] == int(row[OB_ID])):
            raise RangeError(f"{what}: expected an obstacle number 0, 1, 2 …")
        if not np.all(np.isfinite(row[OB_X:])) or np.isnan(row[OB_T0:OB_X]).any():
            raise RangeError(f"{what}: expected finite positions, velocities and radius, got "
                             f"{row.tolist()}")
        if not row[OB_T0] < row[OB_T1]:
            raise RangeError(f"{what}: expected t0 < t1, got [{row[OB_T0]:g}, {row[OB_T1]:g})")
        if row[OB_KIND] == OB_CIRCLE and not 0 < row[OB_R] <= 20.0:
            raise RangeError(f"{what}: expected a radius in (0, 20] m, got {row[OB_R]:g} m")
        if row[OB_KIND] == OB_WALL and abs(math.hypot(row[OB_VX], row[OB_VY]) - 1) > 1e-9:
            raise RangeError(f"{what}: expected a unit wall normal, got ({row[OB_VX]:g}, "
                             f"{row[OB_VY]:g})")
    for ident in np.unique(tab[:, OB_ID]):
        mine = tab[tab[:, OB_ID] == ident]
        if len(np.unique(mine[:, OB_KIND])) > 1 or len(np.unique(mine[:, OB_R])) > 1:
            raise RangeError(f"obstacles: the rows of obstacle {ident:g} mix kinds or radii; "
                             f"expected one circle of one radius, or one wall")
    return tab


def obstacle_layout(table) -> tuple[ObstacleBody, ...]:
    """The obstacles of a table as MuJoCo bodies, in order of their number.

    Parameters
    ----------
    table : array_like, shape (R, OB_COLS), or None
        Obstacle rows (checked by :func:`check_obstacles`).

    Returns
    -------
    tuple of ObstacleBody
    """
    tab = check_obstacles(table)
    out = []
    for ident in np.unique(tab[:, OB_ID]).astype(int):
        rows = np.flatnonzero(tab[:, OB_ID] == ident)
        first = tab[rows[0]]
        kind = int(first[OB_KIND])
        forever = len(rows) == 1 and first[OB_T0] == -np.inf and first[OB_T1] == np.inf
        still = kind == OB_WALL or (first[OB_VX] == 0 and first[OB_VY] == 0)
        out.append(ObstacleBody(int(ident), f"obstacle{ident + 1}", kind, rows,
                                not (forever and still),
                                float(first[OB_R]) if kind == OB_CIRCLE else 0.0))
    return tuple(out)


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


def _obstacle_xml(tab: np.ndarray, poses: np.ndarray, fr: str) -> tuple[str, str]:
    """MJCF of the obstacles: fixed geoms of the world body, and the mocap bodies."""
    H = OBSTACLE_HEIGHT
    # a wall plane is drawn across the arena (it collides everywhere: a half-space)
    pts = np.concatenate([poses[:, :2], tab[:, [OB_X, OB_Y]]]) if len(tab) else poses[:, :2]
    reach = float(np.abs(pts).max(initial=0.0)) + 5.0
    bits = f'contype="{OBSTACLE_CONTYPE}" conaffinity="0" condim="3" {fr}'
    fixed, mocap = [], []
    for ob in obstacle_layout(tab):
        row = tab[ob.rows[0]]
        x, y = row[OB_X], row[OB_Y]
        if ob.kind == OB_CIRCLE:
            geom = (f'type="cylinder" size="{ob.radius:.12g} {H / 2:g}" '
                    f'rgba="{_OBSTACLE_RGBA}" {bits}')
        else:  # local x along the line, y up, z (the plane's normal) into the free side
            nx, ny = row[OB_VX], row[OB_VY]
            geom = (f'type="plane" size="{reach + math.hypot(x, y):.6g} {H / 2:g} 0.1" '
                    f'xyaxes="{-ny:.17g} {nx:.17g} 0 0 0 1" rgba="{_OBSTACLE_RGBA}" {bits}')
        if ob.moving:  # placed by the world before every physics step
            mocap.append(f"""
    <body name="{ob.name}" mocap="true" pos="{x:.12g} {y:.12g} 0">
      <geom name="{ob.name}" pos="0 0 {H / 2:g}" {geom}/>
    </body>""")
        else:
            fixed.append(f"""
    <geom name="{ob.name}" pos="{x:.12g} {y:.12g} {H / 2:g}" {geom}/>""")
    return "".join(fixed), "".join(mocap)


def _check_start(robot: RobotParams, poses: np.ndarray, tab: np.ndarray) -> None:
    """No robot may start overlapping an obstacle (MuJoCo would fling it out)."""
    if not len(tab):
        return
    gap = clearance(poses[:, :2], tab, 0.0) - robot.robot_radius  # (n, R)
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    if gap[i, j] < -1e-9:
        raise RangeError(f"poses: robot {i + 1} starts {-gap[i, j]:.4g} m inside obstacle "
                         f"{tab[j, OB_ID] + 1:g} (its body of radius {robot.robot_radius:g} m "
                         f"must clear every obstacle at t = 0)")


def build_mjcf(robot: RobotParams, poses: np.ndarray, physics: PhysicsSpec | None = None, *,
               limits: bool = True, markers: bool = False, obstacles=None) -> str:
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
    obstacles : array_like, shape (R, OB_COLS), optional
        Obstacle table (:mod:`clustersync.obstacles`), see the module notes.

    Returns
    -------
    str
        Bodies ``robot{i}`` (free joint ``robot{i}``), wheel joints ``wheel_right{i}``,
        ``wheel_left{i}`` and actuators ``right{i}``, ``left{i}``, i = 1 … n; obstacle geoms
        ``obstacle{k}``, k = ``OB_ID`` + 1, each in a mocap body ``obstacle{k}`` if it moves.

    Raises
    ------
    RangeError, ShapeError
        See :func:`check_model` and :func:`check_obstacles`; a robot starting inside an
        obstacle.
    """
    ph = PhysicsSpec() if physics is None else physics
    check_model(robot, ph)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(poses)):
        raise RangeError(f"poses: expected finite start poses, got {poses.tolist()!r}")
    tab = check_obstacles(obstacles)
    _check_start(robot, poses, tab)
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
              conaffinity="{1 | OBSTACLE_CONTYPE}" condim="3" {fr} {solref} group="3"/>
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
            conaffinity="{CHASSIS_CONAFFINITY | OBSTACLE_CONTYPE}" condim="3" rgba="{rgba}"/>
      <geom type="box" size="{0.12 * L:g} {0.1 * W:g} 0.001" pos="{xb + 0.32 * L:g} 0 {zb + hz:g}"
            contype="0" conaffinity="0" mass="0" rgba="1 1 1 1"/>
      <geom name="caster{i}" type="sphere" size="{rc:g}" pos="{-CASTER_BACK * L:g} 0 {rc - r:g}"
            conaffinity="{1 | OBSTACLE_CONTYPE}" condim="1" priority="1" friction="0 0 0"
            {solref} rgba="0.7 0.7 0.7 1"/>{wheel_xml}
    </body>""")
        if markers:
            marks.append(f"""
    <body name="desired{i}" mocap="true" pos="{x:.12g} {y:.12g} 0">
      <geom type="cylinder" size="{robot.robot_radius:g} 0.0005" contype="0" conaffinity="0"
            rgba="{rgba[:-1]}0.3"/>
    </body>""")
    fixed, moving = _obstacle_xml(tab, poses, fr)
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
          conaffinity="3" condim="3" {fr}/>{fixed}{"".join(bodies)}{moving}{"".join(marks)}
  </worldbody>
  <actuator>
{chr(10).join(acts)}
  </actuator>
</mujoco>
"""
