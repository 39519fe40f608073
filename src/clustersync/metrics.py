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

Honesty rules. A run whose signals ever become NaN or inf is ``diverged``; it has no
settling times (NaN) and is never ``converged``. Otherwise a run is ``diverged`` when its
tracking or centroid error *grew*: it ends more than :data:`DIVERGENCE_GROWTH` above, and
more than twice, its value at t = 0. A far start that closes in is not divergence, however
far it began.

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
_PER = 6  # iae, ise, max, final, last time above threshold, initial value
(I_SAT, I_WHEEL, I_VFINAL, I_VMAX, I_VRISE, I_VPREV, I_STEPS, I_NONFINITE,
 I_WHEEL_APPLIED) = range(_G * _PER, _G * _PER + 9)
#: Length of one run's accumulator.
SIZE = _G * _PER + 9
#: Growth (m) of the tracking or centroid error, from t = 0 to the end, that counts as
#: divergence (with the end value also above twice the start value).
DIVERGENCE_GROWTH = 1.0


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
        ``saturation_time``, ``peak_wheel_speed_commanded``, ``peak_wheel_speed_applied``,
        ``lyapunov_final``, ``lyapunov_max``, ``lyapunov_rise_fraction``, ``diverged``
        (1.0/0.0: non-finite, or the error grew, see the module notes) and ``converged``
        (1.0/0.0: finite, and every group's final value below its threshold).
    """
    out: dict[str, float] = {}
    nonfinite = bool(acc[I_NONFINITE] > 0)
    converged = not nonfinite
    diverged = nonfinite
    for g, name in enumerate(GROUPS):
        iae, ise, mx, final, last, initial = acc[g * _PER: g * _PER + _PER]
        out[f"{name}_iae"] = float(iae)
        out[f"{name}_ise"] = float(ise)
        span = acc[I_STEPS] * dt  # ISE sums T samples of dt each: T·dt of time
        out[f"{name}_rms"] = float(math.sqrt(ise / span)) if span > 0 else 0.0
        out[f"{name}_max"] = float(mx)
        out[f"{name}_final"] = float(final)
        above_at_end = not abs(final) < THRESHOLDS[g]  # NaN is not below
        out[f"{name}_settling_time"] = (math.nan if above_at_end or nonfinite else
                                        0.0 if last < 0 else float(last + dt))
        converged &= not above_at_end
        grew = final - initial > DIVERGENCE_GROWTH and final > 2.0 * initial
        if name in ("tracking", "centroid") and grew:
            diverged = True
    steps = max(acc[I_STEPS], 1.0)
    out["saturation_time"] = float(acc[I_SAT])
    out["peak_wheel_speed_commanded"] = float(acc[I_WHEEL])
    out["peak_wheel_speed_applied"] = float(acc[I_WHEEL_APPLIED])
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
