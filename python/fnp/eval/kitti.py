"""KITTI 3D detection AP (R11 / R40) and AOS, as OpenPCDet's Python port of the devkit.

:func:`kitti_eval` follows OpenPCDet's ``kitti_object_eval_python/eval.py``:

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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import fnp
from fnp.classes import KITTI_EVAL_CLASSES as KITTI_CLASSES
from fnp.eval.frames import F64, KittiDet, KittiGT, coerce, pct

__all__ = [
    "DIFFICULTIES",
    "KITTI_CLASSES",
    "KITTI_METRICS",
    "KITTI_OVERLAPS",
    "KittiResult",
    "MAX_OCCLUSION",
    "MAX_TRUNCATION",
    "MIN_HEIGHT",
    "kitti_ap_r11",
    "kitti_ap_r40",
    "kitti_eval",
    "kitti_thresholds",
]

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


# ---------------------------------------------------------------------------------------------
# The whole set as flat arrays: frame f's rows are [off[f], off[f + 1]).
# ---------------------------------------------------------------------------------------------


@dataclass
class KittiSet:
    """GT and detections of all frames, concatenated (what `kitti_eval` works on).

    g_*: GT rows (names lower-case, boxes2d (G, 4), boxes (G, 7), truncated, occluded, alpha);
    d_*: detection rows (names, boxes2d (D, 4), boxes (D, 7), scores, alpha); g_off / d_off:
    (F + 1,) row offsets per frame; g_frame / d_frame: (G,) / (D,) frame of each row.
    d_alpha is None when a frame lacks alphas (AOS is then not computed).
    """

    g_names: NDArray[np.str_]
    g_box2d: F64
    g_box: F64
    g_trunc: F64
    g_occ: F64
    g_alpha: F64
    g_off: NDArray[np.int64]
    d_names: NDArray[np.str_]
    d_box2d: F64
    d_box: F64
    d_score: F64
    d_alpha: F64 | None
    d_off: NDArray[np.int64]

    @property
    def num_frames(self) -> int:
        """F."""
        return len(self.g_off) - 1

    @property
    def g_frame(self) -> NDArray[np.int64]:
        """(G,) frame index of each GT row."""
        return np.repeat(np.arange(self.num_frames), np.diff(self.g_off))

    @property
    def d_frame(self) -> NDArray[np.int64]:
        """(D,) frame index of each detection row."""
        return np.repeat(np.arange(self.num_frames), np.diff(self.d_off))

    @classmethod
    def from_frames(cls, gts: Sequence[KittiGT], dets: Sequence[KittiDet]) -> KittiSet:
        """Concatenate per-frame `KittiGT` / `KittiDet` (same length and order)."""
        def cat(xs: list[Any], width: int | None = None) -> Any:
            if not xs:
                return np.zeros((0, width) if width else 0)
            return np.concatenate(xs) if width is None else np.concatenate(
                [np.asarray(x, np.float64)[:, :width].reshape(-1, width) for x in xs])

        g_n = [len(g.names) for g in gts]
        d_n = [len(d.names) for d in dets]
        has_alpha = all(d.alpha is not None for d in dets if len(d.names))
        d_alpha = None
        if has_alpha:
            d_alpha = cat([np.asarray(d.alpha if d.alpha is not None else np.zeros(0), np.float64)
                           for d in dets])
            # OpenPCDet computes AOS unless the detections' alphas are the -10 placeholder
            if len(d_alpha) == 0 or bool(np.all(d_alpha == -10)):
                d_alpha = None
        return cls(
            g_names=np.char.lower(cat([g.names for g in gts]).astype(str)),
            g_box2d=cat([g.boxes2d for g in gts], 4),
            g_box=cat([g.boxes for g in gts], 7),
            g_trunc=cat([g.truncated for g in gts]).astype(np.float64),
            g_occ=cat([g.occluded for g in gts]).astype(np.float64),
            g_alpha=cat([np.zeros(len(g.names)) if g.alpha is None else g.alpha for g in gts]
                        ).astype(np.float64),
            g_off=np.concatenate([[0], np.cumsum(g_n)]).astype(np.int64),
            d_names=np.char.lower(cat([d.names for d in dets]).astype(str)),
            d_box2d=cat([d.boxes2d for d in dets], 4),
            d_box=cat([d.boxes for d in dets], 7),
            d_score=cat([d.scores for d in dets]).astype(np.float64),
            d_alpha=d_alpha,
            d_off=np.concatenate([[0], np.cumsum(d_n)]).astype(np.int64),
        )


def valid_boxes2d(b: F64) -> NDArray[np.bool_]:
    """(N,) rows of (N, 4) ``[x1, y1, x2, y2]`` that are finite with x2 > x1 and y2 > y1."""
    return np.isfinite(b).all(axis=1) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])


def valid_boxes3d(b: F64) -> NDArray[np.bool_]:
    """(N,) rows of (N, 7) boxes that are finite with dx, dy, dz > 0."""
    # sizes compared in float32, the precision of the IoU kernels: 1e-300 is 0 there
    sizes = b[:, 3:6].astype(np.float32)
    return np.asarray(np.isfinite(b[:, :7]).all(axis=1) & (sizes > 0).all(axis=1))


_CHUNK = 8  # frames per kernel call: all-pairs within the chunk, the diagonal blocks kept


def pair_overlaps(ks: KittiSet, metric: str) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """IoU of every (detection, GT) pair of the same frame for one metric.

    Returns (buffer, base): frame f's (N_f, M_f) matrix is
    ``buffer[base[f]:base[f] + N_f * M_f].reshape(N_f, M_f)``; the buffer ends with one 0
    (the index of padded pairs). DontCare columns and degenerate rows (a 2D box with
    x2 <= x1 or y2 <= y1, a 3D box with a size <= 0 or a non-finite value) are 0: such a
    detection matches nothing, as in OpenPCDet, whose kernels give it IoU 0.
    """
    if metric not in KITTI_METRICS:
        raise ValueError(f"unknown metric {metric!r}; expected one of {KITTI_METRICS}")
    n = np.diff(ks.d_off)
    m = np.diff(ks.g_off)
    base = np.concatenate([[0], np.cumsum(n * m)]).astype(np.int64)
    buf = np.zeros(int(base[-1]) + 1, dtype=np.float32)
    if metric == "bbox":
        d_ok, g_ok = valid_boxes2d(ks.d_box2d), valid_boxes2d(ks.g_box2d)
        fn, db, gb = fnp.iou_2d, ks.d_box2d, ks.g_box2d
    else:
        d_ok, g_ok = valid_boxes3d(ks.d_box), valid_boxes3d(ks.g_box)
        fn = fnp.iou_bev if metric == "bev" else fnp.iou_3d
        db, gb = ks.d_box, ks.g_box
    g_ok &= ks.g_names != "dontcare"
    nf = ks.num_frames
    for c0 in range(0, nf, _CHUNK):
        c1 = min(nf, c0 + _CHUNK)
        dr = np.arange(ks.d_off[c0], ks.d_off[c1])
        gr = np.arange(ks.g_off[c0], ks.g_off[c1])
        dr, gr = dr[d_ok[dr]], gr[g_ok[gr]]
        if len(dr) == 0 or len(gr) == 0:
            continue
        big = np.asarray(fn(db[dr], gb[gr]), dtype=np.float32)
        d_pos = np.searchsorted(dr, ks.d_off[c0:c1 + 1])
        g_pos = np.searchsorted(gr, ks.g_off[c0:c1 + 1])
        for k, f in enumerate(range(c0, c1)):
            a0, a1, b0, b1 = d_pos[k], d_pos[k + 1], g_pos[k], g_pos[k + 1]
            if a0 == a1 or b0 == b1:
                continue
            mat = buf[base[f]:base[f + 1]].reshape(n[f], m[f])
            mat[np.ix_(dr[a0:a1] - ks.d_off[f], gr[b0:b1] - ks.g_off[f])] = big[a0:a1, b0:b1]
    return buf, base


def dontcare_overlap(ks: KittiSet) -> F64:
    """(D,) largest intersection over the detection's own 2D area with a DontCare region of
    its frame (OpenPCDet's ``image_box_overlap`` criterion 0), 0 without DontCare."""
    out = np.zeros(len(ks.d_score))
    dc = np.flatnonzero(ks.g_names == "dontcare")
    if len(dc) == 0 or len(out) == 0:
        return out
    dc_frame = ks.g_frame[dc]
    d_frame = ks.d_frame
    # pairs (detection, DontCare row) of the same frame
    counts = np.bincount(dc_frame, minlength=ks.num_frames)
    starts = np.concatenate([[0], np.cumsum(counts)])
    per_det = counts[d_frame]
    di = np.repeat(np.arange(len(d_frame)), per_det)
    offs = np.arange(len(di)) - np.repeat(np.cumsum(per_det) - per_det, per_det)
    ci = dc[starts[d_frame[di]] + offs]
    a, b = ks.d_box2d[di], ks.g_box2d[ci]
    iw = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    ih = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where((iw > 0) & (ih > 0) & (area > 0), iw * ih / area, 0.0)
    np.maximum.at(out, di, r)
    return out


def clean_flags(ks: KittiSet, cls: str, diff: int) -> tuple[NDArray[np.int8], NDArray[np.int8], int]:
    """``clean_data`` over the whole set: (G,) GT flags and (D,) detection flags (0 valid,
    1 ignored, -1 not of this class), and the number of valid GT."""
    c = cls.lower()
    gn = ks.g_names
    height = ks.g_box2d[:, 3] - ks.g_box2d[:, 1]
    valid = gn == c
    neighbour = gn == _NEIGHBOUR.get(c, "\0")
    hard = (
        (ks.g_occ > MAX_OCCLUSION[diff])
        | (ks.g_trunc > MAX_TRUNCATION[diff])
        | (height <= MIN_HEIGHT[diff])
    )
    ig_gt = np.full(len(gn), -1, dtype=np.int8)
    ig_gt[neighbour | (valid & hard)] = 1
    ig_gt[valid & ~hard] = 0
    dh = np.abs(ks.d_box2d[:, 3] - ks.d_box2d[:, 1])
    ig_det = np.where(ks.d_names == c, 0, -1).astype(np.int8)
    ig_det[dh < MIN_HEIGHT[diff]] = 1
    return ig_gt, ig_det, int((valid & ~hard).sum())


def _slots(rows: NDArray[np.int64], frame: NDArray[np.int64], nf: int
           ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Pad the selected flat rows (ascending) per frame: (F', W) row index (-1 = pad), the
    frames kept (those with a row) and the (F', W) local slot in the frame's order."""
    fr = frame[rows]
    keep_f, inv, cnt = np.unique(fr, return_inverse=True, return_counts=True)
    w = int(cnt.max()) if len(cnt) else 0
    start = np.concatenate([[0], np.cumsum(cnt)])[inv]
    rank = np.arange(len(rows)) - start
    out = np.full((len(keep_f), w), -1, dtype=np.int64)
    out[inv, rank] = rows
    return out, keep_f, rank


@dataclass
class _Problem:
    """One (class, difficulty, metric) matching problem, padded over the frames that hold
    candidates: ov (F, N, M) float64, ig_gt (F, M), ig_det (F, N) int8 (-1 = pad), score
    (F, N), in_dc (F, N) bool, alpha_gt (F, M), alpha_det (F, N)."""

    ov: F64
    ig_gt: NDArray[np.int8]
    ig_det: NDArray[np.int8]
    score: F64
    in_dc: NDArray[np.bool_]
    alpha_gt: F64
    alpha_det: F64

    def with_flags(self, ig_gt: NDArray[np.int8], ig_det: NDArray[np.int8],
                   g_rows: NDArray[np.int64], d_rows: NDArray[np.int64]) -> _Problem:
        """A copy with the flags of the flat rows (-1 at pads)."""
        def take(a: NDArray[np.int8], rows: NDArray[np.int64]) -> NDArray[np.int8]:
            if len(a) == 0:
                return np.full(rows.shape, -1, dtype=np.int8)
            return np.where(rows >= 0, a[np.maximum(rows, 0)], -1).astype(np.int8)

        return _Problem(self.ov, take(ig_gt, g_rows), take(ig_det, d_rows), self.score,
                        self.in_dc, self.alpha_gt, self.alpha_det)


def match_tp_scores(pb: _Problem, min_ov: float) -> F64:
    """``compute_statistics_jit`` with compute_fp=False over all frames at once: the scores
    of the TPs (per GT in order, the highest-scoring unassigned candidate, first on ties)."""
    f_n, n = pb.score.shape
    assigned = np.zeros((f_n, n), dtype=bool)
    rows = np.arange(f_n)
    det_ok = pb.ig_det != -1
    out = []
    for i in range(pb.ig_gt.shape[1]):
        gi = pb.ig_gt[:, i]
        cand = det_ok & ~assigned & (pb.ov[:, :, i] > min_ov) & (gi != -1)[:, None]
        has = cand.any(axis=1)
        if not has.any():
            continue
        j = np.argmax(np.where(cand, pb.score, -np.inf), axis=1)
        assigned[rows[has], j[has]] = True
        tp = has & (gi == 0) & (pb.ig_det[rows, j] == 0)
        out.append(pb.score[rows[tp], j[tp]])
    return np.concatenate(out) if out else np.zeros(0)


def match_counts(pb: _Problem, min_ov: float, thr: F64) -> F64:
    """``compute_statistics_jit`` with compute_fp=True at every threshold at once:
    (K, 4) float64 ``[tp, fp, fn, similarity]`` summed over the frames.

    GT and detections that have no candidate pair (IoU > min_ov with a non-ignored-class
    partner) are counted directly (an uncontested valid GT is an FN at every threshold, an
    uncontested valid detection an FP wherever its score passes, unless in a DontCare
    region); only the contested rows run the greedy loop, vectorised over thresholds and
    frames. similarity: the sum of ``(1 + cos(alpha_gt - alpha_det)) / 2`` over the TPs.
    """
    k = len(thr)
    out = np.zeros((k, 4))
    det_ok = pb.ig_det != -1
    gt_ok = pb.ig_gt != -1
    pair = (pb.ov > min_ov) & det_ok[:, :, None] & gt_ok[:, None, :]
    cont_gt = pair.any(axis=1)
    cont_det = pair.any(axis=2)
    out[:, 2] += int((gt_ok & (pb.ig_gt == 0) & ~cont_gt).sum())
    free = np.sort(pb.score[det_ok & (pb.ig_det == 0) & ~cont_det & ~pb.in_dc])
    out[:, 1] += len(free) - np.searchsorted(free, thr, side="left")
    fr = np.flatnonzero(cont_gt.any(axis=1))
    if len(fr) == 0:
        return out
    # compact: contested frames, GT slots and detection slots (contested rows first, order kept)
    cg, cd = cont_gt[fr], cont_det[fr]
    g_sel, _, _ = _slots(np.flatnonzero(cg.ravel()), np.repeat(np.arange(len(fr)),
                                                               cg.shape[1]), len(fr))
    d_sel, _, _ = _slots(np.flatnonzero(cd.ravel()), np.repeat(np.arange(len(fr)),
                                                               cd.shape[1]), len(fr))
    g_loc = np.where(g_sel >= 0, g_sel % cg.shape[1], 0)
    d_loc = np.where(d_sel >= 0, d_sel % cd.shape[1], 0)
    rr = fr[:, None]
    ig_gt = np.where(g_sel >= 0, pb.ig_gt[rr, g_loc], -1)
    ig_det = np.where(d_sel >= 0, pb.ig_det[rr, d_loc], -1)
    sc = np.where(d_sel >= 0, pb.score[rr, d_loc], -np.inf)
    in_dc = np.where(d_sel >= 0, pb.in_dc[rr, d_loc], False)
    ov = pb.ov[fr[:, None, None], d_loc[:, :, None], g_loc[:, None, :]]
    ov = np.where((d_sel >= 0)[:, :, None] & (g_sel >= 0)[:, None, :], ov, 0.0)
    a_gt = pb.alpha_gt[rr, g_loc]
    a_det = pb.alpha_det[rr, d_loc]
    # Which detections are active at a threshold depends only on how many of the frame's
    # contested detections pass it, p in 0..n: the greedy loop runs once per frame and
    # state p (rank by descending score < p) instead of once per threshold, in buckets of
    # frames with similar detection counts, and the K thresholds then pick their state.
    f_all, n_all = sc.shape
    order = np.argsort(-sc, axis=1, kind="stable")
    rank = np.empty_like(order)
    rank[np.arange(f_all)[:, None], order] = np.arange(n_all)[None, :]
    pk = (sc[None, :, :] >= thr[:, None, None]).sum(axis=2)  # (K, F) state of each threshold
    n_det = (d_sel >= 0).sum(axis=1)
    n_gt = (g_sel >= 0).sum(axis=1)
    hit_all = (ov > min_ov) & (ig_gt != -1)[:, None, :]
    lo = 0
    while lo < n_all:
        hi = max(1, 2 * lo)
        fb = np.flatnonzero((n_det > lo) & (n_det <= hi))
        lo = hi
        if len(fb) == 0:
            continue
        fb = fb[np.argsort(-n_gt[fb], kind="stable")]  # step i then only touches a prefix
        nb, mb = int(n_det[fb].max()), int(n_gt[fb].max())
        counts = _greedy_states(hit_all[fb, :nb, :mb], ov[fb, :nb, :mb].astype(np.float32),
                                ig_gt[fb, :mb], ig_det[fb, :nb], rank[fb, :nb], in_dc[fb, :nb],
                                a_gt[fb, :mb], a_det[fb, :nb], n_gt[fb])
        sel = pk[:, fb]  # (K, Fb), each in 0..nb
        for c in range(4):
            out[:, c] += np.take_along_axis(counts[c], sel, axis=0).sum(axis=1)
    return out


def _greedy_states(hit: NDArray[np.bool_], ov32: NDArray[np.float32], ig_gt: NDArray[Any],
                   ig_det: NDArray[Any], rank: NDArray[np.int64], in_dc: NDArray[np.bool_],
                   a_gt: F64, a_det: F64, n_gt: NDArray[np.int64]) -> F64:
    """compute_fp=True matching of F frames (N detections, M GT, frames sorted by
    descending ``n_gt``) in every state p = 0..N (detection active iff rank < p):
    (4, N + 1, F) tp, fp, fn, similarity.

    Per GT in order: the highest-IoU active unassigned candidate with ig_det 0 (first on
    ties), else the first active unassigned ig_det 1 candidate; a candidate has
    ``hit`` (IoU above the overlap with a GT that takes part).
    """
    f_n, n = rank.shape
    states = n + 1
    out = np.zeros((4, states, f_n))
    is0 = ig_det == 0
    # avail: active in the state and not yet assigned, (P, F, N)
    avail = (rank[None, :, :] < np.arange(states)[:, None, None]) & (ig_det != -1)[None]
    minus = np.float32(-1.0)
    for i in range(ig_gt.shape[1]):
        nf = int(np.count_nonzero(n_gt > i))
        gi = ig_gt[:nf, i]
        c = avail[:, :nf] & hit[None, :nf, :, i]
        c0 = c & is0[None, :nf]
        v0 = np.where(c0, ov32[None, :nf, :, i], minus)
        j0 = np.argmax(v0, axis=2)
        has0 = np.take_along_axis(v0, j0[:, :, None], axis=2)[:, :, 0] > minus
        c ^= c0  # the ignored (ig_det == 1) candidates
        j1 = np.argmax(c, axis=2)
        has1 = np.take_along_axis(c, j1[:, :, None], axis=2)[:, :, 0]
        found = has0 | has1
        j = np.where(has0, j0, j1)
        valid = (gi == 0)[None, :]
        tp = has0 & valid
        out[0, :, :nf] += tp
        out[2, :, :nf] += ~found & valid
        if tp.any():
            ff = np.arange(nf)[None, :]
            sim = (1.0 + np.cos(a_gt[:nf, i][None, :] - a_det[ff, j])) / 2.0
            out[3, :, :nf] += np.where(tp, sim, 0.0)
        ps, fs = np.nonzero(found)
        avail[ps, fs, j[ps, fs]] = False
    out[1] = (avail & is0[None] & ~in_dc[None]).sum(axis=2)
    return out


@dataclass
class KittiResult:
    """KITTI AP for classes x metrics x difficulties, and AOS.

    precision, recall: (C, Mt, D, 41) interpolated curves at the 41 sampled thresholds.
    ap_r40, ap_r11: (C, Mt, D) fractions. `max_recall`: (C, Mt, D) the recall at the
    class's KITTI overlap with every detection counted (the lowest threshold).
    min_overlaps: (C, Mt). num_valid_gt: (C, D).
    aos: (C, D, 41) interpolated orientation similarity on the 2D (bbox) matches, and
    aos_r40 / aos_r11 (C, D), or None when the detections carry no alpha or "bbox" is not
    among the metrics. A class / difficulty without valid GT has AP 0 in the arrays and
    "n/a" in the table and None in `to_dict`.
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
    aos: F64 | None = None
    aos_r40: F64 | None = None
    aos_r11: F64 | None = None

    @property
    def max_recall(self) -> F64:
        """(C, Mt, D) recall at the class's min overlap over all detections: the valid GT
        matched by some detection (the curve at its lowest threshold; the curve is
        non-increasing in the threshold, so that is its first position). 0 where no
        detection matched and where the class has no valid GT."""
        return np.asarray(self.recall[..., 0])

    def recall_at(self, cls: str, metric: str = "3d", difficulty: str = "Moderate") -> float:
        """One `max_recall` value (fraction)."""
        c = self.classes.index(cls)
        return float(self.max_recall[c, self.metrics.index(metric), self.difficulties.index(difficulty)])

    def ap(self, cls: str, metric: str = "3d", difficulty: str = "Moderate",
           r40: bool = True) -> float:
        """One AP value (fraction)."""
        c = self.classes.index(cls)
        m = self.metrics.index(metric)
        d = self.difficulties.index(difficulty)
        return float((self.ap_r40 if r40 else self.ap_r11)[c, m, d])

    def format(self) -> str:
        """OpenPCDet-like table, AP in percent, R11 then R40; "n/a" without valid GT."""
        lines = []
        hdr = "  ".join(f"{d:>8}" for d in self.difficulties)
        for c, cls in enumerate(self.classes):
            none = self.num_valid_gt[c] == 0
            for name, arr, aos in (("AP_R11", self.ap_r11, self.aos_r11),
                                   ("AP_R40", self.ap_r40, self.aos_r40)):
                ovs = ", ".join(f"{o:.2f}" for o in self.min_overlaps[c])
                lines.append(f"{cls} {name} @ {ovs}   ({hdr})")
                rows = [(met, arr[c, m]) for m, met in enumerate(self.metrics)]
                if aos is not None:
                    rows.append(("aos", aos[c]))
                for met, vals in rows:
                    txt = "  ".join(f"{'n/a' if none[d] else pct(float(v)):>8}"
                                    for d, v in enumerate(vals))
                    lines.append(f"  {met:<5} {txt}")
            ovs = ", ".join(f"{o:.2f}" for o in self.min_overlaps[c])
            lines.append(f"{cls} recall @ {ovs}   ({hdr})")
            for m, met in enumerate(self.metrics):
                txt = "  ".join(f"{'n/a' if none[d] else pct(float(v)):>8}"
                                for d, v in enumerate(self.max_recall[c, m]))
                lines.append(f"  {met:<5} {txt}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{class: {"num_valid_gt": {diff: n}, "AP_R40": {metric: {diff: AP}},
        "AP_R11": {...}, "recall": {metric: {diff: R}}, "AOS_R40": {diff: AOS}, "AOS_R11":
        {...}}}`` as fractions, None where the class has no valid GT at that difficulty; plus
        ``min_overlaps``. ``recall`` is `max_recall`."""
        out: dict[str, Any] = {}
        for c, cls in enumerate(self.classes):
            none = self.num_valid_gt[c] == 0

            def vals(a: F64, none: NDArray[np.bool_] = none) -> dict[str, float | None]:
                return {d: None if none[i] else float(a[i])
                        for i, d in enumerate(self.difficulties)}

            e: dict[str, Any] = {
                "num_valid_gt": {d: int(self.num_valid_gt[c, i])
                                 for i, d in enumerate(self.difficulties)},
                "min_overlaps": {m: float(self.min_overlaps[c, i])
                                 for i, m in enumerate(self.metrics)},
                "AP_R40": {m: vals(self.ap_r40[c, i]) for i, m in enumerate(self.metrics)},
                "AP_R11": {m: vals(self.ap_r11[c, i]) for i, m in enumerate(self.metrics)},
                "recall": {m: vals(self.max_recall[c, i]) for i, m in enumerate(self.metrics)},
            }
            if self.aos_r40 is not None and self.aos_r11 is not None:
                e["AOS_R40"] = vals(self.aos_r40[c])
                e["AOS_R11"] = vals(self.aos_r11[c])
            out[cls] = e
        return out


def kitti_eval(
    gts: Sequence[KittiGT | Mapping[str, Any]],
    dets: Sequence[KittiDet | Mapping[str, Any]],
    classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
    metrics: Sequence[str] = KITTI_METRICS,
    overlaps: str | Mapping[str, Sequence[float]] = "strict",
    difficulties: Sequence[int] = (0, 1, 2),
    dontcare_all_metrics: bool = False,
) -> KittiResult:
    """KITTI AP (R11 and R40) and AOS as OpenPCDet's kitti_object_eval_python computes it.

    gts, dets: per-frame :class:`KittiGT` / :class:`KittiDet` (or mappings of their fields),
    same length and order. classes: KITTI names evaluated. metrics: subset of
    ("bbox", "bev", "3d"). overlaps: "strict" (Car 0.7 / Ped 0.5 / Cyc 0.5), "loose", or
    ``{class: (bbox, bev, 3d)}`` min IoU (a match needs IoU strictly greater). difficulties:
    indices into ("Easy", "Moderate", "Hard"). dontcare_all_metrics: apply the DontCare
    ignore to BEV/3D as well (the Python port only applies it to bbox). AOS is computed on
    the bbox matches when every detection frame has ``alpha`` (and not all are -10).
    """
    if len(gts) != len(dets):
        raise ValueError(f"{len(gts)} GT frames but {len(dets)} detection frames")
    g_list = [coerce(g, KittiGT) for g in gts]
    d_list = [coerce(d, KittiDet) for d in dets]
    if isinstance(overlaps, str):
        if overlaps not in KITTI_OVERLAPS:
            raise ValueError(f"overlaps: expected one of {sorted(KITTI_OVERLAPS)} or a mapping, "
                             f"got {overlaps!r}")
        table: Mapping[str, Sequence[float]] = KITTI_OVERLAPS[overlaps]
    else:
        table = overlaps
    metrics = tuple(metrics)
    classes = tuple(classes)
    bad = [c for c in classes if c not in table]
    if bad:
        raise ValueError(f"classes: no overlaps for {bad}; known: {sorted(table)}")
    diffs = tuple(int(d) for d in difficulties)
    c_n, m_n, d_n = len(classes), len(metrics), len(diffs)
    prec = np.zeros((c_n, m_n, d_n, 41))
    rec = np.zeros((c_n, m_n, d_n, 41))
    nvalid = np.zeros((c_n, d_n), dtype=np.int64)
    min_ovs = np.array(
        [[float(table[c][KITTI_METRICS.index(m)]) for m in metrics] for c in classes]
    ).reshape(c_n, m_n)
    ks = KittiSet.from_frames(g_list, d_list)
    do_aos = ks.d_alpha is not None and "bbox" in metrics
    aos = np.zeros((c_n, d_n, 41)) if do_aos else None
    g_frame, d_frame = ks.g_frame, ks.d_frame
    dc_max = dontcare_overlap(ks)
    no_dc = np.zeros(len(ks.d_score), dtype=bool)
    dh = np.abs(ks.d_box2d[:, 3] - ks.d_box2d[:, 1])
    for mi, met in enumerate(metrics):
        buf, base = pair_overlaps(ks, met)
        use_dc = met == "bbox" or dontcare_all_metrics
        for ci, cls in enumerate(classes):
            c = cls.lower()
            min_ov = float(min_ovs[ci, mi])
            in_dc = dc_max > min_ov if use_dc else no_dc
            # rows that can take part at some difficulty: the class and its neighbour (GT);
            # the class or anything small enough to be ignored (detections)
            g_cand = np.flatnonzero((ks.g_names == c) | (ks.g_names == _NEIGHBOUR.get(c, "\0")))
            d_cand = np.flatnonzero((ks.d_names == c) | (dh < max(MIN_HEIGHT)))
            frames = np.union1d(g_frame[g_cand], d_frame[d_cand])
            g_rows = _rows_by_frame(g_cand, g_frame, frames)
            d_rows = _rows_by_frame(d_cand, d_frame, frames)
            pb0 = _problem_frames(ks, buf, base, g_rows, d_rows, frames, in_dc)
            for di, diff in enumerate(diffs):
                ig_gt, ig_det, nv = clean_flags(ks, cls, diff)
                nvalid[ci, di] = nv
                if nv == 0:
                    continue
                pb = pb0.with_flags(ig_gt, ig_det, g_rows, d_rows)
                thr = kitti_thresholds(match_tp_scores(pb, min_ov), nv)
                if len(thr) == 0:
                    continue
                pr = match_counts(pb, min_ov, thr)
                tp, fp, fn = pr[:, 0], pr[:, 1], pr[:, 2]
                with np.errstate(divide="ignore", invalid="ignore"):
                    p = np.where(tp + fp > 0, tp / (tp + fp), 0.0)
                    r = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
                    o = np.where(tp + fp > 0, pr[:, 3] / (tp + fp), 0.0)
                k = len(thr)
                prec[ci, mi, di, :k] = np.maximum.accumulate(p[::-1])[::-1]
                rec[ci, mi, di, :k] = np.maximum.accumulate(r[::-1])[::-1]
                if aos is not None and met == "bbox":
                    aos[ci, di, :k] = np.maximum.accumulate(o[::-1])[::-1]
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
        aos=aos,
        aos_r40=None if aos is None else kitti_ap_r40(aos),
        aos_r11=None if aos is None else kitti_ap_r11(aos),
    )


def _rows_by_frame(rows: NDArray[np.int64], frame: NDArray[np.int64],
                   frames: NDArray[np.int64]) -> NDArray[np.int64]:
    """(len(frames), W) flat rows of each frame in ``frames`` (ascending), -1 padded."""
    pos = np.searchsorted(frames, frame[rows])
    cnt = np.bincount(pos, minlength=len(frames))
    w = int(cnt.max()) if len(cnt) else 0
    start = np.concatenate([[0], np.cumsum(cnt)])
    rank = np.arange(len(rows)) - start[pos]
    out = np.full((len(frames), w), -1, dtype=np.int64)
    out[pos, rank] = rows
    return out


def _problem_frames(ks: KittiSet, buf: NDArray[np.float32], base: NDArray[np.int64],
                    g_rows: NDArray[np.int64], d_rows: NDArray[np.int64],
                    frames: NDArray[np.int64], in_dc: NDArray[np.bool_]) -> _Problem:
    """The padded `_Problem` of ``frames`` with their candidate rows (-1 pad); the flags
    are all -1 until `_Problem.with_flags`."""
    f = frames
    gl = np.where(g_rows >= 0, g_rows - ks.g_off[f][:, None], 0)
    dl = np.where(d_rows >= 0, d_rows - ks.d_off[f][:, None], 0)
    m_f = (ks.g_off[f + 1] - ks.g_off[f])[:, None, None]
    idx = base[f][:, None, None] + dl[:, :, None] * m_f + gl[:, None, :]
    pad = (d_rows < 0)[:, :, None] | (g_rows < 0)[:, None, :]
    idx = np.where(pad, len(buf) - 1, idx)
    gd = np.maximum(g_rows, 0)
    dd = np.maximum(d_rows, 0)
    alpha_d = ks.d_alpha if ks.d_alpha is not None else np.zeros(len(ks.d_score))

    def take(a: NDArray[Any], rows: NDArray[np.int64], fill: Any) -> NDArray[Any]:
        if len(a) == 0:
            return np.full(rows.shape, fill, dtype=np.asarray(fill).dtype)
        return np.where(rows >= 0, a[np.maximum(rows, 0)], fill)

    return _Problem(
        ov=buf[idx].astype(np.float64),
        ig_gt=np.full(g_rows.shape, -1, dtype=np.int8),
        ig_det=np.full(d_rows.shape, -1, dtype=np.int8),
        score=take(ks.d_score, d_rows, -np.inf),
        in_dc=take(in_dc, d_rows, False),
        alpha_gt=take(ks.g_alpha, gd, 0.0),
        alpha_det=take(alpha_d, dd, 0.0),
    )
