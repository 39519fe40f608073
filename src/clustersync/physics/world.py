"""A MuJoCo world of n TurtleBot3s and the obstacles of a table (:class:`PhysicsWorld`), its
contact count (:class:`ContactStats`), and the open-loop check of one robot.

Contacts
    After every physics step the world reads MuJoCo's contact list (``data.contact``, the
    contacts of the configuration the step started from) and classifies each contact by
    geom → robot (its root body) or obstacle (its ``OB_ID``). Robot–floor contacts do not
    count. A pair (two robots, or a robot and an obstacle) that touches after not touching
    for more than :data:`EVENT_GAP` is a new *event* (a body pushed against another
    chatters in and out of MuJoCo's soft contact every few ms: one event); every step a
    pair touches is a *contact-step*. The check costs one ``count_nonzero`` per step while
    no pair touches (the floor is geom 0 and takes part in every other contact).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from .._validate import positive
from ..angles import quaternion_to_yaw, yaw_to_quaternion
from ..errors import ClusterSyncError
from ..obstacles import _EPS_T, OB_CIRCLE, OB_T0, OB_T1, OB_TREF, OB_VX, OB_VY, OB_X, OB_Y
from ..robots import RobotParams
from ..scenario import (
    PhysicsSpec,
)
from .model import (
    PARK_BEHIND,
    PARK_DEPTH,
    ObstacleBody,
    build_mjcf,
    check_obstacles,
    obstacle_layout,
)

#: Events kept in :attr:`ContactStats.events` (the counts go on beyond).
MAX_EVENTS = 1000

#: A pair that touches again within this time (s) of its last contact-step continues its
#: event (contact chatter, a bounce), after a longer gap it is a new one.
EVENT_GAP = 0.1


@dataclass(frozen=True)
class ContactStats:
    """Contacts of one physics run, from MuJoCo's contact list after every physics step.

    Labels are MJCF names: ``robot{i}`` (1-based, as the scenario numbers robots) and
    ``obstacle{k}`` (k = ``OB_ID`` + 1, the order of the scenario's ``[[obstacles]]``).

    Attributes
    ----------
    robot_robot, robot_obstacle : int
        Touching events: a pair touching after more than :data:`EVENT_GAP` apart.
    steps_robot_robot, steps_robot_obstacle : int
        Contact-steps: (pair, physics step) with the pair touching.
    first_time : float
        Time (s) of the physics step of the first event; NaN without contact.
    first_pair : (str, str) or None
        Its pair, e.g. ``("robot1", "obstacle2")``.
    events : tuple of (float, str, str)
        (time s, label, label) of the first :data:`MAX_EVENTS` events.
    """

    robot_robot: int = 0
    robot_obstacle: int = 0
    steps_robot_robot: int = 0
    steps_robot_obstacle: int = 0
    first_time: float = math.nan
    first_pair: tuple[str, str] | None = None
    events: tuple[tuple[float, str, str], ...] = ()

    @property
    def total(self) -> int:
        """Every event, robot–robot and robot–obstacle."""
        return self.robot_robot + self.robot_obstacle

    def as_dict(self) -> dict:
        """The counts, the first time (None without contact) and pair, as plain values.

        Returns
        -------
        dict
            ``contacts_robot_robot``, ``contacts_robot_obstacle``,
            ``contact_steps_robot_robot``, ``contact_steps_robot_obstacle``,
            ``first_contact_time``, ``first_contact_pair`` (JSON-ready).
        """
        return {"contacts_robot_robot": self.robot_robot,
                "contacts_robot_obstacle": self.robot_obstacle,
                "contact_steps_robot_robot": self.steps_robot_robot,
                "contact_steps_robot_obstacle": self.steps_robot_obstacle,
                "first_contact_time": None if math.isnan(self.first_time) else self.first_time,
                "first_contact_pair": None if self.first_pair is None else list(self.first_pair)}


def obstacle_track(table: np.ndarray, bodies: Sequence[ObstacleBody], times) -> np.ndarray:
    """Where the mocap bodies of moving obstacles stand at the given times.

    Parameters
    ----------
    table : ndarray, shape (R, OB_COLS)
        Obstacle rows (:func:`~clustersync.physics.model.check_obstacles`).
    bodies : sequence of ObstacleBody
        The obstacles (their ``rows`` index ``table``).
    times : array_like, shape (S,)
        Times (s).

    Returns
    -------
    ndarray, shape (S, len(bodies), 3)
        Body positions (m): a circle's centre as :func:`clustersync.obstacles.row_state`
        gives it (the first row of the obstacle that holds), a wall's point; where no row
        holds, parked out of reach (a circle :data:`PARK_DEPTH` below the floor, a wall
        :data:`PARK_BEHIND` behind its line).
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    out = np.zeros((t.size, len(bodies), 3))
    for k, ob in enumerate(bodies):
        rows = table[ob.rows]
        live = ((rows[:, OB_T0] - _EPS_T <= t[:, None]) & (t[:, None] < rows[:, OB_T1] - _EPS_T))
        r = rows[live.argmax(axis=1)]  # (S, OB_COLS): the first row that holds
        held = live.any(axis=1)
        if ob.kind == OB_CIRCLE:
            dt = t - r[:, OB_TREF]  # the same arithmetic as row_state
            x, y = r[:, OB_X] + r[:, OB_VX] * dt, r[:, OB_Y] + r[:, OB_VY] * dt
            park = (rows[0, OB_X], rows[0, OB_Y], -PARK_DEPTH)
        else:
            x, y = r[:, OB_X], r[:, OB_Y]
            park = (rows[0, OB_X] - PARK_BEHIND * rows[0, OB_VX],
                    rows[0, OB_Y] - PARK_BEHIND * rows[0, OB_VY], 0.0)
        out[:, k, 0] = np.where(held, x, park[0])
        out[:, k, 1] = np.where(held, y, park[1])
        out[:, k, 2] = np.where(held, 0.0, park[2])
    return out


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
    obstacles : array_like, shape (R, OB_COLS), optional
        Obstacle table (:mod:`clustersync.obstacles`): static circles and walls become
        fixed geoms, moving ones mocap bodies placed before every physics step at the
        world's time (see :mod:`clustersync.physics.model`).

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    n : int
        Robots.
    h : float
        Physics step (s).
    steps : int
        Physics steps taken; the world's time is ``steps * h`` (:attr:`time`).
    obstacles : ndarray, shape (R, OB_COLS)
        The obstacle table (padding rows dropped).
    moving : tuple of ObstacleBody
        The obstacles that are mocap bodies.
    """

    def __init__(self, robot: RobotParams, poses, physics: PhysicsSpec | None = None, *,
                 limits: bool = True, markers: bool = False, obstacles=None) -> None:
        self.robot = robot
        self.physics = PhysicsSpec() if physics is None else physics
        self.obstacles = check_obstacles(obstacles)
        self.xml = build_mjcf(robot, poses, self.physics, limits=limits, markers=markers,
                              obstacles=self.obstacles)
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
        self._ordered = bool(np.array_equal(self._act_flat, np.arange(m.nu)))
        self.steps = 0
        self._obstacle_setup()
        self._contact_setup()
        self._place_obstacles(0.0)
        mujoco.mj_forward(m, self.data)

    def _obstacle_setup(self) -> None:
        m = self.model
        self.layout = obstacle_layout(self.obstacles)
        self.moving = tuple(ob for ob in self.layout if ob.moving)
        self._mocap_ids = np.array([m.body_mocapid[mujoco.mj_name2id(
            m, mujoco.mjtObj.mjOBJ_BODY, ob.name)] for ob in self.moving], dtype=int)
        ids = self._mocap_ids  # consecutive (declared together): a slice writes faster
        self._mocap_at = (slice(int(ids[0]), int(ids[-1]) + 1) if ids.size and
                          np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)) else ids)

    def _contact_setup(self) -> None:
        """The pair code of every geom pair: 0 (not counted), 1 + i n + j for robots
        i < j, 1 + n² + i m + k for robot i and obstacle k (0-based, m obstacle numbers)."""
        m, n = self.model, self.n
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor") != 0:
            raise AssertionError("the floor must be geom 0")  # pragma: no cover
        robot_of = np.full(m.ngeom, -1)
        root = m.body_rootid[m.geom_bodyid]
        for i in range(n):
            robot_of[root == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                               f"robot{i + 1}")] = i
        obst_of = np.full(m.ngeom, -1)
        for ob in self.layout:
            obst_of[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, ob.name)] = ob.ident
        self._n_obst = 1 + max((ob.ident for ob in self.layout), default=-1)
        a, b = robot_of[:, None], robot_of[None, :]
        code = np.where((a >= 0) & (b >= 0) & (a != b),
                        1 + np.minimum(a, b) * n + np.maximum(a, b), 0)
        ro = (a >= 0) & (obst_of[None, :] >= 0)
        code = np.where(ro, 1 + n * n + a * self._n_obst + obst_of[None, :], code)
        code = np.where(ro.T, code.T, code)
        self._code = code.astype(np.int32)
        self._last: dict[int, float] = {}  # pair code → time of its last contact-step
        self._counts = [0, 0, 0, 0]  # events rr, ro; contact-steps rr, ro
        self._first: tuple[float, tuple[str, str]] | None = None
        self._events: list[tuple[float, str, str]] = []

    def _labels(self, code: int) -> tuple[str, str]:
        n, c = self.n, code - 1
        if c < n * n:
            return f"robot{c // n + 1}", f"robot{c % n + 1}"
        c -= n * n
        return f"robot{c // self._n_obst + 1}", f"obstacle{c % self._n_obst + 1}"

    def _note_contacts(self, geoms: np.ndarray, t: float) -> None:
        codes = self._code[geoms[:, 0], geoms[:, 1]]
        rr = self.n * self.n
        for c in np.unique(codes[codes > 0]).tolist():
            kind = 0 if c <= rr else 1
            self._counts[2 + kind] += 1
            last = self._last.get(c, -math.inf)
            self._last[c] = t
            if t - last <= EVENT_GAP + 1e-9:
                continue
            self._counts[kind] += 1
            pair = self._labels(c)
            if self._first is None:
                self._first = (t, pair)
            if len(self._events) < MAX_EVENTS:
                self._events.append((t, *pair))

    def _after_step(self, t: float) -> None:
        """Count the contacts of the step that started at ``t``."""
        g = self.data.contact.geom
        if np.count_nonzero(g) > g.shape[0]:  # a contact without the floor (geom 0)
            self._note_contacts(g, t)

    def contact_stats(self) -> ContactStats:
        """The contacts counted so far.

        Returns
        -------
        ContactStats
        """
        first_t, first_pair = self._first if self._first is not None else (math.nan, None)
        return ContactStats(*self._counts, first_t, first_pair, tuple(self._events))

    def _place_obstacles(self, t: float) -> None:
        if self._mocap_ids.size:
            self.data.mocap_pos[self._mocap_at] = obstacle_track(
                self.obstacles, self.moving, [t])[0]

    @property
    def time(self) -> float:
        """The world's time (s): physics steps taken × step."""
        return self.steps * self.h

    def obstacle_positions(self) -> np.ndarray:
        """Positions of the moving obstacles' bodies in the last computed state.

        After :meth:`step` these are where the last step's collisions saw them (at the
        time that step started).

        Returns
        -------
        ndarray, shape (m, 3)
            One row (m) per moving obstacle, in the order of :attr:`moving`.
        """
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, ob.name)
               for ob in self.moving]
        return self.data.xpos[ids].copy()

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
        """Advance ``nstep`` physics steps, placing the moving obstacles before each and
        counting contacts after it."""
        for _ in range(nstep):
            t = self.time
            self._place_obstacles(t)
            mujoco.mj_step(self.model, self.data)
            self._after_step(t)
            self.steps += 1

    def drive(self, controls: np.ndarray, qbuf: np.ndarray | None = None) -> None:
        """One physics step per row of ``controls``, as :meth:`step`.

        Parameters
        ----------
        controls : ndarray, shape (S, 2n)
            Wheel-speed targets per step, in actuator order (ω_R, ω_L of robot 1, …) (rad/s).
        qbuf : ndarray, shape (S, nq), optional
            Receives ``qpos`` after each step.
        """
        m, d = self.model, self.data
        ctrl, qpos, act = d.ctrl, d.qpos, self._act_flat
        step, after = mujoco.mj_step, self._after_step
        S = controls.shape[0]
        t = (self.steps + np.arange(S)) * self.h
        track = obstacle_track(self.obstacles, self.moving, t) if self._mocap_ids.size \
            else None
        mocap, at, times = d.mocap_pos, self._mocap_at, t.tolist()
        for j in range(S):
            if self._ordered:
                ctrl[:] = controls[j]
            else:  # pragma: no cover - build_mjcf declares the actuators in order
                ctrl[act] = controls[j]
            if track is not None:
                mocap[at] = track[j]
            step(m, d)
            after(times[j])
            if qbuf is not None:
                qbuf[j] = qpos
        self.steps += S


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
