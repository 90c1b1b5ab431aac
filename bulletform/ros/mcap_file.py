"""An MCAP file that stays readable if the process dies: every flush ends it with a valid footer.

Records go unchunked into the data section (MCAP's record layout: opcode u8, length u64,
little-endian fields, strings and byte arrays prefixed by a u32 length). After each
:meth:`McapFile.flush` the file ends with ``DataEnd``, a ``Footer`` whose summary offset is 0
(readers then scan the data section, as ``rosbags`` and ``mcap`` both do) and the closing
magic, all written by one ``pwrite`` over the previous tail, so a process killed between flushes
leaves a file that opens with every flushed message. :meth:`McapFile.close` appends the summary
(schemas, channels, statistics and their offsets). Not safe against a power cut (no fsync).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
STATISTICS, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0E, 0x0F


def _string(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _footer(summary_start: int = 0, summary_offset_start: int = 0) -> bytes:
    return _record(FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, 0)) + MAGIC


_TAIL = _record(DATA_END, struct.pack("<I", 0)) + _footer()


class McapFile:
    """Write schemas, channels and messages (in time order) to ``path``, which must not exist."""

    def __init__(self, path: str | Path, profile: str = "ros2", library: str = "bulletform"):
        self.path = Path(path)
        # O_EXCL: an existing file is an error, never overwritten
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._end = 0  # where the tail (DataEnd, Footer, magic) begins
        self._pending: list[bytes] = [MAGIC, _record(HEADER, _string(profile) + _string(library))]
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._sequence = 0
        self.start_ns: int | None = None
        self.end_ns = 0
        self.flush()

    def add_schema(self, name: str, encoding: str, data: str) -> int:
        """A message type's definition (``encoding`` e.g. ``ros2msg``); returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        rec = _record(
            SCHEMA,
            struct.pack("<H", sid) + _string(name) + _string(encoding) + _string(data),
        )
        self._schemas.append(rec)
        self._pending.append(rec)
        return sid

    def add_channel(self, topic: str, schema_id: int, encoding: str, metadata: dict) -> int:
        """A topic of one schema (``encoding`` e.g. ``cdr``); returns its id (1, 2, ...)."""
        cid = len(self._channels) + 1
        pairs = b"".join(_string(k) + _string(v) for k, v in metadata.items())
        body = struct.pack("<HH", cid, schema_id) + _string(topic) + _string(encoding)
        rec = _record(CHANNEL, body + struct.pack("<I", len(pairs)) + pairs)
        self._channels.append(rec)
        self._pending.append(rec)
        self._counts[cid] = 0
        return cid

    def write(self, channel_id: int, time_ns: int, data: bytes | memoryview) -> None:
        """One message, logged and published at ``time_ns``; kept in memory until :meth:`flush`."""
        if time_ns < self.end_ns:
            raise ValueError(
                f"messages must come in time order: {time_ns} ns after {self.end_ns} ns"
            )
        self._pending.append(
            struct.pack(
                "<BQHIQQ", MESSAGE, 22 + len(data), channel_id, self._sequence, time_ns, time_ns
            )
        )
        self._pending.append(bytes(data))
        self._sequence += 1
        self._counts[channel_id] += 1
        self.start_ns = time_ns if self.start_ns is None else self.start_ns
        self.end_ns = time_ns

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    def counts(self) -> dict[int, int]:
        """Messages written per channel id."""
        return dict(self._counts)

    def flush(self) -> None:
        """Write what is pending, then a valid tail, over the old tail in one system call."""
        self._pwrite_all(b"".join(self._pending), _TAIL)
        self._pending = []

    def _pwrite_all(self, data: bytes, tail: bytes) -> None:
        buf = memoryview(data + tail)
        at = self._end
        while buf:  # pwrite may write less (e.g. a full disk raises OSError, not swallowed)
            n = os.pwrite(self._fd, buf, at)
            buf, at = buf[n:], at + n
        self._end += len(data)

    def close(self) -> None:
        """Flush, then replace the tail by DataEnd and the summary; the file is then complete."""
        if self._fd < 0:
            return
        data = b"".join(self._pending) + _record(DATA_END, struct.pack("<I", 0))
        self._pending = []
        summary_start = self._end + len(data)
        schemas, channels = b"".join(self._schemas), b"".join(self._channels)
        stats_counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._counts.items()))
        stats = _record(
            STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                self.message_count,
                len(self._schemas),
                len(self._channels),
                0,
                0,
                0,
                self.start_ns or 0,
                self.end_ns,
            )
            + struct.pack("<I", len(stats_counts))
            + stats_counts,
        )
        offsets, at = [], summary_start
        for op, group in ((SCHEMA, schemas), (CHANNEL, channels), (STATISTICS, stats)):
            if group:
                offsets.append(_record(SUMMARY_OFFSET, struct.pack("<BQQ", op, at, len(group))))
            at += len(group)
        summary = schemas + channels + stats
        tail = summary + b"".join(offsets) + _footer(summary_start, summary_start + len(summary))
        self._pwrite_all(data, tail)
        os.ftruncate(self._fd, self._end + len(tail))
        os.close(self._fd)
        self._fd = -1
