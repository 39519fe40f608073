"""The shipped n-robot scenarios (formations spec §4) and the field-level errors of
``[formation]`` and ``[controller.coupling]`` (issue 11).

Every new scenario loads, passes ``clustersync gains`` (wedge7 fails it in mode B, for the
stated reason) and converges in ``clustersync run``; s1-frame agrees with s1 to round-off in
mode B; morph6 really becomes a line and a hexagon again; wedge7's lateral error is undamped
in mode B and closed by mode A. Bad formations and couplings are refused with one line that
names the field.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clustersync as cs
from clustersync.angles import wrap_angle
from clustersync.formations import check_trajectory_spacing
from clustersync.metrics import THRESHOLDS
from clustersync.scenario import ScenarioError, load_scenario, with_overrides
from clustersync.trajectories import robot_references

from conftest import DT, assert_clean_error, cli, sc, step_index

#: The new scenarios and their robot counts.
NEW = {"square4": 4, "pentagon5": 5, "hex6": 6, "wedge7": 7, "morph6": 6, "ring10": 10,
       "s1-frame": 3}
#: What each scenario's comment promises for mode A: the tracking error settles by then (s).
SETTLES_BY = {"square4": 45.0, "pentagon5": 40.0, "hex6": 35.0, "morph6": 40.0,
              "ring10": 35.0, "s1-frame": 40.0}
_ON_PLACE = [[0.0, 0.0, 0.0]]


def _run(name: str, **overrides):
    return cs.simulate(sc(name, **overrides))


def _positions_error(result, run: int = 0) -> np.ndarray:
    """Desired − true robot positions (T, n, 2) in m, against the desired formation (not the
    references a mode-A cluster loop integrates)."""
    s = result.scenarios[run]
    ref = robot_references(s.trajectory_object(), result.t)
    return ref.positions - result.poses[run, ..., :2]


def _line_residual(P: np.ndarray) -> float:
    """RMS distance (m) of points (n, 2) from their best-fitting line."""
    Q = P - P.mean(axis=0)
    return float(np.linalg.svd(Q, compute_uv=False)[-1] / math.sqrt(len(P)))


def _min_spacing(P: np.ndarray) -> float:
    """Smallest robot-to-robot distance (m) of positions (..., n, 2)."""
    d = np.linalg.norm(P[..., :, None, :] - P[..., None, :, :], axis=-1)
    n = P.shape[-2]
    d[..., range(n), range(n)] = np.inf
    return float(d.min())


# ---------------------------------------------------------------------------------------
# what is shipped


@pytest.mark.parametrize("name", NEW)
def test_a_new_scenario_has_its_robots_and_the_frame_definition(name):
    s = load_scenario(name)
    assert s.robots.count == NEW[name]
    assert s.definition == "frame"
    traj = s.trajectory_object()
    assert traj.n_robots == NEW[name] and traj.definition == "frame"
    # the desired robots keep the operational distance over the whole run
    assert check_trajectory_spacing(traj, np.arange(0.0, s.duration, 0.1)) == []


def test_the_shipped_shapes_and_couplings_are_what_the_comments_say():
    n4 = load_scenario("square4")
    xy = robot_references(n4.trajectory_object(), 0.0).positions
    c = xy - xy.mean(axis=0)
    np.testing.assert_allclose(np.hypot(*c.T), 0.6, atol=1e-12)  # a 0.6 m-radius square
    np.testing.assert_allclose(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1),
                               0.6 * math.sqrt(2), atol=1e-12)
    lam = np.linalg.eigvalsh(n4.controller.gains(4).sync_matrix(4))  # the paper pattern
    np.testing.assert_allclose(lam, [0.1, 1.3, 1.3, 1.3], atol=1e-12)

    h = load_scenario("hex6")  # ring graph: 1 − 0.6 cos(2πk/6)
    lam = np.linalg.eigvalsh(h.controller.gains(6).sync_matrix(6))
    ring = np.sort(1.0 - 0.6 * np.cos(2 * np.pi * np.arange(6) / 6))
    np.testing.assert_allclose(lam, ring, atol=1e-12)
    S = h.controller.gains(6).sync_matrix(6)
    assert S[0, 1] == S[0, 5] == -0.3 and S[0, 2] == 0.0

    w = load_scenario("wedge7")  # robot 1 at the tip, leading along +x
    xy = robot_references(w.trajectory_object(), 0.0).positions
    assert np.argmax(xy[:, 0]) == 0
    np.testing.assert_allclose(xy[1, 1], -xy[2, 1])  # robots 2, 3: the first pair behind


# ---------------------------------------------------------------------------------------
# clustersync gains and clustersync run


@pytest.mark.parametrize("name", NEW)
def test_a_new_scenario_passes_the_gain_certificate(name):
    rc, out, err = cli("gains", name)
    assert rc == 0, out + err
    assert "verdict: PASS" in out
    assert "trajectory sampled" in out and "NOT FEASIBLE" not in out


def test_wedge7_in_mode_b_fails_the_certificate_because_the_line_does_not_turn():
    rc, out, err = cli("gains", "wedge7", "--set", "controller.mode=B")
    assert rc == 1, err
    assert "✗ G7" in out
    assert "UNDAMPED" in out


@pytest.mark.parametrize("name", NEW)
def test_a_new_scenario_converges(name):
    m = _run(name).metrics[0]
    assert not m.diverged
    if name == "wedge7":  # the formation closes; mode A's integrated references do not
        assert m.centroid_final < 1e-4 and m.orientation_final < 1e-6
        assert m.shape_final < 1e-6 and m.shape_settling_time < 20.0
        assert not m.converged and m.tracking_final > THRESHOLDS[0]  # stated in wedge7.toml
    else:
        assert m.converged
        assert m.tracking_settling_time < SETTLES_BY[name]


@pytest.mark.parametrize("name", NEW)
def test_clustersync_run_of_a_new_scenario(name, tmp_path):
    rc, out, err = cli("run", name, "--out", tmp_path, "--set", "outputs.figures=false",
                       "--set", "outputs.timeseries=false")
    assert rc == 0, err
    assert "gain certificate: PASS" in out
    verdict = out.splitlines()[-2]  # "Lyapunov V(52) final ...; converged"
    assert verdict.endswith("NOT converged" if name == "wedge7" else "; converged"), verdict


@pytest.mark.slow  # figures and time series of seven runs (~1 min)
@pytest.mark.parametrize("name", NEW)
def test_clustersync_run_writes_every_output_of_a_new_scenario(name, tmp_path):
    rc, _, err = cli("run", name, "--out", tmp_path)
    assert rc == 0, err
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "timeseries.parquet").is_file()
    assert len(list(tmp_path.glob("*.png"))) >= 3


# ---------------------------------------------------------------------------------------
# s1-frame: the frame definition against the triangle


def test_s1_frame_agrees_with_the_triangle_in_mode_b_to_round_off():
    tri, frm = _run("s1", controller__mode="B"), _run("s1-frame", controller__mode="B")
    assert tri.scenarios[0].definition == "triangle" and frm.scenarios[0].definition == "frame"
    A, B = tri.diagnostics, frm.diagnostics
    assert A.c.shape == B.c.shape == (1, tri.t.size, 9)
    np.testing.assert_allclose(B.c[..., :2], A.c[..., :2], rtol=0, atol=1e-9)  # centroid
    assert np.abs(wrap_angle(B.c[..., 2] - A.c[..., 2])).max() < 1e-9  # θ_c
    assert np.abs(wrap_angle(B.e_c[..., 2] - A.e_c[..., 2])).max() < 1e-9
    np.testing.assert_allclose(B.e_c[..., :2], A.e_c[..., :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(B.e, A.e, rtol=0, atol=1e-9)  # per-robot tracking errors
    assert np.abs(A.e).max() > 0.1  # ... which are not trivially zero
    np.testing.assert_allclose(frm.poses, tri.poses, rtol=0, atol=1e-9)
    assert abs(frm.metrics[0].tracking_iae - tri.metrics[0].tracking_iae) < 1e-9
    # the shape variables themselves differ: (d_1, a_2, b_2) against (p, q, β_c)
    assert np.abs(B.c[0, 0, 6:] - A.c[0, 0, 6:]).max() > 0.1


def test_s1_frame_differs_from_the_triangle_in_mode_a_and_both_converge():
    tri, frm = _run("s1"), _run("s1-frame")
    assert tri.metrics[0].converged and frm.metrics[0].converged
    # the cluster loop acts on the shape variables, so the transients differ
    assert np.abs(frm.poses - tri.poses).max() > 1e-3


# ---------------------------------------------------------------------------------------
# morph6: hexagon → line → hexagon


def test_morph6_becomes_a_line_at_mid_run_and_a_hexagon_again():
    r = _run("morph6")
    P = r.poses[0, ..., :2]
    ref = robot_references(r.scenarios[0].trajectory_object(), r.t).positions

    def hexagon(k):
        c = P[k] - P[k].mean(axis=0)
        np.testing.assert_allclose(np.hypot(*c.T), 0.6, atol=5e-3)
        assert _line_residual(P[k]) > 0.4

    hexagon(step_index(30.0))  # settled, before the first blend (35 s)
    k = step_index(75.0)  # mid-run, in the line (held from 65 s to 85 s)
    assert _line_residual(ref[k]) < 1e-9
    assert _line_residual(P[k]) < 2e-3
    along = np.sort(np.linalg.svd(P[k] - P[k].mean(axis=0))[2][0] @ (P[k] - P[k].mean(axis=0)).T)
    np.testing.assert_allclose(np.abs(np.diff(along)), 0.5, atol=5e-3)  # 0.5 m spacing
    mid = step_index(50.0)  # half-way through the first blend: neither shape
    assert 0.1 < _line_residual(P[mid]) < 0.35
    hexagon(-1)  # back at the end
    # the robots never come within 0.3 m of each other once the start-up is over
    assert _min_spacing(P[step_index(5.0):]) > 0.4
    assert np.abs(ref - P)[step_index(30.0):].max() < 0.01  # the blends are tracked
    assert r.metrics[0].converged


def test_morph6_in_mode_b_also_follows_the_line():
    r = _run("morph6", controller__mode="B")
    assert _line_residual(r.poses[0, step_index(75.0), :, :2]) < 5e-3
    assert r.metrics[0].converged


def test_the_preset_line_would_drive_robots_5_and_6_into_each_other():
    # morph6.toml gives the line's positions explicitly, and its comment says why
    with pytest.raises(ScenarioError) as info:
        with_overrides(load_scenario("morph6"), {
            "formation.morph": [{"at": 35.0, "duration": 30.0, "shape": "line",
                                 "spacing": 0.5},
                                {"at": 85.0, "duration": 30.0, "shape": "polygon",
                                 "radius": 0.6}]})
    assert info.value.field == "formation.morph.0"
    assert "robots 5 and 6" in str(info.value)


# ---------------------------------------------------------------------------------------
# wedge7: the straight line


def test_wedge7_lateral_error_is_undamped_in_mode_b_and_closed_by_mode_a():
    r = cs.simulate([sc("wedge7", controller__mode=m) for m in ("A", "B")])
    assert r.t[1] - r.t[0] == pytest.approx(DT)
    for run, mode in enumerate("AB"):
        e = _positions_error(r, run)  # travel along +x: lateral = y, along-track = x
        lateral = np.abs(e[..., 1]).max(axis=-1)
        along = np.abs(e[..., 0]).max(axis=-1)
        assert lateral[0] == pytest.approx(0.12)  # wedge7.toml's largest y offset
        assert along[-1] < 1e-4  # the along-track error decays in both modes
        if mode == "B":  # after the heading transient, it just stays
            settled = lateral[step_index(5.0):]
            assert settled.min() > 0.1 and np.ptp(settled) < 1e-3
        else:
            assert lateral[-1] < 1e-9 and lateral[step_index(20.0)] < 1e-3


# ---------------------------------------------------------------------------------------
# field-level errors

_SIX = 'name = "bad"\nduration = 60.0\n[robots]\ncount = 6\n[trajectory]\npreset = "S1"\n'
_HEX = '[formation]\nshape = "polygon"\nradius = 0.6\n'


def _morph(at: float, body: str) -> str:
    return f"[[formation.morph]]\nat = {at}\nduration = 10.0\n{body}\n"


def _coupling(body: str) -> str:
    return f"[controller.coupling]\n{body}\n"


_EYE = [[float(i == j) for j in range(6)] for i in range(6)]
_ASYM = [row[:] for row in _EYE]
_ASYM[0][1] = 0.5

BAD = {
    "wrong count": (
        "[formation]\npositions = [[0,1],[1,0],[0,-1],[-1,0],[0.5,0.5]]\n",
        "formation.positions", ["expected 6 positions", "robots.count = 6", "got 5"]),
    "colliding positions": (
        "[formation]\npositions = [[0,1],[1,0],[0,-1],[-1,0],[0.5,0.5],[0.6,0.6]]\n",
        "formation.positions", ["robots 5 and 6", "0.141 m apart", "0.3 m"]),
    "robot 1 at the centroid": (
        "[formation]\npositions = [[0,0],[1,0],[0,-1],[-1,0],[0,1],[0.05,0.5]]\n",
        "formation.positions", ["robot 1", "from the centroid", "0.1 m", "θ_c"]),
    "a line too tight": (
        '[formation]\nshape = "line"\nspacing = 0.2\n',
        "formation.spacing", ["line formation", "0.2 m apart", "0.3 m"]),
    "a polygon too small": (
        '[formation]\nshape = "polygon"\nradius = 0.2\n',
        "formation.radius", ["polygon formation", "robots 1 and 2", "0.3 m"]),
    "a wedge too narrow": (
        '[formation]\nshape = "wedge"\nhalf_angle = 0.1\n',
        "formation.half_angle", ["wedge formation", "robots 2 and 3", "0.3 m"]),
    "too many grid columns": (
        '[formation]\nshape = "grid"\ncolumns = 7\n', "formation.columns", ["at most 6"]),
    "a triangle of six": (
        '[formation]\ndefinition = "triangle"\n', "formation.definition", ["3 robots"]),
    "a morph that collides": (
        _HEX + _morph(10.0, 'shape = "line"'),
        "formation.morph.0", ["robots 5 and 6", "t = 15", "0.3 m", "renumber"]),
    "a morph into a tight line": (
        _HEX + _morph(10.0, 'shape = "line"\nspacing = 0.2'),
        "formation.morph.0.spacing", ["0.2 m apart"]),
    "a morph of the wrong count": (
        _HEX + _morph(10.0, "positions = [[0,1],[1,0],[0,-1]]"),
        "formation.morph.0.positions", ["expected 6 positions", "got 3"]),
    "overlapping morphs": (
        _HEX + _morph(10.0, 'shape = "column"') + _morph(15.0, 'shape = "polygon"'),
        "formation.morph.1.at", ["≥ 20 s", "morph.0 ends at 20 s", "got 15 s"]),
    "S_G of the wrong size": (
        _coupling('kind = "matrix"\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]'),
        "controller.coupling.matrix", ["expected a 6 × 6 matrix", "robots.count = 6",
                                       "got 3 × 3"]),
    "a ragged S_G": (
        _coupling(f'kind = "matrix"\nmatrix = {[*_EYE[:5], [0, 0, 0, 0, 1]]}'),
        "controller.coupling.matrix.5", ["square", "6 entries per row", "got 5"]),
    "an asymmetric S_G": (
        _coupling(f'kind = "matrix"\nmatrix = {_ASYM}'),
        "controller.coupling.matrix", ["symmetric", "S_G[1, 2] = 0.5", "S_G[2, 1] = 0"]),
    "an edge outside 1..n": (
        _coupling('kind = "graph"\nedges = [[1, 2], [2, 7]]'),
        "controller.coupling.edges.1", ["robots in 1..6", "robots.count = 6", "[2, 7]"]),
    "an edge to robot 0": (
        _coupling('kind = "graph"\nedges = [[0, 2]]'),
        "controller.coupling.edges.0", ["[1, 50]", "got 0"]),
    "a self-loop": (
        _coupling('kind = "graph"\nedges = [[1, 2], [3, 3]]'),
        "controller.coupling.edges.1", ["coupled to itself", "[3, 3]"]),
    "an edge twice": (
        _coupling('kind = "graph"\nedges = [[1, 2], [2, 1]]'),
        "controller.coupling.edges.1", ["edges.0 again"]),
    "weights of the wrong count": (
        _coupling('kind = "graph"\nedges = [[1, 2], [2, 3]]\nweight = [0.3, 0.3, 0.3]'),
        "controller.coupling.weight", ["1 or 2 values", "one per edge", "got 3"]),
    "ring weights of the wrong count": (
        _coupling('kind = "graph"\nweight = [0.3, 0.3]'),
        "controller.coupling.weight", ["1 or 6 values", "ring", "got 2"]),
    "sigma of the wrong count": (
        _coupling('kind = "graph"\nsigma = [1, 1, 1]'),
        "controller.coupling.sigma", ["1 or 6 values", "one per robot", "got 3"]),
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_formation_or_coupling_is_one_line_naming_the_field(case, tmp_path):
    body, field, words = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(_SIX + body, encoding="utf-8")
    rc, out, err = cli("gains", path)
    line = assert_clean_error(rc, err, f"error: {field}: ", *words, "bad.toml)")
    assert out == ""
    assert "np.float64" not in line
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field


def test_an_indefinite_s_g_loads_but_fails_the_certificate(tmp_path):
    # an explicit matrix may be indefinite (to study it); the certificate says G2 fails
    S = [row[:] for row in _EYE]
    S[0][1] = S[1][0] = -2.0
    path = tmp_path / "indefinite.toml"
    path.write_text(_SIX + _coupling(f'kind = "matrix"\nmatrix = {S}'), encoding="utf-8")
    rc, out, err = cli("gains", path)
    assert rc == 1 and err == ""
    assert "✗ G2" in out and "verdict: FAIL" in out
