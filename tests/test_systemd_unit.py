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
    reason=(
        "systemd-analyze is not installed on this machine (apt-get install systemd provides it); "
        "the key check above still ran"
    ),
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


# ---------------------------------------------------------------- serial drop-in (issue 10)
DROPIN = UNIT.parent / "hexlink-serial.conf"


def test_serial_dropin_opens_one_device_and_nothing_else():
    drop = _parse(DROPIN.read_text())
    assert set(drop) == {"Unit", "Service"}, f"sections: {sorted(drop)}"
    s = drop["Service"]
    assert s["PrivateDevices"] == ["no"], "a real /dev, so the UART node is visible"
    assert s["DevicePolicy"] == ["closed"], "only the listed device plus /dev/null & co."
    assert s["DeviceAllow"] == ["/dev/ttyAMA0 rw"], f"exactly the vehicle UART: {s['DeviceAllow']}"
    assert s["SupplementaryGroups"] == ["dialout"], "the node is root:dialout 0660"
    assert drop["Unit"]["After"] == ["dev-ttyAMA0.device"] and drop["Unit"]["Wants"] == ["dev-ttyAMA0.device"]
    assert "BindsTo" not in drop["Unit"], "a vanished device must not stop the daemon (it reopens)"
    # the drop-in relaxes nothing else of the unit's hardening
    assert set(s) == {"PrivateDevices", "DevicePolicy", "DeviceAllow", "SupplementaryGroups"}, sorted(s)
    unit = {k: v[-1] for k, v in _parse(UNIT.read_text())["Service"].items()}
    assert unit["DynamicUser"] == "yes" and unit["PrivateDevices"] == "yes", "the shipped unit stays device-free"


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason=(
        "systemd-analyze is not installed on this machine (apt-get install systemd provides it); "
        "the key check above still ran"
    ),
)
def test_serial_dropin_systemd_analyze_verify(tmp_path):
    def verify(dropin_text: str, where) -> list[str]:
        where.mkdir()
        unit = where / "hexlink.service"
        unit.write_text(UNIT.read_text().replace(f"ExecStart={EXEC} ", "ExecStart=/bin/true "))
        (where / "hexlink.service.d").mkdir()
        (where / "hexlink.service.d" / "serial.conf").write_text(dropin_text)
        r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
        out = (r.stderr + r.stdout).splitlines()
        return [ln for ln in out if "hexlink.service" in ln or "serial.conf" in ln] + (
            [f"rc {r.returncode}"] if r.returncode else []
        )

    text = DROPIN.read_text()
    assert verify(text, tmp_path / "ok") == [], "unit + drop-in verify cleanly"
    # the check can fail: verify does read the drop-in next to the unit
    broken = text.replace("DeviceAllow=/dev/ttyAMA0 rw", "DeviceAllow=/dev/ttyAMA0 rwz")
    problems = verify(broken, tmp_path / "broken")
    assert any("serial.conf" in p and "rwz" in p for p in problems), problems
