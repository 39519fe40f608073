"""Run metrics, accumulated online while a simulation runs (spec issue 3, §2.11 eq. 52).

Six error groups are tracked per run, each a scalar signal per control step computed from
the *true* poses (not the noisy measurements the controller sees):

=============  =======================================================  =====  =========
group          signal                                                   unit   threshold
=============  =======================================================  =====  =========
tracking       sqrt(Σ_i ‖r_id − r_i‖²)                                  m      0.02
centroid       ‖(e_xc, e_yc)‖                                           m      0.02
orientation    |e_θc|                                                   rad    0.05
shape          ‖(e_p, e_q, e_β)‖ (n = 3) or |e_d| (n = 2)               mixed  0.02
heading        max_i |e_qi|                                             rad    0.05
sync           sqrt(Σ_i ‖Δ_i‖²), Δ = S_G e / n                          m      0.02
=============  =======================================================  =====  =========

For each group: IAE = ∫|s|dt, ISE = ∫s²dt, RMS = sqrt(ISE/T), max, final value and the
settling time (the time after which the signal stays below its threshold; NaN if it is
above the threshold at the end). ``shape_iae`` is the formation-shape error
∫‖(δp, δq, δβ)‖dt. Also: time in saturation (s, any robot's command changed by the
saturation), the peak wheel speed the controller commanded and the peak motor target the
plant applied after its limit (rad/s; they differ when the plant clips a command the
controller did not saturate), and
the Lyapunov function V = ½Σ_i(e_li² + e_pi²) = ½Σ_i‖e_i‖² of (52) with the fraction of
steps on which it rises.

Safety (issue 13), from the true poses at the control instants: the smallest centre distance
of two robots, the smallest body gap to an obstacle (circle rim or wall, minus the robot
radius), the body overlaps that began (``collisions``), the steps with a gap below the
safety margin (``clearance_violations``, with :data:`CLEARANCE_TOLERANCE`), and from the
safety filter the time it had an active constraint, its infeasible steps and its stalls.

Honesty rules. A run whose signals ever become NaN or inf is ``diverged``; it has no
settling times (NaN) and is never ``converged``. Otherwise a run is ``diverged`` when its
tracking or centroid error *grew*: it ends more than :data:`DIVERGENCE_GROWTH` above, and
more than twice, its value at t = 0. A far start that closes in is not divergence, however
far it began.

The accumulator is a flat float array per run so the compiled simulator can update it
without keeping the trajectories; :func:`finalize` turns it into a :class:`Metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import make_dataclass

import numpy as np

from ._jit import kernel

#: Error groups, their units and settling thresholds.
GROUPS = ("tracking", "centroid", "orientation", "shape", "heading", "sync")
UNITS = {"tracking": "m", "centroid": "m", "orientation": "rad", "shape": "m, rad",
         "heading": "rad", "sync": "m"}
THRESHOLDS = np.array([0.02, 0.02, 0.05, 0.02, 0.05, 0.02])

_G = len(GROUPS)
_PER = 6  # iae, ise, max, final, last time above threshold, initial value
(I_SAT, I_WHEEL, I_VFINAL, I_VMAX, I_VRISE, I_VPREV, I_STEPS, I_NONFINITE,
 I_WHEEL_APPLIED, I_MIN_PAIR, I_MIN_CLEAR, I_COLLISIONS, I_OVERLAP_PREV, I_CLEAR_VIOL,
 I_FILTER_TIME, I_INFEASIBLE, I_STALLS, I_STALLED_PREV) = range(_G * _PER, _G * _PER + 18)
#: Length of one run's accumulator.
SIZE = _G * _PER + 18
#: Tolerance (m) below the margin before a step counts as a clearance violation: the
#: sampled loop may dip by ~0.1 mm between control instants.
CLEARANCE_TOLERANCE = 1e-3
#: Growth (m) of the tracking or centroid error, from t = 0 to the end, that counts as
#: divergence (with the end value also above twice the start value).
DIVERGENCE_GROWTH = 1.0

#: Statistics kept per error group, in the order of :func:`metric_names`.
GROUP_STATS = ("iae", "ise", "rms", "max", "final", "settling_time")
#: Run-wide float metrics after the group ones, in order.
EXTRAS = ("saturation_time", "peak_wheel_speed_commanded", "peak_wheel_speed_applied",
          "lyapunov_final", "lyapunov_max", "lyapunov_rise_fraction")
#: Safety metrics (issue 13), after the extras.
SAFETY = ("min_pair_distance", "min_clearance", "collisions", "clearance_violations",
          "filter_active_time", "infeasible_steps", "stalls")
#: The boolean verdicts, last.
FLAGS = ("diverged", "converged")
_NAMES = (*(f"{g}_{s}" for g in GROUPS for s in GROUP_STATS), *EXTRAS, *SAFETY, *FLAGS)
_NAME_SET = frozenset(_NAMES)

_UNIT_OF = {"iae": "·s", "ise": "²·s", "rms": "", "max": "", "final": ""}


def _metrics_doc() -> str:
    lines = [
        "Named metrics of one run (:func:`finalize`): a frozen dataclass that is also a",
        "read-only mapping from metric name to value.",
        "",
        "``m.tracking_iae`` and ``m[\"tracking_iae\"]`` are the same number; ``keys()``,",
        "``items()``, ``len`` and iteration follow :func:`metric_names`. ``converged`` and",
        "``diverged`` are real booleans (``True == 1.0`` still holds).",
        ":meth:`as_dict` gives a plain dict for tables and JSON, and",
        "``dataclasses.replace(m, peak_wheel_speed_applied=math.nan)`` a changed copy.",
        "Fields may be added in later versions: use the names, not positions.",
        "",
        "Attributes",
        "----------",
    ]
    for g in GROUPS:
        lines += [", ".join(f"{g}_{s}" for s in GROUP_STATS) + " : float",
                  f"    {g.capitalize()} error ({UNITS[g]}): IAE (·s), ISE (²·s), RMS, max, "
                  "final value, and", "    settling time (s; NaN if never settled)."]
    lines += [
        "saturation_time : float", "    Time in saturation (s).",
        "peak_wheel_speed_commanded : float",
        "    Largest |wheel speed| the controller commanded (rad/s).",
        "peak_wheel_speed_applied : float",
        "    Largest |wheel speed| the plant applied (rad/s); NaN when unknown (a bag).",
        "lyapunov_final, lyapunov_max : float", "    V of (52) at the end and its maximum (m²).",
        "lyapunov_rise_fraction : float", "    Fraction of steps on which V rose.",
        "min_pair_distance : float",
        "    Smallest distance between two robots' centres (m; inf for one robot).",
        "min_clearance : float",
        "    Smallest gap between a robot's body and an obstacle (m; inf without obstacles).",
        "collisions : float",
        "    Body overlaps that began (robot–robot or robot–obstacle), counted once each.",
        "clearance_violations : float",
        "    Control steps with a gap below the safety margin (less 1 mm).",
        "filter_active_time : float",
        "    Time (s) the safety filter had an active constraint.",
        "infeasible_steps : float",
        "    Steps on which the filter's QP had no solution (the robots were stopped).",
        "stalls : float",
        "    Times a robot stood still against its nominal command for the stall time.",
        "diverged : bool", "    Non-finite signals, or the tracking or centroid error grew.",
        "converged : bool",
        "    Finite, not diverged, and every group's final value below its threshold.",
    ]
    return "\n".join(lines)


class _MetricsMapping(Mapping):
    """The read-only mapping behaviour of :class:`Metrics` (by metric name)."""

    __slots__ = ()

    def __getitem__(self, key: str) -> float | bool:
        if key not in _NAME_SET:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(_NAMES)

    def __len__(self) -> int:
        return len(_NAMES)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={getattr(self, k)!r}" for k in _NAMES)
        return f"Metrics({inner})"

    def as_dict(self) -> dict[str, float | bool]:
        """The metrics as a plain dict, in the order of :func:`metric_names`.

        Returns
        -------
        dict of str to float or bool
            Floats, and ``converged`` / ``diverged`` as bool (JSON true / false; a bool
            column in a DataFrame or Parquet file).
        """
        return {k: getattr(self, k) for k in _NAMES}


Metrics = make_dataclass(
    "Metrics", [(k, bool if k in FLAGS else float) for k in _NAMES],
    bases=(_MetricsMapping,), frozen=True, eq=False)
Metrics.__module__ = __name__
Metrics.__doc__ = _metrics_doc()


def empty_accumulators(batch: int) -> np.ndarray:
    """Fresh accumulators for ``batch`` runs.

    Parameters
    ----------
    batch : int
        Number of runs.

    Returns
    -------
    ndarray, shape (batch, SIZE)
    """
    acc = np.zeros((batch, SIZE))
    acc[:, [g * _PER + 4 for g in range(_G)]] = -1.0
    acc[:, I_VPREV] = np.nan
    acc[:, I_MIN_PAIR] = np.inf
    acc[:, I_MIN_CLEAR] = np.inf
    return acc


@kernel(inline="always")
def note_applied_wheels(acc, wheel_peak):
    """Record the largest |wheel speed| the plant applied in a substep (kernel).

    Parameters
    ----------
    acc : ndarray, shape (SIZE,)
        One run's accumulator.
    wheel_peak : float
        Largest |ω_R|, |ω_L| target over the robots in this substep (rad/s), after the
        plant's limit (before a wheel slip, which changes the ground speed, not the motor's).
    """
    if not wheel_peak <= acc[I_WHEEL_APPLIED]:  # also keeps a NaN
        acc[I_WHEEL_APPLIED] = wheel_peak


@kernel(inline="always")
def update(acc, t, dt, signals, saturated, wheel_peak, V):
    """Add one control step to a run's accumulator (kernel).

    Parameters
    ----------
    acc : ndarray, shape (SIZE,)
        One run's accumulator.
    t : float
        Time of the step (s).
    dt : float
        Control period (s).
    signals : ndarray, shape (6,)
        The group signals, in the order of :data:`GROUPS`.
    saturated : bool
        Any robot's command was changed by the saturation.
    wheel_peak : float
        Largest commanded |wheel speed| this step (rad/s).
    V : float
        Lyapunov function (52) this step (m²).
    """
    first = acc[I_STEPS] == 0
    for g in range(_G):
        s = signals[g]
        if not math.isfinite(s):
            acc[I_NONFINITE] = 1.0
        base = g * _PER
        if first:
            acc[base + 5] = s
        acc[base] += abs(s) * dt
        acc[base + 1] += s * s * dt
        if abs(s) > acc[base + 2]:
            acc[base + 2] = abs(s)
        acc[base + 3] = s
        if abs(s) >= THRESHOLDS[g]:
            acc[base + 4] = t
    if saturated:
        acc[I_SAT] += dt
    if not wheel_peak <= acc[I_WHEEL]:
        acc[I_WHEEL] = wheel_peak
    if not math.isfinite(V) or not math.isfinite(wheel_peak):
        acc[I_NONFINITE] = 1.0
    if V > acc[I_VMAX]:
        acc[I_VMAX] = V
    if acc[I_STEPS] > 0 and V > acc[I_VPREV] * (1.0 + 1e-12) + 1e-300:
        acc[I_VRISE] += 1.0
    acc[I_VPREV] = V
    acc[I_VFINAL] = V
    acc[I_STEPS] += 1.0


@kernel(inline="always")
def update_safety(acc, dt, pair, clearance, contact, margin, active, infeasible, stalled):
    """Add one control step's safety measurements to a run's accumulator (kernel).

    Parameters
    ----------
    acc : ndarray, shape (SIZE,)
        One run's accumulator.
    dt : float
        Control period (s).
    pair : float
        Smallest centre distance of two robots this step (m).
    clearance : float
        Smallest body gap to an obstacle this step (m).
    contact : float
        Centre distance at which two bodies touch: twice the robot radius (m).
    margin : float
        Safety margin (m): gaps below it (less :data:`CLEARANCE_TOLERANCE`) are violations.
    active, infeasible, stalled : bool
        The safety filter had an active constraint, found no solution, saw a stall.
    """
    if not pair >= acc[I_MIN_PAIR]:
        acc[I_MIN_PAIR] = pair
    if not clearance >= acc[I_MIN_CLEAR]:
        acc[I_MIN_CLEAR] = clearance
    overlap = pair < contact or clearance < 0.0
    if overlap and not acc[I_OVERLAP_PREV] > 0:
        acc[I_COLLISIONS] += 1.0
    acc[I_OVERLAP_PREV] = 1.0 if overlap else 0.0
    if pair - contact < margin - CLEARANCE_TOLERANCE or \
            clearance < margin - CLEARANCE_TOLERANCE:
        acc[I_CLEAR_VIOL] += 1.0
    if active:
        acc[I_FILTER_TIME] += dt
    if infeasible:
        acc[I_INFEASIBLE] += 1.0
    if stalled and not acc[I_STALLED_PREV] > 0:
        acc[I_STALLS] += 1.0
    acc[I_STALLED_PREV] = 1.0 if stalled else 0.0


def finalize(acc: np.ndarray, dt: float, duration: float) -> Metrics:
    """Turn one run's accumulator into named metrics.

    Parameters
    ----------
    acc : ndarray, shape (SIZE,)
        Accumulator of :func:`update`.
    dt : float
        Control period (s).
    duration : float
        Simulated time (s); unused by the RMS, which divides by (steps × dt).

    Returns
    -------
    Metrics
        ``{group}_{iae,ise,rms,max,final,settling_time}`` for each group, plus
        ``saturation_time``, ``peak_wheel_speed_commanded``, ``peak_wheel_speed_applied``,
        ``lyapunov_final``, ``lyapunov_max``, ``lyapunov_rise_fraction`` (floats),
        ``diverged`` (bool: non-finite, or the error grew, see the module notes) and
        ``converged`` (bool: finite, and every group's final value below its threshold).
    """
    return finalize_batch(np.asarray(acc, dtype=float)[None, :], dt)[0]


def finalize_batch(acc: np.ndarray, dt: float) -> tuple[Metrics, ...]:
    """:func:`finalize` for every run of a batch at once (columns in numpy, no loop over
    the metrics of a run).

    Parameters
    ----------
    acc : ndarray, shape (B, SIZE)
        One accumulator of :func:`update` per run.
    dt : float
        Control period (s).

    Returns
    -------
    tuple of Metrics
        One per run, equal to :func:`finalize` of its row.
    """
    return tuple(MetricsTable.from_accumulators(acc, dt))


def finalize_columns(acc: np.ndarray, dt: float) -> list[np.ndarray]:
    """The metrics of every run of a batch as columns, in :func:`metric_names` order.

    What :func:`finalize_batch` turns into :class:`Metrics`; a sweep writes these columns
    as they are (no object per run).

    Parameters
    ----------
    acc : ndarray, shape (B, SIZE)
        One accumulator of :func:`update` per run.
    dt : float
        Control period (s).

    Returns
    -------
    list of ndarray, each shape (B,)
        float64, and bool for ``diverged`` and ``converged``.
    """
    acc = np.asarray(acc, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != SIZE:
        raise ValueError(f"acc: expected shape (B, {SIZE}), got {acc.shape}")
    nonfinite = acc[:, I_NONFINITE] > 0
    converged = ~nonfinite
    diverged = nonfinite.copy()
    span = acc[:, I_STEPS] * dt  # ISE sums T samples of dt each: T·dt of time
    has_span = span > 0
    safe_span = np.where(has_span, span, 1.0)
    cols: list[np.ndarray] = []
    with np.errstate(invalid="ignore", divide="ignore"):
        for g, name in enumerate(GROUPS):
            iae, ise, mx, final, last, initial = acc[:, g * _PER: g * _PER + _PER].T
            above_at_end = ~(np.abs(final) < THRESHOLDS[g])  # NaN is not below
            settling = np.where(above_at_end | nonfinite, math.nan,
                                np.where(last < 0, 0.0, last + dt))
            cols += [iae, ise, np.where(has_span, np.sqrt(ise / safe_span), 0.0), mx, final,
                     settling]
            converged &= ~above_at_end
            if name in ("tracking", "centroid"):
                diverged |= (final - initial > DIVERGENCE_GROWTH) & (final > 2.0 * initial)
        steps = np.maximum(acc[:, I_STEPS], 1.0)
        cols += [acc[:, I_SAT], acc[:, I_WHEEL], acc[:, I_WHEEL_APPLIED], acc[:, I_VFINAL],
                 acc[:, I_VMAX], acc[:, I_VRISE] / np.maximum(steps - 1.0, 1.0)]
    cols += [acc[:, i] for i in (I_MIN_PAIR, I_MIN_CLEAR, I_COLLISIONS, I_CLEAR_VIOL,
                                 I_FILTER_TIME, I_INFEASIBLE, I_STALLS)]
    cols += [diverged, converged & ~diverged]
    return cols


class MetricsTable(Sequence):
    """The metrics of a batch: a sequence of :class:`Metrics`, one per run, over columns.

    What :func:`clustersync.simulate` returns as ``result.metrics``. A run's
    :class:`Metrics` is built when it is first read, so a batch of 10,000 runs costs no
    Python object per run until then (7 µs a run, most of a batch's time outside the
    compiled loop); :attr:`columns` gives every metric of every run as an array. Indexing,
    negative indices, slices, iteration and ``len`` behave as for a tuple of Metrics, and
    ``==`` compares run by run with any sequence of metric mappings (a tuple of Metrics
    included).

    Parameters
    ----------
    columns : sequence of ndarray, each shape (B,)
        The metrics in :func:`metric_names` order (:func:`finalize_columns`).
    """

    __slots__ = ("_cols", "_rows")

    def __init__(self, columns: Sequence[np.ndarray]):
        if len(columns) != len(_NAMES):
            raise ValueError(f"columns: expected {len(_NAMES)} (metric_names()), got "
                             f"{len(columns)}")
        cols = []
        for name, c in zip(_NAMES, columns, strict=True):
            c = np.array(c, dtype=bool if name in FLAGS else float)  # a copy, then frozen
            if c.ndim != 1 or (cols and c.shape != cols[0].shape):
                raise ValueError(f"columns: {name} must be one value per run, shape "
                                 f"{cols[0].shape if cols else '(B,)'}, got {c.shape}")
            c.flags.writeable = False
            cols.append(c)
        self._cols = tuple(cols)
        self._rows: list[Metrics | None] = [None] * len(cols[0])

    @classmethod
    def from_accumulators(cls, acc: np.ndarray, dt: float) -> MetricsTable:
        """The table of a batch's accumulators (:func:`finalize_columns`).

        Parameters
        ----------
        acc : ndarray, shape (B, SIZE)
            One accumulator of :func:`update` per run.
        dt : float
            Control period (s).

        Returns
        -------
        MetricsTable
        """
        return cls(finalize_columns(acc, dt))

    @classmethod
    def of(cls, metrics: Sequence[Mapping]) -> MetricsTable:
        """``metrics`` as a table: itself if it is one, else the columns of its runs.

        Parameters
        ----------
        metrics : sequence of Metrics
            One per run (a driver's tuple, say).

        Returns
        -------
        MetricsTable
        """
        if isinstance(metrics, MetricsTable):
            return metrics
        return cls([[m[k] for m in metrics] for k in _NAMES])

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Every metric as a read-only array over the runs (float64; bool for ``diverged``
        and ``converged``), in :func:`metric_names` order."""
        return dict(zip(_NAMES, self._cols, strict=True))

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return MetricsTable([c[i] for c in self._cols])
        try:
            j = range(len(self._rows))[i]  # the index rules of a tuple, IndexError included
        except TypeError:
            raise TypeError(f"MetricsTable indices must be integers or slices, not "
                            f"{type(i).__name__}") from None
        m = self._rows[j]
        if m is None:
            m = self._rows[j] = _metrics_of(_one_nan([c[j].item() for c in self._cols]))
        return m

    def __iter__(self) -> Iterator[Metrics]:
        if any(m is None for m in self._rows):  # every run at once: one tolist per column
            lists = [_one_nan(c.tolist()) if c.dtype != bool and np.isnan(c).any() else
                     c.tolist() for c in self._cols]
            self._rows = [m if m is not None else _metrics_of(row) for m, row in
                          zip(self._rows, zip(*lists, strict=True), strict=True)]
        return iter(self._rows)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Sequence) or isinstance(other, (str, bytes)):
            return NotImplemented
        return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))

    __hash__ = None  # mutable cache, value equality: like a list, not hashable

    def __repr__(self) -> str:
        return f"MetricsTable({len(self)} runs × {len(_NAMES)} metrics)"


def _one_nan(values: list) -> list:
    """``values`` (Python floats and bools, the field types of Metrics: ``.item()`` or
    ``tolist()``) with every NaN as the one ``math.nan`` object, so two runs' equal metrics
    compare equal (dicts compare by identity first, and NaN != NaN)."""
    return [math.nan if v != v else v for v in values]


def _metrics_of(values) -> Metrics:
    """A Metrics of values in :func:`metric_names` order, without the frozen ``__init__``
    (51 ``object.__setattr__`` calls, 10 µs a run): its instance dict in one step."""
    m = object.__new__(Metrics)
    object.__setattr__(m, "__dict__", dict(zip(_NAMES, values, strict=True)))
    return m


def metric_names() -> list[str]:
    """Names of every metric :func:`finalize` returns, in order.

    Returns
    -------
    list of str
    """
    return list(_NAMES)
