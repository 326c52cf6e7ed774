"""The deployment config: one TOML file, loaded once into frozen, validated models.

Every field carries a unit (``json_schema_extra["unit"]``), bounds and a default, so the
config reference in the README can be generated from these models (``hexlink config-doc``).
The daemon and the simulator read the same file; the simulator only reads ``[vehicle]`` and
``[sim]``.

Load with :func:`load_config`; errors come back as one :class:`~hexlink.errors.ConfigError`
line naming the file and the field.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hexlink.config.link_url import parse_link_url, parse_udp_url
from hexlink.core.frames import DOF_NAMES
from hexlink.errors import ConfigError

DofName = Literal["x", "y", "z", "pitch", "roll", "yaw"]


def F(default: Any, unit: str, description: str, **bounds: Any) -> Any:
    """A model field with a default, a unit and (keyword) bounds: ge, le, gt, lt."""
    return Field(default, description=description, json_schema_extra={"unit": unit}, **bounds)


class Frozen(BaseModel):
    """Base of every config model: immutable, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid")


Vec3 = tuple[float, float, float]


def _finite(v: Any, what: str) -> Any:
    vals = v if isinstance(v, (list, tuple)) else [v]
    for x in vals:
        if isinstance(x, (list, tuple)):
            _finite(x, what)
        elif isinstance(x, float) and not math.isfinite(x):
            raise ValueError(f"{what} must be finite")
    return v


def _each_in(v: Any, lo: float, hi: float, what: str, unit: str = "") -> Any:
    """Every component of ``v`` finite and in [lo, hi]."""
    _finite(v, what)
    if any(not (lo <= c <= hi) for c in v):
        raise ValueError(f"{what}: each component must lie in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")
    return v


# --------------------------------------------------------------------------------------------
# [vehicle]


class RotorConfig(Frozen):
    """One rotor in the explicit form of INTERFACE.md (body FRD, from the centre of mass)."""

    position_m: Vec3 = F(
        (0.3, 0.0, 0.0), "m", "rotor hub position, body FRD, from the centre of mass; each component in [-5, 5]"
    )
    thrust_axis: Vec3 = F(
        (0.0, 0.0, -1.0),
        "1",
        "thrust direction, body FRD; each component in [-100, 100], normalised on load (untilted = [0, 0, -1])",
    )
    spin: Literal["ccw", "cw"] = F("ccw", "-", "sense of rotation seen from above")

    @field_validator("position_m")
    @classmethod
    def _position_bounds(cls, v: Vec3) -> Vec3:
        _finite(v, "position_m")
        if any(abs(c) > 5.0 for c in v):
            raise ValueError("each component must lie in [-5, 5] m")
        return v

    @field_validator("thrust_axis")
    @classmethod
    def _normalise(cls, v: Vec3) -> Vec3:
        _each_in(v, -100.0, 100.0, "thrust_axis")
        n = math.sqrt(sum(c * c for c in v))
        if n < 1e-6:
            raise ValueError("thrust_axis has zero length")
        return (v[0] / n, v[1] / n, v[2] / n)


class PresetConfig(Frozen):
    """A geometry generator: a hexagon of arms with alternating tilted rotors.

    Azimuth is measured in the body x-y plane from +x (forward) toward +y (right), i.e.
    clockwise seen from above. ``numbering = "ccw"`` numbers the rotors counter-clockwise seen
    from above (azimuth decreasing). Tilt sign for rotor 1 (neighbours alternate):
    radial: +1 thrust leans outward (away from the centre), -1 inward;
    tangential: +1 thrust leans toward increasing azimuth (clockwise seen from above), -1 the
    other way.
    """

    layout: Literal["hexagon"] = F("hexagon", "-", "arm layout: six arms in one plane")
    arm_length_m: float | tuple[float, float, float, float, float, float] = F(
        0.30, "m", "arm length, one value or six (rotor 1 first); each in [0.02, 5]"
    )
    azimuths_deg: tuple[float, float, float, float, float, float] | None = F(
        None,
        "deg",
        "explicit arm azimuths (rotor 1 first), for uneven spacing; overrides first_rotor_azimuth_deg/numbering; each in [-360, 360]",
    )
    first_rotor_azimuth_deg: float = F(-60.0, "deg", "azimuth of rotor 1's arm (-60 = front-left)", ge=-360.0, le=360.0)
    numbering: Literal["ccw", "cw"] = F("ccw", "-", "direction in which rotor numbers increase, seen from above")
    tilt_deg: float = F(20.0, "deg", "tilt of each rotor disc against the arm plane", ge=0.0, le=60.0)
    tilt_kind: Literal["radial", "tangential"] = F(
        "radial", "-", "radial: thrust leans toward/away from the centre; tangential: tilted about the arm"
    )
    first_tilt_sign: Literal[-1, 1] = F(-1, "1", "tilt sign of rotor 1 (see class doc); neighbours alternate")
    first_spin: Literal["ccw", "cw"] = F("ccw", "-", "spin of rotor 1 seen from above")
    alternate_spin: bool = F(True, "-", "neighbours spin the opposite way")
    rotor_plane_z_m: float = F(
        0.0, "m", "z of the rotor plane in FRD (negative = above the centre of mass)", ge=-1.0, le=1.0
    )

    @field_validator("arm_length_m")
    @classmethod
    def _arm_bounds(cls, v: Any) -> Any:
        vals = v if isinstance(v, tuple) else (v,)
        _finite(vals, "arm_length_m")
        if any(not (0.02 <= a <= 5.0) for a in vals):
            raise ValueError("each arm length must lie in [0.02, 5] m")
        return v

    @field_validator("azimuths_deg")
    @classmethod
    def _az_bounds(cls, v: Any) -> Any:
        if v is not None:
            _finite(v, "azimuths_deg")
            if any(abs(a) > 360.0 for a in v):
                raise ValueError("each azimuth must lie in [-360, 360] deg")
        return v

    def expand(self) -> tuple[RotorConfig, ...]:
        """The six rotors in explicit form (rotor 1 first)."""
        arms = self.arm_length_m if isinstance(self.arm_length_m, tuple) else (self.arm_length_m,) * 6
        if self.azimuths_deg is not None:
            az = self.azimuths_deg
        else:
            step = -60.0 if self.numbering == "ccw" else 60.0
            az = tuple(self.first_rotor_azimuth_deg + step * i for i in range(6))
        tilt = math.radians(self.tilt_deg)
        rotors = []
        for i in range(6):
            a = math.radians(az[i])
            radial = (math.cos(a), math.sin(a))
            tangent = (-math.sin(a), math.cos(a))
            sign = self.first_tilt_sign * (1 if i % 2 == 0 else -1)
            lean = radial if self.tilt_kind == "radial" else tangent
            axis = (
                sign * math.sin(tilt) * lean[0],
                sign * math.sin(tilt) * lean[1],
                -math.cos(tilt),
            )
            if self.alternate_spin and i % 2 == 1:
                spin = "cw" if self.first_spin == "ccw" else "ccw"
            else:
                spin = self.first_spin
            pos = (arms[i] * radial[0], arms[i] * radial[1], self.rotor_plane_z_m)
            rotors.append(RotorConfig(position_m=pos, thrust_axis=axis, spin=spin))
        return tuple(rotors)


class VehicleConfig(Frozen):
    """The airframe, in INTERFACE.md's explicit form; a ``[vehicle.preset]`` may generate the rotors.

    After loading, ``rotors`` always holds the six explicit rotors (presets resolved).
    """

    mass_kg: float = F(2.0, "kg", "take-off mass", gt=0.05, le=500.0)
    inertia_kg_m2: Vec3 = F(
        (0.035, 0.035, 0.065), "kg·m²", "principal inertia Ixx, Iyy, Izz, body FRD; each in (1e-5, 100]"
    )
    thrust_coeff: float = F(8.5e-6, "N/(rad/s)²", "k1: thrust = k1·Ω²", gt=1e-10, le=1e-2)
    drag_coeff: float = F(1.4e-7, "N·m/(rad/s)²", "k2: reaction torque = k2·Ω²", ge=0.0, le=1e-3)
    omega_min_rad_s: float = F(150.0, "rad/s", "armed idle rotor speed", ge=0.0, le=20000.0)
    omega_max_rad_s: float = F(1100.0, "rad/s", "largest rotor speed", gt=0.0, le=20000.0)
    motor_time_constant_s: float = F(0.03, "s", "first-order motor lag", ge=0.0, le=2.0)
    rotors: tuple[RotorConfig, ...] | None = F(
        None, "-", "exactly six rotors, rotor 1 first (output order); required unless [vehicle.preset] is given"
    )
    preset: PresetConfig | None = F(None, "-", "geometry generator; used when rotors is not given")

    @field_validator("inertia_kg_m2")
    @classmethod
    def _inertia(cls, v: Vec3) -> Vec3:
        _finite(v, "inertia_kg_m2")
        if any(not (1e-5 < c <= 100.0) for c in v):
            raise ValueError("each component must lie in (1e-5, 100] kg·m²")
        return v

    @model_validator(mode="after")
    def _resolve(self) -> "VehicleConfig":
        if self.omega_min_rad_s >= self.omega_max_rad_s:
            raise ValueError("omega_min_rad_s must be below omega_max_rad_s")
        if self.rotors is None and self.preset is None:
            raise ValueError("rotors: give exactly six [[vehicle.rotors]] or a [vehicle.preset]")
        if self.rotors is not None and self.preset is not None:
            raise ValueError("rotors: give either [[vehicle.rotors]] or [vehicle.preset], not both")
        if self.rotors is None:
            object.__setattr__(self, "rotors", self.preset.expand())
        if len(self.rotors) != 6:
            raise ValueError(f"rotors: exactly six rotors required, got {len(self.rotors)}")
        return self

    def explicit(self) -> dict[str, Any]:
        """The fully expanded vehicle in INTERFACE.md's explicit form (presets resolved)."""
        d = self.model_dump(exclude={"preset", "rotors"})
        d["rotors"] = [r.model_dump() for r in self.rotors]
        return d


# --------------------------------------------------------------------------------------------
# [decoupler]


class DecouplerConfig(Frozen):
    """Modules 101–110: where M_rel / M_co come from, and the saturation policy."""

    source: Literal["derived", "given"] = F(
        "derived", "-", "derived: M_rel and M_co from the vehicle geometry; given: from m_rel / m_co below"
    )
    m_rel: tuple[tuple[float, ...], ...] | None = F(
        None,
        "1",
        "6×6 structure matrix (rows x, y, z, pitch, roll, yaw; columns rotors 1..6), entries in [-1, 1]; source = given only",
    )
    m_co: tuple[float, float, float, float, float, float] | None = F(
        None, "N/(rad/s)² or N·m/(rad/s)²", "diagonal of M_co, each in (0, 1]; source = given only"
    )
    saturation: Literal["clip", "prioritized", "airmode"] = F(
        "prioritized",
        "-",
        "clip: clamp Ω² into [Ω_min², Ω_max²] (patent-literal); prioritized: scale lower-priority channels first; airmode: prioritized, but groups above z may move the collective (altitude traded for attitude)",
    )
    priority: tuple[tuple[DofName, ...], ...] = F(
        (("pitch", "roll"), ("z",), ("x", "y", "yaw")),
        "-",
        "channel groups, highest priority first; a group is scaled by one common factor (the default: attitude, then z, then x, y and yaw yielding together in proportion, so neither position nor heading is given up for good)",
    )
    speed_source: Literal["command", "measured"] = F(
        "command", "-", "Ω²(t) in module 110: the last command, or the measured rotor speed (ESC_TELEMETRY)"
    )

    @field_validator("m_rel")
    @classmethod
    def _m_rel(cls, v: Any) -> Any:
        if v is None:
            return v
        _finite(v, "m_rel")
        if len(v) != 6 or any(len(r) != 6 for r in v):
            raise ValueError("m_rel must be 6×6")
        if any(abs(x) > 1.0 for r in v for x in r):
            raise ValueError("m_rel entries must lie in [-1, 1]")
        return v

    @field_validator("m_co")
    @classmethod
    def _m_co(cls, v: Any) -> Any:
        if v is not None:
            _finite(v, "m_co")
            if any(not (0.0 < x <= 1.0) for x in v):
                raise ValueError("m_co entries must lie in (0, 1]")
        return v

    @model_validator(mode="after")
    def _check(self) -> "DecouplerConfig":
        flat = [d for g in self.priority for d in g]
        if sorted(flat) != sorted(DOF_NAMES):
            raise ValueError("priority: must name each of x, y, z, pitch, roll, yaw exactly once")
        if self.source == "given" and (self.m_rel is None or self.m_co is None):
            raise ValueError("source: 'given' needs both m_rel and m_co")
        return self


# --------------------------------------------------------------------------------------------
# [control]


class AxisGains(Frozen):
    """One single-axis PID (claim 2) and its setpoint reference. Translation axes act in NED on
    acceleration (gains in 1/s², 1/s³, 1/s; the output is multiplied by the mass); rotation axes
    act on the attitude error (rad) and the output is multiplied by the axis inertia.

    The reference limits default to what the airframe gives at hover (``hexlink inspect`` shows
    them and whether each was derived or given); a value here wins."""

    kp: float = F(4.0, "1/s²", "proportional gain", ge=0.0, le=1000.0)
    ki: float = F(0.0, "1/s³", "integral gain", ge=0.0, le=1000.0)
    kd: float = F(3.0, "1/s", "derivative gain, on the measured velocity or rate", ge=0.0, le=200.0)
    integral_limit: float = F(2.0, "m/s² or rad/s²", "bound on the integral term's contribution", ge=0.0, le=100.0)
    output_limit: float = F(8.0, "m/s² or rad/s²", "bound on the controller output", gt=0.0, le=1000.0)
    ref_accel_limit: float | tuple[float, float] | None = F(
        None,
        "m/s² or rad/s²",
        "reference acceleration: one value for both directions or [toward +, toward −], each in (0, 1000]; "
        "omitted: the airframe's authority at hover × control.accel_margin (z: + is down)",
    )
    ref_jerk_limit: float | None = F(
        None,
        "m/s³ or rad/s³",
        "reference jerk, in (0, 1e6]; omitted: the larger reference acceleration reached in "
        "control.jerk_time_constants motor time constants",
    )
    ref_velocity_limit: float | None = F(None, "m/s or rad/s", "reference speed, in (0, 1000]; omitted: none")

    @field_validator("ref_accel_limit")
    @classmethod
    def _accel(cls, v: Any) -> Any:
        if v is not None:
            _each_in(v if isinstance(v, tuple) else (v,), 1e-9, 1000.0, "ref_accel_limit", "m/s² or rad/s²")
        return v

    @field_validator("ref_jerk_limit")
    @classmethod
    def _jerk(cls, v: Any) -> Any:
        if v is not None:
            _each_in((v,), 1e-9, 1e6, "ref_jerk_limit", "m/s³ or rad/s³")
        return v

    @field_validator("ref_velocity_limit")
    @classmethod
    def _velocity(cls, v: Any) -> Any:
        if v is not None:
            _each_in((v,), 1e-9, 1000.0, "ref_velocity_limit", "m/s or rad/s")
        return v


def _gains(kp: float, ki: float, kd: float, il: float, ol: float, vmax: float | None = None) -> AxisGains:
    return AxisGains(kp=kp, ki=ki, kd=kd, integral_limit=il, output_limit=ol, ref_velocity_limit=vmax)


class HoverEstimatorConfig(Frozen):
    """Online estimate of the hover-thrust (collective) scale: how much more collective thrust
    than the config's mass and k1 predict the vehicle needs; fed forward."""

    enabled: bool = F(True, "-", "estimate the scale in flight (false: keep 1)")
    time_constant_s: float = F(0.3, "s", "time constant of the estimate's convergence", gt=0.0, le=60.0)
    filter_s: float = F(0.05, "s", "low-pass on the measured and asked vertical specific force", ge=0.0, le=5.0)
    rate_limit_per_s: float = F(1.0, "1/s", "largest change of the scale per second", gt=0.0, le=100.0)
    scale_min: float = F(0.5, "1", "lower bound of the scale", gt=0.0, le=1.0)
    scale_max: float = F(2.0, "1", "upper bound of the scale", ge=1.0, le=10.0)


class ControlConfig(Frozen):
    """The six controllers, in the patent's DOF order; live-tunable as ``<AXIS>_<GAIN>``."""

    x: AxisGains = F(_gains(12.0, 6.0, 6.0, 3.0, 8.0), "-", "north position controller")
    y: AxisGains = F(_gains(12.0, 6.0, 6.0, 3.0, 8.0), "-", "east position controller")
    z: AxisGains = F(_gains(12.0, 6.0, 6.0, 6.0, 10.0, 2.0), "-", "down position controller")
    pitch: AxisGains = F(_gains(64.0, 40.0, 16.0, 10.0, 200.0), "-", "pitch attitude controller")
    roll: AxisGains = F(_gains(64.0, 40.0, 16.0, 10.0, 200.0), "-", "roll attitude controller")
    yaw: AxisGains = F(_gains(25.0, 10.0, 10.0, 5.0, 100.0), "-", "yaw attitude controller")
    max_tilt_deg: float = F(
        30.0,
        "deg",
        "largest roll/pitch setpoint accepted (beyond the tilt limits below, the reference stops at the limit)",
        gt=0.0,
        le=80.0,
    )
    accel_margin: float = F(
        0.8,
        "1",
        "fraction of the airframe's force and moment at hover the derived reference accelerations use",
        gt=0.0,
        le=1.0,
    )
    tilt_margin: float = F(
        0.9, "1", "fraction of the static hover envelope the derived tilt limits use", gt=0.0, le=1.0
    )
    jerk_time_constants: float = F(
        8.0,
        "1",
        "derived jerk: the reference acceleration is reached in this many motor time constants",
        ge=0.5,
        le=100.0,
    )
    tilt_nose_up_deg: float | None = F(
        None,
        "deg",
        "largest nose-up (pitch +) reference, in (0, 90]; omitted: static hover envelope × tilt_margin",
        gt=0.0,
        le=90.0,
    )
    tilt_nose_down_deg: float | None = F(
        None, "deg", "largest nose-down (pitch −) reference; as above", gt=0.0, le=90.0
    )
    tilt_roll_right_deg: float | None = F(
        None, "deg", "largest right-side-down (roll +) reference; as above", gt=0.0, le=90.0
    )
    tilt_roll_left_deg: float | None = F(
        None, "deg", "largest left-side-down (roll −) reference; as above", gt=0.0, le=90.0
    )
    motor_lead: bool = F(
        True,
        "-",
        "add motor_time_constant_s × the reference's jerk to the acceleration feed-forward (inverts the first-order motor lag)",
    )
    disturbance_observer_s: float = F(
        0.02,
        "s",
        "time constant of the rotation disturbance observer (angular acceleration measured from the body rates against the commanded one through the motor lag, fed back; rejects a weak rotor's moment in tens of ms); 0 = off",
        ge=0.0,
        le=10.0,
    )
    estimate_motor_lag: bool = F(
        True,
        "-",
        "estimate the motors' time constant in flight (a least-squares fit of the body rates and NED velocity against the commands, pulled toward vehicle.motor_time_constant_s until take-off and steps excite it); the estimate replaces the configured one in the motor-lag lead, the disturbance observer and the reference jerk",
    )
    motor_lag_memory_s: float = F(
        60.0, "s", "memory (forgetting time) of the motor time-constant fit", gt=0.0, le=3600.0
    )
    feedback_delay_s: float = F(
        0.0,
        "s",
        "age of the feedback when it arrives (the autopilot's estimate is that old): the rotation state is predicted over it plus actuation_delay_s from the commands already sent, and the disturbance observer and the motor-lag fit compare each sample with the command that drove it; 0 with 0 actuation delay = off",
        ge=0.0,
        le=0.2,
    )
    actuation_delay_s: float = F(
        0.0,
        "s",
        "time from sending a motor command to the rotors acting on it (before their lag): the autopilot's mixer and output, ESC protocol; see feedback_delay_s",
        ge=0.0,
        le=0.2,
    )
    feedback_delay_source: Literal["configured", "measured", "larger"] = F(
        "configured",
        "-",
        "the feedback's age in the loop delay: feedback_delay_s (configured); the age measured over MAVLink TIMESYNC (measured: the median of the last 256 samples, bounded to [0, 0.2] s) once the autopilot answers and its clock runs at the daemon's rate, feedback_delay_s until then; or (larger) the larger of the two — a time stamp can only make a sample look younger than it is, so both are lower bounds of the true age; MAVLink autopilots only (over PX4's DDS the configured feedback_delay_s is used)",
    )
    disturbance_limit_rad_s2: float = F(
        50.0, "rad/s²", "bound on each axis's estimated angular-acceleration disturbance", gt=0.0, le=1000.0
    )
    reference_governor_s: float = F(
        1.0,
        "s",
        "memory of the reference governor's leaky saturation history (the fraction of recent ticks the decoupler had to scale a channel); while it is above governor_threshold the reference accelerations, jerks and tilt limits back off, and they recover when the saturation stops; 0 = off",
        ge=0.0,
        le=60.0,
    )
    governor_threshold: float = F(
        0.5, "1", "saturation history (fraction of ticks) above which the references back off", ge=0.0, lt=1.0
    )
    governor_floor: float = F(
        0.3,
        "1",
        "the lowest factor the governor applies to the reference accelerations and jerks (reached at a history of 1)",
        gt=0.0,
        le=1.0,
    )
    governor_tilt_floor: float = F(
        0.7,
        "1",
        "the lowest factor the governor applies to the tilt limits (1 = the governor never lowers a tilt asked for)",
        gt=0.0,
        le=1.0,
    )
    tilt_yield_m: float = F(
        0.1,
        "m",
        "horizontal position error beyond which, while the decoupler scales the translation, and the position is moving away, the pitch and roll asked for give way to the lean that makes the collective push where the translation asks, as a multirotor flies (the vehicle stays where it is rather than hold a tilt it cannot hold there); they come back, four times slower, once the error is within half of this, or within it and shrinking; 0 = off",
        ge=0.0,
        le=100.0,
    )
    tilt_yield_s: float = F(
        1.0,
        "s",
        "time the tilt yield takes from the whole asked tilt to the whole lean (see tilt_yield_m)",
        gt=0.0,
        le=60.0,
    )
    hover_estimator: HoverEstimatorConfig = F(HoverEstimatorConfig(), "-", "hover-thrust scale estimation")

    @model_validator(mode="before")
    @classmethod
    def _axis_defaults(cls, data: Any) -> Any:
        """A partial ``[control.<axis>]`` keeps that axis's defaults for the keys it omits."""
        if isinstance(data, dict):
            data = dict(data)
            for name in DOF_NAMES:
                given = data.get(name)
                if isinstance(given, dict):
                    data[name] = {**cls.model_fields[name].default.model_dump(), **given}
        return data

    takeoff_threshold_m: float = F(
        0.15,
        "m",
        "a setpoint this far above the arming position starts the flight (armed idle → flying)",
        gt=0.0,
        le=10.0,
    )
    land_detect_s: float = F(
        1.0, "s", "setpoint on the ground and vehicle at rest this long → landed (flying → armed idle)", gt=0.0, le=30.0
    )


# --------------------------------------------------------------------------------------------
# [link], [failsafe], [geofence], [signing], [logging]


class LinkConfig(Frozen):
    """The two MAVLink links and the ids on them. URLs as pymavlink writes them."""

    vehicle_url: str = F(
        "udpout:127.0.0.1:14560", "-", "flight controller / simulator link: udpout:HOST:PORT or udpin:HOST:PORT"
    )
    gcs_url: str = F("udpout:127.0.0.1:14550", "-", "ground-station link: udpout:HOST:PORT or udpin:HOST:PORT")
    system_id: int = F(1, "-", "the daemon's MAVLink system id", ge=1, le=255)
    component_id: int = F(191, "-", "the daemon's component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)", ge=1, le=255)
    vehicle_system_id: int = F(1, "-", "system id accepted on the vehicle link", ge=1, le=255)
    vehicle_component_id: int = F(
        1, "-", "component id of the flight controller; target of actuator commands", ge=0, le=255
    )
    gcs_system_ids: tuple[int, ...] = F((255,), "-", "system ids accepted on the ground-station link; each in [1, 255]")
    heartbeat_rate_hz: float = F(1.0, "Hz", "HEARTBEAT rate on both links", gt=0.0, le=50.0)
    peer_timeout_s: float = F(3.0, "s", "a peer is lost after this long without HEARTBEAT", gt=0.0, le=60.0)
    actuator_status_rate_hz: float = F(
        20.0, "Hz", "ACTUATOR_OUTPUT_STATUS rate to the ground station", ge=10.0, le=1000.0
    )
    peer_address_only: bool = F(
        True,
        "-",
        "on a udpout link, read only datagrams from the address it sends to (others are counted as foreign_address and dropped)",
    )
    feedback_rate_hz: float = F(
        250.0,
        "Hz",
        "feedback rate asked of an autopilot (MAV_CMD_SET_MESSAGE_INTERVAL); the controllers run at the rate that arrives (dt from time_boot_ms), this is only the first tick's dt",
        ge=10.0,
        le=1000.0,
    )
    autopilot_arm_timeout_s: float = F(
        3.0,
        "s",
        "a forwarded arm command must be acknowledged and the autopilot's HEARTBEAT show armed within this",
        gt=0.0,
        le=30.0,
    )
    no_vehicle_warning_s: float = F(
        5.0, "s", "while nothing is heard on the vehicle link, warn this often (naming the link)", gt=0.0, le=600.0
    )
    vehicle: Literal["mavlink", "px4-dds"] = F(
        "mavlink",
        "-",
        "vehicle back end: mavlink (vehicle_url: ArduPilot, the bundled simulator) or px4-dds (PX4 ≥ 1.15 over uXRCE-DDS, settings in [px4]; vehicle_url unused)",
    )

    @field_validator("vehicle_url", "gcs_url")
    @classmethod
    def _url(cls, v: str) -> str:
        parse_link_url(v)  # every link form: UDP, TCP, serial (hexlink.config.link_url)
        return v

    @field_validator("gcs_system_ids")
    @classmethod
    def _ids(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(not (1 <= i <= 255) for i in v):
            raise ValueError("give at least one system id, each in [1, 255]")
        return v


class Px4Config(Frozen):
    """The PX4 back end (``[link] vehicle = "px4-dds"``): DDS through the Micro XRCE-DDS Agent."""

    domain_id: int = F(0, "-", "DDS domain id (PX4's UXRCE_DDS_DOM_ID)", ge=0, le=232)
    namespace: str = F("", "-", "topic namespace of the PX4 instance ('' for /fmu/..., 'px4_1' for /px4_1/fmu/...)")
    offboard_rate_hz: float = F(
        10.0,
        "Hz",
        "OffboardControlMode rate in PX4's time (sent with the motor commands); PX4 leaves offboard after COM_OF_LOSS_T without one",
        ge=2.0,
        le=200.0,
    )
    target_system_id: int = F(1, "-", "PX4's system id (MAV_SYS_ID): target of VehicleCommand", ge=1, le=255)
    max_odometry_age_s: float = F(
        0.05,
        "s",
        "odometry whose sample is older than this when PX4 publishes it is stale (rejected, counted)",
        gt=0.0,
        le=1.0,
    )
    dds_loopback_only: bool = F(
        True,
        "-",
        "join DDS on 127.0.0.1 only, unicast, no multicast (the agent runs on the same computer); false: cyclonedds defaults / CYCLONEDDS_URI",
    )

    param_check_url: str = F(
        "",
        "-",
        "read PX4's parameters back over this MAVLink UDP link before flying (e.g. udpin:127.0.0.1:14540, where PX4's offboard link sends, as MAVSDK listens) and refuse to start on any difference from `hexlink export px4-params`; '' = no check",
    )
    param_check_failsafe: bool = F(
        True, "-", "the check includes the failsafe parameters (COM_OF_LOSS_T, COM_OBL_RC_ACT)"
    )
    param_check_timeout_s: float = F(
        30.0, "s", "how long the check waits for PX4's answers before it refuses", gt=0.0, le=600.0
    )

    @field_validator("param_check_url")
    @classmethod
    def _param_check_url(cls, v: str) -> str:
        if v:
            parse_udp_url(v)
        return v

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        if v and not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", v):
            raise ValueError("a namespace is letters, digits and _ (starting with a letter), or empty")
        return v


class FailsafeConfig(Frozen):
    """What happens when feedback or the ground station goes quiet."""

    feedback_timeout_s: float = F(0.2, "s", "feedback older than this → failsafe", gt=0.0, le=5.0)
    action: Literal["stop", "descend"] = F(
        "stop",
        "-",
        "stop: stop commanding and report CRITICAL (the flight controller's failsafe takes over); descend: open-loop descent, then motors stopped",
    )
    descend_time_s: float = F(5.0, "s", "duration of the open-loop descent", ge=0.0, le=120.0)
    descend_thrust_fraction: float = F(
        0.9, "1", "thrust during the descent, as a fraction of hover thrust", ge=0.0, le=1.0
    )
    gcs_timeout_s: float = F(3.0, "s", "ground station lost after this long without HEARTBEAT", gt=0.0, le=60.0)
    gcs_loss_action: Literal["hold", "land"] = F(
        "hold", "-", "on ground-station loss: hold the current setpoint, or land"
    )
    envelope_tilt_deg: float = F(
        45.0,
        "deg",
        "in flight, a tilt (angle of the body z axis from the vertical) beyond this counts as losing control",
        gt=0.0,
        le=90.0,
    )
    envelope_position_error_m: float = F(
        3.0,
        "m",
        "in flight, a distance from the position reference beyond this counts as losing control",
        gt=0.0,
        le=1000.0,
    )
    envelope_time_s: float = F(
        0.2, "s", "how long the vehicle must stay outside the envelope before the action", gt=0.0, le=10.0
    )
    envelope_action: Literal["land", "hold", "report"] = F(
        "hold",
        "-",
        "losing control (outside the envelope): say so (STATUSTEXT CRITICAL) and land where it is, hold where it is (the setpoint moves to the current position, level, current yaw), or only report; a disarm is never the answer in the air",
    )


class GeofenceConfig(Frozen):
    """Setpoints outside this NED box are rejected."""

    min_ned_m: Vec3 = F(
        (-100.0, -100.0, -50.0), "m", "lower corner of the box (z = -50: 50 m up); each in [-10000, 10000]"
    )
    max_ned_m: Vec3 = F((100.0, 100.0, 0.5), "m", "upper corner of the box; each in [-10000, 10000]")

    @field_validator("min_ned_m", "max_ned_m")
    @classmethod
    def _corner_bounds(cls, v: Vec3, info) -> Vec3:
        return _each_in(v, -10000.0, 10000.0, info.field_name, "m")

    @model_validator(mode="after")
    def _order(self) -> "GeofenceConfig":
        _finite(self.min_ned_m, "min_ned_m")
        _finite(self.max_ned_m, "max_ned_m")
        if any(lo >= hi for lo, hi in zip(self.min_ned_m, self.max_ned_m)):
            raise ValueError("min_ned_m must be below max_ned_m on every axis")
        return self


class SigningConfig(Frozen):
    """MAVLink 2 message signing on the ground-station link."""

    required: bool = F(False, "-", "drop unsigned or badly signed messages")
    key_file: str | None = F(
        None, "-", "file holding the 32-byte key (raw or 64 hex characters), readable only by its owner"
    )
    link_id: int = F(0, "-", "signing link id of outgoing messages", ge=0, le=255)
    allow_unsigned_heartbeat: bool = F(True, "-", "accept unsigned HEARTBEAT when signing is required")

    @model_validator(mode="after")
    def _key(self) -> "SigningConfig":
        if self.required and not self.key_file:
            raise ValueError("key_file: signing.required needs a key_file")
        return self


class LoggingConfig(Frozen):
    """Flight logs and the daemon's own log lines."""

    tlog_path: str | None = F(None, "-", "write every MAVLink message of both links to this .tlog")
    tick_log_path: str | None = F(None, "-", "write a per-tick CSV (setpoint, state, U, ΔU, Ω, saturation)")
    format: Literal["text", "json"] = F("text", "-", "log line format: human text or one JSON object per line")
    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = F("INFO", "-", "log level")
    repeat_interval_s: float = F(5.0, "s", "identical messages are logged at most once per interval", ge=0.0, le=3600.0)


# --------------------------------------------------------------------------------------------
# [sim] — read by the simulator only


class RotorFault(Frozen):
    time_s: float = F(0.0, "s", "when the fault starts", ge=0.0, le=1e6)
    rotor: int = F(1, "-", "rotor number 1..6", ge=1, le=6)
    efficiency: float = F(0.0, "1", "thrust and torque factor from then on (0 = lost)", ge=0.0, le=1.0)


class MismatchConfig(Frozen):
    """Plant parameters against the values the daemon uses (factors on [vehicle])."""

    mass_scale: float = F(1.0, "1", "factor on mass_kg", gt=0.1, le=10.0)
    inertia_scale: Vec3 = F((1.0, 1.0, 1.0), "1", "factors on inertia_kg_m2; each in (0.1, 10]")
    thrust_coeff_scale: float = F(1.0, "1", "factor on thrust_coeff", gt=0.1, le=10.0)
    drag_coeff_scale: float = F(1.0, "1", "factor on drag_coeff", ge=0.0, le=10.0)
    motor_time_constant_scale: float = F(1.0, "1", "factor on motor_time_constant_s", ge=0.0, le=20.0)

    @field_validator("inertia_scale")
    @classmethod
    def _inertia(cls, v: Vec3) -> Vec3:
        if any(not (0.1 < c <= 10.0) for c in v):
            raise ValueError("each factor must lie in (0.1, 10]")
        return v


class ScenarioConfig(Frozen):
    """Initial state, faults and mismatch. May also come from a separate file (``--scenario``)."""

    initial_position_ned_m: Vec3 = F(
        (0.0, 0.0, 0.0), "m", "initial position (z = 0: on the ground); each in [-1000, 1000]"
    )
    initial_euler_deg: Vec3 = F((0.0, 0.0, 0.0), "deg", "initial roll, pitch, yaw; each in [-180, 180]")
    initial_hover: bool = F(False, "-", "start with the rotors at hover speed (airborne start)")
    faults: tuple[RotorFault, ...] = F((), "-", "rotor faults, by time")
    mismatch: MismatchConfig = F(MismatchConfig(), "-", "plant parameters against the daemon's")
    autopilot_refuse_arm: bool = F(False, "-", "the simulated autopilot answers every arm command DENIED")
    autopilot_disarm_at_s: float | None = F(
        None, "s", "the simulated autopilot disarms itself at this simulated time (none: never)", ge=0.0, le=1e6
    )
    autopilot_reboot_at_s: float | None = F(
        None,
        "s",
        "the simulated autopilot reboots at this simulated time: disarmed, time_boot_ms restarts (none: never)",
        ge=0.0,
        le=1e6,
    )

    @field_validator("initial_position_ned_m")
    @classmethod
    def _position_bounds(cls, v: Vec3) -> Vec3:
        return _each_in(v, -1000.0, 1000.0, "initial_position_ned_m", "m")

    @field_validator("initial_euler_deg")
    @classmethod
    def _euler_bounds(cls, v: Vec3) -> Vec3:
        return _each_in(v, -180.0, 180.0, "initial_euler_deg", "deg")


class ArduPilotJsonConfig(Frozen):
    """``hexlink-sitl --ardupilot-json``: the simulator as ArduPilot SITL's physics (JSON interface).

    ArduPilot sends PWM (µs) per output channel; rotor i's speed command is
    ``clamp((pwm − pwm_min_us) / (pwm_max_us − pwm_min_us), 0, 1) · omega_max_rad_s`` from
    channel ``rotor_channels[i]`` (pwm 0 = no output = 0). Use the numbers of the bridge
    script's MOT_PWM_MIN / MOT_PWM_MAX and SERVOn_FUNCTION.
    """

    listen_url: str = F(
        "udpin:127.0.0.1:9002",
        "-",
        "where ArduPilot's servo packets arrive (udpin:HOST:PORT; SITL instance -I n sends to 9002 + 10·n); answers go back to the sender",
    )
    rotor_channels: tuple[int, int, int, int, int, int] = F(
        (1, 2, 3, 4, 5, 6),
        "-",
        "PWM output channel (1-based, SERVOn) driving rotor 1..6, rotor 1 first; each in [1, 32], all different",
    )
    pwm_min_us: int = F(1000, "µs", "PWM of rotor speed 0 (the bridge's MOT_PWM_MIN)", ge=500, le=2500)
    pwm_max_us: int = F(2000, "µs", "PWM of omega_max_rad_s (the bridge's MOT_PWM_MAX)", ge=500, le=2500)

    @field_validator("listen_url")
    @classmethod
    def _url(cls, v: str) -> str:
        mode, _, _ = parse_udp_url(v)
        if mode != "udpin":
            raise ValueError(f"{v!r}: the JSON face listens: give udpin:HOST:PORT")
        return v

    @field_validator("rotor_channels")
    @classmethod
    def _channels(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if any(not (1 <= c <= 32) for c in v):
            raise ValueError("each channel must lie in [1, 32]")
        if len(set(v)) != len(v):
            raise ValueError("each rotor needs its own channel")
        return v

    @model_validator(mode="after")
    def _range(self) -> "ArduPilotJsonConfig":
        if self.pwm_min_us >= self.pwm_max_us:
            raise ValueError("pwm_max_us: must be above pwm_min_us")
        return self


class SimConfig(Frozen):
    """The bundled simulator."""

    listen_url: str = F("udpin:127.0.0.1:14560", "-", "where the simulator listens")
    lockstep: bool = F(False, "-", "advance one feedback period per SET_ACTUATOR_CONTROL_TARGET")
    physics_rate_hz: float = F(1000.0, "Hz", "fixed physics step rate (RK4)", ge=100.0, le=20000.0)
    feedback_rate_hz: float = F(250.0, "Hz", "LOCAL_POSITION_NED + ATTITUDE_QUATERNION rate", ge=10.0, le=2000.0)
    linear_drag_n_s_m: float = F(0.2, "N·s/m", "aerodynamic drag force per unit air-relative speed", ge=0.0, le=100.0)
    angular_drag_n_m_s_rad: float = F(0.002, "N·m·s/rad", "aerodynamic drag moment per unit body rate", ge=0.0, le=10.0)
    wind_ned_m_s: Vec3 = F((0.0, 0.0, 0.0), "m/s", "steady wind, NED; each in [-50, 50]")
    gust_amplitude_m_s: float = F(0.0, "m/s", "gust amplitude (random, low-pass filtered)", ge=0.0, le=30.0)
    gust_time_constant_s: float = F(1.0, "s", "gust correlation time", gt=0.0, le=100.0)
    position_noise_m: float = F(0.0, "m", "feedback position noise, std dev", ge=0.0, le=10.0)
    velocity_noise_m_s: float = F(0.0, "m/s", "feedback velocity noise, std dev", ge=0.0, le=10.0)
    attitude_noise_rad: float = F(0.0, "rad", "feedback attitude noise, std dev", ge=0.0, le=1.0)
    rate_noise_rad_s: float = F(0.0, "rad/s", "feedback body-rate noise, std dev", ge=0.0, le=10.0)
    attitude_error_rad: float = F(
        0.0, "rad", "feedback attitude error correlated over attitude_error_time_constant_s, std dev", ge=0.0, le=1.0
    )
    attitude_error_time_constant_s: float = F(0.3, "s", "attitude error correlation time", gt=0.0, le=100.0)
    position_error_m: float = F(
        0.0, "m", "feedback position error correlated over position_error_time_constant_s, std dev", ge=0.0, le=10.0
    )
    position_error_time_constant_s: float = F(1.5, "s", "position error correlation time", gt=0.0, le=100.0)
    velocity_error_m_s: float = F(
        0.0, "m/s", "feedback velocity error correlated over velocity_error_time_constant_s, std dev", ge=0.0, le=10.0
    )
    velocity_error_time_constant_s: float = F(0.3, "s", "velocity error correlation time", gt=0.0, le=100.0)
    feedback_delay_periods: int = F(
        0,
        "-",
        "feedback reported this many feedback periods after it was sampled (its time stamp: the sample's)",
        ge=0,
        le=100,
    )
    actuation_delay_periods: int = F(
        0, "-", "a rotor command takes effect this many feedback periods after it arrives", ge=0, le=100
    )
    seed: int = F(0, "-", "random seed for noise and gusts", ge=0, le=2**32 - 1)
    esc_telemetry: bool = F(False, "-", "also send measured rotor speeds as ESC_TELEMETRY_1_TO_4 / 5_TO_8")
    scenario: ScenarioConfig = F(ScenarioConfig(), "-", "initial state, faults, mismatch")
    ardupilot_json: ArduPilotJsonConfig = F(
        ArduPilotJsonConfig(), "-", "ArduPilot SITL JSON physics face (hexlink-sitl --ardupilot-json)"
    )

    @field_validator("listen_url")
    @classmethod
    def _url(cls, v: str) -> str:
        parse_udp_url(v)
        return v

    @field_validator("wind_ned_m_s")
    @classmethod
    def _wind_bounds(cls, v: Vec3) -> Vec3:
        return _each_in(v, -50.0, 50.0, "wind_ned_m_s", "m/s")


# --------------------------------------------------------------------------------------------


class Config(Frozen):
    """One deployment: the whole TOML file."""

    vehicle: VehicleConfig = F(..., "-", "the airframe (required)")
    decoupler: DecouplerConfig = F(DecouplerConfig(), "-", "modules 101–110")
    control: ControlConfig = F(ControlConfig(), "-", "the six controllers")
    link: LinkConfig = F(LinkConfig(), "-", "MAVLink links and ids")
    px4: Px4Config = F(Px4Config(), "-", "PX4 back end (uXRCE-DDS)")
    failsafe: FailsafeConfig = F(FailsafeConfig(), "-", "link-loss behaviour")
    geofence: GeofenceConfig = F(GeofenceConfig(), "-", "setpoint box")
    signing: SigningConfig = F(SigningConfig(), "-", "MAVLink 2 signing")
    logging: LoggingConfig = F(LoggingConfig(), "-", "logs")
    sim: SimConfig = F(SimConfig(), "-", "bundled simulator")


def _field_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(file)"


def config_from_dict(data: dict[str, Any], path: str = "<config>") -> Config:
    """Validate a parsed TOML document; raise :class:`ConfigError` naming the first bad field."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in ("function-after",)))
        msg = err["msg"].removeprefix("Value error, ")
        # model-level validators report their field at the start of the message
        field = _field_path(loc)
        head, sep, rest = msg.partition(": ")
        if sep and head.isidentifier():
            field = f"{field}.{head}" if loc else head
            msg = rest
        raise ConfigError(path, field, msg) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; an unreadable or malformed file is one ConfigError line."""
    p = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(p, "(file)", f"cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(p, "(file)", f"not valid TOML: {exc}") from None


def load_config(path: str | Path) -> Config:
    """Read and validate one TOML config file."""
    return config_from_dict(read_toml(path), str(path))


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Read a separate scenario file (the keys of ``[sim.scenario]`` at top level, or under ``[scenario]``)."""
    p = str(path)
    data = read_toml(path)
    data = data.get("scenario", data)
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ConfigError(p, _field_path(("scenario", *err["loc"])), err["msg"].removeprefix("Value error, ")) from None


__all__ = [
    "Frozen",
    "RotorConfig",
    "PresetConfig",
    "VehicleConfig",
    "DecouplerConfig",
    "AxisGains",
    "ControlConfig",
    "HoverEstimatorConfig",
    "LinkConfig",
    "Px4Config",
    "FailsafeConfig",
    "GeofenceConfig",
    "SigningConfig",
    "LoggingConfig",
    "RotorFault",
    "MismatchConfig",
    "ScenarioConfig",
    "ArduPilotJsonConfig",
    "SimConfig",
    "Config",
    "parse_udp_url",
    "config_from_dict",
    "load_config",
    "load_scenario",
    "read_toml",
]
