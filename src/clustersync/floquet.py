"""The exact stability certificate for periodic references: Floquet multipliers (formations §2.2).

Mode B after the heading transient (q_i = q_id) is a linear time-varying system in the
tracking errors e = (e_x1, e_y1, e_x2, e_y2, …) (robot-major, shape (2n,)):

    ė = −(k/n) N(t) (S_G ⊗ I₂) e,   N(t) = blockdiag(n_1 n_1ᵀ, …, n_n n_nᵀ),

with n_i(t) = (cos q_id, sin q_id). Block (i, j) of the system matrix is
−(k/n)·S_G[i, j]·n_i n_iᵀ. If the reference is T_p-periodic, so is N, and the monodromy
matrix Φ (the state-transition matrix over one period) decides stability exactly:
ρ(Φ) < 1 ⟺ exponential stability, with rate −ln ρ(Φ)/T_p (1/s). The paper's Lyapunov
argument (Appendix B, ``controller.md`` §2.12) is not a proof; this is.

Two monodromies are computed:

* **continuous** (:func:`continuous_monodromy`): the product of per-step exponentials of the
  fourth-order Magnus expansion (two Gauss points per step, Ω = h/2·(A₁ + A₂) +
  (√3/12)·h²·[A₂, A₁]) [D]. It is exact when N is constant (a straight line gives ρ = 1 to
  round-off), unconditionally stable for stiff gains (an explicit Runge–Kutta scheme is
  not), and fourth-order accurate: halving the step changes ρ by ~1/16 of the error (tested).
* **sampled** (:func:`sampled_monodromy`): the product of the exact per-step maps of the
  loop that runs at control period T under zero-order hold. With the heading on its
  reference, robot i moves along an arc, so over one step
  e ← e − (k/n)·W (S_G ⊗ I₂) e with W = blockdiag(w_i n_iᵀ) and
  w_i = ∫₀ᵀ (cos(q_id + ω_id s), sin(q_id + ω_id s)) ds. This is exact for the unicycle
  plant of the engine (linearised on the orbit) and contains condition G8.

The verdict uses the sampled monodromy when the control period is known (it is the loop
that runs), else the continuous one. Verdicts: ``PASS`` (ρ < 1), ``FAIL`` (ρ > 1),
``UNDAMPED`` (ρ = 1: N constant on a straight line, the lateral error never decays),
``NOT PERIODIC`` (no common period of the reference's frequencies).

**The exact rate is not monotone in k** (formations §2.2). In the common-heading case
(Lemma 1, all q_id equal, constant ω_d) each eigenvalue λ of S_G gives a mode
s² + c s + ω_d² with c = kλ/n; an overdamped mode (c > 2ω_d) has its slow root
≈ −ω_d²/c, so more gain makes the lateral error slower. :func:`floquet_certificate`
reports the closed-form mode rates, the critical-damping gain 2ω_d n/λ_max, and the
rate-optimal k found by a scalar search over the *Floquet* rate (a log-spaced grid, then a
golden-section refinement), which holds for any periodic reference, not only Lemma 1. It
warns when the chosen k is more than twice that optimum.

For modes A and C, and with saturation, :func:`numerical_monodromy` estimates the
monodromy of the full closed loop: every state coordinate on the converged orbit is
perturbed by ±ε, all 2·dim copies (and one unperturbed) run as one batch through the
compiled engine (:func:`clustersync.engine.advance_serial`) for one period, and the
central-difference Jacobian of the period map gives the multipliers.

Layer: a driver, beside :mod:`clustersync.sim` (the numerical monodromy runs the engine).
No scipy: the batched matrix exponential is a scaled-and-squared Taylor series.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields, is_dataclass, replace
from fractions import Fraction
from typing import Any

import numpy as np

from ._validate import positive
from .angles import wrap_angle
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError
from .gains import K_MAX, Gains, check_robot_count
from .trajectories import ClusterTrajectory, robot_references

__all__ = [
    "FloquetResult",
    "NumericalMonodromy",
    "PeriodInfo",
    "common_heading_rates",
    "continuous_monodromy",
    "control_horizon",
    "detect_period",
    "envelope_rate",
    "floquet_certificate",
    "ltv_matrices",
    "numerical_monodromy",
    "sampled_monodromy",
]

#: Verdicts of :class:`FloquetResult`.
VERDICTS = ("PASS", "FAIL", "UNDAMPED", "NOT PERIODIC")
#: |ρ − 1| below which the multipliers count as on the unit circle (undamped).
UNIT_TOL = 1e-9
#: Longest period (s) accepted as a period of the reference: beyond it the frequencies are
#: treated as incommensurate (a period of days is no use for a certificate).
MAX_PERIOD = 1e5
#: Largest denominator of the frequency ratios tried when looking for a common period.
MAX_DENOMINATOR = 1000
#: Largest multiple of the period tried to make it an integer number of control steps.
MAX_PERIOD_MULTIPLE = 64
#: Upper bound of h·max(‖A‖, |ω_id|) per Magnus step of the continuous monodromy.
_STEP_SCALE = 0.05
_MIN_STEPS = 512
_MAX_STEPS = 20_000
#: Floats per chunk of the batched products (keeps memory ~100 MB whatever n and k).
_CHUNK_FLOATS = 4_000_000
_SQRT3 = math.sqrt(3.0)


def _f(x: float) -> str:
    return f"{x:.4g}"


def _fc(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return _f(z.real)
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '−'}{abs(z.imag):.4g}j"


def _plain(value: Any) -> Any:
    """JSON-able plain types; complex numbers become [re, im]."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, complex | np.complexfloating):
        return [_plain(float(value.real)), _plain(float(value.imag))]
    if isinstance(value, float | np.floating):
        x = float(value)
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.ndim else _plain(value.item())
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    raise TypeError(f"cannot convert {type(value).__name__} to a plain type")


def _frozen(a, dtype=None) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _sorted_multipliers(M: np.ndarray | tuple[np.ndarray, float]) -> np.ndarray:
    """Eigenvalues of M (or of exp(log)·M for a pair), complex, by modulus descending."""
    if isinstance(M, tuple):
        M, lg = M
        with np.errstate(over="ignore"):
            lam = np.linalg.eigvals(M).astype(np.complex128) * math.exp(min(lg, 700.0))
    else:
        lam = np.linalg.eigvals(M).astype(np.complex128)
    order = np.lexsort((np.angle(lam), -np.abs(lam)))
    return lam[order]


# ---------------------------------------------------------------------------------------
# linear algebra: batched exponential and ordered products


def _expm(A: np.ndarray) -> np.ndarray:
    """exp(A) of a batch (..., d, d): Taylor series of degree 14 after scaling to ‖A‖₁ ≤ 1/2,
    then squaring (per matrix; truncation error < 1e-16 relative before squaring)."""
    A = np.asarray(A, dtype=np.float64)
    d = A.shape[-1]
    norm = np.abs(A).sum(axis=-2).max(axis=-1)
    s = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5))).astype(np.int64)
    X = A / np.ldexp(1.0, s)[..., None, None]
    eye = np.eye(d)
    E = eye + X / 14.0
    for j in range(13, 0, -1):  # Horner: I + X(I + X/2(I + … ))
        E = eye + (X @ E) / j
    for r in range(int(s.max(initial=0))):
        sel = s > r
        E[sel] = E[sel] @ E[sel]
    return E


def _chain(M: np.ndarray, log_scale: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """Ordered product M[..., P−1, :, :] ⋯ M[..., 0, :, :] by pairwise (tree) reduction.

    Every partial product is renormalised to max|entry| = 1 and its scale kept as a
    logarithm, so an unstable loop (|λ|^P ≈ 10^600) neither overflows nor underflows.
    Returns (product / exp(log_scale), log_scale), log_scale of shape M.shape[:-3].
    """
    d = M.shape[-1]
    logs = np.zeros(M.shape[:-2]) if log_scale is None else log_scale
    while M.shape[-3] > 1:
        if M.shape[-3] % 2:
            pad = np.broadcast_to(np.eye(d), (*M.shape[:-3], 1, d, d))
            M = np.concatenate([M, pad], axis=-3)
            logs = np.concatenate([logs, np.zeros((*logs.shape[:-1], 1))], axis=-1)
        M = M[..., 1::2, :, :] @ M[..., 0::2, :, :]
        logs = logs[..., 1::2] + logs[..., 0::2]
        big = np.abs(M).max(axis=(-2, -1))
        big = np.where(big > 0, big, 1.0)
        M = M / big[..., None, None]
        logs = logs + np.log(big)
    return M[..., 0, :, :], logs[..., 0]


def _product(parts) -> tuple[np.ndarray, float]:
    """Multiply chunk products (M, log) in order: later chunks on the left."""
    M, lg = None, 0.0
    for Mi, li in parts:
        if M is None:
            M, lg = Mi, float(li)
        else:
            M = Mi @ M
            big = float(np.abs(M).max()) or 1.0
            M, lg = M / big, lg + float(li) + math.log(big)
    return M, lg


def _chunks(count: int, per_item: int) -> list[slice]:
    size = max(1, _CHUNK_FLOATS // max(1, per_item))
    return [slice(i, min(count, i + size)) for i in range(0, count, size)]


# ---------------------------------------------------------------------------------------
# references


def _check_traj(traj: ClusterTrajectory, n: int | None) -> int:
    if not isinstance(traj, ClusterTrajectory):
        raise RangeError(f"traj: expected a clustersync.trajectories.ClusterTrajectory, got "
                         f"{type(traj).__name__}")
    nt = int(traj.n_robots)
    if n is None:
        return check_robot_count(nt)
    n = check_robot_count(n)
    if n != nt:
        raise ShapeError(f"n: the trajectory is for {nt} robots, got n = {n}")
    return n


def _headings(traj: ClusterTrajectory, t: np.ndarray, v_min: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Reference headings and turn rates at times t (T,), shapes (T, n).

    Where the reference is slower than ``v_min`` its heading is held (the controller's rule,
    spec §2.13 step 3) and ω_id = 0; a robot that never moves keeps its first heading 0.
    """
    ref = robot_references(traj, t, v_min=v_min)
    q, w, ok = ref.heading, ref.omega, ref.defined
    if not ok.all():
        idx = np.where(ok, np.arange(len(t))[:, None], -1)
        idx = np.maximum.accumulate(idx, axis=0)
        first = np.argmax(ok, axis=0)  # before the first defined sample: hold that one
        idx = np.where(idx < 0, first[None, :], idx)
        q = np.take_along_axis(q, idx, axis=0)
        w = np.where(ok, w, 0.0)
    return q, w


@dataclass(frozen=True)
class PeriodInfo:
    """What :func:`detect_period` found about a reference.

    Attributes
    ----------
    period : float or None
        The common period T_p of the robot headings (s); None when there is none (or N is
        constant).
    constant : bool
        The headings never change (straight line): N is constant and any horizon is a
        period.
    frequencies : tuple of float
        The angular frequencies found (rad/s): every sinusoid and the rate of θ_c.
    reason : str
        How the period was found, or why there is none.
    """

    period: float | None
    constant: bool
    frequencies: tuple[float, ...]
    reason: str


def detect_period(traj: ClusterTrajectory, *, v_min: float = DEFAULTS["v_min"],
                  max_period: float = MAX_PERIOD) -> PeriodInfo:
    """Find the period of the reference headings q_id(t) (hence of N(t)).

    Every :class:`~clustersync.trajectories.Signal` is offset + rate·t + Σ sinusoids. The
    robot velocities (so the headings) repeat when every sinusoid and the rotation θ_c
    (rate r: period 2π/|r|) repeat; a rate of x_c or y_c only adds a constant velocity.
    The angular frequencies are reduced to a common fundamental by rational ratios
    (denominators ≤ :data:`MAX_DENOMINATOR`, relative tolerance 1e-9), and the candidate is
    verified numerically: the headings and turn rates must repeat after it.

    Parameters
    ----------
    traj : ClusterTrajectory
        The desired cluster trajectory.
    v_min : float
        Speed (m/s) below which a heading is held (as the controller does).
    max_period : float
        Longest acceptable period (s); beyond it the frequencies count as incommensurate.

    Returns
    -------
    PeriodInfo

    Raises
    ------
    RangeError
        ``traj`` is not a ClusterTrajectory, or ``v_min`` / ``max_period`` not > 0.
    """
    _check_traj(traj, None)
    v_min = positive(v_min, "v_min")
    max_period = positive(max_period, "max_period")
    freqs: list[float] = []
    for name, sig in zip(traj.names, traj.signals, strict=True):
        freqs += [abs(w) for a, w, _ in sig.terms if a != 0.0 and w != 0.0]
        if name == "theta_c" and sig.rate != 0.0:
            freqs.append(abs(sig.rate))
    freqs_t = tuple(sorted(set(freqs)))
    probe = np.linspace(0.0, 1.0, 33) * (2 * math.pi / freqs_t[0] if freqs_t else 100.0)
    if not freqs_t:
        q, _ = _headings(traj, probe, v_min)
        if np.abs(np.sin(q - q[:1])).max() < 1e-12:
            return PeriodInfo(None, True, (), "no sinusoid and no rotation: the headings are "
                                              "constant (N constant)")
        return PeriodInfo(None, False, (), "no frequencies, yet the headings change")
    base = freqs_t[0]
    fracs = []
    for w in freqs_t:
        fr = Fraction(w / base).limit_denominator(MAX_DENOMINATOR)
        if abs(float(fr) - w / base) > 1e-9 * (w / base):
            return PeriodInfo(None, False, freqs_t, f"incommensurate frequencies: {_f(w)} and "
                                                    f"{_f(base)} rad/s have no common period")
        fracs.append(fr)
    lcm_den = math.lcm(*(fr.denominator for fr in fracs))
    g = math.gcd(*(fr.numerator * (lcm_den // fr.denominator) for fr in fracs))
    omega0 = base * g / lcm_den
    period = 2 * math.pi / omega0
    if period > max_period:
        return PeriodInfo(None, False, freqs_t, f"the common period {_f(period)} s exceeds "
                                                f"{_f(max_period)} s")
    t = np.linspace(0.0, period, 97)
    q0, w0 = _headings(traj, t, v_min)
    q1, w1 = _headings(traj, t + period, v_min)
    dq = np.abs(wrap_angle(q1 - q0)).max()
    dw = np.abs(w1 - w0).max()
    if dq > 1e-6 or dw > 1e-6 * (1.0 + np.abs(w0).max()):
        return PeriodInfo(None, False, freqs_t,
                          f"the frequencies repeat after {_f(period)} s but the headings do "
                          f"not (change {_f(dq)} rad): a shape variable with a rate?")
    if np.abs(np.sin(q0 - q0[:1])).max() < 1e-12:
        return PeriodInfo(None, True, freqs_t, "the headings are constant (N constant)")
    plural = "y" if len(freqs_t) == 1 else "ies"
    return PeriodInfo(period, False, freqs_t, f"common period of {len(freqs_t)} frequenc{plural}")


# ---------------------------------------------------------------------------------------
# the LTV system and its monodromies


def ltv_matrices(S: np.ndarray, k: float, heading: np.ndarray) -> np.ndarray:
    """System matrices A = −(k/n)·N (S_G ⊗ I₂) of the mode-B error dynamics.

    Parameters
    ----------
    S : array_like, shape (n, n)
        Synchronization matrix S_G (dimensionless).
    k : float
        Inner gain (1/s).
    heading : array_like, shape (T, n)
        Reference headings q_id (rad) at T instants.

    Returns
    -------
    ndarray, shape (T, 2n, 2n)
        A (1/s), rows and columns robot-major (e_x1, e_y1, e_x2, …): block (i, j) is
        −(k/n)·S_G[i, j]·n_i n_iᵀ with n_i = (cos q_id, sin q_id).

    Raises
    ------
    ShapeError
        ``S`` not square, or ``heading`` not (T, n).
    """
    S = np.asarray(S, dtype=np.float64)
    q = np.asarray(heading, dtype=np.float64)
    if S.ndim != 2 or S.shape[0] != S.shape[1]:
        raise ShapeError(f"S: expected a square matrix, got shape {S.shape}")
    n = S.shape[0]
    if q.ndim != 2 or q.shape[1] != n:
        raise ShapeError(f"heading: expected shape (T, {n}), got {q.shape}")
    u = np.stack([np.cos(q), np.sin(q)], axis=-1)  # (T, n, 2)
    nn = u[..., :, None] * u[..., None, :]  # (T, n, 2, 2)
    A = np.einsum("ij,tiab->tiajb", S, nn).reshape(q.shape[0], 2 * n, 2 * n)
    return -(float(k) / n) * A


def _steps(period: float, k: float, S: np.ndarray, omega_max: float) -> int:
    n = S.shape[0]
    a = k * float(np.abs(np.linalg.eigvalsh(S)).max()) / n
    return int(np.clip(math.ceil(period * max(a, omega_max) / _STEP_SCALE), _MIN_STEPS,
                       _MAX_STEPS))


def _magnus_parts(traj, S, period, steps, v_min, t0=0.0):
    """Per-step Magnus terms for unit gain: X = h/2 (A₁ + A₂), Y = √3/12 h² [A₂, A₁]."""
    h = period / steps
    tj = t0 + h * np.arange(steps)
    c1, c2 = 0.5 - _SQRT3 / 6.0, 0.5 + _SQRT3 / 6.0
    q, _ = _headings(traj, np.concatenate([tj + c1 * h, tj + c2 * h]), v_min)
    A = ltv_matrices(S, 1.0, q)
    A1, A2 = A[:steps], A[steps:]
    return 0.5 * h * (A1 + A2), (_SQRT3 / 12.0) * h * h * (A2 @ A1 - A1 @ A2)


def _continuous_rho(X, Y, ks) -> list[tuple[np.ndarray, float]]:
    """Scaled monodromies (M, log scale) for each gain. Steps with k·‖X‖ > 1 (stiff gains)
    drop the commutator term: the exponential of the averaged matrix stays contractive
    there, while the truncated Magnus series would not converge."""
    xn = np.abs(X).sum(axis=-2).max(axis=-1)
    out = []
    for k in ks:
        keep = (k * xn <= 1.0)[:, None, None]
        out.append(_product(_chain(_expm(k * X[sl] + np.where(keep[sl], k * k * Y[sl], 0.0)))
                            for sl in _chunks(X.shape[0], X.shape[-1] ** 2)))
    return out


def continuous_monodromy(traj: ClusterTrajectory, gains: Gains, n: int | None = None, *,
                         period: float | None = None, steps: int | None = None,
                         v_min: float = DEFAULTS["v_min"]) -> np.ndarray:
    """Monodromy Φ of ė = −(k/n) N(t)(S_G ⊗ I₂) e over one period (4th-order Magnus).

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory (mode B references).
    gains : Gains
        k and S_G.
    n : int, optional
        Robot count; default the trajectory's.
    period : float, optional
        Horizon (s), > 0; default the detected period (:func:`detect_period`).
    steps : int, optional
        Magnus steps over the horizon, ≥ 1; default so that
        h·max(k·max|λ(S_G)|/n, max|ω_id|) ≤ 0.05 (at least 512).
    v_min : float
        Speed (m/s) below which a heading is held.

    Returns
    -------
    ndarray, shape (2n, 2n)
        Φ, dimensionless, robot-major (e_x1, e_y1, …): e(t₀ + T_p) = Φ e(t₀), t₀ = 0.

    Raises
    ------
    RangeError
        No period given and none found, or a non-positive ``period`` / ``steps``.
    ShapeError
        ``n`` disagrees with the trajectory.
    """
    n = _check_traj(traj, n)
    S = gains.sync_matrix(n)
    T = _horizon_or_period(traj, period, v_min)
    if steps is None:
        _, w = _headings(traj, np.linspace(0.0, T, 257), v_min)
        steps = _steps(T, gains.k, S, float(np.abs(w).max()))
    steps = _positive_int(steps, "steps")
    X, Y = _magnus_parts(traj, S, T, steps, v_min)
    M, lg = _continuous_rho(X, Y, [gains.k])[0]
    with np.errstate(over="ignore"):
        return M * math.exp(lg)


def _positive_int(x, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1:
        raise RangeError(f"{name}: expected a positive integer, got {x!r}")
    return int(x)


def _horizon_or_period(traj, period, v_min) -> float:
    if period is not None:
        return positive(period, "period")
    info = detect_period(traj, v_min=v_min)
    if info.period is None:
        raise RangeError(f"period: the reference has no period to integrate over "
                         f"({info.reason}); pass period= explicitly")
    return info.period


def control_horizon(period: float, dt: float) -> tuple[int, int, bool]:
    """The shortest multiple of ``period`` that is an integer number of control steps.

    Parameters
    ----------
    period : float
        Reference period T_p (s), > 0.
    dt : float
        Control period (s), > 0.

    Returns
    -------
    tuple (int, int, bool)
        (m, P, exact): m periods = P control steps; exact is False when no multiple up to
        :data:`MAX_PERIOD_MULTIPLE` is integral within 1e-6 steps, and P = round(T_p/dt).
    """
    period, dt = positive(period, "period"), positive(dt, "dt")
    for m in range(1, MAX_PERIOD_MULTIPLE + 1):
        x = m * period / dt
        if abs(x - round(x)) <= 1e-6 * max(1.0, x) and round(x) >= 1:
            return m, round(x), True
    return 1, max(1, round(period / dt)), False


def _sampled_parts(traj, S, dt, steps, v_min, t0=0.0) -> np.ndarray:
    """Per-control-step B_j (unit k): M_j = I − k·B_j, B_j = (1/n) W_j (S_G ⊗ I₂)."""
    n = S.shape[0]
    tj = t0 + dt * np.arange(steps)
    q, w = _headings(traj, tj, v_min)
    half = 0.5 * w * dt
    amp = dt * np.sinc(half / math.pi)  # ∫₀ᵀ of the turning unit vector: T·sinc(ωT/2)
    wv = amp[..., None] * np.stack([np.cos(q + half), np.sin(q + half)], axis=-1)  # (P, n, 2)
    u = np.stack([np.cos(q), np.sin(q)], axis=-1)
    wn = wv[..., :, None] * u[..., None, :]  # w_i n_iᵀ, (P, n, 2, 2)
    return np.einsum("ij,tiab->tiajb", S, wn).reshape(steps, 2 * n, 2 * n) / n


def _sampled_rho(B, ks) -> list[tuple[np.ndarray, float]]:
    """Scaled sampled monodromies (M, log scale) for each gain."""
    d = B.shape[-1]
    eye = np.eye(d)
    return [_product(_chain(eye - k * B[sl]) for sl in _chunks(B.shape[0], d * d))
            for k in ks]


def sampled_monodromy(traj: ClusterTrajectory, gains: Gains, dt: float, n: int | None = None,
                      *, period: float | None = None,
                      v_min: float = DEFAULTS["v_min"]) -> tuple[np.ndarray, int, int]:
    """Monodromy of the sampled loop at control period ``dt``: the product of exact step maps.

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory (mode B references).
    gains : Gains
        k and S_G.
    dt : float
        Control period T (s), > 0.
    n : int, optional
        Robot count; default the trajectory's.
    period : float, optional
        Reference period (s); default the detected one.
    v_min : float
        Speed (m/s) below which a heading is held.

    Returns
    -------
    Phi : ndarray, shape (2n, 2n)
        M_{P−1} ⋯ M_0 with M_j = I − (k/n) W_j (S_G ⊗ I₂) (module notes), robot-major.
    m : int
        Periods in the horizon (the shortest multiple of the period that is an integer
        number of control steps, see :func:`control_horizon`).
    P : int
        Control steps in the horizon.

    Raises
    ------
    RangeError
        Bad ``dt``, or no period.
    ShapeError
        ``n`` disagrees with the trajectory.
    """
    n = _check_traj(traj, n)
    dt = positive(dt, "dt")
    T = _horizon_or_period(traj, period, v_min)
    m, P, _ = control_horizon(T, dt)
    B = _sampled_parts(traj, gains.sync_matrix(n), dt, P, v_min)
    M, lg = _sampled_rho(B, [gains.k])[0]
    with np.errstate(over="ignore"):
        return M * math.exp(lg), m, P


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
                f"k = {_f(self.k)} 1/s")
        if self.verdict == "NOT PERIODIC":
            return "\n".join([head, f"  verdict: NOT PERIODIC — {self.reason}",
                              *[f"  - {w}" for w in self.warnings]])
        per = ("N constant (no period; 1 s horizon)" if self.period is None else
               f"period T_p = {_f(self.period)} s")
        basis = (f"sampled at {_f(1 / self.dt)} Hz, {self.control_steps} control steps over "
                 f"{_f(self.horizon)} s" if self.basis == "sampled" else
                 f"continuous, {self.steps} Magnus steps")
        lines = [head + f", {per}",
                 f"  multipliers {', '.join(_fc(z) for z in self.multipliers)}  ({basis})",
                 f"  |multipliers| {', '.join(_f(abs(z)) for z in self.multipliers)}",
                 f"  ρ(Φ) = {_f(self.rho)}, rate = {_f(self.rate)} 1/s, time constant "
                 f"{_f(self.time_constant)} s"
                 + ("" if self.basis != "sampled" else
                    f"  (continuous: ρ = {_f(self.rho_continuous)} per "
                    f"{'T_p' if self.period is not None else '1 s'}, rate "
                    f"{_f(self.rate_continuous)} 1/s)")]
        if self.mode_rates is not None:
            lines.append(f"  common heading (Lemma 1), ω_d = {_f(self.omega_d)} rad/s: modes "
                         f"s² + (kλ/n)s + ω_d² for λ(S_G) = "
                         f"[{', '.join(_f(x) for x in self.S_G_eigenvalues)}], rates "
                         f"[{', '.join(_f(x) for x in self.mode_rates)}] 1/s")
        elif self.common_heading and self.period is not None:
            lines.append("  common heading (Lemma 1) with a varying ω_d: no closed form")
        if self.k_opt is not None:
            tau = math.inf if not self.rate_opt or self.rate_opt <= 0 else 1 / self.rate_opt
            crit = ("" if self.k_critical is None else
                    f"; critical damping of λ_max: k = {_f(self.k_critical)} 1/s")
            lines.append(f"  rate-optimal k = {_f(self.k_opt)} 1/s ({self.k_opt_method}), "
                         f"rate {_f(self.rate_opt)} 1/s (τ = {_f(tau)} s){crit}")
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
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


def _log_rho(scaled: tuple[np.ndarray, float]) -> float:
    """ln ρ of a scaled monodromy (M, log scale); −inf for a nilpotent one."""
    M, lg = scaled
    r = float(np.abs(np.linalg.eigvals(M)).max())
    return lg + math.log(r) if r > 0 else -math.inf


def _rate(rho: float, horizon: float) -> float:
    if rho <= 0.0:
        return math.inf
    return -math.log(rho) / horizon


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
    loops, need :func:`numerical_monodromy`.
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
    empty = _frozen(np.zeros(0, dtype=np.complex128))
    common = dict(n=n, k=k, dt=dt, S_G_eigenvalues=_frozen(lam))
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
        mult = _frozen(_sorted_multipliers(Phi))
        rho = float(np.abs(mult).max())
        if dt is not None:
            Ms = np.linalg.matrix_power(np.eye(2 * n) - k * _sampled_parts(
                traj, S, dt, 1, v_min)[0], max(1, round(1.0 / dt)))
            mult_s = _frozen(_sorted_multipliers(Ms))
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
    mult_c = _frozen(_sorted_multipliers(Phi_c))
    lr_c = _log_rho(Phi_c)
    rho_c = math.exp(lr_c) if lr_c < 700.0 else math.inf
    rate_c = -lr_c / T
    warnings: list[str] = []
    if dt is not None:
        _, P, exact = control_horizon(T, dt)
        if not exact:
            warnings.append(f"the period {_f(T)} s is not a whole number of control steps "
                            f"({_f(T / dt)}): the sampled horizon is rounded to {P} steps")
        B = _sampled_parts(traj, S, dt, P, v_min)
        Phi = _sampled_rho(B, [k])[0]
        mult = _frozen(_sorted_multipliers(Phi))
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
    mode_rates = (_frozen(common_heading_rates(k, lam, n, omega_d)) if omega_d is not None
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
            warnings.append(f"k = {_f(k)} 1/s is {_f(k / k_opt)}× the rate-optimal k = "
                            f"{_f(k_opt)} 1/s: the slowest error mode decays at "
                            f"{_f(rate)} 1/s (τ = {_f(tau)} s) instead of {_f(rate_opt)} 1/s "
                            f"(τ = {_f(1 / rate_opt)} s); beyond critical damping more gain "
                            "makes the lateral error slower (formations §2.2)")
    if rho < 1.0 - UNIT_TOL:
        verdict = "PASS"
        reason = (f"ρ(Φ) = {_f(rho)} < 1: exponentially stable, rate {_f(rate)} 1/s "
                  f"(τ = {_f(tau)} s)")
        if duration is not None and tau > duration / 3.0:
            warnings.append(f"τ = {_f(tau)} s is more than a third of the {_f(duration)} s "
                            f"run: the error shrinks only by a factor "
                            f"{_f(math.exp(-duration / tau))} over it (not converged)")
    elif rho <= 1.0 + UNIT_TOL:
        verdict = "UNDAMPED"
        reason = f"ρ(Φ) = {_f(rho)} = 1: some error mode is undamped"
    else:
        verdict = "FAIL"
        reason = f"ρ(Φ) = {_f(rho)} > 1: the tracking error grows, rate {_f(rate)} 1/s"
        if dt is not None and rho_c < 1.0:
            reason += (f" at the control rate (the continuous loop has ρ = {_f(rho_c)}: the "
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


# ---------------------------------------------------------------------------------------
# numerical monodromy through the engine


@dataclass(frozen=True, eq=False)
class NumericalMonodromy:
    """Floquet multipliers of the full closed loop, from one batch through the engine.

    Attributes
    ----------
    scenario : str
        Name of the scenario.
    mode : str
        Joining mode.
    n : int
        Robot count.
    period : float
        Reference period T_p (s).
    horizon : float
        Length of the period map (s): m·T_p, an integer number of control steps.
    control_steps : int
        Control steps of the period map.
    t0 : float
        Time (s) on the converged orbit where the state is perturbed.
    eps : float
        Perturbation (m, rad, m/s or rad/s by coordinate).
    state_names : tuple of str
        The perturbed coordinates, in Jacobian order: ``x_i``, ``y_i``, ``q_i`` (poses),
        ``ref_x_i``, ``ref_y_i``, ``ref_heading_i``, ``omega_filter_i`` (controller state,
        modes A, C, classic), ``wheel_R_i``, ``wheel_L_i`` (with a motor lag).
    jacobian : ndarray, shape (dim, dim)
        Central-difference Jacobian of the period map (angles differenced wrapped).
    multipliers : ndarray of complex, shape (dim,)
        Its eigenvalues, by modulus descending.
    rho : float
        Largest modulus.
    rate : float
        −ln ρ / horizon (1/s).
    marginal : tuple of (complex, tuple of str)
        Each multiplier with |λ| ≥ 1 − 1e-6 and the states that dominate its eigenvector
        (components ≥ 30 % of the largest).
    orbit_residual : float
        Change (m) of the unperturbed copy's tracking errors over the horizon: small on a
        converged periodic orbit.
    notes : tuple of str
        Caveats (state the perturbation cannot reach, such as a latency's history).
    """

    scenario: str
    mode: str
    n: int
    period: float
    horizon: float
    control_steps: int
    t0: float
    eps: float
    state_names: tuple[str, ...]
    jacobian: np.ndarray
    multipliers: np.ndarray
    rho: float
    rate: float
    marginal: tuple[tuple[complex, tuple[str, ...]], ...]
    orbit_residual: float
    notes: tuple[str, ...]

    def summary(self) -> str:
        """A readable block of the numerical monodromy.

        Returns
        -------
        str
        """
        lines = [f"Numerical monodromy (engine, mode {self.mode}): {self.scenario}, n = "
                 f"{self.n}, {len(self.state_names)} states, horizon {_f(self.horizon)} s "
                 f"({self.control_steps} control steps) from t0 = {_f(self.t0)} s",
                 f"  |multipliers| {', '.join(_f(abs(z)) for z in self.multipliers[:12])}"
                 + (" …" if len(self.multipliers) > 12 else ""),
                 f"  ρ = {_f(self.rho)}, rate = {_f(self.rate)} 1/s, orbit residual "
                 f"{_f(self.orbit_residual)} m"]
        for z, names in self.marginal:
            lines.append(f"  |λ| = {_f(abs(z))} ≥ 1 along {', '.join(names)}")
        lines += [f"  - {x}" for x in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable plain types (complex as [re, im]).

        Returns
        -------
        dict
        """
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


def _state_layout(n: int, mode: str, lag: bool) -> list[tuple[str, str, int, bool]]:
    """(name, EngineState field, flat index in the run's row, is an angle)."""
    rows = []
    for i in range(n):
        for c, nm in enumerate(("x", "y", "q")):
            rows.append((f"{nm}_{i + 1}", "poses", 3 * i + c, nm == "q"))
    if mode != "B":
        for i in range(n):
            rows.append((f"ref_x_{i + 1}", "ctrl", 2 * i, False))
            rows.append((f"ref_y_{i + 1}", "ctrl", 2 * i + 1, False))
        rows += [(f"ref_heading_{i + 1}", "ctrl", 2 * n + i, True) for i in range(n)]
        rows += [(f"omega_filter_{i + 1}", "ctrl", 3 * n + i, False) for i in range(n)]
    if lag:
        for i in range(n):
            rows.append((f"wheel_R_{i + 1}", "wheels", 2 * i, False))
            rows.append((f"wheel_L_{i + 1}", "wheels", 2 * i + 1, False))
    return rows


def _advance(batch, st, D, k0: int, k1: int) -> None:
    from . import engine as E

    n = batch.n
    rec = np.zeros((1, 1, n, 3))
    E.advance_serial(k0, k1, batch.n_steps, batch.dt, batch.n_sub, batch.coeffs,
                     batch.params, batch.plant, batch.sensing, batch.dists, batch.delay,
                     batch.keys, st, D, False, rec, rec.copy())


def numerical_monodromy(scenario, *, settle: float | None = None, eps: float = 1e-6,
                        period: float | None = None) -> NumericalMonodromy:
    """Floquet multipliers of a scenario's full closed loop (any mode, saturation included).

    The scenario (without its disturbances) runs to ``t0`` ≈ ``settle`` on the converged
    orbit; its engine state is copied into a batch of 2·dim + 1 runs, coordinate j of copy
    2j+1 (2j+2) is moved by +ε (−ε), and the whole batch advances one horizon (an integer
    number of control steps, :func:`control_horizon`) through the compiled engine
    (:func:`clustersync.engine.advance_serial`, the same stage code as
    :func:`clustersync.simulate`). The central differences of the final states give the
    Jacobian of the period map, whose eigenvalues are the Floquet multipliers.

    Parameters
    ----------
    scenario : Scenario
        A kinematic-plant scenario with a periodic reference.
    settle : float, optional
        Time (s) to converge onto the periodic orbit before perturbing; default five
        horizons.
    eps : float
        Perturbation size (m for positions, rad for angles), in (0, 1e-2].
    period : float, optional
        Reference period (s); default the detected one.

    Returns
    -------
    NumericalMonodromy

    Raises
    ------
    RangeError
        A non-kinematic plant, no period, or bad ``settle`` / ``eps``.

    Notes
    -----
    The state is the true poses (3n), in modes A, C and classic also the controller's
    integrated references, previous reference headings and filtered turn rates (4n), and
    with a motor lag the wheel speeds (2n). With a sensing latency, a capture rate below
    the control rate or a command delay, past samples and queued commands are state too;
    they are not perturbed (a note says so) and the multipliers are then approximate.
    Sensing noise has the same seed in every copy, so it cancels in the differences.
    """
    from .batch import compile_batch, new_state
    from .engine import EngineState
    from .scenario import Scenario

    if not isinstance(scenario, Scenario):
        raise RangeError(f"scenario: expected a clustersync Scenario, got "
                         f"{type(scenario).__name__}")
    if scenario.plant != "kinematic":
        raise RangeError(f"plant: the numerical monodromy drives the kinematic engine, got "
                         f"{scenario.plant!r}")
    eps = positive(eps, "eps")
    if eps > 1e-2:
        raise RangeError(f"eps: expected a perturbation in (0, 0.01], got {eps!r}")
    c = scenario.controller
    dt = c.dt
    traj = scenario.trajectory_object()
    n = scenario.robots.count
    T = _horizon_or_period(traj, period, c.v_min)
    _, P, exact = control_horizon(T, dt)
    notes = []
    if not exact:
        notes.append(f"the period {_f(T)} s is not a whole number of control steps; the "
                     f"map spans {P} steps ({_f(P * dt)} s)")
    settle = 5.0 * P * dt if settle is None else positive(settle, "settle")
    k0 = max(1, round(settle / dt))
    base = replace(scenario, disturbances=(), duration=(k0 + P) * dt)
    if scenario.disturbances:
        notes.append("disturbances removed: the monodromy is that of the undisturbed loop")
    if scenario.sensing.latency > 0 or (scenario.sensing.capture_rate_hz or c.rate_hz) < c.rate_hz:
        notes.append("sensing latency or a slow capture rate: past motion-capture samples are "
                     "state that is not perturbed; the multipliers are approximate")
    if scenario.actuation.command_delay > 0:
        notes.append("command delay: queued commands are state that is not perturbed; the "
                     "multipliers are approximate")
    lag = scenario.actuation.motor_lag > 0
    layout = _state_layout(n, c.mode, lag)
    dim = len(layout)
    B = 2 * dim + 1

    one = compile_batch([base])
    st1, D1 = new_state(one, 1)
    _advance(one, st1, D1, 0, k0)
    e_before = np.array(D1.e[0])

    big = compile_batch([base] * B)
    st, D = new_state(big, B)
    for name in EngineState._fields:
        getattr(st, name)[...] = getattr(st1, name)[0]

    def gather(state) -> np.ndarray:
        cols = [getattr(state, f).reshape(B, -1)[:, j] for _, f, j, _ in layout]
        return np.stack(cols, axis=1)

    x0 = gather(st)
    delta = np.zeros((B, dim))
    delta[1 + 2 * np.arange(dim), np.arange(dim)] = eps
    delta[2 + 2 * np.arange(dim), np.arange(dim)] = -eps
    x = x0 + delta
    for col, (_, f, j, angle) in enumerate(layout):
        arr = getattr(st, f).reshape(B, -1)
        arr[:, j] = wrap_angle(x[:, col]) if angle else x[:, col]
    _advance(big, st, D, k0, k0 + P)
    x1 = gather(st)
    diff = x1[1::2] - x1[2::2]  # (dim, dim): row j = copy +e_j minus copy −e_j
    is_angle = np.array([a for *_, a in layout])
    diff[:, is_angle] = wrap_angle(diff[:, is_angle])
    J = (diff / (2.0 * eps)).T
    lam, vec = np.linalg.eig(J)
    order = np.lexsort((np.angle(lam), -np.abs(lam)))
    lam, vec = lam[order].astype(np.complex128), vec[:, order]
    rho = float(np.abs(lam).max())
    names = [nm for nm, *_ in layout]
    marginal = []
    for z, v in zip(lam, vec.T, strict=True):
        if abs(z) >= 1.0 - 1e-6:
            a = np.abs(v)
            marginal.append((complex(z), tuple(nm for nm, ai in zip(names, a, strict=True)
                                               if ai >= 0.3 * a.max())))
    residual = float(np.abs(np.array(D.e[0]) - e_before).max())
    return NumericalMonodromy(
        scenario=scenario.name, mode=c.mode, n=n, period=T, horizon=P * dt, control_steps=P,
        t0=k0 * dt, eps=eps, state_names=tuple(names), jacobian=_frozen(J),
        multipliers=_frozen(lam), rho=rho, rate=_rate(rho, P * dt),
        marginal=tuple(marginal), orbit_residual=residual, notes=tuple(notes))
