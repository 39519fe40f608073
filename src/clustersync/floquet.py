"""The exact stability certificate for periodic references: Floquet multipliers (formations §2.2).

Mode B after the heading transient is the periodic linear system
ė = −(k/n) N(t)(S_G ⊗ I₂) e of :mod:`clustersync.ltv` (e robot-major, (2n,), m). Its
monodromy Φ over one period T_p of the reference (:mod:`clustersync.period`) decides
stability exactly: ρ(Φ) < 1 ⟺ exponential stability, with rate −ln ρ(Φ)/T_p (1/s). The
paper's Lyapunov argument (Appendix B, ``controller.md`` §2.12) is not a proof; this is.

:func:`floquet_certificate` uses the sampled monodromy when the control period is known (it
is the loop that runs, G8 included), else the continuous one. Verdicts: ``PASS`` (ρ < 1),
``FAIL`` (ρ > 1), ``UNDAMPED`` (ρ = 1: N constant on a straight line, the lateral error never
decays), ``NOT PERIODIC`` (no common period of the reference's frequencies).

**The exact rate is not monotone in k** (formations §2.2). In the common-heading case
(Lemma 1, all q_id equal, constant ω_d) each eigenvalue λ of S_G gives a mode
s² + c s + ω_d² with c = kλ/n; an overdamped mode (c > 2ω_d) has its slow root
≈ −ω_d²/c, so more gain makes the lateral error slower. :func:`floquet_certificate`
reports the closed-form mode rates (:func:`common_heading_rates`), the critical-damping
gain 2ω_d n/λ_max, and the rate-optimal k found by a scalar search over the *Floquet* rate
(a log-spaced grid, then a golden-section refinement), which holds for any periodic
reference, not only Lemma 1. It warns when the chosen k is more than twice that optimum.
:func:`envelope_rate` fits the rate of a simulated error, to compare.

For modes A and C, and with saturation, :func:`clustersync.monodromy.numerical_monodromy`
estimates the monodromy of the full closed loop through the engine.

The period and monodromy functions of :mod:`clustersync.period` and :mod:`clustersync.ltv`
are re-exported here, so ``clustersync.floquet`` is the one entry point of the exact test.

Layer: core math, above :mod:`clustersync.ltv` (no engine, no scenario).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._format import fmt, fmt_complex, frozen, plain
from ._validate import positive
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError
from .gains import K_MAX, Gains, check_robot_count
from .ltv import (
    _continuous_rho,
    _expm,
    _log_rho,
    _magnus_parts,
    _sampled_parts,
    _sampled_rho,
    _sorted_multipliers,
    _steps,
    continuous_monodromy,
    ltv_matrices,
    sampled_monodromy,
)
from .period import (
    PeriodInfo,
    _check_traj,
    _headings,
    _positive_int,
    control_horizon,
    detect_period,
)
from .trajectories import ClusterTrajectory

__all__ = [
    "FloquetResult",
    "PeriodInfo",
    "common_heading_rates",
    "continuous_monodromy",
    "control_horizon",
    "detect_period",
    "envelope_rate",
    "floquet_certificate",
    "ltv_matrices",
    "sampled_monodromy",
]

#: Verdicts of :class:`FloquetResult`.
VERDICTS = ("PASS", "FAIL", "UNDAMPED", "NOT PERIODIC")
#: |ρ − 1| below which the multipliers count as on the unit circle (undamped).
UNIT_TOL = 1e-9


# ---------------------------------------------------------------------------------------
# the common-heading (Lemma 1) closed form


def common_heading_rates(k: float | np.ndarray, lam: np.ndarray, n: int, omega_d: float
                         ) -> np.ndarray:
    """Decay rates of the Lemma-1 modes s² + c s + ω_d², c = kλ/n (formations §2.2).

    Parameters
    ----------
    k : float or ndarray, shape (K,)
        Inner gain(s) (1/s).
    lam : array_like, shape (n,)
        Eigenvalues of S_G (dimensionless).
    n : int
        Robot count.
    omega_d : float
        Common turn rate of the reference (rad/s).

    Returns
    -------
    ndarray, shape (n,) or (K, n)
        −max Re(s) per eigenvalue (1/s): c/2 when underdamped (c ≤ 2|ω_d|), c/2 −
        √(c²/4 − ω_d²) when overdamped; negative for an unstable mode (λ < 0).
    """
    c = np.multiply.outer(np.asarray(k, dtype=np.float64), np.asarray(lam, dtype=np.float64))
    c = c / check_robot_count(n)
    disc = np.sqrt((0.25 * c * c - float(omega_d) ** 2).astype(np.complex128))
    return -np.maximum((-0.5 * c + disc).real, (-0.5 * c - disc).real)


# ---------------------------------------------------------------------------------------
# the certificate


@dataclass(frozen=True, eq=False)
class FloquetResult:
    """The exact (Floquet) certificate of mode B for one reference and gain set.

    Attributes
    ----------
    n : int
        Robot count.
    k : float
        Inner gain (1/s).
    dt : float or None
        Control period (s) of the sampled monodromy; None if only the continuous one.
    verdict : str
        ``"PASS"`` (ρ < 1), ``"FAIL"`` (ρ > 1), ``"UNDAMPED"`` (ρ = 1 within 1e-9, e.g. a
        straight line) or ``"NOT PERIODIC"``.
    basis : str
        ``"sampled"`` or ``"continuous"``: the monodromy behind ``rho`` and the verdict;
        ``"none"`` when not periodic.
    period : float or None
        Reference period T_p (s); None when not periodic or N is constant.
    horizon : float or None
        Length (s) of the horizon behind ``multipliers``: T_p, a multiple m·T_p of it for
        the sampled basis (so that it is an integer number of control steps), or 1 s when N
        is constant.
    multipliers : ndarray of complex, shape (2n,)
        Floquet multipliers of the basis over ``horizon``, by modulus descending; empty when
        not periodic.
    rho : float
        ρ(Φ), the largest modulus (dimensionless); nan when not periodic.
    rate : float
        −ln ρ / horizon (1/s): the exact exponential convergence rate of the slowest mode.
    time_constant : float
        1/rate (s); inf when rate ≤ 0.
    multipliers_continuous : ndarray of complex, shape (2n,)
        Multipliers of the continuous monodromy over one period T_p.
    rho_continuous, rate_continuous : float
        ρ and rate (1/s) of the continuous monodromy.
    steps : int
        Magnus steps of the continuous monodromy per period.
    control_steps : int or None
        Control steps in the sampled horizon.
    common_heading : bool
        All robots share one reference heading (Lemma 1).
    omega_d : float or None
        The constant common turn rate (rad/s) when there is one.
    S_G_eigenvalues : ndarray, shape (n,)
        Ascending.
    mode_rates : ndarray of shape (n,), or None
        Closed-form rates of the Lemma-1 modes, one per eigenvalue of S_G (1/s).
    k_critical : float or None
        2|ω_d|·n/λ_max(S_G) (1/s): critical damping of the fastest-coupled mode, the closed
        form's estimate of the best gain.
    k_opt : float or None
        Rate-optimal k (1/s), from a scalar search over the Floquet rate of the basis
        (log grid over [k_ref/100, 100·k_ref] ∩ (0, 1000], then golden section).
    rate_opt : float or None
        The rate (1/s) at ``k_opt``.
    k_opt_method : str
        How ``k_opt`` was found.
    warnings : tuple of str
        E.g. k far above the optimum, or a time constant longer than the run.
    reason : str
        Why the verdict is what it is.
    """

    n: int
    k: float
    dt: float | None
    verdict: str
    basis: str
    period: float | None
    horizon: float | None
    multipliers: np.ndarray
    rho: float
    rate: float
    time_constant: float
    multipliers_continuous: np.ndarray
    rho_continuous: float
    rate_continuous: float
    steps: int
    control_steps: int | None
    common_heading: bool
    omega_d: float | None
    S_G_eigenvalues: np.ndarray
    mode_rates: np.ndarray | None
    k_critical: float | None
    k_opt: float | None
    rate_opt: float | None
    k_opt_method: str
    warnings: tuple[str, ...]
    reason: str

    @property
    def passed(self) -> bool:
        """Whether the verdict is ``"PASS"``."""
        return self.verdict == "PASS"

    def summary(self) -> str:
        """A readable multi-line block of the certificate.

        Returns
        -------
        str
        """
        head = (f"Floquet certificate (mode B, exact; formations §2.2): n = {self.n}, "
                f"k = {fmt(self.k)} 1/s")
        if self.verdict == "NOT PERIODIC":
            return "\n".join([head, f"  verdict: NOT PERIODIC — {self.reason}",
                              *[f"  - {w}" for w in self.warnings]])
        per = ("N constant (no period; 1 s horizon)" if self.period is None else
               f"period T_p = {fmt(self.period)} s")
        basis = (f"sampled at {fmt(1 / self.dt)} Hz, {self.control_steps} control steps over "
                 f"{fmt(self.horizon)} s" if self.basis == "sampled" else
                 f"continuous, {self.steps} Magnus steps")
        lines = [head + f", {per}",
                 f"  multipliers {', '.join(fmt_complex(z) for z in self.multipliers)}  ({basis})",
                 f"  |multipliers| {', '.join(fmt(abs(z)) for z in self.multipliers)}",
                 f"  ρ(Φ) = {fmt(self.rho)}, rate = {fmt(self.rate)} 1/s, time constant "
                 f"{fmt(self.time_constant)} s"
                 + ("" if self.basis != "sampled" else
                    f"  (continuous: ρ = {fmt(self.rho_continuous)} per "
                    f"{'T_p' if self.period is not None else '1 s'}, rate "
                    f"{fmt(self.rate_continuous)} 1/s)")]
        if self.mode_rates is not None:
            lines.append(f"  common heading (Lemma 1), ω_d = {fmt(self.omega_d)} rad/s: modes "
                         f"s² + (kλ/n)s + ω_d² for λ(S_G) = "
                         f"[{', '.join(fmt(x) for x in self.S_G_eigenvalues)}], rates "
                         f"[{', '.join(fmt(x) for x in self.mode_rates)}] 1/s")
        elif self.common_heading and self.period is not None:
            lines.append("  common heading (Lemma 1) with a varying ω_d: no closed form")
        if self.k_opt is not None:
            tau = math.inf if not self.rate_opt or self.rate_opt <= 0 else 1 / self.rate_opt
            crit = ("" if self.k_critical is None else
                    f"; critical damping of λ_max: k = {fmt(self.k_critical)} 1/s")
            lines.append(f"  rate-optimal k = {fmt(self.k_opt)} 1/s ({self.k_opt_method}), "
                         f"rate {fmt(self.rate_opt)} 1/s (τ = {fmt(tau)} s){crit}")
        lines.append(f"  verdict: {self.verdict} — {self.reason}")
        lines += [f"  - {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The certificate as JSON-serialisable plain types.

        Complex multipliers become [re, im] pairs; inf and nan become the strings
        ``"inf"`` and ``"nan"`` (strict JSON has neither).

        Returns
        -------
        dict
        """
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}


def _golden_max(fun, lo: float, hi: float, tol: float = 1e-4, iters: int = 60
                ) -> tuple[float, float]:
    """Maximise a unimodal scalar function on [lo, hi] (golden section); (argmax, max)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iters):
        if b - a < tol:
            break
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = fun(d)
    return (c, fc) if fc >= fd else (d, fd)


def floquet_certificate(traj: ClusterTrajectory, gains: Gains, n: int | None = None,
                        dt: float | None = None, *, v_min: float = DEFAULTS["v_min"],
                        duration: float | None = None, optimize: bool = True,
                        steps: int | None = None) -> FloquetResult:
    """The exact certificate of mode B for a periodic reference (formations §2.2).

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory; mode B tracks IK(c_d(t)) with analytic headings.
    gains : Gains
        k and S_G (paper pattern or explicit).
    n : int, optional
        Robot count; default the trajectory's.
    dt : float, optional
        Control period (s), > 0. With it the verdict uses the sampled monodromy (the loop
        that runs, including G8); without it, the continuous one.
    v_min : float
        Speed (m/s) below which a reference heading is held (the controller's ``v_min``).
    duration : float, optional
        Length of the planned run (s): warns when the time constant exceeds a third of it
        (the error will not have converged by the end).
    optimize : bool
        Search the rate-optimal k (costs ~50 monodromies; a fraction of a second for n = 3).
    steps : int, optional
        Magnus steps per period of the continuous monodromy (default: automatic).

    Returns
    -------
    FloquetResult

    Raises
    ------
    RangeError
        A bad ``dt``, ``v_min``, ``duration`` or ``steps``, or ``traj`` not a
        ClusterTrajectory.
    ShapeError
        ``n`` disagrees with the trajectory, or an explicit S_G is not n × n.

    Notes
    -----
    The LTV model holds after the heading transient (q_i = q_id, the heading errors decay
    as exp(−k_q t) independently) and without saturation. Modes A and C, and saturated
    loops, need :func:`clustersync.monodromy.numerical_monodromy`.
    """
    if not isinstance(gains, Gains):
        raise RangeError(f"gains: expected a clustersync.gains.Gains, got "
                         f"{type(gains).__name__}")
    n = _check_traj(traj, n)
    v_min = positive(v_min, "v_min")
    if dt is not None:
        dt = positive(dt, "dt")
    if duration is not None:
        duration = positive(duration, "duration")
    if steps is not None:
        steps = _positive_int(steps, "steps")
    S = gains.sync_matrix(n)
    lam = np.linalg.eigvalsh(S)
    k = gains.k
    info = detect_period(traj, v_min=v_min)
    empty = frozen(np.zeros(0, dtype=np.complex128))
    common = dict(n=n, k=k, dt=dt, S_G_eigenvalues=frozen(lam))
    if info.period is None and not info.constant:
        return FloquetResult(**common, verdict="NOT PERIODIC", basis="none", period=None,
                             horizon=None, multipliers=empty, rho=math.nan, rate=math.nan,
                             time_constant=math.nan, multipliers_continuous=empty,
                             rho_continuous=math.nan, rate_continuous=math.nan, steps=0,
                             control_steps=None, common_heading=False, omega_d=None,
                             mode_rates=None, k_critical=None, k_opt=None, rate_opt=None,
                             k_opt_method="", warnings=(),
                             reason=f"no period found ({info.reason}); the exact test needs "
                                    "a periodic reference")
    if info.constant:  # straight line: N constant, Φ = exp(A·1 s)
        q, _ = _headings(traj, np.zeros(1), v_min)
        Phi = _expm(ltv_matrices(S, k, q))[0]
        mult = frozen(_sorted_multipliers(Phi))
        rho = float(np.abs(mult).max())
        if dt is not None:
            Ms = np.linalg.matrix_power(np.eye(2 * n) - k * _sampled_parts(
                traj, S, dt, 1, v_min)[0], max(1, round(1.0 / dt)))
            mult_s = frozen(_sorted_multipliers(Ms))
        return FloquetResult(
            **common, verdict="UNDAMPED", basis="sampled" if dt is not None else "continuous",
            period=None, horizon=1.0, multipliers=mult if dt is None else mult_s,
            rho=rho if dt is None else float(np.abs(mult_s).max()), rate=0.0,
            time_constant=math.inf, multipliers_continuous=mult, rho_continuous=rho,
            rate_continuous=0.0, steps=1, control_steps=None if dt is None else
            max(1, round(1.0 / dt)), common_heading=True, omega_d=0.0, mode_rates=None,
            k_critical=None, k_opt=None, rate_opt=None, k_opt_method="",
            warnings=(), reason="the reference does not turn (N constant): ρ(Φ) = 1, the "
            "lateral error is undamped (Lemma 1 needs ω_d ≠ 0; use mode A or a turning "
            "reference)")
    T = info.period
    t_probe = np.linspace(0.0, T, 513)
    qp, wp = _headings(traj, t_probe, v_min)
    omega_max = float(np.abs(wp).max())
    st_c = steps if steps is not None else _steps(T, k, S, omega_max)
    X, Y = _magnus_parts(traj, S, T, st_c, v_min)
    Phi_c = _continuous_rho(X, Y, [k])[0]
    mult_c = frozen(_sorted_multipliers(Phi_c))
    lr_c = _log_rho(Phi_c)
    rho_c = math.exp(lr_c) if lr_c < 700.0 else math.inf
    rate_c = -lr_c / T
    warnings: list[str] = []
    if dt is not None:
        _, P, exact = control_horizon(T, dt)
        if not exact:
            warnings.append(f"the period {fmt(T)} s is not a whole number of control steps "
                            f"({fmt(T / dt)}): the sampled horizon is rounded to {P} steps")
        B = _sampled_parts(traj, S, dt, P, v_min)
        Phi = _sampled_rho(B, [k])[0]
        mult = frozen(_sorted_multipliers(Phi))
        horizon = P * dt
        basis = "sampled"
        lr = _log_rho(Phi)

        def rate_of(ks):
            return [-_log_rho(M) / horizon for M in _sampled_rho(B, ks)]
    else:
        P, horizon, basis, mult, lr = None, T, "continuous", mult_c, lr_c

        def rate_of(ks):
            out = []
            for kk in ks:
                sc = _steps(T, kk, S, omega_max)
                Xk, Yk = (X, Y) if sc == st_c else _magnus_parts(traj, S, T, sc, v_min)
                out.append(-_log_rho(_continuous_rho(Xk, Yk, [kk])[0]) / T)
            return out
    rho = math.exp(lr) if lr < 700.0 else math.inf
    rate = -lr / horizon
    tau = 1.0 / rate if rate > 0 else math.inf

    spread = float(np.abs(np.sin(qp - qp[:, :1])).max())
    common_h = spread < 1e-9
    w_common = wp[:, 0]
    constant_w = common_h and float(np.ptp(w_common)) <= 1e-9 * max(1.0, abs(w_common[0]))
    omega_d = float(w_common.mean()) if constant_w else None
    mode_rates = (frozen(common_heading_rates(k, lam, n, omega_d)) if omega_d is not None
                  else None)
    w_rms = float(np.sqrt(np.mean(wp**2)))
    k_crit = (2 * abs(omega_d) * n / lam[-1] if omega_d is not None and lam[-1] > 0 else
              None)

    k_opt = rate_opt = None
    method = ""
    if optimize and lam[-1] > 0:
        k_ref = 2 * w_rms * n / lam[-1] if w_rms > 0 else k
        lo, hi = max(k_ref / 100.0, 1e-6), min(100.0 * k_ref, K_MAX)
        if dt is not None:  # beyond G8 the sampled loop diverges: no need to search there
            hi = min(hi, 2.0 * n / (dt * lam[-1]))
        grid = np.geomspace(lo, hi, 33)
        r = np.array(rate_of(grid))
        i = int(np.argmax(r))
        la, lb = math.log(grid[max(0, i - 1)]), math.log(grid[min(len(grid) - 1, i + 1)])
        lk, best = _golden_max(lambda x: rate_of([math.exp(x)])[0], la, lb)
        if best < r[i]:
            lk, best = math.log(grid[i]), float(r[i])
        k_opt, rate_opt = math.exp(lk), float(best)
        method = f"golden-section search over the {basis} Floquet rate"
        if i in (0, len(grid) - 1):
            method += " (at the edge of the searched range)"
        if k > 2.0 * k_opt and rate_opt > 0:
            warnings.append(f"k = {fmt(k)} 1/s is {fmt(k / k_opt)}× the rate-optimal k = "
                            f"{fmt(k_opt)} 1/s: the slowest error mode decays at "
                            f"{fmt(rate)} 1/s (τ = {fmt(tau)} s) instead of {fmt(rate_opt)} 1/s "
                            f"(τ = {fmt(1 / rate_opt)} s); beyond critical damping more gain "
                            "makes the lateral error slower (formations §2.2)")
    if rho < 1.0 - UNIT_TOL:
        verdict = "PASS"
        reason = (f"ρ(Φ) = {fmt(rho)} < 1: exponentially stable, rate {fmt(rate)} 1/s "
                  f"(τ = {fmt(tau)} s)")
        if duration is not None and tau > duration / 3.0:
            warnings.append(f"τ = {fmt(tau)} s is more than a third of the {fmt(duration)} s "
                            f"run: the error shrinks only by a factor "
                            f"{fmt(math.exp(-duration / tau))} over it (not converged)")
    elif rho <= 1.0 + UNIT_TOL:
        verdict = "UNDAMPED"
        reason = f"ρ(Φ) = {fmt(rho)} = 1: some error mode is undamped"
    else:
        verdict = "FAIL"
        reason = f"ρ(Φ) = {fmt(rho)} > 1: the tracking error grows, rate {fmt(rate)} 1/s"
        if dt is not None and rho_c < 1.0:
            reason += (f" at the control rate (the continuous loop has ρ = {fmt(rho_c)}: the "
                       f"sampling destabilises it, cf. G8)")
    return FloquetResult(
        **common, verdict=verdict, basis=basis, period=T, horizon=horizon, multipliers=mult,
        rho=rho, rate=rate, time_constant=tau, multipliers_continuous=mult_c,
        rho_continuous=rho_c, rate_continuous=rate_c, steps=st_c, control_steps=P,
        common_heading=common_h, omega_d=omega_d, mode_rates=mode_rates, k_critical=k_crit,
        k_opt=k_opt, rate_opt=rate_opt, k_opt_method=method, warnings=tuple(warnings),
        reason=reason)


# ---------------------------------------------------------------------------------------
# fitting a rate from a simulation


def envelope_rate(t: np.ndarray, error: np.ndarray, window: float, t_start: float,
                  t_end: float) -> float:
    """Exponential decay rate of a signal's envelope, fitted by least squares.

    The envelope is the maximum of ``error`` over consecutive windows of length
    ``window`` inside [t_start, t_end]; the rate is minus the slope of log(envelope)
    against the window centres.

    Parameters
    ----------
    t : array_like, shape (T,)
        Times (s), increasing.
    error : array_like, shape (T,)
        A non-negative error signal, e.g. the tracking error norm (m).
    window : float
        Envelope window (s), > 0; one reference period for a periodic loop.
    t_start, t_end : float
        Fitted interval (s), after the transient and before the round-off floor.

    Returns
    -------
    float
        The rate (1/s); positive for a decaying signal.

    Raises
    ------
    ShapeError
        Mismatched shapes.
    RangeError
        Fewer than 3 windows in the interval, or a non-positive envelope.
    """
    t = np.asarray(t, dtype=np.float64)
    e = np.asarray(error, dtype=np.float64)
    if t.shape != e.shape or t.ndim != 1:
        raise ShapeError(f"t, error: expected equal 1-d shapes, got {t.shape} and {e.shape}")
    window = positive(window, "window")
    edges = np.arange(t_start, t_end - window * 0.999, window)
    if edges.size < 3:
        raise RangeError(f"t_start, t_end: expected at least 3 windows of {window:g} s in "
                         f"[{t_start:g}, {t_end:g}] s")
    idx = np.searchsorted(t, np.r_[edges, edges[-1] + window])
    env = np.array([e[a:b].max(initial=0.0) for a, b in itertools.pairwise(idx)])
    if not np.all(env > 0):
        raise RangeError("error: the envelope reaches 0 in the fitted interval")
    slope = np.polyfit(edges + 0.5 * window, np.log(env), 1)[0]
    return float(-slope)
