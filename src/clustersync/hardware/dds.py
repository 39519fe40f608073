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
every datagram goes to 127.0.0.1, from a transmit socket bound to 127.0.0.1. Cyclone
advertises and uses only 127.0.0.1 locators and joins no multicast group. The one
exception is at domain creation: Cyclone probes whether the loopback interface loops
multicast back, with one 16-byte datagram to 239.255.0.1 sent on ``lo`` with TTL 0, which
cannot leave the host.

Receive sockets. Cyclone DDS (11.0.1 here) binds its two unicast *receive* sockets
(discovery and data) to the wildcard address, 0.0.0.0:<RTPS port>, whatever the
configuration: ``General/Interfaces`` selects the interface whose address is advertised
and used to send, ``DontRoute`` only sets SO_DONTROUTE on sends,
``ExternalNetworkAddress`` only changes the advertised locator, and no ``Internal`` option
selects the bind address (the source binds ``INADDR_ANY``; upstream issues
eclipse-cyclonedds/cyclonedds#1923 and #2090, where replacing it by ``INADDR_LOOPBACK``
breaks discovery). So in loopback mode :func:`open_participant` makes the kernel drop
what Cyclone would accept from elsewhere: it attaches a classic BPF socket filter
(``SO_ATTACH_FILTER``) to every wildcard UDP socket the new domain created, which passes a
datagram only when its IPv4 source address is 127.0.0.1 (:func:`loopback_only_filter`).
A datagram from any other address, including another interface of this computer, is
dropped before Cyclone reads it (it counts in the socket's ``drops`` in
``/proc/net/udp``). The filter is Linux-only; elsewhere the loopback mode keeps Cyclone's
behaviour and says so (:data:`LOOPBACK_FILTER_PROBLEM`).

``CYCLONEDDS_URI`` is ignored: every domain gets the configuration above. With an
interface, a user's own Cyclone XML can be added (``dds_config`` of
:func:`open_participant`, ``--dds-config FILE``), merged after this package's one.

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
import socket
import struct
import sys
import threading
from pathlib import Path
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
    "loopback_only_filter",
    "open_participant",
    "read_dds_config",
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


def read_dds_config(path: str | os.PathLike, interface: str | None) -> str:
    """A user's Cyclone DDS XML file (``--dds-config``), checked.

    Parameters
    ----------
    path : path-like
        The file.
    interface : str or None
        ``--interface``; None refuses (the default mode is loopback only and takes no
        configuration of the user's).

    Returns
    -------
    str
        The XML text.

    Raises
    ------
    ClusterSyncError
        No interface, unreadable file, not XML, or its root element is not ``CycloneDDS``.
    """
    import xml.etree.ElementTree as ET

    if interface is None:
        raise ClusterSyncError("--dds-config: only with --interface (without it the bridge "
                               "is loopback only and takes no DDS configuration)")
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ClusterSyncError(f"--dds-config: cannot read {str(path)!r} ({exc})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ClusterSyncError(f"--dds-config: {str(path)!r} is not XML ({exc})") from None
    if root.tag.rsplit("}", 1)[-1] != "CycloneDDS":
        raise ClusterSyncError(f"--dds-config: {str(path)!r}: expected a <CycloneDDS> "
                               f"document, got <{root.tag.rsplit('}', 1)[-1]}>")
    return text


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
# the loopback socket filter

_SO_ATTACH_FILTER = 26
_SKF_NET_OFF = -0x100000
_LOOPBACK_BE = 0x7F000001  # 127.0.0.1


def loopback_only_filter() -> bytes:
    """Classic BPF program passing only IPv4 datagrams from 127.0.0.1.

    ``ld [net + 12]`` (the IPv4 source address, via the kernel's network-header offset),
    ``jeq 127.0.0.1``: accept the whole datagram, else drop it.

    Returns
    -------
    bytes
        Four ``struct sock_filter`` (code u16, jt u8, jf u8, k u32).
    """
    ld_w_abs, jeq_k, ret_k = 0x20, 0x15, 0x06
    ins = [(ld_w_abs, 0, 0, (_SKF_NET_OFF + 12) & 0xFFFFFFFF),
           (jeq_k, 0, 1, _LOOPBACK_BE),
           (ret_k, 0, 0, 0xFFFFFFFF),
           (ret_k, 0, 0, 0)]
    return b"".join(struct.pack("HBBI", *i) for i in ins)


#: Why loopback receive sockets could not be filtered on this platform (None = they are).
LOOPBACK_FILTER_PROBLEM: str | None = (None if sys.platform.startswith("linux") else
                                       "the loopback socket filter needs Linux")


def _wildcard_udp_sockets() -> dict[str, int]:
    """This process's UDP sockets bound to 0.0.0.0: socket inode → one fd of it."""
    fds: dict[str, int] = {}
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            fds.setdefault(target[8:-1], int(fd))
    out = {}
    try:
        lines = Path("/proc/self/net/udp").read_text().splitlines()[1:]
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if f[1].startswith("00000000:") and f[9] in fds:
            out[f[9]] = fds[f[9]]
    return out


def _filter_to_loopback(inodes: dict[str, int]) -> None:
    """Attach :func:`loopback_only_filter` to the given sockets (a dup of each fd)."""
    import ctypes

    prog = loopback_only_filter()
    buf = ctypes.create_string_buffer(prog, len(prog))
    fprog = struct.pack("HL", len(prog) // 8, ctypes.addressof(buf))
    for fd in inodes.values():
        s = socket.socket(fileno=os.dup(fd))
        try:
            s.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
        finally:
            s.close()  # the filter stays on the socket, shared with Cyclone's fd


# ---------------------------------------------------------------------------------------
# participants

_domains: dict[int, tuple[object, str]] = {}
_lock = threading.Lock()


def open_participant(domain_id: int, interface: str | None = None,
                     peers: tuple[str, ...] | list[str] = (), *,
                     dds_config: str | None = None):
    """A DomainParticipant whose domain has this package's configuration.

    The first call for a domain id creates the domain with :func:`config_xml` (before any
    participant of that domain exists, so nothing falls back to Cyclone's defaults) and
    keeps it for the life of the process; later calls reuse it. In loopback mode every
    wildcard UDP socket the domain (or the participant) created gets the loopback-only
    socket filter (see *Receive sockets* in the module docstring).

    Parameters
    ----------
    domain_id : int
        DDS domain, in [0, 232].
    interface : str, optional
        None = loopback only (default); see :func:`config_xml`.
    peers : sequence of str
        Extra unicast discovery peers (with ``interface``).
    dds_config : str, optional
        The user's Cyclone XML (:func:`read_dds_config`), merged after this package's
        configuration; only with ``interface``.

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
    if dds_config is not None and interface is None:
        raise ClusterSyncError("--dds-config: only with --interface (loopback only takes no "
                               "DDS configuration)")
    xml = config_xml(interface, tuple(peers))
    if dds_config is not None:
        # Cyclone merges a comma-separated list of documents, later ones overriding
        xml = xml + "," + re.sub(r"^\s*<\?xml[^>]*\?>", "", dds_config).strip()
    did = int(domain_id)
    filtered = interface is None and LOOPBACK_FILTER_PROBLEM is None
    with _lock:
        before = _wildcard_udp_sockets() if filtered else {}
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
        participant = DomainParticipant(did)
        if filtered:
            new = {k: v for k, v in _wildcard_udp_sockets().items() if k not in before}
            _filter_to_loopback(new)
        return participant
