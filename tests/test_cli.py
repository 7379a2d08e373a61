"""The ``fnp`` command line: the subcommand registry and ``fnp seek`` on the real
KITTI frames and the nuScenes sample of shared/data."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fnp
from fnp import cli
from fnp.data import kitti
from fnp.data.seekdir import kitti_result_lines, read_scores
from fnp.seeker import SeekerConfig, with_gt2d

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
needs_data = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)"
)

SUMMARY = re.compile(
    r"^fnp seek: (?P<frames>\d+) frames(?: \(\+(?P<resumed>\d+) already written\))?, "
    r"(?P<boxes>\d+) 2D boxes, (?P<skipped>\d+) skipped.*, (?P<valid>\d+) valid 3D boxes, "
    r"invalid: (?P<invalid>[^;]*?)(?:; (?P<notes>.*))?, (?P<rate>[\d.]+) frames/s, (?P<secs>[\d.]+) s$"
)


def run_seek(capsys, *argv: str) -> tuple[int, re.Match[str], str]:
    rc = cli.main(["seek", *argv])
    out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    assert rc == 0, err
    assert len(lines) == 1, out  # one summary line on stdout, progress on stderr
    m = SUMMARY.match(lines[0])
    assert m, lines[0]
    return rc, m, err


# ---- dispatcher -----------------------------------------------------------------------------


def test_every_command_module_has_the_protocol():
    import importlib

    for name, (mod, help_) in cli.COMMANDS.items():
        m = importlib.import_module(mod)
        assert callable(m.add_arguments) and callable(m.run), name
        assert help_, name


def test_help_imports_no_command_module():
    code = (
        "import sys, contextlib, io\n"
        "from fnp import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        "        cli.main(['--help'])\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(sorted(m for m in sys.modules"
        " if m.startswith('fnp.commands.') or m in ('torch', 'fnp.train')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_user_errors_are_one_line(tmp_path, capsys, monkeypatch):
    import types

    def run(args: argparse.Namespace) -> int:
        raise {"os": PermissionError(13, "Permission denied", str(tmp_path)),
               "value": ValueError("boxes: expected shape (M, 7), got (3, 6)"),
               "dep": __import__("fnp.deps").deps.MissingDependency("torch", "train", "fnp x")}[args.kind]

    mod = types.SimpleNamespace(add_arguments=lambda p: p.add_argument("kind"), run=run)
    monkeypatch.setitem(cli.COMMANDS, "hello_test", ("fnp.hello_test", "say hello"))
    monkeypatch.setattr(cli, "_load", lambda name: mod)
    assert cli.main(["hello_test", "os"]) == 1
    assert cli.main(["hello_test", "value"]) == 1
    assert cli.main(["hello_test", "dep"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("fnp hello_test: error: [Errno 13] Permission denied")
    assert err[1] == "fnp hello_test: error: boxes: expected shape (M, 7), got (3, 6)"
    assert err[2] == "fnp hello_test: error: fnp x needs torch: pip install 'fnp[train]'"


def test_missing_extra_is_one_line(monkeypatch, capsys):
    """`fnp seek --method cluster` without scikit-learn: one line naming the extra."""
    # None in sys.modules makes the import fail as if the package were not installed
    monkeypatch.setitem(sys.modules, "sklearn", None)
    monkeypatch.setitem(sys.modules, "sklearn.cluster", None)
    from fnp.deps import MissingDependency, require

    with pytest.raises(MissingDependency, match=r"pip install 'fnp\[baselines\]'"):
        require("sklearn.cluster", "baselines", "the clustering baseline")
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(8, 12, (200, 1)), rng.uniform(-1, 1, (200, 2)), np.zeros((200, 1))]
    from fnp.baselines import cluster_seek

    calib = fnp.Calib(np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]]),
                      np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]]), 1242, 375)
    with pytest.raises(MissingDependency, match=r"fnp\[baselines\]"):
        cluster_seek(pts, np.array([[0.0, 0, 1242, 375]]), calib, labels=["Car"])


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2
    assert "seek" in capsys.readouterr().err


def test_python_dash_m():
    r = subprocess.run(
        [sys.executable, "-m", "fnp", "seek", "--help"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert "--nuscenes" in r.stdout and "--gt2d" in r.stdout and "--preset" in r.stdout


def test_argument_errors(capsys, tmp_path):
    assert cli.main(["seek", "--out", str(tmp_path)]) == 2  # neither input
    assert "exactly one" in capsys.readouterr().err
    assert cli.main(["seek", str(tmp_path), "--nuscenes", "x.pkl", "--out", str(tmp_path)]) == 2
    capsys.readouterr()
    assert cli.main(["seek", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 1
    assert "calib" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["seek", str(tmp_path), "--out", str(tmp_path), "--preset", "bogus"])


# ---- fnp seek KITTI_DIR ---------------------------------------------------------------------


@needs_data
def test_seek_kitti_all_frames(capsys, tmp_path):
    out = tmp_path / "out"
    _, m, _ = run_seek(capsys, str(AVOD), "--out", str(out), "--gt2d")
    frames = [f for f in kitti.list_frames(AVOD) if (AVOD / "training" / "label_2" / f"{f}.txt").is_file()]
    assert sorted(p.stem for p in out.glob("*.txt")) == frames
    n_frames, n_boxes, n_skipped, n_valid = (int(m[k]) for k in ("frames", "boxes", "skipped", "valid"))
    assert n_frames == len(frames) == 13
    # avod: 57 objects with an anchor class, DontCare 26 and Misc 1 skipped
    assert (n_boxes, n_skipped) == (57, 27)
    assert "DontCare 26" in m.group(0) and "Misc 1" in m.group(0)
    lines = [ln for f in frames for ln in (out / f"{f}.txt").read_text().splitlines()]
    assert len(lines) == n_valid > 40
    for ln in lines:
        cols = ln.split()
        assert len(cols) == 16, ln
        assert cols[0] in {"Car", "Pedestrian", "Cyclist", "Van", "Truck"}
        assert cols[1:3] == ["-1", "-1"]
        vals = [float(v) for v in cols[3:]]
        assert all(np.isfinite(vals))
        assert vals[-1] == 1.0  # the 2D score of a label box
        x1, y1, x2, y2 = vals[1:5]
        assert x2 > x1 and y2 > y1
        h, w, length = vals[5:8]
        assert min(h, w, length) > 0
    # invalid reasons add up
    inv = m["invalid"]
    n_inv = 0 if inv == "none" else sum(int(p.rsplit(" ", 1)[1]) for p in inv.split(", "))
    assert n_valid + n_inv == n_boxes


@needs_data
def test_seek_kitti_matches_the_api(capsys, tmp_path):
    """The written boxes are fnp.seek's (reference preset, GT2D protocol), to 4 decimals."""
    out = tmp_path / "out"
    run_seek(capsys, str(AVOD), "--out", str(out), "--frames", "8", "000002",
             "--preset", "reference", "--gt2d")
    names = sorted(p.name for p in out.iterdir())
    assert names == ["000002.txt", "000008.txt", "scores.jsonl", "seek_run.json"]
    assert sorted(read_scores(out)) == ["000002", "000008"]
    fr = kitti.load_frame(AVOD, "000008")
    lab = fr.labels
    assert lab is not None
    keep = [i for i, n in enumerate(lab.names) if n != "DontCare"]
    res = fnp.seek(fr.points, lab.boxes2d[keep], fr.calib, labels=[lab.names[i] for i in keep],
                   config=with_gt2d(SeekerConfig.reference()))
    back = kitti.read_labels(out / "000008.txt", fr.kitti_calib)
    assert back.scores is not None
    assert back.names == [res.labels[i] for i in np.nonzero(res.valid)[0]]
    np.testing.assert_allclose(back.boxes2d, res.boxes2d[res.valid], atol=1e-3)
    got, want = back.boxes.astype(np.float32), res.boxes[res.valid]
    assert (np.diag(fnp.iou_3d(got, want)) > 0.99).all()


@needs_data
def test_seek_kitti_filters_and_methods(capsys, tmp_path):
    # without --gt2d the preset's 2D filters apply (label boxes score 1: only NMS can act)
    _, m, _ = run_seek(capsys, str(AVOD), "--out", str(tmp_path / "a"), "--frames", "76")
    assert int(m["boxes"]) == 9
    _, m, _ = run_seek(capsys, str(AVOD), "--out", str(tmp_path / "b"), "--frames", "76",
                       "--method", "cluster", "--gt2d")
    assert int(m["boxes"]) == 9
    lines = (tmp_path / "b" / "000076.txt").read_text().splitlines()
    assert len(lines) == int(m["valid"]) and all(len(ln.split()) == 16 for ln in lines)


@needs_data
def test_seek_kitti_missing_frame(capsys, tmp_path):
    assert cli.main(["seek", str(AVOD), "--out", str(tmp_path), "--frames", "999999"]) == 1
    assert "999999" in capsys.readouterr().err


@needs_data
def test_seek_kitti_velodyne_in_image_and_scores(capsys, tmp_path):
    """A folder with velodyne_in_image/ and a label file with a 16th score column."""
    src = DATA / "kitti" / "Kazuki-Hara_kitti" / "training"
    root = tmp_path / "kitti"
    for sub in ("calib", "image_2", "velodyne_in_image"):
        (root / sub).mkdir(parents=True)
        for f in (src / sub).iterdir():
            (root / sub / f.name).symlink_to(f)
    (root / "label_2").mkdir()
    rows = [ln for ln in (src / "label_2" / "007347.txt").read_text().splitlines() if ln.strip()]
    scored = [f"{ln} {0.2 if i == 0 else 0.9}" for i, ln in enumerate(rows)]
    (root / "label_2" / "007347.txt").write_text("\n".join(scored) + "\n")
    out = tmp_path / "out"
    _, m, _ = run_seek(capsys, str(root), "--out", str(out))
    assert int(m["frames"]) == 1
    lines = (out / "007347.txt").read_text().splitlines()
    assert all(len(ln.split()) == 16 for ln in lines)
    assert {float(ln.split()[-1]) for ln in lines} <= {0.9}  # the 0.2 box is under min_score
    assert "score 1" in m["invalid"]


@needs_data
def test_progress_without_tqdm(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm -> ImportError
    _, _, err = run_seek(capsys, str(AVOD), "--out", str(tmp_path), "--frames", "0", "1")
    assert "fnp seek: 2/2" in err


# ---- fnp seek --nuscenes --------------------------------------------------------------------


@needs_data
def test_seek_nuscenes(capsys, tmp_path):
    out = tmp_path / "nus"
    _, m, _ = run_seek(capsys, "--nuscenes", str(INFO), "--out", str(out), "--gt2d")
    assert sorted(f.name for f in out.iterdir()) == [
        "ca9a282c9e77460f8360f564131a8af5.json", "results_nusc.json", "seek_run.json"]
    files = [out / "ca9a282c9e77460f8360f564131a8af5.json"]
    doc = json.loads(files[0].read_text())
    k = len(doc["labels"])
    assert int(m["frames"]) == 1 and int(m["boxes"]) == k > 50
    for key in ("boxes", "scores", "oracle_scores", "qualities", "valid", "reason", "cameras", "boxes2d"):
        assert len(doc[key]) == k, key
    assert all(len(b) == 7 for b in doc["boxes"]) and all(len(b) == 4 for b in doc["boxes2d"])
    assert set(doc["cameras"]) <= {"CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK",
                                   "CAM_BACK_LEFT", "CAM_BACK_RIGHT"}
    assert sum(doc["valid"]) == int(m["valid"]) > k // 2
    assert all((r == "ok") == v for r, v in zip(doc["reason"], doc["valid"], strict=True))
    assert "LIDAR_TOP" in doc["box_layout"]
    # results_nusc.json: the valid boxes in the global frame, scored by 2D x quality
    res = json.loads((out / "results_nusc.json").read_text())
    assert set(res["results"]) == {doc["token"]} and res["meta"]["use_lidar"]
    rows = res["results"][doc["token"]]
    valid = [i for i, v in enumerate(doc["valid"]) if v]
    assert len(rows) == len(valid)
    T = np.array(doc["ego2global"]) @ np.array(doc["lidar2ego"])
    centre = {i: T[:3, :3] @ doc["boxes"][i][:3] + T[:3, 3] for i in valid}
    want = {(round(float(doc["ranking_scores"][i]), 5), tuple(centre[i].round(2))) for i in valid}
    got = {(round(r["detection_score"], 5), tuple(np.round(r["translation"], 2))) for r in rows}
    assert got == want
    for r in rows:
        assert r["detection_name"] in doc["labels"] and len(r["size"]) == 3 and len(r["rotation"]) == 4


@needs_data
def test_seek_result_kitti_lines_round_trip():
    """seekdir.kitti_result_lines writes the valid boxes; parsing them back gives
    the same LiDAR boxes (to the 4 decimals written), names and 2D boxes."""
    fr = kitti.load_frame(AVOD, "000001")
    lab = fr.labels
    keep = [i for i, n in enumerate(lab.names) if n in fnp.seeker.KITTI_ANCHORS]
    res = fnp.seek(fr.points, lab.boxes2d[keep], fr.calib, labels=[lab.names[i] for i in keep])
    lines = kitti_result_lines(res, fr.kitti_calib)
    assert len(lines) == int(res.valid.sum()) > 0
    back = kitti.parse_label_lines(lines, fr.kitti_calib)
    assert back.names == [res.labels[i] for i in np.nonzero(res.valid)[0]]
    np.testing.assert_allclose(back.boxes2d, res.boxes2d[res.valid], atol=1e-3)
    np.testing.assert_allclose(back.boxes[:, :6], res.boxes[res.valid][:, :6], atol=2e-3)
    d = (back.boxes[:, 6] - res.boxes[res.valid][:, 6] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-3
    assert back.scores is not None
