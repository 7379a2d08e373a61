"""`fnp.data.seekdir`: the one writer and reader of ``fnp seek`` output folders, on the
shared KITTI frames and nuScenes sample (label boxes as the seeker's input)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fnp import cli
from fnp.boxset import Source
from fnp.data import kitti, seekdir
from fnp.frames import KittiSource, NuScenesSource

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.json"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")


@pytest.fixture(scope="module")
def kitti_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("seek-kitti")
    assert cli.main(["seek", str(AVOD), "--frames", "000001", "000002", "--gt2d", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def nusc_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("seek-nusc")
    assert cli.main(["seek", "--nuscenes", str(INFO), "--out", str(out)]) == 0
    return out


def test_kitti_rows_match_the_side_record(kitti_out: Path) -> None:
    """The result file's rows and ``scores.jsonl`` agree row for row; with label boxes the
    ranking score (the column) is the 2D score."""
    recs = seekdir.read_scores(kitti_out)
    for fid in ("000001", "000002"):
        kc = kitti.read_calib(AVOD / "training" / "calib" / f"{fid}.txt")
        pl = seekdir.read_kitti(kitti_out, fid, kc)
        assert pl is not None and len(pl) > 0
        assert pl.names == recs[fid]["labels"]
        np.testing.assert_allclose(pl.scores, recs[fid]["score"], atol=5e-5)
        assert recs[fid]["score"] == recs[fid]["score_2d"]
        assert pl.boxes.shape == (len(pl), 7) and pl.boxes.dtype == np.float64
    assert seekdir.read_kitti(kitti_out, "000003", kc) is None


def test_a_label_folder_is_not_a_seek_folder(tmp_path: Path) -> None:
    """15-column label files have no score: every reader refuses them with the file's name
    (``fnp relabel`` used to take them with score 1 as the seeker's boxes)."""
    fid = "000001"
    (tmp_path / f"{fid}.txt").write_text((AVOD / "training" / "label_2" / f"{fid}.txt").read_text())
    kc = kitti.read_calib(AVOD / "training" / "calib" / f"{fid}.txt")
    with pytest.raises(ValueError, match=rf"{fid}\.txt: .*16th score column"):
        seekdir.read_kitti(tmp_path, fid, kc)
    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / f"{fid}.txt").write_text("Car -1 -1 0 1 2 30 40 1.5 1.6 3.9 1 1.7 10 0 0.9\n")
    args = ["relabel", "--data", f"kitti:{AVOD}", "--frames", fid, "--predictions", str(pred),
            "--pseudo-labels", str(tmp_path), "--out", str(tmp_path / "new")]
    assert cli.main(args) == 1
    assert not (tmp_path / "new").exists()


def test_nuscenes_scores_have_one_name_each(nusc_out: Path) -> None:
    """``scores`` is the ranking score (2D x oracle), ``scores="2d"`` the 2D score, whatever
    the per-sample file calls them; the export and the training source read the same rows."""
    token = json.loads(INFO.read_text())["data_list"][0]["token"]
    doc = json.loads((nusc_out / f"{token}.json").read_text())
    pl = seekdir.read_nuscenes(nusc_out, token)
    p2 = seekdir.read_nuscenes(nusc_out, token, scores="2d")
    assert pl is not None and p2 is not None and len(pl) == len(p2) == sum(doc["valid"]) > 0
    v = [i for i, ok in enumerate(doc["valid"]) if ok]
    np.testing.assert_array_equal(pl.scores, np.array(doc["ranking_scores"])[v])
    np.testing.assert_array_equal(p2.scores, np.array(doc["scores"])[v])
    np.testing.assert_array_equal(pl.boxes, p2.boxes)
    assert pl.names == p2.names == [doc["labels"][i] for i in v]
    assert pl.cameras == tuple(doc["cameras"][i] for i in v) and (pl.source == int(Source.SEEKER)).all()
    assert pl.boxes2d is not None and pl.boxes2d.shape == (len(v), 4)
    quality = np.array(doc["qualities"])[v]
    np.testing.assert_allclose(pl.scores, p2.scores * quality, atol=2e-6)
    src = NuScenesSource(INFO, novel=tuple(sorted(set(pl.names))), pseudo="files", pseudo_dir=nusc_out)
    lab = src.labels(0)
    np.testing.assert_array_equal(lab.pseudo.boxes, pl.boxes)
    np.testing.assert_array_equal(lab.pseudo.scores, p2.scores)
    assert lab.pseudo.classes == src.novel
    assert seekdir.read_nuscenes(nusc_out, "no-such-token") is None
    with pytest.raises(ValueError, match="scores: expected 'ranking' or '2d', got 'oracle'"):
        seekdir.read_nuscenes(nusc_out, token, scores="oracle")  # type: ignore[arg-type]


def test_nuscenes_reader_names_a_bad_file(nusc_out: Path, tmp_path: Path) -> None:
    token = json.loads(INFO.read_text())["data_list"][0]["token"]
    doc = json.loads((nusc_out / f"{token}.json").read_text())
    i = doc["valid"].index(True)
    doc["boxes"][i][0] = float("nan")
    (tmp_path / f"{token}.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=rf"{token}\.json: non-finite"):
        seekdir.read_nuscenes(tmp_path, token)
    del doc["ranking_scores"]
    (tmp_path / f"{token}.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=rf"{token}\.json: not an fnp seek per-sample file"):
        seekdir.read_nuscenes(tmp_path, token)
    doc["ranking_scores"] = doc["scores"]
    doc["labels"] = doc["labels"][:-1]
    (tmp_path / f"{token}.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="valid flags for"):
        seekdir.read_nuscenes(tmp_path, token)


def test_kitti_source_reads_the_folder_as_export_does(kitti_out: Path) -> None:
    src = KittiSource(AVOD, frames=["000001", "000002"], novel=("Car", "Pedestrian", "Cyclist"),
                      pseudo="files", pseudo_dir=kitti_out)
    for i, fid in enumerate(("000001", "000002")):
        kc = kitti.read_calib(AVOD / "training" / "calib" / f"{fid}.txt")
        pl = seekdir.read_kitti(kitti_out, fid, kc)
        assert pl is not None
        pl = pl.of_classes(("Car", "Pedestrian", "Cyclist"))
        lab = src.labels(i)
        np.testing.assert_array_equal(lab.pseudo.boxes, pl.boxes)
        np.testing.assert_array_equal(lab.pseudo.scores, pl.scores)
        assert lab.pseudo.names == pl.names


def _peak_mb(code: str) -> tuple[int, str, int]:
    """Run ``code`` in a fresh interpreter: (exit code, stderr, peak RSS in MB: VmHWM,
    which starts afresh at exec, unlike ru_maxrss)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    wrapped = (
        "import sys\n"
        "def peak():\n"
        "    st = open('/proc/self/status').read().split('VmHWM:')[1]\n"
        "    return int(st.split()[0]) // 1024\n"
        "try:\n" + "".join(f"    {ln}\n" for ln in code.splitlines()) +
        "except ValueError as e:\n"
        "    print(e, file=sys.stderr); print(peak()); sys.exit(1)\n"
        "print(peak())\n"
    )
    env = {**os.environ, "PYTHONPATH": str(root / "python")}
    r = subprocess.run([sys.executable, "-c", wrapped], env=env, capture_output=True, text=True, timeout=300)
    return r.returncode, r.stderr.strip(), int(r.stdout.split()[-1])


def test_scores_file_is_streamed_with_a_bounded_line(tmp_path: Path) -> None:
    """Issue 27 item 10, fnp seek's own side file: ``read_scores`` and ``cut_torn_line``
    read ``scores.jsonl`` whole (a 1 GB file without a newline cost 1 GB of memory)."""
    from fnp.detections import MAX_LINE_BYTES

    base = _peak_mb("import fnp.data.seekdir")[2]
    p = tmp_path / "scores.jsonl"
    with p.open("wb") as f:
        f.truncate(1 << 30)  # holes, no newline
    rc, err, mb = _peak_mb(f"from fnp.data.seekdir import read_scores\nread_scores({str(tmp_path)!r})")
    assert rc == 1 and f"{p}:1: longer than" in err and mb - base < 4 * MAX_LINE_BYTES >> 20, (err, mb, base)
    rc, err, mb = _peak_mb(f"from fnp.data.seekdir import cut_torn_line\nfrom pathlib import Path\n"
                           f"cut_torn_line(Path({str(p)!r}))")
    assert rc == 1 and f"{p}: its last line is longer than" in err and mb - base < 4 * MAX_LINE_BYTES >> 20
    assert p.stat().st_size == 1 << 30  # not "repaired" into an empty file
    # a long torn tail below the bound is cut as before, found from the end
    rec = '{"frame": "000001", "labels": ["Car"]}\n'
    p.write_text(rec * 3 + '{"frame": "x", "labels": ["' + "a" * 200_000)
    seekdir.cut_torn_line(p)
    assert p.read_text() == rec * 3
    p.write_text('{"frame": "x"')  # the only line, torn
    seekdir.cut_torn_line(p)
    assert p.read_text() == ""
    good = b'{"frame": "000001", "labels": []}\n'
    p.write_bytes(good + b"\xff\xfe\n" + good)
    with pytest.raises(ValueError, match=r"scores\.jsonl:2: not UTF-8"):
        seekdir.read_scores(tmp_path)
    p.write_bytes(good + b"\xff\xfe\n")  # garbage as the last line: torn (a full disk), ignored
    assert list(seekdir.read_scores(tmp_path)) == ["000001"]
