"""Writing bags: :class:`BagLogger` (bridge runs) and :func:`export_bag` (simulations)."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from ...controllers import Diagnostics
from ...errors import RangeError, ShapeError
from ...results import SimulationResult
from ..dds import ros_topic
from .schema import (
    _MAX_NS,
    CLUSTER_TOPIC,
    EVENTS_TOPIC,
    GROUND_TRUTH_TOPIC,
    INTERNALS_TOPIC,
    LAYOUT_VERSION,
    SCENARIO_TOPIC,
    T_ARRAY,
    T_POSE,
    T_STRING,
    T_TWIST,
    T_TWIST_STAMPED,
    BagError,
    _pose_cdr,
    _qos,
    _Templates,
    _twist_cdr,
    _twist_stamped_cdr,
    _typestore,
)
from .writer import McapFile, _write_atomic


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
        from ..._version import __version__
        from ...scenario import dump_scenario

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
        try:
            self.path.mkdir(parents=True)
            f = McapFile(self.path / f"{self.path.name}.mcap", self._fsync,
                         f"clustersync {__version__}")
        except OSError as exc:
            raise BagError(f"bag {self.path}: cannot create: {exc}") from None
        self._file = f
        self._meta_path = self.path / "metadata.yaml"
        self._custom = {"clustersync.version": __version__,
                        "clustersync.internals_layout": LAYOUT_VERSION,
                        "clustersync.scenario": scenario.name}
        defs: dict[str, tuple[str, str]] = {}

        def add(topic, msgtype, reliable=True, latched=False):
            if msgtype not in defs:
                defs[msgtype] = (ts.generate_msgdef(msgtype, ros_version=2)[0],
                                 ts.hash_rihs01(msgtype))
            return f.add_channel(topic, msgtype, *defs[msgtype], _qos(reliable, latched))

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

    def _put(self, channel: int, t_ns: int, data) -> None:
        if self._closed:
            raise BagError(f"bag {self.path}: the logger is closed")
        if self._error is not None:
            exc, self._error = self._error, None
            raise BagError(f"bag {self.path}: writing failed: {exc}") from exc
        if not self._scenario_written:
            self._write_scenario(t_ns)
        t = max(int(t_ns), self._last_ns)
        self._last_ns = t
        self._file.write(channel, t, bytes(data))
        if self._oldest_pending is None:
            self._oldest_pending = time.monotonic()
        if (self.flush_period is not None
                and time.monotonic() - self._oldest_pending >= 0.5 * self.flush_period):
            self._flush_locked()

    def _flush_locked(self, force: bool = False) -> None:
        if self._oldest_pending is None and not force:
            return
        self._file.flush()
        self._oldest_pending = None
        _write_atomic(self._meta_path, self._file.metadata_text(self._custom), self._fsync)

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
            self._file.close()
            _write_atomic(self._meta_path, self._file.metadata_text(self._custom),
                          self._fsync)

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
    from ...results import check_run

    check_run(result, run, needs="bag exports")
    D = result.diagnostics.map(lambda a: np.asarray(a[run]))
    meas, true = result.measured[run], result.poses[run]
    n = result.n_robots
    with BagLogger(path, result.scenarios[run], flush_period=None, ground_truth=True,
                   start_ns=start_ns) as log:
        for k, tk in enumerate(result.t):
            t_ns = int(start_ns) + round(float(tk) * 1e9)
            for i in range(n):
                log.pose(t_ns, i, *meas[k, i])
                log.ground_truth(t_ns, i, *true[k, i])
            log.internals(t_ns, D.map(lambda a, k=k: a[k]))
            for i in range(n):
                log.command(t_ns, i, D.v[k, i], D.omega[k, i])
    return Path(path)
