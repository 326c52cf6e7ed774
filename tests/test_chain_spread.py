"""tests/e2e/spread.py, the chain metrics' record and summary (no autopilot needed)."""

from __future__ import annotations

import json

from e2e import spread


def _line(cond: str, **metrics) -> dict:
    return {"file": "f.py", "flight": "m", "run": "1", "utc": "", "load": [1.0, 1.0, 1.0], "condition": cond,
            "metrics": metrics}  # fmt: skip


def test_summary_and_the_worst_per_condition(tmp_path, monkeypatch, capsys):
    lines = [_line("quiet", a=1.0, b=None), _line("hog", a=3.0), _line("shared", a=2.0), _line("quiet", a=5.0)]
    assert spread.summary(lines) == [("f.py", "m", "a", 4, 1.0, 2.5, 5.0)], "None is left out; median of 4"
    worst = spread._max_by_condition(lines)
    assert worst[("f.py", "m", "a", "quiet")] == 5.0 and worst[("f.py", "m", "a", "loaded")] == 3.0
    path = tmp_path / "m.jsonl"
    path.write_text("".join(json.dumps(ln) + "\n" for ln in lines))
    assert spread.main([str(path)]) == 0
    assert "| f.py | m | a | 4 | 1 | 2.5 | 5 | 5 | 3 |" in capsys.readouterr().out


def test_record_appends_one_line_per_flight_only_when_asked(tmp_path, monkeypatch):
    path = tmp_path / "m.jsonl"
    monkeypatch.delenv(spread.ENV, raising=False)
    spread.record("x/test_a.py", "mission", {"m": 1.0})
    assert not path.exists()
    monkeypatch.setenv(spread.ENV, str(path))
    monkeypatch.setenv("HEXLINK_CHAIN_LOAD", "hog")
    spread.record("x/test_a.py", "mission", {"m": 1.0, "bad": float("nan")})
    (ln,) = [json.loads(s) for s in path.read_text().splitlines()]
    assert ln["file"] == "test_a.py" and ln["condition"] == "hog" and ln["metrics"] == {"m": 1.0, "bad": None}
