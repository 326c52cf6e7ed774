"""``hexlink run`` freezes its start-up heap for the cyclic garbage collector before the loop.

Once the config, the controllers, the session and both links exist, the daemon runs one full
collection and :func:`gc.freeze` (:func:`hexlink.service.daemon.freeze_startup_heap`): the
~49,000 start-up objects are never scanned by a collection again. What a collection then costs
is measured in bench/bench_gc.py, never asserted here.

``hexlink run`` goes through the real entry point (:func:`hexlink.cli.main`) in this process,
with ``Daemon.run`` replaced by a probe that looks at the collector's state at the moment the
control loop would start and returns at once. The interpreter's GC state (frozen objects,
thresholds, enabled), the root logger and the signal handlers are put back afterwards, so no
other test runs on a frozen heap.
"""

from __future__ import annotations

import gc
import logging
import signal
import socket
import weakref
from pathlib import Path

import pytest

from hexlink import cli
from hexlink.service import daemon as daemon_mod
from hexlink.service import logs

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "patent-hex.toml"


@pytest.fixture
def gc_state():
    """The interpreter's collector as it was: nothing frozen, same thresholds, same on/off."""
    assert gc.get_freeze_count() == 0, "the test process's heap is frozen already: this test proves nothing"
    threshold, enabled = gc.get_threshold(), gc.isenabled()
    try:
        yield threshold
    finally:
        gc.unfreeze()
        gc.set_threshold(*threshold)
        (gc.enable if enabled else gc.disable)()


@pytest.fixture
def process_state(monkeypatch):
    """``hexlink run`` installs a root log handler and SIGTERM/SIGINT handlers: restore them."""
    for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "HEXLINK_HEALTH_FILE", "HEXLINK_TEST_FAULT"):
        monkeypatch.delenv(var, raising=False)
    root = logging.getLogger()
    handlers, level, installed = list(root.handlers), root.level, logs._installed
    sigs = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in sigs.items():
            signal.signal(s, h)
        for h in root.handlers[:]:
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)
        logs._installed = installed


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tracked_unfrozen() -> set[int]:
    """ids of the objects the collector still scans (gc.get_objects() leaves the frozen ones out)."""
    return {id(o) for o in gc.get_objects()}


def test_run_freezes_the_startup_heap_before_the_loop(gc_state, process_state, monkeypatch, caplog):
    seen = {}

    def probe(self, should_stop=lambda: False):
        unfrozen = _tracked_unfrozen()
        seen["frozen"] = gc.get_freeze_count()
        seen["threshold"] = gc.get_threshold()
        seen["enabled"] = gc.isenabled()
        # what start-up built is in the permanent generation: tracked, but not scanned
        built = {
            "the config": self.cfg,
            "the session": self.session,
            "the session's codec": self.session.codec,
            "the vehicle link": self.vehicle,
            "the gcs link": self.gcs,
            "the recorder hooks": self.hooks,
        }
        seen["not frozen"] = [name for name, o in built.items() if not gc.is_tracked(o) or id(o) in unfrozen]
        return 0

    monkeypatch.setattr(daemon_mod.Daemon, "run", probe)
    caplog.set_level(logging.INFO, logger="hexlink.daemon")
    argv = ["run", "--config", str(CONFIG)]
    argv += ["--vehicle", f"udpout:127.0.0.1:{_free_port()}", "--gcs", f"udpout:127.0.0.1:{_free_port()}"]
    assert cli.main(argv) == 0
    assert seen, "the control loop was entered"
    assert seen["frozen"] > 10_000, f"the start-up heap is frozen when the loop starts: {seen['frozen']} objects"
    assert seen["not frozen"] == [], f"built before the loop but still scanned: {seen['not frozen']}"
    assert seen["enabled"], "the collector stays on (it still collects what the loop allocates)"
    assert seen["threshold"] == gc_state, (
        "the thresholds are the interpreter's (bench/bench_gc.py: raising gen 0's does not help)"
    )
    lines = [r.getMessage() for r in caplog.records if r.name == "hexlink.daemon" and "frozen" in r.getMessage()]
    assert len(lines) == 1, f"one INFO line at start-up: {lines}"
    assert str(seen["frozen"]) in lines[0], f"it says how many objects were frozen: {lines[0]!r}"
    assert [r.levelno for r in caplog.records if "frozen" in r.getMessage()] == [logging.INFO]


class _Node:
    def __init__(self) -> None:
        self.other = None


def test_freeze_collects_first_then_freezes_and_the_collector_still_runs(gc_state):
    a, b = _Node(), _Node()
    a.other, b.other = b, a  # a garbage cycle built "at start-up": reference counting cannot free it
    dead = weakref.ref(a)
    del a, b
    kept = [_Node()]
    n = daemon_mod.freeze_startup_heap()
    assert dead() is None, "start-up garbage in cycles is collected before the freeze (frozen, it would leak)"
    assert n == gc.get_freeze_count() > 0, "returns how many objects are frozen"
    assert gc.is_tracked(kept) and id(kept) not in _tracked_unfrozen(), "live start-up objects are frozen"
    c, d = _Node(), _Node()
    c.other, d.other = d, c  # garbage made after the freeze, in the loop
    later = weakref.ref(c)
    del c, d
    gc.collect()
    assert later() is None, "what the loop leaves in cycles is still collected"
