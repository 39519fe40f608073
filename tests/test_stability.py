"""Tests of the gain certificate (spec §2.12, paper Appendix B eqs. 63–70)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from clustersync.errors import RangeError, ShapeError
from clustersync.gains import Gains
from clustersync.stability import (
    Interval,
    admissible_beta_bar,
    certify_gains,
    q3_matrix,
    sync_matrix_minors,
)

pos = st.floats(0.05, 10.0)
ratio = st.floats(-3.0, 3.0)
L_values = st.floats(1.0, 3.0, exclude_min=True)


def paper_gains(k: float = 1.0, beta: float = 1.0, beta_bar: float = -0.3) -> Gains:
    """Gains under the paper's choice μ = β, μ̄ = β̄ (33)."""
    return Gains(k=k, mu=beta, mu_bar=beta_bar, beta_g=beta, beta_bar=beta_bar)


def printed_q3(k: float, mu: float, mu_bar: float, beta: float, beta_bar: float,
               w: float, n: int) -> np.ndarray:
    """(63) typed row by row from the paper, with ω_max = w and the 1/(2n) factor for ``n``."""
    a, ab, b, bb = (-k * x / (2 * n) for x in (mu, mu_bar, beta, beta_bar))
    return np.array([
        [w, a, 0, ab, 0, ab],
        [a, w, ab, 0, ab, 0],
        [0, ab, w, b, 0, bb],
        [ab, 0, b, w, bb, 0],
        [0, ab, 0, bb, w, b],
        [ab, 0, bb, 0, b, w],
    ])


# ---------------------------------------------------------------- Q3 and its eigenvalues

@given(k=pos, mu=st.floats(-5, 5), mu_bar=st.floats(-5, 5), beta=pos,
       beta_bar=st.floats(-5, 5), L=L_values)
def test_q3_equals_printed_63_entry_by_entry(k, mu, mu_bar, beta, beta_bar, L):
    g = Gains(k=k, mu=mu, mu_bar=mu_bar, beta_g=beta, beta_bar=beta_bar)
    cert = certify_gains(g, 3, L)
    w = L * k * beta / 6
    np.testing.assert_allclose(cert.Q3, printed_q3(k, mu, mu_bar, beta, beta_bar, w, 3),
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(q3_matrix(g, 3, L), cert.Q3, rtol=0, atol=0)


@given(k=pos, beta=pos, beta_bar=st.floats(-5, 5), L=L_values)
def test_q3_n2_is_last_4x4_of_63(k, beta, beta_bar, L):
    g = Gains(k=k, beta_g=beta, beta_bar=beta_bar)
    cert = certify_gains(g, 2, L)
    w = L * k * beta / 4
    expected = printed_q3(k, 0.0, 0.0, beta, beta_bar, w, 2)[2:, 2:]
    assert cert.Q3.shape == (4, 4)
    np.testing.assert_allclose(cert.Q3, expected, rtol=0, atol=1e-14)


@given(k=pos, beta=pos, r=ratio, L=L_values)
def test_q3_eigenvalues_equal_66(k, beta, r, L):
    bb = r * beta
    cert = certify_gains(paper_gains(k, beta, bb), 3, L)
    n = 3
    printed_66 = np.sort([
        (bb * k + (L - 1) * beta * k) / (2 * n),
        (bb * k + (L - 1) * beta * k) / (2 * n),
        (-bb * k + (L + 1) * beta * k) / (2 * n),
        (-bb * k + (L + 1) * beta * k) / (2 * n),
        (2 * bb * k + (L + 1) * beta * k) / (2 * n),
        -(2 * bb * k + (1 - L) * beta * k) / (2 * n),
    ])
    tol = 1e-12 * max(1.0, float(np.max(np.abs(printed_66))))
    np.testing.assert_allclose(cert.Q3_eigenvalues, printed_66, rtol=0, atol=tol)
    np.testing.assert_allclose(cert.paper_eigenvalues, printed_66, rtol=0, atol=tol)


@given(k=pos, beta=pos, r=ratio, L=L_values)
def test_q3_eigenvalues_n2_closed_form(k, beta, r, L):
    bb = r * beta
    cert = certify_gains(Gains(k=k, beta_g=beta, beta_bar=bb), 2, L)
    w, c = L * k * beta / 4, k / 4
    expected = np.sort([w + c * (beta + bb), w - c * (beta + bb),
                        w + c * (beta - bb), w - c * (beta - bb)])
    tol = 1e-12 * max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(cert.Q3_eigenvalues, expected, rtol=0, atol=tol)
    np.testing.assert_allclose(cert.paper_eigenvalues, expected, rtol=0, atol=tol)


def test_paper_eigenvalues_none_off_the_paper_parametrisation():
    cert = certify_gains(Gains(mu=2.0), 3)
    assert cert.paper_eigenvalues is None
    assert cert.condition("G4").satisfied is False
    assert "do not apply" in cert.condition("G4").detail
    # G5 falls back to Q3 ≻ 0 numerically.
    assert cert.condition("G5").satisfied is cert.condition("G3").satisfied


# ---------------------------------------------------------------- intervals

@pytest.mark.parametrize(("L", "lo", "hi"), [(2.0, -1.0, 0.5), (1.5, -0.5, 0.25),
                                             (3.0, -2.0, 1.0)])
def test_paper_interval_numbers_spec_4(L, lo, hi):
    cert = certify_gains(paper_gains(), 3, L)
    assert cert.paper_interval.as_tuple() == pytest.approx((lo, hi), abs=1e-15)
    assert cert.paper_interval.excludes_zero
    assert 0.0 not in cert.paper_interval
    assert cert.exact_Q3_interval.as_tuple() == pytest.approx((lo, hi), abs=1e-15)
    assert 0.0 in cert.exact_Q3_interval


@given(beta=pos, L=L_values)
def test_paper_intervals_69_and_n2(beta, L):
    c3 = certify_gains(paper_gains(beta=beta), 3, L)
    assert c3.paper_interval == Interval(-(L - 1) * beta, (L - 1) * beta / 2, True)
    assert c3.paper_interval_time_invariant is None
    c2 = certify_gains(paper_gains(beta=beta), 2, L)
    assert c2.paper_interval == Interval(-(L - 1) * beta, (L - 1) * beta, False)
    assert c2.paper_interval_time_invariant == Interval(-beta, beta)


def _min_eig_q3(beta: float, bb: float, n: int, L: float) -> float:
    return float(np.linalg.eigvalsh(q3_matrix(paper_gains(1.0, beta, bb), n, L))[0])


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("L", [1.2, 1.5, 2.0, 2.7, 3.0])
@pytest.mark.parametrize("beta", [0.5, 1.0, 4.0])
def test_exact_q3_interval_boundaries(n, L, beta):
    iv = certify_gains(paper_gains(beta=beta), n, L).exact_Q3_interval
    eps = 1e-6 * beta
    for edge, inward in ((iv.lo, +1), (iv.hi, -1)):
        assert _min_eig_q3(beta, edge + inward * eps, n, L) > 0
        assert _min_eig_q3(beta, edge - inward * eps, n, L) < 0


def test_admissible_beta_bar():
    assert admissible_beta_bar(1.0) == pytest.approx((-0.5, 0.5))
    assert admissible_beta_bar(2.0, 3, 1.2) == pytest.approx((-0.4, 0.2))  # (69) binds
    assert admissible_beta_bar(1.0, 3, 3.0) == pytest.approx((-0.5, 1.0))
    assert admissible_beta_bar(1.0, 2, 2.0) == pytest.approx((-1.0, 1.0))
    assert admissible_beta_bar(1.0, 2, 1.5) == pytest.approx((-0.5, 0.5))
    assert admissible_beta_bar(1.0, 2, 3.0) == pytest.approx((-1.0, 1.0))  # S_G ≻ 0 binds
    assert certify_gains(Gains()).admissible == Interval(-0.5, 0.5, True)


@given(beta=pos, r=st.floats(-1.5, 1.5), L=L_values, n=st.sampled_from([2, 3]))
def test_admissible_set_implies_g2_and_g3(beta, r, L, n):
    lo, hi = admissible_beta_bar(beta, n, L)
    bb = r * beta
    margin = 1e-9 * beta  # stay off the edges, where Q3's smallest eigenvalue is round-off
    assume(lo + margin < bb < hi - margin and abs(bb) > margin)
    cert = certify_gains(paper_gains(beta=beta, beta_bar=bb), n, L)
    assert cert.condition("G2").satisfied
    assert cert.condition("G3").satisfied
    assert cert.condition("G5").satisfied


# ---------------------------------------------------------------- G2 (Sylvester)

@given(mu=st.floats(-5, 5), mu_bar=st.floats(-5, 5), beta=st.floats(-5, 5),
       beta_bar=st.floats(-5, 5))
def test_sylvester_minors_match_numpy(mu, mu_bar, beta, beta_bar):
    g = Gains(mu=mu, mu_bar=mu_bar, beta_g=beta, beta_bar=beta_bar)
    for n in (2, 3):
        S = g.sync_matrix(n)
        with np.errstate(divide="ignore", invalid="ignore"):  # singular minors are fine
            dets = [np.linalg.det(S[:i, :i]) for i in range(1, n + 1)]
        np.testing.assert_allclose(sync_matrix_minors(g, n), dets, rtol=1e-9, atol=1e-9)


@settings(max_examples=300)
@given(mu=st.floats(-5, 5), mu_bar=st.floats(-5, 5), beta=st.floats(-5, 5),
       beta_bar=st.floats(-5, 5), n=st.sampled_from([2, 3]))
def test_g2_agrees_with_numpy_eigenvalues(mu, mu_bar, beta, beta_bar, n):
    g = Gains(mu=mu, mu_bar=mu_bar, beta_g=beta, beta_bar=beta_bar)
    lam = np.linalg.eigvalsh(g.sync_matrix(n))
    assume(abs(lam[0]) > 1e-9)  # stay off the boundary λ_min = 0
    cert = certify_gains(g, n)
    assert cert.condition("G2").satisfied is bool(lam[0] > 0)
    np.testing.assert_allclose(cert.S_G_eigenvalues, lam)


@given(beta=pos, r=ratio, n=st.sampled_from([2, 3]))
def test_sync_matrix_interval_is_g2_for_paper_gains(beta, r, n):
    bb = r * beta
    cert = certify_gains(paper_gains(beta=beta, beta_bar=bb), n)
    lo, hi = cert.S_G_interval.as_tuple()
    assume(min(abs(bb - lo), abs(bb - hi)) > 1e-9 * beta)
    assert cert.condition("G2").satisfied is (bb in cert.S_G_interval)


# ---------------------------------------------------------------- worked cases

def test_defaults_certify():
    cert = certify_gains(Gains())
    assert cert.verdict is True
    np.testing.assert_allclose(cert.S_G_eigenvalues, [0.4, 1.3, 1.3], atol=1e-12)
    np.testing.assert_allclose(cert.sync_rates, [0.4 / 3, 1.3 / 3, 1.3 / 3], atol=1e-12)
    assert cert.sync_rates[0] == pytest.approx(0.133, abs=5e-4)
    assert cert.sync_rates[-1] == pytest.approx(0.433, abs=5e-4)
    assert cert.omega_bar == pytest.approx(1 / 3, abs=1e-15)
    for name in ("G1", "G2", "G3", "G4", "G5"):
        assert cert.condition(name).satisfied is True, name
    assert cert.condition("G6").satisfied is None
    assert not cert.paper_interval_admits_unstable
    assert not cert.uncoupled
    assert cert.S_G.shape == (3, 3) and cert.Q3.shape == (6, 6)


def test_paper_interval_admits_indefinite_s_g():
    cert = certify_gains(paper_gains(beta_bar=-0.6), 3, 2.0)
    assert cert.in_paper_interval
    assert -0.6 in cert.paper_interval
    assert cert.condition("G5").satisfied is True
    assert cert.condition("G2").satisfied is False
    assert cert.S_G_eigenvalues[0] == pytest.approx(1.0 + 2 * -0.6)
    assert cert.condition("G3").satisfied is True  # Q3 ≻ 0 does not see the sign of λ(S_G)
    assert cert.paper_interval_admits_unstable is True
    assert any("not positive definite" in r and "diverges" in r for r in cert.reasons)
    assert cert.verdict is False


def test_paper_interval_admits_unstable_n2_large_L():
    cert = certify_gains(paper_gains(beta_bar=1.5), 2, 3.0)  # (−2, 2) admits it, |β̄| > β
    assert cert.paper_interval_admits_unstable and not cert.verdict


def test_uncoupled_is_stable_but_outside_paper_interval():
    cert = certify_gains(Gains().uncoupled())
    assert cert.uncoupled
    assert cert.condition("G2").satisfied and cert.condition("G3").satisfied
    assert cert.condition("G5").satisfied is False
    assert not cert.paper_interval_admits_unstable
    assert any("uncoupled" in r and "excludes 0" in r for r in cert.reasons)
    # the paper's ablation is certified on G3 instead of the printed interval
    assert cert.verdict is True
    assert any(r.startswith("certified: G1, G2, G3") for r in cert.reasons)
    assert certify_gains(Gains().uncoupled(), omega_peak=0.5).verdict is False
    assert certify_gains(Gains(mu=-1.0, mu_bar=0.0, beta_bar=0.0)).verdict is False


def test_g6_violation_names_both_numbers():
    cert = certify_gains(Gains(), omega_peak=0.5)
    g6 = cert.condition("G6")
    assert g6.satisfied is False
    assert cert.verdict is False
    assert any("0.5" in r and "0.333" in r for r in cert.reasons)


def test_g6_scenario_s1_passes():
    cert = certify_gains(Gains(), omega_peak=0.105)
    assert cert.condition("G6").satisfied is True
    assert cert.verdict is True


def test_g6_boundary_is_inclusive():
    cert = certify_gains(Gains(), omega_peak=Gains().omega_bar(3, 2.0))
    assert cert.condition("G6").satisfied is True


def test_n2_certificate():
    cert = certify_gains(Gains(), n=2)
    assert cert.n == 2 and cert.Q3.shape == (4, 4) and cert.S_G.shape == (2, 2)
    np.testing.assert_allclose(cert.S_G_eigenvalues, [0.7, 1.3])
    assert cert.omega_bar == pytest.approx(0.5)
    assert cert.verdict is True
    assert cert.paper_interval.as_tuple() == pytest.approx((-1.0, 1.0))


def test_g1_reads_per_robot_heading_gains():
    cert = certify_gains(Gains(k_q=(1.0, 2.0, 3.0)))
    assert cert.condition("G1").satisfied is True
    assert "3" in cert.condition("G1").detail
    with pytest.raises(ShapeError, match="k_q"):
        certify_gains(Gains(k_q=(1.0, 2.0, 3.0)), n=2)


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("L", [0.5, 1.0, 4.0, math.nan, math.inf])
def test_bad_L(L):
    with pytest.raises(RangeError, match=r"^L: .*\(1, 3\]"):
        certify_gains(Gains(), L=L)
    with pytest.raises(RangeError, match=r"^L: "):
        admissible_beta_bar(1.0, 3, L)


@pytest.mark.parametrize("omega_peak", [-1.0, math.nan, math.inf])
def test_bad_omega_peak(omega_peak):
    with pytest.raises(RangeError, match=r"^omega_peak: .*\[0, inf\)"):
        certify_gains(Gains(), omega_peak=omega_peak)


@pytest.mark.parametrize("n", [1, 0, 51, 2.5, True])
def test_bad_n(n):
    with pytest.raises(ShapeError, match=r"^n: expected an integer number of robots in "
                                         r"\[2, 50\]"):
        certify_gains(Gains(), n=n)
    with pytest.raises(ShapeError, match=r"^n: "):
        admissible_beta_bar(1.0, n)


def test_bad_beta_for_admissible():
    with pytest.raises(RangeError, match=r"^beta_g: .*\(0, inf\).*-1"):
        admissible_beta_bar(-1.0)


def test_bad_gains_type():
    with pytest.raises(TypeError, match="gains"):
        certify_gains({"k": 1.0})  # type: ignore[arg-type]


# ---------------------------------------------------------------- output

@pytest.mark.parametrize("kwargs", [{}, {"omega_peak": 0.5}, {"n": 2},
                                    {"gains": Gains(mu_bar=-0.6, beta_bar=-0.6)},
                                    {"gains": Gains(mu=2.0)}])
def test_summary_and_to_dict(kwargs):
    gains = kwargs.pop("gains", Gains())
    cert = certify_gains(gains, **kwargs)
    text = cert.summary()
    for name in ("G1", "G2", "G3", "G4", "G5", "G6"):
        assert name in text
    assert ("PASS" if cert.verdict else "FAIL") in text
    assert "verdict" in text
    d = cert.to_dict()
    back = json.loads(json.dumps(d, allow_nan=False))
    assert back == d
    assert back["verdict"] is cert.verdict
    assert [c["name"] for c in back["conditions"]] == [f"G{i}" for i in range(1, 9)]
    np.testing.assert_allclose(back["Q3"], cert.Q3)


def test_summary_marks():
    text = certify_gains(Gains(), omega_peak=0.5).summary()
    assert "✓ G1" in text and "✗ G6" in text
    assert "– G6" in certify_gains(Gains()).summary()


def test_certificate_is_frozen():
    cert = certify_gains(Gains())
    with pytest.raises(AttributeError):
        cert.verdict = False  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        cert.Q3[0, 0] = 1.0


# ---------------------------------------------------------------- n robots (formations §2.1)

N_ROBOTS = [2, 3, 4, 5, 8, 10, 20]


@pytest.mark.parametrize("n", N_ROBOTS)
def test_certificate_runs_for_n_robots(n):
    cert = certify_gains(Gains(), n, omega_peak=0.01, dt=0.02, mode="B", straight=0.0)
    assert cert.S_G.shape == (n, n) and cert.Q3.shape == (2 * n, 2 * n)
    assert len(cert.S_G_minors) == n and len(cert.conditions) == 8
    np.testing.assert_allclose(cert.S_G_eigenvalues, np.linalg.eigvalsh(cert.S_G), atol=1e-12)
    text = cert.summary()
    assert ("PASS" if cert.verdict else "FAIL") in text
    back = json.loads(json.dumps(cert.to_dict(), allow_nan=False))
    assert back["n"] == n and back["coupling"] == "paper"
    if n > 3:
        assert "S_G ≻ 0 (eigenvalues)" in text and f"((70) for n = {n})" in text


@pytest.mark.parametrize("n", [4, 5, 8, 10, 20])
@pytest.mark.parametrize("L", [1.3, 2.0, 3.0])
def test_generalized_70_is_q3_for_the_uniform_s_g(n, L):
    beta = 1.7
    iv = certify_gains(paper_gains(beta=beta), n, L).paper_interval
    lo = max(-(L - 1) * beta, -(L + 1) * beta / (n - 1))
    assert iv.as_tuple() == pytest.approx((lo, (L - 1) * beta / (n - 1)), rel=1e-14)
    assert iv.excludes_zero
    exact = certify_gains(paper_gains(beta=beta), n, L).exact_Q3_interval
    assert exact.as_tuple() == pytest.approx(iv.as_tuple()) and not exact.excludes_zero
    eps = 1e-6 * beta
    for edge, inward in ((iv.lo, +1), (iv.hi, -1)):
        assert _min_eig_q3(beta, edge + inward * eps, n, L) > 0
        assert _min_eig_q3(beta, edge - inward * eps, n, L) < 0


def test_generalized_70_reduces_to_70_and_n2_is_unchanged():
    c3 = certify_gains(paper_gains(), 3, 2.0)
    assert c3.paper_interval == Interval(-1.0, 0.5, True)  # (70)
    # the generic formula of formations §2.1 at n = 3, L = 2
    n, L, b = 3, 2.0, 1.0
    assert (max(-(L - 1) * b, -(L + 1) * b / (n - 1)), (L - 1) * b / (n - 1)) == (-1.0, 0.5)
    c2 = certify_gains(paper_gains(), 2, 2.0)
    assert c2.paper_interval == Interval(-1.0, 1.0, False)
    assert c2.S_G_interval == Interval(-1.0, 1.0)


@pytest.mark.parametrize("n", [4, 5, 8, 10, 20])
def test_uniform_s_g_interval_and_eigenvalues(n):
    beta = 1.0
    cert = certify_gains(paper_gains(beta=beta, beta_bar=-0.05), n)
    assert cert.S_G_interval == Interval(-beta / (n - 1), beta)
    lam = np.linalg.eigvalsh(cert.S_G)
    np.testing.assert_allclose(lam, np.sort([beta + 0.05] * (n - 1) + [beta - (n - 1) * 0.05]))
    np.testing.assert_allclose(cert.paper_eigenvalues, cert.Q3_eigenvalues, atol=1e-12)
    # just below −β/(n−1) the uniform S_G is indefinite: G2 fails, whatever (70) says
    bad = certify_gains(paper_gains(beta=beta, beta_bar=-1.01 / (n - 1)), n)
    assert bad.condition("G2").satisfied is False and bad.verdict is False
    assert admissible_beta_bar(beta, n) == pytest.approx(
        (max(-beta / (n - 1), cert.paper_interval.lo), cert.paper_interval.hi))



@pytest.mark.parametrize("n", [3, 4, 6, 10])
def test_paper_interval_admits_an_indefinite_band_for_n_robots(n):
    # (70) generalized starts at max(−(L−1)β, −(L+1)β/(n−1)) but S_G ≻ 0 needs β̄ > −β/(n−1):
    # the band between them passes G5 and diverges (docs/results.md, the exact test)
    L, beta = 2.0, 1.0
    lo = max(-(L - 1) * beta, -(L + 1) * beta / (n - 1))
    edge = -beta / (n - 1)
    mid = certify_gains(paper_gains(beta=beta, beta_bar=0.5 * (lo + edge)), n, L)
    assert mid.in_paper_interval and mid.condition("G5").satisfied is True
    assert mid.condition("G2").satisfied is False and mid.verdict is False
    assert mid.paper_interval_admits_unstable is True
    inside = certify_gains(paper_gains(beta=beta, beta_bar=0.5 * edge), n, L)
    assert inside.condition("G2").satisfied is True and inside.verdict is True
    if n == 6:  # the spec's μ̄ = β̄ = −0.3, unscaled, lies in that band
        assert lo < -0.3 <= edge and lo == pytest.approx(-0.6) and edge == pytest.approx(-0.2)

@settings(max_examples=60)
@given(n=st.integers(4, 12), mu=st.floats(-3, 3), mu_bar=st.floats(-2, 2),
       beta=st.floats(-3, 3), beta_bar=st.floats(-2, 2))
def test_g2_by_eigenvalues_for_n_robots(n, mu, mu_bar, beta, beta_bar):
    g = Gains(mu=mu, mu_bar=mu_bar, beta_g=beta, beta_bar=beta_bar)
    lam = np.linalg.eigvalsh(g.sync_matrix(n))
    assume(abs(lam[0]) > 1e-9)
    cert = certify_gains(g, n)
    assert cert.condition("G2").satisfied is bool(lam[0] > 0)
    S = g.sync_matrix(n)
    np.testing.assert_allclose(cert.S_G_minors, [np.linalg.det(S[:i, :i])
                                                 for i in range(1, n + 1)], atol=1e-9)
    # Q3's eigenvalues are ω̄ ± (k/(2n))·λ(S_G) for any n (G3)
    w, c = cert.omega_bar, g.k / (2 * n)
    np.testing.assert_allclose(cert.Q3_eigenvalues, np.sort(np.r_[w + c * lam, w - c * lam]),
                               atol=1e-9)


def test_explicit_graph_s_g_falls_back_to_q3():
    from clustersync.gains import graph_sync_matrix

    S = graph_sync_matrix(6, 1.0, "ring", 0.3)
    g = Gains(S_G=S)
    cert = certify_gains(g, 6, omega_peak=0.01, dt=0.02)
    assert cert.coupling == "matrix" and cert.paper_eigenvalues is None
    assert cert.condition("G4").satisfied is None  # not applicable (–), not failed (✗)
    assert cert.condition("G4").mark == "–"
    assert "explicit S_G" in cert.condition("G4").detail
    assert "and an explicit S_G is not of that form" in cert.summary()
    assert cert.condition("G5").satisfied is cert.condition("G3").satisfied
    assert cert.condition("G2").satisfied is True  # diagonally dominant
    assert cert.verdict is cert.condition("G3").satisfied
    assert any(r.startswith("choice beyond the paper") and "explicit" in r
               for r in cert.reasons)
    text = cert.summary()
    assert "S_G explicit 6 × 6" in text and "S_G ≻ 0 (eigenvalues)" in text
    json.dumps(cert.to_dict(), allow_nan=False)
    # a diagonal explicit S_G is the uncoupled ablation
    diag = certify_gains(Gains(S_G=np.eye(4)), 4)
    assert diag.uncoupled and any("S_G diagonal" in r for r in diag.reasons)
    # an indefinite explicit S_G fails G2
    bad = certify_gains(Gains(S_G=graph_sync_matrix(4, 1.0, "complete", 0.6)), 4)
    assert bad.condition("G2").satisfied is False and not bad.verdict
    with pytest.raises(ShapeError, match="S_G"):
        certify_gains(g, 5)


def test_explicit_s_g_at_n3_uses_its_own_minors():
    S = np.array([[2.0, -0.5, 0.1], [-0.5, 1.0, -0.2], [0.1, -0.2, 1.5]])
    cert = certify_gains(Gains(S_G=S), 3)
    np.testing.assert_allclose(cert.S_G_minors,
                               [np.linalg.det(S[:i, :i]) for i in (1, 2, 3)])
    assert "λ_min(S_G)" in cert.condition("G2").detail


def test_n3_summary_unchanged_by_the_generalization():
    text = certify_gains(Gains(), omega_peak=0.105).summary()
    assert "✓ G2  S_G ≻ 0 (Sylvester): μ = 1 > 0, μβ − μ̄² = 0.91 > 0" in text
    assert "paper (70) (-1, 0) ∪ (0, 0.5)" in text
    assert "μ = 1, μ̄ = -0.3, β = 1, β̄ = -0.3" in text
