"""TlogWriter writes standard .tlog records that pymavlink's own file reader accepts."""

from __future__ import annotations

import struct
from datetime import datetime, timezone

import pytest

from hexlink.link.codec import Codec, dialect
from hexlink.service.tlog import TlogError, TlogStats, TlogWriter, expand_log_path, looks_like_tlog, read_tlog

T0_US = 1_700_000_000_000_000  # 2023-11-14, µs since the Unix epoch


def _frames() -> list[tuple[int, bytes, str]]:
    """(t_us, frame, type) for a mix of both links' messages, both directions, 4 ms apart."""
    fc = Codec(1, 1)
    dmn = Codec(1, 191)
    gcs = Codec(255, 190)
    msgs = [
        (fc, dialect.MAVLink_heartbeat_message(13, 0, 0, 0, 3, 3)),
        (fc, dialect.MAVLink_local_position_ned_message(4, 0.1, -0.2, -1.0, 0.0, 0.0, 0.0)),
        (fc, dialect.MAVLink_attitude_quaternion_message(4, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0, 0, 0, 0])),
        (dmn, dialect.MAVLink_set_actuator_control_target_message(4000, 0, 1, 1, [0.5] * 6 + [0, 0])),
        (dmn, dialect.MAVLink_actuator_output_status_message(4000, 0b111111, [550.0] * 6 + [0.0] * 26)),
        (
            gcs,
            dialect.MAVLink_set_position_target_local_ned_message(
                0, 1, 191, 1, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0.3, 0
            ),
        ),
        (gcs, dialect.MAVLink_command_long_message(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
        (dmn, dialect.MAVLink_statustext_message(6, b"armed", 0, 0)),
    ]
    out = []
    for k, (codec, m) in enumerate(msgs * 3):
        out.append((T0_US + 4000 * k, codec.encode(m), m.get_type()))
    return out


def test_records_are_timestamp_then_frame(tmp_path):
    path = tmp_path / "a.tlog"
    frame = Codec(1, 1).encode(dialect.MAVLink_heartbeat_message(13, 0, 0, 0, 3, 3))
    with TlogWriter(path, append=False) as w:
        w.write(frame, T0_US)
    data = path.read_bytes()
    assert data[:8] == struct.pack(">Q", T0_US), "8-byte big-endian µs timestamp first"
    assert data[8:] == frame, "then the raw frame bytes, unchanged"


def test_mavutil_reads_back_every_message_with_its_timestamp(tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "flight.tlog"
    frames = _frames()
    with TlogWriter(path, append=False) as w:
        for t_us, frame, _ in frames:
            w.write(frame, t_us)
    assert w.records == len(frames), "records counted"

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    got = []
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            got.append((round(m._timestamp * 1e6), m.get_type()))
    conn.close()
    want = [(t, typ) for t, _, typ in frames]
    assert got == want, (
        f"mavutil read back {len(got)} of {len(want)} records; "
        f"first differences: {[g for g in got if g not in want][:3]}"
    )


def test_read_tlog_roundtrip_and_decoded_fields(tmp_path):
    path = tmp_path / "flight.tlog"
    frames = _frames()
    with TlogWriter(path, append=False) as w:
        for t_us, frame, _ in frames:
            w.write(frame, t_us)
    stats = TlogStats()
    recs = read_tlog(path, stats)
    assert [(t, m.get_type()) for t, m in recs] == [(t, typ) for t, _, typ in frames], "every record, in order"
    assert stats.skipped_bytes == 0 and not stats.truncated_tail, f"clean file: {stats}"
    lp = next(m for _, m in recs if m.get_type() == "LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-1.0) and lp.get_srcComponent() == 1, "fields and ids survive"
    assert looks_like_tlog(path), "a written tlog is recognised"


def test_write_message_uses_the_raw_frame(tmp_path):
    codec = Codec(1, 191)
    frame = codec.encode(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
    msg = Codec(0, 0).decode(frame)[0]
    path = tmp_path / "m.tlog"
    with TlogWriter(path, append=False) as w:
        w.write_message(msg, T0_US)
    assert path.read_bytes()[8:] == frame, "write_message records the received frame bytes"


def test_truncated_tail_and_junk_are_tolerated(tmp_path):
    frames = _frames()
    path = tmp_path / "crash.tlog"
    with TlogWriter(path, append=False) as w:
        for t_us, frame, _ in frames[:4]:
            w.write(frame, t_us)
    with open(path, "ab") as f:
        f.write(b"\x00junk\xfd\x01")  # garbage between records
    with TlogWriter(path) as w:  # append: a restarted daemon adds to the same log
        for t_us, frame, _ in frames[4:8]:
            w.write(frame, t_us)
    with open(path, "ab") as f:
        f.write(struct.pack(">Q", T0_US) + frames[0][1][:5])  # crash mid-record
    stats = TlogStats()
    recs = read_tlog(path, stats)
    assert [m.get_type() for _, m in recs] == [typ for _, _, typ in frames[:8]], "all 8 good records survive"
    assert stats.truncated_tail and stats.skipped_bytes > 0, f"junk and a truncated tail are counted: {stats}"


def test_not_a_tlog(tmp_path):
    p = tmp_path / "x.tlog"
    p.write_text("time,x,y\n0,1,2\n")
    assert not looks_like_tlog(p), "a CSV is not a tlog"
    with pytest.raises(TlogError, match="not a .tlog"):
        read_tlog(p)
    with pytest.raises(TlogError, match="cannot read"):
        read_tlog(tmp_path / "missing.tlog")


def test_write_outside_context_raises_and_path_template(tmp_path):
    w = TlogWriter(tmp_path / "never.tlog")
    assert not (tmp_path / "never.tlog").exists(), "nothing is opened in __init__"
    with pytest.raises(ValueError, match="not open"):
        w.write(b"\xfd", T0_US)
    p = expand_log_path("/var/log/hexlink/flight-{utc}.tlog", datetime(2025, 1, 31, 12, 0, 0, tzinfo=timezone.utc))
    assert str(p) == "/var/log/hexlink/flight-20250131T120000Z.tlog", f"{{utc}} expands: {p}"
