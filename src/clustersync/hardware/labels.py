"""Do the measured robots match their labels? (spec ``formations.md`` §3)

A start in which robot *i*'s pose arrives on robot *j*'s topic (swapped namespaces, a cyclic
relabel, a mirror-image placement) must be refused before anything moves, for any robot
count. :func:`label_assignment` compares the measured start with the reference start (the
scenario's :meth:`~clustersync.scenario.Scenario.initial_poses`: ``robots.initial_poses``, or
the desired formation at t = 0 plus ``robots.initial_offset``):

1. **Rigid alignment without reflection** (2-D Kabsch/Procrustes). For an assignment σ
   (reference robot *i* ↔ measured robot σ(i)) the cost is

   J(σ) = min over α, t of  Σᵢ ‖R(α) dᵢ + t − m_σ(i)‖² + w ℓ² Σᵢ (1 − cos(θ_σ(i) − ϑᵢ − α))

   with dᵢ, ϑᵢ the reference positions and headings, mⱼ, θⱼ the measured ones, ℓ² the mean
   squared distance of the reference robots from their centroid and w = ``heading_weight``.
   t is the centroid difference (the same for every σ) and α has a closed form: with
   centred positions as complex numbers, Z = Σᵢ 2 m̃_σ(i) conj(d̃ᵢ) + w ℓ² e^{i(θ_σ(i) − ϑᵢ)},
   α = arg Z and J = Σ|d̃|² + Σ|m̃|² + n w ℓ² − |Z|. The heading term is what tells a
   cyclic relabel of a symmetric formation (an equilateral triangle, two robots) from a
   rotated placement: a rotation turns the headings too, a relabel does not.
2. **Optimal assignment** (Hungarian method, :func:`assign`). The best σ over all
   rotations is min over α of the assignment problem of the pairwise cost matrix C(α); α is
   scanned on a 1° grid, each assignment found is re-fitted with its exact α, and the best
   assignment other than the identity comes from the identity-excluding problems
   (C(α) with one diagonal entry forbidden, for each robot).
3. **Decision**: accepted when the identity is the best assignment and beats every other
   one by a clear margin, √J(other) − √J(identity) ≥ ``margin`` × ℓ (√J in m: a swap of two
   robots a distance d apart costs about √2·d); otherwise the robots whose label differs in
   the best assignment are named, or the start is called ambiguous.

Numbers are metres and radians. Everything is NumPy; the scan is vectorised over the grid,
the assignment problems are O(n³) each, so n = 20 takes well under a second.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["HEADING_WEIGHT", "MARGIN", "LabelCheck", "assign", "assignment_cost",
           "label_assignment"]

#: Default weight w of the heading term (dimensionless).
HEADING_WEIGHT = 0.25
#: Default lead the identity needs over every other assignment, in √J, as a fraction of the
#: formation scale ℓ (dimensionless).
MARGIN = 0.25

#: Rotations scanned for the best assignment (rad): a 1° grid.
_ALPHAS = np.linspace(-np.pi, np.pi, 360, endpoint=False)


class LabelCheck(NamedTuple):
    """Result of :func:`label_assignment` (leading axes = the batch of starts).

    Attributes
    ----------
    ok : ndarray of bool, shape (...)
        True when the identity is the best assignment by the margin.
    best : ndarray of int, shape (..., n)
        The best assignment: reference robot i is measured robot ``best[..., i]``.
    residual_identity : ndarray, shape (...)
        √J of the labels as given, after the best rigid alignment (m).
    residual_other : ndarray, shape (...)
        √J of the best assignment other than the identity (m).
    other : ndarray of int, shape (..., n)
        That assignment.
    scale : ndarray, shape (...)
        ℓ, RMS distance of the reference robots from their centroid (m).
    """

    ok: np.ndarray
    best: np.ndarray
    residual_identity: np.ndarray
    residual_other: np.ndarray
    other: np.ndarray
    scale: np.ndarray


def assign(cost: np.ndarray) -> np.ndarray:
    """Minimum-cost perfect assignment of a square cost matrix (Hungarian method, O(n³)).

    The method of Kuhn–Munkres with potentials (Jonker–Volgenant style shortest
    augmenting paths), vectorised over the columns. SciPy's ``linear_sum_assignment``, when
    installed, is used instead by :func:`label_assignment` (same result, faster for n ≳ 10).

    Parameters
    ----------
    cost : ndarray, shape (n, n)
        Finite costs; row i assigned to column ``result[i]``.

    Returns
    -------
    ndarray of int, shape (n,)
        The optimal permutation.
    """
    C = np.asarray(cost, dtype=np.float64)
    n = C.shape[0]
    u = np.zeros(n + 1)
    v = np.zeros(n + 1)
    p = np.zeros(n + 1, dtype=np.int64)  # p[j]: row matched to column j (1-based, 0 = none)
    way = np.zeros(n + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(n + 1, np.inf)
        used = np.zeros(n + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            cur = C[i0 - 1] - u[i0] - v[1:]
            free = ~used[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            masked = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(masked)) + 1
            delta = masked[j1 - 1]
            u[p[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    out = np.empty(n, dtype=np.int64)
    out[p[1:] - 1] = np.arange(n)
    return out


def _solve(cost: np.ndarray) -> np.ndarray:
    try:
        from scipy.optimize import linear_sum_assignment
    except ImportError:  # scipy is optional: the pure-NumPy method gives the same answer
        return assign(cost)
    return linear_sum_assignment(cost)[1].astype(np.int64)


def _centred(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = P[..., 0] + 1j * P[..., 1]
    return z - z.mean(axis=-1, keepdims=True), P[..., 2]


def assignment_cost(measured: np.ndarray, reference: np.ndarray, sigma: np.ndarray,
                    heading_weight: float = HEADING_WEIGHT) -> np.ndarray:
    """J(σ) after the best rigid alignment (see the module docstring), batched.

    Parameters
    ----------
    measured : ndarray, shape (..., n, 3)
        Measured (x m, y m, heading rad) per labelled robot.
    reference : ndarray, shape (n, 3)
        Reference start.
    sigma : ndarray of int, shape (..., n)
        Assignments (reference robot i ↔ measured robot ``sigma[..., i]``).
    heading_weight : float
        w, weight of the heading term (dimensionless; 0 = positions only).

    Returns
    -------
    ndarray, shape (...)
        J (m²), ≥ 0.
    """
    mz, mq = _centred(np.asarray(measured, dtype=np.float64))
    dz, dq = _centred(np.asarray(reference, dtype=np.float64))
    sigma = np.asarray(sigma)
    n = dz.shape[-1]
    l2 = float(np.mean(np.abs(dz) ** 2))
    mz_s = np.take_along_axis(np.broadcast_to(mz, (*sigma.shape[:-1], n)), sigma, -1)
    mq_s = np.take_along_axis(np.broadcast_to(mq, (*sigma.shape[:-1], n)), sigma, -1)
    Z = np.sum(2 * mz_s * np.conj(dz) + heading_weight * l2 * np.exp(1j * (mq_s - dq)), -1)
    const = np.sum(np.abs(dz) ** 2) + np.sum(np.abs(mz) ** 2, -1) + n * heading_weight * l2
    return np.maximum(const - np.abs(Z), 0.0)


def _one(measured: np.ndarray, reference: np.ndarray, w: float, margin: float):
    n = reference.shape[0]
    mz, mq = _centred(measured)
    dz, dq = _centred(reference)
    l2 = float(np.mean(np.abs(dz) ** 2))
    # pairwise cost C[a, i, j] of reference i ↔ measured j under rotation alphas[a]
    rot = np.exp(1j * _ALPHAS)[:, None, None]
    C = (np.abs(rot * dz[None, :, None] - mz[None, None, :]) ** 2
         + w * l2 * (1 - np.cos(mq[None, None, :] - dq[None, :, None] - _ALPHAS[:, None, None])))
    ident = np.arange(n)
    j_id = float(assignment_cost(measured, reference, ident, w))
    big = 1e6 * (1.0 + float(C.max()))
    found: dict[tuple[int, ...], float] = {}

    def add(sig: np.ndarray) -> None:
        key = tuple(int(x) for x in sig)
        if key not in found:
            found[key] = float(assignment_cost(measured, reference, sig, w))

    best_other = np.inf
    for a in range(len(_ALPHAS)):
        sig = _solve(C[a])
        add(sig)
        lower = float(C[a][ident, sig].sum())  # no assignment at this α costs less
        if lower >= best_other:
            continue
        if np.array_equal(sig, ident):
            # the best assignment at α is the identity: the best other one forbids a diagonal
            for i in range(n):
                Ci = C[a].copy()
                Ci[i, i] = big
                add(_solve(Ci))
        best_other = min((c for k, c in found.items() if k != tuple(ident)), default=np.inf)
    others = {k: c for k, c in found.items() if k != tuple(ident)}
    other = min(others, key=others.get)
    j_other = others[other]
    best = ident if j_id <= j_other else np.array(other)
    res_id, res_other = np.sqrt(j_id), np.sqrt(j_other)
    scale = np.sqrt(l2)
    ok = bool(j_id <= j_other and res_other - res_id >= margin * scale)
    return ok, best, res_id, res_other, np.array(other), scale


def label_assignment(measured: np.ndarray, reference: np.ndarray, *,
                     heading_weight: float = HEADING_WEIGHT, margin: float = MARGIN
                     ) -> LabelCheck:
    """Check that measured robots match their labels (rigid alignment + Hungarian).

    Parameters
    ----------
    measured : ndarray, shape (..., n, 3)
        Measured start (x m, y m, heading rad), robot i on robot i's topic; n ≥ 2;
        finite. Leading axes are a batch of starts.
    reference : ndarray, shape (n, 3)
        The start the labels promise (the scenario's initial poses).
    heading_weight : float
        Weight w of the heading mismatch relative to the squared formation scale
        (dimensionless; see the module docstring).
    margin : float
        Required lead of the identity over every other assignment in √J, as a fraction of
        the formation scale ℓ (dimensionless).

    Returns
    -------
    LabelCheck

    Examples
    --------
    >>> import numpy as np
    >>> ref = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.9, 0.0]])
    >>> bool(label_assignment(ref, ref).ok)
    True
    >>> r = label_assignment(ref[[1, 2, 0]], ref)  # a cyclic relabel
    >>> bool(r.ok), r.best.tolist()
    (False, [2, 0, 1])
    """
    M = np.asarray(measured, dtype=np.float64)
    R = np.asarray(reference, dtype=np.float64)
    if R.ndim != 2 or R.shape[1] != 3 or R.shape[0] < 2 or M.shape[-2:] != R.shape:
        from ..errors import ShapeError

        raise ShapeError(f"measured, reference: expected shapes (..., n, 3) and (n, 3) with "
                         f"n >= 2, got {M.shape} and {R.shape}")
    batch = M.shape[:-2]
    flat = M.reshape((-1, *R.shape))
    rows = [_one(m, R, float(heading_weight), float(margin)) for m in flat]
    n = R.shape[0]
    return LabelCheck(np.array([r[0] for r in rows], dtype=bool).reshape(batch),
                      np.array([r[1] for r in rows], dtype=np.int64).reshape((*batch, n)),
                      np.array([r[2] for r in rows]).reshape(batch),
                      np.array([r[3] for r in rows]).reshape(batch),
                      np.array([r[4] for r in rows], dtype=np.int64).reshape((*batch, n)),
                      np.array([r[5] for r in rows]).reshape(batch))
