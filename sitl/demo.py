"""``hexlink demo``: fly the standard mission on the bundled simulator, print metrics, draw plots.

The mission (simulated time, lockstep — the same script the integration tests fly):

====  ===========================================================
t/s   ground station does
====  ===========================================================
0.5   arm (idle on the ground)
1     take off to z = −2 m
7     x +1 m                       13  y +1 m          19  z −1 m (to 3 m up)
25    roll +10°                    29  level
33    pitch +10° (tilted hover, position held)
39    roll +8°, pitch back to 0 (tilted hover)
45    level                        49  yaw +30°
56    land (z = 0)                 63  disarm
====  ===========================================================
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexlink.core.frames import DOF_INDEX
from hexlink.core.metrics import StepMetrics, step_metrics

#: The patent's airframe: beside the package in a checkout (editable install), else ./config.
DEFAULT_CONFIG = next(
    (
        p
        for p in (
            Path(__file__).resolve().parent.parent / "config" / "patent-hex.toml",
            Path("config") / "patent-hex.toml",
        )
        if p.exists()
    ),
    Path("config") / "patent-hex.toml",
)
END_S = 66.0


@dataclass(frozen=True)
class Segment:
    name: str
    dof: str
    t_start: float
    t_end: float
    start_value: float  # the DOF's setpoint before the step (m or rad)


#: The measured steps of the standard mission.
STEPS: tuple[Segment, ...] = (
    Segment("take-off", "z", 1.0, 7.0, 0.0),
    Segment("x +1 m", "x", 7.0, 13.0, 0.0),
    Segment("y +1 m", "y", 13.0, 19.0, 0.0),
    Segment("z -1 m", "z", 19.0, 25.0, -2.0),
    Segment("roll +10°", "roll", 25.0, 29.0, 0.0),
    Segment("pitch +10°", "pitch", 33.0, 39.0, 0.0),
    Segment("yaw +30°", "yaw", 49.0, 56.0, 0.0),
)
#: Tilted hover: pitch 10°, then roll 8°; position must hold throughout.
TILTED_HOVER = (33.0, 45.0)
HOVER_POINT = (1.0, 1.0, -3.0)


def script(m) -> None:
    """Schedule the standard mission on a :class:`sitl.mission.Mission`."""
    x, y, z = HOVER_POINT
    m.arm(0.5)
    m.goto(1.0, 0.0, 0.0, -2.0)
    m.goto(7.0, 1.0, 0.0, -2.0)
    m.goto(13.0, 1.0, 1.0, -2.0)
    m.goto(19.0, x, y, z)
    m.attitude(25.0, 10.0, 0.0, 0.0)
    m.attitude(29.0, 0.0, 0.0, 0.0)
    m.attitude(33.0, 0.0, 10.0, 0.0)
    m.attitude(39.0, 8.0, 0.0, 0.0)
    m.attitude(45.0, 0.0, 0.0, 0.0)
    m.attitude(49.0, 0.0, 0.0, 30.0)
    m.goto(56.0, x, y, 0.0)
    m.arm(63.0, arm=False)


def evaluate(t: np.ndarray, pose: np.ndarray, sp: np.ndarray) -> list[StepMetrics]:
    """Metrics of every step of the standard mission."""
    out = []
    for seg in STEPS:
        sel = (t >= seg.t_start - 1e-9) & (t < seg.t_end)
        out.append(step_metrics(t[sel], pose[sel], sp[sel], DOF_INDEX[seg.dof], seg.t_start, seg.start_value))
    return out


def step_bounds(cfg, band: float = 0.02) -> dict[str, float]:
    """Per step of :data:`STEPS`: the time (s) the minimum-time profile under the controller's
    limits (derived from the airframe unless ``[control]`` gives them) needs to enter the
    ``band`` around the target — what the airframe allows, for comparison with the flight."""
    from hexlink.config.build import control_params
    from hexlink.core.reference import step_bound

    params = control_params(cfg)
    targets = {seg.name: seg for seg in STEPS}
    out = {}
    script_targets = {
        "take-off": -2.0,
        "x +1 m": 1.0,
        "y +1 m": 1.0,
        "z -1 m": -3.0,
        "roll +10°": math.radians(10.0),
        "pitch +10°": math.radians(10.0),
        "yaw +30°": math.radians(30.0),
    }
    for name, seg in targets.items():
        j = DOF_INDEX[seg.dof]
        out[name] = step_bound(script_targets[name] - seg.start_value, params.limits[j], band)[0]
    return out


def tilted_hover_position_error(t: np.ndarray, pose: np.ndarray) -> float:
    """Largest distance (m) from the hover point during the tilted-hover segment."""
    sel = (t >= TILTED_HOVER[0]) & (t < TILTED_HOVER[1])
    return float(np.max(np.linalg.norm(pose[sel, 0:3] - np.array(HOVER_POINT), axis=1)))


def _plot_trace(trace, out_dir: Path, omega_min: float, omega_max: float, title: str) -> list[Path]:
    from matplotlib.figure import Figure

    t, pose, sp, omega = trace.arrays()
    files = []
    fig = Figure(figsize=(11, 10), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    names = ("x [m]", "y [m]", "z [m] (down)", "pitch [deg]", "roll [deg]", "yaw [deg]")
    for j, ax in enumerate(axes.T.flat):
        k = 1.0 if j < 3 else 180.0 / math.pi
        ax.plot(t, pose[:, j] * k, label="vehicle")
        ax.plot(t, sp[:, j] * k, "--", label="setpoint")
        ax.set_ylabel(names[j])
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{title}: each DOF against its setpoint")
    files.append(out_dir / "dofs.png")
    fig.savefig(files[-1], dpi=90)

    fig = Figure(figsize=(11, 4), layout="constrained")
    ax = fig.subplots()
    for i in range(omega.shape[1]):
        ax.plot(t, omega[:, i], label=f"rotor {i + 1}")
    ax.axhline(omega_min, color="k", ls=":", label="Ω_min")
    ax.axhline(omega_max, color="k", ls="--", label="Ω_max")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rotor speed [rad/s]")
    ax.legend(ncol=4, fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: rotor speeds")
    files.append(out_dir / "rotors.png")
    fig.savefig(files[-1], dpi=90)
    return files


def run_demo(args: argparse.Namespace) -> int:
    from sitl.mission import Mission

    config = Path(args.config) if args.config else DEFAULT_CONFIG
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    overrides = {
        "logging": {
            "tlog_path": str((out / "flight.tlog").resolve()),
            "tick_log_path": str((out / "ticks.csv").resolve()),
        }
    }
    print(f"hexlink demo: {config} — daemon + simulator in lockstep over loopback UDP")
    t0 = time.monotonic()
    with Mission(config, overrides=overrides, workdir=out, sim_log=out / "sim.csv") as m:
        script(m)
        m.run_until(END_S)
        m.idle(0.3)  # let the last messages arrive
        texts = m.statustexts()
    wall = time.monotonic() - t0
    t, pose, sp, _ = m.trace.arrays()
    print(f"flew {END_S:.0f} s of simulated time in {wall:.1f} s of wall time\n")
    print(
        "step metrics (2 % band; 'others' = largest deviation of the other five DOFs; 'bound' = the\n"
        "minimum-time jerk-limited profile's time into the same band under the controller's limits):"
    )
    bounds = step_bounds(m.cfg)
    for seg, metric in zip(STEPS, evaluate(t, pose, sp)):
        print(f"  {seg.name:11} {metric.row()}  bound {bounds[seg.name]:.2f} s")
    print(
        f"  tilted hover (pitch 10°, then roll 8°): position held within "
        f"{100 * tilted_hover_position_error(t, pose):.2f} cm"
    )
    print("\nground station saw:", "; ".join(texts))
    files = _plot_trace(m.trace, out, m.cfg.vehicle.omega_min_rad_s, m.cfg.vehicle.omega_max_rad_s, config.name)
    print("\nplots:", ", ".join(str(f) for f in files))
    print(
        f"logs:  {out / 'flight.tlog'} (MAVLink, both links), {out / 'ticks.csv'} (per tick), "
        f"{out / 'sim.csv'} (true state); `hexlink plot {out / 'ticks.csv'} --out {out}` draws more"
    )
    return 0


#: The plants issue 12 measures against: the config's own, a heavier, weaker, slower one than
#: its config (mass +20 %, k1 −10 %, motor τ ×2) and one whose rotor 1 drops to 70 % at 20 s.
SCENARIOS: dict[str, dict] = {
    "nominal": {},
    "mismatch": {"mismatch": {"mass_scale": 1.2, "thrust_coeff_scale": 0.9, "motor_time_constant_scale": 2.0}},
    "rotor 1 at 70 % from 20 s": {"faults": [{"time_s": 20.0, "rotor": 1, "efficiency": 0.7}]},
}
#: The hover after the fault: from the fault to the next setpoint change.
FAULT_HOLD = (20.0, 25.0)


def compare_scenarios(config: str | Path, out=sys.stdout, overrides: dict | None = None) -> dict[str, list]:
    """Fly the standard mission in process (no sockets, simulated clock; a few seconds each)
    on every plant of :data:`SCENARIOS` and print the step table of each, with the bound, and
    for the fault the largest position and attitude error over :data:`FAULT_HOLD`. Returns
    the metrics per scenario."""
    from hexlink.config import ScenarioConfig
    from sitl.inprocess import from_file

    results = {}
    for name, scenario in SCENARIOS.items():
        ov = {"failsafe": {"feedback_timeout_s": 2.0}, **(overrides or {})}
        with from_file(config, overrides=ov, scenario=ScenarioConfig(**scenario)) as f:
            script(f)
            f.run_until(END_S)
        t, pose, sp, _ = f.trace.arrays()
        bounds = step_bounds(f.cfg)
        metrics = evaluate(t, pose, sp)
        results[name] = metrics
        print(f"{Path(config).name}, {name}:", file=out)
        for seg, metric in zip(STEPS, metrics):
            print(f"  {seg.name:11} {metric.row()}  bound {bounds[seg.name]:.2f} s", file=out)
        print(f"  tilted hover: position held within {100 * tilted_hover_position_error(t, pose):.2f} cm", file=out)
        if scenario.get("faults"):
            sel = (t >= FAULT_HOLD[0]) & (t < FAULT_HOLD[1])
            dpos = float(np.max(np.linalg.norm(pose[sel, :3] - sp[sel, :3], axis=1)))
            datt = np.degrees(np.max(np.abs(pose[sel, 3:] - sp[sel, 3:]), axis=0))
            print(
                f"  after the fault ({FAULT_HOLD[0]:g}–{FAULT_HOLD[1]:g} s): position within {100 * dpos:.2f} cm, "
                f"pitch {datt[0]:.2f}°, roll {datt[1]:.2f}°, yaw {datt[2]:.2f}°",
                file=out,
            )
    return results


#: The experiments of TUM's comparison of geometric NDI and INDI on a fixed-tilt hexarotor
#: (arXiv 2605.12071), on the standard mission: per name a function of the config (its
#: [vehicle] and [sim]) giving (config overrides, ScenarioConfig kwargs).
def _lateral_load(cfg, fraction: float = 0.15) -> tuple[dict, dict]:
    # a steady wind whose drag on the hovering body is `fraction` of the weight (the simulator's
    # drag is linear in the air-relative speed, so it moves by c_v·v while the vehicle moves:
    # ~7 % at the mission's 1 m/s)
    w = fraction * cfg.vehicle.mass_kg * 9.80665 / cfg.sim.linear_drag_n_s_m
    return {"sim": {"wind_ned_m_s": (0.0, w, 0.0)}}, {}


def _rate(hz: float):
    return lambda cfg: ({"link": {"feedback_rate_hz": hz}, "sim": {"feedback_rate_hz": hz}}, {})


def _degraded(name: str):
    def f(cfg):
        from sitl.degraded import PROFILES

        prof = PROFILES[name]
        ov = {
            "sim": prof.sim_overrides(cfg.sim.feedback_rate_hz),
            "control": {
                "feedback_delay_s": prof.feedback_delay_ms / 1000.0,
                "actuation_delay_s": prof.actuation_delay_ms / 1000.0,
            },
        }
        return ov, {}

    f.profile = name  # evaluated with the settling band that fits the profile's noise
    return f


TUM_SCENARIOS: dict = {
    "rotor force coefficient +50 %": lambda cfg: ({}, {"mismatch": {"thrust_coeff_scale": 1.5}}),
    "rotor force coefficient -50 %": lambda cfg: ({}, {"mismatch": {"thrust_coeff_scale": 0.5}}),
    "lateral load 15 % of the weight": _lateral_load,
    "gusts 2 m/s (T 1 s)": lambda cfg: ({"sim": {"gust_amplitude_m_s": 2.0, "gust_time_constant_s": 1.0}}, {}),
    "control rate 100 Hz": _rate(100.0),
    "control rate 50 Hz": _rate(50.0),
    "degraded sensors (fc-ekf)": _degraded("fc-ekf"),
}


def tum_scenarios(config: str | Path, out=sys.stdout, names=None) -> dict[str, tuple]:
    """Fly the standard mission in process under each of :data:`TUM_SCENARIOS` (and nominal)
    and print one summary line each (2 % settling band; degraded sensors: the band of
    :func:`sitl.degraded.band_for`, 3σ of the feedback's own error): roll/pitch settling and
    overshoot (the attitude steps), x/y/z settling (the waypoints), yaw, the translation error
    during the rotation steps,
    tilted hover, and the largest position error while hovering level at the hover point
    (22–25 s and 46–49 s: the lateral load's hold). Returns per name (metrics, tilted hover m,
    hover hold m)."""
    import tomllib

    from hexlink.config import ScenarioConfig, config_from_dict
    from sitl.inprocess import from_file
    from sitl.mission import _merge

    raw = tomllib.loads(Path(config).read_text("utf-8"))
    base = config_from_dict(raw, str(config))
    results = {}
    todo = {"nominal": lambda cfg: ({}, {}), **TUM_SCENARIOS}
    for name, make in todo.items():
        if names is not None and name not in names:
            continue
        ov, sc = make(base)
        ov = _merge({"failsafe": {"feedback_timeout_s": 2.0}}, ov)
        with from_file(config, overrides=ov, scenario=ScenarioConfig(**sc)) as f:
            script(f)
            f.run_until(END_S)
        t, pose, sp, _ = f.trace.arrays()
        prof = getattr(make, "profile", None)
        if prof is None:
            metrics = {seg.name: m for seg, m in zip(STEPS, evaluate(t, pose, sp))}
        else:
            from sitl.degraded import PROFILES, band_for

            metrics = {}
            for seg in STEPS:
                sel = (t >= seg.t_start - 1e-9) & (t < seg.t_end)
                j = DOF_INDEX[seg.dof]
                band = band_for(PROFILES[prof], seg.dof, sp[sel][-1, j] - seg.start_value)
                metrics[seg.name] = step_metrics(t[sel], pose[sel], sp[sel], j, seg.t_start, seg.start_value, band)
        tilted = tilted_hover_position_error(t, pose)
        sel = ((t >= 22.0) & (t < 25.0)) | ((t >= 46.0) & (t < 49.0))  # hovering, level, at the hover point
        hold = float(np.max(np.linalg.norm(pose[sel, :3] - sp[sel, :3], axis=1)))
        coupling = max(
            v for n in ("roll +10°", "pitch +10°", "yaw +30°") for d, v in metrics[n].coupling.items() if d in "xyz"
        )
        r, p = metrics["roll +10°"], metrics["pitch +10°"]
        xyz = "/".join(f"{metrics[n].settling_s:.2f}" for n in ("x +1 m", "y +1 m", "z -1 m"))
        print(
            f"{Path(config).stem:11} {name:32} roll/pitch {r.settling_s:.2f}/{p.settling_s:.2f} s "
            f"{100 * r.overshoot:.1f}/{100 * p.overshoot:.1f} %  x/y/z {xyz} s  "
            f"yaw {metrics['yaw +30°'].settling_s:.2f} s  "
            f"coupling {100 * coupling:.2f} cm  tilted hover {100 * tilted:.2f} cm  hover hold {100 * hold:.2f} cm",
            file=out,
            flush=True,
        )
        results[name] = (metrics, tilted, hold)
    return results


if __name__ == "__main__":
    if "--scenarios" in sys.argv[1:]:
        # python -m sitl.demo --scenarios [--tum] [config.toml ...]: nominal, mismatch and fault,
        # then (--tum, or always) the TUM experiments, in process
        paths = [a for a in sys.argv[1:] if not a.startswith("--")] or [str(DEFAULT_CONFIG)]
        if "--tum-only" not in sys.argv[1:]:
            for path in paths:
                compare_scenarios(path)
        print("\nTUM experiments (arXiv 2605.12071) on the standard mission:")
        for path in paths:
            tum_scenarios(path)
        sys.exit(0)
    sys.exit(run_demo(argparse.Namespace(config=None, out="demo-out")))
