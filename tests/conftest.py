"""Session-wide test configuration.

Per-run temporary folders: pytest's default base (``$TMPDIR/pytest-of-<user>/pytest-N``) is
shared by every run of the same user on the machine, and each run prunes the old ``pytest-N``
folders — so a second run (another clone, or another pytest in this clone) could delete the
files of a flight still running. Unless ``--basetemp`` is given, each run gets its own fresh
folder from :func:`tempfile.mkdtemp` (unique, made atomically), so no run can pick, clear or
prune another's. The folder is removed when the run passes and kept, and named, when it fails,
so a failure's logs stay to read. The test command stays ``python -m pytest -q -n 2``.

Hypothesis runs derandomized (profile ``ci``, the default): the property tests draw the same
examples on every run, so whether they pass does not depend on the run (issue 21: a fresh-clone
CI run failed once on an example no earlier run had drawn — a real decoder bug, fixed and kept as
a plain test in tests/test_stream_decoder.py). ``HEXLINK_HYPOTHESIS=explore`` draws new random
examples each run, for looking for more.

Two workers (pytest-xdist, ``-n 2 --dist loadgroup`` in the README's test command): every test
file is one group, so a module's fixtures (a flight, an autopilot) run once; the real-autopilot
tests (tests/e2e) are one group together, so no two autopilots ever fly at once, and they are
collected first, so their worker starts with them and the other worker runs the rest beside
them (issue 21: the suite's time on these 2 cores, 13–16 min in one process).
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HEXLINK_HYPOTHESIS", "ci"))

#: Prefix of the per-run base folders in the system temp directory.
BASETEMP_PREFIX = "hexlink-pytest-"


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    # xdist workers get their basetemp from the controller; an explicit --basetemp wins.
    if config.option.basetemp is None:
        config.option.basetemp = tempfile.mkdtemp(prefix=BASETEMP_PREFIX)
        config._hexlink_own_basetemp = config.option.basetemp


#: The xdist group of every test under tests/e2e: one worker flies them all, one after another.
AUTOPILOT_GROUP = "real-autopilots"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    e2e = os.path.join(os.path.dirname(__file__), "e2e") + os.sep
    for item in items:
        path = str(item.path)
        item.add_marker(pytest.mark.xdist_group(AUTOPILOT_GROUP if path.startswith(e2e) else path))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    own = getattr(session.config, "_hexlink_own_basetemp", None)
    if own is None:
        return
    if exitstatus == pytest.ExitCode.OK or exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        shutil.rmtree(own, ignore_errors=True)
    else:
        session.config._hexlink_kept_basetemp = own


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    kept = getattr(config, "_hexlink_kept_basetemp", None)
    if kept is not None:
        terminalreporter.write_line(f"temporary files of this run kept in {kept}")
