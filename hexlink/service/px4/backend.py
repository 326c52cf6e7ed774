"""The daemon's PX4 back end: direct motor control over uXRCE-DDS (PX4 ≥ 1.15).

``[link] vehicle = "px4-dds"`` puts this in place of the vehicle's MAVLink link. The session
(:class:`~hexlink.link.session.DaemonSession`) stays what it is; this back end turns PX4's
DDS topics into the session's calls and the session's answers into PX4's topics:

==============================================  =====================================================
PX4 → daemon (``/fmu/out/...``)                 session
==============================================  =====================================================
``vehicle_odometry`` (one sample)               :meth:`~DaemonSession.feedback_sample` — one tick
``vehicle_status`` (arming_state, nav_state)    :meth:`~DaemonSession.autopilot_state` (like a HEARTBEAT)
``vehicle_command_ack`` (of the arm)            :meth:`~DaemonSession.autopilot_arm_result`
==============================================  =====================================================

==============================================  =====================================================
session → PX4 (``/fmu/in/...``)                 when
==============================================  =====================================================
``actuator_motors``                             once per tick (i.e. per odometry sample) while PX4 is
                                                in OFFBOARD: rotors 1..6 = Ω_cmd/Ω_max in [0, 1], NaN
                                                for 7..12; all NaN (motors stopped) unless the session
                                                drives the motors *and* PX4 reports armed. Not at all
                                                outside OFFBOARD: there PX4's own control allocator
                                                publishes that topic (and paces lockstep)
``offboard_control_mode`` (direct_actuator)     with the motor command, at most ``offboard_rate_hz``
                                                of PX4's time — so it stops when the session stops
                                                answering (failsafe "stop", daemon dead) and PX4's
                                                offboard-loss failsafe takes over after COM_OF_LOSS_T
``vehicle_command`` DO_SET_MODE (1, 6)          on a forwarded arm, if PX4 is not in OFFBOARD yet
                                                (param1 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 6 =
                                                PX4_CUSTOM_MAIN_MODE_OFFBOARD)
``vehicle_command`` COMPONENT_ARM_DISARM        once PX4 is in OFFBOARD (its ack, or vehicle_status
                                                showing it); and on a disarm
==============================================  =====================================================

For the session "armed" means PX4's ``arming_state`` is ARMED *and* its ``nav_state`` is
OFFBOARD: PX4 leaving OFFBOARD (its failsafe, a pilot's switch) or disarming is the session's
autopilot-disarmed path ("autopilot disarmed"), with a log line saying which of the two.

Odometry (``msg/versioned/VehicleOdometry.msg``): ``pose_frame`` must be NED (FRD has an
arbitrary heading offset: rejected); velocity in NED or body FRD (rotated to NED with ``q``);
``q`` is w, x, y, z body → NED; ``angular_velocity`` body FRD, rad/s; ``timestamp_sample`` µs of
PX4's clock — or of the agent's Unix clock when PX4's timesync is on (UXRCE_DDS_SYNCT, the
default) — is the tick's time, counted from the first sample (a jump back of more than 1 s is a
restarted PX4: the count starts again). Outgoing timestamps are the newest PX4 timestamp
received, in the same clock (PX4's client maps them back). NaN fields (PX4's "invalid") go to the session, which rejects
and counts them; a sample not newer than the last one, or older than ``max_odometry_age_s``
when PX4 published it, is rejected here (``px4_odometry_stale``). A rejected sample is still
answered with the last motor command (PX4 in lockstep waits for it). Silence is the session's
feedback timeout (failsafe), as on MAVLink.

:class:`Px4Backend` is the protocol without I/O: it publishes through any object with
``publish(key, sample)`` (keys are the ``dds_topics.yaml`` names, e.g.
``/fmu/in/actuator_motors``) and is fed by :meth:`Px4Backend.receive`. :class:`DdsBus` is the
cyclonedds participant; :class:`Px4Link` makes it one of the daemon loop's links (a socket
pair the DDS listener writes to wakes the selector).
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from hexlink.service.px4 import msgs
from hexlink.service.transport import LinkCounters

log = logging.getLogger("hexlink.px4")

ODOMETRY = "/fmu/out/vehicle_odometry"
STATUS = "/fmu/out/vehicle_status"
ACK = "/fmu/out/vehicle_command_ack"
MOTORS = "/fmu/in/actuator_motors"
OFFBOARD = "/fmu/in/offboard_control_mode"
COMMAND = "/fmu/in/vehicle_command"
THRUST = "/fmu/in/vehicle_thrust_setpoint"
ATTITUDE_SP = "/fmu/in/vehicle_attitude_setpoint"
SUBSCRIBED = (ODOMETRY, STATUS, ACK)
PUBLISHED = (MOTORS, OFFBOARD, COMMAND, THRUST, ATTITUDE_SP)

VS = msgs.VehicleStatus
VC = msgs.VehicleCommand
VO = msgs.VehicleOdometry
#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (param1 of DO_SET_MODE)
CUSTOM_MODE_ENABLED = 1.0
#: PX4_CUSTOM_MAIN_MODE_OFFBOARD (px4_custom_mode.h; param2 of DO_SET_MODE)
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6.0
NAN = float("nan")
N_MOTORS = 6
#: an odometry sample this much older than the last one is PX4 restarted, not a stale sample (µs)
CLOCK_RESTART_US = 1_000_000
#: an arm step not answered within this much PX4 time is sent again (µs), at most RETRIES times
RETRY_US = 500_000
RETRIES = 5
_COMMAND_NAMES = {176: "DO_SET_MODE", 400: "COMPONENT_ARM_DISARM"}

_NAV_NAMES = {
    v: k.removeprefix("NAVIGATION_STATE_")
    for k, v in vars(VS).items()
    if k.startswith("NAVIGATION_STATE_") and isinstance(v, int)
}


def nav_state_name(nav_state: int) -> str:
    """PX4's name of a ``vehicle_status.nav_state`` (e.g. 14 → "OFFBOARD")."""
    return _NAV_NAMES.get(nav_state, str(nav_state))


def rotate_body_to_ned(q_wxyz, v_body) -> tuple[float, float, float]:
    """``R(q)·v``: a body-frame vector in NED, for a unit quaternion w, x, y, z (body → NED)."""
    w, x, y, z = q_wxyz
    vx, vy, vz = v_body
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def collective_thrust(controls) -> float:
    """The collective thrust PX4's allocator would have been asked for to give these motor
    commands, in PX4's normalised units (``vehicle_thrust_setpoint.xyz[2]`` is minus it): the
    mean of rotors 1..6's controls, NaN counted as 0. PX4 normalises its thrust axis so that a
    pure collective demand T sets every motor to T; with ``THR_MDL_FAC`` 0 (what
    ``hexlink export px4-params`` writes) PX4's motor command is that normalised thrust, so its
    land detector compares this number with ``MPC_THR_HOVER`` in the same units."""
    vals = [float(c) for c in list(controls)[:N_MOTORS]]
    return sum(c for c in vals if math.isfinite(c)) / N_MOTORS


def topic_name(key: str, namespace: str = "") -> str:
    """The DDS topic name on the wire of a ``dds_topics.yaml`` name in ``namespace``
    (``rt/`` prefix, the versioned suffix of :data:`msgs.TOPICS`)."""
    wire = msgs.TOPICS[key][0]
    return wire if not namespace else f"rt/{namespace}/{wire.removeprefix('rt/')}"


@dataclass
class LatencyStats:
    """Durations in µs (odometry taken → ActuatorMotors written), kept for percentiles."""

    samples_us: list[float] = field(default_factory=list)
    limit: int = 200_000

    def add(self, us: float) -> None:
        if len(self.samples_us) < self.limit:
            self.samples_us.append(us)

    def summary(self) -> dict[str, int]:
        s = sorted(self.samples_us)
        if not s:
            return {}
        pick = lambda p: int(s[min(len(s) - 1, int(p * len(s)))])  # noqa: E731
        return {"n": len(s), "p50": pick(0.50), "p99": pick(0.99), "max": int(s[-1])}


class Px4Backend:
    """PX4's side of the daemon, without I/O (see the module doc). Implements the session's
    ``VehicleBackend`` (:meth:`command`, :meth:`arm`); :meth:`attach` the session, then feed
    every DDS sample to :meth:`receive` with the time (s, the session's clock)."""

    def __init__(
        self,
        bus,
        *,
        offboard_rate_hz: float = 10.0,
        target_system_id: int = 1,
        source_system_id: int = 1,
        source_component_id: int = 191,
        max_odometry_age_s: float = 0.05,
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.bus = bus
        self.session = None
        self.offboard_period_us = 1e6 / offboard_rate_hz
        self.target_system_id = target_system_id
        self.source_system_id = source_system_id
        self.source_component_id = source_component_id
        self.max_odometry_age_us = max_odometry_age_s * 1e6
        self.clock = clock  # for the latency measurement only
        self.px4_armed = False
        self.nav_state: int | None = None
        self.px4_time_us = 0  #: PX4's clock: the newest timestamp it sent
        self.last_sample_us: int | None = None
        #: PX4's time of the session's t = 0 (µs): with timesync (UXRCE_DDS_SYNCT) PX4's
        #: timestamps are the agent's Unix time, too large for MAVLink's time_boot_ms
        self.origin_us: int | None = None
        self.last_offboard_us: int | None = None
        self.arm_step: str | None = None  # None, "mode" (waiting for OFFBOARD's ack), "arm"
        self.last_command: tuple | None = None  # (command, p1, p2, PX4 time sent µs, tries)
        self.last_controls = [NAN] * 12
        self.latency = LatencyStats()
        self.age = LatencyStats()  #: odometry timestamp − timestamp_sample, µs of PX4's time
        self.sample_age_s: float | None = None
        self._t_taken: float | None = None
        self.sent = {MOTORS: 0, OFFBOARD: 0, COMMAND: 0, THRUST: 0, ATTITUDE_SP: 0}
        self.last_q: tuple[float, float, float, float] | None = None  #: the latest odometry's attitude
        self.withheld_not_offboard = 0  #: ticks answered without ActuatorMotors: PX4 not in OFFBOARD
        #: this back end sent the arm PX4 is armed by (reset when PX4 reports disarmed)
        self.armed_by_us = False
        self.withheld_foreign_armed = 0  #: ticks with nothing published: PX4 armed by someone else

    def attach(self, session) -> None:
        self.session = session

    # ------------------------------------------------------------------ in
    def receive(self, key: str, sample, now_s: float, taken_s: float | None = None) -> None:
        """One sample of the subscribed topic ``key``. ``taken_s``: when it was read (``clock``),
        the start of the latency measurement."""
        if key == ODOMETRY:
            self._t_taken = taken_s if taken_s is not None else self.clock()
            self._odometry(sample, now_s)
            self._t_taken = None
        elif key == STATUS:
            self._status(sample, now_s)
        elif key == ACK:
            self._ack(sample, now_s)

    def _count(self, name: str) -> None:
        self.session.counters.count(name)

    def _odometry(self, o, now_s: float) -> None:
        self.px4_time_us = max(self.px4_time_us, int(o.timestamp))
        why = None
        if o.pose_frame != VO.POSE_FRAME_NED:
            why = "px4_odometry_frame"
        elif o.velocity_frame not in (VO.VELOCITY_FRAME_NED, VO.VELOCITY_FRAME_BODY_FRD):
            why = "px4_odometry_frame"
        elif self.last_sample_us is not None and o.timestamp_sample + CLOCK_RESTART_US < self.last_sample_us:
            log.warning(
                "PX4's clock went back %.1f s (a restarted PX4): the tick clock starts again",
                (self.last_sample_us - o.timestamp_sample) / 1e6,
            )
            self._count("px4_clock_restart")
            self.origin_us = None
            self.last_sample_us = None
        elif self.last_sample_us is not None and o.timestamp_sample <= self.last_sample_us:
            why = "px4_odometry_stale"
        elif o.timestamp - o.timestamp_sample > self.max_odometry_age_us:
            why = "px4_odometry_stale"
        if why is not None:
            self.session.counters.feedback_rejected += 1
            self._count(why)
            log.warning(
                "PX4 odometry rejected (%s): pose_frame %d, velocity_frame %d, sample %d µs, published %d µs",
                why.removeprefix("px4_odometry_"),
                o.pose_frame,
                o.velocity_frame,
                o.timestamp_sample,
                o.timestamp,
            )
            self._publish_motors(self.last_controls, int(o.timestamp_sample))  # answer it: lockstep waits
            return
        self.last_sample_us = int(o.timestamp_sample)
        self.age.add(float(o.timestamp - o.timestamp_sample))
        self.sample_age_s = (o.timestamp - o.timestamp_sample) / 1e6  #: the latest, for the session's report
        if self.origin_us is None:
            self.origin_us = self.last_sample_us - 1000  # the first tick at t = 1 ms
        q = tuple(float(c) for c in o.q)
        self.last_q = q
        vel = tuple(float(c) for c in o.velocity)
        if o.velocity_frame == VO.VELOCITY_FRAME_BODY_FRD:
            vel = rotate_body_to_ned(q, vel)
        self.session.feedback_sample(
            (self.last_sample_us - self.origin_us) // 1000,
            tuple(float(c) for c in o.position),
            vel,
            q,
            tuple(float(c) for c in o.angular_velocity),
            now_s,
        )

    @property
    def offboard_armed(self) -> bool:
        """PX4 armed in OFFBOARD: the only state in which motor commands are sent."""
        return self.px4_armed and self.nav_state == VS.NAVIGATION_STATE_OFFBOARD

    def _status(self, s, now_s: float) -> None:
        self.px4_time_us = max(self.px4_time_us, int(s.timestamp))
        was = self.offboard_armed
        was_nav = self.nav_state
        was_armed = self.px4_armed
        self.px4_armed = s.arming_state == VS.ARMING_STATE_ARMED
        if was_armed and not self.px4_armed:
            self.armed_by_us = False  # the next arm must be ours again
        self.nav_state = int(s.nav_state)
        if s.system_id:
            self.target_system_id = int(s.system_id)
        if was_nav is not None and was_nav != self.nav_state:
            log.info("PX4 nav_state %s -> %s", nav_state_name(was_nav), nav_state_name(self.nav_state))
        if was and not self.offboard_armed:
            if not self.px4_armed:
                log.warning("PX4 disarmed (latest_disarming_reason %d): stop commanding", s.latest_disarming_reason)
            else:
                log.warning(
                    "PX4 nav_state left OFFBOARD (now %s, failsafe %s): stop commanding",
                    nav_state_name(self.nav_state),
                    bool(s.failsafe),
                )
        if self.arm_step == "mode" and self.nav_state == VS.NAVIGATION_STATE_OFFBOARD:
            self.arm_step = "arm"  # in OFFBOARD: arm, whether or not DO_SET_MODE's ack came through
            self._command(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0)
        self.session.autopilot_state(now_s, self.offboard_armed)
        if self.arm_step == "arm" and self.offboard_armed and self.session.pending_arm is None:
            self.arm_step = None

    def _ack(self, a, now_s: float) -> None:
        if a.target_system not in (0, self.source_system_id):
            return
        if a.command == VC.VEHICLE_CMD_DO_SET_MODE and self.arm_step == "mode":
            if a.result == msgs.VehicleCommandAck.VEHICLE_CMD_RESULT_IN_PROGRESS:
                return
            if a.result != msgs.VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED:
                log.warning("PX4 refused OFFBOARD (result %d): arm refused", a.result)
                self.arm_step = None
                self.session.autopilot_arm_result(int(a.result), now_s)
                return
            if self.nav_state == VS.NAVIGATION_STATE_OFFBOARD:
                self.arm_step = "arm"
                self._command(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0)
            # else: accepted; the arm follows when vehicle_status shows OFFBOARD
        elif a.command == VC.VEHICLE_CMD_COMPONENT_ARM_DISARM:
            if a.result != msgs.VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED:
                log.warning("PX4 answered arm/disarm with result %d", a.result)
            if self.arm_step == "arm":
                self.session.autopilot_arm_result(int(a.result), now_s)
                if a.result != msgs.VehicleCommandAck.VEHICLE_CMD_RESULT_IN_PROGRESS:
                    self.arm_step = None

    # ------------------------------------------------------------------ out (VehicleBackend)
    def command(self, t_ms: int, controls: list[float], armed: bool) -> None:
        """The session's answer to one tick: OffboardControlMode when due, then ActuatorMotors."""
        self._retry_due()
        sample_us = self.last_sample_us if self.last_sample_us is not None else t_ms * 1000
        if armed and not self.offboard_armed:
            self._count("px4_motors_withheld")  # the session drives, PX4 has not armed in OFFBOARD
        out = [NAN] * 12
        if armed and self.offboard_armed:
            for i in range(N_MOTORS):
                c = float(controls[i])
                out[i] = min(max(c, 0.0), 1.0) if math.isfinite(c) else 0.0
        self.last_controls = out
        self._publish_motors(out, sample_us)

    def arm(self, arm: bool) -> None:
        """Arm: switch to OFFBOARD first (unless PX4 is there), then COMPONENT_ARM_DISARM on
        its acknowledgement. Disarm: COMPONENT_ARM_DISARM 0 at once."""
        if not arm:
            self.arm_step = None
            self._command(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM, 0.0)
            return
        self.armed_by_us = True
        if self.nav_state == VS.NAVIGATION_STATE_OFFBOARD:
            self.arm_step = "arm"
            self._command(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM, 1.0)
        else:
            self.arm_step = "mode"
            self._command(VC.VEHICLE_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, PX4_CUSTOM_MAIN_MODE_OFFBOARD)

    def _retry_due(self) -> None:
        """Repeat the pending step of an arm (a VehicleCommand can be lost, e.g. sent before DDS
        matched PX4's reader) every :data:`RETRY_US` of PX4's time, at most :data:`RETRIES` times;
        the session's arm timeout ends it otherwise."""
        if self.arm_step is None or self.last_command is None:
            return
        if self.session.pending_arm is None:  # the session gave up (its arm timeout) or it is done
            self.arm_step = None
            return
        command, p1, p2, sent_us, tries = self.last_command
        if self.px4_time_us - sent_us >= RETRY_US and tries < RETRIES:
            self._count("px4_command_retries")
            self._command(command, p1, p2, tries=tries + 1)

    # ------------------------------------------------------------------ publishing
    def _publish_motors(self, controls: list[float], sample_us: int) -> None:
        now_us = self.px4_time_us
        if self.px4_armed and not self.armed_by_us:
            # PX4 is flying on an arm this daemon did not give: a restarted daemon during PX4's
            # offboard-loss landing, or a pilot's. OffboardControlMode now would end PX4's
            # failsafe (it returns to the OFFBOARD it was in) and our all-NaN ActuatorMotors would
            # then stop the motors in the air: publish nothing until PX4 disarms.
            if self.withheld_foreign_armed == 0:
                log.warning(
                    "PX4 is armed (nav_state %s) by an arm this daemon did not send: publishing "
                    "nothing to it until it disarms",
                    nav_state_name(self.nav_state or 0),
                )
            self.withheld_foreign_armed += 1
            return
        if self.last_offboard_us is None or now_us - self.last_offboard_us >= self.offboard_period_us - 1:
            self.last_offboard_us = now_us
            self.bus.publish(OFFBOARD, msgs.OffboardControlMode(timestamp=now_us, direct_actuator=True))
            self.sent[OFFBOARD] += 1
        if self.nav_state != VS.NAVIGATION_STATE_OFFBOARD:
            # Outside OFFBOARD PX4's own control allocator publishes actuator_motors (and paces
            # lockstep): a second publisher would double its outputs and, were PX4 armed in
            # another mode, our NaN would stop the motors between its commands.
            self.withheld_not_offboard += 1
            return
        self.bus.publish(
            MOTORS, msgs.ActuatorMotors(timestamp=now_us, timestamp_sample=sample_us, control=list(controls))
        )
        self.sent[MOTORS] += 1
        # PX4's land detector judges "landed" on vehicle_thrust_setpoint, which nothing of PX4's
        # publishes in direct-actuator offboard: without this it calls a steady hover landed, and
        # on an offboard loss its position controller starts from "not taken off" with zero thrust
        thrust = collective_thrust(controls)
        self.bus.publish(
            THRUST, msgs.VehicleThrustSetpoint(timestamp=now_us, timestamp_sample=sample_us, xyz=[0.0, 0.0, -thrust])
        )
        self.sent[THRUST] += 1
        # PX4's attitude controller, idle in direct-actuator offboard, starts from the latest
        # vehicle_attitude_setpoint when a failsafe hands PX4 the motors, until its position
        # controller's first one (its next local-position update, up to 10 ms later). Nothing of
        # PX4's publishes one in direct-actuator offboard, so that first output was zero thrust:
        # every rotor cut for 2-12 ms, and PX4's landing trajectory, started from the acceleration
        # of that cut, sagged at up to 2.4 m/s (issue 20 section 3). Hold its attitude and hexlink's
        # collective, so the hand-over starts from the hover.
        if self.last_q is not None and all(math.isfinite(c) for c in self.last_q):
            self.bus.publish(
                ATTITUDE_SP,
                msgs.VehicleAttitudeSetpoint(timestamp=now_us, q_d=list(self.last_q), thrust_body=[0.0, 0.0, -thrust]),
            )
            self.sent[ATTITUDE_SP] += 1
        if self._t_taken is not None:
            self.latency.add((self.clock() - self._t_taken) * 1e6)

    def _command(self, command: int, p1: float = 0.0, p2: float = 0.0, tries: int = 1) -> None:
        self.last_command = (command, p1, p2, self.px4_time_us, tries)
        # one template per command: the daemon's log limiter keys on the template
        log.info("PX4 VehicleCommand " + _COMMAND_NAMES.get(command, str(command)) + " (%g, %g)", p1, p2)
        self.bus.publish(
            COMMAND,
            msgs.VehicleCommand(
                timestamp=self.px4_time_us,
                param1=p1,
                param2=p2,
                param3=0.0,
                param4=0.0,
                param5=0.0,
                param6=0.0,
                param7=0.0,
                command=command,
                target_system=self.target_system_id,
                target_component=1,
                source_system=self.source_system_id,
                source_component=self.source_component_id,
                from_external=True,
            ),
        )
        self.sent[COMMAND] += 1

    def summary(self) -> dict[str, int]:
        """Counts and the latency percentiles (µs), flat, for the daemon's counter summary."""
        out = {
            "px4_actuator_motors": self.sent[MOTORS],
            "px4_offboard_control_mode": self.sent[OFFBOARD],
            "px4_vehicle_command": self.sent[COMMAND],
            "px4_motors_not_offboard": self.withheld_not_offboard,
            "px4_foreign_armed": self.withheld_foreign_armed,
        }
        out.update({f"px4_latency_us_{k}": v for k, v in self.latency.summary().items()})
        out.update({f"px4_odometry_age_us_{k}": v for k, v in self.age.summary().items() if k != "n"})
        return out


# ---------------------------------------------------------------------- DDS (cyclonedds)

#: cyclonedds on loopback only: our interface, a unicast peer on it, no multicast
LOOPBACK_XML = (
    '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/>'
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers>"
    '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
    "<MaxAutoParticipantIndex>40</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>"
)


class DdsBus:
    """A cyclonedds participant with readers of :data:`SUBSCRIBED` and writers of
    :data:`PUBLISHED`. A listener writes one byte to :attr:`wake_fd`'s socket pair when data
    arrives, so a selector loop can wait on it. ``publish(key, sample)``; ``take()`` yields
    ``(key, sample, source_timestamp_ns)`` of everything waiting."""

    def __init__(self, domain_id: int = 0, namespace: str = "", *, loopback_only: bool = True):
        from cyclonedds.core import Listener
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._tx.setblocking(False)
        self._domain = Domain(domain_id, LOOPBACK_XML) if loopback_only else None
        self.participant = DomainParticipant(domain_id)
        listener = Listener(on_data_available=self._wake)
        rqos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(200))
        wqos = Qos(
            Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=10)),
            Policy.Durability.Volatile,
            Policy.History.KeepLast(4),
        )
        self.readers = {}
        for key in SUBSCRIBED:
            _, cls, _ = msgs.TOPICS[key]
            self.readers[key] = DataReader(
                self.participant, Topic(self.participant, topic_name(key, namespace), cls), qos=rqos, listener=listener
            )
        self.writers = {}
        for key in PUBLISHED:
            _, cls, _ = msgs.TOPICS[key]
            self.writers[key] = DataWriter(
                self.participant, Topic(self.participant, topic_name(key, namespace), cls), qos=wqos
            )
        self._listener = listener

    def _wake(self, _reader) -> None:
        try:
            self._tx.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # already awake (the buffer is full of wake bytes)

    def fileno(self) -> int:
        return self._rx.fileno()

    def take(self) -> Iterator[tuple[str, object, int]]:
        try:
            while self._rx.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass
        for key, reader in self.readers.items():
            for s in reader.take(N=1000):
                info = getattr(s, "sample_info", None)
                if info is None or not getattr(info, "valid_data", True):
                    continue
                yield key, s, int(info.source_timestamp)

    def publish(self, key: str, sample) -> None:
        self.writers[key].write(sample)

    def close(self) -> None:
        self.readers.clear()
        self.writers.clear()
        self.participant = None
        self._domain = None
        self._rx.close()
        self._tx.close()


class Px4Link:
    """The DDS bus as the daemon loop's vehicle link: :meth:`filenos` wakes the selector,
    :meth:`drain` feeds every waiting sample to the back end, :meth:`send` drops the MAVLink
    frames the session addresses to a MAVLink vehicle (its HEARTBEAT; counted)."""

    name = "vehicle"
    is_stream = False
    connected = True

    def __init__(self, cfg, *, bus_factory=DdsBus):
        p = cfg.px4
        self.url = f"px4-dds:domain={p.domain_id}" + (f",namespace={p.namespace}" if p.namespace else "")
        self.counters = LinkCounters()
        self._bus_factory = bus_factory
        self._cfg = cfg
        self.bus = None
        self.backend: Px4Backend | None = None
        self.dropped_mavlink = 0

    def __enter__(self) -> Px4Link:
        from hexlink.service.transport import LinkOpenError

        p, link = self._cfg.px4, self._cfg.link
        try:
            self.bus = self._bus_factory(p.domain_id, p.namespace, loopback_only=p.dds_loopback_only)
        except Exception as exc:  # cyclonedds raises DDSException and plain errors alike
            raise LinkOpenError("vehicle", self.url, f"cannot join DDS: {exc}") from None
        self.counters.connects += 1
        self.backend = Px4Backend(
            self.bus,
            offboard_rate_hz=p.offboard_rate_hz,
            target_system_id=p.target_system_id,
            source_system_id=link.system_id,
            source_component_id=link.component_id,
            max_odometry_age_s=p.max_odometry_age_s,
        )
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    def fileno(self) -> int | None:
        return None if self.bus is None else self.bus.fileno()

    def filenos(self) -> tuple[int, ...]:
        return () if self.bus is None else (self.bus.fileno(),)

    def receive(self, limit: int = 0):
        return iter(())

    def drain(self, clock: Callable[[], float]) -> int:
        """Hand every waiting DDS sample to the back end, with ``clock()`` as the session's time:
        PX4's status and acks first, then the odometry. Every odometry sample is answered with
        motor commands, and whether they may go out is the status's (PX4 armed, in OFFBOARD): a
        daemon that stalled (SIGSTOP, a hung host) while PX4 took over on its offboard loss
        finds up to 200 odometry samples waiting when it runs again, and answered in arrival
        order they went out to PX4's actuator_motors, beside PX4's own allocator, before the
        status that said PX4 had left OFFBOARD."""
        n = 0
        waiting = sorted(self.bus.take(), key=lambda item: item[0] == ODOMETRY)  # stable: order kept within each
        for key, sample, _src_ns in waiting:
            n += 1
            self.counters.chunks_in += 1
            self.backend.receive(key, sample, clock(), taken_s=self.backend.clock())
        return n

    def send(self, data: bytes) -> bool:
        self.dropped_mavlink += 1
        return True

    def service(self, now_s: float) -> float:
        return math.inf

    def describe(self) -> str:
        return self.url
