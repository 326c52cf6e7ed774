"""DaemonSession without sockets: edge cases of the vehicle feed."""

from __future__ import annotations

from pathlib import Path

from hexlink.core.modes import Mode
from hexlink.link.codec import dialect as mav
from hexlink.link.session import VEHICLE
from sitl.inprocess import from_file

PATENT = Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml"


def _hovering():
    f = from_file(PATENT)
    f.__enter__()
    f.arm(0.5)
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(4.0)
    assert f.session.mode is Mode.FLYING
    return f


def _commands(out):
    return [
        m
        for side, data in out
        if side == VEHICLE
        for m in mav.MAVLink(None).parse_buffer(data) or []
        if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    ]


def test_a_repeated_feedback_sample_is_answered_again_without_stepping_the_controllers():
    f = _hovering()
    s = f.session
    data = f.vehicle.feedback()
    s.receive_bytes(VEHICLE, data, f.now_s)
    first = _commands(s.outgoing())
    state_after_first = s.flight
    ticks = s.counters.ticks
    s.receive_bytes(VEHICLE, data, f.now_s + 0.5)  # the same time_boot_ms again (a resend)
    again = _commands(s.outgoing())
    assert len(first) == 1 and len(again) == 1, "every sample is answered, the repeat too"
    assert list(again[0].controls) == list(first[0].controls), "the repeat gets the same command"
    assert s.flight is state_after_first and s.counters.ticks == ticks, "the controllers did not step"
    assert s.counter_summary()["feedback_repeated"] == 1


def test_time_going_back_does_not_divide_by_zero():
    f = _hovering()
    s = f.session
    later = f.vehicle.feedback()
    f.plant.step_feedback_period()
    f.plant.step_feedback_period()
    newer = f.vehicle.feedback()
    s.receive_bytes(VEHICLE, newer, f.now_s)
    s.receive_bytes(VEHICLE, later, f.now_s)  # an older sample after a newer one
    cmds = _commands(s.outgoing())
    assert len(cmds) == 2 and all(0.0 <= c <= 1.0 for m in cmds for c in m.controls)
    assert s.mode is Mode.FLYING


def test_the_hover_thrust_estimate_reaches_the_ground_station():
    """Mismatch: the plant is 20 % heavier with 10 % weaker rotors, so it needs 1.2 / 0.9 of the
    collective thrust the config predicts; HOVER_THR reports the estimate at 1 Hz in flight."""
    from hexlink.config import ScenarioConfig

    scenario = ScenarioConfig.model_validate({"mismatch": {"mass_scale": 1.2, "thrust_coeff_scale": 0.9}})
    f = from_file(PATENT, scenario=scenario)
    with f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -2.0)
        f.run_until(20.0)
    vals = [
        (m.time_boot_ms, m.value)
        for m in f.gcs_messages
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "HOVER_THR"
    ]
    assert len(vals) >= 15, f"about one a second in flight: {len(vals)}"
    gaps = [b - a for (a, _), (b, _) in zip(vals, vals[1:])]
    assert all(990 <= g <= 1010 for g in gaps), f"1 Hz of feedback time: {gaps}"
    assert abs(vals[-1][1] - 1.2 / 0.9) < 0.05, f"the estimate settles near 1.333: {vals[-1][1]:.3f}"


def test_tilt_setpoints_beyond_the_airframes_envelope_are_rejected_per_direction():
    """patent-hex holds about 17° nose up but under 9° nose down (hexlink inspect); a 12° demand
    is taken nose up and refused nose down, with the direction named."""
    import math

    from hexlink.core.frames import euler_to_quat
    from hexlink.link.codec import Codec

    f = _hovering()
    up, down, _, _ = f.session.control_params.tilt_limits_rad
    assert math.radians(12) < up and math.radians(12) > down, "the airframe's envelope is lopsided as expected"
    gcs = Codec(255, 190)
    for pitch_deg in (12.0, -12.0):
        q = [float(c) for c in euler_to_quat(0.0, math.radians(pitch_deg), 0.0)]
        f.session.receive_bytes(
            "gcs", gcs.encode(mav.MAVLink_set_attitude_target_message(0, 1, 191, 71, q, 0, 0, 0, 0)), f.now_s
        )
    texts = [
        m.text
        for side, data in f.session.outgoing()
        if side == "gcs"
        for m in (gcs.decode(data))
        if m.get_type() == "STATUSTEXT"
    ]
    assert abs(f.session.setpoint.pitch_rad - math.radians(12)) < 1e-6, "12° nose up is taken (float32 quaternion)"
    assert any(t.startswith("rejected: nose down over") for t in texts), texts


def test_every_frame_sent_has_the_next_sequence_number():
    from hexlink.link.codec import Codec

    c = Codec(1, 191)
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    seqs = [c.decode(c.encode(hb))[0].get_seq() for _ in range(300)]
    assert seqs == [i % 256 for i in range(300)], f"seq counts 0..255 and wraps: {seqs[:5]}…{seqs[-5:]}"
