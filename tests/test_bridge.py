"""The ROS 2 bridge (issue 5): messages, DDS configuration, safety logic, and the whole loop
over real DDS on loopback — Cyclone DDS processes talking to each other and to a Fast DDS
peer built from IDL during the run.

Network: every participant of this process is created through
``clustersync.hardware.dds.open_participant`` (loopback-only domain configuration, set
before the participant exists), and the ``loopback`` fixture puts the same XML into
``CYCLONEDDS_URI`` for this process and every subprocess, so nothing can fall back to
Cyclone's defaults (multicast on the real interface). Each test uses its own domain id.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync.errors import ClusterSyncError
from clustersync.hardware import messages as M
from clustersync.hardware.bridge import Bridge, ControlCore, bridge_topics
from clustersync.hardware.dds import (
    COMMAND_QOS,
    ESTOP_QOS,
    SENSOR_QOS,
    config_xml,
    dds_topic,
    loopback_config,
    open_participant,
    resolve_domain_id,
    ros_topic,
)
from clustersync.scenario import with_duration

from conftest import Recorder, cli_argv, dds_domain, socket_inodes, stop_process

HERE = Path(__file__).resolve().parent
PEER_SRC = HERE / "fastdds_peer"

NS = 1_000_000_000


@pytest.fixture(scope="module")
def warm(loopback):
    """Compile (or load from numba's cache) every kernel the bridge and the virtual robots
    run, in this process, so the subprocesses start from a warm cache."""
    from clustersync.hardware.virtual import VirtualRobots

    s = with_duration(cs.load_scenario("s1"), 5.0)
    ControlCore(s).warm_up()
    vr = VirtualRobots(s, participant=open_participant(dds_domain()), echo=None)
    vr.step(0, time.time_ns())
    cs.simulate(s, record=False)
    return True


def _sets(**over) -> list[str]:
    out = []
    for k, v in over.items():
        out += ["--set", f"{k.replace('__', '.')}={v}"]
    return out


def _start_virtual(env, scenario: str, sets: list[str], *extra: str) -> subprocess.Popen:
    return subprocess.Popen(cli_argv("virtual-robots", scenario, *sets, "--quiet", *extra),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


class Observer:
    """A separate participant recording cmd_vel and pose topics with reception times."""

    def __init__(self, domain: int, s: cs.Scenario, poses: bool = True) -> None:
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.p = open_participant(domain)
        t = bridge_topics(s)
        n = s.robots.count
        ctype = M.TwistStamped if s.ros.twist_stamped else M.Twist
        self.stamped = s.ros.twist_stamped
        q = COMMAND_QOS
        self.cmd_readers = [DataReader(self.p, Topic(self.p, dds_topic(x), ctype),
                                       qos=q.reader()) for x in t["cmd"]]
        self.pose_readers = [] if not poses else [
            DataReader(self.p, Topic(self.p, dds_topic(x), M.PoseStamped),
                       qos=SENSOR_QOS.reader()) for x in t["pose"]]
        self.cmds: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
        self.poses: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            for i, r in enumerate(self.cmd_readers):
                for m in r.take(N=100):
                    if m.sample_info.valid_data:
                        tw = m.twist if self.stamped else m
                        self.cmds[i].append((now, tw.linear.x, tw.angular.z))
            for i, r in enumerate(self.pose_readers):
                for m in r.take(N=100):
                    if m.sample_info.valid_data:
                        self.poses[i].append((now, m.pose.position.x, m.pose.position.y))
            time.sleep(0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()

    def first_zero_after(self, t: float) -> float:
        """Time by which every robot has received a zero command after t (inf if not)."""
        out = []
        for c in self.cmds:
            z = [tc for tc, v, w in c if tc > t and v == 0.0 and w == 0.0]
            out.append(z[0] if z else math.inf)
        return max(out)

    def nonzero_between(self, a: float, b: float) -> int:
        return sum(1 for c in self.cmds for tc, v, w in c if a < tc < b and (v or w))


def _udp_drops(pid: int) -> dict[int, int]:
    """Port → kernel drop count of the process's UDP sockets bound to 0.0.0.0."""
    inodes = socket_inodes(pid)
    out = {}
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes and f[1].startswith("00000000:"):
            out[int(f[1].split(":")[1], 16)] = int(f[-1])
    return out


def _probe_drops(pid: int) -> dict[int, tuple[int, int, int]]:
    """Send 5 junk datagrams from 127.0.0.2, then 5 from 127.0.0.1, to each wildcard UDP
    port of the process; port → (drops before, after the first, after the second)."""
    import socket

    out = {}
    for port, before in _udp_drops(pid).items():
        counts = [before]
        for src in ("127.0.0.2", "127.0.0.1"):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
                sk.bind((src, 0))
                for _ in range(5):
                    sk.sendto(b"not RTPS", ("127.0.0.1", port))
            time.sleep(0.05)
            counts.append(_udp_drops(pid)[port])
        out[port] = tuple(counts)
    return out


def _udp_bindings(pid: int) -> list[str]:
    """Local addresses (ip:port) of the UDP sockets of a process (from /proc)."""
    inodes = socket_inodes(pid)
    out = []
    for table, v6 in (("udp", False), ("udp6", True)):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                addr, port = f[1].split(":")
                if v6:
                    out.append(f"[{addr}]:{int(port, 16)}")
                else:
                    ip = ".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0))
                    out.append(f"{ip}:{int(port, 16)}")
    return out


# ---------------------------------------------------------------------------------------
# messages, names, configuration (no DDS traffic)


def test_type_names_are_ros2s():
    assert M.Twist.__idl_typename__ == "geometry_msgs::msg::dds_::Twist_"
    assert M.PoseStamped.__idl_typename__ == "geometry_msgs::msg::dds_::PoseStamped_"
    assert M.Odometry.__idl_typename__ == "nav_msgs::msg::dds_::Odometry_"
    assert M.Bool.__idl_typename__ == "std_msgs::msg::dds_::Bool_"
    assert M.Time.__idl_typename__ == "builtin_interfaces::msg::dds_::Time_"
    assert M.TwistStamped.__idl_typename__ == "geometry_msgs::msg::dds_::TwistStamped_"


def test_wire_layout_is_ros2_xcdr1():
    # Twist: encapsulation CDR_LE, then linear.xyz, angular.xyz as float64
    b = M.twist(0.125, -2.0).serialize()
    assert b[:4] == b"\x00\x01\x00\x00" and len(b) == 4 + 6 * 8
    assert np.frombuffer(b[4:], "<f8").tolist() == [0.125, 0, 0, 0, 0, -2.0]
    # PoseStamped: int32 sec, uint32 nanosec, string (length incl. NUL), pad to 8, 7 doubles
    b = M.pose_stamped(1.5, -0.5, math.pi / 2, 3 * NS + 4, "world").serialize()
    body = b[4:]
    assert np.frombuffer(body[:12], "<u4").tolist() == [3, 4, 6]
    assert body[12:18] == b"world\x00" and body[18:24] == b"\x00" * 6
    vals = np.frombuffer(body[24:], "<f8")
    assert vals[:3].tolist() == [1.5, -0.5, 0.0]
    np.testing.assert_allclose(vals[3:], [0, 0, math.sqrt(0.5), math.sqrt(0.5)])
    # Odometry: header, child_frame_id, pose + 36 covariances, twist + 36 covariances
    assert len(M.odometry(0, 0, 0, 0, 0, 0, "", "").serialize()) == 4 + 24 + 56 + 288 + 48 + 288
    back = M.Odometry.deserialize(M.odometry(1, 2, 0.3, 0.1, 0.2, NS, "world", "base").serialize())
    assert back.child_frame_id == "base" and back.twist.twist.angular.z == 0.2
    assert M.planar_pose(back) == pytest.approx((1, 2, 0.3))


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.0, math.pi / 2, 3.0, -3.1, math.pi])
def test_yaw_quaternion_round_trip(yaw):
    q = M.yaw_to_quaternion(yaw)
    assert q.x == q.y == 0.0
    assert q.z**2 + q.w**2 == pytest.approx(1.0)
    assert cs.wrap_angle(M.quaternion_to_yaw(q) - yaw) == pytest.approx(0.0, abs=1e-12)
    # a non-normalised quaternion gives the same heading
    scaled = M.Quaternion(0.0, 0.0, 2 * q.z, 2 * q.w)
    assert cs.wrap_angle(M.quaternion_to_yaw(scaled) - yaw) == pytest.approx(0.0, abs=1e-12)


def test_zero_quaternion_has_no_heading():
    assert math.isnan(M.quaternion_to_yaw(M.Quaternion(0.0, 0.0, 0.0, 0.0)))
    assert math.isnan(M.quaternion_to_yaw(M.Quaternion(0.0, 0.0, math.nan, 1.0)))


def test_stamps_round_trip():
    for t in (0, 1, NS - 1, 1_700_000_000_123_456_789):
        assert M.stamp_ns(M.stamp(t)) == t


def test_topic_names_and_domain(monkeypatch):
    assert ros_topic("robot1", "cmd_vel") == "/robot1/cmd_vel"
    assert ros_topic("/tb3_0/", "odom") == "/tb3_0/odom"
    assert ros_topic("robot1", "/mocap/r1/pose") == "/mocap/r1/pose"
    assert dds_topic("/robot1/cmd_vel") == "rt/robot1/cmd_vel"
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.namespaces": ["a", "b", "c"],
                                                   "ros.input": "odometry"})
    t = bridge_topics(s)
    assert t["input"] == ["/a/odom", "/b/odom", "/c/odom"]
    assert t["cmd"] == ["/a/cmd_vel", "/b/cmd_vel", "/c/cmd_vel"]
    assert t["estop"] == "/clustersync/estop"
    assert resolve_domain_id(None, {}) == 0
    assert resolve_domain_id(None, {"ROS_DOMAIN_ID": "42"}) == 42
    assert resolve_domain_id(7, {"ROS_DOMAIN_ID": "42"}) == 7  # the scenario wins
    for bad in ("x", "233", "-1"):
        with pytest.raises(ClusterSyncError, match="ROS_DOMAIN_ID"):
            resolve_domain_id(None, {"ROS_DOMAIN_ID": bad})


def test_loopback_configuration_is_loopback_only():
    xml = loopback_config()
    assert '<NetworkInterface address="127.0.0.1"/>' in xml
    assert "<AllowMulticast>false</AllowMulticast>" in xml
    assert '<Peer address="127.0.0.1"/>' in xml
    assert "<ParticipantIndex>auto</ParticipantIndex>" in xml
    named = config_xml("wlan0", ["192.168.1.20"])
    assert '<NetworkInterface name="wlan0"/>' in named and "AllowMulticast" not in named
    assert '<Peer address="192.168.1.20"/>' in named
    with pytest.raises(ClusterSyncError, match="interface"):
        config_xml("eth0; rm -rf /")
    assert "reliable" in repr(COMMAND_QOS) and "best effort" in repr(SENSOR_QOS)
    assert "reliable" in repr(ESTOP_QOS)


@pytest.mark.slow
def test_cli_help():
    for cmd in ("bridge", "virtual-robots"):
        r = subprocess.run(cli_argv(cmd, "--help"), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0
        assert "--interface" in r.stdout and "--duration" in r.stdout
    r = subprocess.run(cli_argv("bridge", "--help"), capture_output=True, text=True, timeout=60)
    assert "--dry-run" in r.stdout
    r = subprocess.run(cli_argv("virtual-robots", "--help"), capture_output=True, text=True,
                       timeout=60)
    assert "--hold" in r.stdout and "--nan" in r.stdout and "--teleport" in r.stdout


# ---------------------------------------------------------------------------------------
# the decision logic, with synthetic poses and times (deterministic)

T = 20_000_000  # ns: one control period at 50 Hz


def _core(**over) -> tuple[ControlCore, np.ndarray, Recorder]:
    s = cs.load_scenario("s1")
    if over:
        s = cs.with_overrides(s, over)
    log = Recorder()
    core = ControlCore(s, log)
    P = s.initial_poses()
    for i in range(3):
        assert core.offer_pose(i, *P[i], 0, 0)
    core.check_start()
    core.start()
    return core, P, log


def _feed(core, P, now):
    for i in range(len(P)):
        core.offer_pose(i, *P[i], now, now)


def test_core_drives_and_logs():
    core, _, log = _core()
    out = core.step(0, 0, 0)
    assert out.stopped == () and out.diagnostics is not None
    assert np.all(np.isfinite(out.commands)) and np.any(out.commands != 0)
    assert out.diagnostics.e.shape == (3, 2)  # no batch axes
    assert len(log.poses) == 3 and log.poses[0][1] == 0


def test_core_rejects_nonfinite_and_jumps():
    core, P, log = _core()
    assert not core.offer_pose(1, math.nan, 0.0, 0.0, T, T)
    assert not core.offer_pose(1, 0.0, math.inf, 0.0, T, T)
    assert not core.offer_pose(2, P[2, 0], P[2, 1], math.nan, T, T)
    assert core.counters.rejected_nonfinite == 3
    # 0.6 m in one period: beyond max_jump (0.5 m) + v_max·dt
    assert not core.offer_pose(0, P[0, 0] + 0.6, P[0, 1], P[0, 2], T, T)
    assert core.counters.rejected_jump == 1
    # robot 1 is now suspect: the team stops; the next sample, back at the old place, is
    # accepted but the stop holds until the pose has been consistent for JUMP_HOLD_S
    assert core.offer_pose(0, P[0, 0] + 0.004, P[0, 1], P[0, 2], T, T)
    assert core.step(1, T, T).stopped == ("jump",)
    # the jump gate no longer grows with time: 2 m after 10 s without a pose is a jump
    assert not core.offer_pose(2, P[2, 0] + 2.0, P[2, 1], P[2, 2], 10 * NS, 10 * NS)
    assert core.counters.rejected_jump == 2
    assert sum("rejected" in e for _, e in log.events) == 5
    assert core.counters.poses_accepted == [2, 1, 1]


def test_core_watchdog_stops_everyone_and_resumes():
    core, P, _ = _core()  # watchdog_periods = 3
    for k in range(10):
        _feed(core, P, k * T)
        assert core.step(k, k * T, k * T).stopped == ()
    # robot 2 goes silent after period 9: 3 periods later it is not yet stale
    for k in range(10, 13):
        for i in (0, 2):
            core.offer_pose(i, *P[i], k * T, k * T)
        assert core.step(k, k * T, k * T).stopped == ()
    for i in (0, 2):
        core.offer_pose(i, *P[i], 13 * T, 13 * T)
    out = core.step(13, 13 * T, 13 * T)  # 4 periods > 3: stop
    assert out.stopped == ("watchdog",) and np.all(out.commands == 0)
    assert out.diagnostics is None
    assert "robot2" in out.events[0] and core.counters.watchdog_stops == 1
    out = core.step(14, 14 * T, 14 * T)
    assert np.all(out.commands == 0) and core.counters.watchdog_stops == 1  # one episode
    _feed(core, P, 15 * T)
    out = core.step(15, 15 * T, 15 * T)
    assert out.stopped == () and np.any(out.commands != 0)
    assert any("resumes" in e for e in out.events)
    assert core.counters.stopped_periods == 2


def test_core_estop_latches_until_released():
    core, P, log = _core()
    core.offer_estop(True, 0)
    for k in range(5):
        _feed(core, P, k * T)
        out = core.step(k, k * T, k * T)
        assert out.stopped == ("estop",) and np.all(out.commands == 0)
    core.offer_estop(True, 0)
    core.offer_estop(False, 0)
    _feed(core, P, 5 * T)
    out = core.step(5, 5 * T, 5 * T)
    assert out.stopped == () and np.any(out.commands != 0)
    assert core.counters.estop_stops == 1
    assert [e for _, e in log.events if "e-stop" in e] == ["e-stop: stopping all robots",
                                                           "e-stop: released"]


def _walk(core, P, Q, t0):
    """Move the robots from P to Q in steps short enough not to be jumps; return the time
    of the last step."""
    steps = 10
    for j in range(1, steps + 1):
        t = t0 + j * T
        _feed(core, P + (Q - P) * j / steps, t)
    return t


def test_core_singular_formation_stops():
    core, P, _ = _core()
    Q = P.copy()
    Q[1, :2] = Q[0, :2] + 0.1 * (Q[2, :2] - Q[0, :2])  # robot 2 almost on robot 1
    later = _walk(core, P, Q, 0)
    assert core.counters.rejected_jump == 0
    out = core.step(1, later, later)
    assert out.stopped == ("singular",) and np.all(out.commands == 0)
    assert "operational limits" in out.events[0] or "near-singular" in out.events[0]


def test_core_exactly_singular_formation_stops_without_crashing():
    core, P, _ = _core()
    Q = np.array([[0.4 * i, 0.0, 0.0] for i in range(3)])  # all three robots on one line
    later = _walk(core, P, Q, 0)
    assert core.counters.rejected_jump == 0
    core.rehearse()
    out = core.step(1, later, later)
    assert out.stopped == ("singular",) and np.all(out.commands == 0)


@pytest.mark.parametrize("saturation", ["curvature", "clip", "none"])
def test_core_commands_always_within_limits(saturation):
    core, P, _ = _core(**{"controller.saturation": saturation, "controller.k": 20.0,
                          "controller.k_q": 40.0})
    rng = np.random.default_rng(3)
    rob = core.robot
    for k in range(200):
        Q = P + rng.normal(0.0, [0.05, 0.05, 1.0], P.shape)
        _feed(core, Q, k * T)
        out = core.step(k, k * T, k * T)
        v, w = out.commands[:, 0], out.commands[:, 1]
        assert np.all(np.abs(v) <= rob.v_max + 1e-12)
        assert np.all(np.abs(w) <= rob.omega_max + 1e-12)
        wheels = cs.wheel_speeds(out.commands, rob)
        assert np.all(np.abs(wheels) <= rob.wheel_speed_max + 1e-9)


def test_core_start_checks():
    s = cs.load_scenario("s1")
    P = s.initial_poses()
    core = ControlCore(s)
    core.offer_pose(0, *P[0], 0, 0)
    with pytest.raises(ClusterSyncError, match="no pose from robot2, robot3"):
        core.check_start()
    # robots 2 and 3 swapped (clockwise while the scenario's start is counter-clockwise):
    # the assignment test names them, with the signed or the paper's unsigned β
    swapped = r"do not match their labels: robot3 is where robot2 should be, robot2 is " \
              r"where robot3 should be"
    cw = P[[0, 2, 1]]
    for scen in (s, cs.with_overrides(s, {"controller.signed_beta": False})):
        core = ControlCore(scen)
        for i in range(3):
            core.offer_pose(i, *cw[i], 0, 0)
        with pytest.raises(ClusterSyncError, match=swapped):
            core.check_start()
    # a thin counter-clockwise start measured just clockwise matches its labels, but the
    # unsigned β cannot describe it
    thin = cs.with_overrides(s, {"controller.signed_beta": False, "robots.initial_poses": [
        [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.03, 0.0]]})
    core = ControlCore(thin)
    for i, p in enumerate(thin.initial_poses() * [1.0, -1.0, 1.0]):
        core.offer_pose(i, *p, 0, 0)
    with pytest.raises(ClusterSyncError, match=r"clockwise order robot1 → robot2 → robot3 "
                                               r"but controller.signed_beta = false"):
        core.check_start()
    # far-start: a clockwise start is the scenario's own, so accepted
    far = cs.load_scenario("far-start")
    core = ControlCore(far)
    for i, p in enumerate(far.initial_poses()):
        core.offer_pose(i, *p, 0, 0)
    core.check_start()
    # too close together: outside the operational limits
    close = P.copy()
    close[:, :2] = P[0, :2] + 0.2 * (P[:, :2] - P[0, :2])
    core = ControlCore(s)
    for i in range(3):
        core.offer_pose(i, *close[i], 0, 0)
    with pytest.raises(ClusterSyncError, match="operational limits"):
        core.check_start()


# ---------------------------------------------------------------------------------------
# over DDS, on loopback


E2E_SECONDS = 40.0

#: A hexagon of six robots on the S1 circle with a ring coupling graph.
HEX6 = {"robots.count": 6, "formation.shape": "polygon", "formation.radius": 0.6,
        "controller.coupling.kind": "graph", "controller.coupling.topology": "ring",
        "controller.coupling.weight": 0.3}


def _final_errors(c, c_d, e, definition: str) -> dict[str, float]:
    """Tracking error (m), centroid error (m) and the norm of the shape error (m, rad)."""
    ec = cs.cluster_error(np.asarray(c_d), np.asarray(c), definition=definition)
    n = len(ec) // 3
    return {"tracking": float(np.sqrt(np.sum(np.asarray(e) ** 2))),
            "centroid": float(math.hypot(ec[0], ec[1])),
            "shape": float(np.linalg.norm(ec[3 + n:]))}


def lockstep_run(s: cs.Scenario, log: Recorder):
    """Bridge + virtual robots (both in this process, separate participants) over DDS on
    loopback, in lockstep on a stepped virtual clock, for ``s.duration`` seconds.

    Each period the virtual robots capture and publish the poses, the bridge waits for all
    of them, steps and publishes the commands, and the virtual robots wait for those (and
    check them bit for bit against what the bridge sent) and advance the plant: the same
    order as the simulation's loop, with every pose and command crossing DDS.

    Returns
    -------
    ControlCore
        The bridge's core (counters), after shutdown.
    """
    from clustersync.hardware.virtual import VirtualRobots

    domain = s.ros.domain_id
    now = [0]
    vr = VirtualRobots(s, participant=open_participant(domain), echo=None)
    bridge = Bridge(s, logger=log, echo=None, clock=lambda: now[0])
    core = bridge.core
    T_ns = core.period_ns
    K = round(s.duration * s.controller.rate_hz)
    deadline = time.monotonic() + 20
    while not all(len(w.get_matched_subscriptions()) for w in vr._pose_writers.values()) \
            or not all(len(r.get_matched_publications()) for r in vr._cmd_readers.values()):
        assert time.monotonic() < deadline, "no DDS match"
        time.sleep(0.01)
    try:
        vr.sample(0, time.time_ns())
        bridge.begin(timeout=10)
        for k in range(K + 1):
            t = k * T_ns
            now[0] = t
            if k:
                vr.sample(k, time.time_ns())
            before = list(vr.commands_received)
            out = bridge.lockstep(k, t, fresh=lambda t=t: all(p == t for p in core.pose_ns))
            assert all(p == t for p in core.pose_ns), f"period {k}: poses did not arrive"
            end = time.monotonic() + 5
            while True:
                vr.take_commands(t)
                if all(a > b for a, b in zip(vr.commands_received, before, strict=True)):
                    break
                assert time.monotonic() < end, f"period {k}: commands did not arrive"
                time.sleep(0.0002)
            np.testing.assert_array_equal(vr.commands, out.commands)  # bit for bit
            vr.advance(k)
    finally:
        bridge.shutdown()
    return core


@pytest.mark.slow
@pytest.mark.parametrize("over", [{}, HEX6], ids=["s1-3", "hex-6"])
def test_end_to_end_matches_simulation(loopback, warm, over):
    """:func:`lockstep_run` on S1 (three robots, and six in a hexagon with a ring coupling)
    against the pure simulation. With no wall clock in the loop the result does not depend
    on the machine's load (the real-time loop used to differ from the simulation by 1–2
    periods of delay, and once, under load, by 3.6 mm); the final errors agree to
    round-off, and the team converges: every error below a tenth of its start value,
    tracking and shape below 0.03, the centroid within 1 cm.
    """
    s = with_duration(cs.with_overrides(cs.load_scenario("s1"), {
        **over, "ros.domain_id": dds_domain()}), E2E_SECONDS)
    n = s.robots.count
    log = Recorder()
    core = lockstep_run(s, log)
    assert log.closed
    c = core.counters
    assert c.watchdog_stops == c.singular_stops == c.rejected_jump == c.rejected_nonfinite == 0
    assert c.jump_stops == 0 and c.periods == round(E2E_SECONDS * s.controller.rate_hz) + 1
    assert c.poses_accepted == [c.periods] * n
    first, last = log.diags[0][1], log.diags[-1][1]
    assert last.e.shape == (n, 2)
    e0 = _final_errors(first.c, first.c_d, first.e, s.definition)
    eb = _final_errors(last.c, last.c_d, last.e, s.definition)
    sim = cs.simulate(s)
    d = sim.diagnostics
    es = _final_errors(d.c[0, -1], d.c_d[0, -1], d.e[0, -1], s.definition)
    print("start", e0, "bridge", eb, "simulation", es)
    assert eb["shape"] < 0.1 * e0["shape"] and eb["centroid"] < 0.1 * e0["centroid"]
    assert eb["tracking"] < 0.03 and eb["shape"] < 0.03 and eb["centroid"] < 0.01
    # the same loop as the simulation's: equal to round-off (the bridge's step and the
    # engine's are separate compilations of the same kernels)
    for k in eb:
        assert abs(eb[k] - es[k]) <= 1e-9, (k, eb, es)
    v = np.array([x[2] for x in log.commands])
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= s.robot().v_max + 1e-12)
    assert sorted({x[1] for x in log.commands}) == list(range(n))  # every robot commanded
    assert all(x[2] == 0.0 and x[3] == 0.0 for x in log.commands[-n:])


def _wait_line(stream, needle: str, timeout: float) -> str:
    """Read lines from a text stream until one contains ``needle`` (in a thread)."""
    found: list[str] = []
    lines: list[str] = []

    def reader():
        for line in stream:
            lines.append(line)
            if needle in line:
                found.append(line)
                return

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    th.join(timeout)
    assert found, f"no line with {needle!r} within {timeout} s; got {''.join(lines)!r}"
    return found[0]


@pytest.fixture(scope="module")
def fault_run(loopback, warm, tmp_path_factory):
    """One bridge process (TwistStamped) driving virtual robots with injected faults, an
    e-stop pulse published by this process and a SIGTERM at the end; the observer records
    every cmd_vel and pose on the wire."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    domain = dds_domain()
    over = {"ros.domain_id": domain, "ros.twist_stamped": "true"}
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.domain_id": domain,
                                                   "ros.twist_stamped": True})
    work = tmp_path_factory.mktemp("bridge")
    stats, bag = work / "stats.json", work / "bag"
    sets = [a for k, v in over.items() for a in ("--set", f"{k}={v}")]
    bridge = subprocess.Popen(cli_argv("bridge", "s1", *sets, "--set", "ros.startup_timeout=60",
                                   "--duration", "60", "--stats", str(stats), "--bag",
                                   str(bag)),
                              env=loopback, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    obs = Observer(domain, s)
    p = obs.p
    estop = DataWriter(p, Topic(p, dds_topic(bridge_topics(s)["estop"]), M.Bool),
                       qos=ESTOP_QOS.writer())
    try:
        _wait_line(bridge.stderr, "waiting up to", 90)
        vr = _start_virtual(loopback, "s1", sets, "--duration", "30", "--hold", "2:4:5.5",
                            "--nan", "1:7", "--teleport", "3:8:1.0:0.0")
        # the virtual robots' clock starts when their first pose is seen
        deadline = time.monotonic() + 60
        while not obs.poses[0] and time.monotonic() < deadline:
            time.sleep(0.01)
        t0 = obs.poses[0][0][0]
        timeline = {"t0": t0}
        time.sleep(max(0.0, t0 + 9.5 - time.monotonic()))
        timeline["estop_on"] = time.monotonic()
        estop.write(M.Bool(data=True))
        time.sleep(max(0.0, t0 + 11.0 - time.monotonic()))
        timeline["estop_off"] = time.monotonic()
        estop.write(M.Bool(data=False))
        time.sleep(max(0.0, t0 + 13.0 - time.monotonic()))
        timeline["binds"] = _udp_bindings(bridge.pid)
        timeline["drops"] = _probe_drops(bridge.pid)
        timeline["igmp"] = Path("/proc/net/igmp").read_text()
        timeline["sigterm"] = time.monotonic()
        bridge.send_signal(signal.SIGTERM)
        _, b_err = bridge.communicate(timeout=30)
        time.sleep(0.3)
        stop_process(vr)
    except BaseException:
        bridge.kill()
        raise
    finally:
        obs.close()
    timeline.update(returncode=bridge.returncode, stderr=b_err, bag=bag,
                    stats=json.loads(stats.read_text()) if stats.exists() else {})
    return obs, timeline, s


def _pose_gap(obs, i, after: float) -> tuple[float, float]:
    """(last pose before the gap, first pose after it) of robot i, the first gap > 0.5 s."""
    ts = [t for t, _, _ in obs.poses[i] if t > after]
    for a, b in itertools.pairwise(ts):
        if b - a > 0.5:
            return a, b
    raise AssertionError(f"no gap in robot {i + 1}'s poses")


@pytest.mark.slow
def test_watchdog_zero_within_two_periods_and_resumes(fault_run):
    obs, tl, s = fault_run
    T_s = 1.0 / s.controller.rate_hz
    last, back = _pose_gap(obs, 1, tl["t0"])
    assert 1.3 < back - last < 1.7  # the 1.5 s hold of robot 2
    limit = s.ros.watchdog_periods * T_s
    stop = obs.first_zero_after(last)
    # every robot gets a zero Twist within 2 periods of the pose becoming too old
    assert stop - last <= limit + 2 * T_s + 0.01, (stop - last, limit)
    assert stop - last >= limit - T_s
    assert obs.nonzero_between(stop + 0.005, back) == 0
    # poses resume -> control resumes (nonzero commands for everyone within 5 periods)
    for c in obs.cmds:
        nz = [t for t, v, w in c if t > back and (v or w)]
        assert nz and nz[0] - back < 5 * T_s
    assert tl["stats"]["watchdog_stops"] == 1


@pytest.mark.slow
def test_nan_and_teleport_rejected_and_counted(fault_run):
    obs, tl, s = fault_run
    st = tl["stats"]
    assert st["rejected_nonfinite"] == 1
    assert st["rejected_jump"] == 1
    nan_seen = [t for t, x, _ in obs.poses[0] if math.isnan(x)]
    assert len(nan_seen) == 1
    # the NaN did not stop the team nor disturb the commands
    t_nan = nan_seen[0]
    assert obs.nonzero_between(t_nan - 0.2, t_nan + 0.2) >= 3 * 15
    for c in obs.cmds:
        v = np.array([x[1] for x in c if t_nan - 1 < x[0] < t_nan + 0.9])
        assert np.all(np.abs(np.diff(v)) < 0.05)  # no jump in the commands
    # the one-sample teleport of robot 3 (1 m) stopped the team (the jump rule) until its
    # pose had been consistent again for JUMP_HOLD_S, then control resumed
    from clustersync.hardware.bridge import JUMP_HOLD_S

    T_s = 1.0 / s.controller.rate_hz
    t_tp = next(b[0] for a, b in itertools.pairwise(obs.poses[2])
                if b[0] > t_nan and abs(b[1] - a[1]) > 0.5)
    stop = obs.first_zero_after(t_tp)
    assert stop - t_tp < 3 * T_s + 0.02
    resume = min(t for c in obs.cmds for t, v, w in c if t > stop and (v or w))
    assert JUMP_HOLD_S - T_s <= resume - t_tp < JUMP_HOLD_S + 6 * T_s
    assert obs.nonzero_between(stop + 0.005, resume - 0.005) == 0
    assert st["jump_stops"] == 1


@pytest.mark.slow
def test_estop_stops_until_released(fault_run):
    obs, tl, s = fault_run
    T_s = 1.0 / s.controller.rate_hz
    stop = obs.first_zero_after(tl["estop_on"])
    assert stop - tl["estop_on"] < 3 * T_s + 0.02
    assert obs.nonzero_between(stop + 0.005, tl["estop_off"]) == 0
    for c in obs.cmds:
        nz = [t for t, v, w in c if t > tl["estop_off"] and (v or w)]
        assert nz and nz[0] - tl["estop_off"] < 3 * T_s + 0.02
    assert tl["stats"]["estop_stops"] == 1


@pytest.mark.slow
def test_sigterm_sends_zero_commands(fault_run):
    obs, tl, _ = fault_run
    assert tl["returncode"] == 0, tl["stderr"]
    assert "SIGTERM" in tl["stderr"]
    assert tl["stats"]["stop_reason"] == "SIGTERM"
    for c in obs.cmds:
        after = [(v, w) for t, v, w in c if t > tl["sigterm"]]
        assert after and all(x == (0.0, 0.0) for x in after[-3:])
        assert c[-1][1:] == (0.0, 0.0)


@pytest.mark.slow
def test_bridge_run_writes_a_bag(fault_run):
    """The CLI logs the run to a rosbag2 (the bag module's BagLogger): commands, poses and
    the safety events are in it."""
    from clustersync.hardware.bag import read_bag

    _, tl, _ = fault_run
    assert (tl["bag"] / "metadata.yaml").exists()
    result = read_bag(tl["bag"])
    texts = " | ".join(text for _, text in result.events)
    for needle in ("control started", "watchdog: robot2 pose", "rejected pose of robot1: "
                   "non-finite", "rejected pose of robot3: jump", "e-stop: stopping all "
                   "robots", "shutdown (SIGTERM)"):
        assert needle in texts, texts
    assert len(result.t) > 400  # steps the controller ran (not the stopped ones)


@pytest.mark.slow
def test_loopback_only_sockets(fault_run):
    """The bridge's sockets are bound to 127.0.0.1 (transmit) or the wildcard (Cyclone
    binds its unicast receive sockets to INADDR_ANY whatever the configuration, and
    advertises and sends to 127.0.0.1 only); every wildcard socket drops datagrams from
    any address but 127.0.0.1 (the loopback socket filter of dds.open_participant); and
    nothing joined Cyclone's default SPDP group 239.255.0.1."""
    _, tl, _ = fault_run
    binds = tl["binds"]
    assert binds and any(b.startswith("127.0.0.1:") for b in binds)
    assert all(b.startswith(("127.0.0.1:", "0.0.0.0:")) for b in binds), binds
    assert "0100FFEF" not in tl["igmp"].upper()
    wild = tl["drops"]
    assert len(wild) == 2, wild  # Cyclone's discovery and data receive sockets
    for before, after_other, after_loopback in wild.values():
        assert after_other - before == 5  # every datagram from 127.0.0.2 dropped
        assert after_loopback == after_other  # none from 127.0.0.1


@pytest.mark.slow
def test_startup_refuses_missing_robot(loopback, warm):
    domain = dds_domain()
    sets = _sets(ros__domain_id=domain)
    vr = _start_virtual(loopback, "s1", sets, "--robots", "1,2", "--duration", "30")
    try:
        r = subprocess.run(cli_argv("bridge", "s1", *sets, "--set", "ros.startup_timeout=2",
                                "--quiet", "--no-bag"),
                           env=loopback, capture_output=True, text=True, timeout=90)
    finally:
        stop_process(vr)
    assert r.returncode == 2, r.stderr
    assert "error: start-up: no geometry_msgs/PoseStamped from robot3 (/robot3/pose)" in r.stderr
    assert "seen: robot1, robot2" in r.stderr


@pytest.mark.slow
def test_startup_refuses_swapped_start_with_unsigned_beta(loopback, warm):
    domain = dds_domain()
    P = cs.load_scenario("s1").initial_poses()[[0, 2, 1]]  # robots 2 and 3 swapped
    poses = json.dumps(P.tolist())
    sets = _sets(ros__domain_id=domain)
    vr = _start_virtual(loopback, "s1", [*sets, "--set", f"robots.initial_poses={poses}"],
                        "--duration", "30")
    try:
        r = subprocess.run(cli_argv("bridge", "s1", *sets, "--set", "controller.signed_beta=false",
                                "--quiet", "--no-bag"),
                           env=loopback, capture_output=True, text=True, timeout=90)
    finally:
        stop_process(vr)
    assert r.returncode == 2, r.stderr
    line = [x for x in r.stderr.splitlines() if x.startswith("error:")]
    assert len(line) == 1 and ("do not match their labels: robot3 is where robot2 should be, "
                               "robot2 is where robot3 should be") in line[0], r.stderr


@pytest.mark.slow
def test_dry_run_publishes_nothing_and_reads_odometry(loopback, warm, tmp_path):
    domain = dds_domain()
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.domain_id": domain,
                                                   "ros.input": "odometry"})
    sets = _sets(ros__domain_id=domain, ros__input="odometry")
    vr = _start_virtual(loopback, "s1", sets, "--duration", "30")
    obs = Observer(domain, s, poses=False)
    stats = tmp_path / "stats.json"
    try:
        r = subprocess.run(cli_argv("bridge", "s1", *sets, "--dry-run", "--duration", "2",
                                "--stats", str(stats), "--no-bag"),
                           env=loopback, capture_output=True, text=True, timeout=90)
        matched = [len(rd.get_matched_publications()) for rd in obs.cmd_readers]
    finally:
        obs.close()
        stop_process(vr)
    assert r.returncode == 0, r.stderr
    assert "dry run" in r.stderr
    st = json.loads(stats.read_text())
    assert st["periods"] == 101 and st["watchdog_stops"] == 0
    assert min(st["poses_accepted"]) > 50  # Odometry in
    assert all(not c for c in obs.cmds) and matched == [0, 0, 0]


# ---------------------------------------------------------------------------------------
# Fast DDS interoperability


@pytest.fixture(scope="module")
def fastdds_peer(tmp_path_factory) -> Path:
    if shutil.which("fastddsgen") is None:
        pytest.skip("fastddsgen is not installed (apt-get install fastddsgen libfastrtps-dev; "
                    ".ci/run installs them)")
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed")
    build = tmp_path_factory.mktemp("fastdds_peer")
    for cmd in (["cmake", "-S", str(PEER_SRC), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
                ["cmake", "--build", str(build), "-j2"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout + r.stderr
    exe = build / "fastdds_peer"
    assert exe.exists()
    return exe


@pytest.mark.slow
def test_fastdds_peer_interoperates(loopback, warm, fastdds_peer):
    """A Fast DDS robot 1 (C++, types from IDL by fastddsgen) and two virtual robots: the
    bridge must accept the peer's PoseStamped and the peer must receive sane Twists."""
    domain = dds_domain()
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.domain_id": domain})
    x, y, q = (float(a) for a in s.initial_poses()[0])
    peer = subprocess.Popen([str(fastdds_peer), "--profile", str(PEER_SRC / "loopback.xml"),
                             "--domain", str(domain), "--ns", "robot1", "--rate", "50",
                             "--duration", "25", "--x", repr(x), "--y", repr(y),
                             "--yaw", repr(q)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=loopback)
    vr = _start_virtual(loopback, "s1", _sets(ros__domain_id=domain), "--robots", "2,3",
                        "--duration", "30")
    log = Recorder()
    try:
        ready = json.loads(_wait_line(peer.stdout, "ready", 30))
        assert ready["cmd_type"] == "geometry_msgs::msg::dds_::Twist_"
        assert ready["pose_type"] == "geometry_msgs::msg::dds_::PoseStamped_"
        peer_binds = _udp_bindings(peer.pid)
        bridge = Bridge(s, logger=log, echo=None)
        stats = bridge.run(8.0)
    finally:
        p_out, _ = stop_process(peer)
        stop_process(vr)
    result = json.loads(p_out.strip().splitlines()[-1])
    # the bridge accepted the Fast DDS poses of robot 1 ...
    c = stats.counters
    assert c.poses_accepted[0] > 300, c
    assert c.watchdog_stops == 0 and c.rejected_jump == c.rejected_nonfinite == 0
    first = next(p for p in log.poses if p[1] == 0)
    assert first[2:] == pytest.approx((x, y, q), abs=1e-9)  # the pose, bit for bit
    # ... and the peer received the bridge's Twists: many, finite, within the limits,
    # moving, and zero at the end (shutdown)
    rob = s.robot()
    assert result["received"] >= 300 and result["nonfinite"] == 0
    assert result["nonzero"] >= 300
    assert 0.01 < result["max_abs_v"] <= rob.v_max
    assert result["max_abs_w"] <= rob.omega_max
    assert result["last_v"] == 0.0 and result["last_w"] == 0.0
    sent = [cmd for cmd in log.commands if cmd[1] == 0]
    assert max(abs(cmd[2]) for cmd in sent) == pytest.approx(result["max_abs_v"], rel=1e-12)
    # the Fast DDS participant bound only 127.0.0.1
    assert peer_binds and all(b.startswith("127.0.0.1:") for b in peer_binds), peer_binds


def test_twist_writer_reaches_peer_with_rmw_qos_defaults(loopback):
    """QoS compatibility as ROS 2 nodes use it: a reliable reader (``ros2 topic echo``
    default) and a best-effort one both receive the bridge's command writer; a best-effort
    sensor writer reaches the bridge's pose reader."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    domain = dds_domain()
    a, b = open_participant(domain), open_participant(domain)
    w = DataWriter(a, Topic(a, "rt/robot1/cmd_vel", M.Twist), qos=COMMAND_QOS.writer())
    rel = DataReader(b, Topic(b, "rt/robot1/cmd_vel", M.Twist), qos=COMMAND_QOS.reader())
    be = DataReader(b, Topic(b, "rt/robot1/cmd_vel", M.Twist),
                    qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5)))
    pw = DataWriter(b, Topic(b, "rt/robot1/pose", M.PoseStamped), qos=SENSOR_QOS.writer())
    pr = DataReader(a, Topic(a, "rt/robot1/pose", M.PoseStamped), qos=SENSOR_QOS.reader())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not (
            len(w.get_matched_subscriptions()) == 2 and pr.get_matched_publications()):
        time.sleep(0.02)
    assert len(w.get_matched_subscriptions()) == 2
    assert len(pr.get_matched_publications()) == 1
    w.write(M.twist(0.1, -0.2))
    pw.write(M.pose_stamped(1, 2, 3, 0, "world"))
    time.sleep(0.3)
    assert [m.angular.z for m in rel.take(10)] == [-0.2]
    assert [m.linear.x for m in be.take(10)] == [0.1]
    assert [m.pose.position.y for m in pr.take(10)] == [2.0]


def test_replace_keeps_bridge_settings():
    """The virtual robots re-time a scenario with dataclasses.replace; [ros] survives."""
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.namespaces": ["a", "b", "c"]})
    r = replace(s, controller=replace(s.controller, rate_hz=100.0))
    assert bridge_topics(r) == bridge_topics(s)
