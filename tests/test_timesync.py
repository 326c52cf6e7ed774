"""MAVLink TIMESYNC (hexlink/link/timesync.py, issue 18 § 3): the autopilot's clock mapped onto
the daemon's, and the feedback's age on it. Every expected number is worked out by hand in the
comments, not taken from the code."""

from __future__ import annotations

import math

import pytest

from hexlink.link import timesync as tsmod
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.timesync import MEASURING, NONE, OK, SKEWED, TimeSync


def _ask(ts: TimeSync, now_s: float) -> int:
    """Send the due request at ``now_s`` (it must be due); returns its ts1."""
    req = ts.due(now_s)
    assert req is not None, f"a request is due at {now_s}"
    assert req.tc1 == 0
    return req.ts1


def _sync(ts, clock, times, rtt=0.0, up=None):
    """One request at each daemon time of ``times``, answered after ``rtt`` with tc1 = the
    autopilot's ``clock`` (daemon s → autopilot s) at the request's arrival, ``up`` s after it
    was sent (rtt/2 when None: a symmetric path)."""
    up = rtt / 2 if up is None else up
    for t in times:
        ts._next_s = -math.inf  # the schedule is tested on its own
        ts1 = _ask(ts, t)
        assert ts.on_answer(round(clock(t + up) * 1e9), ts1, t + rtt)


def test_the_request_carries_our_time_and_encodes_as_message_111():
    ts = TimeSync()
    req = ts.due(10.0)
    assert (req.tc1, req.ts1) == (0, 10_000_000_000)  # 10 s in ns
    assert req.get_msgId() == 111 == mav.MAVLINK_MSG_ID_TIMESYNC
    (back,) = Codec(1, 191).decode(Codec(1, 191).encode(req))
    assert (back.tc1, back.ts1) == (0, 10_000_000_000)


def test_offset_and_round_trip_of_one_answer():
    # sent at 10.000 s, answered at 10.010 s with tc1 = 50.004 s of the autopilot:
    # round trip 10 ms; offset = 50.004 − (10.000 + 10.010)/2 = 50.004 − 10.005 = 39.999 s
    ts = TimeSync()
    ts1 = _ask(ts, 10.0)
    assert ts.on_answer(50_004_000_000, ts1, 10.010)
    assert ts.round_trip_s == pytest.approx(0.010, abs=1e-12)
    assert ts.to_autopilot_s(10.010) == pytest.approx(10.010 + 39.999, abs=1e-9)
    assert ts.state == MEASURING and ts.rate is None  # one sample: no rate, no age yet
    assert ts.age_of(50_000, 10.020) is None and ts.sample_age_s is None


def test_a_known_offset_gives_the_sample_age():
    # the autopilot's clock = the daemon's + 40 s exactly; 5 samples over 2 s, 2 ms round trips
    ts = TimeSync()
    _sync(ts, lambda t: t + 40.0, [10.0 + 0.5 * k for k in range(5)], rtt=0.002)
    assert ts.state == OK and ts.valid
    assert ts.rate == pytest.approx(1.0, abs=1e-9)
    # a sample stamped time_boot_ms 100 000 (autopilot 100.000 s = daemon 60.000 s) arriving at
    # daemon 60.005 s is 5 ms old
    assert ts.age_of(100_000, 60.005) == pytest.approx(0.005, abs=1e-9)
    for k in range(4):  # ages 5, 5, 5, 5 ms: the median 5 ms
        ts.feedback(100_000 + k, 60.005 + k / 1000)
    assert ts.sample_age_s == pytest.approx(0.005, abs=1e-9)


def test_the_median_of_the_ages():
    ts = TimeSync()
    _sync(ts, lambda t: t + 40.0, [0.0, 0.5, 1.0, 1.5, 2.0])
    # stamps of autopilot 50.000 s (daemon 10.000 s) arriving 1, 2, 3 and 100 ms later:
    # median of (1, 2, 3, 100) ms = (2 + 3)/2 = 2.5 ms; the one late sample does not move it far
    for late in (0.001, 0.002, 0.003, 0.100):
        ts.feedback(50_000, 10.0 + late)
    assert ts.sample_age_s == pytest.approx(0.0025, abs=1e-9)
    ts.feedback(50_000, 10.004)  # five: (1, 2, 3, 4, 100) ms → the middle one, 3 ms
    assert ts.sample_age_s == pytest.approx(0.003, abs=1e-9)


def test_long_round_trips_are_left_out_of_the_fit():
    # true offset 40 s, rate 1. Short trips: 2 ms, the request arrives 1 ms after it was sent →
    # offset = (s + 0.001 + 40) − (s + 0.001) = 40 s. Long trips: 100 ms, arriving 99 ms after
    # sending (all the delay on the way back) → offset 40 + 0.099 − 0.050 = 40.049 s. Averaged
    # in they would pull the offset up to tens of ms; the envelope keeps the 2 ms ones only.
    ts = TimeSync()
    clock = lambda t: t + 40.0  # noqa: E731
    for k in range(12):
        t = 100.0 + 0.5 * k
        if k % 3 == 0:
            _sync(ts, clock, [t], rtt=0.002, up=0.001)
        else:
            _sync(ts, clock, [t], rtt=0.100, up=0.099)
    assert ts.state == OK
    assert ts.to_autopilot_s(200.0) == pytest.approx(240.0, abs=1e-6)
    assert ts.round_trip_s == pytest.approx(0.002, abs=1e-9)
    # beyond MAX_ROUND_TRIP_S (0.5 s) an answer is dropped whole
    rejected = ts.rejected
    ts1 = _ask(ts, 300.0)
    assert not ts.on_answer(round(340.3 * 1e9), ts1, 300.6)
    assert ts.rejected == rejected + 1
    assert ts.to_autopilot_s(200.0) == pytest.approx(240.0, abs=1e-6)


@pytest.mark.parametrize("rate", [8.0, 0.9, 1.06])
def test_a_clock_at_another_rate_is_skewed_and_gives_no_age(rate):
    # autopilot time = rate × daemon time (lockstep SITL many times faster, a loaded SITL slower):
    # 11 samples over 2 s, no delay → the fitted rate is exactly `rate`; beyond ±5 %: no age
    ts = TimeSync()
    _sync(ts, lambda t: rate * t, [1.0 + 0.2 * k for k in range(11)])
    assert ts.rate == pytest.approx(rate, rel=1e-9)
    assert ts.state == SKEWED and not ts.valid
    ts.feedback(round(rate * 3000), 3.0)
    assert ts.age_of(round(rate * 3000), 3.0) is None and ts.sample_age_s is None


def test_a_clock_slightly_off_rate_is_measured_with_its_rate():
    # autopilot = 1.02 × daemon + 5 s (2 % fast, inside ±5 %): a sample stamped at daemon 50 s
    # (autopilot 1.02 × 50 + 5 = 56.000 s) arriving at 50.010 s is 10 ms old on the daemon's
    # clock (the autopilot's clock moved 10.2 ms meanwhile; divided by the rate 1.02: 10 ms)
    ts = TimeSync()
    _sync(ts, lambda t: 1.02 * t + 5.0, [0.2 * k for k in range(11)])
    assert ts.state == OK and ts.rate == pytest.approx(1.02, rel=1e-9)
    assert ts.age_of(56_000, 50.010) == pytest.approx(0.010, abs=1e-6)


def test_the_rate_is_not_judged_before_two_seconds_of_samples():
    # 10 samples 0.2 s apart span 1.8 s: still measuring (MIN_SPAN_S = 2 s), even at 8×
    ts = TimeSync()
    _sync(ts, lambda t: 8.0 * t, [1.0 + 0.2 * k for k in range(10)])
    assert ts.state == MEASURING and ts.rate is None


def test_a_jump_of_the_autopilots_clock_starts_again():
    # synced at offset 40 s, then the autopilot reboots at daemon 20 s: its clock = daemon − 20 s
    ts = TimeSync()
    _sync(ts, lambda t: t + 40.0, [0.5 * k for k in range(10)])
    assert ts.state == OK
    _sync(ts, lambda t: t - 20.0, [20.5])
    assert ts.jumps == 1 and ts.state == MEASURING  # one sample of the new clock
    assert ts.to_autopilot_s(21.0) == pytest.approx(1.0, abs=1e-9)
    _sync(ts, lambda t: t - 20.0, [21.0, 21.5, 22.0, 22.5])
    assert ts.state == OK and ts.age_of(2_000, 22.003) == pytest.approx(0.003, abs=1e-9)


def test_answers_that_are_not_to_our_requests_are_ignored():
    ts = TimeSync()
    ts1 = _ask(ts, 1.0)
    assert not ts.on_answer(5_000_000_000, ts1 + 1, 1.001)  # someone else's request
    assert ts.on_answer(5_000_000_000, ts1, 1.002)
    assert not ts.on_answer(5_000_000_000, ts1, 1.003)  # the same answer again (a second link)
    assert ts.answers == 1 and ts.rejected == 0
    # only the last PENDING (8) requests are remembered: of 9 sent 10 ms apart, the first is
    # forgotten (its answer 100 ms later would have been a good one)
    sent = []
    for k in range(tsmod.PENDING + 1):
        ts._next_s = -math.inf
        sent.append(_ask(ts, 2.0 + 0.01 * k))
    assert not ts.on_answer(7_000_000_000, sent[0], 2.1)
    assert ts.answers == 1 and ts.rejected == 0  # ignored, not rejected
    assert ts.on_answer(7_000_000_000, sent[1], 2.1) and ts.on_answer(7_000_000_000, sent[-1], 2.1)


@pytest.mark.parametrize(
    "tc1, answered_at",
    [
        (-5_000_000_000, 1.002),  # a negative autopilot time
        (5_000_000_000, 0.999),  # answered before it was asked (the daemon's clock went back)
        (5_000_000_000, math.nan),
        (5_000_000_000, math.inf),
    ],
)
def test_malformed_answers_are_rejected_without_a_sample(tc1, answered_at):
    ts = TimeSync()
    ts1 = _ask(ts, 1.0)
    assert not ts.on_answer(tc1, ts1, answered_at)
    assert ts.rejected == 1 and ts.answers == 0 and ts.state == NONE
    assert ts.to_autopilot_s(1.0) is None


def test_nan_and_huge_feedback_stamps_give_no_nan_age():
    ts = TimeSync()
    _sync(ts, lambda t: t + 40.0, [0.5 * k for k in range(5)])
    assert ts.state == OK
    for stamp in (math.nan, math.inf, -math.inf):
        assert ts.age_of(stamp, 10.0) is None
        ts.feedback(stamp, 10.0)
    assert ts.sample_age_s is None  # nothing counted
    ts.feedback(49_990, 10.0)  # autopilot 49.990 s = daemon 9.990 s, at 10.000 s: 10 ms
    assert ts.sample_age_s == pytest.approx(0.010, abs=1e-9)
    assert ts.due(math.nan) is None and ts.due(math.inf) is None


def test_time_boot_ms_wrapping_at_32_bits():
    # the autopilot up 2^32 ms + 5 ms (49.7 days): time_boot_ms wrapped to 5. A sample stamped 5
    # when the autopilot's time is 2^32 + 12 ms is 7 ms old, not −49.7 days
    up_s = (2**32 + 12) / 1000.0
    ts = TimeSync()
    _sync(ts, lambda t: t + up_s - 100.0, [98.0 + 0.5 * k for k in range(5)])
    assert ts.age_of(5, 100.0) == pytest.approx(0.007, abs=1e-6)
    # and one stamped just before the wrap: 2^32 − 3 ms, at 2^32 + 12 ms → 15 ms
    assert ts.age_of(2**32 - 3, 100.0) == pytest.approx(0.015, abs=1e-6)


def test_our_answer_to_the_autopilots_request():
    req = mav.MAVLink_timesync_message(0, 123_456)
    a = TimeSync.answer(req, 2.5)
    assert (a.tc1, a.ts1) == (2_500_000_000, 123_456)  # our time in ns, theirs echoed
    assert TimeSync.answer(req, 0.0).tc1 == 1  # never 0: that would be a request
    assert TimeSync.answer(mav.MAVLink_timesync_message(7, 123_456), 2.5) is None  # an answer
    assert TimeSync.answer(req, math.nan) is None


def test_the_request_schedule_fast_then_slow_then_backed_off_when_nobody_answers():
    # 10 requests 0.2 s apart (0 … 1.8 s); the 11th at 2.0 s finds 10 unanswered: from then on
    # every 5 s (7, 12, … 57 s) → in 60 s 10 + 1 + 11 = 22 requests
    ts = TimeSync()
    sent = [k / 100 for k in range(6001) if ts.due(k / 100) is not None]
    assert sent[:11] == pytest.approx([0.2 * k for k in range(11)])
    assert sent[11:] == pytest.approx([7.0 + 5.0 * k for k in range(11)])
    # answered: back to 1 s
    ts = TimeSync()
    times = []
    for k in range(601):
        t = k / 100
        req = ts.due(t)
        if req is not None:
            times.append(t)
            ts.on_answer(round((t + 40.0) * 1e9), req.ts1, t)
    assert times[:10] == pytest.approx([0.2 * k for k in range(10)])
    assert times[10:] == pytest.approx([2.0, 3.0, 4.0, 5.0, 6.0])
