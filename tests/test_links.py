"""Link URLs (every accepted form, one-line errors), the link factory, the common link interface,
UDP open errors and peer filtering, and LinkSelector following fds that come and go."""

from __future__ import annotations

import socket
import time

import pytest

from hexlink.config import LinkConfig, SimConfig, config_from_dict, parse_udp_url
from hexlink.errors import ConfigError, HexlinkError
from hexlink.service.links import (
    ACCEPTED_FORMS,
    LinkOpenError,
    LinkSelector,
    LinkUrlError,
    SerialLink,
    SerialSpec,
    TcpClientLink,
    TcpServerLink,
    TcpSpec,
    UdpLink,
    UdpSpec,
    open_link,
    parse_link_url,
)

GOOD = [
    ("udpin:0.0.0.0:14550", UdpSpec("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550)),
    ("udpout:127.0.0.1:14560", UdpSpec("udpout:127.0.0.1:14560", "udpout", "127.0.0.1", 14560)),
    ("udpout:localhost:14560", UdpSpec("udpout:localhost:14560", "udpout", "localhost", 14560)),
    ("tcp:127.0.0.1:5760", TcpSpec("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760)),
    ("tcp:[::1]:5760", TcpSpec("tcp:[::1]:5760", "tcp", "::1", 5760)),
    ("tcpin:0.0.0.0:5761", TcpSpec("tcpin:0.0.0.0:5761", "tcpin", "0.0.0.0", 5761)),
    ("/dev/ttyAMA0,921600", SerialSpec("/dev/ttyAMA0,921600", "/dev/ttyAMA0", 921600)),
    (
        "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00,115200",
        SerialSpec(
            "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00,115200", "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00", 115200
        ),
    ),
    ("serial:/dev/ttyAMA0:921600", SerialSpec("serial:/dev/ttyAMA0:921600", "/dev/ttyAMA0", 921600)),
    ("serial:/dev/ttyUSB0:57600", SerialSpec("serial:/dev/ttyUSB0:57600", "/dev/ttyUSB0", 57600)),
    ("COM3,57600", SerialSpec("COM3,57600", "COM3", 57600)),
]


@pytest.mark.parametrize(("url", "spec"), GOOD)
def test_every_accepted_form_parses(url, spec):
    got = parse_link_url(url)
    assert got == spec
    assert got.is_stream == (not isinstance(spec, UdpSpec))
    LinkConfig(vehicle_url=url, gcs_url=url)  # the config accepts the same forms


BAD = [
    ("udp:127.0.0.1:14550", "scheme 'udp' is not supported"),
    ("udpout:127.0.0.1", "missing :PORT"),
    ("udpout:127.0.0.1:0", "port 0 outside 1..65535"),
    ("udpout:127.0.0.1:65536", "port 65536 outside"),
    ("tcp:127.0.0.1:57x", "port '57x' is not a number"),
    ("tcp::5760", "host empty"),
    ("tcp:::1:5760", "IPv6 address in brackets"),
    ("tcpin:0.0.0.0", "missing :PORT"),
    ("/dev/ttyUSB0", "serial device without ,BAUD"),
    ("/dev/ttyUSB0,fast", "baud 'fast' is not a number"),
    ("/dev/ttyUSB0,10", "baud 10 outside"),
    ("serial:/dev/ttyUSB0", "missing :BAUD"),
    ("serial::57600", "serial device empty"),
    ("bogus", "unknown link form"),
    ("", "empty"),
    (" udpout:127.0.0.1:1", "surrounding spaces"),
]


@pytest.mark.parametrize(("url", "problem"), BAD)
def test_bad_urls_are_one_line_naming_the_forms(url, problem):
    with pytest.raises(LinkUrlError) as ei:
        parse_link_url(url)
    err = ei.value
    msg = str(err)
    assert isinstance(err, HexlinkError) and isinstance(err, ValueError)
    assert "\n" not in msg
    assert problem in msg, msg
    assert msg.startswith(repr(url)), msg
    assert msg.endswith("accepted: " + ACCEPTED_FORMS)
    for form in (
        "udpin:HOST:PORT",
        "udpout:HOST:PORT",
        "tcp:HOST:PORT",
        "tcpin:HOST:PORT",
        "DEVICE,BAUD",
        "serial:DEVICE:BAUD",
    ):
        assert form in msg


def test_config_reports_a_bad_url_as_one_line_naming_the_field():
    with pytest.raises(ConfigError) as ei:
        config_from_dict({"vehicle": {"preset": {}}, "link": {"vehicle_url": "/dev/ttyUSB0,fast"}}, "x.toml")
    msg = str(ei.value)
    assert msg.startswith("x.toml: link.vehicle_url: '/dev/ttyUSB0,fast': baud 'fast' is not a number; accepted: ")
    assert "\n" not in msg


def test_the_simulator_and_udplink_stay_udp_only():
    assert parse_udp_url("udpin:127.0.0.1:14560") == ("udpin", "127.0.0.1", 14560)
    with pytest.raises(LinkUrlError) as ei:
        parse_udp_url("tcp:127.0.0.1:5760")
    assert "UDP only" in str(ei.value) and str(ei.value).endswith("accepted: udpin:HOST:PORT or udpout:HOST:PORT")
    with pytest.raises(ValueError):
        SimConfig(listen_url="/dev/ttyAMA0,921600")


def test_factory_builds_the_right_link_and_opens_nothing():
    kinds = {
        "udpout:127.0.0.1:9": UdpLink,
        "udpin:127.0.0.1:9": UdpLink,
        "tcp:127.0.0.1:9": TcpClientLink,
        "tcpin:127.0.0.1:9": TcpServerLink,
        "/dev/does-not-exist,921600": SerialLink,
        "serial:/dev/does-not-exist:921600": SerialLink,
    }
    for url, cls in kinds.items():
        link = open_link(url, name="vehicle")
        assert type(link) is cls, url
        assert link.name == "vehicle" and link.url == url
        assert link.is_stream == (cls is not UdpLink)
        assert link.fileno() is None, f"{url}: nothing opened in __init__"
        assert link.filenos() == ()
        assert "vehicle" in link.describe() and url in link.describe()
        for attr in ("receive", "send", "service", "counters", "connected", "__enter__", "__exit__"):
            assert hasattr(link, attr), (url, attr)
    with pytest.raises(LinkUrlError):
        open_link("udp:1.2.3.4:5", name="gcs")


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_open_errors_are_one_line():
    with pytest.raises(LinkOpenError) as ei:
        UdpLink("udpout:no-such-host.invalid:14550", name="gcs").__enter__()
    msg = str(ei.value)
    assert msg.startswith("gcs link udpout:no-such-host.invalid:14550: host 'no-such-host.invalid' does not resolve")
    assert "\n" not in msg and isinstance(ei.value, HexlinkError) and isinstance(ei.value, OSError)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(LinkOpenError) as ei:
            with UdpLink(f"udpin:127.0.0.1:{port}", name="vehicle"):
                pass
    msg = str(ei.value)
    assert (
        msg == f"vehicle link udpin:127.0.0.1:{port}: cannot bind 127.0.0.1:{port}: Address already in use (errno 98)"
    )

    with pytest.raises(LinkOpenError) as ei:
        UdpLink("udpin:192.0.2.1:14550", name="vehicle").__enter__()  # TEST-NET: not an address of this machine
    assert "cannot bind 192.0.2.1:14550: Cannot assign requested address" in str(ei.value)


def test_udp_link_interface_and_peer_filter():
    with (
        UdpLink(f"udpin:127.0.0.1:{_free_port()}", name="sim") as far,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        port = far.local_address[1]
        with UdpLink(f"udpout:localhost:{port}", name="vehicle", peer_only=True) as near:
            assert near.peer == ("127.0.0.1", port), "udpout resolves its peer once, at open"
            assert near.service(0.0) == float("inf")
            assert near.send(b"ping")
            deadline = time.monotonic() + 2
            got = []
            while not got and time.monotonic() < deadline:
                got = list(far.receive())
            assert [d for d, _ in got] == [b"ping"]
            assert far.peer == near.local_address, "udpin answers whoever wrote last"
            assert far.send(b"pong")
            stranger.sendto(b"spoof", near.local_address)
            deadline = time.monotonic() + 2
            got = []
            while near.counters.foreign + len(got) < 2 and time.monotonic() < deadline:
                got += list(near.receive())
            assert [d for d, _ in got] == [b"pong"], "only the peer's datagram is read"
            assert near.counters.foreign == 1
            c = near.counters
            assert (c.sends, c.bytes_out, c.chunks_in, c.bytes_in) == (1, 4, 1, 4)
            assert near.sent == 1 and near.received == 1, "the old counter names still work"
    assert far.fileno() is None and far.send(b"x") is False, "closed: no fd, send is False"


def test_link_selector_follows_fds_that_come_and_go():
    """A TCP client whose server appears later: no fd while refused, then the selector wakes
    for its data; after the server drops it and it reconnects on the same fd number, too."""
    port = _free_port(socket.SOCK_STREAM)
    t = [0.0]
    link = TcpClientLink(f"tcp:127.0.0.1:{port}", name="vehicle", clock=lambda: t[0])
    with link, LinkSelector([link]) as sel:
        assert link.fileno() is None, "refused: waiting for the retry"
        assert sel.select(0) == []
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        with srv:
            for round_ in range(3):
                deadline = time.monotonic() + 5
                while not link.connected and time.monotonic() < deadline:
                    t[0] += 10.0  # past any backoff
                    link.service(t[0])
                    time.sleep(0.01)
                assert link.connected, f"round {round_}: connected"
                conn, _ = srv.accept()
                with conn:
                    conn.sendall(b"hello %d" % round_)
                    ready = sel.select(2.0)
                    assert ready == [link], f"round {round_}: selector woke for the new fd"
                    assert b"".join(d for d, _ in link.receive()) == b"hello %d" % round_
                # conn closed: the link sees EOF and schedules a reconnect
                ready = sel.select(2.0)
                assert ready == [link]
                assert list(link.receive()) == []
                assert not link.connected
        assert link.counters.reconnects == 2


def test_errors_carry_the_flag_for_the_cli():
    from hexlink.service.links import check_link_urls

    check_link_urls({"--vehicle": "/dev/ttyAMA0,921600", "--gcs": None})  # fine: nothing raised
    with pytest.raises(LinkUrlError) as ei:
        check_link_urls({"--vehicle": "udpout:127.0.0.1:14560", "--gcs": "/dev/ttyUSB0"})
    assert str(ei.value) == "--gcs: '/dev/ttyUSB0': serial device without ,BAUD; accepted: " + ACCEPTED_FORMS
    assert isinstance(ei.value, HexlinkError)
    with pytest.raises(LinkOpenError) as ei:
        open_link("/dev/ttyNOPE-hexlink,57600", name="vehicle").__enter__()
    err = ei.value.with_flag("--vehicle")
    assert str(err) == (
        "--vehicle: vehicle link /dev/ttyNOPE-hexlink,57600: "
        "cannot open serial device /dev/ttyNOPE-hexlink: no such device"
    )
    assert isinstance(err, HexlinkError) and err.name == "vehicle"
