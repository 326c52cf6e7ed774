"""The patent's discrete input decoupling device (CN102323758A, modules 101–110), pure.

Load time (once, :func:`build_decoupler`): 101 M_co, 102 M_rel (derived from the geometry by the
AIV definition, or hand-given), 103 Map = M_co·M_rel, 104 the six reduced 5×6 matrices Map′_j
(each must have full row rank 5), 105 the null-space vector ξ_j of each Map′_j (SVD),
106 ξ̂_j = ξ_j/‖ξ_j‖ and the scalar a_j·ξ̂_j. Every tick (:func:`decoupler_step`): 107 ΔU,
108 K_j = ΔU_j/(a_j·ξ̂_j), 109 ΔΩ² = Σ_j K_j ξ̂_j, 110 Ω = √(Ω²(t) + ΔΩ²) with a saturation policy.

Units: Ω in rad/s, Ω² in rad²/s²; U in the patent's DOF order x, y, z (N, body FRD force),
pitch, roll, yaw (N·m, moments about body y, x, z). With ``source = "derived"`` Map equals the
physical effectiveness matrix B of :mod:`hexlink.core.geometry`.

State: Ω²(0) = Ω²_hover (Map·Ω² = U_hover); after every tick U(t1) = Map·Ω²_cmd, the wrench
actually commanded (``DecouplerOutput.u_achieved``). Ω²(t) in module 110 is the last command
(``omega2_now=None``) or the measured squared speeds (``speed_source = "measured"``; then U(t1) is
the previous demand and the stream is anchored once, at take-off, by
``initial_state(model, omega2=measured²)``).

Saturation: when the candidate Ω²(t) + ΔΩ² leaves [Ω²_min, Ω²_max], module 110 hands it to the
policy chosen once by :func:`build_decoupler` (``DecouplerModel.saturation``; ``clip`` |
``prioritized`` | ``airmode``, one signature, each with its own precomputed data:
:mod:`hexlink.core.saturation`). ``channel_scale`` reports the factor per DOF.

Non-finite (or absurdly large, > 1e12) ``u_demand`` / ``omega2_now`` raise ValueError; the output
is never NaN and every Ω lies in [Ω_min, Ω_max].

Why these choices, and the measured cost and error of each policy: docs/design-notes.md
("hexlink/core/decoupler.py").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hexlink.core import geometry
from hexlink.core.frames import DOF_INDEX, DOF_NAMES
from hexlink.core.saturation import SaturationPolicy, build_policy
from hexlink.errors import GeometryError

if TYPE_CHECKING:  # pragma: no cover
    from hexlink.config import DecouplerConfig, VehicleConfig

#: Relative singular-value threshold below which a reduced matrix counts as rank deficient.
RANK_RTOL = 1e-9
#: Largest accepted |U_j| (N or N·m) — anything above is a bug upstream, not a demand.
U_ABS_LIMIT = 1e12
_U_SQ_LIMIT = 6.0 * U_ABS_LIMIT * U_ABS_LIMIT


# --------------------------------------------------------------------------------------------
# load-time modules 101–106


def store_coefficients(m_co: np.ndarray) -> np.ndarray:
    """Module 101: the coefficient matrix M_co = diag(k11 … k66) (6×6, read-only copy)."""
    M = np.array(m_co, dtype=float)
    if M.ndim == 1:
        M = np.diag(M)
    if M.shape != (6, 6) or np.any(M != np.diag(np.diag(M))):
        raise GeometryError("decoupler.m_co", "M_co must be a 6×6 diagonal")
    if not np.all(np.diag(M) > 0):
        raise GeometryError("decoupler.m_co", "every k_jj must be positive")
    M.setflags(write=False)
    return M


def store_structure(m_rel: np.ndarray) -> np.ndarray:
    """Module 102: the structure matrix M_rel (6×6, rows DOF j, columns rotor i, in [−1, 1])."""
    M = np.array(m_rel, dtype=float)
    if M.shape != (6, 6):
        raise GeometryError("decoupler.m_rel", "M_rel must be 6×6")
    if not np.all(np.isfinite(M)) or np.any(np.abs(M) > 1.0 + 1e-12):
        raise GeometryError("decoupler.m_rel", "M_rel entries must be finite and in [-1, 1]")
    M.setflags(write=False)
    return M


def mapping_matrix(M_co: np.ndarray, M_rel: np.ndarray) -> np.ndarray:
    """Module 103: Map = M_co · M_rel, so ΔU = Map · ΔΩ²."""
    M = geometry.mapping_matrix(M_co, M_rel)
    M.setflags(write=False)
    return M


def reduced_name(j: int) -> str:
    """Config-style field naming reduced matrix j (0-based): e.g. ``decoupler.Map'_6 (yaw)``."""
    return f"decoupler.Map'_{j + 1} ({DOF_NAMES[j]})"


def reduce_map(Map: np.ndarray) -> tuple[np.ndarray, ...]:
    """Module 104: the six 5×6 matrices Map′_j (row j deleted); each must have row rank 5.

    Raises :class:`GeometryError` naming the first reduced matrix that loses rank.
    """
    Map = np.asarray(Map, dtype=float)
    out = []
    for j in range(6):
        R = np.delete(Map, j, axis=0)
        s = np.linalg.svd(R, compute_uv=False)
        rank = int(np.sum(s > RANK_RTOL * max(float(s[0]), 1e-300))) if s[0] > 0 else 0
        if rank < 5:
            raise GeometryError(
                reduced_name(j),
                f"rank {rank} < 5: the other five DOFs cannot be held while moving {DOF_NAMES[j]} "
                "(geometry cannot be decoupled; a flat untilted hexarotor has no lateral force)",
            )
        R.setflags(write=False)
        out.append(R)
    return tuple(out)


def null_vector(reduced: np.ndarray) -> np.ndarray:
    """Module 105: the basis vector ξ_j of the null space of Map′_j (Map′_j ξ_j = 0), via SVD.

    Defined up to sign and length; returned with unit length (last right-singular vector).
    """
    _, _, vt = np.linalg.svd(np.asarray(reduced, dtype=float), full_matrices=True)
    return vt[-1].copy()


def normalise_channel(xi: np.ndarray, a_j: np.ndarray, j: int) -> tuple[np.ndarray, float]:
    """Module 106: ξ̂_j = ξ_j/‖ξ_j‖ and the scalar a_j·ξ̂_j (a_j = row j of Map).

    The sign of ξ̂_j is chosen so that a_j·ξ̂_j > 0 (the null vector's sign is free).
    """
    xi = np.asarray(xi, dtype=float)
    xh = xi / np.linalg.norm(xi)
    ad = float(np.dot(a_j, xh))
    if abs(ad) <= RANK_RTOL * float(np.linalg.norm(a_j)):
        raise GeometryError(
            "decoupler.Map", f"singular: a_{j + 1}·ξ̂_{j + 1} = 0, DOF {DOF_NAMES[j]} cannot be moved alone"
        )
    if ad < 0:
        xh, ad = -xh, -ad
    return xh, ad


# --------------------------------------------------------------------------------------------
# model and state


@dataclass(frozen=True, eq=False)
class DecouplerModel:
    """Everything modules 101–106 produce, plus the motor box and the hover anchor.

    ``xi_hat`` row j = ξ̂_j; ``a_dot_xi[j]`` = a_j·ξ̂_j; Ω² bounds in rad²/s²; ``priority`` =
    groups of DOF indices (0 = x … 5 = yaw), highest first; ``saturation`` = the policy module
    110 applies when the candidate leaves the box (:mod:`hexlink.core.saturation`).
    """

    B: np.ndarray
    M_rel: np.ndarray
    M_co: np.ndarray
    Map: np.ndarray
    reduced: tuple[np.ndarray, ...]
    xi_hat: np.ndarray
    a_dot_xi: np.ndarray
    omega2_min: float
    omega2_max: float
    omega2_hover: np.ndarray
    u_hover: np.ndarray
    priority: tuple[tuple[int, ...], ...]
    saturation: SaturationPolicy
    warnings: tuple[str, ...]

    @property
    def policy(self) -> str:
        """The saturation policy's name: "clip" | "prioritized" | "airmode"."""
        return self.saturation.name

    @property
    def omega_min_rad_s(self) -> float:
        return math.sqrt(self.omega2_min)

    @property
    def omega_max_rad_s(self) -> float:
        return math.sqrt(self.omega2_max)


@dataclass(frozen=True, eq=False)
class DecouplerState:
    """Between ticks: ``u_prev`` = U(t1) (the wrench last commanded), ``omega2`` = Ω² last commanded."""

    u_prev: np.ndarray
    omega2: np.ndarray


@dataclass(frozen=True, eq=False)
class DecouplerOutput:
    """One tick's result. ``channel_scale[j]`` = 1.0 when DOF j was delivered fully."""

    omega_rad_s: np.ndarray
    omega2: np.ndarray
    du: np.ndarray
    k: np.ndarray
    saturated: bool
    channel_scale: np.ndarray
    u_achieved: np.ndarray


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def build_decoupler(vehicle: "VehicleConfig", dec: "DecouplerConfig") -> DecouplerModel:
    """Run modules 101–106 once; check the geometry and that hover fits the motor box."""
    B = geometry.effectiveness_matrix(vehicle)
    warnings: list[str] = []
    if dec.source == "derived":
        # Row scaling by positive k_jj keeps every rank, so module 104 on B names the reduced
        # matrix that fails even when a whole row is zero (where AIV itself is undefined).
        reduce_map(B)
        M_rel_raw, M_co_raw = geometry.structure_from_effectiveness(B)
    else:
        M_rel_raw, M_co_raw, warnings = geometry.given_structure(dec.m_rel, dec.m_co)
    M_co = store_coefficients(M_co_raw)  # 101
    M_rel = store_structure(M_rel_raw)  # 102
    Map = mapping_matrix(M_co, M_rel)  # 103
    reduced = reduce_map(Map)  # 104
    xi_hat = np.empty((6, 6))
    a_dot_xi = np.empty(6)
    for j in range(6):
        xi = null_vector(reduced[j])  # 105
        xi_hat[j], a_dot_xi[j] = normalise_channel(xi, Map[j], j)  # 106

    omega2_min = float(vehicle.omega_min_rad_s) ** 2
    omega2_max = float(vehicle.omega_max_rad_s) ** 2
    u_hover = geometry.hover_wrench_at_tilt(vehicle.mass_kg)
    omega2_hover = geometry.hover_omega2(Map, u_hover)
    _check_hover(omega2_hover, omega2_min, omega2_max, dec.source)

    priority = tuple(tuple(DOF_INDEX[name] for name in group) for group in dec.priority)
    xi_hat, a_dot_xi, omega2_hover, u_hover = _ro(xi_hat), _ro(a_dot_xi), _ro(omega2_hover), _ro(u_hover)
    saturation = build_policy(  # chosen once: the tick never looks at the name
        dec.saturation,
        Map=Map,
        xi_hat=xi_hat,
        a_dot_xi=a_dot_xi,
        M_co=M_co,
        omega2_min=omega2_min,
        omega2_max=omega2_max,
        omega2_hover=omega2_hover,
        u_hover=u_hover,
        priority=priority,
    )
    return DecouplerModel(
        B=_ro(B),
        M_rel=M_rel,
        M_co=M_co,
        Map=Map,
        reduced=reduced,
        xi_hat=xi_hat,
        a_dot_xi=a_dot_xi,
        omega2_min=omega2_min,
        omega2_max=omega2_max,
        omega2_hover=omega2_hover,
        u_hover=u_hover,
        priority=priority,
        saturation=saturation,
        warnings=tuple(warnings),
    )


def _check_hover(omega2_hover: np.ndarray, lo: float, hi: float, source: str) -> None:
    for i, w2 in enumerate(omega2_hover):
        if w2 < 0:
            field = "decoupler.m_rel" if source == "given" else "vehicle.rotors"
            raise GeometryError(field, f"cannot hover: rotor {i + 1} would need negative Ω² ({w2:.4g} rad²/s²)")
        if w2 > hi * (1 + 1e-12):
            raise GeometryError(
                "vehicle.omega_max_rad_s",
                f"cannot hover: rotor {i + 1} needs {math.sqrt(w2):.1f} rad/s > {math.sqrt(hi):.1f}",
            )
        if w2 < lo * (1 - 1e-12):
            raise GeometryError(
                "vehicle.omega_min_rad_s",
                f"cannot hover: rotor {i + 1} needs {math.sqrt(w2):.1f} rad/s < {math.sqrt(lo):.1f}",
            )


def initial_state(model: DecouplerModel, omega2: np.ndarray | None = None) -> DecouplerState:
    """The anchor: Ω² = Ω²_hover and U(t1) = Map·Ω²_hover — or, given the rotors' present
    squared speeds ``omega2`` (measured), U(t1) = Map·omega2, so the first increment starts
    from what the rotors really do."""
    w2 = np.array(model.omega2_hover if omega2 is None else _check_finite(omega2, "omega2"))
    return DecouplerState(u_prev=model.Map @ w2, omega2=w2)


# --------------------------------------------------------------------------------------------
# per-tick modules 107–110


def difference(u_t2: np.ndarray, u_t1: np.ndarray) -> np.ndarray:
    """Module 107: ΔU = U(t2) − U(t1) (two successive samples)."""
    return u_t2 - u_t1


def channel_gains(du: np.ndarray, a_dot_xi: np.ndarray) -> np.ndarray:
    """Module 108: K_j = ΔU_j / (a_j·ξ̂_j)."""
    return du / a_dot_xi


def superpose(k: np.ndarray, xi_hat: np.ndarray) -> np.ndarray:
    """Module 109: ΔΩ²_i = Σ_j K_j ξ̂_j,i (row j of ``xi_hat`` = ξ̂_j)."""
    return k @ xi_hat


def _check_finite(x: np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (6,):
        raise ValueError(f"{what} must have shape (6,), got {x.shape}")
    s = float(x @ x)
    if not s <= _U_SQ_LIMIT:
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{what} must be finite, got {x.tolist()}")
        raise ValueError(f"{what} entries must be below {U_ABS_LIMIT:g} in magnitude")
    return x


def decoupler_step(
    model: DecouplerModel,
    state: DecouplerState,
    u_demand: np.ndarray,
    omega2_now: np.ndarray | None = None,
) -> tuple[DecouplerState, DecouplerOutput]:
    """One tick of modules 107–110: new state and the rotor command for demand U(t2).

    ``omega2_now``: Ω²(t) for module 110 (rad²/s²); None = the last command (state.omega2).
    """
    u = _check_finite(u_demand, "u_demand")
    du = difference(u, state.u_prev)  # 107
    k = channel_gains(du, model.a_dot_xi)  # 108
    dw2 = superpose(k, model.xi_hat)  # 109
    if omega2_now is None:
        base = state.omega2
        u_base = state.u_prev  # = Map·state.omega2 by the back-calculation invariant
    else:
        base = _check_finite(omega2_now, "omega2_now")
        u_base = model.Map @ base
    w2 = base + dw2  # 110: the candidate Ω²(t) + ΔΩ²
    cl = w2.tolist()
    saturated = not (model.omega2_min <= min(cl) and max(cl) <= model.omega2_max)
    if saturated:  # 110: the policy chosen at build brings it into the motor box
        w2, u_ach, scale = model.saturation(w2, k, u_base, u)
    else:
        u_ach = model.Map @ w2
        scale = _ONES
    omega = np.sqrt(w2)  # 110: Ω(t+Δt) = √(Ω²(t) + ΔΩ²)
    # U(t1) of the next tick: with the command as base, the wrench commanded (back-calculation);
    # with the measured speed as base, the demand itself (the patent's successive samples) —
    # the measured base already carries what saturation and the motors did, and differencing
    # against Map·Ω²_cmd there would subtract the motor lag twice (a period-2 oscillation).
    u_next = u_ach if omega2_now is None else u
    return (
        DecouplerState(u_prev=u_next, omega2=w2),
        DecouplerOutput(
            omega_rad_s=omega, omega2=w2, du=du, k=k, saturated=saturated, channel_scale=scale, u_achieved=u_ach
        ),
    )


_ONES = np.ones(6)
_ONES.setflags(write=False)
