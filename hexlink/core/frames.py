"""Frame, DOF and quaternion conventions — written once, imported everywhere.

- World frame: local NED (x north, y east, z down), metres.
- Body frame: FRD (x forward, y right, z down).
- Quaternions are ``(w, x, y, z)`` numpy arrays, rotating body vectors into NED:
  ``v_ned = R(q) @ v_body``; ``(1, 0, 0, 0)`` is level with the nose north.
- Euler angles (roll φ about body x, pitch θ about body y, yaw ψ about body z),
  ZYX order, right-hand positive: nose up = +θ, right side down = +φ, nose right = +ψ.
- The patent's DOF order, used for every 6-vector of virtual controls and every
  row of B / M_rel / Map: x, y, z, θ (pitch), φ (roll), ψ (yaw).
  Note the moment rows are therefore ordered (M_y, M_x, M_z) in body axes.
"""

from __future__ import annotations

import math

import numpy as np

#: DOF names in the patent's order (index j-1 for DOF j = 1..6).
DOF_NAMES: tuple[str, ...] = ("x", "y", "z", "pitch", "roll", "yaw")
DOF_INDEX: dict[str, int] = {name: i for i, name in enumerate(DOF_NAMES)}
#: For each DOF row, which body-frame wrench component it is:
#: 0..2 force (x, y, z), 3..5 moment (x, y, z). Pitch is the moment about body y.
DOF_TO_WRENCH: tuple[int, ...] = (0, 1, 2, 4, 3, 5)

GRAVITY_M_S2 = 9.80665
#: Gravity vector in NED.
GRAVITY_NED = np.array([0.0, 0.0, GRAVITY_M_S2])


def wrench_to_dof(force_frd: np.ndarray, moment_frd: np.ndarray) -> np.ndarray:
    """Body force (N) and moment (N·m), FRD, as a 6-vector in the patent's DOF order."""
    return np.array([force_frd[0], force_frd[1], force_frd[2], moment_frd[1], moment_frd[0], moment_frd[2]])


def dof_to_wrench(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`wrench_to_dof`: returns (force_frd_n, moment_frd_n_m)."""
    return np.array([u[0], u[1], u[2]]), np.array([u[4], u[3], u[5]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (same rotation)."""
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError("quaternion has zero or non-finite norm")
    q = q / n
    return -q if q[0] < 0 else q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R (body FRD → NED) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Quaternion (w, x, y, z) from ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in radians of a unit quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(s)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, rad) of a unit quaternion, shortest way round."""
    q = quat_normalize(q)
    v = q[1:]
    s = math.sqrt(float(v @ v))
    if s < 1e-12:
        return 2.0 * v
    angle = 2.0 * math.atan2(s, q[0])
    return v * (angle / s)


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-π, π)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi
