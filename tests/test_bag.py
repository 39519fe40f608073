"""rosbag2 (MCAP) logging: export of a simulated run, reading back with rosbags and with the
independent ``mcap-ros2-support`` reader, ``read_bag`` metrics equal to the simulator's,
``clustersync analyze``, recovery of a damaged bag, and a logger killed with SIGKILL.

Bags are read with two readers that share no code with the writer: ``rosbags``' own
Reader (through metadata.yaml) and ``mcap_ros2.reader.read_ros2_messages`` (the MCAP file).
"""

from __future__ import annotations

import collections
import contextlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from clustersync import Diagnostics, default_scenario, load_scenario, simulate, with_overrides
from clustersync.cli import main, metrics_summary
from clustersync.controllers import empty_diagnostics
from clustersync.errors import RangeError, ShapeError
from clustersync.hardware import bag as B
from clustersync.hardware.bag import schema as S
from clustersync.io import write_run
from clustersync.plotting import FIGURE_KINDS
from clustersync.scenario import scenario_from_dict

from conftest import bag_logging_child

with warnings.catch_warnings():  # its module docstring is a deprecation notice for mcap_ros1
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

TS = get_typestore(Stores.ROS2_HUMBLE)
N = 3
POSES = [f"/robot{i + 1}/pose" for i in range(N)]
TRUTH = [f"/robot{i + 1}/ground_truth" for i in range(N)]
CMDS = [f"/robot{i + 1}/cmd_vel" for i in range(N)]
TYPES = {B.SCENARIO_TOPIC: B.T_STRING, B.INTERNALS_TOPIC: B.T_ARRAY, B.CLUSTER_TOPIC: B.T_ARRAY,
         B.EVENTS_TOPIC: B.T_STRING, **dict.fromkeys(POSES + TRUTH, B.T_POSE),
         **dict.fromkeys(CMDS, B.T_TWIST)}


def short(s, duration=4.0):
    """``s`` shortened, its kick (if any) moved inside the run."""
    over = {"duration": duration}
    if s.disturbances:
        over["disturbances.0.time"] = duration / 2
    return with_overrides(s, over)


@pytest.fixture(scope="module")
def sim():
    """A short noise-free paper run (kick inside) and its export."""
    return simulate(short(default_scenario()))


@pytest.fixture(scope="module")
def exported(sim, tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run"
    assert B.export_bag(sim, path) == path
    return path


def mcap_file(bag: Path) -> Path:
    (f,) = bag.glob("*.mcap")
    return f


def yaw_of(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def flat_diagnostics(D: Diagnostics, k: int) -> np.ndarray:
    return np.concatenate([np.asarray(a[0, k], dtype=float).ravel() for a in D])


def rosbags_messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of the bag, deserialized with rosbags, by topic."""
    out = collections.defaultdict(list)
    with Reader(bag) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        counts = {c.topic: c.msgcount for c in r.connections}
        for c, t, raw in r.messages():
            out[c.topic].append((t, TS.deserialize_cdr(raw, c.msgtype)))
    out["__types__"] = types
    out["__counts__"] = counts
    return out


def mcap_messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of the bag's MCAP file, decoded by mcap_ros2; channel types from the
    summary (a finished file) or from the channel records seen (an unfinished one)."""
    out = collections.defaultdict(list)
    types = {}
    for m in read_ros2_messages(str(mcap_file(bag))):
        out[m.channel.topic].append((m.log_time_ns, m.ros_msg))
        types[m.channel.topic] = m.schema.name
    with open(mcap_file(bag), "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is not None:
        types = {c.topic: summary.schemas[c.schema_id].name
                 for c in summary.channels.values()}
    out["__types__"] = types
    return out


# ---------------------------------------------------------------------------------------
# export → two independent readers


def check_values(msgs, sim, stamps=True):
    """The messages of both readers hold the result's arrays."""
    D, T = sim.diagnostics, len(sim.t)
    t_ns = np.round(sim.t * 1e9).astype(np.int64)
    for i in range(N):
        for topic, arr in ((POSES[i], sim.measured), (TRUTH[i], sim.poses)):
            got = msgs[topic]
            assert [t for t, _ in got] == list(t_ns)
            xyq = np.array([(m.pose.position.x, m.pose.position.y, yaw_of(m.pose.orientation))
                            for _, m in got])
            want = arr[0, :, i]
            np.testing.assert_allclose(xyq[:, :2], want[:, :2], rtol=0, atol=1e-12)
            dq = np.angle(np.exp(1j * (xyq[:, 2] - want[:, 2])))
            assert np.abs(dq).max() < 1e-12
            if stamps:
                st = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in got]
                assert st == list(t_ns)
                assert {m.header.frame_id for _, m in got} == {"world"}
        cmd = np.array([(m.linear.x, m.angular.z) for _, m in msgs[CMDS[i]]])
        np.testing.assert_array_equal(cmd[:, 0], D.v[0, :, i])
        np.testing.assert_array_equal(cmd[:, 1], D.omega[0, :, i])
    internals = msgs[B.INTERNALS_TOPIC]
    assert len(internals) == T
    for k in (0, 1, T // 2, T - 1):
        np.testing.assert_array_equal(np.asarray(internals[k][1].data), flat_diagnostics(D, k))
        cl = np.asarray(msgs[B.CLUSTER_TOPIC][k][1].data).reshape(2, 3 * N)
        np.testing.assert_array_equal(cl[0], D.c[0, k])
        np.testing.assert_array_equal(cl[1], D.e_c[0, k])
    labels = [d.label for d in internals[0][1].layout.dim]
    assert [lab.split(":")[0] for lab in labels] == list(Diagnostics._fields)
    assert sum(d.size for d in internals[0][1].layout.dim) == len(internals[0][1].data) == 84


def test_export_reads_back_with_rosbags(sim, exported):
    msgs = rosbags_messages(exported)
    T = len(sim.t)
    assert msgs["__types__"] == TYPES
    want = {**dict.fromkeys(TYPES, T), B.SCENARIO_TOPIC: 1, B.EVENTS_TOPIC: 0}
    assert msgs["__counts__"] == want  # metadata.yaml (written by rosbags at close)
    assert {k: len(msgs[k]) for k in TYPES} == want  # the messages themselves
    check_values(msgs, sim)
    (_, text), = msgs[B.SCENARIO_TOPIC]
    assert scenario_from_dict(tomllib.loads(text.data)) == sim.scenarios[0]


def test_export_reads_back_with_mcap_ros2(sim, exported):
    msgs = mcap_messages(exported)
    T = len(sim.t)
    assert msgs["__types__"] == TYPES
    counts = {k: len(msgs[k]) for k in TYPES}
    assert counts == {**dict.fromkeys(TYPES, T), B.SCENARIO_TOPIC: 1, B.EVENTS_TOPIC: 0}
    check_values(msgs, sim)


def test_fast_serialization_equals_typestore():
    """The templated CDR of every message type equals rosbags' serializer."""
    T = TS.types
    tpl = S._Templates(TS, "mocap_frame", N)
    g = np.random.default_rng(1)
    for _ in range(20):
        x, y, yaw = g.uniform(-5, 5, 3)
        t_ns = int(g.integers(0, 2**31 * 10**9))
        sec, nsec = divmod(t_ns, 10**9)
        hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](sec, nsec),
                                       "mocap_frame")
        q = T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        pose = T[B.T_POSE](hdr, T["geometry_msgs/msg/Pose"](
            T["geometry_msgs/msg/Point"](x, y, 0.0), q))
        assert S._pose_cdr(tpl.pose, t_ns, x, y, yaw) == bytes(
            TS.serialize_cdr(pose, B.T_POSE, little_endian=True))
        v3 = T["geometry_msgs/msg/Vector3"]
        tw = T[B.T_TWIST](v3(x, 0.0, 0.0), v3(0.0, 0.0, yaw))
        assert S._twist_cdr(x, yaw) == bytes(TS.serialize_cdr(tw, B.T_TWIST,
                                                              little_endian=True))
        hdr0 = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](sec, nsec), "")
        assert S._twist_stamped_cdr(tpl.twist_stamped, t_ns, x, yaw) == bytes(
            TS.serialize_cdr(T[B.T_TWIST_STAMPED](hdr0, tw), B.T_TWIST_STAMPED,
                             little_endian=True))
        data = g.normal(size=tpl.internals_len)
        dims = [T["std_msgs/msg/MultiArrayDimension"](f"{f}:{'x'.join(map(str, s))}",
                                                      math.prod(s), math.prod(s))
                for f, s in B.diagnostics_layout(N)]
        msg = T[B.T_ARRAY](T["std_msgs/msg/MultiArrayLayout"](dims, 0), data)
        assert tpl.internals + data.tobytes() == bytes(
            TS.serialize_cdr(msg, B.T_ARRAY, little_endian=True))


# ---------------------------------------------------------------------------------------
# read_bag and analyze


NOT_IN_A_BAG = "peak_wheel_speed_applied"  # a robot's wheel speeds are not logged
#: Nor are the safety filter's signals: unknown in a bag, NaN (issue 13)
NOT_LOGGED = (NOT_IN_A_BAG, "filter_active_time", "infeasible_steps", "stalls")


def assert_metrics_equal(a: dict, b: dict, tol=1e-9):
    """a: metrics read back from a bag; b: the simulator's."""
    assert a.keys() == b.keys()
    for k in NOT_LOGGED:
        assert math.isnan(a[k]) and math.isfinite(b[k]), k
    for k in a.keys() - set(NOT_LOGGED):
        x, y = a[k], b[k]
        assert (math.isnan(x) and math.isnan(y)) or x == y or \
            abs(x - y) <= tol * max(1.0, abs(x)), (k, x, y)  # x == y: inf min_clearance


@pytest.mark.slow
def test_read_bag_rebuilds_the_result(sim, exported):
    r = B.read_bag(exported)
    assert r.scenarios == sim.scenarios and list(r.seeds) == list(sim.seeds)
    np.testing.assert_allclose(r.t, sim.t, rtol=0, atol=1e-12)
    for f in Diagnostics._fields:
        a, b = getattr(r.diagnostics, f), getattr(sim.diagnostics, f)
        assert a.shape == b.shape and a.dtype == b.dtype, f
        np.testing.assert_array_equal(a, b, err_msg=f)
    for a, b in ((r.poses, sim.poses), (r.measured, sim.measured)):
        np.testing.assert_allclose(a[..., :2], b[..., :2], rtol=0, atol=1e-12)
        assert np.abs(np.angle(np.exp(1j * (a[..., 2] - b[..., 2])))).max() < 1e-12
    np.testing.assert_array_equal(r.commands[0, :, :, 0], sim.diagnostics.v[0])
    assert_metrics_equal(r.metrics[0], sim.metrics[0])
    assert r.events == ()


@pytest.mark.slow
def test_read_bag_metrics_use_ground_truth_under_noise(tmp_path):
    """With noisy, late, dropped motion capture the metrics still equal the simulator's:
    they come from /<ns>/ground_truth, and measured holds what the controller saw."""
    s = short(load_scenario("noisy-mocap"), 3.0)
    res = simulate(s)
    assert not np.allclose(res.measured, res.poses)
    r = B.read_bag(B.export_bag(res, tmp_path / "noisy"))
    assert_metrics_equal(r.metrics[0], res.metrics[0])
    np.testing.assert_allclose(r.measured[..., :2], res.measured[..., :2], atol=1e-12)


def cli(*args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:  # argparse
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.slow
def test_analyze_prints_the_run_table_and_writes_the_result_directory(sim, exported,
                                                                      tmp_path):
    out = tmp_path / "analysis"
    rc, stdout, stderr = cli("analyze", exported, "--out", out)
    assert rc == 0, stderr
    # the table `clustersync run` prints, without the applied wheel speed a bag lacks
    assert metrics_summary({**sim.metrics[0], **dict.fromkeys(NOT_LOGGED, math.nan)}) in stdout
    for kind in FIGURE_KINDS:
        assert (out / f"{kind}.png").stat().st_size > 1000
        assert (out / f"{kind}.svg").exists()
    assert (out / "timeseries.parquet").exists() and (out / "scenario.toml").exists()
    ref = tmp_path / "ref"
    write_run(sim, ref, figures=False, timeseries=False)
    got = json.loads((out / "metrics.json").read_text())
    want = json.loads((ref / "metrics.json").read_text())
    assert got["scenario"] == want["scenario"] and got["seed"] == want["seed"]
    assert got["metrics"].keys() == want["metrics"].keys()
    for k in NOT_LOGGED:
        assert got["metrics"].pop(k) is None, k
    for k, v in want["metrics"].items():
        if k in NOT_LOGGED:
            continue
        assert (v is None and got["metrics"][k] is None) or abs(got["metrics"][k] - v) < 1e-9


@pytest.mark.slow
def test_run_bag_option_exports(sim, tmp_path):
    """``clustersync run --bag DIR``: the option and the export cmd_run calls."""
    import argparse

    from clustersync.cli.bag import (
        add_run_options,
        check_run_options,
        export_from_run,
    )

    p = argparse.ArgumentParser()
    add_run_options(p)
    args = p.parse_args(["--bag", str(tmp_path / "b")])
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        export_from_run(args, sim)
        export_from_run(p.parse_args([]), sim)  # no --bag: nothing
    assert out.getvalue() == f"wrote bag {tmp_path / 'b'}/\n"
    assert len(B.read_bag(tmp_path / "b").t) == len(sim.t)
    with pytest.raises(B.BagError, match="exists already"):
        check_run_options(args)


@pytest.mark.parametrize("damage", ["missing", "truncated", "no_metadata", "not_mcap",
                                    "not_a_clustersync_bag"])
def test_analyze_bad_bag_exits_2_with_one_line(exported, tmp_path, damage):
    bag = tmp_path / "bag"
    if damage != "missing":
        shutil.copytree(exported, bag)
    f = bag / f"{exported.name}.mcap"
    if damage == "truncated":
        with open(f, "r+b") as fh:
            fh.truncate(f.stat().st_size // 2)
    elif damage == "no_metadata":
        (bag / "metadata.yaml").unlink()
    elif damage == "not_mcap":
        f.write_bytes(b"this is not an MCAP file" * 10)
    elif damage == "not_a_clustersync_bag":
        shutil.rmtree(bag)
        from rosbags.rosbag2 import StoragePlugin, Writer

        with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection("/chatter", B.T_STRING, typestore=TS)
            w.write(c, 0, TS.serialize_cdr(TS.types[B.T_STRING]("hi"), B.T_STRING))
    rc, _, stderr = cli("analyze", bag, "--out", tmp_path / "out")
    assert rc == 2
    assert stderr.startswith(f"error: bag {bag}") and stderr.count("\n") == 1, stderr
    assert "Traceback" not in stderr


# ---------------------------------------------------------------------------------------
# the logger


def diag_row(k: float) -> Diagnostics:
    row = empty_diagnostics((), N)
    for j, a in enumerate(row):
        a[...] = (k + j) % 2 if a.dtype == bool else k + 0.01 * j
    return row


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_logger_topics_times_events_and_twist_stamped(tmp_path):
    s = default_scenario()
    s = replace(s, ros=replace(s.ros, namespaces=("tb3_0", "tb3_1", "tb3_2"),
                               twist_stamped=True, frame_id="optitrack"))
    bag = tmp_path / "bag"
    with B.BagLogger(bag, s, flush_period=0.2) as log:
        for k in range(10):
            t = 1_000_000_000 + 20_000_000 * k
            for i in range(N):
                log.pose(t, i, k, i, 0.1 * k, stamp_ns=t - 5_000_000)
            log.internals(t, diag_row(k))
            for i in range(N):
                log.command(t, i, 0.01 * k, -0.02 * k)
        log.event(t, "watchdog: robot 2 pose 0.07 s old, stopping all robots")
        log.pose(t - 10**9, 0, 0.0, 0.0, 0.0)  # an earlier time: log time held at t
    for msgs in (rosbags_messages(bag), mcap_messages(bag)):
        assert msgs["__types__"]["/tb3_1/cmd_vel"] == B.T_TWIST_STAMPED
        assert msgs["__types__"]["/tb3_0/pose"] == B.T_POSE
        poses = msgs["/tb3_0/pose"]
        assert poses[-1][0] == t  # log time kept in order ...
        last = poses[-1][1].header.stamp
        assert last.sec * 10**9 + last.nanosec == t - 10**9  # ... the stamp as given
        first = poses[0][1].header
        assert first.frame_id == "optitrack"
        assert first.stamp.sec * 10**9 + first.stamp.nanosec == 995_000_000
        cmd = msgs["/tb3_2/cmd_vel"][3][1]
        assert (cmd.twist.linear.x, cmd.twist.angular.z) == (0.01 * 3, -0.02 * 3)
        assert [m.data for _, m in msgs[B.EVENTS_TOPIC]] == [
            "watchdog: robot 2 pose 0.07 s old, stopping all robots"]
    r = B.read_bag(bag)
    assert len(r.t) == 10 and r.t[-1] == pytest.approx(0.18)
    assert r.events == ((pytest.approx(0.18), "watchdog: robot 2 pose 0.07 s old, stopping "
                                              "all robots"),)
    np.testing.assert_allclose(r.commands[0, 4], [[0.04, -0.08]] * N)
    np.testing.assert_array_equal(r.diagnostics.saturated[0, 3], diag_row(3).saturated)
    np.testing.assert_array_equal(r.diagnostics.wheels[0, 7], diag_row(7).wheels)


def test_logger_refuses_bad_input(tmp_path):
    s = default_scenario()
    with B.BagLogger(tmp_path / "bag", s) as log:
        with pytest.raises(RangeError, match="robot_index"):
            log.pose(0, 3, 0.0, 0.0, 0.0)
        bad = diag_row(0)._replace(r_d=np.zeros(4))
        with pytest.raises(ShapeError, match=r"diagnostics_row.r_d"):
            log.internals(0, bad)
    with pytest.raises(B.BagError, match="exists already"):
        B.BagLogger(tmp_path / "bag", s)
    with pytest.raises(RangeError, match="flush_period"):
        B.BagLogger(tmp_path / "other", s, flush_period=0)
    with pytest.raises(B.BagError, match="closed"):
        log.event(0, "late")


def test_background_flush_when_the_caller_falls_silent(tmp_path):
    """A message logged just before the caller stops calling reaches the file (readable by
    both readers, metadata counts included) within the flush period, with no further call."""
    bag = tmp_path / "bag"
    log = B.BagLogger(bag, default_scenario(), flush_period=0.4)
    try:
        log.event(123, "watchdog: robot1 pose 0.07 s old")
        size = mcap_file(bag).stat().st_size
        time.sleep(0.5)
        assert mcap_file(bag).stat().st_size > size
        for msgs in (rosbags_messages(bag), mcap_messages(bag)):
            assert [(t, m.data) for t, m in msgs[B.EVENTS_TOPIC]] == [
                (123, "watchdog: robot1 pose 0.07 s old")]
        assert rosbags_messages(bag)["__counts__"][B.EVENTS_TOPIC] == 1
    finally:
        log.close()


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_recover_cuts_a_torn_write_back_to_the_last_flush(tmp_path):
    """A write cut short (the one moment a kill damages the file) is repaired by
    ``analyze --recover``: every flush before it is kept."""
    bag = tmp_path / "bag"
    log = B.BagLogger(bag, default_scenario(), flush_period=None)
    for k in range(30):
        t = 20_000_000 * k
        log.internals(t, diag_row(k))
        for i in range(N):
            log.pose(t, i, 0.0, 0.0, 0.0)
        if k in (9, 19):
            log.flush()
    f = mcap_file(bag)
    before = f.stat().st_size
    log.flush()
    size = f.stat().st_size
    with open(f, "r+b") as fh:  # as if the last flush had written only part of its data
        fh.truncate(before + (size - before) // 2)
    assert cli("analyze", bag, "--no-figures", "--out", tmp_path / "o")[0] == 2
    rc, stdout, stderr = cli("analyze", bag, "--recover", "--no-figures", "--out",
                             tmp_path / "o")
    assert rc == 0, stderr
    assert "20 control steps" in stdout
    for msgs in (rosbags_messages(bag), mcap_messages(bag)):
        assert len(msgs[B.INTERNALS_TOPIC]) == 20 and len(msgs["/robot3/pose"]) == 20
    assert rosbags_messages(bag)["__counts__"][B.INTERNALS_TOPIC] == 20


# ---------------------------------------------------------------------------------------
# SIGKILL

CHILD = bag_logging_child(period=0.02, event_every=25)  # 50 Hz, flush_period = 1 s


@pytest.mark.slow
def test_sigkill_leaves_a_bag_readable_to_within_one_second(tmp_path):
    bag = tmp_path / "killed"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    p = subprocess.Popen([sys.executable, str(script), str(bag)], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "logging"
        time.sleep(3.0)
        kill_ns = time.time_ns()
        os.kill(p.pid, signal.SIGKILL)
        assert p.wait(10) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    with open(mcap_file(bag), "rb") as fh:  # really unfinished: a footer without summary
        fh.seek(-37, 2)
        assert fh.read(17)[9:] == bytes(8)
    a, b = rosbags_messages(bag), mcap_messages(bag)
    counts = {k: len(v) for k, v in a.items() if not k.startswith("__")}
    assert counts == {k: len(v) for k, v in b.items() if not k.startswith("__")}
    steps = counts[B.INTERNALS_TOPIC]
    assert 100 <= steps <= 160  # ~3 s at 50 Hz
    # a flush may fall between the poses, internals and commands of one step
    assert all(counts[t] - steps in (0, 1) for t in POSES)
    assert all(steps - counts[t] in (0, 1) for t in CMDS)
    last = max(t for t, _ in a[B.INTERNALS_TOPIC])
    assert kill_ns - last < 1_000_000_000, (kill_ns - last) / 1e9
    assert [m.data[0] for _, m in a[B.INTERNALS_TOPIC]] == list(range(steps))
    meta = a["__counts__"]  # metadata.yaml: rewritten after every flush
    assert meta[B.INTERNALS_TOPIC] == steps
    r = B.read_bag(bag)
    assert len(r.t) == steps and r.events[0][1] == "step 0"
