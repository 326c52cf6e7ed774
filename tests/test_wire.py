"""hexlink.link.wire against pymavlink itself: for every message of the dialect the fast path
takes, packing gives pymavlink's bytes and unpacking gives pymavlink's message (fields, header,
CRC, raw frame); whatever the fast path declines goes to pymavlink unchanged."""

from __future__ import annotations

import math
import random
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexlink.link import wire
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav

_RANGES = {
    "b": (-128, 127),
    "B": (0, 255),
    "h": (-32768, 32767),
    "H": (0, 65535),
    "i": (-(2**31), 2**31 - 1),
    "I": (0, 2**32 - 1),
    "q": (-(2**63), 2**63 - 1),
    "Q": (0, 2**64 - 1),
}


def _element_codes(cls) -> list[str]:
    """One struct code per element on the wire, read from pymavlink's payload format."""
    codes = []
    for count, code in re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format[1:]):
        codes += [code] * int(count or 1)
    return codes


def _random_message(cls, rnd: random.Random, zero_tail: bool):
    """An instance of ``cls`` with random field values of the right types (floats exactly
    representable in float32, so a round trip compares equal); with ``zero_tail`` the last
    wire fields are zero, exercising MAVLink 2 payload truncation."""
    codes = _element_codes(cls)
    elems = []
    for k, code in enumerate(codes):
        if zero_tail and k >= len(codes) // 2:
            elems.append(0.0 if code in "fd" else 0)
        elif code in "fd":
            elems.append(struct.unpack("<f", struct.pack("<f", rnd.uniform(-1e4, 1e4)))[0])
        else:
            lo, hi = _RANGES[code]
            elems.append(rnd.randint(lo, hi))
    wire_values, i = {}, 0
    for name, count in zip(cls.ordered_fieldnames, cls.array_lengths):
        if count:
            wire_values[name] = elems[i : i + count]
            i += count
        else:
            wire_values[name] = elems[i]
            i += 1
    return cls(*[wire_values[name] for name in cls.fieldnames])


def _pymavlink_pack(msg, seq: int, sysid: int, compid: int) -> bytes:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.seq = seq
    return msg.pack(m)


def _pymavlink_decode(frame: bytes):
    p = mav.MAVLink(None)
    p.robust_parsing = True
    return p.parse_char(bytearray(frame))


def _same_message(a, b) -> None:
    assert type(a) is type(b)
    # every attribute pymavlink's decoder sets, not only the ones hexlink reads
    va, vb = dict(vars(a)), dict(vars(b))
    assert vars(va.pop("_header")) == vars(vb.pop("_header"))
    assert va == vb
    assert a.get_header().__dict__ == b.get_header().__dict__
    assert a.get_crc() == b.get_crc()
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert a.get_payload() == b.get_payload()
    assert a.get_signed() == b.get_signed()
    for name in a.get_fieldnames():
        assert getattr(a, name) == getattr(b, name), name


ELIGIBLE = sorted(wire.LAYOUTS.values(), key=lambda lay: lay.msg_id)


def test_the_fast_path_covers_the_hot_messages_and_declines_string_fields():
    ids = {lay.msg_id for lay in ELIGIBLE}
    for cls in (
        mav.MAVLink_set_actuator_control_target_message,
        mav.MAVLink_local_position_ned_message,
        mav.MAVLink_attitude_quaternion_message,
        mav.MAVLink_actuator_output_status_message,
        mav.MAVLink_esc_telemetry_1_to_4_message,
        mav.MAVLink_heartbeat_message,
        mav.MAVLink_odometry_message,
    ):
        assert cls.id in ids, cls.msgname
    for cls in (mav.MAVLink_statustext_message, mav.MAVLink_param_value_message, mav.MAVLink_named_value_float_message):
        assert cls.id not in ids, cls.msgname
    assert len(ELIGIBLE) > 150  # most of the dialect


@pytest.mark.parametrize("lay", ELIGIBLE, ids=lambda lay: lay.cls.msgname)
def test_pack_and_unpack_match_pymavlink(lay):
    rnd = random.Random(lay.msg_id)
    for trial in range(6):
        msg = _random_message(lay.cls, rnd, zero_tail=trial % 2 == 1)
        seq, sysid, compid = rnd.randint(0, 255), rnd.randint(1, 255), rnd.randint(0, 255)
        ours = wire.pack_frame(lay, msg, seq, sysid, compid)
        theirs = _pymavlink_pack(msg, seq, sysid, compid)
        assert ours == theirs
        args = tuple(getattr(msg, f) for f in lay.cls.fieldnames)
        assert wire.pack_args(lay, args, seq, sysid, compid) == theirs
        got = wire.unpack_frame(b"\x00junk" + ours + b"\xfdmore", 5)
        assert got is not None and got[1] == 5 + len(ours)
        _same_message(got[0], _pymavlink_decode(ours))


def test_signed_frames_are_read_with_their_signature_like_pymavlink():
    msg = mav.MAVLink_local_position_ned_message(1234, 1.0, -2.0, 0.5, 0.25, 0.0, -1.0)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m.signing.secret_key = bytes(range(32))
    m.signing.link_id = 3
    m.signing.sign_outgoing = True
    m.signing.timestamp = 10**12
    frame = msg.pack(m)
    got = wire.unpack_frame(frame, 0)
    assert got is not None and got[1] == len(frame)
    _same_message(got[0], _pymavlink_decode(frame))


def test_what_the_fast_path_declines_it_leaves_to_pymavlink():
    msg = mav.MAVLink_attitude_quaternion_message(5, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0.0] * 4)
    frame = bytearray(_pymavlink_pack(msg, 0, 1, 1))
    assert wire.unpack_frame(bytes(frame), 0) is not None
    bad_crc = bytes(frame[:-1]) + bytes([frame[-1] ^ 1])
    assert wire.unpack_frame(bad_crc, 0) is None
    assert wire.unpack_frame(bytes(frame[:-3]), 0) is None  # truncated
    other_flags = bytearray(frame)
    other_flags[2] = 0x02
    assert wire.unpack_frame(bytes(other_flags), 0) is None
    v1 = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    assert wire.unpack_frame(msg.pack(v1, force_mavlink1=True), 0) is None
    text = _pymavlink_pack(mav.MAVLink_statustext_message(6, b"hello"), 0, 1, 1)
    assert wire.unpack_frame(text, 0) is None
    assert [m.get_type() for m in Codec(1, 1).decode(text)] == ["STATUSTEXT"]


def test_the_codec_decides_and_counts_as_it_did_with_pymavlink_alone(monkeypatch):
    """Datagrams of valid, corrupted, truncated and glued frames with junk between them: the
    messages and every counter are the same with and without the fast path."""
    rnd = random.Random(7)
    frames = [
        _pymavlink_pack(_random_message(lay.cls, rnd, False), k % 256, 1, 1) for k, lay in enumerate(ELIGIBLE[::7])
    ]
    frames.append(_pymavlink_pack(mav.MAVLink_statustext_message(6, b"hello"), 0, 1, 1))
    datagrams = []
    for _ in range(400):
        parts = []
        for _ in range(rnd.randint(1, 4)):
            f = bytearray(rnd.choice(frames))
            kind = rnd.random()
            if kind < 0.2:
                f[rnd.randrange(len(f))] ^= 1 << rnd.randrange(8)
            elif kind < 0.3:
                f = f[: rnd.randrange(1, len(f))]
            elif kind < 0.4:
                f = bytearray(rnd.randbytes(rnd.randint(1, 12))) + f
            parts.append(bytes(f))
        datagrams.append(b"".join(parts))

    def run(codec):
        return [[(m.get_type(), bytes(m.get_msgbuf())) for m in codec.decode(d)] for d in datagrams], codec.stats

    fast = run(Codec(1, 1))
    monkeypatch.setattr(wire, "unpack_frame", lambda data, start: None)
    slow = run(Codec(1, 1))
    assert fast == slow
    assert slow[1].bad_frames > 50 and slow[1].messages > 400  # the mix really has both


def test_codec_encodes_through_the_fast_path_and_advances_the_sequence():
    c = Codec(1, 191)
    msg = mav.MAVLink_set_actuator_control_target_message(7, 0, 1, 1, [0.5] * 6 + [math.nan, math.nan])
    a, b = c.encode(msg), c.encode(msg)
    assert a == _pymavlink_pack(msg, 0, 1, 191) and b == _pymavlink_pack(msg, 1, 1, 191)
    assert bytes(msg.get_msgbuf()) == b  # the tlog writer reads the frame off the message
    args = (7, 0, 1, 1, [0.5] * 6 + [math.nan, math.nan])
    assert c.encode_new(mav.MAVLink_set_actuator_control_target_message, *args) == _pymavlink_pack(msg, 2, 1, 191)
    text = c.encode_new(mav.MAVLink_statustext_message, 6, b"hi")  # not on the fast path: pymavlink packs it
    assert text == _pymavlink_pack(mav.MAVLink_statustext_message(6, b"hi"), 3, 1, 191)


@settings(max_examples=300, deadline=None)
@given(
    t=st.integers(0, 2**32 - 1),
    xs=st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=6, max_size=6),
)
def test_hypothesis_local_position_round_trip(t, xs):
    msg = mav.MAVLink_local_position_ned_message(t, *xs)
    frame = _pymavlink_pack(msg, 9, 1, 1)
    assert wire.pack_frame(wire.layout_of(msg), msg, 9, 1, 1) == frame
    got = wire.unpack_frame(frame, 0)
    ref = _pymavlink_decode(frame)
    assert got is not None
    for name in msg.get_fieldnames():
        a, b = getattr(got[0], name), getattr(ref, name)
        assert a == b or (math.isnan(a) and math.isnan(b))
