"""One campaign run: ``fly(run) -> RunResult``.

The flight is lockstep and deterministic: the daemon's real control path (modes, the six
controllers, the decoupler) against :class:`sitl.plant.Plant` with the run's scenario, the
feedback through :class:`~sitl.campaign.channel.FeedbackChannel`, the mission's events sent
by a scripted ground station. Crash or fly-away stops the flight early.

Runners (:data:`RUNNER`):

- ``inproc`` (default) — :class:`sitl.inprocess.InProcessFlight`: the daemon's
  :class:`~hexlink.link.session.DaemonSession` and the simulator's vehicle protocol around the
  plant in this process, MAVLink bytes in and out, simulated clock, no sockets.
- ``udp`` — :class:`sitl.mission.Mission`: ``hexlink run`` as a subprocess over loopback UDP
  (slow; it cannot lose feedback in lockstep). Kept to cross-check the in-process runner.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from hexlink.config import config_from_dict
from sitl.campaign.channel import FeedbackChannel
from sitl.campaign.evaluate import CrashMonitor, evaluate, judge
from sitl.campaign.sampling import RunSpec

#: which flight implementation :func:`fly` uses ("inproc" or "udp"); HEXLINK_CAMPAIGN_RUNNER overrides
RUNNER = os.environ.get("HEXLINK_CAMPAIGN_RUNNER", "inproc")
#: simulated seconds flown between checks of the crash flag (a crash is detected at its period;
#: the flight stops at the end of that chunk)
_CHUNK_S = 0.1


@dataclass
class RunResult:
    """What one run gives: its parameters, metrics, pass/fail per threshold, or an error."""

    index: int
    seed: int
    params: dict[str, float]
    metrics: dict = field(default_factory=dict)
    checks: dict[str, bool] = field(default_factory=dict)
    error: str = ""
    wall_s: float = 0.0  # not part of the table (it is not reproducible)
    cpu_s: float = 0.0  # CPU time of the flight's process (not in the table either)

    @property
    def passed(self) -> bool:
        return not self.error and bool(self.checks.get("pass", False))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def run_config_dict(run: RunSpec, record_dir: Path | None = None) -> dict:
    """The config the daemon and plant use for this run: base + [sim] overrides (+ log paths)."""
    d = _merge(run.config_dict, {"sim": dict(run.sim_overrides)})
    if record_dir is not None:
        d = _merge(
            d,
            {
                "logging": {
                    "tlog_path": str((record_dir / "flight.tlog").resolve()),
                    "tick_log_path": str((record_dir / "ticks.csv").resolve()),
                }
            },
        )
    return d


def fly(run: RunSpec, record_dir: str | Path | None = None, runner: str | None = None) -> RunResult:
    """Fly one run; never raises for a run's own failure (the error goes into the result).

    ``record_dir``: also write the demo's logs and plots there (``--replay``).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    res = RunResult(run.index, run.seed, dict(run.params))
    try:
        impl = runner or RUNNER
        if impl == "inproc":
            trace, monitor, counts = _fly_inproc(run, Path(record_dir) if record_dir else None)
        elif impl == "udp":
            trace, monitor, counts = _fly_udp(run, Path(record_dir) if record_dir else None)
        else:
            raise ValueError(f"unknown campaign runner {impl!r}")
        t, pose, sp = trace
        res.metrics = evaluate(run.mission, t, pose, sp, monitor, **counts)
        res.checks = judge(res.metrics, run.thresholds)
    except Exception as exc:  # a run that cannot fly is recorded, not fatal to the campaign
        res.error = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]
        if os.environ.get("HEXLINK_CAMPAIGN_DEBUG"):
            traceback.print_exc()
    res.wall_s = time.perf_counter() - t0
    res.cpu_s = time.process_time() - c0
    return res


# ---------------------------------------------------------------------- the in-process runner


class _TickCounter:
    """Session observer: counts control ticks in flight; with logs, writes the replay's
    .tlog (stamped with simulated time) and per-tick log."""

    def __init__(self, tlog=None, ticklog=None):
        self.tlog, self.ticklog = tlog, ticklog
        self.t_us = 0
        self.ticks = 0

    def frame_in(self, from_gcs: bool, data: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(data, self.t_us)

    frame_out = frame_in

    def tick(self, session, fb, result) -> None:
        self.ticks += 1
        if self.ticklog is not None:
            self.ticklog.write_tick(session.setpoint.as_dof(), fb, result)


def _fly_inproc(run: RunSpec, record_dir: Path | None):
    import contextlib

    from sitl.inprocess import InProcessFlight

    cfg = config_from_dict(run_config_dict(run), run.label)
    monitor = CrashMonitor(run.mission, run.crash)
    with contextlib.ExitStack() as stack:
        observer, state_log = _TickCounter(), None
        if record_dir is not None:
            from hexlink.service.ticklog import TickLogWriter
            from hexlink.service.tlog import TlogWriter
            from sitl.plant import StateCsvLog

            record_dir.mkdir(parents=True, exist_ok=True)
            observer = _TickCounter(
                stack.enter_context(TlogWriter(record_dir / "flight.tlog", append=False)),
                stack.enter_context(
                    TickLogWriter(
                        record_dir / "ticks.csv",
                        omega_min_rad_s=cfg.vehicle.omega_min_rad_s,
                        omega_max_rad_s=cfg.vehicle.omega_max_rad_s,
                    )
                ),
            )
            state_log = stack.enter_context(StateCsvLog(record_dir / "sim.csv"))

        class _Flight(InProcessFlight):
            stopped = False

            def _on_period(self, plant) -> None:
                observer.t_us = int(round(plant.t_s * 1e6))
                super()._on_period(plant)
                if state_log is not None:
                    state_log.write(plant)
                if not self.stopped and monitor.update(plant.t_s, plant.state):
                    self.stopped = True

        with _Flight(
            cfg,
            scenario=run.scenario,
            source=run.label,
            feedback_drop_rate=run.feedback_drop_rate,
            feedback_delay_periods=run.feedback_delay_periods,
            seed=run.seed,
            observer=observer,
        ) as f:
            run.mission.schedule(f)
            end, t = run.mission.end_s, 0.0
            while t < end - 1e-9 and not f.stopped:
                t = min(end, t + _CHUNK_S)
                f.run_until(t)
            texts = f.statustexts()
    tt, pose, sp, _ = f.trace.arrays()
    counts = dict(
        saturated_ticks=f.session.counters.saturated_ticks,
        failsafes=sum("->FAILSAFE" in s for s in texts),
        ticks=observer.ticks,
        flown_s=float(tt[-1]) if len(tt) else 0.0,
    )
    if record_dir is not None:
        _record_plots(f.trace, record_dir, cfg, run)
    return (tt, pose, sp), monitor, counts


# ---------------------------------------------------------------------- the UDP runner


def _fly_udp(run: RunSpec, record_dir: Path | None):
    import tomli_w

    from sitl.mission import Mission

    if run.feedback_drop_rate > 0:
        raise ValueError(
            "feedback_drop_rate > 0 needs the in-process runner (a lockstep UDP flight cannot lose feedback)"
        )
    workdir = Path(tempfile.mkdtemp(prefix="hexlink-campaign-")) if record_dir is None else record_dir
    rec = workdir if record_dir is not None else None
    cfg_dict = run_config_dict(run, rec)
    if rec is None:  # the tick log gives the saturated ticks
        cfg_dict = _merge(cfg_dict, {"logging": {"tick_log_path": str(workdir / "ticks.csv")}})
    cfg = config_from_dict(cfg_dict, run.label)
    monitor = CrashMonitor(run.mission, run.crash)
    channel = FeedbackChannel(run.feedback_delay_periods, 0.0, run.seed)

    class _M(Mission):
        stop = False

        def wait_for_daemon(self) -> None:
            plant = self.server.plant
            produce = plant.feedback
            first = []

            def delayed():
                fb = produce()
                if not first:
                    first.append(fb)
                out = channel.push(fb)
                return out if out is not None else first[0]

            plant.feedback = delayed
            super().wait_for_daemon()

        def _on_period(self, plant) -> None:
            super()._on_period(plant)
            if not self.stop and monitor.update(plant.t_s, plant.state):
                self.stop = True

    end = run.mission.end_s
    try:
        cfg_file = workdir / "run-config.toml"
        cfg_file.write_text(tomli_w.dumps(cfg_dict), "utf-8")
        with _M(
            cfg_file,
            scenario=run.scenario,
            workdir=workdir,
            sim_log=(rec / "sim.csv") if rec else None,
            wall_timeout_s=600.0,
        ) as m:
            run.mission.schedule(m)
            t = 0.0
            while t < end - 1e-9 and not m.stop:
                t = min(end, t + _CHUNK_S)
                m.run_until(t)
            m.settle(0.1)
            texts = m.statustexts()
        tt, pose, sp, _ = m.trace.arrays()
        sat, ticks = _tick_counts(workdir / "ticks.csv")
        counts = dict(
            saturated_ticks=sat,
            failsafes=sum("->FAILSAFE" in s for s in texts),
            ticks=ticks,
            flown_s=float(tt[-1]) if len(tt) else 0.0,
        )
        if rec is not None:
            _record_plots(m.trace, rec, cfg, run)
        return (tt, pose, sp), monitor, counts
    finally:
        if record_dir is None:
            shutil.rmtree(workdir, ignore_errors=True)


def _tick_counts(path: Path) -> tuple[int, int]:
    """(saturated ticks, ticks in flight) from a per-tick log."""
    if not path.exists():
        return 0, 0
    sat = ticks = 0
    col = None
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("#"):
                continue
            parts = line.rstrip("\n").split(",")
            if col is None:
                col = parts.index("sat")
                continue
            ticks += 1
            sat += parts[col] == "1"
    return sat, ticks


def _record_plots(trace, out: Path, cfg, run: RunSpec) -> list[Path]:
    from sitl.demo import _plot_trace

    return _plot_trace(
        trace, out, cfg.vehicle.omega_min_rad_s, cfg.vehicle.omega_max_rad_s, f"{run.label} seed {run.seed}"
    )
