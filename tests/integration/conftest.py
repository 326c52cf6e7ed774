"""Flights shared by the integration tests: one lockstep mission per airframe and plant.

Each flight runs the real daemon (``hexlink run`` subprocess) against the real simulator over
loopback UDP, flying sitl.demo's standard mission; the tests assert on its trace.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl import demo
from sitl.mission import Mission

ROOT = Path(__file__).resolve().parents[2]
AIRFRAMES = {"patent-hex": ROOT / "config" / "patent-hex.toml", "tilted-hex": ROOT / "config" / "tilted-hex.toml"}
#: The issue's mismatch: the plant is 20 % heavier, its rotors 10 % weaker and twice as slow.
MISMATCH = {"mismatch": {"mass_scale": 1.2, "thrust_coeff_scale": 0.9, "motor_time_constant_scale": 2.0}}
#: Lockstep is deterministic in simulated time; a generous wall-clock feedback timeout keeps a
#: busy CI machine from tripping the failsafe mid-flight (the failsafe has its own test).
OVERRIDES = {"failsafe": {"feedback_timeout_s": 2.0}}


class Flight:
    def __init__(self, name: str, mission: Mission):
        self.name = name
        self.t, self.pose, self.sp, self.omega = mission.trace.arrays()
        self.omega_cmd = mission.trace.omega_cmd
        self.metrics = {seg.name: m for seg, m in zip(demo.STEPS, demo.evaluate(self.t, self.pose, self.sp))}
        self.texts = mission.statustexts()
        self.messages = mission.gcs_messages
        self.cfg = mission.cfg
        self.workdir = mission.workdir


def fly(name: str, scenario: dict | None, tmp: Path) -> Flight:
    with Mission(AIRFRAMES[name], overrides=OVERRIDES, scenario=scenario, workdir=tmp) as m:
        demo.script(m)
        m.run_until(demo.END_S)
        m.idle(0.2)
    return Flight(name, m)


@pytest.fixture(scope="session", params=sorted(AIRFRAMES))
def flight(request, tmp_path_factory) -> Flight:
    return fly(request.param, None, tmp_path_factory.mktemp(request.param))


@pytest.fixture(scope="session", params=sorted(AIRFRAMES))
def mismatched_flight(request, tmp_path_factory) -> Flight:
    return fly(request.param, MISMATCH, tmp_path_factory.mktemp(request.param + "-mismatch"))
