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
        "import fnp.frames, fnp.selftrain, fnp.augment, fnp.commands.relabel\n"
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
    from fnp.frames import SimSource
    from fnp.train import load_model, round_frames, train

    # 2 frames, 1 step per epoch, 30 steps, no augmentation: overfit.
    cfg = small_config(train_seeds=[0, 2], epochs=30, warmup_epochs=30, self_train=False,
                       augment=False, lr=1e-2, pct_start=0.2)

    res = train(cfg, tmp_path)
    losses = [h["train_loss"] for h in res.history]
    assert losses[-1] < 0.3 * losses[0], losses
    model = load_model(tmp_path / "ckpt.pt")
    src = SimSource(range(0, 2), cfg.profile, cfg.detector.novel)
    preds = model.predict([src.frame(i).points for i in range(2)])
    r = cfg.detector.point_cloud_range
    hit = total = 0
    for i, (rf, p) in enumerate(zip(round_frames(src, cfg.detector), preds, strict=True)):
        npts = src.labels(i).num_points[np.isin(src.labels(i).gt.names, cfg.detector.base)]
        inside = (np.abs(rf.base.boxes[:, 0]) < r[3] - 1) & (np.abs(rf.base.boxes[:, 1]) < r[4] - 1)
        base = inside & (npts >= 5)
        for b, lab in zip(rf.base.boxes[base], rf.base.labels[base], strict=True):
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
    from fnp.train import bank_from_bytes, load_checkpoint, train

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
    assert bank_from_bytes(ref["bank"]).same_as(bank_from_bytes(end["bank"]))
    assert len(bank_from_bytes(end["bank"])) > 0
    assert sum(h["pasted"] for h in end["state"]["history"]) > 0


@needs_torch
def test_cli_predict_writes_labels(tmp_path: Path, uninterrupted: dict[str, Any]) -> None:
    from fnp.checkpoint import save_checkpoint
    from fnp.cli import main

    ck = tmp_path / "ckpt.pt"
    save_checkpoint(uninterrupted, ck)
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
    from fnp.commands.train import config_from_args
    from fnp.train import PRESETS, TrainConfig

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
    ck = torch.load(tmp_path / "out" / "ckpt.pt", weights_only=True)
    assert ck["state"]["global_step"] == 4  # 4 frames / (2 ranks x 1) x 2 epochs
    init = None
    for name, v in a.items():
        if "running" in name or "num_batches" in name:
            continue  # BN statistics are per rank (DDP broadcasts them at each forward)
        assert torch.equal(v, b[name]), name
        init = v
    assert init is not None


_CLASSES3 = ("a", "b", "c")


def _frame(gt_xy: list[tuple[float, float]], gt_labels: list[int]) -> Any:
    from fnp.boxset import BoxSet, Source
    from fnp.selftrain import RoundFrame

    n = len(gt_xy)
    boxes = np.zeros((n, 7))
    boxes[:, :2] = np.array(gt_xy, float).reshape(-1, 2)
    boxes[:, 3:6] = 1.0
    return RoundFrame("0", BoxSet(boxes, np.array(gt_labels, np.int64), _CLASSES3, np.ones(n),
                                  np.full(n, Source.BASE_GT, np.int8)), BoxSet.empty(_CLASSES3))


def _preds(xy: list[tuple[float, float]], scores: list[float], labels: list[int]) -> Any:
    from fnp.boxset import BoxSet, Source

    b = np.zeros((len(xy), 7))
    b[:, :2] = np.array(xy, float).reshape(-1, 2)
    return BoxSet(b, np.array(labels, np.int64), _CLASSES3, np.array(scores, float),
                  np.full(len(xy), Source.DETECTOR, np.int8))


@needs_torch
def test_base_calibrated_threshold_hand_computed() -> None:
    from fnp.selftrain import base_calibrated_threshold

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
    from fnp.selftrain import base_calibrated_threshold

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
                    free = [j for j in range(len(fd.base)) if fd.base.labels[j] == c]
                    for i in sel:
                        if p.scores[i] < t:
                            continue
                        n += 1
                        d = [np.hypot(*(p.boxes[i, :2] - fd.base.boxes[j, :2])) for j in free]
                        if d and min(d) <= 1.0:
                            free.pop(int(np.argmin(d)))
                            tp += 1
            if n and tp / n >= target:
                best = min(best, t)
        assert base_calibrated_threshold(preds, frames, [0, 1], target, 1.0) == pytest.approx(best)


# ---------------------------------------------------------------------------
# Checkpoints are data (issue 16 item 1, issue 13 item 7)
# ---------------------------------------------------------------------------


class _RunsCode:
    """Unpickling this writes a marker file: what a crafted checkpoint would do."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (Path(self.marker), "code ran"))


@needs_torch
@pytest.mark.parametrize("where", ["top", "nested"])
def test_crafted_checkpoint_is_refused_and_its_code_does_not_run(
    tmp_path: Path, uninterrupted: dict[str, Any], where: str
) -> None:
    from fnp.checkpoint import load_checkpoint
    from fnp.cli import main
    from fnp.train import load_model

    marker = tmp_path / "marker"
    ck = dict(uninterrupted)
    if where == "top":
        ck["payload"] = _RunsCode(str(marker))
    else:
        ck["state"] = {**ck["state"], "history": [{"x": _RunsCode(str(marker))}]}
    path = tmp_path / "ckpt.pt"
    torch.save(ck, path)  # a plain pickle, as an attacker would write it
    for call in (lambda: load_checkpoint(path), lambda: load_model(path)):
        with pytest.raises(ValueError, match="refused") as e:
            call()
        assert str(path) in str(e.value)
        assert not marker.exists()
    assert main(["predict", str(path), "--frames", "0", "--out", str(tmp_path / "p")]) == 1
    assert not marker.exists()
    run = tmp_path / "run"
    run.mkdir()
    torch.save(ck, run / "ckpt.pt")
    with pytest.raises(ValueError, match="refused"):
        from fnp.train import train

        train(small_config(), run, resume=True)
    assert not marker.exists()


@needs_torch
def test_truncated_checkpoint_is_a_one_line_error_naming_the_file(
    tmp_path: Path, uninterrupted: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    from fnp.checkpoint import load_checkpoint, save_checkpoint
    from fnp.cli import main

    good = tmp_path / "good.pt"
    save_checkpoint(uninterrupted, good)
    data = good.read_bytes()
    for n in (0, 10, len(data) // 2, len(data) - 5):
        bad = tmp_path / f"cut{n}.pt"
        bad.write_bytes(data[:n])
        with pytest.raises(ValueError, match="truncated or corrupt") as e:
            load_checkpoint(bad)
        assert str(bad) in str(e.value)
        assert main(["predict", str(bad), "--frames", "0", "--out", str(tmp_path / "p")]) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and str(bad) in err and "Traceback" not in err
    # a data-only file that is not an fnp checkpoint
    other = tmp_path / "other.pt"
    torch.save({"model": {}}, other)
    with pytest.raises(ValueError, match="not an fnp training checkpoint"):
        load_checkpoint(other)


@needs_torch
def test_checkpoint_round_trips_weights_only(uninterrupted: dict[str, Any]) -> None:
    from fnp.train import TrainConfig, TrainState, bank_from_bytes

    classes = TrainConfig.from_json(uninterrupted["config"]).detector.classes
    st = TrainState.from_dict(uninterrupted["state"], bank_from_bytes(uninterrupted["bank"]), classes)
    again = TrainState.from_dict(st.to_dict(), st.selftrain.bank, classes)
    assert again.epoch == st.epoch == 2 and again.epoch_seed == st.epoch_seed
    assert again.selftrain.ema == st.selftrain.ema and again.history == st.history
    assert again.selftrain.seeker_in_bank == st.selftrain.seeker_in_bank
    for a, b in zip(st.labels, again.labels, strict=True):
        np.testing.assert_array_equal(a.boxes, b.boxes)
        np.testing.assert_array_equal(a.source, b.source)


# ---------------------------------------------------------------------------
# Resume guards (issue 16 item 8)
# ---------------------------------------------------------------------------


@needs_torch
def test_resume_refuses_a_changed_config_unless_forced(tmp_path: Path) -> None:
    from fnp.train import load_checkpoint, train

    cfg = small_config(train_seeds=[0, 2], epochs=2, warmup_epochs=2, self_train=False,
                       batch_size=1, stop_after_steps=1, ckpt_every_steps=1)
    train(cfg, tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    changed = small_config(train_seeds=[0, 2], epochs=2, warmup_epochs=2, self_train=False,
                           batch_size=1, lr=5e-3, weight_decay=0.1)
    with pytest.raises(ValueError, match="differs") as e:
        train(changed, tmp_path, resume=True)
    assert "lr: 0.003 -> 0.005" in str(e.value) and "weight_decay" in str(e.value)
    assert json.loads((tmp_path / "config.json").read_text()) == saved  # not overwritten
    # keys that do not change the computation pass (stop_after_steps, progress, ...)
    res = train(small_config(train_seeds=[0, 2], epochs=2, warmup_epochs=2, self_train=False,
                             batch_size=1, progress=False, log_every=3), tmp_path, resume=True)
    assert not res.stopped and load_checkpoint(tmp_path / "ckpt.pt")["state"]["epoch"] == 2
    # extending the finished run: refused with the way out, even with force
    longer = small_config(train_seeds=[0, 2], epochs=4, warmup_epochs=2, self_train=False, batch_size=1)
    with pytest.raises(ValueError, match="--init"):
        train(longer, tmp_path, resume=True, force=True)
    res = train(longer, tmp_path / "more", init=tmp_path / "ckpt.pt")
    assert len(res.history) == 4
    # a forced resume with a changed learning rate runs and records the new config
    forced = small_config(train_seeds=[0, 2], epochs=2, warmup_epochs=2, self_train=False,
                          batch_size=1, lr=5e-3)
    train(forced, tmp_path, resume=True, force=True)
    assert json.loads((tmp_path / "config.json").read_text())["lr"] == 5e-3


@needs_torch
def test_cli_resume_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fnp.cli import main

    base = ["train", "--preset", "quick", "--out", str(tmp_path), "--set", "train_seeds=[0,2]",
            "--set", "val_seeds=[0,0]", "--set", "epochs=1", "--set", "warmup_epochs=1",
            "--set", "num_workers=0", "--set", "progress=false", "--set", "eval_every=0",
            "--set", f"detector={json.dumps(SMALL_DET)}"]
    assert main(base) == 0
    capsys.readouterr()
    assert main([*base, "--resume", "--set", "batch_size=1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "batch_size: 2 -> 1" in err and "--force" in err


# ---------------------------------------------------------------------------
# Frame cache and augmentation
# ---------------------------------------------------------------------------


@needs_torch
def test_sim_frame_cache_is_independent_of_the_class_order(tmp_path: Path) -> None:
    """Issue 16 item 5: the cache was keyed without detector.classes, so a reordered
    class list read stale class indices. The cache now stores names."""
    from fnp.detector import DetectorConfig
    from fnp.frames import SimSource
    from fnp.train import round_frame

    a = SimSource(range(3), "nuscenes", ("truck", "bus", "motorcycle", "traffic_cone"), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    b = SimSource(range(3), "nuscenes", ("truck", "bus", "motorcycle", "traffic_cone"), cache_dir=tmp_path)
    d1 = DetectorConfig()
    d2 = DetectorConfig(classes=tuple(reversed(d1.classes)), novel=d1.novel)
    for i in range(3):
        la, lb = a.labels(i), b.labels(i)
        assert la.gt.names == lb.gt.names and la.pseudo.names == lb.pseudo.names
        np.testing.assert_array_equal(a.frame(i).points, b.frame(i).points)
        r1, r2 = round_frame(lb, d1), round_frame(lb, d2)
        assert r1.base.names == r2.base.names and r1.seek.names == r2.seek.names
        assert [d1.classes[c] for c in r1.seek.labels] == [d2.classes[c] for c in r2.seek.labels]
        assert len(r1.seek) == len(la.pseudo)


def test_sim_frame_cache_truncated_is_one_clear_error(tmp_path: Path) -> None:
    """A truncated cache file (a killed run, a full disk) is a ValueError naming it, not a
    zipfile traceback; writing the cache leaves no temporaries behind."""
    from fnp.frames import SimSource

    SimSource(range(1), "nuscenes", ("truck",), cache_dir=tmp_path)
    files = sorted(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"
    files[0].write_bytes(files[0].read_bytes()[:200])
    with pytest.raises(ValueError, match=rf"{files[0].name}: not a valid frame cache file"):
        SimSource(range(1), "nuscenes", ("truck",), cache_dir=tmp_path)


def _points_in(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    import fnp

    return np.asarray(fnp.points_in_boxes(points, boxes))


def test_global_augment_moves_points_and_boxes_together() -> None:
    from fnp.augment import GlobalAugment, global_augment

    rng = np.random.default_rng(0)
    boxes = np.c_[rng.uniform(-30, 30, (6, 2)), rng.uniform(-1, 1, 6), rng.uniform(1, 4, (6, 3)),
                  rng.uniform(-np.pi, np.pi, 6)]
    parts = []
    for b in boxes:
        loc = rng.uniform(-0.4, 0.4, (50, 3)) * b[3:6]
        c, s = np.cos(b[6]), np.sin(b[6])
        parts.append(np.c_[c * loc[:, 0] - s * loc[:, 1], s * loc[:, 0] + c * loc[:, 1], loc[:, 2]] + b[:3])
    pts = np.concatenate(parts)
    pts = np.c_[pts, rng.random(len(pts))].astype(np.float32)
    before = _points_in(pts, boxes)
    assert (before >= 50).all()
    for seed in range(20):
        cfg = GlobalAugment(("x", "y"), np.pi / 4, (0.95, 1.05), translate_std=0.5)
        p2, b2 = global_augment(pts, boxes, np.random.default_rng(seed), cfg)
        np.testing.assert_array_equal(_points_in(p2, b2), before)
        assert (np.abs(b2[:, 6]) <= np.pi).all()
        np.testing.assert_array_equal(p2[:, 3], pts[:, 3])
    # off: no random numbers drawn for a switched-off step
    r1, r2 = np.random.default_rng(1), np.random.default_rng(1)
    global_augment(pts, boxes, r1, GlobalAugment(("x", "y"), 0.3, (1.0, 1.0), 0.0))
    r2.random(2)
    r2.uniform(-0.3, 0.3)
    r2.uniform(1.0, 1.0)
    assert r1.random() == r2.random()


def test_gt_sampling_pastes_without_collisions() -> None:
    from fnp.augment import GTDatabase

    rng = np.random.default_rng(0)
    db_boxes = np.array([[10.0 + 6 * k, 5.0 * (k % 2), -1.0, 4.0, 1.8, 1.5, 0.1 * k] for k in range(8)])
    db_pts = []
    for b in db_boxes:
        loc = rng.uniform(-0.45, 0.45, (30, 3)) * b[3:6]
        c, s = np.cos(b[6]), np.sin(b[6])
        xyz = np.c_[c * loc[:, 0] - s * loc[:, 1], s * loc[:, 0] + c * loc[:, 1], loc[:, 2]] + b[:3]
        db_pts.append(np.c_[xyz, rng.random(30)].astype(np.float32))
    frames = [("a", np.concatenate(db_pts[:4]), db_boxes[:4], np.zeros(4, np.int64)),
              ("b", np.concatenate(db_pts[4:]), db_boxes[4:], np.zeros(4, np.int64))]
    db = GTDatabase.build(2, lambda i: frames[i], min_points=5)
    assert len(db) == 8 and db.class_counts() == {0: 8}
    scene_boxes = db_boxes[:2].copy()
    scene = np.c_[rng.uniform(0, 60, (4000, 2)), rng.uniform(-2, 0, 4000), rng.random(4000)]
    scene = scene.astype(np.float32)
    for seed in range(10):
        p, b, lab = db.sample(scene, scene_boxes, np.zeros(2, np.int64), {0: 6}, np.random.default_rng(seed))
        assert len(b) <= 4 and (lab == 0).all()
        if len(b):
            import fnp

            assert (fnp.iou_bev(b, scene_boxes) == 0).all()  # the frame's own objects collide
            iou = fnp.iou_bev(b, b)
            np.fill_diagonal(iou, 0)
            assert (iou == 0).all()
            # inside each pasted box: exactly the object's points
            assert (_points_in(p, b) == 30).all()
        removed = _points_in(scene, b).sum() if len(b) else 0
        assert len(p) == len(scene) - removed + 30 * len(b)
    # a class already at its count draws nothing and consumes no randomness
    r = np.random.default_rng(5)
    p, b, _ = db.sample(scene, scene_boxes, np.zeros(2, np.int64), {0: 2}, r)
    assert len(b) == 0 and p is scene
    assert r.random() == np.random.default_rng(5).random()


@needs_torch
def test_pillar_net_reads_the_time_channel_when_asked() -> None:
    """nuScenes points carry a time lag (5th channel): point_features=5 feeds it to the
    pillar net, point_features=4 ignores it; a 4-channel frame reads it as 0."""
    from fnp.detector import DetectorConfig, PillarFeatureNet, collate_points

    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-20, 20, (800, 2)), rng.uniform(-2, 1, (800, 1)), rng.random((800, 1)),
                rng.uniform(0, 0.5, (800, 1))].astype(np.float32)
    later = pts.copy()
    later[:, 4] += 0.3
    for nf, changes in ((4, False), (5, True)):
        torch.manual_seed(0)
        net = PillarFeatureNet(DetectorConfig.from_json({**SMALL_DET, "point_features": nf})).eval()
        with torch.no_grad():
            a = net(collate_points([pts]), 1)
            b = net(collate_points([later]), 1)
            c = net(collate_points([pts[:, :4]]), 1)
            d = net(collate_points([np.c_[pts[:, :4], np.zeros((800, 1), np.float32)]]), 1)
        assert (not torch.equal(a, b)) == changes
        assert torch.equal(c, d)
