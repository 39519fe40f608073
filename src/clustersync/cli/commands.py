"""The simulation commands: run, compare, gains, reproduce, sweep, scenarios.
"""

from __future__ import annotations

import itertools
import textwrap
from collections.abc import Sequence
from pathlib import Path

from ..errors import ClusterSyncError
from ._common import (
    EXIT_FAIL,
    WIDTH,
    _certificate,
    _load,
    _out_dir,
    _print_certificate_line,
    _table,
    metrics_summary,
    safety_summary,
)


def cmd_run(args) -> int:
    """`clustersync run`: simulate one scenario, print metrics (and the safety lines with the
    filter on or obstacles), write its directory (with the safety / clearance figures that
    apply)."""
    from ..batch import check_memory
    from ..io import write_run
    from ..sim import simulate, warm_up
    from .bag import check_run_options, export_from_run

    warm_up(progress=args.progress)  # a first run compiles for ~15 s: say so, with a bar
    s = _load(args.scenario, args.set)
    warm_up(s, progress=args.progress)  # the physics kernels, if plant = "mujoco"
    check_run_options(args)  # refuse an existing --bag directory before simulating
    if args.seed is not None:
        from dataclasses import replace

        from ..scenario import ScenarioError

        if not 0 <= args.seed < 2**63:
            raise ScenarioError(f"(--seed) expected an integer in [0, 2**63), got {args.seed}",
                                "seed")
        s = replace(s, seed=args.seed)
    figures = s.outputs.figures and not args.no_figures
    video = args.video or s.outputs.video
    record = figures or video or s.outputs.timeseries or getattr(args, "bag", None) is not None
    check_memory([s], record=record, writes_timeseries=s.outputs.timeseries)
    out = _out_dir(args.out, Path("clustersync-out") / s.name)
    cert, feas = _certificate(s)
    print(f"scenario {s.name}: {s.description}".rstrip(": "))
    _print_certificate_line(cert)
    if not feas.ok:
        for r in feas.reasons:
            print(f"feasibility: {r}")
    result = simulate(s, progress=args.progress, record=record)
    print(metrics_summary(result.metrics[0]))
    if s.safety.enabled or s.obstacles:
        print(safety_summary(result.metrics[0], filter_on=s.safety.enabled,
                             plan=s.clearance_plan()))
    mujoco_video = s.plant == "mujoco" and video  # a MuJoCo top-view render
    written = write_run(result, out, figures=figures, timeseries=s.outputs.timeseries,
                        video=video and not mujoco_video, progress=args.progress)
    if mujoco_video:
        from ..render import render_video

        written["video"] = render_video(result, out / "animation", progress=args.progress)
    print(f"wrote {len(written)} files to {out}/")
    export_from_run(args, result)  # prints "wrote bag DIR/"
    return 0


def _variants(base, sets: Sequence[str]):
    from ..scenario import parse_override, with_overrides

    parsed = [parse_override(t) for t in sets]
    if not parsed:
        raise ClusterSyncError("compare: give at least one --set PATH=VALUE[,VALUE...]")
    out = []
    for combo in itertools.product(*(vals for _, vals in parsed)):
        over = {path: v for (path, _), v in zip(parsed, combo, strict=True)}
        label = ", ".join(f"{p.split('.')[-1]}={v}" for p, v in over.items())
        out.append((label, with_overrides(base, over)))
    return out


def cmd_compare(args) -> int:
    """`clustersync compare`: run the variants of --set side by side."""
    from ..batch import check_memory
    from ..plotting import overlay_title, plot_overlay, save_figures
    from ..sim import simulate, warm_up

    warm_up(progress=args.progress)
    base = _load(args.scenario)
    variants = _variants(base, args.set)
    check_memory([s for _, s in variants], record=True)
    out = _out_dir(args.out, Path("clustersync-out") / f"compare-{base.name}")
    result = simulate([s for _, s in variants], progress=args.progress)
    keys = ["tracking_iae", "centroid_iae", "orientation_iae", "shape_iae", "sync_iae",
            "tracking_final", "centroid_final", "shape_final", "tracking_settling_time",
            "saturation_time", "converged"]
    rows = [[k, *[result.metrics[i][k] for i in range(len(variants))]] for k in keys]
    print(_table(rows, ["metric", *[lab for lab, _ in variants]]))
    fig = plot_overlay([(lab, result, i) for i, (lab, _) in enumerate(variants)],
                       title=overlay_title(base.name, args.set))
    written = save_figures({"overlay": fig}, out, base.outputs.formats)
    table = result.metrics_table()
    table.insert(1, "variant", [lab for lab, _ in variants])
    table.to_csv(out / "metrics.csv", index=False)
    print(f"wrote {len(written) + 1} files to {out}/")
    return 0


def cmd_gains(args) -> int:
    """`clustersync gains`: print the certificate; with --map, the gain map.

    After G1–G8 it prints the exact Floquet certificate of mode B (formations §2.2) when
    the scenario runs mode B with a periodic reference, a short line otherwise; with
    --monodromy also the numerical monodromy of the full loop in the scenario's mode.
    --json prints one JSON object instead of the text. Exit code 1 when G1–G8 fail, and in
    mode B also when the Floquet verdict is FAIL or UNDAMPED (the tracking error does not
    converge, whatever the paper's conditions say); NOT PERIODIC does not change it.
    """
    import json
    from dataclasses import fields, is_dataclass

    import numpy as np

    from ..floquet import floquet_certificate
    from ..monodromy import numerical_monodromy

    s = _load(args.scenario, args.set)
    if args.map:
        if not 2 <= args.grid <= 101:
            raise ClusterSyncError(f"--grid: expected an integer in [2, 101], got {args.grid}")
        steps = args.duration * s.controller.rate_hz
        if not (0 < args.duration <= 1e5 and steps >= 10):
            raise ClusterSyncError(f"--duration: expected a time in (0, 1e5] s of at least 10 "
                                   f"control periods, got {args.duration}")
        out = _out_dir(args.out, Path("clustersync-out") / f"gains-{s.name}")
    as_json = getattr(args, "json", False)
    cert, feas = _certificate(s)
    c = s.controller
    flq = None
    if c.mode == "B":
        n = s.robots.count
        flq = floquet_certificate(s.trajectory_object(), c.gains(n), n, c.dt,
                                  v_min=c.v_min, duration=s.duration)
        floquet_line = flq.summary()
    else:
        floquet_line = (f"Floquet certificate: the exact test is for mode B (this scenario "
                        f"runs mode {c.mode}); --monodromy estimates the multipliers of the "
                        "full loop numerically")
    mono = None
    if getattr(args, "monodromy", False):
        try:
            mono = numerical_monodromy(s)
        except ClusterSyncError as exc:
            mono = f"numerical monodromy: not available ({exc})"
    floquet_fails = flq is not None and flq.verdict in ("FAIL", "UNDAMPED")
    rc = 0 if cert.verdict and not floquet_fails else EXIT_FAIL
    if not as_json:
        print(cert.summary())
        print(feas.summary())
        print(floquet_line)
        if mono is not None:
            print(mono if isinstance(mono, str) else mono.summary())
        if cert.verdict and floquet_fails:
            print(f"exit 1: the gain certificate passes, but the exact Floquet test says "
                  f"{flq.verdict} in mode B")
    doc = {}
    if args.map:
        from ..gainmap import gain_map

        path, summary = gain_map(s, out, points=args.grid, duration=args.duration,
                                 progress=args.progress)
        if as_json:
            doc["map"] = {"path": str(path), "summary": summary}
        else:
            print(summary)
            print(f"wrote {path}")
    if as_json:
        def plain(x):
            if is_dataclass(x) and not isinstance(x, type):
                return {f.name: getattr(x, f.name) for f in fields(x)}
            if isinstance(x, np.ndarray):
                return x.tolist()
            if isinstance(x, np.generic):
                return x.item()
            return str(x)

        doc = {"scenario": s.name, "mode": c.mode, "certificate": cert.to_dict(),
               "feasibility": plain(feas),
               "floquet": None if flq is None else flq.to_dict(),
               "monodromy": (None if mono is None else mono if isinstance(mono, str) else
                             mono.to_dict()),
               "exit_code": rc, **doc}
        text = json.dumps(doc, default=plain, ensure_ascii=False, indent=1)
        print(text.replace("NaN", '"nan"').replace("-Infinity", '"-inf"')
              .replace("Infinity", '"inf"'))
    return rc


def cmd_reproduce(args) -> int:
    """`clustersync reproduce`: the reproduction report."""
    from ..report import reproduce
    from ..sim import warm_up

    warm_up(progress=args.progress)
    out = _out_dir(args.out, Path("clustersync-out/reproduce"))
    docs = _out_dir(args.docs, Path("docs"), "--docs") if args.docs else None
    paths = reproduce(out, docs=docs,
                      quick=args.quick, progress=args.progress)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_sweep(args) -> int:
    """`clustersync sweep`: run (or resume) a parameter sweep."""
    from ..sweep import describe, load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    print(describe(spec))
    if args.scheduler and args.dask_local:
        raise ClusterSyncError("--scheduler and --dask-local: give one or the other")
    out = _out_dir(args.out, Path("clustersync-out") / f"sweep-{spec.name}")
    res = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler,
                    dask_local=args.dask_local, progress=args.progress is not False)
    import pandas as pd

    table = pd.read_parquet(res.table)
    print(f"{len(table)} runs ({res.ran} chunk(s) simulated, {res.skipped} already done): "
          f"{int(table.converged.sum())} converged, {int(table.diverged.sum())} diverged")
    print(f"wrote {res.table} and {len(res.figures)} figure files to {out}/")
    return 0


def cmd_scenarios(args) -> int:
    """`clustersync scenarios`: list the shipped scenarios."""
    from ..scenario import list_scenarios

    rows = list_scenarios()
    first = max(len(name) for name, _ in rows)
    room = max(20, WIDTH - first - 2)
    lines = [f"{'name'.ljust(first)}  description", f"{'-' * first}  {'-' * room}"]
    for name, text in rows:
        wrapped = textwrap.wrap(text, room) or [""]
        lines.append(f"{name.ljust(first)}  {wrapped[0]}")
        lines += [f"{'':{first}}  {more}" for more in wrapped[1:]]
    print("\n".join(lines))
    return 0
