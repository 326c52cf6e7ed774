"""The systemd notify protocol (``sd_notify(3)``) without the systemd Python library.

systemd passes ``NOTIFY_SOCKET`` (a filesystem path, or ``@name`` for a Linux abstract
socket) to a ``Type=notify`` service; the service sends datagrams such as ``READY=1`` to it.
With ``WatchdogSec=`` set, systemd also passes ``WATCHDOG_USEC``; the service must send
``WATCHDOG=1`` more often than that, or it is killed and restarted.

The daemon's side of it (see docs/operations.md):

- :meth:`Notifier.ready` once the config is validated and both links are open;
- :meth:`Notifier.watchdog` from the control loop itself — never from a separate thread,
  so that a stuck loop stops the pings and systemd restarts the service;
- :meth:`Notifier.stopping` on SIGTERM / SIGINT, before shutting down.

Without ``NOTIFY_SOCKET`` (run from a shell, in Docker, in tests) every call is a no-op.
Sending never raises: a notify failure must never take the control loop down.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field


def watchdog_interval_s(env: Mapping[str, str] | None = None) -> float | None:
    """Seconds between ``WATCHDOG=1`` pings: half of ``WATCHDOG_USEC``, or None when unset.

    ``WATCHDOG_PID``, when given, must be this process (systemd sets it for the main PID);
    otherwise the watchdog is meant for another process and None is returned.
    """
    env = os.environ if env is None else env
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    if usec <= 0:
        return None
    return usec / 2e6


def _address(raw: str) -> str | bytes | None:
    """The socket address of a ``NOTIFY_SOCKET`` value, or None when it is not usable."""
    if not raw:
        return None
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()  # Linux abstract namespace
    if raw.startswith("/"):
        return raw
    return None  # vsock: and other forms are not supported


@dataclass
class Notifier:
    """Sends sd_notify messages to one socket; every method is a no-op when ``address`` is None.

    Build it with :meth:`from_env`. Failures are counted in ``send_errors`` and swallowed.
    The socket is opened on first use and closed by :meth:`close` (or ``with``).
    """

    address: str | bytes | None = None
    send_errors: int = 0
    sent: int = 0
    _sock: socket.socket | None = field(default=None, repr=False)

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> "Notifier":
        """A notifier for ``NOTIFY_SOCKET`` (path or ``@abstract``); no-op when unset."""
        env = os.environ if env is None else env
        return cls(address=_address(env.get("NOTIFY_SOCKET", "")))

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notify socket."""
        return self.address is not None

    def notify(self, state: str) -> bool:
        """Send one raw state string (``"KEY=VALUE\\n..."``); True when it was sent."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # never stall the control loop on a full queue
            self._sock.sendto(state.encode("utf-8", "replace"), self.address)
        except (OSError, ValueError):
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with an optional status line): config valid, links open."""
        msg = "READY=1"
        if status:
            msg += "\nSTATUS=" + _one_line(status)
        return self.notify(msg)

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: call from the control loop, at least every :func:`watchdog_interval_s`."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (with an optional reason): shutting down."""
        msg = "STOPPING=1"
        if status:
            msg += "\nSTATUS=" + _one_line(status)
        return self.notify(msg)

    def status(self, text: str) -> bool:
        """``STATUS=...``: one free-text line shown by ``systemctl status``."""
        return self.notify("STATUS=" + _one_line(text))

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
