"""The scripted ground station: timed setpoints, arming and the trace of what happened.

Shared by the two ways to fly a mission: :class:`sitl.mission.Mission` (the real daemon process
over loopback UDP) and :class:`sitl.inprocess.InProcessFlight` (the daemon's session and the
simulator in one process, no sockets). Subclasses provide :meth:`send` and call
:meth:`_on_period` after each physics period, before that period's feedback goes out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from hexlink.core.frames import euler_to_quat, quat_to_euler
from hexlink.link.codec import dialect as mav

#: The ground station's ids: system 255 (the GCS convention; MAVLink has no enum for system
#: ids) and component MAV_COMP_ID_MISSIONPLANNER (190).
GCS_SYSTEM, GCS_COMPONENT = 255, mav.MAV_COMP_ID_MISSIONPLANNER
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw used; velocity, acceleration and
#: yaw rate ignored (= 2552; force/accel flag clear).
POSITION_YAW_MASK = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
#: The same with yaw ignored too: position only (= 3576).
POSITION_ONLY_MASK = POSITION_YAW_MASK | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
#: SET_ATTITUDE_TARGET type_mask: attitude used; body rates and throttle ignored (= 71).
ATTITUDE_ONLY_MASK = (
    mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
)
#: HEARTBEAT.mavlink_version: 3 for every MAVLink since 1.0 (the spec fixes the value; pymavlink has no enum).
HEARTBEAT_MAVLINK_VERSION = 3


@dataclass
class Trace:
    """What happened, one row per feedback period (true state from the simulator)."""

    t_s: list[float] = field(default_factory=list)
    pose: list[np.ndarray] = field(default_factory=list)  # DOF order: x, y, z, pitch, roll, yaw
    setpoint: list[np.ndarray] = field(default_factory=list)
    omega: list[tuple[float, ...]] = field(default_factory=list)
    omega_cmd: list[tuple[float, ...]] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self.t_s), np.array(self.pose), np.array(self.setpoint), np.array(self.omega))


class GroundStationScript:
    """Schedule ground-station actions at simulated times; record the trace.

    ``cfg``: the daemon's config (its ids are the targets). ``gcs_heartbeat_period_s``: the
    scripted ground station's HEARTBEAT period in simulated time (None: only one, at start).
    """

    def __init__(self, cfg, gcs_heartbeat_period_s: float | None = 1.0):
        self.cfg = cfg
        self.trace = Trace()
        self.gcs_messages: list[Any] = []
        self.gcs_heartbeat_period_s = gcs_heartbeat_period_s
        self._actions: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = 0
        self._setpoint = np.zeros(6)
        self._next_heartbeat_t = 0.0
        #: ``fn(plant)`` called each period after the script's own work (before the feedback goes out)
        self.period_hooks: list[Callable[[Any], None]] = []

    # -- what subclasses provide
    def send(self, msg) -> None:
        raise NotImplementedError

    def _after_actions(self) -> None:
        """Called after scheduled actions were sent (the UDP mission waits for the daemon)."""

    def _heartbeat_ready(self) -> bool:
        return True

    def on_gcs_message(self, msg) -> None:
        """Every message the daemon sends the ground station comes through here (a public seam:
        override it to observe arrivals; call super() to keep :attr:`gcs_messages`)."""
        self.gcs_messages.append(msg)

    # -- scheduling
    def at(self, t_s: float, action: Callable[[], None]) -> None:
        """Schedule ``action`` (a call of :meth:`send` etc.) at simulated time ``t_s``."""
        self._seq += 1
        self._actions.append((t_s, self._seq, action))
        self._actions.sort()

    def arm(self, t_s: float, arm: bool = True) -> None:
        link = self.cfg.link
        self.at(
            t_s,
            lambda: self.send(
                mav.MAVLink_command_long_message(
                    link.system_id,
                    link.component_id,
                    mav.MAV_CMD_COMPONENT_ARM_DISARM,
                    0,
                    1.0 if arm else 0.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            ),
        )

    def goto(self, t_s: float, x: float, y: float, z: float, yaw_deg: float | None = None) -> None:
        link = self.cfg.link

        def act() -> None:
            mask = POSITION_ONLY_MASK if yaw_deg is None else POSITION_YAW_MASK
            yaw = 0.0 if yaw_deg is None else math.radians(yaw_deg)
            self._setpoint[0:3] = (x, y, z)
            if yaw_deg is not None:
                self._setpoint[5] = yaw
            self.send(
                mav.MAVLink_set_position_target_local_ned_message(
                    0,
                    link.system_id,
                    link.component_id,
                    mav.MAV_FRAME_LOCAL_NED,
                    mask,
                    x,
                    y,
                    z,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    yaw,
                    0,
                )
            )

        self.at(t_s, act)

    def attitude(self, t_s: float, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        link = self.cfg.link

        def act() -> None:
            q = euler_to_quat(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
            self._setpoint[3:6] = (math.radians(pitch_deg), math.radians(roll_deg), math.radians(yaw_deg))
            self.send(
                mav.MAVLink_set_attitude_target_message(
                    0, link.system_id, link.component_id, ATTITUDE_ONLY_MASK, [float(c) for c in q], 0, 0, 0, 0
                )
            )

        self.at(t_s, act)

    def gcs_heartbeat(self):
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_UNINIT, HEARTBEAT_MAVLINK_VERSION
        )

    # -- each period
    def _on_period(self, plant) -> None:
        t = plant.t_s
        acted = False
        while self._actions and self._actions[0][0] <= t + 1e-9:
            _, _, action = self._actions.pop(0)
            action()
            acted = True
        period = self.gcs_heartbeat_period_s
        if period is not None and self._heartbeat_ready() and t >= self._next_heartbeat_t:
            self._next_heartbeat_t = t + period
            self.send(self.gcs_heartbeat())
        if acted:
            self._after_actions()
        s = plant.state
        roll, pitch, yaw = quat_to_euler(s[6:10])
        self.trace.t_s.append(t)
        self.trace.pose.append(np.array([s[0], s[1], s[2], pitch, roll, yaw]))
        self.trace.setpoint.append(self._setpoint.copy())
        self.trace.omega.append(tuple(plant.omega))
        self.trace.omega_cmd.append(tuple(plant.omega_cmd))
        for hook in self.period_hooks:
            hook(plant)

    def statustexts(self) -> list[str]:
        return [m.text for m in self.gcs_messages if m.get_type() == "STATUSTEXT"]
