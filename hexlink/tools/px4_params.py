"""PX4's control-allocator parameters from hexlink's geometry: ``hexlink export px4-params``.

When the daemon dies (or its link), PX4 leaves OFFBOARD after ``COM_OF_LOSS_T`` and flies the
vehicle with its own controllers and its own control allocator. That allocator knows the
airframe only through its ``CA_*`` parameters; this module writes them from ``[vehicle]``.

PX4's model (``ActuatorEffectivenessRotors::computeEffectivenessMatrix``, PX4-Autopilot main):
rotor i at ``p_i`` = (``CA_ROTORi_PX``, ``_PY``, ``_PZ``) m, body FRD from the centre of gravity,
thrust direction ``a_i`` = (``_AX``, ``_AY``, ``_AZ``) (normalised by PX4), thrust coefficient
``CT_i`` and moment ratio ``KM_i``::

    thrust = CT · a            moment = CT · (p × a) − CT · KM · a

per unit of the rotor's normalised thrust command (PX4's module.yaml: "Thrust = CT · u²" with u
the output signal; ``KM`` "positive for a rotor with CCW rotation", torque = KM · thrust).
hexlink's (:mod:`hexlink.core.geometry`, per Ω², spin s = +1 for ccw seen from above)::

    force = k1 · n             moment = k1 · (p × n) − s · k2 · n

so with ``u = Ω / Ω_max`` (what the daemon's ActuatorMotors carries and what hexlink-sitl's PX4
face turns back into rotor speed: ``Ω_cmd = u · Ω_max``) and thrust ``k1 Ω² = k1 Ω_max² u²``:

    CT = k1 · Ω_max²  (N, thrust at full command)      KM = s · k2 / k1  (m)
    PX4's matrix per u² = Ω_max² · hexlink's B (rows reordered: PX4 has Mx, My, Mz, Fx, Fy, Fz)

``THR_MDL_FAC`` is written 0, not the physically right 1. PX4 applies its thrust model in the
output driver to *every* ``actuator_motors`` sample, the companion's direct-actuator ones
included (``control`` is "normalised thrust" in ``ActuatorMotors.msg``): with 1 the motors
would get √(Ω/Ω_max) instead of hexlink's Ω/Ω_max. With 0 hexlink's commands reach the ESCs
unchanged, and PX4's own modes see thrust linear in the command: at hover its slope is off by
2·u_hover (≈ 1.16 for patent-hex), a loop-gain error PX4's closed loop and hover-thrust
estimator absorb — measured by flying PX4's failsafe in tests/e2e/test_px4_chain.py.
``MPC_THR_HOVER`` is the collective command of level hover in those units (the mean of
Ω_hover,i / Ω_max), what PX4's position controller starts from and what its land detector
compares the daemon's published thrust with (see :func:`hexlink.service.px4.backend.collective_thrust`).

Failsafe parameters (:data:`FAILSAFE`) are policy, written unless ``--no-failsafe``: offboard loss
→ Land, after PX4's default 1 s.

Pure: numbers in, text out; :func:`run_export` is the CLI shell.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hexlink.errors import GeometryError

if TYPE_CHECKING:  # pragma: no cover
    from hexlink.config import Config

#: MAV_PARAM_TYPE of a QGroundControl parameter file's last column
PARAM_INT32, PARAM_REAL32 = 6, 9
#: PWM_MAIN_FUNCn of Motor 1 (Motor k is 100 + k)
MOTOR1_FUNCTION = 101
#: CA_AIRFRAME 0: Multirotor (configurable rotor axes)
CA_AIRFRAME_MULTIROTOR = 0
FORMATS = ("params", "shell", "env")


@dataclass(frozen=True)
class Param:
    name: str
    value: float | int
    why: str = ""

    @property
    def is_int(self) -> bool:
        return isinstance(self.value, int)

    def text(self) -> str:
        if self.is_int:
            return str(self.value)
        v = 0.0 if abs(self.value) < 1e-9 else self.value  # cos/sin leftovers such as 3.7e-17
        return f"{v:.7g}"


#: offboard loss → Land (PX4's default 0 "Position mode" needs a pilot; without one it falls
#: back to Return, which climbs first); COM_OF_LOSS_T is PX4's default, written to be explicit
FAILSAFE: tuple[Param, ...] = (
    Param("COM_OF_LOSS_T", 1.0, "offboard signal lost after this long without OffboardControlMode (s)"),
    Param("COM_OBL_RC_ACT", 4, "offboard loss: Land (4)"),
)


def px4_rotor_rows(vehicle) -> list[dict[str, float]]:
    """Per rotor: PX, PY, PZ, AX, AY, AZ, CT, KM (PX4's units; see the module doc)."""
    from hexlink.core.geometry import rotor_arrays

    pos, axis, spin = rotor_arrays(vehicle)
    k1, k2, wmax = vehicle.thrust_coeff, vehicle.drag_coeff, vehicle.omega_max_rad_s
    if not (k1 > 0 and wmax > 0):
        raise GeometryError("vehicle.thrust_coeff", "thrust coefficient and omega_max must be positive for PX4's CT")
    ct = k1 * wmax**2
    rows = []
    for p, a, s in zip(pos, axis, spin):
        rows.append(
            {
                "PX": float(p[0]),
                "PY": float(p[1]),
                "PZ": float(p[2]),
                "AX": float(a[0]),
                "AY": float(a[1]),
                "AZ": float(a[2]),
                "CT": float(ct),
                "KM": float(s * k2 / k1),
            }
        )
    return rows


def hover_command(vehicle) -> float:
    """Mean of Ω_hover,i / Ω_max over the rotors in level hover (PX4's MPC_THR_HOVER with THR_MDL_FAC 0)."""
    from hexlink.core.geometry import effectiveness_matrix, hover_omega2, hover_wrench_at_tilt

    w2 = hover_omega2(effectiveness_matrix(vehicle), hover_wrench_at_tilt(vehicle.mass_kg))
    if np.any(w2 <= 0) or np.any(w2 > vehicle.omega_max_rad_s**2 * (1 + 1e-9)):
        raise GeometryError(
            "vehicle", "level hover needs a rotor speed outside (0, omega_max]: no hover thrust for PX4"
        )
    return float(np.mean(np.sqrt(w2)) / vehicle.omega_max_rad_s)


def airframe_params(cfg: Config) -> list[Param]:
    """The airframe's parameters, in the order they are written."""
    v = cfg.vehicle
    rows = px4_rotor_rows(v)
    out = [
        Param("CA_AIRFRAME", CA_AIRFRAME_MULTIROTOR, "Multirotor: rotor axes from CA_ROTORn_A*"),
        Param("CA_ROTOR_COUNT", len(rows), "hexlink's rotors 1..n are PX4's rotors 0..n-1"),
        Param("CA_R_REV", 0, "no reversible motor"),
    ]
    for i, r in enumerate(rows):
        for key in ("PX", "PY", "PZ", "AX", "AY", "AZ", "CT", "KM"):
            out.append(Param(f"CA_ROTOR{i}_{key}", r[key]))
    for i in range(len(rows)):
        out.append(
            Param(
                f"PWM_MAIN_FUNC{i + 1}", MOTOR1_FUNCTION + i, f"output {i + 1} = Motor {i + 1} = hexlink rotor {i + 1}"
            )
        )
    out.append(Param("THR_MDL_FAC", 0.0, "ActuatorMotors reach the ESCs unchanged (see the module doc)"))
    out.append(Param("MPC_THR_HOVER", round(hover_command(v), 4), "collective command of level hover"))
    return out


def export_params(cfg: Config, *, failsafe: bool = True) -> list[Param]:
    return airframe_params(cfg) + (list(FAILSAFE) if failsafe else [])


def render(params: list[Param], fmt: str, *, source: str, system_id: int = 1) -> str:
    """``params``: a QGroundControl parameter file (Parameters → Tools → Load from file);
    ``shell``: ``param set`` lines (an airframe file, ``etc/extras.txt``, the PX4 console);
    ``env``: ``PX4_PARAM_NAME=value`` lines (PX4 SITL's start-up script sets them)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    head = [
        f"PX4 parameters for the hexlink airframe {source}.",
        f"Generated by `hexlink export px4-params --config {source}`: regenerate after any change to [vehicle].",
        "PX4 FRD body axes; rotor n is hexlink's rotor n+1. Then reboot PX4 (CA_ROTOR_COUNT, PWM functions).",
    ]
    if fmt == "params":
        lines = ["# " + h for h in head] + ["# Vehicle-Id Component-Id Name Value Type"]
        lines += [f"{system_id}\t1\t{p.name}\t{p.text()}\t{PARAM_INT32 if p.is_int else PARAM_REAL32}" for p in params]
    elif fmt == "shell":
        lines = ["# " + h for h in head]
        lines += [f"param set {p.name} {p.text()}" + (f"  # {p.why}" if p.why else "") for p in params]
    else:
        lines = ["# " + h for h in head] + [f"PX4_PARAM_{p.name}={p.text()}" for p in params]
    return "\n".join(lines) + "\n"


def parse_params_file(text: str) -> dict[str, float]:
    """Name → value from :func:`render`'s ``params`` format (tests, and a reader's check)."""
    out: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        cols = line.split("\t")
        if len(cols) != 5:
            raise ValueError(f"line {n}: expected 5 tab-separated columns, got {len(cols)}")
        value = float(cols[3])
        if not math.isfinite(value):
            raise ValueError(f"line {n}: {cols[2]} is not finite")
        out[cols[2]] = value
    return out


def run_export(args: argparse.Namespace) -> int:
    """CLI: 0 written, 2 bad config (raised as ConfigError for the caller's one line), 1 cannot write."""
    from hexlink.config import load_config
    from hexlink.errors import ConfigError

    cfg = load_config(args.config)
    try:
        text = render(
            export_params(cfg, failsafe=not args.no_failsafe), args.format, source=args.config, system_id=args.system_id
        )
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
