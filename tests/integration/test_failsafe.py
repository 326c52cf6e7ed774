"""Integration: feedback loss → failsafe (issue 4, "States and safety")."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from e2e.conftest import no_gc_pauses  # noqa: F401  (the cyclic GC off for this module, as in e2e)

from hexlink.link.codec import dialect as mav
from sitl.mission import Mission

from .conftest import AIRFRAMES

pytestmark = pytest.mark.integration
#: 0.5 s, not the default 0.2: the hover before the cut is lockstep, and beside the real-autopilot
#: tests (the other pytest worker) one lockstep period can take longer than 0.2 s of wall time —
#: a failsafe before the cut (issue 21). CUT_S stays well above it.
TIMEOUT_S = 0.5
CUT_S = 1.2
TICK_S = 1.0 / 250.0


def _hover_then_cut(tmp_path, failsafe: dict) -> tuple[Mission, float, int, float]:
    m = Mission(
        AIRFRAMES["patent-hex"], overrides={"failsafe": {"feedback_timeout_s": TIMEOUT_S, **failsafe}}, workdir=tmp_path
    )
    m.__enter__()
    m.arm(0.5)
    m.goto(1.0, 0.0, 0.0, -1.5)
    m.run_until(5.0)
    # cut the feedback: the simulator stops answering (nothing is polled) for CUT_S of wall time
    cut_wall = m.server.last_feedback_wall_s
    commands_at_cut = m.server.stats.commands
    time.sleep(CUT_S)
    return m, cut_wall, commands_at_cut, m.server.plant.t_s


def _critical(m: Mission):
    return [x for x in m.gcs_messages if x.get_type() == "STATUSTEXT" and x.severity == mav.MAV_SEVERITY_CRITICAL]


def test_feedback_loss_stops_commanding_and_reports_critical(tmp_path):
    m, cut_wall, commands_at_cut, t_cut = _hover_then_cut(tmp_path, {"action": "stop"})
    try:
        arrival = None
        end = time.monotonic() + 0.5
        while time.monotonic() < end:  # read the ground-station link only
            for data, _ in m.gcs.receive():
                for msg in m.codec.decode(data):
                    m.gcs_messages.append(msg)
                    if msg.get_type() == "STATUSTEXT" and arrival is None and "FAILSAFE" in msg.text:
                        arrival = time.monotonic()
            time.sleep(0.001)
        crit = _critical(m)
        assert crit and "feedback lost" in crit[0].text, f"no CRITICAL STATUSTEXT: {m.statustexts()}"
        assert arrival is not None
        # detected after the timeout; sleep(CUT_S) bounds the latest time we could have seen it
        assert arrival - cut_wall >= TIMEOUT_S - 0.01, "failsafe declared before the timeout"
        hb = [x for x in m.gcs_messages if x.get_type() == "HEARTBEAT"]
        assert hb[-1].system_status == mav.MAV_STATE_CRITICAL, "HEARTBEAT must report CRITICAL"
        assert not hb[-1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, "failsafe is not armed flight"
        # the simulator comes back (it re-sends its feedback): the daemon still commands nothing
        m.idle(2.5)
        assert m.server.stats.resent_feedback >= 1, "the simulator should have offered feedback again"
        # one command may still have been in flight at the cut (the answer to the last feedback
        # before it); none may answer a feedback sent after the timeout
        assert m.server.stats.commands <= commands_at_cut + 1, (
            f"{m.server.stats.commands - commands_at_cut} actuator commands after the failsafe"
        )
        assert m.server.plant.t_s <= t_cut + TICK_S + 1e-9, "simulated time advanced past the failsafe"
    finally:
        m.__exit__(None, None, None)


def test_failsafe_needs_a_new_arm(tmp_path):
    m, _, commands_at_cut, t_cut = _hover_then_cut(tmp_path, {"action": "stop"})
    try:
        m.idle(1.5)  # feedback flows again
        assert m.server.plant.t_s <= t_cut + TICK_S + 1e-9, "fresh feedback alone must not leave failsafe"
        t = m.server.plant.t_s
        # a ground station retries the arm until it is accepted (the daemon wants fresh feedback)
        seen = len(m.gcs_messages)
        accepted, end = False, time.monotonic() + 5.0
        while not accepted and time.monotonic() < end:
            m.send(mav.MAVLink_command_long_message(1, 191, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            m.idle(0.05)
            accepted = any(
                x.get_type() == "COMMAND_ACK" and x.result == mav.MAV_RESULT_ACCEPTED for x in m.gcs_messages[seen:]
            )
        assert accepted, "re-arming after failsafe was never accepted"
        m.run_until(t + 3.0)
        assert m.server.plant.t_s >= t + 3.0 - 1e-9, "arming again must resume control"
        assert "FAILSAFE->IDLE: arm command" in m.statustexts(), m.statustexts()
        z = m.trace.pose[-1][2]
        assert z < -1.0, f"the vehicle should still be flying after re-arming (z = {z:.2f})"
    finally:
        m.__exit__(None, None, None)


def test_descend_action_descends_open_loop_then_stops(tmp_path):
    m, _, _, t_cut = _hover_then_cut(
        tmp_path, {"action": "descend", "descend_time_s": 1.0, "descend_thrust_fraction": 0.9}
    )
    try:
        start = len(m.trace.t_s)
        m.run_until(t_cut + 1.5)  # the simulator re-sends its feedback; the daemon descends in lockstep
        # from the second period on: the first still carries the command sent before the cut
        cmds = np.array(m.trace.omega_cmd[start + 1 :])
        t = np.array(m.trace.t_s[start + 1 :])
        descending = cmds[t < t[0] + 0.9]
        assert np.all(descending > 0), "descent: motors must be spinning"
        # open loop: the same speed on every rotor of this symmetric airframe, √0.9 of hover speed
        hover_omega = 639.7  # rad/s, `hexlink inspect config/patent-hex.toml`, checked by tests/test_geometry.py
        assert np.ptp(descending) < 1.0, f"open-loop descent should be constant and symmetric: {descending[-1]}"
        assert descending[0][0] == pytest.approx(hover_omega * math.sqrt(0.9), rel=2e-3), descending[0]
        assert np.all(cmds[-1] == 0.0), "after descend_time_s the motors must be stopped"
        vz = np.diff([p[2] for p in m.trace.pose[start:]])
        assert np.sum(vz[: len(descending)]) > 0, "the vehicle should descend"
    finally:
        m.__exit__(None, None, None)
