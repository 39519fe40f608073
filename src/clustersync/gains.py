"""Controller gains of the paper: k, the synchronization matrix S_G, k_qi and the cluster K.

Symbols (spec §2.8–2.9, §2.12). The paper names the S_G entries μ, μ̄, β, β̄; the shape angle
of the cluster is also called β, so in code the gains are ``beta_g`` / ``beta_bar`` and the
shape angle is ``beta_c``.

S_G (32) for n = 3 robots (robot 1 is the apex of the shape angle)::

    [[mu,     mu_bar,   mu_bar  ],
     [mu_bar, beta_g,   beta_bar],
     [mu_bar, beta_bar, beta_g  ]]

and for n = 2 robots ``[[beta_g, beta_bar], [beta_bar, beta_g]]`` (spec §5 #14).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ._validate import finite, positive, positive_array
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError

#: Number of controlled (position) cluster variables per robot count: (x_c, y_c, θ_c, p, q, β)
#: for n = 3 and (x_c, y_c, θ_c, d) for n = 2.
N_POSITION_VARS = {2: 4, 3: 6}

#: Accepted magnitude of each gain: k ∈ (0, K_MAX], k_qi ∈ (0, K_MAX] (1/s), K entries in
#: (0, CLUSTER_GAIN_MAX] (1/s) and |μ|, |μ̄|, |β|, |β̄| ≤ SYNC_ENTRY_MAX (dimensionless).
#: A gain of 1000 1/s turns a 1 mm error into a 1 m/s command, four times a TurtleBot3's
#: top speed; at the fastest control rate (1 kHz) the sampled loop still has T·k < 2
#: (condition G8). Larger values are typing errors, and ~1e300 overflows the certificate.
K_MAX = 1000.0
CLUSTER_GAIN_MAX = 100.0
SYNC_ENTRY_MAX = 100.0


def _bounded(value: float, name: str, hi: float, *, signed: bool) -> float:
    """A finite gain in (0, hi] (or [−hi, hi] if ``signed``), else a named RangeError."""
    x = finite(value, name) if signed else positive(value, name)
    if abs(x) > hi:
        rng = f"[{-hi:g}, {hi:g}]" if signed else f"(0, {hi:g}]"
        raise RangeError(f"{name}: expected a value in {rng}, got {x!r}")
    return x


def _as_tuple(value: float | tuple[float, ...] | list[float] | np.ndarray) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    return tuple(float(x) for x in arr.ravel())


def check_robot_count(n: int) -> int:
    """Return ``n`` if it is a supported robot count (2 or 3), else raise a named error."""
    if n not in (2, 3):
        raise ShapeError(f"n: expected 2 or 3 robots, got {n!r}")
    return int(n)


@dataclass(frozen=True)
class Gains:
    """Gains of the synchronized cluster-space controller.

    Parameters
    ----------
    k : float
        Common inner-loop gain k > 0 (1/s), eqs. (34)–(38).
    mu, mu_bar, beta_g, beta_bar : float
        Entries of S_G (32) (dimensionless). Their signs are *not* restricted here; the
        certificate (:func:`clustersync.stability.certify_gains`) says whether S_G ≻ 0.
        Negative couplings are diffusive (synchronizing); zero couplings give uncoupled
        trackers.
    k_q : float or sequence of float
        Heading gains k_qi > 0 (1/s), one scalar for all robots or one per robot.
    K : float or sequence of float
        Diagonal of the cluster gain K ≻ 0 (1/s) for the position cluster variables,
        (x_c, y_c, θ_c, p, q, β) for n = 3 or (x_c, y_c, θ_c, d) for n = 2; a scalar means
        ``K = K·I``.

    Raises
    ------
    RangeError
        If k or any k_qi is not in (0, :data:`K_MAX`], any K entry not in
        (0, :data:`CLUSTER_GAIN_MAX`], or an S_G entry not in ±:data:`SYNC_ENTRY_MAX`.

    Notes
    -----
    Defaults are the spec's §3.4 values: k = 1, μ = β = 1, μ̄ = β̄ = -0.3, k_q = 1.5,
    K = 0.3·I (read from :data:`clustersync.defaults.DEFAULTS`). They satisfy G1, G2, G5
    and, for the shipped scenarios, G6.
    """

    k: float = DEFAULTS["k"]
    mu: float = DEFAULTS["mu"]
    mu_bar: float = DEFAULTS["mu_bar"]
    beta_g: float = DEFAULTS["beta_g"]
    beta_bar: float = DEFAULTS["beta_bar"]
    k_q: tuple[float, ...] = field(default=(DEFAULTS["k_q"],))
    K: tuple[float, ...] = field(default=(DEFAULTS["K"],))

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", _bounded(self.k, "k", K_MAX, signed=False))
        for name in ("mu", "mu_bar", "beta_g", "beta_bar"):
            object.__setattr__(self, name, _bounded(getattr(self, name), name,
                                                    SYNC_ENTRY_MAX, signed=True))
        for name, hi in (("k_q", K_MAX), ("K", CLUSTER_GAIN_MAX)):
            vals = _as_tuple(getattr(self, name))
            positive_array(np.asarray(vals), name, len(vals))
            for x in vals:
                _bounded(x, name, hi, signed=False)
            object.__setattr__(self, name, vals)

    def sync_matrix(self, n: int = 3) -> np.ndarray:
        """Return S_G (32), shape ``(n, n)``, dimensionless."""
        n = check_robot_count(n)
        if n == 2:
            return np.array([[self.beta_g, self.beta_bar], [self.beta_bar, self.beta_g]])
        m, mb, b, bb = self.mu, self.mu_bar, self.beta_g, self.beta_bar
        return np.array([[m, mb, mb], [mb, b, bb], [mb, bb, b]])

    def heading_gains(self, n: int = 3) -> np.ndarray:
        """Return k_qi for each robot, shape ``(n,)`` (1/s)."""
        n = check_robot_count(n)
        if len(self.k_q) == 1:
            return np.full(n, self.k_q[0])
        if len(self.k_q) != n:
            raise ShapeError(f"k_q: expected 1 or {n} values for n = {n} robots, "
                             f"got {len(self.k_q)}")
        return np.array(self.k_q)

    def cluster_gains(self, n: int = 3) -> np.ndarray:
        """Return diag(K) over the position cluster variables, shape ``(6,)`` or ``(4,)`` (1/s)."""
        n = check_robot_count(n)
        m = N_POSITION_VARS[n]
        if len(self.K) == 1:
            return np.full(m, self.K[0])
        if len(self.K) != m:
            raise ShapeError(f"K: expected 1 or {m} values for n = {n} robots, got {len(self.K)}")
        return np.array(self.K)

    def omega_bar(self, n: int = 3, L: float = 2.0) -> float:
        """Return ω̄ = L·k·β/(2n) of (65) (rad/s), the turn-rate bound of condition G6.

        Parameters
        ----------
        n : int
            Robot count, 2 or 3.
        L : float
            The paper's scaling factor, 1 < L ≤ 3.
        """
        n = check_robot_count(n)
        L = finite(L, "L")
        if not 1.0 < L <= 3.0:
            raise RangeError(f"L: expected a value in (1, 3], got {L!r}")
        return L * self.k * self.beta_g / (2.0 * n)

    def uncoupled(self) -> Gains:
        """Return the same gains with μ̄ = β̄ = 0 (three uncoupled trackers, the ablation)."""
        return replace(self, mu_bar=0.0, beta_bar=0.0)
