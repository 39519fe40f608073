r"""Gain certificate: the stability conditions G1–G8 (spec §2.12, formations §2.1) for a gain set.

:func:`certify_gains` evaluates the paper's conditions on the inner-loop gains and returns a
:class:`GainCertificate` that states which hold, the key numbers, and a verdict.

Symbols. The paper names the S_G entries μ, μ̄, β, β̄. The cluster's shape angle is also
called β, so in code the gains are ``mu``, ``mu_bar``, ``beta_g``, ``beta_bar`` and the shape
angle is ``beta_c``. The paper's ω_max of (62)–(65) is written ω̄ here (``omega_bar``).

Provenance ([P] stated in the paper's preview, [R] reconstructed, [D] design choice):

- G1 [P]: k > 0 and k_qi > 0.
- G2 [P (33), R form]: S_G ≻ 0, checked by Sylvester's criterion with closed-form minors
  for the paper's S_G with n = 2 or 3, by its eigenvalues otherwise (n ≥ 4, or an explicit
  ``graph`` / ``matrix`` S_G; formations §2.1).
- G3 [P (63)–(64)]: Q3 = ω̄·I_2n − (k/(2n))·S_G ⊗ [[0, 1], [1, 0]] ≻ 0. For n = 3 this is
  the printed (63) entry by entry, for n = 2 its last 4 rows and columns. Its eigenvalues are
  ω̄ ± (k/(2n))·λ(S_G), so Q3 ≻ 0 iff ω̄ > (k/(2n))·max|λ(S_G)|, for any n. Q3 sees only
  |λ(S_G)|: it does **not** imply S_G ≻ 0.
- G4 [P (65)–(66)]: the parametrisation ω̄ = L·k·β/(2n), 1 < L ≤ 3, with μ = β and μ̄ = β̄,
  under which Q3's eigenvalues have the closed form (66): for any n they are
  ω̄ ± (k/(2n))·λ with λ(S_G) = β − β̄ (n − 1 times) and β + (n − 1)β̄.
- G5 [P (67)–(70)]: β̄ (and μ̄ "in a similar manner") in the paper's interval
  (69) (−(L−1)β, 0) ∪ (0, (L−1)β/2) for n = 3, or (−(L−1)β, (L−1)β) for n = 2. For n ≥ 4
  it is (70) generalized (formations §2.1): β̄ ∈ (max(−(L−1)β, −(L+1)β/(n−1)),
  (L−1)β/(n−1)) without 0, which is Q3 ≻ 0 for the uniform S_G and gives (69) at n = 3.
- G6 [R]: sup_t |ω_id(t)| ≤ ω̄, the bound on |ġ_i| of (58).
- G7 [P, Lemma 1]: the reference keeps turning. A trajectory whose ω_id stays 0 for
  :data:`STRAIGHT_MIN` seconds or more leaves the lateral error undamped in mode B (the
  S5 line): a warning in modes A, C and classic, a failure in mode B.
- G8 [R, sampled data, formations §2.1]: at control period T the along-track error
  contracts by I − T(k/n)S_G per step and the heading error by 1 − T·k_qi, so
  0 < T·k·λ_max(S_G)/n < 2 and 0 < T·k_qi < 2 are necessary; above 1 the error flips sign
  from step to step (a warning). Without G8, k = 1000 at 50 Hz passes G1–G6 and never
  converges.

Caveat [R] (spec §2.12): Appendix B is not a valid proof. It uses the lower bound of ġ_i
where an upper bound is needed, the printed (62) is inconsistent, and the candidate V of (59)
increases along simulated trajectories. Treat G2 as necessary and G5–G6 as the paper's
design rule. In particular (70) admits β̄ ∈ (−β, −β/2], where S_G is indefinite and the
closed loop diverges (spec §4), which the certificate reports explicitly. The recommended
runtime check [D] is G1 ∧ G2 ∧ G5 ∧ G6, with G8 when the control period is known and G7
in mode B.

Choice beyond the paper [D]: (66)–(70) assume μ = β and μ̄ = β̄. For other gains, and for
an explicit S_G (``Gains(S_G=...)``: a coupling graph or a full matrix, where μ, μ̄, β, β̄
do not describe the matrix), G5 is judged on Q3 ≻ 0 (63), evaluated numerically, and the
verdict says so.

For a periodic reference in mode B the exact test is the Floquet certificate of
:mod:`clustersync.floquet` (formations §2.2); this module stays the paper's algebra.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._format import fmt as _f
from ._format import frozen
from ._format import plain as _plain
from ._validate import positive
from .errors import RangeError
from .gains import Gains, check_robot_count

__all__ = [
    "STRAIGHT_MIN",
    "Condition",
    "GainCertificate",
    "Interval",
    "admissible_beta_bar",
    "certify_gains",
    "q3_matrix",
    "straight_time",
    "sync_matrix_minors",
]

#: Longest time (s) the reference may go without turning before G7 flags it: over 5 s the
#: undamped lateral error of mode B is already visible at the S5 speed (0.05 m/s).
STRAIGHT_MIN = 5.0
#: |ω_id| (rad/s) below which the reference counts as not turning.
_STRAIGHT_EPS = 1e-6

_SIGMA_X = np.array([[0.0, 1.0], [1.0, 0.0]])
_MARK = {True: "✓", False: "✗", None: "–"}
_TITLE = {
    "G1": "k > 0, k_qi > 0",
    "G2": "S_G ≻ 0 (Sylvester)",
    "G3": "Q3 ≻ 0 (63)",
    "G4": "paper parametrisation (65)–(66)",
    "G5": "β̄, μ̄ in the paper's interval (69)/(70)",
    "G6": "sup|ω_id| ≤ ω̄",
    "G7": "the reference keeps turning (Lemma 1)",
    "G8": "sampled data: 0 < T·k·λ_max(S_G)/n < 2, 0 < T·k_qi < 2",
}


def _fl(values: np.ndarray) -> str:
    return "[" + ", ".join(_f(v) for v in values) + "]"


def _closed_minors(gains: Gains, n: int) -> bool:
    """Whether G2 uses the closed-form Sylvester minors: the paper's S_G with n = 2 or 3."""
    return gains.S_G is None and n in (2, 3)


def _off_diagonal(S: np.ndarray) -> np.ndarray:
    """The off-diagonal entries of a square matrix, flattened."""
    return S[~np.eye(S.shape[0], dtype=bool)]


def _check_L(L: float) -> float:
    try:
        x = float(L)
    except (TypeError, ValueError) as exc:
        raise RangeError(f"L: expected a number in (1, 3], got {L!r}") from exc
    if not 1.0 < x <= 3.0:  # also rejects nan and inf
        raise RangeError(f"L: expected a finite value in (1, 3], got {x!r}")
    return x


@dataclass(frozen=True)
class Interval:
    """An open interval (lo, hi) of a gain, optionally with 0 removed.

    Parameters
    ----------
    lo, hi : float
        Open bounds (dimensionless, like the S_G entries). ``lo >= hi`` means empty.
    excludes_zero : bool
        True for the paper's (69)/(70), which are printed as (lo, 0) ∪ (0, hi).
    """

    lo: float
    hi: float
    excludes_zero: bool = False

    def __contains__(self, x: object) -> bool:
        v = float(x)  # type: ignore[arg-type]
        return self.lo < v < self.hi and not (self.excludes_zero and v == 0.0)

    def as_tuple(self) -> tuple[float, float]:
        """Return the bounds ``(lo, hi)``."""
        return (self.lo, self.hi)

    def __str__(self) -> str:
        if self.lo >= self.hi:
            return "∅"
        if self.excludes_zero and self.lo < 0.0 < self.hi:
            return f"({_f(self.lo)}, 0) ∪ (0, {_f(self.hi)})"
        return f"({_f(self.lo)}, {_f(self.hi)})"


@dataclass(frozen=True)
class Condition:
    """One checked condition of the certificate.

    Parameters
    ----------
    name : str
        ``"G1"`` … ``"G6"`` (spec §2.12).
    satisfied : bool or None
        The outcome; None means not evaluated (G6 without ``omega_peak``).
    detail : str
        The numbers behind the outcome, human-readable.
    """

    name: str
    satisfied: bool | None
    detail: str

    @property
    def mark(self) -> str:
        """``✓``, ``✗`` or ``–`` (not evaluated)."""
        return _MARK[self.satisfied]


def sync_matrix_minors(gains: Gains, n: int = 3) -> tuple[float, ...]:
    """Leading principal minors of S_G (Sylvester's criterion, G2).

    Parameters
    ----------
    gains : Gains
        The controller gains.
    n : int
        Robot count, 2 … 50.

    Returns
    -------
    tuple of float
        n values, dimensionless; S_G ≻ 0 iff all are > 0. In closed form for the paper's
        S_G (32) with n = 3: (μ, μβ − μ̄², (β − β̄)(μ(β + β̄) − 2μ̄²)), and with n = 2:
        (β, β² − β̄²). Otherwise (n ≥ 4 or an explicit S_G) the determinants of the leading
        i × i blocks, computed numerically.

    Raises
    ------
    ShapeError
        If ``n`` is outside 2 … 50, or an explicit S_G is not n × n.
    """
    n = check_robot_count(n)
    if not _closed_minors(gains, n):
        S = gains.sync_matrix(n)
        return tuple(float(np.linalg.det(S[:i, :i])) for i in range(1, n + 1))
    m, mb, b, bb = gains.mu, gains.mu_bar, gains.beta_g, gains.beta_bar
    if n == 2:
        return (b, b * b - bb * bb)
    return (m, m * b - mb * mb, (b - bb) * (m * (b + bb) - 2.0 * mb * mb))


def q3_matrix(gains: Gains, n: int = 3, L: float = 2.0) -> np.ndarray:
    """Return Q3 = ω̄·I_2n − (k/(2n))·S_G ⊗ [[0, 1], [1, 0]] of (63), shape ``(2n, 2n)``.

    Rows and columns are ordered (e_x1, e_y1, e_x2, e_y2, …) as in (63); ω̄ = L·k·β/(2n)
    (rad/s) of (65). Entries are in 1/s.

    Parameters
    ----------
    gains : Gains
        The controller gains.
    n : int
        Robot count, 2 … 50.
    L : float
        The paper's scaling factor, 1 < L ≤ 3.
    """
    n = check_robot_count(n)
    omega_bar = gains.omega_bar(n, _check_L(L))
    return omega_bar * np.eye(2 * n) - gains.k / (2 * n) * np.kron(gains.sync_matrix(n), _SIGMA_X)


def _paper_interval(beta_g: float, n: int, L: float) -> Interval:
    """(69) for n = 3; the n = 2 time-varying interval; (70) generalized for n ≥ 4."""
    if n == 3:
        return Interval(-(L - 1.0) * beta_g, (L - 1.0) * beta_g / 2.0, excludes_zero=True)
    if n == 2:
        return Interval(-(L - 1.0) * beta_g, (L - 1.0) * beta_g)
    ex = _exact_q3_interval(beta_g, n, L)  # formations §2.1: G3 with G4, without β̄ = 0
    return Interval(ex.lo, ex.hi, excludes_zero=True)


def _exact_q3_interval(beta_g: float, n: int, L: float) -> Interval:
    """β̄ for which all closed-form eigenvalues of Q3 ((66), or its n-robot analogue) are > 0.

    With μ = β, μ̄ = β̄: eig(S_G) = β − β̄ (n − 1 times), β + (n − 1)β̄, and eig(Q3) =
    ω̄ ± (k/(2n))·eig(S_G), so β̄ ∈ (max(−(L−1), −(L+1)/(n−1))·β, (L−1)β/(n−1)).
    """
    if n == 3:  # (68): the max picks −(L−1) for L ≤ 3, i.e. always inside the allowed L
        return Interval(max(-(L - 1.0), -(L + 1.0) / 2.0) * beta_g, (L - 1.0) * beta_g / 2.0)
    if n == 2:
        return Interval(-(L - 1.0) * beta_g, (L - 1.0) * beta_g)
    m = n - 1.0
    return Interval(max(-(L - 1.0), -(L + 1.0) / m) * beta_g, (L - 1.0) * beta_g / m)


def _sync_matrix_interval(beta_g: float, n: int) -> Interval:
    """β̄ for which S_G ≻ 0 when μ = β, μ̄ = β̄: eig = {β + (n − 1)β̄, β − β̄ (n − 1 times)}."""
    if n == 3:
        return Interval(-beta_g / 2.0, beta_g)
    return Interval(-beta_g / (n - 1.0), beta_g)


def _recommended(beta_g: float, n: int, L: float) -> Interval:
    paper = _paper_interval(beta_g, n, L)
    sg = _sync_matrix_interval(beta_g, n)
    return Interval(max(paper.lo, sg.lo), min(paper.hi, sg.hi), paper.excludes_zero)


def admissible_beta_bar(beta_g: float, n: int = 3, L: float = 2.0) -> tuple[float, float]:
    """Bounds of the recommended admissible β̄ (= μ̄) for μ = β (spec §2.12 [D]).

    The set is the intersection of S_G ≻ 0 — β̄ ∈ (−β/(n−1), β): (−β/2, β) for n = 3,
    (−β, β) for n = 2 — with the paper's interval (69) for n = 3, the n = 2 time-varying
    interval, or (70) generalized for n ≥ 4 (formations §2.1). For n ≥ 3 the paper also
    removes β̄ = 0 (it assumes synchronization, β̄ ≠ 0); the returned bounds do not encode
    that, so the set is (lo, 0) ∪ (0, hi). With L = 2: (−β/2, β/2) for n = 3, (−β, β) for
    n = 2, (−β/(n−1), β/(n−1)) for n ≥ 4.

    Parameters
    ----------
    beta_g : float
        The S_G diagonal gain β > 0 (dimensionless).
    n : int
        Robot count, 2 … 50.
    L : float
        The paper's scaling factor, 1 < L ≤ 3.

    Returns
    -------
    tuple of float
        ``(lo, hi)``, open bounds on β̄ (dimensionless).

    Raises
    ------
    RangeError
        If ``beta_g`` is not finite and positive or ``L`` is outside (1, 3].
    ShapeError
        If ``n`` is not an integer in 2 … 50.
    """
    beta_g = positive(beta_g, "beta_g")
    return _recommended(beta_g, check_robot_count(n), _check_L(L)).as_tuple()


def _paper_eigenvalues(gains: Gains, n: int, L: float) -> np.ndarray:
    """Closed-form eigenvalues of Q3 under μ = β, μ̄ = β̄: (66) for n = 3, sorted, 1/s."""
    k, b, bb = gains.k, gains.beta_g, gains.beta_bar
    c = k / (2 * n)
    if n > 3:  # ω̄ ± (k/(2n))λ, λ = β − β̄ (n − 1 times) and β + (n − 1)β̄
        lam_s = [b - bb] * (n - 1) + [b + (n - 1) * bb]
        lam = [c * (L * b + sgn * x) for x in lam_s for sgn in (1, -1)]
    elif n == 3:
        lam = [
            c * ((L - 1) * b + bb), c * ((L - 1) * b + bb),
            c * ((L + 1) * b - bb), c * ((L + 1) * b - bb),
            c * ((L + 1) * b + 2 * bb),
            c * ((L - 1) * b - 2 * bb),
        ]
    else:  # ω̄ ± (k/(2n))(β ± β̄) with ω̄ = Lkβ/(2n)
        lam = [c * (L * b + s1 * (b + s2 * bb)) for s1 in (1, -1) for s2 in (1, -1)]
    return np.sort(np.array(lam))


def _frozen(a: np.ndarray) -> np.ndarray:
    return frozen(a, np.float64)


@dataclass(frozen=True, eq=False)
class GainCertificate:
    """Result of :func:`certify_gains`: conditions G1–G6, key numbers and a verdict.

    Attributes
    ----------
    n : int
        Robot count, 2 … 50.
    L : float
        The paper's scaling factor of (65), 1 < L ≤ 3.
    gains : Gains
        The certified gains.
    omega_peak : float or None
        The trajectory's sup_t |ω_id(t)| (rad/s), if given.
    S_G : ndarray, shape (n, n)
        Synchronization matrix ((32) for n = 3, or the explicit one), dimensionless.
    S_G_eigenvalues : ndarray, shape (n,)
        Eigenvalues of S_G, ascending.
    S_G_minors : tuple of float
        Leading principal minors (:func:`sync_matrix_minors`; closed form for the paper's
        S_G with n ≤ 3).
    sync_rates : ndarray, shape (n,)
        k·λ(S_G)/n (1/s), ascending: convergence rates of the l-errors in (51).
    omega_bar : float
        ω̄ = L·k·β/(2n) of (65) (rad/s).
    Q3 : ndarray, shape (2n, 2n)
        The matrix (63) (1/s).
    Q3_eigenvalues : ndarray, shape (2n,)
        Eigenvalues of Q3, ascending (1/s).
    paper_eigenvalues : ndarray of shape (2n,), or None
        The closed form (66) (n = 3), ω̄ ± (k/(2n))(β ± β̄) (n = 2), or
        ω̄ ± (k/(2n))·{β − β̄, β + (n − 1)β̄} (n ≥ 4), ascending (1/s); None unless
        μ = β and μ̄ = β̄ with the paper's S_G.
    paper_interval : Interval
        The paper's interval for β̄ as printed: (69) for n = 3, the n = 2 time-varying
        interval (−(L−1)β, (L−1)β) for n = 2, and (70) generalized for n ≥ 4:
        (max(−(L−1)β, −(L+1)β/(n−1)), (L−1)β/(n−1)) without 0 (formations §2.1).
    paper_interval_time_invariant : Interval or None
        The paper's n = 2 time-invariant interval (−β, β); None for n = 3.
    exact_Q3_interval : Interval
        β̄ for which all closed-form eigenvalues are > 0 (for μ = β, μ̄ = β̄):
        (max(−(L−1), −(L+1)/(n−1))·β, (L−1)β/(n−1)) for n ≥ 3. Unlike (69) it contains 0.
    S_G_interval : Interval
        β̄ for which S_G ≻ 0 when μ = β, μ̄ = β̄: (−β/(n−1), β); (−β/2, β) for n = 3.
    admissible : Interval
        Recommended set: ``S_G_interval`` ∩ ``paper_interval`` (:func:`admissible_beta_bar`).
    conditions : tuple of Condition
        G1 … G8 in order; see :meth:`condition`.
    in_paper_interval : bool
        β̄ (and μ̄ for n ≥ 3) lie in ``paper_interval``; False for an explicit S_G.
    paper_interval_admits_unstable : bool
        The paper's rule G5 holds but S_G is not positive definite (G2 fails): the gains
        pass the paper's design rule yet the closed loop is not stable.
    uncoupled : bool
        All off-diagonal S_G entries are 0: uncoupled trackers, no synchronization.
    verdict : bool
        The recommended runtime check: every condition in ``required`` that was evaluated
        holds (G3 standing in for G5 for the uncoupled ablation).
    reasons : tuple of str
        Human-readable explanations of the verdict and warnings.
    required : tuple of str
        The conditions the verdict needs: G1, G2, G5, G6, G8, and G7 in mode B.
    dt : float or None
        The control period used for G8 (s).
    coupling : str
        ``"paper"`` (S_G from μ, μ̄, β, β̄) or ``"matrix"`` (an explicit S_G).
    """

    n: int
    L: float
    gains: Gains
    omega_peak: float | None
    S_G: np.ndarray
    S_G_eigenvalues: np.ndarray
    S_G_minors: tuple[float, ...]
    sync_rates: np.ndarray
    omega_bar: float
    Q3: np.ndarray
    Q3_eigenvalues: np.ndarray
    paper_eigenvalues: np.ndarray | None
    paper_interval: Interval
    paper_interval_time_invariant: Interval | None
    exact_Q3_interval: Interval
    S_G_interval: Interval
    admissible: Interval
    conditions: tuple[Condition, ...]
    in_paper_interval: bool
    paper_interval_admits_unstable: bool
    uncoupled: bool
    verdict: bool
    reasons: tuple[str, ...]
    required: tuple[str, ...] = ("G1", "G2", "G5", "G6")
    dt: float | None = None
    coupling: str = "paper"

    def condition(self, name: str) -> Condition:
        """Return the condition called ``name`` (``"G1"`` … ``"G8"``)."""
        for c in self.conditions:
            if c.name == name:
                return c
        raise KeyError(f"name: expected one of G1..G8, got {name!r}")

    def summary(self) -> str:
        """Return a readable multi-line table of the certificate."""
        g = self.gains
        eq = ("(70)" if self.n == 3 and self.L == 2.0 else "(69)" if self.n == 3 else
              "(n = 2)" if self.n == 2 else f"((70) for n = {self.n})")
        entries = (f"μ = {_f(g.mu)}, μ̄ = {_f(g.mu_bar)}, β = {_f(g.beta_g)}, "
                   f"β̄ = {_f(g.beta_bar)}" if self.coupling == "paper" else
                   f"S_G explicit {self.n} × {self.n} (β = min diag = {_f(g.beta_g)})")
        lines = [
            f"Gain certificate: n = {self.n} robots, L = {_f(self.L)}",
            f"  gains      k = {_f(g.k)} 1/s, {entries}, k_q = {_fl(np.array(g.k_q))} 1/s",
            f"  eig(S_G)   {_fl(self.S_G_eigenvalues)}",
            f"  sync rates {_fl(self.sync_rates)} 1/s  (k·λ(S_G)/n)",
            f"  ω̄          {_f(self.omega_bar)} rad/s  (Lkβ/(2n))"
            + ("" if self.omega_peak is None else f",  sup|ω_id| = {_f(self.omega_peak)} rad/s"),
            f"  eig(Q3)    {_fl(self.Q3_eigenvalues)} 1/s",
            (f"  β̄ intervals (μ = β, μ̄ = β̄): paper {eq} {self.paper_interval}"
             if self.coupling == "paper" else
             "  β̄ intervals: for the paper's S_G only (this one is explicit); for its β: "
             f"paper {eq} {self.paper_interval}")
            + ("" if self.paper_interval_time_invariant is None else
               f" (time-invariant {self.paper_interval_time_invariant})")
            + f", exact Q3 ≻ 0 {self.exact_Q3_interval}, S_G ≻ 0 {self.S_G_interval}, "
            f"recommended {self.admissible}",
            "  condition",
        ]
        title = dict(_TITLE)
        if not _closed_minors(g, self.n):
            title["G2"] = "S_G ≻ 0 (eigenvalues)"
        lines += [f"  {c.mark} {c.name}  {title[c.name]}: {c.detail}" for c in self.conditions]
        g5 = "G3" if self.uncoupled and self.verdict else "G5"
        extra = [c.name for c in self.conditions if c.name in self.required
                 and c.name not in ("G1", "G2", "G5") and c.satisfied is not None]
        used = " ∧ ".join(["G1", "G2", g5, *extra])
        lines.append(f"  verdict: {'PASS' if self.verdict else 'FAIL'} ({used})")
        lines += [f"  - {r}" for r in self.reasons]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Return the certificate as JSON-serialisable plain types (lists, floats, str…)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


def straight_time(traj, duration: float, dt: float = 0.05) -> float:
    """Longest interval on which some robot's reference does not turn (input of G7).

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired cluster trajectory.
    duration : float
        Checked interval [0, duration] (s), > 0.
    dt : float
        Sampling step (s), > 0.

    Returns
    -------
    float
        The longest span (s) over which |ω_id| < 1e-6 rad/s for one robot (or its tangent
        is undefined); 0 if the references always turn.
    """
    from .trajectories import robot_references

    duration = positive(duration, "duration")
    dt = positive(dt, "dt")
    t = np.linspace(0.0, duration, math.ceil(duration / dt) + 1)
    ref = robot_references(traj, t)
    still = (np.abs(ref.omega) < _STRAIGHT_EPS) | ~ref.defined  # (T, n)
    longest = 0.0
    for i in range(still.shape[1]):  # n ≤ a few tens: a loop over robots, not samples
        edges = np.diff(np.r_[0, still[:, i].astype(np.int8), 0])
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        if starts.size:
            spans = t[np.minimum(stops, t.size - 1)] - t[starts]
            longest = max(longest, float(spans.max()))
    return longest


def certify_gains(
    gains: Gains, n: int = 3, L: float = 2.0, omega_peak: float | None = None, *,
    dt: float | None = None, mode: str | None = None, straight: float | None = None,
) -> GainCertificate:
    """Check the stability conditions G1–G8 of spec §2.12 and formations §2.1 for ``gains``.

    Parameters
    ----------
    gains : Gains
        The controller gains: the paper's S_G pattern, or an explicit S_G (``Gains(S_G=...)``,
        a ``graph`` or ``matrix`` coupling), for which G5 is judged on Q3 ≻ 0.
    n : int
        Robot count, 2 … 50.
    L : float
        The paper's scaling factor of (65), 1 < L ≤ 3; ω̄ = L·k·β/(2n) (rad/s).
    omega_peak : float, optional
        The trajectory's sup_t |ω_id(t)| (rad/s), finite and ≥ 0. Without it G6 is not
        evaluated.
    dt : float, optional
        Control period T (s), > 0, for the sampled-data condition G8; not evaluated
        without it.
    mode : {"A", "B", "C", "classic"}, optional
        Joining mode: G7 fails the verdict in mode B only.
    straight : float, optional
        Longest time (s) the reference goes without turning (:func:`straight_time`), for
        G7; not evaluated without it.

    Returns
    -------
    GainCertificate
        Conditions, key numbers, verdict (G1 ∧ G2 ∧ G5 ∧ G6 ∧ G8, and G7 in mode B; for the
        uncoupled ablation μ̄ = β̄ = 0, which the printed interval excludes, G3 replaces
        G5) and reasons.

    Raises
    ------
    TypeError
        If ``gains`` is not a :class:`~clustersync.gains.Gains`.
    ShapeError
        If ``n`` is not an integer in 2 … 50, ``gains.k_q`` does not have 1 or n values, or
        an explicit S_G is not n × n.
    RangeError
        If ``L`` is outside (1, 3] or ``omega_peak`` is not finite and ≥ 0.
    """
    if not isinstance(gains, Gains):
        raise TypeError(f"gains: expected a clustersync.gains.Gains, got {type(gains).__name__}")
    n = check_robot_count(n)
    L = _check_L(L)
    if omega_peak is not None:
        omega_peak = positive(omega_peak, "omega_peak", allow_zero=True)
    if dt is not None:
        dt = positive(dt, "dt")
    if straight is not None:
        straight = positive(straight, "straight", allow_zero=True)
    if mode is not None and mode not in ("A", "B", "C", "classic"):
        raise RangeError(f"mode: expected one of 'A', 'B', 'C', 'classic', got {mode!r}")

    k, b, bb, mb = gains.k, gains.beta_g, gains.beta_bar, gains.mu_bar
    c = k / (2 * n)
    S = gains.sync_matrix(n)
    lam_s = np.linalg.eigvalsh(S)
    omega_bar = gains.omega_bar(n, L)
    Q3 = q3_matrix(gains, n, L)
    lam_q = np.linalg.eigvalsh(Q3)
    minors = sync_matrix_minors(gains, n)
    explicit = gains.S_G is not None
    couplings = (bb,) if n == 2 else (bb, mb)
    uncoupled = bool(np.all(_off_diagonal(S) == 0.0))

    # G1
    k_q = gains.heading_gains(n)
    g1 = Condition("G1", bool(k > 0 and np.all(k_q > 0)),
                   f"k = {_f(k)} 1/s, k_q = {_fl(k_q)} 1/s")

    # G2
    if _closed_minors(gains, n):
        names = ("β", "β² − β̄²") if n == 2 else ("μ", "μβ − μ̄²",
                                                  "(β − β̄)(μ(β + β̄) − 2μ̄²)")
        g2_ok = all(m > 0 for m in minors)
        g2 = Condition("G2", g2_ok, ", ".join(
            f"{nm} = {_f(m)} {'>' if m > 0 else '≤'} 0"
            for nm, m in zip(names, minors, strict=True)) + f"; eig(S_G) = {_fl(lam_s)}")
    else:  # formations §2.1: the eigenvalues, not a closed formula
        g2_ok = bool(lam_s[0] > 0)
        g2 = Condition("G2", g2_ok, f"λ_min(S_G) = {_f(lam_s[0])} {'>' if g2_ok else '≤'} 0; "
                       f"eig(S_G) = {_fl(lam_s)}")

    # G3
    need = c * float(np.max(np.abs(lam_s)))
    g3_ok = bool(lam_q[0] > 0)
    g3 = Condition("G3", g3_ok,
                   f"min eig(Q3) = {_f(lam_q[0])} 1/s; ω̄ = {_f(omega_bar)} "
                   f"{'>' if omega_bar > need else '≤'} (k/(2n))·max|λ(S_G)| = {_f(need)}; "
                   f"(64) ω̄ {'>' if omega_bar > c * S[0, 0] else '≤'} "
                   f"k{'S_11' if explicit else 'β' if n == 2 else 'μ'}/(2n) = "
                   f"{_f(c * S[0, 0])}")

    # G4
    mismatch = [] if n == 2 else [
        f"{a} = {_f(x)} ≠ {z} = {_f(y)}"
        for a, x, z, y in (("μ", gains.mu, "β", b), ("μ̄", mb, "β̄", bb))
        if not math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-15)
    ]
    if explicit:
        mismatch = ["an explicit S_G (graph or matrix coupling) is not described by μ, μ̄, β, "
                    "β̄"]
    closed_form = not mismatch  # (66) holds whenever μ = β and μ̄ = β̄
    why_not = mismatch + ([] if b > 0 else [f"β = {_f(b)} ≤ 0"])
    paper_applies = not why_not
    head = f"ω̄ = Lkβ/(2n) = {_f(omega_bar)} rad/s with L = {_f(L)} ∈ (1, 3]"
    # an explicit S_G has no μ, μ̄, β, β̄ to parametrise: G4 is not applicable, not failed
    g4 = Condition("G4", None if explicit else paper_applies, head + (
        "; the closed forms (66)–(70) apply" if paper_applies else
        "; " + ", ".join(why_not) + ": (66)–(70) do not apply, G5 falls back to Q3 ≻ 0"
    ))

    # G5
    paper = _paper_interval(b, n, L)
    in_paper = not explicit and all(x in paper for x in couplings)
    label = "β̄" if n == 2 else "β̄, μ̄"
    if paper_applies:
        g5 = Condition("G5", in_paper, f"{label} = {', '.join(_f(x) for x in couplings)} "
                       f"{'∈' if in_paper else '∉'} {paper}")
    else:
        g5 = Condition("G5", g3_ok, f"paper's interval not applicable; Q3 ≻ 0 numerically: "
                       f"{g3_ok} (min eig(Q3) = {_f(lam_q[0])})")

    # G6
    if omega_peak is None:
        g6 = Condition("G6", None, f"not evaluated: pass omega_peak = sup|ω_id| (rad/s) to "
                       f"compare with ω̄ = {_f(omega_bar)} rad/s")
    else:
        ok = omega_peak <= omega_bar
        g6 = Condition("G6", ok, f"sup|ω_id| = {_f(omega_peak)} rad/s "
                       f"{'≤' if ok else '>'} ω̄ = {_f(omega_bar)} rad/s")

    # G7
    if straight is None:
        g7 = Condition("G7", None, "not evaluated: pass straight = the longest time without "
                       "turning (straight_time)")
    else:
        turns = straight < STRAIGHT_MIN
        g7 = Condition("G7", turns, f"longest stretch with ω_id = 0: {_f(straight)} s "
                       f"{'<' if turns else '≥'} {_f(STRAIGHT_MIN)} s")

    # G8
    if dt is None:
        g8 = Condition("G8", None, "not evaluated: pass dt = the control period (s)")
        step_gain = heading_step = math.nan
    else:
        step_gain = dt * k * float(lam_s[-1]) / n
        heading_step = float(dt * np.max(k_q))
        ok8 = 0.0 < step_gain < 2.0 and 0.0 < heading_step < 2.0
        g8 = Condition("G8", ok8, f"T = {_f(dt)} s: T·k·λ_max(S_G)/n = {_f(step_gain)}, "
                       f"T·max k_qi = {_f(heading_step)} (both must lie in (0, 2))")

    conditions = (g1, g2, g3, g4, g5, g6, g7, g8)
    g7_required = mode == "B"
    common = (g1, g2, g6, g8) + ((g7,) if g7_required else ())
    required = (*common[:2], g5, *common[2:])
    verdict = all(cnd.satisfied is not False for cnd in required)
    # The paper's own ablation (μ̄ = β̄ = 0, "3 uncoupled systems") is stable although the
    # printed interval excludes 0; certify it on G3 instead of G5.
    uncoupled_ok = uncoupled and all(cnd.satisfied is not False for cnd in (g3, *common))
    verdict = verdict or uncoupled_ok
    admits_unstable = bool(g5.satisfied and not g2_ok)
    recommended = _recommended(b, n, L) if b > 0 else Interval(0.0, 0.0)

    reasons = [f"{cnd.name} fails: {cnd.detail}" for cnd in required
               if cnd.satisfied is False and not (uncoupled_ok and cnd is g5)]
    if admits_unstable:
        rule = f"the paper's interval {paper}" if paper_applies else "Q3 ≻ 0 (63)"
        reasons.append(
            f"{rule} admits these gains but S_G is not positive definite "
            f"(λ_min(S_G) = {_f(lam_s[0])} ≤ 0): the paper's rule is not sufficient and the "
            f"closed loop diverges (spec §4 gain sweep); recommended β̄ = μ̄ ∈ {recommended}"
        )
    if uncoupled:
        stable = "stable" if g2_ok and g3_ok else "not certified stable"
        excl = (" The paper's interval excludes 0 only because it assumes β̄ ≠ 0, so G5 "
                "fails as printed; the verdict uses G3 (Q3 ≻ 0) instead."
                if paper.excludes_zero and paper_applies else "")
        zero = ("S_G diagonal" if explicit else "β̄ = 0" if n == 2 else "μ̄ = β̄ = 0")
        reasons.append(f"{zero}: uncoupled trackers (no synchronization), {stable} "
                       f"(S_G ≻ 0: {g2_ok}, Q3 ≻ 0: {g3_ok}).{excl}")
    if omega_peak is not None and not g6.satisfied:
        reasons.append(f"the trajectory turns faster than the gains allow: sup|ω_id| = "
                       f"{_f(omega_peak)} rad/s > ω̄ = {_f(omega_bar)} rad/s; raise k·β or "
                       f"slow the trajectory")
    if paper_applies and g2_ok and not in_paper and not uncoupled:
        reasons.append("S_G ≻ 0 but outside the paper's interval: its upper bound is "
                       "conservative (spec §4: β̄ = 0.9β converges, slowly)")
    if not paper_applies:
        what = ("the paper's S_G with μ = β and μ̄ = β̄, and an explicit S_G is not of that "
                "form" if explicit else "μ = β and μ̄ = β̄, which these gains do not meet")
        reasons.append(f"choice beyond the paper: (66)–(70) assume {what}, so G5 is judged on "
                       "Q3 ≻ 0 (63) evaluated numerically instead of the printed interval (70)")
    if g7.satisfied is False:
        what = ("fails in mode B: the lateral error is undamped there (spec S5); use mode A "
                "or a turning reference" if g7_required else
                "warning: in mode B the lateral error would be undamped (spec S5)")
        reasons.append(f"G7 {what}; the reference goes {_f(straight)} s without turning")
    if g8.satisfied is False:
        reasons.append("G8: the sampled loop is unstable at this control rate: lower k, "
                       "k_q or the S_G entries, or raise controller.rate_hz")
    elif g8.satisfied and max(step_gain, heading_step) > 1.0:
        reasons.append(f"G8 warning: T·k·λ_max/n = {_f(step_gain)}, T·k_q = "
                       f"{_f(heading_step)}: above 1 the error changes sign every step "
                       "(oscillates); raise controller.rate_hz")
    if verdict:
        names = ["G1", "G2", "G3" if uncoupled_ok else "G5"]
        names += [c.name for c in (g6, g7, g8) if c in required and c.satisfied is not None]
        skipped = [c.name for c in (g6, g7, g8) if c in required and c.satisfied is None]
        used = ", ".join(names) + (f" ({', '.join(skipped)} not evaluated)" if skipped else "")
        reasons.insert(0, f"certified: {used} hold")

    return GainCertificate(
        n=n, L=L, gains=gains, omega_peak=omega_peak,
        S_G=_frozen(S), S_G_eigenvalues=_frozen(lam_s), S_G_minors=minors,
        sync_rates=_frozen(k * lam_s / n), omega_bar=omega_bar,
        Q3=_frozen(Q3), Q3_eigenvalues=_frozen(lam_q),
        paper_eigenvalues=_frozen(_paper_eigenvalues(gains, n, L)) if closed_form else None,
        paper_interval=paper,
        paper_interval_time_invariant=Interval(-b, b) if n == 2 else None,
        exact_Q3_interval=_exact_q3_interval(b, n, L),
        S_G_interval=_sync_matrix_interval(b, n),
        admissible=recommended,
        conditions=conditions, in_paper_interval=in_paper,
        paper_interval_admits_unstable=admits_unstable, uncoupled=uncoupled,
        verdict=verdict, reasons=tuple(reasons),
        required=tuple(c.name for c in required), dt=dt, coupling=gains.coupling,
    )
