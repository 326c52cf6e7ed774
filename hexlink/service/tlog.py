"""Standard MAVLink telemetry logs (``.tlog``): write every frame of both links, read them back.

A ``.tlog`` is a plain sequence of records, each an 8-byte big-endian count of microseconds
since the Unix epoch followed by one raw MAVLink frame (v1 or v2, signed or not). pymavlink's
``mavlogdump.py``, MAVExplorer, MAVProxy and QGroundControl read it as is.

The daemon opens one :class:`TlogWriter` for the flight and calls :meth:`TlogWriter.write`
with every frame it receives (``msg.get_msgbuf()`` of each decoded message) and every frame
it sends (the bytes from ``Codec.encode``), on both links. One record holds one frame: never
write a whole datagram that may carry several.

:func:`read_tlog` reads a file back without ``mavutil`` (each frame is parsed on its own,
a truncated last record — a crash mid-write — is tolerated, junk is skipped).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO

from hexlink.link.codec import Codec, dialect

_TS = struct.Struct(">Q")
#: Flush the file at least this often (in the records' own time) so a crash loses little.
FLUSH_INTERVAL_US = 1_000_000
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
#: Timestamps outside [2000-01-01, 2100-01-01) mark a record boundary as wrong.
_TS_MIN_US = 946_684_800_000_000
_TS_MAX_US = 4_102_444_800_000_000


class TlogError(ValueError):
    """A file is not a .tlog (no valid first record)."""


def expand_log_path(path: str | Path, now: datetime | None = None) -> Path:
    """``path`` with ``{utc}`` replaced by the UTC time as ``20250131T120000Z``.

    Lets a config say ``tlog_path = "/var/log/hexlink/flight-{utc}.tlog"`` so a restarted
    daemon never writes over the log of the flight before it.
    """
    now = now or datetime.now(timezone.utc)
    return Path(str(path).replace("{utc}", now.astimezone(timezone.utc).strftime("%Y%m%dT%H%M%SZ")))


def now_us() -> int:
    """Microseconds since the Unix epoch (the .tlog clock)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Context manager writing ``.tlog`` records to ``path`` (parents created).

    ``append=True`` (the default) adds to an existing file — a concatenation of tlogs is a
    valid tlog — so a restart never destroys a log. Buffered; flushed every
    :data:`FLUSH_INTERVAL_US` of record time and on close. Not thread-safe: call from the
    daemon's loop.
    """

    def __init__(self, path: str | Path, *, append: bool = True, buffer_bytes: int = 64 * 1024):
        self.path = Path(path)
        self.append = append
        self.buffer_bytes = buffer_bytes
        self.records = 0
        self._f: BinaryIO | None = None
        self._last_flush_us = 0

    def __enter__(self) -> "TlogWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab" if self.append else "wb", buffering=self.buffer_bytes)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, frame: bytes | bytearray | memoryview, t_us: int | None = None) -> None:
        """One record: ``t_us`` (µs since the Unix epoch; now when None), then the frame bytes."""
        f = self._f
        if f is None:
            raise ValueError("TlogWriter is not open (use it as a context manager)")
        if t_us is None:
            t_us = time.time_ns() // 1000
        f.write(_TS.pack(t_us))
        f.write(frame)
        self.records += 1
        if t_us - self._last_flush_us >= FLUSH_INTERVAL_US:
            f.flush()
            self._last_flush_us = t_us

    def write_message(self, msg: dialect.MAVLink_message, t_us: int | None = None) -> None:
        """Record a decoded or packed message by its raw frame (``msg.get_msgbuf()``)."""
        self.write(bytes(msg.get_msgbuf()), t_us)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            finally:
                self._f = None


def _frame_len(data: bytes, i: int) -> int:
    """Length of the frame starting at ``data[i]`` from its header, or 0 if no magic byte there."""
    magic = data[i]
    if magic == _MAGIC_V2 and i + 3 <= len(data):
        return 10 + data[i + 1] + 2 + (13 if data[i + 2] & 0x01 else 0)
    if magic == _MAGIC_V1 and i + 2 <= len(data):
        return 6 + data[i + 1] + 2
    return 0


@dataclass
class TlogStats:
    records: int = 0
    skipped_bytes: int = 0
    truncated_tail: bool = False


def iter_tlog(data: bytes, stats: TlogStats | None = None) -> Iterator[tuple[int, dialect.MAVLink_message]]:
    """``(t_us, message)`` for every valid record of a tlog held in memory.

    A bad record (implausible timestamp, no magic byte, bad CRC) makes the scan move on one
    byte at a time until records parse again; the skipped bytes are counted in ``stats``.
    """
    stats = stats if stats is not None else TlogStats()
    codec = Codec(0, 0)
    n = len(data)
    i = 0
    while i + 8 < n:
        (t_us,) = _TS.unpack_from(data, i)
        flen = _frame_len(data, i + 8) if _TS_MIN_US <= t_us < _TS_MAX_US else 0
        if flen:
            if i + 8 + flen > n:
                stats.truncated_tail = True
                stats.skipped_bytes += n - i
                return
            unknown = codec.stats.unknown
            msgs = codec.decode(data[i + 8 : i + 8 + flen])
            if codec.stats.unknown != unknown:  # a valid frame of a message id we do not know
                stats.records += 1
                i += 8 + flen
                continue
            if len(msgs) == 1:
                msg = msgs[0]
                msg._timestamp = t_us / 1e6
                stats.records += 1
                yield t_us, msg
                i += 8 + flen
                continue
        stats.skipped_bytes += 1
        i += 1
    stats.skipped_bytes += n - i if i < n else 0


def read_tlog(path: str | Path, stats: TlogStats | None = None) -> list[tuple[int, dialect.MAVLink_message]]:
    """Every valid ``(t_us, message)`` record of a ``.tlog`` file; :class:`TlogError` if it holds none."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TlogError(f"{p}: cannot read: {exc.strerror or exc}") from None
    out = list(iter_tlog(data, stats))
    if not out:
        raise TlogError(f"{p}: not a .tlog (no valid MAVLink record)")
    return out


def looks_like_tlog(path: str | Path) -> bool:
    """True when the file's first record is a plausible timestamp followed by a MAVLink frame."""
    try:
        with open(path, "rb") as f:
            head = f.read(8 + 280)
    except OSError:
        return False
    if len(head) < 8 + 8:
        return False
    (t_us,) = _TS.unpack_from(head, 0)
    return _TS_MIN_US <= t_us < _TS_MAX_US and _frame_len(head, 8) > 0
