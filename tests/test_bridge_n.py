"""The bridge and the virtual robots for any number of robots (issue 11, formations spec §3):
n namespaces, the start-up assignment test for every n (swaps, cyclic relabels and mirror
images refused, the robots named), the desired-formation limit check on the ``frame``
definition, every safety rule stopping all of a six-robot team for one bad robot, and
six robots over real Cyclone DDS on loopback.

The six-robot lockstep run against the simulation is ``test_end_to_end_matches_simulation``
in ``test_bridge.py`` (parametrized over three and six robots).

Every DDS participant of this process goes through ``dds.open_participant`` (loopback
configuration before the participant exists); subprocesses get the same XML in
``CYCLONEDDS_URI``. Each test uses its own domain id.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import time

import numpy as np
import pytest

import clustersync as cs
from clustersync.errors import ClusterSyncError
from clustersync.formations import MorphStep, formation_trajectory, preset_positions
from clustersync.hardware.bridge import Bridge, ControlCore, bridge_topics
from clustersync.hardware.control import _desired_cluster
from clustersync.hardware.dds import open_participant
from clustersync.kinematics import cluster_inverse
from clustersync.scenario import ScenarioError
from clustersync.scenario.specs import RosSpec
from clustersync.trajectories import Signal, robot_references

from conftest import Recorder, cli_argv, dds_domain, stop_process

T = 20_000_000  # one control period at 50 Hz (ns)

#: A hexagon of six robots on the S1 circle with a ring coupling graph.
HEX6 = {"robots.count": 6, "formation.shape": "polygon", "formation.radius": 0.6,
        "controller.coupling.kind": "graph", "controller.coupling.topology": "ring",
        "controller.coupling.weight": 0.3}


def polygon(n: int, **over) -> cs.Scenario:
    """S1 with n robots in a polygon of radius max(0.6, 0.08 n) m (sides ≥ 0.49 m), each
    started a few cm and a few degrees off its place (distinct, deterministic offsets)."""
    g = np.random.default_rng(n)
    off = np.column_stack([g.uniform(-0.04, 0.04, (n, 2)), g.uniform(-0.3, 0.3, n)])
    return cs.with_overrides(cs.load_scenario("s1"), {
        "robots.count": n, "formation.shape": "polygon", "formation.radius": max(0.6, 0.08 * n),
        "robots.initial_offset": off.tolist(), **over})


def core_at(s: cs.Scenario, P: np.ndarray, log=None) -> ControlCore:
    """A core that has accepted the measured start P (at time 0)."""
    core = ControlCore(s, log)
    for i, p in enumerate(P):
        assert core.offer_pose(i, *p, 0, 0)
    return core


def refusal(s: cs.Scenario, P: np.ndarray) -> str:
    """The start-up refusal of the measured start P (fails if P is accepted)."""
    with pytest.raises(ClusterSyncError) as info:
        core_at(s, P).check_start()
    text = str(info.value)
    assert text.startswith("start-up: ")
    return text


def named(sigma, names) -> str:
    """The message part naming the robots of a relabelling: topic i carries robot
    sigma[i]'s pose, so robot ``names[i]`` stands where ``names[sigma[i]]`` should be."""
    inv = np.argsort(sigma)
    return ", ".join(f"{names[int(inv[j])]} is where {names[j]} should be"
                     for j in range(len(sigma)) if inv[j] != j)


def mirror(P: np.ndarray) -> np.ndarray:
    """The mirror image (x → −x, headings mirrored), moved away and turned."""
    M = P.copy()
    M[:, 0] *= -1.0
    M[:, 2] = math.pi - M[:, 2]
    return rigid(M, 0.4, [0.3, -0.2])


def rigid(P: np.ndarray, a: float, t) -> np.ndarray:
    """P rotated by a (headings with it) about the origin and moved by t."""
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    Q = P.copy()
    Q[:, :2] = P[:, :2] @ R.T + t
    Q[:, 2] += a
    return Q


# ---------------------------------------------------------------------------------------
# namespaces and topics


def test_namespaces_and_topics_for_any_n():
    assert RosSpec().robot_namespaces(6) == tuple(f"robot{i}" for i in range(1, 7))
    assert len(RosSpec().robot_namespaces(20)) == 20
    names = [f"tb{i}" for i in range(6)]
    s = cs.with_overrides(cs.load_scenario("s1"), {**HEX6, "ros.namespaces": names})
    assert s.ros.robot_namespaces(6) == tuple(names)
    with pytest.raises(ScenarioError, match=r"ros\.namespaces.*expected 3 namespaces"):
        s.ros.robot_namespaces(3)
    t = bridge_topics(s)
    assert t["cmd"] == [f"/tb{i}/cmd_vel" for i in range(6)]
    assert t["input"] == [f"/tb{i}/pose" for i in range(6)]
    with pytest.raises(ScenarioError, match=r"ros\.namespaces"):
        cs.with_overrides(cs.load_scenario("s1"), {**HEX6, "ros.namespaces": names[:5]})


# ---------------------------------------------------------------------------------------
# the start-up assignment test, for every n


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8, 10])
def test_start_refuses_swaps_cyclic_relabels_and_mirror_images(n):
    s = polygon(n)
    P = s.initial_poses()
    names = list(s.ros.robot_namespaces(n))
    core = core_at(s, P)
    core.check_start()  # the right labels start
    core = core_at(s, rigid(P, 0.9, [-0.5, 0.4]))  # ... also moved and turned
    core.check_start()
    far = list(range(n))  # robots 1 and n swapped (not neighbours in the labels for n > 2)
    far[0], far[-1] = far[-1], far[0]
    cases = {"swap": far, "last two": [*range(n - 2), n - 1, n - 2],
             "cyclic": list(np.roll(np.arange(n), 1)),
             "cyclic back": list(np.roll(np.arange(n), -1))}
    for what, sigma in cases.items():
        text = refusal(s, P[sigma])
        assert "do not match their labels" in text, (what, text)
        assert named(sigma, names) in text, (what, text)
    if n == 2:  # two robots have no handedness: the mirrored pair is a rotated pair, and
        return  # here the headings lie almost along the pair's axis, so it nearly fits
    text = refusal(s, mirror(P))
    assert "labels" in text and "mirror image" in text, text


def test_six_robot_refusals_name_the_robots():
    s = polygon(6)
    P = s.initial_poses()
    text = refusal(s, P[[0, 1, 4, 3, 2, 5]])  # robots 3 and 5 swapped
    assert ("do not match their labels: robot5 is where robot3 should be, robot3 is where "
            "robot5 should be") in text
    assert "robot1 at (" in text and "robot6 at (" in text  # every measured pose listed
    text = refusal(s, P[[5, 0, 1, 2, 3, 4]])  # topic i carries robot i − 1's pose
    assert ("robot2 is where robot1 should be, robot3 is where robot2 should be, robot4 is "
            "where robot3 should be, robot5 is where robot4 should be, robot6 is where "
            "robot5 should be, robot1 is where robot6 should be") in text


def test_no_n3_chirality_shortcut():
    """A cyclic relabel of three robots keeps their turning sense (the old n = 3 chirality
    test let it through): the assignment test refuses it like any other relabel."""
    s = cs.load_scenario("s1")
    P = s.initial_poses()
    cyc = P[[2, 0, 1]]
    assert np.sign(cs.cluster_forward(cyc)[8]) == np.sign(cs.cluster_forward(P)[8])
    assert "robot2 is where robot1 should be" in refusal(s, cyc)


# ---------------------------------------------------------------------------------------
# the desired formation's limits (frame definition)


def test_desired_cluster_places_the_position_variables():
    s = cs.with_overrides(cs.load_scenario("s1"), HEX6)
    traj = s.trajectory_object()
    t = np.linspace(0.0, 30.0, 7)
    full = _desired_cluster(traj, t)
    assert full.shape == (7, 18)
    pos = cluster_inverse(full, definition=traj.definition)[..., :2]
    np.testing.assert_allclose(pos, robot_references(traj, t).positions, atol=1e-12)


def test_start_refuses_a_desired_formation_that_comes_too_close():
    """The bridge checks the desired formation over the run it is asked for (which may be
    longer than the scenario's): here a hexagon shrinking to 0.15 m at t = 20 s."""
    s = polygon(6)
    core = core_at(s, s.initial_poses())
    core.check_start()
    small = preset_positions("polygon", 6, radius=0.15)
    core.trajectory = formation_trajectory(
        Signal(0.8), Signal(0.0), Signal(0.0), preset_positions("polygon", 6, radius=0.6),
        morph=[MorphStep(start=20.0, duration=5.0, positions=small)])
    core.check_start(duration=10.0)  # still a 0.6 m hexagon
    with pytest.raises(ClusterSyncError, match=r"start-up: desired trajectory: robots \d "
                                               r"and \d are 0\.15 m apart, below min_side"):
        core.check_start(duration=30.0)


# ---------------------------------------------------------------------------------------
# one bad robot stops all six


#: (the bad robot's fault, the stop cause, a word of the stop event besides its name)
BAD = [("stale", "watchdog", "ms old"), ("nonfinite", "watchdog", "ms old"),
       ("jump", "jump", "jumped"), ("singular", "singular", "robot3")]


@pytest.mark.parametrize(("bad", "cause", "word"), BAD, ids=[b[0] for b in BAD])
def test_one_bad_pose_among_six_stops_all_six(bad, cause, word):
    """From period 10 robot4 goes silent, sends only NaN, jumps 0.8 m for one sample (and
    is back at its place the next), or walks onto robot3 (in steps within the jump gate):
    all six robots get zero commands, the stop event names robot4, and the team is driven
    again only when the fault is gone (the jump: after 0.25 s of consistent poses)."""
    s = polygon(6)
    log = Recorder()
    P = s.initial_poses()
    core = core_at(s, P, log)
    core.check_start()
    core.start()
    bot = 3  # robot4
    stopped = []
    for k in range(40):
        t = k * T
        Q = P.copy()
        if bad == "singular" and k >= 10:
            Q[bot, :2] += min(1.0, (k - 9) / 10) * 0.9 * (P[2, :2] - P[bot, :2])
        for i in range(6):
            if i == bot and k >= 10 and bad in ("stale", "nonfinite"):
                if bad == "nonfinite":
                    assert not core.offer_pose(i, math.nan, Q[i, 1], Q[i, 2], t, t)
                continue
            if i == bot and k == 10 and bad == "jump":
                assert not core.offer_pose(i, Q[i, 0] + 0.8, Q[i, 1], Q[i, 2], t, t)
                continue
            assert core.offer_pose(i, *Q[i], t, t)
        out = core.step(k, t, t)
        assert out.commands.shape == (6, 2)
        if out.stopped:
            assert out.stopped == (cause,) and np.all(out.commands == 0)
            assert out.diagnostics is None
            stopped.append(k)
        else:
            assert np.all(np.any(out.commands != 0, axis=-1)), k  # every robot driven
    c = core.counters
    event = next(e for _, e in log.events if e.startswith(cause.replace("jump", "jump:")))
    assert "robot4" in event and word in event and "stopping all robots" in event, event
    if bad in ("stale", "nonfinite"):
        # the last good pose at period 9; 4 periods later it is older than 3 periods
        assert stopped == list(range(13, 40)) and c.watchdog_stops == 1
        assert c.rejected_nonfinite == (30 if bad == "nonfinite" else 0)
    elif bad == "jump":
        # rejected at 10; consistent from 11 on; 0.25 s = 12.5 periods later: driven again
        assert stopped == list(range(10, 24)) and c.jump_stops == 1 and c.rejected_jump == 1
    else:
        assert stopped and stopped == list(range(stopped[0], 40)) and 12 <= stopped[0] <= 19
        assert c.singular_stops == 1 and c.rejected_jump == 0
    assert c.stopped_periods == len(stopped)


# ---------------------------------------------------------------------------------------
# six robots over DDS on loopback

HEX6_SETS = [a for k, v in HEX6.items() for a in ("--set", f"{k}={v}")]


def _virtual(env, *sets: str) -> subprocess.Popen:
    return subprocess.Popen(cli_argv("virtual-robots", "s1", *HEX6_SETS, *sets,
                                     "--duration", "40"),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow  # ~8 s
def test_virtual_robots_serve_six_and_the_bridge_drives_them(loopback, tmp_path):
    """``clustersync virtual-robots`` and ``clustersync bridge`` as processes, six robots,
    4 s of real-time control: every robot's poses reach the bridge and every robot's
    commands reach the virtual robots; no pose is rejected, no jump or singular stop."""
    domain = dds_domain()
    sets = ["--set", f"ros.domain_id={domain}"]
    stats = tmp_path / "stats.json"
    vr = _virtual(loopback, *sets)
    try:
        r = subprocess.run(cli_argv("bridge", "s1", *HEX6_SETS, *sets, "--duration", "4",
                                    "--quiet", "--no-bag", "--stats", str(stats)),
                           env=loopback, capture_output=True, text=True, timeout=120)
    finally:
        _, v_err = stop_process(vr)
    assert r.returncode == 0, r.stderr
    st = json.loads(stats.read_text())
    assert len(st["poses_accepted"]) == 6 and min(st["poses_accepted"]) > 100, st
    assert st["rejected_nonfinite"] == st["rejected_jump"] == 0
    assert st["jump_stops"] == st["singular_stops"] == st["command_stops"] == 0
    assert st["periods"] >= 150
    done = next(x for x in v_err.splitlines() if x.startswith("virtual robots done: "))
    summary = json.loads(done.removeprefix("virtual robots done: "))
    assert len(summary["commands_received"]) == 6 and min(summary["commands_received"]) > 100
    assert min(summary["published"]) > 100
    assert "virtual robots: 6 burger" in v_err


@pytest.mark.slow  # ~6 s
def test_bridge_refuses_a_cyclic_relabel_of_six_over_dds(loopback):
    """Virtual robots with their six namespaces rotated (robot1's pose on robot2's topic
    …): the bridge process refuses with exit 2 and one error line naming all six."""
    domain = dds_domain()
    sets = ["--set", f"ros.domain_id={domain}"]
    rotated = json.dumps([f"robot{(i + 1) % 6 + 1}" for i in range(6)])
    vr = _virtual(loopback, *sets, "--quiet", "--set", f"ros.namespaces={rotated}")
    try:
        r = subprocess.run(cli_argv("bridge", "s1", *HEX6_SETS, *sets, "--quiet", "--no-bag"),
                           env=loopback, capture_output=True, text=True, timeout=120)
    finally:
        stop_process(vr)
    assert r.returncode == 2, r.stderr
    line = [x for x in r.stderr.splitlines() if x.startswith("error:")]
    assert len(line) == 1 and "do not match their labels" in line[0], r.stderr
    assert ("robot2 is where robot1 should be, robot3 is where robot2 should be, robot4 is "
            "where robot3 should be, robot5 is where robot4 should be, robot6 is where "
            "robot5 should be, robot1 is where robot6 should be") in line[0]
    assert "Traceback" not in r.stderr


def _refused_over_dds(s: cs.Scenario, served: cs.Scenario) -> str:
    """Virtual robots of ``served`` and a bridge of ``s`` in this process: the bridge's
    start-up refusal."""
    from clustersync.hardware.virtual import VirtualRobots

    vr = VirtualRobots(served, participant=open_participant(s.ros.domain_id), echo=None)
    bridge = Bridge(s, echo=None)
    deadline = time.monotonic() + 20
    while not all(len(w.get_matched_subscriptions()) for w in vr._pose_writers.values()):
        assert time.monotonic() < deadline, "no DDS match"
        time.sleep(0.01)
    try:
        vr.sample(0, time.time_ns())
        with pytest.raises(ClusterSyncError) as info:
            bridge.wait_for_robots(timeout=10)
    finally:
        bridge.shutdown()
    assert bridge.core.missing() == []  # every pose arrived: refused for the labels
    return str(info.value)


@pytest.mark.parametrize("kind", ["swap", "mirror"])
def test_bridge_refuses_a_swapped_or_mirrored_six_over_dds(loopback, kind):
    s = cs.with_overrides(polygon(6), {"ros.domain_id": dds_domain()})
    P = s.initial_poses()
    if kind == "swap":  # robot3's pose on robot5's topic and back
        names = ["robot1", "robot2", "robot5", "robot4", "robot3", "robot6"]
        served = cs.with_overrides(s, {"ros.namespaces": names})
    else:
        served = cs.with_overrides(s, {"robots.initial_offset": None,
                                       "robots.initial_poses": mirror(P).tolist()})
    text = _refused_over_dds(s, served)
    assert text.startswith("start-up: the measured robots do not match their labels"), text
    if kind == "swap":
        assert ("robot5 is where robot3 should be, robot3 is where robot5 should be"
                in text), text
    else:
        # the mirror image's best fit pairs robots across the mirror axis; they are named
        assert "mirror image" in text and re.search(r"robot\d is where robot\d should be",
                                                    text), text
