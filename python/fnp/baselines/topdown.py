"""Baselines I and II: Top-down Projection and Top-down Self-train.

The paper's "Baselines Design" section: a 3D detector trained on the *base*
classes only proposes class-agnostic 3D boxes; each proposal is projected into
the cameras and a 2D vision-language model (VLM) names it. Baseline I
(Top-down Projection) stops there; Baseline II (Top-down Self-train) trains the
detector again on those names, round after round, so that it learns to predict
the novel classes itself.

Pipeline of one frame (`predict_topdown`):

1. proposals (`class_agnostic_proposals`): the detector's heat maps, the
   maximum over every class channel as the objectness of a BEV cell, 3x3
   max-pool peaks, objectness >= ``min_objectness``, the box regressed at the
   peak, class-agnostic rotated BEV NMS (`fnp.nms_bev`, the detector's
   ``nms_iou``), at most ``max_proposals``. Each proposal keeps the detector's
   score of every class at its cell (``class_scores``, for the fusion).
2. projection: `fnp.project_boxes` (clipped at the near plane, then to the
   image) into every camera of the frame.
3. VLM scores (K, C), one of:

   * ``clip`` (`ClipCropScorer`): a CLIP-style image-text model
     (``transformers.CLIPModel``) on a square crop around each projected box
     (side ``max(w, h) * (1 + crop_pad)``; proposals whose projection is
     smaller than ``min_crop_px`` on its longer side are not cropped), the
     image-text logits of every prompt, each class's best prompt, softmax over
     the classes; averaged over the cameras a proposal was cropped in. The
     authors' ``CLIPBoxClassification`` does the same with a 64 px minimum.
   * ``owl`` (`RegionScorer` over an OWL-ViT / OWLv2 `fnp.detect2d.Detector2D`):
     the open-vocabulary detector runs on each image; a proposal's score for a
     class is the best score of that class's 2D boxes whose IoU with its
     projection is >= ``match_iou`` (a region VLM used as the paper uses GLIP).
   * ``detections``: the same matching against 2D detections the frame already
     has: on synthetic frames the simulated open-vocabulary detector
     (`fnp.sim.detector`), which renders no pictures, so CLIP cannot run there.

4. labels (`label_proposals`): without fusion the class is the VLM's best and
   the score its VLM score (the authors' head replaces the detector's score by
   CLIP's); proposals the VLM did not see (in no image, too small, no matching
   2D box) are dropped. With fusion ("-f") every class gets a geometric mean of
   the detector's and the VLM's scores, ViLD's ensemble (Gu et al., ICLR 2022):
   base class ``c``: ``d_c^l * v_c^(1 - l)``; novel class: ``o^(1 - l) * v_c^l``
   with ``o`` the objectness (the detector's novel heads were never trained on
   a novel box) and ``l = fusion_lambda`` (2/3, ViLD's); a proposal the VLM did
   not see keeps the detector's own scores. The paper names the "-f" variants
   but not their rule; this is ours.

Baseline II (`train_topdown`, ``rounds > 0``): round 0 trains the base-only
detector (`fnp.train.train` with ``novel_labels="none"``); before each later
round the current detector labels every training frame as above and
`fnp.selftrain.SelfTrainState.relabel` turns its novel-class boxes into
pseudo-labels (EMA threshold, base-calibrated threshold, merge, removal of
boxes on base GT, memory bank: the same machinery as the full method); then
the detector is trained ``round_epochs`` epochs on base GT + those labels,
starting from the previous round's weights (a new one-cycle schedule per
round). The simulators of the full method (Remote Propagator) are off: they
are what the paper adds. After the last round the detector predicts the novel
classes itself, so ``fnp predict RUN/ckpt.pt`` is Baseline II's output.

torch and transformers are imported only inside the functions that need them
(``pip install 'fnp[detect]'``); ``import fnp.baselines`` imports neither.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

import fnp
from fnp.boxset import BoxSet, Source
from fnp.calib import Calib
from fnp.config import check_range, require_finite_fields
from fnp.detections import ImageDetections
from fnp.frames import Frame, FrameLabels, FrameSource

if TYPE_CHECKING:
    from fnp.train import TrainConfig

__all__ = [
    "VLM_KINDS",
    "ClipCropScorer",
    "FrameViews",
    "Proposals",
    "RegionScorer",
    "Relabelled",
    "Scorer",
    "TopdownConfig",
    "TopdownResult",
    "add_arguments",
    "class_agnostic_proposals",
    "crop_squares",
    "evaluate_predictions",
    "frame_views",
    "label_proposals",
    "make_scorer",
    "match_regions",
    "predict_topdown",
    "run_from_args",
    "save_random_clip",
    "train_topdown",
]

VLM_KINDS = ("clip", "owl", "detections")
StrPath = str | os.PathLike[str]


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TopdownConfig:
    """How proposals are made, scored and labelled (module docstring).

    Attributes:
        vlm: "clip" (crops), "owl" (an OWL detector's boxes) or "detections"
            (the frame's own 2D detections: synthetic frames).
        model: local folder of the VLM (``save_pretrained``); None for
            "detections".
        prompts: class -> prompts (None: `fnp.detect2d.Vocabulary` defaults).
        template: CLIP prompt template, ``{}`` = the class prompt.
        fusion: fuse with the detector's scores ("-f").
        fusion_lambda: ``l`` of the fusion, in [0, 1].
        min_objectness: proposals below this objectness are dropped.
        max_proposals: proposals per frame, best first.
        min_crop_px: projections smaller than this (longer side, px) are not cropped.
        crop_pad: the crop's side is ``max(w, h) * (1 + crop_pad)``.
        match_iou: region scorers: a 2D box names a proposal from this IoU on.
        batch_size: crops per CLIP forward.
        device: torch device of the VLM.
        owl_threshold: region scorer "owl": OWL boxes below this score are ignored.
    """

    vlm: Literal["clip", "owl", "detections"] = "clip"
    model: str | None = None
    prompts: Mapping[str, tuple[str, ...]] | None = None
    template: str = "a photo of a {}."
    fusion: bool = False
    fusion_lambda: float = 2.0 / 3.0
    min_objectness: float = 0.1
    max_proposals: int = 100
    min_crop_px: float = 16.0
    crop_pad: float = 0.1
    match_iou: float = 0.3
    batch_size: int = 32
    device: str = "cpu"
    owl_threshold: float = 0.05

    def __post_init__(self) -> None:
        if self.vlm not in VLM_KINDS:
            raise ValueError(f"--vlm: expected one of {list(VLM_KINDS)}, got {self.vlm!r}")
        if self.vlm != "detections" and not self.model:
            raise ValueError(f"--vlm {self.vlm} needs --vlm-model FOLDER (a save_pretrained folder)")
        if "{}" not in self.template:
            raise ValueError(f"--vlm-template: expected a template with {{}} for the class, "
                             f"got {self.template!r}")
        require_finite_fields(self)
        for name, lo, hi in (("fusion_lambda", 0.0, 1.0), ("min_objectness", 0.0, 1.0),
                             ("match_iou", 0.0, 1.0), ("owl_threshold", 0.0, 1.0)):
            check_range(self, name, lo, hi)
        for name, lo in (("max_proposals", 1), ("batch_size", 1), ("min_crop_px", 0.0), ("crop_pad", 0.0)):
            check_range(self, name, lo, None)

    def tag(self) -> str:
        """The method's row name, e.g. ``topdown clip-f``."""
        return f"{self.vlm}{'-f' if self.fusion else ''}"


# ---------------------------------------------------------------------------
# Step 1: class-agnostic proposals
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Proposals:
    """One frame's proposals: boxes (K, 7) float64, objectness (K,) float64 in
    [0, 1], class_scores (K, C) float64 (the detector's sigmoid score of every
    class at the proposal's cell), by descending objectness."""

    boxes: NDArray[np.float64]
    objectness: NDArray[np.float64]
    class_scores: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


def class_agnostic_proposals(model: Any, points: Sequence[NDArray[Any]], device: Any,
                             cfg: TopdownConfig) -> list[Proposals]:
    """Proposals of a `fnp.detector.PillarCenterNet` on a batch of (N_i, D) point
    arrays (module docstring, step 1)."""
    import torch
    import torch.nn.functional as F

    from fnp.detector import BOX_CODE, collate_points

    dcfg = model.cfg
    dev = torch.device(device)
    was = model.training
    model.eval()
    try:
        with torch.no_grad():
            out = model(collate_points(points).to(dev), len(points))
    finally:
        model.train(was)
    hm = torch.sigmoid(out["hm"].float())  # (B, C, H, W)
    reg = out["reg"].float()
    bsz, ncls, ht, wd = hm.shape
    obj = hm.max(dim=1).values  # (B, H, W): the objectness of a cell, any class
    obj = obj * (obj == F.max_pool2d(obj[:, None], 3, 1, 1)[:, 0])
    k = min(dcfg.pre_max, ht * wd)
    sc, pix = obj.flatten(1).topk(k, dim=1)
    ys, xs = (pix // wd).float(), (pix % wd).float()
    r = reg.flatten(2).gather(2, pix[:, None, :].expand(bsz, BOX_CODE, k))  # (B, 8, K)
    cls_sc = hm.flatten(2).gather(2, pix[:, None, :].expand(bsz, ncls, k))  # (B, C, K)
    fx, fy = dcfg.voxel_size[0] * dcfg.out_stride, dcfg.voxel_size[1] * dcfg.out_stride
    x = (xs + r[:, 0]) * fx + dcfg.point_cloud_range[0]
    y = (ys + r[:, 1]) * fy + dcfg.point_cloud_range[1]
    dims = r[:, 3:6].clamp(max=5.0).exp()
    yaw = torch.atan2(r[:, 6], r[:, 7])
    boxes = torch.stack([x, y, r[:, 2], dims[:, 0], dims[:, 1], dims[:, 2], yaw], dim=2)
    boxes_np = boxes.double().cpu().numpy()
    sc_np = sc.double().cpu().numpy()
    cls_np = cls_sc.double().cpu().numpy().transpose(0, 2, 1)  # (B, K, C)
    res = []
    for i in range(bsz):
        keep = np.flatnonzero(sc_np[i] >= cfg.min_objectness)
        bb, ss = boxes_np[i][keep], sc_np[i][keep]
        kept = np.asarray(fnp.nms_bev(bb, ss, dcfg.nms_iou), dtype=np.int64) if len(keep) else \
            np.zeros(0, np.int64)
        kept = kept[np.argsort(-ss[kept], kind="stable")][: cfg.max_proposals]
        res.append(Proposals(bb[kept].reshape(-1, 7), ss[kept], cls_np[i][keep][kept].reshape(-1, ncls)))
    return res


# ---------------------------------------------------------------------------
# Step 2-3: the views of a frame and the VLM scorers
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FrameViews:
    """The cameras of one frame and what a VLM reads there.

    Attributes:
        frame_id: the frame's id.
        cameras: the frame's cameras (`fnp.Calib`), in order.
        images: per camera, the image file (None: the frame has no pictures).
        detections: per camera, its 2D detections (None: none given).
    """

    frame_id: str
    cameras: list[Calib]
    images: list[Path] | None = None
    detections: list[ImageDetections] | None = None


def frame_views(source: FrameSource, i: int, frame: Frame | None = None) -> FrameViews:
    """The `FrameViews` of frame ``i`` of a KITTI or synthetic source: KITTI's image_2
    camera and PNG; a synthetic frame's camera rig and simulated 2D detections
    (regenerated from its seed: `fnp.sim.make_frame` is deterministic)."""
    fid = source.frame_id(i)
    if source.kind == "kitti":
        fr = frame if frame is not None else source.frame(i)
        split_dir = Path(getattr(source, "split_dir"))  # noqa: B009  (KittiSource's folder)
        return FrameViews(fid, [fr.meta["calib"]], images=[split_dir / "image_2" / f"{fid}.png"])
    if source.kind == "sim":
        from fnp.sim import make_frame

        sf = make_frame(int(fid), getattr(source, "profile", "nuscenes"))
        d = sf.detections
        dets = []
        for c, cal in enumerate(sf.cameras):
            m = np.flatnonzero(d.cameras == c)
            dets.append(ImageDetections(fid, cal.name or str(c), d.boxes2d[m].astype(np.float64),
                                        d.scores[m].astype(np.float64),
                                        [d.labels[j] for j in m], cal.width, cal.height))
        return FrameViews(fid, list(sf.cameras), detections=dets)
    raise ValueError(f"fnp train --method topdown: {source.kind} frames are not supported (KITTI folders "
                     "and synthetic frames are)")


class Scorer(Protocol):
    """VLM scores of a frame's proposals: ``(boxes (K, 7), views) -> (scores (K, C)
    in [0, 1], seen (K,) bool)`` in the order of ``classes``."""

    classes: list[str]

    def __call__(self, boxes: NDArray[np.float64], views: FrameViews) -> tuple[NDArray[np.float64],
                                                                             NDArray[np.bool_]]: ...


def match_regions(rects: NDArray[Any], dets: ImageDetections, classes: Sequence[str],
                  match_iou: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Region scoring of projected boxes against one image's 2D detections.

    Args:
        rects: (K, 4) projected proposals ``[x1, y1, x2, y2]`` px.
        dets: the image's 2D detections (class names; others are ignored).
        classes: the C class names of the output columns.
        match_iou: a detection names a proposal when their IoU is >= this.

    Returns:
        scores (K, C): per class the best score of its matching detections (0: none);
        matched (K,): some detection of a listed class matches.
    """
    k, nc = len(rects), len(classes)
    out = np.zeros((k, nc))
    col = {c: j for j, c in enumerate(classes)}
    owned = np.array([lab in col for lab in dets.labels], bool)
    if k == 0 or not owned.any():
        return out, np.zeros(k, bool)
    iou = np.asarray(fnp.iou_2d(np.asarray(rects, np.float64), dets.boxes[owned]), np.float64)  # (K, D)
    s = dets.scores[owned]
    cols = np.array([col[lab] for lab, o in zip(dets.labels, owned, strict=True) if o], np.int64)
    hit = iou >= match_iou
    for j in np.unique(cols):
        m = cols == j
        out[:, j] = np.where(hit[:, m], s[m][None, :], 0.0).max(axis=1)
    return out, np.asarray(hit.any(axis=1), bool)


class RegionScorer:
    """Names proposals by the 2D boxes that match their projection (module docstring,
    ``owl`` and ``detections``). ``detector``: an OWL `fnp.detect2d.Detector2D` run
    on each image; None: the frame's own `FrameViews.detections`."""

    def __init__(self, classes: Sequence[str], match_iou: float, detector: Any = None) -> None:
        self.classes = list(classes)
        self.match_iou = match_iou
        self.detector = detector

    def _detections(self, views: FrameViews) -> list[ImageDetections]:
        if self.detector is None:
            if views.detections is None:
                raise ValueError(f"frame {views.frame_id}: --vlm detections needs frames with 2D detections "
                                 "(synthetic frames have them; for KITTI use --vlm owl or clip)")
            return views.detections
        if views.images is None:
            raise ValueError(f"frame {views.frame_id}: --vlm owl needs camera images; synthetic frames have "
                             "none (use --vlm detections)")
        from fnp.detect2d import load_rgb

        ims = [load_rgb(p) for p in views.images]
        keys = [(views.frame_id, c.name or str(j)) for j, c in enumerate(views.cameras)]
        return list(self.detector.detect(ims, keys))

    def __call__(self, boxes: NDArray[np.float64], views: FrameViews) -> tuple[NDArray[np.float64],
                                                                             NDArray[np.bool_]]:
        dets = self._detections(views)
        scores = np.zeros((len(boxes), len(self.classes)))
        seen = np.zeros(len(boxes), bool)
        for cal, d in zip(views.cameras, dets, strict=True):
            rects, vis = fnp.project_boxes(boxes, cal)
            v = np.flatnonzero(vis)
            if not len(v):
                continue
            s, m = match_regions(rects[v], d, self.classes, self.match_iou)
            scores[v] = np.maximum(scores[v], s)
            seen[v] |= m
        return scores, seen


def crop_squares(rects: NDArray[Any], min_px: float, pad: float) -> tuple[NDArray[np.float64],
                                                                          NDArray[np.bool_]]:
    """(K, 4) projected rectangles -> (K, 4) square crop windows ``[x1, y1, x2, y2]``
    centred on them, side ``max(w, h) * (1 + pad)`` (CLIP reads a square; a
    squeezed crop reads worse), and (K,) whether the rectangle's longer side
    reaches ``min_px``. Windows may reach outside the image (the crop pads with 0)."""
    r = np.asarray(rects, np.float64).reshape(-1, 4)
    w, h = r[:, 2] - r[:, 0], r[:, 3] - r[:, 1]
    side = np.maximum(w, h)
    half = side * (1.0 + pad) / 2.0
    cx, cy = (r[:, 0] + r[:, 2]) / 2.0, (r[:, 1] + r[:, 3]) / 2.0
    win = np.stack([cx - half, cy - half, cx + half, cy + half], axis=1)
    return win, (side >= min_px) & (side > 0)


def _local_folder(model: str, flag: str = "--vlm-model") -> Path:
    p = Path(model).expanduser()
    if not p.is_dir():
        raise FileNotFoundError(f"{flag} {model}: no such folder (fnp loads VLM weights only from a local "
                                "folder written by save_pretrained)")
    return p


class ClipCropScorer:
    """CLIP-style crop classification (module docstring, ``clip``): a local
    ``transformers.CLIPModel`` folder, its processor, and the prompts of ``classes``."""

    def __init__(self, model: str, classes: Sequence[str], cfg: TopdownConfig) -> None:
        from fnp.deps import require
        from fnp.detect2d import Vocabulary

        torch = require("torch", "detect", "--vlm clip")
        tf = require("transformers", "detect", "--vlm clip")
        tf.logging.set_verbosity_error()
        self._torch = torch
        self.classes = list(classes)
        self.cfg = cfg
        folder = _local_folder(model)
        try:
            # CLIPModel.from_pretrained loads another model's folder (an OWL-ViT) too, leaving
            # its weights random with only a warning: the folder's model type is checked first
            mt = tf.AutoConfig.from_pretrained(str(folder), local_files_only=True).model_type
            if mt != "clip":
                raise ValueError(f"its model type is {mt!r}, --vlm clip runs a CLIPModel ('clip')")
            self.processor = tf.CLIPProcessor.from_pretrained(str(folder), local_files_only=True)
            net = tf.CLIPModel.from_pretrained(str(folder), local_files_only=True, use_safetensors=True)
        except (OSError, ValueError) as e:
            raise ValueError(f"--vlm-model {model}: cannot load a CLIP model from it "
                             f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        self.device = torch.device(cfg.device)
        self.model = net.to(self.device).eval()
        vocab = Vocabulary.for_classes(self.classes, cfg.prompts)
        texts, owner = vocab.flat()
        self.owner = np.asarray(owner, np.int64)
        tok = self.processor.tokenizer
        enc = tok([cfg.template.format(t) for t in texts], padding=True, return_tensors="pt")
        self.text = {k: enc[k].to(self.device) for k in ("input_ids", "attention_mask")}

    def logits(self, crops: Sequence[Any]) -> NDArray[np.float64]:
        """(n,) PIL crops -> (n, C) class logits (each class's best prompt)."""
        torch = self._torch
        out = np.zeros((0, len(self.classes)))
        parts = [out]
        for j in range(0, len(crops), self.cfg.batch_size):
            px = self.processor(images=list(crops[j : j + self.cfg.batch_size]), return_tensors="pt")
            with torch.inference_mode():
                o = self.model(pixel_values=px["pixel_values"].to(self.device), **self.text)
            lg = o.logits_per_image.float().cpu().numpy().astype(np.float64)  # (n, prompts)
            cls = np.stack([lg[:, self.owner == c].max(axis=1) for c in range(len(self.classes))], axis=1)
            parts.append(cls)
        return np.concatenate(parts, axis=0)

    def __call__(self, boxes: NDArray[np.float64], views: FrameViews) -> tuple[NDArray[np.float64],
                                                                             NDArray[np.bool_]]:
        if views.images is None:
            raise ValueError(f"frame {views.frame_id}: --vlm clip needs camera images; synthetic frames have "
                             "none (use --vlm detections)")
        from fnp.detect2d import load_rgb

        k, nc = len(boxes), len(self.classes)
        total = np.zeros((k, nc))
        n_seen = np.zeros(k)
        for cal, path in zip(views.cameras, views.images, strict=True):
            rects, vis = fnp.project_boxes(boxes, cal)
            win, big = crop_squares(rects, self.cfg.min_crop_px, self.cfg.crop_pad)
            idx = np.flatnonzero(vis & big)
            if not len(idx):
                continue
            im = load_rgb(path)
            crops = [im.crop(tuple(int(round(v)) for v in win[j])) for j in idx]
            lg = self.logits(crops)
            p = np.exp(lg - lg.max(axis=1, keepdims=True))
            total[idx] += p / p.sum(axis=1, keepdims=True)
            n_seen[idx] += 1
        seen = n_seen > 0
        total[seen] /= n_seen[seen, None]  # the mean over the cameras a proposal was cropped in
        return total, seen


def make_scorer(cfg: TopdownConfig, classes: Sequence[str]) -> Scorer:
    """The `Scorer` of ``cfg.vlm`` for ``classes``."""
    if cfg.vlm == "clip":
        assert cfg.model is not None
        return ClipCropScorer(cfg.model, classes, cfg)
    if cfg.vlm == "owl":
        assert cfg.model is not None
        from fnp.detect2d import DetectConfig, Detector2D, Vocabulary

        folder = _local_folder(cfg.model)
        det = Detector2D(folder, Vocabulary.for_classes(list(classes), cfg.prompts),
                         DetectConfig(threshold=cfg.owl_threshold, device=cfg.device, workers=0))
        if det.family not in ("owlvit", "owlv2"):
            raise ValueError(f"--vlm-model {cfg.model}: --vlm owl runs OWL-ViT / OWLv2, got {det.family}")
        return RegionScorer(classes, cfg.match_iou, det)
    return RegionScorer(classes, cfg.match_iou)


# ---------------------------------------------------------------------------
# Step 4: labels
# ---------------------------------------------------------------------------


def label_proposals(prop: Proposals, vlm: NDArray[np.float64], seen: NDArray[np.bool_],
                    base_ids: Sequence[int], cfg: TopdownConfig, classes: Sequence[str]) -> BoxSet:
    """Proposals + VLM scores (K, C) -> a `fnp.boxset.BoxSet` of the detector's C
    ``classes`` (source `Source.DETECTOR`), by descending score (module docstring, step 4)."""
    v = np.asarray(vlm, np.float64)
    seen = np.asarray(seen, bool).reshape(-1)
    if v.ndim != 2 or v.shape[0] != len(prop) or seen.shape != (len(prop),):
        raise ValueError(f"label_proposals: expected VLM scores ({len(prop)}, C) and seen ({len(prop)},), "
                         f"got {v.shape} and {seen.shape}")
    if not cfg.fusion:
        keep = np.flatnonzero(seen & (v.max(axis=1, initial=0.0) > 0))
        lab = v[keep].argmax(axis=1) if len(keep) else np.zeros(0, np.int64)
        score = v[keep, lab] if len(keep) else np.zeros(0)
        boxes = prop.boxes[keep]
    else:
        lam = cfg.fusion_lambda
        d = prop.class_scores
        base = np.zeros(v.shape[1], bool)
        base[list(base_ids)] = True
        fused = np.where(base[None, :], d ** lam * v ** (1.0 - lam),
                         prop.objectness[:, None] ** (1.0 - lam) * v ** lam)
        fused[~seen] = d[~seen]  # the VLM did not see it: the detector's own scores
        lab = fused.argmax(axis=1) if len(prop) else np.zeros(0, np.int64)
        score = fused[np.arange(len(prop)), lab]
        boxes = prop.boxes
    order = np.argsort(-score, kind="stable")
    return BoxSet(boxes[order].reshape(-1, 7), np.asarray(lab, np.int64)[order], tuple(classes),
                  score[order].astype(np.float64), np.full(len(order), Source.DETECTOR, np.int8))


def predict_topdown(model: Any, source: FrameSource, indices: Sequence[int], scorer: Scorer,
                    cfg: TopdownConfig, device: Any = "cpu", batch_size: int = 2,
                    progress: Callable[[int], None] | None = None) -> dict[int, BoxSet]:
    """Baseline I's predictions on frames ``indices`` of ``source`` (module docstring)."""
    dcfg = model.cfg
    if list(scorer.classes) != list(dcfg.classes):
        raise ValueError(f"the scorer's classes {scorer.classes} differ from the detector's "
                         f"{list(dcfg.classes)}")
    out: dict[int, BoxSet] = {}
    idx = list(indices)
    for j in range(0, len(idx), batch_size):
        chunk = idx[j : j + batch_size]
        frames = [source.frame(i) for i in chunk]
        props = class_agnostic_proposals(model, [f.points for f in frames], device, cfg)
        for i, fr, pr in zip(chunk, frames, props, strict=True):
            v, seen = scorer(pr.boxes, frame_views(source, i, fr))
            out[i] = label_proposals(pr, v, seen, dcfg.base_ids, cfg, dcfg.classes)
        if progress is not None:
            progress(len(chunk))
    return out


def evaluate_predictions(preds: Mapping[int, BoxSet], source: FrameSource,
                         cfg: TrainConfig) -> dict[str, Any]:
    """The metrics of `fnp.train.evaluate` (AP_B / AP_N by centre distance, AR_N, novel
    recall by range) of given predictions on every frame of ``source``: the same function
    (`fnp.train.evaluate_predictions`), so both methods are scored alike."""
    from fnp.train import evaluate_predictions as train_metrics

    return train_metrics(preds, source, cfg)


# ---------------------------------------------------------------------------
# Baseline II: self-training rounds on the VLM's labels
# ---------------------------------------------------------------------------


class Relabelled:
    """A `FrameSource` whose novel pseudo-labels are replaced by ``labels`` (one
    `fnp.boxset.BoxSet` per frame, of the detector's classes); points and GT are the
    wrapped source's."""

    def __init__(self, source: FrameSource, labels: Sequence[BoxSet]) -> None:
        if len(labels) != len(source):
            raise ValueError(f"Relabelled: {len(labels)} label sets for {len(source)} frames")
        self.source = source
        self.kind = source.kind
        self._labels = list(labels)

    def __getattr__(self, name: str) -> Any:
        # the wrapped source's own attributes (a KITTI folder's split_dir, a synthetic
        # source's profile), which `frame_views` reads
        if name == "source":
            raise AttributeError(name)
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.source)

    def frame_id(self, i: int) -> str:
        return self.source.frame_id(i)

    def labels(self, i: int) -> FrameLabels:
        lab, new = self.source.labels(i), self._labels[i]
        return FrameLabels(lab.frame_id, lab.gt, lab.num_points, new)

    def frame(self, i: int) -> Frame:
        fr = self.source.frame(i)
        lab = self.labels(i)
        if len(fr.labels.num_points) == len(lab.num_points):
            lab = FrameLabels(lab.frame_id, lab.gt, fr.labels.num_points, lab.pseudo)
        return Frame(lab, fr.points, fr.meta)


@dataclass
class TopdownResult:
    """`train_topdown`'s outcome: the final checkpoint, Baseline I's metrics (the base
    detector + the VLM, on ``eval_frames``, with the configured fusion), the last
    detector's own metrics (Baseline II; None for Baseline I) and one record per
    self-training round. ``topdown.json`` also holds Baseline I with the other fusion
    setting and the base detector's own metrics."""

    checkpoint: Path
    topdown_metrics: dict[str, Any]
    detector_metrics: dict[str, Any] | None
    eval_frames: str
    rounds: list[dict[str, Any]] = field(default_factory=list)


def _copy_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def train_topdown(cfg: TrainConfig, out_dir: StrPath, tcfg: TopdownConfig, rounds: int = 0,
                  round_epochs: int = 2, source: FrameSource | None = None,
                  val_source: FrameSource | None = None) -> TopdownResult:
    """Baseline I (``rounds = 0``) or II (``rounds >= 1``), see the module docstring.

    Writes ``OUT/ckpt.pt`` (the base detector for Baseline I, the last round's for
    Baseline II: what ``fnp predict`` reads), the runs ``OUT/base`` and
    ``OUT/round<r>`` (Baseline II; Baseline I trains in ``OUT`` itself) and
    ``OUT/topdown.json`` (configuration, per-round relabelling records and metrics).
    Evaluation uses ``val_source`` (default: the config's validation frames), or the
    training frames when there are none (said in ``eval_frames``).
    """
    from fnp.memory import MemoryBank
    from fnp.selftrain import SelfTrainState
    from fnp.train import load_model, make_source, round_frames, train

    if rounds < 0 or round_epochs < 1:
        raise ValueError(f"--rounds must be >= 0 and --round-epochs >= 1, got {rounds}, {round_epochs}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base_cfg = replace(cfg, novel_labels="none", self_train=False)
    given = source if source is not None else make_source(base_cfg, "train")
    assert given is not None
    # no seeker boxes anywhere: a synthetic source carries the seeker's boxes as its
    # pseudo-labels whatever the config says, and a round would merge them in
    src = Relabelled(given, [BoxSet.empty(cfg.detector.classes) for _ in range(len(given))])
    val = val_source if val_source is not None else make_source(base_cfg, "val")
    eval_src, eval_frames = (val, "val") if val is not None else (src, "train")
    dcfg = cfg.detector
    scorer = make_scorer(tcfg, dcfg.classes)  # before training: a bad --vlm-model fails at once
    device = cfg.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    base_dir = out / "base" if rounds else out
    res = train(base_cfg, base_dir, source=src, val_source=val)
    ckpt = base_dir / "ckpt.pt"
    model = load_model(ckpt, device)
    # Baseline I with and without the fusion (one detector, the VLM's scores twice), and the
    # base detector alone (the paper's "Base" rows)
    baseline1 = {}
    for fused in (tcfg.fusion, not tcfg.fusion):
        tv = replace(tcfg, fusion=fused)
        preds = predict_topdown(model, eval_src, range(len(eval_src)), scorer, tv, device, cfg.batch_size)
        baseline1[tv.tag()] = evaluate_predictions(preds, eval_src, cfg)
    topdown = baseline1[tcfg.tag()]
    base_own = evaluate_predictions(_own_predictions(model, eval_src, device, cfg.batch_size), eval_src, cfg)
    result = TopdownResult(out / "ckpt.pt", topdown, None, eval_frames)
    state = SelfTrainState(MemoryBank(cfg.bank_config()))
    frames = round_frames(src, dcfg)
    for r in range(1, rounds + 1):
        preds = predict_topdown(model, src, range(len(src)), scorer, tcfg, device, cfg.batch_size)
        rr = state.relabel([preds[i] for i in range(len(src))], frames, cfg.relabel_config(),
                           lambda i: src.frame(i).points, dcfg.classes)
        round_cfg = replace(cfg, novel_labels="seeker", self_train=False, geometry_sim=False,
                            density_sim=False, epochs=round_epochs, warmup_epochs=0)
        rdir = out / f"round{r}"
        res = train(round_cfg, rdir, source=Relabelled(src, rr.labels), val_source=val,
                    init=ckpt)
        ckpt = rdir / "ckpt.pt"
        model = load_model(ckpt, device)
        result.rounds.append({"round": r, "relabel": rr.info, "metrics": res.metrics})
    if rounds:
        _copy_atomic(ckpt, out / "ckpt.pt")
        result.detector_metrics = res.metrics if res.metrics is not None else evaluate_predictions(
            _own_predictions(model, eval_src, device, cfg.batch_size), eval_src, cfg)
    record = {"method": "topdown-selftrain" if rounds else "topdown", "vlm": tcfg.vlm, "model": tcfg.model,
              "fusion": tcfg.fusion, "fusion_lambda": tcfg.fusion_lambda, "rounds": rounds,
              "round_epochs": round_epochs, "eval_frames": eval_frames, "topdown_metrics": topdown,
              "baseline1": baseline1, "base_detector_metrics": base_own,
              "detector_metrics": result.detector_metrics, "round_records": result.rounds,
              "config": {k: v for k, v in tcfg.__dict__.items() if k != "prompts"}}
    (out / "topdown.json").write_text(json.dumps(_plain(record), indent=1), encoding="utf-8")
    return result


def _own_predictions(model: Any, source: FrameSource, device: Any, batch_size: int) -> dict[int, BoxSet]:
    from fnp.train import predict_source

    return predict_source(model, source, range(len(source)), device, batch_size)


def _plain(x: Any) -> Any:
    """JSON-ready: numpy scalars as Python numbers, a non-finite float as the string
    ``"inf"`` / ``"-inf"`` / ``"nan"`` (the open last range edge; a base-calibrated
    threshold no score reached), tuples as lists."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


# ---------------------------------------------------------------------------
# ``fnp train --method topdown | topdown-selftrain``
# ---------------------------------------------------------------------------

#: the flags of the top-down methods (dest names), refused with ``--method fnp``
_FLAGS = ("vlm", "vlm_model", "vocab", "fusion", "fusion_lambda", "min_objectness", "rounds", "round_epochs",
          "vlm_device")


def add_arguments(p: Any) -> None:
    """The top-down methods' flags of ``fnp train`` (an argparse parser)."""
    g = p.add_argument_group("--method topdown / topdown-selftrain (fnp.baselines.topdown)")
    g.add_argument("--vlm", choices=VLM_KINDS, default=None,
                   help="what names the proposals: clip (crops), owl (an OWL detector's boxes) or "
                        "detections (the synthetic frames' simulated 2D detector; default there, clip "
                        "elsewhere)")
    g.add_argument("--vlm-model", metavar="DIR",
                   help="the VLM: a local folder written by save_pretrained (CLIPModel for clip, OWL-ViT / "
                        "OWLv2 for owl); weights are never downloaded")
    g.add_argument("--vocab", metavar="FILE", help="JSON {class: prompt or [prompts]} (default: class names)")
    g.add_argument("--fusion", action="store_true", help="fuse the VLM's and the detector's scores (\"-f\")")
    g.add_argument("--fusion-lambda", type=float, default=None, metavar="L",
                   help="the fusion's weight l in [0, 1] (default 2/3)")
    g.add_argument("--min-objectness", type=float, default=None, metavar="S",
                   help="proposals below this objectness are dropped (default 0.1)")
    g.add_argument("--rounds", type=int, default=None, metavar="N",
                   help="topdown-selftrain: self-training rounds after the base detector (default 2)")
    g.add_argument("--round-epochs", type=int, default=None, metavar="E",
                   help="topdown-selftrain: epochs per round (default 2)")
    g.add_argument("--vlm-device", default=None, metavar="DEV", help="torch device of the VLM (default cpu)")


def run_from_args(args: Any, cfg: TrainConfig) -> bool:
    """Run ``--method topdown`` / ``topdown-selftrain`` from ``fnp train``'s arguments
    and print its one-line JSON summary; False for ``--method fnp`` (the caller trains).
    Flags that do not apply to the method are ValueErrors naming them."""
    method = getattr(args, "method", "fnp")
    given = [f"--{k.replace('_', '-')}" for k in _FLAGS if getattr(args, k, None) not in (None, False)]
    if method == "fnp":
        if given:
            raise ValueError(f"{', '.join(given)} apply to --method topdown / topdown-selftrain")
        return False
    for k in ("rounds", "round_epochs"):
        if method == "topdown" and getattr(args, k, None) is not None:
            raise ValueError(f"--{k.replace('_', '-')} applies to --method topdown-selftrain")
    if getattr(args, "resume", False) or getattr(args, "init", None) is not None:
        raise ValueError(f"--resume / --init apply to --method fnp, not {method}")
    from fnp.detect2d import Vocabulary

    prompts = None
    if getattr(args, "vocab", None):
        prompts = Vocabulary.from_json(args.vocab, cfg.detector.classes).prompts
    vlm: Any = args.vlm or ("detections" if cfg.data is None else "clip")
    kw: dict[str, Any] = {}
    for k in ("fusion_lambda", "min_objectness"):
        if getattr(args, k, None) is not None:
            kw[k] = getattr(args, k)
    tcfg = TopdownConfig(vlm=vlm, model=args.vlm_model, prompts=prompts, fusion=bool(args.fusion),
                         device=args.vlm_device or "cpu", **kw)
    rounds = 0 if method == "topdown" else (2 if args.rounds is None else args.rounds)
    if method == "topdown-selftrain" and rounds < 1:
        raise ValueError(f"--rounds: topdown-selftrain needs at least 1 round, got {rounds}")
    res = train_topdown(cfg, args.out, tcfg, rounds=rounds,
                        round_epochs=2 if args.round_epochs is None else args.round_epochs)
    keys = ("AP_B", "AP_N", "mAP", "AR_N")
    own = res.detector_metrics or {}
    print(json.dumps({"method": method, "vlm": tcfg.tag(), "eval_frames": res.eval_frames}
                     | {f"topdown_{k}": res.topdown_metrics.get(k) for k in keys}
                     | ({f"detector_{k}": own.get(k) for k in keys} if rounds else {})
                     | {"out": str(args.out), "checkpoint": str(res.checkpoint)}))
    return True


# ---------------------------------------------------------------------------
# A tiny random CLIP (tests and the pipeline's benchmark runs; no downloaded weights)
# ---------------------------------------------------------------------------


def save_random_clip(folder: StrPath, words: Sequence[str], *, seed: int = 0, image_size: int = 32) -> Path:
    """Write a tiny, randomly initialised ``CLIPModel`` + ``CLIPProcessor`` whose
    tokenizer spells ``words`` to ``folder`` (``save_pretrained``, safetensors). It
    runs the whole crop pipeline through the same ``from_pretrained(folder)`` a real
    CLIP takes; its scores are meaningless."""
    from fnp.deps import require
    from fnp.detect2d import _clip_tokenizer

    torch = require("torch", "detect", "save_random_clip")
    tf = require("transformers", "detect", "save_random_clip")
    tf.logging.set_verbosity_error()
    torch.manual_seed(seed)
    tok = _clip_tokenizer(list(words) + ["a", "photo", "of"], 16)
    v = len(tok)
    text = dict(vocab_size=v, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                num_attention_heads=2, max_position_embeddings=16, bos_token_id=v - 2, eos_token_id=v - 1,
                pad_token_id=v - 1)
    vision = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                  image_size=image_size, patch_size=8)
    model = tf.CLIPModel(tf.CLIPConfig(text_config=text, vision_config=vision, projection_dim=16)).eval()
    ip = tf.CLIPImageProcessor(size={"shortest_edge": image_size},
                               crop_size={"height": image_size, "width": image_size})
    out = Path(folder)
    model.save_pretrained(out)
    tf.CLIPProcessor(image_processor=ip, tokenizer=tok).save_pretrained(out)
    return out
