"""The ``clustersync`` command line: every command, its files, its exit codes and its errors.

Commands are run in-process through :func:`clustersync.cli.main` (fast), except two calls of
the installed console script at the end, which prove the entry point works. Runs are kept
short (20 s of simulated time, 40 s for ``reproduce --quick``); a command whose output
several tests read runs once per module (``reproduce --quick`` once per session: the
``reproduce_quick`` fixture of tests/conftest.py, shared with tests/test_outputs.py).
"""

from __future__ import annotations

import argparse
import math
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

import clustersync
from clustersync.cli import build_parser
from clustersync.metrics import GROUPS
from clustersync.plotting import FIGURE_KINDS
from clustersync.scenario import (
    Scenario,
    ScenarioError,
    default_scenario,
    load_scenario,
    with_overrides,
)

from conftest import (
    SHIPPED,
    SHORT_DEFAULT,
    assert_clean_error,
    assert_png,
    assert_svg,
    cli,
    strict_json,
)

DATA = Path(__file__).parent / "data"
BROKEN = sorted((DATA / "broken").glob("*.toml"))


def table_rows(stdout: str, first_words) -> dict[str, list[str]]:
    """Rows of a printed text table keyed by their first cell (rows starting with
    one of ``first_words``)."""
    rows = {}
    for line in stdout.splitlines():
        cells = line.split()
        if cells and cells[0] in first_words:
            rows[cells[0]] = cells
    return rows


# ---------------------------------------------------------------------------------------
# --help


def _subcommands() -> tuple[str, ...]:
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return tuple(action.choices)


COMMANDS = _subcommands()


def test_the_documented_commands_exist():
    assert {"run", "compare", "gains", "reproduce", "scenarios"} <= set(COMMANDS)


def test_help_top_level_lists_every_command():
    rc, out, err = cli("--help")
    assert rc == 0
    assert out.startswith("usage: clustersync")
    for c in COMMANDS:
        assert c in out
    assert err == ""


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_each_command(command):
    rc, out, err = cli(command, "--help")
    assert rc == 0, err
    assert out.startswith(f"usage: clustersync {command}")
    assert "-h, --help" in out


def test_version():
    rc, out, _ = cli("--version")
    assert rc == 0
    assert out.strip() == f"clustersync {clustersync.__version__}"


def test_no_command_is_a_usage_error():
    rc, _, err = cli()
    assert rc == 2
    assert "Traceback" not in err
    assert "COMMAND" in err


# ---------------------------------------------------------------------------------------
# run: the embedded default scenario


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "default"
    rc, stdout, stderr = cli("run", *SHORT_DEFAULT, "--out", out)
    return {"rc": rc, "out": out, "stdout": stdout, "stderr": stderr}


def test_run_default_exits_0_and_prints_the_metrics_table(default_run):
    assert default_run["rc"] == 0, default_run["stderr"]
    assert default_run["stderr"] == ""
    out = default_run["stdout"]
    assert out.splitlines()[0].startswith("scenario paper: The paper experiment")
    assert "gain certificate: PASS" in out
    assert re.search(r"^error\s+unit\s+IAE\s+RMS\s+max\s+final\s+settling \(s\)$", out, re.M)
    rows = table_rows(out, GROUPS)
    assert set(rows) == set(GROUPS)
    assert "Lyapunov V(52) final" in out
    assert "converged" in out
    # "wrote N files" counts what is in the directory
    n = int(re.search(r"wrote (\d+) files to ", out).group(1))
    assert n == len(list(default_run["out"].iterdir()))


def test_run_default_scenario_toml_loads_back_equal(default_run):
    path = default_run["out"] / "scenario.toml"
    expected = with_overrides(default_scenario(),  # run --set keeps the scenario's name
                              {"duration": 20, "disturbances.0.time": 10, "name": "paper"})
    assert load_scenario(path) == expected
    assert path.read_text(encoding="utf-8").startswith("# clustersync scenario 'paper'")


def test_run_default_metrics_json(default_run):
    doc = strict_json(default_run["out"] / "metrics.json")
    assert {"clustersync_version", "seed", "git_commit", "metrics"} <= set(doc)
    assert doc["clustersync_version"] == clustersync.__version__
    assert doc["seed"] == 0
    assert doc["scenario"] == "paper"
    assert doc["duration"] == pytest.approx(20.0)
    assert doc["dt"] == pytest.approx(0.02)
    commit = doc["git_commit"]
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}", commit)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(clustersync.__file__).parent,
                          capture_output=True, text=True, check=False)
    if head.returncode == 0:
        assert commit == head.stdout.strip()
    mets = doc["metrics"]
    for g in GROUPS:
        for stat in ("iae", "ise", "rms", "max", "final", "settling_time"):
            assert f"{g}_{stat}" in mets
    for k, v in mets.items():
        assert v is None or (isinstance(v, (int, float)) and math.isfinite(v)), (k, v)
    # null settling time in JSON <=> "–" in the printed table
    rows = table_rows(default_run["stdout"], GROUPS)
    for g in GROUPS:
        assert (mets[f"{g}_settling_time"] is None) == (rows[g][-1] == "–"), g


def test_run_default_timeseries_parquet(default_run):
    df = pd.read_parquet(default_run["out"] / "timeseries.parquet")
    for col in ("t", "x_1", "y_2", "q_3", "x_meas_1", "e_c_theta_c", "c_d_beta_c", "e_x_1",
                "e_q_2", "delta_y_3", "v_1", "omega_2", "wheel_left_3", "saturated_1"):
        assert col in df.columns, col
    assert len(df) == 20 * 50 + 1
    np.testing.assert_allclose(df["t"], np.arange(1001) * 0.02, atol=1e-12)
    # the file and metrics.json describe the same run
    mets = strict_json(default_run["out"] / "metrics.json")["metrics"]
    track = np.sqrt(sum(df[f"e_x_{i}"] ** 2 + df[f"e_y_{i}"] ** 2 for i in (1, 2, 3)))
    assert track.iloc[-1] == pytest.approx(mets["tracking_final"], rel=1e-9)
    assert track.max() == pytest.approx(mets["tracking_max"], rel=1e-9)
    centroid = np.hypot(df["e_c_x_c"], df["e_c_y_c"])
    assert centroid.iloc[-1] == pytest.approx(mets["centroid_final"], rel=1e-9, abs=1e-15)
    # the kick moved to t = 10 s shows up as a jump of robot 2 only, landing at t = 10 s
    steps = {i: np.hypot(np.diff(df[f"x_{i}"]), np.diff(df[f"y_{i}"])) for i in (1, 2, 3)}
    k = int(np.argmax(steps[2]))
    assert df["t"][k + 1] == pytest.approx(10.0)
    assert steps[2][k] == pytest.approx(math.hypot(0.15, 0.10), abs=0.005)
    assert max(steps[1].max(), steps[3].max()) < 0.01


def test_run_default_figures_png_and_svg(default_run):
    for kind in FIGURE_KINDS:
        assert_png(default_run["out"] / f"{kind}.png")
        assert_svg(default_run["out"] / f"{kind}.svg")


def test_run_default_shortened_without_moving_the_kick_is_rejected(tmp_path):
    """The paper's kick is at t = 60 s: `--set duration=20` alone is refused, naming it."""
    rc, out, err = cli("run", "--set", "duration=20", "--out", tmp_path / "x")
    line = assert_clean_error(rc, err, "disturbances.0.time", "20")
    assert "60" in line
    assert out == ""
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------------------------------
# run: shipped names, files, options


def test_run_shipped_name_with_seed_and_no_figures(tmp_path):
    out = tmp_path / "s3"
    rc, stdout, err = cli("run", "s3", "--seed", "5", "--set", "duration=20", "--no-figures",
                          "--out", out)
    assert rc == 0, err
    assert stdout.startswith("scenario s3: S3: figure-eight")
    assert strict_json(out / "metrics.json")["seed"] == 5
    s = load_scenario(out / "scenario.toml")
    same = with_overrides(load_scenario("s3"), {"duration": 20, "name": "s3"})
    assert s == replace(same, seed=5)
    assert s.trajectory.preset == "S3"
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "scenario.toml",
                                                     "timeseries.parquet"]
    assert "wrote 3 files" in stdout


def test_run_seed_changes_the_noise_and_only_the_noise(tmp_path):
    def measured(seed, tag):
        out = tmp_path / tag
        rc, _, err = cli("run", "noisy-mocap", "--seed", seed, "--set", "duration=20",
                         "--no-figures", "--out", out)
        assert rc == 0, err
        return pd.read_parquet(out / "timeseries.parquet")

    a, b, c = measured(5, "a"), measured(5, "b"), measured(6, "c")
    pd.testing.assert_frame_equal(a, b)  # same seed: bit for bit
    assert not np.array_equal(a["x_meas_1"], c["x_meas_1"])
    np.testing.assert_array_equal(a["x_d_1"][:1], c["x_d_1"][:1])  # same references at t = 0


def test_run_scenario_file(tmp_path):
    path = DATA / "short.toml"
    out = tmp_path / "short"
    rc, stdout, err = cli("run", path, "--no-figures", "--out", out)
    assert rc == 0, err
    assert stdout.startswith("scenario short-s2: S2 for 20 s")
    assert load_scenario(out / "scenario.toml") == load_scenario(path)
    assert strict_json(out / "metrics.json")["seed"] == 3
    assert len(pd.read_parquet(out / "timeseries.parquet")) == 1001


def test_run_default_output_directory_is_named_after_the_scenario(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, stdout, err = cli("run", DATA / "short.toml", "--no-figures")
    assert rc == 0, err
    assert (tmp_path / "clustersync-out" / "short-s2" / "metrics.json").is_file()
    assert "clustersync-out/short-s2/" in stdout


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_run_writes_the_scenario_formats(tmp_path):
    path = tmp_path / "svg.toml"
    path.write_text('name = "svg-only"\nduration = 20.0\n[outputs]\nformats = ["svg"]\n'
                    "timeseries = false\n", encoding="utf-8")
    out = tmp_path / "out"
    rc, _, err = cli("run", path, "--out", out)
    assert rc == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["metrics.json", "scenario.toml",
                            *(f"{k}.svg" for k in FIGURE_KINDS)])


def test_run_respects_outputs_figures_false(tmp_path):
    path = tmp_path / "nofig.toml"
    path.write_text('name = "nofig"\nduration = 20.0\n[outputs]\nfigures = false\n',
                    encoding="utf-8")
    out = tmp_path / "out"
    rc, _, err = cli("run", path, "--out", out)
    assert rc == 0, err
    assert not list(out.glob("*.png"))
    assert not list(out.glob("*.svg"))


@pytest.mark.slow  # encodes an mp4: ~0.5 s
def test_run_video_is_a_playable_mp4(tmp_path):
    import imageio_ffmpeg

    out = tmp_path / "video"
    rc, stdout, err = cli("run", "s1", "--set", "duration=20", "--no-figures", "--video",
                          "--out", out)
    assert rc == 0, err
    assert "wrote 4 files" in stdout
    video = out / "animation.mp4"
    data = video.read_bytes()
    assert len(data) > 1000
    assert data[4:8] == b"ftyp"
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(video),
                            "-f", "null", "-"], capture_output=True, text=True, timeout=60,
                           check=False)
    assert probe.returncode == 0, probe.stderr
    assert probe.stderr.strip() == ""
    assert not list(out.glob("*.png"))


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_video_falls_back_to_a_gif_without_ffmpeg(tmp_path, no_ffmpeg):
    """`[outputs] video = true` in the file writes the animation without --video; with no
    ffmpeg it is an animated GIF."""
    path = tmp_path / "video.toml"
    path.write_text('name = "gif"\nduration = 20.0\n[outputs]\nfigures = false\nvideo = true\n',
                    encoding="utf-8")
    out = tmp_path / "out"
    rc, _, err = cli("run", path, "--no-figures", "--out", out)
    assert rc == 0, err
    assert not (out / "animation.mp4").exists()
    gif = out / "animation.gif"
    assert gif.read_bytes()[:6] == b"GIF89a"
    with Image.open(gif) as im:
        assert im.n_frames > 1
        assert im.n_frames == len(range(0, 1001, 25))  # 20 s at 10x speed-up and 20 fps


def test_run_out_is_a_file_is_a_clean_error(tmp_path):
    target = tmp_path / "a-file"
    target.write_text("not a directory", encoding="utf-8")
    try:
        rc, _, err = cli("run", DATA / "short.toml", "--no-figures", "--out", target)
    except OSError as exc:  # what happens today: the exception escapes main()
        pytest.fail(f"main() raised {exc!r}")
    assert_clean_error(rc, err, str(target))


# ---------------------------------------------------------------------------------------
# compare


@pytest.fixture(scope="module")
def compare_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "cmp"
    rc, stdout, stderr = cli("compare", "s1", "--set", "controller.mu_bar=0,-0.3",
                             "--set", "duration=20", "--out", out)
    return {"rc": rc, "out": out, "stdout": stdout, "stderr": stderr}


LABELS = ("mu_bar=0, duration=20", "mu_bar=-0.3, duration=20")


def test_compare_prints_a_side_by_side_table(compare_run):
    assert compare_run["rc"] == 0, compare_run["stderr"]
    lines = compare_run["stdout"].splitlines()
    header = lines[0]
    assert header.split()[0] == "metric"
    assert header.index(LABELS[0]) < header.index(LABELS[1])
    rows = table_rows(compare_run["stdout"], ("tracking_iae", "sync_iae", "converged"))
    for cells in rows.values():
        assert len(cells) == 3  # metric + one column per variant
    assert "wrote 3 files" in compare_run["stdout"]


def test_compare_writes_overlay_and_metrics_csv(compare_run):
    out = compare_run["out"]
    assert_png(out / "overlay.png")
    assert_svg(out / "overlay.svg")
    table = pd.read_csv(out / "metrics.csv")
    assert len(table) == 2
    assert list(table["variant"]) == list(LABELS)
    # each variant is named for its overrides, so rows stay apart (issue 9: both were "s1")
    assert list(table["scenario"]) == ["s1+mu_bar=0+duration=20", "s1+mu_bar=-0.3+duration=20"]
    numeric = table.drop(columns=["scenario", "variant"])
    for col in numeric:
        vals = numeric[col].to_numpy(dtype=float)
        if col.endswith("_settling_time"):  # empty = never settled within 20 s
            vals = vals[~np.isnan(vals)]
        if col == "min_clearance":  # no obstacles: honestly infinite
            assert (vals == np.inf).all(), col
            continue
        assert np.isfinite(vals).all(), col
    # the variants really differ in the coupling, and the table printed the csv's numbers
    assert table["sync_iae"][0] != table["sync_iae"][1]
    rows = table_rows(compare_run["stdout"], ("tracking_iae",))
    assert [float(x) for x in rows["tracking_iae"][1:]] == pytest.approx(
        table["tracking_iae"].to_list(), rel=1e-3)


def test_compare_needs_set():
    rc, _, err = cli("compare", "s1")
    assert rc == 2
    assert "--set" in err
    assert "Traceback" not in err


def test_compare_of_different_durations_is_a_clean_error(tmp_path):
    rc, _, err = cli("compare", "s1", "--set", "duration=20,30", "--out", tmp_path / "c")
    assert_clean_error(rc, err, "duration")


# ---------------------------------------------------------------------------------------
# gains


def test_gains_default_passes_and_prints_every_condition():
    rc, out, err = cli("gains")
    assert rc == 0, err
    for g in ("G1", "G2", "G3", "G4", "G5", "G6"):
        assert re.search(rf"^\s+✓ {g}\s", out, re.M), g
    assert re.search(r"^\s+verdict: PASS", out, re.M)
    assert "FEASIBLE" in out


def test_gains_indefinite_sync_matrix_fails_with_exit_1():
    rc, out, err = cli("gains", "--set", "controller.beta_bar=-0.6",
                       "--set", "controller.mu_bar=-0.6")
    assert rc == 1
    assert err == ""
    assert re.search(r"^\s+✗ G2\s", out, re.M)
    assert re.search(r"^\s+✓ G5\s", out, re.M)  # inside the paper's interval ...
    assert re.search(r"^\s+verdict: FAIL", out, re.M)
    assert re.search(r"the paper's interval .* admits these gains but S_G is not positive "
                     r"definite", out)  # ... but not positive definite


def _sg_positive_definite(mu_bar, beta_bar, mu=1.0, beta=1.0):
    S = np.array([[mu, mu_bar, mu_bar], [mu_bar, beta, beta_bar], [mu_bar, beta_bar, beta]])
    return bool(np.linalg.eigvalsh(S).min() > 0)


@pytest.mark.slow  # a full gain map and its figures: ~0.7 s
def test_gains_map_writes_png_svg_csv(tmp_path):
    out = tmp_path / "map"
    rc, stdout, err = cli("gains", "s1", "--map", "--grid", "3", "--duration", "20",
                          "--out", out)
    assert rc == 0, err
    assert_png(out / "gain_map.png")
    assert_svg(out / "gain_map.svg")
    table = pd.read_csv(out / "gain_map.csv")
    assert len(table) == 9
    assert sorted(set(table["mu_bar"])) == pytest.approx([-1.1, 0.0, 1.1])
    assert sorted(set(table["beta_bar"])) == pytest.approx([-1.1, 0.0, 1.1])
    for row in table.itertuples():
        assert row.S_G_positive_definite == _sg_positive_definite(row.mu_bar, row.beta_bar)
    assert re.search(r"gain map \(9 runs of 20 s\)", stdout)
    assert f"wrote {out / 'gain_map.png'}" in stdout


def test_gains_map_of_the_default_scenario_with_a_short_duration(tmp_path):
    out = tmp_path / "map"
    rc, _, err = cli("gains", "--map", "--grid", "3", "--duration", "20", "--out", out)
    assert rc == 0, err
    assert (out / "gain_map.csv").is_file()


def test_gains_map_bad_grid_names_the_option(tmp_path):
    rc, _, err = cli("gains", "s1", "--map", "--grid", "1", "--out", tmp_path / "m")
    assert_clean_error(rc, err, "--grid")


def test_gains_map_bad_grid_is_a_clean_error(tmp_path):
    rc, _, err = cli("gains", "s1", "--map", "--grid", "1", "--out", tmp_path / "m")
    assert_clean_error(rc, err, "1")


# ---------------------------------------------------------------------------------------
# reproduce


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_reproduce_quick_writes_the_report(reproduce_quick):
    assert reproduce_quick["rc"] == 0, reproduce_quick["stderr"]
    out = reproduce_quick["out"]
    files = [out / "report.md", out / "report.html", out / "results.csv",
             out / "docs" / "results.md"]
    for f in files:
        assert f.is_file(), f
        assert f"wrote {f}" in reproduce_quick["stdout"]
    md = (out / "report.md").read_text(encoding="utf-8")
    assert (out / "docs" / "results.md").read_text(encoding="utf-8") == md
    assert md.startswith("# clustersync: reproducing")
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    n_tables = len(re.findall(r"^\|(---\|)+$", md, re.M))
    assert n_tables == 4  # robustness (n = 3, n = 6), shipped n-robot scenarios, all runs
    assert html.count("<table>") == n_tables
    results = pd.read_csv(out / "results.csv")
    assert len(results) > 30
    assert {"scenario", "case", "mode", "coupling", "seed", "tracking_final",
            "converged"} <= set(results.columns)


@pytest.mark.slow  # the session's reproduce --quick (~60 s)
def test_reproduce_figures_referenced_by_the_markdown_exist(reproduce_quick):
    out = reproduce_quick["out"]
    md = (out / "report.md").read_text(encoding="utf-8")
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(refs) >= 5
    for ref in refs:
        assert_png(out / ref)
        assert_png(out / "docs" / ref)
    html = (out / "report.html").read_text(encoding="utf-8")
    assert sorted(re.findall(r'<img src="([^"]+)"', html)) == sorted(refs)


# ---------------------------------------------------------------------------------------
# scenarios


def test_scenarios_lists_every_shipped_name():
    rc, out, err = cli("scenarios")
    assert rc == 0, err
    lines = out.splitlines()[2:]
    first = [line.split()[0] for line in lines if line.strip() and not line.startswith(" ")]
    assert first == SHIPPED
    assert {"paper", "s1", "s2", "s3", "s4", "s5", "s6"} <= set(first)
    flat = " ".join(" ".join(line.split()[1:] if not line.startswith(" ") else line.split())
                    for line in lines)
    for name in SHIPPED:  # descriptions wrapped to fit 100 columns, words in order
        assert " ".join(load_scenario(name).description.split()) in flat


# ---------------------------------------------------------------------------------------
# bad input: broken scenario files, bad overrides, unknown names


def _expectation(path: Path) -> str:
    """The ``# expect: ...`` first line of a broken file (the field or phrase to name)."""
    first = path.read_bytes().splitlines()[0].decode("ascii")
    assert first.startswith("# expect: "), path
    return first.removeprefix("# expect: ").strip()


def test_broken_corpus_is_complete():
    names = {p.stem for p in BROKEN}
    assert {"unknown_key", "wrong_type", "negative_gain", "p_zero", "nan_gain", "missing_robot",
            "bad_disturbance_robot", "syntax_error", "bad_mode"} <= names


@pytest.mark.parametrize("path", BROKEN, ids=[p.stem for p in BROKEN])
def test_broken_scenario_file_is_a_one_line_error(path, tmp_path):
    expect = _expectation(path)
    rc, out, err = cli("run", path, "--out", tmp_path / "never")
    line = assert_clean_error(rc, err, expect, f"(in {path})")
    assert out == ""  # nothing printed, nothing simulated
    assert not (tmp_path / "never").exists()
    is_field = re.fullmatch(r"[A-Za-z_][\w.]*", expect) is not None
    if is_field:
        assert line.startswith(f"error: {expect}: ")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert exc.value.field == (expect if is_field else "")
    assert exc.value.source == str(path)


@pytest.mark.parametrize("command", ["gains", "compare"])
def test_broken_file_in_other_commands(command, tmp_path):
    path = DATA / "broken" / "negative_gain.toml"
    extra = ["--set", "controller.mu_bar=0"] if command == "compare" else []
    rc, _, err = cli(command, path, *extra, "--out", tmp_path / "x")
    assert_clean_error(rc, err, "controller.k:")


def test_empty_scenario_file_is_the_schema_defaults(tmp_path):
    """Every key is optional: an empty file is Scenario() (the paper set-up without the kick;
    it is still named "paper")."""
    path = DATA / "empty.toml"
    s = load_scenario(path)
    assert s == Scenario()
    assert s.disturbances == ()
    assert s.name == "paper"
    assert s != default_scenario()
    out = tmp_path / "empty"
    rc, stdout, err = cli("run", path, "--set", "duration=20", "--no-figures", "--out", out)
    assert rc == 0, err
    assert stdout.startswith("scenario paper\n")  # no description, no dangling colon
    assert load_scenario(out / "scenario.toml") == Scenario(duration=20.0)


BAD_SETS = [
    (["run", "--set", "controller.kk=1"], "controller.kk", "did you mean 'k'"),
    (["run", "--set", "controller.k=-1"], "controller.k", "(0, 1000]"),
    (["run", "--set", "sensing.dropout=1.5"], "sensing.dropout", "[0, 1)"),
    (["run", "--set", "robots.count=51"], "robots.count", "[2, 50]"),
    (["run", "--set", "controller.mu=nan"], "controller.mu", "finite"),
    (["run", "--set", "controller.mode=Z"], "controller.mode", "'classic'"),
    (["run", "--set", "duration.x=1"], "duration.x", "not a table"),
    (["run", "--set", "disturbances.3.time=1"], "disturbances.3.time", "length 1"),
    (["run", "--set", "controller.K=[0.3,0.3]"], "controller.K", "6 values"),
    (["run", "--set", "controller.k=[1"], "controller.k", "cannot parse"),
    (["run", "--set", "nonsense"], "nonsense", "PATH=VALUE"),
    (["run", "--set", "controller.mu_bar=0,-0.3"], "controller.mu_bar", "compare"),
    (["run", "--seed", "-1"], "seed", "[0, 2**63)"),
    (["gains", "--set", "controller.beta_bar=x1"], "controller.beta_bar", "number"),
    (["gains", "s1", "--set", "trajectory.variables.p.offset=0"], "trajectory.variables.p",
     "> 0"),
    (["compare", "s1", "--set", "controller.k=1,-1", "--set", "duration=20"], "controller.k",
     "(0, 1000]"),
]


@pytest.mark.parametrize(("args", "field", "detail"), BAD_SETS,
                         ids=[" ".join(a[2:]) if a[0] != "compare" else "compare"
                              for a, _, _ in BAD_SETS])
def test_bad_override_is_a_one_line_error(args, field, detail, tmp_path):
    rc, out, err = cli(*args, "--out", tmp_path / "never")
    line = assert_clean_error(rc, err, field, detail)
    assert out == ""
    assert not (tmp_path / "never").exists()
    assert line.startswith(f"error: {field}") or line.startswith(f"error: --set {field}") \
        or line.startswith(f"error: override '{field}")


@pytest.mark.parametrize("name", ["nosuch", "s7", "paperr"])
def test_unknown_scenario_name_lists_the_shipped_ones(name):
    rc, out, err = cli("run", name)
    line = assert_clean_error(rc, err, f"unknown scenario {name!r}")
    listed = line.partition("shipped: ")[2].split(", ")
    assert listed == SHIPPED
    assert out == ""
    if name == "paperr":
        assert "did you mean 'paper'" in line


def test_missing_scenario_file_lists_the_shipped_ones(tmp_path):
    path = tmp_path / "nowhere" / "gone.toml"
    rc, _, err = cli("gains", path)
    line = assert_clean_error(rc, err, "no such scenario file", str(path))
    for name in SHIPPED:
        assert name in line


# ---------------------------------------------------------------------------------------
# the installed console script


def _console_script() -> str:
    exe = Path(sys.executable).parent / "clustersync"
    assert exe.is_file(), f"console script not installed at {exe}"
    return str(exe)


@pytest.mark.slow  # a fresh interpreter (seconds; 120 s when numba recompiles)
def test_console_script_scenarios():
    proc = subprocess.run([_console_script(), "scenarios"], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    for name in SHIPPED:
        assert re.search(rf"^{re.escape(name)}\s", proc.stdout, re.M), name


@pytest.mark.slow  # a fresh interpreter (seconds; 120 s when numba recompiles)
def test_console_script_broken_file_exits_2_without_traceback():
    path = DATA / "broken" / "missing_robot.toml"
    proc = subprocess.run([_console_script(), "run", str(path)], capture_output=True,
                          text=True, timeout=120, check=False)
    assert_clean_error(proc.returncode, proc.stderr, "robots.initial_poses")
    assert proc.stdout == ""
