"""The daemon's modes as one pure state machine: events in, actions out.

Everything that decides a mode change lives in this file (the habit of h11's ``_state.py``):
the link layer turns messages and timers into :class:`Event` values, :func:`transition` looks
the pair (mode, event) up in :data:`TABLE` and returns the new mode with the actions to carry
out. Nothing here sends, logs or reads a clock; a test drives it table row by table row.

======================  ==========================================================  =========
mode                    motor outputs                                               HEARTBEAT
======================  ==========================================================  =========
DISARMED                all 0 (motors stopped)                                      STANDBY
IDLE (armed, ground)    every motor at Ω_min                                        ACTIVE
FLYING                  controllers + decoupler                                     ACTIVE
FAILSAFE                ``stop``: no command at all (the flight controller's own     CRITICAL
                        failsafe takes over); ``descend``: open-loop descent, then 0
======================  ==========================================================  =========
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable


class Mode(enum.Enum):
    DISARMED = "DISARMED"
    IDLE = "IDLE"
    FLYING = "FLYING"
    FAILSAFE = "FAILSAFE"

    @property
    def armed(self) -> bool:
        """Motors may turn (the HEARTBEAT's SAFETY_ARMED flag)."""
        return self in (Mode.IDLE, Mode.FLYING)


class Reply(enum.Enum):
    """The answer to a command (the link maps it to MAV_RESULT)."""

    ACCEPTED = "ACCEPTED"
    DENIED = "DENIED"
    TEMPORARILY_REJECTED = "TEMPORARILY_REJECTED"
    PENDING = "PENDING"  # forwarded to the autopilot; its answer decides


class Severity(enum.Enum):
    INFO = "INFO"
    WARNING = "WARNING"
    CRITICAL = "CRITICAL"


# ---------------------------------------------------------------------- events
@dataclass(frozen=True)
class ArmRequest:
    """Arm command from the ground station.

    ``feedback_fresh``: feedback arrived within the timeout. ``autopilot``: a real autopilot
    is on the vehicle link, so it must arm first (:class:`AutopilotArmed`).
    ``airborne``: the vehicle is above the ground reference by more than the take-off
    threshold (a re-arm after a failsafe in the air)."""

    feedback_fresh: bool
    autopilot: bool = False
    airborne: bool = False


@dataclass(frozen=True)
class DisarmRequest:
    """Disarm command; ``forced`` is MAVLink's magic 21196 in param2."""

    forced: bool = False


@dataclass(frozen=True)
class AutopilotArmed:
    """The autopilot acknowledged our forwarded arm (ACCEPTED) and its HEARTBEAT shows armed."""

    airborne: bool = False


@dataclass(frozen=True)
class AutopilotArmRefused:
    """The autopilot refused the forwarded arm, or did not arm in time; ``why`` says which."""

    why: str


@dataclass(frozen=True)
class AutopilotDisarmed:
    """The autopilot is no longer armed, rebooted or went silent: ``why`` says which."""

    why: str


@dataclass(frozen=True)
class TakeoffSetpoint:
    """The setpoint lies above the arming position by more than the take-off threshold."""


@dataclass(frozen=True)
class Landed:
    """Setpoint on the ground and the vehicle resting there for ``land_detect_s``."""


@dataclass(frozen=True)
class FeedbackTimeout:
    """No valid feedback for ``feedback_timeout_s``."""


@dataclass(frozen=True)
class EnvelopeExceeded:
    """In flight, tilt or position error outside the configured envelope for ``envelope_time_s``
    (losing control); ``what`` says which and by how much, ``action`` is ``land``, ``hold`` or
    ``report``."""

    what: str
    action: str


@dataclass(frozen=True)
class GcsLost:
    """No ground-station HEARTBEAT for ``gcs_timeout_s``; ``action`` is ``hold`` or ``land``."""

    action: str


Event = (
    ArmRequest
    | DisarmRequest
    | AutopilotArmed
    | AutopilotArmRefused
    | AutopilotDisarmed
    | TakeoffSetpoint
    | Landed
    | FeedbackTimeout
    | GcsLost
    | EnvelopeExceeded
)


# ---------------------------------------------------------------------- actions
class Do(enum.Enum):
    """Side effects the session carries out after a transition, in order."""

    HOLD_POSE = "hold pose"  # no setpoint yet: the current pose becomes it
    SET_GROUND = "set ground"  # the current altitude is the ground reference
    START_FLIGHT = "start flight"  # controllers and decoupler from the current pose
    TAKE_OFF = "take off"  # airborne re-arm: IDLE → FLYING at once (take-off row)
    START_DESCENT = "start descent"  # failsafe: the descent clock starts now
    ANSWER_PENDING = "answer pending"  # answer the feedback a failsafe left unanswered
    FORWARD_ARM = "forward arm"  # ask the autopilot to arm (target 1/1)
    FORWARD_DISARM = "forward disarm"  # ask the autopilot to disarm
    LAND_SETPOINT = "land setpoint"  # the setpoint moves to the ground below it
    HOLD_HERE = "hold here"  # the setpoint moves to the current position, level, current yaw


@dataclass(frozen=True)
class Outcome:
    """What :func:`transition` decided: the next mode, the command's reply (if the event was a
    command), one STATUSTEXT (``text``; state changes are always reported) and the actions."""

    mode: Mode
    reply: Reply | None = None
    text: str | None = None
    severity: Severity = Severity.INFO
    actions: tuple[Do, ...] = ()


# ---------------------------------------------------------------------- the table
Rule = Callable[[Mode, "Event"], Outcome]


def _stay(
    mode: Mode,
    reply: Reply | None = None,
    text: str | None = None,
    severity: Severity = Severity.INFO,
    actions: tuple[Do, ...] = (),
) -> Outcome:
    return Outcome(mode, reply, text, severity, actions)


def _arm_from_disarmed(mode: Mode, ev: ArmRequest) -> Outcome:
    if not ev.feedback_fresh:
        return _stay(mode, Reply.TEMPORARILY_REJECTED, "rejected: arm without fresh feedback", Severity.WARNING)
    if ev.autopilot:
        return _stay(mode, Reply.PENDING, actions=(Do.FORWARD_ARM,))
    return Outcome(Mode.IDLE, Reply.ACCEPTED, "arm command", actions=(Do.HOLD_POSE, Do.SET_GROUND, Do.ANSWER_PENDING))


def _arm_from_failsafe(mode: Mode, ev: ArmRequest) -> Outcome:
    if not ev.feedback_fresh:
        return _stay(mode, Reply.TEMPORARILY_REJECTED, "rejected: arm without fresh feedback", Severity.WARNING)
    if ev.autopilot:
        return _stay(mode, Reply.PENDING, actions=(Do.FORWARD_ARM,))
    flight = (Do.TAKE_OFF,) if ev.airborne else ()
    return Outcome(Mode.IDLE, Reply.ACCEPTED, "arm command", actions=(Do.HOLD_POSE, *flight, Do.ANSWER_PENDING))


def _autopilot_armed(mode: Mode, ev: AutopilotArmed) -> Outcome:
    if mode is Mode.DISARMED:
        return Outcome(
            Mode.IDLE, Reply.ACCEPTED, "arm command", actions=(Do.HOLD_POSE, Do.SET_GROUND, Do.ANSWER_PENDING)
        )
    flight = (Do.TAKE_OFF,) if ev.airborne else ()
    return Outcome(Mode.IDLE, Reply.ACCEPTED, "arm command", actions=(Do.HOLD_POSE, *flight, Do.ANSWER_PENDING))


def _autopilot_refused(mode: Mode, ev: AutopilotArmRefused) -> Outcome:
    return _stay(mode, Reply.DENIED, f"rejected: {ev.why}", Severity.WARNING)


def _autopilot_disarmed(mode: Mode, ev: AutopilotDisarmed) -> Outcome:
    return Outcome(Mode.DISARMED, None, ev.why, Severity.CRITICAL if mode is Mode.FLYING else Severity.WARNING)


def _already_armed(mode: Mode, ev: ArmRequest) -> Outcome:
    return _stay(mode, Reply.ACCEPTED)


def _disarm(mode: Mode, ev: DisarmRequest) -> Outcome:
    if mode is Mode.FLYING and not ev.forced:
        return _stay(mode, Reply.DENIED, "rejected: disarm in flight needs force", Severity.WARNING)
    if mode is Mode.DISARMED:
        return _stay(mode, Reply.ACCEPTED, actions=(Do.FORWARD_DISARM,))
    return Outcome(Mode.DISARMED, Reply.ACCEPTED, "disarm command", actions=(Do.FORWARD_DISARM,))


def _takeoff(mode: Mode, ev: TakeoffSetpoint) -> Outcome:
    return Outcome(Mode.FLYING, None, "take-off", actions=(Do.START_FLIGHT,))


def _landed(mode: Mode, ev: Landed) -> Outcome:
    return Outcome(Mode.IDLE, None, "landed")


def _feedback_lost(mode: Mode, ev: FeedbackTimeout) -> Outcome:
    return Outcome(Mode.FAILSAFE, None, "feedback lost", Severity.CRITICAL, (Do.START_DESCENT,))


def _feedback_lost_on_ground(mode: Mode, ev: FeedbackTimeout) -> Outcome:
    # On the ground a failsafe is a disarm: ask the autopilot to disarm too.
    return Outcome(Mode.FAILSAFE, None, "feedback lost", Severity.CRITICAL, (Do.START_DESCENT, Do.FORWARD_DISARM))


def _gcs_lost(mode: Mode, ev: GcsLost) -> Outcome:
    land = (Do.LAND_SETPOINT,) if ev.action == "land" and mode is Mode.FLYING else ()
    return _stay(mode, None, f"ground station lost; action: {ev.action}", Severity.WARNING, land)


def _envelope(mode: Mode, ev: EnvelopeExceeded) -> Outcome:
    # the failsafes' own actions: land (GcsLost's), or hold where the vehicle is now; never a
    # disarm in the air (only the ground-station's forced disarm does that)
    actions = {"land": (Do.HOLD_HERE, Do.LAND_SETPOINT), "hold": (Do.HOLD_HERE,)}.get(ev.action, ())
    return _stay(mode, None, f"losing control: {ev.what}; action: {ev.action}", Severity.CRITICAL, actions)


#: (mode, event type) → rule. A pair that is not here changes nothing and says nothing.
TABLE: dict[tuple[Mode, type], Rule] = {
    (Mode.DISARMED, ArmRequest): _arm_from_disarmed,
    (Mode.IDLE, ArmRequest): _already_armed,
    (Mode.FLYING, ArmRequest): _already_armed,
    (Mode.FAILSAFE, ArmRequest): _arm_from_failsafe,
    (Mode.DISARMED, AutopilotArmed): _autopilot_armed,
    (Mode.FAILSAFE, AutopilotArmed): _autopilot_armed,
    (Mode.DISARMED, AutopilotArmRefused): _autopilot_refused,
    (Mode.FAILSAFE, AutopilotArmRefused): _autopilot_refused,
    (Mode.IDLE, AutopilotDisarmed): _autopilot_disarmed,
    (Mode.FLYING, AutopilotDisarmed): _autopilot_disarmed,
    (Mode.DISARMED, DisarmRequest): _disarm,
    (Mode.IDLE, DisarmRequest): _disarm,
    (Mode.FLYING, DisarmRequest): _disarm,
    (Mode.FAILSAFE, DisarmRequest): _disarm,
    (Mode.IDLE, TakeoffSetpoint): _takeoff,
    (Mode.FLYING, Landed): _landed,
    (Mode.IDLE, FeedbackTimeout): _feedback_lost_on_ground,
    (Mode.FLYING, FeedbackTimeout): _feedback_lost,
    (Mode.IDLE, GcsLost): _gcs_lost,
    (Mode.FLYING, GcsLost): _gcs_lost,
    (Mode.FLYING, EnvelopeExceeded): _envelope,
}


def transition(mode: Mode, event: Event) -> Outcome:
    """The outcome of ``event`` in ``mode`` (unchanged and silent if the table has no row)."""
    rule = TABLE.get((mode, type(event)))
    return Outcome(mode) if rule is None else rule(mode, event)
