"""The flight controller on the vehicle link, as the daemon sees it (pure).

Tracks the autopilot's HEARTBEAT (present, armed) and all its traffic (silent: nothing at all
from it for ``timeout_s``; a missing HEARTBEAT alone, with feedback still flowing, is only
warned about), detects a reboot (a silence, or ``time_boot_ms`` going back), asks for the feedback streams with
MAV_CMD_SET_MESSAGE_INTERVAL and checks each COMMAND_ACK, and measures the feedback rate that
actually arrives. Times are the session's clock in seconds; nothing here sends: methods return
the messages to send.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hexlink.link.codec import dialect as mav

#: Resend an unacknowledged stream request after this long (s), at most this many times.
REQUEST_RETRY_S = 1.0
REQUEST_TRIES = 5
#: The measured feedback rate is reported after this much feedback time (s).
RATE_WINDOW_S = 2.0
#: While the HEARTBEAT is missing but other traffic flows, warn again at most this often (s).
HEARTBEAT_WARN_PERIOD_S = 10.0
#: "Its data flows": something from the autopilot within this long (s); well under the 1 s of
#: its HEARTBEAT period, so the last frames before a silence are not taken for a flow.
FLOWING_S = 0.5


@dataclass
class StreamRequest:
    msg_id: int
    interval_us: int
    sent_at_s: float = -1e9
    tries: int = 0
    result: int | None = None  # MAV_RESULT of the ACK, None while unanswered


@dataclass
class Autopilot:
    """What is known about the autopilot (system ``system_id``, component ``component_id``)."""

    system_id: int
    component_id: int
    timeout_s: float
    present: bool = False
    autopilot_type: int | None = None
    armed: bool = False
    last_heartbeat_s: float | None = None
    #: when anything from the autopilot (its component) last arrived, HEARTBEAT included
    last_heard_s: float | None = None
    #: the HEARTBEAT is missing while other traffic flows (since this time), else None
    heartbeat_missing_since_s: float | None = None
    heartbeat_warned_s: float = -1e9
    last_boot_ms: int | None = None
    requests: dict[int, StreamRequest] = field(default_factory=dict)
    # feedback-rate measurement over RATE_WINDOW_S of the autopilot's own clock
    _rate_start_ms: int | None = None
    _rate_count: int = 0
    measured_rate_hz: float | None = None

    # -- heartbeat ----------------------------------------------------------------------
    def on_heartbeat(self, msg, now_s: float) -> str | None:
        """A HEARTBEAT from the vehicle system. Returns ``"appeared"`` / ``"rebooted"`` when
        the streams must be (re)requested, else None."""
        if msg.get_srcComponent() != self.component_id or msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
            return None
        # a reboot is a silence of all traffic, not of the heartbeat alone: feedback that kept
        # arriving (its time_boot_ms checked by on_boot_time) says the autopilot ran on
        gap = None if self.last_heard_s is None else now_s - self.last_heard_s
        self.last_heartbeat_s = now_s
        self.last_heard_s = now_s
        self.autopilot_type = msg.autopilot
        self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if not self.present:
            self.present = True
            return "appeared"
        if gap is not None and gap > self.timeout_s:
            return "rebooted"
        return None

    def heard(self, msg, now_s: float) -> None:
        """Any message on the vehicle link: one from the autopilot (its system and component)
        counts as alive. Call it after :meth:`on_heartbeat`, which measures the gap before it."""
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == self.component_id:
            self.last_heard_s = now_s

    def silent(self, now_s: float) -> bool:
        """Nothing at all from the autopilot for ``timeout_s`` (gone until it is heard again)."""
        return self.present and self.last_heard_s is not None and now_s - self.last_heard_s > self.timeout_s

    def heartbeat_check(self, now_s: float) -> str | None:
        """Track a HEARTBEAT missing while other traffic flows. Returns ``"lost"`` when it is
        first found missing, ``"missing"`` when a repeat warning is due (every
        HEARTBEAT_WARN_PERIOD_S), ``"back"`` once when it returns after that, else None."""
        if not self.present or self.last_heartbeat_s is None:
            return None
        if now_s - self.last_heartbeat_s <= self.timeout_s:
            if self.heartbeat_missing_since_s is not None:
                self.heartbeat_missing_since_s = None
                return "back"
            return None
        if self.heartbeat_missing_since_s is None:
            if self.last_heard_s is None or now_s - self.last_heard_s > FLOWING_S:
                return None  # nothing flows either: the caller's "silent" path, not a warning
            self.heartbeat_missing_since_s = self.last_heartbeat_s + self.timeout_s
            self.heartbeat_warned_s = now_s
            return "lost"
        if now_s - self.heartbeat_warned_s >= HEARTBEAT_WARN_PERIOD_S and not self.silent(now_s):
            self.heartbeat_warned_s = now_s
            return "missing"
        return None

    def next_liveness_s(self, now_s: float) -> float:
        """When :meth:`silent` or :meth:`heartbeat_check` can next change (s)."""
        out = []
        if self.present and self.last_heard_s is not None:
            out.append(self.last_heard_s + self.timeout_s + 1e-3)
        if self.present and self.last_heartbeat_s is not None:
            due = self.last_heartbeat_s + self.timeout_s + 1e-3
            if self.heartbeat_missing_since_s is not None:
                out.append(self.heartbeat_warned_s + HEARTBEAT_WARN_PERIOD_S)
            elif due > now_s:
                out.append(due)  # once past, only new traffic (which brings a poll) can warn
        return min(out, default=float("inf"))

    def on_boot_time(self, time_boot_ms: int) -> bool:
        """Feedback's time_boot_ms; True when it went back (the autopilot rebooted)."""
        back = self.last_boot_ms is not None and time_boot_ms + 1000 < self.last_boot_ms
        self.last_boot_ms = time_boot_ms
        if back:
            self._rate_start_ms, self._rate_count = None, 0
        return back

    # -- streams ------------------------------------------------------------------------
    def want_streams(self, msg_ids: tuple[int, ...], rate_hz: float, extra: dict[int, float] | None = None) -> None:
        """Forget earlier answers: every stream is asked for (again), ``msg_ids`` at ``rate_hz``
        (the feedback) and each of ``extra`` at its own rate (Hz)."""
        interval = int(round(1e6 / rate_hz))
        self.requests = {m: StreamRequest(m, interval) for m in msg_ids}
        for m, hz in (extra or {}).items():
            self.requests[m] = StreamRequest(m, int(round(1e6 / hz)))
        self._rate_start_ms, self._rate_count, self.measured_rate_hz = None, 0, None

    def due_requests(self, now_s: float) -> list:
        """SET_MESSAGE_INTERVAL commands to send now (first tries and retries)."""
        out = []
        for r in self.requests.values():
            if r.result is None and r.tries < REQUEST_TRIES and now_s - r.sent_at_s >= REQUEST_RETRY_S:
                r.sent_at_s, r.tries = now_s, r.tries + 1
                out.append(
                    mav.MAVLink_command_long_message(
                        self.system_id,
                        self.component_id,
                        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        r.tries - 1,
                        float(r.msg_id),
                        float(r.interval_us),
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
        return out

    def next_request_s(self) -> float:
        pending = [
            r.sent_at_s + REQUEST_RETRY_S
            for r in self.requests.values()
            if r.result is None and r.tries < REQUEST_TRIES
        ]
        return min(pending, default=float("inf"))

    def on_interval_ack(self, result: int) -> StreamRequest | None:
        """A COMMAND_ACK for SET_MESSAGE_INTERVAL: MAVLink's ACK does not say which message it
        answers, so it answers the oldest request still waiting."""
        waiting = sorted(
            (r for r in self.requests.values() if r.result is None and r.tries > 0), key=lambda r: r.sent_at_s
        )
        if not waiting:
            return None
        waiting[0].result = result
        return waiting[0]

    def failed_requests(self) -> list[StreamRequest]:
        """Requests refused, or never answered after every try."""
        return [
            r
            for r in self.requests.values()
            if (r.result is not None and r.result != mav.MAV_RESULT_ACCEPTED)
            or (r.result is None and r.tries >= REQUEST_TRIES)
        ]

    # -- the rate that arrives ----------------------------------------------------------
    def count_feedback(self, time_boot_ms: int) -> float | None:
        """Count one feedback sample; returns the measured rate (Hz) once per window."""
        if self._rate_start_ms is None:
            self._rate_start_ms, self._rate_count = time_boot_ms, 0
            return None
        self._rate_count += 1
        span_s = (time_boot_ms - self._rate_start_ms) / 1000.0
        if span_s >= RATE_WINDOW_S:
            rate = self._rate_count / span_s
            first = self.measured_rate_hz is None
            changed = first or abs(rate - self.measured_rate_hz) > 0.1 * self.measured_rate_hz
            self.measured_rate_hz = rate
            self._rate_start_ms, self._rate_count = time_boot_ms, 0
            return rate if changed else None
        return None


@dataclass
class PendingArm:
    """An arm command forwarded to the autopilot, waiting for its ACK and armed HEARTBEAT."""

    gcs_msg: object  # the ground station's COMMAND_LONG (answered when this resolves)
    deadline_s: float
    ack_result: int | None = None
