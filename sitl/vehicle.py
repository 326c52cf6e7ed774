"""The simulated vehicle's MAVLink face without I/O: what it sends each feedback period and
how it answers what it receives (see :mod:`sitl.server` for the UDP endpoint around it, and
:mod:`sitl.inprocess` for a flight with no sockets at all).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from hexlink.link.codec import Codec, dialect
from hexlink.service.logs import RateLimiter
from sitl.autopilot import AutopilotRole
from sitl.plant import Plant

log = logging.getLogger("sitl.server")

SYSTEM_ID = 1
COMPONENT_ID = 1
LOG_REPEAT_S = 5.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


@dataclass
class SimStats:
    """What the endpoint did (bad input is in the codec's stats)."""

    commands: int = 0  #: accepted SET_ACTUATOR_CONTROL_TARGET
    rejected_commands: int = 0  #: wrong target or group
    nonfinite_controls: int = 0  #: NaN / ±inf controls, each treated as 0
    feedback_sent: int = 0  #: LOCAL_POSITION_NED + ATTITUDE_QUATERNION pairs (incl. resends)
    resent_feedback: int = 0
    heartbeats_sent: int = 0
    send_failures: int = 0
    realtime_overruns: int = 0


def targets_us(msg) -> bool:
    """Target (1, 1), (1, 0) or (0, 0): our component, our system's broadcast, or everyone."""
    ts, tc = msg.target_system, msg.target_component
    return (ts == SYSTEM_ID and tc in (COMPONENT_ID, 0)) or (ts == 0 and tc == 0)


class VehicleProtocol:
    """Plant + codec + the autopilot role: messages in, frames out. No sockets, no clock."""

    def __init__(self, plant: Plant, omega_max_rad_s: float, *, esc_telemetry: bool = False, physics_rate_hz: float):
        self.plant = plant
        self.omega_max_rad_s = omega_max_rad_s
        self.esc_telemetry = esc_telemetry
        self.codec = Codec(SYSTEM_ID, COMPONENT_ID)
        self.stats = SimStats()
        sc = plant.scenario
        self.autopilot = AutopilotRole(
            physics_rate_hz,
            plant.steps_per_feedback,
            refuse_arm=sc.autopilot_refuse_arm,
            disarm_at_s=sc.autopilot_disarm_at_s,
            reboot_at_s=sc.autopilot_reboot_at_s,
        )
        self._limiter = RateLimiter(LOG_REPEAT_S)
        self.now_s = 0.0  # the caller's clock, for the log limiter only

    def warn(self, key: str, msg: str, *args: object) -> None:
        """Rate-limited warning: at most one line per ``key`` per LOG_REPEAT_S."""
        n = self._limiter.add(key, 1, self.now_s)
        if n > 1:
            log.warning(msg + " (%d more since last report)", *args, n - 1)
        elif n == 1:
            log.warning(msg, *args)

    # -- out ------------------------------------------------------------------------------
    def heartbeat(self) -> bytes:
        self.stats.heartbeats_sent += 1
        return self.codec.encode(
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_HEXAROTOR,
                dialect.MAV_AUTOPILOT_GENERIC,
                self.autopilot.base_mode(),
                self.autopilot.custom_mode,
                dialect.MAV_STATE_ACTIVE,
                3,
            )
        )

    def scenario_events(self) -> bytes:
        """Autopilot events due now (self-disarm, reboot): a HEARTBEAT with the new state, or b""."""
        event = self.autopilot.on_time(self.plant.t_s, self.plant.time_boot_ms)
        if event is None:
            return b""
        log.info("%s at t = %.3f s", event, self.plant.t_s)
        return self.heartbeat()

    def feedback(self) -> bytes:
        """One datagram: LOCAL_POSITION_NED, (ESC_TELEMETRY_1_TO_4, _5_TO_8,) ATTITUDE_QUATERNION.

        The rotor speeds go before ATTITUDE_QUATERNION, which triggers the peer's control tick,
        so a daemon using measured speeds (module 110) sees this period's, not the last one's.
        """
        fb = self.plant.feedback()
        t = self.autopilot.boot_ms(fb.time_boot_ms) & 0xFFFFFFFF
        p, v, q, w = fb.position_ned_m, fb.velocity_ned_m_s, fb.quat_wxyz, fb.rate_frd_rad_s
        enc = self.codec.encode_new
        data = enc(dialect.MAVLink_local_position_ned_message, t, p[0], p[1], p[2], v[0], v[1], v[2])
        if self.esc_telemetry:
            rpm = [min(65535, max(0, round(o * RAD_S_TO_RPM))) for o in fb.omega_rad_s]
            rpm += [0] * (8 - len(rpm))
            count = [self.stats.feedback_sent & 0xFFFF] * 4
            z4 = [0, 0, 0, 0]
            data += enc(dialect.MAVLink_esc_telemetry_1_to_4_message, z4, z4, z4, z4, rpm[0:4], count)
            data += enc(dialect.MAVLink_esc_telemetry_5_to_8_message, z4, z4, z4, z4, rpm[4:8], count)
        data += enc(
            dialect.MAVLink_attitude_quaternion_message,
            t,
            q[0],
            q[1],
            q[2],
            q[3],
            w[0],
            w[1],
            w[2],
            (0.0, 0.0, 0.0, 0.0),
        )
        self.stats.feedback_sent += 1
        return data

    # -- in -------------------------------------------------------------------------------
    def controls_to_omega(self, controls: list[float]) -> tuple[float, ...]:
        out = []
        for c in controls[:6]:
            if not math.isfinite(c):
                self.stats.nonfinite_controls += 1
                self.warn("nonfinite", "non-finite actuator control treated as 0")
                c = 0.0
            out.append(min(1.0, max(0.0, c)) * self.omega_max_rad_s)
        return tuple(out)

    def accept_command(self, msg) -> bool:
        """A SET_ACTUATOR_CONTROL_TARGET: True (and the rotor commands set) if it is for us."""
        if not targets_us(msg) or msg.group_mlx != 0:
            self.stats.rejected_commands += 1
            self.warn(
                "target",
                "SET_ACTUATOR_CONTROL_TARGET for target (%d, %d) group %d rejected",
                msg.target_system,
                msg.target_component,
                msg.group_mlx,
            )
            return False
        self.plant.set_command(self.controls_to_omega(list(msg.controls)))
        self.stats.commands += 1
        return True

    def on_timesync(self, msg) -> bytes:
        """A TIMESYNC request (tc1 = 0) answered as ArduPilot does: tc1 = the time since boot
        when it arrived (ns, the clock of time_boot_ms; never 0, which is a request), ts1
        echoed. Anything else (an answer): b""."""
        if msg.tc1 != 0:
            return b""
        boot_ns = round((self.plant.t_s * 1000.0 - self.autopilot.boot_offset_ms) * 1e6)
        return self.codec.encode(dialect.MAVLink_timesync_message(max(1, boot_ns), msg.ts1))

    def on_command(self, msg) -> bytes:
        """A COMMAND_LONG: answered as an autopilot would (COMMAND_ACK, and a HEARTBEAT with
        the new state when arming changed it); b"" if it is not for us."""
        if not targets_us(msg):
            return b""
        ap = self.autopilot
        was_armed = ap.armed
        data = b"".join(self.codec.encode(r) for r in ap.on_command(msg))
        self.plant.steps_per_feedback = ap.steps_per_feedback
        if ap.armed != was_armed:
            data += self.heartbeat()  # the new armed state at once, as ArduPilot does on arming
        return data
