"""Periods of a reference: when the robots' reference headings repeat (formations §2.2).

The Floquet certificate (:mod:`clustersync.floquet`) integrates the mode-B error dynamics
over one period of N(t), i.e. of the reference headings q_id(t). :func:`detect_period` finds
that period from the trajectory's signals (offset + rate·t + Σ sinusoids) and verifies it on
the headings; :func:`control_horizon` stretches it to an integer number of control steps for
the sampled loop.

Headings follow REP-103 (counter-clockwise from +x); the cluster orientation θ_c, whose
rate contributes a frequency, is clockwise from +y (spec §2.3). Times in s, angles in rad,
angular frequencies in rad/s.

Layer: core math, above :mod:`clustersync.trajectories`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from ._format import fmt
from ._validate import positive
from .angles import wrap_angle
from .defaults import DEFAULTS
from .errors import RangeError, ShapeError
from .gains import check_robot_count
from .trajectories import ClusterTrajectory, robot_references

__all__ = ["PeriodInfo", "control_horizon", "detect_period"]

#: Longest period (s) accepted as a period of the reference: beyond it the frequencies are
#: treated as incommensurate (a period of days is no use for a certificate).
MAX_PERIOD = 1e5
#: Largest denominator of the frequency ratios tried when looking for a common period.
MAX_DENOMINATOR = 1000
#: Largest multiple of the period tried to make it an integer number of control steps.
MAX_PERIOD_MULTIPLE = 64



def _check_traj(traj: ClusterTrajectory, n: int | None) -> int:
    if not isinstance(traj, ClusterTrajectory):
        raise RangeError(f"traj: expected a clustersync.trajectories.ClusterTrajectory, got "
                         f"{type(traj).__name__}")
    nt = int(traj.n_robots)
    if n is None:
        return check_robot_count(nt)
    n = check_robot_count(n)
    if n != nt:
        raise ShapeError(f"n: the trajectory is for {nt} robots, got n = {n}")
    return n


def _headings(traj: ClusterTrajectory, t: np.ndarray, v_min: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Reference headings and turn rates at times t (T,), shapes (T, n).

    Where the reference is slower than ``v_min`` its heading is held (the controller's rule,
    spec §2.13 step 3) and ω_id = 0; a robot that never moves keeps its first heading 0.
    """
    ref = robot_references(traj, t, v_min=v_min)
    q, w, ok = ref.heading, ref.omega, ref.defined
    if not ok.all():
        idx = np.where(ok, np.arange(len(t))[:, None], -1)
        idx = np.maximum.accumulate(idx, axis=0)
        first = np.argmax(ok, axis=0)  # before the first defined sample: hold that one
        idx = np.where(idx < 0, first[None, :], idx)
        q = np.take_along_axis(q, idx, axis=0)
        w = np.where(ok, w, 0.0)
    return q, w


@dataclass(frozen=True)
class PeriodInfo:
    """What :func:`detect_period` found about a reference.

    Attributes
    ----------
    period : float or None
        The common period T_p of the robot headings (s); None when there is none (or N is
        constant).
    constant : bool
        The headings never change (straight line): N is constant and any horizon is a
        period.
    frequencies : tuple of float
        The angular frequencies found (rad/s): every sinusoid and the rate of θ_c.
    reason : str
        How the period was found, or why there is none.
    """

    period: float | None
    constant: bool
    frequencies: tuple[float, ...]
    reason: str


def detect_period(traj: ClusterTrajectory, *, v_min: float = DEFAULTS["v_min"],
                  max_period: float = MAX_PERIOD) -> PeriodInfo:
    """Find the period of the reference headings q_id(t) (hence of N(t)).

    Every :class:`~clustersync.trajectories.Signal` is offset + rate·t + Σ sinusoids. The
    robot velocities (so the headings) repeat when every sinusoid and the rotation θ_c
    (rate r: period 2π/|r|) repeat; a rate of x_c or y_c only adds a constant velocity.
    The angular frequencies are reduced to a common fundamental by rational ratios
    (denominators ≤ :data:`MAX_DENOMINATOR`, relative tolerance 1e-9), and the candidate is
    verified numerically: the headings and turn rates must repeat after it.

    Parameters
    ----------
    traj : ClusterTrajectory
        The desired cluster trajectory.
    v_min : float
        Speed (m/s) below which a heading is held (as the controller does).
    max_period : float
        Longest acceptable period (s); beyond it the frequencies count as incommensurate.

    Returns
    -------
    PeriodInfo

    Raises
    ------
    RangeError
        ``traj`` is not a ClusterTrajectory, or ``v_min`` / ``max_period`` not > 0.
    """
    _check_traj(traj, None)
    v_min = positive(v_min, "v_min")
    max_period = positive(max_period, "max_period")
    freqs: list[float] = []
    for name, sig in zip(traj.names, traj.signals, strict=True):
        freqs += [abs(w) for a, w, _ in sig.terms if a != 0.0 and w != 0.0]
        if name == "theta_c" and sig.rate != 0.0:
            freqs.append(abs(sig.rate))
    freqs_t = tuple(sorted(set(freqs)))
    probe = np.linspace(0.0, 1.0, 33) * (2 * math.pi / freqs_t[0] if freqs_t else 100.0)
    if not freqs_t:
        q, _ = _headings(traj, probe, v_min)
        if np.abs(np.sin(q - q[:1])).max() < 1e-12:
            return PeriodInfo(None, True, (), "no sinusoid and no rotation: the headings are "
                                              "constant (N constant)")
        return PeriodInfo(None, False, (), "no frequencies, yet the headings change")
    base = freqs_t[0]
    fracs = []
    for w in freqs_t:
        fr = Fraction(w / base).limit_denominator(MAX_DENOMINATOR)
        if abs(float(fr) - w / base) > 1e-9 * (w / base):
            return PeriodInfo(None, False, freqs_t, f"incommensurate frequencies: {fmt(w)} and "
                                                    f"{fmt(base)} rad/s have no common period")
        fracs.append(fr)
    lcm_den = math.lcm(*(fr.denominator for fr in fracs))
    g = math.gcd(*(fr.numerator * (lcm_den // fr.denominator) for fr in fracs))
    omega0 = base * g / lcm_den
    period = 2 * math.pi / omega0
    if period > max_period:
        return PeriodInfo(None, False, freqs_t, f"the common period {fmt(period)} s exceeds "
                                                f"{fmt(max_period)} s")
    t = np.linspace(0.0, period, 97)
    q0, w0 = _headings(traj, t, v_min)
    q1, w1 = _headings(traj, t + period, v_min)
    dq = np.abs(wrap_angle(q1 - q0)).max()
    dw = np.abs(w1 - w0).max()
    if dq > 1e-6 or dw > 1e-6 * (1.0 + np.abs(w0).max()):
        return PeriodInfo(None, False, freqs_t,
                          f"the frequencies repeat after {fmt(period)} s but the headings do "
                          f"not (change {fmt(dq)} rad): a shape variable with a rate?")
    if np.abs(np.sin(q0 - q0[:1])).max() < 1e-12:
        return PeriodInfo(None, True, freqs_t, "the headings are constant (N constant)")
    plural = "y" if len(freqs_t) == 1 else "ies"
    return PeriodInfo(period, False, freqs_t, f"common period of {len(freqs_t)} frequenc{plural}")


def _positive_int(x, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1:
        raise RangeError(f"{name}: expected a positive integer, got {x!r}")
    return int(x)


def _horizon_or_period(traj, period, v_min) -> float:
    if period is not None:
        return positive(period, "period")
    info = detect_period(traj, v_min=v_min)
    if info.period is None:
        raise RangeError(f"period: the reference has no period to integrate over "
                         f"({info.reason}); pass period= explicitly")
    return info.period


def control_horizon(period: float, dt: float) -> tuple[int, int, bool]:
    """The shortest multiple of ``period`` that is an integer number of control steps.

    Parameters
    ----------
    period : float
        Reference period T_p (s), > 0.
    dt : float
        Control period (s), > 0.

    Returns
    -------
    tuple (int, int, bool)
        (m, P, exact): m periods = P control steps; exact is False when no multiple up to
        :data:`MAX_PERIOD_MULTIPLE` is integral within 1e-6 steps, and P = round(T_p/dt).
    """
    period, dt = positive(period, "period"), positive(dt, "dt")
    for m in range(1, MAX_PERIOD_MULTIPLE + 1):
        x = m * period / dt
        if abs(x - round(x)) <= 1e-6 * max(1.0, x) and round(x) >= 1:
            return m, round(x), True
    return 1, max(1, round(period / dt)), False
