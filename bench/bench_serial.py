"""Serial link at 921600 baud through a pseudo-terminal: bytes/s each way against the line's
capacity, and the round-trip latency from a feedback period to the motor command answering it.

    python bench/bench_serial.py [--seconds 10] [--rate-hz 250] [--baud 921600] [--json]
    python bench/bench_serial.py --daemon config/patent-hex.toml   # the real daemon answers:
                                              # hexlink run --vehicle /dev/pts/N,921600
    python bench/bench_serial.py --external   # plays the flight controller only; run
                                              # `hexlink run --vehicle /dev/pts/N,921600` yourself

A child process plays the flight controller on the pty's master side: each period it writes
LOCAL_POSITION_NED + ATTITUDE_QUATERNION (as the simulator does; time_boot_ms = the period's
time) and a HEARTBEAT at 1 Hz, and reads back SET_ACTUATOR_CONTROL_TARGET. The "daemon" side is
hexlink's own :class:`~hexlink.service.serial_link.SerialLink` on the slave side (pyserial,
termios at the given baud), driven by :class:`~hexlink.service.links.LinkSelector` and decoded
by :class:`~hexlink.link.stream.StreamDecoder`; it answers each ATTITUDE_QUATERNION with one
SET_ACTUATOR_CONTROL_TARGET whose time_usec echoes the feedback's time (a stand-in for the
daemon's loop). ``--daemon CONFIG`` starts the real daemon on the pty instead (``hexlink run
--config CONFIG --vehicle /dev/pts/N,921600``, ground-station link to an unused loopback
port); it answers every feedback sample with one command, armed or not, echoing the
feedback's time_boot_ms in time_usec as the stand-in does. ``--external`` leaves starting a
daemon to you.

Round trip = from the flight controller's write() of a period's feedback to the moment the whole
command answering it has been read back, both on the flight controller's clock.

A pty does not enforce baud timing: bytes move at memory speed whatever termios says. So the
report gives both the measured numbers and the wire-time floor a real UART at that baud adds:
bytes × 10 / baud (8N1: start + 8 data + stop bits per byte), per direction and per round trip.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import select
import shutil
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hexlink.link.codec import Codec, mavlink2  # noqa: E402
from hexlink.link.stream import StreamDecoder  # noqa: E402
from hexlink.service.links import LinkSelector, open_link  # noqa: E402

BITS_PER_BYTE_8N1 = 10


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def feedback_frames(codec: Codec, k: int, period_ms: float) -> bytes:
    t_ms = int(round(k * period_ms))
    z = -1.0 - 0.001 * (k % 100)
    return codec.encode(
        mavlink2.MAVLink_local_position_ned_message(t_ms, 0.01, -0.02, z, 0.0, 0.0, 0.01)
    ) + codec.encode(
        mavlink2.MAVLink_attitude_quaternion_message(t_ms, 0.9999, 0.01, -0.005, 0.002, 0.01, -0.02, 0.003, [0.0] * 4)
    )


def command_frame(codec: Codec, t_ms: int) -> bytes:
    return codec.encode(
        mavlink2.MAVLink_set_actuator_control_target_message(
            t_ms * 1000, 0, 1, 1, [0.51, 0.49, 0.52, 0.48, 0.5, 0.5, 0.0, 0.0]
        )
    )


def flight_controller(
    master: int, seconds: float, rate_hz: float, out: mp.Queue, ready, start_timeout_s: float
) -> None:
    """Child process: write feedback each period, read commands, measure round trips.

    Starts once the other side has the device open (``ready`` set by the stand-in, or the
    first byte from a real daemon: its HEARTBEAT): opening a serial port flushes its input, so
    feedback written before that would be lost and counted as unanswered."""
    os.set_blocking(master, False)
    first = b""
    deadline = time.monotonic() + start_timeout_s
    while not (ready is not None and ready.is_set()) and time.monotonic() < deadline:
        r, _, _ = select.select([master], [], [], 0.02)
        if r:
            try:
                first = os.read(master, 65536)
            except OSError:
                first = b""
            if first:
                break
    codec = Codec(1, 1)
    dec = StreamDecoder()
    period = 1.0 / rate_hz
    period_ms = 1000.0 * period
    sent_at: dict[int, float] = {}
    rtt: list[float] = []
    bytes_out = bytes_in = 0
    late_writes = 0
    feedback_bytes = len(feedback_frames(codec, 1, period_ms))
    time.sleep(0.05)
    t0 = time.perf_counter()
    k = 0
    next_hb = t0
    end = t0 + seconds
    pending = bytearray()
    grace_end = end + 0.5  # after the last period: collect the answers still in flight
    while True:
        now = time.perf_counter()
        if now >= grace_end or (now >= end and not sent_at):
            break
        due = t0 + k * period
        if now >= due and now < end:
            if now - due > period:
                late_writes += 1
            data = feedback_frames(codec, k, period_ms)
            if now >= next_hb:
                data += codec.encode(
                    mavlink2.MAVLink_heartbeat_message(
                        mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
                    )
                )
                next_hb += 1.0
            pending += data
            t_ms = int(round(k * period_ms))
            sent_at[t_ms] = time.perf_counter()
            k += 1
        if pending:
            try:
                n = os.write(master, pending)
                bytes_out += n
                del pending[:n]
            except BlockingIOError:
                pass
        wait = max(0.0, min(t0 + k * period, grace_end) - time.perf_counter())
        r, _, _ = select.select([master], [], [], wait)
        if r:
            try:
                chunk = os.read(master, 65536)
            except (BlockingIOError, OSError):
                chunk = b""
            t_rx = time.perf_counter()
            bytes_in += len(chunk)
            for m in dec.feed(chunk):
                if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                    t_sent = sent_at.pop(int(m.time_usec // 1000), None)
                    if t_sent is not None:
                        rtt.append(t_rx - t_sent)
    elapsed = min(time.perf_counter(), end) - t0
    out.put(
        {
            "periods": k,
            "elapsed_s": elapsed,
            "bytes_out": bytes_out,
            "bytes_in": bytes_in,
            "rtt_s": rtt,
            "unanswered": len(sent_at),
            "unanswered_t_ms": sorted(sent_at)[:40],
            "late_writes": late_writes,
            "feedback_bytes_per_period": feedback_bytes,
            "bad_frames_in": dec.stats.bad_frames,
        }
    )


def responder(url: str, seconds: float, ready=None) -> dict:
    """The daemon's stand-in: one command per ATTITUDE_QUATERNION, on the link interface."""
    codec = Codec(1, 191)
    dec = StreamDecoder()
    answered = 0
    cmd_bytes = 0
    with open_link(url, name="vehicle") as link, LinkSelector([link]) as sel:
        if ready is not None:
            ready.set()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            for ready in sel.select(max(0.0, min(0.05, link.service(now) - now))):
                for data, _ in ready.receive():
                    for m in dec.feed(data):
                        if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                            frame = command_frame(codec, m.time_boot_ms)
                            cmd_bytes = len(frame)
                            if link.send(frame):
                                answered += 1
        c = link.counters
    return {
        "answered": answered,
        "command_bytes": cmd_bytes,
        "send_failures": c.send_failures,
        "bad_frames": dec.stats.bad_frames,
        "link_bytes_in": c.bytes_in,
        "link_bytes_out": c.bytes_out,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=250.0, help="feedback periods per second")
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--external", action="store_true", help="play the flight controller only; a real daemon answers")
    ap.add_argument(
        "--daemon", metavar="CONFIG", help="start `hexlink run --config CONFIG` on the pty as the answering side"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    master, slave = os.openpty()
    path = os.ttyname(slave)
    url = f"{path},{args.baud}"
    ctx = mp.get_context("fork")
    q: mp.Queue = ctx.Queue()
    start_timeout = 10.0
    ready = ctx.Event()
    daemon = None
    if args.external:
        print(f"flight controller on {path}: run  hexlink run --vehicle {url}", flush=True)
        start_timeout = 120.0
    elif args.daemon:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            gcs_port = s.getsockname()[1]
        exe = shutil.which("hexlink") or str(Path(sys.executable).with_name("hexlink"))
        cmd = [exe, "run", "--config", args.daemon, "--vehicle", url, "--gcs", f"udpout:127.0.0.1:{gcs_port}"]
        daemon = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    fc = ctx.Process(
        target=flight_controller, args=(master, args.seconds, args.rate_hz, q, ready, start_timeout), daemon=True
    )
    fc.start()
    os.close(slave)
    resp = None
    try:
        if not (args.external or args.daemon):
            resp = responder(url, args.seconds + 1.0, ready)
        fcr = q.get(timeout=args.seconds + start_timeout + 30)
        fc.join(timeout=5)
    finally:
        if daemon is not None:
            daemon.terminate()
            try:
                _, err = daemon.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                daemon.kill()
                _, err = daemon.communicate()
            if daemon.returncode not in (0, -15):
                print(f"daemon exited {daemon.returncode}:\n{err[-2000:]}", file=sys.stderr)
        os.close(master)

    line_bytes_s = args.baud / BITS_PER_BYTE_8N1
    el = fcr["elapsed_s"]
    fb_bytes = fcr["feedback_bytes_per_period"]
    cmd_bytes = (resp or {}).get("command_bytes") or 55  # SET_ACTUATOR_CONTROL_TARGET: 43 B payload + 12
    rtt_ms = [1000.0 * x for x in fcr["rtt_s"]]
    wire_fb_ms = 1000.0 * fb_bytes * BITS_PER_BYTE_8N1 / args.baud
    wire_cmd_ms = 1000.0 * cmd_bytes * BITS_PER_BYTE_8N1 / args.baud
    res = {
        "device": path,
        "baud": args.baud,
        "rate_hz": args.rate_hz,
        "seconds": round(el, 3),
        "periods": fcr["periods"],
        "answered": len(rtt_ms),
        "unanswered": fcr["unanswered"],
        "fc_late_writes": fcr["late_writes"],
        "line_capacity_B_s": line_bytes_s,
        "to_daemon_B_s": round(fcr["bytes_out"] / el, 1),
        "from_daemon_B_s": round(fcr["bytes_in"] / el, 1),
        "to_daemon_load": round(fcr["bytes_out"] / el / line_bytes_s, 4),
        "from_daemon_load": round(fcr["bytes_in"] / el / line_bytes_s, 4),
        "feedback_bytes_per_period": fb_bytes,
        "command_bytes": cmd_bytes,
        "rtt_p50_ms": round(statistics.median(rtt_ms), 3) if rtt_ms else None,
        "rtt_p99_ms": round(pct(rtt_ms, 99), 3) if rtt_ms else None,
        "rtt_max_ms": round(max(rtt_ms), 3) if rtt_ms else None,
        "wire_feedback_ms": round(wire_fb_ms, 3),
        "wire_command_ms": round(wire_cmd_ms, 3),
        "wire_round_trip_floor_ms": round(wire_fb_ms + wire_cmd_ms, 3),
        "answering_side": "hexlink run (real daemon)"
        if args.daemon
        else "external"
        if args.external
        else "responder on the link interface",
        "responder": resp,
        "unanswered_t_ms": fcr["unanswered_t_ms"],
        "fc_bytes_out": fcr["bytes_out"],
        "fc_bad_in": fcr["bad_frames_in"],
    }
    if res["rtt_p50_ms"] is not None:
        res["estimated_uart_rtt_p50_ms"] = round(res["rtt_p50_ms"] + wire_fb_ms + wire_cmd_ms, 3)
        res["estimated_uart_rtt_p99_ms"] = round(res["rtt_p99_ms"] + wire_fb_ms + wire_cmd_ms, 3)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(
        f"serial bench: {path} at {args.baud} baud (8N1 line capacity {line_bytes_s:,.0f} B/s), "
        f"{args.rate_hz:g} Hz feedback for {el:.1f} s"
    )
    print(f"  answering side: {res['answering_side']}")
    print("  NOTE: a pty does not enforce baud timing; measured latency excludes the wire time below")
    print(
        f"  periods {res['periods']}, answered {res['answered']}, unanswered {res['unanswered']}, "
        f"late FC writes {res['fc_late_writes']} (> 1 period late: the machine was busy)"
    )
    print(f"  load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(
        f"  to daemon   {res['to_daemon_B_s']:>9,.0f} B/s  = {100 * res['to_daemon_load']:.1f} % of the line "
        f"({fb_bytes} B feedback per period + 1 Hz HEARTBEAT)"
    )
    print(
        f"  from daemon {res['from_daemon_B_s']:>9,.0f} B/s  = {100 * res['from_daemon_load']:.1f} % of the line "
        f"({cmd_bytes} B command per period)"
    )
    if rtt_ms:
        print(
            f"  round trip (pty, measured): p50 {res['rtt_p50_ms']:.3f} ms, p99 {res['rtt_p99_ms']:.3f} ms, "
            f"max {res['rtt_max_ms']:.3f} ms"
        )
    print(
        f"  wire-time floor at {args.baud}: feedback {wire_fb_ms:.3f} ms + command {wire_cmd_ms:.3f} ms "
        f"= {wire_fb_ms + wire_cmd_ms:.3f} ms per round trip"
    )
    if rtt_ms:
        print(
            f"  estimated on a real UART (measured + wire): p50 {res['estimated_uart_rtt_p50_ms']:.3f} ms, "
            f"p99 {res['estimated_uart_rtt_p99_ms']:.3f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
