"""The bag writer on ``mcap``'s public writer: a clean close is indexed, and a bag whose
logger was killed with SIGKILL (no summary section, so indexed readers refuse it) gets its
summary and index rebuilt by ``clustersync analyze --repair``.
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from rosbags.rosbag2 import Reader

from clustersync import default_scenario
from clustersync.controllers import empty_diagnostics
from clustersync.hardware import bag as B

from conftest import bag_logging_child

CHILD = bag_logging_child(period=0.01, flush_period=0.5, yaw_step=0.1)  # 100 Hz


def mcap_file(bag: Path) -> Path:
    (f,) = bag.glob("*.mcap")
    return f


def linear_counts(f: Path) -> collections.Counter:
    """Messages per topic by a linear scan (no summary, no index used)."""
    with open(f, "rb") as fh:
        return collections.Counter(ch.topic for _, ch, _ in
                                   NonSeekingReader(fh).iter_messages())


def indexed_counts(f: Path) -> collections.Counter:
    """Messages per topic read through the chunk indexes (fails without them)."""
    with open(f, "rb") as fh:
        r = make_reader(fh)
        s = r.get_summary()
        assert s is not None and s.chunk_indexes and s.statistics is not None
        assert s.statistics.message_count == sum(s.statistics.channel_message_counts.values())
        got = collections.Counter(ch.topic for _, ch, _ in r.iter_messages())
        want = collections.Counter({s.channels[c].topic: k
                                    for c, k in s.statistics.channel_message_counts.items()})
        assert got == want
        return got


def rosbags_counts(bag: Path) -> tuple[collections.Counter, dict[str, int]]:
    with Reader(bag) as r:
        meta = {c.topic: c.msgcount for c in r.connections}
        return collections.Counter(c.topic for c, _, _ in r.messages()), meta


def kill_a_logger(bag: Path, tmp_path: Path, seconds: float = 1.2) -> None:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    p = subprocess.Popen([sys.executable, str(script), str(bag)], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "logging"
        time.sleep(seconds)
        os.kill(p.pid, signal.SIGKILL)
        assert p.wait(10) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()


def test_clean_close_writes_an_indexed_bag(tmp_path):
    bag = tmp_path / "bag"
    row = empty_diagnostics((), 3)
    with B.BagLogger(bag, default_scenario(), flush_period=0.1) as log:
        for k in range(50):
            log.internals(10_000_000 * k, row)
            log.pose(10_000_000 * k, 1, 0.0, 0.0, 0.5)
            if k % 10 == 0:
                log.flush()  # several chunks
    assert B.has_summary(bag)
    counts = indexed_counts(mcap_file(bag))
    assert counts == linear_counts(mcap_file(bag))
    assert counts[B.INTERNALS_TOPIC] == 50 and counts["/robot2/pose"] == 50
    with open(mcap_file(bag), "rb") as fh:
        s = make_reader(fh).get_summary()
    assert len(s.chunk_indexes) >= 5
    assert rosbags_counts(bag)[0] == counts


@pytest.mark.slow
def test_repair_rebuilds_the_summary_of_a_killed_bag(tmp_path):
    bag = tmp_path / "killed"
    kill_a_logger(bag, tmp_path)
    f = mcap_file(bag)
    with open(f, "rb") as fh:
        assert make_reader(fh).get_summary() is None  # what indexed readers refuse
    assert not B.has_summary(bag)
    before = linear_counts(f)
    steps = before[B.INTERNALS_TOPIC]
    assert steps >= 40  # 1.2 s at 100 Hz, flushed every 0.25 s
    assert rosbags_counts(bag)[0] == before

    info = B.repair_bag(bag)
    assert info == {"bytes_cut": 0, "messages": sum(before.values()), "reindexed": 1}
    assert B.has_summary(bag)
    assert indexed_counts(f) == linear_counts(f) == before
    got, meta = rosbags_counts(bag)
    assert got == before
    assert meta == {**dict.fromkeys(meta, 0), **before}  # metadata.yaml rewritten
    r = B.read_bag(bag)
    assert len(r.t) == steps
    assert list(r.diagnostics.c[0, :, 0]) == list(range(steps))
    # a second repair leaves the file as it is
    data = f.read_bytes()
    assert B.repair_bag(bag)["reindexed"] == 0
    assert f.read_bytes() == data


def test_repair_cuts_a_torn_write_and_indexes_the_rest(tmp_path):
    bag = tmp_path / "torn"
    log = B.BagLogger(bag, default_scenario(), flush_period=None)
    row = empty_diagnostics((), 3)
    for k in range(20):
        log.internals(20_000_000 * k, row)
        if k == 9:
            log.flush()
    f = mcap_file(bag)
    before = f.stat().st_size
    log.flush()
    with open(f, "r+b") as fh:  # the last flush written only in part
        fh.truncate(before + (f.stat().st_size - before) // 2)
    info = B.repair_bag(bag)
    assert info["bytes_cut"] > 0 and info["reindexed"] == 1
    counts = indexed_counts(f)
    assert counts[B.INTERNALS_TOPIC] == 10 and counts[B.SCENARIO_TOPIC] == 1
    assert rosbags_counts(bag)[0] == counts
