"""`hexlink init`, `hexlink export ardupilot-bridge|systemd|examples`, `hexlink --version`."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

import pytest

from hexlink.cli import main
from hexlink.tools import bundled

ROOT = Path(__file__).resolve().parent.parent
AIRFRAMES = sorted(p.stem for p in (ROOT / "config").glob("*.toml"))


def test_version_is_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"hexlink {importlib.metadata.version('hexlink')}"


def test_init_writes_the_bundled_airframe_and_it_checks(tmp_path, capsys):
    out = tmp_path / "etc" / "hexlink.toml"
    assert main(["init", "--airframe", "patent-hex", "--out", str(out)]) == 0
    assert out.read_bytes() == (ROOT / "config" / "patent-hex.toml").read_bytes()
    assert main(["check", str(out)]) == 0
    assert [p.name for p in out.parent.iterdir()] == ["hexlink.toml"], "no temp file left behind"


def test_init_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "hexlink.toml"
    out.write_text("# mine\n")
    assert main(["init", "--airframe", "tilted-hex", "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert out.read_text() == "# mine\n"
    assert main(["init", "--airframe", "tilted-hex", "--out", str(out), "--force"]) == 0
    assert out.read_bytes() == (ROOT / "config" / "tilted-hex.toml").read_bytes()


def test_init_unknown_airframe_lists_the_known_ones(tmp_path, capsys):
    out = tmp_path / "hexlink.toml"
    assert main(["init", "--airframe", "quad-x", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown airframe 'quad-x'" in err
    assert err.strip().endswith("known: " + ", ".join(AIRFRAMES))
    assert not out.exists()


def test_init_validates_and_writes_nothing_when_invalid(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.toml"
    text = (ROOT / "config" / "patent-hex.toml").read_text()
    tomllib.loads(text)  # the base parses; the change below is the only fault
    assert text.count("mass_kg = 2.0") == 1
    bad.write_text(text.replace("mass_kg = 2.0", "mass_kg = -1.0"))
    monkeypatch.setattr(bundled, "airframes", lambda: {"bad": bad})
    out = tmp_path / "hexlink.toml"
    assert main(["init", "--airframe", "bad", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "mass" in err and str(bad) in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.parametrize(
    "kind, files",
    [
        ("ardupilot-bridge", ["fc/ardupilot/hexlink.lua", "fc/ardupilot/hexlink-sitl.parm"]),
        ("systemd", ["config/hexlink.service", "config/hexlink-serial.conf"]),
    ],
)
def test_export_copies_the_bundled_files(tmp_path, capsys, kind, files):
    d = tmp_path / "out"
    assert main(["export", kind, str(d)]) == 0
    listed = capsys.readouterr().out.split()
    assert sorted(listed) == sorted(str(d / Path(f).name) for f in files)
    for f in files:
        assert (d / Path(f).name).read_bytes() == (ROOT / f).read_bytes()
    (d / Path(files[0]).name).write_text("edited\n")
    assert main(["export", kind, str(d)]) == 2, "refuses to overwrite without --force"
    assert (d / Path(files[0]).name).read_text() == "edited\n"
    assert main(["export", kind, str(d), "--force"]) == 0
    assert (d / Path(files[0]).name).read_bytes() == (ROOT / files[0]).read_bytes()


def test_export_into_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["export", "systemd", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_export_examples_keeps_base_config_paths(tmp_path, capsys):
    d = tmp_path / "camp"
    assert main(["export", "examples", str(d)]) == 0
    specs = sorted((d / "examples").glob("*.toml"))
    assert [p.name for p in specs] == sorted(p.name for p in (ROOT / "examples").glob("*.toml"))
    named = 0
    for spec in specs:
        base = tomllib.loads(spec.read_text()).get("base_config")
        if base:
            named += 1
            assert (spec.parent / base).resolve().is_file(), f"{spec.name}: {base} does not resolve"
    assert named > 0, "at least one example names its airframe"


def test_demo_default_config_is_the_bundled_airframe(monkeypatch):
    import hexlink.cli as cli

    seen = {}
    monkeypatch.setattr(cli, "_need", lambda *a: None)
    import sitl.demo

    def fake_run_demo(args):
        seen["config"] = args.config
        return 0

    monkeypatch.setattr(sitl.demo, "run_demo", fake_run_demo)
    assert main(["demo", "--out", "unused"]) == 0
    assert Path(seen["config"]).read_bytes() == (ROOT / "config" / "patent-hex.toml").read_bytes()
