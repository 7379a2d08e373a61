"""The road as a newcomer walks it (issue 26, points 1-5): the README's dataset section
on real KITTI frames, and what each command says when it would silently do nothing.

1. ``fnp train`` / ``fnp relabel`` right after ``fnp seek --split train``: the frames are
   those of the seek folder.
2. ``fnp detect``'s minimum box size; detection files with degenerate boxes name the
   file and line in the file's coordinates.
3. ``fnp eval``: recall, the warnings on meaningless AP, swapped arguments.
4. Inert self-training says so, with the numbers, or refuses.
5. ``fnp train`` over an existing run; ``RUN/metrics.jsonl``.

Real-data cases link the frames of ``../shared/data/kitti/avod`` into a temporary KITTI
root with an ``ImageSets/`` folder, and skip where the data (or torch) are absent.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fnp import cli

try:
    import torch
except ImportError:  # pragma: no cover - depends on the environment
    torch = None  # type: ignore[assignment]

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("FNP_SHARED_DATA", ROOT.parent / "shared" / "data"))
AVOD = DATA / "kitti" / "avod" / "training"
needs_kitti = pytest.mark.skipif(not AVOD.is_dir(), reason=f"real KITTI frames not found at {AVOD} "
                                 "(../shared/data is not checked out; FNP_SHARED_DATA overrides)")
needs_torch = pytest.mark.skipif(torch is None, reason="torch is not importable (pip install 'fnp[train]')")

TRAIN = ["000007", "000008", "000142", "000217"]
VAL = ["000000", "000002"]
# a small, fast detector for the KITTI range (the smoke preset's, on coarser pillars)
FAST = ["--preset", "smoke", "--set", "epochs=2", "--set", "warmup_epochs=1", "--set", "progress=false",
        "--set", "num_workers=0", "--set", "detector.voxel_size=[0.64,0.64]",
        "--set", "detector.point_cloud_range=[0.0,-40.96,-3.0,71.68,40.96,1.0]"]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def error_line(cmd: str, rc: int, err: str) -> str:
    """The single ``fnp CMD: error:`` line of stderr (a progress bar aside)."""
    assert "Traceback" not in err, err
    assert rc == 1, (rc, err)
    lines = [s.strip() for s in re.split(r"[\r\n]", err) if f"fnp {cmd}: error: " in s]
    assert len(lines) == 1, err
    return lines[0]


def epochs(run_dir: Path) -> list[int]:
    """The ``epoch`` of each line of ``RUN/metrics.jsonl`` (each line strict JSON)."""
    return [strict_json(ln)["epoch"] for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]


def strict_json(text: str) -> Any:
    """``json.loads`` that refuses NaN and Infinity (Python's parser accepts them)."""
    def refuse(c: str) -> Any:
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``KITTI/training/*`` linked to the real frames, ``KITTI/ImageSets/{train,val}.txt``."""
    if not AVOD.is_dir():
        pytest.skip(f"real KITTI frames not found at {AVOD}")
    root = tmp_path_factory.mktemp("road") / "KITTI"
    split = root / "training"
    split.mkdir(parents=True)
    for folder in ("calib", "image_2", "label_2", "velodyne"):
        (split / folder).symlink_to(AVOD / folder, target_is_directory=True)
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "train.txt").write_text("".join(f"{f}\n" for f in TRAIN))
    (root / "ImageSets" / "val.txt").write_text("".join(f"{f}\n" for f in VAL))
    return root


@pytest.fixture(scope="module")
def seek_train(kitti_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """README step 2 on the train split (label 2D boxes instead of detections)."""
    out = tmp_path_factory.mktemp("seek") / "seek"
    assert cli.main(["seek", str(kitti_root), "--split", "train", "--out", str(out)]) == 0
    assert sorted(p.stem for p in out.glob("*.txt")) == TRAIN
    return out


# ---------------------------------------------------------------------------------------------
# 1. train / relabel right after fnp seek --split train


@needs_kitti
def test_seekdir_lists_the_frames_it_holds(seek_train: Path, tmp_path: Path) -> None:
    from fnp.data import seekdir

    assert seekdir.kitti_frames(seek_train) == TRAIN
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no KITTI result files"):
        seekdir.kitti_frames(tmp_path / "empty")


@needs_kitti
def test_kitti_source_takes_the_pseudo_label_frames_without_a_split(kitti_root: Path, seek_train: Path,
                                                                   tmp_path: Path) -> None:
    from fnp.frames import KittiSource

    src = KittiSource(kitti_root, novel=("Pedestrian", "Cyclist"), pseudo="files", pseudo_dir=seek_train)
    assert [src.frame_id(i) for i in range(len(src))] == TRAIN
    # a split still decides where one is given (and then a frame without its file is an error)
    with pytest.raises(FileNotFoundError, match="pseudo-label file not found"):
        KittiSource(kitti_root, split="val", novel=("Pedestrian",), pseudo="files",
                    pseudo_dir=seek_train).labels(0)
    # a seek folder of frames the dataset does not label: refused with the flags to add
    other = tmp_path / "other"
    other.mkdir()
    (other / "999999.txt").write_text("")
    with pytest.raises(FileNotFoundError, match=r"--split NAME or --frames ID"):
        KittiSource(kitti_root, novel=("Pedestrian",), pseudo="files", pseudo_dir=other)


@needs_kitti
@needs_torch
def test_readme_train_predict_relabel_after_seek_split_train(
    kitti_root: Path, seek_train: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """README step 3b and the fnp relabel line as written, right after step 2 (issue 26.1;
    before the fix: ``pseudo-label file not found: seek/000000.txt``), and RUN/metrics.jsonl
    one strict JSON line per epoch (26.5)."""
    from fnp.checkpoint import load_checkpoint

    run_dir = tmp_path / "runs" / "kitti"
    rc, out, err = run(capsys, "train", "--data", f"kitti:{kitti_root}", "--pseudo-labels", str(seek_train),
                       "--novel", "Pedestrian", "Cyclist", *FAST, "--out", str(run_dir))
    assert rc == 0, err
    ck = load_checkpoint(run_dir / "ckpt.pt")
    assert len(ck["state"]["labels"]) == len(TRAIN)
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    recs = [strict_json(ln) for ln in lines]
    assert [r["epoch"] for r in recs] == [0, 1]
    assert all(math.isfinite(r["train_loss"]) for r in recs)
    # epoch 1 self-trains: its record carries the round, thresholds included (inf -> null)
    rnd = recs[1]["relabel"]
    assert {"novel_predictions", "novel_kept", "base_threshold", "n_seeker_labels"} <= set(rnd)
    log = (run_dir / "train.log").read_text()
    assert "Infinity" not in log and "NaN" not in log
    if rnd["novel_kept"] == 0:  # an inert round says so, with its numbers
        assert "self-training adds nothing this round" in log

    pred = tmp_path / "runs" / "pred_train"
    assert cli.main(["predict", str(run_dir / "ckpt.pt"), "--data", f"kitti:{kitti_root}", "--split", "train",
                     "--out", str(pred)]) == 0
    capsys.readouterr()
    rc, out, err = run(capsys, "relabel", "--data", f"kitti:{kitti_root}", "--predictions", str(pred),
                       "--pseudo-labels", str(seek_train), "--out", str(tmp_path / "round1"))
    assert rc == 0, err
    assert sorted(p.stem for p in (tmp_path / "round1").glob("*.txt")) == TRAIN
    strict_json((tmp_path / "round1" / "relabel_state.json").read_text())
    assert f"{len(TRAIN)} frames" in out


# ---------------------------------------------------------------------------------------------
# 5. an existing run folder; metrics.jsonl


@needs_torch
def test_train_refuses_an_existing_run_without_resume_or_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fnp.checkpoint import load_checkpoint

    det = {"point_cloud_range": [-25.6, -25.6, -5.0, 25.6, 25.6, 3.0], "voxel_size": [0.8, 0.8],
           "backbone_channels": [16, 16, 32], "neck_channels": 16, "head_channels": 16}
    base = ["train", "--preset", "quick", "--out", str(tmp_path / "run"), "--set", "train_seeds=[0,2]",
            "--set", "val_seeds=[0,0]", "--set", "epochs=2", "--set", "warmup_epochs=2",
            "--set", "batch_size=1", "--set", "num_workers=0", "--set", "progress=false",
            "--set", "eval_every=0", "--set", f"detector={json.dumps(det)}"]
    rc, _, err = run(capsys, *base)
    assert rc == 0, err
    ckpt = tmp_path / "run" / "ckpt.pt"
    before = ckpt.read_bytes()
    log_before = (tmp_path / "run" / "train.log").read_text()
    assert epochs(tmp_path / "run") == [0, 1]
    # again, as is: refused in one line naming both ways out; nothing is touched
    msg = error_line("train", *run(capsys, *base)[::2])
    assert "already holds a training run" in msg and "--resume" in msg and "--force" in msg
    assert ckpt.read_bytes() == before and (tmp_path / "run" / "train.log").read_text() == log_before
    # --force: a new run there, its files replaced (not appended to)
    rc, _, err = run(capsys, *base, "--force", "--set", "seed=7")
    assert rc == 0, err
    assert load_checkpoint(ckpt)["config"]["seed"] == 7
    assert epochs(tmp_path / "run") == [0, 1]
    assert log_before not in (tmp_path / "run" / "train.log").read_text()


@needs_torch
def test_resume_rewrites_no_metrics_line_twice(tmp_path: Path) -> None:
    """A run stopped mid-way and resumed ends with one metrics line per epoch."""
    from fnp.train import TrainConfig, train

    def cfg(**kw: Any) -> Any:
        d: dict[str, Any] = {
            "train_seeds": [0, 2], "val_seeds": [0, 0], "epochs": 3, "warmup_epochs": 3, "batch_size": 1,
            "num_workers": 0, "eval_every": 0, "log_every": 0, "progress": False, "self_train": False,
            "detector": {"point_cloud_range": [-25.6, -25.6, -5.0, 25.6, 25.6, 3.0], "voxel_size": [0.8, 0.8],
                         "backbone_channels": [16, 16, 32], "neck_channels": 16, "head_channels": 16}}
        d.update(kw)
        return TrainConfig.from_json(d)

    train(cfg(stop_after_steps=3), tmp_path)  # epoch 0 done, epoch 1 half-way
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [strict_json(ln)["epoch"] for ln in lines] == [0]
    # a line of an epoch the checkpoint does not hold (a kill between the two writes)
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"epoch": 1, "train_loss": 1.0}) + "\n" + '{"epoch": 2, "tr')
    train(cfg(), tmp_path, resume=True)
    recs = [strict_json(ln) for ln in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in recs] == [0, 1, 2] and recs[1]["train_loss"] != 1.0
    assert np.isfinite([r["train_loss"] for r in recs]).all()


# ---------------------------------------------------------------------------------------------
# 3. fnp eval: recall, warnings, swapped arguments


def _recall_oracle(label_dir: Path, pred_dir: Path) -> dict[str, float]:
    """Recall of exact-copy predictions by hand: per difficulty, the share of the valid Car
    GT (truncation / occlusion / 2D height as KITTI's clean_data) that still has its copy."""
    from fnp.eval.kitti import DIFFICULTIES, MAX_OCCLUSION, MAX_TRUNCATION, MIN_HEIGHT

    out = {}
    for d, name in enumerate(DIFFICULTIES):
        valid = hit = 0
        for lab in sorted(label_dir.glob("*.txt")):
            kept = {" ".join(ln.split()[:15]) for ln in (pred_dir / lab.name).read_text().splitlines()}
            for ln in lab.read_text().splitlines():
                f = ln.split()
                if f[0] != "Car" or float(f[1]) > MAX_TRUNCATION[d] or int(f[2]) > MAX_OCCLUSION[d] \
                        or float(f[7]) - float(f[5]) <= MIN_HEIGHT[d]:
                    continue
                valid += 1
                hit += " ".join(f[:15]) in kept
        out[name] = hit / valid
    return out


def test_eval_prints_recall_and_warns_where_ap_says_little(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from kitti_fixtures import synthetic_kitti_folders

    label, _, pred = synthetic_kitti_folders(tmp_path, 4)
    # drop every other prediction: recall falls to what is left, whatever the scores
    for p in sorted(pred.glob("*.txt")):
        lines = p.read_text().splitlines()
        p.write_text("".join(ln + "\n" for ln in lines[::2]))
    want = _recall_oracle(label, pred)
    assert 0 < want["Moderate"] < 1
    rc, out, err = run(capsys, "eval", str(pred), str(tmp_path), "--classes", "Car",
                       "--json", str(tmp_path / "k.json"))
    assert rc == 0, err
    doc = strict_json((tmp_path / "k.json").read_text())
    for diff, r in want.items():
        assert doc["recall"]["Car"]["3d"][diff] == pytest.approx(r, abs=1e-12)
        assert doc["classes"]["Car"]["recall"]["bev"][diff] == pytest.approx(r, abs=1e-12)
    assert "Car recall @ 0.70, 0.70, 0.70" in out
    n_mod = doc["classes"]["Car"]["num_valid_gt"]["Moderate"]
    assert 0 < n_mod < 40
    # both warnings: few objects, and every score tied at 1
    assert any("fewer than 40" in w and f"{n_mod}" in w for w in doc["warnings"]), doc["warnings"]
    assert any("have the score 1" in w for w in doc["warnings"]), doc["warnings"]
    assert err.count("fnp eval: warning: Car:") == 2
    # distinct scores: no tie warning
    for i, p in enumerate(sorted(pred.glob("*.txt"))):
        lines = p.read_text().splitlines()
        p.write_text("".join(f"{ln.rsplit(' ', 1)[0]} {0.9 - 0.01 * (i * 10 + j):.4f}\n"
                             for j, ln in enumerate(lines)))
    rc, out, err = run(capsys, "eval", str(pred), str(tmp_path), "--classes", "Car")
    assert rc == 0 and "have the score" not in err and "fewer than 40" in err


def test_eval_result_api_recall_is_the_curve_at_its_lowest_threshold() -> None:
    """`KittiResult.max_recall` on a hand-made set: 3 valid cars, 2 found (one of them
    twice, the copy a false positive), plus a far-off false positive: recall 2/3."""
    from fnp.eval import KittiDet, KittiGT, kitti_eval

    boxes = np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [20, 5, 0, 4, 2, 1.5, 0], [30, -5, 0, 4, 2, 1.5, 0]])
    b2d = np.array([[100.0, 100, 200, 200], [300, 100, 400, 200], [500, 100, 600, 200]])
    gt = KittiGT(["Car"] * 3, b2d, boxes, np.zeros(3), np.zeros(3, np.int64))
    det_boxes = np.vstack([boxes[:2], boxes[:1], [[50.0, 0, 0, 4, 2, 1.5, 0]]])
    det = KittiDet(["Car"] * 4, np.vstack([b2d[:2], b2d[:1], [[700.0, 100, 800, 200]]]), det_boxes,
                   np.array([0.9, 0.8, 0.7, 0.6]))
    res = kitti_eval([gt], [det], classes=["Car"])
    np.testing.assert_allclose(res.max_recall, 2 / 3)
    assert res.recall_at("Car", "bev", "Hard") == pytest.approx(2 / 3)
    assert "Car recall @" in res.format()


@needs_kitti
def test_eval_refuses_swapped_arguments(kitti_root: Path, seek_train: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """``fnp eval label_2 seek_out``: before the fix a full table of AP and exit 0."""
    label_2 = kitti_root / "training" / "label_2"
    msg = error_line("eval", *run(capsys, "eval", str(label_2), str(seek_train))[::2])
    assert "swapped" in msg and f"fnp eval {seek_train} {label_2}" in msg and "seek_run.json" in msg
    # a plain folder of result files (no fnp seek files) is caught by its score column
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in TRAIN:
        (bare / f"{f}.txt").write_bytes((seek_train / f"{f}.txt").read_bytes())
    msg = error_line("eval", *run(capsys, "eval", str(label_2), str(bare))[::2])
    assert "16th score column" in msg and "swapped" in msg
    # the right order runs
    rc, out, err = run(capsys, "eval", str(seek_train), str(kitti_root / "training"), "--frames", *TRAIN)
    assert rc == 0, err


# ---------------------------------------------------------------------------------------------
# 4. self-training that would silently do nothing


def _box(x: float, y: float, dx: float = 4.0, dy: float = 1.8) -> list[float]:
    return [x, y, -1.0, dx, dy, 1.6, 0.0]


def test_a_round_whose_thresholds_let_nothing_through_says_why() -> None:
    """The KITTI smoke run's ``base_threshold: Infinity``: every base prediction is off its
    GT, so no score reaches precision 0.8; the round's record says so with the numbers, and
    its JSON has no Infinity."""
    from fnp.boxset import BoxSet, Source
    from fnp.io import json_safe
    from fnp.memory import BankConfig, MemoryBank
    from fnp.selftrain import RelabelConfig, RoundFrame, inert_round, relabel_round

    classes = ("Car", "Pedestrian")
    frames = [RoundFrame(f"{i:06d}", BoxSet.from_names([_box(10.0 + i, 0.0)], ["Car"], classes=classes,
                                                       source=Source.BASE_GT),
                         BoxSet.empty(classes)) for i in range(3)]
    # base (class 0) predictions 5 m beside their GT: false positives; novel ones at 0.3-0.5
    preds = [BoxSet.from_names([_box(10.0 + i, 5.0), _box(30.0, 3.0 * i, 0.8, 0.8)], ["Car", "Pedestrian"],
                               [0.9, 0.3 + 0.1 * i], classes=classes, source=Source.DETECTOR)
             for i in range(3)]
    cfg = RelabelConfig(novel_ids=(1,), base_ids=(0,), base_precision=0.8)
    res = relabel_round(preds, frames, {}, MemoryBank(BankConfig.fixed((1,), 8)), False, cfg,
                        lambda i: np.zeros((0, 4), np.float32), ("Car", "Pedestrian"))
    info = res.info
    assert info["novel_kept"] == 0 and info["novel_predictions"] == 3
    assert math.isinf(info["base_threshold"]) and info["base_predictions"] == 3
    assert info["base_best_precision"] == 0.0
    msg = inert_round(info)
    assert msg is not None
    for part in ("none of the 3 novel-class predictions", "threshold is infinite", "the 3 base-class",
                 "precision 0.0 at best", "base_precision 0.8", "best novel score is 0.5"):
        assert part in msg, msg
    text = json.dumps(json_safe(info), allow_nan=False)
    assert strict_json(text)["base_threshold"] is None
    # without the base rule the EMA lets them through: nothing to say
    res = relabel_round(preds, frames, {}, MemoryBank(BankConfig.fixed((1,), 8)), False,
                        RelabelConfig(novel_ids=(1,), base_ids=(0,), base_precision=None),
                        lambda i: np.zeros((0, 4), np.float32))
    assert res.info["novel_kept"] == 3 and inert_round(res.info) is None
    # a detector that predicts no novel object at all
    none = [p.select([0]) for p in preds]
    res = relabel_round(none, frames, {}, MemoryBank(BankConfig.fixed((1,), 8)), False, cfg,
                        lambda i: np.zeros((0, 4), np.float32))
    assert "predicted no novel-class object" in (inert_round(res.info) or "")


@pytest.fixture(scope="module")
def nusc_no_2d(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic dataroot's mmdetection3d info: every ``cam_instances`` is empty."""
    from fnp.sim.nuscenes_dataroot import write_dataroot

    ds = write_dataroot(tmp_path_factory.mktemp("nusc"), n_scenes=2, samples_per_scene=1, seed=5,
                        images=False)
    assert ds.info_path is not None
    return ds.info_path


def test_seek_nuscenes_without_2d_boxes_or_dets_refuses(nusc_no_2d: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Before: exit 0 with "0 2D boxes" and empty results."""
    msg = error_line("seek", *run(capsys, "seek", "--nuscenes", str(nusc_no_2d), "--out",
                                  str(tmp_path / "s"))[::2])
    assert "none of its 2 samples has label 2D boxes" in msg and "--dets" in msg


def test_nuscenes_source_seeker_without_2d_boxes_refuses(nusc_no_2d: Path) -> None:
    """``fnp train --data nuscenes:INFO`` without --pseudo-labels trained with
    ``n_seeker_labels: 0``: the source now refuses, naming the way out."""
    from fnp.frames import NuScenesSource

    with pytest.raises(ValueError, match=r"no pseudo-label for the novel classes .* --pseudo-labels SEEK"):
        NuScenesSource(nusc_no_2d, novel=("pedestrian",), pseudo="seeker")
    assert len(NuScenesSource(nusc_no_2d, novel=("pedestrian",), pseudo="none")) == 2


@needs_torch
def test_train_nuscenes_info_without_2d_boxes_refuses(nusc_no_2d: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    msg = error_line("train", *run(capsys, "train", "--data", f"nuscenes:{nusc_no_2d}", "--preset", "smoke",
                                   "--out", str(tmp_path / "run"))[::2])
    assert "cam_instances" in msg and "--pseudo-labels" in msg
    assert not (tmp_path / "run" / "ckpt.pt").exists()


PCDET = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"


@needs_kitti
def test_export_novel_in_lower_case_refuses_with_the_name(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Before: exit 0, "pseudo-labels added: none"."""
    seek = tmp_path / "seek"
    assert cli.main(["seek", str(AVOD), "--out", str(seek), "--frames", *"012345", "--gt2d"]) == 0
    capsys.readouterr()
    base = ["export", str(seek), "--format", "kitti", "--infos", str(PCDET), "--out", str(tmp_path / "l2")]
    msg = error_line("export", *run(capsys, *base, "--novel", "pedestrian", "cyclist")[::2])
    assert "'pedestrian' -> 'Pedestrian'" in msg and "'cyclist' -> 'Cyclist'" in msg
    assert "case-sensitive" in msg
    rc, out, err = run(capsys, *base, "--novel", "Pedestrian", "Cyclist")
    assert rc == 0 and "pseudo-labels added: Pedestrian" in out, (out, err)
    # a real class that the pseudo-labels lack: it runs and says it added nothing
    rc, out, err = run(capsys, *base, "--novel", "Tram")
    assert rc == 0 and "warning: no pseudo-label of the novel classes ['Tram']" in err


# ---------------------------------------------------------------------------------------------
# 2. fnp detect's minimum size; detection files the seeker cannot take


def test_select_drops_boxes_under_the_minimum_size_and_counts_them() -> None:
    from fnp.detect2d import DetectConfig, DetectStats, select_boxes

    boxes = np.array([[0.0, 187.5, 1e-12, 375.0],    # the random model's sliver: 1e-12 px wide
                      [10.0, 10.0, 11.5, 60.0],      # 1.5 px wide
                      [10.0, 70.0, 60.0, 71.9],      # 1.9 px high
                      [100.0, 100.0, 102.0, 102.0],  # exactly 2 px: kept
                      [200.0, 100.0, 260.0, 160.0]])
    scores = np.array([[0.9], [0.8], [0.7], [0.6], [0.5]])
    st = DetectStats(min_size=2.0)
    b, s, _ = select_boxes(boxes, scores, ["car"], DetectConfig(threshold=0.1, nms_iou=None), 1242, 375, st)
    np.testing.assert_array_equal(b, boxes[[3, 4]])
    assert (st.small, st.outside, st.boxes) == (3, 0, 2)
    assert "3 under 2 px wide or high and dropped" in st.summary()
    # --min-size 0 keeps every box with some area
    st0 = DetectStats()
    b0, _, _ = select_boxes(boxes, scores, ["car"], DetectConfig(threshold=0.1, nms_iou=None, min_size=0.0),
                            1242, 375, st0)
    assert len(b0) == 5 and st0.small == 0
    with pytest.raises(ValueError, match="min_size"):
        DetectConfig(min_size=-1.0)


def _dets_file(path: Path, boxes: list[list[float]], labels: list[str]) -> Path:
    rec = {"frame": "000008", "camera": "image_2", "width": 1242, "height": 375, "boxes": boxes,
           "scores": [0.9] * len(boxes), "labels": labels}
    path.write_text(json.dumps(rec) + "\n")
    return path


@needs_kitti
def test_seek_takes_a_detection_file_with_slivers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: ``boxes: expected x2 > x1 and y2 > y1, got [6842, 7029.5, 6842, 7217] in row 1``
    (the sliver moved by the 2D NMS's class offset lost its width in float32)."""
    dets = _dets_file(tmp_path / "d.jsonl",
                      [[300.0, 150.0, 420.0, 260.0], [0.0, 187.5, 1e-12, 375.0], [500.0, 160.0, 530.0, 230.0],
                       [100.0, 10.0, 100.000001, 20.0]],
                      ["Car", "Pedestrian", "Pedestrian", "Car"])
    from fnp import detections as fd

    s = fd.read_jsonl(dets)
    # the 1e-6 px box has no width in float32 (the seeker's precision): dropped, counted
    assert s.num_dropped == 1 and s.num_boxes == 3
    rc, out, err = run(capsys, "seek", str(AVOD), "--dets", str(dets), "--frames", "8",
                       "--out", str(tmp_path / "o"))
    assert rc == 0, err
    assert "3 2D boxes" in out


def test_detection_reader_names_file_line_image_and_the_file_values(tmp_path: Path) -> None:
    from fnp import detections as fd

    p = _dets_file(tmp_path / "d.jsonl", [[10.0, 10.0, 20.0, 20.0], [0.0, 0.0, 1e39, 10.0]], ["Car", "Car"])
    with pytest.raises(ValueError) as e:
        fd.read_jsonl(p)
    msg = str(e.value)
    assert f"{p}: line 1" in msg and "image 000008/image_2" in msg and "'boxes'[1]" in msg and "1e+39" in msg
    p = _dets_file(tmp_path / "e.jsonl", [[30.0, 10.0, 20.0, 20.0]], ["Car"])
    with pytest.raises(ValueError,
                       match=r"line 1 \(image 000008/image_2\): 'boxes'\[0\] = \[30.0, 10.0, 20.0"):
        fd.read_jsonl(p)


def test_prefilter_nms_on_slivers_matches_group_by_group_nms() -> None:
    """The seeker's 2D NMS (one call on class-offset boxes) against an oracle that runs it
    class by class on the caller's boxes, with and without slivers among them."""
    from fnp import _core
    from fnp.seeker import prefilter_2d

    rng = np.random.default_rng(3)
    for sliver in (False, True):
        xy = rng.uniform(0, 1000, (40, 2))
        wh = rng.uniform(5, 80, (40, 2))
        b = np.hstack([xy, xy + wh]).astype(np.float32)
        if sliver:
            b[5, 2] = b[5, 0] + np.float32(1e-4)  # a width float32 keeps at x < 1000, loses at 2000
        cls = rng.integers(0, 3, 40)
        sc = rng.uniform(0.2, 1, 40).astype(np.float32)
        reason = prefilter_2d(b, sc, np.zeros(40, np.int64), cls.tolist(), 0.0, 0.3)
        kept = np.zeros(40, bool)
        for c in range(3):
            idx = np.flatnonzero(cls == c)
            kept[idx[np.asarray(_core.nms_2d(b[idx], sc[idx], 0.3))]] = True
        np.testing.assert_array_equal(reason == 0, kept)
