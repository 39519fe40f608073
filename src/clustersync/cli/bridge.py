"""Command-line registration of ``clustersync bridge`` and ``clustersync virtual-robots``."""

from __future__ import annotations

import json
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import ClusterSyncError

_NET_HELP = ("network interface to reach the robots on, e.g. wlan0 (default: loopback only, "
             "multicast off: nothing leaves this computer)")


def _network(sp) -> None:
    sp.add_argument("scenario", help="scenario file (.toml) or shipped name (see `clustersync "
                                     "scenarios`); its [ros] section names topics and limits")
    sp.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                    help="override a scenario field, e.g. ros.domain_id=7 (repeatable)")
    sp.add_argument("--interface", metavar="IFACE", default=None, help=_NET_HELP)
    sp.add_argument("--peer", action="append", default=[], metavar="ADDR",
                    help="extra unicast discovery peer (with --interface; repeatable), for "
                         "networks that drop multicast")
    sp.add_argument("--dds-config", metavar="FILE", default=None,
                    help="a Cyclone DDS XML file of your own, merged after clustersync's "
                         "configuration for --interface (only with --interface; "
                         "CYCLONEDDS_URI is ignored)")
    sp.add_argument("--quiet", action="store_true", help="no status lines")


def _check_network(args) -> str | None:
    """Check the network options; return the ``--dds-config`` XML (or None)."""
    from ..hardware.dds import read_dds_config

    if args.peer and not args.interface:
        raise ClusterSyncError("--peer: only with --interface (loopback needs no peers)")
    if args.dds_config is None:
        return None
    return read_dds_config(args.dds_config, args.interface)


@contextmanager
def _stop_on_signals(stopper):
    """Route SIGINT and SIGTERM to ``stopper(reason)`` while the block runs."""
    def handler(signum, frame):
        stopper(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _positive(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not x > 0 or x == float("inf"):
        raise ClusterSyncError(f"{what}: expected a time > 0 s, got {text!r}")
    return x


def _open_logger(args, scenario):
    """The run's rosbag2 logger (:class:`clustersync.hardware.bag.BagLogger`), or None with
    ``--no-bag``. Default directory: ``clustersync-out/bridge-<scenario>-<date-time>``."""
    if args.no_bag:
        return None
    from ..hardware.bag import BagLogger

    path = Path(args.bag) if args.bag else (
        Path("clustersync-out") / f"bridge-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    path.parent.mkdir(parents=True, exist_ok=True)
    return BagLogger(path, scenario)


def cmd_bridge(args) -> int:
    """`clustersync bridge`: drive the robots over DDS."""
    from ..hardware.bridge import Bridge, check_topics
    from ._common import _load

    dds_config = _check_network(args)
    s = _load(args.scenario, args.set)
    check_topics(s)
    duration = None if args.duration is None else _positive(args.duration, "--duration")
    echo = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    if args.realtime:
        from ..hardware.bridge import enable_realtime

        problem = enable_realtime()
        if problem and echo:
            echo(f"--realtime: {problem}")
    logger = _open_logger(args, s)
    try:
        bridge = Bridge(s, interface=args.interface, peers=args.peer, dry_run=args.dry_run,
                        logger=logger, echo=echo, dds_config=dds_config)
    except BaseException:
        if logger is not None:
            logger.close()
        raise
    if echo:
        if logger is not None:
            echo(f"logging to {logger.path}/")
        t = bridge.topics
        kind = "PoseStamped" if s.ros.input == "pose" else "Odometry"
        echo(f"bridge {s.name}: domain {bridge.domain_id}, "
             f"{'interface ' + args.interface if args.interface else 'loopback only'}; "
             f"in {kind} {', '.join(t['input'])}; out "
             f"{'TwistStamped' if s.ros.twist_stamped else 'Twist'} {', '.join(t['cmd'])}"
             f"{' (dry run: not published)' if args.dry_run else ''}; e-stop {t['estop']}")
    refused = None
    with _stop_on_signals(bridge.request_stop):
        try:
            stats = bridge.run(duration)
        except ClusterSyncError as exc:  # start-up refused: the stats still say why
            refused, stats = exc, bridge.stats()
    summary = stats.summary()
    summary["stop_reason"] = bridge._stop_reason or "end of run"
    if refused is not None:
        summary["refused"] = str(refused)
    if args.stats:
        Path(args.stats).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if refused is not None:
        raise refused
    if echo:
        echo("bridge done: " + ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in summary.items()
            if k in ("periods", "latency_median_ms", "latency_p99_ms", "latency_max_ms",
                     "missed_periods", "rejected_nonfinite", "rejected_jump",
                     "watchdog_stops", "singular_stops", "estop_stops")
            or (s.safety.enabled and k in ("infeasible_stops", "stall_stops",
                                           "filtered_commands"))))
    return 0


def _fault(text: str, what: str, fields: int) -> tuple:
    """Parse a fault option (``--hold``, ``--nan``, ``--teleport``, ``--offset``)."""
    parts = text.split(":")
    try:
        if len(parts) != fields:
            raise ValueError
        return (int(parts[0]), *(float(p) for p in parts[1:]))
    except ValueError:
        form = {"hold": "ROBOT:START:END", "nan": "ROBOT:TIME",
                "teleport": "ROBOT:TIME:DX:DY", "offset": "ROBOT:TIME:DX:DY"}[what]
        raise ClusterSyncError(f"--{what}: expected {form} (robot 1-based, times in s), got "
                               f"{text!r}") from None


def cmd_virtual(args) -> int:
    """`clustersync virtual-robots`: simulated robots on DDS."""
    from ..hardware.bridge import check_topics
    from ..hardware.virtual import VirtualRobots
    from ._common import _load

    dds_config = _check_network(args)
    s = _load(args.scenario, args.set)
    check_topics(s)
    duration = None if args.duration is None else _positive(args.duration, "--duration")
    robots = None
    if args.robots:
        try:
            robots = [int(r) for r in args.robots.split(",")]
        except ValueError:
            raise ClusterSyncError(f"--robots: expected robot numbers like 1,3, got "
                                   f"{args.robots!r}") from None
    echo = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    if args.realtime:
        from ..hardware.bridge import enable_realtime

        problem = enable_realtime(40)
        if problem and echo:
            echo(f"--realtime: {problem}")
    vr = VirtualRobots(s, robots=robots, publish=args.publish,
                       holds=[_fault(h, "hold", 3) for h in args.hold],
                       nans=[_fault(h, "nan", 2) for h in args.nan],
                       teleports=[_fault(h, "teleport", 4) for h in args.teleport],
                       offsets=[_fault(h, "offset", 4) for h in args.offset],
                       interface=args.interface, peers=args.peer, echo=echo,
                       dds_config=dds_config)
    with _stop_on_signals(lambda reason: vr.request_stop()):
        summary = vr.run(duration)
    if echo:
        echo("virtual robots done: " + json.dumps(summary))
    return 0


def add_commands(sub) -> None:
    """Add ``bridge`` and ``virtual-robots`` to the ``clustersync`` parser.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of :func:`clustersync.cli.build_parser`.
    """
    b = sub.add_parser(
        "bridge", help="drive real robots over ROS 2 / DDS with the scenario's controller",
        description="Run the scenario's controller at controller.rate_hz against robots "
                    "reached over DDS (ROS 2 on the wire, no ROS install): poses in "
                    "(PoseStamped /robotN/pose or Odometry /robotN/odom), Twist out on "
                    "/robotN/cmd_vel. Safety: commands saturated to the robot limits; "
                    "watchdog, bad-pose rejection, singular-formation stop and e-stop "
                    "(std_msgs/Bool) publish zero Twists; a jumped pose stops the team until "
                    "it is consistent again (or an operator confirms it with an e-stop "
                    "cycle); Ctrl-C / SIGTERM stop every robot before exit. Refuses to start "
                    "(exit 2) unless every robot is seen where its label says (a rigid fit "
                    "to the scenario's start, then the optimal assignment must be the "
                    "identity: swaps, cyclic relabels and mirror images are refused, for any "
                    "number of robots), within the operational limits.")
    _network(b)
    b.add_argument("--dry-run", action="store_true",
                   help="compute and log the commands, publish nothing")
    b.add_argument("--duration", metavar="S", default=None,
                   help="seconds of control (default: the scenario's duration)")
    b.add_argument("--realtime", action="store_true",
                   help="run under the SCHED_FIFO real-time scheduler (Linux; needs root or "
                        "CAP_SYS_NICE): fewer missed periods on a busy computer")
    b.add_argument("--stats", metavar="FILE", default=None,
                   help="write the counters and timing summary (JSON) here at exit (also "
                        "when start-up is refused)")
    bag = b.add_mutually_exclusive_group()
    bag.add_argument("--bag", metavar="DIR", default=None,
                     help="rosbag2 (MCAP) of the run: poses in, commands out, controller "
                          "internals, safety events (a new directory; default "
                          "clustersync-out/bridge-<scenario>-<date-time>); read it with "
                          "`clustersync analyze`")
    bag.add_argument("--no-bag", action="store_true", help="write no bag")
    b.set_defaults(func=cmd_bridge)

    v = sub.add_parser(
        "virtual-robots", help="simulated TurtleBot3s on DDS (for the bridge, on one machine)",
        description="Simulate the scenario's robots with the simulator's kinematic plant "
                    "(robot limits, [sensing] noise, latency and dropout, [actuation]) behind "
                    "ROS 2 topics: subscribe to each /robotN/cmd_vel, publish PoseStamped "
                    "and/or Odometry at the capture rate from the scenario's start poses. "
                    "A robot without cmd_vel for 0.5 s stops (the TurtleBot3 firmware's "
                    "CONTROL_MOTOR_TIMEOUT). The scenario's disturbances are timed from the "
                    "first command received (the bridge's control clock); --hold, --nan, "
                    "--teleport and --offset from the start of virtual-robots.")
    _network(v)
    v.add_argument("--duration", metavar="S", default=None,
                   help="seconds to run (default: until Ctrl-C / SIGTERM)")
    v.add_argument("--realtime", action="store_true",
                   help="run under SCHED_FIFO (priority 40, below the bridge's 50)")
    v.add_argument("--robots", metavar="LIST", default=None,
                   help="robot numbers to simulate, e.g. 2,3 (default all)")
    v.add_argument("--publish", choices=("pose", "odometry", "both"), default=None,
                   help="what to publish (default: what the bridge reads, ros.input)")
    v.add_argument("--hold", action="append", default=[], metavar="ROBOT:START:END",
                   help="stop publishing ROBOT's pose for START <= t < END s (repeatable)")
    v.add_argument("--nan", action="append", default=[], metavar="ROBOT:TIME",
                   help="publish one NaN pose of ROBOT at TIME s (repeatable)")
    v.add_argument("--teleport", action="append", default=[], metavar="ROBOT:TIME:DX:DY",
                   help="publish one pose of ROBOT displaced by (DX, DY) m at TIME s "
                        "(a glitch; repeatable)")
    v.add_argument("--offset", action="append", default=[], metavar="ROBOT:TIME:DX:DY",
                   help="publish every pose of ROBOT from TIME s on displaced by (DX, DY) m "
                        "(a persistent motion-capture offset; repeatable)")
    v.set_defaults(func=cmd_virtual)
