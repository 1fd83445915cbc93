"""``kilo_env.atomic``: several files written as one unit (issue 19)."""

from __future__ import annotations

import errno

import pytest

from kilo_env.atomic import atomic_path, atomic_unit, atomic_write


def test_a_unit_renames_its_files_only_when_all_are_complete(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "sub" / "b.csv"
    with atomic_unit():
        with atomic_write(a) as fh:
            fh.write("new a")
        assert not a.exists()  # not yet: the unit is not complete
        with atomic_write(b) as fh:
            fh.write("new b")
    assert a.read_text() == "new a" and b.read_text() == "new b"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.json", "b.csv", "sub"]


def test_a_failed_unit_keeps_every_earlier_file_and_names_the_file(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.png"
    a.write_text("old a")
    b.write_text("old b")
    with pytest.raises(OSError) as err, atomic_unit():
        with atomic_write(a) as fh:
            fh.write("new a")
        with atomic_path(b):  # a write that fails with no file named, as a full disk does
            raise OSError(errno.EFBIG, "File too large")
    assert err.value.filename == str(b) and err.value.errno == errno.EFBIG
    assert "nothing was replaced" in " ".join(err.value.__notes__)
    assert a.read_text() == "old a" and b.read_text() == "old b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.png"]


def test_a_symlinked_output_is_replaced_not_written_through(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("not ours")
    link = tmp_path / "out" / "a.json"
    link.parent.mkdir()
    link.symlink_to(victim)
    with atomic_unit(), atomic_write(link) as fh:
        fh.write("ours")
    assert victim.read_text() == "not ours"
    assert not link.is_symlink() and link.read_text() == "ours"


def test_a_unit_inside_a_unit_joins_it(tmp_path):
    a = tmp_path / "a.txt"
    with pytest.raises(RuntimeError), atomic_unit():
        with atomic_unit(), atomic_write(a) as fh:
            fh.write("x")
        raise RuntimeError("later")
    assert not a.exists() and list(tmp_path.iterdir()) == []
