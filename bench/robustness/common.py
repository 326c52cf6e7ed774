"""Shared by bench/robustness/*.py and tests/test_robust*.py: junk generators and flight probes.

Pure generators (seeded ``random.Random``) make hostile datagrams from valid frames; the
probes read what a :class:`sitl.mission.Mission` recorded (the daemon's shutdown counters,
its log, hover error, actuator range).
"""

from __future__ import annotations

import ast
import math
import random
import re
import socket
from pathlib import Path

import numpy as np

from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from sitl.mission import Mission

ROOT = Path(__file__).resolve().parents[2]
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
#: Lockstep is deterministic in simulated time; a generous wall-clock feedback timeout keeps a
#: busy machine (and a flood) from tripping the failsafe — flight behaviour is what we test.
OVERRIDES = {"failsafe": {"feedback_timeout_s": 2.0}}
HOVER_Z_M = -1.0

KINDS = ("random", "bitflip", "truncated", "oversize")


def valid_frames() -> list[bytes]:
    """A few valid frames of the kinds both links carry (from a GCS and a vehicle identity)."""
    g, v = Codec(255, 190), Codec(1, 1)
    out = [
        g.encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),
        g.encode(
            mav.MAVLink_set_position_target_local_ned_message(0, 1, 191, 1, 3576, 5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0)
        ),
        g.encode(mav.MAVLink_command_long_message(1, 191, 400, 0, 0, 0, 0, 0, 0, 0, 0)),
        g.encode(mav.MAVLink_param_set_message(1, 191, b"X_KP", 999.0, 9)),
        g.encode(mav.MAVLink_set_attitude_target_message(0, 1, 191, 71, [0.9, 0.1, 0.3, 0.2], 0, 0, 0, 0)),
        v.encode(mav.MAVLink_local_position_ned_message(0, 3.0, 3.0, -3.0, 0, 0, 0)),
        v.encode(mav.MAVLink_attitude_quaternion_message(0, 0.9, 0.3, 0.1, 0.1, 0, 0, 0)),
    ]
    return out


def _flip(rng: random.Random, frame: bytes, first_byte: int = 0) -> bytes:
    """1–3 flipped bits from ``first_byte`` on. The X.25 CRC catches every such error in the
    covered bytes (odd counts and pairs) — but a flip in the message id also changes the
    CRC-extra byte, so now and then a flipped frame survives as a valid frame of another
    type (the flood's pool holds one: SET_POSITION_TARGET_GLOBAL_INT from system 116). The
    daemon must cope with those too; the harness counts them via the daemon's counters. (A flip
    of only the *signed* flag, byte 2, is not caught by the CRC —
    it makes the next 13 bytes a signature — so frames placed back to back are flipped from
    byte 10 on: otherwise the payload would arrive intact.)"""
    f = bytearray(frame)
    for i in rng.sample(range(first_byte * 8, len(f) * 8), rng.randint(1, 3)):
        f[i // 8] ^= 1 << (i % 8)
    return bytes(f)


def junk(rng: random.Random, kind: str, frames: list[bytes]) -> bytes:
    """One hostile datagram of ``kind`` (see :data:`KINDS`); almost never a valid frame.

    random: 1–300 random bytes, half of them starting with the MAVLink 2 magic byte;
    bitflip: a valid frame with 1–3 bits flipped; truncated: a valid frame cut short;
    oversize: 300 B – 64 KiB of flipped frames back to back, or of random bytes.
    """
    if kind == "random":
        data = bytearray(rng.randbytes(rng.randint(1, 300)))
        if rng.random() < 0.5:
            data[0] = 0xFD  # look like a frame start
        return bytes(data)
    f = rng.choice(frames)
    if kind == "bitflip":
        return _flip(rng, f)
    if kind == "truncated":
        return f[: rng.randrange(1, len(f))]
    if kind == "oversize":
        n = rng.choice((300, 1500, 9000, 65000))
        if rng.random() < 0.5:
            return rng.randbytes(n)
        out = bytearray()
        while len(out) < n:
            out += _flip(rng, rng.choice(frames), first_byte=10)
        return bytes(out[:n])
    raise ValueError(kind)


def foreign_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def send_quiet(sock: socket.socket, data: bytes, addr) -> bool:
    try:
        sock.sendto(data, addr)
        return True
    except OSError:  # a full socket buffer: UDP may drop; the caller counts
        return False


def daemon_counters(m: Mission) -> dict[str, int]:
    """The counters of the daemon's shutdown line (call after the Mission has exited)."""
    text = (m.workdir / "daemon.log").read_text()
    found = re.findall(r"counters (\{.*?\})", text)
    assert found, f"no counters line in the daemon log: {text[-1500:]}"
    return ast.literal_eval(found[-1])


def daemon_log(m: Mission) -> str:
    return (m.workdir / "daemon.log").read_text()


def hover_error_m(m: Mission, t_from: float, t_to: float, target=(0.0, 0.0, HOVER_Z_M)) -> float:
    """Largest distance from ``target`` between two simulated times (true state)."""
    t, pose, _, _ = m.trace.arrays()
    sel = (t >= t_from) & (t <= t_to)
    assert sel.any(), f"no trace rows in [{t_from}, {t_to}]"
    return float(np.max(np.linalg.norm(pose[sel, :3] - np.asarray(target), axis=1)))


def actuators_ok(m: Mission) -> tuple[bool, str]:
    """Every motor command finite and within [0, Ω_max] (armed: ≥ Ω_min)."""
    w = np.asarray(m.trace.omega_cmd, dtype=float)
    if not np.all(np.isfinite(w)):
        return False, "non-finite motor command"
    hi = m.cfg.vehicle.omega_max_rad_s
    if w.min() < 0.0 or w.max() > hi + 1e-9:
        return False, f"motor command outside [0, {hi}]: [{w.min()}, {w.max()}]"
    return True, ""


def answers(m: Mission, kind: str, **match) -> list:
    """Messages of type ``kind`` the daemon sent the ground station, filtered by field values."""
    out = []
    for x in m.gcs_messages:
        if x.get_type() == kind and all(getattr(x, k) == v for k, v in match.items()):
            out.append(x)
    return out


def request_read(m: Mission, index: int) -> None:
    """PARAM_REQUEST_READ by index: the daemon answers with one PARAM_VALUE of that index."""
    link = m.cfg.link
    m.send(mav.MAVLink_param_request_read_message(link.system_id, link.component_id, b"", index))


def finite(x: float) -> bool:
    return math.isfinite(x)


# ------------------------------------------------------------------------------- fuzzing


def hover_mission(workdir: Path, overrides: dict | None = None, **kw) -> Mission:
    """A Mission that arms at 0.1 s and climbs to 1 m at 0.2 s (enter it yourself)."""
    m = Mission(PATENT_HEX, overrides={**OVERRIDES, **(overrides or {})}, workdir=workdir, **kw)
    m.arm(0.1)
    m.goto(0.2, 0.0, 0.0, HOVER_Z_M)
    return m


def on_each_period(m: Mission, fn) -> None:
    """Call ``fn(plant)`` after the Mission's own per-period work (before the feedback goes out)."""
    m.period_hooks.append(fn)


def run_fuzz(workdir: Path, *, per_period: int, t_start: float = 4.0, t_end: float = 6.0, seed: int = 1) -> dict:
    """Hover, then from ``t_start`` to ``t_end`` send ``per_period`` junk datagrams per feedback
    period to each of: the ground-station port (from the GCS's address), the vehicle port from
    the simulator's address, the vehicle port from a foreign address; interleave one valid
    PARAM_REQUEST_READ per period and a valid HEARTBEAT every 25 periods. Returns a report."""
    rng = random.Random(seed)
    frames = valid_frames()
    sent = {f"{port}/{k}": 0 for port in ("gcs", "vehicle", "foreign") for k in KINDS}
    valid = {"param_requests": 0, "heartbeats": 0}
    foreign = foreign_socket()
    m = hover_mission(workdir)
    with m:
        state = {"n": 0}

        def fuzz(plant) -> None:
            if not (t_start <= plant.t_s < t_end):
                return
            state["n"] += 1
            for _ in range(per_period):
                for port in ("gcs", "vehicle", "foreign"):
                    kind = rng.choice(KINDS)
                    data = junk(rng, kind, frames)
                    if port == "gcs":
                        ok = m.gcs.send(data, m.daemon_address)
                    elif port == "vehicle":
                        ok = m.server.link.send(data, m.server.peer)
                    else:
                        ok = send_quiet(foreign, data, m.server.peer)
                    sent[f"{port}/{kind}"] += bool(ok)
                if rng.random() < 1.0 / per_period:  # a valid frame at a random point in the junk
                    request_read(m, valid["param_requests"] % 18)
                    valid["param_requests"] += 1
            if state["n"] % 25 == 0:
                m.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                valid["heartbeats"] += 1

        on_each_period(m, fuzz)
        m.run_until(t_end + 0.5)
        m.idle(0.3)
        m.settle(0.2)  # the last feedback and request are answered before we count
        alive = m.proc.poll() is None
        sim = m.server.stats
    foreign.close()
    counters = daemon_counters(m)
    log_text = daemon_log(m)
    ok, why = actuators_ok(m)
    return {
        "sent": sent,
        "total_junk": sum(sent.values()),
        "valid": valid,
        "param_values": len(answers(m, "PARAM_VALUE")),
        "alive": alive,
        "traceback": "Traceback" in log_text,
        "log_lines": len(log_text.splitlines()),
        "actuators_ok": ok,
        "actuators_why": why,
        "hover_error_m": hover_error_m(m, t_start, t_end + 0.5),
        "sim_feedback_sent": sim.feedback_sent,
        "sim_resent_feedback": sim.resent_feedback,
        "sim_commands": sim.commands,
        "counters": counters,
        "statustexts": m.statustexts(),
    }


# ------------------------------------------------------------------------------- flooding

FLOOD_CHILD = """
import random, socket, sys, time
sys.path.insert(0, {here!r})
import common
fd, host, port, rate, duration, seed = {fd}, {host!r}, {port}, {rate}, {duration}, {seed}
s = socket.socket(fileno=fd)
rng = random.Random(seed)
frames = common.valid_frames()
pool = [common.junk(rng, rng.choice(("random", "bitflip", "truncated")), frames) for _ in range(4000)]
pool += [common.junk(rng, "oversize", frames)[:1500] for _ in range(200)]
sent = 0
t0 = time.monotonic()
while True:
    now = time.monotonic() - t0
    if now >= duration:
        break
    due = int(now * rate) + 1
    while sent < due:
        try:
            s.sendto(pool[sent % len(pool)], (host, port))
        except OSError:
            pass
        sent += 1
    time.sleep(0.0005)
print(sent, time.monotonic() - t0, flush=True)
s.detach()
"""


def run_flood(workdir: Path, *, rate_hz: float, duration_s: float, seed: int = 2) -> dict:
    """Hover; then flood the daemon's ground-station port with junk from the GCS's own address
    (a child process shares that socket) at ``rate_hz`` for ``duration_s`` of wall time, while
    the lockstep flight goes on and a valid PARAM_REQUEST_READ goes every 10 periods."""
    import subprocess
    import sys

    m = hover_mission(workdir)
    latencies: list[float] = []
    valid = {"param_requests": 0}
    with m:
        srv = m.server

        def timed(msg) -> None:
            latencies.append(srv.clock() - srv.last_feedback_wall_s)

        m.run_until(4.0)
        srv.command_hooks.append(timed)
        count = {"n": 0}

        def probe(plant) -> None:
            count["n"] += 1
            if count["n"] % 10 == 0:
                request_read(m, valid["param_requests"] % 18)
                valid["param_requests"] += 1

        on_each_period(m, probe)
        host, port = m.daemon_address
        code = FLOOD_CHILD.format(
            here=str(Path(__file__).resolve().parent),
            fd=m.gcs.fileno(),
            host=host,
            port=port,
            rate=rate_hz,
            duration=duration_s,
            seed=seed,
        )
        resent0, t_flood0 = srv.stats.resent_feedback, srv.plant.t_s
        child = subprocess.Popen(
            [sys.executable, "-c", code], pass_fds=[m.gcs.fileno()], stdout=subprocess.PIPE, text=True
        )
        while child.poll() is None:
            m.run_until(srv.plant.t_s + 0.2)
        t_flood1 = srv.plant.t_s
        out = child.stdout.read().split()
        m.run_until(t_flood1 + 0.5)
        m.idle(0.3)
        m.settle(0.2)  # the last feedback and request are answered before we count
        alive = m.proc.poll() is None
        resent = srv.stats.resent_feedback - resent0
        sim_fb = srv.stats.feedback_sent
    counters = daemon_counters(m)
    log_text = daemon_log(m)
    lat = np.array(latencies) * 1000.0
    ok, why = actuators_ok(m)
    return {
        "junk_sent": int(out[0]) if out else 0,
        "flood_wall_s": float(out[1]) if len(out) > 1 else 0.0,
        "flood_sim_s": t_flood1 - t_flood0,
        "valid": valid,
        "param_values": len(answers(m, "PARAM_VALUE")),
        "ticks_during_test": len(latencies),
        "latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())},
        "resent_feedback": resent,
        "sim_feedback_sent": sim_fb,
        "alive": alive,
        "traceback": "Traceback" in log_text,
        "log_lines": len(log_text.splitlines()),
        "log_bytes": len(log_text),
        "actuators_ok": ok,
        "actuators_why": why,
        "hover_error_m": hover_error_m(m, t_flood0, t_flood1),
        "counters": counters,
    }
