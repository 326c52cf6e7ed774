"""The whole PX4 chain: PX4 SITL + the Micro XRCE-DDS Agent + the simulator's PX4 face as PX4's
physics + the real daemon (``hexlink run``, subprocess) on the px4-dds back end + a scripted
MAVLink ground station flying the standard mission (sitl/demo.py).

    face (this process) ⇄ TCP simulator_mavlink ⇄ PX4 ⇄ UDP uXRCE-DDS ⇄ agent ⇄ DDS (loopback) ⇄ daemon ⇄ UDP MAVLink ⇄ ground station

Lockstep: the face advances one period per HIL_ACTUATOR_CONTROLS; in OFFBOARD with
direct_actuator PX4 sends one per ActuatorMotors, which the daemon sends once per
vehicle_odometry; so the chain runs at the odometry rate. dds_topics.yaml limits odometry to
100 Hz, so the face runs at ``sim.feedback_rate_hz = 100`` (one sensor sample per odometry);
``lockstep_timeout_s`` advances the chain when an odometry sample is lost on the way (counted
and reported). The ground station's script runs on the face's simulated time, shifted so the
mission's t = 0 is when PX4 first reports its pre-arm checks passed.

PX4 parameters set through PX4_PARAM_* (nothing else is forced): six motor outputs
(PWM_MAIN_FUNC5/6 = Motor 5/6) and CA_ROTOR_COUNT 6 — the none_iris airframe has four.

Measured and printed: the odometry rate the daemon received (ticks per simulated second), the
time from odometry taken to ActuatorMotors written inside the daemon (p50/p99/max), the flight
metrics, and what PX4 does when the daemon dies in a hover (SIGKILL: its offboard-loss failsafe,
COM_OF_LOSS_T / COM_OBL_RC_ACT).

Skips with the reason when ``HEXLINK_PX4_SITL`` / ``HEXLINK_XRCE_AGENT`` are unset or unusable.
Wall time bounded (WALL_BUDGET_S); PX4 is SIGKILLed, everything else stopped in ``finally``.
"""

from __future__ import annotations

import ast
import importlib.util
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
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.service.transport import UdpLink
from sitl import demo
from sitl.mission import free_udp_port
from sitl.px4_face import Px4Face, Px4FaceConfig
from sitl.script import GCS_COMPONENT, GCS_SYSTEM, GroundStationScript

WALL_BUDGET_S = 330.0  # the whole module, < 6 min
SIM_RATE_HZ = 100.0
LOCKSTEP_TIMEOUT_S = 0.005
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
PX4_MODES = {  # PX4 custom_mode main mode (bits 16..23) → name (px4_custom_mode.h)
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE",
}
PX4_AUTO_SUB = {2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW", 9: "PRECLAND"}

#: tests/integration/test_flight.py's thresholds
SETTLE_LIMIT_S = {"x": 4.0, "y": 4.0, "z": 4.0, "pitch": 1.5, "roll": 1.5, "yaw": 2.5}
COUPLING_M, COUPLING_RAD = 0.02, math.radians(0.5)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MODES.get(main, str(main))
    return f"{name}.{PX4_AUTO_SUB.get(sub, sub)}" if main == 4 else name


class _Shifted:
    """The plant seen by the script on the mission's clock (t − t0)."""

    def __init__(self, plant, t0: float):
        self._p, self._t0 = plant, t0

    def __getattr__(self, name):
        return getattr(self._p, name)

    @property
    def t_s(self) -> float:
        return self._p.t_s - self._t0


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

    # the face calls this after each period, before its sensors go out (StateCsvLog's seat)
    def write(self, plant) -> None:
        self.plant = plant
        with self.lock:
            try:
                self._drain()
                if self.t0 is not None and self.daemon_address is not None:
                    self._on_period(_Shifted(plant, self.t0))
            except Exception as exc:  # never kill the face's thread; the test reports it
                self.errors.append(repr(exc))

    def __exit__(self, *exc) -> None:  # the face closes its "CSV log" on exit
        pass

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


@dataclass
class Chain:
    cfg: object
    config_file: Path
    workdir: Path
    face: Px4Face
    sitl: Px4Sitl
    px4_gcs: Gcs
    gs: GroundStation
    gcs_port: int
    deadline: float
    daemon: subprocess.Popen | None = None
    daemon_log: Path | None = None
    results: dict = field(default_factory=dict)

    def start_daemon(self, name: str) -> None:
        self.daemon_log = self.workdir / f"{name}.log"
        cmd = [sys.executable, "-m", "hexlink.cli", "run", "--config", str(self.config_file),
               "--gcs", f"udpout:127.0.0.1:{self.gcs_port}"]
        self._log_f = open(self.daemon_log, "w")  # noqa: SIM115 — closed in stop_daemon
        self.daemon = subprocess.Popen(cmd, stdout=self._log_f, stderr=subprocess.STDOUT,
                                       env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)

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


def _counters(log_text: str) -> dict:
    m = re.findall(r"counters (\{.*\})", log_text)
    return ast.literal_eval(m[-1]) if m else {}


@pytest.fixture(scope="module")
def chain() -> Iterator[Chain]:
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
    raw = tomllib.loads(CONFIG.read_text("utf-8"))
    raw.setdefault("sim", {})["feedback_rate_hz"] = SIM_RATE_HZ
    raw.setdefault("link", {}).update(vehicle="px4-dds", feedback_rate_hz=SIM_RATE_HZ, peer_timeout_s=10.0,
                                      autopilot_arm_timeout_s=10.0)
    # PX4's DDS client lags in lockstep: samples reach DDS tens of ms of PX4 time after they
    # were taken (measured, px4_odometry_age_us_*), so the staleness bound is relaxed to 0.2 s
    raw["px4"] = {"domain_id": domain, "namespace": namespace, "target_system_id": 1 + instance,
                  "max_odometry_age_s": 0.2}
    raw.setdefault("logging", {})["level"] = "INFO"
    cfg = config_from_dict(raw, str(CONFIG))
    config_file = work / "chain.toml"
    config_file.write_text(tomli_w.dumps(raw), "utf-8")

    env = {"PX4_UXRCE_DDS_PORT": str(agent_port), "PX4_UXRCE_DDS_NS": namespace, "ROS_DOMAIN_ID": str(domain),
           "PX4_PARAM_PWM_MAIN_FUNC5": "105", "PX4_PARAM_PWM_MAIN_FUNC6": "106", "PX4_PARAM_CA_ROTOR_COUNT": "6",
           # lockstep: PX4's clock is the simulation's, not the agent's wall clock
           "PX4_PARAM_UXRCE_DDS_SYNCT": "0"}
    sitl = Px4Sitl(work, binary, etc, instance=instance, env=env)
    face = Px4Face(cfg, "127.0.0.1", sitl.sim_port, face=Px4FaceConfig(lockstep_timeout_s=LOCKSTEP_TIMEOUT_S))
    gs = GroundStation(cfg, gcs_port)
    face._csv = gs  # the period hook: Px4Session calls csv_log.write(plant) each period, before the sensors go out
    stop = threading.Event()
    c = None
    with face:
        thread = threading.Thread(target=face.run, kwargs={"stop_event": stop, "poll_s": 0.01}, name="px4-face")
        thread.start()
        try:
            with XrceAgent(agent, work, agent_port), sitl, Gcs(sitl.gcs_port) as px4_gcs:
                c = Chain(cfg, config_file, work, face, sitl, px4_gcs, gs, gcs_port, deadline)
                if not sitl.wait_for("Simulator connected", 60.0):
                    pytest.fail(f"PX4 did not connect to the face:\n{sitl.log_text()[-2000:]}")
                c.start_daemon("daemon-mission")
                yield c
        finally:
            if c is not None:
                c.stop_daemon(signal.SIGKILL)
            stop.set()
            thread.join(10)
            gs.close()


def _wait_prearm(c: Chain) -> float:
    """Simulated time at which PX4 first reports its pre-arm checks passed."""
    m = c.px4_gcs.wait(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK,
                       max(5.0, c.left_s() - 200.0))
    assert m is not None, f"PX4's pre-arm checks never passed\n{c.tail()}"
    return c.plant.t_s


def _wait_daemon_ticking(c: Chain, timeout_s: float = 30.0) -> None:
    """Until the daemon answers odometry: its ACTUATOR_OUTPUT_STATUS reaches the ground station."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        c.gs.drain()
        if c.gs.daemon_address is not None and any(m.get_type() == "ACTUATOR_OUTPUT_STATUS" for m in c.gs.gcs_messages[-50:]):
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
    print(f"\nPX4 chain: PX4 ready (pre-arm) at sim {t_ready:.1f} s; mission {sim_s:.1f} s simulated in {wall_s:.1f} s wall "
          f"({sim_s / wall_s:.2f}x real time)")
    print(f"  daemon ticks {ticks} (one per vehicle_odometry) over {gs.trace.t_s[-1] - gs.trace.t_s[0]:.1f} s traced; "
          f"odometry → ActuatorMotors in the daemon: p50 {counters.get('px4_latency_us_p50')} µs, "
          f"p99 {counters.get('px4_latency_us_p99')} µs, max {counters.get('px4_latency_us_max')} µs "
          f"(n {counters.get('px4_latency_us_n')})")
    print(f"  face: {st.actuator_messages} HIL_ACTUATOR_CONTROLS, {st.stalled_periods} periods advanced by the "
          f"{LOCKSTEP_TIMEOUT_S * 1e3:.0f} ms lockstep timeout, {st.free_run_periods} free-run periods before PX4's first output")
    print(f"  counters: {counters}")
    print("  ground station saw:", "; ".join(texts))
    for seg, m_ in zip(demo.STEPS, demo.evaluate(t, pose, sp)):
        print(f"  {seg.name:11} {m_.row()}")
    err = demo.tilted_hover_position_error(t, pose)
    print(f"  tilted hover: position held within {100 * err:.2f} cm")
    c.results.update(ticks=ticks, counters=counters, texts=texts)

    assert not gs.errors, gs.errors[:3]
    rate = [x for x in texts if x.startswith("feedback ")]
    assert rate, f"the daemon reports the feedback rate it measures: {texts}"
    hz = float(rate[0].split()[1])
    assert 90.0 <= hz <= 101.0, f"odometry at {hz} Hz of PX4 time (dds_topics.yaml: 100)"
    assert "DISARMED->IDLE: arm command" in texts, f"armed through PX4 (OFFBOARD, then arm): {texts}\n{c.tail()}"
    assert not any("FAILSAFE" in x or "autopilot disarmed" in x for x in texts), texts
    assert counters.get("px4_latency_us_p50", 1e9) < 5000, counters
    evals = dict(zip([s.name for s in demo.STEPS], demo.evaluate(t, pose, sp)))
    take_off = evals["take-off"]
    assert take_off.overshoot < 0.10 and take_off.settling_s <= 4.0 and abs(take_off.final_error) < 0.02, take_off
    for name, m_ in list(evals.items())[1:]:
        assert m_.overshoot < 0.10, f"{name}: {m_}"
        assert m_.settling_s <= SETTLE_LIMIT_S[m_.dof], f"{name}: {m_}"
        for other, dev in m_.coupling.items():
            limit = COUPLING_M if other in ("x", "y", "z") else COUPLING_RAD
            assert dev <= limit, f"{name}: {other} moved {dev:.4f} (limit {limit:.4f})"
    assert err < 0.05, f"tilted hover position error {100 * err:.2f} cm"
    assert "FLYING->IDLE: landed" in texts and texts[-2:].count("IDLE->DISARMED: disarm command") >= 1, texts
    assert abs(gs.trace.pose[-1][DOF_INDEX["z"]]) < 0.01, "on the ground at the end"


def test_daemon_dies_in_a_hover(chain):
    """SIGKILL the daemon in a 2 m hover: OffboardControlMode stops; PX4 leaves OFFBOARD after
    COM_OF_LOSS_T of its time and runs COM_OBL_RC_ACT. Measured and printed; asserted: PX4
    leaves OFFBOARD within COM_OF_LOSS_T + 1 s of simulated time and the face keeps running."""
    c = chain
    if c.left_s() < 60.0:
        pytest.skip(f"wall budget: {c.left_s():.0f} s left")
    gs = c.gs
    with gs.lock:
        gs._actions.clear()
        gs.t0 = None
        gs.daemon_address = None
    c.start_daemon("daemon-hover")
    deadline = time.monotonic() + 30.0
    while gs.daemon_address is None and time.monotonic() < deadline:
        gs.drain()
        time.sleep(0.05)
    assert gs.daemon_address is not None, c.tail()
    with gs.lock:
        t_start = c.plant.t_s
        gs.t0 = t_start - 0.0
        gs.arm(1.0)
        gs.goto(2.0, 0.0, 0.0, -2.0)
    c.wait_sim(t_start + 10.0, "a 2 m hover")
    z_before = c.plant.state[2]
    texts = gs.statustexts()
    assert abs(z_before + 2.0) < 0.1, f"hovering at 2 m before the kill: z {z_before:.3f}; {texts}\n{c.tail()}"
    t_kill = c.plant.t_s
    wall_kill = time.monotonic()
    c.stop_daemon(signal.SIGKILL)
    # follow PX4's mode over MAVLink and the vehicle for a while
    modes, track = [], []
    while c.plant.t_s < t_kill + 8.0 and time.monotonic() - wall_kill < 60.0 and c.left_s() > 5.0:
        for r in c.px4_gcs.snapshot(wall_kill):
            m = r.msg
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                name = px4_mode_name(m.custom_mode)
                if not modes or modes[-1][1] != name:
                    modes.append((c.plant.t_s - t_kill, name, bool(m.base_mode & 128)))
        s = c.plant.state
        track.append((c.plant.t_s - t_kill, s[2], tuple(c.plant.omega)))
        time.sleep(0.05)
    px4_texts = [r.msg.text for r in c.px4_gcs.snapshot(wall_kill) if r.msg.get_type() == "STATUSTEXT"]
    z = [p[1] for p in track]
    print(f"\ndaemon SIGKILLed in a hover at z {z_before:.2f} m (sim t {t_kill:.1f} s)")
    print(f"  PX4 modes after (sim s since the kill, mode, armed): {modes}")
    print(f"  PX4 said: {px4_texts}")
    print(f"  vehicle z over the next {track[-1][0]:.1f} s: min {min(z):.2f} m, max {max(z):.2f} m, last {z[-1]:.2f} m; "
          f"face lockstep-timeout periods {c.face.session.stats.stalled_periods}")
    left = [m for m in modes if m[1] != "OFFBOARD"]
    assert left, f"PX4 stayed in OFFBOARD after the daemon died: {modes}\n{c.sitl.log_text()[-2000:]}"
    assert left[0][0] <= 1.0 + 1.0 + 0.5, f"PX4 left OFFBOARD {left[0][0]:.2f} s after the kill (COM_OF_LOSS_T 1 s)"
