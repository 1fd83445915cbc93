"""docs/RESULTS.md's key-number tables are the ones the full figure runs produced."""

from __future__ import annotations

from pathlib import Path

import pytest

from kilo_env.baselines.experiments import results_md

DOCS = Path(__file__).resolve().parents[2] / "docs"
SUMMARIES = {"firmware": DOCS / "figures" / "summary_full.json",
             "text": DOCS / "figures" / "text" / "summary_full.json"}


def test_results_md_tables_match_the_full_runs():
    text = (DOCS / "RESULTS.md").read_text()
    blocks = {m.group(2): m.group(3) for m in results_md.BLOCK.finditer(text)}
    assert set(blocks) == set(results_md.RENDERERS)  # every table is in the file
    tables = results_md.render(results_md.load(SUMMARIES))
    for name, table in tables.items():
        assert blocks[name] == table, (
            f"RESULTS.md's {name} table differs from the summaries: rerun "
            "python -m kilo_env.baselines.experiments.results_md")


def test_a_changed_number_is_caught(tmp_path):
    summaries = results_md.load(SUMMARIES)
    text = results_md.update((DOCS / "RESULTS.md").read_text(), summaries)
    summaries["firmware"]["key_numbers"]["fig3"]["N40"]["giant_180s_mean"] += 1.0
    assert results_md.update(text, summaries) != text


def test_a_summary_of_the_wrong_run_is_refused(tmp_path):
    bad = tmp_path / "s.json"
    bad.write_text('{"preset": "quick", "variant": "firmware"}')
    with pytest.raises(ValueError, match="not the full run"):
        results_md.load({"firmware": bad})
