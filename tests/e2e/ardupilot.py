"""Start and stop the real ArduCopter SITL for end-to-end tests, and play its physics side.

``ArduPilotSitl`` runs the binary named by ``HEXLINK_ARDUPILOT_SITL`` in a working directory
of its own (``scripts/`` holds the Lua bridge; eeprom.bin and logs land there too) and kills it
on exit. ``RestingPhysics`` is the JSON physics backend on UDP: it answers every 40-byte servo
packet with a vehicle at rest on the ground and keeps the servo packets it saw, with their
arrival times (``time.monotonic()``, s), so a test can look at the PWM ArduPilot outputs.
``MavlinkPeer`` is a small MAVLink 2 client on SITL's TCP port (pymavlink's generated class,
no mavutil) that keeps every message it reads with its arrival time.

Ports: instance ``-I n`` serves MAVLink on TCP 5760 + 10 n and sends physics to UDP
9002 + 10 n, so tests pick a free instance and do not collide with another SITL.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Self

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

ENV = "HEXLINK_ARDUPILOT_SITL"
ROOT = Path(__file__).resolve().parents[2]
BRIDGE = ROOT / "fc" / "ardupilot" / "hexlink.lua"
BRIDGE_PARM = ROOT / "fc" / "ardupilot" / "hexlink-sitl.parm"

SERVO_MAGIC = 18458
SERVO_PACKET = struct.Struct("<HHI16H")  # magic, frame_rate (Hz), frame_count, pwm[16] (µs)
GRAVITY_M_S2 = 9.80665


class SitlUnavailable(RuntimeError):
    """The SITL binary is not configured or not usable; the message says why (a skip reason)."""


def find_binary() -> Path:
    """The ArduCopter SITL binary from ``$HEXLINK_ARDUPILOT_SITL``; SitlUnavailable if unusable."""
    value = os.environ.get(ENV, "").strip()
    if not value:
        raise SitlUnavailable(f"{ENV} is not set (point it at an ArduCopter SITL binary)")
    path = Path(value)
    if not path.is_file():
        raise SitlUnavailable(f"{ENV}={value}: no such file")
    if not os.access(path, os.X_OK):
        raise SitlUnavailable(f"{ENV}={value}: not executable")
    return path


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 3, last: int = 40) -> int:
    """An instance number whose TCP 5760+10n and UDP 9002+10n are both free on 127.0.0.1."""
    for n in range(first, last):
        if _port_free(5760 + 10 * n, socket.SOCK_STREAM) and _port_free(9002 + 10 * n, socket.SOCK_DGRAM):
            return n
    raise SitlUnavailable(f"no free SITL instance between {first} and {last}")


@dataclass(frozen=True)
class ServoPacket:
    t_s: float           # arrival, time.monotonic()
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


class RestingPhysics:
    """JSON physics on UDP 127.0.0.1:9002+10n: a vehicle at rest, level, at the origin.

    Each servo packet gets one compact JSON line back, its timestamp advancing by
    1/frame_rate; the packets are kept in ``packets`` (newest last, bounded).
    """

    def __init__(self, port: int, keep: int = 200_000):
        self.port = port
        self.packets: deque[ServoPacket] = deque(maxlen=keep)
        self.bad_packets = 0
        self._t_s = 0.0
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.2)
        self._thread = threading.Thread(target=self._run, name=f"physics-{port}", daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def _state(self) -> bytes:
        state = {
            "timestamp": self._t_s,
            "imu": {"gyro": [0.0, 0.0, 0.0], "accel_body": [0.0, 0.0, -GRAVITY_M_S2]},
            "position": [0.0, 0.0, 0.0],
            "quaternion": [1.0, 0.0, 0.0, 0.0],
            "velocity": [0.0, 0.0, 0.0],
        }
        # compact: SITL's parser wants the value right after "key":
        return ("\n" + json.dumps(state, separators=(",", ":")) + "\n").encode()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.monotonic()
            if len(data) != SERVO_PACKET.size:
                self.bad_packets += 1
                continue
            magic, rate, count, *pwm = SERVO_PACKET.unpack(data)
            if magic != SERVO_MAGIC or rate == 0:
                self.bad_packets += 1
                continue
            self.packets.append(ServoPacket(t, rate, count, tuple(pwm)))
            self._t_s += 1.0 / rate
            try:
                self._sock.sendto(self._state(), addr)
            except OSError:
                return

    def wait_packets(self, n: int, timeout_s: float) -> bool:
        """True once ``n`` servo packets have arrived, False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while len(self.packets) < n:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True


@dataclass(frozen=True)
class Received:
    t_s: float           # arrival, time.monotonic()
    msg: object


class MavlinkPeer:
    """MAVLink 2 over TCP to SITL as ``sysid``/``compid``; a reader thread keeps what arrives."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 191, connect_timeout_s: float = 10.0):
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self._sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise SitlUnavailable(f"SITL did not open TCP {port} within {connect_timeout_s} s")
                time.sleep(0.05)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(0.2)
        self.codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.codec.robust_parsing = True
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: deque[Received] = deque(maxlen=100_000)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"mavlink-{port}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            t = time.monotonic()
            for msg in self._parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self.received.append(Received(t, msg))

    def send(self, msg) -> None:
        """Pack ``msg`` with this peer's ids and sequence and write it."""
        with self._lock:
            self._sock.sendall(msg.pack(self.codec))

    def of_type(self, name: str, since_s: float = 0.0) -> list[Received]:
        return [r for r in list(self.received) if r.t_s >= since_s and r.msg.get_type() == name]

    def texts(self, since_s: float = 0.0) -> list[str]:
        return [r.msg.text for r in self.of_type("STATUSTEXT", since_s)]

    def wait_for(self, predicate, timeout_s: float, since_s: float = 0.0, poll_s: float = 0.02):
        """The first received message (Received) after ``since_s`` for which ``predicate(msg)``;
        None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            items = list(self.received)
            for r in items[seen:]:
                if r.t_s >= since_s and predicate(r.msg):
                    return r
            seen = len(items)
            if time.monotonic() > deadline:
                return None
            time.sleep(poll_s)


class ArduPilotSitl:
    """The ArduCopter SITL binary in ``workdir`` (scripts/ = the bridge), killed on exit.

    ``defaults``: extra .parm files appended to the binary's ``copter.parm`` (found next to
    it when present) and the bridge's ``hexlink-sitl.parm``; ``extra_params`` a dict written
    as one more defaults file.
    """

    def __init__(self, workdir: Path, binary: Path | None = None, instance: int | None = None,
                 speedup: float = 1.0, scripts: tuple[Path, ...] = (BRIDGE,),
                 defaults: tuple[Path, ...] = (BRIDGE_PARM,), extra_params: dict[str, float] | None = None):
        self.binary = binary or find_binary()
        self.workdir = Path(workdir)
        self.instance = free_instance() if instance is None else instance
        self.speedup = speedup
        self.scripts = scripts
        self.defaults = defaults
        self.extra_params = extra_params or {}
        self.proc: subprocess.Popen | None = None
        self.log_path = self.workdir / "arducopter.log"

    @property
    def mavlink_port(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def physics_port(self) -> int:
        return 9002 + 10 * self.instance

    def start(self) -> None:
        scripts_dir = self.workdir / "scripts"
        scripts_dir.mkdir(parents=True, exist_ok=True)
        for s in self.scripts:
            shutil.copy(s, scripts_dir / Path(s).name)
        parms = []
        base = self.binary.parent / "copter.parm"
        if base.is_file():
            parms.append(base)
        parms.extend(Path(p) for p in self.defaults)
        if self.extra_params:
            extra = self.workdir / "extra.parm"
            extra.write_text("".join(f"{k} {v}\n" for k, v in self.extra_params.items()))
            parms.append(extra)
        cmd = [str(self.binary), "--model", "JSON:127.0.0.1", "--speedup", str(self.speedup),
               f"-I{self.instance}", "--home", "47.0,8.0,500,0",
               "--defaults", ",".join(str(p) for p in parms)]
        self._log = open(self.log_path, "wb")  # noqa: SIM115 -- lives as long as the process; closed in stop()
        self.proc = subprocess.Popen(cmd, cwd=self.workdir, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; always closes the log."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None

    def log_tail(self, n_bytes: int = 3000) -> str:
        try:
            return self.log_path.read_bytes()[-n_bytes:].decode(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
