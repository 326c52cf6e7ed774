"""``hexlink export px4-params`` (hexlink/tools/px4_params.py) and the daemon's thrust setpoint.

PX4's effectiveness matrix is rebuilt here from the exported text alone, with PX4's own
formula (ActuatorEffectivenessRotors::computeEffectivenessMatrix: axis normalised,
thrust = CT·a, moment = CT·(p × a) − CT·KM·a, rows Mx My Mz Fx Fy Fz), and compared with
hexlink's B (hexlink.core.geometry) times Ω_max² — the scaling of u = Ω/Ω_max, thrust ∝ u².
"""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hexlink.config import load_config
from hexlink.core.frames import GRAVITY_M_S2
from hexlink.core.geometry import effectiveness_matrix
from hexlink.tools import px4_params as pp

ROOT = Path(__file__).resolve().parent.parent
AIRFRAMES = [ROOT / "config" / "patent-hex.toml", ROOT / "config" / "tilted-hex.toml"]


def px4_effectiveness(params: dict[str, float]) -> np.ndarray:
    """PX4's 6 × n matrix (Mx, My, Mz, Fx, Fy, Fz per unit normalised thrust u²) from parameters."""
    n = int(params["CA_ROTOR_COUNT"])
    E = np.zeros((6, n))
    for i in range(n):
        g = {k: params[f"CA_ROTOR{i}_{k}"] for k in ("PX", "PY", "PZ", "AX", "AY", "AZ", "CT", "KM")}
        a = np.array([g["AX"], g["AY"], g["AZ"]])
        a = a / np.linalg.norm(a)
        p = np.array([g["PX"], g["PY"], g["PZ"]])
        E[0:3, i] = g["CT"] * np.cross(p, a) - g["CT"] * g["KM"] * a
        E[3:6, i] = g["CT"] * a
    return E


def hexlink_in_px4_rows(B: np.ndarray) -> np.ndarray:
    """hexlink's rows (x, y, z, pitch, roll, yaw) in PX4's order (roll = Mx, pitch = My, yaw = Mz, Fx, Fy, Fz)."""
    return np.array([B[4], B[3], B[5], B[0], B[1], B[2]])


def exported(path: Path, **kw) -> dict[str, float]:
    cfg = load_config(path)
    return pp.parse_params_file(pp.render(pp.export_params(cfg, **kw), "params", source=str(path)))


@pytest.mark.parametrize("path", AIRFRAMES, ids=lambda p: p.stem)
def test_px4_effectiveness_from_the_exported_text_is_hexlinks_B(path):
    cfg = load_config(path)
    params = exported(path)
    E = px4_effectiveness(params)
    want = cfg.vehicle.omega_max_rad_s**2 * hexlink_in_px4_rows(effectiveness_matrix(cfg.vehicle))
    scale = np.max(np.abs(want), axis=1, keepdims=True)
    assert np.allclose(E / scale, want / scale, atol=2e-6), np.round(E / scale - want / scale, 7)
    # the comparison sees a wrong spin convention (KM of the other sign) and a mirrored layout
    flipped = {k: (-v if k.endswith("_KM") else v) for k, v in params.items()}
    assert not np.allclose(px4_effectiveness(flipped) / scale, want / scale, atol=1e-3)
    mirrored = {k: (-v if k.endswith(("_PY", "_AY")) else v) for k, v in params.items()}
    assert not np.allclose(px4_effectiveness(mirrored) / scale, want / scale, atol=1e-3)


@pytest.mark.parametrize("path", AIRFRAMES, ids=lambda p: p.stem)
def test_hover_command_lifts_the_weight_in_pxs_model(path):
    """MPC_THR_HOVER on every motor: with THR_MDL_FAC 0 the command is u, thrust CT·u² along
    each axis; the rotors' summed force must be the weight, straight up (both airframes are
    symmetric: the level-hover speeds are all equal)."""
    cfg = load_config(path)
    params = exported(path)
    assert params["THR_MDL_FAC"] == 0.0
    u = params["MPC_THR_HOVER"]
    E = px4_effectiveness(params)
    wrench = E @ np.full(E.shape[1], u * u)
    weight = cfg.vehicle.mass_kg * GRAVITY_M_S2
    assert wrench[5] == pytest.approx(-weight, rel=2e-4)  # up is −z
    assert np.allclose(wrench[:5], 0.0, atol=1e-3 * weight)
    assert 0.1 < u < 0.8  # PX4's range for MPC_THR_HOVER


def test_counts_outputs_and_failsafe():
    params = exported(AIRFRAMES[0])
    assert params["CA_ROTOR_COUNT"] == 6 and params["CA_AIRFRAME"] == 0
    assert [params[f"PWM_MAIN_FUNC{i}"] for i in range(1, 7)] == [101, 102, 103, 104, 105, 106]
    assert params["COM_OBL_RC_ACT"] == 4 and params["COM_OF_LOSS_T"] == 1.0
    assert "COM_OBL_RC_ACT" not in exported(AIRFRAMES[0], failsafe=False)


def test_the_three_formats_carry_the_same_values():
    cfg = load_config(AIRFRAMES[1])
    ps = pp.export_params(cfg)
    want = pp.parse_params_file(pp.render(ps, "params", source="x"))
    shell = {
        ln.split()[2]: float(ln.split()[3])
        for ln in pp.render(ps, "shell", source="x").splitlines()
        if ln.startswith("param set")
    }
    env = {
        ln.split("=")[0].removeprefix("PX4_PARAM_"): float(ln.split("=")[1])
        for ln in pp.render(ps, "env", source="x").splitlines()
        if ln.startswith("PX4_PARAM_")
    }
    assert shell == want == env
    assert len(want) == len(ps)
    types = {
        ln.split("\t")[2]: int(ln.split("\t")[4])
        for ln in pp.render(ps, "params", source="x").splitlines()
        if not ln.startswith("#")
    }
    assert types["CA_ROTOR_COUNT"] == pp.PARAM_INT32 and types["CA_ROTOR0_CT"] == pp.PARAM_REAL32
    with pytest.raises(ValueError, match="format"):
        pp.render(ps, "yaml", source="x")
    with pytest.raises(ValueError, match="columns"):
        pp.parse_params_file("1\t1\tX\n")


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "hexlink.cli", "export", "px4-params", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )


def test_cli_writes_the_file_and_refuses_bad_input(tmp_path):
    out = tmp_path / "hex.params"
    r = _cli("--config", str(AIRFRAMES[0]), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert pp.parse_params_file(out.read_text()) == exported(AIRFRAMES[0])
    r = _cli("--config", str(AIRFRAMES[0]), "--format", "env", "--no-failsafe")
    assert r.returncode == 0 and "PX4_PARAM_CA_ROTOR5_KM=" in r.stdout and "COM_OBL_RC_ACT" not in r.stdout
    # a vehicle that cannot hover: one line naming the problem, exit 2
    weak = tmp_path / "weak.toml"
    weak.write_text(AIRFRAMES[0].read_text().replace("mass_kg = 2.0", "mass_kg = 20.0"))
    r = _cli("--config", str(weak))
    assert r.returncode == 2 and "hover" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = _cli("--config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and r.stderr.strip(), r.stderr
    r = _cli("--config", str(AIRFRAMES[0]), "--out", str(tmp_path / "no" / "such" / "dir.params"))
    assert r.returncode == 1 and "cannot write" in r.stderr


# -- the daemon's vehicle_thrust_setpoint ---------------------------------------------------------


class _Bus:
    def __init__(self):
        self.out = []

    def publish(self, key, sample):
        self.out.append((key, sample))


def _backend(nav_offboard: bool):
    pytest.importorskip("cyclonedds")
    from hexlink.service.px4 import backend as bk

    bus = _Bus()
    b = bk.Px4Backend(bus)
    b.session = SimpleNamespace(
        counters=SimpleNamespace(count=lambda name: None), pending_arm=None, autopilot_state=lambda now_s, armed: None
    )
    b.px4_armed = True
    b.armed_by_us = True  # as after the daemon's own arm
    b.nav_state = bk.VS.NAVIGATION_STATE_OFFBOARD if nav_offboard else bk.VS.NAVIGATION_STATE_POSCTL
    return bk, bus, b


def test_thrust_setpoint_goes_with_every_actuator_motors_in_offboard():
    bk, bus, b = _backend(True)
    controls = [0.5, 0.6, 0.7, 0.4, 1.4, float("nan")] + [0.0] * 6  # clamped to 1, NaN → 0
    b.command(10, controls, armed=True)
    thrust = [s for k, s in bus.out if k == bk.THRUST]
    motors = [s for k, s in bus.out if k == bk.MOTORS]
    assert len(thrust) == len(motors) == 1
    assert thrust[0].xyz[0] == 0.0 and thrust[0].xyz[1] == 0.0
    assert thrust[0].xyz[2] == pytest.approx(-(0.5 + 0.6 + 0.7 + 0.4 + 1.0 + 0.0) / 6, abs=1e-6)
    assert thrust[0].timestamp_sample == motors[0].timestamp_sample
    b.command(20, controls, armed=False)  # the daemon not driving: motors NaN, thrust 0
    assert math.isnan(motors[0].control[6]) and [s for k, s in bus.out if k == bk.THRUST][-1].xyz[2] == 0.0
    assert b.summary()["px4_actuator_motors"] == 2


def test_no_thrust_setpoint_outside_offboard():
    """Outside OFFBOARD PX4's own rate controller publishes vehicle_thrust_setpoint."""
    bk, bus, b = _backend(False)
    b.command(10, [0.5] * 12, armed=True)
    assert not [s for k, s in bus.out if k in (bk.THRUST, bk.MOTORS)]


def test_attitude_setpoint_holds_the_attitude_and_the_collective_in_offboard():
    """Issue 20 section 3 (PX4's hand-over sag): PX4's attitude controller starts from the latest
    vehicle_attitude_setpoint when a failsafe takes the motors; the daemon keeps it at the
    vehicle's attitude (the latest odometry's q) and the collective it flies."""
    bk, bus, b = _backend(True)
    controls = [0.5, 0.6, 0.7, 0.4, 1.4, float("nan")] + [0.0] * 6
    b.command(10, controls, armed=True)
    assert not [s for k, s in bus.out if k == bk.ATTITUDE_SP], "no attitude before the first odometry"
    q = (0.9961946980917455, 0.08715574274765817, 0.0, 0.0)  # 10° of roll: cos 5°, sin 5°
    odometry = bk.msgs.VehicleOdometry(
        timestamp=2_000, timestamp_sample=2_000, pose_frame=bk.VO.POSE_FRAME_NED, q=list(q),
        velocity_frame=bk.VO.VELOCITY_FRAME_NED,
    )  # fmt: skip
    b.session.feedback_sample = lambda *a: None
    b._odometry(odometry, 0.0)
    assert b.last_q == pytest.approx(q)
    b.command(20, controls, armed=True)
    att = [s for k, s in bus.out if k == bk.ATTITUDE_SP]
    assert len(att) == 1 and att[0].q_d == pytest.approx(q, abs=1e-7)
    assert att[0].thrust_body == pytest.approx([0.0, 0.0, -(0.5 + 0.6 + 0.7 + 0.4 + 1.0 + 0.0) / 6], abs=1e-6)
    assert att[0].timestamp == [s for k, s in bus.out if k == bk.MOTORS][-1].timestamp
    b.last_q = (float("nan"), 0.0, 0.0, 0.0)  # never a NaN attitude to PX4
    b.command(30, controls, armed=True)
    assert len([s for k, s in bus.out if k == bk.ATTITUDE_SP]) == 1
    b.last_q = q
    b.nav_state = bk.VS.NAVIGATION_STATE_AUTO_LAND  # PX4's own controllers publish it there
    b.command(40, controls, armed=True)
    assert len([s for k, s in bus.out if k == bk.ATTITUDE_SP]) == 1


def test_a_px4_armed_by_someone_else_gets_nothing_until_it_disarms():
    """A daemon restarted while PX4 lands on its offboard-loss failsafe: OffboardControlMode
    would end that failsafe (PX4 returns to OFFBOARD) and the new daemon's all-NaN
    ActuatorMotors would stop the motors in the air. It publishes nothing until PX4 disarms."""
    bk, bus, b = _backend(True)
    b.armed_by_us = False
    b.px4_armed = False
    for nav in (bk.VS.NAVIGATION_STATE_AUTO_LAND, bk.VS.NAVIGATION_STATE_OFFBOARD):
        b._status(bk.VS(timestamp=1, arming_state=bk.VS.ARMING_STATE_ARMED, nav_state=nav, system_id=1), 0.0)
        b.command(10, [float("nan")] * 12, armed=False)
    assert bus.out == [] and b.summary()["px4_foreign_armed"] == 2
    b._status(
        bk.VS(
            timestamp=2,
            arming_state=bk.VS.ARMING_STATE_DISARMED,
            nav_state=bk.VS.NAVIGATION_STATE_AUTO_LOITER,
            system_id=1,
        ),
        0.0,
    )
    b.command(20, [float("nan")] * 12, armed=False)
    assert [k for k, _ in bus.out] == [bk.OFFBOARD], "disarmed PX4: the offboard stream again (arming needs it)"
    b.arm(True)  # our own arm: from here on we drive
    b._status(
        bk.VS(
            timestamp=3, arming_state=bk.VS.ARMING_STATE_ARMED, nav_state=bk.VS.NAVIGATION_STATE_OFFBOARD, system_id=1
        ),
        0.0,
    )
    b.command(30, [0.5] * 12, armed=True)
    assert {k for k, _ in bus.out[-3:]} >= {bk.MOTORS, bk.THRUST}


def test_a_stalled_daemon_reads_px4s_status_before_answering_its_waiting_odometry():
    """After a stall (SIGSTOP) the DDS readers hold the odometry PX4 sent meanwhile and the status
    saying it left OFFBOARD on its offboard-loss failsafe. Answered in arrival order, the first
    samples would have gone out as ActuatorMotors beside PX4's own allocator: the status is read
    first, and none goes out."""
    pytest.importorskip("cyclonedds")
    from hexlink.config import config_from_dict
    from hexlink.service.px4 import backend as bk

    odometry = [
        bk.msgs.VehicleOdometry(
            timestamp=t, timestamp_sample=t, pose_frame=bk.VO.POSE_FRAME_NED, q=[1.0, 0.0, 0.0, 0.0],
            velocity_frame=bk.VO.VELOCITY_FRAME_NED,
        )
        for t in (2_000_000, 2_010_000, 2_020_000)
    ]  # fmt: skip
    landing = bk.msgs.VehicleStatus(
        timestamp=2_025_000, arming_state=bk.VS.ARMING_STATE_ARMED, nav_state=bk.VS.NAVIGATION_STATE_AUTO_LAND
    )

    class _WaitingBus(_Bus):
        def __init__(self, *a, **k):
            super().__init__()
            self.waiting = [(bk.ODOMETRY, o, 0) for o in odometry] + [(bk.STATUS, landing, 0)]

        def take(self):
            waiting, self.waiting = self.waiting, []
            yield from waiting

    raw = tomllib.loads(AIRFRAMES[0].read_text())
    raw["link"] = dict(raw.get("link", {}), vehicle="px4-dds")
    link = bk.Px4Link(config_from_dict(raw), bus_factory=_WaitingBus).__enter__()
    b = link.backend
    seen = []
    b.session = SimpleNamespace(
        counters=SimpleNamespace(count=lambda name: None),
        pending_arm=None,
        autopilot_state=lambda now_s, armed: seen.append(("status", b.nav_state)),
        feedback_sample=lambda *a: (seen.append(("odometry", b.nav_state)), b.command(a[0], [0.5] * 12, armed=True)),
    )
    b.px4_armed, b.armed_by_us, b.nav_state = True, True, bk.VS.NAVIGATION_STATE_OFFBOARD  # before the stall
    assert link.drain(lambda: 0.0) == 4
    assert seen[0] == ("status", bk.VS.NAVIGATION_STATE_AUTO_LAND), seen
    assert [k for k, _ in link.bus.out if k in (bk.MOTORS, bk.THRUST, bk.ATTITUDE_SP)] == []
    assert b.withheld_not_offboard == 3
