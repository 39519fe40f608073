"""A MuJoCo world of n TurtleBot3s (:class:`PhysicsWorld`) and the open-loop check of one robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .._validate import positive
from ..angles import quaternion_to_yaw, yaw_to_quaternion
from ..errors import ClusterSyncError
from ..robots import RobotParams
from ..scenario import (
    PhysicsSpec,
)
from .model import build_mjcf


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
        quat = q[..., self._iq]  # MuJoCo order (w, x, y, z)
        out[..., 2] = quaternion_to_yaw(quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3])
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
            rot = np.array(yaw_to_quaternion(dq))  # MuJoCo order (w, x, y, z)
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
