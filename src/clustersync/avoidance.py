"""Cluster-level clearance: the formation makes room for obstacles known ahead (safety
spec §2).

The robot-level filter (:mod:`clustersync.safety`) keeps each robot off the obstacles but can
tear the formation apart. Here the *desired* formation itself gives way: its shape is scaled,
s_d → κ(t)·s_d with κ ∈ [κ_min, 1], and its orientation may turn, θ_cd → θ_cd + ψ(t), just
enough for every desired robot position to keep a clearance from every obstacle; afterwards
κ returns to 1 and ψ to 0.

**Our policy** (spec §2 leaves it to us). The obstacles are known ahead (static, at a constant
velocity or along a piecewise path, :mod:`clustersync.obstacles`), so the policy is a
*planner run before the loop*: :func:`plan_clearance` rewrites the desired
:class:`~clustersync.trajectories.ClusterTrajectory` once, and the compiled loop tracks the
result like any other reference.

1. Sample t = 0 … duration every ``sample_dt``. A sample is *near* when the disk that holds
   every robot of the unscaled formation around its centroid comes within the clearance of
   an obstacle; elsewhere no scale or turn matters, and nothing is evaluated.
2. At near samples the desired robot positions C + κ R(ψ) r_i (r_i the robots' offsets from
   the centroid, R(ψ) the clockwise turn that θ_c → θ_c + ψ makes) are checked on a κ grid
   (step :data:`KAPPA_STEP`) for each turn of :data:`PSI_CANDIDATES` (only ψ = 0 unless
   ``rotate``). The required level κ_req(t) is the largest κ that clears; where none clears,
   it is the floor (κ_min, or higher where the formation would put two robots closer than
   ``min_distance`` or robot 1 within ``MIN_D1`` of the centroid) and the plan reports
   ``kappa_min_reached``: the robot-level filter handles the rest.
3. Samples that need a change at κ = 1, ψ = 0 form *events* (close ones merge). With
   ``rotate``, each event holds one turn ψ_e: the candidate that clears the most samples,
   then leaves the most clearance where none clears, then needs the least shrinking, then
   turns least.
4. The level is the windowed minimum L(t) = min κ_req over [t − horizon, t + T + horizon]
   (T the transition), so each change is complete ``horizon`` seconds before it is needed
   and lasts ``horizon`` after. Runs of L shorter than T, and neighbouring levels closer than
   ``_MERGE_TOL``, merge into their minimum, so a few plateaus remain.
5. κ(t) = 1 + Σ_j ΔL_j h((t − t_j)/T) and ψ(t) = Σ ±ψ_e h(…) are sums of the C² quintic
   blends of :class:`~clustersync.trajectories.Signal` (h(u) = 10u³ − 15u⁴ + 6u⁵). A blend
   is a convex combination of its two levels, so a level that clears over the window also
   clears during its blends whenever the clearance is monotone in κ (it is for a gap, a wall,
   a post beside the path). The plan is then *verified* by the exact IK at every sample
   (``min_clearance``, ``cleared``).
6. T (``transition``) keeps the extra robot speed from the shape change below
   ``extra_speed`` (default 0.3·v_max of the Burger): the fastest point of a blend moves a
   robot at 1.875·ρ·√(Δκ² + Δψ²)/T, ρ the largest robot distance from the centroid; the
   default T takes Δκ = 1 − floor and Δψ the largest candidate turn (0 if no event turns).

**Exact jets.** Scaling a shape variable s by κ is exact when s is constant wherever κ ≠ 1:
κ s = s + s_e (κ − 1), with s_e its value there, is again a Signal with quintic blends, so
values, first and second derivatives stay exact. Which variables scale: the triangle's p and
q (β_c is an angle and does not), the pair's d, every frame variable (d_1, a_i, b_i are
lengths in the cluster frame). A scaled variable that varies in time (a sinusoid, a ramp, a
morph) while κ ≠ 1 is refused by name (:func:`formation_scale_rotate`).

Layer: above formations, trajectories, kinematics and obstacles; below the scenario package.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from ._validate import as_float_array, finite
from .errors import RangeError, ShapeError
from .formations import MIN_D1, MIN_DISTANCE
from .kinematics import pair_distances, robot_positions_jet
from .obstacles import OB_CIRCLE, OB_COLS, OB_ID, OB_KIND, OB_NONE, OB_WALL
from .obstacles import clearance as obstacle_clearance
from .robots import BURGER
from .trajectories import ClusterTrajectory, Signal

__all__ = [
    "EXTRA_SPEED_FRACTION",
    "KAPPA_STEP",
    "PSI_CANDIDATES",
    "ClearanceEvent",
    "ClearancePlan",
    "formation_scale_rotate",
    "plan_clearance",
    "scaled_shape_names",
]

#: Resolution of the scale levels κ.
KAPPA_STEP = 0.01
#: Turns ψ (rad, clockwise like θ_c) tried with ``rotate``, smallest |ψ| first.
PSI_CANDIDATES = (0.0, math.pi / 12, -math.pi / 12, math.pi / 6, -math.pi / 6,
                  math.pi / 4, -math.pi / 4)
#: Default bound on the extra robot speed of a shape change, as a fraction of v_max.
EXTRA_SPEED_FRACTION = 0.3
_H_PEAK = 1.875  # max of h'(u) = 30u²(1 − u)², at u = 1/2
_MERGE_TOL = 0.05  # neighbouring levels closer than this merge into one plateau
_ONE_TOL = 1e-12  # |Σ blend heights| below this: κ is back at 1
_CHUNK = 2_000_000  # floats per clearance evaluation (bounds the planner's memory)
_MAX_POINTS = 4_000_000  # samples × robots: bounds the (T, n, 2) arrays to 64 MB each


@dataclass(frozen=True)
class ClearanceEvent:
    """One change of the formation for obstacles ahead.

    Attributes
    ----------
    start, end : float
        First blend starts, last blend ends (s); end is inf when the run ends before the
        formation has recovered (κ back to 1, ψ to 0).
    kappa : float
        Smallest scale κ held (1 if only turned).
    psi : float
        Largest-magnitude turn ψ held (rad, clockwise like θ_c; 0 if only scaled).
    obstacles : tuple of int
        Obstacle numbers (``OB_ID``) that the unchanged formation would have come within
        the clearance of.
    kappa_min_reached : bool
        At some sample even the floor κ (and every ψ) did not clear.
    """

    start: float
    end: float
    kappa: float
    psi: float
    obstacles: tuple[int, ...]
    kappa_min_reached: bool


@dataclass(frozen=True)
class ClearancePlan:
    """Result of :func:`plan_clearance`.

    Attributes
    ----------
    trajectory : ClusterTrajectory
        The planned desired trajectory; the input object itself when nothing changes.
    times : ndarray, shape (T,)
        Planning samples (s), 0 … duration.
    kappa, psi : ndarray, shape (T,)
        κ(t) (1) and ψ(t) (rad) at ``times``, for the figures.
    kappa_signal, psi_signal : Signal
        κ(t) = 1 + Σ blends and ψ(t) = Σ blends, as applied.
    kappa_min_reached : bool
        Somewhere even the floor κ (and every ψ) does not clear; the robot-level filter has
        to do the rest there.
    events : tuple of ClearanceEvent
        The changes, in time order (empty when nothing changes).
    transition : float
        Blend duration T used (s).
    min_clearance : float
        Smallest clearance (m) of the planned desired robot positions to any obstacle rim
        or wall over ``times`` (exact IK; inf without obstacles).
    cleared : bool
        ``min_clearance`` ≥ the requested clearance (within 1e-9 m) at every sample.
    """

    trajectory: ClusterTrajectory
    times: np.ndarray
    kappa: np.ndarray
    psi: np.ndarray
    kappa_signal: Signal
    psi_signal: Signal
    kappa_min_reached: bool
    events: tuple[ClearanceEvent, ...]
    transition: float
    min_clearance: float
    cleared: bool


# ---------------------------------------------------------------------------------------
# exact scaling and turning of a desired trajectory


def scaled_shape_names(trajectory: ClusterTrajectory) -> tuple[str, ...]:
    """Shape variables that scale with κ: lengths, not angles.

    Parameters
    ----------
    trajectory : ClusterTrajectory

    Returns
    -------
    tuple of str
        ``("p", "q")`` for the triangle (β_c does not scale), ``("d",)`` for the pair, every
        frame variable (``"d_1", "a_2", "b_2", …``) for the frame definition.
    """
    if trajectory.definition == "triangle":
        return ("p", "q")
    if trajectory.definition == "pair":
        return ("d",)
    return trajectory.names[3:]


def _excursions(kappa: Signal) -> list[tuple[float, float, list[tuple[float, float, float]]]]:
    """Intervals where a blend sum ≠ 0 (κ ≠ 1): (start, end, blends); end = inf if the sum
    does not return to 0."""
    out = []
    current: list[tuple[float, float, float]] = []
    total = 0.0
    for b in sorted(kappa.blends, key=lambda b: b[1]):
        current.append(b)
        total += b[0]
        if abs(total) <= _ONE_TOL:
            out.append((current[0][1], max(s + d for _, s, d in current), current))
            current, total = [], 0.0
    if current:
        out.append((current[0][1], math.inf, current))
    return out


def _time_varying_reason(sig: Signal, a: float, b: float) -> str | None:
    if sig.rate != 0.0:
        return f"a ramp of {sig.rate:g} per s"
    if any(amp != 0.0 for amp, _, _ in sig.terms):
        return "a sinusoid"
    for amp, s, d in sig.blends:
        if amp != 0.0 and s < b and s + d > a:
            return f"a blend (morph) over [{s:g}, {s + d:g}] s"
    return None


def formation_scale_rotate(trajectory: ClusterTrajectory, kappa_signal: Signal,
                           psi_signal: Signal | float = 0.0) -> ClusterTrajectory:
    """Scale a desired formation by κ(t) and turn it by ψ(t), keeping exact jets.

    The result has θ_c + ψ and κ·s for each shape length s (:func:`scaled_shape_names`);
    the centroid and β_c are unchanged. Robots' offsets from the centroid become κ R(ψ) r_i,
    R(ψ) a clockwise turn by ψ (θ_c is clockwise from +y).

    Parameters
    ----------
    trajectory : ClusterTrajectory
        Desired trajectory (triangle, pair or frame).
    kappa_signal : Signal
        κ(t) = 1 + Σ quintic blends: offset 1, no rate, no sinusoids (dimensionless).
    psi_signal : Signal or float
        ψ(t) (rad), any Signal.

    Returns
    -------
    ClusterTrajectory
        The same definition and robot count.

    Raises
    ------
    RangeError
        κ is not 1 plus blends, or a shape length varies in time (sinusoid, ramp, a morph's
        blend) while κ ≠ 1: the product would not be a sum of exact blends. The message names
        the variable and the interval.
    """
    if not isinstance(trajectory, ClusterTrajectory):
        raise RangeError(f"trajectory: expected a ClusterTrajectory, got {trajectory!r}")
    if not isinstance(kappa_signal, Signal) or kappa_signal.offset != 1.0 or \
            kappa_signal.rate != 0.0 or kappa_signal.terms:
        raise RangeError("kappa_signal: expected 1 plus quintic blends (offset 1, rate 0, no "
                         f"sinusoids), got {kappa_signal!r}")
    psi = psi_signal if isinstance(psi_signal, Signal) else Signal(finite(psi_signal, "psi"))
    changes: dict[str, Signal] = {}
    if psi.offset or psi.rate or psi.terms or psi.blends:
        changes["theta_c"] = trajectory.theta_c + psi
    excursions = _excursions(kappa_signal)
    names = scaled_shape_names(trajectory)
    sigs = dict(zip(trajectory.names, trajectory.signals, strict=True))
    new = {}
    for name in names:
        sig = sigs[name]
        for a, b, blends in excursions:
            why = _time_varying_reason(sig, a, b)
            if why is not None:
                raise RangeError(
                    f"{name}: the desired shape varies in time ({why}) while the clearance "
                    f"scale κ ≠ 1 over [{a:g}, {b:g}] s; κ·{name} would not be exact. Keep "
                    f"{name} constant there (move the morph) or turn cluster-level clearance "
                    "off")
            value = float(sig.evaluate(a)[0])
            if value != 0.0:
                sig = sig + Signal(blends=tuple((value * amp, s, d)
                                                for amp, s, d in blends))
        new[name] = sig
    if not excursions and not changes:
        return trajectory
    if trajectory.definition == "frame":
        changes["shape"] = tuple(new[nm] for nm in names)
    else:
        changes.update(new)
    return replace(trajectory, **changes)


# ---------------------------------------------------------------------------------------
# the planner


def _bounded(value, name: str, lo: float, hi: float, *, open_lo: bool = False) -> float:
    x = finite(value, name)
    if not (lo < x <= hi if open_lo else lo <= x <= hi):
        left = "(" if open_lo else "["
        raise RangeError(f"{name}: expected a value in {left}{lo:g}, {hi:g}], got {x!r}")
    return x


def _check_table(table) -> np.ndarray:
    tab = as_float_array(table, "table")
    if tab.ndim != 2 or tab.shape[1] != OB_COLS:
        raise ShapeError(f"table: expected an obstacle table of shape (R, {OB_COLS}), got "
                         f"shape {tab.shape}")
    if np.isnan(tab).any():
        raise RangeError("table: expected no NaN in the obstacle table")
    kinds = tab[:, OB_KIND]
    if not np.isin(kinds, (OB_NONE, OB_CIRCLE, OB_WALL)).all():
        raise RangeError(f"table: column OB_KIND must be {OB_NONE}, {OB_CIRCLE} or {OB_WALL}, "
                         f"got {sorted(set(kinds.tolist()))}")
    return tab[kinds != OB_NONE]


def _turn(off: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Offsets (K, n, 2) turned clockwise by psi (K, P) → (K, P, n, 2)."""
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    ox, oy = off[:, None, :, 0], off[:, None, :, 1]
    return np.stack([ox * c + oy * s, oy * c - ox * s], axis=-1)


def _margins(cen, off, t, table, kappas, psi, need: float) -> np.ndarray:
    """min over robots and rows of clearance − need, shape (K, P, J), for positions
    cen + κ_j R(ψ_kp) off (cen (K, 2), off (K, n, 2), psi (K, P), kappas (J,))."""
    K, n = off.shape[:2]
    P, J, R = psi.shape[1], kappas.size, table.shape[0]
    out = np.empty((K, P, J))
    step = max(1, _CHUNK // max(1, P * J * n * R))
    for k0 in range(0, K, step):
        sl = slice(k0, k0 + step)
        rot = _turn(off[sl], psi[sl])  # (k, P, n, 2)
        pts = cen[sl, None, None, None, :] + kappas[None, None, :, None, None] * rot[:, :, None]
        clr = obstacle_clearance(pts, table, t[sl, None, None, None])  # (k, P, J, n, R)
        out[sl] = clr.min(axis=(-1, -2)) - need
    return out


def _row_clearance(pos, tab, t) -> np.ndarray:
    """min over robots of the clearance (m) to each row, shape (T, R), in chunks of time
    (pos (T, n, 2), t (T,))."""
    out = np.empty((t.size, tab.shape[0]))
    step = max(1, _CHUNK // max(1, pos.shape[1] * tab.shape[0]))
    for k0 in range(0, t.size, step):
        sl = slice(k0, k0 + step)
        out[sl] = obstacle_clearance(pos[sl], tab, t[sl, None]).min(axis=1)
    return out


def _best_level(marg: np.ndarray, grid: np.ndarray, floor: np.ndarray):
    """Largest grid κ ≥ floor that clears, per sample and turn; the floor where none does.

    marg (K, P, J), grid (J,) descending, floor (K,) → (kreq (K, P), ok (K, P), at_floor
    margin (K, P)).
    """
    allowed = grid[None, None, :] >= floor[:, None, None] - 1e-12
    feas = (marg >= 0.0) & allowed
    ok = feas.any(axis=-1)
    first = np.argmax(feas, axis=-1)
    kreq = np.where(ok, grid[first], floor[:, None])
    last = np.maximum(allowed[:, 0, :].sum(axis=-1) - 1, 0)  # index of the floor's grid κ
    at_floor = np.take_along_axis(marg, last[:, None, None].repeat(marg.shape[1], 1),
                                  -1)[..., 0]
    return kreq, ok, at_floor


def _window_min(x: np.ndarray, back: int, front: int) -> np.ndarray:
    """y[k] = min x[k − back : k + front + 1] (clipped to the array), by doubling."""
    w = back + front + 1
    pad = np.concatenate([np.full(back, np.inf), x, np.full(front, np.inf)])
    m, length = pad, 1
    while 2 * length <= w:
        m = np.minimum(m[:-length], m[length:])
        length *= 2
    return np.minimum(m[:x.size], m[w - length:w - length + x.size])


def _runs(level: np.ndarray) -> list[list]:
    """Plateaus [i0, i1 (exclusive), level] of a sampled level."""
    cut = np.flatnonzero(np.diff(level) != 0.0) + 1
    bounds = np.concatenate([[0], cut, [level.size]])
    return [[int(a), int(b), float(level[a])] for a, b in itertools.pairwise(bounds)]


def _merge_runs(runs: list[list], t: np.ndarray, transition: float) -> list[list]:
    """Merge plateaus shorter than the transition, and neighbouring levels closer than
    _MERGE_TOL (both below 1), into their minimum."""
    def span(r):
        return t[min(r[1], t.size - 1)] - t[r[0]]

    changed = True
    while changed and len(runs) > 1:
        changed = False
        for i in range(len(runs) - 1):
            a, b = runs[i], runs[i + 1]
            if a[2] < 1.0 and b[2] < 1.0 and abs(a[2] - b[2]) < _MERGE_TOL:
                runs[i:i + 2] = [[a[0], b[1], min(a[2], b[2])]]
                changed = True
                break
        if changed:
            continue
        for i in range(1, len(runs) - 1):
            r = runs[i]
            if span(r) >= transition:
                continue
            cands = [j for j in (i - 1, i + 1) if runs[j][2] < 1.0 or r[2] == 1.0]
            if r[2] < 1.0:
                cands = [j for j in cands if runs[j][2] < 1.0]
            if not cands:
                continue
            j = min(cands, key=lambda j: abs(runs[j][2] - r[2]))
            lo, hi = min(i, j), max(i, j)
            runs[lo:hi + 1] = [[runs[lo][0], runs[hi][1], min(runs[lo][2], runs[hi][2])]]
            changed = True
            break
    return runs


def _kappa_signal(runs: list[list], t: np.ndarray, transition: float) -> Signal:
    """1 + Σ blends through the plateau levels; heights are taken in the evaluator's order
    so each plateau (and the final 1) is reached exactly."""
    blends = []
    v = 1.0
    for i0, _, lvl in runs:
        if lvl != v:
            a = lvl - v
            blends.append((a, float(t[i0]), transition))
            v = v + a
    return Signal(1.0, blends=tuple(blends))


def _unchanged(trajectory, t, reached, transition, min_clr, cleared) -> ClearancePlan:
    return ClearancePlan(trajectory, t, np.ones_like(t), np.zeros_like(t), Signal(1.0),
                         Signal(0.0), reached, (), transition, min_clr, cleared)


def plan_clearance(trajectory: ClusterTrajectory, table: np.ndarray, *, clearance: float,
                   kappa_min: float, horizon: float, rotate: bool, duration: float,
                   sample_dt: float = 0.05, transition: float | None = None,
                   min_distance: float = MIN_DISTANCE,
                   extra_speed: float | None = None) -> ClearancePlan:
    """Plan κ(t) and ψ(t) so the desired formation passes the obstacles ahead (module doc).

    Parameters
    ----------
    trajectory : ClusterTrajectory
        Desired trajectory (triangle, pair or frame); shape lengths must be constant where
        they get scaled.
    table : ndarray, shape (R, OB_COLS)
        Obstacle table (:mod:`clustersync.obstacles`); R may be 0.
    clearance : float
        Distance (m) every desired robot position keeps from an obstacle's rim or a wall:
        robot radius plus a margin, in [0, 10].
    kappa_min : float
        Smallest scale, in (0, 1]; 1 forbids scaling.
    horizon : float
        Look-ahead (s), in [0, 3600]: each change is complete this long before the formation
        needs it, and holds this long after.
    rotate : bool
        Also try turning the formation by ψ ∈ :data:`PSI_CANDIDATES`.
    duration : float
        Planned interval [0, duration] (s), in (0, 1e5].
    sample_dt : float
        Planning step (s), in [1e-3, 1]; samples × robots at most 4e6.
    transition : float, optional
        Blend duration T (s), in (0, 3600]. Default: the shortest T that keeps the extra
        robot speed of a full change (κ from the floor to 1 and, if some event turns, the
        largest turn of :data:`PSI_CANDIDATES`) ≤ ``extra_speed``.
    min_distance : float
        The scale never puts two desired robots closer than this (m), in [0, 10]; default
        the operational minimum 0.3 m.
    extra_speed : float, optional
        Bound on the extra robot speed from the shape change (m/s), in (0, 10]; default
        0.3·v_max of the Burger (0.066 m/s).

    Returns
    -------
    ClearancePlan
        With ``trajectory`` the input object when nothing changes.

    Raises
    ------
    RangeError, ShapeError
        An argument out of range (the message names it), or a shape length that varies in
        time where it would have to be scaled.
    """
    if not isinstance(trajectory, ClusterTrajectory):
        raise RangeError(f"trajectory: expected a ClusterTrajectory, got {trajectory!r}")
    tab = _check_table(table)
    need = _bounded(clearance, "clearance", 0.0, 10.0)
    kmin = _bounded(kappa_min, "kappa_min", 0.0, 1.0, open_lo=True)
    horizon = _bounded(horizon, "horizon", 0.0, 3600.0)
    duration = _bounded(duration, "duration", 0.0, 1e5, open_lo=True)
    sample_dt = _bounded(sample_dt, "sample_dt", 1e-3, 1.0)
    min_distance = _bounded(min_distance, "min_distance", 0.0, 10.0)
    v_extra = (EXTRA_SPEED_FRACTION * BURGER.v_max if extra_speed is None
               else _bounded(extra_speed, "extra_speed", 0.0, 10.0, open_lo=True))
    if transition is not None:
        transition = _bounded(transition, "transition", 0.0, 3600.0, open_lo=True)
    if not isinstance(rotate, bool | np.bool_):
        raise RangeError(f"rotate: expected true or false, got {rotate!r}")
    count = math.ceil(duration / sample_dt) + 1
    n = trajectory.n_robots
    if count * n > _MAX_POINTS:
        raise RangeError(f"sample_dt: {count} samples of {n} robots over {duration:g} s "
                         f"exceed {_MAX_POINTS} robot positions; expected sample_dt ≥ "
                         f"{duration * n / _MAX_POINTS:.3g} s")
    t = np.linspace(0.0, duration, count)
    dt = t[1] - t[0]

    c, c1, c2 = trajectory.evaluate(t)
    pos = robot_positions_jet(c, c1, c2, definition=trajectory.definition)[0]
    cen = np.ascontiguousarray(c[:, :2])
    off = pos - cen[:, None, :]
    rho = np.hypot(off[..., 0], off[..., 1]).max(axis=-1)

    # floor of κ per sample: κ_min, robots ≥ min_distance apart, robot 1 off the centroid
    floor = np.full(count, kmin)
    dmin = pair_distances(pos)[0]
    with np.errstate(divide="ignore"):
        floor = np.maximum(floor, min_distance / dmin)
        if n >= 3:
            floor = np.maximum(floor, MIN_D1 / np.hypot(off[:, 0, 0], off[:, 0, 1]))
    floor = np.minimum(floor, 1.0)
    psis = np.asarray(PSI_CANDIDATES if rotate else (0.0,))
    k_lo = float(floor.min())
    auto = transition is None
    if auto:  # the full swing of κ and ψ at the extra speed; shortened below if no turn
        swing = math.hypot(1.0 - k_lo, float(np.abs(psis).max()))
        transition = max(_H_PEAK * float(rho.max()) * swing / v_extra, dt)

    if tab.shape[0] == 0:
        return _unchanged(trajectory, t, False, transition, math.inf, True)
    near = obstacle_clearance(cen, tab, t).min(axis=-1) - rho < need + 1e-9
    if not near.any():
        return _unchanged(trajectory, t, False, transition,
                          float(_row_clearance(pos, tab, t).min()), True)

    ki = np.flatnonzero(near)
    j_count = math.floor((1.0 - k_lo) / KAPPA_STEP + 1e-9) + 1
    grid = np.round(1.0 - KAPPA_STEP * np.arange(j_count), 12)
    if grid[-1] > k_lo:
        grid = np.append(grid, k_lo)
    args = (cen[ki], off[ki], t[ki], tab)

    # pass 1: which samples need a change, and one turn per event
    m0 = _margins(*args, np.ones(1), np.zeros((ki.size, 1)), need)[:, 0, 0]
    need_i = ki[m0 < 0.0]
    if need_i.size == 0:
        return _unchanged(trajectory, t, False, transition,
                          float(_row_clearance(pos, tab, t).min()), True)
    back = math.ceil(horizon / dt - 1e-9)
    front = math.ceil((transition + horizon) / dt - 1e-9) + 1
    gap = 2 * (front + back)
    split = np.flatnonzero(np.diff(need_i) > gap) + 1
    groups = np.split(need_i, split)
    psi_blends = []
    if rotate:
        marg = _margins(cen[need_i], off[need_i], t[need_i], tab, grid,
                        np.broadcast_to(psis, (need_i.size, psis.size)).copy(), need)
        kreq, ok, at_floor = _best_level(marg, grid, floor[need_i])
        start = 0
        for g in groups:
            sl = slice(start, start + g.size)
            start += g.size

            def score(p, sl=sl):
                bad = ~ok[sl, p]
                worst = float(at_floor[sl, p][bad].min()) if bad.any() else 0.0
                # where nothing clears, the turn that leaves the most clearance first: a
                # larger κ with less clearance is no gain
                return (int(bad.sum()), -round(worst, 6), -round(float(kreq[sl, p].min()), 9),
                        -round(float(kreq[sl, p].mean()), 9), abs(psis[p]))

            p = min(range(psis.size), key=score)
            if psis[p] != 0.0:
                a = float(t[max(0, g[0] - front)])
                b = float(t[min(count - 1, g[-1] + back + 1)])
                psi_blends += [(float(psis[p]), a, transition), (-float(psis[p]), b, transition)]
    psi_sig = Signal(0.0, blends=tuple(psi_blends))
    if auto and rotate and not psi_blends:
        transition = max(_H_PEAK * float(rho.max()) * (1.0 - k_lo) / v_extra, dt)
        front = math.ceil((transition + horizon) / dt - 1e-9) + 1
    psi_t = psi_sig.evaluate(t)[0]

    # pass 2: the level each sample needs at the turn it will have
    marg = _margins(*args, grid, psi_t[ki, None], need)
    kreq_k, ok_k, _ = _best_level(marg, grid, floor[ki])
    kreq = np.ones(count)
    kreq[ki] = kreq_k[:, 0]
    reached_at = np.zeros(count, dtype=bool)
    reached_at[ki] = ~ok_k[:, 0]
    level = _window_min(kreq, back, front)
    runs = _merge_runs(_runs(level), t, transition)
    kappa_sig = _kappa_signal(runs, t, transition)
    if not kappa_sig.blends and not psi_sig.blends:
        return _unchanged(trajectory, t, bool(reached_at.any()), transition,
                          float(_row_clearance(pos, tab, t).min()), False)
    planned = formation_scale_rotate(trajectory, kappa_sig, psi_sig)

    # verify by the exact IK of the planned trajectory
    pc, pc1, pc2 = planned.evaluate(t)
    ppos = robot_positions_jet(pc, pc1, pc2, definition=planned.definition)[0]
    min_clr = float(_row_clearance(ppos, tab, t).min())
    kappa_t = kappa_sig.evaluate(t)[0]
    events = _events(t, kappa_t, psi_t, kappa_sig, psi_sig, pos, tab, need, reached_at)
    return ClearancePlan(planned, t, kappa_t, psi_t, kappa_sig, psi_sig,
                         bool(reached_at.any()), events, transition, min_clr,
                         bool(min_clr >= need - 1e-9))


def _events(t, kappa_t, psi_t, kappa_sig, psi_sig, pos, tab, need, reached_at):
    """Merge the blends' intervals into events and name the obstacles that forced each."""
    spans = sorted((a, b) for sig in (kappa_sig, psi_sig) for a, b, _ in _excursions(sig))
    merged: list[list[float]] = []
    for a, b in spans:
        if merged and a <= merged[-1][1] + 1e-9:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    out = []
    for a, b in merged:
        sel = (t >= a - 1e-9) & (t <= b + 1e-9)
        clr = _row_clearance(pos[sel], tab, t[sel])  # the unchanged formation
        rows = np.flatnonzero(clr.min(axis=0) < need)
        ids = tuple(sorted({int(tab[r, OB_ID]) for r in rows}))
        k = kappa_t[sel]
        ps = psi_t[sel]
        out.append(ClearanceEvent(float(a), float(b), float(k.min()),
                                  float(ps[np.argmax(np.abs(ps))]) if ps.size else 0.0, ids,
                                  bool(reached_at[sel].any())))
    return tuple(out)
