"""The controllers' limits from the airframe (pure numpy; no config models, no I/O).

What the geometry allows at hover, per direction (:mod:`hexlink.core.geometry`, the numbers
``hexlink inspect`` reports), times a margin:

- **Reference accelerations** per DOF and direction: the largest wrench change along ±e_j at
  level hover with the rest of the hover wrench held (:func:`~hexlink.core.geometry.hover_authority`),
  divided by the mass (x, y, z; m/s²) or the axis inertia (pitch, roll, yaw; rad/s²), times
  ``accel_margin``; toward z + (less collective, rotors toward Ω_min) only
  :data:`DESCENT_ACCEL_SHARE` of that, so a take-off's deceleration leaves the attitude and
  lateral channels rotors to work with. The authority is in the body frame; the translation references act in NED,
  so the x/y numbers are exact at yaw 0 (the mission's lateral steps) and the decoupler's
  saturation policy absorbs the rest. z: + is down (less thrust), − is up.
- **Jerk** per DOF: the larger of its two accelerations reached in ``jerk_time_constants``
  motor time constants, a ramp a first-order motor follows with a lag of a fraction of it.
- **Tilt** per direction (nose up / down, roll right / left, deg): the largest static hover
  angle (:func:`~hexlink.core.geometry.max_static_hover_angle`) times ``tilt_margin``.

:func:`resolve` then lets explicit values win and records, per number, whether it was
derived or given.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hexlink.core import geometry
from hexlink.core.frames import DOF_NAMES

#: Motors no faster than this are assumed for the jerk limit (s): an ideal (τ = 0) motor
#: would otherwise allow an infinite jerk.
MIN_MOTOR_TIME_CONSTANT_S = 0.005
#: The share of the room toward Ω_min (z +, less collective) the derived z reference uses.
DESCENT_ACCEL_SHARE = 0.6
TILT_DIRECTIONS = ("nose_up", "nose_down", "roll_right", "roll_left")


@dataclass(frozen=True)
class Limits:
    """Per-DOF reference limits (DOF order) and per-direction tilt limits.

    ``accel_pos[j]`` / ``accel_neg[j]``: magnitudes toward +/− (m/s² or rad/s²); ``jerk[j]``
    (m/s³ or rad/s³); ``velocity[j]`` (m/s or rad/s, ``inf`` = none); ``tilt_deg`` maps each of
    :data:`TILT_DIRECTIONS` to degrees. ``source`` maps every name (``"x.accel_pos"``,
    ``"tilt.nose_up"``, …) to ``"derived"`` or ``"given"``.
    """

    accel_pos: tuple[float, ...]
    accel_neg: tuple[float, ...]
    jerk: tuple[float, ...]
    velocity: tuple[float, ...]
    tilt_deg: dict[str, float]
    source: dict[str, str]

    def as_dict(self) -> dict[str, dict]:
        """JSON-ready: per DOF and per tilt direction, value and source."""
        out: dict[str, dict] = {}
        for j, name in enumerate(DOF_NAMES):
            out[name] = {
                k: {"value": getattr(self, k)[j], "source": self.source[f"{name}.{k}"]}
                for k in ("accel_pos", "accel_neg", "jerk", "velocity")
            }
        out["tilt_deg"] = {d: {"value": self.tilt_deg[d], "source": self.source[f"tilt.{d}"]} for d in TILT_DIRECTIONS}
        return out


def derive(
    Map: np.ndarray,
    omega2_hover: np.ndarray,
    omega2_min: float,
    omega2_max: float,
    mass_kg: float,
    inertia_kg_m2: Sequence[float],
    motor_time_constant_s: float,
    accel_margin: float,
    tilt_margin: float,
    jerk_time_constants: float,
) -> Limits:
    """Limits from the geometry alone (every source ``"derived"``; velocity unlimited)."""
    auth = geometry.hover_authority(Map, omega2_hover, omega2_min, omega2_max)
    jx, jy, jz = (float(c) for c in inertia_kg_m2)
    per_dof = (mass_kg, mass_kg, mass_kg, jy, jx, jz)  # pitch about body y, roll about x
    pos = tuple(float(auth.plus[j]) / per_dof[j] * accel_margin for j in range(6))
    # z +: less collective, toward Ω_min. Only DESCENT_ACCEL_SHARE of that room is the
    # reference's: the rest stays for the attitude and lateral channels, which need rotors
    # above Ω_min to act at all (a take-off's deceleration at the full margin drove rotors
    # into Ω_min with the feedback's corrections on top)
    z = DOF_NAMES.index("z")
    pos = pos[:z] + (pos[z] * DESCENT_ACCEL_SHARE,) + pos[z + 1 :]
    neg = tuple(float(auth.minus[j]) / per_dof[j] * accel_margin for j in range(6))
    tau = max(float(motor_time_constant_s), MIN_MOTOR_TIME_CONSTANT_S)
    jerk = tuple(max(p, n) / (jerk_time_constants * tau) for p, n in zip(pos, neg))
    angle = lambda axis, sign: geometry.max_static_hover_angle(Map, mass_kg, omega2_min, omega2_max, axis, sign)
    tilt = {
        "nose_up": angle("pitch", +1.0) * tilt_margin,
        "nose_down": angle("pitch", -1.0) * tilt_margin,
        "roll_right": angle("roll", +1.0) * tilt_margin,
        "roll_left": angle("roll", -1.0) * tilt_margin,
    }
    source = {f"{n}.{k}": "derived" for n in DOF_NAMES for k in ("accel_pos", "accel_neg", "jerk", "velocity")}
    source.update({f"tilt.{d}": "derived" for d in TILT_DIRECTIONS})
    return Limits(pos, neg, jerk, (math.inf,) * 6, tilt, source)


def resolve(derived: Limits, given: dict[str, float | None]) -> Limits:
    """``derived`` with every non-None entry of ``given`` (keys as in :attr:`Limits.source`) in
    its place, marked ``"given"``."""
    fields = {k: list(getattr(derived, k)) for k in ("accel_pos", "accel_neg", "jerk", "velocity")}
    tilt = dict(derived.tilt_deg)
    source = dict(derived.source)
    for key, value in given.items():
        if value is None:
            continue
        if key not in source:
            raise KeyError(f"unknown limit {key!r}")
        head, what = key.split(".")
        if head == "tilt":
            tilt[what] = float(value)
        else:
            fields[what][DOF_NAMES.index(head)] = float(value)
        source[key] = "given"
    return Limits(*(tuple(fields[k]) for k in ("accel_pos", "accel_neg", "jerk", "velocity")), tilt, source)
