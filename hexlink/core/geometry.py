"""Vehicle geometry → effectiveness matrices (pure numpy; no I/O, no logging).

Conventions (docs/interface.md, :mod:`hexlink.core.frames`): body frame FRD; rows in the
patent's DOF order x, y, z, θ (pitch = moment about body y), φ (roll = moment about body x),
ψ (yaw = moment about body z); columns rotors 1..6 in output order.

Rotor i with hub position p_i (m), unit thrust direction n_i, thrust coefficient k1 and
reaction-torque coefficient k2, spinning s_i = +1 (counter-clockwise seen from above) or −1:

    force  per unit Ω²:  k1 · n_i                                   (N/(rad/s)²)
    moment per unit Ω²:  k1 · (p_i × n_i) − s_i · k2 · n_i          (N·m/(rad/s)²)

The structure matrix M_rel (module 102) follows the patent's AIV definition: each row of the
physical matrix B divided by its largest absolute entry (the sign is the direction in which the
rotor alone moves that DOF; the largest-influence rotor gets ±1), and M_co (module 101) is the
diagonal of those row maxima, so Map = M_co · M_rel = B (docs/design-notes.md: the AIV rule and
the patent's example vehicle).

Hover helpers: ``U_hover`` is the body wrench of level hover, force (0, 0, −m g) in FRD and zero
moment, and Ω²_hover solves Map · Ω² = U_hover (the patent's "base speed given to every motor").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from hexlink.core.frames import DOF_NAMES, GRAVITY_M_S2
from hexlink.errors import GeometryError

if TYPE_CHECKING:  # pragma: no cover
    from hexlink.config import VehicleConfig

#: The patent's advice for the diagonal coefficients k_jj ("flies stably" inside this range).
PATENT_MCO_RANGE: tuple[float, float] = (1e-6, 0.1)


def rotor_arrays(vehicle: "VehicleConfig") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (6, 3) m, unit thrust axes (6, 3), spins (6,) ±1) of the vehicle's rotors."""
    rotors = vehicle.rotors
    if rotors is None or len(rotors) != 6:
        raise GeometryError("vehicle.rotors", "exactly six rotors required")
    pos = np.array([r.position_m for r in rotors], dtype=float)
    axis = np.array([r.thrust_axis for r in rotors], dtype=float)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    spin = np.array([1.0 if r.spin == "ccw" else -1.0 for r in rotors])
    return pos, axis, spin


def effectiveness_from_arrays(
    positions_m: np.ndarray, axes: np.ndarray, spins: np.ndarray, thrust_coeff: float, drag_coeff: float
) -> np.ndarray:
    """Physical effectiveness matrix B (6 × n) from rotor arrays; see the module doc.

    Rows x, y, z (N per (rad/s)²), pitch, roll, yaw (N·m per (rad/s)²); column i = rotor i+1.
    """
    p = np.asarray(positions_m, dtype=float)
    n = np.asarray(axes, dtype=float)
    s = np.asarray(spins, dtype=float)
    force = thrust_coeff * n  # (n, 3)
    moment = thrust_coeff * np.cross(p, n) - drag_coeff * s[:, None] * n  # (n, 3) about x, y, z
    B = np.empty((6, p.shape[0]))
    B[0:3] = force.T
    B[3] = moment[:, 1]  # pitch: about body y
    B[4] = moment[:, 0]  # roll: about body x
    B[5] = moment[:, 2]  # yaw: about body z
    return B


def effectiveness_matrix(vehicle: "VehicleConfig") -> np.ndarray:
    """B (6×6): body FRD force/moment per unit Ω² of each rotor, rows x, y, z, θ, φ, ψ."""
    pos, axis, spin = rotor_arrays(vehicle)
    return effectiveness_from_arrays(pos, axis, spin, vehicle.thrust_coeff, vehicle.drag_coeff)


def structure_from_effectiveness(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Modules 101/102 from geometry (AIV): returns (M_rel, M_co) with M_co a 6×6 diagonal.

    M_rel[j] = B[j] / max_i |B[j, i]|; M_co = diag(max_i |B[j, i]|). A row whose largest
    entry is zero (no rotor moves that DOF) has no AIV and raises :class:`GeometryError`.
    """
    B = np.asarray(B, dtype=float)
    scale = np.max(np.abs(B), axis=1)
    tiny = 1e-12 * max(float(np.max(scale)), 1e-300)
    for j, m in enumerate(scale):
        if not m > tiny:
            raise GeometryError(
                "vehicle.rotors",
                f"no rotor acts on DOF {DOF_NAMES[j]} (row {DOF_NAMES[j]} of B is zero): AIV undefined",
            )
    M_rel = B / scale[:, None]
    return M_rel, np.diag(scale)


def mapping_matrix(M_co: np.ndarray, M_rel: np.ndarray) -> np.ndarray:
    """Module 103: Map = M_co · M_rel (ΔU = Map · ΔΩ²)."""
    return np.asarray(M_co, dtype=float) @ np.asarray(M_rel, dtype=float)


def given_structure(
    m_rel: Sequence[Sequence[float]], m_co: Sequence[float]
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Modules 101/102 from hand-given matrices: (M_rel, M_co diag matrix, warnings).

    Warns (never prints) when a k_jj lies outside the patent's advised 1e-6 … 0.1.
    """
    M_rel = np.array(m_rel, dtype=float)
    co = np.array(m_co, dtype=float)
    if M_rel.shape != (6, 6) or co.shape != (6,):
        raise GeometryError("decoupler.m_rel", "m_rel must be 6×6 and m_co six values")
    if not (np.all(np.isfinite(M_rel)) and np.all(np.isfinite(co))):
        raise GeometryError("decoupler.m_rel", "entries must be finite")
    lo, hi = PATENT_MCO_RANGE
    warnings = [
        f"decoupler.m_co[{j}] ({DOF_NAMES[j]}) = {c:g} lies outside the patent's advised {lo:g}…{hi:g}"
        for j, c in enumerate(co)
        if not (lo <= c <= hi)
    ]
    return M_rel, np.diag(co), warnings


# --------------------------------------------------------------------------------------------
# hover


def hover_wrench_at_tilt(mass_kg: float, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> np.ndarray:
    """Body wrench U (DOF order; N, N·m) that holds the vehicle still at the given roll/pitch (rad).

    Level: force (0, 0, −m g) in FRD, zero moment. Tilted: the thrust must cancel gravity
    rotated into the body, F_body = −m · Rᵀ g_ned (R body → NED, ZYX with yaw 0).
    """
    g = GRAVITY_M_S2
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    # Rᵀ (0, 0, g) for R = Rx(roll) after Ry(pitch) in ZYX order: (−sp, sr cp, cr cp) g
    f = -mass_kg * g * np.array([-sp, sr * cp, cr * cp])
    return np.array([f[0], f[1], f[2], 0.0, 0.0, 0.0])


def hover_omega2(Map: np.ndarray, u_hover: np.ndarray) -> np.ndarray:
    """Ω² (rad²/s²) solving Map · Ω² = U_hover (may lie outside the motor box; check it)."""
    return np.linalg.solve(np.asarray(Map, dtype=float), np.asarray(u_hover, dtype=float))


def in_box(omega2: np.ndarray, lo: float, hi: float, rel_tol: float = 1e-9) -> bool:
    """Whether every Ω²_i lies in [lo, hi] (with a relative tolerance on hi)."""
    tol = rel_tol * hi
    return bool(np.all(omega2 >= lo - tol) and np.all(omega2 <= hi + tol))


def max_static_hover_angle(
    Map: np.ndarray,
    mass_kg: float,
    omega2_min: float,
    omega2_max: float,
    axis: str,
    sign: float = 1.0,
    step_deg: float = 0.5,
    tol_deg: float = 1e-4,
) -> float:
    """Largest static hover angle (deg) about ``axis`` ("pitch" or "roll") in direction ``sign``.

    Holding position tilted: the hover wrench rotated into the body must map to Ω² inside
    [Ω²_min, Ω²_max]. Scans from level in ``step_deg`` steps to the first infeasible angle,
    then bisects; returns the end of the feasible interval that starts at level (0 if level
    hover itself does not fit, 90 if all of [0, 90] fits).
    """
    if axis not in ("pitch", "roll"):
        raise ValueError(f"axis must be 'pitch' or 'roll', got {axis!r}")
    Minv = np.linalg.inv(np.asarray(Map, dtype=float))

    def ok(deg: float) -> bool:
        a = math.radians(sign * deg)
        u = hover_wrench_at_tilt(
            mass_kg, roll_rad=a if axis == "roll" else 0.0, pitch_rad=a if axis == "pitch" else 0.0
        )
        return in_box(Minv @ u, omega2_min, omega2_max)

    if not ok(0.0):
        return 0.0
    lo = 0.0
    while lo < 90.0:
        hi = min(lo + step_deg, 90.0)
        if not ok(hi):
            break
        lo = hi
    else:
        return 90.0
    while hi - lo > tol_deg:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class HoverAuthority:
    """Largest wrench change along ±e_j available at hover, the rest of the hover wrench held.

    ``plus[j]`` / ``minus[j]`` (≥ 0): N for x, y, z; N·m for pitch, roll, yaw.
    """

    plus: np.ndarray
    minus: np.ndarray


def hover_authority(Map: np.ndarray, omega2_hover: np.ndarray, omega2_min: float, omega2_max: float) -> HoverAuthority:
    """Exact 1-D interval per DOF: Ω² = Ω²_hover + t · Map⁻¹ e_j must stay in the box."""
    Minv = np.linalg.inv(np.asarray(Map, dtype=float))
    h = np.asarray(omega2_hover, dtype=float)
    plus = np.zeros(6)
    minus = np.zeros(6)
    for j in range(6):
        d = Minv[:, j]
        plus[j] = _ray_limit(h, d, omega2_min, omega2_max)
        minus[j] = _ray_limit(h, -d, omega2_min, omega2_max)
    return HoverAuthority(plus=plus, minus=minus)


def _ray_limit(c: np.ndarray, d: np.ndarray, lo: float, hi: float) -> float:
    """Largest t ≥ 0 with c + t d in [lo, hi] (c inside); inf if unbounded."""
    t = math.inf
    for ci, di in zip(c, d):
        if di > 0:
            t = min(t, (hi - ci) / di)
        elif di < 0:
            t = min(t, (lo - ci) / di)
    return max(t, 0.0)
