"""The plant's physics as pure functions: numbers in, numbers out (no clocks, sockets, globals).

State (13 floats, a tuple)::

    x, y, z          position, NED, m
    vx, vy, vz       velocity, NED, m/s
    qw, qx, qy, qz   attitude, unit quaternion body FRD → NED (hexlink.core.frames convention)
    p, q, r          body rates, FRD, rad/s

Rotor speeds Ω (rad/s, six floats, rotor 1 first) are kept apart from the rigid-body state and
follow the command with the exact solution of the first-order lag over each step,
``Ω(s) = Ω_c + (Ω_0 − Ω_c)·e^{−s/τ}``, evaluated at RK4's stage times; the body is RK4.

Rotor model (docs/interface.md "Frames and units"): rotor i with unit thrust direction n_i
(body FRD), hub position p_i, spin s_i (+1 ccw seen from above, −1 cw) and efficiency η_i
(faults) gives, body FRD,

    force  F_i = η_i·k1·Ω_i²·n_i
    moment M_i = η_i·(p_i × k1·Ω_i²·n_i − s_i·k2·Ω_i²·n_i)

Computed rotor by rotor here, without ``hexlink.core.geometry`` / ``hexlink.core.decoupler``.

Rigid body: ``m·dv/dt = m·g_ned + R·ΣF_i + F_drag``, ``J·dω/dt = ΣM_i + M_drag − ω × Jω``
(J diagonal, principal axes = body axes), ``dq/dt = ½·q ⊗ (0, ω)``. Linear drag on the
air-relative velocity ``F_drag = −c_v·(v − wind)`` (NED) and ``M_drag = −c_ω·ω`` (body).

Ground: flat, at z = 0 (NED, z down). The vehicle is *resting* when it is at or below z = 0,
not moving up, and the net vertical force (gravity + thrust + drag) does not lift it. A resting
vehicle is held exactly: z = 0, velocity and rates zero, roll and pitch levelled (the legs stand
on flat ground; yaw is kept), without integration. It leaves the ground on the first step the
net force points up. An airborne step that ends below ground is clamped to z = 0 with the
downward velocity removed (inelastic touchdown).

Plain floats and ``math``, not numpy. The rotation matrix written out below is the one of
:func:`hexlink.core.frames.quat_to_rotmat` (the tests check they agree). Why a second code path,
exact motor lag and plain floats, and the measured speed: docs/design-notes.md ("sitl/physics.py").
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

from hexlink.core.frames import GRAVITY_M_S2

Vec3 = tuple[float, float, float]
State = tuple[float, ...]
Wrench = tuple[float, float, float, float, float, float]  # Fx Fy Fz Mx My Mz, body FRD

#: index of each quantity in a :data:`State`
IX, IY, IZ, IVX, IVY, IVZ, IQW, IQX, IQY, IQZ, IP, IQ, IR = range(13)
STATE_SIZE = 13
ZERO3: Vec3 = (0.0, 0.0, 0.0)


def make_state(
    position_ned_m: Vec3 = ZERO3,
    velocity_ned_m_s: Vec3 = ZERO3,
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    rate_frd_rad_s: Vec3 = ZERO3,
) -> State:
    """A state tuple from its parts (the quaternion is normalised)."""
    w, x, y, z = (float(c) for c in quat_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 1e-12 and math.isfinite(n)):
        raise ValueError("quaternion has zero or non-finite norm")
    return (
        *(float(c) for c in position_ned_m),
        *(float(c) for c in velocity_ned_m_s),
        w / n, x / n, y / n, z / n,
        *(float(c) for c in rate_frd_rad_s),
    )  # fmt: skip


def rotor_wrench_per_omega2(position_m: Vec3, axis: Vec3, spin: int, k1: float, k2: float) -> Wrench:
    """Force (N) and moment (N·m) of one rotor per unit Ω² ((rad/s)²), body FRD.

    ``axis`` is the unit thrust direction n, ``spin`` +1 (ccw seen from above) or −1 (cw).
    Moment about the centre of mass: p × (k1·n) − s·k2·n.
    """
    nx, ny, nz = axis
    px, py, pz = position_m
    fx, fy, fz = k1 * nx, k1 * ny, k1 * nz
    return (
        fx,
        fy,
        fz,
        py * fz - pz * fy - spin * k2 * nx,
        pz * fx - px * fz - spin * k2 * ny,
        px * fy - py * fx - spin * k2 * nz,
    )


def rotor_force_moment(
    position_m: Vec3, axis: Vec3, spin: int, k1: float, k2: float, omega_rad_s: float
) -> tuple[Vec3, Vec3]:
    """(force N, moment N·m), body FRD, of one rotor at speed ``omega_rad_s``."""
    w2 = omega_rad_s * omega_rad_s
    c = rotor_wrench_per_omega2(position_m, axis, spin, k1, k2)
    return (c[0] * w2, c[1] * w2, c[2] * w2), (c[3] * w2, c[4] * w2, c[5] * w2)


@dataclass(frozen=True)
class PlantParams:
    """Everything the derivatives need: the plant's (possibly mismatched) vehicle and air.

    ``rotor_spins``: +1 ccw, −1 cw. ``rotor_efficiency``: thrust and torque factor per rotor
    (1 healthy, 0 lost). ``gravity_m_s2 = 0`` and ``ground = False`` are for tests.
    """

    mass_kg: float
    inertia_kg_m2: Vec3
    thrust_coeff: float
    drag_coeff: float
    motor_time_constant_s: float
    omega_max_rad_s: float
    rotor_positions_m: tuple[Vec3, ...]
    rotor_axes: tuple[Vec3, ...]
    rotor_spins: tuple[int, ...]
    rotor_efficiency: tuple[float, ...] = (1.0,) * 6
    linear_drag_n_s_m: float = 0.0
    angular_drag_n_m_s_rad: float = 0.0
    gravity_m_s2: float = GRAVITY_M_S2
    ground: bool = True
    #: per rotor: η·(F, M) per Ω², derived in __post_init__
    rotor_coeffs: tuple[Wrench, ...] = field(init=False, repr=False, compare=False)
    #: (m, Jx, Jy, Jz, linear drag, angular drag, g): what :func:`body_derivatives` reads, in one tuple
    rigid_body: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.rotor_positions_m)
        if not (len(self.rotor_axes) == len(self.rotor_spins) == len(self.rotor_efficiency) == n):
            raise ValueError(
                "rotor_positions_m, rotor_axes, rotor_spins and rotor_efficiency must have one entry per rotor"
            )
        if self.mass_kg <= 0 or any(j <= 0 for j in self.inertia_kg_m2):
            raise ValueError("mass_kg and inertia_kg_m2 must be positive")
        coeffs = []
        for p, a, s, eta in zip(self.rotor_positions_m, self.rotor_axes, self.rotor_spins, self.rotor_efficiency):
            c = rotor_wrench_per_omega2(p, a, s, self.thrust_coeff, self.drag_coeff)
            coeffs.append(tuple(eta * v for v in c))
        object.__setattr__(self, "rotor_coeffs", tuple(coeffs))
        object.__setattr__(
            self,
            "rigid_body",
            (self.mass_kg, *self.inertia_kg_m2, self.linear_drag_n_s_m, self.angular_drag_n_m_s_rad, self.gravity_m_s2),
        )


def body_wrench(omega_rad_s: tuple[float, ...] | list[float], params: PlantParams) -> Wrench:
    """Total rotor force and moment, body FRD, at rotor speeds ``omega_rad_s``."""
    fx = fy = fz = mx = my = mz = 0.0
    for w, c in zip(omega_rad_s, params.rotor_coeffs):
        w2 = w * w
        fx += c[0] * w2
        fy += c[1] * w2
        fz += c[2] * w2
        mx += c[3] * w2
        my += c[4] * w2
        mz += c[5] * w2
    return (fx, fy, fz, mx, my, mz)


def body_derivatives(state: State, wrench: Wrench, params: PlantParams, wind_ned_m_s: Vec3 = ZERO3) -> State:
    """d(state)/dt given the rotor wrench (body FRD) — the rigid body, gravity and drag."""
    _, _, _, vx, vy, vz, qw, qx, qy, qz, p, q, r = state
    fbx, fby, fbz, mx, my, mz = wrench
    m, jx, jy, jz, cv, cw, gravity = params.rigid_body
    # R(q), body → NED (as hexlink.core.frames.quat_to_rotmat)
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    inv_m = 1.0 / m
    ax = (r00 * fbx + r01 * fby + r02 * fbz - cv * (vx - wind_ned_m_s[0])) * inv_m
    ay = (r10 * fbx + r11 * fby + r12 * fbz - cv * (vy - wind_ned_m_s[1])) * inv_m
    az = (r20 * fbx + r21 * fby + r22 * fbz - cv * (vz - wind_ned_m_s[2])) * inv_m + gravity
    # Euler's equations, diagonal J: J·dω = M − ω × Jω
    hx, hy, hz = jx * p, jy * q, jz * r
    dp = (mx - cw * p - (q * hz - r * hy)) / jx
    dq = (my - cw * q - (r * hx - p * hz)) / jy
    dr = (mz - cw * r - (p * hy - q * hx)) / jz
    # dq/dt = ½ q ⊗ (0, ω)
    return (
        vx, vy, vz,
        ax, ay, az,
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q - qx * r + qz * p),
        0.5 * (qw * r + qx * q - qy * p),
        dp, dq, dr,
    )  # fmt: skip


def derivatives(
    state: State, omega_rad_s: tuple[float, ...] | list[float], params: PlantParams, wind_ned_m_s: Vec3 = ZERO3
) -> State:
    """d(state)/dt at rotor speeds ``omega_rad_s`` (rad/s, rotor 1 first)."""
    return body_derivatives(state, body_wrench(omega_rad_s, params), params, wind_ned_m_s)


#: (rotor speeds, params, wrench) at the end of the last :func:`step` — see there
_last_end_wrench: tuple | None = None


@functools.lru_cache(maxsize=64)
def _decays(tau_s: float, dt_s: float) -> tuple[float, float]:
    """:func:`motor_decay` over half a step and a whole step (cached: the same few pairs recur)."""
    return motor_decay(tau_s, 0.5 * dt_s), motor_decay(tau_s, dt_s)


def motor_decay(tau_s: float, dt_s: float) -> float:
    """e^{−dt/τ}: the fraction of the speed error left after ``dt_s`` (0 for τ = 0)."""
    if tau_s <= 0.0:
        return 0.0
    return math.exp(-dt_s / tau_s)


def clamp_command(omega_cmd_rad_s: tuple[float, ...] | list[float], omega_max_rad_s: float) -> tuple[float, ...]:
    """Commands clamped to [0, Ω_max]; a non-finite command counts as 0."""
    out = []
    for w in omega_cmd_rad_s:
        if not math.isfinite(w) or w <= 0.0:
            out.append(0.0)
        else:
            out.append(w if w < omega_max_rad_s else omega_max_rad_s)
    return tuple(out)


def rotor_speeds_after(
    omega_rad_s: tuple[float, ...] | list[float], omega_cmd_rad_s: tuple[float, ...] | list[float], decay: float
) -> tuple[float, ...]:
    """Exact first-order lag: Ω_c + (Ω − Ω_c)·decay, with ``decay`` from :func:`motor_decay`."""
    return tuple([c + (w - c) * decay for w, c in zip(omega_rad_s, omega_cmd_rad_s)])


def rk4_body(
    state: State, wrenches: tuple[Wrench, Wrench, Wrench], params: PlantParams, wind_ned_m_s: Vec3, dt_s: float
) -> State:
    """One RK4 step of the rigid body with the rotor wrench at t, t + dt/2 and t + dt given;
    the quaternion is renormalised. No ground handling (see :func:`step`)."""
    w0, wm, w1 = wrenches
    half = 0.5 * dt_s
    k1 = body_derivatives(state, w0, params, wind_ned_m_s)
    k2 = body_derivatives([y + half * d for y, d in zip(state, k1)], wm, params, wind_ned_m_s)
    k3 = body_derivatives([y + half * d for y, d in zip(state, k2)], wm, params, wind_ned_m_s)
    k4 = body_derivatives([y + dt_s * d for y, d in zip(state, k3)], w1, params, wind_ned_m_s)
    h = dt_s / 6.0
    s = [si + h * (a + 2.0 * (b + c) + d) for si, a, b, c, d in zip(state, k1, k2, k3, k4)]
    qw, qx, qy, qz = s[IQW], s[IQX], s[IQY], s[IQZ]
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    s[IQW], s[IQX], s[IQY], s[IQZ] = qw * n, qx * n, qy * n, qz * n
    return tuple(s)


def net_down_force_n(state: State, wrench: Wrench, params: PlantParams, wind_ned_m_s: Vec3 = ZERO3) -> float:
    """Net force along NED +z (down) on the vehicle: gravity + rotors + drag, N."""
    _, _, _, _, _, vz, qw, qx, qy, qz = state[:10]
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    thrust_down = r20 * wrench[0] + r21 * wrench[1] + r22 * wrench[2]
    return params.mass_kg * params.gravity_m_s2 + thrust_down - params.linear_drag_n_s_m * (vz - wind_ned_m_s[2])


def is_resting(state: State, wrench: Wrench, params: PlantParams, wind_ned_m_s: Vec3 = ZERO3) -> bool:
    """True when the ground holds the vehicle: at or below z = 0, not climbing, and the net
    vertical force does not lift it."""
    return (
        params.ground
        and state[IZ] >= 0.0
        and state[IVZ] >= 0.0
        and net_down_force_n(state, wrench, params, wind_ned_m_s) >= 0.0
    )


def rest_on_ground(state: State) -> State:
    """The state held by the ground: z = 0, at rest, roll and pitch levelled, yaw kept."""
    qw, qx, qy, qz = state[IQW : IQZ + 1]
    if qx != 0.0 or qy != 0.0:
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
    return (state[IX], state[IY], 0.0, 0.0, 0.0, 0.0, qw, qx, qy, qz, 0.0, 0.0, 0.0)


def step(
    state: State,
    omega_rad_s: tuple[float, ...],
    omega_cmd_rad_s: tuple[float, ...],
    params: PlantParams,
    wind_ned_m_s: Vec3,
    dt_s: float,
) -> tuple[State, tuple[float, ...]]:
    """Advance the plant by ``dt_s`` with a constant (already clamped) rotor command.

    Returns (new state, new rotor speeds). Rotor speeds follow the exact lag; the body is RK4
    with the exact rotor speeds at the stage times; the ground is applied as described in the
    module docstring.
    """
    global _last_end_wrench
    tau = params.motor_time_constant_s
    decay_mid, decay_end = _decays(tau, dt_s)
    # the wrench at the end of the last step is this step's start wrench when the rotor speeds
    # are that step's result (the same tuple) on the same airframe: reuse it, bit for bit
    last = _last_end_wrench
    if last is not None and last[0] is omega_rad_s and last[1] is params:
        wrench0 = last[2]
    else:
        wrench0 = body_wrench(omega_rad_s, params)
    omega_mid = rotor_speeds_after(omega_rad_s, omega_cmd_rad_s, decay_mid)
    omega_end = rotor_speeds_after(omega_rad_s, omega_cmd_rad_s, decay_end)
    if is_resting(state, wrench0, params, wind_ned_m_s):
        return rest_on_ground(state), omega_end
    wrench1 = body_wrench(omega_end, params)
    _last_end_wrench = (omega_end, params, wrench1)  # one tuple: read and written atomically
    new = rk4_body(state, (wrench0, body_wrench(omega_mid, params), wrench1), params, wind_ned_m_s, dt_s)
    if params.ground and new[IZ] > 0.0:
        s = list(new)
        s[IZ] = 0.0
        if s[IVZ] > 0.0:
            s[IVZ] = 0.0
        new = tuple(s)
    return new, omega_end


def hover_omega_squared(
    params: PlantParams, quat_wxyz: tuple[float, float, float, float], wind_ned_m_s: Vec3 = ZERO3
) -> tuple[tuple[float, ...], float]:
    """Ω² per rotor that holds the vehicle still at attitude ``quat_wxyz`` (least squares on the
    per-rotor model; drag of a steady wind included). Returns (Ω², residual norm of the wrench)."""
    import numpy as np

    qw, qx, qy, qz = quat_wxyz
    # required rotor force in NED cancels gravity and the drag of the wind on a still body
    need_ned = np.array(
        [
            -params.linear_drag_n_s_m * wind_ned_m_s[0],
            -params.linear_drag_n_s_m * wind_ned_m_s[1],
            -params.linear_drag_n_s_m * wind_ned_m_s[2] - params.mass_kg * params.gravity_m_s2,
        ]
    )
    rot = np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )
    target = np.concatenate([rot.T @ need_ned, np.zeros(3)])
    a = np.array(params.rotor_coeffs, dtype=float).T  # 6 × n
    sol, *_ = np.linalg.lstsq(a, target, rcond=None)
    return tuple(float(v) for v in sol), float(np.linalg.norm(a @ sol - target))


def ned_to_body(quat_wxyz, v_ned: Vec3) -> Vec3:
    """``Rᵀ(q)·v``: a NED vector in body FRD (q rotates body into NED, hexlink.core.frames)."""
    qw, qx, qy, qz = quat_wxyz
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    x, y, z = v_ned
    return (r00 * x + r10 * y + r20 * z, r01 * x + r11 * y + r21 * z, r02 * x + r12 * y + r22 * z)


def acceleration_ned(state: State, omega_rad_s, params: PlantParams, wind_ned_m_s: Vec3) -> Vec3:
    """The acceleration (NED, m/s²) in ``state`` with these rotor speeds: the state's own
    derivative, or exactly 0 while the ground holds the vehicle (:func:`is_resting`)."""
    wrench = body_wrench(omega_rad_s, params)
    if is_resting(state, wrench, params, wind_ned_m_s):
        return (0.0, 0.0, 0.0)
    d = body_derivatives(state, wrench, params, wind_ned_m_s)
    return (d[IVX], d[IVY], d[IVZ])


def specific_force_frd(state: State, omega_rad_s, params: PlantParams, wind_ned_m_s: Vec3) -> Vec3:
    """What an accelerometer reads (body FRD, m/s²): ``Rᵀ·(a − g)``, g = (0, 0, g) NED — so
    exactly ``Rᵀ·(0, 0, −g)`` at rest."""
    a = acceleration_ned(state, omega_rad_s, params, wind_ned_m_s)
    return ned_to_body(state[IQW : IQZ + 1], (a[0], a[1], a[2] - params.gravity_m_s2))
