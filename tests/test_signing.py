"""MAVLink 2 signing (issue 6): the key file, the verify-first check, and a signed flight."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hexlink import cli
from hexlink.errors import ConfigError
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.signing import (
    NEW_STREAM_MAX_AGE,
    SigningCodec,
    Verdict,
    Verifier,
    frame_signature,
    is_signed,
    load_key,
    parse_key,
    sign_frame,
    signature_fields,
    timestamp_now,
)
from sitl.mission import Mission

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench" / "robustness"))
import common  # noqa: E402

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
NOW = 300_000_000_000  # a fixed signing clock (10 µs units since 2015)


def _sender(key: bytes = KEY, timestamp: int = NOW, link_id: int = 0, sysid: int = 255, compid: int = 190):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.signing.secret_key, m.signing.link_id, m.signing.timestamp, m.signing.sign_outgoing = (
        key,
        link_id,
        timestamp,
        True,
    )
    return m


def _cmd(command: int = 400):
    return mav.MAVLink_command_long_message(1, 191, command, 0, 1, 0, 0, 0, 0, 0, 0)


# ------------------------------------------------------------------------------- the algorithm


def test_signature_matches_pymavlink():
    frame = _cmd().pack(_sender())
    assert is_signed(frame), "pymavlink set the signed flag"
    assert frame_signature(KEY, frame) == frame[-6:], "first 6 bytes of SHA-256(key + frame[:-6])"
    link_id, ts, sysid, compid = signature_fields(frame)
    assert (link_id, ts, sysid, compid) == (0, NOW, 255, 190), "signature block fields"
    # our signer reproduces pymavlink's bytes exactly
    assert sign_frame(KEY, frame[:-13], 0, NOW) == frame, "sign_frame = pymavlink sign_packet"
    # and pymavlink's receiver accepts what we sign
    rx = mav.MAVLink(None)
    rx.signing.secret_key = KEY
    msg = rx.decode(bytearray(sign_frame(KEY, frame[:-13], 0, NOW + 5)))
    assert msg._signed, "pymavlink verifies a frame signed by hexlink.link.signing"


def test_good_frame_then_replay_is_dropped():
    v = Verifier(KEY, clock=lambda: NOW)
    tx = _sender()
    f1, f2 = _cmd().pack(tx), _cmd().pack(tx)
    assert v.check(f1) is Verdict.OK, "a good frame is accepted"
    assert v.check(f1) is Verdict.REPLAY, "the same frame again is a replay"
    assert v.check(f2) is Verdict.OK, "the next frame (timestamp + 1) is accepted"
    assert v.check(f1) is Verdict.REPLAY, "an older frame is a replay"
    assert v.stats.ok == 2 and v.stats.replay == 2, f"counted: {v.stats}"


def test_unsigned_bad_and_wrong_key_are_dropped():
    v = Verifier(KEY, clock=lambda: NOW)
    unsigned = _cmd().pack(mav.MAVLink(None, srcSystem=255, srcComponent=190))
    assert v.check(unsigned) is Verdict.UNSIGNED, "unsigned frame"
    good = bytearray(_cmd().pack(_sender()))
    good[-1] ^= 0x40
    assert v.check(bytes(good)) is Verdict.BAD_SIGNATURE, "a flipped signature bit"
    assert v.check(_cmd().pack(_sender(OTHER_KEY))) is Verdict.BAD_SIGNATURE, "signed with another key"
    assert not v.streams, "no failed frame may create or move a stream"


def test_forged_future_timestamp_does_not_lock_out_the_real_gcs():
    forged = _cmd().pack(_sender(OTHER_KEY, timestamp=NOW + 10**12))  # wrong key, far future
    genuine_tx = _sender()
    first, later = _cmd().pack(genuine_tx), _cmd().pack(genuine_tx)

    ours = Verifier(KEY, clock=lambda: NOW)
    assert ours.check(first) is Verdict.OK, "genuine frame accepted"
    assert ours.check(forged) is Verdict.BAD_SIGNATURE, "forgery rejected"
    assert ours.check(later) is Verdict.OK, "the genuine GCS still gets through after the forgery"
    assert ours.streams[(0, 255, 190)] == NOW + 1, "the stream timestamp is the genuine one"

    # pymavlink's own check (the flaw the issue names): the forgery moves the stream first
    theirs = mav.MAVLink(None)
    theirs.robust_parsing = True
    theirs.signing.secret_key = KEY
    assert theirs.parse_buffer(first)[0].get_type() == "COMMAND_LONG"
    theirs.parse_buffer(forged)
    after = theirs.parse_buffer(later) or []
    assert all(m.get_type() == "BAD_DATA" for m in after), "pymavlink locks the genuine GCS out (documented flaw)"


def test_new_stream_far_in_the_past_is_stale_and_streams_are_separate():
    v = Verifier(KEY, clock=lambda: NOW)
    old = _cmd().pack(_sender(timestamp=NOW - NEW_STREAM_MAX_AGE - 1))
    assert v.check(old) is Verdict.STALE, "a new stream more than 60 s behind our clock"
    recent = _cmd().pack(_sender(timestamp=NOW - NEW_STREAM_MAX_AGE + 10))
    assert v.check(recent) is Verdict.OK, "within 60 s: accepted"
    other_link = _cmd().pack(_sender(timestamp=NOW - 100, link_id=3))
    assert v.check(other_link) is Verdict.OK, "another link id is another stream"
    other_comp = _cmd().pack(_sender(timestamp=NOW - 100, compid=191))
    assert v.check(other_comp) is Verdict.OK, "another component is another stream"
    assert len(v.streams) == 3, f"three streams: {v.streams}"


def test_signing_codec_signs_with_wall_clock_timestamps():
    clock = iter([NOW, NOW, NOW, NOW + 1000]).__next__  # init, then one per frame
    c = SigningCodec(1, 191, KEY, 7, clock=clock)
    f1 = c.encode(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
    f2 = c.encode(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
    f3 = c.encode(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
    ts = [signature_fields(f)[1] for f in (f1, f2, f3)]
    assert ts == [NOW, NOW + 1, NOW + 1000], f"timestamps follow the clock and never repeat: {ts}"
    assert all(signature_fields(f)[0] == 7 for f in (f1, f2, f3)), "configured link id"
    v = Verifier(KEY, clock=lambda: NOW)
    assert [v.check(f) for f in (f1, f2, f3)] == [Verdict.OK] * 3, "verifiable with the key"


# ------------------------------------------------------------------------------- the key file


def _key_file(tmp_path: Path, content: bytes, mode: int = 0o600, name: str = "key") -> Path:
    p = tmp_path / name
    p.write_bytes(content)
    os.chmod(p, mode)
    return p


def test_key_file_raw_and_hex(tmp_path):
    assert load_key(str(_key_file(tmp_path, KEY, name="raw"))) == KEY, "32 raw bytes"
    assert load_key(str(_key_file(tmp_path, KEY.hex().encode() + b"\n", name="hex"))) == KEY, "64 hex + newline"
    assert parse_key(KEY.hex().upper().encode()) == KEY, "upper-case hex"


@pytest.mark.parametrize(
    "content, mode, word",
    [
        (None, 0o600, "cannot read"),
        ("dir", 0o700, "not a regular file"),
        (KEY, 0o640, "group or others"),
        (KEY, 0o604, "group or others"),
        (KEY, 0o620, "group or others"),
        (KEY[:31], 0o600, "32 raw bytes"),
        (b"zz" * 32, 0o600, "not hexadecimal"),
        (bytes(32), 0o600, "all zero"),
        (b"", 0o600, "32 raw bytes"),
    ],
    ids=["missing", "directory", "group-read", "other-read", "group-write", "short", "not-hex", "zero", "empty"],
)
def test_bad_key_file_is_refused_naming_the_field(tmp_path, content, mode, word):
    path = tmp_path / "key"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        _key_file(tmp_path, content, mode)
    with pytest.raises(ConfigError) as exc:
        load_key(str(path), "deploy.toml")
    assert exc.value.field == "signing.key_file", f"names the field: {exc.value}"
    assert word in str(exc.value), f"says what is wrong ({word!r}): {exc.value}"


def test_key_file_relative_to_the_config(tmp_path):
    _key_file(tmp_path, KEY)
    assert load_key("key", str(tmp_path / "deploy.toml")) == KEY, "relative key_file resolves next to the config"


def _config(tmp_path: Path, key_file: Path, vehicle_port: int, gcs_port: int) -> Path:
    text = (
        common.PATENT_HEX.read_text()
        + f'\n[link]\nvehicle_url = "udpout:127.0.0.1:{vehicle_port}"\ngcs_url = "udpout:127.0.0.1:{gcs_port}"\n'
        + f'\n[signing]\nrequired = true\nkey_file = "{key_file}"\n'
    )
    p = tmp_path / "signed.toml"
    p.write_text(text)
    return p


def test_check_and_run_refuse_an_open_key_file(tmp_path, capsys):
    key = _key_file(tmp_path, KEY, 0o644)
    listen = [common.foreign_socket(), common.foreign_socket()]
    ports = [s.getsockname()[1] for s in listen]
    cfg = _config(tmp_path, key, *ports)
    rc = cli.main(["check", str(cfg)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "signing.key_file" in err[0], f"check: exit 2, one line: {rc} {err}"
    p = subprocess.run(
        [sys.executable, "-m", "hexlink.cli", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=common.ROOT,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"run exits 2, got {p.returncode}: {p.stderr}"
    assert len(lines) == 1 and "signing.key_file" in lines[0] and "group or others" in lines[0], f"one line: {lines}"
    time.sleep(0.05)
    for s in listen:
        with pytest.raises(BlockingIOError):
            s.recvfrom(65535)  # the loop never started: not one datagram on either link
        s.close()
    os.chmod(key, 0o600)
    assert cli.main(["check", str(cfg)]) == 0, "owner-only key: check passes"


# ------------------------------------------------------------------------------- a signed flight


def test_signed_flight_drops_unsigned_forged_and_replayed(tmp_path):
    key = _key_file(tmp_path, KEY)
    over = {**common.OVERRIDES, "signing": {"required": True, "key_file": str(key)}}
    with Mission(common.PATENT_HEX, overrides=over, workdir=tmp_path / "m") as m:
        gcs_tx = m.codec.mav.signing  # the scripted ground station signs from here on
        gcs_tx.secret_key, gcs_tx.timestamp, gcs_tx.sign_outgoing = KEY, timestamp_now(), True
        forger = Codec(255, 190)
        fs = forger.mav.signing
        fs.secret_key, fs.timestamp, fs.sign_outgoing = OTHER_KEY, timestamp_now() + 10**12, True
        plain = Codec(255, 190)
        captured: list[bytes] = []

        def send_raw(data: bytes) -> None:
            m.gcs.send(data, m.daemon_address)

        def genuine(command: int) -> None:
            data = m.codec.encode(_cmd(command))
            captured.append(data)
            send_raw(data)

        m.at(0.10, lambda: send_raw(plain.encode(_cmd(41001))))  # unsigned
        m.at(0.12, lambda: send_raw(forger.encode(_cmd(41002))))  # forged, future timestamp
        m.at(0.14, lambda: genuine(41003))  # genuine
        m.at(0.16, lambda: send_raw(captured[0]))  # replay of it
        bad = lambda: bytearray(m.codec.encode(_cmd(41004)))
        m.at(0.18, lambda: send_raw(bytes(bad()[:-1]) + b"\x00"))  # bad signature byte
        m.at(
            0.20,
            lambda: send_raw(
                plain.encode(
                    mav.MAVLink_set_position_target_local_ned_message(
                        0, 1, 191, 1, 3576, 0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
                    )
                )
            ),
        )  # unsigned setpoint
        m.arm(0.30)  # genuine, signed
        m.at(
            0.40,
            lambda: send_raw(
                forger.encode(
                    mav.MAVLink_set_position_target_local_ned_message(
                        0, 1, 191, 1, 3576, 3.0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
                    )
                )
            ),
        )  # forged setpoint
        m.at(1.00, lambda: genuine(41005))  # still let in
        m.run_until(2.0)
        grounded = m.trace.pose[-1][2]
        m.goto(2.0, 0.0, 0.0, -1.0)  # genuine setpoint
        m.run_until(7.0)
    acked = sorted(a.command for a in common.answers(m, "COMMAND_ACK"))
    assert acked == [400, 41003, 41005], f"only genuine commands answered, each once: {acked}"
    assert abs(grounded) < 1e-6, f"unsigned and forged setpoints must not move the vehicle (z = {grounded})"
    err = common.hover_error_m(m, 6.0, 7.0)
    assert err < 0.02, f"the genuine setpoint is flown: hover error {100 * err:.2f} cm"
    c = common.daemon_counters(m)
    assert c.get("signing_unsigned", 0) == 2, f"two unsigned non-heartbeat messages dropped: {c}"
    assert c.get("signing_bad_signature", 0) == 3, f"two forgeries + one bad signature dropped: {c}"
    assert c.get("signing_replay", 0) == 1, f"one replay dropped: {c}"
    v = Verifier(KEY)
    from_daemon = [x for x in m.gcs_messages if x.get_srcComponent() == 191]
    assert from_daemon and all(v.check(x.get_msgbuf()) is Verdict.OK for x in from_daemon), (
        "every message the daemon sends the ground station is signed with the key, timestamps increasing"
    )
