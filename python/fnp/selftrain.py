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

What a round carries to the next (the EMA thresholds, the bank, whether the seeker
boxes are in it) is a `SelfTrainState`; `SelfTrainState.relabel` is the one way to run
a round (a new bank lifetime, then `relabel_round`), for ``fnp train`` and
``fnp relabel`` alike. `round_frame` builds a round's `RoundFrame` from a frame's GT and seeker
`fnp.boxset.BoxSet`s of any class tuple (the dataset's names).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.boxes import as_boxes, iou_bev_matrix, nonempty, require_finite
from fnp.boxset import BoxSet, Source
from fnp.memory import EGO_BOX, MemoryBank

__all__ = [
    "MERGE_DROP_KEYS",
    "RelabelConfig",
    "RoundFrame",
    "RoundResult",
    "SelfTrainState",
    "base_calibrated_threshold",
    "base_calibration",
    "inert_round",
    "merge_pseudo_labels",
    "relabel_round",
    "round_frame",
    "seed_labels",
]


@dataclass(frozen=True, eq=False)
class RoundFrame:
    """What a round needs of one frame besides its points, in the detector's class ids:
    the id, the base-class GT ``base`` (G rows, source `Source.BASE_GT`) and the seeker
    boxes ``seek`` (S rows of the novel classes, their 2D scores, source `Source.SEEKER`)."""

    frame_id: str
    base: BoxSet
    seek: BoxSet


def round_frame(frame_id: str, gt: BoxSet, seek: BoxSet, classes: Sequence[str], novel_ids: Sequence[int],
                base_ids: Sequence[int]) -> RoundFrame:
    """A frame's `RoundFrame` in the detector's class ids (``classes``): the GT rows of
    ``gt`` of the base classes ``base_ids`` and the seeker rows of ``seek`` of the novel
    classes ``novel_ids`` (a seeker box of a base class, or of a class not in ``classes``,
    is dropped). ``gt`` and ``seek`` may index other class tuples (the dataset's)."""
    g = gt.with_classes(classes)
    g = g.select(np.isin(g.labels, np.array(base_ids, np.int64)))
    s = seek.with_classes(classes)
    s = s.select(np.isin(s.labels, np.array(novel_ids, np.int64)))
    return RoundFrame(frame_id, g.with_source(Source.BASE_GT), s.with_source(Source.SEEKER))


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
        if not (math.isfinite(self.calib_match_dist) and self.calib_match_dist >= 0):
            raise ValueError(f"calib_match_dist must be finite and >= 0, got {self.calib_match_dist}")
        if self.base_precision is not None and not 0.0 < self.base_precision <= 1.0:
            raise ValueError(f"base_precision must be in (0, 1] or None, got {self.base_precision}")


# ---------------------------------------------------------------------------
# Merging seeker and detector pseudo-labels (docs/reference.md §3.4, §8 item 15)
# ---------------------------------------------------------------------------


#: keys of the drop counts `merge_pseudo_labels` returns
MERGE_DROP_KEYS = ("empty_seeker", "empty_detector", "inconsistent", "nms", "overlap")


def _finite(name: str, s: BoxSet) -> None:
    require_finite(f"{name}.boxes", s.boxes)
    require_finite(f"{name}.scores", s.scores)


def _finite_boxes(x: ArrayLike | None, name: str) -> NDArray[np.float64]:
    return as_boxes(x, name, finite=True)


def merge_pseudo_labels(
    seeker: BoxSet,
    detector: BoxSet,
    gt_boxes: ArrayLike | None = None,
    *,
    nms_iou: float = 0.1,
    gt_iou: float = 0.1,
    ego_box: ArrayLike | None = EGO_BOX,
    previous: BoxSet | None = None,
    consistency_iou: float = 0.3,
) -> tuple[BoxSet, dict[str, int]]:
    """Merge seeker and detector pseudo-labels the way the authors' loader does.

    1. (optional, off by default) cross-round consistency: when ``previous`` (last
       round's detector labels) is given, a detector box is kept only if a previous box
       *of the same class* has BEV IoU ``>= consistency_iou`` with it. The authors only
       log this statistic; it runs before the NMS so a dropped box cannot suppress others.
    2. Empty boxes (any of dx, dy, dz <= 0) are dropped and counted
       (``dropped["empty_seeker"]`` / ``["empty_detector"]``). The authors drop
       dx or dy <= 0 last; an empty box has zero volume, so it cannot rightly
       suppress anything in the NMS, and the IoU kernels reject it: dropping
       first gives the same result. (A dz <= 0 detector box used to reach the
       NMS and stop training there.)
    3. Class-agnostic rotated-BEV NMS at ``nms_iou`` over seeker + detector
       boxes, by raw score (GLIP and detector scores mixed, as in the code).
    4. Drop boxes whose BEV IoU with any GT box or the ego box is ``> gt_iou``
       (GT / ego boxes with a size <= 0 cannot overlap and are ignored).

    Args:
        seeker / detector: the seeker's boxes (2D scores) and the kept detector boxes,
            `BoxSet`s of one class tuple (``previous`` too).
        gt_boxes: (Mg, 7) known-class GT (after GT sampling), or None.
        ego_box: (7,) box also rejected against; None to skip.

    Returns:
        ``(merged, dropped)``: the kept rows, seeker rows first then detector rows, each
        in input order, their ``source`` `Source.SEEKER` / `Source.DETECTOR` by the input
        they came from (``boxes2d`` / ``cameras`` are not carried); and how many input
        boxes each step removed, so nothing is dropped silently (`MERGE_DROP_KEYS`):
        ``empty_seeker`` / ``empty_detector``, ``inconsistent``, ``nms``, ``overlap``.

    Raises:
        ValueError: naming the input (and row) for NaN or inf boxes or scores, sets of
            different class tuples, a bad ``gt_boxes`` / ``ego_box``.
    """
    for name, x in (("seeker", seeker), ("detector", detector), ("previous", previous)):
        if x is not None and not isinstance(x, BoxSet):
            raise ValueError(f"{name}: expected a fnp.BoxSet, got {type(x).__name__}")
    _finite("seeker", seeker)
    _finite("detector", detector)
    if detector.classes != seeker.classes:
        raise ValueError(f"detector: classes {list(detector.classes)} differ from the seeker's "
                         f"{list(seeker.classes)} (ids of one tuple would name other classes in the other)")
    sb, ss, sl = seeker.boxes, seeker.scores, seeker.labels
    db, ds, dl = detector.boxes, detector.scores, detector.labels
    dropped = dict.fromkeys(MERGE_DROP_KEYS, 0)
    s_ok, d_ok = nonempty(sb), nonempty(db)
    dropped["empty_seeker"] = int((~s_ok).sum())
    dropped["empty_detector"] = int((~d_ok).sum())
    det_keep = d_ok.copy()
    if previous is not None:
        require_finite("previous.boxes", previous.boxes)
        if previous.classes != seeker.classes:
            raise ValueError(f"previous: classes {list(previous.classes)} differ from the seeker's "
                             f"{list(seeker.classes)}")
        pb_ok = nonempty(previous.boxes)
        pb, pl = previous.boxes[pb_ok], previous.labels[pb_ok]
        iou = np.zeros((db.shape[0], pb.shape[0]), dtype=np.float32)
        iou[d_ok] = iou_bev_matrix(db[d_ok], pb)
        same = dl[:, None] == pl[None, :]
        consistent = ((iou >= consistency_iou) & same).any(axis=1)
        dropped["inconsistent"] = int((d_ok & ~consistent).sum())
        det_keep &= consistent

    boxes = np.concatenate([sb, db], axis=0)
    scores = np.concatenate([ss, ds])
    labels = np.concatenate([sl, dl])
    sources = np.concatenate(
        [
            np.full(sb.shape[0], Source.SEEKER, np.int8),
            np.full(db.shape[0], Source.DETECTOR, np.int8),
        ]
    )
    alive = np.concatenate([s_ok, det_keep])
    cand = np.flatnonzero(alive)
    keep = np.zeros(boxes.shape[0], dtype=np.bool_)
    if cand.size:
        kept = _core.nms_bev(boxes[cand], scores[cand], nms_iou)
        keep[cand[kept]] = True
    dropped["nms"] = int(cand.size - keep.sum())
    rej = [_finite_boxes(gt_boxes, "gt_boxes")]
    if ego_box is not None:
        rej.append(_finite_boxes(ego_box, "ego_box"))
    reject = np.concatenate(rej, axis=0)
    reject = reject[nonempty(reject)]
    ki = np.flatnonzero(keep)
    if ki.size and reject.shape[0]:
        bad = (iou_bev_matrix(boxes[ki], reject) > gt_iou).any(axis=1)
        keep[ki[bad]] = False
        dropped["overlap"] = int(bad.sum())
    return BoxSet(boxes[keep], labels[keep], seeker.classes, scores[keep], sources[keep]), dropped


# ---------------------------------------------------------------------------
# The round
# ---------------------------------------------------------------------------


def merge(frame: RoundFrame, det: BoxSet | None) -> BoxSet:
    """Seeker boxes + kept detector boxes of one frame -> its labels (step 3)."""
    d = det if det is not None else BoxSet.empty(frame.seek.classes)
    return merge_pseudo_labels(frame.seek, d, frame.base.boxes)[0]


def seed_labels(frames: Sequence[RoundFrame]) -> list[BoxSet]:
    """Round-0 labels: the merged seeker boxes alone."""
    return [merge(fr, None) for fr in frames]


def base_calibrated_threshold(preds: Sequence[BoxSet], frames: Sequence[RoundFrame],
                              base_ids: Sequence[int], precision: float, match_dist: float) -> float:
    """Lowest score ``t`` at which the base-class predictions scoring ``>= t``
    reach ``precision`` against the base GT of ``frames`` (class-aware, BEV
    centre distance ``<= match_dist`` m, greedy by descending score per frame
    and class); ``inf`` when no ``t`` does (or there is no base prediction)."""
    return base_calibration(preds, frames, base_ids, precision, match_dist)[0]


def base_calibration(preds: Sequence[BoxSet], frames: Sequence[RoundFrame],
                     base_ids: Sequence[int], precision: float,
                     match_dist: float) -> tuple[float, int, float | None]:
    """`base_calibrated_threshold` and what explains it: ``(threshold, number of base
    predictions, the best precision any threshold reaches (None without predictions))``."""
    scores: list[NDArray[np.float64]] = []
    hits: list[NDArray[np.bool_]] = []
    for p, fr in zip(preds, frames, strict=True):
        for c in base_ids:
            sel = np.flatnonzero(p.labels == c)
            if len(sel) == 0:
                continue
            sel = sel[np.argsort(-p.scores[sel], kind="stable")]
            gt = fr.base.boxes[fr.base.labels == c, :2]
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
        return math.inf, 0, None
    s = np.concatenate(scores)
    order = np.argsort(-s, kind="stable")
    s, tp = s[order], np.concatenate(hits)[order]
    prec = np.cumsum(tp) / np.arange(1, len(s) + 1)
    last = np.append(s[1:] != s[:-1], True)  # a threshold takes all predictions tied at it
    ok = np.flatnonzero((prec >= precision) & last)
    best = float(prec[last].max())
    return (float(s[ok[-1]]) if len(ok) else math.inf), len(s), best


@dataclass
class RoundResult:
    """`relabel_round`'s output: the new labels per frame and a log record."""

    labels: list[BoxSet]
    info: dict[str, Any] = field(default_factory=dict)


def relabel_round(preds: Sequence[BoxSet], frames: Sequence[RoundFrame], ema: dict[int, float],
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
    n_base, best_prec = 0, None
    if cfg.base_precision is not None:
        t_base, n_base, best_prec = base_calibration(preds, frames, cfg.base_ids, cfg.base_precision,
                                                     cfg.calib_match_dist)
    labels: list[BoxSet] = []
    n_pred = n_kept = 0
    top = -math.inf  # the best novel score, to say how far the thresholds are from it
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
        if len(sel):
            top = max(top, float(p.scores[sel].max()))
        n_pred += len(sel)
        n_kept += len(kept)
        lab = merge(fr, p.select(kept))
        labels.append(lab)
        offer = (lab.source == int(Source.DETECTOR)) | (not seeker_in_bank)
        if offer.any():
            bank.admit(points(i), lab.boxes[offer], lab.labels[offer], lab.scores[offer],
                       lab.source[offer], frame_id=fr.frame_id)

    def name(c: int) -> str | int:
        return class_names[c] if class_names is not None else c

    info = {"novel_predictions": n_pred, "novel_kept": n_kept,
            "novel_max_score": round(top, 5) if n_pred else None,
            "ema": {name(c): round(v, 5) for c, v in ema.items()},
            "min_score": cfg.min_score,
            "base_precision": cfg.base_precision,
            # inf when no score reaches base_precision: JSON writers turn it into null
            "base_threshold": None if cfg.base_precision is None else round(t_base, 5),
            "base_predictions": n_base,
            "base_best_precision": None if best_prec is None else round(best_prec, 5),
            "effective_threshold": {name(c): round(max(v, cfg.min_score, t_base), 5)
                                    for c, v in ema.items()},
            "n_detector_labels": int(sum((lab.source == int(Source.DETECTOR)).sum() for lab in labels)),
            "n_seeker_labels": int(sum((lab.source == int(Source.SEEKER)).sum() for lab in labels)),
            "bank": {name(c): len(q) for c, q in bank.queues().items()}}
    return RoundResult(labels, info)


def inert_round(info: Mapping[str, Any]) -> str | None:
    """What a round's record (`RoundResult.info`) says when its detector added no
    pseudo-label, with the numbers: which threshold let nothing through, or that there
    was nothing to let through; None when some prediction was kept."""
    n_pred, n_kept = int(info.get("novel_predictions", 0)), int(info.get("novel_kept", 0))
    if n_kept:
        return None
    n_seek = info.get("n_seeker_labels")
    tail = (f"; training goes on with the {n_seek} seeker label(s) alone" if n_seek is not None else "")
    if n_pred == 0:
        return "self-training adds nothing this round: the detector predicted no novel-class object" + tail
    t_base = info.get("base_threshold")
    top = info.get("novel_max_score")
    why: list[str] = []
    if t_base is not None and not math.isfinite(float(t_base)):
        n_base, best = info.get("base_predictions", 0), info.get("base_best_precision")
        if not n_base:
            why.append(f"the base-calibrated threshold is infinite: no base-class prediction to reach "
                       f"precision {info.get('base_precision')} with")
        else:
            why.append(f"the base-calibrated threshold is infinite: the {n_base} base-class predictions "
                       f"reach precision {best} at best, short of base_precision "
                       f"{info.get('base_precision')} (lower it, or set it to null for the authors' rule)")
    else:
        eff = info.get("effective_threshold") or {}
        lo = min((float(v) for v in eff.values()), default=None)
        if lo is not None:
            why.append(f"the lowest effective threshold is {lo:g} (max of EMA, min_score "
                       f"{info.get('min_score')}, base threshold {t_base})")
    if top is not None:
        why.append(f"the best novel score is {float(top):g}")
    return (f"self-training adds nothing this round: none of the {n_pred} novel-class predictions "
            f"passes its threshold ({'; '.join(why)})" + tail)


@dataclass
class SelfTrainState:
    """What self-training carries from one round to the next.

    Attributes:
        bank: the `MemoryBank` the rounds feed (and the Remote Propagator reads).
        ema: per novel class index, the EMA threshold (absent: not started, so
            ``min_score``).
        seeker_in_bank: the seeker boxes were offered to this bank lifetime already.
    """

    bank: MemoryBank
    ema: dict[int, float] = field(default_factory=dict)
    seeker_in_bank: bool = False

    def start_round(self) -> None:
        """A new bank lifetime (`MemoryBank.on_epoch_start`): a bank that resets each
        epoch (``BankConfig.reference``) starts empty, and then the EMA restarts and the
        seeker boxes are offered again."""
        self.bank.on_epoch_start()
        if self.bank.config.reset_each_epoch:
            self.ema.clear()
            self.seeker_in_bank = False

    def relabel(self, preds: Sequence[BoxSet], frames: Sequence[RoundFrame], cfg: RelabelConfig,
                points: Callable[[int], NDArray[Any]],
                class_names: Sequence[str] | None = None) -> RoundResult:
        """One round (`start_round`, then `relabel_round` on this state): the EMA is
        updated, the bank fed, and the seeker boxes count as offered afterwards."""
        self.start_round()
        res = relabel_round(preds, frames, self.ema, self.bank, self.seeker_in_bank, cfg, points,
                            class_names)
        self.seeker_in_bank = True
        return res

    def ema_by_name(self, classes: Sequence[str]) -> dict[str, float]:
        """The EMA thresholds keyed by class name (``fnp relabel``'s state file)."""
        return {classes[c]: v for c, v in self.ema.items()}

    @staticmethod
    def ema_from_names(ema: Mapping[str, float], classes: Sequence[str]) -> dict[int, float]:
        """Inverse of `ema_by_name`. ValueError naming the class for a class not in
        ``classes`` or a value that is not a finite number (a NaN threshold would
        keep or drop every pseudo-label)."""
        if not isinstance(ema, Mapping):
            raise ValueError(f"ema: expected an object of class -> value, got {type(ema).__name__}")
        idx = {c: i for i, c in enumerate(classes)}
        out = {}
        for k, v in ema.items():
            if k not in idx:
                raise ValueError(f"ema[{k!r}]: not one of the classes {list(classes)}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"ema[{k!r}]: expected a finite number, got {v!r}")
            out[idx[k]] = float(v)
        return out
