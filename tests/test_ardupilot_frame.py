"""`hexlink export ardupilot-frame`: ArduPilot's 6DoF scripting frame from hexlink's geometry.

The script is run with lupa against a fake ``Motors_6DoF`` that records its calls; the factors
it passes are compared with rotor contributions worked out here by hand from the config's rotor
positions, axes and spins (cross products written out, not hexlink.core.geometry), in
ArduPilot's axes and signs, per axis scaled as the module documents (roll/pitch/yaw to 0.5,
throttle/forward/right to 1)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

lupa = pytest.importorskip("lupa")

from hexlink import cli
from hexlink.config import config_from_dict, load_config
from hexlink.core.geometry import effectiveness_matrix
from hexlink.tools.ardupilot_frame import ardupilot_rows, export_frame, mixer_factors

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("patent-hex.toml", "tilted-hex.toml")
AXES = ("roll", "pitch", "yaw", "throttle", "forward", "right")


def run_script(text: str, init_ok: bool = True) -> dict:
    """Execute the frame script against fakes of ArduPilot's bindings; what it called."""
    lua = lupa.LuaRuntime(unpack_returned_tuples=True)
    calls = {"add_motor": [], "init": [], "forward": [], "lateral": [], "frame": []}
    py_add = lambda _self, *a: calls["add_motor"].append(tuple(a))
    py_init = lambda _self, n: (calls["init"].append(n), init_ok)[1]
    make = lua.eval(
        """function(add, init, fwd, lat, frame)
             Motors_6DoF = {add_motor = add, init = init}
             attitude_control = {set_forward_enable = fwd, set_lateral_enable = lat}
             motors = {set_frame_string = frame}
           end"""
    )
    make(
        py_add,
        py_init,
        lambda _s, b: calls["forward"].append(b),
        lambda _s, b: calls["lateral"].append(b),
        lambda _s, t: calls["frame"].append(t),
    )
    lua.execute(text)
    return calls


def hand_contributions(cfg) -> np.ndarray:
    """Per rotor (rows) the ArduPilot-axis contribution per Ω²: moment about x, y, z, force up,
    forward, right — from position p, unit axis n and spin s: F = k1 n, M = k1 p×n − s k2 n."""
    v = cfg.vehicle
    k1, k2 = v.thrust_coeff, v.drag_coeff
    rows = []
    for r in v.rotors:
        px, py, pz = r.position_m
        nx, ny, nz = r.thrust_axis
        s = 1.0 if r.spin == "ccw" else -1.0
        cx = py * nz - pz * ny
        cy = pz * nx - px * nz
        cz = px * ny - py * nx
        mx, my, mz = k1 * cx - s * k2 * nx, k1 * cy - s * k2 * ny, k1 * cz - s * k2 * nz
        rows.append((mx, my, mz, -k1 * nz, k1 * nx, k1 * ny))
    return np.array(rows)


@pytest.mark.parametrize("name", CONFIGS)
def test_factors_reproduce_B_per_axis(name):
    path = ROOT / "config" / name
    cfg = load_config(path)
    calls = run_script(export_frame(cfg, source=str(path)))
    assert calls["init"] == [6], "init(6) once"
    assert [c[0] for c in calls["add_motor"]] == list(range(6)), "motor_num 0..5 = rotors 1..6"
    assert all(c[7] is False for c in calls["add_motor"]), "fixed-pitch rotors are not reversible"
    assert [c[8] for c in calls["add_motor"]] == [1, 2, 3, 4, 5, 6], "testing order = rotor number"
    assert calls["forward"] == [False] and calls["lateral"] == [False], "tilts like a copter by default"
    assert calls["frame"] and "hexlink" in calls["frame"][0]
    got = np.array([c[1:7] for c in calls["add_motor"]], dtype=float)

    C = hand_contributions(cfg)  # rotors × axes
    # the documented precondition for "factors = B's columns": the axes' contributions are orthogonal
    G = C.T @ C
    d = np.sqrt(np.diag(G))
    assert np.allclose(G / np.outer(d, d), np.eye(6), atol=1e-9), f"{name}: rows of B orthogonal"
    want = C / np.max(np.abs(C), axis=0) * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    assert np.allclose(got, want, atol=6e-7), f"{name}: factors vs hand-computed contributions\n{got}\n{want}"
    for j, axis in enumerate(AXES):
        peak = 0.5 if j < 3 else 1.0
        assert max(abs(got[:, j])) == pytest.approx(peak, abs=1e-6), f"{name}: {axis} scaled to {peak}"


@pytest.mark.parametrize("name", CONFIGS)
def test_signs_follow_ardupilots_motor_matrix(name):
    """AP_MotorsMatrix: roll factor = cos(angle + 90°) = −y/r, pitch = cos(angle) = x/r, yaw +1
    for a ccw rotor, throttle ≥ 0 — for the dominant terms of an arm at azimuth `angle`."""
    cfg = load_config(ROOT / "config" / name)
    F = mixer_factors(effectiveness_matrix(cfg.vehicle))
    for i, r in enumerate(cfg.vehicle.rotors):
        x, y, _ = r.position_m
        rr = math.hypot(x, y)
        if abs(y) > 0.5 * rr:
            assert np.sign(F[i, 0]) == np.sign(-y), f"{name} rotor {i + 1}: roll sign (y = {y:.2f})"
        if abs(x) > 0.5 * rr:
            assert np.sign(F[i, 1]) == np.sign(x), f"{name} rotor {i + 1}: pitch sign (x = {x:.2f})"
        assert F[i, 3] > 0.0, f"{name} rotor {i + 1}: throttle up"
    if name == "patent-hex.toml":  # untilted about the arm: yaw from the drag torque, by spin
        for i, r in enumerate(cfg.vehicle.rotors):
            assert np.sign(F[i, 2]) == (1 if r.spin == "ccw" else -1), f"rotor {i + 1}: yaw sign by spin"


def _asymmetric_cfg() -> dict:
    d = tomllib.loads((ROOT / "config" / "patent-hex.toml").read_text())
    d["vehicle"]["preset"].update(
        {"azimuths_deg": [-70.0, -125.0, -175.0, 130.0, 55.0, 5.0], "arm_length_m": [0.3, 0.26, 0.33, 0.3, 0.28, 0.31]}
    )
    return d


def test_mixer_decouples_an_uneven_frame_where_transpose_would_not():
    cfg = config_from_dict(_asymmetric_cfg())
    B = effectiveness_matrix(cfg.vehicle)
    A = ardupilot_rows(B)
    F = mixer_factors(B)
    M = A @ F  # axis response to a unit demand on each axis
    off = M - np.diag(np.diag(M))
    assert np.max(np.abs(off)) < 1e-9 * np.max(np.abs(M)), "a demand on one axis moves only that axis"
    assert np.all(np.diag(M) > 0), "in the demanded direction"
    T = A.T / np.max(np.abs(A.T), axis=0)
    MT = A @ T
    coupling = np.max(np.abs(MT - np.diag(np.diag(MT))) / np.abs(np.diag(MT))[None, :])
    assert coupling > 0.05, f"the transpose would couple axes here ({coupling:.3f}): the test tells pinv from Bᵀ"


def test_script_asserts_when_init_fails():
    cfg = load_config(ROOT / "config" / "patent-hex.toml")
    with pytest.raises(lupa.LuaError, match="did not accept 6 motors"):
        run_script(export_frame(cfg, source="x.toml"), init_ok=False)


def test_lateral_thrust_option():
    cfg = load_config(ROOT / "config" / "patent-hex.toml")
    calls = run_script(export_frame(cfg, source="x.toml", lateral_thrust=True))
    assert calls["forward"] == [True] and calls["lateral"] == [True]


def test_cli_writes_the_script(tmp_path, capsys):
    cfg_path = ROOT / "config" / "tilted-hex.toml"
    assert cli.main(["export", "ardupilot-frame", "--config", str(cfg_path)]) == 0
    printed = capsys.readouterr().out
    out = tmp_path / "hexlink-frame.lua"
    assert cli.main(["export", "ardupilot-frame", "--config", str(cfg_path), "--out", str(out)]) == 0
    assert out.read_text() == printed, "--out writes what stdout shows"
    assert len(run_script(printed)["add_motor"]) == 6
    assert (
        cli.main(["export", "ardupilot-frame", "--config", str(cfg_path), "--out", str(tmp_path / "no" / "x.lua")]) == 1
    )


@pytest.mark.parametrize(
    "content, field",
    [
        (None, "(file)"),  # missing file
        ("[vehicle]\nmass_kg = -1\n", "vehicle.mass_kg"),
        ("not toml [[[", "(file)"),
        ("untilted", "vehicle.rotors"),  # plain hexacopter: no lateral force, not 6DoF
    ],
)
def test_cli_bad_config_is_exit_2_with_one_line(tmp_path, capsys, content, field):
    path = tmp_path / "bad.toml"
    if content == "untilted":
        d = tomllib.loads((ROOT / "config" / "patent-hex.toml").read_text())
        d["vehicle"]["preset"]["tilt_deg"] = 0.0
        import json

        # write the same airframe untilted as TOML by hand (no TOML writer in the stdlib)
        v = d["vehicle"]
        pre = v.pop("preset")
        lines = ["[vehicle]"] + [f"{k} = {json.dumps(x)}" for k, x in v.items()] + ["[vehicle.preset]"]
        lines += [f"{k} = {json.dumps(x)}" for k, x in pre.items()]
        path.write_text("\n".join(lines) + "\n")
    elif content is not None:
        path.write_text(content)
    assert cli.main(["export", "ardupilot-frame", "--config", str(path)]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and str(path) in lines[0], cap.err
    assert cap.out == "", "nothing written on error"


def test_motor_params_make_ardupilots_thrust_model_hexlinks():
    """By hand for patent-hex (six rotors tilted 20° radially, all throttle factors 1): upward
    force per rotor at Ω_max = k1·Ω_max²·cos 20° = 8.5e-6 · 1100² · 0.93969 = 9.665 N, so hover
    needs the thrust fraction F = m·g / (6 · 9.665 N) = 19.613 / 57.99 = 0.3382 = u²; ArduPilot's
    u = s + (1 − s)·√t with s = 150/1100 gives √t = (√F − s)/(1 − s), t = 0.2657."""
    from hexlink.tools.ardupilot_frame import motor_params

    cfg = load_config(str(ROOT / "config" / "patent-hex.toml"))
    B = effectiveness_matrix(cfg.vehicle)
    assert np.allclose(mixer_factors(B)[:, 3], 1.0), "the symmetric frame's throttle factors are all 1"
    s = 150.0 / 1100.0
    F = 2.0 * 9.80665 / (6 * 8.5e-6 * 1100.0**2 * math.cos(math.radians(20.0)))
    t = ((math.sqrt(F) - s) / (1.0 - s)) ** 2
    p = motor_params(cfg)
    assert abs(t - 0.2657) < 5e-4, f"the hand value: {t:.4f}"
    assert abs(p["MOT_THST_HOVER"] - t) < 1e-4, (p, t)
    assert p["MOT_THST_EXPO"] == 1.0 and p["MOT_SPIN_MAX"] == 1.0 and p["MOT_BAT_VOLT_MAX"] == 0.0
    assert p["MOT_HOVER_LEARN"] == 0.0, "ArduPilot cannot learn its hover throttle while hexlink flies"
    assert abs(p["MOT_SPIN_MIN"] - s) < 1e-4
    text = export_frame(cfg, source="config/patent-hex.toml")
    assert f"--   MOT_THST_HOVER {p['MOT_THST_HOVER']:g}" in text, "the script's header lists them"
    run_script(text)  # still a valid script
