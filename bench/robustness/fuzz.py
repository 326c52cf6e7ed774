"""Fuzz the running daemon: ≥ 100,000 hostile datagrams at each of its ports during a hover.

    /tmp/venv/bin/python bench/robustness/fuzz.py [--per-port 100000] [--per-period 20] [--json]

The real daemon (subprocess) holds a 1 m hover on the lockstep simulator while, every
feedback period, ``--per-period`` junk datagrams (random, bit-flipped from valid frames,
truncated, oversize; see common.junk) go to each of: the ground-station port (from the GCS's
own address), the vehicle port from the simulator's address, and the vehicle port from a
foreign address. One valid PARAM_REQUEST_READ per period is hidden in the junk. Reported:
datagram counts, valid frames answered, whether every feedback was answered in lockstep,
hover error, actuator range, the daemon's counters. Exit 1 if any requirement fails.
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


def failures(r: dict) -> list[str]:
    out = []
    if not r["alive"]:
        out.append("daemon died")
    if r["traceback"]:
        out.append("Traceback in the daemon log")
    if not r["actuators_ok"]:
        out.append(r["actuators_why"])
    if r["param_values"] != r["valid"]["param_requests"]:
        out.append(f"valid requests {r['valid']['param_requests']}, answers {r['param_values']}")
    if r["sim_resent_feedback"] or r["counters"]["ticks"] != r["sim_feedback_sent"]:
        out.append(
            f"feedback lost: {r['sim_feedback_sent']} sent, {r['counters']['ticks']} ticks, "
            f"{r['sim_resent_feedback']} resent"
        )
    if r["hover_error_m"] >= 0.02:
        out.append(f"hover error {100 * r['hover_error_m']:.2f} cm")
    if r["counters"]["setpoints_accepted"] != 1:
        out.append(f"junk changed the setpoint: {r['counters']['setpoints_accepted']} accepted")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-port", type=int, default=100_000)
    ap.add_argument("--per-period", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    periods = -(-a.per_port // a.per_period)
    t_start = 4.0
    t_end = t_start + periods / 250.0
    t0 = time.monotonic()
    r = common.run_fuzz(
        Path(tempfile.mkdtemp(prefix="hexlink-fuzz-")),
        per_period=a.per_period,
        t_start=t_start,
        t_end=t_end,
        seed=a.seed,
    )
    r["wall_s"] = round(time.monotonic() - t0, 1)
    r.pop("statustexts")
    bad = failures(r)
    if a.json:
        print(json.dumps({**r, "failures": bad}, indent=1))
    else:
        per_port = {
            p: sum(v for k, v in r["sent"].items() if k.startswith(p + "/")) for p in ("gcs", "vehicle", "foreign")
        }
        print(f"junk datagrams: {r['total_junk']} total; per port {per_port}")
        print(f"  by kind: {r['sent']}")
        print(
            f"valid PARAM_REQUEST_READ hidden in the junk: {r['valid']['param_requests']}, "
            f"answered: {r['param_values']}"
        )
        print(
            f"feedback: {r['sim_feedback_sent']} sent, {r['counters']['ticks']} ticks, "
            f"{r['sim_resent_feedback']} resent"
        )
        print(f"hover error during the fuzz: {100 * r['hover_error_m']:.3f} cm; actuators ok: {r['actuators_ok']}")
        print(f"daemon alive: {r['alive']}; Traceback in log: {r['traceback']}; log lines: {r['log_lines']}")
        print(f"daemon counters: {r['counters']}")
        print(f"wall time: {r['wall_s']} s")
        print("PASS" if not bad else "FAIL: " + "; ".join(bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
