"""``kilo-env figures`` (experiments.figures): files, atomic writes, selection, seeding, errors."""

from __future__ import annotations

import argparse
import csv
import json

import pytest

pytest.importorskip("matplotlib")

from PIL import Image  # noqa: E402

from kilo_env.atomic import RECORD_NAME  # noqa: E402
from kilo_env.baselines.experiments import figures  # noqa: E402

FILES = {
    3: ["fig3_dispersion.csv", "fig3_final_network.csv", "fig3_dispersion.png"],
    4: ["fig4_consensus_curves.csv", "fig4_consensus_summary.csv", "fig4_consensus.png"],
    5: ["fig5_radial_timeseries.csv", "fig5_radial_distribution.csv", "fig5_radial.png"],
    6: ["fig6_control_timeseries.csv", "fig6_control_final.csv", "fig6_control.png"],
    7: ["fig7_ramp_timeseries.csv", "fig7_ramp_final_positions.csv", "fig7_ramp.png"],
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kilo-env figures")
    figures.add_arguments(parser)
    return parser


def _run(argv: list[str]) -> int:
    return figures.run(_parser().parse_args(argv))


def _csv_rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def smoke_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    assert _run(["--smoke", "--out", str(out), "--no-progress", "--seed", "3"]) == 0
    return out


def test_smoke_run_writes_every_csv_and_png(smoke_dir):
    names = sorted(p.name for p in smoke_dir.iterdir() if p.name != RECORD_NAME)
    expected = sorted([f for files in FILES.values() for f in files] + ["summary.json"])
    assert names == expected, "unexpected or leftover (temporary) files"
    for name in names:
        path = smoke_dir / name
        if name.endswith(".csv"):
            rows = _csv_rows(path)
            assert rows, f"{name} has no data rows"
            assert len(rows[0]) >= 3 and all(len(r) == len(rows[0]) for r in rows), name
        elif name.endswith(".png"):
            with Image.open(path) as img:
                img.verify()
            with Image.open(path) as img:
                assert img.format == "PNG" and img.width > 600 and img.height > 300, name
    summary = json.loads((smoke_dir / "summary.json").read_text())
    assert summary["preset"] == "smoke" and summary["seed"] == 3
    assert set(summary["key_numbers"]) == {f"fig{n}" for n in figures.FIGURES}
    assert summary["wall_time_s"]["total"] > 0


def test_csv_contents_match_the_experiments(smoke_dir):
    fig3 = _csv_rows(smoke_dir / "fig3_dispersion.csv")
    conditions = {(r["condition"], r["distance_rule"], r["n_robots"]) for r in fig3}
    # the firmware variant (last-message rule) for every size, the text variant (nearest) for
    # the largest
    assert ("diffusion", "", "10") in conditions and ("dispersion", "nearest", "10") in conditions
    assert {("dispersion", "last", "6"), ("dispersion", "last", "10")} <= conditions
    summary4 = _csv_rows(smoke_dir / "fig4_consensus_summary.csv")
    assert len(summary4) == 2 * 3  # sizes (10, 20) x 3 ranges
    assert all(int(r["runs"]) == 4 for r in summary4)
    final6 = _csv_rows(smoke_dir / "fig6_control_final.csv")
    assert {r["controller"] for r in final6} == {"collective", "individual"}
    consensus = {"robots_outside_giant", "robots_isolated", "giant_precision_error_norm",
                 "components_disagreeing", "time_to_consensus_s",
                 "time_precision_below_threshold_s"}
    assert {"robots_outside_giant", "robots_isolated"} <= set(fig3[0])
    assert consensus <= set(final6[0])
    for name in ("fig5_radial_timeseries.csv", "fig7_ramp_timeseries.csv"):
        row = _csv_rows(smoke_dir / name)[0]
        assert consensus <= set(row) and "robots_lost" not in row, name
    pos7 = _csv_rows(smoke_dir / "fig7_ramp_final_positions.csv")
    assert len(pos7) == 2 * 40


def test_files_are_written_atomically(tmp_path, monkeypatch):
    """A failure while a PNG is being written leaves the previous file intact and no
    temporary file behind."""
    assert _run(["--smoke", "--figures", "3", "--out", str(tmp_path), "--no-progress"]) == 0
    png = tmp_path / "fig3_dispersion.png"
    before = png.read_bytes()
    from matplotlib.figure import Figure

    def broken_savefig(self, fh, **kwargs):
        fh.write(b"\x89PNG half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken_savefig)
    with pytest.raises(RuntimeError, match="disk full"):
        _run(["--smoke", "--figures", "3", "--out", str(tmp_path), "--no-progress"])
    assert png.read_bytes() == before
    # the finished episodes stay cached (for a resumed run), nothing else is left behind
    assert (tmp_path / ".episodes").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()
                  if p.name not in (".episodes", RECORD_NAME)) == sorted(
        FILES[3] + ["summary.json"])


def test_figure_selection_and_seeding(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, seed in ((a, 1), (b, 1), (c, 2)):
        assert _run(["--smoke", "--figures", "3", "--seed", str(seed), "--out", str(out),
                     "--no-progress"]) == 0
    assert sorted(p.name for p in a.iterdir() if p.name != RECORD_NAME) == sorted(
        FILES[3] + ["summary.json"])
    data = [(d / "fig3_dispersion.csv").read_text() for d in (a, b, c)]
    assert data[0] == data[1], "same seed, different data"
    assert data[0] != data[2], "different seeds, same data"


def test_parse_figures():
    assert figures.parse_figures("5,3") == (3, 5)
    assert figures.parse_figures(" 7 ") == (7,)
    for bad, message in (("8", "no figure 8"), ("3,x", "'x' is not a figure number"),
                         ("3,3", "listed twice"), ("", "must list")):
        with pytest.raises(ValueError, match=message):
            figures.parse_figures(bad)


@pytest.mark.parametrize("argv, message", [
    (["--figures", "2"], "no figure 2"),
    (["--figures", "3,,4"], "not a figure number"),
    (["--quick", "--smoke"], "not allowed with argument"),
    (["--seed", "x"], "invalid int value"),
])
def test_bad_command_lines_fail_with_a_clear_message(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv + ["--out", "unused"])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_bad_namespaces_raise_value_errors(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    base = {"quick": False, "smoke": True, "figures": (3,), "out": tmp_path / "o", "seed": 0,
            "no_progress": True}
    for change, message in (({"out": a_file}, "not a folder"),
                            ({"out": None}, "--out DIR is required"),
                            ({"figures": (3, 9)}, "figures must be distinct numbers"),
                            ({"figures": ()}, "figures must be distinct numbers"),
                            ({"seed": 1.5}, "--seed must be an integer"),
                            ({"quick": True}, "at most one of --quick and --smoke"),
                            ({"config": "small"}, "config must be a FigureConfig")):
        with pytest.raises(ValueError, match=message):
            figures.run(argparse.Namespace(**{**base, **change}))
    assert not (tmp_path / "o").exists()
