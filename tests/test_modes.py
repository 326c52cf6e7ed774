"""The mode table (hexlink.core.modes), row by row, with no socket and no session."""

from __future__ import annotations

import pytest

from hexlink.core.modes import (
    TABLE,
    ArmRequest,
    AutopilotArmed,
    AutopilotArmRefused,
    AutopilotDisarmed,
    DisarmRequest,
    Do,
    EnvelopeExceeded,
    FeedbackTimeout,
    GcsLost,
    Landed,
    Mode,
    Reply,
    Severity,
    TakeoffSetpoint,
    transition,
)

D, I, F, FS = Mode.DISARMED, Mode.IDLE, Mode.FLYING, Mode.FAILSAFE


def test_arm_without_fresh_feedback_is_rejected():
    for mode in (D, FS):
        out = transition(mode, ArmRequest(feedback_fresh=False))
        assert out.mode is mode, f"{mode}: arm without feedback must not change the mode"
        assert out.reply is Reply.TEMPORARILY_REJECTED, f"{mode}: reply {out.reply}"
        assert out.text == "rejected: arm without fresh feedback" and out.severity is Severity.WARNING


def test_arm_with_feedback_goes_idle_holding_the_pose():
    out = transition(D, ArmRequest(feedback_fresh=True))
    assert out.mode is I and out.reply is Reply.ACCEPTED and out.text == "arm command"
    assert out.actions[:2] == (Do.HOLD_POSE, Do.SET_GROUND), f"actions {out.actions}"


def test_arm_with_an_autopilot_is_forwarded_and_waits():
    out = transition(D, ArmRequest(feedback_fresh=True, autopilot=True))
    assert out.mode is D, "the daemon must not arm before the autopilot has"
    assert out.reply is Reply.PENDING and out.actions == (Do.FORWARD_ARM,)
    armed = transition(D, AutopilotArmed())
    assert armed.mode is I and armed.reply is Reply.ACCEPTED
    refused = transition(D, AutopilotArmRefused("autopilot refused arm (DENIED)"))
    assert refused.mode is D and refused.reply is Reply.DENIED
    assert refused.text == "rejected: autopilot refused arm (DENIED)"


def test_arming_again_while_armed_is_accepted_and_changes_nothing():
    for mode in (I, F):
        out = transition(mode, ArmRequest(feedback_fresh=False))
        assert out.mode is mode and out.reply is Reply.ACCEPTED and out.actions == () and out.text is None


def test_takeoff_threshold_starts_the_flight():
    out = transition(I, TakeoffSetpoint())
    assert out.mode is F and out.actions == (Do.START_FLIGHT,) and out.text == "take-off"
    assert transition(D, TakeoffSetpoint()).mode is D, "no take-off while disarmed"


def test_disarm_in_flight_needs_the_force_value():
    out = transition(F, DisarmRequest(forced=False))
    assert out.mode is F and out.reply is Reply.DENIED and out.text == "rejected: disarm in flight needs force"
    forced = transition(F, DisarmRequest(forced=True))
    assert forced.mode is D and forced.reply is Reply.ACCEPTED and Do.FORWARD_DISARM in forced.actions


def test_disarm_from_every_other_mode():
    for mode in (I, FS):
        out = transition(mode, DisarmRequest())
        assert out.mode is D and out.reply is Reply.ACCEPTED and out.text == "disarm command"
    out = transition(D, DisarmRequest())
    assert out.mode is D and out.reply is Reply.ACCEPTED and out.text is None, "disarmed stays, silently"


def test_feedback_timeout_fails_safe_and_descends():
    out = transition(F, FeedbackTimeout())
    assert out.mode is FS and out.severity is Severity.CRITICAL and out.text == "feedback lost"
    assert out.actions == (Do.START_DESCENT,)
    on_ground = transition(I, FeedbackTimeout())
    assert on_ground.mode is FS and Do.FORWARD_DISARM in on_ground.actions, (
        "a failsafe on the ground asks the autopilot to disarm too"
    )
    assert transition(D, FeedbackTimeout()).mode is D, "disarmed: nothing to fail"


def test_ground_station_loss_holds_or_lands():
    hold = transition(F, GcsLost("hold"))
    assert hold.mode is F and hold.actions == () and hold.text == "ground station lost; action: hold"
    land = transition(F, GcsLost("land"))
    assert land.mode is F and land.actions == (Do.LAND_SETPOINT,)
    assert transition(I, GcsLost("land")).actions == (), "on the ground there is nothing to land"


def test_losing_control_says_so_and_holds_or_lands_never_disarms():
    hold = transition(F, EnvelopeExceeded("4.2 m off", "hold"))
    assert hold.mode is F and hold.actions == (Do.HOLD_HERE,)
    assert hold.text == "losing control: 4.2 m off; action: hold" and hold.severity is Severity.CRITICAL
    land = transition(F, EnvelopeExceeded("tilt 50 deg", "land"))
    assert land.mode is F and land.actions == (Do.HOLD_HERE, Do.LAND_SETPOINT), "land where it is now"
    report = transition(F, EnvelopeExceeded("tilt 50 deg", "report"))
    assert report.mode is F and report.actions == () and report.severity is Severity.CRITICAL
    for mode in (D, I, FS):  # only a flight can lose control; on the ground nothing happens
        out = transition(mode, EnvelopeExceeded("tilt 50 deg", "land"))
        assert out.mode is mode and out.actions == () and out.text is None


def test_landing_detection_goes_idle():
    out = transition(F, Landed())
    assert out.mode is I and out.text == "landed"
    assert transition(I, Landed()).mode is I


def test_rearm_after_failsafe():
    on_ground = transition(FS, ArmRequest(feedback_fresh=True, airborne=False))
    assert on_ground.mode is I and on_ground.reply is Reply.ACCEPTED
    assert Do.SET_GROUND not in on_ground.actions, "the ground reference survives a failsafe"
    assert Do.ANSWER_PENDING in on_ground.actions, "the feedback left unanswered is answered"
    airborne = transition(FS, ArmRequest(feedback_fresh=True, airborne=True))
    assert airborne.mode is I and Do.TAKE_OFF in airborne.actions, "airborne re-arm flies at once"


def test_autopilot_disarming_stops_the_daemon():
    for mode in (I, F):
        out = transition(mode, AutopilotDisarmed("autopilot rebooted"))
        assert out.mode is D and out.text == "autopilot rebooted"
    assert transition(F, AutopilotDisarmed("x")).severity is Severity.CRITICAL


@pytest.mark.parametrize(
    "key", sorted(TABLE, key=lambda k: (k[0].value, k[1].__name__)), ids=lambda k: f"{k[0].value}-{k[1].__name__}"
)
def test_every_transition_says_why(key):
    """Every row that changes the mode carries the text its STATUSTEXT reports."""
    mode, event_type = key
    samples = {
        ArmRequest: ArmRequest(feedback_fresh=True),
        DisarmRequest: DisarmRequest(forced=True),
        AutopilotArmed: AutopilotArmed(),
        AutopilotArmRefused: AutopilotArmRefused("no"),
        AutopilotDisarmed: AutopilotDisarmed("gone"),
        TakeoffSetpoint: TakeoffSetpoint(),
        Landed: Landed(),
        FeedbackTimeout: FeedbackTimeout(),
        GcsLost: GcsLost("hold"),
        EnvelopeExceeded: EnvelopeExceeded("tilt 50 deg", "hold"),
    }
    out = transition(mode, samples[event_type])
    if out.mode is not mode:
        assert out.text, f"{mode.value} + {event_type.__name__} → {out.mode.value} has no text"


def test_pairs_outside_the_table_change_nothing():
    out = transition(D, Landed())
    assert out.mode is D and out.reply is None and out.text is None and out.actions == ()
