"""Heartbeat file and checker behind the Docker HEALTHCHECK."""

from __future__ import annotations

import io
import os
import time
from types import SimpleNamespace

from hexlink.service import health


def test_fresh_file_is_healthy_and_stale_is_not(tmp_path):
    p = tmp_path / "hb"
    out = io.StringIO()
    assert health.check(p, 5.0, out=out) == health.EXIT_UNHEALTHY, "missing file: unhealthy"
    assert "unhealthy" in out.getvalue(), "one line says why"
    assert health.touch(p), "touch creates the file"
    assert health.check(p, 5.0, out=io.StringIO()) == health.EXIT_HEALTHY, "just touched: healthy"
    old = time.time() - 30
    os.utime(p, (old, old))
    out = io.StringIO()
    assert health.check(p, 5.0, out=out) == health.EXIT_UNHEALTHY, "30 s old with a 5 s limit: stalled"
    assert "stalled" in out.getvalue() and out.getvalue().count("\n") == 1, f"one line: {out.getvalue()!r}"
    assert health.touch(p) and health.check(p, 5.0, out=io.StringIO()) == 0, "touch refreshes the mtime"


def test_touch_never_raises(tmp_path):
    assert health.touch(tmp_path / "no" / "such" / "dir" / "hb") is False, "unwritable path: False, no exception"


def test_health_beat_is_rate_limited(tmp_path):
    p = tmp_path / "hb"
    beat = health.HealthBeat(p, period_s=1.0)
    beat.beat(now_s=100.0)
    assert p.exists(), "first beat touches"
    old = time.time() - 30
    os.utime(p, (old, old))
    beat.beat(now_s=100.5)
    assert time.time() - p.stat().st_mtime > 20, "a beat within the period does not touch"
    beat.beat(now_s=101.0)
    assert time.time() - p.stat().st_mtime < 5, "a beat after the period touches"
    health.HealthBeat(None).beat()  # no path: no-op
    assert health.health_file({}) == health.Path(health.DEFAULT_HEALTH_FILE), "default path"
    assert str(health.health_file({"HEXLINK_HEALTH_FILE": "/run/x"})) == "/run/x", "env overrides"


def test_run_health_cli_entry(tmp_path, capsys):
    p = tmp_path / "hb"
    health.touch(p)
    assert health.run_health(SimpleNamespace(file=str(p), max_age=2.0)) == 0, "fresh file via the CLI entry"
    assert health.run_health(SimpleNamespace(file=str(tmp_path / "none"), max_age=None)) == 1, (
        "missing via the CLI entry"
    )
    assert "healthy" in capsys.readouterr().out, "prints its verdict"


def test_beat_from_env_and_module_main(tmp_path, capsys):
    p = tmp_path / "hb"
    assert health.HealthBeat.from_env({}).path is None, "no HEXLINK_HEALTH_FILE: no beating"
    b = health.HealthBeat.from_env({"HEXLINK_HEALTH_FILE": str(p)})
    b.beat()
    assert p.exists(), "from_env beats into $HEXLINK_HEALTH_FILE"
    assert health.main(["--file", str(p), "--max-age", "5"]) == 0, "python -m hexlink.service.health: healthy"
    assert health.main(["--file", str(tmp_path / "none")]) == 1, "python -m hexlink.service.health: unhealthy"
    capsys.readouterr()
