"""``hexlink run``: the companion-computer daemon — the I/O shell around the pure core.

One event loop (``selectors``, no threads) owns two UDP links: the vehicle link (feedback
in, SET_ACTUATOR_CONTROL_TARGET out) and the ground-station link (setpoints, arming,
parameters in; HEARTBEAT, ACTUATOR_OUTPUT_STATUS, STATUSTEXT, PARAM_VALUE, COMMAND_ACK out).
Every ATTITUDE_QUATERNION (or ODOMETRY) from the vehicle runs one control tick with the
newest position and is answered with exactly one SET_ACTUATOR_CONTROL_TARGET.

States (every transition is reported by STATUSTEXT):

======================  ==========================================================  =========
state                   outputs                                                     HEARTBEAT
======================  ==========================================================  =========
DISARMED                all 0 (motors stopped)                                      STANDBY
IDLE (armed, ground)    every motor at Ω_min                                        ACTIVE
FLYING                  controllers + decoupler                                     ACTIVE
FAILSAFE                ``stop``: no command at all (the flight controller's own     CRITICAL
                        failsafe takes over); ``descend``: open-loop descent for
                        ``descend_time_s``, then all 0
======================  ==========================================================  =========

- DISARMED → IDLE: arm command with fresh feedback (else TEMPORARILY_REJECTED). Without a
  setpoint from the ground station, the current pose becomes the setpoint, so nothing jumps.
- IDLE → FLYING: the setpoint lies more than ``takeoff_threshold_m`` above the arming
  position. The controllers start from the current pose at rest (smooth take-off).
- FLYING → IDLE: the setpoint is back on the ground and the vehicle has rested there for
  ``land_detect_s``.
- IDLE/FLYING → FAILSAFE: no feedback for ``feedback_timeout_s``. Leaving FAILSAFE needs a
  new arm command (and fresh feedback).
- any → DISARMED: disarm command (refused while FLYING unless forced with param2 = 21196).

Hostile input (issue 6; tests in tests/test_robust*.py and tests/test_signing.py):

- Every datagram is decoded on its own (:class:`~hexlink.link.codec.Codec`); junk, truncated,
  bit-flipped and oversize datagrams are counted and dropped, never fatal.
- On a ``udpout`` link (the default for both) only datagrams from the address we send to are
  read (``link.peer_address_only``); others are counted as ``foreign_address``.
- Each link accepts only its configured system ids (``link.vehicle_system_id``,
  ``link.gcs_system_ids``); anything else is ignored and counted (``foreign_source``).
- Messages addressed to another system or component are ignored *silently* (counted as
  ``wrong_target``, no STATUSTEXT): on a shared MAVLink link traffic for others is normal,
  not an error, and answering it would let anyone make us flood the ground station.
- Bad demands (NaN, ±inf, outside the geofence, unsupported frame, bad parameter) are
  rejected with a STATUSTEXT and change nothing.
- Signing (:mod:`hexlink.link.signing`): with a key configured, outgoing ground-station messages
  are signed and incoming signed ones verified (verify first, then the stream's timestamp —
  a forged future timestamp cannot lock the ground station out). With
  ``signing.required``, unsigned messages are dropped too (HEARTBEAT allowed if
  ``allow_unsigned_heartbeat``). Drops are counted as ``signing_<verdict>``.
- Ground-station loss (no HEARTBEAT for ``gcs_timeout_s``): ``hold`` keeps the current
  setpoint; ``land`` moves the setpoint to the ground below it.
- The counters are logged in the shutdown line (``stopping: … counters {…}``).
"""

from __future__ import annotations

import argparse
import enum
import logging
import math
import selectors
import signal
import time
from dataclasses import dataclass, field, replace

import numpy as np

from hexlink.link import params as paramtable
from hexlink.config import Config, load_config
from hexlink.core.control import (
    ControllerState,
    ControlParams,
    Feedback,
    Setpoint,
    controller_step,
    initial_state as controller_initial_state,
)
from hexlink.core.decoupler import DecouplerState, build_decoupler, decoupler_step, initial_state as decoupler_initial_state
from hexlink.errors import ConfigError, HexlinkError
from hexlink.core.frames import quat_to_euler
from hexlink.link.codec import Codec, dialect as mav
from hexlink.link.setpoints import attitude_target, position_target
from hexlink.link import signing
from hexlink.service.sdnotify import watchdog_interval_s
from hexlink.service.transport import UdpLink

log = logging.getLogger("hexlink.daemon")

FORCE_DISARM_MAGIC = 21196
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


class State(enum.Enum):
    DISARMED = "DISARMED"
    IDLE = "IDLE"
    FLYING = "FLYING"
    FAILSAFE = "FAILSAFE"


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


class Daemon:
    """The control daemon. Use as a context manager; then :meth:`run` or :meth:`poll`."""

    def __init__(self, cfg: Config, *, vehicle_url: str | None = None, gcs_url: str | None = None,
                 clock=time.monotonic, hooks=None, config_path: str = "<config>"):
        self.cfg = cfg
        self.clock = clock
        self.hooks = hooks  # optional object with frame_in/frame_out/tick/loop callbacks
        self.vehicle_url = vehicle_url or cfg.link.vehicle_url
        self.gcs_url = gcs_url or cfg.link.gcs_url
        v = cfg.vehicle
        self.model = build_decoupler(v, cfg.decoupler)
        self.omega_max = v.omega_max_rad_s
        self.omega_min = v.omega_min_rad_s
        self.control_params = ControlParams.from_config(cfg.control, v.mass_kg, v.inertia_kg_m2)
        self.codec = Codec(cfg.link.system_id, cfg.link.component_id)
        period_s = 1.0 / cfg.sim.feedback_rate_hz
        if cfg.decoupler.speed_source == "measured" and v.motor_time_constant_s > period_s / 5:
            log.warning("speed_source = measured adds each increment to the measured rotor speed: with "
                        "motor_time_constant_s %.3g s > a fifth of the %.3g s control period most of each "
                        "increment is lost and the vehicle may not even take off (use 'command')",
                        v.motor_time_constant_s, period_s)
        key = signing.key_from_config(cfg.signing, config_path)  # ConfigError before any socket
        self.verifier = None if key is None else signing.Verifier(key)
        self.gcs_codec = self.codec if key is None else signing.SigningCodec(
            cfg.link.system_id, cfg.link.component_id, key, cfg.signing.link_id)
        self.counters = Counters()
        self.state = State.DISARMED
        self.setpoint: Setpoint | None = None
        self.ground_z = 0.0
        self.ctrl: ControllerState | None = None
        self.dec: DecouplerState | None = None
        self.freeze = np.zeros(6, dtype=bool)
        self.landed_since: float | None = None
        self.failsafe_since: float | None = None  # feedback time when descent started
        # feedback
        self.position = None  # (t_ms, pos, vel)
        self.last_feedback_wall: float | None = None
        self.last_tick_t_s: float | None = None
        self.measured_omega: np.ndarray | None = None
        self.unanswered = None  # newest feedback left unanswered in FAILSAFE (stop)
        self.omega_cmd = np.zeros(6)
        self.last_controls = [0.0] * 8
        self.last_status_t_s = -math.inf
        # peers
        self.gcs_heartbeat_wall: float | None = None
        self.gcs_lost = False
        self.next_heartbeat = 0.0
        self.stop_requested: str | None = None
        self._sel: selectors.BaseSelector | None = None
        self.vehicle: UdpLink | None = None
        self.gcs: UdpLink | None = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Daemon":
        self.vehicle = UdpLink(self.vehicle_url).__enter__()
        try:
            self.gcs = UdpLink(self.gcs_url).__enter__()
        except OSError:
            self.vehicle.__exit__(None, None, None)
            raise
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.gcs.fileno(), selectors.EVENT_READ, self.gcs)
        self._sel.register(self.vehicle.fileno(), selectors.EVENT_READ, self.vehicle)
        log.info("links open: vehicle %s, gcs %s", self.vehicle_url, self.gcs_url)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._sel is not None:
            self._sel.close()
        for link in (self.gcs, self.vehicle):
            if link is not None:
                link.__exit__(None, None, None)

    def run(self, should_stop=lambda: False) -> int:
        """Loop until :attr:`stop_requested` is set or ``should_stop()`` is true."""
        while self.stop_requested is None and not should_stop():
            self.poll(0.05)
        reason = self.stop_requested or "stop requested"
        self._statustext(mav.MAV_SEVERITY_NOTICE, f"hexlink stopping: {reason}"[:50])
        log.info("stopping: %s; counters %s", reason, self.counter_summary())
        return 0

    def counter_summary(self) -> dict[str, int]:
        """Every counter in one flat dict (daemon, decoder, signing), for logs and tests."""
        c = {k: v for k, v in self.counters.__dict__.items() if k != "extra"}
        c.update(self.counters.extra)
        st = self.codec.stats
        c.update(datagrams=st.datagrams, bad_datagrams=st.bad_datagrams, bad_frames=st.bad_frames, unknown_msgid=st.unknown)
        return c

    def poll(self, max_wait_s: float) -> None:
        """One loop iteration: wait for input (at most ``max_wait_s``), handle it, run timers."""
        now = self.clock()
        wait = max(0.0, min(max_wait_s, self.next_heartbeat - now, self._failsafe_deadline(now) - now))
        events = self._sel.select(wait)
        # the ground station first: a setpoint that arrived before a feedback applies to it
        ready = {key.data for key, _ in events}
        if self.gcs in ready:
            self._drain(self.gcs, self._on_gcs)
        if self.vehicle in ready:
            self._drain(self.vehicle, self._on_vehicle)
        self._timers(self.clock())
        if self.hooks is not None:
            self.hooks.loop(self)

    def _drain(self, link: UdpLink, handler) -> None:
        peer_only = self.cfg.link.peer_address_only and link.mode == "udpout"
        bad_before = self.codec.stats.bad_datagrams
        for data, addr in link.receive():
            if peer_only and addr != self._peer_address(link):
                self._count("foreign_address")
                continue
            for msg in self.codec.decode(data):
                if self.hooks is not None:  # one tlog record per frame, never a whole datagram
                    self.hooks.frame_in(link is self.gcs, msg.get_msgbuf())
                handler(msg)
        if self.codec.stats.bad_datagrams != bad_before:
            self._note_bad(link, self.codec.stats.bad_datagrams - bad_before)

    def _note_bad(self, link: UdpLink, n: int) -> None:
        """Bad datagrams cost one log line per link per ``logging.repeat_interval_s``, with
        the count since the previous line (cheaper than a log call per datagram in a flood)."""
        name = "gcs" if link is self.gcs else "vehicle"
        pending = self._bad_pending = getattr(self, "_bad_pending", {})
        count, since = pending.get(name, (0, None))
        now = self.clock()
        count += n
        if since is None or now - since >= self.cfg.logging.repeat_interval_s:
            log.warning("dropped %d bad datagrams on the %s link", count, name)
            count, since = 0, now
        pending[name] = (count, since)

    def _peer_address(self, link: UdpLink):
        peer = getattr(link, "_resolved_peer", None)
        if peer is None:
            import socket
            try:
                host = socket.gethostbyname(link.host)
            except OSError:
                host = link.host
            peer = link._resolved_peer = (host, link.port)
        return peer

    def _count(self, name: str) -> None:
        self.counters.extra[name] = self.counters.extra.get(name, 0) + 1

    # ------------------------------------------------------------------ sending
    def _send(self, link: UdpLink, msg) -> None:
        data = (self.gcs_codec if link is self.gcs else self.codec).encode(msg)
        link.send(data)
        if self.hooks is not None:
            self.hooks.frame_out(link is self.gcs, data)

    def _statustext(self, severity: int, text: str, log_template: str = "%s", log_args: tuple | None = None) -> None:
        # The log's repeat limiter keys on the template: state changes pass their own (a small
        # fixed set), so one transition is never suppressed as a "repeat" of another STATUSTEXT.
        log.log(logging.WARNING if severity <= mav.MAV_SEVERITY_WARNING else logging.INFO,
                log_template, *(log_args if log_args is not None else (text,)))
        self._send(self.gcs, mav.MAVLink_statustext_message(severity, text[:50].encode()))

    def _heartbeat(self) -> None:
        armed = self.state in (State.IDLE, State.FLYING)
        base_mode = mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        status = {
            State.DISARMED: mav.MAV_STATE_STANDBY,
            State.IDLE: mav.MAV_STATE_ACTIVE,
            State.FLYING: mav.MAV_STATE_ACTIVE,
            State.FAILSAFE: mav.MAV_STATE_CRITICAL,
        }[self.state]
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                           base_mode, 0, status, 3)
        self._send(self.gcs, hb)
        self._send(self.vehicle, hb)

    def _transition(self, new: State, why: str) -> None:
        if new is self.state:
            return
        old, self.state = self.state, new
        severity = mav.MAV_SEVERITY_CRITICAL if new is State.FAILSAFE else mav.MAV_SEVERITY_INFO
        self._statustext(severity, f"{old.value}->{new.value}: {why}"[:50], f"{old.value}->{new.value}: %s", (why,))
        self._heartbeat()

    # ------------------------------------------------------------------ timers
    def _failsafe_deadline(self, now: float) -> float:
        if self.state in (State.IDLE, State.FLYING) and self.last_feedback_wall is not None:
            return self.last_feedback_wall + self.cfg.failsafe.feedback_timeout_s
        return math.inf

    def _timers(self, now: float) -> None:
        if now >= self._failsafe_deadline(now):
            self.failsafe_since = None
            self._transition(State.FAILSAFE, "feedback lost")
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0 / self.cfg.link.heartbeat_rate_hz
            self._heartbeat()
        fs = self.cfg.failsafe
        if (self.gcs_heartbeat_wall is not None and not self.gcs_lost
                and now - self.gcs_heartbeat_wall > fs.gcs_timeout_s):
            self.gcs_lost = True
            log.warning("ground station lost; action: %s", fs.gcs_loss_action)
            if fs.gcs_loss_action == "land" and self.setpoint is not None and self.state is State.FLYING:
                x, y, _ = self.setpoint.position_ned_m
                self.setpoint = replace(self.setpoint, position_ned_m=(x, y, self.ground_z))

    # ------------------------------------------------------------------ vehicle link
    def _on_vehicle(self, msg) -> None:
        if msg.get_srcSystem() != self.cfg.link.vehicle_system_id:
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
            self._tick(msg.time_boot_ms, pos, vel, (msg.q1, msg.q2, msg.q3, msg.q4),
                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif mid == mav.MAVLINK_MSG_ID_ODOMETRY:
            if msg.frame_id != mav.MAV_FRAME_LOCAL_NED or msg.child_frame_id != mav.MAV_FRAME_BODY_FRD:
                self.counters.feedback_rejected += 1
                return
            pos, vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
            self.position = (msg.time_usec // 1000, pos, vel)
            self._tick(msg.time_usec // 1000, pos, vel, tuple(msg.q),
                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif mid == mav.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4:
            self._esc(0, msg.rpm)
        elif mid == mav.MAVLINK_MSG_ID_ESC_TELEMETRY_5_TO_8:
            self._esc(4, msg.rpm[:2])

    def _esc(self, first: int, rpm) -> None:
        if self.measured_omega is None:
            self.measured_omega = self.omega_cmd.copy()
        for k, r in enumerate(rpm):
            self.measured_omega[first + k] = min(float(r) * RPM_TO_RAD_S, self.omega_max)

    def _valid_feedback(self, pos, vel, q, rates) -> bool:
        isfinite = math.isfinite
        for v in (*pos, *vel, *q, *rates):  # a plain loop: a generator costs µs on the hot path
            if not isfinite(v):
                return False
        qw, qx, qy, qz = q
        return abs(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) - 1.0) < 0.05

    def _tick(self, t_ms: int, pos, vel, q, rates) -> None:
        """One control tick, answered by exactly one SET_ACTUATOR_CONTROL_TARGET."""
        if not self._valid_feedback(pos, vel, q, rates):
            self.counters.feedback_rejected += 1
            log.warning("feedback rejected: not finite or quaternion not unit")
            if self.state is not State.FAILSAFE or self.cfg.failsafe.action == "descend":
                self._command(t_ms, self.last_controls)  # answer the tick, change nothing
            return
        self.counters.ticks += 1
        now = self.clock()
        t_s = t_ms / 1000.0
        dt = 1.0 / self.cfg.sim.feedback_rate_hz if self.last_tick_t_s is None else t_s - self.last_tick_t_s
        dt = min(max(dt, 0.0), 0.05)
        self.last_tick_t_s = t_s
        self.last_feedback_wall = now
        # Tuples of Python floats (as pymavlink decoded them), not numpy arrays: the
        # controllers run on plain floats, where 3- and 4-vectors in numpy cost µs per call.
        qw, qx, qy, qz = q
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        fb = Feedback(t_s, tuple(pos), tuple(vel), (qw / n, qx / n, qy / n, qz / n), tuple(rates))
        self.feedback = fb

        if self.state is State.DISARMED:
            omega = np.zeros(6)
        elif self.state is State.FAILSAFE:
            omega = self._failsafe_output(t_s)
            if omega is None:
                # stop: command nothing, the flight controller's failsafe takes over. Remember
                # the feedback: a new arm answers it, so a lockstep plant resumes at once.
                self.unanswered = (t_ms, pos, vel, q, rates)
                return
        else:
            if self.state is State.IDLE and self.setpoint.position_ned_m[2] < self.ground_z - self.cfg.control.takeoff_threshold_m:
                self._start_flight(fb)
            if self.state is State.FLYING:
                omega = self._fly(fb, dt)
                self._detect_landing(fb, t_s)
            else:
                omega = np.full(6, self.omega_min)
        self.omega_cmd = omega
        omega_max = self.omega_max
        controls = [min(1.0, max(0.0, w / omega_max)) for w in omega.tolist()] + [0.0, 0.0]
        self._command(t_ms, controls)
        if t_s - self.last_status_t_s >= 1.0 / self.cfg.link.actuator_status_rate_hz - 1e-9:
            self.last_status_t_s = t_s
            self._send(self.gcs, mav.MAVLink_actuator_output_status_message(
                t_ms * 1000, 0b111111, omega.tolist() + [0.0] * 26))

    def _command(self, t_ms: int, controls) -> None:
        self.last_controls = controls
        link = self.cfg.link
        self._send(self.vehicle, mav.MAVLink_set_actuator_control_target_message(
            t_ms * 1000, 0, link.vehicle_system_id, link.vehicle_component_id, controls))
        self.counters.commands_sent += 1

    def _start_flight(self, fb: Feedback) -> None:
        self.ctrl = controller_initial_state(fb)
        if self.cfg.decoupler.speed_source == "measured" and self.measured_omega is not None:
            # anchor the increments to what the rotors really do (idle at take-off)
            self.dec = decoupler_initial_state(self.model, self.measured_omega ** 2)
        else:
            self.dec = decoupler_initial_state(self.model)
        self.freeze = np.zeros(6, dtype=bool)
        self.landed_since = None
        self._transition(State.FLYING, "take-off")

    def _fly(self, fb: Feedback, dt: float) -> np.ndarray:
        self.ctrl, out = controller_step(self.ctrl, self.setpoint, fb, dt, self.control_params, self.freeze)
        omega2_now = None
        if self.cfg.decoupler.speed_source == "measured" and self.measured_omega is not None:
            omega2_now = self.measured_omega ** 2
        self.dec, dout = decoupler_step(self.model, self.dec, out.u, omega2_now)
        self.freeze = np.asarray(dout.channel_scale) < 1.0
        if dout.saturated:
            self.counters.saturated_ticks += 1
        if self.hooks is not None:
            self.hooks.tick(self, fb, out, dout)
        return np.asarray(dout.omega_rad_s, dtype=float)

    def _detect_landing(self, fb: Feedback, t_s: float) -> None:
        on_ground_sp = self.setpoint.position_ned_m[2] >= self.ground_z - 0.05
        resting = fb.position_ned_m[2] >= self.ground_z - 0.05 and abs(fb.velocity_ned_m_s[2]) < 0.1
        if on_ground_sp and resting:
            if self.landed_since is None:
                self.landed_since = t_s
            elif t_s - self.landed_since >= self.cfg.control.land_detect_s:
                self._transition(State.IDLE, "landed")
        else:
            self.landed_since = None

    def _failsafe_output(self, t_s: float) -> np.ndarray | None:
        fs = self.cfg.failsafe
        if fs.action == "stop":
            return None
        if self.failsafe_since is None:
            self.failsafe_since = t_s
        if t_s - self.failsafe_since >= fs.descend_time_s:
            return np.zeros(6)
        w2 = np.clip(self.model.omega2_hover * fs.descend_thrust_fraction, self.omega_min ** 2, self.omega_max ** 2)
        return np.sqrt(w2)

    def feedback_fresh(self) -> bool:
        return (self.last_feedback_wall is not None
                and self.clock() - self.last_feedback_wall <= self.cfg.failsafe.feedback_timeout_s)

    # ------------------------------------------------------------------ ground-station link
    def _targets_me(self, msg) -> bool:
        ok = msg.target_system == self.cfg.link.system_id and msg.target_component in (self.cfg.link.component_id, 0)
        if not ok:
            self.counters.wrong_target += 1
        return ok

    def _authentic(self, msg) -> bool:
        """Signing gate of the ground-station link (see the module docstring)."""
        verdict = self.verifier.check(msg.get_msgbuf())
        if verdict is signing.Verdict.OK:
            return True
        sc = self.cfg.signing
        if verdict is signing.Verdict.UNSIGNED and (not sc.required or (
                sc.allow_unsigned_heartbeat and msg.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT)):
            return True
        self._count(f"signing_{verdict.value}")
        log.warning("signing: dropped %s message %s from %d/%d", verdict.value, msg.get_type(),
                    msg.get_srcSystem(), msg.get_srcComponent())
        return False

    def _on_gcs(self, msg) -> None:
        if self.verifier is not None and not self._authentic(msg):
            return
        if msg.get_srcSystem() not in self.cfg.link.gcs_system_ids:
            self.counters.foreign_source += 1
            return
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self.gcs_heartbeat_wall = self.clock()
            if self.gcs_lost:
                self.gcs_lost = False
                log.info("ground station back")
        elif mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._targets_me(msg):
                self._apply_setpoint(*position_target(self._setpoint_base(), msg.coordinate_frame, msg.type_mask,
                                                      msg.x, msg.y, msg.z, msg.yaw, self.cfg.geofence))
        elif mid == mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if self._targets_me(msg):
                self._apply_setpoint(*attitude_target(self._setpoint_base(), msg.type_mask, tuple(msg.q),
                                                      math.radians(self.cfg.control.max_tilt_deg)))
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            if self._targets_me(msg):
                self._on_command(msg)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._targets_me(msg):
                for i, name in enumerate(paramtable.NAMES):
                    self._param_value(name, i)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._targets_me(msg):
                name = _param_id(msg.param_id)
                if msg.param_index >= 0 and msg.param_index < len(paramtable.NAMES):
                    name = paramtable.NAMES[msg.param_index]
                if name in paramtable.NAMES:
                    self._param_value(name, paramtable.index_of(name))
                else:
                    self._statustext(mav.MAV_SEVERITY_WARNING, f"param {name[:16]} unknown")
        elif mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            if self._targets_me(msg):
                name = _param_id(msg.param_id)
                self.control_params, why = paramtable.set_value(self.control_params, name, msg.param_value, msg.param_type)
                if why:
                    self._statustext(mav.MAV_SEVERITY_WARNING, f"rejected: {why}")
                else:
                    log.info("param %s = %g", name, msg.param_value)
                if name in paramtable.NAMES:
                    self._param_value(name, paramtable.index_of(name))

    def _setpoint_base(self) -> Setpoint:
        if self.setpoint is not None:
            return self.setpoint
        fb = getattr(self, "feedback", None)
        return self._pose_setpoint(fb) if fb is not None else Setpoint()

    @staticmethod
    def _pose_setpoint(fb: Feedback) -> Setpoint:
        roll, pitch, yaw = quat_to_euler(fb.q)
        p = fb.position_ned_m
        return Setpoint((float(p[0]), float(p[1]), float(p[2])), roll, pitch, yaw)

    def _apply_setpoint(self, sp: Setpoint | None, why: str | None) -> None:
        if sp is None:
            self.counters.setpoints_rejected += 1
            self._statustext(mav.MAV_SEVERITY_WARNING, why)
            return
        self.counters.setpoints_accepted += 1
        self.setpoint = sp

    def _param_value(self, name: str, index: int) -> None:
        self._send(self.gcs, mav.MAVLink_param_value_message(
            name.encode(), paramtable.get(self.control_params, name), paramtable.MAV_PARAM_TYPE_REAL32,
            len(paramtable.NAMES), index))

    def _ack(self, msg, result: int) -> None:
        self._send(self.gcs, mav.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command(self, msg) -> None:
        if msg.command != mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(msg, mav.MAV_RESULT_UNSUPPORTED)
            return
        if not math.isfinite(msg.param1) or msg.param1 not in (0.0, 1.0):
            self._ack(msg, mav.MAV_RESULT_DENIED)
            self._statustext(mav.MAV_SEVERITY_WARNING, "rejected: arm param1 must be 0 or 1")
            return
        if msg.param1 == 1.0:
            self._arm(msg)
        else:
            forced = msg.param2 == FORCE_DISARM_MAGIC
            if self.state is State.FLYING and not forced:
                self._ack(msg, mav.MAV_RESULT_DENIED)
                self._statustext(mav.MAV_SEVERITY_WARNING, "rejected: disarm in flight needs force")
                return
            self._ack(msg, mav.MAV_RESULT_ACCEPTED)
            self._transition(State.DISARMED, "disarm command")

    def _arm(self, msg) -> None:
        if self.state in (State.IDLE, State.FLYING):
            self._ack(msg, mav.MAV_RESULT_ACCEPTED)
            return
        if not self.feedback_fresh():
            self._ack(msg, mav.MAV_RESULT_TEMPORARILY_REJECTED)
            self._statustext(mav.MAV_SEVERITY_WARNING, "rejected: arm without fresh feedback")
            return
        fb = self.feedback
        if self.setpoint is None:
            self.setpoint = self._pose_setpoint(fb)
        self.ground_z = float(fb.position_ned_m[2]) if self.state is State.DISARMED else self.ground_z
        self._ack(msg, mav.MAV_RESULT_ACCEPTED)
        self._transition(State.IDLE, "arm command")
        # airborne re-arm (after failsafe) holding the current pose: fly at once
        if fb.position_ned_m[2] < self.ground_z - self.cfg.control.takeoff_threshold_m:
            self._start_flight(fb)
        if self.unanswered is not None:  # the feedback the failsafe left unanswered
            pending, self.unanswered = self.unanswered, None
            self.last_tick_t_s = None
            self._tick(*pending)


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


# ---------------------------------------------------------------------- CLI entry point


class Recorder:
    """The daemon's hooks: flight logs, health file, systemd watchdog. Every part optional.

    - ``frame_in`` / ``frame_out``: every datagram of both links goes into the .tlog.
    - ``tick``: one tick-log row per control tick in flight.
    - ``loop``: once per loop iteration — the health file and WATCHDOG=1 are driven from the
      control loop itself, so a stuck loop stops both.
    """

    def __init__(self, tlog=None, ticklog=None, health=None, notifier=None, clock=time.monotonic):
        self.tlog = tlog
        self.ticklog = ticklog
        self.health = health
        self.notifier = notifier
        self.clock = clock
        interval = None if notifier is None else watchdog_interval_s()
        self.watchdog_period_s = interval
        self._next_watchdog = 0.0

    def frame_in(self, from_gcs: bool, data: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(data)

    frame_out = frame_in

    def tick(self, daemon: "Daemon", fb: Feedback, out, dout) -> None:
        if self.ticklog is not None:
            self.ticklog.write(fb.time_s, daemon.setpoint.as_dof(), fb.as_dof(), out.u, dout.du,
                               dout.omega_rad_s, dout.saturated, dout.channel_scale)

    def loop(self, daemon: "Daemon") -> None:
        now = self.clock()
        if self.health is not None:
            self.health.beat(now)
        if self.watchdog_period_s is not None and now >= self._next_watchdog:
            self.notifier.watchdog()
            self._next_watchdog = now + self.watchdog_period_s


def run_from_args(args: argparse.Namespace) -> int:
    """``hexlink run``: load and validate everything, open the links, then fly until a signal."""
    import contextlib
    import os

    from hexlink.service.health import ENV_HEALTH_FILE, HealthBeat
    from hexlink.service.logs import flush_suppressed, setup_logging
    from hexlink.service.sdnotify import Notifier
    from hexlink.service.ticklog import TickLogWriter
    from hexlink.service.tlog import TlogWriter, expand_log_path

    cfg = load_config(args.config)
    lc = cfg.logging
    setup_logging(getattr(args, "log_format", None) or lc.format, lc.level, lc.repeat_interval_s)
    try:
        daemon = Daemon(cfg, vehicle_url=args.vehicle, gcs_url=args.gcs, config_path=args.config)
    except ConfigError:
        raise
    except HexlinkError as exc:
        raise ConfigError(args.config, getattr(exc, "field", "vehicle"), getattr(exc, "problem", str(exc))) from None


    def _stop(signum, _frame):
        daemon.stop_requested = signal.Signals(signum).name
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    with contextlib.ExitStack() as stack:
        notifier = stack.enter_context(Notifier.from_env())
        tlog = ticklog = None
        if lc.tlog_path:
            tlog = stack.enter_context(TlogWriter(expand_log_path(lc.tlog_path)))
        if lc.tick_log_path:
            ticklog = stack.enter_context(TickLogWriter(
                expand_log_path(lc.tick_log_path), omega_min_rad_s=cfg.vehicle.omega_min_rad_s,
                omega_max_rad_s=cfg.vehicle.omega_max_rad_s))
        health_path = os.environ.get(ENV_HEALTH_FILE)
        daemon.hooks = Recorder(tlog, ticklog, HealthBeat(health_path) if health_path else None, notifier)
        try:
            stack.enter_context(daemon)
        except OSError as exc:
            log.error("cannot open links: %s", exc)
            return 1
        notifier.ready(f"links open: vehicle {daemon.vehicle_url}, gcs {daemon.gcs_url}")
        rc = daemon.run()
        notifier.stopping(f"stopping: {daemon.stop_requested}")
        flush_suppressed()
        return rc
