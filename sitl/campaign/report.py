"""The campaign summary (terminal and Markdown) and its plots, from the run table.

Association with failure: for each sampled parameter, the rank-biserial correlation between
the parameter and the run's failure, r = 2·AUC − 1 with AUC = P(x of a failed run > x of a
passed run) from the Mann–Whitney U statistic (average ranks for ties). r lies in [−1, 1]:
+1 means every failed run had a larger value than every passed one, 0 no (monotone)
association. It is rank-based, so it does not care about units, skew or outliers, and works
for choice parameters (ties). It only sees monotone effects: a failure band in the middle of
a range (e.g. a wind direction) shows up in the scatter plot, not in r. The point-biserial
correlation (Pearson's r against the 0/1 failure) is printed beside it for reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sitl.campaign.evaluate import CHECKS

HIST_METRICS = (
    "max_tilt_deg",
    "min_altitude_margin_m",
    "max_overshoot_pct",
    "max_settling_s",
    "max_final_position_error_m",
    "max_coupling_m",
    "max_coupling_deg",
    "max_hold_error_m",
    "saturated_ticks",
)


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks, ties get their average rank."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    ranks = np.empty(len(x))
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def rank_biserial(x: np.ndarray, failed: np.ndarray) -> float:
    """2·AUC − 1 of x between failed and passed runs (NaN if a class is empty or x constant)."""
    nf, npass = int(failed.sum()), int((~failed).sum())
    if nf == 0 or npass == 0 or np.all(x == x[0]):
        return math.nan
    r = average_ranks(x)
    u = r[failed].sum() - nf * (nf + 1) / 2.0
    return float(2.0 * u / (nf * npass) - 1.0)


def point_biserial(x: np.ndarray, failed: np.ndarray) -> float:
    if failed.all() or (~failed).all() or np.all(x == x[0]):
        return math.nan
    return float(np.corrcoef(x, failed.astype(float))[0, 1])


def summarize(table: dict[str, list], loaded) -> dict:
    """Everything the summary shows, as plain data."""
    from sitl.campaign.table import param_columns

    n = len(table["run"])
    passed = np.array(table["pass"], dtype=bool) if n else np.zeros(0, dtype=bool)
    failed = ~passed
    checks = [c for c in table if c.startswith("pass_")]
    per_check = {c.removeprefix("pass_"): (int(np.sum(table[c])), n) for c in checks}
    errors = [(table["run"][i], table["seed"][i], table["error"][i]) for i in range(n) if table["error"][i]]
    crashes: dict[str, int] = {}
    for c in table.get("crash", []):
        if c:
            crashes[c] = crashes.get(c, 0) + 1
    params = [c for c in param_columns(loaded.spec) if c in table]
    assoc = []
    for p in params:
        x = np.array(table[p], dtype=float)
        ok = np.isfinite(x)
        assoc.append((p, rank_biserial(x[ok], failed[ok]), point_biserial(x[ok], failed[ok])))
    assoc.sort(key=lambda a: -abs(a[1]) if not math.isnan(a[1]) else 1.0)
    th = loaded.spec.thresholds

    def badness(i: int) -> tuple:
        worst = 0.0
        for name, (col, sense) in CHECKS.items():
            limit = getattr(th, name)
            if limit is None or col not in table:
                continue
            v = table[col][i]
            if isinstance(v, float) and math.isnan(v):
                b = math.inf
            elif sense == "max":
                b = v / limit if limit > 0 else (math.inf if v > 0 else 0.0)
            else:
                b = limit / v if v > 0 else math.inf
            worst = max(worst, b)
        nfail = sum(1 for c in checks if not table[c][i])
        return (bool(table["error"][i]) or table["crash"][i] != "", nfail, worst)

    # failed runs the airframe could not fly (the mission's poses outside the true plant's
    # attainable set: sitl.campaign.attainable) against those the controller lost
    from sitl.campaign.attainable import could_not_fly
    from sitl.campaign.sampling import make_run

    unflyable = []
    for i in range(n):
        if failed[i] and not table["error"][i]:
            why = could_not_fly(make_run(loaded, int(table["run"][i])))
            if why:
                unflyable.append((table["run"][i], table["seed"][i], why))

    order = sorted(range(n), key=lambda i: badness(i), reverse=True)
    worst = []
    for i in order[:5]:
        if passed[i]:
            break
        worst.append(
            {
                "run": table["run"][i],
                "seed": table["seed"][i],
                "failed": [c.removeprefix("pass_") for c in checks if not table[c][i]]
                or (["error"] if table["error"][i] else []),
                "crash": table["crash"][i] if "crash" in table else "",
                "max_tilt_deg": table["max_tilt_deg"][i],
                "min_altitude_margin_m": table["min_altitude_margin_m"][i],
                "params": {p: table[p][i] for p in [a[0] for a in assoc[:3]]},
                "error": table["error"][i],
            }
        )
    return {
        "runs": n,
        "passed": int(passed.sum()),
        "per_check": per_check,
        "errors": errors,
        "crashes": crashes,
        "association": assoc,
        "worst": worst,
        "params": params,
        "unflyable": unflyable,
        "controller_lost": int(failed.sum()) - len(unflyable) - len(errors),
    }


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "-"


def render_markdown(s: dict, loaded, engine: str = "", wall_s: float | None = None) -> str:
    spec = loaded.spec
    lines = [
        f"# Campaign: {loaded.base_config_path.name}, mission {loaded.mission.name}",
        "",
        f"- runs: {s['runs']} of {spec.runs}, seed {spec.seed}"
        + (f", engine: {engine}" if engine else "")
        + (f", wall time {wall_s:.1f} s" if wall_s is not None else ""),
        f"- **passed: {s['passed']} / {s['runs']} ({_pct(s['passed'], s['runs'])})**",
        f"- crashes / fly-aways: {', '.join(f'{k} {v}' for k, v in s['crashes'].items()) or 'none'}"
        + (f"; runs that errored: {len(s['errors'])}" if s["errors"] else ""),
        f"- failed runs the airframe could not fly (a mission pose outside the plant's attainable set): "
        f"{len(s.get('unflyable', ()))}; lost by the controller: {s.get('controller_lost', '-')}"
        + (
            f"; pass rate of the flyable runs: {_pct(s['passed'], s['runs'] - len(s['unflyable']))}"
            if "unflyable" in s
            else ""
        ),
        "",
        "| threshold | limit | pass rate |",
        "|---|---|---|",
    ]
    for name, (k, n) in s["per_check"].items():
        limit = "no crash or fly-away" if name == "no_crash" else f"{getattr(spec.thresholds, name):g}"
        lines.append(f"| {name} | {limit} | {k} / {n} ({_pct(k, n)}) |")
    lines += [
        "",
        "Parameters most associated with failure (rank-biserial r = 2·AUC − 1; + = failures at larger values):",
        "",
        "| parameter | rank-biserial r | point-biserial r |",
        "|---|---|---|",
    ]
    for p, r, pb in s["association"][:8]:
        lines.append(f"| {p} | {r:+.3f} | {pb:+.3f} |" if not math.isnan(r) else f"| {p} | - | - |")
    if s["worst"]:
        lines += [
            "",
            "Worst runs (`hexlink campaign SPEC --replay SEED` flies one again with plots and logs):",
            "",
            "| run | seed | failed | crash | max tilt (deg) | min altitude margin (m) | top parameters |",
            "|---|---|---|---|---|---|---|",
        ]
        for w in s["worst"]:
            ps = ", ".join(f"{k}={v:.4g}" for k, v in w["params"].items())
            lines.append(
                f"| {w['run']} | {w['seed']} | {', '.join(w['failed'])} | {w['crash'] or '-'} | "
                f"{w['max_tilt_deg']:.2f} | {w['min_altitude_margin_m']:.3f} | {ps} |"
            )
    if s["errors"]:
        lines += ["", "Runs that errored:", ""] + [f"- run {r} (seed {sd}): {e}" for r, sd, e in s["errors"][:10]]
    if s.get("unflyable"):
        lines += ["", "Runs the airframe could not fly (first 10):", ""] + [
            f"- run {r} (seed {sd}): {why}" for r, sd, why in s["unflyable"][:10]
        ]
    return "\n".join(lines) + "\n"


def render_terminal(s: dict, loaded, engine: str = "", wall_s: float | None = None) -> str:
    md = render_markdown(s, loaded, engine, wall_s)
    return "\n".join(line.replace("**", "") for line in md.splitlines() if not line.startswith("|---")) + "\n"


def plot(table: dict[str, list], s: dict, out_dir: Path) -> list[Path]:
    """metrics.png (histograms, failed runs stacked in red) and failure_scatter.png."""
    from matplotlib.figure import Figure

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    n = len(table["run"])
    if n == 0:
        return files
    passed = np.array(table["pass"], dtype=bool)
    mets = [m for m in HIST_METRICS if m in table]
    cols = 3
    rows = math.ceil(len(mets) / cols)
    fig = Figure(figsize=(12, 3.2 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax, m in zip(axes, mets):
        x = np.array(table[m], dtype=float)
        fin = np.isfinite(x)
        if fin.any():
            lo, hi = float(np.min(x[fin])), float(np.max(x[fin]))
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 31)
            ax.hist(
                [x[fin & passed], x[fin & ~passed]],
                bins=bins,
                stacked=True,
                color=["tab:blue", "tab:red"],
                label=["pass", "fail"],
            )
        ax.set_title(m + (f"  ({int((~fin).sum())} not finite)" if (~fin).any() else ""), fontsize="small")
        ax.grid(True, alpha=0.3)
    for ax in axes[len(mets) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize="small")
    fig.suptitle(f"{n} runs: metric histograms (red: failed runs)")
    files.append(out_dir / "metrics.png")
    fig.savefig(files[-1], dpi=80)

    ranked = [a[0] for a in s["association"] if not math.isnan(a[1])] or s["params"]
    if len(ranked) >= 1:
        px = ranked[0]
        py = ranked[1] if len(ranked) > 1 else None
        fig = Figure(figsize=(7, 5.5), layout="constrained")
        ax = fig.subplots()
        x = np.array(table[px], dtype=float)
        y = np.array(table[py], dtype=float) if py else np.zeros(n)
        ax.scatter(x[passed], y[passed], s=10, c="tab:blue", alpha=0.6, label="pass")
        ax.scatter(x[~passed], y[~passed], s=22, c="tab:red", marker="x", label="fail")
        ax.set_xlabel(px)
        ax.set_ylabel(py or "")
        ax.grid(True, alpha=0.3)
        ax.legend()
        ax.set_title("failures over the two parameters most associated with failure", fontsize="small")
        files.append(out_dir / "failure_scatter.png")
        fig.savefig(files[-1], dpi=80)
    return files
