"""docs/config-reference.md is exactly what `hexlink config-doc` prints, so it cannot drift."""

from __future__ import annotations

import difflib
from pathlib import Path

from hexlink.config.reference import render_markdown

DOC = Path(__file__).resolve().parent.parent / "docs" / "config-reference.md"
REGENERATE = "regenerate it with `hexlink config-doc > docs/config-reference.md` and commit it"


def test_committed_reference_matches_the_models():
    assert DOC.exists(), f"{DOC} is missing; {REGENERATE}"
    committed = DOC.read_text(encoding="utf-8")
    generated = render_markdown()
    if committed != generated:
        diff = "".join(
            list(
                difflib.unified_diff(
                    committed.splitlines(True), generated.splitlines(True), "committed", "generated", n=1
                )
            )[:60]
        )
        raise AssertionError(
            f"docs/config-reference.md is out of date with hexlink/config/models.py; {REGENERATE}\n{diff}"
        )


def test_cli_prints_the_same_document(capsys):
    from hexlink import cli

    assert cli.main(["config-doc"]) == 0, "hexlink config-doc exits 0"
    assert capsys.readouterr().out == render_markdown(), "hexlink config-doc prints render_markdown() unchanged"
