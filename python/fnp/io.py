"""Atomic file writes: a reader sees the old file or the new one, never a torn one.

The bytes go to a temporary file in the target's folder, are flushed and
fsynced, and replace the target with one ``os.replace``. A crash (``kill -9``,
a full disk) therefore leaves the old file intact. Details that matter:

* a symlink target is written *through* (its destination is replaced, the link
  stays), as ``open(path, "w")`` would;
* the new file keeps the mode of the file it replaces (a new file gets the
  default mode of ``open``, i.e. 0666 minus the umask), not mkstemp's 0600;
* temporaries are named ``.<name>.<pid>.fnp-tmp``; those left by a killed
  process (whose pid no longer runs) are removed on the next write of the same
  target, so repeated crashes do not fill the disk.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text"]

_SUFFIX = ".fnp-tmp"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# folder -> {target name: its stale temporaries}, listed once per process and folder:
# listing the folder on every write would make writing n result files O(n^2). A
# temporary is stale when the process named in it is gone; a process that dies
# after the listing leaves its temporaries for the next run to remove.
_STALE: dict[Path, dict[str, list[Path]]] = {}


def _list_stale(folder: Path) -> dict[str, list[Path]]:
    found: dict[str, list[Path]] = {}
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return found
    for e in entries:
        name = e.name
        if not (name.startswith(".") and name.endswith(_SUFFIX)):
            continue
        target, _, pid = name[1 : -len(_SUFFIX)].rpartition(".")
        if target and pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            found.setdefault(target, []).append(folder / name)
    return found


def _clean_stale(target: Path) -> None:
    folder = target.parent
    if folder not in _STALE:
        _STALE[folder] = _list_stale(folder)
    for p in _STALE[folder].pop(target.name, []):
        with contextlib.suppress(OSError):
            p.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path written (symlinks resolved).

    Raises OSError (e.g. ENOSPC, EACCES, IsADirectoryError) with the target named; the
    old contents of ``path`` are then unchanged and no temporary file is left behind.
    """
    target = Path(path)
    if target.is_symlink():
        target = target.resolve()
    if target.is_dir():
        raise IsADirectoryError(f"{target}: is a directory, cannot write a file there")
    _clean_stale(target)
    try:
        mode = stat.S_IMODE(target.stat().st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    tmp = target.with_name(f".{target.name}.{os.getpid()}{_SUFFIX}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fchmod(fd, mode)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return atomic_write_bytes(path, text.encode(encoding))
