"""The generated config reference documents every field; a badly documented field is flagged."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from hexlink.config.models import Config, F, Frozen
from hexlink.config.reference import field_docs, missing_metadata, render_markdown

#: Fields of hexlink/config/models.py that break the rule today (a ratchet: a new offender fails the
#: test, and so does a fixed one still listed here). Empty: every field is documented.
KNOWN_GAPS: set[str] = set()


def _where(problem: str) -> str:
    return problem.split(":", 1)[0]


def test_every_config_field_has_unit_bound_default_description():
    problems = missing_metadata()
    new = [p for p in problems if _where(p) not in KNOWN_GAPS]
    assert not new, "config fields lacking unit, bound, default or description:\n" + "\n".join(new)
    fixed = KNOWN_GAPS - {_where(p) for p in problems}
    assert not fixed, f"these are documented now — remove them from KNOWN_GAPS: {sorted(fixed)}"


def test_reference_lists_every_field_with_its_metadata():
    md = render_markdown()
    docs = field_docs()
    n_leaf = sum(1 for _ in docs)
    assert n_leaf > 80, f"the walk reaches nested tables and arrays of tables ({n_leaf} fields)"
    for d in docs:
        row_start = f"| `{d.key}` |"
        assert row_start in md, f"{d.section}.{d.key} has a row"
        where = f"{d.section}.{d.key}" if d.section else d.key
        assert d.unit and d.default and d.description, f"{where}: unit, default and description shown"
        assert d.bound or where in KNOWN_GAPS, f"{where}: bound shown"
    for section in (
        "## `[vehicle]`",
        "## `[[vehicle.rotors]]`",
        "## `[vehicle.preset]`",
        "## `[control.pitch]`",
        "## `[logging]`",
        "## `[sim.scenario.mismatch]`",
        "## `[[sim.scenario.faults]]`",
    ):  # noqa: E501
        assert section in md, f"section heading {section}"
    assert "| `mass_kg` | float | kg | (0.05, 500] | 2.0 |" in md, "a row shows type, unit, bound, default"
    assert '| `format` | "text" \\| "json" | - | "text" \\| "json" | "text" |' in md, "Literal choices are the bound"
    assert "| `vehicle` | table | - | table | required |" in md, "a required table says so"


def test_cli_entry_returns_markdown():
    md = render_markdown(Config)
    assert md.startswith("# Configuration reference\n"), "a Markdown document"
    assert md == render_markdown(), "Config is the default root"


class _Sub(Frozen):
    hidden: float = F(1.0, "m", "nested but unbounded")


class _Bad(Frozen):
    no_unit: float = Field(1.0, description="has bounds, no unit", ge=0.0, le=2.0)
    no_description: float = F(1.0, "m", "", ge=0.0, le=2.0)
    no_default: float = F(..., "m", "a length", ge=0.0, le=2.0)
    one_sided: float = F(1.0, "m", "a length", ge=0.0)
    unenforced: float = F(1.0, "m", "says in [0, 2] but nothing checks it")
    half_enforced: tuple[float, float, float] = F((1.0, 1.0, 1.0), "m", "each in [0, 2]")
    vector: tuple[float, float, float] = F((0.0, 0.0, 0.0), "m", "a vector with no bound")
    nested: _Sub = F(_Sub(), "-", "a table")
    # these four are fine
    choice: Literal["a", "b"] = F("a", "-", "a choice")
    flag: bool = F(True, "-", "a flag")
    bounded: float = F(1.0, "m", "a length", ge=0.0, le=2.0)
    enforced: tuple[float, float, float] = F((1.0, 1.0, 1.0), "m", "each in (0, 2]")
    required_ok: int = F(..., "-", "an id (required)", ge=1, le=255)
    # all-middle (0, 0, 0) is invalid for another reason; probed at its default, it is fine
    direction: tuple[float, float, float] = F((0.0, 0.0, -1.0), "1", "a direction, each in [-10, 10]")

    @field_validator("direction")
    @classmethod
    def _dir(cls, v):
        if not any(v) or any(abs(c) > 10.0 for c in v):
            raise ValueError("zero length, or a component outside [-10, 10]")
        return v

    @field_validator("half_enforced")
    @classmethod
    def _half(cls, v):
        if any(c < 0.0 for c in v):
            raise ValueError("negative")
        return v

    @field_validator("enforced")
    @classmethod
    def _enf(cls, v):
        if any(not (0.0 < c <= 2.0) for c in v):
            raise ValueError("each in (0, 2]")
        return v


def test_a_badly_documented_model_is_flagged():
    problems = missing_metadata(_Bad)
    text = "\n".join(problems)
    expect = {
        "no_unit": "no unit",
        "no_description": "no description",
        "no_default": "no default",
        "one_sided": "only one side",
        "unenforced": "not enforced",
        "half_enforced": "upper bound 2] is not enforced",
        "vector": "no bound",
        "nested.hidden": "no bound",
    }
    for field, what in expect.items():
        assert any(p.startswith(f"{field}:") and what in p for p in problems), f"{field} flagged for '{what}':\n{text}"
    for ok in ("choice", "flag", "bounded", "enforced", "required_ok", "direction"):
        assert not any(p.startswith(f"{ok}:") for p in problems), f"{ok} is documented and must not be flagged:\n{text}"
    assert not any(p.startswith("half_enforced:") and "lower" in p for p in problems), (
        "the enforced lower end is not flagged"
    )


def test_the_six_vector_bounds_are_enforced():
    """The fields that once lacked a bound: out-of-range values are refused at that field."""
    from pydantic import ValidationError

    from hexlink.config import GeofenceConfig, RotorConfig, ScenarioConfig, SimConfig

    cases = [
        (RotorConfig, "thrust_axis", (0.0, 100.5, -1.0), (0.0, 3.0, -4.0)),
        (GeofenceConfig, "min_ned_m", (-10001.0, -100.0, -50.0), (-5000.0, -100.0, -50.0)),
        (GeofenceConfig, "max_ned_m", (100.0, 10001.0, 0.5), (100.0, 5000.0, 0.5)),
        (SimConfig, "wind_ned_m_s", (0.0, 0.0, 50.5), (0.0, 0.0, 49.0)),
        (ScenarioConfig, "initial_position_ned_m", (1000.5, 0.0, 0.0), (999.0, 0.0, 0.0)),
        (ScenarioConfig, "initial_euler_deg", (0.0, -180.5, 0.0), (0.0, -179.0, 0.0)),
    ]
    for model, name, bad, good in cases:
        try:
            model.model_validate({name: bad})
        except ValidationError as exc:
            assert any(e["loc"][:1] == (name,) for e in exc.errors()), (
                f"{model.__name__}.{name}={bad} refused at that field: {exc}"
            )
        else:
            raise AssertionError(f"{model.__name__}.{name}={bad} is outside its documented bound and must be refused")
        model.model_validate({name: good})  # inside: accepted (raises if not)


def test_reference_shows_each_axis_own_defaults():
    from hexlink.config import ControlConfig
    from hexlink.config.reference import field_docs

    docs = {(d.section, d.key): d.default for d in field_docs()}
    for axis in ("x", "pitch", "yaw"):
        want = getattr(ControlConfig(), axis).output_limit
        assert docs[(f"control.{axis}", "output_limit")] == str(want), (
            f"[control.{axis}] output_limit default shown as {docs[(f'control.{axis}', 'output_limit')]}, is {want}"
        )
