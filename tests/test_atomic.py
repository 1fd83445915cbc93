"""``kilo_env.atomic``: several files written as one unit, never over a file kilo-env did not
write, never through a symlink (issue 19)."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys

import pytest

from kilo_env.atomic import (
    RECORD_NAME,
    allow_overwrite,
    atomic_path,
    atomic_unit,
    atomic_write,
    check_writable_dir,
    check_writable_file,
    recover_units,
    written_by_kilo_env,
)


def names(folder):
    return sorted(p.name for p in folder.rglob("*") if p.name != RECORD_NAME)


def write(path, text):
    with atomic_write(path) as fh:
        fh.write(text)


def test_a_unit_renames_its_files_only_when_all_are_complete(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "sub" / "b.csv"
    with atomic_unit():
        with atomic_write(a) as fh:
            fh.write("new a")
        assert not a.exists()  # not yet: the unit is not complete
        with atomic_write(b) as fh:
            fh.write("new b")
    assert a.read_text() == "new a" and b.read_text() == "new b"
    assert names(tmp_path) == ["a.json", "b.csv", "sub"]
    assert written_by_kilo_env(a) and written_by_kilo_env(b)


def test_a_failed_unit_keeps_every_earlier_file_and_names_the_file(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.png"
    write(a, "old a")
    write(b, "old b")
    with pytest.raises(OSError) as err, atomic_unit():
        with atomic_write(a) as fh:
            fh.write("new a")
        with atomic_path(b):  # a write that fails with no file named, as a full disk does
            raise OSError(errno.EFBIG, "File too large")
    assert err.value.filename == str(b) and err.value.errno == errno.EFBIG
    assert "nothing was replaced" in " ".join(err.value.__notes__)
    assert a.read_text() == "old a" and b.read_text() == "old b"
    assert names(tmp_path) == ["a.json", "b.png"]
    assert written_by_kilo_env(a) and written_by_kilo_env(b)  # the record still holds


def test_a_file_kilo_env_did_not_write_is_refused_and_kept(tmp_path):
    ours, theirs = tmp_path / "a.json", tmp_path / "b.csv"
    write(ours, "old a")
    theirs.write_text("the user's")
    with pytest.raises(FileExistsError) as err, atomic_unit():
        write(ours, "new a")
        write(theirs, "new b")
    assert err.value.filename == str(theirs) and "--force" in err.value.strerror
    assert ours.read_text() == "old a" and theirs.read_text() == "the user's"
    with allow_overwrite(), atomic_unit():  # --force
        write(ours, "new a")
        write(theirs, "new b")
    assert ours.read_text() == "new a" and theirs.read_text() == "new b"
    assert written_by_kilo_env(theirs)  # ours from now on


def test_a_file_changed_since_kilo_env_wrote_it_is_refused(tmp_path):
    path = tmp_path / "summary.json"
    write(path, "v1")
    write(path, "v2")  # its own file: replaced
    path.write_text("edited by hand")
    assert not written_by_kilo_env(path)
    with pytest.raises(FileExistsError, match="changed since"):
        write(path, "v3")
    assert path.read_text() == "edited by hand"
    with pytest.raises(ValueError, match=r"--out: .*summary.json exists and kilo-env did not"):
        check_writable_dir(tmp_path, "--out", names=("summary.json", "absent.csv"))
    with pytest.raises(ValueError, match="summary.json exists"):
        check_writable_file(path, "--json")


def test_a_forged_or_broken_record_lists_nothing(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("the user's")
    (tmp_path / RECORD_NAME).write_text("{not json")
    assert not written_by_kilo_env(path)
    (tmp_path / RECORD_NAME).write_text(json.dumps({"format": "other", "files": {
        "a.json": "0" * 64}}))
    assert not written_by_kilo_env(path)
    with pytest.raises(FileExistsError):
        write(path, "x")
    assert path.read_text() == "the user's"


def test_a_symlinked_output_is_refused_and_forced_replaced_not_written_through(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("not ours")
    link = tmp_path / "out" / "a.json"
    link.parent.mkdir()
    link.symlink_to(victim)
    with pytest.raises(FileExistsError, match="is a symlink"), atomic_unit():
        write(link, "ours")
    assert link.is_symlink() and victim.read_text() == "not ours"
    with allow_overwrite(), atomic_unit():
        write(link, "ours")
    assert victim.read_text() == "not ours"
    assert not link.is_symlink() and link.read_text() == "ours"


def test_a_symlinked_folder_is_never_written_in(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "out"
    link.symlink_to(real, target_is_directory=True)
    with pytest.raises(ValueError, match="is a symlink: kilo-env never writes through one"):
        check_writable_dir(link)
    with pytest.raises(ValueError, match="its folder is a symlink"):
        check_writable_file(link / "a.json")
    with allow_overwrite(), pytest.raises(OSError, match="never writes through"):
        write(link / "a.json", "x")  # not even with --force
    assert list(real.iterdir()) == []


def test_the_record_keeps_entries_of_two_writers_and_drops_removed_files(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    code = ("import sys; from kilo_env.atomic import atomic_write\n"
            "for k in range(20):\n"
            "    with atomic_write(sys.argv[1] + str(k)) as fh: fh.write(str(k))\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(p)]) for p in (a, b)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    write(c, "c")
    for p in (a, b):
        for k in range(20):
            assert written_by_kilo_env(f"{p}{k}")
    (tmp_path / "a0").unlink()
    write(c, "c2")
    files = json.loads((tmp_path / RECORD_NAME).read_text())["files"]
    assert "a0" not in files and "a1" in files and "c" in files


def test_an_unguarded_write_neither_checks_nor_records(tmp_path):
    path = tmp_path / "entry.npz"
    path.write_text("a cache's stale entry")
    with atomic_write(path, guard=False) as fh:
        fh.write("fresh")
    assert path.read_text() == "fresh" and not (tmp_path / RECORD_NAME).exists()


def test_a_unit_inside_a_unit_joins_it(tmp_path):
    a = tmp_path / "a.txt"
    with pytest.raises(RuntimeError), atomic_unit():
        with atomic_unit(), atomic_write(a) as fh:
            fh.write("x")
        raise RuntimeError("later")
    assert not a.exists() and list(tmp_path.iterdir()) == []


KILLED_MID_RENAMES = """
import os, signal, sys
from pathlib import Path
import kilo_env.atomic as atomic
from kilo_env.atomic import atomic_unit, atomic_write
out = Path(sys.argv[1])
real, calls = os.replace, []
def replace(src, dst):
    if str(dst).endswith((".json", ".csv", ".png")) and Path(dst).parent in (out, out / "sub"):
        calls.append(dst)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGKILL)  # between the unit's first and second rename
    return real(src, dst)
atomic.os.replace = replace
with atomic_unit():
    for name in ("a.json", "b.csv", "sub/c.png"):
        with atomic_write(out / name) as fh:
            fh.write("new " + name)
"""


def test_a_writer_killed_between_renames_is_finished_by_the_next_command(tmp_path):
    out = tmp_path / "out"
    with atomic_unit():
        for name in ("a.json", "b.csv", "sub/c.png"):
            write(out / name, "old " + name)
    proc = subprocess.run([sys.executable, "-c", KILLED_MID_RENAMES, str(out)])
    assert proc.returncode == -9
    assert (out / "a.json").read_text() == "new a.json"  # renamed before the kill
    assert (out / "b.csv").read_text() == "old b.csv"  # not yet: a mix, for now
    journals = sorted(p.name for p in out.rglob(".kilo-env-unit.*.json"))
    assert len(journals) == 2  # out/ and out/sub/
    check_writable_dir(out)  # what every command does before its work
    assert [(out / n).read_text() for n in ("a.json", "b.csv", "sub/c.png")] == [
        "new a.json", "new b.csv", "new sub/c.png"]
    assert not list(out.rglob(".kilo-env-unit.*")) and not list(out.rglob("*.tmp*"))
    assert all(written_by_kilo_env(out / n) for n in ("a.json", "b.csv", "sub/c.png"))


def test_a_planted_journal_never_moves_a_file_out_of_its_folder(tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("keep")
    (elsewhere / ".evil.x.tmp.txt").write_text("evil")
    (out / ".plain.txt").write_text("not a temporary name")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    journal = {"format": "kilo-env-unit", "pid": dead.pid, "host": os.uname().nodename,
               "renames": [[str(elsewhere / ".evil.x.tmp.txt"), str(elsewhere / "keep.txt"),
                            None],
                           [str(out / ".plain.txt"), str(out / "a.txt"), None]]}
    (out / ".kilo-env-unit.planted.json").write_text(json.dumps(journal))
    assert recover_units(out) == 0
    assert (elsewhere / "keep.txt").read_text() == "keep" and not (out / "a.txt").exists()
    assert not (out / ".kilo-env-unit.planted.json").exists()
