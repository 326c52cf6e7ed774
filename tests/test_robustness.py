"""Hostile input, foreign sources, restarts and bad configuration (issue 6), fast versions.

The long runs are bench/robustness/fuzz.py (≥ 100,000 datagrams per port) and
bench/robustness/flood.py (20,000 datagrams/s for 10 s); these tests run the same harness
(bench/robustness/common.py) briefly.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.service.ticklog import read_tick_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench" / "robustness"))
import common  # noqa: E402

ROOT = common.ROOT


# ------------------------------------------------------------------------------- fuzzing


def test_fuzz_every_port_during_hover(tmp_path):
    r = common.run_fuzz(tmp_path, per_period=2, t_start=4.0, t_end=6.0)
    per_port = {p: sum(v for k, v in r["sent"].items() if k.startswith(p + "/")) for p in ("gcs", "vehicle", "foreign")}
    assert all(n >= 900 for n in per_port.values()), f"junk reached every port: {per_port}"
    assert all(v > 0 for v in r["sent"].values()), f"every kind of junk sent: {r['sent']}"
    assert r["alive"], "the daemon must stay up"
    assert not r["traceback"], "no exception may escape (Traceback in the daemon log)"
    assert r["actuators_ok"], r["actuators_why"]
    assert r["param_values"] == r["valid"]["param_requests"] > 100, (
        f"every valid frame hidden in the junk answered: {r['valid']} vs {r['param_values']}"
    )
    c = r["counters"]
    assert r["sim_resent_feedback"] == 0 and c["ticks"] == r["sim_feedback_sent"], (
        f"every feedback answered: {c['ticks']} ticks, {r['sim_feedback_sent']} sent, {r['sim_resent_feedback']} resent"
    )
    assert c["setpoints_accepted"] == 1 and c["setpoints_rejected"] == 0, f"junk never became a setpoint: {c}"
    assert c["foreign_address"] == per_port["foreign"], f"foreign-address junk dropped unread: {c}"
    assert r["hover_error_m"] < 0.02, f"hover error {100 * r['hover_error_m']:.2f} cm during the fuzz"


# ------------------------------------------------------------------------------- sources


def test_only_configured_sources_are_obeyed(tmp_path):
    stranger = Codec(77, 190)  # a ground station with a system id we were not configured for
    spoofer = Codec(9, 1)  # a "vehicle" with the wrong system id
    impostor = Codec(1, 1)  # the right system id, from the wrong address
    foreign = common.foreign_socket()
    m = common.hover_mission(tmp_path, {"logging": {"tick_log_path": str(tmp_path / "ticks.csv")}})
    setpoint = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 191, 1, 3576, 3.0, 0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    disarm = mav.MAVLink_command_long_message(1, 191, 400, 0, 0, 21196, 0, 0, 0, 0, 0)

    def bogus_feedback(codec: Codec) -> bytes:
        return codec.encode(mav.MAVLink_local_position_ned_message(0, 5.0, 5.0, -5.0, 0, 0, 0)) + codec.encode(
            mav.MAVLink_attitude_quaternion_message(0, 0.9, 0.3, 0.1, 0.1, 0, 0, 0)
        )

    with m:
        m.at(4.0, lambda: m.gcs.send(stranger.encode(setpoint), m.daemon_address))
        m.at(4.1, lambda: m.gcs.send(stranger.encode(disarm), m.daemon_address))
        m.at(4.2, lambda: m.server.link.send(bogus_feedback(spoofer), m.server.peer))
        m.at(4.3, lambda: common.send_quiet(foreign, bogus_feedback(impostor), m.server.peer))
        m.run_until(6.0)
        texts = m.statustexts()
        periods = m.server.stats.feedback_sent - m.server.stats.resent_feedback  # distinct samples sent
        period_ms = 1000.0 / m.cfg.sim.feedback_rate_hz
    foreign.close()
    c = common.daemon_counters(m)
    assert c["foreign_source"] == 4, f"stranger's 2 messages + spoofer's 2 frames counted: {c}"
    assert c["foreign_address"] == 1, f"the impostor's datagram dropped unread: {c}"
    # No extra control tick from spoofed feedback: a tick on it would sit in the tick log with the
    # spoofer's sample time (0 ms, "the clock went back") and position (5, 5, −5). Every tick in
    # flight is one of the simulator's samples, one per period, none twice, none left out. The
    # count is compared to the simulator's with the last sample allowed unread: the simulator sent
    # it when run_until ended, and whether the daemon read it before SIGTERM is scheduling.
    tl = read_tick_log(tmp_path / "ticks.csv").columns
    t_ms = np.round(tl["t_s"] * 1000.0)
    assert np.all(np.diff(t_ms) == period_ms), f"ticks not one per {period_ms} ms period: {np.unique(np.diff(t_ms))}"
    assert not np.any((tl["x_m"] > 1.0) | (tl["y_m"] > 1.0)), "a tick flew on the spoofed position"
    assert periods - 1 <= c["ticks"] <= periods, f"one tick per sample: {c['ticks']} ticks, {periods} samples sent"
    assert c["setpoints_accepted"] == 1, f"only our ground station's setpoint: {c}"
    assert len(common.answers(m, "COMMAND_ACK")) == 1, "only our arm command was acknowledged, not the stranger's"
    assert not any(t.startswith("rejected") or "->" in t for t in texts[2:]), f"ignored silently: {texts}"
    err = common.hover_error_m(m, 4.0, 6.0)
    assert err < 0.02, f"the vehicle did not move: {100 * err:.2f} cm"


# ------------------------------------------------------------------------------- restarts


def test_restarted_daemon_comes_up_disarmed_and_commands_zero(tmp_path):
    m = common.hover_mission(tmp_path)
    with m:
        m.run_until(3.0)
        old = m.proc
        old.send_signal(signal.SIGKILL)  # a crash mid-flight: no goodbye
        old.wait(5)
        m.daemon_log.close()
        m.daemon_log = open(tmp_path / "daemon-restarted.log", "w")
        m.proc = subprocess.Popen(old.args, stdout=m.daemon_log, stderr=subprocess.STDOUT)
        m.daemon_address = None
        m.wait_for_daemon()  # the new daemon's HEARTBEAT reaches the ground station
        restart_row = len(m.trace.t_s)
        m.run_until(m.server.plant.t_s + 1.5)
        before_arm = list(m.trace.omega_cmd[restart_row:])
        hb = [x for x in m.gcs_messages if x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 191][-1]
        m.arm(m.server.plant.t_s + 0.01)
        m.run_until(m.server.plant.t_s + 0.5)
        after_arm = m.trace.omega_cmd[-1]
    assert len(before_arm) > 300, f"the lockstep flight went on with the new daemon ({len(before_arm)} periods)"
    assert all(w == 0.0 for row in before_arm for w in row), "a restarted daemon commands zero until armed"
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mav.MAV_STATE_STANDBY, (
        "a restarted daemon reports disarmed STANDBY"
    )
    assert m.trace.pose[restart_row + len(before_arm) - 1][2] == pytest.approx(0.0, abs=1e-6), "it fell to the ground"
    omin = m.cfg.vehicle.omega_min_rad_s
    assert all(abs(w - omin) < 1e-3 for w in after_arm), f"armed again: idle at Ω_min, got {after_arm}"


# ------------------------------------------------------------------------------- bad configuration

GOOD = common.PATENT_HEX.read_text()


def _with(text: str, section: str, line: str) -> str:
    return (
        text.replace(f"[{section}]\n", f"[{section}]\n{line}\n", 1)
        if f"[{section}]\n" in text
        else text + f"\n[{section}]\n{line}\n"
    )


BAD_CONFIGS = [
    ("missing", lambda k: GOOD.split("[vehicle]")[0] + "[control]\nmax_tilt_deg = 20.0\n", "vehicle"),
    ("wrong-type", lambda k: GOOD.replace("mass_kg = 2.0", 'mass_kg = "heavy"'), "vehicle.mass_kg"),
    ("wrong-type-link", lambda k: _with(GOOD, "link", 'gcs_system_ids = "255"'), "link.gcs_system_ids"),
    ("out-of-bounds", lambda k: GOOD.replace("tilt_deg = 20.0", "tilt_deg = 75.0"), "vehicle.preset.tilt_deg"),
    ("out-of-bounds-failsafe", lambda k: _with(GOOD, "failsafe", "gcs_timeout_s = -1.0"), "failsafe.gcs_timeout_s"),
    ("bad-choice", lambda k: _with(GOOD, "failsafe", 'gcs_loss_action = "panic"'), "failsafe.gcs_loss_action"),
    ("unknown-field", lambda k: _with(GOOD, "link", "speed_of_light = 3"), "link.speed_of_light"),
    ("singular-geometry", lambda k: GOOD.replace("tilt_deg = 20.0", "tilt_deg = 0.0"), "decoupler.Map'_1"),
    ("key-required-without-file", lambda k: _with(GOOD, "signing", "required = true"), "signing.key_file"),
    ("key-missing", lambda k: _with(GOOD, "signing", f'required = true\nkey_file = "{k}.absent"'), "signing.key_file"),
    (
        "key-unreadable",
        lambda k: _with(GOOD, "signing", f'required = true\nkey_file = "{Path(k).parent}"'),
        "signing.key_file",
    ),
    ("key-open", lambda k: _with(GOOD, "signing", f'required = true\nkey_file = "{k}"'), "signing.key_file"),
]


@pytest.mark.parametrize("make, field", [b[1:] for b in BAD_CONFIGS], ids=[b[0] for b in BAD_CONFIGS])
def test_run_refuses_bad_configuration_before_the_loop_starts(tmp_path, make, field):
    key = tmp_path / "keys" / "key"
    key.parent.mkdir()
    key.write_bytes(bytes(range(1, 33)))
    key.chmod(0o644)  # open to others: only the key-open case points at it
    cfg = tmp_path / "bad.toml"
    cfg.write_text(make(str(key)))
    listen = [common.foreign_socket(), common.foreign_socket()]
    v, g = (s.getsockname()[1] for s in listen)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hexlink.cli",
            "run",
            "--config",
            str(cfg),
            "--vehicle",
            f"udpout:127.0.0.1:{v}",
            "--gcs",
            f"udpout:127.0.0.1:{g}",
        ],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=ROOT,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"exit 2 expected, got {p.returncode}: {p.stderr[-800:]}"
    assert len(lines) == 1, f"exactly one line on stderr: {lines}"
    assert f": {field}" in lines[0], f"the line names {field!r}: {lines[0]}"
    time.sleep(0.05)
    for s in listen:
        with pytest.raises(BlockingIOError):
            s.recvfrom(65535)  # not one datagram: the loop never started
        s.close()
