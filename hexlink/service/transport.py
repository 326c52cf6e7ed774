"""Transports: the common link interface's shared parts, and the UDP link.

Every link (:class:`UdpLink` here, :class:`~hexlink.service.tcp.TcpClientLink`,
:class:`~hexlink.service.tcp.TcpServerLink`, :class:`~hexlink.service.serial_link.SerialLink`)
has the same surface, so one selectors loop drives them all
(:func:`hexlink.service.links.open_link` builds one from a URL):

- a context manager; nothing is opened in ``__init__``. ``__enter__`` raises
  :class:`LinkOpenError` (one line) when the link cannot start at all (bad host, port in use,
  device missing). A TCP client never raises there: it retries with backoff.
- ``fileno()`` → the fd to wait on, or None while there is none (TCP client disconnected);
  ``filenos()`` → every fd to wait on (a TCP listener adds its listening socket);
  :class:`hexlink.service.links.LinkSelector` keeps a selector in step with both.
- ``receive()`` → iterator of ``(data, source)``, never blocking: one datagram per item on
  UDP (``source`` = sender address), whatever arrived on a stream (``source`` = the TCP peer
  address or None for serial). Call it when any fd is readable.
- ``send(data) -> bool``: False when there is nobody to send to or the bytes could not be
  queued; never raises on a dead peer.
- ``service(now_s) -> float``: runs reconnect / flush timers; returns the next deadline (s,
  same clock as ``now_s``; ``math.inf`` when nothing is pending).
- ``is_stream`` (datagrams parse one by one; streams go through
  :class:`hexlink.link.stream.StreamDecoder`), ``name`` and ``describe()`` for log lines,
  ``counters`` (:class:`LinkCounters`).

``udpin:HOST:PORT`` binds HOST:PORT and answers whoever wrote last; ``udpout:HOST:PORT``
binds an ephemeral port and sends to HOST:PORT (replies come back to that port).
"""

from __future__ import annotations

import logging
import math
import socket
from collections.abc import Iterator
from dataclasses import dataclass

from hexlink.config.link_url import parse_udp_url
from hexlink.errors import HexlinkError

Address = tuple[str, int]

MAX_DATAGRAM = 65535

log = logging.getLogger("hexlink.link")


class LinkOpenError(HexlinkError, OSError):
    """A link that cannot start: host does not resolve, port in use, device missing or busy.

    ``str(err)`` is one line: ``NAME URL: what failed``. The CLI prefixes the flag
    (``--vehicle: ...``) and exits 2. An OSError too, so ``except OSError`` callers keep working.
    """

    def __init__(self, name: str, url: str, problem: str, flag: str | None = None):
        self.name = name
        self.url = url
        self.problem = problem
        self.flag = flag
        super().__init__(f"{flag + ': ' if flag else ''}{name} link {url}: {problem}")

    def with_flag(self, flag: str) -> LinkOpenError:
        """The same error, its line prefixed with the flag or field that named the link."""
        return LinkOpenError(self.name, self.url, self.problem, flag)


def os_error_text(exc: BaseException) -> str:
    """One line for an OSError (``strerror`` if it has one), without the traceback."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror} (errno {exc.errno})" if exc.errno else exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


@dataclass
class LinkCounters:
    """What went through one link (never reset; summed over reconnects)."""

    bytes_in: int = 0
    bytes_out: int = 0
    chunks_in: int = 0  #: datagrams (UDP) or reads (streams)
    sends: int = 0  #: successful send() calls
    send_failures: int = 0  #: send() calls that returned False
    foreign: int = 0  #: datagrams dropped because they came from another address (udpout, peer_only)
    connects: int = 0  #: connections established (streams) / opens (UDP, serial)
    reconnects: int = 0  #: connections established after the first
    rejected_clients: int = 0  #: tcpin clients refused because one was already connected


class Backoff:
    """Exponential retry delay: ``initial_s``, doubling up to ``max_s``; :meth:`reset` after a
    connection has been good for a while."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0):
        self.initial_s = initial_s
        self.max_s = max_s
        self.delay_s = initial_s
        self.failures = 0

    def next_delay(self) -> float:
        """The delay before the next attempt (s); doubles the one after."""
        d = self.delay_s
        self.delay_s = min(self.max_s, self.delay_s * 2.0)
        self.failures += 1
        return d

    def reset(self) -> None:
        self.delay_s = self.initial_s
        self.failures = 0


def resolve(host: str, port: int, *, passive: bool = False, type_: int = socket.SOCK_DGRAM) -> tuple[int, Address]:
    """(family, sockaddr) of HOST:PORT, IPv4 first. Raises OSError (socket.gaierror) when the
    name does not resolve. Blocks for a DNS lookup: use addresses or /etc/hosts names on a
    vehicle."""
    infos = socket.getaddrinfo(host, port, 0, type_, 0, socket.AI_PASSIVE if passive else 0)
    infos.sort(key=lambda i: i[0] != socket.AF_INET)
    fam, _, _, _, addr = infos[0]
    return fam, addr[:2]


class UdpLink:
    """A datagram endpoint. Use as a context manager.

    ``peer_only`` (udpout only): read only datagrams from the address this link sends to;
    others are counted in ``counters.foreign`` and dropped (the daemon's
    ``[link] peer_address_only``).
    """

    is_stream = False

    def __init__(
        self, url: str, *, recv_buffer_bytes: int = 4 * 1024 * 1024, name: str | None = None, peer_only: bool = False
    ):
        self.url = url
        self.mode, self.host, self.port = parse_udp_url(url)
        self.name = name or self.mode
        self.peer_only = peer_only and self.mode == "udpout"
        self._recv_buffer_bytes = recv_buffer_bytes
        self.sock: socket.socket | None = None
        #: where :meth:`send` goes: fixed for udpout (resolved at open), the last sender for udpin
        self.peer: Address | None = (self.host, self.port) if self.mode == "udpout" else None
        self.counters = LinkCounters()

    # compatibility: datagram counts under their old names
    @property
    def sent(self) -> int:
        return self.counters.sends

    @property
    def received(self) -> int:
        return self.counters.chunks_in

    def __enter__(self) -> UdpLink:
        try:
            fam, addr = resolve(self.host, self.port, passive=self.mode == "udpin")
        except OSError as exc:
            raise LinkOpenError(
                self.name, self.url, f"host {self.host!r} does not resolve: {os_error_text(exc)}"
            ) from None
        s = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._recv_buffer_bytes)
            if self.mode == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(addr)
            else:
                loopback = addr[0].startswith("127.") or addr[0] == "::1"
                wildcard = "::" if fam == socket.AF_INET6 else "0.0.0.0"
                s.bind((addr[0] if loopback else wildcard, 0))
                self.peer = addr
            s.setblocking(False)
        except OSError as exc:
            s.close()
            what = f"cannot bind {self.host}:{self.port}" if self.mode == "udpin" else "cannot open a UDP socket"
            raise LinkOpenError(self.name, self.url, f"{what}: {os_error_text(exc)}") from None
        self.sock = s
        self.counters.connects += 1
        return self

    def __exit__(self, *exc: object) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def fileno(self) -> int | None:
        """The socket's fd (None outside the context)."""
        return None if self.sock is None else self.sock.fileno()

    def filenos(self) -> tuple[int, ...]:
        fd = self.fileno()
        return () if fd is None else (fd,)

    @property
    def connected(self) -> bool:
        """True when :meth:`send` has somewhere to go."""
        return self.sock is not None and self.peer is not None

    @property
    def local_address(self) -> Address:
        assert self.sock is not None, "UdpLink used outside its context"
        return self.sock.getsockname()[:2]

    def describe(self) -> str:
        """One phrase for log lines: name, URL, where it sends."""
        where = f"→ {self.peer[0]}:{self.peer[1]}" if self.peer else "no peer yet"
        return f"{self.name} {self.url} ({where})"

    def service(self, now_s: float) -> float:
        """Nothing to time on UDP: always ``math.inf``."""
        return math.inf

    def receive(self, limit: int = 1024) -> Iterator[tuple[bytes, Address]]:
        """Yield the datagrams waiting now (at most ``limit``) with their sender, never blocking."""
        if self.sock is None:
            return
        c = self.counters
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
                continue
            except OSError:
                return
            addr = addr[:2]
            if self.peer_only and addr != self.peer:
                c.foreign += 1
                continue
            c.chunks_in += 1
            c.bytes_in += len(data)
            if self.mode == "udpin":
                self.peer = addr
            yield data, addr

    def send(self, data: bytes, to: Address | None = None) -> bool:
        """Send one datagram to ``to`` or the peer; False if there is nobody to send to or
        the kernel refused (the caller counts; UDP send errors are never fatal)."""
        dest = to or self.peer
        if self.sock is None or dest is None:
            self.counters.send_failures += 1
            return False
        try:
            self.sock.sendto(data, dest)
        except OSError:
            self.counters.send_failures += 1
            return False
        self.counters.sends += 1
        self.counters.bytes_out += len(data)
        return True
