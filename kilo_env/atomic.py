"""Atomic file writes: results are never left half-written; several files written as one unit
(:func:`atomic_unit`); never a file kilo-env did not write replaced (:func:`written_by_kilo_env`,
unless ``--force``: :func:`allow_overwrite`); and checks that an output can be written at all,
made before the work that produces it.

Every folder that kilo-env writes a result in holds a record, :data:`RECORD_NAME` (JSON: each
file's name and SHA-256 as written). An existing file is replaced only when the record lists
it with its present content: a file a user put there, or changed since, is refused with an
error that names it, and the earlier files stay as they were. A folder or file path that is a
symlink is never written through."""

from __future__ import annotations

import argparse
import errno
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

__all__ = ["FORCE_HELP", "OVERWRITE_ENV", "RECORD_NAME", "add_force_argument", "allow_overwrite",
           "apply_force", "atomic_path", "atomic_unit", "atomic_write", "check_writable_dir",
           "check_writable_file", "fsync_path", "overwrite_enabled", "pid_alive",
           "recover_units", "adopt", "unguarded", "written_by_kilo_env"]

RECORD_NAME = ".kilo-env-files.json"
"""The record of the files kilo-env wrote in a folder (module docstring)."""
RECORD_FORMAT = "kilo-env-files"
RECORD_MAX_BYTES = 16 * 2**20
"""A larger record is not read (treated as listing nothing)."""
OVERWRITE_ENV = "KILO_ENV_OVERWRITE"
"""``1``: files kilo-env did not write may be replaced (``--force``); worker processes inherit
it."""
FORCE_HELP = ("also replace output files that kilo-env did not write, or that were changed "
              "since it wrote them (by default such a file is refused, named in the error, "
              "and left as it was)")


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
def atomic_path(path: str | os.PathLike, guard: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; flushed to disk and renamed onto ``path``
    only on success (with the usual permissions for a new file), deleted on failure or
    interrupt. A reader sees the old file or the whole new one, never a part. An existing
    ``path`` that kilo-env did not write is refused (:func:`written_by_kilo_env`; a symlink
    counts as not written; ``--force`` replaces it, never writing through a link), checked
    before the block runs and again before the rename; a folder that is a symlink is never
    written in. The file is entered in the folder's record. ``guard=False``: neither checked
    nor recorded (a cache's own entries). An OSError of the block that names no other
    file names ``path``. Inside :func:`atomic_unit` the rename waits for the unit's end."""
    path = Path(path)
    guard = guard and not _UNGUARDED.get()
    _check_parent(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _check_replaceable(path, guard)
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
        digest = _sha256(tmp) if guard else None
        if unit is None:
            _check_replaceable(path, guard)
            os.replace(tmp, path)
            _record({path: digest})
        else:
            unit.append((tmp, path, digest))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _named(err: OSError, tmp: Path, path: Path) -> OSError:
    """``err`` naming ``path`` where it named the temporary file or no file."""
    if err.filename not in (None, str(tmp), tmp):
        return err
    return OSError(err.errno, err.strerror or str(err) or type(err).__name__, str(path))


_Pending = tuple[Path, Path, "str | None"]
_UNIT: ContextVar[list[_Pending] | None] = ContextVar("kilo_env_atomic_unit", default=None)
"""The ``(temporary, final, SHA-256 or None if unguarded)`` of the :func:`atomic_unit` being
written, if any."""


@contextmanager
def atomic_unit() -> Iterator[None]:
    """Every :func:`atomic_path` / :func:`atomic_write` in the block is part of one unit: each
    file goes to its temporary sibling, and all are renamed into place (in the order they
    were completed) only when the whole block succeeded. On any error or interrupt every
    temporary file is deleted and the earlier files are all as they were; an OSError names
    the file. A unit inside a unit joins the outer one.

    The renames themselves are journaled: before the first, every folder of the unit gets a
    journal (:data:`JOURNAL_PREFIX`) listing them all; it is removed after the last. A process
    killed between the two leaves the journal and the unrenamed temporary files; the next
    unit or :func:`check_writable_dir` in that folder finishes those renames
    (:func:`recover_units`), so a reader never keeps a mix of old and new files."""
    if _UNIT.get() is not None:
        yield
        return
    pending: list[_Pending] = []
    token = _UNIT.set(pending)
    try:
        yield
        for _, path, digest in pending:  # checked again before any rename: nothing half-replaced
            _check_replaceable(path, digest is not None)
    except BaseException as err:
        for tmp, _, _ in pending:
            tmp.unlink(missing_ok=True)
        if isinstance(err, OSError):
            err.add_note("nothing was replaced: the earlier files are as they were")
        raise
    finally:
        _UNIT.reset(token)
    folders = list(dict.fromkeys(path.parent for _, path, _ in pending))
    journals = _write_journals(folders, pending) if len(pending) > 1 else []
    done = 0
    try:
        for tmp, path, _ in pending:
            os.replace(tmp, path)
            done += 1
    except BaseException:
        for tmp, _, _ in pending[done:]:
            tmp.unlink(missing_ok=True)
        raise
    finally:
        _record({path: digest for _, path, digest in pending[:done]})
        for folder in folders:
            fsync_path(folder)
        for journal in journals:
            journal.unlink(missing_ok=True)


JOURNAL_PREFIX = ".kilo-env-unit."
JOURNAL_FORMAT = "kilo-env-unit"


def _write_journals(folders: list[Path], pending: list[_Pending]) -> list[Path]:
    """One journal per folder of the unit, each listing every rename, on disk before any."""
    for folder in folders:
        recover_units(folder)
    text = json.dumps({"format": JOURNAL_FORMAT, "pid": os.getpid(), "host": _host(),
                       "renames": [[str(tmp.absolute()), str(path.absolute()), digest]
                                   for tmp, path, digest in pending]})
    journals: list[Path] = []
    try:
        for folder in folders:
            _synced_file(folder, JOURNAL_PREFIX, ".json", text, journals)
            fsync_path(folder)
    except BaseException:
        for journal in journals:
            journal.unlink(missing_ok=True)
        for tmp, _, _ in pending:
            tmp.unlink(missing_ok=True)
        raise
    return journals


def recover_units(folder: str | os.PathLike) -> int:
    """Finish the renames of every unit whose writer died mid-way (its journal in ``folder``,
    its process gone): each listed temporary file still there (a temporary name of
    :func:`atomic_path`, beside its target, both under ``folder``: a journal never moves a
    file elsewhere) is renamed into place and entered in the record, then the unit's journals
    are removed. Returns the files renamed."""
    folder = Path(folder)
    root = folder.resolve()
    try:
        entries = [p for p in folder.iterdir() if p.name.startswith(JOURNAL_PREFIX)
                   and p.suffix == ".json" and p.is_file() and not p.is_symlink()]
    except OSError:
        return 0
    host = _host()
    renamed = 0
    for journal in entries:
        try:
            data = json.loads(journal.read_text(encoding="utf-8"))
            pid, renames = int(data["pid"]), data["renames"]
            ok = data.get("format") == JOURNAL_FORMAT and isinstance(renames, list)
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not ok or data.get("host") != host or pid_alive(pid):
            continue  # another machine's, or a writer still renaming
        done: dict[Path, str | None] = {}
        for item in renames:
            try:
                tmp, path, digest = Path(item[0]), Path(item[1]), item[2]
            except (IndexError, TypeError):
                continue
            if not isinstance(digest, str):
                digest = None
            if not (tmp.parent == path.parent and path.parent.resolve().is_relative_to(root)):
                continue
            if tmp.name.startswith(".") and ".tmp" in tmp.name and tmp.is_file() and (
                    not tmp.is_symlink()):
                os.replace(tmp, path)
                done[path] = digest
                renamed += 1
            elif digest is not None and path.is_file() and _sha256(path) == digest:
                done[path] = digest  # renamed before the writer died, not yet recorded
        _record(done)
        raw = journal.read_bytes()  # the unit's journals in its other folders hold the same
        for other in {Path(item[1]).parent for item in renames if len(item) > 1}:
            for j in other.glob(f"{JOURNAL_PREFIX}*.json"):
                if j != journal and j.read_bytes() == raw:
                    j.unlink(missing_ok=True)
        journal.unlink(missing_ok=True)
    return renamed


def _host() -> str:
    """This machine's name, as journals record their writer's."""
    return os.uname().nodename if hasattr(os, "uname") else ""


def _synced_file(folder: Path, prefix: str, suffix: str, text: str, made: list[Path]) -> Path:
    """A new file in ``folder`` holding ``text``, flushed to disk; its path is appended to
    ``made`` as soon as it exists (so a failed write can still be removed)."""
    fd, name = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)
    made.append(Path(name))
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(name)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (or cannot be told apart from one that does; this process
    counts as running)."""
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _check_replaceable(path: Path, guard: bool = True) -> None:
    """Only a regular file (or nothing) is ever replaced: never a folder, and never a device,
    pipe or socket (``--out /dev/null`` run as root would otherwise replace the device); with
    ``guard``, only a file kilo-env wrote (:func:`written_by_kilo_env`) unless
    :func:`overwrite_enabled`."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "Is a folder, not a file", str(path))
    if os.path.lexists(path) and not path.is_symlink() and not path.is_file():
        raise OSError(errno.EINVAL, "Not a regular file (a device, pipe or socket)", str(path))
    reason = _foreign(path) if guard else None
    if reason is not None:
        raise FileExistsError(errno.EEXIST, reason, str(path))


def _foreign(path: Path) -> str | None:
    """Why ``path`` may not be replaced (it is there, kilo-env did not write it as it is, and
    ``--force`` is off), or None."""
    if not os.path.lexists(path) or overwrite_enabled() or written_by_kilo_env(path):
        return None
    return (f"{'is a symlink' if path.is_symlink() else 'exists'} and kilo-env did not write "
            "it (or it was changed since): choose another output, or pass --force to replace "
            "it")


def _symlinked_parent(path: Path) -> bool:
    """Whether the folder ``path`` is in (not ``.``) is itself a symlink."""
    return str(path.parent) not in ("", ".") and path.parent.is_symlink()


def _check_parent(path: Path) -> None:
    """A file is never written in a folder reached through a symlink (the folder itself)."""
    if _symlinked_parent(path):
        raise OSError(errno.ELOOP, "the folder is a symlink: kilo-env never writes through "
                      f"one; give the folder itself ({path.parent.resolve()})", str(path.parent))


# ---------------------------------------------------------------------- the record
_UNGUARDED: ContextVar[bool] = ContextVar("kilo_env_unguarded", default=False)


@contextmanager
def unguarded() -> Iterator[None]:
    """Every write in the block as ``guard=False``: a folder a command keeps as its own
    internals (a run's checkpoints, a cache), where it replaces what it finds."""
    token = _UNGUARDED.set(True)
    try:
        yield
    finally:
        _UNGUARDED.reset(token)


def overwrite_enabled() -> bool:
    """Whether files kilo-env did not write may be replaced (:data:`OVERWRITE_ENV`)."""
    return os.environ.get(OVERWRITE_ENV) == "1"


@contextmanager
def allow_overwrite(allowed: bool = True) -> Iterator[None]:
    """Within the block, files kilo-env did not write may be replaced (``--force``)."""
    before = os.environ.get(OVERWRITE_ENV)
    os.environ[OVERWRITE_ENV] = "1" if allowed else "0"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(OVERWRITE_ENV, None)
        else:
            os.environ[OVERWRITE_ENV] = before


def add_force_argument(parser: argparse.ArgumentParser, help: str = FORCE_HELP) -> None:
    """Add ``--force`` (:data:`FORCE_HELP`) to ``parser``, once."""
    if "--force" not in parser._option_string_actions:
        parser.add_argument("--force", action="store_true", help=help)


@contextmanager
def apply_force(args: argparse.Namespace) -> Iterator[None]:
    """Within the block, :data:`OVERWRITE_ENV` is set for this process and its workers if
    ``--force`` was given (:func:`allow_overwrite`)."""
    if getattr(args, "force", False):
        with allow_overwrite():
            yield
    else:
        yield


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_record(folder: Path) -> dict[str, str]:
    """The record of ``folder``: file name -> SHA-256; empty when missing or not a valid
    record (then nothing there counts as written by kilo-env)."""
    rec = folder / RECORD_NAME
    try:
        if rec.is_symlink() or not rec.is_file() or rec.stat().st_size > RECORD_MAX_BYTES:
            return {}
        data = json.loads(rec.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    files = data.get("files") if isinstance(data, dict) else None
    if data.get("format") != RECORD_FORMAT or not isinstance(files, dict):
        return {}
    return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str)}


def adopt(paths: list[Path]) -> None:
    """Enter the existing regular files of ``paths`` in their folders' records as they are
    now: a command that continues its own earlier output (``train --resume`` of a run from
    before the record existed) takes it as written by kilo-env."""
    _record({Path(p): _sha256(Path(p)) for p in paths
             if Path(p).is_file() and not Path(p).is_symlink()})


def written_by_kilo_env(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a regular file (not a symlink) that its folder's record lists with
    its present content."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    digest = _read_record(path.parent).get(path.name)
    try:
        return digest is not None and digest == _sha256(path)
    except OSError:
        return False


def _record(written: dict[Path, str | None]) -> None:
    """Enter the guarded files of ``written`` (path -> SHA-256, None: unguarded) in their
    folders' records; entries of files no longer there are dropped. A record that cannot be
    written leaves those files unlisted (a later run refuses them: the safe side)."""
    by_folder: dict[Path, dict[str, str]] = {}
    for path, digest in written.items():
        if digest is not None:
            by_folder.setdefault(path.parent, {})[path.name] = digest
    for folder, entries in by_folder.items():
        try:
            _update_record(folder, entries)
        except OSError:
            pass


def _update_record(folder: Path, entries: dict[str, str]) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)  # two commands in one folder: no lost entries
        except (ImportError, OSError):
            pass
        files = {name: digest for name, digest in _read_record(folder).items()
                 if name not in entries and os.path.lexists(folder / name)}
        files.update(entries)
        text = json.dumps({"format": RECORD_FORMAT, "version": 1,
                           "files": dict(sorted(files.items()))}, indent=1) + "\n"
        rec = folder / RECORD_NAME
        made: list[Path] = []
        try:
            tmp = _synced_file(folder, ".kilo-env-files.", ".tmp", text, made)
            os.chmod(tmp, 0o666 & ~_umask())
            if rec.is_symlink():
                rec.unlink()
            os.replace(tmp, rec)
        except BaseException:
            for leftover in made:
                leftover.unlink(missing_ok=True)
            raise
    finally:
        os.close(fd)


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
def atomic_write(path: str | os.PathLike, mode: str = "w", guard: bool = True,
                 **kwargs: Any) -> Iterator[Any]:
    """An open file on a temporary path beside ``path``, renamed into place on success (text
    modes default to UTF-8); ``guard``: as for :func:`atomic_path`."""
    if "b" not in mode:
        kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path, guard) as tmp, open(tmp, mode, **kwargs) as fh:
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


def check_writable_dir(path: str | os.PathLike, what: str = "--out",
                       names: tuple[str, ...] | list[str] = ()) -> Path:
    """Check that ``path`` is, or can be made, a folder this process can write files in,
    without creating it, and is not a symlink; and that none of the files ``names`` (relative
    to it) that the command will write exists unless kilo-env wrote it (or ``--force``).
    ValueError naming ``what`` and ``path`` otherwise. Returns ``path``. Made before a
    command's work, so a bad output folder fails in a second, not after hours."""
    path = Path(path)
    if path.is_symlink():
        raise ValueError(f"{what} {path} is a symlink: kilo-env never writes through one; "
                         f"give the folder itself ({path.resolve()})")
    _check_dir(path, what, path)
    if path.is_dir():
        recover_units(path)
    for name in names:
        _check_not_foreign(path / name, what)
    return path


def _check_not_foreign(path: Path, what: str) -> None:
    reason = _foreign(path)
    if reason is not None:
        raise ValueError(f"{what}: {path} {reason}")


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
    if _symlinked_parent(path):
        raise ValueError(f"{what} {path}: its folder is a symlink: kilo-env never writes "
                         f"through one; give the folder itself ({path.parent.resolve()})")
    _check_not_foreign(path, what)
    return path
