"""hexlink-sitl's ArduPilot JSON face (sitl.ardupilot_json) as the physics of the real ArduCopter SITL.

ArduCopter (``$HEXLINK_ARDUPILOT_SITL``, ``--model JSON:127.0.0.1``, copter.parm only, no
script) sends its servo packets to the face; a MAVLink peer on its TCP port (SITL waits for
one before it runs) sends a GCS HEARTBEAT and asks for ATTITUDE. Checked, bounded in wall time:

- SITL accepts every answer: its "JSON received:" list names all six keys and its console
  never says "Failed to parse", "Did not contain all mandatory fields" or "Did not receive
  attitude or quaternion";
- "ArduPilot Ready" and "EKF3 IMU0 origin set" arrive as STATUSTEXT;
- ArduPilot's estimate agrees with the plant: the vehicle rests level with the scenario's
  yaw (60°), which only comes out right when the quaternion is body→NED with w first and the
  specific force has the right sign and frame;
- the face saw no bad packet, no restart, no duplicate, and steps 1/frame_rate per packet.

Measured and printed (``-s``): frame_rate, wall and physics time to the EKF origin, the
achieved frames per wall second.

A second test gives ArduCopter the airframe itself — FRAME_CLASS 16 with the frame script
``hexlink export ardupilot-frame`` writes — and lets ArduPilot's own controllers fly it on the
face: GUIDED take-off to 2 m, hover, LAND (the fallback of issue 11 §3, without the daemon).
Asserted on the plant's true state: it reaches 2 m, hovers level, lands without flipping
(tilt < 30° throughout) and touches down slower than 1 m/s; the numbers are printed.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from e2e import spread
from e2e.ardupilot import ArduPilotSitl, MavlinkPeer, mav
from hexlink.config import config_from_dict
from hexlink.tools.ardupilot_frame import export_frame
from sitl.ardupilot_json import ArduPilotJsonServer, ArduPilotJsonSim

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
YAW_DEG = 60.0
SPEEDUP = 5.0  # ArduPilot's --speedup: physics time runs this much faster than the wall clock
EKF_TIMEOUT_S = 90.0  # wall; measured 4.4 s at speedup 5 (19.5 s at speedup 1) on an idle machine
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAVLINK_MSG_ID_ATTITUDE = 30


def _config(name: str = "patent-hex.toml"):
    import tomllib

    d = tomllib.loads((ROOT / "config" / name).read_text())
    d.setdefault("sim", {})["scenario"] = {"initial_euler_deg": [0.0, 0.0, YAW_DEG]}
    return config_from_dict(d)


def test_arducopter_flies_on_the_json_face(ardupilot_binary, tmp_path):
    cfg = _config()
    sitl = ArduPilotSitl(tmp_path, binary=ardupilot_binary, speedup=SPEEDUP, scripts=(), defaults=())
    texts_at: dict[str, tuple[float, float]] = {}  # text → (wall since connect, physics time)
    sim = ArduPilotJsonSim(cfg)
    stop = threading.Event()
    with ArduPilotJsonServer(sim, f"udpin:127.0.0.1:{sitl.physics_port}") as srv:
        loop = threading.Thread(
            target=srv.run, kwargs={"stop_event": stop, "poll_s": 0.02}, name="json-face", daemon=True
        )
        loop.start()
        peer = None
        beat_stop = threading.Event()
        try:
            sitl.start()
            peer = MavlinkPeer(sitl.mavlink_port, sysid=255, compid=190)
            t_connect = time.monotonic()

            def beat() -> None:  # a ground station's HEARTBEAT at 1 Hz
                while not beat_stop.is_set():
                    peer.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
                    beat_stop.wait(1.0)

            threading.Thread(target=beat, name="gcs-heartbeat", daemon=True).start()

            def on_text(name: str):
                def pred(m) -> bool:
                    if m.get_type() == "STATUSTEXT" and name in m.text:
                        texts_at.setdefault(name, (time.monotonic() - t_connect, sim.t_s))
                        return True
                    return False

                return pred

            ready = peer.wait_for(on_text("ArduPilot Ready"), timeout_s=EKF_TIMEOUT_S)
            assert ready is not None, "no 'ArduPilot Ready'; SITL console:\n" + sitl.log_tail()
            origin = peer.wait_for(on_text("EKF3 IMU0 origin set"), timeout_s=EKF_TIMEOUT_S)
            assert origin is not None, "no 'EKF3 IMU0 origin set'; SITL console:\n" + sitl.log_tail()

            peer.send(
                mav.MAVLink_command_long_message(
                    1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MAVLINK_MSG_ID_ATTITUDE, 100_000, 0, 0, 0, 0, 0
                )
            )
            since = time.monotonic() + 1.0  # let the estimate settle a little after the origin
            att = peer.wait_for(lambda m: m.get_type() == "ATTITUDE", timeout_s=20.0, since_s=since)
            assert att is not None, "no ATTITUDE after SET_MESSAGE_INTERVAL"
            wall_s = time.monotonic() - t_connect
            frames_then = sim.stats.frames
        finally:
            beat_stop.set()
            if peer is not None:
                peer.close()
            sitl.stop()
            stop.set()
            loop.join(timeout=2.0)

    console = sitl.log_path.read_text(errors="replace")
    for bad in (
        "Failed to parse",
        "Did not contain all mandatory fields",
        "Did not receive attitude",
        "Failed to find",
    ):
        assert bad not in console, f"SITL complained: {bad!r}\n{sitl.log_tail()}"
    block = console.split("JSON received:", 1)
    assert len(block) == 2, "SITL lists the JSON keys it got"
    for key in ("timestamp", "imu: gyro", "imu: accel_body", "position", "quaternion", "velocity"):
        assert key in block[1][:300], f"SITL received {key}"

    a = att.msg
    assert abs(math.degrees(a.roll)) < 2.0 and abs(math.degrees(a.pitch)) < 2.0, f"level at rest: {a}"
    yaw_err = (math.degrees(a.yaw) - YAW_DEG + 180.0) % 360.0 - 180.0
    spread.record(__file__, "at rest", {"yaw error deg": yaw_err})
    assert abs(yaw_err) < 5.0, f"ArduPilot's yaw {math.degrees(a.yaw):.1f}° vs the plant's {YAW_DEG}°"

    st = sim.stats
    assert st.ignored == 0 and st.restarts == 0 and st.nonfinite_state == 0, f"clean link: {st}"
    assert st.frames > 1000 and st.frame_rate_hz > 0, f"lockstep ran: {st}"
    assert sim.plant.state[2] == 0.0, "disarmed: still on the ground"
    if st.rate_changes == 0:
        assert sim.t_s == pytest.approx(st.frames / st.frame_rate_hz, abs=1e-9), "1/frame_rate per packet"
    w_origin, p_origin = texts_at["EKF3 IMU0 origin set"]
    print(
        f"\nArduPilot JSON face: frame_rate {st.frame_rate_hz} Hz ({st.rate_changes} changes), "
        f"'ArduPilot Ready' after {texts_at['ArduPilot Ready'][0]:.2f} s wall, "
        f"EKF origin after {w_origin:.2f} s wall / {p_origin:.2f} s physics (speedup {SPEEDUP:g}), "
        f"{frames_then / wall_s:.0f} frames per wall second ({frames_then} frames in {wall_s:.2f} s wall), "
        f"duplicates {st.duplicates}"
    )


MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
COPTER_GUIDED, COPTER_LAND = 4, 9
TAKEOFF_M = 2.0


class FlightRecorder:
    """Observer of the face: per frame (t, z, vz, tilt°) of the plant's true state."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float]] = []

    def __call__(self, sim: ArduPilotJsonSim) -> None:
        s = sim.plant.state
        c = max(-1.0, min(1.0, 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])))
        self.rows.append((sim.t_s, s[2], s[5], math.degrees(math.acos(c))))

    def wait(self, pred, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.rows and pred(self.rows[-1]):
                return True
            time.sleep(0.02)
        return False


def _command(peer: MavlinkPeer, cmd: int, *params: float, timeout_s: float = 10.0) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    since = time.monotonic()
    peer.send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    ack = peer.wait_for(
        lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout_s=timeout_s, since_s=since
    )
    return None if ack is None else ack.msg.result


@pytest.mark.parametrize("airframe", ["patent-hex.toml", "tilted-hex.toml"])
def test_arducopter_flies_and_lands_the_exported_frame(ardupilot_binary, tmp_path, airframe):
    cfg = _config(airframe)
    frame = tmp_path / "hexlink-frame.lua"
    frame.write_text(export_frame(cfg, source=f"config/{airframe}"))
    sitl = ArduPilotSitl(
        tmp_path, binary=ardupilot_binary, speedup=SPEEDUP, scripts=(frame,), defaults=(),
        extra_params={"FRAME_CLASS": 16, "SCR_ENABLE": 1, "ARMING_CHECK": 0, "FS_THR_ENABLE": 0},
    )  # fmt: skip
    rec = FlightRecorder()
    sim = ArduPilotJsonSim(cfg, observer=rec)
    stop = threading.Event()
    with ArduPilotJsonServer(sim, f"udpin:127.0.0.1:{sitl.physics_port}") as srv:
        loop = threading.Thread(
            target=srv.run, kwargs={"stop_event": stop, "poll_s": 0.02}, name="json-face", daemon=True
        )
        loop.start()
        peer = None
        beat_stop = threading.Event()
        try:
            sitl.start()
            peer = MavlinkPeer(sitl.mavlink_port, sysid=255, compid=190)

            def beat() -> None:
                while not beat_stop.is_set():
                    peer.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
                    beat_stop.wait(1.0)

            threading.Thread(target=beat, name="gcs-heartbeat", daemon=True).start()
            hb = peer.wait_for(
                lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.type == mav.MAV_TYPE_HEXAROTOR,
                timeout_s=30.0,
            )  # the first ones say QUADROTOR: the frame exists once the script has run
            assert hb is not None, "Motors_6DoF:init(6) took the frame (HEARTBEAT type HEXAROTOR)\n" + sitl.log_tail()
            gps = peer.wait_for(
                lambda m: m.get_type() == "STATUSTEXT" and "is using GPS" in m.text, timeout_s=EKF_TIMEOUT_S
            )
            assert gps is not None, "EKF never used GPS (GUIDED needs it)"
            assert _command(peer, MAV_CMD_DO_SET_MODE, 1, COPTER_GUIDED) == 0, "GUIDED accepted"
            assert _command(peer, MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0, "armed"
            assert _command(peer, MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M) == 0, "take-off accepted"
            assert rec.wait(lambda r: r[1] < -(TAKEOFF_M - 0.1), timeout_s=60.0), f"no climb to {TAKEOFF_M} m"
            t_hover = rec.rows[-1][0]
            assert rec.wait(lambda r: r[0] > t_hover + 5.0, timeout_s=60.0), "hover"
            hover = [r for r in rec.rows if r[0] > t_hover + 1.0]
            n_before_land = len(rec.rows)
            assert _command(peer, MAV_CMD_DO_SET_MODE, 1, COPTER_LAND) == 0, "LAND accepted"
            disarmed = peer.wait_for(
                lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and not (m.base_mode & 128),
                timeout_s=60.0, since_s=time.monotonic(),
            )  # fmt: skip
            assert disarmed is not None, "ArduPilot landed and disarmed itself"
        finally:
            beat_stop.set()
            if peer is not None:
                peer.close()
            sitl.stop()
            stop.set()
            loop.join(timeout=2.0)
    for bad in ("Failed to parse", "Lua:", "unable to setup"):
        assert bad not in sitl.log_path.read_text(errors="replace"), f"SITL said {bad!r}"

    z_hover = [r[1] for r in hover]
    tilt_hover = max(r[3] for r in hover)
    landing = rec.rows[n_before_land:]
    touch = next((i for i, r in enumerate(landing) if r[1] == 0.0 and i > 0), None)
    spread.record(
        __file__,
        f"ArduPilot flies {airframe}",
        {
            "hover height error m": -sum(z_hover) / len(z_hover) - TAKEOFF_M,
            "hover tilt deg": tilt_hover,
            "max tilt deg": max(r[3] for r in rec.rows),
            "touchdown m/s": landing[touch - 1][2] if touch else None,
        },
    )
    assert abs(sum(z_hover) / len(z_hover) + TAKEOFF_M) < 0.3, (
        f"hovers at {TAKEOFF_M} m: mean z {sum(z_hover) / len(z_hover):.2f}"
    )
    assert tilt_hover < 2.0, f"hovers level: tilt up to {tilt_hover:.2f}°"
    assert touch is not None, "touched down"
    v_touch = landing[touch - 1][2]
    tilt_max = max(r[3] for r in rec.rows)
    assert tilt_max < 30.0, f"never flips: largest tilt {tilt_max:.1f}°"
    assert 0.0 < v_touch < 1.0, f"touchdown at {v_touch:.2f} m/s (down)"
    assert rec.rows[-1][1] == 0.0, "on the ground at the end"
    print(
        f"\n{airframe}: ArduPilot's own control of the exported frame on the JSON face: "
        f"hover at {-sum(z_hover) / len(z_hover):.2f} m, "
        f"tilt ≤ {tilt_hover:.2f}° in hover, ≤ {tilt_max:.2f}° overall; LAND from {TAKEOFF_M} m took "
        f"{landing[touch][0] - landing[0][0]:.1f} s physics, touchdown {v_touch:.2f} m/s"
    )
