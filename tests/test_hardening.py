"""Issue 9 regressions: every bad input refused cleanly, every reported number honest.

Each test here failed on the code before the fix it names: a traceback or exit 1 instead of
one ``error:`` line and exit 2, an out-of-range value accepted, a flag that lied.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import clustersync as cs
from clustersync import metrics as M
from clustersync.batch import check_memory, recorded_bytes_per_step
from clustersync.gains import Gains
from clustersync.report import heading_decay_rate
from clustersync.robots import BURGER, saturate
from clustersync.scenario import ScenarioError, load_scenario, scenario_from_dict, with_overrides
from clustersync.stability import certify_gains, straight_time

from conftest import SHORT_DEFAULT, assert_clean_error, cli

# ---------------------------------------------------------------------------------------
# uncaught exceptions → one error line, exit 2


@pytest.mark.parametrize("opening, closing", [("[", "]"), ("{a = ", "}")])
def test_deeply_nested_toml_is_a_scenario_error(tmp_path, opening, closing):
    path = tmp_path / "deep.toml"
    path.write_text(f"name = {opening * 500}1{closing * 500}\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="nested too deeply"):
        load_scenario(path)
    rc, out, err = cli("run", path, "--no-progress", "--out", tmp_path / "o")
    assert_clean_error(rc, err, "nested too deeply")
    assert out == ""


def test_deeply_nested_sweep_file_is_a_clean_error(tmp_path):
    path = tmp_path / "deep-sweep.toml"
    path.write_text("name = 'x'\nbase = 's1'\n[grid]\n'controller.k' = " + "[" * 500
                    + "1" + "]" * 500 + "\n", encoding="utf-8")
    rc, _, err = cli("sweep", path, "--out", tmp_path / "o")
    assert_clean_error(rc, err, "nested too deeply")


def test_huge_sync_gain_is_bad_input_not_a_failed_certificate():
    rc, out, err = cli("gains", "--set", "controller.beta_g=1e308")
    assert_clean_error(rc, err, "controller.beta_g", "[-100, 100]")
    assert out == ""  # refused before the certificate
    with pytest.raises(cs.RangeError, match="beta_g"):
        Gains(beta_g=1e300)


@pytest.mark.parametrize("field", ["controller.rate_hz", "sensing.capture_rate_hz"])
def test_vanishing_rates_are_refused(field):
    rc, _, err = cli("run", "--set", f"{field}=1e-308", "--no-progress")
    assert_clean_error(rc, err, field)


def test_tiny_rate_with_motor_lag_is_refused_before_allocating():
    rc, _, err = cli("run", "--set", "controller.rate_hz=1e-9", "--set",
                     "actuation.motor_lag=2", "--no-progress")
    assert_clean_error(rc, err, "controller.rate_hz", "[1, 1000]")


def test_a_recording_larger_than_memory_is_refused_before_it_runs(tmp_path):
    s = scenario_from_dict({"duration": 100_000.0})
    per_run = (100_000 * 50 + 1) * recorded_bytes_per_step(3)
    assert recorded_bytes_per_step(3) == 782  # what the issue measured per step
    with pytest.raises(cs.RangeError, match=r"^duration: recording 1 run\(s\) of 5,000,001"):
        check_memory([s], record=True, available=per_run)
    assert check_memory([s], record=False, available=1) == 0  # metrics only: no recording
    assert check_memory([s], record=True, available=10 * per_run) == per_run
    out = tmp_path / "never"
    rc, stdout, err = cli("run", "--set", "duration=100000", "--out", out, "--no-progress")
    assert_clean_error(rc, err, "duration", "GiB", "outputs.timeseries = false")
    assert not out.exists() and stdout == ""


def test_out_naming_a_file_is_refused_before_simulating(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    for argv in (["run", *SHORT_DEFAULT], ["compare", "s1", "--set", "controller.mu_bar=0,-0.3"],
                 ["gains", "--map"], ["reproduce", "--quick"]):
        rc, out, err = cli(*argv, "--no-progress", "--out", f)
        assert_clean_error(rc, err, "--out", "not a directory")
        assert out == "", argv  # nothing ran, nothing printed
    long = tmp_path / ("x" * 300)
    rc, out, err = cli("run", *SHORT_DEFAULT, "--out", long)
    assert_clean_error(rc, err, "--out", "File name too long")
    assert out == ""


# ---------------------------------------------------------------------------------------
# accepted input that gave meaningless numbers


@pytest.mark.parametrize("override, field", [
    ({"controller.beta_g": 1e300}, "controller.beta_g"),
    ({"disturbances.0.dy": 1e300}, "disturbances.0.dy"),
    ({"trajectory.variables.x_c.terms": [[1e300, 60.0, 0.0]]},
     "trajectory.variables.x_c.terms.0.0"),
    ({"controller.rate_hz": 0.001, "duration": 10.0}, "controller.rate_hz"),
    ({"controller.rate_hz": 1.0, "duration": 5.0}, "duration"),
    ({"controller.k": 2000.0}, "controller.k"),
    ({"robots.initial_offset": [[0, 0, 0], [1e6, 0, 0], [0, 0, 0]]},
     "robots.initial_offset.1.0"),
])
def test_physically_meaningless_values_are_refused(override, field):
    with pytest.raises(ScenarioError) as info:
        with_overrides(load_scenario("paper"), override)
    assert info.value.field == field, str(info.value)


def test_fewer_than_ten_control_steps_is_refused_with_the_numbers():
    with pytest.raises(ScenarioError, match=r"at least 10 control periods \(10 s at "
                                            r"controller.rate_hz = 1 Hz\), got 5 s"):
        scenario_from_dict({"duration": 5.0, "controller": {"rate_hz": 1.0}})
    assert scenario_from_dict({"duration": 10.0, "controller": {"rate_hz": 1.0}})


def _accumulate(signal_rows, dt=0.1):
    acc = M.empty_accumulators(1)[0]
    for k, row in enumerate(signal_rows):
        M.update(acc, k * dt, dt, np.array(row, dtype=np.float64), False, 1.0, 0.0)
    return M.finalize(acc, dt, dt * len(signal_rows))


def test_non_finite_signals_give_no_settling_time_and_are_never_converged():
    rows = [[0.1] * 6] * 5 + [[math.nan] * 6] + [[0.0] * 6] * 5
    m = _accumulate(rows)
    assert m["diverged"] == 1.0 and m["converged"] == 0.0
    for g in M.GROUPS:
        assert math.isnan(m[f"{g}_settling_time"]), g


def test_divergence_means_growth_not_a_large_start():
    far = _accumulate([[7.0 - 0.07 * k] * 6 for k in range(100)])  # 7 m out, closing in
    assert far["diverged"] == 0.0
    grow = _accumulate([[0.2 + 0.02 * k] * 6 for k in range(100)])  # 0.2 m → 2.2 m
    assert grow["diverged"] == 1.0 and grow["converged"] == 0.0


def test_far_start_that_converges_is_not_reported_diverged():
    s = with_overrides(load_scenario("s1"), {
        "robots.initial_offset": [[5.0, 5.0, 0.0], [5.0, 5.2, 0.0], [5.3, 5.0, 0.0]]})
    m = cs.simulate(s, record=False).metrics[0]
    assert m["centroid_max"] > 6.0  # about 7 m out: the old fixed 5 m limit said DIVERGED
    assert m["diverged"] == 0.0 and m["converged"] == 1.0


def test_clip_saturation_flags_only_commands_it_changes():
    g = np.random.default_rng(9)
    v = g.uniform(-0.1, 0.1, 10_000)
    w = g.uniform(-1.0, 1.0, 10_000)  # all within the Burger's limits
    wheels = np.abs((np.abs(v) + 0.5 * BURGER.wheel_separation * np.abs(w))
                    / BURGER.wheel_radius)
    inside = wheels < BURGER.wheel_speed_max
    out, flag = saturate(np.stack([v, w], axis=-1), BURGER, "clip")
    assert not flag[inside].any()
    np.testing.assert_array_equal(out[inside, 0], v[inside])  # unchanged to the bit
    np.testing.assert_array_equal(out[inside, 1], w[inside])
    out, flag = saturate([[0.5, 0.0]], BURGER, "clip")
    assert flag.all() and out[0, 0] == BURGER.v_max


def test_s1_under_clip_is_not_saturated_for_the_whole_run():
    r = cs.simulate(with_overrides(load_scenario("s1"), {"controller.saturation": "clip"}))
    m = r.metrics[0]
    assert m["saturation_time"] < 1.0, m["saturation_time"]  # 147.6 s of 150 s before
    assert math.isfinite(heading_decay_rate(r, 0))


def test_peak_wheel_speed_commanded_and_applied_are_both_reported():
    s = with_overrides(load_scenario("paper"), {"controller.saturation": "none",
                                                "controller.k": 5.0, "duration": 20.0,
                                                "disturbances.0.time": 10.0})
    m = cs.simulate(s, record=False).metrics[0]
    wmax = BURGER.wheel_speed_max
    assert m["peak_wheel_speed_commanded"] > 1.5 * wmax
    assert m["peak_wheel_speed_applied"] == pytest.approx(wmax, rel=1e-12)
    limited = cs.simulate(with_overrides(s, {"controller.saturation": "curvature"}),
                          record=False).metrics[0]
    assert limited["peak_wheel_speed_commanded"] <= wmax * (1 + 1e-12)
    assert limited["peak_wheel_speed_applied"] <= wmax * (1 + 1e-12)


def test_variants_made_by_with_overrides_have_distinct_names():
    s = load_scenario("s3")
    names = [with_overrides(s, {"controller.mu_bar": x, "controller.beta_bar": x}).name
             for x in (0.0, -0.3)]
    assert names == ["s3+mu_bar=0+beta_bar=0", "s3+mu_bar=-0.3+beta_bar=-0.3"]
    assert with_overrides(s, {"name": "mine", "controller.k": 2.0}).name == "mine"
    long = with_overrides(s, {f"controller.{f}": 0.123456789
                              for f in ("mu", "mu_bar", "beta_g", "beta_bar", "k", "k_q", "K")}
                          | {"trajectory.variables.x_c.terms": [[0.5, 60.0, 0.0]] * 9})
    assert len(long.name) <= 120


# ---------------------------------------------------------------------------------------
# the certificate is sound for the loop that runs


def test_g8_refuses_k_1000_at_50_hz_and_warns_above_one():
    bad = certify_gains(Gains(k=1000.0), dt=0.02, omega_peak=0.1)
    assert bad.verdict is False and bad.condition("G8").satisfied is False
    assert "G8" in bad.required
    ok = certify_gains(Gains(), dt=0.02, omega_peak=0.1)
    assert ok.verdict and ok.condition("G8").satisfied
    # T·k·λ_max/n = 0.02·k·1.3/3 = 1.3 for k = 150: passes, with a warning
    warn = certify_gains(Gains(k=150.0), dt=0.02, omega_peak=0.1)
    assert warn.condition("G8").satisfied and any("G8 warning" in r for r in warn.reasons)
    assert certify_gains(Gains(k=1000.0)).condition("G8").satisfied is None  # no dt


def test_g8_matches_the_sampled_loop():
    """k = 1000 at 50 Hz passes G1–G6 yet stays saturated: the loop G8 refuses."""
    s = with_overrides(load_scenario("s1"), {"controller.k": 1000.0, "duration": 30.0})
    m = cs.simulate(s, record=False).metrics[0]
    assert m["converged"] == 0.0 and m["saturation_time"] > 25.0


def test_g7_warns_in_mode_a_and_fails_in_mode_b_on_the_straight_line():
    s5 = load_scenario("s5")
    gap = straight_time(s5.trajectory_object(), s5.duration)
    assert gap == pytest.approx(s5.duration)
    assert straight_time(load_scenario("s1").trajectory_object(), 150.0) == 0.0
    a = certify_gains(Gains(), omega_peak=0.0, dt=0.02, mode="A", straight=gap)
    assert a.verdict and a.condition("G7").satisfied is False
    assert any("warning" in r and "G7" in r for r in a.reasons)
    b = certify_gains(Gains(), omega_peak=0.0, dt=0.02, mode="B", straight=gap)
    assert b.verdict is False
    rc_a, out_a, _ = cli("gains", "s5")
    rc_b, out_b, _ = cli("gains", "s5", "--set", "controller.mode=B")
    assert (rc_a, rc_b) == (0, 1)
    assert "✗ G7" in out_a and "verdict: FAIL" in out_b


def test_the_q3_fallback_is_named_a_choice_beyond_the_paper():
    cert = certify_gains(Gains(mu_bar=-0.2, beta_bar=-0.3))
    assert any(r.startswith("choice beyond the paper") for r in cert.reasons)
    assert not any("choice beyond" in r for r in certify_gains(Gains()).reasons)


# ---------------------------------------------------------------------------------------
# exit codes and newcomer details


def test_an_internal_error_is_one_line_with_its_own_exit_code(monkeypatch):
    import clustersync.scenario as scenario

    def broken():
        raise ValueError("boom")

    monkeypatch.setattr(scenario, "list_scenarios", broken)
    rc, _, err = cli("scenarios")
    assert rc == 3 and err.count("\n") == 1 and "internal error" in err and "boom" in err


def test_compare_help_names_the_folder_it_writes():
    rc, out, _ = cli("compare", "--help")
    assert rc == 0 and "clustersync-out/compare-<name>" in "".join(out.split())


def test_scenarios_listing_fits_100_columns():
    rc, out, _ = cli("scenarios")
    assert rc == 0
    assert max(map(len, out.splitlines())) <= 100
    for name, _ in cs.list_scenarios():
        assert any(line.startswith(name + " ") for line in out.splitlines())


def test_output_folder_is_ignored_by_git():
    ignore = (Path(__file__).parents[1] / ".gitignore").read_text().split()
    assert "clustersync-out/" in ignore
