"""The simulator's MAVLink endpoint over real loopback UDP, driven by a client built on
hexlink.link.codec.Codec + hexlink.service.transport.UdpLink (not mavutil), and the CLI as a process."""

from __future__ import annotations

import csv
import math
import os
import random
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hexlink.config import load_config
from hexlink.link.codec import Codec, dialect
from hexlink.service.transport import UdpLink
from sitl.plant import CSV_COLUMNS
from sitl.server import SimServer

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "patent-hex.toml"
PERIOD_MS = 4  # default 250 Hz feedback


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Client:
    """A minimal daemon stand-in: Codec + UdpLink, waits with selectors."""

    def __init__(self, link: UdpLink):
        self.link = link
        self.codec = Codec(1, 191)
        self.sel = selectors.DefaultSelector()
        self.sel.register(link.fileno(), selectors.EVENT_READ)

    def send(self, msg) -> None:
        assert self.link.send(self.codec.encode(msg)), "client send failed"

    def send_raw(self, data: bytes) -> None:
        assert self.link.send(data), "client raw send failed"

    def heartbeat(self) -> None:
        self.send(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))

    def command(self, controls, time_usec=0, target=(1, 1), group=0) -> None:
        ctl = list(controls) + [0.0] * (8 - len(controls))
        self.send(dialect.MAVLink_set_actuator_control_target_message(time_usec, group, target[0], target[1], ctl))

    def messages(self, timeout_s: float):
        """Messages arriving within ``timeout_s`` (returns early on nothing new for that long)."""
        out = []
        while self.sel.select(timeout_s):
            got = False
            for data, _ in self.link.receive():
                out.extend(self.codec.decode(data))
                got = True
            if not got:
                break
        return out

    def until(self, pred, timeout_s: float = 5.0):
        """Collect messages until ``pred(msgs_so_far)`` holds."""
        out = []
        deadline = time.monotonic() + timeout_s
        while not pred(out):
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; got {[m.get_type() for m in out]}"
            if self.sel.select(min(left, 0.05)):
                for data, _ in self.link.receive():
                    out.extend(self.codec.decode(data))
        return out


def feedback_of(msgs):
    return [m for m in msgs if m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")]


def n_att(msgs) -> int:
    return sum(m.get_type() == "ATTITUDE_QUATERNION" for m in msgs)


class Running:
    """A SimServer serving from a thread, with a client connected to it."""

    def __init__(self, cfg, lockstep=True, log_path=None):
        self.port = free_port()
        self.server = SimServer(cfg, f"udpin:127.0.0.1:{self.port}", lockstep=lockstep, log_path=log_path)
        self.stop = threading.Event()

    def __enter__(self):
        self.server.__enter__()
        self.thread = threading.Thread(target=self.server.run, kwargs={"stop_event": self.stop, "poll_s": 0.02})
        self.thread.start()
        self.link = UdpLink(f"udpout:127.0.0.1:{self.port}").__enter__()
        return self.server, Client(self.link)

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.link.__exit__(None, None, None)
        self.server.__exit__(None, None, None)
        assert not self.thread.is_alive(), "server thread did not stop"


def check_pair(msgs, expect_ms):
    fb = feedback_of(msgs)
    assert [m.get_type() for m in fb] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"], (
        f"expected one pair, got {[m.get_type() for m in fb]}"
    )
    assert fb[0].time_boot_ms == fb[1].time_boot_ms == expect_ms, (
        f"time_boot_ms {fb[0].time_boot_ms}, {fb[1].time_boot_ms} != {expect_ms}"
    )
    return fb


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


def test_lockstep_one_pair_per_command_with_exact_period(cfg):
    with Running(cfg) as (srv, client):
        assert client.messages(0.1) == [], "lockstep server must be silent before it hears a peer"
        client.heartbeat()
        first = client.until(lambda ms: n_att(ms) >= 1)
        fb = check_pair(first, 0)
        assert fb[1].q1 == pytest.approx(1.0) and fb[0].z == 0.0, "starts level on the ground"
        src = [(m.get_srcSystem(), m.get_srcComponent()) for m in first]
        assert set(src) == {(1, 1)}, f"simulator must speak as (1, 1), got {set(src)}"
        for k in range(1, 41):
            client.command([0.3] * 6, time_usec=(k - 1) * PERIOD_MS * 1000)
            got = client.until(lambda ms: n_att(ms) >= 1)
            got += client.messages(0.003)  # anything extra would show up here
            check_pair(got, k * PERIOD_MS)
        assert srv.stats.commands == 40, f"accepted {srv.stats.commands} of 40 commands"
        assert srv.plant.steps == 40 * 4, f"plant advanced {srv.plant.steps} steps for 40 commands"
        assert srv.plant.omega_cmd == pytest.approx((0.3 * 1100.0,) * 6), "controls × Ω_max is the command"
        assert srv.stats.heartbeats_sent >= 1, "a heard peer gets HEARTBEAT"


def test_heartbeat_identity(cfg):
    with Running(cfg) as (srv, client):
        client.heartbeat()
        msgs = client.until(lambda ms: any(m.get_type() == "HEARTBEAT" for m in ms), timeout_s=3.0)
        hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
        assert (hb.type, hb.autopilot) == (dialect.MAV_TYPE_HEXAROTOR, dialect.MAV_AUTOPILOT_GENERIC), f"heartbeat {hb}"
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1), "heartbeat from (1, 1)"


def test_junk_interleaved_never_costs_a_valid_command(cfg):
    rng = random.Random(1)
    codec = Codec(1, 191)
    valid = codec.encode(dialect.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.2] * 8))
    with Running(cfg) as (srv, client):
        client.heartbeat()
        client.until(lambda ms: n_att(ms) >= 1)
        n_cmd, n_junk = 60, 0
        for k in range(1, n_cmd + 1):
            kind = k % 4
            if kind == 0:
                client.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120))))
            elif kind == 1:
                client.send_raw(valid[: rng.randrange(1, len(valid) - 1)])  # truncated frame
            elif kind == 2:
                bad = bytearray(valid)
                bad[-1] ^= 0xFF  # bad CRC
                client.send_raw(bytes(bad))
            else:
                client.send_raw(b"\xfd\x09\x00junk\xfe" + valid[:7])  # magic bytes, no frame
            n_junk += 1
            if k % 5 == 0:  # junk glued in front of a valid frame, same datagram
                client.send_raw(
                    b"\x00\xfd\x01garbage"
                    + codec.encode(dialect.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.2] * 8))
                )
                n_junk += 1
            else:
                client.command([0.2] * 6)
            got = client.until(lambda ms: n_att(ms) >= 1)
            check_pair(got, k * PERIOD_MS)
        assert srv.stats.commands == n_cmd, f"accepted {srv.stats.commands} of {n_cmd} valid commands"
        assert srv.decode_stats.bad_datagrams == n_junk, (
            f"counted {srv.decode_stats.bad_datagrams} bad datagrams, sent {n_junk}"
        )


def test_wrong_target_rejected_and_nonfinite_controls_counted(cfg):
    with Running(cfg) as (srv, client):
        client.heartbeat()
        client.until(lambda ms: n_att(ms) >= 1)
        client.command([0.5] * 6, target=(2, 1))
        client.command([0.5] * 6, target=(1, 7))
        client.command([0.5] * 6, group=1)
        assert feedback_of(client.messages(0.1)) == [], "rejected commands must not advance lockstep"
        assert srv.stats.rejected_commands == 3, f"rejected {srv.stats.rejected_commands} of 3"
        client.command([math.nan, 0.5, math.inf, -math.inf, 2.0, -1.0], target=(1, 0))
        check_pair(client.until(lambda ms: n_att(ms) >= 1), PERIOD_MS)
        assert srv.stats.nonfinite_controls == 3, f"counted {srv.stats.nonfinite_controls} non-finite controls"
        assert srv.plant.omega_cmd == (0.0, 550.0, 0.0, 0.0, 1100.0, 0.0), f"command {srv.plant.omega_cmd}"
        client.command([0.1] * 6, target=(0, 0))
        check_pair(client.until(lambda ms: n_att(ms) >= 1), 2 * PERIOD_MS)
        assert srv.stats.commands == 2, "(1, 0) and (0, 0) are accepted"


def test_esc_telemetry_reports_rotor_rpm(cfg):
    cfg_esc = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"esc_telemetry": True})})
    with Running(cfg_esc) as (srv, client):
        client.heartbeat()
        client.until(lambda ms: n_att(ms) >= 1)
        for _ in range(10):
            client.command([0.5] * 6)
            msgs = client.until(lambda ms: any(m.get_type() == "ESC_TELEMETRY_5_TO_8" for m in ms))
        esc = {m.get_type(): m for m in msgs}
        rpm = list(esc["ESC_TELEMETRY_1_TO_4"].rpm) + list(esc["ESC_TELEMETRY_5_TO_8"].rpm)[:2]
        # rotors from rest toward 550 rad/s for 40 ms with τ = 30 ms
        expect = 550.0 * (1 - math.exp(-0.040 / 0.03)) * 60 / (2 * math.pi)
        assert all(abs(r - expect) <= 1 for r in rpm), f"rpm {rpm} vs {expect:.1f}"


def test_real_time_mode_streams_feedback(cfg, tmp_path):
    log = tmp_path / "rt.csv"
    with Running(cfg, lockstep=False, log_path=log) as (srv, client):
        client.heartbeat()
        t0 = time.monotonic()
        msgs = client.until(lambda ms: n_att(ms) >= 25, timeout_s=5.0)
        wall = time.monotonic() - t0
        att = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE_QUATERNION"]
        steps = {b - a for a, b in zip(att, att[1:])}
        assert steps == {PERIOD_MS}, f"consecutive feedback must be one period apart, got {steps}"
        assert srv.stats.commands == 0, "no commands were sent"
    rows = list(csv.reader(log.open()))
    assert tuple(rows[0]) == CSV_COLUMNS, "CSV header"
    assert len(rows) > 25, f"CSV has {len(rows)} rows"
    assert float(rows[-1][0]) < 10 * wall + 1.0, "real-time mode ran far ahead of the wall clock"


def test_lockstep_resends_feedback_to_a_new_peer(cfg):
    with Running(cfg) as (srv, client):
        client.heartbeat()
        client.until(lambda ms: n_att(ms) >= 1)
        client.command([0.1] * 6)
        client.until(lambda ms: n_att(ms) >= 1)
        # a restarted daemon: a new socket, heard first by its HEARTBEAT
        with UdpLink(f"udpout:127.0.0.1:{srv.local_address[1]}") as link2:
            c2 = Client(link2)
            c2.heartbeat()
            check_pair(c2.until(lambda ms: n_att(ms) >= 1), PERIOD_MS)
            c2.command([0.1] * 6)
            check_pair(c2.until(lambda ms: n_att(ms) >= 1), 2 * PERIOD_MS)
        assert srv.stats.resent_feedback == 1, f"resent {srv.stats.resent_feedback}"


# ---------------------------------------------------------------------------------------------
# the CLI as a process


def _sitl(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        **kw,
    )


def test_cli_bad_config_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(CONFIG.read_text() + "\n[sim]\nfeedback_rate_hz = 300.0\n")
    p = _sitl("--config", str(bad))
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2, f"exit {p.returncode}, stderr {err!r}"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "sim.feedback_rate_hz" in lines[0] and str(bad) in lines[0], f"stderr {err!r}"


def test_cli_lockstep_duration_log_and_sigterm(tmp_path):
    port = free_port()
    log = tmp_path / "sim.csv"
    scen = tmp_path / "scenario.toml"
    scen.write_text("[scenario]\ninitial_position_ned_m = [0.0, 0.0, -2.0]\ninitial_hover = true\n")
    p = _sitl(
        "--config",
        str(CONFIG),
        "--listen",
        f"udpin:127.0.0.1:{port}",
        "--lockstep",
        "--log",
        str(log),
        "--duration",
        "0.2",
        "--scenario",
        str(scen),
    )
    try:
        with UdpLink(f"udpout:127.0.0.1:{port}") as link:
            client = Client(link)
            deadline = time.monotonic() + 20
            got = []
            while not got:  # the process may still be starting: keep greeting
                assert time.monotonic() < deadline and p.poll() is None, (
                    f"sitl did not answer: {p.stderr.read() if p.poll() is not None else ''}"
                )
                client.heartbeat()
                got = feedback_of(client.messages(0.2))
            assert got[0].z == -2.0 and got[0].time_boot_ms == 0, f"--scenario start at z = -2 m, got {got[0]}"
            for k in range(1, 51):
                client.command([0.2] * 6)
                client.until(lambda ms: n_att(ms) >= 1)
        assert p.wait(10) == 0, f"--duration 0.2 should end with exit 0, got {p.returncode}"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    rows = list(csv.DictReader(log.open()))
    assert len(rows) == 51, f"51 feedback periods (t = 0 … 0.2 s) expected in the log, got {len(rows)}"
    assert float(rows[-1]["t_s"]) == pytest.approx(0.2), "last row at t = 0.2 s"
    assert float(rows[-1]["omega_cmd_1_rad_s"]) == pytest.approx(220.0), "logged command is controls × Ω_max"
    assert float(rows[0]["omega_1_rad_s"]) > 600.0, "hover start: rotors spinning at t = 0"

    # real time, stopped by SIGTERM → exit 0. Sent once the simulator answers (its handlers are
    # installed before it listens), not after a fixed sleep: on a starved core 1.5 s was not
    # always enough to get there, and the default SIGTERM ended it with -15 (issue 21)
    port = free_port()
    p = _sitl("--config", str(CONFIG), "--listen", f"udpin:127.0.0.1:{port}")
    try:
        with UdpLink(f"udpout:127.0.0.1:{port}") as link:
            client = Client(link)
            deadline = time.monotonic() + 20
            while not (client.sel.select(0.2) and list(link.receive())):  # one datagram is enough
                assert time.monotonic() < deadline and p.poll() is None, (
                    f"sitl did not answer: {p.stderr.read() if p.poll() is not None else ''}"
                )
                client.heartbeat()
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0, f"SIGTERM should give exit 0, got {p.returncode}"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
