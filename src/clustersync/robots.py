"""Differential-drive robot models: unicycle kinematics, wheel mapping, limits, saturation.

Unicycle (spec §2.2): ẋ = v cos q, ẏ = v sin q, q̇ = ω, with q the heading counter-clockwise
from +x (REP-103). Wheel level: v = r_w(ω_R + ω_L)/2, ω = r_w(ω_R − ω_L)/b.

Integration is exact under zero-order hold (constant v, ω over the step): the robot moves
along a circular arc, Δx = v·T·sinc(ωT/2)·cos(q + ωT/2), and likewise for y. There is no
Euler error to tune away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import kernel
from ._validate import as_float_array, as_poses, positive, require_finite
from .angles import wrap
from .errors import RangeError

#: Saturation modes understood by the kernels.
SAT_NONE, SAT_CLIP, SAT_CURVATURE = 0, 1, 2
SATURATION_MODES = {"none": SAT_NONE, "clip": SAT_CLIP, "curvature": SAT_CURVATURE}


@dataclass(frozen=True)
class RobotParams:
    """Physical constants and limits of one differential-drive robot model (SI units).

    Parameters
    ----------
    name : str
        Model name.
    v_max : float
        Maximum translational speed |v| (m/s).
    omega_max : float
        Maximum turn rate |ω| (rad/s).
    wheel_radius : float
        Wheel radius r_w (m).
    wheel_separation : float
        Distance b between the wheels' contact points (m).
    robot_radius : float
        Radius of the circle enclosing the robot (m), for collision margins.
    mass : float
        Mass including computer, battery and sensors (kg).
    size : tuple of float
        Length, width, height (m).

    Notes
    -----
    The wheel speed limit is ``v_max / wheel_radius`` (rad/s): a wheel may not run faster
    than the robot's top linear speed.
    """

    name: str
    v_max: float
    omega_max: float
    wheel_radius: float
    wheel_separation: float
    robot_radius: float
    mass: float
    size: tuple[float, float, float]

    def __post_init__(self) -> None:
        for f in ("v_max", "omega_max", "wheel_radius", "wheel_separation", "robot_radius",
                  "mass"):
            positive(getattr(self, f), f"{self.name}.{f}")

    @property
    def wheel_speed_max(self) -> float:
        """Maximum wheel angular speed ``v_max / wheel_radius`` (rad/s)."""
        return self.v_max / self.wheel_radius


#: TurtleBot3 Burger (spec §3.2; ROBOTIS e-manual and OpenCR firmware).
BURGER = RobotParams("burger", v_max=0.22, omega_max=2.84, wheel_radius=0.033,
                     wheel_separation=0.160, robot_radius=0.105, mass=1.0,
                     size=(0.138, 0.178, 0.192))
#: TurtleBot3 Waffle Pi (spec §3.2).
WAFFLE_PI = RobotParams("waffle_pi", v_max=0.26, omega_max=1.82, wheel_radius=0.033,
                        wheel_separation=0.287, robot_radius=0.220, mass=1.8,
                        size=(0.281, 0.306, 0.141))
#: Named parameter sets.
ROBOT_MODELS: dict[str, RobotParams] = {BURGER.name: BURGER, WAFFLE_PI.name: WAFFLE_PI}


def robot_params(name: str) -> RobotParams:
    """Return a named robot parameter set.

    Parameters
    ----------
    name : str
        ``"burger"`` or ``"waffle_pi"``.

    Returns
    -------
    RobotParams

    Raises
    ------
    RangeError
        If the name is unknown; the message lists the known models.
    """
    try:
        return ROBOT_MODELS[name]
    except KeyError:
        raise RangeError(f"robot model: expected one of {sorted(ROBOT_MODELS)}, got {name!r}") \
            from None


# ---------------------------------------------------------------------------------------
# numba kernels (scalar; the batched wrappers below and the simulator call these)

#: |u| below it, sin(u)/u is its Taylor series to u⁸ (the next term, u¹⁰/11!, is < 2.3e-20
#: relative): no libm call. Half a step's turn is below it up to 6.25 rad/s at 50 Hz.
SINC_SERIES_LIMIT = 0.0625


@kernel(inline="always")
def _sinc_series(z: float) -> float:
    """sin(u)/u for z = u², |u| < SINC_SERIES_LIMIT: its Taylor series to u⁸."""
    return 1.0 - z * (1.0 / 6.0 - z * (1.0 / 120.0 - z * (1.0 / 5040.0 - z * (1.0 / 362880.0))))


@kernel(inline="always")
def _cos_series(z: float) -> float:
    """cos u for z = u², |u| < SINC_SERIES_LIMIT: its Taylor series to u⁸ (the next term,
    u¹⁰/10! < 2.6e-19, is a two-thousandth of an ulp of cos u; it cost a division on the
    plant's dependency chain)."""
    return 1.0 - z * (0.5 - z * (1.0 / 24.0 - z * (1.0 / 720.0 - z * (1.0 / 40320.0))))


@kernel(inline="always")
def _sinc(u: float) -> float:
    """sin(u)/u, within 2 ulp (a libm call only for |u| ≥ SINC_SERIES_LIMIT)."""
    if abs(u) < SINC_SERIES_LIMIT:
        return _sinc_series(u * u)
    return math.sin(u) / u


@kernel(inline="always")
def unicycle_arc(x: float, y: float, q: float, v: float, w: float, dt: float):
    """Exact ZOH step of one unicycle (kernel). Returns (x, y, q) with q wrapped."""
    half = 0.5 * w * dt
    s = v * dt * _sinc(half)
    mid = q + half
    return x + s * math.cos(mid), y + s * math.sin(mid), wrap(q + w * dt)


@kernel(inline="always")
def unicycle_arc_turned(x: float, y: float, q: float, sq: float, cq: float, v: float,
                        w: float, dt: float):
    """:func:`unicycle_arc` with sin q and cos q given (kernel).

    The mid-step heading's sin and cos follow by rotating (sq, cq) through the half turn,
    whose sin and cos are series below :data:`SINC_SERIES_LIMIT`: no libm call. Larger turns
    take :func:`unicycle_arc`. Agrees with it to rounding (a few ulp).

    Parameters
    ----------
    x, y, q : float
        Pose at the start of the step (m, m, rad).
    sq, cq : float
        sin q and cos q.
    v, w : float
        Body velocity held over the step (m/s, rad/s).
    dt : float
        Step (s).

    Returns
    -------
    tuple of float
        (x, y, q) at the end of the step, q wrapped to (−π, π].
    """
    half = 0.5 * w * dt
    if not abs(half) < SINC_SERIES_LIMIT:
        return unicycle_arc(x, y, q, v, w, dt)
    z = half * half
    sinc = _sinc_series(z)
    sh, ch = half * sinc, _cos_series(z)
    s = v * dt * sinc
    return (x + s * (cq * ch - sq * sh), y + s * (sq * ch + cq * sh), wrap(q + w * dt))


@kernel(inline="always")
def wheel_from_body(v: float, w: float, r_w: float, b: float):
    """(v, ω) → (ω_R, ω_L) in rad/s (kernel)."""
    inv = 1.0 / r_w  # one division (hoisted out of a caller's loop over robots)
    return (v + 0.5 * b * w) * inv, (v - 0.5 * b * w) * inv


@kernel(inline="always")
def saturate_kernel(v: float, w: float, v_max: float, w_max: float, wheel_max: float,
                    r_w: float, b: float, mode: int):
    """Saturate one command (kernel). Returns (v, ω, saturated: bool).

    mode SAT_CURVATURE scales v and ω by one factor so |v| ≤ v_max, |ω| ≤ w_max and both
    wheel speeds ≤ wheel_max (curvature ω/v kept); SAT_CLIP clips v and ω to their box and
    then each wheel to wheel_max; SAT_NONE passes through.
    """
    if mode == SAT_NONE:
        return v, w, False
    wr, wl = wheel_from_body(v, w, r_w, b)
    if mode == SAT_CURVATURE:
        if abs(v) <= v_max and abs(w) <= w_max and abs(wr) <= wheel_max \
                and abs(wl) <= wheel_max:
            # within every limit (the common step): s stays 1, and returning early keeps the
            # compiler from computing the four ratios below on every step
            return v, w, False
        s = 1.0
        if abs(v) * s > v_max:
            s = v_max / abs(v)
        if abs(w) * s > w_max:
            s = w_max / abs(w)
        if abs(wr) * s > wheel_max:
            s = wheel_max / abs(wr)
        if abs(wl) * s > wheel_max:
            s = wheel_max / abs(wl)
        return v * s, w * s, s < 1.0
    vc = min(max(v, -v_max), v_max)
    wc = min(max(w, -w_max), w_max)
    wr, wl = wheel_from_body(vc, wc, r_w, b)
    if abs(wr) <= wheel_max and abs(wl) <= wheel_max:
        # no wheel clipped: return the box-clipped command itself; the wheel round trip
        # would change it by an ulp and flag nearly every step as saturated
        return vc, wc, (vc != v) or (wc != w)
    wr = min(max(wr, -wheel_max), wheel_max)
    wl = min(max(wl, -wheel_max), wheel_max)
    return 0.5 * r_w * (wr + wl), r_w * (wr - wl) / b, True


@kernel
def _unicycle_batch(poses, v, w, dt, out):
    for i in range(poses.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = unicycle_arc(poses[i, 0], poses[i, 1], poses[i, 2],
                                                        v[i], w[i], dt)


@kernel
def _saturate_batch(v, w, v_max, w_max, wheel_max, r_w, b, mode, vo, wo, flag):
    for i in range(v.shape[0]):
        vo[i], wo[i], flag[i] = saturate_kernel(v[i], w[i], v_max, w_max, wheel_max, r_w, b,
                                                mode)


# ---------------------------------------------------------------------------------------
# public batched API: one command currency, (..., n, 2) = (v m/s, ω rad/s) per robot

def _commands(commands, shape: tuple[int, ...] | None = None, name: str = "commands"
              ) -> np.ndarray:
    """Validate commands (..., 2) of (v, ω), broadcast to ``shape + (2,)`` if given."""
    c = as_float_array(commands, name)
    if c.ndim < 1 or c.shape[-1] != 2:
        raise RangeError(f"{name}: expected shape (..., 2) of (v m/s, omega rad/s), got "
                         f"{c.shape}")
    require_finite(c, name)
    if shape is not None:
        try:
            c = np.broadcast_to(c, (*shape, 2))
        except ValueError:
            raise RangeError(f"{name}: shape {c.shape} does not broadcast to "
                             f"{(*shape, 2)}") from None
    return np.ascontiguousarray(c)


def unicycle_step(poses: np.ndarray, commands: np.ndarray, dt: float) -> np.ndarray:
    """Advance unicycles by ``dt`` with constant (v, ω), exactly (zero-order hold).

    Parameters
    ----------
    poses : ndarray, shape (..., n, 3)
        (x, y, q) per robot, any n: m, m, rad (q counter-clockwise from +x).
    commands : ndarray, shape broadcastable to (..., n, 2)
        (v m/s, ω rad/s) per robot.
    dt : float
        Step length (s), > 0.

    Returns
    -------
    ndarray, shape (..., n, 3)
        Poses after ``dt``; headings wrapped to (-pi, pi].
    """
    poses = as_poses(poses, any_n=True)
    dt = positive(dt, "dt")
    c = _commands(commands, poses.shape[:-1])
    out = np.empty_like(poses)
    _unicycle_batch(poses.reshape(-1, 3), np.ascontiguousarray(c[..., 0]).ravel(),
                    np.ascontiguousarray(c[..., 1]).ravel(), dt, out.reshape(-1, 3))
    return out


def wheel_speeds(commands: np.ndarray, robot: RobotParams = BURGER) -> np.ndarray:
    """Map commands to wheel speeds: ω_{R,L} = (v ± ω b/2)/r_w.

    Parameters
    ----------
    commands : array_like, shape (..., 2)
        (v m/s, ω rad/s).
    robot : RobotParams
        Supplies r_w and b.

    Returns
    -------
    ndarray, shape (..., 2)
        (ω_R, ω_L) in rad/s.
    """
    c = _commands(commands)
    r, b = robot.wheel_radius, robot.wheel_separation
    v, w = c[..., 0], c[..., 1]
    return np.stack([(v + 0.5 * b * w) / r, (v - 0.5 * b * w) / r], axis=-1)


def body_velocity(wheels: np.ndarray, robot: RobotParams = BURGER) -> np.ndarray:
    """Map wheel speeds to commands: v = r_w(ω_R + ω_L)/2, ω = r_w(ω_R − ω_L)/b.

    Parameters
    ----------
    wheels : array_like, shape (..., 2)
        (ω_R, ω_L) in rad/s.
    robot : RobotParams
        Supplies r_w and b.

    Returns
    -------
    ndarray, shape (..., 2)
        (v m/s, ω rad/s).
    """
    wh = as_float_array(wheels, "wheels")
    if wh.ndim < 1 or wh.shape[-1] != 2:
        raise RangeError(f"wheels: expected shape (..., 2) of (right, left), got {wh.shape}")
    r, b = robot.wheel_radius, robot.wheel_separation
    return np.stack([0.5 * r * (wh[..., 0] + wh[..., 1]), r * (wh[..., 0] - wh[..., 1]) / b],
                    axis=-1)


def saturate(commands: np.ndarray, robot: RobotParams = BURGER,
             mode: str = "curvature") -> tuple[np.ndarray, np.ndarray]:
    """Bring commands within the robot's limits.

    Parameters
    ----------
    commands : array_like, shape (..., 2)
        Requested (v m/s, ω rad/s).
    robot : RobotParams
        Limits v_max, omega_max and wheel_speed_max, and the wheel geometry.
    mode : {"curvature", "clip", "none"}
        ``"curvature"`` scales v and ω by one factor s ∈ (0, 1], the largest for which
        |v| ≤ v_max, |ω| ≤ ω_max and both |ω_R|, |ω_L| ≤ wheel_speed_max; the path curvature
        ω/v is unchanged. ``"clip"`` clips v and ω to their box, then each wheel speed, as
        plain teleoperation does (curvature changes). ``"none"`` passes through.

    Returns
    -------
    commands : ndarray, shape (..., 2)
        Saturated (v, ω).
    saturated : ndarray of bool, shape (...)
        True where the command was changed.
    """
    if mode not in SATURATION_MODES:
        raise RangeError(f"mode: expected one of {sorted(SATURATION_MODES)}, got {mode!r}")
    c = _commands(commands)
    flat = c.reshape(-1, 2)
    v, w = np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1])
    vo, wo = np.empty_like(v), np.empty_like(w)
    flag = np.empty(v.shape, dtype=np.bool_)
    _saturate_batch(v, w, robot.v_max, robot.omega_max, robot.wheel_speed_max,
                    robot.wheel_radius, robot.wheel_separation, SATURATION_MODES[mode],
                    vo, wo, flag)
    return np.stack([vo, wo], axis=-1).reshape(c.shape), flag.reshape(c.shape[:-1])
