"""docs/RESULTS.md's number tables are the ones the repo's commands wrote (figures, studies)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from kilo_env.baselines.experiments import results_md

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_results_md_tables_match_the_data():
    text = (DOCS / "RESULTS.md").read_text()
    blocks = {m.group(2): m.group(3) for m in results_md.BLOCK.finditer(text)}
    assert set(blocks) == set(results_md.RENDERERS)  # every table is in the file
    tables = results_md.render(results_md.load(DOCS))
    for name, table in tables.items():
        assert blocks[name] == table, (
            f"RESULTS.md's {name} table differs from the data: rerun "
            "python -m kilo_env.baselines.experiments.results_md docs")


def test_a_changed_number_is_caught():
    data = results_md.load(DOCS)
    text = results_md.update((DOCS / "RESULTS.md").read_text(), data)
    data["firmware"]["key_numbers"]["fig3"]["N40"]["giant_180s_mean"] += 1.0
    assert results_md.update(text, data) != text


def test_a_summary_of_the_wrong_run_is_refused(tmp_path):
    for rel in results_md.DATA.values():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(DOCS / rel, tmp_path / rel)
    quick = json.loads((tmp_path / results_md.DATA["text"]).read_text())
    quick["preset"] = "quick"
    (tmp_path / results_md.DATA["text"]).write_text(json.dumps(quick))
    with pytest.raises(ValueError, match="not the full run of the text variant"):
        results_md.load(tmp_path)
