"""`hexlink plot`: non-empty PNGs from a synthetic tick log and a synthetic tlog; clear errors."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from hexlink.core.frames import euler_to_quat
from hexlink.link.codec import Codec, dialect
from hexlink.service.ticklog import TickLogWriter
from hexlink.service.tlog import TlogWriter
from hexlink.tools.plot import PlotError, plot_log, run_plot

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0_US = 1_700_000_000_000_000


def _assert_pngs(files, names):
    got = sorted(f.name for f in files)
    assert got == sorted(names), f"PNGs written: {got}"
    for f in files:
        data = f.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, f"{f.name}: a non-empty PNG ({len(data)} bytes)"


@pytest.fixture(scope="module")
def tick_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("tick") / "ticks.csv"
    with TickLogWriter(path, omega_min_rad_s=150.0, omega_max_rad_s=1100.0) as w:
        for k in range(200):
            t = k * 0.01
            sp = np.array([1.0, 0.0, -2.0, 0.1, 0.0, 0.5])
            st = sp * (1 - math.exp(-t))
            u = np.array([0.1, 0.0, -19.6, 0.01, 0.0, 0.02]) * math.exp(-t)
            om = np.full(6, 540.0) + 50 * math.sin(t)
            sat = k % 50 < 5
            scale = np.where(sat, 0.7, 1.0) * np.ones(6)
            w.write(t, sp, st, u, u * 0.1, om, sat, scale)
    return path


@pytest.fixture(scope="module")
def tlog(tmp_path_factory):
    """Both links of a short hover: feedback, setpoints, commands, rotor speeds, ESC telemetry."""
    path = tmp_path_factory.mktemp("tlog") / "flight.tlog"
    fc, dmn, gcs = Codec(1, 1), Codec(1, 191), Codec(255, 190)
    with TlogWriter(path, append=False) as w:
        w.write(
            gcs.encode(
                dialect.MAVLink_set_position_target_local_ned_message(
                    0, 1, 191, 1, 2552, 0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.2, 0
                )
            ),
            T0_US,
        )
        q_sp = euler_to_quat(0.05, 0.1, 0.2)
        w.write(
            gcs.encode(dialect.MAVLink_set_attitude_target_message(0, 1, 191, 71, list(q_sp), 0, 0, 0, 0)),
            T0_US + 500_000,
        )
        for k in range(100):
            t_us = T0_US + 10_000 * k
            tb = 10 * k
            w.write(
                fc.encode(
                    dialect.MAVLink_local_position_ned_message(
                        tb,
                        0.0,
                        0.0,
                        -k / 100,
                        0,
                        0,
                        -0.01,
                    )
                ),
                t_us,
            )
            q = euler_to_quat(0.0, 0.001 * k, 0.002 * k)
            w.write(fc.encode(dialect.MAVLink_attitude_quaternion_message(tb, *q, 0, 0, 0, [0, 0, 0, 0])), t_us + 1)
            w.write(
                dmn.encode(dialect.MAVLink_set_actuator_control_target_message(tb * 1000, 0, 1, 1, [0.5] * 6 + [0, 0])),
                t_us + 2,
            )
            if k % 5 == 0:
                w.write(
                    dmn.encode(
                        dialect.MAVLink_actuator_output_status_message(tb * 1000, 0b111111, [550.0] * 6 + [0.0] * 26)
                    ),
                    t_us + 3,
                )
                rpm = [int(550 / (2 * math.pi / 60))] * 4
                w.write(
                    fc.encode(
                        dialect.MAVLink_esc_telemetry_1_to_4_message([0] * 4, [0] * 4, [0] * 4, [0] * 4, rpm, [0] * 4)
                    ),
                    t_us + 4,
                )
    return path


def test_tick_log_plots(tick_log, tmp_path):
    files = plot_log(tick_log, tmp_path / "out")
    _assert_pngs(files, ["dofs.png", "wrench.png", "rotors.png", "saturation.png"])


def test_tlog_plots(tlog, tmp_path):
    files = plot_log(tlog, tmp_path / "out", omega_min_rad_s=150, omega_max_rad_s=1100)
    _assert_pngs(files, ["messages.png", "dofs.png", "rotors.png", "controls.png"])


def test_tlog_with_only_heartbeats_still_plots_what_it_holds(tmp_path):
    path = tmp_path / "hb.tlog"
    with TlogWriter(path, append=False) as w:
        for k in range(3):
            w.write(Codec(1, 1).encode(dialect.MAVLink_heartbeat_message(13, 0, 0, 0, 3, 3)), T0_US + k * 1_000_000)
    files = plot_log(path, tmp_path / "out")
    _assert_pngs(files, ["messages.png"])


def test_run_plot_cli_entry_and_errors(tick_log, tmp_path, capsys):
    assert run_plot(SimpleNamespace(log=str(tick_log), out=str(tmp_path / "o"))) == 0, "good log: exit 0"
    assert "rotors.png" in capsys.readouterr().out, "prints the files written"

    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"hello, not a log\n" * 10)
    for bad in (junk, tmp_path / "missing.tlog"):
        assert run_plot(SimpleNamespace(log=str(bad), out=str(tmp_path / "o2"))) == 2, f"{bad.name}: exit 2"
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("hexlink plot: "), f"one clear line: {err!r}"
    assert not (tmp_path / "o2").exists(), "no output directory for a log that cannot be plotted"

    empty = tmp_path / "empty.csv"
    with TickLogWriter(empty):
        pass
    with pytest.raises(PlotError, match="no rows"):
        plot_log(empty, tmp_path / "o3")
