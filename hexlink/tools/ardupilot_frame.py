"""ArduPilot's 6DoF scripting frame (FRAME_CLASS 16) from hexlink's geometry: a Lua frame script.

When hexlink's daemon or its link dies in flight, ArduPilot's own controllers can land the
vehicle — if ArduPilot's mixer knows the airframe. Its 6DoF scripting frame takes, per motor,
``Motors_6DoF:add_motor(motor_num, roll, pitch, yaw, throttle, forward, right, reversible,
testing_order)`` and ``Motors_6DoF:init(expected_num_motors)`` (ArduPilot
``AP_MotorsMatrix_6DoF_Scripting``, bindings in ``libraries/AP_Scripting/docs/docs.lua``).

How ArduPilot uses the factors (``AP_MotorsMatrix_6DoF_Scripting::output_armed_stabilizing``):
motor i's thrust demand (fraction of full thrust, clipped to [−1, 1]; a non-reversible motor
to [0, 1]) is ``Σ_axis demand_axis · factor_i,axis`` — throttle (0..1, up) on the throttle
factors (rotated by the roll/pitch offsets onto forward/right), then roll/pitch/yaw (±1,
scaled back together to fit), then forward/right (±1, times throttle). The factors are thus the
*mixer*: motor thrusts per unit demand on each axis, not the effectiveness. Signs follow
ArduPilot's body axes (FRD): roll + = right side down (moment about +x), pitch + = nose up
(about +y), yaw + = nose right (about +z), throttle + = up (−z), forward = +x, right = +y.
The 6DoF frame does not normalise what it is given, so this module does what
``AP_MotorsMatrix::normalise_rpy_factors`` does for the standard frames: roll, pitch and yaw
factors scaled per axis to a largest magnitude of 0.5 (what ArduPilot's default attitude gains
are tuned for), throttle, forward and right to a largest magnitude of 1.

From hexlink's effectiveness matrix B (:func:`hexlink.core.geometry.effectiveness_matrix`,
force and moment per Ω², rows x, y, z, pitch, roll, yaw; thrust ∝ Ω², so per unit thrust up to
a common scale): A = ArduPilot-ordered, ArduPilot-signed rows of B (roll = B_roll,
pitch = B_pitch, yaw = B_yaw, throttle = −B_z, forward = B_x, right = B_y); the mixer is
pinv(A) (6 motors × 6 axes), so a demand on one axis moves only that axis. When A's rows are
orthogonal — any symmetric hexagon, both bundled airframes — pinv(A) column j is A's row j
divided by its squared norm, i.e. after the per-axis scaling *each factor column is B's row*
(the rotors' own contributions), as ArduPilot's hand-written frames are.

Pure: numbers in, text out; :func:`run_export` is the CLI shell.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hexlink.errors import GeometryError

if TYPE_CHECKING:  # pragma: no cover
    from hexlink.config import Config

#: ArduPilot's factor order in add_motor
AXES: tuple[str, ...] = ("roll", "pitch", "yaw", "throttle", "forward", "right")
#: largest |factor| per axis after scaling (roll, pitch, yaw as normalise_rpy_factors; the rest 1)
AXIS_MAX: tuple[float, ...] = (0.5, 0.5, 0.5, 1.0, 1.0, 1.0)
FRAME_CLASS_6DOF_SCRIPTING = 16
#: SERVOn_FUNCTION of Motor1 (Motor k is 32 + k)
MOTOR1_FUNCTION = 33


@dataclass(frozen=True)
class MotorFactors:
    """One ``Motors_6DoF:add_motor`` call (motor_num 0-based: Motor1 = 0 = rotor 1)."""

    motor_num: int
    roll: float
    pitch: float
    yaw: float
    throttle: float
    forward: float
    right: float
    reversible: bool
    testing_order: int

    def values(self) -> tuple[float, ...]:
        return (self.roll, self.pitch, self.yaw, self.throttle, self.forward, self.right)


def ardupilot_rows(B: np.ndarray) -> np.ndarray:
    """A (6 × n): B's rows in ArduPilot's order and signs — roll, pitch, yaw (moments about
    body x, y, z), throttle (force up = −z), forward (+x), right (+y)."""
    B = np.asarray(B, dtype=float)
    return np.array([B[4], B[3], B[5], -B[2], B[0], B[1]])


def mixer_factors(B: np.ndarray) -> np.ndarray:
    """The mixer (n motors × 6 axes, ArduPilot order): pinv(A), each axis scaled to AXIS_MAX.

    GeometryError when the rotors cannot act on all six axes independently (a 6DoF frame needs
    them to).
    """
    A = ardupilot_rows(B)
    if A.shape[1] < 6 or np.linalg.matrix_rank(A, tol=1e-9 * float(np.max(np.abs(A)))) < 6:
        raise GeometryError("vehicle.rotors", "the rotors do not span all six axes: no 6DoF mixer for ArduPilot")
    P = np.linalg.pinv(A)
    peak = np.max(np.abs(P), axis=0)
    return P / peak * np.array(AXIS_MAX)


def frame_motors(B: np.ndarray) -> list[MotorFactors]:
    """One :class:`MotorFactors` per rotor (non-reversible: fixed-pitch rotors only push)."""
    F = mixer_factors(B)
    return [
        MotorFactors(i, *(float(v) for v in F[i]), reversible=False, testing_order=i + 1) for i in range(F.shape[0])
    ]


def _num(v: float) -> str:
    s = f"{v:.6f}"
    return "0.000000" if s == "-0.000000" else s


def render_lua(motors: list[MotorFactors], *, source: str, frame_name: str, lateral_thrust: bool = False) -> str:
    """The frame script. ``lateral_thrust``: let ArduPilot's attitude controller use the
    forward/right factors for horizontal moves (default off: it tilts like a copter, and the
    forward/right factors only keep the throttle vector up)."""
    n = len(motors)
    lines = [
        (
            f"-- ArduPilot 6DoF scripting frame (FRAME_CLASS {FRAME_CLASS_6DOF_SCRIPTING}) "
            f"for the hexlink airframe {frame_name}."
        ),
        f"-- Generated by `hexlink export ardupilot-frame --config {source}`: regenerate it after any change",
        "-- to [vehicle]; do not edit by hand.",
        "--",
        "-- Needs SCR_ENABLE 1 and FRAME_CLASS 16 (both take effect after a reboot); this file in scripts/.",
        f"-- Motor k is SERVOn_FUNCTION {MOTOR1_FUNCTION - 1} + k and is hexlink's rotor k (motor_num k - 1).",
        "-- Factors (ArduPilot body axes, FRD): roll + right side down, pitch + nose up, yaw + nose right,",
        "-- throttle + up, forward + x, right + y. Mixer = pinv of the effectiveness in those axes,",
        "-- roll/pitch/yaw scaled to |max| 0.5, throttle/forward/right to |max| 1.",
        "--",
        "--                   motor   roll       pitch      yaw        throttle   forward    right    reversible order",
    ]
    for m in motors:
        vals = ", ".join(f"{_num(v):>9}" for v in m.values())
        lines.append(
            f"Motors_6DoF:add_motor({m.motor_num}, {vals}, {'true' if m.reversible else 'false'}, {m.testing_order})"
        )
    lines += [
        "",
        f"assert(Motors_6DoF:init({n}), 'hexlink frame: Motors_6DoF did not accept {n} motors (FRAME_CLASS 16?)')",
        f"attitude_control:set_forward_enable({'true' if lateral_thrust else 'false'})",
        f"attitude_control:set_lateral_enable({'true' if lateral_thrust else 'false'})",
        f'motors:set_frame_string("hexlink {_lua_string(frame_name)}")',
        "",
    ]
    return "\n".join(lines)


def motor_params(cfg: Config, B: np.ndarray | None = None) -> dict[str, float]:
    """ArduPilot's motor parameters that make its thrust model hexlink's, for the 6DoF frame.

    hexlink's rotor: thrust = k1·Ω², Ω = u·Ω_max with u the PWM fraction (MOT_PWM_MIN..MAX),
    so thrust fraction = u². ArduPilot (AP_Motors_Thrust_Linearization): u = MOT_SPIN_MIN +
    (MOT_SPIN_MAX − MOT_SPIN_MIN)·c(t) with c the thrust curve of MOT_THST_EXPO and the
    battery scaling (off with MOT_BAT_VOLT_MAX 0): with expo 1, c(t) = √t, and with SPIN_MAX 1
    u = s + (1 − s)·√t, s = MOT_SPIN_MIN = Ω_min/Ω_max (ArduPilot never commands below hexlink's
    idle). MOT_THST_HOVER is then the throttle t at which the mixer's throttle factors f_i give
    Σ k1·Ω_max²·(s + (1 − s)·√(t·f_i))²·(−n_z,i) = m·g — the feed-forward ArduPilot's controller
    starts from when it takes over (with copter.parm's 0.39 and expo 0.65 the first take-over in
    a 2 m hover dropped 0.93 m before ArduPilot's integrator caught up; measured in SITL).
    """
    from hexlink.core.frames import GRAVITY_M_S2
    from hexlink.core.geometry import effectiveness_matrix

    v = cfg.vehicle
    if B is None:
        B = effectiveness_matrix(v)
    f = mixer_factors(B)[:, 3]  # throttle factors, largest 1
    s = float(v.omega_min_rad_s / v.omega_max_rad_s)
    up = -np.asarray(B)[2] * v.omega_max_rad_s**2  # N of upward force per rotor at Ω_max (B is per Ω²)

    def lift(t: float) -> float:
        u = s + (1.0 - s) * np.sqrt(np.clip(t * f, 0.0, 1.0))
        return float(np.sum(up * u * u))

    weight = v.mass_kg * GRAVITY_M_S2
    if lift(1.0) <= weight:
        raise GeometryError("vehicle", "full throttle does not lift the vehicle: no MOT_THST_HOVER")
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if lift(mid) < weight else (lo, mid)
    return {
        "MOT_THST_EXPO": 1.0,
        "MOT_SPIN_MIN": round(s, 4),
        "MOT_SPIN_MAX": 1.0,
        "MOT_BAT_VOLT_MAX": 0.0,
        "MOT_THST_HOVER": round(0.5 * (lo + hi), 4),
        # no hover learning: while hexlink flies ArduPilot's throttle does not act, and it
        # would learn its own output (measured: 0.27 → 0.60 in 6 s with its integrator at its limit)
        "MOT_HOVER_LEARN": 0.0,
    }


def _lua_string(s: str) -> str:
    return "".join(c if c.isalnum() or c in " ._-+" else "_" for c in s)[:40]


def export_frame(cfg: Config, *, source: str, frame_name: str | None = None, lateral_thrust: bool = False) -> str:
    """The Lua frame script for ``cfg.vehicle``."""
    from hexlink.core.geometry import effectiveness_matrix

    B = effectiveness_matrix(cfg.vehicle)
    name = frame_name if frame_name is not None else Path(source).stem
    text = render_lua(frame_motors(B), source=source, frame_name=name, lateral_thrust=lateral_thrust)
    params = motor_params(cfg, B)
    head = [
        "-- ArduPilot parameters for this frame (its thrust model = hexlink's; see docs/autopilots.md):",
        *(f"--   {k} {v:g}" for k, v in params.items()),
    ]
    first, rest = text.split("\n", 1)
    return "\n".join([first, *head, rest])


def run_export(args: argparse.Namespace) -> int:
    """CLI: 0 written, 2 bad config (raised as ConfigError for the caller's one line), 1 cannot write."""
    from hexlink.config import load_config
    from hexlink.errors import ConfigError

    cfg = load_config(args.config)
    try:
        text = export_frame(cfg, source=args.config, lateral_thrust=args.lateral_thrust)
    except GeometryError as exc:
        raise ConfigError(args.config, exc.field, exc.problem) from None
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            print(f"hexlink: {args.out}: cannot write: {exc.strerror or exc}", file=sys.stderr)
            return 1
    else:
        sys.stdout.write(text)
    return 0
