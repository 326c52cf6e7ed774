"""One control tick in flight, and the open-loop outputs around it (pure).

The session (:mod:`hexlink.link.session`) calls :func:`fly` once per feedback sample while the
mode is FLYING: the six controllers of claim 2, then the decoupler (modules 101–110) with its
saturation policy, then the anti-windup freeze the next tick uses. :func:`landed` and
:func:`descent_omega` are the FLYING → IDLE test and the FAILSAFE ``descend`` output.
Units: rad/s for rotor speeds, s for times, NED metres for positions.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from hexlink.core.control import (
    ControllerState,
    ControlOutput,
    ControlParams,
    Feedback,
    Setpoint,
    controller_step,
)
from hexlink.core.control import initial_state as controller_initial_state
from hexlink.core.decoupler import DecouplerModel, DecouplerOutput, DecouplerState, decoupler_step
from hexlink.core.decoupler import initial_state as decoupler_initial_state
from hexlink.core.frames import GRAVITY_M_S2

#: Within this of the ground reference (m) a setpoint or a vehicle counts as "on the ground".
GROUND_BAND_M = 0.05
#: Slower than this vertically (m/s) a vehicle on the ground counts as resting.
REST_SPEED_M_S = 0.1
#: Time constant (s) of the low-pass on the vertical speed that rest is judged by
#: (:func:`rest_speed`). An autopilot's estimate rings for a while after touchdown (ArduPilot's
#: EKF in the chain: ±0.1–0.25 m/s while the vehicle sits still); judged sample by sample, one
#: sample over REST_SPEED_M_S restarts the land_detect_s count, and a ringing estimate never
#: gives it a quiet second. 0.3 s passes a 3 Hz ring of 0.15 m/s as 0.026 m/s, and a steady
#: descent reaches 95 % of its speed in 0.9 s, inside land_detect_s (default 1 s).
REST_FILTER_S = 0.3


class FlightState(NamedTuple):
    """Controllers, decoupler and the anti-windup mask of the previous tick."""

    ctrl: ControllerState
    dec: DecouplerState
    freeze: tuple[bool, ...] = (False,) * 6


class TickResult(NamedTuple):
    """One tick's rotor speeds (rad/s), controller output and decoupler output."""

    omega_rad_s: np.ndarray
    control: ControlOutput
    decoupler: DecouplerOutput


def start(model: DecouplerModel, fb: Feedback, measured_omega_rad_s: np.ndarray | None = None) -> FlightState:
    """Controllers from the current pose at rest; the decoupler anchored at idle, or at the
    measured rotor speeds when module 110 uses them."""
    dec = (
        decoupler_initial_state(model)
        if measured_omega_rad_s is None
        else decoupler_initial_state(model, measured_omega_rad_s**2)
    )
    return FlightState(controller_initial_state(fb), dec)


def fly(
    state: FlightState,
    model: DecouplerModel,
    params: ControlParams,
    setpoint: Setpoint,
    fb: Feedback,
    dt_s: float,
    measured_omega_rad_s: np.ndarray | None = None,
) -> tuple[FlightState, TickResult]:
    """One tick: controllers → decoupler → rotor speeds (rad/s)."""
    ctrl, out = controller_step(state.ctrl, setpoint, fb, dt_s, params, state.freeze)
    omega2_now = None if measured_omega_rad_s is None else measured_omega_rad_s**2
    dec, dout = decoupler_step(model, state.dec, out.u, omega2_now)
    freeze = tuple((dout.channel_scale < 1.0).tolist())
    omega = np.asarray(dout.omega_rad_s, dtype=float)
    return FlightState(ctrl, dec, freeze), TickResult(omega, out, dout)


#: Ground contact seen through an estimator (a real autopilot's height can sit off the truth
#: after touchdown, ArduPilot's by 25–37 cm in the chain): setpoint on the ground, not moving,
#: and pressing down with less than this fraction of the weight as collective thrust.
PRESSING_THRUST_FRACTION = 0.5
#: An estimate more than this (m) under the ground reference, while the setpoint is on the
#: ground, is an estimate drifting on a vehicle that has stopped: nothing flies below the
#: ground. Seen in the ArduPilot chain (19:09 run, one core loaded): after touchdown ArduPilot's
#: height estimate sank 0.94 m under the ground in 4 s, at the landing push's own 0.3 m/s, with
#: the collective at the weight the whole time, so neither "still" nor "pressing" held and the
#: landing was declared only 8.9 s after the land setpoint. From the daemon's side that looks
#: like a vehicle truly descending under an estimate that reads it low (seen once, 33 cm low:
#: the case the landing push is for); land_detect_s (1 s) at the push's 0.3 m/s covers 0.3 m
#: more, so such a vehicle is on the ground when it is declared (tests/test_landing.py: 33 cm
#: low, declared < 5 cm up). A larger bound is worse: at 0.25 m the sinking estimate, now under
#: the pushed target, made the controllers lift the vehicle 8.6 cm before the declaration.
BELOW_GROUND_M = 0.1


def landed(
    setpoint: Setpoint,
    fb: Feedback,
    ground_z_m: float,
    thrust_fraction: float | None = None,
    vertical_speed_m_s: float | None = None,
) -> bool:
    """Setpoint on the ground and the vehicle resting there (one sample; the caller times it).

    Resting: vertically still — ``vertical_speed_m_s`` (the caller's :func:`rest_speed`) or, when
    None, this sample's — and either within GROUND_BAND_M of the ground reference, or —
    when the estimate sits higher than that after touchdown, by however much — while the
    controllers ask for less than PRESSING_THRUST_FRACTION of the weight (``thrust_fraction``:
    collective thrust / (m·g), None when not known): asking to go down and not moving is ground
    contact. An estimate more than BELOW_GROUND_M under the ground is contact too (judged with
    the pressing bound on the speed): it drifts on a vehicle that has stopped."""
    vz = fb.velocity_ned_m_s[2] if vertical_speed_m_s is None else vertical_speed_m_s
    if setpoint.position_ned_m[2] < ground_z_m - GROUND_BAND_M:
        return False
    # Pressing down at under half the weight and not moving is ground contact wherever the
    # estimate puts the vehicle: in the air it would fall at half a g. No height band here:
    # ArduPilot's EKF height was 25–37 cm off the truth after touchdown in the chain.
    pressing = thrust_fraction is not None and thrust_fraction < PRESSING_THRUST_FRACTION
    below = fb.position_ned_m[2] - ground_z_m > BELOW_GROUND_M  # NED: + is under the ground
    if pressing or below:
        return abs(vz) < PRESSED_REST_SPEED_M_S
    return abs(vz) < REST_SPEED_M_S and ground_z_m - fb.position_ned_m[2] <= GROUND_BAND_M


#: Landing goes on until contact (the patent is silent; PX4 and ArduPilot land the same way, at a
#: set descent speed until their land detector fires): once a ground setpoint's reference has
#: arrived, the z target sinks below the ground reference at this speed (m/s; ArduPilot's
#: LAND_SPEED default is 0.5, PX4's MPC_LAND_SPEED 0.7) ...
LAND_PUSH_SPEED_M_S = 0.3
#: ... by at most this much (m). An estimate that sits off the truth near the ground (ArduPilot's
#: EKF put a vehicle hovering 33 cm up at the ground in the chain) otherwise holds the vehicle
#: hovering above, or resting on the ground at full hover thrust, where no thrust drop says
#: "contact". On the ground the growing error lowers the thrust, which is what :func:`landed`
#: takes for contact; a vehicle truly higher than this above its estimate is left hovering.
#: 0.5 m: the 33 cm seen, + 50 %; and it bounds the landing's worst case — whatever the estimate
#: does, the push ends 1.7 s after the reference arrived and the thrust then drops. (With 1.0 m
#: the slowest chain landing after the BELOW_GROUND_M cue was declared 6.7 s after the land
#: setpoint, against the mission's 7 s: what a push run to its full 1.0 m, 3.3 s, would give; its
#: tick log was not kept.)
LAND_PUSH_MAX_M = 0.5
#: While pressing down at under PRESSING_THRUST_FRACTION of the weight, rest is judged with this
#: bound on the filtered vertical speed (m/s) instead of REST_SPEED_M_S: in the air at half a g
#: short, a vehicle would pass it within 0.1 s, so only ground contact stays under it for
#: land_detect_s, while an estimate that creeps back onto the ground after touchdown (0.1–0.15
#: m/s for seconds in the ArduPilot chain) no longer hides the landing.
PRESSED_REST_SPEED_M_S = 0.5


def landing_setpoint(
    setpoint: Setpoint, ground_z_m: float, ref_z_m: float, ref_vz_m_s: float, push_m: float, dt_s: float
) -> tuple[Setpoint, float]:
    """The setpoint the controllers fly and the new push depth (m below the ground reference).

    Not a ground setpoint (higher than GROUND_BAND_M above the ground reference): unchanged, push
    0. A ground setpoint: unchanged until its z reference has arrived (within 1 cm, slower than
    5 cm/s: the descent itself is the reference's), then its z sinks at LAND_PUSH_SPEED_M_S, to
    LAND_PUSH_MAX_M below the ground at most."""
    x, y, z = setpoint.position_ned_m
    if z < ground_z_m - GROUND_BAND_M:
        return setpoint, 0.0
    if push_m <= 0.0 and not (abs(ref_z_m - z) < 0.01 and abs(ref_vz_m_s) < 0.05):
        return setpoint, 0.0
    push_m = min(LAND_PUSH_MAX_M, push_m + LAND_PUSH_SPEED_M_S * max(0.0, dt_s))
    return replace(setpoint, position_ned_m=(x, y, max(z, ground_z_m) + push_m)), push_m


def rest_speed(previous_m_s: float | None, vz_m_s: float, dt_s: float) -> float:
    """The vertical speed low-passed over REST_FILTER_S (first order; ``previous_m_s`` None
    starts it at this sample). What :func:`landed` judges rest by."""
    if previous_m_s is None or not math.isfinite(previous_m_s):
        return vz_m_s
    a = max(0.0, dt_s) / (REST_FILTER_S + max(0.0, dt_s))
    return previous_m_s + a * (vz_m_s - previous_m_s)


def thrust_fraction(result: TickResult, mass_kg: float) -> float:
    """The collective thrust the tick asked for, as a fraction of the weight (body −z force / m·g)."""
    return -result.control.u[2] / (mass_kg * GRAVITY_M_S2)


def descent_omega(model: DecouplerModel, elapsed_s: float, descend_time_s: float, thrust_fraction: float) -> np.ndarray:
    """FAILSAFE ``descend``: hover speeds scaled to ``thrust_fraction`` of hover thrust for
    ``descend_time_s``, then all 0 (rad/s)."""
    if elapsed_s >= descend_time_s:
        return np.zeros(6)
    lo, hi = model.omega_min_rad_s**2, model.omega_max_rad_s**2
    return np.sqrt(np.clip(model.omega2_hover * thrust_fraction, lo, hi))


def controls_from_omega(omega_rad_s: np.ndarray, omega_max_rad_s: float) -> list[float]:
    """SET_ACTUATOR_CONTROL_TARGET controls: Ω/Ω_max in [0, 1] for rotors 1..6, then 0, 0."""
    out = [w / omega_max_rad_s for w in omega_rad_s.tolist()]
    # clamps as comparisons (builtin min/max calls cost more here); NaN → 0 as with min(max())
    return [c if 0.0 <= c <= 1.0 else (1.0 if c > 1.0 else 0.0) for c in out] + [0.0, 0.0]


def feedback_valid(pos, vel, q, rates) -> bool:
    """Every value finite and the quaternion unit within 5 %."""
    isfinite = math.isfinite
    for v in (*pos, *vel, *q, *rates):  # a plain loop: a generator costs µs on the hot path
        if not isfinite(v):
            return False
    qw, qx, qy, qz = q
    return abs(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) - 1.0) < 0.05
