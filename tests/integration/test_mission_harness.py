"""The lockstep harness itself (sitl/mission.py): a slow machine must not fail a flight test.

The daemon times its ground-station link out in wall time (failsafe.gcs_timeout_s, 3 s); the
scripted ground station's HEARTBEAT is on simulated time (1 Hz). When a loaded machine slows the
lockstep flight below a third of real time, 1 s of simulated time is more than 3 s of wall and
the daemon lost the ground station (test_ground_station_stays_connected failed so under load).
Here the machine's slowness is made deterministic: every simulated period costs 15 ms of wall
(3.75 s of wall per simulated second).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench" / "robustness"))
import common  # noqa: E402

pytestmark = pytest.mark.integration

SLOW_PERIOD_WALL_S = 0.015


def test_ground_station_heartbeat_survives_a_slow_lockstep_flight(tmp_path):
    m = common.hover_mission(tmp_path)
    slow = {"on": False}

    def slow_machine(plant) -> None:
        if slow["on"]:
            time.sleep(SLOW_PERIOD_WALL_S)

    common.on_each_period(m, slow_machine)
    with m:
        m.run_until(1.0)
        slow["on"] = True
        wall0, t0 = time.monotonic(), m.server.plant.t_s
        m.run_until(2.2)
        wall = time.monotonic() - wall0
        sim = m.server.plant.t_s - t0
    log = common.daemon_log(m)
    assert wall / sim > m.cfg.failsafe.gcs_timeout_s, f"the flight really was slow: {wall / sim:.2f} s wall per sim s"
    assert "ground station lost" not in log, log[-800:]
    err = common.hover_error_m(m, 1.5, 2.2)
    assert err < 0.02, f"still hovering: {100 * err:.2f} cm"


def test_a_scripted_action_before_the_daemons_first_heartbeat_waits_for_it(tmp_path):
    """Fresh-clone run v5 (issue 21), made deterministic: under load the daemon's feedback reached
    the simulator before its first HEARTBEAT reached the scripted ground station, and the arm
    action of the first periods met ``assert daemon_address is not None`` (9 errors in
    test_robust_semantic's fixture). Here the harness is made to start the flight before it has
    read the ground-station link at all, so the arm comes with the address still unknown."""

    class _FlightFirst(common.Mission):
        def wait_for_daemon(self) -> None:  # the vehicle link only, as under that load
            deadline = time.monotonic() + 30.0
            while self.server.plant.steps == 0 and time.monotonic() < deadline:
                self.server.poll_once(0.02)
            assert self.server.plant.steps > 0, "the daemon never talked to the simulator"

    m = _FlightFirst(common.PATENT_HEX, overrides=common.OVERRIDES, workdir=tmp_path)
    m.goto(0.2, 0.0, 0.0, common.HOVER_Z_M)
    with m:
        assert m.daemon_address is None, "the ground-station link really was unread when the flight began"
        m.arm(m.server.plant.t_s)  # due at once: the very next period runs it
        m.run_until(3.0)
    assert m.daemon_address is not None
    err = common.hover_error_m(m, 2.5, 3.0)
    assert err < 0.02, f"the arm and the climb reached the daemon: hover error {100 * err:.2f} cm"
