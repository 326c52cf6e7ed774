"""Runs from (campaign seed, run index): seeds, sampled parameters, the plant's scenario.

Run ``i`` of a campaign with seed ``S`` has the seed ``run_seed(S, i)`` (32 bits, from numpy's
``SeedSequence([S, i])``); every sampled value of the run derives from that seed alone, each
parameter from its own stream ``SeedSequence([run_seed, k])`` (``k`` = the parameter's place
in :data:`~sitl.campaign.spec.PARAMETERS`). So a run does not depend on which other runs are
flown, in which order, or where; adding a distribution does not change the other parameters'
draws; and ``--replay SEED`` rebuilds the run from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexlink.config import MismatchConfig, RotorFault, ScenarioConfig, config_from_dict
from sitl.campaign.spec import (
    PARAMETERS,
    Choice,
    CrashConfig,
    LoadedSpec,
    Normal,
    Thresholds,
    Uniform,
)

PARAM_INDEX = {p.name: k for k, p in enumerate(PARAMETERS)}


def run_seed(campaign_seed: int, index: int) -> int:
    """The seed of run ``index`` (0-based) of a campaign seeded ``campaign_seed``."""
    return int(np.random.SeedSequence([int(campaign_seed), int(index)]).generate_state(1)[0])


def _draw(dist, rng: np.random.Generator, low: float, high: float) -> float:
    if isinstance(dist, Uniform):
        return float(rng.uniform(dist.low, dist.high)) if dist.high > dist.low else float(dist.low)
    if isinstance(dist, Normal):
        lo = max(low, dist.low) if dist.low is not None else low
        hi = min(high, dist.high) if dist.high is not None else high
        if dist.std == 0:
            return float(min(max(dist.mean, lo), hi))
        for _ in range(10000):  # truncation by redrawing (the spec ensures ≥ 0.1 % acceptance)
            v = float(rng.normal(dist.mean, dist.std))
            if lo <= v <= hi:
                return v
        return float(min(max(dist.mean, lo), hi))
    assert isinstance(dist, Choice)
    p = None
    if dist.weights is not None:
        w = np.asarray(dist.weights, dtype=float)
        p = w / w.sum()
    return float(dist.values[int(rng.choice(len(dist.values), p=p))])


def sample_parameters(loaded_or_spec, seed: int) -> dict[str, float]:
    """Every sampled parameter's value for the run with this seed (table columns, in order).

    ``rotor_efficiency`` gives six columns ``efficiency_1`` … ``efficiency_6``.
    """
    spec = getattr(loaded_or_spec, "spec", loaded_or_spec)
    out: dict[str, float] = {}
    for name in spec.sampled():
        dist = spec.distributions[name]
        p = PARAMETERS[PARAM_INDEX[name]]
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, PARAM_INDEX[name]])))
        if name == "rotor_efficiency":
            for i in range(6):
                out[f"efficiency_{i + 1}"] = _draw(dist, rng, p.low, p.high)
        else:
            v = _draw(dist, rng, p.low, p.high)
            out[name] = float(int(round(v))) if p.integer else v
    return out


@dataclass(frozen=True)
class RunSpec:
    """Everything one flight needs, self-contained (it travels to remote workers by pickle)."""

    index: int
    seed: int
    params: dict[str, float]
    config_dict: dict  # the base config (parsed TOML), as the daemon reads it
    mission: Any  # sitl.campaign.script.MissionScript
    thresholds: Thresholds
    crash: CrashConfig
    label: str = "campaign"
    #: filled by :func:`make_run`: the plant's scenario and [sim] overrides, the feedback channel
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    sim_overrides: dict = field(default_factory=dict)
    feedback_delay_periods: int = 0
    feedback_drop_rate: float = 0.0


def make_run(loaded: LoadedSpec, index: int | None = None, seed: int | None = None) -> RunSpec:
    """Run ``index`` of the campaign (or the run with ``seed``, for ``--replay``)."""
    if seed is None:
        seed = run_seed(loaded.spec.seed, index)
    params = sample_parameters(loaded, seed)
    cfg = config_from_dict(loaded.config_dict, str(loaded.base_config_path))
    scenario, sim_over, delay, drop = apply_parameters(cfg, params, seed)
    return RunSpec(
        index=-1 if index is None else index,
        seed=seed,
        params=params,
        config_dict=loaded.config_dict,
        mission=loaded.mission,
        thresholds=loaded.spec.thresholds,
        crash=loaded.spec.crash,
        label=loaded.base_config_path.name,
        scenario=scenario,
        sim_overrides=sim_over,
        feedback_delay_periods=delay,
        feedback_drop_rate=drop,
    )


def apply_parameters(cfg, params: dict[str, float], seed: int) -> tuple[ScenarioConfig, dict, int, float]:
    """The plant's scenario, the [sim] overrides and the feedback channel for these values.

    Unsampled parameters keep the base config's value. The simulator's noise/gust seed is the
    run seed.
    """
    sc = cfg.sim.scenario
    sim = cfg.sim
    mm = sc.mismatch
    g = params.get
    mismatch = MismatchConfig(
        mass_scale=mm.mass_scale * g("mass_scale", 1.0),
        inertia_scale=tuple(f * g("inertia_scale", 1.0) for f in mm.inertia_scale),
        thrust_coeff_scale=mm.thrust_coeff_scale * g("k1_scale", 1.0),
        drag_coeff_scale=mm.drag_coeff_scale * g("k2_scale", 1.0),
        motor_time_constant_scale=mm.motor_time_constant_scale * g("motor_tau_scale", 1.0),
    )
    faults = list(sc.faults)
    if "efficiency_1" in params:
        faults += [RotorFault(time_s=0.0, rotor=i + 1, efficiency=params[f"efficiency_{i + 1}"]) for i in range(6)]
    rotor = int(g("fault_rotor", 0))
    if rotor > 0:
        faults.append(RotorFault(time_s=g("fault_time_s", 0.0), rotor=rotor, efficiency=g("fault_efficiency", 0.0)))
    pos = list(sc.initial_position_ned_m)
    pos[0], pos[1] = g("initial_x_m", pos[0]), g("initial_y_m", pos[1])
    eul = list(sc.initial_euler_deg)
    eul[0], eul[1], eul[2] = g("initial_roll_deg", eul[0]), g("initial_pitch_deg", eul[1]), g("initial_yaw_deg", eul[2])
    scenario = sc.model_copy(
        update={
            "mismatch": mismatch,
            "faults": tuple(faults),
            "initial_position_ned_m": tuple(pos),
            "initial_euler_deg": tuple(eul),
        }
    )
    over: dict[str, Any] = {"seed": seed & 0xFFFFFFFF}
    if "wind_speed_m_s" in params or "wind_direction_deg" in params:
        w = sim.wind_ned_m_s
        speed = g("wind_speed_m_s", math.hypot(w[0], w[1]))
        d = math.radians(g("wind_direction_deg", math.degrees(math.atan2(w[1], w[0]))))
        over["wind_ned_m_s"] = [speed * math.cos(d), speed * math.sin(d), w[2]]
    for name, key, k in (
        ("gust_amplitude_m_s", "gust_amplitude_m_s", 1.0),
        ("gust_time_constant_s", "gust_time_constant_s", 1.0),
        ("position_noise_m", "position_noise_m", 1.0),
        ("velocity_noise_m_s", "velocity_noise_m_s", 1.0),
        ("attitude_noise_deg", "attitude_noise_rad", math.pi / 180.0),
        ("rate_noise_deg_s", "rate_noise_rad_s", math.pi / 180.0),
    ):
        if name in params:
            over[key] = params[name] * k
    delay = int(round(g("feedback_delay_s", 0.0) * sim.feedback_rate_hz))
    return scenario, over, delay, float(g("feedback_drop_rate", 0.0))
