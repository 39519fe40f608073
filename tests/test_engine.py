"""The compiled engine equals a per-step Python loop over the same step function."""

from __future__ import annotations

import sys

import numba
import numpy as np
import pytest

from clustersync import engine as E
from clustersync import load_scenario, simulate, with_overrides
from clustersync._jit import fetch_add
from clustersync.sim import simulate_stepwise

NOISY = {"duration": 12.0, "sensing.position_noise": 0.003, "sensing.heading_noise": 0.01,
         "sensing.latency": 0.03, "sensing.capture_rate_hz": 120.0, "sensing.dropout": 0.05,
         "actuation.motor_lag": 0.05, "actuation.command_delay": 0.04}
KICK = [{"type": "kick", "robot": 2, "time": 4.0, "dx": 0.1, "dy": -0.05, "dtheta": 0.2},
        {"type": "block", "robot": 3, "start": 6.0, "end": 7.0},
        {"type": "slip", "robot": 1, "start": 8.0, "end": 9.0, "wheel": "left", "factor": 0.5},
        {"type": "velocity", "robot": 2, "start": 9.5, "end": 10.0, "vx": 0.05}]


@pytest.mark.parametrize("name", ["s1", "s2", "s3", "s4", "s5", "s6"])
def test_engine_equals_stepwise_loop_every_mode_with_noise_and_disturbances(name):
    base = with_overrides(load_scenario(name), {**NOISY, "disturbances": KICK})
    runs = [with_overrides(base, {"controller.mode": m}) for m in ("A", "B", "C", "classic")]
    seeds = [11, 12, 13, 14]
    fast = simulate(runs, seeds)
    ref = simulate_stepwise(runs, seeds)
    np.testing.assert_allclose(fast.poses, ref.poses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.measured, ref.measured, rtol=0, atol=1e-12)
    for a, b in zip(fast.diagnostics, ref.diagnostics, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    for ma, mb in zip(fast.metrics, ref.metrics, strict=True):
        assert ma.keys() == mb.keys()
        for k in ma:
            assert ma[k] == pytest.approx(mb[k], rel=1e-12, abs=1e-12, nan_ok=True), k
    # the noise and the disturbances were really on
    assert np.abs(fast.measured - fast.poses)[..., :2].max() > 1e-3


def test_results_do_not_depend_on_the_build_or_the_thread_count():
    base = with_overrides(load_scenario("s3"), {**NOISY, "disturbances": KICK})
    runs = [with_overrides(base, {"controller.mode": m}) for m in ("A", "B", "C", "classic")]
    seeds = [5, 6, 7, 8]
    serial = simulate(runs, seeds, parallel=False)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = simulate(runs, seeds, parallel=True)
    finally:
        numba.set_num_threads(threads)
    every = simulate(runs, seeds, parallel=True)
    for other in (one, every):
        assert np.array_equal(serial.poses, other.poses)
        assert np.array_equal(serial.measured, other.measured)
        for a, b in zip(serial.diagnostics, other.diagnostics, strict=True):
            assert np.array_equal(a, b)
        assert [repr(dict(m)) for m in serial.metrics] == [repr(dict(m)) for m in other.metrics]


@numba.njit(parallel=True, cache=True)
def _claim_every_index(n, counter, owner):
    for _ in numba.prange(n):  # as advance_parallel claims its runs
        i = fetch_add(counter, 1, 1)
        while i < n:
            owner[i] += 1
            i = fetch_add(counter, 1, 1)


@pytest.mark.parametrize("B", [1, 2, 3, 17, 64, 100, 517])
def test_the_parallel_engine_steps_every_run_once_whatever_the_batch_size(B):
    # advance_parallel's threads claim blocks from both ends (engine._claimed_runs): every
    # run, and only once, whatever the block count's parity; noise with a seed per run makes
    # every run different, so a run stepped twice, skipped or swapped shows
    from clustersync import batch as cb

    s = with_overrides(load_scenario("s1"), {"duration": 0.4, "sensing.position_noise": 0.01})
    low = cb.compile_batch([s] * B, seeds=list(range(B)))
    out = []
    for advance in (E.advance_serial, E.advance_parallel):
        st, D = cb.new_state(low, B)
        rec = np.zeros((1, 1, low.n, 3))
        advance(0, low.n_steps, low.n_steps, low.dt, low.n_sub, low.coeffs, low.params,
                low.plant, low.sensing, low.dists, low.delay, low.keys, st, D, False, rec, rec,
                cb.safety_inputs(low, False), cb.filter_shape(low))
        out.append((st.poses.copy(), st.acc.copy()))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert B == 1 or len(np.unique(out[0][0][:, 0, 0])) == B  # the runs differ


def test_fetch_add_hands_out_each_index_once_across_threads():
    n = 400_000
    counter, owner = np.zeros(3, np.int64), np.zeros(n, np.int64)
    _claim_every_index(n, counter, owner)
    assert np.all(owner == 1)  # no index claimed twice or never
    # no claim lost: n that got an index, and one per iteration that found none left
    assert counter[1] == 2 * n and counter[0] == counter[2] == 0  # and only counter[1]
    with pytest.raises(numba.core.errors.TypingError):
        numba.njit(lambda c: fetch_add(c, 0, 1))(np.zeros(1))  # a float counter is refused


@numba.njit
def _through_borrowed_views(t, f):
    a, (b, c) = E._borrowed(t)
    for i in range(a.shape[0]):
        a[i] *= f
    b[0, 1] = c.sum()
    row = b[1]  # a view of a borrowed view
    row[0] = -1.0
    return a.sum()


def test_borrowed_views_read_and_write_the_callers_arrays_and_keep_no_reference():
    a, b, c = np.arange(3.0), np.zeros((2, 2)), np.ones(4)
    counts = [sys.getrefcount(x) for x in (a, b, c)]
    for _ in range(3):
        assert _through_borrowed_views((a, (b, c)), 2.0) == pytest.approx(a.sum())
    np.testing.assert_array_equal(a, [0.0, 8.0, 16.0])  # scaled three times in place
    np.testing.assert_array_equal(b, [[0.0, 4.0], [-1.0, 0.0]])
    assert [sys.getrefcount(x) for x in (a, b, c)] == counts  # nothing leaked or freed


@pytest.mark.parametrize("length, size", [(1, 1), (2, 2), (3, 4), (5, 8), (8, 8), (9, 16),
                                          (1000, 1024)])
def test_ring_size_is_the_smallest_power_of_two_that_holds_the_entries(length, size):
    from clustersync.batch import ring_size

    assert ring_size(length) == size


@pytest.mark.parametrize("overrides", [{}, {"sensing.latency": 0.13},
                                       {"actuation.command_delay": 0.1},
                                       {"sensing.capture_rate_hz": 30.0,
                                        "sensing.latency": 0.05}])
def test_every_lowering_sizes_the_rings_as_powers_of_two(overrides):
    """The kernels index the history and the command ring with a mask (k & (R - 1)), so the
    lowering must size both as powers of two (a sweep's chunk lowering equals it field by
    field: tests/test_lowering.py)."""
    from clustersync import batch as cb

    s = with_overrides(load_scenario("s1"), {"duration": 2.0, **overrides})
    b = cb.compile_batch([s])
    st, _ = cb.new_state(b, 1)
    for size in (b.history_len, b.ring_len, st.history.shape[1], st.cmd_ring.shape[1]):
        assert size & (size - 1) == 0, size
    delay_steps = round(s.actuation.command_delay * s.controller.rate_hz)
    assert b.ring_len >= delay_steps + 1


@pytest.mark.parametrize("overrides, needed", [
    ({}, False), ({"sensing.latency": 0.02}, True), ({"sensing.capture_rate_hz": 100.0}, True),
    ({"sensing.capture_rate_hz": 25.0}, True), ({"sensing.position_noise": 0.01}, False)])
def test_the_plant_records_its_substeps_only_when_capture_can_read_them(overrides, needed):
    """history_needed: a latency or a capture period other than the control period reads
    past poses; noise alone does not. (Without the rule's True cases, the noisy-mocap golden
    runs, with latency and a 120 Hz capture, move: tests/test_golden_n3.py.)"""
    from clustersync import batch as cb

    s = with_overrides(load_scenario("s1"), {"duration": 2.0, **overrides})
    b = cb.compile_batch([s])
    assert bool(E.history_needed(b.sensing[0], b.dt)) is needed


@pytest.mark.parametrize("overrides", [{}, {"sensing.position_noise": 0.01},
                                       {"sensing.dropout": 0.5}, {"sensing.latency": 0.02}])
def test_capture_takes_the_samples_due_and_only_those(overrides):
    """capture at step k: a sample every capture period up to k·dt − latency, each once.
    Exact sensing (the engine's shortcut: the current pose, copied) and the general path
    agree on this: in step, the measured poses become the current ones only when exact; a
    capture already past step k changes nothing, whatever the sensing."""
    from clustersync import batch as cb

    s = with_overrides(load_scenario("s1"), {"duration": 2.0, **overrides})
    b = cb.compile_batch([s])
    st, _ = cb.new_state(b, 1)
    k = 7
    rng = np.random.default_rng(3)
    st.poses[0] += rng.normal(0.0, 0.05, st.poses[0].shape)  # moved since the start
    before = st.measured.copy()
    st.next_capture[0] = k + 1  # step k's sample already taken
    E.capture(st, 0, k, b.dt, b.dt / b.n_sub[0], b.n_sub[0], b.sensing[0], b.keys[0])
    assert np.array_equal(st.measured, before) and st.next_capture[0] == k + 1
    st.next_capture[0] = k
    E.capture(st, 0, k, b.dt, b.dt / b.n_sub[0], b.n_sub[0], b.sensing[0], b.keys[0])
    exact = not overrides
    assert np.array_equal(st.measured, st.poses) is exact
    assert st.next_capture[0] == (k if "sensing.latency" in overrides else k + 1)
