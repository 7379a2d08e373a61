"""fnp.detect2d and ``fnp detect`` on real images, with tiny random-weight detectors.

No weights are downloaded: each family (OWL-ViT, OWLv2, Grounding DINO) is built from
a tiny config with random weights and a tokenizer made of a few words, saved with
``save_pretrained`` and loaded through the same ``from_pretrained(folder)`` a hub id
takes. The boxes are meaningless; what is checked is the pipeline around the model:
the mapping to original-image pixels, clipping, prompts -> classes, thresholds, NMS,
determinism, resume, torchrun ranks.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import fnp
from fnp import detections as fd
from fnp.detect2d import (
    NUSCENES_PROMPTS,
    DetectConfig,
    Detector2D,
    DetectStats,
    Vocabulary,
    box_scale,
    save_random_detector,
    select_boxes,
)

ROOT = Path(__file__).resolve().parents[1]
# the fnp this process imported (site-packages, or a checkout with its _core built): children
# import the same one, never the checkout's python/, which holds no _core under a pip install
FNP_PATH = str(Path(fnp.__file__).resolve().parents[1])
DATA = ROOT.parent / "shared" / "data"
KITTI = DATA / "kitti" / "avod"
NUSC_INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
needs_data = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is not checked out)"
)
FAMILIES = ["owlvit", "owlv2", "grounding-dino"]
WORDS = ["cyclist", "person riding a bike", *(p for ps in NUSCENES_PROMPTS.values() for p in ps)]


# ---------------------------------------------------------------------------------------------
# no torch needed


def test_import_fnp_imports_neither_torch_nor_transformers() -> None:
    code = "import sys, fnp, fnp.detections, fnp.detect2d, fnp.commands.detect; " \
           "print(sorted(m for m in ('torch', 'transformers') if m in sys.modules))"
    env = {**os.environ, "PYTHONPATH": FNP_PATH}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("missing", ["torch", "transformers"])
def test_detect_without_its_extra_is_one_line(
    missing: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Issue 26 point 6: ``fnp detect`` without torch printed a traceback ending in
    ModuleNotFoundError (its device choice imported torch bare). It is the one line naming
    the extra, as ``fnp train`` / ``predict`` print, before any file is read."""
    from fnp import cli

    monkeypatch.setitem(sys.modules, missing, None)  # None: the import fails as if not installed
    rc = cli.main(["detect", str(tmp_path), "--model", "any/model", "--out", str(tmp_path / "d.jsonl")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err == f"fnp detect: error: fnp detect needs {missing}: pip install 'fnp[detect]'"
    assert not (tmp_path / "d.jsonl").exists()


def test_vocabulary_defaults_overrides_and_json(tmp_path: Path) -> None:
    v = Vocabulary.for_classes(["Car", "traffic_cone", "Road_Sign", "Person_sitting"])
    assert v.prompts == {
        "Car": ("car",), "traffic_cone": ("traffic cone",), "Road_Sign": ("road sign",),
        "Person_sitting": ("person sitting",),
    }
    texts, owner = Vocabulary.for_classes(
        ["Cyclist", "car"], {"Cyclist": ["cyclist", "person riding a bike"]}
    ).flat()
    assert texts == ["cyclist", "person riding a bike", "car"] and owner == [0, 0, 1]
    assert Vocabulary.for_classes(list(NUSCENES_PROMPTS)).classes == list(NUSCENES_PROMPTS)
    p = tmp_path / "v.json"
    p.write_text(json.dumps({"Cyclist": ["cyclist", "bike rider"], "Car": "car"}))
    assert Vocabulary.from_json(p).prompts == {"Cyclist": ("cyclist", "bike rider"), "Car": ("car",)}
    assert Vocabulary.from_json(p, ["Car", "Van"]).prompts == {"Car": ("car",), "Van": ("van",)}
    p.write_text(json.dumps({"Car": []}))
    with pytest.raises(ValueError, match=r"v\.json: class 'Car'"):
        Vocabulary.from_json(p)
    with pytest.raises(ValueError, match="twice"):
        Vocabulary.for_classes(["Car", "Car"])
    with pytest.raises(ValueError, match="threshold of 'Car'"):
        DetectConfig(class_thresholds={"Car": 1.5})


def test_box_scale_per_family() -> None:
    assert box_scale("owlv2", 1242, 375) == (1242.0, 1242.0)
    assert box_scale("owlv2", 900, 1600) == (1600.0, 1600.0)
    assert box_scale("owlvit", 1242, 375) == (1242.0, 375.0)
    assert box_scale("grounding-dino", 1600, 900) == (1600.0, 900.0)
    with pytest.raises(ValueError, match="unknown detector family"):
        box_scale("yolo", 1, 1)


def test_select_thresholds_clip_nms_order() -> None:
    classes = ["car", "cone"]
    boxes = np.array([
        [10, 10, 50, 50],      # car 0.9
        [12, 12, 52, 52],      # car 0.8: NMS with the first
        [11, 11, 51, 51],      # cone 0.7: same place, other class -> kept
        [-20, 5, 30, 40],      # car 0.6: clipped at x = 0
        [120, 10, 130, 20],    # car 0.95: entirely right of the 100 px image -> dropped
        [60, 60, 70, 70],      # cone 0.25: below the cone threshold 0.3
        [60, 60, 70, 70],      # car 0.25: above the car threshold 0.2
    ], dtype=np.float64)
    best = np.array([[0.9, 0.1], [0.8, 0.2], [0.1, 0.7], [0.6, 0.0], [0.95, 0.0], [0.0, 0.25], [0.25, 0.0]])
    cfg = DetectConfig(threshold=0.2, class_thresholds={"cone": 0.3}, nms_iou=0.5)
    st = DetectStats()
    b, s, lab = select_boxes(boxes, best, classes, cfg, 100, 80, st)
    assert lab == ["car", "cone", "car", "car"]
    np.testing.assert_array_equal(s, [0.9, 0.7, 0.6, 0.25])
    np.testing.assert_array_equal(b, [[10, 10, 50, 50], [11, 11, 51, 51], [0, 5, 30, 40], [60, 60, 70, 70]])
    assert (st.above_threshold, st.clipped, st.outside, st.nms_removed, st.boxes) == (6, 2, 1, 1, 4)
    b2, _, lab2 = select_boxes(boxes, best, classes, DetectConfig(threshold=0.2, nms_iou=None), 100, 80)
    assert len(b2) == 6 and lab2.count("car") == 4  # no NMS; the 0.25 cone passes 0.2
    b3, s3, _ = select_boxes(boxes, best, classes, DetectConfig(threshold=0.0, max_per_image=2), 100, 80)
    np.testing.assert_array_equal(s3, [0.9, 0.7])
    assert len(select_boxes(boxes[:0], best[:0], classes, cfg, 100, 80)[0]) == 0


# ---------------------------------------------------------------------------------------------
# tiny models on real images

try:
    import torch
    import transformers  # noqa: F401
except ImportError:  # the detector tests skip; the ones above still run
    torch = None


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if torch is None:
        pytest.skip("fnp[detect] (torch, transformers) is not installed")
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("tiny_detectors")
    return {f: save_random_detector(f, base / f, WORDS, seed=1) for f in FAMILIES}


@pytest.fixture(scope="module")
def kitti_catalog() -> fd.ImageCatalog:
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA}")
    return fd.ImageCatalog.kitti(KITTI)


@pytest.fixture(scope="module")
def nusc_catalog() -> fd.ImageCatalog:
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA}")
    return fd.ImageCatalog.nuscenes(NUSC_INFO)


def kitti_refs(cat: fd.ImageCatalog, frames: list[str]) -> list[fd.ImageRef]:
    return [cat.refs[(f, "image_2")] for f in frames]


VOCAB = Vocabulary.for_classes(["Car", "Pedestrian", "traffic_cone"])


def assert_same_labels(scores: np.ndarray, labels: np.ndarray) -> None:
    """Our best class is the processor's label, up to exact ties (a random model's
    logits can saturate the sigmoid, and then either class is the best)."""
    ours = scores.argmax(axis=1)
    rows = np.arange(len(scores))
    diff = ours != labels
    np.testing.assert_array_equal(scores[rows, ours][diff], scores[rows, labels][diff])
    assert diff.mean() < 0.5


@needs_data
@pytest.mark.parametrize("family", FAMILIES)
def test_boxes_match_transformers_post_processing(
    models: dict[str, Path], kitti_catalog: fd.ImageCatalog, nusc_catalog: fd.ImageCatalog, family: str
) -> None:
    """decode() against the processor's own post-processing with the right target_sizes:
    (H, W) for OWL-ViT and Grounding DINO, the padded square (S, S) for OWLv2."""
    det = Detector2D(models[family], VOCAB, DetectConfig(threshold=0.0))
    token = nusc_catalog.frames()[0]
    refs = kitti_refs(kitti_catalog, ["000000", "000008"]) + [nusc_catalog.refs[(token, "CAM_BACK_LEFT")]]
    pb = det.preprocessor(refs)
    assert pb.sizes == [(1224, 370), (1242, 375), (1600, 900)]
    n_checked = 0
    for idx, pv, pm in pb.groups:
        logits, pred = det.forward(pv, pm)
        outputs = SimpleNamespace(logits=torch.from_numpy(logits), pred_boxes=torch.from_numpy(pred))
        sizes = [pb.sizes[i] for i in idx]
        if family == "grounding-dino":
            ids = det._text_inputs["input_ids"].expand(len(idx), -1)
            ref = det.processor.post_process_grounded_object_detection(
                outputs, ids, threshold=0.0, text_threshold=0.0, target_sizes=[(h, w) for w, h in sizes]
            )
        else:
            target = [(max(w, h), max(w, h)) if family == "owlv2" else (h, w) for w, h in sizes]
            ref = det.processor.post_process_grounded_object_detection(
                outputs, threshold=0.0, target_sizes=target
            )
        for j, (w, h) in enumerate(sizes):
            boxes, scores = det.decode(logits[j], pred[j], w, h)
            r = ref[j]
            assert len(r["boxes"]) == len(boxes)  # threshold 0 keeps every candidate
            np.testing.assert_allclose(boxes, r["boxes"].double().numpy(), rtol=0, atol=1e-3)
            if family != "grounding-dino":
                # one prompt per class: the best class is the processor's query label
                np.testing.assert_allclose(scores.max(axis=1), r["scores"].double().numpy(), rtol=1e-6)
                assert_same_labels(scores, r["labels"].numpy())
            else:
                assert np.all(scores.max(axis=1) <= r["scores"].double().numpy() + 1e-6)
            n_checked += 1
    assert n_checked == 3


@needs_data
def test_owlv2_padding_is_undone_hand_mapping(
    models: dict[str, Path], kitti_catalog: fd.ImageCatalog
) -> None:
    """OWLv2 pads to a square of side max(W, H) at the bottom/right, then resizes: padding
    the image to that square by hand first must give the very same model input, so a
    normalised output box is a fraction of that square (box_scale: S, S)."""
    from fnp.detect2d import load_rgb

    det = Detector2D(models["owlv2"], VOCAB)
    ref = kitti_refs(kitti_catalog, ["000008"])[0]
    pv = det.preprocessor([ref]).groups[0][1][0]  # (3, side, side)
    ip = det.processor.image_processor
    mean, std = np.asarray(ip.image_mean), np.asarray(ip.image_std)
    pad01 = pv[:, -1, -1] * std + mean  # the pad colour in [0, 1]: black here, grey in some releases
    img = np.asarray(load_rgb(ref.path))
    h, w = img.shape[:2]
    side = max(w, h)
    assert box_scale("owlv2", w, h) == (side, side)
    if np.abs(pad01).max() > 1e-5:
        pytest.skip(f"this transformers pads with {pad01}, not black; the uint8 hand padding needs black")
    square = np.zeros((side, side, 3), np.uint8)
    square[:h, :w] = img  # bottom / right
    by_hand = det.preprocessor.prepare([fd.ImageRef("x", "y", "x")], [square]).groups[0][1][0]
    np.testing.assert_allclose(by_hand, pv, rtol=0, atol=1e-5)
    # padding anywhere else (top / left) gives another input
    other = np.zeros((side, side, 3), np.uint8)
    other[side - h :, side - w :] = img
    moved = det.preprocessor.prepare([fd.ImageRef("x", "y", "x")], [other]).groups[0][1][0]
    assert np.abs(moved - pv).max() > 0.5


@needs_data
def test_owlvit_resizes_without_padding(models: dict[str, Path], kitti_catalog: fd.ImageCatalog) -> None:
    det = Detector2D(models["owlvit"], VOCAB)
    pv = det.preprocessor(kitti_refs(kitti_catalog, ["000008"])).groups[0][1][0]
    # no constant rows or columns at the bottom/right: the image fills the square
    assert pv[:, -1, :].std() > 0 and pv[:, :, -1].std() > 0


@needs_data
def test_grounding_dino_mask_and_batch_independence(
    models: dict[str, Path], kitti_catalog: fd.ImageCatalog, nusc_catalog: fd.ImageCatalog
) -> None:
    """Aspect-keeping resize and padding only at the bottom/right (the processor's own
    batched pixel_mask); fnp instead runs one forward per input size, so an image is never
    padded to a larger neighbour and its boxes do not depend on the rest of the batch."""
    from fnp.detect2d import load_rgb

    det = Detector2D(models["grounding-dino"], VOCAB, DetectConfig(threshold=0.0, nms_iou=None))
    token = nusc_catalog.frames()[0]
    refs = [*kitti_refs(kitti_catalog, ["000000"]), nusc_catalog.refs[(token, "CAM_FRONT")],
            *kitti_refs(kitti_catalog, ["000008"])]
    # the processor's batch: everything padded to the largest resized image
    batched = det.processor.image_processor(images=[load_rgb(r.path) for r in refs], return_tensors="np")
    for pm, r in zip(batched["pixel_mask"], refs, strict=True):
        rows, cols = np.nonzero(pm)
        hr, wr = rows.max() + 1, cols.max() + 1
        assert pm[:hr, :wr].all() and pm.sum() == hr * wr  # a top-left block
        assert abs(wr / r.width - hr / r.height) <= 1.0 / min(hr, wr)  # aspect kept to a pixel
        assert min(hr, wr) == 64 or max(hr, wr) == 128  # shortest edge 64, longest at most 128
    assert not batched["pixel_mask"][0].all()  # KITTI padded to the nuScenes image's height
    pb = det.preprocessor(refs)
    assert sorted(len(g[0]) for g in pb.groups) == [1, 2]  # the two KITTI images share a size
    assert all(pm.all() for _, _, pm in pb.groups)  # no padding at all
    together = det.detect_batch(pb)
    alone = [det.detect_batch(det.preprocessor([r]))[0] for r in refs]
    for a, b in zip(together, alone, strict=True):
        # equal up to the rounding of a batched matmul (1e-7)
        assert a.key == b.key and a.labels == b.labels
        np.testing.assert_allclose(a.boxes, b.boxes, rtol=0, atol=1e-3)
        np.testing.assert_allclose(a.scores, b.scores, rtol=1e-5)


@needs_data
@pytest.mark.parametrize("family", ["owlvit", "owlv2"])
def test_owl_prompts_map_back_to_classes(
    models: dict[str, Path], kitti_catalog: fd.ImageCatalog, family: str
) -> None:
    """Several prompts per class: a box's class is the owner of the processor's best query."""
    vocab = Vocabulary(
        {"Cyclist": ("cyclist", "person riding a bike"), "Car": ("car",), "Cone": ("traffic cone",)}
    )
    det = Detector2D(models[family], vocab, DetectConfig(threshold=0.0))
    texts, owner = vocab.flat()
    pb = det.preprocessor(kitti_refs(kitti_catalog, ["000008"]))
    _, pv, _ = pb.groups[0]
    logits, pred = det.forward(pv)
    (w, h), s = pb.sizes[0], max(pb.sizes[0])
    outputs = SimpleNamespace(logits=torch.from_numpy(logits), pred_boxes=torch.from_numpy(pred))
    target = [(s, s)] if family == "owlv2" else [(h, w)]
    ref = det.processor.post_process_grounded_object_detection(
        outputs, threshold=0.0, target_sizes=target, text_labels=[texts]
    )[0]
    _, scores = det.decode(logits[0], pred[0], w, h)
    assert_same_labels(scores, np.asarray(owner)[ref["labels"].numpy()])
    np.testing.assert_allclose(scores.max(axis=1), ref["scores"].double().numpy(), rtol=1e-6)
    # and end to end: every label is a class, each box's score is its class's best prompt
    d = det.detect_batch(pb)[0]
    assert set(d.labels) <= set(vocab.classes) and len(d) > 0


def test_grounding_dino_prompt_token_spans(models: dict[str, Path]) -> None:
    vocab = Vocabulary({"Cyclist": ("cyclist", "person riding a bike"), "traffic_cone": ("Traffic Cone",)})
    det = Detector2D(models["grounding-dino"], vocab)
    ids = det._text_inputs["input_ids"][0].numpy()
    tok = det.processor.tokenizer
    assert (
        tok.decode(ids, skip_special_tokens=True).replace(" .", ".")
        == "cyclist. person riding a bike. traffic cone."
    )
    for p, text in enumerate(["cyclist", "person riding a bike", "traffic cone"]):
        want = tok(text, add_special_tokens=False)["input_ids"]
        assert ids[det._posmap[p, : len(ids)]].tolist() == want
    assert not det._posmap[:, len(ids) :].any()


@needs_data
@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_on_cpu(models: dict[str, Path], kitti_catalog: fd.ImageCatalog, family: str) -> None:
    refs = kitti_refs(kitti_catalog, ["000002", "000003"])
    cfg = DetectConfig(threshold=0.0)
    a = [d for b in Detector2D(models[family], VOCAB, cfg).run([refs]) for d in b]
    det = Detector2D(models[family], VOCAB, cfg)  # a second, separately loaded detector
    b = [d for b in det.run([refs]) for d in b]
    split = [d for b in det.run([refs[:1], refs[1:]]) for d in b]
    for x, y, z in zip(a, b, split, strict=True):
        assert x.key == y.key == z.key and x.labels == y.labels and len(x) > 0
        np.testing.assert_array_equal(x.boxes, y.boxes)  # bit for bit
        np.testing.assert_array_equal(x.scores, y.scores)
        # another batch split: the same up to the rounding of batched matmuls
        np.testing.assert_allclose(x.scores, z.scores, rtol=1e-5)
        assert np.all((x.boxes >= 0) & (x.boxes <= [x.width, x.height, x.width, x.height]))


@needs_data
def test_workers_threads_processes_and_inline_agree(
    models: dict[str, Path], kitti_catalog: fd.ImageCatalog
) -> None:
    refs = kitti_refs(kitti_catalog, ["000004", "000005", "000006"])
    batches = [[r] for r in refs]
    runs = []
    for cfg in (DetectConfig(workers=0), DetectConfig(workers=2), DetectConfig(workers=1, processes=True)):
        det = Detector2D(models["owlvit"], VOCAB, cfg)
        runs.append(
            [(d.key, d.boxes.tolist(), d.scores.tolist(), d.labels) for b in det.run(batches) for d in b]
        )
    assert runs[0] == runs[1] == runs[2]


def test_bfloat16_autocast_runs(models: dict[str, Path]) -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (90, 160, 3), dtype=np.uint8)
    det = Detector2D(models["owlvit"], VOCAB, DetectConfig(dtype="bfloat16", threshold=0.0))
    assert det.autocast_dtype is torch.bfloat16
    d = det.detect([img])[0]
    assert (d.width, d.height) == (160, 90) and len(d) > 0 and np.isfinite(d.scores).all()


def test_bad_model_folder(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: cannot load a detector"):
        Detector2D(tmp_path / "empty", VOCAB)
    with pytest.raises(FileNotFoundError, match="nope: no such folder"):
        Detector2D(tmp_path / "nope", VOCAB)


# ---------------------------------------------------------------------------------------------
# the command


def cli(*args: str) -> int:
    from fnp.cli import main

    return main([str(a) for a in args])


@needs_data
def test_cli_kitti_resume_never_twice(
    models: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "dets.jsonl"
    base = ["detect", KITTI, "--model", models["owlv2"], "--classes", "Car", "Pedestrian", "--out", out,
            "--frames", "000000", "000001", "000008", "--threshold", "0.05", "--threads", "1"]
    assert cli(*base) == 0
    full = out.read_bytes()
    s = fd.read_jsonl(out, fd.ImageCatalog.kitti(KITTI))
    assert [d.frame for d in s] == ["000000", "000001", "000008"] and all(d.camera == "image_2" for d in s)
    assert {lab for d in s for lab in d.labels} <= {"Car", "Pedestrian"}
    assert "3 images detected" in capsys.readouterr().out
    # complete: nothing detected, nothing appended
    assert cli(*base) == 0
    assert out.read_bytes() == full and "0 images detected (3 already" in capsys.readouterr().out
    # a kill in the middle of the last line: that image is detected again, once
    out.write_bytes(full[: len(full) - 25])
    assert cli(*base) == 0
    assert out.read_bytes() == full
    # only the first line survived
    out.write_bytes(full[: full.index(b"\n") + 1])
    assert cli(*base) == 0
    assert out.read_bytes() == full
    # a file from another run (other classes) is refused, naming the setting (its record)
    assert cli(*base[:5], "Cyclist", *base[7:]) == 1
    err = capsys.readouterr().err
    assert "made with other settings" in err and "prompts.Cyclist" in err
    assert out.read_bytes() == full


@needs_data
def test_cli_nuscenes_six_cameras_one_forward(
    models: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    calls: list[int] = []
    orig = Detector2D.forward

    def counting(self: Detector2D, pv: np.ndarray, pm: np.ndarray | None = None) -> tuple:
        calls.append(len(pv))
        return orig(self, pv, pm)

    monkeypatch.setattr(Detector2D, "forward", counting)
    out, coco = tmp_path / "n.jsonl", tmp_path / "n.coco.json"
    code = cli("detect", "--nuscenes", NUSC_INFO, "--model", models["grounding-dino"], "--out", out,
               "--coco", coco, "--threshold", "0", "--class-threshold", "car=0.5")
    assert code == 0, capsys.readouterr().err
    assert calls == [6]  # the six 1600x900 cameras of the sample in one forward
    cat = fd.ImageCatalog.nuscenes(NUSC_INFO)
    s = fd.read_jsonl(out, cat)
    token = cat.frames()[0]
    assert [d.key for d in s] == [(token, c) for c in fnp.data.nuscenes.CAMERAS]
    assert {lab for d in s for lab in d.labels} <= set(NUSCENES_PROMPTS)
    for d in s:
        assert (d.width, d.height) == (1600, 900)
        assert all(sc >= 0.5 for sc, lab in zip(d.scores, d.labels, strict=True) if lab == "car")
    c = fd.read_coco(coco, tmp_path / "n.coco.index.json", cat)
    assert list(c.images) == list(s.images) and c.num_boxes == s.num_boxes
    for a, b in zip(s, c, strict=True):
        np.testing.assert_allclose(a.boxes, b.boxes, rtol=0, atol=1e-9)


def test_cli_errors(models: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "d.jsonl"
    assert cli("detect", "--model", models["owlvit"], "--out", out) == 1
    assert "either KITTI_DIR or --nuscenes" in capsys.readouterr().err
    if DATA.is_dir():
        assert (
            cli("detect", KITTI, "--model", models["owlvit"], "--out", out, "--class-threshold", "Car") == 1
        )
        assert "CLASS=T" in capsys.readouterr().err
        assert (
            cli("detect", KITTI, "--model", models["owlvit"], "--out", out, "--class-threshold", "Van=0.1")
            == 1
        )
        assert "not among the classes" in capsys.readouterr().err
        assert cli("detect", KITTI, "--model", tmp_path / "nope", "--out", out, "--frames", "000000") == 1
        assert "nope" in capsys.readouterr().err
        assert cli("detect", KITTI, "--model", models["owlvit"], "--out", out, "--frames", "123456") == 1
        assert "not in the dataset" in capsys.readouterr().err


def test_cli_missing_transformers_is_one_line(
    models: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    if not DATA.is_dir():
        pytest.skip(f"real data not found at {DATA}")
    monkeypatch.setitem(sys.modules, "transformers", None)
    assert cli("detect", KITTI, "--model", models["owlvit"], "--out", tmp_path / "d.jsonl") == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fnp[detect]" in err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@needs_data
def test_two_gloo_ranks_write_the_single_process_file(models: dict[str, Path], tmp_path: Path) -> None:
    """torchrun's environment, two CPU processes on gloo: rank 0's merged file is byte for
    byte the single-process file (5 frames, 2 per batch: ranks get 2 and 1 batches)."""
    args = [sys.executable, "-m", "fnp", "detect", str(KITTI), "--model", str(models["owlvit"]),
            "--frames", "000000", "000001", "000002", "000003", "000004", "--batch", "2",
            "--threshold", "0.05", "--threads", "1", "--device", "cpu"]
    env = {**os.environ, "PYTHONPATH": FNP_PATH, "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    single = tmp_path / "single.jsonl"
    assert cli(*args[3:], "--out", single) == 0  # in this process (torch threads 1, as the ranks)
    multi = tmp_path / "multi.jsonl"
    port = str(_free_port())
    procs = [
        subprocess.Popen(
            [*args, "--out", str(multi)],
            env={
                **env,
                "RANK": str(r),
                "LOCAL_RANK": str(r),
                "WORLD_SIZE": "2",
                "MASTER_ADDR": "127.0.0.1",
                "MASTER_PORT": port,
                "FNP_DIST_BACKEND": "gloo",
            },
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for r in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert "on 2 process(es)" in outs[0][0]
    assert multi.read_bytes() == single.read_bytes()
    assert len(single.read_text().splitlines()) == 5


def test_a_rank_destroys_its_process_group_before_it_exits(tmp_path: Path) -> None:
    """`fnp detect` ends the process group `_dist` made: a gloo rank that exits with its group
    alive can abort ("terminate called without an active exception", seen in CI as rank 1's
    exit code -6 in the two-rank test above; pytorch/pytorch#190489)."""
    torch = pytest.importorskip("torch")
    from fnp.commands import detect as cmd

    dist = torch.distributed
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'pg'}", rank=0, world_size=1)
    assert dist.is_initialized()
    cmd._end_dist()
    assert not dist.is_initialized()
    cmd._end_dist()  # nothing to end: a no-op
