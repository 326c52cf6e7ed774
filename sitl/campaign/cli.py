"""``hexlink campaign SPEC.toml [--out DIR] [--workers N | --scheduler ADDRESS] [--replay SEED]``.

Flies the spec's runs (skipping those already in ``DIR/runs.csv``), appending one table row
per finished run, then writes ``summary.md`` and ``plots/*.png`` and prints the summary.
``--replay SEED`` flies the one run with that seed into ``DIR/replay-SEED/`` with the demo's
plots (dofs.png, rotors.png) and logs (flight.tlog, ticks.csv, sim.csv).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hexlink.errors import ConfigError

#: Seconds between progress lines when stderr is not a terminal.
PIPE_PROGRESS_S = 30.0


def run_campaign(
    loaded,
    out_dir: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    runner: str | None = None,
    progress: bool = True,
    limit: int | None = None,
) -> dict:
    """Fly every unfinished run of the campaign into ``out_dir``; return the summary data.

    ``limit``: stop after this many new runs (tests of resume). Interrupted (Ctrl-C), the
    table keeps every finished run.
    """
    from sitl.campaign import engine, report
    from sitl.campaign.sampling import make_run
    from sitl.campaign.table import TABLE, RunTable, read_table

    spec = loaded.spec
    t0 = time.monotonic()
    with RunTable(out_dir, loaded) as table:
        todo = [i for i in range(spec.runs) if i not in table.done]
        if limit is not None:
            todo = todo[:limit]
        runs = (make_run(loaded, i) for i in todo)
        desc, start, close = engine.results(runs, workers=workers, scheduler=scheduler, client=client, runner=runner)
        print(
            f"hexlink campaign: {len(todo)} runs to fly ({len(table.done)} already in {out_dir / TABLE}) on {desc}",
            file=sys.stderr,
        )
        bar = None
        try:
            from tqdm import tqdm
        except ImportError:  # the progress bar is part of the optional hexlink[campaign] extra
            progress = False
        if progress:
            # on a terminal the bar redraws 10 times a second; into a file or a pipe (nohup, CI,
            # systemd) every redraw would be a line, so there it writes one every PIPE_PROGRESS_S
            interactive = sys.stderr.isatty()
            bar = tqdm(
                total=spec.runs,
                initial=len(table.done),
                unit="run",
                desc="campaign",
                dynamic_ncols=True,
                file=sys.stderr,
                mininterval=0.1 if interactive else PIPE_PROGRESS_S,
                maxinterval=10.0 if interactive else PIPE_PROGRESS_S,
            )
        fails = 0
        try:
            for res in start():
                table.append(res)
                fails += not res.passed
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(failed=fails, refresh=False)
        finally:
            if bar is not None:
                bar.close()
            close()
        complete = len(table.done) >= spec.runs
    if complete:
        RunTable(out_dir, loaded).finalize()
    wall = time.monotonic() - t0
    data = read_table(out_dir / TABLE)
    s = report.summarize(data, loaded)
    s["engine"], s["wall_s"], s["complete"] = desc, wall, complete
    (out_dir / "summary.md").write_text(report.render_markdown(s, loaded, desc, wall), "utf-8")
    s["plots"] = report.plot(data, s, out_dir / "plots")
    return s


def replay(loaded, seed: int, out_dir: Path, runner: str | None = None) -> int:
    from sitl.campaign.flight import fly
    from sitl.campaign.sampling import make_run

    run = make_run(loaded, seed=seed)
    rec = out_dir / f"replay-{seed}"
    rec.mkdir(parents=True, exist_ok=True)
    print(f"hexlink campaign --replay {seed}: {loaded.base_config_path.name}, mission {loaded.mission.name}")
    for k, v in run.params.items():
        print(f"  {k:22} {v:.6g}")
    res = fly(run, record_dir=rec, runner=runner)
    if res.error:
        print(f"run errored: {res.error}")
        return 1
    print(
        f"flew {res.metrics['flown_s']:.2f} s in {res.wall_s:.1f} s of wall time"
        + (f" — {res.metrics['crash']} at t = {res.metrics['crash_t_s']:.2f} s" if res.metrics["crash"] else "")
    )
    for k, v in res.metrics.items():
        print(f"  {k:34} {v}")
    print("checks:", ", ".join(f"{k.removeprefix('pass_')} {'ok' if v else 'FAIL'}" for k, v in res.checks.items()))
    print(f"plots and logs in {rec}: dofs.png, rotors.png, flight.tlog, ticks.csv, sim.csv")
    return 0


def main(args: argparse.Namespace) -> int:
    from sitl.campaign import report
    from sitl.campaign.engine import EngineError
    from sitl.campaign.spec import load_spec

    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", "value", "must be ≥ 1")
    loaded = load_spec(args.spec)
    out = Path(args.out) if args.out else Path(f"campaign-{Path(args.spec).stem}")
    if args.replay is not None:
        if not (0 <= args.replay <= 2**32 - 1):
            raise ConfigError("--replay", "SEED", "must be a run seed (0 … 2³²−1; see the run table's seed column)")
        return replay(loaded, args.replay, out)
    import signal

    def _term(signum, frame):  # a killed job stops like Ctrl-C: workers stopped, table kept
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _term)
    try:
        s = run_campaign(loaded, out, workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress)
    except EngineError as exc:
        print(f"hexlink: campaign: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: the finished runs are kept in {out}; run the same command again to resume", file=sys.stderr
        )
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.stdout.write(report.render_terminal(s, loaded, s["engine"], s["wall_s"]))
    print(f"table: {out / 'runs.csv'}   summary: {out / 'summary.md'}   plots: {', '.join(str(p) for p in s['plots'])}")
    if not s["complete"]:
        print("campaign incomplete: run the same command again to fly the rest")
    return 0
