"""Reading bags back: :func:`read_bag` and :class:`BagResult`."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...angles import quaternion_to_yaw
from ...controllers import Diagnostics
from ...results import SimulationResult
from ..dds import ros_topic
from .replay import replay_metrics
from .schema import (
    EVENTS_TOPIC,
    GROUND_TRUTH_TOPIC,
    INTERNALS_TOPIC,
    SCENARIO_TOPIC,
    T_STRING,
    T_TWIST_STAMPED,
    BagError,
    _label,
    _parse_label,
    _typestore,
    diagnostics_layout,
)


@dataclass(frozen=True)
class BagResult(SimulationResult):
    """A bag read back as a one-run :class:`~clustersync.results.SimulationResult`.

    ``t`` is the time since the first control step (s); ``measured`` the logged poses in
    (the latest one at or before each step); ``poses`` the ground truth when the bag has it
    (simulation exports), else the measured poses; ``diagnostics`` the internals; metrics
    recomputed from them exactly as the simulator does.

    Attributes
    ----------
    path : Path
        The bag.
    t_ns : ndarray of int64, (T,)
        Log times of the control steps (ns).
    commands : ndarray, (1, T, n, 2)
        The latest (v, ω) sent to each robot at or before each step (NaN before the first).
    events : tuple of (float, str)
        Watchdog / safety events: (time since the first step in s, text).
    """

    path: Path = Path()
    t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    commands: np.ndarray | None = None
    events: tuple[tuple[float, str], ...] = ()


def _open_reader(path: Path):
    from rosbags.rosbag2 import Reader

    if not path.exists():
        raise BagError(f"bag {path}: no such bag (expected a rosbag2 directory with "
                       "metadata.yaml, or an .mcap file)")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, OSError, KeyError, YAML errors
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise BagError(f"bag {path}: cannot read it: {text} (if its writer died mid-write, "
                       "`clustersync analyze --repair` repairs it)") from None
    return reader


def read_bag(path: str | Path) -> BagResult:
    """Read a bag written by :class:`BagLogger` or :func:`export_bag`.

    Parameters
    ----------
    path : str or Path
        The bag directory (or its ``.mcap`` file).

    Returns
    -------
    BagResult
        A one-run SimulationResult (plus commands and events) whose metrics are recomputed
        from the recorded steps with the simulator's own signal and accumulator kernels.

    Raises
    ------
    BagError
        Missing or unreadable bag, no scenario or no control steps in it, or an internals
        layout that does not match the scenario's robot count.
    """
    from ...scenario import ScenarioError, scenario_from_dict

    path = Path(path)
    reader = _open_reader(path)
    ts = _typestore()
    try:
        by_topic = {c.topic: c for c in reader.connections}
        if SCENARIO_TOPIC not in by_topic:
            raise BagError(f"bag {path}: no {SCENARIO_TOPIC} topic; not a clustersync bag")
        text = None
        for _, _, raw in reader.messages([by_topic[SCENARIO_TOPIC]]):
            text = ts.deserialize_cdr(raw, T_STRING).data
            break
        if text is None:
            raise BagError(f"bag {path}: the {SCENARIO_TOPIC} topic has no message")
        try:
            scen = scenario_from_dict(tomllib.loads(text))
        except (ScenarioError, tomllib.TOMLDecodeError) as exc:
            raise BagError(f"bag {path}: its scenario is invalid: {exc}") from None
        n = scen.robots.count
        ros = scen.ros
        ns = ros.robot_namespaces(n)
        pose_topics = [ros_topic(x, ros.pose_topic) for x in ns]
        cmd_topics = [ros_topic(x, ros.cmd_topic) for x in ns]
        truth_topics = [ros_topic(x, GROUND_TRUTH_TOPIC) for x in ns]
        layout = diagnostics_layout(n)
        sizes = [math.prod(s) for _, s in layout]
        want = {INTERNALS_TOPIC, EVENTS_TOPIC, *pose_topics, *cmd_topics, *truth_topics}
        conns = [c for c in reader.connections if c.topic in want]
        rows: list[np.ndarray] = []
        t_int: list[int] = []
        poses: dict[str, tuple[list[int], list[tuple[float, float, float]]]] = {
            tp: ([], []) for tp in (*pose_topics, *truth_topics)}
        cmds: dict[str, tuple[list[int], list[tuple[float, float]]]] = {
            tp: ([], []) for tp in cmd_topics}
        events: list[tuple[int, str]] = []
        checked = False
        for conn, t, raw in reader.messages(conns):
            tp = conn.topic
            if tp == INTERNALS_TOPIC:
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                if not checked:
                    got = [(_parse_label(d.label), int(d.size)) for d in msg.layout.dim]
                    exp = [((f, s), z) for (f, s), z in zip(layout, sizes, strict=True)]
                    if got != exp:
                        raise BagError(
                            f"bag {path}: {INTERNALS_TOPIC} layout "
                            f"{[d.label for d in msg.layout.dim]} does not match the "
                            f"Diagnostics of {n} robots {[_label(f, s) for f, s in layout]}")
                    checked = True
                rows.append(np.asarray(msg.data, dtype=np.float64))
                t_int.append(t)
            elif tp in poses:
                p = ts.deserialize_cdr(raw, conn.msgtype).pose
                o = p.orientation
                poses[tp][0].append(t)
                poses[tp][1].append((p.position.x, p.position.y, o.w, o.x, o.y, o.z))
            elif tp in cmds:
                m = ts.deserialize_cdr(raw, conn.msgtype)
                tw = m.twist if conn.msgtype == T_TWIST_STAMPED else m
                cmds[tp][0].append(t)
                cmds[tp][1].append((tw.linear.x, tw.angular.z))
            elif tp == EVENTS_TOPIC:
                events.append((t, ts.deserialize_cdr(raw, T_STRING).data))
    except BagError:
        raise
    except Exception as exc:  # a damaged message or record inside a readable file
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise BagError(f"bag {path}: cannot read it: {text}") from None
    finally:
        reader.close()
    if not rows:
        raise BagError(f"bag {path}: no control steps ({INTERNALS_TOPIC} is empty)")
    tn = np.array(t_int, dtype=np.int64)
    order = np.argsort(tn, kind="stable")
    tn = tn[order]
    flat = np.stack(rows)[order]
    T = len(tn)
    parts = np.split(flat, np.cumsum(sizes)[:-1], axis=1)
    fields = []
    for (name, shape), part in zip(layout, parts, strict=True):
        a = part.reshape(1, T, *shape)
        fields.append(a > 0.5 if name in ("saturated", "ref_clamped") else a.copy())
    diag = Diagnostics(*fields)

    def align(series, width):
        out = np.full((T, n, width), np.nan)
        for i, tp in enumerate(series):
            times, vals = series[tp]
            if not times:
                continue
            tt = np.asarray(times, dtype=np.int64)
            vv = np.asarray(vals, dtype=np.float64)
            o = np.argsort(tt, kind="stable")
            idx = np.searchsorted(tt[o], tn, side="right") - 1
            ok = idx >= 0
            out[ok, i] = vv[o][idx[ok]]
        return out

    for tp, (_, vals) in poses.items():  # (x, y, quaternion) -> (x, y, yaw)
        if vals:
            a = np.asarray(vals, dtype=np.float64)
            poses[tp] = (poses[tp][0], np.column_stack(
                [a[:, 0], a[:, 1], quaternion_to_yaw(*a[:, 2:].T)]))
    measured = align({tp: poses[tp] for tp in pose_topics}, 3)
    has_truth = any(poses[tp][0] for tp in truth_topics)
    true = align({tp: poses[tp] for tp in truth_topics}, 3) if has_truth else measured
    commands = align(cmds, 2)
    t = (tn - tn[0]) * 1e-9
    mets = replay_metrics(scen, t, true, diag.map(lambda a: a[0]))
    ev = tuple(((e - int(tn[0])) * 1e-9, s) for e, s in events)
    return BagResult(scenarios=(scen,), seeds=np.array([scen.seed], dtype=np.int64), t=t,
                     poses=true[None], measured=measured[None], diagnostics=diag,
                     metrics=(mets,), path=path, t_ns=tn, commands=commands[None],
                     events=ev)
