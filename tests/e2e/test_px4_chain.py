"""The whole PX4 chain: PX4 SITL + the Micro XRCE-DDS Agent + the simulator's PX4 face as PX4's
physics + the real daemon (``hexlink run``, subprocess) on the px4-dds back end + a scripted
MAVLink ground station flying the standard mission (sitl/demo.py).

    face (this process) ⇄ TCP simulator_mavlink ⇄ PX4 ⇄ UDP uXRCE-DDS ⇄ agent ⇄ DDS (loopback) ⇄ daemon
        ⇄ UDP MAVLink ⇄ ground station

Lockstep: the face advances one period per HIL_ACTUATOR_CONTROLS; in OFFBOARD with
direct_actuator PX4 sends one per ActuatorMotors, which the daemon sends once per
vehicle_odometry (dds_topics.yaml limits it to 100 Hz). The face's sensors run at 500 Hz
(SIM_RATE_HZ: why there), so most periods get no answer and are advanced by
``lockstep_timeout_s`` (2 ms of wall time) with the held command. The ground station's script
runs on the face's simulated time (its public period hook), shifted so the mission's t = 0 is
when PX4 first reports its pre-arm checks passed.

PX4 parameters set through PX4_PARAM_*: what ``hexlink export px4-params`` writes for the
airframe (PX4's allocator geometry, six motor outputs, THR_MDL_FAC, MPC_THR_HOVER, offboard
loss → Land) — on the none_iris airframe, whose own four rotors they replace — and for the rig:
UXRCE_DDS_SYNCT 0 (lockstep), EKF2_GPS_DELAY 0 (the face's GPS has no latency), no logger.
The daemon flies patent-hex's bundled config, told the chain's loop delay (CHAIN_DELAY), as a user
of this chain sets it.

Measured and printed: the odometry rate the daemon received (ticks per simulated second), the
time from odometry taken to ActuatorMotors written inside the daemon (p50/p99/max), the flight
metrics, and what PX4 does when the daemon dies in a hover (SIGKILL: its offboard-loss failsafe,
COM_OF_LOSS_T / COM_OBL_RC_ACT).

Experiments (docs/autopilots.md "When the daemon dies"): ``HEXLINK_PX4_CHAIN_AIRFRAME=iris``
gives PX4 none_iris's own geometry (six outputs) instead of the exported one;
``HEXLINK_PX4_CHAIN_SET="NAME=value,…"`` sets more PX4 parameters; ``HEXLINK_PX4_CHAIN_CONTROL``
(JSON) replaces CHAIN_DELAY in ``[control]``; ``HEXLINK_PX4_CHAIN_CONFIG``
flies another airframe (the bounds are patent-hex's); ``HEXLINK_PX4_CHAIN_SIM_HZ``
and ``HEXLINK_PX4_CHAIN_STALL_S`` the face's sensor rate and stall timeout.

Skips with the reason when ``HEXLINK_PX4_SITL`` / ``HEXLINK_XRCE_AGENT`` are unset or unusable.
Wall time bounded (WALL_BUDGET_S); PX4 is SIGKILLed, everything else stopped in ``finally``.

Every metric asserted here is recorded per flight with ``HEXLINK_CHAIN_METRICS=FILE``
(tests/e2e/spread.py); ``python -m e2e.spread FILE`` (from tests/) summarises it. The spread over
the flights of the final code (n ≥ 10, quiet and with one core loaded) is in docs/autopilots.md
"Chain test spread", the flights themselves in docs/chain-metrics.jsonl; each bound below says
where it comes from.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from e2e import spread
from e2e.px4 import (
    CONFIG,
    Gcs,
    Px4Sitl,
    Px4Unavailable,
    XrceAgent,
    find_agent,
    find_px4,
    free_instance,
    private_workdir,
)
from hexlink.config import config_from_dict
from hexlink.core.frames import DOF_INDEX
from hexlink.core.metrics import step_metrics
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav  # (pymavlink with MAVLINK20 first)
from hexlink.service.ticklog import read_tick_log
from hexlink.service.transport import UdpLink
from hexlink.tools.px4_params import export_params as PX4_PARAMS
from sitl import demo
from sitl.mission import free_udp_port
from sitl.px4_face import Px4Face, Px4FaceConfig
from sitl.script import GCS_COMPONENT, GCS_SYSTEM, GroundStationScript

WALL_BUDGET_S = 330.0  # the whole module, < 6 min
#: the face's sensor rate. 500 Hz: five IMU samples per EKF2 step (EKF2_PREDICT_US 10 ms), so every
#: odometry sample is published the instant it is computed (age 0; at 250 Hz, 2.5 samples a step,
#: ages 0–28 ms), and PX4's DDS client, which reads the daemon's answer only when PX4's clock next
#: moves, waits 2 ms steps instead of 4 ms ones. Measured: the loop delay's spread from run to run
#: and within a run shrank from 20–40 ms to ~4 ms (p50→p99), at 1× real time instead of 2×.
SIM_RATE_HZ = float(os.environ.get("HEXLINK_PX4_CHAIN_SIM_HZ", "500"))
ODOMETRY_HZ = 100.0  #: dds_topics.yaml's limit on vehicle_odometry
LOCKSTEP_TIMEOUT_S = float(os.environ.get("HEXLINK_PX4_CHAIN_STALL_S", "0.002"))
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
PX4_MODES = {  # PX4 custom_mode main mode (bits 16..23) → name (px4_custom_mode.h)
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB = {2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW", 9: "PRECLAND"}

#: tests/integration/test_flight.py's thresholds
SETTLE_LIMIT_S = {"x": 4.0, "y": 4.0, "z": 4.0, "pitch": 1.5, "roll": 1.5, "yaw": 2.5}
COUPLING_M, COUPLING_RAD = 0.02, math.radians(0.5)
#: Coupling in the daemon's own view (PX4's estimate against its setpoint, from the tick log):
#: what the controller is answerable for; the truth is allowed this plus PX4's estimate error
#: over the step (|truth − sp| ≤ |estimate − sp| + |truth − estimate| at every instant).
#: Translation 4 cm: the worst own error known is ≥ 3.16 cm (z during yaw +30° in a CI run of
#: issue 21: the truth moved 12.19 cm with PX4's estimate 9.03 cm off, so the daemon's own error
#: was at least 12.19 − 9.03), + 25 %; the flight tests' 2 cm on exact feedback does not hold
#: through PX4's loop delay. Recorded here since (docs/autopilots.md "Chain test spread"):
#: 0.7–0.9 cm. Rotation 1°: the flight tests' 0.5° failed in the daemon's own view at 0.56°
#: (yaw during the x and y steps, the second of two recorded flights: PX4's heading estimate
#: moves and the daemon follows it through the loop delay), + 80 %; the ArduPilot chain allows
#: the same 1° for its heading estimate.
OWN_COUPLING_M, OWN_COUPLING_RAD = 0.04, math.radians(1.0)


#: The chain's loop delay, told to the daemon (control.feedback_delay_s + actuation_delay_s: only
#: the sum enters the model), as for ArduPilot (test_ardupilot_chain.CHAIN_DELAY; docs/autopilots.md
#: "The loop delay"): odometry sample → its command at the rotors is p50 9–15 ms, p99 15–19 ms here
#: (printed per flight; runs come in two kinds, decided at start-up), and PX4's odometry cannot
#: show it (its sample age at publication is 0 in lockstep). Told too much costs little, too little
#: a lot (issue 18 § 4, PX4 chain, the bundled control, 2026-12-25): told 12 ms, roll +10° overshot
#: 3.2–10.3 % (4 runs); told 16 ms (the p99), roll 4.0–11.2 %, pitch 0.7–8.0 % (13 runs); told
#: 24 ms, roll 0.2–2.3 %, pitch 0.5–4.2 % over ten (the runs in docs/autopilots.md "Chain test spread").
#: Before, the chain flew CHAIN_CONTROL (a smoother reference, no disturbance observer:
#: jerk_time_constants 24, disturbance_observer_s 0) against a 30 % roll bound: roll 10.8–25.7 %.
CHAIN_DELAY = {"feedback_delay_s": 0.004, "actuation_delay_s": 0.020}

#: the daemon-death test: how long PX4 is followed (simulated s), and its bounds
DEATH_FOLLOW_S = 40.0
GROUND_Z_M = 0.01  #: touchdown: the plant within 1 cm of the ground
TOUCHDOWN_LIMIT_M_S = 1.2  #: PX4's land speed MPC_LAND_SPEED is 0.7 m/s; measured 0.39–0.76
#: fastest descent in the air: with the daemon's vehicle_attitude_setpoint (docs/autopilots.md
#: "When the daemon dies", item 3) PX4's hand-over starts from the hover: 0.76–0.81 m/s over 15
#: flights, then its 0.7 m/s land speed. Without it PX4's attitude controller started from zero
#: thrust, and its landing trajectory sagged at 1.36–2.36 m/s in 3 flights of 10, twice into the
#: ground (issue 20 § 3); the old fault fell at 6 m/s
DESCENT_LIMIT_M_S = 1.5
#: the stalled daemon runs again this long (simulated s) after its SIGSTOP: in PX4's landing
#: (offboard loss at COM_OF_LOSS_T 1 s, AUTO.LAND by ~2.2 s, touchdown 3.5-4.1 s after)
STALL_S = 2.5
TILT_LIMIT_DEG = 15.0
#: what PX4 is asked to stream at 50 Hz before the kill (printed by px4_sag_timeline)
PX4_SAG_STREAMS = (
    mav.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
)
CLIMB_LIMIT_M = 0.5
#: at the hand-over PX4's first outputs are near zero for a few sensor periods (measured 16 ms,
#: once per run); the motors' 30 ms lag makes that a dip, not a fall. Zero for longer is the old
#: fault (PX4 taking a hover for "landed": zero thrust all the way down)
CUT_LIMIT_S = 0.05


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MODES.get(main, str(main))
    return f"{name}.{PX4_AUTO_SUB.get(sub, sub)}" if main == 4 else name


class _Shifted:
    """The plant seen by the script on the mission's clock (t − t0), rounded to the µs: t0 is
    wherever the face's clock was, so t − t0 carries float error, and an action due at 7.0 s
    fired at 6.999999999 s put the new setpoint into the previous step's window (which ends
    before 7.0): "take-off: x moved 0.96 m" — a failure of the test's own clock, not the flight."""

    def __init__(self, plant, t0: float):
        self._p, self._t0 = plant, t0

    def __getattr__(self, name):
        return getattr(self._p, name)

    @property
    def t_s(self) -> float:
        return round((self._p.t_s - self._t0) * 1e6) / 1e6


class GroundStation(GroundStationScript):
    """The scripted ground station on UDP (the daemon sends to it: ``--gcs udpout``), its
    script run by the face's period hook on simulated time, from ``t0`` on."""

    def __init__(self, cfg, port: int):
        super().__init__(cfg, gcs_heartbeat_period_s=1.0)
        self.link = UdpLink(f"udpin:127.0.0.1:{port}").__enter__()
        self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        self.daemon_address = None
        self.t0: float | None = None
        self.lock = threading.Lock()
        self.arrivals: list[tuple[float, object]] = []  # (simulated time, message)
        self.plant = None
        self.errors: list[str] = []
        self._last_wall_beat = time.monotonic()

    # the face's period hook (Px4Face.period_hooks): after each period, before its sensors go out
    def on_period(self, plant) -> None:
        self.plant = plant
        with self.lock:
            try:
                self._drain()
                if self.t0 is not None and self.daemon_address is not None:
                    self._on_period(_Shifted(plant, self.t0))
                # The script's HEARTBEAT is on simulated time, the daemon's failsafe.gcs_timeout_s
                # on the wall: a loaded machine slowed the chain below a third of real time
                # ("ground station lost; action: hold" at load 9–10). One more per wall second,
                # as a real ground station beats.
                now = time.monotonic()
                if self.daemon_address is not None and now - self._last_wall_beat >= 1.0:
                    self._last_wall_beat = now
                    self.send(self.gcs_heartbeat())
            except Exception as exc:  # never kill the face's thread; the test reports it
                self.errors.append(repr(exc))

    def _drain(self) -> None:
        for data, addr in self.link.receive():
            for m in self.codec.decode(data):
                if m.get_srcComponent() == self.cfg.link.component_id:
                    self.daemon_address = addr
                self.on_gcs_message(m)
                self.arrivals.append((self.plant.t_s if self.plant is not None else -1.0, m))

    def drain(self) -> None:
        with self.lock:
            self._drain()

    def send(self, msg) -> None:
        if self.daemon_address is not None:
            self.link.send(self.codec.encode(msg), self.daemon_address)

    def close(self) -> None:
        self.link.__exit__(None, None, None)


class Recorder:
    """Per-period truth for the death test (a face period hook): when ``on`` is set, appends
    (t, z, vz, tilt deg, largest rotor command / Ω_max) for every simulated period."""

    def __init__(self, omega_max: float):
        self.omega_max = omega_max
        self.on = False
        self.rows: list[tuple[float, float, float, float, float]] = []
        #: (face time µs, rotor commands) whenever the commands change: matched against the
        #: daemon's tick log to measure when each of its commands took effect
        self.changes: list[tuple[int, tuple[float, ...]]] = []

    def on_period(self, plant) -> None:
        cmd = tuple(plant.omega_cmd)
        if not self.changes or self.changes[-1][1] != cmd:
            self.changes.append((round(plant.t_s * 1e6), cmd))
        if self.on:
            s = plant.state
            c = max(-1.0, min(1.0, 1 - 2 * (s[7] ** 2 + s[8] ** 2)))  # body z against NED z
            self.rows.append((plant.t_s, s[2], s[5], math.degrees(math.acos(c)), max(plant.omega_cmd) / self.omega_max))


@dataclass
class Chain:
    cfg: object
    raw: dict
    config_file: Path
    workdir: Path
    face: Px4Face
    sitl: Px4Sitl
    px4_gcs: Gcs
    gs: GroundStation
    gcs_port: int
    deadline: float
    recorder: Recorder
    daemon: subprocess.Popen | None = None
    daemon_log: Path | None = None
    results: dict = field(default_factory=dict)

    def start_daemon(self, name: str) -> None:
        self.daemon_log = self.workdir / f"{name}.log"
        raw = dict(self.raw, logging=dict(self.raw["logging"], tick_log_path=str(self.workdir / f"{name}-ticks.csv")))
        self.config_file = self.workdir / f"{name}.toml"
        self.config_file.write_text(tomli_w.dumps(raw), "utf-8")
        cmd = [
            sys.executable,
            "-m",
            "hexlink.cli",
            "run",
            "--config",
            str(self.config_file),
            "--gcs",
            f"udpout:127.0.0.1:{self.gcs_port}",
        ]
        self._log_f = open(self.daemon_log, "w")  # noqa: SIM115 — closed in stop_daemon
        self.daemon = subprocess.Popen(
            cmd,
            stdout=self._log_f,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )

    def stop_daemon(self, sig=signal.SIGTERM) -> str:
        p = self.daemon
        if p is not None and p.poll() is None:
            os.kill(p.pid, sig)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(5)
        if getattr(self, "_log_f", None) is not None:
            self._log_f.close()
            self._log_f = None
        self.daemon = None
        return self.daemon_log.read_text(errors="replace") if self.daemon_log else ""

    def left_s(self) -> float:
        return self.deadline - time.monotonic()

    @property
    def plant(self):
        return self.face.session.plant

    def wait_sim(self, t_s: float, what: str) -> None:
        """Wait until the face's simulated time reaches ``t_s``; fail on stall or budget."""
        last_t, last_wall = -1.0, time.monotonic()
        while self.plant.t_s < t_s:
            if self.left_s() < 0:
                pytest.fail(f"wall budget exhausted waiting for {what} (sim t {self.plant.t_s:.2f} s)\n{self.tail()}")
            now = time.monotonic()
            if self.plant.t_s != last_t:
                last_t, last_wall = self.plant.t_s, now
            elif now - last_wall > 15.0:
                pytest.fail(f"chain stalled at sim t {self.plant.t_s:.2f} s waiting for {what}\n{self.tail()}")
            self.gs.drain()
            time.sleep(0.02)

    def tail(self) -> str:
        d = self.daemon_log.read_text(errors="replace")[-2500:] if self.daemon_log and self.daemon_log.exists() else ""
        return f"--- daemon ---\n{d}\n--- PX4 ---\n{self.sitl.log_text()[-2500:]}"


def loop_delays(
    changes: list[tuple[int, tuple[float, ...]]], tick_t_s: np.ndarray, tick_omega: np.ndarray, tol: float = 0.6
) -> np.ndarray:
    """Per daemon tick whose command reached the plant: (tick time, face time it took effect),
    s, [N, 2]. Matched by value, in order, all six rotors within ``tol`` rad/s: PX4 SITL's
    output stage quantises a motor command to 1/1000 of its range (integer PWM µs: 1.1 rad/s of
    patent-hex's Ω_max) and the tick log has 1 mrad/s; a command within 2·``tol`` of its
    predecessor is skipped (it could match either). PX4 outputs only the newest ActuatorMotors
    it has when it runs, so some ticks never reach the plant; they are skipped too."""
    cmds = np.array([c for _, c in changes])
    times = np.array([t for t, _ in changes]) / 1e6
    out, j, prev = [], 0, None
    for t, w in zip(tick_t_s, tick_omega):
        if prev is not None and np.max(np.abs(w - prev)) < 2 * tol:
            continue
        prev = w
        window = cmds[j : j + 60]
        if not len(window):
            break
        hit = np.nonzero(np.max(np.abs(window - w), axis=1) < tol)[0]
        if len(hit):
            j += int(hit[0])
            out.append((t, times[j]))
    return np.array(out).reshape(-1, 2)


def clock_offset(c: Chain) -> float:
    """Face time − tick time (s): the daemon's tick clock counts PX4's sample time from its
    first odometry; PX4's clock is the face's. Fitted: the offset (0.5 ms grid) at which PX4's
    roll and pitch in the tick log best match the truth (PX4's attitude estimate is within
    0.05–0.2° here, the tilt steps move 10° in 0.3 s), searched below the smallest gap between a
    tick and its ACTUATOR_OUTPUT_STATUS's arrival at the ground station (which came later)."""
    if "clock_offset_s" in c.results:
        return c.results["clock_offset_s"]
    gs = c.gs
    tl = read_tick_log(c.workdir / "daemon-mission-ticks.csv").columns
    aos = np.array([(t_arr, m.time_usec / 1e6) for t_arr, m in gs.arrivals if m.get_type() == "ACTUATOR_OUTPUT_STATUS"])
    upper = float(np.min(aos[:, 0] - aos[:, 1]))
    with gs.lock:
        t, pose, _, _ = gs.trace.arrays()
    t_abs = t + gs.t0
    best = None
    for off in np.arange(upper - 0.08, upper + 0.0005, 0.0005):
        e = [np.interp(tl["t_s"] + off, t_abs, pose[:, j]) - tl[n] for j, n in ((3, "pitch_rad"), (4, "roll_rad"))]
        cost = float(np.mean(e[0] ** 2 + e[1] ** 2))
        if best is None or cost < best[0]:
            best = (cost, float(off))
    c.results["clock_offset_s"] = best[1]
    return best[1]


def _counters(log_text: str) -> dict:
    m = re.findall(r"counters (\{.*\})", log_text)
    return ast.literal_eval(m[-1]) if m else {}


@pytest.fixture(scope="module")
def chain() -> Iterator[Chain]:
    # Flies wherever HEXLINK_PX4_SITL and HEXLINK_XRCE_AGENT point at PX4 and the agent (CI
    # sets both): ten consecutive passes here (85–89 s each, 2 cores); before the 500 Hz
    # sensors, EKF2_GPS_DELAY 0 and the µs mission clock it was opt-in (3 of 5 passed).
    if importlib.util.find_spec("cyclonedds") is None:
        pytest.skip("cyclonedds not importable (optional extra hexlink[px4])")
    try:
        binary, etc = find_px4()
        agent = find_agent()
        instance = free_instance()
    except Px4Unavailable as exc:
        pytest.skip(str(exc))
    deadline = time.monotonic() + WALL_BUDGET_S
    work = private_workdir("px4chain")
    agent_port, gcs_port = free_udp_port(), free_udp_port()
    domain, namespace = 40 + instance, f"hexlink{instance}"  # apart from other PX4 runs on this machine
    config = Path(os.environ.get("HEXLINK_PX4_CHAIN_CONFIG", str(CONFIG)))  # the airframe (experiments)
    raw = tomllib.loads(config.read_text("utf-8"))
    raw.setdefault("sim", {})["feedback_rate_hz"] = SIM_RATE_HZ
    # experiments: HEXLINK_PX4_CHAIN_CONTROL='{"actuation_delay_s": 0.02}' flies that [control] instead
    chain_control = json.loads(os.environ.get("HEXLINK_PX4_CHAIN_CONTROL", "null"))
    raw["control"] = dict(raw.get("control", {}), **(CHAIN_DELAY if chain_control is None else chain_control))
    raw.setdefault("link", {}).update(
        vehicle="px4-dds", feedback_rate_hz=ODOMETRY_HZ, peer_timeout_s=10.0, autopilot_arm_timeout_s=10.0
    )
    # the default staleness bound (0.05 s): PX4 publishes samples up to ~28 ms late here
    # (px4_odometry_age_us_*); a later one is rejected, counted and still answered
    raw["px4"] = {
        "domain_id": domain,
        "namespace": namespace,
        "target_system_id": 1 + instance,
    }
    if os.environ.get("HEXLINK_PX4_CHAIN_AIRFRAME", "exported") == "exported":
        # the daemon reads PX4's parameters back before it flies, and refuses on a difference
        # (issue 20 §3): here over PX4's offboard MAVLink link, which sends to 14540 + instance
        raw["px4"]["param_check_url"] = f"udpin:127.0.0.1:{14540 + instance}"
    raw.setdefault("logging", {}).update(level="INFO")
    # Relaxed for this machine: five processes (PX4, agent, face, daemon, pytest) on two shared
    # cores; a 0.2 s gap in odometry (wall) happens under load without any fault
    raw.setdefault("failsafe", {})["feedback_timeout_s"] = 0.5
    cfg = config_from_dict(raw, str(config))
    config_file = work / "chain.toml"

    env = {
        "PX4_UXRCE_DDS_PORT": str(agent_port),
        "PX4_UXRCE_DDS_NS": namespace,
        "ROS_DOMAIN_ID": str(domain),
        # lockstep: PX4's clock is the simulation's, not the agent's wall clock
        "PX4_PARAM_UXRCE_DDS_SYNCT": "0",
        "PX4_PARAM_SDLOG_BACKEND": "0",  # no logger at all: arming would start a ULog (disk, CPU)
        # the face's GPS has no latency; PX4's default 110 ms made its height estimate
        # 10–26 cm wrong in flight (what the controller then holds)
        "PX4_PARAM_EKF2_GPS_DELAY": "0",
    }
    # the airframe for PX4's own allocator and the offboard-loss failsafe (Land), as a user sets them
    if os.environ.get("HEXLINK_PX4_CHAIN_AIRFRAME", "exported") == "exported":
        env.update({f"PX4_PARAM_{p.name}": p.text() for p in PX4_PARAMS(cfg)})
    else:  # the comparison of docs/autopilots.md: none_iris's quad geometry with six outputs
        env.update(
            {"PX4_PARAM_PWM_MAIN_FUNC5": "105", "PX4_PARAM_PWM_MAIN_FUNC6": "106", "PX4_PARAM_CA_ROTOR_COUNT": "6"}
        )
    # more parameters for an experiment: HEXLINK_PX4_CHAIN_SET="COM_DISARM_LAND=-1,COM_OBL_RC_ACT=0"
    for item in filter(None, os.environ.get("HEXLINK_PX4_CHAIN_SET", "").split(",")):
        name, _, value = item.partition("=")
        env[f"PX4_PARAM_{name.strip()}"] = value.strip()
    sitl = Px4Sitl(work, binary, etc, instance=instance, env=env)
    face = Px4Face(cfg, "127.0.0.1", sitl.sim_port, face=Px4FaceConfig(lockstep_timeout_s=LOCKSTEP_TIMEOUT_S))
    gs = GroundStation(cfg, gcs_port)
    face.period_hooks.append(gs.on_period)
    recorder = Recorder(cfg.vehicle.omega_max_rad_s)
    face.period_hooks.append(recorder.on_period)
    stop = threading.Event()
    c = None
    with face:
        thread = threading.Thread(target=face.run, kwargs={"stop_event": stop, "poll_s": 0.01}, name="px4-face")
        thread.start()
        try:
            with XrceAgent(agent, work, agent_port), sitl, Gcs(sitl.gcs_port) as px4_gcs:
                if not sitl.wait_for("Simulator connected", 60.0):
                    pytest.fail(f"PX4 did not connect to the face:\n{sitl.log_text()[-2000:]}")
                c = Chain(cfg, raw, config_file, work, face, sitl, px4_gcs, gs, gcs_port, deadline, recorder)
                c.start_daemon("daemon-mission")
                try:
                    yield c
                finally:
                    c.stop_daemon(signal.SIGKILL)  # before PX4's working directory goes
        finally:
            if c is not None and c.daemon is not None:
                c.stop_daemon(signal.SIGKILL)
            stop.set()
            thread.join(10)
            gs.close()


def _wait_prearm(c: Chain) -> float:
    """Simulated time at which PX4 first reports its pre-arm checks passed."""
    m = c.px4_gcs.wait(
        lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK,
        max(5.0, c.left_s() - 200.0),
    )
    assert m is not None, f"PX4's pre-arm checks never passed\n{c.tail()}"
    return c.plant.t_s


def _wait_daemon_ticking(c: Chain, timeout_s: float = 30.0) -> None:
    """Until the daemon answers odometry: its ACTUATOR_OUTPUT_STATUS reaches the ground station."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        c.gs.drain()
        if c.gs.daemon_address is not None and any(
            m.get_type() == "ACTUATOR_OUTPUT_STATUS" for m in c.gs.gcs_messages[-50:]
        ):
            return
        time.sleep(0.02)
    pytest.fail(f"the daemon never ticked on PX4's odometry\n{c.tail()}")


def test_standard_mission_through_px4(chain):
    c = chain
    t_ready = _wait_prearm(c)
    gs = c.gs
    _wait_daemon_ticking(c)
    wall0, sim0 = time.monotonic(), c.plant.t_s
    demo.script(gs)
    # Relaxed: PX4's height estimate wanders by up to ~0.1 m (measured below), so the daemon's
    # landing detection (setpoint on the ground, at rest 1 s, in PX4's estimate) can come after
    # the script's disarm at 63 s: a second disarm at 65 s
    gs.arm(65.0, arm=False)
    with gs.lock:
        gs.t0 = c.plant.t_s + 1.0  # the mission's t = 0
    c.wait_sim(gs.t0 + demo.END_S, "the end of the mission")
    wall_s, sim_s = time.monotonic() - wall0, c.plant.t_s - sim0
    time.sleep(0.3)
    gs.drain()
    log_text = c.stop_daemon(signal.SIGTERM)
    counters = _counters(log_text)
    texts = gs.statustexts()
    st = c.face.session.stats
    with gs.lock:
        t, pose, sp, _ = gs.trace.arrays()
    ticks = counters.get("ticks", 0)
    np.savez(c.workdir / "trace.npz", t=t, pose=pose, sp=sp)  # kept with HEXLINK_KEEP_PX4_DIR
    print(
        f"\nPX4 chain: PX4 ready (pre-arm) at sim {t_ready:.1f} s; "
        f"mission {sim_s:.1f} s simulated in {wall_s:.1f} s wall "
        f"({sim_s / wall_s:.2f}x real time)"
    )
    print(
        f"  daemon ticks {ticks} (one per vehicle_odometry) over {gs.trace.t_s[-1] - gs.trace.t_s[0]:.1f} s traced; "
        f"odometry → ActuatorMotors in the daemon: p50 {counters.get('px4_latency_us_p50')} µs, "
        f"p99 {counters.get('px4_latency_us_p99')} µs, max {counters.get('px4_latency_us_max')} µs "
        f"(n {counters.get('px4_latency_us_n')})"
    )
    print(
        f"  face: {st.actuator_messages} HIL_ACTUATOR_CONTROLS, {st.stalled_periods} periods advanced by the "
        f"{LOCKSTEP_TIMEOUT_S * 1e3:.0f} ms lockstep timeout, "
        f"{st.free_run_periods} free-run periods before PX4's first output"
    )
    print(f"  counters: {counters}")
    print("  ground station saw:", "; ".join(texts))
    for seg, m_ in zip(demo.STEPS, demo.evaluate(t, pose, sp)):
        print(f"  {seg.name:11} {m_.row()}")
    err = demo.tilted_hover_position_error(t, pose)
    print(f"  tilted hover: position held within {100 * err:.2f} cm")
    c.results.update(ticks=ticks, counters=counters, texts=texts)

    assert not gs.errors, gs.errors[:3]
    assert any(x.startswith("feedback ") for x in texts), f"the daemon reports the feedback rate it measures: {texts}"
    tick_t = read_tick_log(c.workdir / "daemon-mission-ticks.csv").columns["t_s"]  # PX4 sample times in flight
    hz = (len(tick_t) - 1) / (tick_t[-1] - tick_t[0])
    gaps = np.diff(tick_t)
    print(
        f"  odometry delivered in flight: {hz:.1f} Hz of PX4 time (gaps median {1e3 * np.median(gaps):.0f} ms, "
        f"p99 {1e3 * np.percentile(gaps, 99):.0f} ms, max {1e3 * gaps.max():.0f} ms); "
        "sample age when PX4 published it: "
        f"p50 {counters.get('px4_odometry_age_us_p50')} µs, p99 {counters.get('px4_odometry_age_us_p99')} µs"
    )
    tl = read_tick_log(c.workdir / "daemon-mission-ticks.csv").columns
    np.savez(
        c.workdir / "changes.npz",
        t_us=np.array([t for t, _ in c.recorder.changes]),
        cmd=np.array([w for _, w in c.recorder.changes]),
    )  # kept with HEXLINK_KEEP_PX4_DIR
    pairs = loop_delays(c.recorder.changes, tl["t_s"], np.column_stack([tl[f"omega_{i}_rad_s"] for i in range(1, 7)]))
    d = pairs[:, 1] - (pairs[:, 0] + clock_offset(c))
    q = {k: 1e3 * float(np.percentile(d, k)) for k in (1, 50, 99)}
    print(
        f"  loop delay (odometry sample → its command at the rotors, {len(d)} of {len(tl['t_s'])} ticks matched; "
        f"the clocks' offset fitted on attitude): p1 {q[1]:.0f} ms, p50 {q[50]:.0f} ms, p99 {q[99]:.0f} ms, "
        f"max {1e3 * d.max():.0f} ms"
    )
    c.results["loop_delay_ms"] = q
    spread.record(
        __file__,
        "mission",
        {
            "odometry Hz": hz,
            "latency p50 us": counters.get("px4_latency_us_p50"),
            "loop delay p50 ms": q[50],
            "loop delay p99 ms": q[99],
            "tilted hover m": err,
            "end z m": abs(gs.trace.pose[-1][DOF_INDEX["z"]]),
            "landed": float("FLYING->IDLE: landed" in texts),
            # periods the face advanced on its wall-clock stall timeout (PX4 had not answered):
            # the rig's one wall-clock dependency, so the load's mark on the flight
            "stalled periods": st.stalled_periods,
            "actuator messages": st.actuator_messages,
            "wall s": wall_s,
        },
    )
    assert 90.0 <= hz <= 101.0, f"odometry at {hz:.1f} Hz of PX4 time (dds_topics.yaml: 100)"
    assert "DISARMED->IDLE: arm command" in texts, f"armed through PX4 (OFFBOARD, then arm): {texts}\n{c.tail()}"
    assert not any("FAILSAFE" in x or "autopilot disarmed" in x for x in texts), texts
    assert counters.get("px4_latency_us_p50", 1e9) < 5000, counters
    assert counters["px4_actuator_motors"] >= 0.95 * (ticks - counters["px4_motors_not_offboard"]), counters

    assert "FLYING->IDLE: landed" in texts and "IDLE->DISARMED: disarm command" in texts, texts
    assert abs(gs.trace.pose[-1][DOF_INDEX["z"]]) < 0.01, "on the ground at the end"
    c.results["flight"] = (t, pose, sp, err)


def test_step_metrics_through_px4(chain):
    """tests/integration/test_flight.py's thresholds on the true state, each relaxed by PX4's
    estimate error measured over that step (|truth − PX4's odometry|, from the daemon's tick
    log); the roll and pitch steps too (issue 18 § 4: the daemon is told the loop delay)."""
    c = chain
    if "flight" not in c.results:
        pytest.skip("the mission did not fly")
    t, pose, sp, err = c.results["flight"]
    gs = c.gs
    # PX4's estimate against the truth: the relaxations below are exactly this error
    est_t, est, est_err = _estimator_error(c, gs, t, pose)
    truth = dict(zip([s_.name for s_ in demo.STEPS], demo.evaluate(t, pose, sp)))
    sp_at = sp[np.clip(np.searchsorted(t, est_t, "right") - 1, 0, len(t) - 1)]  # the script's setpoint then
    own = dict(zip([s_.name for s_ in demo.STEPS], demo.evaluate(est_t, est[:, :6], sp_at)))
    print("  the controller's own view (PX4's odometry against the setpoint, from the tick log):")
    for name, m_ in own.items():
        print(f"  {name:11} {m_.row()}")
    failures = []
    rec: dict[str, float | None] = {}
    for seg in demo.STEPS:
        m_, j = truth[seg.name], DOF_INDEX[seg.dof]
        sel = (est_t >= seg.t_start) & (est_t < seg.t_end)
        e = np.max(np.abs(est_err[sel]), axis=0)  # per DOF, over the step
        rel = e[j] / abs(m_.step)
        band = 0.02 + rel
        tsel = (t >= seg.t_start - 1e-9) & (t < seg.t_end)
        relaxed = step_metrics(t[tsel], pose[tsel], sp[tsel], j, seg.t_start, seg.start_value, band=band)
        rec[f"{seg.name}: overshoot"] = m_.overshoot
        rec[f"{seg.name}: overshoot estimator"] = rel
        rec[f"{seg.name}: own overshoot"] = own[seg.name].overshoot
        rec[f"{seg.name}: settling_s"] = relaxed.settling_s
        for other, dev in m_.coupling.items():
            k = DOF_INDEX[other]
            rec[f"{seg.name}: coupling {other}"] = dev
            rec[f"{seg.name}: coupling {other} estimator"] = e[k]
            rec[f"{seg.name}: own coupling {other}"] = own[seg.name].coupling[other]
        limit_s = 4.0 if seg.name == "take-off" else SETTLE_LIMIT_S[seg.dof]
        print(
            f"  {seg.name:11} PX4 estimate off by ≤ {e[j] * (1 if j < 3 else 57.2958):.3f} {'m' if j < 3 else 'deg'}: "
            f"overshoot limit {100 * (0.10 + rel):.1f} %, band {100 * band:.1f} % "
            f"→ settled in {relaxed.settling_s:.2f} s"
        )
        out = failures
        os_limit = 0.10 + rel
        if not m_.overshoot < os_limit:
            out.append(
                f"{seg.name}: overshoot {100 * m_.overshoot:.1f} % (limit {100 * os_limit:.1f} % incl. "
                f"{100 * rel:.1f} % estimator; in the daemon's own view {100 * own[seg.name].overshoot:.1f} %)"
            )
        if not relaxed.settling_s <= limit_s:
            out.append(
                f"{seg.name}: settled in {relaxed.settling_s:.2f} s in the {100 * band:.1f} % band (limit {limit_s} s)"
            )
        for other, dev in m_.coupling.items():
            k = DOF_INDEX[other]
            # what the daemon controls: its estimate held on its setpoint (a failure here is the
            # controller's), then the truth, which may be off by PX4's estimate error besides
            own_dev, own_limit = own[seg.name].coupling[other], (OWN_COUPLING_M if k < 3 else OWN_COUPLING_RAD)
            if not own_dev <= own_limit:
                out.append(
                    f"{seg.name}: the daemon let {other} move {own_dev:.4f} off its setpoint in PX4's estimate "
                    f"(limit {own_limit:.4f}): the controller's"
                )
            limit = own_limit + e[k]
            if not dev <= limit:
                out.append(
                    f"{seg.name}: {other} moved {dev:.4f} (limit {limit:.4f}: the daemon's {own_limit:.4f} "
                    f"+ PX4's estimate error {e[k]:.4f})"
                )
    sel = (est_t >= demo.TILTED_HOVER[0]) & (est_t < demo.TILTED_HOVER[1])
    e_pos = float(np.max(np.linalg.norm(est_err[sel, :3], axis=1)))
    rec["tilted hover m"], rec["tilted hover estimator m"] = err, e_pos
    spread.record(__file__, "steps", rec)
    if not err < 0.05 + e_pos:
        failures.append(f"tilted hover: {100 * err:.2f} cm (limit 5 cm + {100 * e_pos:.2f} cm estimator)")
    c.results["failures"] = failures
    assert not failures, "\n".join(failures)


def _estimator_error(c: Chain, gs: GroundStation, t: np.ndarray, pose: np.ndarray):
    """(mission time, PX4's estimate and the setpoint the daemon used [N, 12], truth − estimate
    [N, 6]) for every tick in flight, from the daemon's tick log, on the face's clock
    (:func:`clock_offset`)."""
    tl = read_tick_log(c.workdir / "daemon-mission-ticks.csv").columns
    est_t = tl["t_s"] + clock_offset(c) - gs.t0
    names = ("x_m", "y_m", "z_m", "pitch_rad", "roll_rad", "yaw_rad")
    est = np.column_stack([tl[n] for n in names] + [tl["sp_" + n] for n in names])
    truth = np.column_stack([np.interp(est_t, t, pose[:, j]) for j in range(6)])
    e = truth - est[:, :6]
    e[:, 5] = (e[:, 5] + np.pi) % (2 * np.pi) - np.pi
    return est_t, est, e


def px4_sag_timeline(received, wall_kill: float, t_from: float = 0.8, t_to: float = 2.6, step: float = 0.1) -> str:
    """PX4's hand-over after the kill, a line per ``step`` of PX4's time from ``t_from`` to ``t_to``
    s after it: its thrust target (ATTITUDE_TARGET), its position controller's vertical velocity
    and acceleration setpoint (POSITION_TARGET_LOCAL_NED), its vertical velocity estimate
    (LOCAL_POSITION_NED) and landed state. The kill's PX4 time is that of the last message that
    arrived before it (within one 20 ms stream period)."""
    before = [r.msg.time_boot_ms for r in received if r.t_s <= wall_kill and hasattr(r.msg, "time_boot_ms")]
    if not before:
        return "  PX4's side of the hand-over: no timed message before the kill"
    t0_ms = max(before)
    last: dict[str, object] = {}
    lines = ["  PX4's side (s after the kill: thrust target, vz setpoint, az setpoint, vz estimate, landed_state):"]
    t_next = t_from
    for r in received:
        m = r.msg
        kind = m.get_type()
        if kind in ("ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"):
            last[kind] = m
        t = (getattr(m, "time_boot_ms", t0_ms) - t0_ms) / 1e3 if r.t_s > wall_kill else -1.0
        if t >= t_next and t <= t_to:
            at, pt, lp, ext = (last.get(k) for k in ("ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED",
                                                     "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"))  # fmt: skip
            lines.append(
                f"    {t:5.2f}: thrust {at.thrust if at else math.nan:.3f}, vz_sp {pt.vz if pt else math.nan:+.2f}, "
                f"az_sp {pt.afz if pt else math.nan:+.2f}, vz {lp.vz if lp else math.nan:+.2f}, "
                f"landed {ext.landed_state if ext else None}"
            )
            t_next = t + step
    return "\n".join(lines)


def test_daemon_dies_in_a_hover(chain):
    """SIGKILL the daemon in a 2 m hover: OffboardControlMode stops; PX4 leaves OFFBOARD after
    COM_OF_LOSS_T of its time and runs COM_OBL_RC_ACT (Land, from ``hexlink export px4-params``)
    with its own controllers on the exported airframe. Followed on every simulated period
    until PX4 disarms: its modes, the descent, the touchdown speed, the largest tilt."""
    _lose_the_daemon_in_a_hover(chain, stall_s=None)


def test_daemon_stalls_in_a_hover_and_runs_again_in_px4s_landing(chain):
    """SIGSTOP the daemon in a 2 m hover (a hung process or host): PX4's offboard loss and Land as
    for a kill; SIGCONT STALL_S later, in PX4's landing. The daemon then finds the odometry PX4
    sent meanwhile and PX4's status waiting, and OffboardControlMode flows again: PX4 must land on
    (its offboard-loss Land changes the user's mode, so a returning offboard signal does not
    take the vehicle back) and the daemon must stay off PX4's motors (it reads the status first:
    hexlink/service/px4/backend.py, Px4Link.drain). Asserted as for the kill, and no OFFBOARD
    after PX4 left it."""
    _lose_the_daemon_in_a_hover(chain, stall_s=STALL_S)


def _lose_the_daemon_in_a_hover(chain, stall_s: float | None) -> None:
    """The daemon killed (``stall_s`` None) or stopped for ``stall_s`` of simulated time in a
    2 m hover, PX4 followed until it disarms (docs/autopilots.md "When the daemon dies")."""
    c = chain
    what = "kill" if stall_s is None else "stall"
    if c.left_s() < 60.0:
        pytest.skip(f"wall budget: {c.left_s():.0f} s left")
    c.stop_daemon(signal.SIGTERM)  # the mission's, when this test runs alone
    gs = c.gs
    with gs.lock:
        gs._actions.clear()
        gs.t0 = None
        gs.daemon_address = None
    n_before = len(gs.gcs_messages)
    c.start_daemon("daemon-hover")
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not any(
        m.get_type() == "ACTUATOR_OUTPUT_STATUS" for m in gs.gcs_messages[n_before:]
    ):
        gs.drain()
        time.sleep(0.05)
    assert gs.daemon_address is not None and len(gs.gcs_messages) > n_before, c.tail()
    with gs.lock:
        t_start = c.plant.t_s
        gs.t0 = t_start - 0.0
        gs.arm(1.0)
        gs.goto(2.0, 0.0, 0.0, -2.0)
    c.wait_sim(t_start + 10.0, "a 2 m hover")
    z_before = c.plant.state[2]
    texts = gs.statustexts()
    assert abs(z_before + 2.0) < 0.3, (
        f"hovering at 2 m (± PX4's height error) before the kill: z {z_before:.3f}; {texts}\n{c.tail()}"
    )
    # PX4's own view of the hover: EXTENDED_SYS_STATE.landed_state (1 on ground, 2 in air)
    ext = [r.msg for r in c.px4_gcs.snapshot(time.monotonic() - 3.0) if r.msg.get_type() == "EXTENDED_SYS_STATE"]
    landed_state = ext[-1].landed_state if ext else None
    print(f"\nPX4's landed_state in the hover before the kill: {landed_state} (1 on ground, 2 in air)")
    # PX4's own side of the hand-over, for the sag (issue 20 § 3): its thrust and attitude target,
    # its position controller's setpoint, its velocity estimate and land detector, at 50 Hz
    for msg_id in PX4_SAG_STREAMS:
        c.px4_gcs.command_long(c.sitl.system_id, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20_000, timeout_s=2.0)
    rec = c.recorder
    rec.rows.clear()
    rec.on = True
    t_kill = c.plant.t_s
    wall_kill = time.monotonic()
    stalled = c.daemon
    if stall_s is None:
        c.stop_daemon(signal.SIGKILL)
    else:
        os.kill(stalled.pid, signal.SIGSTOP)
    # follow PX4's mode over MAVLink until it disarms (and a little after), on simulated time
    modes, seen, t_disarm, t_resumed = [], 0, None, None
    while c.plant.t_s < t_kill + DEATH_FOLLOW_S and time.monotonic() - wall_kill < 90.0 and c.left_s() > 5.0:
        if stall_s is not None and t_resumed is None and c.plant.t_s >= t_kill + stall_s:
            os.kill(stalled.pid, signal.SIGCONT)
            t_resumed = round(c.plant.t_s - t_kill, 3)
        got = c.px4_gcs.snapshot(wall_kill)
        for r in got[seen:]:
            m = r.msg
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                name, armed = px4_mode_name(m.custom_mode), bool(m.base_mode & 128)
                if not modes or modes[-1][1:] != (name, armed):
                    modes.append((round(c.plant.t_s - t_kill, 2), name, armed))
                if not armed and t_disarm is None:
                    t_disarm = c.plant.t_s - t_kill
        seen = len(got)
        if t_disarm is not None and c.plant.t_s > t_kill + t_disarm + 1.0:
            break
        time.sleep(0.05)
    rec.on = False
    print(px4_sag_timeline(c.px4_gcs.snapshot(wall_kill - 0.5), wall_kill))
    px4_texts = [r.msg.text for r in c.px4_gcs.snapshot(wall_kill) if r.msg.get_type() == "STATUSTEXT"]
    rows = np.array(rec.rows)
    t_rel, z, vz, tilt, cmd = rows[:, 0] - t_kill, rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4]
    ground = np.nonzero(z >= -GROUND_Z_M)[0]
    i_touch = int(ground[0]) if len(ground) else None
    touch_v = (
        float(np.max(vz[max(0, i_touch - 5) : i_touch + 1])) if i_touch is not None else math.nan
    )  # just before contact
    airborne = slice(0, i_touch if i_touch is not None else len(z))
    max_tilt = float(np.max(tilt[airborne]))
    max_descent = float(np.max(vz[airborne]))
    cut = np.nonzero(cmd[airborne] < 0.05)[0]
    period_s = 1.0 / c.cfg.sim.feedback_rate_hz
    longest_cut_s = period_s * max((len(r) for r in np.split(cut, np.nonzero(np.diff(cut) > 1)[0] + 1)), default=0)
    np.savez(c.workdir / "death.npz", rows=rows, t_kill=t_kill)  # kept with HEXLINK_KEEP_PX4_DIR
    if stall_s is None:
        print(f"\ndaemon SIGKILLed in a hover at z {z_before:.2f} m (sim t {t_kill:.1f} s)")
    else:
        print(
            f"\ndaemon SIGSTOPped in a hover at z {z_before:.2f} m (sim t {t_kill:.1f} s), SIGCONT "
            f"{t_resumed} s after; its texts since: {gs.statustexts()[len(texts) :]}"
        )
    print(f"  PX4 modes after (sim s since the kill, mode, armed): {modes}")
    print(f"  PX4 said: {px4_texts}")
    touch = (
        f"touchdown {t_rel[i_touch]:.2f} s after the kill at {touch_v:.2f} m/s"
        if i_touch is not None
        else "no touchdown"
    )
    print(
        f"  descent: {touch}"
        f"; fastest descent {max_descent:.2f} m/s; largest tilt in the air {max_tilt:.1f}°; z min {z.min():.2f}, "
        f"highest {-z.min():.2f} m; rotor commands "
        + (
            f"all below 5 % in the air from {t_rel[cut[0]]:.2f} s, "
            f"{len(cut)} periods, longest {1e3 * longest_cut_s:.0f} ms"
            if len(cut)
            else "never all cut in the air"
        )
        + "; PX4 "
        + (f"disarmed {t_disarm:.2f} s after the kill" if t_disarm is not None else "still armed")
    )
    c.results[what] = {
        "modes": modes,
        "px4_texts": px4_texts,
        "touchdown_s": None if i_touch is None else float(t_rel[i_touch]),
        "resumed_s": t_resumed,
        "touchdown_m_s": touch_v,
        "longest_cut_s": longest_cut_s,
        "max_tilt_deg": max_tilt,
        "max_descent_m_s": max_descent,
        "disarm_s": t_disarm,
    }
    left = [m for m in modes if m[1] != "OFFBOARD"]
    spread.record(
        __file__,
        "death" if stall_s is None else "stall",
        {
            "touchdown m/s": touch_v,
            "touchdown s": c.results[what]["touchdown_s"],
            "max descent m/s": max_descent,
            "max tilt deg": max_tilt,
            "longest cut s": longest_cut_s,
            "left offboard s": left[0][0] if left else None,
            "climb m": -z.min() + z_before,
            "disarm s": t_disarm,
        },
    )
    assert landed_state == 2, (
        f"PX4 took the hover for landed_state {landed_state} (2 = in air): on an offboard loss "
        "its position controller would start from 'not taken off', with zero thrust"
    )
    left = [m for m in modes if m[1] != "OFFBOARD"]
    assert left, f"PX4 stayed in OFFBOARD after the daemon died: {modes}\n{c.sitl.log_text()[-2000:]}"
    assert left[0][0] <= 1.0 + 1.0 + 0.5, f"PX4 left OFFBOARD {left[0][0]:.2f} s after the kill (COM_OF_LOSS_T 1 s)"
    assert any(m[1] == "AUTO.LAND" for m in modes), f"COM_OBL_RC_ACT 4: PX4 lands: {modes}"
    assert i_touch is not None, f"PX4 landed the vehicle within {DEATH_FOLLOW_S} s: z last {z[-1]:.2f} m; {modes}"
    assert touch_v <= TOUCHDOWN_LIMIT_M_S, (
        f"touchdown at {touch_v:.2f} m/s (limit {TOUCHDOWN_LIMIT_M_S}: MPC_LAND_SPEED 0.7 + margin)"
    )
    assert max_descent <= DESCENT_LIMIT_M_S, f"descended at up to {max_descent:.2f} m/s (limit {DESCENT_LIMIT_M_S})"
    assert max_tilt <= TILT_LIMIT_DEG, f"tilted up to {max_tilt:.1f}° in the air (limit {TILT_LIMIT_DEG}°)"
    assert longest_cut_s <= CUT_LIMIT_S, (
        f"PX4 cut every rotor in the air for {1e3 * longest_cut_s:.0f} ms "
        f"from {t_rel[cut[0]]:.2f} s after the kill (limit {1e3 * CUT_LIMIT_S:.0f} ms)"
    )
    assert -z.min() <= -z_before + CLIMB_LIMIT_M, f"PX4 climbed to {-z.min():.2f} m (Land should not climb)"
    assert t_disarm is not None and t_disarm >= t_rel[i_touch], f"PX4 disarmed after touching down: {modes}"
    if stall_s is not None:
        assert t_resumed is not None and t_resumed < t_rel[i_touch], f"resumed in PX4's landing: {t_resumed}, {modes}"
        after = modes[modes.index(left[0]) :]
        assert not [m for m in after if m[1] == "OFFBOARD" and m[2]], f"back in OFFBOARD after the stall: {modes}"
