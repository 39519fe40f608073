"""The bridge's safety promises (issue 9): labels, jumps, loopback sockets, command
timeout, saturation count, stats on refusal, disturbance clock, topic names, --dds-config,
doctests.

Every DDS participant of this process goes through ``dds.open_participant`` (loopback
configuration before the participant exists); subprocesses get the same XML in
``CYCLONEDDS_URI``. Each test uses its own domain id.
"""

from __future__ import annotations

import doctest
import itertools
import json
import math
import signal
import subprocess
import time

import numpy as np
import pytest

import clustersync as cs
from clustersync.errors import ClusterSyncError
from clustersync.hardware import labels as L
from clustersync.hardware import messages as M
from clustersync.hardware.bridge import (
    JUMP_HOLD_S,
    Bridge,
    ControlCore,
    TopicError,
    bridge_topics,
)
from clustersync.hardware.dds import (
    dds_topic,
    open_participant,
    ros_topic,
)
from clustersync.scenario import with_duration

from conftest import Recorder, cli_argv, dds_domain, stop_process

NS = 1_000_000_000
T = 20_000_000  # one control period at 50 Hz (ns)


def _virtual(env, scenario: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(cli_argv("virtual-robots", scenario, "--quiet", *extra), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class PoseWatcher:
    """Records every robot's published pose (reception time, x, y) in a thread."""

    def __init__(self, domain: int, s: cs.Scenario) -> None:
        import threading

        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from clustersync.hardware.dds import COMMAND_QOS, SENSOR_QOS

        self.p = p = open_participant(domain)
        t = bridge_topics(s)
        self.readers = [DataReader(p, Topic(p, dds_topic(x), M.PoseStamped),
                                   qos=SENSOR_QOS.reader()) for x in t["pose"]]
        self.cmd_readers = [DataReader(p, Topic(p, dds_topic(x), M.Twist),
                                       qos=COMMAND_QOS.reader()) for x in t["cmd"]]
        self.poses = [[] for _ in t["pose"]]
        self.cmds = [[] for _ in t["cmd"]]
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self):
        while not self._stop.is_set():
            now = time.monotonic()
            for i, r in enumerate(self.readers):
                for m in r.take(N=100):
                    if m.sample_info.valid_data:
                        self.poses[i].append((now, m.pose.position.x, m.pose.position.y))
            for i, r in enumerate(self.cmd_readers):
                for m in r.take(N=100):
                    if m.sample_info.valid_data:
                        self.cmds[i].append((now, m.linear.x, m.angular.z))
            time.sleep(0.002)

    def close(self):
        self._stop.set()
        self._th.join()

    def wait_first_pose(self, timeout: float = 60) -> float:
        end = time.monotonic() + timeout
        while not all(self.poses) and time.monotonic() < end:
            time.sleep(0.01)
        assert all(self.poses), "the virtual robots never published"
        return self.poses[0][0][0]


def _core_at(s: cs.Scenario, P: np.ndarray, log=None) -> ControlCore:
    core = ControlCore(s, log)
    for i, p in enumerate(P):
        assert core.offer_pose(i, *p, 0, 0)
    return core


# ---------------------------------------------------------------------------------------
# 1. labels


def _brute(measured, reference):
    n = len(reference)
    perms = np.array(list(itertools.permutations(range(n))))
    return perms, L.assignment_cost(measured, reference, perms)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_label_search_is_exact_against_brute_force(n):
    g = np.random.default_rng(n)
    for _ in range(15):
        ref = np.column_stack([g.uniform(-1, 1, (n, 2)), g.uniform(-3, 3, n)])
        meas = ref[g.permutation(n)].copy()
        meas[:, :2] += g.normal(0, 0.05, (n, 2))
        a = g.uniform(-3, 3)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        meas[:, :2] = meas[:, :2] @ R.T + [2.0, -1.0]
        meas[:, 2] += a
        perms, J = _brute(meas, ref)
        r = L.label_assignment(meas, ref)
        assert L.assignment_cost(meas, ref, r.best) == pytest.approx(J.min(), abs=1e-9)
        not_id = np.any(perms != np.arange(n), axis=1)
        assert r.residual_other ** 2 == pytest.approx(J[not_id].min(), abs=1e-9)


def test_hungarian_matches_brute_force():
    g = np.random.default_rng(7)
    for n in range(1, 7):
        perms = np.array(list(itertools.permutations(range(n))))
        for _ in range(30):
            C = g.uniform(0, 1, (n, n))
            best = C[np.arange(n), perms].sum(1).min()
            assert C[np.arange(n), L.assign(C)].sum() == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize("name", ["s1", "far-start", "pair", "s5"])
def test_labels_refuse_swaps_cyclic_relabels_and_mirror_images(name):
    s = cs.load_scenario(name)
    P = s.initial_poses()
    n = len(P)
    ok = L.label_assignment(P, P)
    assert ok.ok and ok.best.tolist() == list(range(n))
    # batched: every relabelling of the start at once
    perms = [list(p) for p in itertools.permutations(range(n)) if list(p) != list(range(n))]
    r = L.label_assignment(np.stack([P[p] for p in perms]), P)
    assert r.ok.shape == (len(perms),) and not r.ok.any()
    assert not np.any(np.all(r.best == np.arange(n), axis=-1))  # none best as labelled
    # the mirror image (x → −x, headings mirrored), also moved and rotated
    Mir = P.copy()
    Mir[:, 0] *= -1
    Mir[:, 2] = math.pi - Mir[:, 2]
    Mir[:, :2] += [0.3, 0.2]
    assert not bool(L.label_assignment(Mir, P).ok)
    # the correct start, moved, rotated (headings with it) and noisy: accepted
    a = 0.7
    Rm = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    Q = P.copy()
    Q[:, :2] = P[:, :2] @ Rm.T + [1.0, -0.5] + np.random.default_rng(0).normal(0, 0.02,
                                                                            (n, 2))
    Q[:, 2] += a
    assert bool(L.label_assignment(Q, P).ok)


def test_cyclic_relabel_keeps_the_turning_sense_but_is_refused():
    """The issue's case: robot 1's pose on robot 2's topic, 2's on 3's, 3's on 1's."""
    s = cs.load_scenario("s1")
    P = s.initial_poses()
    cyc = P[[2, 0, 1]]  # topic i carries robot (i − 1)'s pose
    from clustersync.kinematics import cluster_forward

    beta = cluster_forward(cyc)[8]
    assert beta > 0  # same turning sense as the scenario's start: the old check passed
    core = _core_at(s, cyc)
    with pytest.raises(ClusterSyncError, match=r"do not match their labels: robot2 is "
                                               r"where robot1 should be, robot3 is where "
                                               r"robot2 should be, robot1 is where robot3"):
        core.check_start()
    core = _core_at(s, P)
    core.check_start()  # the right labels start


@pytest.mark.slow
def test_bridge_refuses_cyclic_relabel_over_dds_and_writes_stats(loopback, tmp_path):
    """Virtual robots with their namespaces rotated (robot1's pose on robot2's topic …):
    the bridge refuses with exit 2, names the robots, sends nothing but zeros, and
    --stats is written although start-up was refused."""
    domain = dds_domain()
    stats = tmp_path / "stats.json"
    vr = _virtual(loopback, "s1", "--set", f"ros.domain_id={domain}", "--set",
                  'ros.namespaces=["robot2","robot3","robot1"]', "--duration", "40")
    try:
        r = subprocess.run(cli_argv("bridge", "s1", "--set", f"ros.domain_id={domain}",
                                "--quiet", "--no-bag", "--stats", str(stats)),
                           env=loopback, capture_output=True, text=True, timeout=90)
    finally:
        stop_process(vr)
    assert r.returncode == 2, r.stderr
    line = [x for x in r.stderr.splitlines() if x.startswith("error:")]
    assert len(line) == 1 and "do not match their labels" in line[0], r.stderr
    # virtual robot 1 publishes on robot2's topic, so "robot2" stands at robot 1's place
    assert ("robot2 is where robot1 should be, robot3 is where robot2 should be, robot1 is "
            "where robot3 should be") in line[0]
    assert "Traceback" not in r.stderr
    st = json.loads(stats.read_text())
    assert st["stop_reason"] == "start-up refused" and "labels" in st["refused"]
    assert st["periods"] == 0 and min(st["poses_accepted"]) >= 1


# ---------------------------------------------------------------------------------------
# 2. jumps


def test_persistent_offset_is_never_accepted_by_time_alone():
    """The old gate (max_jump + v_max × elapsed) accepted a 2 m offset after 6.8 s."""
    s = cs.load_scenario("s1")
    P = s.initial_poses()
    core = _core_at(s, P)
    core.check_start()
    core.start()
    off = P.copy()
    off[2, 0] += 2.0
    for k in range(1, 1000):  # 20 s of the offset pose
        t = k * T
        for i in range(3):
            core.offer_pose(i, *off[i], t, t)
        out = core.step(k, t, t)
        assert np.all(out.commands == 0) and "jump" in out.stopped
    assert core.poses[2, 0] == P[2, 0]
    assert core.counters.jump_stops == 1 and core.counters.rejected_jump == 999


def test_jump_then_back_resumes_after_the_hold_and_operator_confirms_a_new_pose():
    s = cs.load_scenario("s1")
    P = s.initial_poses()
    log = Recorder()
    core = _core_at(s, P, log)
    core.check_start()
    core.start()
    hold = round(JUMP_HOLD_S * NS / T)
    # a one-sample glitch: stopped until back for JUMP_HOLD_S
    k = 1
    bad = P.copy()
    bad[0, 1] += 1.0
    for i in range(3):
        core.offer_pose(i, *bad[i], k * T, k * T)
    assert core.step(k, k * T, k * T).stopped == ("jump",)
    stopped = 1
    while True:
        k += 1
        for i in range(3):
            core.offer_pose(i, *P[i], k * T, k * T)
        out = core.step(k, k * T, k * T)
        if not out.stopped:
            break
        stopped += 1
    assert hold <= stopped <= hold + 2 and np.any(out.commands != 0)
    # a new place, steady: refused by every rule; an e-stop cycle before it is steady
    # confirms nothing, one after it confirms it
    new = P.copy()
    new[1, 0] += 1.5
    k += 1
    t_jump = k * T
    for j in range(3 * hold):
        t = t_jump + j * T
        for i in range(3):
            core.offer_pose(i, *new[i], t, t)
        if j == 2:
            core.offer_estop(True, t, t)
            core.offer_estop(False, t, t)
        out = core.step(k + j, t, t)
        assert np.all(out.commands == 0)
    assert core.counters.confirmed_poses == 0
    assert any("not confirmed" in e for _, e in log.events)
    assert any("cycle the e-stop" in e for _, e in log.events)
    core.offer_estop(True, t, t)
    core.offer_estop(False, t, t)
    assert core.counters.confirmed_poses == 1 and core.poses[1, 0] == new[1, 0]
    t += T
    for i in range(3):
        assert core.offer_pose(i, *new[i], t, t)
    assert core.step(k + 3 * hold, t, t).stopped == ()


@pytest.mark.slow  # 6-8 s
def test_team_is_never_driven_on_a_jumped_pose_over_dds(loopback):
    """Virtual robots whose robot 3 pose jumps 0.3 m and stays there (a persistent
    motion-capture offset), with ros.max_jump = 0.05 m: the old gate accepted it after
    (0.3 − 0.05) / 0.22 = 1.1 s and drove the team on it. Now every command after the jump
    is zero until the end."""
    domain = dds_domain()
    s = with_duration(cs.with_overrides(cs.load_scenario("s1"), {
        "ros.domain_id": domain, "ros.max_jump": 0.05}), 5.0)
    w = PoseWatcher(domain, s)
    vr = _virtual(loopback, "s1", "--set", f"ros.domain_id={domain}", "--duration", "30",
                  "--offset", "3:2.5:0.3:0.0")
    log = Recorder()
    try:
        w.wait_first_pose()
        stats = Bridge(s, logger=log, echo=None).run(4.5)
    finally:
        stop_process(vr)
        w.close()
    c = stats.counters
    t_jump = next(t for t, e in log.events if "jump of" in e)
    after = [x for x in log.commands if x[0] > t_jump + 2 * T]
    before = [x for x in log.commands if x[0] < t_jump]
    assert any(v for _, _, v, _ in before)  # driven before the jump
    assert len(after) >= 3 * 80 and all(v == 0 and om == 0 for _, _, v, om in after)
    assert c.jump_stops == 1 and c.rejected_jump > 50
    assert not any(i == 2 and x > 1.4 for _, i, x, _, _ in log.poses)  # never accepted


# ---------------------------------------------------------------------------------------
# 3. loopback receive sockets


@pytest.mark.slow
def test_loopback_receive_sockets_drop_other_senders(loopback):
    """Cyclone binds two receive sockets to 0.0.0.0 whatever the configuration; in
    loopback mode both drop datagrams whose source is not 127.0.0.1 (kernel socket
    filter). Without the filter the 127.0.0.2 datagrams are delivered (no drops)."""
    import socket
    from pathlib import Path

    from clustersync.hardware import dds

    open_participant(dds_domain())

    def table():
        out = {}
        for line in Path("/proc/self/net/udp").read_text().splitlines()[1:]:
            f = line.split()
            out[f[9]] = (f[1], int(f[-1]))
        return out

    wild = dds._wildcard_udp_sockets()
    assert len(wild) >= 2
    for inode in wild:
        addr, drops = table()[inode]
        port = int(addr.split(":")[1], 16)
        for src, expect in (("127.0.0.2", 5), ("127.0.0.1", 0)):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
                sk.bind((src, 0))
                for _ in range(5):
                    sk.sendto(b"not RTPS", ("127.0.0.1", port))
            time.sleep(0.05)
            now = table()[inode][1]
            assert now - drops == expect, (src, addr)
            drops = now


# ---------------------------------------------------------------------------------------
# 4. command timeout


@pytest.mark.slow  # 6-8 s
def test_virtual_robots_stop_within_the_timeout_after_sigkill_of_the_bridge(loopback):
    from clustersync.hardware.virtual import COMMAND_TIMEOUT_S

    assert COMMAND_TIMEOUT_S == 0.5
    domain = dds_domain()
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.domain_id": domain})
    w = PoseWatcher(domain, s)
    vr = _virtual(loopback, "s1", "--set", f"ros.domain_id={domain}", "--duration", "30")
    bridge = subprocess.Popen(cli_argv("bridge", "s1", "--set", f"ros.domain_id={domain}",
                                   "--no-bag", "--duration", "60"), env=loopback,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        w.wait_first_pose()
        end = time.monotonic() + 60
        while not all(any(v for _, v, _ in c) for c in w.cmds) and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(1.0)  # driving
        t_kill = time.monotonic()
        bridge.send_signal(signal.SIGKILL)
        bridge.wait(10)
        time.sleep(1.8)
    finally:
        if bridge.poll() is None:
            bridge.kill()
        stop_process(vr)
        w.close()
    last_cmd = max(c[-1][0] for c in w.cmds)
    assert last_cmd < t_kill + 0.05 and any(v for c in w.cmds for _, v, _ in c[-3:])

    def at(i, t):
        return np.array(min(w.poses[i], key=lambda p: abs(p[0] - t))[1:])

    for i in range(3):
        speed = np.linalg.norm(at(i, t_kill) - at(i, t_kill - 0.5)) / 0.5
        assert speed > 0.02  # it was moving
        # stopped by t_kill + timeout (+ the motor lag and one capture period)
        moved = np.linalg.norm(at(i, t_kill + 1.7) - at(i, t_kill + COMMAND_TIMEOUT_S + 0.2))
        assert moved < 0.002, (i, moved, speed)


# ---------------------------------------------------------------------------------------
# 5. saturated commands


def test_saturated_commands_are_counted():
    s = cs.with_overrides(cs.load_scenario("s1"), {"controller.k": 20.0,
                                                   "controller.k_q": 40.0})
    P = s.initial_poses()
    core = _core_at(s, P)
    core.check_start()
    core.start()
    g = np.random.default_rng(3)
    expected = 0
    for k in range(100):
        Q = P + g.normal(0.0, [0.02, 0.02, 0.5], P.shape)
        for i in range(3):
            core.offer_pose(i, *Q[i], k * T, k * T)
        out = core.step(k, k * T, k * T)
        expected += int(np.count_nonzero(out.diagnostics.saturated))
    assert expected > 50
    assert core.counters.saturated_commands == expected


# ---------------------------------------------------------------------------------------
# 6. disturbances on the bridge's control clock


@pytest.mark.slow  # 6-8 s
def test_kick_lands_at_its_control_time(loopback, tmp_path):
    domain = dds_domain()
    scen = tmp_path / "kick.toml"
    scen.write_text('name = "kick"\nduration = 20.0\n[trajectory]\npreset = "S1"\n'
                    f'[ros]\ndomain_id = {domain}\n'
                    '[[disturbances]]\ntype = "kick"\nrobot = 1\ntime = 1.5\ndx = 0.1\n')
    s = cs.load_scenario(str(scen))
    w = PoseWatcher(domain, s)
    vr = _virtual(loopback, str(scen), "--duration", "30")
    try:
        t0 = w.wait_first_pose()
        time.sleep(max(0.0, t0 + 2.5 - time.monotonic()))  # the virtual clock is at 2.5 s
        Bridge(s, echo=None).run(3.0)
    finally:
        stop_process(vr)
        w.close()
    first_cmd = w.cmds[0][0][0]
    p = w.poses[0]
    t_kick = next(b[0] for a, b in itertools.pairwise(p) if abs(b[1] - a[1]) > 0.05)
    assert t_kick > t0 + 2.5  # not at 1.5 s of the virtual robots' clock
    assert abs(t_kick - (first_cmd + 1.5)) < 0.1, (t_kick - first_cmd)


# ---------------------------------------------------------------------------------------
# 7. topic names


def test_bag_and_wire_use_one_topic_function(tmp_path):
    from clustersync.hardware import bag

    assert not hasattr(bag, "robot_topic")
    s = cs.with_overrides(cs.load_scenario("s1"), {"ros.pose_topic": "mocap/pose"})
    t = bridge_topics(s)
    assert t["pose"] == ["/robot1/mocap/pose", "/robot2/mocap/pose", "/robot3/mocap/pose"]
    log = bag.BagLogger(tmp_path / "b", s)
    log.close()
    meta = (tmp_path / "b" / "metadata.yaml").read_text()
    for name in t["pose"] + t["cmd"]:
        assert name in meta
    assert ros_topic("robot1", "/mocap/pose") == "/mocap/pose"


@pytest.mark.parametrize("field", ["pose_topic", "odom_topic", "cmd_topic"])
def test_absolute_per_robot_topic_is_refused(field):
    s = cs.with_overrides(cs.load_scenario("s1"), {f"ros.{field}": "/mocap/x"})
    with pytest.raises(TopicError, match=rf"^ros\.{field}: '/mocap/x' is absolute, so all "
                                         r"3 robots would share it"):
        bridge_topics(s)
    assert issubclass(TopicError, ClusterSyncError)


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_absolute_topic_cli_error_line():
    r = subprocess.run(cli_argv("bridge", "s1", "--set", "ros.pose_topic=/mocap/pose",
                            "--no-bag"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "error: ros.pose_topic: '/mocap/pose' is absolute, so all 3 robots would share it; "
        "give a name relative to the robot namespaces, e.g. 'pose'"]


# ---------------------------------------------------------------------------------------
# 8. --dds-config


@pytest.mark.slow  # 6-8 s
def test_dds_config_needs_interface(tmp_path):
    f = tmp_path / "c.xml"
    f.write_text("<CycloneDDS/>")
    for cmd in ("bridge", "virtual-robots"):
        r = subprocess.run(cli_argv(cmd, "s1", "--dds-config", str(f)), capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2
        assert r.stderr.strip().splitlines() == [
            "error: --dds-config: only with --interface (without it the bridge is loopback "
            "only and takes no DDS configuration)"]
    r = subprocess.run(cli_argv("bridge", "s1", "--interface", "lo", "--dds-config",
                            str(tmp_path / "missing.xml")), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("error: --dds-config: cannot read")
    f.write_text("<Other/>")
    r = subprocess.run(cli_argv("bridge", "s1", "--interface", "lo", "--dds-config", str(f)),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "expected a <CycloneDDS> document" in r.stderr


@pytest.mark.slow
def test_dds_config_is_used_with_interface(loopback, tmp_path):
    """The user's XML is merged (its tracing output appears) on the loopback interface,
    kept unicast-only by that same file."""
    trace = tmp_path / "cdds.log"
    f = tmp_path / "c.xml"
    f.write_text('<?xml version="1.0"?>\n<CycloneDDS xmlns="https://cdds.io/config"><Domain '
                 'Id="any"><General><AllowMulticast>false</AllowMulticast></General>'
                 '<Discovery><Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
                 f'<Tracing><Category>config</Category><OutputFile>{trace}</OutputFile>'
                 '</Tracing></Domain></CycloneDDS>')
    r = subprocess.run(cli_argv("virtual-robots", "s1", "--set", f"ros.domain_id={dds_domain()}",
                            "--interface", "127.0.0.1", "--dds-config", str(f),
                            "--duration", "0.5", "--quiet"),
                       env=loopback, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    text = trace.read_text()
    assert "127.0.0.1" in text and "AllowMulticast" in text


# ---------------------------------------------------------------------------------------
# 10. doctests of the hardware layer


@pytest.mark.parametrize("module", [M, L])
def test_hardware_doctests_run(module):
    res = doctest.testmod(module)
    assert res.attempted > 0 and res.failed == 0
