"""All-or-nothing writes: of one file, and of a run's whole output folder.

Files (results, plots, checkpoints) are written to a temporary file beside the target,
flushed to disk, then renamed over it, so a crash mid-write leaves either the old file
or the whole new one (at most a stray ``.<name>.*.tmp``). A run's output folder
(:class:`StagedFolder`) is locked for the run and written as a staging folder beside
it, renamed into place at the end: its files appear together or not at all.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

NAME_MAX = 255  # bytes per path component, where the file system does not say (os.pathconf)
PATH_MAX = 4096  # bytes per path (Linux)
STAGING_EXTRA_LEN = len("." + ".staging-" + "0" * 8)  # what a staging folder's name adds to its target's


class OutputError(ValueError):
    """An output path that cannot be used; the message names the option, the path and why."""


def lock_exclusive(file) -> bool:
    """Take an exclusive, non-blocking ``flock`` on an open file (object or descriptor).

    Returns False when another process holds it. The kernel drops the lock when the file
    is closed or its process dies, ``kill -9`` included, so a stale lock cannot stay behind.
    """
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def check_path(path: str | Path, what: str, extra_name_bytes: int = 0) -> Path:
    """``path`` as a :class:`Path`, or :class:`OutputError` naming ``what`` when no OS call could take it.

    Refused: a NUL character, a path over ``PATH_MAX`` bytes, a component longer than the
    file system's name limit (the last one less ``extra_name_bytes``: room for a suffix
    that the caller adds to it).
    """
    text = os.fspath(path)
    if "\0" in text:
        raise OutputError(f"{what} {text!r}: a path cannot contain a NUL character")
    size = len(os.fsencode(text))
    if size > PATH_MAX - extra_name_bytes:
        raise OutputError(f"{what}: the path is {size} bytes long; at most {PATH_MAX - extra_name_bytes} are allowed")
    parts = Path(text).parts
    name_max = _name_max(Path(text))
    for k, part in enumerate(parts):
        limit = name_max - (extra_name_bytes if k == len(parts) - 1 else 0)
        if len(os.fsencode(part)) > limit:
            raise OutputError(f"{what}: the name {part[:40]!r}... is {len(os.fsencode(part))} bytes long; "
                              f"at most {limit} are allowed")
    return Path(text)


def _name_max(path: Path) -> int:
    """The name limit of the file system of ``path``'s nearest existing ancestor."""
    for folder in [path.absolute(), *path.absolute().parents]:
        try:
            if folder.is_dir():
                return int(os.pathconf(folder, "PC_NAME_MAX"))
        except (OSError, ValueError):
            continue
    return NAME_MAX


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, fsync it, rename it to ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(data: dict, path: str | Path) -> None:
    """Write ``data`` as indented JSON atomically (numpy scalars allowed; NaN and inf are errors)."""
    def write(tmp: str) -> None:
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=2, allow_nan=False, default=_json_default)
            fh.write("\n")

    atomic_write(path, write)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class StagedFolder:
    """One run's output folder, locked for the run and written all at once.

    Opening it checks everything a run's outputs need before the run starts, and raises
    :class:`OutputError` naming what is wrong:

    * the path (:func:`check_path`);
    * an exclusive lock on ``.<name>.lock`` beside ``target``: a second writer is refused,
      by the holder's process id;
    * ``target`` is absent, or a writable folder that holds nothing but ``outputs``
      (files or links of those names), since the whole folder is replaced; and, without
      ``overwrite``, none of them;
    * a staging folder ``.<name>.staging-XXXXXXXX`` beside ``target`` is created, written
      into, and has ``need_bytes`` of free space.

    Write the outputs into :attr:`path`, then :meth:`commit`: the staging folder is
    flushed and renamed to ``target`` (the old folder renamed aside first, then removed),
    so a kill at any moment leaves the old outputs or all the new ones: a kill between the
    two renames leaves the old ones aside, in ``.<name>.old-XXXXXXXX``, and the next
    opening of ``target`` (before its checks) renames them back. Other staging and old
    folders that a killed run left for this target are removed. Use it as a context
    manager: leaving it releases the lock and removes an uncommitted staging folder.

    Args:
        target: the output folder. what: the option that named it, for messages (``--out``).
        outputs: the file names a run writes. overwrite: replace outputs already there.
        need_bytes: free space the outputs need, bytes.
    """

    def __init__(self, target: str | Path, what: str, outputs: Iterable[str], overwrite: bool = False,
                 need_bytes: int = 0):
        self.target = Path(os.path.abspath(check_path(target, what, STAGING_EXTRA_LEN)))
        self.what, self.path = what, None
        self._lock = None
        name, parent = self.target.name, self.target.parent
        if not name:
            raise OutputError(f"{what} {target}: not a folder name")
        self._leftover = re.compile(rf"\.{re.escape(name)}\.(staging|old)-[0-9a-f]{{8}}")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._take_lock(parent / f".{name}.lock")
            self._restore_old()  # under the lock: no run can commit meanwhile
            self._check_target(set(outputs), overwrite)
            self._remove_leftovers()
            self.path = parent / f".{name}.staging-{secrets.token_hex(4)}"
            os.mkdir(self.path)
            self._probe(need_bytes)
        except OSError as err:
            self.close()
            where = f" ({err.filename}: {err.strerror})" if err.filename else f": {err.strerror or err}"
            raise OutputError(f"{what} {target}: cannot write there{where}; choose a folder you can write to") from None
        except OutputError:
            self.close()
            raise

    def _check_target(self, outputs: set[str], overwrite: bool) -> None:
        if not os.path.lexists(self.target):
            return
        if not self.target.is_dir():
            raise OutputError(f"{self.what} {self.target}: cannot create the output folder: a file of that name exists")
        if not os.access(self.target, os.W_OK):
            raise OutputError(f"{self.what} {self.target}: the folder is read-only; choose a folder you can write to")
        entries = sorted(os.listdir(self.target))
        foreign = [f"{e} (a folder)" if e in outputs else e for e in entries
                   if e not in outputs or (self.target / e).is_dir()]
        if foreign:
            raise OutputError(f"{self.what} {self.target} holds {', '.join(foreign[:5])}"
                              f"{', ...' if len(foreign) > 5 else ''}, which a run does not write; a run replaces "
                              f"the whole folder: choose a new or empty folder")
        if entries and not overwrite:
            raise OutputError(f"{self.what} {self.target} already holds {', '.join(entries)}; "
                              f"pass --overwrite to replace them")

    def _take_lock(self, lock_path: Path) -> None:
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC  # a planted link is refused, not followed
        while True:
            fh = os.fdopen(os.open(lock_path, flags, 0o644), "r+b")
            if not lock_exclusive(fh):
                fh.seek(0)
                holder = fh.read(32).strip().decode("ascii", "replace")
                fh.close()
                raise OutputError(f"{self.what} {self.target}: another run (process "
                                  f"{holder if holder.isdigit() else '?'}) is writing "
                                  f"it; wait for it to finish or choose another folder")
            try:
                same = os.lstat(lock_path).st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:  # not a lock file its last holder removed after we opened it
                break
            fh.close()
        fh.truncate(0)
        fh.write(f"{os.getpid()}\n".encode())
        fh.flush()
        self._lock = (fh, lock_path)

    def _restore_old(self) -> None:
        """Where ``target`` is absent, rename the newest old folder a killed commit left
        back to it (its outputs were the target's when the commit began)."""
        if os.path.lexists(self.target):
            return
        parent = self.target.parent
        old = [parent / e for e in os.listdir(parent) if (m := self._leftover.fullmatch(e)) and m.group(1) == "old"]
        if old:
            os.rename(max(old, key=lambda folder: os.lstat(folder).st_mtime_ns), self.target)
            _fsync_dir(parent)

    def _remove_leftovers(self) -> None:
        for entry in os.listdir(self.target.parent):
            if self._leftover.fullmatch(entry):
                _remove(self.target.parent / entry)

    def _probe(self, need_bytes: int) -> None:
        probe = self.path / ".probe"
        with open(probe, "wb") as fh:
            fh.write(b"\0" * 4096)
            fh.flush()
            os.fsync(fh.fileno())
        probe.unlink()
        free = shutil.disk_usage(self.path).free
        if free < need_bytes:
            raise OutputError(f"{self.what} {self.target}: {free / 2**20:.1f} MiB free on its disk, the outputs need "
                              f"about {need_bytes / 2**20:.1f} MiB")

    def commit(self) -> None:
        """Flush the staging folder's files and rename the folder to the target (see the class)."""
        for entry in os.listdir(self.path):
            with open(self.path / entry, "rb") as fh:
                os.fsync(fh.fileno())
        _fsync_dir(self.path)
        old = None
        if os.path.lexists(self.target):
            old = self.target.parent / f".{self.target.name}.old-{secrets.token_hex(4)}"
            os.rename(self.target, old)
        os.rename(self.path, self.target)
        self.path = None
        _fsync_dir(self.target.parent)
        if old is not None:
            _remove(old)

    def close(self) -> None:
        """Remove an uncommitted staging folder and release the lock."""
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = None
        if self._lock is not None:
            fh, lock_path = self._lock
            lock_path.unlink(missing_ok=True)  # while held: a waiting opener sees the change and retries
            fh.close()
            self._lock = None

    def __enter__(self) -> "StagedFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _remove(path: Path) -> None:
    """Remove a file, link or folder tree, as far as permissions allow (a later run retries)."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    except OSError:
        pass


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as err:  # some file systems cannot sync a folder
        if err.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)
