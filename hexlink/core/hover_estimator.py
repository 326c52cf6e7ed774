"""Hover-thrust (collective scale) estimation from the feedback (pure floats, no clocks).

The controllers ask for a force F_ned = m · s · (a_cmd − g) with the config's mass m. A plant
heavier or with weaker rotors than its config delivers a specific force (a − g) that is the
asked one divided by s_true = m_true / (η · m), η the rotors' true/configured thrust ratio. The
estimate s is that ratio, learned online and fed forward, so the integrators are left with
what the scale cannot explain (PX4's ``mc_hover_thrust_estimator`` estimates the same quantity,
the hover throttle, with a Kalman filter on the vertical acceleration; this is a simpler
bounded, rate-limited ratio estimator, written from the model above).

Per tick, vertical (NED z) components only (|a − g| ≈ g there, so the ratio is well conditioned):

1. measured specific force y = Δv_z / Δt − g from successive velocity samples (the interval
   between the previous sample and this one, which the previous command drove);
2. the asked specific force p = s · (a_cmd,z − g) through a first-order model of the motors
   (time constant τ), using the commands up to the previous tick;
3. both low-passed alike (``filter_s``) so noise and the one-tick offsets cancel in the ratio;
4. s_inst = s·… = p_f / y_f; s moves toward it with time constant ``time_constant_s``, by at
   most ``rate_limit_per_s`` per second, and stays in [``scale_min``, ``scale_max``].

Not estimated while the ground may be holding the vehicle (the ground's push looks like
thrust): updates start once the vehicle has risen ``airborne_height_m`` above the pose of
:func:`initial`, and never when the measured upward specific force is below a third of g
(free fall, touchdown bounce). The exception is take-off: while the vehicle is still on the
ground and its reference has climbed more than ``takeoff_lag_m`` above it, the thrust is
evidently short and the scale rises at the rate limit until the vehicle lifts off. Nor during
thrust transients: the motors are a first-order lag
in Ω, so thrust (∝ Ω²) follows large changes only roughly like the model; updates wait until
the asked force has stayed within ``steady_band_m_s2`` of its lagged and filtered values, and
hold while the decoupler saturates: a force that was asked but not delivered is not a thrust
scale (a rotor fault drives the decoupler into saturation; learning from that would raise the
collective and deepen it).
"""

from __future__ import annotations

from typing import NamedTuple

from hexlink.core.frames import GRAVITY_M_S2


class HoverEstimatorParams(NamedTuple):
    """Tuning of :func:`step` (units in the names; scale bounds are plain factors)."""

    enabled: bool = True
    time_constant_s: float = 0.3
    filter_s: float = 0.05
    rate_limit_per_s: float = 1.0
    scale_min: float = 0.5
    scale_max: float = 2.0
    motor_time_constant_s: float = 0.03
    airborne_height_m: float = 0.3
    steady_band_m_s2: float = 1.0
    takeoff_lag_m: float = 0.07


class HoverEstimate(NamedTuple):
    """The estimator's memory; ``scale`` is the estimate s (1 = the config is right)."""

    scale: float
    asked_lag: float  # motor-lag model of the asked vertical specific force s·(a_cmd,z − g), m/s²
    asked_f: float  # its low-pass, m/s²
    measured_f: float  # low-pass of the measured vertical specific force, m/s²
    prev_vz_m_s: float
    z0_m: float  # NED z where the flight started
    airborne: bool


def initial(z_m: float, vz_m_s: float, scale: float = 1.0) -> HoverEstimate:
    """Start of a flight at NED height ``z_m``: filters at the hover balance, not airborne."""
    g = -GRAVITY_M_S2
    return HoverEstimate(scale, g * scale, g * scale, g, vz_m_s, z_m, False)


def step(
    est: HoverEstimate,
    accel_cmd_z: float,
    z_m: float,
    vz_m_s: float,
    dt: float,
    p: HoverEstimatorParams,
    ref_z_m: float | None = None,
    hold: bool = False,
) -> HoverEstimate:
    """One tick: this sample's height and vertical velocity (NED), the vertical acceleration
    command a_cmd,z (NED, m/s²) the controller computes from it, and the reference height
    ``ref_z_m`` (NED; for the take-off rule). ``hold``: the last command was not delivered as
    asked (the decoupler scaled a channel): the filters run, the scale does not move.
    ``dt`` (s) not > 0 (the same sample again, NaN): nothing happened, ``est`` is returned."""
    if not dt > 0.0:
        return est
    g = GRAVITY_M_S2
    s = est.scale
    measured = (vz_m_s - est.prev_vz_m_s) / dt - g
    k = dt / (p.filter_s + dt)
    asked_f = est.asked_f + k * (est.asked_lag - est.asked_f)  # commands up to last tick
    measured_f = est.measured_f + k * (measured - est.measured_f)
    airborne = est.airborne or z_m < est.z0_m - p.airborne_height_m
    tau = p.motor_time_constant_s
    asked = s * (accel_cmd_z - g)
    steady = abs(asked - est.asked_lag) < p.steady_band_m_s2 and abs(est.asked_lag - est.asked_f) < p.steady_band_m_s2
    if hold:
        pass
    elif p.enabled and airborne and steady and measured_f < -g / 3.0:
        ds = (asked_f / measured_f - s) * dt / p.time_constant_s
        lim = p.rate_limit_per_s * dt
        ds = ds if -lim <= ds <= lim else (lim if ds > lim else -lim)
        s += ds
        s = s if p.scale_min <= s <= p.scale_max else (p.scale_max if s > p.scale_max else p.scale_min)
    elif p.enabled and not airborne and ref_z_m is not None and ref_z_m < z_m - p.takeoff_lag_m:
        # still on the ground while the reference has climbed away: the thrust is short (the
        # ground hides by how much), so raise the scale at the rate limit until it lifts off
        s += p.rate_limit_per_s * dt
        s = min(s, p.scale_max)
    asked = s * (accel_cmd_z - g)
    asked_lag = est.asked_lag + (asked - est.asked_lag) * (dt / (tau + dt))
    return HoverEstimate(s, asked_lag, asked_f, measured_f, vz_m_s, est.z0_m, airborne)
