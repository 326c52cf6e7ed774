"""What the controllers are fed: the noise on each feedback channel, measured in flight (pure).

Per channel (body rates, attitude, NED position, NED velocity) the rms of each sample's residual
against the local quadratic through its neighbours: the third difference
d_k = x_k − 3x_{k−1} + 3x_{k−2} − x_{k−3} of a smooth signal is its jerk × dt³ (negligible at
feedback rates: a 1,700 rad/s³ rate jerk at 250 Hz is 1e-4 rad/s), while independent noise of
standard deviation σ per sample gives E[d²] = (1 + 9 + 9 + 1)·σ² = 20σ². So
σ̂ = σ_d / √20, with σ_d from the median |d| of each batch of samples (all three axes; robust to
a transient such as a rotor failing), its square averaged exponentially over ``memory_s`` (1 s).
The attitude's differences are taken on the body rotation between successive samples
(δ_k = rotation vector of q_{k−1}⁻¹ q_k, no wrap-around at ±180°); its second difference is
the angle's third.

This is the sample-to-sample (white) part of the noise: an estimator's slow drift (an error
correlated over seconds) looks like motion to any single-source method and is not in it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.ma  # noqa: F401  np.median imports it on first use: 12-16 ms inside the first noise batch's tick

#: Σ of the squared third-difference coefficients (1, −3, 3, −1)
THIRD_DIFFERENCE_GAIN = 20.0
#: median of |x| for x ~ N(0, 1)
MEDIAN_ABS_GAUSS = 0.6744897501960817


#: samples gathered before the meter processes them (numpy, once per batch: per sample the
#: meter then costs a list append on the control tick, ~0.2 µs instead of ~4 µs done one by one)
BATCH = 32


class NoiseMeter:
    """The meter's memory (mutable, updated in place). ``initial()`` to start."""

    __slots__ = ("_buf", "_dt", "_tail", "mean_sq", "samples", "seen_s")

    def __init__(self) -> None:
        self._buf: list = []  # samples not yet processed: (rates, q, position, velocity)
        self._dt = 0.0  # their time
        self._tail: list = []  # the last three processed samples (the differences' history)
        #: exponential means of the per-axis variance of the third differences: rate, att, pos, vel
        self.mean_sq = [0.0, 0.0, 0.0, 0.0]
        self.samples = 0  # third differences averaged so far
        self.seen_s = 0.0  # time averaged over (s)


def initial() -> NoiseMeter:
    return NoiseMeter()


def update(m: NoiseMeter, rates, q, position, velocity, dt: float, memory_s: float = 1.0) -> NoiseMeter:
    """One sample (dt s after the last; not > 0: ignored). Updates ``m`` and returns it; the
    estimate moves once per :data:`BATCH` samples."""
    if not dt > 0.0:
        return m
    m._buf.append((rates, q, position, velocity))
    m._dt += dt
    if len(m._buf) >= BATCH:
        _process(m, memory_s)
    return m


def _process(m: NoiseMeter, memory_s: float) -> None:
    rows = m._tail + m._buf
    n_new = len(m._buf)
    batch_s = m._dt
    m._tail = rows[-3:]
    m._buf = []
    m._dt = 0.0
    if len(rows) < 4:
        return
    x = np.array([(*r, *p, *v) for r, _, p, v in rows], dtype=float)  # (n, 9)
    q = np.array([qq for _, qq, _, _ in rows], dtype=float)  # (n, 4)
    d3 = x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]
    # q_prev⁻¹ ⊗ q: the body rotation between samples; 2·(vector part) is its rotation vector
    # to θ³/24 (1e-6 rad at 0.05 rad per sample), smooth, so it cancels in the differences
    pw, px, py, pz = q[:-1].T
    qw, qx, qy, qz = q[1:].T
    sgn = np.where(pw * qw + px * qx + py * qy + pz * qz >= 0.0, 2.0, -2.0)
    delta = np.stack(
        (
            sgn * (pw * qx - px * qw - py * qz + pz * qy),
            sgn * (pw * qy + px * qz - py * qw - pz * qx),
            sgn * (pw * qz - px * qy + py * qx - pz * qw),
        ),
        axis=1,
    )
    d2 = delta[2:] - 2.0 * delta[1:-1] + delta[:-2]
    # robust: the variance from the median |d| (Gaussian: median |d| = 0.6745 σ_d), so a real
    # transient — a rotor failing, a step's jerk, touching the ground — is a few large samples
    # the median ignores, not noise (the observer's filter must not slow down at a fault)
    sq = tuple((float(np.median(np.abs(d))) / MEDIAN_ABS_GAUSS) ** 2 for d in (d3[:, 0:3], d2, d3[:, 3:6], d3[:, 6:9]))
    ms = m.mean_sq
    if m.samples == 0:
        ms[:] = sq
    else:
        k = 1.0 - math.exp(-batch_s / memory_s)  # the per-sample exponential mean over a batch
        for i in range(4):
            ms[i] += (sq[i] - ms[i]) * k
    m.samples += min(n_new, len(d3))
    m.seen_s += batch_s


def rms(m: NoiseMeter) -> tuple[float, float, float, float] | None:
    """Per-axis noise (σ̂): body rates (rad/s), attitude (rad), position (m), velocity (m/s);
    None before any third difference."""
    if m.samples == 0:
        return None
    k = THIRD_DIFFERENCE_GAIN
    ms = m.mean_sq
    return (math.sqrt(ms[0] / k), math.sqrt(ms[1] / k), math.sqrt(ms[2] / k), math.sqrt(ms[3] / k))
