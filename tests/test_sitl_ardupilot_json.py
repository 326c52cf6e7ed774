"""hexlink-sitl as ArduPilot SITL's physics (sitl.ardupilot_json), played from ArduPilot's side:
servo packets packed here with struct as SIM_JSON.cpp lays them out, answers read as JSON.

Unit tests drive the sans-I/O core; one test goes over loopback UDP, one runs the CLI."""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import config_from_dict, load_config
from hexlink.core.geometry import effectiveness_matrix
from hexlink.errors import ConfigError
from hexlink.link.codec import Codec, dialect
from hexlink.service.transport import UdpLink
from sitl.ardupilot_json import (
    ArduPilotJsonServer,
    ArduPilotJsonSim,
    PacketError,
    decode_servo_packet,
)
from sitl.plant import Plant
from sitl.server import SimServer

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "patent-hex.toml"
G = 9.80665


def pkt16(rate: int, count: int, pwm: list[int]) -> bytes:
    """ArduPilot's servo_packet_16, by hand: <HHI + 16 × uint16."""
    pwm = list(pwm) + [0] * (16 - len(pwm))
    return struct.pack("<HHI16H", 18458, rate, count, *pwm)


def pkt32(rate: int, count: int, pwm: list[int]) -> bytes:
    pwm = list(pwm) + [0] * (32 - len(pwm))
    return struct.pack("<HHI32H", 29569, rate, count, *pwm)


def answer(data: bytes | None) -> dict:
    assert data is not None, "a servo packet gets an answer"
    assert data.startswith(b"\n") and data.endswith(b"\n"), "the answer is one line between newlines"
    body = data[1:-1]
    assert b"\n" not in body, "one line"
    return json.loads(body)


def raw_cfg(**sim) -> dict:
    import tomllib

    d = tomllib.loads(CONFIG.read_text())
    d.setdefault("sim", {}).update(sim)
    return d


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


def test_packet_layouts_as_sim_json_sends_them():
    p = decode_servo_packet(pkt16(1200, 77, [1100, 1200, 1300, 1400, 1500, 1600]))
    assert (p.frame_rate_hz, p.frame_count) == (1200, 77), "header fields"
    assert p.pwm_us[:7] == (1100, 1200, 1300, 1400, 1500, 1600, 0) and len(p.pwm_us) == 16, "16 channels"
    p = decode_servo_packet(pkt32(400, 2**32 - 1, [0] * 19 + [1234]))
    assert len(p.pwm_us) == 32 and p.pwm_us[19] == 1234 and p.frame_count == 2**32 - 1, "32 channels, uint32 count"
    assert len(pkt16(1, 0, [])) == 40 and len(pkt32(1, 0, [])) == 72, "SIM_JSON's sizes"
    for bad, kind in [
        (b"", "size"),
        (b"\x1a", "size"),
        (pkt16(1200, 1, [])[:-1], "size"),
        (pkt16(1200, 1, []) + b"\0", "size"),
        (struct.pack("<HHI32H", 18458, 1200, 1, *([0] * 32)), "size"),  # 16-channel magic, 32 channels
        (struct.pack("<HHI16H", 29569, 1200, 1, *([0] * 16)), "size"),  # 32-channel magic, 16 channels
        (struct.pack("<HHI16H", 4242, 1200, 1, *([0] * 16)), "magic"),
        (pkt16(0, 1, []), "frame_rate"),
    ]:
        with pytest.raises(PacketError) as ei:
            decode_servo_packet(bad)
        assert ei.value.kind == kind, f"{bad[:8]!r}…: {kind}"


def test_at_rest_accel_is_minus_g_and_it_stays_on_the_ground(cfg):
    sim = ArduPilotJsonSim(cfg)
    # no output, idle at ArduPilot's minimum, then below hover (Ω 330 rad/s, hover ≈ 640)
    for i, pwm in enumerate([0] * 300 + [1000] * 300 + [1300] * 1200):
        a = answer(sim.handle_packet(pkt16(1200, i, [pwm] * 6)))
        assert a["imu"]["accel_body"] == [0.0, 0.0, -G], f"frame {i}: specific force at rest is exactly (0, 0, -g)"
        assert a["position"] == [0.0, 0.0, 0.0] and a["velocity"] == [0.0, 0.0, 0.0], f"frame {i}: on the ground"
        assert a["imu"]["gyro"] == [0.0, 0.0, 0.0] and a["quaternion"] == [1.0, 0.0, 0.0, 0.0], f"frame {i}: still"
    assert sim.plant.omega[0] > 300.0, "the rotors did spin up (the test is not vacuous)"


def test_accel_in_flight_is_rotor_force_over_mass(cfg):
    sim = ArduPilotJsonSim(cfg)
    for i in range(600):
        a = answer(sim.handle_packet(pkt16(1200, i, [1800] * 6)))
    # independent: thrust per rotor k1 Ω² along n_i, body FRD, plus the drag of the climb
    B = effectiveness_matrix(cfg.vehicle)
    omega2 = np.array(sim.plant.omega) ** 2
    force_body = B[0:3] @ omega2
    vel = np.array(a["velocity"])
    q = a["quaternion"]
    assert abs(q[0] - 1.0) < 1e-9, "symmetric climb stays level"
    expected = (force_body - cfg.sim.linear_drag_n_s_m * vel) / cfg.vehicle.mass_kg  # level: body = NED
    assert np.allclose(a["imu"]["accel_body"], expected, atol=1e-9), f"{a['imu']['accel_body']} vs {expected}"
    assert a["imu"]["accel_body"][2] < -G, "climbing: more than 1 g upward"
    assert a["position"][2] < -0.05, "it left the ground"


def _mavlink_face_trajectory(cfg, segments, scenario=None):
    """The MAVLink face as it runs: SimServer in lockstep on loopback UDP, one
    SET_ACTUATOR_CONTROL_TARGET per feedback period from a client; the server's true plant
    state after each period (driven with poll_once in this thread: no races)."""
    port = _free_udp_port()
    client = Codec(1, 191)
    states = []
    with (
        SimServer(cfg, f"udpin:127.0.0.1:{port}", lockstep=True, scenario=scenario) as srv,
        UdpLink(f"udpout:127.0.0.1:{port}") as link,
    ):
        link.send(client.encode(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3)))
        srv.poll_once(1.0)  # first feedback (t = 0) to the new peer
        spf = srv.plant.steps_per_feedback
        for control, periods in segments:
            for _ in range(periods):
                steps = srv.plant.steps
                msg = dialect.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [control] * 6 + [0.0, 0.0])
                assert link.send(client.encode(msg)), "command sent"
                deadline = time.monotonic() + 5.0
                while srv.plant.steps == steps and time.monotonic() < deadline:
                    srv.poll_once(0.1)
                assert srv.plant.steps == steps + spf, "one feedback period per command"
                states.append(srv.plant.state)
                for _ in link.receive():  # drain the feedback
                    pass
    return states, spf


def test_symmetric_climb_matches_the_mavlink_face(cfg):
    # controls exact in float32 (the MAVLink field) and as PWM: 0.5 → 1500, 0.75 → 1750, 0.625 → 1625
    segments = [(0.5, 50), (0.75, 250), (0.625, 250)]
    ref, spf = _mavlink_face_trajectory(cfg, segments)
    sim = ArduPilotJsonSim(cfg)
    rate = round(cfg.sim.physics_rate_hz)  # one plant step per frame
    n = 0
    k = 0
    worst = 0.0
    for control, periods in segments:
        pwm = round(1000 + 1000 * control)
        for _ in range(periods):
            for _ in range(spf):
                a = answer(sim.handle_packet(pkt16(rate, n, [pwm] * 6)))
                n += 1
            s = ref[k]
            k += 1
            got = a["position"] + a["velocity"] + a["quaternion"] + a["imu"]["gyro"]
            want = list(s[0:3]) + list(s[3:6]) + list(s[6:10]) + list(s[10:13])
            worst = max(worst, max(abs(x - y) for x, y in zip(got, want)))
    assert worst < 1e-9, f"JSON face and MAVLink face differ by {worst:g}"
    assert ref[-1][2] < -1.0, f"it climbed ({ref[-1][2]:.2f} m): the comparison covers flight, not only rest"


def test_wind_gusts_faults_mismatch_as_on_the_mavlink_face():
    d = raw_cfg(wind_ned_m_s=[2.0, -1.0, 0.0], gust_amplitude_m_s=0.8, seed=7)
    d["sim"]["scenario"] = {
        "initial_position_ned_m": [0.0, 0.0, -5.0],
        "initial_hover": True,
        "faults": [{"time_s": 0.3, "rotor": 2, "efficiency": 0.6}],
        "mismatch": {"mass_scale": 1.1, "thrust_coeff_scale": 0.95, "motor_time_constant_scale": 1.5},
    }
    cfg = config_from_dict(d)
    segments = [(0.625, 100), (0.5, 100)]
    ref, spf = _mavlink_face_trajectory(cfg, segments)
    sim = ArduPilotJsonSim(cfg)
    n = k = 0
    worst = 0.0
    for control, periods in segments:
        for _ in range(periods):
            for _ in range(spf):
                sim.handle_packet(pkt16(1000, n, [round(1000 + 1000 * control)] * 6))
                n += 1
            worst = max(worst, max(abs(x - y) for x, y in zip(sim.plant.state, ref[k])))
            k += 1
    assert worst < 1e-9, f"same plant, same inputs: differ by {worst:g}"
    assert sim.plant.params.rotor_efficiency[1] == pytest.approx(0.6), "the fault switched on"
    assert abs(ref[-1][0]) > 0.01, "the wind moved it (the scenario is not vacuous)"


def test_accel_when_tilted_is_rotated_into_the_body():
    """Specific force in flight at an attitude: (rotor force + Rᵀ·drag)/m, R from hexlink.core.frames."""
    from hexlink.core.frames import quat_to_rotmat

    d = raw_cfg(wind_ned_m_s=[3.0, -2.0, 0.5])
    d["sim"]["scenario"] = {"initial_position_ned_m": [0.0, 0.0, -30.0], "initial_euler_deg": [20.0, -15.0, 40.0]}
    cfg = config_from_dict(d)
    sim = ArduPilotJsonSim(cfg)
    B = effectiveness_matrix(cfg.vehicle)
    for i in range(300):
        a = answer(sim.handle_packet(pkt16(1000, i, [1550, 1600, 1650, 1700, 1750, 1500])))
    R = quat_to_rotmat(np.array(a["quaternion"]))
    air = np.array(a["velocity"]) - np.array(cfg.sim.wind_ned_m_s)
    want = (B[0:3] @ (np.array(sim.plant.omega) ** 2) + R.T @ (-cfg.sim.linear_drag_n_s_m * air)) / cfg.vehicle.mass_kg
    assert np.allclose(a["imu"]["accel_body"], want, atol=1e-9), f"{a['imu']['accel_body']} vs {want}"
    g_body = R.T @ np.array([0.0, 0.0, G])
    assert abs(np.dot(g_body, want)) > 0.1, "tilted: the body axes are far from NED (the test sees a wrong rotation)"
    assert abs(R[0, 1]) > 0.3, "and yawed"


def test_fault_time_survives_a_frame_rate_change():
    d = raw_cfg()
    d["sim"]["scenario"] = {
        "initial_position_ned_m": [0.0, 0.0, -30.0],
        "faults": [{"time_s": 0.5, "rotor": 1, "efficiency": 0.0}],
    }
    cfg = config_from_dict(d)
    sim = ArduPilotJsonSim(cfg)
    for i in range(210):  # 0.3 s at 700 Hz (two sub-steps: a 1400 Hz plant)
        sim.handle_packet(pkt16(700, i, [1600] * 6))
    assert sim.substeps == 2 and sim.t_s == pytest.approx(0.3, abs=1e-12)
    seen = None
    for i in range(600):  # then 1200 Hz (a 1200 Hz plant, rebuilt)
        sim.handle_packet(pkt16(1200, 210 + i, [1600] * 6))
        if seen is None and sim.plant.params.rotor_efficiency[0] == 0.0:
            seen = sim.t_s
    assert sim.substeps == 1 and sim.plant.steps == round(sim.t_s * 1200), "the plant's clock is physics time"
    assert seen == pytest.approx(0.5 + 1 / 1200, abs=1e-9), (
        f"the fault at 0.5 s acts in the step from 0.5 s (seen {seen})"
    )


def test_sub_steps_and_frame_rate_changes(cfg):
    # 500 Hz frames on a 1000 Hz plant: two plant steps per frame, same as the plant stepped twice
    sim = ArduPilotJsonSim(cfg)
    ref = Plant(cfg.vehicle, cfg.sim)
    for i in range(400):
        sim.handle_packet(pkt16(500, i, [1750] * 6))
        ref.set_command([0.75 * cfg.vehicle.omega_max_rad_s] * 6)
        ref.step(2)
    assert sim.substeps == 2
    assert max(abs(x - y) for x, y in zip(sim.plant.state, ref.state)) < 1e-12, "sub-stepped like the plant"
    assert sim.t_s == 0.8, "400 frames at 500 Hz = 0.8 s exactly"
    # ArduPilot starts near 600 Hz and goes to 1200 Hz: time adds up exactly, state carries over
    sim = ArduPilotJsonSim(cfg)
    stamps = [answer(sim.handle_packet(pkt16(600, i, [1750] * 6)))["timestamp"] for i in range(300)]
    z_before = sim.plant.state[2]
    stamps += [answer(sim.handle_packet(pkt16(1200, 300 + i, [1750] * 6)))["timestamp"] for i in range(600)]
    assert sim.stats.rate_changes == 1 and sim.substeps == 1, "one change, 1200 Hz needs no sub-steps"
    assert stamps[299] == 0.5 and stamps[-1] == 1.0, "300/600 + 600/1200 s"
    assert all(
        abs((b - a) - (1 / 600 if i < 299 else 1 / 1200)) < 1e-12 for i, (a, b) in enumerate(itertools.pairwise(stamps))
    )
    assert sim.plant.state[2] < z_before < 0.0, "kept climbing through the change (state carried over)"
    assert sim.plant.steps == 1200, "the plant's clock is on physics time (1.0 s at 1200 Hz)"


def test_one_rotor_stronger_turns_the_body_the_way_B_says():
    """Per rotor: the extra angular acceleration from raising that rotor alone equals
    J⁻¹ · (B's moment rows) · ΔΩ², signs and size (B from hexlink.core.geometry)."""
    for path in ("patent-hex.toml", "tilted-hex.toml"):
        d = raw_cfg()
        import tomllib

        d = tomllib.loads((ROOT / "config" / path).read_text())
        d.setdefault("sim", {})["scenario"] = {
            "initial_position_ned_m": [0.0, 0.0, -20.0],
            "mismatch": {"motor_time_constant_scale": 0.0},  # rotors at their command at once
        }
        cfg = config_from_dict(d)
        B = effectiveness_matrix(cfg.vehicle)
        jx, jy, jz = cfg.vehicle.inertia_kg_m2
        wmax = cfg.vehicle.omega_max_rad_s
        rate, frames = 1000, 6

        def gyro_gain(pwm, cfg=cfg, rate=rate, frames=frames):
            sim = ArduPilotJsonSim(cfg)
            g = [answer(sim.handle_packet(pkt16(rate, i, pwm)))["imu"]["gyro"] for i in range(frames)]
            return np.array(g[-1]) - np.array(g[0])  # over frames-1 frames at constant speed

        base = gyro_gain([1500] * 6)
        for k in range(6):
            pwm = [1500] * 6
            pwm[k] = 1700
            got = gyro_gain(pwm) - base
            d_omega2 = (0.7 * wmax) ** 2 - (0.5 * wmax) ** 2
            moment = np.array([B[4, k], B[3, k], B[5, k]]) * d_omega2  # about x (roll), y (pitch), z (yaw)
            want = moment / np.array([jx, jy, jz]) * (frames - 1) / rate
            scale = np.max(np.abs(want))
            assert np.allclose(got, want, rtol=0.02, atol=0.02 * scale), f"{path} rotor {k + 1}: {got} vs {want}"
            for axis in range(3):
                if abs(want[axis]) > 0.05 * scale:
                    assert np.sign(got[axis]) == np.sign(want[axis]), (
                        f"{path} rotor {k + 1} axis {'xyz'[axis]}: sign of B"
                    )


def test_duplicate_frame_resends_without_stepping(cfg):
    sim = ArduPilotJsonSim(cfg)
    replies = [sim.handle_packet(pkt16(1200, i, [1800] * 6)) for i in range(100)]
    steps = sim.plant.steps
    again = sim.handle_packet(pkt16(1200, 99, [1000] * 6))
    assert again == replies[-1], "the same bytes again"
    assert sim.plant.steps == steps and sim.stats.duplicates == 1, "no step"
    assert sim.plant.omega_cmd[0] == pytest.approx(0.8 * cfg.vehicle.omega_max_rad_s), (
        "a duplicate's PWM is not applied"
    )
    nxt = answer(sim.handle_packet(pkt16(1200, 100, [1800] * 6)))
    assert nxt["timestamp"] == pytest.approx(101 / 1200, abs=1e-12), "then on as before"


def test_frame_count_back_is_a_restart(cfg, caplog):
    fresh = ArduPilotJsonSim(cfg).handle_packet(pkt16(1200, 0, [1800] * 6))
    sim = ArduPilotJsonSim(cfg)
    for i in range(500):
        sim.handle_packet(pkt16(1200, i, [1800] * 6))
    assert sim.plant.state[2] < -0.01, "airborne before the restart"
    with caplog.at_level(logging.WARNING, logger="sitl.ardupilot_json"):
        r = sim.handle_packet(pkt16(1200, 0, [1800] * 6))
    assert sim.stats.restarts == 1, "counted"
    assert any("restarted" in rec.getMessage() and "initial state" in rec.getMessage() for rec in caplog.records), (
        "and said"
    )
    assert r == fresh, "the physics starts again from the initial state at t = 0"
    assert answer(r)["timestamp"] == pytest.approx(1 / 1200, abs=1e-15)


def test_junk_is_counted_and_ignored(cfg):
    sim = ArduPilotJsonSim(cfg)
    good = [sim.handle_packet(pkt16(1200, i, [1600] * 6)) for i in range(10)]
    steps = sim.plant.steps
    junk = [
        b"",
        b"hello",
        pkt16(1200, 10, [1600] * 6)[:-2],
        pkt16(1200, 10, [1600] * 6) + b"xx",
        struct.pack("<HHI16H", 1, 1200, 10, *([1600] * 16)),
        struct.pack("<HHI16H", 29569, 1200, 10, *([1600] * 16)),
        pkt16(0, 10, [1600] * 6),
        b'{"timestamp":1}',
    ]
    for j in junk:
        assert sim.handle_packet(j) is None, f"{j[:10]!r}: no answer"
    st = sim.stats
    assert (st.bad_size, st.bad_magic, st.bad_frame_rate) == (4, 3, 1), f"counted by kind: {st}"
    assert st.ignored == len(junk) and sim.plant.steps == steps, "nothing stepped"
    a = answer(sim.handle_packet(pkt16(1200, 10, [1600] * 6)))
    assert a["timestamp"] == pytest.approx(11 / 1200, abs=1e-12) and good[-1] != a, "the next good packet goes on"


def test_lost_frames_are_counted_and_step_once(cfg):
    sim = ArduPilotJsonSim(cfg)
    for i in (0, 1, 2, 7, 8):
        sim.handle_packet(pkt16(1000, i, [1600] * 6))
    assert sim.stats.lost_frames == 4 and sim.stats.frames == 5 and sim.plant.steps == 5


def test_timestamp_advances_exactly_one_frame_per_packet(cfg):
    sim = ArduPilotJsonSim(cfg)
    stamps = [answer(sim.handle_packet(pkt16(1200, i, [1650] * 6)))["timestamp"] for i in range(3600)]
    assert stamps[0] == 1 / 1200 and stamps[-1] == 3.0, "k/1200 s after k frames"
    diffs = np.diff(stamps)
    assert np.max(np.abs(diffs - 1 / 1200)) < 1e-12, "each packet advances 1/frame_rate"
    assert all(abs(s - (i + 1) / 1200) <= 4.5e-16 for i, s in enumerate(stamps)), "no drift (exact sum, rounded once)"


def test_json_is_compact_and_parses_the_way_sim_json_reads_it(cfg):
    sim = ArduPilotJsonSim(cfg)
    for i in range(800):
        r = sim.handle_packet(pkt16(1200, i, [1000 + (i % 7) * 130] * 6))
    assert b" " not in r, 'no spaces anywhere (SIM_JSON reads the value right after "key":)'
    text = r.decode()
    # SIM_JSON: strstr(section), then strstr(key), skip key + 2 chars ('":'), sscanf "[%f, %f, %f]"
    num = r"(-?\d+(?:\.\d+)?(?:e[-+]?\d+)?)"
    for key, n in (("gyro", 3), ("accel_body", 3), ("position", 3), ("velocity", 3), ("quaternion", 4)):
        m = re.search('"' + key + r'":\[' + ",".join([num] * n) + r"\]", text)
        assert m, f"{key}: a bracketed list right after the key"
    assert re.search(r'"timestamp":' + num + "[,}]", text), "timestamp: a number right after the key"
    assert text.index('"imu":') < text.index('"gyro"') and text.index('"imu":') < text.index('"accel_body"'), (
        "in the imu section"
    )
    q = answer(r)["quaternion"]
    assert abs(math.fsum(c * c for c in q) - 1.0) < 1e-12, "unit quaternion"


def test_pwm_map_channels_range_and_missing_channels():
    d = raw_cfg()
    d["sim"]["ardupilot_json"] = {"rotor_channels": [9, 5, 4, 3, 2, 20], "pwm_min_us": 1100, "pwm_max_us": 1900}
    cfg = config_from_dict(d)
    wmax = cfg.vehicle.omega_max_rad_s
    sim = ArduPilotJsonSim(cfg)
    pwm = [0] * 32
    pwm[8], pwm[4], pwm[3], pwm[2], pwm[1], pwm[19] = 1500, 1100, 1050, 0, 2000, 1300
    sim.handle_packet(pkt32(1000, 0, pwm))
    want = [0.5 * wmax, 0.0, 0.0, 0.0, wmax, 0.25 * wmax]
    assert sim.plant.omega_cmd == pytest.approx(want, abs=1e-9), "channel map, clamp at both ends, pwm 0 → 0"
    assert sim.stats.channels == 32 and sim.stats.missing_channels == 0
    sim.handle_packet(pkt16(1000, 1, pwm[:16]))
    assert sim.plant.omega_cmd[5] == 0.0 and sim.stats.missing_channels == 1, (
        "channel 20 not in a 16-channel packet: 0, counted"
    )
    assert sim.plant.omega_cmd[0] == pytest.approx(0.5 * wmax)


@pytest.mark.parametrize(
    "face, field",
    [
        ({"rotor_channels": [1, 2, 3, 4, 5, 5]}, "sim.ardupilot_json.rotor_channels"),
        ({"rotor_channels": [0, 2, 3, 4, 5, 6]}, "sim.ardupilot_json.rotor_channels"),
        ({"rotor_channels": [1, 2, 3, 4, 5, 33]}, "sim.ardupilot_json.rotor_channels"),
        ({"pwm_min_us": 2000, "pwm_max_us": 1000}, "sim.ardupilot_json.pwm_max_us"),
        ({"pwm_max_us": 3000}, "sim.ardupilot_json.pwm_max_us"),
        ({"listen_url": "udpout:127.0.0.1:9002"}, "sim.ardupilot_json.listen_url"),
        ({"frame_rate": 1200}, "sim.ardupilot_json.frame_rate"),
    ],
)
def test_bad_face_config_names_the_field(face, field):
    d = raw_cfg()
    d["sim"]["ardupilot_json"] = face
    with pytest.raises(ConfigError) as ei:
        config_from_dict(d, "x.toml")
    assert ei.value.field == field, str(ei.value)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_over_loopback_udp(cfg):
    port = _free_udp_port()
    sim = ArduPilotJsonSim(cfg)
    with ArduPilotJsonServer(sim, f"udpin:127.0.0.1:{port}") as srv:
        stop = threading.Event()
        t = threading.Thread(target=srv.run, kwargs={"stop_event": stop, "poll_s": 0.02}, daemon=True)
        t.start()
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ap:  # ArduPilot's socket
                ap.bind(("127.0.0.1", 0))
                ap.settimeout(2.0)
                stamps = []
                for i in range(200):
                    ap.sendto(pkt16(1200, i, [1750] * 6), ("127.0.0.1", port))
                    data, addr = ap.recvfrom(65536)
                    assert addr == ("127.0.0.1", port), "answered from the listening port"
                    stamps.append(answer(data)["timestamp"])
                assert stamps[-1] == pytest.approx(200 / 1200, abs=1e-12)
                ap.sendto(b"junk", ("127.0.0.1", port))
                ap.sendto(pkt16(1200, 199, [1750] * 6), ("127.0.0.1", port))  # duplicate
                data, _ = ap.recvfrom(65536)
                assert answer(data)["timestamp"] == stamps[-1], "the duplicate is answered, the junk is not"
                ap.settimeout(0.2)
                with pytest.raises(socket.timeout):
                    ap.recvfrom(65536)
        finally:
            stop.set()
            t.join(timeout=2.0)
    assert sim.stats.frames == 200 and sim.stats.duplicates == 1 and sim.stats.bad_magic == 1


def test_cli_serves_json_and_rejects_bad_usage(tmp_path):
    port = _free_udp_port()
    log_csv = tmp_path / "state.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--config", str(CONFIG), "--ardupilot-json", f"udpin:127.0.0.1:{port}",
         "--duration", "0.1", "--log", str(log_csv)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ap:
            ap.settimeout(0.2)
            got = None
            deadline = time.monotonic() + 20.0
            while got is None and time.monotonic() < deadline:  # until the process listens
                ap.sendto(pkt16(1000, 0, [1000] * 6), ("127.0.0.1", port))
                try:
                    got, _ = ap.recvfrom(65536)
                except TimeoutError:
                    pass
            assert got is not None, "hexlink-sitl --ardupilot-json answered"
            ap.settimeout(2.0)
            for i in range(1, 100):
                ap.sendto(pkt16(1000, i, [1000] * 6), ("127.0.0.1", port))
                assert answer(ap.recvfrom(65536)[0])["imu"]["accel_body"] == [0.0, 0.0, -G]
        assert proc.wait(timeout=20) == 0, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rows = log_csv.read_text().splitlines()
    assert len(rows) == 1 + 100, "one CSV row per frame"
    for args in (
        ["--ardupilot-json", "udpout:127.0.0.1:9002"],
        ["--ardupilot-json", "nonsense"],
        ["--ardupilot-json", "--lockstep"],
    ):
        r = subprocess.run(
            [sys.executable, "-m", "sitl.cli", "--config", str(CONFIG), *args],
            cwd=ROOT,
            capture_output=True,
            timeout=30,
            check=False,
        )
        assert r.returncode == 2, f"{args}: usage error"
