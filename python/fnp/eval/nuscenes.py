"""nuScenes detection metrics (devkit ``detection_cvpr_2019``) and the base / novel AP.

nuScenes (:func:`nuscenes_eval`) follows nuscenes-devkit ``detection_cvpr_2019``
(``algo.accumulate``, ``calc_ap``, ``calc_tp``, ``filter_eval_boxes``) minus the bike-rack
filter, velocity (AVE) and attributes (AAE). Its NDS variant is::

    nds_no_vel_attr = (5 * mAP + sum_{m in (mATE, mASE, mAOE)} max(0, 1 - m)) / 8

i.e. the devkit's ``(mean_ap_weight * mAP + sum tp_scores) / (mean_ap_weight + n_tp)`` with
only three TP metrics. It is *not* comparable with the official 10-weight NDS.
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
        g = coerce(g0, GTBoxes)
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
        d = coerce(d0, DetBoxes)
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
    g_list = [coerce(g, GTBoxes) for g in gts]
    d_list = [coerce(d, DetBoxes) for d in dets]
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
            aps = "".join(f"{pct(float(a)):>8}" for a in self.ap[c])
            errs = "".join(f"{float(self.tp_errors[m][c]):8.3f}" for m in NUSC_TP_METRICS)
            lines.append(f"{cls:<22}{aps}{pct(float(self.class_ap[c])):>8}{errs}")
        me = self.mean_tp_errors
        lines.append(
            f"mAP {pct(self.mean_ap)}  mATE {me['trans_err']:.4f}  mASE {me['scale_err']:.4f}"
            f"  mAOE {me['orient_err']:.4f}  NDS(no vel/attr) {pct(self.nds_no_vel_attr)}"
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


