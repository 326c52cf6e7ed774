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

import bisect
import json
import math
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
    t_s: float  # arrival, time.monotonic()
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]
    sim_s: float = 0.0  # ArduPilot's clock at arrival: the physics time it last answered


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
            self.packets.append(ServoPacket(t, rate, count, tuple(pwm), self._t_s))
            self._t_s += 1.0 / rate
            try:
                self._sock.sendto(self._state(), addr)
            except OSError:
                return

    @property
    def t_s(self) -> float:
        """ArduPilot's clock: the physics time of the newest answer (s)."""
        return self._t_s

    def sim_at(self, wall_s: float) -> float:
        """ArduPilot's clock at wall time ``wall_s`` (that of the first servo packet after it)."""
        packets = list(self.packets)
        i = bisect.bisect_left([p.t_s for p in packets], wall_s)
        return packets[min(i, len(packets) - 1)].sim_s if packets else 0.0

    def sleep(self, span_s: float, timeout_s: float | None = None) -> None:
        """Wait until ArduPilot's clock has advanced ``span_s`` (a loaded machine slows SITL
        below real time; its timeouts and rates are on this clock). SitlUnavailable if it has
        not after ``timeout_s`` of wall time (default 10 × ``span_s`` + 5 s)."""
        end = self._t_s + span_s
        wall_s = 10.0 * span_s + 5.0 if timeout_s is None else timeout_s
        deadline = time.monotonic() + wall_s
        while self._t_s < end:
            if time.monotonic() > deadline:
                raise SitlUnavailable(f"ArduPilot's clock advanced less than {span_s:g} s in {wall_s:g} s of wall time")
            time.sleep(0.002)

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
    t_s: float  # arrival, time.monotonic()
    msg: object
    mission_s: float | None = None  # ChainFlight's ground-station link: mission time at arrival


class SitlRcInput:
    """A pilot's radio for ArduPilot SITL: RC channels 1–8 as SITL's UDP RC input takes them
    (UDP 5501 + 10 n for instance ``-I n``; 8 little-endian uint16 PWM values, 0 = keep), sent at
    ``rate_hz`` of wall time from a thread while entered. Starts at SITL's own defaults (sticks
    centred, throttle low, CH5 1800), so entering it changes nothing ArduPilot sees; :meth:`set`
    moves a channel, e.g. the flight-mode switch (FLTMODE_CH, CH5 by default)."""

    SITL_DEFAULTS = (1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800)  # AP_RCProtocol_UDP's

    def __init__(self, instance: int, rate_hz: float = 20.0):
        self.address = ("127.0.0.1", 5501 + 10 * instance)
        self.period_s = 1.0 / rate_hz
        self.pwm = list(self.SITL_DEFAULTS)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def set(self, channel: int, pwm: int) -> None:
        """Move RC ``channel`` (1-based) to ``pwm`` µs; sent at once and then with every packet."""
        with self._lock:
            self.pwm[channel - 1] = int(pwm)
        self._send()

    def _send(self) -> None:
        with self._lock:
            packet = struct.pack("<8H", *self.pwm)
        self.sock.sendto(packet, self.address)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._send()

    def __enter__(self) -> Self:
        self._thread = threading.Thread(target=self._run, name="sitl-rc", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.sock.close()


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

    def __init__(
        self,
        workdir: Path,
        binary: Path | None = None,
        instance: int | None = None,
        speedup: float = 1.0,
        scripts: tuple[Path, ...] = (BRIDGE,),
        defaults: tuple[Path, ...] = (BRIDGE_PARM,),
        extra_params: dict[str, float] | None = None,
    ):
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
        cmd = [
            str(self.binary),
            "--model",
            "JSON:127.0.0.1",
            "--speedup",
            str(self.speedup),
            f"-I{self.instance}",
            "--home",
            "47.0,8.0,500,0",
            "--defaults",
            ",".join(str(p) for p in parms),
        ]
        self._log = open(self.log_path, "wb")  # noqa: SIM115 -- lives as long as the process; closed in stop()
        self.proc = subprocess.Popen(
            cmd, cwd=self.workdir, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
        )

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


# ---------------------------------------------------------------------------------------------
# The whole chain: ground station -> hexlink daemon -> ArduPilot (bridge) -> JSON physics
# ---------------------------------------------------------------------------------------------

#: SITL's SERIAL1 (TCP 5762 + 10 n): a second MAVLink port, used by the test as a direct line to
#: ArduPilot (flight mode, script parameters) beside the daemon on SERIAL0.
SERIAL1_OFFSET = 2
COPTER_GUIDED, COPTER_LAND = 4, 9
MAV_MODE_FLAG_SAFETY_ARMED = 128


#: What every chain flight tells the daemon beyond the config under test. Its feedback timeout
#: is on the wall (a flight controller runs in real time), but SITL does not: a loaded machine
#: slows and pauses it, and a 0.2 s gap in ArduPilot's stream is then no fault (issue 21: a CI
#: machine that ran the suite 1.8× slower than this one failed the chain on "FLYING->FAILSAFE:
#: feedback lost" mid-mission). The PX4 chain uses 0.5 s for the same reason. Its autopilot
#: timeout (link.peer_timeout_s, default 3 s) likewise: SITL beats at 1 Hz of its own clock, which
#: a loaded 2-core machine slowed below a third of real time ("FLYING->DISARMED: autopilot
#: silent" mid-mission at load 7–10); the PX4 chain uses 10 s too. And the arm's (3 s): the
#: armed HEARTBEAT comes at 1 Hz of SITL's clock, which ran at 0.3 of real time with the chain on
#: one core beside three busy loops ("rejected: autopilot did not arm in time").
CHAIN_DAEMON = {
    "failsafe": {"feedback_timeout_s": 0.5},
    "link": {"peer_timeout_s": 10.0, "autopilot_arm_timeout_s": 10.0},
}


class _PlantAtMissionTime:
    """What :meth:`GroundStationScript._on_period` reads of a plant, on the mission's clock
    (physics time minus the moment the mission started)."""

    __slots__ = ("t_s", "state", "omega", "omega_cmd")

    def __init__(self, t_s: float, plant) -> None:
        self.t_s, self.state, self.omega, self.omega_cmd = t_s, plant.state, plant.omega, plant.omega_cmd


class ChainFlight:
    """The real chain in one context manager; everything it starts is stopped on exit.

    - the JSON physics (:class:`sitl.ardupilot_json.ArduPilotJsonSim` on UDP 9002 + 10 n) in a
      thread of this process, so the true state is at hand each frame;
    - ArduCopter SITL (``--model JSON:127.0.0.1 --speedup speedup``) with ``scripts`` in
      ``scripts/`` and ``defaults`` (+ ``extra_params``) after copter.parm;
    - the real daemon, ``python -m hexlink.cli run --vehicle tcp:127.0.0.1:5760+10n --gcs
      udpout:127.0.0.1:P`` (a subprocess; :meth:`kill_daemon` kills it in flight);
    - a scripted ground station (:class:`sitl.script.GroundStationScript`) on UDP P whose clock
      is physics time from :meth:`start_mission` on; its trace is sampled at ``trace_rate_hz``
      of physics time (true state);
    - ``ap``: a :class:`MavlinkPeer` (255/190) on SITL's SERIAL1 for what a ground station tells
      ArduPilot itself (mode, PARAM_SET).

    ``samples`` keeps (physics t, z, vz, tilt°) of the true state every frame after
    :meth:`record_samples` (for the fallback's touchdown).
    """

    def __init__(
        self,
        workdir: Path,
        config_path: Path,
        *,
        binary: Path | None = None,
        speedup: float = 1.0,
        scripts: tuple[Path, ...] = (BRIDGE,),
        defaults: tuple[Path, ...] = (BRIDGE_PARM,),
        extra_params: dict[str, float] | None = None,
        overrides: dict | None = None,
        trace_rate_hz: float = 250.0,
        wall_timeout_s: float = 300.0,
    ):
        import tomllib

        from hexlink.config import config_from_dict

        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        raw = tomllib.loads(Path(config_path).read_text("utf-8"))
        self.config_dict = _merge(_merge(raw, CHAIN_DAEMON), overrides or {})
        self.cfg = config_from_dict(self.config_dict, str(config_path))
        self.sitl = ArduPilotSitl(
            self.workdir, binary=binary, speedup=speedup, scripts=scripts, defaults=defaults, extra_params=extra_params
        )
        self.trace_period_s = 1.0 / trace_rate_hz
        self.wall_deadline = time.monotonic() + wall_timeout_s
        self.t0_s: float | None = None  # physics time of mission t = 0
        self._next_trace_s = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.samples: list[tuple[float, float, float, float]] = []
        self.positions: list[tuple[float, float, float, float]] = []  # (t, x, y, z) while recording
        self._record = False
        self.daemon: subprocess.Popen | None = None
        self.ap: MavlinkPeer | None = None
        self.gcs_messages: list[Received] = []
        self.loop_error: BaseException | None = None

    # -- lifecycle -------------------------------------------------------------------------------
    def __enter__(self) -> Self:
        import tomli_w

        from hexlink.link.codec import Codec
        from hexlink.service.transport import UdpLink
        from sitl.ardupilot_json import ArduPilotJsonServer, ArduPilotJsonSim
        from sitl.mission import free_udp_port
        from sitl.script import GCS_COMPONENT, GCS_SYSTEM, GroundStationScript

        chain = self

        class _Script(GroundStationScript):
            def send(self, msg) -> None:
                chain._gcs_send(msg)

        self.script = _Script(self.cfg)
        self.sim = ArduPilotJsonSim(self.cfg, observer=self._observe)
        self.server = ArduPilotJsonServer(self.sim, f"udpin:127.0.0.1:{self.sitl.physics_port}").__enter__()
        try:
            gcs_port = free_udp_port()
            self.gcs = UdpLink(f"udpin:127.0.0.1:{gcs_port}").__enter__()
            self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
            self.daemon_address = None
            self._thread = threading.Thread(target=self._loop, name="chain-physics-gcs", daemon=True)
            self._thread.start()
            self.sitl.start()
            cfg_file = self.workdir / "daemon.toml"
            cfg_file.write_text(tomli_w.dumps(self.config_dict), "utf-8")
            self.daemon_log_path = self.workdir / "daemon.log"
            self._daemon_log = open(self.daemon_log_path, "w")  # noqa: SIM115 -- closed in __exit__
            import sys

            cmd = [
                sys.executable,
                "-m",
                "hexlink.cli",
                "run",
                "--config",
                str(cfg_file),
                "--vehicle",
                f"tcp:127.0.0.1:{self.sitl.mavlink_port}",
                "--gcs",
                f"udpout:127.0.0.1:{gcs_port}",
            ]
            self.daemon_cmd = cmd
            self.daemon = subprocess.Popen(
                cmd,
                stdout=self._daemon_log,
                stderr=subprocess.STDOUT,
                cwd=ROOT,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                start_new_session=True,
            )
            self.ap = MavlinkPeer(
                self.sitl.mavlink_port + SERIAL1_OFFSET, sysid=255, compid=190, connect_timeout_s=60.0
            )
            self._beat = threading.Thread(target=self._ap_heartbeat, name="ap-heartbeat", daemon=True)
            self._beat.start()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.kill_daemon()
        if self.ap is not None:
            self.ap.close()
        self.sitl.stop()
        if getattr(self, "_thread", None) is not None:
            self._thread.join(timeout=2.0)
        if getattr(self, "gcs", None) is not None:
            self.gcs.__exit__(None, None, None)
        self.server.__exit__(None, None, None)
        if getattr(self, "_daemon_log", None) is not None:
            self._daemon_log.close()
            self._daemon_log = None

    def kill_daemon(self) -> None:
        """SIGKILL the daemon (as a crash would) and reap it; nothing if it is not running."""
        if self.daemon is not None and self.daemon.poll() is None:
            self._daemon_killed = True
            self.daemon.kill()
            self.daemon.wait(timeout=5.0)

    def stop_daemon(self) -> None:
        """SIGSTOP the daemon (a stall: the process lives, sends nothing)."""
        if self.daemon is not None and self.daemon.poll() is None:
            os.killpg(self.daemon.pid, signal.SIGSTOP)

    def continue_daemon(self) -> None:
        if self.daemon is not None and self.daemon.poll() is None:
            os.killpg(self.daemon.pid, signal.SIGCONT)

    # -- the physics/GCS thread ------------------------------------------------------------------
    def _loop(self) -> None:
        last_beat = time.monotonic()
        try:
            while not self._stop.is_set():
                self.server.poll_once(0.005)
                self._drain_gcs()
                # the script's HEARTBEAT is on physics time, the daemon's failsafe.gcs_timeout_s
                # on the wall: when a loaded machine slows SITL below a third of real time, one
                # more per wall second keeps the link (a real ground station beats on the wall)
                now = time.monotonic()
                if now - last_beat >= 1.0 and self.daemon_address is not None:
                    last_beat = now
                    self._gcs_send(self.script.gcs_heartbeat())
        except BaseException as e:  # surfaced by check()
            self.loop_error = e

    def _drain_gcs(self) -> None:
        for data, addr in self.gcs.receive():
            t = time.monotonic()
            for m in self.codec.decode(data):
                if m.get_srcComponent() == self.cfg.link.component_id:
                    self.daemon_address = addr
                self.gcs_messages.append(Received(t, m, self.mission_t_s()))
                self.script.on_gcs_message(m)

    def _gcs_send(self, msg) -> None:
        if self.daemon_address is not None:
            self.gcs.send(self.codec.encode(msg), self.daemon_address)

    def _observe(self, sim) -> None:
        t = sim.t_s
        if self._record:
            s = sim.plant.state
            c = max(-1.0, min(1.0, 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])))
            self.samples.append((t, s[2], s[5], math.degrees(math.acos(c))))
            self.positions.append((t, s[0], s[1], s[2]))
        if self.t0_s is None:
            # before the mission: keep the daemon's GCS link alive (1 Hz of physics time)
            if t >= self._next_trace_s and self.daemon_address is not None:
                self._next_trace_s = t + 1.0
                self._gcs_send(self.script.gcs_heartbeat())
            return
        # rounded to the ns: physics time is k/frame_rate exactly, t − t0 in floats is not, and a
        # sample at 28.999999999999993 would carry the setpoint commanded at 29 into the window before
        t_mission = round(t - self.t0_s, 9)
        if t_mission >= self._next_trace_s - 1e-9:
            self._next_trace_s += self.trace_period_s
            self.script._on_period(_PlantAtMissionTime(t_mission, sim.plant))

    def _ap_heartbeat(self) -> None:
        while not self._stop.is_set():
            try:
                self.ap.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            except OSError:
                return
            self._stop.wait(1.0)

    # -- what a test does ------------------------------------------------------------------------
    def check(self) -> None:
        """Raise if the physics thread died, the daemon exited or the wall budget is spent."""
        if self.loop_error is not None:
            raise RuntimeError(f"physics/GCS thread failed: {self.loop_error!r}")
        if self.daemon is not None and self.daemon.poll() is not None and not getattr(self, "_daemon_killed", False):
            raise RuntimeError(f"daemon exited with {self.daemon.returncode}:\n{self.daemon_log_tail()}")
        if time.monotonic() > self.wall_deadline:
            raise TimeoutError("chain flight exceeded its wall-clock budget")

    def daemon_log_tail(self, n: int = 3000) -> str:
        try:
            return self.daemon_log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def gcs_texts(self, since_s: float = 0.0) -> list[str]:
        return [r.msg.text for r in list(self.gcs_messages) if r.t_s >= since_s and r.msg.get_type() == "STATUSTEXT"]

    def wait(self, predicate, timeout_s: float, what: str, poll_s: float = 0.02) -> None:
        """Wait (wall time) until ``predicate()``; RuntimeError naming ``what`` and the logs if not."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            self.check()
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"timed out ({timeout_s:g} s) waiting for {what}\n--- daemon:\n"
                    f"{self.daemon_log_tail()}\n--- SITL:\n{self.sitl.log_tail()}"
                )
            time.sleep(poll_s)

    def wait_ap_text(self, fragment: str, timeout_s: float) -> Received:
        r = self.ap.wait_for(lambda m: m.get_type() == "STATUSTEXT" and fragment in m.text, timeout_s)
        if r is None:
            raise RuntimeError(
                f"no STATUSTEXT with {fragment!r} from ArduPilot within {timeout_s:g} s\n{self.sitl.log_tail()}"
            )
        return r

    def ap_command(self, cmd: int, *params: float, timeout_s: float = 10.0) -> int | None:
        """COMMAND_LONG to ArduPilot 1/1 on SERIAL1; its COMMAND_ACK result (None: none)."""
        p = list(params) + [0.0] * (7 - len(params))
        since = time.monotonic()
        self.ap.send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        ack = self.ap.wait_for(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout_s=timeout_s, since_s=since
        )
        return None if ack is None else ack.msg.result

    def set_mode(self, custom_mode: int, timeout_s: float = 10.0) -> None:
        """ArduCopter flight mode (MAV_CMD_DO_SET_MODE), confirmed by its HEARTBEAT."""
        result = self.ap_command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        if result != mav.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"ArduPilot refused mode {custom_mode}: result {result}")
        since = time.monotonic()
        if (
            self.ap.wait_for(
                lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == custom_mode,
                timeout_s,
                since_s=since,
            )
            is None
        ):
            raise RuntimeError(f"HEARTBEAT never showed mode {custom_mode}")

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        """PARAM_SET on SERIAL1; the PARAM_VALUE ArduPilot answers with (RuntimeError if none)."""
        since = time.monotonic()
        self.ap.send(mav.MAVLink_param_set_message(1, 1, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32))
        r = self.ap.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout_s, since_s=since)
        if r is None:
            raise RuntimeError(f"no PARAM_VALUE for {name} after PARAM_SET")
        return r.msg.param_value

    def arm_through_daemon(self, timeout_s: float = 30.0) -> None:
        """The ground station's arm to the daemon (it forwards to ArduPilot); waits for IDLE."""
        link = self.cfg.link
        since = time.monotonic()
        self._gcs_send(
            mav.MAVLink_command_long_message(
                link.system_id, link.component_id, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
        )
        self.wait(
            lambda: any("->IDLE" in t for t in self.gcs_texts(since)), timeout_s, "the daemon to go IDLE after arm"
        )

    def start_mission(self) -> None:
        """Mission time 0 is now (physics time); the trace starts."""
        self._next_trace_s = 0.0
        self.t0_s = self.sim.t_s

    def mission_t_s(self) -> float:
        return -math.inf if self.t0_s is None else round(self.sim.t_s - self.t0_s, 9)

    def run_until(self, t_s: float) -> None:
        """Wait until mission time ``t_s`` (physics runs at ArduPilot's pace)."""
        self.wait(lambda: self.mission_t_s() >= t_s, self.wall_deadline - time.monotonic(), f"mission t = {t_s:g} s")

    def record_samples(self, on: bool = True) -> None:
        self._record = on


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
