"""Integration: a real ground station — MAVProxy — against the real daemon and the simulator
(issue 4, "Must show": MAVProxy sees the daemon, lists its parameters, sets ``PITCH_KP`` and
arms it with MAV_CMD_COMPONENT_ARM_DISARM; here also: disarms it again).

The daemon (``hexlink run`` subprocess) sends its ground-station link to MAVProxy
(``--gcs udpout:127.0.0.1:PORT``, MAVProxy ``--master=udpin:127.0.0.1:PORT``) and its
vehicle link to the lockstep simulator, which this process serves while MAVProxy runs.

What works non-interactively (MAVProxy 1.8): *not* ``--non-interactive`` — that mode never
reads stdin. The normal interactive mode reads commands from a pipe on stdin (its readline
wrapper falls back to ``input()``), one per line, and stops on EOF. It ignores SIGTERM while
reading, so the test closes stdin and kills it if it is still there after 5 s.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.mission import Mission, free_udp_port

from .conftest import AIRFRAMES, OVERRIDES

pytestmark = pytest.mark.integration

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
if importlib.util.find_spec("MAVProxy") is None or MAVPROXY is None:
    pytest.skip("MAVProxy is not installed (pip install -e '.[test]')", allow_module_level=True)


class _MissionForGcs(Mission):
    """A Mission whose daemon talks to another ground station: wait for the vehicle link
    (the simulator's first period) instead of a HEARTBEAT on the scripted GCS socket."""

    def wait_for_daemon(self) -> None:
        deadline = time.monotonic() + 30.0
        while self.server.plant.steps == 0:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"daemon exited with {self.proc.returncode}: {(self.workdir / 'daemon.log').read_text()[-2000:]}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError("the daemon never talked to the simulator within 30 s")
            self.server.poll_once(0.02)


class MavProxy:
    """MAVProxy as a subprocess: commands on stdin, output collected by a reader thread."""

    def __init__(self, port: int, home: Path):
        self.home = home
        home.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, HOME=str(home), MAVLINK20="1", TERM="dumb")
        self.cmd = [
            MAVPROXY,
            f"--master=udpin:127.0.0.1:{port}",
            "--target-system=1",
            "--target-component=191",
            "--source-system=255",
            "--nowait",
            "--mav20",
            f"--state-basedir={home}",
            "--default-modules=param,arm,cmdlong,log",
        ]
        self.proc = subprocess.Popen(
            self.cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=home,
            bufsize=1,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, m: Mission, timeout_s: float = 20.0, start: int = 0) -> re.Match:
        """Serve the simulator (lockstep) until a line matching ``pattern`` appears."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in self.lines[start:]:
                found = rx.search(line)
                if found:
                    return found
            assert self.proc.poll() is None, f"MAVProxy exited ({self.proc.returncode}):\n{self.output()}"
            m.idle(0.05)
        raise AssertionError(f"MAVProxy never printed /{pattern}/ within {timeout_s} s:\n{self.output()}")

    def output(self) -> str:
        return "\n".join(self.lines[-60:])

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # EOF: MAVProxy's input loop stops
            except OSError:
                pass
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(2)


def _tlog_messages(path: Path):
    """What MAVProxy received from the daemon, from its own telemetry log."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (msg := log.recv_match()) is not None:
        if msg.get_srcSystem() == 1 and msg.get_srcComponent() == 191:
            out.append(msg)
    return out


def _wait_for_tlog_disarm(home: Path, m: Mission, timeout_s: float = 30.0) -> None:
    """Serve the simulator until MAVProxy's telemetry log holds a disarmed HEARTBEAT from the
    daemon after an armed one."""
    end = time.monotonic() + timeout_s
    while True:
        tlogs = list(home.rglob("*.tlog"))
        hb = [x for x in _tlog_messages(tlogs[0]) if x.get_type() == "HEARTBEAT"] if tlogs else []
        armed_at = [i for i, x in enumerate(hb) if x.base_mode & 128]
        if armed_at and any(not x.base_mode & 128 for x in hb[armed_at[0] :]):
            return
        assert time.monotonic() < end, f"MAVProxy's telemetry log never showed the disarm ({len(hb)} HEARTBEATs)"
        m.idle(0.5)


def test_mavproxy_sees_lists_sets_and_arms(tmp_path):
    port = free_udp_port()
    with _MissionForGcs(
        AIRFRAMES["patent-hex"],
        overrides=OVERRIDES,
        workdir=tmp_path / "mission",
        daemon_args=("--gcs", f"udpout:127.0.0.1:{port}"),
    ) as m:  # the last --gcs wins
        gcs = MavProxy(port, tmp_path / "mavproxy")
        try:
            # 1. sees the daemon: MAVProxy detects component 1:191 from its HEARTBEAT
            gcs.wait_for(r"Detected vehicle 1:191", m, timeout_s=30.0)

            # 2. lists its parameters: all 18 gains
            mark = len(gcs.lines)
            gcs.send("param fetch")
            found = gcs.wait_for(r"Received (\d+) parameters", m, start=mark)
            assert int(found.group(1)) == 18, f"MAVProxy received {found.group(1)} parameters, not 18"
            mark = len(gcs.lines)
            gcs.send("param show PITCH_KP")
            found = gcs.wait_for(r"PITCH_KP\s+([-\d.]+)", m, start=mark)
            assert float(found.group(1)) == pytest.approx(m.cfg.control.pitch.kp), (
                f"MAVProxy shows PITCH_KP = {found.group(1)}, the config says {m.cfg.control.pitch.kp}"
            )

            # 3. sets PITCH_KP (MAVProxy retries PARAM_SET until a matching PARAM_VALUE answers; its
            #    `param show` cache holds the values received in PARAM_VALUE)
            assert m.cfg.control.pitch.kp != 50.0
            gcs.send("param set PITCH_KP 50")
            m.idle(1.0)
            mark = len(gcs.lines)
            gcs.send("param show PITCH_KP")
            found = gcs.wait_for(r"PITCH_KP\s+([-\d.]+)", m, start=mark)
            assert float(found.group(1)) == pytest.approx(50.0), f"after param set MAVProxy shows {found.group(1)}"

            # 4. arms it (MAVProxy's `arm throttle` = COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM, param1 1)
            mark = len(gcs.lines)
            gcs.send("arm throttle")
            gcs.wait_for(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", m, start=mark)
            gcs.wait_for(r"DISARMED->IDLE", m, start=mark)  # the daemon's STATUSTEXT, printed by MAVProxy
            m.idle(1.5)  # at least one more HEARTBEAT
            omin = m.cfg.vehicle.omega_min_rad_s
            assert all(w == pytest.approx(omin) for w in m.trace.omega_cmd[-1]), (
                f"armed idle: the simulator's motor commands should be Ω_min = {omin}, got {m.trace.omega_cmd[-1]}"
            )

            # 5. and disarms it (MAVProxy's `disarm` addresses component 0, which the daemon accepts)
            mark = len(gcs.lines)
            gcs.send("disarm")
            gcs.wait_for(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", m, start=mark)
            gcs.wait_for(r"IDLE->DISARMED", m, start=mark)
            m.idle(1.5)
            assert all(w == 0.0 for w in m.trace.omega_cmd[-1]), (
                f"disarmed: motors must stop, got {m.trace.omega_cmd[-1]}"
            )
            # MAVProxy writes its telemetry log from a thread of its own, which lags under load
            # and is not drained when MAVProxy exits (issue 21: a loaded CI run read a log that
            # ended 2.5 s before the exit, before the disarm): wait for the disarm to be in it
            _wait_for_tlog_disarm(tmp_path / "mavproxy", m)
        finally:
            gcs.close()

        # the daemon's side: its log
        daemon_log = (m.workdir / "daemon.log").read_text()
        assert "param PITCH_KP = 50" in daemon_log, f"the daemon never applied PITCH_KP = 50:\n{daemon_log[-2000:]}"
        assert "DISARMED->IDLE: arm command" in daemon_log, f"the daemon never armed:\n{daemon_log[-2000:]}"

    # what MAVProxy received, from its telemetry log
    tlogs = list((tmp_path / "mavproxy").rglob("*.tlog"))
    assert tlogs, f"MAVProxy wrote no telemetry log under {tmp_path / 'mavproxy'}"
    msgs = _tlog_messages(tlogs[0])
    values = [x for x in msgs if x.get_type() == "PARAM_VALUE"]
    names = {x.param_id for x in values}
    assert len(names) == 18 and all(x.param_count == 18 for x in values), (
        f"PARAM_VALUEs seen by MAVProxy: {sorted(names)}"
    )
    pitch = [x.param_value for x in values if x.param_id == "PITCH_KP"]
    assert pitch[-1] == pytest.approx(50.0), f"the daemon's last PITCH_KP answer was {pitch[-1]}, not 50"
    hb = [x for x in msgs if x.get_type() == "HEARTBEAT"]
    assert hb and not hb[0].base_mode & 128, "the daemon's first HEARTBEAT should be disarmed"
    armed = [x for x in hb if x.base_mode & 128]
    assert armed and all(x.system_status == 4 for x in armed), (
        "after `arm throttle` the daemon's HEARTBEAT should say armed/ACTIVE: "
        f"{[(x.base_mode, x.system_status) for x in hb]}"
    )
    assert not hb[-1].base_mode & 128 and hb[-1].system_status == 3, f"after `disarm`: STANDBY, disarmed: {hb[-1]}"
