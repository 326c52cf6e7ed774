"""Shared by bench/robustness/*.py and tests/test_robust*.py: junk generators and flight probes.

Pure generators (seeded ``random.Random``) make hostile datagrams from valid frames; the
probes read what a :class:`hexlink.mission.Mission` recorded (the daemon's shutdown counters,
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

from hexlink.mavlink import Codec, dialect as mav
from hexlink.mission import Mission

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
        g.encode(mav.MAVLink_set_position_target_local_ned_message(0, 1, 191, 1, 3576, 5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0)),
        g.encode(mav.MAVLink_command_long_message(1, 191, 400, 0, 0, 0, 0, 0, 0, 0, 0)),
        g.encode(mav.MAVLink_param_set_message(1, 191, b"X_KP", 999.0, 9)),
        g.encode(mav.MAVLink_set_attitude_target_message(0, 1, 191, 71, [0.9, 0.1, 0.3, 0.2], 0, 0, 0, 0)),
        v.encode(mav.MAVLink_local_position_ned_message(0, 3.0, 3.0, -3.0, 0, 0, 0)),
        v.encode(mav.MAVLink_attitude_quaternion_message(0, 0.9, 0.3, 0.1, 0.1, 0, 0, 0)),
    ]
    return out


def junk(rng: random.Random, kind: str, frames: list[bytes]) -> bytes:
    """One hostile datagram of ``kind`` (see :data:`KINDS`)."""
    if kind == "random":
        n = rng.randint(1, 300)
        data = bytearray(rng.getrandbits(8) for _ in range(n))
        if rng.random() < 0.5:
            data[0] = 0xFD  # look like a frame start
        return bytes(data)
    f = bytearray(rng.choice(frames))
    if kind == "bitflip":
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(f))
            f[i] ^= 1 << rng.randrange(8)
        if f == bytearray(rng.choice(frames)):
            f[-1] ^= 0x01
        return bytes(f)
    if kind == "truncated":
        return bytes(f[: rng.randrange(1, len(f))])
    if kind == "oversize":
        n = rng.choice((300, 1500, 9000, 65000))
        pad = bytes(rng.getrandbits(8) for _ in range(64)) * (n // 64 + 1)
        return bytes((f * (n // len(f) + 1))[:n]) if rng.random() < 0.5 else pad[:n]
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
