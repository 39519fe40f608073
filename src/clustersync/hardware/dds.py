"""DDS plumbing shared by the bridge and the virtual robots: configuration, names, QoS.

Network safety
--------------
Cyclone DDS at its defaults joins multicast groups on the machine's real network interface
and announces itself to the whole LAN. Every participant this package creates goes through
:func:`open_participant`, which first creates the DDS domain with an explicit configuration
(:func:`config_xml`):

* default: the **loopback interface only** (127.0.0.1), multicast off, discovery by unicast
  to 127.0.0.1 (the ports of participant indices 0 … ``max_participants − 1``), so nothing
  leaves the machine;
* ``interface="wlan0"`` (the user names it): that interface, with ROS 2's normal multicast
  discovery (plus any unicast ``peers``), so the robots on that network are reached.

What the loopback configuration does on the wire (checked with ``strace`` and ``ss``):
every datagram goes to 127.0.0.1, from a transmit socket bound to 127.0.0.1. Cyclone binds
its unicast *receive* sockets to the wildcard address (0.0.0.0:<RTPS port>; it has no
option to do otherwise) but advertises and uses only 127.0.0.1 locators, and joins no
multicast group. The one exception is at domain creation: Cyclone probes whether the
loopback interface loops multicast back, with one 16-byte datagram to 239.255.0.1 sent on
``lo`` with TTL 0, which cannot leave the host.

ROS 2 conventions
-----------------
A ROS 2 topic ``/robot1/cmd_vel`` is the DDS topic ``rt/robot1/cmd_vel``
(:func:`dds_topic`); a relative topic name is put under the robot's namespace
(:func:`ros_topic`). The domain is ``ROS_DOMAIN_ID`` unless the scenario names one
(:func:`resolve_domain_id`). QoS profiles follow ``rclcpp``: commands and the e-stop use the
default profile (reliable, volatile, keep last 10); sensor input the sensor-data profile
(best effort, volatile, keep last 5), which also matches reliable publishers.
"""

from __future__ import annotations

import os
import re
import threading
from xml.sax.saxutils import quoteattr

from ..errors import ClusterSyncError

__all__ = [
    "COMMAND_QOS",
    "ESTOP_QOS",
    "LOOPBACK_ADDRESS",
    "MAX_DOMAIN_ID",
    "SENSOR_QOS",
    "config_xml",
    "dds_topic",
    "loopback_config",
    "open_participant",
    "resolve_domain_id",
    "ros_topic",
]

LOOPBACK_ADDRESS = "127.0.0.1"
#: Largest ROS 2 domain id (ports stay below 65536 for the participant indices used here).
MAX_DOMAIN_ID = 232
#: Participant indices probed by unicast discovery on loopback (processes per machine).
DEFAULT_MAX_PARTICIPANTS = 32

_IFACE_RE = re.compile(r"[A-Za-z0-9_.:@-]+")


def config_xml(interface: str | None = None, peers: tuple[str, ...] | list[str] = (),
               max_participants: int = DEFAULT_MAX_PARTICIPANTS) -> str:
    """The Cyclone DDS configuration (XML text) of every participant this package creates.

    Parameters
    ----------
    interface : str, optional
        None (default): loopback only — network interface 127.0.0.1, multicast disabled,
        unicast discovery of the participants on 127.0.0.1. A name (``"wlan0"``, ``"eth0"``)
        or an IPv4 address: that interface with multicast discovery as ROS 2 does it.
    peers : sequence of str
        Extra unicast discovery peers (host names or addresses, e.g. the robots' when the
        network drops multicast). Ignored for loopback (the peer is 127.0.0.1).
    max_participants : int
        Participant indices 0 … max_participants − 1 that unicast discovery probes.

    Returns
    -------
    str
        A ``<CycloneDDS>`` document valid for any domain id.

    Raises
    ------
    ClusterSyncError
        An interface or peer name with characters no interface name has.
    """
    if not 1 <= int(max_participants) <= 120:
        raise ClusterSyncError(f"max_participants: expected an integer in [1, 120], got "
                               f"{max_participants!r}")
    idx = (f"<ParticipantIndex>auto</ParticipantIndex>"
           f"<MaxAutoParticipantIndex>{int(max_participants) - 1}</MaxAutoParticipantIndex>")
    if interface is None:
        return ("<CycloneDDS xmlns=\"https://cdds.io/config\"><Domain Id=\"any\"><General>"
                f"<Interfaces><NetworkInterface address=\"{LOOPBACK_ADDRESS}\"/></Interfaces>"
                "<AllowMulticast>false</AllowMulticast></General><Discovery>"
                f"{idx}<Peers><Peer address=\"{LOOPBACK_ADDRESS}\"/></Peers>"
                "</Discovery></Domain></CycloneDDS>")
    if not _IFACE_RE.fullmatch(interface):
        raise ClusterSyncError(f"--interface: expected a network interface name or address, "
                               f"got {interface!r}")
    for p in peers:
        if not _IFACE_RE.fullmatch(p):
            raise ClusterSyncError(f"--peer: expected a host name or address, got {p!r}")
    kind = "address" if re.fullmatch(r"[0-9.]+", interface) else "name"
    peer_xml = "".join(f"<Peer address={quoteattr(p)}/>" for p in peers)
    return ("<CycloneDDS xmlns=\"https://cdds.io/config\"><Domain Id=\"any\"><General>"
            f"<Interfaces><NetworkInterface {kind}={quoteattr(interface)}/></Interfaces>"
            "</General><Discovery>" + idx + (f"<Peers>{peer_xml}</Peers>" if peers else "")
            + "</Discovery></Domain></CycloneDDS>")


def loopback_config(max_participants: int = DEFAULT_MAX_PARTICIPANTS) -> str:
    """The loopback-only configuration, :func:`config_xml` with no interface.

    Returns
    -------
    str
        Also usable as the value of ``CYCLONEDDS_URI`` for other processes.
    """
    return config_xml(None, max_participants=max_participants)


def resolve_domain_id(scenario_domain_id: int | None = None,
                      environ: dict[str, str] | None = None) -> int:
    """The DDS domain: the scenario's ``ros.domain_id``, else ``ROS_DOMAIN_ID``, else 0.

    Parameters
    ----------
    scenario_domain_id : int, optional
        ``Scenario.ros.domain_id``.
    environ : mapping, optional
        Environment to read (default ``os.environ``).

    Returns
    -------
    int

    Raises
    ------
    ClusterSyncError
        ``ROS_DOMAIN_ID`` is not an integer in [0, 232].
    """
    if scenario_domain_id is not None:
        return int(scenario_domain_id)
    env = os.environ if environ is None else environ
    text = env.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise ClusterSyncError(f"ROS_DOMAIN_ID: expected an integer in [0, {MAX_DOMAIN_ID}], "
                               f"got {text!r}")
    return value


def ros_topic(namespace: str, topic: str) -> str:
    """The fully qualified ROS 2 name of ``topic`` in ``namespace``.

    Parameters
    ----------
    namespace : str
        Robot namespace, e.g. ``"robot1"`` (slashes optional).
    topic : str
        Relative (``"cmd_vel"``) or absolute (``"/tb3_1/cmd_vel"``, namespace ignored).

    Returns
    -------
    str
        E.g. ``"/robot1/cmd_vel"``.
    """
    if topic.startswith("/"):
        return "/" + topic.strip("/")
    ns = namespace.strip("/")
    return f"/{ns}/{topic.strip('/')}" if ns else f"/{topic.strip('/')}"


def dds_topic(ros_name: str) -> str:
    """The DDS topic of a ROS 2 topic: ``/robot1/cmd_vel`` → ``rt/robot1/cmd_vel``."""
    return "rt/" + ros_name.strip("/")


# ---------------------------------------------------------------------------------------
# QoS (built lazily: importing this module must not need a working DDS library)


def _qos(reliable: bool, depth: int, writer: bool):
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    rel = (Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
           if reliable else Policy.Reliability.BestEffort)
    # ROS 2 (both RMWs) writes XCDR1; a reader accepts XCDR1 and XCDR2 writers
    rep = (Policy.DataRepresentation(use_cdrv0_representation=True) if writer else
           Policy.DataRepresentation(use_cdrv0_representation=True,
                                     use_xcdrv2_representation=True))
    return Qos(rel, Policy.Durability.Volatile, Policy.History.KeepLast(depth), rep)


class _LazyQos:
    def __init__(self, reliable: bool, depth: int) -> None:
        self.reliable, self.depth = reliable, depth

    def writer(self):
        """QoS for a DataWriter."""
        return _qos(self.reliable, self.depth, True)

    def reader(self):
        """QoS for a DataReader."""
        return _qos(self.reliable, self.depth, False)

    def __repr__(self) -> str:
        return (f"QoS({'reliable' if self.reliable else 'best effort'}, volatile, keep last "
                f"{self.depth})")


#: rclcpp's default profile: commands (cmd_vel).
COMMAND_QOS = _LazyQos(True, 10)
#: rclcpp's sensor-data profile: poses and odometry in.
SENSOR_QOS = _LazyQos(False, 5)
#: The e-stop: reliable (a stop must not be lost), volatile so any publisher matches.
ESTOP_QOS = _LazyQos(True, 10)


# ---------------------------------------------------------------------------------------
# participants

_domains: dict[int, tuple[object, str]] = {}
_lock = threading.Lock()


def open_participant(domain_id: int, interface: str | None = None,
                     peers: tuple[str, ...] | list[str] = ()):
    """A DomainParticipant whose domain has this package's configuration.

    The first call for a domain id creates the domain with :func:`config_xml` (before any
    participant of that domain exists, so nothing falls back to Cyclone's defaults) and
    keeps it for the life of the process; later calls reuse it.

    Parameters
    ----------
    domain_id : int
        DDS domain, in [0, 232].
    interface : str, optional
        None = loopback only (default); see :func:`config_xml`.
    peers : sequence of str
        Extra unicast discovery peers (with ``interface``).

    Returns
    -------
    cyclonedds.domain.DomainParticipant

    Raises
    ------
    ClusterSyncError
        Bad domain id, or the domain already exists in this process with another
        configuration.
    """
    from cyclonedds.core import DDSException
    from cyclonedds.domain import Domain, DomainParticipant

    if isinstance(domain_id, bool) or not 0 <= int(domain_id) <= MAX_DOMAIN_ID:
        raise ClusterSyncError(f"domain_id: expected an integer in [0, {MAX_DOMAIN_ID}], got "
                               f"{domain_id!r}")
    xml = config_xml(interface, tuple(peers))
    did = int(domain_id)
    with _lock:
        if did in _domains:
            if _domains[did][1] != xml:
                raise ClusterSyncError(f"domain {did}: already open in this process with "
                                       "another network configuration")
        else:
            try:
                _domains[did] = (Domain(did, xml), xml)
            except DDSException as exc:
                raise ClusterSyncError(f"domain {did}: cannot create the DDS domain "
                                       f"({exc}); is the interface {interface!r} up?") \
                    from None
        return DomainParticipant(did)
