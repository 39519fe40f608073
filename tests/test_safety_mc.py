"""The safety Monte-Carlo's generator and table (``benchmarks/safety_mc.py``) on a small
sample: the cases are the ones drawn for their (seed, index), they start inside the filter's
safe set, the main population's moving posts keep a robot's passage from every other
obstacle and wall, the stress population holds only squeezing fields, the table has every
column and is reproducible, and the filter keeps every physical run free of collisions and
violations, while the same cases without it collide. The full 10,000-case runs are the
benchmark's, not a test's."""

from __future__ import annotations

import dataclasses as dc
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync.report import keep_generated_blocks
from clustersync.scenario import CircleObstacle, WallObstacle, dump_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import safety_mc as mc
import safety_rate as sr

RUNS, SEED, DURATION = 40, 3, 30.0
ON_OFF = (("on", True, True), ("off", False, True))


@pytest.fixture(scope="module")
def sample():
    cases = mc.generate(RUNS, SEED, DURATION)
    results = mc.simulate(cases, variants=ON_OFF)
    return cases, results, mc.summarize(cases, results)


def test_a_case_is_its_seed_and_index(sample):
    cases, _, _ = sample
    again = mc.draw_case(SEED, 17, DURATION)
    assert dump_scenario(again.scenario) == dump_scenario(cases[17].scenario)
    assert dump_scenario(mc.draw_case(SEED + 1, 17, DURATION).scenario) != \
        dump_scenario(cases[17].scenario)
    assert [c.n for c in cases] == [3, 6] * (RUNS // 2)
    assert {c.family for c in cases} == {"triangle S1", "triangle line", "polygon S1",
                                         "wedge S1"}


def test_fields_and_starts_follow_the_stated_rules(sample):
    cases, _, _ = sample
    for c in cases:
        s = c.scenario
        circles = [o for o in s.obstacles if isinstance(o, CircleObstacle)]
        walls = [o for o in s.obstacles if isinstance(o, WallObstacle)]
        assert 3 <= len(circles) <= 12 and len(walls) <= 2
        assert all(0.05 <= o.radius <= 0.25 for o in circles)
        for o in circles:
            if o.velocity is not None:
                assert 0.02 <= math.hypot(*o.velocity) <= 0.1 + 1e-12
            if o.path is not None:
                p = np.array(o.path)
                speed = np.hypot(*np.diff(p[:, 1:], axis=0).T) / np.diff(p[:, 0])
                assert np.all(speed <= 0.1 + 1e-12)
        assert s.safety.enabled and s.duration == DURATION
        assert mc.start_margin(s) >= mc.START_BUFFER
        assert mc.goal_margin(s) >= mc.GOAL_BUFFER


@pytest.mark.slow  # ~1 s: out of the edit-test loop
def test_the_table_has_every_column_and_is_reproducible(sample):
    cases, results, summary = sample
    rows = summary["rows"]
    assert [(r["n"], r["filter"]) for r in rows] == [(3, "on"), (3, "off"), (6, "on"),
                                                     (6, "off")]
    assert all(tuple(r) == mc.COLUMNS for r in rows)
    assert all(r["runs"] == RUNS // 2 for r in rows)
    lines = mc.table_lines(rows)
    assert all(line.count("|") == len(mc.COLUMNS) + 1 for line in lines)
    again = mc.summarize(mc.generate(RUNS, SEED, DURATION),
                         mc.simulate(mc.generate(RUNS, SEED, DURATION), variants=ON_OFF),
                         explain=False)
    assert again["rows"] == rows and again["classes"] == summary["classes"]
    on = results["on"]
    assert rows[0]["min distance (m)"] == min(m.min_pair_distance for m, c in
                                             zip(on, cases, strict=True) if c.n == 3)
    assert rows[0]["completed"] == np.mean([mc.completed(m) for m, c in
                                            zip(on, cases, strict=True) if c.n == 3])


def test_the_filter_keeps_every_field_it_can_free_of_collisions(sample):
    cases, results, summary = sample
    sp = cases[0].scenario.safety
    for c, m in zip(cases, results["on"], strict=True):
        if mc.field_class(c.scenario) != "moving, squeezing":
            assert m.collisions == 0 and m.clearance_violations == 0, c.index
            assert m.infeasible_steps == 0, c.index
            assert m.min_pair_distance >= 2 * 0.105 + sp.margin - 1e-3
            assert m.min_clearance >= sp.margin - 1e-3
        elif mc.failed(m):  # the stated cause: an infeasible QP, then the stop
            assert m.infeasible_steps > 0, c.index
    for f in summary["failures"]:  # the anatomy the report states, run by run
        a = f["anatomy"]
        assert a["t_infeasible"] <= a["t_overlap"] and a["stopped"]
        assert not a["reference_feasible"] and a["reference_feasible_before"]
    assert summary["safety_cost"] and not summary["coupling_on"]
    off = results["off"]
    assert sum(m.collisions > 0 for m in off) >= RUNS // 4  # without it they do collide
    assert all(m.filter_active_time == 0 for m in off)


def test_squeeze_gap_and_field_class():
    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 20.0})
    far = (CircleObstacle(center=(5.0, 5.0), radius=0.2),)
    assert mc.squeeze_gap(dc.replace(s, obstacles=far)) == math.inf
    assert mc.field_class(dc.replace(s, obstacles=far)) == "static"
    # a post driven at 0.1 m/s straight through a static one: rims overlap by 0.3 m
    through = (*far, CircleObstacle(center=(5.0, 3.0), radius=0.1, velocity=(0.0, 0.1)))
    gap = mc.squeeze_gap(dc.replace(s, obstacles=through))
    assert gap == pytest.approx(-0.3, abs=1e-9)
    # moving parallel to a wall 1 m away: gap 1 − r, wider than a robot needs (0.41 m)
    wall = (WallObstacle(point=(0.0, 6.0), normal=(0.0, -1.0)),
            CircleObstacle(center=(4.0, 5.0), radius=0.1, velocity=(0.1, 0.0)))
    clear = dc.replace(s, obstacles=wall)
    assert mc.squeeze_gap(clear) == pytest.approx(0.9)
    assert mc.field_class(clear) == "moving, clear"
    assert mc.field_class(dc.replace(s, obstacles=through)) == "moving, squeezing"


def test_completed_is_the_stated_definition(sample):
    m = sample[1]["off"][0]
    done = dc.replace(m, diverged=False, centroid_final=0.049, orientation_final=0.049,
                      shape_final=0.049)
    assert mc.completed(done)
    assert not mc.completed(dc.replace(done, centroid_final=0.051))
    assert not mc.completed(dc.replace(done, shape_final=0.051))
    assert not mc.completed(dc.replace(done, orientation_final=0.051))
    assert not mc.completed(dc.replace(done, diverged=True))
    assert mc.completed(dc.replace(done, shape_final=0.19), tol=4.0)


def test_the_block_is_replaced_in_place_and_survives_reproduce(tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text("# report\n\nnumbers\n", encoding="utf-8")
    mc.write_section(doc, "## Safety\nfirst\n")
    mc.write_section(doc, "## Safety\nsecond\n")
    text = doc.read_text(encoding="utf-8")
    assert text.count(mc.BEGIN) == 1 and "second" in text and "first" not in text
    assert text.startswith("# report\n\nnumbers\n")
    kept = keep_generated_blocks("# new report\n", text)
    assert f"{mc.BEGIN}\n## Safety\nsecond\n{mc.END}" in kept


def test_the_rate_benchmark_field_makes_the_filter_work():
    for n in (3, 6, 10):
        s = sr.scenario(n, 20.0, "on")
        assert len(s.obstacles) == sr.POSTS
        assert sr.scenario(n, 20.0, "plain").obstacles == ()
        assert not sr.scenario(n, 20.0, "off").safety.enabled
    m = cs.simulate(sr.scenario(3, 20.0, "on"), record=False, progress=False).metrics[0]
    assert m.filter_active_time > 2.0 and m.collisions == 0 and m.infeasible_steps == 0


def test_the_physical_population_keeps_the_passage(sample):
    cases, _, summary = sample
    passage = 2 * cases[0].scenario.safety.obstacle_offset(cases[0].scenario.robot_radius)
    assert passage == pytest.approx(0.41)
    assert all(mc.field_class(c.scenario) != "moving, squeezing" for c in cases)
    assert any(mc.field_class(c.scenario) == "moving, clear" for c in cases)
    assert summary["redrawn"] == sum(c.redrawn for c in cases) > 0
    for c in cases:  # every moving post, against every other obstacle, time-resolved
        assert mc.squeeze_gap(c.scenario, step=0.05) >= passage


def test_passage_gap_and_the_redraw_rule():
    times = np.arange(0.0, 10.0 + 1e-9, 0.1)
    post = ("circle", {"center": (0.0, 0.0), "radius": 0.1})
    mover = ("circle", {"center": (-2.0, 0.6), "radius": 0.1, "velocity": (0.4, 0.0)})
    wall = ("wall", {"point": (0.0, 1.0), "normal": (0.0, -1.0)})
    assert mc.passage_gap(mover, post, times) == pytest.approx(0.4)  # passes 0.6 m above
    assert mc.passage_gap(wall, mover, times) == pytest.approx(0.3)  # 0.4 m below the wall
    assert mc.passage_gap(wall, wall, times) == math.inf
    # the rule holds only where something moves: two static posts may touch
    assert mc.keeps_passage(post, [("circle", {"center": (0.2, 0.0), "radius": 0.1})],
                            times, 0.41)
    assert not mc.keeps_passage(mover, [post], times, 0.41)
    assert mc.keeps_passage(mover, [post], times, 0.38)
    path = ("circle", {"path": ((2.0, 5.0, 0.0), (4.0, 1.0, 0.0)), "radius": 0.1})
    np.testing.assert_allclose(mc.track(path, np.array([0.0, 3.0, 9.0])),
                               [[5.0, 0.0], [3.0, 0.0], [1.0, 0.0]])


def test_the_stress_population_squeezes_and_runs_both_infeasible_modes():
    cases = mc.generate(6, SEED, DURATION, population="stress")
    assert all(mc.field_class(c.scenario) == "moving, squeezing" for c in cases)
    assert all(c.redrawn == 0 and c.population == "stress" for c in cases)
    # the unconstrained generator's draws: case 80 is the old Monte-Carlo's squeeze
    old80 = mc.draw_case(0, 80, population="stress")
    assert mc.squeeze_gap(old80.scenario) == pytest.approx(-0.339, abs=1e-3)
    res = mc.simulate(cases, variants=mc.STRESS_VARIANTS)
    summary = mc.summarize(cases, res, explain=False, variants=mc.STRESS_VARIANTS)
    assert [r["filter"] for r in summary["rows"]] == ["on (stop)", "on (relax)", "off"] * 2
    assert res["on, relax"][0].infeasible_steps >= 0
    with pytest.raises(ValueError, match="population"):
        mc.draw_case(0, 0, population="lab")
