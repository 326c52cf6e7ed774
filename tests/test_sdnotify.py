"""sd_notify against a real AF_UNIX datagram socket standing in for systemd."""

from __future__ import annotations

import os
import socket
import uuid

import pytest

from hexlink.service.sdnotify import Notifier, watchdog_interval_s


def _recv_all(sock: socket.socket) -> list[str]:
    out = []
    sock.settimeout(1.0)
    try:
        while True:
            out.append(sock.recv(4096).decode())
            sock.settimeout(0.05)
    except (TimeoutError, socket.timeout):
        pass
    return out


@pytest.fixture
def path_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    yield path, s
    s.close()


def test_ready_watchdog_stopping_status_arrive_on_a_path_socket(path_socket):
    path, sock = path_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path}) as n:
        assert n.enabled, "NOTIFY_SOCKET set: notifier must be enabled"
        assert n.ready(), "ready() must report a successful send"
        assert n.watchdog(), "watchdog() must report a successful send"
        assert n.status("flying\nhigh"), "status() must report a successful send"
        assert n.stopping("SIGTERM"), "stopping() must report a successful send"
    got = _recv_all(sock)
    assert got == ["READY=1", "WATCHDOG=1", "STATUS=flying high", "STOPPING=1\nSTATUS=SIGTERM"], (
        f"datagrams received by the fake systemd: {got!r}"
    )


def test_abstract_socket_address():
    name = f"hexlink-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(b"\0" + name.encode())
    try:
        n = Notifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.ready(), "send to an abstract socket must succeed"
        n.close()
        assert _recv_all(s) == ["READY=1"], "READY=1 must arrive on the abstract socket"
    finally:
        s.close()


def test_noop_without_notify_socket():
    n = Notifier.from_env({})
    assert not n.enabled, "no NOTIFY_SOCKET: notifier must be disabled"
    assert not n.ready() and not n.watchdog() and not n.stopping(), "disabled calls send nothing"
    assert n.send_errors == 0, "a disabled notifier has no send errors"


def test_send_failure_never_raises(tmp_path):
    n = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    assert n.enabled, "a path NOTIFY_SOCKET enables the notifier even if nobody listens"
    assert n.watchdog() is False, "a failed send returns False"
    assert n.watchdog() is False, "and keeps returning False without raising"
    assert n.send_errors == 2, f"failures are counted, got {n.send_errors}"
    n.close()


def test_unsupported_address_forms_are_noop():
    assert not Notifier.from_env({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled, "vsock is unsupported"
    assert not Notifier.from_env({"NOTIFY_SOCKET": "relative.sock"}).enabled, "relative paths are unsupported"


def test_watchdog_interval():
    assert watchdog_interval_s({}) is None, "no WATCHDOG_USEC: no watchdog"
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == pytest.approx(1.0), "half of 2 s"
    pid = str(os.getpid())
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": pid}) == pytest.approx(1.0), (
        "WATCHDOG_PID naming this process keeps the watchdog"
    )
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) is None or pid == "1", (
        "a watchdog meant for another PID is not ours"
    )
    assert watchdog_interval_s({"WATCHDOG_USEC": "junk"}) is None, "unparseable WATCHDOG_USEC is ignored"
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None, "zero WATCHDOG_USEC disables the watchdog"
