"""A whole flight in one process, no sockets: the daemon's session against the simulator.

The daemon side is :class:`hexlink.link.session.DaemonSession` — the same object ``hexlink run``
drives, so modes, controllers, decoupler and the autopilot handshake are the real control
path. The vehicle side is :class:`sitl.vehicle.VehicleProtocol` around the plant. Bytes pass
between them through :class:`MemoryLink` queues, in lockstep; the clock of both is simulated
time, so a run is a pure function of (config, scenario, script): deterministic, and as fast
as the CPU allows (campaigns, batch tests).

Differences from the UDP lockstep (:class:`sitl.mission.Mission`), both deliberate:
- When the daemon sends no motor command for a period (FAILSAFE ``stop``), simulated time goes
  on with the last command held (a real vehicle does not wait); the UDP face waits instead.
- The scripted ground station's messages take effect on the feedback they precede, exactly,
  with no sync ping (there is no network to reorder them).
"""

from __future__ import annotations

import random
from collections import deque
from pathlib import Path

from hexlink.config import Config, ScenarioConfig
from hexlink.config.build import control_params, decoupler
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.session import GCS, VEHICLE, DaemonSession, settings_from_config
from sitl.plant import Plant
from sitl.script import GCS_COMPONENT, GCS_SYSTEM, GroundStationScript
from sitl.vehicle import VehicleProtocol

HEARTBEAT_PERIOD_S = 1.0


class MemoryLink:
    """One direction of an in-memory link: ``send(bytes)`` queues, ``take()`` drains in order.
    A pair of these (like h11's ConnectionPair) joins two sans-I/O endpoints."""

    def __init__(self) -> None:
        self._q: deque[bytes] = deque()
        self.sent = 0

    def send(self, data: bytes) -> bool:
        self._q.append(data)
        self.sent += 1
        return True

    def take(self) -> list[bytes]:
        out = list(self._q)
        self._q.clear()
        return out


class InProcessFlight(GroundStationScript):
    """``with InProcessFlight(cfg) as f: f.arm(0.5); f.goto(1, 0, 0, -2); f.run_until(10)``.

    ``cfg``: one validated config (the daemon reads its sections, the plant ``[vehicle]`` and
    ``[sim]``). ``scenario`` replaces ``[sim.scenario]`` (the plant's, not the daemon's).
    ``feedback_drop_rate`` (0..1) and ``feedback_delay_periods`` (≥ 0) degrade the vehicle →
    daemon direction, seeded by ``seed``. ``observer``: the session's flight-recorder hooks.
    """

    def __init__(
        self,
        cfg: Config,
        *,
        scenario: ScenarioConfig | None = None,
        source: str = "<config>",
        gcs_heartbeat_period_s: float | None = 1.0,
        feedback_drop_rate: float = 0.0,
        feedback_delay_periods: int = 0,
        seed: int = 0,
        observer=None,
    ):
        super().__init__(cfg, gcs_heartbeat_period_s)
        self.plant = Plant(cfg.vehicle, cfg.sim, scenario, source=source)
        self.vehicle = VehicleProtocol(
            self.plant,
            cfg.vehicle.omega_max_rad_s,
            esc_telemetry=cfg.sim.esc_telemetry,
            physics_rate_hz=cfg.sim.physics_rate_hz,
        )
        self.session = DaemonSession(
            settings_from_config(cfg), decoupler(cfg, source), control_params(cfg), observer=observer
        )
        self.gcs_codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        self.to_daemon = {VEHICLE: MemoryLink(), GCS: MemoryLink()}
        self._drop_rate = feedback_drop_rate
        self._delay: deque[bytes] = deque()
        self._delay_periods = feedback_delay_periods
        self._rng = random.Random(seed)
        self._next_vehicle_heartbeat = 0.0
        self.commands = 0
        self.held_periods = 0  # periods flown on a held command (no answer from the daemon)

    def __enter__(self) -> "InProcessFlight":
        self._exchange()
        self.send(self.gcs_heartbeat())
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def now_s(self) -> float:
        return self.plant.t_s

    # -- the ground station
    def send(self, msg) -> None:
        self.to_daemon[GCS].send(self.gcs_codec.encode(msg))
        self._deliver()

    # -- plumbing
    def _deliver(self) -> None:
        """Hand the daemon what was sent to it, then carry its answers; repeat until quiet."""
        for side in (GCS, VEHICLE):
            for data in self.to_daemon[side].take():
                self.session.receive_bytes(side, data, self.now_s)
        self._exchange()

    def _exchange(self) -> int:
        """Run the session's timers and carry what it sends; returns motor commands applied."""
        applied = 0
        for _ in range(8):  # replies can cause replies (arm → ACK + HEARTBEAT → IDLE); bounded
            self.session.poll(self.now_s)
            out = self.session.outgoing()
            if not out:
                break
            replied = False  # without a reply the session has nothing new to say at this instant
            for side, data in out:
                if side == GCS:
                    for m in self.gcs_codec.decode(data):
                        self.on_gcs_message(m)
                    continue
                for m in self.vehicle.codec.decode(data):
                    mid = m.get_msgId()
                    if mid == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                        applied += self.vehicle.accept_command(m)
                    elif mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                        reply = self.vehicle.on_command(m)
                        if reply:
                            self.session.receive_bytes(VEHICLE, reply, self.now_s)
                            replied = True
                    elif mid == mav.MAVLINK_MSG_ID_TIMESYNC:
                        reply = self.vehicle.on_timesync(m)  # at once: a round trip of 0
                        if reply:
                            self.session.receive_bytes(VEHICLE, reply, self.now_s)
            if not replied:
                break
        return applied

    def _vehicle_to_daemon(self, data: bytes) -> None:
        if self._drop_rate > 0.0 and self._rng.random() < self._drop_rate:
            return
        if self._delay_periods > 0:
            self._delay.append(data)
            if len(self._delay) <= self._delay_periods:
                return
            data = self._delay.popleft()
        self.session.receive_bytes(VEHICLE, data, self.now_s)

    def _period(self) -> None:
        """One feedback period: scripted actions, heartbeats, feedback, the daemon's answer."""
        v = self.vehicle
        self._on_period(self.plant)
        if self.now_s >= self._next_vehicle_heartbeat:
            self._next_vehicle_heartbeat = self.now_s + HEARTBEAT_PERIOD_S
            self.session.receive_bytes(VEHICLE, v.heartbeat(), self.now_s)
        events = v.scenario_events()
        if events:
            self.session.receive_bytes(VEHICLE, events, self.now_s)
        self._vehicle_to_daemon(v.feedback())
        applied = self._exchange()
        self.commands += applied
        if not applied:
            self.held_periods += 1
        self.plant.step_feedback_period()

    def run_until(self, t_s: float) -> None:
        """Fly until simulated time ``t_s``."""
        while self.plant.t_s < t_s - 1e-9:
            self._period()


def from_file(path: str | Path, overrides: dict | None = None, **kw) -> InProcessFlight:
    """An :class:`InProcessFlight` from a config file (``overrides`` merged in first)."""
    import tomllib

    from hexlink.config import config_from_dict
    from sitl.mission import _merge

    raw = tomllib.loads(Path(path).read_text("utf-8"))
    cfg = config_from_dict(_merge(raw, overrides or {}), str(path))
    return InProcessFlight(cfg, source=str(path), **kw)
