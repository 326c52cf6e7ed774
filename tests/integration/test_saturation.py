"""Integration: steps that ask for more than the rotors can give cost neither altitude nor attitude.

An aggressive lateral reference (30 m/s²) and a 90° yaw step on the drag-only yaw of the radial
airframe both saturate the decoupler for hundreds of ticks. With ``prioritized`` (the default)
and ``airmode`` the lower-priority channels (x/y, yaw) are scaled and z, pitch, roll are delivered; with the
patent-literal ``clip`` the same flight loses altitude — shown here so the test can tell them apart.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexlink.service.ticklog import read_tick_log
from sitl.mission import Mission

from .conftest import AIRFRAMES

pytestmark = pytest.mark.integration

#: Given limits far beyond the derived ones (`hexlink inspect`: 1.3–3.1 m/s² lateral, 3.8 rad/s²
#: yaw on patent-hex; 20 rad/s² is 5× that): the references ask what the rotors cannot give. The jerk is left to be
#: derived from these accelerations (reached in control.jerk_time_constants motor lags).
AGGRESSIVE = {
    "x": {"ref_accel_limit": 30.0, "output_limit": 30.0},
    "yaw": {"ref_accel_limit": 20.0, "output_limit": 100.0},
}


def _fly(tmp_path, airframe: str, policy: str):
    ticks = tmp_path / "ticks.csv"
    overrides = {
        "failsafe": {"feedback_timeout_s": 2.0},
        "control": AGGRESSIVE,
        "decoupler": {"saturation": policy},
        "logging": {"tick_log_path": str(ticks)},
    }
    with Mission(AIRFRAMES[airframe], overrides=overrides, workdir=tmp_path) as m:
        m.arm(0.5)
        m.goto(1.0, 0.0, 0.0, -2.0)
        m.goto(7.0, 4.0, 0.0, -2.0)  # 4 m north as fast as the reference asks
        m.attitude(14.0, 0.0, 0.0, 90.0)  # then a quarter turn
        m.run_until(26.0)
    t, pose, _, _ = m.trace.arrays()
    saturated = int(np.sum(np.asarray(read_tick_log(ticks).columns["sat"])))
    return t, pose, saturated


def _worst(t, pose, t0, t1):
    sel = (t >= t0) & (t < t1)
    return (float(np.max(np.abs(pose[sel, 2] + 2.0))), math.degrees(float(np.max(np.abs(pose[sel, 3:5])))))


@pytest.mark.parametrize("policy", ["prioritized", "airmode"])
@pytest.mark.parametrize("airframe", sorted(AIRFRAMES))
def test_prioritized_saturation_keeps_altitude_and_attitude(tmp_path, airframe, policy):
    t, pose, saturated = _fly(tmp_path, airframe, policy)
    assert saturated > 50, f"{airframe}: the steps must really saturate the rotors ({saturated} ticks)"
    for name, t0, t1 in (("lateral step", 7.0, 14.0), ("yaw step", 14.0, 26.0)):
        dz, tilt = _worst(t, pose, t0, t1)
        assert dz < 0.02, f"{airframe} {name}: altitude moved {100 * dz:.2f} cm while saturated"
        assert tilt < 0.5, f"{airframe} {name}: pitch/roll moved {tilt:.3f}° while saturated"
    assert abs(pose[-1, 0] - 4.0) < 0.02 and abs(math.degrees(pose[-1, 5]) - 90.0) < 0.5, (
        f"{airframe}: the saturated steps still arrive: {pose[-1]}"
    )


def test_clip_loses_altitude_where_prioritized_does_not(tmp_path):
    t, pose, saturated = _fly(tmp_path, "patent-hex", "clip")
    dz, _ = _worst(t, pose, 7.0, 26.0)
    assert saturated > 50, f"clip: the steps must saturate ({saturated} ticks)"
    assert dz > 0.05, f"clip should visibly cost altitude here (moved only {100 * dz:.2f} cm)"
