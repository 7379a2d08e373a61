"""Training, prediction and relabelling on real KITTI frames (``../shared/data``).

Seeker pseudo-labels from ``fnp seek``, a ``smoke`` run from the folder, exact resume
and two gloo ranks on real frames, an overfitting check through ``fnp predict`` /
``fnp eval``, ``fnp relabel`` against the in-loop round, ``fnp predict`` on the nuScenes
sample. Skips when the data or torch are absent. Tiny configs: CPU, shared cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

try:
    import torch
except ImportError:  # pragma: no cover - depends on the environment
    torch = None  # type: ignore[assignment]

import fnp

ROOT = Path(__file__).resolve().parents[1]
# the fnp this process imported (site-packages, or a checkout with its _core built): children
# import the same one, never the checkout's python/, which holds no _core under a pip install
FNP_PATH = str(Path(fnp.__file__).resolve().parents[1])
DATA = Path(os.environ.get("FNP_SHARED_DATA", ROOT.parent / "shared" / "data"))
AVOD = DATA / "kitti" / "avod"
NUSC_JSON = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.json"
pytestmark = [
    pytest.mark.skipif(not AVOD.is_dir(), reason=f"real KITTI frames not found at {AVOD} "
                       "(../shared/data is not checked out; FNP_SHARED_DATA overrides)"),
    pytest.mark.skipif(torch is None, reason="torch is not importable (pip install 'fnp[train]')"),
]

# front-only range divisible by the total stride 8 at 0.64 m pillars: 112 x 128 cells
TINY_DET: dict[str, Any] = {
    "classes": ["Car", "Pedestrian", "Cyclist"], "novel": ["Pedestrian", "Cyclist"],
    "point_cloud_range": [0.0, -40.96, -3.0, 71.68, 40.96, 1.0], "voxel_size": [0.64, 0.64],
    "intensity_scale": 1.0, "pfn_channels": 16, "backbone_channels": [16, 16, 32],
    "backbone_layers": [1, 1, 1], "neck_channels": 16, "head_channels": 16,
}
FRAMES4 = ["000007", "000008", "000142", "000217"]


def tiny_config(**kw: Any) -> Any:
    from fnp.train import TrainConfig

    base: dict[str, Any] = {
        "data": f"kitti:{AVOD}", "data_frames": FRAMES4, "split": "custom", "epochs": 2,
        "warmup_epochs": 1, "batch_size": 2, "num_workers": 0, "lr": 3e-3, "eval_every": 0,
        "log_every": 0, "progress": False, "deterministic": True, "gt_sampling": True,
        "flip_axes": ["x"], "translate_std": 0.2, "base_precision": None, "min_score": 0.05,
        "detector": dict(TINY_DET),
    }
    base.update(kw)
    return TrainConfig.from_json(base)


@pytest.fixture(scope="module")
def seek_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from fnp.cli import main

    out = tmp_path_factory.mktemp("seek")
    assert main(["seek", str(AVOD), "--out", str(out)]) == 0
    assert len(list(out.glob("*.txt"))) == 13
    return out


def test_smoke_run_from_a_kitti_folder_loss_falls(tmp_path: Path, seek_dir: Path) -> None:
    from fnp.checkpoint import load_checkpoint
    from fnp.cli import main

    run = tmp_path / "run"
    assert main(["train", "--data", f"kitti:{AVOD}", "--pseudo-labels", str(seek_dir), "--preset", "smoke",
                 "--set", "epochs=3", "--set", "warmup_epochs=1", "--set", "progress=false",
                 "--out", str(run)]) == 0
    ck = load_checkpoint(run / "ckpt.pt")
    hist = ck["state"]["history"]
    assert len(hist) == 3 and hist[-1]["train_loss"] < 0.7 * hist[0]["train_loss"], hist
    assert sum(h["pasted"] for h in hist[1:]) > 0  # the propagator pasted bank objects
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["detector"]["novel"] == ["Pedestrian", "Cyclist"] and cfg["gt_sampling"]
    # the seeker's novel boxes became labels, base classes did not
    labels = ck["state"]["labels"]
    assert sum(len(lab["labels"]) for lab in labels) > 0
    assert all(set(lab["labels"].tolist()) <= {1, 2} for lab in labels)


def _weights_equal(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k, v in a.items():
        assert torch.equal(v, b[k]), k


def test_resume_is_exact_on_real_frames(tmp_path: Path, seek_dir: Path) -> None:
    from fnp.checkpoint import load_checkpoint
    from fnp.train import bank_from_bytes, train

    full = tmp_path / "full"
    train(tiny_config(pseudo_labels=str(seek_dir)), full)
    ref = load_checkpoint(full / "ckpt.pt")
    part = tmp_path / "part"
    r1 = train(tiny_config(pseudo_labels=str(seek_dir), stop_after_steps=3, ckpt_every_steps=1), part)
    assert r1.stopped
    mid = load_checkpoint(part / "ckpt.pt")
    assert (mid["state"]["epoch"], mid["state"]["step_in_epoch"]) == (1, 1)
    train(tiny_config(pseudo_labels=str(seek_dir), ckpt_every_steps=1, num_workers=1), part, resume=True)
    end = load_checkpoint(part / "ckpt.pt")
    assert end["state"]["global_step"] == ref["state"]["global_step"] == 4
    _weights_equal(ref["model"], end["model"])
    assert bank_from_bytes(ref["bank"]).same_as(bank_from_bytes(end["bank"]))
    assert len(bank_from_bytes(end["bank"])) > 0
    assert sum(h["pasted"] for h in end["state"]["history"]) > 0


DDP_SCRIPT = """
import json, os, sys
import torch
from fnp.train import TrainConfig, train
cfg = TrainConfig.from_json(json.loads(open(sys.argv[1]).read()))
res = train(cfg, sys.argv[2])
torch.save(res.model.state_dict(), os.path.join(sys.argv[2], f"rank{os.environ['RANK']}.pt"))
torch.distributed.destroy_process_group()
"""


def test_two_gloo_ranks_train_the_same_model_on_real_frames(tmp_path: Path, seek_dir: Path) -> None:
    from fnp.checkpoint import load_checkpoint

    cfg = tiny_config(pseudo_labels=str(seek_dir), batch_size=1)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_json()))
    (tmp_path / "run.py").write_text(textwrap.dedent(DDP_SCRIPT))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": FNP_PATH}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         str(tmp_path / "run.py"), str(tmp_path / "cfg.json"), str(tmp_path / "out")],
        capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    a = torch.load(tmp_path / "out" / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "out" / "rank1.pt", weights_only=True)
    ck = load_checkpoint(tmp_path / "out" / "ckpt.pt")
    assert ck["state"]["global_step"] == 4  # 4 frames / (2 ranks x 1) x 2 epochs
    n = 0
    for name, v in a.items():
        if "running" in name or "num_batches" in name:
            continue  # BN statistics are per rank (DDP broadcasts them at each forward)
        assert torch.equal(v, b[name]), name
        n += 1
    assert n > 10


def test_overfit_two_frames_predict_recovers_their_cars(tmp_path: Path) -> None:
    """Trained on the labels of two real frames, the detector finds their cars again
    (BEV IoU >= 0.5, score >= 0.3) through fnp predict's KITTI files; fnp eval reads them."""
    from fnp.cli import main
    from fnp.data import kitti
    from fnp.frames import KittiSource

    frames = ["000008", "000142"]
    det = {**TINY_DET, "point_cloud_range": [0.0, -40.0, -3.0, 70.4, 40.0, 1.0], "voxel_size": [0.4, 0.4],
           "backbone_channels": [16, 32, 64], "neck_channels": 32}
    cfg = tiny_config(data_frames=frames, novel_labels="none", self_train=False, augment=False,
                      gt_sampling=False, epochs=50, warmup_epochs=50, batch_size=1, lr=1e-2,
                      pct_start=0.2, detector=det)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_json()))
    run = tmp_path / "run"
    assert main(["train", "--config", str(tmp_path / "cfg.json"), "--out", str(run)]) == 0
    pred = tmp_path / "pred"
    assert main(["predict", str(run / "ckpt.pt"), "--data", f"kitti:{AVOD}", "--frame-ids", *frames,
                 "--out", str(pred), "--score-threshold", "0.3"]) == 0
    src = KittiSource(AVOD, frames=frames)
    hit = total = 0
    for i, fid in enumerate(frames):
        lab = src.frame(i).labels  # num_points counted on the FOV points the detector saw
        cars = np.array([n == "Car" for n in lab.gt.names]) & (lab.num_points >= 20)
        got = kitti.read_labels(pred / f"{fid}.txt", AVOD / "training" / "calib" / f"{fid}.txt")
        pb = got.boxes[np.array([n == "Car" for n in got.names], bool)]
        g = lab.gt.boxes[cars]
        total += len(g)
        if len(pb):
            hit += int((np.asarray(fnp.iou_bev(g, pb)).max(axis=1) >= 0.5).sum())
    assert total >= 12
    assert hit / total >= 0.8, (hit, total)
    assert main(["eval", str(pred), str(AVOD / "training"), "--frames", *frames, "--overlaps", "loose"]) == 0


def _fake_predictions(src: Any, rng: np.random.Generator) -> list[Any]:
    """Detector-like predictions per frame: jittered GT of all classes (base scores high,
    novel ones spread around the thresholds) plus a few background boxes."""
    from fnp.boxset import BoxSet, Source

    cls = {"Car": 0, "Pedestrian": 1, "Cyclist": 2}
    out = []
    for i in range(len(src)):
        lab = src.labels(i)
        names = lab.gt.names
        keep = [j for j, n in enumerate(names) if n in cls]
        b = lab.gt.boxes[keep].copy()
        b[:, :2] += rng.normal(0, 0.2, (len(b), 2))
        lb = np.array([cls[names[j]] for j in keep], np.int64)
        s = np.where(lb == 0, rng.uniform(0.6, 0.9, len(b)), rng.uniform(0.02, 0.5, len(b)))
        bg = np.c_[rng.uniform(5, 40, (3, 1)), rng.uniform(-10, 10, (3, 1)), np.full((3, 1), -1.0),
                   np.tile([0.8, 0.7, 1.7], (3, 1)), rng.uniform(-3, 3, (3, 1))]
        b = np.concatenate([b, bg])
        lb = np.concatenate([lb, [1, 2, 0]])
        s = np.concatenate([s, [0.3, 0.2, 0.25]])
        o = np.argsort(-s, kind="stable")
        out.append(BoxSet(b[o], lb[o], tuple(cls), s[o], np.full(len(o), Source.DETECTOR, np.int8)))
    return out


def _boxes_close(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a[:, :6], b[:, :6], atol=2e-4)
    np.testing.assert_allclose(np.angle(np.exp(1j * (a[:, 6] - b[:, 6]))), 0.0, atol=2e-4)  # mod 2 pi


def _banks_close(a: Any, b: Any) -> None:
    qa, qb = a.queues(), b.queues()
    assert sorted(qa) == sorted(qb)
    for c in qa:
        assert len(qa[c]) == len(qb[c]), c
        for x, y in zip(qa[c], qb[c], strict=True):
            _boxes_close(x.box[None], y.box[None])
            assert abs(x.score - y.score) < 1e-6 and x.source == y.source and x.frame_id == y.frame_id


def test_relabel_through_files_equals_the_in_loop_round(tmp_path: Path, seek_dir: Path) -> None:
    from fnp.boxset import BoxSet, Source
    from fnp.cli import main
    from fnp.commands.predict import kitti_result_lines
    from fnp.data import kitti
    from fnp.detector import DetectorConfig
    from fnp.frames import KittiSource
    from fnp.memory import BankConfig, MemoryBank
    from fnp.selftrain import RelabelConfig, relabel_round
    from fnp.train import round_frames

    frames = ["000001", "000007", "000142", "000217"]
    classes = ("Car", "Pedestrian", "Cyclist")
    src = KittiSource(AVOD, frames=frames, novel=("Pedestrian", "Cyclist"), pseudo="files",
                      pseudo_dir=seek_dir)
    dcfg = DetectorConfig.from_json(TINY_DET)
    rounds = round_frames(src, dcfg)
    assert sum(len(r.seek) for r in rounds) > 0
    cfg = RelabelConfig(dcfg.novel_ids, dcfg.base_ids, 0.9, 0.1, 0.8, 1.0)
    ema: dict[int, float] = {}
    bank = MemoryBank(BankConfig.fixed(dcfg.novel_ids, 60))
    rng = np.random.default_rng(0)
    old = seek_dir
    seeker_in_bank = False
    for rnd in (1, 2):
        preds = _fake_predictions(src, rng)
        pred_dir = tmp_path / f"pred{rnd}"
        pred_dir.mkdir()
        parsed = []  # what the files hold (4 decimals), the loop's input
        for i, fid in enumerate(frames):
            fr = src.frame(i)
            lines = kitti_result_lines(preds[i].boxes, preds[i].scores, preds[i].names,
                                       fr.meta["kitti_calib"], fr.meta["calib"])
            (pred_dir / f"{fid}.txt").write_text("".join(ln + "\n" for ln in lines))
            pl = kitti.read_labels(pred_dir / f"{fid}.txt", fr.meta["kitti_calib"])
            assert pl.scores is not None
            parsed.append(BoxSet.from_names(pl.boxes, pl.names, pl.scores, classes=classes,
                                            source=Source.DETECTOR))
        bank.on_epoch_start()
        res = relabel_round(parsed, rounds, ema, bank, seeker_in_bank, cfg,
                            lambda i: src.frame(i).points, classes)
        seeker_in_bank = True
        new = tmp_path / f"round{rnd}"
        assert main(["relabel", "--data", f"kitti:{AVOD}", "--frames", *frames, "--predictions",
                     str(pred_dir), "--pseudo-labels", str(old), "--out", str(new),
                     "--ema-momentum", "0.9", "--base-precision", "0.8"]) == 0
        st = json.loads((new / "relabel_state.json").read_text())
        assert st["round"] == rnd
        assert st["info"]["novel_kept"] == res.info["novel_kept"] > 0
        assert st["info"]["base_threshold"] == pytest.approx(res.info["base_threshold"], abs=1e-5)
        for c, v in ema.items():
            assert st["ema"][classes[c]] == pytest.approx(v, abs=1e-12)
        for i, fid in enumerate(frames):
            lab = res.labels[i]
            got = kitti.read_labels(new / f"{fid}.txt", src.frame(i).meta["kitti_calib"])
            assert got.names == [classes[c] for c in lab.labels]
            _boxes_close(got.boxes, lab.boxes)
            assert got.scores is not None
            np.testing.assert_allclose(got.scores, lab.scores, atol=1e-6)
            assert st["sources"][fid] == lab.source.tolist()
        _banks_close(MemoryBank.load(new / "bank.npz"), bank)
        assert len(bank) > 0
        old = new
    assert res.info["n_detector_labels"] > 0


def test_kitti_source_splits_and_errors(tmp_path: Path, seek_dir: Path) -> None:
    from fnp.frames import KittiSource

    root = tmp_path / "kitti"
    root.mkdir()
    (root / "training").symlink_to(AVOD / "training")
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "train.txt").write_text("000003\n7\n\n000009\n")
    src = KittiSource(root, split="train")
    assert [src.frame_id(i) for i in range(len(src))] == ["000003", "000007", "000009"]
    fr = src.frame(1)
    assert fr.points.dtype == np.float32 and fr.points.shape[1] == 4
    assert (fr.labels.num_points >= 0).all() and len(fr.labels.gt) == 4
    with pytest.raises(FileNotFoundError, match="val.txt"):
        KittiSource(root, split="val")
    (root / "ImageSets" / "bad.txt").write_text("000003\nabc\n")
    with pytest.raises(ValueError, match="bad.txt:2"):
        KittiSource(root, split="bad")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "000003.txt").write_text((seek_dir / "000003.txt").read_text())
    s2 = KittiSource(AVOD, frames=["000003", "000007"], novel=("Pedestrian",), pseudo="files",
                     pseudo_dir=partial)
    s2.labels(0)
    with pytest.raises(FileNotFoundError, match="000007.txt"):
        s2.labels(1)
    (partial / "000007.txt").write_text("Pedestrian 0 0 0 1 2 3 4 1.7 0.6 0.8 1 1.5 10 0\n")
    with pytest.raises(ValueError, match="16th score column"):
        s2.labels(1)


def test_training_frames_are_read_in_the_workers(tmp_path: Path) -> None:
    """The loop holds labels only: every point cloud of an epoch is read by a worker."""
    from fnp.frames import KittiSource
    from fnp.train import train

    log = tmp_path / "reads"

    class Logged(KittiSource):
        def frame(self, i: int) -> Any:
            with open(log, "a") as f:
                f.write(f"{os.getpid()}\n")
            return super().frame(i)

    src = Logged(AVOD, frames=FRAMES4, novel=("Pedestrian", "Cyclist"), pseudo="none")
    train(tiny_config(novel_labels="none", gt_sampling=False, epochs=1, num_workers=2), tmp_path / "r",
          source=src)
    pids = [int(x) for x in log.read_text().split()]
    assert len(pids) == 4 and os.getpid() not in pids


@pytest.mark.skipif(not NUSC_JSON.is_file(), reason=f"nuScenes sample not found at {NUSC_JSON}")
def test_predict_nuscenes_writes_devkit_results(tmp_path: Path) -> None:
    from fnp.checkpoint import save_checkpoint
    from fnp.cli import main
    from fnp.detector import PillarCenterNet
    from fnp.frames import NuScenesSource
    from fnp.train import TrainConfig

    det = {"point_cloud_range": [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0], "voxel_size": [0.8, 0.8],
           "backbone_channels": [16, 16, 16], "neck_channels": 16, "head_channels": 16}
    cfg = TrainConfig.from_json({"data": f"nuscenes:{NUSC_JSON}", "detector": det})
    torch.manual_seed(0)
    model = PillarCenterNet(cfg.detector).eval()
    save_checkpoint({"config": cfg.to_json(), "model": model.state_dict()}, tmp_path / "ckpt.pt")
    assert main(["predict", str(tmp_path / "ckpt.pt"), "--data", f"nuscenes:{NUSC_JSON}",
                 "--out", str(tmp_path / "p")]) == 0
    doc = json.loads((tmp_path / "p" / "results_nusc.json").read_text())
    assert doc["meta"]["use_lidar"] is True
    src = NuScenesSource(NUSC_JSON)
    fr = src.frame(0)
    assert fr.points.shape[1] == 5 and (fr.points[:, 4] == 0).all()  # keyframe, time lag 0
    boxes = doc["results"][fr.frame_id]
    p = model.predict([fr.points])[0]
    assert len(boxes) == len(p) > 0
    # back to the LiDAR frame: the devkit boxes are the predictions moved to global
    t = np.asarray(fr.meta["ego2global"]) @ np.asarray(fr.meta["lidar2ego"])
    for rec, b in zip(boxes[:20], p.boxes[:20], strict=True):
        g = np.asarray(rec["translation"])
        np.testing.assert_allclose(np.linalg.inv(t)[:3] @ np.r_[g, 1.0], b[:3], atol=1e-6)
        np.testing.assert_allclose(rec["size"], [b[4], b[3], b[5]], atol=1e-9)
        w, x, y, z = rec["rotation"]
        yaw_g = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        fwd = np.linalg.inv(t)[:3, :3] @ np.array([np.cos(yaw_g), np.sin(yaw_g), 0.0])
        assert abs(np.angle(np.exp(1j * (np.arctan2(fwd[1], fwd[0]) - b[6])))) < 1e-3
        assert rec["detection_name"] in cfg.detector.classes
    # fnp eval reads what fnp predict wrote
    assert main(["eval", "--nuscenes", str(NUSC_JSON), "--results",
                 str(tmp_path / "p" / "results_nusc.json")]) == 0


@pytest.mark.skipif(not NUSC_JSON.is_file(), reason=f"nuScenes sample not found at {NUSC_JSON}")
def test_train_on_nuscenes_infos_with_seek_json(tmp_path: Path) -> None:
    from fnp.checkpoint import load_checkpoint
    from fnp.cli import main

    seek = tmp_path / "seek"
    assert main(["seek", "--nuscenes", str(NUSC_JSON), "--out", str(seek)]) == 0
    det = json.dumps({"voxel_size": [0.8, 0.8], "backbone_channels": [16, 16, 16], "neck_channels": 16,
                      "head_channels": 16, "pfn_channels": 16})
    run = tmp_path / "run"
    assert main(["train", "--data", f"nuscenes:{NUSC_JSON}", "--setting", "setting1", "--pseudo-labels",
                 str(seek), "--preset", "smoke", "--set", "epochs=2", "--set", "warmup_epochs=1",
                 "--set", "batch_size=1", "--set", "num_workers=0", "--set", "progress=false",
                 "--set", f"detector={det}", "--out", str(run)]) == 0
    ck = load_checkpoint(run / "ckpt.pt")
    cfg = ck["config"]
    assert cfg["split"] == "setting1" and cfg["detector"]["point_cloud_range"][0] < 0
    assert cfg["detector"]["point_features"] == 5  # the time lag reaches the pillar net
    novel = {cfg["detector"]["classes"].index(c) for c in cfg["detector"]["novel"]}
    labels = ck["state"]["labels"][0]["labels"].tolist()
    assert labels and set(labels) <= novel  # seeker boxes of the novel classes only


def test_relabel_errors_are_one_line(
    tmp_path: Path, seek_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fnp.cli import main

    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / "000007.txt").write_text("Car -1 -1 0 1 2 30 40 1.5 1.6 3.9 1 1.7 10 0\n")  # no score
    base = ["relabel", "--data", f"kitti:{AVOD}", "--predictions", str(pred), "--pseudo-labels",
            str(seek_dir), "--out", str(tmp_path / "new")]
    cases = [(["--frames", "000007"], "16th score column"), (["--frames", "000008"], "000008.txt"),
             (["--frames", "000007", "--novel", "Truck"], "--novel"),
             (["--frames", "000007", "--min-score", "nan"], "--min-score")]
    for extra, msg in cases:
        assert main([*base, *extra]) == 1, extra
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and msg in err and "Traceback" not in err, err
    assert not (tmp_path / "new").exists()
