"""Liveness of the control loop for container health checks: a heartbeat file and its checker.

The daemon calls :func:`touch` from its control loop (the loop itself, not a helper thread,
so a stalled loop stops touching) — at most about once per second, see
:class:`HealthBeat`. ``hexlink health`` (the Docker HEALTHCHECK) runs :func:`check`, which
fails when the file is missing or older than ``max_age_s``.

The file's path comes from ``HEXLINK_HEALTH_FILE`` (default :data:`DEFAULT_HEALTH_FILE`);
the checker compares the file's mtime with the wall clock, so daemon and checker must share
a filesystem and a clock (same container).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO

ENV_HEALTH_FILE = "HEXLINK_HEALTH_FILE"
DEFAULT_HEALTH_FILE = "/tmp/hexlink.health"
DEFAULT_MAX_AGE_S = 5.0

EXIT_HEALTHY = 0
EXIT_UNHEALTHY = 1


def health_file(env: Mapping[str, str] | None = None) -> Path:
    """The heartbeat file: ``$HEXLINK_HEALTH_FILE`` or :data:`DEFAULT_HEALTH_FILE`."""
    env = os.environ if env is None else env
    return Path(env.get(ENV_HEALTH_FILE) or DEFAULT_HEALTH_FILE)


def touch(path: str | Path) -> bool:
    """Set the file's mtime to now (creating it); False instead of raising on failure."""
    try:
        os.utime(path, None)
        return True
    except FileNotFoundError:
        try:
            with open(path, "a"):
                pass
            return True
        except OSError:
            return False
    except OSError:
        return False


class HealthBeat:
    """Rate-limited :func:`touch`: call :meth:`beat` every control tick, it touches ≤ 1/``period_s``.

    ``path=None`` (no health file wanted) makes it a no-op.
    """

    def __init__(self, path: str | Path | None, period_s: float = 1.0):
        self.path = None if path is None else Path(path)
        self.period_s = period_s
        self._next = 0.0

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, period_s: float = 1.0) -> "HealthBeat":
        """Beats into ``$HEXLINK_HEALTH_FILE``; a no-op when the variable is unset (the Docker
        image sets it; under systemd the watchdog does this job)."""
        env = os.environ if env is None else env
        path = env.get(ENV_HEALTH_FILE)
        return cls(path or None, period_s)

    def beat(self, now_s: float | None = None) -> None:
        """``now_s``: a monotonic time in seconds (``time.monotonic()`` when None)."""
        if self.path is None:
            return
        now = time.monotonic() if now_s is None else now_s
        if now >= self._next:
            touch(self.path)
            self._next = now + self.period_s


def check(
    path: str | Path, max_age_s: float = DEFAULT_MAX_AGE_S, *, out: IO[str] | None = None, now: float | None = None
) -> int:
    """0 when ``path`` was touched within ``max_age_s`` seconds, else 1; one line on ``out`` (stdout)."""
    out = sys.stdout if out is None else out
    now = time.time() if now is None else now
    try:
        age = now - os.stat(path).st_mtime
    except OSError as exc:
        print(f"unhealthy: {path}: {exc.strerror or exc} (daemon not running or not yet in its control loop)", file=out)
        return EXIT_UNHEALTHY
    if age > max_age_s:
        print(f"unhealthy: control loop stalled: {path} last touched {age:.1f} s ago (limit {max_age_s:g} s)", file=out)
        return EXIT_UNHEALTHY
    print(f"healthy: control loop alive {max(age, 0.0):.1f} s ago", file=out)
    return EXIT_HEALTHY


def run_health(args) -> int:
    """``hexlink health [--file F] [--max-age S]`` (``args.file`` None → :func:`health_file`)."""
    path = args.file if getattr(args, "file", None) else health_file()
    max_age = getattr(args, "max_age", None)
    return check(path, DEFAULT_MAX_AGE_S if max_age is None else float(max_age))


def add_arguments(parser) -> None:
    """The ``hexlink health`` options, for cli.py: ``--file F``, ``--max-age S``."""
    parser.add_argument(
        "--file", default=None, help=f"heartbeat file (default: ${ENV_HEALTH_FILE} or {DEFAULT_HEALTH_FILE})"
    )
    parser.add_argument(
        "--max-age",
        type=float,
        default=DEFAULT_MAX_AGE_S,
        help=f"seconds without a touch before unhealthy (default {DEFAULT_MAX_AGE_S:g})",
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m hexlink.service.health [--file F] [--max-age S]``: the same check without cli.py."""
    import argparse

    p = argparse.ArgumentParser(
        prog="hexlink health", description="exit 0 when the control loop touched its heartbeat file recently"
    )
    add_arguments(p)
    return run_health(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
