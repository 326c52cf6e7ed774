"""Limits from the airframe (hexlink.core.limits, hexlink.config.build.control_limits): the
same numbers `hexlink inspect` reports × the margins; given values win and are marked."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest

from hexlink.config import config_from_dict, load_config
from hexlink.config.build import control_limits, control_params
from hexlink.core.limits import DESCENT_ACCEL_SHARE
from hexlink.tools.report import frame_report, run_inspect

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ["patent-hex", "tilted-hex", "uneven-hex"]


@pytest.mark.parametrize("name", CONFIGS)
def test_derived_limits_are_inspects_numbers_times_the_margins(name) -> None:
    cfg = load_config(ROOT / "config" / f"{name}.toml")
    r = frame_report(cfg)
    lim = control_limits(cfg)
    c, v = cfg.control, cfg.vehicle
    auth = r["authority_at_hover"]
    per_dof = {
        "x": v.mass_kg,
        "y": v.mass_kg,
        "z": v.mass_kg,
        "pitch": v.inertia_kg_m2[1],
        "roll": v.inertia_kg_m2[0],
        "yaw": v.inertia_kg_m2[2],
    }
    for j, dof in enumerate(("x", "y", "z", "pitch", "roll", "yaw")):
        # z +: less collective; only DESCENT_ACCEL_SHARE of the room toward Ω_min (issue 18)
        share = DESCENT_ACCEL_SHARE if dof == "z" else 1.0
        expect = auth[dof]["plus"] / per_dof[dof] * c.accel_margin * share
        assert lim.accel_pos[j] == pytest.approx(expect, rel=1e-12), dof
        assert lim.accel_neg[j] == pytest.approx(auth[dof]["minus"] / per_dof[dof] * c.accel_margin, rel=1e-12), dof
        jerk = max(lim.accel_pos[j], lim.accel_neg[j]) / (c.jerk_time_constants * v.motor_time_constant_s)
        assert lim.jerk[j] == pytest.approx(jerk, rel=1e-12), f"{dof}: jerk reaches the acceleration in n·τ"
    hp, hr = r["hover_pitch_deg"], r["hover_roll_deg"]
    assert lim.tilt_deg["nose_up"] == pytest.approx(hp["positive"] * c.tilt_margin, rel=1e-9)
    assert lim.tilt_deg["nose_down"] == pytest.approx(hp["negative"] * c.tilt_margin, rel=1e-9)
    assert lim.tilt_deg["roll_right"] == pytest.approx(hr["positive"] * c.tilt_margin, rel=1e-9)
    assert lim.tilt_deg["roll_left"] == pytest.approx(hr["negative"] * c.tilt_margin, rel=1e-9)
    # bundled configs carry no hand-copied accelerations: all derived
    assert all(lim.source[f"{d}.accel_pos"] == "derived" for d in ("x", "y", "z", "pitch", "roll", "yaw")), lim.source


def test_patent_hex_by_hand() -> None:
    """inspect: +x 6.746 N, −x 3.373 N, 2 kg → 3.373 and 1.687 m/s²; × 0.8 = 2.699 / 1.349."""
    lim = control_limits(load_config(ROOT / "config" / "patent-hex.toml"))
    assert lim.accel_pos[0] == pytest.approx(2.6985, abs=1e-3) and lim.accel_neg[0] == pytest.approx(1.3492, abs=1e-3)
    assert lim.tilt_deg["nose_down"] == pytest.approx(9.75 * 0.9, abs=0.01), "inspect: 9.75° nose down"


def _cfg(control: dict):
    raw = {"vehicle": {"preset": {"tilt_deg": 20.0}}, "control": control}
    return config_from_dict(raw)


def test_given_values_win_and_are_marked() -> None:
    cfg = _cfg(
        {
            "x": {"ref_accel_limit": [1.0, 0.5], "ref_jerk_limit": 7.0},
            "yaw": {"ref_accel_limit": 2.0},
            "tilt_nose_up_deg": 5.0,
        }
    )
    lim = control_limits(cfg)
    assert (lim.accel_pos[0], lim.accel_neg[0], lim.jerk[0]) == (1.0, 0.5, 7.0)
    assert lim.source["x.accel_pos"] == lim.source["x.jerk"] == "given"
    assert (lim.accel_pos[5], lim.accel_neg[5]) == (2.0, 2.0) and lim.source["yaw.accel_neg"] == "given"
    assert lim.source["y.accel_pos"] == "derived"
    assert lim.tilt_deg["nose_up"] == 5.0 and lim.source["tilt.nose_up"] == "given"
    # a derived jerk follows the acceleration actually used
    tau = cfg.vehicle.motor_time_constant_s
    assert lim.jerk[5] == pytest.approx(2.0 / (cfg.control.jerk_time_constants * tau))
    p = control_params(cfg)
    assert p.tilt_limits_rad[0] == pytest.approx(math.radians(5.0))
    assert p.limits[0].accel_neg == 0.5


def test_margin_scales_every_derived_acceleration() -> None:
    a = control_limits(_cfg({"accel_margin": 0.8}))
    b = control_limits(_cfg({"accel_margin": 0.4}))
    for x, y in zip(a.accel_pos + a.accel_neg, b.accel_pos + b.accel_neg):
        assert y == pytest.approx(x / 2.0, rel=1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        {"x": {"ref_accel_limit": 0.0}},
        {"x": {"ref_accel_limit": [1.0, -1.0]}},
        {"accel_margin": 1.5},
        {"tilt_nose_up_deg": 0.0},
        {"z": {"ref_velocity_limit": -1.0}},
    ],
)
def test_bad_limits_are_config_errors(bad) -> None:
    from hexlink.errors import ConfigError

    with pytest.raises(ConfigError):
        _cfg(bad)


def test_inspect_shows_each_limit_and_its_source() -> None:
    cfg = _cfg({"x": {"ref_accel_limit": 1.0}})
    buf = io.StringIO()
    run_inspect(cfg, False, buf)
    text = buf.getvalue()
    assert "accel +1 (given) −1 (given)" in text, text
    assert "(derived)" in text and "tilt: nose up" in text
    buf = io.StringIO()
    run_inspect(cfg, True, buf)
    r = json.loads(buf.getvalue())
    assert r["control_limits"]["x"]["accel_pos"] == {"value": 1.0, "source": "given"}
    assert r["control_limits"]["y"]["accel_pos"]["source"] == "derived"
    for key in ("max_hover_pitch_deg", "lateral_force_at_hover_n", "authority_at_hover", "warnings"):
        assert key in r, f"existing key {key} kept"


def test_inspect_says_whether_a_weak_rotor_still_hovers() -> None:
    """Rotor 1 at 70 %: the hover needs Ω₁² = Ω_h² / 0.7 if the others keep theirs (the system
    stays exactly solvable with that rotor's column scaled) — by hand 639.7 / √0.7 = 764.6 rad/s."""
    r = frame_report(load_config(ROOT / "config" / "patent-hex.toml"))
    w = r["hover_with_weak_rotor"][0]
    assert w["rotor"] == 1 and w["feasible"], w
    assert w["largest_omega_rad_s"] == pytest.approx(r["hover_omega_rad_s"][0] / math.sqrt(0.7), rel=1e-6)
    cfg = config_from_dict({"vehicle": {"omega_max_rad_s": 700.0, "preset": {"tilt_deg": 20.0}}})
    assert not frame_report(cfg)["hover_with_weak_rotor"][0]["feasible"], "700 rad/s cannot carry a 70 % rotor"
