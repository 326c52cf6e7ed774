"""``hexlink inspect``: the frame report (B, M_rel, M_co, Map, ξ̂_j, hover and margins).

All numbers come from :mod:`hexlink.core.geometry` and :func:`hexlink.decoupler.build_decoupler`;
this module only formats them (text or one JSON object) and writes to ``out``.

Angles: ``max_hover_pitch_deg`` / ``max_hover_roll_deg`` are the largest static tilt that can
be held in *both* directions (the smaller of the two); the per-direction values are in
``hover_pitch_deg`` / ``hover_roll_deg``. Authority at hover: the largest force (N) along ±x,
±y and moment (N·m) about ±yaw available while the rest of the hover wrench is held.
``control_limits``: the controllers' reference accelerations, jerks, speeds and tilt limits,
each with ``"source": "derived"`` (from the numbers above × the margins) or ``"given"``.
"""

from __future__ import annotations

import json
import math
from typing import IO, Any

import numpy as np

from hexlink.core import geometry
from hexlink.core.decoupler import build_decoupler
from hexlink.core.frames import DOF_NAMES, GRAVITY_M_S2

#: Yaw authority below this fraction of the smaller pitch/roll authority is reported as weak.
WEAK_YAW_FRACTION = 0.25
#: Lateral force at hover below this fraction of m·g is reported as little margin.
LATERAL_MARGIN_FRACTION = 0.10


def tuning_warnings(
    cfg: Any, lateral: dict[str, float], yaw: dict[str, float], angles: dict[str, dict[str, float]]
) -> list[str]:
    """Where a value ``[control]`` gives asks more than the airframe gives at hover.

    Not errors (the saturation policy absorbs them), but a reference that asks for more than
    the rotors give spends its steps saturated: drop the value (it is then derived) or lower it
    to what is reported. Derived values are inside the airframe by construction.
    """
    out = []
    c, v = cfg.control, cfg.vehicle
    for axis in ("x", "y"):
        acc = getattr(c, axis).ref_accel_limit
        if acc is None:
            continue
        pos, neg = acc if isinstance(acc, tuple) else (acc, acc)
        for sign, asked in (("+", pos), ("-", neg)):
            avail = lateral[f"{sign}{axis}"] / v.mass_kg
            if asked > avail:
                out.append(
                    f"control.{axis}.ref_accel_limit {asked:g} m/s² exceeds the {avail:.3g} m/s² "
                    f"the rotors give along {sign}{axis} at hover"
                )
    acc = c.yaw.ref_accel_limit
    if acc is not None:
        avail = min(yaw.values()) / v.inertia_kg_m2[2]
        if max(acc if isinstance(acc, tuple) else (acc,)) > avail:
            out.append(
                f"control.yaw.ref_accel_limit {acc} rad/s² exceeds the {avail:.3g} rad/s² the rotors give at hover"
            )
    for key, (ax, sign) in {
        "tilt_nose_up_deg": ("pitch", "positive"),
        "tilt_nose_down_deg": ("pitch", "negative"),
        "tilt_roll_right_deg": ("roll", "positive"),
        "tilt_roll_left_deg": ("roll", "negative"),
    }.items():
        given = getattr(c, key)
        if given is not None and given > angles[ax][sign]:
            out.append(
                f"control.{key} {given:g}° accepts tilts the airframe cannot hold in static hover "
                f"(it holds {angles[ax][sign]:.3g}°)"
            )
    return out


#: Efficiency of one rotor in the weak-rotor check (a rotor giving 70 % of its thrust and torque).
WEAK_ROTOR_EFFICIENCY = 0.7


def weak_rotor_hover(model: Any, mass_kg: float, efficiency: float) -> list[dict[str, Any]]:
    """Per rotor: can the vehicle still hover level with that rotor at ``efficiency``, and at
    which largest rotor speed (rad/s)? (Map with that rotor's column scaled; static check only —
    the decoupler does not know the fault, the integrators must find it.)"""
    out = []
    u = geometry.hover_wrench_at_tilt(mass_kg)
    for i in range(model.Map.shape[1]):
        M = np.array(model.Map, dtype=float)
        M[:, i] *= efficiency
        w2 = np.linalg.solve(M, u)
        out.append(
            {
                "rotor": i + 1,
                "efficiency": efficiency,
                "feasible": geometry.in_box(w2, model.omega2_min, model.omega2_max),
                "largest_omega_rad_s": float(np.sqrt(max(float(np.max(w2)), 0.0))),
            }
        )
    return out


def limits_report(cfg: Any, model: Any) -> dict[str, Any]:
    """The controllers' limits as ``hexlink.config.build.control_limits`` resolves them: per
    DOF accel_pos / accel_neg / jerk / velocity and per tilt direction, value and source."""
    from hexlink.config.build import control_limits

    lim = control_limits(cfg, model)
    d = lim.as_dict()
    for name in DOF_NAMES:  # JSON has no infinity: an unlimited velocity is null
        if not math.isfinite(d[name]["velocity"]["value"]):
            d[name]["velocity"]["value"] = None
    d["accel_margin"] = cfg.control.accel_margin
    d["tilt_margin"] = cfg.control.tilt_margin
    d["jerk_time_constants"] = cfg.control.jerk_time_constants
    return d


def frame_report(cfg: Any) -> dict[str, Any]:
    """The report as a JSON-ready dict (see module doc for the keys)."""
    v = cfg.vehicle
    model = build_decoupler(v, cfg.decoupler)
    Map = model.Map
    lo, hi = model.omega2_min, model.omega2_max
    ranks = [int(np.linalg.matrix_rank(R)) for R in model.reduced]
    angles = {
        ax: {
            "positive": geometry.max_static_hover_angle(Map, v.mass_kg, lo, hi, ax, +1.0),
            "negative": geometry.max_static_hover_angle(Map, v.mass_kg, lo, hi, ax, -1.0),
        }
        for ax in ("pitch", "roll")
    }
    auth = geometry.hover_authority(Map, model.omega2_hover, lo, hi)
    per_dof = {name: {"plus": float(auth.plus[j]), "minus": float(auth.minus[j])} for j, name in enumerate(DOF_NAMES)}
    lateral = {
        "+x": float(auth.plus[0]),
        "-x": float(auth.minus[0]),
        "+y": float(auth.plus[1]),
        "-y": float(auth.minus[1]),
    }
    yaw = {"+yaw": float(auth.plus[5]), "-yaw": float(auth.minus[5])}

    warnings = list(model.warnings)
    mg = v.mass_kg * GRAVITY_M_S2
    lat_min = min(lateral.values())
    if lat_min < LATERAL_MARGIN_FRACTION * mg:
        warnings.append(
            f"little lateral margin at hover: {lat_min:.3g} N < {LATERAL_MARGIN_FRACTION:.0%} of m·g ({mg:.3g} N)"
        )
    tilt_auth = min(auth.plus[3], auth.minus[3], auth.plus[4], auth.minus[4])
    yaw_min = min(yaw.values())
    if yaw_min < WEAK_YAW_FRACTION * tilt_auth:
        warnings.append(
            f"weak yaw: {yaw_min:.3g} N·m at hover < {WEAK_YAW_FRACTION:.0%} of the pitch/roll authority "
            f"({tilt_auth:.3g} N·m); yaw comes mostly from rotor drag"
        )
    for ax in ("pitch", "roll"):
        a = min(angles[ax].values())
        if a < 5.0:
            warnings.append(f"static hover {ax} limited to {a:.2f}° (the vehicle cannot hold a tilted hover)")
    warnings += tuning_warnings(cfg, lateral, yaw, angles)

    return {
        "vehicle": v.explicit(),
        "source": cfg.decoupler.source,
        "saturation": model.policy,
        "B": model.B.tolist(),
        "M_rel": model.M_rel.tolist(),
        "M_co": model.M_co.tolist(),
        "Map": Map.tolist(),
        "rank_reduced": ranks,
        "xi": model.xi_hat.tolist(),
        "a_dot_xi": model.a_dot_xi.tolist(),
        "cond": float(np.linalg.cond(Map)),
        "cond_B": float(np.linalg.cond(model.B)),
        "hover_omega_rad_s": np.sqrt(model.omega2_hover).tolist(),
        "hover_throttle": (np.sqrt(model.omega2_hover) / math.sqrt(hi)).tolist(),
        "max_hover_pitch_deg": min(angles["pitch"].values()),
        "max_hover_roll_deg": min(angles["roll"].values()),
        "hover_pitch_deg": angles["pitch"],
        "hover_roll_deg": angles["roll"],
        "lateral_force_at_hover_n": lateral,
        "yaw_moment_at_hover_n_m": yaw,
        "authority_at_hover": per_dof,
        "warnings": warnings,
        "control_limits": limits_report(cfg, model),
        "hover_with_weak_rotor": weak_rotor_hover(model, v.mass_kg, WEAK_ROTOR_EFFICIENCY),
    }


def _mat(name: str, M: np.ndarray, fmt: str) -> list[str]:
    lines = [f"{name}  (rows x y z pitch roll yaw; columns rotors 1..6)"]
    for j, row in enumerate(np.atleast_2d(M)):
        lines.append(f"  {DOF_NAMES[j]:>5} " + " ".join(format(x, fmt) for x in row))
    return lines


def format_text(r: dict[str, Any]) -> str:
    """Human-readable rendering of :func:`frame_report`."""
    v = r["vehicle"]
    L = [
        f"vehicle: mass {v['mass_kg']} kg, k1 {v['thrust_coeff']:g}, k2 {v['drag_coeff']:g}, "
        f"Ω {v['omega_min_rad_s']}…{v['omega_max_rad_s']} rad/s; M_rel/M_co {r['source']}; "
        f"saturation {r['saturation']}",
    ]
    for i, rot in enumerate(v["rotors"], 1):
        p, n = rot["position_m"], rot["thrust_axis"]
        L.append(
            f"  rotor {i}: p = ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m, "
            f"n = ({n[0]:+.4f}, {n[1]:+.4f}, {n[2]:+.4f}), {rot['spin']}"
        )
    L += _mat("B [N or N·m per (rad/s)²]", np.array(r["B"]), "+.4e")
    L += _mat("M_rel", np.array(r["M_rel"]), "+.4f")
    L.append("M_co = diag(" + ", ".join(f"{x:.4e}" for x in np.diag(np.array(r["M_co"]))) + ")")
    L += _mat("Map = M_co·M_rel", np.array(r["Map"]), "+.4e")
    L.append("per DOF j: rank Map'_j, ξ̂_j, a_j·ξ̂_j")
    for j, name in enumerate(DOF_NAMES):
        xi = " ".join(f"{x:+.4f}" for x in r["xi"][j])
        L.append(f"  {name:>5}: rank {r['rank_reduced'][j]}  ξ̂ = [{xi}]  a·ξ̂ = {r['a_dot_xi'][j]:.4e}")
    L.append(f"condition number of Map: {r['cond']:.2f}")
    L.append("hover rotor speeds [rad/s]: " + ", ".join(f"{w:.1f}" for w in r["hover_omega_rad_s"]))
    hp, hr = r["hover_pitch_deg"], r["hover_roll_deg"]
    L.append(
        f"max static hover pitch: {r['max_hover_pitch_deg']:.2f}° "
        f"(nose up {hp['positive']:.2f}°, down {hp['negative']:.2f}°)"
    )
    L.append(
        f"max static hover roll:  {r['max_hover_roll_deg']:.2f}° "
        f"(right down {hr['positive']:.2f}°, left down {hr['negative']:.2f}°)"
    )
    lat = r["lateral_force_at_hover_n"]
    L.append("lateral force at hover [N]: " + ", ".join(f"{k} {x:.3f}" for k, x in lat.items()))
    yaw = r["yaw_moment_at_hover_n_m"]
    L.append("yaw moment at hover [N·m]: " + ", ".join(f"{k} {x:.4f}" for k, x in yaw.items()))
    cl = r.get("control_limits")
    if cl:
        L.append(
            f"controller limits (accel_margin {cl['accel_margin']:g}, tilt_margin {cl['tilt_margin']:g}, "
            f"jerk in {cl['jerk_time_constants']:g} motor time constants; z + is down):"
        )
        for name in DOF_NAMES:
            unit = "m" if name in ("x", "y", "z") else "rad"
            e = cl[name]
            vel = e["velocity"]["value"]
            L.append(
                f"  {name:>5}: accel +{e['accel_pos']['value']:.3g} ({e['accel_pos']['source']}) "
                f"−{e['accel_neg']['value']:.3g} ({e['accel_neg']['source']}) {unit}/s², "
                f"jerk {e['jerk']['value']:.4g} {unit}/s³ ({e['jerk']['source']}), "
                f"speed {'none' if vel is None else format(vel, '.3g') + ' ' + unit + '/s'} ({e['velocity']['source']})"
            )
        t = cl["tilt_deg"]
        L.append(
            "  tilt: "
            + ", ".join(
                f"{d.replace('_', ' ')} {t[d]['value']:.2f}° ({t[d]['source']})"
                for d in ("nose_up", "nose_down", "roll_right", "roll_left")
            )
        )
    weak = r.get("hover_with_weak_rotor")
    if weak:
        L.append(
            f"level hover with one rotor at {weak[0]['efficiency']:.0%}: "
            + ", ".join(
                f"{w['rotor']}: {'yes' if w['feasible'] else 'NO'} ({w['largest_omega_rad_s']:.0f} rad/s)" for w in weak
            )
        )
    for w in r["warnings"]:
        L.append(f"warning: {w}")
    return "\n".join(L) + "\n"


def run_inspect(cfg: Any, as_json: bool, out: IO[str]) -> int:
    """Write the frame report for ``cfg`` to ``out``; returns the exit code (0)."""
    r = frame_report(cfg)
    if as_json:
        out.write(json.dumps(r) + "\n")
    else:
        out.write(format_text(r))
    return 0
