"""One self-training round: from a detector's predictions to the next pseudo-labels.

This is the part of the paper's loop (docs/reference.md 3.4-3.9) that does not
need the detector itself, so that it can run inside ``fnp train`` and, through
files, as ``fnp relabel`` on the predictions of any detector (OpenPCDet,
mmdetection3d). No torch here.

A round (`relabel_round`), given per frame the detector's predictions, the
frame's base-class GT and its seeker boxes:

1. base-calibrated threshold (optional, ``base_precision``): the lowest score at
   which the detector's *base*-class predictions reach that precision against
   base GT (`base_calibrated_threshold`). No novel label is used for it.
2. EMA threshold, per novel class, in frame and prediction order: first
   ``ema <- m ema + (1 - m) score`` (starting at ``min_score``), then keep the
   prediction if ``score >= max(ema, min_score, t_base)`` (the authors' order).
3. merge ("consistency filtering" in the authors' code, `merge_pseudo_labels`):
   class-agnostic BEV NMS 0.1 over seeker + kept detector boxes, then removal
   of boxes overlapping base GT or the ego box.
4. memory bank: the merged boxes are offered to the `MemoryBank` (its
   `BankConfig` decides which sources it keeps); the seeker boxes only once per
   bank lifetime, since they do not change between rounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.memory import MemoryBank, Source, merge_pseudo_labels

__all__ = [
    "Labels",
    "Predictions",
    "RelabelConfig",
    "RoundFrame",
    "base_calibrated_threshold",
    "relabel_round",
    "seed_labels",
]


@dataclass(frozen=True)
class Predictions:
    """One frame's detections: boxes (K, 7) float64 (LiDAR frame, m, rad, z centre),
    scores (K,) float64, labels (K,) int64 class indices; by descending score."""

    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    labels: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def names(self, classes: Sequence[str]) -> list[str]:
        return [classes[i] for i in self.labels]


@dataclass
class Labels:
    """Current novel pseudo-labels of one training frame (seeker + detector):
    boxes (K, 7), labels (K,) class indices, scores (K,), sources (K,) `Source`."""

    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    scores: NDArray[np.float64]
    sources: NDArray[np.int8]

    @classmethod
    def empty(cls) -> Labels:
        return cls(np.zeros((0, 7)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8))


@dataclass(frozen=True, eq=False)
class RoundFrame:
    """What a round needs of one frame besides its points: the id, the base-class
    GT (boxes (G, 7), class indices (G,)) and the seeker boxes (S, 7) with their
    class indices (S,) and 2D scores (S,)."""

    frame_id: str
    base_boxes: NDArray[np.float64]
    base_labels: NDArray[np.int64]
    seek_boxes: NDArray[np.float64]
    seek_labels: NDArray[np.int64]
    seek_scores: NDArray[np.float64]


@dataclass(frozen=True)
class RelabelConfig:
    """The round's parameters (`fnp.train.TrainConfig.relabel_config` builds one).

    Attributes:
        novel_ids / base_ids: class indices.
        ema_momentum, min_score: the EMA threshold (authors: 0.9997, 0.1).
        base_precision: None = the authors' rule only; else the base-calibrated
            threshold's precision target (0, 1].
        calib_match_dist: BEV centre distance (m) of a base true positive.
    """

    novel_ids: tuple[int, ...]
    base_ids: tuple[int, ...]
    ema_momentum: float = 0.9997
    min_score: float = 0.1
    base_precision: float | None = 0.8
    calib_match_dist: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "novel_ids", tuple(int(c) for c in self.novel_ids))
        object.__setattr__(self, "base_ids", tuple(int(c) for c in self.base_ids))
        if not 0.0 <= self.ema_momentum < 1.0:
            raise ValueError(f"ema_momentum must be in [0, 1), got {self.ema_momentum}")
        if not math.isfinite(self.min_score):
            raise ValueError(f"min_score must be finite, got {self.min_score}")
        if self.base_precision is not None and not 0.0 < self.base_precision <= 1.0:
            raise ValueError(f"base_precision must be in (0, 1] or None, got {self.base_precision}")


def merge(frame: RoundFrame, det: Predictions | None) -> Labels:
    """Seeker boxes + kept detector boxes of one frame -> `Labels` (step 3)."""
    db = det.boxes if det is not None else np.zeros((0, 7))
    ds = det.scores if det is not None else np.zeros(0)
    dl = det.labels if det is not None else np.zeros(0, np.int64)
    m = merge_pseudo_labels(frame.seek_boxes, frame.seek_scores, frame.seek_labels, db, ds, dl,
                            frame.base_boxes)
    return Labels(m.boxes, m.labels, m.scores, m.sources)


def seed_labels(frames: Sequence[RoundFrame]) -> list[Labels]:
    """Round-0 labels: the merged seeker boxes alone."""
    return [merge(fr, None) for fr in frames]


def base_calibrated_threshold(preds: Sequence[Predictions], frames: Sequence[RoundFrame],
                              base_ids: Sequence[int], precision: float, match_dist: float) -> float:
    """Lowest score ``t`` at which the base-class predictions scoring ``>= t``
    reach ``precision`` against the base GT of ``frames`` (class-aware, BEV
    centre distance ``<= match_dist`` m, greedy by descending score per frame
    and class); ``inf`` when no ``t`` does (or there is no base prediction)."""
    scores: list[NDArray[np.float64]] = []
    hits: list[NDArray[np.bool_]] = []
    for p, fr in zip(preds, frames, strict=True):
        for c in base_ids:
            sel = np.flatnonzero(p.labels == c)
            if len(sel) == 0:
                continue
            sel = sel[np.argsort(-p.scores[sel], kind="stable")]
            gt = fr.base_boxes[fr.base_labels == c, :2]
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


@dataclass
class RoundResult:
    """`relabel_round`'s output: the new labels per frame and a log record."""

    labels: list[Labels]
    info: dict[str, Any] = field(default_factory=dict)


def relabel_round(preds: Sequence[Predictions], frames: Sequence[RoundFrame], ema: dict[int, float],
                  bank: MemoryBank, seeker_in_bank: bool, cfg: RelabelConfig,
                  points: Callable[[int], NDArray[Any]],
                  class_names: Sequence[str] | None = None) -> RoundResult:
    """One round over all frames (module docstring). ``ema`` is updated in place
    and ``bank`` is fed; ``points(i)`` gives frame i's (N, 3+C) points (read once
    per frame, in order). The caller sets its ``seeker_in_bank`` flag afterwards."""
    if len(preds) != len(frames):
        raise ValueError(f"relabel_round: {len(preds)} predictions for {len(frames)} frames")
    novel = np.array(cfg.novel_ids, np.int64)
    m = cfg.ema_momentum
    t_base = 0.0
    if cfg.base_precision is not None:
        t_base = base_calibrated_threshold(preds, frames, cfg.base_ids, cfg.base_precision,
                                           cfg.calib_match_dist)
    labels: list[Labels] = []
    n_pred = n_kept = 0
    for i, fr in enumerate(frames):
        p = preds[i]
        sel = np.flatnonzero(np.isin(p.labels, novel))
        keep = np.zeros(len(sel), bool)
        for j, k in enumerate(sel):  # EMA first, then the test (the authors' order)
            c = int(p.labels[k])
            e = m * ema.get(c, cfg.min_score) + (1 - m) * float(p.scores[k])
            ema[c] = e
            keep[j] = p.scores[k] >= max(e, cfg.min_score, t_base)
        kept = sel[keep]
        n_pred += len(sel)
        n_kept += len(kept)
        lab = merge(fr, Predictions(p.boxes[kept], p.scores[kept], p.labels[kept]))
        labels.append(lab)
        offer = (lab.sources == int(Source.DETECTOR)) | (not seeker_in_bank)
        if offer.any():
            bank.admit(points(i), lab.boxes[offer], lab.labels[offer], lab.scores[offer],
                       lab.sources[offer], frame_id=fr.frame_id)

    def name(c: int) -> str | int:
        return class_names[c] if class_names is not None else c

    info = {"novel_predictions": n_pred, "novel_kept": n_kept,
            "ema": {name(c): round(v, 5) for c, v in ema.items()},
            "base_threshold": None if cfg.base_precision is None else round(t_base, 5),
            "effective_threshold": {name(c): round(max(v, cfg.min_score, t_base), 5)
                                    for c, v in ema.items()},
            "n_detector_labels": int(sum((lab.sources == int(Source.DETECTOR)).sum() for lab in labels)),
            "n_seeker_labels": int(sum((lab.sources == int(Source.SEEKER)).sum() for lab in labels)),
            "bank": {name(c): len(q) for c, q in bank.queues().items()}}
    return RoundResult(labels, info)
