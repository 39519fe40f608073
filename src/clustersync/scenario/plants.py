"""``[ros]`` and ``[physics]``: the settings of the plants beyond the kinematic one, the
real robots over ROS 2 (the bridge) and the MuJoCo models.

Layer: scenario (imports only the schema kit).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from ._schema import (
    ScenarioError,
    _choice,
    _field,
    _flag,
    _integer,
    _namespaces,
    _num,
    _optional,
    _Range,
    _Spec,
    _string,
    _topic,
)

__all__ = ["PhysicsSpec", "RosSpec"]


@dataclass(frozen=True)
class RosSpec(_Spec):
    """``[ros]``: how the DDS bridge reaches the robots (ROS 2 names, safety limits).

    Parameters
    ----------
    namespaces : tuple of str or None
        One namespace per robot, in the scenario's robot order; None means ``robot1`` …
        ``robotN``. Topics are ``/<namespace>/<topic>``.
    input : str
        ``"pose"`` (``geometry_msgs/PoseStamped`` from motion capture) or ``"odometry"``
        (``nav_msgs/Odometry``).
    pose_topic, odom_topic, cmd_topic : str
        Topic names under each namespace (defaults ``pose``, ``odom``, ``cmd_vel``).
    twist_stamped : bool
        Publish ``geometry_msgs/TwistStamped`` instead of ``Twist``.
    estop_topic : str
        Absolute topic of the ``std_msgs/Bool`` emergency stop (true = stop).
    frame_id : str
        Frame of the poses (``header.frame_id``).
    domain_id : int or None
        DDS domain, in [0, 232]; None = the ``ROS_DOMAIN_ID`` environment variable, else 0.
    watchdog_periods : float
        A pose older than this many control periods stops every robot, in (0, 1000].
    max_jump : float
        A pose farther than this (m) from the previous one of that robot is rejected as
        physically impossible, in (0, 100].
    startup_timeout : float
        Seconds to wait for every robot at start-up, in (0, 3600].

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    namespaces: tuple[str, ...] | None = _field(None, _optional(_namespaces))
    input: str = _field("pose", partial(_choice, options=("pose", "odometry")))
    pose_topic: str = _field("pose", _topic)
    odom_topic: str = _field("odom", _topic)
    cmd_topic: str = _field("cmd_vel", _topic)
    twist_stamped: bool = _flag(False)
    estop_topic: str = _field("/clustersync/estop", _topic)
    frame_id: str = _field("world", _string)
    domain_id: int | None = _field(None, _optional(partial(_integer, rng=_Range(0, 232))))
    watchdog_periods: float = _num(3.0, _Range(0.0, 1000.0, lo_open=True))
    max_jump: float = _num(0.5, _Range(0.0, 100.0, lo_open=True))
    startup_timeout: float = _num(10.0, _Range(0.0, 3600.0, lo_open=True))

    def robot_namespaces(self, n: int) -> tuple[str, ...]:
        """The namespace of each of ``n`` robots.

        Parameters
        ----------
        n : int
            Robot count.

        Returns
        -------
        tuple of str
            ``ros.namespaces`` when given, else ``robot1`` … ``robot<n>`` (any n).

        Raises
        ------
        ScenarioError
            ``ros.namespaces`` is given with a length other than ``n``.
        """
        if self.namespaces is None:
            return tuple(f"robot{i + 1}" for i in range(n))
        if len(self.namespaces) != n:
            raise ScenarioError(f"expected {n} namespaces (robots.count), got "
                                f"{len(self.namespaces)}", "ros.namespaces")
        return self.namespaces


@dataclass(frozen=True)
class PhysicsSpec(_Spec):
    """``[physics]``: settings of the MuJoCo plant (used when ``plant = "mujoco"``).

    Parameters
    ----------
    timestep : float
        Physics step (s), in [1e-5, 0.001].
    actuator_kv : float
        Velocity-actuator gain kv (N·m·s/rad), in (0, 1000].
    torque_limit : float
        Wheel torque limit (N·m), in (0, 100].
    impratio : float
        Ratio of frictional to normal constraint impedance (elliptic cones), in [1, 1000].
    friction : float
        Sliding friction coefficient of the wheels, in (0, 10].
    command_ramp : float
        Time (s) over which a new wheel-speed command is ramped in, in [0, 1].
    wheel_mass : float
        Mass (kg) of each drive wheel, in (0, 10]; the chassis carries the rest of the
        robot's mass (two wheels must weigh less than the robot).
    wheel_armature : float
        Reflected rotor inertia (kg·m²) of each wheel's gear motor, in [0, 1].
    contact_timeconst : float
        Time constant (s) of the wheel–ground contact (MuJoCo solref), in (0, 1]; at least
        2 × timestep.

    Raises
    ------
    ScenarioError
        A field has the wrong type or range.
    """

    timestep: float = _num(0.001, _Range(1e-5, 0.001))
    actuator_kv: float = _num(3.0, _Range(0.0, 1000.0, lo_open=True))
    torque_limit: float = _num(0.5, _Range(0.0, 100.0, lo_open=True))
    impratio: float = _num(10.0, _Range(1.0, 1000.0))
    friction: float = _num(1.0, _Range(0.0, 10.0, lo_open=True))
    command_ramp: float = _num(0.02, _Range(0.0, 1.0))
    wheel_mass: float = _num(0.03, _Range(0.0, 10.0, lo_open=True))
    wheel_armature: float = _num(0.003, _Range(0.0, 1.0))
    contact_timeconst: float = _num(0.005, _Range(0.0, 1.0, lo_open=True))
