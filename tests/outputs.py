"""Helpers of the tests that outputs are written as one unit (issue 19): a command run with a
file-size limit (a write fails part-way, as on a full disk), a folder's files, and the check
that a command refuses files kilo-env did not write."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path


def main_with_file_size_limit(argv: list[str], limit: int) -> subprocess.CompletedProcess:
    """``kilo_env.cli.main(argv)`` in a child process that cannot write past ``limit`` bytes
    of any file (RLIMIT_FSIZE: the write fails with EFBIG)."""
    code = textwrap.dedent(f"""
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({int(limit)}, resource.RLIM_INFINITY))
        from kilo_env.cli import main
        main({list(map(str, argv))!r})
        """)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=900)


def tree(folder: Path) -> dict[str, bytes | tuple[str, str]]:
    """Every file under ``folder``: relative path -> bytes (a symlink -> its target)."""
    out: dict[str, bytes | tuple[str, str]] = {}
    for path in sorted(Path(folder).rglob("*")):
        rel = str(path.relative_to(folder))
        if path.is_symlink():
            out[rel] = ("symlink", str(path.readlink()))
        elif path.is_file():
            out[rel] = path.read_bytes()
    return out


VICTIM_TEXT = "not written by kilo-env"


def plant_symlink(out: Path, name: str) -> Path:
    """``out/name`` made a symlink to a file beside ``out`` (returned), holding
    :data:`VICTIM_TEXT`: a command that writes ``name`` must replace the link, not the file."""
    victim = out.parent / f"victim{Path(name).suffix}"
    victim.write_text(VICTIM_TEXT)
    (out / name).symlink_to(victim)
    return victim


def not_written_through(out: Path, name: str, victim: Path) -> bool:
    """True when ``out/name`` is a regular file now and ``victim`` still holds its text."""
    return victim.read_text() == VICTIM_TEXT and not (out / name).is_symlink()


def exit_code(main, argv: list[str]) -> int:
    """``main(argv)``'s exit code (0, or the code of its SystemExit)."""
    try:
        return main(argv)
    except SystemExit as err:
        return err.code


def refuses_foreign_files(main, argv: list[str], out: Path, name: str, capsys) -> None:
    """``main(argv)`` writes ``out/name``: with a symlink there it refuses before any work
    (exit 2, one line naming the file and ``--force``; the link and its target untouched);
    with ``--force`` it replaces the link, never writing through it; a file it wrote and a
    user then edited is refused again and kept, until ``--force``."""
    victim = plant_symlink(out, name)
    capsys.readouterr()
    assert exit_code(main, argv) == 2
    err = capsys.readouterr().err
    assert str(out / name) in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert (out / name).is_symlink() and victim.read_text() == VICTIM_TEXT
    assert exit_code(main, [*argv, "--force"]) == 0
    assert not_written_through(out, name, victim)
    (out / name).write_text("edited by the user")
    assert exit_code(main, argv) == 2
    assert "changed since" in capsys.readouterr().err
    assert (out / name).read_text() == "edited by the user"
    assert exit_code(main, [*argv, "--force"]) == 0
    assert exit_code(main, argv) == 0  # its own files: replaced without --force
