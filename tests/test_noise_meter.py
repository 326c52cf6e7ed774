"""The feedback-noise meter (hexlink.core.noise) and its reports (NAMED_VALUE_FLOAT, tick log)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from hexlink.core import noise
from hexlink.core.frames import euler_to_quat
from hexlink.service.ticklog import COLUMNS, TickLogWriter, read_tick_log


def _fly_meter(sig_rate, sig_att, sig_pos, sig_vel, n=2500, dt=0.004, seed=1):
    """A body turning and accelerating smoothly (rates ramping, a sinusoidal position) with white
    noise of the given σ per axis on each channel."""
    rng = random.Random(seed)
    g = rng.gauss
    m = noise.initial()
    for k in range(n):
        t = k * dt
        rates = (0.5 * math.sin(3 * t), 0.2 + 0.3 * t, -0.4 * math.cos(2 * t))
        rates = tuple(r + g(0.0, sig_rate) for r in rates)
        att = (0.2 * math.sin(1.5 * t), 0.1 * math.cos(t), 0.8 * t)  # yaw turns through ±180°
        att = tuple(a + g(0.0, sig_att) for a in att)
        q = euler_to_quat(*att)
        pos = tuple(v + g(0.0, sig_pos) for v in (math.sin(t), 0.5 * t * t, -2.0 + 0.1 * math.sin(4 * t)))
        vel = tuple(v + g(0.0, sig_vel) for v in (math.cos(t), t, 0.4 * math.cos(4 * t)))
        m = noise.update(m, rates, tuple(float(c) for c in q), pos, vel, dt)
    return noise.rms(m)


def test_meter_reads_the_white_noise_on_each_channel():
    # 10 s of samples, 1 s memory: ~250 samples per memory and 4 channels × 3 axes → a few % scatter
    got = _fly_meter(math.radians(1.0), math.radians(0.15), 0.01, 0.02)
    want = (math.radians(1.0), math.radians(0.15), 0.01, 0.02)
    for g, w in zip(got, want):
        assert g == pytest.approx(w, rel=0.12)


def test_meter_sees_no_noise_on_smooth_motion_and_starts_empty():
    got = _fly_meter(0.0, 0.0, 0.0, 0.0)
    assert got[0] < 1e-4 and got[1] < 1e-5 and got[2] < 1e-5 and got[3] < 1e-5
    assert noise.rms(noise.initial()) is None
    m = noise.update(noise.initial(), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0)
    assert m.samples == 0 and noise.rms(m) is None  # no time passed: ignored


def test_tick_log_carries_the_noise_columns(tmp_path):
    i = COLUMNS.index("noise_rate_rad_s")  # the governor's reference_scale follows them (v4)
    assert COLUMNS[i : i + 4] == ("noise_rate_rad_s", "noise_att_rad", "noise_pos_m", "noise_vel_m_s")
    with TickLogWriter(tmp_path / "t.csv") as w:
        w.write(0.0, [0] * 6, [0] * 6, [0] * 6, [0] * 6, [0] * 6, False, [1] * 6, 1.0, (0.01, 0.002, 0.03, 0.04))
        w.write(0.004, [0] * 6, [0] * 6, [0] * 6, [0] * 6, [0] * 6, False, [1] * 6, 1.0)
    log = read_tick_log(tmp_path / "t.csv")
    assert log.columns["noise_pos_m"][0] == pytest.approx(0.03)
    assert math.isnan(log.columns["noise_vel_m_s"][1])


def test_daemon_reports_the_measured_rate_noise_to_the_ground_station():
    # in process, patent-hex, 1°/s of white rate noise and 1 cm of white position noise: the
    # NAMED_VALUE_FLOATs sent while flying say so
    from hexlink.config import ScenarioConfig
    from sitl.inprocess import from_file

    ov = {"sim": {"rate_noise_rad_s": math.radians(1.0), "position_noise_m": 0.01}}
    values: dict[str, list[float]] = {}
    with from_file("config/patent-hex.toml", overrides=ov, scenario=ScenarioConfig()) as f:
        orig = f.on_gcs_message

        def spy(m):
            if m.get_type() == "NAMED_VALUE_FLOAT":
                values.setdefault(m.name, []).append(m.value)
            orig(m)

        f.on_gcs_message = spy
        f.arm(0.5)
        f.goto(1.0, 0.0, 0.0, -2.0)
        f.run_until(6.0)
    assert set(values) >= {"HOVER_THR", "NOISE_RATE", "NOISE_ATT", "NOISE_POS", "NOISE_VEL"}
    assert values["NOISE_RATE"][-1] == pytest.approx(math.radians(1.0), rel=0.15)
    assert values["NOISE_POS"][-1] == pytest.approx(0.01, rel=0.15)
    assert values["NOISE_ATT"][-1] < math.radians(0.01)  # none configured


def test_observer_gain_bounds_the_differentiated_noise_as_derived():
    # simulate the observer's filter on the difference of white rate noise: its σ matches the
    # closed form σ_w/dt·√(2k²/(2 − k)), and the lowered gain keeps it at the bound
    from hexlink.core.control import DOB_NOISE_FRACTION, _observer_gain

    dt, sigma_w, authority = 0.004, math.radians(2.0), 3.76  # patent-hex yaw, harsh rate noise
    k0 = dt / (0.02 + dt)
    k = _observer_gain(k0, sigma_w, dt, authority)
    assert k < 0.5 * k0  # this axis's observer is slowed
    rng = random.Random(3)
    for kk in (k0, k):
        d, prev, acc = 0.0, 0.0, []
        for i in range(200_000):
            w = rng.gauss(0.0, sigma_w)
            d += ((w - prev) / dt - d) * kk
            prev = w
            if i > 1000:
                acc.append(d)
        sd = float(np.std(acc))
        assert sd == pytest.approx(sigma_w / dt * math.sqrt(2 * kk * kk / (2 - kk)), rel=0.03)
    assert sd == pytest.approx(DOB_NOISE_FRACTION * authority, rel=0.03)
    # a strong axis (roll, 72 rad/s²) or no noise: the configured gain
    assert _observer_gain(k0, sigma_w, dt, 72.6) == k0
    assert _observer_gain(k0, 0.0, dt, authority) == k0
    # no noise to speak of (a nominal flight's meter reads ~1e-5 rad/s, even 1e-12): unchanged
    for tiny in (1e-5, 1e-9, 1e-12, 1e-300):
        assert _observer_gain(k0, tiny, dt, authority) == k0, tiny


def test_the_meter_imports_nothing_in_flight():
    """np.median imports numpy.ma on its first call (12-16 ms here, a late tick on the ground
    before arming); hexlink.core.noise imports it with itself."""
    import subprocess
    import sys

    probe = (
        "import sys; import hexlink.core.noise as n; before = set(sys.modules); import numpy as np;"
        "np.median(np.arange(5.0)); print(sorted(set(sys.modules) - before))"
    )
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout
