"""Hardening of the episode cache (experiments.sweep): a cache file is data, never code; a
file that does not decode is a miss and the task runs again; ``--fresh`` / the clean-up
remove only the cache's own files; caches and results are written atomically."""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import time
import warnings

import numpy as np
import pytest

from kilo_env.atomic import (
    RECORD_NAME,
    atomic_path,
    atomic_write,
    check_writable_dir,
    check_writable_file,
)
from kilo_env.baselines.experiments import studies as ex
from kilo_env.baselines.experiments.sweep import (
    CACHE_DIR_NAME,
    CacheDecodeError,
    EpisodeResult,
    EpisodeTask,
    add_sweep_arguments,
    clear_cache,
    decode,
    encode,
    is_cache_file,
    run_task,
    run_tasks,
    sweep_options,
)
from kilo_env.cli import main

ENV = {"n_robots": 6, "max_cycles": 8}
TASK = EpisodeTask("random", ENV, 11, 0)


def _same(a: EpisodeResult, b: EpisodeResult) -> None:
    assert a.final == b.final and a.rows == b.rows
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.estimates, b.estimates)


@pytest.fixture(scope="module")
def reference() -> EpisodeResult:
    return run_task(TASK)


def _cache_file(root) -> tuple[os.PathLike, dict]:
    """Run TASK once with a cache in ``root``: its cache file and the file's data."""
    run_tasks([TASK], workers=1, cache_dir=root)
    (path,) = [p for p in root.iterdir() if is_cache_file(p)]
    return path, json.loads(path.read_text())


def _reload(root) -> tuple[EpisodeResult, list[warnings.WarningMessage]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (out,) = run_tasks([TASK], workers=1, cache_dir=root)
    return out, [w for w in caught if issubclass(w.category, RuntimeWarning)]


# --------------------------------------------------------------------- 1. data, never code


@pytest.mark.parametrize("target", ["subprocess:Popen", "os:system"])
def test_a_cache_file_naming_a_callable_is_never_run(tmp_path, reference, target):
    root = tmp_path / "cache"
    path, data = _cache_file(root)
    marker = tmp_path / "pwned"
    fields = ({"args": ["touch", str(marker)]} if target == "subprocess:Popen"
              else {"command": f"touch {marker}"})
    data["result"] = {"__dataclass__": target, "fields": fields}
    path.write_text(json.dumps(data))
    out, warned = _reload(root)
    time.sleep(0.3)  # a process started by the old decode would have touched it by now
    assert not marker.exists(), f"{target} named in a cache file was executed"
    assert isinstance(out, EpisodeResult)
    _same(out, reference)
    assert warned and "running its task again" in str(warned[0].message)
    # the bad file was replaced by the recomputed result: no warning the next time
    again, warned = _reload(root)
    _same(again, reference)
    assert not warned


def test_decode_never_imports_a_module_named_in_the_data():
    name = "this"  # importing it prints the Zen of Python: a visible side effect
    if name in sys.modules:
        pytest.skip("'this' is already imported")
    with pytest.raises(CacheDecodeError, match="not a cached result type"):
        decode({"__dataclass__": f"{name}:s", "fields": {}})
    assert name not in sys.modules


@pytest.mark.parametrize("data", [
    {"__dataclass__": "builtins:dict", "fields": {}},
    {"__dataclass__": "kilo_env.baselines.experiments.sweep:_Cache", "fields": {}},
    {"__dataclass__": ["not", "a", "string"], "fields": {}},
    {"__np__": "O", "v": 1},
    {"__np__": "<M8[s]", "v": 1},
    {"__ndarray__": "O", "shape": [1], "data": [1]},
    {"__ndarray__": "<f8", "shape": [10 ** 12], "data": []},
    {"__ndarray__": "<f8", "shape": [-1], "data": [1.0]},
    {"__ndarray__": "<f8", "shape": [2], "data": [1.0, "x"]},
    {"__float__": "1e400"},
    {"__tuple__": "abc"},
    {"__np__": "<f8", "v": 1.0, "extra": 2},
    {"__unknown__": 1},
    {"__dataclass__": "kilo_env.baselines.experiments.sweep:EpisodeResult",
     "fields": {"final": {}, "rows": [], "no_such_field": 1}},
])
def test_decode_rejects_what_encode_cannot_have_written(data):
    with pytest.raises(CacheDecodeError):
        decode(data)


def test_decode_still_round_trips_every_result_type(reference):
    back = decode(json.loads(json.dumps(encode(reference))))
    _same(back, reference)
    chunk = ex.ConsensusChunk(0, 6, 0.3, 0, 2, 5)
    assert decode(encode(chunk)) == chunk
    assert decode(encode(TASK)) == TASK
    result = chunk.run()
    assert chunk.valid_result(decode(json.loads(json.dumps(encode(result)))))


def _truncated(text: str) -> str:
    return text[: len(text) // 2]


@pytest.mark.parametrize("damage", [
    "not json at all {",
    "",
    "[1, 2, 3]",
    '"a string"',
    '{"task": 1}',
    "truncate",
    "wrong-field",
    "missing-field",
    "wrong-type",
    "wrong-final",
    "binary",
    "deep",
])
def test_a_damaged_cache_file_is_a_miss_and_the_task_runs_again(tmp_path, reference, damage):
    root = tmp_path / "cache"
    path, data = _cache_file(root)
    fields = data["result"]["fields"]
    if damage == "truncate":
        path.write_text(_truncated(path.read_text()))
    elif damage == "binary":
        path.write_bytes(b"\xff\xfe\x00garbage")
    elif damage == "deep":
        path.write_text("[" * 100_000 + "]" * 100_000)
    elif damage in ("wrong-field", "missing-field", "wrong-type", "wrong-final"):
        if damage == "wrong-field":
            fields["rows_typo"] = fields.pop("rows")
        elif damage == "missing-field":
            del fields["final"]
        elif damage == "wrong-type":
            data["result"] = encode(TASK)  # an allowed type, but not a result
        else:
            fields["final"] = {"x": "not a number"}
        path.write_text(json.dumps(data))
    else:
        path.write_text(damage)
    out, warned = _reload(root)
    _same(out, reference)
    assert warned, "a damaged cache file was taken silently"
    assert str(path) in str(warned[0].message)


def test_a_damaged_figure_chunk_is_recomputed(tmp_path):
    chunk = ex.ConsensusChunk(3, 6, 0.4, 0, 3, 6)
    root = tmp_path / "cache"
    (good,) = run_tasks([chunk], workers=1, cache_dir=root, fn=ex.run_study_task)
    (path,) = [p for p in root.iterdir() if is_cache_file(p)]
    data = json.loads(path.read_text())
    data["result"]["ep"]["shape"] = [data["result"]["ep"]["shape"][0] * 3, 1]  # wrong runs
    path.write_text(json.dumps(data))
    with pytest.warns(RuntimeWarning, match="running its task again"):
        (again,) = run_tasks([chunk], workers=1, cache_dir=root, fn=ex.run_study_task)
    for key in good:
        np.testing.assert_array_equal(again[key], good[key])


# --------------------------------------------------------------------- 2. --fresh


def _unrelated(folder) -> dict[str, bytes]:
    folder.mkdir(parents=True, exist_ok=True)
    files = {"notes.json": b'{"mine": true}', "summary.json": b"{}",
             "episode-notes.json": b"{}", "notes-2024.json": b"{}",
             "run-0123456789abcdef01234567.txt": b"x", "README": b"x"}
    for name, data in files.items():
        (folder / name).write_bytes(data)
    (folder / "episode-00001-0123456789abcdef01234567.json").mkdir()  # a folder: kept
    return files


def test_fresh_removes_only_the_cache_files(tmp_path):
    root = tmp_path / "x"
    files = _unrelated(root)
    run_tasks([TASK, EpisodeTask("random", ENV, 11, 1)], workers=1, cache_dir=root)
    cached = sorted(p.name for p in root.iterdir() if is_cache_file(p) and p.is_file())
    assert len(cached) == 2
    (root / f".{cached[0][:-5]}.abc123.tmp.json").write_text("{")  # left by a kill -9
    parser = add_sweep_arguments(argparse.ArgumentParser())
    sweep_options(parser.parse_args(["--cache-dir", str(root), "--fresh"]), tmp_path / "out")
    left = {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}
    assert left == files
    assert (root / "episode-00001-0123456789abcdef01234567.json").is_dir()
    assert clear_cache(root) == 0


def test_cli_evaluate_fresh_keeps_unrelated_files_in_the_cache_folder(tmp_path, capsys):
    x = tmp_path / "X"
    files = _unrelated(x)
    argv = ["evaluate", "--policy", "random", "--robots", "6", "--max-cycles", "5",
            "--episodes", "2", "--workers", "1", "--no-progress", "--out", str(x / "sub"),
            "--cache-dir", str(x)]
    assert main(argv) == 0
    assert main(argv + ["--fresh"]) == 0
    for name, data in files.items():
        assert (x / name).read_bytes() == data, f"--fresh deleted or changed {name}"
    assert (x / "sub" / "summary.json").is_file()
    assert len([p for p in x.iterdir() if is_cache_file(p) and p.is_file()]) == 2


def test_cleanup_after_success_keeps_other_files_in_the_default_cache(tmp_path):
    out = tmp_path / "out"
    cache = out / CACHE_DIR_NAME
    cache.mkdir(parents=True)
    (cache / "keep.json").write_text("{}")
    assert main(["evaluate", "--policy", "random", "--robots", "6", "--max-cycles", "5",
                 "--episodes", "1", "--workers", "1", "--no-progress", "--out",
                 str(out)]) == 0
    assert [p.name for p in cache.iterdir()] == ["keep.json"]


def test_cache_file_names():
    assert is_cache_file("episode-00012-0123456789abcdef01234567.json")
    assert is_cache_file("consensuschunk-0123456789abcdef01234567.json")
    assert is_cache_file(".episode-00012-0123456789abcdef01234567.k2j3_x.tmp.json")
    for other in ("notes.json", "summary.json", "episode-notes.json", "suite_paper.json",
                  "notes-0123456789abcdef01234567.txt", "episode-1-x.json",
                  "Summary-0123456789abcdef01234567.json", "timeseries.csv"):
        assert not is_cache_file(other), other


# --------------------------------------------------------------------- 6. atomic writes


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "summary.json"
    with atomic_write(path) as fh:  # a file kilo-env wrote
        fh.write("old")
    with pytest.raises(RuntimeError), atomic_write(path) as fh:
        fh.write("half of the new")
        raise RuntimeError("killed mid-write")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir() if p.name != RECORD_NAME] == ["summary.json"]


def test_atomic_files_get_the_umask_permissions_and_utf8(tmp_path):
    old = os.umask(0o027)
    try:
        with atomic_write(tmp_path / "a.txt") as fh:
            fh.write("Δ café")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640
    assert (tmp_path / "a.txt").read_bytes() == "Δ café".encode()


def test_atomic_writes_never_replace_a_folder_or_a_pipe(tmp_path):
    folder = tmp_path / "d.json"
    folder.mkdir()
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    for target in (folder, fifo):
        with pytest.raises(OSError), atomic_path(target) as tmp:
            tmp.write_text("x")
    assert folder.is_dir() and stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.json", "pipe.json"]
    with pytest.raises(ValueError, match="not a regular file"):
        check_writable_file(fifo)


def test_writable_checks_create_nothing(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_writable_dir(target) == target
    assert check_writable_file(target / "f.gif") == target / "f.gif"
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    for bad, message in ((tmp_path / "file", "not a folder"),
                         (tmp_path / "file" / "sub", "is a file, not a folder")):
        with pytest.raises(ValueError, match=message):
            check_writable_dir(bad, "--out")
    if os.path.isdir("/proc/self"):
        with pytest.raises(ValueError, match="cannot write"):
            check_writable_dir("/proc/kilo-env-test", "--out")


def test_cache_files_are_written_atomically(tmp_path, reference):
    """A stored result is complete or absent: a kill mid-write leaves only a temporary file,
    which is named like a cache file (so --fresh removes it) and never read back."""
    root = tmp_path / "cache"
    with pytest.raises(KeyboardInterrupt), atomic_write(root / "x.json") as fh:
        fh.write('{"task": ')
        raise KeyboardInterrupt
    assert not (root / "x.json").exists() and list(root.iterdir()) == []
    path, _ = _cache_file(root)
    assert [p for p in root.iterdir()] == [path]
