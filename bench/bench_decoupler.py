"""Benchmark of the decoupler tick (modules 107–110) and of its saturation policies.

Run from the repository root:  python bench/bench_decoupler.py [--n N] [--config FILE]

Prints, per airframe:
1. per-tick wall time (median, p99, µs) of ``decoupler_step`` with demands inside and outside
   the attainable set, for each saturation policy of :mod:`hexlink.core.saturation` (clip,
   prioritized, airmode), beside ``numpy.linalg.solve(Map, U)`` on the
   same demands and a box-constrained QP with daqp (optional: skipped with a message if missing):
   minimize ‖W (Map Ω² − U)‖² subject to Ω²_min ≤ Ω² ≤ Ω²_max;
2. the wrench error under saturation over random demands outside the attainable set, rows
   normalised by M_co·Ω²_max (so N and N·m are comparable: a unit is one rotor's full
   authority on that DOF): total ‖(M_co Ω²_max)⁻¹(U_achieved − U)‖ and the same restricted to the
   highest-priority group.
   Two QPs: W = M_co⁻¹ (plain least squares) and W = M_co⁻¹ × group weights 10⁴, 10³, 10², 1
   (a soft version of the priority order).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexlink.config import load_config  # noqa: E402
from hexlink.core import decoupler as dc  # noqa: E402
from hexlink.core import geometry  # noqa: E402
from hexlink.core.frames import DOF_NAMES  # noqa: E402

try:
    import daqp  # type: ignore
except ImportError:  # pragma: no cover
    daqp = None


def demands(
    m: dc.DecouplerModel, rng: np.random.Generator, n: int, lo_mag: float, hi_mag: float, outside: bool
) -> np.ndarray:
    """Random demands around hover, scaled by the hover authority; filtered inside/outside."""
    auth = geometry.hover_authority(m.Map, m.omega2_hover, m.omega2_min, m.omega2_max)
    a = np.minimum(auth.plus, auth.minus)
    out = []
    while len(out) < n:
        mag = math.exp(rng.uniform(math.log(lo_mag), math.log(hi_mag)))
        u = m.u_hover + mag * a * rng.uniform(-1, 1, size=6)
        w = np.linalg.solve(m.Map, u)
        fits = bool(np.all(w >= m.omega2_min) and np.all(w <= m.omega2_max))
        if fits != outside:
            out.append(u)
    return np.array(out)


def timeit_each(fn, args_list) -> np.ndarray:
    """Wall time (µs) of fn(*args) for each args, after a warm-up."""
    for a in args_list[:200]:
        fn(*a)
    t = np.empty(len(args_list))
    pc = time.perf_counter_ns
    for i, a in enumerate(args_list):
        t0 = pc()
        fn(*a)
        t[i] = pc() - t0
    return t / 1e3


class QP:
    """Box-constrained weighted least squares with daqp, in scaled variables x = Ω²/Ω²_max."""

    def __init__(self, m: dc.DecouplerModel, weights: np.ndarray):
        self.hi = m.omega2_max
        self.WB = (weights / np.diag(m.M_co))[:, None] * m.Map * self.hi
        self.w = weights / np.diag(m.M_co)
        self.H = 2.0 * self.WB.T @ self.WB
        self.A = np.zeros((0, 6))
        self.bu = np.ones(6)
        self.bl = np.full(6, m.omega2_min / self.hi)
        self.sense = np.zeros(6, dtype=np.int32)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        f = -2.0 * self.WB.T @ (self.w * u)
        x, _, flag, _ = daqp.solve(self.H, f, self.A, self.bu, self.bl, self.sense)
        if flag < 1:
            raise RuntimeError(f"daqp exit flag {flag}")
        return np.clip(np.asarray(x), self.bl, self.bu) * self.hi


def stats(t: np.ndarray) -> str:
    return f"median {np.median(t):7.2f} µs   p99 {np.percentile(t, 99):7.2f} µs"


def run(path: Path, n: int) -> None:
    cfg = load_config(path)
    models = {
        pol: dc.build_decoupler(cfg.vehicle, cfg.decoupler.model_copy(update={"saturation": pol}))
        for pol in ("clip", "prioritized", "airmode")
    }
    m = models["prioritized"]
    rng = np.random.default_rng(1)
    inside = demands(m, rng, n, 0.02, 1.0, outside=False)
    outside = demands(m, rng, n, 1.2, 4.0, outside=True)
    groups = " > ".join("(" + ",".join(DOF_NAMES[j] for j in g) + ")" for g in m.priority)
    print(f"\n=== {path.name}: cond(Map) {np.linalg.cond(m.Map):.1f}, priority {groups}, {n} demands per set")

    print("per-tick time (whole decoupler_step: 107–110 plus state/output objects)")
    for pol, mod in models.items():
        s = dc.initial_state(mod)
        for name, us in (("inside ", inside), ("outside", outside)):
            t = timeit_each(dc.decoupler_step, [(mod, s, u) for u in us])
            print(f"  {pol:11s} {name}: {stats(t)}")
    Map = np.array(m.Map)
    t = timeit_each(np.linalg.solve, [(Map, u) for u in inside])
    print(f"  {'np.linalg.solve(Map, U) (no saturation)':32s}: {stats(t)}")
    if daqp is None:
        print("  daqp not installed: QP skipped (pip install daqp)")
        qps = {}
    else:
        weights = np.ones(6)
        for level, g in enumerate(m.priority):
            weights[list(g)] = 10.0 ** (len(m.priority) - 1 - level)
        qps = {"QP W=M_co⁻¹": QP(m, np.ones(6)), "QP W=M_co⁻¹·prio": QP(m, weights)}
        for name, qp in qps.items():
            t = timeit_each(qp, [(u,) for u in outside])
            print(f"  {name + ' (outside)':32s}: {stats(t)}")

    inv_co = 1.0 / (np.diag(m.M_co) * m.omega2_max)
    top = list(m.priority[0])
    mild = demands(m, rng, n, 1.0, 1.5, outside=True)
    for label, us in (("1.2–4× hover authority", outside), ("1.0–1.5× hover authority", mild)):
        print(f"wrench error under saturation, demands outside the attainable set at {label} (rows / M_co·Ω²_max)")
        results = {}
        for pol, mod in models.items():
            s = dc.initial_state(mod)
            results[pol] = np.array([dc.decoupler_step(mod, s, u)[1].omega2 for u in us])
        for name, qp in qps.items():
            results[name] = np.array([qp(u) for u in us])
        print(
            f"  {'allocator':18s} {'total mean':>11s} {'total med':>10s} "
            f"{'top mean':>10s} {'top med':>10s} {'top <1e-6':>10s}"
        )
        for name, w2 in results.items():
            ok = (
                np.all(np.isfinite(w2))
                and np.all(w2 >= m.omega2_min * (1 - 1e-9))
                and np.all(w2 <= m.omega2_max * (1 + 1e-9))
            )
            assert ok, f"{name}: output outside the box"
            e = (w2 @ Map.T - us) * inv_co
            tot = np.linalg.norm(e, axis=1)
            tp = np.linalg.norm(e[:, top], axis=1)
            exact = np.mean(tp < 1e-6)
            print(
                f"  {name:18s} {tot.mean():11.4f} {np.median(tot):10.4f} "
                f"{tp.mean():10.4f} {np.median(tp):10.4f} {exact:10.1%}"
            )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=5000, help="demands per set")
    p.add_argument("--config", action="append", help="config file(s); default both in config/")
    a = p.parse_args()
    paths = (
        [Path(c) for c in a.config]
        if a.config
        else [ROOT / "config" / "patent-hex.toml", ROOT / "config" / "tilted-hex.toml"]
    )
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, daqp {'yes' if daqp else 'missing'}")
    for path in paths:
        run(path, a.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
