"""The bundled simulator playing an autopilot (pure): arming and stream rates, as a real
flight controller answers them on the vehicle link.

- COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM → COMMAND_ACK (ACCEPTED, or DENIED when the
  scenario says ``autopilot_refuse_arm``); the armed state goes into the HEARTBEAT's base_mode.
- COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL for ATTITUDE_QUATERNION / LOCAL_POSITION_NED →
  ACCEPTED and the feedback period follows (a whole number of physics steps, the nearest to the
  interval asked); ESC telemetry ids → ACCEPTED (it rides with the feedback); others →
  UNSUPPORTED. param2 = −1 (disable) → DENIED: the feedback pair cannot be switched off.
- COMMAND_LONG MAV_CMD_DO_SET_MODE → ACCEPTED; param2 goes into the HEARTBEAT's custom_mode.
- TIMESYNC (tc1 = 0) → TIMESYNC with tc1 = the time since boot in ns, ts1 echoed
  (:meth:`sitl.vehicle.VehicleProtocol.on_timesync`), as ArduPilot answers.
- Scenario events at simulated times: ``autopilot_disarm_at_s`` (it disarms itself, as
  ArduPilot does on a failsafe) and ``autopilot_reboot_at_s`` (disarmed, time_boot_ms restarts
  from 0 — the physics goes on).

Like ArduPilot with RC overrides, the simulator applies motor commands armed or not: the
daemon's own interlock is what is tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexlink.link.codec import dialect as mav

FEEDBACK_IDS = (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
RIDING_IDS = (mav.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, mav.MAVLINK_MSG_ID_ESC_TELEMETRY_5_TO_8)


@dataclass
class AutopilotRole:
    """Arming state, boot clock and the feedback period asked for (in physics steps)."""

    physics_rate_hz: float
    steps_per_feedback: int
    refuse_arm: bool = False
    disarm_at_s: float | None = None
    reboot_at_s: float | None = None
    armed: bool = False
    boot_offset_ms: int = 0  # plant time at the last reboot (time_boot_ms = plant ms − this)
    reboots: int = 0
    custom_mode: int = 0  # MAV_CMD_DO_SET_MODE param2, reported in HEARTBEAT.custom_mode

    def base_mode(self) -> int:
        return mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0

    def boot_ms(self, plant_ms: int) -> int:
        return plant_ms - self.boot_offset_ms

    def on_command(self, msg) -> list:
        """Replies (messages) to one COMMAND_LONG addressed to us."""
        cmd = msg.command
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0 and self.refuse_arm:
                result = mav.MAV_RESULT_DENIED
            elif msg.param1 in (0.0, 1.0):
                self.armed = msg.param1 == 1.0
                result = mav.MAV_RESULT_ACCEPTED
            else:
                result = mav.MAV_RESULT_DENIED
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._interval(int(msg.param1), msg.param2)
        elif cmd == mav.MAV_CMD_DO_SET_MODE and math.isfinite(msg.param2) and 0 <= msg.param2 < 2**32:
            self.custom_mode = int(msg.param2)  # any mode: the simulator flies the same in all
            result = mav.MAV_RESULT_ACCEPTED
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        return [mav.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())]

    def _interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id in RIDING_IDS:
            return mav.MAV_RESULT_ACCEPTED
        if msg_id not in FEEDBACK_IDS:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:  # "default rate": keep what we have
            return mav.MAV_RESULT_ACCEPTED
        if not interval_us > 0:
            return mav.MAV_RESULT_DENIED
        steps = round(interval_us * 1e-6 * self.physics_rate_hz)
        self.steps_per_feedback = max(1, steps)
        return mav.MAV_RESULT_ACCEPTED

    def on_time(self, t_s: float, plant_ms: int) -> str | None:
        """Scenario events due at simulated time ``t_s``; returns what happened (for the log)."""
        if self.disarm_at_s is not None and t_s >= self.disarm_at_s:
            self.disarm_at_s = None
            self.armed = False
            return "autopilot disarmed itself (scenario)"
        if self.reboot_at_s is not None and t_s >= self.reboot_at_s:
            self.reboot_at_s = None
            self.armed = False
            self.boot_offset_ms = plant_ms
            self.reboots += 1
            return "autopilot rebooted (scenario)"
        return None
