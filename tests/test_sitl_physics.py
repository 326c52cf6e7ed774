"""The simulator's plant against analytic solutions and hand math (no sockets).

Expected values are computed here, independently of sitl's code: closed-form trajectories,
rotor forces from the INTERFACE.md formula written out with numpy, and hexlink.core.geometry's B.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import RotorConfig, ScenarioConfig, VehicleConfig, load_config
from hexlink.core.frames import GRAVITY_M_S2, euler_to_quat, quat_to_euler, quat_to_rotmat, wrench_to_dof
from hexlink.errors import ConfigError
from sitl import physics
from sitl.plant import Plant, plant_params

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ["patent-hex.toml", "tilted-hex.toml"]
G = GRAVITY_M_S2


def load(name: str):
    return load_config(ROOT / "config" / name)


def untilted_vehicle(tau_s: float = 0.03) -> VehicleConfig:
    """A flat hexagon, arms 0.3 m, rotor 1 at azimuth −60°, spins alternating (1 ccw)."""
    rotors = []
    for i in range(6):
        a = math.radians(-60.0 - 60.0 * i)
        rotors.append(
            RotorConfig(
                position_m=(0.3 * math.cos(a), 0.3 * math.sin(a), 0.0),
                thrust_axis=(0.0, 0.0, -1.0),
                spin="ccw" if i % 2 == 0 else "cw",
            )
        )
    return VehicleConfig(
        mass_kg=2.0,
        inertia_kg_m2=(0.035, 0.035, 0.065),
        thrust_coeff=8.5e-6,
        drag_coeff=1.4e-7,
        omega_min_rad_s=150.0,
        omega_max_rad_s=1100.0,
        motor_time_constant_s=tau_s,
        rotors=tuple(rotors),
    )


def sim_cfg(cfg, **changes):
    """cfg.sim with fields replaced (defaults: no drag, so closed forms hold)."""
    base = {"linear_drag_n_s_m": 0.0, "angular_drag_n_m_s_rad": 0.0}
    base.update(changes)
    return cfg.sim.model_copy(update=base)


def scenario(sim, **changes):
    """sim.scenario with fields replaced, validated (nested dicts become models)."""
    return ScenarioConfig.model_validate({**sim.scenario.model_dump(), **changes})


def hand_B(vehicle: VehicleConfig) -> np.ndarray:
    """6×6 body wrench per Ω², rows Fx Fy Fz Mx My Mz (body FRD), from the INTERFACE.md formula."""
    cols = []
    for r in vehicle.rotors:
        p = np.array(r.position_m)
        n = np.array(r.thrust_axis) / np.linalg.norm(r.thrust_axis)
        s = 1.0 if r.spin == "ccw" else -1.0
        f = vehicle.thrust_coeff * n
        m = np.cross(p, f) - s * vehicle.drag_coeff * n
        cols.append(np.concatenate([f, m]))
    return np.array(cols).T


# ---------------------------------------------------------------------------------------------
# conventions


def test_rotation_in_derivatives_matches_frames_convention():
    cfg = load("patent-hex.toml")
    params = dataclasses.replace(plant_params(cfg.vehicle, sim_cfg(cfg)), gravity_m_s2=0.0, ground=False)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        f = rng.normal(size=3)
        state = physics.make_state((0, 0, -5), (0, 0, 0), tuple(q))
        d = physics.body_derivatives(state, (*f, 0.0, 0.0, 0.0), params)
        expect = quat_to_rotmat(q) @ f / params.mass_kg
        assert np.allclose(d[3:6], expect, rtol=0, atol=1e-12), f"acceleration {d[3:6]} != R(q)·F/m {expect}"


# ---------------------------------------------------------------------------------------------
# per-rotor force and moment against the foundation's B


@pytest.mark.parametrize("name", CONFIGS)
def test_each_rotor_alone_matches_geometry_effectiveness(name):
    from hexlink.core.geometry import effectiveness_matrix

    cfg = load(name)
    B = effectiveness_matrix(cfg.vehicle)  # rows x, y, z, pitch, roll, yaw
    params = dataclasses.replace(plant_params(cfg.vehicle, sim_cfg(cfg)), gravity_m_s2=0.0, ground=False)
    state = physics.make_state((0, 0, -10))  # level, at rest: no gyroscopic or drag terms
    omega = 640.0
    m = params.mass_kg
    J = np.array(params.inertia_kg_m2)
    for i in range(6):
        speeds = [0.0] * 6
        speeds[i] = omega
        d = physics.derivatives(state, speeds, params)
        force = m * np.array(d[3:6])  # level: NED = FRD axes
        moment = J * np.array(d[10:13])
        got = wrench_to_dof(force, moment)
        expect = B[:, i] * omega**2
        err = np.max(np.abs(got - expect))
        assert err <= 1e-9 * np.max(np.abs(expect)), (
            f"{name} rotor {i + 1}: sitl {got} vs B·Ω² {expect} (err {err:.3g})"
        )


def test_rotor_1_of_patent_hex_against_hand_computed_column():
    # position [0.15, −0.2598, 0], axis [−0.171, 0.2962, −0.9397] (normalised), ccw, k1 8.5e-6, k2 1.4e-7.
    # p × n = (−0.2598·−0.9397 − 0, 0 − 0.15·−0.9397, 0.15·0.2962 − (−0.2598)(−0.171))
    #       = (0.244136, 0.140955, 0.0000042)
    # moment/Ω² = k1·(p × n) − k2·n ; force/Ω² = k1·n
    k1, k2 = 8.5e-6, 1.4e-7
    n = np.array([-0.171, 0.2962, -0.9397])
    n = n / np.linalg.norm(n)
    pxn = np.array([0.2598 * 0.9397, 0.15 * 0.9397, 0.15 * 0.2962 - 0.2598 * 0.171])
    expect = np.concatenate([k1 * n, k1 * pxn - k2 * n])
    cfg = load("patent-hex.toml")
    r = cfg.vehicle.rotors[0]
    assert r.spin == "ccw", "patent-hex rotor 1 must be ccw"
    (fx, fy, fz), (mx, my, mz) = physics.rotor_force_moment(r.position_m, r.thrust_axis, 1, k1, k2, 1.0)
    got = np.array([fx, fy, fz, mx, my, mz])
    # the literals above carry 4 significant digits
    assert np.allclose(got, expect, rtol=5e-4, atol=2e-10), f"rotor 1 column {got} vs hand {expect}"


# ---------------------------------------------------------------------------------------------
# analytic trajectories


@pytest.mark.parametrize("name", CONFIGS)
def test_hover_at_hand_computed_speeds_drifts_less_than_1mm_in_10s(name):
    cfg = load(name)
    v = cfg.vehicle
    w2 = np.linalg.solve(hand_B(v), np.array([0.0, 0.0, -v.mass_kg * G, 0.0, 0.0, 0.0]))
    assert np.all(w2 > 0), f"{name}: hover needs negative Ω² {w2}"
    hover = tuple(np.sqrt(w2))
    sim = cfg.sim  # default drag on: at rest it costs nothing
    plant = Plant(v, sim, scenario(sim, initial_position_ned_m=(0.0, 0.0, -10.0)))
    plant.set_state(plant.state, hover)
    plant.set_command(hover)
    plant.step(10_000)
    drift = math.dist(plant.state[0:3], (0.0, 0.0, -10.0))
    assert drift < 1e-3, f"{name}: drifted {drift:.3g} m in 10 s at hand-computed hover"
    roll, pitch, yaw = quat_to_euler(plant.state[6:10])
    assert max(abs(roll), abs(pitch), abs(yaw)) < 1e-4, f"{name}: attitude moved {roll, pitch, yaw}"

    # the simulator's own hover start gives the same speeds and also holds still
    own = Plant(v, sim, scenario(sim, initial_position_ned_m=(0.0, 0.0, -10.0), initial_hover=True))
    assert np.allclose(own.omega, hover, rtol=1e-9), f"{name}: sitl hover {own.omega} vs hand {hover}"
    own.step(10_000)
    drift = math.dist(own.state[0:3], (0.0, 0.0, -10.0))
    assert drift < 1e-3, f"{name}: initial_hover start drifted {drift:.3g} m in 10 s"


def test_hover_start_at_tilted_pose_holds_still():
    cfg = load("tilted-hex.toml")  # a fully-actuated frame can hover tilted
    sim = sim_cfg(cfg)
    sc = scenario(sim, initial_position_ned_m=(1.0, 2.0, -5.0), initial_euler_deg=(5.0, -4.0, 30.0), initial_hover=True)
    plant = Plant(cfg.vehicle, sim, sc)
    q0 = plant.state[6:10]
    plant.step(2000)
    drift = math.dist(plant.state[0:3], (1.0, 2.0, -5.0))
    assert drift < 1e-3, f"tilted hover drifted {drift:.3g} m in 2 s"
    assert abs(abs(np.dot(plant.state[6:10], q0)) - 1) < 1e-9, "tilted hover attitude changed"


def test_free_fall_matches_closed_form():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    plant = Plant(cfg.vehicle, sim, scenario(sim, initial_position_ned_m=(0.0, 0.0, -100.0)))
    t = 3.0
    plant.step(round(t * sim.physics_rate_hz))
    z_expect = -100.0 + 0.5 * G * t * t
    vz_expect = G * t
    assert abs(plant.state[2] - z_expect) < 0.005 * 0.5 * G * t * t, f"z {plant.state[2]} vs {z_expect}"
    assert abs(plant.state[5] - vz_expect) < 0.005 * vz_expect, f"vz {plant.state[5]} vs {vz_expect}"
    assert plant.state[0] == 0.0 and plant.state[1] == 0.0, "free fall moved sideways"


def test_vertical_climb_with_motor_lag_matches_closed_form():
    tau = 0.05
    v = untilted_vehicle(tau)
    cfg = load("patent-hex.toml").model_copy(update={"vehicle": v})
    sim = sim_cfg(cfg)
    z0 = -50.0
    plant = Plant(v, sim, scenario(sim, initial_position_ned_m=(0.0, 0.0, z0)))
    # six rotors from rest toward Ω_c giving 1.5 × weight: T(t) = 6 k1 Ω_c² (1 − e^{−t/τ})²
    wc = math.sqrt(1.5 * v.mass_kg * G / (6 * v.thrust_coeff))
    plant.set_command([wc] * 6)
    K = 6 * v.thrust_coeff * wc * wc / v.mass_kg  # = 1.5 g

    def up_velocity(t):
        # ∫ (1 − e^{−s/τ})² ds = t − 2τ(1 − e^{−t/τ}) + (τ/2)(1 − e^{−2t/τ})
        return -G * t + K * (t - 2 * tau * (1 - math.exp(-t / tau)) + 0.5 * tau * (1 - math.exp(-2 * t / tau)))

    def height(t):
        inner = (
            0.5 * t * t
            - 2 * tau * (t - tau * (1 - math.exp(-t / tau)))
            + 0.5 * tau * (t - 0.5 * tau * (1 - math.exp(-2 * t / tau)))
        )
        return -0.5 * G * t * t + K * inner

    plant.step(50)
    w_expect = wc * (1 - math.exp(-0.05 / tau))
    assert all(abs(w - w_expect) < 1e-9 * wc for w in plant.omega), f"rotor speed {plant.omega[0]} vs lag {w_expect}"
    t = 3.0
    plant.step(round(t * sim.physics_rate_hz) - 50)
    h = -(plant.state[2] - z0)
    assert abs(h - height(t)) < 0.005 * abs(height(t)), f"climb {h:.6f} m vs closed form {height(t):.6f} m"
    assert abs(-plant.state[5] - up_velocity(t)) < 0.005 * abs(up_velocity(t)), (
        f"climb rate {-plant.state[5]} vs {up_velocity(t)}"
    )
    assert max(abs(c) for c in plant.state[10:13]) < 1e-9, "a symmetric climb must not rotate"


def test_torque_free_spin_conserves_momentum_and_energy():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    params = dataclasses.replace(
        plant_params(cfg.vehicle, sim), inertia_kg_m2=(0.03, 0.05, 0.08), gravity_m_s2=0.0, ground=False
    )
    plant = Plant(cfg.vehicle, sim, params=params)
    w0 = (2.0, -1.5, 3.0)  # not along any principal axis
    plant.set_state(physics.make_state((0, 0, -1), (0, 0, 0), tuple(euler_to_quat(0.3, -0.2, 1.0)), w0))
    J = np.diag(params.inertia_kg_m2)

    def momentum_energy():
        s = plant.state
        w = np.array(s[10:13])
        return quat_to_rotmat(np.array(s[6:10])) @ J @ w, 0.5 * w @ J @ w

    L0, E0 = momentum_energy()
    plant.step(10_000)
    L1, E1 = momentum_energy()
    assert np.linalg.norm(L1 - L0) < 1e-6 * np.linalg.norm(L0), f"world angular momentum {L0} → {L1}"
    assert abs(E1 - E0) < 1e-6 * E0, f"kinetic energy {E0} → {E1}"
    assert np.linalg.norm(np.array(plant.state[10:13]) - w0) > 0.1, "body rates should wander (not a principal axis)"


# ---------------------------------------------------------------------------------------------
# ground


def test_resting_on_ground_is_exact_for_60s_and_liftoff_when_thrust_exceeds_weight():
    cfg = load("patent-hex.toml")
    plant = Plant(cfg.vehicle, cfg.sim)  # default: on the ground, default drag
    for _ in range(60):
        plant.step(1000)
        s = plant.state
        assert s[2] == 0.0, f"z = {s[2]!r} at t = {plant.t_s} s while resting"
        assert s[0:2] == (0.0, 0.0) and s[3:6] == (0.0, 0.0, 0.0), f"resting vehicle moved: {s[0:6]}"
        assert s[6:10] == (1.0, 0.0, 0.0, 0.0) and s[10:13] == (0.0, 0.0, 0.0), f"resting vehicle turned: {s[6:13]}"
    # idle rotors (thrust ≪ weight): still resting
    plant.set_command([cfg.vehicle.omega_min_rad_s] * 6)
    plant.step(500)
    assert plant.state[2] == 0.0, "idle thrust must not lift the vehicle"
    # thrust 1.3 × weight on the patent frame: hand-solved hover speeds × √1.3
    w2 = np.linalg.solve(hand_B(cfg.vehicle), np.array([0, 0, -cfg.vehicle.mass_kg * G, 0, 0, 0]))
    plant.set_command(tuple(np.sqrt(1.3 * w2)))
    plant.step(1000)
    assert plant.state[2] < -0.5, f"1.3 × weight should lift off: z = {plant.state[2]}"
    assert plant.state[5] < 0, f"should be climbing: vz = {plant.state[5]}"


def test_landing_stops_without_bounce_or_sinking():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    plant = Plant(cfg.vehicle, sim, scenario(sim, initial_position_ned_m=(0.0, 0.0, -1.0)))
    plant.set_state(physics.make_state((0, 0, -1), (1.0, 0.0, 0.0)))  # drifting north, motors off
    touched = None
    for k in range(2000):
        plant.step(1)
        z = plant.state[2]
        assert z <= 0.0, f"below ground: z = {z} at step {k}"
        if touched is None and z == 0.0:
            touched = k
        elif touched is not None:
            assert z == 0.0, f"bounced: z = {z} at step {k}, touched at {touched}"
    assert touched is not None and touched < 500, "a 1 m drop should touch down within 0.5 s"
    assert plant.state[3:6] == (0.0, 0.0, 0.0), f"still moving after landing: {plant.state[3:6]}"


def test_initial_position_below_ground_is_a_config_error():
    cfg = load("patent-hex.toml")
    with pytest.raises(ConfigError, match="initial_position_ned_m"):
        Plant(cfg.vehicle, cfg.sim, scenario(cfg.sim, initial_position_ned_m=(0.0, 0.0, 0.5)))


# ---------------------------------------------------------------------------------------------
# signs


def _free_plant(vehicle=None):
    cfg = load("patent-hex.toml")
    vehicle = vehicle or cfg.vehicle
    sim = sim_cfg(cfg)
    params = dataclasses.replace(plant_params(vehicle, sim), gravity_m_s2=0.0, ground=False)
    plant = Plant(vehicle, sim, params=params)
    plant.set_state(physics.make_state((0, 0, -10)))
    return plant


@pytest.mark.parametrize("axis, name", [(0, "roll"), (1, "pitch"), (2, "yaw")])
def test_positive_body_moment_increases_its_euler_angle(axis, name):
    plant = _free_plant()
    moment = [0.0, 0.0, 0.0]
    moment[axis] = 0.05  # N·m, body FRD
    state = plant.state
    for _ in range(200):
        state = physics.rk4_body(state, ((0, 0, 0, *moment),) * 3, plant.params, (0, 0, 0), 1e-3)
    angles = quat_to_euler(state[6:10])
    assert angles[axis] > 0.01, f"+{name} moment gave {name} = {angles[axis]}"
    others = [a for i, a in enumerate(angles) if i != axis]
    assert max(map(abs, others)) < 1e-9, f"+{name} moment moved the other angles {others}"


def test_rotor_speed_differences_turn_the_body_the_expected_way():
    v = untilted_vehicle()
    pos = np.array([r.position_m for r in v.rotors])
    ccw = np.array([r.spin == "ccw" for r in v.rotors])
    base = 500.0
    cases = {
        "roll": (0, pos[:, 1] < -1e-9),  # left rotors (y < 0) faster → right side down
        "pitch": (1, pos[:, 0] > 1e-9),  # front rotors faster → nose up
        "yaw": (2, ccw),  # ccw rotors faster: their reaction turns the body clockwise seen from above
    }
    for name, (axis, faster) in cases.items():
        plant = _free_plant(v)
        plant.set_state(plant.state, [base + 50.0 * f for f in faster])
        plant.set_command([base + 50.0 * f for f in faster])
        plant.step(200)
        angle = quat_to_euler(plant.state[6:10])[axis]
        assert angle > 1e-3, f"{name}: expected the angle to increase, got {angle}"


# ---------------------------------------------------------------------------------------------
# motors, faults, mismatch, air, noise


def test_motor_command_clamped_and_lag_exact():
    cfg = load("patent-hex.toml")
    plant = Plant(cfg.vehicle, cfg.sim)
    plant.set_command([2000.0, -5.0, float("nan"), float("inf"), 550.0, 1100.0])
    assert plant.omega_cmd == (1100.0, 0.0, 0.0, 0.0, 550.0, 1100.0), f"clamped command {plant.omega_cmd}"
    plant.step(20)
    tau = cfg.vehicle.motor_time_constant_s
    frac = 1 - math.exp(-0.020 / tau)
    expect = (1100.0 * frac, 0.0, 0.0, 0.0, 550.0 * frac, 1100.0 * frac)
    assert np.allclose(plant.omega, expect, rtol=1e-12, atol=1e-12), f"rotor speeds {plant.omega} vs {expect}"


def test_rotor_fault_removes_that_rotor_from_its_time_on():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    sc = scenario(
        sim,
        initial_position_ned_m=(0, 0, -20),
        initial_hover=True,
        faults=({"time_s": 0.2, "rotor": 2, "efficiency": 0.0},),
    )
    plant = Plant(cfg.vehicle, sim, sc)
    plant.step(199)
    assert math.dist(plant.state[0:3], (0, 0, -20)) < 1e-9, "moved before the fault"
    plant.step(2)
    full = hand_B(cfg.vehicle) @ (np.array(plant.omega) ** 2)
    lost = hand_B(cfg.vehicle)[:, 1] * plant.omega[1] ** 2
    got = np.array(physics.body_wrench(plant.omega, plant.params))
    assert np.allclose(got, full - lost, rtol=1e-12, atol=1e-12), f"wrench with rotor 2 lost {got} vs {full - lost}"
    plant.step(500)
    assert math.dist(plant.state[0:3], (0, 0, -20)) > 0.05, "losing a rotor at hover speed must disturb the vehicle"


def test_mass_mismatch_sinks_at_the_analytic_rate():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    mm = {"mass_scale": 1.25, "motor_time_constant_scale": 2.0, "inertia_scale": (1.5, 1.5, 1.5)}
    plant = Plant(cfg.vehicle, sim, scenario(sim, initial_position_ned_m=(0, 0, -20), mismatch=mm))
    assert plant.params.mass_kg == pytest.approx(2.5), "mass_scale not applied"
    assert plant.params.motor_time_constant_s == pytest.approx(0.06), "motor_time_constant_scale not applied"
    assert plant.params.inertia_kg_m2 == pytest.approx((0.0525, 0.0525, 0.0975)), "inertia_scale not applied"
    # the daemon's hover (nominal mass) on the heavier plant: a = g·(1 − 1/1.25) downward
    w2 = np.linalg.solve(hand_B(cfg.vehicle), np.array([0, 0, -cfg.vehicle.mass_kg * G, 0, 0, 0]))
    plant.set_state(plant.state, tuple(np.sqrt(w2)))
    plant.set_command(tuple(np.sqrt(w2)))
    plant.step(1000)
    a = G * (1 - 1 / 1.25)
    assert abs((plant.state[2] + 20) - 0.5 * a) < 0.005 * 0.5 * a, f"sank {plant.state[2] + 20} m, expected {0.5 * a}"


def test_thrust_coeff_mismatch_scales_the_rotor_force():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    plant = Plant(cfg.vehicle, sim, scenario(sim, mismatch={"thrust_coeff_scale": 0.8, "drag_coeff_scale": 1.5}))
    B = hand_B(cfg.vehicle)
    w = [700.0] * 6
    got = np.array(physics.body_wrench(w, plant.params))
    k2 = cfg.vehicle.drag_coeff
    # split B into its k1 and k2 parts by hand: force and p×f scale with k1, the reaction with k2
    spins = np.array([1.0 if r.spin == "ccw" else -1.0 for r in cfg.vehicle.rotors])
    n = np.array([r.thrust_axis for r in cfg.vehicle.rotors])
    reaction = np.vstack([np.zeros((3, 6)), (-spins[:, None] * k2 * n).T])
    expect = (0.8 * (B - reaction) + 1.5 * reaction) @ (np.array(w) ** 2)
    assert np.allclose(got, expect, rtol=1e-12, atol=1e-15), f"mismatched wrench {got} vs {expect}"


def test_linear_drag_gives_terminal_velocity_in_wind():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg, linear_drag_n_s_m=2.0, wind_ned_m_s=(3.0, 0.0, 0.0))
    params = dataclasses.replace(plant_params(cfg.vehicle, sim), gravity_m_s2=0.0, ground=False)
    plant = Plant(cfg.vehicle, sim, params=params)
    plant.step(2000)  # τ = m / c = 1 s: vx = 3·(1 − e^{−2})
    expect = 3.0 * (1 - math.exp(-2.0))
    assert abs(plant.state[3] - expect) < 1e-6, f"wind-driven vx {plant.state[3]} vs {expect}"


def test_gusts_are_seeded_and_have_the_configured_size():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg, gust_amplitude_m_s=2.0, gust_time_constant_s=0.05, seed=7)
    a, b = Plant(cfg.vehicle, sim), Plant(cfg.vehicle, sim)
    samples = []
    for _ in range(200):
        a.step(10)
        b.step(10)
        assert a.gust_ned_m_s == b.gust_ned_m_s, "same seed must give the same gusts"
        samples.append(a.gust_ned_m_s)
    std = float(np.std(np.array(samples)))
    assert 1.2 < std < 2.8, f"gust std {std} for amplitude 2 m/s"
    c = Plant(cfg.vehicle, sim.model_copy(update={"seed": 8}))
    c.step(10)
    d = Plant(cfg.vehicle, sim)
    d.step(10)
    assert c.gust_ned_m_s != d.gust_ned_m_s, "a different seed should give different gusts"


def test_gusts_are_the_same_at_every_physics_rate():
    """The gust process is sampled once per feedback period: at 1 kHz and 250 Hz physics (same
    seed, same 250 Hz feedback) the gust seen at each feedback period is identical, so a run's
    weather does not depend on the integration rate."""
    cfg = load("patent-hex.toml")
    gusty = dict(gust_amplitude_m_s=2.0, gust_time_constant_s=0.5, seed=3)
    fine = Plant(cfg.vehicle, sim_cfg(cfg, physics_rate_hz=1000.0, **gusty))
    coarse = Plant(cfg.vehicle, sim_cfg(cfg, physics_rate_hz=250.0, **gusty))
    seen = []
    for _ in range(300):
        fine.step_feedback_period()
        coarse.step_feedback_period()
        assert fine.gust_ned_m_s == coarse.gust_ned_m_s
        seen.append(fine.gust_ned_m_s)
    assert len(set(seen)) == 300, "the gust changes every period"
    assert 0.5 < float(np.std(np.array(seen))) < 4.0


def test_feedback_noise_off_by_default_and_seeded_when_on():
    cfg = load("patent-hex.toml")
    sim = sim_cfg(cfg)
    plant = Plant(cfg.vehicle, sim, scenario(sim, initial_position_ned_m=(1.0, 2.0, -3.0)))
    fb = plant.feedback()
    assert fb.position_ned_m == (1.0, 2.0, -3.0) and fb.quat_wxyz == plant.state[6:10], "noise must be off by default"
    noisy_sim = sim_cfg(
        cfg, position_noise_m=0.01, attitude_noise_rad=0.01, rate_noise_rad_s=0.1, velocity_noise_m_s=0.1
    )
    n1 = Plant(cfg.vehicle, noisy_sim, scenario(sim, initial_position_ned_m=(1.0, 2.0, -3.0)))
    n2 = Plant(cfg.vehicle, noisy_sim, scenario(sim, initial_position_ned_m=(1.0, 2.0, -3.0)))
    f1, f2 = n1.feedback(), n2.feedback()
    assert f1 == f2, "same seed must give the same noise"
    assert 0 < math.dist(f1.position_ned_m, (1.0, 2.0, -3.0)) < 0.1, f"position noise {f1.position_ned_m}"
    assert abs(math.sqrt(sum(c * c for c in f1.quat_wxyz)) - 1) < 1e-12, "noisy quaternion must stay unit"
    assert n1.state[0:3] == (1.0, 2.0, -3.0), "noise must not touch the true state"


def test_feedback_period_must_be_whole_physics_steps():
    cfg = load("patent-hex.toml")
    with pytest.raises(ConfigError, match="feedback_rate_hz"):
        Plant(cfg.vehicle, cfg.sim.model_copy(update={"feedback_rate_hz": 300.0}))
    plant = Plant(cfg.vehicle, cfg.sim.model_copy(update={"physics_rate_hz": 2000.0, "feedback_rate_hz": 200.0}))
    assert plant.steps_per_feedback == 10, f"2 kHz / 200 Hz gives {plant.steps_per_feedback} steps"
    plant.step_feedback_period()
    assert plant.time_boot_ms == 5, f"one 200 Hz period is 5 ms, got {plant.time_boot_ms}"


def test_one_step_per_feedback_period_tracks_the_1khz_integration():
    """Campaigns integrate at 250 Hz (one RK4 step per 4 ms feedback period, the motor lag
    exact), the airframe configs at 1 kHz. Over 1 s of random rotor commands held 4 ms each,
    from a spinning, moving, tilted start, the two agree to 1e-6 in every state variable and
    1e-9 rad/s in the rotor speeds (measured 4.1e-7 and 2e-13); the metric change over a whole
    standard mission is printed by ``bench/bench_campaign.py rtf``."""
    import random

    params = Plant(load("patent-hex.toml").vehicle, load("patent-hex.toml").sim).params
    rnd = random.Random(1)
    fine = coarse = (0.0, 0.0, -5.0, 0.5, -0.3, 0.2, math.cos(0.1), math.sin(0.1), 0.0, 0.0, 0.5, -0.4, 0.3)
    w_fine = w_coarse = tuple(rnd.uniform(300.0, 600.0) for _ in range(6))
    worst = worst_w = 0.0
    for _ in range(250):
        cmd = tuple(rnd.uniform(200.0, 700.0) for _ in range(6))
        for _ in range(4):
            fine, w_fine = physics.step(fine, w_fine, cmd, params, (0.0, 0.0, 0.0), 0.001)
        coarse, w_coarse = physics.step(coarse, w_coarse, cmd, params, (0.0, 0.0, 0.0), 0.004)
        worst = max(worst, max(abs(a - b) for a, b in zip(fine, coarse)))
        worst_w = max(worst_w, max(abs(a - b) for a, b in zip(w_fine, w_coarse)))
    moved = max(abs(a - b) for a, b in zip(fine[:3], (0.0, 0.0, -5.0)))
    assert moved > 0.1, "the commands must really move the vehicle"
    assert worst < 1e-6, worst
    assert worst_w < 1e-9, worst_w


def test_reused_end_wrench_gives_the_same_state_as_recomputing_it():
    """physics.step reuses the last step's end wrench as the next start wrench (same rotor
    speeds tuple, same params); a step whose inputs are copies (so nothing can be reused)
    must give the identical state."""
    params = Plant(load("tilted-hex.toml").vehicle, load("tilted-hex.toml").sim).params
    state, w = (0.0, 0.0, -3.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.2, 0.1, 0.0), (400.0,) * 6
    cmd = (450.0, 380.0, 420.0, 410.0, 390.0, 430.0)
    for _ in range(20):
        reused = physics.step(state, w, cmd, params, (0.0, 0.0, 0.0), 0.001)
        fresh = physics.step(tuple(state), tuple(list(w)), cmd, dataclasses.replace(params), (0.0, 0.0, 0.0), 0.001)
        assert reused == fresh
        state, w = reused
