"""The whole daemon without I/O: bytes in, bytes out (the shape of h11's ``Connection``).

``DaemonSession`` owns everything but the sockets: decoding (one datagram at a time, or a
byte stream), the sender/target/signing gate with its counters, one handler per MAVLink
microservice, the modes (:mod:`hexlink.core.modes`), the control tick
(:mod:`hexlink.core.flight`) and the autopilot handshake (:mod:`hexlink.link.autopilot`).
The service loop feeds it what arrived and the time, and sends what it returns::

    session.receive_bytes("gcs", data, now_s)      # side: "vehicle" or "gcs"
    session.poll(now_s)                             # timers; returns the next deadline (s)
    for side, data in session.outgoing(): links[side].send(data)

Every feedback sample (ATTITUDE_QUATERNION or ODOMETRY) runs one tick and is answered by
exactly one SET_ACTUATOR_CONTROL_TARGET. Time is whatever clock the caller passes: the wall
clock in ``hexlink run``, simulated time in an in-process flight.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from hexlink.config.models import Config
from hexlink.core import flight, noise
from hexlink.core.control import ControlParams, Feedback, Setpoint
from hexlink.core.control import initial_state as controller_initial_state
from hexlink.core.decoupler import DecouplerModel
from hexlink.core.frames import quat_to_euler
from hexlink.core.modes import (
    ArmRequest,
    AutopilotArmed,
    AutopilotArmRefused,
    AutopilotDisarmed,
    DisarmRequest,
    Do,
    EnvelopeExceeded,
    Event,
    FeedbackTimeout,
    GcsLost,
    Landed,
    Mode,
    Reply,
    Severity,
    TakeoffSetpoint,
    transition,
)
from hexlink.link import params as paramtable
from hexlink.link import signing
from hexlink.link.autopilot import Autopilot, PendingArm
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.mirror import LANDED_STATE_RATE_HZ, PASS_NAME, THX_NAME, Mirror
from hexlink.link.setpoints import attitude_target, position_target
from hexlink.link.timesync import OK as CLOCK_OK
from hexlink.link.timesync import SKEWED as CLOCK_SKEWED
from hexlink.link.timesync import TimeSync

log = logging.getLogger("hexlink.daemon")

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in flight (MAVLink's value; no enum)
FORCE_DISARM_MAGIC = 21196
#: ACTUATOR_OUTPUT_STATUS.active: rotors 1..6 (bit i−1 for actuator i)
ACTIVE_ROTORS_MASK = 0b111111
#: HEARTBEAT.mavlink_version (MAVLink's own value; no enum)
HEARTBEAT_MAVLINK_VERSION = 3
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
#: dt of a tick is clamped to this (s): a long gap must not kick the integrators.
MAX_DT_S = 0.05
VEHICLE, GCS = "vehicle", "gcs"
#: Ground-station commands passed to the autopilot (target 1/1) with its COMMAND_ACK relayed back:
#: the flight mode is the autopilot's (ArduPilot arms in GUIDED), so one ground-station link suffices
RELAYED_COMMANDS = frozenset({mav.MAV_CMD_DO_SET_MODE})
#: NAMED_VALUE_FLOAT "HOVER_THR" (the hover-thrust estimate), "REF_SCALE" (the reference
#: governor's factor) and "TILT_SCALE" (the tilt yield: the share of the asked tilt flown) at most
#: once per this much feedback time (s)
HOVER_REPORT_PERIOD_S = 1.0
#: NAMED_VALUE_FLOAT names of the measured feedback noise (hexlink.core.noise), sent with HOVER_THR:
#: per-axis σ of body rates (rad/s), attitude (rad), position (m), velocity (m/s)
NOISE_NAMES = (b"NOISE_RATE", b"NOISE_ATT", b"NOISE_POS", b"NOISE_VEL")
#: The measured feedback age (TIMESYNC) is reported beside the feedback-rate report, and on a
#: TIMESYNC answer when first known, then at most this often (s) when it changed by more than
#: AGE_REPORT_CHANGE_S and AGE_REPORT_CHANGE of itself (a skewed clock: once)
AGE_REPORT_PERIOD_S = 10.0
AGE_REPORT_CHANGE_S = 0.002
AGE_REPORT_CHANGE = 0.25
#: The measured feedback age in place of feedback_delay_s (control.feedback_delay_source =
#: "measured") is bounded as the config's feedback_delay_s is (s), and changed only by more than
#: MEASURED_DELAY_STEP_S
MEASURED_DELAY_MAX_S = 0.2
MEASURED_DELAY_STEP_S = 0.0005

_REPLY = {
    Reply.ACCEPTED: mav.MAV_RESULT_ACCEPTED,
    Reply.DENIED: mav.MAV_RESULT_DENIED,
    Reply.TEMPORARILY_REJECTED: mav.MAV_RESULT_TEMPORARILY_REJECTED,
}
_SEVERITY = {
    Severity.INFO: mav.MAV_SEVERITY_INFO,
    Severity.WARNING: mav.MAV_SEVERITY_WARNING,
    Severity.CRITICAL: mav.MAV_SEVERITY_CRITICAL,
}
_STATUS = {
    Mode.DISARMED: mav.MAV_STATE_STANDBY,
    Mode.IDLE: mav.MAV_STATE_ACTIVE,
    Mode.FLYING: mav.MAV_STATE_ACTIVE,
    Mode.FAILSAFE: mav.MAV_STATE_CRITICAL,
}


class Observer(Protocol):
    """Optional callbacks for the flight recorder (tlog, tick log); the service provides it."""

    def frame_in(self, from_gcs: bool, data: bytes) -> None: ...
    def frame_out(self, from_gcs: bool, data: bytes) -> None: ...
    def tick(self, session: "DaemonSession", fb: Feedback, result: flight.TickResult) -> None: ...


class VehicleBackend(Protocol):
    """A vehicle link that is not MAVLink (e.g. PX4 over uXRCE-DDS, :mod:`hexlink.service.px4`).

    With one, the session sends nothing on the "vehicle" side: each tick's motor command and
    each forwarded arm/disarm go to these methods instead, and the back end feeds the session
    through :meth:`DaemonSession.feedback_sample`, :meth:`DaemonSession.autopilot_state` and
    :meth:`DaemonSession.autopilot_arm_result`.
    """

    def command(self, t_ms: int, controls: list[float], armed: bool) -> None:
        """One tick's answer: controls[i−1] = Ω_cmd,i / Ω_max (rotors 1..6, in [0, 1]), then 0, 0;
        ``armed`` is False while the daemon does not drive the motors (all controls 0)."""

    def arm(self, arm: bool) -> None:
        """Ask the autopilot to arm (True) or disarm (False)."""


@dataclass
class Counters:
    """What the daemon saw and did; exposed for tests, benchmarks and the log."""

    ticks: int = 0
    commands_sent: int = 0
    feedback_rejected: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    foreign_source: int = 0
    wrong_target: int = 0
    saturated_ticks: int = 0
    extra: dict[str, int] = field(default_factory=dict)

    def count(self, name: str, n: int = 1) -> None:
        self.extra[name] = self.extra.get(name, 0) + n


@dataclass(frozen=True)
class SessionSettings:
    """What the session needs from the configuration, as plain values (built by
    :func:`settings_from_config`)."""

    system_id: int
    component_id: int
    vehicle_system_id: int
    vehicle_component_id: int
    gcs_system_ids: tuple[int, ...]
    heartbeat_rate_hz: float
    peer_timeout_s: float
    actuator_status_rate_hz: float
    feedback_rate_hz: float
    arm_timeout_s: float
    feedback_timeout_s: float
    failsafe_action: str
    descend_time_s: float
    descend_thrust_fraction: float
    gcs_timeout_s: float
    gcs_loss_action: str
    takeoff_threshold_m: float
    land_detect_s: float
    max_tilt_rad: float
    measured_speeds: bool
    geofence: object  # duck-typed: north_m, east_m, down_m (min, max) as setpoints.py reads them
    signing_required: bool = False
    allow_unsigned_heartbeat: bool = True
    #: losing control (issue 18): tilt (rad) and distance from the position reference (m)
    #: beyond which, for envelope_time_s, the session says so and takes envelope_action
    envelope_tilt_rad: float = math.radians(45.0)
    envelope_position_error_m: float = 3.0
    envelope_time_s: float = 0.2
    envelope_action: str = "hold"
    #: the loop delay's two parts as configured (control.feedback_delay_s, actuation_delay_s),
    #: and whether the feedback's measured age (TIMESYNC, MAVLink autopilots) replaces the first
    #: once measured (control.feedback_delay_source = "measured"), or only where it is the larger
    #: ("larger": both are lower bounds of the true age)
    feedback_delay_s: float = 0.0
    actuation_delay_s: float = 0.0
    feedback_delay_measured: bool = False
    feedback_delay_at_least_configured: bool = False


def settings_from_config(cfg: Config) -> SessionSettings:
    """The :class:`SessionSettings` of a validated config."""
    link, fs = cfg.link, cfg.failsafe
    return SessionSettings(
        system_id=link.system_id,
        component_id=link.component_id,
        vehicle_system_id=link.vehicle_system_id,
        vehicle_component_id=link.vehicle_component_id,
        gcs_system_ids=tuple(link.gcs_system_ids),
        heartbeat_rate_hz=link.heartbeat_rate_hz,
        peer_timeout_s=link.peer_timeout_s,
        actuator_status_rate_hz=link.actuator_status_rate_hz,
        feedback_rate_hz=link.feedback_rate_hz,
        arm_timeout_s=link.autopilot_arm_timeout_s,
        feedback_timeout_s=fs.feedback_timeout_s,
        failsafe_action=fs.action,
        descend_time_s=fs.descend_time_s,
        descend_thrust_fraction=fs.descend_thrust_fraction,
        gcs_timeout_s=fs.gcs_timeout_s,
        gcs_loss_action=fs.gcs_loss_action,
        takeoff_threshold_m=cfg.control.takeoff_threshold_m,
        land_detect_s=cfg.control.land_detect_s,
        max_tilt_rad=math.radians(cfg.control.max_tilt_deg),
        measured_speeds=cfg.decoupler.speed_source == "measured",
        geofence=cfg.geofence,
        signing_required=cfg.signing.required,
        allow_unsigned_heartbeat=cfg.signing.allow_unsigned_heartbeat,
        envelope_tilt_rad=math.radians(fs.envelope_tilt_deg),
        envelope_position_error_m=fs.envelope_position_error_m,
        envelope_time_s=fs.envelope_time_s,
        envelope_action=fs.envelope_action,
        feedback_delay_s=cfg.control.feedback_delay_s,
        actuation_delay_s=cfg.control.actuation_delay_s,
        feedback_delay_measured=cfg.control.feedback_delay_source in ("measured", "larger"),
        feedback_delay_at_least_configured=cfg.control.feedback_delay_source == "larger",
    )


class DaemonSession:
    """The daemon's protocol and control state. No sockets, no clock: see the module doc."""

    def __init__(
        self,
        settings: SessionSettings,
        model: DecouplerModel,
        control_params: ControlParams,
        *,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        framing: dict[str, str] | None = None,
        observer: Observer | None = None,
        vehicle_backend: VehicleBackend | None = None,
    ):
        s = self.settings = settings
        self.model = model
        self.control_params = control_params
        self.omega_max = model.omega_max_rad_s
        self.omega_min = model.omega_min_rad_s
        self.observer = observer
        self.backend = vehicle_backend
        self.codec = Codec(s.system_id, s.component_id)
        self.verifier = None if signing_key is None else signing.Verifier(signing_key)
        self.gcs_codec = (
            self.codec
            if signing_key is None
            else signing.SigningCodec(s.system_id, s.component_id, signing_key, signing_link_id)
        )
        framing = framing or {}
        #: per side, a StreamDecoder for byte streams; datagram sides parse each datagram alone
        self._streams = {side: self._stream_decoder(framing.get(side, "datagram")) for side in (VEHICLE, GCS)}
        self.counters = Counters()
        self.mode = Mode.DISARMED
        self.setpoint: Setpoint | None = None
        self.ground_z = 0.0
        self.flight: flight.FlightState | None = None
        self.feedback: Feedback | None = None
        self.position = None  # (t_ms, pos, vel) of the newest LOCAL_POSITION_NED
        self.last_feedback_s: float | None = None
        self.last_tick_t_s: float | None = None
        self.landed_since: float | None = None
        self.rest_vz: float | None = None  # vertical speed low-passed for landing (flight.rest_speed)
        self.land_push_m = 0.0  # how far below the ground the landing z target has sunk (flight.landing_setpoint)
        self.rest_t_s: float | None = None
        self.failsafe_since: float | None = None
        self.measured_omega: np.ndarray | None = None
        self.unanswered = None  # newest feedback left unanswered in FAILSAFE (stop)
        self.omega_cmd = np.zeros(6)
        self.last_result: flight.TickResult | None = None
        self.last_controls = [0.0] * 8
        self.last_status_t_s = -math.inf
        self.last_hover_report_t_s = -math.inf
        #: the feedback's measured noise (hexlink.core.noise); ``noise.rms(session.noise)``
        self.noise = noise.initial()
        self.rate_noise = 0.0  # its rate σ, fed to the controllers (the observer's filter)
        self._noise_samples = 0
        self.gcs_heartbeat_s: float | None = None
        self.gcs_lost = False
        #: since when the vehicle is outside the envelope (None: inside), and whether the
        #: action was taken for this excursion (once; re-armed when it is back inside)
        self.envelope_since: float | None = None
        self.envelope_tripped = False
        #: the controller's tilt yield is below 1 (control.tilt_yield_m): told once per episode
        self.tilt_yielding = False
        self.next_heartbeat_s = 0.0
        self.autopilot = Autopilot(s.vehicle_system_id, s.vehicle_component_id, s.peer_timeout_s)
        self.pending_arm: PendingArm | None = None
        #: the autopilot's clock (MAVLink TIMESYNC) and the feedback's age on it (not with a back end)
        self.timesync = TimeSync()
        self._age_reported: tuple[str, float, float] | None = None  # (state, value, when) last reported
        #: the measured feedback age in use in control_params.loop_delay_s (None: the configured one)
        self.measured_delay_s: float | None = None
        self.mirror = Mirror()  # ArduPilot flies along; who has the motors (hexlink/link/mirror.py)
        #: test-only fault on the motor commands (tests/e2e/test_handover_*: the bridge's envelope);
        #: set only by the service's SIGUSR1 handler when $HEXLINK_TEST_FAULT is set, else None
        self.test_fault: str | None = None
        #: commands relayed to the autopilot: command id → (the ground station's message, deadline s)
        self.relayed: dict[int, tuple[object, float]] = {}
        self.vehicle_heard_s: float | None = None  # when the vehicle link last gave a valid frame
        self._out: list[tuple[str, bytes]] = []
        self._now = 0.0

    def reset_stream(self, side: str) -> None:
        """A byte-stream link reconnected: drop the partial frame of the old connection."""
        stream = self._streams[side]
        if stream is not None:
            stream.reset()

    def _stream_decoder(self, framing: str):
        if framing == "stream":
            from hexlink.link.stream import StreamDecoder

            return StreamDecoder(self.codec.stats)
        if framing != "datagram":
            raise ValueError(f"framing must be 'datagram' or 'stream', not {framing!r}")
        return None

    # ------------------------------------------------------------------ the three calls
    def receive_bytes(self, side: str, data: bytes, now_s: float) -> None:
        """Handle what arrived on ``side`` ("vehicle" or "gcs"): one datagram, or any part
        of a byte stream."""
        stream = self._streams[side]
        for msg in self.codec.decode(data) if stream is None else stream.feed(data):
            self.handle(side, msg, now_s)

    def handle(self, side: str, msg, now_s: float) -> None:
        """Handle one decoded message from ``side`` (what :meth:`receive_bytes` does per frame)."""
        self._now = now_s
        if side == GCS:
            if self.observer is not None:  # one tlog record per frame, never a whole datagram
                self.observer.frame_in(True, msg.get_msgbuf())
            self._on_gcs(msg)
        else:
            self.vehicle_heard_s = now_s
            if self.observer is not None:
                self.observer.frame_in(False, msg.get_msgbuf())
            self._on_vehicle(msg)
            self.autopilot.heard(msg, now_s)  # after: a HEARTBEAT measures its gap first

    def poll(self, now_s: float) -> float:
        """Run the timers due at ``now_s``; returns when the next one is due (s)."""
        self._now = now_s
        s = self.settings
        if now_s >= self._failsafe_deadline():
            self.failsafe_since = None
            self._apply(FeedbackTimeout())
        if now_s >= self.next_heartbeat_s:
            self.next_heartbeat_s = now_s + 1.0 / s.heartbeat_rate_hz
            self._heartbeat()
        if self.gcs_heartbeat_s is not None and not self.gcs_lost and now_s - self.gcs_heartbeat_s > s.gcs_timeout_s:
            self.gcs_lost = True
            self._apply(GcsLost(s.gcs_loss_action))
        ap = self.autopilot
        if ap.present:
            for cmd in ap.due_requests(now_s):
                self._send(VEHICLE, cmd)
            if self.backend is None:
                req = self.timesync.due(now_s)
                if req is not None:
                    self._send(VEHICLE, req)
            if ap.silent(now_s) and self.mode.armed:
                self._apply(AutopilotDisarmed("autopilot silent"))
            self._heartbeat_liveness(ap.heartbeat_check(now_s))
        for cmd, (gcs_msg, deadline) in list(self.relayed.items()):
            if now_s >= deadline:
                del self.relayed[cmd]
                self._ack(gcs_msg, mav.MAV_RESULT_FAILED)
                self.statustext(mav.MAV_SEVERITY_WARNING, "autopilot did not answer a relayed command")
        if self.pending_arm is not None and now_s >= self.pending_arm.deadline_s:
            self._resolve_arm(refused="autopilot did not arm in time", result=mav.MAV_RESULT_FAILED)
        deadlines = [self.next_heartbeat_s, self._failsafe_deadline()]
        if ap.present:
            deadlines.append(ap.next_request_s())
            deadlines.append(ap.next_liveness_s(now_s))
            if self.backend is None:
                deadlines.append(self.timesync.next_due_s())
        if self.pending_arm is not None:
            deadlines.append(self.pending_arm.deadline_s)
        deadlines.extend(deadline for _, deadline in self.relayed.values())
        if self.gcs_heartbeat_s is not None and not self.gcs_lost:
            deadlines.append(self.gcs_heartbeat_s + s.gcs_timeout_s + 1e-3)
        return min(deadlines)

    def _heartbeat_liveness(self, change: str | None) -> None:
        """The autopilot's HEARTBEAT missing while its feedback flows: it is alive (its traffic
        says so), the daemon flies on, warns (rate-limited) and counts it."""
        if change in ("lost", "missing"):
            if change == "lost":
                self.counters.count("autopilot_heartbeat_lost")
            self.counters.count("autopilot_heartbeat_warnings")
            self.statustext(mav.MAV_SEVERITY_WARNING, "no autopilot heartbeat, its data flows: flying on")
        elif change == "back":
            self.statustext(mav.MAV_SEVERITY_INFO, "autopilot heartbeat back")

    def outgoing(self) -> list[tuple[str, bytes]]:
        """The frames to send since the last call, in order, as (side, bytes)."""
        out, self._out = self._out, []
        return out

    # ------------------------------------------------------------------ a non-MAVLink vehicle
    def feedback_sample(self, t_ms: int, pos, vel, q, rates, now_s: float) -> None:
        """One feedback sample from a :class:`VehicleBackend` (NED m, m/s; q w,x,y,z body→NED;
        body FRD rad/s): one tick, answered through ``backend.command``; invalid values are
        rejected and counted as on MAVLink."""
        self._now = now_s
        self.vehicle_heard_s = now_s
        self.autopilot.last_heard_s = now_s  # the autopilot's own data: it is alive
        self.position = (t_ms, pos, vel)
        self._tick(t_ms, pos, vel, q, rates)

    def autopilot_state(self, now_s: float, armed: bool, boot_ms: int | None = None) -> None:
        """The autopilot's state from a :class:`VehicleBackend` (what a HEARTBEAT says on MAVLink)."""
        self._now = now_s
        self.vehicle_heard_s = now_s
        ap = self.autopilot
        was_present, was_armed = ap.present, ap.armed
        rebooted = ap.present and ap.last_heard_s is not None and now_s - ap.last_heard_s > ap.timeout_s
        ap.present, ap.armed, ap.last_heartbeat_s, ap.last_heard_s = True, armed, now_s, now_s
        if not was_present:
            log.info("autopilot appeared on the vehicle back end")
        self._after_autopilot_state(was_armed, "rebooted" if rebooted else None)

    def autopilot_arm_result(self, result: int, now_s: float) -> None:
        """The autopilot's answer (MAV_RESULT) to a forwarded arm, from a :class:`VehicleBackend`."""
        self._now = now_s
        self._on_arm_ack(result)

    # ------------------------------------------------------------------ public views
    @property
    def state(self) -> Mode:
        return self.mode

    def counter_summary(self) -> dict[str, int]:
        """Every counter in one flat dict (daemon, decoder, signing), for logs and tests."""
        c = {k: v for k, v in self.counters.__dict__.items() if k != "extra"}
        c.update(self.counters.extra)
        st = self.codec.stats
        c.update(
            datagrams=st.datagrams, bad_datagrams=st.bad_datagrams, bad_frames=st.bad_frames, unknown_msgid=st.unknown
        )
        return c

    def feedback_fresh(self) -> bool:
        return self.last_feedback_s is not None and self._now - self.last_feedback_s <= self.settings.feedback_timeout_s

    def statustext(self, severity: int, text: str, log_template: str = "%s", log_args: tuple | None = None) -> None:
        """Log and send one STATUSTEXT to the ground station (text cut to MAVLink's 50)."""
        # The log's repeat limiter keys on the template: state changes pass their own (a small
        # fixed set), so one transition is never suppressed as a "repeat" of another STATUSTEXT.
        log.log(
            logging.WARNING if severity <= mav.MAV_SEVERITY_WARNING else logging.INFO,
            log_template,
            *(log_args if log_args is not None else (text,)),
        )
        self._send(GCS, mav.MAVLink_statustext_message(severity, text[:50].encode()))

    # ------------------------------------------------------------------ sending
    def _send(self, side: str, msg) -> None:
        data = (self.gcs_codec if side == GCS else self.codec).encode(msg)
        self._out.append((side, data))
        if self.observer is not None:
            self.observer.frame_out(side == GCS, data)

    def _send_new(self, side: str, cls: type, *args) -> None:
        """``_send(side, cls(*args))``, without building the message where the codec need not."""
        data = (self.gcs_codec if side == GCS else self.codec).encode_new(cls, *args)
        self._out.append((side, data))
        if self.observer is not None:
            self.observer.frame_out(side == GCS, data)

    def _heartbeat(self) -> None:
        base_mode = mav.MAV_MODE_FLAG_SAFETY_ARMED if self.mode.armed else 0
        hb = mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_ONBOARD_CONTROLLER,
            mav.MAV_AUTOPILOT_INVALID,
            base_mode,
            0,
            _STATUS[self.mode],
            HEARTBEAT_MAVLINK_VERSION,
        )
        self._send(GCS, hb)
        self._send(VEHICLE, hb)

    def _ack(self, msg, result: int) -> None:
        self._send(
            GCS, mav.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )

    # ------------------------------------------------------------------ modes
    def _apply(self, event: Event, command=None) -> None:
        """Look ``event`` up in the mode table and carry out what it says."""
        old = self.mode
        out = transition(old, event)
        self.mode = out.mode
        # order on the ground-station link: the command's ACK, the STATUSTEXT, and for a mode
        # change a HEARTBEAT with the new mode right after it; then the actions
        if command is not None and out.reply is not None and out.reply is not Reply.PENDING:
            self._ack(command, _REPLY[out.reply])
        severity = _SEVERITY[out.severity]
        if out.mode is not old:
            head = f"{old.value}->{out.mode.value}"
            self.statustext(severity, f"{head}: {out.text}"[:50], f"{head}: %s", (out.text,))
            self._heartbeat()
        elif out.text:
            self.statustext(severity, out.text)
        for action in out.actions:
            self._do(action, command)

    def _do(self, action: Do, command) -> None:
        fb = self.feedback
        if action is Do.HOLD_POSE:
            if self.setpoint is None and fb is not None:
                self.setpoint = _pose_setpoint(fb)
        elif action is Do.SET_GROUND:
            if fb is not None:
                self.ground_z = float(fb.position_ned_m[2])
        elif action is Do.START_FLIGHT:
            measured = self.measured_omega if self.settings.measured_speeds else None
            self.flight = flight.start(self.model, fb, measured)
            self.landed_since = None
            self.rest_vz = self.rest_t_s = None
            self.land_push_m = 0.0
        elif action is Do.TAKE_OFF:
            self._apply(TakeoffSetpoint())
        elif action is Do.START_DESCENT:
            self.failsafe_since = None
        elif action is Do.ANSWER_PENDING:
            if self.unanswered is not None:  # the feedback the failsafe left unanswered
                pending, self.unanswered = self.unanswered, None
                self.last_tick_t_s = None
                self._tick(*pending)
        elif action is Do.FORWARD_ARM:
            self._forward_arm(command)
        elif action is Do.FORWARD_DISARM:
            if self.autopilot.present:
                self._ask_autopilot_to_arm(False)
        elif action is Do.HOLD_HERE:
            if fb is not None:
                _, _, yaw = quat_to_euler(fb.q)
                self.setpoint = Setpoint(tuple(float(c) for c in fb.position_ned_m), 0.0, 0.0, float(yaw))
        elif action is Do.LAND_SETPOINT:
            if self.setpoint is not None:
                x, y, _ = self.setpoint.position_ned_m
                self.setpoint = replace(self.setpoint, position_ned_m=(x, y, self.ground_z))

    def _failsafe_deadline(self) -> float:
        if self.mode.armed and self.last_feedback_s is not None:
            return self.last_feedback_s + self.settings.feedback_timeout_s
        return math.inf

    def _airborne(self) -> bool:
        fb = self.feedback
        return fb is not None and fb.position_ned_m[2] < self.ground_z - self.settings.takeoff_threshold_m

    # ------------------------------------------------------------------ arming with an autopilot
    def _arm_command(self, arm: bool):
        return mav.MAVLink_command_long_message(
            self.settings.vehicle_system_id,
            self.settings.vehicle_component_id,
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

    def _forward_arm(self, command) -> None:
        if self.pending_arm is not None:  # a second arm while one is pending: answer it alone
            self._ack(command, mav.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        self.pending_arm = PendingArm(command, self._now + self.settings.arm_timeout_s)
        self._ask_autopilot_to_arm(True)

    def _ask_autopilot_to_arm(self, arm: bool) -> None:
        if self.backend is not None:
            self.backend.arm(arm)
        else:
            self._send(VEHICLE, self._arm_command(arm))

    def _on_autopilot_ack(self, msg) -> None:
        if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            req = self.autopilot.on_interval_ack(msg.result)
            if req is not None and msg.result != mav.MAV_RESULT_ACCEPTED:
                name = mav.mavlink_map.get(req.msg_id, None)
                what = name.msgname if name is not None else str(req.msg_id)
                self.statustext(mav.MAV_SEVERITY_WARNING, f"autopilot refused stream {what}"[:50])
        elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self._on_arm_ack(msg.result)
        elif msg.command in self.relayed and msg.result != mav.MAV_RESULT_IN_PROGRESS:
            gcs_msg, _ = self.relayed.pop(msg.command)
            self._ack(gcs_msg, msg.result)

    def _relay_command(self, msg) -> None:
        """Pass a ground-station command to the autopilot; its ACK answers the ground station."""
        if msg.command in self.relayed:  # one at a time per command: answer the newer one busy
            self._ack(msg, mav.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        s = self.settings
        self.relayed[msg.command] = (msg, self._now + s.arm_timeout_s)
        self._send(
            VEHICLE,
            mav.MAVLink_command_long_message(
                s.vehicle_system_id,
                s.vehicle_component_id,
                msg.command,
                0,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            ),
        )

    def _on_arm_ack(self, result: int) -> None:
        if self.pending_arm is None or result == mav.MAV_RESULT_IN_PROGRESS:
            return
        self.pending_arm.ack_result = result
        if result != mav.MAV_RESULT_ACCEPTED:
            self._resolve_arm(refused=f"autopilot refused arm ({_result_name(result)})", result=result)
        elif self.autopilot.armed:
            self._resolve_arm()

    def _resolve_arm(self, refused: str | None = None, result: int = mav.MAV_RESULT_DENIED) -> None:
        pending, self.pending_arm = self.pending_arm, None
        if refused is not None:
            self._apply(AutopilotArmRefused(refused))
            self._ack(pending.gcs_msg, result)
            return
        self._apply(AutopilotArmed(airborne=self._airborne()), pending.gcs_msg)

    def _on_autopilot_heartbeat(self, msg) -> None:
        ap = self.autopilot
        was_armed = ap.armed
        change = ap.on_heartbeat(msg, self._now)
        if change is not None:
            self._request_streams(change)
        self._after_autopilot_state(was_armed, change)

    def _after_autopilot_state(self, was_armed: bool, change: str | None) -> None:
        ap = self.autopilot
        if self.pending_arm is not None and ap.armed and self.pending_arm.ack_result == mav.MAV_RESULT_ACCEPTED:
            self._resolve_arm()
        elif was_armed and not ap.armed and self.mode.armed:
            self._apply(AutopilotDisarmed("autopilot disarmed"))
        if change == "rebooted" and self.mode.armed:
            self._apply(AutopilotDisarmed("autopilot rebooted"))

    def _request_streams(self, why: str) -> None:
        self.timesync.reset()  # a new or rebooted autopilot: its clock is learnt again
        self._age_reported = None
        self._use_measured_delay()
        if self.backend is not None:
            return  # a back end gets its feedback by its own means (e.g. DDS topics)
        ids = [mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        if self.settings.measured_speeds:
            ids += [mav.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, mav.MAVLINK_MSG_ID_ESC_TELEMETRY_5_TO_8]
        extra = {}
        if self.autopilot.autopilot_type == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            # its land detector, for the fly-along's first target (hexlink/link/mirror.py)
            extra[mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] = LANDED_STATE_RATE_HZ
        self.autopilot.want_streams(tuple(ids), self.settings.feedback_rate_hz, extra)
        log.info(
            "autopilot %s (type %s): asking for feedback at %g Hz",
            why,
            self.autopilot.autopilot_type,
            self.settings.feedback_rate_hz,
        )
        for cmd in self.autopilot.due_requests(self._now):
            self._send(VEHICLE, cmd)

    # ------------------------------------------------------------------ vehicle link
    def _on_vehicle(self, msg) -> None:
        if msg.get_srcSystem() != self.settings.vehicle_system_id:
            self.counters.foreign_source += 1
            return
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.position = (msg.time_boot_ms, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif mid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            if self.position is None:
                self.counters.feedback_rejected += 1
                return
            _, pos, vel = self.position
            if self.timesync.state == CLOCK_OK:
                self.timesync.feedback(msg.time_boot_ms, self._now)
            self._tick(
                msg.time_boot_ms,
                pos,
                vel,
                (msg.q1, msg.q2, msg.q3, msg.q4),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )
        elif mid == mav.MAVLINK_MSG_ID_ODOMETRY:
            if msg.frame_id != mav.MAV_FRAME_LOCAL_NED or msg.child_frame_id != mav.MAV_FRAME_BODY_FRD:
                self.counters.feedback_rejected += 1
                return
            pos, vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
            self.position = (msg.time_usec // 1000, pos, vel)
            if self.timesync.state == CLOCK_OK:
                self.timesync.feedback(msg.time_usec / 1000.0, self._now)
            self._tick(msg.time_usec // 1000, pos, vel, tuple(msg.q), (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif mid == mav.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4:
            self._esc(0, msg.rpm)
        elif mid == mav.MAVLINK_MSG_ID_ESC_TELEMETRY_5_TO_8:
            self._esc(4, msg.rpm[:2])
        elif mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self._on_autopilot_heartbeat(msg)
            if self._flies_along() and msg.get_srcComponent() == self.settings.vehicle_component_id:
                self._hand_over(self.mirror.on_mode(msg.custom_mode))
                self.mirror.on_status(msg.system_status, self._now)
        elif mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self._flies_along() and msg.get_srcComponent() == self.settings.vehicle_component_id:
                self.mirror.on_landed_state(msg.landed_state)
        elif mid == mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            if msg.get_srcComponent() == self.settings.vehicle_component_id and msg.name == PASS_NAME:
                self._hand_over(self.mirror.on_pass(msg.value))
            elif msg.get_srcComponent() == self.settings.vehicle_component_id and msg.name == THX_NAME:
                self.mirror.on_throttle_excess(msg.value, self._now)
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            if msg.get_srcComponent() == self.settings.vehicle_component_id:
                self._on_autopilot_ack(msg)
        elif mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            if msg.get_srcComponent() == self.settings.vehicle_component_id and self.backend is None:
                self._on_timesync(msg)

    # ------------------------------------------------------------------ the autopilot's clock
    def _on_timesync(self, msg) -> None:
        """A TIMESYNC from the autopilot: its request (tc1 = 0) answered as MAVLink says, its
        answer to ours taken into the clock fit."""
        if msg.tc1 == 0:
            reply = TimeSync.answer(msg, self._now)
            if reply is not None:
                self._send(VEHICLE, reply)
            return
        ts = self.timesync
        was = ts.state
        if not ts.on_answer(msg.tc1, msg.ts1, self._now):
            return
        if ts.state != was and ts.state in (CLOCK_OK, CLOCK_SKEWED):
            log.info(
                "TIMESYNC: autopilot clock at %.4fx ours, offset %.3f s, round trip %.1f ms",
                ts.rate,
                ts.to_autopilot_s(self._now) - self._now,
                1000.0 * ts.round_trip_s,
            )
        self._use_measured_delay()
        self._report_age(changed_only=True)

    def _age_state(self) -> tuple[str, float] | None:
        """What the feedback's measured age is: ("ok", age s) or ("skewed", the autopilot's clock
        rate), or None (not measured)."""
        if self.backend is not None:
            age = getattr(self.backend, "sample_age_s", None)
            return (CLOCK_OK, age) if age is not None and math.isfinite(age) else None
        ts = self.timesync
        if ts.state == CLOCK_SKEWED:
            return CLOCK_SKEWED, ts.rate
        age = ts.sample_age_s
        return (CLOCK_OK, age) if age is not None and math.isfinite(age) else None

    def _report_age(self, changed_only: bool) -> None:
        """STATUSTEXT of the feedback's measured age (beside the feedback rate: ``changed_only``
        False), or, on a TIMESYNC answer, when it is first known or changed (rate-limited)."""
        now = self._now
        state = self._age_state()
        if state is None:
            return
        what, value = state
        last = self._age_reported
        if changed_only and last is not None:
            old_what, old_value, when = last
            if now - when < AGE_REPORT_PERIOD_S:
                return
            if what == old_what:
                if what == CLOCK_SKEWED:  # its rate wanders (a lockstep simulator): said once
                    return
                step = abs(value - old_value)
                if step <= AGE_REPORT_CHANGE_S or step <= AGE_REPORT_CHANGE * abs(old_value):
                    return
        self._age_reported = (what, value, now)
        if what == CLOCK_SKEWED:
            rate = f"{value:.2f}x" if value < 1000.0 else ">1000x"
            self.statustext(mav.MAV_SEVERITY_INFO, f"feedback sample age n/a: autopilot clock {rate}")
        else:
            self.statustext(mav.MAV_SEVERITY_INFO, f"feedback sample age {round(1000 * value)} ms (measured)")

    def _use_measured_delay(self) -> None:
        """control.feedback_delay_source = "measured": the measured age in place of the
        configured feedback delay while it is measured, the configured one otherwise; "larger":
        the larger of the two. An autopilot's time stamp can only make a sample
        look younger than it is (ArduPilot stamps LOCAL_POSITION_NED when it sends it, not when
        its EKF sampled), and a configured age is what the user knows of the rest, so each is a
        lower bound of the true age, and the larger is the better one."""
        s = self.settings
        if not s.feedback_delay_measured or self.backend is not None:
            return
        age = self.timesync.sample_age_s
        if age is not None and math.isfinite(age):
            age = min(max(age, 0.0), MEASURED_DELAY_MAX_S)
            if s.feedback_delay_at_least_configured:
                age = max(age, s.feedback_delay_s)
            if self.measured_delay_s is not None and abs(age - self.measured_delay_s) <= MEASURED_DELAY_STEP_S:
                return
            first = self.measured_delay_s is None
            self.measured_delay_s = age
            delay = age + s.actuation_delay_s
            self.control_params = replace(self.control_params, loop_delay_s=delay)
            if first:  # told when it starts and when it stops, not on every change
                self.statustext(mav.MAV_SEVERITY_INFO, f"feedback loop delay {round(1000 * delay)} ms (age measured)")
        elif self.measured_delay_s is not None:
            self.measured_delay_s = None
            delay = s.feedback_delay_s + s.actuation_delay_s
            self.control_params = replace(self.control_params, loop_delay_s=delay)
            self.statustext(mav.MAV_SEVERITY_INFO, f"feedback loop delay {round(1000 * delay)} ms (configured)")

    def _esc(self, first: int, rpm) -> None:
        if self.measured_omega is None:
            self.measured_omega = self.omega_cmd.copy()
        for k, r in enumerate(rpm):
            self.measured_omega[first + k] = min(float(r) * RPM_TO_RAD_S, self.omega_max)

    def _tick(self, t_ms: int, pos, vel, q, rates) -> None:
        """One control tick, answered by exactly one SET_ACTUATOR_CONTROL_TARGET."""
        if not flight.feedback_valid(pos, vel, q, rates):
            self.counters.feedback_rejected += 1
            log.warning("feedback rejected: not finite or quaternion not unit")
            if self.mode is not Mode.FAILSAFE or self.settings.failsafe_action == "descend":
                self._command(t_ms, self.last_controls)  # answer the tick, change nothing
            return
        ap = self.autopilot
        if ap.present:
            if ap.on_boot_time(t_ms):
                self._request_streams("rebooted")
                if self.mode.armed:
                    self._apply(AutopilotDisarmed("autopilot rebooted"))
            rate = ap.count_feedback(t_ms)
            if rate is not None:
                self.statustext(
                    mav.MAV_SEVERITY_INFO, f"feedback {rate:.0f} Hz (asked {self.settings.feedback_rate_hz:g})"
                )
                # beside it (STATUSTEXT holds 50 characters): the sample age where it is measured
                # (PX4: odometry timestamp − timestamp_sample; MAVLink: TIMESYNC) and the delay
                # the controller uses
                self._report_age(changed_only=False)
                delay = self.control_params.loop_delay_s
                if delay > 0:
                    how = "configured" if self.measured_delay_s is None else "age measured"
                    self.statustext(mav.MAV_SEVERITY_INFO, f"feedback loop delay {1000 * delay:.0f} ms ({how})")
        t_s = t_ms / 1000.0
        if self.last_tick_t_s is not None and t_s == self.last_tick_t_s:
            # the same sample again (a lockstep plant resending after a lost answer, a link
            # that reconnected): answer it with the same command, the controllers do not step
            self.counters.count("feedback_repeated")
            self.last_feedback_s = self._now
            if self.mode is not Mode.FAILSAFE or self.settings.failsafe_action == "descend":
                self._command(t_ms, self.last_controls)
            return
        self.counters.ticks += 1
        if self.last_tick_t_s is None or t_s < self.last_tick_t_s:  # first, or the clock went back
            dt = 1.0 / self.settings.feedback_rate_hz
        else:
            dt = min(t_s - self.last_tick_t_s, MAX_DT_S)
        self.last_tick_t_s = t_s
        self.last_feedback_s = self._now
        # Tuples of Python floats (as pymavlink decoded them), not numpy arrays: the
        # controllers run on plain floats, where 3- and 4-vectors in numpy cost µs per call.
        qw, qx, qy, qz = q
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        fb = Feedback(t_s, tuple(pos), tuple(vel), (qw / n, qx / n, qy / n, qz / n), tuple(rates), self.rate_noise)
        self.feedback = fb
        noise.update(self.noise, fb.rates_frd_rad_s, fb.q, fb.position_ned_m, fb.velocity_ned_m_s, dt)
        if self.noise.samples != self._noise_samples:  # a new estimate (once per batch)
            self._noise_samples = self.noise.samples
            self.rate_noise = noise.rms(self.noise)[0]

        if self.mode is Mode.DISARMED:
            omega = np.zeros(6)
        elif self.mode is Mode.FAILSAFE:
            omega = self._failsafe_output(t_s)
            if omega is None:
                # stop: command nothing, the flight controller's failsafe takes over. Remember
                # the feedback: a new arm answers it, so a lockstep plant resumes at once.
                self.unanswered = (t_ms, pos, vel, q, rates)
                return
        else:
            s = self.settings
            if self.mode is Mode.IDLE and self.setpoint.position_ned_m[2] < self.ground_z - s.takeoff_threshold_m:
                self._apply(TakeoffSetpoint())
                if self.mode is Mode.FLYING and self._flies_along():
                    height = self.ground_z - self.setpoint.position_ned_m[2]
                    cmd = self.mirror.takeoff(s.vehicle_system_id, s.vehicle_component_id, height, t_s, self._now)
                    self._send(VEHICLE, cmd)
            if self.mode is Mode.FLYING:
                if self.mirror.autopilot_flies:
                    self._follow_autopilot(fb)
                omega = self._fly(fb, dt)
                if not self.mirror.autopilot_flies:
                    self._check_envelope(fb, t_s)
                    self._detect_landing(fb, t_s)
                    self._mirror_target(t_ms, t_s)
            else:
                omega = np.full(6, self.omega_min)
        self.omega_cmd = omega
        self._command(t_ms, flight.controls_from_omega(omega, self.omega_max))
        if t_s - self.last_status_t_s >= 1.0 / self.settings.actuator_status_rate_hz - 1e-9:
            self.last_status_t_s = t_s
            self._send(
                GCS,
                mav.MAVLink_actuator_output_status_message(
                    t_ms * 1000, ACTIVE_ROTORS_MASK, omega.tolist() + [0.0] * 26
                ),
            )
        if (
            self.mode is Mode.FLYING
            and self.last_result is not None
            and t_s - self.last_hover_report_t_s >= HOVER_REPORT_PERIOD_S - 1e-9
        ):
            self.last_hover_report_t_s = t_s
            self._send(
                GCS,
                mav.MAVLink_named_value_float_message(
                    t_ms & 0xFFFFFFFF, b"HOVER_THR", float(self.last_result.control.hover_thrust_scale)
                ),
            )
            self._send(
                GCS,
                mav.MAVLink_named_value_float_message(
                    t_ms & 0xFFFFFFFF, b"REF_SCALE", float(self.last_result.control.reference_scale)
                ),
            )
            self._send(
                GCS,
                mav.MAVLink_named_value_float_message(
                    t_ms & 0xFFFFFFFF, b"TILT_SCALE", float(self.last_result.control.tilt_scale)
                ),
            )
            sigma = noise.rms(self.noise)
            if sigma is not None:
                for name, value in zip(NOISE_NAMES, sigma):
                    self._send(GCS, mav.MAVLink_named_value_float_message(t_ms & 0xFFFFFFFF, name, float(value)))

    def _command(self, t_ms: int, controls) -> None:
        if self.test_fault == "rotor1-over-range" and self.mode.armed:
            controls = [1.5] + list(controls[1:])  # outside [0, 1]: what the bridge must catch
        self.last_controls = controls
        self.counters.commands_sent += 1
        if self.backend is not None:
            self.backend.command(t_ms, controls, self.mode.armed)
            return
        s = self.settings
        self._send_new(
            VEHICLE,
            mav.MAVLink_set_actuator_control_target_message,
            t_ms * 1000,
            0,
            s.vehicle_system_id,
            s.vehicle_component_id,
            controls,
        )

    # ------------------------------------------------------------------ ArduPilot flies along
    def _flies_along(self) -> bool:
        """A real ArduPilot on the MAVLink vehicle link (its bridge mirrors and hands over)."""
        ap = self.autopilot
        return self.backend is None and ap.present and ap.autopilot_type == mav.MAV_AUTOPILOT_ARDUPILOTMEGA

    def _mirror_target(self, t_ms: int, t_s: float) -> None:
        if not self._flies_along() or self.last_result is None:
            return
        c, s = self.last_result.control, self.settings
        msg = self.mirror.target(
            s.vehicle_system_id,
            s.vehicle_component_id,
            t_ms,
            t_s,
            c.ref_pos,
            c.ref_vel,
            c.ref_acc,
            self._airborne(),
            landing=self.setpoint.position_ned_m[2] >= self.ground_z - s.takeoff_threshold_m,
        )
        if msg is not None:
            self._send(VEHICLE, msg)

    def _follow_autopilot(self, fb: Feedback) -> None:
        """ArduPilot has the motors: keep the controllers at the current state, at rest, holding
        the current pose (the hover-thrust estimate kept), so a hand-back starts from here."""
        measured = self.measured_omega if self.settings.measured_speeds else None
        scale = self.flight.ctrl.hover.scale if self.flight is not None else 1.0
        fresh = flight.start(self.model, fb, measured)
        self.flight = fresh._replace(ctrl=controller_initial_state(fb, scale))
        self.setpoint = _pose_setpoint(fb)
        self.landed_since = None

    def _hand_over(self, change: str | None) -> None:
        if change == "taken":
            self.counters.count("autopilot_took_over")
            if self.mode is Mode.FLYING:
                self.statustext(mav.MAV_SEVERITY_WARNING, "autopilot has the motors: following it")
        elif change == "handed_back":
            self.counters.count("autopilot_handed_back")
            if self.mode is Mode.FLYING:
                self.statustext(mav.MAV_SEVERITY_INFO, "motors back: holding here")

    def _fly(self, fb: Feedback, dt: float) -> np.ndarray:
        measured = self.measured_omega if self.settings.measured_speeds else None
        ref = self.flight.ctrl
        sp, self.land_push_m = flight.landing_setpoint(
            self.setpoint, self.ground_z, ref.ref_pos[2], ref.ref_vel[2], self.land_push_m, dt
        )
        self.flight, result = flight.fly(self.flight, self.model, self.control_params, sp, fb, dt, measured)
        if result.decoupler.saturated:
            self.counters.saturated_ticks += 1
        yielded = result.control.tilt_scale < 1.0
        if yielded != self.tilt_yielding:  # the tilt gives way to the position, or is back
            self.tilt_yielding = yielded
            if yielded:
                self.statustext(mav.MAV_SEVERITY_WARNING, "tilt yields: the rotors cannot hold it here")
            else:
                self.statustext(mav.MAV_SEVERITY_INFO, "tilt as asked again")
        self.last_result = result
        if self.observer is not None:
            self.observer.tick(self, fb, result)
        return result.omega_rad_s

    def _check_envelope(self, fb: Feedback, t_s: float) -> None:
        """Losing control: tilt or the distance from the position reference beyond the envelope
        for envelope_time_s → EnvelopeExceeded (once per excursion)."""
        s = self.settings
        qx, qy = fb.q[1], fb.q[2]
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # body z against NED down
        e = self.last_result.control.error
        dist = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        tilt_out = cos_tilt < math.cos(s.envelope_tilt_rad)
        if not (tilt_out or dist > s.envelope_position_error_m):
            if self.envelope_since is not None and dist < 0.5 * s.envelope_position_error_m:
                self.envelope_since, self.envelope_tripped = None, False
            return
        if self.envelope_since is None:
            self.envelope_since = t_s
        if self.envelope_tripped or t_s - self.envelope_since < s.envelope_time_s - 1e-9:
            return
        self.envelope_tripped = True
        tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
        what = f"tilt {tilt_deg:.0f} deg" if tilt_out else f"{dist:.1f} m off"
        self._apply(EnvelopeExceeded(what, s.envelope_action))

    def _detect_landing(self, fb: Feedback, t_s: float) -> None:
        thrust = (
            None if self.last_result is None else flight.thrust_fraction(self.last_result, self.control_params.mass_kg)
        )
        dt = 0.0 if self.rest_t_s is None else t_s - self.rest_t_s
        self.rest_vz, self.rest_t_s = flight.rest_speed(self.rest_vz, fb.velocity_ned_m_s[2], dt), t_s
        if flight.landed(self.setpoint, fb, self.ground_z, thrust, self.rest_vz):
            if self.landed_since is None:
                self.landed_since = t_s
            elif t_s - self.landed_since >= self.settings.land_detect_s:
                self._apply(Landed())
        else:
            self.landed_since = None

    def _failsafe_output(self, t_s: float) -> np.ndarray | None:
        s = self.settings
        if s.failsafe_action == "stop":
            return None
        if self.failsafe_since is None:
            self.failsafe_since = t_s
        return flight.descent_omega(self.model, t_s - self.failsafe_since, s.descend_time_s, s.descend_thrust_fraction)

    # ------------------------------------------------------------------ ground-station link
    #: acted on when sent to every system (target_system 0): MAVLink's routing has broadcasts
    #: processed by every system; the parameter protocol and COMMAND_LONG ("to all systems") use
    #: it. Setpoints stay addressed: a position or attitude is meant for one vehicle.
    _GCS_BROADCAST_OK = frozenset(
        {
            mav.MAVLINK_MSG_ID_COMMAND_LONG,
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
            mav.MAVLINK_MSG_ID_PARAM_SET,
        }
    )

    def _targets_me(self, msg) -> bool:
        s = self.settings
        system_ok = msg.target_system == s.system_id or (
            msg.target_system == 0 and msg.get_msgId() in self._GCS_BROADCAST_OK
        )
        ok = system_ok and msg.target_component in (s.component_id, 0)
        if not ok:
            self.counters.wrong_target += 1
        return ok

    def _authentic(self, msg) -> bool:
        """Signing gate of the ground-station link (see docs/interface.md, "Signing")."""
        verdict = self.verifier.check(msg.get_msgbuf())
        if verdict is signing.Verdict.OK:
            return True
        s = self.settings
        if verdict is signing.Verdict.UNSIGNED and (
            not s.signing_required or (s.allow_unsigned_heartbeat and msg.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT)
        ):
            return True
        self.counters.count(f"signing_{verdict.value}")
        log.warning(
            "signing: dropped %s message %s from %d/%d",
            verdict.value,
            msg.get_type(),
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        return False

    def _on_gcs(self, msg) -> None:
        if self.verifier is not None and not self._authentic(msg):
            return
        if msg.get_srcSystem() not in self.settings.gcs_system_ids:
            self.counters.foreign_source += 1
            return
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self.gcs_heartbeat_s = self._now
            if self.gcs_lost:
                self.gcs_lost = False
                log.info("ground station back")
            return
        handler = self._GCS_HANDLERS.get(mid)
        if handler is not None and self._targets_me(msg):
            handler(self, msg)

    # -- setpoints
    def _on_position_target(self, msg) -> None:
        self._apply_setpoint(
            *position_target(
                self._setpoint_base(),
                msg.coordinate_frame,
                msg.type_mask,
                msg.x,
                msg.y,
                msg.z,
                msg.yaw,
                self.settings.geofence,
            )
        )

    def _on_attitude_target(self, msg) -> None:
        self._apply_setpoint(
            *attitude_target(
                self._setpoint_base(),
                msg.type_mask,
                tuple(msg.q),
                self.settings.max_tilt_rad,
                self.control_params.tilt_limits_rad,
            )
        )

    def _setpoint_base(self) -> Setpoint:
        if self.setpoint is not None:
            return self.setpoint
        return _pose_setpoint(self.feedback) if self.feedback is not None else Setpoint()

    def _apply_setpoint(self, sp: Setpoint | None, why: str | None) -> None:
        if sp is None:
            self.counters.setpoints_rejected += 1
            self.statustext(mav.MAV_SEVERITY_WARNING, why)
            return
        self.counters.setpoints_accepted += 1
        self.setpoint = sp

    # -- parameters
    def _on_param_request_list(self, msg) -> None:
        for i, name in enumerate(paramtable.NAMES):
            self._param_value(name, i)

    def _on_param_request_read(self, msg) -> None:
        name = paramtable.param_id(msg.param_id)
        if 0 <= msg.param_index < len(paramtable.NAMES):
            name = paramtable.NAMES[msg.param_index]
        if name in paramtable.NAMES:
            self._param_value(name, paramtable.index_of(name))
        else:
            self.statustext(mav.MAV_SEVERITY_WARNING, f"param {name[:16]} unknown")

    def _on_param_set(self, msg) -> None:
        name = paramtable.param_id(msg.param_id)
        self.control_params, why = paramtable.set_value(self.control_params, name, msg.param_value, msg.param_type)
        if why:
            self.statustext(mav.MAV_SEVERITY_WARNING, f"rejected: {why}")
        else:
            log.info("param %s = %g", name, msg.param_value)
        if name in paramtable.NAMES:
            self._param_value(name, paramtable.index_of(name))

    def _param_value(self, name: str, index: int) -> None:
        self._send(
            GCS,
            mav.MAVLink_param_value_message(
                name.encode(),
                paramtable.get(self.control_params, name),
                mav.MAV_PARAM_TYPE_REAL32,
                len(paramtable.NAMES),
                index,
            ),
        )

    # -- commands
    def _on_command(self, msg) -> None:
        if msg.command in RELAYED_COMMANDS and self.autopilot.present and self.backend is None:
            self._relay_command(msg)
            return
        if msg.command != mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(msg, mav.MAV_RESULT_UNSUPPORTED)
            return
        if not math.isfinite(msg.param1) or msg.param1 not in (0.0, 1.0):
            self._ack(msg, mav.MAV_RESULT_DENIED)
            self.statustext(mav.MAV_SEVERITY_WARNING, "rejected: arm param1 must be 0 or 1")
            return
        if msg.param1 == 1.0:
            self._apply(
                ArmRequest(
                    self.feedback_fresh(),
                    self.autopilot.present and not self.autopilot.silent(self._now),
                    self._airborne(),
                ),
                msg,
            )
        else:
            self._apply(DisarmRequest(forced=msg.param2 == FORCE_DISARM_MAGIC), msg)

    _GCS_HANDLERS = {
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_position_target,
        mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _on_attitude_target,
        mav.MAVLINK_MSG_ID_COMMAND_LONG: _on_command,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        mav.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
    }


def _pose_setpoint(fb: Feedback) -> Setpoint:
    roll, pitch, yaw = quat_to_euler(fb.q)
    p = fb.position_ned_m
    return Setpoint((float(p[0]), float(p[1]), float(p[2])), roll, pitch, yaw)


def _result_name(result: int) -> str:
    entry = mav.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)
