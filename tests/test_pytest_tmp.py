"""Each pytest run has its own temporary base folder (tests/conftest.py), so concurrent runs on one
machine — two clones, or two runs in one clone — never clear or prune each other's files."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PREFIX = "hexlink-pytest-"  # tests/conftest.py's BASETEMP_PREFIX

#: A run that writes a file into its tmp_path, says where, then waits for the outer test's go
#: (an event, no duration) and checks its file is still there.
HOLDER = """
import os, time
from pathlib import Path

def test_hold(tmp_path):
    mine = tmp_path / "flight.log"
    mine.write_text("mine")
    Path(os.environ["REPORT"]).write_text(str(mine))
    go = Path(os.environ["GO"])
    while not go.exists():
        time.sleep(0.01)
    assert mine.read_text() == "mine"
"""

#: A short run that passes (and so removes its own base folder).
OTHER = """
def test_other(tmp_path):
    (tmp_path / "x").write_text("x")
"""


def project(root: Path, name: str, body: str) -> Path:
    d = root / name
    d.mkdir()
    shutil.copy(HERE / "conftest.py", d / "conftest.py")
    (d / "test_it.py").write_text(body)
    return d


def pytest_in(d: Path, env: dict, *args: str) -> list[str]:
    return [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args, str(d)]


def test_this_run_has_its_own_base_folder(tmp_path_factory):
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    # Either given on the command line or made fresh for this run, never pytest's shared default.
    assert "pytest-of-" not in str(base)
    if "--basetemp" not in " ".join(sys.argv) and "basetemp" not in os.environ.get("PYTEST_ADDOPTS", ""):
        assert base.name.startswith(PREFIX)


def test_concurrent_runs_never_touch_each_others_files(tmp_path):
    report, go = tmp_path / "report", tmp_path / "go"
    env = {**os.environ, "REPORT": str(report), "GO": str(go)}
    env.pop("PYTEST_ADDOPTS", None)
    holder_dir = project(tmp_path, "holder", HOLDER)
    other_dir = project(tmp_path, "other", OTHER)
    holder = subprocess.Popen(pytest_in(holder_dir, env), env=env, cwd=holder_dir, stdout=subprocess.PIPE, text=True)
    try:
        while not report.exists() and holder.poll() is None:
            time.sleep(0.02)
        assert report.exists(), holder.communicate()[0]
        mine = Path(report.read_text())
        assert mine.name == "flight.log"
        assert mine.resolve().is_relative_to(Path(tempfile.gettempdir()).resolve())
        assert PREFIX in str(mine)
        # Four full runs beside it (more than pytest's default retention of three) each make,
        # use and remove their own base folder.
        for _ in range(4):
            r = subprocess.run(pytest_in(other_dir, env), env=env, cwd=other_dir, capture_output=True, text=True)
            assert r.returncode == 0, r.stdout + r.stderr
            assert mine.read_text() == "mine"
    finally:
        go.write_text("go")
        out = holder.communicate(timeout=60)[0]
    assert holder.returncode == 0, out
    # the holder passed, so its base folder is gone
    assert not mine.exists()


def test_a_failed_run_keeps_its_files_and_says_where(tmp_path):
    d = project(tmp_path, "failing", "def test_fail(tmp_path):\n    (tmp_path / 'log').write_text('x')\n    assert 0\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    r = subprocess.run(pytest_in(d, env), env=env, cwd=d, capture_output=True, text=True)
    assert r.returncode == 1
    kept = [ln.split(" kept in ", 1)[1] for ln in r.stdout.splitlines() if " kept in " in ln]
    assert len(kept) == 1, r.stdout
    logs = list(Path(kept[0]).rglob("log"))
    assert [p.read_text() for p in logs] == ["x"]
    shutil.rmtree(kept[0])


def test_explicit_basetemp_is_used(tmp_path):
    d = project(tmp_path, "explicit", OTHER)
    base = tmp_path / "given"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    r = subprocess.run(pytest_in(d, env, f"--basetemp={base}"), env=env, cwd=d, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (base / "test_other0" / "x").read_text() == "x"
