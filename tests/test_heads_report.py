"""The heads section of docs/heads.md and the CARD is the committed files' report (experiments.heads_report)."""

from __future__ import annotations

import os

import pytest

from experiments import heads_report
from ldh_jax.core.errors import InputError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_docs_heads_section_matches_the_committed_files(monkeypatch):
    monkeypatch.chdir(ROOT)  # the report names the files by the paths it is given
    body = heads_report.report("docs/results/heads", "docs/results/closed_loop")
    with open(os.path.join("docs", "heads.md")) as fh:
        doc = fh.read()
    assert heads_report.replace_section(doc, body) == doc, "run python -m experiments.claims --docs"
    with open(os.path.join("docs", "results", "heads", "heads.md")) as fh:
        assert fh.read() == body
    with open(os.path.join("ldh_jax", "pretrained", "CARD.md")) as fh:
        card = fh.read()
    assert heads_report.replace_section(card, body) == card, "run python -m experiments.claims --docs"


def test_missing_file_is_one_line_naming_it(tmp_path):
    with pytest.raises(InputError, match="data_manifest.json"):
        heads_report.report(str(tmp_path), str(tmp_path))


def test_the_failed_state_round_is_reported_from_its_files(tmp_path):
    import json
    import shutil

    src = os.path.join(ROOT, "docs", "results", "heads", "dagger_failed")
    assert heads_report._failed_round(str(tmp_path / "absent")) == []  # a heads folder without the round
    lines = heads_report._failed_round(src)
    with open(os.path.join(src, "dagger_manifest.json")) as fh:
        total = json.load(fh)["stats"]["total"]
    assert f"{total['points']:,} labels" in lines[0] and f"{total['kept']} of {total['maps']}" in lines[0]
    shutil.copytree(src, tmp_path / "round")
    os.remove(tmp_path / "round" / "validation_after.csv")
    with pytest.raises(InputError, match="validation_after.csv"):
        heads_report._failed_round(str(tmp_path / "round"))
