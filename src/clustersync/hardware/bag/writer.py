"""The growing MCAP file of a bag and its metadata.yaml, on ``mcap.writer.Writer``.

:class:`McapFile` drives the ``mcap`` package's public writer (chunked, uncompressed,
message indexes, CRCs) over :class:`_CommitStream`, a file object that keeps what the writer
wrote in memory until the writer's ``flush``.

Crash safety (see :class:`~clustersync.hardware.bag.BagLogger`)
    ``Writer.flush`` finishes the chunk in progress and flushes the stream; the stream then
    puts the chunk, its message indexes and a provisional Data End + Footer (without a
    summary, so readers scan the file linearly) on disk in one ``pwrite``, over the previous
    provisional footer, and truncates the file there. metadata.yaml is then replaced
    atomically with the counts so far. A process killed at any moment outside that one
    write leaves a bag that both rosbags and the ``mcap`` readers open, complete up to the
    last flush; a kill inside it leaves a torn end that
    :func:`~clustersync.hardware.bag.repair_bag` cuts. A clean close writes the writer's
    full summary (schemas, channels, statistics, chunk indexes, summary offsets), which
    indexed readers (Foxglove) need; :func:`~clustersync.hardware.bag.repair_bag` rebuilds
    it for a killed bag.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .schema import BAG_VERSION

_MAGIC = b"\x89MCAP0\r\n"
# Data End (crc 0) + Footer without summary + magic: the provisional end of a growing file
_TAIL = (b"\x0f" + (4).to_bytes(8, "little") + bytes(4)
         + b"\x02" + (20).to_bytes(8, "little") + bytes(20) + _MAGIC)
_COMMIT_BYTES = 4 << 20  # commit buffered data once this much is pending, flush or not
_CHUNK_BYTES = 1 << 20  # the writer closes a chunk this large by itself
PROFILE = "ros2"  # MCAP header profile (rosbags refuses any other)


class _CommitStream:
    """The output stream of ``mcap.writer.Writer``: writes collect in memory and reach the
    file in one ``pwrite`` at :meth:`commit` (which the writer's ``flush`` calls), followed
    by a provisional tail (Data End + Footer + magic) that the next commit overwrites.
    ``tell`` is the file offset of the next byte, so the writer's chunk offsets are right.
    More than 4 MiB pending is committed at once (the writer only ever writes whole
    records)."""

    def __init__(self, path: Path, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._base = 0
        self._buf = bytearray()
        self._fsync = fsync

    def write(self, data) -> int:
        self._buf += data
        if len(self._buf) > _COMMIT_BYTES:
            self.commit()
        return len(data)

    def tell(self) -> int:
        return self._base + len(self._buf)

    def flush(self) -> None:
        self.commit()

    def commit(self, tail: bytes = _TAIL) -> None:
        payload = bytes(self._buf) + tail
        done = os.pwrite(self._fd, payload, self._base)
        while done < len(payload):  # pragma: no cover - short writes are rare on files
            done += os.pwrite(self._fd, payload[done:], self._base + done)
        os.ftruncate(self._fd, self._base + len(payload))
        self._base += len(self._buf)
        self._buf.clear()
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        """Commit what is pending without a provisional tail (the writer wrote the real
        summary and footer) and close the file (idempotent)."""
        if self._fd < 0:
            return
        self.commit(b"")
        os.close(self._fd)
        self._fd = -1


class McapFile:
    """A chunked MCAP file written with ``mcap.writer.Writer``, committed at every
    :meth:`flush`, plus the per-channel counts metadata.yaml needs.

    Parameters
    ----------
    path : Path
        The ``.mcap`` file to create (must not exist).
    fsync : bool
        fsync the file at every commit.
    library : str
        The MCAP header's library string.
    """

    def __init__(self, path: Path, fsync: bool, library: str):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._stream = _CommitStream(self.path, fsync)
        self._w = Writer(self._stream, chunk_size=_CHUNK_BYTES,
                         compression=CompressionType.NONE)
        self._w.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        #: per channel id: [topic, msgtype, offered QoS text, type hash, message count]
        self.channels: dict[int, list] = {}
        self.first_ns: int | None = None
        self.last_ns = 0

    def add_channel(self, topic: str, msgtype: str, msgdef: str, digest: str,
                    qos: str) -> int:
        """Register ``topic`` (CDR, schema ``msgtype`` as ros2msg text); returns its id.

        Parameters
        ----------
        topic, msgtype : str
            ROS names, e.g. ``"/robot1/pose"``, ``"geometry_msgs/msg/PoseStamped"``.
        msgdef : str
            The message definition with its dependencies (rosbags' ``generate_msgdef``).
        digest : str
            RIHS01 type hash, for metadata.yaml.
        qos : str
            Offered QoS profiles as rosbag2 writes them (YAML text).

        Returns
        -------
        int
            Channel id.
        """
        sid = self._schemas.get(msgtype)
        if sid is None:
            sid = self._w.register_schema(name=msgtype, encoding="ros2msg",
                                          data=msgdef.encode())
            self._schemas[msgtype] = sid
        cid = self._w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid,
                                       metadata={"offered_qos_profiles": qos})
        self.channels[cid] = [topic, msgtype, qos, digest, 0]
        return cid

    def write(self, channel_id: int, t_ns: int, data: bytes) -> None:
        """Add one message (log time = publish time = ``t_ns``, non-decreasing).

        Parameters
        ----------
        channel_id : int
        t_ns : int
            Log time (ns).
        data : bytes
            CDR payload.
        """
        self._w.add_message(channel_id, t_ns, data, t_ns)
        self.channels[channel_id][4] += 1
        if self.first_ns is None:
            self.first_ns = t_ns
        self.last_ns = t_ns

    def flush(self) -> None:
        """Finish the chunk in progress and commit everything to the file."""
        self._w.flush()

    def close(self) -> None:
        """Write the summary (schemas, channels, statistics, chunk indexes, summary
        offsets) and the footer, and close the file."""
        self._w.finish()
        self._stream.close()

    def metadata_text(self, custom: dict[str, str]) -> str:
        """metadata.yaml for the messages written so far.

        Parameters
        ----------
        custom : dict of str to str
            ``custom_data``.

        Returns
        -------
        str
        """
        start = 0 if self.first_ns is None else self.first_ns
        duration = 0 if self.first_ns is None else max(0, self.last_ns - self.first_ns)
        return _metadata_json(self.path.name, [tuple(c) for c in self.channels.values()],
                              start, duration, custom)


def _write_atomic(path: Path, text: str, fsync: bool) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def _metadata_json(file_name: str, topics, start: int, duration: int,
                   custom: dict[str, str]) -> str:
    """rosbag2 metadata (version 8) as JSON, which is valid YAML, fast enough to rewrite
    at every flush.

    ``topics`` holds (name, type, offered QoS as rosbag2 dumps it, type hash, message
    count)."""
    count = sum(t[4] for t in topics)
    info = {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": qos,
                                "type_description_hash": digest},
             "message_count": int(k)} for name, msgtype, qos, digest, k in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": int(start)},
                   "duration": {"nanoseconds": int(duration)}, "message_count": count}],
        "custom_data": dict(custom),
        "ros_distro": "rosbags",
    }
    return json.dumps({"rosbag2_bagfile_information": info}, indent=1) + "\n"
