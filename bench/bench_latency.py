"""Latency of the daemon's control tick, from feedback arrival to actuator departure (issue 4, "Measure").

Run from the repository root:

    /tmp/venv/bin/python bench/bench_latency.py [--quick] [--n N] [--seconds S] [--config FILE]

Three responders run as separate processes, each on its own loopback UDP port, and one
driver (this process) feeds them the vehicle link's feedback datagram — LOCAL_POSITION_NED +
ATTITUDE_QUATERNION in one datagram, as the simulator sends it — with values of a hover at
z = −2 m (small deterministic noise):

- ``echo``: sends every datagram straight back, unparsed. Its round trip is the cost of the
  measurement itself: two ``sendto``, two loopback deliveries, two process wake-ups.
- ``floor``: the minimal MAVLink responder — :class:`hexlink.link.codec.Codec` (pymavlink's
  generated ``MAVLink`` class) parses the datagram and each ATTITUDE_QUATERNION is answered
  with a fixed SET_ACTUATOR_CONTROL_TARGET (only ``time_usec`` echoed, so replies can be
  matched). It waits in ``selectors`` like the daemon.
- ``daemon``: the real :class:`hexlink.service.daemon.Daemon` (the object ``hexlink run`` builds; no
  tlog or tick log, as in the shipped configs), armed through its ground-station link
  (HEARTBEAT, MAV_CMD_COMPONENT_ARM_DISARM, SET_POSITION_TARGET_LOCAL_NED to z = −2 m) and
  checked to be FLYING, so every tick runs the six controllers and the decoupler.

Two numbers per responder, measured the same way for floor and daemon:

- **external** (preferred): the driver's round trip, ``perf_counter_ns`` just before
  ``sendto`` to just after ``recvfrom`` of the matching reply. It includes the driver's and
  the kernel's share; that share is what ``echo`` measures, so "net" = round trip − echo's
  median estimates arrival → departure inside the responder.
- **internal**: inside the responder, ``perf_counter_ns`` when ``recvfrom`` has returned the
  feedback datagram to just before ``sendto`` of the actuator datagram (for the daemon: its
  vehicle link's ``receive`` and ``send`` wrapped in this process). Stamping *after*
  ``sendto`` would be wrong on a small machine: the loopback send wakes the driver, which
  may run before the responder takes its stamp.

Phase 0 (in process, no sockets): µs per call of ``controller_step``, ``decoupler_step`` and
one whole flying tick of the daemon on the decoded feedback pair. Phase 1 (ping-pong): one
datagram in flight at a time, round-robin echo → floor → daemon, so
machine noise hits all three alike; ``--n`` round trips each. Phase 2 (sustained): feedback at
1 kHz for ``--seconds`` (60; 5 with ``--quick``) to floor and daemon (offset by half a
period); every tick must be answered, p99 of the latency. With ``HEXLINK_BENCH_PROFILE=FILE``
the daemon process runs under cProfile and
writes its stats to FILE (timings are then meaningless). Timing only — nothing is asserted
(STYLE.md); the shared 2-core machine makes p99 noisy, so repeat and compare medians.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexlink.link.codec import Codec  # noqa: E402
from hexlink.link.codec import dialect as mav

VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1
GCS_SYSTEM, GCS_COMPONENT = 255, 190
HOVER_Z_M = -2.0
MSG_ID_ACTUATOR = mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET


def _msgid(frame: bytes) -> int:
    """Message id of a MAVLink 2 frame (bytes 7–9, little-endian); −1 if not MAVLink 2."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return -1
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def _dump(path: str, samples: list[int]) -> None:
    Path(path).write_text(json.dumps(samples))


# ---------------------------------------------------------------------------- responders


def role_echo(port: int, out: str) -> None:
    s = _udp(port)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    samples: list[int] = []
    s.settimeout(0.05)
    while not stop:
        try:
            data, addr = s.recvfrom(65535)
        except (TimeoutError, socket.timeout):
            continue
        samples.append(0)  # nothing happens between arrival and departure
        s.sendto(data, addr)
    _dump(out, samples)


def role_floor(port: int, out: str) -> None:
    """The minimal pymavlink responder: parse each datagram, answer each ATTITUDE_QUATERNION."""
    s = _udp(port)  # 4 MiB receive buffer, as the daemon's UdpLink
    s.setblocking(False)
    sel = selectors.DefaultSelector()
    sel.register(s, selectors.EVENT_READ)
    codec = Codec(191, 191)
    controls = [0.5] * 6 + [0.0, 0.0]
    att_id = mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    samples: list[int] = []
    now = time.perf_counter_ns
    while not stop:
        if not sel.select(0.05):
            continue
        while True:
            try:
                data, addr = s.recvfrom(65535)
            except BlockingIOError:
                break
            t0 = now()
            for m in codec.decode(data):
                if m.get_msgId() == att_id:
                    reply = mav.MAVLink_set_actuator_control_target_message(
                        m.time_boot_ms * 1000, 0, VEHICLE_SYSTEM, VEHICLE_COMPONENT, controls
                    )
                    data = codec.encode(reply)
                    samples.append(now() - t0)  # departure: handed to the kernel next
                    s.sendto(data, addr)
    _dump(out, samples)


class _TimingHooks:
    """Daemon hooks: recv → send time of every actuator datagram on the vehicle link."""

    def __init__(self) -> None:
        self.samples: list[int] = []
        self.t_in = 0
        self.states: set[str] = set()
        self._now = time.perf_counter_ns

    def wrap(self, link) -> None:
        """Stamp each vehicle datagram as ``recvfrom`` hands it over, before any decoding."""
        receive, now = link.receive, self._now

        def timed_receive(*args, **kwargs):
            for item in receive(*args, **kwargs):
                self.t_in = now()
                yield item

        link.receive = timed_receive

        send = link.send

        def timed_send(data, *args, **kwargs):
            t_out = now()  # departure: the datagram is handed to the kernel
            ok = send(data, *args, **kwargs)
            if _msgid(data) == MSG_ID_ACTUATOR:
                self.samples.append(t_out - self.t_in)
            return ok

        link.send = timed_send

    def frame_in(self, from_gcs: bool, data: bytes) -> None:
        pass

    def frame_out(self, from_gcs: bool, data: bytes) -> None:
        pass

    def tick(self, session, fb, result) -> None:
        pass

    def loop(self, daemon) -> None:
        pass


def role_daemon(config: str, vehicle_port: int, gcs_port: int, out: str) -> None:
    import logging

    from hexlink.config import load_config
    from hexlink.service.daemon import Daemon

    logging.basicConfig(level=getattr(logging, os.environ.get("HEXLINK_BENCH_LOG", "WARNING")), stream=sys.stderr)
    cfg = load_config(config)
    hooks = _TimingHooks()
    daemon = Daemon(
        cfg, vehicle_url=f"udpout:127.0.0.1:{vehicle_port}", gcs_url=f"udpout:127.0.0.1:{gcs_port}", hooks=hooks
    )
    signal.signal(signal.SIGTERM, lambda *_: setattr(daemon, "stop_requested", "SIGTERM"))
    profile_path = os.environ.get("HEXLINK_BENCH_PROFILE")  # cProfile the daemon process
    with daemon:
        hooks.wrap(daemon.vehicle)
        if profile_path:
            import cProfile

            cProfile.runctx("daemon.run()", globals(), {"daemon": daemon}, profile_path)
        else:
            daemon.run()
    Path(out).write_text(json.dumps(hooks.samples))
    summary = daemon.counter_summary() if hasattr(daemon, "counter_summary") else dict(vars(daemon.counters))
    print(json.dumps({"state": daemon.state.value, **summary}, default=str), file=sys.stderr)


# ---------------------------------------------------------------------------- driver


class Feed:
    """Feedback datagrams of a hover at z = −2 m (what the simulator would send)."""

    def __init__(self, seed: int = 4):
        self.codec = Codec(VEHICLE_SYSTEM, VEHICLE_COMPONENT)
        self.rng = random.Random(seed)

    def datagram(self, t_ms: int, z: float = HOVER_Z_M) -> bytes:
        g = self.rng.gauss
        roll, pitch, yaw = 0.002 * g(0, 1), 0.002 * g(0, 1), 0.002 * g(0, 1)
        cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
        pos = mav.MAVLink_local_position_ned_message(
            t_ms, 0.003 * g(0, 1), 0.003 * g(0, 1), z + 0.003 * g(0, 1), 0.01 * g(0, 1), 0.01 * g(0, 1), 0.01 * g(0, 1)
        )
        att = mav.MAVLink_attitude_quaternion_message(
            t_ms, *q, 0.01 * g(0, 1), 0.01 * g(0, 1), 0.01 * g(0, 1), [0.0] * 4
        )
        return self.codec.encode(pos) + self.codec.encode(att)


class Target:
    """One responder as the driver sees it: its socket, process and samples."""

    def __init__(self, name: str, sock: socket.socket, proc: subprocess.Popen, out: str):
        self.name, self.sock, self.proc, self.out = name, sock, proc, out
        self.peer: tuple[str, int] | None = None
        self.pingpong: list[int] = []
        self.sustained: list[int] = []
        self.sent = 0
        self.answered = 0
        self.internal: list[int] = []


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    s.bind(("127.0.0.1", port))
    return s


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--role", *args], cwd=ROOT)


def _reply_time_usec(codec: Codec, data: bytes) -> int | None:
    """time_usec of the SET_ACTUATOR_CONTROL_TARGET in ``data``; None for anything else."""
    if _msgid(data) != MSG_ID_ACTUATOR:
        return None
    for m in codec.decode(data):
        if m.get_msgId() == MSG_ID_ACTUATOR:
            return m.time_usec
    return None


class Bench:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.tmp = Path(tempfile.mkdtemp(prefix="hexlink-bench-latency-"))
        self.feed = Feed()
        self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        self.reply_codec = Codec(0, 0)
        self.targets: list[Target] = []
        self.gcs_sock: socket.socket | None = None
        self.gcs_peer: tuple[str, int] | None = None
        self.gcs_texts: list[str] = []
        self.gcs_acks: list[int] = []
        self.t_ms = 1000
        self.next_gcs_heartbeat = 0.0

    # -- set-up ------------------------------------------------------------------------------
    def start(self) -> None:
        for name in ("echo", "floor"):
            port = self._free_port()
            sock = _udp()
            out = str(self.tmp / f"{name}.json")
            proc = _spawn(name, str(port), out)
            t = Target(name, sock, proc, out)
            t.peer = ("127.0.0.1", port)
            self.targets.append(t)
        vsock, self.gcs_sock = _udp(), _udp()
        out = str(self.tmp / "daemon.json")
        proc = _spawn("daemon", self.args.config, str(vsock.getsockname()[1]), str(self.gcs_sock.getsockname()[1]), out)
        self.daemon = Target("daemon", vsock, proc, out)
        self.targets.append(self.daemon)
        for t in self.targets:
            t.sock.settimeout(1.0)
        self._wait_ready()
        self._arm_and_take_off()

    @staticmethod
    def _free_port() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + 30.0
        for t in self.targets[:2]:  # echo, floor: answer a probe
            while True:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{t.name} did not answer")
                t.sock.sendto(self.feed.datagram(self.t_ms), t.peer)
                try:
                    t.sock.settimeout(0.2)
                    t.sock.recvfrom(65535)
                    break
                except (TimeoutError, socket.timeout):
                    continue
        # the daemon announces itself with HEARTBEATs on both links
        self.daemon.sock.settimeout(30.0)
        _, self.daemon.peer = self.daemon.sock.recvfrom(65535)
        self.gcs_sock.settimeout(30.0)
        _, self.gcs_peer = self.gcs_sock.recvfrom(65535)
        self.gcs_sock.setblocking(False)

    def _gcs_send(self, msg) -> None:
        self.gcs_sock.sendto(self.codec.encode(msg), self.gcs_peer)

    def drain_gcs(self) -> None:
        """Read what the daemon sent the ground station; keep our HEARTBEAT going at 1 Hz."""
        t = time.monotonic()
        if t >= self.next_gcs_heartbeat:
            self.next_gcs_heartbeat = t + 1.0
            self._gcs_send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        while True:
            try:
                data, _ = self.gcs_sock.recvfrom(65535)
            except BlockingIOError:
                return
            for m in self.codec.decode(data):
                if m.get_type() == "STATUSTEXT":
                    self.gcs_texts.append(m.text)
                elif m.get_type() == "COMMAND_ACK":
                    self.gcs_acks.append(m.result)

    def _tick_daemon(self, z: float) -> None:
        """One feedback datagram to the daemon and its answer (not timed)."""
        d = self.daemon
        self.t_ms += 4
        d.sock.settimeout(1.0)
        d.sock.sendto(self.feed.datagram(self.t_ms, z), d.peer)
        while _reply_time_usec(self.reply_codec, d.sock.recvfrom(65535)[0]) != self.t_ms * 1000:
            pass

    def _arm_and_take_off(self) -> None:
        """Arm on the ground (z = 0), set z = −2 m, then feed hover there: the daemon flies.

        Each step waits for its evidence on the ground-station link (COMMAND_ACK, then the
        IDLE->FLYING STATUSTEXT) while ticking, so the order in which the daemon happens to
        read its two sockets cannot matter.
        """
        self.drain_gcs()
        for _ in range(5):
            self._tick_daemon(0.0)
        self._gcs_send(
            mav.MAVLink_command_long_message(1, 191, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
        )
        self._tick_until(0.0, lambda: mav.MAV_RESULT_ACCEPTED in self.gcs_acks, "arm accepted")
        self._gcs_send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 191, mav.MAV_FRAME_LOCAL_NED, 2552, 0.0, 0.0, HOVER_Z_M, 0, 0, 0, 0, 0, 0, 0.0, 0
            )
        )
        self._tick_until(HOVER_Z_M, lambda: any("->FLYING" in t for t in self.gcs_texts), "take-off")
        for _ in range(250):  # 1 s of hover in feedback time
            self._tick_daemon(HOVER_Z_M)

    def _tick_until(self, z: float, done, what: str) -> None:
        for _ in range(500):
            self._tick_daemon(z)
            self.drain_gcs()
            if done():
                return
            time.sleep(0.002)
        raise RuntimeError(f"daemon: no {what}; STATUSTEXT seen: {self.gcs_texts}")

    # -- phase 1: ping-pong ------------------------------------------------------------------
    def pingpong(self, n: int) -> None:
        now = time.perf_counter_ns
        for t in self.targets:
            t.sock.settimeout(1.0)
        for i in range(n):
            self.t_ms += 4
            want = self.t_ms * 1000
            for t in self.targets:
                data = self.feed.datagram(self.t_ms)
                sock, peer = t.sock, t.peer
                t0 = now()
                sock.sendto(data, peer)
                while True:
                    reply = sock.recvfrom(65535)[0]
                    t1 = now()
                    if t.name == "echo" or _reply_time_usec(self.reply_codec, reply) == want:
                        break
                t.pingpong.append(t1 - t0)
            if i % 64 == 0:
                self.drain_gcs()

    # -- phase 2: sustained 1 kHz ------------------------------------------------------------
    def sustained(self, seconds: float, rate_hz: float = 1000.0) -> dict:
        now = time.perf_counter_ns
        period = int(1e9 / rate_hz)
        pair = [t for t in self.targets if t.name != "echo"]
        sel = selectors.DefaultSelector()
        for t in pair:
            t.sock.setblocking(False)
            sel.register(t.sock, selectors.EVENT_READ, t)
        sel.register(self.gcs_sock, selectors.EVENT_READ, None)
        pending: dict[tuple[str, int], int] = {}
        # schedule: (due_ns, target); the floor runs half a period after the daemon
        start = now() + 20_000_000
        n = int(seconds * rate_hz)
        k = 0
        lateness: list[int] = []
        sends = [(start + i * period + j * period // 2, j) for i in range(n) for j in range(len(pair))]
        t_ms0 = self.t_ms
        end_wait = None
        while True:
            t_now = now()
            while k < len(sends) and sends[k][0] <= t_now:
                due, j = sends[k]
                t = pair[j]
                t_ms = t_ms0 + 1 + k // len(pair)
                data = self.feed.datagram(t_ms)
                lateness.append(now() - due)
                t0 = now()
                t.sock.sendto(data, t.peer)
                pending[(t.name, t_ms * 1000)] = t0
                t.sent += 1
                k += 1
                t_now = now()
                if k % 200 == 0:
                    self.drain_gcs()
            if k >= len(sends):
                if end_wait is None:
                    texts_during = list(self.gcs_texts)
                    end_wait = t_now + 300_000_000  # stragglers: 0.3 s
                if not pending or t_now > end_wait:
                    break
            timeout = max(0.0, ((sends[k][0] if k < len(sends) else end_wait) - now()) / 1e9)
            for key, _ in sel.select(timeout):
                t = key.data
                if t is None:
                    self.drain_gcs()
                    continue
                while True:
                    try:
                        reply = t.sock.recvfrom(65535)[0]
                    except BlockingIOError:
                        break
                    t1 = now()
                    tu = _reply_time_usec(self.reply_codec, reply)
                    t0 = pending.pop((t.name, tu), None) if tu is not None else None
                    if t0 is not None:
                        t.sustained.append(t1 - t0)
                        t.answered += 1
        self.t_ms = t_ms0 + n + 1
        sel.close()
        return {
            "late_sends": sum(1 for x in lateness if x > period),
            "late_p99_us": pct(lateness, 99),
            "unanswered": len(pending),
            "texts": texts_during,
        }

    def stop(self) -> None:
        for t in self.targets:
            if t.proc.poll() is None:
                t.proc.send_signal(signal.SIGTERM)
        for t in self.targets:
            try:
                t.proc.wait(10)
                t.internal = json.loads(Path(t.out).read_text())
            except (subprocess.TimeoutExpired, OSError, ValueError):
                t.proc.kill()
                t.proc.wait()


# ---------------------------------------------------------------------------- in-process


def in_process(config: str, n: int = 20000) -> list[tuple[str, list[int]]]:
    """Per-call ns of controller_step, decoupler_step and one whole flying tick of the daemon
    (``_on_vehicle`` for the decoded feedback pair, links replaced by a null sender), no sockets."""
    import numpy as np

    from hexlink.config import load_config
    from hexlink.core.control import Feedback, Setpoint, controller_step, initial_state
    from hexlink.core.decoupler import decoupler_step
    from hexlink.core.decoupler import initial_state as dec_initial
    from hexlink.core.modes import Mode as State

    cfg = load_config(config)
    from hexlink.config.build import control_params, decoupler

    params, model = control_params(cfg), decoupler(cfg)
    feed = Feed()
    msgs = feed.codec.decode(feed.datagram(1000))
    pos, att = msgs
    fb = Feedback(
        1.0,
        (pos.x, pos.y, pos.z),
        (pos.vx, pos.vy, pos.vz),
        (att.q1, att.q2, att.q3, att.q4),
        (att.rollspeed, att.pitchspeed, att.yawspeed),
    )
    sp = Setpoint((0.0, 0.0, HOVER_Z_M))
    st, ds, freeze = initial_state(fb), dec_initial(model), np.zeros(6, dtype=bool)
    _, out = controller_step(st, sp, fb, 0.004, params, freeze)

    # the daemon's session with no I/O, flying a hover: one tick = the two decoded feedback
    # messages handled and the command frame encoded (decoding is timed in the codec bench)
    from hexlink.core import flight as flightcore
    from hexlink.link.session import DaemonSession, settings_from_config

    d = DaemonSession(settings_from_config(cfg), decoupler(cfg), control_params(cfg))
    d.handle("vehicle", pos, 0.0)
    d.handle("vehicle", att, 0.0)  # first feedback (disarmed)
    d.setpoint, d.mode = sp, State.FLYING
    d.flight = flightcore.start(model, fb)
    d.last_status_t_s = math.inf  # ACTUATOR_OUTPUT_STATUS (20 Hz, after departure) not timed
    t_ms = [1000]

    def daemon_tick():
        t_ms[0] += 4
        att.time_boot_ms = t_ms[0]
        d.handle("vehicle", pos, 0.0)
        d.handle("vehicle", att, 0.0)
        d.outgoing()

    cases = [
        ("controller_step", lambda: controller_step(st, sp, fb, 0.004, params, freeze)),
        ("decoupler_step", lambda: decoupler_step(model, ds, out.u, None)),
        ("daemon tick (no I/O)", daemon_tick),
    ]
    now = time.perf_counter_ns
    result = []
    for name, fn in cases:
        for _ in range(1000):
            fn()
        ts = []
        for _ in range(n):
            t0 = now()
            fn()
            ts.append(now() - t0)
        result.append((name, ts))
    return result


# ---------------------------------------------------------------------------- report


def pct(v: list[int], p: float) -> float:
    """p-th percentile (nearest rank) in µs."""
    if not v:
        return math.nan
    s = sorted(v)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))] / 1000.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "patent-hex.toml"))
    ap.add_argument("--n", type=int, default=5000, help="ping-pong round trips per responder")
    ap.add_argument("--seconds", type=float, default=60.0, help="sustained run length at 1 kHz")
    ap.add_argument("--quick", action="store_true", help="sustained 5 s, 2000 round trips")
    ap.add_argument("--in-process-only", action="store_true", help="phase 0 only (no sockets)")
    ap.add_argument("--role", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        name, *rest = args.role
        if name == "echo":
            role_echo(int(rest[0]), rest[1])
        elif name == "floor":
            role_floor(int(rest[0]), rest[1])
        else:
            role_daemon(rest[0], int(rest[1]), int(rest[2]), rest[3])
        return 0
    if args.quick:
        args.seconds, args.n = 5.0, min(args.n, 2000)

    print(
        f"hexlink bench_latency — {Path(args.config).name}, python {sys.version.split()[0]}, "
        f"{os.cpu_count()} CPUs (shared; numbers are noisy: repeat, compare medians)"
    )
    print()
    print("Phase 0 — in process, no sockets, hover inputs (µs per call)")
    print(f"{'':<22} {'median':>8} {'p99':>8}")
    for name, ts in in_process(args.config):
        print(f"{name:<22} {pct(ts, 50):>8.1f} {pct(ts, 99):>8.1f}")
    if args.in_process_only:
        return 0
    print()
    b = Bench(args)
    try:
        b.start()
        b.pingpong(args.n)
        n_pp = {t.name: len(t.pingpong) for t in b.targets}
        info = b.sustained(args.seconds)
        b.drain_gcs()
    finally:
        b.stop()
    echo, floor, daemon = b.targets
    echo_med = pct(echo.pingpong, 50)

    print(f"Phase 1 — ping-pong, one datagram in flight, round-robin, {args.n} each (µs)")
    print(f"{'responder':<10} {'round trip':>11} {'p99':>8} {'net*':>8} {'net* p99':>9} {'internal':>9} {'p99':>8}")
    for t in b.targets:
        # every datagram a responder answered left one internal sample, probes and arming first
        internal = t.internal[-(n_pp[t.name] + t.sent) :][: n_pp[t.name]]
        med, p99 = pct(t.pingpong, 50), pct(t.pingpong, 99)
        print(
            f"{t.name:<10} {med:>11.1f} {p99:>8.1f} {med - echo_med:>8.1f} {p99 - echo_med:>9.1f} "
            f"{pct(internal, 50):>9.1f} {pct(internal, 99):>8.1f}"
        )
    print("  * net = round trip − echo's median round trip (the measurement's own cost)")
    ratio_rt = pct(daemon.pingpong, 50) / pct(floor.pingpong, 50)
    net_f = pct(floor.pingpong, 50) - echo_med
    net_d = pct(daemon.pingpong, 50) - echo_med
    print(f"  daemon/floor median: round trip {ratio_rt:.2f}×, net {net_d / net_f:.2f}×  (goal ≤ 1.5×)")
    print()
    print(f"Phase 2 — sustained: feedback at 1 kHz for {args.seconds:g} s to floor and daemon (µs)")
    print(
        f"{'responder':<10} {'sent':>7} {'answered':>9} {'median':>8} {'p99':>8} {'p99.9':>8} {'max':>9} "
        f"{'internal':>9} {'p99':>8}"
    )
    for t in (floor, daemon):
        internal = t.internal[-t.sent :] if t.sent else []
        print(
            f"{t.name:<10} {t.sent:>7} {t.answered:>9} {pct(t.sustained, 50):>8.1f} "
            f"{pct(t.sustained, 99):>8.1f} {pct(t.sustained, 99.9):>8.1f} {pct(t.sustained, 100):>9.1f} "
            f"{pct(internal, 50):>9.1f} {pct(internal, 99):>8.1f}"
        )
    print(
        f"  round trips as in phase 1; the driver's own send lateness: p99 {info['late_p99_us']:.0f} µs, "
        f"{info['late_sends']} sends more than one period late (the driver, not the responders)"
    )
    print(f"  daemon p99 {'<' if pct(daemon.sustained, 99) < 1000 else '≥'} 1 ms (goal < 1 ms)")
    failsafe = [x for x in info["texts"] if "FAILSAFE" in x or "lost" in x]
    if failsafe:
        print(f"  daemon reported during the run: {failsafe}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
