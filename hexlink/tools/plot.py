"""``hexlink plot LOG --out DIR``: PNG plots from a per-tick CSV log or a ``.tlog``.

From a tick log (:mod:`hexlink.service.ticklog`):
  ``dofs.png`` each DOF against its setpoint (angles in degrees), ``wrench.png`` U and ΔU,
  ``rotors.png`` rotor speeds with Ω_min / Ω_max (from the log's header or the arguments),
  ``saturation.png`` the saturation flag and the per-channel scale factors.

From a ``.tlog`` (:mod:`hexlink.service.tlog`), whatever it holds:
  ``messages.png`` message counts by type (always), ``dofs.png`` LOCAL_POSITION_NED and
  ATTITUDE_QUATERNION (as Euler angles) against SET_POSITION_TARGET_LOCAL_NED /
  SET_ATTITUDE_TARGET setpoints, ``rotors.png`` ACTUATOR_OUTPUT_STATUS rotor speeds (and
  ESC_TELEMETRY measured speeds), ``controls.png`` SET_ACTUATOR_CONTROL_TARGET controls.

Drawn with matplotlib's Agg canvas through ``Figure`` objects — no pyplot, no global state.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hexlink.core.frames import DOF_NAMES, quat_to_euler
from hexlink.link.codec import dialect
from hexlink.service.ticklog import TickLog, TickLogError, looks_like_tick_log, read_tick_log
from hexlink.service.tlog import TlogError, looks_like_tlog, read_tlog

EXIT_OK = 0
EXIT_BAD_LOG = 2

_ANGLE = {"pitch", "roll", "yaw"}
_POS_UNITS = ("m", "m", "m", "rad", "rad", "rad")
_WRENCH_UNITS = ("n", "n", "n", "n_m", "n_m", "n_m")
_WRENCH_LABEL = ("N", "N", "N", "N·m", "N·m", "N·m")
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


class PlotError(ValueError):
    """The log cannot be plotted (unknown type, unreadable, empty)."""


def _figure(rows: int, cols: int, title: str, height: float | None = None):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, height or 2.4 * rows), dpi=90, layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    fig.suptitle(title)
    return fig, axes


def _save(fig: Any, out_dir: Path, name: str, written: list[Path]) -> None:
    path = out_dir / name
    fig.savefig(path, format="png")
    written.append(path)


def _limits(ax: Any, omega_min: float | None, omega_max: float | None) -> None:
    if omega_min is not None:
        ax.axhline(omega_min, color="black", ls="--", lw=1, label="Ω_min")
    if omega_max is not None:
        ax.axhline(omega_max, color="black", ls=":", lw=1, label="Ω_max")


# --------------------------------------------------------------------------------------------
# tick log


def _plot_tick_log(log: TickLog, out_dir: Path, omega_min: float | None, omega_max: float | None) -> list[Path]:
    c = log.columns
    if len(log) == 0:
        raise PlotError("tick log has no rows")
    t = c["t_s"] - c["t_s"][0]
    written: list[Path] = []

    fig, axes = _figure(3, 2, "DOFs against their setpoints")
    for j, d in enumerate(DOF_NAMES):
        ax = axes[j % 3][j // 3]
        k = 180.0 / math.pi if d in _ANGLE else 1.0
        unit = "deg" if d in _ANGLE else "m"
        ax.plot(t, c[f"{d}_{_POS_UNITS[j]}"] * k, lw=1, label=d)
        ax.plot(t, c[f"sp_{d}_{_POS_UNITS[j]}"] * k, lw=1, ls="--", label=f"{d} setpoint")
        ax.set_ylabel(f"{d} ({unit})")
        ax.legend(loc="best", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    _save(fig, out_dir, "dofs.png", written)

    fig, axes = _figure(3, 2, "virtual controls U and corrections ΔU")
    for j, d in enumerate(DOF_NAMES):
        ax = axes[j % 3][j // 3]
        ax.plot(t, c[f"u_{d}_{_WRENCH_UNITS[j]}"], lw=1, label=f"U {d}")
        ax.plot(t, c[f"du_{d}_{_WRENCH_UNITS[j]}"], lw=1, label=f"ΔU {d}")
        ax.set_ylabel(f"{d} ({_WRENCH_LABEL[j]})")
        ax.legend(loc="best", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    _save(fig, out_dir, "wrench.png", written)

    omega_min = omega_min if omega_min is not None else log.meta_float("omega_min_rad_s")
    omega_max = omega_max if omega_max is not None else log.meta_float("omega_max_rad_s")
    fig, axes = _figure(1, 1, "rotor speeds", height=4.5)
    ax = axes[0][0]
    for i in range(1, 7):
        ax.plot(t, c[f"omega_{i}_rad_s"], lw=1, label=f"Ω{i}")
    _limits(ax, omega_min, omega_max)
    ax.set_ylabel("Ω (rad/s)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="best", fontsize=7, ncol=4)
    _save(fig, out_dir, "rotors.png", written)

    fig, axes = _figure(2, 1, "saturation", height=5.0)
    axes[0][0].step(t, c["sat"], where="post", lw=1)
    axes[0][0].set_ylim(-0.1, 1.1)
    axes[0][0].set_ylabel("saturated (0/1)")
    for d in DOF_NAMES:
        axes[1][0].plot(t, c[f"scale_{d}"], lw=1, label=d)
    axes[1][0].set_ylim(-0.05, 1.05)
    axes[1][0].set_ylabel("channel scale")
    axes[1][0].set_xlabel("t (s)")
    axes[1][0].legend(loc="best", fontsize=7, ncol=6)
    _save(fig, out_dir, "saturation.png", written)
    return written


# --------------------------------------------------------------------------------------------
# tlog


def _series(recs: list[tuple[float, Any]], fn: Any) -> tuple[np.ndarray, np.ndarray]:
    if not recs:
        return np.zeros(0), np.zeros((0, 0))
    return np.array([t for t, _ in recs]), np.array([fn(m) for _, m in recs], dtype=float)


def _plot_tlog(
    records: list[tuple[int, Any]], out_dir: Path, omega_min: float | None, omega_max: float | None
) -> list[Path]:
    t0 = records[0][0]
    by: dict[str, list[tuple[float, Any]]] = {}
    for t_us, m in records:
        by.setdefault(m.get_type(), []).append(((t_us - t0) / 1e6, m))
    written: list[Path] = []

    counts = Counter({k: len(v) for k, v in by.items()})
    fig, axes = _figure(
        1,
        1,
        f"messages in the tlog ({len(records)} records, {records[-1][0] / 1e6 - t0 / 1e6:.1f} s)",
        height=max(3.0, 0.3 * len(counts) + 1.0),
    )  # noqa: E501
    ax = axes[0][0]
    names = sorted(counts, key=counts.get)
    ax.barh(names, [counts[n] for n in names])
    ax.set_xlabel("count")
    _save(fig, out_dir, "messages.png", written)

    pos_t, pos = _series(by.get("LOCAL_POSITION_NED", []), lambda m: (m.x, m.y, m.z))
    att_t, att = _series(
        by.get("ATTITUDE_QUATERNION", []),
        lambda m: _pitch_roll_yaw(quat_to_euler(np.array([m.q1, m.q2, m.q3, m.q4]))),
    )
    sp_pos = [
        (t, m)
        for t, m in by.get("SET_POSITION_TARGET_LOCAL_NED", [])
        if m.coordinate_frame == dialect.MAV_FRAME_LOCAL_NED
    ]
    sp_att = [
        (t, m)
        for t, m in by.get("SET_ATTITUDE_TARGET", [])
        if not (m.type_mask & dialect.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    ]
    if len(pos_t) or len(att_t):
        sp = _setpoint_steps(sp_pos, sp_att)
        fig, axes = _figure(3, 2, "DOFs against their setpoints (tlog)")
        for j, d in enumerate(DOF_NAMES):
            ax = axes[j % 3][j // 3]
            ang = d in _ANGLE
            k = 180.0 / math.pi if ang else 1.0
            if ang:
                tt, vv = att_t, (att[:, j - 3] if len(att_t) else att_t)
            else:
                tt, vv = pos_t, (pos[:, j] if len(pos_t) else pos_t)
            if len(tt):
                ax.plot(tt, vv * k, lw=1, label=d)
            if sp[d]:
                st, sv = zip(*sp[d])
                end = max(tt[-1] if len(tt) else st[-1], st[-1])
                ax.step(
                    list(st) + [end],
                    [v * k for v in sv] + [sv[-1] * k],
                    where="post",
                    lw=1,
                    ls="--",
                    label=f"{d} setpoint",
                )
            ax.set_ylabel(f"{d} ({'deg' if ang else 'm'})")
            ax.legend(loc="best", fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("t (s)")
        _save(fig, out_dir, "dofs.png", written)

    out_t, out = _series(by.get("ACTUATOR_OUTPUT_STATUS", []), lambda m: m.actuator[:6])
    esc = _esc_rad_s(by)
    if len(out_t) or esc:
        fig, axes = _figure(1, 1, "rotor speeds (tlog)", height=4.5)
        ax = axes[0][0]
        for i in range(out.shape[1] if len(out_t) else 0):
            ax.plot(out_t, out[:, i], lw=1, label=f"Ω{i + 1} cmd")
        for i, (et, ev) in sorted(esc.items()):
            ax.plot(et, ev, lw=1, ls="--", label=f"Ω{i + 1} measured")
        _limits(ax, omega_min, omega_max)
        ax.set_ylabel("Ω (rad/s)")
        ax.set_xlabel("t (s)")
        ax.legend(loc="best", fontsize=7, ncol=4)
        _save(fig, out_dir, "rotors.png", written)

    ctl_t, ctl = _series(by.get("SET_ACTUATOR_CONTROL_TARGET", []), lambda m: m.controls[:6])
    if len(ctl_t):
        fig, axes = _figure(1, 1, "SET_ACTUATOR_CONTROL_TARGET controls (Ω_cmd / Ω_max)", height=4.0)
        ax = axes[0][0]
        for i in range(6):
            ax.plot(ctl_t, ctl[:, i], lw=1, label=f"control {i}")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("t (s)")
        ax.legend(loc="best", fontsize=7, ncol=6)
        _save(fig, out_dir, "controls.png", written)
    return written


def _pitch_roll_yaw(rpy: tuple[float, float, float]) -> tuple[float, float, float]:
    roll, pitch, yaw = rpy
    return pitch, roll, yaw  # DOF order


def _setpoint_steps(sp_pos: list, sp_att: list) -> dict[str, list[tuple[float, float]]]:
    """(time, value) steps per DOF; yaw from whichever message set it last (docs/interface.md)."""
    out: dict[str, list[tuple[float, float]]] = {d: [] for d in DOF_NAMES}
    events = [(t, 0, m) for t, m in sp_pos] + [(t, 1, m) for t, m in sp_att]
    for t, kind, m in sorted(events, key=lambda e: e[0]):
        if kind == 0:
            for bit, d, v in (
                (dialect.POSITION_TARGET_TYPEMASK_X_IGNORE, "x", m.x),
                (dialect.POSITION_TARGET_TYPEMASK_Y_IGNORE, "y", m.y),
                (dialect.POSITION_TARGET_TYPEMASK_Z_IGNORE, "z", m.z),
                (dialect.POSITION_TARGET_TYPEMASK_YAW_IGNORE, "yaw", m.yaw),
            ):
                if not (m.type_mask & bit):
                    out[d].append((t, v))
        else:
            q = np.array(m.q, dtype=float)
            n = float(np.linalg.norm(q))
            if n > 1e-9 and math.isfinite(n):
                roll, pitch, yaw = quat_to_euler(q / n)
                out["roll"].append((t, roll))
                out["pitch"].append((t, pitch))
                out["yaw"].append((t, yaw))
    return out


def _esc_rad_s(by: dict[str, list]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for name, first in (("ESC_TELEMETRY_1_TO_4", 0), ("ESC_TELEMETRY_5_TO_8", 4)):
        recs = by.get(name, [])
        if recs:
            t = np.array([r[0] for r in recs])
            rpm = np.array([r[1].rpm for r in recs], dtype=float)
            for k in range(4):
                if first + k < 6:
                    out[first + k] = (t, rpm[:, k] * RPM_TO_RAD_S)
    return out


# --------------------------------------------------------------------------------------------


def plot_log(
    path: str | Path,
    out_dir: str | Path,
    *,
    omega_min_rad_s: float | None = None,
    omega_max_rad_s: float | None = None,
) -> list[Path]:
    """Draw the PNGs for one log (tick-log CSV or .tlog, told apart by content) into ``out_dir``.

    Rotor-speed limits: the arguments, else (tick log) its header. Returns the files written;
    raises :class:`PlotError` for a missing, unreadable or unknown log.
    """
    p = Path(path)
    if not p.is_file():
        raise PlotError(f"{p}: no such file")
    out = Path(out_dir)
    try:
        if looks_like_tick_log(p):
            log = read_tick_log(p)
            out.mkdir(parents=True, exist_ok=True)
            return _plot_tick_log(log, out, omega_min_rad_s, omega_max_rad_s)
        if looks_like_tlog(p):
            records = read_tlog(p)
            out.mkdir(parents=True, exist_ok=True)
            return _plot_tlog(records, out, omega_min_rad_s, omega_max_rad_s)
    except (TickLogError, TlogError) as exc:
        raise PlotError(str(exc)) from None
    except PlotError as exc:
        raise PlotError(f"{p}: {exc}") from None
    raise PlotError(f"{p}: unknown log type (neither a hexlink tick log nor a .tlog)")


def run_plot(args: Any) -> int:
    """CLI entry: ``args.log``, ``args.out`` (optional ``args.omega_min_rad_s`` / ``args.omega_max_rad_s``).

    Prints the PNGs written, one per line; exit 0, or 2 with one line on stderr.
    """
    try:
        files = plot_log(
            args.log,
            args.out,
            omega_min_rad_s=getattr(args, "omega_min_rad_s", None),
            omega_max_rad_s=getattr(args, "omega_max_rad_s", None),
        )
    except PlotError as exc:
        print(f"hexlink plot: {exc}", file=sys.stderr)
        return EXIT_BAD_LOG
    except OSError as exc:
        print(f"hexlink plot: {exc.filename or args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_LOG
    for f in files:
        print(f)
    return EXIT_OK
