"""``hexlink run`` under a stand-in for systemd: a real AF_UNIX datagram socket as NOTIFY_SOCKET.

What systemd relies on (config/hexlink.service: Type=notify, WatchdogSec): READY=1 only once
the links are open, WATCHDOG=1 from the control loop itself (a stalled process stops the
pings), STOPPING=1 on SIGTERM and a clean exit 0 within the unit's TimeoutStopSec; SIGINT exits
0 too.

These run a real process on a machine that may be loaded (issue 21), so no assertion depends on
how promptly the scheduler runs it: an event ("the heartbeat arrives", "the daemon exits") is
waited for with the bound systemd itself applies or a generous one, and a rate is checked as a
count with a wide band (the throttle's upper bound cannot be broken by load, which only delays
pings; the lower one needs the daemon to run a quarter of the time). What must not happen at all
(a ping from a stopped process) is checked exactly.

"Links open at READY" is checked two ways: when READY arrives, the daemon process already owns
both UDP sockets (its /proc fds against /proc/net/udp) and each link's HEARTBEAT follows right
after; and when a link cannot be opened (its udpin port is taken), READY never comes.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from hexlink.link.codec import Codec

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "patent-hex.toml"
WATCHDOG_USEC = 200_000  # pings expected every 0.1 s (half of it)
#: the unit's stop timeout: systemd kills the daemon if SIGTERM has not stopped it by then
TIMEOUT_STOP_S = float(
    re.search(r"(?m)^TimeoutStopSec=(\d+)$", (ROOT / "config" / "hexlink.service").read_text()).group(1)
)
EVENT_WAIT_S = 5.0  # for things that must happen soon, however loaded the machine

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="AF_UNIX notify socket, /proc and SIGSTOP: Linux only"
)


class Daemon:
    """``hexlink run`` as a child, with its notify socket and the two peers it sends to."""

    def __init__(self, tmp: Path, *, vehicle: str | None = None, env: dict | None = None, config: Path = CONFIG):
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sockdir = tempfile.TemporaryDirectory(prefix="hexlink-notify-")  # sun_path ≤ 107 bytes
        self.notify_path = os.path.join(self._sockdir.name, "notify.sock")
        self.notify.bind(self.notify_path)
        self.peers = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.peers.append(s)
        p1, p2 = (s.getsockname()[1] for s in self.peers)
        environ = {
            k: v
            for k, v in os.environ.items()
            if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "HEXLINK_HEALTH_FILE")
        }
        environ.update(NOTIFY_SOCKET=self.notify_path, WATCHDOG_USEC=str(WATCHDOG_USEC), PYTHONUNBUFFERED="1")
        environ.update(env or {})
        self.log_path = tmp / "daemon.log"
        self.log = open(self.log_path, "w")
        cmd = [
            sys.executable,
            "-m",
            "hexlink.cli",
            "run",
            "--config",
            str(config),
            "--vehicle",
            vehicle or f"udpout:127.0.0.1:{p1}",
            "--gcs",
            f"udpout:127.0.0.1:{p2}",
        ]
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=environ, cwd=tmp)
        self.messages: list[tuple[float, str]] = []

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text()[-3000:]

    def recv(self, timeout_s: float) -> str | None:
        """The next notify datagram (also kept in :attr:`messages`), or None after ``timeout_s``."""
        self.notify.settimeout(timeout_s)
        try:
            data = self.notify.recv(4096)
        except (socket.timeout, BlockingIOError):
            return None
        text = data.decode()
        self.messages.append((time.monotonic(), text))
        return text

    def wait_for(self, key: str, timeout_s: float) -> str | None:
        """Read notify datagrams until one holds the line ``key`` (e.g. ``READY=1``)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.recv(left)
            if msg is None:
                return None
            if key in msg.splitlines():
                return msg
        return None

    def drain(self) -> list[str]:
        out = []
        while (msg := self.recv(0.0)) is not None:
            out.append(msg)
        return out

    def count(self, key: str, window_s: float) -> int:
        """How many datagrams holding ``key`` arrive within ``window_s``."""
        n = 0
        end = time.monotonic() + window_s
        while (left := end - time.monotonic()) > 0:
            msg = self.recv(left)
            if msg is not None and key in msg.splitlines():
                n += 1
        return n

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        self.notify.close()
        self._sockdir.cleanup()
        for s in self.peers:
            s.close()


@pytest.fixture
def start(tmp_path):
    started = []

    def _start(**kw) -> Daemon:
        where = tmp_path / f"d{len(started)}"
        where.mkdir()
        d = Daemon(where, **kw)
        started.append(d)
        return d

    yield _start
    for d in started:
        d.close()


def _udp_sockets_of(pid: int) -> int:
    """How many UDP (v4) sockets process ``pid`` holds open."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    with open(f"/proc/{pid}/net/udp") as f:
        udp = {line.split()[9] for line in f.readlines()[1:]}
    return len(inodes & udp)


def _heartbeat_within(sock: socket.socket, timeout_s: float) -> bool:
    codec = Codec(255, 190)
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            data = sock.recv(65535)
        except socket.timeout:
            return False
        if any(m.get_type() == "HEARTBEAT" for m in codec.decode(data)):
            return True
    return False


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def _wait_state(pid: int, want: str, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _state(pid) == want:
            return True
        time.sleep(0.005)
    return False


def test_ready_watchdog_stall_and_sigterm(start):
    d = start()
    ready = d.wait_for("READY=1", 20.0)
    assert ready is not None, (
        f"READY=1 arrives once the daemon is up; got {d.messages}, rc {d.proc.poll()}:\n{d.output()}"
    )
    n_udp = _udp_sockets_of(d.proc.pid)
    assert n_udp >= 2, f"when READY=1 arrives both UDP links are already open (daemon holds {n_udp} UDP sockets)"
    assert any(line.startswith("STATUS=links open") for line in ready.splitlines()), (
        f"READY carries a status line: {ready!r}"
    )
    for name, peer in zip(("vehicle", "gcs"), d.peers):
        assert _heartbeat_within(peer, EVENT_WAIT_S), f"the {name} link is open at READY: its HEARTBEAT arrives"

    # pings while the loop runs: every 0.1 s (WATCHDOG_USEC / 2), so nominally 20 in 2 s
    d.drain()
    n = d.count("WATCHDOG=1", 2.0)
    assert n >= 5, f"WATCHDOG=1 keeps arriving while the loop runs (every {WATCHDOG_USEC / 2e6} s): {n} in 2 s"
    assert n <= 30, f"WATCHDOG=1 is throttled to half of WATCHDOG_USEC, not sent every loop: {n} in 2 s"

    # a stalled loop stops the pings: the watchdog lives in the loop, not in a thread
    os.kill(d.proc.pid, signal.SIGSTOP)
    assert _wait_state(d.proc.pid, "T", EVENT_WAIT_S), "the daemon is stopped"
    d.drain()  # whatever was sent before the stop (a sent datagram is already queued)
    n = d.count("WATCHDOG=1", 0.6)
    assert n == 0, f"no WATCHDOG=1 while the process is stalled (SIGSTOP): {n} in 0.6 s"
    os.kill(d.proc.pid, signal.SIGCONT)
    assert d.wait_for("WATCHDOG=1", EVENT_WAIT_S) is not None, "WATCHDOG=1 resumes after SIGCONT"
    assert d.count("WATCHDOG=1", 1.0) >= 2, "and keeps coming after the resume"

    # SIGTERM: STOPPING=1, exit 0 before systemd would kill it (TimeoutStopSec)
    t0 = time.monotonic()
    d.proc.send_signal(signal.SIGTERM)
    stopping = d.wait_for("STOPPING=1", TIMEOUT_STOP_S)
    assert stopping is not None, f"STOPPING=1 arrives on SIGTERM; got {d.messages[-3:]}:\n{d.output()}"
    assert "SIGTERM" in stopping, f"STOPPING carries the reason: {stopping!r}"
    try:
        rc = d.proc.wait(max(0.0, TIMEOUT_STOP_S - (time.monotonic() - t0)))
    except subprocess.TimeoutExpired:
        pytest.fail(f"the daemon did not exit within TimeoutStopSec={TIMEOUT_STOP_S:g} s of SIGTERM:\n{d.output()}")
    assert rc == 0, f"exit code 0 on SIGTERM, got {rc}:\n{d.output()}"
    assert "stopping: SIGTERM" in d.output(), f"the daemon reports why it stops:\n{d.output()}"


def test_sigint_exits_0_with_stopping(start):
    d = start(env={"WATCHDOG_PID": "1"})  # the watchdog is meant for another process
    assert d.wait_for("READY=1", 20.0) is not None, f"READY=1 arrives:\n{d.output()}"
    n = d.count("WATCHDOG=1", 0.5)
    assert n == 0, f"WATCHDOG_PID names another process: no pings from this one ({n})"
    t0 = time.monotonic()
    d.proc.send_signal(signal.SIGINT)
    assert d.wait_for("STOPPING=1", TIMEOUT_STOP_S) is not None, f"STOPPING=1 arrives on SIGINT:\n{d.output()}"
    try:
        rc = d.proc.wait(max(0.0, TIMEOUT_STOP_S - (time.monotonic() - t0)))
    except subprocess.TimeoutExpired:
        pytest.fail(f"the daemon did not exit within TimeoutStopSec={TIMEOUT_STOP_S:g} s of SIGINT:\n{d.output()}")
    assert rc == 0, f"exit code 0 on SIGINT, got {rc}:\n{d.output()}"
    assert "Traceback" not in d.output(), f"SIGINT is a clean stop, not a KeyboardInterrupt:\n{d.output()}"


def test_no_ready_when_a_link_cannot_open(start):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        d = start(vehicle=f"udpin:127.0.0.1:{taken.getsockname()[1]}")
        try:
            rc = d.proc.wait(20.0)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the daemon exits when its vehicle port is taken:\n{d.output()}")
        msgs = d.drain()
        assert rc == 2, f"a link that cannot open is a usage error (exit 2), got {rc}:\n{d.output()}"
        assert not any("READY=1" in m.splitlines() for m in msgs), (
            f"READY=1 is never sent when a link cannot open: {msgs}"
        )
        out = d.output()
        assert "--vehicle: vehicle link" in out and "Address already in use" in out, (
            f"the daemon says why, in one line:\n{out}"
        )
        assert "Traceback" not in out, out
    finally:
        taken.close()


def test_no_ready_with_an_invalid_config(start, tmp_path):
    bad = tmp_path / "bad.toml"
    text = CONFIG.read_text()
    assert "\nmass_kg = " in text, "the airframe file sets mass_kg (the line this test breaks)"
    bad.write_text(re.sub(r"(?m)^mass_kg = .*$", "mass_kg = -1.0", text, count=1))
    d = start(config=bad)
    try:
        rc = d.proc.wait(20.0)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the daemon exits on an invalid config:\n{d.output()}")
    msgs = d.drain()
    assert rc == 2, f"an invalid config exits 2, got {rc}:\n{d.output()}"
    assert not any("READY=1" in m.splitlines() for m in msgs), f"READY=1 is never sent with an invalid config: {msgs}"
