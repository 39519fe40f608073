"""Virtual TurtleBot3s on DDS: the simulator's plant behind ROS 2 topics.

:class:`VirtualRobots` stands in for the robots and their motion-capture system, so the
whole bridge loop runs on one machine. Per robot it subscribes to ``/<ns>/cmd_vel``
(``geometry_msgs/Twist``, or ``TwistStamped`` with ``ros.twist_stamped``) and publishes
``geometry_msgs/PoseStamped`` on ``/<ns>/pose`` and/or ``nav_msgs/Odometry`` on
``/<ns>/odom`` at the capture rate, starting from :meth:`Scenario.initial_poses`.

The plant and the sensing are the simulator's own compiled kernels (``clustersync.engine``:
exact unicycle arcs under zero-order hold, the robot's wheel-speed limits, the first-order
motor lag, command delay, blocked robot / wheel slip / drift disturbances; motion-capture
noise, latency and dropouts with the scenario's seed), stepped once per capture period with
the latest command received (kicks are applied here, at their time). A dropped capture
sample is not published, as a real motion-capture system would not.

Command timeout: like the TurtleBot3's OpenCR firmware, a robot whose latest ``cmd_vel``
is older than :data:`COMMAND_TIMEOUT_S` = 0.5 s (``CONTROL_MOTOR_TIMEOUT`` = 500 ms in the
firmware's ``turtlebot3_core`` configuration; spec ``controller.md`` §3.2) gets a zero
command, so a bridge that dies (SIGKILL, power loss) leaves the robots standing, not
driving at its last command.

Fault injection for tests: stop publishing one robot's pose for an interval (``holds``),
publish one NaN pose (``nans``), one pose displaced by a teleport jump (``teleports``), or
every pose from some time on displaced (``offsets``: a persistent motion-capture offset).

Clocks. Fault injections (``holds``, ``nans``, ``teleports``, ``offsets``) are timed in
seconds since the virtual robots started. The scenario's **disturbances** (kicks, blocked
robots, slip, drift) are timed on the bridge's **control clock**: from the first command
received (the bridge publishes its first command at control time 0; it arrives within one
capture period), so a kick at 60 s lands at 60 s of control, as in the simulation. Before
the first command no disturbance acts.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from .. import engine as E
from ..controllers import make_workspace
from ..errors import ClusterSyncError
from ..scenario import Scenario
from . import messages as msg
from .bridge import bridge_topics
from .dds import COMMAND_QOS, SENSOR_QOS, dds_topic, open_participant, resolve_domain_id

__all__ = ["COMMAND_TIMEOUT_S", "VirtualRobots"]

_NS = 1_000_000_000
#: A robot's command expires after this long without cmd_vel (s): the TurtleBot3 OpenCR
#: firmware's CONTROL_MOTOR_TIMEOUT (500 ms), spec controller.md §3.2.
COMMAND_TIMEOUT_S = 0.5
_PUBLISH = ("pose", "odometry", "both")


def _robot_index(r: int, n: int, what: str) -> int:
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= n:
        raise ClusterSyncError(f"{what}: expected a robot number in [1, {n}], got {r!r}")
    return int(r) - 1


class VirtualRobots:
    """Simulated robots and motion capture behind ROS 2 topics (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Robots (model, count, start), ``[sensing]``, ``[actuation]``, disturbances and the
        ``[ros]`` names. Stepped at ``sensing.capture_rate_hz`` (default the control rate).
    robots : sequence of int, optional
        Robot numbers (1-based) to serve; default all. The others are left to someone else
        (another process, a Fast DDS peer).
    publish : {"pose", "odometry", "both"}, optional
        What to publish; default what the bridge reads (``ros.input``).
    holds : sequence of (robot, start, end)
        Do not publish that robot's pose (or odometry) for start ≤ t < end (s).
    nans : sequence of (robot, time)
        Publish one pose with x = NaN at the first sample at or after ``time``.
    teleports : sequence of (robot, time, dx, dy)
        Publish one pose displaced by (dx, dy) m (a glitch; the robot does not move).
    offsets : sequence of (robot, time, dx, dy)
        Publish every pose from ``time`` on displaced by (dx, dy) m (a persistent
        motion-capture offset; the robot does not move).
    interface, peers, dds_config
        Network, as for :class:`~clustersync.hardware.bridge.Bridge` (default loopback).
    participant : DomainParticipant, optional
        Use this participant (tests).
    echo : callable, optional
        Status lines (default stderr); None silences.
    command_timeout : float
        Seconds after which a robot's latest command expires (default
        :data:`COMMAND_TIMEOUT_S`, the firmware's).

    Raises
    ------
    ClusterSyncError
        Bad robot numbers or options, or a command delay that is not a multiple of the
        capture period.
    """

    def __init__(self, scenario: Scenario, *, robots: Sequence[int] | None = None,
                 publish: str | None = None, holds=(), nans=(), teleports=(), offsets=(),
                 interface: str | None = None, peers=(), participant=None,
                 echo: Callable[[str], None] | None = lambda s: print(s, file=sys.stderr,
                                                                      flush=True),
                 dds_config: str | None = None,
                 command_timeout: float = COMMAND_TIMEOUT_S) -> None:
        from cyclonedds.core import GuardCondition, WaitSet
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from ..batch import compile_batch, new_state

        n = scenario.robots.count
        self.scenario = scenario
        self.n = n
        self.echo = echo
        self.served = sorted({_robot_index(r, n, "robots") for r in
                              (robots if robots is not None else range(1, n + 1))})
        publish = publish or ("pose" if scenario.ros.input == "pose" else "odometry")
        if publish not in _PUBLISH:
            raise ClusterSyncError(f"publish: expected one of {', '.join(_PUBLISH)}, got "
                                   f"{publish!r}")
        self.publish = publish
        self.holds = [(_robot_index(r, n, "hold"), float(a), float(b)) for r, a, b in holds]
        for _, a, b in self.holds:
            if not b > a:
                raise ClusterSyncError(f"hold: expected START < END, got {a:g}, {b:g}")
        self.nans = [[_robot_index(r, n, "nan"), float(t), False] for r, t in nans]
        self.teleports = [[_robot_index(r, n, "teleport"), float(t), float(dx), float(dy),
                           False] for r, t, dx, dy in teleports]
        self.offsets = [(_robot_index(r, n, "offset"), float(t), float(dx), float(dy))
                        for r, t, dx, dy in offsets]
        if not command_timeout > 0:
            raise ClusterSyncError(f"command_timeout: expected seconds > 0, got "
                                   f"{command_timeout!r}")
        self.command_timeout_ns = round(command_timeout * _NS)
        # the simulator's tables, stepped at the capture rate (one sample per step)
        rate = scenario.sensing.capture_rate_hz or scenario.controller.rate_hz
        if rate > 1000:
            raise ClusterSyncError(f"sensing.capture_rate_hz: the virtual robots step at the "
                                   f"capture rate, at most 1000 Hz here, got {rate:g}")
        plant_s = replace(scenario, controller=replace(scenario.controller, rate_hz=rate),
                          sensing=replace(scenario.sensing, capture_rate_hz=None))
        try:
            self._batch = compile_batch([plant_s])
        except ClusterSyncError as exc:
            raise ClusterSyncError(f"virtual robots (stepped at the capture rate {rate:g} Hz):"
                                   f" {exc}") from None
        self._st, _ = new_state(self._batch, 1)
        # no controller runs here: its heading cache stays NaN, the plant computes the same
        self._ws = make_workspace(int(self._st.poses.shape[1]))
        self.dt = self._batch.dt
        # the disturbance table, timed on the bridge's control clock: inactive (start = ∞)
        # until the first command, then shifted by that step's time
        self._dists_control = self._batch.dists[0].copy()
        self._batch.dists[0, :, 2] = np.inf
        self.control_k0: int | None = None  # the step at which the first command arrived
        self.period_ns = round(_NS / rate)
        self.topics = bridge_topics(scenario)
        self.domain_id = resolve_domain_id(scenario.ros.domain_id)
        self.participant = participant if participant is not None else open_participant(
            self.domain_id, interface, peers, dds_config=dds_config)
        p = self.participant
        ros = scenario.ros
        cmd_type = msg.TwistStamped if ros.twist_stamped else msg.Twist
        self._cmd_readers = {i: DataReader(p, Topic(p, dds_topic(self.topics["cmd"][i]),
                                                    cmd_type), qos=COMMAND_QOS.reader())
                             for i in self.served}
        self._pose_writers = {}
        self._odom_writers = {}
        if publish in ("pose", "both"):
            self._pose_writers = {i: DataWriter(p, Topic(p, dds_topic(self.topics["pose"][i]),
                                                         msg.PoseStamped),
                                                qos=SENSOR_QOS.writer()) for i in self.served}
        if publish in ("odometry", "both"):
            self._odom_writers = {i: DataWriter(p, Topic(p, dds_topic(self.topics["odom"][i]),
                                                         msg.Odometry),
                                                qos=SENSOR_QOS.writer()) for i in self.served}
        self._waitset = WaitSet(p)
        self._guard = GuardCondition(p)
        self._waitset.attach(self._guard)
        self._stop = threading.Event()
        self.commands = np.zeros((n, 2))
        self.command_ns = [None] * n  # monotonic reception time of each robot's command
        self.command_timeouts = [0] * n  # commands expired (episodes)
        self.commands_received = [0] * n
        self.commands_rejected = 0
        self.published = [0] * n
        self.steps = 0

    # -- loop -----------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Ask :meth:`run` to return (thread- and signal-safe)."""
        self._stop.set()
        self._guard.set(True)

    def take_commands(self, now_ns: int | None = None) -> None:
        """Take the pending commands; expire those older than the command timeout.

        Parameters
        ----------
        now_ns : int, optional
            Monotonic time (ns) of reception (default now; a stepped clock in lockstep
            runs).
        """
        self._drain(now_ns)

    def _drain(self, now_ns: int | None = None) -> None:
        """Take the pending commands; expire those older than the command timeout."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        stamped = self.scenario.ros.twist_stamped
        for i, reader in self._cmd_readers.items():
            for s in reader.take(N=64):
                if not s.sample_info.valid_data:
                    continue
                tw = s.twist if stamped else s
                v, w = float(tw.linear.x), float(tw.angular.z)
                if math.isfinite(v) and math.isfinite(w):
                    self.commands[i] = (v, w)
                    self.command_ns[i] = now
                    self.commands_received[i] += 1
                else:
                    self.commands_rejected += 1
            last = self.command_ns[i]
            if last is not None and now - last > self.command_timeout_ns:
                if np.any(self.commands[i] != 0):
                    self.command_timeouts[i] += 1
                    if self.echo is not None:
                        self.echo(f"virtual robots: no cmd_vel for robot {i + 1} in "
                                  f"{self.command_timeout_ns / 1e6:.0f} ms: stopping it")
                self.commands[i] = 0.0
        if self.control_k0 is None and any(c is not None for c in self.command_ns):
            self.control_k0 = self.steps
            shifted = self._dists_control.copy()
            shifted[:, 2:4] += self.steps * self.dt  # control time 0 = this step
            self._batch.dists[0] = shifted

    def _held(self, i: int, t: float) -> bool:
        return any(r == i and a <= t < b for r, a, b in self.holds)

    def _publish(self, t: float, wall_ns: int) -> None:
        st = self._st
        frame = self.scenario.ros.frame_id
        stamp = wall_ns - round(self.scenario.sensing.latency * _NS)
        rw, b = self._batch.plant[0, E.P_RW], self._batch.plant[0, E.P_B]
        for i in self.served:
            x, y, q = (float(a) for a in st.measured[0, i])
            if not math.isfinite(x) or self._held(i, t):
                continue  # capture sample dropped, or publication held
            for f in self.nans:
                if f[0] == i and not f[2] and t >= f[1]:
                    f[2] = True
                    x = math.nan
            for f in self.teleports:
                if f[0] == i and not f[4] and t >= f[1]:
                    f[4] = True
                    x, y = x + f[2], y + f[3]
            for r, t_off, dx, dy in self.offsets:
                if r == i and t >= t_off:
                    x, y = x + dx, y + dy
            if i in self._pose_writers:
                self._pose_writers[i].write(msg.pose_stamped(x, y, q, stamp, frame))
            if i in self._odom_writers:
                wr, wl = st.wheels[0, i]
                v, w = 0.5 * rw * (wr + wl), rw * (wr - wl) / b
                self._odom_writers[i].write(msg.odometry(
                    x, y, q, float(v), float(w), stamp, frame,
                    f"{self.scenario.ros.robot_namespaces(self.n)[i]}/base_footprint"))
            self.published[i] += 1

    def step(self, k: int, wall_ns: int) -> None:
        """Sample, publish, apply the latest commands and advance the plant by one period."""
        self.sample(k, wall_ns)
        self.advance(k)

    def control_time(self, k: int) -> float | None:
        """Seconds of the bridge's control clock at step ``k`` (None before the first
        command arrived)."""
        return None if self.control_k0 is None else (k - self.control_k0) * self.dt

    def sample(self, k: int, wall_ns: int) -> None:
        """First half of :meth:`step`: apply the kicks due, capture and publish."""
        b = self._batch
        st = self._st
        t = k * self.dt
        # the engine's kick stage on the table shifted to the control clock (times are inf
        # until the first command arrives), so a kick lands as in a simulation
        E.apply_kicks(st.poses, 0, t, b.dt, b.dists[0])
        st.measured[0] = np.nan  # rows still NaN after the capture were dropped
        E.capture(st, 0, k, b.dt, b.dt / b.n_sub[0], b.n_sub[0], b.sensing[0], b.keys[0])
        self._publish(t, wall_ns)

    def advance(self, k: int) -> None:
        """Second half of :meth:`step`: apply the latest commands, advance the plant."""
        b = self._batch
        st = self._st
        st.cmd[0] = self.commands
        # keep the history always: the capture of the control clock may start behind
        E.plant_step(st, 0, k, b.dt, b.n_sub[0], b.plant[0], b.dists[0], b.delay[0],
                     self._ws, True)
        self.steps += 1

    def run(self, duration: float | None = None) -> dict[str, object]:
        """Serve until ``duration`` seconds have passed (None = until :meth:`request_stop`).

        Returns
        -------
        dict
            Steps, commands received and poses published per robot, rejected commands.
        """
        served = ", ".join(self.topics["cmd"][i] for i in self.served)
        if self.echo is not None:
            self.echo(f"virtual robots: {len(self.served)} {self.scenario.robots.model} at "
                      f"{1e9 / self.period_ns:g} Hz on domain {self.domain_id}; commands from "
                      f"{served}")
        T = self.period_ns
        k_end = math.inf if duration is None else math.floor(duration * _NS / T + 1e-9)
        t0 = time.monotonic_ns()
        k = 0
        while k <= k_end and not self._stop.is_set():
            deadline = t0 + k * T
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:  # commands are taken at the step: no wake-up per message
                self._waitset.wait(remaining)  # returns early only on request_stop
            if self._stop.is_set():
                break
            self._drain()
            late = time.monotonic_ns() - deadline
            if late >= T:  # fell behind: simulate the lost steps without publishing
                for _ in range(int(late // T)):
                    if k >= k_end:
                        break
                    self.advance(k)
                    k += 1
            self.step(k, time.time_ns())
            k += 1
        return self.summary()

    def summary(self) -> dict[str, object]:
        """Counts so far."""
        return {"steps": self.steps, "commands_received": list(self.commands_received),
                "commands_rejected": self.commands_rejected,
                "command_timeouts": list(self.command_timeouts),
                "control_started_at_step": self.control_k0,
                "published": list(self.published),
                "final_poses": self._st.poses[0].tolist()}
