"""Geometry → B, M_rel, M_co, hover helpers. Expected numbers are hand-derived here."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hexlink.config import RotorConfig, VehicleConfig, load_config
from hexlink.core import geometry
from hexlink.core.frames import GRAVITY_M_S2
from hexlink.errors import GeometryError

ROOT = Path(__file__).resolve().parent.parent
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
TILTED_HEX = ROOT / "config" / "tilted-hex.toml"

from patent_example import PRINTED_M_REL  # noqa: E402


def test_single_untilted_rotor_literal_column() -> None:
    # p = (0.2, -0.1, -0.05), n = (0, 0, -1), ccw, k1 = 2, k2 = 0.5. By hand:
    # force k1 n = (0, 0, -2); p × n = (0.1, 0.2, 0) -> k1 (p × n) = (0.2, 0.4, 0);
    # -s k2 n = (0, 0, 0.5). Moment (Mx, My, Mz) = (0.2, 0.4, 0.5) -> DOF (pitch=My, roll=Mx, yaw).
    B = geometry.effectiveness_from_arrays(
        np.array([[0.2, -0.1, -0.05]]), np.array([[0.0, 0.0, -1.0]]), np.array([1.0]), 2.0, 0.5
    )
    expected = np.array([[0.0], [0.0], [-2.0], [0.4], [0.2], [0.5]])
    assert B.shape == (6, 1), f"one rotor gives one column, got {B.shape}"
    np.testing.assert_allclose(B, expected, atol=1e-15, err_msg="hand-computed column of one untilted ccw rotor")


def test_single_tilted_cw_rotor_literal_column() -> None:
    # p = (0, 0.3, 0), n = (1/2, 0, -√3/2) (30° toward +x), cw (s = -1), k1 = 1, k2 = 0.1.
    # p × n = (0.3·(-√3/2), 0, -0.3·1/2) = (-0.15√3, 0, -0.15); -s k2 n = 0.1 n = (0.05, 0, -0.05√3).
    r3 = math.sqrt(3.0)
    B = geometry.effectiveness_from_arrays(
        np.array([[0.0, 0.3, 0.0]]), np.array([[0.5, 0.0, -r3 / 2]]), np.array([-1.0]), 1.0, 0.1
    )
    expected = np.array([0.5, 0.0, -r3 / 2, 0.0, -0.15 * r3 + 0.05, -0.15 - 0.05 * r3])
    np.testing.assert_allclose(B[:, 0], expected, atol=1e-15, err_msg="hand-computed column of one tilted cw rotor")


def _vehicle_from(pos, axes, spins, **kw) -> VehicleConfig:
    rotors = tuple(RotorConfig(position_m=tuple(p), thrust_axis=tuple(a), spin=s) for p, a, s in zip(pos, axes, spins))
    return VehicleConfig(rotors=rotors, **kw)


def test_effectiveness_matrix_reads_vehicle_columns_in_rotor_order() -> None:
    # Six identical untilted rotors at distinct positions; only rotor 4 is at (0, 0.4, 0) and cw.
    pos = [(0.3, 0, 0), (0.1, -0.2, 0), (-0.3, 0, 0), (0, 0.4, 0), (0.2, 0.2, 0), (-0.1, -0.1, 0)]
    spins = ["ccw", "cw", "ccw", "cw", "ccw", "cw"]
    v = _vehicle_from(pos, [(0, 0, -2.0)] * 6, spins, thrust_coeff=1e-5, drag_coeff=2e-7)
    B = geometry.effectiveness_matrix(v)
    # rotor 4: force (0,0,-1e-5); p×n = (0.4·-1, 0, 0) = (-0.4, 0, 0) -> Mx = -4e-6; yaw -s k2 n = +1·2e-7·(-1) = -2e-7
    np.testing.assert_allclose(
        B[:, 3],
        [0, 0, -1e-5, 0, -4e-6, -2e-7],
        atol=1e-20,
        err_msg="column 4 must be rotor 4 (axis normalised on load)",
    )


def test_patent_hex_structure_matches_printed_matrix_with_y_z_negated() -> None:
    v = load_config(PATENT_HEX).vehicle
    M_rel, M_co = geometry.structure_from_effectiveness(geometry.effectiveness_matrix(v))
    expected = PRINTED_M_REL.copy()
    expected[1:3] *= -1.0  # the patent's y and z point the other way from body FRD
    diff = np.abs(M_rel - expected)
    assert diff.max() < 0.03, f"derived M_rel departs from the printed one (y, z negated) by {diff.max():.4f}\n{M_rel}"
    assert diff.max() > 0.01, "the in-plane drag-torque term (≈0.023 at 20°) should make it differ somewhere"


def test_structure_rows_scaled_by_largest_entry_and_map_is_B() -> None:
    B = geometry.effectiveness_matrix(load_config(TILTED_HEX).vehicle)
    M_rel, M_co = geometry.structure_from_effectiveness(B)
    np.testing.assert_allclose(np.max(np.abs(M_rel), axis=1), 1.0, err_msg="each AIV row has a largest |entry| of 1")
    assert np.all(np.diag(M_co) > 0) and np.count_nonzero(M_co - np.diag(np.diag(M_co))) == 0, (
        "M_co is a positive diagonal"
    )
    np.testing.assert_allclose(
        geometry.mapping_matrix(M_co, M_rel), B, rtol=1e-14, atol=0, err_msg="Map = M_co·M_rel = B"
    )
    assert np.all(np.sign(M_rel) == np.sign(B)), "the AIV sign is the direction in which the rotor moves the DOF"


def test_zero_row_has_no_aiv() -> None:
    B = np.ones((6, 6))
    B[1] = 0.0
    with pytest.raises(GeometryError, match="DOF y") as ei:
        geometry.structure_from_effectiveness(B)
    assert ei.value.field == "vehicle.rotors", f"field named: {ei.value.field}"


def test_given_structure_warns_outside_patent_range() -> None:
    m_rel = PRINTED_M_REL.tolist()
    _, M_co, warns = geometry.given_structure(m_rel, [1e-5] * 6)
    assert warns == [], f"no warning inside 1e-6…0.1, got {warns}"
    np.testing.assert_array_equal(np.diag(M_co), [1e-5] * 6, err_msg="M_co diagonal as given")
    _, _, warns = geometry.given_structure(m_rel, [1e-5, 0.5, 1e-5, 1e-7, 1e-5, 1e-5])
    assert len(warns) == 2 and "m_co[1]" in warns[0] and "m_co[3]" in warns[1], f"two warnings expected: {warns}"


def test_level_hover_speeds_patent_hex_by_hand() -> None:
    cfg = load_config(PATENT_HEX)
    v = cfg.vehicle
    B = geometry.effectiveness_matrix(v)
    w2 = geometry.hover_omega2(B, geometry.hover_wrench_at_tilt(v.mass_kg))
    # symmetric: each rotor carries m g / 6 along z: k1 Ω² cos 20° = m g / 6
    expected = v.mass_kg * GRAVITY_M_S2 / (6 * v.thrust_coeff * math.cos(math.radians(20.0)))
    np.testing.assert_allclose(w2, expected, rtol=1e-12, err_msg="hover Ω² of the symmetric patent hexarotor")


def test_hover_wrench_tilted() -> None:
    m, g = 2.0, GRAVITY_M_S2
    u = geometry.hover_wrench_at_tilt(m, pitch_rad=math.radians(30.0))
    # nose up 30°: gravity in body = (-sin30, 0, cos30) g, thrust = -m × that
    np.testing.assert_allclose(
        u, [m * g * 0.5, 0, -m * g * math.sqrt(3) / 2, 0, 0, 0], atol=1e-12, err_msg="pitched hover wrench"
    )
    u = geometry.hover_wrench_at_tilt(m, roll_rad=math.radians(30.0))
    np.testing.assert_allclose(
        u, [0, -m * g * 0.5, -m * g * math.sqrt(3) / 2, 0, 0, 0], atol=1e-12, err_msg="rolled hover wrench"
    )


@pytest.mark.parametrize(("roll_deg", "pitch_deg", "yaw_deg"), [(0, 0, 0), (12, -7, 0), (-25, 18, 140), (5, 40, -90)])
def test_hover_wrench_at_tilt_matches_controls_at_attitude(roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
    """The two parametrisations of one quantity agree: roll/pitch (geometry, yaw-free) and a
    quaternion (control); yaw does not change the body force that balances gravity."""
    from hexlink.core.control import hover_controls_at_attitude
    from hexlink.core.frames import euler_to_quat

    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    np.testing.assert_allclose(
        geometry.hover_wrench_at_tilt(1.7, roll_rad=r, pitch_rad=p),
        hover_controls_at_attitude(1.7, euler_to_quat(r, p, y)),
        atol=1e-12,
        err_msg=f"roll {roll_deg}°, pitch {pitch_deg}°, yaw {yaw_deg}°",
    )


def _fits(B: np.ndarray, u: np.ndarray, lo: float, hi: float) -> bool:
    w2 = np.linalg.solve(B, u)
    return bool(np.all(w2 >= lo) and np.all(w2 <= hi))


@pytest.mark.parametrize("path", [PATENT_HEX, TILTED_HEX], ids=["patent-hex", "tilted-hex"])
@pytest.mark.parametrize("axis", ["pitch", "roll"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_max_static_hover_angle_is_the_edge(path: Path, axis: str, sign: float) -> None:
    v = load_config(path).vehicle
    B = geometry.effectiveness_matrix(v)
    lo, hi = v.omega_min_rad_s**2, v.omega_max_rad_s**2
    a = geometry.max_static_hover_angle(B, v.mass_kg, lo, hi, axis, sign)
    assert 1.0 < a < 60.0, f"{path.name} {axis} {sign:+}: implausible hover angle {a}"

    def wrench(deg: float) -> np.ndarray:
        r = math.radians(sign * deg)
        return geometry.hover_wrench_at_tilt(v.mass_kg, **({"pitch_rad": r} if axis == "pitch" else {"roll_rad": r}))

    assert all(_fits(B, wrench(d), lo, hi) for d in np.linspace(0, a - 1e-3, 50)), "every angle up to the edge must fit"
    assert not _fits(B, wrench(a + 1e-2), lo, hi), f"just past {a:.4f}° the hover must not fit"


def test_hover_authority_is_the_edge() -> None:
    v = load_config(PATENT_HEX).vehicle
    B = geometry.effectiveness_matrix(v)
    lo, hi = v.omega_min_rad_s**2, v.omega_max_rad_s**2
    u0 = geometry.hover_wrench_at_tilt(v.mass_kg)
    auth = geometry.hover_authority(B, np.linalg.solve(B, u0), lo, hi)
    for j in range(6):
        for sgn, t in ((1.0, auth.plus[j]), (-1.0, auth.minus[j])):
            e = np.zeros(6)
            e[j] = sgn
            assert t > 0, f"DOF {j} sign {sgn}: hover must leave some authority"
            assert _fits(B, u0 + (1 - 1e-9) * t * e, lo, hi), f"DOF {j} {sgn:+}: {t} must be attainable"
            assert not _fits(B, u0 + (1 + 1e-6) * t * e, lo, hi), f"DOF {j} {sgn:+}: beyond {t} must not be"
    # symmetric in yaw; radial tilt gives yaw from drag only: weak compared with tangential tilt
    t = load_config(TILTED_HEX).vehicle
    Bt = geometry.effectiveness_matrix(t)
    at = geometry.hover_authority(Bt, np.linalg.solve(Bt, u0), lo, hi)
    assert at.plus[5] > 5 * auth.plus[5], f"tangential tilt must give far more yaw: {at.plus[5]} vs {auth.plus[5]}"


def test_condition_numbers_of_the_two_configs() -> None:
    cp = np.linalg.cond(geometry.effectiveness_matrix(load_config(PATENT_HEX).vehicle))
    ct = np.linalg.cond(geometry.effectiveness_matrix(load_config(TILTED_HEX).vehicle))
    assert 55 < cp < 66, f"PATENT.md: radial 20° tilt has cond ≈ 60, got {cp}"
    assert 4 < ct < 7, f"PATENT.md: tangential 30° tilt has cond ≈ 6, got {ct}"
