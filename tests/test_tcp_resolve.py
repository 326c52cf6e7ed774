"""`tcp:HOST:PORT` with a host name: the lookup runs in a thread, so a resolver that blocks never
holds up the control loop (`service()`/`__enter__` return while it is still blocked)."""

from __future__ import annotations

import logging
import socket
import threading
import time

from hexlink.service.links import TcpClientLink


class BlockingResolver:
    """Blocks every lookup until released (or 30 s), then answers 127.0.0.1:port or fails."""

    def __init__(self, fail: bool = False):
        self.started = threading.Event()
        self.release = threading.Event()
        self.returned = threading.Event()
        self.calls = 0
        self.fail = fail

    def __call__(self, host, port, *, type_=socket.SOCK_STREAM, passive=False):
        self.calls += 1
        self.started.set()
        self.release.wait(30)
        self.returned.set()
        if self.fail:
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return socket.AF_INET, ("127.0.0.1", port)


def _listener():
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    return srv


def _pump(link, cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        link.service(time.monotonic())
        time.sleep(0.005)
    return cond()


def test_a_blocking_lookup_does_not_block_the_loop_and_then_connects():
    srv = _listener()
    port = srv.getsockname()[1]
    r = BlockingResolver()
    link = TcpClientLink(f"tcp:fc.example:{port}", name="vehicle", resolver=r)
    with srv, link:  # __enter__ makes the first attempt: it must come back while the lookup blocks
        assert r.started.wait(10), "the lookup was started"
        for _ in range(50):  # the loop keeps turning while the resolver is stuck
            deadline = link.service(time.monotonic())
            assert not r.returned.is_set(), "service() returned only after the resolver did"
            assert deadline < float("inf") and not link.connected
            assert link.send(b"x") is False
        assert "resolving" in link.describe()
        r.release.set()
        assert _pump(link, lambda: link.connected), link.describe()
        conn, _ = srv.accept()
        with conn:
            assert link.send(b"hello") and _pump(link, lambda: True)
            conn.settimeout(5)
            assert conn.recv(16) == b"hello"
    assert r.calls == 1


def test_a_failed_lookup_is_retried_with_backoff_and_never_raises(caplog):
    caplog.set_level(logging.WARNING, logger="hexlink.link")
    r = BlockingResolver(fail=True)
    link = TcpClientLink("tcp:fc.example:5760", name="vehicle", resolver=r)
    with link:
        assert r.started.wait(10)
        assert not r.returned.is_set() and not link.connected
        r.release.set()
        assert _pump(link, lambda: "does not resolve" in caplog.text)
        first = r.calls
        assert _pump(link, lambda: r.calls > first), "retried after the backoff"
    assert "vehicle link tcp:fc.example:5760: host 'fc.example' does not resolve: Name or service not known" in (
        caplog.text
    )
    assert "retrying in 0.1 s" in caplog.text


def test_an_address_needs_no_lookup():
    srv = _listener()
    port = srv.getsockname()[1]
    r = BlockingResolver()
    with srv, TcpClientLink(f"tcp:127.0.0.1:{port}", name="gcs", resolver=r) as link:
        assert _pump(link, lambda: link.connected)
    assert r.calls == 0
