"""Ground-station demands, validated (pure): MAVLink setpoint messages → :class:`Setpoint`.

Each function returns ``(new_setpoint, None)`` or ``(None, reason)``; the reason is short
enough for a STATUSTEXT (≤ 50 characters). Nothing here touches a socket.
"""

from __future__ import annotations

import math
from dataclasses import replace

from hexlink.config import GeofenceConfig
from hexlink.core.control import Setpoint
from hexlink.core.frames import quat_to_euler
from hexlink.link.codec import dialect as mav

MAV_FRAME_LOCAL_NED = mav.MAV_FRAME_LOCAL_NED
#: SET_POSITION_TARGET_LOCAL_NED type_mask bits: any of x, y, z ignored → refused; yaw optional.
POS_IGNORE_XYZ = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
POS_IGNORE_YAW = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
#: SET_ATTITUDE_TARGET type_mask bit: attitude ignored → refused.
ATT_IGNORE_ATTITUDE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def position_target(
    current: Setpoint, frame: int, type_mask: int, x: float, y: float, z: float, yaw: float, fence: GeofenceConfig
) -> tuple[Setpoint | None, str | None]:
    """SET_POSITION_TARGET_LOCAL_NED → setpoint (x, y, z, and yaw unless ignored)."""
    if frame != MAV_FRAME_LOCAL_NED:
        return None, f"rejected: position frame {frame} unsupported"
    if type_mask & POS_IGNORE_XYZ:
        return None, "rejected: position target ignores position"
    if not _finite(x, y, z):
        return None, "rejected: position not finite"
    for v, lo, hi, name in zip((x, y, z), fence.min_ned_m, fence.max_ned_m, "xyz"):
        if not lo <= v <= hi:
            return None, f"rejected: {name}={v:.6g} m outside geofence"
    sp = replace(current, position_ned_m=(float(x), float(y), float(z)))
    if not type_mask & POS_IGNORE_YAW:
        if not _finite(yaw) or abs(yaw) > 2 * math.pi:
            return None, "rejected: yaw not finite or > 2 pi"
        sp = replace(sp, yaw_rad=float(yaw))
    return sp, None


def attitude_target(
    current: Setpoint,
    type_mask: int,
    q: tuple[float, float, float, float],
    max_tilt_rad: float,
    tilt_limits_rad: tuple[float, float, float, float] | None = None,
) -> tuple[Setpoint | None, str | None]:
    """SET_ATTITUDE_TARGET → roll, pitch, yaw setpoint (rates and thrust ignored).

    Refused beyond ``max_tilt_rad`` either way, and beyond the airframe's per-direction limits
    ``tilt_limits_rad`` = (nose up, nose down, roll right, roll left), rad, when given."""
    if type_mask & ATT_IGNORE_ATTITUDE:
        return None, "rejected: attitude target ignores attitude"
    if not _finite(*q):
        return None, "rejected: quaternion not finite"
    n = math.sqrt(sum(c * c for c in q))
    if abs(n - 1.0) > 0.1:
        return None, f"rejected: quaternion norm {n:.3g} not 1"
    roll, pitch, yaw = quat_to_euler(tuple(c / n for c in q))
    if abs(roll) > max_tilt_rad or abs(pitch) > max_tilt_rad:
        return None, f"rejected: tilt over {math.degrees(max_tilt_rad):.0f} deg"
    if tilt_limits_rad is not None:
        up, down, right, left = tilt_limits_rad
        for what, angle, limit in (
            ("nose up", pitch, up),
            ("nose down", -pitch, down),
            ("roll right", roll, right),
            ("roll left", -roll, left),
        ):
            if angle > limit + 1e-9:
                return None, f"rejected: {what} over {math.degrees(limit):.1f} deg"
    return replace(current, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw), None
