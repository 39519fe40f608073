"""The ROS 2 bridge: the scenario's controller driving robots over DDS, with safety checks.

:class:`Bridge` reads each robot's pose (``geometry_msgs/PoseStamped`` from a motion-capture
driver on ``/<ns>/pose``, or ``nav_msgs/Odometry`` on ``/<ns>/odom``, per ``[ros]``), runs
:func:`clustersync.controllers.controller_step` at ``controller.rate_hz`` against the
desired trajectory (its clock starts when control starts) and publishes
``geometry_msgs/Twist`` (or ``TwistStamped``) on ``/<ns>/cmd_vel``. No ROS installation is
needed: the messages are spoken on the wire with Cyclone DDS (:mod:`.messages`, :mod:`.dds`).

The decisions live in :class:`ControlCore`, which has no DDS in it (deterministic, tested
with synthetic poses and times); :class:`Bridge` adds the DDS readers and writers, the
periodic loop and its timing.

Safety (every rule below stops **every** robot with a zero Twist, published every period
while it holds; control resumes by itself when the cause is gone, restarting the controller
from the current poses while the trajectory clock keeps running):

* **saturation** — every command is saturated to the robot's limits (v, ω, wheel speeds),
  whatever ``controller.saturation`` says (``"none"`` falls back to curvature scaling), and a
  non-finite command stops the team;
* **watchdog** — the latest accepted pose of some robot is older than
  ``ros.watchdog_periods`` control periods (reception time on this computer, so the robots'
  clocks do not matter);
* **bad poses** — NaN/inf poses are rejected and counted; they do not refresh the watchdog;
* **jumps** — see *The jump rule* below: a robot whose pose jumps stops the team until its
  pose is consistent again;
* **singular formation** — :func:`clustersync.conditioning.formation_conditioning` reports the
  measured formation near-singular (outside the operational limits);
* **e-stop** — ``std_msgs/Bool`` true on ``ros.estop_topic`` stops until false arrives;
* **safety filter** (``[safety] enabled = true``) — see *The safety filter* below: a period
  whose filter QP is infeasible, or a robot that stalled, stops the team;
* **shutdown** — :meth:`Bridge.shutdown` (called on SIGINT/SIGTERM and on any error)
  publishes zero commands to every robot several times and waits for the acknowledgements.

The jump rule
-------------
Let g = ``ros.max_jump`` + v_max × min(Δt, W), with Δt the time since the robot's last
accepted pose and W the watchdog time (``ros.watchdog_periods`` control periods): the
farthest a robot can really move between two samples, since a robot without fresh poses
has the whole team stopped after W. (The elapsed time is capped at W: an uncapped gate
grows with the time spent rejecting, and a persistent 2 m offset used to be accepted after
6.8 s.)

1. A pose farther than g from the robot's last accepted pose is a **jump**: rejected,
   counted (``rejected_jump``), and the robot is *suspect*: every robot gets zero commands
   from the next period on (stop cause ``"jump"``).
2. While suspect, a sample within g of the last accepted pose is accepted (the glitch is
   over); one farther is rejected. The robot is **consistent again**, and the stop clears
   by itself, once its samples have been within g of the last accepted pose without
   interruption for :data:`JUMP_HOLD_S` (0.25 s).
3. A robot whose samples stay at the new place instead (within :data:`JUMP_STEADY_M`,
   0.05 m, of each other for at least :data:`JUMP_HOLD_S`) is never accepted by a rule: a
   stopped robot cannot have moved there. Only an **operator** can confirm it, by cycling
   the e-stop (``true`` then ``false`` on ``ros.estop_topic``) after it has been steady;
   the release then takes the new pose as the robot's pose. A release while the new pose
   is not yet steady confirms nothing (the event log says why).

Control resumes, with the controller restarted at the current poses, only when no robot is
suspect (and no other stop holds). A robot suspect at start-up refuses the start.

The safety filter
-----------------
With ``[safety] enabled = true`` every period filters the controller's raw command through
:func:`clustersync.safety.safety_filter` (the simulator's kernel, with the scenario's
obstacles, the robot model, ``safety.lookahead``, ``margin``, ``gamma``, the robot radius and
a stall clock per robot kept by the bridge, advanced by the control period) **before** the
saturation: controller → filter → saturation, the order of
:func:`clustersync.engine.sense_and_control`, so the commands sent are the simulator's for
the same poses. Only static obstacles (walls, circles without velocity or path): a moving
one refuses the bridge at construction, naming ``obstacles.N`` (the bridge has no tracker
for it). Two stop causes, with the watchdog's semantics (zero commands to every robot from
this period on, one event naming the robots, resume by itself with the controller restarted
at the current poses once the cause is gone):

* **infeasible** — no command meets every constraint at the measured poses (a robot deep
  inside its safe distance, e.g. after an accepted pose glitch); it clears in the first
  period the filter has a safe command again;
* **stalled** — a robot's nominal command asked for motion while the filter let it make no
  progress for ``safety.stall_time`` (a deadlock, or a robot driven into a wall); while
  stopped, each period the controller is restarted at the current poses and filtered with a
  fresh stall clock, and the stop clears once every stalled robot would make progress (the
  desired trajectory moved on).

The filter runs (and judges these causes) only while the controller runs, i.e. not while a
watchdog, jump, singular or e-stop stop holds. Start-up refuses a measured start at which
the filter has no safe command.

Start-up (:meth:`Bridge.wait_for_robots`) refuses to start, with a
:class:`~clustersync.errors.ClusterSyncError` naming the problem and the robots, unless
every robot's pose arrives within ``ros.startup_timeout``, the measured formation is not
singular, the measured robots match their labels (the assignment test of spec
``formations.md`` §3, :func:`clustersync.hardware.labels.label_assignment` against the
scenario's start: a rigid fit without reflection, then the optimal assignment must be the
identity by a margin; this refuses swaps, cyclic relabels and mirror images for any n), a
triangle with the paper's unsigned β (``controller.signed_beta = false``) is in
counter-clockwise order, and the measured start and the desired trajectory are within the
operational limits.

Logging: an optional ``logger`` (duck-typed; e.g. the rosbag2 writer of
``clustersync.hardware.bag``) gets ``pose(t_ns, robot_index, x, y, yaw)`` for every
accepted pose, ``command(t_ns, robot_index, v, omega)`` for every command sent (or computed,
with ``dry_run``), ``internals(t_ns, diagnostics)`` (the controller's
:class:`~clustersync.controllers.Diagnostics` of the step, no batch axes) when the
controller ran, ``event(t_ns, text)`` for safety events and ``close()`` at the end.
``t_ns`` is wall-clock time (ns since the epoch, as ROS stamps), ``robot_index`` is 0-based
in the scenario's robot order.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..controllers import Diagnostics
from ..errors import ClusterSyncError
from ..scenario import Scenario
from . import messages as msg
from .control import JUMP_HOLD_S, JUMP_STEADY_M, BridgeCounters, ControlCore, StepOutput
from .dds import (
    COMMAND_QOS,
    ESTOP_QOS,
    SENSOR_QOS,
    dds_topic,
    open_participant,
    resolve_domain_id,
    ros_topic,
)

__all__ = ["JUMP_HOLD_S", "JUMP_STEADY_M", "Bridge", "BridgeCounters", "BridgeStats",
           "ControlCore", "StepOutput", "TopicError", "bridge_topics", "enable_realtime"]

_NS = 1_000_000_000


class TopicError(ClusterSyncError):
    """A ``[ros]`` topic setting the bridge cannot use (e.g. one topic for every robot)."""


def check_topics(s: Scenario) -> None:
    """Refuse a per-robot topic that is absolute, so that every robot would share it.

    Parameters
    ----------
    s : Scenario

    Raises
    ------
    TopicError
        ``ros.pose_topic``, ``ros.odom_topic`` or ``ros.cmd_topic`` starts with ``/`` while
        the scenario has n ≥ 2 robots (all would publish or read the one topic).
    """
    n = s.robots.count
    for name in ("pose_topic", "odom_topic", "cmd_topic"):
        topic = getattr(s.ros, name)
        if n >= 2 and topic.startswith("/"):
            raise TopicError(f"ros.{name}: {topic!r} is absolute, so all {n} robots would "
                             f"share it; give a name relative to the robot namespaces, e.g. "
                             f"{topic.strip('/').rsplit('/', 1)[-1]!r}")


def bridge_topics(s: Scenario) -> dict[str, list[str] | str]:
    """The ROS 2 topics of a scenario's bridge.

    Parameters
    ----------
    s : Scenario

    Returns
    -------
    dict
        ``"input"`` (one per robot: pose or odometry topic, per ``ros.input``), ``"pose"``,
        ``"odom"``, ``"cmd"`` (lists, one per robot) and ``"estop"`` (str).

    Raises
    ------
    TopicError
        See :func:`check_topics`.
    """
    ros = s.ros
    check_topics(s)
    ns = ros.robot_namespaces(s.robots.count)
    pose = [ros_topic(x, ros.pose_topic) for x in ns]
    odom = [ros_topic(x, ros.odom_topic) for x in ns]
    return {"input": pose if ros.input == "pose" else odom, "pose": pose, "odom": odom,
            "cmd": [ros_topic(x, ros.cmd_topic) for x in ns],
            "estop": ros_topic("", ros.estop_topic)}


def enable_realtime(priority: int = 50) -> str | None:
    """Put this process under the SCHED_FIFO real-time policy (Linux, needs CAP_SYS_NICE).

    Call it before the DDS participant exists, so that Cyclone DDS's receive threads
    inherit the policy. On a loaded computer it removes most missed periods.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority, 1 (lowest) … 99.

    Returns
    -------
    str or None
        None on success, else why it was not possible (the process keeps its policy).
    """
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, OSError, ValueError) as exc:
        return f"SCHED_FIFO unavailable ({exc}); running with the default scheduler"
    return None


# ---------------------------------------------------------------------------------------
# the DDS node


class _SafeLogger:
    """Forward to the user's logger; if it raises, report once and stop logging (a broken
    log must not take the robots' control loop down with it)."""

    def __init__(self, logger, say: Callable[[str], None]) -> None:
        self._logger = logger
        self._say = say

    def _call(self, name: str, *args) -> None:
        if self._logger is None:
            return
        try:
            getattr(self._logger, name)(*args)
        except Exception as exc:  # any logger failure
            self._logger = None
            self._say(f"logger failed ({type(exc).__name__}: {exc}); logging stopped, "
                      "control continues")

    def pose(self, *a):
        self._call("pose", *a)

    def command(self, *a):
        self._call("command", *a)

    def internals(self, *a):
        self._call("internals", *a)

    def event(self, *a):
        self._call("event", *a)

    def close(self):
        self._call("close")


@dataclass
class BridgeStats:
    """Per-period timing of a bridge run (ns, int64 arrays, one entry per period).

    Attributes
    ----------
    latency : ndarray
        Pose-in → command-out: from the instant the step took the latest poses from DDS to
        the instant its last command was handed to DDS (controller, safety checks and
        writes).
    wake_late : ndarray
        How late the loop woke after the period's deadline.
    pose_delivery : ndarray
        Per accepted pose sample: reception in the bridge − the writer's source timestamp
        (wall clocks; meaningful on one machine).
    counters : BridgeCounters
    period_ns : int
    """

    latency: np.ndarray
    wake_late: np.ndarray
    pose_delivery: np.ndarray
    counters: BridgeCounters
    period_ns: int

    def summary(self) -> dict[str, object]:
        """Medians, 99th percentiles and maxima (ms) and the counters, JSON-serialisable."""
        def q(a, p):
            return float(np.percentile(a, p)) / 1e6 if len(a) else float("nan")

        out: dict[str, object] = {"periods": len(self.latency),
                                  "period_ms": self.period_ns / 1e6}
        for name in ("latency", "wake_late", "pose_delivery"):
            a = getattr(self, name)
            out[f"{name}_median_ms"] = q(a, 50)
            out[f"{name}_p99_ms"] = q(a, 99)
            out[f"{name}_max_ms"] = float(a.max()) / 1e6 if len(a) else float("nan")
        out.update(self.counters.as_dict())
        return out


@dataclass
class _Timing:
    """Per-period samples behind :class:`BridgeStats` (ns)."""

    latency: array = field(default_factory=lambda: array("q"))
    wake_late: array = field(default_factory=lambda: array("q"))
    pose_delivery: array = field(default_factory=lambda: array("q"))


class Bridge:
    """The scenario's controller driving robots over DDS (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Robots, controller, trajectory and the ``[ros]`` section (namespaces, input, topics,
        twist_stamped, estop_topic, domain_id, watchdog_periods, max_jump,
        startup_timeout).
    interface : str, optional
        Network interface to use (``"wlan0"``); None = loopback only (default).
    peers : sequence of str
        Extra unicast discovery peers (with ``interface``).
    dry_run : bool
        Compute and log, publish nothing (no command writer is even created).
    logger : object, optional
        Duck-typed logger (``pose``, ``command``, ``internals``, ``event``, ``close``).
    participant : DomainParticipant, optional
        Use this participant instead of opening one (tests).
    echo : callable, optional
        Called with each human-readable status line (default: print to stderr); None
        silences.
    rehearse_ms : float
        Milliseconds before each deadline at which :meth:`ControlCore.rehearse` warms the
        caches (0 = off).
    spin_ms : float
        Milliseconds before each deadline from which the loop polls DDS in a busy loop
        instead of sleeping, for a precise wake-up (0 = off).
    dds_config : str, optional
        A Cyclone DDS XML document of the user's (``--dds-config``), merged after this
        package's configuration for ``interface``; only with ``interface``.
    clock : callable, optional
        Monotonic clock (ns) stamping pose receptions, e-stops and steps; default
        :func:`time.monotonic_ns`. :meth:`begin` / :meth:`lockstep` (virtual time) pass
        their own times to the steps.

    Raises
    ------
    ClusterSyncError
        Bad ``ROS_DOMAIN_ID`` or interface.
    """

    def __init__(self, scenario: Scenario, *, interface: str | None = None,
                 peers: tuple[str, ...] | list[str] = (), dry_run: bool = False,
                 logger=None, participant=None,
                 echo: Callable[[str], None] | None = lambda s: print(s, file=sys.stderr,
                                                                      flush=True),
                 rehearse_ms: float = 1.5, spin_ms: float = 0.3,
                 dds_config: str | None = None,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        from cyclonedds.core import (
            GuardCondition,
            InstanceState,
            ReadCondition,
            SampleState,
            ViewState,
            WaitSet,
        )
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.scenario = scenario
        self.n = n = scenario.robots.count
        self.ros = ros = scenario.ros
        self._clock = clock
        self.dry_run = dry_run
        self.echo = echo
        self.logger = None if logger is None else _SafeLogger(logger, self._say)
        self.topics = bridge_topics(scenario)
        self.names = list(ros.robot_namespaces(n))
        self.core = ControlCore(scenario, self.logger, self.names)
        self.domain_id = resolve_domain_id(ros.domain_id)
        self.interface = interface
        self.participant = participant if participant is not None else open_participant(
            self.domain_id, interface, peers, dds_config=dds_config)
        p = self.participant
        in_type = msg.PoseStamped if ros.input == "pose" else msg.Odometry
        self._readers = [DataReader(p, Topic(p, dds_topic(t), in_type),
                                    qos=SENSOR_QOS.reader()) for t in self.topics["input"]]
        self._estop = DataReader(p, Topic(p, dds_topic(self.topics["estop"]), msg.Bool),
                                 qos=ESTOP_QOS.reader())
        cmd_type = msg.TwistStamped if ros.twist_stamped else msg.Twist
        self._writers = [] if dry_run else [
            DataWriter(p, Topic(p, dds_topic(t), cmd_type), qos=COMMAND_QOS.writer())
            for t in self.topics["cmd"]]
        mask = SampleState.NotRead | ViewState.Any | InstanceState.Any
        self._waitset = WaitSet(p)
        self._conds = [ReadCondition(r, mask) for r in (*self._readers, self._estop)]
        for c in self._conds:
            self._waitset.attach(c)
        self._guard = GuardCondition(p)
        self._waitset.attach(self._guard)
        if not (0 <= rehearse_ms < 1e3 and 0 <= spin_ms < 1e3):
            raise ClusterSyncError(f"rehearse_ms, spin_ms: expected values in [0, 1000), got "
                                   f"{rehearse_ms!r}, {spin_ms!r}")
        self._rehearse_ns = round(rehearse_ms * 1e6)
        self._spin_ns = round(spin_ms * 1e6)
        self._stop = threading.Event()
        self._stop_reason = ""
        self._timing = _Timing()
        self._closed = False
        self._zero_sent = False

    # -- helpers --------------------------------------------------------------------------

    def _say(self, text: str) -> None:
        if self.echo is not None:
            self.echo(text)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to stop (thread- and signal-safe); :meth:`run` then shuts down."""
        self._stop_reason = reason
        self._stop.set()
        self._guard.set(True)

    @property
    def stop_requested(self) -> bool:
        """Whether :meth:`request_stop` was called."""
        return self._stop.is_set()

    def _drain(self) -> None:
        """Take every pending pose and e-stop sample and offer them to the core."""
        core = self.core
        delivery = self._timing.pose_delivery
        for i, reader in enumerate(self._readers):
            samples = reader.take(N=64)
            if not samples:
                continue
            now = self._clock()  # reception: when the bridge got the samples
            wall = time.time_ns()
            for s in samples:
                info = s.sample_info
                if not info.valid_data:
                    continue
                x, y, yaw = msg.planar_pose(s)
                if core.offer_pose(i, x, y, yaw, now, wall):
                    delivery.append(wall - info.source_timestamp)
        for s in self._estop.take(N=64):
            if s.sample_info.valid_data:
                core.offer_estop(s.data, time.time_ns(), self._clock())

    def _wait_until(self, deadline_ns: int) -> None:
        """Take samples as they arrive until the monotonic ``deadline_ns`` (or a stop)."""
        while True:
            self._drain()
            remaining = deadline_ns - time.monotonic_ns()
            if remaining <= 0 or self._stop.is_set():
                return
            self._waitset.wait(remaining)

    def _await_deadline(self, deadline_ns: int) -> None:
        """Sleep (taking samples as they come) until the deadline, rehearsing the step
        ``rehearse_ms`` before it and polling in a busy loop for the last ``spin_ms``."""
        period = self.core.period_ns
        if 0 < self._rehearse_ns < period:
            self._wait_until(deadline_ns - self._rehearse_ns)
            if self._stop.is_set():
                return
            if time.monotonic_ns() < deadline_ns - self._spin_ns:
                self.core.rehearse()
        if 0 < self._spin_ns < period:
            self._wait_until(deadline_ns - self._spin_ns)
            while not self._stop.is_set() and time.monotonic_ns() < deadline_ns:
                self._drain()
        else:
            self._wait_until(deadline_ns)

    def _publish(self, commands: np.ndarray, wall_ns: int) -> None:
        if self.dry_run:
            return
        stamped = self.ros.twist_stamped
        for i, w in enumerate(self._writers):
            v, om = float(commands[i, 0]), float(commands[i, 1])
            w.write(msg.twist_stamped(v, om, wall_ns) if stamped else msg.twist(v, om))

    # -- public ---------------------------------------------------------------------------

    def wait_for_robots(self, timeout: float | None = None,
                        duration: float | None = None) -> np.ndarray:
        """Wait until every robot's pose has arrived, then run the start-up checks.

        Parameters
        ----------
        timeout : float, optional
            Seconds (default ``ros.startup_timeout``).
        duration : float, optional
            Seconds of control to come, for :meth:`ControlCore.check_start`.

        Returns
        -------
        ndarray, shape (n, 3)
            The measured start.

        Raises
        ------
        ClusterSyncError
            A robot was not seen in time (the message names it, its topic and type, the
            domain and the interface), or :meth:`ControlCore.check_start` refused.
        """
        timeout = self.ros.startup_timeout if timeout is None else float(timeout)
        self.core.warm_up()
        self._say(f"waiting up to {timeout:g} s for every robot's pose ...")
        end = time.monotonic_ns() + round(timeout * _NS)
        while self.core.missing() and not self._stop.is_set():
            if time.monotonic_ns() >= end:
                break
            self._wait_until(min(end, time.monotonic_ns() + 50_000_000))
        self._drain()
        missing = self.core.missing()
        if missing and not self._stop.is_set():
            kind = "geometry_msgs/PoseStamped" if self.ros.input == "pose" else "nav_msgs/Odometry"
            what = ", ".join(f"{self.names[i]} ({self.topics['input'][i]})" for i in missing)
            where = (f"interface {self.interface}" if self.interface else
                     "loopback only (use --interface to reach robots on a network)")
            raise ClusterSyncError(
                f"start-up: no {kind} from {what} within ros.startup_timeout = {timeout:g} s "
                f"(domain {self.domain_id}, {where}); seen: "
                f"{', '.join(self.names[i] for i in range(self.n) if i not in missing) or 'none'}")
        if self._stop.is_set():
            return self.core.poses.copy()
        self.core.check_start(duration)
        return self.core.poses.copy()

    def run(self, duration: float | None = None, *, wait: bool = True,
            status_every: float = 5.0) -> BridgeStats:
        """Start-up checks, then control until ``duration`` or a stop request; then stop.

        Parameters
        ----------
        duration : float, optional
            Seconds of control (default the scenario's ``duration``).
        wait : bool
            Run :meth:`wait_for_robots` first (default).
        status_every : float
            Seconds between status lines (0 = none).

        Returns
        -------
        BridgeStats

        Raises
        ------
        ClusterSyncError
            Start-up refused. Zero commands are sent before any exception leaves.
        """
        duration = self.scenario.duration if duration is None else float(duration)
        try:
            self.core.warm_up()
            if wait:
                try:
                    self.wait_for_robots(duration=duration)
                except ClusterSyncError as exc:
                    self._stop_reason = "start-up refused"
                    self.core.event(time.time_ns(), str(exc))
                    raise
            if not self._stop.is_set():
                self._loop(duration, status_every)
        finally:
            self.shutdown()
        return self.stats()

    def _loop(self, duration: float, status_every: float) -> None:
        core = self.core
        T = core.period_ns
        k_end = math.floor(duration * _NS / T + 1e-9)
        core.start()
        gc.collect()
        gc.freeze()  # start-up objects leave the collector's view: short, rare GC pauses
        timing = self._timing
        logger = self.logger
        t0 = time.monotonic_ns()
        core.event(time.time_ns(), f"control started: {self.n} robots at "
                                   f"{self.scenario.controller.rate_hz:g} Hz for {duration:g} s"
                                   + (" (dry run: nothing published)" if self.dry_run else ""))
        self._say(f"control started ({'dry run, ' if self.dry_run else ''}"
                  f"{self.scenario.controller.rate_hz:g} Hz, {duration:g} s)")
        next_status = status_every
        k = 0
        while k <= k_end and not self._stop.is_set():
            deadline = t0 + k * T
            self._await_deadline(deadline)
            if self._stop.is_set():
                break
            t_in = time.monotonic_ns()
            late = t_in - deadline
            if late >= T:  # woke after the next deadline: skip the periods that passed
                skip = late // T
                core.counters.missed_periods += int(skip)
                k += int(skip)
                if k > k_end:
                    break
                deadline = t0 + k * T
                late = t_in - deadline
            self._drain()
            wall = time.time_ns()
            out = core.step(k, t_in, wall)
            self._publish(out.commands, wall)
            t_out = time.monotonic_ns()
            timing.latency.append(t_out - t_in)
            timing.wake_late.append(late)
            if t_out > deadline + T:
                core.counters.missed_periods += 1
            if logger is not None:
                for i in range(self.n):
                    logger.command(wall, i, float(out.commands[i, 0]),
                                   float(out.commands[i, 1]))
                if out.diagnostics is not None:
                    logger.internals(wall, out.diagnostics)
            for e in out.events:
                self._say(f"[{k * T / _NS:8.2f} s] {e}")
            if status_every and self.echo is not None and k * T / _NS >= next_status:
                next_status += status_every
                self._say(self._status(k, out))
            k += 1

    def begin(self, timeout: float | None = None) -> None:
        """Start control without the real-time loop (for :meth:`lockstep`):
        :meth:`wait_for_robots`, then initialise the controller.

        Raises
        ------
        ClusterSyncError
            As :meth:`wait_for_robots`.
        """
        self.wait_for_robots(timeout)
        self.core.start()

    def lockstep(self, k: int, now_ns: int, fresh: Callable[[], bool] | None = None,
                 timeout: float = 5.0) -> StepOutput:
        """One control period on a stepped clock (virtual time), for deterministic runs.

        Waits (real time, at most ``timeout`` s) until ``fresh()`` says the poses of this
        period have arrived, then steps the controller at period ``k`` with the monotonic
        time ``now_ns`` (also used by the watchdog) and publishes the commands.

        Parameters
        ----------
        k : int
            Period index since :meth:`begin`.
        now_ns : int
            The period's (virtual) monotonic time (ns); the clock passed as ``clock``
            should return it while the samples are taken.
        fresh : callable, optional
            Returns True once this period's poses are in (checked after each drain).
        timeout : float
            Seconds to wait for ``fresh``.

        Returns
        -------
        StepOutput
        """
        end = time.monotonic_ns() + round(timeout * _NS)
        while True:
            self._drain()
            if fresh is None or fresh() or time.monotonic_ns() >= end:
                break
            self._waitset.wait(1_000_000)
        wall = time.time_ns()
        out = self.core.step(k, now_ns, wall)
        self._publish(out.commands, wall)
        if self.logger is not None:
            for i in range(self.n):
                self.logger.command(wall, i, float(out.commands[i, 0]),
                                    float(out.commands[i, 1]))
            if out.diagnostics is not None:
                self.logger.internals(wall, out.diagnostics)
        return out

    def _status(self, k: int, out: StepOutput) -> str:
        c = self.core.counters
        lat = np.frombuffer(self._timing.latency, dtype=np.int64)[-500:]
        d = out.diagnostics
        err = (f"tracking {float(np.sqrt(np.sum(d.e ** 2))):.3f} m"
               if isinstance(d, Diagnostics) else f"stopped ({', '.join(out.stopped)})")
        return (f"[{k * self.core.period_ns / _NS:8.2f} s] {err}; latency p99 "
                f"{np.percentile(lat, 99) / 1e6:.2f} ms; rejected {c.rejected_nonfinite} "
                f"non-finite + {c.rejected_jump} jumps; stops: watchdog {c.watchdog_stops}, "
                f"singular {c.singular_stops}, e-stop {c.estop_stops}"
                + (f", infeasible {c.infeasible_stops}, stalled {c.stall_stops}"
                   if self.core.filter_on else "")
                + f"; missed {c.missed_periods}")

    def shutdown(self, repeats: int = 5, spacing: float = 0.01) -> None:
        """Publish zero commands to every robot ``repeats`` times, then wait for the acks.

        Idempotent; also closes the logger. Called by :meth:`run` on every exit path.
        """
        if self._closed:
            return
        self._closed = True
        wall = time.time_ns()
        if not self.dry_run:
            zero = np.zeros((self.n, 2))
            for r in range(repeats):
                self._publish(zero, time.time_ns())
                if r + 1 < repeats:
                    time.sleep(spacing)
            for w in self._writers:
                try:
                    w.wait_for_acks(500_000_000)
                except Exception:
                    pass
            self._zero_sent = True
        reason = self._stop_reason or "end of run"
        text = (f"shutdown ({reason}): zero commands sent to all robots" if not self.dry_run
                else f"shutdown ({reason}) (dry run)")
        self.core.event(wall, text)
        if self.logger is not None:
            if not self.dry_run:
                for i in range(self.n):
                    self.logger.command(wall, i, 0.0, 0.0)
            self.logger.close()
        self._say(text)

    def stats(self) -> BridgeStats:
        """Timing and counters so far."""
        t = self._timing
        return BridgeStats(np.frombuffer(t.latency, dtype=np.int64).copy(),
                           np.frombuffer(t.wake_late, dtype=np.int64).copy(),
                           np.frombuffer(t.pose_delivery, dtype=np.int64).copy(),
                           self.core.counters, self.core.period_ns)
