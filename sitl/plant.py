"""The stateful simulator: the pure physics of :mod:`sitl.physics` stepped in fixed RK4 steps.

:class:`Plant` owns the time (an integer step count, so time never drifts), the rigid-body
state, rotor speeds and command, the scenario (faults that switch on at their time, mismatch
factors against ``[vehicle]``, initial state) and the seeded random sources (gusts per physics
step, sensor noise per feedback). It opens no files or sockets; :class:`StateCsvLog` writes the
true state for plots and tests.

Degraded feedback (``[sim]``, all seeded and deterministic):

- white noise per sample: ``rate_noise_rad_s``, ``attitude_noise_rad``, ``position_noise_m``,
  ``velocity_noise_m_s``;
- an estimator's error, correlated: ``attitude_error_rad`` (a body rotation vector),
  ``position_error_m`` and ``velocity_error_m_s`` (NED), each an Ornstein–Uhlenbeck process of
  that standard deviation and its ``*_time_constant_s``, advanced with the exact discretisation
  x ← a·x + σ·√(1 − a²)·n, a = exp(−Δt/T), over the time since the last sample (so the
  statistics do not depend on the feedback rate), started from its stationary distribution;
- ``feedback_delay_periods``: :meth:`Plant.feedback` returns the sample taken that many
  feedback periods ago, with its own (older) time stamp — what an autopilot's late estimate
  looks like;
- ``actuation_delay_periods``: a command given to :meth:`Plant.set_command` takes effect that
  many feedback periods later (at the physics step it is due), the earlier one held until then.

Timing: physics at ``sim.physics_rate_hz`` (default 1 kHz), feedback every
``sim.physics_rate_hz / sim.feedback_rate_hz`` steps, which must be a whole number.
``time_boot_ms`` of the state after N steps is round(N·1000 / physics_rate_hz).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import random
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from hexlink.config import RotorFault, ScenarioConfig, SimConfig, VehicleConfig
from hexlink.core.frames import euler_to_quat, quat_to_euler
from hexlink.errors import ConfigError
from sitl import physics
from sitl.physics import PlantParams, State

Vec3 = tuple[float, float, float]


def feedback_period_steps(sim: SimConfig, source: str = "<config>") -> int:
    """Physics steps per feedback period; ConfigError unless it is a whole number ≥ 1."""
    ratio = sim.physics_rate_hz / sim.feedback_rate_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ConfigError(
            source,
            "sim.feedback_rate_hz",
            f"physics_rate_hz / feedback_rate_hz = {sim.physics_rate_hz:g} / {sim.feedback_rate_hz:g} = {ratio:g} "
            "must be a whole number of physics steps (≥ 1) per feedback period",
        )
    return n


def plant_params(
    vehicle: VehicleConfig,
    sim: SimConfig,
    scenario: ScenarioConfig | None = None,
    efficiency: tuple[float, ...] = (1.0,) * 6,
) -> PlantParams:
    """The plant's parameters: ``[vehicle]`` times the scenario's mismatch factors, plus [sim] air."""
    sc = scenario if scenario is not None else sim.scenario
    mm = sc.mismatch
    return PlantParams(
        mass_kg=vehicle.mass_kg * mm.mass_scale,
        inertia_kg_m2=tuple(j * f for j, f in zip(vehicle.inertia_kg_m2, mm.inertia_scale)),
        thrust_coeff=vehicle.thrust_coeff * mm.thrust_coeff_scale,
        drag_coeff=vehicle.drag_coeff * mm.drag_coeff_scale,
        motor_time_constant_s=vehicle.motor_time_constant_s * mm.motor_time_constant_scale,
        omega_max_rad_s=vehicle.omega_max_rad_s,
        rotor_positions_m=tuple(tuple(r.position_m) for r in vehicle.rotors),
        rotor_axes=tuple(tuple(r.thrust_axis) for r in vehicle.rotors),
        rotor_spins=tuple(1 if r.spin == "ccw" else -1 for r in vehicle.rotors),
        rotor_efficiency=tuple(efficiency),
        linear_drag_n_s_m=sim.linear_drag_n_s_m,
        angular_drag_n_m_s_rad=sim.angular_drag_n_m_s_rad,
    )


def efficiency_at(faults: tuple[RotorFault, ...], t_s: float, n_rotors: int = 6) -> tuple[float, ...]:
    """Per-rotor efficiency at time ``t_s``: the latest fault started so far wins per rotor."""
    eff = [1.0] * n_rotors
    for f in sorted(faults, key=lambda f: f.time_s):
        if f.time_s <= t_s + 1e-12:
            eff[f.rotor - 1] = f.efficiency
    return tuple(eff)


def hover_speeds(
    params: PlantParams,
    quat_wxyz: tuple[float, float, float, float],
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    source: str = "<config>",
) -> tuple[float, ...]:  # noqa: E501
    """Rotor speeds (rad/s) holding the plant still at ``quat_wxyz``; ConfigError if it cannot."""
    w2, residual = physics.hover_omega_squared(params, quat_wxyz, wind_ned_m_s)
    wmax2 = params.omega_max_rad_s**2
    if residual > 1e-6 * params.mass_kg * max(params.gravity_m_s2, 1.0) or any(
        v < -1e-9 * wmax2 or v > wmax2 * (1 + 1e-9) for v in w2
    ):
        raise ConfigError(
            source,
            "sim.scenario.initial_hover",
            "no rotor speeds in [0, omega_max_rad_s] hold this vehicle still at the initial attitude",
        )
    return tuple(math.sqrt(max(v, 0.0)) for v in w2)


@dataclass(frozen=True)
class Feedback:
    """What the vehicle reports: state (with sensor noise when configured) and rotor speeds."""

    time_boot_ms: int
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    quat_wxyz: tuple[float, float, float, float]
    rate_frd_rad_s: Vec3
    omega_rad_s: tuple[float, ...]


class Plant:
    """The simulated vehicle. Build from the config; drive with :meth:`set_command` and
    :meth:`step`; read :attr:`state`, :attr:`omega`, :meth:`feedback`.

    ``params`` may be given to replace the plant parameters derived from the config (tests:
    no gravity, no ground, a special airframe); faults still apply their efficiencies to it.
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        sim: SimConfig,
        scenario: ScenarioConfig | None = None,
        *,
        params: PlantParams | None = None,
        source: str = "<config>",
    ):
        self.sim = sim
        self.scenario = scenario if scenario is not None else sim.scenario
        self.dt_s = 1.0 / sim.physics_rate_hz
        self.steps_per_feedback = feedback_period_steps(sim, source)
        self._faults = tuple(sorted(self.scenario.faults, key=lambda f: f.time_s))
        self._base_params = params if params is not None else plant_params(vehicle, sim, self.scenario)
        self._efficiency: tuple[float, ...] = ()
        self.params = self._base_params
        self._apply_faults(0.0)
        self.wind_ned_m_s: Vec3 = tuple(float(v) for v in sim.wind_ned_m_s)
        self.gust_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
        self._gust_rng = random.Random(f"hexlink-sitl-gust-{sim.seed}")
        self._noise_rng = random.Random(f"hexlink-sitl-noise-{sim.seed}")
        self._error_rng = random.Random(f"hexlink-sitl-error-{sim.seed}")
        #: correlated feedback errors: attitude, position, velocity
        self._errors = (
            OrnsteinUhlenbeck(sim.attitude_error_rad, sim.attitude_error_time_constant_s, self._error_rng),
            OrnsteinUhlenbeck(sim.position_error_m, sim.position_error_time_constant_s, self._error_rng),
            OrnsteinUhlenbeck(sim.velocity_error_m_s, sim.velocity_error_time_constant_s, self._error_rng),
        )
        self._error_step: int | None = None  # physics step of the last error update
        self._samples: deque[tuple[int, Feedback]] = deque()  # (step, sample), oldest first
        self._pending: deque[tuple[int, tuple[float, ...]]] = deque()  # (due step, command)
        # The gust process is sampled on the configured feedback period's grid (every
        # _gust_every physics steps, held in between), not per physics step: a run's weather is
        # then the same whatever the physics rate, so changing the integration rate changes the
        # integration and nothing else (campaigns compare rates run by run). Exact
        # Ornstein-Uhlenbeck discretisation over that period.
        self._gust_every = self.steps_per_feedback
        gust_dt = self._gust_every * self.dt_s
        self._gust_decay = math.exp(-gust_dt / sim.gust_time_constant_s)
        self._gust_kick = sim.gust_amplitude_m_s * math.sqrt(1.0 - self._gust_decay**2)
        self.steps = 0

        sc = self.scenario
        pos = tuple(float(v) for v in sc.initial_position_ned_m)
        if self.params.ground and pos[2] > 0.0:
            raise ConfigError(
                source, "sim.scenario.initial_position_ned_m", "z must be ≤ 0 (the ground is at z = 0, NED: z down)"
            )
        quat = tuple(float(v) for v in euler_to_quat(*(math.radians(a) for a in sc.initial_euler_deg)))
        self.state: State = physics.make_state(pos, (0.0, 0.0, 0.0), quat)
        n = len(self.params.rotor_coeffs)
        if sc.initial_hover:
            self.omega: tuple[float, ...] = hover_speeds(self.params, quat, self.wind_ned_m_s, source)
        else:
            self.omega = (0.0,) * n
        #: the clamped command the rotors follow (initially: the initial rotor speeds)
        self.omega_cmd: tuple[float, ...] = self.omega

    # -- inputs -------------------------------------------------------------------------------
    def set_command(self, omega_cmd_rad_s: tuple[float, ...] | list[float]) -> None:
        """New rotor speed command (rad/s): clamped to [0, Ω_max], non-finite → 0. With
        ``sim.actuation_delay_periods`` = N > 0 it takes effect N feedback periods from now."""
        cmd = physics.clamp_command(omega_cmd_rad_s, self.params.omega_max_rad_s)
        n = self.sim.actuation_delay_periods
        if n > 0:
            self._pending.append((self.steps + n * self.steps_per_feedback, cmd))
        else:
            self.omega_cmd = cmd

    def set_state(self, state: State, omega_rad_s: tuple[float, ...] | None = None) -> None:
        """Replace the rigid-body state (and optionally the rotor speeds); for tests."""
        self.state = tuple(float(v) for v in state)
        if omega_rad_s is not None:
            self.omega = tuple(float(v) for v in omega_rad_s)
        if self._samples and self._samples[-1][0] == self.steps:
            self._samples.pop()  # a sample of the replaced state must not be reported

    # -- time ---------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.steps * self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return round(self.steps * 1000.0 / self.sim.physics_rate_hz)

    def _apply_faults(self, t_s: float) -> None:
        eff = efficiency_at(self._faults, t_s, len(self._base_params.rotor_coeffs))
        if eff != self._efficiency:
            base = self._base_params.rotor_efficiency
            self.params = dataclasses.replace(
                self._base_params, rotor_efficiency=tuple(b * e for b, e in zip(base, eff))
            )
            self._efficiency = eff

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the current command."""
        dt = self.dt_s
        steady = self.wind_ned_m_s
        gusty = self._gust_kick > 0.0
        pending = self._pending
        for _ in range(n):
            while pending and pending[0][0] <= self.steps:
                self.omega_cmd = pending.popleft()[1]
            if self._faults:
                self._apply_faults(self.steps * dt)
            if gusty:
                if self.steps % self._gust_every == 0:
                    a, k, g = self._gust_decay, self._gust_kick, self.gust_ned_m_s
                    rnd = self._gust_rng.gauss
                    self.gust_ned_m_s = (
                        a * g[0] + k * rnd(0.0, 1.0),
                        a * g[1] + k * rnd(0.0, 1.0),
                        a * g[2] + k * rnd(0.0, 1.0),
                    )
                g = self.gust_ned_m_s
                wind = (steady[0] + g[0], steady[1] + g[1], steady[2] + g[2])
            else:
                wind = steady
            self.state, self.omega = physics.step(self.state, self.omega, self.omega_cmd, self.params, wind, dt)
            self.steps += 1

    def step_feedback_period(self) -> None:
        """Advance exactly one feedback period."""
        self.step(self.steps_per_feedback)

    # -- outputs ------------------------------------------------------------------------------
    def feedback(self) -> Feedback:
        """The state as the vehicle reports it: sampled now (noise and correlated errors when
        configured; asked twice at one instant, the same sample), and with
        ``sim.feedback_delay_periods`` = N the sample taken N feedback periods ago (before
        that much time has passed: the first sample)."""
        samples = self._samples
        if not samples or samples[-1][0] != self.steps:
            samples.append((self.steps, self._sample()))
        n = self.sim.feedback_delay_periods
        if n <= 0:
            while len(samples) > 1:
                samples.popleft()
            return samples[-1][1]
        due = self.steps - n * self.steps_per_feedback
        while len(samples) > 1 and samples[1][0] <= due:
            samples.popleft()
        return samples[0][1]

    def feedback_errors(self) -> tuple[Vec3, Vec3, Vec3]:
        """The correlated errors of the latest sample: attitude (body rotation vector, rad),
        position (m) and velocity (m/s) NED; zeros where not configured (tests, plots)."""
        return tuple(e.value for e in self._errors)

    def _advance_errors(self) -> None:
        """Advance the Ornstein–Uhlenbeck errors to now."""
        last, self._error_step = self._error_step, self.steps
        dt = None if last is None else (self.steps - last) * self.dt_s
        for e in self._errors:
            e.advance(dt)

    def _sample(self) -> Feedback:
        s = self.state
        pos, vel, quat, rate = s[0:3], s[3:6], s[6:10], s[10:13]
        sim = self.sim
        if sim.attitude_error_rad > 0.0 or sim.position_error_m > 0.0 or sim.velocity_error_m_s > 0.0:
            self._advance_errors()
            ea, ep, ev = (e.value for e in self._errors)
            if sim.position_error_m > 0.0:
                pos = (pos[0] + ep[0], pos[1] + ep[1], pos[2] + ep[2])
            if sim.velocity_error_m_s > 0.0:
                vel = (vel[0] + ev[0], vel[1] + ev[1], vel[2] + ev[2])
            if sim.attitude_error_rad > 0.0:
                quat = _perturb_quat(quat, ea)
        g = self._noise_rng.gauss
        if sim.position_noise_m > 0.0:
            pos = tuple(v + g(0.0, sim.position_noise_m) for v in pos)
        if sim.velocity_noise_m_s > 0.0:
            vel = tuple(v + g(0.0, sim.velocity_noise_m_s) for v in vel)
        if sim.attitude_noise_rad > 0.0:
            quat = _perturb_quat(quat, tuple(g(0.0, sim.attitude_noise_rad) for _ in range(3)))
        if sim.rate_noise_rad_s > 0.0:
            rate = tuple(v + g(0.0, sim.rate_noise_rad_s) for v in rate)
        return Feedback(self.time_boot_ms, pos, vel, quat, rate, self.omega)


class OrnsteinUhlenbeck:
    """Three independent Ornstein–Uhlenbeck processes, dx = −x/T dt + σ·√(2/T) dW: stationary
    standard deviation σ, autocorrelation exp(−|Δt|/T). :meth:`advance` uses the exact
    discretisation x ← a·x + σ·√(1 − a²)·n, a = exp(−Δt/T), n ~ N(0, 1) from ``rng``, so the
    statistics hold for any step; the first call (Δt None) draws from the stationary
    distribution. σ = 0: always zero, no draws."""

    def __init__(self, sigma: float, time_constant_s: float, rng: random.Random):
        if not (sigma >= 0.0 and time_constant_s > 0.0):
            raise ValueError("need sigma ≥ 0 and time_constant_s > 0")
        self.sigma = float(sigma)
        self.time_constant_s = float(time_constant_s)
        self._rng = rng
        self.value: Vec3 = (0.0, 0.0, 0.0)
        self._started = False

    def advance(self, dt_s: float | None) -> Vec3:
        if self.sigma <= 0.0:
            return self.value
        g = self._rng.gauss
        if dt_s is None or not self._started:
            self._started = True
            s = self.sigma
            self.value = (s * g(0.0, 1.0), s * g(0.0, 1.0), s * g(0.0, 1.0))
            return self.value
        a = math.exp(-dt_s / self.time_constant_s)
        k = self.sigma * math.sqrt(max(0.0, 1.0 - a * a))
        x = self.value
        self.value = (a * x[0] + k * g(0.0, 1.0), a * x[1] + k * g(0.0, 1.0), a * x[2] + k * g(0.0, 1.0))
        return self.value


def _perturb_quat(q: tuple[float, ...], rotvec_body: tuple[float, ...]) -> tuple[float, float, float, float]:
    """q ⊗ exp(rotvec/2): a small body-frame rotation error, renormalised."""
    ang = math.sqrt(sum(c * c for c in rotvec_body))
    if ang < 1e-15:
        return tuple(q)
    s = math.sin(0.5 * ang) / ang
    bw, bx, by, bz = math.cos(0.5 * ang), rotvec_body[0] * s, rotvec_body[1] * s, rotvec_body[2] * s
    aw, ax, ay, az = q
    out = (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )
    n = math.sqrt(sum(c * c for c in out))
    return tuple(c / n for c in out)


#: Columns of the simulator's CSV log (true state, not the noisy feedback).
CSV_COLUMNS: tuple[str, ...] = (
    "t_s", "time_boot_ms",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
    "qw", "qx", "qy", "qz", "roll_rad", "pitch_rad", "yaw_rad",
    "p_rad_s", "q_rad_s", "r_rad_s",
    *(f"omega_cmd_{i}_rad_s" for i in range(1, 7)),
    *(f"omega_{i}_rad_s" for i in range(1, 7)),
)  # fmt: skip


class StateCsvLog:
    """CSV of the plant's true state and rotor commands/speeds, one row per :meth:`write`.

    Context manager; the file is opened in ``__enter__``. Columns: :data:`CSV_COLUMNS`.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fh: IO[str] | None = None
        self._writer = None
        self.rows = 0

    def __enter__(self) -> "StateCsvLog":
        self._fh = open(self.path, "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(CSV_COLUMNS)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def write(self, plant: Plant) -> None:
        assert self._writer is not None, "StateCsvLog used outside its context"
        s = plant.state
        roll, pitch, yaw = quat_to_euler(s[6:10])
        self._writer.writerow(
            (
                f"{plant.t_s:.6f}",
                plant.time_boot_ms,
                *(repr(v) for v in s[0:10]),
                repr(roll), repr(pitch), repr(yaw),
                *(repr(v) for v in s[10:13]),
                *(repr(v) for v in plant.omega_cmd),
                *(repr(v) for v in plant.omega),
            )
        )  # fmt: skip
        self.rows += 1
