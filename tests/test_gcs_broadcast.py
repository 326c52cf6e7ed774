"""Broadcast (target_system 0) on the ground-station link: the parameter protocol and COMMAND_LONG
are acted on, as MAVLink's routing says for broadcasts; setpoints stay addressed-only."""

from __future__ import annotations

from pathlib import Path

import pytest

from hexlink.core.modes import Mode
from hexlink.link.codec import dialect as mav
from sitl.inprocess import from_file

PATENT = Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml"
N_PARAMS = 18  # docs/interface.md: index 0..17 (6 axes × KP, KI, KD)


def _fly(actions, until=2.0):
    f = from_file(PATENT)
    with f:
        for t, msg in actions:
            f.at(t, lambda m=msg: f.send(m))
        f.run_until(until)
    return f


def _after(f, t_s, kind):
    return [m for m in f.gcs_messages if m.get_type() == kind]


@pytest.mark.parametrize("target", [(0, 0), (0, 191), (1, 0), (1, 191)])
def test_param_request_list_broadcast_or_addressed(target):
    f = _fly([(0.5, mav.MAVLink_param_request_list_message(*target))])
    vals = [m for m in f.gcs_messages if m.get_type() == "PARAM_VALUE"]
    assert [m.param_index for m in vals] == list(range(N_PARAMS))
    assert f.session.counters.wrong_target == 0


def test_param_request_read_and_set_broadcast():
    f = _fly(
        [
            (0.5, mav.MAVLink_param_request_read_message(0, 0, b"X_KP", -1)),
            (0.7, mav.MAVLink_param_set_message(0, 0, b"X_KD", 3.25, mav.MAV_PARAM_TYPE_REAL32)),
            (0.9, mav.MAVLink_param_request_read_message(0, 0, b"", 2)),  # X_KD by index
        ]
    )
    vals = [(m.param_id, m.param_index, m.param_value) for m in f.gcs_messages if m.get_type() == "PARAM_VALUE"]
    assert len(vals) == 3, vals
    assert vals[0][:2] == ("X_KP", 0)
    assert vals[1] == ("X_KD", 2, 3.25) and vals[2] == ("X_KD", 2, 3.25), "the broadcast set took effect"
    assert f.session.counters.wrong_target == 0


def test_arm_command_to_all_systems_is_acted_on_and_acked():
    arm = mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
    f = _fly([(0.5, arm)])
    acks = [m for m in f.gcs_messages if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED)]
    assert acks[0].target_system == 255, "the ACK goes to the ground station that sent it"
    assert f.session.mode is not Mode.DISARMED


@pytest.mark.parametrize(
    "msg",
    [
        # another component on every system: not us
        mav.MAVLink_param_request_list_message(0, 1),
        mav.MAVLink_command_long_message(0, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0),
        # a setpoint to every vehicle: setpoints stay addressed
        mav.MAVLink_set_position_target_local_ned_message(
            0, 0, 0, mav.MAV_FRAME_LOCAL_NED, 2552, 1.0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0
        ),
        mav.MAVLink_set_attitude_target_message(0, 0, 0, 71, [1.0, 0, 0, 0], 0, 0, 0, 0.5),
    ],
    ids=["param-list-comp1", "arm-comp1", "position-broadcast", "attitude-broadcast"],
)
def test_other_broadcasts_are_ignored_silently_and_counted(msg):
    f = _fly([(0.5, msg)])
    answered = [m.get_type() for m in f.gcs_messages if m.get_type() in ("PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT")]
    assert answered == [], answered
    assert f.session.counters.wrong_target == 1
    assert f.session.mode is Mode.DISARMED
