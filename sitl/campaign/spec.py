"""The campaign spec: one TOML file, loaded into frozen, validated models.

Every field carries a unit, bounds and a description (as :mod:`hexlink.config.models`); a bad
spec raises one :class:`~hexlink.errors.ConfigError` line naming the file and the field.

Example (``examples/campaign-patent-hex.toml`` holds a complete one)::

    base_config = "../config/patent-hex.toml"   # relative to this file
    mission = "standard"                          # or a mission file (see sitl.campaign.script)
    runs = 1000
    seed = 1

    [distributions]
    mass_scale = { kind = "uniform", low = 0.9, high = 1.25 }
    fault_rotor = { kind = "choice", values = [0, 1, 2, 3, 4, 5, 6] }
    wind_speed_m_s = { kind = "normal", mean = 2.0, std = 1.5, low = 0.0, high = 8.0 }

    [thresholds]
    max_tilt_deg = 35.0
    min_altitude_margin_m = 1.0

Parameters that a spec may sample are listed in :data:`PARAMETERS` (name → unit, bounds,
meaning); the run table has one column per sampled parameter. A parameter the spec does not
sample keeps the base config's value.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from hexlink.config.models import F, Frozen, _field_path, read_toml
from hexlink.errors import ConfigError

# --------------------------------------------------------------------------------------------
# the parameters a campaign can sample


@dataclass(frozen=True)
class Parameter:
    """One sampleable quantity: unit, inclusive bounds, integer-valued or not, meaning."""

    name: str
    unit: str
    low: float
    high: float
    description: str
    integer: bool = False


#: Every parameter a spec may put under ``[distributions]``, in table-column order.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter(
        "mass_scale", "1", 0.11, 10.0, "plant mass = [vehicle].mass_kg × this (the daemon keeps the nominal mass)"
    ),
    Parameter("inertia_scale", "1", 0.11, 10.0, "plant inertia (all three axes) = [vehicle].inertia_kg_m2 × this"),
    Parameter("k1_scale", "1", 0.11, 10.0, "plant thrust coefficient k1 = [vehicle].thrust_coeff × this"),
    Parameter("k2_scale", "1", 0.0, 10.0, "plant drag-torque coefficient k2 = [vehicle].drag_coeff × this"),
    Parameter("motor_tau_scale", "1", 0.0, 20.0, "plant motor time constant = [vehicle].motor_time_constant_s × this"),
    Parameter(
        "rotor_efficiency",
        "1",
        0.0,
        1.0,
        "thrust and torque factor of each rotor from t = 0, drawn once per rotor (columns efficiency_1..6)",
    ),
    Parameter(
        "fault_rotor", "-", 0.0, 6.0, "rotor that fails during the flight (0 = none); choice of integers", integer=True
    ),
    Parameter("fault_time_s", "s", 0.0, 1e6, "when the fault starts (simulated time)"),
    Parameter(
        "fault_efficiency", "1", 0.0, 1.0, "the failed rotor's thrust and torque factor from fault_time_s on (0 = lost)"
    ),
    Parameter("wind_speed_m_s", "m/s", 0.0, 50.0, "steady horizontal wind speed"),
    Parameter(
        "wind_direction_deg",
        "deg",
        -360.0,
        360.0,
        "direction the steady wind blows toward, from north, clockwise seen from above",
    ),
    Parameter(
        "gust_amplitude_m_s",
        "m/s",
        0.0,
        30.0,
        "gust amplitude (the simulator's low-pass filtered random gusts, each axis)",
    ),
    Parameter("gust_time_constant_s", "s", 0.01, 100.0, "gust correlation time"),
    Parameter("position_noise_m", "m", 0.0, 10.0, "feedback position noise, std dev"),
    Parameter("velocity_noise_m_s", "m/s", 0.0, 10.0, "feedback velocity noise, std dev"),
    Parameter("attitude_noise_deg", "deg", 0.0, 57.0, "feedback attitude noise, std dev per axis"),
    Parameter("rate_noise_deg_s", "deg/s", 0.0, 570.0, "feedback body-rate noise, std dev"),
    Parameter("feedback_delay_s", "s", 0.0, 1.0, "feedback transport delay, rounded to whole feedback periods"),
    Parameter(
        "feedback_drop_rate", "1", 0.0, 0.9, "probability that a feedback period is lost on the way to the daemon"
    ),
    Parameter("initial_x_m", "m", -1000.0, 1000.0, "initial north position (the mission's setpoints are absolute)"),
    Parameter("initial_y_m", "m", -1000.0, 1000.0, "initial east position"),
    Parameter("initial_yaw_deg", "deg", -180.0, 180.0, "initial heading"),
    Parameter(
        "initial_roll_deg",
        "deg",
        -180.0,
        180.0,
        "initial roll (a ground start is levelled by the ground at once; matters for airborne starts)",
    ),
    Parameter("initial_pitch_deg", "deg", -180.0, 180.0, "initial pitch (as initial_roll_deg)"),
)
PARAMETER_BY_NAME: dict[str, Parameter] = {p.name: p for p in PARAMETERS}


# --------------------------------------------------------------------------------------------
# distributions


class Uniform(Frozen):
    """Uniform on [low, high]."""

    kind: Literal["uniform"] = F("uniform", "-", "uniform on [low, high]")
    low: float = F(..., "param unit", "lower end")
    high: float = F(..., "param unit", "upper end (≥ low)")

    @model_validator(mode="after")
    def _order(self) -> Uniform:
        _finite(self.low, self.high)
        if self.high < self.low:
            raise ValueError("high: must be ≥ low")
        return self

    def support(self) -> tuple[float, float]:
        return self.low, self.high


class Normal(Frozen):
    """Normal(mean, std), truncated to [low, high] by redrawing (bounds default to the parameter's)."""

    kind: Literal["normal"] = F("normal", "-", "normal, truncated by redrawing")
    mean: float = F(..., "param unit", "mean")
    std: float = F(..., "param unit", "standard deviation", ge=0.0)
    low: float | None = F(None, "param unit", "truncate below (default: the parameter's lower bound)")
    high: float | None = F(None, "param unit", "truncate above (default: the parameter's upper bound)")

    @model_validator(mode="after")
    def _order(self) -> Normal:
        _finite(self.mean, self.std, self.low, self.high)
        if self.low is not None and self.high is not None and self.high < self.low:
            raise ValueError("high: must be ≥ low")
        return self

    def support(self) -> tuple[float, float]:
        lo = self.low if self.low is not None else -math.inf
        hi = self.high if self.high is not None else math.inf
        return lo, hi


class Choice(Frozen):
    """One of ``values``, with optional ``weights`` (normalised)."""

    kind: Literal["choice"] = F("choice", "-", "one of the values")
    values: tuple[float, ...] = F(..., "param unit", "the values (at least one)")
    weights: tuple[float, ...] | None = F(None, "1", "relative weights, one per value, each ≥ 0, not all 0")

    @model_validator(mode="after")
    def _check(self) -> Choice:
        if not self.values:
            raise ValueError("values: give at least one value")
        _finite(*self.values)
        if self.weights is not None:
            _finite(*self.weights)
            if len(self.weights) != len(self.values):
                raise ValueError("weights: one weight per value")
            if any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                raise ValueError("weights: each must be ≥ 0 and their sum > 0")
        return self

    def support(self) -> tuple[float, float]:
        return min(self.values), max(self.values)


Distribution = Annotated[Uniform | Normal | Choice, Field(discriminator="kind")]


def _finite(*vals: float | None) -> None:
    for v in vals:
        if v is not None and not math.isfinite(v):
            raise ValueError("values must be finite")


# --------------------------------------------------------------------------------------------
# thresholds, crash detection


class Thresholds(Frozen):
    """``[thresholds]``: pass/fail limits; an unset limit is not checked. Crash and fly-away
    always fail a run (threshold ``no_crash``)."""

    max_overshoot_pct: float | None = F(None, "%", "largest overshoot of any measured step", ge=0.0, le=1000.0)
    max_settling_s: float | None = F(
        None, "s", "largest 2 % settling time of any measured step (inf if it never settles)", gt=0.0, le=1000.0
    )
    max_final_position_error_m: float | None = F(
        None, "m", "largest absolute final error of a translation step (x, y, z)", gt=0.0, le=1000.0
    )
    max_final_attitude_error_deg: float | None = F(
        None, "deg", "largest absolute final error of a rotation step (pitch, roll, yaw)", gt=0.0, le=180.0
    )
    max_coupling_m: float | None = F(
        None, "m", "largest deviation of a translation DOF during another DOF's step", gt=0.0, le=1000.0
    )
    max_coupling_deg: float | None = F(
        None, "deg", "largest deviation of a rotation DOF during another DOF's step", gt=0.0, le=180.0
    )
    max_hold_error_m: float | None = F(
        None,
        "m",
        "largest distance from the hold point during the mission's hold windows (standard: tilted hover)",
        gt=0.0,
        le=1000.0,
    )
    max_tilt_deg: float | None = F(
        None, "deg", "largest tilt (angle of body z from vertical) in the whole flight", gt=0.0, le=180.0
    )
    min_altitude_margin_m: float | None = F(
        None, "m", "smallest height above ground while airborne (see docs/campaigns.md)", ge=0.0, le=1000.0
    )
    max_saturated_ticks: int | None = F(None, "ticks", "control ticks in which the decoupler saturated", ge=0, le=10**9)
    max_failsafes: int | None = F(0, "-", "entries into FAILSAFE", ge=0, le=10**6)


class CrashConfig(Frozen):
    """``[crash]``: what ends a flight early as a crash or a fly-away (always a failure)."""

    attitude_limit_deg: float = F(60.0, "deg", "tilt beyond this is a crash", gt=0.0, le=180.0)
    geofence_min_ned_m: tuple[float, float, float] | None = F(
        None, "m", "fly-away box, lower corner (default: the base config's [geofence])"
    )
    geofence_max_ned_m: tuple[float, float, float] | None = F(
        None,
        "m",
        "fly-away box, upper corner (default: the base config's [geofence]); z is ignored (the ground is the lower limit)",
    )

    @model_validator(mode="after")
    def _box(self) -> CrashConfig:
        if (self.geofence_min_ned_m is None) != (self.geofence_max_ned_m is None):
            raise ValueError("geofence_min_ned_m: give both corners or neither")
        if self.geofence_min_ned_m is not None:
            _finite(*self.geofence_min_ned_m, *self.geofence_max_ned_m)
            if any(lo >= hi for lo, hi in zip(self.geofence_min_ned_m, self.geofence_max_ned_m)):
                raise ValueError("geofence_min_ned_m: must be below geofence_max_ned_m on every axis")
        return self


# --------------------------------------------------------------------------------------------
# the spec


class CampaignSpec(Frozen):
    """One campaign: what to fly, how often, over which uncertainties, judged how."""

    base_config: str = F(
        ..., "-", "the airframe's hexlink config file (relative paths: from the spec file's directory)"
    )
    mission: str = F(
        "standard", "-", "'standard' (the demo's 66 s mission) or a mission file (relative to the spec file)"
    )
    runs: int = F(..., "-", "number of flights", ge=1, le=10_000_000)
    seed: int = F(0, "-", "campaign seed: run i's seed and parameters derive from (seed, i)", ge=0, le=2**63 - 1)
    physics_rate_hz: float | None = F(
        None,
        "Hz",
        "the simulator's integration rate in every run, a whole multiple of the "
        "base config's feedback rate (default: the base config's [sim] physics_rate_hz; "
        "see docs/campaigns.md for what the rate changes)",
        gt=0.0,
        le=100_000.0,
    )
    distributions: dict[str, Distribution] = F({}, "-", "parameter = distribution (see PARAMETERS)")
    thresholds: Thresholds = F(Thresholds(), "-", "pass/fail limits")
    crash: CrashConfig = F(CrashConfig(), "-", "crash and fly-away detection")

    @field_validator("distributions", mode="before")
    @classmethod
    def _known(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError("must be a table of parameter = { kind = ..., ... }")
        for name in data:
            if name not in PARAMETER_BY_NAME:
                raise ValueError(f"{name}: unknown parameter (known: {', '.join(p.name for p in PARAMETERS)})")
        return data

    @model_validator(mode="after")
    def _supports(self) -> CampaignSpec:
        for name, dist in self.distributions.items():
            p = PARAMETER_BY_NAME[name]
            lo, hi = dist.support()
            if isinstance(dist, Normal):
                if not (p.low <= dist.mean <= p.high):
                    raise ValueError(
                        f"distributions.{name}: mean {dist.mean:g} outside [{p.low:g}, {p.high:g}] {p.unit}"
                    )
                lo, hi = max(lo, p.low), min(hi, p.high)
                if dist.std > 0 and _normal_mass(dist.mean, dist.std, lo, hi) < 1e-3:
                    raise ValueError(f"distributions.{name}: truncation [{lo:g}, {hi:g}] keeps < 0.1 % of the normal")
            if lo < p.low or hi > p.high:
                raise ValueError(
                    f"distributions.{name}: support [{lo:g}, {hi:g}] outside the parameter's bounds "
                    f"[{p.low:g}, {p.high:g}] {p.unit}"
                )
            if p.integer:
                if not isinstance(dist, Choice) or any(v != int(v) for v in dist.values):
                    raise ValueError(
                        f"distributions.{name}: an integer parameter needs kind = 'choice' with whole values"
                    )
        return self

    def sampled(self) -> tuple[str, ...]:
        """The sampled parameters, in table-column order."""
        return tuple(p.name for p in PARAMETERS if p.name in self.distributions)

    def fingerprint(self) -> str:
        """A hash of everything that decides the runs (spec, base config file, mission file)."""
        h = hashlib.sha256(json.dumps(self.model_dump(mode="json"), sort_keys=True).encode())
        return h.hexdigest()[:16]


def _normal_mass(mean: float, std: float, lo: float, hi: float) -> float:
    cdf = lambda x: 0.5 * (1.0 + math.erf((x - mean) / (std * math.sqrt(2.0))))
    return cdf(hi) - cdf(lo)


@dataclass(frozen=True)
class LoadedSpec:
    """A validated spec with its paths resolved and the base config and mission loaded."""

    spec: CampaignSpec
    path: Path
    base_config_path: Path
    config_dict: dict
    mission: Any  # sitl.campaign.script.MissionScript
    fingerprint: str


def _error(path: str, exc: ValidationError, prefix: tuple = ()) -> ConfigError:
    err = exc.errors()[0]
    loc = tuple(
        p
        for p in err["loc"]
        if not (isinstance(p, str) and (p.startswith("function-") or p in ("uniform", "normal", "choice")))
    )
    msg = err["msg"].removeprefix("Value error, ")
    field = _field_path(prefix + loc)
    head, sep, rest = msg.partition(": ")
    if sep and head.replace(".", "").replace("_", "").isalnum() and " " not in head:
        field = head if head.startswith("distributions.") else (f"{field}.{head}" if loc else head)
        msg = rest
    return ConfigError(path, field, msg)


def spec_from_dict(data: dict, path: str | Path = "<spec>") -> LoadedSpec:
    """Validate a parsed spec; resolve and load its base config and mission (ConfigError on any problem)."""
    from hexlink.config import config_from_dict
    from sitl.campaign.script import load_mission

    p = Path(path)
    try:
        spec = CampaignSpec.model_validate(data)
    except ValidationError as exc:
        raise _error(str(path), exc) from None
    here = p.parent if str(path) != "<spec>" else Path.cwd()
    base = (here / spec.base_config) if not Path(spec.base_config).is_absolute() else Path(spec.base_config)
    try:
        raw = base.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "base_config", f"cannot read {base}: {exc.strerror or exc}") from None
    try:
        config_dict = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(str(base), "(file)", f"not valid TOML: {exc}") from None
    cfg = config_from_dict(config_dict, str(base))  # the base config must itself be valid
    from sitl.plant import feedback_period_steps

    if spec.physics_rate_hz is not None:
        config_dict = {**config_dict, "sim": {**config_dict.get("sim", {}), "physics_rate_hz": spec.physics_rate_hz}}
        cfg = config_from_dict(config_dict, str(base))
        try:
            feedback_period_steps(cfg.sim, str(base))
        except ConfigError as exc:
            raise ConfigError(str(path), "physics_rate_hz", exc.problem) from None
    else:
        feedback_period_steps(cfg.sim, str(base))
    mission = load_mission(spec.mission, here, str(path))
    if spec.crash.geofence_min_ned_m is None:
        spec = spec.model_copy(
            update={
                "crash": CrashConfig(
                    geofence_min_ned_m=cfg.geofence.min_ned_m, geofence_max_ned_m=cfg.geofence.max_ned_m
                )
            }
        )
    h = hashlib.sha256()
    h.update(spec.fingerprint().encode())
    h.update(raw)
    h.update(mission.fingerprint().encode())
    return LoadedSpec(spec, p, base.resolve(), config_dict, mission, h.hexdigest()[:16])


def load_spec(path: str | Path) -> LoadedSpec:
    """Read and validate a campaign spec file."""
    return spec_from_dict(read_toml(path), path)
