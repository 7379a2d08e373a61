"""Detection metrics: KITTI AP (R11/R40), nuScenes AP/TP errors, AP_B/AP_N, AR_N, range recall.

Pure numpy over per-frame arrays; the IoUs come from fnp's kernels (``fnp.iou_2d``,
``fnp.iou_bev``, ``fnp.iou_3d``). Boxes are (M, 7) ``[x, y, z, dx, dy, dz, heading]`` in the
LiDAR frame, metres / radians, (x, y, z) the box centre (extra columns, e.g. nuScenes
velocities, are allowed and ignored). 2D boxes are (K, 4) ``[x1, y1, x2, y2]`` pixels.
All AP / recall values are fractions in [0, 1]; the ``format()`` tables print percent.

KITTI (:func:`kitti_eval`) follows OpenPCDet's ``kitti_object_eval_python/eval.py``:

* ``clean_data``: a GT of the evaluated class is ignored at difficulty d when
  ``occluded > MAX_OCCLUSION[d]``, ``truncated > MAX_TRUNCATION[d]`` or
  ``y2 - y1 <= MIN_HEIGHT[d]`` (levels cumulative). Van is an ignored GT for Car,
  Person_sitting for Pedestrian. Detections of the class with ``y2 - y1 < MIN_HEIGHT[d]`` are
  ignored; so is *any* detection (whatever its name) that small, exactly as in the original
  code, where it may absorb a GT without counting.
* ``compute_statistics_jit``: greedy per GT in GT order; a detection needs IoU ``> min_overlap``
  and must be unassigned. While collecting score thresholds the highest-scoring candidate wins;
  while counting TP/FP at a threshold the highest-IoU non-ignored candidate wins (the first
  ignored candidate only if there is none). DontCare regions (intersection over the detection's
  own 2D area ``> min_overlap``) remove unassigned detections from the FPs; as in the Python
  port this is applied only to the 2D ``bbox`` metric (``dontcare_all_metrics=True`` applies it
  to BEV/3D too, as the C++ devkit does).
* ``get_thresholds`` with 41 samples; precision/recall at each threshold, then
  ``prec[i] = max(prec[i:])``; R11 = ``mean(prec[0::4])`` (11 values), R40 =
  ``sum(prec[1:]) / 40``. As in the original, a class with fewer than ~80 valid GT gets fewer
  than 41 thresholds (one per TP while a TP moves recall by more than 1/40) and the missing
  positions count as precision 0: 4 perfectly detected GT give R40 = 3/40.
* Where a threshold has no counted detection (every active one absorbed by ignored GT) its
  precision is taken as 0 (the original divides 0 / 0).

nuScenes (:func:`nuscenes_eval`) follows nuscenes-devkit ``detection_cvpr_2019``
(``algo.accumulate``, ``calc_ap``, ``calc_tp``, ``filter_eval_boxes``) minus the bike-rack
filter, velocity (AVE) and attributes (AAE). Its NDS variant is::

    nds_no_vel_attr = (5 * mAP + sum_{m in (mATE, mASE, mAOE)} max(0, 1 - m)) / 8

i.e. the devkit's ``(mean_ap_weight * mAP + sum tp_scores) / (mean_ap_weight + n_tp)`` with
only three TP metrics. It is *not* comparable with the official 10-weight NDS.

AR_N (:func:`ar_novel`) is the authors' class-agnostic novel-class recall
(``generate_recall_record``): a novel GT counts as recalled if ANY prediction, of any label,
has 3D IoU ``> t``; t in (0.3, 0.5, 0.7). fnp calls the **mean over the three thresholds**
"AR_N" and always reports the three recalls too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import fnp

__all__ = [
    "DIFFICULTIES",
    "DetBoxes",
    "GTBoxes",
    "KITTI_CLASSES",
    "KITTI_OVERLAPS",
    "KittiDet",
    "KittiGT",
    "KittiResult",
    "MAX_OCCLUSION",
    "MAX_TRUNCATION",
    "MIN_HEIGHT",
    "NUSC_CLASSES",
    "NUSC_CLASS_RANGE",
    "NuscMetricData",
    "NuscResult",
    "RangeRecallResult",
    "RecallResult",
    "SPLITS",
    "SplitAPResult",
    "ar_novel",
    "class_agnostic_recall",
    "kitti_ap_r11",
    "kitti_ap_r40",
    "kitti_eval",
    "kitti_thresholds",
    "nusc_accumulate",
    "nusc_calc_ap",
    "nusc_calc_tp",
    "nusc_filter",
    "nuscenes_eval",
    "recall_by_range",
    "split_ap",
]

F64 = NDArray[np.float64]

# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------


def _names(x: ArrayLike) -> NDArray[np.str_]:
    a = np.asarray(x, dtype=str)
    return a.reshape(-1)


def _rows(x: ArrayLike | None, n: int, width: int, what: str) -> F64:
    if x is None:
        return np.zeros((n, width))
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0 and n == 0:
        return np.zeros((0, a.shape[-1] if a.ndim == 2 else width))
    a = a.reshape(n, -1)
    if a.shape[1] < width:
        raise ValueError(f"{what}: expected (N, >={width}), got {a.shape}")
    return a


def _vec(x: ArrayLike | None, n: int, what: str, fill: float = 0.0) -> F64:
    if x is None:
        return np.full(n, fill)
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape[0] != n:
        raise ValueError(f"{what}: expected ({n},), got {a.shape}")
    return a


@dataclass
class KittiGT:
    """One frame of KITTI ground truth (DontCare rows included).

    names: (M,) str, KITTI types ("Car", "Van", "DontCare", ...).
    boxes2d: (M, 4) float ``[x1, y1, x2, y2]`` image pixels.
    boxes: (M, 7) float LiDAR boxes (values of DontCare rows are never used).
    truncated: (M,) float in [0, 1]; occluded: (M,) int 0..3.
    """

    names: Any
    boxes2d: Any
    boxes: Any = None
    truncated: Any = None
    occluded: Any = None

    def __post_init__(self) -> None:
        self.names = _names(self.names)
        m = len(self.names)
        self.boxes2d = _rows(self.boxes2d, m, 4, "boxes2d")
        self.boxes = _rows(self.boxes, m, 7, "boxes")
        self.truncated = _vec(self.truncated, m, "truncated")
        self.occluded = _vec(self.occluded, m, "occluded")


@dataclass
class KittiDet:
    """One frame of KITTI-style detections.

    names: (N,) str; boxes2d: (N, 4) pixels; boxes: (N, 7) LiDAR boxes; scores: (N,) float.
    """

    names: Any
    boxes2d: Any
    boxes: Any = None
    scores: Any = None

    def __post_init__(self) -> None:
        self.names = _names(self.names)
        n = len(self.names)
        self.boxes2d = _rows(self.boxes2d, n, 4, "boxes2d")
        self.boxes = _rows(self.boxes, n, 7, "boxes")
        self.scores = _vec(self.scores, n, "scores")


@dataclass
class GTBoxes:
    """One frame of 3D ground truth (nuScenes-style).

    names: (M,) str class names; boxes: (M, >=7) LiDAR/ego boxes (extra columns ignored).
    num_pts: (M,) int points inside each box, or None (unknown: nothing is dropped).
    ego_dist: (M,) float metres from the ego vehicle, or None (``hypot(x, y)`` of the box).
    """

    names: Any
    boxes: Any
    num_pts: Any = None
    ego_dist: Any = None

    def __post_init__(self) -> None:
        self.names = _names(self.names)
        m = len(self.names)
        self.boxes = _rows(self.boxes, m, 7, "boxes")
        self.num_pts = None if self.num_pts is None else _vec(self.num_pts, m, "num_pts")
        self.ego_dist = (
            np.hypot(self.boxes[:, 0], self.boxes[:, 1])
            if self.ego_dist is None
            else _vec(self.ego_dist, m, "ego_dist")
        )


@dataclass
class DetBoxes:
    """One frame of 3D predictions.

    names: (N,) str; boxes: (N, >=7); scores: (N,) float; ego_dist: (N,) metres or None
    (``hypot(x, y)``).
    """

    names: Any
    boxes: Any
    scores: Any = None
    ego_dist: Any = None

    def __post_init__(self) -> None:
        self.names = _names(self.names)
        n = len(self.names)
        self.boxes = _rows(self.boxes, n, 7, "boxes")
        self.scores = _vec(self.scores, n, "scores", fill=1.0)
        self.ego_dist = (
            np.hypot(self.boxes[:, 0], self.boxes[:, 1])
            if self.ego_dist is None
            else _vec(self.ego_dist, n, "ego_dist")
        )


def _coerce(x: Any, cls: type) -> Any:
    if isinstance(x, cls):
        return x
    if isinstance(x, Mapping):
        return cls(**x)
    raise TypeError(f"expected {cls.__name__} or a mapping, got {type(x).__name__}")


def _pct(x: float) -> str:
    return "   nan" if not np.isfinite(x) else f"{100.0 * x:6.2f}"


# ---------------------------------------------------------------------------------------------
# KITTI
# ---------------------------------------------------------------------------------------------

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist", "Van", "Person_sitting", "Truck")
DIFFICULTIES = ("Easy", "Moderate", "Hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
KITTI_METRICS = ("bbox", "bev", "3d")

#: min IoU per overlap set, class and metric (``get_official_eval_result``'s overlap_0_7 /
#: overlap_0_5), as ``{set: {class: (bbox, bev, 3d)}}``.
KITTI_OVERLAPS: dict[str, dict[str, tuple[float, float, float]]] = {
    "strict": {
        "Car": (0.7, 0.7, 0.7),
        "Pedestrian": (0.5, 0.5, 0.5),
        "Cyclist": (0.5, 0.5, 0.5),
        "Van": (0.7, 0.7, 0.7),
        "Person_sitting": (0.5, 0.5, 0.5),
        "Truck": (0.7, 0.7, 0.7),
    },
    "loose": {
        "Car": (0.7, 0.5, 0.5),
        "Pedestrian": (0.5, 0.25, 0.25),
        "Cyclist": (0.5, 0.25, 0.25),
        "Van": (0.7, 0.5, 0.5),
        "Person_sitting": (0.5, 0.25, 0.25),
        "Truck": (0.5, 0.5, 0.5),
    },
}

_NEIGHBOUR = {"car": "van", "pedestrian": "person_sitting"}


def kitti_thresholds(scores: ArrayLike, num_gt: int, num_sample_pts: int = 41) -> F64:
    """Score thresholds at ~evenly spaced recalls (OpenPCDet ``get_thresholds``).

    scores: (T,) scores of the true positives over the whole set; num_gt: valid GT count.
    Returns (<= num_sample_pts,) float64 thresholds, descending.
    """
    s = np.sort(np.asarray(scores, dtype=np.float64).reshape(-1))[::-1]
    out: list[float] = []
    if num_gt <= 0:
        return np.zeros(0)
    current = 0.0
    n = len(s)
    for i in range(n):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < n - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < n - 1:
            continue
        out.append(float(s[i]))
        current += 1.0 / (num_sample_pts - 1.0)
    return np.asarray(out, dtype=np.float64)


def kitti_ap_r11(precision: ArrayLike) -> F64:
    """R11 AP from (..., 41) interpolated precision: mean of positions 0, 4, ..., 40."""
    p = np.asarray(precision, dtype=np.float64)
    return np.asarray(p[..., ::4].sum(axis=-1) / 11.0)


def kitti_ap_r40(precision: ArrayLike) -> F64:
    """R40 AP from (..., 41) interpolated precision: mean of positions 1..40 (skips recall 0)."""
    p = np.asarray(precision, dtype=np.float64)
    return np.asarray(p[..., 1:].sum(axis=-1) / 40.0)


def _dc_overlap(det2d: F64, dc2d: F64) -> F64:
    """(N, 4), (K, 4) -> (N, K) intersection over the detection's own area (criterion 0)."""
    if len(det2d) == 0 or len(dc2d) == 0:
        return np.zeros((len(det2d), len(dc2d)))
    iw = np.minimum(det2d[:, None, 2], dc2d[None, :, 2]) - np.maximum(
        det2d[:, None, 0], dc2d[None, :, 0]
    )
    ih = np.minimum(det2d[:, None, 3], dc2d[None, :, 3]) - np.maximum(
        det2d[:, None, 1], dc2d[None, :, 1]
    )
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    area = ((det2d[:, 2] - det2d[:, 0]) * (det2d[:, 3] - det2d[:, 1]))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inter > 0, inter / area, 0.0)


def _kitti_clean(
    gt: KittiGT, det: KittiDet, cls: str, diff: int
) -> tuple[NDArray[np.int8], NDArray[np.int8], int]:
    """``clean_data``: (M,) GT flags and (N,) det flags (0 valid, 1 ignored, -1 other), #valid."""
    c = cls.lower()
    gn = np.char.lower(gt.names)
    height = gt.boxes2d[:, 3] - gt.boxes2d[:, 1]
    valid = gn == c
    neighbour = gn == _NEIGHBOUR.get(c, "\0")
    hard = (
        (gt.occluded > MAX_OCCLUSION[diff])
        | (gt.truncated > MAX_TRUNCATION[diff])
        | (height <= MIN_HEIGHT[diff])
    )
    ig_gt = np.full(len(gn), -1, dtype=np.int8)
    ig_gt[neighbour | (valid & hard)] = 1
    ig_gt[valid & ~hard] = 0
    dn = np.char.lower(det.names)
    dh = np.abs(det.boxes2d[:, 3] - det.boxes2d[:, 1])
    ig_det = np.where(dn == c, 0, -1).astype(np.int8)
    ig_det[dh < MIN_HEIGHT[diff]] = 1
    return ig_gt, ig_det, int((valid & ~hard).sum())


def _tp_scores(ov: F64, ig_gt: NDArray[np.int8], ig_det: NDArray[np.int8], scores: F64,
               min_ov: float) -> list[float]:
    """compute_statistics_jit with compute_fp=False: scores of the TPs (highest score wins)."""
    out: list[float] = []
    n = len(scores)
    if n == 0:
        return out
    assigned = np.zeros(n, dtype=bool)
    for i in np.flatnonzero(ig_gt != -1):
        cand = ~assigned & (ov[:, i] > min_ov)
        if not cand.any():
            continue
        j = int(np.argmax(np.where(cand, scores, -np.inf)))
        assigned[j] = True
        if ig_gt[i] == 0 and ig_det[j] == 0:
            out.append(float(scores[j]))
    return out


def _counts(ov: F64, ig_gt: NDArray[np.int8], ig_det: NDArray[np.int8], scores: F64,
            in_dc: NDArray[np.bool_] | None, min_ov: float, thr: F64) -> NDArray[np.int64]:
    """compute_statistics_jit with compute_fp=True at all thresholds at once -> (K, 3) tp/fp/fn.

    Rows of ``ov``/``scores`` are the frame's detections with ig_det != -1 only.
    """
    k, n = len(thr), len(scores)
    out = np.zeros((k, 3), dtype=np.int64)
    active = scores[None, :] >= thr[:, None]  # (K, N)
    assigned = np.zeros((k, n), dtype=bool)
    rows = np.arange(k)
    is0 = ig_det == 0
    for i in np.flatnonzero(ig_gt != -1):
        if n == 0:
            if ig_gt[i] == 0:
                out[:, 2] += 1
            continue
        c = active & ~assigned & (ov[:, i] > min_ov)[None, :]
        c0 = c & is0[None, :]
        c1 = c & ~is0[None, :]
        has0 = c0.any(axis=1)
        found = has0 | c1.any(axis=1)
        j0 = np.argmax(np.where(c0, ov[:, i][None, :], -np.inf), axis=1)
        j1 = np.argmax(c1, axis=1)
        j = np.where(has0, j0, j1)
        if ig_gt[i] == 0:
            out[:, 0] += has0
            out[:, 2] += ~found
        assigned[rows[found], j[found]] = True
    free = active & ~assigned & is0[None, :]
    if in_dc is not None:
        free &= ~in_dc[None, :]
    out[:, 1] = free.sum(axis=1)
    return out


def _kitti_overlaps(gt: KittiGT, det: KittiDet, metric: str) -> F64:
    """(N_det, M_gt) IoU for one metric; DontCare columns are 0 (their boxes are never used)."""
    ov = np.zeros((len(det.names), len(gt.names)))
    keep = np.flatnonzero(gt.names != "DontCare")
    if len(keep) == 0 or len(det.names) == 0:
        return ov
    if metric == "bbox":
        ov[:, keep] = fnp.iou_2d(det.boxes2d, gt.boxes2d[keep])
    elif metric == "bev":
        ov[:, keep] = fnp.iou_bev(det.boxes[:, :7], gt.boxes[keep, :7])
    elif metric == "3d":
        ov[:, keep] = fnp.iou_3d(det.boxes[:, :7], gt.boxes[keep, :7])
    else:
        raise ValueError(f"unknown metric {metric!r}; expected one of {KITTI_METRICS}")
    return ov


@dataclass
class KittiResult:
    """KITTI AP for classes x metrics x difficulties.

    precision, recall: (C, Mt, D, 41) interpolated curves at the 41 sampled thresholds.
    ap_r40, ap_r11: (C, Mt, D) fractions. min_overlaps: (C, Mt). num_valid_gt: (C, D).
    """

    classes: tuple[str, ...]
    metrics: tuple[str, ...]
    difficulties: tuple[str, ...]
    min_overlaps: F64
    precision: F64
    recall: F64
    ap_r40: F64
    ap_r11: F64
    num_valid_gt: NDArray[np.int64]

    def ap(self, cls: str, metric: str = "3d", difficulty: str = "Moderate",
           r40: bool = True) -> float:
        """One AP value (fraction)."""
        c = self.classes.index(cls)
        m = self.metrics.index(metric)
        d = self.difficulties.index(difficulty)
        return float((self.ap_r40 if r40 else self.ap_r11)[c, m, d])

    def format(self) -> str:
        """OpenPCDet-like table, AP in percent, R11 then R40."""
        lines = []
        hdr = "  ".join(f"{d:>8}" for d in self.difficulties)
        for c, cls in enumerate(self.classes):
            for name, arr in (("AP_R11", self.ap_r11), ("AP_R40", self.ap_r40)):
                ovs = ", ".join(f"{o:.2f}" for o in self.min_overlaps[c])
                lines.append(f"{cls} {name} @ {ovs}   ({hdr})")
                for m, met in enumerate(self.metrics):
                    vals = "  ".join(f"{_pct(float(v)):>8}" for v in arr[c, m])
                    lines.append(f"  {met:<5} {vals}")
        return "\n".join(lines)


def kitti_eval(
    gts: Sequence[KittiGT | Mapping[str, Any]],
    dets: Sequence[KittiDet | Mapping[str, Any]],
    classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
    metrics: Sequence[str] = KITTI_METRICS,
    overlaps: str | Mapping[str, Sequence[float]] = "strict",
    difficulties: Sequence[int] = (0, 1, 2),
    dontcare_all_metrics: bool = False,
) -> KittiResult:
    """KITTI AP (R11 and R40) as OpenPCDet's kitti_object_eval_python computes it.

    gts, dets: per-frame :class:`KittiGT` / :class:`KittiDet` (or mappings of their fields),
    same length and order. classes: KITTI names evaluated. metrics: subset of
    ("bbox", "bev", "3d"). overlaps: "strict" (Car 0.7 / Ped 0.5 / Cyc 0.5), "loose", or
    ``{class: (bbox, bev, 3d)}`` min IoU (a match needs IoU strictly greater). difficulties:
    indices into ("Easy", "Moderate", "Hard"). dontcare_all_metrics: apply the DontCare
    ignore to BEV/3D as well (the Python port only applies it to bbox).
    """
    if len(gts) != len(dets):
        raise ValueError(f"{len(gts)} GT frames but {len(dets)} detection frames")
    g_list = [_coerce(g, KittiGT) for g in gts]
    d_list = [_coerce(d, KittiDet) for d in dets]
    table = KITTI_OVERLAPS[overlaps] if isinstance(overlaps, str) else overlaps
    metrics = tuple(metrics)
    classes = tuple(classes)
    diffs = tuple(int(d) for d in difficulties)
    c_n, m_n, d_n = len(classes), len(metrics), len(diffs)
    prec = np.zeros((c_n, m_n, d_n, 41))
    rec = np.zeros((c_n, m_n, d_n, 41))
    nvalid = np.zeros((c_n, d_n), dtype=np.int64)
    min_ovs = np.array(
        [[float(table[c][KITTI_METRICS.index(m)]) for m in metrics] for c in classes]
    ).reshape(c_n, m_n)
    for mi, met in enumerate(metrics):
        ovs = [_kitti_overlaps(g, d, met) for g, d in zip(g_list, d_list, strict=True)]
        use_dc = met == "bbox" or dontcare_all_metrics
        dc_ov = [
            _dc_overlap(d.boxes2d, g.boxes2d[g.names == "DontCare"]) if use_dc else None
            for g, d in zip(g_list, d_list, strict=True)
        ]
        for ci, cls in enumerate(classes):
            min_ov = float(min_ovs[ci, mi])
            for di, diff in enumerate(diffs):
                frames = []
                total_valid = 0
                tps: list[float] = []
                for f, (g, d) in enumerate(zip(g_list, d_list, strict=True)):
                    ig_gt, ig_det, nv = _kitti_clean(g, d, cls, diff)
                    total_valid += nv
                    keep = np.flatnonzero(ig_det != -1)
                    ov = ovs[f][keep]
                    sc = d.scores[keep]
                    igd = ig_det[keep]
                    dco = dc_ov[f]
                    in_dc = None if dco is None else (dco[keep] > min_ov).any(axis=1)
                    frames.append((ov, ig_gt, igd, sc, in_dc))
                    tps += _tp_scores(ov, ig_gt, igd, sc, min_ov)
                nvalid[ci, di] = total_valid
                thr = kitti_thresholds(tps, total_valid) if total_valid > 0 else np.zeros(0)
                if len(thr) == 0:
                    continue
                pr = np.zeros((len(thr), 3), dtype=np.int64)
                for ov, ig_gt, igd, sc, in_dc in frames:
                    if len(sc) == 0 and not (ig_gt == 0).any():
                        continue
                    pr += _counts(ov, ig_gt, igd, sc, in_dc, min_ov, thr)
                tp, fp, fn = pr[:, 0].astype(float), pr[:, 1].astype(float), pr[:, 2]
                with np.errstate(divide="ignore", invalid="ignore"):
                    p = np.where(tp + fp > 0, tp / (tp + fp), 0.0)
                    r = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
                k = len(thr)
                prec[ci, mi, di, :k] = np.maximum.accumulate(p[::-1])[::-1]
                rec[ci, mi, di, :k] = np.maximum.accumulate(r[::-1])[::-1]
    return KittiResult(
        classes=classes,
        metrics=metrics,
        difficulties=tuple(DIFFICULTIES[d] for d in diffs),
        min_overlaps=min_ovs,
        precision=prec,
        recall=rec,
        ap_r40=kitti_ap_r40(prec),
        ap_r11=kitti_ap_r11(prec),
        num_valid_gt=nvalid,
    )


# ---------------------------------------------------------------------------------------------
# nuScenes
# ---------------------------------------------------------------------------------------------

NUSC_CLASSES = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)

#: detection_cvpr_2019 ``class_range``: metres of ego distance (2D), kept if strictly below.
NUSC_CLASS_RANGE: dict[str, float] = {
    "car": 50.0,
    "truck": 50.0,
    "bus": 50.0,
    "trailer": 50.0,
    "construction_vehicle": 50.0,
    "pedestrian": 40.0,
    "motorcycle": 40.0,
    "bicycle": 40.0,
    "traffic_cone": 30.0,
    "barrier": 30.0,
}

NUSC_DIST_THS = (0.5, 1.0, 2.0, 4.0)
NUSC_TP_METRICS = ("trans_err", "scale_err", "orient_err")
_NELEM = 101


@dataclass
class NuscMetricData:
    """The devkit's DetectionMetricData without vel/attr: all fields (101,) float64.

    recall: linspace(0, 1, 101); precision and confidence interpolated at those recalls;
    trans_err (m), scale_err (1 - IoU), orient_err (rad): cumulative means re-sampled there.
    """

    recall: F64
    precision: F64
    confidence: F64
    trans_err: F64
    scale_err: F64
    orient_err: F64

    @classmethod
    def no_predictions(cls) -> NuscMetricData:
        """No matches: precision 0, confidence 0, errors 1 (the devkit's convention)."""
        return cls(
            recall=np.linspace(0, 1, _NELEM),
            precision=np.zeros(_NELEM),
            confidence=np.zeros(_NELEM),
            trans_err=np.ones(_NELEM),
            scale_err=np.ones(_NELEM),
            orient_err=np.ones(_NELEM),
        )

    @property
    def max_recall_ind(self) -> int:
        """Index of the last non-zero confidence (0 if none)."""
        nz = np.flatnonzero(self.confidence)
        return int(nz[-1]) if len(nz) else 0


def _angle_diff(x: F64, y: F64, period: float) -> F64:
    """Signed smallest difference x - y under ``period`` (devkit ``angle_diff``), radians."""
    d = (x - y + period / 2) % period - period / 2
    return np.where(d > np.pi, d - 2 * np.pi, d)


def _cummean(x: F64) -> F64:
    if len(x) == 0 or np.isnan(x).all():
        return np.ones(len(x))
    s = np.nancumsum(x)
    c = np.cumsum(~np.isnan(x))
    return np.divide(s, c, out=np.zeros_like(s), where=c != 0)


def nusc_filter(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    class_range: Mapping[str, float] = NUSC_CLASS_RANGE,
) -> tuple[list[GTBoxes], list[DetBoxes]]:
    """devkit ``filter_eval_boxes`` without the bike-rack step.

    Keeps a box when ``ego_dist < class_range[name]`` (names not in class_range are kept);
    then drops GT with ``num_pts == 0`` (when num_pts is given). Predictions are not
    point-filtered. Returns new per-frame lists.
    """
    out_g: list[GTBoxes] = []
    out_d: list[DetBoxes] = []
    for g0 in gts:
        g = _coerce(g0, GTBoxes)
        rng = np.array([class_range.get(str(n), np.inf) for n in g.names])
        keep = g.ego_dist < rng if len(g.names) else np.zeros(0, dtype=bool)
        if g.num_pts is not None:
            keep &= g.num_pts != 0
        out_g.append(
            GTBoxes(
                g.names[keep],
                g.boxes[keep],
                None if g.num_pts is None else g.num_pts[keep],
                g.ego_dist[keep],
            )
        )
    for d0 in dets:
        d = _coerce(d0, DetBoxes)
        rng = np.array([class_range.get(str(n), np.inf) for n in d.names])
        keep = d.ego_dist < rng if len(d.names) else np.zeros(0, dtype=bool)
        out_d.append(DetBoxes(d.names[keep], d.boxes[keep], d.scores[keep], d.ego_dist[keep]))
    return out_g, out_d


def nusc_accumulate(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    class_name: str,
    dist_th: float,
) -> NuscMetricData:
    """devkit ``accumulate`` with ``center_distance`` on already filtered frames.

    Predictions of ``class_name`` over all frames are taken by descending score (ties: the
    later one in frame-then-row order first, as the devkit's sort); each matches the
    unmatched GT of the class in its frame with the smallest BEV centre distance (first on
    ties) when that distance is ``< dist_th`` metres.
    """
    g_list = [_coerce(g, GTBoxes) for g in gts]
    d_list = [_coerce(d, DetBoxes) for d in dets]
    if len(g_list) != len(d_list):
        raise ValueError(f"{len(g_list)} GT frames but {len(d_list)} prediction frames")
    period = np.pi if class_name == "barrier" else 2 * np.pi
    npos = 0
    sc_all, tp_all = [], []
    err_all = []
    for g, d in zip(g_list, d_list, strict=True):
        gb = g.boxes[g.names == class_name]
        pm = np.flatnonzero(d.names == class_name)
        npos += len(gb)
        if len(pm) == 0:
            continue
        pb = d.boxes[pm]
        sc = d.scores[pm]
        tp = np.zeros(len(pm), dtype=bool)
        err = np.full((len(pm), 3), np.nan)
        if len(gb):
            dist = np.hypot(pb[:, None, 0] - gb[None, :, 0], pb[:, None, 1] - gb[None, :, 1])
            reach = (dist < dist_th).any(axis=1)
            taken = np.zeros(len(gb), dtype=bool)
            idx = np.arange(len(pm))
            for p in np.lexsort((idx, sc))[::-1]:
                if not reach[p]:
                    continue
                dd = np.where(taken, np.inf, dist[p])
                j = int(np.argmin(dd))
                if dd[j] < dist_th:
                    taken[j] = True
                    tp[p] = True
                    s_p, s_g = pb[p, 3:6], gb[j, 3:6]
                    inter = np.prod(np.minimum(s_p, s_g))
                    iou = inter / (np.prod(s_p) + np.prod(s_g) - inter)
                    yaw = abs(float(_angle_diff(gb[j, 6], pb[p, 6], period)))
                    err[p] = (dist[p, j], 1.0 - iou, yaw)
        sc_all.append(sc)
        tp_all.append(tp)
        err_all.append(err)
    if npos == 0 or not any(t.any() for t in tp_all):
        return NuscMetricData.no_predictions()
    scores = np.concatenate(sc_all)
    tps = np.concatenate(tp_all)
    errs = np.concatenate(err_all)
    order = np.lexsort((np.arange(len(scores)), scores))[::-1]
    scores, tps, errs = scores[order], tps[order], errs[order]
    tp_c = np.cumsum(tps).astype(float)
    fp_c = np.cumsum(~tps).astype(float)
    prec = tp_c / (fp_c + tp_c)
    rec = tp_c / float(npos)
    rec_i = np.linspace(0, 1, _NELEM)
    prec_i = np.interp(rec_i, rec, prec, right=0)
    conf_i = np.interp(rec_i, rec, scores, right=0)
    m_conf = scores[tps]
    res = {}
    for k, name in enumerate(NUSC_TP_METRICS):
        tmp = _cummean(errs[tps, k])
        res[name] = np.interp(conf_i[::-1], m_conf[::-1], tmp[::-1])[::-1]
    return NuscMetricData(
        recall=rec_i, precision=prec_i, confidence=conf_i,
        trans_err=res["trans_err"], scale_err=res["scale_err"], orient_err=res["orient_err"],
    )


def nusc_calc_ap(md: NuscMetricData, min_recall: float = 0.1,
                 min_precision: float = 0.1) -> float:
    """devkit ``calc_ap``: mean of (precision - min_precision)+ over recall bins above
    min_recall, divided by (1 - min_precision). Fraction in [0, 1]."""
    if not 0 <= min_precision < 1 or not 0 <= min_recall <= 1:
        raise ValueError("need 0 <= min_precision < 1 and 0 <= min_recall <= 1")
    p = np.copy(md.precision)[round(100 * min_recall) + 1:]
    p = np.maximum(p - min_precision, 0.0)
    return float(np.mean(p)) / (1.0 - min_precision)


def nusc_calc_tp(md: NuscMetricData, min_recall: float = 0.1,
                 metric_name: str = "trans_err") -> float:
    """devkit ``calc_tp``: mean of the re-sampled cumulative-mean error over the recall bins
    from just above min_recall to the max achieved recall; 1.0 when that range is empty."""
    first = round(100 * min_recall) + 1
    last = md.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first:last + 1]))


@dataclass
class NuscResult:
    """nuScenes detection metrics (no velocity, no attributes).

    ap: (C, T) AP per class and centre-distance threshold; class_ap: (C,) mean over T.
    tp_errors: metric -> (C,) error at dist_th_tp (NaN where the devkit ignores it: cone
    orientation). mean_tp_errors: nanmean over classes. nds_no_vel_attr: see module docs.
    """

    classes: tuple[str, ...]
    dist_ths: tuple[float, ...]
    ap: F64
    class_ap: F64
    mean_ap: float
    tp_errors: dict[str, F64]
    mean_tp_errors: dict[str, float]
    nds_no_vel_attr: float
    nds_formula: str = (
        "nds_no_vel_attr = (5*mAP + sum_{mATE,mASE,mAOE} max(0, 1 - m)) / 8 "
        "(velocity and attributes left out; not the official NDS)"
    )
    metric_data: dict[tuple[str, float], NuscMetricData] = field(default_factory=dict, repr=False)

    def per_class_ap(self) -> dict[str, float]:
        """{class: AP averaged over the distance thresholds}."""
        return {c: float(a) for c, a in zip(self.classes, self.class_ap, strict=True)}

    def format(self) -> str:
        """Per-class table (AP% per threshold, mean AP%, ATE m, ASE, AOE rad) and summary."""
        ths = "".join(f"{'AP@' + format(t, 'g'):>8}" for t in self.dist_ths)
        lines = [f"{'class':<22}{ths}{'AP':>8}{'ATE':>8}{'ASE':>8}{'AOE':>8}"]
        for c, cls in enumerate(self.classes):
            aps = "".join(f"{_pct(float(a)):>8}" for a in self.ap[c])
            errs = "".join(f"{float(self.tp_errors[m][c]):8.3f}" for m in NUSC_TP_METRICS)
            lines.append(f"{cls:<22}{aps}{_pct(float(self.class_ap[c])):>8}{errs}")
        me = self.mean_tp_errors
        lines.append(
            f"mAP {_pct(self.mean_ap)}  mATE {me['trans_err']:.4f}  mASE {me['scale_err']:.4f}"
            f"  mAOE {me['orient_err']:.4f}  NDS(no vel/attr) {_pct(self.nds_no_vel_attr)}"
        )
        lines.append(self.nds_formula)
        return "\n".join(lines)


def nuscenes_eval(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    classes: Sequence[str] = NUSC_CLASSES,
    class_range: Mapping[str, float] | None = NUSC_CLASS_RANGE,
    dist_ths: Sequence[float] = NUSC_DIST_THS,
    dist_th_tp: float = 2.0,
    min_recall: float = 0.1,
    min_precision: float = 0.1,
    mean_ap_weight: float = 5.0,
) -> NuscResult:
    """nuScenes detection AP, mAP, ATE/ASE/AOE and an NDS without velocity/attributes.

    gts, dets: per-frame :class:`GTBoxes` / :class:`DetBoxes` (or mappings), same order.
    class_range: ego-distance limits (metres) applied by :func:`nusc_filter`; None skips the
    filter (and the 0-point GT drop). dist_ths: centre-distance thresholds (m) for AP;
    dist_th_tp: threshold (m) for the TP errors. Errors of classes that never reach
    min_recall are 1; AOE is NaN (ignored) for traffic_cone and uses period pi for barrier.
    """
    if class_range is not None:
        g_list, d_list = nusc_filter(gts, dets, class_range)
    else:
        g_list = [_coerce(g, GTBoxes) for g in gts]
        d_list = [_coerce(d, DetBoxes) for d in dets]
    classes = tuple(classes)
    ths = tuple(float(t) for t in dist_ths)
    mds: dict[tuple[str, float], NuscMetricData] = {}
    ap = np.zeros((len(classes), len(ths)))
    for c, cls in enumerate(classes):
        for t, th in enumerate(ths):
            mds[(cls, th)] = nusc_accumulate(g_list, d_list, cls, th)
            ap[c, t] = nusc_calc_ap(mds[(cls, th)], min_recall, min_precision)
        if float(dist_th_tp) not in ths:
            mds[(cls, float(dist_th_tp))] = nusc_accumulate(g_list, d_list, cls, dist_th_tp)
    tp_err = {m: np.full(len(classes), np.nan) for m in NUSC_TP_METRICS}
    for c, cls in enumerate(classes):
        md = mds[(cls, float(dist_th_tp))]
        for m in NUSC_TP_METRICS:
            if cls == "traffic_cone" and m == "orient_err":
                continue
            tp_err[m][c] = nusc_calc_tp(md, min_recall, m)
    mean_err = {
        m: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        for m, v in tp_err.items()
    }
    class_ap = ap.mean(axis=1) if len(ths) else np.zeros(len(classes))
    mean_ap = float(class_ap.mean()) if len(classes) else float("nan")
    tp_scores = [max(0.0, 1.0 - e) for e in mean_err.values()]
    nds = (mean_ap_weight * mean_ap + float(sum(tp_scores))) / (mean_ap_weight + len(tp_scores))
    return NuscResult(
        classes=classes,
        dist_ths=ths,
        ap=ap,
        class_ap=class_ap,
        mean_ap=mean_ap,
        tp_errors=tp_err,
        mean_tp_errors=mean_err,
        nds_no_vel_attr=float(nds),
        metric_data=mds,
    )


# ---------------------------------------------------------------------------------------------
# Base / novel splits, AP_B / AP_N
# ---------------------------------------------------------------------------------------------

#: The paper's nuScenes splits: name -> (base classes, novel classes).
SPLITS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "setting1": (
        ("car", "construction_vehicle", "trailer", "barrier", "bicycle", "pedestrian"),
        ("truck", "bus", "motorcycle", "traffic_cone"),
    ),
    "setting2": (
        ("car", "bicycle", "pedestrian"),
        ("truck", "bus", "trailer", "construction_vehicle", "motorcycle", "traffic_cone",
         "barrier"),
    ),
    "setting3": ((), NUSC_CLASSES),
}


def _split(split: str | tuple[Iterable[str], Iterable[str]]) -> tuple[str, tuple[str, ...],
                                                                      tuple[str, ...]]:
    if isinstance(split, str):
        base, novel = SPLITS[split]
        return split, base, novel
    return "custom", tuple(split[0]), tuple(split[1])


@dataclass
class SplitAPResult:
    """AP_B / AP_N: plain means of per-class AP (fractions) over the base / novel classes.

    ap_b is NaN when there are no base classes (setting3); mean_ap is over base + novel.
    """

    split: str
    base: tuple[str, ...]
    novel: tuple[str, ...]
    per_class: dict[str, float]
    ap_b: float
    ap_n: float
    mean_ap: float

    def format(self) -> str:
        """Table of per-class AP% marked B/N, then AP_B, AP_N, mAP."""
        lines = [f"split {self.split}"]
        for c in self.base + self.novel:
            tag = "B" if c in self.base else "N"
            lines.append(f"  [{tag}] {c:<22}{_pct(self.per_class[c])}")
        lines.append(
            f"AP_B {_pct(self.ap_b)}  AP_N {_pct(self.ap_n)}  mAP {_pct(self.mean_ap)}"
        )
        return "\n".join(lines)


def split_ap(
    result: NuscResult | Mapping[str, float],
    split: str | tuple[Iterable[str], Iterable[str]] = "setting1",
) -> SplitAPResult:
    """AP_B and AP_N from a :class:`NuscResult` (its class_ap) or a {class: AP} mapping.

    split: a key of :data:`SPLITS` or (base classes, novel classes).
    """
    name, base, novel = _split(split)
    per = result.per_class_ap() if isinstance(result, NuscResult) else dict(result)
    missing = [c for c in base + novel if c not in per]
    if missing:
        raise KeyError(f"no AP for classes {missing}")

    def mean(cs: tuple[str, ...]) -> float:
        return float(np.mean([per[c] for c in cs])) if cs else float("nan")

    return SplitAPResult(
        split=name,
        base=base,
        novel=novel,
        per_class={c: float(per[c]) for c in base + novel},
        ap_b=mean(base),
        ap_n=mean(novel),
        mean_ap=mean(base + novel),
    )


# ---------------------------------------------------------------------------------------------
# Recall (AR_N, range bins)
# ---------------------------------------------------------------------------------------------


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
            lines.append(f"  IoU3D > {t:.2f}: {_pct(float(r))}  ({int(n)}/{self.num_gt})")
        lines.append(f"  AR_N (mean over thresholds): {_pct(self.mean)}")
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
        g, d = _coerce(g0, GTBoxes), _coerce(d0, DetBoxes)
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
    _, _, novel = _split(split)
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
            lines.append(f"{c:<22}" + "".join(f"{_pct(float(r)):>10}" for r in self.per_class[c]))
        lines.append(f"{'all':<22}" + "".join(f"{_pct(float(r)):>10}" for r in self.recall))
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
        g, d = _coerce(g0, GTBoxes), _coerce(d0, DetBoxes)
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
