"""Semantically bad messages during a hover (issue 6): each rejected with a STATUSTEXT, nothing changed.

One shared flight (the real daemon on the lockstep simulator): the vehicle hovers at 1 m and
every 0.2 s of simulated time one class of bad message arrives. Each test looks at what the
daemon answered between its event and the next, and at the flight as a whole: the vehicle
never moved, the setpoint never changed, the gains never changed.

Wrong target ids are the exception by design: ignored silently and counted (see the daemon's
module docstring) — on a shared link traffic for others is normal, not an error.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import pytest

from hexlink.link.codec import dialect as mav
from sitl.mission import Mission

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench" / "robustness"))
import common  # noqa: E402

NAN, INF = float("nan"), float("inf")
T0, DT = 4.0, 0.2
POS_MASK = 2552 | 1024  # position only
POS_YAW_MASK = 2552


def _pos(x, y, z, *, frame=1, mask=POS_MASK, yaw=0.0, target=(1, 191)):
    return mav.MAVLink_set_position_target_local_ned_message(0, *target, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


def _att(q, mask=71):
    return mav.MAVLink_set_attitude_target_message(0, 1, 191, mask, list(q), 0, 0, 0, 0)


def _param_set(name: bytes, value: float, ptype: int = 9):
    return mav.MAVLink_param_set_message(1, 191, name, value, ptype)


_q10 = (math.cos(math.radians(50) / 2), math.sin(math.radians(50) / 2), 0.0, 0.0)  # 50° roll
EVENTS: dict[str, list] = {
    "nan": [_pos(NAN, 0, -1), _pos(0, NAN, -1), _pos(0, 0, -1, mask=POS_YAW_MASK, yaw=NAN), _att((NAN, 0, 0, 0))],
    "inf": [_pos(INF, 0, -1), _pos(0, -INF, -1), _pos(0, 0, -INF), _att((1.0, INF, 0, 0))],
    "huge": [
        _pos(1e30, 0, -1),
        _pos(0, 0, -3e38),
        _pos(0, 0, -1, mask=POS_YAW_MASK, yaw=1e20),
        _att((1e30, 0, 0, 0)),
        _att(_q10),
    ],
    "geofence": [_pos(150.0, 0, -1), _pos(0, -100.5, -1), _pos(0, 0, -60.0), _pos(0, 0, 1.0)],
    "frame": [
        _pos(0, 0, -2, frame=0),
        _pos(0, 0, -2, frame=8),
        _pos(0, 0, -2, frame=9),
        _pos(0, 0, -2, mask=POS_MASK | 7),
        _att((1, 0, 0, 0), mask=71 | 128),
    ],
    "target": [
        _pos(3.0, 0, -1, target=(2, 191)),
        _pos(3.0, 0, -1, target=(1, 1)),
        _pos(3.0, 0, -1, target=(0, 0)),
        mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        mav.MAVLink_param_set_message(2, 0, b"X_KP", 50.0, 9),
    ],
    "param_bounds": [
        _param_set(b"X_KP", 5000.0),
        _param_set(b"X_KD", -1.0),
        _param_set(b"Z_KI", NAN),
        _param_set(b"YAW_KP", INF),
    ],
    "param_type": [_param_set(b"X_KP", 20.0, 6), _param_set(b"ROLL_KD", 5.0, 1)],
    "param_unknown": [_param_set(b"FOO_KP", 1.0), _param_set(b"X_KQ", 1.0), _param_set(b"", 1.0)],
}
END_S = T0 + DT * (len(EVENTS) + 1)


class Flight:
    def __init__(self, m: Mission, slices: dict[str, list]):
        self.m, self.slices = m, slices
        self.counters = common.daemon_counters(m)


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Flight:
    m = common.hover_mission(tmp_path_factory.mktemp("semantic"))
    marks: dict[str, int] = {}
    with m:
        for i, (name, msgs) in enumerate(EVENTS.items()):

            def act(name=name, msgs=msgs):
                marks[name] = len(m.gcs_messages)
                for msg in msgs:
                    m.send(msg)

            m.at(T0 + DT * i, act)
        m.at(END_S - DT, lambda: marks.setdefault("_end", len(m.gcs_messages)))
        m.at(END_S - DT / 2, lambda: common.request_read(m, 0))  # X_KP, once more at the end
        m.run_until(END_S)
        m.idle(0.2)
    names = list(EVENTS) + ["_end"]
    slices = {n: m.gcs_messages[marks[n] : marks[names[i + 1]]] for i, n in enumerate(names[:-1])}
    return Flight(m, slices)


def _texts(f: Flight, name: str) -> list[str]:
    return [x.text for x in f.slices[name] if x.get_type() == "STATUSTEXT"]


def _assert_rejected(f: Flight, name: str, words: list[str]) -> None:
    texts = _texts(f, name)
    assert len(texts) == len(EVENTS[name]), f"{name}: one STATUSTEXT per bad message, got {texts}"
    for text, word in zip(texts, words):
        assert text.startswith("rejected") and word in text, f"{name}: {text!r} should say {word!r}"


def _assert_nothing_changed(f: Flight) -> None:
    err = common.hover_error_m(f.m, T0, END_S)
    assert err < 0.02, f"the vehicle moved: {100 * err:.2f} cm from the hover point"
    assert f.counters["setpoints_accepted"] == 1, f"only the take-off setpoint was accepted: {f.counters}"
    hb = [x for x in f.m.gcs_messages if x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 191][-1]
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mav.MAV_STATE_ACTIVE, (
        "still armed and flying"
    )
    changes = [t for t in f.m.statustexts() if "->" in t]
    assert changes == ["DISARMED->IDLE: arm command", "IDLE->FLYING: take-off"], (
        f"no state change after take-off: {changes}"
    )
    ok, why = common.actuators_ok(f.m)
    assert ok, why


def test_nan_setpoints_rejected(flight):
    _assert_rejected(
        flight, "nan", ["position not finite", "position not finite", "yaw not finite", "quaternion not finite"]
    )
    _assert_nothing_changed(flight)


def test_inf_setpoints_rejected(flight):
    _assert_rejected(flight, "inf", ["position not finite"] * 3 + ["quaternion not finite"])
    _assert_nothing_changed(flight)


def test_huge_setpoints_rejected(flight):
    _assert_rejected(
        flight, "huge", ["outside geofence", "outside geofence", "yaw not finite or > 2 pi", "norm", "tilt over 30"]
    )
    _assert_nothing_changed(flight)


def test_setpoints_outside_the_geofence_rejected(flight):
    _assert_rejected(
        flight, "geofence", ["x=150 m outside geofence", "y=-100.5 m outside", "z=-60 m outside", "z=1 m outside"]
    )
    _assert_nothing_changed(flight)


def test_unsupported_frames_rejected(flight):
    _assert_rejected(
        flight,
        "frame",
        ["frame 0 unsupported", "frame 8 unsupported", "frame 9 unsupported", "ignores position", "ignores attitude"],
    )
    _assert_nothing_changed(flight)


def test_wrong_target_ids_ignored_silently_and_counted(flight):
    answered = [
        x.get_type() for x in flight.slices["target"] if x.get_type() in ("STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE")
    ]
    assert not answered, f"wrong targets get no answer at all: {answered}"
    assert flight.counters["wrong_target"] == len(EVENTS["target"]), f"each counted: {flight.counters}"
    _assert_nothing_changed(flight)  # the forced disarm to (1, 1) did not disarm us


def _param_values(f: Flight, name: str) -> list:
    return [x for x in f.slices[name] if x.get_type() == "PARAM_VALUE"]


def test_param_set_out_of_bounds_refused_with_unchanged_value(flight):
    _assert_rejected(
        flight, "param_bounds", ["X_KP outside [0, 1000]", "X_KD outside [0, 200]", "Z_KI outside", "YAW_KP outside"]
    )
    got = {x.param_id: x.param_value for x in _param_values(flight, "param_bounds")}
    cfg = flight.m.cfg.control
    assert got == {"X_KP": cfg.x.kp, "X_KD": cfg.x.kd, "Z_KI": cfg.z.ki, "YAW_KP": cfg.yaw.kp}, (
        f"unchanged values: {got}"
    )
    _assert_nothing_changed(flight)


def test_param_set_of_the_wrong_type_refused_with_unchanged_value(flight):
    _assert_rejected(flight, "param_type", ["X_KP needs type REAL32", "ROLL_KD needs type REAL32"])
    got = {x.param_id: x.param_value for x in _param_values(flight, "param_type")}
    cfg = flight.m.cfg.control
    assert got == {"X_KP": cfg.x.kp, "ROLL_KD": cfg.roll.kd}, f"unchanged values: {got}"
    final = [x for x in flight.m.gcs_messages if x.get_type() == "PARAM_VALUE" and x.param_id == "X_KP"][-1]
    assert final.param_value == cfg.x.kp, f"X_KP read back at the end: {final.param_value}"
    _assert_nothing_changed(flight)


def test_param_set_of_an_unknown_name_refused(flight):
    _assert_rejected(flight, "param_unknown", ["FOO_KP unknown", "X_KQ unknown", "unknown"])
    assert not _param_values(flight, "param_unknown"), "no PARAM_VALUE for a name that does not exist"
    _assert_nothing_changed(flight)


def test_arm_without_feedback_refused(tmp_path):
    with Mission(common.PATENT_HEX, overrides={"failsafe": {"feedback_timeout_s": 0.2}}, workdir=tmp_path) as m:
        m.run_until(0.5)  # feedback flowing, disarmed
        time.sleep(0.4)  # the simulator is not served: feedback goes stale
        m.send(mav.MAVLink_command_long_message(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        end = time.monotonic() + 0.5
        acks = []
        while not acks and time.monotonic() < end:
            m.drain_gcs()  # the ground-station link only
            acks = common.answers(m, "COMMAND_ACK")
            time.sleep(0.002)
        m.run_until(1.0)  # feedback back: still disarmed, motors stopped
        texts = m.statustexts()
    assert acks and acks[0].result == mav.MAV_RESULT_TEMPORARILY_REJECTED, f"arm refused: {acks}"
    assert "rejected: arm without fresh feedback" in texts, texts
    assert not any("->" in t for t in texts), f"no state change: {texts}"
    assert all(w == 0.0 for row in m.trace.omega_cmd for w in row), "disarmed: every motor command 0"
