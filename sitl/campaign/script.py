"""Missions for campaigns: timed ground-station events plus the windows that are measured.

``mission = "standard"`` is the demo's 66 s mission (:mod:`sitl.demo`: its script, its seven
measured steps and its tilted-hover hold). Otherwise ``mission`` names a TOML file::

    end_s = 20.0                       # simulated seconds flown

    [[event]]                          # events, any order (sorted by t_s)
    t_s = 0.5
    kind = "arm"                       # arm | disarm | goto | attitude
    [[event]]
    t_s = 1.0
    kind = "goto"
    position_ned_m = [0.0, 0.0, -2.0]  # NED, m (z down: -2 = 2 m up)
    yaw_deg = 0.0                      # optional; omitted = keep the yaw setpoint
    [[event]]
    t_s = 8.0
    kind = "attitude"
    euler_deg = [10.0, 0.0, 0.0]       # roll, pitch, yaw

    [[step]]                           # measured steps (demo step metrics, 2 % band)
    name = "take-off"
    dof = "z"                          # x | y | z | pitch | roll | yaw
    t_start_s = 1.0
    t_end_s = 7.0

    [[hold]]                           # windows where the position must stay at a point
    t_start_s = 8.0
    t_end_s = 12.0
    position_ned_m = [0.0, 0.0, -2.0]

A step's start value is the setpoint just before ``t_start_s`` (from the events).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, model_validator

from hexlink.config.models import DofName, F, Frozen, Vec3
from hexlink.errors import ConfigError


class ArmEvent(Frozen):
    t_s: float = F(..., "s", "simulated time", ge=0.0, le=1e6)
    kind: Literal["arm"] = F("arm", "-", "arm (idle on the ground)")


class DisarmEvent(Frozen):
    t_s: float = F(..., "s", "simulated time", ge=0.0, le=1e6)
    kind: Literal["disarm"] = F("disarm", "-", "disarm")


class GotoEvent(Frozen):
    t_s: float = F(..., "s", "simulated time", ge=0.0, le=1e6)
    kind: Literal["goto"] = F("goto", "-", "position setpoint")
    position_ned_m: Vec3 = F(..., "m", "target position, NED (z down)")
    yaw_deg: float | None = F(None, "deg", "yaw setpoint; omitted: keep it", ge=-180.0, le=180.0)


class AttitudeEvent(Frozen):
    t_s: float = F(..., "s", "simulated time", ge=0.0, le=1e6)
    kind: Literal["attitude"] = F("attitude", "-", "attitude setpoint (position held)")
    euler_deg: Vec3 = F(..., "deg", "roll, pitch, yaw; each in [-180, 180]")


Event = Annotated[ArmEvent | DisarmEvent | GotoEvent | AttitudeEvent, Field(discriminator="kind")]


class StepWindow(Frozen):
    name: str = F(..., "-", "label in tables and the summary")
    dof: DofName = F(..., "-", "the stepped DOF")
    t_start_s: float = F(..., "s", "when the step is commanded", ge=0.0, le=1e6)
    t_end_s: float = F(..., "s", "end of the measured window", ge=0.0, le=1e6)

    @model_validator(mode="after")
    def _order(self) -> StepWindow:
        if self.t_end_s <= self.t_start_s:
            raise ValueError("t_end_s: must be after t_start_s")
        return self


class HoldWindow(Frozen):
    t_start_s: float = F(..., "s", "window start", ge=0.0, le=1e6)
    t_end_s: float = F(..., "s", "window end", ge=0.0, le=1e6)
    position_ned_m: Vec3 = F(..., "m", "the point to hold, NED")

    @model_validator(mode="after")
    def _order(self) -> HoldWindow:
        if self.t_end_s <= self.t_start_s:
            raise ValueError("t_end_s: must be after t_start_s")
        return self


class MissionScript(Frozen):
    """A mission: events, duration, measured steps and holds."""

    name: str = F("mission", "-", "label")
    end_s: float = F(..., "s", "simulated seconds flown", gt=0.0, le=1e5)
    event: tuple[Event, ...] = F(..., "-", "timed ground-station events")
    step: tuple[StepWindow, ...] = F((), "-", "measured steps")
    hold: tuple[HoldWindow, ...] = F((), "-", "hold windows")

    @model_validator(mode="after")
    def _check(self) -> MissionScript:
        if not self.event:
            raise ValueError("event: give at least one event")
        object.__setattr__(self, "event", tuple(sorted(self.event, key=lambda e: e.t_s)))
        for w in (*self.step, *self.hold):
            if w.t_end_s > self.end_s + 1e-9:
                raise ValueError("end_s: a step or hold window ends after end_s")
        return self

    def schedule(self, m) -> None:
        """Schedule the events on a mission driver (``arm``, ``goto``, ``attitude`` like
        :class:`sitl.mission.Mission`)."""
        for e in self.event:
            if e.kind == "arm":
                m.arm(e.t_s)
            elif e.kind == "disarm":
                m.arm(e.t_s, arm=False)
            elif e.kind == "goto":
                m.goto(e.t_s, *e.position_ned_m, yaw_deg=e.yaw_deg)
            else:
                m.attitude(e.t_s, *e.euler_deg)

    def landing_time_s(self) -> float:
        """Time of the last goto that puts the setpoint back on the ground (z ≥ 0), or end_s."""
        t = self.end_s
        airborne_seen = False
        for e in self.event:
            if e.kind == "goto":
                if e.position_ned_m[2] < 0:
                    airborne_seen = True
                elif airborne_seen:
                    t = e.t_s
        return t

    def first_airborne_goto(self) -> GotoEvent | None:
        return next((e for e in self.event if e.kind == "goto" and e.position_ned_m[2] < 0), None)

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:16]


class _Recorder:
    """Records the calls of :func:`sitl.demo.script` as events."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def arm(self, t_s: float, arm: bool = True) -> None:
        self.events.append({"t_s": t_s, "kind": "arm" if arm else "disarm"})

    def goto(self, t_s: float, x: float, y: float, z: float, yaw_deg: float | None = None) -> None:
        self.events.append({"t_s": t_s, "kind": "goto", "position_ned_m": (x, y, z), "yaw_deg": yaw_deg})

    def attitude(self, t_s: float, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        self.events.append({"t_s": t_s, "kind": "attitude", "euler_deg": (roll_deg, pitch_deg, yaw_deg)})


def standard_mission() -> MissionScript:
    """The demo's mission (:func:`sitl.demo.script`, :data:`sitl.demo.STEPS`, tilted hover)."""
    from sitl import demo

    rec = _Recorder()
    demo.script(rec)
    steps = [{"name": s.name, "dof": s.dof, "t_start_s": s.t_start, "t_end_s": s.t_end} for s in demo.STEPS]
    hold = [{"t_start_s": demo.TILTED_HOVER[0], "t_end_s": demo.TILTED_HOVER[1], "position_ned_m": demo.HOVER_POINT}]
    return MissionScript.model_validate(
        {"name": "standard", "end_s": demo.END_S, "event": rec.events, "step": steps, "hold": hold}
    )


def mission_from_dict(data: dict, source: str = "<mission>") -> MissionScript:
    try:
        return MissionScript.model_validate(data)
    except ValidationError as exc:
        from sitl.campaign.spec import _error

        raise _error(source, exc) from None


def load_mission(name: str, base_dir: Path, spec_path: str = "<spec>") -> MissionScript:
    """``"standard"`` or a mission TOML file (relative to ``base_dir``)."""
    if name == "standard":
        return standard_mission()
    p = Path(name) if Path(name).is_absolute() else base_dir / name
    try:
        data = tomllib.loads(p.read_text("utf-8"))
    except OSError as exc:
        raise ConfigError(spec_path, "mission", f"cannot read {p}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(str(p), "(file)", f"not valid TOML: {exc}") from None
    data.setdefault("name", p.stem)
    return mission_from_dict(data, str(p))
