"""The per-frame KITTI evaluation fnp shipped before the batched one (reference for speed).

A verbatim copy of the former ``fnp.eval`` KITTI code (per-frame ``clean_data``, per-frame
greedy matching vectorised only over the thresholds), kept so that ``benches/bench_eval.py``
can time the batched `fnp.eval.kitti_eval` against it in the same run and check that both
give the same curves, bit for bit. No AOS. Not part of fnp.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import fnp

F64 = NDArray[np.float64]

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


def _coerce(x: Any, cls: type) -> Any:
    if isinstance(x, cls):
        return x
    if isinstance(x, Mapping):
        return cls(**x)
    raise TypeError(f"expected {cls.__name__} or a mapping, got {type(x).__name__}")


def _pct(x: float) -> str:
    return "   nan" if not np.isfinite(x) else f"{100.0 * x:6.2f}"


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


