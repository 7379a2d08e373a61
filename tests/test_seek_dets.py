"""``fnp seek --dets``: open-vocabulary detections -> 3D pseudo-labels on the shared KITTI
frames and nuScenes sample (detections made from their label boxes), with resume,
splits, anchors, class filters, sweeps and every bad-input path."""

from __future__ import annotations

import json
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

import fnp
from fnp import cli
from fnp.data import kitti, nuscenes
from fnp.data.seekdir import read_scores
from fnp.detections import ImageDetections, write_jsonl
from fnp.seeker import SeekerConfig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
NUSC_DIR = DATA / "nuscenes" / "mmdetection3d"
INFO = NUSC_DIR / "n015-2018-07-24-11-22-45+0800.pkl"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")

SUMMARY = re.compile(
    r"^fnp seek: (?P<frames>\d+) frames(?: \(\+(?P<resumed>\d+) already written\))?, "
    r"(?P<boxes>\d+) 2D boxes, (?P<skipped>\d+) skipped(?: \((?P<why>[^)]*)\))?, "
    r"(?P<valid>\d+) valid 3D boxes, "
    r"invalid: (?P<invalid>[^;]*?)(?:; (?P<notes>.*))?, (?P<rate>[\d.]+) frames/s, (?P<secs>[\d.]+) s$"
)


def seek(capsys, *argv: str) -> re.Match[str]:
    rc = cli.main(["seek", *argv])
    out, err = capsys.readouterr()
    assert rc == 0, err
    m = SUMMARY.match(out.strip())
    assert m, out
    return m


def seek_fails(capsys, *argv: str) -> str:
    rc = cli.main(["seek", *argv])
    err = capsys.readouterr().err
    assert rc == 1, err
    last = err.strip().splitlines()[-1].split("\r")[-1]  # after any progress bar
    assert last.startswith("fnp seek: error: ") and "Traceback" not in err, err
    return last


def kitti_dets(frames, path: Path, extra: dict | None = None, score: float = 0.9) -> Path:
    """Detections = the label 2D boxes (DontCare and Misc left out) with a score."""
    items = []
    for fid in frames:
        lab = kitti.read_labels(AVOD / "training" / "label_2" / f"{fid}.txt", None)
        keep = [i for i, n in enumerate(lab.names) if n not in ("DontCare", "Misc")]
        names = [lab.names[i] for i in keep]
        boxes = lab.boxes2d[keep]
        scores = np.full(len(keep), score)
        if extra and fid in extra:
            names = names + [extra[fid][0]]
            boxes = np.concatenate([boxes, [extra[fid][1]]])
            scores = np.append(scores, 0.8)
        w, h = kitti.image_size(AVOD / "training" / "image_2" / f"{fid}.png")
        items.append(ImageDetections(fid, "image_2", boxes, scores, names, w, h))
    write_jsonl(path, items)
    return path


def test_kitti_dets_ranking_score_and_side_file(capsys, tmp_path: Path) -> None:
    dets = kitti_dets(["000001", "000008"], tmp_path / "d.jsonl")
    out = tmp_path / "out"
    m = seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(out), "--frames", "1", "8")
    assert int(m["frames"]) == 2
    for fid in ("000001", "000008"):
        fr = kitti.load_frame(AVOD, fid)
        side = read_scores(out)[f"{fid}"]
        back = kitti.read_labels(out / f"{fid}.txt", fr.kitti_calib)
        assert back.names == side["labels"] and len(back) > 0
        np.testing.assert_allclose(back.scores, np.array(side["score_2d"]) * side["quality"], atol=2e-4)
        np.testing.assert_allclose(back.scores, side["score"], atol=1e-4)
        # the documented scale (issue 26 point 7: files once held 2D x oracle score, e.g. 1.43)
        assert 0.0 <= back.scores.min() and back.scores.max() <= 1.0, back.scores
        # the same boxes as the API on the same inputs
        lab = kitti.read_labels(AVOD / "training" / "label_2" / f"{fid}.txt", None)
        keep = [i for i, n in enumerate(lab.names) if n not in ("DontCare", "Misc")]
        res = fnp.seek(
            fr.points,
            lab.boxes2d[keep],
            fr.calib,
            labels=[lab.names[i] for i in keep],
            scores=np.full(len(keep), 0.9),
            config=SeekerConfig.fixed(),
        )
        assert back.names == [res.labels[i] for i in np.nonzero(res.valid)[0]]
        assert (np.diag(fnp.iou_3d(back.boxes.astype(np.float32), res.boxes[res.valid])) > 0.99).all()


def test_kitti_coco_detections_equal_jsonl(capsys, tmp_path: Path) -> None:
    """COCO results + index give the same pseudo-labels as the same detections in JSON Lines."""
    from fnp.detections import load, write_coco

    dets = kitti_dets(["000001", "000008"], tmp_path / "d.jsonl")
    write_coco(tmp_path / "r.bbox.json", list(load(dets)), tmp_path / "r.index.json")
    seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "a"), "--frames", "1", "8")
    coco = ["--dets", str(tmp_path / "r.bbox.json"), "--coco-index", str(tmp_path / "r.index.json")]
    seek(capsys, str(AVOD), *coco, "--out", str(tmp_path / "b"), "--frames", "1", "8")
    for fid in ("000001", "000008"):
        assert (tmp_path / "a" / f"{fid}.txt").read_text() == (tmp_path / "b" / f"{fid}.txt").read_text()
        assert (tmp_path / "a" / f"{fid}.txt").read_text()


@pytest.mark.parametrize("pipeline", [("--inflight", "1", "--prefetch", "0"),
                                      ("--inflight", "3", "--prefetch", "1"),
                                      ("--prefetch", "4")])
def test_kitti_pipeline_settings_give_the_same_files(capsys, tmp_path: Path, pipeline) -> None:
    """Searches in flight and read-ahead change when work happens, never the result:
    every result file and side record is byte-identical to the default run's."""
    frames = ["000001", "000002", "000004", "000008"]
    dets = kitti_dets(frames, tmp_path / "d.jsonl")
    seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "a"), "--frames", *frames)
    seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "b"), "--frames", *frames, *pipeline)
    for fid in frames:
        assert (tmp_path / "a" / f"{fid}.txt").read_bytes() == (tmp_path / "b" / f"{fid}.txt").read_bytes()
    assert read_scores(tmp_path / "a") == read_scores(tmp_path / "b")
    assert "--inflight: expected N >= 1" in seek_fails(
        capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "c"), "--inflight", "0")


def test_kitti_ctrl_c_stops_after_a_frame_and_resumes(capsys, tmp_path: Path) -> None:
    """Ctrl-C during a run: exit 130, and what was written is consistent (a rerun resumes
    exactly the frames whose result files are there and seeks only the rest)."""
    import _thread
    import threading

    root = tmp_path / "kitti" / "training"
    frames = [f"{k:06d}" for k in range(200)]
    src = ["000001", "000002", "000004", "000008"]
    for sub, ext in (("calib", "txt"), ("image_2", "png"), ("velodyne", "bin")):
        (root / sub).mkdir(parents=True)
        for k, fid in enumerate(frames):
            (root / sub / f"{fid}.{ext}").symlink_to(AVOD / "training" / sub / f"{src[k % 4]}.{ext}")
    items = list(fnp.detections.load(kitti_dets(src, tmp_path / "src.jsonl")))
    by = {d.frame: d for d in items}
    write_jsonl(tmp_path / "d.jsonl", [ImageDetections(fid, "image_2", by[src[k % 4]].boxes,
                by[src[k % 4]].scores, by[src[k % 4]].labels, by[src[k % 4]].width, by[src[k % 4]].height)
                for k, fid in enumerate(frames)])
    out = tmp_path / "out"
    argv = ["seek", str(tmp_path / "kitti"), "--dets", str(tmp_path / "d.jsonl"), "--out", str(out)]
    timer = threading.Timer(0.15, _thread.interrupt_main)
    timer.start()
    try:
        rc = cli.main(argv)
        timer.join()  # an interrupt after the run ended lands here, not in later tests
    except KeyboardInterrupt:
        rc = 0
    err = capsys.readouterr().err
    if rc == 0:
        pytest.skip("the run finished before the interrupt (a very fast machine)")
    assert rc == 130 and "interrupted" in err
    done = sorted(p.stem for p in out.glob("0*.txt"))
    assert len(done) < len(frames)  # none yet if the interrupt came while reading the detections
    m = seek(capsys, *argv[1:])
    assert int(m["resumed"]) == len(done) and int(m["frames"]) == len(frames) - len(done)


def test_kitti_min_score_classes_and_anchors(capsys, tmp_path: Path) -> None:
    dets = kitti_dets(["000008"], tmp_path / "d.jsonl", extra={"000008": ("stroller", [700, 160, 760, 230])})
    out = tmp_path / "o1"
    err = seek_fails(capsys, str(AVOD), "--dets", str(dets), "--out", str(out), "--frames", "8")
    assert "'stroller'" in err and "--anchors" in err and "d.jsonl" in err
    m = seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(out), "--frames", "8", "--skip-missing")
    assert "no anchor for 'stroller' 1" in m["why"]
    assert (tmp_path / "o1" / "000008.txt").is_file()
    anchors = tmp_path / "a.json"
    anchors.write_text(json.dumps({"stroller": {"size": [1.0, 0.6, 1.1]}}))
    m = seek(
        capsys,
        str(AVOD),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o2"),
        "--frames",
        "8",
        "--anchors",
        str(anchors),
    )
    assert int(m["skipped"]) == 0
    m = seek(
        capsys,
        str(AVOD),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o3"),
        "--frames",
        "8",
        "--classes",
        "Car",
    )
    labels = read_scores(tmp_path / "o3")["000008"]["labels"]
    assert set(labels) <= {"Car"} and "not in --classes" in m["why"]
    m = seek(
        capsys,
        str(AVOD),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o4"),
        "--frames",
        "8",
        "--classes",
        "Car",
        "--min-score",
        "0.95",
    )
    assert int(m["valid"]) == 0 and "score" in m["invalid"]
    anchors.write_text(json.dumps({"stroller": [1.0, -0.6, 1.1]}))
    err = seek_fails(
        capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "o5"), "--anchors", str(anchors)
    )
    assert "a.json" in err and "stroller" in err


def test_kitti_bad_detections(capsys, tmp_path: Path) -> None:
    dets = kitti_dets(["000008"], tmp_path / "d.jsonl")
    items = [ImageDetections("999999", "image_2", [[1, 2, 30, 40]], [0.9], ["Car"], 1242, 375)]
    write_jsonl(tmp_path / "d.jsonl", items, append=True)
    err = seek_fails(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "o"), "--frames", "8")
    assert "d.jsonl" in err and "999999" in err and "not in the dataset" in err
    m = seek(
        capsys,
        str(AVOD),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o"),
        "--frames",
        "8",
        "--skip-missing",
    )
    assert "detections for frames not in the dataset 1" in m["why"]
    # selected frames without detections
    d2 = kitti_dets(["000008"], tmp_path / "e.jsonl")
    err = seek_fails(capsys, str(AVOD), "--dets", str(d2), "--out", str(tmp_path / "p"), "--frames", "8", "1")
    assert "no detections for 1 selected frame" in err and "000001" in err
    # another camera, a wrong image size
    write_jsonl(
        tmp_path / "c.jsonl", [ImageDetections("000008", "image_3", [[1, 2, 30, 40]], [0.9], ["Car"])]
    )
    err = seek_fails(
        capsys, str(AVOD), "--dets", str(tmp_path / "c.jsonl"), "--out", str(tmp_path / "q"), "--frames", "8"
    )
    assert "image_3" in err
    write_jsonl(
        tmp_path / "s.jsonl",
        [ImageDetections("000008", "image_2", [[1, 2, 30, 40]], [0.9], ["Car"], 640, 480)],
    )
    err = seek_fails(
        capsys, str(AVOD), "--dets", str(tmp_path / "s.jsonl"), "--out", str(tmp_path / "r"), "--frames", "8"
    )
    assert "640x480" in err and "1242x375" in err


def test_kitti_resume_split_and_settings(capsys, tmp_path: Path) -> None:
    root = tmp_path / "kitti" / "training"
    for sub in ("calib", "image_2", "velodyne"):
        (root / sub).mkdir(parents=True)
        for f in (AVOD / "training" / sub).iterdir():
            (root / sub / f.name).symlink_to(f)
    (tmp_path / "kitti" / "ImageSets").mkdir()
    (tmp_path / "kitti" / "ImageSets" / "val.txt").write_text("000001\n000002\n000004")
    dets = kitti_dets(["000001", "000002", "000004", "000008"], tmp_path / "d.jsonl")
    out = tmp_path / "out"
    m = seek(capsys, str(tmp_path / "kitti"), "--dets", str(dets), "--out", str(out), "--split", "val")
    assert int(m["frames"]) == 3 and "1 detection frames outside the selected frames" in m["notes"]
    assert sorted(p.stem for p in out.glob("*.txt")) == ["000001", "000002", "000004"]
    first = (out / "000002.txt").read_text()
    # interrupted: one frame's result is missing -> only that frame is sought again
    (out / "000002.txt").unlink()
    m = seek(capsys, str(tmp_path / "kitti"), "--dets", str(dets), "--out", str(out), "--split", "val")
    assert (int(m["frames"]), int(m["resumed"])) == (1, 2)
    assert (out / "000002.txt").read_text() == first
    # a power cut after the rename, before the data reached the disk (result files are
    # not fsynced one by one): an emptied file, or one without its side record (the records
    # are buffered: a kill can lose the last ones), is redone
    assert first.count("\n") > 0
    (out / "000002.txt").write_text("")
    side = [ln for ln in (out / "scores.jsonl").read_text().splitlines() if '"000004"' not in ln]
    (out / "scores.jsonl").write_text("".join(ln + "\n" for ln in side))
    m = seek(capsys, str(tmp_path / "kitti"), "--dets", str(dets), "--out", str(out), "--split", "val")
    assert (int(m["frames"]), int(m["resumed"])) == (2, 1)
    assert (out / "000002.txt").read_text() == first
    assert set(read_scores(out)) == {"000001", "000002", "000004"}
    # other settings on the same folder are refused, --overwrite redoes all
    err = seek_fails(
        capsys,
        str(tmp_path / "kitti"),
        "--dets",
        str(dets),
        "--out",
        str(out),
        "--split",
        "val",
        "--preset",
        "reference",
    )
    assert "other settings" in err and "--overwrite" in err
    m = seek(
        capsys,
        str(tmp_path / "kitti"),
        "--dets",
        str(dets),
        "--out",
        str(out),
        "--split",
        "val",
        "--preset",
        "reference",
        "--overwrite",
    )
    assert int(m["frames"]) == 3 and m["resumed"] is None
    err = seek_fails(
        capsys, str(tmp_path / "kitti"), "--dets", str(dets), "--out", str(out), "--split", "test"
    )
    assert "test" in err and "ImageSets" in err


def nusc_dets(path: Path, extra_label: str | None = None) -> Path:
    """Detections = the sample's cam_instances 2D boxes, per camera."""
    d = pickle.loads(INFO.read_bytes())["data_list"][0]
    items = []
    for cam in nuscenes.CAMERAS:
        ci = d["cam_instances"].get(cam, [])
        boxes = [c["bbox"] for c in ci if c["bbox_label_3d"] >= 0]
        names = [nuscenes.CLASSES[c["bbox_label_3d"]] for c in ci if c["bbox_label_3d"] >= 0]
        if extra_label and cam == "CAM_FRONT":
            boxes, names = boxes + [[100, 400, 160, 520]], names + [extra_label]
        items.append(ImageDetections(d["token"], cam, boxes, np.full(len(boxes), 0.8), names, 1600, 900))
    write_jsonl(path, items)
    return path


def test_nuscenes_dets(capsys, tmp_path: Path) -> None:
    anchors = tmp_path / "a.json"
    anchors.write_text(json.dumps({"stroller": [1.0, 0.6, 1.1]}))
    dets = nusc_dets(tmp_path / "d.jsonl", extra_label="stroller")
    out = tmp_path / "out"
    m = seek(
        capsys,
        "--nuscenes",
        str(INFO),
        "--dets",
        str(dets),
        "--out",
        str(out),
        "--anchors",
        str(anchors),
        "--sweeps",
        "9",
    )
    doc = json.loads((out / "ca9a282c9e77460f8360f564131a8af5.json").read_text())
    assert doc["sweeps"] == 0  # the shared sample lists no sweeps
    assert int(m["frames"]) == 1 and len(doc["labels"]) == int(m["boxes"]) > 50
    np.testing.assert_allclose(
        doc["ranking_scores"], np.array(doc["scores"]) * doc["qualities"], atol=1e-5
    )
    res = json.loads((out / "results_nusc.json").read_text())["results"][doc["token"]]
    valid_nusc = [i for i, v in enumerate(doc["valid"]) if v and doc["labels"][i] in nuscenes.CLASSES]
    assert len(res) == len(valid_nusc)
    if any(v and lab == "stroller" for v, lab in zip(doc["valid"], doc["labels"], strict=True)):
        assert "non-nuScenes classes (stroller 1" in m["notes"]
    # an interrupted run resumes: the sample is kept, results_nusc.json is rebuilt from the files
    (out / "results_nusc.json").unlink()
    m_again = seek(capsys, "--nuscenes", str(INFO), "--dets", str(dets), "--out", str(out), "--anchors",
                   str(anchors), "--sweeps", "9")
    assert (int(m_again["frames"]), int(m_again["resumed"])) == (0, 1)
    again = json.loads((out / "results_nusc.json").read_text())["results"][doc["token"]]
    assert again == res
    # cross-camera NMS is on for the rig by default: turning it off keeps at least as many boxes
    m2 = seek(
        capsys,
        "--nuscenes",
        str(INFO),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o2"),
        "--anchors",
        str(anchors),
        "--cross-camera-nms",
        "none",
    )
    assert int(m2["valid"]) >= int(m["valid"])
    # a sample token the info does not have
    write_jsonl(
        dets, [ImageDetections("nope", "CAM_FRONT", [[1, 2, 30, 40]], [0.9], ["car"], 1600, 900)], append=True
    )
    err = seek_fails(
        capsys,
        "--nuscenes",
        str(INFO),
        "--dets",
        str(dets),
        "--out",
        str(tmp_path / "o3"),
        "--anchors",
        str(anchors),
    )
    assert "'nope'" in err or "nope" in err


def test_nuscenes_pipeline_settings_give_the_same_results(capsys, tmp_path: Path) -> None:
    dets = nusc_dets(tmp_path / "d.jsonl")
    seek(capsys, "--nuscenes", str(INFO), "--dets", str(dets), "--out", str(tmp_path / "a"))
    seek(capsys, "--nuscenes", str(INFO), "--dets", str(dets), "--out", str(tmp_path / "b"),
         "--inflight", "1", "--prefetch", "0")
    for name in sorted(p.name for p in (tmp_path / "a").glob("*.json")):
        if name != "seek_run.json":
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_nuscenes_openpcdet_info_with_missing_sweep(capsys, tmp_path: Path) -> None:
    """An OpenPCDet info (built from the shared sample) whose sweeps list names a file
    that is not there: an error naming it, or a counted skip."""
    from test_infos import to_openpcdet

    d = pickle.loads(INFO.read_bytes())["data_list"][0]
    e = to_openpcdet(d)
    e["sweeps"] = [
        {
            "lidar_path": "sweeps/LIDAR_TOP/gone.pcd.bin",
            "sample_data_token": "s",
            "transform_matrix": np.eye(4),
            "time_lag": 0.05,
        }
    ]
    info = tmp_path / "nuscenes_infos_10sweeps_val.pkl"
    info.write_bytes(pickle.dumps([e]))
    dets = nusc_dets(tmp_path / "d.jsonl")
    args = ["--nuscenes", str(info), "--data-root", str(NUSC_DIR), "--dets", str(dets), "--sweeps", "9"]
    err = seek_fails(capsys, *args, "--out", str(tmp_path / "o"))
    assert "gone.pcd.bin" in err
    m = seek(capsys, *args, "--out", str(tmp_path / "o"), "--skip-missing")
    assert "missing sweep file 1" in m["why"]
    # label-box mode needs cam_instances, which OpenPCDet infos do not have
    err = seek_fails(
        capsys, "--nuscenes", str(info), "--data-root", str(NUSC_DIR), "--out", str(tmp_path / "p")
    )
    assert "--dets" in err
    # a KITTI info given as --nuscenes
    err = seek_fails(
        capsys,
        "--nuscenes",
        str(DATA / "kitti" / "mmdetection3d" / "000008.pkl"),
        "--out",
        str(tmp_path / "q"),
    )
    assert "KITTI" in err or "kitti" in err


def test_anchor_file_spreads(tmp_path: Path) -> None:
    """``--anchors`` entries may carry the fitting stage's size prior (``spread``); a bad
    spread is an error naming the file and the class."""
    from fnp.commands.seek import load_anchor_file, load_anchors, load_spreads

    f = tmp_path / "a.json"
    f.write_text(json.dumps({"stroller": {"size": [1.0, 0.6, 1.1], "spread": [0.1, 0.05, 0.1]},
                             "cone": [0.4, 0.4, 0.7]}))
    assert load_anchors(f) == {"stroller": (1.0, 0.6, 1.1), "cone": (0.4, 0.4, 0.7)}
    assert load_spreads(f) == {"stroller": (0.1, 0.05, 0.1)}
    assert load_anchor_file(f) == (load_anchors(f), load_spreads(f))
    for bad in ([0.1, -0.05, 0.1], [0.1, 0.1], "wide"):
        f.write_text(json.dumps({"stroller": {"size": [1.0, 0.6, 1.1], "spread": bad}}))
        with pytest.raises(ValueError, match=r"a\.json: class 'stroller': expected a spread"):
            load_anchor_file(f)


def test_boxes_wholly_outside_their_image_are_counted(capsys, tmp_path: Path) -> None:
    """Issue 27 item 8: a detection wholly outside its (sized) image was dropped by the
    reader and appeared nowhere in fnp seek's summary."""
    fid = "000001"
    w, h = kitti.image_size(AVOD / "training" / "image_2" / f"{fid}.png")
    d = ImageDetections(fid, "image_2", np.array([[10.0, 10, 50, 50], [w + 10.0, 10, w + 60, 50],
                                                  [w - 5.0, 10, w + 20, 50]]),
                        np.array([0.9, 0.9, 0.9]), ["Car", "Car", "Car"], w, h)
    dets = tmp_path / "d.jsonl"
    write_jsonl(dets, [d])
    m = seek(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "o"), "--frames", "1")
    assert int(m["boxes"]) == 2
    # the second box is clipped (to nothing) and dropped, the third clipped and kept
    assert f"{dets}: 2 boxes clipped to their image, 1 with no area inside it dropped" in (m["notes"] or "")


def test_a_score_beyond_float32_names_the_file(capsys, tmp_path: Path) -> None:
    dets = tmp_path / "d.jsonl"
    dets.write_text(json.dumps({"frame": "000001", "camera": "image_2", "boxes": [[10, 10, 50, 50]],
                                "scores": [1e39], "labels": ["Car"]}) + "\n")
    err = seek_fails(capsys, str(AVOD), "--dets", str(dets), "--out", str(tmp_path / "o"), "--frames", "1")
    assert f"{dets}: line 1 (image 000001/image_2): 'scores'[0] = 1e+39 is beyond float32" in err
