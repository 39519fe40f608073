"""Controller gains of the paper: k, the synchronization matrix S_G, k_qi and the cluster K.

Symbols (spec §2.8–2.9, §2.12). The paper names the S_G entries μ, μ̄, β, β̄; the shape angle
of the cluster is also called β, so in code the gains are ``beta_g`` / ``beta_bar`` and the
shape angle is ``beta_c``.

S_G (32) for n = 3 robots (robot 1 is the apex of the shape angle)::

    [[mu,     mu_bar,   mu_bar  ],
     [mu_bar, beta_g,   beta_bar],
     [mu_bar, beta_bar, beta_g  ]]

and for n = 2 robots ``[[beta_g, beta_bar], [beta_bar, beta_g]]`` (spec §5 #14).

For n ≥ 4 the ``paper`` form keeps robot 1's row (μ, μ̄, …, μ̄) and puts β on the rest of the
diagonal and β̄ off it (formations spec §2):
S_G = [[μ, μ̄ 1ᵀ], [μ̄ 1, (β − β̄) I_{n−1} + β̄ 1 1ᵀ]]. A coupling graph
(:func:`graph_sync_matrix`, S_G = diag(σ) − W) or a full matrix can be given instead
(``Gains(S_G=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ._validate import finite, positive, positive_array
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError

#: Robot counts a formation may have: 2 up to MAX_ROBOTS. Twenty is the Robotarium's fleet;
#: 50 leaves room for larger simulated teams while a step stays O(n²) ≈ 2,500 S_G products.
MIN_ROBOTS = 2
MAX_ROBOTS = 50


def n_position_vars(n: int) -> int:
    """Number of controlled (position) cluster variables of ``n`` robots: 2n.

    (x_c, y_c, θ_c) and the 2n − 3 shape variables: (p, q, β_c) for the n = 3 triangle,
    (d) for a pair, (d_1, a_2, b_2, …, a_{n−1}, b_{n−1}) for the ``frame`` definition.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    int
    """
    return 2 * check_robot_count(n)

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
    """Return ``n`` if it is a supported robot count (2 … :data:`MAX_ROBOTS`), else raise."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not (
            MIN_ROBOTS <= n <= MAX_ROBOTS):
        raise ShapeError(f"n: expected an integer number of robots in [{MIN_ROBOTS}, "
                         f"{MAX_ROBOTS}], got {n!r}")
    return int(n)


def paper_sync_matrix(n: int, mu: float, mu_bar: float, beta_g: float,
                      beta_bar: float) -> np.ndarray:
    """S_G of the paper's pattern for ``n`` robots (formations spec §2), shape ``(n, n)``.

    Parameters
    ----------
    n : int
        Robot count, 2 … :data:`MAX_ROBOTS`. n = 2 gives ``[[β, β̄], [β̄, β]]`` (spec §5 #14)
        and n = 3 exactly (32).
    mu, mu_bar, beta_g, beta_bar : float
        μ (robot 1's diagonal), μ̄ (robot 1's couplings), β (the other diagonal entries) and
        β̄ (the other couplings), dimensionless.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric. For n ≥ 3 its eigenvalues are β − β̄ (n − 2 times) and those of
        [[μ, μ̄√(n−1)], [μ̄√(n−1), β + (n−2)β̄]].
    """
    n = check_robot_count(n)
    if n == 2:
        return np.array([[beta_g, beta_bar], [beta_bar, beta_g]])
    S = np.full((n, n), float(beta_bar))
    np.fill_diagonal(S, beta_g)
    S[0, 1:] = S[1:, 0] = mu_bar
    S[0, 0] = mu
    return S


#: Named coupling graphs of :func:`graph_sync_matrix`.
GRAPH_TOPOLOGIES = ("ring", "complete", "path", "star")


def graph_edges(n: int, topology: str) -> tuple[tuple[int, int], ...]:
    """Edges (i, j), 0-based with i < j, of a named coupling graph on ``n`` robots.

    Parameters
    ----------
    n : int
        Robot count.
    topology : {"ring", "complete", "path", "star"}
        ``ring``: i — i+1 and n−1 — 0; ``path``: the ring without its closing edge;
        ``complete``: every pair; ``star``: robot 1 to every other robot.

    Returns
    -------
    tuple of (int, int)
    """
    n = check_robot_count(n)
    if topology == "complete":
        return tuple((i, j) for i in range(n) for j in range(i + 1, n))
    if topology == "path":
        return tuple((i, i + 1) for i in range(n - 1))
    if topology == "ring":
        edges = [(i, i + 1) for i in range(n - 1)]
        return tuple(edges + ([(0, n - 1)] if n > 2 else []))
    if topology == "star":
        return tuple((0, j) for j in range(1, n))
    raise RangeError(f"topology: expected one of {list(GRAPH_TOPOLOGIES)}, got {topology!r}")


def graph_sync_matrix(n: int, sigma: float | tuple[float, ...], edges, weight=1.0) -> np.ndarray:
    """S_G = diag(σ) − W of a coupling graph (formations spec §2), shape ``(n, n)``.

    Parameters
    ----------
    n : int
        Robot count.
    sigma : float or sequence of float
        Diagonal σ_i (dimensionless), one value or one per robot, each in (0, 100].
    edges : str or sequence of (int, int)
        A topology of :data:`GRAPH_TOPOLOGIES`, or 1-based robot pairs [[i, j], ...].
    weight : float or sequence of float
        Edge weights w_ij ≥ 0, one value or one per edge; W_ij = W_ji = w_ij. Positive
        weights give the negative (diffusive) off-diagonal entries that synchronize.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric.

    Raises
    ------
    RangeError, ShapeError
        A robot index outside 1..n, a self-loop, a repeated edge, a negative weight or a
        wrong number of values.
    """
    n = check_robot_count(n)
    if isinstance(edges, str):
        pairs = graph_edges(n, edges)
    else:
        pairs = []
        seen = set()
        for e, pair in enumerate(edges):
            if len(pair) != 2:
                raise ShapeError(f"edges[{e}]: expected a robot pair [i, j], got {pair!r}")
            i, j = (int(v) for v in pair)
            if not (1 <= i <= n and 1 <= j <= n):
                raise RangeError(f"edges[{e}]: robots must be in [1, {n}], got [{i}, {j}]")
            if i == j:
                raise RangeError(f"edges[{e}]: a robot cannot be coupled to itself ({i})")
            key = (min(i, j) - 1, max(i, j) - 1)
            if key in seen:
                raise RangeError(f"edges[{e}]: edge [{i}, {j}] given twice")
            seen.add(key)
            pairs.append(key)
    w = np.atleast_1d(np.asarray(weight, dtype=np.float64))
    if w.size == 1:
        w = np.full(len(pairs), w[0])
    if w.size != len(pairs):
        raise ShapeError(f"weight: expected 1 or {len(pairs)} values (one per edge), "
                         f"got {w.size}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or np.any(w > SYNC_ENTRY_MAX):
        raise RangeError(f"weight: expected edge weights in [0, {SYNC_ENTRY_MAX:g}], got "
                         f"{w.tolist()}")
    sg = np.atleast_1d(np.asarray(sigma, dtype=np.float64))
    if sg.size == 1:
        sg = np.full(n, sg[0])
    if sg.size != n:
        raise ShapeError(f"sigma: expected 1 or {n} values (one per robot), got {sg.size}")
    for x in sg:
        _bounded(float(x), "sigma", SYNC_ENTRY_MAX, signed=False)
    S = np.diag(sg)
    for (i, j), wij in zip(pairs, w, strict=False):
        S[i, j] -= wij
        S[j, i] -= wij
    return S


def _as_matrix(value) -> tuple[tuple[float, ...], ...]:
    """A validated symmetric S_G as nested tuples (entries within ±SYNC_ENTRY_MAX)."""
    S = np.asarray(value, dtype=np.float64)
    if S.ndim != 2 or S.shape[0] != S.shape[1]:
        raise ShapeError(f"S_G: expected a square n × n matrix, got shape {S.shape}")
    check_robot_count(S.shape[0])
    if not np.all(np.isfinite(S)):
        raise RangeError("S_G: entries must be finite")
    if np.any(np.abs(S) > SYNC_ENTRY_MAX):
        i, j = (int(v) for v in np.unravel_index(int(np.argmax(np.abs(S))), S.shape))
        raise RangeError(f"S_G[{i}, {j}] (robots {i + 1} and {j + 1}): expected a value in "
                         f"[{-SYNC_ENTRY_MAX:g}, {SYNC_ENTRY_MAX:g}], got {float(S[i, j]):g}")
    asym = np.abs(S - S.T)
    if np.any(asym > 1e-12 * max(1.0, float(np.abs(S).max()))):
        i, j = (int(v) for v in np.unravel_index(int(np.argmax(asym)), S.shape))
        raise RangeError(f"S_G: must be symmetric; S_G[{i}, {j}] = {float(S[i, j]):g} but "
                         f"S_G[{j}, {i}] = {float(S[j, i]):g} (robots {i + 1} and {j + 1})")
    S = 0.5 * (S + S.T)
    return tuple(tuple(float(x) for x in row) for row in S)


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
        Diagonal of the cluster gain K ≻ 0 (1/s) for the 2n position cluster variables,
        e.g. (x_c, y_c, θ_c, p, q, β) for the triangle; a scalar means ``K = K·I``.
    S_G : array_like, shape (n, n), optional
        An explicit symmetric synchronization matrix (a ``graph`` or ``matrix`` coupling),
        entries within ±:data:`SYNC_ENTRY_MAX`. It replaces the paper pattern built from
        μ, μ̄, β, β̄ and fixes the robot count; β (``beta_g``) is then set to the smallest
        diagonal entry, the conservative choice for ω̄ = Lkβ/(2n) in G3–G6.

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
    S_G: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", _bounded(self.k, "k", K_MAX, signed=False))
        if self.S_G is not None:
            S = _as_matrix(self.S_G)
            object.__setattr__(self, "S_G", S)
            object.__setattr__(self, "beta_g", min(S[i][i] for i in range(len(S))))
        for name in ("mu", "mu_bar", "beta_g", "beta_bar"):
            object.__setattr__(self, name, _bounded(getattr(self, name), name,
                                                    SYNC_ENTRY_MAX, signed=True))
        for name, hi in (("k_q", K_MAX), ("K", CLUSTER_GAIN_MAX)):
            vals = _as_tuple(getattr(self, name))
            positive_array(np.asarray(vals), name, len(vals))
            for x in vals:
                _bounded(x, name, hi, signed=False)
            object.__setattr__(self, name, vals)

    @property
    def coupling(self) -> str:
        """``"paper"`` (S_G built from μ, μ̄, β, β̄) or ``"matrix"`` (explicit ``S_G``)."""
        return "paper" if self.S_G is None else "matrix"

    def sync_matrix(self, n: int = 3) -> np.ndarray:
        """Return S_G, shape ``(n, n)``, dimensionless: (32) for n = 3, or the explicit one.

        Raises
        ------
        ShapeError
            An explicit ``S_G`` of another size than n.
        """
        n = check_robot_count(n)
        if self.S_G is not None:
            if len(self.S_G) != n:
                raise ShapeError(f"S_G: expected a {n} × {n} matrix for n = {n} robots, got "
                                 f"{len(self.S_G)} × {len(self.S_G)}")
            return np.array(self.S_G)
        return paper_sync_matrix(n, self.mu, self.mu_bar, self.beta_g, self.beta_bar)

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
        """Return diag(K) over the 2n position cluster variables, shape ``(2n,)`` (1/s)."""
        m = n_position_vars(n)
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
            Robot count.
        L : float
            The paper's scaling factor, 1 < L ≤ 3.
        """
        n = check_robot_count(n)
        L = finite(L, "L")
        if not 1.0 < L <= 3.0:
            raise RangeError(f"L: expected a value in (1, 3], got {L!r}")
        return L * self.k * self.beta_g / (2.0 * n)

    def uncoupled(self) -> Gains:
        """Return the same gains with every coupling 0 (uncoupled trackers, the ablation).

        μ̄ = β̄ = 0, and an explicit S_G keeps only its diagonal.
        """
        if self.S_G is None:
            return replace(self, mu_bar=0.0, beta_bar=0.0)
        return replace(self, mu_bar=0.0, beta_bar=0.0,
                       S_G=np.diag(np.diag(np.array(self.S_G))))
