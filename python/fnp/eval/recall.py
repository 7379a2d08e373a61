"""Recall metrics: AR_N (class-agnostic novel-class recall) and recall by range.

AR_N (:func:`ar_novel`) is the authors' class-agnostic novel-class recall
(``generate_recall_record``): a novel GT counts as recalled if ANY prediction, of any label,
has 3D IoU ``> t``; t in (0.3, 0.5, 0.7). fnp calls the **mean over the three thresholds**
"AR_N" and always reports the three recalls too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

import fnp
from fnp.classes import split_classes
from fnp.eval.frames import F64, DetBoxes, GTBoxes, coerce, pct

__all__ = ["RangeRecallResult", "RecallResult", "ar_novel", "class_agnostic_recall", "recall_by_range"]

def _gt_mask(g: GTBoxes, classes: tuple[str, ...] | None, min_points: int) -> NDArray[np.bool_]:
    m = np.ones(len(g.names), dtype=bool) if classes is None else np.isin(g.names, classes)
    if g.num_pts is not None and min_points > 0:
        m &= g.num_pts >= min_points
    return m


def _best_iou(gb: F64, g_names: NDArray[np.str_], d: DetBoxes, class_aware: bool) -> F64:
    """(M,) max 3D IoU of each GT with any prediction (of the same name if class_aware)."""
    if len(gb) == 0 or len(d.names) == 0:
        return np.zeros(len(gb))
    iou = np.asarray(fnp.iou_3d(gb[:, :7], d.boxes[:, :7]), dtype=np.float64)
    if class_aware:
        iou = np.where(g_names[:, None] == d.names[None, :], iou, 0.0)
    return np.asarray(iou.max(axis=1))


@dataclass
class RecallResult:
    """Class-agnostic recall at several 3D IoU thresholds.

    thresholds: (T,); recall: (T,) fractions; num_recalled: (T,) ints; num_gt: GT count.
    ``mean`` = mean of recall over T; :attr:`ar_n` is that mean (fnp's AR_N).
    """

    classes: tuple[str, ...]
    thresholds: tuple[float, ...]
    num_gt: int
    num_recalled: NDArray[np.int64]
    recall: F64

    @property
    def mean(self) -> float:
        """Mean of the recalls over the thresholds."""
        return float(np.mean(self.recall)) if len(self.recall) else float("nan")

    @property
    def ar_n(self) -> float:
        """fnp's AR_N: the mean over thresholds (0.3, 0.5, 0.7) of the agnostic recall."""
        return self.mean

    def format(self) -> str:
        """One line per threshold plus the mean (called AR_N)."""
        lines = [f"class-agnostic recall over {len(self.classes)} classes, {self.num_gt} GT"]
        for t, n, r in zip(self.thresholds, self.num_recalled, self.recall, strict=True):
            lines.append(f"  IoU3D > {t:.2f}: {pct(float(r))}  ({int(n)}/{self.num_gt})")
        lines.append(f"  AR_N (mean over thresholds): {pct(self.mean)}")
        return "\n".join(lines)


def class_agnostic_recall(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    gt_classes: Sequence[str] | None = None,
    iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7),
    min_points: int = 1,
) -> RecallResult:
    """Recall of the GT of ``gt_classes`` (None: all) where a GT counts if ANY prediction
    (any label, no one-to-one assignment) has 3D IoU ``> t`` with it.

    GT with ``num_pts < min_points`` are dropped when num_pts is given (the authors'
    FILTER_MIN_POINTS_IN_GT = 1); range cropping is the caller's job. Predictions: all given.
    """
    if len(gts) != len(dets):
        raise ValueError(f"{len(gts)} GT frames but {len(dets)} prediction frames")
    cls = None if gt_classes is None else tuple(gt_classes)
    ths = tuple(float(t) for t in iou_thresholds)
    hits = np.zeros(len(ths), dtype=np.int64)
    total = 0
    for g0, d0 in zip(gts, dets, strict=True):
        g, d = coerce(g0, GTBoxes), coerce(d0, DetBoxes)
        m = _gt_mask(g, cls, min_points)
        best = _best_iou(g.boxes[m], g.names[m], d, class_aware=False)
        total += len(best)
        hits += np.array([(best > t).sum() for t in ths], dtype=np.int64)
    rec = hits / total if total else np.zeros(len(ths))
    return RecallResult(
        classes=cls if cls is not None else (),
        thresholds=ths,
        num_gt=total,
        num_recalled=hits,
        recall=np.asarray(rec, dtype=np.float64),
    )


def ar_novel(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    split: str | tuple[Iterable[str], Iterable[str]] = "setting1",
    iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7),
    min_points: int = 1,
) -> RecallResult:
    """AR_N: :func:`class_agnostic_recall` of the split's novel-class GT; ``.ar_n`` is the mean
    over the thresholds, ``.recall`` the value at each."""
    _, _, novel = split_classes(split)
    return class_agnostic_recall(gts, dets, novel, iou_thresholds, min_points)


@dataclass
class RangeRecallResult:
    """Recall per BEV-distance bin [edges[b], edges[b+1]) metres.

    num_gt, num_recalled: (B,) ints; recall: (B,) fractions (NaN for an empty bin);
    per_class: class -> (B,) recall.
    """

    edges: tuple[float, ...]
    classes: tuple[str, ...]
    iou_threshold: float
    class_aware: bool
    num_gt: NDArray[np.int64]
    num_recalled: NDArray[np.int64]
    recall: F64
    per_class: dict[str, F64]

    def format(self) -> str:
        """One row per class and a total row, one column per range bin (recall %)."""
        def lab(a: float, b: float) -> str:
            return f"{a:g}-{b:g}m" if np.isfinite(b) else f"{a:g}m+"

        bins = [lab(a, b) for a, b in zip(self.edges[:-1], self.edges[1:], strict=True)]
        rule = "class-aware" if self.class_aware else "class-agnostic"
        lines = [f"recall by range, 3D IoU > {self.iou_threshold:g}, {rule}",
                 f"{'class':<22}" + "".join(f"{b:>10}" for b in bins)]
        for c in self.classes:
            lines.append(f"{c:<22}" + "".join(f"{pct(float(r)):>10}" for r in self.per_class[c]))
        lines.append(f"{'all':<22}" + "".join(f"{pct(float(r)):>10}" for r in self.recall))
        lines.append(f"{'#gt':<22}" + "".join(f"{int(n):>10}" for n in self.num_gt))
        return "\n".join(lines)


def recall_by_range(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    classes: Sequence[str],
    iou_threshold: float = 0.5,
    class_aware: bool = False,
    edges: Sequence[float] = (0.0, 20.0, 40.0, math.inf),
    min_points: int = 1,
) -> RangeRecallResult:
    """Recall of the GT of ``classes`` binned by ``hypot(x, y)`` of the GT centre (metres from
    the sensor, i.e. the box frame's origin), bins ``[edges[b], edges[b+1])``.

    Rule: a GT is recalled if some prediction has 3D IoU ``> iou_threshold`` with it; any label
    by default (as AR_N), the same name when ``class_aware``. No one-to-one assignment.
    GT with ``num_pts < min_points`` are dropped when num_pts is given.
    """
    if len(gts) != len(dets):
        raise ValueError(f"{len(gts)} GT frames but {len(dets)} prediction frames")
    cls = tuple(classes)
    e = np.asarray(edges, dtype=np.float64)
    nb = len(e) - 1
    n_gt = np.zeros((len(cls), nb), dtype=np.int64)
    n_hit = np.zeros((len(cls), nb), dtype=np.int64)
    for g0, d0 in zip(gts, dets, strict=True):
        g, d = coerce(g0, GTBoxes), coerce(d0, DetBoxes)
        m = _gt_mask(g, cls, min_points)
        gb, gn = g.boxes[m], g.names[m]
        hit = _best_iou(gb, gn, d, class_aware) > iou_threshold
        b = np.searchsorted(e, np.hypot(gb[:, 0], gb[:, 1]), side="right") - 1
        ok = (b >= 0) & (b < nb)
        ci = np.array([cls.index(str(n)) for n in gn], dtype=np.int64)
        np.add.at(n_gt, (ci[ok], b[ok]), 1)
        np.add.at(n_hit, (ci[ok], b[ok]), hit[ok].astype(np.int64))
    with np.errstate(divide="ignore", invalid="ignore"):
        per = np.where(n_gt > 0, n_hit / np.maximum(n_gt, 1), np.nan)
        tot_g, tot_h = n_gt.sum(axis=0), n_hit.sum(axis=0)
        rec = np.where(tot_g > 0, tot_h / np.maximum(tot_g, 1), np.nan)
    return RangeRecallResult(
        edges=tuple(float(x) for x in e),
        classes=cls,
        iou_threshold=float(iou_threshold),
        class_aware=bool(class_aware),
        num_gt=tot_g,
        num_recalled=tot_h,
        recall=np.asarray(rec, dtype=np.float64),
        per_class={c: np.asarray(per[i], dtype=np.float64) for i, c in enumerate(cls)},
    )
