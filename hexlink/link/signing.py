"""MAVLink 2 message signing on the ground-station link: the key file, verification, outgoing signing.

The signature of a signed MAVLink 2 frame is the first 6 bytes of
``SHA-256(secret_key + header + payload + CRC + link_id + timestamp)`` — i.e. of the key
followed by every byte of the frame except the last 6 (pymavlink ``MAVLink_message.sign_packet``
and ``MAVLink.check_signature``, 2.4.50). The 13-byte signature block is
``link_id (1) | timestamp (6, little endian, 10 µs units since 2015-01-01 00:00 UTC) |
signature (6)``; a signed frame has bit 0 of ``incompat_flags`` (header byte 2) set.

Why not pymavlink's own check: it stores the stream's timestamp *before* it compares the
signature, so one forged frame carrying a future timestamp makes every later genuine frame
look like a replay (the real ground station is locked out). :class:`Verifier` verifies
first and only then, for a frame whose signature is good, requires the timestamp to exceed
the last accepted one of its stream ``(link_id, srcSystem, srcComponent)`` and advances it.
A frame that fails any check changes nothing.

A new stream (first good frame of a ``(link_id, system, component)``) is accepted when its
timestamp is at most :data:`NEW_STREAM_MAX_AGE` (60 s, as pymavlink) behind our clock; this
bounds replays of recorded traffic into a freshly started daemon. It follows that the ground
station's signing clock must be roughly right (pymavlink GCSs initialise it from the wall
clock; a GCS that starts at 0 is refused with :attr:`Verdict.STALE`).

The key file (:func:`load_key`) must be a regular file holding exactly 32 raw bytes or
64 hexadecimal characters (surrounding whitespace allowed), not all zero (an all-zero key
means "signing disabled" in MAVLink's SETUP_SIGNING), and neither readable nor writable by
group or others (``mode & 0o077 == 0``). Anything else raises
:class:`~hexlink.errors.ConfigError` naming ``signing.key_file``, before any socket opens.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hexlink.config import SigningConfig
from hexlink.errors import ConfigError
from hexlink.link.codec import Codec

KEY_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
MAVLINK_IFLAG_SIGNED = 0x01
MAGIC_V2 = 0xFD
HEADER_V2_BYTES = 10
#: 2015-01-01 00:00:00 UTC as a Unix time: the epoch of MAVLink signing timestamps.
EPOCH_2015_UNIX_S = 1420070400
#: Signing timestamps count 10 µs units.
TICKS_PER_S = 100_000
#: A new stream may start at most this far (60 s, in 10 µs units) behind our clock.
NEW_STREAM_MAX_AGE = 60 * TICKS_PER_S
KEY_FIELD = "signing.key_file"


def timestamp_now(wall: Callable[[], float] = time.time) -> int:
    """The current signing timestamp: 10 µs units since 2015-01-01 00:00 UTC."""
    return int((wall() - EPOCH_2015_UNIX_S) * TICKS_PER_S)


# ---------------------------------------------------------------------------------- the key


def parse_key(raw: bytes) -> bytes:
    """32 raw bytes, or 64 hex characters (whitespace around them allowed) → the 32-byte key.

    Raises ``ValueError`` saying what is wrong.
    """
    if len(raw) == KEY_BYTES:
        key = bytes(raw)
    else:
        text = raw.strip()
        if len(text) != 2 * KEY_BYTES:
            raise ValueError(
                f"key must be {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex characters, got {len(raw)} bytes"
            )
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise ValueError(f"key of {2 * KEY_BYTES} characters is not hexadecimal") from None
    if not any(key):
        raise ValueError("key is all zero (that means signing disabled)")
    return key


def load_key(key_file: str, config_path: str = "<config>") -> bytes:
    """Read and check the key file; a relative path is taken from the config file's directory.

    Raises :class:`ConfigError` (field ``signing.key_file``) when the file is missing,
    unreadable, not a regular file, open to group or others, or malformed.
    """
    path = Path(key_file)
    if not path.is_absolute() and config_path not in ("", "<config>"):
        path = Path(config_path).resolve().parent / path
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ConfigError(config_path, KEY_FIELD, f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(config_path, KEY_FIELD, f"{str(path)!r} is not a regular file")
        if st.st_mode & 0o077:
            raise ConfigError(
                config_path,
                KEY_FIELD,
                f"{str(path)!r} is open to group or others (mode {stat.S_IMODE(st.st_mode):04o}); chmod 600 it",
            )
        try:
            raw = os.read(fd, 4 * KEY_BYTES + 1)
        except OSError as exc:
            raise ConfigError(config_path, KEY_FIELD, f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    try:
        return parse_key(raw)
    except ValueError as exc:
        raise ConfigError(config_path, KEY_FIELD, f"{str(path)!r}: {exc}") from None


def key_from_config(cfg: SigningConfig, config_path: str = "<config>") -> bytes | None:
    """The key, or None when no key file is configured (signing off)."""
    return None if not cfg.key_file else load_key(cfg.key_file, config_path)


# ---------------------------------------------------------------------------------- frames


def is_signed(frame: bytes) -> bool:
    """True for a MAVLink 2 frame with the signed flag set."""
    return len(frame) >= 3 and frame[0] == MAGIC_V2 and bool(frame[2] & MAVLINK_IFLAG_SIGNED)


def frame_signature(key: bytes, signed_frame: bytes) -> bytes:
    """The 6 signature bytes a signed frame must end with (SHA-256 of key + all but the last 6)."""
    return hashlib.sha256(key + bytes(signed_frame[:-6])).digest()[:6]


def signature_fields(signed_frame: bytes) -> tuple[int, int, int, int]:
    """(link_id, timestamp, srcSystem, srcComponent) of a signed MAVLink 2 frame."""
    block = signed_frame[-SIGNATURE_BLOCK_BYTES:]
    return block[0], int.from_bytes(block[1:7], "little"), signed_frame[5], signed_frame[6]


def sign_frame(key: bytes, unsigned_frame: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign a MAVLink 2 frame that already has the signed flag set in its header (and CRC).

    For tests and tools; the daemon signs through pymavlink (:func:`signing_codec`).
    """
    body = bytes(unsigned_frame) + bytes([link_id]) + timestamp.to_bytes(6, "little")
    return body + hashlib.sha256(key + body).digest()[:6]


# ---------------------------------------------------------------------------------- verifying


class Verdict(enum.Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"  #: good signature, timestamp not after its stream's last accepted one
    STALE = "stale"  #: good signature, new stream more than 60 s behind our clock


@dataclass
class VerifyStats:
    ok: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replay: int = 0
    stale: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class Verifier:
    """Checks incoming frames against one key. Verify first; only a good frame moves a stream.

    ``clock()`` gives our signing timestamp (10 µs units since 2015), used only to judge new
    streams. ``streams`` maps ``(link_id, srcSystem, srcComponent)`` to the newest accepted
    timestamp; only frames with a good signature create entries, so nobody without the key
    can grow it.
    """

    key: bytes
    clock: Callable[[], int] = timestamp_now
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    stats: VerifyStats = field(default_factory=VerifyStats)

    def check(self, frame: bytes) -> Verdict:
        """Judge one complete frame (as decoded: header … CRC [+ signature block])."""
        verdict = self._check(frame)
        setattr(self.stats, verdict.value, getattr(self.stats, verdict.value) + 1)
        return verdict

    def _check(self, frame: bytes) -> Verdict:
        if not is_signed(frame) or len(frame) < HEADER_V2_BYTES + 2 + SIGNATURE_BLOCK_BYTES:
            return Verdict.UNSIGNED
        if not hmac.compare_digest(frame_signature(self.key, frame), bytes(frame[-6:])):
            return Verdict.BAD_SIGNATURE  # nothing stored: a forgery cannot move a stream
        link_id, ts, sysid, compid = signature_fields(frame)
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is None:
            if ts + NEW_STREAM_MAX_AGE < self.clock():
                return Verdict.STALE
        elif ts <= last:
            return Verdict.REPLAY
        self.streams[stream] = ts
        return Verdict.OK


# ---------------------------------------------------------------------------------- signing


class SigningCodec(Codec):
    """A :class:`Codec` whose outgoing frames are signed (pymavlink's ``mav.signing``).

    Before each frame the signing timestamp is moved up to the wall clock (pymavlink only
    adds 1 per frame, which would fall behind real time and make a restarted peer refuse us
    as a stale stream); it never goes backwards.
    """

    def __init__(
        self, system_id: int, component_id: int, key: bytes, link_id: int, clock: Callable[[], int] = timestamp_now
    ):
        super().__init__(system_id, component_id)
        s = self.mav.signing
        s.secret_key = key
        s.link_id = link_id
        s.sign_outgoing = True
        s.timestamp = clock()
        self._clock = clock

    def encode(self, msg) -> bytes:
        s = self.mav.signing
        s.timestamp = max(s.timestamp, self._clock())
        return super().encode(msg)
