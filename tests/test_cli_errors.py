"""Every user-caused failure of ``fnp seek`` / ``fnp eval`` is one line
``fnp CMD: error: ...`` naming the file, exit code 1, never a traceback
(issue 16 items 6 and 7).

The KITTI cases run on frame 000000 of ``../shared/data/kitti/avod`` (linked
into a temporary folder, then one file replaced by a corrupt one) and skip when
the data are absent; the nuScenes info-file cases craft their files and always
run.
"""

from __future__ import annotations

import errno
import json
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fnp import cli

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI = DATA / "kitti" / "avod" / "training"
INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800"
needs_data = pytest.mark.skipif(
    not KITTI.is_dir(), reason=f"real data not found at {KITTI} (shared/data is absent)"
)
FRAME = "000000"
FOLDERS = {"calib": ".txt", "image_2": ".png", "label_2": ".txt", "velodyne": ".bin"}


def error_line(cmd: str, rc: int, err: str) -> str:
    """The single ``fnp CMD: error:`` line of stderr (progress bars aside)."""
    assert "Traceback" not in err, err
    assert rc == 1, (rc, err)
    # tqdm redraws with \r; its bar is not part of the message
    lines = [s.strip() for s in re.split(r"[\r\n]", err) if s.strip()]
    errors = [s for s in lines if f"fnp {cmd}: error: " in s]
    assert len(errors) == 1, err
    msg = errors[0][errors[0].index(f"fnp {cmd}: error: ") :]
    assert "\n" not in msg
    return msg


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def kitti(tmp_path: Path) -> Path:
    """A one-frame KITTI folder (links to the real files): ``<tmp>/kitti/training``."""
    split = tmp_path / "kitti" / "training"
    for folder, ext in FOLDERS.items():
        (split / folder).mkdir(parents=True)
        (split / folder / f"{FRAME}{ext}").symlink_to(KITTI / folder / f"{FRAME}{ext}")
    return split


def _replace(split: Path, folder: str, data: bytes) -> Path:
    p = split / folder / f"{FRAME}{FOLDERS[folder]}"
    p.unlink()
    p.write_bytes(data)
    return p


def _real(folder: str) -> bytes:
    return (KITTI / folder / f"{FRAME}{FOLDERS[folder]}").read_bytes()


# ---- fnp seek: where the output goes -----------------------------------------------------------


@needs_data
def test_seek_works_on_the_linked_frame(kitti, tmp_path, capsys):
    # the baseline the failures below depart from
    rc, out, err = run(capsys, "seek", str(kitti.parent), "--out", str(tmp_path / "out"))
    assert rc == 0, err
    assert (tmp_path / "out" / f"{FRAME}.txt").is_file()


@needs_data
def test_seek_out_is_a_file(kitti, tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("not a folder")
    msg = error_line("seek", *run(capsys, "seek", str(kitti.parent), "--out", str(f))[::2])
    assert str(f) in msg and "not a folder" in msg
    assert f.read_text() == "not a folder"


@needs_data
def test_seek_out_under_a_file(kitti, tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("x")
    out = f / "sub"
    msg = error_line("seek", *run(capsys, "seek", str(kitti.parent), "--out", str(out))[::2])
    assert str(out) in msg and "Not a directory" in msg


@needs_data
@pytest.mark.skipif(os.geteuid() == 0, reason="running as root: chmod does not stop root writing")
def test_seek_out_not_writable_chmod(kitti, tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        msg = error_line("seek", *run(capsys, "seek", str(kitti.parent), "--out", str(out))[::2])
    finally:
        out.chmod(0o700)
    assert str(out) in msg and "Permission denied" in msg


def _sys_is_read_only() -> bool:
    try:
        (Path("/sys") / ".fnp-probe").write_bytes(b"")
    except OSError:
        return True
    os.unlink("/sys/.fnp-probe")  # pragma: no cover - a writable /sys: skip
    return False


@needs_data
@pytest.mark.skipif(not Path("/sys").is_dir() or not _sys_is_read_only(),
                    reason="needs a folder even root cannot write (/sys)")
@pytest.mark.parametrize("out", ["/sys", "/sys/fnp-out"])
def test_seek_out_not_writable_even_for_root(kitti, capsys, out):
    # /sys itself: the result file cannot be created; /sys/fnp-out: the folder cannot
    msg = error_line("seek", *run(capsys, "seek", str(kitti.parent), "--out", out)[::2])
    assert out in msg


@needs_data
def test_seek_full_disk_keeps_the_old_result(kitti, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    old = out / f"{FRAME}.txt"
    old.write_text("the previous run's result\n")

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    rc, _, err = run(capsys, "seek", str(kitti.parent), "--out", str(out))
    monkeypatch.undo()
    msg = error_line("seek", rc, err)
    assert "No space left on device" in msg and str(out) in msg  # names the file it wrote
    # atomic: the old file is whole, no temporary is left
    assert old.read_text() == "the previous run's result\n"
    assert [p.name for p in out.iterdir()] == [old.name]


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
def test_seek_full_disk_nuscenes_json(tmp_path, capsys, monkeypatch):
    # the nuScenes JSON results go through fnp.io too
    out = tmp_path / "out"

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    rc, _, err = run(capsys, "seek", "--nuscenes", str(INFO.with_suffix(".json")), "--out", str(out))
    monkeypatch.undo()
    msg = error_line("seek", rc, err)
    assert "No space left on device" in msg and f"{out}{os.sep}" in msg and msg.endswith(".json'")
    assert list(out.iterdir()) == []


# ---- fnp seek: corrupt KITTI inputs ------------------------------------------------------------


CORRUPT_KITTI = {
    "calib binary": ("calib", lambda: b"\xff\xfe\x00\x01garbage", "not a utf-8 text file"),
    "calib truncated": ("calib", lambda: _real("calib")[:300], "expected"),
    "calib not a number": ("calib", lambda: _real("calib").replace(b"P2: ", b"P2: x"), "P2"),
    "calib empty": ("calib", lambda: b"", "expected P2"),
    "label binary": ("label_2", lambda: b"\xff\xfe\x00\x01garbage", "not a utf-8 text file"),
    "label short row": ("label_2", lambda: b"Car 0 0 0 1 2 3\n", "columns"),
    "label not a number": ("label_2", lambda: _real("label_2").replace(b"0.00", b"abc", 1), ":1:"),
    "png truncated": ("image_2", lambda: _real("image_2")[:10], "not a PNG"),
    "png not a png": ("image_2", lambda: b"GIF89a" + bytes(40), "not a PNG"),
    "velodyne not whole points": ("velodyne", lambda: _real("velodyne")[:1001], "bytes"),
}


@needs_data
@pytest.mark.parametrize("case", sorted(CORRUPT_KITTI))
def test_seek_corrupt_kitti_file(kitti, tmp_path, capsys, case):
    folder, data, want = CORRUPT_KITTI[case]
    bad = _replace(kitti, folder, data())
    msg = error_line("seek", *run(capsys, "seek", str(kitti.parent), "--out", str(tmp_path / "o"))[::2])
    assert str(bad) in msg and want in msg, msg


# ---- fnp seek --nuscenes: corrupt info files (crafted: always run) --------------------------


def _info_cases(tmp: Path) -> dict[str, tuple[Path, str]]:
    good = {"metainfo": {}, "data_list": [{"token": "t", "lidar_points": {"lidar_path": "x.bin"}}]}
    blob = pickle.dumps(good)
    cases = {
        "pkl truncated": ("a.pkl", blob[: len(blob) // 2], "truncated or corrupt"),
        "pkl empty": ("b.pkl", b"", "truncated or corrupt"),
        "pkl garbage": ("c.pkl", b"\x80\x05garbage", "truncated or corrupt"),
        "pkl a list": ("d.pkl", pickle.dumps([1, 2]), "not a known format"),
        "pkl data_list not a list": ("e.pkl", pickle.dumps({"data_list": 5}), "'data_list' list"),
        "json truncated": ("f.json", json.dumps(good).encode()[:30], "not valid JSON"),
        "json binary": ("g.json", b"\xff\xfe{}", "not a utf-8 text file"),
        "json missing keys": ("h.json", json.dumps({"metainfo": {"dataset": "nuscenes"},
                                                   "data_list": [{"foo": 1}]}).encode(),
                              "entry 0 has no 'lidar_points'"),
        "json wrong types": ("i.json", json.dumps({"metainfo": {"dataset": "nuscenes"},
                                                  "data_list": [{"lidar_points": 3}]}).encode(),
                             "entry 0 has no"),
    }
    out = {}
    for name, (fname, data, want) in cases.items():
        p = tmp / fname
        p.write_bytes(data)
        out[name] = (p, want)
    return out


@pytest.mark.parametrize(
    "case",
    ["pkl truncated", "pkl empty", "pkl garbage", "pkl a list", "pkl data_list not a list",
     "json truncated", "json binary", "json missing keys", "json wrong types"],
)
def test_seek_corrupt_info_file(tmp_path, capsys, case):
    path, want = _info_cases(tmp_path)[case]
    msg = error_line("seek", *run(capsys, "seek", "--nuscenes", str(path), "--out", str(tmp_path / "o"))[::2])
    assert str(path) in msg and want in msg, msg


@pytest.mark.skipif(not INFO.with_suffix(".pkl").is_file(), reason=f"real data not found at {INFO}.pkl")
@pytest.mark.parametrize("suffix", [".pkl", ".json"])
def test_seek_truncated_real_info_file(tmp_path, capsys, suffix):
    real = INFO.with_suffix(suffix).read_bytes()
    p = tmp_path / f"info{suffix}"
    p.write_bytes(real[: len(real) // 3])
    msg = error_line("seek", *run(capsys, "seek", "--nuscenes", str(p), "--out", str(tmp_path / "o"))[::2])
    assert str(p) in msg and "truncated or corrupt" in msg


# ---- fnp eval ---------------------------------------------------------------------------------


@pytest.fixture
def predictions(kitti, tmp_path, capsys) -> Path:
    out = tmp_path / "pred"
    rc, _, err = run(capsys, "seek", str(kitti.parent), "--out", str(out))
    assert rc == 0, err
    return out


@needs_data
def test_eval_works_on_the_linked_frame(kitti, predictions, capsys):
    rc, out, err = run(capsys, "eval", str(predictions), str(kitti))
    assert rc == 0, err
    assert "1 frames, 1 prediction files" in out


CORRUPT_EVAL = {
    "prediction binary": ("pred", b"\xff\xfe\x00\x01", "not a utf-8 text file"),
    "prediction short row": ("pred", b"Car 0 0 0 1 2 3\n", "columns"),
    "prediction nan": ("pred", b"Car 0 0 0 1 2 3 4 1 1 1 1 1 nan 0 0.5\n", "non-finite"),
    "gt binary": ("label_2", b"\xff\xfe\x00\x01", "not a utf-8 text file"),
    "gt short row": ("label_2", b"Car 1 2\n", "columns"),
    "calib binary": ("calib", b"\xff\xfe\x00\x01", "not a utf-8 text file"),
    "calib truncated": ("calib", b"P0: 1 2 3\n", "expected P2"),
}


@needs_data
@pytest.mark.parametrize("case", sorted(CORRUPT_EVAL))
def test_eval_corrupt_file(kitti, predictions, capsys, case):
    where, data, want = CORRUPT_EVAL[case]
    if where == "pred":
        bad = predictions / f"{FRAME}.txt"
        bad.write_bytes(data)
    else:
        bad = _replace(kitti, where, data)
    msg = error_line("eval", *run(capsys, "eval", str(predictions), str(kitti))[::2])
    assert str(bad) in msg and want in msg, msg


@needs_data
def test_eval_prediction_folder_is_a_file(kitti, tmp_path, capsys):
    f = tmp_path / "pred.txt"
    f.write_text("x")
    msg = error_line("eval", *run(capsys, "eval", str(f), str(kitti))[::2])
    assert str(f) in msg


# ---- the real process: stderr is one line, exit code 1 ------------------------------------------


def _fnp(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-m", "fnp", *argv], capture_output=True, text=True,
                          env=env, timeout=120)


def test_subprocess_corrupt_info_file(tmp_path):
    p = tmp_path / "info.pkl"
    p.write_bytes(pickle.dumps({"data_list": []})[:7])
    r = _fnp("seek", "--nuscenes", str(p), "--out", str(tmp_path / "o"))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"fnp seek: error: {p}")


@needs_data
def test_subprocess_out_is_a_file(kitti, tmp_path):
    f = tmp_path / "results"
    f.write_text("x")
    r = _fnp("seek", str(kitti.parent), "--out", str(f))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert error_line("seek", r.returncode, r.stderr).endswith(f"'{f}'")


@needs_data
def test_subprocess_corrupt_calib_in_eval(kitti, predictions):
    bad = _replace(kitti, "calib", b"\x00\xff" * 8)
    r = _fnp("eval", str(predictions), str(kitti))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(bad) in error_line("eval", r.returncode, r.stderr)


# ---- any damage to a real info file: success or one line naming it ----------------------------

_JUNK = [None, "x", 0, -1, 50, 7.5, 1e300, float("nan"), [], {}, [1, 2], [[1, 2], [3]], True, 10**30]


def _paths(o, p=()):
    yield p
    if isinstance(o, dict):
        for k, v in o.items():
            yield from _paths(v, (*p, k))
    elif isinstance(o, list):
        for i, v in enumerate(o[:3]):
            yield from _paths(v, (*p, i))


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
@pytest.mark.parametrize("junk", [None, 7.5, [1, 2], {}, ""])
def test_seek_info_with_a_damaged_lidar_path_names_the_info_file(tmp_path, capsys, junk):
    """The property below found it: ``lidar_points.lidar_path`` set to null read as the file
    ``samples/LIDAR_TOP/None``, and the error named that file, not the info's field."""
    doc = json.loads(INFO.with_suffix(".json").read_text())
    doc["data_list"][0]["lidar_points"]["lidar_path"] = junk
    (tmp_path / "samples").symlink_to(INFO.parent / "samples")
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    rc, _, err = run(capsys, "seek", "--nuscenes", str(info), "--out", str(tmp_path / "out"))
    line = error_line("seek", rc, err)
    assert str(info) in line and "'lidar_path' must be a non-empty string" in line, line


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
@pytest.mark.parametrize("junk", ["x", 7, [1, 2], {"CAM_FRONT": "x"}, {"CAM_FRONT": [3]}])
def test_seek_a_damaged_cam_instances(tmp_path, capsys, junk):
    """A keyframe's ``cam_instances`` that is not a mapping camera -> list of entries (the
    damaged-info property found ``"x"``: an AttributeError traceback) is one error line naming
    the info file, the entry and the field."""
    doc = json.loads(INFO.with_suffix(".json").read_text())
    doc["data_list"][0]["cam_instances"] = junk
    (tmp_path / "samples").symlink_to(INFO.parent / "samples")
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    rc = cli.main(["seek", "--nuscenes", str(info), "--out", str(tmp_path / "out")])
    line = error_line("seek", rc, capsys.readouterr().err)
    assert str(info) in line and "entry 0" in line and "cam_instances" in line, line


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
def test_seek_any_damaged_info_entry(tmp_path_factory):
    """Property: replace or delete any one node of the real info JSON (types, NaN, huge
    numbers, ragged lists, out-of-range labels): ``fnp seek --nuscenes`` either works or
    exits 1 with one line naming the info file, never with another exception."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    base = json.loads(INFO.with_suffix(".json").read_text())
    nodes = [p for p in _paths(base) if p]
    d = tmp_path_factory.mktemp("info")
    (d / "samples").symlink_to(INFO.parent / "samples")
    info = d / "info.json"

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    @given(i=st.integers(0, len(nodes) - 1), delete=st.booleans(), junk=st.sampled_from(_JUNK))
    def check(i, delete, junk):
        doc = json.loads(json.dumps(base))
        *head, last = nodes[i]
        parent = doc
        for k in head:
            parent = parent[k]
        if delete and isinstance(parent, dict):
            del parent[last]
        else:
            parent[last] = junk
        info.write_text(json.dumps(doc))
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            # --overwrite: each example is another info file (seek_run.json records its sha256)
            rc = cli.main(["seek", "--nuscenes", str(info), "--out", str(d / "out"), "--overwrite"])
        if rc != 0:
            assert str(info) in error_line("seek", rc, err.getvalue())

    check()


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
@pytest.mark.parametrize("path, junk, want", [
    # what the damaged-info property found once each run sought its own info file
    (("data_list", 0, "ego2global", 0, 0), 0, "ego2global is not a rigid transform"),
    (("data_list", 0, "cam_instances", "CAM_FRONT", 0, "bbox", 2), float("nan"), "'bbox' is not finite"),
    (("data_list", 0, "cam_instances", "CAM_FRONT", 0, "bbox", 2), 1e300, "'bbox' is not finite in float32"),
    (("data_list", 0, "cam_instances", "CAM_FRONT", 0, "bbox_label_3d"), 50, "'bbox_label_3d' must be"),
    (("data_list", 0, "images", "CAM_FRONT", "cam2img", 0, 0), 1e300, "lidar_to_image = K @ lidar_to_cam"),
])
def test_seek_damaged_info_examples_name_the_file(tmp_path, capsys, path, junk, want):
    """Issue 27 item 11: these reached the search (or an IndexError) without the info
    file's name: ``boxes2d: expected finite values``, ``ego2global: the rotation part is
    not a proper rotation`` at the results, ``lidar_to_image: ... singular``."""
    doc = json.loads(INFO.with_suffix(".json").read_text())
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = junk
    (tmp_path / "samples").symlink_to(INFO.parent / "samples")
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    rc, _, err = run(capsys, "seek", "--nuscenes", str(info), "--out", str(tmp_path / "out"))
    msg = error_line("seek", rc, err)
    assert str(info) in msg and "sample 0" in msg and want in msg, msg


_TOKENS = ["nan", "inf", "-inf", "1e300", "-1e300", "-1", "0", "abc", "", "1e-300", "99999999999",
           "Car", "DontCare", "3.5"]


@needs_data
@pytest.mark.parametrize("folder, row, col, tok, want", [
    # what the damaged-KITTI property found once each example was sought (issue 27 item 11)
    ("calib", 2, 1, "1e300", "lidar_to_image"),  # P2's fx: the projection overflows
    ("label_2", 0, 6, "-1", "object 1 (Pedestrian): its 2D box"),  # x2 < x1
    ("label_2", 0, 6, "1e300", "beyond float32"),
    ("label_2", 0, 6, "99999999999", None),  # a box reaching 1e11 px: sought (NMS per group)
])
def test_seek_damaged_kitti_examples(tmp_path, capsys, folder, row, col, tok, want):
    split = tmp_path / "training"
    for f, ext in FOLDERS.items():
        (split / f).mkdir(parents=True)
        if f != folder:
            (split / f / f"{FRAME}{ext}").symlink_to(KITTI / f / f"{FRAME}{ext}")
    rows = [line.split(" ") for line in (KITTI / folder / f"{FRAME}.txt").read_text().splitlines()]
    rows[row][col] = tok
    bad = split / folder / f"{FRAME}.txt"
    bad.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    rc, out, err = run(capsys, "seek", str(tmp_path), "--out", str(tmp_path / "out"))
    if want is None:
        assert rc == 0, err
    else:
        msg = error_line("seek", rc, err)
        assert str(bad) in msg and want in msg, msg


@needs_data
@pytest.mark.parametrize("folder", ["calib", "label_2"])
def test_seek_any_damaged_kitti_token(tmp_path_factory, folder):
    """Property: replace up to three whitespace-separated tokens of the real calib or
    label file with junk (NaN, inf, huge, empty, words): ``fnp seek`` either works
    or exits 1 with one line naming the damaged file, never another exception."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    real = (KITTI / folder / f"{FRAME}.txt").read_text().splitlines()
    rows = [line.split(" ") for line in real]
    cells = [(r, c) for r, row in enumerate(rows) for c in range(len(row))]
    d = tmp_path_factory.mktemp("kitti")
    split = d / "training"
    for f, ext in FOLDERS.items():
        (split / f).mkdir(parents=True)
        if f != folder:
            (split / f / f"{FRAME}{ext}").symlink_to(KITTI / f / f"{FRAME}{ext}")
    bad = split / folder / f"{FRAME}.txt"

    @settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))
    @given(edits=st.lists(st.tuples(st.sampled_from(cells), st.sampled_from(_TOKENS)),
                          min_size=1, max_size=3))
    def check(edits):
        doc = [list(row) for row in rows]
        for (r, c), tok in edits:
            doc[r][c] = tok
        bad.write_text("\n".join(" ".join(row) for row in doc) + "\n")
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            # --overwrite: each example is sought (a resume would keep the first result)
            rc = cli.main(["seek", str(d), "--out", str(d / "out"), "--overwrite"])
        if rc != 0:
            assert str(bad) in error_line("seek", rc, err.getvalue())

    check()


# ---- resuming over damaged results of an earlier run ------------------------------------------


@pytest.mark.skipif(not INFO.with_suffix(".json").is_file(), reason=f"real data not found at {INFO}.json")
@pytest.mark.parametrize("damage", ["torn", "old version", "not an object"])
def test_seek_resume_over_a_damaged_sample_result(tmp_path, capsys, damage):
    out = tmp_path / "out"
    argv = ["seek", "--nuscenes", str(INFO.with_suffix(".json")), "--out", str(out)]
    rc, _, err = run(capsys, *argv)
    assert rc == 0, err
    (doc,) = [p for p in out.glob("*.json") if p.name not in ("seek_run.json", "results_nusc.json")]
    text = doc.read_text()
    doc.write_text({"torn": text[: len(text) // 2], "old version": '{"token": "t", "valid": []}',
                    "not an object": "[1, 2]"}[damage])
    msg = error_line("seek", *run(capsys, *argv)[::2])  # the sample is resumed: its file is read back
    assert str(doc) in msg and "--overwrite" in msg, msg
    rc, _, err = run(capsys, *argv, "--overwrite")
    assert rc == 0, err


def test_read_scores_names_a_bad_record(tmp_path):
    from fnp.data.seekdir import SCORES_FILE, read_scores

    (tmp_path / SCORES_FILE).write_text('{"frame": "000000", "labels": []}\n{"labels": []}\n{"frame": 1}\n')
    with pytest.raises(ValueError, match=rf"{SCORES_FILE}:2: not a {SCORES_FILE} record"):
        read_scores(tmp_path)


# issue 26 point 8: errors that pointed the wrong way


def test_seek_split_of_a_missing_folder_names_the_folder(tmp_path, capsys):
    """``fnp seek /missing --split val`` said ``KITTI split 'val' not found; tried ...``
    (the same path twice): the folder is what is missing."""
    missing = tmp_path / "nope"
    rc, _, err = run(capsys, "seek", str(missing), "--gt2d", "--split", "val", "--out", str(tmp_path / "o"))
    assert error_line("seek", rc, err) == f"fnp seek: error: KITTI folder not found: {missing}"


def test_missing_split_lists_each_place_once(tmp_path):
    from fnp.data import kitti

    (tmp_path / "calib").mkdir()
    with pytest.raises(FileNotFoundError) as e:
        kitti.read_image_sets(tmp_path, "val")
    tried = str(e.value).split("; tried ", 1)[1].split(", ")
    assert len(tried) == len(set(tried)) == 2, tried  # root/ImageSets, root/../ImageSets
    assert str(tmp_path / "ImageSets" / "val.txt") in tried
    with pytest.raises(FileNotFoundError, match="KITTI folder not a folder: "):
        kitti.read_image_sets(_a_file(tmp_path), "val")


def _a_file(tmp: Path) -> Path:
    f = tmp / "a_file"
    f.write_text("")
    return f


def test_checkpoint_that_is_a_folder_says_so(tmp_path):
    """``checkpoint not found: DIR`` when DIR exists and is a folder (a run folder)."""
    pytest.importorskip("torch", reason="fnp[train] (torch) is not installed")
    from fnp.checkpoint import load_checkpoint

    with pytest.raises(IsADirectoryError, match=r"is a folder, not a checkpoint file \(fnp train writes"):
        load_checkpoint(tmp_path)
    (tmp_path / "ckpt.pt").write_bytes(b"")
    with pytest.raises(IsADirectoryError, match=re.escape(f"(pass {tmp_path / 'ckpt.pt'})")):
        load_checkpoint(tmp_path)
    with pytest.raises(FileNotFoundError, match="checkpoint not found: "):
        load_checkpoint(tmp_path / "missing.pt")
