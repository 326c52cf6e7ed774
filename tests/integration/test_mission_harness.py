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
