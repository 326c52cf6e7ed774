"""The simulator as PX4's physics: PX4's ``simulator_mavlink`` over TCP, in lockstep.

PX4 SITL (airframe ``none_*``) connects as a TCP client to the physics on port 4560. This face
listens there, and for each connection:

- resets the plant to its initial state (a restarted PX4 starts a new flight; logged), then
  sends HEARTBEAT, HIL_SENSOR and HIL_GPS for t = 0;
- until PX4's first HIL_ACTUATOR_CONTROLS, free-runs: one period per period of wall time with
  the rotors held (PX4 outputs nothing before its estimator and controllers have run on
  sensor data; Gazebo's plugin does the same);
- then answers every HIL_ACTUATOR_CONTROLS with one physics period (``1 / sim.feedback_rate_hz``,
  i.e. ``sim.physics_rate_hz / sim.feedback_rate_hz`` RK4 steps of the same
  :class:`sitl.plant.Plant` the MAVLink face uses) and the sensors of the new state:
  HIL_SENSOR every period, HIL_GPS every ``1 / gps_rate_hz``, HEARTBEAT every second, all of
  simulated time. HIL_SENSOR's ``time_usec`` is the simulated time plus ``time_offset_us``
  (1 s: PX4 reads a timestamp of 0 as "none"), which PX4 takes as its clock in lockstep, so it
  advances by exactly one period per actuator message.

Strict lockstep waits for ever for the next HIL_ACTUATOR_CONTROLS (PX4 in direct-actuator mode
only outputs when its companion publishes ActuatorMotors). ``lockstep_timeout_s`` (opt-in)
advances a stalled chain one period per timeout with the held command, counted.

Rotor commands: with the armed bit (``mode & MAV_MODE_FLAG_SAFETY_ARMED``, 128) set,
``Ω_cmd,i = clamp(controls[i−1], 0, 1)·Ω_max`` for rotors 1..6 (a non-finite control counts as
0 and is counted); without it the rotors are commanded to 0 (a disarmed ESC does not spin).

Sensors (all body FRD, from the true state; each with its own seeded Gaussian noise,
:class:`Px4FaceConfig`):

- gyro: body rates, rad/s;
- accelerometer: specific force ``Rᵀ(a − g)``, m/s² — ``(0, 0, −g)`` level at rest. ``a`` is the
  plant's own derivative (0 while the ground holds the vehicle);
- magnetometer: ``Rᵀ·B_ned``, gauss, with a fixed NED field for the home location: by default
  the one PX4's own World Magnetic Model tables give there (:mod:`sitl.px4_wmm`; at PX4's SITL
  home declination 3.406°, inclination 63.157°, 0.4824 G ≈ (0.2176, 0.0130, 0.4305) G), so PX4's
  estimator finds the field it expects and no heading bias (issue 20: the former fixed
  3.0°/63.5° left 0.4°);
- barometer: ISA pressure (hPa) and temperature (°C) at ``home_alt_m − z``; ``pressure_alt``
  is that altitude;
- GPS: lat/lon (degE7) from the NED position about the home by the azimuthal-equidistant
  projection PX4 itself uses for its local frame (sphere of radius 6 371 000 m), so PX4's local
  position is the plant's; alt (mm, AMSL), NED velocity and ground speed (cm/s), course over
  ground (cdeg), fix 3D, ``satellites`` visible, eph/epv.

The wire is a TCP byte stream: :class:`MavlinkStream` finds frames in it however the bytes are
split, and junk between frames costs no frame (see its docstring). :class:`Px4Session` is the
protocol without I/O (bytes in, bytes out); :class:`Px4Face` is the socket shell.
"""

from __future__ import annotations

import logging
import math
import random
import re
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from hexlink.config import Config, ScenarioConfig
from hexlink.errors import ConfigError
from hexlink.link.codec import dialect
from sitl import physics
from sitl.physics import State
from sitl.plant import Plant, StateCsvLog
from sitl.px4_wmm import MagField, field_at

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

DEFAULT_PORT = 4560
SYSTEM_ID = 1
COMPONENT_ID = 51  #: not the autopilot's 1: the physics is a peripheral of PX4's system
MAV_MODE_FLAG_SAFETY_ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED  # 128
#: PX4's spherical earth for its local projection (CONSTANTS_RADIUS_OF_EARTH), m
EARTH_RADIUS_M = 6371000.0
#: HIL_SENSOR.fields_updated: accel xyz, gyro xyz, mag xyz (bits 0–8), abs_pressure (9),
#: pressure_alt (11), temperature (12); no differential pressure (bit 10)
HIL_SENSOR_FIELDS = 0b1_1011_1111_1111
ISA_SEA_LEVEL_PA = 101325.0
ISA_SEA_LEVEL_C = 15.0
ISA_LAPSE_K_M = 0.0065


@dataclass(frozen=True)
class Px4FaceConfig:
    """The PX4 face's home, field model, rates and noise (std devs; 0 = exact).

    Defaults: home at PX4's usual SITL location (Zürich, 47.397742° N 8.545594° E, 488 m AMSL);
    the magnetic field of the World Magnetic Model there; small sensor noise.
    """

    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    #: the field; None (default): what PX4's own WMM tables give at the home point
    #: (:mod:`sitl.px4_wmm`: 3.406°, 63.157°, 0.4824 G at the default home)
    mag_declination_deg: float | None = None
    mag_inclination_deg: float | None = None
    mag_strength_gauss: float | None = None
    gps_rate_hz: float = 10.0
    heartbeat_period_s: float = 1.0
    gyro_noise_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.02
    mag_noise_gauss: float = 0.001
    baro_noise_m: float = 0.02
    gps_position_noise_m: float = 0.02
    gps_velocity_noise_m_s: float = 0.02
    gps_eph_m: float = 0.3
    gps_epv_m: float = 0.4
    gps_satellites: int = 16
    #: added to the simulated time in HIL_SENSOR/HIL_GPS time_usec, µs: PX4 takes a
    #: timestamp of 0 for "none" (its IMU rejects a first sample at 0), so its clock starts at 1 s
    time_offset_us: int = 1_000_000
    #: until PX4's first HIL_ACTUATOR_CONTROLS, send a period every period of wall time (PX4
    #: produces no output before its estimator and controllers have run on sensor data)
    free_run_before_first_actuator: bool = True
    #: opt-in stall breaker: after this much wall time without an actuator message (once PX4
    #: has sent one), advance one period with the held command anyway (counted in
    #: ``SessionStats.stalled_periods``). None (default): strict lockstep, wait for ever.
    lockstep_timeout_s: float | None = None

    def mag_field(self) -> MagField:
        """The field the magnetometer measures: PX4's WMM tables at home, unless set."""
        wmm = field_at(self.home_lat_deg, self.home_lon_deg)
        return MagField(
            wmm.declination_deg if self.mag_declination_deg is None else self.mag_declination_deg,
            wmm.inclination_deg if self.mag_inclination_deg is None else self.mag_inclination_deg,
            wmm.strength_gauss if self.mag_strength_gauss is None else self.mag_strength_gauss,
        )

    def without_noise(self) -> Px4FaceConfig:
        """The same, every noise 0."""
        import dataclasses

        return dataclasses.replace(
            self,
            gyro_noise_rad_s=0.0,
            accel_noise_m_s2=0.0,
            mag_noise_gauss=0.0,
            baro_noise_m=0.0,
            gps_position_noise_m=0.0,
            gps_velocity_noise_m_s=0.0,
        )


# -- pure sensor models ---------------------------------------------------------------------------


ned_to_body = physics.ned_to_body


def isa_pressure_hpa(altitude_m: float) -> float:
    """ISA static pressure (hPa) at ``altitude_m`` AMSL (troposphere)."""
    t0 = ISA_SEA_LEVEL_C + 273.15
    return ISA_SEA_LEVEL_PA * (1.0 - ISA_LAPSE_K_M * altitude_m / t0) ** 5.25588 / 100.0


def isa_temperature_c(altitude_m: float) -> float:
    """ISA temperature (°C) at ``altitude_m`` AMSL."""
    return ISA_SEA_LEVEL_C - ISA_LAPSE_K_M * altitude_m


def ned_to_geodetic(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """(lat, lon) in degrees of a point ``north_m``, ``east_m`` from (lat0, lon0): the inverse
    azimuthal-equidistant projection on a sphere of :data:`EARTH_RADIUS_M` (PX4's map projection)."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return lat0_deg, lon0_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon)


def specific_force_body(quat_wxyz: tuple[float, ...], accel_ned_m_s2: Vec3, gravity_m_s2: float) -> Vec3:
    """What an accelerometer reads, body FRD, m/s²: ``Rᵀ(a − g)`` with g = (0, 0, gravity) NED."""
    a = accel_ned_m_s2
    return ned_to_body(quat_wxyz, (a[0], a[1], a[2] - gravity_m_s2))


def plant_accel_ned(plant: Plant) -> Vec3:
    """The plant's acceleration (NED, m/s²) in its current state (0 while the ground holds it)."""
    g, w = plant.gust_ned_m_s, plant.wind_ned_m_s
    return physics.acceleration_ned(plant.state, plant.omega, plant.params, (w[0] + g[0], w[1] + g[1], w[2] + g[2]))


# -- a MAVLink byte stream ------------------------------------------------------------------------

_MAGIC = re.compile(rb"[\xfd\xfe]")


@dataclass
class StreamStats:
    """What :class:`MavlinkStream` saw."""

    bytes: int = 0
    messages: int = 0
    junk_bytes: int = 0  #: bytes that belonged to no accepted frame
    false_starts: int = 0  #: magic bytes whose "frame" did not check out


class MavlinkStream:
    """MAVLink frames out of a byte stream that may split anywhere and carry junk.

    Each candidate frame (at a magic byte, with the length its header claims) is checked by
    pymavlink's generated parser (``parse_buffer`` on this stream's parser, reset before each
    candidate): only a known message with a good CRC is accepted. A candidate that does not
    check out costs one byte (the scan resumes after its magic byte), so junk never swallows a
    following frame. A candidate still waiting for bytes does not block a complete valid frame
    found after it (in lockstep nothing more may come until that frame is answered); it is
    then counted as junk.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._parser = dialect.MAVLink(None)
        self._parser.robust_parsing = True
        self.stats = StreamStats()

    @staticmethod
    def _frame_length(buf: bytearray, i: int) -> int | None:
        """Total bytes of the frame starting at ``buf[i]``, or None if its header is not all here."""
        if buf[i] == 0xFD:
            if i + 3 > len(buf):
                return None
            return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
        if i + 2 > len(buf):
            return None
        return 8 + buf[i + 1]

    def _try_parse(self, frame: bytes) -> dialect.MAVLink_message | None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = dialect.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            msgs = p.parse_buffer(frame)
        except Exception:  # noqa: BLE001 — pymavlink raises assorted errors on hostile input
            return None
        if not msgs or len(msgs) != 1:
            return None
        m = msgs[0]
        if isinstance(m, (dialect.MAVLink_bad_data, dialect.MAVLink_unknown)):
            return None
        return m

    def feed(self, data: bytes) -> list[dialect.MAVLink_message]:
        """Append ``data``; return the frames now complete, in order."""
        self.stats.bytes += len(data)
        buf = self._buf
        buf += data
        out: list[dialect.MAVLink_message] = []
        while True:
            first_waiting: int | None = None
            found = False
            m = _MAGIC.search(buf)
            while m is not None:
                i = m.start()
                n = self._frame_length(buf, i)
                if n is None or i + n > len(buf):
                    if first_waiting is None:
                        first_waiting = i
                else:
                    msg = self._try_parse(bytes(buf[i : i + n]))
                    if msg is not None:
                        self.stats.junk_bytes += i
                        out.append(msg)
                        del buf[: i + n]
                        found = True
                        break
                    self.stats.false_starts += 1
                m = _MAGIC.search(buf, i + 1)
            if not found:
                break
        keep = first_waiting if first_waiting is not None else len(buf)
        self.stats.junk_bytes += keep
        del buf[:keep]
        self.stats.messages += len(out)
        return out

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the possible start of a frame."""
        return len(self._buf)


# -- the protocol, without I/O --------------------------------------------------------------------


@dataclass
class SessionStats:
    """What one PX4 connection did."""

    actuator_messages: int = 0  #: HIL_ACTUATOR_CONTROLS answered with a step
    free_run_periods: int = 0  #: periods sent before the first of them (free run)
    stalled_periods: int = 0  #: periods advanced by ``lockstep_timeout_s`` without one
    armed_messages: int = 0  #: … of which had the armed bit
    nonfinite_controls: int = 0  #: NaN / ±inf controls (of rotors 1..6), each treated as 0
    sensor_sent: int = 0
    gps_sent: int = 0
    heartbeats_sent: int = 0
    other_messages: int = 0  #: valid messages that are not HIL_ACTUATOR_CONTROLS
    last_mode: int = 0
    last_controls: tuple[float, ...] = field(default_factory=tuple)


def _whole(ratio: float, what: str, source: str) -> int:
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ConfigError(
            source, "sim.feedback_rate_hz", f"{what} = {ratio:g} must be a whole number ≥ 1 of sensor periods"
        )
    return n


def parse_tcp_url(url: str) -> tuple[str, int]:
    """``tcp:HOST:PORT`` → (host, port); ValueError naming the problem."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] != "tcp" or not parts[1]:
        raise ValueError(f"expected tcp:HOST:PORT, got {url!r}")
    try:
        port = int(parts[2])
    except ValueError:
        raise ValueError(f"port {parts[2]!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} is out of range")
    return parts[1], port


class Px4Session:
    """One PX4 connection's lockstep, without I/O: :meth:`start` → bytes to send; :meth:`feed`
    (bytes received) → bytes to send. Owns a fresh :class:`Plant` (the initial state)."""

    def __init__(
        self,
        cfg: Config,
        face: Px4FaceConfig = Px4FaceConfig(),
        scenario: ScenarioConfig | None = None,
        *,
        source: str = "<config>",
        csv_log: StateCsvLog | None = None,
        period_hooks: list[Callable[[Plant], None]] | None = None,
    ):
        self.cfg = cfg
        self.face = face
        #: ``fn(plant)`` called once per period (t = 0 included) with the new state, after the
        #: step and before that period's sensors are packed — a scripted ground station or a
        #: recorder runs here on simulated time. Called on the face's thread: keep it short.
        #: The list is used as given (not copied), so a hook appended later runs from then on.
        self.period_hooks: list[Callable[[Plant], None]] = period_hooks if period_hooks is not None else []
        self.plant = Plant(cfg.vehicle, cfg.sim, scenario, source=source)
        self.omega_max_rad_s = cfg.vehicle.omega_max_rad_s
        self.n_rotors = len(self.plant.params.rotor_coeffs)
        self.period_us = 1e6 / cfg.sim.feedback_rate_hz
        self.gps_every = _whole(cfg.sim.feedback_rate_hz / face.gps_rate_hz, "feedback_rate_hz / gps_rate_hz", source)
        self.heartbeat_every = _whole(
            cfg.sim.feedback_rate_hz * face.heartbeat_period_s, "feedback_rate_hz × heartbeat_period_s", source
        )
        self.mag_ned_gauss = face.mag_field().ned_gauss()
        self._rng = random.Random(f"hexlink-sitl-px4-{cfg.sim.seed}")
        self._mav = dialect.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.stream = MavlinkStream()
        self.stats = SessionStats()
        self.csv_log = csv_log
        self.periods = 0

    # -- time ---------------------------------------------------------------------------------
    @property
    def time_usec(self) -> int:
        """Simulated time (+ offset) in µs: exact, from the plant's step count."""
        return round(self.plant.steps * 1_000_000 / self.cfg.sim.physics_rate_hz) + self.face.time_offset_us

    # -- sensors ------------------------------------------------------------------------------
    def _g(self, sigma: float) -> float:
        return self._rng.gauss(0.0, sigma) if sigma > 0.0 else 0.0

    def hil_sensor(self) -> dialect.MAVLink_hil_sensor_message:
        """HIL_SENSOR of the plant's current state (with noise)."""
        f = self.face
        s: State = self.plant.state
        q = s[physics.IQW : physics.IQZ + 1]
        acc = specific_force_body(q, plant_accel_ned(self.plant), self.plant.params.gravity_m_s2)
        mag = ned_to_body(q, self.mag_ned_gauss)
        alt = f.home_alt_m - s[physics.IZ] + self._g(f.baro_noise_m)
        g = self._g
        return dialect.MAVLink_hil_sensor_message(
            self.time_usec,
            acc[0] + g(f.accel_noise_m_s2), acc[1] + g(f.accel_noise_m_s2), acc[2] + g(f.accel_noise_m_s2),
            s[physics.IP] + g(f.gyro_noise_rad_s),
            s[physics.IQ] + g(f.gyro_noise_rad_s),
            s[physics.IR] + g(f.gyro_noise_rad_s),
            mag[0] + g(f.mag_noise_gauss), mag[1] + g(f.mag_noise_gauss), mag[2] + g(f.mag_noise_gauss),
            isa_pressure_hpa(alt), 0.0, alt, isa_temperature_c(alt),
            HIL_SENSOR_FIELDS, 0,
        )  # fmt: skip

    def hil_gps(self) -> dialect.MAVLink_hil_gps_message:
        """HIL_GPS of the plant's current position and velocity (with noise)."""
        f = self.face
        s = self.plant.state
        g = self._g
        n = s[physics.IX] + g(f.gps_position_noise_m)
        e = s[physics.IY] + g(f.gps_position_noise_m)
        d = s[physics.IZ] + g(f.gps_position_noise_m)
        vn = s[physics.IVX] + g(f.gps_velocity_noise_m_s)
        ve = s[physics.IVY] + g(f.gps_velocity_noise_m_s)
        vd = s[physics.IVZ] + g(f.gps_velocity_noise_m_s)
        lat, lon = ned_to_geodetic(n, e, f.home_lat_deg, f.home_lon_deg)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000

        def clamp16(v_m_s: float) -> int:  # m/s → cm/s, int16
            return max(-32768, min(32767, round(v_m_s * 100.0)))

        return dialect.MAVLink_hil_gps_message(
            self.time_usec, 3, round(lat * 1e7), round(lon * 1e7), round((f.home_alt_m - d) * 1000.0),
            min(65534, round(f.gps_eph_m * 100.0)), min(65534, round(f.gps_epv_m * 100.0)),
            min(65534, round(math.hypot(vn, ve) * 100.0)), clamp16(vn), clamp16(ve), clamp16(vd),
            cog, f.gps_satellites, 0, 0,
        )  # fmt: skip

    def _heartbeat(self) -> dialect.MAVLink_heartbeat_message:
        return dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_HEXAROTOR, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
        )

    def _period_output(self) -> bytes:
        """The messages of the current period: (HEARTBEAT,) HIL_SENSOR, (HIL_GPS)."""
        out = b""
        k = self.periods
        if k % self.heartbeat_every == 0:
            out += self._heartbeat().pack(self._mav)
            self.stats.heartbeats_sent += 1
        out += self.hil_sensor().pack(self._mav)
        self.stats.sensor_sent += 1
        if k % self.gps_every == 0:
            out += self.hil_gps().pack(self._mav)
            self.stats.gps_sent += 1
        if self.csv_log is not None:
            self.csv_log.write(self.plant)
        for hook in self.period_hooks:
            hook(self.plant)
        return out

    # -- protocol -----------------------------------------------------------------------------
    def start(self) -> bytes:
        """What to send when PX4 connects: t = 0."""
        return self._period_output()

    def controls_to_omega(self, controls: list[float], mode: int) -> tuple[float, ...]:
        """Rotor speed commands (rad/s) from HIL_ACTUATOR_CONTROLS; 0 unless armed."""
        if not mode & MAV_MODE_FLAG_SAFETY_ARMED:
            return (0.0,) * self.n_rotors
        out = []
        for c in controls[: self.n_rotors]:
            if not math.isfinite(c):
                self.stats.nonfinite_controls += 1
                c = 0.0
            out.append(min(1.0, max(0.0, c)) * self.omega_max_rad_s)
        return tuple(out)

    @property
    def awaiting_first_actuator(self) -> bool:
        """True until the first HIL_ACTUATOR_CONTROLS of this connection."""
        return self.stats.actuator_messages == 0

    def free_step(self, *, stalled: bool = False) -> bytes:
        """Advance one period with the held command (no actuator message); its messages."""
        if stalled:
            self.stats.stalled_periods += 1
        else:
            self.stats.free_run_periods += 1
        self.plant.step_feedback_period()
        self.periods += 1
        return self._period_output()

    def step(self, controls: list[float], mode: int) -> bytes:
        """Apply one actuator message, advance one period, return that period's messages."""
        st = self.stats
        st.actuator_messages += 1
        if mode & MAV_MODE_FLAG_SAFETY_ARMED:
            st.armed_messages += 1
        st.last_mode = mode
        st.last_controls = tuple(controls[: self.n_rotors])
        self.plant.set_command(self.controls_to_omega(list(controls), mode))
        self.plant.step_feedback_period()
        self.periods += 1
        return self._period_output()

    def feed(self, data: bytes) -> bytes:
        """Bytes from PX4 → bytes to answer (one period per HIL_ACTUATOR_CONTROLS in them)."""
        out = b""
        for m in self.stream.feed(data):
            if m.get_msgId() == dialect.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                out += self.step(list(m.controls), m.mode)
            else:
                self.stats.other_messages += 1
        return out


# -- the socket shell -----------------------------------------------------------------------------


@dataclass
class FaceStats:
    """Across connections."""

    connections: int = 0
    resets: int = 0  #: connections after the first (each reset the physics)
    disconnects: int = 0
    send_failures: int = 0


class Px4Face:
    """PX4's physics over TCP: listens on ``host:port`` (PX4 connects), one PX4 at a time; a new
    connection replaces the old one and starts a fresh :class:`Px4Session` (initial state).

    Context manager (the socket opens in ``__enter__``). Drive with :meth:`run` or :meth:`poll_once`.
    """

    def __init__(
        self,
        cfg: Config,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        face: Px4FaceConfig = Px4FaceConfig(),
        scenario: ScenarioConfig | None = None,
        log_path: str | Path | None = None,
        *,
        source: str = "<config>",
        clock: Callable[[], float] = time.monotonic,
    ):
        self.cfg = cfg
        self.host, self.port = host, port
        self.listen_url = f"tcp:{host}:{port}"
        self.face = face
        self.scenario = scenario
        self.source = source
        self.log_path = Path(log_path) if log_path is not None else None
        # validate the config now (ConfigError / ValueError before any socket opens)
        self.session: Px4Session | None = None
        Px4Session(cfg, face, scenario, source=source)
        self.stats = FaceStats()
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._csv: StateCsvLog | None = None
        #: per-period hooks, ``fn(plant)``: handed to every session (this very list; see
        #: :attr:`Px4Session.period_hooks`), so hooks added before or after PX4 connects run
        self.period_hooks: list[Callable[[Plant], None]] = []
        self.sessions: list[Px4Session] = []
        self.clock = clock
        self._period_s = 1.0 / cfg.sim.feedback_rate_hz
        self._next_free_wall = 0.0
        self._last_sent_wall = 0.0

    def __enter__(self) -> Self:
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(2)
            s.setblocking(False)
            self._listener = s
            self._sel = selectors.DefaultSelector()
            self._sel.register(s, selectors.EVENT_READ, "listen")
            if self.log_path is not None:
                self._csv = StateCsvLog(self.log_path).__enter__()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        log.info("sitl PX4 face listening on tcp:%s:%d", self.host, self.local_address[1])
        return self

    def __exit__(self, *exc: object) -> None:
        self._drop_connection("shutting down")
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        if self._csv is not None:
            self._csv.__exit__(None, None, None)
            self._csv = None

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._listener is not None, "Px4Face used outside its context"
        return self._listener.getsockname()

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def _drop_connection(self, why: str) -> None:
        if self._conn is None:
            return
        if self._sel is not None:
            try:
                self._sel.unregister(self._conn)
            except (KeyError, ValueError):
                pass
        self._conn.close()
        self._conn = None
        self.stats.disconnects += 1
        log.info("sitl PX4 face: connection closed (%s)", why)

    def _accept(self) -> None:
        assert self._listener is not None and self._sel is not None
        try:
            conn, addr = self._listener.accept()
        except BlockingIOError:
            return
        if self._conn is not None:
            self._drop_connection("a new PX4 connection replaces it")
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(5.0)  # sends block at most this long
        self._conn = conn
        self._sel.register(conn, selectors.EVENT_READ, "conn")
        self.stats.connections += 1
        self.session = Px4Session(
            self.cfg, self.face, self.scenario, source=self.source, csv_log=self._csv, period_hooks=self.period_hooks
        )
        self.sessions.append(self.session)
        if self.stats.connections > 1:
            self.stats.resets += 1
            log.warning("sitl PX4 face: PX4 connected again from %s:%d; physics reset to the initial state", *addr)
        else:
            log.info("sitl PX4 face: PX4 connected from %s:%d; starting at the initial state", *addr)
        self._send(self.session.start())
        self._next_free_wall = self.clock() + self._period_s

    def _send(self, data: bytes) -> None:
        if not data or self._conn is None:
            return
        self._last_sent_wall = self.clock()
        try:
            self._conn.sendall(data)
        except OSError as exc:
            self.stats.send_failures += 1
            self._drop_connection(f"send failed: {exc}")

    def _receive(self) -> None:
        assert self._conn is not None and self.session is not None
        try:
            data = self._conn.recv(65536)
        except (BlockingIOError, TimeoutError):
            return
        except OSError as exc:
            self._drop_connection(f"receive failed: {exc}")
            return
        if not data:
            self._drop_connection("PX4 closed it")
            return
        self._send(self.session.feed(data))

    def _free_running(self) -> bool:
        return (
            self.face.free_run_before_first_actuator
            and self._conn is not None
            and self.session is not None
            and self.session.awaiting_first_actuator
        )

    def _stall_due(self) -> float | None:
        """Wall time at which a stalled lockstep is advanced (``lockstep_timeout_s``), or None."""
        limit = self.face.lockstep_timeout_s
        if limit is None or self._conn is None or self.session is None or self.session.awaiting_first_actuator:
            return None
        return self._last_sent_wall + limit

    def poll_once(self, timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for a connection or bytes (less when a free-run or stalled
        period is due); handle them; send such a period when due."""
        assert self._sel is not None, "Px4Face used outside its context"
        now = self.clock()
        if self._free_running():
            timeout_s = max(0.0, min(timeout_s, self._next_free_wall - now))
        stall = self._stall_due()
        if stall is not None:
            timeout_s = max(0.0, min(timeout_s, stall - now))
        for key, _ in self._sel.select(timeout_s):
            if key.data == "listen":
                self._accept()
            elif key.data == "conn" and self._conn is not None and key.fileobj is self._conn:
                self._receive()
        if self._free_running():
            now = self.clock()
            if now >= self._next_free_wall:
                assert self.session is not None
                self._send(self.session.free_step())
                # real-time pace; after a stall, do not try to catch up
                self._next_free_wall = max(self._next_free_wall + self._period_s, now)
        stall = self._stall_due()
        if stall is not None and self.clock() >= stall:
            assert self.session is not None
            if self.session.stats.stalled_periods == 0:
                log.warning(
                    "sitl PX4 face: no HIL_ACTUATOR_CONTROLS for %.3f s; advancing with the held command",
                    self.face.lockstep_timeout_s,
                )
            self._send(self.session.free_step(stalled=True))

    def run(
        self, stop_event: threading.Event | None = None, *, duration_s: float | None = None, poll_s: float = 0.05
    ) -> None:
        """Serve until ``stop_event`` is set or a session reaches ``duration_s`` of simulated time."""
        while not (stop_event is not None and stop_event.is_set()):
            if duration_s is not None and self.session is not None and self.session.plant.t_s >= duration_s - 1e-12:
                return
            self.poll_once(poll_s)
