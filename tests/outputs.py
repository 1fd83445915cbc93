"""Helpers of the tests that outputs are written as one unit (issue 19): a command run with a
file-size limit (a write fails part-way, as on a full disk) and a folder's files."""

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
