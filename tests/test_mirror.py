"""ArduPilot flies along and the hand-over/hand-back, through the daemon's session (issue 20 §1, §2).

Bytes in, bytes out: the simulator plays the autopilot (sitl/inprocess.py) with its HEARTBEAT
made ArduPilot's (autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode GUIDED); every frame the
daemon sends to the vehicle is decoded from the session's output (the observer's frame_out),
and the bridge's NAMED_VALUE_FLOAT HXL_PASS is fed as bytes from 1/1. Simulated clock.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexlink.core.modes import Mode
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.mirror import ACTIVE_AFTER_TAKEOFF_S, TARGET_AFTER_TAKEOFF_S, TARGET_RATE_HZ
from hexlink.link.session import VEHICLE
from sitl.inprocess import from_file

PATENT = Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml"
GUIDED, LOITER = 4, 5


class Outbox:
    """The observer: every frame the daemon sends to the vehicle, decoded, with the time."""

    def __init__(self):
        self.codec = Codec(255, 190)
        self.f = None
        self.sent: list[tuple[float, object]] = []

    def frame_in(self, from_gcs, data):
        pass

    def frame_out(self, from_gcs, data):
        if not from_gcs:
            self.sent += [(self.f.now_s, m) for m in self.codec.decode(data)]

    def tick(self, session, fb, result):
        pass

    def of(self, name):
        return [(t, m) for t, m in self.sent if m.get_type() == name]


def _ardupilot_flight(mode=None, status=None):
    """A flight whose autopilot speaks as ArduPilot: ``mode[0]`` is its custom_mode,
    ``status[0]`` its system_status (None: the simulator's, ACTIVE)."""
    status = status if status is not None else [None]
    out = Outbox()
    f = from_file(PATENT, observer=out)
    out.f = f
    mode = mode if mode is not None else [GUIDED]
    generic = f.vehicle.heartbeat
    ap_codec = Codec(1, 1)

    def heartbeat():
        hb = ap_codec.decode(generic())[0]
        return ap_codec.encode(
            mav.MAVLink_heartbeat_message(
                hb.type,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                hb.base_mode,
                mode[0],
                hb.system_status if status[0] is None else status[0],
                3,
            )
        )

    f.vehicle.heartbeat = heartbeat
    f.__enter__()
    return f, out, mode, ap_codec


def _bridge_pass(f, codec, value: float):
    data = codec.encode(mav.MAVLink_named_value_float_message(0, b"HXL_PASS", value))
    f.session.receive_bytes(VEHICLE, data, f.now_s)


def test_take_off_command_then_the_reference_mirrored_at_20_hz():
    f, out, _, codec = _ardupilot_flight()
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))  # the bridge starts passing once armed
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.goto(8.0, 1.0, 0.0, -2.0)
    f.run_until(14.0)
    s = f.session
    assert s.mode is Mode.FLYING
    takeoffs = [(t, m) for t, m in out.of("COMMAND_LONG") if m.command == mav.MAV_CMD_NAV_TAKEOFF]
    assert len(takeoffs) == 1, takeoffs
    t_to, to = takeoffs[0]
    assert (to.target_system, to.target_component) == (1, 1) and abs(to.param7 - 2.0) < 1e-6, to
    assert 1.0 <= t_to <= 1.0 + 0.005, f"sent at the take-off tick: {t_to}"
    targets = out.of("SET_POSITION_TARGET_LOCAL_NED")
    assert targets, "no mirrored target"
    t = np.array([m.time_boot_ms for _, m in targets]) / 1000.0
    first = targets[0][0]
    # the first ACTIVE heartbeat (1 Hz, at whole seconds) at least ACTIVE_AFTER_TAKEOFF_S after
    hb_times = np.arange(0.0, 14.0, 1.0)
    expect = hb_times[hb_times >= t_to + ACTIVE_AFTER_TAKEOFF_S - 1e-9][0]
    assert expect <= first <= expect + 0.005, (first, expect, t_to)
    # airborne by hexlink's measure at the first target: above the take-off threshold
    period = 1.0 / TARGET_RATE_HZ
    assert np.all(np.diff(t) >= period - 0.004 - 1e-9) and np.all(np.diff(t) <= period + 0.004 + 1e-9), "20 Hz ± a tick"
    assert abs(len(targets) - (14.0 - first) * TARGET_RATE_HZ) <= 2, len(targets)
    m0 = targets[0][1]
    assert (m0.target_system, m0.target_component, m0.coordinate_frame) == (1, 1, mav.MAV_FRAME_LOCAL_NED)
    assert m0.type_mask == 2048, "position, velocity, acceleration, yaw (yaw rate ignored)"
    x = np.array([m.x for _, m in targets])
    z = np.array([m.z for _, m in targets])
    vx = np.array([m.vx for _, m in targets])
    vz = np.array([m.vz for _, m in targets])
    # the reference, not the raw setpoint: it moves smoothly and settles on the setpoint
    between = np.count_nonzero((x > 0.05) & (x < 0.95))
    assert between >= 10, f"the x step's reference passes through, not the setpoint's jump: {between} targets"
    assert np.max(np.abs(np.diff(x))) < 0.1, "no jump between targets 50 ms apart"
    assert abs(z[-1] + 2.0) < 0.01 and abs(x[-1] - 1.0) < 0.01, (x[-1], z[-1])
    # independent check of the velocities: the positions' finite differences (trapezoid)
    dt = np.diff(t)
    for pos, vel, name in ((x, vx, "x"), (z, vz, "z")):
        fd = np.diff(pos) / dt
        mid = (vel[1:] + vel[:-1]) / 2
        assert np.max(np.abs(fd - mid)) < 0.02, f"{name}: velocity disagrees with the positions"
    assert max(abs(v) for v in vx) > 0.3, "the x step shows in the mirrored velocity"
    # and the accelerations: the velocities' finite differences (trapezoid), ArduPilot's feed-forward
    ax = np.array([m.afx for _, m in targets])
    az = np.array([m.afz for _, m in targets])
    for vel, acc, name in ((vx, ax, "x"), (vz, az, "z")):
        fd = np.diff(vel) / dt
        mid = (acc[1:] + acc[:-1]) / 2
        assert np.max(np.abs(fd - mid)) < 0.15 * max(1.0, np.max(np.abs(acc))), f"{name}: acceleration disagrees"
    assert max(abs(a) for a in ax) > 0.3, "the x step shows in the mirrored acceleration"
    assert all(abs(m.yaw) < 1e-6 for _, m in targets), "yaw setpoint 0"


def test_while_ardupilot_says_landed_the_targets_wait_the_full_time():
    """ArduCopter's HEARTBEAT says STANDBY while its land detector says landed: no early start."""
    f, out, _, codec = _ardupilot_flight(status=[mav.MAV_STATE_STANDBY])
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(6.0)
    t_to = next(t for t, m in out.of("COMMAND_LONG") if m.command == mav.MAV_CMD_NAV_TAKEOFF)
    first = out.of("SET_POSITION_TARGET_LOCAL_NED")[0][0]
    assert t_to + TARGET_AFTER_TAKEOFF_S - 1e-9 <= first <= t_to + TARGET_AFTER_TAKEOFF_S + 0.005, (first, t_to)


def test_hand_over_follows_the_autopilot_and_hand_back_holds_without_a_jump():
    f, out, mode, codec = _ardupilot_flight()
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(8.0)
    s = f.session
    n_targets = len(out.of("SET_POSITION_TARGET_LOCAL_NED"))
    # the bridge stops passing (the pilot switched to LOITER): told at once, then the HEARTBEAT
    mode[0] = LOITER
    _bridge_pass(f, codec, 0.0)
    f.run_until(10.0)
    assert "autopilot has the motors: following it" in f.statustexts()
    assert len(out.of("SET_POSITION_TARGET_LOCAL_NED")) == n_targets, "no targets while ArduPilot flies"
    fb = s.feedback
    ref = s.last_result.control.ref_pos
    pose = fb.as_dof()
    assert np.allclose(ref, pose, atol=1e-9), "the controllers sit at the current state"
    assert np.allclose(s.flight.ctrl.integral, 0.0), "no integrator winds up while ArduPilot flies"
    assert s.mode is Mode.FLYING
    # hand-back
    mode[0] = GUIDED
    _bridge_pass(f, codec, 1.0)
    back_t = f.now_s
    here = np.array(s.feedback.position_ned_m)
    f.run_until(16.0)
    assert "motors back: holding here" in f.statustexts()
    t, pose, _, _ = f.trace.arrays()
    after = pose[t >= back_t][:, :3]
    drift = np.max(np.linalg.norm(after - here, axis=1))
    assert drift < 0.05, f"hexlink flies on within 5 cm of where it got the motors: {drift:.3f} m"
    cmd = np.array(f.trace.omega_cmd)
    steps = np.max(np.abs(np.diff(cmd, axis=0)), axis=1)
    i = int(np.searchsorted(t, back_t))
    assert steps[i - 1 : i + 5].max() <= 3 * np.median(steps[t[1:] > 6.0]) + 5.0, "a jump at the hand-back"
    assert len(out.of("SET_POSITION_TARGET_LOCAL_NED")) > n_targets, "mirroring again"
    c = s.counter_summary()
    assert c["autopilot_took_over"] == 1 and c["autopilot_handed_back"] == 1, c


def test_the_heartbeat_mode_alone_says_the_autopilot_took_over():
    """HXL_PASS 0 lost: ArduPilot's HEARTBEAT leaving the mode passing began in says it at 1 Hz."""
    f, out, mode, codec = _ardupilot_flight()
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(6.0)
    mode[0] = LOITER
    f.run_until(7.05)
    assert "autopilot has the motors: following it" in f.statustexts()
    assert f.session.mirror.autopilot_flies


def test_no_fly_along_with_another_autopilot():
    """The bundled simulator's GENERIC autopilot (and PX4): no take-off command, no targets."""
    out = Outbox()
    f = from_file(PATENT, observer=out)
    out.f = f
    with f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -2.0)
        f.run_until(5.0)
    assert f.session.mode is Mode.FLYING
    assert not out.of("SET_POSITION_TARGET_LOCAL_NED")
    assert not [m for _, m in out.of("COMMAND_LONG") if m.command == mav.MAV_CMD_NAV_TAKEOFF]
    assert math.isclose(f.trace.arrays()[1][-1][2], -2.0, abs_tol=0.02)


def test_the_active_heartbeat_is_timed_on_the_sessions_clock_not_feedback_time():
    """In `hexlink run` the session's clock is the wall clock and feedback time is the
    autopilot's boot time: the early start must compare like with like."""
    from hexlink.link.mirror import Mirror

    m = Mirror()
    m.takeoff(1, 1, 2.0, now_s=42.6, clock_s=1000.0)  # feedback 42.6 s, wall 1000 s
    ref = (0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    assert m.target(1, 1, 43000, 43.0, ref, ref, ref, True) is None, "not before ArduPilot is airborne"
    m.on_status(mav.MAV_STATE_ACTIVE, 1000.5)  # too soon after the command: not its answer
    assert m.target(1, 1, 43100, 43.1, ref, ref, ref, True) is None
    m.on_status(mav.MAV_STATE_ACTIVE, 1001.0)
    assert m.target(1, 1, 43600, 43.6, ref, ref, ref, True) is not None, "starts at the next tick"
    m2 = Mirror()
    m2.takeoff(1, 1, 2.0, now_s=42.6, clock_s=1000.0)
    m2.on_status(mav.MAV_STATE_STANDBY, 1002.0)
    assert m2.target(1, 1, 45000, 45.0, ref, ref, ref, True) is None
    assert m2.target(1, 1, 45600, 45.6, ref, ref, ref, True)


def _landed_state(f, codec, state: int):
    data = codec.encode(mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_MC, state))
    f.session.receive_bytes(VEHICLE, data, f.now_s)


def test_the_targets_start_when_ardupilots_land_detector_lets_go():
    """EXTENDED_SYS_STATE (asked at 25 Hz) leaving ON_GROUND after the take-off command starts the
    targets at the next tick: not 0.8–1.8 s later at the 1 Hz ACTIVE HEARTBEAT, during which
    ArduPilot's own take-off target ran ahead and wound its throttle integrator up (issue 20)."""
    f, out, _, codec = _ardupilot_flight(status=[mav.MAV_STATE_STANDBY])  # the HEARTBEAT never says
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))
    for k in range(10, 60):  # ON_GROUND at 25 Hz from 0.4 s, IN_AIR from 1.40 s
        t = k * 0.04
        f.at(t, lambda t=t: _landed_state(f, codec, mav.MAV_LANDED_STATE_ON_GROUND if t < 1.4 - 1e-9 else 2))
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(3.0)
    requests = [
        m
        for _, m in out.of("COMMAND_LONG")
        if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    ]
    assert requests and requests[0].param2 == 40000, "EXTENDED_SYS_STATE asked at 25 Hz (40 000 µs)"
    t_to = next(t for t, m in out.of("COMMAND_LONG") if m.command == mav.MAV_CMD_NAV_TAKEOFF)
    assert t_to < 1.4, "ON_GROUND ends after the take-off command in this script"
    targets = out.of("SET_POSITION_TARGET_LOCAL_NED")
    assert targets, "no mirrored target"
    first = targets[0][0]
    assert 1.4 - 1e-9 <= first <= 1.4 + 0.005, f"first target at {first:.3f} s, IN_AIR came at 1.400 s"


def test_the_landed_state_is_not_asked_of_another_autopilot():
    out = Outbox()
    f = from_file(PATENT, observer=out)
    out.f = f
    with f:
        f.run_until(1.0)
    asked = {int(m.param1) for _, m in out.of("COMMAND_LONG") if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION in asked, asked
    assert mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE not in asked, asked


def test_the_landed_state_before_a_take_off_command_or_on_the_ground_starts_nothing():
    from hexlink.link.mirror import Mirror

    ref = (0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    m = Mirror()
    m.on_landed_state(mav.MAV_LANDED_STATE_IN_AIR)  # no take-off command yet: not its answer
    m.takeoff(1, 1, 2.0, now_s=10.0)
    assert m.target(1, 1, 10100, 10.1, ref, ref, ref, True) is None
    for state in (mav.MAV_LANDED_STATE_UNDEFINED, mav.MAV_LANDED_STATE_ON_GROUND):
        m.on_landed_state(state)
        assert m.target(1, 1, 10200, 10.2, ref, ref, ref, True) is None, state
    m.on_landed_state(mav.MAV_LANDED_STATE_TAKEOFF)  # ArduCopter: land_complete cleared, still climbing
    assert m.target(1, 1, 10300, 10.3, ref, ref, ref, True) is not None
    # a second flight: the new take-off command waits for its own answer
    m.takeoff(1, 1, 2.0, now_s=60.0)
    assert m.target(1, 1, 60100, 60.1, ref, ref, ref, True) is None
    m.on_landed_state(mav.MAV_LANDED_STATE_IN_AIR)
    assert m.target(1, 1, 60200, 60.2, ref, ref, ref, True) is not None, "the second flight starts early too"


def test_the_throttle_trim_lowers_the_target_while_ardupilots_throttle_is_above_hover():
    """HXL_THX > 0 (ArduPilot's shadow throttle above its MOT_THST_HOVER): the mirrored target
    goes below the reference (NED z larger), so ArduPilot wants less throttle and unwinds; < 0
    raises it; bounded; not while ArduPilot flies; started afresh after a take-over."""
    from hexlink.link.mirror import TRIM_KI_M_S, TRIM_KP_M, TRIM_MAX_M, Mirror

    ref = (0.0, 0.0, -2.0, 0.0, 0.0, 0.0)
    zero = (0.0,) * 6
    m = Mirror()
    m.takeoff(1, 1, 2.0, now_s=0.0)
    m.on_throttle_excess(-0.27, 0.5)  # on the ground, ArduPilot's throttle 0: not integrated
    m.on_landed_state(mav.MAV_LANDED_STATE_IN_AIR)
    m.on_throttle_excess(-0.27, 0.6)  # its land detector let go, but no target has gone out yet
    assert m.trim.offset_m == 0.0 and m.trim.reports == 0
    assert m.target(1, 1, 9900, 9.9, ref, zero, zero, True).z == pytest.approx(-2.0)
    for k in range(6):  # 0.05 excess at 10 Hz over 0.5 s
        m.on_throttle_excess(0.05, 10.0 + 0.1 * k)
    expect = TRIM_KP_M * 0.05 + TRIM_KI_M_S * 0.05 * 0.5  # P, plus I over the five 0.1 s gaps
    t = m.target(1, 1, 10600, 10.6, ref, zero, zero, True)
    assert t.z == pytest.approx(-2.0 + expect, abs=1e-6) and t.z > -2.0, (t.z, expect)
    for k in range(6, 100):  # held above hover: the offset saturates
        m.on_throttle_excess(0.2, 10.0 + 0.1 * k)
    assert m.target(1, 1, 20000, 20.0, ref, zero, zero, True).z == pytest.approx(-2.0 + TRIM_MAX_M)
    m.on_throttle_excess(float("nan"), 20.1)  # ignored
    m.on_throttle_excess(5.0, 20.2)  # not a throttle difference: ignored
    assert m.trim.offset_m == pytest.approx(TRIM_MAX_M)
    # below hover, long enough to pull the integral back through zero: the target goes above
    for k in range(1, 60):
        m.on_throttle_excess(-0.1, 20.2 + 0.1 * k)
    assert m.target(1, 1, 26200, 26.2, ref, zero, zero, True).z < -2.0
    # hexlink's landing (setpoint on the ground): no trim, so ArduPilot's throttle may fall to its
    # lower limit and its land detector say "landed" (else it refuses the disarm)
    t = m.target(1, 1, 26300, 26.3, ref, zero, (0.0, 0.0, -3.0, 0.0, 0.0, 0.0), True, landing=True)
    assert t.z == pytest.approx(-2.0) and m.trim.offset_m == 0.0
    assert t.type_mask == 64 | 128 | 256 | 2048 and t.afz == 0.0, "no acceleration kept after touchdown"
    m.on_throttle_excess(-0.2, 26.4)
    assert m.trim.offset_m == 0.0, "not integrated while landing"
    m.target(1, 1, 30000, 30.0, ref, zero, zero, True)  # a new setpoint in the air: the trim resumes
    # ArduPilot takes the motors: no targets, and the trim starts from zero at the hand-back
    assert m.on_pass(1.0) is None and m.on_pass(0.0) == "taken"
    assert m.trim.offset_m == 0.0 and m.trim.integral_m == 0.0
    m.on_throttle_excess(0.2, 30.0)
    assert m.trim.offset_m == 0.0, "not integrated while ArduPilot flies"
    assert m.on_pass(1.0) == "handed_back"
    t = m.target(1, 1, 31000, 31.0, ref, zero, zero, True)
    assert t.z == pytest.approx(-2.0)
    m.on_throttle_excess(0.1, 31.05)
    assert m.trim.offset_m > 0.0, "live again once targets go out after the hand-back"


def test_hxl_thx_from_the_bridge_reaches_the_mirrored_target():
    f, out, _, codec = _ardupilot_flight()
    f.arm(0.5)
    f.at(0.6, lambda: _bridge_pass(f, codec, 1.0))
    f.goto(1.0, 0.0, 0.0, -2.0)

    def thx():
        data = codec.encode(mav.MAVLink_named_value_float_message(0, b"HXL_THX", -0.1))
        f.session.receive_bytes(VEHICLE, data, f.now_s)

    for k in range(50):  # ArduPilot's throttle 10 % under its hover from 6 s, at 10 Hz
        f.at(6.0 + 0.1 * k, thx)
    f.run_until(12.0)
    targets = out.of("SET_POSITION_TARGET_LOCAL_NED")
    before = [m.z for t, m in targets if 5.0 <= t < 6.0]
    after = [m.z for t, m in targets if 11.0 <= t < 12.0]
    assert before and max(abs(z + 2.0) for z in before) < 0.01, "no offset before any HXL_THX"
    assert after and min(after) < -2.2, f"raised by the trim (throttle under hover): {after[:3]}"
    assert abs(f.trace.arrays()[1][-1][2] + 2.0) < 0.02, "hexlink itself still holds 2 m"


def test_the_throttle_trim_holds_while_hexlinks_reference_moves():
    """In a step ArduPilot's shadow throttle swings with the manoeuvre, and ArduPilot's BRAKE keeps
    its active vertical target: the trim (in that target) holds while the reference moves, so a
    take-over mid-step starts from the hover's offset, and acts again once it is at rest."""
    from hexlink.link.mirror import TRIM_KP_M, Mirror

    ref = (0.0, 0.0, -2.0, 0.0, 0.0, 0.0)
    zero = (0.0,) * 6
    m = Mirror()
    m.takeoff(1, 1, 2.0, now_s=0.0)
    m.on_landed_state(mav.MAV_LANDED_STATE_IN_AIR)
    m.target(1, 1, 9900, 9.9, ref, zero, zero, True)
    m.on_throttle_excess(0.01, 10.0)
    hover = m.trim.offset_m
    assert hover == pytest.approx(TRIM_KP_M * 0.01)
    moving = (0.6, 0.0, 0.0, 0.0, 0.0, 0.0)  # an x step at 0.6 m/s
    braking = (-1.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.target(1, 1, 10000, 10.0, ref, moving, zero, True)
    for k in range(5):
        m.on_throttle_excess(0.1, 10.1 + 0.1 * k)  # the manoeuvre's throttle: held
    assert m.trim.offset_m == hover
    m.target(1, 1, 10500, 10.5, ref, (0.05, 0, 0, 0, 0, 0), braking, True)  # slow, but braking: held
    m.on_throttle_excess(-0.1, 10.6)
    assert m.trim.offset_m == hover
    m.target(1, 1, 11000, 11.0, ref, (0.05, 0, 0, 0, 0, 0), (0.2, 0, 0, 0, 0, 0), True)  # at rest
    m.on_throttle_excess(0.02, 11.1)
    assert m.trim.offset_m == pytest.approx(TRIM_KP_M * 0.02 + m.trim.integral_m), "acts again at rest"
    assert m.trim.offset_m != hover


def test_the_throttle_trim_acts_on_hxl_thx_low_passed():
    """ArduPilot's shadow throttle is noisy at HXL_THX's 10 Hz (20-31 % in a steady hover, its
    dataflash log); the trim acts on it low-passed over TRIM_FILTER_S, so one sample's swing moves
    the target by a fraction of what the raw P term would: 1 - e^(-0.1/0.3) of it."""
    from hexlink.link.mirror import TRIM_FILTER_S, TRIM_KI_M_S, TRIM_KP_M, ThrottleTrim

    trim = ThrottleTrim()
    for k in range(20):
        trim.on_excess(0.0, 0.1 * k)
    assert trim.offset_m == 0.0
    trim.on_excess(0.1, 2.0)
    step = 0.1 * (1.0 - math.exp(-0.1 / TRIM_FILTER_S))
    assert trim.excess == pytest.approx(step)
    assert trim.offset_m == pytest.approx(TRIM_KP_M * step + TRIM_KI_M_S * step * 0.1)
    assert trim.offset_m < 0.4 * TRIM_KP_M * 0.1, "well under the raw P term's 0.3 m"
    for k in range(1, 30):  # held: the filter reaches it
        trim.on_excess(0.1, 2.0 + 0.1 * k)
    assert trim.excess == pytest.approx(0.1, rel=1e-3)
