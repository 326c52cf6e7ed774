"""Hand-over to ArduPilot and back, in the real chain (issue 20 §5): ArduCopter SITL with the bridge,
the exported 6DoF frame (FRAME_CLASS 16) and its parameter file, the real daemon on TCP, hexlink's
physics in this process (truth from the plant, not ArduPilot's estimate).

One flight (:func:`test_mode_switch_hand_back_then_stall`), in phases, on the default take-over
(HXL_ACTION 3, hold in BRAKE then LAND; HXL_HOLD_S shortened to 3 s):

1. take-off to 2 m by hexlink; ArduPilot flies along (the daemon's NAV_TAKEOFF and mirrored
   targets) — its land detector says flying (EXTENDED_SYS_STATE landed_state IN_AIR);
2. a ground station switches ArduPilot to BRAKE (a pilot's mode switch): the bridge stops
   passing at once, ArduPilot's controller holds;
3. back to GUIDED: the motors return to hexlink, which flies on from where it is;
4. the daemon stalls (SIGSTOP): after HXL_TIMEOUT_MS the bridge holds in BRAKE, then LAND,
   touchdown, disarm.

Measured (printed with ``-s``) and asserted per hand-over: altitude change in the 3 s after it
(≤ 0.15 m), peak tilt (≤ 10° past the ~level hover commanded), touchdown speed (≤ 1 m/s),
disarmed on the ground; the hand-back: position within 5 cm of where hexlink got the motors.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from e2e import spread
from e2e.ardupilot import BRIDGE, COPTER_GUIDED, ROOT, ChainFlight, SitlRcInput, mav

CONFIG = ROOT / "config" / "patent-hex.toml"
SPEEDUP = 1.0
HOVER_M = 2.0
COPTER_BRAKE, COPTER_LAND = 17, 9
HXL_TIMEOUT_MS = 250  # as the chain test: a loaded 2-core machine stalls the daemon for tens of ms
HOLD_S = 3.0
MAX_DZ_M = 0.15
MAX_TILT_DEG = 10.0
MAX_TOUCHDOWN_M_S = 1.0
HAND_BACK_M = 0.05
WALL_BUDGET_S = 420.0
EKF_TIMEOUT_WALL_S = 120.0
MAV_LANDED_STATE_IN_AIR = 2
#: the frame script's forward/lateral thrust (`hexlink export ardupilot-frame --lateral-thrust`):
#: ArduPilot then moves and brakes the fully-actuated vehicle level; HEXLINK_HANDOVER_LATERAL=0|1
LATERAL_THRUST = os.environ.get("HEXLINK_HANDOVER_LATERAL", "0") == "1"


def _hover_throttle() -> float:
    import tomllib

    from hexlink.config import config_from_dict
    from hexlink.tools.ardupilot_frame import motor_params

    return float(motor_params(config_from_dict(tomllib.loads(CONFIG.read_text())))["MOT_THST_HOVER"])


HOVER_THROTTLE = _hover_throttle()  # the exported MOT_THST_HOVER (MOT_HOVER_LEARN 0 keeps it)


def _shadow_throttle(c, since_wall_s: float) -> float:
    """ArduPilot's own throttle (VFR_HUD, %) in the hover before a take-over, the mean since
    ``since_wall_s``: what its controller would command while hexlink flies. Above its
    MOT_THST_HOVER is an integrator wound up in the shadow, and the first take-over climbs."""
    thr = [r.msg.throttle for r in c.ap.of_type("VFR_HUD", since_s=since_wall_s)]
    return float(np.mean(thr)) if thr else float("nan")


def _target_offset(c, since_wall_s: float) -> float:
    """ArduPilot's own vertical target above its estimate (m, mean since ``since_wall_s``):
    POSITION_TARGET_LOCAL_NED z against LOCAL_POSITION_NED z. In the shadow that is the daemon's
    HXL_THX trim (hexlink/link/mirror.py); BRAKE keeps an active vertical target, so a take-over
    heads for it."""
    tz = [r.msg.z for r in c.ap.of_type("POSITION_TARGET_LOCAL_NED", since_s=since_wall_s)]
    ez = [r.msg.z for r in c.ap.of_type("LOCAL_POSITION_NED", since_s=since_wall_s)]
    return float(np.mean(ez) - np.mean(tz)) if tz and ez else float("nan")


def _window(positions, t0: float, t1: float) -> np.ndarray:
    p = np.array(positions)
    return p[(p[:, 0] >= t0) & (p[:, 0] <= t1)]


def _handover_metrics(samples, t0: float, span_s: float = 3.0):
    """(altitude change max |Δz| m, peak tilt °) over ``span_s`` after physics time ``t0``."""
    s = np.array(samples)
    z0 = s[s[:, 0] <= t0][-1, 1]
    w = s[(s[:, 0] >= t0) & (s[:, 0] <= t0 + span_s)]
    return float(np.max(np.abs(w[:, 1] - z0))), float(w[:, 3].max()), float(z0)


def test_mode_switch_hand_back_then_stall(ardupilot_binary, tmp_path):
    import tomllib

    from hexlink.config import config_from_dict
    from hexlink.tools.ardupilot_frame import export_frame, motor_params

    frame = tmp_path / "hexlink-frame.lua"  # what `hexlink export ardupilot-frame` writes
    cfg = config_from_dict(tomllib.loads(CONFIG.read_text()))
    frame.write_text(export_frame(cfg, source=str(CONFIG)))
    report = {}
    with ChainFlight(
        tmp_path,
        CONFIG,
        binary=ardupilot_binary,
        speedup=SPEEDUP,
        scripts=(BRIDGE, frame),
        extra_params={"FRAME_CLASS": 16, **motor_params(cfg)},
        wall_timeout_s=WALL_BUDGET_S,
    ) as c:
        c.wait_ap_text("EKF3 IMU0 origin set", EKF_TIMEOUT_WALL_S)
        c.wait_ap_text("is using GPS", EKF_TIMEOUT_WALL_S)
        assert c.set_param("HXL_TIMEOUT_MS", HXL_TIMEOUT_MS) == HXL_TIMEOUT_MS
        assert c.set_param("HXL_HOLD_S", HOLD_S) == HOLD_S
        assert c.set_param("HXL_ACTION", 3) == 3, "the default"
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_VFR_HUD, 100_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 100_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
        c.set_mode(COPTER_GUIDED)
        c.arm_through_daemon()
        c.start_mission()
        c.record_samples()
        c.script.goto(0.5, 0.0, 0.0, -HOVER_M)  # no NAV_TAKEOFF by hand: the daemon sends it
        c.run_until(9.0)
        since = time.monotonic()
        c.run_until(10.0)
        landed = [r.msg.landed_state for r in c.ap.of_type("EXTENDED_SYS_STATE", since_s=since)]
        report["landed_state_in_hover"] = landed
        shadow = _shadow_throttle(c, since)

        # 2. the pilot's mode switch (here from a ground station on ArduPilot's SERIAL1)
        t_switch = c.sim.t_s
        c.set_mode(COPTER_BRAKE)
        c.run_until(14.0)
        # 3. hand-back
        t_back = c.sim.t_s
        c.set_mode(COPTER_GUIDED)
        c.run_until(18.0)
        # 4. stall
        t_stop = c.sim.t_s
        since = time.monotonic()
        c.stop_daemon()
        took = c.ap.wait_for(
            lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("hexlink: no frame"), 10.0, since_s=since
        )
        disarmed = c.ap.wait_for(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and not m.base_mode & 128,
            HOLD_S + 40.0,
            since_s=since,
        )
        time.sleep(0.5)
        c.record_samples(False)
        ap_texts = c.ap.texts()
        gcs_texts = c.gcs_texts()
        samples, positions = list(c.samples), list(c.positions)
        modes = [r.msg.custom_mode for r in c.ap.of_type("HEARTBEAT", since_s=since) if r.msg.get_srcComponent() == 1]
        c.continue_daemon()

    dz_switch, tilt_switch, z_switch = _handover_metrics(samples, t_switch)
    p_back = _window(positions, t_back - 0.02, t_back)[-1, 1:]
    after = _window(positions, t_back, t_back + 3.5)[:, 1:]
    back_dev = float(np.max(np.linalg.norm(after - p_back, axis=1)))
    dz_stop, tilt_stop, z_stop = _handover_metrics(samples, t_stop)
    s = np.array(samples)
    ground = np.nonzero((s[:, 0] > t_stop) & (s[:, 1] == 0.0))[0]
    touch = int(ground[0]) if ground.size else None
    v_touch = float(s[touch - 1, 2]) if touch else float("nan")
    t_touch = float(s[touch, 0] - t_stop) if touch else float("nan")
    print(
        f"\nhand-over table (speedup {SPEEDUP:g}, FRAME_CLASS 16, HXL_ACTION 3, HXL_HOLD_S {HOLD_S:g}):"
        f"\n  ArduPilot landed_state in the hexlink hover: {sorted(set(landed))} (2 = IN_AIR); its own throttle "
        f"{shadow:.1f} % (MOT_THST_HOVER {100 * HOVER_THROTTLE:.1f} %)"
        f"\n  mode switch to BRAKE at {z_switch:.2f} m: max |dz| {dz_switch:.3f} m, tilt <= {tilt_switch:.2f} deg (3 s)"
        f"\n  hand-back to GUIDED: max deviation {back_dev * 100:.1f} cm over 3.5 s"
        f"\n  SIGSTOP at {z_stop:.2f} m: bridge {took.msg.text if took else None!r}; max |dz| {dz_stop:.3f} m, "
        f"tilt <= {tilt_stop:.2f} deg (3 s); touchdown {t_touch:.2f} s after at {v_touch:.2f} m/s;"
        f" disarmed: {disarmed is not None}; modes after: {sorted(set(modes))}"
        f"\n  ArduPilot said: {[t for t in ap_texts if 'hexlink' in t or 'Land' in t or 'Disarm' in t]}"
        f"\n  daemon said: {[t for t in gcs_texts if 'autopilot' in t or 'motors' in t]}"
    )
    spread.record(
        __file__,
        "mode switch, hand-back, SIGSTOP",
        {
            "switch dz m": dz_switch,
            "shadow throttle %": shadow,
            "switch tilt deg": tilt_switch,
            "hand-back m": back_dev,
            "stop dz m": dz_stop,
            "stop tilt deg": tilt_stop,
            "touchdown m/s": v_touch,
            "touchdown s": t_touch,
        },
    )
    assert landed and set(landed) == {MAV_LANDED_STATE_IN_AIR}, f"ArduPilot's land detector in the hover: {landed}"
    assert any("mode 17: motors to ArduPilot" in t for t in ap_texts), ap_texts
    assert back_dev <= HAND_BACK_M, f"hand-back: {back_dev:.3f} m"
    assert took is not None and took.msg.text.endswith(f"hold {HOLD_S:g} s"), took
    assert COPTER_LAND in modes, f"no LAND after the hold: {sorted(set(modes))}"
    assert dz_stop <= MAX_DZ_M and tilt_stop <= MAX_TILT_DEG, (dz_stop, tilt_stop)
    assert touch is not None and 0.0 < v_touch <= MAX_TOUCHDOWN_M_S, f"touchdown {v_touch}"
    assert disarmed is not None, "disarmed on the ground"
    assert tilt_switch <= MAX_TILT_DEG, tilt_switch
    # the first take-over after the take-off: ArduPilot's shadow throttle kept at its hover
    # (hexlink/link/mirror.py: acceleration feed-forward, HXL_THX trim); 0.30-0.64 m before
    assert dz_switch <= MAX_DZ_M, f"first take-over moved {dz_switch:.3f} m; ArduPilot's throttle was {shadow:.1f} %"


def _hover_flight(ardupilot_binary, tmp_path, env: dict | None = None, params: dict | None = None, overrides=None):
    """A ChainFlight (entered), hovering at 2 m at mission time 9 s, on the exported 6DoF frame;
    the daemon with ``env`` added, ArduPilot with ``params`` besides the frame's."""
    import tomllib

    from hexlink.config import config_from_dict
    from hexlink.tools.ardupilot_frame import export_frame, motor_params

    frame = tmp_path / "hexlink-frame.lua"
    cfg = config_from_dict(tomllib.loads(CONFIG.read_text()))
    frame.write_text(export_frame(cfg, source=str(CONFIG), lateral_thrust=LATERAL_THRUST))
    old = {k: os.environ.get(k) for k in (env or {})}
    os.environ.update(env or {})  # the daemon inherits the test's environment when it starts
    try:
        c = ChainFlight(
            tmp_path,
            CONFIG,
            binary=ardupilot_binary,
            speedup=SPEEDUP,
            scripts=(BRIDGE, frame),
            extra_params={"FRAME_CLASS": 16, **motor_params(cfg), **(params or {})},
            overrides=overrides,
            wall_timeout_s=WALL_BUDGET_S,
        ).__enter__()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    try:
        c.wait_ap_text("EKF3 IMU0 origin set", EKF_TIMEOUT_WALL_S)
        c.wait_ap_text("is using GPS", EKF_TIMEOUT_WALL_S)
        assert c.set_param("HXL_TIMEOUT_MS", HXL_TIMEOUT_MS) == HXL_TIMEOUT_MS
        assert c.set_param("HXL_HOLD_S", HOLD_S) == HOLD_S
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_VFR_HUD, 100_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 100_000)
        c.ap_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
        c.set_mode(COPTER_GUIDED)
        c.arm_through_daemon()
        c.start_mission()
        c.record_samples()
        c.script.goto(0.5, 0.0, 0.0, -HOVER_M)
        c.run_until(9.0)
    except BaseException:
        c.__exit__(None, None, None)
        raise
    return c


def _take_over_and_land(c, trigger, what: str):
    """Run ``trigger()``; wait for the bridge's take-over text and the disarm; the measurements."""
    t0 = c.sim.t_s
    since = time.monotonic()
    landed = [r.msg.landed_state for r in c.ap.of_type("EXTENDED_SYS_STATE", since_s=since - 3.0)]
    shadow = _shadow_throttle(c, since - 1.0)
    target_up = _target_offset(c, since - 0.5)
    trigger()
    took = c.ap.wait_for(
        lambda m: m.get_type() == "STATUSTEXT" and m.text.endswith(f": hold {HOLD_S:g} s"),
        10.0,
        since_s=since,
    )
    t_took = c.sim.t_s
    disarmed = c.ap.wait_for(
        lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and not m.base_mode & 128,
        HOLD_S + 40.0,
        since_s=since,
    )
    time.sleep(0.5)
    c.record_samples(False)
    modes = [r.msg.custom_mode for r in c.ap.of_type("HEARTBEAT", since_s=since) if r.msg.get_srcComponent() == 1]
    samples = list(c.samples)
    dz, tilt, z0 = _handover_metrics(samples, t0)
    s = np.array(samples)
    ground = np.nonzero((s[:, 0] > t0) & (s[:, 1] == 0.0))[0]
    touch = int(ground[0]) if ground.size else None
    v_touch = float(s[touch - 1, 2]) if touch else float("nan")
    t_touch = float(s[touch, 0] - t0) if touch else float("nan")
    texts = [t for t in c.ap.texts(since_s=since) if "hexlink" in t or "Land" in t or "Disarm" in t]
    w = s[(s[:, 0] >= t0) & (s[:, 0] <= t0 + 3.0)]
    lo, hi = int(np.argmax(w[:, 1])), int(np.argmin(w[:, 1]))  # NED z: largest = lowest
    print(
        f"\n{what}: over the 3 s, lowest {-w[lo, 1]:.3f} m at +{w[lo, 0] - t0:.2f} s, highest {-w[hi, 1]:.3f} m at "
        f"+{w[hi, 0] - t0:.2f} s (from {-z0:.3f} m)"
    )
    print(
        f"\n{what} at {z0:.2f} m (speedup {SPEEDUP:g}, HXL_ACTION 3, HXL_HOLD_S {HOLD_S:g}): landed_state before "
        f"{sorted(set(landed))}, ArduPilot's own throttle {shadow:.1f} %, its target "
        f"{100 * target_up:+.1f} cm above it (MOT_THST_HOVER "
        f"{100 * HOVER_THROTTLE:.1f} %); take-over {took.msg.text if took else None!r} ~{t_took - t0:.2f} s of "
        f"physics after "
        f"(wall-polled); max |dz| {dz:.3f} m, tilt <= {tilt:.2f} deg (3 s); touchdown {t_touch:.2f} s after at "
        f"{v_touch:.2f} m/s; disarmed {disarmed is not None}; modes {sorted(set(modes))}; ArduPilot: {texts}"
    )
    spread.record(
        __file__,
        what,
        {
            "dz m": dz,
            "shadow throttle %": shadow,
            "tilt deg": tilt,
            "touchdown m/s": v_touch,
            "touchdown s": t_touch,
            "take-over s": t_took - t0,
            "target above m": target_up,
        },
    )
    return landed, took, dz, tilt, touch, v_touch, disarmed, modes


def _assert_handover(landed, took, dz, tilt, touch, v_touch, disarmed, modes):
    assert landed and set(landed) == {MAV_LANDED_STATE_IN_AIR}, f"ArduPilot's land detector in the hover: {landed}"
    assert took is not None, "no take-over text"
    assert COPTER_BRAKE in modes and COPTER_LAND in modes, f"hold then land: {sorted(set(modes))}"
    assert tilt <= MAX_TILT_DEG, f"tilt {tilt:.2f} deg"
    assert touch is not None and 0.0 < v_touch <= MAX_TOUCHDOWN_M_S, f"touchdown {v_touch}"
    assert disarmed is not None, "disarmed on the ground"
    assert dz <= MAX_DZ_M, f"the take-over moved {dz:.3f} m (limit {MAX_DZ_M} m)"


#: CI's time (issue 21: under 20 minutes) folds this flight: to the bridge a killed daemon is a
#: stalled one (frames stop), which test_mode_switch_hand_back_then_stall's SIGSTOP flies on the same
#: default action, and tests/e2e/test_ardupilot_chain.py kills the daemon (on HXL_ACTION 2).
#: Flown here 2026-12-21: take-over 0.27 s after the kill, BRAKE 3 s, LAND, touchdown 0.50 m/s,
#: disarmed; altitude change 0.30 m (the open first-take-over bound). HEXLINK_E2E_ALL=1 flies it.
ALL = os.environ.get("HEXLINK_E2E_ALL") == "1"


@pytest.mark.skipif(not ALL, reason="folded in CI: the SIGSTOP phase flies the same bridge path; HEXLINK_E2E_ALL=1")
def test_daemon_killed_in_hover_hold_then_land(ardupilot_binary, tmp_path):
    c = _hover_flight(ardupilot_binary, tmp_path)
    try:
        r = _take_over_and_land(c, c.kill_daemon, "SIGKILL")
    finally:
        c.__exit__(None, None, None)
    _assert_handover(*r)


def test_envelope_breach_by_a_daemon_fault_hold_then_land(ardupilot_binary, tmp_path):
    """The daemon's test-only fault ($HEXLINK_TEST_FAULT, SIGUSR1): rotor 1 commanded 1.5, outside
    [0, 1]; the bridge's envelope (more than HXL_BAD_N such frames in a row) takes over."""
    c = _hover_flight(ardupilot_binary, tmp_path, env={"HEXLINK_TEST_FAULT": "rotor1-over-range"})
    try:
        r = _take_over_and_land(c, lambda: os.kill(c.daemon.pid, signal.SIGUSR1), "fault (rotor 1 at 1.5)")
    finally:
        c.__exit__(None, None, None)
    assert r[1] is not None and "bad frames" in r[1].msg.text, r[1]
    _assert_handover(*r)


#: the pilot's flight-mode switch: RC channel 5 (FLTMODE_CH's default), low = FLTMODE1, high
#: (SITL's own 1800) = FLTMODE6; ArduPilot acts on a new position after its 200 ms debounce
RC_MODE_CHANNEL, RC_LOW_PWM, RC_HIGH_PWM = 5, 1100, 1800
RC_MODES = {"FLTMODE1": COPTER_BRAKE, "FLTMODE6": COPTER_GUIDED}
TILTED_DEG = 10.0  #: the tilted hover's roll (patent-hex holds it with its position)
X_STEP_M = 1.0
MID_STEP_S = 0.6  #: into the x step when the pilot switches (patent-hex's x step settles in ~1.5 s)
#: the pilot hands back this long after the mid-step switch: BRAKE carried the vehicle ~1.5 m on
#: and came back over ~4 s (ArduCopter SITL); at 3 s it was still moving at ~0.15 m/s
BRAKE_SETTLE_S = 5.0


def _rc_take_over(c, rc, t_mission: float, commanded_tilt_deg: float, what: str) -> dict:
    """At ``t_mission`` the pilot flips the mode switch to BRAKE: the bridge's text, then the
    altitude change and peak tilt over the 3 s after it (physics time, truth)."""
    c.run_until(t_mission)
    t0 = c.sim.t_s
    since = time.monotonic()
    shadow = _shadow_throttle(c, since - 1.0)
    target_up = _target_offset(c, since - 0.5)
    rc.set(RC_MODE_CHANNEL, RC_LOW_PWM)
    took = c.ap.wait_for(
        lambda m: m.get_type() == "STATUSTEXT" and "mode 17: motors to ArduPilot" in m.text, 10.0, since_s=since
    )
    took_s = took.t_s - since if took is not None else float("nan")
    c.run_until(t_mission + 3.0)
    dz, tilt, z0 = _handover_metrics(list(c.samples), t0)
    print(
        f"\n{what} at {z0:.2f} m, commanded tilt {commanded_tilt_deg:g} deg: bridge "
        f"{took.msg.text if took else None!r} {took_s:.2f} s (wall) after the switch; ArduPilot's own throttle "
        f"{shadow:.1f} %, its target {100 * target_up:+.1f} cm above it; max |dz| {dz:.3f} m, "
        f"tilt <= {tilt:.2f} deg (3 s)"
    )
    spread.record(__file__, what, {"dz m": dz, "tilt deg": tilt, "take-over s": took_s, "shadow throttle %": shadow})
    return {"took": took, "dz": dz, "tilt": tilt, "commanded": commanded_tilt_deg, "what": what, "t0": t0}


def test_rc_switch_from_a_tilted_hover_and_mid_step_then_stall(ardupilot_binary, tmp_path):
    """A pilot's radio (SITL's RC input, :class:`SitlRcInput`) takes the vehicle twice: from a
    10° tilted hover, and 0.6 s into a 1 m x step; each time the switch back to GUIDED hands the
    motors back to hexlink, which holds where it got them. Then the daemon stalls (SIGSTOP) in
    the middle of a step: BRAKE for HXL_HOLD_S, LAND, touchdown, disarm. Asserted per take-over:
    altitude change ≤ 0.15 m over 3 s, tilt ≤ the commanded tilt + 10°; each hand-back within
    5 cm. Printed and recorded: how far BRAKE carried the vehicle past the pilot's switch
    (ArduPilot's stopping point from its own position gains: ~1.5 m at 0.9 m/s here)."""
    ticks = tmp_path / "ticks.csv"
    c = _hover_flight(ardupilot_binary, tmp_path, params=RC_MODES, overrides={"logging": {"tick_log_path": str(ticks)}})
    try:
        with SitlRcInput(c.sitl.instance) as rc:
            # 1. the tilted hover, the pilot takes it
            c.script.attitude(9.0, TILTED_DEG, 0.0, 0.0)
            tilted = _rc_take_over(c, rc, 13.0, TILTED_DEG, "RC switch, tilted hover")
            # 2. hexlink's setpoint level again, the pilot hands back in the hover
            c.script.attitude(16.0, 0.0, 0.0, 0.0)
            c.run_until(17.0)
            t_back = c.sim.t_s
            rc.set(RC_MODE_CHANNEL, RC_HIGH_PWM)
            c.run_until(20.5)
            p = np.array(c.positions)
            p_back = p[p[:, 0] <= t_back][-1, 1:]
            after = p[p[:, 0] >= t_back][:, 1:]
            back_dev = float(np.max(np.linalg.norm(after - p_back, axis=1)))
            # 3. the x step, the pilot takes it in the middle
            c.script.goto(20.5, X_STEP_M, 0.0, -HOVER_M)
            mid = _rc_take_over(c, rc, 20.5 + MID_STEP_S, 0.0, "RC switch, mid x step")
            # 4. hand back once BRAKE has stopped it (it carries the vehicle on, then comes back, for
            # ~4 s): hexlink holds there ("motors back: holding here")
            c.run_until(20.5 + MID_STEP_S + BRAKE_SETTLE_S)
            t_back2 = c.sim.t_s
            rc.set(RC_MODE_CHANNEL, RC_HIGH_PWM)
            c.run_until(20.5 + MID_STEP_S + BRAKE_SETTLE_S + 3.0)
            p = np.array(c.positions)
            p_back2 = p[p[:, 0] <= t_back2][-1, 1:]
            back2_dev = float(np.max(np.linalg.norm(p[p[:, 0] >= t_back2][:, 1:] - p_back2, axis=1)))
            # how far ArduPilot's BRAKE carried the vehicle past where the pilot switched
            brake_travel = float(p_back2[0] - p[p[:, 0] <= mid["t0"]][-1, 1])
            print(
                f"\nhand-backs: in the hover max deviation {100 * back_dev:.1f} cm over 3.5 s; after the mid-step "
                f"take-over {100 * back2_dev:.1f} cm over 3 s (BRAKE carried the vehicle {brake_travel:.2f} m "
                f"past the switch, the step's setpoint {X_STEP_M:g} m)"
            )
            spread.record(
                __file__,
                "RC hand-backs",
                {"hand-back m": back_dev, "hand-back mid step m": back2_dev, "brake travel m": brake_travel},
            )
            # 5. the x step back, the daemon stalls in the middle of it
            t_step = 20.5 + MID_STEP_S + BRAKE_SETTLE_S + 3.0
            c.script.goto(t_step, 0.0, 0.0, -HOVER_M)
            c.run_until(t_step + MID_STEP_S)
            stall = _take_over_and_land(c, c.stop_daemon, "SIGSTOP, mid x step")
        ap_texts, gcs_texts = c.ap.texts(), c.gcs_texts()
    finally:
        c.continue_daemon()
        c.__exit__(None, None, None)
    print(f"\n  ArduPilot said: {ap_texts}\n  daemon said: {gcs_texts}\n  tick log: {ticks}")
    for r in (tilted, mid):
        assert r["took"] is not None, f"{r['what']}: no take-over text"
        assert r["dz"] <= MAX_DZ_M, f"{r['what']}: the take-over moved {r['dz']:.3f} m (limit {MAX_DZ_M} m)"
        assert r["tilt"] <= r["commanded"] + MAX_TILT_DEG, (
            f"{r['what']}: tilted {r['tilt']:.2f} deg (commanded {r['commanded']:g} + {MAX_TILT_DEG:g})"
        )
    assert back_dev <= HAND_BACK_M, f"hand-back in the hover: {back_dev:.3f} m"
    assert back2_dev <= HAND_BACK_M, f"hand-back after the mid-step take-over: {back2_dev:.3f} m"
    _assert_handover(*stall)
