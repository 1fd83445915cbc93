"""The ``kilo-env`` command line."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest
from PIL import Image

from kilo_env.atomic import RECORD_NAME
from kilo_env.cli import main


def test_run_writes_gif_picture_and_metrics(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "--robots", "10", "--steps", "12", "--frame-every", "3",
                 "--policy", "random", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "accuracy_error" in printed and "giant_component" in printed
    with Image.open(out / "episode.gif") as gif:
        assert gif.n_frames == 1 + 12 // 3
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 13
    assert float(rows[-1]["time_s"]) == 12.0
    assert Image.open(out / "final.png").size[0] > 100
    assert sorted(p.name for p in out.iterdir() if p.name != RECORD_NAME) == [
        "episode.gif", "final.png", "metrics.csv"]


def test_run_without_matplotlib_says_what_final_png_lacks(tmp_path, capsys, monkeypatch):
    """``sys.modules[name] = None`` makes ``import name`` fail as if it were not installed."""
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    out = tmp_path / "o"
    assert main(["run", "--robots", "6", "--steps", "4", "--policy", "random",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "final.png holds the final frame only" in err and "kilo_env[plots]" in err
    assert sum("matplotlib" in line for line in err.splitlines()) == 1
    assert (out / "final.png").is_file()


@pytest.mark.parametrize("args", [["run", "--robots", "0"], ["run", "--field", "nope"],
                                  ["run", "--steps", "x"], []])
def test_bad_arguments_exit_with_usage_error(args):
    with pytest.raises(SystemExit) as err:
        main(args)
    assert err.value.code == 2


def test_module_entry_point_help():
    res = subprocess.run([sys.executable, "-m", "kilo_env", "run", "--help"],
                         capture_output=True, text=True, check=True)
    assert "--robots" in res.stdout and "--field" in res.stdout


@pytest.mark.parametrize("suffix", [".gif", ".mp4", ".png"])
def test_render_writes_a_video(tmp_path, suffix):
    out = tmp_path / f"episode{suffix}"
    assert main(["render", "--policy", "paper", "--robots", "8", "--steps", "20",
                 "--frame-every", "5", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert [p.name for p in tmp_path.iterdir() if p.name != RECORD_NAME] == [out.name]
    if suffix == ".gif":
        with Image.open(out) as gif:
            assert gif.n_frames == 5


def test_render_rejects_unknown_suffix(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["render", "--steps", "2", "--out", str(tmp_path / "x.txt")])
    assert err.value.code == 2
    assert ".gif, .mp4 or .png" in capsys.readouterr().err


def test_run_writes_its_files_as_one_unit(tmp_path, capsys):
    """Issue 19: a file kilo-env did not write (a symlink, an edited file) is refused unless
    --force, never written through; a full disk (a file-size limit) while ``run --seed 1``
    writes final.png over seed 0's files: one line naming the file, and seed 0's three files
    as they were (the GIF, written first, too)."""
    from tests.outputs import main_with_file_size_limit, refuses_foreign_files, tree

    out = tmp_path / "o"
    out.mkdir()
    args = ["run", "--robots", "5", "--max-cycles", "10", "--frame-every", "10",
            "--no-progress", "--out"]
    refuses_foreign_files(main, [*args, str(out)], out, "metrics.csv", capsys)
    before = tree(out)
    assert main([*args, str(tmp_path / "sizes"), "--seed", "1"]) == 0  # seed 1's file sizes
    gif, png = ((tmp_path / "sizes" / name).stat().st_size for name in ("episode.gif",
                                                                          "final.png"))
    assert gif < png
    proc = main_with_file_size_limit([*args, str(out), "--seed", "1"], (gif + png) // 2)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out / "final.png") in lines[0], proc.stderr
    assert tree(out) == before


def test_no_command_writes_in_a_symlinked_folder(tmp_path, capsys):
    """Issue 19: ``--out LINK`` (a symlink to a folder) is refused before any work, even with
    --force; the folder it points to stays empty."""
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    for argv in (["run", "--robots", "3", "--max-cycles", "2", "--no-progress"],
                 ["evaluate", "--robots", "3", "--max-cycles", "2", "--episodes", "1",
                  "--no-progress", "--force"]):
        with pytest.raises(SystemExit) as err:
            main([*argv, "--out", str(link)])
        assert err.value.code == 2
        assert "is a symlink: kilo-env never writes through one" in capsys.readouterr().err
    assert list(real.iterdir()) == []


def test_evaluate_refuses_a_summary_it_did_not_write_before_any_work(tmp_path, capsys):
    out = tmp_path / "ev"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": 1}')
    argv = ["evaluate", "--robots", "3", "--max-cycles", "2", "--episodes", "1",
            "--no-progress", "--out", str(out)]
    with pytest.raises(SystemExit) as err:
        main(argv)
    assert err.value.code == 2
    assert f"{out / 'summary.json'} exists and kilo-env did not write it" in (
        capsys.readouterr().err)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert main([*argv, "--force"]) == 0
    assert json.loads((out / "summary.json").read_text()) != {"mine": 1}
    assert main(argv) == 0  # now its own
