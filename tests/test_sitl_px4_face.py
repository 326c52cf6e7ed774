"""The simulator's PX4 face (sitl/px4_face.py) with the test playing PX4's simulator_mavlink over
loopback TCP (pymavlink frames; no PX4 needed).

Expected sensor values are computed here from first principles (ISA, the field rotated by the
yaw written out by hand, the flat-earth offsets), not by calling the face's own helpers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hexlink.config import ScenarioConfig, load_config
from hexlink.link.codec import dialect
from sitl.plant import Plant
from sitl.px4_face import MavlinkStream, Px4Face, Px4FaceConfig

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "patent-hex.toml"
G = 9.80665
PERIOD_US = 4000  # 250 Hz sensors (the config's feedback rate)
ARMED = 129  # PX4: MAV_MODE_FLAG_SAFETY_ARMED | custom mode
HOME = (47.397742, 8.545594, 488.0)
# the field the face gives by default: PX4's own WMM tables at the home (issue 20), derived here by
# hand from the four grid points around it (lat 40/50° N, lon 0/10° E: counts read from the PX4
# SITL build, south-west, south-east, north-west, north-east) and PX4's scales
FY, FX = (47.397742 - 40) / 10, 8.545594 / 10


def _corners(sw, se, nw, ne, scale):
    return ((sw + FX * (se - sw)) * (1 - FY) + (nw + FX * (ne - nw)) * FY) * scale


DEC_DEG = _corners(252, 629, 193, 719, 0.005451435223221779)
INC_DEG = _corners(20340, 20695, 24176, 24404, 0.002698926953598857)
F_GAUSS = _corners(22117, 22515, 23819, 24073, 2.041834831237793) * 1e-5
B_N = F_GAUSS * math.cos(math.radians(INC_DEG)) * math.cos(math.radians(DEC_DEG))
B_E = F_GAUSS * math.cos(math.radians(INC_DEG)) * math.sin(math.radians(DEC_DEG))
B_D = F_GAUSS * math.sin(math.radians(INC_DEG))
#: strict lockstep from t = 0 (the free run before PX4's first output has its own test)
LOCKSTEP = dataclasses.replace(Px4FaceConfig(), free_run_before_first_actuator=False)
EXACT = LOCKSTEP.without_noise()
T0_US = 1_000_000  # PX4's clock starts at 1 s (0 means "no timestamp" to PX4)


def isa_hpa(alt_m: float) -> float:
    # ISA troposphere: T = 288.15 − 0.0065 h, p = p0 (T / T0)^(g / (R_air L)), R_air = 287.05287 J/(kg·K)
    t = 288.15 - 0.0065 * alt_m
    return 1013.25 * (t / 288.15) ** (G / (287.05287 * 0.0065))


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


def scenario_with(cfg, **kw) -> ScenarioConfig:
    return cfg.sim.scenario.model_copy(update=kw)


class Px4Side:
    """PX4's end of the link: a TCP client with a persistent pymavlink parser."""

    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.pending: list = []

    def close(self):
        self.sock.close()

    def frame(self, controls=(0.0,) * 6, mode=0, time_usec=0) -> bytes:
        ctl = list(controls) + [0.0] * (16 - len(controls))
        return dialect.MAVLink_hil_actuator_controls_message(time_usec, ctl, mode, 0).pack(self.mav)

    def send(self, data: bytes):
        self.sock.sendall(data)

    def until(self, pred, timeout_s: float = 5.0):
        """Messages until ``pred(msgs)`` holds."""
        out = self.pending
        self.pending = []
        deadline = time.monotonic() + timeout_s
        while not pred(out):
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; got {[m.get_type() for m in out]}"
            self.sock.settimeout(left)
            data = self.sock.recv(65536)
            assert data, "face closed the connection"
            for m in self.parser.parse_buffer(data) or []:
                assert not isinstance(m, dialect.MAVLink_bad_data), f"face sent bad bytes: {m}"
                out.append(m)
        return out

    def sensors(self, n: int, timeout_s: float = 5.0):
        msgs = self.until(lambda ms: n_type(ms, "HIL_SENSOR") >= n, timeout_s)
        return msgs

    def quiet(self, wait_s: float = 0.05) -> list:
        """Whatever arrives within ``wait_s`` (nothing, in lockstep, if nothing was asked)."""
        self.sock.settimeout(wait_s)
        out = []
        try:
            while True:
                data = self.sock.recv(65536)
                if not data:
                    break
                out.extend(self.parser.parse_buffer(data) or [])
        except TimeoutError:
            pass
        return out


def n_type(msgs, t):
    return sum(m.get_type() == t for m in msgs)


def of_type(msgs, t):
    return [m for m in msgs if m.get_type() == t]


class Running:
    def __init__(self, cfg, face=EXACT, scenario=None):
        self.face = Px4Face(cfg, "127.0.0.1", 0, face=face, scenario=scenario)
        self.stop = threading.Event()

    def __enter__(self):
        self.face.__enter__()
        self.thread = threading.Thread(target=self.face.run, kwargs={"stop_event": self.stop, "poll_s": 0.02})
        self.thread.start()
        self.port = self.face.local_address[1]
        return self

    def connect(self) -> Px4Side:
        return Px4Side(self.port)

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.face.__exit__(None, None, None)
        assert not self.thread.is_alive(), "face thread did not stop"


def step(px4: Px4Side, k: int = 1, controls=(0.0,) * 6, mode=0):
    """Send ``k`` actuator messages one at a time (lockstep); return all messages received."""
    out = []
    for _ in range(k):
        px4.send(px4.frame(controls, mode))
        out += px4.sensors(1)
    return out


# -- at rest ------------------------------------------------------------------------------------
def test_at_rest_sensors_read_a_resting_vehicle(cfg):
    face = LOCKSTEP  # default noise
    n = 250
    with Running(cfg, face) as r:
        px4 = r.connect()
        first = px4.sensors(1)
        assert [m.get_type() for m in first][:1] == ["HEARTBEAT"] and n_type(first, "HIL_GPS") == 1, [
            m.get_type() for m in first
        ]
        msgs = first + step(px4, n - 1)
        px4.close()
    sens = of_type(msgs, "HIL_SENSOR")
    gps = of_type(msgs, "HIL_GPS")
    assert len(sens) == n and len(gps) == n // 25, (len(sens), len(gps))

    def check(name, values, expect, sigma):
        mean = sum(values) / len(values)
        assert abs(mean - expect) < 5 * sigma / math.sqrt(len(values)) + 1e-6, f"{name}: mean {mean} vs {expect}"
        assert all(abs(v - expect) < 6 * sigma for v in values), f"{name}: a sample beyond 6σ of {expect}"
        sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
        assert 0.7 * sigma < sd < 1.3 * sigma, f"{name}: noise sd {sd} vs configured {sigma}"

    check("xacc", [m.xacc for m in sens], 0.0, face.accel_noise_m_s2)
    check("yacc", [m.yacc for m in sens], 0.0, face.accel_noise_m_s2)
    check("zacc", [m.zacc for m in sens], -G, face.accel_noise_m_s2)
    for ax in ("xgyro", "ygyro", "zgyro"):
        check(ax, [getattr(m, ax) for m in sens], 0.0, face.gyro_noise_rad_s)
    check("xmag", [m.xmag for m in sens], B_N, face.mag_noise_gauss)
    check("ymag", [m.ymag for m in sens], B_E, face.mag_noise_gauss)
    check("zmag", [m.zmag for m in sens], B_D, face.mag_noise_gauss)
    check("pressure_alt", [m.pressure_alt for m in sens], HOME[2], face.baro_noise_m)
    dp_dh = isa_hpa(HOME[2] + 0.5) - isa_hpa(HOME[2] - 0.5)  # hPa per m
    check("abs_pressure", [m.abs_pressure for m in sens], isa_hpa(HOME[2]), abs(dp_dh) * face.baro_noise_m)
    assert isa_hpa(HOME[2]) == pytest.approx(955.0, abs=1.0), "ISA at 488 m is about 955 hPa"
    assert all(m.temperature == pytest.approx(15.0 - 0.0065 * HOME[2], abs=0.01) for m in sens)
    assert {m.fields_updated & 0x1FFF for m in sens} == {0x1BFF}, (
        "accel, gyro, mag, abs_pressure, pressure_alt, temperature"
    )
    assert {m.time_usec for m in sens} == {T0_US + k * PERIOD_US for k in range(n)}, "one sample per period from t = 0"
    m_per_e7 = 6371000.0 * math.radians(1e-7)
    for m in gps:
        assert (m.fix_type, m.satellites_visible >= 10) == (3, True), m
        assert abs(m.lat - HOME[0] * 1e7) * m_per_e7 < 6 * face.gps_position_noise_m + 0.01, m.lat
        assert (
            abs(m.lon - HOME[1] * 1e7) * m_per_e7 * math.cos(math.radians(HOME[0]))
            < 6 * face.gps_position_noise_m + 0.01
        ), m.lon
        assert abs(m.alt - HOME[2] * 1000) < 6 * face.gps_position_noise_m * 1000 + 1, m.alt
        assert max(abs(m.vn), abs(m.ve), abs(m.vd)) <= 6 * face.gps_velocity_noise_m_s * 100 + 1, m
        assert 0 < m.eph < 300 and 0 < m.epv < 500, "eph/epv small (cm)"
    assert [m.time_usec for m in gps] == [T0_US + k * 25 * PERIOD_US for k in range(n // 25)], (
        "GPS at 10 Hz of sim time"
    )


def test_exact_sensors_at_rest_without_noise(cfg):
    with Running(cfg) as r:
        px4 = r.connect()
        msgs = px4.sensors(1)
        px4.close()
    s = of_type(msgs, "HIL_SENSOR")[0]
    gp = of_type(msgs, "HIL_GPS")[0]
    assert (s.xacc, s.yacc) == (0.0, 0.0) and s.zacc == pytest.approx(-G, abs=1e-6)
    assert (s.xgyro, s.ygyro, s.zgyro) == (0.0, 0.0, 0.0)
    assert (s.xmag, s.ymag, s.zmag) == pytest.approx((B_N, B_E, B_D), abs=1e-6)
    assert (0.21 < s.xmag < 0.22, 0.005 < s.ymag < 0.015, 0.42 < s.zmag < 0.44) == (True,) * 3
    assert s.abs_pressure == pytest.approx(isa_hpa(HOME[2]), abs=1e-3) and s.pressure_alt == pytest.approx(
        HOME[2], abs=1e-4
    )
    assert (gp.lat, gp.lon, gp.alt) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7), 488000)
    assert (gp.vn, gp.ve, gp.vd, gp.vel) == (0, 0, 0, 0)


@pytest.mark.parametrize("yaw_deg", [90.0, 30.0, -135.0])
def test_yawed_initial_attitude_rotates_the_mag_vector(cfg, yaw_deg):
    sc = scenario_with(cfg, initial_euler_deg=(0.0, 0.0, yaw_deg))
    with Running(cfg, scenario=sc) as r:
        px4 = r.connect()
        msgs = px4.sensors(1) + step(px4, 3)
        px4.close()
    psi = math.radians(yaw_deg)
    # body x points along heading ψ, body y 90° to its right: m_body = (Bn cosψ + Be sinψ, −Bn sinψ + Be cosψ, Bd)
    want = (B_N * math.cos(psi) + B_E * math.sin(psi), -B_N * math.sin(psi) + B_E * math.cos(psi), B_D)
    for s in of_type(msgs, "HIL_SENSOR"):
        assert (s.xmag, s.ymag, s.zmag) == pytest.approx(want, abs=1e-6), (
            f"yaw {yaw_deg}: {(s.xmag, s.ymag, s.zmag)} vs {want}"
        )
        assert (s.xacc, s.yacc, s.zacc) == pytest.approx((0.0, 0.0, -G), abs=1e-6), (
            "yaw does not change the specific force"
        )
    if yaw_deg == 90.0:
        assert (s.xmag, s.ymag) == pytest.approx((B_E, -B_N), abs=1e-6), "nose east: x sees east, y sees south"


# -- lockstep and the true state ------------------------------------------------------------------
def test_symmetric_climb_matches_the_plant_stepped_directly(cfg):
    c = 0.75  # all six rotors: more than hover, a straight climb
    n = 150
    with Running(cfg) as r:
        px4 = r.connect()
        px4.sensors(1)
        msgs = step(px4, n, (c,) * 6, ARMED)
        px4.close()
        face_plant = r.face.session.plant
    ref = Plant(cfg.vehicle, cfg.sim)
    ref.set_command((c * cfg.vehicle.omega_max_rad_s,) * 6)
    alts = []
    for _ in range(n):
        ref.step_feedback_period()
        alts.append(HOME[2] - ref.state[2])
    assert face_plant.steps == ref.steps == n * 4, (face_plant.steps, ref.steps)
    diff = max(abs(a - b) for a, b in zip(face_plant.state, ref.state))
    assert diff <= 1e-9, f"true state differs by {diff}"
    assert max(abs(a - b) for a, b in zip(face_plant.omega, ref.omega)) <= 1e-9
    assert ref.state[2] < -0.5, f"it climbed: z = {ref.state[2]}"
    sens = of_type(msgs, "HIL_SENSOR")
    assert [s.pressure_alt for s in sens] == pytest.approx(alts, abs=1e-3), "baro altitude follows the true state"
    gps = of_type(msgs, "HIL_GPS")
    assert gps[-1].alt == round(alts[-1] * 1000) and gps[-1].vd < -100, (
        "GPS altitude and climb rate follow the true state"
    )
    # in a climb the accelerometer reads more than g (specific force = thrust / m, up)
    assert sens[-1].zacc < -G - 0.5 and abs(sens[-1].xacc) < 1e-6, sens[-1]


def test_time_usec_advances_exactly_one_period_per_actuator_message(cfg):
    with Running(cfg) as r:
        px4 = r.connect()
        first = px4.sensors(1)
        assert of_type(first, "HIL_SENSOR")[0].time_usec == T0_US
        assert px4.quiet(0.1) == [], "lockstep: nothing until PX4 answers"
        for k in range(1, 61):
            px4.send(px4.frame((0.1,) * 6, ARMED))
            got = px4.sensors(1)
            got += px4.quiet(0.005)
            sens = of_type(got, "HIL_SENSOR")
            assert [s.time_usec for s in sens] == [T0_US + k * PERIOD_US], f"message {k}: {[s.time_usec for s in sens]}"
            assert n_type(got, "HIL_GPS") == (1 if k % 25 == 0 else 0), f"GPS at period {k}"
        # two messages in one segment: two periods
        px4.send(px4.frame((0.1,) * 6, ARMED) + px4.frame((0.1,) * 6, ARMED))
        sens = of_type(px4.sensors(2), "HIL_SENSOR")
        assert [s.time_usec for s in sens] == [T0_US + 61 * PERIOD_US, T0_US + 62 * PERIOD_US]
        px4.close()
        assert r.face.session.plant.steps == 62 * 4


def test_free_run_until_the_first_actuator_message_then_lockstep(cfg):
    """PX4 outputs nothing before its estimator has run on sensor data: until the first
    HIL_ACTUATOR_CONTROLS the face sends a period per period of wall time (as Gazebo does)."""
    with Running(cfg, Px4FaceConfig().without_noise()) as r:
        px4 = r.connect()
        t0 = time.monotonic()
        msgs = px4.sensors(26, timeout_s=10.0)
        wall = time.monotonic() - t0
        times = [s.time_usec for s in of_type(msgs, "HIL_SENSOR")]
        assert times == [T0_US + k * PERIOD_US for k in range(len(times))], "free run: consecutive periods"
        assert wall > 0.5 * 25 * PERIOD_US / 1e6, f"free run must be paced by wall time ({wall:.3f} s for 25 periods)"
        assert n_type(msgs, "HIL_GPS") >= 2, "GPS in the free run too"
        px4.send(px4.frame((0.0,) * 6, 0))
        px4.sensors(1)
        px4.quiet(0.1)  # the answer, and a free-run period that may have been in flight
        assert of_type(px4.quiet(0.2), "HIL_SENSOR") == [], "after the first actuator message: lockstep, no free run"
        st = r.face.session.stats
        assert st.free_run_periods >= 25 and st.actuator_messages == 1
        px4.close()


def test_opt_in_lockstep_timeout_advances_a_stalled_chain(cfg):
    face = dataclasses.replace(EXACT, lockstep_timeout_s=0.05)
    with Running(cfg, face) as r:
        px4 = r.connect()
        px4.sensors(1)
        assert px4.quiet(0.2) == [], "no stall breaker before PX4's first output"
        px4.send(px4.frame((0.0,) * 6, 0))
        t0 = time.monotonic()
        msgs = px4.sensors(6, timeout_s=5.0)
        wall = time.monotonic() - t0
        times = [s.time_usec for s in of_type(msgs, "HIL_SENSOR")]
        assert times == [T0_US + k * PERIOD_US for k in range(1, len(times) + 1)], times
        assert wall > 4 * 0.05, f"stalled periods come one per timeout ({wall:.3f} s for 6)"
        st = r.face.session.stats
        assert st.actuator_messages == 1 and st.stalled_periods >= 5, st
        px4.close()


def test_disarmed_or_nonfinite_controls_do_not_spin_rotors(cfg):
    with Running(cfg) as r:
        px4 = r.connect()
        px4.sensors(1)
        step(px4, 1, (1.0,) * 6, mode=0)
        assert r.face.session.plant.omega_cmd == (0.0,) * 6, "disarmed: rotors commanded to 0"
        step(px4, 1, (math.nan, 0.5, math.inf, -1.0, 2.0, -math.inf), mode=ARMED)
        w = cfg.vehicle.omega_max_rad_s
        assert r.face.session.plant.omega_cmd == (0.0, 0.5 * w, 0.0, 0.0, w, 0.0)
        assert r.face.session.stats.nonfinite_controls == 3
        px4.close()


# -- the byte stream ------------------------------------------------------------------------------
def _junk(rng: random.Random, valid: bytes) -> bytes:
    kind = rng.randrange(6)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
    if kind == 1:
        return valid[: rng.randrange(1, len(valid) - 1)]  # a truncated frame
    if kind == 2:
        bad = bytearray(valid)
        bad[rng.randrange(10, len(bad))] ^= 0xFF  # a corrupted frame (bad CRC)
        return bytes(bad)
    if kind == 3:
        return b"\xfd\xff\x00\x00"  # a header claiming 255 bytes that never come
    if kind == 4:
        return b"\xfe\x09junk\xfd"
    return b""


def test_junk_between_frames_costs_nothing(cfg):
    rng = random.Random(7)
    with Running(cfg) as r:
        px4 = r.connect()
        px4.sensors(1)
        valid_template = px4.frame((0.2,) * 6, ARMED)
        n = 120
        for k in range(1, n + 1):
            px4.send(
                _junk(rng, valid_template)
                + px4.frame((0.2,) * 6, ARMED)
                + (_junk(rng, valid_template) if k % 7 == 0 else b"")
            )
            sens = of_type(px4.sensors(1), "HIL_SENSOR")
            assert sens[-1].time_usec == T0_US + k * PERIOD_US, f"frame {k} lost or doubled"
        px4.close()
        st = r.face.session.stream.stats
        assert r.face.session.stats.actuator_messages == n, f"answered {r.face.session.stats.actuator_messages} of {n}"
        assert st.junk_bytes > 0 and st.messages == n, st


def test_frames_split_at_every_offset_parse():
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [dialect.MAVLink_hil_actuator_controls_message(k, [0.1 * k] * 16, ARMED, 0).pack(mav) for k in range(3)]
    frame = frames[0]
    for cut in range(1, len(frame)):
        s = MavlinkStream()
        assert s.feed(frame[:cut]) == [], f"cut {cut}: a partial frame must not parse"
        got = s.feed(frame[cut:])
        assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"], f"cut {cut}: {got}"
        assert s.pending_bytes == 0 and s.stats.junk_bytes == 0
    stream = b"".join(frames)
    for a in range(1, len(stream), 7):  # three pieces, every 7th first cut × every second cut
        for b in range(a + 1, len(stream), 11):
            s = MavlinkStream()
            got = s.feed(stream[:a]) + s.feed(stream[a:b]) + s.feed(stream[b:])
            assert [m.time_usec for m in got] == [0, 1, 2], f"cuts {a}, {b}"
    s = MavlinkStream()
    got = [m for byte in stream for m in s.feed(bytes([byte]))]
    assert [m.time_usec for m in got] == [0, 1, 2], "byte by byte"


def test_frames_split_at_every_offset_over_tcp(cfg):
    with Running(cfg) as r:
        px4 = r.connect()
        px4.sensors(1)
        frame = px4.frame((0.3,) * 6, ARMED)
        for cut in range(1, len(frame)):
            px4.send(frame[:cut])
            time.sleep(0.002)  # separate TCP segments
            px4.send(frame[cut:])
            sens = of_type(px4.sensors(1), "HIL_SENSOR")
            assert sens[-1].time_usec == T0_US + cut * PERIOD_US, f"cut {cut}"
        px4.close()
        assert r.face.session.stats.actuator_messages == len(frame) - 1


def test_reconnect_resets_the_physics(cfg, caplog):
    caplog.set_level("INFO", logger="sitl.px4_face")
    with Running(cfg) as r:
        px4 = r.connect()
        px4.sensors(1)
        step(px4, 100, (0.8,) * 6, ARMED)
        assert r.face.session.plant.state[2] < -0.1, "it flew"
        px4.close()  # PX4 restarts
        px4 = r.connect()
        msgs = px4.sensors(1)
        s = of_type(msgs, "HIL_SENSOR")[0]
        assert s.time_usec == T0_US and s.pressure_alt == pytest.approx(HOME[2], abs=1e-6), (
            "back at t = 0 on the ground"
        )
        assert n_type(msgs, "HEARTBEAT") == 1 and n_type(msgs, "HIL_GPS") == 1
        step(px4, 2)
        assert r.face.session.plant.steps == 8 and r.face.session.plant.state[2] == 0.0
        # a second PX4 connecting while the first is open replaces it
        px4b = r.connect()
        assert of_type(px4b.sensors(1), "HIL_SENSOR")[0].time_usec == T0_US
        px4.close()
        px4b.close()
        assert r.face.stats.connections == 3 and r.face.stats.resets == 2
    assert any("reset to the initial state" in rec.getMessage() for rec in caplog.records), "the reset is logged"


# -- the CLI ----------------------------------------------------------------------------------------
def _free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_cli_px4_flag_serves_and_stops_after_duration(tmp_path):
    port = _free_tcp_port()
    log = tmp_path / "px4.csv"
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--config", str(CONFIG), "--px4", f"tcp:127.0.0.1:{port}",
         "--duration", "0.1", "--log", str(log)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                px4 = Px4Side(port)
                break
            except OSError:
                assert time.monotonic() < deadline and p.poll() is None, (
                    f"no listener: {p.stderr.read() if p.poll() is not None else ''}"
                )
                time.sleep(0.1)
        px4.sensors(1)
        for _ in range(200):  # until --duration ends it (the free run before the first answer counts)
            try:
                px4.send(px4.frame((0.0,) * 6, 0))
                px4.sensors(1, timeout_s=2.0)
            except (OSError, AssertionError):
                break
        px4.close()
        assert p.wait(10) == 0, f"exit {p.returncode}: {p.stderr.read()}"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert len(log.read_text().splitlines()) == 1 + 26, "header + one row per period (t = 0 … 0.1 s)"
    bad = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "--config", str(CONFIG), "--px4", "udp:1:2"],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )  # noqa: E501
    assert bad.returncode == 2 and "--px4" in bad.stderr, bad.stderr
