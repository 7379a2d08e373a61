"""Output locks: one fnp run at a time writes an output (a folder or a file).

Every command that writes an output (``fnp seek``, ``detect``, ``export``, ``relabel``,
``train``, ``infos``, ``predict``) holds `output_lock` on it while it runs. A second run
on the same output is refused with `OutputLocked`, one line naming the holder: its pid,
host, command line and start time. Two runs with different settings on one ``--out``
therefore cannot mix their files, and a resume never sees another writer's half-made
results.

The lock of ``DIR/NAME`` (after resolving symlinks, so two spellings of one folder share
it) is the file ``DIR/.NAME.fnp-lock`` *beside* the output: the output itself may not
exist yet (``fnp train`` refuses an existing run folder), and a lock inside a result folder
would be one more file in it. Only where ``DIR`` cannot be written (no permission, a
read-only mount) and the output is an existing folder that can, the lock is
``DIR/NAME/.fnp.fnp-lock`` inside it. The file holds the holder as JSON; the lock proper is an
exclusive ``flock`` on it, which the kernel drops when the holder dies, so a ``kill -9``
leaves no lock that blocks anyone: the next run finds the file unlocked, takes it over and
says whose it was (``note``). The holder removes the file when it is done.

Where ``flock`` is not supported (some network or FUSE file systems) the file is created
exclusively (``O_EXCL``) instead, and a lock whose pid no longer runs on this host is taken
over; a lock from another host is then refused until its file is removed by hand, since
its process cannot be checked from here.

Threads and forks: a second `output_lock` of the same output in the same process is
refused like any other (``flock`` locks of two ``open`` calls conflict). A forked child
(``multiprocessing``, DataLoader workers) closes its inherited copy of the lock file at the
fork, so it neither keeps the lock alive after its parent dies nor releases it when it
exits; an exec'd program never gets it (``O_CLOEXEC``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fnp.io import _pid_alive

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: the O_EXCL protocol only
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_SUFFIX", "Holder", "OutputLock", "OutputLocked", "command_line", "lock_path", "output_lock"]

LOCK_SUFFIX = ".fnp-lock"

# errnos of a file system without flock: fall back to O_EXCL and pid checks
_NO_FLOCK = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class OutputLocked(OSError):
    """Another run holds the output's lock (the CLI prints it as one line, exit code 1)."""


@dataclass(frozen=True)
class Holder:
    """Who holds (or held) a lock: what its file records."""

    pid: int
    host: str
    command: str
    started: str  # UTC, ISO 8601 to the second

    @classmethod
    def me(cls, command: str) -> Holder:
        now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        return cls(os.getpid(), socket.gethostname(), command, now)

    def describe(self) -> str:
        """``pid 123 on host h, started 2026-01-02T03:04:05Z: fnp seek ...``"""
        me = " (this process)" if self.pid == os.getpid() and self.host == socket.gethostname() else ""
        return f"pid {self.pid}{me} on host {self.host}, started {self.started}: {self.command}"

    def to_json(self) -> str:
        return json.dumps({"pid": self.pid, "host": self.host, "command": self.command,
                           "started": self.started}) + "\n"

    @classmethod
    def parse(cls, data: bytes) -> Holder | None:
        """The holder a lock file records, or None for an empty or unreadable one (a holder
        killed between creating the file and writing it)."""
        try:
            d = json.loads(data.decode("utf-8"))
            return cls(int(d["pid"]), str(d["host"]), str(d["command"]), str(d["started"]))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError, RecursionError):
            return None


def command_line(args: Any) -> str:
    """The command line a CLI run was started with (`fnp.cli.main` keeps it on ``args``),
    for the lock's holder record."""
    return str(getattr(args, "_command_line", None) or f"fnp {getattr(args, 'command', '?')}")


def lock_path(target: str | os.PathLike[str]) -> Path:
    """``DIR/.NAME.fnp-lock`` of the output ``DIR/NAME`` (symlinks resolved)."""
    t = Path(os.path.abspath(target)).resolve()
    if not t.name:
        raise ValueError(f"{target}: an output cannot be the root folder")
    return t.parent / f".{t.name}{LOCK_SUFFIX}"


# lock files this process holds, by fd: a forked child closes its copies (module docstring)
_HELD: dict[int, Path] = {}
_HELD_MUTEX = threading.Lock()


def _close_inherited() -> None:
    for fd in list(_HELD):
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_inherited)


def _read(fd: int) -> bytes:
    return os.pread(fd, 1 << 16, 0)


class OutputLock:
    """The lock of one output, held between `acquire` and `release` (`output_lock` is the
    context manager). ``note`` receives the one-line note of a stale lock taken over."""

    def __init__(self, target: str | os.PathLike[str], command: str, what: str = "--out",
                 note: Callable[[str], None] | None = None) -> None:
        self.target = Path(target)
        self.what = what
        self.path = lock_path(target)
        self.holder = Holder.me(command)
        self.note = note if note is not None else (lambda msg: print(msg, file=sys.stderr))
        self._fd: int | None = None
        self._owner_pid = 0

    def _refuse(self, holder: Holder | None) -> OutputLocked:
        who = holder.describe() if holder is not None else "a process that has not written its details yet"
        return OutputLocked(
            f"{self.what} {self.target} is being written by another fnp run ({who}; lock file {self.path}); "
            f"wait for it to finish, or use another {self.what}"
        )

    def _taken_over(self, old: Holder | None) -> None:
        if old is None:
            self.note(f"fnp: note: {self.what} {self.target}: took over an empty lock file {self.path} "
                      "(its writer was killed before it wrote its details)")
        else:
            self.note(f"fnp: note: {self.what} {self.target}: took over the lock of a run that no longer "
                      f"runs ({old.describe()})")

    def _cannot(self, e: OSError) -> OSError:
        """``e`` (creating the lock file failed) naming the output it was for."""
        why = f"{e.strerror or e}: cannot create the lock file of {self.what} {self.target}"
        return type(e)(e.errno, why, e.filename or str(self.path)) if e.errno else OSError(why)

    def acquire(self) -> OutputLock:
        """Take the lock, or raise `OutputLocked` naming the holder."""
        if self._fd is not None:
            raise self._refuse(self.holder)
        fd = None
        for attempt in range(2):
            try:
                if not self.path.parent.exists():
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                fd = self._acquire_flock() if fcntl is not None else None
                if fd is None:
                    fd = self._acquire_excl()
                break
            except OutputLocked:
                raise
            except OSError as e:
                # a folder we may write but whose parent we may not: its lock goes inside
                # (every run of this user decides the same way)
                target = Path(os.path.abspath(self.target)).resolve()
                inside = target / f".fnp{LOCK_SUFFIX}"
                denied = isinstance(e, PermissionError) or e.errno == errno.EROFS
                if attempt == 0 and denied and target.is_dir() and os.access(target, os.W_OK):
                    self.path = inside
                    continue
                raise self._cannot(e) from None
        assert fd is not None
        self._fd, self._owner_pid = fd, os.getpid()
        with _HELD_MUTEX:
            _HELD[fd] = self.path
        return self

    def _write_holder(self, fd: int) -> None:
        os.ftruncate(fd, 0)
        os.pwrite(fd, self.holder.to_json().encode(), 0)
        os.fsync(fd)

    def _acquire_flock(self) -> int | None:
        """flock protocol; None where the file system has no flock."""
        assert fcntl is not None
        for _ in range(100):  # each retry means the holder released while we opened: rare
            try:
                flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
                fd, created = os.open(self.path, flags, 0o644), True
            except FileExistsError:
                try:
                    fd, created = os.open(self.path, os.O_RDWR | os.O_CLOEXEC), False
                except FileNotFoundError:
                    continue  # released meanwhile
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = Holder.parse(_read(fd))
                os.close(fd)
                raise self._refuse(holder) from None
            except OSError as e:
                os.close(fd)
                if e.errno in _NO_FLOCK:
                    if created:  # the O_EXCL protocol must not find our empty file
                        self.path.unlink()
                    return None
                raise
            # the holder before us unlinks the file while still holding it: the file we
            # locked must still be the one at the path, else it is a dead inode
            st = os.fstat(fd)
            try:
                cur = os.stat(self.path)
            except FileNotFoundError:
                cur = None
            if cur is None or (cur.st_dev, cur.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)
                continue
            data = _read(fd)
            try:
                self._write_holder(fd)
            except OSError:
                os.close(fd)
                raise
            if data.strip():
                # unlocked but not removed: its holder died (the kernel dropped its flock)
                self._taken_over(Holder.parse(data))
            return fd
        raise OSError(errno.EAGAIN, "could not take the lock (it changed hands 100 times)", str(self.path))

    def _acquire_excl(self) -> int:
        """O_EXCL protocol, for file systems without flock."""
        host = socket.gethostname()
        for _ in range(100):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
            except FileExistsError:
                try:
                    data = self.path.read_bytes()
                except FileNotFoundError:
                    continue  # released meanwhile
                old = Holder.parse(data)
                if old is None or old.host != host or _pid_alive(old.pid):
                    raise self._refuse(old) from None
                # a dead holder of this host: remove its file, if it is still that one
                with contextlib.suppress(FileNotFoundError):
                    if self.path.read_bytes() == data:
                        self.path.unlink()
                        self._taken_over(old)
                continue
            try:
                self._write_holder(fd)
            except OSError:
                os.close(fd)
                with contextlib.suppress(OSError):
                    self.path.unlink()
                raise
            return fd
        raise OSError(errno.EAGAIN, "could not take the lock (it changed hands 100 times)", str(self.path))

    def release(self) -> None:
        """Remove the lock file and drop the lock (only in the process that took it)."""
        fd, self._fd = self._fd, None
        if fd is None or os.getpid() != self._owner_pid:
            return
        with _HELD_MUTEX:
            _HELD.pop(fd, None)
        try:
            # unlink before unlocking: a waiter that opened the old inode sees it is gone
            st, cur = os.fstat(fd), os.stat(self.path)
            if (cur.st_dev, cur.st_ino) == (st.st_dev, st.st_ino):
                self.path.unlink()
        except OSError:
            pass  # already gone, or the folder went away: nothing left to release
        finally:
            os.close(fd)

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


@contextlib.contextmanager
def output_lock(target: str | os.PathLike[str], command: str, what: str = "--out",
                note: Callable[[str], None] | None = None) -> Iterator[OutputLock]:
    """Hold the lock of output ``target`` (a folder or a file, existing or not) for the
    ``with`` block; `OutputLocked` names the holder when another run has it. ``command``:
    the command line to record (`command_line`), ``what``: the argument that named the
    output, for the messages."""
    lock = OutputLock(target, command, what, note).acquire()
    try:
        yield lock
    finally:
        lock.release()
