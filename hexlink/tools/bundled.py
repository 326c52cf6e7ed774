"""The deployment files that ship with the package, and the CLI that hands them out.

``hexlink export ardupilot-bridge DIR`` (the Lua bridge and its parameter file), ``hexlink
export systemd DIR`` (the unit and the serial drop-in), ``hexlink export examples DIR`` (the
campaign examples with the airframes they name), ``hexlink init --airframe NAME`` (a starting
config, validated).

Where the files are: in a wheel, ``hexlink/_data/`` (copied there at build time by setup.py,
keeping the checkout's layout: ``fc/ardupilot``, ``config``, ``examples``); in a checkout
(editable install) the checkout's own folders. Either way the checkout's files are the only
committed copy.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from hexlink.errors import HexlinkError

_PKG = Path(__file__).resolve().parent.parent  # hexlink/

#: what each export writes: (folder in the data root, file names)
BRIDGE = ("fc/ardupilot", ("hexlink.lua", "hexlink-sitl.parm"))
SYSTEMD = ("config", ("hexlink.service", "hexlink-serial.conf"))


class BundledError(HexlinkError):
    """A bundled file is missing, or an export/init target is unusable (exit 2, one line)."""


def data_root() -> Path:
    """The folder holding fc/ardupilot, config and examples (wheel: hexlink/_data; checkout: the repo)."""
    for root in (_PKG / "_data", _PKG.parent):
        if (root / BRIDGE[0] / BRIDGE[1][0]).is_file() and (root / "config").is_dir():
            return root
    raise BundledError(f"the bundled files are missing: neither {_PKG / '_data'} nor a checkout beside {_PKG}")


def bundled(rel: str) -> Path:
    """One bundled file by its checkout path, e.g. ``fc/ardupilot/hexlink.lua``."""
    p = data_root() / rel
    if not p.is_file():
        raise BundledError(f"{rel} is not among the bundled files (in {data_root()})")
    return p


def airframes() -> dict[str, Path]:
    """The bundled airframe configs by name (config/NAME.toml)."""
    return {p.stem: p for p in sorted((data_root() / "config").glob("*.toml"))}


def airframe(name: str) -> Path:
    known = airframes()
    if name not in known:
        raise BundledError(f"unknown airframe {name!r}; known: {', '.join(known)}")
    return known[name]


def _copy_files(files: list[tuple[Path, Path]], force: bool) -> list[Path]:
    """Copy (src, dst) pairs; refuse (before writing anything) to overwrite without force."""
    if not force:
        existing = [str(d) for _, d in files if d.exists()]
        if existing:
            raise BundledError(f"{', '.join(existing)}: already there (use --force to overwrite)")
    out = []
    for src, dst in files:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        out.append(dst)
    return out


def _out_dir(path: str) -> Path:
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise BundledError(f"{d} is not a directory")
    return d


def export_group(folder: str, names: tuple[str, ...], out: str, force: bool = False) -> list[Path]:
    d = _out_dir(out)
    return _copy_files([(bundled(f"{folder}/{n}"), d / n) for n in names], force)


def export_examples(out: str, force: bool = False) -> list[Path]:
    """DIR/examples/*.toml and DIR/config/*.toml: the specs' ``base_config = "../config/…"`` still resolve."""
    d = _out_dir(out)
    root = data_root()
    files = [(p, d / "examples" / p.name) for p in sorted((root / "examples").glob("*.toml"))]
    files += [(p, d / "config" / p.name) for p in airframes().values()]
    return _copy_files(files, force)


def run_export(args: argparse.Namespace) -> int:
    try:
        if args.export_kind == "ardupilot-bridge":
            written = export_group(*BRIDGE, args.dir, args.force)
        elif args.export_kind == "systemd":
            written = export_group(*SYSTEMD, args.dir, args.force)
        else:
            written = export_examples(args.dir, args.force)
    except OSError as exc:
        raise BundledError(f"{args.dir}: {exc.strerror or exc}") from None
    for p in written:
        print(p)
    return 0


def init_config(name: str, out: str, force: bool = False) -> Path:
    """Write the bundled airframe ``name`` to ``out`` after validating it as ``hexlink check`` does."""
    from hexlink.config import load_config
    from hexlink.config.build import as_config_error, decoupler

    src = airframe(name)
    dst = Path(out)
    if dst.exists() and not force:
        raise BundledError(f"{dst} exists (use --force to overwrite)")
    if dst.exists() and not dst.is_file():
        raise BundledError(f"{dst} is not a file")
    try:  # the checks of `hexlink check`, on the file that is copied byte for byte
        decoupler(load_config(src), str(src))
    except HexlinkError as exc:
        raise as_config_error(exc, str(src)) from None
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", dir=dst.parent)
    try:  # written whole or not at all
        with os.fdopen(fd, "wb") as f:
            f.write(src.read_bytes())
        os.chmod(tmp, 0o644)
        os.replace(tmp, dst)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return dst


def run_init(args: argparse.Namespace) -> int:
    try:
        dst = init_config(args.airframe, args.out, args.force)
    except OSError as exc:
        raise BundledError(f"{args.out}: {exc.strerror or exc}") from None
    print(f"{dst}: {args.airframe} config written and valid (edit it, then: hexlink check {dst})", file=sys.stderr)
    return 0
