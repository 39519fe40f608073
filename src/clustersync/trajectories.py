"""Desired cluster trajectories, robot-level references and feasibility (spec §2.7, §3.5).

A desired trajectory gives every *position* cluster variable as a :class:`Signal`,

    s(t) = offset + rate·t + Σ_k amp_k·sin(ω_k t + phase_k),

which has exact first and second derivatives, is C^∞, and is closed under ``+`` and scalar
``*``. Circles, rotating formations, Gerono lemniscates (x = A sin ωt, y = B sin 2ωt),
time-varying shapes and straight lines are all of this form.

Position cluster variables (shape ``(..., m)``):

* n = 3: ``(x_c, y_c, θ_c, p, q, β_c)`` (m = 6)
* n = 2: ``(x_c, y_c, θ_c, d)`` (m = 4), d = half the robot distance

θ_c is the spec's cluster angle (§2.3), measured **clockwise from +y** (robot 1 due north of
the centroid at θ_c = 0), so a formation turning counter-clockwise has θ̇_c < 0. β_c is the
signed shape angle at robot 1 (positive: counter-clockwise order 1→2→3). Both are returned
continuous (not wrapped) by :meth:`ClusterTrajectory.evaluate`.

Robot references follow §2.7: positions, velocities and accelerations come exactly from the
IK on jets (:func:`clustersync.kinematics.robot_positions_jet`); the desired heading is the
path tangent q_id = atan2(ẏ_id, ẋ_id), counter-clockwise from +x, and
ω_id = (ẋ ÿ − ẏ ẍ)/(ẋ² + ẏ²).

Everything numerical runs in one numba kernel (:func:`eval_trajectory_kernel`) or in
vectorised NumPy; SI units and radians throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from numbers import Real

import numpy as np

from ._jit import kernel
from ._validate import as_float_array, finite, positive, require_finite
from .conditioning import OperationalLimits, check_operational_limits
from .errors import RangeError, ShapeError
from .gains import Gains
from .kinematics import POSITION_INDEX, robot_positions_jet, shape_names
from .robots import BURGER, RobotParams

__all__ = [
    "ClusterTrajectory",
    "FeasibilityReport",
    "RobotReferences",
    "Signal",
    "blend",
    "check_feasibility",
    "circle",
    "circle_pair",
    "constant",
    "cosine",
    "eval_trajectory_kernel",
    "lemniscate",
    "paper_trajectory",
    "ramp",
    "robot_references",
    "rotating_formation",
    "sinusoid",
    "straight_line",
    "time_varying_shape",
]

TWO_PI = 2.0 * math.pi

# ---------------------------------------------------------------------------------------
# compiled evaluation (the only implementation)


@kernel(inline="always")
def eval_trajectory_kernel(coeffs, t, c0, c1, c2):
    """Evaluate m signals and their first two derivatives at one time (numba kernel).

    Parameters
    ----------
    coeffs : ndarray, shape (m, 2 + 3K)
        Rows ``[offset, rate, A1, w1, B1, A2, w2, B2, ...]`` as returned by
        :meth:`ClusterTrajectory.coefficients`: each sinusoid a·sin(w t + φ) as
        A·sin(w t) + B·cos(w t) (zero padding contributes nothing). A triple with w < 0 is a
        quintic blend (amplitude, −1/duration, start) (:class:`Signal`).
    t : float
        Time (s).
    c0, c1, c2 : ndarray, shape (m,)
        Receive the values, first and second derivatives.
    """
    n_terms = (coeffs.shape[1] - 2) // 3
    # sin and cos of w·t of the last frequency: signals that share one (S1's x_c and y_c)
    # share the call
    last_w = math.nan
    s = c = 0.0
    for i in range(coeffs.shape[0]):
        rate = coeffs[i, 1]
        v = coeffs[i, 0] + rate * t
        d1 = rate
        d2 = 0.0
        for k in range(n_terms):
            a = coeffs[i, 2 + 3 * k]
            w = coeffs[i, 3 + 3 * k]
            bc = coeffs[i, 4 + 3 * k]
            if w < 0.0:  # a quintic blend (a, −1/duration, start = bc), see Signal.blends
                u = (t - bc) * -w
                if u >= 1.0:
                    v += a
                elif u > 0.0:
                    v += a * u * u * u * (10.0 + u * (6.0 * u - 15.0))
                    d1 -= a * w * 30.0 * u * u * (1.0 - u) * (1.0 - u)
                    d2 += a * w * w * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
                continue
            if a == 0.0 and bc == 0.0:  # padding or a still signal: skip its sin and cos
                continue
            if w != last_w:
                s, c = math.sin(w * t), math.cos(w * t)
                last_w = w
            y = a * s + bc * c
            v += y
            d1 += w * (a * c - bc * s)
            d2 -= w * w * y
        c0[i] = v
        c1[i] = d1
        c2[i] = d2


@kernel
def _eval_batch(coeffs, t, c0, c1, c2):
    for b in range(t.shape[0]):
        eval_trajectory_kernel(coeffs, t[b], c0[b], c1[b], c2[b])


def _times(t) -> np.ndarray:
    """Validated float64 times keeping the shape of ``t`` (0-d stays 0-d)."""
    tt = as_float_array(t, "t")
    require_finite(tt, "t")
    return tt


def _evaluate_rows(coeffs: np.ndarray, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate coefficient rows (m, 2 + 3K) at times of any shape → three (t.shape + (m,))."""
    tt = _times(t)
    flat = tt.reshape(-1)
    m = coeffs.shape[0]
    out = tuple(np.empty((flat.size, m)) for _ in range(3))
    _eval_batch(coeffs, flat, *out)
    return tuple(o.reshape((*tt.shape, m)) for o in out)


# ---------------------------------------------------------------------------------------
# scalar signals


def _omega(period: float, name: str) -> float:
    return TWO_PI / positive(period, name)


@dataclass(frozen=True)
class Signal:
    """Scalar signal s(t) = offset + rate·t + Σ_k amp_k·sin(ω_k t + phase_k) + Σ_j A_j·h(u_j).

    The last sum holds quintic *blends*: h(u) = 10u³ − 15u⁴ + 6u⁵ with
    u_j = clip((t − start_j)/duration_j, 0, 1), a C² step of height A_j (zero first and
    second derivatives at both ends), which is how a formation morphs between shapes.

    Closed under ``+`` (with a Signal or a number), unary ``-``, ``-`` and multiplication by
    a number. Build one with :func:`constant`, :func:`ramp`, :func:`sinusoid`,
    :func:`cosine` or :func:`blend` and combine them.

    Parameters
    ----------
    offset : float
        Value at t = 0 of the polynomial part (unit of the variable, e.g. m or rad).
    rate : float
        Constant slope (unit per second).
    terms : tuple of (amplitude, omega, phase)
        Sinusoidal terms: amplitude (unit), angular frequency ω (rad/s), phase (rad). A term
        with ω < 0 is stored as the equal term (−amplitude, −ω, −phase).
    blends : tuple of (amplitude, start, duration)
        Quintic blends: height A (unit), start time (s) and duration (s, > 0).

    Raises
    ------
    RangeError
        Any number is not finite, or a blend duration is not > 0.
    ShapeError
        A term or blend is not a triple.
    """

    offset: float = 0.0
    rate: float = 0.0
    terms: tuple[tuple[float, float, float], ...] = ()
    blends: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", finite(self.offset, "Signal.offset"))
        object.__setattr__(self, "rate", finite(self.rate, "Signal.rate"))
        terms = []
        for k, term in enumerate(self.terms):
            if len(term) != 3:
                raise ShapeError(f"Signal.terms[{k}]: expected (amplitude, omega, phase), "
                                 f"got {term!r}")
            a, w, ph = (finite(x, f"Signal.terms[{k}].{part}")
                        for x, part in zip(term, ("amplitude", "omega", "phase"), strict=True))
            # ω < 0 marks a blend in the compiled rows: store the same sinusoid with ω > 0
            terms.append((-a, -w, -ph) if w < 0 else (a, w, ph))
        object.__setattr__(self, "terms", tuple(terms))
        blends = []
        for k, item in enumerate(self.blends):
            if len(item) != 3:
                raise ShapeError(f"Signal.blends[{k}]: expected (amplitude, start, duration), "
                                 f"got {item!r}")
            a = finite(item[0], f"Signal.blends[{k}].amplitude")
            t0 = finite(item[1], f"Signal.blends[{k}].start")
            blends.append((a, t0, positive(item[2], f"Signal.blends[{k}].duration")))
        object.__setattr__(self, "blends", tuple(blends))

    def __add__(self, other: Signal | float) -> Signal:
        if isinstance(other, Signal):
            return Signal(self.offset + other.offset, self.rate + other.rate,
                          self.terms + other.terms, self.blends + other.blends)
        if isinstance(other, Real):
            return Signal(self.offset + float(other), self.rate, self.terms, self.blends)
        return NotImplemented

    __radd__ = __add__

    def __mul__(self, k: float) -> Signal:
        if not isinstance(k, Real):
            return NotImplemented
        k = finite(k, "scale factor")
        return Signal(k * self.offset, k * self.rate,
                      tuple((k * a, w, ph) for a, w, ph in self.terms),
                      tuple((k * a, t0, T) for a, t0, T in self.blends))

    __rmul__ = __mul__

    def __neg__(self) -> Signal:
        return -1.0 * self

    def __sub__(self, other: Signal | float) -> Signal:
        return self + (-other)

    def __rsub__(self, other: float) -> Signal:
        return (-self) + other

    @property
    def n_terms(self) -> int:
        """Number of coefficient triples: sinusoids plus blends."""
        return len(self.terms) + len(self.blends)

    def coefficients(self, n_terms: int | None = None) -> np.ndarray:
        """Coefficient row ``[offset, rate, A1, w1, B1, ...]``, shape (2 + 3·n_terms,).

        Sinusoids first, each a·sin(ω t + φ) as (A, ω, B) = (a cos φ, ω, a sin φ), the form
        :func:`eval_trajectory_kernel` evaluates as A·sin(ω t) + B·cos(ω t); then each blend
        as (A, −1/duration, start). ``n_terms`` (default: :attr:`n_terms`) pads with zero
        terms; it may not be smaller than :attr:`n_terms`.
        """
        k = self.n_terms if n_terms is None else int(n_terms)
        if k < self.n_terms:
            raise RangeError(f"n_terms: expected at least {self.n_terms}, got {k}")
        row = np.zeros(2 + 3 * k)
        row[:2] = self.offset, self.rate
        for j, (a, w, ph) in enumerate(self.terms):
            row[2 + 3 * j: 5 + 3 * j] = a * math.cos(ph), w, a * math.sin(ph)
        j = 2 + 3 * len(self.terms)
        for a, t0, T in self.blends:
            row[j:j + 3] = a, -1.0 / T, t0
            j += 3
        return row

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second time derivative at times ``t``.

        Parameters
        ----------
        t : array_like, any shape
            Times (s), finite.

        Returns
        -------
        value, derivative, second_derivative : ndarray, shape of ``t``
        """
        c0, c1, c2 = _evaluate_rows(self.coefficients()[None, :], t)
        return c0[..., 0], c1[..., 0], c2[..., 0]

    def bounds(self) -> tuple[float, float]:
        """Bounds (lo, hi) valid for all t: offset ∓ Σ|amp| plus the blends' range, or ±inf
        if rate ≠ 0.

        Sinusoids are bounded conservatively (terms that partly cancel are not credited);
        the sum of the blends is evaluated exactly at its breakpoints and on a fine grid in
        between (it is monotone within each blend when the blends do not overlap).
        """
        if self.rate != 0.0:
            return -math.inf, math.inf
        spread = sum(abs(a) for a, _, _ in self.terms)
        lo = hi = 0.0
        if self.blends:
            only = Signal(blends=self.blends)
            t = np.unique(np.concatenate(
                [np.linspace(t0, t0 + T, 65) for _, t0, T in self.blends]))
            vals = only.evaluate(t)[0]
            lo, hi = min(0.0, float(vals.min())), max(0.0, float(vals.max()))
        return self.offset - spread + lo, self.offset + spread + hi


def constant(value: float) -> Signal:
    """Constant signal s(t) = value."""
    return Signal(offset=finite(value, "value"))


def ramp(rate: float, start: float = 0.0) -> Signal:
    """Linear signal s(t) = start + rate·t (``start`` is the value at t = 0)."""
    return Signal(offset=finite(start, "start"), rate=finite(rate, "rate"))


def sinusoid(amplitude: float, period: float, phase: float = 0.0) -> Signal:
    """s(t) = amplitude·sin(2πt/period + phase); period in s (> 0), phase in rad."""
    return Signal(terms=((finite(amplitude, "amplitude"), _omega(period, "period"),
                          finite(phase, "phase")),))


def cosine(amplitude: float, period: float, phase: float = 0.0) -> Signal:
    """s(t) = amplitude·cos(2πt/period + phase); period in s (> 0), phase in rad."""
    return sinusoid(amplitude, period, finite(phase, "phase") + 0.5 * math.pi)


def blend(amplitude: float, start: float, duration: float) -> Signal:
    """C² quintic step s(t) = amplitude·h(clip((t − start)/duration, 0, 1)).

    h(u) = 10u³ − 15u⁴ + 6u⁵ rises from 0 to 1 with zero first and second derivatives at
    both ends.

    Parameters
    ----------
    amplitude : float
        Height of the step (the variable's unit).
    start : float
        Time the step begins (s).
    duration : float
        Time it takes (s), > 0.

    Returns
    -------
    Signal
    """
    return Signal(blends=((finite(amplitude, "amplitude"), finite(start, "start"),
                           positive(duration, "duration")),))


SignalLike = Signal | float


def _as_signal(value: SignalLike, name: str) -> Signal:
    if isinstance(value, Signal):
        return value
    if isinstance(value, Real):
        return Signal(offset=finite(value, name))
    raise RangeError(f"{name}: expected a Signal or a finite number, got {value!r}")


# ---------------------------------------------------------------------------------------
# cluster trajectories


@dataclass(frozen=True)
class ClusterTrajectory:
    """Desired position-cluster trajectory c_d(t) of n robots.

    Build with :meth:`triangle` (n = 3, the paper's), :meth:`pair` (n = 2) or :meth:`frame`
    (any n ≥ 2, formations spec §1.1), or directly: give ``p, q, beta_c`` for the triangle,
    ``d`` alone for the pair, or ``shape`` for the frame definition. Every field is a
    :class:`Signal`; numbers are turned into constants.

    Parameters
    ----------
    x_c, y_c : Signal
        Centroid (m).
    theta_c : Signal
        Cluster angle (rad), **clockwise from +y** (spec §2.3): θ_c = 0 puts robot 1 due
        north of the centroid; a counter-clockwise spin has θ̇_c < 0.
    p, q : Signal, triangle
        Distances |P1 − P2| and |P3 − P1| (m); must stay > 0 for all t.
    beta_c : Signal, triangle
        Signed shape angle at robot 1 (rad); must stay inside (0, π) (counter-clockwise
        order 1→2→3) or inside (−π, 0) (clockwise) for all t.
    d : Signal, pair
        Half the distance between the two robots (m); must stay > 0 for all t.
    shape : tuple of Signal, frame
        The 2n − 3 frame shape variables (d_1, a_2, b_2, …, a_{n−1}, b_{n−1}) (m): robot 1's
        distance to the centroid (> 0 for all t) and the local coordinates of robots 2 … n−1.

    Raises
    ------
    ShapeError
        Not exactly one of the triangle set (p, q, beta_c), d and shape given, or a shape
        whose length is not 2n − 3 for some 2 ≤ n ≤ 50.
    RangeError
        A distance can reach 0, β_c can reach 0 or ±π, or a number is not finite. The
        check uses :meth:`Signal.bounds` (any nonzero rate fails).
    """

    x_c: Signal
    y_c: Signal
    theta_c: Signal
    p: Signal | None = None
    q: Signal | None = None
    beta_c: Signal | None = None
    d: Signal | None = None
    shape: tuple[Signal, ...] | None = None

    def __post_init__(self) -> None:
        tri = [self.p is not None, self.q is not None, self.beta_c is not None]
        given = (all(tri), self.d is not None, self.shape is not None)
        if sum(given) != 1 or (any(tri) and not all(tri)):
            raise ShapeError("ClusterTrajectory: give p, q and beta_c (triangle, n = 3), d "
                             "alone (pair, n = 2) or shape (frame, any n); got "
                             f"p={self.p!r}, q={self.q!r}, beta_c={self.beta_c!r}, "
                             f"d={self.d!r}, shape={self.shape!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and f.name != "shape":
                object.__setattr__(self, f.name, _as_signal(value, f.name))
        if self.shape is not None:
            sh = tuple(self.shape) if not isinstance(self.shape, Signal) else (self.shape,)
            if len(sh) % 2 == 0 or not 1 <= len(sh) <= 2 * 50 - 3:
                raise ShapeError(f"shape: expected 2n − 3 frame shape signals (d_1, a_2, b_2, "
                                 f"…) for 2 ≤ n ≤ 50, got {len(sh)}")
            names = shape_names((len(sh) + 3) // 2, "frame")
            object.__setattr__(self, "shape", tuple(_as_signal(v, f"shape.{nm}")
                                                    for v, nm in zip(sh, names, strict=True)))
        for name, sig in (("p", self.p), ("q", self.q), ("d", self.d),
                          ("d_1", self.shape[0] if self.shape else None)):
            if sig is None:
                continue
            lo = sig.bounds()[0]
            if not lo > 0:
                raise RangeError(f"{name}: desired distance must stay > 0 m for all t; its "
                                 f"minimum is {lo:.6g} m (offset {sig.offset:g} m, rate "
                                 f"{sig.rate:g} m/s, amplitudes "
                                 f"{[a for a, _, _ in sig.terms]})")
        if self.beta_c is not None:
            lo, hi = self.beta_c.bounds()
            if not (0 < lo and hi < math.pi) and not (-math.pi < lo and hi < 0):
                raise RangeError(f"beta_c: desired shape angle must stay inside (0, pi) or "
                                 f"inside (-pi, 0) rad for all t; it spans [{lo:.6g}, "
                                 f"{hi:.6g}] rad")

    @classmethod
    def triangle(cls, x_c: SignalLike, y_c: SignalLike, theta_c: SignalLike, p: SignalLike,
                 q: SignalLike, beta_c: SignalLike) -> ClusterTrajectory:
        """Trajectory of a 3-robot formation (m = 6); arguments as the class fields."""
        return cls(x_c, y_c, theta_c, p=p, q=q, beta_c=beta_c)

    @classmethod
    def pair(cls, x_c: SignalLike, y_c: SignalLike, theta_c: SignalLike,
             d: SignalLike) -> ClusterTrajectory:
        """Trajectory of a 2-robot formation (m = 4); d is half the robot distance (m)."""
        return cls(x_c, y_c, theta_c, d=d)

    @classmethod
    def frame(cls, x_c: SignalLike, y_c: SignalLike, theta_c: SignalLike,
              shape: tuple[SignalLike, ...]) -> ClusterTrajectory:
        """Trajectory of n robots in the ``frame`` definition (m = 2n).

        Parameters
        ----------
        x_c, y_c : Signal or float
            Centroid (m).
        theta_c : Signal or float
            Cluster angle (rad, clockwise from +y).
        shape : sequence of Signal or float
            The 2n − 3 signals (d_1, a_2, b_2, …, a_{n−1}, b_{n−1}) (m).

        Returns
        -------
        ClusterTrajectory
        """
        return cls(x_c, y_c, theta_c, shape=tuple(shape))

    @property
    def definition(self) -> str:
        """Cluster definition: ``"triangle"``, ``"pair"`` or ``"frame"``."""
        return "frame" if self.shape is not None else "pair" if self.d is not None else \
            "triangle"

    @property
    def n_robots(self) -> int:
        """Number of robots n."""
        if self.shape is not None:
            return (len(self.shape) + 3) // 2
        return 2 if self.d is not None else 3

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the position cluster variables, in order."""
        return ("x_c", "y_c", "theta_c", *shape_names(self.n_robots, self.definition))

    @property
    def signals(self) -> tuple[Signal, ...]:
        """The m = 2n signals in position-variable order."""
        if self.shape is not None:
            return (self.x_c, self.y_c, self.theta_c, *self.shape)
        return tuple(getattr(self, name) for name in self.names)

    def coefficients(self) -> np.ndarray:
        """Coefficients for compiled evaluation by :func:`eval_trajectory_kernel`.

        Returns
        -------
        ndarray, float64, shape (m, 2 + 3K)
            One row ``[offset, rate, A1, w1, B1, A2, w2, B2, ...]`` per position cluster
            variable (:meth:`Signal.coefficients`), K the largest number of sinusoidal terms,
            zero-padded.
        """
        sigs = self.signals
        k = max(s.n_terms for s in sigs)
        return np.stack([s.coefficients(k) for s in sigs])

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired position cluster variables and their first two time derivatives.

        Parameters
        ----------
        t : array_like, any shape
            Times (s), finite.

        Returns
        -------
        c, c_dot, c_ddot : ndarray, shape ``t.shape + (m,)``
            (x_c, y_c, θ_c, p, q, β_c) (m = 6) or (x_c, y_c, θ_c, d) (m = 4) in m and rad,
            then per s and per s². θ_c (clockwise from +y) and β_c are not wrapped.
        """
        return _evaluate_rows(self.coefficients(), t)


# ---------------------------------------------------------------------------------------
# builders (spec §3.5)


def _point(value, name: str) -> tuple[float, float]:
    arr = as_float_array(value, name)
    if arr.shape != (2,):
        raise ShapeError(f"{name}: expected a point (x, y) of shape (2,), got shape {arr.shape}")
    require_finite(arr, name)
    return float(arr[0]), float(arr[1])


def _circle_xy(radius: float, period: float, center, phase: float) -> tuple[Signal, Signal]:
    r = positive(radius, "radius")
    cx, cy = _point(center, "center")
    return cx + cosine(r, period, phase), cy + sinusoid(r, period, phase)


def circle(radius: float = 0.8, period: float = 60.0, center=(0.0, 0.0),
           theta_c: SignalLike = 0.0, p: SignalLike = 0.5, q: SignalLike = 0.5,
           beta_c: SignalLike = math.pi / 3, phase: float = 0.0) -> ClusterTrajectory:
    """Centroid on a counter-clockwise circle (S1): x_c = cx + r cos(2πt/T + phase), y_c alike.

    Parameters
    ----------
    radius : float
        Circle radius r (m), > 0.
    period : float
        Lap time T (s), > 0.
    center : (float, float)
        Circle centre (m).
    theta_c : Signal or float
        Cluster angle (rad, clockwise from +y, spec §2.3).
    p, q : Signal or float
        Shape distances (m).
    beta_c : Signal or float
        Shape angle (rad).
    phase : float
        Angular position of the centroid at t = 0 (rad, counter-clockwise from +x).

    Returns
    -------
    ClusterTrajectory
        n = 3.
    """
    x, y = _circle_xy(radius, period, center, phase)
    return ClusterTrajectory.triangle(x, y, theta_c, p, q, beta_c)


def circle_pair(radius: float = 0.8, period: float = 60.0, center=(0.0, 0.0),
                theta_c: SignalLike = 0.0, d: SignalLike = 0.25,
                phase: float = 0.0) -> ClusterTrajectory:
    """Two-robot (n = 2) variant of :func:`circle`.

    Parameters
    ----------
    radius, period, center, theta_c, phase
        As in :func:`circle`.
    d : Signal or float
        Half the robot distance (m), > 0.

    Returns
    -------
    ClusterTrajectory
        n = 2.
    """
    x, y = _circle_xy(radius, period, center, phase)
    return ClusterTrajectory.pair(x, y, theta_c, d)


def rotating_formation(radius: float = 0.8, period: float = 60.0, period_rot: float = 60.0,
                       theta0: float = 0.0, center=(0.0, 0.0), p: SignalLike = 0.5,
                       q: SignalLike = 0.5, beta_c: SignalLike = math.pi / 3,
                       phase: float = 0.0) -> ClusterTrajectory:
    """Circle whose formation spins counter-clockwise (S2): θ_c = θ0 − 2πt/period_rot.

    θ_c is clockwise from +y (spec §2.3), hence the minus sign.

    Parameters
    ----------
    radius, period, center, phase
        Centroid circle, as in :func:`circle` (m, s, m, rad).
    period_rot : float
        Time of one formation turn (s), > 0.
    theta0 : float
        θ_c at t = 0 (rad).
    p, q, beta_c
        Shape, as in :func:`circle`.

    Returns
    -------
    ClusterTrajectory
        n = 3.
    """
    w = _omega(period_rot, "period_rot")
    return circle(radius, period, center, ramp(-w, finite(theta0, "theta0")), p, q, beta_c,
                  phase)


def lemniscate(ax: float = 1.0, ay: float = 0.6, period: float = 80.0, center=(0.0, 0.0),
               theta_c: SignalLike = 0.0, p: SignalLike = 0.5, q: SignalLike = 0.6,
               beta_c: SignalLike = math.pi / 3) -> ClusterTrajectory:
    """Gerono lemniscate (S3): x_c = cx + ax sin(2πt/T), y_c = cy + ay sin(4πt/T).

    Parameters
    ----------
    ax, ay : float
        Half-widths of the figure eight along x and y (m).
    period : float
        Time T of one full figure eight (s), > 0.
    center : (float, float)
        Centre (m).
    theta_c, p, q, beta_c
        As in :func:`circle`; the default p ≠ q exercises the exact IK.

    Returns
    -------
    ClusterTrajectory
        n = 3.
    """
    cx, cy = _point(center, "center")
    return ClusterTrajectory.triangle(cx + sinusoid(ax, period),
                                      cy + sinusoid(ay, 0.5 * positive(period, "period")),
                                      theta_c, p, q, beta_c)


def time_varying_shape(radius: float = 0.8, period: float = 60.0, p_mean: float = 0.5,
                       p_amplitude: float = 0.1, p_period: float = 60.0, q: SignalLike = 0.5,
                       beta_c: SignalLike = math.pi / 3, center=(0.0, 0.0),
                       theta_c: SignalLike = 0.0) -> ClusterTrajectory:
    """Circle with a breathing side (S4): p(t) = p_mean + p_amplitude·sin(2πt/p_period).

    Parameters
    ----------
    radius, period, center, theta_c
        Centroid circle and cluster angle, as in :func:`circle`.
    p_mean, p_amplitude : float
        Mean and amplitude of p (m); p_mean − |p_amplitude| must stay > 0.
    p_period : float
        Period of the shape change (s), > 0.
    q, beta_c
        As in :func:`circle`.

    Returns
    -------
    ClusterTrajectory
        n = 3.
    """
    p = finite(p_mean, "p_mean") + sinusoid(p_amplitude, positive(p_period, "p_period"))
    return circle(radius, period, center, theta_c, p, q, beta_c)


def straight_line(speed: float = 0.05, heading: float = 0.0, start=(0.0, 0.0),
                  theta_c: SignalLike = math.pi / 2, p: SignalLike = 0.5, q: SignalLike = 0.5,
                  beta_c: SignalLike = math.pi / 3) -> ClusterTrajectory:
    """Centroid on a straight line (S5): (x_c, y_c) = start + speed·t·(cos h, sin h).

    Parameters
    ----------
    speed : float
        Centroid speed (m/s), > 0.
    heading : float
        Direction of travel h (rad), counter-clockwise from +x.
    start : (float, float)
        Centroid at t = 0 (m).
    theta_c, p, q, beta_c
        As in :func:`circle`; the default θ_c = π/2 (clockwise from +y) puts robot 1 ahead
        of the centroid when travelling along +x.

    Returns
    -------
    ClusterTrajectory
        n = 3.

    Notes
    -----
    ω_id ≡ 0: Lemma 1's persistent-turning assumption fails (spec §2.12 G7, §5 #13).
    """
    v = positive(speed, "speed")
    h = finite(heading, "heading")
    sx, sy = _point(start, "start")
    return ClusterTrajectory.triangle(ramp(v * math.cos(h), sx), ramp(v * math.sin(h), sy),
                                      theta_c, p, q, beta_c)


_PAPER = {
    "S1": circle,
    "S2": rotating_formation,
    "S3": lemniscate,
    "S4": time_varying_shape,
    "S5": straight_line,
    "S6": circle,  # S1; the perturbation at t = 60 s is applied by the simulator
}


def paper_trajectory(name: str) -> ClusterTrajectory:
    """Return the spec's §3.5 test scenario trajectory.

    Parameters
    ----------
    name : str
        ``"S1"`` … ``"S6"`` (case-insensitive). S6 is S1's trajectory; its perturbation is
        applied by the simulator.

    Returns
    -------
    ClusterTrajectory

    Raises
    ------
    RangeError
        Unknown name; the message lists the valid names.
    """
    key = str(name).upper()
    if key not in _PAPER:
        raise RangeError(f"name: expected one of {sorted(_PAPER)}, got {name!r}")
    return _PAPER[key]()


# ---------------------------------------------------------------------------------------
# robot-level references (spec §2.7)


@dataclass(frozen=True)
class RobotReferences:
    """Robot-level desired trajectory sampled at times ``t`` (spec §2.7).

    Attributes
    ----------
    t : ndarray, shape T
        Times (s), T = the shape of the requested times.
    cluster : ndarray, shape T + (m,)
        Desired position cluster variables they come from (θ_c clockwise from +y, unwrapped).
    positions, velocities, accelerations : ndarray, shape T + (n, 2)
        x_id, y_id (m), their rates (m/s) and accelerations (m/s²).
    speed : ndarray, shape T + (n,)
        ‖ṙ_id‖ (m/s).
    heading : ndarray, shape T + (n,)
        Tangent heading q_id = atan2(ẏ_id, ẋ_id) (rad, counter-clockwise from +x, in
        (−π, π]); 0 where not ``defined``.
    omega : ndarray, shape T + (n,)
        ω_id = (ẋ ÿ − ẏ ẍ)/(ẋ² + ẏ²) (rad/s); 0 where not ``defined``.
    defined : ndarray of bool, shape T + (n,)
        speed ≥ v_min. Elsewhere the tangent is undefined; a controller should hold its
        previous heading and use ω_id = 0 (spec §2.13 step 3).
    """

    t: np.ndarray
    cluster: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    omega: np.ndarray
    defined: np.ndarray


def robot_references(traj: ClusterTrajectory, t, v_min: float = 1e-3) -> RobotReferences:
    """Desired robot positions, velocities, accelerations, headings and turn rates.

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired cluster trajectory (any n).
    t : array_like, any shape T
        Times (s).
    v_min : float
        Speed (m/s, > 0) below which the tangent heading counts as undefined.

    Returns
    -------
    RobotReferences
        Arrays of shape T + (n, 2) and T + (n,); see :class:`RobotReferences`.
    """
    v_min = positive(v_min, "v_min")
    tt = _times(t)
    c, c1, c2 = traj.evaluate(tt)
    pos, vel, acc = robot_positions_jet(c, c1, c2, definition=traj.definition)
    vx, vy = vel[..., 0], vel[..., 1]
    speed = np.hypot(vx, vy)
    defined = speed >= v_min
    heading = np.where(defined, np.arctan2(vy, vx), 0.0)
    omega = np.divide(vx * acc[..., 1] - vy * acc[..., 0], speed**2,
                      out=np.zeros_like(speed), where=defined)
    return RobotReferences(tt, c, pos, vel, acc, speed, heading, omega, defined)


# ---------------------------------------------------------------------------------------
# feasibility (spec §2.6, §2.7, §2.12 G6)


@dataclass(frozen=True)
class FeasibilityReport:
    """Whether a desired trajectory suits a robot model and a gain set.

    Attributes
    ----------
    duration, dt : float
        Sampled interval [0, duration] and step (s).
    peak_speed, min_speed : float
        max and min over robots and samples of ‖ṙ_id‖ (m/s).
    peak_omega : float
        sup |ω_id| over robots and samples (rad/s).
    speed_limit, omega_limit : float
        speed_fraction·v_max (m/s) and 0.5·ω_max (rad/s) of the robot (spec §2.7 [D]).
    v_min : float
        Required minimum speed (m/s) for the tangent heading (assumption A1), as checked.
    omega_bar : float or None
        ω̄ = Lkβ/(2n) of the gains (rad/s), if gains were given.
    g6_ok : bool or None
        peak_omega ≤ omega_bar (condition G6), if gains were given.
    formation_violations : list of str
        Operational-limit violations of the desired formation (spec §2.6).
    ok : bool
        Every check passes.
    reasons : list of str
        One message per failed check, naming the numbers and the limit.
    speed_fraction : float
        The fraction of v_max that ``speed_limit`` is (0.8 by default, spec §2.7; a
        scenario passes its ``controller.ref_speed_fraction``).
    """

    duration: float
    dt: float
    peak_speed: float
    min_speed: float
    peak_omega: float
    speed_limit: float
    omega_limit: float
    v_min: float
    omega_bar: float | None
    g6_ok: bool | None
    formation_violations: list[str] = field(default_factory=list)
    ok: bool = True
    reasons: list[str] = field(default_factory=list)
    speed_fraction: float = 0.8

    def summary(self) -> str:
        """Multi-line human-readable summary, with the limits that were checked (a str)."""
        lines = [
            f"trajectory sampled on [0, {self.duration:g}] s every {self.dt:g} s: "
            f"{'FEASIBLE' if self.ok else 'NOT FEASIBLE'}",
            f"  speed  {self.min_speed:.4f} .. {self.peak_speed:.4f} m/s "
            f"(limits v_min = {self.v_min:g}, {self.speed_fraction:g} v_max = "
            f"{self.speed_limit:.4f})",
            f"  |omega| <= {self.peak_omega:.4f} rad/s (0.5 omega_max = {self.omega_limit:.4f}"
            + ("" if self.omega_bar is None else f", omega_bar = {self.omega_bar:.4f}") + ")",
        ]
        if self.peak_omega == 0.0:
            lines.append("  note: omega_id = 0 throughout; Lemma 1 needs persistent turning")
        lines += [f"  - {r}" for r in self.reasons]
        return "\n".join(lines)


def check_feasibility(traj: ClusterTrajectory, duration: float,
                      robot: RobotParams = BURGER, gains: Gains | None = None, L: float = 2.0,
                      dt: float = 0.05, v_min: float = 0.01,
                      limits: OperationalLimits | None = None,
                      speed_fraction: float = 0.8) -> FeasibilityReport:
    """Check a desired trajectory against hardware, gain and formation limits.

    Checks on t = 0, dt, …, duration (spec §2.7 [D], A1, §2.12 G6, §2.6):
    peak ‖ṙ_id‖ ≤ speed_fraction·v_max, min ‖ṙ_id‖ ≥ v_min, sup|ω_id| ≤ 0.5·ω_max, sup|ω_id| ≤
    ω̄ = Lkβ/(2n) when ``gains`` is given, and the operational formation limits.

    Parameters
    ----------
    traj : ClusterTrajectory
        Desired trajectory.
    duration : float
        Length of the checked interval (s), > 0.
    robot : RobotParams
        Robot model supplying v_max (m/s) and omega_max (rad/s).
    gains : Gains, optional
        Gains for condition G6; skipped if None.
    L : float
        The paper's factor in ω̄, 1 < L ≤ 3.
    dt : float
        Sampling step (s), > 0; the last step is shortened to end at ``duration``.
    v_min : float
        Minimum desired speed (m/s), > 0.
    limits : OperationalLimits, optional
        Formation limits; defaults to :class:`~clustersync.conditioning.OperationalLimits()`.
    speed_fraction : float
        Allowed peak desired speed as a fraction of v_max, in (0, 1]; 0.8 is the spec's
        margin (§2.7), a scenario's reference clamp is ``controller.ref_speed_fraction``.

    Returns
    -------
    FeasibilityReport
        It carries (and its summary prints) the v_min and speed_fraction checked.
    """
    duration = positive(duration, "duration")
    dt = positive(dt, "dt")
    speed_fraction = positive(speed_fraction, "speed_fraction")
    if speed_fraction > 1.0:
        raise RangeError(f"speed_fraction: expected a value in (0, 1], got {speed_fraction!r}")
    t = np.linspace(0.0, duration, math.ceil(duration / dt) + 1)
    ref = robot_references(traj, t, v_min)
    n = traj.n_robots
    full = np.zeros((t.size, 3 * n))
    full[:, list(POSITION_INDEX[n])] = ref.cluster
    formation = check_operational_limits(full, limits, "desired formation",
                                         definition=traj.definition)

    i_v = np.unravel_index(np.argmax(ref.speed), ref.speed.shape)
    i_lo = np.unravel_index(np.argmin(ref.speed), ref.speed.shape)
    i_w = np.unravel_index(np.argmax(np.abs(ref.omega)), ref.omega.shape)
    peak_v, min_v = float(ref.speed[i_v]), float(ref.speed[i_lo])
    peak_w = float(abs(ref.omega[i_w]))
    v_lim, w_lim = speed_fraction * robot.v_max, 0.5 * robot.omega_max

    def at(i) -> str:
        return f"robot {i[1] + 1} at t = {t[i[0]]:.4g} s"

    reasons = []
    if peak_v > v_lim:
        reasons.append(f"peak desired speed {peak_v:.4g} m/s ({at(i_v)}) exceeds "
                       f"{speed_fraction:g}·v_max = {v_lim:.4g} m/s of {robot.name}")
    if min_v < v_min:
        reasons.append(f"desired speed drops to {min_v:.4g} m/s ({at(i_lo)}), below "
                       f"v_min = {v_min:.4g} m/s: the tangent heading is undefined (A1)")
    if peak_w > w_lim:
        reasons.append(f"peak |omega_id| {peak_w:.4g} rad/s ({at(i_w)}) exceeds "
                       f"0.5·omega_max = {w_lim:.4g} rad/s of {robot.name}")
    omega_bar = g6_ok = None
    if gains is not None:
        omega_bar = gains.omega_bar(n, L)
        g6_ok = peak_w <= omega_bar
        if not g6_ok:
            reasons.append(f"G6 fails: peak |omega_id| {peak_w:.4g} rad/s ({at(i_w)}) exceeds "
                           f"omega_bar = L·k·beta_g/(2n) = {omega_bar:.4g} rad/s "
                           f"(L = {L:g}, k = {gains.k:g}, beta_g = {gains.beta_g:g}, n = {n})")
    reasons += formation
    return FeasibilityReport(duration, dt, peak_v, min_v, peak_w, v_lim, w_lim, v_min,
                             omega_bar, g6_ok, formation, not reasons, reasons, speed_fraction)
