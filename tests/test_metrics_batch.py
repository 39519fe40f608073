"""metrics.finalize_batch: every run's metrics at once, equal to the one-run definition."""

from __future__ import annotations

import math

import numpy as np
import pytest

import clustersync.metrics as M


def _one_run(acc, dt):
    """The metrics of one accumulator row, written out per field (the definition)."""
    out = {}
    nonfinite = bool(acc[M.I_NONFINITE] > 0)
    converged, diverged = not nonfinite, nonfinite
    span = acc[M.I_STEPS] * dt
    for g, name in enumerate(M.GROUPS):
        iae, ise, mx, final, last, initial = acc[g * 6: g * 6 + 6]
        above = not abs(final) < M.THRESHOLDS[g]
        out |= {f"{name}_iae": iae, f"{name}_ise": ise,
                f"{name}_rms": float(np.sqrt(ise / span)) if span > 0 else 0.0,
                f"{name}_max": mx, f"{name}_final": final,
                f"{name}_settling_time": (math.nan if above or nonfinite else
                                          0.0 if last < 0 else last + dt)}
        converged &= not above
        if name in ("tracking", "centroid") and final - initial > M.DIVERGENCE_GROWTH \
                and final > 2.0 * initial:
            diverged = True
    steps = max(acc[M.I_STEPS], 1.0)
    out |= {"saturation_time": acc[M.I_SAT], "peak_wheel_speed_commanded": acc[M.I_WHEEL],
            "peak_wheel_speed_applied": acc[M.I_WHEEL_APPLIED],
            "lyapunov_final": acc[M.I_VFINAL], "lyapunov_max": acc[M.I_VMAX],
            "lyapunov_rise_fraction": acc[M.I_VRISE] / max(steps - 1.0, 1.0),
            "min_pair_distance": acc[M.I_MIN_PAIR], "min_clearance": acc[M.I_MIN_CLEAR],
            "collisions": acc[M.I_COLLISIONS], "clearance_violations": acc[M.I_CLEAR_VIOL],
            "filter_active_time": acc[M.I_FILTER_TIME],
            "infeasible_steps": acc[M.I_INFEASIBLE], "stalls": acc[M.I_STALLS],
            "diverged": diverged, "converged": converged and not diverged}
    return out


def _accumulators(rng, B):
    """Random rows with every branch of the definition: settled and not, never above the
    threshold (last < 0), grown errors, NaN and inf values, zero steps."""
    acc = rng.uniform(0.0, 0.04, (B, M.SIZE))
    for g in range(len(M.GROUPS)):
        acc[:, g * 6 + 4] = np.where(rng.random(B) < 0.3, -1.0, rng.uniform(0, 30, B))
        grow = rng.random(B) < 0.2
        acc[grow, g * 6 + 3] = rng.uniform(1.5, 3.0, grow.sum())
        acc[grow, g * 6 + 5] = rng.uniform(0.0, 0.4, grow.sum())
    acc[:, M.I_STEPS] = rng.integers(0, 6000, B)
    acc[:, M.I_NONFINITE] = rng.random(B) < 0.1
    special = rng.random((B, M.SIZE)) < 0.02
    acc[special] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.0], special.sum())
    acc[:3, M.I_STEPS] = (0.0, 1.0, 2.0)
    return acc


@np.errstate(invalid="ignore")
def test_batch_equals_the_one_run_definition():
    rng = np.random.default_rng(7)
    acc = _accumulators(rng, 4000)
    got = M.finalize_batch(acc, 0.02)
    assert len(got) == len(acc)
    for row, m in zip(acc, got, strict=True):
        ref = _one_run(row, 0.02)
        assert list(m.keys()) == list(ref)
        for k, v in ref.items():
            g = m[k]
            assert type(g) is (bool if k in M.FLAGS else float), k
            assert (g == v) or (math.isnan(g) and math.isnan(v)), (k, g, v)


def test_both_verdicts_and_every_settling_branch_occur():
    """The random rows reach what the comparison above is meant to cover."""
    got = M.finalize_batch(_accumulators(np.random.default_rng(7), 4000), 0.02)
    assert {m.converged for m in got} == {True, False}
    assert {m.diverged for m in got} == {True, False}
    st = np.array([m.tracking_settling_time for m in got])
    assert np.isnan(st).any() and (st == 0.0).any() and (st > 0).any()


def test_finalize_is_row_zero_of_the_batch():
    acc = _accumulators(np.random.default_rng(3), 5)
    for row in acc:
        assert M.finalize(row, 0.05, 10.0).as_dict().__repr__() == \
            M.finalize_batch(row[None], 0.05)[0].as_dict().__repr__()


@pytest.mark.parametrize("shape", [(3,), (2, 5), (1, M.SIZE + 1)])
def test_wrong_shapes_are_refused(shape):
    with pytest.raises(ValueError, match=r"acc: expected shape \(B, \d+\)"):
        M.finalize_batch(np.zeros(shape), 0.02)


def test_equal_runs_give_equal_metric_dicts():
    """NaN metrics are the one math.nan object: the dicts of two equal runs compare equal
    (a NaN made afresh per run would make them differ, as NaN != NaN)."""
    acc = np.zeros((2, M.SIZE))
    acc[:, 3] = 1.0  # tracking error above its threshold at the end: settling time NaN
    a, b = M.finalize_batch(acc, 0.02)
    assert math.isnan(a.tracking_settling_time)
    assert a.as_dict() == b.as_dict()


def test_batch_metrics_are_complete_frozen_metrics():
    """The fast constructor gives the same object as Metrics(...): every field, frozen,
    replaceable, with its repr."""
    import dataclasses

    acc = _accumulators(np.random.default_rng(4), 3)
    for m in M.finalize_batch(acc, 0.02):
        ref = M.Metrics(*m.values())
        assert repr(m) == repr(ref) and m.as_dict().keys() == ref.as_dict().keys()
        with pytest.raises(dataclasses.FrozenInstanceError):
            m.tracking_iae = 1.0
        assert dataclasses.replace(m, converged=True).converged is True


def _same_metrics(a, b) -> bool:
    return all(type(a[k]) is type(b[k]) and (a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]))
               for k in M.metric_names()) and list(a) == list(b)


@np.errstate(invalid="ignore")
def test_the_table_holds_the_batch_metrics_run_by_run():
    """MetricsTable (simulate's result.metrics) builds each run's Metrics from its columns
    when read: by index (negative too), by slice and by iteration it gives finalize_batch's
    runs, field types included; its columns are those values, frozen."""
    acc = _accumulators(np.random.default_rng(11), 500)
    ref = M.finalize_batch(acc, 0.02)
    table = M.MetricsTable.from_accumulators(acc, 0.02)
    assert len(table) == 500 and repr(table) == "MetricsTable(500 runs × 51 metrics)"
    for i in (0, 7, 499, -1, -500):
        assert _same_metrics(table[i], ref[i]), i
        assert table[i] is table[i]  # built once
    part = table[10:20:3]
    assert isinstance(part, M.MetricsTable) and len(part) == len(ref[10:20:3])
    assert all(_same_metrics(a, b) for a, b in zip(part, ref[10:20:3], strict=True))
    assert all(_same_metrics(a, b) for a, b in zip(table, ref, strict=True))
    assert table == ref and ref == tuple(table) and table == list(ref)
    assert M.MetricsTable.of(table) is table and M.MetricsTable.of(ref) == table
    assert all(np.array_equal(a, b, equal_nan=a.dtype != bool) for a, b in
               zip(M.MetricsTable.of(ref).columns.values(), table.columns.values(),
                   strict=True))
    assert table != ref[:-1] and table != ref[1:] + ref[:1]
    cols = table.columns
    assert list(cols) == M.metric_names()
    for k, c in cols.items():
        assert c.shape == (500,) and c.dtype == (bool if k in M.FLAGS else float), k
        assert np.array_equal(c, [m[k] for m in ref], equal_nan=c.dtype != bool), k
        with pytest.raises(ValueError, match="read-only"):
            c[0] = 0


def test_the_table_refuses_what_a_tuple_refuses():
    table = M.MetricsTable.from_accumulators(np.zeros((3, M.SIZE)), 0.02)
    for i in (3, -4):
        with pytest.raises(IndexError):
            table[i]
    with pytest.raises(TypeError, match="integers or slices, not str"):
        table["tracking_iae"]
    with pytest.raises(TypeError, match="unhashable"):
        hash(table)
    with pytest.raises(ValueError, match="expected 51"):
        M.MetricsTable([np.zeros(3)] * 5)
    with pytest.raises(ValueError, match=r"tracking_ise must be one value per run"):
        M.MetricsTable([np.zeros(3), np.zeros(4), *[np.zeros(3)] * 49])


def test_a_batch_result_holds_its_metrics_as_a_table():
    """simulate() of a batch: result.metrics is a MetricsTable equal to the one-run results
    (a batch's runs do not depend on each other), and metrics_table() is its columns."""
    import clustersync as cs

    s = cs.with_overrides(cs.load_scenario("s1"), {"duration": 3.0})
    runs = [s, cs.with_overrides(s, {"controller.k": 2.0}), s]
    batch = cs.simulate(runs, record=False, progress=False)
    assert isinstance(batch.metrics, M.MetricsTable)
    alone = [cs.simulate(r, record=False, progress=False).metrics[0] for r in runs]
    assert batch.metrics == alone
    df = batch.metrics_table()
    assert list(df.columns) == ["scenario", "seed", *M.metric_names()]
    for k, c in batch.metrics.columns.items():
        assert np.array_equal(df[k].to_numpy(), c, equal_nan=c.dtype != bool), k
    df.loc[0, "tracking_iae"] = -1.0  # the frame is the user's: a copy of the columns
    assert batch.metrics[0].tracking_iae != -1.0
    assert batch.run(1).metrics == [alone[1]]
