"""Serial link: ``/dev/ttyAMA0,921600`` or ``serial:/dev/ttyAMA0:921600`` — a byte stream with
the interface described in :mod:`hexlink.service.transport`.

pyserial opens and configures the device (raw 8N1, no flow control, the given baud, an
exclusive lock so two daemons cannot share a port); reads and writes then go straight to its
non-blocking file descriptor (``os.read`` / ``os.write``), so nothing ever blocks the loop.

A device that cannot be opened at start raises
:class:`~hexlink.service.transport.LinkOpenError` (one line: missing, permission denied, busy).
A device that fails later (a USB adapter unplugged, EIO) is closed, logged and reopened with
backoff (0.1 s doubling to 5 s) — the same device path, so a re-enumerated adapter comes back.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import time
from collections.abc import Callable, Iterator

from hexlink.config.link_url import SerialSpec, parse_link_url
from hexlink.service.transport import (
    Address,
    Backoff,
    LinkCounters,
    LinkOpenError,
    os_error_text,
)

log = logging.getLogger("hexlink.link")

READ_BYTES = 4096
MAX_READS = 64
#: Unsent bytes kept; beyond this whole frames are dropped. 921600 baud drains 4 KiB in 44 ms.
MAX_PENDING_BYTES = 4096


def _open_problem(exc: BaseException, device: str) -> str:
    """One line for a pyserial open failure (its own message repeats the errno twice)."""
    no = getattr(exc, "errno", None)
    if no == errno.ENOENT:
        return f"cannot open serial device {device}: no such device"
    if no in (errno.EACCES, errno.EPERM):
        return f"cannot open serial device {device}: permission denied (add the user to group dialout)"
    if no in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in str(exc):
        return f"cannot open serial device {device}: busy (another process has it open)"
    if no:
        return f"cannot open serial device {device}: {os.strerror(no)}"
    text = str(exc)
    if "Could not configure port" in text:  # termios refused the settings
        if os.strerror(errno.ENOTTY) in text:
            return f"cannot open serial device {device}: not a serial port ({os.strerror(errno.ENOTTY)})"
        return f"cannot configure serial device {device}: {text.split(': ', 1)[-1]}"
    return f"cannot open serial device {device}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"


def _hung_up(fd: int) -> bool:
    """True when the tty reports a hang-up or an error (POLLHUP / POLLERR / POLLNVAL)."""
    p = select.poll()
    p.register(fd, select.POLLIN)
    return any(ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL) for _, ev in p.poll(0))


class SerialLink:
    """A serial port through pyserial. Use as a context manager."""

    is_stream = True

    def __init__(
        self,
        url: str,
        *,
        name: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        backoff: Backoff | None = None,
    ):
        spec = parse_link_url(url)
        if not isinstance(spec, SerialSpec):
            raise ValueError(f"{url!r} is not a serial URL")
        self.url = url
        self.device, self.baud = spec.device, spec.baud
        self.name = name or "serial"
        self.clock = clock
        self.backoff = backoff or Backoff()
        self.counters = LinkCounters()
        self.port = None  # serial.Serial while open
        self._fd: int | None = None
        self._pending = bytearray()
        self._next_attempt: float | None = None  # None: outside the context
        self._opened_at = 0.0

    # -- opening ------------------------------------------------------------------------------
    def _open(self) -> None:
        import serial  # pyserial; imported here so UDP-only installs never load it

        port = serial.Serial()
        port.port = self.device
        port.baudrate = self.baud
        port.bytesize = serial.EIGHTBITS
        port.parity = serial.PARITY_NONE
        port.stopbits = serial.STOPBITS_ONE
        port.xonxoff = False
        port.rtscts = False
        port.timeout = 0
        port.write_timeout = 0
        port.exclusive = True
        try:
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkOpenError(self.name, self.url, _open_problem(exc, self.device)) from None
        self.port = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        self._pending = bytearray()
        self._opened_at = self.clock()
        c = self.counters
        c.connects += 1
        if c.connects > 1:
            c.reconnects += 1

    def __enter__(self) -> SerialLink:
        self._open()
        self._next_attempt = math.inf
        log.info("%s link %s: %s open at %d baud", self.name, self.url, self.device, self.baud)
        return self

    def _close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # a vanished device can fail on close; nothing to do about it
                pass
        self.port = None
        self._fd = None
        self._pending = bytearray()

    def __exit__(self, *exc: object) -> None:
        self._next_attempt = None
        self._close()

    def _lost(self, why: str) -> None:
        self._close()
        if self.clock() - self._opened_at >= 2.0:
            self.backoff.reset()
        delay = self.backoff.next_delay()
        self._next_attempt = self.clock() + delay
        log.warning("%s link %s: %s; reopening in %.1f s", self.name, self.url, why, delay)

    # -- the interface ------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._fd is not None

    def fileno(self) -> int | None:
        return self._fd

    def filenos(self) -> tuple[int, ...]:
        return () if self._fd is None else (self._fd,)

    def describe(self) -> str:
        state = "open" if self._fd is not None else "closed, reopening"
        return f"{self.name} {self.url} ({self.device} at {self.baud} baud, {state})"

    def receive(self, limit: int = MAX_READS) -> Iterator[tuple[bytes, Address | None]]:
        """Whatever bytes have arrived, in chunks, never blocking."""
        c = self.counters
        for _ in range(limit):
            fd = self._fd
            if fd is None:
                return
            try:
                data = os.read(fd, READ_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._lost(f"read failed: {os_error_text(exc)}")
                return
            if not data:
                # pyserial leaves VMIN=0, VTIME=0: a drained line reads b"" rather than EAGAIN.
                # Only POLLHUP/POLLERR says the device is gone; "readable" alone is not enough
                # (bytes may have arrived since the empty read — treating that as a hang-up
                # would close the port, and reopening it flushes what was buffered).
                if _hung_up(fd):
                    self._lost("device closed (hang-up)")
                return
            c.chunks_in += 1
            c.bytes_in += len(data)
            yield data, None

    def _flush(self) -> None:
        fd = self._fd
        if fd is None or not self._pending:
            return
        try:
            n = os.write(fd, self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lost(f"write failed: {os_error_text(exc)}")
            return
        self.counters.bytes_out += n
        del self._pending[:n]

    def send(self, data: bytes) -> bool:
        """Queue ``data`` and write what the driver takes now; False (never an exception) when
        the device is closed or the queue would overflow (the frame is dropped whole)."""
        c = self.counters
        if self._fd is None or len(self._pending) + len(data) > MAX_PENDING_BYTES:
            c.send_failures += 1
            return False
        self._pending += data
        self._flush()
        if self._fd is None:
            c.send_failures += 1
            return False
        c.sends += 1
        return True

    def service(self, now_s: float) -> float:
        """Flush queued bytes; reopen a lost device when its retry is due. Returns the next
        deadline (the retry time while closed, else soon if bytes wait, else inf)."""
        if self._next_attempt is None:
            return math.inf
        if self._fd is None and now_s >= self._next_attempt:
            try:
                self._open()
            except LinkOpenError as exc:
                delay = self.backoff.next_delay()
                self._next_attempt = now_s + delay
                log.warning("%s; retrying in %.1f s", exc, delay)
                return self._next_attempt
            self._next_attempt = math.inf
            log.info("%s link %s: %s reopened (reopen %d)", self.name, self.url, self.device, self.counters.reconnects)
        if self._fd is None:
            return self._next_attempt
        self._flush()
        if self._pending:
            return now_s + max(0.001, len(self._pending) * 10.0 / self.baud)
        return math.inf
