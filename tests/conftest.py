"""Shared test helpers, fixtures and hypothesis strategies.

Helpers are plain functions, imported by test files with ``from conftest import ...``;
the fixtures are found by pytest. Session fixtures: :func:`_warm_numba_cache` (autouse: the
numba compile happens once, before the first test), :func:`reproduce_quick` (the quick
reproduction report, shared by tests/test_cli.py and tests/test_outputs.py) and
:func:`s6_kicked` (a 20 s S6 run with its kick at 10 s).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

settings.register_profile("ci", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")

angle = st.floats(-math.pi, math.pi, allow_nan=False)
coord = st.floats(-5.0, 5.0, allow_nan=False)
side = st.floats(0.1, 3.0, allow_nan=False)
beta_mag = st.floats(0.1, math.pi - 0.1, allow_nan=False)


@st.composite
def triangle_cluster(draw, clockwise: bool | None = None) -> np.ndarray:
    """A valid n = 3 cluster vector; sign of β_c random unless ``clockwise`` is given."""
    cw = draw(st.booleans()) if clockwise is None else clockwise
    b = draw(beta_mag) * (-1.0 if cw else 1.0)
    return np.array([draw(coord), draw(coord), draw(angle), draw(angle), draw(angle),
                     draw(angle), draw(side), draw(side), b])


@st.composite
def pair_cluster(draw) -> np.ndarray:
    """A valid n = 2 cluster vector."""
    return np.array([draw(coord), draw(coord), draw(angle), draw(angle), draw(angle),
                     draw(st.floats(0.05, 2.0))])


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SVG_TAG = "{http://www.w3.org/2000/svg}svg"
# the shipped scenario files and their names, sorted
SCENARIOS_DIR = resources.files("clustersync").joinpath("scenarios")
SHIPPED = sorted(Path(p.name).stem for p in SCENARIOS_DIR.iterdir() if p.name.endswith(".toml"))
DT = 0.02  # s: the shipped scenarios run at 50 Hz
# `clustersync run` of the default scenario shortened to 20 s; its kick (t = 60 s) is moved
# inside the run
SHORT_DEFAULT = ["--set", "duration=20", "--set", "disturbances.0.time=10"]


# ---------------------------------------------------------------------------------------
# scenarios and results


def sc(name: str, **overrides):
    """A shipped scenario with dotted-path overrides given as keyword arguments
    (``controller__mode="B"`` for ``controller.mode``), applied in the order given."""
    from clustersync.scenario import load_scenario, with_overrides

    s = load_scenario(name)
    if overrides:
        s = with_overrides(s, {k.replace("__", "."): v for k, v in overrides.items()})
    return s


def step_index(t: float, dt: float = DT) -> int:
    """The control step at time ``t`` (s)."""
    return round(t / dt)


def pose_residual(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference of two pose arrays (..., 3), headings compared modulo 2π."""
    from clustersync.angles import wrap_angle

    d = np.abs(a[..., :2] - b[..., :2]).max(initial=0.0)
    return max(d, np.abs(wrap_angle(a[..., 2] - b[..., 2])).max(initial=0.0))


def metrics_equal(a: dict, b: dict) -> bool:
    """Same metric names, every value identical (NaN equal to NaN)."""
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def results_equal(a, b) -> bool:
    """Every recorded array and metric of two results identical (bit for bit)."""
    return (np.array_equal(a.t, b.t) and np.array_equal(a.poses, b.poses)
            and np.array_equal(a.measured, b.measured)
            and all(np.array_equal(x, y) for x, y in zip(a.diagnostics, b.diagnostics,
                                                          strict=True))
            and len(a.metrics) == len(b.metrics)
            and all(metrics_equal(x, y) for x, y in zip(a.metrics, b.metrics, strict=True)))


# ---------------------------------------------------------------------------------------
# files


def assert_png(path: Path, min_bytes: int = 10_000, min_side: int = 101) -> None:
    """A valid PNG of more than ``min_bytes`` bytes, at least ``min_side`` pixels a side."""
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > min_bytes, (path, len(data))
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG", path
        assert min(im.size) >= min_side, (path, im.size)


def assert_svg(path: Path) -> None:
    """An XML file whose root is an SVG element."""
    assert ET.parse(path).getroot().tag == SVG_TAG, path


def strict_json(path: Path) -> dict:
    """Parse JSON refusing NaN / Infinity (not JSON, although Python writes them)."""
    def refuse(token):
        raise AssertionError(f"{path.name}: non-standard JSON constant {token}")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


# ---------------------------------------------------------------------------------------
# random data


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def random_poses(n: int, size: int, seed: int = 0, min_dist: float = 0.1) -> np.ndarray:
    """Random well-separated formations, shape (size, n, 3)."""
    g = rng(seed)
    out = []
    while len(out) < size:
        P = np.column_stack([g.uniform(-2, 2, (n, 2)), g.uniform(-math.pi, math.pi, n)])
        d = [np.hypot(*(P[i, :2] - P[j, :2])) for i in range(n) for j in range(i + 1, n)]
        far = n == 2 or np.hypot(*(P[0, :2] - P[:, :2].mean(0))) > min_dist
        if min(d) > min_dist and far:
            out.append(P)
    return np.array(out)


# ---------------------------------------------------------------------------------------
# the command line


def cli(*args: str) -> tuple[int, str, str]:
    """Run ``clustersync ARGS`` in-process: (exit code, stdout, stderr).

    argparse's own exits (``--help``, usage errors) come back as their SystemExit code.
    """
    from clustersync.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def assert_clean_error(rc: int, err: str, *words: str) -> str:
    """Exit code 2, exactly one stderr line ``error: ...`` containing ``words``, no traceback."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# ---------------------------------------------------------------------------------------
# session fixtures: one compile warm-up, one quick reproduction report, one kicked S6 run


@pytest.fixture(scope="session", autouse=True)
def _warm_numba_cache():
    """Compile the simulation kernels once, before the first test, if the cache is cold.

    No test's timing (or ``--durations`` line) then includes the ~50 s compile. Silent and
    milliseconds when the cache is warm. Tests of cold compiles are unaffected: they use a
    fresh ``NUMBA_CACHE_DIR`` (subprocesses) or a monkeypatched ``numba.config.CACHE_DIR``.
    """
    from clustersync.sim import warm_up

    warm_up(progress=False)


@pytest.fixture(scope="session")
def reproduce_quick(tmp_path_factory) -> dict:
    """``clustersync reproduce --quick`` run once for the session (in-process, ~60 s).

    Keys: ``rc``, ``stdout``, ``stderr`` (the command's), ``out`` (its ``--out``; ``--docs``
    is ``out / "docs"``), ``paths`` (what :func:`clustersync.report.reproduce` returned,
    ``None`` if it was not reached), ``md`` (report.md) and ``csv`` (results.csv as a
    DataFrame), both ``None`` when not written.
    """
    import pandas as pd

    from clustersync import report

    out = tmp_path_factory.mktemp("reproduce")
    returned = []
    real = report.reproduce

    def spy(*args, **kwargs):
        paths = real(*args, **kwargs)
        returned.append(paths)
        return paths

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(report, "reproduce", spy)
        rc, stdout, stderr = cli("reproduce", "--quick", "--no-progress", "--out", out,
                                 "--docs", out / "docs")
    md, csv = out / "report.md", out / "results.csv"
    return {"rc": rc, "out": out, "stdout": stdout, "stderr": stderr,
            "paths": returned[0] if returned else None,
            "md": md.read_text(encoding="utf-8") if md.is_file() else None,
            "csv": pd.read_csv(csv) if csv.is_file() else None}


@pytest.fixture(scope="session")
def s6_kicked():
    """S6 cut to 20 s with its kick (robot 2, dx = 0.15, dy = 0.10) moved to t = 10 s:
    three robots, recorded. Shared read-only: do not modify the result."""
    from clustersync.sim import simulate

    return simulate(sc("s6", duration=20, disturbances__0__time=10.0))


@pytest.fixture
def no_ffmpeg(monkeypatch):
    """imageio-ffmpeg finds no ffmpeg binary (the GIF fallback of videos)."""
    import imageio_ffmpeg

    def missing():
        raise RuntimeError("no ffmpeg here")

    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", missing)


# ---------------------------------------------------------------------------------------
# DDS tests (test_bridge, test_bridge_safety)

# one block of domain ids per test session (pid-based, so concurrent sessions rarely meet);
# one counter, so two test modules never share a domain
_DOMAIN_BASE = 5 + (os.getpid() % 12) * 10
_next_domain = [0]


def dds_domain() -> int:
    """A DDS domain id no other test of this session uses."""
    d = _DOMAIN_BASE + _next_domain[0]
    _next_domain[0] += 1
    assert d <= 199, "domain ids 200+ are left to tests that pick their own"
    return d


@pytest.fixture(scope="module")
def loopback():
    """Loopback-only DDS for this process and its subprocesses (before any participant)."""
    from clustersync.hardware.dds import loopback_config

    xml = loopback_config()
    old = os.environ.get("CYCLONEDDS_URI")
    os.environ["CYCLONEDDS_URI"] = xml
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env["CYCLONEDDS_URI"] = xml
    env["PYTHONUNBUFFERED"] = "1"
    yield env
    if old is None:
        os.environ.pop("CYCLONEDDS_URI", None)
    else:
        os.environ["CYCLONEDDS_URI"] = old


def cli_argv(*args: str) -> list[str]:
    """The argv of ``clustersync ARGS`` in a subprocess (this interpreter)."""
    return [sys.executable, "-m", "clustersync.cli", *args]


def stop_process(p: subprocess.Popen, timeout: float = 15.0) -> tuple[str, str]:
    """SIGTERM a subprocess (kill it after ``timeout`` s); its (stdout, stderr)."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        return p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()


class Recorder:
    """A logger (the duck-typed interface the bag writer implements) that keeps everything."""

    def __init__(self) -> None:
        self.poses, self.commands, self.diags, self.events = [], [], [], []
        self.closed = False

    def pose(self, t_ns, i, x, y, yaw):
        self.poses.append((t_ns, i, x, y, yaw))

    def command(self, t_ns, i, v, w):
        self.commands.append((t_ns, i, v, w))

    def internals(self, t_ns, diag):
        self.diags.append((t_ns, diag))

    def event(self, t_ns, text):
        self.events.append((t_ns, text))

    def close(self):
        self.closed = True


def socket_inodes(pid: int) -> set[str]:
    """Inode numbers of the sockets a process has open (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def bag_logging_child(*, period: float, flush_period: float | None = None,
                      yaw_step: float = 0.0, event_every: int | None = None) -> str:
    """The source of a child process that logs a 3-robot bag (argv[1]) until it is killed.

    It prints ``logging`` once the logger is open, then logs poses, internals and commands
    every ``period`` s (yaw ``yaw_step``·k; an event every ``event_every`` steps).
    """
    flush = "" if flush_period is None else f", flush_period={flush_period!r}"
    event = ("" if event_every is None else
             f"    if k % {event_every} == 0:\n        log.event(now, f\"step {{k}}\")\n")
    return (
        "import sys, time\n"
        "from clustersync import default_scenario\n"
        "from clustersync.controllers import empty_diagnostics\n"
        "from clustersync.hardware.bag import BagLogger\n\n"
        f"log = BagLogger(sys.argv[1], default_scenario(){flush})\n"
        "row = empty_diagnostics((), 3)\n"
        "for a in row:\n    a[...] = 0\n"
        "print(\"logging\", flush=True)\n"
        "t0, k = time.monotonic(), 0\n"
        "while True:\n"
        "    now = time.time_ns()\n"
        "    for i in range(3):\n"
        f"        log.pose(now, i, 0.01 * k, float(i), {yaw_step!r} * k)\n"
        "    row.c[0] = k\n"
        "    log.internals(now, row)\n"
        "    for i in range(3):\n"
        "        log.command(now, i, 0.1, 0.2)\n"
        + event +
        "    k += 1\n"
        f"    time.sleep(max(0.0, t0 + {period!r} * k - time.monotonic()))\n")
