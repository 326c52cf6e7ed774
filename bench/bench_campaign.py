"""Campaign throughput and the published margin of the bundled airframes.

    python bench/bench_campaign.py rtf [--repeats 3]          # one standard-mission flight in process
    python bench/bench_campaign.py scaling [--runs 100]       # two workers vs one
    python bench/bench_campaign.py campaigns [--runs 1000]    # examples/campaign-{patent,tilted}-hex.toml

Goals (issue 13): ≥ 30× real time per worker for the standard mission in process; two
workers ≥ 1.8× the throughput of one on a 2-core machine. ``campaigns`` flies the 1,000-run
campaign of each bundled airframe (resumable: reruns skip finished runs) and prints the
summary table for the README.

Wall time on a shared machine is noisy: ``rtf`` also reports the CPU time of the flight
(``time.process_time``), which does not count time spent waiting for a core, and the load
average at the start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl.campaign.spec import load_spec, spec_from_dict


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def bench_rtf(args) -> None:
    """Standard mission in process, per airframe and physics rate; metric drift against the
    first rate (the airframes' own 1 kHz)."""
    from sitl.campaign.flight import fly
    from sitl.campaign.sampling import make_run

    rates = [float(r) for r in args.physics_rates.split(",")]
    for cfg in ("config/patent-hex.toml", "config/tilted-hex.toml"):
        ref = None
        for rate in rates:
            loaded = spec_from_dict(
                {"base_config": str(ROOT / cfg), "mission": "standard", "runs": 1, "physics_rate_hz": rate}
            )
            run = make_run(loaded, 0)
            fly(run)  # warm-up: imports and first-call costs are not the flight's
            walls, cpus = [], []
            for _ in range(args.repeats):
                t, c = time.perf_counter(), time.process_time()
                res = fly(run)
                walls.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
                assert not res.error, res.error
            sim = res.metrics["flown_s"]
            drift = ""
            if ref is None:
                ref = res.metrics
            else:
                keys = [
                    k
                    for k, v in ref.items()
                    if isinstance(v, float)
                    and v == v
                    and abs(v) != float("inf")
                    and k.endswith(("_final_error_m", "_coupling_m", "max_tilt_deg", "max_hold_error_m"))
                ]
                worst = max(keys, key=lambda k: abs(res.metrics[k] - ref[k]))
                drift = (
                    f"; largest metric change vs {rates[0]:g} Hz: {worst} {ref[worst]:.4g} → {res.metrics[worst]:.4g}"
                )
            print(f"{cfg} physics {rate:g} Hz: {sim:.0f} s simulated, {len(walls)} flights, {load()}")
            print(
                f"  wall median {statistics.median(walls):.2f} s → {sim / statistics.median(walls):.1f}× real time "
                f"(best {sim / min(walls):.1f}×); CPU median {statistics.median(cpus):.2f} s → "
                f"{sim / statistics.median(cpus):.1f}× per busy core{drift}",
                flush=True,
            )


def bench_scaling(args) -> None:
    """Throughput of the local pool with two workers against one (serial), same runs.

    Also prints the cores the workers actually got: the CPU seconds of all flights divided by
    the wall time. On a machine shared with other work that number, not the engine, bounds
    the speed-up.
    """
    import tomllib

    from sitl.campaign import engine
    from sitl.campaign.sampling import make_run

    data = tomllib.loads((ROOT / "examples" / "campaign-patent-hex.toml").read_text("utf-8"))
    data.update(
        runs=args.runs,
        base_config=str(ROOT / "config" / "patent-hex.toml"),
        mission=str(ROOT / "examples" / "campaign-mission-margin.toml"),
    )
    loaded = spec_from_dict(data, ROOT / "examples" / "bench.toml")
    runs = [make_run(loaded, i) for i in range(args.runs)]
    rates = {}
    for workers in (1, 2):
        desc, start, close = engine.results(runs, workers=workers)
        t = time.perf_counter()
        cpu = sum(r.cpu_s for r in start())
        wall = time.perf_counter() - t
        close()
        rates[workers] = args.runs / wall
        print(
            f"{desc}: {args.runs} runs of the 20 s margin mission in {wall:.1f} s = {rates[workers]:.2f} runs/s; "
            f"flights used {cpu:.1f} CPU-s = {cpu / wall:.2f} cores on average ({load()})",
            flush=True,
        )
    print(f"two workers / one: {rates[2] / rates[1]:.2f}×")


def bench_campaigns(args) -> None:
    from sitl.campaign import report
    from sitl.campaign.cli import run_campaign

    out_root = Path(args.out)
    for af in ("patent-hex", "tilted-hex"):
        loaded = load_spec(ROOT / "examples" / f"campaign-{af}.toml")
        if args.runs != loaded.spec.runs:
            import tomllib

            data = tomllib.loads((ROOT / "examples" / f"campaign-{af}.toml").read_text("utf-8"))
            data["runs"] = args.runs
            loaded = spec_from_dict(data, ROOT / "examples" / f"campaign-{af}.toml")
        print(f"== {af}: {loaded.spec.runs} runs, {args.workers} workers, {load()}", flush=True)
        t = time.perf_counter()
        s = run_campaign(loaded, out_root / af, workers=args.workers, progress=not args.no_progress)
        print(f"wall {time.perf_counter() - t:.0f} s this session ({load()})")
        sys.stdout.write(report.render_markdown(s, loaded, s["engine"], s["wall_s"]))
        sys.stdout.flush()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("rtf")
    s.add_argument("--repeats", type=int, default=3)
    s.add_argument(
        "--physics-rates",
        default="1000,250",
        help="comma-separated physics rates (Hz): the airframes' own 1000 first (the reference for the metric "
        "change), then the bundled campaigns' 250",
    )
    s = sub.add_parser("scaling")
    # enough runs that starting the worker processes (spawn: each imports numpy and pymavlink,
    # about a second) is amortised as it is in a real campaign
    s.add_argument("--runs", type=int, default=100)
    s = sub.add_parser("campaigns")
    s.add_argument("--runs", type=int, default=1000)
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--out", default="bench-campaigns")
    s.add_argument("--no-progress", action="store_true")
    args = p.parse_args()
    {"rtf": bench_rtf, "scaling": bench_scaling, "campaigns": bench_campaigns}[args.what](args)


if __name__ == "__main__":
    main()
