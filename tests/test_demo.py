"""``fnp demo`` (synthetic benchmark, pictures, table) and ``fnp eval`` (KITTI AP of folders)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from kitti_fixtures import synthetic_kitti_folders

from fnp import cli

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI_DIRS = [DATA / "kitti" / d / "training" for d in ("avod", "Complex-YOLOv3", "Kazuki-Hara_kitti")]


def test_demo_runs_writes_pngs_and_prints_the_table(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "demo"
    rc = cli.main(["demo", "--frames", "2", "--out", str(out)])
    stdout, _ = capsys.readouterr()
    assert rc == 0
    assert "novel classes: truck, bus, motorcycle, traffic_cone" in stdout
    for method in ("fixed", "reference"):
        row = re.search(rf"^{method}\s+(\d+)((?:\s+[\d.]+|\s+-)+)$", stdout, re.M)
        assert row, stdout
        vals = [float(v) for v in row.group(2).split() if v != "-"]
        assert all(0.0 <= v <= 100.0 for v in vals)
    assert "AP_N" in stdout and "R@0.25" in stdout
    pngs = sorted(out.glob("*.png"))
    assert {p.name for p in pngs} == {"bev_0000.png", "cam_0000.png", "bev_0001.png", "cam_0001.png"}
    with Image.open(out / "cam_0000.png") as im:
        assert im.size == (1600, 900)  # the nuScenes camera size
    with Image.open(out / "bev_0000.png") as im:
        assert im.mode == "RGB" and min(im.size) > 500
        assert len(np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)) > 20  # not blank
    assert (out / "results.md").read_text().count("](bev_") == 2


def test_demo_writes_nothing_into_the_current_folder(tmp_path, capsys, monkeypatch):
    """Issue 26 point 7: without --out the pictures and results.md go to a new temporary
    folder, and the demo prints where; the current folder stays as it was."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    assert cli.main(["demo", "--frames", "1", "--pictures", "1"]) == 0
    out = capsys.readouterr().out
    assert list(cwd.iterdir()) == []
    m = re.search(r"^written to (.+)/: results.md, bev_0000.png, cam_0000.png$", out, re.M)
    assert m, out
    where = Path(m.group(1))
    assert where.parent == tmp_path / "tmp" and where.name.startswith("fnp-demo-")
    assert sorted(p.name for p in where.iterdir()) == ["bev_0000.png", "cam_0000.png", "results.md"]


def test_demo_without_scikit_learn_names_the_extra(monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "sklearn", None)
    from fnp.demo import run_demo

    res = run_demo(frames=1, out=None, quiet=True)
    err = capsys.readouterr().err
    assert "the clustering baseline needs scikit-learn: pip install 'fnp[baselines]': skipped" in err
    assert "pip install scikit-learn" not in err and set(res.rows) == {"fixed", "reference"}


def test_demo_table_shows_what_each_ap_rests_on():
    """Boxes found and GT per class beside the APs, and the reason AP_N can rank the
    presets the other way round on few frames (AP by centre distance, few boxes)."""
    from fnp.demo import run_demo

    res = run_demo(frames=2, out=None, quiet=True)
    assert "boxes found / novel GT objects, per class" in res.table
    assert "AP_N can put reference above fixed" in res.table
    for m, row in res.rows.items():
        assert sum(row[f"{c} found"] for c in res.novel) <= row["found"], m
    row = re.search(r"^fixed((?:\s+\d+/\d+)+)$", res.table, re.M)
    assert row, res.table
    gts = [int(cell.split("/")[1]) for cell in row.group(1).split()]
    assert sum(gts) == res.num_gt


def test_demo_kitti_profile_in_process(tmp_path):
    from fnp.demo import run_demo

    res = run_demo(frames=1, split="setting3", profile="kitti", out=None, quiet=True)
    assert res.pictures == [] and res.num_gt > 0
    assert set(res.rows["fixed"]) >= {"R@0.25", "R@0.5", "R 0-20m", "AP_N", "car AP"}
    assert 0.0 <= res.rows["fixed"]["R@0.25"] <= 1.0


@pytest.mark.parametrize("cmd", ["demo", "eval"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([cmd, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "--out" in text if cmd == "demo" else "--calib-dir" in text
    if cmd == "demo":
        for opt in ("--frames", "--split", "--profile", "--seed"):
            assert opt in text


def _gt_folders(tmp: Path) -> tuple[Path, Path, Path]:
    """label_2 / calib / pred folders where the predictions are the GT (score 1), each
    real frame copied 3 times (KITTI's R40 needs ~80 GT before a perfect detector
    scores 1), or synthetic frames when shared/data is absent."""
    label, calib, pred = tmp / "label_2", tmp / "calib", tmp / "pred"
    for d in (label, calib, pred):
        d.mkdir()
    roots = [r for r in KITTI_DIRS if (r / "label_2").is_dir()]
    n = 0
    if roots:
        for _rep in range(3):
            for root in roots:
                for f in sorted((root / "label_2").glob("*.txt")):
                    fid = f"{n:06d}"
                    n += 1
                    shutil.copy(f, label / f"{fid}.txt")
                    shutil.copy(root / "calib" / f.name, calib / f"{fid}.txt")
                    lines = [ln for ln in f.read_text().splitlines()
                             if ln.strip() and not ln.startswith("DontCare")]
                    (pred / f"{fid}.txt").write_text("".join(ln + " 1.0\n" for ln in lines))
        return label, calib, pred
    # no real data: synthetic KITTI-profile frames, GT written with format_label_lines
    return synthetic_kitti_folders(tmp, 12)


def test_eval_predictions_equal_gt_give_ap_one(tmp_path, capsys):
    label, calib, pred = _gt_folders(tmp_path)
    rc = cli.main(["eval", str(pred), str(label), "--calib-dir", str(calib), "--classes", "Car"])
    out, _ = capsys.readouterr()
    assert rc == 0, out
    lines = out.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("Car AP_R40"))
    for met in ("bbox", "bev", "3d"):
        row = next(ln for ln in lines[i + 1 : i + 4] if ln.split()[0] == met)
        easy, mod, hard = (float(v) for v in row.split()[1:])
        assert mod > 95.0 and hard > 95.0, row
    # the default calib folder (next to label_2) gives the same table
    rc = cli.main(["eval", str(pred), str(tmp_path), "--classes", "Car"])
    assert rc == 0 and capsys.readouterr().out.splitlines()[1:] == lines[1:]
    # and so does the KITTI root holding training/ (as fnp seek and fnp train take it)
    root = tmp_path / "kitti_root"
    root.mkdir()
    (root / "training").symlink_to(tmp_path)
    rc = cli.main(["eval", str(pred), str(root), "--classes", "Car"])
    assert rc == 0 and capsys.readouterr().out.splitlines()[1:] == lines[1:]


def test_eval_missing_folder(tmp_path, capsys):
    assert cli.main(["eval", str(tmp_path / "nope"), str(tmp_path)]) == 1
    assert "not found" in capsys.readouterr().err
