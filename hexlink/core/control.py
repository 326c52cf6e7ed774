"""The six single-axis controllers of claim 2 and the frame handling around them (pure).

Each DOF j (x, y, z, pitch, roll, yaw) has its own PID with the derivative on the measured
velocity or rate, tracking a smoothed reference of its setpoint:

- **Reference model.** A setpoint step is not fed to the PIDs raw: each DOF's reference
  follows its setpoint with the time-optimal, jerk-limited profile of
  :mod:`hexlink.core.reference` (per-direction acceleration, jerk and velocity limits, by
  default derived from the airframe: :mod:`hexlink.core.limits`), replanned every tick, and
  the PIDs track the reference's position, velocity and acceleration (feed-forward). The step
  response is then set by the reference (no overshoot, as fast as the limits allow) and the
  feedback only corrects errors, so the integral term rejects disturbances without winding up
  on steps. Pitch and roll targets are first clamped to the per-direction tilt limits.
- **Translation** (x, y, z) acts in NED: a_j = a_ref + kp·e + ki·∫e + kd·(v_ref − v), bounded
  by ``output_limit``. The force demand F_ned = m·s·(a − g) (gravity compensation: the patent's
  base speed; s the hover-thrust scale of :mod:`hexlink.core.hover_estimator`, 1 when the
  config's mass and k1 are right) is rotated into the body frame with the current attitude,
  so tilted hover and level flight use one law. When s moves, the z integrator is shifted so
  the force stays continuous (the integrator hands what the scale now explains over to it,
  toward zero and never past it).
- **Rotation** (pitch, roll, yaw): the attitude error is the rotation vector of
  q⁻¹ ⊗ q_ref in body FRD (valid for any tilt, shortest way round); its y, x and z components
  are the pitch, roll and yaw errors. α_j = α_ref + kp·e + ki·∫e + kd·(ω_ref − ω), and the
  moment demand is J·α + ω × Jω.
- **Motor lag** (``lead_s`` = the motors' time constant τ, or 0): the feed-forward is
  a_ref + τ·jerk_ref (a first-order lag inverted, exact for the reference's piecewise-constant
  jerk), and the body force is taken τ ahead on the current body rate, f − τ·ω × f, because the
  rotors deliver it when the body has turned by ω·τ. Without them the 0.2 s attitude steps
  overshoot 20 % and a 10° tilt moves the position 1–3 cm.
- **Disturbance observer** (rotation, ``dob_time_constant_s`` > 0): the body's measured
  angular acceleration against the commanded one through the motor lag; the difference
  (a weak rotor's moment, wrong inertia or k1), low-passed, is subtracted from the next
  command (:class:`RotationObserver`). The PIDs alone reject a step moment with an error of
  about d/kp (8° for a rotor at 70 %: the integrator takes a second); the observer takes tens
  of milliseconds.
- **Motor time constant** (``tau_memory_s`` > 0): fitted in flight from the commands and the
  measured rates and velocities (:class:`RotationObserver`); τ̂ replaces the configured τ in
  the leads, the observer and — when the motors are slower than configured — the reference
  jerk. A motor twice as slow as configured otherwise makes the rotation steps overshoot 10–20 %.
- The six virtual controls U (DOF order, body frame) go to the decoupler.
- **Hover-thrust scale** s: estimated each tick (:func:`hexlink.core.hover_estimator.step`),
  held while the decoupler saturates; reported as ``ControlOutput.hover_thrust_scale``. The
  translation references' accelerations are divided by s while they move (a heavier or weaker
  vehicle has less to spare).
- **Anti-windup**: an integrator stops integrating in the direction that would deepen
  saturation — when its output is at ``output_limit``, or when the decoupler reported that it
  scaled the channel the integrator feeds (``channel_scale < 1``) — and while its own
  reference moves (the error then is mostly tracking lag, which the integrator would carry
  past the stop as overshoot; steady disturbances are integrated once the reference rests).

Everything here is a function of numbers: ``controller_step(state, setpoint, feedback, dt,
params) -> (state, ControlOutput)``; the state is a frozen dataclass a test can replay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from hexlink.core import hover_estimator
from hexlink.core.frames import (
    GRAVITY_M_S2,
    GRAVITY_NED,
    quat_to_euler,
    quat_to_rotmat,
)
from hexlink.core.hover_estimator import HoverEstimate, HoverEstimatorParams
from hexlink.core.reference import AxisLimits
from hexlink.core.reference import reference_step as reference_axis_step

TRANSLATION = (0, 1, 2)  # x, y, z (NED)
#: The motor-lag fit scatters by ±10 % on a nominal flight; the reference jerk is lowered only
#: for a τ̂ above this factor times the configured τ (and then by τ·factor/τ̂).
TAU_JERK_TOLERANCE = 1.15
#: The motor-lag fit's low-pass F = 1/(T s + 1)⁴ has T = this × the configured τ: slower
#: filters make the forward-Euler-like state updates more exact (at T = τ the fit reads τ ~10 %
#: high), faster ones follow the steps better; 2 reads a 0.03–0.09 s lag within 4 %.
FIT_FILTER_TIME_CONSTANTS = 2.0
#: A channel enters the fit after this many filter time constants of being usable (airborne,
#: not saturated): the fourth-order filter's memory of the ground or a saturation is gone then.
FIT_SETTLE_FILTER_CONSTANTS = 10.0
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


class Feedback(NamedTuple):
    """The vehicle's state as the flight controller reports it.

    The per-tick records (this, ControllerState, ControlOutput, and flight's FlightState and
    TickResult) are NamedTuples rather than frozen dataclasses: as immutable, and built in a
    fraction of the time (a frozen dataclass's __init__ sets each field through
    object.__setattr__, about 1 µs per record and five records per tick).

    Vectors are any sequences of floats; the daemon passes tuples (indexing a tuple of
    Python floats is much cheaper than a small numpy array on the hot path).
    """

    time_s: float
    position_ned_m: Sequence[float]
    velocity_ned_m_s: Sequence[float]
    q: Sequence[float]  # (w, x, y, z) body → NED, unit
    rates_frd_rad_s: Sequence[float]
    #: the rates' measured noise, per-axis σ (rad/s; hexlink.core.noise), 0 = unknown: the
    #: disturbance observer's filter is slowed per axis so the noise it differentiates stays a
    #: small part of that axis's authority (:func:`_observer_gain`)
    rate_noise_rad_s: float = 0.0

    def as_dof(self) -> np.ndarray:
        """Measured pose as a DOF 6-vector (Euler angles in rad)."""
        roll, pitch, yaw = quat_to_euler(self.q)
        p = self.position_ned_m
        return np.array([p[0], p[1], p[2], pitch, roll, yaw])


@dataclass(frozen=True)
class Gains:
    """One single-axis PID (claim 2): translation on NED acceleration (kp 1/s², ki 1/s³, kd 1/s;
    limits m/s²), rotation on the attitude error (kp 1/s², ki 1/s³, kd 1/s; limits rad/s²)."""

    kp: float
    ki: float
    kd: float
    integral_limit: float  # bound on ki·∫e
    output_limit: float


#: No tilt limit (rad): nose up, nose down, roll right, roll left.
NO_TILT_LIMIT = (math.inf, math.inf, math.inf, math.inf)


@dataclass(frozen=True)
class ControlParams:
    """Everything the control law needs besides state: gains, reference limits, tilt limits,
    the hover-thrust estimator's tuning and the vehicle's mass and inertia.

    Built from the config by :func:`hexlink.config.build.control_params`.
    """

    gains: tuple[Gains, ...]  # DOF order
    limits: tuple[AxisLimits, ...]  # DOF order
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # (Ixx, Iyy, Izz)
    #: largest pitch/roll targets (rad, magnitudes): nose up, nose down, roll right, roll left
    tilt_limits_rad: tuple[float, float, float, float] = NO_TILT_LIMIT
    hover: HoverEstimatorParams = HoverEstimatorParams(enabled=False)  # noqa: RUF009 (immutable)
    #: motor-lag lead of the feed-forward (s): a_ff = a_ref + lead_s · jerk_ref (0 = none)
    lead_s: float = 0.0
    #: rotation disturbance observer (:class:`RotationObserver`): its filter time constant (s,
    #: 0 = off), the motor time constant its model of the command's lag uses (s) and the bound
    #: on each axis's estimate (rad/s²)
    dob_time_constant_s: float = 0.0
    dob_motor_time_constant_s: float = 0.0
    dob_limit_rad_s2: float = 50.0
    #: motor-lag estimate (:class:`RotationObserver`): memory of its fit (s, 0 = off, keep the
    #: configured τ) and the weight of its prior (the configured τ), (rad/s²)²
    tau_memory_s: float = 0.0
    tau_prior_weight: float = 20.0
    #: reference governor (:func:`governor_scale`): memory of the leaky saturation history (s,
    #: 0 = off), the history above which the references back off, and the lowest factor
    governor_time_s: float = 0.0
    governor_threshold: float = 0.5
    governor_floor: float = 0.3
    #: the lowest factor the governor applies to the tilt limits (the tilt a user asked for)
    governor_tilt_floor: float = 0.7
    #: tilt yield (:func:`tilt_yield_step`): the position error (m, 0 = off) beyond which, while
    #: the decoupler scales the translation, the tilt asked for gives way, and the time (s) it
    #: takes to give way from all of it to none
    tilt_yield_m: float = 0.0
    tilt_yield_s: float = 1.0
    #: the loop's delay (s): the feedback's age when it arrives plus the time a command takes to
    #: reach the rotors (before their lag); > 0: the rotation state is predicted over it and the
    #: observer and the motor-lag fit compare the measurement with the command that drove it
    #: (:class:`RotationObserver`)
    loop_delay_s: float = 0.0
    #: Derived once (also after :meth:`with_gain`, which goes through ``__init__``): per DOF
    #: the plain floats the tick needs, so the hot path does no attribute lookups and no numpy
    #: scalar arithmetic. See :class:`_Axis`.
    axes: tuple[_Axis, ...] = field(init=False, repr=False, compare=False)
    inertia: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    mass: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.gains) != 6 or len(self.limits) != 6:
            raise ValueError("ControlParams needs six gains and six limits (DOF order)")
        axes = tuple(
            _Axis(
                float(g.kp),
                float(g.ki),
                float(g.kd),
                float(g.output_limit),
                float(g.integral_limit) / float(g.ki) if g.ki > 0 else math.inf,
            )
            for g in self.gains
        )
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "limits", tuple(AxisLimits(*(float(c) for c in lim)) for lim in self.limits))
        object.__setattr__(
            self, "inertia", tuple(float(c) for c in np.asarray(self.inertia_kg_m2, dtype=float).tolist())
        )
        object.__setattr__(self, "mass", float(self.mass_kg))

    def with_gain(self, dof: int, **changes: float) -> ControlParams:
        """A copy with one axis's gains changed (live tuning)."""
        gains = list(self.gains)
        gains[dof] = replace(gains[dof], **changes)
        return replace(self, gains=tuple(gains))


class _Axis(NamedTuple):
    """One DOF's constants as floats. ``integral_bound`` = integral_limit / ki (∞ if ki = 0)."""

    kp: float
    ki: float
    kd: float
    output_limit: float
    integral_bound: float


class RotationObserver(NamedTuple):
    """Memory of the rotation disturbance observer and of the motor-lag estimate; body axes
    (x = roll, y = pitch, z = yaw).

    **Disturbance.** The plant answers the commanded angular acceleration α_cmd (the tick asks
    the moment J·α_cmd + ω × Jω) through the motors' first-order lag; whatever else accelerates
    the body (a weak rotor, a wrong inertia or k1, a gust's moment) is the disturbance d:
    ω̇ = lag(α_cmd) + d. Per tick: ω̇ measured from successive body rates, minus the lag model's
    mean over the same interval, low-passed (``dob_time_constant_s``) → d̂; the command becomes
    α_pid − d̂. Held per axis while the decoupler scales that channel (an asked moment that was
    not delivered is not a disturbance); bounded by ``dob_limit_rad_s2``.

    **Motor lag.** A first-order lag τ between a command u and the acceleration it produces,
    ẍ... written for a measured rate or velocity w: τ·ẅ + ẇ = g·u + d. Both sides through the
    same fourth-order low-pass F = 1/(T s + 1)⁴ (a state-variable filter, T = 2× the configured τ;
    it gives sF, s²F and s³F of its input from its states, without differentiating noise), and once more
    differentiated so a steady d drops out: s²F[w] = τ·(−s³F[w]) + g·sF[u]. The regressor
    −s³F[w] carries the measurement noise, which would pull a plain least-squares τ toward 0, so
    the fit uses the command's −s²F[u] as its instrument (instrumental variables). Six channels
    feed one fit of τ (the motors are the same for all) with one gain g for the three
    forces (NED velocity against the asked specific force s·(a_cmd − g), only when airborne)
    and one for the three moments (body rates against α_cmd); channels the decoupler scaled
    are left out. The sums forget with ``tau_memory_s`` and a prior (the configured τ, gains 1)
    of weight ``tau_prior_weight`` keeps the fit there until the commands change (take-off,
    steps): a steady hover teaches nothing. The sampled command acts half a tick late (zero-order
    hold), which the fit sees as τ + dt/2; that is taken off. τ̂ bounded to [½, 4]× the
    configured τ replaces it in the feed-forward lead, the force lead, this observer's model
    and the reference jerk (the jerk the motors can follow scales with 1/τ).

    **Delay** (``loop_delay_s`` = D > 0, N = round(D/dt) ticks: the feedback's age plus the
    actuation delay). The sample of tick k shows the body as it was when the command of tick
    k − 1 − N began to act, so the lag model, the observer and the fit are driven by that
    command (``history[0]``), not the latest: a late measurement is then not read as a slow
    motor (on tilted-hex with 12 ms of feedback delay the fit read τ 43 ms for 30 and the pitch
    step overshot 29 %). And the rotation controller acts on the body as it will be when this
    tick's command reaches the rotors: from the measured rates and attitude, the commands
    already sent (``history[1:]``, N of them) are run through the lag model and integrated over
    the N ticks (:func:`_predict_rotation`) — a model-based predictor (Smith). d̂ is left out of
    the prediction (it is differentiated rate noise; the commands already carry −d̂).
    """

    rates: tuple[float, float, float] | None  # last sample's body rates (rad/s); None before the first
    lag: tuple[float, float, float]  # lag model of α_cmd at the last sample (rad/s²)
    command: tuple[float, float, float]  # α_cmd sent after the last sample, u_{k−1} (rad/s²)
    estimate: tuple[float, float, float]  # d̂ (rad/s²)
    # motor-lag fit, six channels (NED x, y, z velocity; body x, y, z rates):
    force_command: tuple[float, float, float] = (0.0, 0.0, 0.0)  # s·(a_cmd − g) sent last tick (m/s²)
    #: per channel the filter states (w₁ … w₄, u₁ … u₄); None until the first sample
    filters: tuple | None = None
    #: forgotten sums Σz·x, Σz·t, Σz·r, Σt·x, Σt², Σr·x, Σr², Σz·y, Σt·y, Σr·y with x = −s³F[w],
    #: y = s²F[w], z = −s²F[u], t = sF[u] on force channels (0 on moment channels), r = sF[u] on
    #: moment channels
    sums: tuple[float, ...] = (0.0,) * 10
    tau_s: float | None = None  # τ̂ (s); None: the configured τ
    #: per channel, how long it has been usable without a break (s): it enters the sums only
    #: after FIT_SETTLE_FILTER_CONSTANTS filter time constants, once the filters have forgotten
    #: what the ground or a saturation did to it
    usable_s: tuple[float, ...] = (0.0,) * 6
    #: with a loop delay of N ticks: the last N + 1 commands, oldest first, each (α_cmd body,
    #: force command NED); empty without delay (then ``command``/``force_command`` are the last)
    history: tuple = ()


OBSERVER_AT_REST = RotationObserver(None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


class ControllerState(NamedTuple):
    """The controllers' memory: reference (position, velocity, acceleration) and integrators,
    DOF order (6 floats each), the hover-thrust estimate and the rotation disturbance observer."""

    ref_pos: Sequence[float]  # reference position (m) / Euler angle (rad)
    ref_vel: Sequence[float]  # its rate
    integral: Sequence[float]  # ∫e dt per DOF
    ref_acc: Sequence[float] = (0.0,) * 6  # its acceleration
    hover: HoverEstimate = hover_estimator.initial(0.0, 0.0)  # noqa: RUF009 (immutable)
    observer: RotationObserver = OBSERVER_AT_REST
    #: the reference governor's leaky saturation history h ∈ [0, 1] (:func:`governor_scale`)
    saturation_history: float = 0.0
    #: the share of the asked tilt the tilt limits let through, y ∈ [0, 1] (:func:`tilt_yield_step`)
    tilt_yield: float = 1.0
    #: the lean (pitch, roll; rad) that would make the collective give last tick's horizontal
    #: acceleration command, as a multirotor flies: what a yielded tilt gives way to
    lean_rad: tuple[float, float] = (0.0, 0.0)


class ControlOutput(NamedTuple):
    """One tick's result; every field but the last is a tuple of 6 floats in DOF order."""

    u: tuple[float, ...]  # virtual controls, DOF order, body frame (N, N·m)
    accel_cmd: tuple[float, ...]  # per-DOF acceleration command (NED m/s² for x, y, z; body rad/s² for rotations)
    error: tuple[float, ...]  # tracking error against the reference, DOF order
    ref_pos: tuple[float, ...]
    ref_acc: tuple[float, ...]
    ref_vel: tuple[float, ...] = (0.0,) * 6
    #: the hover-thrust (collective) scale s in use: 1 = config mass and k1 right, 1.2 = the
    #: vehicle needs 20 % more collective thrust than the config predicts (log and report it)
    hover_thrust_scale: float = 1.0
    #: the rotation disturbance observer's estimate d̂, body (x, y, z) = (roll, pitch, yaw) axes, rad/s²
    disturbance_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the reference governor's factor g on the reference accelerations, jerks and tilt limits
    #: (1 = the configured limits; lower while the decoupler keeps saturating)
    reference_scale: float = 1.0
    #: the tilt yield this tick (:func:`tilt_yield_step`): the share of the asked pitch and roll
    #: (within the tilt limits) the reference is given; 1 = all of it
    tilt_scale: float = 1.0


def initial_state(feedback: Feedback, hover_thrust_scale: float = 1.0) -> ControllerState:
    """Reference at the current pose and at rest, integrators empty (nothing jumps); the
    hover-thrust estimate starts at ``hover_thrust_scale`` (pass the last flight's to keep it)."""
    return ControllerState(
        ref_pos=tuple(feedback.as_dof().tolist()),
        ref_vel=(0.0,) * 6,
        integral=(0.0,) * 6,
        ref_acc=(0.0,) * 6,
        hover=hover_estimator.initial(
            float(feedback.position_ned_m[2]), float(feedback.velocity_ned_m_s[2]), hover_thrust_scale
        ),
    )


def governor_scale(history: float, params: ControlParams) -> float:
    """The reference governor's factor g ∈ [``governor_floor``, 1] from the saturation history h.

    h is the fraction of recent ticks (leaky, memory ``governor_time_s``) on which the decoupler
    had to scale some channel. Up to ``governor_threshold`` the references keep their limits
    (a saturated tick now and then is what accel_margin is for); above it g falls linearly to
    the floor at h = 1: g = 1 − (1 − floor)·(h − h₀)/(1 − h₀). It multiplies every DOF's
    reference acceleration and jerk and the four tilt limits, so steps ask less, a tilted hover
    asks for less tilt (the tilt the noise leaves room for) and the lateral channels get back
    the rotors' room. When the saturation stops, h decays and the limits come back."""
    h0 = params.governor_threshold
    if params.governor_time_s <= 0.0 or history <= h0:
        return 1.0
    floor = params.governor_floor
    g = 1.0 - (1.0 - floor) * (history - h0) / (1.0 - h0)
    return g if g > floor else floor


#: the tilt yield comes back over this long (s) once the horizontal position is within half of
#: ``tilt_yield_m``, or within it and closing: slower than it gives way, so it settles instead of
#: cycling
TILT_RECOVER_S = 4.0


#: the position error must also be growing at least this fast (m/s) for the tilt to yield: a
#: vehicle held off its reference but not moving away is not being lost
TILT_YIELD_SPEED_M_S = 0.05


def tilt_yield_step(
    y: float, pos_error_m: float, error_rate_m_s: float, translation_scaled: bool, dt: float, params
) -> float:
    """One tick of the tilt yield y ∈ [0, 1], the share of the asked pitch and roll (within the
    tilt limits) given to the reference.

    A fully-actuated vehicle holds a tilt with lateral rotor force; when the rotors cannot give
    that force and the position too (a weak rotor, k1 below the config's, a steady side load),
    the prioritized decoupler scales the translation and the vehicle drifts off while it holds the
    tilt, however small the governor makes the demands (its tilt factor stops at
    ``governor_tilt_floor``: a tilted hover the airframe can hold must not be cut). So the tilt is
    the wish that yields, and the position the constraint: while the translation is scaled and the
    horizontal position is more than ``tilt_yield_m`` from its reference and moving away from it (faster
    than :data:`TILT_YIELD_SPEED_M_S`), y falls at 1/``tilt_yield_s`` per
    second, down to 0, and the attitude target is y × the asked tilt + (1 − y) × the lean that
    makes the collective give the translation's horizontal acceleration (``lean_rad``, as a
    multirotor flies); once the error is back within half of ``tilt_yield_m``, or within it and
    closing (saturated or not: a tilt the rotors can nearly hold is found again), it rises at
    1/:data:`TILT_RECOVER_S`. Measured on the TUM scenarios (patent-hex, roll
    10° with k1 −50 % or a 15 % side load): without it the vehicle flew 23–94 m away; yielding to
    level it came back after 0.75–1.5 m, yielding to the lean after 0.50–0.69 m."""
    e0 = params.tilt_yield_m
    if e0 <= 0.0 or dt <= 0.0:
        return y
    if translation_scaled and pos_error_m > e0 and error_rate_m_s > TILT_YIELD_SPEED_M_S:
        y -= dt / params.tilt_yield_s
        return y if y > 0.0 else 0.0
    if y < 1.0 and (pos_error_m < 0.5 * e0 or (pos_error_m < e0 and error_rate_m_s <= 0.0)):
        y += dt / TILT_RECOVER_S
        return y if y < 1.0 else 1.0
    return y


def reference_step(
    ref_pos, ref_vel, ref_acc, target, dt: float, limits: Sequence[AxisLimits]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of all six references (:func:`hexlink.core.reference.reference_step`; yaw,
    index 5, wraps); returns (pos, vel, acc) arrays."""
    out = [
        reference_axis_step(
            float(ref_pos[j]), float(ref_vel[j]), float(ref_acc[j]), float(target[j]), dt, limits[j], j == 5
        )[:3]
        for j in range(6)
    ]
    pos, vel, acc = (np.array(c) for c in zip(*out))
    return pos, vel, acc


def euler_rates_to_body(roll: float, pitch: float, rates_euler) -> tuple[float, float, float]:
    """Body rates (p, q, r) from ZYX Euler rates (φ̇, θ̇, ψ̇)."""
    droll, dpitch, dyaw = rates_euler
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (
        droll - dyaw * sp,
        dpitch * cr + dyaw * sr * cp,
        -dpitch * sr + dyaw * cr * cp,
    )


def _pid(
    axis: _Axis, err: float, derr: float, integral: float, ff: float, dt: float, freeze: bool
) -> tuple[float, float]:
    """One PID axis with conditional integration; returns (output, new integral)."""
    kp, ki, kd, limit = axis.kp, axis.ki, axis.kd, axis.output_limit
    out_unsat = ff + kp * err + ki * integral + kd * derr
    # integrate only if that does not push further into saturation (or the decoupler's)
    saturated_high = out_unsat > limit and err > 0
    saturated_low = out_unsat < -limit and err < 0
    if not (freeze or saturated_high or saturated_low) and ki > 0:
        integral += err * dt
        bound = axis.integral_bound
        # clamps written as comparisons, not min(max()): two builtin calls per clamp add up
        # to µs per tick; the result is the same, NaN included (it goes to the lower bound)
        integral = integral if -bound <= integral <= bound else (bound if integral > bound else -bound)
    out = ff + kp * err + ki * integral + kd * derr
    out = out if -limit <= out <= limit else (limit if out > limit else -limit)
    return out, integral


def controller_step(
    state: ControllerState, setpoint: Setpoint, fb: Feedback, dt: float, params: ControlParams, freeze=None
) -> tuple[ControllerState, ControlOutput]:
    """One control tick: setpoint + feedback → the six virtual controls U (body frame).

    ``freeze[j]`` true stops integrator j (the decoupler scaled that channel last tick).
    ``dt`` (s) not > 0 (the same sample again, a clock that went back, NaN): no time passes —
    the references hold, nothing integrates or estimates; the output is computed from the
    state as it is.

    Written out on Python floats with :mod:`math`: on 3- and 6-vectors each numpy call costs
    about a microsecond, more than the arithmetic it does, and this runs once per feedback
    datagram (up to 1 kHz). ``tests/test_control.py`` keeps a straightforward numpy version
    of the same law and checks that both agree to 1e-12.
    """
    still = not dt > 0.0  # also NaN
    if still:
        dt = 0.0
        freeze = (True,) * 6
    elif freeze is None:
        freeze = (False,) * 6
    elif type(freeze) is np.ndarray:
        freeze = freeze.tolist()  # numpy bools are slow to index and test
    ax = params.axes
    lims = params.limits
    rp, rv, ra, ig = state.ref_pos, state.ref_vel, state.ref_acc, state.integral
    sp_x, sp_y, sp_z = setpoint.position_ned_m
    nose_up, nose_down, roll_right, roll_left = params.tilt_limits_rad
    # reference governor: the leaky history of saturated ticks backs the references off
    history = state.saturation_history
    if params.governor_time_s > 0.0 and not still:
        sat = 1.0 if (freeze[0] or freeze[1] or freeze[2] or freeze[3] or freeze[4] or freeze[5]) else 0.0
        history += (sat - history) * dt / (params.governor_time_s + dt)
    g = governor_scale(history, params)
    gt = 1.0
    if g != 1.0:
        gt = g if g > params.governor_tilt_floor else params.governor_tilt_floor
    tilt_yield = state.tilt_yield
    if params.tilt_yield_m > 0.0 and not still:
        p_now, v_now = fb.position_ned_m, fb.velocity_ned_m_s
        rv_ = state.ref_vel
        # the horizontal error only: a tilt or a lean trades lateral force, never vertical (a
        # heavy vehicle lagging its take-off is not helped by leaning: campaign run 805, 20 ms
        # late, slow motors, tipped over at 4.9 s when its climb lag counted)
        ex, ey = p_now[0] - rp[0], p_now[1] - rp[1]
        e_norm = math.sqrt(ex * ex + ey * ey)
        # d|e|/dt: the velocity error along the error
        e_rate = (ex * (v_now[0] - rv_[0]) + ey * (v_now[1] - rv_[1])) / e_norm if e_norm > 0.0 else 0.0
        tilt_yield = tilt_yield_step(
            tilt_yield,
            e_norm,
            e_rate,
            bool(freeze[0] or freeze[1] or freeze[2]),
            dt,
            params,
        )
    if gt != 1.0:
        nose_up, nose_down, roll_right, roll_left = nose_up * gt, nose_down * gt, roll_right * gt, roll_left * gt
    pitch_t, roll_t = setpoint.pitch_rad, setpoint.roll_rad
    pitch_t = pitch_t if -nose_down <= pitch_t <= nose_up else (nose_up if pitch_t > nose_up else -nose_down)
    roll_t = roll_t if -roll_left <= roll_t <= roll_right else (roll_right if roll_t > roll_right else -roll_left)
    if tilt_yield != 1.0:
        # the share y of the (limited) asked tilt, and 1 − y of the lean that makes the collective
        # push where the translation asks (within the same limits): a vehicle whose rotors cannot
        # push sideways enough flies as a multirotor does until they can
        lp, lr = state.lean_rad
        lp = lp if -nose_down <= lp <= nose_up else (nose_up if lp > nose_up else -nose_down)
        lr = lr if -roll_left <= lr <= roll_right else (roll_right if lr > roll_right else -roll_left)
        # never more lean than the tilt asked: a level demand stays level (a saturated lateral
        # step must not cost altitude, tests/integration/test_saturation.py: 11-18 cm with an
        # unbounded lean), a tilted one may swap its tilt for a lean as large
        asked = math.sqrt(pitch_t * pitch_t + roll_t * roll_t)
        mag = math.sqrt(lp * lp + lr * lr)
        if mag > asked:
            c = asked / mag
            lp, lr = lp * c, lr * c
        k = 1.0 - tilt_yield
        pitch_t, roll_t = pitch_t * tilt_yield + lp * k, roll_t * tilt_yield + lr * k
    targets = (sp_x, sp_y, sp_z, pitch_t, roll_t, setpoint.yaw_rad)

    # --- time-optimal reference, per DOF (yaw wraps); at rest on target it returns at once ---
    ref_pos = [0.0] * 6
    ref_vel = [0.0] * 6
    ref_acc = [0.0] * 6
    ff = [0.0] * 6  # feed-forward: a_ref + τ·jerk_ref, the first-order motor lag inverted
    lead = params.lead_s
    tau_hat = state.observer.tau_s
    # slower motors than configured (τ̂ > τ): the lead follows τ̂ and the jerk the motors can
    # follow scales with τ/τ̂ (faster motors keep the configured jerk; within the fit's own
    # scatter, TAU_JERK_TOLERANCE, it is left alone)
    jerk_k = 1.0
    if tau_hat is not None and params.dob_motor_time_constant_s > 0.0:
        if lead:
            lead = tau_hat
        jerk_k = min(1.0, TAU_JERK_TOLERANCE * params.dob_motor_time_constant_s / tau_hat)
    s = state.hover.scale
    for j in range(6):
        if rv[j] == 0.0 and ra[j] == 0.0 and rp[j] == targets[j]:  # at rest on target: skip the call
            ref_pos[j] = rp[j]
            continue
        if still:  # no time passed: the reference stays where it is, its acceleration the feed-forward
            ref_pos[j], ref_vel[j], ref_acc[j] = rp[j], rv[j], ra[j]
            ff[j] = ra[j]
            continue
        lim = lims[j]
        # a vehicle needing s times the configured collective has about 1/s of the configured
        # acceleration to spare; the governor's g scales every DOF's acceleration and jerk
        ka = g / s if j < 3 else g
        if ka != 1.0 or jerk_k != 1.0:
            lim = AxisLimits(lim.accel_pos * ka, lim.accel_neg * ka, lim.jerk * ka * jerk_k, lim.velocity)
        ref_pos[j], ref_vel[j], ref_acc[j], jerk = reference_axis_step(rp[j], rv[j], ra[j], targets[j], dt, lim, j == 5)
        ff[j] = ref_acc[j] + lead * jerk

    qw, qx, qy, qz = fb.q
    integral = list(ig)
    accel = [0.0] * 6
    error = [0.0] * 6

    # --- translation, NED: one freeze for all three (they share the body force channels) ---
    pos, vel = fb.position_ned_m, fb.velocity_ned_m_s
    freeze_translation = bool(freeze[0] or freeze[1] or freeze[2])
    for j in range(3):
        e = ref_pos[j] - pos[j]
        accel[j], integral[j] = _pid(
            ax[j], e, ref_vel[j] - vel[j], integral[j], ff[j], dt, freeze_translation or ref_vel[j] != 0.0
        )
        error[j] = e
    # hover-thrust scale s: estimated from this sample, then F_ned = m s (a − g)
    hover = state.hover
    if params.hover.enabled and not still:
        s_old = hover.scale
        hover = hover_estimator.step(
            hover,
            accel[2],
            pos[2],
            vel[2],
            dt,
            params.hover,
            ref_pos[2],
            freeze[0] or freeze[1] or freeze[2] or freeze[3] or freeze[4] or freeze[5],
        )
        s = hover.scale
        if s != s_old and ax[2].ki > 0:
            # the z integrator hands over to s what s now explains (m s (a − g) stays
            # continuous), but only what it holds: it moves toward 0, never past it
            iz = integral[2]
            shifted = iz + GRAVITY_M_S2 * (s - s_old) / (s * ax[2].ki)
            if iz < 0.0:
                integral[2] = shifted if iz <= shifted <= 0.0 else (0.0 if shifted > 0.0 else iz)
            elif iz > 0.0:
                integral[2] = shifted if 0.0 <= shifted <= iz else (0.0 if shifted < 0.0 else iz)
    else:
        s = hover.scale
    # --- rotation observer (its lag model is the predictor's start), then the delay predictor ---
    w = fb.rates_frd_rad_s
    obs = state.observer
    n_delay = round(params.loop_delay_s / dt) if params.loop_delay_s > 0.0 and dt > 0.0 else 0
    observing = params.dob_time_constant_s > 0.0 or params.tau_memory_s > 0.0 or n_delay > 0
    if observing:
        # the ground holds position and attitude whatever the motors do: before the vehicle has
        # risen airborne_height_m above where the flight started the observer holds (it would
        # learn the ground's push as a disturbance and cancel the controller), and the fit only
        # ever uses samples taken that high; both use only channels the decoupler delivered
        airborne = pos[2] < hover.z0_m - params.hover.airborne_height_m
        on_ground = not (airborne or hover.airborne)
        held = (on_ground or bool(freeze[4]), on_ground or bool(freeze[3]), on_ground or bool(freeze[5]))
        lag3, est3 = _observe(obs, w, dt, params, held, fb.rate_noise_rad_s)
        if n_delay > 0 and obs.rates is not None and len(obs.history) > 1:
            # without d̂: it is the rates differentiated, and over a few ticks its noise would
            # double the rate noise the D term sees (patent-hex, 1°/s: the roll step moved y
            # 18 cm with it, 7 cm without); the commands already carry −d̂
            tau_p = obs.tau_s if obs.tau_s is not None else params.dob_motor_time_constant_s
            w, (qw, qx, qy, qz) = _predict_rotation(w, fb.q, lag3, (0.0, 0.0, 0.0), obs.history[1:], dt, tau_p)
    # F_ned = m s (a − g), gravity compensation; then into the body: F_frd = Rᵀ F_ned
    m = params.mass * s
    fn0, fn1, fn2 = m * accel[0], m * accel[1], m * (accel[2] - GRAVITY_M_S2)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotmat(qw, qx, qy, qz)
    f_x = r00 * fn0 + r10 * fn1 + r20 * fn2
    f_y = r01 * fn0 + r11 * fn1 + r21 * fn2
    f_z = r02 * fn0 + r12 * fn1 + r22 * fn2
    wx, wy, wz = w
    if lead:  # the force arrives a motor lag later, when the body has turned by ω·τ: f − τ ω × f
        f_x, f_y, f_z = (
            f_x - lead * (wy * f_z - wz * f_y),
            f_y - lead * (wz * f_x - wx * f_z),
            f_z - lead * (wx * f_y - wy * f_x),
        )

    # --- rotation, body FRD: error = rotation vector of q⁻¹ ⊗ q_ref ---
    pitch_ref, roll_ref, yaw_ref = ref_pos[3], ref_pos[4], ref_pos[5]
    hr, hp, hy = 0.5 * roll_ref, 0.5 * pitch_ref, 0.5 * yaw_ref
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    rw = cr * cp * cy + sr * sp * sy  # q_ref = euler_to_quat(roll_ref, pitch_ref, yaw_ref)
    rx = sr * cp * cy - cr * sp * sy
    ry = cr * sp * cy + sr * cp * sy
    rz = cr * cp * sy - sr * sp * cy
    # q_err = conj(q) ⊗ q_ref (Hamilton product with a = (qw, −qx, −qy, −qz))
    ew = qw * rw + qx * rx + qy * ry + qz * rz
    ex = qw * rx - qx * rw - qy * rz + qz * ry
    ey = qw * ry + qx * rz - qy * rw - qz * rx
    ez = qw * rz - qx * ry + qy * rx - qz * rw
    e_body = _rotvec(ew, ex, ey, ez)  # (roll, pitch, yaw) axes = body x, y, z
    # reference body rates and accelerations, expressed in the current body frame
    if ref_vel[3] or ref_vel[4] or ref_vel[5] or ff[3] or ff[4] or ff[5]:
        R_err = _rotmat(ew, ex, ey, ez)
        w_ref = _mat_vec(R_err, euler_rates_to_body(roll_ref, pitch_ref, (ref_vel[4], ref_vel[3], ref_vel[5])))
        a_ref = _mat_vec(R_err, euler_rates_to_body(roll_ref, pitch_ref, (ff[4], ff[3], ff[5])))
    else:  # rotation references at rest (hover): no reference rate or acceleration to rotate
        w_ref = a_ref = (0.0, 0.0, 0.0)
    alpha = [0.0, 0.0, 0.0]
    for j, axis in ((3, 1), (4, 0), (5, 2)):  # pitch → body y, roll → body x, yaw → body z
        e = e_body[axis]
        alpha[axis], integral[j] = _pid(
            ax[j], e, w_ref[axis] - w[axis], integral[j], a_ref[axis], dt, bool(freeze[j]) or ref_vel[j] != 0.0
        )
        error[j] = e
    if observing:
        filters, sums, tau_s, usable, force_cmd = obs.filters, obs.sums, obs.tau_s, obs.usable_s, obs.force_command
        m_rates = fb.rates_frd_rad_s  # the fit compares the measurement, not the prediction
        if params.tau_memory_s > 0.0 and params.dob_motor_time_constant_s > 0.0 and dt > 0.0:
            ok = airborne and not freeze_translation
            filters, sums, tau_s, usable = _fit_motor_lag(
                obs,
                (vel[0], vel[1], vel[2], m_rates[0], m_rates[1], m_rates[2]),
                (ok, ok, ok, airborne and not held[0], airborne and not held[1], airborne and not held[2]),
                dt,
                params,
            )
            force_cmd = (s * accel[0], s * accel[1], s * (accel[2] - GRAVITY_M_S2))
        d0, d1, d2 = est3
        alpha = [alpha[0] - d0, alpha[1] - d1, alpha[2] - d2]
        a_cmd = (alpha[0], alpha[1], alpha[2])
        if n_delay > 0:
            if not obs.history:  # the first delayed tick: as if this command had always been sent
                hist = ((a_cmd, force_cmd),) * (n_delay + 1)
            else:
                hist = (*obs.history, (a_cmd, force_cmd))[-(n_delay + 1) :]
        else:
            hist = obs.history if still else ()  # no time passed: keep it
        m0, m1, m2 = m_rates
        obs = RotationObserver((m0, m1, m2), lag3, a_cmd, est3, force_cmd, filters, sums, tau_s, usable, hist)
    accel[3], accel[4], accel[5] = alpha[1], alpha[0], alpha[2]
    # M = J α + ω × J ω (J diagonal)
    jx, jy, jz = params.inertia
    hx, hy_, hz = jx * wx, jy * wy, jz * wz
    m_x = jx * alpha[0] + (wy * hz - wz * hy_)
    m_y = jy * alpha[1] + (wz * hx - wx * hz)
    m_z = jz * alpha[2] + (wx * hy_ - wy * hx)

    ref_pos_t = tuple(ref_pos)
    ref_vel_t = tuple(ref_vel)
    ref_acc_t = tuple(ref_acc)
    lean = state.lean_rad
    if params.tilt_yield_m > 0.0:
        # nose down accelerates forward, right side down to the right (yaw: the reference's)
        cy, sy = math.cos(ref_pos[5]), math.sin(ref_pos[5])
        a_fwd = cy * accel[0] + sy * accel[1]
        a_right = -sy * accel[0] + cy * accel[1]
        lean = (-math.atan2(a_fwd, GRAVITY_M_S2), math.atan2(a_right, GRAVITY_M_S2))
    new_state = ControllerState(ref_pos_t, ref_vel_t, tuple(integral), ref_acc_t, hover, obs, history, tilt_yield, lean)
    return new_state, ControlOutput(
        (f_x, f_y, f_z, m_y, m_x, m_z),
        tuple(accel),
        tuple(error),
        ref_pos_t,
        ref_acc_t,
        ref_vel_t,
        s,
        obs.estimate,
        g,
        tilt_yield,
    )


#: the disturbance observer's estimate may carry differentiated rate noise of at most this
#: fraction of an axis's reference acceleration limit (σ of d̂): see :func:`_observer_gain`
DOB_NOISE_FRACTION = 0.1


def _observer_gain(k: float, sigma_w: float, dt: float, authority: float) -> float:
    """The observer's filter gain k (d̂ += k·(m − model − d̂), m = Δω/dt), lowered if need be so
    that white rate noise σ_w leaves σ(d̂) ≤ DOB_NOISE_FRACTION × ``authority`` (rad/s²).

    The filtered difference of white noise has variance σ_w²/dt² · Σ(Δh)², with h the filter's
    impulse response k(1 − k)ⁿ: Σ(Δh)² = k² + k⁴/(1 − (1 − k)²) = 2k²/(2 − k). So the bound is
    2k²/(2 − k) ≤ r², r = fraction·authority·dt/σ_w, i.e. k ≤ (√(r⁴ + 16r²) − r²)/4. Patent-hex's
    yaw (3.8 rad/s²) at 2°/s and 250 Hz: k 0.17 → 0.043 (T 20 → 90 ms); roll and pitch
    (64-73 rad/s²) are left alone."""
    if not (sigma_w > 0.0 and authority > 0.0):
        return k
    r = DOB_NOISE_FRACTION * authority * dt / sigma_w
    r2 = r * r
    # (√(r⁴ + 16r²) − r²)/4 written without the cancellation that makes it 0 for a large r
    # (no noise): 4r²/(√(r⁴ + 16r²) + r²)
    k_max = 4.0 * r2 / (math.sqrt(r2 * r2 + 16.0 * r2) + r2) if r2 < 1e100 else 2.0
    return k if k <= k_max else k_max


def _observe(
    obs: RotationObserver,
    rates,
    dt: float,
    params: ControlParams,
    hold: tuple[bool, bool, bool],
    rate_noise: float = 0.0,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """One update of the rotation disturbance observer from this sample's body rates (rad/s);
    ``hold`` per body axis (x, y, z). Returns the new (lag model, estimate); see
    :class:`RotationObserver`."""
    w0, w1, w2 = rates
    if obs.rates is None or dt <= 0.0:
        return obs.lag, obs.estimate
    tau0 = params.dob_motor_time_constant_s
    tau = obs.tau_s if obs.tau_s is not None else tau0
    # the lag model over the interval the last command drove, with that command held: its end
    # value, and its mean (what the rate difference measures)
    if tau > 0.0:
        decay = math.exp(-dt / tau)
        mean_w = tau / dt * (1.0 - decay)
    else:
        decay = mean_w = 0.0
    T = params.dob_time_constant_s
    k = dt / (T + dt) if T > 0.0 else 0.0
    ks = (k, k, k)
    if k and rate_noise > 0.0:  # body x, y, z = roll, pitch, yaw limits (DOF 4, 3, 5)
        lims = params.limits
        ks = tuple(_observer_gain(k, rate_noise, dt, min(lims[j].accel_pos, lims[j].accel_neg)) for j in (4, 3, 5))
    bound = params.dob_limit_rad_s2
    lag, est = [0.0] * 3, [0.0] * 3
    cmd = obs.history[0][0] if obs.history else obs.command  # the command that drove this interval
    for i, (w_now, w_prev) in enumerate(((w0, obs.rates[0]), (w1, obs.rates[1]), (w2, obs.rates[2]))):
        u, l0, d = cmd[i], obs.lag[i], obs.estimate[i]
        lag[i] = u + (l0 - u) * decay
        if k and not hold[i]:
            m = (w_now - w_prev) / dt
            d += (m - (u + (l0 - u) * mean_w) - d) * ks[i]
            d = d if -bound <= d <= bound else (bound if d > bound else -bound)
        est[i] = d
    return (lag[0], lag[1], lag[2]), (est[0], est[1], est[2])


def _predict_rotation(
    rates, q, lag3, est3, commands, dt: float, tau: float
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The body rates and attitude ``len(commands)`` ticks after the sample (``rates``, ``q``):
    each command (α_cmd body, rad/s², oldest first) held over one tick through the first-order
    motor lag τ from the lag state ``lag3``, plus the disturbance estimate ``est3``, integrated
    exactly for the rate and to second order for the angle (a body rotation vector, small over a
    few ticks). See :class:`RotationObserver`."""
    if tau > 0.0:
        decay = math.exp(-dt / tau)
        mean_w = tau / dt * (1.0 - decay)
    else:
        decay = mean_w = 0.0
    w = [rates[0], rates[1], rates[2]]
    a = [lag3[0], lag3[1], lag3[2]]
    th = [0.0, 0.0, 0.0]
    h2 = 0.5 * dt * dt
    for cmd, _force in commands:
        for i in range(3):
            u, a0 = cmd[i], a[i]
            acc = u + (a0 - u) * mean_w + est3[i]
            th[i] += dt * w[i] + h2 * acc
            w[i] += dt * acc
            a[i] = u + (a0 - u) * decay
    # q ⊗ exp(θ/2)
    tx, ty, tz = th
    ang = math.sqrt(tx * tx + ty * ty + tz * tz)
    qw, qx, qy, qz = q
    if ang > 1e-12:
        k = math.sin(0.5 * ang) / ang
        bw, bx, by, bz = math.cos(0.5 * ang), tx * k, ty * k, tz * k
        q = (
            qw * bw - qx * bx - qy * by - qz * bz,
            qw * bx + qx * bw + qy * bz - qz * by,
            qw * by - qx * bz + qy * bw + qz * bx,
            qw * bz + qx * by - qy * bx + qz * bw,
        )
    return (w[0], w[1], w[2]), q


def _fit_motor_lag(
    obs: RotationObserver, signals: Sequence[float], active: Sequence[bool], dt: float, params: ControlParams
) -> tuple[tuple, tuple, float | None, tuple]:
    """One step of the motor time-constant fit (:class:`RotationObserver`): ``signals`` this
    sample's NED velocity (m/s) and body rates (rad/s), driven by the commands stored in
    ``obs`` (the last tick's); ``active`` which channels enter the sums this tick. Returns the
    new (filters, sums, τ̂, usable_s)."""
    # the commands that drove the interval this sample ends (with a loop delay: N ticks older)
    u_last = obs.history[0][1] + obs.history[0][0] if obs.history else obs.force_command + obs.command
    tau0 = params.dob_motor_time_constant_s
    T = FIT_FILTER_TIME_CONSTANTS * tau0
    if obs.filters is None:  # start at rest on this sample: nothing jumps
        return tuple((w, w, w, w, u, u, u, u) for w, u in zip(signals, u_last)), obs.sums, obs.tau_s, obs.usable_s
    k = 1.0 - math.exp(-dt / T)
    iT, iT2, iT3 = 1.0 / T, 1.0 / (T * T), 1.0 / (T * T * T)
    f = math.exp(-dt / params.tau_memory_s)
    szx, szt, szr, stx, stt, srx, srr, szy, sty, sry = (c * f for c in obs.sums)
    filters = []
    usable = []
    settle = FIT_SETTLE_FILTER_CONSTANTS * T
    for i in range(6):
        w1, w2, w3, w4, u1, u2, u3, u4 = obs.filters[i]
        w, u = signals[i], u_last[i]
        w1 += (w - w1) * k
        w2 += (w1 - w2) * k
        w3 += (w2 - w3) * k
        w4 += (w3 - w4) * k
        u1 += (u - u1) * k
        u2 += (u1 - u2) * k
        u3 += (u2 - u3) * k
        u4 += (u3 - u4) * k
        filters.append((w1, w2, w3, w4, u1, u2, u3, u4))
        since = obs.usable_s[i] + dt if active[i] else 0.0
        usable.append(since)
        if since < settle:
            continue
        y = (w2 - 2.0 * w3 + w4) * iT2  # s²F[w]
        x = -(w1 - 3.0 * w2 + 3.0 * w3 - w4) * iT3  # −s³F[w]
        g = (u3 - u4) * iT  # sF[u]
        z = -(u2 - 2.0 * u3 + u4) * iT2  # −s²F[u]: the instrument for x (no measurement noise in it)
        szx += z * x
        szy += z * y
        if i < 3:
            szt += z * g
            stx += g * x
            stt += g * g
            sty += g * y
        else:
            szr += z * g
            srx += g * x
            srr += g * g
            sry += g * y
    sums = (szx, szt, szr, stx, stt, srx, srr, szy, sty, sry)
    # instrumental-variable normal equations Σζφᵀ·(τ, g_t, g_r) = Σζy, ζ = (z, t, r), φ = (x, t, r),
    # with the prior (τ0 + dt/2, 1, 1) of weight P; t and r never share a channel, so the
    # gains eliminate and τ comes in closed form
    P = params.tau_prior_weight
    Pt = P / (tau0 * tau0)
    a11, a22, a33 = szx + Pt, stt + P, srr + P
    r1, r2, r3 = szy + Pt * (tau0 + 0.5 * dt), sty + P, sry + P
    den = a11 - szt * stx / a22 - szr * srx / a33
    tau_s = obs.tau_s
    if den > 0.0:
        tau = (r1 - szt * r2 / a22 - szr * r3 / a33) / den - 0.5 * dt
        lo, hi = 0.5 * tau0, 4.0 * tau0
        tau_s = tau if lo <= tau <= hi else (hi if tau > hi else lo)
    return tuple(filters), sums, tau_s, tuple(usable)


def _rotmat(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """:func:`hexlink.frames.quat_to_rotmat` on floats, row-major (r00, r01, … r22)."""
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def _mat_vec(R: tuple[float, ...], v) -> tuple[float, float, float]:
    """R @ v for a row-major 3×3 from :func:`_rotmat`."""
    v0, v1, v2 = v
    return (R[0] * v0 + R[1] * v1 + R[2] * v2, R[3] * v0 + R[4] * v1 + R[5] * v2, R[6] * v0 + R[7] * v1 + R[8] * v2)


def _rotvec(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`hexlink.frames.quat_to_rotvec` on floats: normalised, w ≥ 0, shortest way round."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError("quaternion has zero or non-finite norm")
    if w < 0:
        n = -n
    w, x, y, z = w / n, x / n, y / n, z / n
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    k = 2.0 * math.atan2(s, w) / s
    return x * k, y * k, z * k


def hover_controls_at_attitude(mass_kg: float, q: np.ndarray) -> np.ndarray:
    """The virtual controls U (DOF order, body frame; N, N·m) that hold the vehicle still at
    attitude q (w, x, y, z; body → NED): the force Rᵀ(−m·g_NED) balancing gravity, zero moment."""
    f = quat_to_rotmat(q).T @ (-mass_kg * GRAVITY_NED)
    return np.array([f[0], f[1], f[2], 0.0, 0.0, 0.0])
