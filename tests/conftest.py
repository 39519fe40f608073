"""Shared test fixtures and hypothesis strategies."""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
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
