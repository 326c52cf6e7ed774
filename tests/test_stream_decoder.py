"""hexlink.link.stream.StreamDecoder: MAVLink from a byte stream, any split, junk, corruption.

The reference is the frames themselves: pymavlink packs each message, and a decoded message's
``get_msgbuf()`` must be exactly the bytes that were packed (so header, payload, CRC and
signature all survived), in the order they were sent.
"""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hexlink.link.codec import MAX_FRAME_BYTES, Codec, mavlink2
from hexlink.link.stream import StreamDecoder, frame_length


def _signed_packer(key: bytes) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 3
    mav.signing.timestamp = 123_456_789
    return mav


def real_frames() -> list[bytes]:
    """Frames as the daemon and the simulator send them, several types, two of them signed."""
    v = Codec(1, 1)
    d = Codec(1, 191)
    signed = _signed_packer(bytes(range(32)))
    msgs = [
        (
            v,
            mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3),
        ),
        (v, mavlink2.MAVLink_local_position_ned_message(1000, 0.5, -0.25, -1.5, 0.01, 0.02, -0.03)),
        (
            v,
            mavlink2.MAVLink_attitude_quaternion_message(
                1000, 0.999, 0.01, -0.02, 0.03, 0.1, -0.2, 0.3, [0.0, 0.0, 0.0, 0.0]
            ),
        ),
        (
            d,
            mavlink2.MAVLink_set_actuator_control_target_message(
                1_000_000, 0, 1, 1, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.0, 0.0]
            ),
        ),
        (d, mavlink2.MAVLink_statustext_message(mavlink2.MAV_SEVERITY_INFO, b"DISARMED->IDLE: arm command")),
        (v, mavlink2.MAVLink_esc_telemetry_1_to_4_message([20] * 4, [1] * 4, [1200] * 4, [10] * 4, [100] * 4, [5] * 4)),
        (d, mavlink2.MAVLink_command_ack_message(400, 0)),
        (v, mavlink2.MAVLink_local_position_ned_message(1004, 0.51, -0.26, -1.49, 0.0, 0.0, 0.0)),
    ]
    frames = [codec.encode(m) for codec, m in msgs]
    frames.insert(3, mavlink2.MAVLink_command_long_message(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(signed))
    frames.append(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(signed))
    # a MAVLink 1 frame too (the Codec accepts both)
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frames.append(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(v1, force_mavlink1=True))
    return frames


FRAMES = real_frames()
STREAM = b"".join(FRAMES)


def decoded(out) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for m in out]


def feed_all(chunks) -> tuple[list[bytes], StreamDecoder]:
    d = StreamDecoder()
    out = []
    for c in chunks:
        out += d.feed(c)
    return decoded(out), d


def test_fixture_is_what_it_claims():
    # several types, both signed and unsigned, v1 and v2, and frame_length agrees with pymavlink
    assert len({f[7] | f[8] << 8 | f[9] << 16 for f in FRAMES if f[0] == 0xFD}) >= 7
    assert sum(1 for f in FRAMES if f[0] == 0xFD and f[2] & 1) == 2
    assert any(f[0] == 0xFE for f in FRAMES)
    for f in FRAMES:
        assert frame_length(f, 0) == len(f)
    # each frame alone is what the datagram Codec decodes (an independent path through pymavlink)
    c = Codec(9, 9)
    for f in FRAMES:
        assert decoded(c.decode(f)) == [f]


def test_whole_stream_in_one_read():
    got, d = feed_all([STREAM])
    assert got == FRAMES
    assert d.stats.messages == len(FRAMES) and d.stats.bad_frames == 0 and d.pending_bytes == 0


def test_every_split_offset_parses_identically():
    for i in range(len(STREAM) + 1):
        got, d = feed_all([STREAM[:i], STREAM[i:]])
        assert got == FRAMES, f"split at byte {i}"
        assert d.stats.bad_frames == 0, f"split at byte {i}: {d.stats}"


def test_every_pair_of_split_offsets_in_the_first_frames():
    head = b"".join(FRAMES[:4])  # ~150 bytes: every (i, j) pair, three reads
    for i in range(len(head) + 1):
        for j in range(i, len(head) + 1):
            got, _ = feed_all([head[:i], head[i:j], head[j:]])
            assert got == FRAMES[:4], f"splits at {i}, {j}"


def test_byte_by_byte():
    got, d = feed_all([bytes([b]) for b in STREAM])
    assert got == FRAMES
    assert d.stats.datagrams == len(STREAM)


def test_frames_come_out_as_soon_as_complete():
    d = StreamDecoder()
    f0, f1 = FRAMES[0], FRAMES[1]
    assert d.feed(f0[:-1]) == []
    assert decoded(d.feed(f0[-1:] + f1[:5])) == [f0]  # no waiting for the next frame
    assert d.pending_bytes == 5


JUNKS = [
    b"\x00",
    b"hello world",
    b"\xfd",  # a lone magic byte
    b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00",  # a header announcing 255 bytes, no frame
    b"\xfe\x09\x00",  # a truncated v1 header
    b"\xfd\x05\x02",  # a v2 header with an unknown incompat flag
    bytes(range(0xF0, 0x100)),  # includes both magic bytes
    b"\xfd\x04\x00\x00\x00\x01\x01\xff\xff\x7f\x01\x02",  # unknown message id, truncated
]


def test_junk_between_n_valid_frames_loses_none():
    parts = []
    for k, f in enumerate(FRAMES):
        parts.append(JUNKS[k % len(JUNKS)])
        parts.append(f)
    parts.append(b"trailing junk")
    stream = b"".join(parts)
    # plenty of valid frames after the last junk, so any announced length is covered
    tail = FRAMES * 3
    got, d = feed_all([stream, b"".join(tail)])
    assert got == FRAMES + tail
    assert d.stats.bad_frames >= len(FRAMES), "every junk run was counted"
    # same through a random chunking
    rnd = random.Random(7)
    data = stream + b"".join(tail)
    cuts = sorted(rnd.sample(range(1, len(data)), 60))
    chunks = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]
    got2, _ = feed_all(chunks)
    assert got2 == FRAMES + tail


@pytest.mark.parametrize(
    "victim", [1, 3, 4, 10]
)  # LOCAL_POSITION_NED, signed COMMAND_LONG, SET_ACTUATOR_CONTROL_TARGET, MAVLink 1
def test_a_bit_flip_costs_only_the_frame_it_hits(victim):
    tail = FRAMES[:8]  # > MAX_FRAME_BYTES of valid frames behind, covering any corrupted length
    assert sum(map(len, tail)) > MAX_FRAME_BYTES
    start = sum(len(f) for f in FRAMES[:victim])
    frame = FRAMES[victim]
    signed = frame[0] == 0xFD and frame[2] & 1
    others = FRAMES[:victim] + FRAMES[victim + 1 :] + tail
    stream = STREAM + b"".join(tail)
    for byte in range(len(frame)):
        for bit in range(8):
            bad = bytearray(stream)
            bad[start + byte] ^= 1 << bit
            got, d = feed_all([bytes(bad)])
            if signed and byte >= len(frame) - 13:
                # the signature block is outside the CRC: the frame passes with the flipped byte,
                # and hexlink.link.signing rejects it later (tests/test_signing.py)
                flipped = bytes(bad[start : start + len(frame)])
                assert got == FRAMES[:victim] + [flipped] + FRAMES[victim + 1 :] + tail
                continue
            assert got == others, f"flip at byte {byte} bit {bit}: lost more (or less) than its own frame"
            assert d.stats.bad_frames + d.stats.unknown >= 1


def test_pymavlink_parse_buffer_loses_more_on_a_corrupt_length():
    """Why the decoder does its own framing: pymavlink's parser, given a frame whose length
    byte was corrupted upwards, consumes that many bytes and drops the frames inside them."""
    victim = 1
    start = sum(len(f) for f in FRAMES[:victim])
    bad = bytearray(STREAM + b"".join(FRAMES))
    bad[start + 1] = 200  # LOCAL_POSITION_NED announces 200 payload bytes instead of 28
    expected = FRAMES[:victim] + FRAMES[victim + 1 :] + FRAMES

    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    theirs = [m for m in (p.parse_buffer(bytes(bad)) or []) if not isinstance(m, mavlink2.MAVLink_bad_data)]
    ours, _ = feed_all([bytes(bad)])
    assert ours == expected
    assert len(theirs) < len(expected), "pymavlink's parser lost frames behind the corrupt one"


def test_reset_forgets_a_partial_frame():
    d = StreamDecoder()
    d.feed(FRAMES[1][:20])
    d.reset()
    assert d.pending_bytes == 0
    assert decoded(d.feed(FRAMES[0])) == [FRAMES[0]]


def test_unknown_message_id_is_skipped_whole_when_a_frame_follows():
    # a well-formed frame with an id the dialect does not know (no crc_extra to check)
    body = bytes([0xFD, 4, 0, 0, 7, 1, 1, 0x10, 0x27, 0x00]) + b"\x01\x02\x03\x04" + b"\xaa\xbb"
    got, d = feed_all([FRAMES[0] + body + FRAMES[1]])
    assert got == [FRAMES[0], FRAMES[1]]
    assert d.stats.unknown == 1


def test_a_fake_header_in_junk_cannot_swallow_the_next_frame():
    """Found by the hypothesis test below: junk ending in a MAVLink 1 header with an unknown id
    whose announced length covers exactly the next frame, followed by another frame's magic."""
    fake = b"\xfe\x13\x00\x00\x00\x58"  # v1, 19-byte payload: 6 + 19 + 2 = 27 = 6 + len(heartbeat)
    assert frame_length(fake, 0) == len(fake) + len(FRAMES[0])
    got, d = feed_all([FRAMES[0] + fake + FRAMES[0] + FRAMES[1]])
    assert got == [FRAMES[0], FRAMES[0], FRAMES[1]]
    assert d.stats.unknown == 0 and d.stats.bad_frames >= 1


def test_a_fake_header_whose_crc_matches_by_chance_swallows_nothing():
    """Hypothesis's find (a fresh-clone CI run, issue 21): junk ``FE 6A`` before a frame reads as
    a MAVLink 1 HEARTBEAT of 106 payload bytes spanning the next frames, and its CRC matched by
    chance (1 in 65 536), so the frames inside it were lost. A HEARTBEAT's payload is 9 bytes:
    the decoder now rejects a frame longer than its message (stream.payload_fits)."""
    junk = [b"", b"", b"\xfej", b"\x96\xcb=\xeb", b"", b"\x94\xd2\xeeK\x86\x96", b"\xb6\xbaz"] + [b""] * 19
    frames = [FRAMES[0]] * 18
    parts = []
    for k, f in enumerate(frames):
        parts += [junk[k], f]
    parts.append(junk[-1])
    data = b"".join(parts) + b"".join(FRAMES[:8])
    got, _ = feed_all([data])
    assert got == frames + FRAMES[:8]
    # the fake frame and the six frames it covered, as one datagram: Codec (the UDP path) holds
    # frames to their size too
    datagram = b"".join(parts[4:16])
    assert decoded(Codec(0, 0).decode(datagram)) == [FRAMES[0]] * 6


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    picks=st.lists(st.integers(0, len(FRAMES) - 1), min_size=1, max_size=25),
    junk=st.lists(st.binary(max_size=24), min_size=26, max_size=26),
    cuts=st.lists(st.integers(0, 10_000), max_size=30),
)
def test_random_frames_junk_and_splits(picks, junk, cuts):
    frames = [FRAMES[i] for i in picks]
    parts = []
    for k, f in enumerate(frames):
        parts += [junk[k], f]
    parts.append(junk[-1])
    tail = FRAMES[:8]  # covers any length a junk header announces
    data = b"".join(parts) + b"".join(tail)
    cut = sorted({c % (len(data) + 1) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *cut], [*cut, len(data)])]
    got, d = feed_all(chunks)
    assert got == frames + tail
    assert d.pending_bytes <= MAX_FRAME_BYTES
