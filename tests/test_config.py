"""[vehicle] and [decoupler] sections of the config: presets, explicit rotors, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from hexlink.config import DecouplerConfig, PresetConfig, RotorConfig, VehicleConfig, config_from_dict, load_config
from hexlink.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
TILTED_HEX = ROOT / "config" / "tilted-hex.toml"


def test_patent_hex_preset_matches_interface_example_and_patent_layout() -> None:
    rotors = load_config(PATENT_HEX).vehicle.rotors
    assert len(rotors) == 6, f"six rotors, got {len(rotors)}"
    # INTERFACE.md's explicit example is rotor 1 of this airframe
    np.testing.assert_allclose(rotors[0].position_m, (0.15, -0.2598, 0.0), atol=1e-4, err_msg="rotor 1 front-left")
    np.testing.assert_allclose(rotors[0].thrust_axis, (-0.171, 0.2962, -0.9397), atol=1e-4, err_msg="rotor 1 axis")
    np.testing.assert_allclose(rotors[5].position_m, (0.3, 0.0, 0.0), atol=1e-12, err_msg="rotor 6 straight ahead")
    np.testing.assert_allclose(rotors[2].position_m, (-0.3, 0.0, 0.0), atol=1e-12, err_msg="rotor 3 straight behind")
    for i, r in enumerate(rotors):
        p, n = np.array(r.position_m), np.array(r.thrust_axis)
        radial = float(p[:2] @ n[:2]) / np.linalg.norm(p[:2])
        lean = "inward" if i % 2 == 0 else "outward"
        assert (radial < 0) == (lean == "inward"), f"rotor {i + 1} must lean {lean}: radial component {radial}"
        assert abs(abs(radial) - math.sin(math.radians(20))) < 1e-12, f"rotor {i + 1} tilt 20°"
        assert r.spin == ("ccw" if i % 2 == 0 else "cw"), f"rotor {i + 1} spin {r.spin}"
    # numbered counter-clockwise seen from above: in FRD (z down) that is decreasing atan2(y, x)
    az = [math.degrees(math.atan2(r.position_m[1], r.position_m[0])) for r in rotors]
    steps = [((az[i + 1] - az[i] + 180) % 360) - 180 for i in range(5)]
    assert all(abs(s + 60) < 1e-9 for s in steps), f"azimuth decreases 60° per rotor: {steps}"


def test_tilted_hex_preset_is_tangential() -> None:
    for i, r in enumerate(load_config(TILTED_HEX).vehicle.rotors):
        p, n = np.array(r.position_m), np.array(r.thrust_axis)
        assert abs(p[:2] @ n[:2]) < 1e-12, f"rotor {i + 1}: tangential tilt has no radial component"
        assert abs(np.linalg.norm(n[:2]) - 0.5) < 1e-12, f"rotor {i + 1}: 30° tilt gives |n_xy| = sin 30°"
        # sign +1 for rotor 1: thrust leans toward increasing azimuth, i.e. (p × n)_z > 0 (clockwise seen from above)
        sign = 1 if i % 2 == 0 else -1
        cz = p[0] * n[1] - p[1] * n[0]
        assert np.sign(cz) == sign, f"rotor {i + 1}: lean direction alternates starting clockwise"


def test_thrust_axis_normalised_and_zero_rejected() -> None:
    r = RotorConfig(thrust_axis=(0.0, 3.0, -4.0))
    np.testing.assert_allclose(r.thrust_axis, (0.0, 0.6, -0.8), atol=1e-15, err_msg="axis normalised on load")
    with pytest.raises(ValidationError, match="zero length"):
        RotorConfig(thrust_axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValidationError, match="\\[-5, 5\\]"):
        RotorConfig(position_m=(6.0, 0.0, 0.0))


def test_explicit_round_trip() -> None:
    v = load_config(PATENT_HEX).vehicle
    again = VehicleConfig.model_validate(v.explicit())
    assert again.rotors == v.rotors, "explicit() reloads to the same rotors"
    assert again.preset is None and again.mass_kg == v.mass_kg, "explicit form has no preset"


def test_uneven_arms_and_azimuths() -> None:
    az = (-50.0, -130.0, -170.0, 120.0, 70.0, 10.0)
    arms = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45)
    v = VehicleConfig(preset=PresetConfig(arm_length_m=arms, azimuths_deg=az, tilt_deg=0.0))
    for i, r in enumerate(v.rotors):
        a = math.radians(az[i])
        np.testing.assert_allclose(
            r.position_m,
            (arms[i] * math.cos(a), arms[i] * math.sin(a), 0.0),
            atol=1e-12,
            err_msg=f"rotor {i + 1} position",
        )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rotors": (RotorConfig(),) * 5}, "exactly six"),
        ({}, "give exactly six"),
        ({"rotors": (RotorConfig(),) * 6, "preset": PresetConfig()}, "not both"),
        ({"preset": PresetConfig(), "omega_min_rad_s": 500.0, "omega_max_rad_s": 400.0}, "below"),
        ({"preset": PresetConfig(), "mass_kg": -1.0}, "greater than"),
    ],
    ids=["five-rotors", "no-rotors", "both", "omega-order", "mass"],
)
def test_vehicle_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        VehicleConfig(**kwargs)


def test_decoupler_validation() -> None:
    assert DecouplerConfig().priority[0] == ("pitch", "roll"), "default priority: attitude first"
    with pytest.raises(ValidationError, match="exactly once"):
        DecouplerConfig(priority=(("x", "y"), ("z",)))
    with pytest.raises(ValidationError, match="exactly once"):
        DecouplerConfig(priority=(("x", "y", "z"), ("pitch", "roll", "yaw", "x")))
    with pytest.raises(ValidationError, match="needs both"):
        DecouplerConfig(source="given", m_co=(1e-5,) * 6)
    with pytest.raises(ValidationError, match="\\[-1, 1\\]"):
        DecouplerConfig(m_rel=((2.0,) * 6,) * 6)
    with pytest.raises(ValidationError, match="6×6"):
        DecouplerConfig(m_rel=((1.0,) * 5,) * 6)
    with pytest.raises(ValidationError, match="\\(0, 1\\]"):
        DecouplerConfig(m_co=(0.0,) * 6)


def test_config_error_names_field() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_dict({"vehicle": {"preset": {}}, "decoupler": {"saturation": "bogus"}}, "f.toml")
    assert ei.value.path == "f.toml" and ei.value.field == "decoupler.saturation", f"field named: {ei.value}"
    with pytest.raises(ConfigError) as ei:
        config_from_dict({"vehicle": {"preset": {"tilt_deg": 70.0}}}, "f.toml")
    assert ei.value.field == "vehicle.preset.tilt_deg", f"field named: {ei.value}"


def test_partial_axis_section_keeps_that_axis_defaults():
    """[control.pitch] with only kp must not reset pitch's other gains to the generic AxisGains ones."""
    import tomllib

    from hexlink.config import ControlConfig, config_from_dict

    data = tomllib.loads((Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml").read_text())
    data["control"] = {"pitch": {"kp": 50.0}}
    pitch = config_from_dict(data).control.pitch
    default = ControlConfig().pitch
    assert pitch.kp == 50.0, "the given key is used"
    assert (pitch.kd, pitch.output_limit, pitch.integral_limit) == (
        default.kd,
        default.output_limit,
        default.integral_limit,
    ), f"the omitted keys keep pitch's defaults: {pitch}"
