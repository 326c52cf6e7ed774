"""The degraded-feedback harness (sitl.plant, sitl.degraded): correlated errors with the
statistics of an Ornstein–Uhlenbeck process, feedback and actuation delayed by exactly N
feedback periods, the named profiles."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import SimConfig, load_config
from sitl.degraded import PROFILES, FeedbackProfile, band_for
from sitl.plant import OrnsteinUhlenbeck, Plant

CONFIG = str(Path(__file__).resolve().parents[1] / "config" / "patent-hex.toml")  # from any directory


def _series(sigma: float, tc: float, dt: float, n: int, seed: str) -> np.ndarray:
    ou = OrnsteinUhlenbeck(sigma, tc, random.Random(seed))
    out = np.empty((n, 3))
    out[0] = ou.advance(None)
    for i in range(1, n):
        out[i] = ou.advance(dt)
    return out


def _autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


@pytest.mark.parametrize("dt", [0.004, 0.05])
def test_ou_variance_and_correlation_time_match_theory(dt):
    # theory: stationary std σ, autocorrelation exp(−k·dt/T). With T = 0.3 s and 2,000 s of
    # samples the estimates scatter by ~2-3 % (≈3,300 correlation times): 8 % is ~3 sigma, and
    # the fixed seed makes the check deterministic
    sigma, tc = 0.02, 0.3
    n = round(2000.0 / dt)
    x = _series(sigma, tc, dt, n, f"ou-{dt}")
    for c in range(3):
        assert np.std(x[:, c]) == pytest.approx(sigma, rel=0.08)
        lag = max(1, round(tc / dt))  # one time constant: ρ = e^-1 in theory
        rho = _autocorr(x[:, c], lag)
        tc_hat = -lag * dt / math.log(rho)
        assert tc_hat == pytest.approx(tc, rel=0.1)
    # the three axes are independent
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.05


def test_ou_is_exact_for_any_step_and_seeded():
    # exact discretisation: the one-step correlation is exp(−Δt/T) even for Δt ≫ T's sampling
    x = _series(1.0, 0.3, 0.6, 20000, "coarse")
    assert _autocorr(x[:, 0], 1) == pytest.approx(math.exp(-2.0), abs=0.03)
    assert np.std(x) == pytest.approx(1.0, rel=0.03)
    assert np.array_equal(_series(1.0, 0.3, 0.004, 50, "s"), _series(1.0, 0.3, 0.004, 50, "s"))
    assert not np.array_equal(_series(1.0, 0.3, 0.004, 50, "s"), _series(1.0, 0.3, 0.004, 50, "t"))
    assert np.all(_series(0.0, 0.3, 0.004, 10, "s") == 0.0)


def _plant(**sim) -> Plant:
    cfg = load_config(CONFIG)
    base = cfg.sim.model_dump()
    base.update(sim)
    base["scenario"] = {"initial_hover": True, "initial_position_ned_m": (0.0, 0.0, -2.0)}
    return Plant(cfg.vehicle, SimConfig.model_validate(base))


def test_plant_position_error_is_the_configured_ou_process():
    # the feedback's position minus the truth is the OU error, with its σ and time constant;
    # a hovering plant at a coarse feedback rate keeps this cheap
    p = _plant(
        physics_rate_hz=100.0,
        feedback_rate_hz=50.0,
        position_error_m=0.03,
        position_error_time_constant_s=0.2,
        velocity_error_m_s=0.01,
        attitude_error_rad=0.002,
    )
    errs, verrs = [], []
    for _ in range(4000):  # 80 s = 400 time constants
        fb = p.feedback()
        s = p.state
        errs.append(np.subtract(fb.position_ned_m, s[0:3]))
        verrs.append(np.subtract(fb.velocity_ned_m_s, s[3:6]))
        assert np.allclose(errs[-1], p.feedback_errors()[1])
        p.step_feedback_period()
    e = np.array(errs)
    assert np.std(e) == pytest.approx(0.03, rel=0.1)
    rho = _autocorr(e[:, 0], 10)  # 10 periods = 0.2 s = T
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    assert np.std(np.array(verrs)) == pytest.approx(0.01, rel=0.15)


def test_attitude_error_rotates_the_reported_attitude_by_the_ou_rotation_vector():
    p = _plant(attitude_error_rad=0.01)
    fb = p.feedback()
    q_true = p.state[6:10]
    ea = p.feedback_errors()[0]
    # q_fb = q_true ⊗ exp(ea/2): the body-frame rotation angle between them is |ea|
    dot = abs(sum(a * b for a, b in zip(q_true, fb.quat_wxyz)))
    assert 2.0 * math.acos(min(1.0, dot)) == pytest.approx(math.sqrt(sum(c * c for c in ea)), rel=1e-6)
    assert p.feedback() == fb  # asked again at the same instant: the same sample


@pytest.mark.parametrize("n", [1, 3])
def test_actuation_delay_applies_a_command_exactly_n_periods_later(n):
    p = _plant(actuation_delay_periods=n)
    k = p.steps_per_feedback
    before = p.omega_cmd
    new = tuple(v * 1.1 for v in before)
    p.step_feedback_period()
    t0 = p.steps
    p.set_command(new)
    while p.steps < t0 + n * k:
        assert p.omega_cmd == before, p.steps - t0
        p.step(1)
    p.step(1)  # the command is taken at the start of the step it is due
    assert p.omega_cmd == pytest.approx(new)
    # and without delay it is taken at once
    q = _plant()
    q.set_command(new)
    assert q.omega_cmd == pytest.approx(new)


@pytest.mark.parametrize("n", [1, 4])
def test_feedback_delay_reports_the_sample_of_n_periods_ago(n):
    p = _plant(feedback_delay_periods=n)
    ref = _plant()  # the same plant without delay, flown with the same commands
    first = p.feedback()
    history = []
    for i in range(12):
        cmd = tuple(v * (1.0 + 0.01 * i) for v in p.omega_cmd)
        for pl in (p, ref):
            pl.set_command(cmd)
        fb, now = p.feedback(), ref.feedback()
        history.append(now)
        if i >= n:
            assert fb == history[i - n]  # position, attitude, rates and its own time stamp
        else:
            assert fb == first
        p.step_feedback_period()
        ref.step_feedback_period()
    assert history[-1].time_boot_ms - p.feedback().time_boot_ms == (n - 1) * 4  # one more step since


def test_profiles_are_the_issue_s_and_convert_delays_to_whole_periods():
    assert PROFILES["fc-ekf"].sim_overrides(250.0)["feedback_delay_periods"] == 2
    assert PROFILES["harsh"].sim_overrides(250.0)["actuation_delay_periods"] == 2
    assert PROFILES["harsh"].sim_overrides(500.0)["feedback_delay_periods"] == 8
    h = PROFILES["harsh"].sim_overrides()
    assert h["rate_noise_rad_s"] == pytest.approx(math.radians(2.0))
    assert h["attitude_error_time_constant_s"] == 0.3 and h["position_error_time_constant_s"] == 1.5
    from hexlink.errors import ConfigError

    with pytest.raises(ConfigError):
        FeedbackProfile("odd", feedback_delay_ms=6.0).sim_overrides(250.0)
    # the settling band: 2 %, widened to 3σ of the feedback's own error
    assert band_for(PROFILES["exact"], "x", 1.0) == 0.02
    assert band_for(PROFILES["harsh"], "x", 1.0) == pytest.approx(0.09)
