"""Singularity, conditioning and operational limits of formations (spec §2.6, formations §1.2).

How close a formation is to the cluster-space singularities (robot 1 on the centroid, a
collinear triangle, coincident robots), cond(J), and the operational limits a desired
formation should respect (robots 0.3 m apart, the triangle's shape angle away from 0 and π,
robot 1 at least 0.1 m from the centroid for the ``frame`` definition). θ_c is the spec's
angle, clockwise from +y (§2.3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .kinematics import (  # pair_distances is re-exported: it is a conditioning check too
    DEF_FRAME,
    DEF_TRIANGLE,
    _cluster_input,
    cluster_forward,
    cluster_inverse,
    cluster_jacobian,
    definition_code,
    pair_distances,
)

__all__ = ["ConditioningReport", "OperationalLimits", "check_operational_limits",
           "formation_conditioning", "pair_distances"]


@dataclass(frozen=True)
class OperationalLimits:
    """Operational limits a formation should respect (spec §2.6, [D]).

    Parameters
    ----------
    min_side : float
        Minimum robot-to-robot distance p, q (n = 3) or 2d (n = 2), in m. Default 0.3 m
        (a Burger's radius is 0.105 m).
    beta_min, beta_max : float
        Allowed range of |β_c| in rad, default [0.35, π − 0.35], away from collinear
        (sin β_c = 0) and from robot 1 at the midpoint (β_c → π).
    max_condition : float
        Largest acceptable cond(J) (2-norm). Default 150: cond(J) ≈ 10 for a well-shaped
        triangle and 133 at β_c = π − 0.3 (p = 0.5, q = 0.6).
    min_d1 : float
        Smallest distance d_1 from robot 1 to the centroid (m) of a ``frame`` formation,
        default 0.1 m (formations spec §1.2): θ_c is undefined at d_1 = 0.

    Notes
    -----
    For n ≥ 4 (``frame``) ``min_side`` applies to every pair of robots.
    """

    min_side: float = 0.3
    beta_min: float = 0.35
    beta_max: float = math.pi - 0.35
    max_condition: float = 150.0
    min_d1: float = 0.1


@dataclass(frozen=True)
class ConditioningReport:
    """What is close to singular in a batch of formations (arrays have the batch shape).

    Attributes
    ----------
    sides : dict of str to ndarray
        ``{"p": ..., "q": ...}`` (n = 3) or ``{"2d": ...}`` (n = 2), m.
    sin_beta : ndarray or None
        |sin β_c| (n = 3).
    median : ndarray or None
        Distance from robot 1 to the midpoint of robots 2 and 3, R/2 (m) (n = 3).
    condition : ndarray
        cond(J) in the 2-norm.
    margins : dict of str to ndarray
        Signed margin of each check against :class:`OperationalLimits` (positive = inside).
    near_singular : ndarray of bool
        True where any margin is negative.
    """

    sides: dict[str, np.ndarray]
    sin_beta: np.ndarray | None
    median: np.ndarray | None
    condition: np.ndarray
    margins: dict[str, np.ndarray] = field(default_factory=dict)
    near_singular: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def reasons(self) -> list[str]:
        """Human-readable list of the checks that fail anywhere in the batch (worst value)."""
        out = []
        for key, margin in self.margins.items():
            worst = float(np.min(margin))
            if worst < 0:
                out.append(f"{key}: margin {worst:.4g} (outside the operational limits)")
        return out


def formation_conditioning(
    poses: np.ndarray, limits: OperationalLimits | None = None, *,
    definition: str | None = None,
) -> ConditioningReport:
    """Report how close formations are to the cluster-space singularities (spec §2.6).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Robot poses (m, m, rad).
    limits : OperationalLimits, optional
        Thresholds; defaults to :class:`OperationalLimits()`.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition; the default as in :func:`cluster_forward`.

    Returns
    -------
    ConditioningReport
        Distances, |sin β_c|, the robot-1-to-midpoint distance, cond(J) and signed margins;
        ``near_singular`` flags formations outside the limits. For the ``frame`` definition
        the checks are the closest pair (``min_pair``) and robot 1's distance to the
        centroid (``d_1``).
    """
    lim = limits or OperationalLimits()
    c = cluster_forward(poses, definition=definition)
    J = cluster_jacobian(poses, definition=definition)
    cond = np.linalg.cond(J)
    batch = c.shape[:-1]
    n = c.shape[-1] // 3
    if definition_code(n, definition) == DEF_FRAME:
        closest, _ = pair_distances(np.asarray(poses, dtype=np.float64))
        sides = {"min_pair": closest}
        sinb = median = None
        margins = {"min_pair": closest - lim.min_side, "d_1": c[..., 3 + n] - lim.min_d1}
    elif n == 3:
        p, q, beta = c[..., 6], c[..., 7], c[..., 8]
        sides = {"p": p, "q": q}
        sinb = np.abs(np.sin(beta))
        median = 0.5 * np.sqrt(p**2 + q**2 + 2 * p * q * np.cos(beta))
        ab = np.abs(beta)
        margins = {
            "p": p - lim.min_side,
            "q": q - lim.min_side,
            "beta_c": np.minimum(ab - lim.beta_min, lim.beta_max - ab),
            "median": median - 0.5 * lim.min_side,
        }
    else:
        sides = {"2d": 2 * c[..., 5]}
        sinb = median = None
        margins = {"2d": 2 * c[..., 5] - lim.min_side}
    margins["condition"] = lim.max_condition - cond
    near = np.zeros(batch, dtype=bool)
    for m in margins.values():
        near |= m < 0
    return ConditioningReport(sides, sinb, median, cond, margins, near)


def check_operational_limits(
    c: np.ndarray, limits: OperationalLimits | None = None, name: str = "c", *,
    definition: str | None = None,
) -> list[str]:
    """List violations of the operational limits by (desired) formations.

    Parameters
    ----------
    c : array_like, shape (..., 3n)
        Cluster vectors, e.g. a desired trajectory sampled in time.
    limits : OperationalLimits, optional
        Thresholds; defaults to :class:`OperationalLimits()`.
    name : str
        Name used in the messages.
    definition : {"triangle", "pair", "frame"}, optional
        Cluster definition of ``c``; the default as in :func:`cluster_forward`.

    Returns
    -------
    list of str
        One message per violated limit with the worst value, empty if all hold.

    Raises
    ------
    RangeError, SingularFormationError
        p, q, d or d_1 ≤ 0 or at the singular set: no formation exists there at all.
    """
    c, n, code = _cluster_input(c, name, definition, True)
    lim = limits or OperationalLimits()
    out = []
    if code == DEF_FRAME:
        d1 = float(np.min(c[..., 3 + n]))
        if d1 < lim.min_d1:
            out.append(f"{name}: d_1 = {d1:.4g} m (robot 1 to the centroid) is below "
                       f"min_d1 = {lim.min_d1} m")
        pos = cluster_inverse(c, definition="frame")
        closest, pair = pair_distances(pos)
        k = np.unravel_index(int(np.argmin(closest)), closest.shape)
        if float(closest[k]) < lim.min_side:
            i, j = pair[k]
            out.append(f"{name}: robots {i + 1} and {j + 1} are {float(closest[k]):.4g} m "
                       f"apart, below min_side = {lim.min_side} m")
    elif code == DEF_TRIANGLE:
        for k, var in ((6, "p"), (7, "q")):
            lo = float(np.min(c[..., k]))
            if lo < lim.min_side:
                out.append(f"{name}: {var} = {lo:.4g} m is below min_side = {lim.min_side} m")
        ab = np.abs(c[..., 8])
        if float(ab.min()) < lim.beta_min or float(ab.max()) > lim.beta_max:
            out.append(f"{name}: |beta_c| spans [{float(ab.min()):.4g}, {float(ab.max()):.4g}] "
                       f"rad, outside [{lim.beta_min:.4g}, {lim.beta_max:.4g}]")
    else:
        lo = 2 * float(np.min(c[..., 5]))
        if lo < lim.min_side:
            out.append(f"{name}: robot distance 2d = {lo:.4g} m is below min_side = "
                       f"{lim.min_side} m")
    return out
