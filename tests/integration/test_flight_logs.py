"""Flight logs of a real flight: the daemon's .tlog read by pymavlink, the per-tick log, and
``hexlink plot`` drawing PNGs from both.

One standard-mission flight (sitl.demo's script, lockstep simulator, ``hexlink run``
subprocess) with ``logging.tlog_path`` and ``logging.tick_log_path`` set; the ground station
also walks the parameter protocol (list, read, an accepted set, a refused set) mid-flight, so
the tlog holds every message type of INTERFACE.md that a flight uses.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hexlink import cli
from hexlink.link.codec import dialect as mav
from hexlink.service.ticklog import read_tick_log
from sitl import demo
from sitl.mission import Mission

from .conftest import AIRFRAMES, OVERRIDES

VEHICLE = (1, 1)
DAEMON = (1, 191)
GCS = (255, 190)
#: INTERFACE.md's message types a flight uses, and who sends each.
EXPECTED = {
    "HEARTBEAT": {VEHICLE, DAEMON, GCS},
    "LOCAL_POSITION_NED": {VEHICLE},
    "ATTITUDE_QUATERNION": {VEHICLE},
    "SET_ACTUATOR_CONTROL_TARGET": {DAEMON},
    "SET_POSITION_TARGET_LOCAL_NED": {GCS},
    "SET_ATTITUDE_TARGET": {GCS},
    "COMMAND_LONG": {GCS},
    "COMMAND_ACK": {DAEMON},
    "ACTUATOR_OUTPUT_STATUS": {DAEMON},
    "STATUSTEXT": {DAEMON},
    "PARAM_REQUEST_LIST": {GCS},
    "PARAM_REQUEST_READ": {GCS},
    "PARAM_SET": {GCS},
    "PARAM_VALUE": {DAEMON},
}
N_PARAMS = 18  # <AXIS>_<GAIN>: 6 axes × KP, KI, KD
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class Logged:
    def __init__(self, m: Mission, tlog: Path, ticks: Path, pitch_kp: float):
        self.tlog = tlog
        self.ticks = ticks
        self.pitch_kp = pitch_kp
        self.texts = m.statustexts()
        self.rc = m.proc.returncode
        self.daemon_log = (m.workdir / "daemon.log").read_text()


@pytest.fixture(scope="module")
def logged(tmp_path_factory) -> Logged:
    out = tmp_path_factory.mktemp("flight-logs")
    tlog, ticks = out / "flight.tlog", out / "ticks.csv"
    overrides = dict(OVERRIDES, logging={"tlog_path": str(tlog), "tick_log_path": str(ticks)})
    with Mission(AIRFRAMES["patent-hex"], overrides=overrides, workdir=out) as m:
        sysid, compid = m.cfg.link.system_id, m.cfg.link.component_id
        kp = float(m.cfg.control.pitch.kp)
        demo.script(m)
        m.at(3.0, lambda: m.send(mav.MAVLink_param_request_list_message(sysid, compid)))
        m.at(3.5, lambda: m.send(mav.MAVLink_param_request_read_message(sysid, compid, b"PITCH_KP", -1)))
        m.at(
            4.0,
            lambda: m.send(mav.MAVLink_param_set_message(sysid, compid, b"PITCH_KP", kp, mav.MAV_PARAM_TYPE_REAL32)),
        )
        m.at(
            4.5,
            lambda: m.send(mav.MAVLink_param_set_message(sysid, compid, b"PITCH_KP", 1e9, mav.MAV_PARAM_TYPE_REAL32)),
        )
        m.run_until(demo.END_S)
        m.idle(0.2)
    m.proc.wait(5)
    return Logged(m, tlog, ticks, kp)


def _read_with_pymavlink(path: Path) -> list:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    try:
        while (msg := conn.recv_match()) is not None:
            msgs.append(msg)
    finally:
        conn.close()
    return msgs


@pytest.fixture(scope="module")
def tlog_messages(logged) -> list:
    assert logged.tlog.exists() and logged.tlog.stat().st_size > 0, (
        f"the daemon wrote {logged.tlog}:\n{logged.daemon_log[-2000:]}"
    )
    return _read_with_pymavlink(logged.tlog)


def test_flight_ran_and_daemon_closed_cleanly(logged):
    assert logged.rc == 0, f"the daemon exited 0 on SIGTERM (so the logs were flushed and closed), got {logged.rc}"
    assert "IDLE->DISARMED: disarm command" in logged.texts, f"the mission flew to the end: {logged.texts}"


def test_tlog_opens_with_pymavlink_and_holds_every_interface_message(tlog_messages):
    msgs = tlog_messages
    assert not any(m.get_type() == "BAD_DATA" for m in msgs), (
        f"every record decodes: {Counter(m.get_type() for m in msgs if m.get_type() == 'BAD_DATA')}"
    )
    senders: dict[str, set] = {}
    for m in msgs:
        senders.setdefault(m.get_type(), set()).add((m.get_srcSystem(), m.get_srcComponent()))
    missing = sorted(set(EXPECTED) - set(senders))
    assert not missing, (
        f"the tlog holds every INTERFACE.md message type of the flight; missing {missing}, has {sorted(senders)}"
    )
    for name, who in EXPECTED.items():
        assert who <= senders[name], (
            f"{name} recorded from {sorted(who)} (both links), found from {sorted(senders[name])}"
        )
    stamps = [m._timestamp for m in msgs]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "tlog timestamps never go backwards"
    assert 0 < stamps[-1] - stamps[0] < 600, (
        f"timestamps are wall-clock seconds of the flight ({stamps[-1] - stamps[0]:.1f} s)"
    )


def test_tlog_has_one_record_per_frame(tlog_messages):
    n = Counter(m.get_type() for m in tlog_messages)
    assert n["LOCAL_POSITION_NED"] == n["ATTITUDE_QUATERNION"], f"feedback pairs recorded whole: {n}"
    # one SET_ACTUATOR_CONTROL_TARGET answers every ATTITUDE_QUATERNION (INTERFACE.md), each recorded once
    assert abs(n["SET_ACTUATOR_CONTROL_TARGET"] - n["ATTITUDE_QUATERNION"]) <= 1, (
        "one command per feedback, each recorded once: "
        f"{n['SET_ACTUATOR_CONTROL_TARGET']} vs {n['ATTITUDE_QUATERNION']}"
    )
    periods = demo.END_S / 0.004  # at least the 66 s flight at ≥ 250 Hz would be ~16 500 rows
    assert n["ATTITUDE_QUATERNION"] > 0.5 * periods, (
        f"a whole flight's feedback is recorded ({n['ATTITUDE_QUATERNION']})"
    )
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM  # the mission runner may add commands of its own
    cmds = [m for m in tlog_messages if m.get_type() == "COMMAND_LONG" and m.command == arm]
    from_gcs = [m for m in cmds if m.get_srcSystem() == 255]
    forwarded = [m for m in cmds if m.get_srcComponent() == 191 and (m.target_system, m.target_component) == (1, 1)]
    n_ack = sum(1 for m in tlog_messages if m.get_type() == "COMMAND_ACK" and m.command == arm)
    # the ground station's arm and disarm, each forwarded to the autopilot (the simulator plays
    # one); all four recorded once and each acknowledged once (daemon → GCS, autopilot → daemon)
    assert len(from_gcs) == 2 and len(forwarded) == 2 and len(cmds) == 4, (
        f"arm and disarm from the GCS, each forwarded once: {len(from_gcs)} + {len(forwarded)} of {len(cmds)}"
    )
    assert n_ack == 4, f"every command acknowledged once: {n_ack} ACKs"


def test_tlog_parameter_protocol(logged, tlog_messages):
    values = [m for m in tlog_messages if m.get_type() == "PARAM_VALUE"]
    names = {m.param_id for m in values}
    assert len(names) == N_PARAMS and "PITCH_KP" in names, (
        f"PARAM_REQUEST_LIST answered with every gain: {sorted(names)}"
    )
    assert all(m.param_count == N_PARAMS for m in values), "param_count is the table's size"
    kp = [m.param_value for m in values if m.param_id == "PITCH_KP"]
    # list (1) + read (1) + accepted set (1) + refused set (1, unchanged)
    assert len(kp) == 4, f"PITCH_KP answered for list, read, set and refused set: {kp}"
    assert all(v == pytest.approx(logged.pitch_kp, rel=1e-6) for v in kp), (
        f"the refused set leaves PITCH_KP at {logged.pitch_kp}: {kp}"
    )
    assert any(t.startswith("rejected:") for t in logged.texts), (
        f"the refused set is reported by STATUSTEXT: {logged.texts}"
    )


def test_tick_log_has_one_row_per_flying_tick(logged, tlog_messages):
    log = read_tick_log(logged.ticks)
    n_cmd = sum(1 for m in tlog_messages if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET")
    assert 0.5 * n_cmd < len(log) <= n_cmd, f"one tick-log row per flying tick ({len(log)} rows, {n_cmd} ticks in all)"
    t = log.columns["t_s"]
    assert np.all(np.diff(t) > 0), "tick times increase"
    assert t[0] >= 1.0 - 0.1 and t[-1] <= demo.END_S, f"rows span the flight after take-off ({t[0]:.2f}..{t[-1]:.2f} s)"
    assert np.isfinite(np.column_stack(list(log.columns.values()))).all(), "every value is finite"
    assert log.meta_float("omega_max_rad_s") and log.meta_float("omega_min_rad_s") is not None, (
        f"rotor limits in the header: {log.meta}"
    )


def _check_pngs(printed: str, out: Path, want: set[str]) -> None:
    files = [Path(line) for line in printed.splitlines() if line.strip()]
    assert files, f"hexlink plot printed the PNGs it wrote: {printed!r}"
    names = {f.name for f in files}
    assert want <= names, f"plots {sorted(want)} drawn, got {sorted(names)}"
    from matplotlib.image import imread

    for f in files:
        assert f.parent == out and f.exists(), f"{f} written into {out}"
        data = f.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, f"{f.name} is a non-empty PNG ({len(data)} bytes)"
        img = imread(f)
        assert img.shape[0] > 100 and img.shape[1] > 100 and float(np.std(img[..., :3])) > 0.01, (
            f"{f.name} has something drawn on it ({img.shape}, std {np.std(img[..., :3]):.3f})"
        )


def test_plot_from_tlog(logged, tmp_path, capsys):
    out = tmp_path / "tlog-plots"
    rc = cli.main(["plot", str(logged.tlog), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, f"hexlink plot on the tlog exits 0, got {rc}"
    _check_pngs(printed, out, {"messages.png", "dofs.png", "rotors.png"})


def test_plot_from_tick_log(logged, tmp_path, capsys):
    out = tmp_path / "tick-plots"
    rc = cli.main(["plot", str(logged.ticks), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, f"hexlink plot on the tick log exits 0, got {rc}"
    _check_pngs(printed, out, {"dofs.png", "rotors.png", "saturation.png"})
