"""Per-run metrics and pass/fail (pure: arrays in, numbers out).

Inputs are the true state once per feedback period (the plant's, not the noisy feedback).

- Step metrics: :func:`hexlink.core.metrics.step_metrics` on each of the mission's measured
  steps (2 % band), as ``hexlink demo`` prints them; a step window not fully flown (the flight
  ended early) gives NaN, which fails every threshold it feeds.
- Tilt: the angle between body z and the vertical, ``acos(1 − 2(qx² + qy²))``.
- Airborne window: from the first time the height reaches 90 % of the first airborne goto's
  height (after that goto) until the mission's landing goto (or its end).
- ``min_altitude_margin_m``: the smallest height above ground (−z) in the airborne window
  (0 when the vehicle never got there).
- Crash / fly-away, checked every period (the flight stops at the first):
  ``ground`` — ground contact (height ≤ 1 cm) inside the airborne window;
  ``attitude`` — tilt beyond ``[crash].attitude_limit_deg``;
  ``flyaway`` — horizontal position outside the fly-away box, or higher than its top.
"""

from __future__ import annotations

import math
import re

import numpy as np

from hexlink.core.frames import DOF_INDEX
from hexlink.core.metrics import step_metrics

GROUND_CONTACT_M = 0.01
#: the airborne window opens when the height first reaches this fraction of the first goto's
AIRBORNE_FRACTION = 0.9
TRANSLATION = ("x", "y", "z")


def slug(name: str) -> str:
    """A column-name form of a step's name: "z -1 m" → "z_m1_m", "roll +10°" → "roll_p10deg"."""
    s = re.sub(r"-(?=\d)", "m", name.lower().replace("+", "p").replace("°", "deg"))
    return re.sub(r"[^a-z0-9]+", "_", s).strip("_")


def tilt_deg(qw: float, qx: float, qy: float, qz: float) -> float:
    c = 1.0 - 2.0 * (qx * qx + qy * qy)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


class CrashMonitor:
    """Online crash / fly-away detection and the airborne window (see the module doc)."""

    def __init__(self, mission, crash) -> None:
        self.limit_deg = crash.attitude_limit_deg
        self.lo = crash.geofence_min_ned_m
        self.hi = crash.geofence_max_ned_m
        first = mission.first_airborne_goto()
        self.window_from_s = first.t_s if first is not None else math.inf
        self.window_height_m = -AIRBORNE_FRACTION * first.position_ned_m[2] if first is not None else math.inf
        self.landing_s = mission.landing_time_s()
        self.airborne_since: float | None = None
        self.min_height_m = math.inf
        self.max_tilt = 0.0
        self.crash = ""
        self.crash_t_s = math.nan

    def update(self, t_s: float, state) -> bool:
        """Feed one period's true state; True when the flight must stop (crash or fly-away)."""
        x, y, z = state[0], state[1], state[2]
        tilt = tilt_deg(*state[6:10])
        self.max_tilt = max(self.max_tilt, tilt)
        h = -z
        if self.airborne_since is None and t_s >= self.window_from_s and h >= self.window_height_m:
            self.airborne_since = t_s
        in_window = self.airborne_since is not None and t_s < self.landing_s
        if in_window and h < self.min_height_m:
            self.min_height_m = h
        kind = ""
        if tilt > self.limit_deg:
            kind = "attitude"
        elif in_window and h <= GROUND_CONTACT_M:
            kind = "ground"
        elif self.lo is not None and not (
            self.lo[0] <= x <= self.hi[0] and self.lo[1] <= y <= self.hi[1] and z >= self.lo[2]
        ):
            kind = "flyaway"
        if kind:
            self.crash, self.crash_t_s = kind, t_s
            return True
        return False

    @property
    def altitude_margin_m(self) -> float:
        return 0.0 if self.airborne_since is None else max(0.0, self.min_height_m)


def metric_columns(mission) -> tuple[str, ...]:
    """Metric column names, in table order, for this mission."""
    cols = []
    for s in mission.step:
        u = "m" if s.dof in TRANSLATION else "deg"
        k = slug(s.name)
        cols += [
            f"{k}_overshoot_pct",
            f"{k}_settling_s",
            f"{k}_final_error_{u}",
            f"{k}_coupling_m",
            f"{k}_coupling_deg",
        ]
    return tuple(cols) + SUMMARY_COLUMNS


SUMMARY_COLUMNS = (
    "max_overshoot_pct",
    "max_settling_s",
    "max_final_position_error_m",
    "max_final_attitude_error_deg",
    "max_coupling_m",
    "max_coupling_deg",
    "max_hold_error_m",
    "max_tilt_deg",
    "min_altitude_margin_m",
    "saturated_ticks",
    "failsafes",
    "ticks",
    "flown_s",
    "crash",
    "crash_t_s",
)

#: threshold field → (metric column, "max" | "min")
CHECKS = {
    "max_overshoot_pct": ("max_overshoot_pct", "max"),
    "max_settling_s": ("max_settling_s", "max"),
    "max_final_position_error_m": ("max_final_position_error_m", "max"),
    "max_final_attitude_error_deg": ("max_final_attitude_error_deg", "max"),
    "max_coupling_m": ("max_coupling_m", "max"),
    "max_coupling_deg": ("max_coupling_deg", "max"),
    "max_hold_error_m": ("max_hold_error_m", "max"),
    "max_tilt_deg": ("max_tilt_deg", "max"),
    "min_altitude_margin_m": ("min_altitude_margin_m", "min"),
    "max_saturated_ticks": ("saturated_ticks", "max"),
    "max_failsafes": ("failsafes", "max"),
}


def check_columns(thresholds) -> tuple[str, ...]:
    return tuple(f"pass_{name}" for name in CHECKS if getattr(thresholds, name) is not None) + ("pass_no_crash",)


def _nanmax(vals) -> float:
    vals = [v for v in vals]
    if not vals:
        return 0.0
    if any(math.isnan(v) for v in vals):
        return math.nan
    return max(vals)


def evaluate(
    mission,
    t: np.ndarray,
    pose: np.ndarray,
    sp: np.ndarray,
    monitor: CrashMonitor,
    saturated_ticks: int,
    failsafes: int,
    ticks: int,
    flown_s: float,
) -> dict:
    """All metric columns of one run (see :func:`metric_columns`)."""
    out: dict = {}
    over, settle, fpos, fatt, cm, cd = [], [], [], [], [], []
    end = t[-1] if len(t) else -math.inf
    for s in mission.step:
        k = slug(s.name)
        u = "m" if s.dof in TRANSLATION else "deg"
        if end < s.t_end_s - 1e-3 * 5:  # window not fully flown
            vals = (math.nan,) * 5
        else:
            sel = (t >= s.t_start_s - 1e-9) & (t < s.t_end_s)
            before = np.nonzero(t < s.t_start_s - 1e-9)[0]
            dof = DOF_INDEX[s.dof]
            start = float(sp[before[-1], dof]) if len(before) else 0.0
            m = step_metrics(t[sel], pose[sel], sp[sel], dof, s.t_start_s, start)
            kk = 1.0 if u == "m" else 180.0 / math.pi
            ct = max((v for d, v in m.coupling.items() if d in TRANSLATION), default=0.0)
            cr = max((v for d, v in m.coupling.items() if d not in TRANSLATION), default=0.0)
            vals = (100.0 * m.overshoot, m.settling_s, abs(m.final_error) * kk, ct, math.degrees(cr))
        for name, v in zip(("overshoot_pct", "settling_s", f"final_error_{u}", "coupling_m", "coupling_deg"), vals):
            out[f"{k}_{name}"] = float(v)
        over.append(vals[0])
        settle.append(vals[1])
        (fpos if u == "m" else fatt).append(vals[2])
        cm.append(vals[3])
        cd.append(vals[4])
    hold = []
    for h in mission.hold:
        if end < h.t_end_s - 5e-3:
            hold.append(math.nan)
            continue
        sel = (t >= h.t_start_s) & (t < h.t_end_s)
        hold.append(
            float(np.max(np.linalg.norm(pose[sel, 0:3] - np.asarray(h.position_ned_m), axis=1)))
            if sel.any()
            else math.nan
        )
    out.update(
        max_overshoot_pct=_nanmax(over),
        max_settling_s=_nanmax(settle),
        max_final_position_error_m=_nanmax(fpos),
        max_final_attitude_error_deg=_nanmax(fatt),
        max_coupling_m=_nanmax(cm),
        max_coupling_deg=_nanmax(cd),
        max_hold_error_m=_nanmax(hold),
        max_tilt_deg=float(monitor.max_tilt),
        min_altitude_margin_m=float(monitor.altitude_margin_m),
        saturated_ticks=int(saturated_ticks),
        failsafes=int(failsafes),
        ticks=int(ticks),
        flown_s=float(flown_s),
        crash=monitor.crash,
        crash_t_s=float(monitor.crash_t_s),
    )
    return out


def judge(metrics: dict, thresholds) -> dict[str, bool]:
    """pass_<threshold> per set threshold, pass_no_crash, and pass (all of them). NaN fails."""
    out = {}
    for name, (col, sense) in CHECKS.items():
        limit = getattr(thresholds, name)
        if limit is None:
            continue
        v = metrics[col]
        ok = (v <= limit) if sense == "max" else (v >= limit)  # NaN compares False: fails
        out[f"pass_{name}"] = bool(ok)
    out["pass_no_crash"] = metrics["crash"] == ""
    out["pass"] = all(out.values())
    return out
