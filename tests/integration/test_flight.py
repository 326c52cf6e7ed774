"""Integration: the daemon flies both airframes on the simulator, decoupled (issue 4); with a
heavier, weaker, slower plant than its config it still meets the same thresholds (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexlink.core.frames import DOF_INDEX, euler_to_quat, quat_to_rotmat
from hexlink.core.metrics import step_metrics
from sitl import demo

pytestmark = pytest.mark.integration

#: The issue's limits: settling (2 % band) per DOF.
SETTLE_LIMIT_S = {"x": 4.0, "y": 4.0, "z": 4.0, "pitch": 1.5, "roll": 1.5, "yaw": 2.5}
COUPLING_M, COUPLING_RAD = 0.02, math.radians(0.5)


def test_take_off_to_two_metres(flight):
    m = flight.metrics["take-off"]
    assert m.overshoot < 0.10, f"{flight.name}: take-off overshoot {m.overshoot:.1%}"
    assert m.settling_s <= 4.0, f"{flight.name}: take-off settled in {m.settling_s:.2f} s"
    assert abs(m.final_error) < 0.02, f"{flight.name}: take-off ends {m.final_error:+.3f} m off"


@pytest.mark.parametrize("step", [s.name for s in demo.STEPS[1:]])
def test_step_is_fast_and_decoupled(flight, step):
    m = flight.metrics[step]
    assert m.overshoot < 0.10, f"{flight.name} {step}: overshoot {m.overshoot:.1%}"
    assert m.settling_s <= SETTLE_LIMIT_S[m.dof], f"{flight.name} {step}: settled in {m.settling_s:.2f} s"
    for other, dev in m.coupling.items():
        limit = COUPLING_M if other in ("x", "y", "z") else COUPLING_RAD
        assert dev <= limit, f"{flight.name} {step}: {other} moved {dev:.4f} (limit {limit:.4f})"


def test_tilted_hover_holds_position(flight):
    err = demo.tilted_hover_position_error(flight.t, flight.pose)
    assert err < 0.05, f"{flight.name}: position error {100 * err:.2f} cm during tilted hover"
    # and the vehicle really was tilted: pitch ≈ 10° then roll ≈ 8° while holding position
    t = flight.t
    at = lambda ts: flight.pose[np.argmin(np.abs(t - ts))]
    assert abs(math.degrees(at(38.5)[DOF_INDEX["pitch"]]) - 10.0) < 0.2, "not at 10° pitch during tilted hover"
    assert abs(math.degrees(at(44.5)[DOF_INDEX["roll"]]) - 8.0) < 0.2, "not at 8° roll during tilted hover"


def _body_axes_at(flight, t_s):
    """Body x and y axes in NED from the simulator's true attitude at time t_s."""
    p = flight.pose[np.argmin(np.abs(flight.t - t_s))]
    R = quat_to_rotmat(euler_to_quat(p[DOF_INDEX["roll"]], p[DOF_INDEX["pitch"]], p[DOF_INDEX["yaw"]]))
    return R[:, 0], R[:, 1]


def test_positive_demands_move_the_vehicle_the_positive_way(flight):
    """Signs: +x north, +y east, −z up, +pitch nose up, +roll right side down, +yaw nose right."""
    at = lambda ts: flight.pose[np.argmin(np.abs(flight.t - ts))]
    assert at(12.5)[0] - at(6.9)[0] > 0.9, "+x setpoint did not move the vehicle north"
    assert at(18.5)[1] - at(12.9)[1] > 0.9, "+y setpoint did not move the vehicle east"
    assert at(24.5)[2] - at(18.9)[2] < -0.9, "−z setpoint did not move the vehicle up"
    nose, right = _body_axes_at(flight, 38.0)
    assert nose[2] < -0.15, f"+pitch: the nose should point up (body x down-component {nose[2]:.3f})"
    nose, right = _body_axes_at(flight, 28.0)
    assert right[2] > 0.15, f"+roll: the right side should go down (body y down-component {right[2]:.3f})"
    nose, right = _body_axes_at(flight, 55.0)
    assert nose[1] > 0.45, f"+yaw: the nose should turn right, toward east (body x east-component {nose[1]:.3f})"


def test_ground_station_stays_connected(flight):
    """The scripted ground station's 1 Hz HEARTBEAT keeps the daemon's GCS link alive."""
    log = (flight.workdir / "daemon.log").read_text()
    assert "ground station lost" not in log, "a 1 Hz GCS heartbeat must keep the link alive"


def test_lands_and_disarms(flight):
    assert flight.pose[-1][2] == pytest.approx(0.0, abs=1e-6), "vehicle should end resting on the ground"
    assert "FLYING->IDLE: landed" in flight.texts, flight.texts
    assert flight.texts[-1] == "IDLE->DISARMED: disarm command", flight.texts
    assert all(w == 0.0 for w in flight.omega_cmd[-1]), "disarmed: every motor command must be 0"


def test_actuator_output_status_reports_rotor_speeds(flight):
    status = [m for m in flight.messages if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    flying = [m for m in status if 10e6 < m.time_usec < 50e6]
    # ≥ 10 Hz of simulated time while flying
    assert len(flying) >= 40 * 10, f"only {len(flying)} ACTUATOR_OUTPUT_STATUS in 40 s of flight"
    assert all(m.active == 0b111111 for m in flying), "active bitmask must be 0b111111"
    lo, hi = flight.cfg.vehicle.omega_min_rad_s, flight.cfg.vehicle.omega_max_rad_s
    assert all(lo <= a <= hi for m in flying for a in m.actuator[:6]), "reported speeds outside [Ω_min, Ω_max]"


def test_model_mismatch_still_converges(mismatched_flight):
    f = mismatched_flight
    for seg in demo.STEPS:
        sel = (f.t >= seg.t_end - 1.0) & (f.t < seg.t_end)  # the last second of each segment
        err = np.abs(f.pose[sel] - f.sp[sel]).mean(axis=0)
        assert np.all(err[:3] < 0.02), f"{f.name} mismatch, {seg.name}: steady-state error {err[:3]} m"
        assert np.all(err[3:] < math.radians(0.5)), f"{f.name} mismatch, {seg.name}: {np.degrees(err[3:])} deg"
    err = demo.tilted_hover_position_error(f.t, f.pose)
    assert err < 0.05, f"{f.name} mismatch: tilted hover position error {100 * err:.2f} cm"


@pytest.fixture(scope="session")
def nominal_takeoff_s(tmp_path_factory):
    """Nominal take-off settling time per airframe, from a short flight of its own (memoised)."""
    from sitl.mission import Mission

    from .conftest import AIRFRAMES, OVERRIDES

    cache: dict[str, float] = {}

    def get(name: str) -> float:
        if name not in cache:
            with Mission(AIRFRAMES[name], overrides=OVERRIDES, workdir=tmp_path_factory.mktemp(name + "-takeoff")) as m:
                m.arm(0.5)
                m.goto(1.0, 0.0, 0.0, -2.0)
                m.run_until(7.0)
            t, pose, sp, _ = m.trace.arrays()
            seg = demo.STEPS[0]
            sel = (t >= seg.t_start - 1e-9) & (t < seg.t_end)
            cache[name] = step_metrics(
                t[sel], pose[sel], sp[sel], DOF_INDEX[seg.dof], seg.t_start, seg.start_value
            ).settling_s
        return cache[name]

    return get


def test_model_mismatch_meets_the_nominal_thresholds(mismatched_flight, nominal_takeoff_s):
    """Mass +20 %, k1 −10 %, motor τ ×2: the hover-thrust estimate takes the collective error,
    so the first daemon issue's thresholds hold and take-off settles within 1.5× nominal."""
    f = mismatched_flight
    t_off, t_nom = f.metrics["take-off"].settling_s, nominal_takeoff_s(f.name)
    assert t_off <= 4.0, f"{f.name} mismatch: take-off settled in {t_off:.2f} s"
    assert t_off <= 1.5 * t_nom, f"{f.name} mismatch: take-off {t_off:.2f} s > 1.5 × nominal {t_nom:.2f} s"
    for seg in demo.STEPS[1:]:
        m = f.metrics[seg.name]
        assert m.settling_s <= SETTLE_LIMIT_S[m.dof], f"{f.name} mismatch {seg.name}: settled in {m.settling_s:.2f} s"
        # the first issue's overshoot bound; with the motor time constant fitted in flight the
        # rotation steps overshoot 3–5 % (10–22 % when the lead assumed the configured τ)
        assert m.overshoot < 0.10, f"{f.name} mismatch {seg.name}: overshoot {m.overshoot:.1%}"
        for other, dev in m.coupling.items():
            limit = COUPLING_M if other in ("x", "y", "z") else COUPLING_RAD
            assert dev <= limit, f"{f.name} mismatch {seg.name}: {other} moved {dev:.4f} (limit {limit:.4f})"


#: Issue 12: one rotor at 70 % from t = 20 s (during the hover at z = −3 m that follows the
#: z step at 19 s; the step has settled by 20 s). `hexlink inspect` says both airframes can
#: hover level so (patent-hex: the weak rotor at 765 of 1100 rad/s).
ROTOR_FAULT = {"faults": [{"time_s": 20.0, "rotor": 1, "efficiency": 0.7}]}
FAULT_POSITION_M, FAULT_ATTITUDE_RAD = 0.10, math.radians(2.0)


def _fly_in_process(name: str, scenario: dict, overrides: dict | None = None):
    from hexlink.config import ScenarioConfig
    from sitl.inprocess import from_file

    from .conftest import AIRFRAMES, OVERRIDES

    with from_file(
        AIRFRAMES[name], overrides={**OVERRIDES, **(overrides or {})}, scenario=ScenarioConfig(**scenario)
    ) as f:
        demo.script(f)
        f.run_until(56.0)
    return f.trace.arrays()[:3]


def _fault_errors(t, pose, sp, t0: float, t1: float) -> tuple[float, float]:
    sel = (t >= t0) & (t < t1)
    position = float(np.max(np.linalg.norm(pose[sel, :3] - sp[sel, :3], axis=1)))
    attitude = float(np.max(np.abs(pose[sel, 3:] - sp[sel, 3:])))
    return position, attitude


@pytest.mark.parametrize("name", ["patent-hex", "tilted-hex"])
def test_rotor_at_70_percent_keeps_position_and_attitude(name):
    """In process (no sockets), the whole mission with the fault: through the hover after the
    fault within 10 cm and 2°, and the position stays within 10 cm of the setpoint for the
    rest of the mission (tilt steps included; their attitude transients are larger)."""
    t, pose, sp = _fly_in_process(name, ROTOR_FAULT)
    position, attitude = _fault_errors(t, pose, sp, 20.0, 25.0)
    assert position <= FAULT_POSITION_M, f"{name}, rotor 1 at 70 %: position off by {100 * position:.1f} cm"
    assert attitude <= FAULT_ATTITUDE_RAD, f"{name}, rotor 1 at 70 %: attitude off by {math.degrees(attitude):.2f}°"
    rest, _ = _fault_errors(t, pose, sp, 25.0, 56.0)
    assert rest <= FAULT_POSITION_M, f"{name}, rotor 1 at 70 %: later {100 * rest:.1f} cm off"


def test_rotor_fault_without_the_disturbance_observer_breaks_the_attitude_goal():
    """The same fault with the observer off (the PIDs' integrators alone): patent-hex tilts
    past its static envelope, the decoupler saturates and the vehicle drifts away — the
    observer is what meets the goal above."""
    t, pose, sp = _fly_in_process("patent-hex", ROTOR_FAULT, {"control": {"disturbance_observer_s": 0.0}})
    position, attitude = _fault_errors(t, pose, sp, 20.0, 25.0)
    assert attitude > 3 * FAULT_ATTITUDE_RAD and position > FAULT_POSITION_M, (
        f"without the observer: {math.degrees(attitude):.1f}°, {100 * position:.1f} cm"
    )


def test_tick_log_reports_the_hover_thrust_estimate(tmp_path):
    """The daemon's Recorder writes the estimate into the tick log: on a plant 20 % heavier
    with rotors 10 % weaker than its config, the vehicle needs 1.2 / 0.9 = 1.33 times the
    configured collective, and that is what the column settles to after the take-off."""
    from hexlink.config import ScenarioConfig
    from hexlink.service.daemon import Recorder
    from hexlink.service.ticklog import TickLogWriter, read_tick_log
    from sitl.inprocess import from_file

    from .conftest import AIRFRAMES, OVERRIDES

    path = tmp_path / "ticks.csv"
    with TickLogWriter(path) as w:
        scenario = ScenarioConfig(mismatch={"mass_scale": 1.2, "thrust_coeff_scale": 0.9})
        with from_file(
            AIRFRAMES["patent-hex"], overrides=OVERRIDES, scenario=scenario, observer=Recorder(ticklog=w)
        ) as f:
            f.arm(0.5)
            f.goto(1.0, 0.0, 0.0, -2.0)
            f.run_until(8.0)
    log = read_tick_log(path)
    t, s = log.columns["t_s"], log.columns["hover_thrust_scale"]
    assert len(t) > 1000 and not np.isnan(s).any(), "one estimate per tick in flight"
    assert s[0] == pytest.approx(1.0), "a flight starts from the config (scale 1)"
    late = s[t >= 6.0]
    assert np.all(np.abs(late - 1.2 / 0.9) < 0.02), f"hover at 2 m: {late.min():.3f}..{late.max():.3f}, want 1.333"


@pytest.mark.parametrize("tau_scale", [1.0, 2.0])
def test_motor_time_constant_is_learned_at_take_off(tau_scale):
    """The motor-lag fit reads the plant's motors from the take-off alone (in process): the
    configured 0.03 s on a nominal plant, 0.06 s on one whose motors are twice as slow."""
    from hexlink.config import ScenarioConfig
    from sitl.inprocess import from_file

    from .conftest import AIRFRAMES, OVERRIDES

    scenario = ScenarioConfig(mismatch={"motor_time_constant_scale": tau_scale})
    with from_file(AIRFRAMES["patent-hex"], overrides=OVERRIDES, scenario=scenario) as f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -2.0)
        f.run_until(5.0)
        tau = f.session.flight.ctrl.observer.tau_s
    true_tau = f.cfg.vehicle.motor_time_constant_s * tau_scale
    assert tau is not None and tau == pytest.approx(true_tau, rel=0.1), f"τ̂ {tau} s, plant {true_tau} s"
