"""The serial link through a pseudo-terminal pair: the link opens the slave side with pyserial
(real termios settings), the test plays the flight controller on the master side."""

from __future__ import annotations

import logging
import os
import random
import select
import termios
import time

import pytest

from hexlink.errors import HexlinkError
from hexlink.link.codec import Codec, mavlink2
from hexlink.link.stream import StreamDecoder
from hexlink.service.links import LinkOpenError, LinkSelector, SerialLink, open_link

FC = Codec(1, 1)
DAEMON = Codec(1, 191)


def feedback(i: int) -> bytes:
    t_ms = 4 * i
    return FC.encode(mavlink2.MAVLink_local_position_ned_message(t_ms, 0.1 * i, 0.0, -1.0, 0.0, 0.0, 0.0)) + FC.encode(
        mavlink2.MAVLink_attitude_quaternion_message(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
    )


def command(i: int) -> bytes:
    return DAEMON.encode(
        mavlink2.MAVLink_set_actuator_control_target_message(i, 0, 1, 1, [i % 7 / 10.0] * 6 + [0.0, 0.0])
    )


@pytest.fixture
def pty():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)  # the link opens it by name, like a real device
    os.set_blocking(master, False)
    yield master, path
    try:
        os.close(master)
    except OSError:
        pass


def read_master(master: int, want_msgs: int, timeout_s: float = 5.0) -> list:
    dec = StreamDecoder()
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want_msgs and time.monotonic() < deadline:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            out += dec.feed(os.read(master, 4096))
    return out


def drain_link(link, dec: StreamDecoder, out: list, until, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    with LinkSelector([link]) as sel:
        while not until():
            assert time.monotonic() < deadline, link.describe()
            now = time.monotonic()
            for ready in sel.select(max(0.0, min(0.05, link.service(now) - now))):
                for data, src in ready.receive():
                    assert src is None
                    out += dec.feed(data)


@pytest.mark.parametrize(
    ("form", "baud", "speed"),
    [
        ("{},921600", 921600, termios.B921600),
        ("serial:{}:921600", 921600, termios.B921600),
        ("{},57600", 57600, termios.B57600),
        ("serial:{}:115200", 115200, termios.B115200),
    ],
)
def test_opens_with_real_termios_settings(pty, form, baud, speed):
    _, path = pty
    link = open_link(form.format(path), name="vehicle")
    assert isinstance(link, SerialLink) and link.baud == baud and link.device == path
    with link:
        iflag, oflag, cflag, lflag, ispeed, ospeed, _ = termios.tcgetattr(link.fileno())
        assert (ispeed, ospeed) == (speed, speed), "baud set on the line"
        assert cflag & termios.CSIZE == termios.CS8 and not cflag & termios.PARENB and not cflag & termios.CSTOPB, "8N1"
        assert not cflag & termios.CRTSCTS and not iflag & (termios.IXON | termios.IXOFF), "no flow control"
        assert not lflag & (termios.ICANON | termios.ECHO | termios.ISIG), "raw: no line discipline"
        assert not oflag & termios.OPOST and not iflag & (termios.ICRNL | termios.INLCR), "bytes pass unchanged"
        assert link.connected and f"{path} at {baud} baud" in link.describe()


def test_frames_both_ways_with_split_writes(pty):
    master, path = pty
    n = 200
    stream = b"".join(feedback(i) for i in range(n))
    rnd = random.Random(3)
    with open_link(f"{path},921600", name="vehicle") as link:
        got: list = []
        dec = StreamDecoder()
        pos = 0
        while pos < len(stream):  # the "flight controller" writes in odd-sized pieces
            step = rnd.choice([1, 2, 3, 7, 13, 40, 64, 101, 300])
            os.write(master, stream[pos : pos + step])
            pos += step
            if rnd.random() < 0.2:
                drain_link(link, dec, got, lambda: True)  # one pass
                for data, _ in link.receive():
                    got += dec.feed(data)
        drain_link(link, dec, got, lambda: len(got) >= 2 * n)
        assert [bytes(m.get_msgbuf()) for m in got] == [bytes(m.get_msgbuf()) for m in StreamDecoder().feed(stream)]
        assert [m.time_boot_ms for m in got[::2]] == [4 * i for i in range(n)]
        assert dec.stats.bad_frames == 0

        for i in range(n):
            assert link.send(command(i)), f"command {i} queued"
            link.service(time.monotonic())
        deadline = time.monotonic() + 5
        while link.service(time.monotonic()) != float("inf") and time.monotonic() < deadline:
            time.sleep(0.001)
        back = read_master(master, n)
        assert [m.time_usec for m in back] == list(range(n)), "every command, in order"
        c = link.counters
        assert c.bytes_in == len(stream) and c.bytes_out == sum(len(command(i)) for i in range(n))
        assert c.send_failures == 0


def test_missing_device_is_one_line(tmp_path):
    url = f"{tmp_path}/ttyNOPE,921600"
    with pytest.raises(LinkOpenError) as ei, open_link(url, name="vehicle"):
        pass
    msg = str(ei.value)
    assert msg == f"vehicle link {url}: cannot open serial device {tmp_path}/ttyNOPE: no such device"
    assert isinstance(ei.value, HexlinkError)


def test_not_a_tty_and_busy_are_one_line(pty, tmp_path):
    f = tmp_path / "plain"
    f.write_bytes(b"")
    with pytest.raises(LinkOpenError) as ei:
        SerialLink(f"{f},9600", name="vehicle").__enter__()
    assert str(ei.value).endswith(f"cannot open serial device {f}: not a serial port (Inappropriate ioctl for device)")
    _, path = pty
    with open_link(f"{path},921600", name="vehicle"):
        with pytest.raises(LinkOpenError) as ei:
            open_link(f"serial:{path}:921600", name="gcs").__enter__()
    assert (
        str(ei.value)
        == f"gcs link serial:{path}:921600: cannot open serial device {path}: busy (another process has it open)"
    )


def test_device_that_vanishes_is_retried_not_raised(pty, caplog):
    caplog.set_level(logging.INFO, logger="hexlink.link")
    master, path = pty
    with open_link(f"{path},921600", name="vehicle") as link:
        os.write(master, feedback(0))
        got: list = []
        dec = StreamDecoder()
        drain_link(link, dec, got, lambda: len(got) == 2)
        os.close(master)  # the adapter is unplugged: EIO on the slave side
        drain_link(link, dec, got, lambda: not link.connected)
        assert link.send(command(0)) is False and link.fileno() is None
        t = time.monotonic()
        nxt = link.service(t)
        assert t < nxt < t + 10, "a reopen is scheduled"
        link.service(nxt + 0.01)  # the pty is gone for good: the reopen fails, logged, rescheduled
    text = caplog.text
    assert (
        f"vehicle link {path},921600: read failed" in text
        or f"vehicle link {path},921600: device closed (hang-up)" in text
    )
    assert "reopening in 0.1 s" in text
    assert "retrying in 0.2 s" in text


def test_readable_is_not_a_hang_up_but_pollhup_is(pty):
    """Regression (found by bench/bench_serial.py under load): an empty read followed by data
    arriving looked like a hang-up; the port was closed and the reopen flushed ~100 ms of
    feedback. Only POLLHUP/POLLERR mean the device is gone."""
    from hexlink.service.serial_link import _hung_up

    master, path = pty
    with open_link(f"{path},921600", name="vehicle") as link:
        os.write(master, b"\x00" * 10)
        time.sleep(0.05)
        assert select.select([link.fileno()], [], [], 0)[0], "readable"
        assert not _hung_up(link.fileno()), "data waiting is not a hang-up"
        os.close(master)
        time.sleep(0.05)
        assert _hung_up(link.fileno()), "the other side gone is"


def test_bytes_arriving_after_an_empty_read_keep_the_port_open(pty, monkeypatch):
    """The race itself, made deterministic: the read finds the line drained (b""), then bytes
    arrive before the hang-up check. The port must stay open and the bytes be read next."""
    import hexlink.service.serial_link as sl

    master, path = pty
    real_read = os.read
    calls = {"n": 0}

    def read_once_empty(fd, n):
        calls["n"] += 1
        return b"" if calls["n"] == 1 else real_read(fd, n)

    with open_link(f"{path},921600", name="vehicle") as link:
        os.write(master, feedback(1))
        time.sleep(0.05)
        monkeypatch.setattr(sl.os, "read", read_once_empty)
        assert list(link.receive()) == [], "the empty read ends this pass"
        monkeypatch.setattr(sl.os, "read", real_read)
        assert link.connected, "not mistaken for a hang-up"
        data = b"".join(d for d, _ in link.receive())
        assert [m.get_type() for m in StreamDecoder().feed(data)] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
        assert link.counters.connects == 1


def test_a_busy_writer_loses_nothing(pty):
    """The flight controller writes without pause while the link reads: every byte arrives,
    on one open of the port (no false hang-up, no reopen)."""
    import threading

    master, path = pty
    frames = [feedback(i) for i in range(1500)]
    with open_link(f"{path},921600", name="vehicle") as link:

        def writer():
            rnd = random.Random(5)
            for f in frames:
                view = memoryview(f)
                while view:
                    try:
                        n = os.write(master, view)
                    except BlockingIOError:
                        time.sleep(0.0005)
                        continue
                    view = view[n:]
                if rnd.random() < 0.05:
                    time.sleep(0.001)

        t = threading.Thread(target=writer)
        t.start()
        got: list = []
        dec = StreamDecoder()
        drain_link(link, dec, got, lambda: len(got) >= 2 * len(frames), timeout_s=30)
        t.join()
        assert len(got) == 2 * len(frames) and dec.stats.bad_frames == 0
        assert link.counters.connects == 1 and link.counters.reconnects == 0
