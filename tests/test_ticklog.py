"""Per-tick CSV: header with units, rows round-trip, flush on close and per second of data."""

from __future__ import annotations

import numpy as np
import pytest

from hexlink.service.ticklog import COLUMNS, TickLogError, TickLogWriter, looks_like_tick_log, read_tick_log


def _row(k: int):
    sp = np.array([1.0, 2.0, -3.0, 0.1, -0.2, 0.3]) + k
    st = sp - 0.01
    u = np.array([0.5, -0.5, -19.6, 0.01, -0.02, 0.003])
    du = u * 0.1
    om = np.array([500.0, 510, 520, 530, 540, 550])
    sc = [1.0, 1.0, 1.0, 0.8, 0.8, 0.5]
    return k * 0.004, sp, st, u, du, om, k % 2 == 1, sc, 1.0 + 0.01 * k


def test_header_names_carry_units():
    for name in (
        "t_s",
        "sp_x_m",
        "sp_pitch_rad",
        "yaw_rad",
        "u_x_n",
        "u_roll_n_m",
        "du_yaw_n_m",
        "omega_1_rad_s",
        "omega_6_rad_s",
        "sat",
        "scale_x",
        "scale_yaw",
        "hover_thrust_scale",
        "reference_scale",
    ):  # noqa: E501
        assert name in COLUMNS, f"column {name} present"
    assert len(COLUMNS) == 1 + 6 * 4 + 6 + 1 + 6 + 1 + 4 + 1, f"column count {len(COLUMNS)}"
    assert COLUMNS.index("sp_pitch_rad") == 4, "DOF order x, y, z, pitch, roll, yaw"


def test_roundtrip_with_metadata(tmp_path):
    path = tmp_path / "ticks.csv"
    with TickLogWriter(path, omega_min_rad_s=150, omega_max_rad_s=1100, meta={"config": "a b\nc"}) as w:
        for k in range(10):
            w.write(*_row(k))
    log = read_tick_log(path)
    assert len(log) == 10, f"ten rows, got {len(log)}"
    assert log.meta_float("omega_min_rad_s") == 150.0 and log.meta_float("omega_max_rad_s") == 1100.0, (
        f"limits in header: {log.meta}"
    )
    assert log.meta["config"] == "a b c", "metadata values are kept on one line"
    assert log.columns["sp_z_m"][3] == pytest.approx(0.0), "sp_z at tick 3 = -3 + 3"
    assert log.columns["yaw_rad"][2] == pytest.approx(2.29), "state yaw at tick 2"
    assert list(log.columns["sat"][:4]) == [0, 1, 0, 1], "saturation flags"
    assert log.columns["scale_yaw"][0] == pytest.approx(0.5), "channel scale"
    assert log.columns["omega_6_rad_s"][9] == pytest.approx(550.0), "rotor speeds"
    assert log.columns["hover_thrust_scale"][7] == pytest.approx(1.07), "hover-thrust estimate per row"
    assert looks_like_tick_log(path), "recognised by its first line"


def test_buffered_and_flushed_every_second_of_data(tmp_path):
    path = tmp_path / "ticks.csv"
    w = TickLogWriter(path)
    assert not path.exists(), "nothing is opened in __init__"
    with w:
        w.write(*_row(0))  # first row flushes (nothing written before)
        for k in range(1, 100):  # 0.4 s of ticks: kept in memory
            w.write(*_row(k))
        assert len(read_tick_log(path)) == 1, "rows within one second of data stay buffered"
        for k in range(100, 300):  # past 1 s of tick time → flushed
            w.write(*_row(k))
        assert len(read_tick_log(path)) >= 250, "a second of data is flushed to the file"
    assert len(read_tick_log(path)) == 300, "close flushes the rest"


def test_bad_input(tmp_path):
    with TickLogWriter(tmp_path / "t.csv") as w:
        t, sp, st, u, du, om, sat, sc, _ = _row(0)
        with pytest.raises(ValueError, match="six"):
            w.write(t, sp[:5], st, u, du, om, sat, sc)
    with pytest.raises(ValueError, match="not open"):
        TickLogWriter(tmp_path / "u.csv").write(*_row(0))
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(TickLogError, match="not a hexlink tick log"):
        read_tick_log(other)


def test_truncated_last_row_is_dropped(tmp_path):
    path = tmp_path / "ticks.csv"
    with TickLogWriter(path) as w:
        for k in range(3):
            w.write(*_row(k))
    with open(path, "a") as f:
        f.write("0.02,1,2,")  # crash mid-row
    assert len(read_tick_log(path)) == 3, "the partial row is ignored"


def test_hover_thrust_scale_unknown_is_nan_and_version_1_files_still_read(tmp_path):
    path = tmp_path / "ticks.csv"
    with TickLogWriter(path) as w:
        w.write(*_row(0)[:8])  # a writer that does not know the estimate
    assert np.isnan(read_tick_log(path).columns["hover_thrust_scale"][0]), "not given → nan, not a made-up 1"
    old = tmp_path / "v1.csv"
    v1_columns = [c for c in COLUMNS if c not in ("hover_thrust_scale", "reference_scale")]
    old.write_text("# hexlink tick log v1\n" + ",".join(v1_columns) + "\n" + ",".join(["0.5"] * len(v1_columns)) + "\n")
    log = read_tick_log(old)
    assert len(log) == 1 and "hover_thrust_scale" not in log.columns, "a v1 log reads without the new column"
    with TickLogWriter(tmp_path / "g.csv") as w:
        w.write(*_row(0)[:8], 1.0, reference_scale=0.42)
    log = read_tick_log(tmp_path / "g.csv")
    assert log.columns["reference_scale"][0] == pytest.approx(0.42), "the governor's factor per row"
    assert np.isnan(read_tick_log(path).columns["reference_scale"][0]), "not given → nan"
