"""fnp.io: atomic writes keep the old file on failure, write through symlinks,
keep the mode of the file they replace, name the target in every error and
clean the temporaries of dead writers."""

from __future__ import annotations

import errno
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fnp import io as fio
from fnp.io import atomic_write_bytes, atomic_write_text, atomic_writer, temporary_name

HOST = fio._host()


def _dead_pid() -> int:
    """The pid of a process that has exited and been reaped."""
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)
    return int(child.stdout)


def _names(d: Path) -> list[str]:
    return sorted(q.name for q in d.iterdir())


def test_replaces_contents(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert _names(tmp_path) == ["a.json"]


def test_streaming_writer_is_seekable(tmp_path):
    p = tmp_path / "a.bin"
    with atomic_writer(p) as f:
        f.write(b"xxxx")
        f.seek(0)
        f.write(b"ab")
        assert f.tell() == 2
    assert p.read_bytes() == b"abxx"


@pytest.mark.parametrize("mode", [0o644, 0o600, 0o640, 0o755])
def test_keeps_mode_of_replaced_file(tmp_path, mode):
    p = tmp_path / "a.txt"
    p.write_text("x")
    os.chmod(p, mode)
    atomic_write_text(p, "y")
    assert stat.S_IMODE(p.stat().st_mode) == mode and p.read_text() == "y"


def test_new_file_gets_umask_default(tmp_path):
    old = os.umask(0o027)
    try:
        p = atomic_write_text(tmp_path / "new.txt", "y")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o640


def test_does_not_touch_the_process_umask(tmp_path, monkeypatch):
    # Reading the umask with os.umask(0) briefly sets it to 0 for every thread:
    # another thread creating a file then would make it world-writable.
    def no_umask(mask):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", no_umask)
    atomic_write_text(tmp_path / "new.txt", "y")


def test_temporary_is_never_more_readable_than_the_result(tmp_path, monkeypatch):
    p = tmp_path / "secret.txt"
    p.write_text("old")
    os.chmod(p, 0o600)
    seen = []
    real_write = os.write

    def spy(fd, data):
        seen.append(stat.S_IMODE(os.fstat(fd).st_mode))
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", spy)
    atomic_write_text(p, "new secret")
    assert seen and all(m & ~0o600 == 0 for m in seen)


def test_writes_through_symlink(tmp_path):
    real = tmp_path / "real.txt"
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    assert atomic_write_text(link, "new") == real
    assert link.is_symlink() and real.read_text() == "new"


def test_writes_through_relative_symlink_chain_into_another_folder(tmp_path):
    (tmp_path / "data").mkdir()
    real = tmp_path / "data" / "real.txt"
    real.write_text("old")
    os.chmod(real, 0o644)
    (tmp_path / "hop.txt").symlink_to("data/real.txt")
    (tmp_path / "link.txt").symlink_to("hop.txt")
    atomic_write_text(tmp_path / "link.txt", "new")
    assert real.read_text() == "new" and stat.S_IMODE(real.stat().st_mode) == 0o644
    assert (tmp_path / "link.txt").is_symlink() and (tmp_path / "hop.txt").is_symlink()
    assert _names(tmp_path / "data") == ["real.txt"]


def test_dangling_symlink_creates_its_destination(tmp_path):
    link = tmp_path / "link.txt"
    link.symlink_to("made.txt")
    atomic_write_text(link, "x")
    assert link.is_symlink() and (tmp_path / "made.txt").read_text() == "x"


def test_symlink_loop_is_an_oserror_naming_the_path(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(OSError) as e:
        atomic_write_text(a, "x")
    assert str(tmp_path) in str(e.value)


def test_failure_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "a.txt"
    p.write_text("old")

    def boom(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", boom)
    with pytest.raises(OSError, match="No space") as e:
        atomic_write_bytes(p, b"new contents")
    monkeypatch.undo()
    # the error names the target, so a one-line CLI error says which file
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(p)
    assert str(p) in str(e.value)
    assert p.read_text() == "old"
    assert _names(tmp_path) == ["a.txt"]


def test_exception_in_the_with_block_leaves_old_file(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    for exc in (RuntimeError("half-way"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), atomic_writer(p) as f:
            f.write(b"partial")
            raise exc
        assert p.read_text() == "old" and _names(tmp_path) == ["a.txt"]


def test_callers_own_oserror_keeps_its_filename(tmp_path):
    p = tmp_path / "a.txt"
    with pytest.raises(FileNotFoundError) as e, atomic_writer(p):
        open(tmp_path / "elsewhere.txt", "rb")  # noqa: SIM115
    assert e.value.filename == str(tmp_path / "elsewhere.txt")


def test_directory_target_is_a_clear_error(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a directory") as e:
        atomic_write_text(tmp_path, "x")
    assert e.value.filename == str(tmp_path)


def test_missing_folder_and_path_through_a_file_name_the_target(tmp_path):
    (tmp_path / "f").write_text("a file")
    for target, cls in ((tmp_path / "no" / "x.txt", FileNotFoundError),
                        (tmp_path / "f" / "x.txt", NotADirectoryError)):
        with pytest.raises(cls) as e:
            atomic_write_text(target, "x")
        assert e.value.filename == str(target), e.value
        assert ".fnp-tmp" not in str(e.value)


def test_device_target_is_written_in_place(tmp_path):
    # replacing /dev/null with a regular file (as root) would break the machine
    before = os.stat("/dev/null")
    atomic_write_text("/dev/null", "discarded")
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    p = tmp_path / "bank.npz"
    dead = _dead_pid()
    stale = tmp_path / f".bank.npz.{HOST}.{dead}.0badc0de.fnp-tmp"
    stale.write_bytes(b"\0" * 1000)
    alive = tmp_path / f".bank.npz.{HOST}.{os.getppid()}.00000000.fnp-tmp"  # a live writer's
    alive.write_bytes(b"\0")
    other = tmp_path / f".other.npz.{HOST}.{dead}.0badc0de.fnp-tmp"  # another target's
    other.write_bytes(b"\0")
    longer = tmp_path / f".bank.npz.gz.{HOST}.{dead}.0badc0de.fnp-tmp"  # target bank.npz.gz
    longer.write_bytes(b"\0")
    atomic_write_bytes(p, b"data")
    assert _names(tmp_path) == sorted(["bank.npz", alive.name, other.name, longer.name])


def test_temporaries_of_another_host_are_removed_only_when_old(tmp_path):
    p = tmp_path / "r.json"
    fresh = tmp_path / f".r.json.otherhost.{os.getpid()}.00000001.fnp-tmp"
    old = tmp_path / f".r.json.otherhost.{os.getpid()}.00000002.fnp-tmp"
    fresh.write_bytes(b"\0")
    old.write_bytes(b"\0")
    t = time.time() - fio.FOREIGN_STALE_S - 60
    os.utime(old, (t, t))
    atomic_write_text(p, "{}")
    assert _names(tmp_path) == sorted(["r.json", fresh.name])


def test_zombie_writer_counts_as_dead(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        deadline = time.time() + 10
        while time.time() < deadline:  # exited but not reaped: a zombie
            with open(f"/proc/{child.pid}/stat", "rb") as f:
                if f.read().rsplit(b")", 1)[1].split()[0] == b"Z":
                    break
            time.sleep(0.01)
        tmp = tmp_path / f".z.txt.{HOST}.{child.pid}.0000000a.fnp-tmp"
        tmp.write_bytes(b"\0")
        atomic_write_text(tmp_path / "z.txt", "x")
        assert _names(tmp_path) == ["z.txt"]
    finally:
        child.wait()


def test_temporary_name_fields():
    t = temporary_name(Path("/x/out.json"))
    assert t.parent == Path("/x") and t.name.startswith(".out.json.")
    host, pid, tag = t.name[len(".out.json.") : -len(".fnp-tmp")].split(".")
    assert host == HOST and int(pid) == os.getpid() and len(tag) == 8


def test_temporary_names_are_unique_and_a_forked_child_gets_its_own():
    names = {temporary_name(Path("/x/out.json")) for _ in range(1000)}
    assert len(names) == 1000
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: its pid and tags, never its parent's
        try:
            os.write(w, temporary_name(Path("/x/out.json")).name.encode())
        finally:
            os._exit(0)
    os.close(w)
    child_name = os.read(r, 4096).decode()
    os.close(r)
    os.waitpid(pid, 0)
    assert child_name.split(".")[-3] == str(pid) and Path("/x") / child_name not in names


def test_a_taken_temporary_name_is_skipped(tmp_path, monkeypatch):
    """A temporary left under this pid (a reused pid, or a live writer of ours) is
    neither overwritten nor removed: the next tag is used."""
    import itertools

    monkeypatch.setattr(fio, "_TAGS", itertools.count(7))
    taken = tmp_path / f".t.txt.{HOST[:40]}.{os.getpid()}.00000007.fnp-tmp"
    taken.write_bytes(b"someone else's")
    atomic_write_text(tmp_path / "t.txt", "mine", durable=False)
    assert (tmp_path / "t.txt").read_text() == "mine" and taken.read_bytes() == b"someone else's"
    assert _names(tmp_path) == sorted([taken.name, "t.txt"])


_WRITER = """
import sys, time
from fnp.io import atomic_writer
with atomic_writer(sys.argv[1]) as f:
    f.write(b"x" * (8 << 20))
    f.flush()
    print("writing", flush=True)
    time.sleep(60)  # killed here, half-way through a save
"""


def test_sigkill_during_writes_leaves_no_growing_temporaries(tmp_path):
    p = tmp_path / "big.bin"
    atomic_write_bytes(p, b"good")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    for _ in range(5):
        child = subprocess.Popen([sys.executable, "-c", _WRITER, str(p)],
                                 stdout=subprocess.PIPE, env=env)
        assert child.stdout is not None and child.stdout.readline() == b"writing\n"
        child.send_signal(signal.SIGKILL)
        child.wait()
        assert p.read_bytes() == b"good"  # the old file survives every kill
        assert len(_names(tmp_path)) <= 2  # at most the last killed writer's temporary
    atomic_write_bytes(p, b"new")
    assert _names(tmp_path) == ["big.bin"] and p.read_bytes() == b"new"


def test_long_names_get_a_short_unique_temporary(tmp_path):
    long_a = tmp_path / ("a" * 240 + ".json")  # legal (<= 255 bytes), no room for the fields
    long_b = tmp_path / ("a" * 240 + ".txt")
    for p in (long_a, long_b):
        t = temporary_name(p)
        assert len(os.fsencode(t.name)) <= 255
        atomic_write_text(p, p.suffix)
    assert temporary_name(long_a).name.split(".")[1] != temporary_name(long_b).name.split(".")[1]
    assert long_a.read_text() == ".json" and long_b.read_text() == ".txt"
    # stale temporaries of a long name are found and removed too
    dead = temporary_name(long_a).name.replace(f".{os.getpid()}.", f".{_dead_pid()}.")
    (tmp_path / dead).write_bytes(b"\0")
    atomic_write_text(long_a, "again")
    assert _names(tmp_path) == sorted([long_a.name, long_b.name])


def test_read_only_target_is_refused_like_open(tmp_path, monkeypatch):
    p = tmp_path / "ro.txt"
    p.write_text("keep")
    p.chmod(0o444)
    if os.geteuid() == 0:  # root may write any file; check the rule itself
        real = os.access
        monkeypatch.setattr(os, "access", lambda q, m: False if Path(q) == p else real(q, m))
    with pytest.raises(PermissionError, match="read-only") as e:
        atomic_write_text(p, "replaced")
    assert e.value.filename == str(p) and p.read_text() == "keep"
    assert _names(tmp_path) == ["ro.txt"]


def test_read_text_names_an_undecodable_file(tmp_path):
    p = tmp_path / "label.txt"
    p.write_bytes(b"Car 0 0\n\xff\xfe")
    with pytest.raises(ValueError, match=r"label\.txt: not a utf-8 text file \(byte 8 is 0xff\)"):
        fio.read_text(p)
    p.write_text("ok")
    assert fio.read_text(p) == "ok"


def test_ensure_dir(tmp_path):
    assert fio.ensure_dir(tmp_path / "a" / "b").is_dir()
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="--out is an existing file") as e:
        fio.ensure_dir(f, "--out")
    assert e.value.filename == str(f)
    with pytest.raises(NotADirectoryError):
        fio.ensure_dir(f / "sub")


def test_load_npz_errors_name_the_file(tmp_path):
    import numpy as np

    good = tmp_path / "good.npz"
    with open(good, "wb") as f:
        np.savez(f, a=np.arange(3), b=np.zeros(2))
    assert fio.load_npz(good, ["a"])["a"].tolist() == [0, 1, 2]
    data = good.read_bytes()
    cases = {
        "garbage.npz": (b"not a zip", "truncated or corrupt"),
        "truncated.npz": (data[: len(data) // 2], "truncated or corrupt"),
        "empty.npz": (b"", "truncated or corrupt"),
    }
    for name, (blob, want) in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(ValueError, match=want) as e:
            fio.load_npz(tmp_path / name, ["a"], "not a valid frame cache file")
        assert str(e.value).startswith(f"{tmp_path / name}: not a valid frame cache file")
    with pytest.raises(ValueError, match=r"missing arrays \['c', 'd'\]"):
        fio.load_npz(good, ["a", "c", "d"])
    obj = tmp_path / "obj.npz"
    with open(obj, "wb") as f:
        np.savez(f, a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ValueError, match="allow_pickle"):
        fio.load_npz(obj, ["a"])
    npy = tmp_path / "one.npy"
    np.save(npy, np.zeros(2))
    with pytest.raises(ValueError, match="not an .npz archive"):
        fio.load_npz(npy, ["a"])
    with pytest.raises(IsADirectoryError):
        fio.load_npz(tmp_path, ["a"])
    with pytest.raises(FileNotFoundError) as e:
        fio.load_npz(tmp_path / "nope.npz", ["a"])
    assert e.value.filename == str(tmp_path / "nope.npz")


def test_writing_many_files_into_one_folder_lists_it_rarely(tmp_path, monkeypatch):
    # one listing per write made writing a KITTI split (7481 files) O(n^2): the
    # listing is now refreshed only when 100x older than it took, ~1 % of the time
    spent = []
    real = os.scandir

    def timed(path):
        t = time.perf_counter()
        out = list(real(path))
        spent.append(time.perf_counter() - t)
        return iter(out)

    monkeypatch.setattr(os, "scandir", timed)
    # without fsync (this disk's ~10 ms would hide the listing) writes are fast, so
    # one listing per write would be most of the time
    monkeypatch.setattr(os, "fsync", lambda fd: None)
    n = 300
    t0 = time.perf_counter()
    for i in range(n):
        atomic_write_text(tmp_path / f"{i:06d}.txt", "x")
    total = time.perf_counter() - t0
    assert len(spent) <= n // 10, (len(spent), sum(spent), total)
    assert sum(spent) <= 0.05 * total
    assert len(list(tmp_path.iterdir())) == n


def test_a_writer_dying_after_the_listing_is_still_cleaned(tmp_path):
    p = tmp_path / "bank.npz"
    atomic_write_bytes(p, b"1")  # lists the folder
    dead = tmp_path / f".bank.npz.{HOST}.{_dead_pid()}.0badc0de.fnp-tmp"
    dead.write_bytes(b"\\0")
    time.sleep(0.05)
    atomic_write_bytes(p, b"2")
    assert _names(tmp_path) == ["bank.npz"]


def test_non_durable_write_is_atomic_and_sync_filesystem(tmp_path, monkeypatch):
    """``durable=False`` skips both fsyncs but still replaces through a temporary;
    `sync_filesystem` flushes the folder's file system once."""
    calls = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: calls.append(fd) or real(fd))
    p = tmp_path / "r.txt"
    fio.atomic_write_text(p, "old\n")
    assert len(calls) == 2  # file and folder
    fio.atomic_write_text(p, "new\n", durable=False)
    assert len(calls) == 2 and p.read_text() == "new\n"
    assert [q.name for q in tmp_path.iterdir()] == ["r.txt"]  # no temporary left
    fio.sync_filesystem(tmp_path)
    with pytest.raises(FileNotFoundError, match="nope"):
        fio.sync_filesystem(tmp_path / "nope")
