"""Integration: module 110 on measured rotor speeds (ESC_TELEMETRY), the patent's option.

``speed_source = "measured"`` adds each increment to the rotor speeds the vehicle reports. That
is an incremental (velocity-form) actuator: it only works when the rotors settle within one
control period. With fast motors (τ = 0.5 ms against the 4 ms period) the vehicle takes off and
holds; the daemon warns when the motors are slower than a fifth of the period.
"""

from __future__ import annotations

import numpy as np
import pytest

from sitl.mission import Mission

from .conftest import AIRFRAMES

pytestmark = pytest.mark.integration


def _overrides(tau_s: float) -> dict:
    return {
        "failsafe": {"feedback_timeout_s": 2.0},
        "sim": {"esc_telemetry": True},
        "decoupler": {"speed_source": "measured"},
        "vehicle": {"motor_time_constant_s": tau_s},
    }


def test_measured_speeds_fly_with_fast_motors(tmp_path):
    with Mission(AIRFRAMES["patent-hex"], overrides=_overrides(0.0005), workdir=tmp_path) as m:
        m.arm(0.5)
        m.goto(1.0, 0.0, 0.0, -2.0)
        m.run_until(10.0)
    t, pose, _, omega = m.trace.arrays()
    hold = t > 7.0
    # ESC rpm are integers: increments smaller than one rpm step vanish, so a few cm remain
    assert np.all(np.abs(pose[hold, 2] + 2.0) < 0.10), (
        f"hover at 2 m: z in {pose[hold, 2].min():.3f}..{pose[hold, 2].max():.3f}"
    )
    assert np.all(np.abs(pose[hold, 0:2]) < 0.05), "x, y held"
    assert np.ptp(omega[hold], axis=0).max() < 20.0, "no rotor oscillation while holding"
    log = (tmp_path / "daemon.log").read_text()
    assert "speed_source = measured" not in log, "no warning for fast motors"


def test_measured_speeds_warn_for_slow_motors(tmp_path):
    with Mission(AIRFRAMES["patent-hex"], overrides=_overrides(0.03), workdir=tmp_path) as m:
        m.run_until(0.1)
    log = (tmp_path / "daemon.log").read_text()
    assert "speed_source = measured" in log and "motor_time_constant_s" in log, log[-1500:]
