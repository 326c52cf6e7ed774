"""`hexlink check` and `hexlink inspect`: exit codes, one-line errors, the JSON report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexlink import cli
from hexlink.config import load_config
from hexlink.core import geometry

ROOT = Path(__file__).resolve().parent.parent
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
TILTED_HEX = ROOT / "config" / "tilted-hex.toml"

GOOD_VEHICLE = """
[vehicle]
mass_kg = 2.0
[vehicle.preset]
tilt_deg = 20.0
"""

ROTOR = '[[vehicle.rotors]]\nposition_m = [0.3, 0.0, 0.0]\nthrust_axis = [0.0, 0.0, -1.0]\nspin = "ccw"\n'

# (id, file text or None for a missing file, expected field, a word of the problem)
BAD = [
    ("missing-file", None, "(file)", "cannot read"),
    ("bad-toml", "[vehicle\nmass_kg = 2\n", "(file)", "not valid TOML"),
    ("no-vehicle", "[decoupler]\nsaturation = 'clip'\n", "vehicle", "required"),
    ("no-rotors-or-preset", "[vehicle]\nmass_kg = 2.0\n", "vehicle.rotors", "preset"),
    ("wrong-type", GOOD_VEHICLE.replace("mass_kg = 2.0", 'mass_kg = "heavy"'), "vehicle.mass_kg", "number"),
    ("out-of-bounds", GOOD_VEHICLE.replace("tilt_deg = 20.0", "tilt_deg = 75.0"), "vehicle.preset.tilt_deg", "60"),
    ("negative-mass", GOOD_VEHICLE.replace("mass_kg = 2.0", "mass_kg = -1.0"), "vehicle.mass_kg", "greater than"),
    ("rotor-count", "[vehicle]\n" + ROTOR * 5, "vehicle.rotors", "exactly six"),
    ("singular-flat", GOOD_VEHICLE.replace("tilt_deg = 20.0", "tilt_deg = 0.0"), "decoupler.Map'_", "rank"),
    ("unknown-key", GOOD_VEHICLE + "wingspan_m = 3\n", "vehicle.preset.wingspan_m", "not permitted"),
    ("unknown-section", GOOD_VEHICLE + "[autopilot]\nmode = 1\n", "autopilot", "not permitted"),
    (
        "cannot-hover",
        GOOD_VEHICLE.replace("mass_kg = 2.0", "mass_kg = 30.0"),
        "vehicle.omega_max_rad_s",
        "cannot hover",
    ),
    ("given-without-m_co", GOOD_VEHICLE + "[decoupler]\nsource = 'given'\n", "decoupler.source", "needs both"),
    ("bad-priority", GOOD_VEHICLE + "[decoupler]\npriority = [['x', 'y']]\n", "decoupler.priority", "exactly once"),
]


@pytest.mark.parametrize("text, field, word", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_check_bad_config_exits_2_with_one_line(tmp_path: Path, capsys, text, field: str, word: str) -> None:
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    rc = cli.main(["check", str(path)])
    err = capsys.readouterr().err
    assert rc == 2, f"exit code 2 expected, got {rc}; stderr: {err!r}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"exactly one line on stderr, got {lines}"
    assert str(path) in lines[0], f"the line names the file: {lines[0]}"
    assert f": {field}" in lines[0], f"the line names the field {field!r}: {lines[0]}"
    assert word.lower() in lines[0].lower(), f"the line says what is wrong ({word!r}): {lines[0]}"


@pytest.mark.parametrize("path", [PATENT_HEX, TILTED_HEX], ids=["patent-hex", "tilted-hex"])
def test_check_good_configs_exit_0(path: Path, capsys) -> None:
    rc = cli.main(["check", str(path)])
    out = capsys.readouterr()
    assert rc == 0, f"{path.name} is a good config: {out.err}"
    assert "ok" in out.out, f"check prints ok: {out.out!r}"


def test_check_singular_geometry_as_a_subprocess(tmp_path: Path) -> None:
    path = tmp_path / "flat.toml"
    path.write_text(GOOD_VEHICLE.replace("tilt_deg = 20.0", "tilt_deg = 0.0"))
    p = subprocess.run(
        [sys.executable, "-m", "hexlink.cli", "check", str(path)], capture_output=True, text=True, cwd=ROOT
    )
    assert p.returncode == 2, f"flat hexarotor: exit 2, got {p.returncode}: {p.stderr}"
    assert len(p.stderr.strip().splitlines()) == 1 and "decoupler.Map'_1 (x)" in p.stderr, (
        f"one line naming Map'_1: {p.stderr!r}"
    )


KEYS = [
    "vehicle",
    "B",
    "M_rel",
    "M_co",
    "Map",
    "xi",
    "a_dot_xi",
    "cond",
    "hover_omega_rad_s",
    "max_hover_pitch_deg",
    "max_hover_roll_deg",
]
KEYS += ["lateral_force_at_hover_n", "yaw_moment_at_hover_n_m", "warnings", "rank_reduced"]


def _inspect_json(path: Path, capsys) -> dict:
    rc = cli.main(["inspect", "--json", str(path)])
    out = capsys.readouterr().out
    assert rc == 0, f"inspect exits 0 on {path.name}"
    return json.loads(out)


@pytest.mark.parametrize(
    "path, cond_lo, cond_hi", [(PATENT_HEX, 55, 66), (TILTED_HEX, 4, 7)], ids=["patent-hex", "tilted-hex"]
)
def test_inspect_json(path: Path, cond_lo: float, cond_hi: float, capsys) -> None:
    r = _inspect_json(path, capsys)
    missing = [k for k in KEYS if k not in r]
    assert not missing, f"keys missing from the report: {missing}"
    cfg = load_config(path)
    B = geometry.effectiveness_matrix(cfg.vehicle)
    np.testing.assert_allclose(
        np.array(r["B"]), B, rtol=1e-12, atol=0, err_msg="B in the report = effectiveness_matrix"
    )
    np.testing.assert_allclose(np.array(r["Map"]), B, rtol=1e-12, atol=0, err_msg="derived Map = B")
    assert cond_lo < r["cond"] < cond_hi, f"{path.name}: cond {r['cond']} outside ({cond_lo}, {cond_hi})"
    assert r["rank_reduced"] == [5] * 6, f"every Map'_j has rank 5: {r['rank_reduced']}"
    xi = np.array(r["xi"])
    for j in range(6):
        others = np.delete(B, j, 0) @ xi[j]
        assert np.max(np.abs(others)) < 1e-12 * np.abs(B).max(), f"ξ̂_{j + 1} in the null space of Map'_{j + 1}"
        assert abs(np.linalg.norm(xi[j]) - 1) < 1e-12, f"ξ̂_{j + 1} has unit length"
        assert abs(B[j] @ xi[j] - r["a_dot_xi"][j]) < 1e-12 * np.abs(B[j]).max(), f"a_{j + 1}·ξ̂_{j + 1} consistent"
    v = cfg.vehicle
    w = np.array(r["hover_omega_rad_s"])
    np.testing.assert_allclose(
        B @ w**2, [0, 0, -v.mass_kg * 9.80665, 0, 0, 0], atol=1e-9, err_msg="hover speeds give the hover wrench"
    )
    assert 1.0 < r["max_hover_pitch_deg"] < 45 and 1.0 < r["max_hover_roll_deg"] < 45, "plausible hover tilt limits"
    assert r["vehicle"] == json.loads(json.dumps(v.explicit())), "vehicle = the explicit form"


def test_inspect_flags_weak_yaw_only_for_radial_tilt(capsys) -> None:
    radial = _inspect_json(PATENT_HEX, capsys)
    tangential = _inspect_json(TILTED_HEX, capsys)
    assert any("weak yaw" in w for w in radial["warnings"]), f"radial tilt: yaw from drag only: {radial['warnings']}"
    assert not any("weak yaw" in w for w in tangential["warnings"]), (
        f"tangential tilt has yaw: {tangential['warnings']}"
    )
    ratio = tangential["yaw_moment_at_hover_n_m"]["+yaw"] / radial["yaw_moment_at_hover_n_m"]["+yaw"]
    assert ratio > 5, f"tangential tilt gives far more yaw at hover ({ratio:.1f}×)"


def test_inspect_text_mentions_every_section(capsys) -> None:
    rc = cli.main(["inspect", str(PATENT_HEX)])
    out = capsys.readouterr().out
    assert rc == 0, "inspect exits 0"
    for word in [
        "B [",
        "M_rel",
        "M_co",
        "Map",
        "rank 5",
        "ξ̂",
        "condition number",
        "hover rotor speeds",
        "pitch",
        "roll",
        "lateral",
        "yaw moment",
    ]:
        assert word in out, f"text report lacks {word!r}"
    hand = math.sqrt(2.0 * 9.80665 / (6 * 8.5e-6 * math.cos(math.radians(20))))
    assert f"{hand:.1f}" in out, f"hover speed {hand:.1f} rad/s printed"


def test_inspect_bad_geometry_exits_2(tmp_path: Path, capsys) -> None:
    path = tmp_path / "flat.toml"
    path.write_text(GOOD_VEHICLE.replace("tilt_deg = 20.0", "tilt_deg = 0.0"))
    rc = cli.main(["inspect", "--json", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and "decoupler.Map'_" in err and str(path) in err, f"inspect on a flat hex: {rc} {err!r}"
