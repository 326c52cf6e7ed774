"""Issue 18 §1, never fly away: the reference governor, the saturation order, the take-off.

In-process flights (sitl.inprocess, deterministic, ~30× real time) and the pure governor.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import config_from_dict
from hexlink.config.build import control_params
from hexlink.core.control import Feedback, Setpoint, controller_step, governor_scale, initial_state
from sitl.campaign.flight import fly
from sitl.campaign.sampling import make_run
from sitl.campaign.spec import load_spec
from sitl.inprocess import from_file

ROOT = Path(__file__).resolve().parents[1]
PATENT = ROOT / "config" / "patent-hex.toml"
TILTED = ROOT / "config" / "tilted-hex.toml"

#: Run 3 of examples/campaign-patent-hex.toml (seed 3401383424): gyro noise 1.9°/s rms, 20 ms
#: feedback delay, no motor fault, start yawed 10°. Before the governor and the x/y/yaw group it
#: flew away at t = 17.3 s (20 m geofence): the decoupler was saturated on 3,500 of 3,683 ticks
#: and `prioritized` scaled x/y to 0 on most of them (yaw, above them, took the room).
FLY_AWAY_RUN = 3
FLY_AWAY_SEED = 3401383424


def _cfg(path: Path, **control):
    import tomllib

    raw = tomllib.loads(path.read_text("utf-8"))
    raw.setdefault("control", {}).update(control)
    return config_from_dict(raw, str(path))


def test_campaign_fly_away_now_holds_position():
    loaded = load_spec(ROOT / "examples" / "campaign-patent-hex.toml")
    run = make_run(loaded, FLY_AWAY_RUN)
    assert run.seed == FLY_AWAY_SEED, "the fixture is the run the campaign table names"
    assert run.params["rate_noise_deg_s"] > 1.8 and run.params["fault_rotor"] == 0
    res = fly(run)
    assert not res.error, res.error
    m = res.metrics
    assert m["crash"] == "", f"crash/fly-away: {m['crash']} at {m['crash_t_s']} s"
    # the noise keeps the decoupler saturated; the position error stays bounded (it was 25 m
    # and growing) and every position step returns to its target
    assert m["max_hold_error_m"] < 1.5, m["max_hold_error_m"]
    assert m["max_final_position_error_m"] < 0.3, m["max_final_position_error_m"]
    # the fixture still saturates (else it tests nothing): 95 % of the ticks before, 43 % with the
    # noise filters of issue 18 §2 on main
    assert m["saturated_ticks"] > 0.3 * m["ticks"], m["saturated_ticks"]


def _fb(t: float) -> Feedback:
    return Feedback(t, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_governor_backs_off_while_saturating_and_recovers():
    params = control_params(_cfg(PATENT))
    assert params.governor_time_s > 0.0, "on by default"
    assert governor_scale(params.governor_threshold, params) == 1.0
    assert governor_scale(1.0, params) == pytest.approx(params.governor_floor)
    h = 0.5 * (1.0 + params.governor_threshold)
    assert governor_scale(h, params) == pytest.approx(1.0 - 0.5 * (1.0 - params.governor_floor))
    dt = 0.004
    sp = Setpoint((0.0, 0.0, -2.0), 0.0, math.radians(15.0), 0.0)  # tilted hover, nose up 15°
    nose_up = params.tilt_limits_rad[0]
    assert math.radians(15.0) < nose_up and params.governor_tilt_floor * nose_up < math.radians(15.0)
    st = initial_state(_fb(0.0))
    sat = (True,) * 6
    for k in range(1, int(3.0 / dt)):  # 3 s saturated: h → 1 − e⁻³
        st, out = controller_step(st, sp, _fb(k * dt), dt, params, sat)
    g_low = out.reference_scale
    assert g_low < 0.5, g_low
    assert st.saturation_history > 0.9
    # the accelerations and jerks back off by g; the tilt limit only down to its own floor
    # (17° nose up on patent-hex × 0.7 = 11.9°), and the pitch reference follows it there
    assert st.ref_pos[3] == pytest.approx(params.governor_tilt_floor * nose_up, abs=math.radians(0.2))
    x_free = controller_step(initial_state(_fb(0.0)), Setpoint((1.0, 0.0, -2.0)), _fb(0.0), dt, params)[1]
    held = st._replace(ref_pos=(0.0, *st.ref_pos[1:]))
    x_held = controller_step(held, Setpoint((1.0, 0.0, -2.0)), _fb(3.0), dt, params, sat)[1]
    assert 0.0 < x_held.ref_acc[0] < 0.5 * x_free.ref_acc[0], "an x step starts with a lower jerk"
    free = (False,) * 6
    for k in range(int(3.0 / dt), int(8.0 / dt)):  # 5 s unsaturated: back to 1
        st, out = controller_step(st, sp, _fb(k * dt), dt, params, free)
    assert out.reference_scale == 1.0
    assert st.ref_pos[3] == pytest.approx(math.radians(15.0), abs=1e-6), "the tilt asked comes back"


def test_governor_off_keeps_the_limits():
    params = control_params(_cfg(PATENT, reference_governor_s=0.0))
    sp = Setpoint((0.0, 0.0, -2.0), 0.0, math.radians(10.0), 0.0)
    st = initial_state(_fb(0.0))
    for k in range(1, 500):
        st, out = controller_step(st, sp, _fb(k * 0.004), 0.004, params, (True,) * 6)
    assert out.reference_scale == 1.0 and st.saturation_history == 0.0


@pytest.mark.parametrize("path", [PATENT, TILTED], ids=["patent-hex", "tilted-hex"])
def test_nominal_take_off_keeps_every_rotor_above_omega_min(path):
    f = from_file(path)
    low = math.inf
    with f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -2.0)
        t = 1.0
        while t < 5.0:
            t += 0.004
            f.run_until(t)
            r = f.session.last_result
            if r is not None and f.session.mode.name == "FLYING":
                low = min(low, float(np.min(r.omega_rad_s)))
        assert f.plant.state[2] == pytest.approx(-2.0, abs=0.05), "it did take off"
    omega_min = f.session.omega_min
    # the derived deceleration at the full margin came within 17 rad/s of Ω_min (167 vs 150);
    # a quarter of the hover speed above it is room the feedback keeps
    assert low > omega_min + 100.0, f"lowest rotor {low:.0f} rad/s, Ω_min {omega_min:.0f}"


def _lose_a_rotor(action: str):
    from hexlink.config import ScenarioConfig
    from hexlink.config.models import RotorFault
    from sitl.inprocess import InProcessFlight

    cfg = _cfg(PATENT)
    cfg = cfg.model_copy(update={"failsafe": cfg.failsafe.model_copy(update={"envelope_action": action})})
    # rotor 1 lost in a hover: patent-hex cannot hold that (it has no spare yaw)
    scenario = ScenarioConfig(faults=(RotorFault(time_s=6.0, rotor=1, efficiency=0.0),))
    f = InProcessFlight(cfg, scenario=scenario)
    with f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -3.0)
        f.run_until(5.9)
        assert not [t for t in f.statustexts() if "losing control" in t], "nothing said before the fault"
        f.run_until(9.0)
        texts = [t for t in f.statustexts() if "losing control" in t]
        return f, texts


@pytest.mark.parametrize("action", ["hold", "land"])
def test_losing_control_in_flight_says_so_and_takes_the_action(action):
    f, texts = _lose_a_rotor(action)
    assert len(texts) == 1, f"said once per excursion: {texts}"
    assert texts[0].endswith(f"action: {action}")
    sp = f.session.setpoint
    assert sp.roll_rad == 0.0 and sp.pitch_rad == 0.0, "the setpoint levels"
    if action == "land":
        assert sp.position_ned_m[2] == pytest.approx(f.session.ground_z), "the setpoint is on the ground"
    else:
        assert sp.position_ned_m[2] < f.session.ground_z - 0.5, "held in the air, where it was"
    assert f.session.mode.armed, "never a disarm (a vehicle that came down lands: armed idle)"


# --- the tilt yields to the position (hexlink.core.control.tilt_yield_step) ---


def _yield_params(**kw):
    import dataclasses

    return dataclasses.replace(control_params(_cfg(PATENT)), **kw)


def test_tilt_yield_falls_only_while_the_position_is_being_lost():
    from hexlink.core.control import TILT_RECOVER_S, TILT_YIELD_SPEED_M_S, tilt_yield_step

    p = _yield_params(tilt_yield_m=0.1, tilt_yield_s=0.5)
    dt = 0.004
    fast = TILT_YIELD_SPEED_M_S + 0.01
    # scaled, 0.2 m off and moving away: falls by dt / 0.5 s = 0.008 per tick
    assert tilt_yield_step(1.0, 0.2, fast, True, dt, p) == pytest.approx(1.0 - 0.008)
    # 125 such ticks (0.5 s) reach level, and it stops there
    y = 1.0
    for _ in range(130):
        y = tilt_yield_step(y, 0.2, fast, True, dt, p)
    assert y == 0.0
    # not scaled, or within the bound, or held off but not moving away: it does not fall
    assert tilt_yield_step(1.0, 0.2, fast, False, dt, p) == 1.0
    assert tilt_yield_step(1.0, 0.09, fast, True, dt, p) == 1.0
    assert tilt_yield_step(0.5, 0.2, TILT_YIELD_SPEED_M_S - 0.01, True, dt, p) == 0.5
    # it comes back at dt / TILT_RECOVER_S once the error is within half the bound, or within
    # the bound and shrinking, saturated or not
    assert tilt_yield_step(0.5, 0.04, 0.0, True, dt, p) == pytest.approx(0.5 + dt / TILT_RECOVER_S)
    assert tilt_yield_step(0.5, 0.08, -0.1, True, dt, p) == pytest.approx(0.5 + dt / TILT_RECOVER_S)
    assert tilt_yield_step(0.5, 0.08, 0.01, True, dt, p) == 0.5  # within, growing: held
    assert tilt_yield_step(1.0 - 1e-6, 0.0, 0.0, False, dt, p) == 1.0
    # off (0 m), and no time passed: unchanged
    assert tilt_yield_step(1.0, 5.0, 1.0, True, dt, _yield_params(tilt_yield_m=0.0)) == 1.0
    assert tilt_yield_step(0.5, 5.0, 1.0, True, 0.0, p) == 0.5


def test_the_tilt_yield_cuts_the_tilt_target_and_reports_it():
    """A controller tick with the yield at 0.5: the reference's pitch target is half the asked."""
    from hexlink.core.control import ControllerState

    cfg = _cfg(PATENT)
    params = control_params(cfg)
    fb = _fb(0.0)
    st = initial_state(fb)._replace(tilt_yield=0.5)
    sp = Setpoint((0.0, 0.0, -2.0), pitch_rad=math.radians(10.0))
    # steady: not scaled and on the reference, so the yield comes back by one tick's worth
    st2, out = controller_step(st, sp, fb, 0.004, params, (False,) * 6)
    assert isinstance(st2, ControllerState)
    assert st2.tilt_yield == pytest.approx(0.5 + 0.004 / 4.0)
    assert out.tilt_scale == pytest.approx(st2.tilt_yield)
    # run the pitch reference to rest: it settles on half the asked 10°
    params_off = control_params(_cfg(PATENT, tilt_yield_m=0.0))
    st = initial_state(fb)._replace(tilt_yield=0.5)
    for _ in range(1000):
        st, out = controller_step(st, sp, fb, 0.004, params_off, (False,) * 6)
    assert out.tilt_scale == 0.5
    assert st.ref_pos[3] == pytest.approx(math.radians(5.0), abs=1e-6)


def test_a_yielded_tilt_gives_way_to_the_lean_that_pushes_where_the_translation_asks():
    """Yielded fully (y = 0), the attitude target is the lean that makes the collective give the
    horizontal acceleration the translation asked last tick, as a multirotor flies."""
    params = control_params(_cfg(PATENT))
    g = 9.80665
    # yaw 90° (nose east): 1 m/s² north is to the left of the nose, 2 m/s² east straight ahead
    fb = Feedback(
        0.0,
        (0.0, 0.0, -2.0),
        (0.0, 0.0, 0.0),
        (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)),
        (0.0, 0.0, 0.0),
    )
    st = initial_state(fb)
    sp = Setpoint((0.0, 0.0, -2.0), roll_rad=math.radians(8.0), yaw_rad=math.pi / 2)
    # the lean a tick computes: from its own NED acceleration command, here toward the reference
    st = st._replace(ref_pos=(1.0, 2.0, -2.0, 0.0, 0.0, math.pi / 2))
    st1, out = controller_step(st, sp, fb, 0.004, params, (False,) * 6)
    a_n, a_e = out.accel_cmd[0], out.accel_cmd[1]
    assert a_n > 0.0 and a_e > 0.0
    # nose east: forward = east, right = south; nose down (pitch < 0) accelerates forward
    assert st1.lean_rad[0] == pytest.approx(-math.atan2(a_e, g), rel=1e-9)
    assert st1.lean_rad[1] == pytest.approx(math.atan2(-a_n, g), rel=1e-9)
    # y = 0 and that lean held: the references run to it, not to the asked 8° of roll
    params_off = control_params(_cfg(PATENT, tilt_yield_m=0.0))  # y stays where it is put
    lean = (math.radians(-4.0), math.radians(3.0))
    st = initial_state(fb)._replace(tilt_yield=0.0, lean_rad=lean)
    for _ in range(1000):
        st, out = controller_step(st, sp, fb, 0.004, params_off, (False,) * 6)
        st = st._replace(lean_rad=lean)
    assert st.ref_pos[3] == pytest.approx(lean[0], abs=1e-6)
    assert st.ref_pos[4] == pytest.approx(lean[1], abs=1e-6)


@pytest.mark.parametrize("path", [PATENT, TILTED], ids=["patent-hex", "tilted-hex"])
def test_tum_rotor_force_coefficient_minus_50_does_not_fly_away(path):
    """TUM's k1 −50 % (arXiv 2605.12071) on the standard mission, up to the roll hover: the
    rotors cannot hold 10° of roll and the position, so the roll yields (to a multirotor's lean)
    and the vehicle stays.
    Without the yield it flew 20+ m away (the second flight shows this test would catch it)."""
    from hexlink.config import ScenarioConfig
    from sitl.demo import script

    def fly(**control):
        ov = {"failsafe": {"feedback_timeout_s": 2.0}, "control": control}
        with from_file(path, overrides=ov, scenario=ScenarioConfig(mismatch={"thrust_coeff_scale": 0.5})) as f:
            script(f)
            f.run_until(33.0)  # the roll hover is 25–29 s; 4 s more to come back
        t, pose, sp, _ = f.trace.arrays()
        err = np.linalg.norm(pose[:, :3] - sp[:, :3], axis=1)
        return t, err, f.gcs_messages

    t, err, gcs = fly()
    roll_hover = (t >= 25.0) & (t < 33.0)
    assert err[roll_hover].max() < 1.0, err[roll_hover].max()
    assert err[t >= 32.0].max() < 0.1, err[t >= 32.0].max()  # back on its position
    # the ground station is told: a warning when the tilt starts to yield, and TILT_SCALE < 1
    texts = [m.text for m in gcs if m.get_type() == "STATUSTEXT"]
    assert "tilt yields: the rotors cannot hold it here" in texts, texts
    scales = [m.value for m in gcs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "TILT_SCALE"]
    assert scales and min(scales) < 0.5 and max(scales) == 1.0, scales
    t, err, _ = fly(tilt_yield_m=0.0)
    assert err[(t >= 25.0)].max() > 3.0, "without the yield the vehicle should be lost here"
