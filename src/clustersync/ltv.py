"""The mode-B error dynamics as a periodic linear system, and its exact monodromies.

Mode B after the heading transient (q_i = q_id) is a linear time-varying system in the
tracking errors e = (e_x1, e_y1, e_x2, e_y2, …) (m, robot-major, shape (2n,)):

    ė = −(k/n) N(t) (S_G ⊗ I₂) e,   N(t) = blockdiag(n_1 n_1ᵀ, …, n_n n_nᵀ),

with n_i(t) = (cos q_id, sin q_id) (q_id counter-clockwise from +x, REP-103). Block (i, j)
of the system matrix is −(k/n)·S_G[i, j]·n_i n_iᵀ (:func:`ltv_matrices`). If the reference
is T_p-periodic (:mod:`clustersync.period`), so is N, and the monodromy Φ (the
state-transition matrix over one period) decides stability exactly (:mod:`clustersync.floquet`).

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

The ordered products are pairwise (tree) reductions that keep their scale as a logarithm,
so an unstable loop (|λ|^P ≈ 10^600) neither overflows nor underflows; the per-gain
helpers return such (matrix, log scale) pairs so that the rate-optimal-k search of
:mod:`clustersync.floquet` reuses one set of step matrices for many gains.

Layer: core math, above :mod:`clustersync.period`. No scipy: the batched matrix exponential
is a scaled-and-squared Taylor series.
"""

from __future__ import annotations

import math

import numpy as np

from ._validate import positive
from .defaults import DEFAULTS
from .errors import ShapeError
from .gains import Gains
from .period import _check_traj, _headings, _horizon_or_period, _positive_int, control_horizon
from .trajectories import ClusterTrajectory

__all__ = ["continuous_monodromy", "ltv_matrices", "sampled_monodromy"]

#: Upper bound of h·max(‖A‖, |ω_id|) per Magnus step of the continuous monodromy.
_STEP_SCALE = 0.05
_MIN_STEPS = 512
_MAX_STEPS = 20_000
#: Floats per chunk of the batched products (keeps memory ~100 MB whatever n and k).
_CHUNK_FLOATS = 4_000_000
_SQRT3 = math.sqrt(3.0)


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


def _log_rho(scaled: tuple[np.ndarray, float]) -> float:
    """ln ρ of a scaled monodromy (M, log scale); −inf for a nilpotent one."""
    M, lg = scaled
    r = float(np.abs(np.linalg.eigvals(M)).max())
    return lg + math.log(r) if r > 0 else -math.inf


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
