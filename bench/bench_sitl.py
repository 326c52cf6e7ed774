"""Simulator throughput: physics steps per second (plant only) and the lockstep real-time
factor against a minimal responder (Codec + UdpLink in a thread, one fixed command per feedback).

    /tmp/venv/bin/python bench/bench_sitl.py [--config config/patent-hex.toml] [--repeats 5]

Goals: ≥ 10,000 physics steps/s; lockstep ≥ 10× real time at 1 kHz physics / 250 Hz feedback.
Prints medians and spreads over the repeats (the machine is shared; look at the median).
"""

from __future__ import annotations

import argparse
import json
import selectors
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hexlink.config import load_config  # noqa: E402
from hexlink.link.codec import Codec, dialect  # noqa: E402
from hexlink.service.transport import UdpLink  # noqa: E402
from sitl.plant import Plant  # noqa: E402
from sitl.server import SimServer  # noqa: E402


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def bench_plant(cfg, steps: int, airborne: bool) -> float:
    sc = cfg.sim.scenario.model_copy(
        update={"initial_hover": airborne, "initial_position_ned_m": (0.0, 0.0, -10.0 if airborne else 0.0)}
    )
    plant = Plant(cfg.vehicle, cfg.sim, sc)
    plant.set_command([o * 1.01 for o in plant.omega] if airborne else [0.0] * 6)
    t = time.perf_counter()
    plant.step(steps)
    return steps / (time.perf_counter() - t)


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def responder(port: int, periods: int, out: dict) -> None:
    """Answers each ATTITUDE_QUATERNION with one fixed SET_ACTUATOR_CONTROL_TARGET."""
    codec = Codec(1, 191)
    with UdpLink(f"udpout:127.0.0.1:{port}") as link:
        sel = selectors.DefaultSelector()
        sel.register(link.fileno(), selectors.EVENT_READ)
        link.send(codec.encode(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3)))
        answered = 0
        first_ms = last_ms = None
        rtt: list[float] = []
        t_sent = None
        t0 = time.perf_counter()
        while answered < periods:
            if not sel.select(2.0):
                raise RuntimeError("simulator went quiet")
            for data, _ in link.receive():
                for m in codec.decode(data):
                    if m.get_type() != "ATTITUDE_QUATERNION":
                        continue
                    now = time.perf_counter()
                    if t_sent is not None:
                        rtt.append(now - t_sent)
                    if first_ms is None:
                        first_ms, t0 = m.time_boot_ms, now
                    last_ms = m.time_boot_ms
                    msg = dialect.MAVLink_set_actuator_control_target_message(
                        m.time_boot_ms * 1000, 0, 1, 1, [0.64] * 6 + [0.0, 0.0]
                    )
                    link.send(codec.encode(msg))
                    t_sent = time.perf_counter()
                    answered += 1
        wall = time.perf_counter() - t0
    out.update(sim_s=(last_ms - first_ms) / 1000.0, wall_s=wall, rtt=rtt)


def bench_lockstep(cfg, seconds: float, mode: str) -> dict:
    """mode "thread": responder in this process (shares the GIL with the server);
    "process": responder in a child process (like the real daemon)."""
    port = free_port()
    periods = int(seconds * cfg.sim.feedback_rate_hz)
    out: dict = {}
    with SimServer(cfg, f"udpin:127.0.0.1:{port}", lockstep=True) as srv:
        stop = threading.Event()
        if mode == "thread":
            th = threading.Thread(target=srv.run, kwargs={"stop_event": stop})
            th.start()
            try:
                responder(port, periods, out)
            finally:
                stop.set()
                th.join()
        else:
            child = subprocess.Popen(
                [sys.executable, __file__, "--respond", str(port), str(periods)], stdout=subprocess.PIPE, text=True
            )
            while child.poll() is None:
                srv.poll_once(0.05)
            out = json.loads(child.stdout.read())
    out["rtf"] = out["sim_s"] / out["wall_s"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "patent-hex.toml"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--lockstep-s", type=float, default=10.0, help="simulated seconds per lockstep run")
    ap.add_argument("--respond", nargs=2, type=int, metavar=("PORT", "PERIODS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.respond:  # child process of the "process" lockstep run
        out: dict = {}
        responder(args.respond[0], args.respond[1], out)
        print(json.dumps(out))
        return 0
    cfg = load_config(args.config)
    print(f"config {args.config}: physics {cfg.sim.physics_rate_hz:g} Hz, feedback {cfg.sim.feedback_rate_hz:g} Hz")

    for airborne in (True, False):
        rates = [bench_plant(cfg, args.steps, airborne) for _ in range(args.repeats)]
        label = "airborne (RK4)" if airborne else "resting on ground"
        print(
            f"plant steps/s, {label:18s}: median {statistics.median(rates):9.0f}  "
            f"min {min(rates):9.0f}  max {max(rates):9.0f}  (goal ≥ 10000)"
        )

    for mode in ("thread", "process"):
        runs = [bench_lockstep(cfg, args.lockstep_s, mode) for _ in range(args.repeats)]
        rtfs = [r["rtf"] for r in runs]
        rtt_us = [x * 1e6 for r in runs for x in r["rtt"]]
        print(
            f"lockstep real-time factor, responder in {mode:7s}: median {statistics.median(rtfs):6.1f}× "
            f"min {min(rtfs):6.1f}× max {max(rtfs):6.1f}×  ({args.lockstep_s:g} s simulated per run; goal ≥ 10×)"
        )
        print(
            f"  command→feedback round trip, µs: p50 {pct(rtt_us, 50):6.0f}  p90 {pct(rtt_us, 90):6.0f}  "
            f"p99 {pct(rtt_us, 99):6.0f}  max {max(rtt_us):6.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
