"""Dockerfile and .dockerignore: checked by reading them (no container engine here)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
INSTALL = "pip install ."


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out: list[tuple[str, str]] = []
    cur = ""
    for raw in (ROOT / "Dockerfile").read_text().splitlines():
        line = raw.strip()
        if not cur and (not line or line.startswith("#")):
            continue
        if line.startswith("#"):
            continue
        cur += " " + line[:-1] if line.endswith("\\") else " " + line
        if not line.endswith("\\"):
            ins, _, args = cur.strip().partition(" ")
            out.append((ins.upper(), args.strip()))
            cur = ""
    return out


def _all(name: str) -> list[str]:
    return [a for i, a in _instructions() if i == name]


def test_base_user_ports_healthcheck():
    assert re.fullmatch(r"python:3\.11-slim(-\w+)?", _all("FROM")[0]), f"slim Python 3.11 base: {_all('FROM')}"
    users = _all("USER")
    assert users and users[-1] not in ("root", "0", "0:0"), f"runs as a non-root user: {users}"
    ins = [i for i, _ in _instructions()]
    assert ins.index("USER") > max(k for k, i in enumerate(ins) if i == "RUN"), "USER comes after every RUN"
    assert set(" ".join(_all("EXPOSE")).split()) == {"14550/udp", "14560/udp"}, f"UDP ports: {_all('EXPOSE')}"
    hc = _all("HEALTHCHECK")
    assert len(hc) == 1 and "CMD" in hc[0], f"one HEALTHCHECK: {hc}"
    cmd = json.loads(hc[0].split("CMD", 1)[1].strip())
    assert cmd[:2] == ["hexlink", "health"], f"the check is `hexlink health`: {cmd}"
    assert "HEXLINK_HEALTH_FILE=" in " ".join(_all("ENV")), "the image names the heartbeat file for the daemon"
    ep = json.loads(_all("ENTRYPOINT")[0]) + json.loads(_all("CMD")[0])
    assert ep == ["hexlink", "run", "--config", "/etc/hexlink/hexlink.toml"], f"default command: {ep}"


def test_install_is_pip_install_dot():
    runs = [shlex.split(r.replace("&&", " && ")) for r in _all("RUN")]
    installs = [r for r in runs if "pip" in r]
    assert len(installs) == 1, f"one pip step: {installs}"
    words = installs[0]
    k = words.index("pip")
    assert words[k : k + 3] == ["pip", "install", "."] and (len(words) == k + 3 or words[k + 3] == "&&"), (
        f"the install step is exactly `{INSTALL}`: {' '.join(words)}"
    )


def test_install_step_matches_readme():
    readme = (ROOT / "README.md").read_text()
    assert re.search(r"^\s*(\$\s*)?(\S*/)?pip install \.\s*$", readme, re.M), (
        f"the README's install step is `{INSTALL}`, as in the Dockerfile"
    )


def test_dockerignore_keeps_what_pip_install_needs():
    ignored = [
        ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines() if ln.strip() and not ln.startswith("#")
    ]
    assert ".git" in ignored, "the git history stays out of the build context"
    for needed in ("pyproject.toml", "README.md", "hexlink", "sitl"):
        assert needed not in ignored and not any(
            needed.startswith(p.rstrip("/*")) and p.rstrip("/*") for p in ignored if not p.startswith("*")
        ), f"{needed} is needed by `pip install .` and must not be ignored"
