"""``hexlink run``: the companion-computer daemon's I/O shell.

One event loop (``selectors``, no threads) owns the two links — vehicle (feedback in, motor
commands out) and ground station — and a :class:`~hexlink.link.session.DaemonSession`, which
decides everything: bytes that arrive go into the session with the time, and the bytes it
returns go out. The ground station's link is read first, so a setpoint that arrived before a
feedback applies to it. The modes and their transitions are in :mod:`hexlink.core.modes`;
the messages in docs/interface.md.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import time

from hexlink.config import Config, load_config
from hexlink.config.build import control_params, decoupler
from hexlink.core import noise
from hexlink.link import signing
from hexlink.link.codec import dialect as mav
from hexlink.link.session import GCS, VEHICLE, DaemonSession, settings_from_config
from hexlink.service.links import LinkSelector, open_link
from hexlink.service.logs import RateLimiter
from hexlink.service.sdnotify import watchdog_interval_s
from hexlink.service.transport import LinkOpenError

log = logging.getLogger("hexlink.daemon")


class Daemon:
    """The control daemon. Use as a context manager; then :meth:`run` or :meth:`poll`.

    ``clock``: monotonic seconds (the session's time). ``hooks``: the flight recorder and
    watchdog (:class:`Recorder`), or any object with its four methods.
    """

    def __init__(
        self,
        cfg: Config,
        *,
        vehicle_url: str | None = None,
        gcs_url: str | None = None,
        clock=time.monotonic,
        hooks=None,
        config_path: str = "<config>",
    ):
        self.cfg = cfg
        self.clock = clock
        self.hooks = hooks
        self.vehicle_url = vehicle_url or cfg.link.vehicle_url
        self.gcs_url = gcs_url or cfg.link.gcs_url
        v = cfg.vehicle
        period_s = 1.0 / cfg.link.feedback_rate_hz
        if cfg.decoupler.speed_source == "measured" and v.motor_time_constant_s > period_s / 5:
            log.warning(
                "speed_source = measured adds each increment to the measured rotor speed: with "
                "motor_time_constant_s %.3g s > a fifth of the %.3g s control period most of each "
                "increment is lost and the vehicle may not even take off (use 'command')",
                v.motor_time_constant_s,
                period_s,
            )
        key = signing.key_from_config(cfg.signing, config_path)  # ConfigError before any socket
        self._model = decoupler(cfg, config_path)
        self._params = control_params(cfg)
        self._key = key
        self.session: DaemonSession | None = None
        self.stop_requested: str | None = None
        self.vehicle = None
        self.gcs = None
        self.backend = None  # the vehicle back end when [link] vehicle is not "mavlink"
        self._sel: LinkSelector | None = None
        self._connects: dict[str, int] = {}  # per side: link.counters.connects at the last drain
        self._bad_log = RateLimiter(cfg.logging.repeat_interval_s)
        self._next_silence_warning = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Daemon":
        if self.cfg.link.vehicle == "px4-dds":  # PX4 over uXRCE-DDS instead of a MAVLink vehicle link
            try:
                from hexlink.service.px4.backend import Px4Link
            except ImportError as exc:  # the optional extra: one line, exit 2
                raise LinkOpenError(
                    "vehicle",
                    "px4-dds",
                    f"needs the 'px4' extra: pip install 'hexlink[px4]' ({exc.name} is not installed)",
                ) from None
            self.vehicle = Px4Link(self.cfg).__enter__()
            self.backend, self.vehicle_url = self.vehicle.backend, self.vehicle.url
        else:
            self.vehicle = open_link(
                self.vehicle_url, name="vehicle", peer_only=self.cfg.link.peer_address_only
            ).__enter__()
        try:
            self.gcs = open_link(self.gcs_url, name="gcs", peer_only=self.cfg.link.peer_address_only).__enter__()
        except BaseException:
            self.vehicle.__exit__(None, None, None)
            raise
        framing = {
            VEHICLE: "stream" if self.vehicle.is_stream else "datagram",
            GCS: "stream" if self.gcs.is_stream else "datagram",
        }
        self.session = DaemonSession(
            settings_from_config(self.cfg),
            self._model,
            self._params,
            signing_key=self._key,
            signing_link_id=self.cfg.signing.link_id,
            framing=framing,
            observer=self.hooks,
            vehicle_backend=self.backend,
        )
        if self.backend is not None:
            self.backend.attach(self.session)
        self._sel = LinkSelector([self.gcs, self.vehicle])  # the ground station first
        self._next_silence_warning = self.clock() + self.cfg.link.no_vehicle_warning_s
        log.info("links open: vehicle %s, gcs %s", self.vehicle_url, self.gcs_url)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._sel is not None:
            self._sel.close()
        for link in (self.gcs, self.vehicle):
            if link is not None:
                link.__exit__(None, None, None)

    # ------------------------------------------------------------------ views (tests, benches)
    @property
    def state(self):
        return self.session.mode

    @property
    def counters(self):
        return self.session.counters

    def counter_summary(self) -> dict[str, int]:
        c = self.session.counter_summary()
        for link in (self.vehicle, self.gcs):
            c[f"{link.name}_foreign_address"] = link.counters.foreign
        c["foreign_address"] = self.vehicle.counters.foreign + self.gcs.counters.foreign
        if self.backend is not None:
            c.update(self.backend.summary())
        return c

    # ------------------------------------------------------------------ the loop
    def run(self, should_stop=lambda: False) -> int:
        """Loop until :attr:`stop_requested` is set or ``should_stop()`` is true."""
        while self.stop_requested is None and not should_stop():
            self.poll(0.05)
        reason = self.stop_requested or "stop requested"
        self.session.statustext(mav.MAV_SEVERITY_INFO, f"hexlink stopping: {reason}"[:50])
        self._flush()
        log.info("stopping: %s; counters %s", reason, self.counter_summary())
        return 0

    def poll(self, max_wait_s: float) -> None:
        """One loop iteration: wait for input (at most ``max_wait_s``), handle it, run timers."""
        now = self.clock()
        deadline = min(self.session.poll(now), self.vehicle.service(now), self.gcs.service(now))
        self._flush()
        for link in self._sel.select(max(0.0, min(max_wait_s, deadline - now))):
            self._drain(link, GCS if link is self.gcs else VEHICLE)
        now = self.clock()
        self.session.poll(now)
        self._flush()
        self._warn_if_silent(now)
        if self.hooks is not None:
            self.hooks.loop(self)

    def _drain(self, link, side: str) -> None:
        if link is self.vehicle and self.backend is not None:
            link.drain(self.clock)  # DDS samples, straight into the back end
            return
        session = self.session
        connects = link.counters.connects
        if connects != self._connects.get(side, connects):
            session.reset_stream(side)  # a new connection: no half frame of the old one
        self._connects[side] = connects
        stats = session.codec.stats
        bad_before = stats.bad_datagrams + stats.bad_frames
        for data, _source in link.receive():
            session.receive_bytes(side, data, self.clock())
        bad = stats.bad_datagrams + stats.bad_frames - bad_before
        if bad:
            n = self._bad_log.add(side, bad, self.clock())
            if n:
                log.warning("dropped %d bad frames or datagrams on the %s link", n, side)

    def _flush(self) -> None:
        for side, data in self.session.outgoing():
            (self.gcs if side == GCS else self.vehicle).send(data)

    def _warn_if_silent(self, now: float) -> None:
        """While nothing is heard on the vehicle link, say so every ``no_vehicle_warning_s``."""
        period = self.cfg.link.no_vehicle_warning_s
        heard = self.session.vehicle_heard_s
        if heard is not None and now - heard < period:
            self._next_silence_warning = now + period
            return
        if now >= self._next_silence_warning:
            self._next_silence_warning = now + period
            since = "since start" if heard is None else f"for {now - heard:.0f} s"
            log.warning("nothing heard from the vehicle on %s %s", self.vehicle.describe(), since)


# ---------------------------------------------------------------------- CLI entry point


class Recorder:
    """The daemon's hooks: flight logs, health file, systemd watchdog. Every part optional.

    - ``frame_in`` / ``frame_out``: every datagram of both links goes into the .tlog.
    - ``tick``: one tick-log row per control tick in flight.
    - ``loop``: once per loop iteration — the health file and WATCHDOG=1 are driven from the
      control loop itself, so a stuck loop stops both.
    """

    def __init__(self, tlog=None, ticklog=None, health=None, notifier=None, clock=time.monotonic):
        self.tlog = tlog
        self.ticklog = ticklog
        self.health = health
        self.notifier = notifier
        self.clock = clock
        interval = None if notifier is None else watchdog_interval_s()
        self.watchdog_period_s = interval
        self._next_watchdog = 0.0

    def frame_in(self, from_gcs: bool, data: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(data)

    frame_out = frame_in

    def tick(self, session, fb, result) -> None:
        if self.ticklog is not None:
            self.ticklog.write_tick(session.setpoint.as_dof(), fb, result, noise.rms(session.noise))

    def loop(self, daemon: "Daemon") -> None:
        now = self.clock()
        if self.health is not None:
            self.health.beat(now)
        if self.watchdog_period_s is not None and now >= self._next_watchdog:
            self.notifier.watchdog()
            self._next_watchdog = now + self.watchdog_period_s


def freeze_startup_heap() -> int:
    """One full collection, then every object the cyclic GC tracks is frozen; returns how many.

    ``hexlink run`` calls this once the config, the controllers, the session and both links
    exist, just before the control loop. The start-up heap (the config models, pymavlink's
    dialect tables, numpy, pydantic: ~49,000 tracked objects) is what a full collection
    traverses: 12–80 ms on the 2-core development machine, many 4 ms ticks. Frozen
    (:func:`gc.freeze`), those objects are never scanned again: a full collection then takes
    µs, and the first gen-1 collection of a flight (2.7–4 ms, start-up leftovers) goes away
    (bench/bench_gc.py). The collection first frees any start-up garbage in cycles, which
    frozen would never be freed. Frozen objects are still freed by reference counting; only one
    that later becomes part of a garbage cycle is never reclaimed (start-up objects live as long
    as the daemon). The thresholds stay the interpreter's: a larger gen-0 threshold makes fewer
    but longer pauses (bench/bench_gc.py), and the tick cares about the longest.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def run_from_args(args: argparse.Namespace, preflight=None) -> int:
    """``hexlink run``: load and validate everything, open the links, then fly until a signal.

    ``preflight(cfg)`` (from the CLI layer: :func:`hexlink.tools.px4_readback.preflight`) runs
    before any link opens; a non-empty list of problems is logged, one line each, and the daemon
    refuses to start (exit 2, no READY)."""
    import contextlib
    import os

    from hexlink.service.health import ENV_HEALTH_FILE, HealthBeat
    from hexlink.service.logs import flush_suppressed, setup_logging
    from hexlink.service.sdnotify import Notifier
    from hexlink.service.ticklog import TickLogWriter
    from hexlink.service.tlog import TlogWriter, expand_log_path

    cfg = load_config(args.config)
    lc = cfg.logging
    setup_logging(getattr(args, "log_format", None) or lc.format, lc.level, lc.repeat_interval_s)
    problems = preflight(cfg) if preflight is not None else []
    for problem in problems:  # each its own template: the repeat filter keys on it, and these differ
        log.error(problem.replace("%", "%%"))
    if problems:
        return 2
    daemon = Daemon(cfg, vehicle_url=args.vehicle, gcs_url=args.gcs, config_path=args.config)

    def _stop(signum, _frame):
        daemon.stop_requested = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    fault = os.environ.get("HEXLINK_TEST_FAULT")
    if fault:  # test-only (tests/e2e/test_handover_*): SIGUSR1 injects the named fault into the commands

        def _fault(_signum, _frame):
            log.warning("test fault %s injected (SIGUSR1, $HEXLINK_TEST_FAULT)", fault)
            daemon.session.test_fault = fault

        signal.signal(signal.SIGUSR1, _fault)

    with contextlib.ExitStack() as stack:
        notifier = stack.enter_context(Notifier.from_env())
        tlog = ticklog = None
        if lc.tlog_path:
            tlog = stack.enter_context(TlogWriter(expand_log_path(lc.tlog_path)))
        if lc.tick_log_path:
            ticklog = stack.enter_context(
                TickLogWriter(
                    expand_log_path(lc.tick_log_path),
                    omega_min_rad_s=cfg.vehicle.omega_min_rad_s,
                    omega_max_rad_s=cfg.vehicle.omega_max_rad_s,
                )
            )
        health_path = os.environ.get(ENV_HEALTH_FILE)
        daemon.hooks = Recorder(tlog, ticklog, HealthBeat(health_path) if health_path else None, notifier)
        try:
            stack.enter_context(daemon)
        except LinkOpenError as exc:  # one line, exit 2 (hexlink.cli), naming the flag or the config field
            raise exc.with_flag(f"--{exc.name}" if getattr(args, exc.name, None) else f"link.{exc.name}_url") from None
        except OSError as exc:
            log.error("cannot open links: %s", exc)
            return 1
        frozen = freeze_startup_heap()  # everything is built: the loop's collections never scan it
        log.info("gc: %d start-up objects frozen (never scanned by the cyclic collector again)", frozen)
        notifier.ready(f"links open: vehicle {daemon.vehicle_url}, gcs {daemon.gcs_url}")
        rc = daemon.run()
        notifier.stopping(f"stopping: {daemon.stop_requested}")
        flush_suppressed()
        return rc
