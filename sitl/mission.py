"""A scripted flight: the real daemon (``hexlink run`` in a subprocess) against the bundled
simulator (in this process, lockstep) over loopback UDP, with a scripted ground station.

Used by ``hexlink demo`` and the integration tests. Deterministic: the simulator calls
:meth:`Mission._on_period` after each physics period and *before* it sends that period's
feedback; ground-station messages scheduled for that time are sent then, followed by a sync
ping whose answer proves the daemon handled them (:meth:`Mission._sync`), so they apply to
exactly that feedback. Simulated time never depends on wall time.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w

from hexlink.config import ScenarioConfig, config_from_dict
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.service.transport import UdpLink
from sitl.script import GCS_COMPONENT, GCS_SYSTEM, GroundStationScript, Trace  # noqa: F401  (re-exported)

#: An id no daemon supports (MAV_CMD_USER_5): its COMMAND_ACK (UNSUPPORTED) marks "all handled".
SYNC_COMMAND = mav.MAV_CMD_USER_5  # 31014


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


#: the scripted ground station's wall-clock HEARTBEAT period (s), beside its simulated-time one
WALL_HEARTBEAT_S = 1.0


class Mission(GroundStationScript):
    """Context manager: ``with Mission("config/patent-hex.toml") as m: m.arm(); m.goto(...); m.run_until(10)``.

    ``overrides`` are merged into the config file for the daemon and the simulator alike
    (e.g. ``{"failsafe": {"feedback_timeout_s": 1.0}}``); ``scenario`` replaces the
    simulator's ``[sim.scenario]`` only (model mismatch is the plant's, not the daemon's).
    """

    def __init__(
        self,
        config_path: str | Path,
        *,
        overrides: dict | None = None,
        scenario: ScenarioConfig | dict | None = None,
        workdir: str | Path | None = None,
        daemon_args: tuple[str, ...] = (),
        sim_log: str | Path | None = None,
        wall_timeout_s: float = 600.0,
        gcs_heartbeat_period_s: float | None = 1.0,
        sim_port: int | None = None,
    ):
        raw = tomllib.loads(Path(config_path).read_text("utf-8"))
        self.config_dict = _merge(raw, overrides or {})
        super().__init__(config_from_dict(self.config_dict, str(config_path)), gcs_heartbeat_period_s)
        if isinstance(scenario, dict):
            scenario = ScenarioConfig.model_validate(scenario)
        self.scenario = scenario
        self.workdir = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="hexlink-mission-"))
        self.daemon_args = daemon_args
        self.sim_log = sim_log
        self.wall_timeout_s = wall_timeout_s
        self._last_wall_heartbeat = time.monotonic()
        self.daemon_address: tuple[str, int] | None = None
        #: the simulator's UDP port (None: a free one); a relay in front of it needs to know it
        self.sim_port = sim_port
        self.proc: subprocess.Popen | None = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Mission":
        from sitl.server import SimServer  # the bundled simulator; imported here, not at module load

        self.workdir.mkdir(parents=True, exist_ok=True)
        sim_port, gcs_port = self.sim_port or free_udp_port(), free_udp_port()
        self.config_file = self.workdir / "mission.toml"
        self.config_file.write_text(tomli_w.dumps(self.config_dict), "utf-8")
        mission = self

        class _Server(SimServer):
            def _feedback_period_done(self) -> None:  # called before each feedback goes out
                mission._on_period(self.plant)
                super()._feedback_period_done()

        self.server = _Server(
            self.cfg, f"udpin:127.0.0.1:{sim_port}", lockstep=True, log_path=self.sim_log, scenario=self.scenario
        )
        self.server.__enter__()
        self.gcs = UdpLink(f"udpin:127.0.0.1:{gcs_port}").__enter__()
        self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        cmd = [
            sys.executable,
            "-m",
            "hexlink.cli",
            "run",
            "--config",
            str(self.config_file),
            "--vehicle",
            f"udpout:127.0.0.1:{sim_port}",
            "--gcs",
            f"udpout:127.0.0.1:{gcs_port}",
            *self.daemon_args,
        ]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.daemon_log = open(self.workdir / "daemon.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.daemon_log, stderr=subprocess.STDOUT, env=env)
        self.wait_for_daemon()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.daemon_log.close()
        self.gcs.__exit__(None, None, None)
        self.server.__exit__(None, None, None)

    def wait_for_daemon(self) -> None:
        deadline = time.monotonic() + 30.0
        while self.daemon_address is None:
            self._check_daemon_alive()
            if time.monotonic() > deadline:
                raise RuntimeError("daemon did not send a HEARTBEAT within 30 s")
            # the ground-station link first: a feedback period served here runs the script, whose
            # actions need the daemon's address (issue 21, fresh-clone run v5)
            self.drain_gcs()
            if self.daemon_address is None:
                self.server.poll_once(0.02)
        self.send(self.gcs_heartbeat())

    def _check_daemon_alive(self) -> None:
        if self.proc.poll() is not None:
            raise RuntimeError(
                f"daemon exited with {self.proc.returncode}: {(self.workdir / 'daemon.log').read_text()[-2000:]}"
            )

    def _await_daemon_address(self, timeout_s: float = 30.0) -> None:
        """Block on the ground-station link alone until the daemon has spoken on it.

        Under load the daemon's vehicle traffic can reach the simulator before its first
        HEARTBEAT reaches us, so a period's scripted action can come before the address is
        known. The daemon's HEARTBEAT is on its wall clock, so it arrives without the
        simulator advancing; the flight waits for it here rather than sending into the void."""
        deadline = time.monotonic() + timeout_s
        while self.daemon_address is None:
            self._check_daemon_alive()
            if time.monotonic() > deadline:
                raise RuntimeError(f"the daemon never spoke on the ground-station link within {timeout_s:g} s")
            select.select([self.gcs.fileno()], [], [], 0.02)
            self.drain_gcs()

    # ------------------------------------------------------------------ ground station
    def drain_gcs(self) -> None:
        for data, addr in self.gcs.receive():
            for m in self.codec.decode(data):
                if m.get_srcComponent() == self.cfg.link.component_id:
                    self.daemon_address = addr
                self.on_gcs_message(m)

    def _sync(self) -> None:
        """Wait until the daemon has handled everything sent so far, before the next feedback.

        Loopback delivery order between two sockets is not guaranteed on a busy machine, so a
        setpoint sent just before a feedback could take effect a few ticks late. The daemon
        answers a COMMAND_LONG it does not support with COMMAND_ACK in order, after the
        messages before it: that answer is the barrier. (The ping's ACK is not recorded.)
        """
        link = self.cfg.link
        self.send(
            mav.MAVLink_command_long_message(link.system_id, link.component_id, SYNC_COMMAND, 0, 0, 0, 0, 0, 0, 0, 0)
        )
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            for data, addr in self.gcs.receive():
                for m in self.codec.decode(data):
                    if m.get_type() == "COMMAND_ACK" and m.command == SYNC_COMMAND:
                        return
                    self.on_gcs_message(m)
            time.sleep(0.0002)
        raise RuntimeError("the daemon did not answer the mission's sync ping within 10 s")

    def send(self, msg) -> None:
        if self.daemon_address is None:
            self._await_daemon_address()
        self.gcs.send(self.codec.encode(msg), self.daemon_address)

    # ------------------------------------------------------------------ running
    def _after_actions(self) -> None:
        self._sync()

    def _heartbeat_ready(self) -> bool:
        return self.daemon_address is not None

    def _wall_heartbeat(self) -> None:
        """One more HEARTBEAT whenever WALL_HEARTBEAT_S of wall time passed without one. The
        script's are on simulated time, the daemon's failsafe.gcs_timeout_s is wall time: a loaded
        machine slows the lockstep flight below a third of real time and the 1 Hz of simulated
        time became > 3 s of wall ("ground station lost" in test_ground_station_stays_connected
        under load). A real ground station sends on the wall clock; so does this one, as well."""
        if self.gcs_heartbeat_period_s is None or not self._heartbeat_ready():
            return
        now = time.monotonic()
        if now - self._last_wall_heartbeat >= WALL_HEARTBEAT_S:
            self._last_wall_heartbeat = now
            self.send(self.gcs_heartbeat())

    def run_until(self, t_s: float) -> None:
        """Advance the lockstep flight until simulated time ``t_s`` (raises if it stalls)."""
        deadline = time.monotonic() + self.wall_timeout_s
        last_progress, last_steps = time.monotonic(), self.server.plant.steps
        while self.server.plant.t_s < t_s - 1e-9:
            self.server.poll_once(0.05)
            self.drain_gcs()
            self._wall_heartbeat()
            now = time.monotonic()
            if self.server.plant.steps != last_steps:
                last_progress, last_steps = now, self.server.plant.steps
            elif now - last_progress > 5.0:
                raise RuntimeError(
                    f"flight stalled at t = {self.server.plant.t_s:.3f} s "
                    f"(daemon {'alive' if self.proc.poll() is None else 'exited'})"
                )
            if now > deadline:
                raise RuntimeError("mission exceeded its wall-clock budget")

    def idle(self, wall_s: float) -> None:
        """Serve both links for ``wall_s`` of wall time without requiring progress."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            self.server.poll_once(0.02)
            self.drain_gcs()
            self._wall_heartbeat()

    def settle(self, wall_s: float = 0.1) -> None:
        """Let the daemon finish what is in flight without advancing the simulator: wait, then
        read the ground-station link. After this, every feedback sent has been answered (the
        answers wait unread in the simulator's socket) and every answer to the ground station
        has been collected — so counts compared at the end of a run are not racing the last
        datagram."""
        time.sleep(wall_s)
        self.drain_gcs()
