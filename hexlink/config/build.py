"""Config models → the plain values the core and the link layer take (built once in main()).

The core never imports config models; this is the one place that translates them.
"""

from __future__ import annotations

import dataclasses
import math

from hexlink.config.models import Config
from hexlink.core import limits
from hexlink.core.control import ControlParams, Gains
from hexlink.core.decoupler import DecouplerModel, build_decoupler
from hexlink.core.frames import DOF_NAMES
from hexlink.core.hover_estimator import HoverEstimatorParams
from hexlink.core.reference import AxisLimits
from hexlink.errors import ConfigError, GeometryError, HexlinkError


def decoupler(cfg: Config, config_path: str = "<config>") -> DecouplerModel:
    """The decoupler for ``cfg``; a geometry that cannot be decoupled is a :class:`ConfigError`
    naming the field (the one GeometryError → ConfigError adapter)."""
    try:
        return build_decoupler(cfg.vehicle, cfg.decoupler)
    except GeometryError as exc:
        raise ConfigError(config_path, exc.field, exc.problem) from None


def as_config_error(exc: HexlinkError, config_path: str) -> HexlinkError:
    """A GeometryError as the ConfigError the CLI reports (exit 2); other errors unchanged."""
    if isinstance(exc, GeometryError):
        return ConfigError(config_path, exc.field, exc.problem)
    return exc


def control_limits(cfg: Config, model: DecouplerModel | None = None) -> limits.Limits:
    """The reference and tilt limits of ``cfg``: derived from the airframe at hover (the
    numbers ``hexlink inspect`` reports) × the margins, with every value ``[control]`` gives
    in its place (:func:`hexlink.core.limits.resolve` records which is which)."""
    v, c = cfg.vehicle, cfg.control
    model = model if model is not None else decoupler(cfg)
    derived = limits.derive(
        model.Map,
        model.omega2_hover,
        model.omega2_min,
        model.omega2_max,
        v.mass_kg,
        v.inertia_kg_m2,
        v.motor_time_constant_s,
        c.accel_margin,
        c.tilt_margin,
        c.jerk_time_constants,
    )
    given: dict[str, float | None] = {}
    for name in DOF_NAMES:
        g = getattr(c, name)
        acc = g.ref_accel_limit
        pos, neg = acc if isinstance(acc, tuple) else (acc, acc)
        given[f"{name}.accel_pos"], given[f"{name}.accel_neg"] = pos, neg
        given[f"{name}.jerk"] = g.ref_jerk_limit
        given[f"{name}.velocity"] = g.ref_velocity_limit
    given["tilt.nose_up"], given["tilt.nose_down"] = c.tilt_nose_up_deg, c.tilt_nose_down_deg
    given["tilt.roll_right"], given["tilt.roll_left"] = c.tilt_roll_right_deg, c.tilt_roll_left_deg
    resolved = limits.resolve(derived, given)
    if any(g.ref_jerk_limit is None for g in (getattr(c, n) for n in DOF_NAMES)):
        # a derived jerk follows the acceleration actually used (given or derived)
        jerk = list(resolved.jerk)
        tau = max(v.motor_time_constant_s, limits.MIN_MOTOR_TIME_CONSTANT_S)
        for j, name in enumerate(DOF_NAMES):
            if getattr(c, name).ref_jerk_limit is None:
                jerk[j] = max(resolved.accel_pos[j], resolved.accel_neg[j]) / (c.jerk_time_constants * tau)
        resolved = dataclasses.replace(resolved, jerk=tuple(jerk))
    return resolved


def control_params(cfg: Config, model: DecouplerModel | None = None) -> ControlParams:
    """The controllers' gains, limits (:func:`control_limits`), hover-thrust estimator and the
    vehicle's mass and inertia, from ``[control]`` and ``[vehicle]``."""
    c, v = cfg.control, cfg.vehicle
    lim = control_limits(cfg, model)
    gains = tuple(Gains(g.kp, g.ki, g.kd, g.integral_limit, g.output_limit) for g in (getattr(c, n) for n in DOF_NAMES))
    axis_limits = tuple(AxisLimits(lim.accel_pos[j], lim.accel_neg[j], lim.jerk[j], lim.velocity[j]) for j in range(6))
    tilt = tuple(math.radians(lim.tilt_deg[d]) for d in limits.TILT_DIRECTIONS)
    h = c.hover_estimator
    hover = HoverEstimatorParams(
        enabled=h.enabled,
        time_constant_s=h.time_constant_s,
        filter_s=h.filter_s,
        rate_limit_per_s=h.rate_limit_per_s,
        scale_min=h.scale_min,
        scale_max=h.scale_max,
        motor_time_constant_s=v.motor_time_constant_s,
    )
    return ControlParams(
        gains=gains,
        limits=axis_limits,
        mass_kg=v.mass_kg,
        inertia_kg_m2=tuple(v.inertia_kg_m2),
        tilt_limits_rad=tilt,
        hover=hover,
        lead_s=v.motor_time_constant_s if c.motor_lead else 0.0,
        dob_time_constant_s=c.disturbance_observer_s,
        dob_motor_time_constant_s=v.motor_time_constant_s,
        dob_limit_rad_s2=c.disturbance_limit_rad_s2,
        tau_memory_s=c.motor_lag_memory_s if c.estimate_motor_lag else 0.0,
        governor_time_s=c.reference_governor_s,
        governor_threshold=c.governor_threshold,
        governor_floor=c.governor_floor,
        governor_tilt_floor=c.governor_tilt_floor,
        tilt_yield_m=c.tilt_yield_m,
        tilt_yield_s=c.tilt_yield_s,
        loop_delay_s=c.feedback_delay_s + c.actuation_delay_s,
    )
