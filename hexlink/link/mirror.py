"""ArduPilot flies along, and who has the motors (pure: messages in, messages out).

**Flying along (issue 20 §1).** While hexlink flies, ArduPilot's own GUIDED controller flies the
same trajectory in the shadow, so that when it takes the motors (the bridge's take-over) its land
detector, throttle and integrators are those of a vehicle in the air, where hexlink is:

- at hexlink's take-off, one MAV_CMD_NAV_TAKEOFF to the take-off height above the arming point
  (ArduCopter's GUIDED takes off only on that command: a position target on the ground keeps
  its "landed" state and zero throttle);
- once hexlink is airborne (the take-off threshold above the ground) and ArduPilot's land
  detector has let go — its EXTENDED_SYS_STATE ``landed_state`` (asked for at
  :data:`LANDED_STATE_RATE_HZ`) leaves ON_GROUND after that command; failing that its first
  ACTIVE HEARTBEAT, or at the latest :data:`TARGET_AFTER_TAKEOFF_S` (3 s) after the command —
  hexlink's *reference* — position, velocity and yaw, what its controllers track, not the raw
  setpoint — as SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, the same EKF-origin NED
  frame as the feedback) at :data:`TARGET_RATE_HZ` of feedback time.

Why the first target waits for the land detector, and no longer: a target while ArduPilot still
thinks it is landed takes GUIDED out of its take-off and it stays "landed" all flight (a
take-over then cuts the throttle). Every moment after, ArduPilot's own take-off target climbs on
its own profile while the vehicle climbs on hexlink's, and the vertical-acceleration integrator
of a controller whose output reaches no motor winds up on that difference; nothing unwinds it
while hexlink flies, and the first take-over after the take-off then starts with that much
throttle too many (measured in ArduCopter SITL: targets ~0.5 s after the flag cleared, from
the 1 Hz HEARTBEAT, left its integrator at 330 of 1000 and the first take-over climbed
0.30–0.44 m). The 25 Hz landed state cuts that window to one of its periods.

Why 20 Hz is enough: ArduCopter's GUIDED position-velocity target is advanced by its velocity in
every loop of ArduPilot's position controller (400 Hz) between two messages, so the target it
holds lags hexlink's reference only by the change of velocity within one period: ½·a·T², on
patent-hex 3 mm horizontally (2.7 m/s², the largest reference acceleration in x) and 2 cm at
the largest vertical one (15 m/s²), in 50 ms. Its controllers act on errors of centimetres, its
land detector on throttle and climb rate over ~1 s. More would only load the link (53-byte
payload: 1.3 kB/s at 20 Hz beside 250 frames/s); at 5 Hz the vertical lag would be 19 cm.

**ArduPilot's throttle in the shadow.** Its vertical controller still integrates, and nothing
of its own closes that loop: its output reaches no motor. Two things keep its throttle that of
a hover, so a take-over starts without a jump. (1) The target carries hexlink's reference
acceleration as feed-forward: ArduPilot's acceleration target is then what the vehicle does
and its integrator sees no error in a climb or a stop (measured without it: the stop at the top
of the take-off wound its throttle to 76 % against a hover of 26.6 %, the first take-over
climbed 0.64 m). (2) What is left — the integrator ArduPilot starts from when its land detector
lets go (throttle at that instant minus hover: 12 % against 26.6 % measured, it would drop), a
slow drift — the bridge reports as NAMED_VALUE_FLOAT ``HXL_THX`` (ArduPilot's throttle minus
its MOT_THST_HOVER, 10 Hz while passing), and the mirrored target's height is moved by a
small PI offset until that is ~0 (:class:`ThrottleTrim`). ArduPilot's own position loop does the
rest: a target below the vehicle makes it want less throttle, and its integrator unwinds. The
offset never moves the vehicle — hexlink flies it; a take-over re-initialises ArduPilot's
controllers at the vehicle's position (BRAKE, LAND, LOITER) — and is bounded by
:data:`TRIM_MAX_M`, well inside the bridge's HXL_DIST_M.

**Who has the motors.** The bridge (fc/ardupilot/hexlink.lua) says so at once with
NAMED_VALUE_FLOAT ``HXL_PASS`` (1 passing, 0 ArduPilot flies); ArduPilot's HEARTBEAT
custom_mode leaving the mode passing started in says it too, at 1 Hz, should that message be
lost. While ArduPilot flies, the daemon keeps its controllers at the current state (so a
hand-back starts them there, without a jump) and sends no targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hexlink.link.codec import dialect as mav

#: mirrored targets per second of feedback time (see the module doc for why)
TARGET_RATE_HZ = 20.0
#: the first target this long after the take-off command at the earliest (s): ArduPilot's
#: take-off must have cleared its "landed" flag (its motors spool up over MOT_SPOOL_TIME, 0.5 s,
#: first); a target before that takes GUIDED out of its take-off while it still thinks it is
#: landed, and it stays "landed" all flight (measured in ArduCopter SITL with 0.5 s:
#: EXTENDED_SYS_STATE ON_GROUND in the 2 m hover, and BRAKE then cut the throttle)
TARGET_AFTER_TAKEOFF_S = 3.0
#: ... or from ArduPilot's first HEARTBEAT with system_status ACTIVE (not landed) after the
#: command, but not before this (s): an ACTIVE sent before its take-off began is not the answer.
#: Waiting the whole 3 s lets ArduPilot's own take-off target run away from where hexlink flies
#: (measured: its target 2.87 m while hexlink held 2.00 m, its throttle integrator wound to its
#: limit, and the first take-over then climbed 1.25 m)
ACTIVE_AFTER_TAKEOFF_S = 0.8
#: EXTENDED_SYS_STATE asked of ArduPilot at this rate (Hz): its landed_state starts the targets
#: within one period of its land detector letting go (see the module doc)
LANDED_STATE_RATE_HZ = 25.0
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position, velocity, acceleration and yaw used; yaw
#: rate (2048) ignored; bit 512 clear (the acceleration is an acceleration, not a force)
POS_VEL_ACC_YAW_MASK = 2048
#: ... and in hexlink's landing the acceleration ignored (64, 128, 256): ArduPilot keeps the last
#: target after touchdown (no more are sent on the ground) and advances it by its velocity, into
#: the ground, so its throttle falls to its lower limit and its land detector says "landed"; a
#: kept acceleration — the reference braking onto the ground, upward — would hold its throttle
#: up instead, and ArduPilot would refuse the disarm (measured in the chain: "Potential Thrust
#: Loss", no "landed")
POS_VEL_YAW_MASK = 64 | 128 | 256 | 2048
PASS_NAME = "HXL_PASS"
THX_NAME = "HXL_THX"
#: the throttle trim: height offset (m, NED: + lowers the target) per unit of ArduPilot's throttle
#: excess, and per unit·s of it; with ArduCopter's default vertical gains (PSC_POSZ_P 1,
#: PSC_VELZ_P 5, PSC_ACCZ_I 1) an offset δ unwinds its throttle by 0.5·δ per second, so these
#: close the loop with poles at about −0.75 ± 0.4 /s: an excess of 0.15 is gone in ~5 s
TRIM_KP_M = 3.0
TRIM_KI_M_S = 1.5
TRIM_MAX_M = 0.3  #: the largest offset (m)
TRIM_STALE_S = 0.5  #: an HXL_THX older than this is not integrated (its gap)
#: HXL_THX is low-passed over this (s) before the trim acts on it. Raw, at 10 Hz, ArduPilot's
#: shadow throttle swung 20–31 % in a steady hover (its dataflash log: ThO) and the P term put
#: that into the target, ±0.9 m/s² of target acceleration in ArduPilot's shaping (PSCD.TAD); a
#: take-over starts BRAKE from that instant's target velocity and acceleration, and one that
#: caught −0.4 m/s² climbed 15 cm (3 of 17 flights climbed 12–19 cm). 0.3 s: four times faster
#: than the trim's own poles (−0.75 ± 0.4 /s)
TRIM_FILTER_S = 0.3
#: the trim acts only while hexlink's reference is at rest (translation speed and acceleration
#: at most these): in a step ArduPilot's shadow throttle swings with the manoeuvre (24.7–36.4 %
#: against a hover of 26.6 % measured mid-step), the trim's proportional term moved the target by
#: up to 0.23 m, and ArduPilot's BRAKE keeps its active vertical target: a take-over in the
#: middle of a step then climbed or dropped by that much (0.19–0.25 m, ArduCopter SITL)
TRIM_REST_SPEED_M_S = 0.1
TRIM_REST_ACCEL_M_S2 = 0.3


@dataclass
class ThrottleTrim:
    """The PI offset that drives ArduPilot's shadow throttle to its hover throttle (module doc)."""

    offset_m: float = 0.0
    integral_m: float = 0.0
    last_s: float | None = None
    reports: int = 0
    excess: float | None = None  #: HXL_THX low-passed over TRIM_FILTER_S

    def on_excess(self, excess: float, now_s: float) -> None:
        """HXL_THX (ArduPilot's throttle − MOT_THST_HOVER) at the session's clock ``now_s``."""
        if not math.isfinite(excess) or abs(excess) > 1.0:
            return  # not a throttle difference
        dt = 0.0 if self.last_s is None else now_s - self.last_s
        self.last_s = now_s
        self.reports += 1
        if self.excess is None or not 0.0 < dt <= TRIM_STALE_S:
            self.excess = excess  # the first, or after a gap: start from it
        else:
            self.excess += (1.0 - math.exp(-dt / TRIM_FILTER_S)) * (excess - self.excess)
            self.integral_m = _clamp(self.integral_m + TRIM_KI_M_S * self.excess * dt, TRIM_MAX_M)
        self.offset_m = _clamp(TRIM_KP_M * self.excess + self.integral_m, TRIM_MAX_M)

    def reset(self) -> None:
        self.offset_m = self.integral_m = 0.0
        self.last_s = self.excess = None


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v))


@dataclass
class Mirror:
    """The fly-along state of one flight; ``autopilot_flies`` is what the daemon acts on."""

    #: ArduPilot's controller has the motors (the bridge stopped passing)
    autopilot_flies: bool = False
    #: the bridge said HXL_PASS 1 (passing) and has not said 0 since
    passing: bool = False
    #: HEARTBEAT custom_mode of the first heartbeat after passing began (None: not heard yet)
    pass_mode: int | None = None
    takeoff_sent_s: float | None = None  # feedback time of the take-off command
    takeoff_clock_s: float | None = None  # the session's clock then (HEARTBEATs are timed on it)
    autopilot_airborne: bool = False  # ArduPilot's first ACTIVE HEARTBEAT since the command
    next_target_s: float = 0.0
    targets_sent: int = 0  # this flight's (since the take-off command)
    trim: ThrottleTrim = field(default_factory=ThrottleTrim)
    #: the trim integrates (targets going out, hexlink not landing): see on_throttle_excess
    trim_live: bool = False
    #: hexlink's reference at rest when the last target went out (TRIM_REST_*): else the trim holds
    trim_at_rest: bool = True

    # -- who has the motors ----------------------------------------------------------
    def on_pass(self, value: float) -> str | None:
        """NAMED_VALUE_FLOAT HXL_PASS from the autopilot: ``"handed_back"`` / ``"taken"`` on a change."""
        passing = value >= 0.5
        if passing and not self.passing:
            # the mode it passes in is the next HEARTBEAT's: the one before may still show the
            # mode the pilot just left (HEARTBEAT is 1 Hz, HXL_PASS comes at once)
            self.pass_mode = None
        self.passing = passing
        if passing and self.autopilot_flies:
            self.autopilot_flies = False
            return "handed_back"
        if not passing and not self.autopilot_flies:
            self.autopilot_flies = True
            self.trim.reset()  # ArduPilot's loop is closed again; a hand-back starts afresh
            return "taken"
        return None

    def on_throttle_excess(self, value: float, now_s: float) -> None:
        """NAMED_VALUE_FLOAT HXL_THX from the bridge (it sends it while it passes). Integrated
        only while targets go out in flight: on the ground and before ArduPilot's land detector
        lets go its throttle is 0 by design, and in hexlink's landing ArduPilot must be let
        see its throttle fall to its lower limit, or its land detector never says "landed"
        (and ArduPilot then refuses the disarm: measured in the chain before this rule). Held
        while hexlink's reference moves (TRIM_REST_*): a take-over in a step keeps the offset
        of the hover before it."""
        if not self.autopilot_flies and self.trim_live and self.trim_at_rest:
            self.trim.on_excess(value, now_s)

    def on_mode(self, custom_mode: int) -> str | None:
        """The autopilot's HEARTBEAT custom_mode: ``"taken"`` when it left the passing mode."""
        if not self.passing or self.autopilot_flies:
            return None
        if self.pass_mode is None:
            self.pass_mode = custom_mode
            return None
        if custom_mode != self.pass_mode:
            self.autopilot_flies = True
            self.trim.reset()
            return "taken"
        return None

    def on_status(self, system_status: int, now_s: float) -> None:
        """ArduPilot's HEARTBEAT system_status: ArduCopter reports STANDBY while its land
        detector says landed and ACTIVE once its take-off cleared that; the first ACTIVE after
        the take-off command (at least :data:`ACTIVE_AFTER_TAKEOFF_S` after it) starts the
        targets at once instead of after :data:`TARGET_AFTER_TAKEOFF_S`."""
        # ``now_s`` is the session's clock (the wall clock in `hexlink run`), not feedback time:
        # compared with the clock at the command only (measured: comparing it with feedback
        # time never came true on the vehicle, and the targets waited the full 3 s)
        if (
            self.takeoff_clock_s is not None
            and system_status == mav.MAV_STATE_ACTIVE
            and now_s - self.takeoff_clock_s >= ACTIVE_AFTER_TAKEOFF_S
        ):
            self.autopilot_airborne = True

    def on_landed_state(self, landed_state: int) -> None:
        """ArduPilot's EXTENDED_SYS_STATE landed_state: anything but ON_GROUND (and UNDEFINED)
        after the take-off command is its land detector letting go — ArduCopter reports
        ON_GROUND exactly while its ``land_complete`` flag is set — and starts the targets."""
        if self.takeoff_clock_s is not None and landed_state not in (
            mav.MAV_LANDED_STATE_UNDEFINED,
            mav.MAV_LANDED_STATE_ON_GROUND,
        ):
            self.autopilot_airborne = True

    # -- flying along ----------------------------------------------------------------
    def takeoff(self, system_id: int, component_id: int, height_m: float, now_s: float, clock_s: float | None = None):
        """The MAV_CMD_NAV_TAKEOFF for hexlink's take-off to ``height_m`` above the arming point;
        ``now_s`` feedback time, ``clock_s`` the session's clock (default: the same)."""
        self.takeoff_sent_s, self.next_target_s = now_s, now_s + TARGET_AFTER_TAKEOFF_S
        self.takeoff_clock_s = now_s if clock_s is None else clock_s
        self.autopilot_airborne = False
        self.targets_sent = 0  # a second flight of the same session starts early too
        self.trim.reset()
        self.trim_live = False
        return mav.MAVLink_command_long_message(
            system_id, component_id, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, float(height_m)
        )

    def target(
        self,
        system_id: int,
        component_id: int,
        t_ms: int,
        t_s: float,
        ref_pos,
        ref_vel,
        ref_acc,
        airborne: bool,
        landing: bool = False,
    ):
        """The mirrored target due at feedback time ``t_s`` (``ref_pos``/``ref_vel``/``ref_acc``: the
        reference, DOF order x, y, z, pitch, roll, yaw), or None when none is due. ``landing``:
        hexlink's setpoint is on the ground — the throttle trim is off (on_throttle_excess)."""
        if landing or self.autopilot_flies or not airborne:
            self.trim_live = False
            if landing:
                self.trim.reset()
        if self.autopilot_flies or not airborne:
            return None
        if self.autopilot_airborne and self.targets_sent == 0:
            self.next_target_s = min(self.next_target_s, t_s)  # ArduPilot left "landed": now
        if t_s < self.next_target_s - 1e-9:
            return None
        # on the period's grid (20 Hz on average at any feedback rate); a gap restarts the grid
        period = 1.0 / TARGET_RATE_HZ
        self.next_target_s = self.next_target_s + period if t_s - self.next_target_s < period else t_s + period
        self.targets_sent += 1
        self.trim_live = not landing
        self.trim_at_rest = (
            math.sqrt(sum(float(v) * float(v) for v in ref_vel[:3])) <= TRIM_REST_SPEED_M_S
            and math.sqrt(sum(float(a) * float(a) for a in ref_acc[:3])) <= TRIM_REST_ACCEL_M_S2
        )
        return mav.MAVLink_set_position_target_local_ned_message(
            t_ms & 0xFFFFFFFF,
            system_id,
            component_id,
            mav.MAV_FRAME_LOCAL_NED,
            POS_VEL_YAW_MASK if landing else POS_VEL_ACC_YAW_MASK,
            float(ref_pos[0]),
            float(ref_pos[1]),
            float(ref_pos[2]) + self.trim.offset_m,
            float(ref_vel[0]),
            float(ref_vel[1]),
            float(ref_vel[2]),
            0.0 if landing else float(ref_acc[0]),
            0.0 if landing else float(ref_acc[1]),
            0.0 if landing else float(ref_acc[2]),
            float(ref_pos[5]),
            0.0,
        )
