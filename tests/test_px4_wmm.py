"""The PX4 face's magnetic field is PX4's own (sitl/px4_wmm.py; issue 20 § 3).

PX4 interpolates its World Magnetic Model tables bilinearly on a 10° grid. The field PX4 itself
computed at its SITL home, read off the PX4 SITL build the tests fly (issue 20): declination
3.41°, inclination 63.16°. The face had used 3.0°/63.5°, a ~0.4° heading bias for PX4.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from sitl import px4_wmm
from sitl.px4_face import Px4FaceConfig
from sitl.px4_wmm import PX4_SITL_HOME, WmmTables, field_at, tables_from_binary, tables_from_header
from sitl.px4_wmm_tables import TABLES


def test_the_field_at_px4s_home_is_the_one_px4_computes():
    f = field_at(*PX4_SITL_HOME)
    assert f.declination_deg == pytest.approx(3.41, abs=0.005)
    assert f.inclination_deg == pytest.approx(63.16, abs=0.005)
    assert 0.47 < f.strength_gauss < 0.49, "WMM total intensity near Zürich is about 48 000 nT"


def test_the_face_uses_it_unless_told_otherwise():
    assert Px4FaceConfig().mag_field() == field_at(*PX4_SITL_HOME)
    custom = Px4FaceConfig(mag_declination_deg=-2.0).mag_field()
    assert custom.declination_deg == -2.0 and custom.inclination_deg == field_at(*PX4_SITL_HOME).inclination_deg
    # elsewhere, the tables at that home: Sydney has an easterly declination of about 12.9°
    sydney = Px4FaceConfig(home_lat_deg=-33.87, home_lon_deg=151.21).mag_field()
    assert 12.0 < sydney.declination_deg < 14.0 and -66 < sydney.inclination_deg < -63


def test_ned_vector_points_north_east_and_down_by_the_angles():
    f = px4_wmm.MagField(10.0, 60.0, 0.5)
    n, e, d = f.ned_gauss()
    assert math.degrees(math.atan2(e, n)) == pytest.approx(10.0)
    assert math.degrees(math.atan2(d, math.hypot(n, e))) == pytest.approx(60.0)
    assert math.sqrt(n * n + e * e + d * d) == pytest.approx(0.5)


def _ramp_tables() -> WmmTables:
    """Tables whose counts are known functions of the grid index, to check the interpolation."""
    lat_rows = tuple(tuple(100 * i for _ in range(37)) for i in range(19))  # 100 counts per 10° of latitude
    lon_rows = tuple(tuple(10 * j for j in range(37)) for _ in range(19))  # 10 counts per 10° of longitude
    return WmmTables(lat_rows, lon_rows, lat_rows, 0.1, 0.1, 1.0)


def test_interpolation_is_bilinear_and_clamped_at_the_edges():
    t = _ramp_tables()
    f = field_at(-85.0, 0.0, t)
    assert f.declination_deg == pytest.approx(5.0)  # half-way between rows 0 and 1: 50 counts × 0.1
    assert field_at(12.5, 0.0, t).declination_deg == pytest.approx(102.5)  # 10.25 rows: 1025 counts
    assert field_at(0.0, -175.0, t).inclination_deg == pytest.approx(0.5)
    assert field_at(0.0, 180.0, t).inclination_deg == pytest.approx(36.0)  # the last column
    assert field_at(90.0, 0.0, t).declination_deg == pytest.approx(180.0)  # the last row
    assert field_at(95.0, 0.0, t) == field_at(90.0, 0.0, t)
    with pytest.raises(ValueError, match="finite"):
        field_at(math.nan, 0.0, t)


def test_tables_must_be_19_by_37():
    row = (0,) * 37
    with pytest.raises(ValueError, match="19×37"):
        WmmTables((row,) * 18, (row,) * 19, (row,) * 19, 1, 1, 1)


def test_a_px4_header_round_trips_through_the_generated_module(tmp_path):
    def block(name, table):
        rows = "\n".join("\t{ " + ", ".join(str(v) for v in r) + ", }," for r in table)
        return f"static constexpr const int16_t {name}_table[19][37] {{\n{rows}\n}};\n"

    header = (
        "static constexpr float SAMPLING_RES = 10;\n"
        + block("declination", TABLES.declination)
        + f"static constexpr float WMM_DECLINATION_SCALE_TO_DEGREES = {TABLES.declination_scale_deg!r}f;\n"
        + block("inclination", TABLES.inclination)
        + f"static constexpr float WMM_INCLINATION_SCALE_TO_DEGREES = {TABLES.inclination_scale_deg!r}f;\n"
        + block("totalintensity", TABLES.totalintensity)
        + f"static constexpr float WMM_TOTALINTENSITY_SCALE_TO_NANOTESLA = {TABLES.totalintensity_scale_nt!r}f;\n"
    )
    parsed = tables_from_header(header, TABLES.source)
    assert parsed == TABLES
    (tmp_path / "h.hpp").write_text(header)
    out = tmp_path / "tables.py"
    assert px4_wmm.main(["--header", str(tmp_path / "h.hpp"), "--source", TABLES.source, "--out", str(out)]) == 0
    ns: dict = {}
    exec(compile(out.read_text(), str(out), "exec"), ns)
    assert ns["TABLES"] == TABLES
    assert out.read_text() == Path(px4_wmm.__file__).with_name("px4_wmm_tables.py").read_text(), (
        "the bundled module is what the generator writes"
    )


def test_an_older_or_broken_header_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ValueError, match="older PX4 layout"):
        tables_from_header("static constexpr const int16_t declination_table[13][37] {\n};\n")
    bad = tmp_path / "old.hpp"
    bad.write_text("// Magnetic declination data in radians * 10^-4\n")
    assert px4_wmm.main(["--header", str(bad), "--out", str(tmp_path / "x.py")]) == 2
    assert "error: no declination_table" in capsys.readouterr().err
    assert not (tmp_path / "x.py").exists()


def test_the_bundled_tables_are_those_of_the_px4_the_tests_fly():
    binary = os.environ.get("HEXLINK_PX4_SITL")
    if not binary or not Path(binary).is_file():
        pytest.skip("HEXLINK_PX4_SITL is not set (the PX4 SITL build): the tables cannot be compared with it")
    assert tables_from_binary(Path(binary).read_bytes(), TABLES.source) == TABLES, (
        "PX4's tables differ from sitl/px4_wmm_tables.py: regenerate it with python -m sitl.px4_wmm --binary"
    )
