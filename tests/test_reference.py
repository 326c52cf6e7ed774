"""The time-optimal jerk-limited reference (hexlink.core.reference): no overshoot, limits kept,
arrival close to the analytic minimum time, at rest exactly on the target, yaw wraps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hexlink.core.reference import (
    AxisLimits,
    min_time_profile,
    reference_step,
    step_bound,
    stop_displacement,
)

DT = 0.004


def _run(
    lim: AxisLimits,
    target: float,
    p0: float = 0.0,
    v0: float = 0.0,
    a0: float = 0.0,
    t_s: float = 6.0,
    dt: float = DT,
    wrap: bool = False,
) -> np.ndarray:
    p, v, a = p0, v0, a0
    rows = []
    for _ in range(round(t_s / dt)):
        p, v, a, j = reference_step(p, v, a, target, dt, lim, wrap)
        rows.append((p, v, a, j))
    return np.array(rows)


def test_symmetric_profile_matches_closed_form() -> None:
    # a = 2, J = 10, D = 1: t_j = 0.2 s, v_p solves v_p (v_p/2 + 0.2) = 1 → v_p = −0.2 + √(0.04 + 2)
    vp = -0.2 + math.sqrt(0.04 + 2.0)
    prof = min_time_profile(1.0, 2.0, 2.0, 10.0)
    assert prof.peak_velocity == pytest.approx(vp, rel=1e-9), "peak speed by hand"
    assert prof.duration_s == pytest.approx(2 * (vp / 2.0 + 0.2), rel=1e-9), "T = 2 (v_p/a + a/J)"
    p, v, a = prof.state_at(prof.duration_s)
    assert (p, v, a) == pytest.approx((1.0, 0.0, 0.0), abs=1e-9), "ends at rest on the target"


def test_pure_jerk_profile_by_hand() -> None:
    # a never reached: D = 2 J t_j³ → t_j = (D / 2J)^(1/3), T = 4 t_j
    prof = min_time_profile(0.1, 1e9, 1e9, 100.0)
    tj = (0.1 / 200.0) ** (1 / 3)
    assert prof.duration_s == pytest.approx(4 * tj, rel=1e-6)


def test_velocity_limit_adds_cruise() -> None:
    prof = min_time_profile(10.0, 2.0, 2.0, 1e9, velocity=1.0)
    # accel 0.5 s covering 0.25 m each end, 9.5 m at 1 m/s: T = 0.5 + 9.5 + 0.5
    assert prof.duration_s == pytest.approx(10.5, rel=1e-6)


@pytest.mark.parametrize(
    "lim, step",
    [
        (AxisLimits(2.7, 1.35, 11.0, math.inf), 1.0),  # patent-hex x: pushes harder forward than back
        (AxisLimits(2.7, 1.35, 11.0, math.inf), -1.0),
        (AxisLimits(7.4, 15.4, 64.0, 2.0), -2.0),  # take-off: up (−z) strong, speed limited
        (AxisLimits(63.0, 63.0, 265.0, math.inf), math.radians(10.0)),
        (AxisLimits(3.76, 3.76, 15.7, math.inf), math.radians(30.0)),
    ],
)
def test_step_is_near_minimum_time_without_overshoot(lim, step) -> None:
    rows = _run(lim, step)
    p, v, a = rows[:, 0], rows[:, 1], rows[:, 2]
    assert np.max(p * np.sign(step)) <= abs(step) * (1 + 1e-4), f"overshoot: peak {np.max(p * np.sign(step))}"
    assert np.all(a <= lim.accel_pos + 1e-9) and np.all(a >= -lim.accel_neg - 1e-9), "acceleration limits"
    assert np.all(np.abs(np.diff(a)) <= lim.jerk * DT * (1 + 1e-9) + 1e-12), "jerk limit"
    assert np.all(np.abs(v) <= lim.velocity * (1 + 1e-3)), "velocity limit"
    band, arrive = step_bound(step, lim)
    t_band = (int(np.argmax(np.abs(p - step) <= 0.02 * abs(step))) + 1) * DT
    at_rest = np.nonzero((p == step) & (v == 0.0) & (a == 0.0))[0]
    assert len(at_rest), "must come to rest exactly on the target"
    t_arrive = (at_rest[0] + 1) * DT
    # the greedy tick law loses at most a few ticks against the analytic optimum
    assert band - DT <= t_band <= band + 3 * DT, f"band entry {t_band:.3f} s, optimum {band:.3f} s"
    assert arrive - DT <= t_arrive <= arrive + 6 * DT, f"arrival {t_arrive:.3f} s, optimum {arrive:.3f} s"
    assert np.all(rows[at_rest[0] :, 0] == step), "stays on the target once there"


def test_at_rest_on_target_is_unchanged() -> None:
    lim = AxisLimits(1.0, 1.0, 10.0, math.inf)
    assert reference_step(0.3, 0.0, 0.0, 0.3, DT, lim) == (0.3, 0.0, 0.0, 0.0)


def test_yaw_takes_the_short_way_round() -> None:
    lim = AxisLimits(4.0, 4.0, 20.0, math.inf)
    rows = _run(lim, math.radians(-170.0), p0=math.radians(170.0), wrap=True, t_s=3.0)
    assert rows[5, 1] > 0, "from +170° to −170° the short way is through +180° (positive rate)"
    assert rows[-1, 0] == pytest.approx(math.radians(-170.0), abs=1e-9)
    assert np.all(np.abs(rows[:, 0]) <= math.pi + 1e-12), "angle stays wrapped"


def test_stop_displacement_by_hand() -> None:
    # v = 1, a = 0, brake 2, J = 10: t1 = 0.2 (to −2), hold, t3 = 0.2; by hand v²/(2a) + v·a/(2J) = 0.25 + 0.1
    assert stop_displacement(1.0, 0.0, 5.0, 2.0, 10.0) == pytest.approx(0.35, rel=1e-9)
    assert stop_displacement(-1.0, 0.0, 2.0, 5.0, 10.0) == pytest.approx(-0.35, rel=1e-9), "mirror"


@settings(max_examples=60, deadline=None)
@given(
    target=st.floats(-3.0, 3.0),
    v0=st.floats(-2.0, 2.0),
    a0=st.floats(-1.0, 1.0),
    ap=st.floats(0.5, 20.0),
    an=st.floats(0.5, 20.0),
    jerk=st.floats(5.0, 500.0),
)
def test_from_any_state_it_converges_and_stays_in_limits(target, v0, a0, ap, an, jerk) -> None:
    assume(min(ap, an) / jerk >= 2 * DT)  # acceleration ramps of at least two ticks (see the module doc)
    lim = AxisLimits(ap, an, jerk, math.inf)
    a0 = max(-an, min(ap, a0))
    rows = _run(lim, target, v0=v0, a0=a0, t_s=12.0)
    assert np.all(rows[:, 2] <= ap + 1e-9) and np.all(rows[:, 2] >= -an - 1e-9), "acceleration limits"
    assert np.all(np.abs(np.diff(rows[:, 2])) <= jerk * DT * (1 + 1e-9) + 1e-9), "jerk limit"
    assert rows[-1, 0] == target and rows[-1, 1] == 0.0 and rows[-1, 2] == 0.0, f"not at rest on target: {rows[-1]}"
    # no overshoot beyond what the initial motion forces: compare with the unavoidable stop
    forced = stop_displacement(v0, a0, ap, an, jerk)
    if target != 0.0 and (forced * target < 0.0 or abs(forced) <= abs(target)):  # not carried past the target
        beyond = (rows[:, 0] - target) * math.copysign(1.0, target)
        # discrete braking from arbitrary states may pass the target by a hair (< 0.05 %)
        assert np.max(beyond) <= 5e-4 * max(1.0, abs(target)), f"overshoot {np.max(beyond)}"
