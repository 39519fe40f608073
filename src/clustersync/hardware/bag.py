"""rosbag2 (MCAP) logs of bridge runs and simulation exports, and reading them back.

A bag is a rosbag2 directory written with ``rosbags`` (metadata.yaml, version 8, which ROS 2
Humble and newer read, plus one ``.mcap`` file), holding standard ROS 2 messages:

=====================================  ==============================  =========================
topic                                  type                            content
=====================================  ==============================  =========================
``/clustersync/scenario``              std_msgs/msg/String             the run's scenario (TOML),
                                                                       once, first message
``/<ns>/<pose_topic>`` per robot       geometry_msgs/msg/PoseStamped   poses in (measured); yaw
                                                                       as a z-axis quaternion
``/<ns>/<cmd_topic>`` per robot        geometry_msgs/msg/Twist         commands out (linear.x,
                                       (TwistStamped if                angular.z)
                                       ``ros.twist_stamped``)
``/clustersync/internals``             std_msgs/msg/Float64MultiArray  every Diagnostics field of
                                                                       one control step
``/clustersync/cluster``               std_msgs/msg/Float64MultiArray  (c, e_c) of the step, for
                                                                       plotting in ROS tools
``/clustersync/events``                std_msgs/msg/String             watchdog / safety events
``/<ns>/ground_truth`` per robot       geometry_msgs/msg/PoseStamped   true poses (simulation
                                                                       exports only)
=====================================  ==============================  =========================

Namespaces, topic names and frame_id come from the scenario's ``[ros]`` section; a topic is
``/<namespace>/<topic>``, or the topic itself if absolute: the bridge's own names
(:func:`clustersync.hardware.dds.ros_topic`, one function for the bag and the wire).

Internals layout (``/clustersync/internals``)
    ``data`` is the concatenation of the fields of :class:`~clustersync.controllers.Diagnostics`
    in their declaration order (c, c_d, e_c, r_d, rdot_d, q_d, omega_d, e, e_q, delta, v_raw,
    omega_raw, v, omega, wheels, saturated, ref_clamped), each flattened in C order, booleans
    as 0.0/1.0. ``layout.dim`` has one entry per field, in the same order:
    ``label = "<field>:<shape>"`` (shape as ``9`` or ``3x2``), ``size`` = ``stride`` = the
    field's element count; a field starts where the previous one ends
    (``layout.data_offset`` = 0). For n = 3 robots that is 84 numbers. The log time of the
    message is the control instant.

Cluster layout (``/clustersync/cluster``)
    A row-major 2 × 3n matrix: ``dim[0]`` = ("c,e_c", 2, 6n), ``dim[1]`` = (the cluster
    variable names joined by commas, e.g. "x_c,y_c,theta_c,phi_1,…", 3n, 3n).

Crash safety (see :class:`BagLogger`)
    The MCAP file always ends with a valid footer: every flush appends the finished chunk
    and a fresh Data End + Footer (without a summary, so readers scan the file linearly) in
    one write, over the previous footer; metadata.yaml is then replaced atomically with the
    counts so far. A process killed at any moment outside that one write leaves a bag that
    both rosbags and the ``mcap`` readers open, complete up to the last flush. A clean
    :meth:`BagLogger.close` writes the full MCAP summary (chunk indexes, statistics).
"""

from __future__ import annotations

import json
import math
import os
import struct
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._jit import kernel
from ..controllers import Diagnostics, empty_diagnostics, make_workspace, stack_params
from ..engine import EngineState
from ..engine import account_step as _account_step
from ..errors import ClusterSyncError, RangeError, ShapeError
from ..kinematics import CLUSTER_NAMES
from ..metrics import empty_accumulators, finalize
from ..results import SimulationResult
from .dds import ros_topic

SCENARIO_TOPIC = "/clustersync/scenario"
INTERNALS_TOPIC = "/clustersync/internals"
CLUSTER_TOPIC = "/clustersync/cluster"
EVENTS_TOPIC = "/clustersync/events"
GROUND_TRUTH_TOPIC = "ground_truth"  # under each robot's namespace
#: rosbag2 metadata version written (8: readable by ROS 2 Humble and newer).
BAG_VERSION = 8
#: Version of the internals layout, stored in metadata.yaml custom_data.
LAYOUT_VERSION = "1"

T_POSE = "geometry_msgs/msg/PoseStamped"
T_TWIST = "geometry_msgs/msg/Twist"
T_TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
T_ARRAY = "std_msgs/msg/Float64MultiArray"
T_STRING = "std_msgs/msg/String"

_MAX_NS = 2**63 - 1
_CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little endian
# Data End (crc 0) + Footer without summary + magic: the provisional end of a growing file
_MAGIC = b"\x89MCAP0\r\n"
_TAIL = (b"\x0f" + (4).to_bytes(8, "little") + bytes(4)
         + b"\x02" + (20).to_bytes(8, "little") + bytes(20) + _MAGIC)
_COMMIT_BYTES = 4 << 20  # commit buffered data once this much is pending, flush or not


class BagError(ClusterSyncError):
    """A bag cannot be written or read (one-line message naming the bag)."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def diagnostics_layout(n: int) -> list[tuple[str, tuple[int, ...]]]:
    """Fields of one step's Diagnostics and their shapes, in the internals order.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    list of (str, tuple of int)
    """
    return [(f, a.shape) for f, a in zip(Diagnostics._fields, empty_diagnostics((), n),
                                         strict=True)]


def _label(name: str, shape: tuple[int, ...]) -> str:
    return f"{name}:{'x'.join(str(s) for s in shape)}"


def _parse_label(label: str) -> tuple[str, tuple[int, ...]]:
    name, _, shape = label.partition(":")
    try:
        dims = tuple(int(s) for s in shape.split("x"))
    except ValueError:
        raise BagError(f"internals layout: label {label!r} is not <field>:<shape>") from None
    return name, dims


def _qos(reliable: bool, latched: bool = False):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    inf = QosTime(2147483647, 4294967295)  # rosbag2's "infinite" duration
    return [Qos(QosHistory.KEEP_LAST, 1 if latched else 10,
                QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
                inf, inf, QosLiveliness.AUTOMATIC, inf, False)]


# ---------------------------------------------------------------------------------------
# fast CDR: templates serialized once by the typestore, numbers patched in per message


class _Templates:
    """Serialized messages of the fixed parts, built with the rosbags typestore (the tests
    check that every fast serialization equals ``typestore.serialize_cdr``)."""

    def __init__(self, ts, frame_id: str, n: int):
        T = ts.types
        hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), frame_id)
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](0.0, 0.0, 0.0),
                                           T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0,
                                                                             1.0))
        self.pose = bytes(ts.serialize_cdr(T[T_POSE](hdr, pose), T_POSE, little_endian=True))
        v3 = T["geometry_msgs/msg/Vector3"]
        tw = T[T_TWIST](v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0))
        hdr0 = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), "")
        self.twist_stamped = bytes(ts.serialize_cdr(T[T_TWIST_STAMPED](hdr0, tw),
                                                    T_TWIST_STAMPED, little_endian=True))
        dim = T["std_msgs/msg/MultiArrayDimension"]
        lay = T["std_msgs/msg/MultiArrayLayout"]
        arr = T[T_ARRAY]
        self.layout = diagnostics_layout(n)
        self.sizes = [math.prod(s) for _, s in self.layout]
        self.internals_len = sum(self.sizes)
        dims = [dim(_label(f, s), z, z) for (f, s), z in zip(self.layout, self.sizes,
                                                            strict=True)]
        msg = arr(lay(dims, 0), np.zeros(self.internals_len))
        self.internals = self._array_prefix(ts, msg, self.internals_len)
        m = 3 * n
        names = ",".join(CLUSTER_NAMES[n])
        msg = arr(lay([dim("c,e_c", 2, 2 * m), dim(names, m, m)], 0), np.zeros(2 * m))
        self.cluster = self._array_prefix(ts, msg, 2 * m)

    @staticmethod
    def _array_prefix(ts, msg, count: int) -> bytes:
        raw = bytes(ts.serialize_cdr(msg, T_ARRAY, little_endian=True))
        return raw[: len(raw) - 8 * count]


def _stamp(t_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise RangeError(f"t_ns: a header stamp needs int32 seconds (until 2038), got "
                         f"{t_ns!r} ns")
    return sec, nsec


def _pose_cdr(template: bytes, stamp_ns: int, x: float, y: float, yaw: float) -> bytes:
    buf = bytearray(template)
    struct.pack_into("<iI", buf, 4, *_stamp(stamp_ns))
    h = 0.5 * float(yaw)
    struct.pack_into("<7d", buf, len(buf) - 56, float(x), float(y), 0.0, 0.0, 0.0,
                     math.sin(h), math.cos(h))
    return bytes(buf)


def _twist_cdr(v: float, omega: float) -> bytes:
    return _CDR_LE + struct.pack("<6d", float(v), 0.0, 0.0, 0.0, 0.0, float(omega))


def _twist_stamped_cdr(template: bytes, stamp_ns: int, v: float, omega: float) -> bytes:
    buf = bytearray(template)
    struct.pack_into("<iI", buf, 4, *_stamp(stamp_ns))
    struct.pack_into("<6d", buf, len(buf) - 48, float(v), 0.0, 0.0, 0.0, 0.0, float(omega))
    return bytes(buf)


# ---------------------------------------------------------------------------------------
# the growing MCAP file


class _CommitFile:
    """The file object rosbags' MCAP storage writes into: writes collect in memory and reach
    the file in one ``pwrite`` at :meth:`commit`, followed by a provisional tail (Data End
    + Footer + magic) that the next commit overwrites. ``tell`` is the file offset the
    storage would have written to, so its chunk offsets stay right."""

    def __init__(self, path: Path, offset: int, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY)
        self._base = offset
        self._buf = bytearray()
        self._fsync = fsync

    def write(self, data) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._base + len(self._buf)

    def pending(self) -> int:
        return len(self._buf)

    def commit(self, tail: bytes = _TAIL) -> None:
        payload = bytes(self._buf) + tail
        done = os.pwrite(self._fd, payload, self._base)
        while done < len(payload):  # pragma: no cover - short writes are rare on files
            done += os.pwrite(self._fd, payload[done:], self._base + done)
        os.ftruncate(self._fd, self._base + len(payload))
        self._base += len(self._buf)
        self._buf.clear()
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd < 0:
            return
        self.commit(b"")  # the storage wrote the real summary and footer
        os.close(self._fd)
        self._fd = -1


def _write_atomic(path: Path, text: str, fsync: bool) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------
# writing


def _metadata_json(file_name: str, topics, start: int, duration: int,
                   custom: dict[str, str]) -> str:
    """rosbag2 metadata (version 8) as JSON, which is valid YAML: the structure rosbags
    writes at close, produced fast enough to rewrite at every flush.

    ``topics`` holds (name, type, offered QoS as dumped by rosbags' ``dump_qos_v8``,
    type hash, message count)."""
    count = sum(t[4] for t in topics)
    info = {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": qos,
                                "type_description_hash": digest},
             "message_count": int(k)} for name, msgtype, qos, digest, k in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": int(start)},
                   "duration": {"nanoseconds": int(duration)}, "message_count": count}],
        "custom_data": dict(custom),
        "ros_distro": "rosbags",
    }
    return json.dumps({"rosbag2_bagfile_information": info}, indent=1) + "\n"




class BagLogger:
    """Write a bridge run as a rosbag2 (MCAP) bag, crash-safe to within ``flush_period``.

    The bridge calls :meth:`pose`, :meth:`command`, :meth:`internals` and :meth:`event`
    (from one thread, or several: calls are serialized by a lock), then :meth:`close`; or
    uses the logger as a context manager. Times are integer nanoseconds on one clock; the
    bag's log time of a message is its ``t_ns`` (raised to the previous message's log time
    if it is earlier, because an unindexed MCAP must be in time order; header stamps keep
    the value given).

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    scenario : Scenario
        The run's scenario: robot count, ``[ros]`` names, frame_id; stored in the bag.
    flush_period : float or None
        Longest time (s) a logged message stays only in memory, > 0 (default 1.0): a call
        that finds data pending for half this period flushes it, and a background thread
        flushes data pending for longer when the caller falls silent. A process killed
        with SIGKILL leaves a bag readable up to the last flush. None: no periodic flush
        (exports; data is written every 4 MiB and at :meth:`close`).
    ground_truth : bool
        Add the ``/<ns>/ground_truth`` topics (:meth:`ground_truth`), for simulations.
    start_ns : int, optional
        Log time of the scenario message; default the time of the first logged message.
    fsync : bool
        fsync the file and metadata at every flush (survives power loss, not only a killed
        process; slower on SD cards). Default False.

    Raises
    ------
    BagError
        ``path`` exists, or the bag cannot be created.

    Notes
    -----
    Costs (3 robots, one core of a laptop): a step's 3 poses + 3 commands + internals take
    about 50 µs; a flush, every ``flush_period / 2``, about 1.5 ms at 200 Hz (0.5 ms at
    50 Hz). The flush happens inside the logging call that finds data old enough (so log
    after publishing the commands), or in the background thread when no call comes. Do
    not call :meth:`close` from a signal handler that may interrupt a logging call of the
    same thread: set a flag and close from the main loop.
    """

    def __init__(self, path: str | Path, scenario, *, flush_period: float | None = 1.0,
                 ground_truth: bool = False, start_ns: int | None = None,
                 fsync: bool = False):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.rosbag2.metadata import dump_qos_v8

        from .. import __version__
        from ..scenario import dump_scenario

        if flush_period is not None and not (isinstance(flush_period, (int, float))
                                             and 0 < flush_period < math.inf):
            raise RangeError(f"flush_period: expected a time > 0 s or None, got "
                             f"{flush_period!r}")
        self.path = Path(path)
        self.scenario = scenario
        self.n = scenario.robots.count
        self.flush_period = None if flush_period is None else float(flush_period)
        self._fsync = bool(fsync)
        ros = scenario.ros
        ns = ros.robot_namespaces(self.n)
        self._twist_stamped = ros.twist_stamped
        ts = _typestore()
        self._ts = ts
        self._tpl = _Templates(ts, ros.frame_id, self.n)
        self._scenario_text = dump_scenario(scenario)
        if self.path.exists():
            raise BagError(f"bag {self.path}: exists already; give a new directory")
        w = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            w.open()
        except (WriterError, OSError) as exc:
            raise BagError(f"bag {self.path}: cannot create: {exc}") from None
        self._writer = w
        w.set_custom_data("clustersync.version", __version__)
        w.set_custom_data("clustersync.internals_layout", LAYOUT_VERSION)
        w.set_custom_data("clustersync.scenario", scenario.name)

        def add(topic, msgtype, reliable=True, latched=False):
            return w.add_connection(topic, msgtype, typestore=ts,
                                    offered_qos_profiles=_qos(reliable, latched))

        self._c_scenario = add(SCENARIO_TOPIC, T_STRING, latched=True)
        self._c_pose = [add(ros_topic(x, ros.pose_topic), T_POSE, reliable=False)
                        for x in ns]
        self._c_cmd = [add(ros_topic(x, ros.cmd_topic),
                           T_TWIST_STAMPED if self._twist_stamped else T_TWIST) for x in ns]
        self._c_internals = add(INTERNALS_TOPIC, T_ARRAY)
        self._c_cluster = add(CLUSTER_TOPIC, T_ARRAY)
        self._c_events = add(EVENTS_TOPIC, T_STRING)
        self._c_truth = ([add(ros_topic(x, GROUND_TRUTH_TOPIC), T_POSE, reliable=False)
                          for x in ns] if ground_truth else None)
        self._qos_text = {c.id: dump_qos_v8(c.ext.offered_qos_profiles)  # slow: once
                          for c in w.connections}
        # the storage wrote the header to a buffered file and the schemas and channels into
        # its pending chunk: put them on disk before any message, outside every chunk
        st = w.storage
        if not all(hasattr(st, a) for a in ("bio", "chunk", "close_chunk", "path")):
            raise BagError("rosbags: its MCAP writer is not the one this logger was built "
                           "on (rosbags 0.10-0.11: storage.bio, .chunk, .close_chunk)")
        st.bio.close()
        self._file = _CommitFile(st.path, st.path.stat().st_size, self._fsync)
        st.bio = self._file
        self._file.write(st.chunk.bio.getvalue())
        st.chunk.bio.seek(0)
        st.chunk.bio.truncate()
        self._lock = threading.Lock()
        self._last_ns = -_MAX_NS
        self._scenario_written = False
        self._oldest_pending: float | None = None
        self._closed = False
        self._error: Exception | None = None
        if start_ns is not None:
            self._write_scenario(int(start_ns))
        self._flush_locked(force=True)
        self._stop = threading.Event()
        self._thread = None
        if self.flush_period is not None:
            self._thread = threading.Thread(target=self._flusher, name="clustersync-bag",
                                            daemon=True)
            self._thread.start()

    # -- internals ------------------------------------------------------------------

    def _write_scenario(self, t_ns: int) -> None:
        self._scenario_written = True
        data = self._ts.serialize_cdr(self._ts.types[T_STRING](self._scenario_text),
                                      T_STRING, little_endian=True)
        self._put(self._c_scenario, t_ns, data)

    def _put(self, conn, t_ns: int, data) -> None:
        if self._closed:
            raise BagError(f"bag {self.path}: the logger is closed")
        if self._error is not None:
            exc, self._error = self._error, None
            raise BagError(f"bag {self.path}: writing failed: {exc}") from exc
        if not self._scenario_written:
            self._write_scenario(t_ns)
        t = max(int(t_ns), self._last_ns)
        self._last_ns = t
        self._writer.write(conn, t, data)
        if self._oldest_pending is None:
            self._oldest_pending = time.monotonic()
        if self.flush_period is not None:
            if time.monotonic() - self._oldest_pending >= 0.5 * self.flush_period:
                self._flush_locked()
        elif self._file.pending() > _COMMIT_BYTES:
            self._file.commit()

    def _flush_locked(self, force: bool = False) -> None:
        if self._oldest_pending is None and not force:
            return
        st = self._writer.storage
        if st.chunk.bio.tell():
            st.close_chunk()
        self._file.commit()
        self._oldest_pending = None
        _write_atomic(self._writer.metapath, self._metadata_text(), self._fsync)

    def _metadata_text(self) -> str:
        """metadata.yaml with the counts so far (rosbags replaces it at close)."""
        w = self._writer
        count = sum(w.counts.values())
        return _metadata_json(
            w.storage.path.name,
            [(c.topic, c.msgtype, self._qos_text[c.id], c.digest, w.counts[c.id])
             for c in w.connections],
            w.min_timestamp if count else 0,
            max(0, w.max_timestamp - w.min_timestamp) if count else 0, w.custom_data)

    def _flusher(self) -> None:
        period = self.flush_period
        while not self._stop.wait(0.25 * period):
            with self._lock:
                if (not self._closed and self._error is None
                        and self._oldest_pending is not None
                        and time.monotonic() - self._oldest_pending >= 0.5 * period):
                    try:
                        self._flush_locked()
                    except Exception as exc:  # e.g. disk full: raised by the next call
                        self._error = exc

    def _robot(self, i) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self.n:
            raise RangeError(f"robot_index: expected an integer in [0, {self.n}), got {i!r}")
        return int(i)

    # -- public ---------------------------------------------------------------------

    def pose(self, t_ns: int, robot_index: int, x: float, y: float, yaw: float, *,
             stamp_ns: int | None = None) -> None:
        """Log a pose in: ``/<ns>/<pose_topic>`` PoseStamped (yaw → quaternion about +z).

        Parameters
        ----------
        t_ns : int
            Log time (ns), e.g. when the pose was received.
        robot_index : int
            0-based, in the scenario's robot order.
        x, y, yaw : float
            m, m, rad (REP-103: yaw counter-clockwise from +x).
        stamp_ns : int, optional
            ``header.stamp`` (e.g. the capture time); default ``t_ns``.
        """
        i = self._robot(robot_index)
        data = _pose_cdr(self._tpl.pose, t_ns if stamp_ns is None else stamp_ns, x, y, yaw)
        with self._lock:
            self._put(self._c_pose[i], t_ns, data)

    def ground_truth(self, t_ns: int, robot_index: int, x: float, y: float,
                     yaw: float) -> None:
        """Log a true pose (simulations): ``/<ns>/ground_truth`` PoseStamped.

        Parameters
        ----------
        t_ns : int
        robot_index : int
        x, y, yaw : float
        """
        if self._c_truth is None:
            raise BagError(f"bag {self.path}: opened without ground_truth topics")
        i = self._robot(robot_index)
        data = _pose_cdr(self._tpl.pose, t_ns, x, y, yaw)
        with self._lock:
            self._put(self._c_truth[i], t_ns, data)

    def command(self, t_ns: int, robot_index: int, v: float, omega: float) -> None:
        """Log a command out: ``/<ns>/<cmd_topic>`` Twist (linear.x = v, angular.z = ω).

        Parameters
        ----------
        t_ns : int
        robot_index : int
        v, omega : float
            m/s, rad/s.
        """
        i = self._robot(robot_index)
        data = (_twist_stamped_cdr(self._tpl.twist_stamped, t_ns, v, omega)
                if self._twist_stamped else _twist_cdr(v, omega))
        with self._lock:
            self._put(self._c_cmd[i], t_ns, data)

    def internals(self, t_ns: int, diagnostics_row: Diagnostics) -> None:
        """Log one control step's Diagnostics (batch axes removed) on
        ``/clustersync/internals``, and (c, e_c) on ``/clustersync/cluster``.

        Parameters
        ----------
        t_ns : int
            The control instant (ns).
        diagnostics_row : Diagnostics
            Arrays of shapes (3n,), (n, 2), (n,) … as in the module's layout.

        Raises
        ------
        ShapeError
            A field with the wrong number of elements.
        """
        try:
            ok = [a.size for a in diagnostics_row] == self._tpl.sizes
        except AttributeError:  # not arrays: check them one by one
            ok = False
        if not ok:
            self._check_row(diagnostics_row)
        buf = np.concatenate([np.ravel(a) for a in diagnostics_row], dtype=np.float64)
        m = 3 * self.n
        data = self._tpl.internals + np.asarray(buf, dtype="<f8").tobytes()
        cl = self._tpl.cluster + data[len(self._tpl.internals):][: 8 * m] + \
            data[len(self._tpl.internals) + 16 * m:][: 8 * m]
        with self._lock:
            self._put(self._c_internals, t_ns, data)
            self._put(self._c_cluster, t_ns, cl)

    def _check_row(self, row) -> None:
        if not isinstance(row, tuple) or len(row) != len(self._tpl.layout):
            raise ShapeError(f"diagnostics_row: expected a Diagnostics of "
                             f"{len(self._tpl.layout)} arrays, got {type(row).__name__}")
        for (name, shape), size, a in zip(self._tpl.layout, self._tpl.sizes, row,
                                          strict=True):
            if np.size(a) != size:
                raise ShapeError(f"diagnostics_row.{name}: expected {shape} "
                                 f"({size} values), got {np.shape(a)}")

    def event(self, t_ns: int, text: str) -> None:
        """Log a watchdog / safety event: ``/clustersync/events`` String.

        Parameters
        ----------
        t_ns : int
        text : str
            One line, e.g. ``"watchdog: robot2 pose 0.08 s old; stopping all robots"``.
        """
        data = self._ts.serialize_cdr(self._ts.types[T_STRING](str(text)), T_STRING,
                                      little_endian=True)
        with self._lock:
            self._put(self._c_events, t_ns, data)

    def flush(self) -> None:
        """Write everything logged so far to the file and metadata.yaml now."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Finish the bag: full MCAP summary and final metadata.yaml (idempotent)."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._closed:
                return
            if not self._scenario_written:
                self._write_scenario(0 if self._last_ns < 0 else self._last_ns)
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort for a forgotten close
        t = getattr(self, "_stop", None)
        if t is not None:
            t.set()


def export_bag(result: SimulationResult, path: str | Path, run: int = 0, *,
               start_ns: int = 0) -> Path:
    """Write one simulated run as a bag with the bridge's topics (``clustersync run --bag``).

    Per control step k (log time ``start_ns + round(t_k · 1e9)``): the measured pose of
    every robot (what the controller saw) on ``/<ns>/pose``, the true pose on
    ``/<ns>/ground_truth``, the internals and cluster arrays, and the commands sent.

    Parameters
    ----------
    result : SimulationResult
        Recorded (``record=True``).
    path : str or Path
        Bag directory to create.
    run : int
        Run index.
    start_ns : int
        Log time of t = 0 (ns); default 0, so an export is reproducible byte for byte.

    Returns
    -------
    Path
        The bag directory.
    """
    from ..io import check_run

    if result.poses is None or result.diagnostics is None or result.measured is None:
        raise RangeError("result: time series were not recorded (simulate(record=False)); "
                         "a bag export needs record=True")
    check_run(result, run)
    D = Diagnostics(*(np.asarray(a[run]) for a in result.diagnostics))
    meas, true = result.measured[run], result.poses[run]
    n = result.n_robots
    with BagLogger(path, result.scenarios[run], flush_period=None, ground_truth=True,
                   start_ns=start_ns) as log:
        for k, tk in enumerate(result.t):
            t_ns = int(start_ns) + round(float(tk) * 1e9)
            for i in range(n):
                log.pose(t_ns, i, *meas[k, i])
                log.ground_truth(t_ns, i, *true[k, i])
            log.internals(t_ns, Diagnostics(*(a[k] for a in D)))
            for i in range(n):
                log.command(t_ns, i, D.v[k, i], D.omega[k, i])
    return Path(path)


# ---------------------------------------------------------------------------------------
# reading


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


def _yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@kernel(cache=False)  # inlines engine._signals: a cached copy could outlive an edit of it
def _replay_kernel(st, D, P, t, dt, sig, ws, acc):
    """The simulator's metric accumulation over recorded steps (as ``engine.run_steps``
    does after each step): step k is row k of ``st.poses`` (true poses) and of ``D``; one
    configuration in ``P``."""
    for k in range(t.shape[0]):
        _account_step(k, k, t[k], dt, st, D, P, sig, ws, acc)


def replay_metrics(scenario, t: np.ndarray, poses: np.ndarray,
                   diagnostics: Diagnostics) -> dict[str, float]:
    """Metrics of recorded steps, computed as the simulator computes them.

    Parameters
    ----------
    scenario : Scenario
        Supplies the controller configuration (mode, S_G) and the control period.
    t : ndarray, (T,)
        Step times (s).
    poses : ndarray, (T, n, 3)
        True poses at the steps (for a robot run: the motion-capture poses).
    diagnostics : Diagnostics
        Arrays (T, ...) of the steps.

    Returns
    -------
    dict of str to float
        As :func:`clustersync.metrics.finalize`; ``peak_wheel_speed_applied`` is NaN (the
        robots' wheel speeds are not in the bag).
    """
    n = scenario.robots.count
    P = stack_params([scenario.controller.config(n, scenario.robot())])
    T = len(t)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.shape != (T, n, 3):
        raise ShapeError(f"poses: expected ({T}, {n}, 3), got {poses.shape}")
    D = Diagnostics(*(np.ascontiguousarray(a) for a in diagnostics))
    z = np.zeros
    # only .poses is read by the signals; the other arrays are placeholders of the right type
    st = EngineState(poses=poses, wheels=z((1, n, 2)), measured=z((1, n, 3)),
                     next_capture=z(1, dtype=np.int64), ctrl=z((1, 5 * n)),
                     ctrl_next=z((1, 5 * n)), cmd=z((1, n, 2)), cmd_ring=z((1, 1, n, 2)),
                     history=z((1, 1, n, 9)), cd=z((1, 3, 2 * n)), acc=z((1, 1)))
    acc = empty_accumulators(1)[0]
    dt = 1.0 / scenario.controller.rate_hz
    _replay_kernel(st, D, P, np.ascontiguousarray(t, dtype=np.float64), dt, np.empty(6),
                   make_workspace(n), acc)
    out = finalize(acc, dt, (T - 1) * dt)
    out["peak_wheel_speed_applied"] = float("nan")  # a robot's wheel speeds are not logged
    return out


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
                       "`clustersync analyze --recover` repairs it)") from None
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
    from ..scenario import ScenarioError, scenario_from_dict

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
                poses[tp][1].append((p.position.x, p.position.y, _yaw(o.x, o.y, o.z, o.w)))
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

    measured = align({tp: poses[tp] for tp in pose_topics}, 3)
    has_truth = any(poses[tp][0] for tp in truth_topics)
    true = align({tp: poses[tp] for tp in truth_topics}, 3) if has_truth else measured
    commands = align(cmds, 2)
    t = (tn - tn[0]) * 1e-9
    mets = replay_metrics(scen, t, true, Diagnostics(*(a[0] for a in diag)))
    ev = tuple(((e - int(tn[0])) * 1e-9, s) for e, s in events)
    return BagResult(scenarios=(scen,), seeds=np.array([scen.seed], dtype=np.int64), t=t,
                     poses=true[None], measured=measured[None], diagnostics=diag,
                     metrics=(mets,), path=path, t_ns=tn, commands=commands[None],
                     events=ev)


# ---------------------------------------------------------------------------------------
# recovery


def _valid_end(fh, size: int) -> bool:
    if size < 8 + 9 + 37:
        return False
    fh.seek(size - 37)
    tail = fh.read(37)
    return tail[-8:] == _MAGIC and tail[:9] == b"\x02" + (20).to_bytes(8, "little")


def _good_prefix(fh, size: int) -> int:
    """Offset just after the last complete record of the data section."""
    pos = good = 8
    while pos + 9 <= size:
        fh.seek(pos)
        head = fh.read(9)
        op, length = head[0], int.from_bytes(head[1:], "little")
        end = pos + 9 + length
        if op in (0x00, 0x02, 0x0F) or end > size:
            break  # invalid opcode, footer / data end (the data section ends), or cut off
        if op == 0x06:  # chunk: its own sizes must add up
            body = fh.read(min(length, 40))
            if length < 40:
                break
            clen = int.from_bytes(body[28:32], "little")
            if 32 + clen + 8 > length:
                break
            fh.seek(pos + 9 + 32 + clen)
            csize = int.from_bytes(fh.read(8), "little")
            if 32 + clen + 8 + csize != length:
                break
        pos = good = end
    return good


def recover_bag(path: str | Path) -> dict[str, int]:
    """Make a bag whose writer died mid-write readable again, in place.

    Cuts an MCAP file that does not end with a valid footer back to its last complete
    record and closes it with a Data End + Footer (readers then scan it linearly), and
    rewrites metadata.yaml from the file's content (keeping the old custom data). Nothing
    is changed in a file that already ends with a valid footer, but metadata.yaml is always
    rewritten, so a missing or stale one is replaced.

    Parameters
    ----------
    path : str or Path
        The bag directory.

    Returns
    -------
    dict
        ``{"bytes_cut": …, "messages": …}``.

    Raises
    ------
    BagError
        No such directory, no (or more than one) ``.mcap`` file, or not an MCAP file.
    """
    from rosbags.rosbag2.metadata import dump_qos_v8
    from rosbags.rosbag2.storage_mcap import McapReader
    from ruamel.yaml import YAML

    path = Path(path)
    if not path.is_dir():
        raise BagError(f"bag {path}: no such bag directory")
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"bag {path}: expected one .mcap file, found {len(files)}")
    mcap = files[0]
    size = mcap.stat().st_size
    cut = 0
    with open(mcap, "r+b") as fh:
        if fh.read(8) != _MAGIC:
            raise BagError(f"bag {path}: {mcap.name} is not an MCAP file")
        if not _valid_end(fh, size):
            good = _good_prefix(fh, size)
            cut = size - good
            fh.truncate(good)
            fh.seek(good)
            fh.write(_TAIL)
    custom: dict[str, str] = {}
    meta = path / "metadata.yaml"
    try:
        old = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))
        custom = dict(old["rosbag2_bagfile_information"].get("custom_data") or {})
    except Exception:  # missing or damaged: nothing to keep
        pass
    reader = McapReader(mcap)
    try:
        reader.open()
    except Exception as exc:
        raise BagError(f"bag {path}: {mcap.name} is unreadable even after recovery: "
                       f"{' '.join(str(exc).split())}") from None
    try:
        ts = _typestore()
        topics = []
        for c in reader.connections:
            try:
                digest = ts.hash_rihs01(c.msgtype)
            except Exception:  # a type this typestore does not know
                digest = ""
            topics.append((c.topic, c.msgtype, dump_qos_v8(c.ext.offered_qos_profiles),
                           digest, c.msgcount))
        md = reader.metadata
        count = md.message_count
        text = _metadata_json(mcap.name, topics, md.start_time if count else 0,
                              max(0, md.duration - 1) if count else 0, custom)
    finally:
        reader.close()
    _write_atomic(meta, text, fsync=False)
    return {"bytes_cut": cut, "messages": int(count)}
