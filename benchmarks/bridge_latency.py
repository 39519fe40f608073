"""Benchmark (not a test): pose-in → command-out latency of the DDS bridge.

For each control rate (default 50 Hz and 200 Hz) it runs the bridge in this process against
``clustersync virtual-robots`` in a subprocess (3 robots, S1, capture rate = control rate,
everything on loopback) for ``--duration`` seconds (default 600 s = 10 minutes) and reports
per control period:

* **latency** (pose-in → command-out): from the instant the step takes the latest poses
  from DDS to the instant its last command has been handed to DDS — the safety checks, the
  controller step, the saturation and three writes;
* **missed periods**: periods skipped because the loop woke after the next deadline, plus
  periods whose commands went out after the next period had begun;
* wake-up lateness after the deadline, and the DDS delivery time of the poses (writer's
  source timestamp → taken by the bridge), for context.

Target: p99 latency ≤ 2 ms and 0 missed periods.

Usage::

    python benchmarks/bridge_latency.py                       # 2 × 10 min
    python benchmarks/bridge_latency.py --duration 30 --rates 50,200
    python benchmarks/bridge_latency.py --markdown docs/performance.md   # append/replace
                                                                         # its section
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

SECTION = "## DDS bridge latency"


def run_one(rate: float, duration: float, domain: int, realtime: bool,
            rehearse_ms: float = 1.5, spin_ms: float = 0.3) -> dict:
    """One bridge run at ``rate`` Hz for ``duration`` s; returns the stats summary."""
    import clustersync as cs
    from clustersync.hardware.bridge import Bridge
    from clustersync.hardware.dds import loopback_config
    from clustersync.scenario import with_duration

    base = cs.load_scenario("s1")
    s = with_duration(cs.with_overrides(base, {"controller.rate_hz": rate,
                                               "ros.domain_id": domain}), duration)
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config())
    sets = ["--set", f"controller.rate_hz={rate}", "--set", f"ros.domain_id={domain}"]
    vr = subprocess.Popen([sys.executable, "-m", "clustersync.cli", "virtual-robots", "s1",
                           *sets, "--duration", str(duration + 60), "--quiet",
                           *(["--realtime"] if realtime else [])], env=env)
    try:
        if realtime:
            from clustersync.hardware.bridge import enable_realtime

            problem = enable_realtime()
            if problem:
                print(f"  ({problem})", flush=True)
                realtime = False
        bridge = Bridge(s, echo=None, rehearse_ms=rehearse_ms, spin_ms=spin_ms)
        t = time.monotonic()
        stats = bridge.run(duration)
        wall = time.monotonic() - t
    finally:
        if realtime:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        vr.terminate()
        vr.wait(timeout=30)
    out = stats.summary()
    out.update(rate_hz=rate, duration_s=duration, wall_s=wall, realtime=realtime,
               rehearse_ms=rehearse_ms, spin_ms=spin_ms)
    return out


def table(rows: list[dict]) -> str:
    """Markdown table of the runs."""
    head = ("| rate | scheduler | run | periods | latency median | p99 | max | missed periods "
            "| wake-up late p99 | pose delivery median / p99 |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['rate_hz']:g} Hz | {'SCHED_FIFO' if r['realtime'] else 'default'} | "
        f"{r['duration_s']:g} s | {r['periods']} | "
        f"{r['latency_median_ms']:.3f} ms | {r['latency_p99_ms']:.3f} ms | "
        f"{r['latency_max_ms']:.2f} ms | {r['missed_periods']} | "
        f"{r['wake_late_p99_ms']:.3f} ms | {r['pose_delivery_median_ms']:.3f} / "
        f"{r['pose_delivery_p99_ms']:.3f} ms |\n" for r in rows)
    return head + body


def section(rows: list[dict], machine: str) -> str:
    """The ``## DDS bridge latency`` section of docs/performance.md."""
    ok = all(r["latency_p99_ms"] <= 2.0 and r["missed_periods"] == 0 for r in rows)
    return (f"{SECTION}\n\n"
            "`python benchmarks/bridge_latency.py` (the bridge in one process, "
            "`clustersync virtual-robots` in another, 3 robots on S1, capture rate = control "
            "rate, Cyclone DDS on loopback). *Latency* is pose-in → command-out: from the "
            "instant a control step takes the latest poses from DDS to the instant its last "
            "Twist has been handed to DDS (safety checks, controller step, saturation, three "
            "writes). *Missed periods* counts periods skipped because the loop woke after the "
            "next deadline plus periods whose commands went out after the next period began. "
            "Pose delivery is writer source timestamp → taken by the bridge (same host).\n\n"
            + table(rows) +
            f"\nMachine: {machine}. Target p99 ≤ 2 ms and 0 missed periods: "
            f"{'met' if ok else 'NOT met'}"
            f"{'' if ok else ' (see the notes below the table)'}.\n")


def write_markdown(path: Path, text: str) -> None:
    """Append the section to ``path``, or replace an earlier copy of it (only ours)."""
    old = path.read_text(encoding="utf-8") if path.exists() else "# Performance\n"
    pattern = re.compile(rf"^{re.escape(SECTION)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(old):
        new = pattern.sub(lambda _: text + "\n", old, count=1)
    else:
        new = old.rstrip("\n") + "\n\n" + text
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(new.rstrip("\n") + "\n", encoding="utf-8")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=600.0, help="seconds per rate")
    p.add_argument("--rates", default="50,200", help="control rates (Hz), comma-separated")
    p.add_argument("--domain", type=int, default=203, help="DDS domain id (loopback)")
    p.add_argument("--realtime", action="store_true",
                   help="run the bridge thread under SCHED_FIFO (needs the privilege)")
    p.add_argument("--rehearse-ms", type=float, default=1.5,
                   help="Bridge rehearse_ms (0 = off)")
    p.add_argument("--spin-ms", type=float, default=0.3, help="Bridge spin_ms (0 = off)")
    p.add_argument("--markdown", default=None, help="append/replace the section in this file")
    p.add_argument("--json", default=None, help="write the raw summaries here")
    p.add_argument("--from-json", nargs="+", default=None, metavar="FILE",
                   help="do not run: build the table from summaries written by --json")
    args = p.parse_args(argv)
    machine = (f"{platform.machine()}, {os.cpu_count()} CPUs, Linux {platform.release()}, "
               f"Python {platform.python_version()}")
    if args.from_json:
        rows = [r for f in args.from_json for r in json.loads(Path(f).read_text())]
        print(table(rows))
        if args.markdown:
            write_markdown(Path(args.markdown), section(rows, machine))
            print(f"wrote {args.markdown}")
        return 0
    # every participant of this process and of the subprocess on loopback only
    from clustersync.hardware.dds import loopback_config

    os.environ["CYCLONEDDS_URI"] = loopback_config()
    rows = []
    for j, rate in enumerate(float(r) for r in args.rates.split(",")):
        print(f"bridge at {rate:g} Hz for {args.duration:g} s ...", flush=True)
        rows.append(run_one(rate, args.duration, args.domain + j, args.realtime,
                            args.rehearse_ms, args.spin_ms))
        print(json.dumps(rows[-1]), flush=True)
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1), encoding="utf-8")
    if args.markdown:
        write_markdown(Path(args.markdown), section(rows, machine))
        print(f"wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
