"""One small non-blocking UDP transport, shared by the daemon and the simulator.

``udpin:HOST:PORT`` binds HOST:PORT and answers whoever wrote last; ``udpout:HOST:PORT``
binds an ephemeral port and sends to HOST:PORT (replies come back to that port). The socket
is opened in ``__enter__`` and closed in ``__exit__``; nothing is opened in ``__init__``.
"""

from __future__ import annotations

import socket
from typing import Iterator

from hexlink.config import parse_udp_url

Address = tuple[str, int]

MAX_DATAGRAM = 65535


class UdpLink:
    """A datagram endpoint. Use as a context manager."""

    def __init__(self, url: str, *, recv_buffer_bytes: int = 4 * 1024 * 1024):
        self.url = url
        self.mode, self.host, self.port = parse_udp_url(url)
        self._recv_buffer_bytes = recv_buffer_bytes
        self.sock: socket.socket | None = None
        #: where :meth:`send` goes: fixed for udpout, the last sender for udpin
        self.peer: Address | None = (self.host, self.port) if self.mode == "udpout" else None
        self.sent = 0
        self.received = 0

    def __enter__(self) -> "UdpLink":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._recv_buffer_bytes)
            if self.mode == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.port))
            else:
                s.bind(("0.0.0.0" if self.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self.sock = s
        return self

    def __exit__(self, *exc: object) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def fileno(self) -> int:
        assert self.sock is not None, "UdpLink used outside its context"
        return self.sock.fileno()

    @property
    def local_address(self) -> Address:
        assert self.sock is not None
        return self.sock.getsockname()

    def receive(self, limit: int = 1024) -> Iterator[tuple[bytes, Address]]:
        """Yield the datagrams waiting now (at most ``limit``), never blocking."""
        assert self.sock is not None
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
                continue
            self.received += 1
            if self.mode == "udpin":
                self.peer = addr
            yield data, addr

    def send(self, data: bytes, to: Address | None = None) -> bool:
        """Send one datagram to ``to`` or the peer; False if there is nobody to send to or
        the kernel refused (the caller counts; UDP send errors are never fatal)."""
        assert self.sock is not None
        dest = to or self.peer
        if dest is None:
            return False
        try:
            self.sock.sendto(data, dest)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            return False
        self.sent += 1
        return True
