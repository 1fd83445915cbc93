"""Atomic file writes: results are never left half-written; several files written as one unit
(:func:`atomic_unit`); and checks that an output can be written at all, made before the work
that produces it."""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "atomic_unit", "atomic_write", "check_writable_dir",
           "check_writable_file", "fsync_path"]


def _umask() -> int:
    """The process's umask, read without changing it where the system allows (Linux)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)  # elsewhere: the classic read-by-setting, restored at once
    os.umask(umask)
    return umask


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; flushed to disk and renamed onto ``path``
    only on success (with the usual permissions for a new file), deleted on failure or
    interrupt. A reader sees the old file or the whole new one, never a part. A symlink at
    ``path`` is replaced, never written through. An OSError of the block that names no other
    file names ``path``. Inside :func:`atomic_unit` the rename waits for the unit's end."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _check_replaceable(path)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem[:100]}.",
                                suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    unit = _UNIT.get()
    try:
        try:
            yield tmp
        except OSError as err:
            named = _named(err, tmp, path)
            if named is err:
                raise
            raise named from err
        os.chmod(tmp, 0o666 & ~_umask())
        fsync_path(tmp)
        if unit is None:
            os.replace(tmp, path)
        else:
            unit.append((tmp, path))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _named(err: OSError, tmp: Path, path: Path) -> OSError:
    """``err`` naming ``path`` where it named the temporary file or no file."""
    if err.filename not in (None, str(tmp), tmp):
        return err
    return OSError(err.errno, err.strerror or str(err) or type(err).__name__, str(path))


_UNIT: ContextVar[list[tuple[Path, Path]] | None] = ContextVar("kilo_env_atomic_unit",
                                                                default=None)
"""The ``(temporary, final)`` paths of the :func:`atomic_unit` being written, if any."""


@contextmanager
def atomic_unit() -> Iterator[None]:
    """Every :func:`atomic_path` / :func:`atomic_write` in the block is part of one unit: each
    file goes to its temporary sibling, and all are renamed into place (in the order they
    were completed) only when the whole block succeeded. On any error or interrupt every
    temporary file is deleted and the earlier files are all as they were; an OSError names
    the file. A unit inside a unit joins the outer one."""
    if _UNIT.get() is not None:
        yield
        return
    pending: list[tuple[Path, Path]] = []
    token = _UNIT.set(pending)
    try:
        yield
        for _, path in pending:  # checked again before any rename: nothing half-replaced
            _check_replaceable(path)
    except BaseException as err:
        for tmp, _ in pending:
            tmp.unlink(missing_ok=True)
        if isinstance(err, OSError):
            err.add_note("nothing was replaced: the earlier files are as they were")
        raise
    finally:
        _UNIT.reset(token)
    done = 0
    try:
        for tmp, path in pending:
            os.replace(tmp, path)
            done += 1
    except BaseException:
        for tmp, _ in pending[done:]:
            tmp.unlink(missing_ok=True)
        raise
    for folder in dict.fromkeys(path.parent for _, path in pending):
        fsync_path(folder)


def _check_replaceable(path: Path) -> None:
    """Only a regular file (or nothing) is ever replaced: never a folder, and never a device,
    pipe or socket (``--out /dev/null`` run as root would otherwise replace the device)."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "Is a folder, not a file", str(path))
    if os.path.lexists(path) and not path.is_symlink() and not path.is_file():
        raise OSError(errno.EINVAL, "Not a regular file (a device, pipe or socket)", str(path))


def fsync_path(path: Path) -> None:
    """A file's data (or a folder's entries: the renames in it) on disk where the system
    allows it, so that a crash cannot leave an empty file under the final name."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # file systems without fsync
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[Any]:
    """An open file on a temporary path beside ``path``, renamed into place on success (text
    modes default to UTF-8)."""
    if "b" not in mode:
        kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(".")


def _probe_dir(folder: Path, what: str, path: Path) -> None:
    """Create (and remove) a temporary folder in ``folder``: the only reliable test (root
    ignores permission bits, read-only mounts ignore them too)."""
    try:
        probe = tempfile.mkdtemp(dir=folder, prefix=".kilo-env-write-check.")
    except OSError as err:
        raise ValueError(f"{what} {path}: cannot write in {folder} "
                         f"({err.strerror or err})") from None
    os.rmdir(probe)


def check_writable_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a folder this process can write files in,
    without creating it; ValueError naming ``what`` and ``path`` otherwise. Returns ``path``.
    Made before a command's work, so a bad output folder fails in a second, not after hours."""
    return _check_dir(Path(path), what, Path(path))


def _check_dir(path: Path, what: str, shown: Path) -> Path:
    """:func:`check_writable_dir` of ``path``; errors name ``shown`` (the flag's value)."""
    if str(path).strip() == "":
        raise ValueError(f"{what} must not be empty")
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise ValueError(f"{what} {shown} exists and is not a folder" if existing == shown
                         else f"{what} {shown}: {existing} is a file, not a folder")
    _probe_dir(existing, what, shown)
    return path


def check_writable_file(path: str | os.PathLike, what: str = "--out") -> Path:
    """Check that the file ``path`` can be written (created or replaced) by this process,
    without creating it; ValueError naming ``what`` and ``path`` otherwise. Returns ``path``."""
    path = Path(path)
    if str(path).strip() == "" or path.name in ("", ".", ".."):
        raise ValueError(f"{what} must name a file, got {str(path)!r}")
    if path.is_dir():
        raise ValueError(f"{what} {path} is a folder, not a file")
    if os.path.lexists(path) and not path.is_symlink() and not path.is_file():
        raise ValueError(f"{what} {path} is not a regular file (a device, pipe or socket is "
                         "never replaced)")
    _check_dir(path.parent, what, path)
    return path
