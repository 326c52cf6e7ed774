"""The wheel carries the deployment files (setup.py's build step), byte for byte the checkout's."""

from __future__ import annotations

import email.parser
import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import hexlink
from hexlink.tools import bundled

ROOT = Path(__file__).resolve().parent.parent


def _setup_module():
    spec = importlib.util.spec_from_file_location("hexlink_setup", ROOT / "setup.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # not __main__: setup() is not called
    return mod


def _checkout_files() -> set[str]:
    """Every file in the three shipped folders, as found on disk (not from setup.py's patterns)."""
    out = set()
    for folder in ("fc/ardupilot", "config", "examples"):
        for p in (ROOT / folder).iterdir():
            if p.is_file() and not p.name.startswith("."):
                out.add(f"{folder}/{p.name}")
    return out


def test_build_step_ships_every_file_of_the_shipped_folders():
    shipped = {rel for _, rel in _setup_module().bundled_files()}
    assert shipped == _checkout_files(), f"missing: {_checkout_files() - shipped}, extra: {shipped - _checkout_files()}"
    for must in ("fc/ardupilot/hexlink.lua", "config/hexlink.service", "config/hexlink-serial.conf"):
        assert must in shipped


def _has_bdist_wheel() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return tuple(int(x) for x in setuptools.__version__.split(".")[:2]) >= (70, 1)


@pytest.mark.skipif(not _has_bdist_wheel(), reason="needs setuptools >= 70.1 (the test extra) to build offline")
def test_wheel_contents(tmp_path):
    # offline: the environment's setuptools, no isolated build env to download
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), "."]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = tmp_path.glob("hexlink-*.whl")
    with zipfile.ZipFile(whl) as z:
        names = set(z.namelist())
        for rel in _checkout_files():
            arc = f"hexlink/_data/{rel}"
            assert arc in names, f"{rel} not in the wheel"
            assert z.read(arc) == (ROOT / rel).read_bytes(), f"{arc} differs from the checkout's {rel}"
        shipped = {n.removeprefix("hexlink/_data/") for n in names if n.startswith("hexlink/_data/")}
        assert shipped == _checkout_files(), f"only the checkout's files: extra {shipped - _checkout_files()}"
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        (eps,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        version = email.parser.Parser().parsestr(z.read(meta).decode())["Version"]
        entry_points = z.read(eps).decode()
    assert version == hexlink.__version__, "the version is written once (hexlink/__init__.py)"
    assert "hexlink = hexlink.cli:main" in entry_points and "hexlink-sitl = sitl.cli:main" in entry_points
    assert "hexlink/cli.py" in names and "sitl/cli.py" in names
    assert not any(n.startswith(("tests/", "bench/", "fc/", "config/", "examples/")) for n in names), (
        "only the packages (and hexlink/_data) at the wheel's top level"
    )


def test_data_root_prefers_the_wheel_layout(tmp_path, monkeypatch):
    pkg = tmp_path / "site-packages" / "hexlink"
    (pkg / "_data" / "fc" / "ardupilot").mkdir(parents=True)
    (pkg / "_data" / "fc" / "ardupilot" / "hexlink.lua").write_text("-- bridge\n")
    (pkg / "_data" / "config").mkdir()
    monkeypatch.setattr(bundled, "_PKG", pkg)
    assert bundled.data_root() == pkg / "_data"
    assert bundled.bundled("fc/ardupilot/hexlink.lua").read_text() == "-- bridge\n"
    with pytest.raises(bundled.BundledError, match="not among the bundled files"):
        bundled.bundled("fc/ardupilot/missing.parm")


def test_data_root_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(bundled, "_PKG", tmp_path / "site-packages" / "hexlink")
    with pytest.raises(bundled.BundledError, match="bundled files are missing"):
        bundled.data_root()


def test_checkout_layout_is_the_checkouts_files():
    # an editable install reads the checkout in place: no second copy
    assert bundled.data_root() in (ROOT, Path(hexlink.__file__).resolve().parent / "_data")
    assert bundled.bundled("fc/ardupilot/hexlink.lua").read_bytes() == (ROOT / "fc/ardupilot/hexlink.lua").read_bytes()
