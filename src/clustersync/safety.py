"""The robot-level safety filter: a control-barrier-function QP between the formation
controller and the plant (spec ``safety-filter.md`` §1).

Each robot is steered through its *point ahead* z_i = p_i + ℓ (cos q_i, sin q_i), whose
velocity ż_i = M(q_i) u_i, M(q) = [[cos q, −ℓ sin q], [sin q, ℓ cos q]], is linear in the
command u_i = (v_i, ω_i) and invertible for ℓ > 0. One QP per control step, centralized
over the team (2n variables):

    min Σ_i ‖ż_i − ż_i^nom‖²   subject to

* **pairs** i < j: h_ij = ‖z_i − z_j‖² − D², D = 2 r + 2ℓ + margin, and
  ḣ_ij = 2 (z_i − z_j)ᵀ(ż_i − ż_j) ≥ −γ h_ij;
* **circles** (centre o, velocity ȯ, radius r_o): h_io = ‖z_i − o‖² − (r_o + r + ℓ + margin)²
  and 2 (z_i − o)ᵀ(ż_i − ȯ) ≥ −γ h_io;
* **walls** (line point p₀, unit normal n into the free side):
  h_iw = nᵀ(z_i − p₀) − (r + ℓ + margin) and nᵀż_i ≥ −γ h_iw;
* **limits**, linear in u_i and so in ż_i through M⁻¹: |v_i ± ω_i b/2| ≤ r_w ω_wheel,max,
  |v_i| ≤ v_max, |ω_i| ≤ ω_max. Inside the QP, not after it: a clip after the filter can
  break the guarantee, so the saturation stage that follows finds nothing to change.

Each row is divided by the length of its gradient (2‖z_i − z_j‖, 2‖z_i − o‖), so the QP's
constraint normals are unit vectors and its multipliers comparable.

**Sampled data** (ours). The conditions above hold for ż at the sample instant, but the
command is held for the control period Δt (zero-order hold) and the plant drives the exact
unicycle arc: with (v, ω) constant, ż(τ) = R(ωτ) ż(0) turns at the rate ω, so over the step

    z(Δt) = z(0) + ż(0) Δt + e,   e = ∫₀^Δt (R(ωτ) − I) ż(0) dτ,   |e| ≤ ½ |ω| |ż| Δt²

(|R(ωτ) − I| = 2|sin(ωτ/2)| ≤ |ω|τ). A first-order condition loses up to |e| per step, and
with the γ term a robot pressed against a barrier settles where γ h Δt balances it, up to
½ ω̄ ż̄ Δt/γ ≈ 3 mm inside (the Monte-Carlo's one static-field violation: 1.35 mm, two
robots turning beside each other). The filter therefore imposes each barrier with the loss
bound added, so that the margin holds at every control instant of the exact arc plant:
with ż̄ ≥ |ż| the largest point-ahead speed the limits allow (√(v² + ℓ²ω²) is convex, so
its largest value is at a vertex of the limits' polytope: 0.22 m/s for a Burger, driving
straight) and
|ω| = |e⊥ᵀż| / ℓ, e⊥ = (−sin q, cos q),

    uᵀ(ż − ȯ) − κ |e⊥ᵀż| ≥ −γ (d² − R²) / (2d),   κ = ½ ż̄ Δt / ℓ

(u the unit normal, d = ‖z − o‖, R the safe distance; one κ|e⊥ᵀż| term per robot of a
pair; walls with nᵀż and γ h). Since the norm is convex, ‖w + Δ‖ ≥ ‖w‖ + uᵀΔ for the
relative displacement Δ = (ż − ȯ) Δt + e of a step, and so

    h⁺ ≥ h (1 − γ Δt (d + R) / (2d)) ≥ (1 − γ Δt) h ≥ 0  whenever h = d − R ≥ 0,

for a post that keeps its velocity over the step (a path segment that starts within the
step is constrained from its own line extended back to the sample instant, so its row is
exact at the step's end) and γ Δt ≤ 1 (γ is capped at 1/Δt). The term is a concave
function of ż, so the set stays convex: it is written as 2 linear rows per obstacle
barrier (u ± κ e⊥) and 4 per pair. The bound vanishes at ż = 0, so the zero command
stays feasible wherever it was (a static field never turns infeasible because of it),
and it costs a turning robot at most κ|e⊥ᵀż| ≈ 2.2 mm/s per rad/s of its turn for a
Burger at 50 Hz (κ = 0.044). With Δt = 0 (:func:`safety_filter`'s default) the rows are the
continuous-time ones. A barrier that cannot bind within the limits (bound above
ż̄ (1 + κ) per robot of the row) is left out of the QP: the same optimum, fewer rows. The QP is
:func:`clustersync.qp.project_kernel` (a dual active-set solver).

**Infeasible** (no ż meets every constraint, the solver fails, or a barrier has no
gradient because two points ahead coincide or one sits on a circle's centre): every robot
gets the zero command and the step is flagged. That is the spec's rule and the default
(``infeasible = "stop"``). With ``infeasible = "relax"`` (ours) the step instead sends the
command of least barrier violation within the limits (:func:`_relaxed_solve`): a stop is
no defence against an obstacle that keeps moving (the Monte-Carlo of docs/results.md:
every collision with the filter on began with robots stopped in a moving post's way).
The step counts as infeasible either way, and the bridge stops real robots on it.

**Stall**: a robot whose nominal point-ahead speed is above ``STALL_NOMINAL`` while its
filtered velocity makes less than ``STALL_FILTERED`` of progress along the nominal
direction accumulates stall time; at ``stall_time`` the step is flagged stalled.
**Deadlock policy** (ours): once a robot has stalled for a quarter of ``stall_time``, its
nominal ż is turned by ``NUDGE_ANGLE`` (clockwise: "keep right") before the QP, which
breaks the symmetric standstills of head-on and diagonal-swap encounters; the guarantee is
untouched, as the QP still filters the nudged command.

Why these distances keep bodies apart: ‖p_i − p_j‖ ≥ ‖z_i − z_j‖ − 2ℓ ≥ 2r + margin, and a
robot's centre stays r + margin from a circle's rim or a wall.

Layer: core math (it imports the QP, the obstacle table and the angles only). The engine
calls :func:`filter_kernel` as the stage between the control step and the saturation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba.core import types as nbtypes
from numba.extending import overload

from . import obstacles as O
from ._jit import kernel
from ._validate import as_float_array, require_finite
from .errors import RangeError, ShapeError
from .qp import QP_INFEASIBLE, QP_OK, make_qp_workspace, project_kernel
from .robots import BURGER, RobotParams

# safety parameter columns (kernel storage, one row per run)
SF_ENABLED, SF_ELL, SF_MARGIN, SF_GAMMA, SF_RADIUS, SF_STALL_TIME, SF_RELAX = range(7)
SAFETY_COLS = 7
# per-robot filter outputs of a step (kernel storage)
F_CHANGE, F_BARRIER, F_ACTIVE, F_INFEASIBLE, F_STALLED = range(5)
F_COLS = 5

#: Nominal point-ahead speed (m/s) above which a standing robot counts as stalled.
STALL_NOMINAL = 0.02
#: Progress (m/s) along the nominal direction below which the robot counts as standing.
STALL_FILTERED = 0.005
#: Turn (rad, clockwise) of a stalled robot's nominal ż: the deadlock policy.
NUDGE_ANGLE = math.pi / 4
#: Limits inside the QP are shrunk by this factor, so the saturation stage that follows the
#: filter finds the command within its limits despite rounding.
LIMIT_SHRINK = 1.0 - 1e-9
#: Rows per robot for its limits: wheels (4), |v| (2), |ω| (2).
LIMIT_ROWS = 8
#: The relaxed QP of an infeasible step (``infeasible = "relax"``) softens the barriers
#: with the smallest slack, this many per robot; the others are dropped for that step.
RELAX_ROWS_PER_ROBOT = 4
#: Linear rows of one barrier at most (a pair: one per sign of each robot's turn term).
ROWS_PER_BARRIER = 4
#: A barrier row whose bound exceeds ż̄ Σ‖block‖ by this factor cannot bind within the
#: limits and is left out of the QP (the factor covers rounding).
BARRIER_PRUNE = 1.01
#: Weight of a barrier violation against a change of command in the relaxed QP: the
#: violation s (m/s) costs (RELAX_WEIGHT · s)².
RELAX_WEIGHT = 100.0


class FilterWorkspace(NamedTuple):
    """Scratch arrays of :func:`filter_kernel` (kernel storage; :func:`make_filter_workspace`).

    Attributes
    ----------
    A, b : ndarray, shapes (M, 2n) and (M,)
        The step's constraint rows A ż ≤ b.
    rows : ndarray of int64, shape (M, 2)
        The robots of each row (j = −1 for an obstacle or a limit).
    slack : ndarray, shape (M,)
        Each row's barrier slack in metres (inf for limits).
    x0, x : ndarray, shape (2n,)
        Nominal and filtered point-ahead velocities.
    lam : ndarray, shape (M,)
        The QP's multipliers.
    z : ndarray, shape (n, 4)
        Points ahead and cos q, sin q of each robot.
    group : ndarray of int64, shape (M,)
        The barrier each row belongs to (its 1, 2 or 4 linear rows are consecutive; −1
        for a limit).
    qp : clustersync.qp.QPWorkspace
        The solver's scratch.
    A2, b2, x02, x2, lam2, soft, qp2 : ndarray or QPWorkspace
        The same for the relaxed QP of an infeasible step (2n + K variables, K soft
        barriers; ``soft`` holds their first rows).
    """

    A: np.ndarray
    b: np.ndarray
    rows: np.ndarray
    slack: np.ndarray
    x0: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    z: np.ndarray
    group: np.ndarray
    qp: tuple
    A2: np.ndarray
    b2: np.ndarray
    x02: np.ndarray
    x2: np.ndarray
    lam2: np.ndarray
    soft: np.ndarray
    qp2: tuple


@kernel(inline="always")
def max_rows(n, obstacle_rows):
    """Most QP constraints of one step: pairs (4 rows each), every robot against every
    obstacle row (2 rows each: the sampled-data tilts of the module notes), and the limits.

    Parameters
    ----------
    n : int
        Robots.
    obstacle_rows : int
        Rows of the obstacle table.

    Returns
    -------
    int
    """
    return 4 * (n * (n - 1) // 2) + 2 * n * obstacle_rows + LIMIT_ROWS * n


@kernel
def make_filter_workspace(n, obstacle_rows):
    """Allocate the scratch of :func:`filter_kernel` (kernel).

    Parameters
    ----------
    n : int
        Robots.
    obstacle_rows : int
        Rows of the obstacle table.

    Returns
    -------
    FilterWorkspace
    """
    m = max_rows(n, obstacle_rows)
    nv = 2 * n
    K = RELAX_ROWS_PER_ROBOT * n
    nv2 = nv + K
    m2 = (ROWS_PER_BARRIER + 1) * K + LIMIT_ROWS * n
    return FilterWorkspace(np.zeros((m, nv)), np.zeros(m), np.full((m, 2), -1, np.int64),
                           np.zeros(m), np.zeros(nv), np.zeros(nv), np.zeros(m),
                           np.zeros((n, 4)), np.full(m, -1, np.int64),
                           make_qp_workspace(nv, m), np.zeros((m2, nv2)),
                           np.zeros(m2), np.zeros(nv2), np.zeros(nv2), np.zeros(m2),
                           np.zeros(K, np.int64), make_qp_workspace(nv2, m2))


def fresh_filter_workspace(shape):
    """A new :class:`FilterWorkspace`, or None for None (kernel: each thread of the parallel
    engine makes its own scratch; None means no run of the batch filters, and the engine
    then compiles without the filter).

    Parameters
    ----------
    shape : ndarray of int64, shape (2,), or None
        (n, obstacle rows).

    Returns
    -------
    FilterWorkspace or None
    """
    if shape is None:
        return None
    return make_filter_workspace(int(shape[0]), int(shape[1]))


@overload(fresh_filter_workspace, jit_options={"cache": True})
def _fresh_filter_workspace(shape):
    if isinstance(shape, nbtypes.NoneType):
        return lambda shape: None
    return lambda shape: make_filter_workspace(shape[0], shape[1])


@kernel(inline="always")
def _limit_row(ws, r, i, cx, cy, bound):
    """Row r: (cx, cy)·ż_i ≤ bound (a limit of robot i)."""
    ws.A[r, 2 * i] = cx
    ws.A[r, 2 * i + 1] = cy
    ws.b[r] = bound
    ws.rows[r, 0] = i
    ws.rows[r, 1] = -1
    ws.slack[r] = math.inf
    ws.group[r] = -1


@kernel(inline="always")
def _barrier_rows(ws, m, g, i, j, ax, ay, bound, slack, kappa, zbar):
    """Write barrier g from row m: (ax, ay)·(ż_i − ż_j) + κ|e⊥_iᵀż_i| + κ|e⊥_jᵀż_j| ≤ bound
    (robot j = −1: an obstacle, no ż_j term) as 1 (κ = 0), 2 or 4 linear rows, one per sign
    of each |·|. Nothing when it cannot bind within the limits (|ż| ≤ ż̄). Returns the next
    free row."""
    blocks = 1.0 if j < 0 else 2.0
    if bound > BARRIER_PRUNE * zbar * blocks * (1.0 + kappa):  # ‖a ± κe⊥‖ ≤ 1 + κ
        return m
    nv = ws.A.shape[1]
    tilt = kappa > 0.0
    pix, piy = -ws.z[i, 3], ws.z[i, 2]
    ni = 2 if tilt else 1
    nj = 2 if tilt and j >= 0 else 1
    for si in range(ni):
        ki = kappa if si == 0 else -kappa
        for sj in range(nj):
            for k in range(nv):
                ws.A[m, k] = 0.0
            ws.A[m, 2 * i] = ax + ki * pix
            ws.A[m, 2 * i + 1] = ay + ki * piy
            if j >= 0:
                kj = kappa if sj == 0 else -kappa
                ws.A[m, 2 * j] = -ax - kj * ws.z[j, 3]
                ws.A[m, 2 * j + 1] = -ay + kj * ws.z[j, 2]
            ws.b[m] = bound
            ws.rows[m, 0] = i
            ws.rows[m, 1] = j
            ws.slack[m] = slack
            ws.group[m] = g
            m += 1
    return m


@kernel  # compiled once on its own: the QP stays out of the engine's loop kernel
def filter_kernel(poses, cmd, t, table, params, v_max, w_max, wheel_max, r_w, sep, stall, dt,
                  out, ws):
    """Filter one step's commands of one run in place (kernel).

    Parameters
    ----------
    poses : ndarray, shape (n, 3)
        Poses the controller saw (m, m, rad, CCW from +x).
    cmd : ndarray, shape (n, 2)
        Nominal commands (v m/s, ω rad/s) in, filtered commands out.
    t : float
        Time of the step (s): where the obstacles are.
    table : ndarray, shape (R, OB_COLS)
        Obstacle rows (:mod:`clustersync.obstacles`).
    params : ndarray, shape (SAFETY_COLS,)
        Enabled flag, ℓ (m), margin (m), γ (1/s), robot radius (m), stall time (s).
    v_max, w_max, wheel_max : float
        Limits |v| (m/s), |ω| (rad/s) and wheel speed (rad/s; inf for none).
    r_w, sep : float
        Wheel radius and separation (m).
    stall : ndarray, shape (n,)
        Each robot's stall clock (s), advanced here.
    dt : float
        Control period (s): the hold of the command, for the sampled-data bound of the
        module notes (0: the continuous-time rows) and the stall clock.
    out : ndarray, shape (n, F_COLS)
        Receives per robot ‖ż − ż_nom‖ (m/s), the smallest barrier slack (m; inf without
        constraints), the active constraints (barriers), the infeasible flag and the
        stalled flag.
    ws : FilterWorkspace
        Scratch (:func:`make_filter_workspace`).

    Returns
    -------
    int
        The QP's status (:data:`clustersync.qp.QP_OK` when solved).
    """
    n = poses.shape[0]
    ell, margin, gamma, radius = params[SF_ELL], params[SF_MARGIN], params[SF_GAMMA], \
        params[SF_RADIUS]
    if dt > 0.0 and gamma * dt > 1.0:  # h⁺ ≥ (1 − γΔt) h needs γΔt ≤ 1
        gamma = 1.0 / dt
    nudge_after = 0.25 * params[SF_STALL_TIME]
    cn, sn = math.cos(NUDGE_ANGLE), math.sin(NUDGE_ANGLE)
    W = r_w * wheel_max * LIMIT_SHRINK
    vm = v_max * LIMIT_SHRINK
    wm = w_max * LIMIT_SHRINK
    hb = 0.5 * sep
    # ż̄ = max |ż| = max √(v² + ℓ²ω²) over the limits' polytope: at one of its vertices
    # (v̄, ω₁) or (v₂, ω̄) (a convex function; the polytope is symmetric)
    vbar = min(vm, W)
    wbar = min(wm, W / hb)
    w1 = min(wm, (W - vbar) / hb) if W < math.inf else wm
    v2 = min(vm, W - hb * wbar) if W < math.inf else vm
    zbar = math.sqrt(max(vbar * vbar + ell * ell * w1 * w1, v2 * v2 + ell * ell * wbar * wbar))
    kappa = 0.5 * zbar * dt / ell if dt > 0.0 and math.isfinite(zbar) else 0.0
    for i in range(n):
        q = poses[i, 2]
        c, s = math.cos(q), math.sin(q)
        ws.z[i, 0] = poses[i, 0] + ell * c
        ws.z[i, 1] = poses[i, 1] + ell * s
        ws.z[i, 2] = c
        ws.z[i, 3] = s
        v, w = cmd[i, 0], cmd[i, 1]
        zx = c * v - ell * s * w
        zy = s * v + ell * c * w
        out[i, F_CHANGE] = 0.0
        out[i, F_BARRIER] = math.inf
        out[i, F_ACTIVE] = 0.0
        out[i, F_INFEASIBLE] = 0.0
        if stall[i] >= nudge_after:  # deadlock policy: keep right
            zx, zy = cn * zx + sn * zy, -sn * zx + cn * zy
        ws.x0[2 * i] = zx
        ws.x0[2 * i + 1] = zy
    m = 0
    g = 0
    degenerate = False  # two points ahead coincide, or one sits on a circle's centre
    D = 2.0 * radius + 2.0 * ell + margin
    for i in range(n):
        for j in range(i + 1, n):
            dx = ws.z[i, 0] - ws.z[j, 0]
            dy = ws.z[i, 1] - ws.z[j, 1]
            d = math.sqrt(dx * dx + dy * dy)
            degenerate = degenerate or not d > 1e-12
            h = d * d - D * D
            sl = d - D
            out[i, F_BARRIER] = min(out[i, F_BARRIER], sl)
            out[j, F_BARRIER] = min(out[j, F_BARRIER], sl)
            # rows scaled by 1 / (2d): unit normals
            m = _barrier_rows(ws, m, g, i, j, -dx / d, -dy / d, gamma * h / (2.0 * d), sl,
                              kappa, zbar)
            g += 1
    reach = radius + ell + margin
    for r in range(table.shape[0]):
        kind, ox, oy, ovx, ovy, orad = O.row_state(table[r], t)
        t0 = table[r, O.OB_T0]
        if kind == O.OB_NONE and t < t0 <= t + dt:
            # a path's next segment starts within this step: its velocity counts now, from
            # its line extended back to t, so the row is exact at the step's end (else the
            # turn closes up to |Δv|·dt unseen)
            kind, ox, oy, ovx, ovy, orad = O.row_state(table[r], t0)
            if kind == O.OB_CIRCLE:
                ox -= ovx * (t0 - t)
                oy -= ovy * (t0 - t)
        if kind == O.OB_NONE:
            continue
        for i in range(n):
            if kind == O.OB_CIRCLE:
                dx = ws.z[i, 0] - ox
                dy = ws.z[i, 1] - oy
                d = math.sqrt(dx * dx + dy * dy)
                degenerate = degenerate or not d > 1e-12
                R = orad + reach
                ux, uy = dx / d, dy / d
                sl = d - R
                bound = gamma * (d * d - R * R) / (2.0 * d) - (ux * ovx + uy * ovy)
                ax, ay = -ux, -uy
            else:  # a wall: n·ż ≥ −γ h, h = n·(z − p0) − reach
                sl = ovx * (ws.z[i, 0] - ox) + ovy * (ws.z[i, 1] - oy) - reach
                bound = gamma * sl
                ax, ay = -ovx, -ovy
            out[i, F_BARRIER] = min(out[i, F_BARRIER], sl)
            m = _barrier_rows(ws, m, g, i, -1, ax, ay, bound, sl, kappa, zbar)
            g += 1
    for i in range(n):
        c, s = ws.z[i, 2], ws.z[i, 3]
        # v = c żx + s ży and ω = (−s żx + c ży) / ℓ
        for k in range(LIMIT_ROWS):
            for kk in range(2 * n):
                ws.A[m + k, kk] = 0.0
        vx, vy = c, s
        wx, wy = -s / ell, c / ell
        _limit_row(ws, m, i, vx + hb * wx, vy + hb * wy, W)
        _limit_row(ws, m + 1, i, -vx - hb * wx, -vy - hb * wy, W)
        _limit_row(ws, m + 2, i, vx - hb * wx, vy - hb * wy, W)
        _limit_row(ws, m + 3, i, -vx + hb * wx, -vy + hb * wy, W)
        _limit_row(ws, m + 4, i, vx, vy, vm)
        _limit_row(ws, m + 5, i, -vx, -vy, vm)
        _limit_row(ws, m + 6, i, wx, wy, wm)
        _limit_row(ws, m + 7, i, -wx, -wy, wm)
        m += LIMIT_ROWS
    # drop the rows of infinite limits (no wheel limit): an inf bound never binds
    keep = 0
    for r in range(m):
        if ws.b[r] < math.inf:
            if keep != r:
                for k in range(2 * n):
                    ws.A[keep, k] = ws.A[r, k]
                ws.b[keep] = ws.b[r]
                ws.rows[keep, 0] = ws.rows[r, 0]
                ws.rows[keep, 1] = ws.rows[r, 1]
                ws.slack[keep] = ws.slack[r]
                ws.group[keep] = ws.group[r]
            keep += 1
    m = keep
    if degenerate:  # no barrier gradient: the bodies overlap already; stop
        status, n_active = QP_INFEASIBLE, 0
    else:
        status, n_active, _ = project_kernel(ws.x0, ws.A, ws.b, m, ws.x, ws.lam, ws.qp)
    solved = status == QP_OK
    relaxed = False
    if not solved and not degenerate and params[SF_RELAX] > 0:
        relaxed = _relaxed_solve(ws, m, 2 * n)
    # nothing binds and no nudge: the nominal command passes bit for bit (the ż round trip
    # would change it by an ulp)
    untouched = solved and n_active == 0
    if solved:
        counted = -2  # a barrier counts once, however many of its rows are active
        for r in range(m):
            if ws.lam[r] > 0.0 and (ws.group[r] < 0 or ws.group[r] != counted):
                counted = ws.group[r]
                i, j = ws.rows[r, 0], ws.rows[r, 1]
                out[i, F_ACTIVE] += 1.0
                if j >= 0:
                    out[j, F_ACTIVE] += 1.0
    for i in range(n):
        c, s = ws.z[i, 2], ws.z[i, 3]
        zx = ws.x[2 * i] if solved else ws.x2[2 * i] if relaxed else 0.0
        zy = ws.x[2 * i + 1] if solved else ws.x2[2 * i + 1] if relaxed else 0.0
        v0, w0 = cmd[i, 0], cmd[i, 1]
        nx = c * v0 - ell * s * w0
        ny = s * v0 + ell * c * w0
        out[i, F_CHANGE] = math.sqrt((zx - nx) ** 2 + (zy - ny) ** 2)
        out[i, F_INFEASIBLE] = 0.0 if solved else 1.0
        # no progress along the nominal direction (a nudge sideways is no progress)
        speed = math.sqrt(nx * nx + ny * ny)
        if speed > STALL_NOMINAL and (zx * nx + zy * ny) / speed < STALL_FILTERED:
            stall[i] += dt
        else:
            stall[i] = 0.0
        out[i, F_STALLED] = 1.0 if stall[i] >= params[SF_STALL_TIME] else 0.0
        if not (untouched and ws.x[2 * i] == nx and ws.x[2 * i + 1] == ny):
            cmd[i, 0] = c * zx + s * zy
            cmd[i, 1] = (-s * zx + c * zy) / ell
    return status


@kernel(inline="always")
def _relaxed_solve(ws, m, nv):
    """The command of least barrier violation within the limits, into ws.x2 (kernel).

    min ‖ż − ż_nom‖² + Σ_k (W s_k)² over ż and s ≥ 0, subject to the limit rows and, for
    the K barriers of smallest slack, A_r ż − s_k ≤ b_r for each of barrier k's rows (they
    share its s_k; the other barriers are far and dropped for the step). Always feasible
    (ż = 0, s large), so a failure is the solver's. Returns True when solved.
    """
    K = ws.soft.shape[0]
    nv2 = nv + K
    # the K barriers (first rows of finite slack) of smallest slack, by repeated selection
    k = 0
    while k < K:
        best = -1
        for r in range(m):
            if ws.slack[r] < math.inf and (r == 0 or ws.group[r] != ws.group[r - 1]):
                taken = False
                for j in range(k):
                    if ws.soft[j] == r:
                        taken = True
                        break
                if not taken and (best < 0 or ws.slack[r] < ws.slack[best]):
                    best = r
        if best < 0:
            break
        ws.soft[k] = best
        k += 1
    rows = 0
    for j in range(k):
        r = ws.soft[j]
        while r < m and ws.group[r] == ws.group[ws.soft[j]]:
            for c in range(nv2):
                ws.A2[rows, c] = 0.0
            for c in range(nv):
                ws.A2[rows, c] = ws.A[r, c]
            ws.A2[rows, nv + j] = -1.0 / RELAX_WEIGHT  # A ż − s ≤ b, s = s'/W
            ws.b2[rows] = ws.b[r]
            rows += 1
            r += 1
        for c in range(nv2):
            ws.A2[rows, c] = 0.0
        ws.A2[rows, nv + j] = -1.0  # s' ≥ 0
        ws.b2[rows] = 0.0
        rows += 1
    for r in range(m):
        if ws.slack[r] == math.inf:  # a limit row: hard
            for c in range(nv2):
                ws.A2[rows, c] = 0.0
            for c in range(nv):
                ws.A2[rows, c] = ws.A[r, c]
            ws.b2[rows] = ws.b[r]
            rows += 1
    for c in range(nv):
        ws.x02[c] = ws.x0[c]
    for c in range(nv, nv2):  # slack columns of unused soft rows stay at their optimum, 0
        ws.x02[c] = 0.0
    status, _, _ = project_kernel(ws.x02, ws.A2, ws.b2, rows, ws.x2, ws.lam2, ws.qp2)
    return status == QP_OK


@kernel
def _filter_batch(poses, cmd, t, table, params, limits, stall, dt, out, status):
    n = poses.shape[1]
    ws = make_filter_workspace(n, table.shape[1])
    for b in range(poses.shape[0]):
        status[b] = filter_kernel(poses[b], cmd[b], t[b], table[b], params[b], limits[b, 0],
                                  limits[b, 1], limits[b, 2], limits[b, 3], limits[b, 4],
                                  stall[b], dt, out[b], ws)


@dataclass(frozen=True)
class FilterResult:
    """One filtered step for a batch of runs (leading axes).

    Attributes
    ----------
    commands : ndarray, shape (..., n, 2)
        Filtered commands (v m/s, ω rad/s); zero where infeasible.
    change : ndarray, shape (..., n)
        ‖ż_i − ż_i^nom‖ of each robot's point ahead (m/s).
    barrier : ndarray, shape (..., n)
        Each robot's smallest barrier slack (m): point-ahead distance minus the safe
        distance, to the other robots and the obstacles (inf without any).
    active : ndarray of int, shape (..., n)
        Active constraints involving each robot.
    infeasible : ndarray of bool, shape (...)
        True where no command met every constraint (the robots get zero).
    stalled : ndarray of bool, shape (..., n)
        Robots whose stall clock reached the stall time (only with a ``stall`` clock).
    """

    commands: np.ndarray
    change: np.ndarray
    barrier: np.ndarray
    active: np.ndarray
    infeasible: np.ndarray
    stalled: np.ndarray


def safety_params(*, lookahead: float = 0.05, margin: float = 0.05, gamma: float = 2.0,
                  radius: float = BURGER.robot_radius, stall_time: float = 2.0,
                  infeasible: str = "stop") -> np.ndarray:
    """Pack the filter's parameters for the kernels (one row).

    Parameters
    ----------
    lookahead : float
        ℓ (m), in (0.005, 0.3].
    margin : float
        Extra distance (m), in [0, 0.5].
    gamma : float
        Barrier rate γ (1/s), in (0, 100].
    radius : float
        Robot radius (m), in (0, 1].
    stall_time : float
        Standstill time (s) that counts as a stall, in (0, 60].
    infeasible : {"stop", "relax"}
        An infeasible step stops every robot (the spec), or sends the command of least
        barrier violation within the limits (ours: :func:`_relaxed_solve`).

    Returns
    -------
    ndarray, shape (SAFETY_COLS,)

    Raises
    ------
    RangeError
        A value outside its range.
    """
    def within(x, name, lo, hi, lo_open=True):
        x = float(x)
        if not (lo < x <= hi if lo_open else lo <= x <= hi):
            raise RangeError(f"{name}: expected a value in {'(' if lo_open else '['}{lo}, "
                             f"{hi}], got {x!r}")
        return x

    p = np.zeros(SAFETY_COLS)
    p[SF_ENABLED] = 1.0
    p[SF_ELL] = within(lookahead, "lookahead", 0.005, 0.3)
    p[SF_MARGIN] = within(margin, "margin", 0.0, 0.5, lo_open=False)
    p[SF_GAMMA] = within(gamma, "gamma", 0.0, 100.0)
    p[SF_RADIUS] = within(radius, "radius", 0.0, 1.0)
    p[SF_STALL_TIME] = within(stall_time, "stall_time", 0.0, 60.0)
    if infeasible not in ("stop", "relax"):
        raise RangeError(f"infeasible: expected 'stop' or 'relax', got {infeasible!r}")
    p[SF_RELAX] = 1.0 if infeasible == "relax" else 0.0
    return p


def safety_filter(poses, commands, obstacles: np.ndarray | None = None, t: float = 0.0, *,
                  robot: RobotParams = BURGER, lookahead: float = 0.05, margin: float = 0.05,
                  gamma: float = 2.0, radius: float | None = None,
                  stall: np.ndarray | None = None, dt: float = 0.0,
                  stall_time: float = 2.0, infeasible: str = "stop") -> FilterResult:
    """Filter one control step's commands so no two robots, and no robot and obstacle, come
    closer than the safe distance (the QP of the module notes).

    Parameters
    ----------
    poses : array_like, shape (..., n, 3)
        Robot poses (m, m, rad, CCW from +x); leading axes are a batch.
    commands : array_like, shape (..., n, 2)
        Nominal commands (v m/s, ω rad/s).
    obstacles : ndarray, shape (R, OB_COLS), optional
        Obstacle table (:mod:`clustersync.obstacles`); none by default.
    t : float
        Time (s) at which the obstacles are taken.
    robot : RobotParams
        Limits and wheel geometry (default TurtleBot3 Burger).
    lookahead, margin, gamma : float
        ℓ (m), margin (m) and γ (1/s), as :func:`safety_params`.
    radius : float, optional
        Robot radius (m); default ``robot.robot_radius``.
    stall : ndarray, shape (..., n), optional
        Each robot's stall clock (s), advanced in place by ``dt`` while it stands against
        its nominal command (and reset otherwise): the caller's state between steps, as
        the engine keeps it; the deadlock policy turns a stalled robot's nominal command.
        Default: no clock (every step judged alone).
    dt : float
        Control period (s), the time since the previous call: it advances the stall clock
        and, when > 0, each barrier carries the sampled-data bound of a command held that
        long (module notes), so the margin holds at the next step under the exact arc. 0
        (the default): the continuous-time rows.
    stall_time : float
        Standstill (s) that counts as a stall, in (0, 60].
    infeasible : {"stop", "relax"}
        What an infeasible step sends, as :func:`safety_params`.

    Returns
    -------
    FilterResult

    Raises
    ------
    ShapeError
        Shapes that do not agree.
    RangeError
        A parameter outside its range, or non-finite poses or commands.
    """
    P = as_float_array(poses, "poses")
    U = as_float_array(commands, "commands")
    if P.ndim < 2 or P.shape[-1] != 3:
        raise ShapeError(f"poses: expected shape (..., n, 3), got {P.shape}")
    if U.shape != (*P.shape[:-1], 2):
        raise ShapeError(f"commands: expected shape {(*P.shape[:-1], 2)}, got {U.shape}")
    require_finite(P, "poses")
    require_finite(U, "commands")
    tab = np.zeros((0, O.OB_COLS)) if obstacles is None else np.asarray(obstacles, float)
    if tab.ndim != 2 or tab.shape[1] != O.OB_COLS:
        raise ShapeError(f"obstacles: expected shape (R, {O.OB_COLS}), got {tab.shape}")
    if not math.isfinite(float(t)):
        raise RangeError(f"t: expected a finite time (s), got {t!r}")
    batch, n = P.shape[:-2], P.shape[-2]
    B = int(np.prod(batch, dtype=np.int64))
    params = safety_params(lookahead=lookahead, margin=margin, gamma=gamma,
                           radius=robot.robot_radius if radius is None else radius,
                           stall_time=stall_time, infeasible=infeasible)
    if stall is None:
        clock = np.zeros((B, n))
    else:
        if not isinstance(stall, np.ndarray) or stall.shape != (*batch, n) or \
                stall.dtype != np.float64:
            raise ShapeError(f"stall: expected a float64 array of shape {(*batch, n)}, got "
                             f"{getattr(stall, 'shape', type(stall))}")
        clock = np.ascontiguousarray(stall.reshape(B, n))
    if not (math.isfinite(dt) and dt >= 0):
        raise RangeError(f"dt: expected a time >= 0 (s), got {dt!r}")
    limits = np.array([robot.v_max, robot.omega_max, robot.wheel_speed_max,
                       robot.wheel_radius, robot.wheel_separation])
    cmd = np.ascontiguousarray(U.reshape(B, n, 2)).copy()
    out = np.zeros((B, n, F_COLS))
    status = np.zeros(B, np.int64)
    _filter_batch(np.ascontiguousarray(P.reshape(B, n, 3)), cmd, np.full(B, float(t)),
                  np.broadcast_to(tab, (B, *tab.shape)).copy(), np.tile(params, (B, 1)),
                  np.tile(limits, (B, 1)), clock, float(dt), out, status)
    if stall is not None:
        stall[...] = clock.reshape(stall.shape)
    return FilterResult(cmd.reshape(U.shape), out[..., F_CHANGE].reshape((*batch, n)),
                        out[..., F_BARRIER].reshape((*batch, n)),
                        out[..., F_ACTIVE].astype(np.int64).reshape((*batch, n)),
                        (status != QP_OK).reshape(batch),
                        (out[..., F_STALLED] > 0.5).reshape((*batch, n)))


#: The kernels only a filtering run compiles (the engine prunes the stage otherwise): what
#: :func:`clustersync.sim.warm_up` leaves out of its cold-cache check for other runs.
FILTER_ONLY_KERNELS = (filter_kernel, make_filter_workspace)
