"""Generate ``hexlink/service/px4/msgs.py`` from PX4's uORB ``.msg`` definitions and ``dds_topics.yaml``.

    python -m hexlink.service.px4.gen_msgs --msg-dir PX4-Autopilot/msg \\
        --topics PX4-Autopilot/src/modules/uxrce_dds_client/dds_topics.yaml --out hexlink/service/px4/msgs.py

Why a generator: cyclonedds' bundled ``idlc`` crashed on this machine (exit 139), and PX4 ships
``.msg`` files, not IDL. The output is plain Python: one cyclonedds ``IdlStruct`` dataclass per
message, fields in the ``.msg`` order (the order PX4's ucdr serialiser and ROS 2 ``px4_msgs``
both use on the wire, XCDR1), ROS-style type names (``px4_msgs::msg::dds_::ActuatorMotors_``),
the message's constants as plain class attributes, and a table of the DDS topics.

Topic names: PX4's uxrce_dds_client names a topic ``rt/`` + the yaml name without its leading
``/`` + ``_v<N>`` when the message's ``MESSAGE_VERSION`` constant N is not 0
(``/fmu/out/vehicle_status`` with VehicleStatus version 2 is ``rt/fmu/out/vehicle_status_v2``);
``dds_topics.yaml`` itself carries the unversioned names. The DDS type name has no version.

The parsing and rendering are pure functions (text in, text out); only :func:`main` reads and
writes files. The output is deterministic (no dates, no absolute paths), so a test can check
that the committed file is what the generator makes now.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

#: the messages hexlink uses; what they nest is added automatically
DEFAULT_MESSAGES: tuple[str, ...] = (
    "VehicleOdometry",
    "VehicleStatus",
    "OffboardControlMode",
    "ActuatorMotors",
    "VehicleCommand",
    "VehicleCommandAck",
    "VehicleThrustSetpoint",
    "VehicleAttitudeSetpoint",
)

#: uORB primitive type → (cyclonedds.idl.types name or Python type, default literal)
PRIMITIVES: dict[str, tuple[str, str]] = {
    "bool": ("bool", "False"),
    "char": ("_idl.char", "'\\x00'"),
    "int8": ("_idl.int8", "0"),
    "uint8": ("_idl.uint8", "0"),
    "int16": ("_idl.int16", "0"),
    "uint16": ("_idl.uint16", "0"),
    "int32": ("_idl.int32", "0"),
    "uint32": ("_idl.uint32", "0"),
    "int64": ("_idl.int64", "0"),
    "uint64": ("_idl.uint64", "0"),
    "float32": ("_idl.float32", "0.0"),
    "float64": ("_idl.float64", "0.0"),
}

_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_RE = re.compile(rf"^(?P<base>{_NAME}(?:/{_NAME})?)(?:\[(?P<len>[^\]]*)\])?$")
_TOPICS_RE = re.compile(r"^#\s*TOPICS\b(?P<names>.*)$")

TYPE_NAME_FORMAT = "px4_msgs::msg::dds_::{name}_"


class MsgParseError(ValueError):
    """A ``.msg`` (or topics yaml) line the generator cannot read: ``source:line: problem``."""

    def __init__(self, source: str, line_no: int, problem: str):
        super().__init__(f"{source}:{line_no}: {problem}")
        self.source = source
        self.line_no = line_no
        self.problem = problem


@dataclass(frozen=True)
class MsgField:
    """One field: uORB type (primitive or message name), name, fixed array length or None."""

    type: str
    name: str
    array_len: int | None
    comment: str = ""


@dataclass(frozen=True)
class MsgConstant:
    """One constant: uORB type, name, value (int, float or bool)."""

    type: str
    name: str
    value: int | float | bool
    comment: str = ""


@dataclass(frozen=True)
class MsgSpec:
    """A parsed ``.msg`` file."""

    name: str
    fields: tuple[MsgField, ...]
    constants: tuple[MsgConstant, ...]
    doc: tuple[str, ...] = ()  #: leading comment lines (before the first declaration)
    orb_topics: tuple[str, ...] = ()  #: ``# TOPICS`` names (uORB multi-topics), informational
    source: str = ""  #: where it was read from, relative to the msg dir

    @property
    def message_version(self) -> int:
        """``MESSAGE_VERSION`` (0 when the message has none)."""
        for c in self.constants:
            if c.name == "MESSAGE_VERSION":
                return int(c.value)
        return 0

    @property
    def nested(self) -> tuple[str, ...]:
        """Names of the message types this one's fields use, in field order, once each."""
        out: list[str] = []
        for f in self.fields:
            if f.type not in PRIMITIVES and f.type not in out:
                out.append(f.type)
        return tuple(out)


def _split_comment(line: str) -> tuple[str, str]:
    """(code, comment) of one line; the comment without its '#' and surrounding blanks."""
    i = line.find("#")
    if i < 0:
        return line.strip(), ""
    return line[:i].strip(), line[i + 1 :].strip()


def _parse_value(type_name: str, text: str, source: str, line_no: int) -> int | float | bool:
    text = text.strip()
    if type_name == "bool":
        low = text.lower()
        if low in ("true", "1"):
            return True
        if low in ("false", "0"):
            return False
        raise MsgParseError(source, line_no, f"bool constant value {text!r} is not true/false")
    if type_name in ("float32", "float64"):
        try:
            v = float(text)
        except ValueError:
            raise MsgParseError(source, line_no, f"float constant value {text!r} is not a number") from None
        if not math.isfinite(v):
            raise MsgParseError(source, line_no, f"float constant value {text!r} is not finite")
        return v
    if type_name == "char":
        raise MsgParseError(source, line_no, "char constants are not supported")
    try:
        v = int(text, 0)
    except ValueError:
        raise MsgParseError(source, line_no, f"integer constant value {text!r} is not an integer") from None
    bits = int(re.sub(r"\D", "", type_name))
    lo, hi = (0, 2**bits - 1) if type_name.startswith("u") else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    if not lo <= v <= hi:
        raise MsgParseError(source, line_no, f"constant {v} does not fit {type_name}")
    return v


def parse_msg(text: str, name: str, source: str = "<msg>") -> MsgSpec:
    """Parse the text of one uORB ``.msg`` file.

    Grammar (uORB's subset of ROS ``.msg``): ``TYPE NAME  # comment`` is a field,
    ``TYPE NAME = VALUE  # comment`` a constant, ``TYPE[N]`` a fixed-size array; TYPE is a
    primitive (:data:`PRIMITIVES`) or another message's name. ``# TOPICS a b`` lines name
    uORB topics. Unbounded arrays, strings and anything else raise :class:`MsgParseError`.
    """
    fields: list[MsgField] = []
    constants: list[MsgConstant] = []
    doc: list[str] = []
    topics: list[str] = []
    seen: set[str] = set()
    started = False
    for line_no, raw in enumerate(text.splitlines(), start=1):
        m = _TOPICS_RE.match(raw.strip())
        if m:
            topics.extend(m.group("names").split())
            continue
        code, comment = _split_comment(raw)
        if not code:
            if not started and raw.strip().startswith("#"):
                doc.append(comment)
            continue
        started = True
        value_text: str | None = None
        if "=" in code:
            code, value_text = (s.strip() for s in code.split("=", 1))
        parts = code.split()
        if len(parts) != 2:
            raise MsgParseError(source, line_no, f"expected 'TYPE NAME', got {code!r}")
        type_text, fname = parts
        if not re.fullmatch(_NAME, fname):
            raise MsgParseError(source, line_no, f"bad name {fname!r}")
        tm = _TYPE_RE.match(type_text)
        if not tm:
            raise MsgParseError(source, line_no, f"bad type {type_text!r}")
        base, len_text = tm.group("base"), tm.group("len")
        if "/" in base:  # px4_msgs/Foo style package prefix
            base = base.split("/", 1)[1]
        if base == "string":
            raise MsgParseError(source, line_no, "strings are not supported by uORB")
        array_len: int | None = None
        if len_text is not None:
            if not len_text.strip().isdigit() or int(len_text) < 1:
                raise MsgParseError(source, line_no, f"array length {len_text!r} must be a fixed positive integer")
            array_len = int(len_text)
        if fname in seen:
            raise MsgParseError(source, line_no, f"{fname!r} declared twice")
        seen.add(fname)
        if value_text is not None:
            if base not in PRIMITIVES or array_len is not None:
                raise MsgParseError(source, line_no, f"constant {fname!r} must have a primitive scalar type")
            constants.append(MsgConstant(base, fname, _parse_value(base, value_text, source, line_no), comment))
        else:
            if base not in PRIMITIVES and not re.fullmatch(r"[A-Z][A-Za-z0-9]*", base):
                raise MsgParseError(source, line_no, f"unknown type {base!r}")
            fields.append(MsgField(base, fname, array_len, comment))
    while doc and not doc[-1]:
        doc.pop()
    return MsgSpec(name, tuple(fields), tuple(constants), tuple(doc), tuple(topics), source)


def find_msg_file(msg_dir: Path, name: str) -> Path:
    """``NAME.msg`` in ``msg_dir/versioned`` or ``msg_dir`` (versioned first, as PX4 builds them)."""
    for cand in (msg_dir / "versioned" / f"{name}.msg", msg_dir / f"{name}.msg"):
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"{name}.msg not found in {msg_dir} or {msg_dir / 'versioned'}")


def load_specs(msg_dir: Path, names: tuple[str, ...] = DEFAULT_MESSAGES) -> list[MsgSpec]:
    """The named messages and everything they nest, dependencies first (then by name)."""
    specs: dict[str, MsgSpec] = {}
    todo = list(names)
    while todo:
        n = todo.pop()
        if n in specs:
            continue
        path = find_msg_file(msg_dir, n)
        spec = parse_msg(path.read_text(encoding="utf-8"), n, str(path.relative_to(msg_dir)))
        specs[n] = spec
        todo.extend(spec.nested)
    ordered: list[MsgSpec] = []
    placed: set[str] = set()

    def place(n: str, stack: tuple[str, ...]) -> None:
        if n in placed:
            return
        if n in stack:
            raise ValueError(f"recursive message types: {' -> '.join(stack + (n,))}")
        for dep in specs[n].nested:
            place(dep, stack + (n,))
        placed.add(n)
        ordered.append(specs[n])

    for n in sorted(specs):
        place(n, ())
    return ordered


@dataclass(frozen=True)
class TopicEntry:
    """One ``dds_topics.yaml`` entry."""

    direction: str  #: "publications" (PX4 → DDS, /fmu/out) or "subscriptions"/"subscriptions_multi"
    topic: str  #: as in the yaml, e.g. /fmu/out/vehicle_status
    type: str  #: message name, e.g. VehicleStatus
    rate_limit_hz: float | None = None


def parse_dds_topics(text: str, source: str = "dds_topics.yaml") -> list[TopicEntry]:
    """Read PX4's ``dds_topics.yaml`` (a fixed shape: sections of ``- topic:``/``type:``/
    ``rate_limit:`` items). A small line reader rather than a YAML library, so the generator
    needs nothing beyond the standard library; the test cross-checks it against PyYAML."""
    out: list[TopicEntry] = []
    section: str | None = None
    cur: dict[str, str] = {}
    cur_line = 0

    def flush() -> None:
        if not cur:
            return
        if "topic" not in cur or "type" not in cur:
            raise MsgParseError(source, cur_line, "an entry needs both 'topic' and 'type'")
        type_text = cur["type"]
        if not type_text.startswith("px4_msgs::msg::"):
            raise MsgParseError(source, cur_line, f"type {type_text!r} is not px4_msgs::msg::NAME")
        rate = None
        if "rate_limit" in cur:
            try:
                rate = float(cur["rate_limit"])
            except ValueError:
                raise MsgParseError(source, cur_line, f"rate_limit {cur['rate_limit']!r} is not a number") from None
        assert section is not None
        out.append(TopicEntry(section, cur["topic"], type_text.removeprefix("px4_msgs::msg::"), rate))
        cur.clear()

    for line_no, raw in enumerate(text.splitlines(), start=1):
        code = raw.split("#", 1)[0].rstrip()
        if not code.strip():
            continue
        if not code[0].isspace():
            flush()
            key = code.rstrip(":").strip()
            if not code.endswith(":"):
                raise MsgParseError(source, line_no, f"expected 'SECTION:', got {code.strip()!r}")
            section = key
            continue
        item = code.strip()
        if item.startswith("- "):
            flush()
            cur_line = line_no
            item = item[2:].strip()
        if ":" not in item:
            raise MsgParseError(source, line_no, f"expected 'key: value', got {item!r}")
        if section is None:
            raise MsgParseError(source, line_no, "entry outside a section")
        k, v = (s.strip() for s in item.split(":", 1))
        cur[k] = v
    flush()
    return out


def wire_topic(topic: str, message_version: int) -> str:
    """The DDS topic name PX4 uses: ``rt/`` + name without the leading ``/`` + ``_v<N>`` if N ≠ 0."""
    base = topic.removeprefix("/")
    return f"rt/{base}" + (f"_v{message_version}" if message_version else "")


# -- rendering ---------------------------------------------------------------------------------


def _annotation(f: MsgField) -> str:
    base = PRIMITIVES[f.type][0] if f.type in PRIMITIVES else f.type
    return f"_idl.array[{base}, {f.array_len}]" if f.array_len is not None else base


def _default(f: MsgField) -> str:
    if f.type in PRIMITIVES:
        lit = PRIMITIVES[f.type][1]
        if f.array_len is None:
            return f" = {lit}"
        return f" = _field(default_factory=lambda: [{lit}] * {f.array_len})"
    if f.array_len is None:
        return f" = _field(default_factory={f.type})"
    return f" = _field(default_factory=lambda: [{f.type}() for _ in range({f.array_len})])"


def _py_literal(v: float | bool) -> str:
    return repr(v)


def _comment(text: str) -> str:
    return f"  # {text}" if text else ""


def _docstring(spec: MsgSpec) -> list[str]:
    lines = [ln.replace("\\", "\\\\").replace('"""', "'''") for ln in spec.doc] or [spec.name]
    src = f"({spec.source}, MESSAGE_VERSION {spec.message_version})"
    lines = [*lines, "", src]
    if len(lines) == 1:
        return [f'    """{lines[0]}"""']
    return ['    """' + lines[0], *(("    " + ln).rstrip() for ln in lines[1:]), '    """']


def render_class(spec: MsgSpec) -> str:
    """One ``@dataclass class NAME(IdlStruct, typename=...)`` block."""
    out = [
        "@dataclass",
        f'class {spec.name}(IdlStruct, typename="{TYPE_NAME_FORMAT.format(name=spec.name)}"):',
        *_docstring(spec),
    ]
    if spec.constants:
        out.append("")
        for c in spec.constants:
            out.append(f"    {c.name} = {_py_literal(c.value)}{_comment(c.comment)}")
    out.append("")
    for f in spec.fields:
        out.append(f"    {f.name}: {_annotation(f)}{_default(f)}{_comment(f.comment)}")
    if not spec.fields:
        raise ValueError(f"{spec.name}: a DDS struct needs at least one field")
    return "\n".join(out)


def render_module(specs: list[MsgSpec], topics: list[TopicEntry], topics_label: str) -> str:
    """The whole generated module's text."""
    names = {s.name for s in specs}
    versions = {s.name: s.message_version for s in specs}
    sources = "\n".join(f"- ``{s.source}``" for s in specs)
    head = f'''"""PX4 uORB messages as cyclonedds types, and PX4's uXRCE-DDS topic table.

GENERATED by ``python -m hexlink.service.px4.gen_msgs`` — do not edit by hand; regenerate
(a test checks this file is what the generator makes). Sources: {topics_label} and, in
PX4's ``msg/``:

{sources}

Fields are in ``.msg`` order (PX4's ucdr serialiser and ROS 2 px4_msgs agree, XCDR1); each
class's constants are plain class attributes (not fields). :data:`TOPICS` maps the yaml topic
name (e.g. ``/fmu/out/vehicle_status``) to ``(DDS topic name on the wire, message class,
rate limit Hz or None)``; the wire name carries ``_v<N>`` when the message's
MESSAGE_VERSION N is not 0.
"""

# fmt: off

from dataclasses import dataclass
from dataclasses import field as _field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as _idl
'''
    blocks = [render_class(s) for s in specs]
    rows = []
    for e in topics:
        if e.type not in names:
            continue
        rate = "None" if e.rate_limit_hz is None else repr(e.rate_limit_hz)
        rows.append(f'    "{e.topic}": ("{wire_topic(e.topic, versions[e.type])}", {e.type}, {rate}),')
    table = "\n".join(
        [
            "#: yaml topic name → (DDS topic name, message class, PX4's rate limit in Hz or None)",
            "TOPICS = {",
            *rows,
            "}",
        ]
    )
    all_names = ", ".join(f'"{n}"' for n in ["TOPICS", *sorted(names)])
    return head + "\n\n" + "\n\n\n".join(blocks) + "\n\n\n" + table + f"\n\n__all__ = [{all_names}]\n"


def generate(msg_dir: Path, topics_path: Path, names: tuple[str, ...] = DEFAULT_MESSAGES) -> str:
    """Read the ``.msg`` files and the yaml, return the module text (labels are file names only,
    so the output does not depend on where PX4's tree lives)."""
    specs = load_specs(msg_dir, names)
    topics = parse_dds_topics(topics_path.read_text(encoding="utf-8"), topics_path.name)
    return render_module(specs, topics, f"``{topics_path.name}``")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hexlink.service.px4.gen_msgs", description=__doc__.splitlines()[0])
    p.add_argument("--msg-dir", required=True, type=Path, help="PX4's msg/ directory (with versioned/)")
    p.add_argument("--topics", required=True, type=Path, help="PX4's dds_topics.yaml")
    p.add_argument("--out", type=Path, help="file to write (default: stdout)")
    p.add_argument("--message", action="append", help="message to include (repeatable; default: hexlink's set)")
    args = p.parse_args(argv)
    try:
        text = generate(args.msg_dir, args.topics, tuple(args.message) if args.message else DEFAULT_MESSAGES)
    except (OSError, ValueError) as exc:
        print(f"gen_msgs: {exc}", file=sys.stderr)
        return 2
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
