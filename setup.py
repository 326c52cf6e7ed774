"""Build step that puts the checkout's deployment files into the wheel (the metadata is in pyproject.toml).

The Lua bridge and its parameter files (fc/ardupilot/), the airframe configs and the systemd unit
and drop-in (config/) and the campaign examples (examples/) are *copied at build time* into
``hexlink/_data/`` inside the wheel, keeping the checkout's layout (an example's
``base_config = "../config/patent-hex.toml"`` still resolves). The checkout's files are the only
committed copy; ``hexlink.tools.bundled`` finds them in either place (an editable install reads
the checkout's).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
#: checkout folder -> file patterns shipped from it (under hexlink/_data/<folder>)
BUNDLED: dict[str, tuple[str, ...]] = {
    "fc/ardupilot": ("*.lua", "*.parm"),
    "config": ("*.toml", "*.service", "*.conf"),
    "examples": ("*.toml",),
}


def bundled_files() -> list[tuple[Path, str]]:
    """(checkout file, path under hexlink/_data) for every shipped file."""
    out = []
    for folder, patterns in BUNDLED.items():
        for pattern in patterns:
            for src in sorted((ROOT / folder).glob(pattern)):
                out.append((src, f"{folder}/{src.name}"))
    return out


class BuildPyWithData(build_py):
    """build_py, then the deployment files into build_lib/hexlink/_data (not in editable mode)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # the editable install reads the checkout's files in place
        files = bundled_files()
        if not files:
            raise SystemExit("setup.py: no bundled files found (fc/, config/, examples/ missing from the source?)")
        data = Path(self.build_lib) / "hexlink" / "_data"
        shutil.rmtree(data, ignore_errors=True)  # a file removed from the checkout leaves no stale copy in build/
        for src, rel in files:
            dst = data / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)


if __name__ == "__main__":  # setuptools runs it so; tests import bundled_files
    setup(cmdclass={"build_py": BuildPyWithData})
