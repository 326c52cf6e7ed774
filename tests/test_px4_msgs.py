"""The generated PX4 message types (hexlink/service/px4/msgs.py) against PX4's .msg files.

The layouts are checked against an independent reading of the .msg files (a regex here, not the
generator's parser), on the class definitions and on the bytes cyclonedds puts on the wire (decoded
here with ``struct`` by XCDR1's alignment rules). The committed file must be what the generator
makes now (drift test).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import re
import struct
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from hexlink.service.px4 import gen_msgs

ROOT = Path(__file__).resolve().parents[1]
#: PX4's sources beside the SITL binary CI points at (bin/px4 → its folder), else ../shared/px4
PX4 = (
    Path(os.environ["HEXLINK_PX4_SITL"]).resolve().parents[1]
    if os.environ.get("HEXLINK_PX4_SITL")
    else ROOT.parent / "shared" / "px4"
)
MSG_DIR = PX4 / "msg"
TOPICS_YAML = PX4 / "dds_topics.yaml"
COMMITTED = ROOT / "hexlink" / "service" / "px4" / "msgs.py"

HAVE_PX4_MSGS = MSG_DIR.is_dir() and TOPICS_YAML.is_file()
needs_px4 = pytest.mark.skipif(not HAVE_PX4_MSGS, reason=f"PX4 message definitions not found at {MSG_DIR}")
HAVE_CYCLONEDDS = importlib.util.find_spec("cyclonedds") is not None
needs_dds = pytest.mark.skipif(not HAVE_CYCLONEDDS, reason="cyclonedds not importable (optional extra hexlink[px4])")

WANTED = (
    "VehicleOdometry",
    "VehicleStatus",
    "OffboardControlMode",
    "ActuatorMotors",
    "VehicleCommand",
    "VehicleCommandAck",
    "VehicleThrustSetpoint",
    "VehicleAttitudeSetpoint",
)

# -- an independent reading of a .msg file ----------------------------------------------------
LINE = re.compile(
    r"^\s*(?P<type>[A-Za-z][\w/]*)(?:\[(?P<n>\d+)\])?\s+(?P<name>\w+)\s*(?:=\s*(?P<value>[^#]*?))?\s*(?:#.*)?$"
)
#: uORB primitive → (struct code, size, XCDR1 alignment)
PRIM = {
    "bool": ("?", 1), "char": ("c", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
    "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}  # fmt: skip


def msg_path(name: str) -> Path:
    for p in (MSG_DIR / "versioned" / f"{name}.msg", MSG_DIR / f"{name}.msg"):
        if p.is_file():
            return p
    raise AssertionError(f"{name}.msg not in {MSG_DIR}")


def read_msg(name: str):
    """(fields [(type, name, n or None)], constants {name: value text}) by regex."""
    fields, consts = [], {}
    for raw in msg_path(name).read_text().splitlines():
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        m = LINE.match(raw)
        assert m, f"{name}.msg: the test's regex cannot read {raw!r}"
        if m["value"] is not None:
            consts[m["name"]] = m["value"].strip()
        else:
            fields.append((m["type"].split("/")[-1], m["name"], int(m["n"]) if m["n"] else None))
    return fields, consts


def closure(names) -> set[str]:
    out, todo = set(), list(names)
    while todo:
        n = todo.pop()
        if n in out:
            continue
        out.add(n)
        todo.extend(t for t, _, _ in read_msg(n)[0] if t not in PRIM)
    return out


# -- the generator's own pieces -------------------------------------------------------------------
def test_parse_msg_reads_types_arrays_constants_comments_and_topics():
    text = (
        "# A test message\n#\n# second line\n\nuint32 MESSAGE_VERSION = 3\n"
        "uint64 timestamp # [us] time\nfloat32[4] q  # quaternion\nint8 K_NEG = -2 # neg = yes\n"
        "bool B_T = true\nfloat32 F = 1.5\nNested inner\nNested[2] pair\n# TOPICS a_topic b_topic\n"
    )
    spec = gen_msgs.parse_msg(text, "T", "T.msg")
    assert [(f.type, f.name, f.array_len) for f in spec.fields] == [
        ("uint64", "timestamp", None),
        ("float32", "q", 4),
        ("Nested", "inner", None),
        ("Nested", "pair", 2),
    ], spec.fields
    assert {c.name: c.value for c in spec.constants} == {"MESSAGE_VERSION": 3, "K_NEG": -2, "B_T": True, "F": 1.5}
    assert spec.fields[1].comment == "quaternion" and spec.constants[1].comment == "neg = yes", (
        "comments kept, '=' in a comment is not a value"
    )
    assert spec.doc == ("A test message", "", "second line"), spec.doc
    assert spec.orb_topics == ("a_topic", "b_topic") and spec.message_version == 3 and spec.nested == ("Nested",)


@pytest.mark.parametrize(
    "line, problem",
    [
        ("float32[] x", "array length"),
        ("string s", "strings"),
        ("uint8 X = 300", "does not fit"),
        ("uint8 x y", "TYPE NAME"),
        ("float32[3] C = 1", "primitive scalar"),
        ("lowercase_type x", "unknown type"),
    ],
)
def test_parse_msg_rejects_what_uorb_cannot_carry(line, problem):
    with pytest.raises(gen_msgs.MsgParseError) as ei:
        gen_msgs.parse_msg(f"uint64 timestamp\n{line}\n", "Bad", "Bad.msg")
    assert problem in str(ei.value) and "Bad.msg:2:" in str(ei.value), str(ei.value)


def test_wire_topic_names():
    assert gen_msgs.wire_topic("/fmu/out/vehicle_status", 2) == "rt/fmu/out/vehicle_status_v2"
    assert gen_msgs.wire_topic("/fmu/in/actuator_motors", 0) == "rt/fmu/in/actuator_motors"


@needs_px4
def test_topics_reader_agrees_with_pyyaml():
    yaml = pytest.importorskip("yaml")
    doc = yaml.safe_load(TOPICS_YAML.read_text())
    expect = [
        (
            section,
            e["topic"],
            e["type"].removeprefix("px4_msgs::msg::"),
            float(e["rate_limit"]) if "rate_limit" in e else None,
        )
        for section, entries in doc.items()
        for e in entries or []
    ]
    got = [(e.direction, e.topic, e.type, e.rate_limit_hz) for e in gen_msgs.parse_dds_topics(TOPICS_YAML.read_text())]
    assert got == expect


# -- the committed output -------------------------------------------------------------------------
@needs_px4
def test_committed_file_is_what_the_generator_makes():
    now = gen_msgs.generate(MSG_DIR, TOPICS_YAML)
    assert COMMITTED.read_text() == now, (
        "hexlink/service/px4/msgs.py differs from the generator's output; regenerate with "
        "python -m hexlink.service.px4.gen_msgs --msg-dir /work/shared/px4/msg --topics "
        "/work/shared/px4/dds_topics.yaml --out hexlink/service/px4/msgs.py"
    )
    head = COMMITTED.read_text().splitlines()[:6]
    assert any("GENERATED" in ln and "do not edit" in ln for ln in head), f"header must say generated: {head}"


@needs_px4
def test_cli_writes_the_same_file(tmp_path):
    out = tmp_path / "msgs.py"
    r = subprocess.run(
        [sys.executable, "-m", "hexlink.service.px4.gen_msgs",
         "--msg-dir", str(MSG_DIR), "--topics", str(TOPICS_YAML), "--out", str(out)],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert out.read_text() == COMMITTED.read_text()
    bad = subprocess.run(
        [sys.executable, "-m", "hexlink.service.px4.gen_msgs",
         "--msg-dir", str(tmp_path), "--topics", str(TOPICS_YAML)],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "not found" in bad.stderr and bad.stderr.count("\n") == 1, bad.stderr


@pytest.fixture(scope="module")
def msgs():
    if not HAVE_CYCLONEDDS:
        pytest.skip("cyclonedds not importable (optional extra hexlink[px4])")
    from hexlink.service.px4 import msgs as m

    return m


@needs_px4
@needs_dds
def test_generated_classes_match_the_msg_files(msgs):
    from cyclonedds.idl import types as t

    names = closure(WANTED)
    assert names <= set(msgs.__all__), f"missing classes: {names - set(msgs.__all__)}"
    for name in sorted(names):
        cls = getattr(msgs, name)
        fields, consts = read_msg(name)
        got = [f.name for f in dataclasses.fields(cls)]
        assert got == [n for _, n, _ in fields], f"{name}: field names/order {got}"
        hints = typing.get_type_hints(cls, include_extras=True)
        for ftype, fname, n in fields:
            base = (bool if ftype == "bool" else getattr(t, ftype)) if ftype in PRIM else getattr(msgs, ftype)
            want = t.array[base, n] if n is not None else base
            assert hints[fname] == want, f"{name}.{fname}: {hints[fname]} != {want}"
        for cname, text in consts.items():
            assert hasattr(cls, cname), f"{name}.{cname} missing"
            v = getattr(cls, cname)
            want = (
                {"true": True, "false": False}.get(text.lower())
                if text.lower() in ("true", "false")
                else (float(text) if "." in text else int(text, 0))
            )
            assert v == want and type(v) is type(want), f"{name}.{cname} = {v!r}, .msg says {text}"
        assert cls.__idl_typename__ == f"px4_msgs::msg::dds_::{name}_", cls.__idl_typename__


def _fill(msgs, name: str, counter: list[int]):
    """An instance with a distinct value in every field, and the same values flattened."""
    cls = getattr(msgs, name)
    kwargs, flat = {}, []
    for ftype, fname, n in read_msg(name)[0]:
        vals = []
        for _ in range(n or 1):
            counter[0] += 1
            k = counter[0]
            if ftype not in PRIM:
                inst, sub = _fill(msgs, ftype, counter)
                vals.append(inst)
                flat.extend(sub)
                continue
            if ftype == "bool":
                v = bool(k % 2)
            elif ftype == "char":
                v = chr(65 + k % 26)
            elif ftype.startswith("float"):
                v = k + 0.5
            else:
                bits = int(ftype.lstrip("uint") or 8)
                v = (k * 37) % (2 ** (bits - 1)) * (-1 if ftype.startswith("int") and k % 3 == 0 else 1)
            vals.append(v)
            flat.append((ftype, v))
        kwargs[fname] = vals if n is not None else vals[0]
    return cls(**kwargs), flat


@needs_px4
@needs_dds
@pytest.mark.parametrize("name", WANTED)
def test_wire_bytes_follow_the_msg_layout(msgs, name):
    inst, flat = _fill(msgs, name, [0])
    data = inst.serialize()
    assert data[:2] == b"\x00\x01", f"encapsulation {data[:4].hex()}: expected CDR little-endian (XCDR1)"
    body, off = data[4:], 0
    for ftype, want in flat:
        code, size = PRIM[ftype]
        off = (off + size - 1) // size * size  # XCDR1: align to the primitive's size
        (got,) = struct.unpack_from("<" + code, body, off)
        if ftype == "char":
            got = got.decode()
        if ftype == "float32":
            want = struct.unpack("<f", struct.pack("<f", want))[0]
        assert got == want, f"{name}: {ftype} at offset {off} is {got!r}, expected {want!r}"
        off += size
    assert len(body) - off < 8, f"{name}: {len(body) - off} bytes left after the last field"
    assert type(inst).deserialize(data) == inst, f"{name}: round trip changed the value"


@needs_px4
@needs_dds
def test_actuator_motors_round_trip_with_nan(msgs):
    ctl = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] + [math.nan] * 6
    m = msgs.ActuatorMotors(timestamp=123456789, timestamp_sample=123456000, reversible_flags=0, control=ctl)
    back = msgs.ActuatorMotors.deserialize(m.serialize())
    assert back.timestamp == 123456789 and back.timestamp_sample == 123456000
    assert back.control[:6] == pytest.approx(ctl[:6], abs=1e-7), back.control
    assert all(math.isnan(c) for c in back.control[6:]), f"NaN must survive CDR: {back.control}"
    assert len(back.control) == msgs.ActuatorMotors.NUM_CONTROLS == 12


@needs_px4
@needs_dds
def test_topic_table(msgs):
    yaml = pytest.importorskip("yaml")

    doc = yaml.safe_load(TOPICS_YAML.read_text())
    entries = [(e["topic"], e["type"].split("::")[-1], e.get("rate_limit")) for es in doc.values() for e in es or []]
    expect = {}
    for topic, typ, rate in entries:
        if typ not in closure(WANTED):
            continue
        ver = int(read_msg(typ)[1].get("MESSAGE_VERSION", "0"))
        expect[topic] = (
            "rt" + topic + (f"_v{ver}" if ver else ""),
            getattr(msgs, typ),
            None if rate is None else float(rate),
        )
    assert msgs.TOPICS == expect
    # the ones hexlink uses, spelled out
    assert msgs.TOPICS["/fmu/out/vehicle_status"][0] == "rt/fmu/out/vehicle_status_v2"
    assert msgs.TOPICS["/fmu/out/vehicle_odometry"] == ("rt/fmu/out/vehicle_odometry", msgs.VehicleOdometry, 100.0)
    assert msgs.TOPICS["/fmu/in/actuator_motors"][:2] == ("rt/fmu/in/actuator_motors", msgs.ActuatorMotors)
    assert msgs.TOPICS["/fmu/out/vehicle_command_ack"][0] == "rt/fmu/out/vehicle_command_ack_v1"


def test_nested_types_generate_and_round_trip(tmp_path):
    """A nested message (and an array of them) is emitted before its user and serialises inline."""
    if not HAVE_CYCLONEDDS:
        pytest.skip("cyclonedds not importable (optional extra hexlink[px4])")
    d = tmp_path / "msg"
    (d / "versioned").mkdir(parents=True)
    (d / "Inner.msg").write_text("uint64 timestamp\nuint8 K = 7\nfloat32[2] xy # m\nbool ok\n")
    (d / "versioned" / "Outer.msg").write_text(
        "uint32 MESSAGE_VERSION = 1\nuint64 timestamp\nInner one\nInner[2] two\nint16 tail\n"
    )
    y = tmp_path / "t.yaml"
    y.write_text(
        "publications:\n  - topic: /fmu/out/outer\n    type: px4_msgs::msg::Outer\n"
        "    rate_limit: 10.\nsubscriptions:\n"
    )
    text = gen_msgs.generate(d, y, ("Outer",))
    assert text.index("class Inner(") < text.index("class Outer("), "nested type first"
    path = tmp_path / "gen_nested.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("gen_nested", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    o = mod.Outer(timestamp=5, one=mod.Inner(timestamp=1, xy=[1.5, 2.5], ok=True), tail=-3)
    assert o.two[1] == mod.Inner() and mod.Inner.K == 7
    data = o.serialize()
    assert mod.Outer.deserialize(data) == o
    # Outer: u64 @0 | Inner(u64 @8, f32 f32 @16, bool @24) | 2×Inner (@32, @56; bool @72) | i16 @74
    assert len(data) - 4 == 76, len(data)
    assert struct.unpack_from("<Qff?", data, 4 + 8) == (1, 1.5, 2.5, True)
    assert struct.unpack_from("<h", data, 4 + 74) == (-3,)
    assert mod.TOPICS == {"/fmu/out/outer": ("rt/fmu/out/outer_v1", mod.Outer, 10.0)}


def test_px4_package_import_does_not_import_cyclonedds():
    r = subprocess.run(
        [sys.executable, "-c", ("import sys, hexlink.service.px4, hexlink.service.px4.gen_msgs; "
                                "assert 'cyclonedds' not in sys.modules, 'cyclonedds imported'")],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
