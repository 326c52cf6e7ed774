"""Landing seen through an autopilot's estimate (issue 18 §4, issue 21): the daemon declares
"landed" on a vehicle resting on the ground even when the estimate's vertical speed rings after
touchdown, as ArduPilot's EKF does in the chain (tests/e2e/test_ardupilot_chain.py).

Deterministic: the real DaemonSession in process (:class:`sitl.inprocess.InProcessFlight`), the
bundled plant, the feedback degraded only after touchdown by a vertical-speed ring and a height
offset — the estimate's error, the vehicle itself rests. Judged sample by sample (before
flight.REST_FILTER_S), one sample over REST_SPEED_M_S in every second restarted the count and a
0.15 m/s ring at 3 Hz was never declared landed (measured: not within 13 s of touchdown); and
with the estimate more than 25 cm high (the old contact band; ArduPilot's EKF was 25–37 cm off
after touchdown in the chain) neither, however hard the controllers pressed down.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from hexlink.core import flight
from hexlink.link.session import Mode
from sitl.inprocess import from_file

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "patent-hex.toml"
LAND_AT_S = 4.0
END_S = 10.0


def fly_landing(ring_m_s: float, ring_hz: float, height_offset_m: float, error=None) -> dict:
    """Hover at 1.5 m, land at LAND_AT_S; from touchdown on (the true z reaches the ground) the
    fed estimate reads ``height_offset_m`` high and its vertical speed rings with amplitude
    ``ring_m_s`` at ``ring_hz``. ``error(t_s, touchdown_s) -> (dz_m, dvz_m_s)``, when given,
    replaces that with any error of the estimate's z and vertical speed (NED: + reads lower),
    from the start. Returns the touchdown and landed times (simulated s; None when never), the
    true height when the daemon declared it and at the end."""
    f = from_file(CONFIG)
    truth = f.plant.feedback
    out: dict = {"touchdown_s": None, "landed_s": None, "height_at_landed_m": None}

    def estimate():
        fb = truth()
        p, v = fb.position_ned_m, fb.velocity_ned_m_s
        t = f.plant.t_s
        if out["touchdown_s"] is None and t > LAND_AT_S and p[2] > -0.001:
            out["touchdown_s"] = t
        if out["landed_s"] is None and f.session.mode is Mode.IDLE and t > LAND_AT_S:
            out["landed_s"], out["height_at_landed_m"] = t, -p[2]
        if error is not None:
            dz, dvz = error(t, out["touchdown_s"])
        elif out["touchdown_s"] is None:
            return fb
        else:
            k = t - out["touchdown_s"]
            dz, dvz = -height_offset_m, ring_m_s * math.sin(2 * math.pi * ring_hz * k)
        return dataclasses.replace(
            fb, position_ned_m=(p[0], p[1], p[2] + dz), velocity_ned_m_s=(v[0], v[1], v[2] + dvz)
        )

    f.plant.feedback = estimate
    with f:
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -1.5)
        f.goto(LAND_AT_S, 0.0, 0.0, 0.0)
        f.run_until(END_S)
    out["texts"] = f.statustexts()
    out["height_at_end_m"] = -truth().position_ned_m[2]
    return out


@pytest.mark.parametrize(
    "ring_m_s, ring_hz, offset_m",
    [
        (0.0, 3.0, 0.0),  # the exact estimate
        (0.15, 3.0, 0.0),  # a ring 1.5× REST_SPEED_M_S
        (0.25, 2.0, 0.0),  # ArduPilot's largest after-touchdown speed in the chain, as a ring
        (0.15, 3.0, 0.10),  # ringing and 10 cm high (thrust decides)
        (0.0, 3.0, 0.30),  # 30 cm high: ArduPilot's EKF after touchdown (25–37 cm off in the chain)
    ],
)
def test_landing_is_declared_on_a_ringing_estimate(ring_m_s, ring_hz, offset_m):
    r = fly_landing(ring_m_s, ring_hz, offset_m)
    assert r["touchdown_s"] is not None, "the vehicle touched down"
    assert r["landed_s"] is not None, f"never declared landed: {r['texts']}"
    # land_detect_s (1 s) + the filter's settling after the touchdown's own speed; the offset
    # case also waits for the controller to press (thrust < half the weight)
    limit = 2.0 if offset_m == 0.0 else 3.5
    assert r["landed_s"] - r["touchdown_s"] < limit, f"landed {r['landed_s'] - r['touchdown_s']:.2f} s after touchdown"
    # the controllers answer the ringing speed (their D terms), so the vehicle itself hops a
    # little on the ground: declared within the ground band of it
    assert r["height_at_landed_m"] < flight.GROUND_BAND_M, f"declared {100 * r['height_at_landed_m']:.1f} cm up"


def test_rest_speed_passes_a_ring_not_a_descent():
    dt = 1 / 250
    ring, steady = None, None
    ring_max = 0.0
    for k in range(750):  # 3 s
        t = k * dt
        ring = flight.rest_speed(ring, 0.15 * math.sin(2 * math.pi * 3.0 * t), dt)
        steady = flight.rest_speed(steady, 0.15, dt)
        if t > 1.5:  # the start's transient gone (e^-5)
            ring_max = max(ring_max, abs(ring))
    # first order, |H(3 Hz)| = 1/sqrt(1 + (2π·3·0.3)²) = 0.174: 0.026 m/s
    assert ring_max == pytest.approx(0.15 / math.sqrt(1 + (2 * math.pi * 3.0 * flight.REST_FILTER_S) ** 2), rel=0.05)
    assert ring_max < flight.REST_SPEED_M_S
    assert steady == pytest.approx(0.15, rel=1e-6), "a steady 0.15 m/s stays 0.15 m/s: not at rest"
    assert flight.rest_speed(None, 0.4, dt) == 0.4, "starts at the first sample"


def test_landed_judges_the_given_speed():
    sp = flight.Setpoint((0.0, 0.0, 0.0))
    fb = flight.Feedback(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not flight.landed(sp, fb, 0.0), "this sample's 0.3 m/s: moving"
    assert flight.landed(sp, fb, 0.0, vertical_speed_m_s=0.02), "the filtered 0.02 m/s: resting"
    assert not flight.landed(sp, fb, 0.0, vertical_speed_m_s=0.12)


def _low_near_the_ground(t_s: float, touchdown_s: float | None) -> tuple[float, float]:
    """The estimate 33 cm low (reads the vehicle lower than it is) from 0.3 s after the land
    setpoint, as ArduPilot's EKF in the chain: it put a vehicle truly hovering 33 cm up at the ground."""
    return (0.33, 0.0) if LAND_AT_S + 0.3 < t_s else (0.0, 0.0)


def _creeping_back(t_s: float, touchdown_s: float | None) -> tuple[float, float]:
    """From touchdown, the estimate reads 12 cm high and creeps back onto the ground over 4 s,
    its vertical speed 0.12 m/s meanwhile, as ArduPilot's after a touchdown in the chain
    (ticks.csv: −0.12 m back to +0.03 m in 4.4 s, at up to 0.14 m/s, no ring)."""
    if touchdown_s is None:
        return 0.0, 0.0
    k = t_s - touchdown_s
    return (-0.12 * (1.0 - k / 4.0), 0.12) if k < 4.0 else (0.0, 0.0)


def test_landing_goes_on_to_contact_when_the_estimate_reads_low():
    """Landing descends until contact, not until the estimate says "ground": with the estimate
    33 cm low the daemon before flight.landing_setpoint held the vehicle hovering truly 33 cm up
    (its estimate on the ground setpoint, thrust = weight: no contact, never declared)."""
    r = fly_landing(0.0, 0.0, 0.0, error=_low_near_the_ground)
    assert r["landed_s"] is not None, f"never declared landed: {r['texts']}"
    assert r["height_at_landed_m"] < flight.GROUND_BAND_M, f"declared {100 * r['height_at_landed_m']:.1f} cm up"
    assert r["height_at_end_m"] < 0.01, f"ends {100 * r['height_at_end_m']:.1f} cm up"
    # the reference arrives (1.5 m: ~1 s), then 0.33 m at LAND_PUSH_SPEED_M_S, the press and
    # land_detect_s: 1 + 1.1 + ~1 + 1 s
    assert r["landed_s"] - LAND_AT_S < 5.5, f"landed {r['landed_s'] - LAND_AT_S:.2f} s after the land setpoint"


def test_landing_is_declared_while_the_estimate_creeps_back_to_the_ground():
    """A vehicle on the ground pressing down at under half its weight is resting even while the
    estimate still creeps back at over REST_SPEED_M_S (PRESSED_REST_SPEED_M_S)."""
    r = fly_landing(0.0, 0.0, 0.0, error=_creeping_back)
    assert r["landed_s"] is not None, f"never declared landed: {r['texts']}"
    assert r["landed_s"] - r["touchdown_s"] < 3.0, f"landed {r['landed_s'] - r['touchdown_s']:.2f} s after touchdown"
    assert r["height_at_landed_m"] < flight.GROUND_BAND_M


def _sinking_through_the_ground(t_s: float, touchdown_s: float | None) -> tuple[float, float]:
    """From touchdown, the estimate sinks under the ground at 0.3 m/s for 4 s (to 1.2 m), as
    ArduPilot's in the 19:09 chain run (ticks.csv: +0.03 → +0.94 m under the ground in 4 s, at
    the landing push's speed, while the collective stayed at the weight)."""
    if touchdown_s is None:
        return 0.0, 0.0
    k = min(t_s - touchdown_s, 4.0)
    return 0.3 * k, (0.3 if t_s - touchdown_s < 4.0 else 0.0)


def test_landing_is_declared_when_the_estimate_sinks_under_the_ground():
    """Without flight.BELOW_GROUND_M the daemon declared this landing only after the estimate
    stopped sinking (4 s) and the thrust dropped: 4.8 s after touchdown (the chain: 8.9 s after
    the land setpoint, over the mission's 7 s)."""
    r = fly_landing(0.0, 0.0, 0.0, error=_sinking_through_the_ground)
    assert r["landed_s"] is not None, f"never declared landed: {r['texts']}"
    # under the ground by BELOW_GROUND_M after 0.33 s, then land_detect_s (1 s)
    assert r["landed_s"] - r["touchdown_s"] < 2.0, f"landed {r['landed_s'] - r['touchdown_s']:.2f} s after touchdown"
    assert r["height_at_landed_m"] < flight.GROUND_BAND_M


def test_below_the_ground_is_contact_but_not_while_falling():
    sp = flight.Setpoint((0.0, 0.0, 0.0))
    under = flight.Feedback(1.0, (0.0, 0.0, 0.3), (0.0, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert flight.landed(sp, under, 0.0, 1.0, 0.3), "30 cm under the ground, sinking 0.3 m/s, full thrust: contact"
    assert not flight.landed(sp, under, 0.0, 1.0, 0.6), "sinking faster than the pressed bound: falling"
    just = flight.Feedback(1.0, (0.0, 0.0, 0.08), (0.0, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not flight.landed(sp, just, 0.0, 1.0, 0.3), "8 cm under (an estimate's error) and moving: not yet"
    air = flight.Setpoint((0.0, 0.0, -1.0))
    assert not flight.landed(air, under, 0.0, 1.0, 0.0), "a setpoint in the air is never a landing"


def test_landing_setpoint_sinks_only_after_the_reference_arrives():
    sp = flight.Setpoint((1.0, 2.0, 0.0))
    dt = 0.004
    same, push = flight.landing_setpoint(sp, 0.0, -0.5, 0.8, 0.0, dt)
    assert same is sp and push == 0.0, "the reference still descending: the setpoint as given"
    low, push = flight.landing_setpoint(sp, 0.0, 0.0, 0.0, 0.0, dt)
    assert push == pytest.approx(flight.LAND_PUSH_SPEED_M_S * dt)
    assert low.position_ned_m == pytest.approx((1.0, 2.0, push)), "x, y kept; z below the ground (NED +)"
    for _ in range(2000):  # 8 s: sinks on, whatever the reference does, to the bound
        low, push = flight.landing_setpoint(sp, 0.0, 0.3, 0.3, push, dt)
    assert push == flight.LAND_PUSH_MAX_M and low.position_ned_m[2] == pytest.approx(flight.LAND_PUSH_MAX_M)
    air = flight.Setpoint((0.0, 0.0, -1.0))
    assert flight.landing_setpoint(air, 0.0, 0.0, 0.0, push, dt) == (air, 0.0), "a setpoint in the air ends it"


def test_pressing_down_judges_rest_with_the_pressed_bound():
    sp = flight.Setpoint((0.0, 0.0, 0.0))
    high = flight.Feedback(1.0, (0.0, 0.0, -0.2), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not flight.landed(sp, high, 0.0, 1.0, 0.0), "20 cm up at hover thrust: not on the ground"
    assert flight.landed(sp, high, 0.0, 0.3, 0.3), "pressing, 0.3 m/s of estimate creep: contact"
    assert not flight.landed(sp, high, 0.0, 0.3, flight.PRESSED_REST_SPEED_M_S), "pressing and moving: falling"
