"""Output locks and settings records (issue 27 item 7): one writer per output, and a
resume only under the settings the output was made with.

`fnp.lock` on its own (other processes, threads, forks, kill -9, file systems without
flock), then the commands: two concurrent ``fnp seek`` runs with different presets on one
``--out`` on the real KITTI frames, a resume with changed settings or inputs (by content,
not path) refused, the same settings continued, and every command that writes an output
refusing while another run holds it.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import fnp
from fnp import cli
from fnp import lock as lk
from fnp.lock import Holder, OutputLock, OutputLocked, lock_path, output_lock
from fnp.resume import check_settings, file_digest, folder_digest, settings_diff

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")
# children run the fnp this process imported (installed or the checkout's, tests/test_installed_layout)
ENV = {**os.environ, "PYTHONPATH": str(Path(fnp.__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1"}


def notes() -> tuple[list[str], object]:
    got: list[str] = []
    return got, got.append


def holder_process(target: Path, extra: str = "") -> subprocess.Popen[str]:
    """A process that takes ``target``'s lock, says ``ready`` (after ``extra``) and waits."""
    code = (
        "import sys, time\n"
        "from fnp.lock import OutputLock\n"
        f"OutputLock({str(target)!r}, 'fnp seek --preset fixed (holder)').acquire()\n"
        f"{extra}\n"
        "print('ready', flush=True)\n"
        "time.sleep(120)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], env=ENV, stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    p.said = []  # type: ignore[attr-defined]
    while not (line := p.stdout.readline()).startswith("ready"):
        assert line, "the holder process died"
        p.said.append(line.strip())  # type: ignore[attr-defined]
    return p


def kill(p: subprocess.Popen[str]) -> None:
    p.kill()
    p.wait(timeout=30)


# ---- fnp.lock --------------------------------------------------------------------------------


def test_lock_file_lies_beside_the_output_and_is_removed(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with output_lock(out, "fnp seek x") as held:
        assert held.path == tmp_path / ".out.fnp-lock" and held.path.is_file()
        assert not out.exists()  # the output itself is not created
        rec = Holder.parse(held.path.read_bytes())
        assert rec is not None and rec.pid == os.getpid() and rec.command == "fnp seek x"
        assert rec.host == socket.gethostname() and rec.started.endswith("Z")
    assert list(tmp_path.iterdir()) == []
    # two spellings of one folder share one lock
    out.mkdir()
    (tmp_path / "link").symlink_to(out)
    assert lock_path(tmp_path / "link") == lock_path(out) == lock_path(out / ".." / "out")


def test_a_live_holder_in_another_process_is_named(tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = holder_process(out)
    try:
        with pytest.raises(OutputLocked) as e:
            OutputLock(out, "fnp seek --preset reference").acquire()
        msg = str(e.value)
        assert f"pid {p.pid} on host {socket.gethostname()}" in msg
        assert "fnp seek --preset fixed (holder)" in msg and "started 20" in msg
        assert str(lock_path(out)) in msg and "--out" in msg and "\n" not in msg
    finally:
        kill(p)


def test_kill_9_leaves_a_stale_lock_that_is_taken_over_with_a_note(tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = holder_process(out)
    kill(p)  # SIGKILL: no release, the lock file stays behind
    assert lock_path(out).is_file()
    got, note = notes()
    with OutputLock(out, "fnp seek again", note=note):  # type: ignore[arg-type]
        rec = Holder.parse(lock_path(out).read_bytes())
        assert rec is not None and rec.pid == os.getpid()
    assert len(got) == 1 and f"pid {p.pid}" in got[0] and "no longer runs" in got[0]
    assert "fnp seek --preset fixed (holder)" in got[0]
    assert not lock_path(out).exists()


def test_an_empty_stale_lock_file_is_taken_over(tmp_path: Path) -> None:
    # a holder killed between creating the file and writing its details
    lock_path(tmp_path / "out").write_bytes(b"")
    got, note = notes()
    with OutputLock(tmp_path / "out", "x", note=note):  # type: ignore[arg-type]
        pass
    assert got == []  # an empty file says nothing to take over
    lock_path(tmp_path / "out").write_bytes(b"garbage")
    with OutputLock(tmp_path / "out", "x", note=note):  # type: ignore[arg-type]
        pass
    assert len(got) == 1 and "empty lock file" in got[0]


def test_threads_of_one_process_exclude_each_other(tmp_path: Path) -> None:
    out = tmp_path / "out"
    errors: list[BaseException] = []
    inside = threading.Event()
    leave = threading.Event()

    def first() -> None:
        with output_lock(out, "thread 1"):
            inside.set()
            leave.wait(30)

    t = threading.Thread(target=first)
    t.start()
    assert inside.wait(30)
    try:
        OutputLock(out, "thread 2").acquire()
    except OutputLocked as e:
        errors.append(e)
    leave.set()
    t.join()
    assert len(errors) == 1 and "(this process)" in str(errors[0]) and "thread 1" in str(errors[0])
    with output_lock(out, "thread 2 again"):  # free once the first thread is done
        pass
    # the same lock object twice is refused too
    held = OutputLock(out, "x").acquire()
    with pytest.raises(OutputLocked):
        held.acquire()
    held.release()


def test_a_forked_child_neither_keeps_nor_releases_the_lock(tmp_path: Path) -> None:
    """The holder forks a child (a DataLoader worker) and is then killed: the child must
    not keep the lock alive; and a child exiting must not release its parent's lock."""
    out = tmp_path / "out"
    p = holder_process(out, extra=(
        "import os\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    time.sleep(120); os._exit(0)\n"
        "print('child', pid, flush=True)\n"
    ))
    try:
        # the parent still holds it while its child runs
        with pytest.raises(OutputLocked):
            OutputLock(out, "x").acquire()
        kill(p)
        got, note = notes()
        with OutputLock(out, "after the parent died", note=note):  # type: ignore[arg-type]
            pass
        assert len(got) == 1 and f"pid {p.pid}" in got[0]
    finally:
        if p.poll() is None:
            kill(p)
        (child,) = [int(s.split()[1]) for s in p.said if s.startswith("child ")]  # type: ignore[attr-defined]
        os.kill(child, signal.SIGKILL)  # the sleeping child, by its pid
    # in this process: a child that exits (as a forked worker does) leaves the lock held
    with output_lock(out, "parent"):
        pid = os.fork()
        if pid == 0:
            os._exit(0)
        os.waitpid(pid, 0)
        with pytest.raises(OutputLocked):
            OutputLock(out, "y").acquire()
        assert lock_path(out).is_file()


def test_without_flock_a_dead_holder_of_this_host_is_taken_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_flock(fd: int, op: int) -> None:
        raise OSError(errno.EOPNOTSUPP, "Operation not supported")

    monkeypatch.setattr(lk.fcntl, "flock", no_flock)
    out = tmp_path / "out"
    with output_lock(out, "first"):
        with pytest.raises(OutputLocked) as e:
            OutputLock(out, "second").acquire()
        assert f"pid {os.getpid()}" in str(e.value)
    assert not lock_path(out).exists()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock_path(out).write_text(Holder(dead.pid, socket.gethostname(), "fnp seek old", "x").to_json())
    got, note = notes()
    with output_lock(out, "new", note=note):  # type: ignore[arg-type]
        pass
    assert len(got) == 1 and f"pid {dead.pid}" in got[0]
    # another host's lock cannot be checked from here: refused
    lock_path(out).write_text(Holder(dead.pid, "some-other-host", "fnp seek there", "x").to_json())
    with pytest.raises(OutputLocked) as e:
        OutputLock(out, "new").acquire()
    assert "some-other-host" in str(e.value)


def test_lock_beside_a_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError) as e:
        OutputLock(tmp_path / "f" / "out", "x").acquire()
    assert str(tmp_path / "f") in str(e.value)


def test_an_unwritable_parent_puts_the_lock_inside_an_existing_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Root ignores chmod, so the parent's refusal is simulated: creating the lock file
    beside the output raises EACCES, as in a folder of someone else's."""
    real = os.open

    def denied(path: object, flags: int, *a: object) -> int:
        if str(path).endswith(f".out{lk.LOCK_SUFFIX}"):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path, flags, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "open", denied)
    out = tmp_path / "out"
    with pytest.raises(PermissionError) as e:  # no folder yet: nowhere to lock, named
        OutputLock(out, "x").acquire()
    assert f"cannot create the lock file of --out {out}" in str(e.value)
    out.mkdir()
    with output_lock(out, "first") as held:
        assert held.path == out / ".fnp.fnp-lock"
        with pytest.raises(OutputLocked, match="first"):
            OutputLock(out, "second").acquire()
    assert list(out.iterdir()) == []


# ---- fnp.resume ----------------------------------------------------------------------------


def test_settings_diff_names_each_setting_with_old_and_new_value(tmp_path: Path) -> None:
    rec = tmp_path / "r.json"
    s = {"threshold": 0.0, "config": {"min_score": 0.1, "anchors": {"Car": (3.9, 1.6, 1.56)}}}
    check_settings(rec, s, output="dets", hint="HINT")  # no record yet: written
    check_settings(rec, s, output="dets", hint="HINT")  # same settings: fine (tuple == list)
    s2 = {"threshold": 0.9, "config": {"min_score": 0.1, "anchors": {"Car": (3.9, 1.6, 1.5)}}, "new": 1}
    with pytest.raises(ValueError) as e:
        check_settings(rec, s2, output="dets", hint="HINT")
    msg = str(e.value)
    assert msg.startswith("dets: made with other settings") and msg.endswith("; HINT")
    assert "threshold: 0.0 -> 0.9" in msg and "config.anchors.Car: [3.9, 1.6, 1.56] -> [3.9, 1.6, 1.5]" in msg
    assert "new: (not recorded) -> 1" in msg
    assert json.loads(rec.read_text())["threshold"] == 0.0  # the record is kept
    check_settings(rec, s2, output="dets", hint="HINT", overwrite=True)
    assert json.loads(rec.read_text())["threshold"] == 0.9
    rec.write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a settings record"):
        check_settings(rec, s2, output="dets", hint="HINT")
    rec.write_text("{torn")
    with pytest.raises(ValueError, match=str(rec)):
        check_settings(rec, s2, output="dets", hint="HINT")
    long = settings_diff({"h": list(range(40))}, {"h": [0]})
    assert long == ["h: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16... -> [0]"]
    many = {f"k{i}": i for i in range(10)}
    assert len(settings_diff({}, many)) == 10 and settings_diff({"a": {}}, {"a": {}}) == []
    assert settings_diff({"a": {}}, {"a": {"b": 1}}) == ["a.b: (not recorded) -> 1",
                                                         "a: {} -> (not recorded)"]
    with pytest.raises(ValueError) as e:
        check_settings(tmp_path / "r2.json", {}, output="o", hint="H")
        check_settings(tmp_path / "r2.json", many, output="o", hint="H")
    assert "k5: (not recorded) -> 5; and 4 more; H" in str(e.value) and "k6" not in str(e.value)


def test_digests_are_by_content_not_by_path(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text("same")
    b.write_text("same")
    assert file_digest(a, "--dets") == file_digest(b, "--dets")
    b.write_text("sane")
    assert file_digest(a, "--dets") != file_digest(b, "--dets")
    with pytest.raises(FileNotFoundError, match="--dets"):
        file_digest(tmp_path / "nope", "--dets")
    m1, m2 = tmp_path / "m1", tmp_path / "m2"
    for m in (m1, m2):
        (m / "sub").mkdir(parents=True)
        (m / "config.json").write_text("{}")
        (m / "sub" / "w.bin").write_bytes(b"\0" * 100)
    assert folder_digest(m1, "--model") == folder_digest(m2, "--model")
    (m2 / "sub" / "w.bin").write_bytes(b"\0" * 99 + b"\1")
    assert folder_digest(m1, "--model")["sha256"] != folder_digest(m2, "--model")["sha256"]


# ---- fnp seek ------------------------------------------------------------------------------


SEEK = ["seek", str(AVOD), "--frames", "0", "1", "2", "--gt2d"]


def seek_rc(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main([*SEEK, *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def error_line(err: str) -> str:
    last = err.strip().splitlines()[-1].split("\r")[-1]
    assert "Traceback" not in err, err
    return last


def files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())} if d.is_dir() else {}


@needs_data
def test_seek_second_run_on_a_held_out_is_refused_then_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Run A (preset fixed) holds --out and pauses inside its seek; run B (preset reference)
    on the same --out is refused naming A and writes nothing; after A finishes, B is refused
    for its other settings, and a run with A's settings resumes without seeking again."""
    out = tmp_path / "out"
    code = (
        "import sys\n"
        "import fnp.commands.seek as s\n"
        "orig = s._seek_kitti\n"
        "def paused(args, out):\n"
        "    print('locked', flush=True); sys.stdin.readline()\n"
        "    return orig(args, out)\n"
        "s._seek_kitti = paused\n"
        "from fnp.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    a = subprocess.Popen([sys.executable, "-c", code, *SEEK, "--out", str(out), "--preset", "fixed"],
                         env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    assert a.stdout is not None and a.stdin is not None
    try:
        assert a.stdout.readline().strip() == "locked"
        before = files(out)
        rc, _, err = seek_rc(capsys, "--out", str(out), "--preset", "reference")
        msg = error_line(err)
        assert rc == 1 and msg.startswith("fnp seek: error: --out ")
        assert f"pid {a.pid} on host {socket.gethostname()}" in msg and "started 20" in msg
        assert "--preset fixed" in msg and "being written by another fnp run" in msg
        assert files(out) == before  # B wrote nothing
        a.stdin.write("go\n")
        a.stdin.flush()
        a_out, a_err = a.communicate(timeout=600)
    finally:
        if a.poll() is None:
            kill(a)  # type: ignore[arg-type]
    assert a.returncode == 0, a_err
    assert a_out.startswith("fnp seek: 3 frames")
    done = files(out)
    assert json.loads(done["seek_run.json"])["preset"] == "fixed"
    # the resume with other settings is refused, naming the setting, old and new value
    rc, _, err = seek_rc(capsys, "--out", str(out), "--preset", "reference")
    msg = error_line(err)
    assert rc == 1 and 'preset: "fixed" -> "reference"' in msg and "--overwrite" in msg
    assert files(out) == done
    # the same settings resume: nothing sought again, nothing changed
    rc, stdout, err = seek_rc(capsys, "--out", str(out), "--preset", "fixed")
    assert rc == 0, err
    assert stdout.startswith("fnp seek: 0 frames (+3 already written)")
    assert files(out) == done
    assert not lock_path(out).exists()


@needs_data
def test_two_concurrent_seeks_with_different_presets_never_mix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Started together: one wins; the other is refused (by the lock, or, if it came after
    the winner finished, by the settings record); the folder is byte for byte the winner's
    own run."""
    out = tmp_path / "out"
    procs = {
        preset: subprocess.Popen([sys.executable, "-m", "fnp", *SEEK, "--out", str(out), "--preset", preset],
                                 env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for preset in ("fixed", "reference")
    }
    res = {k: (p.communicate(timeout=600), p.returncode) for k, p in procs.items()}
    codes = sorted(rc for _, rc in res.values())
    assert codes == [0, 1], res
    winner = next(k for k, (_, rc) in res.items() if rc == 0)
    loser_err = next(o[1] for _, (o, rc) in res.items() if rc == 1)
    assert "being written by another fnp run" in loser_err or "made with other settings" in loser_err
    alone = tmp_path / "alone"
    rc, _, err = seek_rc(capsys, "--out", str(alone), "--preset", winner)
    assert rc == 0, err
    got, want = files(out), files(alone)
    assert sorted(got) == sorted(want) == ["000000.txt", "000001.txt", "000002.txt", "scores.jsonl",
                                           "seek_run.json"]
    for name in want:
        assert got[name] == want[name], name


@needs_data
def test_seek_records_detections_and_coco_index_by_content(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fnp.data import kitti
    from fnp.detections import ImageDetections, load, write_coco, write_jsonl

    items = []
    for fid in ("000001", "000008"):
        lab = kitti.read_labels(AVOD / "training" / "label_2" / f"{fid}.txt", None)
        keep = [i for i, n in enumerate(lab.names) if n in ("Car", "Pedestrian", "Cyclist")]
        w, h = kitti.image_size(AVOD / "training" / "image_2" / f"{fid}.png")
        items.append(ImageDetections(fid, "image_2", lab.boxes2d[keep], [0.9] * len(keep),
                                     [lab.names[i] for i in keep], w, h))
    jl = tmp_path / "d.jsonl"
    write_jsonl(jl, items)
    write_coco(tmp_path / "r.bbox.json", list(load(jl)), tmp_path / "r.index.json")
    base = ["seek", str(AVOD), "--frames", "1", "8"]

    def run(*argv: str) -> tuple[int, str]:
        rc = cli.main([*base, *argv])
        o, e = capsys.readouterr()
        return rc, (o if rc == 0 else error_line(e))

    out = tmp_path / "out"
    coco = ["--dets", str(tmp_path / "r.bbox.json"), "--coco-index", str(tmp_path / "r.index.json")]
    assert run(*coco, "--out", str(out))[0] == 0
    rec = json.loads((out / "seek_run.json").read_text())
    assert rec["coco_index"] == file_digest(tmp_path / "r.index.json", "x")
    assert rec["dets"] == file_digest(tmp_path / "r.bbox.json", "x") and "path" not in rec["dets"]
    # the same content under other names resumes
    copies = tmp_path / "copies"
    copies.mkdir()
    for n in ("r.bbox.json", "r.index.json"):
        (copies / n).write_bytes((tmp_path / n).read_bytes())
    rc, msg = run("--dets", str(copies / "r.bbox.json"), "--coco-index", str(copies / "r.index.json"),
                  "--out", str(out))
    assert rc == 0 and "0 frames (+2 already written)" in msg
    # another index under the same name (the same images listed under other ids): refused
    idx = json.loads((tmp_path / "r.index.json").read_text())
    (copies / "r.index.json").write_text(json.dumps(idx, indent=2))
    rc, msg = run("--dets", str(copies / "r.bbox.json"), "--coco-index", str(copies / "r.index.json"),
                  "--out", str(out))
    assert rc == 1 and "coco_index.sha256: " in msg and "coco_index.bytes" in msg
    # a detection file changed in place (same path, same size, new mtime or not): refused
    out2 = tmp_path / "out2"
    assert run("--dets", str(jl), "--out", str(out2))[0] == 0
    text = jl.read_text()
    st = jl.stat()
    jl.write_text(text.replace("0.9", "0.8", 1))
    os.utime(jl, ns=(st.st_atime_ns, st.st_mtime_ns))
    rc, msg = run("--dets", str(jl), "--out", str(out2))
    assert rc == 1 and "dets.sha256: " in msg and "--overwrite" in msg
    assert run("--dets", str(jl), "--out", str(out2), "--overwrite")[0] == 0


# ---- every command that writes an output refuses a held one ----------------------------------


def _commands(tmp: Path) -> dict[str, tuple[list[str], Path]]:
    out = tmp / "out"
    return {
        "seek": (["seek", str(AVOD), "--out", str(out)], out),
        "export": (["export", str(tmp), "--format", "kitti", "--infos", str(tmp / "i.pkl"), "--novel", "Car",
                    "--out", str(out)], out),
        "export-db": (["export", str(tmp), "--format", "openpcdet", "--infos", str(tmp / "i.pkl"), "--novel",
                       "Car", "--out", str(tmp / "x.pkl")], tmp / "gt_database_fnp"),
        "relabel": (["relabel", "--data", f"kitti:{AVOD}", "--predictions", str(tmp), "--pseudo-labels",
                     str(tmp), "--classes", "Car", "--novel", "Car", "--out", str(out)], out),
        "infos": (["infos", "--kitti", str(AVOD), "--format", "openpcdet", "--out", str(tmp / "i.pkl")],
                  tmp / "i.pkl"),
        "detect": (["detect", str(AVOD), "--model", str(tmp / "m"), "--out", str(tmp / "d.jsonl")],
                   tmp / "d.jsonl"),
        "train": (["train", "--out", str(out)], out),
        "predict": (["predict", str(tmp / "ckpt.pt"), "--frames", "0", "--out", str(out)], out),
    }


@needs_data
@pytest.mark.parametrize("name", list(_commands(Path("/x"))))
def test_every_writing_command_refuses_a_held_output(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv, target = _commands(tmp_path)[name]
    if name in ("train", "predict", "detect"):
        pytest.importorskip("torch")
    with output_lock(target, "fnp other run"):
        before = sorted(p.name for p in tmp_path.iterdir())
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc == 1, err
        msg = error_line(err)
        assert "being written by another fnp run" in msg and "fnp other run" in msg, msg
        assert sorted(p.name for p in tmp_path.iterdir()) == before


@needs_data
def test_the_cli_records_its_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str] = []
    real = lk.OutputLock.acquire

    def spy(self: OutputLock) -> OutputLock:
        seen.append(self.holder.command)
        return real(self)

    monkeypatch.setattr(lk.OutputLock, "acquire", spy)
    assert cli.main(["seek", str(AVOD), "--frames", "8", "--out", str(tmp_path / "o y")]) == 0
    assert seen == [f"fnp seek {AVOD} --frames 8 --out '{tmp_path / 'o y'}'"]


def test_holder_parse_tolerates_junk() -> None:
    assert Holder.parse(b"") is None and Holder.parse(b"\xff") is None and Holder.parse(b"[1]") is None
    assert Holder.parse(b'{"pid": "x"}') is None
    h = Holder(1, "h", "c", "t")
    assert Holder.parse(h.to_json().encode()) == h


# ---- fnp detect: settings record and a streamed resume (items 7 and 10) -----------------------


@pytest.fixture(scope="module")
def owlvit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    import torch

    from fnp.detect2d import save_random_detector

    torch.set_num_threads(1)
    return save_random_detector("owlvit", tmp_path_factory.mktemp("m") / "owlvit", ["car", "person"], seed=1)


def detect(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str]:
    rc = cli.main(["detect", str(AVOD), "--classes", "Car", "Pedestrian", "--threads", "1",
                   "--device", "cpu", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, (out if rc == 0 else error_line(err))


@needs_data
def test_detect_resume_under_other_settings_is_refused(
    owlvit: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 27 item 7's reproducer: a --threshold 0.0 file resumed under --threshold 0.9."""
    from fnp.commands.detect import settings_record

    out = tmp_path / "dets.jsonl"
    rc, msg = detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000", "--threshold", "0.0")
    assert rc == 0, msg
    first = out.read_bytes()
    rec = json.loads(settings_record(out).read_text())
    assert rec["threshold"] == 0.0 and rec["dtype"] == "float32" and rec["model"]["files"] >= 2
    assert list(rec["prompts"]) == ["Car", "Pedestrian"] and rec["max_per_image"] == 300
    # other settings: refused, naming the setting, its old and its new value; nothing appended
    for extra, want in [
        (["--threshold", "0.9"], "threshold: 0.0 -> 0.9"),
        (["--threshold", "0.0", "--nms", "0.3"], "nms_iou: 0.5 -> 0.3"),
        (["--threshold", "0.0", "--max-per-image", "5"], "max_per_image: 300 -> 5"),
        (["--threshold", "0.0", "--dtype", "bfloat16"], 'dtype: "float32" -> "bfloat16"'),
        (["--threshold", "0.0", "--class-threshold", "Car=0.5"],
         "class_thresholds.Car: (not recorded) -> 0.5"),
    ]:
        rc, msg = detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000", "000001", *extra)
        assert rc == 1 and want in msg and "a new --out" in msg, (extra, msg)
        assert out.read_bytes() == first
    vocab = tmp_path / "vocab.json"
    vocab.write_text(json.dumps({"Car": ["automobile"], "Pedestrian": ["person"]}))
    rc, msg = detect(capsys, "--model", owlvit, "--out", out, "--threshold", "0.0", "--vocab", vocab)
    assert rc == 1 and "prompts.Car" in msg
    # the model by content: an identical copy elsewhere resumes, a changed one is refused
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(owlvit, copy)
    rc, msg = detect(capsys, "--model", copy, "--out", out, "--frames", "000000", "000001",
                     "--threshold", "0.0")
    assert rc == 0 and "1 images detected (1 already in" in msg, msg
    both = out.read_bytes()
    assert both.startswith(first)
    cfg = json.loads((copy / "config.json").read_text())
    (copy / "config.json").write_text(json.dumps(cfg, indent=3))
    rc, msg = detect(capsys, "--model", copy, "--out", out, "--threshold", "0.0", "--frames", "000002")
    assert rc == 1 and "model.sha256: " in msg
    assert out.read_bytes() == both


@needs_data
def test_detect_refuses_a_file_without_a_settings_record(
    owlvit: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fnp.commands.detect import settings_record

    out = tmp_path / "dets.jsonl"
    assert detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000")[0] == 0
    full = out.read_bytes()
    settings_record(out).unlink()  # e.g. a file of an fnp that did not record settings
    rc, msg = detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000", "000001")
    assert rc == 1 and "no record of the settings" in msg and str(settings_record(out)) in msg
    assert out.read_bytes() == full
    # an empty file (killed before its first line) holds nothing to mix: a fresh run
    out.write_bytes(b"")
    assert detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000")[0] == 0
    assert out.read_bytes() == full and settings_record(out).is_file()
    # a record left from a deleted file's run does not block a new run with other settings
    out.unlink()
    assert detect(capsys, "--model", owlvit, "--out", out, "--frames", "000000", "--threshold", "0.5")[0] == 0
    assert json.loads(settings_record(out).read_text())["threshold"] == 0.5


def _resume_rss(path: Path) -> tuple[int, str, int]:
    """`resume_jsonl` of ``path`` in a fresh process: (exit code, stderr, peak RSS in MB:
    ``VmHWM``, which starts afresh at exec, unlike ``ru_maxrss``, which a forked child
    inherits from this test process)."""
    code = (
        "import sys\n"
        "from fnp.detections import resume_jsonl\n"
        "def peak():\n"
        "    for ln in open('/proc/self/status'):\n"
        "        if ln.startswith('VmHWM:'):\n"
        "            return int(ln.split()[1]) // 1024\n"
        "try:\n"
        f"    resume_jsonl({str(path)!r})\n"
        "except ValueError as e:\n"
        "    print(e, file=sys.stderr)\n"
        "    print(peak())\n"
        "    sys.exit(1)\n"
        "print(peak())\n"
    )
    r = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=300)
    return r.returncode, r.stderr.strip(), int(r.stdout.strip().splitlines()[-1])


def test_detect_resume_streams_with_a_bounded_line(tmp_path: Path) -> None:
    """Issue 27 item 10: ``fnp detect``'s resume read its whole --out (a 1 GB sparse file
    cost > 1 GB of memory and was then truncated to nothing as one torn line)."""
    from fnp.detections import MAX_LINE_BYTES

    base = _resume_rss(tmp_path / "absent.jsonl")[2]  # the interpreter and imports
    assert 0 < base < 500
    p = tmp_path / "sparse.jsonl"
    with p.open("wb") as f:
        f.truncate(1 << 30)  # 1 GB of holes, no newline
    rc, err, mb = _resume_rss(p)
    assert rc == 1 and "sparse.jsonl: line 1: longer than" in err
    assert mb - base < 4 * MAX_LINE_BYTES / 2**20, (mb, base)
    assert p.stat().st_size == 1 << 30  # refused, not "repaired" into an empty file


def test_resume_cuts_only_a_torn_last_line(tmp_path: Path) -> None:
    from fnp.detections import resume_jsonl

    good = [json.dumps({"frame": str(i), "camera": "image_2", "boxes": [[1, 2, 3, 4]], "scores": [0.5],
                        "labels": ["Car"]}) + "\n" for i in range(3)]
    p = tmp_path / "d.jsonl"
    whole = "".join(good).encode()
    # (tail after three good lines, what is kept of it): none; torn without a newline;
    # a complete-looking but broken line (the disk filled up); invalid UTF-8; blank lines
    for tail, kept in [(b"", b""), (good[0][:20].encode(), b""), (b'{"frame": "x", "boxes": [[1, \n', b""),
                       (b"\xff\n", b""), (b"\n\n", b"\n\n")]:
        p.write_bytes(whole + tail)
        assert len(resume_jsonl(p)) == 3
        assert p.read_bytes() == whole + kept, tail
    # a bad line before the last is an error, and nothing is cut
    bad = good[0] + "not json\n" + good[1] + good[2][:10]
    p.write_text(bad)
    with pytest.raises(ValueError, match=r"d\.jsonl: line 2"):
        resume_jsonl(p)
    assert p.read_text() == bad
    # a folder is a clear error
    with pytest.raises(IsADirectoryError, match=str(tmp_path)):
        resume_jsonl(tmp_path)
