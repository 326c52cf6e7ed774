"""Integration (issue 12): the standard mission as fast as the airframe allows.

Goals per step (2 % band, nominal plant): settle within the issue's time, overshoot < 5 %,
the other DOFs within 0.5 cm / 0.1°; and within 0.15 s of the minimum-time bound the demo
prints beside each figure.
A third, uneven airframe with only [vehicle] in its config flies the mission without
saturating the rotors on the ordinary steps.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from hexlink.service.ticklog import read_tick_log
from sitl import demo
from sitl.mission import Mission

from .conftest import OVERRIDES, ROOT

pytestmark = pytest.mark.integration

#: The issue's goals (s): patent-hex, tilted-hex.
GOAL_S = {
    "take-off": (2.0, 2.0),
    "x +1 m": (2.0, 1.8),
    "y +1 m": (2.0, 1.8),
    "z -1 m": (1.5, 1.5),
    "roll +10°": (0.4, 0.4),
    "pitch +10°": (0.4, 0.4),
    "yaw +30°": (0.9, 0.6),
}
FAST_COUPLING_M, FAST_COUPLING_RAD = 0.005, math.radians(0.1)
# No known shortfall left: the 10° roll step on patent-hex (90 % of its 11.2° static roll
# envelope, where the braking saturates a few ticks) moved pitch 0.18° with the PIDs alone;
# the rotation disturbance observer takes the cross-coupling out (0.09°).


@pytest.mark.parametrize("step", list(GOAL_S))
def test_step_meets_the_fast_goal(flight, step):
    m = flight.metrics[step]
    goal = GOAL_S[step][0 if flight.name == "patent-hex" else 1]
    bound = demo.step_bounds(flight.cfg)[step]
    assert m.settling_s <= goal, f"{flight.name} {step}: settled in {m.settling_s:.3f} s (goal {goal} s)"
    # the bound is the minimum-time profile under the controller's own (margin-reduced) limits;
    # the flight should come close to it (the motor-lag lead can even put it a tick or two ahead)
    assert m.settling_s <= bound + 0.15, f"{flight.name} {step}: {m.settling_s:.3f} s, bound {bound:.3f} s"
    assert m.overshoot < 0.05, f"{flight.name} {step}: overshoot {m.overshoot:.1%}"
    for other, dev in m.coupling.items():
        limit = FAST_COUPLING_M if other in ("x", "y", "z") else FAST_COUPLING_RAD
        assert dev <= limit, f"{flight.name} {step}: {other} moved {dev:.5f} (limit {limit:.5f})"


def test_uneven_airframe_with_only_a_vehicle_section_flies_unsaturated(tmp_path):
    path = ROOT / "config" / "uneven-hex.toml"
    assert set(tomllib.loads(path.read_text("utf-8"))) == {"vehicle"}, "the point: only a [vehicle] section"
    ticks = tmp_path / "ticks.csv"
    with Mission(path, overrides={**OVERRIDES, "logging": {"tick_log_path": str(ticks)}}, workdir=tmp_path) as m:
        demo.script(m)
        m.run_until(56.0)
    t, pose, sp, _ = m.trace.arrays()
    log = read_tick_log(ticks)
    tt = np.asarray(log.columns[next(iter(log.columns))], dtype=float)
    sat = np.asarray(log.columns["sat"], dtype=bool)
    steps = [s for s in demo.STEPS if s.t_end <= 56.0]
    for seg, metric in zip(steps, demo.evaluate(t, pose, sp)):
        window = (tt >= seg.t_start) & (tt < seg.t_end)
        assert not sat[window].any(), f"uneven-hex {seg.name}: {int(sat[window].sum())} saturated ticks"
        assert metric.overshoot < 0.05 and metric.settling_s < 2.0, f"uneven-hex {seg.name}: {metric.row()}"
    assert demo.tilted_hover_position_error(t, pose) < 0.05
