"""service/bag_guard.py: bags written by rosbags, then tampered with the mcap library's record
writers (tests.helpers.mcap_file) or by SQLite, are refused before anything large is allocated.

Each hostile case runs the guard under ``tracemalloc``: what it allocates is bounded by the
caps, never by what the file declares (a 1 GiB bomb is refused having traced a few MiB).
"""

from __future__ import annotations

import dataclasses
import struct
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service import bag_guard
from service.bag_guard import BagCensus, BagLimits, check_mcap, check_sqlite3
from service.bags import BagTopics, parse_bag
from service.errors import LogFormatError
from tests.helpers import (
    bag_bytes,
    mcap_channel_id,
    mcap_file,
    mcap_records,
    sqlite_with_messages,
    synthetic_trajectory,
    tiny_messages_chunk,
    with_first_chunk,
    zeros_compressed,
)

MiB = 1 << 20
#: the settings' defaults (service/core/config.py)
LIMITS = BagLimits(max_samples=2_000_000, max_messages=1_000_000,
                   max_decompressed_bytes=256 * MiB)
#: what the guard may trace while refusing a hostile file of a few MiB at most
TRACE_BUDGET = 24 * MiB


@pytest.fixture(scope="module")
def mcap(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return bag_bytes(synthetic_trajectory(1, duration=10.0), tmp_path_factory.mktemp("bag"))


@pytest.fixture(scope="module")
def sqlite(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return bag_bytes(synthetic_trajectory(1, duration=10.0), tmp_path_factory.mktemp("bag"),
                     storage="sqlite3")


def refused(data: bytes, limits: BagLimits = LIMITS) -> str:
    """The guard's message for ``data``, checked to be a ``file`` error raised within
    :data:`TRACE_BUDGET` of traced allocations."""
    tracemalloc.start()
    try:
        with pytest.raises(LogFormatError) as e:
            check_mcap(data, limits)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert e.value.field == "file"
    assert peak < TRACE_BUDGET, f"traced {peak / MiB:.0f} MiB before refusing"
    return e.value.message


def test_an_honest_bag_passes_and_is_counted_not_declared(mcap: bytes, tmp_path: Path) -> None:
    assert mcap_file(mcap_records(mcap)) == mcap  # the tampering tool changes nothing by itself
    census = check_mcap(mcap, LIMITS)
    assert census.messages == {"/odom": 501, "/cmd_vel": 501, "/gait_phase": 501}
    assert census.total_messages == 1503 and census.inflated_bytes > 0
    db = bag_bytes(synthetic_trajectory(1, duration=10.0), tmp_path, storage="sqlite3")
    path = tmp_path / "x.db3"
    path.write_bytes(db)
    assert check_sqlite3(path, LIMITS).messages == census.messages


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
@pytest.mark.parametrize("declared", ["honest", "lying"])
def test_a_decompression_bomb_is_refused(mcap: bytes, compression: str, declared: str) -> None:
    """1 GiB of zeros (valid chunk content) in a chunk of 33 KB (zstd) or 4.4 MB (lz4): an
    honest declared size is over the cap before anything is inflated; a lying one (the
    original chunk's) stops the bounded inflate one byte past it."""
    bomb = zeros_compressed(compression, 1 << 30)
    data = with_first_chunk(mcap, lambda c: dataclasses.replace(
        c, compression=compression, data=bomb, uncompressed_crc=0,
        uncompressed_size=(1 << 30) if declared == "honest" else c.uncompressed_size))
    assert len(data) < 5 * MiB
    msg = refused(data)
    if declared == "honest":
        assert "declares 1 GiB" in msg and "at most 256 MiB" in msg
    else:
        assert "inflates to more than" in msg and "decompression bomb" in msg


def _patch_u64(data: bytes, at: int, value: int) -> bytes:
    out = bytearray(data)
    struct.pack_into("<Q", out, at, value)
    return bytes(out)


def test_huge_declared_lengths_are_refused_before_reading(mcap: bytes) -> None:
    # the header record (byte 8, its length at 9) declaring 1 TiB
    assert "the header record at byte 8 of the file declares 1024 GiB" in refused(
        _patch_u64(mcap, 9, 1 << 40))
    # a message record inside the (uncompressed) first chunk declaring 1 TiB
    def long_message(c: Any) -> Any:
        raw, p = bytearray(c.data), 0
        while raw[p] != 0x05:
            p += 9 + int.from_bytes(raw[p + 1:p + 9], "little")
        struct.pack_into("<Q", raw, p + 1, 1 << 40)
        return dataclasses.replace(c, data=bytes(raw))

    msg = refused(with_first_chunk(mcap, long_message))
    assert "the message record at byte" in msg and "of the chunk at byte" in msg
    assert "declares 1024 GiB" in msg
    # the chunk index rosbags reads the chunk through, claiming 1.5 GB of compressed data
    msg = refused(with_first_chunk(mcap, lambda c: c, sync_index=False, index=lambda i: (
        dataclasses.replace(i, compressed_size=1_500_000_000))))
    assert "a chunk index" in msg and "1.397 GiB compressed" in msg and "does not match" in msg
    # a chunk declaring 1 TiB inflated (its index agreeing)
    msg = refused(with_first_chunk(mcap, lambda c: dataclasses.replace(
        c, uncompressed_size=1 << 40)))
    assert "declares 1024 GiB" in msg and "at most 256 MiB" in msg


def test_millions_of_tiny_messages_are_counted_in_the_file(mcap: bytes) -> None:
    """3 million empty messages on /odom in one zstd chunk of ~10 KB (93 MB inflated, under
    the inflate cap); the statistics record still declares 501."""
    odom = mcap_channel_id(mcap, "/odom")
    data = with_first_chunk(mcap, lambda c: tiny_messages_chunk(c, odom, 3_000_000))
    assert len(data) < MiB
    with pytest.raises(LogFormatError) as e:
        check_mcap(data, LIMITS)
    assert e.value.field == "file"
    assert "more than 1000000 messages (all topics together)" in e.value.message
    # under the total cap, the topic's count (counted, not the declared 501) meets the
    # per-topic sample cap, on the topic's field
    few = with_first_chunk(mcap, lambda c: tiny_messages_chunk(c, odom, 5000))
    with pytest.raises(LogFormatError) as e:
        parse_bag(few, BagTopics(), dataclasses.replace(LIMITS, max_samples=4000))
    assert e.value.field == "odom_topic" and "has 5000 messages; at most 4000" in e.value.message


@pytest.mark.parametrize("case", ["nested", "compression", "summary", "index", "truncated"])
def test_malformed_structure_is_refused(mcap: bytes, case: str) -> None:
    from mcap.records import Chunk, ChunkIndex

    records = mcap_records(mcap)
    first = next(i for i, r in enumerate(records) if isinstance(r, Chunk))
    data: bytes
    if case == "nested":  # a chunk record inside a chunk
        inner = mcap_file([records[first]])[8:-37]  # the chunk record alone (no footer)
        records[first] = dataclasses.replace(
            records[first], data=records[first].data + inner,
            uncompressed_size=records[first].uncompressed_size + len(inner))
        data, want = mcap_file(records), "a chunk nested in"
    elif case == "compression":
        records[first] = dataclasses.replace(records[first], compression="bz2")
        data, want = mcap_file(records), "uses compression 'bz2'"
    elif case == "summary":  # the footer's summary offset in the middle of a record
        data, want = _patch_u64(mcap, len(mcap) - 8 - 20, 12), "is not the start of a record"
    elif case == "index":  # two indexes of the same chunk
        i = next(i for i, r in enumerate(records) if isinstance(r, ChunkIndex))
        data, want = mcap_file([*records[:i + 1], records[i], *records[i + 1:]]), "does not match"
    else:
        data, want = mcap[: len(mcap) // 2], "not a complete MCAP file"
    assert want in refused(data)


@pytest.mark.parametrize(("cap", "value", "want"), [
    ("MAX_TOPICS", 2, "more than 2 channels"),
    ("MAX_QOS_BYTES", 100, "QoS YAML"),
    ("MAX_OTHER_RECORDS", 10, "more than 10 records besides messages"),
    ("MAX_META_RECORD_BYTES", 64, "record at byte"),
])
def test_format_caps(mcap: bytes, monkeypatch: pytest.MonkeyPatch, cap: str, value: int,
                     want: str) -> None:
    """The caps on what rosbags parses record by record (the bag has 3 topics)."""
    monkeypatch.setattr(bag_guard, cap, value)
    assert want in refused(mcap)


def _sqlite_census(data: bytes, tmp: Path, limits: BagLimits = LIMITS) -> BagCensus:
    path = tmp / "check.db3"
    path.write_bytes(data)
    return check_sqlite3(path, limits)


def _sqlite_refused(data: bytes, tmp: Path, limits: BagLimits = LIMITS) -> str:
    with pytest.raises(LogFormatError) as e:
        _sqlite_census(data, tmp, limits)
    assert e.value.field == "file"
    return e.value.message


def test_sqlite_messages_are_counted(sqlite: bytes, tmp_path: Path) -> None:
    data = sqlite_with_messages(sqlite, tmp_path, "/odom", 5000)
    census = _sqlite_census(data, tmp_path)
    assert census.messages["/odom"] == 5501 and census.total_messages == 6503
    msg = _sqlite_refused(data, tmp_path, dataclasses.replace(LIMITS, max_messages=6000))
    assert "holds 6503 messages (all topics together); at most 6000" in msg


def test_a_sqlite_row_declaring_more_than_it_holds_is_refused(sqlite: bytes,
                                                              tmp_path: Path) -> None:
    """A 100 kB message whose record header is patched to declare a 1 MB blob (its cell and
    overflow pages unchanged): SQLite's own checks name the corruption."""
    import sqlite3

    path = tmp_path / "big.db3"
    path.write_bytes(sqlite)
    blob = bytes(range(256)) * 400
    with sqlite3.connect(path) as con:
        con.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (1, 0, ?)", (blob,))
    con.close()
    raw = bytearray(path.read_bytes())
    at = raw.find(blob[:64])
    serial = _varint(len(blob) * 2 + 12)  # the record header's serial type of the blob
    j = raw.rfind(serial, at - 40, at)
    assert j > 0
    raw[j:j + 3] = _varint(1_048_569 * 2 + 12)  # 1 MB, the same 3-byte varint length
    assert "corrupt sqlite3 database" in _sqlite_refused(bytes(raw), tmp_path)


def _varint(v: int) -> bytes:
    """SQLite's big-endian base-128 varint (values below 2**56)."""
    groups = []
    while True:
        groups.append(v & 0x7F)
        v >>= 7
        if not v:
            break
    groups.reverse()
    return bytes([g | 0x80 for g in groups[:-1]] + [groups[-1]])


@pytest.mark.parametrize(("cap", "value", "want"), [
    ("MAX_TOPICS", 2, "the topics table has 3 rows; at most 2"),
    ("MAX_QOS_BYTES", 4, "QoS YAML"),  # rosbags writes "[]" for each of the 3 topics
])
def test_sqlite_format_caps(sqlite: bytes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                            cap: str, value: int, want: str) -> None:
    monkeypatch.setattr(bag_guard, cap, value)
    assert want in _sqlite_refused(sqlite, tmp_path)


def test_not_a_database(tmp_path: Path) -> None:
    data = b"SQLite format 3\x00" + bytes(np.arange(2000, dtype=np.uint8))
    assert "sqlite3 database" in _sqlite_refused(data, tmp_path)
