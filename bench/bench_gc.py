"""Cyclic-GC pauses of the daemon, with and without the start-up freeze (``hexlink run`` freezes).

Run from the repository root:

    python bench/bench_gc.py [--quick] [--repeats N] [--seconds K] [--thresholds T,...] [--flights inproc,run]
                             [--config FILE]

Phase 1 (this process): the daemon built as ``hexlink run`` builds it — the same modules
imported (``hexlink.cli``, the PX4 preflight), :func:`~hexlink.config.load_config`, the real
:class:`~hexlink.service.daemon.Daemon` with its :class:`~hexlink.service.daemon.Recorder`
hooks, both links open on loopback UDP — then ``gc.collect()`` (a full collection: every
generation) timed ``--repeats`` times; then :func:`hexlink.service.daemon.freeze_startup_heap`,
the function ``hexlink run`` calls before its loop, and the same ``--repeats`` collections again.

Phase 2 (one child process per flight and variant, so none inherits another's heap): the
standard mission (``sitl.demo.script``) for ``--seconds`` of simulated time, every automatic
collection timed through ``gc.callbacks`` (``perf_counter_ns`` at "start" and "stop"): count,
median, p99 and max pause per generation, and the objects the collector still scans at the
loop's start and end (after one collection). Two flights (``--flights``):

- ``inproc``: :class:`sitl.inprocess.InProcessFlight` — the daemon's real session against the
  simulator in one process, no sockets. The harness's own records (the per-period trace, every
  message the daemon sent the ground station) are not kept, so the harness does not grow the
  heap; the simulator's allocations are in the counts.
- ``run``: ``hexlink run`` itself, a child of the flight (:class:`sitl.mission.Mission`: UDP
  lockstep with the simulator in the flight's process). A ``sitecustomize`` on the daemon's path
  times its collections from the moment ``Daemon.run`` is entered and applies the variant there
  (``hexlink run``'s own call of ``freeze_startup_heap``, just before READY, is skipped).

Variants: ``none`` (the interpreter as it starts), ``freeze`` (what ``hexlink run`` does) and
``freeze+T`` for each gen-0 threshold ``T`` of ``--thresholds`` (``gc.set_threshold(T)``; the
default is 700). Both flights run faster than real time: counts are per simulated second.

Timing only — nothing is asserted (STYLE.md). On the shared 2-core machine a pause includes any
time the process waited for a core: compare medians, repeat for the tails.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

GENERATIONS = (0, 1, 2)


def pct(v: list[int], p: float) -> float:
    """p-th percentile (nearest rank) of ns samples, in ms."""
    if not v:
        return math.nan
    s = sorted(v)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))] / 1e6


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------- phase 1


def _time_full_collections(repeats: int) -> list[int]:
    now = time.perf_counter_ns
    out = []
    for _ in range(repeats):
        t0 = now()
        gc.collect()
        out.append(now() - t0)
    return out


def full_collections(config: str, repeats: int) -> dict:
    """The daemon as ``hexlink run`` builds it, links open; full collections before and after
    the freeze."""
    import hexlink.cli  # noqa: F401  (the modules `hexlink run` has imported by now)
    import hexlink.tools.px4_readback  # noqa: F401
    from hexlink.config import load_config
    from hexlink.service.daemon import Daemon, Recorder, freeze_startup_heap
    from hexlink.service.sdnotify import Notifier

    cfg = load_config(config)
    daemon = Daemon(
        cfg,
        vehicle_url=f"udpout:127.0.0.1:{_free_port()}",
        gcs_url=f"udpout:127.0.0.1:{_free_port()}",
        config_path=config,
    )
    daemon.hooks = Recorder(None, None, None, Notifier.from_env({}))
    with daemon:
        gc.collect()
        tracked = len(gc.get_objects())
        before = _time_full_collections(repeats)
        frozen = freeze_startup_heap()
        left = len(gc.get_objects())
        after = _time_full_collections(repeats)
        gc.unfreeze()
    return {"tracked": tracked, "frozen": frozen, "left": left, "before": before, "after": after}


# ---------------------------------------------------------------------------- phase 2


class _Sink:
    """A list that keeps nothing (the harness's per-period trace)."""

    def append(self, _item) -> None:
        pass


class _Pauses:
    """Every automatic collection through ``gc.callbacks``: its generation and pause (ns)."""

    def __init__(self) -> None:
        self.by_gen: dict[int, list[int]] = {g: [] for g in GENERATIONS}
        self._t0, self._gen = 0, 0
        self._now = time.perf_counter_ns

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0, self._gen = self._now(), info["generation"]
        else:
            self.by_gen[self._gen].append(self._now() - self._t0)

    def as_json(self) -> dict:
        return {str(g): v for g, v in self.by_gen.items()}


def _apply_variant(variant: str) -> int:
    """What the variant does just before the loop: nothing, or the daemon's freeze (+ gen-0 threshold)."""
    from hexlink.service.daemon import freeze_startup_heap

    frozen = 0 if variant == "none" else freeze_startup_heap()
    if "+" in variant:
        gc.set_threshold(int(variant.split("+", 1)[1]))
    return frozen


def role_inproc(config: str, variant: str, seconds: float, out: str) -> None:
    """One in-process flight with every automatic collection timed; JSON to ``out``."""
    from sitl import demo
    from sitl.inprocess import from_file

    f = from_file(config)
    for name in ("t_s", "pose", "setpoint", "omega", "omega_cmd"):
        setattr(f.trace, name, _Sink())
    f.gcs_messages = _Sink()  # what the daemon sent the ground station, kept by the harness
    demo.script(f)
    frozen = _apply_variant(variant)
    tracked0 = len(gc.get_objects())
    pauses = _Pauses()
    gc.callbacks.append(pauses)
    with f:
        t0, c0 = time.perf_counter(), time.process_time()
        f.run_until(seconds)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    gc.callbacks.remove(pauses)
    gc.collect()
    result = {
        "frozen": frozen,
        "threshold": gc.get_threshold(),
        "wall_s": wall,
        "cpu_s": cpu,
        "mode": f.session.mode.name,
        "tracked": (tracked0, len(gc.get_objects())),
        "pauses": pauses.as_json(),
    }
    Path(out).write_text(json.dumps(result))


#: Put first on the daemon child's path (``sitecustomize`` runs at interpreter start): times every
#: collection from the moment ``Daemon.run`` is entered, applies the variant there instead of
#: ``hexlink run``'s own freeze, and writes the numbers when the process exits (SIGTERM → exit 0).
_SITECUSTOMIZE = """
import atexit, gc, json, os, sys, time
sys.path.insert(0, os.environ["HEXLINK_BENCH_GC_ROOT"])
import bench.bench_gc as b
import hexlink.service.daemon as d

variant, out = os.environ["HEXLINK_BENCH_GC_VARIANT"], os.environ["HEXLINK_BENCH_GC_OUT"]
shipped, state = d.freeze_startup_heap, {}
d.freeze_startup_heap = lambda: 0  # hexlink run's call; the variant is applied at the loop's start
pauses, run = b._Pauses(), d.Daemon.run

def timed_run(self, *args, **kwargs):
    d.freeze_startup_heap = shipped
    state["frozen"] = b._apply_variant(variant)
    state["tracked0"] = len(gc.get_objects())
    gc.callbacks.append(pauses)
    state["t0"], state["c0"] = time.perf_counter(), time.process_time()
    try:
        return run(self, *args, **kwargs)
    finally:
        state["wall_s"], state["cpu_s"] = time.perf_counter() - state["t0"], time.process_time() - state["c0"]
        gc.callbacks.remove(pauses)
        state["mode"] = self.session.mode.name

def dump():
    gc.collect()
    state.update(threshold=gc.get_threshold(), tracked=(state.pop("tracked0", 0), len(gc.get_objects())))
    state["pauses"] = pauses.as_json()
    with open(out, "w") as f:
        json.dump(state, f)

d.Daemon.run = timed_run
atexit.register(dump)
"""


def role_run(config: str, variant: str, seconds: float, out: str) -> None:
    """The standard mission against ``hexlink run`` (a child of this process, :class:`sitl.mission.Mission`:
    UDP lockstep with the simulator here); the daemon child times its own collections."""
    import tempfile

    from sitl import demo
    from sitl.mission import Mission

    with tempfile.TemporaryDirectory(prefix="bench_gc-") as tmp:
        (Path(tmp) / "sitecustomize.py").write_text(_SITECUSTOMIZE)
        os.environ.update(
            PYTHONPATH=os.pathsep.join([tmp, str(ROOT), os.environ.get("PYTHONPATH", "")]),
            HEXLINK_BENCH_GC_ROOT=str(ROOT),
            HEXLINK_BENCH_GC_VARIANT=variant,
            HEXLINK_BENCH_GC_OUT=out,
        )
        with Mission(config, workdir=Path(tmp) / "mission") as m:
            demo.script(m)
            m.run_until(seconds)
        # the daemon has exited (SIGTERM, then its atexit): its numbers are in `out`


def flight(kind: str, config: str, variant: str, seconds: float) -> dict:
    with _tmpfile() as out:
        cmd = [sys.executable, __file__, "--role", kind, config, variant, str(seconds), out]
        subprocess.run(cmd, check=True, cwd=ROOT)
        return json.loads(Path(out).read_text())


class _tmpfile:
    def __enter__(self) -> str:
        import tempfile

        fd, self.path = tempfile.mkstemp(prefix="bench_gc-", suffix=".json")
        os.close(fd)
        return self.path

    def __exit__(self, *exc) -> None:
        os.unlink(self.path)


# ---------------------------------------------------------------------------- report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "patent-hex.toml"))
    ap.add_argument("--repeats", type=int, default=200, help="full collections timed, each side of the freeze")
    ap.add_argument("--seconds", type=float, default=40.0, help="simulated seconds of the in-process flight")
    ap.add_argument(
        "--thresholds", default="5000", help="gen-0 thresholds to fly with the freeze, comma-separated ('' for none)"
    )
    ap.add_argument("--flights", default="inproc,run", help="inproc (sitl.inprocess), run (hexlink run, UDP lockstep)")
    ap.add_argument("--quick", action="store_true", help="50 repeats, 10 s flights")
    ap.add_argument("--role", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        kind, config, variant, seconds, out = args.role
        (role_inproc if kind == "inproc" else role_run)(config, variant, float(seconds), out)
        return 0
    if args.quick:
        args.repeats, args.seconds = 50, 10.0

    print(
        f"hexlink bench_gc — {Path(args.config).name}, python {sys.version.split()[0]}, "
        f"{os.cpu_count()} CPUs (shared; pauses include waiting for a core), "
        "load average %.2f %.2f %.2f" % os.getloadavg()
    )
    print(f"gc thresholds at start {gc.get_threshold()}")
    print()
    r = full_collections(args.config, args.repeats)
    print(
        f"Phase 1 — the daemon as `hexlink run` builds it, links open: {r['tracked']} objects tracked; "
        f"freeze_startup_heap froze {r['frozen']} ({r['left']} left tracked)"
    )
    print(f"full collection, gc.collect(), {args.repeats} each (ms)")
    print(f"{'':<16} {'median':>8} {'p99':>8} {'max':>8}")
    for name, v in (("no freeze", r["before"]), ("after freeze", r["after"])):
        print(f"{name:<16} {pct(v, 50):>8.3f} {pct(v, 99):>8.3f} {pct(v, 100):>8.3f}")
    print()

    variants = ["none", "freeze"] + [f"freeze+{int(t)}" for t in args.thresholds.split(",") if t.strip()]
    names = {"inproc": "in process (sitl.inprocess)", "run": "hexlink run, UDP lockstep (sitl.mission)"}
    for kind in [k.strip() for k in args.flights.split(",") if k.strip()]:
        print(
            f"Phase 2 — {names[kind]}: automatic collections during {args.seconds:g} s (simulated) of the "
            "standard mission, one child per variant (pauses in ms)"
        )
        print(
            f"{'variant':<13} {'gen':>3} {'count':>6} {'per s':>6} {'median':>8} {'p99':>8} {'max':>8} {'total':>8}"
            f"   loop wall/cpu s (mode), tracked at start → end"
        )
        for variant in variants:
            res = flight(kind, args.config, variant, args.seconds)
            for g in GENERATIONS:
                v = res["pauses"][str(g)]
                extra = ""
                if g == 0:
                    t0, t1 = res["tracked"]
                    extra = f"   {res['wall_s']:.1f} / {res['cpu_s']:.1f} ({res['mode']}), {t0} → {t1}"
                print(
                    f"{variant if g == 0 else '':<13} {g:>3} {len(v):>6} {len(v) / args.seconds:>6.2f} "
                    f"{pct(v, 50):>8.3f} {pct(v, 99):>8.3f} {pct(v, 100):>8.3f} {sum(v) / 1e6:>8.2f}{extra}"
                )
        print()
    print("  per s: per simulated second; both flights run faster than real time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
