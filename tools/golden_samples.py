"""Add sampled true poses to ``tests/data/golden_n3.json`` (run once per change of lineage).

    python tools/golden_samples.py            # writes the "poses" of every golden case

The golden file's SHA-256 fingerprints were written by the 3-robot engine before n became
general (commit 3d4c840) and reproduced bit for bit until commit fb2c63d. Engine v2 (issue
12) allows results to move by rounding (≤ 1e-12 m, as its text says): the closed-form J⁻¹
without atan2, and later the vectorised transcendentals, change the last bits. So the file
also keeps, per case, the true poses every 7 s, written by this script at fb2c63d (whose
engine still matched every fingerprint); ``tests/test_golden_n3.py`` compares against them
with a tolerance instead of the fingerprint.
"""

from __future__ import annotations

import json
from pathlib import Path

import clustersync as cs
from clustersync.scenario import load_scenario, with_overrides

FILE = Path(__file__).resolve().parents[1] / "tests" / "data" / "golden_n3.json"
EVERY = 350  # control steps between samples: 7 s at 50 Hz


def main() -> None:
    golden = json.loads(FILE.read_text())
    for key in sorted(golden):
        name, mode = key.split("/")
        r = cs.simulate(with_overrides(load_scenario(name),
                                       {"controller.mode": mode, "duration": 70.0}))
        golden[key]["poses"] = r.poses[0, ::EVERY].tolist()
        print(key, len(golden[key]["poses"]), "samples")
    FILE.write_text(json.dumps(golden, indent=1) + "\n")


if __name__ == "__main__":
    main()
