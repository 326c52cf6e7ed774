"""The autopilot handshake and arming together (issue 10 §2–3), end to end with no sockets:
the daemon's real session against the simulator playing an autopilot (sitl/autopilot.py),
through the in-process link (sitl/inprocess.py), in simulated time."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import ScenarioConfig
from hexlink.core.modes import Mode
from hexlink.link.codec import dialect as mav
from sitl import demo
from sitl.inprocess import from_file

ROOT = Path(__file__).resolve().parent.parent
PATENT = ROOT / "config" / "patent-hex.toml"
#: the integration thresholds (tests/integration/test_flight.py)
SETTLE_LIMIT_S = {"x": 4.0, "y": 4.0, "z": 4.0, "pitch": 1.5, "roll": 1.5, "yaw": 2.5}
COUPLING_M, COUPLING_RAD = 0.02, math.radians(0.5)


def _fly(rate_hz: float, end_s: float = demo.END_S, scenario: ScenarioConfig | None = None, script=demo.script):
    # physics at 2 kHz so every asked rate is a whole number of physics steps (400 Hz = 5)
    f = from_file(
        PATENT, overrides={"link": {"feedback_rate_hz": rate_hz}, "sim": {"physics_rate_hz": 2000.0}}, scenario=scenario
    )
    with f:
        script(f)
        f.run_until(end_s)
    return f


def _acks(f, command: int) -> list:
    return [m for m in f.gcs_messages if m.get_type() == "COMMAND_ACK" and m.command == command]


@pytest.mark.parametrize("rate_hz", [100.0, 250.0, 400.0])
def test_standard_flight_at_the_rate_asked(rate_hz):
    f = _fly(rate_hz)
    t, pose, sp, _ = f.trace.arrays()
    period = np.median(np.diff(t))
    assert abs(period - 1.0 / rate_hz) < 1e-9, (
        f"the simulator feeds back every {period * 1e3:.2f} ms, asked {1e3 / rate_hz:g}"
    )
    texts = f.statustexts()
    assert f"feedback {rate_hz:.0f} Hz (asked {rate_hz:g})" in texts, f"the measured rate is reported: {texts}"
    assert not any("FAILSAFE" in x for x in texts), texts
    for m in demo.evaluate(t, pose, sp):
        limit = 4.0 if m.dof == "z" and m.step < -1.5 else SETTLE_LIMIT_S[m.dof]
        assert m.overshoot < 0.10 and m.settling_s <= limit, f"{rate_hz:g} Hz {m.dof} step: {m}"
        for other, dev in m.coupling.items():
            lim = COUPLING_M if other in ("x", "y", "z") else COUPLING_RAD
            assert dev <= lim, f"{rate_hz:g} Hz {m.dof} step: {other} moved {dev:.4f} (limit {lim:.4f})"
    assert demo.tilted_hover_position_error(t, pose) < 0.05


def test_fifty_hertz_flies_without_failsafe():
    f = _fly(50.0)
    t, pose, sp, _ = f.trace.arrays()
    assert abs(np.median(np.diff(t)) - 0.02) < 1e-9
    assert not any("FAILSAFE" in x for x in f.statustexts()), f.statustexts()
    take_off = demo.evaluate(t, pose, sp)[0]
    assert take_off.settling_s < 6.0 and abs(take_off.final_error) < 0.05, f"50 Hz take-off: {take_off}"


def test_every_stream_request_is_acknowledged():
    f = _fly(250.0, end_s=1.0, script=lambda f: None)
    reqs = f.session.autopilot.requests
    assert set(reqs) == {mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    assert all(r.result == mav.MAV_RESULT_ACCEPTED and r.tries == 1 for r in reqs.values()), reqs
    assert not f.session.autopilot.failed_requests()


def test_arm_is_forwarded_and_waits_for_the_autopilot():
    f = _fly(250.0, end_s=2.0, script=lambda f: f.arm(0.5))
    ack = _acks(f, mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [a.result for a in ack] == [mav.MAV_RESULT_ACCEPTED], ack
    assert f.vehicle.autopilot.armed, "the autopilot was asked to arm"
    assert f.session.mode is Mode.IDLE


def test_a_refused_arm_is_answered_with_the_autopilots_result():
    f = _fly(
        250.0,
        end_s=3.0,
        script=lambda f: (f.arm(0.5), f.goto(1.0, 0, 0, -2.0)),
        scenario=ScenarioConfig(autopilot_refuse_arm=True),
    )
    ack = _acks(f, mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [a.result for a in ack] == [mav.MAV_RESULT_DENIED], ack
    assert "rejected: autopilot refused arm (DENIED)" in f.statustexts(), f.statustexts()
    assert f.session.mode is Mode.DISARMED
    _, pose, _, omega = f.trace.arrays()
    assert np.all(omega == 0.0) and pose[-1][2] == 0.0, "motors must never turn when the autopilot refused"


def test_autopilot_disarming_in_flight_stops_the_daemon():
    f = _fly(
        250.0,
        end_s=8.0,
        scenario=ScenarioConfig(autopilot_disarm_at_s=5.0),
        script=lambda f: (f.arm(0.5), f.goto(1.0, 0, 0, -2.0)),
    )
    assert "FLYING->DISARMED: autopilot disarmed" in f.statustexts(), f.statustexts()
    t, _, _, _ = f.trace.arrays()
    cmd = np.array(f.trace.omega_cmd)
    after = cmd[t > 5.0 + 0.01]
    assert after.size and np.all(after == 0.0), "no motor command after the autopilot disarmed"


def test_autopilot_reboot_stops_the_daemon_and_asks_again():
    f = _fly(
        250.0,
        end_s=8.0,
        scenario=ScenarioConfig(autopilot_reboot_at_s=5.0),
        script=lambda f: (f.arm(0.5), f.goto(1.0, 0, 0, -2.0)),
    )
    texts = f.statustexts()
    assert any(x.startswith("FLYING->DISARMED: autopilot") for x in texts), texts
    assert f.session.mode is Mode.DISARMED
    reqs = f.session.autopilot.requests
    assert all(r.result == mav.MAV_RESULT_ACCEPTED for r in reqs.values()), "streams asked again after the reboot"
    assert f.vehicle.stats.commands > 0


def test_a_disarm_from_the_ground_station_disarms_the_autopilot_too():
    f = _fly(250.0, end_s=3.0, script=lambda f: (f.arm(0.5), f.arm(2.0, arm=False)))
    assert not f.vehicle.autopilot.armed, "the autopilot was asked to disarm"
    assert f.session.mode is Mode.DISARMED


def test_a_mode_change_is_relayed_to_the_autopilot_and_its_answer_back():
    """The daemon itself answers DO_SET_MODE UNSUPPORTED; relayed, the simulated autopilot
    accepts it (ACCEPTED reaches the ground station, one ACK for one command) and reports the
    new custom_mode in its HEARTBEAT."""
    link = lambda f: f.cfg.link  # noqa: E731
    f = _fly(
        250.0,
        end_s=2.0,
        script=lambda f: f.at(
            1.0,
            lambda: f.send(
                mav.MAVLink_command_long_message(
                    link(f).system_id, link(f).component_id, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0
                )
            ),
        ),
    )
    acks = _acks(f, mav.MAV_CMD_DO_SET_MODE)
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED], acks
    assert not f.session.relayed, "nothing left waiting"
    assert f.vehicle.autopilot.custom_mode == 4, "the autopilot got the mode (param2)"
