"""The simulator's MAVLink endpoint (system 1, component 1 — INTERFACE.md "Vehicle link").

Out, to the peer:

- HEARTBEAT at 1 Hz of wall-clock time (MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_GENERIC,
  system_status ACTIVE) once a peer is known — wall clock also in lockstep, so the peer's
  3-second link-loss check holds however fast or slow simulated time runs.
- Every feedback period: LOCAL_POSITION_NED, then ATTITUDE_QUATERNION (q1..q4 = w, x, y, z;
  body rates FRD), same time_boot_ms; with ``sim.esc_telemetry`` also
  ESC_TELEMETRY_1_TO_4 and ESC_TELEMETRY_5_TO_8 — all in one datagram (one sendto per period;
  each frame is complete, so per-datagram and stream parsers both read it) (rpm of the *actual* rotor speeds, rounded,
  ardupilotmega dialect; ``count`` = feedback counter mod 65536; other fields 0).

In, from anybody:

- SET_ACTUATOR_CONTROL_TARGET with group_mlx 0 and target (1, 1), (1, 0) or (0, 0) — i.e. our
  system and component, our system's broadcast component, or full broadcast; anything else
  (another target, another group) is rejected and counted. ``controls[i−1]·Ω_max`` is rotor i's
  command after clamping controls to [0, 1]; a non-finite control counts as 0 and is counted.
  controls[6], controls[7] are ignored.
- Any other valid message only marks its sender as the peer.

The peer is the address of the last datagram that held at least one valid MAVLink frame (so a
stray junk datagram cannot redirect the feedback); with a ``udpout:`` listen URL the configured
address is used instead. Every datagram is decoded on its own by :class:`hexlink.link.codec.Codec`;
bad input is counted (``decode_stats``) and logged at most once per ``LOG_REPEAT_S`` per kind,
never fatal.

Lockstep: the first feedback (t = 0) goes out as soon as a peer is heard; then every accepted
command is applied, the plant advances exactly one feedback period and the next feedback goes
out. If the peer is heard (e.g. its HEARTBEAT) but no command has come for ``LOCKSTEP_RESEND_S``
of wall time since the last feedback — a lost datagram, or a restarted peer — the last feedback
is sent again (same time_boot_ms; counted in ``stats.resent_feedback``).

Real time: simulated time follows the wall clock, physics step by physics step, using the
newest command (the last one is held if commands stop). When the host falls more than
``MAX_CATCHUP_S`` behind, the backlog is dropped (``stats.realtime_overruns``).

In-process use (tests, ``hexlink demo``)::

    with SimServer(cfg, "udpin:127.0.0.1:14560", lockstep=True) as srv:
        stop = threading.Event()
        t = threading.Thread(target=srv.run, kwargs={"stop_event": stop}); t.start()
        ...; stop.set(); t.join()

or drive it yourself with :meth:`SimServer.poll_once`.
"""

from __future__ import annotations

import logging
import math
import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hexlink.config import Config, ScenarioConfig
from hexlink.link.codec import Codec, DecodeStats, dialect
from hexlink.service.transport import Address, UdpLink
from sitl.plant import Plant, StateCsvLog

log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = 1
HEARTBEAT_PERIOD_S = 1.0
LOCKSTEP_RESEND_S = 1.0
MAX_CATCHUP_S = 0.25
LOG_REPEAT_S = 5.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


@dataclass
class SimStats:
    """What the endpoint did (bad input is in :attr:`SimServer.decode_stats`)."""

    commands: int = 0  #: accepted SET_ACTUATOR_CONTROL_TARGET
    rejected_commands: int = 0  #: wrong target or group
    nonfinite_controls: int = 0  #: NaN / ±inf controls, each treated as 0
    feedback_sent: int = 0  #: LOCAL_POSITION_NED + ATTITUDE_QUATERNION pairs (incl. resends)
    resent_feedback: int = 0
    heartbeats_sent: int = 0
    send_failures: int = 0
    realtime_overruns: int = 0


class SimServer:
    """The simulator behind a UDP MAVLink endpoint. Use as a context manager.

    ``cfg``: the whole config (``vehicle`` and ``sim`` are read). ``listen_url`` defaults to
    ``cfg.sim.listen_url``, ``lockstep`` to ``cfg.sim.lockstep``, ``scenario`` to
    ``cfg.sim.scenario``. ``log_path``: CSV of the true state, one row per feedback period
    (columns :data:`sitl.plant.CSV_COLUMNS`). Config problems raise
    :class:`hexlink.errors.ConfigError` here, before anything is opened.
    """

    def __init__(
        self,
        cfg: Config,
        listen_url: str | None = None,
        lockstep: bool | None = None,
        log_path: str | Path | None = None,
        *,
        scenario: ScenarioConfig | None = None,
        source: str = "<config>",
        clock: Callable[[], float] = time.monotonic,
    ):
        self.cfg = cfg
        self.listen_url = listen_url or cfg.sim.listen_url
        self.lockstep = cfg.sim.lockstep if lockstep is None else bool(lockstep)
        self.log_path = Path(log_path) if log_path is not None else None
        self.clock = clock
        self.plant = Plant(cfg.vehicle, cfg.sim, scenario, source=source)
        self.omega_max_rad_s = cfg.vehicle.omega_max_rad_s
        self.esc_telemetry = cfg.sim.esc_telemetry
        self.codec = Codec(SYSTEM_ID, COMPONENT_ID)
        self.stats = SimStats()
        self.link = UdpLink(self.listen_url)
        self.peer: Address | None = None
        self._csv: StateCsvLog | None = None
        self._sel: selectors.BaseSelector | None = None
        self._first_feedback_sent = False
        self._last_feedback_wall = 0.0
        self._last_command_wall = 0.0
        self._next_heartbeat = 0.0
        self._rt_origin = 0.0  # wall time of simulated t = 0 (real-time mode)
        self._rt_origin_steps = 0
        self._log_last: dict[str, float] = {}
        self._log_suppressed: dict[str, int] = {}

    # -- resources ----------------------------------------------------------------------------
    def __enter__(self) -> "SimServer":
        self.link.__enter__()
        try:
            if self.log_path is not None:
                self._csv = StateCsvLog(self.log_path).__enter__()
            self._sel = selectors.DefaultSelector()
            self._sel.register(self.link.fileno(), selectors.EVENT_READ)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        now = self.clock()
        self._rt_origin = now
        self._rt_origin_steps = self.plant.steps
        self._next_heartbeat = now
        if self.link.mode == "udpout":
            self.peer = self.link.peer
        if not self.lockstep and self._csv is not None:
            self._csv.write(self.plant)
        log.info("sitl listening on %s (%s)", self.listen_url, "lockstep" if self.lockstep else "real time")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        if self._csv is not None:
            self._csv.__exit__(None, None, None)
            self._csv = None
        self.link.__exit__(None, None, None)

    @property
    def local_address(self) -> Address:
        """The bound (host, port)."""
        return self.link.local_address

    @property
    def decode_stats(self) -> DecodeStats:
        """Datagrams / messages / bad datagrams / bad frames / unknown ids received."""
        return self.codec.stats

    # -- logging ------------------------------------------------------------------------------
    def _warn(self, key: str, msg: str, *args: object) -> None:
        """Rate-limited warning: at most one line per ``key`` per LOG_REPEAT_S."""
        now = self.clock()
        last = self._log_last.get(key)
        if last is not None and now - last < LOG_REPEAT_S:
            self._log_suppressed[key] = self._log_suppressed.get(key, 0) + 1
            return
        self._log_last[key] = now
        n = self._log_suppressed.pop(key, 0)
        if n:
            log.warning(msg + " (%d more since last report)", *args, n)
        else:
            log.warning(msg, *args)

    # -- sending ------------------------------------------------------------------------------
    def _send(self, msg: dialect.MAVLink_message) -> None:
        if self.peer is None:
            return
        if not self.link.send(self.codec.encode(msg), self.peer):
            self.stats.send_failures += 1

    def _send_heartbeat(self) -> None:
        self._send(
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_HEXAROTOR, dialect.MAV_AUTOPILOT_GENERIC, 0, 0, dialect.MAV_STATE_ACTIVE, 3
            )
        )
        self.stats.heartbeats_sent += 1

    def _send_feedback(self) -> None:
        """One datagram: LOCAL_POSITION_NED, (ESC_TELEMETRY_1_TO_4, _5_TO_8,) ATTITUDE_QUATERNION.

        The rotor speeds go before ATTITUDE_QUATERNION, which triggers the peer's control tick,
        so a daemon using measured speeds (module 110) sees this period's, not the last one's.
        """
        fb = self.plant.feedback()
        t = fb.time_boot_ms & 0xFFFFFFFF
        p, v, q, w = fb.position_ned_m, fb.velocity_ned_m_s, fb.quat_wxyz, fb.rate_frd_rad_s
        enc = self.codec.encode
        data = enc(dialect.MAVLink_local_position_ned_message(t, p[0], p[1], p[2], v[0], v[1], v[2]))
        if self.esc_telemetry:
            rpm = [min(65535, max(0, round(o * RAD_S_TO_RPM))) for o in fb.omega_rad_s]
            rpm += [0] * (8 - len(rpm))
            count = [self.stats.feedback_sent & 0xFFFF] * 4
            z4 = [0, 0, 0, 0]
            data += enc(dialect.MAVLink_esc_telemetry_1_to_4_message(z4, z4, z4, z4, rpm[0:4], count))
            data += enc(dialect.MAVLink_esc_telemetry_5_to_8_message(z4, z4, z4, z4, rpm[4:8], count))
        data += enc(dialect.MAVLink_attitude_quaternion_message(t, q[0], q[1], q[2], q[3], w[0], w[1], w[2], (0.0, 0.0, 0.0, 0.0)))
        if self.peer is not None and not self.link.send(data, self.peer):
            self.stats.send_failures += 1
        self.stats.feedback_sent += 1
        self._last_feedback_wall = self.clock()

    def _feedback_period_done(self) -> None:
        """After each feedback period (and for the first feedback): log the true state, send
        the feedback. A subclass may override it to observe ``self.plant`` at every period
        (``sitl.mission`` does); call ``super()._feedback_period_done()``. Lockstep resends
        do not pass through here."""
        if self._csv is not None:
            self._csv.write(self.plant)
        self._send_feedback()

    # -- receiving ----------------------------------------------------------------------------
    def _controls_to_omega(self, controls: list[float]) -> tuple[float, ...]:
        out = []
        for c in controls[:6]:
            if not math.isfinite(c):
                self.stats.nonfinite_controls += 1
                self._warn("nonfinite", "non-finite actuator control treated as 0")
                c = 0.0
            out.append(min(1.0, max(0.0, c)) * self.omega_max_rad_s)
        return tuple(out)

    def _accept_command(self, msg: dialect.MAVLink_message) -> bool:
        ts, tc = msg.target_system, msg.target_component
        target_ok = (ts == SYSTEM_ID and tc in (COMPONENT_ID, 0)) or (ts == 0 and tc == 0)
        if not target_ok or msg.group_mlx != 0:
            self.stats.rejected_commands += 1
            self._warn("target", "SET_ACTUATOR_CONTROL_TARGET for target (%d, %d) group %d rejected", ts, tc, msg.group_mlx)
            return False
        self.plant.set_command(self._controls_to_omega(list(msg.controls)))
        self.stats.commands += 1
        return True

    def _handle_datagram(self, data: bytes, addr: Address) -> None:
        before = self.codec.stats.bad_frames
        msgs = self.codec.decode(data)
        if self.codec.stats.bad_frames != before:
            self._warn("bad", "bad or truncated MAVLink data from %s:%d dropped", addr[0], addr[1])
        if not msgs:
            return
        now = self.clock()
        new_peer = False
        if self.link.mode == "udpin":
            if self.peer is None:
                self._next_heartbeat = now  # greet a new peer at once
            elif addr != self.peer:
                log.info("sitl peer is now %s:%d", addr[0], addr[1])
                new_peer = True
            self.peer = addr
        if self.lockstep:
            has_command = any(m.get_msgId() == dialect.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET for m in msgs)
            if not self._first_feedback_sent:
                self._first_feedback_sent = True
                self._last_command_wall = now
                self._feedback_period_done()
            elif not has_command and (
                new_peer
                or (now - self._last_command_wall > LOCKSTEP_RESEND_S and now - self._last_feedback_wall > LOCKSTEP_RESEND_S)
            ):
                self.stats.resent_feedback += 1
                self._send_feedback()
        for m in msgs:
            if m.get_msgId() != dialect.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                continue
            if self._accept_command(m) and self.lockstep:
                self._last_command_wall = now
                self.plant.step_feedback_period()
                self._feedback_period_done()

    # -- the loop -----------------------------------------------------------------------------
    def _advance_realtime(self, now: float) -> None:
        plant = self.plant
        target = self._rt_origin_steps + int((now - self._rt_origin) * self.cfg.sim.physics_rate_hz)
        behind = target - plant.steps
        if behind * plant.dt_s > MAX_CATCHUP_S:
            self.stats.realtime_overruns += 1
            self._warn("overrun", "sitl fell %.3f s behind real time; dropping the backlog", behind * plant.dt_s)
            self._rt_origin = now
            self._rt_origin_steps = plant.steps
            return
        spf = plant.steps_per_feedback
        while plant.steps < target:
            plant.step(1)
            if plant.steps % spf == 0:
                self._feedback_period_done()

    def _next_wakeup(self, now: float, timeout_s: float) -> float:
        wait = min(timeout_s, self._next_heartbeat - now)
        if not self.lockstep:
            next_fb = (self.plant.steps // self.plant.steps_per_feedback + 1) * self.plant.steps_per_feedback
            due = self._rt_origin + (next_fb - self._rt_origin_steps) * self.plant.dt_s
            wait = min(wait, due - now)
        return max(0.0, wait)

    def poll_once(self, timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for input (less when something is due), handle what came,
        send what is due. Never raises on bad input."""
        assert self._sel is not None, "SimServer used outside its context"
        now = self.clock()
        if self._sel.select(self._next_wakeup(now, timeout_s)):
            for data, addr in self.link.receive():
                self._handle_datagram(data, addr)
        now = self.clock()
        if not self.lockstep:
            self._advance_realtime(now)
        if now >= self._next_heartbeat:
            if self.peer is not None:
                self._send_heartbeat()
            self._next_heartbeat = max(self._next_heartbeat + HEARTBEAT_PERIOD_S, now)

    def run(
        self,
        stop_event: threading.Event | None = None,
        *,
        max_periods: int | None = None,
        duration_s: float | None = None,
        poll_s: float = 0.05,
    ) -> None:
        """Serve until ``stop_event`` is set, or ``max_periods`` feedback periods or
        ``duration_s`` of simulated time have passed."""
        spf = self.plant.steps_per_feedback
        start = self.plant.steps
        while True:
            if stop_event is not None and stop_event.is_set():
                return
            if max_periods is not None and (self.plant.steps - start) >= max_periods * spf:
                return
            if duration_s is not None and self.plant.t_s >= duration_s - 1e-12:
                return
            self.poll_once(poll_s)
