"""Per-tick CSV log of the control loop: setpoint, state, U, ΔU, Ω, saturation, channel scales.

One row per control tick. 6-vectors of DOFs are in the patent's order x, y, z, pitch, roll,
yaw (positions in m, NED; angles in rad; forces in N; moments in N·m); rotor speeds are
rotors 1..6 in rad/s. The file starts with ``#`` comment lines holding metadata
(``# omega_min_rad_s=150.0``), then one header line whose column names carry their units::

    t_s, sp_x_m .. sp_yaw_rad, x_m .. yaw_rad, u_x_n .. u_yaw_n_m, du_x_n .. du_yaw_n_m,
    omega_1_rad_s .. omega_6_rad_s, sat, scale_x .. scale_yaw, hover_thrust_scale,
    noise_rate_rad_s, noise_att_rad, noise_pos_m, noise_vel_m_s, reference_scale

``sat`` is 1 when the decoupler had to saturate that tick; ``scale_<dof>`` is the factor
(0..1) the saturation policy applied to that DOF's channel (1 = untouched).
``hover_thrust_scale`` is the controllers' hover-thrust (collective) estimate s that tick
(:mod:`hexlink.core.hover_estimator`; 1 = the config's mass and k1 are right, 1.2 = the vehicle
needs 20 % more collective than the config predicts); ``nan`` when the writer was not given it.
Version 1 files (no ``hover_thrust_scale`` column) still read; the column is then absent.
``noise_*`` (version 3) are the feedback's measured noise, per-axis σ of the sample-to-sample
part (:mod:`hexlink.core.noise`; what NAMED_VALUE_FLOAT ``NOISE_RATE`` … ``NOISE_VEL`` report);
``nan`` until measured or when the writer was not given it; absent in version 1 and 2 files.
``reference_scale`` (version 4) is the reference governor's factor g on the reference
accelerations, jerks and tilt limits (:func:`hexlink.core.control.governor_scale`; 1 = the
configured limits, lower while the decoupler keeps saturating; NAMED_VALUE_FLOAT ``REF_SCALE``);
``nan`` when the writer was not given it; absent in version 1–3 files.

Rows are kept in memory and written and flushed every :data:`FLUSH_INTERVAL_S` of tick time
and on close (cost per row: docs/design-notes.md "hexlink/service/ticklog.py").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from hexlink.core.frames import DOF_NAMES

#: Units of the six DOFs for positions/angles and for forces/moments.
_POS_UNITS = ("m", "m", "m", "rad", "rad", "rad")
_WRENCH_UNITS = ("n", "n", "n", "n_m", "n_m", "n_m")

COLUMNS: tuple[str, ...] = (
    ("t_s",)
    + tuple(f"sp_{d}_{u}" for d, u in zip(DOF_NAMES, _POS_UNITS))
    + tuple(f"{d}_{u}" for d, u in zip(DOF_NAMES, _POS_UNITS))
    + tuple(f"u_{d}_{u}" for d, u in zip(DOF_NAMES, _WRENCH_UNITS))
    + tuple(f"du_{d}_{u}" for d, u in zip(DOF_NAMES, _WRENCH_UNITS))
    + tuple(f"omega_{i}_rad_s" for i in range(1, 7))
    + ("sat",)
    + tuple(f"scale_{d}" for d in DOF_NAMES)
    + ("hover_thrust_scale",)
    + ("noise_rate_rad_s", "noise_att_rad", "noise_pos_m", "noise_vel_m_s")
    + ("reference_scale",)
)
FORMAT_VERSION = "4"
MAGIC = "# hexlink tick log"
FLUSH_INTERVAL_S = 1.0
#: Rows kept before a write regardless of tick time (bounds memory if time stands still).
MAX_BUFFERED_ROWS = 4096

_ROW_FMT = "%.9g," + ",".join(["%.6g"] * 30) + ",%d," + ",".join(["%.6g"] * 6) + ",%.6g,%.6g,%.6g,%.6g,%.6g,%.6g\n"


def _l(v: Any) -> Any:
    return v.tolist() if type(v) is np.ndarray else v


class TickLogError(ValueError):
    """A file is not a hexlink tick log."""


class TickLogWriter:
    """Context manager writing the per-tick CSV to ``path`` (parents created, file replaced).

    ``omega_min_rad_s`` / ``omega_max_rad_s`` and any ``meta`` entries are written as
    ``# key=value`` header comments; ``hexlink plot`` draws the rotor limits from them.
    Not thread-safe: call from the control loop.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        omega_min_rad_s: float | None = None,
        omega_max_rad_s: float | None = None,
        meta: dict[str, Any] | None = None,
    ):
        self.path = Path(path)
        self.meta: dict[str, Any] = {}
        if omega_min_rad_s is not None:
            self.meta["omega_min_rad_s"] = float(omega_min_rad_s)
        if omega_max_rad_s is not None:
            self.meta["omega_max_rad_s"] = float(omega_max_rad_s)
        self.meta.update(meta or {})
        self.rows = 0
        self._f: IO[str] | None = None
        self._buf: list[str] = []
        self._last_flush_t = -math.inf

    def __enter__(self) -> "TickLogWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", encoding="utf-8", newline="")
        head = [f"{MAGIC} v{FORMAT_VERSION}"]
        for k, v in self.meta.items():
            head.append(f"# {k}={' '.join(str(v).split())}")
        head.append(",".join(COLUMNS))
        self._f.write("\n".join(head) + "\n")
        self._f.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write_tick(self, setpoint6: Sequence[float], fb, result, noise: Sequence[float] | None = None) -> None:
        """One row from a flight tick: ``fb`` the tick's feedback (hexlink.core.control.Feedback),
        ``result`` its hexlink.core.flight.TickResult, ``noise`` the measured feedback noise
        (rate, attitude, position, velocity; hexlink.core.noise.rms) — what the daemon's recorder writes."""
        out, dout = result.control, result.decoupler
        self.write(
            fb.time_s,
            setpoint6,
            fb.as_dof(),
            out.u,
            dout.du,
            dout.omega_rad_s,
            dout.saturated,
            dout.channel_scale,
            out.hover_thrust_scale,
            noise,
            out.reference_scale,
        )

    def write(
        self,
        t_s: float,
        setpoint6: Sequence[float],
        state6: Sequence[float],
        u6: Sequence[float],
        du6: Sequence[float],
        omega6: Sequence[float],
        saturated: bool,
        channel_scale6: Sequence[float],
        hover_thrust_scale: float | None = None,
        noise: Sequence[float] | None = None,
        reference_scale: float | None = None,
    ) -> None:
        """One row. Vectors may be numpy arrays or sequences of six floats (DOF order, or rotors 1..6);
        ``hover_thrust_scale`` is the collective estimate s and ``reference_scale`` the reference
        governor's factor g (plain factors; None is written ``nan``)."""
        if self._f is None:
            raise ValueError("TickLogWriter is not open (use it as a context manager)")
        if not (len(setpoint6) == len(state6) == len(u6) == len(du6) == len(omega6) == len(channel_scale6) == 6):
            raise ValueError("every vector of a tick-log row must have six entries")
        # ndarray.tolist() first: formatting Python floats is ~40 % cheaper than numpy scalars
        self._buf.append(
            _ROW_FMT
            % (
                t_s,
                *_l(setpoint6),
                *_l(state6),
                *_l(u6),
                *_l(du6),
                *_l(omega6),
                1 if saturated else 0,
                *_l(channel_scale6),
                math.nan if hover_thrust_scale is None else float(hover_thrust_scale),
                *((math.nan,) * 4 if noise is None else noise),
                math.nan if reference_scale is None else float(reference_scale),
            )
        )
        self.rows += 1
        if t_s - self._last_flush_t >= FLUSH_INTERVAL_S or len(self._buf) >= MAX_BUFFERED_ROWS:
            self.flush()
            self._last_flush_t = t_s

    def flush(self) -> None:
        """Write buffered rows and flush the file."""
        if self._f is not None and self._buf:
            self._f.write("".join(self._buf))
            self._buf.clear()
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            try:
                self.flush()
                self._f.close()
            finally:
                self._f = None


@dataclass
class TickLog:
    """A tick log read back: metadata and one float array per column (``sat`` as 0/1)."""

    meta: dict[str, str]
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.columns.get("t_s", ()))

    def meta_float(self, key: str) -> float | None:
        try:
            return float(self.meta[key])
        except (KeyError, ValueError):
            return None


def looks_like_tick_log(path: str | Path) -> bool:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.readline().startswith(MAGIC)
    except OSError:
        return False


def read_tick_log(path: str | Path) -> TickLog:
    """Read a tick log; a truncated last row (crash mid-write) is dropped."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TickLogError(f"{p}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    lines = text.splitlines()
    if not lines or not lines[0].startswith(MAGIC):
        raise TickLogError(f"{p}: not a hexlink tick log (first line is not {MAGIC!r})")
    meta: dict[str, str] = {}
    i = 1
    while i < len(lines) and lines[i].startswith("#"):
        k, sep, v = lines[i][1:].strip().partition("=")
        if sep:
            meta[k.strip()] = v.strip()
        i += 1
    if i >= len(lines):
        raise TickLogError(f"{p}: tick log has no header line")
    names = lines[i].split(",")
    rows = [ln.split(",") for ln in lines[i + 1 :]]
    rows = [r for r in rows if len(r) == len(names)]
    try:
        arr = np.array(rows, dtype=float).reshape(len(rows), len(names))
    except ValueError as exc:
        raise TickLogError(f"{p}: bad row in tick log: {exc}") from None
    return TickLog(meta=meta, columns={n: arr[:, j] for j, n in enumerate(names)})
