"""PX4 SITL on hexlink's PX4 face, read over uXRCE-DDS by a Python cyclonedds participant using
the generated types (hexlink/service/px4/msgs.py): PX4 → uxrce_dds_client → Micro XRCE-DDS
Agent → DDS → Python.

Needs ``$HEXLINK_PX4_SITL``, ``$HEXLINK_XRCE_AGENT`` (with Debian's Fast-DDS runtime) and
cyclonedds; skips with the reason otherwise. The Python participant is confined to loopback
(its own interface list and a unicast peer, no multicast). Measures the rate PX4 delivers
``/fmu/out/vehicle_odometry`` per second of simulated time (dds_topics.yaml limits it to
100 Hz) and prints it.
"""

from __future__ import annotations

import importlib.util
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from e2e import spread
from e2e.px4 import (
    CONFIG,
    Px4Sitl,
    Px4Unavailable,
    XrceAgent,
    find_agent,
    find_px4,
    free_instance,
    private_workdir,
)
from hexlink.config import load_config
from sitl.px4_face import Px4Face, Px4FaceConfig

YAW_DEG = 30.0
#: loopback only: our interface, a unicast peer on it, no multicast
CYCLONE_LOOPBACK = (
    '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/>'
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers>"
    '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
    "<MaxAutoParticipantIndex>20</MaxAutoParticipantIndex><SPDPInterval>1s</SPDPInterval>"
    "</Discovery></Domain></CycloneDDS>"
)
WANT = ("/fmu/out/vehicle_odometry", "/fmu/out/vehicle_status")


@dataclass
class DdsChain:
    face: Px4Face
    sitl: Px4Sitl
    readers: dict  # yaml topic → DataReader
    rate_limits: dict  # yaml topic → Hz or None


@pytest.fixture(scope="module")
def dds_chain() -> Iterator[DdsChain]:
    if importlib.util.find_spec("cyclonedds") is None:
        pytest.skip("cyclonedds not importable (optional extra hexlink[px4])")
    try:
        binary, etc = find_px4()
        agent = find_agent()
        if free_instance() != 0:
            raise Px4Unavailable("PX4 instance 0's ports are taken (the DDS topics of other instances are namespaced)")
    except Px4Unavailable as exc:
        pytest.skip(str(exc))
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from hexlink.service.px4 import msgs

    cfg = load_config(CONFIG)
    scenario = cfg.sim.scenario.model_copy(update={"initial_euler_deg": (0.0, 0.0, YAW_DEG)})
    work = private_workdir("px4dds")
    sitl = Px4Sitl(work, binary, etc, instance=0)
    face = Px4Face(cfg, "127.0.0.1", sitl.sim_port, face=Px4FaceConfig(), scenario=scenario)
    qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1000))
    stop = threading.Event()
    with face:
        thread = threading.Thread(target=face.run, kwargs={"stop_event": stop, "poll_s": 0.02}, name="px4-face")
        thread.start()
        try:
            with XrceAgent(agent, work, 8888), sitl:
                # join DDS once the agent's participant exists (it announces itself on its own
                # interfaces; ours is confined to loopback and finds it by unicast)
                if not sitl.wait_for("Simulator connected", 60.0):
                    pytest.fail(f"PX4 did not connect to the face:\n{sitl.log_text()[-2000:]}")
                domain = Domain(0, CYCLONE_LOOPBACK)
                dp = DomainParticipant(0)
                readers, limits = {}, {}
                for key in WANT:
                    name, cls, rate = msgs.TOPICS[key]
                    readers[key] = DataReader(dp, Topic(dp, name, cls), qos=qos)
                    limits[key] = rate
                yield DdsChain(face, sitl, readers, limits)
                del readers, dp, domain
        finally:
            stop.set()
            thread.join(10)


def _collect(chain: DdsChain, key: str, until) -> list:
    out = []
    while not until(out):
        out.extend(chain.readers[key].take(N=1000))
        time.sleep(0.002)
    return out


def test_vehicle_odometry_reaches_python_with_the_generated_types(dds_chain):
    chain = dds_chain
    assert chain.sitl.wait_for("Simulator connected", 60.0), chain.sitl.log_text()[-2000:]
    deadline = time.monotonic() + 120.0
    first = _collect(chain, "/fmu/out/vehicle_odometry", lambda got: got or time.monotonic() > deadline)
    assert first, f"no vehicle_odometry over DDS in 120 s:\n{chain.sitl.log_text()[-2000:]}"
    # let the estimator settle, then look at a sample
    session = chain.face.session
    t_settle = session.plant.t_s + 10.0
    _collect(
        chain, "/fmu/out/vehicle_odometry", lambda got: session.plant.t_s >= t_settle or time.monotonic() > deadline
    )
    odo = _collect(chain, "/fmu/out/vehicle_odometry", lambda got: got or time.monotonic() > deadline)[-1]
    assert odo.pose_frame == odo.POSE_FRAME_NED and odo.velocity_frame == odo.VELOCITY_FRAME_NED, odo
    assert math.hypot(*odo.position[:2]) < 0.5 and abs(odo.position[2]) < 0.5, f"at the origin: {odo.position}"
    w, x, y, z = odo.q
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    spread.record(__file__, "at rest", {"odometry yaw error deg": yaw - YAW_DEG})
    assert abs(yaw - YAW_DEG) < 3.0, f"odometry yaw {yaw:.1f}° vs the plant's {YAW_DEG}°"
    assert max(abs(v) for v in odo.velocity) < 0.2 and max(abs(v) for v in odo.angular_velocity) < 0.05, odo
    status = _collect(chain, "/fmu/out/vehicle_status", lambda got: got or time.monotonic() > deadline)
    assert status, "vehicle_status over DDS (versioned topic name)"
    s = status[-1]
    assert s.arming_state == s.ARMING_STATE_DISARMED and s.pre_flight_checks_pass, (
        f"arming {s.arming_state}, pre-flight {s.pre_flight_checks_pass}"
    )


def test_vehicle_odometry_rate_per_simulated_second(dds_chain):
    chain = dds_chain
    session = chain.face.session
    assert session is not None, "PX4 connected"
    key = "/fmu/out/vehicle_odometry"
    chain.readers[key].take(N=100000)  # drop the backlog
    t0_sim, t0_wall = session.plant.t_s, time.monotonic()
    got = _collect(chain, key, lambda g: session.plant.t_s - t0_sim >= 20.0 or time.monotonic() - t0_wall > 60.0)
    sim_s, wall_s = session.plant.t_s - t0_sim, time.monotonic() - t0_wall
    rate = len(got) / sim_s
    print(f"\nvehicle_odometry over DDS: {len(got)} samples in {sim_s:.2f} s simulated ({wall_s:.2f} s wall, "
          f"{sim_s / wall_s:.1f}x real time): {rate:.1f} Hz of simulated time, {len(got) / wall_s:.0f} /s wall; "
          f"dds_topics.yaml rate_limit {chain.rate_limits[key]} Hz")  # fmt: skip
    limit = chain.rate_limits[key]
    spread.record(__file__, "at rest", {"odometry Hz": rate, "rate limit Hz": limit})
    assert sim_s >= 5.0, f"the simulation advanced only {sim_s:.2f} s"
    assert 0.5 * limit < rate <= 1.05 * limit, f"{rate:.1f} Hz vs the {limit} Hz rate limit"
