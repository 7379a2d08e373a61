"""Atomic file writes: a reader sees the old file or the new one, never a torn one.

The bytes go to a temporary file in the target's folder, are flushed and
fsynced, and replace the target with one ``os.replace``; the folder is then
fsynced so the rename itself survives a power cut. A crash (``kill -9``, a full
disk, an exception half-way) therefore leaves the old file intact. Details that
matter:

* a symlink is written *through* (its final destination is replaced, the link
  stays), as ``open(path, "w")`` would; a symlink loop is an ``OSError``;
* the new file keeps the permission bits (and, where allowed, the owner and
  group) of the file it replaces; a new file gets the default mode of ``open``
  (0666 minus the umask), never mkstemp's 0600. The temporary is created with
  at most those bits, so the data are never more readable than the result;
* a read-only target is refused (``PermissionError``) as ``open(path, "w")``
  would, instead of being replaced behind the user's back (root may write it,
  as with ``open``);
* an existing target that is not a regular file (``/dev/null``, a FIFO, a
  terminal) is written in place: there is nothing to replace atomically, and
  replacing a device node with a file would be wrong;
* temporaries are named ``.<name>.<host>.<pid>.<tag>.fnp-tmp`` (``tag``: 8 hex
  digits of a per-process counter from a random start). Before each
  write, those of the same target left by a process of this host that no
  longer runs (killed, or a zombie) are removed, so repeated crashes do not
  fill the disk (the folder's listing is cached per process and refreshed once it
  is 100x older than listing took, so writing n files into one folder stays
  O(n)); those of another host (a shared network folder) are removed
  only once they are a day old, since their writer may still be running. A
  target name too long to take these fields (over 160 bytes) is shortened in
  the temporary's name and tagged with a hash of the full name;
* every ``OSError`` names the target (``[Errno 28] No space left on device:
  'out/000001.txt'``), so the CLI's one-line error says which file failed.

Hard links are not preserved: the new file is a new inode, as with any atomic
replace.

``durable=False`` leaves out the two fsyncs: the write stays atomic for readers
and against a killed process (the rename is the last step), but a power cut may
lose it or leave it empty. Writers of many small files that can be recreated
(``fnp seek``'s result files, checked again on resume) use it and call
`sync_filesystem` once at the end, instead of waiting for the disk per file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import itertools
import math
import os
import re
import secrets
import socket
import stat
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "JSONSyntaxError",
    "under_root",
    "check_name",
    "load_json_file",
    "parse_json",
    "atomic_store_text",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_writer",
    "ensure_dir",
    "json_safe",
    "load_npz",
    "read_text",
    "sync_filesystem",
    "temporary_name",
]

_SUFFIX = ".fnp-tmp"
#: temporaries of another host are treated as stale after this many seconds
FOREIGN_STALE_S = 24 * 3600.0


def _host() -> str:
    # Dots separate the name's fields, so the host part must not contain any. Looked up
    # once per process: a syscall per write is measurable in ``fnp seek``.
    global _HOST
    if _HOST is None:
        _HOST = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname()) or "host"
    return _HOST


_HOST: str | None = None
# this process's pid and the counter behind its temporaries' tags, renewed in a forked
# child (a child must not reuse its parent's names)
_PID = os.getpid()
_TAGS = itertools.count(secrets.randbits(32))


def _after_fork() -> None:
    global _PID, _TAGS
    _PID, _TAGS = os.getpid(), itertools.count(secrets.randbits(32))


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


def _prefix(name: str) -> str:
    """``.<name>.`` of the temporaries of a target named ``name``. A name too long to
    take the extra fields (file names are at most 255 bytes) is shortened and tagged
    with a hash of the full name, so that it stays unique to this target."""
    if len(os.fsencode(name)) > 160:
        digest = hashlib.sha1(os.fsencode(name)).hexdigest()[:12]
        name = name[:40] + "~" + digest  # <= 160 bytes of UTF-8 + 13
    return f".{name}."


def _temporary(target: str) -> str:
    """`temporary_name` on strings: the tag is a per-process counter (from a random
    start), so no two temporaries of this process share a name."""
    folder, name = os.path.split(target)
    tag = f"{_host()[:40]}.{_PID}.{next(_TAGS) & 0xFFFFFFFF:08x}"
    return os.path.join(folder, f"{_prefix(name)}{tag}{_SUFFIX}")


def temporary_name(target: Path) -> Path:
    """A fresh temporary path next to ``target`` (``.<name>.<host>.<pid>.<hex>.fnp-tmp``)."""
    return Path(_temporary(os.fspath(target)))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    # A killed child that its parent has not reaped yet still has a pid: a zombie
    # writes nothing any more, so its temporary is garbage too.
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in (b"Z", b"X")


# Listing the folder on every write would make writing n result files into one
# folder O(n^2) (a KITTI split is 7481 files). So each folder's listing of
# temporaries is kept, per process, and listed again only once it is older than
# `_RELIST_FACTOR` times what the listing took: listing then costs at most ~1 % of
# the time spent writing, and a writer that died meanwhile is still seen soon
# (in a small folder, within milliseconds).
_RELIST_FACTOR = 100.0
_LISTINGS: dict[str, tuple[float, float, dict[str, list[tuple[str, str, int]]]]] = {}
_LISTINGS_LOCK = threading.Lock()


def _list_temporaries(folder: str) -> dict[str, list[tuple[str, str, int]]]:
    """{temporary prefix ``.<name>.``: [(path, host, pid)]} of the fnp temporaries in ``folder``."""
    found: dict[str, list[tuple[str, str, int]]] = {}
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return found
    for e in entries:
        name = e.name
        if not (name.startswith(".") and name.endswith(_SUFFIX)):
            continue
        # .<target name>.<host>.<pid>.<hex>.fnp-tmp; the target name may hold dots
        parts = name[: -len(_SUFFIX)].rsplit(".", 3)
        if len(parts) != 4 or not parts[2].isdigit() or len(parts[0]) < 2:
            continue
        found.setdefault(parts[0] + ".", []).append((e.path, parts[1], int(parts[2])))
    return found


def _clean_stale(target: str) -> None:
    """Remove the temporaries of ``target`` whose writer is gone (see module docstring)."""
    folder, name = os.path.split(os.path.abspath(target))
    now = time.monotonic()
    with _LISTINGS_LOCK:
        listed = _LISTINGS.get(folder)
        if listed is None or now - listed[0] > _RELIST_FACTOR * listed[1]:
            found = _list_temporaries(folder)
            listed = (time.monotonic(), time.monotonic() - now, found)
            _LISTINGS[folder] = listed
        mine = listed[2].pop(_prefix(name), None)
    if not mine:
        return
    host, me = _host()[:40], _PID
    for path, tmp_host, pid in mine:
        if tmp_host == host:
            stale = pid != me and not _pid_alive(pid)
        else:
            try:
                stale = time.time() - os.lstat(path).st_mtime > FOREIGN_STALE_S
            except OSError:
                stale = False
        if stale:
            with contextlib.suppress(OSError):
                os.unlink(path)


def _resolve(path: str) -> str:
    """The file a write to ``path`` lands in: symlinks followed, loops an OSError."""
    if not os.path.islink(path):
        return path
    try:
        return os.path.realpath(path, strict=False)
    except (OSError, RuntimeError) as e:  # pragma: no cover - realpath(strict=False) rarely raises
        raise OSError(errno.ELOOP, "cannot resolve the symlink", path) from e


def _named(e: OSError, target: str | Path) -> OSError:
    """``e`` with ``target`` as its filename (same class via errno).

    Errors that already name a file (the temporary, or a file the caller's own
    code opened) keep it; only anonymous ones (``os.write``, ``fsync``) get the
    target, so a message never blames the wrong file.
    """
    if e.filename is not None:
        return e
    if e.errno is None:
        return OSError(f"{target}: {e}")
    return OSError(e.errno, e.strerror or os.strerror(e.errno), str(target))


class _FdWriter(io.RawIOBase):
    """A raw, seekable writer over a file descriptor that writes with `os.write`."""

    def __init__(self, fd: int) -> None:
        super().__init__()
        self._fd = fd

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b: bytes | bytearray | memoryview) -> int:  # type: ignore[override]
        return os.write(self._fd, b)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self._fd, offset, whence)

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def truncate(self, size: int | None = None) -> int:
        n = self.tell() if size is None else size
        os.ftruncate(self._fd, n)
        return n

    def fileno(self) -> int:
        return self._fd


def _fsync_dir(directory: str) -> None:
    """fsync a folder so a rename in it is durable (POSIX; best effort elsewhere)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _target(path: str | os.PathLike[str]) -> tuple[str, os.stat_result | None]:
    """(`_resolve` d path, its `_existing` stat), with one ``lstat`` for a path that is
    not a symlink (the common case; this runs once per file written)."""
    p = os.fspath(path)
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return p, None
    except OSError as e:
        raise _named(e, p) from e
    if not stat.S_ISLNK(st.st_mode):
        return p, st
    target = _resolve(p)
    return target, _existing(target)


def _existing(target: str) -> os.stat_result | None:
    try:
        return os.stat(target)
    except FileNotFoundError:
        return None
    except OSError as e:  # a symlink loop, a path through a file (ENOTDIR), ...
        raise _named(e, target) from e


def sync_filesystem(path: str | os.PathLike[str]) -> None:
    """Flush the file system holding ``path`` to disk (Linux ``syncfs``; elsewhere
    ``os.sync``): makes every earlier ``durable=False`` write there durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as e:
        raise _named(e, Path(path)) from e
    try:
        if _syncfs is not None and _syncfs(fd) == 0:
            return
        os.sync()
    finally:
        os.close(fd)


def _load_syncfs() -> Any:
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        f = libc.syncfs
    except (OSError, AttributeError):
        return None
    f.argtypes, f.restype = [ctypes.c_int], ctypes.c_int
    return f


_syncfs = _load_syncfs() if os.name == "posix" and hasattr(os, "sync") else None


def _writable_target(path: str | os.PathLike[str]) -> tuple[str, os.stat_result | None]:
    """`_target`, refusing a folder and a read-only file as ``open(path, "w")`` would."""
    target, st = _target(path)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, "is a directory, cannot write a file there", target)
    if st is not None and stat.S_ISREG(st.st_mode) and not os.access(target, os.W_OK):
        # open(path, "w") would refuse a read-only file; replacing it would not
        raise PermissionError(errno.EACCES, "the file is read-only, not replacing it", target)
    return target, st


def _create_temporary(target: str, mode: int) -> tuple[str, int]:
    """(path, fd) of a new temporary of ``target``; a name left by an earlier process
    that had this pid is skipped."""
    for _ in range(100):
        tmp = _temporary(target)
        try:
            return tmp, os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        except FileExistsError:
            continue
        except OSError as e:
            # name the target and its folder, not the temporary the user never asked for
            raise OSError(e.errno, f"{e.strerror} (cannot create a temporary file in "
                                   f"{os.path.dirname(target) or '.'})", target) from e
    raise FileExistsError(errno.EEXIST, "no free temporary name", target)


@contextlib.contextmanager
def _replacing(target: str, st: os.stat_result | None, durable: bool) -> Iterator[int]:
    """The file descriptor of a fresh temporary next to ``target`` (a regular file or
    none; ``st`` its stat); on a normal exit the temporary gets the old file's owner
    and mode, is fsynced (``durable``) and renamed over ``target``, and the folder is
    fsynced; on an exception it is removed."""
    _clean_stale(target)
    # Create with at most the final bits: the old file's mode, or 0666 (which the
    # kernel narrows by the umask, the mode `open` would give a new file).
    tmp, fd = _create_temporary(target, 0o666 if st is None else stat.S_IMODE(st.st_mode) & 0o666)
    try:
        yield fd
        if st is not None:
            if (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                with contextlib.suppress(OSError):
                    os.fchown(fd, st.st_uid, st.st_gid)
            # after fchown, which clears set-id bits; restores bits the umask took
            os.fchmod(fd, stat.S_IMODE(st.st_mode))
        if durable:
            os.fsync(fd)
        os.close(fd)
        fd = -1
        os.replace(tmp, target)
    except BaseException as e:
        if fd >= 0:
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise _named(e, target) from e
        raise
    if durable:
        _fsync_dir(os.path.dirname(target) or ".")


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike[str], durable: bool = True) -> Iterator[BinaryIO]:
    """Context manager: a binary, seekable file whose contents replace ``path`` on success.

    For writers that stream (``np.savez(f, ...)``, ``zipfile``) and should not build
    the whole file in memory first. On a normal exit the data are flushed, fsynced
    (unless ``durable=False``, see the module docstring) and renamed over ``path``;
    on an exception (or a ``KeyboardInterrupt``) the temporary is removed and
    ``path`` is untouched. Writes go through `os.write`.

    Raises:
        IsADirectoryError: ``path`` is a folder.
        OSError: any failure (no space, no permission, missing folder), with the
            target as its filename.
    """
    target, st = _writable_target(path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        # a device or a FIFO: write in place (see the module docstring)
        try:
            fd = os.open(target, os.O_WRONLY)
        except OSError as e:
            raise _named(e, target) from e
        try:
            with io.BufferedWriter(_FdWriter(fd), buffer_size=1 << 20) as f:  # type: ignore[type-var]
                yield f  # type: ignore[misc]
        except OSError as e:
            raise _named(e, target) from e
        finally:
            with contextlib.suppress(OSError):
                os.close(fd)
        return
    with _replacing(target, st, durable) as fd:
        with io.BufferedWriter(_FdWriter(fd), buffer_size=1 << 20) as f:  # type: ignore[type-var]
            yield f  # type: ignore[misc]
            f.flush()


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes | bytearray | memoryview, durable: bool = True
) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path written (symlinks resolved).
    ``durable=False``: no fsyncs (see the module docstring).

    Raises OSError (e.g. ENOSPC, EACCES, IsADirectoryError) with the target named; the
    old contents of ``path`` are then unchanged and no temporary file is left behind.
    """
    return Path(_write_bytes(path, data, durable))


def _write_bytes(path: str | os.PathLike[str], data: bytes | bytearray | memoryview, durable: bool) -> str:
    """`atomic_write_bytes`, returning the path written as a string (no `Path` to
    build: writers of many small files call this per file)."""
    target, st = _writable_target(path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        with atomic_writer(path, durable) as f:  # a device or a FIFO: in place
            f.write(data)
        return target
    with _replacing(target, st, durable) as fd:
        view = memoryview(data).cast("B")
        while view:
            view = view[os.write(fd, view) :]
    return target


def atomic_write_text(
    path: str | os.PathLike[str], text: str, encoding: str = "utf-8", durable: bool = True
) -> Path:
    """`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return Path(_write_bytes(path, text.encode(encoding), durable))


def atomic_store_text(path: str | os.PathLike[str], text: str, durable: bool = True) -> None:
    """`atomic_write_text` (UTF-8) that returns nothing: no `Path` is built, for loops
    that write a file per item."""
    _write_bytes(path, text.encode("utf-8"), durable)


def read_text(path: str | os.PathLike[str], encoding: str = "utf-8") -> str:
    """The text of ``path``; a file that does not decode is a `ValueError` naming it.

    ``Path.read_text`` raises a bare `UnicodeDecodeError` ("'utf-8' codec can't
    decode byte 0xff in position 0") that says nothing about which file was
    binary or corrupt. OSErrors (missing, a folder, no permission) name the path
    already and pass through.
    """
    p = Path(path)
    data = p.read_bytes()
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{p}: not a {encoding} text file (byte {e.start} is {data[e.start]:#04x}); "
            f"corrupt or binary?"
        ) from None


def check_name(name: object, what: str) -> str:
    """``name`` (a frame id, sample token, class name... read from a file) if it can
    become one file name inside an output or data folder: a non-empty `str` with no
    ``/`` or ``\\``, not ``.`` or ``..``, no NUL and no other control character.
    Otherwise a ValueError naming ``what`` and the name, before any path is built
    (``../../x`` or ``/abs/x`` would write outside the folder)."""
    if not isinstance(name, str):
        raise ValueError(f"{what}: expected a name (a string), got a {type(name).__name__}")
    bad = (
        "is empty" if not name
        else "is '.' or '..'" if name in (".", "..")
        else "holds a path separator" if "/" in name or "\\" in name or (os.altsep and os.altsep in name)
        else "holds a control character" if any(ord(c) < 32 or ord(c) == 127 for c in name)
        else "is too long" if len(name.encode("utf-8", "surrogateescape")) > 200
        else ""
    )
    if bad:
        raise ValueError(f"{what} {name[:80]!r} {bad}: it cannot be a file name (refused)")
    return name


def under_root(root: str | os.PathLike[str], path: str | os.PathLike[str], what: str) -> Path:
    """``root / path`` when it lies under ``root`` by its name alone: no ``..``
    component (a symlink in the path would make ``..`` leave anywhere), no NUL, and
    an absolute ``path`` must start with ``root`` (both made absolute). Otherwise a
    ValueError naming ``what`` and ``path``: a data path read from a file must not
    make fnp read outside the dataset root."""
    r = Path(root)
    s = os.fspath(path)
    p = Path(s)
    bad = "\x00" in s or ".." in p.parts
    if not bad and p.is_absolute():
        rel = os.path.relpath(os.path.abspath(s), os.path.abspath(r))
        bad = rel == ".." or rel.startswith(".." + os.sep)
        if not bad:
            return r / rel if rel != "." else r
    if bad:
        raise ValueError(f"{what} {s[:200]!r} lies outside the data root {r} (refused)")
    return r / p


_INT_LIMIT = 2**64


def _parse_int(s: str) -> int:
    # Python refuses > 4300 digits itself; anything past 64 bits is no count, id or
    # seed fnp reads, and overflows every float conversion after 1e308
    if len(s.lstrip("-")) > 20 or abs(int(s)) >= _INT_LIMIT:
        raise ValueError(f"integer {s[:24]}{'...' if len(s) > 24 else ''} out of range (|n| < 2**64)")
    return int(s)


class JSONSyntaxError(ValueError):
    """`parse_json`'s error for text that is not JSON at all (a decode error)."""


def parse_json(text: str, where: str | os.PathLike[str]) -> Any:
    """``json.loads(text)`` whose every failure is one `ValueError` naming ``where``:
    invalid JSON (with the position), nesting too deep for the parser (a
    RecursionError otherwise) and integers of 2**64 or more."""
    import json

    try:
        return json.loads(text, parse_int=_parse_int)
    except json.JSONDecodeError as e:
        raise JSONSyntaxError(f"{where}: not valid JSON (truncated or corrupt?): {e}") from None
    except RecursionError:
        raise ValueError(f"{where}: not valid JSON for fnp: nested too deeply") from None
    except ValueError as e:
        raise ValueError(f"{where}: not valid JSON for fnp: {e}") from None


def load_json_file(path: str | os.PathLike[str], hint: str = "") -> Any:
    """`parse_json` of the UTF-8 text of ``path`` (`read_text`: a file that does not
    decode is a ValueError naming it; ``hint`` is added to that message)."""
    p = Path(path)
    try:
        text = read_text(p)
    except ValueError as e:
        raise ValueError(f"{e}{f' ({hint})' if hint else ''}") from None
    return parse_json(text, p)


def ensure_dir(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """Create folder ``path`` (and its parents) if missing; returns it.

    Raises `NotADirectoryError` naming ``what`` when ``path`` (or a parent) is an
    existing file, where ``mkdir`` would say only "File exists", and passes
    other `OSError` (no permission, read-only file system) through, path named.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{what} is an existing file, not a folder", str(p))
    p.mkdir(parents=True, exist_ok=True)
    return p


def load_npz(path: str | os.PathLike[str], names: Iterable[str], what: str = "") -> dict[str, NDArray[Any]]:
    """The arrays ``names`` of the ``.npz`` file ``path``, read without pickle.

    Every failure is a `ValueError` starting with the path (and ``what``, e.g.
    ``"not a valid fnp.MemoryBank file"``): not a zip, truncated, a bad CRC, a
    missing member (all missing ones are listed), an object array (refused: it
    would need unpickling), a member declaring more data than fits in memory.
    ``FileNotFoundError`` / ``IsADirectoryError`` name the path.

    numpy raises `zipfile.BadZipFile`, `KeyError`, `EOFError`, `MemoryError` or
    `ValueError` for these, most without the file name.
    """
    import zipfile

    import numpy as np

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, "no such file", str(p))
    if p.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not an .npz file", str(p))
    head = f"{p}: {what}" if what else f"{p}: not a valid .npz file"
    wanted = list(names)
    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            missing = [n for n in wanted if n not in z.files]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            return {n: z[n] for n in wanted}
    except (zipfile.BadZipFile, OSError, EOFError, KeyError, ValueError) as e:
        raise ValueError(f"{head} (truncated or corrupt?): {e}") from e
    except MemoryError as e:
        raise ValueError(f"{head}: an array declares more data than fits in memory") from e


def json_safe(x: Any) -> Any:
    """``x`` with every non-finite float (NaN, inf) replaced by None, recursively through
    dicts, lists and tuples: strict JSON has no NaN or Infinity, and a log line or a
    ``.jsonl`` record that holds one is unreadable to other JSON parsers."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x
