"""The run table: one CSV row per run, appended (and flushed) as each run finishes.

Why CSV (docs/campaigns.md): a row appended and flushed per finished run is the whole resume
story — an interruption can at worst leave one partial last line, which :class:`RunTable`
cuts off on reopening; the finished runs are read back and skipped. Floats are written with
``repr`` (shortest round-trip form), so a value read back is the value computed, and a table
is compared value for value (even byte for byte once sorted). Parquet would need a part file
per batch and a compaction step for the same guarantee, and a 1,000-run table is ~1 MB.

Files in the output directory:

- ``runs.csv`` — the table. While a campaign runs, rows are in finishing order; when it
  completes, the file is rewritten sorted by run index (atomically: temp file + rename).
- ``campaign.json`` — the spec's fingerprint and columns: a resume into a directory that
  holds another campaign (a changed spec, base config or mission) is refused.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

from hexlink.errors import ConfigError
from sitl.campaign.evaluate import check_columns, metric_columns
from sitl.campaign.flight import RunResult

TABLE = "runs.csv"
META = "campaign.json"


def param_columns(spec) -> tuple[str, ...]:
    cols = []
    for name in spec.sampled():
        cols += [f"efficiency_{i}" for i in range(1, 7)] if name == "rotor_efficiency" else [name]
    return tuple(cols)


def columns(loaded) -> tuple[str, ...]:
    """Every column of the run table, in order."""
    spec = loaded.spec
    return (
        ("run", "seed")
        + param_columns(spec)
        + metric_columns(loaded.mission)
        + tuple(c for c in check_columns(spec.thresholds))
        + ("pass", "error")
    )


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)
    return str(v)


def result_row(res: RunResult, cols: tuple[str, ...]) -> list[str]:
    vals = {"run": res.index, "seed": res.seed, **res.params, **res.metrics, **res.checks, "error": res.error}
    if res.error:
        vals["pass"] = False
    return [_fmt(vals.get(c, "")) for c in cols]


def parse_value(col: str, s: str):
    """A table cell back to its value (floats, ints, bools for pass columns, strings)."""
    if col in ("error", "crash"):
        return s
    if s == "":
        return math.nan
    if col in ("run", "seed", "saturated_ticks", "failsafes", "ticks") or col == "pass" or col.startswith("pass_"):
        return int(s)
    return float(s)


class RunTable:
    """``runs.csv`` in ``out_dir``: open (create or resume), :meth:`append`, :meth:`finalize`."""

    def __init__(self, out_dir: str | Path, loaded):
        self.dir = Path(out_dir)
        self.path = self.dir / TABLE
        self.columns = columns(loaded)
        self.fingerprint = loaded.fingerprint
        self.done: dict[int, int] = {}  # run index → seed, of the finished runs
        self._fh = None

    def __enter__(self) -> RunTable:
        self.dir.mkdir(parents=True, exist_ok=True)
        meta_path = self.dir / META
        if meta_path.exists():
            meta = json.loads(meta_path.read_text("utf-8"))
            if meta.get("fingerprint") != self.fingerprint or tuple(meta.get("columns", ())) != self.columns:
                raise ConfigError(
                    str(self.dir),
                    "--out",
                    "holds a different campaign (spec, base config or mission "
                    "changed); choose another --out or delete it",
                )
        else:
            meta_path.write_text(
                json.dumps({"fingerprint": self.fingerprint, "columns": list(self.columns)}, indent=1), "utf-8"
            )
        if self.path.exists():
            self._recover()
        else:
            with open(self.path, "w", newline="", encoding="utf-8") as fh:
                csv.writer(fh).writerow(self.columns)
        self._fh = open(self.path, "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _recover(self) -> None:
        """Read the finished runs; cut off a partial last line left by an interruption."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            data = data[:cut]
        rows = list(csv.reader(io.StringIO(data.decode("utf-8"))))
        if not rows or tuple(rows[0]) != self.columns:
            raise ConfigError(str(self.path), "header", "not this campaign's run table")
        err = self.columns.index("error")
        for r in rows[1:]:
            if len(r) == len(self.columns) and not r[err]:  # a run that could not fly is flown again
                self.done[int(r[0])] = int(r[1])

    def append(self, res: RunResult) -> None:
        self._writer.writerow(result_row(res, self.columns))
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.done[res.index] = res.seed

    def finalize(self) -> None:
        """Rewrite the table sorted by run index (temp file + atomic rename)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        header, rows = read_rows(self.path)
        rows = list({int(r[0]): r for r in rows}.values())  # a retried run: its last row wins
        rows.sort(key=lambda r: int(r[0]))
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


def read_rows(path: str | Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    return header, [r for r in rows[1:] if len(r) == len(header)]


def read_table(path: str | Path) -> dict[str, list]:
    """The table as columns of parsed values (sorted by run index)."""
    header, rows = read_rows(path)
    rows = list({int(r[0]): r for r in rows}.values())
    rows.sort(key=lambda r: int(r[0]))
    return {c: [parse_value(c, r[k]) for r in rows] for k, c in enumerate(header)}
