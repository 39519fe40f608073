"""Tests of the exact Floquet certificate (formations §2.2): periods, the mode-B LTV system,
its monodromies, the certificate, and the command line."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from clustersync import floquet as F
from clustersync import ltv
from clustersync.errors import RangeError, ShapeError
from clustersync.gains import Gains
from clustersync.trajectories import circle, circle_pair, paper_trajectory, sinusoid

from conftest import sc

S1 = paper_trajectory("S1")
DT = 0.02
OMEGA_S1 = 2 * math.pi / 60.0


def _critical_optimum_s1() -> float:
    """The k where the two Lemma-1 modes of S1 decay equally fast (λ = 0.4 underdamped,
    λ = 1.3 overdamped): k λ₁/(2n) = c/2 − √(c²/4 − ω²), c = k λ₂/n, solved by hand."""
    n, l1, l2, w = 3, 0.4, 1.3, OMEGA_S1
    a, b = l1 / (2 * n), l2 / (2 * n)  # rate_1 = a k, c/2 = b k: (b − a)² k² = b² k² − ω²
    return w / math.sqrt(b * b - (b - a) ** 2)


# ---------------------------------------------------------------- the LTV system

def test_ltv_matrices_are_n_times_kron_s_g_robot_major():
    rng = np.random.default_rng(0)
    n = 4
    S = rng.normal(size=(n, n))
    S = S + S.T
    q = rng.uniform(-math.pi, math.pi, size=(3, n))
    A = F.ltv_matrices(S, 2.0, q)
    for t in range(3):
        N = np.zeros((2 * n, 2 * n))
        for i in range(n):
            u = np.array([math.cos(q[t, i]), math.sin(q[t, i])])
            N[2 * i:2 * i + 2, 2 * i:2 * i + 2] = np.outer(u, u)
        np.testing.assert_allclose(A[t], -(2.0 / n) * N @ np.kron(S, np.eye(2)), atol=1e-14)
    with pytest.raises(ShapeError, match="heading"):
        F.ltv_matrices(S, 1.0, q[:, :3])


def test_batched_exponential_matches_scipy():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(1)
    A = rng.normal(size=(20, 6, 6)) * np.geomspace(1e-3, 30, 20)[:, None, None]
    ref = np.stack([scipy_linalg.expm(a) for a in A])
    np.testing.assert_allclose(ltv._expm(A), ref, rtol=1e-11, atol=1e-13)


def test_ordered_product():
    rng = np.random.default_rng(2)
    M = rng.normal(size=(7, 3, 3))
    ref = np.eye(3)
    for m in M:
        ref = m @ ref
    scaled, log_scale = ltv._chain(M)
    np.testing.assert_allclose(scaled * np.exp(log_scale), ref, rtol=1e-12)
    # an unstable product keeps its scale as a logarithm instead of overflowing
    big, lg = ltv._chain(np.broadcast_to(2.0 * np.eye(2), (4000, 2, 2)).copy())
    assert np.isfinite(big).all() and lg == pytest.approx(4000 * math.log(2.0))


# ---------------------------------------------------------------- periods

def test_detect_period_of_the_paper_trajectories():
    assert F.detect_period(S1).period == pytest.approx(60.0)
    assert F.detect_period(paper_trajectory("S2")).period == pytest.approx(60.0)
    assert F.detect_period(paper_trajectory("S3")).period == pytest.approx(80.0)
    assert F.detect_period(paper_trajectory("S4")).period == pytest.approx(60.0)
    s5 = F.detect_period(paper_trajectory("S5"))
    assert s5.period is None and s5.constant
    # 60 s and 90 s: common period 180 s
    assert F.detect_period(circle(p=0.5 + sinusoid(0.05, 90.0))).period == pytest.approx(180.0)


def test_incommensurate_reference_is_not_periodic():
    traj = circle(p=0.5 + sinusoid(0.05, 60.0 * math.sqrt(2.0)))
    info = F.detect_period(traj)
    assert info.period is None and not info.constant and "incommensurate" in info.reason
    res = F.floquet_certificate(traj, Gains(), dt=DT)
    assert res.verdict == "NOT PERIODIC" and not res.passed
    assert "NOT PERIODIC" in res.summary()
    json.dumps(res.to_dict(), allow_nan=False)
    with pytest.raises(RangeError, match="period"):
        F.continuous_monodromy(traj, Gains())


def test_control_horizon():
    assert F.control_horizon(60.0, 0.02) == (1, 3000, True)
    assert F.control_horizon(0.5, 0.2) == (2, 5, True)
    _m, P, exact = F.control_horizon(math.pi, 0.02)
    assert not exact and P == round(math.pi / 0.02)


# ---------------------------------------------------------------- the certificate on S1

def test_s1_matches_the_lemma_1_closed_form():
    for k in (0.5, 1.0, 3.0, 10.0):
        res = F.floquet_certificate(S1, Gains(k=k), optimize=False)
        assert res.common_heading and res.omega_d == pytest.approx(OMEGA_S1)
        rates = F.common_heading_rates(k, res.S_G_eigenvalues, 3, OMEGA_S1)
        np.testing.assert_allclose(res.mode_rates, rates)
        assert res.rate_continuous == pytest.approx(rates.min(), rel=1e-6)
        # each eigenvalue λ of S_G gives the multipliers exp(s·T_p) of s² + (kλ/n)s + ω²
        c = k * res.S_G_eigenvalues / 3
        roots = np.concatenate([np.roots([1.0, ci, OMEGA_S1 ** 2]) for ci in c])
        expected = np.sort(np.abs(np.exp(roots * 60.0)))[::-1]
        np.testing.assert_allclose(np.abs(res.multipliers_continuous), expected,
                                   rtol=1e-6, atol=1e-12)


def test_s1_time_constants_of_the_spec():
    tau = {k: F.floquet_certificate(S1, Gains(k=k), dt=DT, optimize=False).time_constant
           for k in (1.0, 3.0)}
    assert tau[1.0] == pytest.approx(37.0, abs=0.5)
    assert tau[3.0] == pytest.approx(118.0, abs=0.5)


def test_rate_optimal_k_on_s1_and_the_warning():
    res = F.floquet_certificate(S1, Gains(k=3.0), dt=DT, duration=150.0)
    assert res.verdict == "PASS"
    k_star = _critical_optimum_s1()  # ≈ 0.670
    assert res.k_opt == pytest.approx(k_star, rel=5e-3)
    assert res.rate_opt == pytest.approx(k_star * 0.4 / 6, rel=5e-3)
    assert res.k_critical == pytest.approx(2 * OMEGA_S1 * 3 / 1.3)
    assert "golden-section search over the sampled Floquet rate" in res.k_opt_method
    warn = [w for w in res.warnings if "rate-optimal" in w]
    assert warn and "k = 3 1/s" in warn[0] and f"{res.k_opt:.4g}" in warn[0]
    assert any("not converged" in w for w in res.warnings)  # τ = 118 s > 150 s / 3
    near = F.floquet_certificate(S1, Gains(k=1.0), dt=DT)
    assert not any("rate-optimal" in w for w in near.warnings)  # 1 < 2 × 0.67


def test_k_opt_maximises_the_rate():
    res = F.floquet_certificate(S1, Gains(), dt=DT)
    for k in (0.8 * res.k_opt, 1.25 * res.k_opt):
        other = F.floquet_certificate(S1, Gains(k=k), dt=DT, optimize=False)
        assert other.rate < res.rate_opt


def test_straight_line_is_undamped_not_stable():
    s5 = paper_trajectory("S5")
    for dt in (None, DT):
        res = F.floquet_certificate(s5, Gains(), dt=dt)
        assert res.verdict == "UNDAMPED" and not res.passed
        assert res.rho == pytest.approx(1.0, abs=1e-12) and res.rate == 0.0
        assert np.sum(np.isclose(np.abs(res.multipliers), 1.0, atol=1e-12)) == 3  # lateral
        assert "undamped" in res.reason and "undamped" in res.summary()
        assert res.time_constant == math.inf
        assert json.loads(json.dumps(res.to_dict(), allow_nan=False))["time_constant"] == "inf"


# ---------------------------------------------------------------- convergence of the monodromies

def test_magnus_monodromy_converges_at_fourth_order():
    traj = paper_trajectory("S3")  # distinct turn rates along the figure eight
    g = Gains(k=2.0)
    ref = F.continuous_monodromy(traj, g, steps=4096)
    errs = [np.abs(F.continuous_monodromy(traj, g, steps=s) - ref).max()
            for s in (128, 256, 512)]
    assert errs[2] < 1e-6
    for a, b in itertools.pairwise(errs):
        assert 10.0 < a / b < 24.0  # ≈ 16 for a fourth-order method


def test_sampled_monodromy_tends_to_the_continuous_one():
    traj = paper_trajectory("S3")
    g = Gains(k=2.0)
    Phi = F.continuous_monodromy(traj, g, steps=2048)
    errs = []
    for dt in (0.4, 0.1, 0.025):
        Ps, m, P = F.sampled_monodromy(traj, g, dt)
        assert m == 1 and P == round(80.0 / dt)
        errs.append(np.abs(Ps - Phi).max())
    assert errs[2] < 2e-3
    for a, b in itertools.pairwise(errs):
        assert 3.0 < a / b < 5.0  # first order in T (zero-order hold)


def test_sampled_certificate_sees_g8():
    # k·λ_max·T/n > 2 at 50 Hz: the continuous loop is stable, the sampled one diverges
    res = F.floquet_certificate(S1, Gains(k=600.0), dt=DT, optimize=False)
    assert res.rho_continuous < 1.0 < res.rho
    assert res.verdict == "FAIL" and "sampling" in res.reason


# ---------------------------------------------------------------- prediction against simulation

def _tracking_error(result) -> np.ndarray:
    return np.sqrt((result.diagnostics.e[0] ** 2).sum(axis=(-1, -2)))


#: k, run length, fitted window (s): the window starts when the second-slowest mode has
#: faded by ~e⁻⁴ against the slowest, and ends before the run does.
FIT_CASES = [
    (0.5, 350.0, 100.0, 350.0),
    (1.0, 500.0, 100.0, 500.0),
    pytest.param(3.0, 1500.0, 300.0, 1500.0, marks=pytest.mark.slow),
    pytest.param(10.0, 3000.0, 800.0, 3000.0, marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("k", "duration", "t_start", "t_end"), FIT_CASES)
def test_predicted_rate_matches_simulation_on_s1(k, duration, t_start, t_end):
    from clustersync import simulate

    s = sc("s1", controller__mode="B", controller__k=k, duration=duration)
    res = F.floquet_certificate(s.trajectory_object(), s.gains(), 3,
                                s.controller.dt, optimize=False)
    r = simulate(s)
    fitted = F.envelope_rate(r.t, _tracking_error(r), 60.0, t_start, t_end)
    assert fitted == pytest.approx(res.rate, rel=0.10)


def test_rho_below_one_iff_the_simulated_error_decays():
    from clustersync import simulate

    rng = np.random.default_rng(11)
    gains = [dict(k=float(rng.uniform(0.3, 3.0)), mu=float(rng.uniform(0.6, 1.5)),
                  beta_g=float(rng.uniform(0.6, 1.5)), mu_bar=float(rng.uniform(-0.9, 0.3)),
                  beta_bar=float(rng.uniform(-0.9, 0.3))) for _ in range(8)]
    scen, verdicts = [], []
    for g in gains:
        res = F.floquet_certificate(S1, Gains(**g), dt=DT, optimize=False)
        if abs(math.log(res.rho)) < 0.3:  # keep the verdicts clear-cut over 240 s
            continue
        verdicts.append(res.rho < 1.0)
        scen.append(sc("s1", controller__mode="B", duration=240.0, actuation__limits=False,
                       **{f"controller__{key}": v for key, v in g.items()}))
    assert len(scen) >= 5 and any(verdicts) and not all(verdicts)
    r = simulate(scen)
    e = np.sqrt((r.diagnostics.e ** 2).sum(axis=(-1, -2)))  # (B, T)
    i60, i240 = round(60.0 / DT), round(240.0 / DT)
    decays = [bool(e[b, i240] < e[b, i60]) for b in range(len(scen))]
    assert decays == verdicts


# ---------------------------------------------------------------- n robots, output, input

def test_pair_certificate():
    res = F.floquet_certificate(circle_pair(), Gains(), dt=DT)
    assert res.n == 2 and res.multipliers.shape == (4,) and res.verdict == "PASS"
    np.testing.assert_allclose(res.S_G_eigenvalues, [0.7, 1.3])


def test_indefinite_s_g_fails():
    res = F.floquet_certificate(S1, Gains(mu_bar=-0.7, beta_bar=-0.7), dt=DT, optimize=False)
    assert res.verdict == "FAIL" and res.rho > 1.0 and res.rate < 0.0


def test_result_output_is_frozen_and_json():
    res = F.floquet_certificate(S1, Gains(k=3.0), dt=DT, duration=150.0)
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["verdict"] == "PASS" and len(d["multipliers"]) == 6
    assert all(len(z) == 2 for z in d["multipliers"])  # [re, im]
    assert d["rho"] == pytest.approx(res.rho)
    mods = np.abs(res.multipliers)
    assert np.all(np.diff(mods) <= 1e-15)  # by modulus, descending
    text = res.summary()
    for word in ("multipliers", "ρ(Φ)", "rate", "verdict: PASS", "rate-optimal k"):
        assert word in text
    with pytest.raises(AttributeError):
        res.verdict = "FAIL"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        res.multipliers[0] = 0.0


def test_bad_input():
    with pytest.raises(ShapeError, match="n: the trajectory is for 3 robots"):
        F.floquet_certificate(S1, Gains(), n=2)
    with pytest.raises(RangeError, match="dt"):
        F.floquet_certificate(S1, Gains(), dt=0.0)
    with pytest.raises(RangeError, match="traj"):
        F.floquet_certificate("S1", Gains())  # type: ignore[arg-type]
    with pytest.raises(RangeError, match="gains"):
        F.floquet_certificate(S1, {"k": 1.0})  # type: ignore[arg-type]
    with pytest.raises(RangeError, match="steps"):
        F.continuous_monodromy(S1, Gains(), steps=0)
    with pytest.raises(RangeError, match="window"):
        F.envelope_rate(np.arange(10.0), np.ones(10), 0.0, 0.0, 9.0)
    with pytest.raises(RangeError, match="3 windows"):
        F.envelope_rate(np.arange(10.0), np.ones(10), 5.0, 0.0, 9.0)


# ---------------------------------------------------------------- the command line

def test_gains_prints_the_floquet_block_in_mode_b():
    from conftest import cli

    rc, out, err = cli("gains", "s1", "--set", "controller.mode=B", "--set", "controller.k=3")
    assert rc == 0, err
    assert "Floquet certificate (mode B, exact" in out and "verdict: PASS" in out
    assert "rate-optimal k = 0.669" in out
    rc, out, _ = cli("gains", "s1")
    assert rc == 0 and "exact test is for mode B" in out


def test_gains_json_and_exit_codes():
    from conftest import cli

    rc, out, _ = cli("gains", "s5", "--set", "controller.mode=B", "--json")
    d = json.loads(out)
    assert rc == 1 and d["exit_code"] == 1 and d["floquet"]["verdict"] == "UNDAMPED"
    assert d["certificate"]["verdict"] is False  # G7 in mode B agrees
    rc, out, _ = cli("gains", "s1", "--set", "controller.mode=B", "--monodromy", "--json")
    d = json.loads(out)
    assert rc == 0 and d["monodromy"]["control_steps"] == 3000
    assert d["floquet"]["rho"] == pytest.approx(d["monodromy"]["rho"], rel=1e-4)


def test_explicit_graph_s_g_follows_its_eigenvalues():
    from clustersync.gains import graph_sync_matrix

    g = Gains(S_G=graph_sync_matrix(3, 1.0, "complete", 0.3))
    res = F.floquet_certificate(S1, g, dt=DT, optimize=False)
    lam = np.linalg.eigvalsh(g.sync_matrix(3))
    np.testing.assert_allclose(res.S_G_eigenvalues, lam)
    assert res.rate_continuous == pytest.approx(
        F.common_heading_rates(1.0, lam, 3, OMEGA_S1).min(), rel=1e-6)


# ---------------------------------------------------------------- six robots

#: A hexagon of radius 0.6 m on the S1 circle (the shipped hex6 without its coupling).
HEX = dict(robots__count=6, formation__shape="polygon", formation__radius=0.6)
RING = dict(controller__coupling__kind="graph", controller__coupling__topology="ring",
            controller__coupling__weight=0.3)
HEX_TOML = """name = "hex6-test"
duration = 150.0
[robots]
count = 6
[trajectory]
preset = "S1"
[formation]
shape = "polygon"
radius = 0.6
[controller]
mode = "B"
[controller.coupling]
kind = "graph"
topology = "ring"
weight = 0.3
"""


def test_hexagon_ring_follows_the_ring_spectrum_and_lemma_1():
    s = sc("s1", controller__mode="B", **HEX, **RING)
    res = F.floquet_certificate(s.trajectory_object(), s.controller.gains(6), 6, DT)
    ring = np.sort(1.0 - 0.6 * np.cos(2 * math.pi * np.arange(6) / 6))  # 0.4 … 1.6
    np.testing.assert_allclose(res.S_G_eigenvalues, ring, atol=1e-12)
    assert res.n == 6 and res.multipliers.shape == (12,) and res.verdict == "PASS"
    # a translating polygon keeps one common heading: the Lemma-1 closed form holds
    assert res.common_heading and res.omega_d == pytest.approx(OMEGA_S1)
    rates = F.common_heading_rates(1.0, ring, 6, OMEGA_S1)
    np.testing.assert_allclose(res.mode_rates, rates, rtol=1e-9)
    assert res.rate_continuous == pytest.approx(rates.min(), rel=1e-6)
    assert res.time_constant == pytest.approx(30.0, abs=0.5)  # λ_min = 0.4: k λ/(2n) = 1/30
    # the rate-optimal k of the ring is a maximum of the exact rate
    assert 1.0 < res.k_opt < 1.5 and res.rate_opt > res.rate
    for k in (0.8 * res.k_opt, 1.25 * res.k_opt):
        other = F.floquet_certificate(s.trajectory_object(),
                                      Gains(k=k, S_G=s.controller.gains(6).sync_matrix(6)),
                                      6, DT, optimize=False)
        assert other.rate < res.rate_opt


def test_hexagon_paper_pattern_spec_gains_diverge_inside_the_papers_interval():
    from clustersync.stability import certify_gains

    traj = sc("s1", **HEX).trajectory_object()
    spec = Gains(mu_bar=-0.3, beta_bar=-0.3)  # the paper pattern, unscaled, at n = 6
    cert = certify_gains(spec, 6)
    assert cert.in_paper_interval  # (70) generalized: (−0.6, 0) ∪ (0, 0.2)
    assert not cert.condition("G2").satisfied  # S_G ≻ 0 needs β̄ > −β/5
    res = F.floquet_certificate(traj, spec, 6, DT, optimize=False)
    assert res.verdict == "FAIL" and res.rate < 0.0
    ok = F.floquet_certificate(traj, Gains(mu_bar=-0.1, beta_bar=-0.1), 6, DT, optimize=False)
    assert ok.verdict == "PASS"


def test_rho_below_one_iff_s_g_positive_definite_on_a_rotating_hexagon():
    # S2 rotates the formation, so the six reference headings differ (no Lemma 1); still
    # V = eᵀ(S_G ⊗ I₂)e has V̇ = −(2k/n)‖N^½(S_G ⊗ I₂)e‖² ≤ 0, so ρ < 1 ⟺ S_G ≻ 0
    traj = sc("s2", **HEX).trajectory_object()
    rng = np.random.default_rng(6)
    verdicts = []
    for _ in range(8):
        Q, _r = np.linalg.qr(rng.normal(size=(6, 6)))
        lam = rng.uniform(0.1, 1.5, size=6) * np.where(rng.random(6) < 0.15, -1.0, 1.0)
        S = (Q * lam) @ Q.T
        res = F.floquet_certificate(traj, Gains(S_G=(S + S.T) / 2), 6, DT, optimize=False)
        assert not res.common_heading
        verdicts.append(res.rho < 1.0)
        assert (res.rho < 1.0) == (lam.min() > 0)
    assert any(verdicts) and not all(verdicts)


def test_rate_matches_simulation_for_the_ring_hexagon():
    from clustersync import simulate

    s = sc("s1", controller__mode="B", duration=400.0, **HEX, **RING)
    res = F.floquet_certificate(s.trajectory_object(), s.controller.gains(6), 6, DT,
                                optimize=False)
    r = simulate(s)
    fitted = F.envelope_rate(r.t, _tracking_error(r), 60.0, 120.0, 400.0)
    assert fitted == pytest.approx(res.rate, rel=0.05)  # measured −2.1 %


def test_gains_prints_the_floquet_block_for_six_robots(tmp_path):
    from conftest import cli

    path = tmp_path / "hex6.toml"
    path.write_text(HEX_TOML, encoding="utf-8")
    rc, out, err = cli("gains", path)
    assert rc == 0, err
    assert "Floquet certificate (mode B, exact; formations §2.2): n = 6" in out
    assert "verdict: PASS" in out and "rate-optimal k" in out
    rc, out, _ = cli("gains", path, "--monodromy", "--json")
    d = json.loads(out)
    assert rc == 0 and d["floquet"]["n"] == 6 and len(d["floquet"]["multipliers"]) == 12
    assert len(d["monodromy"]["state_names"]) == 18  # x, y, q of six robots in mode B
    assert d["floquet"]["rho"] == pytest.approx(d["monodromy"]["rho"], rel=1e-4)
    # the paper's unscaled pattern at n = 6 is indefinite: the exact test fails, exit 1
    paper = tmp_path / "hex6-paper.toml"
    paper.write_text(HEX_TOML.split("[controller.coupling]")[0]
                     + '[controller.coupling]\nkind = "paper"\n', encoding="utf-8")
    rc, out, err = cli("gains", paper)
    assert rc == 1 and "verdict: FAIL" in out, err
