"""Could the airframe fly this run at all? The plant's true attainable set, per run.

A run the controller lost and a run no controller could fly look the same in the table (both
fail a threshold). What tells them apart is physics: the perturbed plant — its mass, k1/k2,
every rotor's efficiency with the weak motor's fault applied, the mean wind — must hold each
pose the mission asks for (level, and every attitude event) standing still, with every rotor
inside [Ω_min, Ω_max] (Ω_min is the daemon's: it never commands less). Holding still at a pose
needs exactly one wrench (gravity and the wind's drag balanced, no moment); with six rotors
and a full-rank effectiveness matrix that fixes Ω² (:func:`sitl.physics.hover_omega_squared`,
least squares, residual checked), so the test is exact: outside the box means no command of
any controller holds that pose, even without noise, gusts or steps.

A run that fails only there is "could not fly"; every other failure is "controller lost".
This is a static bound — a pose that is attainable with no room left is counted as flyable,
though a real controller needs some room to correct — so "controller lost" is, if anything,
counted generously against the controller.
"""

from __future__ import annotations

import math

from hexlink.config import config_from_dict
from hexlink.core.frames import euler_to_quat
from sitl import physics
from sitl.plant import efficiency_at, plant_params


def mission_poses(mission) -> list[tuple[float, float, float]]:
    """(roll, pitch, yaw) in degrees the mission holds: level, and every attitude event."""
    poses = [(0.0, 0.0, 0.0)]
    for e in mission.event:
        if e.kind == "attitude":
            poses.append(tuple(float(c) for c in e.euler_deg))
    return poses


def could_not_fly(run) -> str:
    """Empty if the run's true plant can hold every mission pose inside the rotor box; else why
    not (the first pose that cannot be held and the rotor that would leave the box)."""
    from sitl.campaign.flight import run_config_dict

    cfg = config_from_dict(run_config_dict(run), "run")
    # every fault applied (the weak motor from its time on): the worst the run's plant gets
    eff = efficiency_at(run.scenario.faults, math.inf)
    params = plant_params(cfg.vehicle, cfg.sim, run.scenario, eff)
    lo2, hi2 = cfg.vehicle.omega_min_rad_s**2, cfg.vehicle.omega_max_rad_s**2
    wind = tuple(float(c) for c in cfg.sim.wind_ned_m_s)
    for roll, pitch, yaw in mission_poses(run.mission):
        q = tuple(float(c) for c in euler_to_quat(math.radians(roll), math.radians(pitch), math.radians(yaw)))
        w2, residual = physics.hover_omega_squared(params, q, wind)
        pose = f"roll {roll:g}°, pitch {pitch:g}°, yaw {yaw:g}°"
        if residual > 1e-6 * params.mass_kg * params.gravity_m_s2:
            return f"{pose}: no rotor speeds give the wrench"
        for i, v in enumerate(w2):
            if v > hi2 * (1.0 + 1e-9):
                return f"{pose}: rotor {i + 1} needs {math.sqrt(v):.0f} rad/s > Ω_max"
            if v < lo2 * (1.0 - 1e-9):
                return f"{pose}: rotor {i + 1} needs {math.sqrt(max(v, 0.0)):.0f} rad/s < Ω_min"
    return ""
