"""Bounded-cost checks of an uploaded ROS 2 bag file, made before rosbags reads any of it.

rosbags trusts the file it reads. It allocates what a record's length field declares (a buffered
read of that many bytes), inflates a chunk whatever it holds (its zstd and lz4 calls have no
output bound: the declared size is compared only afterwards), keeps every message of an open
chunk in a list, and parses a YAML QoS string per topic (ruamel, ~0.2 MB/s). A hostile upload of
a few kilobytes could so make the service allocate gigabytes or spend minutes. The checks here
look at nothing but offsets, lengths and counts, inflate with an output bound, and refuse the
file (:class:`~service.errors.LogFormatError`, HTTP 422, ``field="file"``, the message naming
the record and the cap) unless all of these hold:

MCAP storage (record layout: https://mcap.dev/spec):

* every record's declared length fits in what is left of its container (the file, or the
  chunk it sits in); the footer sits where the spec puts it and the summary starts on a record;
  no chunk is nested in a chunk;
* header, schema, channel, index, statistics and summary-offset records (the ones rosbags
  parses) are at most :data:`MAX_META_RECORD_BYTES` each;
* every chunk uses a compression rosbags knows ("", lz4, zstd), the declared uncompressed sizes
  of all chunks add up to at most ``max_decompressed_bytes``, and each chunk inflates to exactly
  its declared size. It is inflated with an output bound of declared + 1 bytes, so a
  decompression bomb stops there, one chunk at a time;
* every chunk index (rosbags locates and sizes chunks through them) matches a chunk record in
  offset, length, compression and both sizes, at most one index per chunk;
* message records, counted in the file (the statistics record's counts are declarations, not
  counts), are at most ``max_messages`` over all topics; other records at most
  :data:`MAX_OTHER_RECORDS`; distinct channels at most :data:`MAX_TOPICS`, their QoS metadata at
  most :data:`MAX_QOS_BYTES` together.

sqlite3 storage (nothing is compressed; every value is stored in the file):

* SQLite's own ``PRAGMA quick_check`` passes, on a connection whose longest value is limited to
  the file's size (``SQLITE_LIMIT_LENGTH``): b-tree pages and overflow chains are checked
  against the payload sizes the rows declare, so no row can declare more than the file holds;
* the ``topics`` and ``message_definitions`` tables hold at most :data:`MAX_TOPICS` rows (rosbags
  pairs them up in a nested loop) and their QoS strings at most :data:`MAX_QOS_BYTES`;
* the messages, counted with SQL, are at most ``max_messages``.

Both return the counted messages per topic, which the reader checks against the sample cap for
the topics it picked. What passes bounds rosbags' working set by about
``max_decompressed_bytes`` of inflated chunks plus ~150 bytes per message of the chosen topics
(``max_messages`` of them at most), and its parsing time by the record and YAML caps.

Service-state layer: bytes (MCAP) or a private temporary file (sqlite3) in; no fastapi or
pydantic.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import apsw
import lz4.frame  # type: ignore[import-untyped]  # python-lz4 ships no type information

from service.errors import LogFormatError

if sys.version_info >= (3, 14):  # pragma: no cover - the standard library from 3.14 on
    from compression import zstd
else:
    from backports import zstd

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: header, schema, channel, message index excluded: records rosbags parses, each at most this
MAX_META_RECORD_BYTES = 1 << 20
#: records other than messages (schemas, channels, chunks, indexes, metadata, attachments); a
#: 64 MiB bag of 1 MiB chunks with 100 topics has ~13,000
MAX_OTHER_RECORDS = 200_000
#: distinct topics (MCAP channels, sqlite3 topic rows); rosbags parses a YAML string for each
#: (~1.3 ms) and, for sqlite3, pairs topics with message definitions in a nested loop
MAX_TOPICS = 1024
#: QoS YAML of all topics together; ruamel parses ~0.2 MB/s, so this is ~2.5 s at most. The
#: rosbag2 default profile is ~300 bytes a topic, and rosbags' MCAP files carry it twice
#: (in the chunk and in the summary).
MAX_QOS_BYTES = 512 * 1024
#: chunk compressions rosbags reads
COMPRESSIONS = ("", "lz4", "zstd")

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")  # opcode, content length
_OP_NAMES = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message",
             0x06: "chunk", 0x07: "message index", 0x08: "chunk index", 0x09: "attachment",
             0x0A: "attachment index", 0x0B: "statistics", 0x0C: "metadata",
             0x0D: "metadata index", 0x0E: "summary offset", 0x0F: "data end"}
_OP_FOOTER, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_CHUNK_INDEX = 0x02, 0x04, 0x05, 0x06, 0x08
#: records rosbags parses field by field (the others it skips by their length)
_META_OPS = frozenset({0x01, 0x02, 0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D, 0x0E, 0x0F})
#: a message record holds channel id, sequence, log time and publish time before its data
_MESSAGE_HEAD = 22


@dataclass(frozen=True)
class BagLimits:
    """The caps a bag is checked against (the service's settings; see docs/security.md).

    Attributes:
        max_samples: most messages on any one chosen topic, and samples after resampling
            (``max_samples_per_log``).
        max_messages: most messages in the whole bag, all topics (``max_bag_messages``).
        max_decompressed_bytes: most bytes the chunks of an MCAP bag may inflate to, all
            together (``max_bag_decompressed_bytes``).
    """

    max_samples: int
    max_messages: int
    max_decompressed_bytes: int


@dataclass
class BagCensus:
    """What the checks counted (never what the file declares)."""

    #: topic -> message records on it
    messages: dict[str, int] = field(default_factory=dict)
    #: message records in the whole bag
    total_messages: int = 0
    #: bytes the chunks inflated to (MCAP; 0 for sqlite3)
    inflated_bytes: int = 0


def _refuse(message: str) -> LogFormatError:
    # one line: SQLite's verdicts come with newlines
    return LogFormatError(f"refused ROS 2 bag: {' '.join(message.split())}", field="file")


def _size(n: int) -> str:
    """``n`` bytes in words (``1.5 GiB``)."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.4g} {unit}"
    return f"{n} bytes"


# --------------------------------------------------------------------------- MCAP


@dataclass(frozen=True)
class _Chunk:
    length: int  # content length of the chunk record
    compression: str
    compressed_size: int
    uncompressed_size: int


class _McapScan:
    """One pass over an MCAP file's records (and over each chunk's records, inflated)."""

    def __init__(self, data: bytes, limits: BagLimits) -> None:
        self.data = memoryview(data)
        self.limits = limits
        self.census = BagCensus()
        self.per_channel: dict[int, int] = {}
        #: channel id -> (topic, metadata bytes), from the summary section and from the rest
        self.channels: tuple[dict[int, tuple[str, int]], dict[int, tuple[str, int]]] = ({}, {})
        self.others = 0
        self.declared_inflated = 0
        self.chunks: dict[int, _Chunk] = {}
        self.indexes: list[tuple[int, int, str, int, int]] = []
        self.starts: set[int] = set()

    # ---- primitives, each bounds-checked against the end of its container
    def _record(self, buf: memoryview, pos: int, end: int, where: str) -> tuple[int, int]:
        """(opcode, content length) of the record at ``pos``; its content fits before ``end``."""
        if pos + _RECORD.size > end:
            raise _refuse(f"truncated record at byte {pos} of {where}")
        op, length = _RECORD.unpack_from(buf, pos)
        left = end - pos - _RECORD.size
        if length > left:
            name = _OP_NAMES.get(op, f"opcode 0x{op:02x}")
            raise _refuse(f"the {name} record at byte {pos} of {where} declares {_size(length)} "
                          f"({length} bytes); only {left} bytes remain")
        return op, length

    def _int(self, s: struct.Struct, buf: memoryview, at: int, end: int, what: str) -> int:
        if at + s.size > end:
            raise _refuse(f"{what} at byte {at} runs past its record")
        value: int = s.unpack_from(buf, at)[0]
        return value

    def _string(self, buf: memoryview, at: int, end: int, what: str) -> tuple[str, int]:
        """A u32-length-prefixed UTF-8 string and the offset after it."""
        n = self._int(_U32, buf, at, end, what)
        if at + 4 + n > end:
            raise _refuse(f"{what} at byte {at} declares {_size(n)}, past the end of its record")
        try:
            return bytes(buf[at + 4:at + 4 + n]).decode(), at + 4 + n
        except UnicodeDecodeError:
            raise _refuse(f"{what} at byte {at} is not UTF-8") from None

    # ---- the walk
    def run(self, summary_start: int, footer_at: int) -> None:
        pos = len(MCAP_MAGIC)
        while pos < footer_at:
            op, length = self._record(self.data, pos, footer_at, "the file")
            self.starts.add(pos)
            in_summary = bool(summary_start) and pos >= summary_start
            self._visit(self.data, op, pos, length, "the file", in_summary)
            pos += _RECORD.size + length

    def _visit(self, buf: memoryview, op: int, pos: int, length: int, where: str,
               in_summary: bool) -> None:
        body, end = pos + _RECORD.size, pos + _RECORD.size + length
        if op == _OP_MESSAGE:
            self._message(buf, body, end, where)
            return
        self.others += 1
        if self.others > MAX_OTHER_RECORDS:
            raise _refuse(f"more than {MAX_OTHER_RECORDS} records besides messages")
        if op in _META_OPS and length > MAX_META_RECORD_BYTES:
            raise _refuse(f"the {_OP_NAMES[op]} record at byte {pos} of {where} is "
                          f"{_size(length)}; at most {_size(MAX_META_RECORD_BYTES)}")
        if op == _OP_CHANNEL:
            self._channel(buf, body, end, in_summary)
        elif op == _OP_CHUNK:
            if buf is not self.data:
                raise _refuse(f"a chunk nested in the chunk record at byte {pos}")
            self._chunk(pos, body, end)
        elif op == _OP_CHUNK_INDEX:
            self._chunk_index(buf, body, end)

    def _message(self, buf: memoryview, body: int, end: int, where: str) -> None:
        if end - body < _MESSAGE_HEAD:
            raise _refuse(f"a message record at byte {body - _RECORD.size} of {where} is "
                          f"{end - body} bytes, shorter than a message header")
        channel = _U16.unpack_from(buf, body)[0]
        self.per_channel[channel] = self.per_channel.get(channel, 0) + 1
        self.census.total_messages += 1
        if self.census.total_messages > self.limits.max_messages:
            raise _refuse(f"the bag holds more than {self.limits.max_messages} messages "
                          "(all topics together); at most that many are accepted")

    def _channel(self, buf: memoryview, body: int, end: int, in_summary: bool) -> None:
        channel = self._int(_U16, buf, body, end, "a channel id")
        topic, at = self._string(buf, body + 4, end, "a channel's topic")
        _, at = self._string(buf, at, end, "a channel's message encoding")
        meta = self._int(_U32, buf, at, end, "a channel's metadata")
        if at + 4 + meta > end:
            raise _refuse(f"a channel's metadata at byte {at} runs past its record")
        seen = self.channels[0 if in_summary else 1]
        seen.setdefault(channel, (topic, meta))  # rosbags parses the first of each id
        if len(seen) > MAX_TOPICS:
            raise _refuse(f"more than {MAX_TOPICS} channels")

    def topics(self) -> dict[int, str]:
        """Channel id -> topic (the summary's name wins); the QoS YAML rosbags may parse (the
        metadata of the first channel record of each id, in the summary and, when it scans the
        data section too, there) checked against its cap."""
        summary, data = self.channels
        qos = sum(meta for _, meta in summary.values()) + sum(meta for _, meta in data.values())
        if qos > MAX_QOS_BYTES:
            raise _refuse(f"the channels' metadata (QoS YAML) is {_size(qos)}; at most "
                          f"{_size(MAX_QOS_BYTES)}")
        return {channel: topic for channel, (topic, _) in {**data, **summary}.items()}

    def _chunk(self, pos: int, body: int, end: int) -> None:
        d = self.data
        # message start/end time (16 bytes), uncompressed size, uncompressed CRC
        size = self._int(_U64, d, body + 16, end, "a chunk's uncompressed size")
        compression, at = self._string(d, body + 28, end, "a chunk's compression")
        if compression not in COMPRESSIONS:
            raise _refuse(f"the chunk at byte {pos} uses compression {compression!r}; "
                          f"rosbags reads {', '.join(repr(c) for c in COMPRESSIONS)}")
        compressed = self._int(_U64, d, at, end, "a chunk's compressed size")
        if compressed != end - at - 8:
            raise _refuse(f"the chunk at byte {pos} declares {_size(compressed)} of records; "
                          f"its record holds {end - at - 8} bytes")
        self.declared_inflated += size
        if self.declared_inflated > self.limits.max_decompressed_bytes:
            raise _refuse(f"its chunks inflate to more than "
                          f"{_size(self.limits.max_decompressed_bytes)} (the chunk at byte "
                          f"{pos} declares {_size(size)}); at most "
                          f"{_size(self.limits.max_decompressed_bytes)} are accepted")
        self.chunks[pos] = _Chunk(end - body, compression, compressed, size)
        raw = memoryview(_inflate(d[at + 8:end], compression, size, pos))
        self.census.inflated_bytes += len(raw)
        where = f"the chunk at byte {pos}"
        p = 0
        while p < len(raw):
            op, length = self._record(raw, p, len(raw), where)
            self._visit(raw, op, p, length, where, in_summary=False)
            p += _RECORD.size + length

    def _chunk_index(self, buf: memoryview, body: int, end: int) -> None:
        start = self._int(_U64, buf, body + 16, end, "a chunk index's chunk offset")
        length = self._int(_U64, buf, body + 24, end, "a chunk index's chunk length")
        offsets = self._int(_U32, buf, body + 32, end, "a chunk index's message index offsets")
        at = body + 36 + offsets + 8  # the offsets, then the message index length
        if at > end:
            raise _refuse(f"a chunk index at byte {body - _RECORD.size} runs past its record")
        compression, at = self._string(buf, at, end, "a chunk index's compression")
        compressed = self._int(_U64, buf, at, end, "a chunk index's compressed size")
        size = self._int(_U64, buf, at + 8, end, "a chunk index's uncompressed size")
        self.indexes.append((start, length, compression, compressed, size))

    def check_indexes(self) -> None:
        seen: set[int] = set()
        for start, length, compression, compressed, size in self.indexes:
            chunk = self.chunks.get(start)
            if start in seen or chunk is None or (
                    length, compression, compressed, size) != (
                    _RECORD.size + chunk.length, chunk.compression, chunk.compressed_size,
                    chunk.uncompressed_size):
                raise _refuse(f"a chunk index (chunk at byte {start}, {_size(compressed)} "
                              f"compressed, {_size(size)} inflated) does not match a chunk "
                              "record of the file")
            seen.add(start)


def _inflate(data: memoryview, compression: str, size: int, pos: int) -> bytes:
    """The chunk's records, inflated with an output bound: never more than ``size + 1`` bytes
    are produced, whatever the compressed data holds (zstd and lz4 frames, concatenated)."""
    if compression == "":
        return bytes(data)  # the walk checked its length against the record already
    # both decompressors: decompress(data, max_length), eof, unused_data
    new: Callable[[], Any] = (
        zstd.ZstdDecompressor if compression == "zstd" else lz4.frame.LZ4FrameDecompressor)
    parts: list[bytes] = []
    produced = 0
    rest = bytes(data)
    try:
        while rest:
            d = new()
            out = d.decompress(rest, max_length=size - produced + 1)
            produced += len(out)
            if produced > size:
                raise _refuse(f"the chunk at byte {pos} inflates to more than the "
                              f"{_size(size)} it declares (a decompression bomb?)")
            parts.append(out)
            if not d.eof:
                raise _refuse(f"the chunk at byte {pos} ends inside a {compression} frame")
            rest = d.unused_data
    except LogFormatError:
        raise
    except Exception as exc:  # zstd.ZstdError, lz4's RuntimeError on corrupt frames
        raise _refuse(f"the chunk at byte {pos} is not valid {compression} data "
                      f"({str(exc)[:120]})") from None
    if produced != size:
        raise _refuse(f"the chunk at byte {pos} inflates to {produced} bytes but declares "
                      f"{size}")
    return parts[0] if len(parts) == 1 else b"".join(parts)  # one frame: no copy


def check_mcap(data: bytes, limits: BagLimits) -> BagCensus:
    """Walk an MCAP file's records and chunks against ``limits`` (see the module doc)."""
    # magic, header record, footer record (20 bytes), magic
    footer_at = len(data) - len(MCAP_MAGIC) - _RECORD.size - 20
    if (footer_at < len(MCAP_MAGIC) or not data.startswith(MCAP_MAGIC)
            or not data.endswith(MCAP_MAGIC)):
        raise _refuse("not a complete MCAP file (its magic bytes are missing at the start or "
                      "the end: truncated?)")
    op, length = _RECORD.unpack_from(data, footer_at)
    if (op, length) != (_OP_FOOTER, 20):
        raise _refuse("the MCAP footer is not at the end of the file")
    summary_start = _U64.unpack_from(data, footer_at + _RECORD.size)[0]
    scan = _McapScan(data, limits)
    scan.run(summary_start, footer_at)
    if summary_start and summary_start not in scan.starts:
        raise _refuse(f"the footer's summary offset {summary_start} is not the start of a "
                      "record")
    scan.check_indexes()
    census = scan.census
    topics = scan.topics()
    for channel, n in scan.per_channel.items():
        topic = topics.get(channel, f"(channel {channel})")
        census.messages[topic] = census.messages.get(topic, 0) + n
    return census


# --------------------------------------------------------------------------- sqlite3


def check_sqlite3(path: Path, limits: BagLimits) -> BagCensus:
    """Check a rosbag2 sqlite3 database file against ``limits`` (see the module doc)."""
    size = path.stat().st_size
    try:
        conn = apsw.Connection(f"file:{path}?immutable=1",
                               flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI)
    except apsw.Error as exc:
        raise _refuse(f"unreadable sqlite3 database ({str(exc)[:120]})") from None
    try:
        # nothing stored in the file can be longer than the file: a row declaring more is
        # refused by SQLite (SQLITE_TOOBIG) instead of allocated
        conn.limit(apsw.SQLITE_LIMIT_LENGTH, max(size, 1024))
        return _sqlite_census(conn, limits)
    except apsw.Error as exc:
        raise _refuse(f"unreadable sqlite3 database ({str(exc)[:120]})") from None
    finally:
        conn.close()


def _one(conn: apsw.Connection, sql: str) -> object:
    row = conn.execute(sql).fetchone()
    return None if row is None else row[0]


def _sqlite_census(conn: apsw.Connection, limits: BagLimits) -> BagCensus:
    verdict = _one(conn, "PRAGMA quick_check(1)")
    if verdict != "ok":
        raise _refuse(f"corrupt sqlite3 database: {str(verdict)[:200]}")
    tables = {str(r[0]) for r in conn.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not {"messages", "topics"} <= tables:
        raise _refuse("the sqlite3 database has no rosbag2 'messages' and 'topics' tables")
    for table in ("topics", "message_definitions"):
        rows = _one(conn, f"SELECT count(*) FROM {table}") if table in tables else 0
        if isinstance(rows, int) and rows > MAX_TOPICS:
            raise _refuse(f"the {table} table has {rows} rows; at most {MAX_TOPICS}")
    columns = {str(r[1]) for r in conn.execute("PRAGMA table_info(topics)")}
    if "offered_qos_profiles" in columns:
        qos = _one(conn, "SELECT total(length(CAST(offered_qos_profiles AS BLOB))) FROM topics")
        if isinstance(qos, float) and qos > MAX_QOS_BYTES:
            raise _refuse(f"the topics' QoS YAML is {_size(int(qos))}; at most "
                          f"{_size(MAX_QOS_BYTES)}")
    census = BagCensus()
    total = _one(conn, "SELECT count(*) FROM messages")
    census.total_messages = total if isinstance(total, int) else 0
    if census.total_messages > limits.max_messages:
        raise _refuse(f"the bag holds {census.total_messages} messages (all topics together); "
                      f"at most {limits.max_messages} are accepted")
    for name, n in conn.execute(
            "SELECT topics.name, count(messages.id) FROM topics "
            "JOIN messages ON messages.topic_id = topics.id GROUP BY topics.id"):
        census.messages[str(name)] = census.messages.get(str(name), 0) + int(n)
    return census
