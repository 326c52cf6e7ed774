"""TCP links over loopback: the client reconnects with backoff through drops and refusals and
traffic resumes (no exception escapes); the listener serves one client at a time."""

from __future__ import annotations

import logging
import re
import socket
import time

import pytest

from hexlink.link.codec import Codec, mavlink2
from hexlink.link.stream import StreamDecoder
from hexlink.service.links import (
    LinkOpenError,
    LinkSelector,
    TcpClientLink,
    TcpServerLink,
    open_link,
)

CODEC = Codec(1, 1)


def hb(i: int) -> bytes:
    return CODEC.encode(mavlink2.MAVLink_heartbeat_message(2, 3, 0, i, 4, 3))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listen(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port))
    s.listen(4)
    return s


def pump(link, until, timeout_s: float = 5.0, decoder: StreamDecoder | None = None, out: list | None = None):
    """Drive one link as a loop would (selector, receive, service) until ``until()``."""
    deadline = time.monotonic() + timeout_s
    with LinkSelector([link]) as sel:
        while not until():
            now = time.monotonic()
            assert now < deadline, f"timed out: {link.describe()}"
            wait = max(0.0, min(0.05, link.service(now) - now))
            for ready in sel.select(wait):
                for data, _ in ready.receive():
                    if decoder is not None:
                        out.extend(m.custom_mode for m in decoder.feed(data))  # custom_mode carries i


def accept_while_pumping(srv: socket.socket, link) -> socket.socket:
    """Accept on the test's server while the link keeps running (it connects when its retry is due)."""
    srv.setblocking(False)
    box = []

    def accepted():
        try:
            box.append(srv.accept()[0])
        except BlockingIOError:
            return False
        return True

    pump(link, accepted)
    box[0].setblocking(True)
    return box[0]


def test_client_reconnects_after_drops_and_refusals_and_traffic_resumes(caplog):
    caplog.set_level(logging.INFO, logger="hexlink.link")
    port = free_port()
    srv = listen(port)
    link = open_link(f"tcp:127.0.0.1:{port}", name="vehicle")
    assert isinstance(link, TcpClientLink)
    got: list[int] = []
    dec = StreamDecoder()
    with link:
        for flight in range(3):
            conn = accept_while_pumping(srv, link)
            pump(link, lambda: link.connected)
            dec.reset()  # what the loop does when counters.connects changes
            # both directions
            base = flight * 100
            conn.sendall(b"".join(hb(base + i) for i in range(10)))
            pump(link, lambda: len(got) >= 10 * (flight + 1), decoder=dec, out=got)
            assert link.send(hb(7)) is True
            conn.settimeout(5)
            echo = conn.recv(4096)
            assert [m.custom_mode for m in StreamDecoder().feed(echo)] == [7], "the client's frame arrived"
            # drop mid-frame: half a heartbeat, then the server goes away
            conn.sendall(hb(99)[:7])
            conn.close()
            if flight == 1:
                srv.close()  # refuse for a while: the client retries with growing delays
                pump(link, lambda: not link.connected)
                t_end = time.monotonic() + 1.0
                pump(link, lambda: time.monotonic() > t_end)
                assert link.send(hb(1)) is False, "send while disconnected is False, never raises"
                srv = listen(port)
            else:
                pump(link, lambda: not link.connected)
        assert got == [f * 100 + i for f in range(3) for i in range(10)], "every frame of every connection"
        assert link.counters.reconnects == 2
    srv.close()
    text = caplog.text
    assert "vehicle link tcp:127.0.0.1:%d: peer closed the connection; retrying in" % port in text
    delays = [float(d) for d in re.findall(r"refused\)?; retrying in ([0-9.]+) s", text)]
    assert len(delays) >= 2 and delays == sorted(delays) and delays[1] > delays[0], f"backoff grows: {delays}"
    assert "(reconnect 2)" in text


def test_client_backoff_schedule_with_a_fake_clock(caplog):
    caplog.set_level(logging.WARNING, logger="hexlink.link")
    port = free_port()  # nobody listens: every attempt is refused
    t = [100.0]
    link = TcpClientLink(f"tcp:127.0.0.1:{port}", name="gcs", clock=lambda: t[0])
    deadlines = []
    with link:
        for _ in range(9):
            d = link.service(t[0])
            deadlines.append(round(d - t[0], 3))
            t[0] = d
            link.service(t[0])  # the attempt at its deadline (refused at once on loopback)
    waits = [float(x) for x in re.findall(r"retrying in ([0-9.]+) s", caplog.text)]
    assert waits[:8] == [0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0], waits
    assert all(line.startswith("gcs link tcp:127.0.0.1:") for line in caplog.messages)


def test_client_with_a_name_that_does_not_resolve_retries_and_never_raises(caplog):
    caplog.set_level(logging.WARNING, logger="hexlink.link")
    link = open_link("tcp:no-such-host.invalid:5760", name="vehicle")
    want = "vehicle link tcp:no-such-host.invalid:5760: host 'no-such-host.invalid' does not resolve"
    with link:
        assert not link.connected and link.fileno() is None
        assert link.send(b"x") is False
        assert list(link.receive()) == []
        assert link.service(time.monotonic()) > time.monotonic()
        end = time.monotonic() + 30  # the lookup runs in a thread; service() collects its failure
        while want not in caplog.text and time.monotonic() < end:
            link.service(time.monotonic())
            time.sleep(0.01)
    assert want in caplog.text


def test_client_survives_a_reset_while_sending():
    port = free_port()
    srv = listen(port)
    with srv, TcpClientLink(f"tcp:127.0.0.1:{port}", name="vehicle") as link:
        conn, _ = srv.accept()
        pump(link, lambda: link.connected)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        conn.close()  # RST
        results = [link.send(hb(i)) for i in range(200)]  # never raises; False once it notices
        pump(link, lambda: not link.connected)
        assert results[-1] is False or not link.connected
        assert link.send(hb(0)) is False


def test_listener_serves_one_client_at_a_time(caplog):
    caplog.set_level(logging.INFO, logger="hexlink.link")
    port = free_port()
    link = open_link(f"tcpin:127.0.0.1:{port}", name="gcs")
    assert isinstance(link, TcpServerLink)
    got: list[int] = []
    dec = StreamDecoder()
    with link:
        assert len(link.filenos()) == 1, "the listener alone"
        a = socket.create_connection(("127.0.0.1", port), timeout=5)
        pump(link, lambda: link.connected)
        a.sendall(hb(1))
        pump(link, lambda: len(got) == 1, decoder=dec, out=got)
        assert len(link.filenos()) == 2, "client and listener"
        assert link.send(hb(2))
        assert StreamDecoder().feed(a.recv(4096))[0].custom_mode == 2

        b = socket.create_connection(("127.0.0.1", port), timeout=5)
        pump(link, lambda: link.counters.rejected_clients == 1)
        assert b.recv(10) == b"", "the second client is closed"
        b.close()
        a.sendall(hb(3))  # the first is still served
        pump(link, lambda: len(got) == 2, decoder=dec, out=got)

        a.close()
        pump(link, lambda: not link.connected)
        assert link.send(hb(4)) is False
        c = socket.create_connection(("127.0.0.1", port), timeout=5)
        pump(link, lambda: link.connected)
        dec.reset()
        c.sendall(hb(5))
        pump(link, lambda: len(got) == 3, decoder=dec, out=got)
        assert link.send(hb(6))
        assert StreamDecoder().feed(c.recv(4096))[0].custom_mode == 6
        c.close()
    assert got == [1, 3, 5]
    assert link.counters.connects == 2 and link.counters.rejected_clients == 1
    assert re.search(
        rf"gcs link tcpin:127.0.0.1:{port}: refused 127.0.0.1:\d+: already serving 127.0.0.1:\d+", caplog.text
    )
    assert "client left (peer closed the connection); waiting for the next" in caplog.text


def test_listener_port_in_use_is_one_line():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        with pytest.raises(LinkOpenError) as ei:
            with TcpServerLink(f"tcpin:127.0.0.1:{port}", name="gcs"):
                pass
    assert (
        str(ei.value)
        == f"gcs link tcpin:127.0.0.1:{port}: cannot listen on 127.0.0.1:{port}: Address already in use (errno 98)"
    )
