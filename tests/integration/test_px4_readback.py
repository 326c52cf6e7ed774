"""PX4's parameters read back before flying (hexlink/tools/px4_readback.py; issue 20 §3).

A stand-in for PX4's parameter service answers PARAM_REQUEST_READ over loopback UDP the way PX4
does: PARAM_VALUE from system 1 component 1, integers copied byte-wise into the float field.
It can hold a different value, not know a name, or ignore the first request of each name.
Checked: the decoding against hand-packed bytes; a PX4 holding the export passes; any difference
or missing name is named, with both values; lost requests are sent again; `hexlink px4-check`
exits 0 / 1; `hexlink run` with ``[px4] param_check_url`` refuses to start (exit 2, no READY)
and says which parameter differs.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from hexlink.config import config_from_dict, load_config
from hexlink.link.codec import Codec
from hexlink.tools import px4_readback as rb
from hexlink.tools.px4_params import Param, export_params

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "patent-hex.toml"
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9


class FakePx4Params:
    """PX4's parameter service on 127.0.0.1:<port> (a thread; use as a context manager)."""

    def __init__(self, values: dict[str, float | int], *, drop_first: bool = False, system: int = 1):
        self.values = dict(values)
        self.drop_first = drop_first
        self.codec = Codec(system, 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.requests: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2)
        self.sock.close()

    def _run(self):
        mav = self.codec.mav
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.codec.decode(data):
                if m.get_type() != "PARAM_REQUEST_READ" or m.target_system != self.codec.system_id:
                    continue
                name = m.param_id.rstrip("\x00")
                self.requests[name] = self.requests.get(name, 0) + 1
                if name not in self.values or (self.drop_first and self.requests[name] == 1):
                    continue  # PX4 sends nothing for a name it does not have
                v = self.values[name]
                if isinstance(v, int):  # PX4: the int32's bytes in the float field
                    value, kind = struct.unpack("<f", struct.pack("<i", v))[0], MAV_PARAM_TYPE_INT32
                else:
                    value, kind = v, MAV_PARAM_TYPE_REAL32
                reply = mav.param_value_encode(name.encode(), value, kind, len(self.values), 0)
                self.sock.sendto(reply.pack(mav), addr)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _wire(codec: Codec, msg):
    """``msg`` as it arrives: packed by ``codec`` and parsed back (header, source ids)."""
    (out,) = Codec(0, 0).decode(msg.pack(codec.mav))
    return out


def _holding(cfg, **changes) -> dict[str, float | int]:
    """What a PX4 that took the export holds (floats through float32), with ``changes``."""
    held = {
        p.name: p.value if p.is_int else struct.unpack("<f", struct.pack("<f", p.value))[0] for p in export_params(cfg)
    }
    held.update(changes)
    return held


# ---------------------------------------------------------------- the protocol without I/O
def test_integers_are_read_bytewise_and_reals_as_floats():
    six = struct.unpack("<f", struct.pack("<i", 6))[0]  # a denormal: 8.4e-45
    assert rb.decode_value(six, MAV_PARAM_TYPE_INT32) == 6
    minus = struct.unpack("<f", struct.pack("<i", -1))[0]  # all bits set: a NaN pattern
    assert rb.decode_value(minus, MAV_PARAM_TYPE_INT32) == -1
    assert rb.decode_value(101.0, MAV_PARAM_TYPE_INT32, "cast") == 101  # ArduPilot's encoding
    assert rb.decode_value(0.3125, MAV_PARAM_TYPE_REAL32) == 0.3125


def test_equal_is_exact_for_ints_and_float32_for_reals():
    assert rb.equal(Param("CA_ROTOR_COUNT", 6), 6) and not rb.equal(Param("CA_ROTOR_COUNT", 6), 4)
    x = 0.1234567891  # not representable in float32
    x32 = struct.unpack("<f", struct.pack("<f", x))[0]
    assert rb.equal(Param("CA_ROTOR0_PX", x), x32)
    assert not rb.equal(Param("CA_ROTOR0_PX", x), x32 * (1 + 1e-4))
    assert not rb.equal(Param("CA_ROTOR0_PX", x), float("nan"))
    assert not rb.equal(Param("COM_OF_LOSS_T", 1.0), 5.0)


def test_requests_are_repeated_only_for_unanswered_names():
    codec = Codec(255, 191)
    r = rb.Readback([Param("A", 1), Param("B", 2.0)], target_system=1, retry_s=0.5)
    assert [m.param_id for m in r.requests(0.0, codec.mav)] == ["A", "B"]
    assert r.requests(0.2, codec.mav) == [], "not again before retry_s"
    px4 = Codec(1, 1)
    r.feed(_wire(px4, px4.mav.param_value_encode(b"A", struct.unpack("<f", struct.pack("<i", 1))[0], 6, 2, 0)))
    assert [m.param_id for m in r.requests(0.6, codec.mav)] == ["B"]
    assert [m.text() for m in r.mismatches()] == [
        "B: no answer from PX4 (not a parameter of this PX4, or the link is down)"
    ]


def test_answers_from_another_system_do_not_count():
    r = rb.Readback([Param("A", 1)], target_system=1)
    other = Codec(2, 1)
    r.feed(_wire(other, other.mav.param_value_encode(b"A", struct.unpack("<f", struct.pack("<i", 1))[0], 6, 1, 0)))
    assert not r.done
    r.feed(_wire(Codec(1, 1), Codec(1, 1).mav.param_value_encode(b"A", _f32(1.0), 9, 1, 0)))
    assert r.done and r.mismatches()[0].text() == "A is 1 on PX4, exported 1", "a REAL32 1.0 is not the INT32 1"


# ---------------------------------------------------------------- over loopback UDP
@pytest.mark.parametrize("airframe", ["patent-hex", "tilted-hex"])
def test_a_px4_holding_the_export_passes(airframe):
    cfg = load_config(ROOT / "config" / f"{airframe}.toml")
    with FakePx4Params(_holding(cfg)) as px4:
        bad = rb.read_back(f"udpout:127.0.0.1:{px4.port}", export_params(cfg), target_system=1, timeout_s=10.0)
    assert bad == []
    assert set(px4.requests) == {p.name for p in export_params(cfg)}


def test_a_replaced_value_and_a_missing_name_are_named():
    cfg = load_config(CONFIG)
    held = _holding(cfg, COM_OF_LOSS_T=5.0, CA_ROTOR_COUNT=4)  # PX4's start-up defaults won
    del held["MPC_THR_HOVER"]
    with FakePx4Params(held) as px4:
        bad = rb.read_back(f"udpout:127.0.0.1:{px4.port}", export_params(cfg), target_system=1, timeout_s=1.5)
    texts = sorted(m.text() for m in bad)
    assert texts == sorted(
        [
            "CA_ROTOR_COUNT is 4 on PX4, exported 6",
            "COM_OF_LOSS_T is 5 on PX4, exported 1",
            "MPC_THR_HOVER: no answer from PX4 (not a parameter of this PX4, or the link is down)",
        ]
    ), texts


def test_lost_requests_are_sent_again():
    cfg = load_config(CONFIG)
    with FakePx4Params(_holding(cfg), drop_first=True) as px4:
        bad = rb.read_back(f"udpout:127.0.0.1:{px4.port}", export_params(cfg), target_system=1, timeout_s=10.0)
    assert bad == []
    assert min(px4.requests.values()) >= 2, "every name was asked again after its first request was lost"


def _cli(*argv, env=None, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "hexlink.cli", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, **(env or {})),
    )


def test_px4_check_command_exits_0_when_equal_and_1_naming_the_difference():
    cfg = load_config(CONFIG)
    with FakePx4Params(_holding(cfg)) as px4:
        ok = _cli("px4-check", "--config", str(CONFIG), "--url", f"udpout:127.0.0.1:{px4.port}")
    assert ok.returncode == 0, ok.stderr
    assert f"all {len(export_params(cfg))} exported parameters read back equal" in ok.stdout
    with FakePx4Params(_holding(cfg, COM_OBL_RC_ACT=0)) as px4:
        bad = _cli("px4-check", "--config", str(CONFIG), "--url", f"udpout:127.0.0.1:{px4.port}", "--timeout", "3")
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "COM_OBL_RC_ACT is 0 on PX4, exported 4" in bad.stderr
    assert "do not fly" in bad.stderr


def test_run_refuses_to_start_when_px4_differs(tmp_path):
    import tomllib

    import tomli_w

    raw = tomllib.loads(CONFIG.read_text())
    cfg = config_from_dict(raw)
    with FakePx4Params(_holding(cfg, COM_OF_LOSS_T=5.0)) as px4:
        raw["link"] = dict(raw.get("link", {}), vehicle="px4-dds")
        raw["px4"] = dict(raw.get("px4", {}), param_check_url=f"udpout:127.0.0.1:{px4.port}", param_check_timeout_s=3.0)
        path = tmp_path / "px4.toml"
        path.write_text(tomli_w.dumps(raw))
        with tempfile.TemporaryDirectory(prefix="hexlink-notify-") as sockdir:  # sun_path <= 107 bytes
            sock_path = os.path.join(sockdir, "n.sock")
            notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            notify.bind(sock_path)
            notify.setblocking(False)
            try:
                r = _cli("run", "--config", str(path), "--gcs", "udpout:127.0.0.1:9", env={"NOTIFY_SOCKET": sock_path})
                msgs = []
                while True:
                    try:
                        msgs.append(notify.recv(4096).decode())
                    except BlockingIOError:
                        break
            finally:
                notify.close()
    out = r.stdout + r.stderr
    assert r.returncode == 2, out
    assert "COM_OF_LOSS_T is 5 on PX4, exported 1" in out and "refusing to fly" in out, out
    assert not any("READY=1" in m.splitlines() for m in msgs), msgs
    assert "Traceback" not in out, out


def test_config_rejects_a_check_url_that_is_not_udp():
    raw = {"link": {"vehicle": "px4-dds"}, "px4": {"param_check_url": "tcp:127.0.0.1:5760"}}
    from hexlink.errors import ConfigError

    base = __import__("tomllib").loads(CONFIG.read_text())
    base.update(raw)
    with pytest.raises(ConfigError, match="param_check_url"):
        config_from_dict(base)
