"""Hover-thrust scale estimation (hexlink.core.hover_estimator) against a plant written here:
a vertical point mass with a first-order thrust lag and a mass/thrust mismatch."""

from __future__ import annotations

import itertools

import pytest

from hexlink.core import hover_estimator as he

G = 9.80665
DT = 0.004


def _hover(true_scale: float, p: he.HoverEstimatorParams, t_s: float = 4.0, z0: float = -2.0, airborne=True):
    """Hold z with a PD on a plant that delivers (asked specific force)/true_scale."""
    est = he.initial(0.0 if airborne else z0, 0.0)
    z, vz, f_lag = z0, 0.0, -G
    trace = []
    for _ in range(int(t_s / DT)):
        a_cmd = 8.0 * (z0 - z) - 5.0 * vz  # NED
        est = he.step(est, a_cmd, z, vz, DT, p)
        asked = est.scale * (a_cmd - G)
        f_lag += (asked / true_scale - f_lag) * DT / (p.motor_time_constant_s + DT)
        acc = f_lag + G
        vz += acc * DT
        z += vz * DT
        trace.append(est.scale)
    return est, trace


def test_converges_to_the_true_scale() -> None:
    p = he.HoverEstimatorParams()
    true = 1.2 / 0.9  # mass +20 %, k1 −10 %
    est, _trace = _hover(true, p)
    assert est.scale == pytest.approx(true, rel=0.01), f"estimate {est.scale:.4f}, true {true:.4f}"


def test_nominal_plant_stays_at_one() -> None:
    _est, trace = _hover(1.0, he.HoverEstimatorParams())
    assert max(abs(s - 1.0) for s in trace) < 1e-3, "a right config must not move the estimate"


def test_rate_limit_and_bounds() -> None:
    p = he.HoverEstimatorParams(rate_limit_per_s=0.2, scale_max=1.5)
    _, trace = _hover(3.0, p, t_s=6.0)
    steps = [b - a for a, b in itertools.pairwise(trace)]
    assert max(steps) <= 0.2 * DT + 1e-12, "never faster than the rate limit"
    assert max(trace) == pytest.approx(1.5), "clamped at scale_max"


def test_not_estimated_on_the_ground() -> None:
    """On the ground (z0 = take-off point, nothing moves) the ground's push is not thrust."""
    p = he.HoverEstimatorParams()
    est = he.initial(0.0, 0.0)
    for _ in range(500):
        est = he.step(est, 0.0, 0.0, 0.0, DT, p, ref_z_m=0.0)
    assert est.scale == 1.0 and not est.airborne


def test_takeoff_rule_raises_the_scale_while_held_on_the_ground() -> None:
    p = he.HoverEstimatorParams()
    est = he.initial(0.0, 0.0)
    for _ in range(50):  # 0.2 s with the reference 0.5 m up, vehicle still on the ground
        est = he.step(est, -3.0, 0.0, 0.0, DT, p, ref_z_m=-0.5)
    assert est.scale == pytest.approx(1.0 + p.rate_limit_per_s * 50 * DT), "rises at the rate limit"


def test_disabled_keeps_one() -> None:
    est, _ = _hover(1.3, he.HoverEstimatorParams(enabled=False))
    assert est.scale == 1.0
