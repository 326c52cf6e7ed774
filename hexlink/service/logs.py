"""The daemon's own log lines: human text or one JSON object per line, with rate-limited repeats.

Call :func:`setup_logging` once from ``main()`` (with ``cfg.logging.format``, ``.level`` and
``.repeat_interval_s``); modules log through ``logging.getLogger(__name__)`` as usual, with
``%``-style templates and, for machine-readable fields, ``extra={...}``::

    log.warning("bad datagram from %s", addr, extra={"bad_frames": n})

Repeats of one template from one logger (``(logger, level, msg template)``, whatever the
arguments) are logged at most once per ``repeat_interval_s``; the next line that gets
through carries the number of repeats dropped since the previous one (text: a
``[+N repeats suppressed]`` suffix; JSON: a ``"suppressed": N`` field). A flood of bad
packets therefore costs one line per interval. Call :func:`flush_suppressed` on shutdown
to report repeats still pending.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from datetime import datetime, timezone
from typing import IO, Any

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")

#: LogRecord attributes that are not user ``extra`` fields.
_STANDARD_ATTRS = frozenset(logging.makeLogRecord({}).__dict__) | {"message", "asctime", "taskName", "suppressed"}


def _extras(record: logging.LogRecord) -> dict[str, Any]:
    return {k: v for k, v in record.__dict__.items() if k not in _STANDARD_ATTRS and not k.startswith("_")}


def _jsonable(v: Any) -> Any:
    """numpy scalars and arrays, paths, anything: as JSON-friendly values (non-finite → str)."""
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


class RateLimiter:
    """At most one report per key per ``interval_s``, counting what was held back.

    ``add(key, n, now)`` adds ``n`` events under ``key`` and returns how many to report now
    (the events since the last report, this call's included) or 0 while the key is quiet.
    ``interval_s = 0`` reports everything. At most ``max_keys`` keys are kept (least recently
    seen dropped first), so memory stays bounded whatever the input. The one rate limiter of the
    project: the log filter below, the daemon's bad-input lines and the simulator's warnings.
    """

    def __init__(self, interval_s: float, max_keys: int = 1024):
        if not (interval_s >= 0.0 and math.isfinite(interval_s)):
            raise ValueError(f"repeat_interval_s must be finite and >= 0, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self.max_keys = max_keys
        # key -> [time of last report, events held back since]
        self._seen: OrderedDict[Any, list[float]] = OrderedDict()

    def add(self, key: Any, n: int, now: float) -> int:
        entry = self._seen.get(key)
        if entry is None:
            self._seen[key] = [now, 0]
            if len(self._seen) > self.max_keys:
                self._seen.popitem(last=False)
            return n
        self._seen.move_to_end(key)
        if now - entry[0] < self.interval_s:
            entry[1] += n
            return 0
        held = int(entry[1])
        entry[0], entry[1] = now, 0
        return held + n

    def __len__(self) -> int:
        """Keys tracked now (never more than ``max_keys``)."""
        return len(self._seen)

    def take_pending(self) -> list[tuple[Any, int]]:
        """``(key, count)`` of every key with events held back; resets them."""
        out = []
        for key, entry in self._seen.items():
            if entry[1]:
                out.append((key, int(entry[1])))
                entry[1] = 0
        return out


class RateLimitFilter(logging.Filter):
    """Lets one record per ``(logger, level, msg template)`` through per ``interval_s``.

    A record that gets through gets the attribute ``suppressed`` (repeats dropped since the
    previous one of its key). ``interval_s = 0`` disables the limit. Built on
    :class:`RateLimiter`.
    """

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic, max_keys: int = 1024):
        super().__init__()
        self.limiter = RateLimiter(interval_s, max_keys)
        self.interval_s = self.limiter.interval_s
        self.clock = clock

    def filter(self, record: logging.LogRecord) -> bool:
        record.suppressed = 0
        if self.interval_s <= 0.0:
            return True
        n = self.limiter.add((record.name, record.levelno, str(record.msg)), 1, self.clock())
        if n == 0:
            return False
        record.suppressed = n - 1
        return True

    def take_pending(self) -> list[tuple[str, int, str, int]]:
        """``(logger, levelno, template, count)`` of every key with suppressed repeats; resets them."""
        return [(name, levelno, msg, n) for (name, levelno, msg), n in self.limiter.take_pending()]


class TextFormatter(logging.Formatter):
    """``2025-01-31 12:00:00.123 WARNING hexlink.daemon: message key=value [+N repeats suppressed]``."""

    def format(self, record: logging.LogRecord) -> str:
        t = datetime.fromtimestamp(record.created).strftime("%Y-%m-%d %H:%M:%S")
        line = f"{t}.{int(record.msecs):03d} {record.levelname} {record.name}: {record.getMessage()}"
        extras = _extras(record)
        if extras:
            line += " " + " ".join(f"{k}={_jsonable(v)}" for k, v in extras.items())
        n = getattr(record, "suppressed", 0)
        if n:
            line += f" [+{n} repeats suppressed]"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ``ts`` (UTC, ISO 8601), ``level``, ``logger``, ``msg``,
    the record's ``extra`` fields, ``suppressed`` when repeats were dropped, ``exc`` on
    exceptions. Newlines inside values are escaped, so one record is always one line."""

    def format(self, record: logging.LogRecord) -> str:
        obj: dict[str, Any] = {
            "ts": datetime.fromtimestamp(record.created, timezone.utc)
            .isoformat(timespec="milliseconds")
            .replace("+00:00", "Z"),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for k, v in _extras(record).items():
            if k not in obj:
                obj[k] = _jsonable(v)
        n = getattr(record, "suppressed", 0)
        if n:
            obj["suppressed"] = n
        if record.exc_info:
            obj["exc"] = self.formatException(record.exc_info)
        return json.dumps(obj, ensure_ascii=False, default=str)


def _level(level: str | int) -> int:
    if isinstance(level, int):
        return level
    name = str(level).upper()
    if name not in LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LEVELS)}, got {level!r}")
    return getattr(logging, name)


_installed: logging.Handler | None = None


def setup_logging(
    fmt: str = "text",
    level: str | int = "INFO",
    repeat_interval_s: float = 5.0,
    stream: IO[str] | None = None,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> logging.Handler:
    """Install one handler on the root logger (replacing the one a previous call installed).

    ``fmt``: ``"text"`` or ``"json"``; ``level``: DEBUG, INFO, WARNING, ERROR;
    ``repeat_interval_s``: see :class:`RateLimitFilter`; ``stream`` defaults to stderr
    (journald picks it up under systemd). Returns the handler.
    """
    global _installed
    if fmt not in ("text", "json"):
        raise ValueError(f"log format must be 'text' or 'json', got {fmt!r}")
    levelno = _level(level)
    handler = logging.StreamHandler(sys.stderr if stream is None else stream)
    handler.setFormatter(JsonFormatter() if fmt == "json" else TextFormatter())
    handler.addFilter(RateLimitFilter(repeat_interval_s, clock=clock))
    root = logging.getLogger()
    if _installed is not None:
        root.removeHandler(_installed)
    root.addHandler(handler)
    root.setLevel(levelno)
    _installed = handler
    return handler


def flush_suppressed(handler: logging.Handler | None = None) -> int:
    """Log one line per template whose repeats are still pending (call on shutdown); their number."""
    handler = _installed if handler is None else handler
    if handler is None:
        return 0
    n = 0
    for f in handler.filters:
        if isinstance(f, RateLimitFilter):
            for name, levelno, msg, count in f.take_pending():
                rec = logging.LogRecord(name, levelno, __file__, 0, "%d repeats suppressed of: %s", (count, msg), None)
                rec.suppressed = 0
                handler.acquire()  # emit directly: the filter would swallow this line too
                try:
                    handler.emit(rec)
                finally:
                    handler.release()
                n += 1
    return n
