"""config/hexlink.service: required keys (always), and `systemd-analyze verify` where installed."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "config" / "hexlink.service"
EXEC = "/opt/hexlink/venv/bin/hexlink"


def _parse(text: str) -> dict[str, dict[str, list[str]]]:
    """section → key → every value (systemd units may repeat keys); comments and blanks skipped."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        m = re.fullmatch(r"\[(\w+)\]", line)
        if m:
            section = m.group(1)
            out.setdefault(section, {})
            continue
        assert section is not None, f"key outside any section: {raw!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not KEY=VALUE: {raw!r}"
        out[section].setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_has_the_required_keys():
    unit = _parse(UNIT.read_text())
    assert set(unit) == {"Unit", "Service", "Install"}, f"sections: {sorted(unit)}"
    s = {k: v[-1] for k, v in unit["Service"].items()}
    want = {
        "Type": "notify",
        "NotifyAccess": "main",
        "WatchdogSec": "2",
        "Restart": "on-failure",
        "TimeoutStopSec": "5",
        "DynamicUser": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "NoNewPrivileges": "yes",
        "CapabilityBoundingSet": "",
        "StateDirectory": "hexlink",
        "LogsDirectory": "hexlink",
    }
    for key, value in want.items():
        assert s.get(key) == value, f"[Service] {key}={value!r} expected, got {s.get(key)!r}"
    assert s["ExecStart"] == f"{EXEC} run --config /etc/hexlink/hexlink.toml", f"ExecStart: {s['ExecStart']!r}"
    assert float(s["RestartSec"]) > 0, "RestartSec set"
    assert set(s["RestrictAddressFamilies"].split()) == {"AF_INET", "AF_INET6", "AF_UNIX"}, (
        f"UDP links plus AF_UNIX for journald and NOTIFY_SOCKET: {s['RestrictAddressFamilies']!r}"
    )
    assert "User" not in s, "DynamicUser and User= together would be confusing"
    assert unit["Install"]["WantedBy"] == ["multi-user.target"], "enabled into multi-user.target"


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze is not installed on this machine (apt-get install systemd provides it); the key check above still ran",
)
def test_systemd_analyze_verify(tmp_path):
    # verify insists that ExecStart's binary exists; /opt/hexlink is not installed here, so
    # the copy points it at /bin/true and everything else is verified as written.
    text = UNIT.read_text()
    assert f"ExecStart={EXEC} " in text, "the unit starts the venv's hexlink"
    copy = tmp_path / "hexlink.service"
    copy.write_text(text.replace(f"ExecStart={EXEC} ", "ExecStart=/bin/true "))
    r = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stderr + r.stdout).splitlines() if "hexlink.service" in ln]
    assert r.returncode == 0 and not problems, f"systemd-analyze verify (rc {r.returncode}):\n{r.stderr}{r.stdout}"
