"""Links from URLs: one parse function, one factory, one selector helper.

    spec = parse_link_url("/dev/ttyAMA0,921600")     # LinkUrlError (one line) if malformed
    link = open_link(url, name="vehicle")            # nothing opened yet
    with link:                                       # LinkOpenError (one line) if it cannot start
        ...

The interface every link has is described in :mod:`hexlink.service.transport`. A loop that
drives links (the daemon's; see tests/test_links.py for a small one)::

    sel = LinkSelector([vehicle, gcs])
    while running:
        now = clock()
        deadline = min(session.poll(now), *(link.service(now) for link in sel.links))
        for link in sel.select(max(0.0, deadline - clock())):
            for data, _source in link.receive():
                session.receive_bytes(link.name, data, clock())
        for side, data in session.outgoing():
            links[side].send(data)

Errors for the CLI (each ``str()`` is one line, both are HexlinkError: ``main()`` prints
``hexlink: <line>`` and exits 2)::

    check_link_urls({"--vehicle": args.vehicle, "--gcs": args.gcs})   # LinkUrlError "--vehicle: '…': …; accepted: …"
    ...
    except LinkOpenError as e:                                         # (before any `except OSError`)
        raise e.with_flag(f"--{e.name}" if getattr(args, e.name) else f"link.{e.name}_url") from None
"""

from __future__ import annotations

import selectors
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol, Union

from hexlink.config.link_url import (  # noqa: F401  (re-exported: the one parse function)
    ACCEPTED_FORMS,
    LinkSpec,
    LinkUrlError,
    SerialSpec,
    TcpSpec,
    UdpSpec,
    check_link_urls,
    parse_link_url,
)
from hexlink.service.serial_link import SerialLink
from hexlink.service.tcp import TcpClientLink, TcpServerLink
from hexlink.service.transport import Address, LinkCounters, LinkOpenError, UdpLink  # noqa: F401


class Link(Protocol):
    """What the loop may rely on (see :mod:`hexlink.service.transport`)."""

    url: str
    name: str
    is_stream: bool
    counters: LinkCounters

    def __enter__(self) -> Link: ...
    def __exit__(self, *exc: object) -> None: ...
    def fileno(self) -> int | None: ...
    def filenos(self) -> tuple[int, ...]: ...
    @property
    def connected(self) -> bool: ...
    def receive(self, limit: int = ...) -> Iterator[tuple[bytes, Address | None]]: ...
    def send(self, data: bytes) -> bool: ...
    def service(self, now_s: float) -> float: ...
    def describe(self) -> str: ...


AnyLink = Union[UdpLink, TcpClientLink, TcpServerLink, SerialLink]


def open_link(
    url: str | LinkSpec, *, name: str, peer_only: bool = False, clock: Callable[[], float] | None = None
) -> AnyLink:
    """The link for ``url`` (not opened: use it as a context manager).

    ``name`` ("vehicle", "gcs") appears in every log line of the link. ``peer_only`` applies
    to udpout links (``[link] peer_address_only``). ``clock`` (monotonic seconds) times the
    reconnects of stream links. Raises :class:`LinkUrlError` for a malformed URL.
    """
    spec = parse_link_url(url) if isinstance(url, str) else url
    kw = {} if clock is None else {"clock": clock}
    if isinstance(spec, UdpSpec):
        return UdpLink(spec.url, name=name, peer_only=peer_only)
    if isinstance(spec, TcpSpec):
        cls = TcpClientLink if spec.mode == "tcp" else TcpServerLink
        return cls(spec.url, name=name, **kw)
    return SerialLink(spec.url, name=name, **kw)


class LinkSelector:
    """A selector over links whose fds come and go (reconnects, a tcpin client).

    :meth:`select` re-registers any link whose ``filenos()`` changed, waits at most
    ``timeout_s`` and returns the links with something to read (call ``receive()`` on each).
    A link with no fd (a TCP client between attempts) is simply not waited on: its
    ``service()`` deadline wakes the loop.
    """

    def __init__(self, links: Iterable[AnyLink]):
        self.links = list(links)
        self._sel = selectors.DefaultSelector()
        # per link: (fds, connects) as last registered; a new connection may reuse an fd number
        # that epoll already forgot (closing an fd drops it), so a changed count re-registers
        self._fds: dict[int, tuple[tuple[int, ...], int]] = {}

    def _sync(self) -> None:
        for i, link in enumerate(self.links):
            fds = link.filenos()
            key = (fds, link.counters.connects)
            old = self._fds.get(i)
            if key == old:
                continue
            for fd in old[0] if old else ():
                registered = self._sel.get_map().get(fd)
                if registered is not None and registered.data is link:
                    self._sel.unregister(fd)
            for fd in fds:
                try:
                    self._sel.register(fd, selectors.EVENT_READ, link)
                except KeyError:  # a reused fd number still registered for a closed socket
                    self._sel.unregister(fd)
                    self._sel.register(fd, selectors.EVENT_READ, link)
            self._fds[i] = key

    def select(self, timeout_s: float | None) -> list[AnyLink]:
        """Links readable within ``timeout_s`` (s; None waits forever), in the order given."""
        self._sync()
        if not self._sel.get_map():
            if timeout_s:
                time.sleep(timeout_s)
            return []
        ready = {id(key.data) for key, _ in self._sel.select(timeout_s)}
        return [link for link in self.links if id(link) in ready]

    def close(self) -> None:
        self._sel.close()

    def __enter__(self) -> LinkSelector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
