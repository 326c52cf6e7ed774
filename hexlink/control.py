"""The six single-axis controllers of claim 2 and the frame handling around them (pure).

Each DOF j (x, y, z, pitch, roll, yaw) has its own PID with the derivative on the measured
velocity or rate, tracking a smoothed reference of its setpoint:

- **Reference model.** A setpoint step is not fed to the PIDs raw: each DOF's reference
  follows its setpoint through a critically damped second-order filter (natural frequency
  ``ref_omega``, acceleration bounded by ``ref_accel_limit``), and the PIDs track the
  reference's position, velocity and acceleration (feed-forward). The step response is then
  set by the reference (no overshoot) and the feedback only corrects errors, so the integral
  term rejects disturbances without winding up on steps.
- **Translation** (x, y, z) acts in NED: a_j = a_ref + kp·e + ki·∫e + kd·(v_ref − v), bounded
  by ``output_limit``. The force demand F_ned = m·(a − g) (gravity compensation: the patent's
  base speed) is rotated into the body frame with the current attitude, so tilted hover and
  level flight use one law.
- **Rotation** (pitch, roll, yaw): the attitude error is the rotation vector of
  q⁻¹ ⊗ q_ref in body FRD (valid for any tilt, shortest way round); its y, x and z components
  are the pitch, roll and yaw errors. α_j = α_ref + kp·e + ki·∫e + kd·(ω_ref − ω), and the
  moment demand is J·α + ω × Jω.
- The six virtual controls U (DOF order, body frame) go to the decoupler.
- **Anti-windup**: an integrator stops integrating in the direction that would deepen
  saturation — when its output is at ``output_limit``, or when the decoupler reported that it
  scaled the channel the integrator feeds (``channel_scale < 1``).

Everything here is a function of numbers: ``controller_step(state, setpoint, feedback, dt,
params) -> (state, ControlOutput)``; the state is a frozen dataclass a test can replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hexlink.config import AxisGains, ControlConfig
from hexlink.frames import (
    DOF_NAMES,
    GRAVITY_NED,
    euler_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_euler,
    quat_to_rotmat,
    quat_to_rotvec,
    wrap_pi,
)

TRANSLATION = (0, 1, 2)  # x, y, z (NED)
ROTATION = (3, 4, 5)  # pitch, roll, yaw


@dataclass(frozen=True)
class Setpoint:
    """Position NED (m) and attitude as Euler angles (rad): the ground station's demand."""

    position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    def as_dof(self) -> np.ndarray:
        """The setpoint as a 6-vector in DOF order (x, y, z, pitch, roll, yaw)."""
        x, y, z = self.position_ned_m
        return np.array([x, y, z, self.pitch_rad, self.roll_rad, self.yaw_rad])


@dataclass(frozen=True)
class Feedback:
    """The vehicle's state as the flight controller reports it."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    q: np.ndarray  # (w, x, y, z) body → NED
    rates_frd_rad_s: np.ndarray

    def as_dof(self) -> np.ndarray:
        """Measured pose as a DOF 6-vector (Euler angles in rad)."""
        roll, pitch, yaw = quat_to_euler(self.q)
        p = self.position_ned_m
        return np.array([p[0], p[1], p[2], pitch, roll, yaw])


@dataclass(frozen=True)
class ControlParams:
    """Everything the control law needs besides state: gains and the vehicle's mass and inertia."""

    gains: tuple[AxisGains, ...]  # DOF order
    ref_omega: np.ndarray  # rad/s, per DOF
    ref_accel_limit: np.ndarray  # m/s² or rad/s², per DOF
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (Ixx, Iyy, Izz)

    @classmethod
    def from_config(cls, control: ControlConfig, mass_kg: float, inertia_kg_m2) -> "ControlParams":
        gains = tuple(getattr(control, name) for name in DOF_NAMES)
        return cls(
            gains=gains,
            ref_omega=np.array([g.ref_omega_rad_s for g in gains]),
            ref_accel_limit=np.array([g.ref_accel_limit for g in gains]),
            mass_kg=mass_kg,
            inertia_kg_m2=np.asarray(inertia_kg_m2, dtype=float),
        )

    def with_gain(self, dof: int, **changes: float) -> "ControlParams":
        """A copy with one axis's gains changed (live tuning)."""
        gains = list(self.gains)
        gains[dof] = gains[dof].model_copy(update=changes)
        return replace(self, gains=tuple(gains))


@dataclass(frozen=True)
class ControllerState:
    """The controllers' memory: reference model and integrators, in DOF order."""

    ref_pos: np.ndarray  # reference position (m) / Euler angle (rad)
    ref_vel: np.ndarray  # its rate
    integral: np.ndarray  # ∫e dt per DOF


@dataclass(frozen=True)
class ControlOutput:
    u: np.ndarray  # virtual controls, DOF order, body frame (N, N·m)
    accel_cmd: np.ndarray  # per-DOF acceleration command (NED m/s² for x, y, z; body rad/s² for rotations)
    error: np.ndarray  # tracking error against the reference, DOF order
    ref_pos: np.ndarray
    ref_acc: np.ndarray


def initial_state(feedback: Feedback) -> ControllerState:
    """Reference at the current pose and at rest, integrators empty (nothing jumps)."""
    return ControllerState(ref_pos=feedback.as_dof(), ref_vel=np.zeros(6), integral=np.zeros(6))


def reference_step(ref_pos: np.ndarray, ref_vel: np.ndarray, target: np.ndarray, dt: float,
                   omega: np.ndarray, accel_limit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the critically damped reference model; returns (pos, vel, acc).

    Yaw (index 5) wraps: the reference takes the short way round to its target.
    """
    err = target - ref_pos
    err[5] = wrap_pi(err[5])
    acc = omega * omega * err - 2.0 * omega * ref_vel
    acc = np.clip(acc, -accel_limit, accel_limit)
    vel = ref_vel + acc * dt
    pos = ref_pos + vel * dt
    pos[5] = wrap_pi(pos[5])
    return pos, vel, acc


def euler_rates_to_body(roll: float, pitch: float, rates_euler: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) from ZYX Euler rates (φ̇, θ̇, ψ̇)."""
    droll, dpitch, dyaw = rates_euler
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return np.array([
        droll - dyaw * sp,
        dpitch * cr + dyaw * sr * cp,
        -dpitch * sr + dyaw * cr * cp,
    ])


def _pid(gains: AxisGains, err: float, derr: float, integral: float, ff: float, dt: float,
         freeze: bool) -> tuple[float, float]:
    """One PID axis with conditional integration; returns (output, new integral)."""
    out_unsat = ff + gains.kp * err + gains.ki * integral + gains.kd * derr
    limit = gains.output_limit
    saturated_high = out_unsat > limit and err > 0
    saturated_low = out_unsat < -limit and err < 0
    if not (freeze or saturated_high or saturated_low) and gains.ki > 0:
        integral += err * dt
        bound = gains.integral_limit / gains.ki
        integral = min(bound, max(-bound, integral))
    out = ff + gains.kp * err + gains.ki * integral + gains.kd * derr
    return min(limit, max(-limit, out)), integral


def controller_step(state: ControllerState, setpoint: Setpoint, fb: Feedback, dt: float,
                    params: ControlParams, freeze: np.ndarray | None = None
                    ) -> tuple[ControllerState, ControlOutput]:
    """One control tick: setpoint + feedback → the six virtual controls U (body frame).

    ``freeze[j]`` true stops integrator j (the decoupler scaled that channel last tick).
    """
    if freeze is None:
        freeze = np.zeros(6, dtype=bool)
    ref_pos, ref_vel, ref_acc = reference_step(
        state.ref_pos.copy(), state.ref_vel, setpoint.as_dof(), dt, params.ref_omega, params.ref_accel_limit
    )
    R = quat_to_rotmat(fb.q)
    integral = state.integral.copy()
    accel = np.zeros(6)
    error = np.zeros(6)

    # --- translation, NED ---
    freeze_translation = bool(freeze[0] or freeze[1] or freeze[2])
    for j in TRANSLATION:
        e = ref_pos[j] - fb.position_ned_m[j]
        de = ref_vel[j] - fb.velocity_ned_m_s[j]
        accel[j], integral[j] = _pid(params.gains[j], e, de, integral[j], ref_acc[j], dt, freeze_translation)
        error[j] = e
    force_ned = params.mass_kg * (accel[:3] - GRAVITY_NED)
    force_frd = R.T @ force_ned

    # --- rotation, body FRD ---
    pitch_ref, roll_ref, yaw_ref = ref_pos[3], ref_pos[4], ref_pos[5]
    q_ref = euler_to_quat(roll_ref, pitch_ref, yaw_ref)
    q_err = quat_multiply(quat_conjugate(fb.q), q_ref)
    e_body = quat_to_rotvec(q_err)  # (roll, pitch, yaw) axes = body x, y, z
    # reference body rates and accelerations, expressed in the current body frame
    euler_rates = np.array([ref_vel[4], ref_vel[3], ref_vel[5]])
    euler_accs = np.array([ref_acc[4], ref_acc[3], ref_acc[5]])
    R_err = quat_to_rotmat(q_err)
    w_ref = R_err @ euler_rates_to_body(roll_ref, pitch_ref, euler_rates)
    a_ref = R_err @ euler_rates_to_body(roll_ref, pitch_ref, euler_accs)
    w = fb.rates_frd_rad_s
    alpha = np.zeros(3)
    for j, axis in ((3, 1), (4, 0), (5, 2)):  # pitch → body y, roll → body x, yaw → body z
        e = e_body[axis]
        de = w_ref[axis] - w[axis]
        alpha[axis], integral[j] = _pid(params.gains[j], e, de, integral[j], a_ref[axis], dt, bool(freeze[j]))
        accel[j] = alpha[axis]
        error[j] = e
    J = params.inertia_kg_m2
    moment_frd = J * alpha + np.cross(w, J * w)

    u = np.array([force_frd[0], force_frd[1], force_frd[2], moment_frd[1], moment_frd[0], moment_frd[2]])
    new_state = ControllerState(ref_pos=ref_pos, ref_vel=ref_vel, integral=integral)
    return new_state, ControlOutput(u=u, accel_cmd=accel, error=error, ref_pos=ref_pos, ref_acc=ref_acc)


def hover_wrench(mass_kg: float, q: np.ndarray) -> np.ndarray:
    """Virtual controls that hold the vehicle still at attitude q (gravity only)."""
    f = quat_to_rotmat(q).T @ (-mass_kg * GRAVITY_NED)
    return np.array([f[0], f[1], f[2], 0.0, 0.0, 0.0])
