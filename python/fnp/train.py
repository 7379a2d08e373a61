"""Multi-round self-training of the pillar detector on a frame source (one loop).

``train(cfg, out_dir, source)`` trains `fnp.detector.PillarCenterNet` on the
frames of a `fnp.frames.FrameSource` (a KITTI folder, nuScenes infos, or the
synthetic generator; ``fnp train`` builds it from ``--data``). Labels of a
training frame:

* base classes: the dataset's GT boxes;
* novel classes (``novel_labels = "seeker"``): round 0 = the source's
  pseudo-labels (``fnp seek`` result files, or the seeker run on the fly),
  merged with `fnp.selftrain.merge_pseudo_labels` (cross-camera duplicates and overlaps with
  base GT removed); ``"none"`` = base-only detector.

Self-training (docs/reference.md 3.4-3.9, `fnp.selftrain`): the first
``warmup_epochs`` epochs train on those labels. Before every later epoch (every
``relabel_every`` epochs) the current detector runs over all training frames
without augmentation and `fnp.selftrain.relabel_round` turns its novel
predictions into the next labels (EMA threshold, optionally the base-calibrated
threshold ``base_precision``, merge with the seeker boxes, memory bank). During
the epoch, each training frame gets, in this order (the authors' augmentor
order): GT sampling of base classes (``gt_sampling``, `fnp.augment`), bank
objects pasted by the Remote Propagator (`fnp.simulate.propagate`: geometry
simulator, plus the density simulator when ``density_sim``), then global
augmentation (flip, rotation, scaling, translation) of points and all boxes.
Novel positives carry classification weight ``novel_cls_weight`` (0.5).

Base-calibrated threshold (``base_precision``, on in ``fixed``, off in
``reference``): the authors' floor of 0.1 is a TransFusion score; this
focal-loss head is calibrated differently, and at 0.1 it relabels thousands of
background spots as novel objects (benches/train_results.md). Each round, the
lowest score at which the detector's base-class predictions on the training
frames reach ``base_precision`` against base GT is also required of novel
predictions.

Presets (``preset``): ``fixed`` (default) uses `BankConfig.fixed`,
`PropagatorConfig.fixed`, `SeekerConfig.fixed` and a persistent EMA;
``reference`` uses the ``reference()`` configs and resets the EMA with the bank.
`PRESETS` holds named `TrainConfig` s for ``fnp train --preset``.

Loop (`train`, nanoGPT style): AdamW + OneCycleLR (per step), gradient
clipping, AMP on CUDA, evaluation every ``eval_every`` epochs on the
validation source, checkpoints ``OUT/ckpt.pt`` (`fnp.checkpoint`: data only,
written atomically) at every epoch end and every ``ckpt_every_steps`` steps.
``resume=True`` continues at the exact batch where the checkpoint was taken
(per-sample randomness is ``default_rng([epoch_seed, frame index])``, the batch
order a seeded DistributedSampler), so with ``deterministic=True`` an
interrupted run ends with the same weights as an uninterrupted one. A resume
with a different config is refused (the differing keys are listed) unless
``force``; a run cannot be extended (its one-cycle schedule spans ``epochs``):
start a new run from its weights with ``init``.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the loop initialises
``torch.distributed`` (NCCL on CUDA, gloo on CPU), wraps the model in
DistributedDataParallel, shards the batches with DistributedSampler, shards
relabelling (predictions gathered to every rank so all ranks build identical
labels and banks) and checkpoints / evaluates on rank 0. ``batch_size`` is per
process.

Outputs in ``out_dir``: ``ckpt.pt`` (latest), ``config.json``, ``train.log``,
``metrics.jsonl`` (one strict-JSON object per finished epoch: ``epoch``,
``train_loss``, ``pasted``, ``epoch_s``, the evaluation's metrics when it ran, and
``relabel``, the round's record, when the epoch self-trained; NaN and inf written as
null). A folder that holds a run (any of these files) is refused unless ``resume``
(continue it) or ``force`` (start over: its files are removed first).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import re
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

from fnp import selftrain
from fnp.augment import GlobalAugment, GTDatabase, counts_for, global_augment
from fnp.boxset import BoxSet, Source
from fnp.checkpoint import load_checkpoint, resolve_device, save_checkpoint
from fnp.config import check_range, dataclass_from_json, require_finite_fields
from fnp.detector import (
    DetectorConfig,
    PillarCenterNet,
    build_targets,
    collate_points,
    collate_targets,
)
from fnp.eval import (
    NUSC_CLASSES,
    SPLITS,
    DetBoxes,
    GTBoxes,
    ar_novel,
    nuscenes_eval,
    recall_by_range,
    split_ap,
)
from fnp.frames import FrameLabels, FrameSource, KittiSource, NuScenesSource, SimSource
from fnp.io import atomic_write_text, json_safe
from fnp.memory import BankConfig, MemoryBank
from fnp.seeker import SeekerConfig
from fnp.selftrain import RelabelConfig, RoundFrame, SelfTrainState, seed_labels
from fnp.simulate import DropConfig, PropagatorConfig, propagate

__all__ = [
    "PRESETS",
    "NonFiniteLoss",
    "RESUME_FREE_KEYS",
    "TrainConfig",
    "TrainDataset",
    "TrainResult",
    "TrainState",
    "checkpoint_dict",
    "collate_batch",
    "evaluate",
    "load_checkpoint",
    "load_model",
    "make_source",
    "evaluate_predictions",
    "predict_source",
    "restore_checkpoint",
    "round_frames",
    "train",
]

log = logging.getLogger("fnp.train")


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------


#: (field, lo, lo open, hi, hi open): the range of each numeric TrainConfig field
#: (None = unbounded; NaN / inf are refused before, by `require_finite_fields`).
_TRAIN_RANGES: tuple[tuple[str, float | None, bool, float | None, bool], ...] = (
    ("lr", 0.0, True, None, False),
    ("weight_decay", 0.0, False, None, False),
    ("div_factor", 0.0, True, None, False),
    ("pct_start", 0.0, True, 1.0, True),
    ("moms", 0.0, False, 1.0, False),
    ("grad_clip", 0.0, True, None, False),
    ("ema_momentum", 0.0, False, 1.0, True),
    ("calib_match_dist", 0.0, False, None, False),
    ("novel_cls_weight", 0.0, False, None, False),
    ("bank_capacity", 1, False, None, False),
    ("n_paste", 0, False, None, False),
    ("rot_range", 0.0, False, None, False),
    ("scale_range", 0.0, True, None, False),
    ("translate_std", 0.0, False, None, False),
    ("num_workers", 0, False, None, False),
    ("eval_every", 0, False, None, False),
    ("ckpt_every_steps", 0, False, None, False),
    ("log_every", 0, False, None, False),
    ("stop_after_steps", 0, False, None, False),
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (JSON: `to_json` / `from_json`).

    Attributes (groups):
        data: data (None = synthetic frames; ``"kitti:DIR"`` / ``"nuscenes:INFO"``),
            data_split (KITTI ``ImageSets`` name, None = every labelled frame; for a
            nuScenes devkit dataroot its devkit split),
            data_frames (KITTI frame ids instead of a split), data_scenes / data_version
            (a nuScenes devkit dataroot's scene names and version folder; None = every
            scene, the single ``v1.0-*`` folder),
            val_split (KITTI split evaluated in the loop; None = no evaluation on
            real data), pseudo_labels (folder of ``fnp seek`` output; None = run
            the seeker on the fly), sweeps (nuScenes sweeps per keyframe), skip_missing
            (absent nuScenes sweep files are skipped, counted and said at the start,
            instead of stopping the run at the first);
            synthetic: profile, train_seeds / val_seeds ``(start, stop)`` seed
            ranges, cache_dir (frame cache on disk); split (a key of
            `fnp.eval.SPLITS`, must match ``detector.novel``, or "custom").
        method: preset ("fixed" | "reference"), novel_labels ("seeker" |
            "none"), self_train, geometry_sim, density_sim, warmup_epochs,
            relabel_every, ema_momentum, min_score, base_precision (None = the
            authors' rule only), calib_match_dist (m), novel_cls_weight,
            bank_capacity, n_paste (None = the preset's 10).
        augmentation: augment (all of it), gt_sampling (base-class GT
            sampling), gt_sample_count (objects per base class a frame is topped
            up to), gt_min_points, flip / flip_axes, rot_range (rad, uniform +-),
            scale_range, translate_std (m, 0 = off).
        optimisation: epochs, batch_size (per process), lr (peak), weight_decay,
            div_factor, pct_start, moms (max, base), grad_clip, amp (CUDA only).
        run: seed, deterministic, device ("auto" | "cpu" | "cuda"), num_workers,
            eval_every, ckpt_every_steps (0 = epoch ends only), log_every,
            progress, stop_after_steps (stop after that many optimiser steps
            in this process, as a kill would: for tests).
    """

    data: str | None = None
    data_split: str | None = None
    data_frames: tuple[str, ...] | None = None
    data_scenes: tuple[str, ...] | None = None
    data_version: str | None = None
    val_split: str | None = None
    pseudo_labels: str | None = None
    sweeps: int = 0
    skip_missing: bool = False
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
    gt_sampling: bool = False
    gt_sample_count: int = 15
    gt_min_points: int = 5
    rot_range: float = math.pi / 4
    scale_range: tuple[float, float] = (0.95, 1.05)
    flip: bool = True
    flip_axes: tuple[str, ...] = ("x", "y")
    translate_std: float = 0.0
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
        for name in ("train_seeds", "val_seeds", "scale_range", "moms", "flip_axes"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.data_frames is not None:
            object.__setattr__(self, "data_frames", tuple(str(f) for f in self.data_frames))
        if self.data_scenes is not None:
            object.__setattr__(self, "data_scenes", tuple(str(f) for f in self.data_scenes))
        if isinstance(self.detector, Mapping):
            object.__setattr__(self, "detector", DetectorConfig.from_json(self.detector))
        require_finite_fields(self)
        if self.preset not in ("fixed", "reference"):
            raise ValueError(f"preset must be fixed / reference, got {self.preset!r}")
        if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device):
            raise ValueError(f"TrainConfig.device: expected auto, cpu, cuda or cuda:N, got {self.device!r}")
        for name, lo, lo_open, hi, hi_open in _TRAIN_RANGES:
            check_range(self, name, lo, hi, lo_open=lo_open, hi_open=hi_open)
        if self.scale_range[0] > self.scale_range[1]:
            raise ValueError(f"TrainConfig.scale_range: expected (lo, hi) with lo <= hi, "
                             f"got {self.scale_range}")
        if self.novel_labels not in ("seeker", "none"):
            raise ValueError(f"novel_labels must be seeker / none, got {self.novel_labels!r}")
        if self.epochs < 1 or self.batch_size < 1 or self.relabel_every < 1 or self.warmup_epochs < 0:
            raise ValueError("epochs, batch_size, relabel_every must be >= 1 and warmup_epochs >= 0")
        if self.data is None and self.train_seeds[1] <= self.train_seeds[0]:
            raise ValueError(f"train_seeds {self.train_seeds} is empty")
        if self.data is not None and self.data.partition(":")[0] not in ("kitti", "nuscenes"):
            raise ValueError(f"data: expected kitti:DIR or nuscenes:INFO_FILE, got {self.data!r}")
        if self.base_precision is not None and not 0.0 < self.base_precision <= 1.0:
            raise ValueError(f"base_precision must be in (0, 1] or None, got {self.base_precision}")
        if not math.isfinite(self.min_score):
            raise ValueError(f"min_score must be finite, got {self.min_score}")
        if self.gt_sample_count < 0 or self.gt_min_points < 1 or self.sweeps < 0:
            raise ValueError("gt_sample_count and sweeps must be >= 0, gt_min_points >= 1")
        if self.split in SPLITS and tuple(SPLITS[self.split][1]) != tuple(self.detector.novel):
            raise ValueError(f"split {self.split} novel classes differ from detector.novel "
                             f"({self.detector.novel}); set split=custom for other classes")
        self.global_augment()  # validates the augmentation fields

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["detector"] = self.detector.to_json()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TrainConfig:
        """From `to_json`'s dict; unknown keys and wrongly typed values are errors naming
        the key (`fnp.config.dataclass_from_json`)."""
        return dataclass_from_json(cls, d)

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

    def relabel_config(self) -> RelabelConfig:
        d = self.detector
        return RelabelConfig(d.novel_ids, d.base_ids, self.ema_momentum, self.min_score,
                             self.base_precision, self.calib_match_dist)

    def global_augment(self) -> GlobalAugment:
        return GlobalAugment(self.flip_axes if self.flip else (), self.rot_range, self.scale_range,
                             self.translate_std)


#: Keys a resumed run may change without ``--force``: they do not change what
#: the run computes (logging, progress, workers, where the cache lives, when it
#: stops or checkpoints, evaluation frequency, device).
RESUME_FREE_KEYS = frozenset({"stop_after_steps", "progress", "log_every", "num_workers", "device",
                              "cache_dir", "ckpt_every_steps", "eval_every"})


def _quick() -> TrainConfig:
    # Sized for a 2-core CPU (about 6 minutes): 160 frames, 10 epochs (3 warm-up + 7
    # self-training rounds). 48 frames x 8 epochs learnt only cars (benches/train_results.md).
    return TrainConfig(train_seeds=(0, 160), val_seeds=(100_000, 100_024), epochs=10,
                       warmup_epochs=3, lr=2e-3, num_workers=2, log_every=8)


def _smoke() -> TrainConfig:
    # About a minute on a 2-core CPU for a handful of real KITTI frames: a small
    # network, 6 epochs (2 warm-up), GT sampling and the authors' global augmentation
    # (KITTI flips only y -> -y: the x -> -x flip would put the scene behind the camera).
    det = DetectorConfig(classes=("Car", "Pedestrian", "Cyclist"), novel=("Pedestrian", "Cyclist"),
                         point_cloud_range=(0.0, -39.68, -3.0, 69.12, 39.68, 1.0),
                         voxel_size=(0.32, 0.32), intensity_scale=1.0, pfn_channels=16,
                         backbone_channels=(16, 32, 64), backbone_layers=(1, 1, 1),
                         neck_channels=32, head_channels=16)
    return TrainConfig(split="custom", epochs=6, warmup_epochs=2, batch_size=2, lr=3e-3,
                       num_workers=2, eval_every=0, log_every=5, gt_sampling=True,
                       flip_axes=("x",), translate_std=0.2, detector=det)


#: Named configurations for ``fnp train --preset``: ``smoke`` (a minute on a CPU,
#: KITTI classes and range), ``quick`` (CPU-sized synthetic benchmark, fixed
#: method), ``fixed`` and ``reference`` (the paper's 20-epoch schedule).
PRESETS: dict[str, TrainConfig] = {
    "smoke": _smoke(),
    "quick": _quick(),
    "fixed": TrainConfig(),
    "reference": TrainConfig(preset="reference", base_precision=None),
}


# ---------------------------------------------------------------------------
# Frames and labels
# ---------------------------------------------------------------------------


def make_source(cfg: TrainConfig, which: Literal["train", "val"] = "train") -> FrameSource | None:
    """The frame source of ``cfg`` (None for ``val`` when there is no validation data)."""
    novel = cfg.detector.novel
    if cfg.data is None:
        seeds = cfg.train_seeds if which == "train" else cfg.val_seeds
        if which == "val" and seeds[1] <= seeds[0]:
            return None
        return SimSource(range(*seeds), cfg.profile, novel, cfg.preset, cache_dir=cfg.cache_dir)
    kind, _, path = cfg.data.partition(":")
    if which == "val" and cfg.val_split is None:
        return None
    pseudo: Any = "none" if cfg.novel_labels == "none" else ("files" if cfg.pseudo_labels else "seeker")
    if kind == "kitti":
        split = cfg.data_split if which == "train" else cfg.val_split
        frames = cfg.data_frames if which == "train" else None
        return KittiSource(path, split=split, frames=frames, novel=novel,
                           pseudo=pseudo if which == "train" else "none", pseudo_dir=cfg.pseudo_labels,
                           seeker_config=cfg.seeker_config())
    if which == "val":
        raise ValueError("val_split applies to kitti data only; evaluate nuScenes with fnp predict")
    # data_split: the devkit split of a nuScenes dataroot (fnp.data.devkit.read_samples)
    return NuScenesSource(path, novel=novel, pseudo=pseudo, pseudo_dir=cfg.pseudo_labels,
                          seeker_config=cfg.seeker_config(), sweeps=cfg.sweeps, split=cfg.data_split,
                          scenes=cfg.data_scenes, version=cfg.data_version, skip_missing=cfg.skip_missing)


def round_frame(lab: FrameLabels, dcfg: DetectorConfig) -> RoundFrame:
    """A frame's base-class GT and seeker boxes in the detector's class indices
    (`fnp.selftrain.round_frame`)."""
    return selftrain.round_frame(lab.frame_id, lab.gt, lab.pseudo, dcfg.classes, dcfg.novel_ids,
                                 dcfg.base_ids)


def round_frames(source: FrameSource, dcfg: DetectorConfig) -> list[RoundFrame]:
    """`round_frame` of every frame of ``source`` (reads labels only, no points)."""
    return [round_frame(source.labels(i), dcfg) for i in range(len(source))]


def build_gt_database(source: FrameSource, rounds: Sequence[RoundFrame], min_points: int) -> GTDatabase:
    """The base-class GT objects of the training frames (one pass over the points)."""
    def frame(i: int) -> tuple[str, NDArray[np.float32], NDArray[np.float64], NDArray[np.int64]]:
        r = rounds[i]
        return r.frame_id, source.frame(i).points, r.base.boxes, r.base.labels

    return GTDatabase.build(len(source), frame, min_points)


# ---------------------------------------------------------------------------
# Dataset
# ---------------------------------------------------------------------------


class TrainDataset(Dataset[dict[str, Any]]):
    """Training samples: points + targets of frame i (read from the source in the
    worker), with the current labels, GT sampling, the Remote Propagator (when
    ``simulate``) and global augmentation.

    Set ``epoch_seed``, ``labels``, ``bank`` and ``simulate`` before iterating
    (workers are re-forked every epoch, so they see the new values)."""

    def __init__(self, source: FrameSource, rounds: Sequence[RoundFrame], cfg: TrainConfig,
                 gt_db: GTDatabase | None = None) -> None:
        self.source = source
        self.rounds = list(rounds)
        self.cfg = cfg
        self.gt_db = gt_db
        self.epoch_seed = 0
        self.labels: list[BoxSet] = [BoxSet.empty(cfg.detector.classes) for _ in self.rounds]
        self.bank: MemoryBank | None = None
        self.simulate = False
        self.prop_cfg = cfg.propagator_config()
        self.aug = cfg.global_augment()
        self.gt_counts = counts_for(cfg.detector.base_ids, cfg.gt_sample_count)

    def __len__(self) -> int:
        return len(self.rounds)

    def __getitem__(self, i: int) -> dict[str, Any]:
        cfg, dcfg = self.cfg, self.cfg.detector
        rf, lab = self.rounds[i], self.labels[i]
        points = self.source.frame(i).points
        rng = np.random.default_rng([self.epoch_seed, i])
        base_b, base_l = rf.base.boxes, rf.base.labels
        # GT sampling first (the authors' augmentor order): base objects from other
        # frames, colliding with nothing the frame already has, labels included.
        if self.gt_db is not None and cfg.augment:
            points, sb, sl = self.gt_db.sample(points, np.concatenate([base_b, lab.boxes]),
                                               np.concatenate([base_l, lab.labels]), self.gt_counts, rng)
            base_b, base_l = np.concatenate([base_b, sb]), np.concatenate([base_l, sl])
        boxes = [base_b, lab.boxes]
        labels = [base_l, lab.labels]
        weights = [np.ones(len(base_l)), np.full(len(lab.labels), cfg.novel_cls_weight)]
        n_pasted = 0
        if self.simulate and self.bank is not None and len(self.bank):
            det = lab.source == int(Source.DETECTOR)
            scene = np.concatenate([base_b, lab.boxes[det]], axis=0)
            kw: dict[str, Any] = {}
            if cfg.preset == "reference":  # the code's cap: #GT / #known classes per novel class
                u, n = np.unique(lab.labels[det], return_counts=True)
                kw["class_counts"] = {int(c): int(k) for c, k in zip(u, n, strict=True)}
                kw["class_limit"] = len(base_l) / max(len(dcfg.base_ids), 1)
            res = propagate(points, scene, self.bank, rng, self.prop_cfg,
                            seeker_boxes=lab.boxes[~det], classes=dcfg.novel_ids, **kw)
            points = res.points
            n_pasted = len(res.labels)
            boxes.append(res.boxes)
            labels.append(res.labels)
            weights.append(np.full(n_pasted, cfg.novel_cls_weight))
        b = np.concatenate(boxes, axis=0).reshape(-1, 7)
        if cfg.augment:
            points, b = global_augment(points, b, rng, self.aug)
        tg = build_targets(b, np.concatenate(labels), np.concatenate(weights), dcfg)
        return {"points": np.ascontiguousarray(points, dtype=np.float32), "targets": tg,
                "n_pasted": n_pasted}


def collate_batch(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """`TrainDataset` samples -> one batch (points with a frame-index column, stacked targets)."""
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
# Prediction, relabelling, evaluation
# ---------------------------------------------------------------------------


def predict_source(model: PillarCenterNet, source: FrameSource, indices: Sequence[int],
                   device: torch.device | str, batch_size: int) -> dict[int, BoxSet]:
    """The model's predictions on frames ``indices`` of ``source`` (no augmentation)."""
    out: dict[int, BoxSet] = {}
    idx = list(indices)
    for j in range(0, len(idx), batch_size):
        chunk = idx[j : j + batch_size]
        preds = model.predict([source.frame(i).points for i in chunk], device)
        out.update(zip(chunk, preds, strict=True))
    return out


def _gather_predictions(local: dict[int, BoxSet], world: int) -> dict[int, BoxSet]:
    if world == 1:
        return local
    parts: list[Any] = [None] * world
    dist.all_gather_object(parts, local)
    merged: dict[int, BoxSet] = {}
    for p in parts:
        merged.update(p)
    return merged


def evaluate(model: PillarCenterNet, source: FrameSource, cfg: TrainConfig,
             device: torch.device) -> dict[str, Any]:
    """AP_B / AP_N (nuScenes centre-distance AP), AR_N and novel recall by range of the
    model's predictions on every frame of ``source`` (`evaluate_predictions`)."""
    return evaluate_predictions(predict_source(model, source, range(len(source)), device, cfg.batch_size),
                                source, cfg)


def evaluate_predictions(preds: Mapping[int, BoxSet], source: FrameSource,
                         cfg: TrainConfig) -> dict[str, Any]:
    """The metrics of `evaluate` of given predictions (frame index -> `BoxSet` in the
    detector's classes, one per frame of ``source``): also the top-down baselines'."""
    dcfg = cfg.detector
    gts = []
    for i in range(len(source)):
        lab = source.labels(i)
        known = bool(len(lab.num_points)) and bool((lab.num_points >= 0).all())
        gts.append(GTBoxes.from_boxset(lab.gt, lab.num_points if known else None))
    dets = [DetBoxes.from_boxset(preds[i]) for i in range(len(source))]
    split: Any = cfg.split if cfg.split in SPLITS else (dcfg.base, dcfg.novel)
    # the devkit's class ranges exist for nuScenes names only; other classes: no range filter
    if set(dcfg.classes) <= set(NUSC_CLASSES):
        res = nuscenes_eval(gts, dets, classes=dcfg.classes)
    else:
        res = nuscenes_eval(gts, dets, classes=dcfg.classes, class_range=None)
    sp = split_ap(res, split)
    ar = ar_novel(gts, dets, split)
    rr = recall_by_range(gts, dets, dcfg.novel, iou_threshold=0.5)
    return {"AP_B": float(sp.ap_b), "AP_N": float(sp.ap_n), "mAP": float(sp.mean_ap),
            "AR_N": float(ar.ar_n), "AR_N_at": [float(x) for x in ar.recall],
            "novel_recall_by_range": {"edges": [float(e) for e in rr.edges],
                                      "recall": [float(x) for x in rr.recall],
                                      "num_gt": [int(x) for x in rr.num_gt]},
            "per_class_ap": {str(k): float(v) for k, v in sp.per_class.items()}}


# ---------------------------------------------------------------------------
# Training state and checkpoints
# ---------------------------------------------------------------------------


def _plain(x: Any) -> Any:
    # history records go into the weights-only checkpoint: JSON types only
    return json.loads(json.dumps(x, default=float))


@dataclass
class TrainState:
    """Mutable training state (everything a checkpoint restores besides torch objects):
    the loop's position, the current labels per frame, the history, and the
    self-training state (`fnp.selftrain.SelfTrainState`: EMA thresholds, memory bank,
    seeker-in-bank)."""

    selftrain: SelfTrainState
    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    epoch_seed: int = 0
    labels: list[BoxSet] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    relabelled_epoch: int = -1

    def to_dict(self) -> dict[str, Any]:
        """Plain data for the checkpoint (label arrays as tensors); the bank is stored
        apart (`checkpoint_dict`)."""
        st = self.selftrain
        return {"epoch": self.epoch, "step_in_epoch": self.step_in_epoch,
                "global_step": self.global_step, "epoch_seed": self.epoch_seed,
                "ema": {int(k): float(v) for k, v in st.ema.items()},
                "labels": [{"boxes": torch.from_numpy(np.ascontiguousarray(lab.boxes, np.float64)),
                            "labels": torch.from_numpy(np.ascontiguousarray(lab.labels, np.int64)),
                            "scores": torch.from_numpy(np.ascontiguousarray(lab.scores, np.float64)),
                            "sources": torch.from_numpy(np.ascontiguousarray(lab.source, np.int8))}
                           for lab in self.labels],
                "history": _plain(self.history), "relabelled_epoch": self.relabelled_epoch,
                "seeker_in_bank": st.seeker_in_bank}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], bank: MemoryBank, classes: Sequence[str]) -> TrainState:
        """Inverse of `to_dict`, with the checkpoint's ``bank``; ``classes``: the detector's
        (the label ids index them)."""
        labels = [BoxSet(lab["boxes"].numpy().reshape(-1, 7), lab["labels"].numpy(), tuple(classes),
                         lab["scores"].numpy(), lab["sources"].numpy()) for lab in d["labels"]]
        st = SelfTrainState(bank, {int(k): float(v) for k, v in d["ema"].items()}, bool(d["seeker_in_bank"]))
        return cls(st, int(d["epoch"]), int(d["step_in_epoch"]), int(d["global_step"]), int(d["epoch_seed"]),
                   labels, list(d["history"]), int(d["relabelled_epoch"]))


def bank_to_bytes(bank: MemoryBank) -> bytes:
    """The bank's ``.npz`` file as bytes (`MemoryBank.save`)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bank.npz"
        bank.save(p)
        return p.read_bytes()


def bank_from_bytes(data: bytes) -> MemoryBank:
    """Inverse of `bank_to_bytes` (`MemoryBank.load`, no pickle)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bank.npz"
        p.write_bytes(data)
        return MemoryBank.load(p)


def config_differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Keys (``detector.x`` for detector fields) whose values differ, as
    ``key: old -> new``, ignoring `RESUME_FREE_KEYS`."""
    out = []
    for k in sorted(set(old) | set(new)):
        if k in RESUME_FREE_KEYS:
            continue
        a, b = old.get(k), new.get(k)
        if k == "detector" and isinstance(a, Mapping) and isinstance(b, Mapping):
            out += [f"detector.{d}" for d in config_differences(a, b)]
        elif _plain(a) != _plain(b):
            out.append(f"{k}: {json.dumps(_plain(a))} -> {json.dumps(_plain(b))}")
    return out


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> PillarCenterNet:
    """The detector of a checkpoint, in eval mode (weights-only loading)."""
    ck = load_checkpoint(path, device)
    cfg = TrainConfig.from_json(ck["config"])
    model = PillarCenterNet(cfg.detector).to(device)
    load_weights(model, ck["model"], path)
    return model.eval()


def load_weights(model: torch.nn.Module, state: Any, path: str | os.PathLike[str]) -> None:
    """``model.load_state_dict(state)``; weights that do not fit the model (a
    checkpoint of another detector config) are a ValueError naming the file."""
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, KeyError, AttributeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{path}: the checkpoint's weights do not fit its detector config: "
                         f"{first}") from None


def checkpoint_dict(cfg: TrainConfig, model: PillarCenterNet, opt: torch.optim.Optimizer,
                    sched: torch.optim.lr_scheduler.LRScheduler, scaler: torch.amp.GradScaler,
                    state: TrainState, rng: np.random.Generator, device: torch.device) -> dict[str, Any]:
    """Everything a run needs to continue exactly, as plain data (`fnp.checkpoint`)."""
    return {
        "model": model.state_dict(), "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(), "scaler": scaler.state_dict(),
        "bank": bank_to_bytes(state.selftrain.bank), "config": cfg.to_json(), "state": state.to_dict(),
        "rng": {"python": random.getstate(), "numpy": rng.bit_generator.state,
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None},
    }


def restore_checkpoint(ck: Mapping[str, Any], model: PillarCenterNet, opt: torch.optim.Optimizer,
                       sched: torch.optim.lr_scheduler.LRScheduler, scaler: torch.amp.GradScaler,
                       rng: np.random.Generator, cuda: bool) -> TrainState:
    """Inverse of `checkpoint_dict`: loads the torch objects and the RNGs in place and
    returns the training state (its bank included)."""
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    sched.load_state_dict(ck["scheduler"])
    scaler.load_state_dict(ck["scaler"])
    random.setstate(_py_rng_state(ck["rng"]["python"]))
    rng.bit_generator.state = ck["rng"]["numpy"]
    torch.set_rng_state(ck["rng"]["torch"].cpu())
    if cuda and ck["rng"].get("cuda") is not None:
        torch.cuda.set_rng_state(ck["rng"]["cuda"].cpu())
    return TrainState.from_dict(ck["state"], bank_from_bytes(bytes(ck["bank"])), model.cfg.classes)


# ---------------------------------------------------------------------------
# Process set-up (distributed, logging)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Proc:
    rank: int
    world: int
    local_rank: int
    device: torch.device
    cuda: bool

    @property
    def ddp(self) -> bool:
        return self.world > 1


def _setup_process(cfg: TrainConfig) -> _Proc:
    """Rank, device and process group from torchrun's environment; seeds."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    want_cuda = cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())
    device = resolve_device(f"cuda:{local_rank}" if want_cuda else "cpu", "TrainConfig.device")
    if want_cuda:
        torch.cuda.set_device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if want_cuda else "gloo")
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        if want_cuda:
            torch.backends.cudnn.benchmark = False
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    return _Proc(rank, world, local_rank, device, want_cuda)


def _setup_logging(out: Path, rank: int) -> None:
    if rank != 0:
        log.setLevel(logging.WARNING)
        return
    log.setLevel(logging.INFO)
    for h in [h for h in log.handlers if getattr(h, "_fnp", False)]:
        log.removeHandler(h)  # a second run in one process logs to its own folder
        h.close()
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


@dataclass
class _Run:
    """One training run's working set, shared by the steps of `train`."""

    cfg: TrainConfig
    proc: _Proc
    out: Path
    ckpt_path: Path
    source: FrameSource
    val_source: FrameSource | None
    rounds: list[RoundFrame]
    ds: TrainDataset
    sampler: DistributedSampler[int]
    steps_per_epoch: int
    model: PillarCenterNet
    net: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.OneCycleLR
    scaler: torch.amp.GradScaler
    use_amp: bool
    state: TrainState
    rng: np.random.Generator
    steps_here: int = 0  # optimiser steps taken in this process (``stop_after_steps``)
    relabel_info: dict[str, Any] | None = None  # this epoch's round record, for metrics.jsonl

    def save(self) -> None:
        if self.proc.rank == 0:
            ck = checkpoint_dict(self.cfg, self.model, self.opt, self.sched, self.scaler, self.state,
                                 self.rng, self.proc.device)
            save_checkpoint(ck, self.ckpt_path)

    def sync_buffers(self) -> None:
        """BN statistics from rank 0 before inference."""
        if self.proc.ddp:
            for b in self.model.buffers():
                dist.broadcast(b, 0)


def _checkpoint_to_resume(cfg: TrainConfig, ckpt_path: Path, resume: bool, force: bool,
                          device: torch.device) -> dict[str, Any] | None:
    """The checkpoint a resumed run continues (None: a fresh run); a resumed run must be the
    run that was interrupted, so a changed config is refused unless ``force``."""
    ck = load_checkpoint(ckpt_path, device) if resume and ckpt_path.exists() else None
    if ck is not None:
        diff = config_differences(ck["config"], cfg.to_json())
        if diff and not force:
            raise ValueError(f"--resume: the config differs from the checkpoint's ({ckpt_path}): "
                             + "; ".join(diff) + ". Use the same options, or --force to continue anyway")
    return ck


#: The files a training run writes in its folder (`train`).
RUN_FILES = ("ckpt.pt", "config.json", "train.log", "metrics.jsonl")
METRICS_FILE = "metrics.jsonl"


def _check_run_folder(out: Path, resume: bool, force: bool) -> str | None:
    """Why ``out`` may not take a new run (None: it may): it holds a run's files and
    neither ``resume`` nor ``force`` says what to do with them."""
    found = [f for f in RUN_FILES if (out / f).exists()]
    if not found or resume or force:
        return None
    return (f"{out}: already holds a training run ({', '.join(found)}); pass --resume to continue it, "
            "--force to start a new run there (its files are removed), or another --out")


def _trim_metrics(out: Path, epoch: int) -> None:
    """Keep the ``metrics.jsonl`` lines of the epochs before ``epoch`` (a resumed run
    writes the later ones again; a line of an epoch whose checkpoint was lost would
    otherwise appear twice). Lines that are not JSON objects (a torn last line) go."""
    p = out / METRICS_FILE
    if not p.is_file():
        return
    keep = []
    for line in p.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("epoch"), int) and rec["epoch"] < epoch:
            keep.append(line + "\n")
    atomic_write_text(p, "".join(keep))


def _prepare(cfg: TrainConfig, out: Path, proc: _Proc, rng: np.random.Generator, ck: dict[str, Any] | None,
             source: FrameSource | None, val_source: FrameSource | None, resume: bool,
             init: str | os.PathLike[str] | None) -> _Run:
    """Data (labels of every frame in memory, points read by the workers), model,
    optimiser, schedule and state, restored from ``ck`` when resuming."""
    device, rank, world = proc.device, proc.rank, proc.world
    t0 = time.time()
    source = source if source is not None else make_source(cfg, "train")
    assert source is not None
    if val_source is None and rank == 0 and cfg.eval_every > 0:
        val_source = make_source(cfg, "val")
    if rank == 0 and isinstance(source, NuScenesSource) and source.skip_missing:
        absent = source.absent_sweeps()
        if absent:
            log.warning("%d absent sweep files are skipped (--skip-missing), e.g. %s", len(absent), absent[0])
    dcfg = cfg.detector
    rounds = round_frames(source, dcfg)
    n_seek = sum(len(r.seek) for r in rounds)
    if n_seek == 0 and dcfg.novel and cfg.novel_labels != "none":
        log.warning("no seeker pseudo-label of the novel classes %s in the %d training frames (%s): they "
                    "are learnt only from what self-training adds, which starts from a detector that "
                    "never saw them", list(dcfg.novel), len(rounds),
                    f"--pseudo-labels {cfg.pseudo_labels}" if cfg.pseudo_labels else "the seeker on the "
                    "label 2D boxes")
    gt_db = build_gt_database(source, rounds, cfg.gt_min_points) if cfg.gt_sampling else None
    log.info("frames: %d train (%s), %d val in %.1f s (world %d, device %s)%s", len(source),
             source.kind, len(val_source) if val_source is not None else 0, time.time() - t0, world,
             device, f", GT database {gt_db.class_counts()}" if gt_db is not None else "")
    ds = TrainDataset(source, rounds, cfg, gt_db)
    sampler: DistributedSampler[int] = DistributedSampler(
        ds, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed, drop_last=True)
    steps_per_epoch = len(sampler) // cfg.batch_size
    if steps_per_epoch < 1:
        raise ValueError(f"{len(source)} training frames over {world} process(es) give fewer frames per "
                         f"process than batch_size {cfg.batch_size}")
    model = PillarCenterNet(dcfg).to(device)
    if init is not None and ck is None:
        load_weights(model, load_checkpoint(init, device)["model"], init)
        log.info("initialised from the weights of %s", init)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                            betas=(cfg.moms[0], 0.999))
    total_steps = cfg.epochs * steps_per_epoch + 1
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=total_steps, pct_start=cfg.pct_start,
        div_factor=cfg.div_factor, max_momentum=cfg.moms[0], base_momentum=cfg.moms[1])
    use_amp = cfg.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    state = TrainState(SelfTrainState(MemoryBank(cfg.bank_config())),
                       labels=seed_labels(rounds) if cfg.novel_labels != "none"
                       else [BoxSet.empty(dcfg.classes) for _ in rounds])
    ckpt_path = out / "ckpt.pt"
    if ck is not None:
        # Restore everything the next step depends on, RNGs included (exact resume).
        if int(ck["scheduler"]["total_steps"]) != total_steps:
            raise ValueError(
                f"--resume: {ckpt_path} was trained with a one-cycle schedule of "
                f"{ck['scheduler']['total_steps']} steps, this config gives {total_steps} "
                f"(epochs {cfg.epochs} x {steps_per_epoch} steps + 1): a one-cycle run cannot be "
                f"extended or shortened. Start a new run from its weights instead: fnp train ... "
                f"--init {ckpt_path} --out NEW_RUN")
        state = restore_checkpoint(ck, model, opt, sched, scaler, rng, proc.cuda)
        if len(state.labels) != len(rounds):
            raise ValueError(f"--resume: {ckpt_path} has labels for {len(state.labels)} frames, the data "
                             f"has {len(rounds)}")
        log.info("resumed from %s: epoch %d step %d", ckpt_path, state.epoch, state.step_in_epoch)
    elif resume:
        log.info("no checkpoint at %s: starting fresh", ckpt_path)
    net: torch.nn.Module = model
    if proc.ddp:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[proc.local_rank] if proc.cuda else None)
    return _Run(cfg, proc, out, ckpt_path, source, val_source, rounds, ds, sampler, steps_per_epoch, model,
                net, opt, sched, scaler, use_amp, state, rng)


def _start_epoch(run: _Run, epoch: int) -> bool:
    """Before the epoch's first step: the self-training round (when due) and the data
    seed, once per epoch (a resume in the middle of an epoch must not redo them:
    ``relabelled_epoch`` records it). Returns whether the epoch self-trains."""
    cfg, state, proc = run.cfg, run.state, run.proc
    self_training = cfg.self_train and cfg.novel_labels != "none" and epoch >= cfg.warmup_epochs
    if state.step_in_epoch == 0 and state.relabelled_epoch < epoch:
        if self_training and (epoch - cfg.warmup_epochs) % cfg.relabel_every == 0:
            run.sync_buffers()
            t = time.time()
            local = predict_source(run.model, run.source, range(proc.rank, len(run.source), proc.world),
                                   proc.device, cfg.batch_size)
            preds = _gather_predictions(local, proc.world)
            res = state.selftrain.relabel([preds[i] for i in range(len(run.source))], run.rounds,
                                          cfg.relabel_config(), lambda i: run.source.frame(i).points,
                                          cfg.detector.classes)
            state.labels = res.labels
            run.relabel_info = res.info
            log.info("epoch %d relabel (%.1f s): %s", epoch, time.time() - t,
                     json.dumps(json_safe(res.info), allow_nan=False))
            inert = selftrain.inert_round(res.info)
            if inert is not None:
                log.warning("epoch %d: %s", epoch, inert)
        state.relabelled_epoch = epoch
        state.epoch_seed = int(run.rng.integers(2**63 - 1))
    return self_training


class NonFiniteLoss(ValueError):
    """The loss (or the gradient norm) of a step is NaN or infinite: the run stops
    before that step changes the weights, and nothing more is saved, so the last
    checkpoint on disk is the last good one."""


def _non_finite(run: _Run, epoch: int, what: str, value: float) -> str:
    where = run.ckpt_path if run.ckpt_path.is_file() else "none was saved yet"
    return (f"training stopped: the {what} turned non-finite ({value}) at epoch {epoch}, step "
            f"{run.state.step_in_epoch + 1}; the weights of that step were not applied and the last good "
            f"checkpoint is kept ({where}); lower lr or check the data")


def _run_batches(run: _Run, epoch: int) -> tuple[int, float, int, bool]:
    """The epoch's batches from the checkpoint's step on: (steps, loss sum, objects
    pasted, stopped by ``stop_after_steps``)."""
    cfg, state, device, opt, sched, model = run.cfg, run.state, run.proc.device, run.opt, run.sched, run.model
    run.sampler.set_epoch(epoch)
    order = list(run.sampler)[state.step_in_epoch * cfg.batch_size : run.steps_per_epoch * cfg.batch_size]
    loader = DataLoader(run.ds, batch_size=cfg.batch_size, sampler=_ListSampler(order),
                        num_workers=cfg.num_workers, collate_fn=collate_batch, drop_last=True,
                        pin_memory=run.proc.cuda)
    run.net.train()
    bar = _progress(run.steps_per_epoch, cfg.progress and run.proc.rank == 0, f"epoch {epoch}")
    if bar is not None:
        bar.update(state.step_in_epoch)
    seen, loss_sum, n_pasted, stopped = 0, 0.0, 0, False
    for batch in loader:
        pts = batch["points"].to(device, non_blocking=True)
        tg = {k: v.to(device, non_blocking=True) for k, v in batch["targets"].items()}
        with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=run.use_amp):
            outp = run.net(pts, batch["batch_size"])
        loss, parts = model.loss(outp, tg)
        if not math.isfinite(parts["loss"]):
            raise NonFiniteLoss(_non_finite(run, epoch, "loss", parts["loss"]))
        opt.zero_grad(set_to_none=True)
        run.scaler.scale(loss).backward()
        run.scaler.unscale_(opt)
        gnorm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
        if not run.use_amp and not math.isfinite(gnorm):  # (AMP's scaler skips such a step itself)
            raise NonFiniteLoss(_non_finite(run, epoch, "gradient norm", gnorm))
        run.scaler.step(opt)
        run.scaler.update()
        sched.step()
        state.step_in_epoch += 1
        state.global_step += 1
        run.steps_here += 1
        seen += 1
        loss_sum += parts["loss"]
        n_pasted += batch["n_pasted"]
        if bar is not None:
            bar.set_postfix(loss=f"{parts['loss']:.3f}", lr=f"{sched.get_last_lr()[0]:.2e}")
            bar.update(1)
        if cfg.log_every and state.global_step % cfg.log_every == 0:
            log.info("epoch %d step %d/%d loss %.4f (hm %.4f l1 %.4f) gnorm %.2f lr %.2e",
                     epoch, state.step_in_epoch, run.steps_per_epoch, parts["loss"], parts["hm"],
                     parts["l1"], gnorm, sched.get_last_lr()[0])
        if cfg.ckpt_every_steps and state.step_in_epoch % cfg.ckpt_every_steps == 0 \
                and state.step_in_epoch < run.steps_per_epoch:
            run.save()
        if cfg.stop_after_steps is not None and run.steps_here >= cfg.stop_after_steps:
            stopped = True
            break
    if bar is not None:
        bar.close()
    return seen, loss_sum, n_pasted, stopped


def _end_epoch(run: _Run, epoch: int, rec: dict[str, Any]) -> dict[str, Any] | None:
    """Evaluate (rank 0, its own BN statistics) when due, log, record the epoch in the
    history; returns the metrics (None when not evaluated)."""
    cfg, val = run.cfg, run.val_source
    metrics = None
    if run.proc.rank == 0 and val is not None and cfg.eval_every \
            and ((epoch + 1) % cfg.eval_every == 0 or epoch + 1 == cfg.epochs):
        t = time.time()
        metrics = evaluate(run.model, val, cfg, run.proc.device)
        rec.update(metrics)
        rec["eval_s"] = round(time.time() - t, 2)
        log.info("epoch %d: loss %.4f AP_B %.4f AP_N %.4f AR_N %.4f (%.1f s)", epoch,
                 rec["train_loss"], metrics["AP_B"], metrics["AP_N"], metrics["AR_N"], rec["epoch_s"])
    else:
        log.info("epoch %d: loss %.4f (%.1f s)", epoch, rec["train_loss"], rec["epoch_s"])
    if run.proc.rank == 0:
        line = dict(rec) if run.relabel_info is None else {**rec, "relabel": run.relabel_info}
        with open(run.out / METRICS_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(json_safe(_plain(line)), allow_nan=False) + "\n")
    run.relabel_info = None
    run.state.history.append(rec)
    return metrics


def train(cfg: TrainConfig, out_dir: str | os.PathLike[str], source: FrameSource | None = None,
          val_source: FrameSource | None = None, resume: bool = False, force: bool = False,
          init: str | os.PathLike[str] | None = None) -> TrainResult:
    """Run (or resume) a training run on ``source`` (default: `make_source` of
    ``cfg``); see the module docstring. ``init``: start from that checkpoint's
    model weights (new schedule, optimiser and bank). An ``out_dir`` that holds a run
    is refused (ValueError) unless ``resume`` (continue it; with ``force`` also when the
    config differs) or ``force`` alone (a new run there, the old run's files removed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    proc = _setup_process(cfg)
    # rank 0 alone writes the folder, so its check sees it as the user left it
    refused = _check_run_folder(out, resume, force) if proc.rank == 0 else None
    if proc.ddp:
        box: list[Any] = [refused]
        dist.broadcast_object_list(box, src=0)
        refused = box[0]
    if refused is not None:
        raise ValueError(refused)
    if proc.rank == 0 and force and not resume:
        keep = Path(init).resolve() if init is not None else None  # --init OUT/ckpt.pt reads it first
        for f in RUN_FILES:  # a new run: nothing of the old one stays to be mistaken for it
            if (out / f).resolve() != keep:
                (out / f).unlink(missing_ok=True)
    _setup_logging(out, proc.rank)
    rng = np.random.default_rng(cfg.seed)  # draws each epoch's data seed
    ck = _checkpoint_to_resume(cfg, out / "ckpt.pt", resume, force, proc.device)
    if proc.rank == 0:
        atomic_write_text(out / "config.json", json.dumps(cfg.to_json(), indent=1))
    run = _prepare(cfg, out, proc, rng, ck, source, val_source, resume, init)
    state = run.state
    if proc.rank == 0:
        _trim_metrics(out, state.epoch)
    stopped = False
    metrics: dict[str, Any] | None = None
    while state.epoch < cfg.epochs:
        epoch = state.epoch
        # -- start of epoch: bank lifetime, relabelling, data seed ---------------
        self_training = _start_epoch(run, epoch)
        run.ds.epoch_seed = state.epoch_seed
        run.ds.labels = state.labels
        run.ds.bank = state.selftrain.bank
        run.ds.simulate = self_training and cfg.geometry_sim
        # -- the epoch's batches -------------------------------------------------
        t_ep = time.time()
        seen, loss_sum, n_pasted, stopped = _run_batches(run, epoch)
        if stopped:
            log.info("stopped after %d steps (stop_after_steps)", run.steps_here)
            break
        # -- end of epoch: evaluate, checkpoint ---------------------------------
        rec: dict[str, Any] = {"epoch": epoch, "train_loss": loss_sum / max(seen, 1),
                               "pasted": n_pasted, "epoch_s": round(time.time() - t_ep, 2)}
        evaluated = _end_epoch(run, epoch, rec)
        if evaluated is not None:
            metrics = evaluated
        state.epoch += 1
        state.step_in_epoch = 0
        run.save()
        if proc.ddp:
            dist.barrier()
    if proc.ddp:
        dist.barrier()
    return TrainResult(run.model, metrics, state.history, stopped, out)


def _py_rng_state(s: Any) -> tuple[Any, ...]:
    # random.setstate wants (version, tuple of ints, gauss); a checkpoint may hold lists
    return (int(s[0]), tuple(int(v) for v in s[1]), s[2])
