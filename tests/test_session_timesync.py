"""The feedback's age over MAVLink TIMESYNC through the daemon's real session (issue 18 § 3).

In process (sitl/inprocess.py): the simulated autopilot answers TIMESYNC as ArduPilot does, at
once (a round trip of 0) on its boot clock, the clock of its time_boot_ms; the daemon's clock is
simulated time, so the feedback's age is exactly the delay the simulator puts on it
(``sim.feedback_delay_periods`` × the 4 ms period at 250 Hz).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from hexlink.config import ScenarioConfig
from hexlink.errors import ConfigError
from hexlink.link.codec import Codec
from hexlink.link.codec import dialect as mav
from hexlink.link.session import VEHICLE
from hexlink.link.timesync import NONE, OK, SKEWED
from sitl.inprocess import from_file

ROOT = Path(__file__).resolve().parent.parent
PATENT = ROOT / "config" / "patent-hex.toml"
TILTED = ROOT / "config" / "tilted-hex.toml"
AGE = re.compile(r"feedback sample age (-?\d+) ms \(measured\)$")


def _flight(path=PATENT, delay_periods=0, control=None, answer=None, scenario=None, until_s=6.0):
    ov = {"sim": {"feedback_delay_periods": delay_periods}, "failsafe": {"feedback_timeout_s": 2.0}}
    if control:
        ov["control"] = control
    f = from_file(path, overrides=ov, scenario=scenario or ScenarioConfig())
    if answer is not None:
        f.vehicle.on_timesync = answer(f)
    f.__enter__()
    f.arm(0.5)
    f.goto(1.0, 0.0, 0.0, -2.0)
    f.run_until(until_s)
    return f


def _ages_ms(texts):
    return [int(m.group(1)) for m in map(AGE.match, texts) if m]


def test_the_measured_age_is_the_simulators_feedback_delay_and_is_reported():
    # 3 periods of 4 ms: each sample arrives 12 ms after its time_boot_ms
    f = _flight(delay_periods=3, control={"feedback_delay_source": "configured"})
    s, texts = f.session, f.statustexts()
    assert s.timesync.state == OK and s.timesync.rate == pytest.approx(1.0, abs=1e-6)
    assert s.timesync.sample_age_s == pytest.approx(0.012, abs=1e-6)
    # beside the rate (the delay queue filling at the start makes the first window 252 Hz)
    rate = next(i for i, t in enumerate(texts) if re.fullmatch(r"feedback \d+ Hz \(asked 250\)", t))
    assert AGE.match(texts[rate + 1]), texts
    assert _ages_ms(texts) and set(_ages_ms(texts)) == {12}, texts
    assert all(len(t) <= 50 for t in texts)
    # not asked to use it: the controller's delay stays the configured one (0)
    assert s.control_params.loop_delay_s == 0.0 and s.measured_delay_s is None
    assert not any("loop delay" in t for t in texts), texts


def test_no_delay_measures_zero():
    f = _flight()
    assert f.session.timesync.sample_age_s == pytest.approx(0.0, abs=1e-6)
    assert set(_ages_ms(f.statustexts())) == {0}, f.statustexts()


def _clock_at(rate):
    """An autopilot answering TIMESYNC on a clock running ``rate`` × simulated time."""

    def make(f):
        def on_timesync(m):
            if m.tc1 != 0:
                return b""
            return f.vehicle.codec.encode(mav.MAVLink_timesync_message(round(rate * f.now_s * 1e9) + 1, m.ts1))

        return on_timesync

    return make


def test_an_autopilot_clock_at_eight_times_ours_is_reported_skewed_not_as_an_age():
    f = _flight(answer=_clock_at(8.0), until_s=20.0)
    s, texts = f.session, f.statustexts()
    assert s.timesync.state == SKEWED and s.timesync.rate == pytest.approx(8.0, rel=1e-3)
    skewed = [t for t in texts if t == "feedback sample age n/a: autopilot clock 8.00x"]
    assert 1 <= len(skewed) <= 2, texts  # when first known (and beside the rate): no repeats
    assert not _ages_ms(texts) and s.timesync.sample_age_s is None, texts


def test_an_autopilot_that_never_answers():
    # nothing measured, no text about it, the configured delay stays (even when "measured" is
    # asked); requests: 10 at 5 Hz, an 11th 0.2 s later finds 10 unanswered, then every 5 s:
    # t0 + (0 … 1.8, 2, 7, 12, 17) before t0 + 20 → 14 requests in 20 s
    control = {"feedback_delay_source": "measured", "feedback_delay_s": 0.008, "actuation_delay_s": 0.004}
    f = _flight(control=control, answer=lambda f: lambda m: b"", until_s=20.0)
    s, texts = f.session, f.statustexts()
    assert s.timesync.state == NONE and s.timesync.sample_age_s is None
    assert s.timesync.requests_sent == 14, s.timesync.requests_sent
    assert s.control_params.loop_delay_s == pytest.approx(0.012, abs=1e-12)
    assert not any("sample age" in t or "TIMESYNC" in t for t in texts), texts
    assert "feedback loop delay 12 ms (configured)" in texts, texts


def _vehicle_frames(session, mid):
    return [
        m
        for side, data in session.outgoing()
        if side == VEHICLE
        for m in Codec(1, 1).decode(data)
        if m.get_msgId() == mid
    ]


def test_the_daemon_answers_the_autopilots_own_request():
    f = _flight(until_s=1.0)
    s = f.session
    s.outgoing()
    now = f.now_s
    s.receive_bytes(VEHICLE, Codec(1, 1).encode(mav.MAVLink_timesync_message(0, 777)), now)
    (reply,) = _vehicle_frames(s, mav.MAVLINK_MSG_ID_TIMESYNC)
    assert (reply.tc1, reply.ts1) == (round(now * 1e9), 777)  # our time in ns, theirs echoed
    # another component of the vehicle, another system: not answered (not the autopilot)
    foreign = s.counters.foreign_source
    s.receive_bytes(VEHICLE, Codec(1, 100).encode(mav.MAVLink_timesync_message(0, 778)), now)
    s.receive_bytes(VEHICLE, Codec(2, 1).encode(mav.MAVLink_timesync_message(0, 779)), now)
    assert _vehicle_frames(s, mav.MAVLINK_MSG_ID_TIMESYNC) == []
    assert s.counters.foreign_source == foreign + 1


def test_malformed_timesync_answers_never_crash_nor_give_a_nan_age():
    f = _flight(delay_periods=3, until_s=4.0)
    s = f.session
    assert s.timesync.state == OK
    codec = Codec(1, 1)
    # answers to no request, negative and zero-length times, a far future, NaN and ±inf fields
    bad = [(5_000_000_000, 12345), (-1, 1), (2**63 - 1, 2**63 - 1), (-(2**63), 0)]
    for tc1, ts1 in bad:
        s.receive_bytes(VEHICLE, codec.encode(mav.MAVLink_timesync_message(tc1, ts1)), f.now_s)
    for value in (math.nan, math.inf, -math.inf):
        for field in ("tc1", "ts1"):
            (m,) = codec.decode(codec.encode(mav.MAVLink_timesync_message(1, 1)))
            setattr(m, field, value)
            s.handle(VEHICLE, m, f.now_s)
    # a pending request answered with a negative time: rejected, not taken
    req = s.timesync.due(math.inf)  # not due (an infinite clock): nothing
    assert req is None
    s.timesync._next_s = -math.inf
    req = s.timesync.due(f.now_s)
    s.handle(VEHICLE, codec.decode(codec.encode(mav.MAVLink_timesync_message(-5, req.ts1)))[0], f.now_s)
    assert s.timesync.rejected >= 1
    f.run_until(12.0)
    assert s.timesync.state == OK and s.timesync.sample_age_s == pytest.approx(0.012, abs=1e-6)
    texts = f.statustexts()
    assert not any("nan" in t.lower() or "inf" in t.lower() for t in texts), texts
    assert set(_ages_ms(texts)) == {12}, texts


def test_an_autopilot_reboot_learns_its_clock_again():
    f = _flight(delay_periods=3, scenario=ScenarioConfig(autopilot_reboot_at_s=6.0), until_s=12.0)
    ts = f.session.timesync
    assert f.vehicle.autopilot.reboots == 1
    # the new boot clock starts at 0 at t = 6 s: the autopilot's time at 12 s is 6 s
    assert ts.state == OK and ts.to_autopilot_s(f.now_s) == pytest.approx(f.now_s - 6.0, abs=0.002)
    assert ts.sample_age_s == pytest.approx(0.012, abs=1e-6)


def test_the_measured_age_replaces_the_configured_feedback_delay_when_asked():
    control = {"feedback_delay_source": "measured", "feedback_delay_s": 0.0, "actuation_delay_s": 0.004}
    f = _flight(path=TILTED, delay_periods=3, control=control)
    s, texts = f.session, f.statustexts()
    # 12 ms measured + 4 ms configured actuation
    assert s.measured_delay_s == pytest.approx(0.012, abs=1e-6)
    assert s.control_params.loop_delay_s == pytest.approx(0.016, abs=1e-6)
    assert texts.count("feedback loop delay 16 ms (age measured)") == 1, texts


@pytest.mark.parametrize(("configured_s", "used_s"), [(0.0, 0.012), (0.008, 0.012), (0.020, 0.020)])
def test_larger_uses_the_larger_of_the_measured_and_the_configured_age(configured_s, used_s):
    # "larger": 12 ms measured; a configured 20 ms is kept (a stamp can only make a sample look
    # younger than it is), a configured 0 or 8 ms gives way to the 12 measured
    control = {"feedback_delay_source": "larger", "feedback_delay_s": configured_s, "actuation_delay_s": 0.004}
    f = _flight(path=TILTED, delay_periods=3, control=control)
    s = f.session
    assert s.timesync.sample_age_s == pytest.approx(0.012, abs=1e-6)
    assert s.control_params.loop_delay_s == pytest.approx(used_s + 0.004, abs=1e-6)
    assert f"feedback loop delay {round(1000 * (used_s + 0.004))} ms (age measured)" in f.statustexts()


def test_a_measured_delay_goes_back_to_the_configured_one_when_the_clock_is_lost():
    control = {"feedback_delay_source": "measured", "feedback_delay_s": 0.002, "actuation_delay_s": 0.004}
    f = _flight(delay_periods=3, control=control, scenario=ScenarioConfig(autopilot_reboot_at_s=5.0), until_s=4.9)
    s = f.session
    assert s.control_params.loop_delay_s == pytest.approx(0.016, abs=1e-6)
    f.run_until(5.1)  # the reboot: time_boot_ms back to 0, the clock unknown again
    assert s.measured_delay_s is None and s.control_params.loop_delay_s == pytest.approx(0.006, abs=1e-12)
    assert "feedback loop delay 6 ms (configured)" in f.statustexts(), f.statustexts()


def test_the_measured_delay_compensates_like_the_configured_one():
    # as tests/test_delay_compensation.py with the delay told (12 ms): measured instead, the
    # motor-lag fit reads τ = 30 ms, not the delay, and the roll/pitch steps stay nominal
    from hexlink.core.frames import DOF_INDEX
    from hexlink.core.metrics import step_metrics
    from sitl.demo import STEPS, script

    ov = {
        "failsafe": {"feedback_timeout_s": 2.0},
        "sim": {"feedback_delay_periods": 3},
        "control": {"feedback_delay_source": "measured"},
    }
    with from_file(TILTED, overrides=ov, scenario=ScenarioConfig()) as f:
        script(f)
        f.run_until(39.0)
    assert f.session.measured_delay_s == pytest.approx(0.012, abs=1e-6)
    assert f.session.flight.ctrl.observer.tau_s == pytest.approx(0.03, rel=0.05)
    t, pose, sp, _ = f.trace.arrays()
    for seg in STEPS:
        if seg.dof in ("roll", "pitch"):
            sel = (t >= seg.t_start) & (t < seg.t_end)
            m = step_metrics(t[sel], pose[sel], sp[sel], DOF_INDEX[seg.dof], seg.t_start, seg.start_value)
            assert m.overshoot < 0.03, seg.dof


def test_feedback_delay_source_is_validated():
    import tomllib

    from hexlink.config import config_from_dict

    raw = tomllib.loads(PATENT.read_text("utf-8"))
    raw.setdefault("control", {})["feedback_delay_source"] = "sometimes"
    with pytest.raises(ConfigError, match="feedback_delay_source"):
        config_from_dict(raw, str(PATENT))


def test_a_changed_age_is_reported_again_once_rate_limited():
    f = _flight(until_s=12.0)
    assert set(_ages_ms(f.statustexts())) == {0}
    f._delay_periods = 5  # from now on every sample arrives 5 × 4 = 20 ms late
    f.run_until(45.0)
    ages = _ages_ms(f.statustexts())
    assert ages.count(20) == 1 and set(ages) == {0, 20}, f.statustexts()
    assert f.session.timesync.sample_age_s == pytest.approx(0.020, abs=1e-6)


class _Backend:
    """A vehicle back end (as PX4 over DDS) that measures its own sample age."""

    sample_age_s = 0.0042

    def command(self, t_ms, controls, armed):
        pass

    def arm(self, arm):
        pass


@pytest.mark.parametrize("age, expected", [(0.0042, "feedback sample age 4 ms (measured)"), (math.nan, None)])
def test_a_back_end_s_own_sample_age_is_reported_beside_the_rate_and_no_timesync_is_sent(age, expected):
    from hexlink.config import load_config
    from hexlink.config.build import control_params, decoupler
    from hexlink.link.session import DaemonSession, settings_from_config

    cfg = load_config(PATENT)
    backend = _Backend()
    backend.sample_age_s = age
    s = DaemonSession(settings_from_config(cfg), decoupler(cfg), control_params(cfg), vehicle_backend=backend)
    frames = []
    for k in range(700):  # 2.8 s of feedback at 250 Hz: one rate report after 2 s
        now = k * 0.004
        if k % 250 == 0:
            s.autopilot_state(now, armed=False)
        s.feedback_sample(k * 4 + 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), now)
        s.poll(now)
        frames += s.outgoing()
    gcs = Codec(255, 190)
    texts = [m.text for side, data in frames if side == "gcs" for m in gcs.decode(data) if m.get_type() == "STATUSTEXT"]
    assert "feedback 250 Hz (asked 250)" in texts, texts
    assert [t for t in texts if "sample age" in t] == ([expected] if expected else []), texts
    vehicle = [m for side, data in frames if side == VEHICLE for m in Codec(1, 1).decode(data)]
    assert vehicle and not [m for m in vehicle if m.get_msgId() == mav.MAVLINK_MSG_ID_TIMESYNC]
    assert s.timesync.requests_sent == 0
