"""Baselines I and II (fnp.baselines.topdown) and ``fnp train --method topdown|topdown-selftrain``.

No weights are downloaded: CLIP and OWL-ViT are tiny random-weight models written with
``save_pretrained`` to a tmp folder and loaded through ``from_pretrained(folder)``. Their
scores are meaningless; what is checked is the pipeline around them: proposals decoded
from the heat maps, projection, square crops, the region matching, the fusion rule, the
self-training rounds and the files ``fnp predict`` reads. Real frames come from
``../shared/data`` (skipped with a reason when absent).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp
from fnp.baselines.topdown import (
    FrameViews,
    Proposals,
    RegionScorer,
    Relabelled,
    TopdownConfig,
    crop_squares,
    frame_views,
    label_proposals,
    match_regions,
)
from fnp.boxset import BoxSet
from fnp.detections import ImageDetections

try:
    import torch
    import transformers  # noqa: F401
except ImportError:  # pragma: no cover - depends on the environment
    torch = None  # type: ignore[assignment]

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
KITTI = DATA / "kitti" / "avod"
needs_data = pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI frames not found at {KITTI}")
needs_torch = pytest.mark.skipif(torch is None, reason="torch / transformers not importable "
                                                       "(pip install 'fnp[detect]')")
KITTI_CLASSES = ["Car", "Pedestrian", "Cyclist"]
SMALL_DET: dict[str, Any] = {
    "point_cloud_range": [-25.6, -25.6, -5.0, 25.6, 25.6, 3.0],
    "voxel_size": [0.4, 0.4],
    "backbone_channels": [16, 32, 64],
    "neck_channels": 32,
    "head_channels": 16,
}


def _env() -> dict[str, str]:
    # children run the fnp this process imported (installed or the checkout's: test_installed_layout)
    fnp_path = str(Path(fnp.__file__).resolve().parents[1])
    return {**os.environ, "PYTHONPATH": os.pathsep.join([fnp_path, *sys.path])}


def _fnp(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fnp", *argv], capture_output=True, text=True,
                          env=env or _env(), timeout=300)


# ---------------------------------------------------------------------------------------------
# no torch needed


def test_import_imports_neither_torch_nor_transformers() -> None:
    code = ("import sys, fnp, fnp.baselines, fnp.baselines.topdown, fnp.commands.train; "
            "print(sorted(m for m in ('torch', 'transformers') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(),
                         check=True)
    assert out.stdout.strip() == "[]"


def test_match_regions_against_hand_computed_scores() -> None:
    rects = np.array([[0, 0, 10, 10], [100, 100, 120, 140], [50, 50, 60, 60]], float)
    dets = ImageDetections("f", "c", np.array([[0, 0, 10, 12],      # IoU 100/120 with rect 0
                                               [0, 0, 5, 10],       # IoU 0.5 with rect 0
                                               [100, 100, 120, 140],  # rect 1 exactly
                                               [0, 0, 10, 10]]),    # a class not listed
                           np.array([0.4, 0.9, 0.7, 1.0]), ["Car", "Pedestrian", "Car", "Tram"])
    s, m = match_regions(rects, dets, KITTI_CLASSES, match_iou=0.6)
    np.testing.assert_allclose(s, [[0.4, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert m.tolist() == [True, True, False]
    s, m = match_regions(rects, dets, KITTI_CLASSES, match_iou=0.5)  # the pedestrian box now counts
    np.testing.assert_allclose(s[0], [0.4, 0.9, 0.0])
    s, m = match_regions(rects[:0], dets, KITTI_CLASSES, 0.5)
    assert s.shape == (0, 3) and m.shape == (0,)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-500, 2000), st.floats(-500, 1000), st.floats(0, 300), st.floats(0, 300)),
                min_size=1, max_size=12),
       st.floats(0, 1), st.floats(0, 64))
def test_crop_squares_are_centred_squares_holding_the_box(r: list[tuple[float, float, float, float]],
                                                         pad: float, min_px: float) -> None:
    a = np.array([[x, y, x + w, y + h] for x, y, w, h in r])
    win, big = crop_squares(a, min_px, pad)
    side = np.maximum(a[:, 2] - a[:, 0], a[:, 3] - a[:, 1])
    np.testing.assert_allclose(win[:, 2] - win[:, 0], side * (1 + pad), atol=1e-6)
    np.testing.assert_allclose(win[:, 3] - win[:, 1], side * (1 + pad), atol=1e-6)
    np.testing.assert_allclose(win[:, :2] + win[:, 2:], a[:, :2] + a[:, 2:], atol=1e-6)  # same centre
    assert (win[:, :2] <= a[:, :2] + 1e-6).all() and (win[:, 2:] >= a[:, 2:] - 1e-6).all()
    assert big.tolist() == ((side >= min_px) & (side > 0)).tolist()


def _proposals(k: int, c: int, rng: np.random.Generator) -> Proposals:
    boxes = np.column_stack([rng.uniform(0, 40, (k, 3)), rng.uniform(0.5, 4, (k, 3)), rng.uniform(-3, 3, k)])
    cls = rng.uniform(0, 1, (k, c))
    return Proposals(boxes, cls.max(axis=1), cls)


def test_label_proposals_without_fusion_takes_the_vlm_class_and_drops_the_unseen() -> None:
    rng = np.random.default_rng(0)
    p = _proposals(5, 3, rng)
    v = np.array([[0.1, 0.7, 0.2], [0.5, 0.2, 0.3], [0.0, 0.0, 0.0], [0.2, 0.2, 0.6], [0.9, 0.05, 0.05]])
    seen = np.array([True, True, True, True, False])
    out = label_proposals(p, v, seen, [0], TopdownConfig(vlm="detections"), ("a", "b", "c"))
    # rows 0, 1, 3 (row 2 has no VLM score, row 4 was not seen), by descending VLM score
    assert out.labels.tolist() == [1, 2, 0] and np.allclose(out.scores, [0.7, 0.6, 0.5])
    np.testing.assert_array_equal(out.boxes, p.boxes[[0, 3, 1]])


@pytest.mark.parametrize("fusion", [False, True])
def test_label_proposals_of_a_frame_without_proposals(fusion: bool) -> None:
    # a frame where nothing passes min_objectness (the first KITTI run stopped on this)
    p = Proposals(np.zeros((0, 7)), np.zeros(0), np.zeros((0, 3)))
    out = label_proposals(p, np.zeros((0, 3)), np.zeros(0, bool), [0],
                          TopdownConfig(vlm="detections", fusion=fusion), ("a", "b", "c"))
    assert len(out) == 0 and out.boxes.shape == (0, 7)
    with pytest.raises(ValueError, match=r"expected VLM scores \(0, C\) and seen \(0,\), got \(1, 3\)"):
        label_proposals(p, np.zeros((1, 3)), np.zeros(0, bool), [0], TopdownConfig(vlm="detections"),
                        ("a", "b", "c"))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 9), st.floats(0, 1), st.integers(0, 2**31 - 1))
def test_label_proposals_fusion_is_the_geometric_ensemble(k: int, lam: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = _proposals(k, 3, rng)
    v = rng.dirichlet(np.ones(3), k)
    seen = rng.uniform(size=k) < 0.7
    base = [0]
    out = label_proposals(p, v, seen, base, TopdownConfig(vlm="detections", fusion=True, fusion_lambda=lam),
                          ("a", "b", "c"))
    assert len(out) == k  # with the fusion no proposal is dropped
    want = []
    for i in range(k):  # the rule written out per proposal and class
        if not seen[i]:
            f = list(p.class_scores[i])
        else:
            f = [p.class_scores[i, c] ** lam * v[i, c] ** (1 - lam) if c in base
                 else p.objectness[i] ** (1 - lam) * v[i, c] ** lam for c in range(3)]
        want.append((max(f), int(np.argmax(f)), i))
    want.sort(key=lambda t: -t[0])
    np.testing.assert_allclose(out.scores, [w[0] for w in want], rtol=1e-12)
    assert out.labels.tolist() == [w[1] for w in want]
    assert ((out.scores >= 0) & (out.scores <= 1)).all()


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="--vlm clip needs --vlm-model"):
        TopdownConfig(vlm="clip")
    with pytest.raises(ValueError, match="--vlm: expected one of"):
        TopdownConfig(vlm="glip")  # type: ignore[arg-type]
    with pytest.raises(ValueError,
                       match=r"TopdownConfig.fusion_lambda: expected a value in \[0.0, 1.0\], got 2"):
        TopdownConfig(vlm="detections", fusion_lambda=2.0)
    with pytest.raises(ValueError, match="TopdownConfig.min_objectness: expected a finite number, got nan"):
        TopdownConfig(vlm="detections", min_objectness=math.nan)
    with pytest.raises(ValueError,
                       match=r"TopdownConfig.max_proposals: expected a value in \[1, inf\), got 0"):
        TopdownConfig(vlm="detections", max_proposals=0)


def test_region_scorer_names_gt_boxes_by_the_simulated_detections() -> None:
    """Proposals = a synthetic frame's GT boxes: each one a simulated detection names gets
    the class of its best-matching detection, and that is mostly its own class (the
    simulated detector confuses classes now and then)."""
    from fnp.classes import NUSC_CLASSES
    from fnp.frames import SimSource
    from fnp.sim import make_frame

    classes = list(NUSC_CLASSES)
    src = SimSource([3, 4], "nuscenes", pseudo="none")
    hits = total = 0
    for i in range(2):
        views = frame_views(src, i)
        sf = make_frame(int(src.frame_id(i)), "nuscenes")
        assert len(views.cameras) == 6 and views.images is None and views.detections is not None
        assert sum(len(d.labels) for d in views.detections) == len(sf.detections)
        gt = sf.boxes.astype(np.float64)
        s, seen = RegionScorer(classes, 0.5)(gt, views)
        assert s.shape == (len(gt), len(classes)) and (s[~seen] == 0).all()
        named = np.flatnonzero(seen)
        total += len(named)
        hits += sum(classes[int(np.argmax(s[j]))] == sf.names[j] for j in named)
    assert total >= 10 and hits / total > 0.7, (hits, total)


def test_region_scorer_needs_detections_and_clip_needs_images() -> None:
    views = FrameViews("7", [], images=None, detections=None)
    with pytest.raises(ValueError, match="frame 7: --vlm detections needs frames with 2D detections"):
        RegionScorer(KITTI_CLASSES, 0.5)(np.zeros((1, 7)), views)


def test_relabelled_source_carries_the_new_labels() -> None:
    from fnp.frames import SimSource

    src = SimSource([5], "nuscenes", novel=("bus",), pseudo="none")
    classes = ("car", "truck", "trailer", "bus")
    lab = BoxSet(np.array([[1.0, 2, 0, 4, 2, 1.5, 0.3]]), np.array([3]), classes, np.array([0.8]),
                 np.array([1], np.int8))
    r = Relabelled(src, [lab])
    fl = r.labels(0)
    assert fl.pseudo.names == ["bus"] and np.allclose(fl.pseudo.boxes, lab.boxes)
    assert fl.pseudo.scores[0] == 0.8
    assert fl.gt.names == src.labels(0).gt.names and r.kind == "sim" and len(r) == 1
    np.testing.assert_array_equal(r.frame(0).points, src.frame(0).points)
    assert r.profile == "nuscenes"  # the wrapped source's attributes show through
    with pytest.raises(ValueError, match="Relabelled: 2 label sets for 1 frames"):
        Relabelled(src, [lab, lab])


# ---------------------------------------------------------------------------------------------
# torch + transformers: tiny random models


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if torch is None:
        pytest.skip("torch / transformers not importable (pip install 'fnp[detect]')")
    from fnp.baselines.topdown import save_random_clip
    from fnp.detect2d import save_random_detector

    d = tmp_path_factory.mktemp("vlm")
    words = ["car", "pedestrian", "cyclist", "bus", "truck"]
    return {"clip": save_random_clip(d / "clip", words),
            "owl": save_random_detector("owlvit", d / "owl", words)}


class _StubNet:
    """A stand-in for PillarCenterNet with fixed outputs (heat-map logits and box codes)."""

    def __init__(self, cfg: Any, hm: Any, reg: Any) -> None:
        self.cfg, self.hm, self.reg, self.training = cfg, hm, reg, False

    def eval(self) -> _StubNet:
        return self

    def train(self, mode: bool = True) -> _StubNet:
        return self

    def __call__(self, points: Any, batch_size: int) -> dict[str, Any]:
        return {"hm": self.hm.expand(batch_size, -1, -1, -1), "reg": self.reg.expand(batch_size, -1, -1, -1)}


@needs_torch
def test_class_agnostic_proposals_decode_peaks_of_any_class() -> None:
    from fnp.baselines.topdown import class_agnostic_proposals
    from fnp.detector import DetectorConfig

    dcfg = DetectorConfig(classes=("car", "bus", "cone"), novel=("bus",), **SMALL_DET)
    w, h = dcfg.feature_size
    hm = torch.full((1, 3, h, w), -8.0)
    reg = torch.zeros((1, 8, h, w))
    # peak A: a car (class 0) at cell (10, 20); peak B: a bus (a novel class) at (40, 5)
    for (cx, cy, c, logit, off, z, size, yaw) in [(10, 20, 0, 2.0, (0.25, 0.5), -1.0, (4.0, 2.0, 1.5), 0.3),
                                                  (40, 5, 1, 0.0, (0.0, 0.0), 0.5, (10.0, 3.0, 3.0), -1.0)]:
        hm[0, c, cy, cx] = logit
        hm[0, (c + 1) % 3, cy, cx] = logit - 1.0
        reg[0, :, cy, cx] = torch.tensor([off[0], off[1], z, *np.log(size), math.sin(yaw), math.cos(yaw)])
    net = _StubNet(dcfg, hm, reg)
    (p,) = class_agnostic_proposals(net, [np.zeros((1, 4), np.float32)], "cpu",
                                    TopdownConfig(vlm="detections", min_objectness=0.3))
    cell = dcfg.voxel_size[0] * dcfg.out_stride
    sig = 1 / (1 + np.exp(-np.array([2.0, 0.0])))
    np.testing.assert_allclose(p.objectness, sig, rtol=1e-6)
    x0, y0 = dcfg.point_cloud_range[:2]
    np.testing.assert_allclose(p.boxes[0], [x0 + 10.25 * cell, y0 + 20.5 * cell, -1.0, 4, 2, 1.5, 0.3],
                               atol=1e-5)
    np.testing.assert_allclose(p.boxes[1], [x0 + 40 * cell, y0 + 5 * cell, 0.5, 10, 3, 3, -1.0], atol=1e-5)
    np.testing.assert_allclose(p.class_scores[0], [sig[0], 1 / (1 + np.exp(-1.0)), 1 / (1 + np.exp(8.0))],
                               rtol=1e-6)
    assert np.argmax(p.class_scores[1]) == 1  # the bus peak keeps its class scores
    (q,) = class_agnostic_proposals(net, [np.zeros((1, 4), np.float32)], "cpu",
                                    TopdownConfig(vlm="detections", min_objectness=0.6))
    assert len(q) == 1  # only the car peak (0.88) passes 0.6


@needs_torch
@needs_data
def test_clip_scores_are_clip_on_the_square_crops(tiny: dict[str, Path]) -> None:
    """The scorer's probabilities equal a direct CLIPModel forward on the same crops."""
    from transformers import CLIPModel, CLIPProcessor

    from fnp.baselines.topdown import ClipCropScorer
    from fnp.detect2d import load_rgb
    from fnp.frames import KittiSource

    src = KittiSource(KITTI)
    fr = src.frame(0)
    views = frame_views(src, 0, fr)
    gt = fr.labels.gt.boxes
    behind = np.array([[-20.0, 0, -1, 4, 2, 1.5, 0]])  # behind the camera: never cropped
    boxes = np.concatenate([gt, behind])
    cfg = TopdownConfig(vlm="clip", model=str(tiny["clip"]), min_crop_px=4)
    sc = ClipCropScorer(str(tiny["clip"]), KITTI_CLASSES, cfg)
    p, seen = sc(boxes, views)
    assert not seen[-1] and (p[-1] == 0).all() and seen[:-1].any()
    np.testing.assert_allclose(p[seen].sum(axis=1), 1.0, rtol=1e-6)
    # oracle: crop by hand, run the model, softmax over the classes
    rects, vis = fnp.project_boxes(boxes, views.cameras[0])
    win, big = crop_squares(rects, 4, cfg.crop_pad)
    j = int(np.flatnonzero(vis & big)[0])
    im = load_rgb(views.images[0])  # type: ignore[index]
    crop = im.crop(tuple(int(round(v)) for v in win[j]))
    model = CLIPModel.from_pretrained(tiny["clip"]).eval()
    proc = CLIPProcessor.from_pretrained(tiny["clip"])
    texts = [f"a photo of a {c.lower()}." for c in KITTI_CLASSES]
    inp = proc(text=texts, images=[crop], return_tensors="pt", padding=True)
    with torch.inference_mode():
        lg = model(**inp).logits_per_image[0].double().numpy()
    want = np.exp(lg - lg.max()) / np.exp(lg - lg.max()).sum()
    np.testing.assert_allclose(p[j], want, rtol=1e-4, atol=1e-6)
    p2, seen2 = sc(boxes, views)
    np.testing.assert_array_equal(p, p2)  # deterministic


@needs_torch
@needs_data
def test_owl_region_scorer_matches_its_own_detections(tiny: dict[str, Path]) -> None:
    from fnp.baselines.topdown import make_scorer
    from fnp.detect2d import load_rgb
    from fnp.frames import KittiSource

    src = KittiSource(KITTI)
    fr = src.frame(0)
    views = frame_views(src, 0, fr)
    cfg = TopdownConfig(vlm="owl", model=str(tiny["owl"]), owl_threshold=0.0, match_iou=0.05)
    sc = make_scorer(cfg, KITTI_CLASSES)
    boxes = fr.labels.gt.boxes
    s, seen = sc(boxes, views)
    dets = sc.detector.detect([load_rgb(views.images[0])], [(views.frame_id, "image_2")])[0]  # type: ignore[attr-defined, index]
    rects, vis = fnp.project_boxes(boxes, views.cameras[0])
    want, wseen = match_regions(rects[vis], dets, KITTI_CLASSES, 0.05)
    np.testing.assert_allclose(s[vis], want)
    assert seen[vis].tolist() == wseen.tolist() and not seen[~vis].any()


@needs_torch
def test_missing_vlm_folder_and_wrong_family(tiny: dict[str, Path], tmp_path: Path) -> None:
    from fnp.baselines.topdown import make_scorer

    with pytest.raises(FileNotFoundError, match="--vlm-model .*nope: no such folder"):
        make_scorer(TopdownConfig(vlm="clip", model=str(tmp_path / "nope")), KITTI_CLASSES)
    with pytest.raises(ValueError, match="--vlm-model .*: cannot load a CLIP model from it"):
        make_scorer(TopdownConfig(vlm="clip", model=str(tiny["owl"])), KITTI_CLASSES)


def _small_sets(train: str = "[0,4]") -> list[str]:
    sets = {"train_seeds": train, "val_seeds": "[1000,1002]", "epochs": "1", "batch_size": "2",
            "num_workers": "0", "eval_every": "0", "log_every": "0", "progress": "false",
            "detector.point_cloud_range": json.dumps(SMALL_DET["point_cloud_range"]),
            "detector.voxel_size": "[0.4,0.4]", "detector.backbone_channels": "[16,32,64]",
            "detector.neck_channels": "32", "detector.head_channels": "16", "detector.score_threshold": "0.0"}
    return [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]


@needs_torch
def test_cli_topdown_selftrain_on_synthetic_frames_then_fnp_predict(tmp_path: Path) -> None:
    run = tmp_path / "run"
    r = _fnp("train", "--method", "topdown-selftrain", "--rounds", "1", "--round-epochs", "1",
             *_small_sets(), "--out", str(run))
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["method"] == "topdown-selftrain" and summary["vlm"] == "detections"
    assert summary["eval_frames"] == "val"
    for k in ("topdown_AP_B", "topdown_AP_N", "detector_AP_N", "detector_AR_N"):
        assert 0.0 <= summary[k] <= 1.0
    rec = json.loads((run / "topdown.json").read_text())
    assert set(rec["baseline1"]) == {"detections", "detections-f"}
    assert 0.0 <= rec["base_detector_metrics"]["AP_B"] <= 1.0
    (r1,) = rec["round_records"]
    assert r1["round"] == 1 and "novel_kept" in r1["relabel"] and "bank" in r1["relabel"]
    # the labels are the VLM's alone: the seeker boxes of the synthetic source stay out
    assert r1["relabel"]["n_seeker_labels"] == 0
    for f in ("ckpt.pt", "base/ckpt.pt", "round1/ckpt.pt", "round1/config.json"):
        assert (run / f).is_file(), f
    assert (run / "ckpt.pt").read_bytes() == (run / "round1" / "ckpt.pt").read_bytes()
    # the round's detector trained on base GT + the VLM's novel labels, from the base weights
    cfg1 = json.loads((run / "round1" / "config.json").read_text())
    assert cfg1["novel_labels"] == "seeker" and not cfg1["self_train"] and not cfg1["geometry_sim"]
    assert "initialised from the weights of" in (run / "round1" / "train.log").read_text()
    pr = _fnp("predict", str(run / "ckpt.pt"), "--frames", "1000", "--out", str(tmp_path / "pred"))
    assert pr.returncode == 0, pr.stderr[-2000:]
    assert (tmp_path / "pred" / "1000.txt").is_file()


@needs_torch
@needs_data
def test_cli_topdown_clip_on_real_kitti(tiny: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "run"
    from fnp.data.kitti import split_dir

    ids = sorted(p.stem for p in (split_dir(KITTI) / "label_2").glob("*.txt"))[:2]
    assert ids
    r = _fnp("train", "--method", "topdown", "--data", f"kitti:{KITTI}", "--frames", *ids,
             "--preset", "smoke", "--set", "epochs=1", "--set", "num_workers=0", "--set", "progress=false",
             "--set", "gt_sampling=false",
             "--vlm", "clip", "--vlm-model", str(tiny["clip"]), "--fusion", "--out", str(run))
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["vlm"] == "clip-f" and summary["eval_frames"] == "train"
    rec = json.loads((run / "topdown.json").read_text())
    assert set(rec["baseline1"]) == {"clip", "clip-f"} and rec["model"] == str(tiny["clip"])
    assert (run / "ckpt.pt").is_file() and not (run / "base").exists()


@pytest.mark.parametrize("argv, msg", [
    (["--vlm", "clip"], "--vlm apply to --method topdown / topdown-selftrain"),
    (["--method", "topdown", "--rounds", "2"], "--rounds applies to --method topdown-selftrain"),
    (["--method", "topdown-selftrain", "--rounds", "0"],
     "--rounds: topdown-selftrain needs at least 1 round"),
    (["--method", "topdown", "--resume"], "--resume / --init apply to --method fnp, not topdown"),
    (["--method", "topdown", "--data", "kitti:DIR", "--vlm-model", "/nonexistent/clip"],
     "KITTI folder not found: DIR"),
])
def test_cli_errors_are_one_line(argv: list[str], msg: str, tmp_path: Path) -> None:
    if torch is None:
        pytest.skip("fnp train needs torch")
    r = _fnp("train", *argv, "--out", str(tmp_path / "run"))
    lines = [s for s in r.stderr.splitlines() if s.strip()]
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith("fnp train: error: ") and msg in lines[0], lines[0]


@needs_torch
def test_cli_missing_vlm_folder_fails_before_training(tmp_path: Path) -> None:
    r = _fnp("train", "--method", "topdown", "--vlm", "clip", "--vlm-model", str(tmp_path / "none"),
             *_small_sets(), "--out", str(tmp_path / "run"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"--vlm-model {tmp_path / 'none'}: no such folder" in r.stderr
    assert not (tmp_path / "run" / "ckpt.pt").exists()


def test_cli_without_transformers_names_the_extra(tmp_path: Path) -> None:
    if torch is None:
        pytest.skip("fnp train needs torch")
    stub = tmp_path / "stub"
    stub.mkdir()
    # a sitecustomize that hides transformers, as in an install without fnp[detect]
    (stub / "sitecustomize.py").write_text("import sys\nsys.modules['transformers'] = None\n")
    env = _env()
    env["PYTHONPATH"] = os.pathsep.join([str(stub), env["PYTHONPATH"]])
    r = _fnp("train", "--method", "topdown", "--vlm", "clip", "--vlm-model", str(tmp_path), *_small_sets(),
             "--out", str(tmp_path / "run"), env=env)
    assert r.returncode == 2, r.stderr
    assert "--vlm clip needs transformers: pip install 'fnp[detect]'" in r.stderr
    assert "Traceback" not in r.stderr
