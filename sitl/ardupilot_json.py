"""The simulator as ArduPilot SITL's physics: ArduPilot's JSON physics interface.

ArduPilot started with ``--model JSON:127.0.0.1`` sends one binary servo packet per physics
step to UDP 9002 and waits for one JSON line back (ArduPilot ``libraries/SITL/SIM_JSON.cpp``,
``libraries/SITL/examples/JSON/readme.md``). This module is that other side, around the same
:class:`sitl.plant.Plant` the MAVLink face uses (ground, wind, gusts, faults, mismatch and
sensor noise behave the same; no physics of its own).

Servo packet (little-endian): ``uint16 magic = 18458, uint16 frame_rate (Hz), uint32
frame_count, uint16 pwm[16] (µs)`` — 40 bytes; with ``SERVO_32_ENABLE`` magic 29569 and
``pwm[32]`` — 72 bytes. Anything else (wrong magic, wrong size for the magic, frame_rate 0)
is counted in :class:`JsonStats` and gets no answer.

Lockstep, packet by packet (:meth:`ArduPilotJsonSim.handle_packet`):

- a new frame_count: the PWM becomes the rotor command, the physics advances exactly
  ``1/frame_rate`` s (in equal sub-steps no longer than ``1/sim.physics_rate_hz``), and the
  new state goes back;
- the same frame_count again (ArduPilot resends after 1 s without an answer): the last answer
  is sent again, nothing steps;
- a smaller frame_count: ArduPilot restarted — the physics goes back to its initial state
  (time 0) and says so in the log, then the packet is handled as a new frame;
- a jump forward: frames were lost; counted, handled as one new frame.

PWM → rotor: rotor i follows PWM channel ``sim.ardupilot_json.rotor_channels[i]`` (1-based);
``Ω_cmd = clamp((pwm − pwm_min_us)/(pwm_max_us − pwm_min_us), 0, 1) · Ω_max``; pwm 0 (no
output) is 0, and a channel the packet does not carry is 0 (counted).

Answer: ``"\\n" + compact JSON + "\\n"`` (one line; the leading newline because SIM_JSON
parses the text between the last two newlines it has buffered, so a reply without one in
front is only read when the next reply arrives). Keys, all SI::

    timestamp        physics time, s (exactly k/frame_rate after k frames at a constant rate)
    imu.gyro         body rates, FRD, rad/s
    imu.accel_body   specific force (what an accelerometer reads), body FRD, m/s²:
                     (0, 0, −g) level at rest
    position         NED from the origin, m
    quaternion       attitude w, x, y, z, body FRD → NED
    velocity         NED, m/s

JSON is compact (``separators=(",", ":")``): SIM_JSON's parser reads each value directly
after ``"key":`` and fails on a space ("Failed to parse Vector3f for imu/gyro").

Sensor noise (``sim.*_noise``) is drawn once per answer, on position, velocity, attitude and
rates as on the MAVLink face; the specific force carries none.

Specific force comes from the plant's own derivative at the reported state (rotor force plus
drag over mass, i.e. dv/dt − g), not from differences of velocities; resting on the ground it
is exactly R(q)ᵀ·(0, 0, −g) — (0, 0, −g) since the ground holds the vehicle level. One
exception: in the frame where the vehicle touches down the ground removes the downward velocity
at once (an impulse no derivative holds), and the face reports that frame's mean acceleration
``Δv/Δt − g`` instead (counted in ``JsonStats.touchdowns``), so ArduPilot's EKF, which integrates
the IMU, sees the vehicle stop.
"""

from __future__ import annotations

import json
import logging
import math
import selectors
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Self

from hexlink.config import Config, ScenarioConfig
from hexlink.service.transport import Address, UdpLink
from sitl import physics
from sitl.physics import State
from sitl.plant import Plant, StateCsvLog

log = logging.getLogger(__name__)

MAGIC_16 = 18458
MAGIC_32 = 29569
PACKET_16 = struct.Struct("<HHI16H")  # 40 bytes
PACKET_32 = struct.Struct("<HHI32H")  # 72 bytes
_SIZES = {MAGIC_16: PACKET_16, MAGIC_32: PACKET_32}
LOG_REPEAT_S = 5.0

Vec3 = tuple[float, float, float]


class PacketError(ValueError):
    """A datagram that is not a servo packet; ``kind`` is "size", "magic" or "frame_rate"."""

    def __init__(self, kind: str, problem: str):
        super().__init__(problem)
        self.kind = kind


@dataclass(frozen=True)
class ServoPacket:
    """One decoded servo packet: ArduPilot's physics rate (Hz), frame counter, PWM (µs)."""

    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def decode_servo_packet(data: bytes) -> ServoPacket:
    """Bytes of one datagram → :class:`ServoPacket`; :class:`PacketError` if it is not one."""
    if len(data) < 2:
        raise PacketError("size", f"{len(data)} bytes: too short for a servo packet")
    (magic,) = struct.unpack_from("<H", data)
    layout = _SIZES.get(magic)
    if layout is None:
        raise PacketError("magic", f"magic {magic} is neither {MAGIC_16} (16 channels) nor {MAGIC_32} (32)")
    if len(data) != layout.size:
        raise PacketError("size", f"{len(data)} bytes with magic {magic}: expected {layout.size}")
    _, rate, count, *pwm = layout.unpack(data)
    if rate == 0:
        raise PacketError("frame_rate", "frame_rate 0: no time step")
    return ServoPacket(rate, count, tuple(pwm))


def encode_servo_packet(
    frame_rate_hz: int, frame_count: int, pwm_us: tuple[int, ...] | list[int], channels: int = 16
) -> bytes:
    """A servo packet as ArduPilot sends it (``channels`` 16 or 32; missing PWM are 0)."""
    if channels not in (16, 32):
        raise ValueError("channels must be 16 or 32")
    if len(pwm_us) > channels:
        raise ValueError(f"{len(pwm_us)} PWM values for {channels} channels")
    pwm = list(pwm_us) + [0] * (channels - len(pwm_us))
    layout, magic = (PACKET_16, MAGIC_16) if channels == 16 else (PACKET_32, MAGIC_32)
    return layout.pack(magic, frame_rate_hz, frame_count, *pwm)


def pwm_to_omega(
    pwm_us: tuple[int, ...],
    rotor_channels: tuple[int, ...],
    pwm_min_us: float,
    pwm_max_us: float,
    omega_max_rad_s: float,
) -> tuple[tuple[float, ...], int]:
    """Rotor speed commands (rad/s, rotor 1 first) from the packet's PWM (µs).

    Returns (commands, number of rotors whose channel the packet does not carry — those get 0).
    """
    span = pwm_max_us - pwm_min_us
    out = []
    missing = 0
    for ch in rotor_channels:
        if ch > len(pwm_us):
            missing += 1
            out.append(0.0)
            continue
        pwm = pwm_us[ch - 1]
        if pwm <= 0 or pwm <= pwm_min_us:
            out.append(0.0)
        elif pwm >= pwm_max_us:
            out.append(omega_max_rad_s)
        else:
            out.append((pwm - pwm_min_us) / span * omega_max_rad_s)
    return tuple(out), missing


#: What the IMU's accelerometer reads (body FRD, m/s²); one implementation for every face.
specific_force_frd = physics.specific_force_frd


def encode_sensor_json(
    timestamp_s: float,
    gyro_frd_rad_s: Vec3,
    accel_body_frd_m_s2: Vec3,
    position_ned_m: Vec3,
    quat_wxyz: tuple[float, float, float, float],
    velocity_ned_m_s: Vec3,
) -> bytes:
    """One answer: ``b"\\n" + compact JSON + b"\\n"``; ValueError on a non-finite number."""
    obj = {
        "timestamp": timestamp_s,
        "imu": {"gyro": list(gyro_frd_rad_s), "accel_body": list(accel_body_frd_m_s2)},
        "position": list(position_ned_m),
        "quaternion": list(quat_wxyz),
        "velocity": list(velocity_ned_m_s),
    }
    return b"\n" + json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("ascii") + b"\n"


@dataclass
class JsonStats:
    """What the face did with the datagrams it got."""

    datagrams: int = 0  #: everything received
    frames: int = 0  #: new frames: each stepped the physics by 1/frame_rate
    duplicates: int = 0  #: repeated frame_count: last answer resent, no step
    restarts: int = 0  #: frame_count went back: physics reset to the initial state
    lost_frames: int = 0  #: frame_count jumped forward by more than 1 (sum of the gaps)
    bad_magic: int = 0
    bad_size: int = 0
    bad_frame_rate: int = 0
    missing_channels: int = 0  #: packets that lacked a configured rotor channel (those rotors: 0)
    nonfinite_state: int = 0  #: states that could not be encoded (no answer)
    touchdowns: int = 0  #: frames in which the vehicle touched down (specific force = the frame's Δv/Δt − g)
    rate_changes: int = 0  #: frame_rate differed from the previous packet's
    frame_rate_hz: int = 0  #: the latest packet's frame_rate
    channels: int = 0  #: PWM channels in the latest packet (16 or 32)

    @property
    def ignored(self) -> int:
        """Datagrams dropped without an answer (not servo packets)."""
        return self.bad_magic + self.bad_size + self.bad_frame_rate


class ArduPilotJsonSim:
    """The JSON physics face without I/O: :meth:`handle_packet` (bytes in → answer bytes or None).

    ``cfg``: the whole config (``vehicle``, ``sim`` and ``sim.ardupilot_json`` are read);
    ``scenario`` replaces ``cfg.sim.scenario``. ``observer(sim)`` is called after every new
    frame (the plant has stepped, :attr:`last_reply` holds the answer) — for logs and tests.
    Config problems raise :class:`hexlink.errors.ConfigError` here.

    The plant is rebuilt (state, rotor speeds, gusts, random streams and time carried over)
    when ArduPilot's frame_rate changes — its sub-step rate is frame_rate · n, n ≥ 1 the least
    that keeps sub-steps no longer than ``1/sim.physics_rate_hz``.
    """

    def __init__(
        self,
        cfg: Config,
        scenario: ScenarioConfig | None = None,
        *,
        source: str = "<config>",
        observer: Callable[[ArduPilotJsonSim], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.cfg = cfg
        self.scenario = scenario if scenario is not None else cfg.sim.scenario
        self.face = cfg.sim.ardupilot_json
        self.source = source
        self.observer = observer
        self.clock = clock
        self.stats = JsonStats()
        self.plant = Plant(cfg.vehicle, cfg.sim, self.scenario, source=source)  # validates now
        self._plant_rate_hz = cfg.sim.physics_rate_hz
        self._substeps = 1
        self._t = Fraction(0)
        self._last_count: int | None = None
        self.last_reply: bytes | None = None
        self._log_last: dict[str, float] = {}

    # -- time ---------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Physics time (s): the sum of 1/frame_rate over the frames since the (re)start."""
        return float(self._t)

    @property
    def substeps(self) -> int:
        """Plant steps per frame at the current frame_rate."""
        return self._substeps

    # -- helpers ------------------------------------------------------------------------------
    def _warn(self, key: str, msg: str, *args: object) -> None:
        now = self.clock()
        last = self._log_last.get(key)
        if last is not None and now - last < LOG_REPEAT_S:
            return
        self._log_last[key] = now
        log.warning(msg, *args)

    def _make_plant(self, rate_hz: float) -> Plant:
        sim = self.cfg.sim.model_copy(update={"physics_rate_hz": float(rate_hz), "feedback_rate_hz": float(rate_hz)})
        return Plant(self.cfg.vehicle, sim, self.scenario, source=self.source)

    def _retime(self, frame_rate_hz: int) -> None:
        """Make the plant step at frame_rate · n (n sub-steps per frame)."""
        n = max(1, math.ceil(self.cfg.sim.physics_rate_hz / frame_rate_hz - 1e-9))
        rate = frame_rate_hz * n
        self._substeps = n
        if rate == self._plant_rate_hz:
            return
        old, new = self.plant, self._make_plant(rate)
        new.state, new.omega, new.omega_cmd = old.state, old.omega, old.omega_cmd
        new.gust_ned_m_s = old.gust_ned_m_s
        # the seeded random streams go on where they were (a restart re-seeds them)
        new._gust_rng, new._noise_rng = old._gust_rng, old._noise_rng
        # fault times count plant steps: keep the plant's clock on physics time
        new.steps = round(self._t * rate)
        self.plant = new
        self._plant_rate_hz = rate

    def reset(self) -> None:
        """Back to the initial state at time 0 (a fresh plant: initial state, re-seeded noise)."""
        self.plant = self._make_plant(self._plant_rate_hz)
        self._t = Fraction(0)
        self._last_count = None
        self.last_reply = None

    def _answer(self, before: State | None = None, frame_s: float = 0.0) -> bytes | None:
        plant = self.plant
        fb = plant.feedback()
        wind = tuple(w + g for w, g in zip(plant.wind_ned_m_s, plant.gust_ned_m_s))
        s = plant.state
        if (
            before is not None
            and frame_s > 0.0
            and plant.params.ground
            and before[physics.IZ] < 0.0
            and s[physics.IZ] == 0.0
        ):
            # touchdown in this frame: the ground took the downward velocity at once (inelastic,
            # sitl.physics.step), an impulse the state's derivative does not contain. Report the
            # frame's mean acceleration Δv/Δt instead, so an estimator integrating the IMU sees
            # the stop (otherwise ArduPilot's EKF keeps the descent speed and believes the
            # vehicle sinks below the ground while it rests on it).
            a = tuple((s[physics.IVX + k] - before[physics.IVX + k]) / frame_s for k in range(3))
            accel = physics.ned_to_body(
                s[physics.IQW : physics.IQZ + 1], (a[0], a[1], a[2] - plant.params.gravity_m_s2)
            )
            self.stats.touchdowns += 1
        else:
            accel = specific_force_frd(s, plant.omega, plant.params, wind)
        try:
            return encode_sensor_json(
                self.t_s, fb.rate_frd_rad_s, accel, fb.position_ned_m, fb.quat_wxyz, fb.velocity_ned_m_s
            )
        except ValueError:
            self.stats.nonfinite_state += 1
            self._warn("nonfinite", "physics state is not finite at t = %.6f s; no answer", self.t_s)
            return None

    # -- the protocol -------------------------------------------------------------------------
    def handle_packet(self, data: bytes) -> bytes | None:
        """One datagram from ArduPilot → the answer to send back (None: send nothing)."""
        st = self.stats
        st.datagrams += 1
        try:
            pkt = decode_servo_packet(data)
        except PacketError as exc:
            if exc.kind == "magic":
                st.bad_magic += 1
            elif exc.kind == "frame_rate":
                st.bad_frame_rate += 1
            else:
                st.bad_size += 1
            self._warn("bad-" + exc.kind, "ignored a datagram that is not a servo packet: %s", exc)
            return None

        last = self._last_count
        if last is not None and pkt.frame_count == last:
            st.duplicates += 1
            return self.last_reply
        if last is not None and pkt.frame_count < last:
            st.restarts += 1
            log.warning(
                "ArduPilot restarted (frame_count %d after %d): physics reset to the initial state",
                pkt.frame_count,
                last,
            )
            self.reset()
            last = None
        elif last is not None and pkt.frame_count > last + 1:
            st.lost_frames += pkt.frame_count - last - 1

        if pkt.frame_rate_hz != st.frame_rate_hz:
            if st.frame_rate_hz:
                st.rate_changes += 1
                log.info("ArduPilot frame_rate %d Hz -> %d Hz", st.frame_rate_hz, pkt.frame_rate_hz)
            else:
                log.info("ArduPilot servo packets: frame_rate %d Hz, %d channels", pkt.frame_rate_hz, len(pkt.pwm_us))
            st.frame_rate_hz = pkt.frame_rate_hz
        st.channels = len(pkt.pwm_us)
        self._retime(pkt.frame_rate_hz)

        face = self.face
        cmd, missing = pwm_to_omega(
            pkt.pwm_us, face.rotor_channels, face.pwm_min_us, face.pwm_max_us, self.cfg.vehicle.omega_max_rad_s
        )
        if missing:
            st.missing_channels += 1
            self._warn(
                "channels",
                "a configured rotor channel is beyond the packet's %d channels: that rotor gets 0",
                len(pkt.pwm_us),
            )
        self.plant.set_command(cmd)
        before = self.plant.state
        self.plant.step(self._substeps)
        self._t += Fraction(1, pkt.frame_rate_hz)
        self._last_count = pkt.frame_count
        st.frames += 1
        self.last_reply = self._answer(before, 1.0 / pkt.frame_rate_hz)
        if self.observer is not None:
            self.observer(self)
        return self.last_reply


class ArduPilotJsonServer:
    """:class:`ArduPilotJsonSim` on a UDP socket (``udpin:HOST:PORT``); a context manager.

    Every datagram is answered, if at all, to the address it came from (SIM_JSON listens on
    the port it sent from). ``log_path``: CSV of the true state, one row per frame.
    """

    def __init__(self, sim: ArduPilotJsonSim, listen_url: str | None = None, log_path: str | Path | None = None):
        self.sim = sim
        self.listen_url = listen_url or sim.face.listen_url
        self.link = UdpLink(self.listen_url)
        if self.link.mode != "udpin":
            raise ValueError(f"{self.listen_url}: the JSON face listens (udpin:HOST:PORT); ArduPilot sends first")
        self.log_path = Path(log_path) if log_path is not None else None
        self.peer: Address | None = None
        self.send_failures = 0
        self._csv: StateCsvLog | None = None
        self._sel: selectors.BaseSelector | None = None
        self._user_observer = sim.observer

    def __enter__(self) -> Self:
        self.link.__enter__()
        try:
            if self.log_path is not None:
                self._csv = StateCsvLog(self.log_path).__enter__()
                user = self._user_observer
                csv_log = self._csv

                def _observe(sim: ArduPilotJsonSim) -> None:
                    csv_log.write(sim.plant)
                    if user is not None:
                        user(sim)

                self.sim.observer = _observe
            self._sel = selectors.DefaultSelector()
            self._sel.register(self.link.fileno(), selectors.EVENT_READ)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        log.info("sitl: ArduPilot JSON physics on %s", self.listen_url)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        if self._csv is not None:
            self._csv.__exit__(None, None, None)
            self._csv = None
            self.sim.observer = self._user_observer
        self.link.__exit__(None, None, None)

    @property
    def local_address(self) -> Address:
        return self.link.local_address

    def poll_once(self, timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for datagrams and answer each; never raises on bad input."""
        assert self._sel is not None, "ArduPilotJsonServer used outside its context"
        if not self._sel.select(timeout_s):
            return
        for data, addr in self.link.receive():
            reply = self.sim.handle_packet(data)
            if reply is None:
                continue
            if addr != self.peer:
                log.info("sitl: ArduPilot at %s:%d", addr[0], addr[1])
                self.peer = addr
            if not self.link.send(reply, addr):
                self.send_failures += 1

    def run(
        self, stop_event: threading.Event | None = None, *, duration_s: float | None = None, poll_s: float = 0.05
    ) -> None:
        """Serve until ``stop_event`` is set or ``duration_s`` of physics time has passed."""
        while True:
            if stop_event is not None and stop_event.is_set():
                return
            if duration_s is not None and self.sim.t_s >= duration_s - 1e-12:
                return
            self.poll_once(poll_s)
