"""The autopilot's clock on the daemon's, from MAVLink TIMESYNC (pure), and the feedback's age.

The daemon asks (TIMESYNC tc1 = 0, ts1 = its own time in ns), the autopilot answers (tc1 = its
time since boot in ns, ts1 echoed: ArduPilot stamps tc1 with the time the request arrived, in µs
× 1000, and answers only requests with tc1 = 0). Each answer that matches a request still
waiting gives one sample at the daemon's time t = (sent + now)/2::

    round trip  = now − ts1
    offset θ    = tc1 − (ts1 + now)/2      (autopilot time − daemon time at t)

A sample's θ is off by at most half its round trip (the two paths' asymmetry), so only the
lower envelope of the round trips in the window counts: a line θ(t) = a + b (t − t_ref) fitted
through it. 1 + b is the rate of the autopilot's clock against the daemon's (ArduPilot SITL on
a loaded machine runs slower than real time, a lockstep simulator many times faster). Away
from 1 by more than ``MAX_SKEW`` the autopilot's time is not the daemon's, and an "age" on it
means nothing: the state is then ``SKEWED`` and no age is given.

The age of a feedback sample stamped ``time_boot_ms`` is arrival − that stamp mapped onto the
daemon's clock; :attr:`TimeSync.sample_age_s` is the median over the last ``AGE_SAMPLES``.
ArduPilot stamps LOCAL_POSITION_NED with its ``millis()`` when it sends it (its GCS_Common.cpp;
ATTITUDE_QUATERNION not checked), so the age is the transport's and the daemon's (plus the
whole-ms stamp's 0–1 ms), not its estimator's.

Times are the session's clock in seconds (``now_s``); nothing here sends: methods return the
messages to send.
"""

from __future__ import annotations

import math
from collections import deque

from hexlink.link.codec import dialect as mav

#: Requests: every FAST_PERIOD_S for the first FAST_REQUESTS (a first estimate within ~2 s),
#: then every PERIOD_S; after SILENT_AFTER requests in a row unanswered, every SILENT_PERIOD_S.
FAST_PERIOD_S = 0.2
FAST_REQUESTS = 10
PERIOD_S = 1.0
SILENT_AFTER = 10
SILENT_PERIOD_S = 5.0
#: Requests whose answer is still accepted (older ones are forgotten).
PENDING = 8
#: An answer after a longer round trip is dropped (s).
MAX_ROUND_TRIP_S = 0.5
#: Samples kept: those of the last WINDOW_S, at most WINDOW_SAMPLES.
WINDOW_S = 30.0
WINDOW_SAMPLES = 64
#: The envelope: round trips within max(ENVELOPE_S, ENVELOPE_FRACTION × the shortest) of the shortest.
ENVELOPE_S = 0.001
ENVELOPE_FRACTION = 0.5
#: The rate is known after this many envelope samples spanning this long (s).
MIN_SAMPLES = 4
MIN_SPAN_S = 2.0
#: |rate − 1| beyond this: the autopilot's clock is not the daemon's (no age).
MAX_SKEW = 0.05
#: A sample this far (s, beyond half its round trip) off the fitted line: the autopilot's
#: clock jumped (a reboot): start again from it.
JUMP_S = 1.0
#: Feedback ages kept for the median.
AGE_SAMPLES = 256

NONE, MEASURING, OK, SKEWED = "none", "measuring", "ok", "skewed"

_EPS_S = 1e-9  # float sums of periods (0.2 + 0.2 + 0.2 ≠ 0.6)
_WRAP_MS = 2.0**32  # time_boot_ms is a uint32
_HALF_WRAP_MS = 2.0**31


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class TimeSync:
    """TIMESYNC against one autopilot: the requests, the clock fit and the feedback's age."""

    def __init__(self) -> None:
        self.requests_sent = 0
        self.answers = 0  #: answers accepted as samples
        self.rejected = 0  #: answers to our requests dropped (round trip, timestamps)
        self.jumps = 0  #: restarts on a jump of the autopilot's clock
        self._pending: dict[int, float] = {}  # ts1 sent (ns) → daemon time sent (s)
        self._samples: deque[tuple[float, float, float]] = deque(maxlen=WINDOW_SAMPLES)  # (t, θ, rtt)
        self._ages: deque[float] = deque(maxlen=AGE_SAMPLES)
        self.reset()

    def reset(self) -> None:
        """Forget the autopilot's clock (it rebooted, or it is a new one): ask again, fast."""
        self._pending.clear()
        self._next_s = -math.inf
        self._fast_left = FAST_REQUESTS
        self._unanswered = 0
        self._forget()

    def _forget(self) -> None:
        self._samples.clear()
        self._ages.clear()
        self.state = NONE
        self.rate: float | None = None  #: the autopilot's clock rate against the daemon's
        self.round_trip_s: float | None = None  #: the shortest round trip in the window
        #: autopilot time (s) = c0 + c1 × daemon time (s); None while unknown
        self._map: tuple[float, float] | None = None

    # ------------------------------------------------------------------ requests
    def due(self, now_s: float):
        """The TIMESYNC request to send now, or None."""
        if not (math.isfinite(now_s) and now_s >= self._next_s - _EPS_S):
            return None
        if self._fast_left > 0:
            self._fast_left -= 1
            period = FAST_PERIOD_S
        else:
            period = SILENT_PERIOD_S if self._unanswered >= SILENT_AFTER else PERIOD_S
        self._next_s = now_s + period
        ts1 = _ns(now_s)
        if len(self._pending) >= PENDING:
            del self._pending[next(iter(self._pending))]  # the oldest
        self._pending[ts1] = now_s
        self._unanswered += 1
        self.requests_sent += 1
        return mav.MAVLink_timesync_message(0, ts1)

    def next_due_s(self) -> float:
        return self._next_s

    @staticmethod
    def answer(msg, now_s: float):
        """Our answer to the autopilot's own request (tc1 = 0): tc1 = our time (ns, never 0,
        which would make it a request), ts1 echoed. None for anything else."""
        if msg.tc1 != 0 or not math.isfinite(now_s):
            return None
        return mav.MAVLink_timesync_message(max(1, _ns(now_s)), msg.ts1)

    # ------------------------------------------------------------------ answers
    def on_answer(self, tc1: int, ts1: int, now_s: float) -> bool:
        """An answer (tc1 ≠ 0) from the autopilot. True when it was taken as a sample; an
        answer to no request of ours (another's, a duplicate, a forgotten one) is ignored."""
        sent_s = self._pending.pop(ts1, None)
        if sent_s is None:
            return False
        self._unanswered = 0
        rtt = now_s - sent_s
        if not (tc1 > 0 and 0.0 <= rtt <= MAX_ROUND_TRIP_S):  # also False for NaN
            self.rejected += 1
            return False
        t = sent_s + 0.5 * rtt
        theta = tc1 * 1e-9 - t
        if self._map is not None and self.rate is not None:
            c0, c1 = self._map
            if abs(c0 + c1 * t - t - theta) > JUMP_S + 0.5 * rtt:
                self.jumps += 1
                self._forget()  # this sample starts the new clock's window
        while self._samples and self._samples[0][0] < t - WINDOW_S:
            self._samples.popleft()
        self._samples.append((t, theta, rtt))
        self.answers += 1
        self._fit()
        return True

    def _fit(self) -> None:
        samples = self._samples
        shortest = min(s[2] for s in samples)
        limit = shortest + max(ENVELOPE_S, ENVELOPE_FRACTION * shortest)
        env = [s for s in samples if s[2] <= limit]
        self.round_trip_s = shortest
        n = len(env)
        span = env[-1][0] - env[0][0]
        if n < MIN_SAMPLES or span < MIN_SPAN_S - _EPS_S:
            best = min(samples, key=lambda s: s[2])
            self._map = (best[1], 1.0)  # the offset alone (rate unknown)
            self.rate, self.state = None, MEASURING
            self._ages.clear()
            return
        tm = sum(s[0] for s in env) / n
        am = sum(s[1] for s in env) / n
        stt = sum((s[0] - tm) ** 2 for s in env)
        b = sum((s[0] - tm) * (s[1] - am) for s in env) / stt
        c1 = 1.0 + b
        c0 = am - b * tm  # autopilot(t) = t + θ(t) = t + am + b (t − tm)
        if not (math.isfinite(c0) and math.isfinite(c1)):
            self._map, self.rate, self.state = None, None, MEASURING
            self._ages.clear()
            return
        self._map, self.rate = (c0, c1), c1
        ok = abs(b) <= MAX_SKEW
        if not ok:
            self._ages.clear()
        self.state = OK if ok else SKEWED

    # ------------------------------------------------------------------ the feedback's age
    @property
    def valid(self) -> bool:
        """The autopilot's clock is mapped and runs at the daemon's rate (within MAX_SKEW)."""
        return self.state == OK

    def to_autopilot_s(self, now_s: float) -> float | None:
        """The autopilot's time (s since its boot) at the daemon's ``now_s``, once known."""
        if self._map is None:
            return None
        c0, c1 = self._map
        return c0 + c1 * now_s

    def age_of(self, time_boot_ms: float, now_s: float) -> float | None:
        """How old (s of the daemon's clock) a sample stamped ``time_boot_ms`` is at ``now_s``;
        None unless :attr:`valid` (or for a timestamp that is no number)."""
        if self.state != OK:
            return None
        c0, c1 = self._map
        d_ms = (c0 + c1 * now_s) * 1000.0 - time_boot_ms
        if not -_HALF_WRAP_MS <= d_ms < _HALF_WRAP_MS:  # time_boot_ms wrapped (49.7 days); NaN too
            if not math.isfinite(d_ms):
                return None
            d_ms = (d_ms + _HALF_WRAP_MS) % _WRAP_MS - _HALF_WRAP_MS
        return d_ms / (1000.0 * c1)

    def feedback(self, time_boot_ms: float, now_s: float) -> None:
        """One feedback sample stamped ``time_boot_ms`` arrived at ``now_s``: its age counts."""
        if self.state != OK:
            return
        age = self.age_of(time_boot_ms, now_s)
        if age is not None:
            self._ages.append(age)

    @property
    def sample_age_s(self) -> float | None:
        """The median age of the last AGE_SAMPLES feedback samples (s); None when not measured."""
        ages = self._ages
        if self.state != OK or not ages:
            return None
        s = sorted(ages)
        n = len(s)
        return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
