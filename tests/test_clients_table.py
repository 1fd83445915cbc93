"""benchmarks/clients.py, the generator of docs/CLIENTS.md: rows, the table, the markers."""

from __future__ import annotations

import pytest

from kilo_env.benchmarks import clients
from tests.test_layers import REPO


def test_a_real_row_and_the_table():
    rows = clients.measure_all(0.05, only=["SB3, KiloVecEnv"])
    assert [r["client"] for r in rows] == ["SB3, KiloVecEnv"]
    row = rows[0]
    assert row["version"].startswith("stable_baselines3 ") and row["rate"] > 0
    missing = {"client": "X", "glue": "g", "version": "not installed (x)"}
    text = clients.table([row, missing])
    lines = text.splitlines()
    assert len(lines) == 4 and all(line.count("|") == 7 for line in lines)
    assert f"{row['rate'] * 40:,.0f}" in lines[2]
    assert lines[3] == "| X | not installed (x) | g |  |  |  |"


def test_a_missing_client_is_reported_not_raised():
    with pytest.raises(clients.Missing, match="no-such-dist"):
        clients.version("no-such-dist-of-kilo-env")
    with pytest.raises(clients.Missing, match="no_such_module"):
        clients._import("kilo_env_no_such_module")


def test_write_between_markers(tmp_path):
    md = tmp_path / "t.md"
    md.write_text(f"head\n{clients.BEGIN}\nold\n{clients.END}\ntail\n")
    for _ in range(2):  # rerunning replaces, never stacks
        clients.write_between_markers(md, "| new |")
        assert md.read_text() == f"head\n{clients.BEGIN}\n| new |\n{clients.END}\ntail\n"
    md.write_text("no markers\n")
    with pytest.raises(ValueError, match="markers"):
        clients.write_between_markers(md, "x")


def test_the_docs_table_lists_every_client():
    text = (REPO / "docs" / "CLIENTS.md").read_text()
    generated = text.split(clients.BEGIN)[1].split(clients.END)[0]
    for name, _, _ in clients.CLIENTS:
        assert f"| {name} |" in generated, name
