"""Dockerfile and .dockerignore, checked by reading them (no container engine in CI; the images
were built and run by hand with podman: docs/operations.md, "Docker")."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASE = r"python:3\.11-slim(-\w+)?"


def _stages() -> list[tuple[str, str, list[tuple[str, str]]]]:
    """(base, name, [(INSTRUCTION, arguments)]) per stage, continuations joined, comments dropped."""
    stages: list[tuple[str, str, list[tuple[str, str]]]] = []
    cur = ""
    for raw in (ROOT / "Dockerfile").read_text().splitlines():
        line = raw.strip()
        if line.startswith("#") or (not cur and not line):
            continue
        cur += " " + line[:-1] if line.endswith("\\") else " " + line
        if line.endswith("\\"):
            continue
        ins, _, args = cur.strip().partition(" ")
        cur = ""
        ins, args = ins.upper(), args.strip()
        if ins == "FROM":
            words = args.split()
            name = words[2] if len(words) == 3 and words[1].upper() == "AS" else ""
            stages.append((words[0], name, []))
        else:
            stages[-1][2].append((ins, args))
    return stages


def _stage(name: str) -> list[tuple[str, str]]:
    (ins,) = [i for _, n, i in _stages() if n == name]
    return ins


def _all(ins: list[tuple[str, str]], what: str) -> list[str]:
    return [a for i, a in ins if i == what]


def test_stages_and_default_target():
    stages = _stages()
    names = [n for _, n, _ in stages]
    assert names == ["build", "build-campaign", "runtime", "campaign", "daemon"], names
    bases = {n: b for b, n, _ in stages}
    for n in ("build", "build-campaign", "runtime"):
        assert re.fullmatch(BASE, bases[n]), f"{n}: slim Python 3.11 base, the same for build and run: {bases[n]}"
    assert bases["campaign"] == bases["daemon"] == "runtime"
    assert names[-1] == "daemon", "`docker build .` (no --target) gives the daemon"


def _check_non_root(ins):
    users = _all(ins, "USER")
    assert users and users[-1] not in ("root", "0", "0:0"), f"runs as a non-root user: {users}"
    kinds = [i for i, _ in ins]
    assert "RUN" not in kinds[kinds.index("USER") :], "USER comes after every RUN"


def test_daemon_image_user_ports_healthcheck_command():
    runtime, ins = _stage("runtime"), _stage("daemon")
    _check_non_root(ins)
    assert any("useradd" in r and "--uid 10001" in r for r in _all(runtime, "RUN"))
    assert _all(ins, "COPY") == ["--from=build /opt/hexlink /opt/hexlink"], "only the built venv is copied"
    assert set(" ".join(_all(ins, "EXPOSE")).split()) == {"14550/udp", "14560/udp"}
    hc = _all(ins, "HEALTHCHECK")
    assert len(hc) == 1 and "CMD" in hc[0], f"one HEALTHCHECK: {hc}"
    cmd = json.loads(hc[0].split("CMD", 1)[1].strip())
    assert cmd[:2] == ["hexlink", "health"], f"the check is `hexlink health`: {cmd}"
    env = " ".join(_all(runtime, "ENV"))
    assert "HEXLINK_HEALTH_FILE=" in env and "PATH=/opt/hexlink/bin:" in env
    ep = json.loads(_all(ins, "ENTRYPOINT")[0]) + json.loads(_all(ins, "CMD")[0])
    assert ep == ["hexlink", "run", "--config", "/etc/hexlink/hexlink.toml"], f"default command: {ep}"


def test_campaign_image_is_a_non_root_dask_image():
    ins = _stage("campaign")
    _check_non_root(ins)
    assert _all(ins, "COPY") == ["--from=build-campaign /opt/hexlink /opt/hexlink"]
    assert json.loads(_all(ins, "CMD")[0])[:2] == ["dask", "worker"]
    installs = [r for r in _all(_stage("build-campaign"), "RUN") if "pip install" in r]
    assert len(installs) == 1 and "pip install '.[campaign]'" in installs[0], installs


def test_install_is_pip_install_dot():
    runs = [shlex.split(r.replace("&&", " && ").replace(";", " ; ")) for r in _all(_stage("build"), "RUN")]
    installs = [r for r in runs if any(w.endswith("/pip") or w == "pip" for w in r) and "install" in r]
    assert len(installs) == 1, f"one pip step: {installs}"
    words = installs[0]
    k = next(i for i, w in enumerate(words) if w.endswith("pip"))
    assert words[k + 1 : k + 3] == ["install", "."] and len(words) == k + 3, (
        f"the install step is the README's `pip install .`, into the venv: {' '.join(words)}"
    )


def test_install_step_matches_readme():
    readme = (ROOT / "README.md").read_text()
    assert re.search(r"^\s*(\$\s*)?(\S*/)?pip install \.\s*$", readme, re.M), (
        "the README's install step is `pip install .`"
    )


def _kept_pymavlink_files() -> set[str]:
    (strip,) = [r for r in _all(_stage("build"), "RUN") if 'cd "$sp/pymavlink"' in r]
    return {p.removeprefix("./") for p in re.findall(r"! -path (\./\S+)", strip)}


def test_the_slim_image_keeps_every_pymavlink_module_the_daemon_and_simulator_import():
    # what the daemon (and the simulator used to check it) import, found by importing them
    code = (
        "import sys, pymavlink, pathlib;"
        "import hexlink.cli, hexlink.service.daemon, hexlink.service.links, hexlink.link.session, sitl.cli;"
        "root = pathlib.Path(pymavlink.__file__).parent;"
        "print('\\n'.join(sorted(str(pathlib.Path(m.__file__).relative_to(root)) for n, m in sys.modules.items()"
        " if n.split('.')[0] == 'pymavlink' and getattr(m, '__file__', None))))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    imported = set(r.stdout.split())
    assert "dialects/v20/ardupilotmega.py" in imported
    assert imported <= _kept_pymavlink_files(), f"stripped but imported: {imported - _kept_pymavlink_files()}"


def test_dockerignore_keeps_what_pip_install_needs():
    ignored = [
        ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines() if ln.strip() and not ln.startswith("#")
    ]
    assert ".git" in ignored, "the git history stays out of the build context"
    needed = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "hexlink", "sitl", "fc", "config", "examples")
    for n in needed:
        assert n not in ignored and not any(
            n.startswith(p.rstrip("/*")) and p.rstrip("/*") for p in ignored if not p.startswith("*")
        ), f"{n} is needed by `pip install .` (the wheel's package data too) and must not be ignored"
