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
∫‖(δp, δq, δβ)‖dt. Also: time in saturation (s, any robot saturated), the peak wheel speed
(rad/s), and the Lyapunov function V = ½Σ_i(e_li² + e_pi²) = ½Σ_i‖e_i‖² of (52) with the
fraction of steps on which it rises.

The accumulator is a flat float array per run so the compiled simulator can update it
without keeping the trajectories; :func:`finalize` turns it into a dict.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import kernel

#: Error groups, their units and settling thresholds.
GROUPS = ("tracking", "centroid", "orientation", "shape", "heading", "sync")
UNITS = {"tracking": "m", "centroid": "m", "orientation": "rad", "shape": "m, rad",
         "heading": "rad", "sync": "m"}
THRESHOLDS = np.array([0.02, 0.02, 0.05, 0.02, 0.05, 0.02])

_G = len(GROUPS)
_PER = 5  # iae, ise, max, final, last time above threshold
I_SAT, I_WHEEL, I_VFINAL, I_VMAX, I_VRISE, I_VPREV, I_STEPS, I_NONFINITE = range(
    _G * _PER, _G * _PER + 8)
#: Length of one run's accumulator.
SIZE = _G * _PER + 8
DIVERGENCE_LIMIT = 5.0  # m: a tracking or centroid error beyond this counts as divergence


def empty_accumulators(batch: int) -> np.ndarray:
    """Fresh accumulators for ``batch`` runs, shape (batch, SIZE)."""
    acc = np.zeros((batch, SIZE))
    acc[:, [g * _PER + 4 for g in range(_G)]] = -1.0
    acc[:, I_VPREV] = np.nan
    return acc


@kernel(inline="always")
def update(acc, t, dt, signals, saturated, wheel_peak, V):
    """Add one control step to a run's accumulator (kernel).

    Parameters
    ----------
    acc : (SIZE,) accumulator row; t : time of the step (s); dt : control period (s);
    signals : (6,) group signals; saturated : bool, any robot saturated; wheel_peak : largest
    |wheel speed| this step (rad/s); V : Lyapunov function (52) this step (m²).
    """
    for g in range(_G):
        s = signals[g]
        if not math.isfinite(s):
            acc[I_NONFINITE] = 1.0
        base = g * _PER
        acc[base] += abs(s) * dt
        acc[base + 1] += s * s * dt
        if abs(s) > acc[base + 2]:
            acc[base + 2] = abs(s)
        acc[base + 3] = s
        if abs(s) >= THRESHOLDS[g]:
            acc[base + 4] = t
    if saturated:
        acc[I_SAT] += dt
    if wheel_peak > acc[I_WHEEL]:
        acc[I_WHEEL] = wheel_peak
    if V > acc[I_VMAX]:
        acc[I_VMAX] = V
    if acc[I_STEPS] > 0 and V > acc[I_VPREV] * (1.0 + 1e-12) + 1e-300:
        acc[I_VRISE] += 1.0
    acc[I_VPREV] = V
    acc[I_VFINAL] = V
    acc[I_STEPS] += 1.0


def finalize(acc: np.ndarray, dt: float, duration: float) -> dict[str, float]:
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
    dict of str to float
        ``{group}_{iae,ise,rms,max,final,settling_time}`` for each group, plus
        ``saturation_time``, ``peak_wheel_speed``, ``lyapunov_final``, ``lyapunov_max``,
        ``lyapunov_rise_fraction``, ``diverged`` (1.0/0.0) and ``converged`` (1.0/0.0: every
        group's final value below its threshold).
    """
    out: dict[str, float] = {}
    converged = True
    diverged = bool(acc[I_NONFINITE] > 0)
    for g, name in enumerate(GROUPS):
        iae, ise, mx, final, last = acc[g * _PER: g * _PER + _PER]
        out[f"{name}_iae"] = float(iae)
        out[f"{name}_ise"] = float(ise)
        span = acc[I_STEPS] * dt  # ISE sums T samples of dt each: T·dt of time
        out[f"{name}_rms"] = float(math.sqrt(ise / span)) if span > 0 else 0.0
        out[f"{name}_max"] = float(mx)
        out[f"{name}_final"] = float(final)
        above_at_end = abs(final) >= THRESHOLDS[g]
        out[f"{name}_settling_time"] = (math.nan if above_at_end else
                                        0.0 if last < 0 else float(last + dt))
        converged &= not above_at_end
        if name in ("tracking", "centroid") and not (mx <= DIVERGENCE_LIMIT):
            diverged = True
    steps = max(acc[I_STEPS], 1.0)
    out["saturation_time"] = float(acc[I_SAT])
    out["peak_wheel_speed"] = float(acc[I_WHEEL])
    out["lyapunov_final"] = float(acc[I_VFINAL])
    out["lyapunov_max"] = float(acc[I_VMAX])
    out["lyapunov_rise_fraction"] = float(acc[I_VRISE] / max(steps - 1.0, 1.0))
    out["diverged"] = float(diverged)
    out["converged"] = float(converged and not diverged)
    return out


def metric_names() -> list[str]:
    """Names of every metric :func:`finalize` returns, in order.

    Returns
    -------
    list of str
    """
    return list(finalize(empty_accumulators(1)[0], 0.02, 1.0))
