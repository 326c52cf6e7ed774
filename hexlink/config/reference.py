"""The config reference, generated from :mod:`hexlink.config`'s models so it cannot drift.

``hexlink config-doc`` prints :func:`render_markdown`; :func:`missing_metadata` lists every
field that breaks the documentation rule below (a test keeps that list empty).

The rule, checked mechanically for every field reachable from :class:`~hexlink.config.Config`
(nested tables and arrays of tables included):

- **unit**: ``json_schema_extra["unit"]`` is a non-empty string (``"-"`` for values without a
  physical unit — names, choices, flags, ids; ``"1"`` for dimensionless ratios).
- **description**: non-empty.
- **default**: the field has one, or it is required and its description says "required".
- **bound**:
  - choices (``Literal``, ``bool``) and tables (nested models) are bounded by their type;
    strings by their type too (paths, URLs — a URL's format is checked by its validator);
  - a numeric field (int or float, scalar or any nesting of tuples of them) needs either
    pydantic bounds (one of ``ge``/``gt`` **and** one of ``le``/``lt``), or an interval written
    in its description — ``in [a, b]``, ``in (a, b]`` … (for vectors: "each in …", "entries
    in …") — that a validator enforces. Enforcement is checked: a value just outside each
    end must be rejected at that field, a value in the middle must pass it (a vector is probed
    in its first component, the others at their default).
"""

from __future__ import annotations

import math
import re
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

_INTERVAL = re.compile(
    r"\bin\s*([\[(])\s*([-+]?[\d.]+(?:e[-+]?\d+)?)\s*,\s*([-+]?[\d.]+(?:e[-+]?\d+)?)\s*([\])])",
    re.IGNORECASE,
)


@dataclass(frozen=True)
class FieldDoc:
    """One row of the reference."""

    section: str
    key: str
    type: str
    unit: str
    bound: str
    default: str
    description: str


# --------------------------------------------------------------------------------------------
# type inspection


def _strip_optional(t: Any) -> tuple[Any, bool]:
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        optional = len(args) < len(typing.get_args(t))
        if len(args) == 1:
            return args[0], optional
        return typing.Union[tuple(args)], optional  # type: ignore[return-value]
    return t, False


def _alternatives(t: Any) -> list[Any]:
    t, _ = _strip_optional(t)
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        return list(typing.get_args(t))
    return [t]


def _is_model(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, BaseModel)


def _model_of(t: Any) -> tuple[type[BaseModel] | None, bool]:
    """(model, is_array) when the field is a table or an array of tables."""
    t, _ = _strip_optional(t)
    if _is_model(t):
        return t, False
    if typing.get_origin(t) is tuple:
        args = typing.get_args(t)
        if len(args) == 2 and args[1] is Ellipsis and _is_model(args[0]):
            return args[0], True
    return None, False


def _is_numeric(t: Any) -> bool:
    """int/float (not bool), or tuples of them at any depth; every alternative of a union."""
    alts = _alternatives(t)

    def num(a: Any) -> bool:
        if a in (int, float):
            return True
        if typing.get_origin(a) is tuple:
            return all(num(x) for x in typing.get_args(a) if x is not Ellipsis)
        return False

    return bool(alts) and all(num(a) for a in alts)


def _is_choice(t: Any) -> bool:
    def ch(a: Any) -> bool:
        if a is bool or typing.get_origin(a) is Literal:
            return True
        if typing.get_origin(a) is tuple:
            return all(ch(x) for x in typing.get_args(a) if x is not Ellipsis)
        return False

    return all(ch(a) for a in _alternatives(t))


def type_name(t: Any) -> str:
    """A reader's name for a field type: ``float``, ``float[3]``, ``"ccw" | "cw"``, ``int[]``."""
    t, optional = _strip_optional(t)
    origin = typing.get_origin(t)
    if origin in (typing.Union, types.UnionType):
        s = " or ".join(type_name(a) for a in typing.get_args(t))
    elif origin is Literal:
        s = " | ".join(_toml(v) for v in typing.get_args(t))
    elif origin is tuple:
        args = typing.get_args(t)
        if len(args) == 2 and args[1] is Ellipsis:
            inner = type_name(args[0])
            s = f"({inner})[]" if " " in inner else f"{inner}[]"
        elif len(set(args)) == 1:
            s = f"{type_name(args[0])}[{len(args)}]"
        else:
            s = "[" + ", ".join(type_name(a) for a in args) + "]"
    elif _is_model(t):
        s = "table"
    elif isinstance(t, type):
        s = {"str": "string"}.get(t.__name__, t.__name__)
    else:
        s = str(t)
    return s + (" (optional)" if optional else "")


def _toml(v: Any) -> str:
    if v is None:
        return "(none)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return repr(v) if (v == 0 or 1e-3 <= abs(v) < 1e7) else f"{v:g}"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, BaseModel):
        return "(table)"
    return str(v)


# --------------------------------------------------------------------------------------------
# bounds


def _meta_bounds(info: FieldInfo) -> tuple[tuple[str, float] | None, tuple[str, float] | None]:
    lo = hi = None
    for m in info.metadata:
        for attr, side, br in (("ge", "lo", "["), ("gt", "lo", "("), ("le", "hi", "]"), ("lt", "hi", ")")):
            v = getattr(m, attr, None)
            if v is not None:
                if side == "lo":
                    lo = (br, v)
                else:
                    hi = (br, v)
    return lo, hi


def _fmt_num(v: float) -> str:
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    return f"{v:g}"


def _desc_interval(description: str) -> tuple[str, float, float, str] | None:
    m = _INTERVAL.search(description or "")
    if not m:
        return None
    return m.group(1), float(m.group(2)), float(m.group(3)), m.group(4)


def bound_text(info: FieldInfo) -> str:
    """The field's bound as the reference shows it ('' when it has none)."""
    t = info.annotation
    model, is_array = _model_of(t)
    if model is not None:
        return "array of tables" if is_array else "table"
    if _is_choice(t):
        alts = _alternatives(t)
        if all(a is bool for a in alts):
            return "true | false"
        return type_name(t).removesuffix(" (optional)")
    if _is_numeric(t):
        lo, hi = _meta_bounds(info)
        if lo and hi:
            return f"{lo[0]}{_fmt_num(lo[1])}, {_fmt_num(hi[1])}{hi[0]}"
        iv = _desc_interval(info.description or "")
        if iv:
            each = "" if _alternatives(t) == [float] or _alternatives(t) == [int] else "each "
            return f"{each}{iv[0]}{_fmt_num(iv[1])}, {_fmt_num(iv[2])}{iv[3]}"
        return ""
    return type_name(t).removesuffix(" (optional)")


def _shape_value(t: Any, v: float, mid: float) -> Any:
    """A value of type ``t`` whose first number is ``v`` and all others ``mid``."""
    alt = _alternatives(t)[0]
    for a in _alternatives(t):
        if a in (int, float):
            alt = a
            break
    first = [True]

    def build(a: Any) -> Any:
        if a in (int, float):
            x = v if first[0] else mid
            first[0] = False
            return int(x) if a is int and float(x).is_integer() else (a(x) if a is float else x)
        args = typing.get_args(a)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(build(args[0]) for _ in range(6))  # six: rotors and DOFs alike
        return tuple(build(x) for x in args)

    return build(alt)


def _rejected_at(model: type[BaseModel], name: str, value: Any) -> bool:
    try:
        model.model_validate({name: value})
    except ValidationError as exc:
        return any(e["loc"] and e["loc"][0] == name for e in exc.errors())
    return False


def _enforced(model: type[BaseModel], name: str, info: FieldInfo, iv: tuple[str, float, float, str]) -> list[str]:
    """Problems with a description interval: ends not rejected, middle not accepted."""
    lb, lo, hi, rb = iv
    t = info.annotation
    is_int = all(a is int or (typing.get_origin(a) is tuple and int in typing.get_args(a)) for a in _alternatives(t))
    step = 1 if is_int else max(abs(lo), abs(hi), 1.0) * 1e-3
    below = lo if lb == "(" else lo - step
    above = hi if rb == ")" else hi + step
    mid = (lo + hi) / 2
    if is_int:
        mid = math.floor(mid)
    # A flat vector probes its first component with the others at their default: an all-middle
    # vector may be invalid for other reasons (a zero-length direction when the bound is ±a).
    default = info.default
    flat = (
        isinstance(default, tuple)
        and default
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in default)
    )

    def probe(v: float) -> Any:
        shaped = _shape_value(t, v, mid)
        if flat and isinstance(shaped, tuple) and len(shaped) == len(default):
            return (shaped[0], *default[1:])
        return shaped

    problems = []
    if _rejected_at(model, name, probe(mid)):
        problems.append(f"a value inside the documented bound {lb}{lo:g}, {hi:g}{rb} is rejected")
    if not _rejected_at(model, name, probe(below)):
        problems.append(f"documented lower bound {lb}{lo:g} is not enforced ({below:g} accepted)")
    if not _rejected_at(model, name, probe(above)):
        problems.append(f"documented upper bound {hi:g}{rb} is not enforced ({above:g} accepted)")
    return problems


# --------------------------------------------------------------------------------------------
# walking the models


def _unit(info: FieldInfo) -> str:
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    u = extra.get("unit", "")
    return u if isinstance(u, str) else ""


def _default_text(info: FieldInfo) -> str:
    if info.default is PydanticUndefined and info.default_factory is None:
        return "required"
    v = info.default if info.default_factory is None else info.default_factory()
    return _toml(v)


def _walk(
    model: type[BaseModel], section: str, seen: tuple[type, ...] = ()
) -> typing.Iterator[tuple[str, type[BaseModel], str, FieldInfo]]:
    for section, model, name, info, _ in _walk_defaults(model, section, seen, None):
        yield section, model, name, info


def _walk_defaults(
    model: type[BaseModel], section: str, seen: tuple[type, ...], parent: Any
) -> typing.Iterator[tuple[str, type[BaseModel], str, FieldInfo, Any]]:
    """Like :func:`_walk`, plus the effective default: a table's own default instance (e.g.
    ``[control.pitch]``'s gains) overrides its model class's field defaults."""
    for name, info in model.model_fields.items():
        has_parent = isinstance(parent, BaseModel)
        default = getattr(parent, name) if has_parent else _NO_OVERRIDE
        yield section, model, name, info, default
        sub, is_array = _model_of(info.annotation)
        if sub is not None and sub not in seen:
            sub_section = f"{section}.{name}" if section else name
            inst = default if has_parent else (info.default if isinstance(info.default, BaseModel) else None)
            yield from _walk_defaults(
                sub, sub_section + ("[]" if is_array else ""), seen + (model,), None if is_array else inst
            )


_NO_OVERRIDE = object()


def _root() -> type[BaseModel]:
    from hexlink.config import Config

    return Config


def field_docs(root: type[BaseModel] | None = None) -> list[FieldDoc]:
    """Every field below ``root`` (default: :class:`~hexlink.config.Config`), tables first-to-last."""
    root = root or _root()
    out = []
    for section, _model, name, info, default in _walk_defaults(root, "", (), None):
        out.append(
            FieldDoc(
                section=section,
                key=name,
                type=type_name(info.annotation),
                unit=_unit(info),
                bound=bound_text(info),
                default=_default_text(info) if default is _NO_OVERRIDE else _toml(default),
                description=(info.description or "").strip(),
            )
        )
    return out


def missing_metadata(root: type[BaseModel] | None = None) -> list[str]:
    """``"section.key: what is missing"`` for every field that breaks the module's rule."""
    root = root or _root()
    problems: list[str] = []
    for section, model, name, info in _walk(root, ""):
        where = f"{section}.{name}" if section else name
        if not _unit(info).strip():
            problems.append(f"{where}: no unit")
        desc = (info.description or "").strip()
        if not desc:
            problems.append(f"{where}: no description")
        if info.default is PydanticUndefined and info.default_factory is None and "required" not in desc.lower():
            problems.append(f"{where}: no default (and the description does not say it is required)")
        t = info.annotation
        if _model_of(t)[0] is not None or _is_choice(t) or not _is_numeric(t):
            continue
        lo, hi = _meta_bounds(info)
        if lo and hi:
            continue
        iv = _desc_interval(desc)
        if iv is None:
            half = " (only one side given)" if (lo or hi) else ""
            problems.append(
                f"{where}: no bound{half}: give ge/gt and le/lt, or write 'in [a, b]' in the description and enforce it"
            )
            continue
        problems.extend(f"{where}: {p}" for p in _enforced(model, name, info, iv))
    return problems


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ") if s else "—"


def render_markdown(root: type[BaseModel] | None = None) -> str:
    """The config reference as Markdown: one table per TOML table, every field's type, unit,
    bound, default and description."""
    docs = field_docs(root)
    lines = [
        "# Configuration reference",
        "",
        (
            "Generated from the pydantic models in `hexlink/config/models.py` by `hexlink config-doc`; "
            "do not edit by hand."
        ),
        "One TOML file describes a deployment; the daemon and the simulator read the same file.",
        'Bounds: `[a, b]` closed, `(a, b]` open at a; "each" applies to every entry of a vector.',
        "Unit `-`: no physical unit (names, choices, flags, ids); `1`: dimensionless ratio.",
        "`(none)`: leave the key out. `[]` after a table name: an array of tables (`[[...]]` in TOML).",
        "",
    ]
    by_section: dict[str, list[FieldDoc]] = {}
    for d in docs:
        by_section.setdefault(d.section, []).append(d)
    for section, rows in by_section.items():
        if section == "":
            title = "Top level"
        elif section.endswith("[]"):
            title = f"`[[{section[:-2]}]]`"
        else:
            title = f"`[{section}]`"
        lines += [
            f"## {title}",
            "",
            "| key | type | unit | bound | default | description |",
            "|---|---|---|---|---|---|",
        ]
        for d in rows:
            lines.append(
                f"| `{d.key}` | {_cell(d.type)} | {_cell(d.unit)} | {_cell(d.bound)} | "
                f"{_cell(d.default)} | {_cell(d.description)} |"
            )
        lines.append("")
    return "\n".join(lines)
