"""Log lines: text and JSON formats, levels, rate-limited repeats."""

from __future__ import annotations

import io
import json
import logging

import numpy as np
import pytest

from hexlink.service import logs


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def capture():
    """setup_logging into a StringIO; the root logger is restored afterwards."""
    root = logging.getLogger()
    old_level, old_handlers = root.level, list(root.handlers)
    made = []

    def make(fmt="text", level="INFO", interval=5.0, clock=None):
        buf = io.StringIO()
        h = logs.setup_logging(fmt, level, interval, stream=buf, clock=clock or FakeClock())
        made.append(h)
        return buf, h

    yield make
    for h in made:
        root.removeHandler(h)
    logs._installed = None
    root.setLevel(old_level)
    for h in old_handlers:
        if h not in root.handlers:
            root.addHandler(h)


def test_json_lines_parse_with_extra_fields(capture):
    buf, _ = capture("json", "DEBUG", 0.0)
    log = logging.getLogger("hexlink.test")
    log.info("armed by %s", "gcs", extra={"sysid": 255, "omega": np.float64(150.0), "vec": np.zeros(2)})
    log.debug("multi\nline")
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        log.exception("failed")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3, f"one line per record, got {lines!r}"
    objs = [json.loads(line) for line in lines]
    first = objs[0]
    assert first["msg"] == "armed by gcs", f"msg is the formatted message: {first!r}"
    assert first["level"] == "INFO" and first["logger"] == "hexlink.test", f"level and logger: {first!r}"
    assert first["ts"].endswith("Z") and "T" in first["ts"], f"ts is ISO 8601 UTC: {first['ts']!r}"
    assert first["sysid"] == 255 and first["omega"] == 150.0 and first["vec"] == [0.0, 0.0], (
        f"extra fields carried, numpy converted: {first!r}"
    )
    assert objs[1]["msg"] == "multi\nline", "a newline in a message stays inside one JSON line"
    assert "RuntimeError: boom" in objs[2]["exc"], f"exception text in 'exc': {objs[2]!r}"


def test_text_lines_are_human_readable(capture):
    buf, _ = capture("text", "INFO", 0.0)
    log = logging.getLogger("hexlink.test")
    log.warning("feedback lost after %.2f s", 0.25, extra={"link": "vehicle"})
    log.debug("not shown at INFO")
    out = buf.getvalue()
    assert out.count("\n") == 1, f"DEBUG is filtered at INFO: {out!r}"
    assert "WARNING hexlink.test: feedback lost after 0.25 s link=vehicle" in out, (
        f"text line has level, logger, message, extras: {out!r}"
    )
    assert out[:4].isdigit(), f"text line starts with a timestamp: {out!r}"


def test_flood_of_identical_warnings_is_rate_limited(capture):
    clock = FakeClock()
    buf, handler = capture("json", "INFO", 5.0, clock)
    log = logging.getLogger("hexlink.link")
    for i in range(10_000):
        clock.t += 0.001  # 10,000 bad datagrams over 10 s, arguments differ every time
        log.warning("bad datagram from %s (%d bytes)", "127.0.0.1", i)
    log.info("a different message")
    lines = [json.loads(x) for x in buf.getvalue().splitlines()]
    bad = [x for x in lines if x["msg"].startswith("bad datagram")]
    assert 1 <= len(bad) <= 3, f"10,000 repeats over 10 s at a 5 s interval → ≤ 3 lines, got {len(bad)}"
    assert "suppressed" not in bad[0], f"the first line has nothing suppressed yet: {bad[0]!r}"
    assert bad[1]["suppressed"] >= 4000, f"the next emission reports the suppressed count: {bad[1]!r}"
    assert lines[-1]["msg"] == "a different message", "other templates are not limited by the flood"
    pending = logs.flush_suppressed(handler)
    lines = [json.loads(x) for x in buf.getvalue().splitlines()]
    total = len(bad) + sum(x.get("suppressed", 0) for x in bad)
    last = lines[-1]
    assert pending == 1 and "repeats suppressed of: bad datagram" in last["msg"], (
        f"flush_suppressed reports what is still pending: {last!r}"
    )
    reported = int(last["msg"].split()[0])
    assert total + reported == 10_000, f"every repeat is accounted for: {total} + {reported}"
    assert logs.flush_suppressed(handler) == 0, "nothing pending after a flush"


def test_text_suffix_and_levels_are_separate_keys(capture):
    clock = FakeClock()
    buf, _ = capture("text", "INFO", 1.0, clock)
    log = logging.getLogger("hexlink.x")
    for _ in range(5):
        log.warning("same")
        log.error("same")
    clock.t += 2.0
    log.warning("same")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3, f"WARNING and ERROR of one template are separate keys: {lines!r}"
    assert lines[-1].endswith("[+4 repeats suppressed]"), f"text suffix: {lines[-1]!r}"


def test_zero_interval_disables_limit(capture):
    buf, _ = capture("text", "INFO", 0.0)
    log = logging.getLogger("hexlink.x")
    for _ in range(50):
        log.info("same")
    assert len(buf.getvalue().splitlines()) == 50, "repeat_interval_s = 0 logs every repeat"


def test_filter_memory_is_bounded():
    f = logs.RateLimitFilter(5.0, clock=FakeClock(), max_keys=8)
    for i in range(100):
        f.filter(logging.makeLogRecord({"name": "n", "levelno": 30, "msg": f"template {i}"}))
    assert len(f.limiter) == 8, f"at most max_keys keys are tracked, got {len(f.limiter)}"


def test_setup_replaces_its_own_handler_and_rejects_bad_input(capture):
    _, h1 = capture("text")
    _, h2 = capture("json")
    root = logging.getLogger()
    assert h2 in root.handlers and h1 not in root.handlers, "a second setup_logging replaces the first handler"
    with pytest.raises(ValueError, match="format"):
        logs.setup_logging("xml", "INFO", 1.0, stream=io.StringIO())
    with pytest.raises(ValueError, match="level"):
        logs.setup_logging("text", "LOUD", 1.0, stream=io.StringIO())
    assert (
        root.handlers.count(h2) == 1
        and len([h for h in root.handlers if isinstance(h.formatter, (logs.TextFormatter, logs.JsonFormatter))]) == 1
    ), "a rejected setup_logging leaves the installed handler alone"
    with pytest.raises(ValueError, match="repeat_interval_s"):
        logs.RateLimitFilter(float("nan"))
