"""The paper's 3-robot (and 2-robot) results do not change by a bit (issue 11).

``tests/data/golden_n3.json`` was written by the engine *before* n became general (commit
3d4c840): for nine shipped scenarios in the four controller modes (70 s each), a SHA-256 of
the true poses and every diagnostic array, and the metrics' ``repr``. The n-robot engine
must reproduce all of them exactly.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync.scenario import load_scenario, with_overrides

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_n3.json").read_text())


def _fingerprint(name: str, mode: str) -> dict:
    s = with_overrides(load_scenario(name), {"controller.mode": mode, "duration": 70.0})
    r = cs.simulate(s)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(r.poses).tobytes())
    for a in r.diagnostics:
        h.update(np.ascontiguousarray(a).tobytes())
    return {"sha256": h.hexdigest(),
            "metrics": {k: repr(float(v)) for k, v in dict(r.metrics[0]).items()}}


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_paper_results_are_bit_identical_to_the_three_robot_engine(key):
    name, mode = key.split("/")
    got = _fingerprint(name, mode)
    # metrics added since (the safety metrics of issue 13) are new, not changed: compare the
    # golden file's names, and that none of them went missing
    assert {k: got["metrics"].get(k) for k in GOLDEN[key]["metrics"]} == GOLDEN[key]["metrics"]
    assert got["sha256"] == GOLDEN[key]["sha256"]


def test_the_golden_file_covers_every_mode_of_the_paper_scenarios():
    modes = {k.split("/")[1] for k in GOLDEN}
    names = {k.split("/")[0] for k in GOLDEN}
    assert modes == {"A", "B", "C", "classic"}
    assert {"s1", "s2", "s3", "s4", "s5", "s6", "pair"} <= names
