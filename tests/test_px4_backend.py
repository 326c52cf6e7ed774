"""The daemon's PX4 back end (hexlink/service/px4/backend.py) without PX4.

The real session (DaemonSession) with the back end, fed by a fake PX4 that speaks the DDS
messages (the generated types) through a fake bus: frames, NaN and stale odometry, the
offboard/arm sequence, PX4 leaving offboard, the feedback timeout; a take-off flown through
the back end against the bundled plant; and the DDS bus itself over a loopback cyclonedds
participant.
"""

from __future__ import annotations

import logging
import math
import select
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")

from hexlink.config import load_config  # noqa: E402
from hexlink.config.build import control_params, decoupler  # noqa: E402
from hexlink.core.frames import euler_to_quat  # noqa: E402
from hexlink.core.modes import Mode  # noqa: E402
from hexlink.link.codec import Codec  # noqa: E402
from hexlink.link.codec import dialect as mav  # noqa: E402
from hexlink.link.session import GCS, DaemonSession, settings_from_config  # noqa: E402
from hexlink.service.px4 import backend as bk  # noqa: E402
from hexlink.service.px4 import msgs  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config" / "patent-hex.toml"
VS, VC, VO, ACKM = msgs.VehicleStatus, msgs.VehicleCommand, msgs.VehicleOdometry, msgs.VehicleCommandAck
PERIOD_US = 10_000  # odometry at 100 Hz, as dds_topics.yaml limits it


class FakeBus:
    def __init__(self):
        self.out: list[tuple[str, object]] = []

    def publish(self, key, sample):
        self.out.append((key, sample))

    def of(self, key):
        return [s for k, s in self.out if k == key]


class Rig:
    """Session + back end + a ground station (MAVLink bytes) + a hand-driven PX4."""

    def __init__(self, overrides=None):
        cfg = load_config(CONFIG)
        if overrides:
            cfg = cfg.model_copy(update=overrides)
        self.cfg = cfg
        self.bus = FakeBus()
        self.backend = bk.Px4Backend(
            self.bus,
            offboard_rate_hz=10.0,
            source_system_id=cfg.link.system_id,
            source_component_id=cfg.link.component_id,
        )
        self.session = DaemonSession(
            settings_from_config(cfg), decoupler(cfg), control_params(cfg), vehicle_backend=self.backend
        )
        self.backend.attach(self.session)
        self.gcs = Codec(255, 190)
        self.now_s = 0.0
        self.t_us = 1_000_000
        self.nav = VS.NAVIGATION_STATE_POSCTL
        self.armed = False
        self.gcs_in: list = []

    def odometry(
        self,
        *,
        pos=(0.0, 0.0, 0.0),
        vel=(0.0, 0.0, 0.0),
        q=(1.0, 0.0, 0.0, 0.0),
        rates=(0.0, 0.0, 0.0),
        pose_frame=VO.POSE_FRAME_NED,
        velocity_frame=VO.VELOCITY_FRAME_NED,
        sample_us=None,
        age_us=2000,
    ):
        self.t_us += PERIOD_US
        self.now_s += PERIOD_US / 1e6
        ts = self.t_us if sample_us is None else sample_us
        o = VO(
            timestamp=ts + age_us,
            timestamp_sample=ts,
            pose_frame=pose_frame,
            position=list(pos),
            q=list(q),
            velocity_frame=velocity_frame,
            velocity=list(vel),
            angular_velocity=list(rates),
        )
        self.backend.receive(bk.ODOMETRY, o, self.now_s)
        self.poll()

    def status(self):
        s = VS(
            timestamp=self.t_us,
            arming_state=VS.ARMING_STATE_ARMED if self.armed else VS.ARMING_STATE_DISARMED,
            nav_state=self.nav,
            system_id=1,
        )
        self.backend.receive(bk.STATUS, s, self.now_s)
        self.poll()

    def ack(self, command, result=ACKM.VEHICLE_CMD_RESULT_ACCEPTED, target_system=1):
        self.backend.receive(
            bk.ACK, ACKM(timestamp=self.t_us, command=command, result=result, target_system=target_system), self.now_s
        )
        self.poll()

    def send_gcs(self, msg):
        self.session.receive_bytes(GCS, self.gcs.encode(msg), self.now_s)
        self.poll()

    def poll(self):
        self.session.poll(self.now_s)
        for side, data in self.session.outgoing():
            if side == GCS:
                self.gcs_in.extend(self.gcs.decode(data))

    def arm_command(self, arm=True):
        link = self.cfg.link
        self.send_gcs(
            mav.MAVLink_command_long_message(
                link.system_id,
                link.component_id,
                mav.MAV_CMD_COMPONENT_ARM_DISARM,
                0,
                1.0 if arm else 0.0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def texts(self):
        return [m.text for m in self.gcs_in if m.get_type() == "STATUSTEXT"]

    def acks(self):
        return [
            m for m in self.gcs_in if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
        ]

    def commands(self):
        return self.bus.of(bk.COMMAND)

    def arm_fully(self):
        """The whole arm sequence PX4 would run: OFFBOARD, then armed."""
        for _ in range(20):
            self.odometry()
        self.status()
        self.arm_command()
        self.ack(VC.VEHICLE_CMD_DO_SET_MODE)
        self.nav = VS.NAVIGATION_STATE_OFFBOARD
        self.status()
        self.ack(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM)
        self.armed = True
        self.status()


def _motors(rig):
    return rig.bus.of(bk.MOTORS)


def test_no_actuator_motors_outside_offboard_but_offboard_mode_streams():
    rig = Rig()
    rig.status()  # POSCTL, disarmed
    for _ in range(100):
        rig.odometry()
    assert rig.session.counters.ticks == 100 and not _motors(rig), "PX4's own allocator owns actuator_motors"
    assert 9 <= len(rig.bus.of(bk.OFFBOARD)) <= 11, "the offboard signal flows before the switch"
    assert rig.backend.summary()["px4_motors_not_offboard"] == 100


def test_one_actuator_motors_per_odometry_all_nan_while_disarmed_and_offboard_mode_at_its_rate():
    rig = Rig()
    rig.nav = VS.NAVIGATION_STATE_OFFBOARD
    rig.status()
    n = 200  # 2 s of PX4 time at 100 Hz
    for _ in range(n):
        rig.odometry()
    motors = _motors(rig)
    assert len(motors) == n and rig.session.counters.ticks == n
    assert all(all(math.isnan(c) for c in m.control) for m in motors), "disarmed: every motor NaN (stopped)"
    ocm = rig.bus.of(bk.OFFBOARD)
    # 10 Hz of PX4's time over 2 s: 20 (± the first)
    assert 19 <= len(ocm) <= 21, len(ocm)
    assert all(
        o.direct_actuator
        and not (o.position or o.velocity or o.acceleration or o.attitude or o.body_rate or o.thrust_and_torque)
        for o in ocm
    )
    # timestamps: PX4's clock, and the sample the answer is for
    assert motors[-1].timestamp_sample == rig.t_us and motors[-1].timestamp == rig.t_us + 2000


def test_body_frd_velocity_is_rotated_to_ned():
    rig = Rig()
    yaw = math.radians(90.0)
    q = tuple(float(c) for c in euler_to_quat(0.0, 0.0, yaw))
    rig.odometry(q=q, vel=(1.0, 0.0, 0.0), velocity_frame=VO.VELOCITY_FRAME_BODY_FRD)
    v = rig.session.feedback.velocity_ned_m_s
    # nose east (yaw 90°): forward is east
    assert (
        v[0] == pytest.approx(0.0, abs=1e-6)
        and v[1] == pytest.approx(1.0, abs=1e-6)
        and v[2] == pytest.approx(0.0, abs=1e-6)
    )


@pytest.mark.parametrize(
    "bad",
    [
        {"pose_frame": VO.POSE_FRAME_FRD},
        {"velocity_frame": VO.VELOCITY_FRAME_FRD},
        {"pos": (math.nan, 0.0, 0.0)},
        {"q": (math.nan, 0.0, 0.0, 0.0)},
        {"rates": (0.0, math.inf, 0.0)},
        {"age_us": 200_000},  # published 0.2 s after its sample: stale
    ],
)
def test_bad_odometry_is_rejected_counted_and_still_answered(bad):
    rig = Rig()
    rig.nav = VS.NAVIGATION_STATE_OFFBOARD
    rig.status()
    for _ in range(5):
        rig.odometry()
    ticks, rejected = rig.session.counters.ticks, rig.session.counters.feedback_rejected
    rig.odometry(**bad)
    assert rig.session.counters.ticks == ticks, "no tick on a bad sample"
    assert rig.session.counters.feedback_rejected == rejected + 1
    assert len(_motors(rig)) == 6, "answered all the same (PX4 in lockstep waits for it)"


def test_tick_time_counts_from_the_first_sample_and_a_restart_starts_again():
    rig = Rig()
    rig.t_us = 1_797_350_266_058_191  # the agent's Unix time in µs (PX4's timesync on)
    rig.odometry()
    t_first = rig.session.feedback.time_s
    rig.odometry()
    assert rig.session.feedback.time_s - t_first == pytest.approx(PERIOD_US / 1e6)
    assert t_first < 1.0, "small enough for MAVLink's uint32 time_boot_ms"
    rig.t_us = 5_000_000  # PX4 restarted: its clock from 5 s
    rig.odometry()
    assert rig.session.counters.extra["px4_clock_restart"] == 1 and rig.session.counters.ticks == 3


def test_repeated_or_older_sample_is_stale():
    rig = Rig()
    rig.odometry()
    last = rig.t_us
    rig.odometry(sample_us=last)  # the same sample again
    rig.odometry(sample_us=last - PERIOD_US)
    assert rig.session.counters.ticks == 1
    assert rig.session.counters.extra["px4_odometry_stale"] == 2 and rig.session.counters.feedback_rejected == 2


def test_arm_goes_offboard_then_arms_and_only_then_commands_motors():
    rig = Rig()
    for _ in range(20):
        rig.odometry()
    rig.status()
    rig.arm_command()
    cmds = rig.commands()
    assert [(c.command, c.param1, c.param2) for c in cmds] == [(176, 1.0, 6.0)], "DO_SET_MODE custom OFFBOARD first"
    c = cmds[0]
    assert c.target_system == 1 and c.target_component == 1 and c.from_external
    assert c.source_system == rig.cfg.link.system_id and c.source_component == rig.cfg.link.component_id
    assert not rig.acks(), "the ground station waits"
    rig.ack(VC.VEHICLE_CMD_DO_SET_MODE)
    assert len(rig.commands()) == 1, "accepted, but not in OFFBOARD yet"
    rig.nav = VS.NAVIGATION_STATE_OFFBOARD
    rig.status()
    assert [(c.command, c.param1) for c in rig.commands()[1:]] == [(400, 1.0)], "in OFFBOARD: then arm"
    n_before = len(_motors(rig))
    rig.ack(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM)
    assert rig.session.mode is Mode.DISARMED, "PX4 acknowledged, but its status does not say armed yet"
    rig.odometry()
    assert n_before == 0 and len(_motors(rig)) == 1, "ActuatorMotors from the switch to OFFBOARD on"
    assert all(math.isnan(x) for x in _motors(rig)[-1].control)
    rig.armed = True
    rig.status()
    assert rig.session.mode is Mode.IDLE
    assert [a.result for a in rig.acks()] == [mav.MAV_RESULT_ACCEPTED]
    rig.odometry()
    m = _motors(rig)[-1].control
    model = decoupler(rig.cfg)
    idle = model.omega_min_rad_s / model.omega_max_rad_s
    assert m[:6] == pytest.approx([idle] * 6, rel=1e-6), "IDLE: Ω_min / Ω_max on rotors 1..6"
    assert all(math.isnan(x) for x in m[6:]), "rotors 7..12 unused: NaN"


def test_a_lost_offboard_ack_does_not_stop_the_arm():
    rig = Rig()
    rig.odometry()
    rig.status()
    rig.arm_command()
    rig.nav = VS.NAVIGATION_STATE_OFFBOARD  # PX4 switched; its ack never arrived
    rig.status()
    assert [c.command for c in rig.commands()] == [176, 400]
    rig.ack(VC.VEHICLE_CMD_COMPONENT_ARM_DISARM)
    rig.armed = True
    rig.status()
    assert rig.session.mode is Mode.IDLE and len(rig.commands()) == 2


def test_an_unanswered_arm_step_is_sent_again_every_half_second_of_px4_time_at_most_five_times():
    rig = Rig()
    rig.odometry()
    rig.status()
    rig.arm_command()
    for _ in range(49):
        rig.odometry()
    assert len(rig.commands()) == 1
    rig.odometry()  # 0.5 s of PX4 time after the first
    assert [c.command for c in rig.commands()] == [176, 176]
    for _ in range(500):
        rig.odometry()
    assert len(rig.commands()) == 5 and rig.session.counters.extra["px4_command_retries"] == 4


def test_refused_offboard_refuses_the_arm():
    rig = Rig()
    for _ in range(5):
        rig.odometry()
    rig.status()
    rig.arm_command()
    rig.ack(VC.VEHICLE_CMD_DO_SET_MODE, ACKM.VEHICLE_CMD_RESULT_DENIED)
    assert [a.result for a in rig.acks()] == [mav.MAV_RESULT_DENIED]
    assert len(rig.commands()) == 1, "no arm command after a refused OFFBOARD"
    assert rig.session.mode is Mode.DISARMED
    assert any("refused arm" in t for t in rig.texts()), rig.texts()


def test_an_ack_for_another_system_is_ignored():
    rig = Rig()
    rig.odometry()
    rig.status()
    rig.arm_command()
    rig.ack(VC.VEHICLE_CMD_DO_SET_MODE, target_system=42)
    assert len(rig.commands()) == 1


def test_px4_leaving_offboard_is_the_autopilot_disarmed_path(caplog):
    rig = Rig()
    rig.arm_fully()
    assert rig.session.mode is Mode.IDLE
    rig.odometry()
    assert not math.isnan(_motors(rig)[-1].control[0])
    rig.nav = VS.NAVIGATION_STATE_AUTO_LOITER  # PX4's failsafe: Hold
    with caplog.at_level(logging.WARNING, logger="hexlink.px4"):
        rig.status()
    assert rig.session.mode is Mode.DISARMED
    assert "IDLE->DISARMED: autopilot disarmed" in rig.texts(), rig.texts()
    assert any("left OFFBOARD" in r.message and "AUTO_LOITER" in r.message for r in caplog.records), caplog.text
    n = len(_motors(rig))
    rig.odometry()
    assert len(_motors(rig)) == n, "never command motors PX4 has not armed in OFFBOARD (PX4's own modes own them)"


def test_px4_disarming_is_the_autopilot_disarmed_path(caplog):
    rig = Rig()
    rig.arm_fully()
    rig.armed = False
    with caplog.at_level(logging.WARNING, logger="hexlink.px4"):
        rig.status()
    assert rig.session.mode is Mode.DISARMED and "IDLE->DISARMED: autopilot disarmed" in rig.texts()
    assert any("PX4 disarmed" in r.message for r in caplog.records)


def test_session_armed_but_px4_not_withholds_and_counts():
    rig = Rig()
    rig.arm_fully()
    rig.backend.px4_armed = False  # as if PX4's status were late: the back end's own view wins
    rig.odometry()
    assert all(math.isnan(x) for x in _motors(rig)[-1].control)
    assert rig.session.counters.extra["px4_motors_withheld"] == 1


def test_disarm_is_forwarded():
    rig = Rig()
    rig.arm_fully()
    rig.arm_command(arm=False)
    assert (rig.commands()[-1].command, rig.commands()[-1].param1) == (400, 0.0)
    assert rig.session.mode is Mode.DISARMED


def test_odometry_silence_is_the_feedback_failsafe_and_the_offboard_stream_stops():
    rig = Rig()
    rig.arm_fully()
    # take off so the failsafe is the flying one
    link = rig.cfg.link
    rig.send_gcs(
        mav.MAVLink_set_position_target_local_ned_message(
            0, link.system_id, link.component_id, mav.MAV_FRAME_LOCAL_NED, 3576, 0, 0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    rig.odometry()
    assert rig.session.mode is Mode.FLYING
    rig.now_s += rig.cfg.failsafe.feedback_timeout_s + 0.01
    rig.poll()
    assert rig.session.mode is Mode.FAILSAFE and any("feedback lost" in t for t in rig.texts())
    n_motors, n_ocm = len(_motors(rig)), len(rig.bus.of(bk.OFFBOARD))
    for _ in range(100):  # odometry back, 1 s of PX4 time: the "stop" failsafe answers nothing
        rig.odometry()
    assert rig.cfg.failsafe.action == "stop"
    assert len(_motors(rig)) == n_motors and len(rig.bus.of(bk.OFFBOARD)) == n_ocm, (
        "no motors and no OffboardControlMode: PX4's offboard-loss failsafe takes over"
    )


class FakePx4Sim:
    """PX4 in lockstep in miniature: each ActuatorMotors moves the plant one period and yields
    the next odometry (true state, NED); arms on command."""

    def __init__(self, cfg):
        from sitl.plant import Plant

        sim = cfg.sim.model_copy(update={"feedback_rate_hz": 100.0})
        self.plant = Plant(cfg.vehicle, sim)
        self.omega_max = cfg.vehicle.omega_max_rad_s
        self.pending: list = []

    def odometry(self):
        s = self.plant.state
        t = 1_000_000 + round(self.plant.t_s * 1e6)
        return VO(
            timestamp=t + 1000,
            timestamp_sample=t,
            pose_frame=1,
            position=list(s[0:3]),
            q=list(s[6:10]),
            velocity_frame=1,
            velocity=list(s[3:6]),
            angular_velocity=list(s[10:13]),
        )


def test_take_off_through_the_back_end_on_the_bundled_plant():
    cfg = load_config(CONFIG)
    sim = FakePx4Sim(cfg)
    rig = Rig()
    link = rig.cfg.link

    class Bus(FakeBus):
        def publish(self, key, sample):
            super().publish(key, sample)
            if key == bk.MOTORS:
                c = [0.0 if math.isnan(x) else x for x in sample.control[:6]]
                sim.plant.set_command([x * sim.omega_max for x in c])
                sim.plant.step_feedback_period()
            elif key == bk.COMMAND:
                sim.pending.append(sample)

    rig.bus = rig.backend.bus = Bus()
    heights = []
    for k in range(100 * 8):  # 8 s at 100 Hz
        o = sim.odometry()
        rig.now_s = sim.plant.t_s
        n = len(_motors(rig))
        rig.backend.receive(bk.ODOMETRY, o, rig.now_s)
        if len(_motors(rig)) == n:  # not in OFFBOARD: PX4's own allocator paces (motors off, disarmed)
            sim.plant.set_command([0.0] * 6)
            sim.plant.step_feedback_period()
        rig.poll()
        if k % 20 == 0:
            rig.status()
        if k == 50:
            rig.arm_command()
        if k == 100:
            rig.send_gcs(
                mav.MAVLink_set_position_target_local_ned_message(
                    0,
                    link.system_id,
                    link.component_id,
                    mav.MAV_FRAME_LOCAL_NED,
                    3576,
                    0,
                    0,
                    -2.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        while sim.pending:
            cmd = sim.pending.pop(0)
            if cmd.command == VC.VEHICLE_CMD_DO_SET_MODE:
                rig.nav = VS.NAVIGATION_STATE_OFFBOARD
            elif cmd.command == VC.VEHICLE_CMD_COMPONENT_ARM_DISARM:
                rig.armed = cmd.param1 == 1.0
            rig.status()
            rig.ack(cmd.command)
        heights.append(-sim.plant.state[2])
    assert rig.session.mode is Mode.FLYING, rig.texts()
    assert rig.session.counters.ticks == 800 and len(_motors(rig)) > 600, "one per tick from OFFBOARD on"
    assert abs(heights[-1] - 2.0) < 0.05, f"at {heights[-1]:.3f} m after 7 s (set 2 m)"
    assert max(heights) < 2.2, "no big overshoot"


def test_dds_bus_loopback_round_trip():
    """The cyclonedds bus on loopback: a peer participant's odometry wakes the bus's fd and is
    taken; the bus's ActuatorMotors reach the peer."""
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    domain = 17  # not PX4's 0
    bus = bk.DdsBus(domain, "hexlinktest", loopback_only=True)
    try:
        peer = DomainParticipant(domain)
        odo_w = DataWriter(
            peer, Topic(peer, bk.topic_name(bk.ODOMETRY, "hexlinktest"), VO), qos=Qos(Policy.Reliability.Reliable(0))
        )
        mot_r = DataReader(
            peer,
            Topic(peer, bk.topic_name(bk.MOTORS, "hexlinktest"), msgs.ActuatorMotors),
            qos=Qos(Policy.Reliability.BestEffort),
        )
        assert bk.topic_name(bk.STATUS, "hexlinktest") == "rt/hexlinktest/fmu/out/vehicle_status_v2"
        got, deadline = [], time.monotonic() + 15.0
        while not got and time.monotonic() < deadline:
            odo_w.write(VO(timestamp=5, timestamp_sample=4, pose_frame=1, q=[1.0, 0, 0, 0]))
            r, _, _ = select.select([bus.fileno()], [], [], 0.2)
            if r:
                got = [(k, s) for k, s, _ in bus.take()]
        assert got and got[0][0] == bk.ODOMETRY and got[0][1].timestamp_sample == 4, got
        back, deadline = [], time.monotonic() + 15.0
        while not back and time.monotonic() < deadline:
            bus.publish(bk.MOTORS, msgs.ActuatorMotors(timestamp=7, control=[0.5] + [math.nan] * 11))
            time.sleep(0.1)
            back = mot_r.take(N=10)
        assert back and back[0].control[0] == 0.5 and math.isnan(back[0].control[1])
    finally:
        bus.close()


def test_the_daemon_on_px4_dds_ticks_on_odometry_over_loopback_dds():
    """``[link] vehicle = "px4-dds"``: the daemon's loop joins DDS instead of opening a vehicle
    link; a peer participant playing PX4 (vehicle_status in OFFBOARD, odometry) gets one
    ActuatorMotors per odometry sample (all NaN: disarmed) and the OffboardControlMode stream;
    the ground station (MAVLink, UDP) is unchanged."""
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from hexlink.service.daemon import Daemon
    from sitl.mission import free_udp_port

    ns, domain = "hexlinkd", 19
    cfg = load_config(CONFIG)
    cfg = cfg.model_copy(
        update={
            "link": cfg.link.model_copy(
                update={"vehicle": "px4-dds", "gcs_url": f"udpout:127.0.0.1:{free_udp_port()}"}
            ),
            "px4": cfg.px4.model_copy(update={"domain_id": domain, "namespace": ns}),
        }
    )
    with Daemon(cfg) as d:
        assert d.backend is not None and d.vehicle.describe() == f"px4-dds:domain={domain},namespace={ns}"
        peer = DomainParticipant(domain)
        rel = Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(50))
        odo_w = DataWriter(peer, Topic(peer, bk.topic_name(bk.ODOMETRY, ns), VO), qos=rel)
        st_w = DataWriter(peer, Topic(peer, bk.topic_name(bk.STATUS, ns), VS), qos=rel)
        mot_r = DataReader(peer, Topic(peer, bk.topic_name(bk.MOTORS, ns), msgs.ActuatorMotors), qos=rel)
        ocm_r = DataReader(peer, Topic(peer, bk.topic_name(bk.OFFBOARD, ns), msgs.OffboardControlMode), qos=rel)
        deadline = time.monotonic() + 20.0
        while not mot_r.read(N=1) and time.monotonic() < deadline:  # until the two sides matched
            st_w.write(
                VS(
                    timestamp=1_000_000,
                    arming_state=VS.ARMING_STATE_DISARMED,
                    nav_state=VS.NAVIGATION_STATE_OFFBOARD,
                    system_id=1,
                )
            )
            odo_w.write(
                VO(
                    timestamp=1_000_000,
                    timestamp_sample=1_000_000,
                    pose_frame=1,
                    velocity_frame=1,
                    q=[1.0, 0.0, 0.0, 0.0],
                )
            )
            for _ in range(10):
                d.poll(0.01)
        assert mot_r.read(N=1), "no ActuatorMotors from the daemon within 20 s"
        mot_r.take(N=1000)
        ticks0 = d.counters.ticks
        n = 50
        for k in range(n):  # 0.5 s of PX4 time at 100 Hz
            ts = 2_000_000 + k * PERIOD_US
            odo_w.write(
                VO(timestamp=ts + 1000, timestamp_sample=ts, pose_frame=1, velocity_frame=1, q=[1.0, 0.0, 0.0, 0.0])
            )
            for _ in range(20):
                d.poll(0.005)
                if d.counters.ticks > ticks0 + k:
                    break
        for _ in range(40):
            d.poll(0.005)
        got = mot_r.take(N=1000)
        assert d.counters.ticks - ticks0 == n, f"one tick per odometry sample: {d.counters.ticks - ticks0} of {n}"
        assert len(got) == n and all(all(math.isnan(c) for c in m.control) for m in got)
        assert [m.timestamp_sample for m in got] == [2_000_000 + k * PERIOD_US for k in range(n)]
        ocm = ocm_r.take(N=1000)
        assert ocm and all(o.direct_actuator for o in ocm)
        summary = d.counter_summary()
        assert summary["px4_actuator_motors"] >= n and summary["px4_latency_us_n"] >= n
