"""Torch detector and self-training loop: import hygiene, learning, exact resume, DDP.

Everything runs on CPU with a small BEV grid (51.2 m square, 0.4 m pillars) and a
handful of synthetic frames; the file takes well under 90 s on two cores.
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

needs_torch = pytest.mark.skipif(torch is None, reason="torch is not importable (pip install 'fnp[train]')")

SMALL_DET: dict[str, Any] = {
    "point_cloud_range": [-25.6, -25.6, -5.0, 25.6, 25.6, 3.0],
    "voxel_size": [0.4, 0.4],
    "backbone_channels": [16, 32, 64],
    "neck_channels": 32,
    "head_channels": 16,
}


def small_config(**kw: Any) -> Any:
    from fnp.train import TrainConfig

    base: dict[str, Any] = {
        "train_seeds": [0, 4], "val_seeds": [1000, 1002], "epochs": 2, "warmup_epochs": 1,
        "batch_size": 2, "num_workers": 0, "lr": 3e-3, "eval_every": 0, "log_every": 0,
        "progress": False, "deterministic": True, "detector": dict(SMALL_DET),
    }
    base.update(kw)
    return TrainConfig.from_json(base)


def test_import_fnp_does_not_import_torch() -> None:
    code = (
        "import sys, fnp, fnp.sim, fnp.memory, fnp.simulate, fnp.eval, fnp.cli, fnp.seeker\n"
        "assert 'torch' not in sys.modules, 'import fnp pulled in torch'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@needs_torch
def test_pillars_scatter_matches_a_loop() -> None:
    from fnp.detector import DetectorConfig, PillarFeatureNet, collate_points

    cfg = DetectorConfig.from_json(SMALL_DET)
    net = PillarFeatureNet(cfg).eval()
    rng = np.random.default_rng(0)
    pts = [np.c_[rng.uniform(-30, 30, (500, 2)), rng.uniform(-6, 4, (500, 1)), rng.random((500, 1))]
           for _ in range(2)]
    with torch.no_grad():
        bev = net(collate_points(pts), 2)
    nx, ny = cfg.grid_size
    assert bev.shape == (2, cfg.pfn_channels, ny, nx)
    # the occupied cells are exactly the pillars with in-range points
    for b, p in enumerate(pts):
        r = cfg.point_cloud_range
        m = ((p[:, 0] >= r[0]) & (p[:, 0] < r[3]) & (p[:, 1] >= r[1]) & (p[:, 1] < r[4])
             & (p[:, 2] >= r[2]) & (p[:, 2] < r[5]))
        ix = np.floor((p[m, 0] - r[0]) / cfg.voxel_size[0]).astype(int)
        iy = np.floor((p[m, 1] - r[1]) / cfg.voxel_size[1]).astype(int)
        occ = np.zeros((ny, nx), bool)
        occ[iy, ix] = True
        got = (bev[b].abs().sum(0) > 0).numpy()
        assert not (got & ~occ).any()
        assert got.sum() >= 0.95 * occ.sum()  # a pillar whose features all ReLU to 0 reads empty


@needs_torch
def test_targets_and_decode_round_trip() -> None:
    """Perfect heat maps and regressions decode back to the boxes."""
    from fnp.detector import DetectorConfig, build_targets, decode

    cfg = DetectorConfig.from_json(SMALL_DET)
    boxes = np.array([[5.3, -3.1, -1.0, 4.5, 1.9, 1.6, 0.3], [-12.0, 8.2, -0.8, 0.7, 0.6, 1.7, -2.0]])
    labels = np.array([0, 5])
    t = build_targets(boxes, labels, np.array([1.0, 0.5]), cfg)
    assert t["mask"].sum() == 2 and t["heatmap"].max() == 1.0
    assert t["hm_weight"].min() == pytest.approx(0.5)
    wd, ht = cfg.feature_size
    reg = np.zeros((8, ht * wd), np.float32)
    for k in range(2):
        reg[:, t["ind"][k]] = t["box"][k]
    logit = np.log(np.clip(t["heatmap"], 1e-6, 1 - 1e-6) / (1 - np.clip(t["heatmap"], 1e-6, 1 - 1e-6)))
    out = {"hm": torch.from_numpy(logit[None]), "reg": torch.from_numpy(reg.reshape(1, 8, ht, wd))}
    p = decode(out, cfg)[0]
    assert len(p) >= 2
    top = p.boxes[np.argsort(-p.scores)[:2]]
    for b, lab in zip(boxes, labels, strict=True):
        d = np.hypot(*(top[:, :2] - b[:2]).T)
        j = int(d.argmin())
        assert d[j] < 1e-3 and p.labels[np.argsort(-p.scores)[:2]][j] == lab
        np.testing.assert_allclose(top[j, 3:6], b[3:6], rtol=1e-5)
        assert abs(np.angle(np.exp(1j * (top[j, 6] - b[6])))) < 1e-5


@needs_torch
def test_loop_learns_and_recovers_training_boxes(tmp_path: Path) -> None:
    from fnp.train import load_frames, load_model, train

    # 2 frames, 1 step per epoch, 30 steps, no augmentation: overfit.
    cfg = small_config(train_seeds=[0, 2], epochs=30, warmup_epochs=30, self_train=False,
                       augment=False, lr=1e-2, pct_start=0.2)

    res = train(cfg, tmp_path)
    losses = [h["train_loss"] for h in res.history]
    assert losses[-1] < 0.3 * losses[0], losses
    model = load_model(tmp_path / "ckpt.pt")
    frames = load_frames(range(0, 2), cfg)
    preds = model.predict([f.points for f in frames])
    r = cfg.detector.point_cloud_range
    hit = total = 0
    for fd, p in zip(frames, preds, strict=True):
        inside = (np.abs(fd.gt_boxes[:, 0]) < r[3] - 1) & (np.abs(fd.gt_boxes[:, 1]) < r[4] - 1)
        base = np.isin(fd.gt_labels, cfg.detector.base_ids) & inside & (fd.num_points >= 5)
        for b, lab in zip(fd.gt_boxes[base], fd.gt_labels[base], strict=True):
            same = p.labels == lab
            d = np.hypot(p.boxes[same, 0] - b[0], p.boxes[same, 1] - b[1])
            hit += bool(same.any() and d.min() < 2.0)
            total += 1
    assert total >= 5
    assert hit / total >= 0.5, (hit, total)  # centre within 2 m, same class


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from fnp.train import load_checkpoint, train

    out = tmp_path_factory.mktemp("full")
    train(small_config(), out)
    return load_checkpoint(out / "ckpt.pt")


@needs_torch
@pytest.mark.parametrize("ckpt_every_steps", [1, 0])
def test_resume_after_interruption_gives_the_same_weights(
    tmp_path: Path, uninterrupted: dict[str, Any], ckpt_every_steps: int
) -> None:
    """Stop in the middle of epoch 1 (after relabelling and pasting started), resume.

    With step checkpoints the run continues at the next batch; without them it
    redoes epoch 1 from the epoch-0 checkpoint. Either way the final weights,
    optimiser moments and bank equal the uninterrupted run's."""
    from fnp.train import _bank_from_bytes, load_checkpoint, train

    cfg = small_config(ckpt_every_steps=ckpt_every_steps, stop_after_steps=3)
    r1 = train(cfg, tmp_path)
    assert r1.stopped
    mid = load_checkpoint(tmp_path / "ckpt.pt")
    assert mid["state"]["epoch"] == 1
    assert mid["state"]["step_in_epoch"] == (1 if ckpt_every_steps else 0)
    r2 = train(small_config(ckpt_every_steps=ckpt_every_steps), tmp_path, resume=True)
    assert not r2.stopped
    end = load_checkpoint(tmp_path / "ckpt.pt")
    ref = uninterrupted
    assert end["state"]["global_step"] == ref["state"]["global_step"] == 4
    for k, v in ref["model"].items():
        assert torch.equal(v, end["model"][k]), k
    for a, b in zip(ref["optimizer"]["state"].values(), end["optimizer"]["state"].values(), strict=True):
        assert torch.equal(a["exp_avg"], b["exp_avg"])
    assert _bank_from_bytes(ref["bank"]).same_as(_bank_from_bytes(end["bank"]))
    assert len(_bank_from_bytes(end["bank"])) > 0
    assert sum(h["pasted"] for h in end["state"]["history"]) > 0


@needs_torch
def test_cli_predict_writes_labels(tmp_path: Path, uninterrupted: dict[str, Any]) -> None:
    from fnp.cli import main

    ck = tmp_path / "ckpt.pt"
    torch.save(uninterrupted, ck)
    assert main(["predict", str(ck), "--frames", "0:2", "--out", str(tmp_path / "pred")]) == 0
    for s in (0, 1):
        lines = (tmp_path / "pred" / f"{s}.txt").read_text().splitlines()
        js = json.loads((tmp_path / "pred" / f"{s}.json").read_text())
        assert len(lines) == len(js["boxes"])
        for ln in lines:
            f = ln.split()
            assert len(f) == 9 and f[0] in uninterrupted["config"]["detector"]["classes"]


@needs_torch
def test_config_presets_and_overrides(tmp_path: Path) -> None:
    from fnp.train import PRESETS, TrainConfig, config_from_args

    cfg = config_from_args(None, "quick", ["epochs=3", "detector.voxel_size=[0.4,0.4]", "preset=reference"])
    assert cfg.epochs == 3 and cfg.detector.voxel_size == (0.4, 0.4) and cfg.preset == "reference"
    assert cfg.bank_config().reset_each_epoch and cfg.propagator_config().drop.p_drop == 0.5
    assert cfg.propagator_config().paste.heading_noise == "uniform"
    p = tmp_path / "c.json"
    p.write_text(json.dumps(PRESETS["fixed"].to_json()))
    assert config_from_args(str(p), None, []) == TrainConfig()
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_json({"nope": 1})


DDP_SCRIPT = """
import json, os, sys
import torch
from fnp.train import TrainConfig, train
cfg = TrainConfig.from_json(json.loads(open(sys.argv[1]).read()))
res = train(cfg, sys.argv[2])
torch.save(res.model.state_dict(), os.path.join(sys.argv[2], f"rank{os.environ['RANK']}.pt"))
torch.distributed.destroy_process_group()
"""


@needs_torch
def test_ddp_two_gloo_ranks_train_the_same_model(tmp_path: Path) -> None:
    cfg = small_config(batch_size=1, epochs=2, warmup_epochs=1)
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_json()))
    (tmp_path / "run.py").write_text(textwrap.dedent(DDP_SCRIPT))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         str(tmp_path / "run.py"), str(tmp_path / "cfg.json"), str(tmp_path / "out")],
        capture_output=True, text=True, timeout=180, env=env,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    a = torch.load(tmp_path / "out" / "rank0.pt")
    b = torch.load(tmp_path / "out" / "rank1.pt")
    ck = torch.load(tmp_path / "out" / "ckpt.pt", weights_only=False)
    assert ck["state"]["global_step"] == 4  # 4 frames / (2 ranks x 1) x 2 epochs
    init = None
    for name, v in a.items():
        if "running" in name or "num_batches" in name:
            continue  # BN statistics are per rank (DDP broadcasts them at each forward)
        assert torch.equal(v, b[name]), name
        init = v
    assert init is not None


def _frame(gt_xy: list[tuple[float, float]], gt_labels: list[int]) -> Any:
    from fnp.train import FrameData

    n = len(gt_xy)
    boxes = np.zeros((n, 7))
    boxes[:, :2] = np.array(gt_xy, float).reshape(-1, 2)
    boxes[:, 3:6] = 1.0
    e = np.zeros((0, 7))
    return FrameData(0, np.zeros((0, 4), np.float32), boxes, ("car",) * n, np.array(gt_labels, np.int64),
                     np.ones(n, np.int64), e, np.zeros(0, np.int64), np.zeros(0))


def _preds(xy: list[tuple[float, float]], scores: list[float], labels: list[int]) -> Any:
    from fnp.detector import Predictions

    b = np.zeros((len(xy), 7))
    b[:, :2] = np.array(xy, float).reshape(-1, 2)
    return Predictions(b, np.array(scores, float), np.array(labels, np.int64))


@needs_torch
def test_base_calibrated_threshold_hand_computed() -> None:
    from fnp.train import base_calibrated_threshold

    # Class 0 is base, class 1 novel (ignored). By score: 0.9 TP, 0.8 FP (2 m off), 0.7 TP,
    # 0.6 duplicate of the 0.9 object (FP), 0.5 TP. Cumulative precision 1, 1/2, 2/3, 2/4, 3/5.
    fd = _frame([(0, 0), (10, 0), (20, 0), (30, 0)], [0, 0, 0, 1])
    p = _preds([(0.2, 0), (5, 5), (10, 0.5), (0, 0.3), (20, 0), (30, 0)],
               [0.9, 0.8, 0.7, 0.6, 0.5, 0.95], [0, 0, 0, 0, 0, 1])
    assert base_calibrated_threshold([p], [fd], [0], 0.6, 1.0) == pytest.approx(0.5)
    assert base_calibrated_threshold([p], [fd], [0], 0.65, 1.0) == pytest.approx(0.7)
    assert base_calibrated_threshold([p], [fd], [0], 1.0, 1.0) == pytest.approx(0.9)
    # A tighter match radius turns the 0.7 box (0.5 m off) into a false positive.
    assert base_calibrated_threshold([p], [fd], [0], 0.65, 0.4) == pytest.approx(0.9)
    # No base prediction, or no threshold reaching the precision: keep nothing.
    assert base_calibrated_threshold([_preds([], [], [])], [fd], [0], 0.5, 1.0) == float("inf")
    miss = _preds([(50, 50)], [0.9], [0])
    assert base_calibrated_threshold([miss], [fd], [0], 0.5, 1.0) == float("inf")


@needs_torch
def test_base_calibrated_threshold_matches_brute_force() -> None:
    from fnp.train import base_calibrated_threshold

    rng = np.random.default_rng(3)
    for _ in range(30):
        frames, preds = [], []
        for _f in range(3):
            g = rng.uniform(0, 20, (6, 2))
            gl = rng.integers(0, 3, 6)
            frames.append(_frame([tuple(x) for x in g], list(gl)))
            k = int(rng.integers(0, 10))
            xy = np.concatenate([g[rng.integers(0, 6, k)] + rng.normal(0, 0.8, (k, 2))])
            preds.append(_preds([tuple(x) for x in xy], list(rng.permutation(k) / 10 + 0.05),
                                list(rng.integers(0, 3, k))))
        target = float(rng.uniform(0.3, 1.0))
        # Oracle: for every candidate t, greedy matching of the predictions >= t only.
        best = float("inf")
        for t in sorted({float(s) for p in preds for s, lab in zip(p.scores, p.labels, strict=True)
                         if lab in (0, 1)}):
            tp = n = 0
            for p, fd in zip(preds, frames, strict=True):
                for c in (0, 1):
                    sel = [i for i in np.argsort(-p.scores, kind="stable") if p.labels[i] == c]
                    free = [j for j in range(len(fd.gt_labels)) if fd.gt_labels[j] == c]
                    for i in sel:
                        if p.scores[i] < t:
                            continue
                        n += 1
                        d = [np.hypot(*(p.boxes[i, :2] - fd.gt_boxes[j, :2])) for j in free]
                        if d and min(d) <= 1.0:
                            free.pop(int(np.argmin(d)))
                            tp += 1
            if n and tp / n >= target:
                best = min(best, t)
        assert base_calibrated_threshold(preds, frames, [0, 1], target, 1.0) == pytest.approx(best)
