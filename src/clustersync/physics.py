"""The MuJoCo plant: TurtleBot3 rigid-body models under the same controller and sensing.

A scenario with ``plant = "mujoco"`` runs here instead of on exact unicycles (issue 6).
Everything but the plant is the kinematic simulator's own code: the motion-capture model
(:func:`clustersync._engine._capture`: noise, latency, capture rate, dropouts), the desired
trajectory, the controller step (:func:`clustersync.controllers.step_kernel`) and the
metrics (:func:`clustersync._engine._signals`, :func:`clustersync.metrics.update`), so a
physics run is a :class:`~clustersync.sim.SimulationResult` like a kinematic one and writes
the same result directory.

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
    Chassis boxes collide with each other and with the floor. Each wheel joint carries the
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

Runs are deterministic: the same scenario and seed give identical results.

Rendering (:func:`render_video`) is headless (``MUJOCO_GL=egl`` unless set otherwise,
before ``mujoco`` is first imported).
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

if platform.system() == "Linux":  # headless rendering; respect an explicit choice
    os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco

from . import _engine as E
from ._jit import kernel
from ._validate import positive
from .controllers import make_workspace, step_kernel
from .errors import ClusterSyncError, RangeError
from .metrics import note_applied_wheels
from .robots import RobotParams
from .scenario import (
    BlockSpec,
    KickSpec,
    PhysicsSpec,
    Scenario,
    SlipSpec,
    VelocitySpec,
)
from .trajectories import eval_trajectory_kernel

__all__ = [
    "OpenLoopResult",
    "PhysicsWorld",
    "build_mjcf",
    "check_model",
    "open_loop",
    "real_time_factor",
    "render_video",
    "simulate_physics",
]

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

# ---------------------------------------------------------------------------------------
# the model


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
    return f"{math.cos(q / 2):.12g} 0 0 {math.sin(q / 2):.12g}"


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
        rgba = "{:.3g} {:.3g} {:.3g} 1".format(*_COLORS[(i - 1) % len(_COLORS)])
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
            pos="{xb:g} 0 {zb:g}" contype="2" conaffinity="2" condim="3" rgba="{rgba}"/>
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


def _yaw(quat: np.ndarray) -> np.ndarray:
    """Yaw (rad) of quaternions (..., 4) = (w, x, y, z)."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class PhysicsWorld:
    """One MuJoCo world of n robots, driven by wheel-speed targets.

    Parameters
    ----------
    robot : RobotParams
        Robot model.
    poses : array_like, shape (n, 3)
        Start poses (x, y, heading).
    physics : PhysicsSpec, optional
        Settings; default ``PhysicsSpec()``.
    limits : bool
        Clip the wheel-speed targets to ± ``robot.wheel_speed_max``.
    markers : bool
        Add mocap markers (rendering).

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    n : int
        Robots.
    h : float
        Physics step (s).
    """

    def __init__(self, robot: RobotParams, poses, physics: PhysicsSpec | None = None, *,
                 limits: bool = True, markers: bool = False) -> None:
        self.robot = robot
        self.physics = PhysicsSpec() if physics is None else physics
        self.xml = build_mjcf(robot, poses, self.physics, limits=limits, markers=markers)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as exc:  # pragma: no cover - check_model catches what we know
            raise ClusterSyncError(f"physics model: MuJoCo rejected the generated MJCF: "
                                   f"{exc}") from None
        self.data = mujoco.MjData(self.model)
        self.n = len(np.asarray(poses).reshape(-1, 3))
        self.h = float(self.model.opt.timestep)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"robot{i}")
               for i in range(1, self.n + 1)]
        self.qadr = np.array([m.jnt_qposadr[j] for j in jid])  # x y z qw qx qy qz
        self.vadr = np.array([m.jnt_dofadr[j] for j in jid])  # 6 dofs
        wj = [[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"wheel_{s}{i}")
               for s in ("right", "left")] for i in range(1, self.n + 1)]
        self.wheel_vadr = np.array([[m.jnt_dofadr[j] for j in row] for row in wj])
        self.wheel_qadr = np.array([[m.jnt_qposadr[j] for j in row] for row in wj])
        self.act = np.array([[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{s}{i}")
                              for s in ("right", "left")] for i in range(1, self.n + 1)])
        self._act_flat = self.act.ravel()
        self.mocap = np.array([m.body_mocapid[mujoco.mj_name2id(
            m, mujoco.mjtObj.mjOBJ_BODY, f"desired{i}")] for i in range(1, self.n + 1)]) \
            if markers else None
        # column indices of x, y and the quaternion of every robot in qpos
        self._ix = self.qadr
        self._iy = self.qadr + 1
        self._iq = self.qadr[:, None] + np.arange(3, 7)
        mujoco.mj_forward(m, self.data)

    # ---- state
    def poses(self, qpos: np.ndarray | None = None) -> np.ndarray:
        """Planar poses (x, y, yaw) of the robots, shape (n, 3), or (..., n, 3) from a stack
        of qpos vectors."""
        q = self.data.qpos if qpos is None else qpos
        out = np.empty((*q.shape[:-1], self.n, 3))
        out[..., 0] = q[..., self._ix]
        out[..., 1] = q[..., self._iy]
        out[..., 2] = _yaw(q[..., self._iq])
        return out

    def wheel_speeds(self) -> np.ndarray:
        """Wheel joint speeds (ω_R, ω_L), shape (n, 2), rad/s."""
        return self.data.qvel[self.wheel_vadr].copy()

    def tilt(self) -> np.ndarray:
        """Chassis tilt from upright (rad), shape (n,)."""
        q = self.data.qpos[self._iq]
        # z axis of the body in the world: (2(xz + wy), 2(yz − wx), 1 − 2(x² + y²))
        cz = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        return np.arccos(np.clip(cz, -1.0, 1.0))

    def displace(self, i: int, dx: float, dy: float, dq: float) -> None:
        """Move robot i (0-based) by (dx, dy) and turn it by dq about the vertical."""
        d = self.data
        a = self.qadr[i]
        d.qpos[a] += dx
        d.qpos[a + 1] += dy
        if dq:
            rot = np.array([math.cos(dq / 2), 0.0, 0.0, math.sin(dq / 2)])
            out = np.empty(4)
            mujoco.mju_mulQuat(out, rot, d.qpos[a + 3:a + 7].copy())
            d.qpos[a + 3:a + 7] = out

    def hold(self, i: int, qpos_free: np.ndarray) -> None:
        """Put robot i's free joint at ``qpos_free`` (7 values), at rest, wheels stopped."""
        d = self.data
        a, v = self.qadr[i], self.vadr[i]
        d.qpos[a:a + 7] = qpos_free
        d.qvel[v:v + 6] = 0.0
        d.qvel[self.wheel_vadr[i]] = 0.0

    def set_targets(self, targets: np.ndarray) -> None:
        """Wheel-speed targets (ω_R, ω_L) per robot, shape (n, 2), rad/s."""
        self.data.ctrl[self._act_flat] = np.asarray(targets).ravel()

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps."""
        mujoco.mj_step(self.model, self.data, nstep)


# ---------------------------------------------------------------------------------------
# open loop


@dataclass(frozen=True)
class OpenLoopResult:
    """Constant-command run of one robot (see :func:`open_loop`).

    Attributes
    ----------
    t : ndarray, (T,)
        Sample times (s), every ``sample`` s from 0.
    poses : ndarray, (T, 3)
        Measured planar pose (x, y, unwrapped yaw).
    wheels : ndarray, (T, 2)
        Wheel joint speeds (ω_R, ω_L) (rad/s).
    peak_wheel_speed : float
        Largest |wheel joint speed| over every physics step (rad/s).
    peak_tilt : float
        Largest chassis tilt over every physics step (rad).
    """

    t: np.ndarray
    poses: np.ndarray
    wheels: np.ndarray
    peak_wheel_speed: float
    peak_tilt: float


def open_loop(robot: RobotParams, v: float, omega: float, duration: float, *,
              physics: PhysicsSpec | None = None, start=(0.0, 0.0, 0.0), limits: bool = True,
              sample: float = 0.02) -> OpenLoopResult:
    """Drive one robot with constant (v, ω) wheel commands from rest.

    The command becomes wheel targets (v ± ω b/2)/r_w at t = 0, ramped in over
    ``physics.command_ramp`` as in the closed loop.

    Parameters
    ----------
    robot : RobotParams
    v, omega : float
        Commanded speed (m/s) and turn rate (rad/s).
    duration : float
        Simulated time (s).
    physics : PhysicsSpec, optional
    start : (float, float, float)
        Start pose.
    limits : bool
        Clip the wheel targets to the wheel speed limit.
    sample : float
        Sampling period (s) of the returned time series (a multiple of the physics step).

    Returns
    -------
    OpenLoopResult
    """
    duration = positive(duration, "duration")
    w = PhysicsWorld(robot, np.array([start], dtype=float), physics, limits=limits)
    r, b = robot.wheel_radius, robot.wheel_separation
    target = np.array([[(v + 0.5 * b * omega) / r, (v - 0.5 * b * omega) / r]])
    every = max(1, round(sample / w.h))
    n = round(duration / w.h)
    ramp = w.physics.command_ramp
    ts, ps, ws = [0.0], [w.poses()[0]], [w.wheel_speeds()[0]]
    peak, tilt = 0.0, 0.0
    for s in range(n):
        a = 1.0 if ramp <= 0 else min(1.0, (s + 1) * w.h / ramp)
        w.set_targets(a * target)
        w.step()
        wh = w.wheel_speeds()
        peak = max(peak, float(np.abs(wh).max()))
        tilt = max(tilt, float(w.tilt()[0]))
        if (s + 1) % every == 0:
            ts.append((s + 1) * w.h)
            ps.append(w.poses()[0])
            ws.append(wh[0])
    P = np.array(ps)
    P[:, 2] = np.unwrap(P[:, 2])
    return OpenLoopResult(np.array(ts), P, np.array(ws), peak, tilt)


# ---------------------------------------------------------------------------------------
# closed loop


@kernel
def _control_step(b, k, n_steps, dt, n_sub, coeffs, P, sensing, key, st, D, record,
                  rec_poses, rec_measured, sig, ws):
    """Sensing → controller → metrics of run b at control step k (the kinematic engine's
    ``run_steps`` without its plant: the same kernels in the same order)."""
    t = k * dt
    h = dt / n_sub
    E._capture(st, b, k, dt, h, n_sub, sensing, key)
    eval_trajectory_kernel(coeffs, t, st.cd[b, 0], st.cd[b, 1], st.cd[b, 2])
    d = b * n_steps + k if record else b
    step_kernel(b, st.measured, st.cd, P, st.ctrl, st.ctrl_next, st.cmd, D, d, ws)
    st.ctrl[b, :] = st.ctrl_next[b, :]
    E.account_step(b, d, t, dt, st, D, P, sig, ws, st.acc[b])
    if record:
        rec_poses[b, k] = st.poses[b]
        rec_measured[b, k] = st.measured[b]


@dataclass
class _Disturbances:
    """A run's disturbances in the shape the physics loop uses."""

    kicks: list[KickSpec]
    other: list[BlockSpec | SlipSpec | VelocitySpec]

    @classmethod
    def of(cls, s: Scenario) -> _Disturbances:
        kicks = [d for d in s.disturbances if isinstance(d, KickSpec)]
        return cls(kicks, [d for d in s.disturbances if not isinstance(d, KickSpec)])

    @staticmethod
    def active(d, t: float) -> bool:
        return d.start - E._EPS_T <= t < d.end - E._EPS_T

    def any_active(self, t0: float, t1: float) -> bool:
        return any(d.start - E._EPS_T < t1 and t0 < d.end - E._EPS_T for d in self.other)


def _physics_batch(scen: Sequence[Scenario], seeds):
    """compile_batch with the physics substeps (one per physics step) and history size."""
    from .sim import compile_batch

    batch = compile_batch(scen, seeds)
    dt = batch.dt
    for s in batch.scenarios:
        try:
            check_model(s.robot(), s.physics, dt)
        except RangeError as exc:
            raise RangeError(f"{exc} (in scenario {s.name!r})") from None
    n_sub = np.array([round(dt / s.physics.timestep) for s in batch.scenarios], dtype=np.int64)
    nmax = int(n_sub.max())
    max_latency = max(s.sensing.latency for s in batch.scenarios)
    max_capture = float(batch.sensing[:, E.S_CAPTURE_PERIOD].max())
    history = math.ceil((max_latency + max_capture + 2 * dt) / (dt / nmax)) + 2 * nmax
    return replace(batch, n_sub=n_sub, history_len=history)


def _run_one(batch, b: int, st, D, record: bool, rec_p, rec_m, bar=None) -> None:
    """Advance run b of a physics batch from t = 0 to the end."""
    s = batch.scenarios[b]
    robot = s.robot()
    n, T, dt = batch.n, batch.n_steps, batch.dt
    n_sub = int(batch.n_sub[b])
    world = PhysicsWorld(robot, batch.initial_poses[b], s.physics, limits=s.actuation.limits)
    h = world.h
    r, wb = robot.wheel_radius, robot.wheel_separation
    wmax = robot.wheel_speed_max
    limits = s.actuation.limits
    lag = s.actuation.motor_lag
    decay = math.exp(-h / lag) if lag > 0 else 0.0
    ramp = s.physics.command_ramp
    dists = _Disturbances.of(s)
    delay = int(batch.delay[b])
    ring = np.zeros((delay + 1, n, 2))
    ctrl = np.zeros((n, 2))  # the target sent to MuJoCo (after ramp)
    lagged = np.zeros((n, 2))  # the motor-lag filter state
    held: dict[int, np.ndarray] = {}
    H = st.history.shape[1]
    qbuf = np.empty((n_sub, world.model.nq))
    alpha = (np.ones(n_sub) if ramp <= 0 else
             np.minimum(1.0, (np.arange(n_sub) + 1.0) * h / ramp))
    sig = np.empty(6)
    ws = make_workspace(n)
    coeffs, params, sensing, key = (batch.coeffs[b], batch.params, batch.sensing[b],
                                    batch.keys[b])
    for k in range(T):
        t = k * dt
        for kick in dists.kicks:  # at the first step at or after its time, like the engine
            if t >= kick.time - E._EPS_T > t - dt:
                world.displace(kick.robot - 1, kick.dx, kick.dy, kick.dtheta)
        st.poses[b] = world.poses()
        _control_step(b, k, T, dt, n_sub, coeffs, params, sensing, key, st, D, record,
                      rec_p, rec_m, sig, ws)
        if bar is not None:
            bar.update(1)
        if k == T - 1:
            break
        ring[k % (delay + 1)] = st.cmd[b]
        cmd = ring[(k - delay) % (delay + 1)] if k >= delay else np.zeros((n, 2))
        v, w = cmd[:, 0], cmd[:, 1]
        target = np.column_stack([(v + 0.5 * wb * w) / r, (v - 0.5 * wb * w) / r])
        if limits:
            np.clip(target, -wmax, wmax, out=target)
        # the motor target after the plant's limit, as the kinematic plant counts it
        note_applied_wheels(st.acc[b], float(np.abs(target).max()))
        start = ctrl.copy()
        busy = dists.any_active(t, t + dt)
        pose0 = st.poses[b].copy()
        if not busy and lag <= 0:  # fast path: the ramp as one array, then plain steps
            U = start[None] + (target - start)[None] * alpha[:, None, None]
            ctrl = U[-1].copy()
            _steps(world, U.reshape(n_sub, -1), qbuf)
        for j in range(n_sub) if busy or lag > 0 else ():
            u = start + (target - start) * alpha[j]
            blocked: list[int] = []
            if busy:
                tj = (k * n_sub + j) * h
                u = u.copy()
                for d in dists.other:
                    if not dists.active(d, tj):
                        continue
                    if isinstance(d, SlipSpec):
                        u[d.robot - 1, 0 if d.wheel == "right" else 1] *= d.factor
                    elif isinstance(d, BlockSpec):
                        blocked.append(d.robot - 1)
            ctrl = u
            if lag > 0:
                lagged = u + (lagged - u) * decay
                u = lagged
            if busy:
                for i in list(held):
                    if i not in blocked:
                        del held[i]
                for i in blocked:  # held where it was when the block began, wheels stopped
                    a = world.qadr[i]
                    held.setdefault(i, world.data.qpos[a:a + 7].copy())
                    u[i] = 0.0
                    ctrl[i] = 0.0
            world.set_targets(u)
            world.step()
            if busy:
                for i in blocked:
                    world.hold(i, held[i])
                for d in dists.other:
                    if isinstance(d, VelocitySpec) and dists.active(d, tj):
                        world.displace(d.robot - 1, d.vx * h, d.vy * h, d.omega * h)
            qbuf[j] = world.data.qpos
        # the substep history the sensing model samples between control instants: each
        # record is a physics state and the constant velocity that reaches the next one
        after = world.poses(qbuf)  # (n_sub, n, 3)
        before = np.concatenate([pose0[None], after[:-1]], axis=0)
        subs = k * n_sub + np.arange(n_sub)
        rec = st.history[b]
        slots = subs % H
        dq = after[..., 2] - before[..., 2]
        rec[slots, :, 0:3] = before
        rec[slots, :, 3:5] = 0.0
        rec[slots, :, 5:7] = (after[..., :2] - before[..., :2]) / h
        rec[slots, :, 7] = np.arctan2(np.sin(dq), np.cos(dq)) / h
        rec[slots, :, 8] = (subs * h)[:, None]


def _steps(world: PhysicsWorld, controls: np.ndarray, qbuf: np.ndarray) -> None:
    """One physics step per row of ``controls`` (actuator order), qpos after each in qbuf."""
    m, d = world.model, world.data
    ctrl, qpos, act = d.ctrl, d.qpos, world._act_flat
    step = mujoco.mj_step
    ordered = np.array_equal(act, np.arange(m.nu))
    for j in range(controls.shape[0]):
        if ordered:
            ctrl[:] = controls[j]
        else:  # pragma: no cover - build_mjcf declares the actuators in order
            ctrl[act] = controls[j]
        step(m, d)
        qbuf[j] = qpos


def simulate_physics(scenarios: Scenario | Sequence[Scenario],
                     seeds: Sequence[int] | None = None, *, record: bool = True,
                     progress: bool | None = None):
    """Simulate scenarios in closed loop on the MuJoCo plant.

    :func:`clustersync.sim.simulate` sends scenarios with ``plant = "mujoco"`` here; call
    it directly to run any scenario under physics whatever its ``plant``.

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        One per run (same robot count, control rate and duration).
    seeds : sequence of int, optional
        One per run; default each scenario's ``seed``. Same seed ⇒ identical results.
    record : bool
        Keep every time series; False keeps only the metrics.
    progress : bool, optional
        Progress bar; default when the batch has more than 20,000 control steps.

    Returns
    -------
    SimulationResult
        As from the kinematic plant; ``scenarios`` carry ``plant = "mujoco"``.

    Raises
    ------
    RangeError, ChiralityError
        See :func:`clustersync.sim.compile_batch` and :func:`check_model`.
    """
    from .sim import _result, new_state

    scen = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    scen = [x if x.plant == "mujoco" else replace(x, plant="mujoco") for x in scen]
    batch = _physics_batch(scen, seeds)
    B, T = len(batch.scenarios), batch.n_steps
    st, D = new_state(batch, B * T if record else B)
    rec_p = np.zeros((B, T, batch.n, 3)) if record else np.zeros((1, 1, batch.n, 3))
    rec_m = np.zeros_like(rec_p)
    show = B * T > 20_000 if progress is None else progress
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=B * T, unit="step", unit_scale=True, desc="simulating (MuJoCo)")
    try:
        for b in range(B):
            _run_one(batch, b, st, D, record, rec_p, rec_m, bar)
    finally:
        if bar is not None:
            bar.close()
    return _result(batch, st, D, record, rec_p, rec_m)


def _merge(parts, order: list[tuple[int, int]]):
    """One SimulationResult from several, run i taken from parts[order[i][0]] run
    order[i][1]."""
    from .controllers import Diagnostics
    from .sim import SimulationResult

    def pick(get):
        arrs = [get(parts[p])[j:j + 1] for p, j in order]
        return np.concatenate(arrs, axis=0)

    rec = all(p.poses is not None for p in parts)
    diag = Diagnostics(*(pick(lambda r, f=f: getattr(r.diagnostics, f))
                         for f in Diagnostics._fields)) if rec else None
    return SimulationResult(
        tuple(parts[p].scenarios[j] for p, j in order),
        np.array([parts[p].seeds[j] for p, j in order], dtype=np.int64), parts[0].t,
        pick(lambda r: r.poses) if rec else None, pick(lambda r: r.measured) if rec else None,
        diag, tuple(parts[p].metrics[j] for p, j in order))


def simulate_mixed(scen: Sequence[Scenario], seeds: Sequence[int] | None = None, *,
                   record: bool = True, progress: bool | None = None, **kinematic_options):
    """Simulate a batch whose scenarios may use either plant (the dispatch of
    :func:`clustersync.sim.simulate`); results in the given order.

    Parameters
    ----------
    scen : sequence of Scenario
    seeds : sequence of int, optional
    record, progress : see :func:`clustersync.sim.simulate`
    **kinematic_options
        Passed to the kinematic simulator (``parallel``, ``chunk_steps``).

    Returns
    -------
    SimulationResult
    """
    from .sim import compile_batch, simulate

    scen = list(scen)
    batch = compile_batch(scen, seeds)  # validates the whole batch, resolves the seeds
    phys = [i for i, s in enumerate(batch.scenarios) if s.plant == "mujoco"]
    kin = [i for i, s in enumerate(batch.scenarios) if s.plant != "mujoco"]
    sd = [int(x) for x in batch.seeds]
    parts, where = [], {}
    if phys:
        parts.append(simulate_physics([batch.scenarios[i] for i in phys], [sd[i] for i in phys],
                                      record=record, progress=progress))
        where |= {i: (len(parts) - 1, j) for j, i in enumerate(phys)}
    if not kin:
        return parts[0]
    parts.append(simulate([batch.scenarios[i] for i in kin], [sd[i] for i in kin],
                          record=record, progress=progress, **kinematic_options))
    where |= {i: (len(parts) - 1, j) for j, i in enumerate(kin)}
    return _merge(parts, [where[i] for i in range(len(scen))])


def real_time_factor(scenario: Scenario, duration: float = 20.0) -> dict[str, float]:
    """Measure the physics plant's speed on one scenario.

    Parameters
    ----------
    scenario : Scenario
        Run under physics for ``duration`` seconds (no recording).
    duration : float
        Simulated time (s).

    Returns
    -------
    dict
        ``simulated`` (s), ``wall`` (s), ``real_time_factor`` (simulated / wall),
        ``physics_steps_per_s``.
    """
    from .scenario import with_duration

    s = with_duration(replace(scenario, plant="mujoco"), duration)
    t0 = time.perf_counter()
    simulate_physics(s, record=False, progress=False)
    wall = time.perf_counter() - t0
    return {"simulated": duration, "wall": wall, "real_time_factor": duration / wall,
            "physics_steps_per_s": duration / s.physics.timestep / wall}


# ---------------------------------------------------------------------------------------
# rendering


def _top_camera(xy: np.ndarray, aspect: float = 1.0, pad: float = 0.35):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    centre = 0.5 * (lo + hi)
    half = 0.5 * max(hi[0] - lo[0], (hi[1] - lo[1]) * aspect)
    cam.lookat[:] = (centre[0], centre[1], 0.0)
    cam.distance = half / math.tan(math.radians(45.0 / 2)) * 1.02
    cam.azimuth = 90.0
    cam.elevation = -90.0
    return cam


def _add_line(scene, a, b, rgba, width=2.0) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                        np.zeros(9), np.asarray(rgba, dtype=np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, np.asarray(a, float),
                         np.asarray(b, float))
    scene.ngeom += 1


def render_frames(result, run: int = 0, *, fps: int = 20, speedup: float = 10.0,
                  size: int = 480):
    """Top-view frames of a run rendered by MuJoCo (a generator of (size, size, 3) uint8).

    The robots are posed from the recorded true poses at each frame's control instant;
    translucent discs mark the desired formation (exact IK of c_d), lines join the
    actual (dark) and desired (grey) formation.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
    fps : int
        Frames per second of the video.
    speedup : float
        Simulated seconds per video second.
    size : int
        Frame width and height (pixels).

    Yields
    ------
    ndarray of uint8, (size, size, 3)
    """
    from PIL import Image, ImageDraw

    from .io import check_run
    from .kinematics import cluster_inverse

    check_run(result, run)
    if result.poses is None or result.diagnostics is None:
        raise RangeError("result: time series were not recorded (simulate(record=False))")
    s = result.scenarios[run]
    robot = s.robot()
    P = result.poses[run]
    desired = cluster_inverse(result.diagnostics.c_d[run])[..., :2]
    world = PhysicsWorld(robot, P[0], s.physics, markers=True)
    m, d = world.model, world.data
    cam = _top_camera(np.concatenate([P[..., :2].reshape(-1, 2), desired.reshape(-1, 2)]))
    step = max(1, round(speedup / fps / result.dt))
    z = robot.wheel_radius
    with mujoco.Renderer(m, size, size) as renderer:
        for k in range(0, len(result.t), step):
            for i in range(world.n):
                a = world.qadr[i]
                x, y, q = P[k, i]
                d.qpos[a:a + 3] = (x, y, z)
                d.qpos[a + 3:a + 7] = (math.cos(q / 2), 0.0, 0.0, math.sin(q / 2))
                d.mocap_pos[world.mocap[i]] = (desired[k, i, 0], desired[k, i, 1], 0.001)
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            n = world.n
            for i in range(n):
                j = (i + 1) % n
                _add_line(renderer.scene, (*P[k, i, :2], 0.21), (*P[k, j, :2], 0.21),
                          (0.2, 0.2, 0.2, 1.0))
                _add_line(renderer.scene, (*desired[k, i], 0.2), (*desired[k, j], 0.2),
                          (0.5, 0.5, 0.5, 1.0))
                if n == 2:
                    break
            img = Image.fromarray(renderer.render())
            ImageDraw.Draw(img).text((8, 6), f"{s.name} (MuJoCo)  t = {result.t[k]:6.1f} s",
                                     fill=(0, 0, 0))
            yield np.asarray(img)


def _counted(frames, bar):
    """Yield ``frames``, ticking ``bar`` after each one and closing it at the end."""
    try:
        for f in frames:
            yield f
            bar.update(1)
    finally:
        bar.close()


def render_video(result, path_stem: str | Path, run: int = 0, *, fps: int = 20,
                 speedup: float = 10.0, size: int = 480, progress: bool | None = None) -> Path:
    """Write a headless MuJoCo top-view video of a run (MP4, GIF without ffmpeg).

    Parameters
    ----------
    result : SimulationResult
        Recorded result (any plant; the robots are drawn as the MuJoCo model).
    path_stem : str or Path
        Output path without suffix.
    run : int
    fps, speedup, size
        See :func:`render_frames`.
    progress : bool, optional
        Progress bar over the frames (on stderr; ~0.1 s a frame); default when stderr is
        a terminal.

    Returns
    -------
    Path
        The ``.mp4`` (or ``.gif``) written.

    Raises
    ------
    ClusterSyncError
        MuJoCo cannot open an OpenGL context (no EGL/OSMesa); the message says what to set.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    import sys

    from tqdm.auto import tqdm

    n_frames = len(range(0, len(result.t), max(1, round(speedup / fps / result.dt))))
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = tqdm(total=n_frames, desc="video", unit="frame", disable=not show, file=sys.stderr)
    frames = _counted(render_frames(result, run, fps=fps, speedup=speedup, size=size), bar)
    try:
        first = next(frames)
    except Exception as exc:  # GL context failures come in many types
        if isinstance(exc, ClusterSyncError):
            raise
        raise ClusterSyncError(
            f"video: MuJoCo could not render headless (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '')!r}): {exc}; set MUJOCO_GL=egl before mujoco "
            "is first imported (import clustersync.physics first), and install EGL (Debian: "
            "libegl1 libgl1-mesa-dri) or use MUJOCO_GL=osmesa with libosmesa6") from None
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
        have_ffmpeg = True
    except (ImportError, RuntimeError, OSError):
        have_ffmpeg = False
    if have_ffmpeg:
        path = stem.with_suffix(".mp4")
        writer = imageio_ffmpeg.write_frames(str(path), (size, size), fps=fps,
                                             codec="libx264", pix_fmt_out="yuv420p",
                                             macro_block_size=1, quality=7)
        writer.send(None)
        try:
            writer.send(np.ascontiguousarray(first))
            for f in frames:
                writer.send(np.ascontiguousarray(f))
        finally:
            writer.close()
        return path
    from PIL import Image

    path = stem.with_suffix(".gif")
    imgs = [Image.fromarray(first)] + [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=round(1000 / fps),
                 loop=0)
    return path
