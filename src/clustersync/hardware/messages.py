"""ROS 2 message types as Cyclone DDS IDL structs, exactly as ROS 2 puts them on the wire.

ROS 2 maps a message ``pkg/msg/Name`` to the DDS type ``pkg::msg::dds_::Name_`` with the
fields of the ``.msg`` file in order (CDR encoding, XCDR1, final extensibility), and a topic
``/a/b`` to the DDS topic ``rt/a/b``. These dataclasses reproduce that mapping, so a ROS 2
node on either middleware (``rmw_cyclonedds_cpp`` or ``rmw_fastrtps_cpp``) reads and writes
them without knowing we are not ROS.

Types: ``builtin_interfaces/Time``, ``std_msgs/Header``, ``std_msgs/Bool``,
``geometry_msgs/{Point, Quaternion, Pose, PoseStamped, Vector3, Twist, TwistStamped,
PoseWithCovariance, TwistWithCovariance}`` and ``nav_msgs/Odometry``. Helpers convert a
planar heading (REP-103: counter-clockwise from +x about +z) to a quaternion and back, and
build / read the messages the bridge uses.

Examples
--------
>>> import math
>>> q = yaw_to_quaternion(math.pi / 2)
>>> round(q.z, 6), round(q.w, 6)
(0.707107, 0.707107)
>>> round(quaternion_to_yaw(q), 6) == round(math.pi / 2, 6)
True
"""


import math
from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, uint32

from .. import angles

__all__ = [
    "Bool",
    "Header",
    "Odometry",
    "Point",
    "Pose",
    "PoseStamped",
    "PoseWithCovariance",
    "Quaternion",
    "Time",
    "Twist",
    "TwistStamped",
    "TwistWithCovariance",
    "Vector3",
    "odometry",
    "planar_pose",
    "pose_stamped",
    "quaternion_to_yaw",
    "stamp",
    "stamp_ns",
    "twist",
    "twist_stamped",
    "yaw_to_quaternion",
]


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/Time``: seconds and nanoseconds since the epoch."""

    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/Header``: time stamp and coordinate frame."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    """``std_msgs/Bool``."""

    data: bool = False


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    """``geometry_msgs/Point`` (m)."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """``geometry_msgs/Quaternion`` (x, y, z, w); the identity by default."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    """``geometry_msgs/Pose``: position and orientation."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    """``geometry_msgs/PoseStamped``: what motion-capture drivers publish."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/Vector3``."""

    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/Twist``: linear (m/s) and angular (rad/s) velocity, body frame."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """``geometry_msgs/TwistStamped``."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


def _zeros36() -> list[float]:
    return [0.0] * 36


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    """``geometry_msgs/PoseWithCovariance``: pose and a row-major 6×6 covariance."""

    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class TwistWithCovariance(IdlStruct,
                          typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    """``geometry_msgs/TwistWithCovariance``: twist and a row-major 6×6 covariance."""

    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    """``nav_msgs/Odometry``: pose in ``header.frame_id``, twist in ``child_frame_id``."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


# ---------------------------------------------------------------------------------------
# helpers


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Quaternion of a rotation by ``yaw`` about +z.

    Parameters
    ----------
    yaw : float
        Heading (rad), counter-clockwise from +x (REP-103).

    Returns
    -------
    Quaternion
        (0, 0, sin(yaw/2), cos(yaw/2)).
    """
    w, x, y, z = angles.yaw_to_quaternion(float(yaw))
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Quaternion) -> float:
    """Heading of a quaternion: the yaw of its z-y-x Euler decomposition.

    Parameters
    ----------
    q : Quaternion
        Any orientation (need not be normalised; a planar robot's has x = y = 0).

    Returns
    -------
    float
        Yaw (rad) in (−π, π], counter-clockwise from +x; NaN if ``q`` has a NaN component
        or is (nearly) zero, which is no rotation at all (a driver's "no data").
    """
    if not q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z > 1e-12:
        return math.nan
    return float(angles.quaternion_to_yaw(q.w, q.x, q.y, q.z))


def stamp(t_ns: int) -> Time:
    """A ``builtin_interfaces/Time`` from nanoseconds since the epoch.

    Parameters
    ----------
    t_ns : int
        Time (ns).

    Returns
    -------
    Time
    """
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def stamp_ns(t: Time) -> int:
    """Nanoseconds since the epoch of a ``builtin_interfaces/Time``."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def pose_stamped(x: float, y: float, yaw: float, t_ns: int, frame_id: str) -> PoseStamped:
    """A planar pose as ``geometry_msgs/PoseStamped`` (z = 0).

    Parameters
    ----------
    x, y : float
        Position (m).
    yaw : float
        Heading (rad, CCW from +x).
    t_ns : int
        Stamp (ns since the epoch).
    frame_id : str
        ``header.frame_id``.

    Returns
    -------
    PoseStamped
    """
    return PoseStamped(header=Header(stamp=stamp(t_ns), frame_id=frame_id),
                       pose=Pose(position=Point(x=float(x), y=float(y), z=0.0),
                                 orientation=yaw_to_quaternion(yaw)))


def odometry(x: float, y: float, yaw: float, v: float, omega: float, t_ns: int,
             frame_id: str, child_frame_id: str = "base_footprint") -> Odometry:
    """A planar pose and body twist as ``nav_msgs/Odometry``.

    Parameters
    ----------
    x, y, yaw : float
        Pose (m, m, rad CCW from +x) in ``frame_id``.
    v, omega : float
        Body velocity (m/s forward, rad/s about +z) in ``child_frame_id``.
    t_ns : int
        Stamp (ns since the epoch).
    frame_id, child_frame_id : str
        Frames.

    Returns
    -------
    Odometry
    """
    pose = Pose(position=Point(x=float(x), y=float(y), z=0.0),
                orientation=yaw_to_quaternion(yaw))
    tw = Twist(linear=Vector3(x=float(v)), angular=Vector3(z=float(omega)))
    return Odometry(header=Header(stamp=stamp(t_ns), frame_id=frame_id),
                    child_frame_id=child_frame_id, pose=PoseWithCovariance(pose=pose),
                    twist=TwistWithCovariance(twist=tw))


def planar_pose(msg: PoseStamped | Odometry) -> tuple[float, float, float]:
    """(x, y, yaw) of a ``PoseStamped`` or ``Odometry`` message.

    Parameters
    ----------
    msg : PoseStamped or Odometry

    Returns
    -------
    (float, float, float)
        x, y (m) and yaw (rad, CCW from +x); NaN/inf pass through for the caller to reject.
    """
    pose = msg.pose.pose if isinstance(msg, Odometry) else msg.pose
    return float(pose.position.x), float(pose.position.y), quaternion_to_yaw(pose.orientation)


def twist(v: float, omega: float) -> Twist:
    """A planar command as ``geometry_msgs/Twist`` (linear.x = v m/s, angular.z = ω rad/s)."""
    return Twist(linear=Vector3(x=float(v)), angular=Vector3(z=float(omega)))


def twist_stamped(v: float, omega: float, t_ns: int, frame_id: str = "base_link"
                  ) -> TwistStamped:
    """A planar command as ``geometry_msgs/TwistStamped``."""
    return TwistStamped(header=Header(stamp=stamp(t_ns), frame_id=frame_id),
                        twist=twist(v, omega))
