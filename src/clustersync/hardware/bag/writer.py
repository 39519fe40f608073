"""The growing MCAP file of a bag and its metadata.yaml.

Crash safety (see :class:`BagLogger`)
    The MCAP file always ends with a valid footer: every flush appends the finished chunk
    and a fresh Data End + Footer (without a summary, so readers scan the file linearly) in
    one write, over the previous footer; metadata.yaml is then replaced atomically with the
    counts so far. A process killed at any moment outside that one write leaves a bag that
    both rosbags and the ``mcap`` readers open, complete up to the last flush. A clean
    :meth:`BagLogger.close` writes the full MCAP summary (chunk indexes, statistics).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .schema import BAG_VERSION

# Data End (crc 0) + Footer without summary + magic: the provisional end of a growing file
_MAGIC = b"\x89MCAP0\r\n"
_TAIL = (b"\x0f" + (4).to_bytes(8, "little") + bytes(4)
         + b"\x02" + (20).to_bytes(8, "little") + bytes(20) + _MAGIC)
_COMMIT_BYTES = 4 << 20  # commit buffered data once this much is pending, flush or not


class _CommitFile:
    """The file object rosbags' MCAP storage writes into: writes collect in memory and reach
    the file in one ``pwrite`` at :meth:`commit`, followed by a provisional tail (Data End
    + Footer + magic) that the next commit overwrites. ``tell`` is the file offset the
    storage would have written to, so its chunk offsets stay right."""

    def __init__(self, path: Path, offset: int, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY)
        self._base = offset
        self._buf = bytearray()
        self._fsync = fsync

    def write(self, data) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._base + len(self._buf)

    def pending(self) -> int:
        return len(self._buf)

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
        if self._fd < 0:
            return
        self.commit(b"")  # the storage wrote the real summary and footer
        os.close(self._fd)
        self._fd = -1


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
    """rosbag2 metadata (version 8) as JSON, which is valid YAML: the structure rosbags
    writes at close, produced fast enough to rewrite at every flush.

    ``topics`` holds (name, type, offered QoS as dumped by rosbags' ``dump_qos_v8``,
    type hash, message count)."""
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
