"""What the controllers are fed: the noise on each feedback channel, measured in flight (pure).

Per channel (body rates, attitude, NED position, NED velocity) the rms of each sample's residual
against the local quadratic through its neighbours: the third difference
d_k = x_k − 3x_{k−1} + 3x_{k−2} − x_{k−3} of a smooth signal is its jerk × dt³ (negligible at
feedback rates: a 1,700 rad/s³ rate jerk at 250 Hz is 1e-4 rad/s), while independent noise of
standard deviation σ per sample gives E[d²] = (1 + 9 + 9 + 1)·σ² = 20σ². So
σ̂ = √(mean d² / 20), the mean an exponential average over ``memory_s`` (1 s), per axis rms over
the three axes. The attitude's differences are taken on the body rotation between successive
samples (δ_k = rotation vector of q_{k−1}⁻¹ q_k, no wrap-around at ±180°); its second
difference is the angle's third.

This is the sample-to-sample (white) part of the noise: an estimator's slow drift (an error
correlated over seconds) looks like motion to any single-source method and is not in it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

#: Σ of the squared third-difference coefficients (1, −3, 3, −1)
THIRD_DIFFERENCE_GAIN = 20.0


class NoiseMeter(NamedTuple):
    """The meter's memory; ``initial()`` to start."""

    #: last three samples of rates, position, velocity (9 floats each), newest last
    history: tuple = ()
    q: tuple[float, float, float, float] | None = None  # last attitude
    deltas: tuple = ()  # last two body rotations between samples (3 floats each), newest last
    #: exponential means of the squared third differences, summed over the axes: rate, att, pos, vel
    mean_sq: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    samples: int = 0  # third differences averaged so far
    seen_s: float = 0.0  # time averaged over (s)


def initial() -> NoiseMeter:
    return NoiseMeter()


def update(m: NoiseMeter, rates, q, position, velocity, dt: float, memory_s: float = 1.0) -> NoiseMeter:
    """One sample (dt s after the last; not > 0: ignored)."""
    if not dt > 0.0:
        return m
    x = (*rates, *position, *velocity)
    qw, qx, qy, qz = q
    delta = None
    if m.q is not None:
        # q_prev⁻¹ ⊗ q: the body rotation since the last sample, as a small rotation vector
        pw, px, py, pz = m.q
        ew = pw * qw + px * qx + py * qy + pz * qz
        ex = pw * qx - px * qw - py * qz + pz * qy
        ey = pw * qy + px * qz - py * qw - pz * qx
        ez = pw * qz - px * qy + py * qx - pz * qw
        if ew < 0.0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        s = math.sqrt(ex * ex + ey * ey + ez * ez)
        k = 2.0 * math.atan2(s, ew) / s if s > 1e-12 else 2.0
        delta = (ex * k, ey * k, ez * k)
    hist, deltas = m.history, m.deltas
    mean_sq, samples, seen = m.mean_sq, m.samples, m.seen_s
    if len(hist) == 3 and len(deltas) == 2 and delta is not None:
        a, b, c = hist
        sq = [0.0, 0.0, 0.0, 0.0]
        for i in range(9):
            d = x[i] - 3.0 * c[i] + 3.0 * b[i] - a[i]
            sq[0 if i < 3 else (2 if i < 6 else 3)] += d * d
        d0, d1 = deltas
        for i in range(3):
            d = delta[i] - 2.0 * d1[i] + d0[i]
            sq[1] += d * d
        if samples == 0:
            mean_sq = tuple(sq)
        else:
            k = dt / memory_s if dt < memory_s else 1.0
            mean_sq = tuple(o + (n - o) * k for o, n in zip(mean_sq, sq))
        samples += 1
        seen += dt
    hist = (*hist[-2:], x)
    if delta is not None:
        deltas = (*deltas[-1:], delta)
    return NoiseMeter(hist, (qw, qx, qy, qz), deltas, mean_sq, samples, seen)


def rms(m: NoiseMeter) -> tuple[float, float, float, float] | None:
    """Per-axis noise (σ̂): body rates (rad/s), attitude (rad), position (m), velocity (m/s);
    None before any third difference."""
    if m.samples == 0:
        return None
    k = 3.0 * THIRD_DIFFERENCE_GAIN
    return tuple(math.sqrt(v / k) for v in m.mean_sq)
