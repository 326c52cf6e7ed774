"""Feedback and actuation delay in the loop model (hexlink.core.control, issue 18 §3): the
predictor against the closed-form motor-lag response, and in process on tilted-hex the
motor-lag fit no longer reads a 12 ms feedback delay as a slower motor."""

from __future__ import annotations

import math

import pytest

from hexlink.config import ScenarioConfig
from hexlink.core.control import _predict_rotation
from hexlink.core.frames import DOF_INDEX
from hexlink.core.metrics import step_metrics
from sitl.demo import STEPS, script
from sitl.inprocess import from_file


def test_predictor_matches_the_first_order_lag_in_closed_form():
    # one axis driven by a constant command u through a first-order lag τ from a0, plus d:
    # ω̇ = u + (a0 − u)e^{−t/τ} + d → ω(T) = ω0 + (u + d)T + (a0 − u)τ(1 − e^{−T/τ}),
    # θ(T) = ω0·T + ½(u + d)T² + (a0 − u)τ(T − τ(1 − e^{−T/τ}))
    tau, dt, n = 0.03, 0.004, 5
    u, a0, d, w0 = 12.0, -3.0, 0.7, 0.4
    T = n * dt
    w, q = _predict_rotation(
        (0.0, w0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, a0, 0.0), (0.0, d, 0.0), [((0.0, u, 0.0), None)] * n, dt, tau
    )
    e = 1.0 - math.exp(-T / tau)
    assert w[1] == pytest.approx(w0 + (u + d) * T + (a0 - u) * tau * e, rel=1e-12)
    theta = w0 * T + 0.5 * (u + d) * T * T + (a0 - u) * tau * (T - tau * e)
    assert 2.0 * math.atan2(q[2], q[0]) == pytest.approx(theta, rel=2e-3)  # second order per tick
    assert w[0] == w[2] == 0.0 and q[1] == q[3] == 0.0  # the other axes are left alone
    # no commands: nothing moves
    assert _predict_rotation((0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (1, 1, 1), (0, 0, 0), [], dt, tau) == (
        (0.1, 0.2, 0.3),
        (1.0, 0.0, 0.0, 0.0),
    )


def _fly(delay_periods: int, compensate: bool):
    ov = {"failsafe": {"feedback_timeout_s": 2.0}, "sim": {"feedback_delay_periods": delay_periods}}
    # told (250 Hz feedback), or neither told nor measured (by default the daemon would measure
    # the simulator's delay over TIMESYNC: tests/test_session_timesync.py)
    ov["control"] = (
        {"feedback_delay_s": delay_periods * 0.004, "feedback_delay_source": "configured"}
        if compensate
        else {"feedback_delay_source": "configured"}
    )
    with from_file("config/tilted-hex.toml", overrides=ov, scenario=ScenarioConfig()) as f:
        script(f)
        f.run_until(39.0)
    t, pose, sp, _ = f.trace.arrays()
    out = {}
    for seg in STEPS:
        if seg.dof in ("roll", "pitch"):
            sel = (t >= seg.t_start) & (t < seg.t_end)
            out[seg.dof] = step_metrics(t[sel], pose[sel], sp[sel], DOF_INDEX[seg.dof], seg.t_start, seg.start_value)
    return out, f.session.flight.ctrl.observer.tau_s


def test_a_known_feedback_delay_is_not_read_as_motor_lag_and_the_steps_stay_nominal():
    # tilted-hex, 12 ms of feedback delay (3 periods at 250 Hz), motors τ = 30 ms
    steps, tau = _fly(3, compensate=False)
    # the failure this fixes: the fit absorbs the delay (τ̂ ≈ 54 ms), the roll step overshoots
    assert tau > 0.045
    assert steps["roll"].overshoot > 0.05
    steps, tau = _fly(3, compensate=True)
    assert tau == pytest.approx(0.03, rel=0.05)
    for dof in ("roll", "pitch"):
        assert steps[dof].overshoot < 0.03, dof
        assert steps[dof].settling_s < 0.3, dof  # nominal (no delay): 0.21-0.22 s


def test_the_configured_delay_is_reported_beside_the_feedback_rate():
    ov = {"control": {"feedback_delay_s": 0.008, "actuation_delay_s": 0.004}}
    with from_file("config/tilted-hex.toml", overrides=ov, scenario=ScenarioConfig()) as f:
        f.arm(0.5)
        f.run_until(3.0)
    texts = f.statustexts()
    assert "feedback 250 Hz (asked 250)" in texts and "feedback loop delay 12 ms (configured)" in texts, texts
    assert all(len(t) <= 50 for t in texts)  # STATUSTEXT's 50 characters: nothing cut
