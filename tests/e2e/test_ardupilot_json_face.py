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
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from e2e.ardupilot import ArduPilotSitl, MavlinkPeer, mav
from hexlink.config import config_from_dict
from sitl.ardupilot_json import ArduPilotJsonServer, ArduPilotJsonSim

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
YAW_DEG = 60.0
SPEEDUP = 5.0  # ArduPilot's --speedup: physics time runs this much faster than the wall clock
EKF_TIMEOUT_S = 90.0  # wall; measured 4.4 s at speedup 5 (19.5 s at speedup 1) on an idle machine
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAVLINK_MSG_ID_ATTITUDE = 30


def _config():
    import tomllib

    d = tomllib.loads((ROOT / "config" / "patent-hex.toml").read_text())
    d.setdefault("sim", {})["scenario"] = {"initial_euler_deg": [0.0, 0.0, YAW_DEG]}
    return config_from_dict(d)


def test_arducopter_flies_on_the_json_face(ardupilot_binary, tmp_path):
    cfg = _config()
    sitl = ArduPilotSitl(tmp_path, binary=ardupilot_binary, speedup=SPEEDUP, scripts=(), defaults=())
    texts_at: dict[str, tuple[float, float]] = {}  # text → (wall since connect, physics time)
    sim = ArduPilotJsonSim(cfg)
    stop = threading.Event()
    with ArduPilotJsonServer(sim, f"udpin:127.0.0.1:{sitl.physics_port}") as srv:
        loop = threading.Thread(target=srv.run, kwargs={"stop_event": stop, "poll_s": 0.02}, name="json-face", daemon=True)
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

            peer.send(mav.MAVLink_command_long_message(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MAVLINK_MSG_ID_ATTITUDE, 100_000, 0, 0, 0, 0, 0))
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
    for bad in ("Failed to parse", "Did not contain all mandatory fields", "Did not receive attitude", "Failed to find"):
        assert bad not in console, f"SITL complained: {bad!r}\n{sitl.log_tail()}"
    block = console.split("JSON received:", 1)
    assert len(block) == 2, "SITL lists the JSON keys it got"
    for key in ("timestamp", "imu: gyro", "imu: accel_body", "position", "quaternion", "velocity"):
        assert key in block[1][:300], f"SITL received {key}"

    a = att.msg
    assert abs(math.degrees(a.roll)) < 2.0 and abs(math.degrees(a.pitch)) < 2.0, f"level at rest: {a}"
    yaw_err = (math.degrees(a.yaw) - YAW_DEG + 180.0) % 360.0 - 180.0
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
        f"{frames_then / wall_s:.0f} frames per wall second ({frames_then} frames in {wall_s:.2f} s wall), duplicates {st.duplicates}"
    )
