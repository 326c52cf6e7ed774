"""Integration: the ground-station link's contract, end to end (issue 4 "MAVLink, both links";
docs/interface.md "Ground-station link", MAVLINK-NOTES.md).

The real daemon (``hexlink run`` subprocess) against the lockstep simulator with a scripted
ground station (:class:`~sitl.mission.Mission`), plus one test that plays the vehicle itself
with ODOMETRY datagrams. Normal protocol only: hostile or semantically bad input (NaN, geofence,
bad PARAM_SET, wrong targets, signing) is covered in tests/test_robust*.py and test_signing.py.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
import tomli_w

from hexlink.link import params as paramtable
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.service.transport import UdpLink
from sitl.mission import GCS_COMPONENT, GCS_SYSTEM, Mission, free_udp_port

from .conftest import AIRFRAMES, OVERRIDES

pytestmark = pytest.mark.integration

ME = (1, 191)  # the daemon's ids (INTERFACE.md "Identities")
REAL32 = paramtable.MAV_PARAM_TYPE_REAL32
TRANSITION_MARK = "->"
#: Lockstep normally applies a command in the very next period; under load the simulator
#: re-sends a feedback the daemon has not answered yet (sitl LOCKSTEP_RESEND_S), and each extra
#: answer advances time one more period — so allow a few periods before a command shows.
LAG = 10


class TimedMission(Mission):
    """A Mission that also records the wall-clock arrival time of every ground-station message."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.arrivals: list[float] = []

    def on_gcs_message(self, msg) -> None:
        super().on_gcs_message(msg)
        self.arrivals.append(time.monotonic())

    def command(self, t_s: float, command: int, p1: float = 0.0, p2: float = 0.0) -> None:
        self.at(t_s, lambda: self.send(mav.MAVLink_command_long_message(*ME, command, 0, p1, p2, 0, 0, 0, 0, 0)))

    def param_set(self, t_s: float, name: str, value: float) -> None:
        self.at(t_s, lambda: self.send(mav.MAVLink_param_set_message(*ME, name.encode(), value, REAL32)))

    def of_type(self, kind: str, since: int = 0) -> list:
        return [x for x in self.gcs_messages[since:] if x.get_type() == kind]

    def index_at(self, t_s: float) -> int:
        return int(np.searchsorted(np.array(self.trace.t_s), t_s - 1e-9))

    def pose_at(self, t_s: float) -> np.ndarray:
        return self.trace.pose[min(self.index_at(t_s), len(self.trace.pose) - 1)]


def _transitions(m: Mission) -> list[str]:
    return [t.split(":")[0] for t in m.statustexts() if TRANSITION_MARK in t.split(":")[0]]


# ---------------------------------------------------------------------------- arming, states, HEARTBEAT

#: The vehicle starts off the origin and turned, so "takes the current pose" is not "takes zero".
START_XY, START_YAW_DEG = (0.4, -0.3), 25.0
HOVER_Z = -1.5
UNKNOWN_COMMANDS = (mav.MAV_CMD_NAV_TAKEOFF, 31000)


@pytest.fixture(scope="module")
def lifecycle(tmp_path_factory):
    """One flight through every state: disarmed, armed idle, flying, a refused disarm in flight,
    landing, disarm, re-arm, take-off, forced disarm in flight. Times are simulated seconds
    from the first period after the disarmed idle."""
    m = TimedMission(
        AIRFRAMES["patent-hex"],
        overrides=OVERRIDES,
        workdir=tmp_path_factory.mktemp("lifecycle"),
        scenario={"initial_position_ned_m": (*START_XY, 0.0), "initial_euler_deg": (0.0, 0.0, START_YAW_DEG)},
    )
    with m:
        m.idle(3.3)  # disarmed: ≥ 3 periodic HEARTBEATs
        m.disarmed_until_wall = time.monotonic()
        t0 = m.server.plant.t_s
        x0, y0 = START_XY
        ev = m.events = {
            k: t0 + v
            for k, v in dict(
                unknown=0.1,
                arm=0.5,
                takeoff=2.0,
                disarm_refused=7.0,
                land=10.0,
                disarm=17.0,
                rearm=18.0,
                takeoff2=18.5,
                force_disarm=23.0,
                end=25.0,
            ).items()
        }
        for i, cmd in enumerate(UNKNOWN_COMMANDS):
            m.command(ev["unknown"] + 0.01 * i, cmd, 1.0)
        m.arm(ev["arm"])  # no setpoint before it: arming takes the current pose
        m.goto(ev["takeoff"], x0, y0, HOVER_Z)  # position only, yaw ignored (type_mask 3576)
        m.command(ev["disarm_refused"], mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        m.goto(ev["land"], x0, y0, 0.0)
        m.command(ev["disarm"], mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        m.arm(ev["rearm"])
        m.goto(ev["takeoff2"], x0, y0, HOVER_Z)
        m.command(ev["force_disarm"], mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        m.run_until(ev["end"])
        m.idle(1.2)  # disarmed again: another HEARTBEAT
    return m


def test_heartbeat_identity_and_rate(lifecycle):
    m = lifecycle
    hbs = [(a, x) for a, x in zip(m.arrivals, m.gcs_messages) if x.get_type() == "HEARTBEAT"]
    assert hbs, "no HEARTBEAT from the daemon on the ground-station link"
    for _, hb in hbs:
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == ME, (
            f"HEARTBEAT from {hb.get_srcSystem()}/{hb.get_srcComponent()}"
        )
        assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER, f"HEARTBEAT type {hb.type}, want ONBOARD_CONTROLLER (18)"
        assert hb.autopilot == mav.MAV_AUTOPILOT_INVALID, f"HEARTBEAT autopilot {hb.autopilot}, want INVALID (8)"
        assert hb.mavlink_version == 3, f"HEARTBEAT mavlink_version {hb.mavlink_version}"
    # ~1 Hz: the periodic ones (not the extra HEARTBEAT each state change sends right after its
    # STATUSTEXT) come about a second apart
    periodic = [
        a
        for i, (a, x) in enumerate(zip(m.arrivals, m.gcs_messages))
        if x.get_type() == "HEARTBEAT"
        and not (
            i > 0 and m.gcs_messages[i - 1].get_type() == "STATUSTEXT" and TRANSITION_MARK in m.gcs_messages[i - 1].text
        )
    ]
    gaps = np.diff(periodic)
    assert len(gaps) >= 4, f"only {len(periodic)} periodic HEARTBEATs in the whole flight"
    assert 0.85 <= float(np.median(gaps)) <= 1.15, f"HEARTBEAT period median {np.median(gaps):.3f} s, want ~1 s"
    assert gaps.min() > 0.6 and gaps.max() < 1.6, f"HEARTBEAT gaps {np.round(gaps, 3).tolist()} s"


def test_heartbeat_reports_armed_and_status(lifecycle):
    m = lifecycle
    disarmed = [
        x for a, x in zip(m.arrivals, m.gcs_messages) if x.get_type() == "HEARTBEAT" and a <= m.disarmed_until_wall
    ]
    assert len(disarmed) >= 3, f"{len(disarmed)} HEARTBEATs in 3.3 s disarmed, want ≥ 3 (1 Hz)"
    for hb in disarmed:
        assert hb.system_status == mav.MAV_STATE_STANDBY, (
            f"disarmed: system_status {hb.system_status}, want STANDBY (3)"
        )
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, (
            f"disarmed: base_mode {hb.base_mode} has the armed bit"
        )
    # every HEARTBEAT sent while armed (between the arm's and the disarm's STATUSTEXT) says so
    state, armed_seen = "DISARMED", 0
    for x in m.gcs_messages:
        if x.get_type() == "STATUSTEXT" and TRANSITION_MARK in x.text:
            state = x.text.split(":")[0].split(TRANSITION_MARK)[1]
        elif x.get_type() == "HEARTBEAT":
            if state in ("IDLE", "FLYING"):
                armed_seen += 1
                assert x.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, f"{state}: base_mode {x.base_mode} lacks bit 128"
                assert x.system_status == mav.MAV_STATE_ACTIVE, (
                    f"{state}: system_status {x.system_status}, want ACTIVE (4)"
                )
            elif state == "DISARMED":
                assert not x.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, f"disarmed: base_mode {x.base_mode}"
                assert x.system_status == mav.MAV_STATE_STANDBY, f"disarmed: system_status {x.system_status}"
    assert armed_seen >= 4, f"only {armed_seen} HEARTBEATs while armed"
    last = m.of_type("HEARTBEAT")[-1]
    assert last.system_status == mav.MAV_STATE_STANDBY and not last.base_mode & 128, f"after the forced disarm: {last}"


def test_every_state_change_is_reported(lifecycle):
    expected = [
        "DISARMED->IDLE",
        "IDLE->FLYING",
        "FLYING->IDLE",
        "IDLE->DISARMED",
        "DISARMED->IDLE",
        "IDLE->FLYING",
        "FLYING->DISARMED",
    ]
    got = _transitions(lifecycle)
    assert got == expected, f"state-change STATUSTEXTs {got}, want {expected} (all: {lifecycle.statustexts()})"
    # and in the daemon's log: its repeat limiter may fold identical lines, but never one
    # transition into another
    log_text = (lifecycle.workdir / "daemon.log").read_text()
    for transition in dict.fromkeys(expected):
        assert f"{transition}: " in log_text, f"{transition} missing from the daemon's log:\n{log_text[-2000:]}"


def test_command_acks(lifecycle):
    m = lifecycle
    acks = m.of_type("COMMAND_ACK")
    for a in acks:
        assert (a.target_system, a.target_component) == (GCS_SYSTEM, GCS_COMPONENT), (
            f"COMMAND_ACK addressed to {a.target_system}/{a.target_component}, "
            f"want the sender {GCS_SYSTEM}/{GCS_COMPONENT}"
        )
        assert (a.get_srcSystem(), a.get_srcComponent()) == ME, (
            f"COMMAND_ACK from {a.get_srcSystem()}/{a.get_srcComponent()}"
        )
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM
    want = [(c, mav.MAV_RESULT_UNSUPPORTED) for c in UNKNOWN_COMMANDS] + [
        (arm, mav.MAV_RESULT_ACCEPTED),  # arm
        (arm, mav.MAV_RESULT_DENIED),  # disarm in flight without force
        (arm, mav.MAV_RESULT_ACCEPTED),  # disarm on the ground
        (arm, mav.MAV_RESULT_ACCEPTED),  # re-arm
        (arm, mav.MAV_RESULT_ACCEPTED),  # forced disarm in flight (param2 21196)
    ]
    got = [(a.command, a.result) for a in acks]
    assert got == want, f"COMMAND_ACKs (command, result) {got}, want {want}"


def test_refused_disarm_keeps_flying(lifecycle):
    m, ev = lifecycle, lifecycle.events
    assert any("disarm in flight needs force" in t for t in m.statustexts()), (
        f"no STATUSTEXT for the refused disarm: {m.statustexts()}"
    )
    i0, i1 = m.index_at(ev["disarm_refused"]), m.index_at(ev["land"])
    z = np.array([p[2] for p in m.trace.pose[i0:i1]])
    assert np.all(np.abs(z - HOVER_Z) < 0.02), (
        f"after the refused disarm z ranged {z.min():.3f}..{z.max():.3f}, want {HOVER_Z}"
    )
    cmds = np.array(m.trace.omega_cmd[i0 + 1 : i1])
    assert np.all(cmds > m.cfg.vehicle.omega_min_rad_s * 0.99), "motors must keep running after a refused disarm"


def test_forced_disarm_stops_the_motors(lifecycle):
    m, ev = lifecycle, lifecycle.events
    i = m.index_at(ev["force_disarm"])
    before = np.array(m.trace.omega_cmd[i - 1])
    assert np.all(before > 100.0), f"the vehicle should have been flying before the forced disarm: {before}"
    assert m.pose_at(ev["force_disarm"])[2] < HOVER_Z + 0.05, "the vehicle should have been airborne"
    # from the period after the command (its feedback is the first the daemon sees disarmed) on
    after = np.array(m.trace.omega_cmd[i + LAG :])
    zero = np.all(np.array(m.trace.omega_cmd[i:]) == 0.0, axis=1)
    assert len(after) > 100 and np.all(after == 0.0), (
        f"after the forced disarm the motor commands must be 0 (first 0 {int(np.argmax(zero))} periods after the "
        f"command, simulator re-sent {m.server.stats.resent_feedback} feedbacks): {after[:3]}"
    )


def test_ground_disarm_stops_the_motors(lifecycle):
    m, ev = lifecycle, lifecycle.events
    cmds = np.array(m.trace.omega_cmd[m.index_at(ev["disarm"]) + LAG : m.index_at(ev["rearm"])])
    assert len(cmds) and np.all(cmds == 0.0), "disarmed on the ground: motor commands must be 0"


def test_arming_takes_the_current_pose(lifecycle):
    m, ev = lifecycle, lifecycle.events
    omin = m.cfg.vehicle.omega_min_rad_s
    idle = np.array(m.trace.omega_cmd[m.index_at(ev["arm"]) + LAG : m.index_at(ev["takeoff"])])
    assert len(idle) and np.allclose(idle, omin), f"armed idle: every motor at Ω_min = {omin}, got {idle[-1]}"
    start = m.pose_at(ev["arm"])
    hover = np.array(m.trace.pose[m.index_at(ev["takeoff"]) : m.index_at(ev["land"])])
    assert hover[:, 2].min() < HOVER_Z + 0.05, f"the take-off did not reach {HOVER_Z} m (min z {hover[:, 2].min():.2f})"
    for j, name, tol in (
        (0, "x", 0.02),
        (1, "y", 0.02),
        (3, "pitch", math.radians(0.5)),
        (4, "roll", math.radians(0.5)),
        (5, "yaw", math.radians(0.5)),
    ):
        dev = float(np.max(np.abs(hover[:, j] - start[j])))
        assert dev <= tol, f"take-off after arming without a setpoint: {name} moved {dev:.4f} from {start[j]:.4f}"
    assert start[5] == pytest.approx(math.radians(START_YAW_DEG), abs=1e-3), "scenario yaw not applied?"


# ---------------------------------------------------------------------------- parameters

#: Distinct gains in the config file, so "equal to the config file's" is not "equal to the defaults".
GAIN_OVERRIDES = {"control": {"x": {"ki": 5.5}, "y": {"kd": 6.5}, "roll": {"kp": 60.0}, "yaw": {"kd": 11.0}}}
Z_STEP = -1.0  # m, twice in the same flight: before and after lowering the z gains
LOW_Z_GAINS = {"Z_KP": 0.5, "Z_KD": 0.6, "Z_KI": 0.0}


@pytest.fixture(scope="module")
def param_flight(tmp_path_factory):
    overrides = {**OVERRIDES, **GAIN_OVERRIDES}
    m = TimedMission(AIRFRAMES["patent-hex"], overrides=overrides, workdir=tmp_path_factory.mktemp("params"))
    with m:
        marks = m.marks = {}
        o = m.server.plant.t_s  # the daemon's start-up took some periods already

        def request(name, msg):
            def act():
                marks[name] = len(m.gcs_messages)
                m.send(msg)

            return act

        # the parameter exchanges, each at its own simulated time (answers arrive before the next)
        m.at(o + 0.05, request("list", mav.MAVLink_param_request_list_message(*ME)))
        m.at(o + 0.30, request("read_name", mav.MAVLink_param_request_read_message(*ME, b"YAW_KD", -1)))
        m.at(o + 0.40, request("read_index", mav.MAVLink_param_request_read_message(*ME, b"", 4)))
        m.at(o + 0.50, request("set", mav.MAVLink_param_set_message(*ME, b"PITCH_KP", 50.0, REAL32)))
        m.at(o + 0.60, request("read_after_set", mav.MAVLink_param_request_read_message(*ME, b"PITCH_KP", -1)))
        # the flight: take off, z step with the config's gains, back, lower the z gains, same step
        m.arm(o + 1.0)
        m.goto(o + 1.5, 0.0, 0.0, HOVER_Z)
        m.steps = (o + 6.5, o + 16.5)
        m.goto(m.steps[0], 0.0, 0.0, HOVER_Z + Z_STEP)
        m.goto(o + 11.5, 0.0, 0.0, HOVER_Z)
        for k, (name, value) in enumerate(LOW_Z_GAINS.items()):
            m.at(
                o + 15.5 + 0.01 * k,
                request(f"set_{name}", mav.MAVLink_param_set_message(*ME, name.encode(), value, REAL32)),
            )
        m.goto(m.steps[1], 0.0, 0.0, HOVER_Z + Z_STEP)
        m.run_until(o + 21.5)
        m.idle(0.1)
    return m


def _values(m, since: int, until: int | None = None) -> list:
    return [x for x in m.gcs_messages[since:until] if x.get_type() == "PARAM_VALUE"]


def _pid(raw) -> str:
    return raw.decode() if isinstance(raw, bytes) else raw


def test_param_request_list_sends_all_gains(param_flight):
    m = param_flight
    vals = _values(m, m.marks["list"], m.marks["read_name"])
    names = [_pid(v.param_id) for v in vals]
    assert len(vals) == 18, f"PARAM_REQUEST_LIST answered with {len(vals)} PARAM_VALUE: {names}"
    want = {f"{a}_{g}" for a in ("X", "Y", "Z", "PITCH", "ROLL", "YAW") for g in ("KP", "KI", "KD")}
    assert set(names) == want, f"parameter names {sorted(names)}"
    assert sorted(v.param_index for v in vals) == list(range(18)), (
        f"indices {[v.param_index for v in vals]}, want 0..17 once each"
    )
    for v in vals:
        assert v.param_count == 18, f"{_pid(v.param_id)}: param_count {v.param_count}"
        assert v.param_type == REAL32, f"{_pid(v.param_id)}: param_type {v.param_type}, want REAL32 (9)"
        axis, gain = _pid(v.param_id).rsplit("_", 1)
        configured = getattr(getattr(m.cfg.control, axis.lower()), gain.lower())
        assert v.param_value == pytest.approx(configured, rel=1e-6), (
            f"{_pid(v.param_id)} = {v.param_value}, the config file says {configured}"
        )
    # the overrides really went through the config file (not just the defaults)
    by_name = {_pid(v.param_id): v.param_value for v in vals}
    assert by_name["X_KI"] == pytest.approx(5.5) and by_name["YAW_KD"] == pytest.approx(11.0), by_name


def test_param_request_read_by_name_and_index(param_flight):
    m = param_flight
    by_name = _values(m, m.marks["read_name"], m.marks["read_index"])
    assert len(by_name) == 1, f"PARAM_REQUEST_READ YAW_KD answered with {len(by_name)} PARAM_VALUE"
    v = by_name[0]
    assert (_pid(v.param_id), v.param_index, v.param_count) == ("YAW_KD", paramtable.index_of("YAW_KD"), 18), v
    assert v.param_value == pytest.approx(11.0), f"YAW_KD = {v.param_value}, the config file says 11"
    by_index = _values(m, m.marks["read_index"], m.marks["set"])
    assert len(by_index) == 1, f"PARAM_REQUEST_READ index 4 answered with {len(by_index)} PARAM_VALUE"
    v = by_index[0]
    assert (_pid(v.param_id), v.param_index) == (paramtable.NAMES[4], 4), f"index 4 answered as {v}"
    assert v.param_value == pytest.approx(getattr(m.cfg.control, paramtable.NAMES[4].split("_")[0].lower()).ki), v


def test_param_set_answers_and_sticks(param_flight):
    m = param_flight
    assert m.cfg.control.pitch.kp != 50.0
    answer = _values(m, m.marks["set"], m.marks["read_after_set"])
    assert len(answer) == 1, f"PARAM_SET PITCH_KP answered with {len(answer)} PARAM_VALUE"
    assert _pid(answer[0].param_id) == "PITCH_KP" and answer[0].param_value == pytest.approx(50.0), (
        f"PARAM_SET PITCH_KP 50 answered with {answer[0]}"
    )
    assert answer[0].param_index == paramtable.index_of("PITCH_KP") and answer[0].param_count == 18, answer[0]
    again = _values(m, m.marks["read_after_set"], m.marks["read_after_set"] + 40)
    assert again and again[0].param_value == pytest.approx(50.0), f"reading PITCH_KP after the set gave {again[:1]}"
    for name, value in LOW_Z_GAINS.items():
        answer = _values(m, m.marks[f"set_{name}"])[:1]
        assert answer and _pid(answer[0].param_id) == name, f"PARAM_SET {name} answered with {answer}"
        assert answer[0].param_value == pytest.approx(value, abs=1e-6), f"{name} after PARAM_SET {value}: {answer[0]}"


def _step_response(m, t_step: float, duration_s: float = 5.0) -> dict:
    t = np.array(m.trace.t_s)
    sel = (t >= t_step) & (t < t_step + duration_s)
    tt, z = t[sel] - t_step, np.array([p[2] for p in m.trace.pose])[sel]
    target = HOVER_Z + Z_STEP
    outside = np.nonzero(np.abs(z - target) > 0.02 * abs(Z_STEP))[0]
    return {
        "settling_s": float(tt[outside[-1]]) if len(outside) else 0.0,
        "peak_speed": float(np.max(np.abs(np.gradient(z, tt)))),
        "error_at_4s": float(abs(z[np.searchsorted(tt, 4.0)] - target)),
    }


def test_live_gain_change_changes_the_flight(param_flight):
    m = param_flight
    before, after = (_step_response(m, t) for t in m.steps)
    assert before["settling_s"] <= 3.0, f"z step with the config's gains: {before}"
    assert after["settling_s"] >= before["settling_s"] + 1.0, (
        "after Z_KP/Z_KD/Z_KI were lowered live the same z step should settle much later: "
        f"before {before}, after {after}"
    )
    assert after["error_at_4s"] > 3 * before["error_at_4s"] + 0.005, (
        f"lower z gains should leave a larger error 4 s into the step: before {before}, after {after}"
    )
    assert after["peak_speed"] < before["peak_speed"] - 0.02, f"peak z speed before {before}, after {after}"


# ---------------------------------------------------------------------------- setpoint yaw sources


@pytest.fixture(scope="module")
def yaw_flight(tmp_path_factory):
    m = TimedMission(AIRFRAMES["patent-hex"], overrides=OVERRIDES, workdir=tmp_path_factory.mktemp("yaw"))
    with m:
        o = m.yaw_offset = m.server.plant.t_s
        m.arm(o + 0.5)
        m.goto(o + 1.0, 0.0, 0.0, HOVER_Z)  # 3576: yaw ignored → yaw of the pose (0)
        m.attitude(o + 5.0, 0.0, 0.0, 20.0)  # SET_ATTITUDE_TARGET sets yaw 20°
        m.goto(o + 8.0, 0.3, 0.0, HOVER_Z)  # 3576: position only, yaw stays 20°
        m.goto(o + 11.0, 0.3, 0.0, HOVER_Z, yaw_deg=-10.0)  # 2552: position + yaw → −10°
        m.attitude(o + 14.0, 0.0, 0.0, 15.0)  # the attitude target again → 15°
        m.run_until(o + 17.0)
    return m


@pytest.mark.parametrize(
    "t_s, yaw_deg, why",
    [
        (4.9, 0.0, "take-off with type_mask 3576 keeps the arming yaw"),
        (7.9, 20.0, "SET_ATTITUDE_TARGET set yaw 20°"),
        (10.9, 20.0, "SET_POSITION_TARGET_LOCAL_NED with type_mask 3576 (yaw ignored) must not touch yaw"),
        (13.9, -10.0, "SET_POSITION_TARGET_LOCAL_NED with type_mask 2552 set yaw −10°"),
        (16.9, 15.0, "SET_ATTITUDE_TARGET set yaw 15° last"),
    ],
)
def test_yaw_comes_from_the_last_message_that_set_it(yaw_flight, t_s, yaw_deg, why):
    pose = yaw_flight.pose_at(yaw_flight.yaw_offset + t_s)
    assert math.degrees(pose[5]) == pytest.approx(yaw_deg, abs=0.5), f"{why}: yaw {math.degrees(pose[5]):.2f}°"
    assert abs(pose[2] - HOVER_Z) < 0.02, f"{why}: altitude {pose[2]:.3f}"
    assert abs(math.degrees(pose[3])) < 0.5 and abs(math.degrees(pose[4])) < 0.5, (
        f"{why}: tilted {np.degrees(pose[3:5])}"
    )
    if t_s > 10:
        assert abs(pose[0] - 0.3) < 0.02, (
            f"{why}: the position part of the 3576 target was not applied (x {pose[0]:.3f})"
        )


# ---------------------------------------------------------------------------- ODOMETRY feedback


def _odometry(time_usec: int, z: float = 0.0):
    return mav.MAVLink_odometry_message(
        time_usec,
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_BODY_FRD,
        0.0,
        0.0,
        z,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        [float("nan")] * 21,
        [float("nan")] * 21,
        0,
        0,
        100,
    )


class _Peer:
    """A test socket on one of the daemon's links."""

    def __init__(self, link: UdpLink, codec: Codec):
        self.link, self.codec, self.daemon = link, codec, None
        self.inbox: list = []

    def pump(self) -> None:
        for data, addr in self.link.receive():
            for msg in self.codec.decode(data):
                if (msg.get_srcSystem(), msg.get_srcComponent()) == ME:
                    self.daemon = addr
                self.inbox.append(msg)

    def send(self, msg) -> None:
        self.link.send(self.codec.encode(msg), self.daemon)

    def take(self, kind: str) -> list:
        got = [x for x in self.inbox if x.get_type() == kind]
        self.inbox = [x for x in self.inbox if x.get_type() != kind]
        return got


def _wait(peers, cond, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for p in peers:
            p.pump()
        if cond():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_odometry_replaces_the_position_attitude_pair(tmp_path):
    """No simulator: this test is the vehicle, sending only ODOMETRY."""
    cfg = tomllib.loads(AIRFRAMES["patent-hex"].read_text("utf-8"))
    cfg["failsafe"] = {"feedback_timeout_s": 2.0}
    config_file = tmp_path / "odometry.toml"
    config_file.write_text(tomli_w.dumps(cfg), "utf-8")
    vport, gport = free_udp_port(), free_udp_port()
    with UdpLink(f"udpin:127.0.0.1:{vport}") as vlink, UdpLink(f"udpin:127.0.0.1:{gport}") as glink:
        vehicle, gcs = _Peer(vlink, Codec(1, 1)), _Peer(glink, Codec(GCS_SYSTEM, GCS_COMPONENT))
        log = open(tmp_path / "daemon.log", "w")
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hexlink.cli",
                "run",
                "--config",
                str(config_file),
                "--vehicle",
                f"udpout:127.0.0.1:{vport}",
                "--gcs",
                f"udpout:127.0.0.1:{gport}",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        try:
            _wait([vehicle, gcs], lambda: vehicle.daemon and gcs.daemon, 30.0, "the daemon's HEARTBEAT on both links")
            gcs.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

            answers: list = []

            def _got() -> bool:
                answers.extend([x for x in vehicle.inbox if x.get_type() == "SET_ACTUATOR_CONTROL_TARGET"])
                vehicle.inbox = [x for x in vehicle.inbox if x.get_type() != "SET_ACTUATOR_CONTROL_TARGET"]
                return len(answers) >= sent[0]

            sent = [0]
            # disarmed: whole-millisecond stamps, 4 ms apart (the 250 Hz feedback period)
            stamps = [5_000_000 + 4_000 * k for k in range(20)]
            for us in stamps:
                sent[0] += 1
                vehicle.send(_odometry(us))
                _wait([vehicle], _got, 5.0, f"the answer to ODOMETRY time_usec {us}")
            # a stamp that is not a whole millisecond: answered with that feedback's millisecond
            sent[0] += 1
            odd = stamps[-1] + 4_000 + 600
            vehicle.send(_odometry(odd))
            _wait([vehicle], _got, 5.0, "the answer to a sub-millisecond ODOMETRY stamp")
            time.sleep(0.1)
            _got()
            assert len(answers) == sent[0], f"{sent[0]} ODOMETRY, {len(answers)} SET_ACTUATOR_CONTROL_TARGET"
            for us, a in zip(stamps, answers):
                assert a.time_usec == us, f"answer time_usec {a.time_usec} to ODOMETRY time_usec {us}"
                assert (a.target_system, a.target_component, a.group_mlx) == (1, 1, 0), a
                assert list(a.controls) == [0.0] * 8, f"disarmed: all controls must be 0, got {list(a.controls)}"
            assert answers[-1].time_usec % 1000 == 0 and abs(answers[-1].time_usec - odd) < 1000, (
                f"ODOMETRY time_usec {odd} answered with time_usec {answers[-1].time_usec}: want its ms × 1000"
            )

            # ODOMETRY is fresh feedback on its own: arming is accepted, armed idle commands Ω_min
            gcs.send(mav.MAVLink_command_long_message(*ME, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            _wait([gcs], lambda: any(x.get_type() == "COMMAND_ACK" for x in gcs.inbox), 5.0, "the arm's COMMAND_ACK")
            ack = gcs.take("COMMAND_ACK")[0]
            assert ack.result == mav.MAV_RESULT_ACCEPTED, f"arming on ODOMETRY feedback: result {ack.result}"
            answers.clear()
            sent[0] = 0
            t_us = (odd // 1000 + 10) * 1000
            for k in range(10):
                sent[0] += 1
                vehicle.send(_odometry(t_us + 4_000 * k))
                _wait([vehicle], _got, 5.0, "an armed answer to ODOMETRY")
            v = tomllib.loads(config_file.read_text())["vehicle"]
            idle = v["omega_min_rad_s"] / v["omega_max_rad_s"]
            for k, a in enumerate(answers):
                assert a.time_usec == t_us + 4_000 * k, f"armed answer {k}: time_usec {a.time_usec}"
                assert list(a.controls[:6]) == pytest.approx([idle] * 6, rel=1e-6), (
                    f"armed idle: controls[0..5] = Ω_min/Ω_max = {idle:.4f}, got {list(a.controls[:6])}"
                )
                assert list(a.controls[6:]) == [0.0, 0.0], f"controls[6..7] must be 0, got {list(a.controls[6:])}"
            gcs.pump()
            assert any("DISARMED->IDLE" in x.text for x in gcs.take("STATUSTEXT")), "no STATUSTEXT for the arm"
            gcs.send(mav.MAVLink_command_long_message(*ME, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
