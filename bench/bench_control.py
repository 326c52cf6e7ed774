"""µs per ``controller_step`` call, in process: at hover (references at rest on their targets,
the common tick), mid-step of one DOF (the mission's steps) and with all six references
moving (the worst tick).

    python bench/bench_control.py [--config config/patent-hex.toml] [--n 20000]

Median and p99 over ``n`` calls after 1000 warm-up calls; a shared 2-core machine is noisy,
so compare medians of repeated runs. Works against older trees too (``ControlParams.from_config``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _params(cfg):
    try:
        from hexlink.config.build import control_params
    except ImportError:
        control_params = None
    if control_params is not None:
        try:
            return control_params(cfg)
        except TypeError:
            pass
    from hexlink.core.control import ControlParams

    return ControlParams.from_config(cfg.control, cfg.vehicle.mass_kg, cfg.vehicle.inertia_kg_m2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "patent-hex.toml"))
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args(argv)
    import numpy as np

    from hexlink.config import load_config
    from hexlink.core.control import Feedback, Setpoint, controller_step, initial_state

    params = _params(load_config(args.config))
    q = (math.cos(0.01), 0.0, 0.0, math.sin(0.01))
    fb = Feedback(1.0, (0.001, -0.002, -2.003), (0.01, 0.0, -0.02), q, (0.001, -0.002, 0.003))
    hover_sp = Setpoint((0.0, 0.0, -2.0))
    st = initial_state(fb)
    for _ in range(3000):  # let the references settle on the hover setpoint
        st, _ = controller_step(st, hover_sp, fb, 0.004, params)
    step_sp = Setpoint((1.0, 1.0, -3.0), roll_rad=0.1, pitch_rad=0.1, yaw_rad=0.5)
    moving = st
    for _ in range(25):  # 0.1 s into a step on every DOF
        moving, _ = controller_step(moving, step_sp, fb, 0.004, params)
    one_sp = Setpoint((1.0, 0.0, -2.0))
    one = st
    for _ in range(25):  # 0.1 s into an x step (the mission steps one DOF at a time)
        one, _ = controller_step(one, one_sp, fb, 0.004, params)
    freeze = np.zeros(6, dtype=bool)
    cases = [
        ("controller_step, at hover", st, hover_sp),
        ("controller_step, x stepping", one, one_sp),
        ("controller_step, 6 DOFs stepping", moving, step_sp),
    ]
    now = time.perf_counter_ns
    print(f"bench_control — {Path(args.config).name}, {args.n} calls (µs per call)")
    print(f"{'':36} median      p99")
    for name, state, sp in cases:
        for _ in range(1000):
            controller_step(state, sp, fb, 0.004, params, freeze)
        ts = []
        for _ in range(args.n):
            t0 = now()
            controller_step(state, sp, fb, 0.004, params, freeze)
            ts.append(now() - t0)
        ts.sort()
        print(f"{name:36} {statistics.median(ts) / 1000:6.1f}  {ts[int(0.99 * len(ts))] / 1000:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
