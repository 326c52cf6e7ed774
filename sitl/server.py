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
- TIMESYNC requests (tc1 = 0) answered as ArduPilot does: tc1 = simulated time since boot (ns),
  ts1 echoed (in lockstep simulated time runs at its own rate: a peer sees the clock skewed).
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
import selectors
import threading
import time
from collections.abc import Callable
from pathlib import Path

from hexlink.config import Config, ScenarioConfig
from hexlink.link.codec import DecodeStats, dialect
from hexlink.service.transport import Address, UdpLink
from sitl.plant import Plant, StateCsvLog
from sitl.vehicle import LOG_REPEAT_S, SimStats, VehicleProtocol  # noqa: F401  (re-exported)

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 1.0
LOCKSTEP_RESEND_S = 1.0
MAX_CATCHUP_S = 0.25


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
        self.vehicle = VehicleProtocol(
            self.plant,
            cfg.vehicle.omega_max_rad_s,
            esc_telemetry=cfg.sim.esc_telemetry,
            physics_rate_hz=cfg.sim.physics_rate_hz,
        )
        self.codec = self.vehicle.codec
        self.stats = self.vehicle.stats
        self.autopilot = self.vehicle.autopilot
        self.link = UdpLink(self.listen_url)
        self.peer: Address | None = None
        self._csv: StateCsvLog | None = None
        self._sel: selectors.BaseSelector | None = None
        self._first_feedback_sent = False
        self._last_feedback_wall = 0.0
        #: ``fn(msg)`` called for every accepted SET_ACTUATOR_CONTROL_TARGET (benches, tests)
        self.command_hooks: list[Callable[[dialect.MAVLink_message], None]] = []
        self._last_command_wall = 0.0
        self._next_heartbeat = 0.0
        self._rt_origin = 0.0  # wall time of simulated t = 0 (real-time mode)
        self._rt_origin_steps = 0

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
    def last_feedback_wall_s(self) -> float:
        """Wall-clock time (the server's clock) of the last feedback sent."""
        return self._last_feedback_wall

    @property
    def decode_stats(self) -> DecodeStats:
        """Datagrams / messages / bad datagrams / bad frames / unknown ids received."""
        return self.codec.stats

    # -- logging ------------------------------------------------------------------------------
    def _warn(self, key: str, msg: str, *args: object) -> None:
        self.vehicle.now_s = self.clock()
        self.vehicle.warn(key, msg, *args)

    # -- sending ------------------------------------------------------------------------------
    def _send_bytes(self, data: bytes) -> None:
        if data and self.peer is not None and not self.link.send(data, self.peer):
            self.stats.send_failures += 1

    def _send_heartbeat(self) -> None:
        self._send_bytes(self.vehicle.heartbeat())

    def _send_feedback(self) -> None:
        """The period's feedback datagram (:meth:`sitl.vehicle.VehicleProtocol.feedback`)."""
        self._send_bytes(self.vehicle.feedback())
        self._last_feedback_wall = self.clock()

    def _feedback_period_done(self) -> None:
        """After each feedback period (and for the first feedback): log the true state, send
        the feedback. A subclass may override it to observe ``self.plant`` at every period
        (``sitl.mission`` does); call ``super()._feedback_period_done()``. Lockstep resends
        do not pass through here."""
        if self._csv is not None:
            self._csv.write(self.plant)
        self._send_bytes(self.vehicle.scenario_events())
        self._send_feedback()

    # -- receiving ----------------------------------------------------------------------------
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
                or (
                    now - self._last_command_wall > LOCKSTEP_RESEND_S
                    and now - self._last_feedback_wall > LOCKSTEP_RESEND_S
                )
            ):
                self.stats.resent_feedback += 1
                self._send_feedback()
        for m in msgs:
            if m.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_LONG:
                self.vehicle.now_s = now
                self._send_bytes(self.vehicle.on_command(m))
                continue
            if m.get_msgId() == dialect.MAVLINK_MSG_ID_TIMESYNC:
                self._send_bytes(self.vehicle.on_timesync(m))  # simulated time: ≠ wall time in lockstep
                continue
            if m.get_msgId() != dialect.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                continue
            self.vehicle.now_s = now
            accepted = self.vehicle.accept_command(m)
            if accepted:
                for hook in self.command_hooks:
                    hook(m)
            if accepted and self.lockstep:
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
