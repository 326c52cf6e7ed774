"""Link URLs (``--vehicle``, ``--gcs``, ``[link] vehicle_url / gcs_url``): one parse function,
typed specs, one typed error. Pure: nothing is resolved or opened here.

Accepted forms (pymavlink's spelling where it has one):

- ``udpin:HOST:PORT``   bind HOST:PORT, answer whoever wrote last
- ``udpout:HOST:PORT``  send to HOST:PORT from an ephemeral port
- ``tcp:HOST:PORT``     connect to HOST:PORT; reconnect with backoff when it goes away
- ``tcpin:HOST:PORT``   listen on HOST:PORT, one client at a time
- ``DEVICE,BAUD``       serial, as pymavlink writes it: ``/dev/ttyAMA0,921600``
- ``serial:DEVICE:BAUD`` serial: ``serial:/dev/ttyAMA0:921600``

HOST may be a name, an IPv4 address or a bracketed IPv6 address (``[::1]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Union

from hexlink.errors import HexlinkError

#: The forms, as named in every error message.
ACCEPTED_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
    "DEVICE,BAUD (e.g. /dev/ttyAMA0,921600) or serial:DEVICE:BAUD"
)

#: The forms where only UDP will do (the bundled simulator's listen_url).
UDP_FORMS = "udpin:HOST:PORT or udpout:HOST:PORT"

#: Baud rates outside this range are typos, not serial lines.
MIN_BAUD = 50
MAX_BAUD = 20_000_000


class LinkUrlError(HexlinkError, ValueError):
    """A link URL that is not one of the accepted forms (or has a bad host, port or baud).

    ``str(err)`` is one line: ``'URL': what is wrong; accepted: <the forms>``. The CLI prefixes
    the flag: ``f"--vehicle: {err}"``. A ValueError too, so config validators report it as
    the field's error.
    """

    def __init__(self, url: str, problem: str, accepted: str = ACCEPTED_FORMS, flag: str | None = None):
        self.url = url
        self.problem = problem
        self.accepted = accepted
        self.flag = flag
        super().__init__(f"{flag + ': ' if flag else ''}{url!r}: {problem}; accepted: {accepted}")

    def with_flag(self, flag: str) -> LinkUrlError:
        """The same error, its line prefixed with the flag or field it came from (``--vehicle``)."""
        return LinkUrlError(self.url, self.problem, self.accepted, flag)


@dataclass(frozen=True)
class UdpSpec:
    """``udpin:`` / ``udpout:`` — a datagram link."""

    url: str
    mode: Literal["udpin", "udpout"]
    host: str
    port: int
    is_stream = False


@dataclass(frozen=True)
class TcpSpec:
    """``tcp:`` (client) / ``tcpin:`` (listener, one client at a time) — a byte stream."""

    url: str
    mode: Literal["tcp", "tcpin"]
    host: str
    port: int
    is_stream = True


@dataclass(frozen=True)
class SerialSpec:
    """A serial device at a baud rate (8N1, no flow control) — a byte stream."""

    url: str
    device: str
    baud: int
    is_stream = True

    @property
    def mode(self) -> str:
        return "serial"


LinkSpec = Union[UdpSpec, TcpSpec, SerialSpec]


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, sep, port_s = rest.rpartition(":")
    if not sep:
        raise LinkUrlError(url, "missing :PORT")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise LinkUrlError(url, f"host {host!r}: write an IPv6 address in brackets, e.g. [::1]")
    if not host or any(c.isspace() for c in host):
        raise LinkUrlError(url, "host empty or containing spaces")
    try:
        port = int(port_s)
    except ValueError:
        raise LinkUrlError(url, f"port {port_s!r} is not a number") from None
    if not 0 < port < 65536:
        raise LinkUrlError(url, f"port {port} outside 1..65535")
    return host, port


def _baud(url: str, baud_s: str) -> int:
    try:
        baud = int(baud_s)
    except ValueError:
        raise LinkUrlError(url, f"baud {baud_s!r} is not a number") from None
    if not MIN_BAUD <= baud <= MAX_BAUD:
        raise LinkUrlError(url, f"baud {baud} outside {MIN_BAUD}..{MAX_BAUD}")
    return baud


def _device(url: str, device: str) -> str:
    if not device or any(c.isspace() for c in device):
        raise LinkUrlError(url, "serial device empty or containing spaces")
    return device


def parse_link_url(url: str) -> LinkSpec:
    """Parse one link URL into its spec; raise :class:`LinkUrlError` (one line) otherwise."""
    if not isinstance(url, str):
        raise LinkUrlError(str(url), "not a string")
    url_s = url.strip()
    if url_s != url or not url_s:
        raise LinkUrlError(url, "empty or with surrounding spaces")
    scheme, sep, rest = url.partition(":")
    if sep and scheme in ("udpin", "udpout"):
        host, port = _host_port(url, rest)
        return UdpSpec(url, scheme, host, port)  # type: ignore[arg-type]
    if sep and scheme in ("tcp", "tcpin"):
        host, port = _host_port(url, rest)
        return TcpSpec(url, scheme, host, port)  # type: ignore[arg-type]
    if sep and scheme == "serial":
        device, sep2, baud_s = rest.rpartition(":")
        if not sep2:
            raise LinkUrlError(url, "missing :BAUD")
        return SerialSpec(url, _device(url, device), _baud(url, baud_s))
    if "," in url and ":" not in url.split(",", 1)[0] or url.startswith("/"):
        device, sep2, baud_s = url.rpartition(",")
        if not sep2:
            raise LinkUrlError(url, "serial device without ,BAUD")
        return SerialSpec(url, _device(url, device), _baud(url, baud_s))
    if sep and scheme in ("udp", "tcpout", "udpbcast"):
        raise LinkUrlError(url, f"scheme {scheme!r} is not supported")
    raise LinkUrlError(url, "unknown link form")


def check_link_urls(urls: dict[str, str | None]) -> None:
    """Parse each given URL (flag → URL; None skipped); raise the first :class:`LinkUrlError`
    with its flag in front: ``--vehicle: '/dev/ttyUSB0': serial device without ,BAUD; accepted: ...``."""
    for flag, url in urls.items():
        if url is not None:
            try:
                parse_link_url(url)
            except LinkUrlError as exc:
                raise exc.with_flag(flag) from None


def parse_udp_url(url: str) -> tuple[str, str, int]:
    """(mode, host, port) of a ``udpin:`` / ``udpout:`` URL; :class:`LinkUrlError` for any
    other form (the bundled simulator and :class:`~hexlink.service.transport.UdpLink` are
    UDP only)."""
    try:
        spec = parse_link_url(url)
    except LinkUrlError as exc:
        raise LinkUrlError(url, exc.problem, UDP_FORMS) from None
    if not isinstance(spec, UdpSpec):
        raise LinkUrlError(url, "this link is UDP only", UDP_FORMS)
    return spec.mode, spec.host, spec.port
