"""Module 110's saturation part, pure: three policies behind one signature, chosen once at build.

The decoupler (:mod:`hexlink.core.decoupler`) computes the candidate Ω² = Ω²(t) + ΔΩ² every
tick; when some rotor leaves the motor box [Ω²_min, Ω²_max] it hands the candidate to the policy
that :func:`build_policy` picked at load time (as PX4 layers its sequential desaturation on the
pseudo-inverse allocator: allocate, then desaturate). No policy branches on a name per tick;
each keeps its own precomputed data.

One signature (:class:`SaturationPolicy`)::

    omega2, u_achieved, channel_scale = policy(candidate, k, u_base, u_demand)

- ``candidate``: Ω²(t) + ΔΩ² (rad²/s², shape 6), at least one rotor outside the box;
- ``k``: module 108's gains K_j (the demanded increment per channel);
- ``u_base``: Map·Ω²(t), the wrench of the base the increment is added to (N, N·m);
- ``u_demand``: U(t2), the wrench demanded this tick (N, N·m);
- returns Ω² inside the box (rad²/s²), Map·Ω² (N, N·m) and per DOF the factor by which the
  channel was delivered (1.0 = fully).

Policies (``[decoupler] saturation``):

- ``clip``: clamp Ω² into the box rotor by rotor (patent-literal). The channel scale is the
  delivered fraction of the demanded deviation from hover (may be < 0 or > 1).
- ``prioritized``: in coordinates relative to hover, D_j = K_j + (U_j(t1) − U_hover,j)/(a_j·ξ̂_j),
  the groups of ``priority`` are added highest first, each scaled by the largest α_g ∈ [0, 1]
  that keeps every rotor inside the box.
- ``airmode``: ``prioritized``, but while a group above z is fitted the collective (z channel,
  along ξ̂_z) may move anywhere — altitude traded for attitude, as PX4's airmode does — and z is
  then brought as close to its own demand as the room left allows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from hexlink.core.frames import DOF_INDEX


class SaturationPolicy(Protocol):
    """A saturation policy: see the module docstring for the signature and units."""

    name: str

    def __call__(
        self, candidate: np.ndarray, k: np.ndarray, u_base: np.ndarray, u_demand: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# clip


@dataclass(frozen=True, eq=False, slots=True)
class ClipSaturation:
    """``clip``: Ω² clamped into [``lo``, ``hi``] (rad²/s²) rotor by rotor.

    ``tol`` per DOF: 1e-9 of the channel's single-rotor range M_co,jj·Ω²_max (N or N·m), below
    which a channel counts as delivered.
    """

    Map: np.ndarray
    lo: float
    hi: float
    u_hover: np.ndarray
    tol: np.ndarray
    name: str = "clip"

    def __call__(self, candidate, k, u_base, u_demand):
        w2 = np.minimum(np.maximum(candidate, self.lo), self.hi)
        u_ach = self.Map @ w2
        return w2, u_ach, self.delivered_fraction(u_demand, u_ach)

    def delivered_fraction(self, u: np.ndarray, u_ach: np.ndarray) -> np.ndarray:
        """Per channel: 1.0 if delivered (to ``tol``), else the delivered fraction of the demanded
        deviation from hover (may be < 0 or > 1 under clipping; 0.0 when no deviation was
        demanded but some was delivered)."""
        tol = self.tol
        dem = u - self.u_hover
        ach = u_ach - self.u_hover
        big = np.abs(dem) > tol
        ratio = np.divide(ach, dem, out=np.zeros(6), where=big)
        return np.where(np.abs(u_ach - u) > tol, ratio, 1.0)


# --------------------------------------------------------------------------------------------
# prioritized


def _ray_alpha(c: list[float], v: list[float], lo: float, hi: float) -> float:
    """Largest α in [0, 1] with c + α v inside [lo, hi] (c assumed inside)."""
    a = 1.0
    for ci, vi in zip(c, v):
        t = ci + vi
        if t > hi and vi > 0.0:
            a = min(a, (hi - ci) / vi)
        elif t < lo and vi < 0.0:
            a = min(a, (lo - ci) / vi)
    return a if a > 0.0 else 0.0


@dataclass(frozen=True, eq=False, slots=True)
class PrioritizedSaturation:
    """``prioritized``: one factor α_g ∈ [0, 1] per priority group, highest first, around hover.

    ``group_matrix`` (groups × 6, 0/1): row g selects the channels of group g; ``xi_hat`` row j =
    ξ̂_j; ``inv_a`` = 1/(a_j·ξ̂_j); ``hover`` = Ω²_hover as floats (rad²/s²).
    """

    Map: np.ndarray
    xi_hat: np.ndarray
    lo: float
    hi: float
    u_hover: np.ndarray
    inv_a: np.ndarray
    group_matrix: np.ndarray
    hover: tuple[float, ...]
    name: str = "prioritized"

    def __call__(self, candidate, k, u_base, u_demand):
        lo, hi = self.lo, self.hi
        # D_j = K_j + (U_j(t1) − U_hover,j)/(a_j·ξ̂_j); row g of V = Σ_{j∈g} D_j ξ̂_j.
        d = k + (u_base - self.u_hover) * self.inv_a
        rows = ((self.group_matrix * d) @ self.xi_hat).tolist()
        c = list(self.hover)
        alphas = []
        for v in rows:
            a = _ray_alpha(c, v, lo, hi)
            if a > 0.0:
                c = [ci + a * vi for ci, vi in zip(c, v)]
            alphas.append(a)
        w2 = np.minimum(np.maximum(np.array(c), lo), hi)  # rounding only: c is inside by construction
        return w2, self.Map @ w2, np.array(alphas) @ self.group_matrix


# --------------------------------------------------------------------------------------------
# airmode


def _ray_alpha_free(
    c: list[float], v: list[float], x: tuple[float, ...], lo: float, hi: float
) -> tuple[float, float, float]:
    """Largest α in [0, 1] such that some β puts c + α v + β x inside [lo, hi]; returns
    (α, β_min, β_max) — the β that work at that α. c is inside (α = β = 0 works).

    Exact: rotor i bounds β to [A_i + B_i α, A'_i + B'_i α] (its lower and upper limit divided
    by x_i); some β exists iff every lower bound stays below every upper bound, i.e. 36 linear
    inequalities in α, each giving α ≤ (A'_j − A_i)/(B_i − B'_j) where B_i > B'_j.
    """
    alpha = 1.0
    lows: list[tuple[float, float]] = []  # β ≥ a + b·α
    highs: list[tuple[float, float]] = []  # β ≤ a + b·α
    for ci, vi, xi in zip(c, v, x):
        if abs(xi) < 1e-12:  # a rotor the collective does not move: a plain ray limit on α
            alpha = min(alpha, _ray_alpha([ci], [vi], lo, hi))
            continue
        lo_i, hi_i, b = (lo - ci) / xi, (hi - ci) / xi, -vi / xi
        if xi < 0.0:
            lo_i, hi_i = hi_i, lo_i
        lows.append((lo_i, b))
        highs.append((hi_i, b))
    for a_l, b_l in lows:  # (b_l − b_h) α ≤ a_h − a_l for every pair
        for a_h, b_h in highs:
            slope = b_l - b_h
            if slope > 0.0:
                alpha = min(alpha, max(a_h - a_l, 0.0) / slope)
    alpha = max(0.0, alpha)
    b_min = max(a + b * alpha for a, b in lows) if lows else 0.0
    b_max = min(a + b * alpha for a, b in highs) if highs else 0.0
    return alpha, b_min, max(b_min, b_max)


@dataclass(frozen=True, eq=False, slots=True)
class AirmodeSaturation:
    """``airmode``: :class:`PrioritizedSaturation` with the collective free above z.

    ``xi_z`` = ξ̂ of the z channel (the collective's direction in Ω², floats); ``z_group`` =
    index of the priority group holding z; other fields as in :class:`PrioritizedSaturation`.
    """

    Map: np.ndarray
    xi_hat: np.ndarray
    lo: float
    hi: float
    u_hover: np.ndarray
    inv_a: np.ndarray
    group_matrix: np.ndarray
    hover: tuple[float, ...]
    xi_z: tuple[float, ...]
    z_group: int
    name: str = "airmode"

    def __call__(self, candidate, k, u_base, u_demand):
        lo, hi = self.lo, self.hi
        z = DOF_INDEX["z"]
        xz = self.xi_z
        d = k + (u_base - self.u_hover) * self.inv_a
        rows = ((self.group_matrix * d) @ self.xi_hat).tolist()  # row g: Σ_{j∈g} D_j ξ̂_j
        c = list(self.hover)
        shift = 0.0  # z coordinate given by the collective so far
        alphas = []
        z_group = self.z_group
        dz = float(d[z])
        got_z = 0.0
        for gi, v in enumerate(rows):
            if gi < z_group:
                a, b_lo, b_hi = _ray_alpha_free(c, v, xz, lo, hi)
                beta = min(max(dz - shift, b_lo), b_hi)  # toward z's own demand where there is room
                c = [ci + a * vi + beta * xi for ci, vi, xi in zip(c, v, xz)]
                shift += beta
            else:
                if gi == z_group:  # the collective is already at `shift`
                    v = [vi - shift * xi for vi, xi in zip(v, xz)]
                a = _ray_alpha(c, v, lo, hi)
                if a > 0.0:
                    c = [ci + a * vi for ci, vi in zip(c, v)]
                if gi == z_group:
                    got_z = shift + a * (dz - shift)
            alphas.append(a)
        scale = np.array(alphas) @ self.group_matrix
        if abs(got_z - dz) <= 1e-9 * (abs(dz) + 1.0):
            scale[z] = 1.0
        else:
            scale[z] = min(1.0, max(0.0, got_z / dz)) if dz != 0.0 else 0.0
        w2 = np.minimum(np.maximum(np.array(c), lo), hi)
        return w2, self.Map @ w2, scale


# --------------------------------------------------------------------------------------------
# choice, once


def _clip(Map, xi_hat, a_dot_xi, M_co, lo, hi, omega2_hover, u_hover, priority) -> ClipSaturation:
    return ClipSaturation(Map=Map, lo=lo, hi=hi, u_hover=u_hover, tol=_ro(1e-9 * np.diag(M_co) * hi))


def _groups(priority: tuple[tuple[int, ...], ...]) -> np.ndarray:
    g = np.zeros((len(priority), 6))
    for gi, group in enumerate(priority):
        g[gi, list(group)] = 1.0
    return _ro(g)


def _grouped(Map, xi_hat, a_dot_xi, lo, hi, omega2_hover, u_hover, priority) -> dict:
    """The arguments both grouped policies (prioritized, airmode) are built from."""
    return dict(
        Map=Map,
        xi_hat=xi_hat,
        lo=lo,
        hi=hi,
        u_hover=u_hover,
        inv_a=_ro(1.0 / a_dot_xi),
        group_matrix=_groups(priority),
        hover=tuple(float(x) for x in omega2_hover),
    )


def _prioritized(Map, xi_hat, a_dot_xi, M_co, lo, hi, omega2_hover, u_hover, priority) -> PrioritizedSaturation:
    return PrioritizedSaturation(**_grouped(Map, xi_hat, a_dot_xi, lo, hi, omega2_hover, u_hover, priority))


def _airmode(Map, xi_hat, a_dot_xi, M_co, lo, hi, omega2_hover, u_hover, priority) -> AirmodeSaturation:
    z = DOF_INDEX["z"]
    return AirmodeSaturation(
        **_grouped(Map, xi_hat, a_dot_xi, lo, hi, omega2_hover, u_hover, priority),
        xi_z=tuple(float(x) for x in xi_hat[z]),
        z_group=next(i for i, g in enumerate(priority) if z in g),
    )


#: Policy name (``[decoupler] saturation``) → builder.
POLICIES: dict[str, Callable[..., SaturationPolicy]] = {
    "clip": _clip,
    "prioritized": _prioritized,
    "airmode": _airmode,
}


def build_policy(
    name: str,
    *,
    Map: np.ndarray,
    xi_hat: np.ndarray,
    a_dot_xi: np.ndarray,
    M_co: np.ndarray,
    omega2_min: float,
    omega2_max: float,
    omega2_hover: np.ndarray,
    u_hover: np.ndarray,
    priority: tuple[tuple[int, ...], ...],
) -> SaturationPolicy:
    """The policy ``name`` with its data precomputed from modules 101–106 and the motor box.

    ``priority``: groups of DOF indices (0 = x … 5 = yaw), highest first; every DOF in one group
    (the config model checks it). Raises ValueError for an unknown name.
    """
    try:
        make = POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown saturation policy {name!r} (one of {', '.join(POLICIES)})") from None
    return make(Map, xi_hat, a_dot_xi, M_co, float(omega2_min), float(omega2_max), omega2_hover, u_hover, priority)
