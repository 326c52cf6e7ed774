"""hexlink.core.flight: landing detection (pure)."""

from __future__ import annotations

import pytest

from hexlink.core.control import Feedback, Setpoint
from hexlink.core.flight import landed

GROUND = 0.0
ON_GROUND = Setpoint((0.0, 0.0, 0.0))


def _fb(height_m: float, vz_m_s: float = 0.0) -> Feedback:
    return Feedback(1.0, (0.0, 0.0, GROUND - height_m), (0.0, 0.0, vz_m_s), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "height_m, vz, thrust, setpoint_z, expect, why",
    [
        (0.00, 0.0, None, 0.0, True, "on the ground, still"),
        (0.04, 0.0, 0.95, 0.0, True, "within the 5 cm band, whatever the thrust"),
        (0.08, 0.0, 0.95, 0.0, False, "8 cm up holding its weight: hovering, not landed"),
        (
            0.08,
            0.0,
            0.31,
            0.0,
            True,
            "8 cm up (an estimate's offset) pressing down at 31 % of its weight: ground contact",
        ),
        (0.08, 0.0, None, 0.0, False, "8 cm up, thrust unknown: not landed"),
        (0.30, 0.0, 0.31, 0.0, True, "30 cm up (an estimate 30 cm off) pressing at 31 %, still: ground contact"),
        (0.30, 0.0, 0.95, 0.0, False, "30 cm up holding its weight: hovering"),
        (0.00, 0.3, 0.95, 0.0, False, "moving vertically at 0.3 m/s, holding its weight"),
        (0.00, 0.3, 0.31, 0.0, True, "pressing at 31 %: 0.3 m/s is an estimate creeping (in the air: 0.5 g down)"),
        (0.00, 0.6, 0.31, 0.0, False, "pressing and moving vertically at 0.6 m/s: falling"),
        (0.00, 0.0, 0.31, -1.0, False, "the setpoint is in the air"),
    ],
)
def test_landing_detection(height_m, vz, thrust, setpoint_z, expect, why):
    sp = Setpoint((0.0, 0.0, setpoint_z))
    assert landed(sp, _fb(height_m, vz), GROUND, thrust) is expect, why
