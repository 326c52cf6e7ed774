"""Floods and ground-station loss during flight (issue 6), fast versions.

The full flood (20,000 datagrams/s for 10 s, with latency percentiles) is
bench/robustness/flood.py; here 2 s at 5,000/s with the same harness. Timing is not
asserted in tests — only that nothing is lost and the log stays small.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hexlink.link.codec import dialect as mav

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench" / "robustness"))
import common  # noqa: E402


def test_flood_at_the_gcs_port_loses_nothing(tmp_path):
    r = common.run_flood(tmp_path, rate_hz=5000.0, duration_s=2.0)
    assert r["junk_sent"] >= 9000, f"the flood ran: {r['junk_sent']} datagrams"
    assert r["alive"] and not r["traceback"], "the daemon stays up without a Traceback"
    c = r["counters"]
    assert r["resent_feedback"] == 0 and c["ticks"] == r["sim_feedback_sent"], (
        f"every feedback answered: {c['ticks']} ticks of {r['sim_feedback_sent']}, {r['resent_feedback']} resent"
    )
    assert r["param_values"] == r["valid"]["param_requests"] > 50, (
        f"every valid request answered: {r['valid']}, {r['param_values']}"
    )
    assert r["hover_error_m"] < 0.02, f"hover error {100 * r['hover_error_m']:.2f} cm during the flood"
    assert r["actuators_ok"], r["actuators_why"]
    assert r["log_lines"] <= 12, f"the log stays small (rate-limited): {r['log_lines']} lines"
    assert c["bad_datagrams"] >= 0.9 * r["junk_sent"], f"the junk was read and dropped: {c}"


def _gcs_loss_flight(tmp_path, action: str | None):
    over = {
        "failsafe": {"feedback_timeout_s": 2.0, "gcs_timeout_s": 0.3, **({"gcs_loss_action": action} if action else {})}
    }
    m = common.hover_mission(tmp_path, overrides=over, gcs_heartbeat_period_s=None)  # ours below
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    n = {"k": 0}

    def heartbeat(plant) -> None:  # 1 Hz would be too slow against lockstep time: every 10 periods
        n["k"] += 1
        if plant.t_s < 4.0 and n["k"] % 10 == 0:
            m.send(hb)

    common.on_each_period(m, heartbeat)
    with m:
        m.run_until(4.0)
        # the loss is declared on the daemon's wall clock (gcs_timeout_s); wait for the event,
        # bounded generously: a starved daemon on a loaded machine declares it late, not never
        deadline = time.monotonic() + 30
        while "ground station lost" not in common.daemon_log(m) and time.monotonic() < deadline:
            m.run_until(m.server.plant.t_s + 0.1)
        t_lost = m.server.plant.t_s
        m.run_until(t_lost + 8.0)
        texts = m.statustexts()
    return m, t_lost, texts


def test_gcs_heartbeat_loss_default_holds_the_setpoint(tmp_path):
    m, t_lost, texts = _gcs_loss_flight(tmp_path, None)
    log = common.daemon_log(m)
    assert "ground station lost; action: hold" in log, f"loss detected and the action logged: {log[-600:]}"
    err = common.hover_error_m(m, t_lost, t_lost + 8.0)
    assert err < 0.02, f"hold: still at the hover point ({100 * err:.2f} cm)"
    assert not any("->" in t for t in texts[2:]), f"no state change on hold: {texts}"


def test_gcs_heartbeat_loss_land_descends_to_the_ground(tmp_path):
    m, t_lost, texts = _gcs_loss_flight(tmp_path, "land")
    assert "ground station lost; action: land" in common.daemon_log(m), "loss detected"
    z_end = m.trace.pose[-1][2]
    assert abs(z_end) < 0.01, f"land: on the ground at the end, z = {z_end:.3f} m"
    assert "FLYING->IDLE: landed" in texts, f"landed and detected: {texts}"
    before = common.hover_error_m(m, 4.0, t_lost - 0.5)
    assert before < 0.02, f"held the hover while the ground station was there ({100 * before:.2f} cm)"
