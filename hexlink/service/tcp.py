"""TCP links: ``tcp:HOST:PORT`` (client, reconnects with backoff) and ``tcpin:HOST:PORT``
(listener, one client at a time). Both are byte streams with the interface described in
:mod:`hexlink.service.transport`.

Client: the connect is non-blocking; a refused, reset, closed or silent-then-failed connection
is logged (one line, naming the link) and retried after an exponential backoff
(:class:`~hexlink.service.transport.Backoff`: 0.1 s doubling to 5 s, back to 0.1 s once a
connection has stayed up for :data:`STABLE_S`). Nothing is ever raised to the caller: while
disconnected ``fileno()`` is None and ``send`` returns False. A host *name* is resolved in a
background thread (a DNS lookup can block for seconds; the control loop never waits for it:
``service`` polls the lookup like a connect in progress, IP addresses skip it); a name that does
not resolve is retried the same way.

Listener: binding fails at start with :class:`~hexlink.service.transport.LinkOpenError` (port
in use, host not local). While a client is connected, a second one is accepted and closed at
once, with a log line; after the first leaves, the next is accepted.

Outgoing bytes that the kernel does not take at once wait in a small queue (at most
:data:`MAX_PENDING_BYTES`); a frame that would overflow it is dropped whole (``send`` returns
False) — a control link wants fresh commands, not a backlog.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator

from hexlink.config.link_url import TcpSpec, parse_link_url
from hexlink.service.transport import (
    Address,
    Backoff,
    LinkCounters,
    LinkOpenError,
    os_error_text,
    resolve,
)

log = logging.getLogger("hexlink.link")

#: Bytes read per recv call.
READ_BYTES = 65536
#: Reads per receive() call before yielding control back to the loop.
MAX_READS = 64
#: Unsent bytes kept per connection; beyond this whole frames are dropped.
MAX_PENDING_BYTES = 16 * 1024
#: A connect attempt that has not completed after this long is abandoned (s).
CONNECT_TIMEOUT_S = 3.0
#: While a connect is in progress, service() wants to run again this soon (s).
CONNECT_POLL_S = 0.02
#: A connection up this long resets the backoff (s).
STABLE_S = 2.0


def _is_address(host: str) -> bool:
    """An IPv4/IPv6 literal: resolves without a lookup."""
    for fam in (socket.AF_INET, socket.AF_INET6):
        try:
            socket.inet_pton(fam, host)
            return True
        except OSError:
            pass
    return False


class _Lookup:
    """One name lookup in a daemon thread (a hung resolver never holds up the loop or exit)."""

    def __init__(self, resolver: Callable[..., tuple[int, Address]], host: str, port: int):
        self.result: tuple[int, Address] | None = None
        self.error: OSError | None = None
        self._done = threading.Event()
        threading.Thread(target=self._run, args=(resolver, host, port), name=f"resolve {host}", daemon=True).start()

    def _run(self, resolver, host: str, port: int) -> None:
        try:
            self.result = resolver(host, port, type_=socket.SOCK_STREAM)
        except OSError as exc:
            self.error = exc
        except Exception as exc:  # noqa: BLE001 - a broken resolver is a failed lookup, not a dead thread
            self.error = OSError(str(exc))
        finally:
            self._done.set()

    def done(self) -> bool:
        return self._done.is_set()


def _spec(url: str, want: str) -> TcpSpec:
    spec = parse_link_url(url)
    if not isinstance(spec, TcpSpec) or spec.mode != want:
        raise ValueError(f"{url!r} is not a {want}: URL")
    return spec


class _Stream:
    """The connected-socket half shared by client and listener: non-blocking reads, queued
    writes, disconnect detection."""

    is_stream = True

    def __init__(self, url: str, name: str, clock: Callable[[], float]):
        self.url = url
        self.name = name
        self.clock = clock
        self.counters = LinkCounters()
        self.conn: socket.socket | None = None
        self.peer: Address | None = None
        self._pending = bytearray()
        self._connected_at = 0.0

    @property
    def connected(self) -> bool:
        return self.conn is not None

    def _adopt(self, conn: socket.socket, peer: Address) -> None:
        conn.setblocking(False)
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass
        self.conn = conn
        self.peer = peer
        self._pending = bytearray()
        self._connected_at = self.clock()
        c = self.counters
        c.connects += 1
        if c.connects > 1:
            c.reconnects += 1

    def _drop(self, why: str) -> None:
        """Close the connection (the subclass decides what happens next)."""
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.conn = None
        self._pending = bytearray()
        self._on_drop(why)

    def _on_drop(self, why: str) -> None:  # pragma: no cover - overridden
        pass

    def _read(self) -> Iterator[tuple[bytes, Address | None]]:
        c = self.counters
        for _ in range(MAX_READS):
            conn = self.conn
            if conn is None:
                return
            try:
                data = conn.recv(READ_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._drop(f"connection lost: {os_error_text(exc)}")
                return
            if not data:
                self._drop("peer closed the connection")
                return
            c.chunks_in += 1
            c.bytes_in += len(data)
            yield data, self.peer

    def _flush(self) -> None:
        conn = self.conn
        if conn is None or not self._pending:
            return
        try:
            n = conn.send(self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(f"send failed: {os_error_text(exc)}")
            return
        self.counters.bytes_out += n
        del self._pending[:n]

    def send(self, data: bytes) -> bool:
        """Queue ``data`` and send what the kernel takes now; False (never an exception) when
        disconnected or when the queue would overflow (the frame is dropped whole)."""
        c = self.counters
        if self.conn is None or len(self._pending) + len(data) > MAX_PENDING_BYTES:
            c.send_failures += 1
            return False
        self._pending += data
        self._flush()
        if self.conn is None:
            c.send_failures += 1
            return False
        c.sends += 1
        return True

    def fileno(self) -> int | None:
        return None if self.conn is None else self.conn.fileno()


class TcpClientLink(_Stream):
    """``tcp:HOST:PORT``: connects, and reconnects with backoff whenever the peer goes away."""

    def __init__(
        self,
        url: str,
        *,
        name: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        backoff: Backoff | None = None,
        resolver: Callable[..., tuple[int, Address]] = resolve,
    ):
        spec = _spec(url, "tcp")
        super().__init__(url, name or "tcp", clock)
        self.host, self.port = spec.host, spec.port
        self.backoff = backoff or Backoff()
        self._resolver = resolver
        self._lookup: _Lookup | None = None  # a name lookup in progress
        self._connecting: socket.socket | None = None
        self._connect_started = 0.0
        self._next_attempt: float | None = None  # None: closed (outside the context)
        self._was_up = False

    def __enter__(self) -> TcpClientLink:
        self._next_attempt = self.clock()
        self.service(self._next_attempt)  # first attempt now; failure only schedules a retry
        return self

    def __exit__(self, *exc: object) -> None:
        self._next_attempt = None
        self._lookup = None  # its thread ends on its own; the result is dropped
        if self._connecting is not None:
            self._connecting.close()
            self._connecting = None
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def describe(self) -> str:
        state = (
            f"connected to {self.peer[0]}:{self.peer[1]}"
            if self.conn is not None and self.peer
            else "connecting"
            if self._connecting is not None
            else "resolving"
            if self._lookup is not None
            else "disconnected"
        )
        return f"{self.name} {self.url} ({state})"

    def filenos(self) -> tuple[int, ...]:
        fd = self.fileno()
        return () if fd is None else (fd,)

    def receive(self, limit: int = MAX_READS) -> Iterator[tuple[bytes, Address | None]]:
        """Whatever arrived (chunks of any size), never blocking; a closed or reset connection
        schedules a reconnect and ends the iteration."""
        return self._read()

    def _schedule_retry(self, why: str) -> None:
        delay = self.backoff.next_delay()
        now = self.clock()
        if self._next_attempt is not None:
            self._next_attempt = now + delay
        log.warning("%s link %s: %s; retrying in %.1f s", self.name, self.url, why, delay)

    def _on_drop(self, why: str) -> None:
        if self.clock() - self._connected_at >= STABLE_S:
            self.backoff.reset()
        self._schedule_retry(why)

    def _start_connect(self, now_s: float) -> None:
        """An address connects now; a name starts a lookup, which :meth:`service` polls."""
        if _is_address(self.host):
            try:
                fam, addr = resolve(self.host, self.port, type_=socket.SOCK_STREAM)
            except OSError as exc:
                self._schedule_retry(f"host {self.host!r} does not resolve: {os_error_text(exc)}")
                return
            self._connect(fam, addr, now_s)
        else:
            self._lookup = _Lookup(self._resolver, self.host, self.port)
            self._check_lookup(now_s)

    def _check_lookup(self, now_s: float) -> None:
        lookup = self._lookup
        if lookup is None or not lookup.done():
            return
        self._lookup = None
        if lookup.error is not None or lookup.result is None:
            why = os_error_text(lookup.error) if lookup.error is not None else "no address"
            self._schedule_retry(f"host {self.host!r} does not resolve: {why}")
            return
        self._connect(*lookup.result, now_s)

    def _connect(self, fam: int, addr: Address, now_s: float) -> None:
        s = socket.socket(fam, socket.SOCK_STREAM)
        s.setblocking(False)
        rc = s.connect_ex(addr)
        if rc in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self._connecting = s
            self._connect_started = now_s
            self._check_connect(now_s)
        else:
            s.close()
            self._schedule_retry(f"connect to {self.host}:{self.port} failed: {os.strerror(rc)}")

    def _check_connect(self, now_s: float) -> None:
        s = self._connecting
        assert s is not None
        _, writable, _ = select.select([], [s], [], 0)
        if not writable:
            if now_s - self._connect_started > CONNECT_TIMEOUT_S:
                s.close()
                self._connecting = None
                self._schedule_retry(f"connect to {self.host}:{self.port} timed out")
            return
        self._connecting = None
        err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            s.close()
            self._schedule_retry(f"connect to {self.host}:{self.port} failed: {os.strerror(err)}")
            return
        peer = s.getpeername()[:2]
        self._adopt(s, peer)
        log.info(
            "%s link %s: connected to %s:%d%s",
            self.name,
            self.url,
            peer[0],
            peer[1],
            f" (reconnect {self.counters.reconnects})" if self.counters.reconnects else "",
        )

    def service(self, now_s: float) -> float:
        """Flush queued bytes; start or finish a connect when one is due. Returns the next
        deadline: soon while connecting, the retry time while waiting, inf when connected."""
        if self._next_attempt is None:
            return math.inf
        if self.conn is not None:
            self._flush()
            if self.conn is not None:
                if self.backoff.failures and now_s - self._connected_at >= STABLE_S:
                    self.backoff.reset()
                return math.inf
        if self._connecting is not None:
            self._check_connect(now_s)
        elif self._lookup is not None:
            self._check_lookup(now_s)
        elif now_s >= self._next_attempt:
            self._start_connect(now_s)
        if self.conn is not None:
            return math.inf
        if self._connecting is not None or self._lookup is not None:
            return now_s + CONNECT_POLL_S
        return self._next_attempt


class TcpServerLink(_Stream):
    """``tcpin:HOST:PORT``: listens; serves one client at a time, refuses (closes) the others."""

    def __init__(
        self, url: str, *, name: str | None = None, clock: Callable[[], float] = time.monotonic, backlog: int = 4
    ):
        spec = _spec(url, "tcpin")
        super().__init__(url, name or "tcpin", clock)
        self.host, self.port = spec.host, spec.port
        self._backlog = backlog
        self.listener: socket.socket | None = None

    def __enter__(self) -> TcpServerLink:
        try:
            fam, addr = resolve(self.host, self.port, passive=True, type_=socket.SOCK_STREAM)
        except OSError as exc:
            raise LinkOpenError(
                self.name, self.url, f"host {self.host!r} does not resolve: {os_error_text(exc)}"
            ) from None
        s = socket.socket(fam, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(addr)
            s.listen(self._backlog)
            s.setblocking(False)
        except OSError as exc:
            s.close()
            raise LinkOpenError(
                self.name, self.url, f"cannot listen on {self.host}:{self.port}: {os_error_text(exc)}"
            ) from None
        self.listener = s
        log.info("%s link %s: listening on %s:%d", self.name, self.url, *self.local_address)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        if self.listener is not None:
            self.listener.close()
            self.listener = None

    @property
    def local_address(self) -> Address:
        assert self.listener is not None, "TcpServerLink used outside its context"
        return self.listener.getsockname()[:2]

    def describe(self) -> str:
        state = f"client {self.peer[0]}:{self.peer[1]}" if self.conn is not None and self.peer else "no client"
        return f"{self.name} {self.url} ({state})"

    def fileno(self) -> int | None:
        """The client's fd, or the listener's while no client is connected."""
        if self.conn is not None:
            return self.conn.fileno()
        return None if self.listener is None else self.listener.fileno()

    def filenos(self) -> tuple[int, ...]:
        """The client's fd (if any) and the listener's: both need watching."""
        out = []
        if self.conn is not None:
            out.append(self.conn.fileno())
        if self.listener is not None:
            out.append(self.listener.fileno())
        return tuple(out)

    def _on_drop(self, why: str) -> None:
        log.warning("%s link %s: client left (%s); waiting for the next", self.name, self.url, why)

    def _accept(self) -> None:
        if self.listener is None:
            return
        for _ in range(8):
            try:
                conn, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("%s link %s: accept failed: %s", self.name, self.url, os_error_text(exc))
                return
            addr = addr[:2]
            if self.conn is not None:
                self.counters.rejected_clients += 1
                log.warning(
                    "%s link %s: refused %s:%d: already serving %s:%d (one client at a time)",
                    self.name,
                    self.url,
                    addr[0],
                    addr[1],
                    *(self.peer or ("?", 0)),
                )
                conn.close()
                continue
            self._adopt(conn, addr)
            log.info("%s link %s: client %s:%d connected", self.name, self.url, addr[0], addr[1])

    def receive(self, limit: int = MAX_READS) -> Iterator[tuple[bytes, Address | None]]:
        """Accept a waiting client (or refuse it if one is connected), then yield whatever the
        client sent, never blocking."""
        if self.conn is not None:  # the client's bytes first, then anyone knocking
            yield from self._read()
        self._accept()
        if self.conn is not None:
            yield from self._read()

    def service(self, now_s: float) -> float:
        """Flush queued bytes. Returns inf (nothing timed)."""
        self._flush()
        return math.inf
