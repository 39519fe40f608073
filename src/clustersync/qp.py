"""A small dense QP solver for the safety filter: the Euclidean projection onto a polytope.

    minimise ½‖x − x0‖²  subject to  A[j]·x ≤ b[j],  j < m

by the dual active-set method of Goldfarb & Idnani (Math. Programming 27, 1983). With the
identity Hessian the unconstrained optimum is x0 itself, so the method starts there, with
no constraint active, and adds the most violated constraint one at a time; each addition
either takes a full primal step (the constraint becomes active) or first drops an active
constraint whose multiplier would turn negative. The dual objective grows at every full
step, so no active set repeats and the method ends in finitely many steps: at the optimum,
or at a violated constraint whose normal lies in the cone of the active normals (the
constraints cannot hold together: *infeasible*).

Numerics. Rows are normalised (â = a/‖a‖, b̂ = b/‖a‖, overflow-safe norms), so violations
are distances in x-space and the tolerances do not depend on the rows' scale. The active
normals are kept as N = Q[R; 0] with Q orthogonal and R upper triangular, updated in place:
a Householder reflection when a constraint is added (O(nv²), one square root; Givens
rotations would chain nv − q of them) and Givens rotations when one is dropped
(O(nv·q)). The primal step −Q₂Q₂ᵀâ_p and the dual step R⁻¹Q₁ᵀâ_p come from it without
forming NᵀN, whose condition number is the square of N's. A constraint is violated when
â·x − b̂ > tol·(‖x‖∞ + |b̂|) (relative to the problem's scale); a new normal counts as
dependent on the active ones when its part outside their span is shorter than
``_DEP_TOL`` = 1e-10 (it is then never added: a dual step drops an active constraint first,
which handles duplicated, parallel and combined rows; a normal within ~1e-10 rad of the
span of the active ones counts as in it); a zero row 0·x ≤ b holds iff b ≥ 0, and so does
a row of norm < 1e-300.
Every loop is bounded: after 10·(nv + m) + 10 steps (or ``ws.settings[1]``) the status is
``QP_MAX_ITER``.

Speed (benchmarks/qp.py). The scan for the most violated row is the inner loop: the rows
are kept transposed, so that A·x runs over rows in vector lanes, and Qᵀâ is summed four
rows at a time (independent sums; the same order of additions, so the same bits). Arrays
are taken as borrowed views (no reference counting: that alone was 190 ns of a 3-robot
call). The kernel is LLVM-inlined into its caller (``inline="always"``): measured against
a plain kernel called from a compiled loop, the caller compiles as fast and each call saves
~50 ns of argument reference counts.

Kernel storage (internal): :class:`QPWorkspace`, made once by :func:`make_qp_workspace` and
reused by every :func:`project_kernel` call (no allocation inside). Same inputs give the
same bits (sequential, no fastmath).

Layer: core math (imports only the compile policy, the errors and the input checks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ._jit import borrowed as _borrowed
from ._jit import kernel
from ._validate import as_float_array, require_finite
from .errors import RangeError, ShapeError

#: Status codes of :func:`project_kernel`.
QP_OK, QP_INFEASIBLE, QP_MAX_ITER, QP_BAD_INPUT = 0, 1, 2, 3
#: Their names, by code.
QP_STATUS_NAMES = ("ok", "infeasible", "max_iter", "bad_input")
#: Default relative feasibility tolerance.
QP_TOL = 1e-10
QP_TOL_RANGE = (1e-15, 1e-3)

_DEP_TOL = 1e-10  # |part of a unit normal outside the active span| below which it is dependent
_POS_TOL = 1e-12  # dual-step coefficients r_k at most this count as ≤ 0
_TINY_ROW = 1e-300  # a row of smaller norm is a zero row
_ST_FREE, _ST_ACTIVE, _ST_IDLE = 0, 1, 2  # per row: may enter / active / never binding


class QPWorkspace(NamedTuple):
    """Scratch arrays of :func:`project_kernel` (kernel storage; make with
    :func:`make_qp_workspace`). nv variables, M constraint rows.

    Attributes
    ----------
    qt, r : ndarray, shape (nv, nv)
        Qᵀ (rows 0..q−1 span the active normals) and R, upper triangular.
    rinv, d, step, hv, hw, u : ndarray, shape (nv,)
        1/R[i, i], Qᵀâ_p, the dual step R⁻¹d₁, a Householder vector and its product with
        Qᵀ, the active rows' multipliers.
    act : ndarray of int64, shape (nv,)
        The active rows, in the order of R's columns.
    at : ndarray, shape (nv, M)
        The rows as columns (the scan over rows vectorises).
    bh, res, inv_norm : ndarray, shape (M,)
        b̂ⱼ = bⱼ/‖aⱼ‖, ‖aⱼ‖² then aⱼ·x, and 1/‖aⱼ‖.
    state : ndarray of int8, shape (M,)
        Each row free, active or idle.
    settings : ndarray
        Tolerance and step cap.
    """

    qt: np.ndarray  # (nv, nv) Qᵀ: rows 0..q−1 span the active normals
    r: np.ndarray  # (nv, nv) R, upper triangular, columns 0..q−1 used
    rinv: np.ndarray  # (nv,) 1/R[i, i]
    d: np.ndarray  # (nv,) Qᵀ â_p
    step: np.ndarray  # (nv,) R⁻¹ d₁, the dual step
    hv: np.ndarray  # (nv,) a Householder vector
    hw: np.ndarray  # (nv,) its product with Qᵀ
    u: np.ndarray  # (nv,) multipliers of the active rows (normalised rows)
    act: np.ndarray  # (nv,) int64: the active rows, in the order of R's columns
    at: np.ndarray  # (nv, M) the rows aⱼ as columns (the scan over rows vectorises)
    bh: np.ndarray  # (M,) b̂ⱼ = bⱼ/‖aⱼ‖
    res: np.ndarray  # (M,) ‖aⱼ‖², then aⱼ·x
    inv_norm: np.ndarray  # (M,) 1/‖aⱼ‖
    state: np.ndarray  # (M,) int8: _ST_FREE / _ST_ACTIVE / _ST_IDLE
    settings: np.ndarray  # (2,): the relative tolerance, the iteration cap (≤ 0: default)


@kernel
def make_qp_workspace(n_vars, max_constraints):
    """Allocate the scratch arrays of :func:`project_kernel` (kernel, callable from Python).

    Parameters
    ----------
    n_vars : int
        Number of variables nv (≥ 1).
    max_constraints : int
        Most constraints M of any call (≥ 0).

    Returns
    -------
    QPWorkspace
        Its tolerance is :data:`QP_TOL` (``ws.settings[0]`` to change it), its iteration
        cap 10·(nv + m) + 10 (``ws.settings[1]`` > 0 to set another).
    """
    nv = max(n_vars, 1)
    mm = max(max_constraints, 0)
    settings = np.empty(2)
    settings[0] = QP_TOL
    settings[1] = 0.0
    return QPWorkspace(np.empty((nv, nv)), np.empty((nv, nv)), np.empty(nv), np.empty(nv),
                       np.empty(nv), np.empty(nv), np.empty(nv), np.empty(nv),
                       np.empty(nv, np.int64), np.empty((nv, mm)), np.empty(mm), np.empty(mm),
                       np.empty(mm), np.empty(mm, np.int8), settings)


@kernel(inline="always")
def _row_norm(A, j, nv):
    """‖A[j]‖ without overflow or underflow; NaN if the row is not finite."""
    s = 0.0
    for k in range(nv):
        s += A[j, k] * A[j, k]
    if 1e-280 <= s <= 1e280:  # the common case; false for NaN and inf too
        return math.sqrt(s)
    big = 0.0
    for k in range(nv):
        a = abs(A[j, k])
        if not a <= 1.8e308:  # NaN or inf
            return math.nan
        big = max(big, a)
    if big == 0.0:
        return 0.0
    s = 0.0
    for k in range(nv):
        s += (A[j, k] / big) ** 2
    return big * math.sqrt(s)


@kernel(inline="always")
def _reflect(q, nv, nd2, qt, d, hv, hw):
    """Householder reflection of rows q.. of Qᵀ that maps d[q:] onto d[q]·e₁ (one square
    root, where Givens rotations would chain nv − q of them). Returns ‖d[q:]‖·sign."""
    norm = math.sqrt(nd2)
    sigma = 1.0 if d[q] >= 0.0 else -1.0
    if q == nv - 1:
        return d[q]
    for i in range(q, nv):
        hv[i] = d[i]
    hv[q] += sigma * norm
    beta = 1.0 / (norm * (norm + abs(d[q])))  # 2 / vᵀv
    for k in range(nv):
        hw[k] = 0.0
    for i in range(q, nv):
        c = hv[i]
        for k in range(nv):
            hw[k] += c * qt[i, k]
    for i in range(q, nv):
        c = beta * hv[i]
        for k in range(nv):
            qt[i, k] -= c * hw[k]
    d[q] = -sigma * norm
    return -sigma * norm


@kernel(inline="always")
def _drop_active(ell, q, nv, qt, r, rinv, d, u, act, state):
    """Remove the active row at position ell (of q): shift R's columns, re-triangularise
    the Hessenberg part with Givens rotations applied to R, Qᵀ and d alike."""
    state[act[ell]] = _ST_FREE
    for c in range(ell, q - 1):
        for i in range(c + 2):
            r[i, c] = r[i, c + 1]
        act[c] = act[c + 1]
        u[c] = u[c + 1]
    for i in range(ell, q - 1):
        a = r[i, i]
        bb = r[i + 1, i]
        if bb == 0.0:
            rinv[i] = 1.0 / a
            continue
        h = math.sqrt(a * a + bb * bb)
        c = a / h
        s = bb / h
        r[i, i] = h
        rinv[i] = 1.0 / h
        for col in range(i + 1, q - 1):
            x1 = r[i, col]
            x2 = r[i + 1, col]
            r[i, col] = c * x1 + s * x2
            r[i + 1, col] = c * x2 - s * x1
        for k in range(nv):
            x1 = qt[i, k]
            x2 = qt[i + 1, k]
            qt[i, k] = c * x1 + s * x2
            qt[i + 1, k] = c * x2 - s * x1
        x1 = d[i]
        x2 = d[i + 1]
        d[i] = c * x1 + s * x2
        d[i + 1] = c * x2 - s * x1


@kernel(inline="always")
def project_kernel(x0, A, b, m, x, lam, ws):
    """Project x0 onto {x : A[j]·x ≤ b[j], j < m} (kernel; no allocation).

    Parameters
    ----------
    x0 : ndarray, shape (nv,)
        The point to project.
    A : ndarray, shape (M, nv)
        Constraint normals; rows m.. are ignored.
    b : ndarray, shape (M,)
        Right-hand sides.
    m : int
        Number of constraints used, 0 ≤ m ≤ M.
    x : ndarray, shape (nv,)
        Out: the projection (the last iterate unless the status is ``QP_OK``).
    lam : ndarray, shape (M,)
        Out: the multipliers λ ≥ 0 (x − x0 + Aᵀλ = 0 at the optimum), zero off the active
        set and past m.
    ws : QPWorkspace
        From :func:`make_qp_workspace` with n_vars = nv and max_constraints ≥ m.

    Returns
    -------
    status : int
        ``QP_OK``, ``QP_INFEASIBLE``, ``QP_MAX_ITER`` or ``QP_BAD_INPUT`` (non-finite
        input, or sizes that do not match the workspace).
    n_active : int
        Size of the final active set.
    iterations : int
        Steps taken (each adds or drops one constraint).
    """
    x0, A, b, x, lam, ws = _borrowed((x0, A, b, x, lam, ws))
    qt = ws.qt
    r = ws.r
    rinv = ws.rinv
    d = ws.d
    step = ws.step
    hv = ws.hv
    hw = ws.hw
    u = ws.u
    act = ws.act
    at = ws.at
    bh = ws.bh
    res = ws.res
    inv_norm = ws.inv_norm
    state = ws.state
    tol = ws.settings[0]
    nv = x0.shape[0]
    for j in range(lam.shape[0]):
        lam[j] = 0.0
    if (x.shape[0] != nv or A.shape[1] != nv or qt.shape[0] != nv or m < 0
            or m > A.shape[0] or m > b.shape[0] or m > lam.shape[0]
            or m > inv_norm.shape[0] or at.shape[0] != nv):
        return QP_BAD_INPUT, 0, 0
    finite = True
    for k in range(nv):
        x[k] = x0[k]
        finite = finite and abs(x0[k]) <= 1.8e308
    # Aᵀ, then the rows' squared norms in a loop over rows that vectorises
    for j in range(m):
        res[j] = 0.0
        for k in range(nv):
            at[k, j] = A[j, k]
    for k in range(nv):
        for j in range(m):
            res[j] += at[k, j] * at[k, j]
    infeasible = False
    for j in range(m):
        nrm = res[j]
        nrm = math.sqrt(nrm) if 1e-280 <= nrm <= 1e280 else _row_norm(A, j, nv)
        bj = b[j]
        finite = finite and nrm == nrm and abs(bj) <= 1.8e308
        if nrm >= _TINY_ROW:
            inv_norm[j] = 1.0 / nrm
            bh[j] = bj / nrm
            state[j] = _ST_FREE
            if not abs(bh[j]) <= 1.8e308:
                infeasible = infeasible or bh[j] < 0.0  # â·x ≤ −inf: no finite x
                state[j] = _ST_IDLE
                bh[j] = 0.0
        else:  # a zero row: 0 ≤ b or no x at all
            inv_norm[j] = 0.0
            state[j] = _ST_IDLE
            bh[j] = 0.0
            infeasible = infeasible or bj < 0.0
    if not finite:
        return QP_BAD_INPUT, 0, 0
    if infeasible:
        return QP_INFEASIBLE, 0, 0

    for i in range(nv):
        for k in range(nv):
            qt[i, k] = 0.0
        qt[i, i] = 1.0
    q = 0
    it = 0
    max_it = 10 * (nv + m) + 10 if ws.settings[1] <= 0.0 else int(ws.settings[1])
    status = QP_OK
    while status == QP_OK:
        # the most violated constraint, by distance (rows normalised)
        xinf = 0.0
        for k in range(nv):
            xinf = max(xinf, abs(x[k]))
        for j in range(m):
            res[j] = 0.0
        for k in range(nv):  # A·x over rows in vector lanes
            xk = x[k]
            for j in range(m):
                res[j] += at[k, j] * xk
        p = -1
        worst = 0.0
        thr = tol * xinf
        for j in range(m):
            v = res[j] * inv_norm[j] - bh[j]
            if v > worst and state[j] == _ST_FREE and v > thr + tol * abs(bh[j]):
                worst = v
                p = j
        if p < 0:
            break
        viol = worst
        for k in range(nv):
            hv[k] = at[k, p] * inv_norm[p]  # â_p
        i = 0
        while i + 4 <= nv:  # d = Qᵀâ_p, four rows at a time: four independent sums
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for k in range(nv):
                c = hv[k]
                s0 += qt[i, k] * c
                s1 += qt[i + 1, k] * c
                s2 += qt[i + 2, k] * c
                s3 += qt[i + 3, k] * c
            d[i] = s0
            d[i + 1] = s1
            d[i + 2] = s2
            d[i + 3] = s3
            i += 4
        while i < nv:
            s0 = 0.0
            for k in range(nv):
                s0 += qt[i, k] * hv[k]
            d[i] = s0
            i += 1
        lam_p = 0.0
        while True:  # steps for p: drop active rows until p can be added, or infeasible
            if it >= max_it:
                status = QP_MAX_ITER
                break
            it += 1
            nd2 = 0.0
            for i in range(q, nv):
                nd2 += d[i] * d[i]
            for i in range(q - 1, -1, -1):
                s = d[i]
                for k in range(i + 1, q):
                    s -= r[i, k] * step[k]
                step[i] = s * rinv[i]
            t_dual = math.inf
            drop = -1
            for i in range(q):
                if step[i] > _POS_TOL:
                    t = u[i] / step[i]
                    if t < t_dual:
                        t_dual = t
                        drop = i
            primal = nd2 > _DEP_TOL * _DEP_TOL
            if not primal and drop < 0:
                status = QP_INFEASIBLE
                break
            t = max(viol, 0.0) / nd2 if primal else math.inf
            full = t <= t_dual
            if not full:
                t = t_dual
            for i in range(q):
                u[i] = max(u[i] - t * step[i], 0.0)
            lam_p += t
            if full:  # x += t·z, z = −Q₂Q₂ᵀâ_p = (‖d₂‖·sign) × the new row q of Qᵀ
                diag = _reflect(q, nv, nd2, qt, d, hv, hw)
                c = -t * diag
                for k in range(nv):
                    x[k] += c * qt[q, k]
                for i in range(q + 1):
                    r[i, q] = d[i]
                rinv[q] = 1.0 / diag
                u[q] = lam_p
                act[q] = p
                state[p] = _ST_ACTIVE
                q += 1
                break
            if primal:  # a partial step: x += t·z, then drop
                for i in range(q, nv):
                    c = t * d[i]
                    for k in range(nv):
                        x[k] -= c * qt[i, k]
            u[drop] = 0.0
            _drop_active(drop, q, nv, qt, r, rinv, d, u, act, state)
            q -= 1
            if primal:
                s = 0.0
                for k in range(nv):
                    s += at[k, p] * x[k]
                viol = s * inv_norm[p] - bh[p]
    for i in range(q):
        j = act[i]
        lam[j] = u[i] * inv_norm[j]
    return status, q, it


@kernel
def _project_batch(x0, A, b, tol, max_iter, x, lam, active, status, iterations):
    """:func:`project_kernel` over a batch: x0 (B, nv), A (B, M, nv), b (B, M)."""
    nb, nv = x0.shape
    mm = A.shape[1]
    ws = make_qp_workspace(nv, mm)
    ws.settings[0] = tol
    ws.settings[1] = max_iter
    for i in range(nb):
        st, _, it = project_kernel(x0[i], A[i], b[i], mm, x[i], lam[i], ws)
        status[i] = st
        iterations[i] = it
        for j in range(mm):
            active[i, j] = st != QP_BAD_INPUT and ws.state[j] == _ST_ACTIVE


@dataclass(frozen=True)
class QPResult:
    """The result of :func:`project` (leading axes: the batch).

    Attributes
    ----------
    x : ndarray, shape (..., nv)
        The projection (the last iterate where the status is not ``QP_OK``).
    status : ndarray of int, shape (...)
        ``QP_OK`` (0), ``QP_INFEASIBLE`` (1), ``QP_MAX_ITER`` (2) or ``QP_BAD_INPUT`` (3).
    multipliers : ndarray, shape (..., m)
        λ ≥ 0 with x − x0 + Aᵀλ = 0; zero off the active set.
    active : ndarray of bool, shape (..., m)
        The final active set (a subset of the rows that hold with equality).
    iterations : ndarray of int, shape (...)
        Steps taken (each adds or drops one constraint).
    """

    x: np.ndarray
    status: np.ndarray
    multipliers: np.ndarray
    active: np.ndarray
    iterations: np.ndarray

    @property
    def status_name(self):
        """:data:`QP_STATUS_NAMES` of ``status``: a str, or an array of str for a batch."""
        names = np.asarray(QP_STATUS_NAMES)[self.status]
        return str(names) if names.ndim == 0 else names

    @property
    def ok(self):
        """Whether each problem was solved (status ``QP_OK``): bool or bool array."""
        ok = self.status == QP_OK
        return bool(ok) if np.ndim(ok) == 0 else ok


def project(x0, A, b, *, tol: float = QP_TOL, max_iter: int | None = None) -> QPResult:
    """Euclidean projection of x0 onto the polytope {x : A x ≤ b}: min ½‖x − x0‖².

    A batch of problems over the leading axes (broadcast against each other) is solved in
    one compiled loop.

    Parameters
    ----------
    x0 : array_like, shape (..., nv)
        Points to project, nv ≥ 1.
    A : array_like, shape (..., m, nv)
        Constraint normals, m ≥ 0 rows; a zero row 0·x ≤ b holds iff b ≥ 0.
    b : array_like, shape (..., m)
        Right-hand sides.
    tol : float
        Relative feasibility tolerance, in [1e-15, 1e-3]: a row counts as violated when
        its distance past its boundary exceeds tol·(‖x‖∞ + |b_j|/‖A_j‖).
    max_iter : int, optional
        Most steps per problem, ≥ 1 (each adds or drops a constraint); default
        10·(nv + m) + 10, which no test instance has needed.

    Returns
    -------
    QPResult

    Raises
    ------
    ShapeError
        Shapes that do not fit together.
    RangeError
        Non-finite entries, or ``tol`` or ``max_iter`` out of range.
    """
    x0 = as_float_array(x0, "x0")
    A = as_float_array(A, "A")
    b = as_float_array(b, "b")
    if x0.ndim < 1 or x0.shape[-1] < 1:
        raise ShapeError(f"x0: expected shape (..., nv) with nv ≥ 1, got shape {x0.shape}")
    nv = x0.shape[-1]
    if A.ndim < 2 or A.shape[-1] != nv:
        raise ShapeError(f"A: expected shape (..., m, {nv}) (nv = {nv} from x0), "
                         f"got shape {A.shape}")
    m = A.shape[-2]
    if b.ndim < 1 or b.shape[-1] != m:
        raise ShapeError(f"b: expected shape (..., {m}) (m = {m} rows of A), "
                         f"got shape {b.shape}")
    try:
        batch = np.broadcast_shapes(x0.shape[:-1], A.shape[:-2], b.shape[:-1])
    except ValueError:
        raise ShapeError(f"x0, A, b: leading (batch) axes {x0.shape[:-1]}, {A.shape[:-2]}, "
                         f"{b.shape[:-1]} do not broadcast") from None
    for arr, name in ((x0, "x0"), (A, "A"), (b, "b")):
        require_finite(arr, name)
    try:
        tol = float(tol)
    except (TypeError, ValueError) as exc:
        raise RangeError(f"tol: expected a number, got {tol!r}") from exc
    lo, hi = QP_TOL_RANGE
    if not lo <= tol <= hi:
        raise RangeError(f"tol: expected a relative tolerance in [{lo:g}, {hi:g}], got {tol!r}")
    if max_iter is None:
        cap = 0.0
    elif isinstance(max_iter, (int, np.integer)) and 1 <= max_iter <= 10**9:
        cap = float(max_iter)
    else:
        raise RangeError(f"max_iter: expected an integer in [1, 1e9] or None, got {max_iter!r}")
    nb = math.prod(batch)
    # C-contiguous and writable (one kernel signature: numba types read-only arrays apart)
    xs = np.require(np.broadcast_to(x0, (*batch, nv)).reshape(nb, nv), None, "CW")
    As = np.require(np.broadcast_to(A, (*batch, m, nv)).reshape(nb, m, nv), None, "CW")
    bs = np.require(np.broadcast_to(b, (*batch, m)).reshape(nb, m), None, "CW")
    x = np.empty((nb, nv))
    lam = np.empty((nb, m))
    active = np.empty((nb, m), np.bool_)
    status = np.empty(nb, np.int64)
    iterations = np.empty(nb, np.int64)
    _project_batch(xs, As, bs, tol, cap, x, lam, active, status, iterations)
    return QPResult(x.reshape(*batch, nv), status.reshape(batch),
                    lam.reshape(*batch, m), active.reshape(*batch, m),
                    iterations.reshape(batch))
