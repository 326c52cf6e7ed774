"""Fixtures for tests against the real ArduCopter SITL (``$HEXLINK_ARDUPILOT_SITL``).

``ardupilot_binary`` skips the test, with the reason, when the variable is unset or names no
executable. ``ardupilot`` starts SITL in the test's temporary directory with the bridge in
``scripts/``, the resting physics on its UDP port and a MAVLink peer (system 1, component 191,
the daemon's ids) on its TCP port, and stops all three afterwards, whatever happened.

``no_gc_pauses`` (every module here): the cyclic garbage collector is off while a module's
autopilots fly, and run once after. These tests keep every message and sample in Python objects
(hundreds of thousands by the end of a flight), and a full collection of them holds the GIL —
the physics thread's with it — for tens of ms on a free core and for over 0.5 s on a starved one:
SITL stops, and the daemon sees its feedback stop (issue 21: "FLYING->FAILSAFE: feedback lost"
in a CI run 1.8× slower than here, and here with the chain on one core beside three busy loops).
Reference counting still frees everything that is not a cycle.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from e2e.ardupilot import (
    ArduPilotSitl,
    MavlinkPeer,
    RestingPhysics,
    SitlUnavailable,
    find_binary,
)


@pytest.fixture(scope="module", autouse=True)
def no_gc_pauses() -> Iterator[None]:
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.collect()


@dataclass
class RunningSitl:
    sitl: ArduPilotSitl
    physics: RestingPhysics
    peer: MavlinkPeer


@pytest.fixture(scope="session")
def ardupilot_binary() -> Path:
    try:
        return find_binary()
    except SitlUnavailable as e:
        pytest.skip(str(e))


def start_sitl(binary: Path, workdir: Path, **kwargs) -> Iterator[RunningSitl]:
    """Generator behind the fixtures: physics first (SITL sends to it at once), then SITL,
    then the TCP peer (SITL waits for it before it runs); torn down in reverse order."""
    sitl = ArduPilotSitl(workdir, binary=binary, **kwargs)
    with RestingPhysics(sitl.physics_port) as physics:
        try:
            sitl.start()
            peer = MavlinkPeer(sitl.mavlink_port)
            try:
                yield RunningSitl(sitl, physics, peer)
            finally:
                peer.close()
        finally:
            sitl.stop()


@pytest.fixture(scope="module")
def ardupilot(ardupilot_binary, tmp_path_factory) -> Iterator[RunningSitl]:
    yield from start_sitl(ardupilot_binary, tmp_path_factory.mktemp("arducopter"))
