"""Repairing a bag whose writer died: cut a torn end, rebuild the MCAP summary and index.

A bag whose logger was killed ends with a provisional footer without a summary (or, if the
kill fell inside a write, with a torn record). Linear readers (rosbags, ``mcap``'s
non-seeking reader, ``read_bag``) read it as it is, up to the last flush; indexed readers
(Foxglove's among them) need the summary section: schemas, channels, statistics, chunk
indexes and summary offsets. :func:`repair_bag` rewrites the file's complete records
through ``mcap.writer.Writer`` into a new file that has them, and replaces the old file
atomically.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .schema import BagError, _typestore
from .writer import _CHUNK_BYTES, _MAGIC, _TAIL, PROFILE, _metadata_json, _write_atomic


def _footer(fh, size: int) -> bytes | None:
    """The footer record (37 bytes with the magic) the file ends with, or None."""
    if size < 8 + 9 + 37:
        return None
    fh.seek(size - 37)
    tail = fh.read(37)
    if tail[-8:] == _MAGIC and tail[:9] == b"\x02" + (20).to_bytes(8, "little"):
        return tail
    return None


def _good_prefix(fh, size: int) -> int:
    """Offset just after the last complete record of the data section."""
    pos = good = 8
    while pos + 9 <= size:
        fh.seek(pos)
        head = fh.read(9)
        op, length = head[0], int.from_bytes(head[1:], "little")
        end = pos + 9 + length
        if op in (0x00, 0x02, 0x0F) or end > size:
            break  # invalid opcode, footer / data end (the data section ends), or cut off
        if op == 0x06:  # chunk: its own sizes must add up
            body = fh.read(min(length, 40))
            if length < 40:
                break
            clen = int.from_bytes(body[28:32], "little")
            if 32 + clen + 8 > length:
                break
            fh.seek(pos + 9 + 32 + clen)
            csize = int.from_bytes(fh.read(8), "little")
            if 32 + clen + 8 + csize != length:
                break
        pos = good = end
    return good


class _Prefix:
    """The first ``size`` bytes of a file followed by a provisional tail: a readable
    stream of the file's complete records."""

    def __init__(self, fh, size: int):
        self._fh, self._left = fh, size
        self._tail = _TAIL
        fh.seek(0)

    def read(self, n: int = -1) -> bytes:
        if n < 0:
            n = self._left + len(self._tail)
        out = b""
        if self._left:
            out = self._fh.read(min(n, self._left))
            self._left -= len(out)
        if len(out) < n and not self._left:
            k = n - len(out)
            out, self._tail = out + self._tail[:k], self._tail[k:]
        return out


def _rewrite(src: Path, fh, good: int) -> tuple[list, int | None, int]:
    """Write the records of ``fh[:good]`` to a new indexed file and put it in place of
    ``src``. Returns (channels as [topic, msgtype, qos, digest, count], first log time,
    last log time)."""
    from mcap.records import Channel, DataEnd, Header, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    tmp = src.with_name(src.name + ".repair")
    schemas: dict[int, tuple[int, str]] = {}  # old id -> (new id, name)
    chans: dict[int, tuple[int, list]] = {}  # old id -> (new id, metadata row)
    first = last = None
    with open(tmp, "wb") as out:
        w = Writer(out, chunk_size=_CHUNK_BYTES, compression=CompressionType.NONE)
        started = False
        for rec in StreamReader(_Prefix(fh, good)).records:
            if isinstance(rec, Header):
                w.start(profile=rec.profile or PROFILE, library=rec.library)
                started = True
            elif isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = (w.register_schema(rec.name, rec.encoding, rec.data),
                                   rec.name)
            elif isinstance(rec, Channel) and rec.id not in chans:
                sid, name = schemas.get(rec.schema_id, (0, ""))
                cid = w.register_channel(rec.topic, rec.message_encoding, sid, rec.metadata)
                chans[rec.id] = (cid, [rec.topic, name,
                                       rec.metadata.get("offered_qos_profiles", ""), "", 0])
            elif isinstance(rec, Message) and rec.channel_id in chans:
                cid, row = chans[rec.channel_id]
                w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                row[4] += 1
                first = rec.log_time if first is None else min(first, rec.log_time)
                last = rec.log_time if last is None else max(last, rec.log_time)
            elif isinstance(rec, DataEnd):
                break
        if not started:
            raise BagError(f"{src}: no MCAP header")
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, src)
    return [row for _, row in chans.values()], first, last


def _summary_rows(fh) -> tuple[list, int | None, int]:
    """Channels, counts and times of a file with a summary, from the summary."""
    from mcap.reader import make_reader

    fh.seek(0)
    summary = make_reader(fh).get_summary()
    st = summary.statistics
    rows = [[c.topic, summary.schemas[c.schema_id].name if c.schema_id else "",
             c.metadata.get("offered_qos_profiles", ""), "",
             st.channel_message_counts.get(c.id, 0)] for c in summary.channels.values()]
    if not st.message_count:
        return rows, None, 0
    return rows, st.message_start_time, st.message_end_time


def has_summary(path: str | Path) -> bool:
    """Whether a bag's MCAP file ends with a footer that points at a summary section.

    Parameters
    ----------
    path : str or Path
        The bag directory (or its ``.mcap`` file).

    Returns
    -------
    bool
        False for a bag whose writer was killed (see :func:`repair_bag`) or a file that is
        not MCAP.
    """
    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if len(files) != 1 or not files[0].is_file():
        return False
    with open(files[0], "rb") as fh:
        foot = _footer(fh, files[0].stat().st_size)
    return foot is not None and int.from_bytes(foot[9:17], "little") != 0


def repair_bag(path: str | Path) -> dict[str, int]:
    """Make a bag whose writer died readable by every reader again, in place.

    The ``.mcap`` file is cut back to its last complete record if it does not end with a
    valid footer (a write torn by the kill), and, if it has no summary section (any killed
    writer), its records are rewritten through ``mcap.writer.Writer`` into a new file with
    the full summary and index (schemas, channels, statistics, chunk indexes with message
    indexes, summary offsets), which atomically replaces the old one. metadata.yaml is
    rewritten from the file's content (keeping the old custom data), so a missing or stale
    one is replaced. A bag that already has a summary is left as it is, except
    metadata.yaml.

    Parameters
    ----------
    path : str or Path
        The bag directory.

    Returns
    -------
    dict
        ``{"bytes_cut": …, "messages": …, "reindexed": 0 or 1}``: bytes of a torn end
        dropped, messages kept, whether the summary was rebuilt.

    Raises
    ------
    BagError
        No such directory, no (or more than one) ``.mcap`` file, or not an MCAP file.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"bag {path}: no such bag directory")
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"bag {path}: expected one .mcap file, found {len(files)}")
    mcap = files[0]
    size = mcap.stat().st_size
    cut = reindexed = 0
    with open(mcap, "rb") as fh:
        if fh.read(8) != _MAGIC:
            raise BagError(f"bag {path}: {mcap.name} is not an MCAP file")
        foot = _footer(fh, size)
        try:
            if foot is not None and int.from_bytes(foot[9:17], "little") != 0:
                rows, first, last = _summary_rows(fh)
            else:
                good = _good_prefix(fh, size)
                if foot is None:
                    cut = size - good
                rows, first, last = _rewrite(mcap, fh, good)
                reindexed = 1
        except BagError:
            raise
        except Exception as exc:  # mcap raises McapError, struct errors, CRC errors
            raise BagError(f"bag {path}: {mcap.name} is unreadable even after repair: "
                           f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
    ts = _typestore()
    for row in rows:
        try:
            row[3] = ts.hash_rihs01(row[1])
        except Exception:  # a type this typestore does not know
            row[3] = ""
    meta = path / "metadata.yaml"
    custom: dict[str, str] = {}
    try:
        text = meta.read_text(encoding="utf-8")
        try:
            old = json.loads(text)
        except ValueError:  # written by rosbags or ROS 2: YAML
            from ruamel.yaml import YAML

            old = YAML(typ="safe").load(text)
        custom = dict(old["rosbag2_bagfile_information"].get("custom_data") or {})
    except Exception:  # missing or damaged: nothing to keep
        pass
    count = sum(r[4] for r in rows)
    _write_atomic(meta, _metadata_json(mcap.name, [tuple(r) for r in rows],
                                       first if count else 0,
                                       max(0, last - first) if count else 0, custom),
                  fsync=True)
    return {"bytes_cut": cut, "messages": int(count), "reindexed": reindexed}


#: The earlier name of :func:`repair_bag` (``clustersync analyze --recover``).
recover_bag = repair_bag
