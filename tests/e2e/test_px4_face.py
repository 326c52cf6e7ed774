"""The real PX4 SITL (``$HEXLINK_PX4_SITL``) flying on hexlink's PX4 face, at rest on the ground.

Nothing is forced: no parameter is changed, the arm command is not forced. PX4's estimator has to
converge on the face's sensors (gyro, specific force, magnetometer from attitude and a field model,
ISA barometer, GPS about the home), its pre-arm checks have to pass, it has to arm on a plain
MAVLink arm command, and its HIL_ACTUATOR_CONTROLS must then carry the armed bit (and drop it when
disarmed). The vehicle starts yawed 60° so the heading PX4 estimates from the magnetometer is
checked against the plant's.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from e2e import spread
from e2e.px4 import (
    CONFIG,
    Gcs,
    Px4Sitl,
    Px4Unavailable,
    find_px4,
    free_instance,
    private_workdir,
)
from hexlink.config import load_config
from sitl.px4_face import MAV_MODE_FLAG_SAFETY_ARMED, Px4Face, Px4FaceConfig

YAW_DEG = 60.0
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
EKF_OK = 0x3F  # ESTIMATOR_ATTITUDE | VELOCITY_HORIZ | VELOCITY_VERT | POS_HORIZ_REL | POS_HORIZ_ABS | POS_VERT_ABS
BOOT_TIMEOUT_S = 60.0
READY_TIMEOUT_S = 120.0  # wall; PX4 in lockstep on this face runs several times faster than real time


@dataclass
class Chain:
    sitl: Px4Sitl
    face: Px4Face
    gcs: Gcs
    face_cfg: Px4FaceConfig


@pytest.fixture(scope="module")
def chain() -> Iterator[Chain]:
    try:
        binary, etc = find_px4()
        instance = free_instance()
    except Px4Unavailable as exc:
        pytest.skip(str(exc))
    cfg = load_config(CONFIG)
    scenario = cfg.sim.scenario.model_copy(update={"initial_euler_deg": (0.0, 0.0, YAW_DEG)})
    face_cfg = Px4FaceConfig()  # default noise, free run until PX4's first output
    sitl = Px4Sitl(private_workdir("px4"), binary, etc, instance=instance)
    face = Px4Face(cfg, "127.0.0.1", sitl.sim_port, face=face_cfg, scenario=scenario)
    stop = threading.Event()
    with face:
        thread = threading.Thread(target=face.run, kwargs={"stop_event": stop, "poll_s": 0.02}, name="px4-face")
        thread.start()
        try:
            with sitl, Gcs(sitl.gcs_port) as gcs:
                yield Chain(sitl, face, gcs, face_cfg)
        finally:
            stop.set()
            thread.join(10)


def _wait_ready(chain: Chain) -> None:
    assert chain.sitl.wait_for("Simulator connected", BOOT_TIMEOUT_S), (
        f"PX4 did not connect to the face:\n{chain.sitl.log_text()[-3000:]}"
    )
    m = chain.gcs.wait(
        lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK,
        READY_TIMEOUT_S,
    )
    assert m is not None, f"PX4's pre-arm checks never passed:\n{chain.sitl.log_text()[-3000:]}"


def test_px4_estimator_converges_on_the_face_sensors(chain):
    _wait_ready(chain)
    gcs = chain.gcs
    assert chain.sitl.wait_for("Ready for takeoff", 10.0), "PX4's commander reports ready"
    t0 = time.monotonic()
    est = gcs.wait(lambda m: m.get_type() == "ESTIMATOR_STATUS" and m.flags & EKF_OK == EKF_OK, 30.0, since_s=t0)
    assert est is not None, "EKF2 reports attitude, velocity and position (relative and absolute) solutions"
    att = gcs.wait(lambda m: m.get_type() == "ATTITUDE", 10.0, since_s=t0)
    lpos = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 10.0, since_s=t0)
    gpos = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 10.0, since_s=t0)
    assert att and lpos and gpos, "attitude and position streams"
    assert abs(math.degrees(att.roll)) < 1.0 and abs(math.degrees(att.pitch)) < 1.0, f"level on the ground: {att}"
    yaw_err = (math.degrees(att.yaw) - YAW_DEG + 180.0) % 360.0 - 180.0
    spread.record(__file__, "at rest", {"heading error deg": yaw_err})
    assert abs(yaw_err) < 3.0, (
        f"PX4's heading {math.degrees(att.yaw):.1f}° vs the plant's {YAW_DEG}° (magnetometer + declination)"
    )
    assert math.hypot(lpos.x, lpos.y) < 0.5 and abs(lpos.z) < 0.5, f"local position at the origin: {lpos}"
    f = chain.face_cfg
    north_m = (gpos.lat / 1e7 - f.home_lat_deg) * math.radians(1.0) * 6371000.0
    east_m = (gpos.lon / 1e7 - f.home_lon_deg) * math.radians(1.0) * 6371000.0 * math.cos(math.radians(f.home_lat_deg))
    assert math.hypot(north_m, east_m) < 1.0, f"global position at home: {north_m:.2f} m N, {east_m:.2f} m E"
    assert abs(gpos.alt / 1000.0 - f.home_alt_m) < 1.0, f"altitude AMSL {gpos.alt / 1000.0} m vs home {f.home_alt_m} m"
    assert chain.face.stats.connections == 1 and chain.face.session.stats.actuator_messages > 100, (
        "PX4 answers in lockstep"
    )


def test_px4_arms_unforced_and_its_actuator_messages_say_armed(chain):
    _wait_ready(chain)
    gcs, st = chain.gcs, chain.face.session.stats
    assert st.armed_messages == 0 and not st.last_mode & MAV_MODE_FLAG_SAFETY_ARMED, "disarmed before the arm command"
    ack = gcs.command_long(chain.sitl.system_id, MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)  # arm, not forced
    assert ack is not None and ack.result == 0, f"arm refused: {ack}\n{chain.sitl.log_text()[-2000:]}"
    t_arm = time.monotonic()
    hb = gcs.wait(
        lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.base_mode & 128, 5.0, since_s=t_arm
    )
    assert hb is not None, "PX4's HEARTBEAT says armed"
    deadline = time.monotonic() + 5.0
    while st.armed_messages == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert st.armed_messages > 0 and st.last_mode & MAV_MODE_FLAG_SAFETY_ARMED, (
        f"HIL_ACTUATOR_CONTROLS mode {st.last_mode}"
    )
    ack = gcs.command_long(chain.sitl.system_id, MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)
    assert ack is not None and ack.result == 0, f"disarm refused: {ack}"
    deadline = time.monotonic() + 5.0
    while st.last_mode & MAV_MODE_FLAG_SAFETY_ARMED and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not st.last_mode & MAV_MODE_FLAG_SAFETY_ARMED, "disarmed: the armed bit is gone"
    assert chain.face.session.plant.state[2] == 0.0, "the vehicle stayed on the ground"


def test_px4_restart_resets_the_physics_and_px4_gets_ready_again(chain):
    _wait_ready(chain)
    face = chain.face
    before = face.stats.connections
    old_session = face.session
    flown_s = old_session.plant.t_s
    chain.sitl.stop()  # SIGKILL: PX4 gone mid-flight, as after a crash
    chain.sitl.start()
    deadline = time.monotonic() + BOOT_TIMEOUT_S
    while face.stats.connections == before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert face.stats.connections == before + 1 and face.stats.resets >= 1, (
        f"PX4 did not reconnect:\n{chain.sitl.log_text()[-2000:]}"
    )
    new = face.session
    assert new is not old_session and new.plant.t_s < flown_s, "a fresh session from the initial state"
    t0 = time.monotonic()
    m = chain.gcs.wait(
        lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK,
        READY_TIMEOUT_S,
        since_s=t0,
    )
    assert m is not None, f"the restarted PX4 never passed its pre-arm checks:\n{chain.sitl.log_text()[-3000:]}"
    assert new.stats.actuator_messages > 0 and chain.face.session is new, "lockstep with the new PX4"
