"""Degraded feedback: named profiles of an autopilot's noisy, late estimate, and the standard
mission flown under one of them (in process, deterministic).

A profile sets the ``[sim]`` knobs of :mod:`sitl.plant` (so a UDP run with the same ``[sim]``
sees the same feedback): white body-rate noise, attitude and position (and velocity) error
correlated over a time constant (Ornstein–Uhlenbeck), the feedback reported late and the motor
command applied late by whole feedback periods.

========  ==========  ==========  =================  ========  ===========
profile   rate noise  attitude    position           feedback  actuation
          (white)     (T 0.3 s)   (T 1.5 s)          delay     delay
========  ==========  ==========  =================  ========  ===========
exact     0           0           0                  0         0
mocap     0.3°/s      0.05°       1 mm               4 ms      4 ms
fc-ekf    1°/s        0.15°       1 cm               8 ms      4 ms
harsh     2°/s        0.3°        3 cm               16 ms     8 ms
========  ==========  ==========  =================  ========  ===========

The velocity error of each profile is its position error over its time constant (σ_p / 1.5 s:
0.7 mm/s, 6.7 mm/s, 2 cm/s), correlated over 0.3 s. The delays must be whole feedback
periods at the config's feedback rate (4 ms at the default 250 Hz).

``python -m sitl.degraded [--profile NAME ...] [--untold] [config.toml ...]`` prints the table
(default: mocap, fc-ekf, harsh on patent-hex, tilted-hex, uneven-hex; the daemon is told the
profile's delays unless ``--untold``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexlink.core.frames import DOF_INDEX
from hexlink.core.metrics import StepMetrics, step_metrics
from hexlink.errors import ConfigError


@dataclass(frozen=True)
class FeedbackProfile:
    """One kind of feedback: white rate noise, correlated attitude/position errors, delays."""

    name: str
    rate_noise_deg_s: float = 0.0
    attitude_error_deg: float = 0.0
    position_error_m: float = 0.0
    feedback_delay_ms: float = 0.0
    actuation_delay_ms: float = 0.0
    attitude_time_constant_s: float = 0.3
    position_time_constant_s: float = 1.5
    velocity_time_constant_s: float = 0.3

    @property
    def velocity_error_m_s(self) -> float:
        return self.position_error_m / self.position_time_constant_s

    def periods(self, delay_ms: float, feedback_rate_hz: float) -> int:
        """A delay in whole feedback periods; ConfigError unless it is one."""
        n = delay_ms * feedback_rate_hz / 1000.0
        if abs(n - round(n)) > 1e-6:
            raise ConfigError(
                f"profile {self.name}",
                "sim.feedback_rate_hz",
                f"a {delay_ms:g} ms delay is {n:g} feedback periods at {feedback_rate_hz:g} Hz: must be whole",
            )
        return round(n)

    def sim_overrides(self, feedback_rate_hz: float = 250.0) -> dict:
        """The ``[sim]`` table that flies this profile."""
        return {
            "rate_noise_rad_s": math.radians(self.rate_noise_deg_s),
            "attitude_error_rad": math.radians(self.attitude_error_deg),
            "attitude_error_time_constant_s": self.attitude_time_constant_s,
            "position_error_m": self.position_error_m,
            "position_error_time_constant_s": self.position_time_constant_s,
            "velocity_error_m_s": self.velocity_error_m_s,
            "velocity_error_time_constant_s": self.velocity_time_constant_s,
            "feedback_delay_periods": self.periods(self.feedback_delay_ms, feedback_rate_hz),
            "actuation_delay_periods": self.periods(self.actuation_delay_ms, feedback_rate_hz),
        }

    def label(self) -> str:
        return (
            f"{self.rate_noise_deg_s:g}°/s, {self.attitude_error_deg:g}°, {100 * self.position_error_m:g} cm, "
            f"{self.feedback_delay_ms:g} + {self.actuation_delay_ms:g} ms"
        )


PROFILES: dict[str, FeedbackProfile] = {
    "exact": FeedbackProfile("exact"),
    "mocap": FeedbackProfile("mocap", 0.3, 0.05, 0.001, 4.0, 4.0),
    "fc-ekf": FeedbackProfile("fc-ekf", 1.0, 0.15, 0.01, 8.0, 4.0),
    "harsh": FeedbackProfile("harsh", 2.0, 0.3, 0.03, 16.0, 8.0),
}

#: A vehicle farther than this from its setpoint (m) at any time between take-off and landing, or farther
#: than FLY_AWAY_FINAL_M from the landing point at the end, flew away.
FLY_AWAY_M = 1.5
FLY_AWAY_FINAL_M = 0.5
#: The settling band is 2 % of the step or this many standard deviations of the feedback's own
#: error on that DOF, whichever is wider (the vehicle follows its estimate, not the truth).
BAND_SIGMAS = 3.0


@dataclass(frozen=True)
class ProfileResult:
    """The standard mission under one profile: the step metrics (of :data:`sitl.demo.STEPS`)
    and the summary the issue's tables use."""

    config: str
    profile: FeedbackProfile
    steps: dict[str, StepMetrics]
    tilted_hover_m: float  # largest distance from the hover point, pitch 10° then roll 8°
    max_position_error_m: float  # largest |position − setpoint| from take-off to landing
    final_offset_m: float  # horizontal distance from the landing point at the end
    saturated_ticks: int

    @property
    def fly_away(self) -> bool:
        return not (self.max_position_error_m <= FLY_AWAY_M and self.final_offset_m <= FLY_AWAY_FINAL_M)

    @property
    def coupling_m(self) -> float:
        """Largest translation error during the rotation steps (roll, pitch, yaw)."""
        return max(
            v
            for name in ("roll +10°", "pitch +10°", "yaw +30°")
            for d, v in self.steps[name].coupling.items()
            if d in ("x", "y", "z")
        )

    def row(self) -> str:
        s = self.steps
        rp = [s["roll +10°"], s["pitch +10°"]]
        xyz = [s["x +1 m"], s["y +1 m"], s["z -1 m"]]
        return (
            f"{Path(self.config).stem:12} {self.profile.name:7} roll/pitch settle "
            f"{rp[0].settling_s:5.2f}/{rp[1].settling_s:5.2f} s overshoot {100 * rp[0].overshoot:5.1f}/"
            f"{100 * rp[1].overshoot:5.1f} %  x/y/z settle {'/'.join(f'{m.settling_s:.2f}' for m in xyz)} s  "
            f"yaw {s['yaw +30°'].settling_s:.2f} s  coupling {100 * self.coupling_m:5.2f} cm  "
            f"tilted hover {100 * self.tilted_hover_m:5.2f} cm  {'FLY-AWAY' if self.fly_away else 'no fly-away'}"
        )


def band_for(profile: FeedbackProfile, dof: str, step: float) -> float:
    """The relative settling band of a step of ``step`` (m or rad) in ``dof`` (see BAND_SIGMAS)."""
    sigma = profile.position_error_m if dof in ("x", "y", "z") else math.radians(profile.attitude_error_deg)
    return max(0.02, BAND_SIGMAS * sigma / abs(step)) if step else 0.02


def fly_profile(
    config: str | Path,
    profile: FeedbackProfile | str,
    *,
    overrides: dict | None = None,
    scenario=None,
    seed: int = 0,
    tell_delay: bool = True,
) -> ProfileResult:
    """Fly :func:`sitl.demo.script` (the standard mission) in process on ``config`` under
    ``profile`` (``overrides`` merged over it: a [control] change to judge); deterministic for
    a given ``seed`` (the plant's noise seed). ``tell_delay``: the daemon's config is given the
    profile's delays (``control.feedback_delay_s``, ``actuation_delay_s``), as a user who knows
    the autopilot's would; False flies it unaware (the compensation off, the measured age unused)."""
    import tomllib

    from hexlink.config import ScenarioConfig
    from sitl.demo import END_S, HOVER_POINT, STEPS, script, tilted_hover_position_error
    from sitl.inprocess import from_file
    from sitl.mission import _merge

    prof = PROFILES[profile] if isinstance(profile, str) else profile
    raw = tomllib.loads(Path(config).read_text("utf-8"))
    rate = float(raw.get("sim", {}).get("feedback_rate_hz", 250.0))
    ov = {"failsafe": {"feedback_timeout_s": 2.0}, "sim": {**prof.sim_overrides(rate), "seed": seed}}
    if tell_delay:
        ov["control"] = {
            "feedback_delay_s": prof.feedback_delay_ms / 1000.0,
            "actuation_delay_s": prof.actuation_delay_ms / 1000.0,
        }
    else:  # unaware: neither told nor measured (by default the daemon measures the feedback's age)
        ov["control"] = {"feedback_delay_source": "configured"}
    ov = _merge(ov, overrides or {})
    with from_file(config, overrides=ov, scenario=scenario if scenario is not None else ScenarioConfig()) as f:
        script(f)
        f.run_until(END_S)
    t, pose, sp, _ = f.trace.arrays()
    steps = {}
    for seg in STEPS:
        sel = (t >= seg.t_start - 1e-9) & (t < seg.t_end)
        j = DOF_INDEX[seg.dof]
        target = sp[sel][-1, j]
        band = band_for(prof, seg.dof, target - seg.start_value)
        steps[seg.name] = step_metrics(t[sel], pose[sel], sp[sel], j, seg.t_start, seg.start_value, band)
    after = (t >= STEPS[0].t_end) & (t < STEPS[-1].t_end)  # from take-off done to landing
    err = np.linalg.norm(pose[after, :3] - sp[after, :3], axis=1)
    max_err = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
    final = float(np.hypot(pose[-1, 0] - HOVER_POINT[0], pose[-1, 1] - HOVER_POINT[1]))
    return ProfileResult(
        str(config),
        prof,
        steps,
        tilted_hover_position_error(t, pose),
        max_err,
        final if math.isfinite(final) else math.inf,
        f.session.counters.saturated_ticks,
    )


def main(argv: list[str]) -> int:
    names = []
    configs = []
    tell = True
    it = iter(argv)
    for a in it:
        if a == "--profile":
            names.append(next(it))
        elif a == "--untold":
            tell = False
        else:
            configs.append(a)
    names = names or ["mocap", "fc-ekf", "harsh"]
    root = Path(__file__).resolve().parent.parent / "config"
    configs = configs or [str(root / f"{n}.toml") for n in ("patent-hex", "tilted-hex", "uneven-hex")]
    for name in names:
        print(f"profile {name}: {PROFILES[name].label()}")
        for c in configs:
            print("  " + fly_profile(c, name, tell_delay=tell).row(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
