"""Flight metrics (pure): overshoot, settling time, coupling into the other DOFs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexlink.core.frames import DOF_NAMES


@dataclass(frozen=True)
class StepMetrics:
    dof: str
    step: float  # size of the commanded step (m or rad)
    overshoot: float  # fraction of the step beyond the target (0 = none)
    settling_s: float  # time after which |y − target| stays within band·|step|
    final_error: float  # y − target at the end of the window
    coupling: dict[str, float]  # largest |y_k − sp_k| of every other DOF during the window

    def row(self) -> str:
        unit = "m" if self.dof in ("x", "y", "z") else "deg"
        k = 1.0 if unit == "m" else 180.0 / np.pi
        worst_t = max((v for d, v in self.coupling.items() if d in ("x", "y", "z")), default=0.0)
        worst_r = max((v for d, v in self.coupling.items() if d not in ("x", "y", "z")), default=0.0)
        return (
            f"{self.dof:>5} step {self.step * k:+7.2f} {unit:3} overshoot {100 * self.overshoot:5.1f} %  "
            f"settle {self.settling_s:5.2f} s  final {self.final_error * k:+.4f} {unit:3}  "
            f"others ≤ {100 * worst_t:.2f} cm / {np.degrees(worst_r):.2f}°"
        )


def step_metrics(
    t_s: np.ndarray,
    y: np.ndarray,
    setpoint: np.ndarray,
    dof: int,
    t_step: float,
    start_value: float,
    band: float = 0.02,
) -> StepMetrics:
    """Metrics of a step in DOF ``dof`` commanded at ``t_step``.

    ``y`` and ``setpoint`` are (N, 6) arrays in DOF order (angles in rad) sampled at ``t_s``;
    only samples with t ≥ t_step count. ``start_value`` is the DOF's setpoint before the step.
    """
    sel = t_s >= t_step - 1e-9
    t, yy, sp = t_s[sel] - t_step, y[sel], setpoint[sel]
    target = sp[-1, dof]
    step = target - start_value
    err = yy[:, dof] - target
    if step != 0:
        overshoot = max(0.0, float(np.max(err / step)))
    else:
        overshoot = 0.0
    outside = np.abs(err) > band * abs(step)
    idx = np.nonzero(outside)[0]
    if len(idx) == 0:
        settling = 0.0
    elif idx[-1] + 1 < len(t):
        settling = float(t[idx[-1] + 1])
    else:
        settling = float("inf")
    coupling = {}
    for k, name in enumerate(DOF_NAMES):
        if k != dof:
            d = yy[:, k] - sp[:, k]
            if k == 5:
                d = (d + np.pi) % (2 * np.pi) - np.pi
            coupling[name] = float(np.max(np.abs(d)))
    return StepMetrics(DOF_NAMES[dof], float(step), overshoot, settling, float(err[-1]), coupling)
