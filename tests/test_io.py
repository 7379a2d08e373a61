"""fnp.io: atomic writes keep the old file on failure, write through symlinks,
keep the mode of the file they replace and clean temporaries of dead processes."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

from fnp.io import atomic_write_bytes, atomic_write_text


def test_replaces_contents(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert [q.name for q in tmp_path.iterdir()] == ["a.json"]


def test_keeps_mode_of_replaced_file(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("x")
    os.chmod(p, 0o644)
    atomic_write_text(p, "y")
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_new_file_gets_umask_default(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "new.txt", "y")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_writes_through_symlink(tmp_path):
    real = tmp_path / "real.txt"
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    atomic_write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"


def test_failure_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "a.txt"
    p.write_text("old")

    def boom(fd, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "write", boom)
    with pytest.raises(OSError, match="No space"):
        atomic_write_bytes(p, b"new contents")
    monkeypatch.undo()
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]


def test_directory_target_is_a_clear_error(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a directory"):
        atomic_write_text(tmp_path, "x")


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    p = tmp_path / "bank.npz"
    # a process that has exited: its pid no longer runs
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)
    dead = int(child.stdout)
    stale = tmp_path / f".bank.npz.{dead}.fnp-tmp"
    stale.write_bytes(b"\0" * 1000)
    alive = tmp_path / f".bank.npz.{os.getppid()}.fnp-tmp"  # a live process's: kept
    alive.write_bytes(b"\0")
    other = tmp_path / f".other.npz.{dead}.fnp-tmp"  # another target's: not ours to touch
    other.write_bytes(b"\0")
    atomic_write_bytes(p, b"data")
    names = sorted(q.name for q in tmp_path.iterdir())
    assert names == sorted(["bank.npz", alive.name, other.name])
