"""The MAVLink parameter table (pure): the controller gains as ``<AXIS>_<GAIN>``.

The set of names is fixed at start-up (the parameter protocol forbids changing it after it
has been listed). Bounds come from the config model's field bounds, so a value the config
file could not hold cannot be set live either.
"""

from __future__ import annotations

import math

from hexlink.config import AxisGains
from hexlink.core.control import ControlParams
from hexlink.core.frames import DOF_NAMES
from hexlink.link.codec import dialect as mav

AXES = ("X", "Y", "Z", "PITCH", "ROLL", "YAW")  # DOF order
GAINS = {"KP": "kp", "KI": "ki", "KD": "kd"}
#: The one parameter type the table holds and accepts (MAV_PARAM_TYPE enum, = 9).
MAV_PARAM_TYPE_REAL32 = mav.MAV_PARAM_TYPE_REAL32

#: All parameter names, in index order.
NAMES: tuple[str, ...] = tuple(f"{a}_{g}" for a in AXES for g in GAINS)


def _bounds(field: str) -> tuple[float, float]:
    lo, hi = -math.inf, math.inf
    for m in AxisGains.model_fields[field].metadata:
        lo = getattr(m, "ge", None) if getattr(m, "ge", None) is not None else lo
        hi = getattr(m, "le", None) if getattr(m, "le", None) is not None else hi
    return float(lo), float(hi)


BOUNDS: dict[str, tuple[float, float]] = {n: _bounds(GAINS[n.rsplit("_", 1)[1]]) for n in NAMES}


def _locate(name: str) -> tuple[int, str]:
    axis, gain = name.rsplit("_", 1)
    return AXES.index(axis), GAINS[gain]


def get(params: ControlParams, name: str) -> float:
    dof, field = _locate(name)
    return float(getattr(params.gains[dof], field))


def set_value(params: ControlParams, name: str, value: float, param_type: int) -> tuple[ControlParams, str | None]:
    """Returns (params, None) on success or (unchanged params, reason) when refused."""
    if name not in BOUNDS:
        return params, f"param {name[:16]} unknown"
    if param_type != MAV_PARAM_TYPE_REAL32:
        return params, f"param {name} needs type REAL32"
    lo, hi = BOUNDS[name]
    if not math.isfinite(value) or not lo <= value <= hi:
        return params, f"param {name} outside [{lo:g}, {hi:g}]"
    dof, field = _locate(name)
    return params.with_gain(dof, **{field: float(value)}), None


def param_id(raw: bytes | str) -> str:
    """PARAM_*'s 16-character id as a name (NUL padding and spaces removed)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


def index_of(name: str) -> int:
    return NAMES.index(name)


assert len(AXES) == len(DOF_NAMES)
