"""Cost of the loggers that sit on the control loop: tick-log rows, tlog records, log lines.

    /tmp/venv/bin/python bench/bench_logs.py [--n 20000]

Prints median and percentiles of µs per call (each call timed on its own with
perf_counter_ns, so the numbers include the periodic flush).
"""

from __future__ import annotations

import argparse
import io
import logging
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hexlink.link.codec import Codec, dialect
from hexlink.service.health import touch
from hexlink.service.logs import setup_logging
from hexlink.service.ticklog import TickLogWriter
from hexlink.service.tlog import TlogWriter


def _report(name: str, ns: list[int]) -> None:
    us = sorted(x / 1000 for x in ns)
    q = lambda p: us[min(len(us) - 1, int(p * len(us)))]  # noqa: E731
    print(
        f"{name:<34} median {statistics.median(us):7.2f} µs   p90 {q(0.90):7.2f}   "
        f"p99 {q(0.99):7.2f}   max {us[-1]:8.1f}   (n={len(us)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    vecs = rng.normal(size=(n, 7, 6))
    with tempfile.TemporaryDirectory() as d:
        for kind in ("numpy arrays", "python lists"):
            ns = []
            with TickLogWriter(Path(d) / "t.csv", omega_min_rad_s=150, omega_max_rad_s=1100) as w:
                for i in range(n):
                    v = vecs[i] if kind == "numpy arrays" else vecs[i].tolist()
                    t0 = time.perf_counter_ns()
                    w.write(i * 0.004, v[0], v[1], v[2], v[3], v[4], bool(i & 1), v[5])
                    ns.append(time.perf_counter_ns() - t0)
            _report(f"TickLogWriter.write ({kind})", ns)

        frame = Codec(1, 191).encode(dialect.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5] * 8))
        ns = []
        with TlogWriter(Path(d) / "t.tlog", append=False) as w:
            for _ in range(n):
                t0 = time.perf_counter_ns()
                w.write(frame)
                ns.append(time.perf_counter_ns() - t0)
        _report("TlogWriter.write (55-byte frame)", ns)

        hp = Path(d) / "health"
        ns = []
        for _ in range(min(n, 2000)):
            t0 = time.perf_counter_ns()
            touch(hp)
            ns.append(time.perf_counter_ns() - t0)
        _report("health.touch", ns)

    setup_logging("json", "INFO", 5.0, stream=io.StringIO())
    log = logging.getLogger("bench")
    ns = []
    for i in range(n):
        t0 = time.perf_counter_ns()
        log.warning("bad datagram from %s", i)  # all but the first are suppressed
        ns.append(time.perf_counter_ns() - t0)
    _report("rate-limited (suppressed) warning", ns)


if __name__ == "__main__":
    main()
