"""The autopilot is alive on all its traffic, not on HEARTBEAT alone (issue 20 §4).

Through the daemon's real session, bytes in and bytes out (sitl/inprocess.py: the simulator
playing an autopilot that sends HEARTBEAT at 1 Hz and feedback every period), simulated clock.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hexlink.core.modes import Mode
from hexlink.link.autopilot import HEARTBEAT_WARN_PERIOD_S
from sitl.inprocess import from_file

PATENT = Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml"
MISSING = "no autopilot heartbeat, its data flows: flying on"


def _hovering(until_s: float = 5.0):
    f = from_file(PATENT)
    f.__enter__()
    f.arm(0.5)
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(until_s)
    assert f.session.mode is Mode.FLYING, f.statustexts()
    return f


class _Recorder:
    """Stamps each ground-station message with the simulated time it arrived."""

    def __init__(self, f):
        self.f, self.seen = f, []
        inner = f.on_gcs_message

        def on(msg):
            inner(msg)
            if msg.get_type() == "STATUSTEXT":
                self.seen.append((f.now_s, msg.text))

        f.on_gcs_message = on


def test_feedback_without_heartbeat_keeps_flying_warns_rate_limited_and_counts():
    f = _hovering()
    rec = _Recorder(f)
    timeout = f.session.settings.peer_timeout_s
    last_hb = f.session.autopilot.last_heartbeat_s
    heartbeat = f.vehicle.heartbeat
    f.vehicle.heartbeat = lambda: b""  # the autopilot's HEARTBEAT stops; its feedback does not
    f.run_until(30.0)
    s = f.session
    assert s.mode is Mode.FLYING, f"the daemon keeps flying on the autopilot's feedback: {rec.seen}"
    warned = [t for t, text in rec.seen if text == MISSING]
    # independent of the code: first warning one timeout after the last heartbeat (at the next
    # feedback period), then one per HEARTBEAT_WARN_PERIOD_S until 30 s
    period = 1.0 / s.settings.feedback_rate_hz
    assert warned and last_hb + timeout < warned[0] <= last_hb + timeout + period + 1e-9, (warned, last_hb)
    expected = 1 + int((30.0 - period - warned[0]) // HEARTBEAT_WARN_PERIOD_S)
    assert len(warned) == expected, f"{len(warned)} warnings at {warned}, expected {expected}"
    assert all(abs(b - a - HEARTBEAT_WARN_PERIOD_S) <= period + 1e-9 for a, b in zip(warned, warned[1:])), warned
    c = s.counter_summary()
    assert c["autopilot_heartbeat_lost"] == 1 and c["autopilot_heartbeat_warnings"] == len(warned), c
    assert not any("DISARMED" in text or "FAILSAFE" in text for _, text in rec.seen), rec.seen
    _, pose, _, _ = f.trace.arrays()
    t = np.array(f.trace.t_s)
    z = pose[t > 10.0][:, 2]
    assert np.max(np.abs(z + 2.0)) < 0.02, f"the hover held at 2 m: z in [{z.min():.3f}, {z.max():.3f}]"

    # the heartbeat returns: told once, not taken for a reboot (streams not asked again)
    tries = {m: r.tries for m, r in s.autopilot.requests.items()}
    f.vehicle.heartbeat = heartbeat
    f.run_until(33.0)
    back = [text for _, text in rec.seen if text == "autopilot heartbeat back"]
    assert back == ["autopilot heartbeat back"], rec.seen
    assert s.mode is Mode.FLYING and {m: r.tries for m, r in s.autopilot.requests.items()} == tries
    assert s.counter_summary()["autopilot_heartbeat_lost"] == 1


def test_a_second_heartbeat_loss_is_counted_again():
    f = _hovering()
    heartbeat = f.vehicle.heartbeat
    for k in range(2):
        f.vehicle.heartbeat = lambda: b""
        f.run_until(f.now_s + 5.0)
        f.vehicle.heartbeat = heartbeat
        f.run_until(f.now_s + 2.0)
    c = f.session.counter_summary()
    assert c["autopilot_heartbeat_lost"] == 2 and c["autopilot_heartbeat_warnings"] == 2, c
    assert f.session.mode is Mode.FLYING


def test_nothing_from_the_autopilot_is_silence_as_before():
    """No heartbeat and no feedback: as before this change (the same test on the previous code
    gives the same texts), the feedback failsafe at feedback_timeout_s and no heartbeat warning;
    the autopilot counts as silent once peer_timeout_s passed without any of its traffic."""
    f = _hovering()
    s = f.session
    ap = s.autopilot
    stop = f.now_s
    seen = []
    t = stop
    while t < stop + 5.0:  # the daemon's clock runs on, nothing arrives from the vehicle
        t += 0.01
        s.poll(t)
        if abs(t - (ap.last_heard_s + s.settings.peer_timeout_s + 0.01)) < 0.005:
            assert ap.silent(t), "silent one timeout after the last traffic"
        if t < ap.last_heard_s + s.settings.peer_timeout_s:
            assert not ap.silent(t)
        for side, data in s.outgoing():
            if side == "gcs":
                seen += [(t, m.text) for m in f.gcs_codec.decode(data) if m.get_type() == "STATUSTEXT"]
    assert [text for _, text in seen] == ["FLYING->FAILSAFE: feedback lost"], seen
    assert seen[0][0] - stop <= s.settings.feedback_timeout_s + 0.011, seen
    assert ap.silent(t) and s.counter_summary().get("autopilot_heartbeat_warnings", 0) == 0
