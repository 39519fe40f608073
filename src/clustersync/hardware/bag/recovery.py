"""Repairing a bag whose writer died mid-write."""

from __future__ import annotations

from pathlib import Path

from .schema import BagError, _typestore
from .writer import _MAGIC, _TAIL, _metadata_json, _write_atomic


def _valid_end(fh, size: int) -> bool:
    if size < 8 + 9 + 37:
        return False
    fh.seek(size - 37)
    tail = fh.read(37)
    return tail[-8:] == _MAGIC and tail[:9] == b"\x02" + (20).to_bytes(8, "little")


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


def recover_bag(path: str | Path) -> dict[str, int]:
    """Make a bag whose writer died mid-write readable again, in place.

    Cuts an MCAP file that does not end with a valid footer back to its last complete
    record and closes it with a Data End + Footer (readers then scan it linearly), and
    rewrites metadata.yaml from the file's content (keeping the old custom data). Nothing
    is changed in a file that already ends with a valid footer, but metadata.yaml is always
    rewritten, so a missing or stale one is replaced.

    Parameters
    ----------
    path : str or Path
        The bag directory.

    Returns
    -------
    dict
        ``{"bytes_cut": …, "messages": …}``.

    Raises
    ------
    BagError
        No such directory, no (or more than one) ``.mcap`` file, or not an MCAP file.
    """
    from rosbags.rosbag2.metadata import dump_qos_v8
    from rosbags.rosbag2.storage_mcap import McapReader
    from ruamel.yaml import YAML

    path = Path(path)
    if not path.is_dir():
        raise BagError(f"bag {path}: no such bag directory")
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"bag {path}: expected one .mcap file, found {len(files)}")
    mcap = files[0]
    size = mcap.stat().st_size
    cut = 0
    with open(mcap, "r+b") as fh:
        if fh.read(8) != _MAGIC:
            raise BagError(f"bag {path}: {mcap.name} is not an MCAP file")
        if not _valid_end(fh, size):
            good = _good_prefix(fh, size)
            cut = size - good
            fh.truncate(good)
            fh.seek(good)
            fh.write(_TAIL)
    custom: dict[str, str] = {}
    meta = path / "metadata.yaml"
    try:
        old = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))
        custom = dict(old["rosbag2_bagfile_information"].get("custom_data") or {})
    except Exception:  # missing or damaged: nothing to keep
        pass
    reader = McapReader(mcap)
    try:
        reader.open()
    except Exception as exc:
        raise BagError(f"bag {path}: {mcap.name} is unreadable even after recovery: "
                       f"{' '.join(str(exc).split())}") from None
    try:
        ts = _typestore()
        topics = []
        for c in reader.connections:
            try:
                digest = ts.hash_rihs01(c.msgtype)
            except Exception:  # a type this typestore does not know
                digest = ""
            topics.append((c.topic, c.msgtype, dump_qos_v8(c.ext.offered_qos_profiles),
                           digest, c.msgcount))
        md = reader.metadata
        count = md.message_count
        text = _metadata_json(mcap.name, topics, md.start_time if count else 0,
                              max(0, md.duration - 1) if count else 0, custom)
    finally:
        reader.close()
    _write_atomic(meta, text, fsync=False)
    return {"bytes_cut": cut, "messages": int(count)}
