"""rosbag2 (MCAP) logs of bridge runs and simulation exports, and reading them back.

A bag is a rosbag2 directory written with ``rosbags`` (metadata.yaml, version 8, which ROS 2
Humble and newer read, plus one ``.mcap`` file), holding standard ROS 2 messages:

=====================================  ==============================  =========================
topic                                  type                            content
=====================================  ==============================  =========================
``/clustersync/scenario``              std_msgs/msg/String             the run's scenario (TOML),
                                                                       once, first message
``/<ns>/<pose_topic>`` per robot       geometry_msgs/msg/PoseStamped   poses in (measured); yaw
                                                                       as a z-axis quaternion
``/<ns>/<cmd_topic>`` per robot        geometry_msgs/msg/Twist         commands out (linear.x,
                                       (TwistStamped if                angular.z)
                                       ``ros.twist_stamped``)
``/clustersync/internals``             std_msgs/msg/Float64MultiArray  every Diagnostics field of
                                                                       one control step
``/clustersync/cluster``               std_msgs/msg/Float64MultiArray  (c, e_c) of the step, for
                                                                       plotting in ROS tools
``/clustersync/events``                std_msgs/msg/String             watchdog / safety events
``/<ns>/ground_truth`` per robot       geometry_msgs/msg/PoseStamped   true poses (simulation
                                                                       exports only)
=====================================  ==============================  =========================

Namespaces, topic names and frame_id come from the scenario's ``[ros]`` section; a topic is
``/<namespace>/<topic>``, or the topic itself if absolute: the bridge's own names
(:func:`clustersync.hardware.dds.ros_topic`, one function for the bag and the wire).

Internals layout (``/clustersync/internals``)
    ``data`` is the concatenation of the fields of :class:`~clustersync.controllers.Diagnostics`
    in their declaration order (c, c_d, e_c, r_d, rdot_d, q_d, omega_d, e, e_q, delta, v_raw,
    omega_raw, v, omega, wheels, saturated, ref_clamped), each flattened in C order, booleans
    as 0.0/1.0. ``layout.dim`` has one entry per field, in the same order:
    ``label = "<field>:<shape>"`` (shape as ``9`` or ``3x2``), ``size`` = ``stride`` = the
    field's element count; a field starts where the previous one ends
    (``layout.data_offset`` = 0). For n = 3 robots that is 84 numbers. The log time of the
    message is the control instant.

Cluster layout (``/clustersync/cluster``)
    A row-major 2 × 3n matrix: ``dim[0]`` = ("c,e_c", 2, 6n), ``dim[1]`` = (the cluster
    variable names joined by commas, e.g. "x_c,y_c,theta_c,phi_1,…", 3n, 3n).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from ...angles import yaw_to_quaternion
from ...controllers import Diagnostics, empty_diagnostics
from ...errors import ClusterSyncError, RangeError
from ...kinematics import CLUSTER_NAMES

SCENARIO_TOPIC = "/clustersync/scenario"
INTERNALS_TOPIC = "/clustersync/internals"
CLUSTER_TOPIC = "/clustersync/cluster"
EVENTS_TOPIC = "/clustersync/events"
GROUND_TRUTH_TOPIC = "ground_truth"  # under each robot's namespace
#: rosbag2 metadata version written (8: readable by ROS 2 Humble and newer).
BAG_VERSION = 8
#: Version of the internals layout, stored in metadata.yaml custom_data.
LAYOUT_VERSION = "1"

T_POSE = "geometry_msgs/msg/PoseStamped"
T_TWIST = "geometry_msgs/msg/Twist"
T_TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
T_ARRAY = "std_msgs/msg/Float64MultiArray"
T_STRING = "std_msgs/msg/String"

_MAX_NS = 2**63 - 1
_CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little endian


class BagError(ClusterSyncError):
    """A bag cannot be written or read (one-line message naming the bag)."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def diagnostics_layout(n: int) -> list[tuple[str, tuple[int, ...]]]:
    """Fields of one step's Diagnostics and their shapes, in the internals order.

    Parameters
    ----------
    n : int
        Robot count.

    Returns
    -------
    list of (str, tuple of int)
    """
    return [(f, a.shape) for f, a in zip(Diagnostics._fields, empty_diagnostics((), n),
                                         strict=True)]


def _label(name: str, shape: tuple[int, ...]) -> str:
    return f"{name}:{'x'.join(str(s) for s in shape)}"


def _parse_label(label: str) -> tuple[str, tuple[int, ...]]:
    name, _, shape = label.partition(":")
    try:
        dims = tuple(int(s) for s in shape.split("x"))
    except ValueError:
        raise BagError(f"internals layout: label {label!r} is not <field>:<shape>") from None
    return name, dims


def _qos(reliable: bool, latched: bool = False) -> str:
    """Offered QoS profile of a topic as rosbag2 (metadata version 8) writes it: keep last
    10 (1 if latched), reliable or best effort, volatile (transient local if latched),
    automatic liveliness, rosbag2's "infinite" durations."""
    inf = "{nsec: 4294967295, sec: 2147483647}"
    return (f"- avoid_ros_namespace_conventions: false\n  deadline: {inf}\n"
            f"  depth: {1 if latched else 10}\n  durability: {1 if latched else 2}\n"
            f"  history: 1\n  lifespan: {inf}\n  liveliness: 1\n"
            f"  liveliness_lease_duration: {inf}\n  reliability: {1 if reliable else 2}")


# ---------------------------------------------------------------------------------------
# fast CDR: templates serialized once by the typestore, numbers patched in per message


class _Templates:
    """Serialized messages of the fixed parts, built with the rosbags typestore (the tests
    check that every fast serialization equals ``typestore.serialize_cdr``)."""

    def __init__(self, ts, frame_id: str, n: int):
        T = ts.types
        hdr = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), frame_id)
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](0.0, 0.0, 0.0),
                                           T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0,
                                                                             1.0))
        self.pose = bytes(ts.serialize_cdr(T[T_POSE](hdr, pose), T_POSE, little_endian=True))
        v3 = T["geometry_msgs/msg/Vector3"]
        tw = T[T_TWIST](v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0))
        hdr0 = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), "")
        self.twist_stamped = bytes(ts.serialize_cdr(T[T_TWIST_STAMPED](hdr0, tw),
                                                    T_TWIST_STAMPED, little_endian=True))
        dim = T["std_msgs/msg/MultiArrayDimension"]
        lay = T["std_msgs/msg/MultiArrayLayout"]
        arr = T[T_ARRAY]
        self.layout = diagnostics_layout(n)
        self.sizes = [math.prod(s) for _, s in self.layout]
        self.internals_len = sum(self.sizes)
        dims = [dim(_label(f, s), z, z) for (f, s), z in zip(self.layout, self.sizes,
                                                            strict=True)]
        msg = arr(lay(dims, 0), np.zeros(self.internals_len))
        self.internals = self._array_prefix(ts, msg, self.internals_len)
        m = 3 * n
        names = ",".join(CLUSTER_NAMES[n])
        msg = arr(lay([dim("c,e_c", 2, 2 * m), dim(names, m, m)], 0), np.zeros(2 * m))
        self.cluster = self._array_prefix(ts, msg, 2 * m)

    @staticmethod
    def _array_prefix(ts, msg, count: int) -> bytes:
        raw = bytes(ts.serialize_cdr(msg, T_ARRAY, little_endian=True))
        return raw[: len(raw) - 8 * count]


def _stamp(t_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise RangeError(f"t_ns: a header stamp needs int32 seconds (until 2038), got "
                         f"{t_ns!r} ns")
    return sec, nsec


def _pose_cdr(template: bytes, stamp_ns: int, x: float, y: float, yaw: float) -> bytes:
    buf = bytearray(template)
    struct.pack_into("<iI", buf, 4, *_stamp(stamp_ns))
    qw, qx, qy, qz = yaw_to_quaternion(float(yaw))
    struct.pack_into("<7d", buf, len(buf) - 56, float(x), float(y), 0.0, qx, qy, qz, qw)
    return bytes(buf)


def _twist_cdr(v: float, omega: float) -> bytes:
    return _CDR_LE + struct.pack("<6d", float(v), 0.0, 0.0, 0.0, 0.0, float(omega))


def _twist_stamped_cdr(template: bytes, stamp_ns: int, v: float, omega: float) -> bytes:
    buf = bytearray(template)
    struct.pack_into("<iI", buf, 4, *_stamp(stamp_ns))
    struct.pack_into("<6d", buf, len(buf) - 48, float(v), 0.0, 0.0, 0.0, 0.0, float(omega))
    return bytes(buf)
