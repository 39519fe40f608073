"""Property-based fuzzing of scenario files generated from the schema (issue 9).

:mod:`scenario_fuzz` draws tables from the scenario dataclasses themselves, valid and invalid,
and checks the contract: a clean one-line refusal naming a field, or a run with finite
results, honest flags and commands within the robot's limits. ``benchmarks/fuzz.py`` runs
100,000 cases and prints the counts per class.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

import scenario_fuzz as F
from clustersync.scenario import ScenarioError, scenario_from_dict


@pytest.mark.slow  # 2-3 s: 400 generated scenarios, each checked against the contract
@settings(max_examples=400, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p_bad=st.sampled_from([0.0, 0.02, 0.2]))
def test_generated_scenarios_keep_the_contract(seed, p_bad):
    data = F.Generator(seed, p_bad).scenario()
    verdict = F.check_case(data)
    assert not verdict.startswith("VIOLATION"), (verdict, data)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_generated_valid_scenarios_survive_a_toml_round_trip(seed):
    data = F.Generator(seed, 0.0).scenario()
    try:
        s = scenario_from_dict(data)
    except ScenarioError:
        return
    text = tomli_w.dumps(data)
    assert scenario_from_dict(tomllib.loads(text)) == s


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_the_generator_reaches_every_class():
    # 600 tables: every present field is drawn wrong with p = 0.05, so each new table of the
    # schema (issue 13 added [safety] and [[obstacles]]) leaves fewer all-valid ones
    counts = F.fuzz(600, seed=11, p_bad=0.05)
    assert counts["ran"] > 50
    assert sum(v for k, v in counts.items() if k.startswith("refused")) > 50
    assert not [k for k in counts if k.startswith("VIOLATION")], counts


def test_the_contract_checker_catches_a_lie(monkeypatch):
    """The checker itself can fail: a converged flag forced on an unconverged run."""
    import clustersync.metrics as M

    real = M.finalize_columns

    def lying(acc, dt):
        cols = real(acc, dt)
        names = M.metric_names()
        cols[names.index("converged")] = np.ones(len(acc), dtype=bool)
        cols[names.index("diverged")] = np.zeros(len(acc), dtype=bool)
        return cols

    monkeypatch.setattr(M, "finalize_columns", lying)  # results calls it at run time
    s = scenario_from_dict({"duration": 2.0})  # 2 s: far from converged
    assert F.check_run(s) == "converged flag disagrees with the final errors"


@pytest.mark.parametrize("bad", [F._deep(), float("nan"), 1e308, "wrong"])
def test_wrong_values_are_refused_cleanly(bad):
    verdict = F.check_case({"controller": {"k": bad}})
    assert verdict == "refused: controller", verdict
