"""The ArduPilot bridge (fc/ardupilot/hexlink.lua) in the real ArduCopter SITL.

This test plays both neighbours of the autopilot: the physics (a vehicle at rest, answering
every servo packet) and the daemon (MAVLink 2 from system 1, component 191 over TCP, sending
SET_ACTUATOR_CONTROL_TARGET at 250 Hz of ArduPilot's clock). One scenario runs once per module,
in phases:

1. disarmed, frames flowing: the servo packets must not carry the commanded PWM;
2. armed (MAV_CMD_COMPONENT_ARM_DISARM), frames from a stranger (system 7) and frames from
   the daemon addressed to another vehicle (5/1) or component (1/5): ignored; a STATUSTEXT
   names the stranger and the wrong component (ArduPilot's router drops 5/1 before the script);
3. armed, frames flowing: the servo packets carry exactly the commanded PWM on channels 1..6;
   the lag from each frame to the first servo packet showing it is measured;
4. frames stop: after HXL_TIMEOUT_MS the bridge disarms (HEARTBEAT base_mode loses
   SAFETY_ARMED), the PWM falls back, and the STATUSTEXTs arrive.

The commanded PWM values are chosen first (integers) and the controls derived from them, so
"exact" is checked against numbers not computed by the script's formula.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from e2e import spread
from e2e.ardupilot import mav

RATE_HZ = 250.0
PWM_MIN, PWM_MAX = 1000, 2000  # MOT_PWM_MIN/MAX in hexlink-sitl.parm
TIMEOUT_MS = 100  # HXL_TIMEOUT_MS in hexlink-sitl.parm
MAV_MODE_FLAG_SAFETY_ARMED = 128
FORCE_ARM_MAGIC = 21196


def pwm_pattern(k: int) -> tuple[int, ...]:
    """The PWM (µs) commanded for motors 1..6 in frame k: unique over 700 frames, 1100..1899."""
    base = 1100 + (k % 700)
    return tuple(base + 20 * i for i in range(6))


def controls_for(pwm: tuple[int, ...]) -> list[float]:
    """Controls in [0, 1] for the PWM wanted, eight of them (the last two unused)."""
    return [(p - PWM_MIN) / (PWM_MAX - PWM_MIN) for p in pwm] + [0.0, 0.0]


@dataclass
class Sent:
    t_s: float
    pwm: tuple[int, ...]


@dataclass
class Scenario:
    boot_ok: bool = False
    arm_result: int | None = None
    arm_forced: bool = False
    disarmed_sent: list[Sent] = field(default_factory=list)
    disarmed_window: tuple[float, float] = (0.0, 0.0)
    ignored_window: tuple[float, float] = (0.0, 0.0)
    ignored_sent: list[Sent] = field(default_factory=list)
    armed_sent: list[Sent] = field(default_factory=list)
    armed_window: tuple[float, float] = (0.0, 0.0)
    armed_seen_s: float | None = None
    stop_s: float = 0.0
    disarmed_seen_s: float | None = None
    boot_mode: int | None = None
    hxl_mode: float | None = None
    end_s: float = 0.0


class FrameSender:
    """Sends SET_ACTUATOR_CONTROL_TARGET at RATE_HZ of ArduPilot's clock (``clock``: the
    physics time, s) from a thread; frame k commands pwm_pattern(k). Paced as the daemon is,
    which answers each feedback sample: on a loaded machine SITL runs below real time, and
    frames paced on the wall would then arrive faster than 250 per second of ArduPilot's time
    (issue 21: a CI machine ran SITL slowly enough for the bridge to see 210 frames/s of its
    own time accepted out of more sent, and half the frames never showed)."""

    def __init__(self, peer, clock, codec=None, target=(1, 1)):
        self.peer, self.clock, self.codec, self.target = peer, clock, codec, target
        self.sent: list[Sent] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.k0 = 0

    def _run(self) -> None:
        period = 1.0 / RATE_HZ
        next_t = self.clock()
        k = self.k0
        while not self._stop.is_set():
            if self.clock() < next_t:
                time.sleep(0.0005)
                continue
            pwm = pwm_pattern(k)
            msg = mav.MAVLink_set_actuator_control_target_message(
                k * 4000, 0, self.target[0], self.target[1], controls_for(pwm)
            )
            t = time.monotonic()
            if self.codec is None:
                self.peer.send(msg)
            else:
                self.peer._sock.sendall(msg.pack(self.codec))
            self.sent.append(Sent(t, pwm))
            k += 1
            next_t = max(next_t + period, self.clock() - period)  # a stall is not caught up in a burst

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=2.0)


def heartbeat_loop(peer, stop: threading.Event) -> None:
    """The daemon's 1 Hz HEARTBEAT: an onboard controller, no autopilot of its own."""
    while not stop.is_set():
        peer.send(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
        )
        stop.wait(1.0)


def armed(msg) -> bool:
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.get_srcComponent() == 1
        and bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
    )


def disarmed(msg) -> bool:
    return (
        msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 and not msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED
    )


def arm(peer, force: bool) -> int | None:
    t = time.monotonic()
    peer.send(
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE_ARM_MAGIC if force else 0, 0, 0, 0, 0, 0
        )
    )
    ack = peer.wait_for(
        lambda m: m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM,
        timeout_s=3.0,
        since_s=t,
    )
    return None if ack is None else ack.msg.result


@pytest.fixture(scope="module")
def scenario(ardupilot) -> Scenario:
    peer, physics = ardupilot.peer, ardupilot.physics
    clock = lambda: physics.t_s  # noqa: E731 -- ArduPilot's clock, for the senders' pacing
    sc = Scenario()
    stop_hb = threading.Event()
    hb = threading.Thread(target=heartbeat_loop, args=(peer, stop_hb), daemon=True)
    hb.start()
    try:
        # boot: the bridge loaded and physics running (SITL steps only while we answer)
        loaded = peer.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "hexlink: bridge loaded" in m.text, 30.0)
        sc.boot_ok = loaded is not None and physics.wait_packets(1000, 20.0)
        if not sc.boot_ok:
            return sc
        physics.sleep(1.0)
        # the bridge passes only in HXL_MODE (GUIDED by default), which needs a position this
        # resting physics does not give: fly in the mode ArduPilot booted in instead
        beat = peer.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 5.0)
        sc.boot_mode = None if beat is None else beat.msg.custom_mode
        if sc.boot_mode is not None:
            t = time.monotonic()
            peer.send(mav.MAVLink_param_set_message(1, 1, b"HXL_MODE", float(sc.boot_mode), mav.MAV_PARAM_TYPE_REAL32))
            pv = peer.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "HXL_MODE", 5.0, since_s=t)
            sc.hxl_mode = None if pv is None else pv.msg.param_value
            physics.sleep(1.1)  # the script re-reads its parameters once a second

        # 1. disarmed, frames flowing
        t0 = time.monotonic()
        with FrameSender(peer, clock) as s:
            physics.sleep(2.0)
        sc.disarmed_sent, sc.disarmed_window = s.sent, (t0, time.monotonic() + 0.1)
        physics.sleep(0.2)

        # 2. arm. ARMING_CHECK 0 in hexlink-sitl.parm skips the prearm checks (no GPS/RC in the
        #    resting physics), so a normal arm is accepted; force (param2 21196) only if not.
        sc.arm_result = arm(peer, force=False)
        if sc.arm_result != mav.MAV_RESULT_ACCEPTED:
            sc.arm_forced = True
            sc.arm_result = arm(peer, force=True)
        seen = peer.wait_for(armed, 3.0)
        sc.armed_seen_s = None if seen is None else seen.t_s
        physics.sleep(0.3)
        #    armed: a stranger (system 7, component 191), then the daemon's ids to vehicle 5/1
        #    (ArduPilot's router drops these before the script: observed, no text) and to
        #    component 1/5 (reaches the script, which rejects it)
        t0 = time.monotonic()
        stranger = mav.MAVLink(None, srcSystem=7, srcComponent=191)
        with FrameSender(peer, clock, codec=stranger) as s1:
            physics.sleep(0.5)
        with FrameSender(peer, clock, target=(5, 1)) as s2:
            physics.sleep(0.5)
        with FrameSender(peer, clock, target=(1, 5)) as s3:
            physics.sleep(0.5)
        sc.ignored_window, sc.ignored_sent = (t0, time.monotonic() + 0.1), s1.sent + s2.sent + s3.sent
        physics.sleep(0.2)

        # 3. armed, the daemon's frames
        t0 = time.monotonic()
        with FrameSender(peer, clock) as s:
            physics.sleep(4.0)
        sc.armed_sent, sc.armed_window = s.sent, (t0, time.monotonic())

        # 4. frames stopped
        sc.stop_s = s.sent[-1].t_s
        seen = peer.wait_for(disarmed, 3.0, since_s=sc.stop_s)
        sc.disarmed_seen_s = None if seen is None else seen.t_s
        physics.sleep(1.5)  # NAMED_VALUE_FLOAT/STATUSTEXT stragglers, fallback PWM
        sc.end_s = time.monotonic()
    finally:
        stop_hb.set()
        hb.join(timeout=2.0)
    return sc


def packets_between(physics, t0: float, t1: float):
    return [p for p in list(physics.packets) if t0 <= p.t_s <= t1]


def first_showing(packets, sent: list[Sent]) -> list[float]:
    """For each frame: lag (s) from its send to the first servo packet whose channels 1..6 equal
    its PWM, among packets before the next frame with the same PWM pattern. Frames superseded
    before the bridge ran (it applies the newest per run) never show: left out."""
    times = np.array([p.t_s for p in packets])
    pwms = np.array([p.pwm_us[:6] for p in packets])
    lags = []
    for s in sent:
        i0 = int(np.searchsorted(times, s.t_s))
        window = pwms[i0 : i0 + 600]  # 0.5 s of packets at 1200 Hz
        hit = np.nonzero((window == np.array(s.pwm)).all(axis=1))[0]
        if hit.size:
            lags.append(times[i0 + hit[0]] - s.t_s)
    return lags


def test_boots_and_loads_the_bridge(scenario, ardupilot):
    assert scenario.boot_ok, "SITL did not boot or the bridge did not load:\n" + ardupilot.sitl.log_tail()
    assert scenario.boot_mode is not None and scenario.hxl_mode == scenario.boot_mode, (
        f"HXL_MODE {scenario.hxl_mode} set to the boot mode {scenario.boot_mode}"
    )


def test_the_daemon_is_told_when_passing_starts_and_stops(scenario, ardupilot):
    """NAMED_VALUE_FLOAT HXL_PASS: 1 when the bridge starts passing, 0 when it stops (here: the
    frames stopped on the ground, where the default hold-then-land disarms)."""
    nv = [(r.t_s, r.msg.value) for r in ardupilot.peer.of_type("NAMED_VALUE_FLOAT") if r.msg.name == "HXL_PASS"]
    values = [v for _, v in nv]
    assert values == [1.0, 0.0], f"HXL_PASS {nv}"
    assert nv[1][0] >= scenario.stop_s, "stopped after the last frame"


def test_disarmed_frames_do_not_reach_the_outputs(scenario, ardupilot):
    packets = packets_between(ardupilot.physics, *scenario.disarmed_window)
    assert len(scenario.disarmed_sent) > 300, f"only {len(scenario.disarmed_sent)} frames sent"
    assert len(packets) > 1000, f"only {len(packets)} servo packets in the disarmed window"
    commanded = {s.pwm for s in scenario.disarmed_sent}
    leaked = [p for p in packets if p.pwm_us[:6] in commanded]
    assert not leaked, f"{len(leaked)} servo packets carried commanded PWM while disarmed: {leaked[0]}"
    assert all(max(p.pwm_us[:6]) <= PWM_MIN for p in packets), (
        f"disarmed outputs above MOT_PWM_MIN: {max(max(p.pwm_us[:6]) for p in packets)}"
    )


def test_wrong_sender_and_wrong_target_are_ignored_and_named(scenario, ardupilot):
    assert scenario.armed_seen_s is not None, "never armed"
    t0, t1 = scenario.ignored_window
    texts = ardupilot.peer.texts(since_s=t0)
    assert any(t.startswith("hexlink: ignored 7/191: not HXL_SYSID/COMPID") for t in texts), f"texts: {texts}"
    assert any(t.startswith("hexlink: ignored 1/191: target 1/5") for t in texts), f"texts: {texts}"
    packets = packets_between(ardupilot.physics, t0, t1)
    commanded = {s.pwm for s in scenario.ignored_sent}
    leaked = [p for p in packets if p.pwm_us[:6] in commanded]
    assert len(packets) > 500 and not leaked, (
        f"{len(leaked)} of {len(packets)} packets carried the ignored frames' PWM (armed): {leaked[:1]}"
    )


def test_armed_outputs_carry_exactly_the_commanded_pwm(scenario, ardupilot):
    assert scenario.arm_result == mav.MAV_RESULT_ACCEPTED, f"arm refused: result {scenario.arm_result}"
    assert not scenario.arm_forced, "a normal arm was refused (ARMING_CHECK 0 should allow it)"
    assert scenario.armed_seen_s is not None, "HEARTBEAT never showed SAFETY_ARMED"
    t0, t1 = scenario.armed_window
    texts = ardupilot.peer.texts(since_s=scenario.armed_seen_s - 0.5)
    assert any("hexlink: passing 1/191 on SERVO1,2,3,4,5,6" == t for t in texts), f"texts: {texts}"
    packets = packets_between(ardupilot.physics, t0 + 0.1, t1)
    commanded = {s.pwm for s in scenario.armed_sent}
    # once passing, every servo packet in the window shows some commanded frame exactly
    on = [p for p in packets if p.pwm_us[:6] in commanded]
    assert len(on) / len(packets) > 0.99, (
        f"{len(packets) - len(on)} of {len(packets)} packets while armed and streaming show no commanded PWM: "
        f"{next(p for p in packets if p.pwm_us[:6] not in commanded)}"
    )
    lags = first_showing(packets, scenario.armed_sent)
    spread.record(
        __file__,
        "bridge scenario",
        {
            "packets showing a frame": len(on) / len(packets),
            "frames showing": len(lags) / len(scenario.armed_sent),
            "lag p50 ms": float(np.percentile(np.array(lags) * 1000, 50)) if lags else None,
        },
    )
    assert len(lags) > 0.5 * len(scenario.armed_sent), f"only {len(lags)} of {len(scenario.armed_sent)} frames showed"
    lag_ms = np.array(lags) * 1000
    print(
        f"\nframe -> servo packet lag over {len(lags)} of {len(scenario.armed_sent)} frames: "
        f"p50 {np.percentile(lag_ms, 50):.1f} ms, p99 {np.percentile(lag_ms, 99):.1f} ms, max {lag_ms.max():.1f} ms"
    )
    assert np.percentile(lag_ms, 50) < 100, f"lag p50 {np.percentile(lag_ms, 50):.1f} ms"


def test_bridge_reports_its_rates(scenario, ardupilot):
    t0, t1 = scenario.armed_window
    nv = [r.msg for r in ardupilot.peer.of_type("NAMED_VALUE_FLOAT", since_s=t0 + 1.5) if r.t_s <= t1]
    runs = [m.value for m in nv if m.name == "HXL_RUNS"]
    fps = [m.value for m in nv if m.name == "HXL_FPS"]
    spread.record(__file__, "bridge scenario", {"min frames/s": min(fps) if fps else None})
    assert runs and fps, f"no HXL_RUNS/HXL_FPS in the armed window: {nv}"
    print(
        f"\nbridge runs/s {np.median(runs):.0f} (min {min(runs):.0f}), accepted frames/s {np.median(fps):.0f} "
        f"(sent at {RATE_HZ:.0f})"
    )
    # all frames at 250 Hz arrive (the queue of 25 drains every run)
    assert min(fps) > 0.9 * RATE_HZ, f"frames/s {fps} below the 250 Hz sent"


def test_frames_stop_disarm_fallback_and_text(scenario, ardupilot):
    assert scenario.disarmed_seen_s is not None, "still armed 3 s after the frames stopped"
    # on ArduPilot's clock: its timeout and its 1 Hz HEARTBEAT run on it, and a loaded machine
    # slows SITL below real time
    physics = ardupilot.physics
    stop_sim_s = physics.sim_at(scenario.stop_s)
    gap_s = physics.sim_at(scenario.disarmed_seen_s) - stop_sim_s
    spread.record(__file__, "bridge scenario", {"disarm seen s": gap_s})
    assert gap_s < 1.5, f"disarm seen {gap_s:.2f} s after the last frame"  # heartbeat at 1 Hz
    texts = ardupilot.peer.texts(since_s=scenario.stop_s)
    assert "hexlink: no frame for 100 ms: disarming" in texts or any(
        t.startswith("hexlink: no frame for 10") and t.endswith("ms: disarming") for t in texts
    ), f"texts: {texts}"
    said = [
        r.t_s for r in ardupilot.peer.of_type("STATUSTEXT", since_s=scenario.stop_s) if "Disarming motors" in r.msg.text
    ]
    assert said, f"no 'Disarming motors' from ArduPilot; texts: {texts}"
    packets = packets_between(physics, scenario.stop_s, scenario.end_s)
    last = scenario.armed_sent[-1].pwm
    still = [p for p in packets if p.pwm_us[:6] == last]
    held_s = (still[-1].sim_s - stop_sim_s) if still else 0.0
    print(
        f"\nlast commanded PWM held {held_s * 1000:.0f} ms after the last frame; 'Disarming motors' after "
        f"{(physics.sim_at(said[0]) - stop_sim_s) * 1000:.0f} ms, disarm in HEARTBEAT (1 Hz) after "
        f"{gap_s * 1000:.0f} ms (ArduPilot's clock)"
    )
    assert held_s < 0.5, f"commanded PWM still on the outputs {held_s:.2f} s after the last frame"
    tail = [p for p in packets if p.sim_s >= stop_sim_s + 0.5]
    assert tail and all(max(p.pwm_us[:6]) <= PWM_MIN for p in tail), (
        f"outputs after fallback: {tail[-1].pwm_us[:6] if tail else None}"
    )
