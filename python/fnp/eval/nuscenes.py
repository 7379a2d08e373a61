"""nuScenes detection metrics (devkit ``detection_cvpr_2019``) and the base / novel AP.

:func:`nuscenes_eval` follows nuscenes-devkit's ``DetectionEval`` (``algo.accumulate``,
``calc_ap``, ``calc_tp``, ``filter_eval_boxes``, ``DetectionMetrics``) on per-frame arrays,
minus the bike-rack filter (the infos do not say which boxes are bike racks). For results
identical to the devkit's, give boxes in the global frame with ``ego_dist`` the 2D distance
to the keyframe's ego position (`fnp.eval.nuscenes_files` does that for info files, dataroots
and results files).

* Filter (GT and predictions): keep ``ego_dist < class_range[name]``; then drop GT with
  ``num_pts == 0`` (the devkit's num_pts is LiDAR + radar points).
* Matching per class and centre-distance threshold (0.5, 1, 2, 4 m): predictions by
  descending score over all frames (ties: later first), each to the nearest unmatched GT of
  its frame within the threshold. AP: precision at 101 recalls, ``mean(max(p - 0.1, 0)) /
  0.9`` over recall > 0.1. mAP: mean over classes and thresholds.
* TP errors at 2 m, each the mean of the cumulative-mean error over recall 0.1 .. max recall
  (1 when a class never passes recall 0.1): ATE (2D centre distance, m), ASE (1 - IoU of
  the aligned boxes), AOE (yaw difference, rad; period pi for barrier), AVE (velocity L2,
  m/s), AAE (1 - attribute accuracy). NaN by rule (ignored in the class mean): cone
  orientation, velocity and attribute; barrier velocity and attribute. A GT without a
  velocity (NaN) or attribute (``""``) gives a NaN error for its match; a class whose errors
  are all NaN gets 1.

NDS (``NuscResult.nds``) is ``(5 * mAP + sum_m max(0, 1 - m)) / (5 + n)`` over the TP
metrics m that the inputs support (``NuscResult.nds_variant``):

* ``official``: all five (mATE, mASE, mAOE, mAVE, mAAE), n = 5: the devkit's NDS;
* ``no_vel``: predictions or GT without velocities, mAVE left out, n = 4;
* ``no_attr``: GT without attributes, mAAE left out, n = 4;
* ``no_vel_attr``: both left out, n = 3 (``nds_no_vel_attr``, always computed).

Only ``official`` is comparable with published NDS. ``NuscResult.nds_devkit`` is what the
devkit would print on the same boxes whatever is missing (a missing term counts as error 1).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fnp.classes import NUSC_CLASSES, split_classes
from fnp.eval.frames import F64, DetBoxes, GTBoxes, coerce, pct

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
#: The geometric TP errors (always meaningful).
NUSC_TP_METRICS = ("trans_err", "scale_err", "orient_err")
#: All five TP errors, in the devkit's ``TP_METRICS`` order.
NUSC_ALL_TP_METRICS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
#: (class, metric) pairs the devkit sets to NaN (ignored).
NUSC_TP_IGNORED = frozenset(
    [("traffic_cone", "attr_err"), ("traffic_cone", "vel_err"), ("traffic_cone", "orient_err"),
     ("barrier", "attr_err"), ("barrier", "vel_err")]
)
NDS_VARIANTS: dict[str, tuple[str, ...]] = {
    "official": NUSC_ALL_TP_METRICS,
    "no_vel": ("trans_err", "scale_err", "orient_err", "attr_err"),
    "no_attr": ("trans_err", "scale_err", "orient_err", "vel_err"),
    "no_vel_attr": NUSC_TP_METRICS,
}
_NELEM = 101
_MEAN_NAMES = {"trans_err": "mATE", "scale_err": "mASE", "orient_err": "mAOE",
               "vel_err": "mAVE", "attr_err": "mAAE"}

__all__ = [
    "NDS_VARIANTS",
    "NUSC_ALL_TP_METRICS",
    "NUSC_CLASS_RANGE",
    "NUSC_DIST_THS",
    "NUSC_TP_IGNORED",
    "NUSC_TP_METRICS",
    "NuscMetricData",
    "NuscResult",
    "SplitAPResult",
    "nds",
    "nusc_accumulate",
    "nusc_calc_ap",
    "nusc_calc_tp",
    "nusc_filter",
    "nuscenes_eval",
    "split_ap",
]


@dataclass
class NuscMetricData:
    """The devkit's ``DetectionMetricData``: all fields (101,) float64.

    recall: linspace(0, 1, 101); precision and confidence interpolated at those recalls;
    trans_err (m), scale_err (1 - IoU), orient_err (rad), vel_err (m/s), attr_err
    (1 - accuracy): cumulative means re-sampled there.
    """

    recall: F64
    precision: F64
    confidence: F64
    trans_err: F64
    scale_err: F64
    orient_err: F64
    vel_err: F64 = field(default_factory=lambda: np.ones(_NELEM))
    attr_err: F64 = field(default_factory=lambda: np.ones(_NELEM))

    @classmethod
    def no_predictions(cls) -> NuscMetricData:
        """No matches: precision 0, confidence 0, errors 1 (the devkit's convention)."""
        ones = np.ones(_NELEM)
        return cls(
            recall=np.linspace(0, 1, _NELEM),
            precision=np.zeros(_NELEM),
            confidence=np.zeros(_NELEM),
            trans_err=ones.copy(),
            scale_err=ones.copy(),
            orient_err=ones.copy(),
            vel_err=ones.copy(),
            attr_err=ones.copy(),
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


def _take(a: Any, keep: Any) -> Any:
    return None if a is None else a[keep]


def nusc_filter(
    gts: Sequence[GTBoxes | Mapping[str, Any]],
    dets: Sequence[DetBoxes | Mapping[str, Any]],
    class_range: Mapping[str, float] = NUSC_CLASS_RANGE,
) -> tuple[list[GTBoxes], list[DetBoxes]]:
    """devkit ``filter_eval_boxes`` without the bike-rack step.

    Keeps a box when ``ego_dist < class_range[name]`` (names not in class_range are kept);
    then drops GT with ``num_pts == 0`` (when num_pts is given). Predictions are not
    point-filtered. Returns new per-frame lists (velocities and attributes follow).
    """
    out_g: list[GTBoxes] = []
    out_d: list[DetBoxes] = []
    for g0 in gts:
        g = coerce(g0, GTBoxes)
        rng = np.array([class_range.get(str(n), np.inf) for n in g.names])
        keep = g.ego_dist < rng if len(g.names) else np.zeros(0, dtype=bool)
        if g.num_pts is not None:
            keep &= g.num_pts != 0
        out_g.append(GTBoxes(g.names[keep], g.boxes[keep], _take(g.num_pts, keep),
                             g.ego_dist[keep], _take(g.velocity, keep), _take(g.attributes, keep)))
    for d0 in dets:
        d = coerce(d0, DetBoxes)
        rng = np.array([class_range.get(str(n), np.inf) for n in d.names])
        keep = d.ego_dist < rng if len(d.names) else np.zeros(0, dtype=bool)
        out_d.append(DetBoxes(d.names[keep], d.boxes[keep], d.scores[keep], d.ego_dist[keep],
                              _take(d.velocity, keep), _take(d.attributes, keep)))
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
    ties) when that distance is ``< dist_th`` metres. Velocity errors need ``velocity`` on
    both sides and attribute errors ``attributes`` on both (else NaN, i.e. error 1 for the
    class, as the devkit gives GT without them).
    """
    g_list = [coerce(g, GTBoxes) for g in gts]
    d_list = [coerce(d, DetBoxes) for d in dets]
    if len(g_list) != len(d_list):
        raise ValueError(f"{len(g_list)} GT frames but {len(d_list)} prediction frames")
    period = np.pi if class_name == "barrier" else 2 * np.pi
    npos = 0
    sc_all, tp_all = [], []
    err_all = []
    for g, d in zip(g_list, d_list, strict=True):
        gm = g.names == class_name
        gb = g.boxes[gm]
        pm = np.flatnonzero(d.names == class_name)
        npos += len(gb)
        if len(pm) == 0:
            continue
        pb = d.boxes[pm]
        sc = d.scores[pm]
        tp = np.zeros(len(pm), dtype=bool)
        err = np.full((len(pm), 5), np.nan)
        if len(gb):
            gv = None if g.velocity is None else g.velocity[gm]
            pv = None if d.velocity is None else d.velocity[pm]
            ga = None if g.attributes is None else g.attributes[gm]
            pa = None if d.attributes is None else d.attributes[pm]
            dist = np.hypot(pb[:, None, 0] - gb[None, :, 0], pb[:, None, 1] - gb[None, :, 1])
            reach = (dist < dist_th).any(axis=1)
            taken = np.zeros(len(gb), dtype=bool)
            idx = np.arange(len(pm))
            mp, mg = [], []
            for p in np.lexsort((idx, sc))[::-1]:
                if not reach[p]:
                    continue
                dd = np.where(taken, np.inf, dist[p])
                j = int(np.argmin(dd))
                if dd[j] < dist_th:
                    taken[j] = True
                    mp.append(p)
                    mg.append(j)
            if mp:
                P, J = np.array(mp), np.array(mg)
                tp[P] = True
                s_p, s_g = pb[P, 3:6], gb[J, 3:6]
                inter = np.prod(np.minimum(s_p, s_g), axis=1)
                err[P, 0] = dist[P, J]
                err[P, 1] = 1.0 - inter / (np.prod(s_p, axis=1) + np.prod(s_g, axis=1) - inter)
                err[P, 2] = np.abs(_angle_diff(gb[J, 6], pb[P, 6], period))
                if gv is not None and pv is not None:
                    err[P, 3] = np.linalg.norm(pv[P] - gv[J], axis=1)
                if ga is not None and pa is not None:
                    att = 1.0 - (ga[J] == pa[P]).astype(np.float64)
                    err[P, 4] = np.where(ga[J] == "", np.nan, att)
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
    for k, name in enumerate(NUSC_ALL_TP_METRICS):
        tmp = _cummean(errs[tps, k])
        res[name] = np.interp(conf_i[::-1], m_conf[::-1], tmp[::-1])[::-1]
    return NuscMetricData(recall=rec_i, precision=prec_i, confidence=conf_i, **res)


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
    if metric_name not in NUSC_ALL_TP_METRICS:
        raise ValueError(f"metric_name: expected one of {NUSC_ALL_TP_METRICS}, got {metric_name!r}")
    first = round(100 * min_recall) + 1
    last = md.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first:last + 1]))


def nds(mean_ap: float, mean_tp_errors: Mapping[str, float], metrics: Sequence[str],
        mean_ap_weight: float = 5.0) -> float:
    """``(w * mAP + sum_{m in metrics} max(0, 1 - mean_tp_errors[m])) / (w + len(metrics))``
    (devkit ``DetectionMetrics.nd_score`` over the given TP metrics)."""
    scores = [max(0.0, 1.0 - float(mean_tp_errors[m])) for m in metrics]
    return float((mean_ap_weight * mean_ap + float(np.sum(scores))) / (mean_ap_weight + len(scores)))


@dataclass
class NuscResult:
    """nuScenes detection metrics.

    ap: (C, T) AP per class and centre-distance threshold; class_ap: (C,) mean over T.
    tp_errors: metric -> (C,) error at dist_th_tp for all five metrics (NaN where the devkit
    ignores it). mean_tp_errors: nanmean over classes. nds: the NDS of ``nds_variant``
    (module notes); nds_devkit: all five terms as the devkit counts them; nds_no_vel_attr:
    the 3-term variant.
    """

    classes: tuple[str, ...]
    dist_ths: tuple[float, ...]
    ap: F64
    class_ap: F64
    mean_ap: float
    tp_errors: dict[str, F64]
    mean_tp_errors: dict[str, float]
    nds_no_vel_attr: float
    nds: float = float("nan")
    nds_variant: str = "no_vel_attr"
    nds_devkit: float = float("nan")
    num_gt: dict[str, int] = field(default_factory=dict)
    num_pred: dict[str, int] = field(default_factory=dict)
    nds_formula: str = (
        "nds_no_vel_attr = (5*mAP + sum_{mATE,mASE,mAOE} max(0, 1 - m)) / 8 "
        "(velocity and attributes left out; not the official NDS)"
    )
    metric_data: dict[tuple[str, float], NuscMetricData] = field(default_factory=dict, repr=False)

    def per_class_ap(self) -> dict[str, float]:
        """{class: AP averaged over the distance thresholds}."""
        return {c: float(a) for c, a in zip(self.classes, self.class_ap, strict=True)}

    @property
    def nds_label(self) -> str:
        """How ``nds`` was computed, in words."""
        terms = NDS_VARIANTS[self.nds_variant]
        names = ", ".join(_MEAN_NAMES[m] for m in terms)
        kind = "official NDS" if self.nds_variant == "official" else (
            f"NDS variant {self.nds_variant!r}, not comparable with the official NDS")
        return f"{kind}: (5*mAP + sum max(0, 1 - m) over {names}) / {5 + len(terms)}"

    def format(self) -> str:
        """Per-class table (AP% per threshold, mean AP%, the five TP errors) and summary."""
        ths = "".join(f"{'AP@' + format(t, 'g'):>8}" for t in self.dist_ths)
        heads = "".join(f"{h:>7}" for h in ("ATE", "ASE", "AOE", "AVE", "AAE"))
        lines = [f"{'class':<22}{ths}{'AP':>8}{heads}{'#gt':>7}"]
        for c, cls in enumerate(self.classes):
            aps = "".join(f"{pct(float(a)):>8}" for a in self.ap[c])
            errs = "".join(
                f"{float(self.tp_errors[m][c]):7.3f}" if np.isfinite(self.tp_errors[m][c])
                else f"{'n/a':>7}" for m in NUSC_ALL_TP_METRICS)
            ngt = self.num_gt.get(cls)
            lines.append(f"{cls:<22}{aps}{pct(float(self.class_ap[c])):>8}{errs}"
                         f"{'' if ngt is None else ngt:>7}")
        me = self.mean_tp_errors
        lines.append(
            f"mAP {pct(self.mean_ap)}  mATE {me['trans_err']:.4f}  mASE {me['scale_err']:.4f}"
            f"  mAOE {me['orient_err']:.4f}  mAVE {me['vel_err']:.4f}  mAAE {me['attr_err']:.4f}"
        )
        lines.append(f"NDS {pct(self.nds)}  ({self.nds_label})")
        if self.nds_variant != "official":
            lines.append(f"NDS as the devkit counts it (missing terms as error 1): "
                         f"{pct(self.nds_devkit)}")
        lines.append(f"NDS(no vel/attr) {pct(self.nds_no_vel_attr)}: {self.nds_formula}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary: mAP, NDS, NDS_variant, NDS_devkit, NDS_no_vel_attr, per_class
        ({name: {AP, AP@<th>, trans_err, ..., attr_err, num_gt}}), tp_errors (means) and
        the config (dist_ths). Non-finite numbers become None."""
        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        per = {}
        for c, cls in enumerate(self.classes):
            d: dict[str, Any] = {"AP": num(self.class_ap[c])}
            d.update({f"AP@{t:g}": num(self.ap[c, k]) for k, t in enumerate(self.dist_ths)})
            d.update({m: num(self.tp_errors[m][c]) for m in NUSC_ALL_TP_METRICS})
            if cls in self.num_gt:
                d["num_gt"] = int(self.num_gt[cls])
            if cls in self.num_pred:
                d["num_pred"] = int(self.num_pred[cls])
            per[cls] = d
        return {
            "mAP": num(self.mean_ap),
            "NDS": num(self.nds),
            "NDS_variant": self.nds_variant,
            "NDS_label": self.nds_label,
            "NDS_devkit": num(self.nds_devkit),
            "NDS_no_vel_attr": num(self.nds_no_vel_attr),
            "tp_errors": {m: num(v) for m, v in self.mean_tp_errors.items()},
            "per_class": per,
            "dist_ths": list(self.dist_ths),
        }


def _has_velocity(frames: Sequence[GTBoxes | DetBoxes], pred: bool) -> bool:
    n = sum(len(f.names) for f in frames)
    if n == 0 or any(f.velocity is None for f in frames if len(f.names)):
        return False
    v = np.concatenate([f.velocity for f in frames if len(f.names)])
    if pred:  # all exactly 0 is what a writer puts where nothing was predicted
        return bool(np.any(np.isfinite(v) & (v != 0)))
    return bool(np.isfinite(v).any())


def _has_attributes(frames: Sequence[GTBoxes | DetBoxes]) -> bool:
    if any(f.attributes is None for f in frames if len(f.names)):
        return False
    return any(bool((f.attributes != "").any()) for f in frames if len(f.names))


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
    nds_variant: str = "auto",
) -> NuscResult:
    """nuScenes detection AP, mAP, the five TP errors and NDS, as ``DetectionEval``.

    gts, dets: per-frame :class:`GTBoxes` / :class:`DetBoxes` (or mappings), same order
    (for the devkit's tie order: the results file's sample order). class_range:
    ego-distance limits (metres) applied by :func:`nusc_filter`; None skips the filter
    (and the 0-point GT drop). dist_ths: centre-distance thresholds (m) for AP; dist_th_tp:
    threshold (m) for the TP errors. nds_variant: "auto" (the richest variant the inputs
    support: velocities on both sides, GT attributes), or a key of `NDS_VARIANTS`.
    """
    if nds_variant != "auto" and nds_variant not in NDS_VARIANTS:
        raise ValueError(f"nds_variant: expected 'auto' or one of {sorted(NDS_VARIANTS)}, "
                         f"got {nds_variant!r}")
    if class_range is not None:
        g_list, d_list = nusc_filter(gts, dets, class_range)
    else:
        g_list = [coerce(g, GTBoxes) for g in gts]
        d_list = [coerce(d, DetBoxes) for d in dets]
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
    tp_err = {m: np.full(len(classes), np.nan) for m in NUSC_ALL_TP_METRICS}
    for c, cls in enumerate(classes):
        md = mds[(cls, float(dist_th_tp))]
        for m in NUSC_ALL_TP_METRICS:
            if (cls, m) in NUSC_TP_IGNORED:
                continue
            tp_err[m][c] = nusc_calc_tp(md, min_recall, m)
    mean_err = {
        m: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        for m, v in tp_err.items()
    }
    class_ap = ap.mean(axis=1) if len(ths) else np.zeros(len(classes))
    mean_ap = float(class_ap.mean()) if len(classes) else float("nan")
    if nds_variant == "auto":
        vel = _has_velocity(g_list, False) and _has_velocity(d_list, True)
        att = _has_attributes(g_list) and _has_attributes(d_list)
        nds_variant = {(True, True): "official", (False, True): "no_vel",
                       (True, False): "no_attr", (False, False): "no_vel_attr"}[(vel, att)]
    return NuscResult(
        classes=classes,
        dist_ths=ths,
        ap=ap,
        class_ap=class_ap,
        mean_ap=mean_ap,
        tp_errors=tp_err,
        mean_tp_errors=mean_err,
        nds_no_vel_attr=nds(mean_ap, mean_err, NUSC_TP_METRICS, mean_ap_weight),
        nds=nds(mean_ap, mean_err, NDS_VARIANTS[nds_variant], mean_ap_weight),
        nds_variant=nds_variant,
        nds_devkit=nds(mean_ap, mean_err, NUSC_ALL_TP_METRICS, mean_ap_weight),
        num_gt={c: int(sum(int((g.names == c).sum()) for g in g_list)) for c in classes},
        num_pred={c: int(sum(int((d.names == c).sum()) for d in d_list)) for c in classes},
        metric_data=mds,
    )


# ---------------------------------------------------------------------------------------------
# Base / novel splits, AP_B / AP_N
# ---------------------------------------------------------------------------------------------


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
            lines.append(f"  [{tag}] {c:<22}{pct(self.per_class[c])}")
        lines.append(
            f"AP_B {pct(self.ap_b)}  AP_N {pct(self.ap_n)}  mAP {pct(self.mean_ap)}"
        )
        return "\n".join(lines)


def split_ap(
    result: NuscResult | Mapping[str, float],
    split: str | tuple[Iterable[str], Iterable[str]] = "setting1",
) -> SplitAPResult:
    """AP_B and AP_N from a :class:`NuscResult` (its class_ap) or a {class: AP} mapping.

    split: a key of :data:`SPLITS` or (base classes, novel classes).
    """
    name, base, novel = split_classes(split)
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


