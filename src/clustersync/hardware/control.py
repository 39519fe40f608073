"""The bridge's control core: the controller and every safety rule of one control period,
with no DDS in it (:class:`ControlCore`, :class:`BridgeCounters`, :class:`StepOutput`).

The rules (watchdog, e-stop, non-finite and jumped poses, singular formations, the safety
filter's infeasible and stalled steps, start-up label and limit checks) are stated in
:mod:`clustersync.hardware.bridge`, whose :class:`~clustersync.hardware.bridge.Bridge` feeds
this core from DDS and publishes what it returns. Keeping it free of I/O lets the tests drive
it step by step.

With ``[safety] enabled = true`` each period runs the simulator's stages in the
simulator's order: the controller's raw command (v, ω) → :func:`clustersync.safety.
safety_filter` (the scenario's static obstacles, the robot model, ℓ, margin, γ, radius and
a stall clock kept here between periods) → the saturation, as
:func:`clustersync.engine.sense_and_control` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..conditioning import check_operational_limits, formation_conditioning, pair_distances
from ..controllers import ControllerState, controller_init, controller_step
from ..errors import ChiralityError, ClusterSyncError
from ..gains import n_position_vars
from ..kinematics import cluster_forward, position_index
from ..robots import saturate
from ..safety import FilterResult, safety_filter
from ..scenario import Scenario
from ..scenario.safety import CircleObstacle
from ..trajectories import ClusterTrajectory, eval_trajectory_kernel
from .labels import MARGIN, label_assignment

__all__ = ["JUMP_HOLD_S", "JUMP_STEADY_M", "BridgeCounters", "ControlCore", "StepOutput",
           "check_static_obstacles"]

_NS = 1_000_000_000
#: Seconds a jumped robot's pose must be consistent (rule 2) or steady (rule 3) (s).
JUMP_HOLD_S = 0.25
#: Spread within which a jumped robot's new pose counts as steady (m).
JUMP_STEADY_M = 0.05
#: Stop causes raised by the safety filter: the controller (and the filter) keep running
#: while only these hold, to see whether they are gone.
FILTER_CAUSES = frozenset({"infeasible", "stalled"})


def check_static_obstacles(s: Scenario) -> None:
    """Refuse a scenario with a moving obstacle: the bridge only knows where the static ones
    are.

    Parameters
    ----------
    s : Scenario

    Raises
    ------
    ClusterSyncError
        ``obstacles.N`` is a circle with a non-zero ``velocity`` or a ``path`` through more
        than one place (one line, naming it).
    """
    for k, ob in enumerate(s.obstacles):
        if not isinstance(ob, CircleObstacle):
            continue  # a wall stands still
        moving = (ob.velocity is not None and any(ob.velocity)) or (
            ob.path is not None and len({(x, y) for _, x, y in ob.path}) > 1)
        if moving:
            how = "a velocity" if ob.path is None else "a path"
            raise ClusterSyncError(
                f"obstacles.{k}: {ob.describe()} has {how}: moving obstacles are simulated "
                "only: the bridge has no tracker for them; give it a fixed center (no velocity"
                " or path) or leave it out of the scenario for the robots")


# ---------------------------------------------------------------------------------------
# the decision logic (no DDS)


@dataclass
class BridgeCounters:
    """What the bridge counted (all since construction).

    Attributes
    ----------
    poses_accepted : list of int
        Accepted poses per robot.
    rejected_nonfinite, rejected_jump : int
        Poses rejected for a NaN/inf value, and for an impossible jump (every rejected
        sample of a suspect robot counts).
    watchdog_stops, singular_stops, estop_stops, command_stops, jump_stops : int
        Stop episodes (rising edges) per cause: stale pose, near-singular formation, e-stop,
        non-finite command, jumped pose.
    infeasible_stops, stall_stops : int
        Stop episodes of the safety filter: no command met every constraint, a robot
        stalled (``[safety] enabled``).
    confirmed_poses : int
        Jumped poses confirmed by an operator (e-stop cycle, rule 3 of the jump rule).
    periods : int
        Control periods processed (steps taken, stopped or not).
    stopped_periods : int
        Periods in which zero commands were sent because of a stop.
    missed_periods : int
        Periods skipped because the loop woke too late, plus periods whose commands went
        out after the next period had begun.
    saturated_commands : int
        Robot commands that saturation changed (the controller's own saturation, or the
        bridge's final one): commands sent at the robot's limits.
    filtered_commands : int
        Robot commands the safety filter changed (sent, not stopped).
    """

    poses_accepted: list[int]
    rejected_nonfinite: int = 0
    rejected_jump: int = 0
    watchdog_stops: int = 0
    singular_stops: int = 0
    estop_stops: int = 0
    command_stops: int = 0
    jump_stops: int = 0
    infeasible_stops: int = 0
    stall_stops: int = 0
    confirmed_poses: int = 0
    periods: int = 0
    stopped_periods: int = 0
    missed_periods: int = 0
    saturated_commands: int = 0
    filtered_commands: int = 0

    def as_dict(self) -> dict[str, object]:
        """Plain dict (JSON-serialisable).

        Returns
        -------
        dict
            Every counter by name.
        """
        return {k: (list(v) if isinstance(v, list) else v) for k, v in self.__dict__.items()}


class StepOutput:
    """Result of one :meth:`ControlCore.step`.

    Parameters
    ----------
    commands, stopped, diagnostics, events, safety
        As the attributes below.

    Attributes
    ----------
    commands : ndarray, shape (n, 2)
        (v m/s, ω rad/s) per robot, saturated; zeros while stopped.
    stopped : tuple of str
        Active stop causes (``"estop"``, ``"watchdog"``, ``"jump"``, ``"singular"``,
        ``"command"``, ``"infeasible"``, ``"stalled"``); empty when the controller drove the
        robots.
    diagnostics : Diagnostics or None
        The controller's signals of this step (None when it did not run).
    events : list of str
        Safety events raised by this step (also sent to the logger).
    safety : FilterResult or None
        The safety filter's result of this step (None when it did not run: filter off, or
        the controller did not run).
    """

    __slots__ = ("commands", "diagnostics", "events", "safety", "stopped")

    def __init__(self, commands, stopped, diagnostics, events, safety=None) -> None:
        self.commands = commands
        self.stopped = stopped
        self.diagnostics = diagnostics
        self.events = events
        self.safety = safety


def _desired_cluster(traj: ClusterTrajectory, times: np.ndarray) -> np.ndarray:
    """Full cluster vectors of the desired trajectory at ``times``, for the limit check.

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory of n robots (any cluster definition).
    times : ndarray, shape (T,)
        Times (s).

    Returns
    -------
    ndarray, shape (T, 3n)
        The 2n position variables of ``traj`` at their places
        (:func:`~clustersync.kinematics.position_index`) and φ_i = 0, which the operational
        limits do not look at.
    """
    n = traj.n_robots
    full = np.zeros((len(times), 3 * n))
    full[:, list(position_index(n))] = traj.evaluate(times)[0]
    return full


class ControlCore:
    """The bridge's decisions, fed with poses and times (no DDS, no clock of its own).

    Parameters
    ----------
    scenario : Scenario
        Controller, robot limits, trajectory, ``[ros]`` safety settings, and ``[safety]``
        with the static ``[[obstacles]]`` for the safety filter.
    logger : object, optional
        Duck-typed logger (see the module docstring); None = no logging.
    names : sequence of str, optional
        Robot names for messages (default the ``[ros]`` namespaces).

    Raises
    ------
    ClusterSyncError
        A moving obstacle (:func:`check_static_obstacles`).

    Notes
    -----
    Times are integers in ns: ``now_ns`` on a monotonic clock (watchdog and jump checks),
    ``wall_ns`` since the epoch (logger stamps).
    """

    def __init__(self, scenario: Scenario, logger=None, names=None) -> None:
        check_static_obstacles(scenario)
        self.scenario = scenario
        self.n = n = scenario.robots.count
        self.definition = scenario.definition
        self.config = scenario.controller_config()
        self.robot = scenario.robot()
        self.trajectory = scenario.trajectory_object()
        self.ros = scenario.ros
        self.names = list(names or scenario.ros.robot_namespaces(n))
        self.period_ns = round(_NS / scenario.controller.rate_hz)
        self.watchdog_ns = round(scenario.ros.watchdog_periods * _NS
                                 / scenario.controller.rate_hz)
        self.sat_mode = (self.config.saturation if self.config.saturation != "none"
                         else "curvature")
        self.logger = logger
        self.poses = np.full((n, 3), np.nan)
        self.pose_ns = [None] * n  # monotonic reception time of the latest accepted pose
        self.counters = BridgeCounters(poses_accepted=[0] * n)
        # jumped robots (the jump rule): i -> {"jump", "back_ns", "anchor", "since_ns",
        # "latest", "latest_ns", "steady_said"}
        self.suspect: dict[int, dict] = {}
        self.hold_ns = round(JUMP_HOLD_S * _NS)
        self.estop = False
        self.state: ControllerState | None = None
        self._active: set[str] = set()
        self._zero = np.zeros((n, 2))
        self._coeffs = np.ascontiguousarray(self.trajectory.coefficients())
        self._jets = np.zeros((3, n_position_vars(n)))
        # the safety filter: the engine's parameters (batch.safety_tables), its period and a
        # stall clock per robot, kept between periods as the engine keeps st.stall
        sp = scenario.safety
        self.filter_on = bool(sp.enabled)
        self._filter_kw = {"robot": self.robot, "lookahead": sp.lookahead,
                           "margin": sp.margin, "gamma": sp.gamma,
                           "radius": scenario.robot_radius, "stall_time": sp.stall_time,
                           "dt": 1.0 / scenario.controller.rate_hz}
        self.obstacles = np.ascontiguousarray(scenario.obstacle_table())
        self.stall = np.zeros(n)
        self._stalled: list[int] = []  # the robots whose stall stopped the team

    # -- input ----------------------------------------------------------------------------

    def event(self, wall_ns: int, text: str) -> str:
        """Record a safety event.

        Parameters
        ----------
        wall_ns : int
            Wall-clock time of the event (ns since the epoch).
        text : str
            What happened.

        Returns
        -------
        str
            ``text``, for the step's list of events.
        """
        if self.logger is not None:
            self.logger.event(int(wall_ns), text)
        return text

    def offer_pose(self, i: int, x: float, y: float, yaw: float, now_ns: int,
                   wall_ns: int) -> bool:
        """Offer a measured pose of robot ``i`` (0-based).

        Rejected: a non-finite value, or a jump (see *The jump rule* in
        :mod:`clustersync.hardware.bridge`). Rejections are counted and logged as events;
        they do not refresh the watchdog.

        Parameters
        ----------
        i : int
            Robot index, 0-based.
        x, y : float
            Position (m).
        yaw : float
            Heading (rad, counter-clockwise from +x).
        now_ns : int
            Monotonic time of the sample (ns).
        wall_ns : int
            Wall-clock time (ns since the epoch), for the log.

        Returns
        -------
        bool
            Whether the pose was accepted.
        """
        name = self.names[i]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            self.counters.rejected_nonfinite += 1
            self.event(wall_ns, f"rejected pose of {name}: non-finite ({x!r}, {y!r}, {yaw!r})")
            return False
        last = self.pose_ns[i]
        sus = self.suspect.get(i)
        if last is not None:
            jump = math.hypot(x - self.poses[i, 0], y - self.poses[i, 1])
            # capped at the watchdog time: without fresh poses the team is stopped after it
            allowed = self.ros.max_jump + self.robot.v_max * min(max(0, now_ns - last),
                                                                 self.watchdog_ns) / _NS
            if jump > allowed:
                self.counters.rejected_jump += 1
                if sus is None:
                    self.suspect[i] = {"jump": jump, "back_ns": None, "anchor": (x, y),
                                       "since_ns": now_ns, "latest": (x, y, yaw),
                                       "latest_ns": now_ns, "steady_said": False}
                    self.event(wall_ns, f"rejected pose of {name}: jump of {jump:.3f} m > "
                                        f"{allowed:.3f} m (ros.max_jump + v_max × elapsed): "
                                        "stopping all robots until it is consistent again")
                else:
                    sus["back_ns"] = None
                    if math.hypot(x - sus["anchor"][0], y - sus["anchor"][1]) > JUMP_STEADY_M:
                        sus["anchor"], sus["since_ns"] = (x, y), now_ns
                    sus["latest"], sus["latest_ns"] = (x, y, yaw), now_ns
                    if not sus["steady_said"] and now_ns - sus["since_ns"] >= self.hold_ns:
                        sus["steady_said"] = True
                        self.event(wall_ns, f"{name}: pose steady at ({x:.3f}, {y:.3f}) m, "
                                            f"{jump:.3f} m from its last accepted pose; not "
                                            "accepted: if the robot really is there, cycle "
                                            f"the e-stop ({self.ros.estop_topic} true, then "
                                            "false) to confirm it")
                return False
            if sus is not None:
                if sus["back_ns"] is None:
                    sus["back_ns"] = now_ns
                elif now_ns - sus["back_ns"] >= self.hold_ns:
                    del self.suspect[i]
                    self.event(wall_ns, f"{name}: pose consistent again for "
                                        f"{JUMP_HOLD_S:g} s")
        self.poses[i] = (x, y, math.remainder(yaw, 2 * math.pi))
        self.pose_ns[i] = now_ns
        self.counters.poses_accepted[i] += 1
        if self.logger is not None:
            self.logger.pose(int(wall_ns), i, float(x), float(y), float(self.poses[i, 2]))
        return True

    def offer_estop(self, value: bool, wall_ns: int, now_ns: int | None = None) -> None:
        """E-stop message: true stops every robot (from the next period) until false.

        A release (false after true) is also the operator's confirmation of the jumped
        robots whose new pose has been steady for :data:`JUMP_HOLD_S` (rule 3 of the jump
        rule): their latest pose becomes their pose. ``now_ns`` (monotonic) is the time of
        the release (default: the latest sample's time).

        Parameters
        ----------
        value : bool
            The e-stop message.
        wall_ns : int
            Wall-clock time (ns since the epoch), for the log.
        now_ns : int, optional
            Monotonic time of the message (ns).
        """
        release = self.estop and not value
        self.estop = bool(value)
        if not release:
            return
        for i in sorted(self.suspect):
            sus = self.suspect[i]
            t = sus["latest_ns"] if now_ns is None else now_ns
            name = self.names[i]
            if sus["back_ns"] is None and t - sus["since_ns"] >= self.hold_ns:
                x, y, yaw = sus["latest"]
                del self.suspect[i]
                self.poses[i] = (x, y, math.remainder(yaw, 2 * math.pi))
                self.pose_ns[i] = sus["latest_ns"]
                self.counters.confirmed_poses += 1
                self.counters.poses_accepted[i] += 1
                self.event(wall_ns, f"{name}: new pose ({x:.3f}, {y:.3f}) m confirmed by the "
                                    "operator (e-stop released)")
            else:
                self.event(wall_ns, f"{name}: e-stop released, but its new pose is not "
                                    f"steady for {JUMP_HOLD_S:g} s yet: not confirmed")

    # -- start-up -------------------------------------------------------------------------

    def missing(self) -> list[int]:
        """Robots without an accepted pose yet.

        Returns
        -------
        list of int
            Their 0-based indices.
        """
        return [i for i in range(self.n) if self.pose_ns[i] is None]

    def check_start(self, duration: float | None = None) -> None:
        """Refuse to start unless the measured start fits the scenario.

        The checks, in order: every robot has a pose and none is suspect (jumped); the
        measured formation is not singular (coincident robots, robot 1 on the centroid);
        the robots match their labels (:meth:`_check_labels`, the assignment test of spec
        ``formations.md`` §3, for every n: swaps, cyclic relabels and mirror images are
        refused, naming the robots); with the paper's unsigned β
        (``controller.signed_beta = false``, triangle) the robots are in counter-clockwise
        order; the measured formation is within the operational limits; with the safety
        filter on, it has a safe command at the measured start (no robot so deep inside its
        safe distance that it cannot get out); the desired trajectory is within the
        operational limits.

        Parameters
        ----------
        duration : float, optional
            Seconds of control to come (default the scenario's duration): the desired
            trajectory is checked over it.

        Raises
        ------
        ClusterSyncError
            The message starts with ``start-up:``, says which check failed, names the
            robots involved and lists the measured poses.
        """
        s, n = self.scenario, self.n
        missing = self.missing()
        if missing:
            who = ", ".join(self.names[i] for i in missing)
            raise ClusterSyncError(f"start-up: no pose from {who}")
        if self.suspect:
            who = ", ".join(f"{self.names[i]} (jump of {self.suspect[i]['jump']:.3f} m)"
                            for i in sorted(self.suspect))
            raise ClusterSyncError(f"start-up: the pose of {who} jumped and is not "
                                   "consistent again")
        P = self.poses.copy()
        fmt = "; ".join(f"{self.names[i]} at ({P[i, 0]:.3f}, {P[i, 1]:.3f}) m, "
                        f"{math.degrees(P[i, 2]):.0f}°" for i in range(n))
        try:
            cluster_forward(P, definition=s.definition)
        except ClusterSyncError as exc:
            raise ClusterSyncError(f"start-up: the measured formation is singular ({exc}); "
                                   f"measured {fmt}") from None
        self._check_labels(P, fmt)
        try:
            cluster_forward(P, definition=s.definition, signed_beta=s.controller.signed_beta)
        except ChiralityError:
            raise ClusterSyncError(
                f"start-up: the robots are in clockwise order {' → '.join(self.names)} but "
                "controller.signed_beta = false (the paper's unsigned β) only handles "
                "counter-clockwise formations; renumber the robots (ros.namespaces) or set "
                f"signed_beta = true; measured {fmt}") from None
        rep = formation_conditioning(P, definition=self.definition)
        if bool(rep.near_singular):
            raise ClusterSyncError(f"start-up: the measured formation is outside the "
                                   f"operational limits ({'; '.join(rep.reasons())}; "
                                   f"{self._closest(P)}); measured {fmt}")
        if self.filter_on:
            fr = self._filter(P, np.zeros((n, 2)), 0.0, np.zeros(n))
            if bool(fr.infeasible):
                raise ClusterSyncError(f"start-up: the safety filter has no safe command at "
                                       f"the measured start ({self._inside(fr)}); measured "
                                       f"{fmt}")
        times = np.linspace(0.0, s.duration if duration is None else duration, 2001)
        bad = check_operational_limits(_desired_cluster(self.trajectory, times),
                                       name="desired trajectory",
                                       definition=self.trajectory.definition)
        if bad:
            raise ClusterSyncError(f"start-up: {'; '.join(bad)} (trajectory)")

    def _closest(self, P: np.ndarray) -> str:
        """The closest two robots of the formation P (n, 3), by name, for a message."""
        d, (i, j) = pair_distances(P)
        return f"closest: {self.names[int(i)]} and {self.names[int(j)]}, {float(d):.3f} m apart"

    def _check_labels(self, P: np.ndarray, fmt: str) -> None:
        """Refuse unless the measured robots match their labels (spec formations.md §3).

        The measured start is fitted to the scenario's start by the best rotation and
        translation (no reflection), and the optimal assignment between them
        (:func:`~clustersync.hardware.labels.label_assignment`) must be the identity by
        its margin. The message names the robots whose labels differ in the best (or the
        competing) assignment, and says so when the measured start is the mirror image of
        the scenario's.

        Parameters
        ----------
        P : ndarray, shape (n, 3)
            Measured start (x m, y m, heading rad).
        fmt : str
            The measured poses, for the message.

        Raises
        ------
        ClusterSyncError
            The labels do not match, or the match is ambiguous.
        """
        ref = self.scenario.initial_poses()
        r = label_assignment(P, ref)
        if bool(r.ok):
            return
        names, ident = self.names, np.arange(self.n)
        mirrored = P.copy()
        mirrored[:, 0] *= -1.0
        mirrored[:, 2] = math.pi - mirrored[:, 2]
        mirror = (" (the measured start is the mirror image of the scenario's start)"
                  if bool(label_assignment(mirrored, ref).ok) else "")
        tail = (f"(best rigid fit of the measured start to the scenario's start, "
                f"robots.initial_poses: residual {r.residual_identity:.3f} m as labelled, "
                f"{r.residual_other:.3f} m relabelled; check ros.namespaces against the robots' "
                f"positions, or robots.initial_poses); measured {fmt}")
        sigma = r.best if not np.array_equal(r.best, ident) else r.other
        moved = [i for i in range(self.n) if sigma[i] != i]
        where = ", ".join(f"{names[int(sigma[i])]} is where {names[i]} should be"
                          for i in moved)
        if not np.array_equal(r.best, ident):
            raise ClusterSyncError(f"start-up: the measured robots do not match their labels"
                                   f"{mirror}: {where} {tail}")
        raise ClusterSyncError(f"start-up: ambiguous labels{mirror}: the start fits nearly as "
                               f"well if {where} (margin "
                               f"{r.residual_other - r.residual_identity:.3f} m < "
                               f"{MARGIN * r.scale:.3f} m) {tail}")

    def start(self) -> None:
        """Initialise the controller at the latest poses (call after :meth:`check_start`)."""
        self.state = controller_init(self.poses, self.config)
        self.stall[:] = 0.0
        self._active.clear()

    def _filter(self, P: np.ndarray, nominal: np.ndarray, t: float, stall: np.ndarray
                ) -> FilterResult:
        """The safety filter on commands ``nominal`` (n, 2) at poses P, advancing ``stall``."""
        return safety_filter(P, nominal, self.obstacles, t, stall=stall, **self._filter_kw)

    def _who(self, robots) -> str:
        """Robots by name, with their 1-based numbers when the names do not say them."""
        return ", ".join(self.names[i] if self.names[i] == f"robot{i + 1}"
                         else f"{self.names[i]} (robot {i + 1})" for i in robots)

    def _inside(self, fr: FilterResult) -> str:
        """The robots inside their safe distance (negative barrier) of an infeasible step."""
        inside = [int(i) for i in np.flatnonzero(fr.barrier < 0)]
        if not inside:
            return "no robot inside its safe distance"
        return "inside the safe distance: " + ", ".join(
            f"{self._who([i])} by {-float(fr.barrier[i]):.3f} m" for i in inside)

    def rehearse(self) -> None:
        """Run this period's kernels once on the latest poses and throw the results away.

        Called shortly before a deadline, it brings the code and data of a step back into
        the CPU caches after the idle part of the period, so the real step that follows runs
        hot (on a 2-core VM: median pose-in → command-out 1.7 → 0.7 ms at 50 Hz). Nothing
        is kept: the controller step and the conditioning report are pure.
        """
        if self.state is None or not np.all(np.isfinite(self.poses)):
            return
        try:
            res = controller_step(self.poses, self._jets, self.state, self.config)
            cmd = res.commands
            if self.filter_on:
                d = res.diagnostics
                cmd = self._filter(self.poses, np.column_stack((d.v_raw, d.omega_raw)), 0.0,
                                   self.stall.copy()).commands
            saturate(cmd, self.robot, self.sat_mode)
            formation_conditioning(self.poses, definition=self.definition)
        except ClusterSyncError:  # a singular formation: step() will stop the team
            pass

    def warm_up(self) -> None:
        """Run every compiled kernel of a step once (at the scenario's start poses, nothing
        kept), so the first real period does not pay numba's compile or cache load."""
        P = self.scenario.initial_poses()
        state = controller_init(P, self.config)
        eval_trajectory_kernel(self._coeffs, 0.0, self._jets[0], self._jets[1], self._jets[2])
        res = controller_step(P, self._jets, state, self.config)
        saturate(res.commands, self.robot, self.sat_mode)
        formation_conditioning(P, definition=self.definition)
        if self.filter_on:
            self._filter(P, res.commands, 0.0, np.zeros(self.n))

    # -- one period -----------------------------------------------------------------------

    _cleared: ClassVar[dict[str, str]] = {"watchdog": "watchdog: every pose fresh again",
                "jump": "jump: every pose consistent again",
                "singular": "singular: formation back within the operational limits",
                "estop": "e-stop: released", "command": "command: controller output finite "
                                                        "again",
                "infeasible": "infeasible: the safety filter has a safe command again",
                "stalled": "stalled: the stalled robots can make progress again"}

    def _set(self, cause: str, on: bool, wall_ns: int, text_on: str, events: list[str]
             ) -> None:
        if on and cause not in self._active:
            self._active.add(cause)
            attr = {"watchdog": "watchdog_stops", "singular": "singular_stops",
                    "jump": "jump_stops",
                    "estop": "estop_stops", "command": "command_stops",
                    "infeasible": "infeasible_stops", "stalled": "stall_stops"}[cause]
            setattr(self.counters, attr, getattr(self.counters, attr) + 1)
            events.append(self.event(wall_ns, text_on))
        elif not on and cause in self._active:
            self._active.discard(cause)
            events.append(self.event(wall_ns, self._cleared[cause]))

    def step(self, k: int, now_ns: int, wall_ns: int) -> StepOutput:
        """Control period ``k`` (trajectory time k / rate_hz since control start).

        Parameters
        ----------
        k : int
            Period index since control started.
        now_ns : int
            Monotonic time of the step (ns), for the pose ages.
        wall_ns : int
            Wall-clock time (ns since the epoch), for the logger.

        Returns
        -------
        StepOutput
        """
        if self.state is None:
            raise ClusterSyncError("ControlCore.step: call start() first")
        self.counters.periods += 1
        events: list[str] = []
        was_stopped = bool(self._active)
        self._set("estop", self.estop, wall_ns, "e-stop: stopping all robots", events)
        ages = [(now_ns - t) if t is not None else math.inf for t in self.pose_ns]
        stale = [i for i in range(self.n) if ages[i] > self.watchdog_ns]
        text = ("watchdog: " + ", ".join(
            f"{self.names[i]} pose {ages[i] / 1e6:.0f} ms old" for i in stale)
            + f" (> {self.watchdog_ns / 1e6:.0f} ms = {self.ros.watchdog_periods:g} control "
              "periods): stopping all robots") if stale else ""
        self._set("watchdog", bool(stale), wall_ns, text, events)
        jumped = sorted(self.suspect)
        self._set("jump", bool(jumped), wall_ns, "jump: pose of " + ", ".join(
            self.names[i] for i in jumped) + " jumped: stopping all robots until it is "
            "consistent again", events)
        if not stale and not jumped:
            try:
                rep = formation_conditioning(self.poses, definition=self.definition)
                near = bool(rep.near_singular)
                why = "; ".join([*rep.reasons(), self._closest(self.poses)]) if near else ""
            except ClusterSyncError as exc:  # exactly singular (coincident, collinear)
                near, why = True, str(exc)
            self._set("singular", near, wall_ns, f"singular: formation near-singular ({why})"
                      ": stopping all robots" if near else "", events)
        diag = None
        fr = None
        commands = self._zero
        # the controller runs unless a cause it cannot judge holds: "command" and the filter's
        # causes are judged by running it (and the filter) at the current poses
        if not (self._active - {"command"} - FILTER_CAUSES):
            announce = was_stopped and "command" not in self._active
            if was_stopped:
                self.state = controller_init(self.poses, self.config)
                self.stall[:] = 0.0
            jets = self._jets
            t = k * self.period_ns / _NS
            eval_trajectory_kernel(self._coeffs, t, jets[0], jets[1], jets[2])
            res = controller_step(self.poses, jets, self.state, self.config)
            d = res.diagnostics
            raw = res.commands
            ctrl_sat = np.asarray(d.saturated, dtype=bool)
            ok = True
            if self.filter_on:
                nominal = np.column_stack((d.v_raw, d.omega_raw))
                ok = bool(np.all(np.isfinite(nominal)))
            if self.filter_on and ok:
                sent, fr, final_sat = self.filter_stage(nominal, t)
                raw = fr.commands
            else:
                sent, final_sat = saturate(raw, self.robot, self.sat_mode)  # whatever the mode
            # res.commands are already saturated by the controller (the final saturation then
            # changes nothing): its own flag says which commands saturation changed; with the
            # filter, it flags a raw command beyond the limits (the QP brings it within)
            changed = np.any(np.abs(sent - raw) > 1e-9, axis=-1) | ctrl_sat
            if fr is not None:
                changed |= final_sat
            bad = not (ok and np.all(np.isfinite(sent)) and res.state.is_finite())
            self._set("command", bad, wall_ns, "command: non-finite controller output: "
                      "stopping all robots", events)
            if fr is not None:
                self._filter_causes(fr, wall_ns, events)
                # the sent commands in the diagnostics, as the simulator's saturation stage
                # logs them after the filter
                d.v[...] = sent[:, 0]
                d.omega[...] = sent[:, 1]
                rw, b = self.robot.wheel_radius, self.robot.wheel_separation
                d.wheels[..., 0] = (sent[:, 0] + 0.5 * b * sent[:, 1]) / rw
                d.wheels[..., 1] = (sent[:, 0] - 0.5 * b * sent[:, 1]) / rw
                d.saturated[...] = final_sat
            if not bad:
                self.state = res.state
            if not self._active:
                commands = sent
                self.counters.saturated_commands += int(np.count_nonzero(changed))
                if fr is not None:
                    self.counters.filtered_commands += int(np.count_nonzero(fr.change > 0))
                if announce:
                    events.append(self.event(wall_ns, "control resumes (controller restarted "
                                                      "at the current poses)"))
            diag = d
        if self._active:
            self.counters.stopped_periods += 1
        return StepOutput(commands, tuple(sorted(self._active)), diag, events, fr)

    def filter_stage(self, nominal: np.ndarray, t: float
                     ) -> tuple[np.ndarray, FilterResult, np.ndarray]:
        """The stages after the controller with the safety filter on, in the simulator's
        order: the filter on the raw commands at the latest poses (advancing the stall
        clock :attr:`stall` by one control period), then the saturation.

        Parameters
        ----------
        nominal : ndarray, shape (n, 2)
            The controller's raw commands (v m/s, ω rad/s), before any saturation.
        t : float
            Control time (s), where the obstacles are.

        Returns
        -------
        sent : ndarray, shape (n, 2)
            The commands to send (zero where the filter is infeasible).
        safety : FilterResult
            The filter's result.
        saturated : ndarray of bool, shape (n,)
            Where the final saturation changed a filtered command (it should not: the
            filter keeps the limits).
        """
        fr = self._filter(self.poses, nominal, t, self.stall)
        sent, sat = saturate(fr.commands, self.robot, self.sat_mode)  # always, whatever the mode
        return sent, fr, sat

    def _filter_causes(self, fr: FilterResult, wall_ns: int, events: list[str]) -> None:
        """Raise or clear the filter's stop causes from this period's result.

        Infeasible holds while the filter finds no safe command at the current poses. A
        stall holds while a robot that stalled still makes no progress along its nominal
        command: judged each stopped period by the controller restarted at the current poses
        and a fresh stall clock, i.e. by what the robot would do if control resumed now.
        """
        if bool(fr.infeasible):
            text = (f"infeasible: no command meets every safety constraint ({self._inside(fr)})"
                    ": stopping all robots")
        else:
            text = ""
        self._set("infeasible", bool(fr.infeasible), wall_ns, text, events)
        if "stalled" in self._active:
            # the clock was reset before this period: > 0 means no progress this period
            on = any(self.stall[i] > 0 for i in self._stalled)
            text = ""
        else:
            self._stalled = [int(i) for i in np.flatnonzero(fr.stalled)]
            on = bool(self._stalled)
            tau = self.scenario.safety.stall_time
            text = (f"stalled: {self._who(self._stalled)} made no progress against "
                    f"{'its' if len(self._stalled) == 1 else 'their'} command for "
                    f"{tau:g} s (safety.stall_time; the safety filter holds "
                    f"{'it' if len(self._stalled) == 1 else 'them'} back): stopping all robots"
                    if on else "")
        self._set("stalled", on, wall_ns, text, events)


