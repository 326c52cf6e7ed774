"""The control law of hexlink.core.control: hover wrench, signs, reference, tilt limits, hover
scale, anti-windup, and the float hot path against a straightforward numpy version of the same
law (kept here)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import load_config
from hexlink.config.build import control_params
from hexlink.core import hover_estimator
from hexlink.core.control import (
    TAU_JERK_TOLERANCE,
    ControllerState,
    ControlParams,
    Feedback,
    Gains,
    RotationObserver,
    Setpoint,
    controller_step,
    hover_controls_at_attitude,
    initial_state,
)
from hexlink.core.frames import euler_to_quat, quat_to_rotvec
from hexlink.core.reference import AxisLimits, reference_step, step_bound

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665
DT = 0.004


@pytest.fixture(scope="module")
def params() -> ControlParams:
    cfg = load_config(ROOT / "config" / "patent-hex.toml")
    return control_params(cfg)


def _fb(pos=(0.0, 0.0, -2.0), vel=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)) -> Feedback:
    q = tuple(euler_to_quat(*rpy).tolist())
    return Feedback(0.0, tuple(pos), tuple(vel), q, tuple(rates))


def _at_rest(sp: Setpoint, fb: Feedback) -> ControllerState:
    """Reference sitting on the setpoint (so it does not move), integrators empty."""
    return ControllerState(tuple(sp.as_dof().tolist()), (0.0,) * 6, (0.0,) * 6)


def _step(params, sp, fb, state=None, freeze=None):
    return controller_step(state or _at_rest(sp, fb), sp, fb, DT, params, freeze)


# ------------------------------------------------------------------------------ hover wrench


def test_level_hover_wrench_is_weight_along_body_up(params) -> None:
    assert params.mass_kg == 2.0, "the hand numbers below are for the 2 kg patent airframe"
    sp = Setpoint((0.0, 0.0, -2.0))
    _, out = _step(params, sp, _fb())
    # level: body z = NED z, so U = (0, 0, −m g, 0, 0, 0) with m g = 19.6133 N
    np.testing.assert_allclose(out.u, [0, 0, -19.6133, 0, 0, 0], atol=1e-9, err_msg="level hover wrench")
    np.testing.assert_allclose(
        hover_controls_at_attitude(2.0, np.array([1.0, 0, 0, 0])),
        [0, 0, -19.6133, 0, 0, 0],
        atol=1e-12,
        err_msg="hover_controls_at_attitude at level",
    )


def test_hover_wrench_at_10deg_pitch_is_weight_rotated_into_body(params) -> None:
    # Rᵀ (0, 0, −m g) for pitch θ = 10°: (m g sin θ, 0, −m g cos θ); by hand,
    # 19.6133 · 0.173648 = 3.40581 N forward, 19.6133 · 0.984808 = 19.31533 N up.
    th = math.radians(10.0)
    sp = Setpoint((0.0, 0.0, -2.0), pitch_rad=th)
    _, out = _step(params, sp, _fb(rpy=(0.0, th, 0.0)))
    np.testing.assert_allclose(
        out.u,
        [3.405814, 0, -19.315330, 0, 0, 0],
        atol=1e-5,
        err_msg="tilted hover: body force = Rᵀ(0, 0, −mg), no moment",
    )
    np.testing.assert_allclose(
        hover_controls_at_attitude(2.0, euler_to_quat(0.0, th, 0.0)),
        out.u,
        atol=1e-9,
        err_msg="hover_controls_at_attitude agrees with the controller at rest",
    )


# ------------------------------------------------------------------------------ signs


@pytest.mark.parametrize("dof, name, index", [(3, "pitch", 3), (4, "roll", 4), (5, "yaw", 5)])
def test_positive_attitude_error_gives_positive_moment(params, dof, name, index) -> None:
    sp_dof = [0.0, 0.0, -2.0, 0.0, 0.0, 0.0]
    sp_dof[dof] = math.radians(5.0)
    sp = Setpoint(tuple(sp_dof[:3]), roll_rad=sp_dof[4], pitch_rad=sp_dof[3], yaw_rad=sp_dof[5])
    _, out = _step(params, sp, _fb())
    assert out.u[index] > 0, f"+5° {name} error must give U[{index}] > 0, got {out.u}"
    others = [abs(out.u[k]) for k in (3, 4, 5) if k != index]
    assert max(others) < 1e-3 * out.u[index], f"a pure {name} error moves only its own moment: {out.u}"
    assert out.error[dof] == pytest.approx(math.radians(5.0), rel=1e-9), "error is reference − measured"


def test_north_error_is_a_north_force_rotated_into_the_body(params) -> None:
    sp = Setpoint((1.0, 0.0, -2.0))
    _, out = _step(params, sp, _fb(pos=(0.0, 0.0, -2.0)))
    assert out.u[0] > 0 and abs(out.u[1]) < 1e-9, f"level, nose north: north error → +body x force, got {out.u}"
    # nose east (yaw 90°): north is the body's left, i.e. −y in FRD
    sp = Setpoint((1.0, 0.0, -2.0), yaw_rad=math.pi / 2)
    _, out = _step(params, sp, _fb(rpy=(0.0, 0.0, math.pi / 2)))
    assert out.u[1] < 0 and abs(out.u[0]) < 1e-9, f"nose east: north error → −body y force, got {out.u}"
    assert out.u[2] == pytest.approx(-2.0 * G, rel=1e-9), "vertical force is still the weight"


# ------------------------------------------------------------------------------ reference


@pytest.mark.parametrize("dof, step", [(0, 1.0), (2, -1.0), (3, math.radians(10.0)), (5, math.radians(30.0))])
def test_reference_inside_the_controller_is_time_optimal(params, dof, step) -> None:
    """The PIDs see the jerk-limited reference: it enters the 2 % band within a tick or two of
    the analytic minimum time and never overshoots; its acceleration is the feed-forward."""
    base = [0.0, 0.0, -2.0, 0.0, 0.0, 0.0]
    tgt = list(base)
    tgt[dof] += step
    sp = Setpoint(tuple(tgt[:3]), roll_rad=tgt[4], pitch_rad=tgt[3], yaw_rad=tgt[5])
    fb = _fb()
    state = ControllerState(tuple(base), (0.0,) * 6, (0.0,) * 6)
    # a frozen feedback would make the hover estimator move the limits and the motor-lag fit
    # see motors that never answer
    p = replace(replace_hover(params, enabled=False), tau_memory_s=0.0)
    xs = []
    for _ in range(int(3.0 / DT)):
        state, out = controller_step(state, sp, fb, DT, p)
        xs.append(out.ref_pos[dof])
    xs = np.array(xs) - base[dof]
    assert np.max(xs * np.sign(step)) <= abs(step) * (1 + 1e-4), "no overshoot"
    band, _ = step_bound(step, params.limits[dof])
    t_band = (int(np.argmax(np.abs(xs - step) <= 0.02 * abs(step))) + 1) * DT
    assert t_band == pytest.approx(band, abs=3 * DT), f"band at {t_band:.3f} s, bound {band:.3f} s"


def test_tilt_targets_are_clamped_per_direction(params) -> None:
    nose_up, nose_down, _right, left = params.tilt_limits_rad
    assert nose_down < nose_up, "patent-hex holds more nose up than down"
    sp = Setpoint((0.0, 0.0, -2.0), roll_rad=-0.5, pitch_rad=-0.5)
    state = initial_state(_fb())
    for _ in range(int(2.0 / DT)):
        state, out = controller_step(state, sp, _fb(), DT, params)
    assert out.ref_pos[3] == pytest.approx(-nose_down, abs=1e-12), "pitch reference stops at the nose-down limit"
    assert out.ref_pos[4] == pytest.approx(-left, abs=1e-12), "roll reference stops at the roll-left limit"


def test_hover_scale_multiplies_the_force_and_is_reported(params) -> None:
    sp = Setpoint((0.0, 0.0, -2.0))
    fb = _fb()
    st = _at_rest(sp, fb)
    st = ControllerState(st.ref_pos, st.ref_vel, st.integral, hover=hover_estimator.initial(0.0, 0.0, 1.25))
    p = replace_hover(params, enabled=False)
    _, out = controller_step(st, sp, fb, DT, p)
    assert out.hover_thrust_scale == 1.25
    np.testing.assert_allclose(out.u, [0, 0, -1.25 * 19.6133, 0, 0, 0], atol=1e-9, err_msg="F = m s (a − g)")


def replace_hover(p: ControlParams, **changes) -> ControlParams:
    from dataclasses import replace

    return replace(p, hover=p.hover._replace(**changes))


def test_moving_reference_does_not_integrate(params) -> None:
    sp = Setpoint((1.0, 0.0, -2.0))
    st, out = _step(
        params, sp, _fb(), state=ControllerState((0.0, 0.0, -2.0, 0, 0, 0), (0.5,) + (0.0,) * 5, (0.0,) * 6)
    )
    assert out.ref_vel[0] != 0.0 and st.integral[0] == 0.0, "the x integrator waits for the reference to rest"


# ------------------------------------------------------------------------------ anti-windup


def test_integrator_integrates_error_when_free(params) -> None:
    sp = Setpoint((0.1, 0.0, -2.0))
    st, _out = _step(params, sp, _fb(pos=(0.0, 0.0, -2.0)))
    ki = params.gains[0].ki
    assert ki > 0, "the patent airframe's x axis has an integrator"
    assert st.integral[0] == pytest.approx(0.1 * DT, rel=1e-12), "∫e dt grows by e·dt"


@pytest.mark.parametrize("frozen", [0, 1, 2])
def test_any_translation_freeze_stops_all_three_translation_integrators(params, frozen) -> None:
    sp = Setpoint((0.1, 0.1, -1.9))
    freeze = [False] * 6
    freeze[frozen] = True
    st, _ = _step(params, sp, _fb(), freeze=np.array(freeze))
    assert st.integral[:3] == (0.0, 0.0, 0.0), f"freeze[{frozen}]: x, y, z integrators must hold, got {st.integral}"


@pytest.mark.parametrize("dof", [3, 4, 5])
def test_rotation_freeze_stops_only_its_own_integrator(params, dof) -> None:
    sp = Setpoint((0.0, 0.0, -2.0), roll_rad=0.02, pitch_rad=0.02, yaw_rad=0.02)
    freeze = np.zeros(6, dtype=bool)
    freeze[dof] = True
    st, _ = _step(params, sp, _fb(), freeze=freeze)
    for j in (3, 4, 5):
        if j == dof:
            assert st.integral[j] == 0.0, f"frozen integrator {j} must hold"
        elif params.gains[j].ki > 0:
            assert st.integral[j] != 0.0, f"integrator {j} is not frozen and must integrate"


def test_saturated_output_does_not_wind_up_but_may_unwind(params) -> None:
    g = params.gains[0]
    sp = Setpoint((100.0, 0.0, -2.0))  # far beyond output_limit / kp
    st, out = _step(params, sp, _fb(), state=ControllerState((100.0, 0.0, -2.0, 0, 0, 0), (0.0,) * 6, (0.0,) * 6))
    assert out.accel_cmd[0] == pytest.approx(g.output_limit), "output clamped at output_limit"
    assert st.integral[0] == 0.0, "saturated in the error's direction: no integration"
    # saturated high by a full integrator while the error is negative: integrating unwinds it
    full = g.integral_limit / g.ki
    state = ControllerState((-0.05, 0.0, -2.0, 0, 0, 0), (0.0,) * 6, (full, 0.0, 0.0, 0, 0, 0))
    # only the integral term, above the output limit: out = ki·∫e = integral_limit > output_limit
    p = params.with_gain(0, kp=0.0, kd=0.0, output_limit=0.5 * g.integral_limit)
    st, _ = controller_step(state, Setpoint((-0.05, 0.0, -2.0)), _fb(pos=(0.0, 0.0, -2.0)), DT, p)
    assert st.integral[0] == pytest.approx(full - 0.05 * DT, rel=1e-12), "negative error unwinds the integral"


def test_integral_is_bounded(params) -> None:
    g = params.gains[0]
    bound = g.integral_limit / g.ki
    state = ControllerState((0.1, 0.0, -2.0, 0, 0, 0), (0.0,) * 6, (bound, 0.0, 0.0, 0, 0, 0))
    p = params.with_gain(0, kp=0.0, kd=0.0)
    st, _ = controller_step(state, Setpoint((0.1, 0.0, -2.0)), _fb(), DT, p)
    assert st.integral[0] == pytest.approx(bound, rel=1e-12), "|∫e| ≤ integral_limit / ki"


def test_live_gain_change_reaches_the_hot_path(params) -> None:
    sp = Setpoint((0.1, 0.0, -2.0))
    _, a = _step(params, sp, _fb())
    _, b = _step(params.with_gain(0, kp=2 * params.gains[0].kp), sp, _fb())
    kp = params.gains[0].kp
    assert b.accel_cmd[0] - a.accel_cmd[0] == pytest.approx(kp * 0.1, rel=1e-9), "with_gain changes kp used per tick"


def test_initial_state_starts_at_the_pose_at_rest() -> None:
    fb = _fb(pos=(1.0, 2.0, -3.0), rpy=(0.1, 0.2, 0.3))
    st = initial_state(fb)
    np.testing.assert_allclose(
        st.ref_pos, [1, 2, -3, 0.2, 0.1, 0.3], atol=1e-12, err_msg="DOF order x y z pitch roll yaw"
    )
    assert tuple(st.ref_vel) == (0.0,) * 6 and tuple(st.integral) == (0.0,) * 6


# ------------------------------------------------------------------------------ equivalence
# A straightforward numpy version of the same law (the first implementation, before the hot
# path was written out on floats). The daemon's controller must agree with it to 1e-12.


def _rotmat(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _euler_rates_to_body(roll, pitch, r):
    sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
    return np.array([r[0] - r[2] * sp, r[1] * cr + r[2] * sr * cp, -r[1] * sr + r[2] * cr * cp])


def _pid_ref(g: Gains, e, de, integral, ff, dt, freeze):
    out = ff + g.kp * e + g.ki * integral + g.kd * de
    sat = (out > g.output_limit and e > 0) or (out < -g.output_limit and e < 0)
    if not (freeze or sat) and g.ki > 0:
        b = g.integral_limit / g.ki
        integral = float(np.clip(integral + e * dt, -b, b))
    out = ff + g.kp * e + g.ki * integral + g.kd * de
    return float(np.clip(out, -g.output_limit, g.output_limit)), integral


def reference_controller(state, sp: Setpoint, fb: Feedback, dt, p: ControlParams, freeze):
    rp, rv, ra = np.array(state.ref_pos, float), np.array(state.ref_vel, float), np.array(state.ref_acc, float)
    target = sp.as_dof()
    up, down, right, left = p.tilt_limits_rad
    target[3] = np.clip(target[3], -down, up)
    target[4] = np.clip(target[4], -left, right)
    s0 = state.hover.scale
    obs = state.observer
    lead, jerk_k = p.lead_s, 1.0
    if obs.tau_s is not None:  # the fitted motor time constant replaces the configured one
        lead = obs.tau_s if p.lead_s else 0.0
        jerk_k = min(1.0, TAU_JERK_TOLERANCE * p.dob_motor_time_constant_s / obs.tau_s)
    pos, vel, acc, jerk = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    for j in range(6):  # the reference itself is tested in tests/test_reference.py
        lim = p.limits[j]
        lim = AxisLimits(
            lim.accel_pos / (s0 if j < 3 else 1.0),
            lim.accel_neg / (s0 if j < 3 else 1.0),
            lim.jerk * jerk_k / (s0 if j < 3 else 1.0),
            lim.velocity,
        )
        pos[j], vel[j], acc[j], jerk[j] = reference_step(rp[j], rv[j], ra[j], target[j], dt, lim, j == 5)
    ff = acc + lead * jerk
    q = np.array(fb.q)
    integral = np.array(state.integral, float)
    accel, error = np.zeros(6), np.zeros(6)
    ft = bool(freeze[0] or freeze[1] or freeze[2])
    for j in range(3):
        e = pos[j] - fb.position_ned_m[j]
        accel[j], integral[j] = _pid_ref(
            p.gains[j], e, vel[j] - fb.velocity_ned_m_s[j], integral[j], ff[j], dt, ft or vel[j] != 0.0
        )
        error[j] = e
    hover = state.hover
    if p.hover.enabled:
        hover = hover_estimator.step(
            hover, accel[2], fb.position_ned_m[2], fb.velocity_ned_m_s[2], dt, p.hover, pos[2], bool(np.any(freeze))
        )
        ds = hover.scale - s0
        g = p.gains[2]
        if ds and g.ki > 0:
            shifted = integral[2] + G * ds / (hover.scale * g.ki)
            if integral[2] != 0.0:  # toward 0, never past it
                integral[2] = float(np.clip(shifted, min(integral[2], 0.0), max(integral[2], 0.0)))
    s = hover.scale
    f = _rotmat(q).T @ (p.mass_kg * s * (accel[:3] - np.array([0.0, 0.0, G])))
    rates = np.array(fb.rates_frd_rad_s)
    f = f - lead * np.cross(rates, f)
    q_err = _qmul(q * np.array([1, -1, -1, -1]), euler_to_quat(pos[4], pos[3], pos[5]))
    e_body = quat_to_rotvec(q_err)
    R_err = _rotmat(q_err)
    w_ref = R_err @ _euler_rates_to_body(pos[4], pos[3], [vel[4], vel[3], vel[5]])
    a_ref = R_err @ _euler_rates_to_body(pos[4], pos[3], [ff[4], ff[3], ff[5]])
    alpha = np.zeros(3)
    for j, ax in ((3, 1), (4, 0), (5, 2)):
        alpha[ax], integral[j] = _pid_ref(
            p.gains[j], e_body[ax], w_ref[ax] - rates[ax], integral[j], a_ref[ax], dt, bool(freeze[j]) or vel[j] != 0.0
        )
        error[j] = e_body[ax]
    if p.dob_time_constant_s > 0.0 and obs.rates is not None:
        # the observer, written from the continuous model: over the last tick the lag model
        # moved from l0 toward the held command u; its mean over the tick is what Δω/dt measures
        tau = obs.tau_s if obs.tau_s is not None else p.dob_motor_time_constant_s
        u, l0, d = np.array(obs.command), np.array(obs.lag), np.array(obs.estimate)
        mean = u + (l0 - u) * tau * -np.expm1(-dt / tau) / dt  # (1/dt)∫₀^dt u + (l0 − u)e^(−t/τ) dt
        innovation = (rates - np.array(obs.rates)) / dt - mean - d
        # on the ground (not yet airborne_height_m above the start) the observer holds
        on_ground = not (hover.airborne or fb.position_ned_m[2] < hover.z0_m - p.hover.airborne_height_m)
        hold = np.array([freeze[4], freeze[3], freeze[5]], bool) | on_ground
        d = np.where(
            hold,
            d,
            np.clip(d + innovation * dt / (p.dob_time_constant_s + dt), -p.dob_limit_rad_s2, p.dob_limit_rad_s2),
        )
        alpha = alpha - d
    accel[3], accel[4], accel[5] = alpha[1], alpha[0], alpha[2]
    J = np.array(p.inertia_kg_m2)
    m = J * alpha + np.cross(rates, J * rates)
    u = np.array([f[0], f[1], f[2], m[1], m[0], m[2]])
    return (pos, vel, acc, integral, s), (u, accel, error, pos, acc)


def test_float_hot_path_matches_numpy_reference(params) -> None:
    rng = np.random.default_rng(20240613)
    # a softer output limit on some axes so saturation branches are exercised too
    p = params.with_gain(0, kp=30.0).with_gain(3, kp=400.0)
    for i in range(500):
        rpy = rng.uniform(-0.6, 0.6, 3) * (1, 1, 5)
        q = euler_to_quat(*rpy)
        fb = Feedback(
            float(i) * DT,
            tuple(rng.normal(0, 1, 3).tolist()),
            tuple(rng.normal(0, 1, 3).tolist()),
            tuple(q.tolist()),
            tuple(rng.normal(0, 1, 3).tolist()),
        )
        sp = Setpoint(
            tuple(rng.normal(0, 2, 3).tolist()),
            *rng.uniform(-0.3, 0.3, 2).tolist(),
            float(rng.uniform(-math.pi, math.pi)),
        )
        moving = rng.random() < 0.7
        hov = hover_estimator.initial(float(rng.normal(0, 1)), float(rng.normal(0, 1)), float(rng.uniform(0.8, 1.4)))
        hov = hov._replace(airborne=bool(rng.random() < 0.8), asked_lag=float(rng.normal(-G, 2)))
        obs = RotationObserver(
            tuple(rng.normal(0, 1, 3).tolist()),
            tuple(rng.normal(0, 5, 3).tolist()),
            tuple(rng.normal(0, 5, 3).tolist()),
            tuple(rng.normal(0, 2, 3).tolist()),
            tau_s=None if rng.random() < 0.3 else float(rng.uniform(0.015, 0.12)),
        )
        state = ControllerState(
            tuple(rng.normal(0, 1, 6).tolist()),
            tuple((rng.normal(0, 1, 6) * moving).tolist()),
            tuple(rng.normal(0, 0.3, 6).tolist()),
            tuple((rng.normal(0, 1, 6) * moving).tolist()),
            hov,
            obs,
        )
        freeze = rng.random(6) < 0.2
        new_state, out = controller_step(state, sp, fb, DT, p, freeze)
        (pos, vel, acc, integral, scale), (u, accel, error, ref_pos, ref_acc) = reference_controller(
            state, sp, fb, DT, p, freeze
        )
        for name, got, want in (
            ("u", out.u, u),
            ("accel_cmd", out.accel_cmd, accel),
            ("error", out.error, error),
            ("ref_pos", out.ref_pos, ref_pos),
            ("ref_acc", out.ref_acc, ref_acc),
            ("state.ref_pos", new_state.ref_pos, pos),
            ("state.ref_vel", new_state.ref_vel, vel),
            ("state.integral", new_state.integral, integral),
            ("state.ref_acc", new_state.ref_acc, acc),
            ("hover_thrust_scale", [out.hover_thrust_scale], [scale]),
        ):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=f"case {i}: {name}")


# ------------------------------------------------------------------------------ disturbance observer, motor lag


def _roll_flight(params: ControlParams, disturbance_rad_s2: float, tau_s: float = 0.03, t_end: float = 2.0):
    """Roll only, closed loop: the controller's roll command through a first-order motor lag
    (τ) into a rigid body, plus a step of angular acceleration at t = 0.5 s (a rotor that
    loses thrust). Returns (t, roll, d̂ about body x)."""
    sp = Setpoint((0.0, 0.0, -2.0))
    state = _at_rest(sp, _fb())
    roll = rate = delivered = 0.0
    rows = []
    n_sub = 8
    h = DT / n_sub
    for k in range(int(t_end / DT)):
        t = k * DT
        fb = Feedback(
            t, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), tuple(euler_to_quat(roll, 0.0, 0.0).tolist()), (rate, 0.0, 0.0)
        )
        state, out = controller_step(state, sp, fb, DT, params)
        rows.append((t, roll, out.disturbance_rad_s2[0]))
        cmd = out.accel_cmd[4]
        d = disturbance_rad_s2 if t >= 0.5 else 0.0
        for _ in range(n_sub):
            delivered += (cmd - delivered) * (1.0 - math.exp(-h / tau_s))
            rate += (delivered + d) * h
            roll += rate * h
    return np.array(rows)


def test_disturbance_observer_rejects_a_step_moment_in_tens_of_ms(params) -> None:
    # −8 rad/s² about roll ≈ rotor 1 of patent-hex at 70 % (0.3 × its hover thrust × its roll arm / Ixx)
    d = -8.0
    on = replace(params, tau_memory_s=0.0)
    off = replace(params, dob_time_constant_s=0.0, tau_memory_s=0.0)
    assert on.dob_time_constant_s > 0.0, "the observer is on by default"
    with_dob = _roll_flight(on, d, t_end=6.0)
    without = _roll_flight(off, d, t_end=6.0)
    peak_on, peak_off = (math.degrees(float(np.max(np.abs(r[:, 1])))) for r in (with_dob, without))
    # the PID alone: the error needed to push back is about d / kp, the integrator takes seconds
    assert peak_off > 0.5 * math.degrees(abs(d) / params.gains[4].kp), f"PID alone peaks at {peak_off:.2f}°"
    # the observer answers after its filter, the motor lag and a tick: ½·d·(T + τ + dt)² ≈ 0.6°,
    # about doubled by the body's own swing; the issue asks 2° for this fault
    assert peak_on < 2.0 and peak_on < peak_off / 3, f"with the observer {peak_on:.2f}° (without {peak_off:.2f}°)"
    assert with_dob[-1, 2] == pytest.approx(d, abs=0.05), f"estimate {with_dob[-1, 2]:.3f} rad/s², true {d}"
    late = with_dob[with_dob[:, 0] >= 1.0, 1]
    assert np.max(np.abs(late)) < math.radians(0.2), "within half a second it is back within 0.2°"
    assert abs(with_dob[-1, 1]) < math.radians(0.02), "and it settles (the integrator hands back what it took)"


def _fit(tau_true_s: float, noise_rad_s: float, excite: bool, gains=(0.8, 0.9), seconds: float = 12.0):
    """The motor-lag fit alone on six synthetic channels: commands held per tick, each through
    an exact first-order lag (τ_true) with a gain, integrated into a measured rate/velocity."""
    from hexlink.core.control import OBSERVER_AT_REST, _fit_motor_lag

    p = replace(control_params(load_config(ROOT / "config" / "patent-hex.toml")), tau_memory_s=60.0)
    tau0 = p.dob_motor_time_constant_s
    rng = np.random.default_rng(7)
    obs = OBSERVER_AT_REST
    g = np.array([gains[0]] * 3 + [gains[1]] * 3)
    lag = np.full(6, 2.0) * g
    u = np.full(6, 2.0)
    target = u.copy()
    obs = obs._replace(force_command=tuple(u[:3].tolist()), command=tuple(u[3:].tolist()))
    w = np.zeros(6)
    e = math.exp(-DT / tau_true_s)
    mean_w = tau_true_s / DT * (1.0 - e)
    for k in range(int(seconds / DT)):
        w = w + (g * u + (lag - g * u) * mean_w) * DT  # the interval mean, exactly, integrated
        lag = g * u + (lag - g * u) * e
        filters, sums, tau_s, usable = _fit_motor_lag(
            obs, tuple((w + rng.normal(0.0, noise_rad_s, 6)).tolist()), (True,) * 6, DT, p
        )
        obs = obs._replace(filters=filters, sums=sums, tau_s=tau_s, usable_s=usable)
        if excite and k % 100 == 0 and k * DT < 4.0:  # a step every 0.4 s for the first 4 s
            target = rng.normal(0.0, 5.0, 6)
        u = u + 0.2 * (target - u)  # smoothed, like a jerk-limited reference
        obs = obs._replace(force_command=tuple(u[:3].tolist()), command=tuple(u[3:].tolist()))
    return obs.tau_s, tau0


@pytest.mark.parametrize("tau_true_s", [0.03, 0.06, 0.09])
def test_motor_lag_fit_finds_the_time_constant(tau_true_s) -> None:
    tau, _ = _fit(tau_true_s, 0.0, True)
    assert tau == pytest.approx(tau_true_s, rel=0.08), f"τ̂ {tau:.4f} s, true {tau_true_s} s"
    noisy, _ = _fit(tau_true_s, 0.003, True)  # gyro-like noise, 0.003 rad/s per sample
    assert noisy == pytest.approx(tau_true_s, rel=0.15), f"with noise τ̂ {noisy:.4f} s, true {tau_true_s} s"


def test_motor_lag_fit_keeps_the_configured_value_without_excitation() -> None:
    tau, tau0 = _fit(0.09, 0.003, False)  # steady commands: nothing tells the lag, only noise
    assert tau == pytest.approx(tau0, rel=0.1), f"τ̂ {tau:.4f} s moved away from the configured {tau0} s"


@pytest.mark.parametrize("dt", [0.0, -0.004, float("nan")])
def test_no_time_passed_moves_nothing(params, dt) -> None:
    """The same feedback sample twice (dt = 0), a clock that went back, or NaN: the references
    hold, the integrators, the hover estimate and the observer keep their values, and the
    output is finite (it was a ZeroDivisionError in the hover estimator)."""
    sp = Setpoint((1.0, 0.0, -2.0), roll_rad=0.1)
    moving = ControllerState(
        (0.2, 0.0, -2.0, 0.0, 0.02, 0.0),
        (0.5, 0.0, 0.0, 0.0, 0.3, 0.0),
        (0.01, -0.02, 0.03, 0.001, -0.002, 0.0),
        (1.0, 0.0, 0.0, 0.0, 2.0, 0.0),
        hover_estimator.initial(0.0, 0.0, 1.1)._replace(airborne=True),
    )
    fb = _fb(pos=(0.19, 0.0, -2.0), vel=(0.4, 0.0, 0.0), rates=(0.2, 0.0, 0.0))
    state, _ = controller_step(moving, sp, fb, DT, params)  # one real tick: the observer has a sample
    again, out = controller_step(state, sp, fb, dt, params)
    assert all(math.isfinite(v) for v in out.u + out.accel_cmd), f"output {out.u}"
    assert again.ref_pos == state.ref_pos and again.ref_vel == state.ref_vel and again.ref_acc == state.ref_acc
    assert again.integral == state.integral, "nothing integrates"
    assert again.hover == state.hover, "the hover estimate does not move"
    assert again.observer.estimate == state.observer.estimate and again.observer.sums == state.observer.sums
    est = hover_estimator.initial(-2.0, 0.0, 1.2)._replace(airborne=True)
    assert hover_estimator.step(est, -1.0, -2.0, 0.5, dt, params.hover, -2.0) == est
    assert reference_step(0.1, 0.2, 0.3, 1.0, dt, params.limits[0]) == (0.1, 0.2, 0.3, 0.0)


def test_disturbance_observer_holds_on_the_ground(params) -> None:
    """Before the vehicle has left the ground the ground holds its attitude whatever is asked:
    the observer must not learn that as a disturbance (it would cancel the controller and
    let go at lift-off)."""
    on = replace(params, tau_memory_s=0.0)
    sp = Setpoint((0.0, 0.0, -2.0))
    state = initial_state(_fb(pos=(0.0, 0.0, 0.0)))  # flight starts on the ground at z = 0
    tilted = _fb(pos=(0.0, 0.0, 0.0), rpy=(math.radians(3.0), 0.0, 0.0))  # resting on a slope
    for _ in range(200):
        state, out = controller_step(state, sp, tilted, DT, on)
    assert out.disturbance_rad_s2 == (0.0, 0.0, 0.0), f"learned {out.disturbance_rad_s2} on the ground"
    airborne = _fb(pos=(0.0, 0.0, -1.0), rpy=(math.radians(3.0), 0.0, 0.0))
    for _ in range(50):
        state, out = controller_step(state, sp, airborne, DT, on)
    assert abs(out.disturbance_rad_s2[0]) > 1.0, "in the air a body that does not answer is a disturbance"
