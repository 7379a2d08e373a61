"""Multi-round self-training of the pillar detector on synthetic frames (one loop).

``fnp train --preset quick`` / ``fnp train --config FILE.json [--set KEY=JSON ...]
[--out DIR] [--resume]`` and ``fnp predict CHECKPOINT --frames SEED ... --out DIR``.

Data: `SimFrameDataset` over ``fnp.sim.make_frame(seed, profile)`` for the seeds
``range(*train_seeds)`` (cached in memory, optionally on disk under
``cache_dir``). Labels of a training frame:

* base classes: GT boxes;
* novel classes (``novel_labels = "seeker"``): round 0 = the seeker's boxes
  (`fnp.seek` on the simulated 2D detections of novel classes, score = 2D
  score), merged with `merge_pseudo_labels` (cross-camera duplicates and
  overlaps with base GT removed); ``"none"`` = base-only detector.

Self-training (docs/reference.md 3.4-3.9): the first ``warmup_epochs`` epochs train on
those labels. Before every later epoch (every ``relabel_every`` epochs) the
current detector runs over all training frames without augmentation; its
novel predictions pass the EMA threshold (per class, ``ema <- m ema + (1-m)
score`` updated on every novel prediction first, keep if ``score >= max(ema,
min_score)``; m = 0.9997, floor 0.1; with ``base_precision`` set, also
``score >= t_B``, see below), are merged with the seeker boxes
(`merge_pseudo_labels`: class-agnostic BEV NMS 0.1, no overlap with base GT or
the ego box) and offered to the `MemoryBank` (its `BankConfig` decides which
sources it keeps). During the epoch, each training frame gets bank objects
pasted by the Remote Propagator (`fnp.simulate.propagate`: geometry simulator,
plus the density simulator when ``density_sim``). Novel positives (seeker,
detector and pasted boxes) carry classification weight ``novel_cls_weight``
(0.5). Then the usual augmentation (x/y flips, rotation, scaling) applies to
points and all boxes alike (pseudo-box centres scaled by s, docs/reference.md 8 item 14).

Base-calibrated threshold (``base_precision``, on in ``fixed``, off in
``reference``): the authors' floor of 0.1 is a TransFusion score; a young
CenterPoint-style detector trained with focal loss is calibrated differently,
and at 0.1 it relabels thousands of background spots as novel objects, which
the next round then learns (measured in benches/train_results.md). No novel GT
exists to pick a better threshold, but base GT does: each round, the current
detector's base-class predictions on the training frames are matched to base
GT (same class, BEV centre within ``calib_match_dist`` m, greedy by score),
and ``t_B`` is the lowest score at which the predictions at or above it reach
precision ``base_precision``. Novel predictions must clear it too (the
paper's "high-confidence pseudo-labelled boxes"). If no threshold reaches
that precision, no detector label is kept that round.

Presets of the method (``preset``): ``fixed`` (default) uses
`BankConfig.fixed`, `PropagatorConfig.fixed`, `SeekerConfig.fixed`, a
persistent EMA; ``reference`` uses the ``reference()`` configs (bank reset
every epoch and fed with detector boxes only, one-sided heading noise,
p_drop 0.5 with replacement, the code's per-class paste cap) and resets the
EMA with the bank.

Loop (nanoGPT style, `train`): AdamW + OneCycleLR (per step), gradient
clipping, AMP on CUDA, evaluation every ``eval_every`` epochs on
``range(*val_seeds)`` (nuScenes AP -> AP_B / AP_N, AR_N, novel recall by
range), checkpoints ``OUT/ckpt.pt`` written atomically (temporary file +
`os.replace`) at every epoch end and every ``ckpt_every_steps`` steps. A
checkpoint holds model, optimiser, scheduler, AMP scaler, the RNG states
(python, the numpy Generator that draws each epoch's data seed, torch CPU and
CUDA), the memory bank (`MemoryBank.save` bytes), the EMA thresholds, the
current pseudo-labels, epoch and step: ``--resume`` continues at the exact
batch where the checkpoint was taken (per-sample randomness is
``default_rng([epoch_seed, frame index])``, the batch order a seeded
DistributedSampler), so with ``deterministic=True`` and the same number of
workers an interrupted run ends with the same weights as an uninterrupted one.
Checkpoints are loaded with ``torch.load(weights_only=False)``: only load
checkpoints you wrote.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the loop initialises
``torch.distributed`` (NCCL on CUDA, gloo on CPU), wraps the model in
DistributedDataParallel, shards the batches with DistributedSampler, shards
relabelling (predictions gathered to every rank so all ranks build identical
labels and banks) and checkpoints / evaluates on rank 0. ``batch_size`` is per
process.

Outputs in ``out_dir``: ``ckpt.pt`` (latest), ``config.json``, ``train.log``,
``metrics.jsonl`` (one JSON object per evaluation).

``fnp predict`` writes, per frame, ``OUT/<seed>.txt`` with one detection per
line in the LiDAR frame, ``name x y z dx dy dz heading score`` (m, rad, z =
box centre; KITTI-like but not KITTI camera coordinates, since sim frames have
no KITTI calib), and ``OUT/<seed>.json`` with the same data.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import logging
import math
import os
import random
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist
from numpy.typing import NDArray
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

import fnp
from fnp.detector import (
    DetectorConfig,
    PillarCenterNet,
    Predictions,
    build_targets,
    collate_points,
    collate_targets,
)
from fnp.eval import SPLITS, DetBoxes, GTBoxes, ar_novel, nuscenes_eval, recall_by_range, split_ap
from fnp.memory import BankConfig, MemoryBank, Source, merge_pseudo_labels
from fnp.seeker import SeekerConfig
from fnp.simulate import DropConfig, PropagatorConfig, propagate

__all__ = [
    "PRESETS",
    "FrameData",
    "Labels",
    "SimFrameDataset",
    "TrainConfig",
    "TrainResult",
    "load_checkpoint",
    "load_frames",
    "train",
]

log = logging.getLogger("fnp.train")


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (JSON: `to_json` / `from_json`).

    Attributes (groups):
        data: profile, train_seeds / val_seeds ``(start, stop)`` seed ranges,
            cache_dir (frame cache on disk, None = memory only), split (a key
            of `fnp.eval.SPLITS`, must match ``detector.novel``).
        method: preset ("fixed" | "reference"), novel_labels ("seeker" |
            "none"), self_train, geometry_sim, density_sim, warmup_epochs,
            relabel_every, ema_momentum, min_score, base_precision (None = the
            authors' rule only; PRESETS["reference"] sets None, ``preset`` alone
            does not), calib_match_dist (m), novel_cls_weight,
            bank_capacity, n_paste (None = the preset's 10).
        augmentation: augment, rot_range (rad, uniform +-), scale_range, flip.
        optimisation: epochs, batch_size (per process), lr (peak), weight_decay,
            div_factor, pct_start, moms (max, base), grad_clip, amp (CUDA only).
        run: seed, deterministic, device ("auto" | "cpu" | "cuda"), num_workers,
            eval_every, ckpt_every_steps (0 = epoch ends only), log_every,
            progress, stop_after_steps (stop after that many optimiser steps
            in this process, as a kill would: for tests).
    """

    profile: Literal["nuscenes", "kitti"] = "nuscenes"
    train_seeds: tuple[int, int] = (0, 64)
    val_seeds: tuple[int, int] = (100_000, 100_032)
    cache_dir: str | None = None
    split: str = "setting1"
    preset: Literal["fixed", "reference"] = "fixed"
    novel_labels: Literal["seeker", "none"] = "seeker"
    self_train: bool = True
    geometry_sim: bool = True
    density_sim: bool = True
    warmup_epochs: int = 3
    relabel_every: int = 1
    ema_momentum: float = 0.9997
    min_score: float = 0.1
    base_precision: float | None = 0.8
    calib_match_dist: float = 1.0
    novel_cls_weight: float = 0.5
    bank_capacity: int = 60
    n_paste: int | None = None
    augment: bool = True
    rot_range: float = math.pi / 4
    scale_range: tuple[float, float] = (0.95, 1.05)
    flip: bool = True
    epochs: int = 20
    batch_size: int = 2
    lr: float = 1e-3
    weight_decay: float = 0.01
    div_factor: float = 10.0
    pct_start: float = 0.4
    moms: tuple[float, float] = (0.95, 0.85)
    grad_clip: float = 35.0
    amp: bool = True
    seed: int = 0
    deterministic: bool = False
    device: str = "auto"
    num_workers: int = 2
    eval_every: int = 1
    ckpt_every_steps: int = 0
    log_every: int = 10
    progress: bool = True
    stop_after_steps: int | None = None
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        for name in ("train_seeds", "val_seeds", "scale_range", "moms"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if isinstance(self.detector, Mapping):
            object.__setattr__(self, "detector", DetectorConfig.from_json(self.detector))
        if self.preset not in ("fixed", "reference"):
            raise ValueError(f"preset must be fixed / reference, got {self.preset!r}")
        if self.novel_labels not in ("seeker", "none"):
            raise ValueError(f"novel_labels must be seeker / none, got {self.novel_labels!r}")
        if self.epochs < 1 or self.batch_size < 1 or self.relabel_every < 1 or self.warmup_epochs < 0:
            raise ValueError("epochs, batch_size, relabel_every must be >= 1 and warmup_epochs >= 0")
        if self.train_seeds[1] <= self.train_seeds[0]:
            raise ValueError(f"train_seeds {self.train_seeds} is empty")
        if self.base_precision is not None and not 0.0 < self.base_precision <= 1.0:
            raise ValueError(f"base_precision must be in (0, 1] or None, got {self.base_precision}")
        if self.split in SPLITS and tuple(SPLITS[self.split][1]) != tuple(self.detector.novel):
            raise ValueError(f"split {self.split} novel classes differ from detector.novel")

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["detector"] = self.detector.to_json()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig keys: {sorted(unknown)}")
        return cls(**dict(d))

    # -- the method's component configs ------------------------------------

    def bank_config(self) -> BankConfig:
        ids = self.detector.novel_ids
        if self.preset == "reference":
            return BankConfig.reference(ids, self.bank_capacity)
        return BankConfig.fixed(ids, self.bank_capacity)

    def propagator_config(self) -> PropagatorConfig:
        pc = PropagatorConfig.reference() if self.preset == "reference" else PropagatorConfig.fixed()
        paste = pc.paste if self.n_paste is None else dataclasses.replace(pc.paste, n_paste=self.n_paste)
        drop = pc.drop if self.density_sim else DropConfig(p_drop=0.0)
        return PropagatorConfig(paste, drop)

    def seeker_config(self) -> SeekerConfig:
        return SeekerConfig.reference() if self.preset == "reference" else SeekerConfig.fixed()


def _quick() -> TrainConfig:
    # Sized for a 2-core CPU (about 6 minutes): 160 frames, 10 epochs (3 warm-up + 7
    # self-training rounds). 48 frames x 8 epochs learnt only cars (benches/train_results.md).
    return TrainConfig(train_seeds=(0, 160), val_seeds=(100_000, 100_024), epochs=10,
                       warmup_epochs=3, lr=2e-3, num_workers=2, log_every=8)


#: Named configurations for ``fnp train --preset``: ``quick`` (CPU-sized,
#: fixed method), ``fixed`` and ``reference`` (the paper's 20-epoch schedule).
PRESETS: dict[str, TrainConfig] = {
    "quick": _quick(),
    "fixed": TrainConfig(),
    "reference": TrainConfig(preset="reference", base_precision=None),
}


# ---------------------------------------------------------------------------
# Frames and labels
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FrameData:
    """One cached frame: points (N, 4) float32, GT boxes (M, 7) / names /
    labels (class index or -1) / num_points, and the seeker's novel boxes
    (S, 7), labels (S,) and 2D scores (S,)."""

    seed: int
    points: NDArray[np.float32]
    gt_boxes: NDArray[np.float64]
    gt_names: tuple[str, ...]
    gt_labels: NDArray[np.int64]
    num_points: NDArray[np.int64]
    seek_boxes: NDArray[np.float64]
    seek_labels: NDArray[np.int64]
    seek_scores: NDArray[np.float64]


def _make_frame_data(seed: int, cfg: TrainConfig) -> FrameData:
    from fnp.sim import make_frame

    fr = make_frame(seed, cfg.profile)
    classes = cfg.detector.classes
    lab = np.array([classes.index(n) if n in classes else -1 for n in fr.names], np.int64)
    det = fr.detections
    novel = set(cfg.detector.novel)
    sel = np.array([n in novel for n in det.labels], bool)
    sb, sl, ss = np.zeros((0, 7)), np.zeros(0, np.int64), np.zeros(0)
    if sel.any():
        names = [n for n, k in zip(det.labels, sel, strict=True) if k]
        r = fnp.seek(fr.points, det.boxes2d[sel], fr.cameras, labels=names, scores=det.scores[sel],
                     cameras=det.cameras[sel], config=cfg.seeker_config())
        v = r.valid
        sb = r.boxes[v].astype(np.float64)
        sl = np.array([classes.index(n) for n, k in zip(r.labels, v, strict=True) if k], np.int64)
        ss = r.scores2d[v].astype(np.float64)
    return FrameData(seed, fr.points, fr.boxes.astype(np.float64), tuple(fr.names), lab,
                     fr.num_points, sb.reshape(-1, 7), sl, ss)


def load_frames(seeds: Sequence[int], cfg: TrainConfig) -> list[FrameData]:
    """Frames of ``seeds`` (from ``cfg.cache_dir`` when cached there)."""
    out = []
    cache = Path(cfg.cache_dir) if cfg.cache_dir else None
    tag = f"{cfg.profile}_{cfg.preset}_{'-'.join(cfg.detector.novel)}"
    for s in seeds:
        path = cache / f"{tag}_{s}.npz" if cache else None
        if path is not None and path.exists():
            z = np.load(path, allow_pickle=False)
            out.append(FrameData(int(s), z["points"], z["gt_boxes"], tuple(str(n) for n in z["gt_names"]),
                                 z["gt_labels"], z["num_points"], z["seek_boxes"], z["seek_labels"],
                                 z["seek_scores"]))
            continue
        fd = _make_frame_data(int(s), cfg)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            arrays = {k: getattr(fd, k) for k in ("points", "gt_boxes", "gt_labels", "num_points",
                                                   "seek_boxes", "seek_labels", "seek_scores")}
            fdh, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            with os.fdopen(fdh, "wb") as f:
                np.savez(f, gt_names=np.array(fd.gt_names, dtype=np.str_), **arrays)
            os.replace(tmp, path)
        out.append(fd)
    return out


@dataclass
class Labels:
    """Current novel pseudo-labels of one training frame (seeker + detector)."""

    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    scores: NDArray[np.float64]
    sources: NDArray[np.int8]

    @classmethod
    def empty(cls) -> Labels:
        return cls(np.zeros((0, 7)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8))


def _base_mask(fd: FrameData, dcfg: DetectorConfig) -> NDArray[np.bool_]:
    return np.isin(fd.gt_labels, np.array(dcfg.base_ids, np.int64))


def _merge(fd: FrameData, dcfg: DetectorConfig, det: Predictions | None) -> Labels:
    base_gt = fd.gt_boxes[_base_mask(fd, dcfg)]
    db = det.boxes if det is not None else np.zeros((0, 7))
    ds = det.scores if det is not None else np.zeros(0)
    dl = det.labels if det is not None else np.zeros(0, np.int64)
    m = merge_pseudo_labels(fd.seek_boxes, fd.seek_scores, fd.seek_labels, db, ds, dl, base_gt)
    return Labels(m.boxes, m.labels, m.scores, m.sources)


def _seed_labels(frames: Sequence[FrameData], cfg: TrainConfig) -> list[Labels]:
    if cfg.novel_labels == "none":
        return [Labels.empty() for _ in frames]
    return [_merge(fd, cfg.detector, None) for fd in frames]


# ---------------------------------------------------------------------------
# Dataset
# ---------------------------------------------------------------------------


def _augment(points: NDArray[Any], boxes: NDArray[np.float64], rng: np.random.Generator,
             cfg: TrainConfig) -> tuple[NDArray[Any], NDArray[np.float64]]:
    pts = points.copy()
    b = boxes.copy()
    if cfg.flip:
        if rng.random() < 0.5:  # about the x axis: y -> -y
            pts[:, 1] *= -1
            b[:, 1] *= -1
            b[:, 6] = -b[:, 6]
        if rng.random() < 0.5:  # about the y axis: x -> -x
            pts[:, 0] *= -1
            b[:, 0] *= -1
            b[:, 6] = np.pi - b[:, 6]
    a = rng.uniform(-cfg.rot_range, cfg.rot_range)
    c, s = math.cos(a), math.sin(a)
    x, y = pts[:, 0].copy(), pts[:, 1].copy()
    pts[:, 0], pts[:, 1] = c * x - s * y, s * x + c * y
    bx, by = b[:, 0].copy(), b[:, 1].copy()
    b[:, 0], b[:, 1] = c * bx - s * by, s * bx + c * by
    b[:, 6] += a
    k = rng.uniform(*cfg.scale_range)
    pts[:, :3] *= k
    b[:, :6] *= k  # centres and sizes by s (not s^2: docs/reference.md 8 item 14)
    b[:, 6] = np.angle(np.exp(1j * b[:, 6]))
    return pts, b


class SimFrameDataset(Dataset[dict[str, Any]]):
    """Training samples: points + targets of frame i, with the current labels,
    the Remote Propagator (when ``simulate``) and augmentation.

    Set ``epoch_seed``, ``labels``, ``bank`` and ``simulate`` before iterating
    (workers are re-forked every epoch, so they see the new values)."""

    def __init__(self, frames: Sequence[FrameData], cfg: TrainConfig) -> None:
        self.frames = list(frames)
        self.cfg = cfg
        self.epoch_seed = 0
        self.labels: list[Labels] = [Labels.empty() for _ in self.frames]
        self.bank: MemoryBank | None = None
        self.simulate = False
        self.prop_cfg = cfg.propagator_config()

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict[str, Any]:
        cfg, dcfg = self.cfg, self.cfg.detector
        fd, lab = self.frames[i], self.labels[i]
        rng = np.random.default_rng([self.epoch_seed, i])
        base = _base_mask(fd, dcfg)
        boxes = [fd.gt_boxes[base]]
        labels = [fd.gt_labels[base]]
        weights = [np.ones(int(base.sum()))]
        boxes.append(lab.boxes)
        labels.append(lab.labels)
        weights.append(np.full(len(lab.labels), cfg.novel_cls_weight))
        points = fd.points
        n_pasted = 0
        if self.simulate and self.bank is not None and len(self.bank):
            det = lab.sources == int(Source.DETECTOR)
            scene = np.concatenate([fd.gt_boxes[base], lab.boxes[det]], axis=0)
            kw: dict[str, Any] = {}
            if cfg.preset == "reference":  # the code's cap: #GT / #known classes per novel class
                kw["class_counts"] = {int(c): int(n) for c, n in zip(*np.unique(lab.labels[det],
                                                                              return_counts=True),
                                                                   strict=True)}
                kw["class_limit"] = base.sum() / max(len(dcfg.base_ids), 1)
            res = propagate(points, scene, self.bank, rng, self.prop_cfg,
                            seeker_boxes=lab.boxes[~det], classes=dcfg.novel_ids, **kw)
            points = res.points
            n_pasted = len(res.labels)
            boxes.append(res.boxes)
            labels.append(res.labels)
            weights.append(np.full(n_pasted, cfg.novel_cls_weight))
        b = np.concatenate(boxes, axis=0).reshape(-1, 7)
        if cfg.augment:
            points, b = _augment(points, b, rng, cfg)
        tg = build_targets(b, np.concatenate(labels), np.concatenate(weights), dcfg)
        return {"points": np.ascontiguousarray(points, dtype=np.float32), "targets": tg,
                "n_pasted": n_pasted}


def _collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    return {"points": collate_points([b["points"] for b in batch]),
            "targets": collate_targets([b["targets"] for b in batch]),
            "batch_size": len(batch), "n_pasted": sum(b["n_pasted"] for b in batch)}


class _ListSampler(Sampler[int]):
    def __init__(self, indices: Sequence[int]) -> None:
        self.indices = list(indices)

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


# ---------------------------------------------------------------------------
# Relabelling, evaluation
# ---------------------------------------------------------------------------


def _predict_frames(model: PillarCenterNet, frames: Sequence[FrameData], idx: Sequence[int],
                    device: torch.device, batch_size: int) -> dict[int, Predictions]:
    out: dict[int, Predictions] = {}
    idx = list(idx)
    for j in range(0, len(idx), batch_size):
        chunk = idx[j : j + batch_size]
        preds = model.predict([frames[i].points for i in chunk], device)
        out.update(zip(chunk, preds, strict=True))
    return out


def _gather_predictions(local: dict[int, Predictions], world: int) -> dict[int, Predictions]:
    if world == 1:
        return local
    parts: list[Any] = [None] * world
    dist.all_gather_object(parts, local)
    merged: dict[int, Predictions] = {}
    for p in parts:
        merged.update(p)
    return merged


@dataclass
class _State:
    """Mutable training state (everything a checkpoint restores besides torch objects)."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    epoch_seed: int = 0
    ema: dict[int, float] = field(default_factory=dict)
    labels: list[Labels] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    relabelled_epoch: int = -1
    seeker_in_bank: bool = False


def base_calibrated_threshold(preds: Sequence[Predictions], frames: Sequence[FrameData],
                              base_ids: Sequence[int], precision: float, match_dist: float) -> float:
    """Lowest score ``t`` at which the base-class predictions scoring ``>= t``
    reach ``precision`` against the base GT of ``frames`` (class-aware, BEV
    centre distance ``<= match_dist`` m, greedy by descending score per frame
    and class); ``inf`` when no ``t`` does (or there is no base prediction)."""
    scores: list[NDArray[np.float64]] = []
    hits: list[NDArray[np.bool_]] = []
    for p, fd in zip(preds, frames, strict=True):
        for c in base_ids:
            sel = np.flatnonzero(p.labels == c)
            if len(sel) == 0:
                continue
            sel = sel[np.argsort(-p.scores[sel], kind="stable")]
            gt = fd.gt_boxes[fd.gt_labels == c, :2]
            tp = np.zeros(len(sel), bool)
            if len(gt):
                d = np.linalg.norm(p.boxes[sel, None, :2] - gt[None], axis=2)  # (P, G)
                free = np.ones(len(gt), bool)
                for j in range(len(sel)):
                    dj = np.where(free, d[j], np.inf)
                    g = int(np.argmin(dj))
                    if dj[g] <= match_dist:
                        free[g] = False
                        tp[j] = True
            scores.append(p.scores[sel].astype(np.float64))
            hits.append(tp)
    if not scores:
        return math.inf
    s = np.concatenate(scores)
    order = np.argsort(-s, kind="stable")
    s, tp = s[order], np.concatenate(hits)[order]
    prec = np.cumsum(tp) / np.arange(1, len(s) + 1)
    last = np.append(s[1:] != s[:-1], True)  # a threshold takes all predictions tied at it
    ok = np.flatnonzero((prec >= precision) & last)
    return float(s[ok[-1]]) if len(ok) else math.inf


def _relabel(model: PillarCenterNet, frames: Sequence[FrameData], state: _State, bank: MemoryBank,
             cfg: TrainConfig, device: torch.device, rank: int, world: int) -> dict[str, Any]:
    """The current detector relabels every training frame (docs/reference.md 3.4, 3.9)."""
    dcfg = cfg.detector
    local = _predict_frames(model, frames, range(rank, len(frames), world), device, cfg.batch_size)
    preds = _gather_predictions(local, world)
    novel = np.array(dcfg.novel_ids, np.int64)
    m = cfg.ema_momentum
    t_base = 0.0
    if cfg.base_precision is not None:
        t_base = base_calibrated_threshold([preds[i] for i in range(len(frames))], frames, dcfg.base_ids,
                                           cfg.base_precision, cfg.calib_match_dist)
    n_pred = n_kept = 0
    for i, fd in enumerate(frames):
        p = preds[i]
        sel = np.flatnonzero(np.isin(p.labels, novel))
        keep = np.zeros(len(sel), bool)
        for j, k in enumerate(sel):  # EMA first, then the test (the authors' order)
            c = int(p.labels[k])
            e = m * state.ema.get(c, cfg.min_score) + (1 - m) * float(p.scores[k])
            state.ema[c] = e
            keep[j] = p.scores[k] >= max(e, cfg.min_score, t_base)
        kept = sel[keep]
        n_pred += len(sel)
        n_kept += len(kept)
        det = Predictions(p.boxes[kept], p.scores[kept], p.labels[kept])
        lab = _merge(fd, dcfg, det)
        state.labels[i] = lab
        # Seeker boxes do not change between rounds: offer them once per bank lifetime
        # (the bank config decides whether it keeps them); detector boxes every round.
        offer = (lab.sources == int(Source.DETECTOR)) | (not state.seeker_in_bank)
        bank.admit(fd.points, lab.boxes[offer], lab.labels[offer], lab.scores[offer],
                   lab.sources[offer], frame_id=fd.seed)
    state.seeker_in_bank = True
    sizes = {dcfg.classes[c]: len(q) for c, q in bank.queues().items()}
    return {"novel_predictions": n_pred, "novel_kept": n_kept,
            "ema": {dcfg.classes[c]: round(v, 5) for c, v in state.ema.items()},
            "base_threshold": None if cfg.base_precision is None else round(t_base, 5),
            "effective_threshold": {dcfg.classes[c]: round(max(v, cfg.min_score, t_base), 5)
                                    for c, v in state.ema.items()},
            "n_detector_labels": int(sum((lab.sources == int(Source.DETECTOR)).sum()
                                         for lab in state.labels)),
            "n_seeker_labels": int(sum((lab.sources == int(Source.SEEKER)).sum()
                                       for lab in state.labels)),
            "bank": sizes}


def evaluate(model: PillarCenterNet, frames: Sequence[FrameData], cfg: TrainConfig,
             device: torch.device) -> dict[str, Any]:
    """AP_B / AP_N (nuScenes centre-distance AP), AR_N and novel recall by range."""
    dcfg = cfg.detector
    preds = _predict_frames(model, frames, range(len(frames)), device, cfg.batch_size)
    gts = [GTBoxes(fd.gt_names, fd.gt_boxes, fd.num_points) for fd in frames]
    dets = [DetBoxes(preds[i].names(dcfg.classes), preds[i].boxes, preds[i].scores)
            for i in range(len(frames))]
    split: Any = cfg.split if cfg.split in SPLITS else (dcfg.base, dcfg.novel)
    res = nuscenes_eval(gts, dets, classes=dcfg.classes)
    sp = split_ap(res, split)
    ar = ar_novel(gts, dets, split)
    rr = recall_by_range(gts, dets, dcfg.novel, iou_threshold=0.5)
    return {"AP_B": sp.ap_b, "AP_N": sp.ap_n, "mAP": sp.mean_ap, "AR_N": ar.ar_n,
            "AR_N_at": [float(x) for x in ar.recall],
            "novel_recall_by_range": {"edges": list(rr.edges), "recall": [float(x) for x in rr.recall],
                                      "num_gt": [int(x) for x in rr.num_gt]},
            "per_class_ap": sp.per_class}


# ---------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------


def _bank_bytes(bank: MemoryBank) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bank.npz"
        bank.save(p)
        return p.read_bytes()


def _bank_from_bytes(data: bytes) -> MemoryBank:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bank.npz"
        p.write_bytes(data)
        return MemoryBank.load(p)


def _atomic_torch_save(obj: Any, path: Path) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    fdh, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fdh, "wb") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by `train` (trusted files only: pickle)."""
    ck: dict[str, Any] = torch.load(path, map_location=map_location, weights_only=False)
    return ck


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> PillarCenterNet:
    """The detector of a checkpoint, in eval mode."""
    ck = load_checkpoint(path, device)
    cfg = TrainConfig.from_json(ck["config"])
    model = PillarCenterNet(cfg.detector).to(device)
    model.load_state_dict(ck["model"])
    return model.eval()


# ---------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What `train` returns: the (unwrapped) model, the final metrics (rank 0;
    None elsewhere or when eval was skipped), the history and whether it stopped early."""

    model: PillarCenterNet
    metrics: dict[str, Any] | None
    history: list[dict[str, Any]]
    stopped: bool
    out_dir: Path


def _setup_logging(out: Path, rank: int) -> None:
    if rank != 0:
        log.setLevel(logging.WARNING)
        return
    log.setLevel(logging.INFO)
    if not any(getattr(h, "_fnp", False) for h in log.handlers):
        for h in (logging.StreamHandler(sys.stderr), logging.FileHandler(out / "train.log")):
            h.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
            setattr(h, "_fnp", True)  # noqa: B010
            log.addHandler(h)


def _progress(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, leave=False, file=sys.stderr, dynamic_ncols=True)


def train(cfg: TrainConfig, out_dir: str | os.PathLike[str], resume: bool = False) -> TrainResult:
    """Run (or resume) a training run; see the module docstring."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # -- distributed ----------------------------------------------------------
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    want_cuda = cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())
    device = torch.device(f"cuda:{local_rank}" if want_cuda else "cpu")
    if want_cuda:
        torch.cuda.set_device(device)
    ddp = world > 1
    if ddp and not dist.is_initialized():
        dist.init_process_group("nccl" if want_cuda else "gloo")
    _setup_logging(out, rank)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        if want_cuda:
            torch.backends.cudnn.benchmark = False
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)  # draws each epoch's data seed
    if rank == 0:
        (out / "config.json").write_text(json.dumps(cfg.to_json(), indent=1))

    # -- data -----------------------------------------------------------------
    t0 = time.time()
    frames = load_frames(range(*cfg.train_seeds), cfg)
    val = load_frames(range(*cfg.val_seeds), cfg) if rank == 0 and cfg.eval_every > 0 else []
    log.info("frames: %d train, %d val in %.1f s (world %d, device %s)", len(frames), len(val),
             time.time() - t0, world, device)
    ds = SimFrameDataset(frames, cfg)
    sampler: DistributedSampler[int] = DistributedSampler(
        ds, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed, drop_last=True)
    steps_per_epoch = len(sampler) // cfg.batch_size
    if steps_per_epoch < 1:
        raise ValueError("fewer frames per process than batch_size")

    # -- model, optimiser -----------------------------------------------------
    model = PillarCenterNet(cfg.detector).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                            betas=(cfg.moms[0], 0.999))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch + 1, pct_start=cfg.pct_start,
        div_factor=cfg.div_factor, max_momentum=cfg.moms[0], base_momentum=cfg.moms[1])
    use_amp = cfg.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    bank = MemoryBank(cfg.bank_config())
    state = _State(labels=_seed_labels(frames, cfg))

    ckpt_path = out / "ckpt.pt"
    if resume and ckpt_path.exists():
        ck = load_checkpoint(ckpt_path, device)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        scaler.load_state_dict(ck["scaler"])
        bank = _bank_from_bytes(ck["bank"])
        s = ck["state"]
        state = _State(s["epoch"], s["step_in_epoch"], s["global_step"], s["epoch_seed"],
                       {int(k): float(v) for k, v in s["ema"].items()},
                       [Labels(**lab) for lab in s["labels"]], s["history"], s["relabelled_epoch"],
                       s["seeker_in_bank"])
        random.setstate(ck["rng"]["python"])
        rng.bit_generator.state = ck["rng"]["numpy"]
        torch.set_rng_state(ck["rng"]["torch"].cpu())
        if want_cuda and ck["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state(ck["rng"]["cuda"].cpu())
        log.info("resumed from %s: epoch %d step %d", ckpt_path, state.epoch, state.step_in_epoch)
    elif resume:
        log.info("no checkpoint at %s: starting fresh", ckpt_path)
    ds.labels = state.labels
    net: torch.nn.Module = model
    if ddp:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[local_rank] if want_cuda else None)

    def save() -> None:
        if rank != 0:
            return
        ck = {
            "model": model.state_dict(), "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(), "scaler": scaler.state_dict(),
            "bank": _bank_bytes(bank), "config": cfg.to_json(),
            "state": {**{k: v for k, v in dataclasses.asdict(state).items() if k != "labels"},
                      "labels": [dataclasses.asdict(lab) for lab in state.labels]},
            "rng": {"python": random.getstate(), "numpy": rng.bit_generator.state,
                    "torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state(device) if want_cuda else None},
        }
        _atomic_torch_save(ck, ckpt_path)

    def sync_buffers() -> None:  # BN statistics from rank 0 before inference
        if ddp:
            for b in model.buffers():
                dist.broadcast(b, 0)

    stopped = False
    metrics: dict[str, Any] | None = None
    steps_here = 0
    while state.epoch < cfg.epochs:
        epoch = state.epoch
        fresh_epoch = state.step_in_epoch == 0
        # -- start of epoch: bank lifetime, relabelling, data seed -----------
        self_training = cfg.self_train and cfg.novel_labels != "none" and epoch >= cfg.warmup_epochs
        if fresh_epoch and state.relabelled_epoch < epoch:
            if self_training and (epoch - cfg.warmup_epochs) % cfg.relabel_every == 0:
                bank.on_epoch_start()
                if bank.config.reset_each_epoch:
                    state.ema.clear()
                    state.seeker_in_bank = False
                sync_buffers()
                t = time.time()
                info = _relabel(model, frames, state, bank, cfg, device, rank, world)
                log.info("epoch %d relabel (%.1f s): %s", epoch, time.time() - t, json.dumps(info))
            state.relabelled_epoch = epoch
            state.epoch_seed = int(rng.integers(2**63 - 1))
        ds.epoch_seed = state.epoch_seed
        ds.labels = state.labels
        ds.bank = bank
        ds.simulate = self_training and cfg.geometry_sim
        sampler.set_epoch(epoch)
        order = list(sampler)[state.step_in_epoch * cfg.batch_size : steps_per_epoch * cfg.batch_size]
        loader = DataLoader(ds, batch_size=cfg.batch_size, sampler=_ListSampler(order),
                            num_workers=cfg.num_workers, collate_fn=_collate, drop_last=True,
                            pin_memory=want_cuda)
        net.train()
        bar = _progress(steps_per_epoch, cfg.progress and rank == 0, f"epoch {epoch}")
        if bar is not None:
            bar.update(state.step_in_epoch)
        t_ep, seen, loss_sum, n_pasted = time.time(), 0, 0.0, 0
        for batch in loader:
            pts = batch["points"].to(device, non_blocking=True)
            tg = {k: v.to(device, non_blocking=True) for k, v in batch["targets"].items()}
            with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
                outp = net(pts, batch["batch_size"])
            loss, parts = model.loss(outp, tg)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(opt)
            gnorm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
            scaler.step(opt)
            scaler.update()
            sched.step()
            state.step_in_epoch += 1
            state.global_step += 1
            steps_here += 1
            seen += 1
            loss_sum += parts["loss"]
            n_pasted += batch["n_pasted"]
            if bar is not None:
                bar.set_postfix(loss=f"{parts['loss']:.3f}", lr=f"{sched.get_last_lr()[0]:.2e}")
                bar.update(1)
            if cfg.log_every and state.global_step % cfg.log_every == 0:
                log.info("epoch %d step %d/%d loss %.4f (hm %.4f l1 %.4f) gnorm %.2f lr %.2e",
                         epoch, state.step_in_epoch, steps_per_epoch, parts["loss"], parts["hm"],
                         parts["l1"], gnorm, sched.get_last_lr()[0])
            if cfg.ckpt_every_steps and state.step_in_epoch % cfg.ckpt_every_steps == 0 \
                    and state.step_in_epoch < steps_per_epoch:
                save()
            if cfg.stop_after_steps is not None and steps_here >= cfg.stop_after_steps:
                stopped = True
                break
        if bar is not None:
            bar.close()
        if stopped:
            log.info("stopped after %d steps (stop_after_steps)", steps_here)
            break
        # -- end of epoch: evaluate, checkpoint ------------------------------
        rec: dict[str, Any] = {"epoch": epoch, "train_loss": loss_sum / max(seen, 1),
                               "pasted": n_pasted, "epoch_s": round(time.time() - t_ep, 2)}
        if rank == 0 and cfg.eval_every and ((epoch + 1) % cfg.eval_every == 0 or epoch + 1 == cfg.epochs):
            t = time.time()
            metrics = evaluate(model, val, cfg, device)  # rank 0's own BN statistics
            rec.update(metrics)
            rec["eval_s"] = round(time.time() - t, 2)
            log.info("epoch %d: loss %.4f AP_B %.4f AP_N %.4f AR_N %.4f (%.1f s)", epoch,
                     rec["train_loss"], metrics["AP_B"], metrics["AP_N"], metrics["AR_N"],
                     rec["epoch_s"])
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(rec) + "\n")
        else:
            log.info("epoch %d: loss %.4f (%.1f s)", epoch, rec["train_loss"], rec["epoch_s"])
        state.history.append(rec)
        state.epoch += 1
        state.step_in_epoch = 0
        save()
        if ddp:
            dist.barrier()
    if ddp:
        dist.barrier()
    return TrainResult(model, metrics, state.history, stopped, out)


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep:
            raise ValueError(f"--set expects KEY=JSON, got {it!r}")
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        if k.startswith("detector."):
            out.setdefault("detector", {})[k.split(".", 1)[1]] = val
        else:
            out[k] = val
    return out


def config_from_args(config: str | None, preset: str | None, sets: Sequence[str]) -> TrainConfig:
    """``--config FILE.json`` or ``--preset NAME``, then ``--set KEY=JSON`` overrides."""
    if (config is None) == (preset is None):
        raise ValueError("give exactly one of --config and --preset")
    base = json.loads(Path(config).read_text()) if config else PRESETS[str(preset)].to_json()
    over = _parse_set(sets)
    det = dict(base.get("detector", {}))
    det.update(over.pop("detector", {}))
    base.update(over)
    base["detector"] = det
    return TrainConfig.from_json(base)


def run_train_command(args: argparse.Namespace) -> int:
    """`fnp train` (arguments: fnp.commands.train, fnp.commands.predict)."""
    cfg = config_from_args(args.config, args.preset, args.set)
    res = train(cfg, args.out, resume=args.resume)
    if int(os.environ.get("RANK", "0")) == 0:
        m = res.metrics or {}
        print(json.dumps({k: m.get(k) for k in ("AP_B", "AP_N", "mAP", "AR_N")} | {"out": str(res.out_dir)}))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


def run_predict_command(args: argparse.Namespace) -> int:
    """`fnp predict` (arguments: fnp.commands.train, fnp.commands.predict)."""
    from fnp.commands.predict import seeds as _seeds
    from fnp.sim import make_frame

    ck = load_checkpoint(args.checkpoint, args.device)
    cfg = TrainConfig.from_json(ck["config"])
    model = PillarCenterNet(cfg.detector).to(args.device)
    model.load_state_dict(ck["model"])
    model.eval()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    classes = cfg.detector.classes
    n = 0
    for s in _seeds(args.frames):
        fr = make_frame(s, args.profile or cfg.profile)
        p = model.predict([fr.points], args.device)[0]
        keep = np.ones(len(p), bool) if args.score_threshold is None else p.scores >= args.score_threshold
        names = [classes[i] for i in p.labels[keep]]
        lines = [f"{nm} " + " ".join(f"{v:.4f}" for v in b) + f" {sc:.4f}"
                 for nm, b, sc in zip(names, p.boxes[keep], p.scores[keep], strict=True)]
        (out / f"{s}.txt").write_text("".join(ln + "\n" for ln in lines))
        (out / f"{s}.json").write_text(json.dumps({
            "seed": s, "box_layout": "x y z dx dy dz heading (LiDAR frame, m, rad, z centre)",
            "boxes": p.boxes[keep].tolist(), "labels": names, "scores": p.scores[keep].tolist()}))
        n += int(keep.sum())
    print(json.dumps({"frames": len(_seeds(args.frames)), "detections": n, "out": str(out)}))
    return 0
