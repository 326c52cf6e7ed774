"""Fixtures for tests against the real ArduCopter SITL (``$HEXLINK_ARDUPILOT_SITL``).

``ardupilot_binary`` skips the test, with the reason, when the variable is unset or names no
executable. ``ardupilot`` starts SITL in the test's temporary directory with the bridge in
``scripts/``, the resting physics on its UDP port and a MAVLink peer (system 1, component 191,
the daemon's ids) on its TCP port, and stops all three afterwards, whatever happened.
"""

from __future__ import annotations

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
