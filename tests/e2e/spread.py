"""Per-run record of the chain tests' asserted metrics, to set their bounds from the measured spread.

Off by default. With ``HEXLINK_CHAIN_METRICS=FILE`` set, each chain test module appends one JSON
line per flight to FILE: ``{"file", "flight", "run", "utc", "load": [1, 5, 15 min], "condition",
"metrics": {name: value}}`` — every metric the tests assert on, recorded before any assertion, so
a failed run is in the record too (``condition``: ``$HEXLINK_CHAIN_LOAD``, the runner's label, e.g.
``hog``). ``python -m e2e.spread FILE`` (from tests/) prints min / median / max and n of each
metric per file and flight, the largest quiet and loaded value, and the load averages seen
(docs/chain-metrics.jsonl holds the flights behind docs/autopilots.md "Chain test spread").
"""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
from collections import defaultdict

ENV = "HEXLINK_CHAIN_METRICS"
#: one id per pytest process: the flights of one run share it
RUN = f"{os.getpid()}-{datetime.datetime.now(datetime.UTC):%Y%m%dT%H%M%S}"


def _plain(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def record(file: str, flight: str, metrics: dict[str, float | None], **extra) -> None:
    """Append one flight's metrics to ``$HEXLINK_CHAIN_METRICS`` (nothing when it is unset)."""
    path = os.environ.get(ENV)
    if not path:
        return
    line = {
        "file": os.path.basename(file),
        "flight": flight,
        "run": RUN,
        "utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "load": [round(x, 2) for x in os.getloadavg()],
        "condition": os.environ.get("HEXLINK_CHAIN_LOAD", ""),  # the runner's label: quiet / hog
        "metrics": {k: _plain(v) for k, v in metrics.items()},
        **extra,
    }
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line) + "\n")


def summary(lines: list[dict]) -> list[tuple[str, str, str, int, float, float, float]]:
    """(file, flight, metric, n, min, median, max) over the lines, None values left out."""
    values: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for ln in lines:
        for k, v in ln["metrics"].items():
            if v is not None:
                values[(ln["file"], ln["flight"], k)].append(v)
    out = []
    for (f, fl, k), vs in sorted(values.items()):
        vs = sorted(vs)
        n = len(vs)
        med = vs[n // 2] if n % 2 else 0.5 * (vs[n // 2 - 1] + vs[n // 2])
        out.append((f, fl, k, n, vs[0], med, vs[-1]))
    return out


def _max_by_condition(lines: list[dict]) -> dict[tuple[str, str, str, str], float]:
    """(file, flight, metric, "quiet" | "loaded") → the largest value; every condition but
    ``quiet`` (``hog``, ``shared``: something else ran beside the flight) counts as loaded."""
    out: dict[tuple[str, str, str, str], float] = {}
    for ln in lines:
        cond = "quiet" if ln.get("condition") == "quiet" else "loaded"
        for k, v in ln["metrics"].items():
            if v is not None:
                key = (ln["file"], ln["flight"], k, cond)
                out[key] = max(out.get(key, v), v)
    return out


def main(argv: list[str]) -> int:
    lines = [json.loads(s) for p in argv for s in open(p, encoding="utf-8") if s.strip()]
    loads = defaultdict(list)
    for ln in lines:
        loads[(ln["file"], ln["flight"])].append(ln["load"][0])
    for (f, fl), ls in sorted(loads.items()):
        print(f"{f} {fl}: {len(ls)} flights, load (1 min) {min(ls):.1f}–{max(ls):.1f}")
    by_cond = _max_by_condition(lines)
    print("| file | flight | metric | n | min | median | max | quiet max | loaded max |")
    print("|---|---|---|---|---|---|---|---|---|")
    for f, fl, k, n, lo, med, hi in summary(lines):
        q, ld = (by_cond.get((f, fl, k, c)) for c in ("quiet", "loaded"))
        qs, ls_ = ("—" if v is None else f"{v:.4g}" for v in (q, ld))
        print(f"| {f} | {fl} | {k} | {n} | {lo:.4g} | {med:.4g} | {hi:.4g} | {qs} | {ls_} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
