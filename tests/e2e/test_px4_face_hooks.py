"""The PX4 face's public per-period hook (``Px4Session.period_hooks`` / ``Px4Face.period_hooks``),
which the PX4 chain test's ground station runs on. No PX4 needed: the test plays PX4's side
(HIL_ACTUATOR_CONTROLS frames in, HIL_SENSOR out) on the session and over loopback TCP."""

from __future__ import annotations

import dataclasses
import socket
import time
from pathlib import Path

import pytest

from hexlink.config import load_config
from hexlink.link.codec import dialect
from sitl.px4_face import Px4Face, Px4FaceConfig, Px4Session

CONFIG = Path(__file__).resolve().parents[2] / "config" / "patent-hex.toml"
LOCKSTEP = dataclasses.replace(Px4FaceConfig(), free_run_before_first_actuator=False).without_noise()
ARMED = 129


def _controls(mav, c: float, mode: int = ARMED) -> bytes:
    return dialect.MAVLink_hil_actuator_controls_message(0, [c] * 6 + [0.0] * 10, mode, 0).pack(mav)


def _sensor_times(data: bytes) -> list[int]:
    p = dialect.MAVLink(None)
    return [m.time_usec for m in p.parse_buffer(data) or [] if m.get_type() == "HIL_SENSOR"]


def test_session_hooks_run_once_per_period_on_the_state_the_sensors_report():
    cfg = load_config(CONFIG)
    seen: list[tuple[float, int, float]] = []  # (plant time, plant steps, z)
    late: list[float] = []
    s = Px4Session(cfg, LOCKSTEP, period_hooks=[lambda p: seen.append((p.t_s, p.steps, p.state[2]))])
    times = _sensor_times(s.start())
    assert len(seen) == 1 and seen[0][0] == 0.0, "t = 0 is a period too"
    mav = dialect.MAVLink(None, 1, 1)
    s.period_hooks.append(lambda p: late.append(p.t_s))  # added later: runs from then on
    for _ in range(50):
        times += _sensor_times(s.feed(_controls(mav, 0.9)))  # enough to climb
    assert len(seen) == 51 and len(late) == 50
    # each call saw the state of the period whose HIL_SENSOR followed it
    period_s = 1.0 / cfg.sim.feedback_rate_hz
    assert [round(t * 1e6) + LOCKSTEP.time_offset_us for t, _, _ in seen] == times
    assert all(abs((b[0] - a[0]) - period_s) < 1e-12 for a, b in zip(seen, seen[1:]))
    assert seen[-1][2] < 0.0, "the hook sees the plant move (climbing: z < 0)"
    assert seen[-1][1] == s.plant.steps


def test_a_failing_hook_is_the_callers_error_not_swallowed():
    cfg = load_config(CONFIG)

    def boom(_plant):
        raise RuntimeError("hook failed")

    s = Px4Session(cfg, LOCKSTEP, period_hooks=[boom])
    with pytest.raises(RuntimeError, match="hook failed"):
        s.start()


def test_face_hands_its_hook_list_to_every_session():
    cfg = load_config(CONFIG)
    calls: list[float] = []
    with Px4Face(cfg, "127.0.0.1", 0, face=LOCKSTEP) as face:
        face.period_hooks.append(lambda p: calls.append(p.t_s))
        port = face.local_address[1]
        for n in (1, 2):  # a reconnecting PX4 gets a new session with the same hooks
            with socket.create_connection(("127.0.0.1", port), timeout=5) as px4:
                deadline = time.monotonic() + 5
                while face.stats.connections < n and time.monotonic() < deadline:
                    face.poll_once(0.05)
                assert face.session is not None and face.session.period_hooks is face.period_hooks
                px4.sendall(_controls(dialect.MAVLink(None, 1, 1), 0.0))
                while face.session.periods < 1 and time.monotonic() < deadline:
                    face.poll_once(0.05)
            assert calls[-2:] == [0.0, 1.0 / cfg.sim.feedback_rate_hz], calls
        assert len(face.sessions) == 2 and len(calls) == 4
