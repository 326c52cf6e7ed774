"""MAVLink 2 without I/O: bytes in, messages out; messages in, bytes out.

Wraps pymavlink's generated ``MAVLink`` class (ardupilotmega dialect, a superset of common
that carries ESC_TELEMETRY_*). Every datagram is parsed on its own — the parser is reset
before each one — so a junk or truncated datagram can never swallow the next valid frame
(pymavlink's ``mavutil`` glues datagrams into one stream; we do not use it for UDP).

Import this module (not pymavlink directly) so MAVLink 2 is chosen before pymavlink loads.
"""

from __future__ import annotations

import os
import re

os.environ.setdefault("MAVLINK20", "1")

from dataclasses import dataclass, field  # noqa: E402

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from hexlink.link import wire  # noqa: E402

#: The generated dialect module: message classes and enums (``mavlink2.MAV_TYPE_GCS`` …).
dialect = mavlink2

MAV_COMP_ID_ONBOARD_COMPUTER = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

#: Largest MAVLink 2 frame: 10 header + 255 payload + 2 CRC + 13 signature.
MAX_FRAME_BYTES = 280
#: Datagrams larger than this are dropped whole (a UDP link carries a few frames at most).
MAX_DATAGRAM_BYTES = 8192
#: Frame starts tried per datagram before the rest of it is dropped.
MAX_RESYNC = 16
_MAGIC = re.compile(rb"[\xfd\xfe]")
_MAGIC_BYTES = (0xFD, 0xFE)


def _next_magic(data: bytes, start: int) -> int:
    m = _MAGIC.search(data, start)
    return -1 if m is None else m.start()


def payload_fits(m: mavlink2.MAVLink_message, payload_len: int) -> bool:
    """A decoded frame's payload is no longer than its message's wire size (MAVLink 2 may trim
    trailing zeros, MAVLink 1 drops the extensions; neither ever sends more). A 16-bit CRC lets
    one fake frame in 65 536 through; a fake header in junk announcing a length its message
    cannot have is caught here however its CRC came out (hypothesis found one: junk ``FE 6A``
    read as a 106-byte HEARTBEAT spanning the next four frames, CRC matching by chance)."""
    if isinstance(m, (mavlink2.MAVLink_unknown, mavlink2.MAVLink_bad_data)):
        return True  # no size to hold it to (they inherit the base class's unpacker)
    unpacker = getattr(type(m), "unpacker", None)
    return unpacker is None or payload_len <= unpacker.size


@dataclass
class DecodeStats:
    """Counters of what :meth:`Codec.decode` saw (never reset by the codec)."""

    datagrams: int = 0
    messages: int = 0
    bad_datagrams: int = 0
    bad_frames: int = 0
    unknown: int = 0


@dataclass
class Codec:
    """Encode and decode MAVLink 2 for one endpoint identity.

    ``decode(datagram)`` returns the valid messages in it, in order; anything invalid (bad
    magic, bad CRC, truncated, trailing garbage) is counted in ``stats`` and dropped.
    """

    system_id: int
    component_id: int
    stats: DecodeStats = field(default_factory=DecodeStats)

    def __post_init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self.mav.robust_parsing = True
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True

    # -- decoding ---------------------------------------------------------------------------
    def _reset_parser(self) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def decode(self, datagram: bytes) -> list[mavlink2.MAVLink_message]:
        """The valid, known messages of one datagram, in order; the rest is counted and dropped.

        Frames are looked for at every magic byte: after a bad or truncated frame the scan
        resumes at the next magic byte, so junk before a valid frame in the same datagram
        costs at most ``MAX_RESYNC`` attempts, never the frame itself.
        """
        st = self.stats
        st.datagrams += 1
        out: list[mavlink2.MAVLink_message] = []
        bad = 0
        pos = 0
        attempts = 0
        n = len(datagram)
        if n > MAX_DATAGRAM_BYTES:
            st.bad_datagrams += 1
            st.bad_frames += 1
            return out
        if type(datagram) is not bytes:  # bytearray, memoryview: the fast path slices bytes
            datagram = bytes(datagram)
        view = None
        p = self._parser
        while pos < n:
            idx = pos if datagram[pos] in _MAGIC_BYTES else _next_magic(datagram, pos)
            if idx < 0:
                bad += 1  # trailing bytes that hold no frame
                break
            if idx > pos:
                bad += 1  # junk before a magic byte
            attempts += 1
            if attempts > MAX_RESYNC:
                bad += 1
                break
            fast = wire.unpack_frame(datagram, idx)
            if fast is not None:  # a whole valid frame of a struct-packable message
                out.append(fast[0])
                pos = fast[1]
                continue
            self._reset_parser()
            if view is None:
                view = memoryview(datagram)
            chunk = view[idx : idx + MAX_FRAME_BYTES]
            try:
                m = p.parse_char(chunk)
            except Exception:  # pymavlink raises assorted errors on hostile input
                m = None
            if m is None or isinstance(m, mavlink2.MAVLink_bad_data) or not payload_fits(m, datagram[idx + 1]):
                bad += 1
                pos = idx + 1
                continue
            pos = idx + len(chunk) - p.buf_len()  # parse_char resets buf_index when done
            if isinstance(m, mavlink2.MAVLink_unknown):
                st.unknown += 1
            else:
                out.append(m)
        if bad:
            st.bad_frames += bad
            st.bad_datagrams += 1
        st.messages += len(out)
        return out

    # -- encoding ---------------------------------------------------------------------------
    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Pack one message with this endpoint's ids and sequence number; the sequence advances
        (mod 256) with every frame, so a receiver can count what it lost. (pymavlink's ``pack``
        alone does not advance it; its ``send`` does, which we do not use.)

        Unsigned frames of messages without string fields are packed by :mod:`hexlink.link.wire`
        (the same bytes, about five times faster); the rest by pymavlink."""
        mav = self.mav
        lay = None if mav.signing.sign_outgoing else wire.layout_of(msg)
        if lay is not None:
            data = wire.pack_frame(lay, msg, mav.seq, mav.srcSystem, mav.srcComponent)
        else:
            data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return data

    def encode_new(self, cls: type, *args) -> bytes:
        """``encode(cls(*args))`` without building the message when the fast path takes it (the
        same bytes; the per-tick senders use this)."""
        mav = self.mav
        lay = None if mav.signing.sign_outgoing else wire.layout_of_class(cls)
        if lay is None:
            return self.encode(cls(*args))
        data = wire.pack_args(lay, args, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        return data
