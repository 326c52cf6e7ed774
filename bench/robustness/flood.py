"""Flood the daemon's ground-station port during a lockstep hover and measure what it costs.

    /tmp/venv/bin/python bench/robustness/flood.py [--rate 20000] [--seconds 10] [--json]

A child process shares the scripted ground station's socket and sends junk (random,
bit-flipped, truncated, ≤ 1500-byte oversize) to the daemon's ground-station port at
``--rate`` datagrams per second of wall time for ``--seconds``, while the real daemon holds a
1 m hover on the lockstep simulator and a valid PARAM_REQUEST_READ goes every 10 feedback
periods. Reported: datagrams sent, feedback answered (lockstep resends = lost feedback),
valid requests answered, latency feedback-sent → command-received at the simulator
(median, p99, max; it includes the simulator's own Python and both processes' scheduling on
a shared machine), hover error, daemon log lines. Exit 1 if a requirement fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402


def failures(r: dict, p99_limit_ms: float) -> list[str]:
    out = []
    if not r["alive"] or r["traceback"]:
        out.append("daemon died or logged a Traceback")
    if r["resent_feedback"] or r["counters"]["ticks"] != r["sim_feedback_sent"]:
        out.append(
            f"feedback unanswered: {r['resent_feedback']} resent, "
            f"{r['counters']['ticks']} ticks of {r['sim_feedback_sent']}"
        )
    if r["param_values"] != r["valid"]["param_requests"]:
        out.append(f"valid requests {r['valid']['param_requests']}, answered {r['param_values']}")
    if r["hover_error_m"] >= 0.02:
        out.append(f"hover error {100 * r['hover_error_m']:.2f} cm")
    if not r["actuators_ok"]:
        out.append(r["actuators_why"])
    if r["latency_ms"]["p99"] >= p99_limit_ms:
        out.append(f"p99 latency {r['latency_ms']['p99']:.2f} ms >= {p99_limit_ms} ms")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=20000.0, help="junk datagrams per second")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--p99-limit-ms", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    t0 = time.monotonic()
    r = common.run_flood(Path(tempfile.mkdtemp(prefix="hexlink-flood-")), rate_hz=a.rate, duration_s=a.seconds)
    r["wall_s"] = round(time.monotonic() - t0, 1)
    bad = failures(r, a.p99_limit_ms)
    if a.json:
        print(json.dumps({**r, "failures": bad}, indent=1))
    else:
        print(
            f"junk sent: {r['junk_sent']} in {r['flood_wall_s']:.2f} s wall "
            f"({r['junk_sent'] / max(r['flood_wall_s'], 1e-9):.0f}/s); "
            f"{r['flood_sim_s']:.2f} s of simulated flight meanwhile"
        )
        print(
            f"feedback: {r['counters']['ticks']} ticks of {r['sim_feedback_sent']} sent, "
            f"{r['resent_feedback']} resent (lost)"
        )
        print(f"valid PARAM_REQUEST_READ: {r['valid']['param_requests']}, answered {r['param_values']}")
        lat = r["latency_ms"]
        print(
            f"latency feedback→command: median {lat['median']:.3f} ms, p99 {lat['p99']:.3f} ms, "
            f"max {lat['max']:.3f} ms "
            f"over {r['ticks_during_test']} ticks"
        )
        print(f"hover error during the flood: {100 * r['hover_error_m']:.3f} cm; actuators ok: {r['actuators_ok']}")
        print(
            f"daemon log: {r['log_lines']} lines, {r['log_bytes']} bytes; "
            f"alive {r['alive']}, Traceback {r['traceback']}"
        )
        print(f"daemon counters: {r['counters']}")
        print("PASS" if not bad else "FAIL: " + "; ".join(bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
