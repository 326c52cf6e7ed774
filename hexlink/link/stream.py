"""MAVLink from a byte stream (serial, TCP) without I/O: bytes of any split in, messages out.

:class:`StreamDecoder` keeps the bytes of an unfinished frame between calls, so a frame split
across reads parses, and several frames in one read all parse. It does its own framing —
magic byte, length, incompat flags (MAVLink 2) → frame length — and hands each complete
candidate frame to one persistent pymavlink generated ``MAVLink`` object's ``decode`` (CRC
with crc_extra, payload unpacking: the same message objects as
:class:`hexlink.link.codec.Codec`).

Why not pymavlink's own ``parse_buffer``: after a bad CRC it drops the whole frame length
that the (possibly corrupt) length byte announced, so one corrupt length byte can swallow
the valid frames after it. Here a failed candidate costs one byte: the scan resumes at the
next magic byte after the failed one's start, so a corrupt byte costs at most the frame it
hits, and junk between frames costs nothing but itself (tests/test_stream_decoder.py).

Frames with a message id the dialect does not know carry no checkable CRC (no crc_extra). One
is skipped whole, counted in ``unknown``, only when a magic byte follows it and no known,
CRC-checked frame starts inside it; otherwise it is treated as junk and the scan goes on one
byte later, so a fake header in junk cannot swallow the frame behind it (hypothesis found
exactly that: a 6-byte MAVLink 1 header in junk announcing the length of the next frame).

Import this module (or :mod:`hexlink.link.codec`) before pymavlink so MAVLink 2 is chosen.
"""

from __future__ import annotations

from hexlink.link.codec import MAX_FRAME_BYTES, DecodeStats, mavlink2, payload_fits

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_V1_BYTES = 6
HEADER_V2_BYTES = 10
CRC_BYTES = 2
SIGNATURE_BYTES = 13
IFLAG_SIGNED = 0x01
_MAGICS = (MAGIC_V1, MAGIC_V2)


def frame_length(buf: bytes | bytearray, i: int) -> int | None:
    """Length in bytes of the frame starting at ``buf[i]`` (a magic byte), or None when the
    header bytes that decide it have not all arrived yet. 0 means "not a frame" (MAVLink 2
    incompat flags other than SIGNED)."""
    avail = len(buf) - i
    if buf[i] == MAGIC_V2:
        if avail < 3:
            return None
        incompat = buf[i + 2]
        if incompat & ~IFLAG_SIGNED:
            return 0
        return HEADER_V2_BYTES + buf[i + 1] + CRC_BYTES + (SIGNATURE_BYTES if incompat & IFLAG_SIGNED else 0)
    if avail < 2:
        return None
    return HEADER_V1_BYTES + buf[i + 1] + CRC_BYTES


class StreamDecoder:
    """Persistent MAVLink 1/2 framing over a byte stream; one per link (per connection).

    ``feed(data)`` returns the valid, known messages completed by ``data``, in order. Bytes
    that are not part of a valid frame are counted in :attr:`stats` and dropped:

    - ``datagrams``: chunks fed (reads from the link);
    - ``messages``: messages returned;
    - ``bad_frames``: failed candidate frames (bad CRC, bad length, bad flags) plus runs of
      junk bytes outside any frame (one per run, as :class:`Codec` counts junk in a datagram);
    - ``bad_datagrams``: chunks in which anything bad was found;
    - ``unknown``: well-framed messages with an id the dialect does not know.

    At most one frame's worth of bytes (:data:`MAX_FRAME_BYTES`) is kept between calls.
    Call :meth:`reset` when the underlying connection is replaced (a TCP reconnect) so the
    tail of the old connection cannot join the head of the new one.
    """

    def __init__(self, stats: DecodeStats | None = None):
        self.stats = stats if stats is not None else DecodeStats()
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True
        self._buf = bytearray()
        self._in_junk = False  # the previous call ended inside a junk run (count it once)

    def reset(self) -> None:
        """Forget any partial frame (a new connection starts a new stream)."""
        self._buf = bytearray()
        self._in_junk = False

    @property
    def pending_bytes(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def _verified_at(self, buf: bytearray, j: int) -> bool | None:
        """Whether a known, CRC-checked frame starts at ``buf[j]`` (None: not all there yet)."""
        length = frame_length(buf, j)
        if length is None or (length and j + length > len(buf)):
            return None
        if not length:
            return False
        try:
            m = self._mav.decode(buf[j : j + length])
        except Exception:  # noqa: BLE001 - pymavlink's assorted errors on hostile input
            return False
        return not isinstance(m, (mavlink2.MAVLink_bad_data, mavlink2.MAVLink_unknown)) and payload_fits(m, buf[j + 1])

    def _judge_unknown(self, buf: bytearray, pos: int, end: int) -> bool | None:
        """Accept a frame with an unknown id (no CRC to check) spanning ``buf[pos:end]``?

        True only when a magic byte follows it and no CRC-checked known frame starts inside
        it; False when either fails (it is junk that happens to look like a header); None
        while the bytes that decide have not all arrived."""
        n = len(buf)
        if end >= n:
            return None
        if buf[end] not in _MAGICS:
            return False
        for j in range(pos + 1, end):
            if buf[j] in _MAGICS:
                inner = self._verified_at(buf, j)
                if inner is None:
                    return None
                if inner:
                    return False
        return True

    def feed(self, data: bytes | bytearray | memoryview) -> list[mavlink2.MAVLink_message]:
        """Append ``data`` to the stream; return the messages it completes, in order."""
        st = self.stats
        st.datagrams += 1
        buf = self._buf
        buf += data
        out: list[mavlink2.MAVLink_message] = []
        bad = 0
        n = len(buf)
        pos = 0
        while pos < n:
            b = buf[pos]
            if b not in _MAGICS:
                # junk: skip to the next magic byte, one count per run
                j = pos + 1
                while j < n and buf[j] not in _MAGICS:
                    j += 1
                if not self._in_junk:
                    bad += 1
                    self._in_junk = True
                pos = j
                continue
            length = frame_length(buf, pos)
            if length is None or (length and pos + length > n):
                break  # the rest of this frame has not arrived yet
            if length == 0:
                bad += 1
                pos += 1
                self._in_junk = True
                continue
            end = pos + length
            try:
                m = self._mav.decode(buf[pos:end])
            except Exception:  # MAVError, and pymavlink's assorted errors on hostile input
                m = None
            if m is None or isinstance(m, mavlink2.MAVLink_bad_data) or not payload_fits(m, buf[pos + 1]):
                bad += 1
                pos += 1
                self._in_junk = True
                continue
            if isinstance(m, mavlink2.MAVLink_unknown):
                verdict = self._judge_unknown(buf, pos, end)
                if verdict is None:
                    break  # decide when more bytes have arrived
                if not verdict:
                    bad += 1  # unverifiable and contradicted by what follows: junk
                    pos += 1
                    self._in_junk = True
                    continue
                st.unknown += 1
            else:
                out.append(m)
            self._in_junk = False
            pos = end
        del buf[:pos]
        if len(buf) > MAX_FRAME_BYTES:  # cannot happen (a frame is at most that long); bound anyway
            del buf[: len(buf) - MAX_FRAME_BYTES]
            bad += 1
        if bad:
            st.bad_frames += bad
            st.bad_datagrams += 1
        st.messages += len(out)
        return out
