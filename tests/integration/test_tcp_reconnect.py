"""Integration (issue 10 §1): the real daemon flies over a TCP vehicle link that drops in
flight and comes back; the flight goes on after the reconnect.

The simulator speaks UDP, so a relay in this test stands in for a TCP MAVLink server (as
ArduPilot SITL on 5760, or mavlink-router): it accepts the daemon's ``tcp:`` connection, cuts
the byte stream into frames (one datagram each) for the simulator and writes the simulator's
datagrams back into the stream. At a set simulated time it closes the connection and accepts
the daemon's reconnect.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hexlink.link.stream import StreamDecoder
from sitl.mission import Mission

pytestmark = pytest.mark.integration


# The daemon's feedback timeout is wall time: a full collection in this process (the worker
# holds every earlier test's objects) must not pause the relay and the lockstep past it. The
# e2e tests' module fixture (autouse, module scope), reused here.
from e2e.conftest import no_gc_pauses  # noqa: E402, F401

CONFIG = Path(__file__).resolve().parents[2] / "config" / "patent-hex.toml"


class TcpRelay(threading.Thread):
    """TCP server (one client) ↔ UDP to the simulator. ``drop()`` closes the client; for
    ``hold_s`` of wall time after it, a reconnect is accepted and closed at once (the server is
    away), so the gap the daemon sees is at least ``hold_s``, whatever its backoff."""

    def __init__(self, sim_address: tuple[str, int], hold_s: float = 0.0):
        super().__init__(daemon=True)
        self.sim_address = sim_address
        self.hold_s = hold_s
        self._held_until = 0.0
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.client: socket.socket | None = None
        self.accepted = 0
        self._drop = threading.Event()
        self._halt = threading.Event()
        self.decoder = StreamDecoder()

    def drop(self) -> None:
        self._drop.set()

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
        for s in (self.client, self.listener, self.udp):
            if s is not None:
                s.close()

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.listener, selectors.EVENT_READ, "accept")
        sel.register(self.udp, selectors.EVENT_READ, "udp")
        while not self._halt.is_set():
            if self._drop.is_set() and self.client is not None:
                self._drop.clear()
                sel.unregister(self.client)
                self.client.close()
                self.client = None
                self.decoder.reset()
                self._held_until = time.monotonic() + self.hold_s
            for key, _ in sel.select(0.01):
                if key.data == "accept":
                    conn, _ = self.listener.accept()
                    if self.client is not None or time.monotonic() < self._held_until:
                        conn.close()
                        continue
                    conn.setblocking(False)
                    self.client = conn
                    self.accepted += 1
                    sel.register(conn, selectors.EVENT_READ, "tcp")
                elif key.data == "udp":
                    data, _ = self.udp.recvfrom(65535)
                    if self.client is not None:
                        try:
                            self.client.sendall(data)
                        except OSError:
                            pass
                elif key.data == "tcp":
                    try:
                        data = self.client.recv(65536)
                    except OSError:
                        data = b""
                    if not data:
                        sel.unregister(self.client)
                        self.client.close()
                        self.client = None
                        continue
                    for msg in self.decoder.feed(data):  # one frame per datagram, as the simulator parses
                        self.udp.sendto(msg.get_msgbuf(), self.sim_address)


def _fly_with_a_drop(tmp_path: Path, feedback_timeout_s: float, end_s: float = 13.0, hold_s: float = 0.0):
    sim_port = _free_port()
    relay = TcpRelay(("127.0.0.1", sim_port), hold_s=hold_s)
    # the daemon's vehicle link goes to the relay (the last --vehicle on its command line wins)
    m = Mission(
        CONFIG,
        overrides={"failsafe": {"feedback_timeout_s": feedback_timeout_s}},
        workdir=tmp_path,
        sim_port=sim_port,
        daemon_args=("--vehicle", f"tcp:127.0.0.1:{relay.port}"),
    )
    relay.start()
    try:
        with m:
            m.arm(0.5)
            m.goto(1.0, 0.0, 0.0, -2.0)
            m.at(5.0, relay.drop)
            m.goto(7.0, 1.0, 0.0, -2.0)
            m.run_until(end_s)
            if end_s <= 5.0:  # a failsafe ("stop") answers nothing: serve the links, do not wait for progress
                m.idle(hold_s + 2.0)  # the server's absence, then the daemon's reconnect
            m.settle()
    finally:
        relay.stop()
    return m, relay


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_flight_goes_on_after_a_tcp_reconnect(tmp_path):
    m, relay = _fly_with_a_drop(tmp_path, feedback_timeout_s=3.0)
    log = (tmp_path / "daemon.log").read_text()
    assert relay.accepted >= 2, f"the daemon reconnected ({relay.accepted} connections)\n{log[-1500:]}"
    assert "retrying in" in log, f"the daemon says the link dropped and retries:\n{log[-1500:]}"
    texts = m.statustexts()
    assert not any("FAILSAFE" in t for t in texts), f"a gap shorter than the timeout is no failsafe: {texts}"
    t, pose, _, _ = m.trace.arrays()
    after = pose[t > 12.0]
    assert after.size, "the flight went on after the drop"
    assert np.max(np.abs(after[:, 0] - 1.0)) < 0.02 and np.max(np.abs(after[:, 2] + 2.0)) < 0.02, (
        f"the x step after the reconnect settled: x {after[-1, 0]:.3f}, z {after[-1, 2]:.3f}"
    )


def test_a_gap_longer_than_the_timeout_is_a_failsafe(tmp_path):
    # The server stays away 3 s, three times the 1 s timeout. (It was a 0.05 s timeout against
    # the ~0.1 s of the daemon's first retry: beside the real-autopilot tests a lockstep step
    # took longer than 0.05 s of wall time, and the failsafe came at 2.1 s, before the drop. Then
    # 0.5 s: fresh-clone run y2, one core loaded beside a real-autopilot flight, gave a premature
    # "feedback lost" 0.7 s into the flight, and the lockstep stalled before the drop. The cyclic
    # GC is off here too (no_gc_pauses), as in the e2e tests.)
    m, relay = _fly_with_a_drop(tmp_path, feedback_timeout_s=1.0, end_s=5.0, hold_s=3.0)
    assert relay.accepted >= 2
    assert any(t.startswith("FLYING->FAILSAFE: feedback lost") for t in m.statustexts()), m.statustexts()
