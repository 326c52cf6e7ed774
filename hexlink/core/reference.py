"""Time-optimal, jerk-limited setpoint references, one axis at a time (pure floats, no clocks).

Each DOF's reference (position p, velocity v, acceleration a) follows its setpoint with a
third-order, jerk-limited profile that is **replanned every tick** from the current state:

- Limits per axis (:class:`AxisLimits`): acceleration toward + (``accel_pos``) and toward −
  (``accel_neg``) separately (a tilted-rotor airframe pushes harder one way than the other),
  a jerk limit (so the motors, a first-order lag, can follow the acceleration ramp) and an
  optional velocity limit. Units: m, m/s, m/s², m/s³ for translation; rad … rad/s³ for rotation.
- The tick picks the **largest jerk** j_k in [−J, +J] (also keeping a inside its limits) such
  that, from the state one tick later, the vehicle can still brake to rest *at or before* the
  target with the fastest jerk-limited stop (:func:`stop_displacement`), and that stop never
  needs more than the velocity limit. Greedy maximal jerk under that invariant is the
  bang–bang (jerk ±J, acceleration held at its limit in between) minimum-time rest-to-rest
  motion; the invariant means no overshoot by construction.
- Discrete time: when neither ±J is right (the switching instant falls inside the tick), the
  jerk that lands the next state on the braking curve is found by a few regula-falsi steps on
  a monotone function, keeping the feasible side. So the reference does not chatter between
  ±J on the switching curve, and it arrives at rest within one tick's resolution, where it
  snaps exactly onto the target (a jump below J·dt³ in position). The braking plan is
  continuous-time; when an acceleration ramp (a/J) is shorter than about two ticks the
  discrete stop can pass the target by a fraction of a millimetre per metre (the derived
  limits ramp over several motor time constants, far longer than a tick).

Why this and not a discrete-time second-order time-optimal filter with the acceleration rate
limited afterwards: that filter plans with infinite jerk, so limiting the jerk afterwards
breaks its braking guarantee (overshoot). Planning the stop with the jerk limit included is
the idea of online jerk-limited trajectory generation (Kröger & Wahl, "Online trajectory
generation: basic concepts for instantaneous reactions to unforeseen events", IEEE T-RO 2010;
Haschke, Weitnauer & Ritter, "On-line planning of time-optimal, jerk-limited trajectories",
IROS 2008); this module implements only the rest-target case those papers start from, written
from the kinematics here (no code taken from them).

:func:`min_time_profile` gives the analytic minimum-time rest-to-rest profile under the same
limits (closed-form phase durations), independent of the tick law: the demo prints its times
beside the measured ones and the tests compare the tick law against it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

#: Regula-falsi iterations for the landing jerk (each halves the bracket at least; 1e-3 J is plenty).
_ITERATIONS = 6


class AxisLimits(NamedTuple):
    """One axis's reference limits (all > 0; ``velocity`` may be ``math.inf``)."""

    accel_pos: float  # largest acceleration toward + (m/s² or rad/s²)
    accel_neg: float  # largest acceleration toward − (magnitude)
    jerk: float  # m/s³ or rad/s³
    velocity: float  # m/s or rad/s


def _brake(v: float, a: float, a_brake: float, j: float) -> float:
    """Displacement of the fastest stop of a motion with v + a|a|/(2j) ≥ 0: jerk −j down to
    −A, hold −A, jerk +j back to 0 exactly when v reaches 0 (A ≤ a_brake)."""
    s = j * v + 0.5 * a * a
    A = math.sqrt(s) if s > 0.0 else 0.0
    A = min(A, a_brake)
    A = max(A, -a)  # already braking harder than the limit (limits lowered live): keep that
    t1 = (a + A) / j
    d = v * t1 + 0.5 * a * t1 * t1 - j * t1 * t1 * t1 / 6.0
    v1 = v + (a * a - A * A) / (2.0 * j)
    if A > 0.0:
        t2 = (v1 - A * A / (2.0 * j)) / A
        if t2 > 0.0:
            d += v1 * t2 - 0.5 * A * t2 * t2
            v1 -= A * t2
    t3 = A / j
    return d + v1 * t3 - 0.5 * A * t3 * t3 + j * t3 * t3 * t3 / 6.0


def _margin(
    jk: float, e: float, v: float, a: float, dt: float, dt2: float, dt3: float, up: float, dn: float, J: float
) -> float:
    """Distance left (≥ 0: no overshoot) after one tick with jerk jk from (e, v, a), target
    ahead, and the fastest stop from there (dt2 = dt²/2, dt3 = dt³/6)."""
    a1 = a + jk * dt
    v1 = v + a * dt + jk * dt2
    e1 = e - (v * dt + a * dt2 + jk * dt3)
    if v1 + a1 * abs(a1) / (2.0 * J) >= 0.0:
        return e1 - _brake(v1, a1, dn, J)
    return e1 + _brake(-v1, -a1, up, J)


def stop_displacement(v: float, a: float, accel_pos: float, accel_neg: float, jerk: float) -> float:
    """Signed displacement (m or rad) of the fastest jerk-limited stop from (v, a) to rest.

    A motion toward + is braked with at most ``accel_neg``, one toward − with ``accel_pos``.
    """
    if v + a * abs(a) / (2.0 * jerk) >= 0.0:
        return _brake(v, a, accel_neg, jerk)
    return -_brake(-v, -a, accel_pos, jerk)


def reference_step(
    p: float, v: float, a: float, target: float, dt: float, lim: AxisLimits, wrap: bool = False, coast: bool = False
) -> tuple[float, float, float, float]:
    """One tick of the reference toward ``target``; returns (p, v, a, jerk) after ``dt`` (s).

    ``wrap``: the axis is an angle in (−π, π] (yaw) and takes the short way round.
    ``coast``: the vehicle cannot follow right now (its channel saturates): the reference may
    not speed up toward the target (acceleration toward it brought to ≤ 0 at the jerk limit);
    braking is untouched, so the no-overshoot guarantee holds.
    ``dt`` not > 0: the state comes back unchanged (jerk 0).
    """
    if not dt > 0.0:  # no time passed (the same sample again, NaN): nothing moves
        return p, v, a, 0.0
    e = target - p
    if wrap:
        e = (e + math.pi) % (2.0 * math.pi) - math.pi
    if e == 0.0 and v == 0.0 and a == 0.0:  # at rest on the target: the common case, cheap
        return p, v, a, 0.0
    J = lim.jerk
    jdt = J * dt
    if abs(a) <= jdt and abs(v) <= jdt * dt and abs(e) <= jdt * dt * dt:
        return target, 0.0, 0.0, -a / dt  # within one tick's resolution of rest on target
    # work in the frame where the target lies ahead (σ = +1) ...
    s_here = stop_displacement(v, a, lim.accel_pos, lim.accel_neg, J)
    sigma = 1.0 if e > s_here else -1.0
    if sigma > 0.0:
        up, dn = lim.accel_pos, lim.accel_neg
        e_, v_, a_ = e, v, a
    else:
        up, dn = lim.accel_neg, lim.accel_pos
        e_, v_, a_ = -e, -v, -a
    vmax = lim.velocity
    dt2, dt3 = dt * dt / 2.0, dt * dt * dt / 6.0
    hi = J if a_ + J * dt <= up else (up - a_) / dt
    lo = -J if a_ - J * dt >= -dn else (-dn - a_) / dt
    if lo > hi:  # a outside its limits (lowered live): come back at full jerk
        lo = hi = -J if a_ > up else J
    if coast and hi > -a_ / dt:
        hi = -a_ / dt if -a_ / dt > lo else lo

    if vmax < math.inf:  # largest jerk whose next state still stops within vmax (closed form)
        c = v_ + a_ * dt / 2.0 - vmax
        if c <= 0.0:
            x = J * (-dt / 2.0 + math.sqrt(dt * dt / 4.0 - 2.0 * c / J))
        else:
            x = J * (dt / 2.0 - math.sqrt(dt * dt / 4.0 + 2.0 * c / J))
        jv = (x - a_) / dt
        if jv < hi:
            hi = max(lo, jv)

    m_hi = _margin(hi, e_, v_, a_, dt, dt2, dt3, up, dn, J)
    if m_hi >= 0.0:
        jk = hi
    else:
        m_lo = _margin(lo, e_, v_, a_, dt, dt2, dt3, up, dn, J)
        if m_lo <= 0.0:
            jk = lo
        else:  # regula falsi (Illinois) on the bracket, keep the feasible end
            x0, f0, x1, f1 = lo, m_lo, hi, m_hi
            side = 0
            for _ in range(_ITERATIONS):
                x = x1 - f1 * (x1 - x0) / (f1 - f0)
                fx = _margin(x, e_, v_, a_, dt, dt2, dt3, up, dn, J)
                if fx >= 0.0:
                    x0, f0 = x, fx
                    if side == -1:
                        f1 *= 0.5
                    side = -1
                else:
                    x1, f1 = x, fx
                    if side == 1:
                        f0 *= 0.5
                    side = 1
                if x1 - x0 <= 1e-4 * J:
                    break
            jk = x0
    jk *= sigma
    p1 = p + v * dt + a * dt2 + jk * dt3
    if wrap:
        p1 = (p1 + math.pi) % (2.0 * math.pi) - math.pi
    return p1, v + a * dt + jk * dt2, a + jk * dt, jk


# --------------------------------------------------------------------------------------------
# the analytic minimum-time profile (for bounds and tests)


class Profile(NamedTuple):
    """Rest-to-rest minimum-time profile: phases of constant jerk, ``(duration s, jerk)``."""

    phases: tuple[tuple[float, float], ...]
    peak_velocity: float

    @property
    def duration_s(self) -> float:
        return sum(t for t, _ in self.phases)

    def state_at(self, t_s: float) -> tuple[float, float, float]:
        """(p, v, a) at time ``t_s`` from the start (p from 0)."""
        p = v = a = 0.0
        for dur, j in self.phases:
            h = min(dur, t_s)
            if h <= 0.0:
                break
            p += v * h + a * h * h / 2.0 + j * h**3 / 6.0
            v += a * h + j * h * h / 2.0
            a += j * h
            t_s -= h
        return p, v, a

    def time_to_reach(self, fraction: float) -> float:
        """First time the position reaches ``fraction`` of the distance (monotone profile)."""
        d = self.state_at(self.duration_s)[0]
        lo, hi = 0.0, self.duration_s
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.state_at(mid)[0] < fraction * d else (lo, mid)
        return hi


def _speed_up(vp: float, a_max: float, j: float) -> tuple[float, float, float]:
    """Jerk-limited change of velocity by vp from rest acceleration to rest acceleration:
    (jerk time, hold time, peak acceleration)."""
    if vp * j <= a_max * a_max:
        tj = math.sqrt(vp / j)
        return tj, 0.0, j * tj
    return a_max / j, vp / a_max - a_max / j, a_max


def min_time_profile(
    distance: float, accel_up: float, accel_down: float, jerk: float, velocity: float = math.inf
) -> Profile:
    """The minimum-time rest-to-rest motion over ``distance`` (> 0) accelerating with at most
    ``accel_up``, braking with at most ``accel_down``, jerk ≤ ``jerk``, speed ≤ ``velocity``.

    Closed form per phase: reaching peak speed v_p takes 2·t_j + t_a (t_j = a/J, t_a = v_p/a −
    a/J, or t_j = √(v_p/J), t_a = 0 when a is not reached) and covers v_p·(that time)/2; v_p
    solves d_up(v_p) + d_down(v_p) = distance (bisection; monotone) unless the speed limit is
    hit first, then the rest is cruise.
    """
    if not distance > 0.0:
        raise ValueError(f"distance must be > 0, got {distance!r}")

    def dist(vp: float) -> float:
        tj1, ta1, _ = _speed_up(vp, accel_up, jerk)
        tj2, ta2, _ = _speed_up(vp, accel_down, jerk)
        return vp * (2 * tj1 + ta1 + 2 * tj2 + ta2) / 2.0

    cruise = 0.0
    if velocity < math.inf and dist(velocity) <= distance:
        vp = velocity
        cruise = (distance - dist(vp)) / vp
    else:
        lo, hi = 0.0, 1.0
        while dist(hi) < distance:
            hi *= 2.0
        hi = min(hi, velocity)
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if dist(mid) < distance else (lo, mid)
        vp = 0.5 * (lo + hi)
    tj1, ta1, _ = _speed_up(vp, accel_up, jerk)
    tj2, ta2, _ = _speed_up(vp, accel_down, jerk)
    phases = ((tj1, jerk), (ta1, 0.0), (tj1, -jerk), (cruise, 0.0), (tj2, -jerk), (ta2, 0.0), (tj2, jerk))
    return Profile(tuple(ph for ph in phases if ph[0] > 0.0), vp)


def step_bound(step: float, lim: AxisLimits, band: float = 0.02) -> tuple[float, float]:
    """(time to enter the ``band`` around the target, time to arrive) of the minimum-time
    profile for a step of signed size ``step`` under ``lim`` (s)."""
    if step > 0:
        prof = min_time_profile(step, lim.accel_pos, lim.accel_neg, lim.jerk, lim.velocity)
    else:
        prof = min_time_profile(-step, lim.accel_neg, lim.accel_pos, lim.jerk, lim.velocity)
    return prof.time_to_reach(1.0 - band), prof.duration_s
