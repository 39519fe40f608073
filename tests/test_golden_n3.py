"""The paper's 3-robot (and 2-robot) results stay the paper's (issues 11 and 12).

``tests/data/golden_n3.json`` was written by the engine *before* n became general (commit
3d4c840): for nine shipped scenarios in the four controller modes (70 s each), a SHA-256 of
the true poses and every diagnostic array, and the metrics' ``repr``. The n-robot engine
reproduced all of them exactly, up to commit fb2c63d. Engine v2 (issue 12) lets results move
by rounding, at most 1e-12 m: the file also holds each case's true poses every 7 s, written at
fb2c63d by ``tools/golden_samples.py``, and the test compares the poses to 1e-12 m (rad) and
the metrics to 1e-9 relative (settling times to one control period: a threshold crossing
may move by a step) instead of the fingerprint.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync.scenario import load_scenario, with_overrides

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_n3.json").read_text())


def _fingerprint(name: str, mode: str) -> dict:
    """The sampled true poses and the metrics of one golden case (the file's SHA-256 of
    every array is kept as the record of issue 11's bit-for-bit check, no longer tested)."""
    s = with_overrides(load_scenario(name), {"controller.mode": mode, "duration": 70.0})
    r = cs.simulate(s)
    return {"poses": r.poses[0, ::EVERY],
            "metrics": {k: float(v) for k, v in dict(r.metrics[0]).items()}}


EVERY = 350  # control steps between the golden pose samples (tools/golden_samples.py)
POSE_TOL = 1e-12  # m and rad: issue 12's bound on a change of the engine
METRIC_RTOL = 1e-9
DT = 0.02  # s: the golden scenarios' control period


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_paper_results_stay_within_rounding_of_the_three_robot_engine(key):
    name, mode = key.split("/")
    got = _fingerprint(name, mode)
    want = np.array(GOLDEN[key]["poses"])
    assert got["poses"].shape == want.shape
    dev = np.abs(got["poses"] - want)
    dev[..., 2] = np.abs(np.angle(np.exp(1j * (got["poses"][..., 2] - want[..., 2]))))
    assert dev.max() <= POSE_TOL, f"{key}: poses moved by {dev.max():.2e}"
    # metrics added since (the safety metrics of issue 13) are new, not changed: compare the
    # golden file's names, and that none of them went missing
    for k, text in GOLDEN[key]["metrics"].items():
        g, w = got["metrics"][k], float(text)
        if math.isnan(w) or math.isinf(w):
            assert g == w or (math.isnan(g) and math.isnan(w)), (key, k, g, w)
        elif k.endswith("settling_time"):
            assert abs(g - w) <= DT + 1e-9, (key, k, g, w)
        else:
            assert g == pytest.approx(w, rel=METRIC_RTOL, abs=1e-12), (key, k, g, w)


def test_the_tolerances_can_fail():
    """A perturbation of 1e-9 m at the start moves the golden poses past the tolerance."""
    name, mode = "s1", "A"
    s = with_overrides(load_scenario(name), {"controller.mode": mode, "duration": 70.0})
    start = np.array(s.initial_poses(), dtype=float)
    start[0, 0] += 1e-9
    r = cs.simulate(with_overrides(s, {"robots.initial_poses": start.tolist()}))
    dev = np.abs(r.poses[0, ::EVERY] - np.array(GOLDEN[f"{name}/{mode}"]["poses"]))
    assert dev.max() > POSE_TOL


def test_the_golden_file_covers_every_mode_of_the_paper_scenarios():
    modes = {k.split("/")[1] for k in GOLDEN}
    names = {k.split("/")[0] for k in GOLDEN}
    assert modes == {"A", "B", "C", "classic"}
    assert {"s1", "s2", "s3", "s4", "s5", "s6", "pair"} <= names
