"""Outputs of a simulation: the time-series table, the metrics table, figures, run
directories and the reproduction report.

Simulations are short (20 s) and run once per module; the report is the ``quick`` one, run
once per session (the ``reproduce_quick`` fixture of tests/conftest.py, shared with
tests/test_cli.py).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from clustersync.errors import RangeError
from clustersync.io import write_run
from clustersync.kinematics import CLUSTER_NAMES
from clustersync.plotting import (
    FIGURE_KINDS,
    figures,
    plot_gain_map,
    plot_overlay,
    save_figures,
)
from clustersync.render import animate
from clustersync.report import cases
from clustersync.scenario import load_scenario
from clustersync.sim import simulate
from clustersync.stability import certify_gains
from clustersync.trajectories import check_feasibility

from conftest import assert_png, assert_svg, sc


def short(name: str, **overrides) -> object:
    """A shipped scenario cut to 20 s (``a__b`` keyword = dotted path ``a.b``)."""
    return sc(name, **{"duration": 20, **overrides})


@pytest.fixture(scope="module")
def tri(s6_kicked):
    """S6 with its kick moved to t = 10 s: three robots, recorded."""
    return s6_kicked


@pytest.fixture(scope="module")
def pair():
    """The two-robot scenario, recorded."""
    return simulate(short("pair"))


@pytest.fixture(scope="module")
def batch():
    """Two runs that differ in name, seed and coupling (noisy sensing, so seeds matter)."""
    base = short("noisy-mocap")
    a = replace(base, name="run-a", seed=1)
    b = replace(base, name="run-b", seed=2,
                controller=replace(base.controller, mu_bar=0.0, beta_bar=0.0))
    return simulate([a, b])


# ---------------------------------------------------------------------------------------
# to_dataframe / metrics_table


def expected_columns(n: int) -> list[str]:
    """The documented wide layout, built independently of io.timeseries_frame."""
    r = range(1, n + 1)
    cols = ["t"]
    cols += [f"{v}_{i}" for i in r for v in ("x", "y", "q")]
    cols += [f"{v}_meas_{i}" for i in r for v in ("x", "y", "q")]
    for prefix in ("c", "c_d", "e_c"):
        cols += [f"{prefix}_{nm}" for nm in CLUSTER_NAMES[n]]
    for names in (("x_d", "y_d"), ("xdot_d", "ydot_d"), ("e_x", "e_y"),
                  ("delta_x", "delta_y"), ("wheel_right", "wheel_left")):
        cols += [f"{v}_{i}" for i in r for v in names]
    for field in ("q_d", "omega_d", "e_q", "v_raw", "omega_raw", "v", "omega", "saturated",
                  "ref_clamped"):
        cols += [f"{field}_{i}" for i in r]
    return cols


@pytest.mark.parametrize("which", ["tri", "pair"])
def test_to_dataframe_columns(which, request):
    res = request.getfixturevalue(which)
    df = res.to_dataframe()
    n = res.n_robots
    assert list(df.columns) == expected_columns(n)
    assert df.columns.is_unique
    assert len(df) == len(res.t) == 20 * 50 + 1
    assert df["saturated_1"].dtype == bool
    assert df["ref_clamped_1"].dtype == bool


def test_to_dataframe_values_equal_the_arrays(tri):
    df = tri.to_dataframe()
    D = tri.diagnostics
    names = CLUSTER_NAMES[3]
    np.testing.assert_array_equal(df["t"], tri.t)
    np.testing.assert_array_equal(df["x_1"], tri.poses[0, :, 0, 0])
    np.testing.assert_array_equal(df["y_2"], tri.poses[0, :, 1, 1])
    np.testing.assert_array_equal(df["q_3"], tri.poses[0, :, 2, 2])
    np.testing.assert_array_equal(df["x_meas_2"], tri.measured[0, :, 1, 0])
    np.testing.assert_array_equal(df["e_q_2"], D.e_q[0, :, 1])
    np.testing.assert_array_equal(df["c_beta_c"], D.c[0, :, names.index("beta_c")])
    np.testing.assert_array_equal(df["c_d_p"], D.c_d[0, :, names.index("p")])
    np.testing.assert_array_equal(df["e_c_theta_c"], D.e_c[0, :, names.index("theta_c")])
    np.testing.assert_array_equal(df["e_x_3"], D.e[0, :, 2, 0])
    np.testing.assert_array_equal(df["delta_y_1"], D.delta[0, :, 0, 1])
    np.testing.assert_array_equal(df["wheel_left_2"], D.wheels[0, :, 1, 1])
    np.testing.assert_array_equal(df["xdot_d_1"], D.rdot_d[0, :, 0, 0])
    np.testing.assert_array_equal(df["omega_3"], D.omega[0, :, 2])
    np.testing.assert_array_equal(df["saturated_2"], D.saturated[0, :, 1])
    # e_c = c_d - c on the unwrapped (non-angle) entries
    np.testing.assert_allclose(df["e_c_p"], df["c_d_p"] - df["c_p"], atol=1e-12)


def test_to_dataframe_picks_the_run(batch):
    df0, df1 = batch.to_dataframe(0), batch.to_dataframe(1)
    np.testing.assert_array_equal(df1["x_meas_1"], batch.measured[1, :, 0, 0])
    np.testing.assert_array_equal(df1["delta_x_2"], batch.diagnostics.delta[1, :, 1, 0])
    assert not np.array_equal(df0["x_meas_1"], df1["x_meas_1"])  # other seed, other noise


def test_to_dataframe_of_an_unrecorded_result(tmp_path):
    res = simulate(short("s1"), record=False)
    with pytest.raises(RangeError, match="record"):
        res.to_dataframe()


@pytest.mark.parametrize("call", ["to_dataframe", "write_run"])
def test_bad_run_index_is_a_range_error(call, batch, tmp_path):
    with pytest.raises(RangeError, match="run"):
        if call == "to_dataframe":
            batch.to_dataframe(5)
        else:
            write_run(batch, tmp_path / "x", run=5, figures=False)


def test_metrics_table_one_row_per_run(batch, tri):
    table = batch.metrics_table()
    assert len(table) == batch.n_runs == 2
    assert list(table.columns[:2]) == ["scenario", "seed"]
    assert list(table["scenario"]) == ["run-a", "run-b"]
    assert list(table["seed"]) == [1, 2]
    assert list(table.columns[2:]) == list(batch.metrics[0])
    for i in range(2):
        for k, v in batch.metrics[i].items():
            got = table[k].iloc[i]
            assert (math.isnan(got) and math.isnan(v)) or got == v, (i, k)
    assert len(tri.metrics_table()) == 1


# ---------------------------------------------------------------------------------------
# figures


@pytest.mark.slow  # ~5 s: every figure, twice
@pytest.mark.parametrize("which", ["tri", "pair"])
def test_every_figure_saves_as_png_and_svg(which, request, tmp_path):
    res = request.getfixturevalue(which)
    figs = figures(res)
    assert list(figs) == list(FIGURE_KINDS)
    assert all(isinstance(f, Figure) for f in figs.values())
    written = save_figures(figs, tmp_path / "figs", ("png", "svg"))
    assert set(written) == {f"{k}.{fmt}" for k in FIGURE_KINDS for fmt in ("png", "svg")}
    for name, path in written.items():
        assert path == tmp_path / "figs" / name
        (assert_png if name.endswith(".png") else assert_svg)(path)


def test_plot_method_and_pdf(tri, tmp_path):
    figs = tri.plot(kinds=["paths", "velocities"])
    assert list(figs) == ["paths", "velocities"]
    written = save_figures(figs, tmp_path, ("pdf",))
    for path in written.values():
        assert path.read_bytes()[:5] == b"%PDF-"


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_plot_overlay_saves(batch, tmp_path):
    fig = plot_overlay([("coupled", batch, 0), ("uncoupled", batch, 1)])
    assert len(fig.axes) == 4
    _, labels = fig.axes[0].get_legend_handles_labels()
    assert labels == ["coupled", "uncoupled"]
    written = save_figures({"overlay": fig}, tmp_path)
    assert_png(written["overlay.png"])
    assert_svg(written["overlay.svg"])


def test_plot_overlay_needs_runs():
    with pytest.raises(RangeError, match="runs"):
        plot_overlay([])


def test_plot_gain_map_saves(tmp_path):
    axis = np.linspace(-1.1, 1.1, 3)
    conv = np.array([[False, True, False], [True, True, False], [False, False, False]])
    fig = plot_gain_map(axis, axis.copy(), conv, beta_g=1.0, mu=1.0, L=2.0)
    ax = fig.axes[0]
    _, labels = ax.get_legend_handles_labels()
    assert "simulated: converged" in labels
    assert "simulated: not converged" in labels
    assert any("paper's interval" in lab for lab in labels)
    # one marker per grid point, split by outcome
    sizes = sorted(len(c.get_offsets()) for c in ax.collections
                   if len(c.get_offsets()) and c.get_offsets().shape[1] == 2
                   and type(c).__name__ == "PathCollection")
    assert sizes == [3, 6]
    written = save_figures({"gain_map": fig}, tmp_path)
    assert_png(written["gain_map.png"])
    assert_svg(written["gain_map.svg"])


def test_bad_kinds_is_a_range_error(tri):
    with pytest.raises(RangeError, match=r"^kinds: .*'nope'"):
        figures(tri, kinds=["paths", "nope"])
    with pytest.raises(RangeError, match="kinds"):
        tri.plot(kinds=["Paths"])


def test_bad_formats_is_a_range_error_and_writes_nothing(tri, tmp_path):
    figs = figures(tri, kinds=["paths"])
    out = tmp_path / "never"
    with pytest.raises(RangeError, match=r"^formats: .*'jpg'"):
        save_figures(figs, out, ("png", "jpg"))
    assert not out.exists()


def test_bad_run_of_figures_is_a_range_error(tri):
    with pytest.raises(RangeError, match=r"^run: "):
        figures(tri, run=1)


def test_figures_of_an_unrecorded_result_are_a_range_error(tmp_path):
    res = simulate(short("s1"), record=False)
    with pytest.raises(RangeError, match="record=True"):
        figures(res)
    with pytest.raises(RangeError, match="record"):
        plot_overlay([("a", res, 0)])
    with pytest.raises(RangeError, match="record"):
        animate(res, tmp_path / "anim")
    assert not list(tmp_path.iterdir())
    # but its scenario and metrics can still be written
    written = write_run(res, tmp_path / "metrics-only", figures=False, timeseries=False)
    assert set(written) == {"scenario", "metrics"}


# ---------------------------------------------------------------------------------------
# the feasibility summary of `clustersync gains`


def test_feasibility_summary_prints_the_limits_in_use():
    """It printed the defaults (v_min = 0.01, 0.8 v_max) whatever the scenario said."""
    s = load_scenario("s6")
    c, robot = s.controller, s.robot()
    assert (c.v_min, c.ref_speed_fraction) == (0.005, 0.9)  # the scenario's values
    rep = check_feasibility(s.trajectory_object(), 20.0, robot=robot, gains=c.gains(3), L=c.L,
                            v_min=c.v_min, speed_fraction=c.ref_speed_fraction)
    assert (rep.v_min, rep.speed_fraction) == (0.005, 0.9)
    assert rep.speed_limit == pytest.approx(0.9 * robot.v_max)
    text = rep.summary()
    assert f"(limits v_min = 0.005, 0.9 v_max = {0.9 * robot.v_max:.4f})" in text
    assert "0.01" not in text and "0.8 v_max" not in text


def test_feasibility_speed_fraction_is_checked_and_named():
    from clustersync.trajectories import circle

    fast = check_feasibility(circle(period=30.0), 10.0, speed_fraction=0.5)  # 0.168 m/s
    assert not fast.ok
    assert "0.5·v_max = 0.11 m/s" in fast.reasons[0]
    assert check_feasibility(circle(period=30.0), 10.0).ok  # under the default 0.8·v_max
    with pytest.raises(RangeError, match=r"^speed_fraction: "):
        check_feasibility(circle(), 10.0, speed_fraction=1.5)


# ---------------------------------------------------------------------------------------
# write_run


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_write_run_writes_the_chosen_run(batch, tmp_path):
    out = tmp_path / "run1"
    written = write_run(batch, out, run=1, formats=("png",))
    assert load_scenario(written["scenario"]) == batch.scenarios[1]
    doc = json.loads(written["metrics"].read_text(encoding="utf-8"))
    assert doc["scenario"] == "run-b"
    assert doc["seed"] == 2
    for k, v in batch.metrics[1].items():
        assert doc["metrics"][k] == (v if math.isfinite(v) else None), k
    df = pd.read_parquet(written["timeseries"])
    pd.testing.assert_frame_equal(df, batch.to_dataframe(1))
    assert set(written) == {"scenario", "metrics", "timeseries",
                            *(f"{k}.png" for k in FIGURE_KINDS)}
    assert not list(out.glob("*.svg"))
    for k in FIGURE_KINDS:
        assert_png(out / f"{k}.png")


def test_write_run_records_the_seed_used(tmp_path):
    base = short("noisy-mocap")
    res = simulate([replace(base, name="a"), replace(base, name="b")], seeds=[7, 8])
    written = write_run(res, tmp_path, run=1, figures=False, timeseries=False)
    doc = json.loads(written["metrics"].read_text(encoding="utf-8"))
    assert doc["seed"] == 8
    assert load_scenario(written["scenario"]).seed == 8


def test_write_run_round_trips_degree_headings(tmp_path):
    """far-start gives its headings in degrees; scenario.toml stores radians and loads back
    to the same scenario."""
    s = short("far-start")
    res = simulate(s, record=False)
    written = write_run(res, tmp_path, figures=False, timeseries=False)
    assert "heading_degrees = false" in written["scenario"].read_text(encoding="utf-8")
    assert load_scenario(written["scenario"]) == s


# ---------------------------------------------------------------------------------------
# the reproduction report


@pytest.fixture(scope="module")
def report(reproduce_quick):
    """The quick report (``clustersync reproduce --quick``, run once per session)."""
    assert reproduce_quick["rc"] == 0, reproduce_quick["stderr"]
    return reproduce_quick


CLAIM_SECTIONS = (
    "## The paper's claims, one by one",
    "### Tracking, synchronization, cluster and orientation errors converge",
    "### Robustness to perturbations: does synchronization help?",
    "### Straight lines (ω_d = 0): the limitation of Lemma 1",
    "### Appendix B: the gain conditions",
    "### Other cases",
    "## Formations of n robots",
    "## All runs",
)


def md_tables(md: str) -> list[tuple[list[str], list[list[str]]]]:
    """(header, rows) of each Markdown table."""
    out = []
    lines = md.splitlines()
    for i, line in enumerate(lines):
        if re.fullmatch(r"\|(---\|)+", line):
            header = [c.strip() for c in lines[i - 1].strip("|").split("|")]
            rows = []
            for row in lines[i + 1:]:
                if not row.startswith("|"):
                    break
                rows.append([c.strip() for c in row.strip("|").split("|")])
            out.append((header, rows))
    return out


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_returns_what_it_wrote(report):
    out = report["out"]
    assert report["paths"] == [out / "report.md", out / "report.html", out / "results.csv",
                               out / "docs" / "results.md"]
    for p in report["paths"]:
        assert p.is_file()


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_mentions_every_claim_section(report):
    md = report["md"]
    positions = [md.find(h + "\n") for h in CLAIM_SECTIONS]
    assert -1 not in positions, [h for h, p in zip(CLAIM_SECTIONS, positions, strict=True)
                                 if p < 0]
    assert positions == sorted(positions)
    assert "QUICK RUN" in md
    assert f"{len(cases(quick=True))} closed-loop runs of 40 s" in md


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_has_no_placeholder_numbers(report):
    md = report["md"]
    assert not re.search(r"\b(nan|inf)\b", md, re.I)
    assert "{" not in md and "}" not in md  # no unformatted template fields
    # "–" is the mark of an unsettled time: only in settling-time columns of a table
    for header, rows in md_tables(md):
        allowed = {j for j, h in enumerate(header)
                   if "settl" in h or (j > 0 and "settl" in header[j - 1] and h == "uncoupled")}
        for row in rows:
            assert len(row) == len(header)
            for j, cell in enumerate(row):
                if cell == "–":
                    assert j in allowed, (header[j], row)
    prose = "\n".join(line for line in md.splitlines() if not line.startswith("|"))
    assert not re.search(r"(?<![\w)])–(?![\w(])", prose), "a NaN printed as '–' in the text"


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_numbers_come_from_the_runs(report):
    md, csv = report["md"], report["csv"]
    # "All runs" table: one row per case, the csv's numbers
    header, rows = md_tables(md)[-1]
    assert len(rows) == len(csv) == len(cases(quick=True))
    j = header.index("tracking_final")
    for row, value in zip(rows, csv["tracking_final"], strict=True):
        assert row[j] == f"{value:.3g}"
    jc = header.index("converged")
    assert [r[jc] for r in rows] == ["yes" if c else "no" for c in csv["converged"]]
    # convergence claim: counts over S1-S4, modes A/B, sync/uncoupled
    sel = csv[csv["case"].isin(["s1", "s2", "s3", "s4"]) & csv["mode"].isin(["A", "B"])
              & (csv["coupling"] != "indefinite")]
    m = re.search(r"S1–S4, (\d+) of (\d+) runs", md)
    assert m, "convergence count missing"
    assert (int(m.group(1)), int(m.group(2))) == (int(sel["converged"].gt(0).sum()), len(sel))
    assert f"Worst final values: tracking {sel['tracking_final'].max():.3g} m" in md
    # Appendix B: the eigenvalue printed is the certificate's
    ctrl = replace(load_scenario("s1").controller, mu_bar=-0.6, beta_bar=-0.6)
    cert = certify_gains(ctrl.gains(3))
    assert f"S_G has eigenvalue {cert.S_G_eigenvalues[0]:.2f} < 0" in md
    assert "The certificate says FAIL" in md


def test_report_uncoupled_variant_drops_every_coupling():
    """The uncoupled baseline of a graph coupling keeps only S_G's diagonal (setting
    μ̄ = β̄ = 0 alone would leave the ring coupled)."""
    from clustersync.report import _variant

    hexa = load_scenario("hex6")
    coupled = _variant(hexa, "A", True, None).gains().sync_matrix(6)
    ring = np.eye(6) - 0.3 * (np.roll(np.eye(6), 1, axis=1) + np.roll(np.eye(6), -1, axis=1))
    np.testing.assert_allclose(coupled, ring)
    np.testing.assert_array_equal(_variant(hexa, "B", False, None).gains().sync_matrix(6),
                                  np.eye(6))
    # the paper pattern: μ̄ = β̄ = 0, as before
    g = _variant(load_scenario("s1"), "A", False, None).gains()
    assert (g.mu_bar, g.beta_bar) == (0.0, 0.0)
    np.testing.assert_array_equal(g.sync_matrix(3), np.eye(3))


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_formations_of_n_robots(report):
    from clustersync.report import FORMATIONS

    md, csv = report["md"], report["csv"]
    section = md[md.index("## Formations of n robots"):md.index("## All runs")]
    (_, perturbed), (h2, shipped) = md_tables(section)
    assert [r[0] for r in perturbed] == ["hex6+kick"] * 2 + ["hex6+blocked"] * 2
    assert [r[0] for r in shipped] == list(FORMATIONS)
    for row in shipped:
        sel = csv[(csv["scenario"] == row[0])]
        assert len(sel) == 1, row[0]
        assert row[h2.index("n")] == str(sel["robots"].iloc[0])
        assert row[h2.index("tracking_final")] == f"{sel['tracking_final'].iloc[0]:.3g}"
    assert csv.loc[csv["case"] == "ring10", "robots"].tolist() == [10]
    m = re.search(r"errors differ by at most (\S+) and the tracking errors by at most (\S+) m",
                  section)
    assert m and float(m.group(1)) < 1e-9 and float(m.group(2)) < 1e-9  # to round-off
    for fig in ("hex6_kick_A_paths", "ring10_A_paths", "ring10_A_tracking_errors",
                "overlay_hex6_kick", "overlay_hex6_blocked"):
        assert f"figures/{fig}.png" in section
        assert_png(report["out"] / "figures" / f"{fig}.png")


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_report_figures_exist_in_out_and_docs(report):
    out, md = report["out"], report["md"]
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert "figures/s1_A_paths.png" in refs
    for ref in refs:
        assert_png(out / ref)
        assert_png(out / "docs" / ref)
    assert (out / "docs" / "results.md").read_text(encoding="utf-8") == md
