"""fnp.eval: hand-computed KITTI / nuScenes cases (the nuscenes-devkit cross-check is in tests/devkit).

KITTI note: OpenPCDet's ``get_thresholds`` keeps one threshold per TP while each TP moves recall
by more than 1/40, so the 41 precision samples are only all filled with >= ~80 valid GT. The
KITTI cases therefore use 80 cars (20 frames x 4) unless they say otherwise.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp import eval as fe

# ------------------------------------------------------------------------------------------
# KITTI helpers
# ------------------------------------------------------------------------------------------

N_FRAMES, PER_FRAME = 20, 4


def _car(i: int, x0: float = 10.0) -> tuple[list[float], list[float]]:
    """A car (LiDAR box) and a 50 px tall 2D box, separated from its neighbours."""
    box = [x0 + 8.0 * i, 2.0 * i, -1.0, 4.0, 1.8, 1.5, 0.1 * i]
    b2d = [100.0 * i, 100.0, 100.0 * i + 60.0, 150.0]
    return box, b2d


def _frames(
    n_frames: int = N_FRAMES, per: int = PER_FRAME, occluded: float = 0.0
) -> tuple[list[fe.KittiGT], list[fe.KittiDet]]:
    gts, dets = [], []
    for f in range(n_frames):
        cars = [_car(i) for i in range(per)]
        boxes = np.array([c[0] for c in cars])
        b2d = np.array([c[1] for c in cars])
        gts.append(fe.KittiGT(["Car"] * per, b2d, boxes, np.zeros(per), np.full(per, occluded)))
        scores = 0.9 - 0.01 * (f * per + np.arange(per)) / (n_frames * per)
        dets.append(fe.KittiDet(["Car"] * per, b2d, boxes, scores))
    return gts, dets


def _add_det(det: fe.KittiDet, name: str, box: list[float], b2d: list[float],
             score: float) -> fe.KittiDet:
    return fe.KittiDet(
        np.append(det.names, name),
        np.vstack([det.boxes2d, b2d]),
        np.vstack([det.boxes, box]),
        np.append(det.scores, score),
    )


def _add_gt(gt: fe.KittiGT, name: str, box: list[float], b2d: list[float],
            trunc: float = 0.0, occ: float = 0.0) -> fe.KittiGT:
    return fe.KittiGT(
        np.append(gt.names, name),
        np.vstack([gt.boxes2d, b2d]),
        np.vstack([gt.boxes, box]),
        np.append(gt.truncated, trunc),
        np.append(gt.occluded, occ),
    )


FAR_BOX = [60.0, -20.0, -1.0, 4.0, 1.8, 1.5, 0.0]
FAR_2D = [900.0, 200.0, 960.0, 250.0]


def _car_ap(res: fe.KittiResult, metric: str, diff: str = "Moderate") -> tuple[float, float]:
    return res.ap("Car", metric, diff, r40=True), res.ap("Car", metric, diff, r40=False)


# ------------------------------------------------------------------------------------------
# KITTI
# ------------------------------------------------------------------------------------------


def test_kitti_thresholds_hand():
    # 80 GT, 80 TPs: kept at i = 0 and every odd i -> 41 thresholds.
    s = np.linspace(1.0, 0.2, 80)
    thr = fe.kitti_thresholds(s, 80)
    assert len(thr) == 41
    np.testing.assert_allclose(thr, s[[0, *range(1, 80, 2)]])
    # Fewer GT than 40: every TP is a threshold.
    assert len(fe.kitti_thresholds(s[:5], 5)) == 5


def test_kitti_r40_vs_r11_hand_curve():
    prec = np.where(np.arange(41) <= 20, 1.0, 0.5)
    assert fe.kitti_ap_r40(prec) == pytest.approx((20 * 1.0 + 20 * 0.5) / 40)
    assert fe.kitti_ap_r11(prec) == pytest.approx((6 * 1.0 + 5 * 0.5) / 11)
    # Only recall 0 filled: R11 sees it, R40 does not.
    p0 = np.zeros(41)
    p0[0] = 1.0
    assert fe.kitti_ap_r40(p0) == 0.0
    assert fe.kitti_ap_r11(p0) == pytest.approx(1 / 11)


def test_kitti_perfect_detections():
    gts, dets = _frames()
    res = fe.kitti_eval(gts, dets)
    np.testing.assert_allclose(res.ap_r40[0], 1.0)
    np.testing.assert_allclose(res.ap_r11[0], 1.0)
    assert res.num_valid_gt[0].tolist() == [80, 80, 80]
    assert res.num_valid_gt[1].tolist() == [0, 0, 0]
    np.testing.assert_allclose(res.ap_r40[1:], 0.0)  # no pedestrians / cyclists
    assert "Car AP_R40" in res.format()
    # Mappings are accepted too.
    res2 = fe.kitti_eval([vars(g) for g in gts], [vars(d) for d in dets], classes=["Car"])
    np.testing.assert_allclose(res2.ap_r40, res.ap_r40[:1])


def test_kitti_few_gt_quirk():
    # 4 GT perfectly detected: 4 thresholds, positions 0..3 -> R40 = 3/40, R11 = 1/11.
    gts, dets = _frames(n_frames=1)
    res = fe.kitti_eval(gts, dets, classes=["Car"], metrics=["3d"])
    assert _car_ap(res, "3d") == (pytest.approx(3 / 40), pytest.approx(1 / 11))


def test_kitti_one_fp_above_all_tps():
    gts, dets = _frames()
    dets[0] = _add_det(dets[0], "Car", FAR_BOX, FAR_2D, 2.0)
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    # tp/(tp+1) rises with tp, so the interpolated precision is 80/81 everywhere.
    for m in ("bbox", "bev", "3d"):
        r40, r11 = _car_ap(res, m)
        assert r40 == pytest.approx(80 / 81)
        assert r11 == pytest.approx(80 / 81)


def test_kitti_misses():
    gts, dets = _frames()
    # keep only the 40 highest-scoring detections (frames 0..9)
    for f in range(10, N_FRAMES):
        dets[f] = fe.KittiDet([], np.zeros((0, 4)), np.zeros((0, 7)), [])
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    # 40 TPs of 80 GT -> thresholds at i = 0 and odd i: 21 -> positions 0..20 at precision 1.
    for m in ("bbox", "bev", "3d"):
        assert _car_ap(res, m) == (pytest.approx(20 / 40), pytest.approx(6 / 11))
    assert res.recall[0, 2, 1, 0] == pytest.approx(0.5)


def test_kitti_ties():
    gts, dets = _frames()
    for d in dets:
        d.scores[:] = 0.5
    res = fe.kitti_eval(gts, dets, classes=["Car"], metrics=["3d"])
    assert _car_ap(res, "3d") == (pytest.approx(1.0), pytest.approx(1.0))
    # An FP tied with every TP is active at every threshold.
    dets[3] = _add_det(dets[3], "Car", FAR_BOX, FAR_2D, 0.5)
    res = fe.kitti_eval(gts, dets, classes=["Car"], metrics=["3d"])
    assert _car_ap(res, "3d") == (pytest.approx(80 / 81), pytest.approx(80 / 81))


def test_kitti_score_tie_vs_overlap():
    # One GT, two detections with the same score: thresholds take the first (IoU 0.75), the
    # TP count takes the highest IoU one, the other is an FP: precision 1/2 at recall 1.
    gt = fe.KittiGT(["Car"], [[0, 0, 100, 60]], [[10, 0, -1, 4, 2, 1.5, 0]], [0], [0])
    a = [10.5, 0, -1, 4, 2, 1.5, 0]  # BEV IoU (3.5*2)/(8+8-7) = 7/9
    b = [10.1, 0, -1, 4, 2, 1.5, 0]
    det = fe.KittiDet(["Car", "Car"], [[0, 0, 100, 60]] * 2, [a, b], [0.5, 0.5])
    res = fe.kitti_eval([gt], [det], classes=["Car"], metrics=["bev"])
    assert res.precision[0, 0, 1, 0] == pytest.approx(0.5)
    assert res.precision[0, 0, 1, 1] == 0.0


def test_kitti_difficulty_filtering():
    gts, dets = _frames()
    occ_gts, _ = _frames(occluded=2.0)
    merged = []
    for g, og in zip(gts, occ_gts, strict=True):
        ob = og.boxes.copy()
        ob[:, 1] += 30.0  # elsewhere, undetected
        merged.append(
            fe.KittiGT(
                np.concatenate([g.names, og.names]), np.vstack([g.boxes2d, og.boxes2d]),
                np.vstack([g.boxes, ob]), np.concatenate([g.truncated, og.truncated]),
                np.concatenate([g.occluded, og.occluded]),
            )
        )
    res = fe.kitti_eval(merged, dets, classes=["Car"], metrics=["3d"])
    assert res.num_valid_gt[0].tolist() == [80, 80, 160]
    assert _car_ap(res, "3d", "Easy") == (pytest.approx(1.0), pytest.approx(1.0))
    assert _car_ap(res, "3d", "Moderate") == (pytest.approx(1.0), pytest.approx(1.0))
    # 80 TPs of 160 GT: thresholds at i = 0, 3, 7, ..., 79 (21) -> R40 1/2, R11 6/11.
    assert _car_ap(res, "3d", "Hard") == (pytest.approx(0.5), pytest.approx(6 / 11))


def test_kitti_truncation_and_height_levels():
    gt = fe.KittiGT(
        ["Car"] * 3,
        [[0, 0, 50, 45], [0, 0, 50, 30], [0, 0, 50, 60]],  # heights 45, 30, 60
        np.zeros((3, 7)) + [1, 1, 1, 1, 1, 1, 0],
        [0.0, 0.0, 0.4],
        [0, 1, 2],
    )
    res = fe.kitti_eval([gt], [fe.KittiDet([], [], [], [])], classes=["Car"], metrics=["bbox"])
    # Easy: only #0 (h 45 > 40, occ 0). Moderate: + #1 (h 30 > 25, occ 1). Hard: + #2.
    assert res.num_valid_gt[0].tolist() == [1, 2, 3]


def test_kitti_small_detection_ignored():
    gts, dets = _frames()
    dets[0] = _add_det(dets[0], "Car", FAR_BOX, [900.0, 200.0, 960.0, 230.0], 2.0)  # 30 px
    res = fe.kitti_eval(gts, dets, classes=["Car"], metrics=["3d"])
    assert _car_ap(res, "3d", "Easy") == (pytest.approx(1.0), pytest.approx(1.0))
    assert _car_ap(res, "3d", "Moderate")[0] == pytest.approx(80 / 81)


def test_kitti_dontcare_ignore():
    gts, dets = _frames()
    gts[0] = _add_gt(gts[0], "DontCare", [-1000, -1000, -1000, -1, -1, -1, -10],
                     [890.0, 190.0, 970.0, 260.0])
    dets[0] = _add_det(dets[0], "Car", FAR_BOX, FAR_2D, 2.0)  # inside the DontCare region
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    assert _car_ap(res, "bbox")[0] == pytest.approx(1.0)
    # OpenPCDet's Python port only applies DontCare to the 2D metric.
    assert _car_ap(res, "bev")[0] == pytest.approx(80 / 81)
    assert _car_ap(res, "3d")[0] == pytest.approx(80 / 81)
    res = fe.kitti_eval(gts, dets, classes=["Car"], dontcare_all_metrics=True)
    np.testing.assert_allclose(res.ap_r40[0], 1.0)


@pytest.mark.parametrize(
    ("cls", "neighbour", "other"), [("Car", "Van", "Truck"), ("Pedestrian", "Person_sitting",
                                                              "Cyclist")]
)
def test_kitti_neighbouring_class_ignore(cls, neighbour, other):
    gts, dets = _frames()
    for i, g in enumerate(gts):
        gts[i] = fe.KittiGT([cls] * len(g.names), g.boxes2d, g.boxes, g.truncated, g.occluded)
        dets[i] = fe.KittiDet([cls] * len(g.names), g.boxes2d, g.boxes, dets[i].scores)
    for name, expect in ((neighbour, 1.0), (other, 80 / 81)):
        g0 = _add_gt(gts[0], name, FAR_BOX, FAR_2D)
        d0 = _add_det(dets[0], cls, FAR_BOX, FAR_2D, 2.0)
        res = fe.kitti_eval([g0, *gts[1:]], [d0, *dets[1:]], classes=[cls], metrics=["3d"])
        assert res.ap(cls, "3d") == pytest.approx(expect), name


def test_kitti_loose_set_and_iou_strictness():
    gt = fe.KittiGT(["Car"] * 80, [[0, 0, 50, 50]] * 80,
                    [[8.0 * i, 0, 0, 4, 2, 1.5, 0] for i in range(80)], np.zeros(80), np.zeros(80))
    # shifted 1.0 m along x: IoU 3/5 = 0.6: below 0.7 (strict), above 0.5 (loose).
    det = fe.KittiDet(["Car"] * 80, gt.boxes2d, gt.boxes + [1.0, 0, 0, 0, 0, 0, 0],
                      np.linspace(1, 0.1, 80))
    strict = fe.kitti_eval([gt], [det], classes=["Car"], overlaps="strict")
    loose = fe.kitti_eval([gt], [det], classes=["Car"], overlaps="loose")
    assert strict.ap("Car", "3d") == 0.0
    assert loose.ap("Car", "3d") == pytest.approx(1.0)
    assert loose.ap("Car", "bbox") == pytest.approx(1.0)
    assert loose.min_overlaps[0].tolist() == [0.7, 0.5, 0.5]


# ------------------------------------------------------------------------------------------
# nuScenes helpers
# ------------------------------------------------------------------------------------------


def _box(x: float, y: float, yaw: float = 0.0, size=(4.0, 2.0, 1.5)) -> list[float]:
    return [x, y, 0.0, *size, yaw]


def test_nusc_perfect_all_classes():
    gts, dets = [], []
    for _f in range(3):
        names = list(fe.NUSC_CLASSES)
        boxes = [_box(3.0 * i + 1.0, 0.5 * i, 0.2 * i) for i in range(len(names))]
        gts.append(fe.GTBoxes(names, boxes, num_pts=np.full(len(names), 5)))
        dets.append(fe.DetBoxes(names, boxes, np.linspace(0.9, 0.5, len(names))))
    res = fe.nuscenes_eval(gts, dets)
    np.testing.assert_allclose(res.ap, 1.0)
    assert res.mean_ap == pytest.approx(1.0)
    for m in fe.NUSC_TP_METRICS:
        assert res.mean_tp_errors[m] == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(res.tp_errors["orient_err"][fe.NUSC_CLASSES.index("traffic_cone")])
    assert res.nds_no_vel_attr == pytest.approx(1.0)
    assert "velocity and attributes left out" in res.format()


def test_nusc_one_fp_above_tp_hand():
    gt = fe.GTBoxes(["car"], [_box(5, 0)])
    det = fe.DetBoxes(["car", "car"], [_box(20, 0), _box(5.3, 0.4)], [0.9, 0.8])
    md = fe.nusc_accumulate([gt], [det], "car", 1.0)
    # precision [0, 1/2] at recall [0, 1]: linearly interpolated p(r) = r / 2.
    r = np.linspace(0, 1, 101)
    np.testing.assert_allclose(md.precision, r / 2)
    ap = np.maximum(r[11:] / 2 - 0.1, 0).mean() / 0.9
    assert fe.nusc_calc_ap(md) == pytest.approx(ap)
    # ATE of the one match is 0.5 m.
    assert fe.nusc_calc_tp(md, 0.1, "trans_err") == pytest.approx(0.5)
    # Too far for 0.4 m: no match at all -> the devkit's "no predictions".
    md0 = fe.nusc_accumulate([gt], [det], "car", 0.4)
    assert fe.nusc_calc_ap(md0) == 0.0
    assert fe.nusc_calc_tp(md0, 0.1, "trans_err") == 1.0


def test_nusc_miss_and_errors():
    gt = fe.GTBoxes(["car", "car"], [_box(5, 0), _box(15, 0)])
    det = fe.DetBoxes(["car"], [_box(5.0, 0.0, 0.5, size=(4.0, 2.0, 0.75))], [0.7])
    md = fe.nusc_accumulate([gt], [det], "car", 2.0)
    # recall reaches 0.5: precision 1 up to it, 0 after (right=0).
    assert md.precision[50] == 1.0 and md.precision[51] == 0.0
    assert fe.nusc_calc_ap(md) == pytest.approx((40 * 0.9) / 90 / 0.9)
    assert fe.nusc_calc_tp(md, 0.1, "scale_err") == pytest.approx(0.5)
    assert fe.nusc_calc_tp(md, 0.1, "orient_err") == pytest.approx(0.5)


def test_nusc_ties_later_first():
    gt = fe.GTBoxes(["car"], [_box(5, 0)])
    det = fe.DetBoxes(["car", "car"], [_box(5.1, 0), _box(5.3, 0)], [0.5, 0.5])
    md = fe.nusc_accumulate([gt], [det], "car", 1.0)
    assert md.trans_err[0] == pytest.approx(0.3)  # the later one is taken first


def test_nusc_barrier_period():
    gt = fe.GTBoxes(["barrier", "car"], [_box(5, 0, 0.0), _box(15, 0, 0.0)])
    det = fe.DetBoxes(["barrier", "car"], [_box(5, 0, np.pi - 0.1), _box(15, 0, np.pi - 0.1)],
                      [0.5, 0.5])
    res = fe.nuscenes_eval([gt], [det], classes=["barrier", "car"])
    assert res.tp_errors["orient_err"][0] == pytest.approx(0.1)
    assert res.tp_errors["orient_err"][1] == pytest.approx(np.pi - 0.1)


def test_nusc_class_range_and_points():
    gt = fe.GTBoxes(
        ["car", "car", "pedestrian", "car"],
        [_box(10, 0), _box(55, 0), _box(0, 8), _box(20, 0)],
        num_pts=[10, 10, 3, 0],
    )
    det = fe.DetBoxes(["car", "pedestrian"], [_box(10, 0), _box(45, 0)], [0.9, 0.95])
    res = fe.nuscenes_eval([gt], [det], classes=["car", "pedestrian"])
    # car at 55 m (> 50) and the 0-point car are dropped: AP 1. Ped FP at 45 m (> 40) dropped;
    # the pedestrian GT is missed -> AP 0.
    assert res.ap[0].tolist() == pytest.approx([1.0] * 4)
    assert res.ap[1].tolist() == [0.0] * 4
    g, d = fe.nusc_filter([gt], [det])
    assert g[0].names.tolist() == ["car", "pedestrian"] and d[0].names.tolist() == ["car"]
    # explicit ego distances override hypot(x, y)
    gt2 = fe.GTBoxes(["car"], [_box(10, 0)], ego_dist=[60.0])
    assert len(fe.nusc_filter([gt2], [det])[0][0].names) == 0
    unf = fe.nuscenes_eval([gt], [det], classes=["car"], class_range=None)
    assert unf.ap[0, 0] < 1.0


def test_split_ap():
    per = {c: float(i) / 10 for i, c in enumerate(fe.NUSC_CLASSES)}
    s1 = fe.split_ap(per, "setting1")
    base, novel = fe.SPLITS["setting1"]
    assert len(base) == 6 and len(novel) == 4
    assert s1.ap_b == pytest.approx(np.mean([per[c] for c in base]))
    assert s1.ap_n == pytest.approx(np.mean([per[c] for c in novel]))
    s2 = fe.split_ap(per, "setting2")
    assert s2.base == ("car", "bicycle", "pedestrian") and len(s2.novel) == 7
    s3 = fe.split_ap(per, "setting3")
    assert math.isnan(s3.ap_b) and s3.ap_n == pytest.approx(np.mean(list(per.values())))
    assert "AP_N" in s1.format()
    assert set(base) | set(novel) == set(fe.NUSC_CLASSES) == set(s2.base) | set(s2.novel)


# ------------------------------------------------------------------------------------------
# Recall
# ------------------------------------------------------------------------------------------


def test_ar_novel_agnostic():
    gt = fe.GTBoxes(
        ["truck", "bus", "car", "truck"],
        [_box(10, 0), _box(20, 0), _box(30, 0), _box(40, 0)],
        num_pts=[5, 5, 5, 0],
    )
    # truck matched by a "car" prediction at IoU 3/5 = 0.6; bus unmatched; base car ignored;
    # the 0-point truck is dropped.
    det = fe.DetBoxes(["car", "car"], [_box(11, 0), _box(30, 0)], [0.9, 0.8])
    r = fe.ar_novel([gt], [det], "setting1")
    assert r.num_gt == 2
    assert r.num_recalled.tolist() == [1, 1, 0]
    np.testing.assert_allclose(r.recall, [0.5, 0.5, 0.0])
    assert r.ar_n == pytest.approx(1 / 3)
    assert "AR_N" in r.format()
    # IoU must be strictly greater: threshold 0.6 exactly misses (up to float32).
    r2 = fe.class_agnostic_recall([gt], [det], ["truck"], iou_thresholds=[0.59, 0.61])
    assert r2.num_recalled.tolist() == [1, 0]


def test_recall_by_range():
    gt = fe.GTBoxes(["car", "car", "car", "truck"],
                    [_box(10, 0), _box(0, 30), _box(50, 0), _box(-25, 0)])
    det = fe.DetBoxes(["car", "truck", "car"], [_box(10, 0), _box(50, 0), _box(-25, 0)])
    ag = fe.recall_by_range([gt], [det], ["car", "truck"])
    assert ag.num_gt.tolist() == [1, 2, 1]
    np.testing.assert_allclose(ag.recall, [1.0, 0.5, 1.0])
    ca = fe.recall_by_range([gt], [det], ["car", "truck"], class_aware=True)
    np.testing.assert_allclose(ca.recall, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(ca.per_class["car"], [1.0, 0.0, 0.0])
    assert math.isnan(ca.per_class["truck"][0])
    assert "40m+" in ca.format()


# ------------------------------------------------------------------------------------------
# KITTI: the batched evaluation vs a scalar, line-by-line reading of compute_statistics_jit
# ------------------------------------------------------------------------------------------


def _scalar_stats(ov, ig_gt, ig_det, scores, dc_hit, min_ov, thresh, compute_fp,
                  ga=None, da=None):
    """One frame, one threshold, loops only (ov: (N_det, M_gt); dc_hit: (N_det,) or None)."""
    n = len(scores)
    assigned = [False] * n
    ign_thr = [compute_fp and scores[j] < thresh for j in range(n)]
    tp = fp = fn = 0
    sim = 0.0
    tps = []
    for i in range(len(ig_gt)):
        if ig_gt[i] == -1:
            continue
        det_idx, valid, max_ov, assigned_ignored = -1, -1e7, 0.0, False
        for j in range(n):
            if ig_det[j] == -1 or assigned[j] or ign_thr[j]:
                continue
            o = ov[j, i]
            if not compute_fp and o > min_ov and scores[j] > valid:
                det_idx, valid = j, scores[j]
            elif compute_fp and o > min_ov and (o > max_ov or assigned_ignored) and ig_det[j] == 0:
                max_ov, det_idx, valid, assigned_ignored = o, j, 1, False
            elif compute_fp and o > min_ov and valid == -1e7 and ig_det[j] == 1:
                det_idx, valid, assigned_ignored = j, 1, True
        if valid == -1e7 and ig_gt[i] == 0:
            fn += 1
        elif valid != -1e7 and (ig_gt[i] == 1 or ig_det[det_idx] == 1):
            assigned[det_idx] = True
        elif valid != -1e7:
            tp += 1
            tps.append(scores[det_idx])
            if ga is not None:
                sim += (1.0 + math.cos(ga[i] - da[det_idx])) / 2.0
            assigned[det_idx] = True
    if compute_fp:
        for j in range(n):
            if not (assigned[j] or ig_det[j] != 0 or ign_thr[j]):
                if dc_hit is not None and dc_hit[j]:
                    continue
                fp += 1
    return tp, fp, fn, tps, sim


def _scalar_clean(gt, det, cls, diff):
    c = cls.lower()
    neighbour = {"car": "van", "pedestrian": "person_sitting"}.get(c)
    ig_gt, nv = [], 0
    for name, b2, tr, oc in zip(gt.names, gt.boxes2d, gt.truncated, gt.occluded, strict=True):
        hard = (oc > fe.MAX_OCCLUSION[diff] or tr > fe.MAX_TRUNCATION[diff]
                or b2[3] - b2[1] <= fe.MIN_HEIGHT[diff])
        if name.lower() == c:
            ig_gt.append(1 if hard else 0)
            nv += not hard
        elif name.lower() == neighbour:
            ig_gt.append(1)
        else:
            ig_gt.append(-1)
    ig_det = []
    for name, b2 in zip(det.names, det.boxes2d, strict=True):
        f = 0 if name.lower() == c else -1
        ig_det.append(1 if abs(b2[3] - b2[1]) < fe.MIN_HEIGHT[diff] else f)
    return ig_gt, ig_det, nv


def _scalar_overlaps(gt, det, metric):
    ov = np.zeros((len(det.names), len(gt.names)))
    fn = {"bbox": fe_iou("iou_2d"), "bev": fe_iou("iou_bev"), "3d": fe_iou("iou_3d")}[metric]
    for i in range(len(det.names)):
        for j in range(len(gt.names)):
            if gt.names[j] == "DontCare":
                continue
            a = det.boxes2d[i:i + 1] if metric == "bbox" else det.boxes[i:i + 1]
            b = gt.boxes2d[j:j + 1] if metric == "bbox" else gt.boxes[j:j + 1]
            ov[i, j] = float(fn(a, b)[0, 0])
    dc = []
    for i in range(len(det.names)):
        best = 0.0
        for j in range(len(gt.names)):
            if gt.names[j] != "DontCare":
                continue
            a, b = det.boxes2d[i], gt.boxes2d[j]
            iw = min(a[2], b[2]) - max(a[0], b[0])
            ih = min(a[3], b[3]) - max(a[1], b[1])
            if iw > 0 and ih > 0:
                best = max(best, iw * ih / ((a[2] - a[0]) * (a[3] - a[1])))
        dc.append(best)
    return ov, np.array(dc)


def fe_iou(name):
    import fnp

    return getattr(fnp, name)


def _random_kitti(rng, n_frames):
    names = np.array(["Car", "Van", "Pedestrian", "DontCare"])
    gts, dets = [], []
    for _ in range(n_frames):
        m, n = int(rng.integers(0, 7)), int(rng.integers(0, 9))
        gb = np.column_stack([rng.uniform(0, 12, (m, 2)), np.zeros(m), rng.uniform(1, 4, (m, 3)),
                              rng.uniform(-3, 3, m)])
        g2 = np.column_stack([rng.uniform(0, 300, (m, 2)), np.zeros((m, 2))])
        g2[:, 2:] = g2[:, :2] + rng.uniform(10, 80, (m, 2))
        gts.append(fe.KittiGT(rng.choice(names, m, p=[0.6, 0.15, 0.1, 0.15]), g2, gb,
                              rng.choice([0.0, 0.2, 0.4, 0.6], m), rng.integers(0, 4, m),
                              alpha=rng.uniform(-3, 3, m)))
        src = rng.integers(0, max(m, 1), n)
        db = gb[src] + rng.normal(0, 0.3, (n, 7)) if m else rng.uniform(1, 3, (n, 7))
        db[:, 3:6] = np.abs(db[:, 3:6]) + 0.5
        d2 = (g2[src] if m else np.tile([0.0, 0, 50, 50], (n, 1))) + rng.normal(0, 4, (n, 4))
        d2[:, 2:] = np.maximum(d2[:, 2:], d2[:, :2] + 1)
        dets.append(fe.KittiDet(rng.choice(["Car", "Pedestrian"], n, p=[0.8, 0.2]), d2, db,
                                np.round(rng.random(n), 1), alpha=rng.uniform(-3, 3, n)))
    return gts, dets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kitti_batched_matches_scalar(seed):
    """Precision, recall and AOS curves of kitti_eval vs loops over frames and thresholds."""
    _check_against_scalar(np.random.default_rng(seed), 25)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_kitti_batched_matches_scalar_property(seed, n_frames):
    _check_against_scalar(np.random.default_rng(seed), n_frames, need_all=False)


def _check_against_scalar(rng, n_frames, need_all=True):
    gts, dets = _random_kitti(rng, n_frames)
    res = fe.kitti_eval(gts, dets, classes=["Car", "Pedestrian"], metrics=["bbox", "bev"],
                        overlaps={"Car": (0.5, 0.5, 0.5), "Pedestrian": (0.3, 0.3, 0.3)})
    seen = np.zeros(3)
    for mi, met in enumerate(("bbox", "bev")):
        per = [_scalar_overlaps(g, d, met) for g, d in zip(gts, dets, strict=True)]
        for ci, (cls, min_ov) in enumerate((("Car", 0.5), ("Pedestrian", 0.3))):
            for diff in (0, 1, 2):
                tps, flags, nv = [], [], 0
                for (ov, dc), g, d in zip(per, gts, dets, strict=True):
                    ig_gt, ig_det, k = _scalar_clean(g, d, cls, diff)
                    nv += k
                    dc_hit = dc > min_ov if met == "bbox" else None
                    flags.append((ov, ig_gt, ig_det, d.scores, dc_hit, g.alpha, d.alpha))
                    tps += _scalar_stats(ov, ig_gt, ig_det, d.scores, dc_hit, min_ov, 0, False)[3]
                assert res.num_valid_gt[ci, diff] == nv
                if nv == 0:
                    continue
                thr = fe.kitti_thresholds(tps, nv)
                p, r, a = np.zeros(41), np.zeros(41), np.zeros(41)
                for k, t in enumerate(thr):
                    tp = fp = fn = sim = 0
                    for ov, ig_gt, ig_det, sc, dc_hit, ga, da in flags:
                        s = _scalar_stats(ov, ig_gt, ig_det, sc, dc_hit, min_ov, t, True, ga, da)
                        tp, fp, fn, sim = tp + s[0], fp + s[1], fn + s[2], sim + s[4]
                    p[k] = tp / (tp + fp) if tp + fp else 0.0
                    r[k] = tp / (tp + fn) if tp + fn else 0.0
                    a[k] = sim / (tp + fp) if tp + fp else 0.0
                    seen += (tp, fp, fn)
                for x in (p, r, a):
                    x[: len(thr)] = np.maximum.accumulate(x[: len(thr)][::-1])[::-1]
                np.testing.assert_allclose(res.precision[ci, mi, diff], p, atol=1e-12)
                np.testing.assert_allclose(res.recall[ci, mi, diff], r, atol=1e-12)
                if met == "bbox":
                    if res.aos is None:  # no detection at all: AOS is not computed
                        assert sum(len(d.scores) for d in dets) == 0
                        continue
                    np.testing.assert_allclose(res.aos[ci, diff], a, atol=1e-12)
    if need_all:
        assert (seen > 0).all()  # TPs, FPs and FNs all occurred


def test_kitti_aos_hand():
    gts, dets = _frames()
    for g, d in zip(gts, dets, strict=True):
        g.alpha = np.zeros(len(g.names))
        d.alpha = np.full(len(d.names), np.pi / 2)  # every TP 90 degrees off: similarity 1/2
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    np.testing.assert_allclose(res.aos_r40[0], 0.5)
    assert "aos" in res.format()
    # without alphas (or all -10 as in files without them) there is no AOS
    assert fe.kitti_eval(*_frames(), classes=["Car"]).aos is None


def test_kitti_degenerate_rows_match_nothing():
    gts, dets = _frames()
    # a zero-size 3D box and an empty 2D box above every TP: they are FPs, not errors
    dets[0] = _add_det(dets[0], "Car", [10, 0, -1, 0.0, 1.8, 1.5, 0], [0, 100, 60, 150], 2.0)
    dets[1] = _add_det(dets[1], "Car", [10, 0, -1, 4, 1.8, 1.5, 0], [100, 100, 100, 150], 2.0)
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    assert res.ap("Car", "3d") == pytest.approx(80 / 82)
    assert res.ap("Car", "bbox") == pytest.approx(80 / 82)


def test_kitti_size_zero_in_float32_matches_nothing():
    """1e-300 is > 0 in float64 but 0 in the float32 kernels: a false positive, not an error."""
    gts, dets = _frames()
    dets[0] = _add_det(dets[0], "Car", [10, 0, -1, 1e-300, 1.8, 1.5, 0], [0, 100, 60, 150], 2.0)
    dets[1] = _add_det(dets[1], "Car", [10, 0, -1, 4, 1.8, 1.5, 0], [100, 100, 100, 150], 2.0)
    res = fe.kitti_eval(gts, dets, classes=["Car"])
    assert res.ap("Car", "3d") == pytest.approx(80 / 82)


def test_kitti_no_gt_is_na():
    gts, dets = _frames(n_frames=2)
    res = fe.kitti_eval(gts, dets, classes=["Car", "Cyclist"])
    assert "n/a" in res.format().split("Cyclist")[1]
    d = res.to_dict()
    assert d["Cyclist"]["AP_R40"]["3d"]["Moderate"] is None
    assert d["Car"]["AP_R40"]["3d"]["Moderate"] == pytest.approx(res.ap("Car", "3d"))


KITTI_ROOT = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti" / "avod"
              / "training")


@pytest.mark.skipif(not (KITTI_ROOT / "label_2").is_dir(),
                    reason=f"real KITTI labels not found at {KITTI_ROOT}")
def test_kitti_real_labels_match_the_former_per_frame_code():
    """Real KITTI labels (DontCare, Van, truncation, occlusion), noisy copies as detections:
    the batched evaluation gives the former per-frame code's curves bit for bit."""
    import sys

    from fnp.data import kitti

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    from reference import kitti_eval as ref

    rng = np.random.default_rng(0)
    gts, dets, rg, rd = [], [], [], []
    for _rep in range(6):
        for f in sorted((KITTI_ROOT / "label_2").glob("*.txt")):
            g = kitti.read_labels(f, kitti.read_calib(KITTI_ROOT / "calib" / f.name))
            keep = [i for i, n in enumerate(g.names) if n != "DontCare"]
            b = g.boxes[keep] + rng.normal(0, 0.1, (len(keep), 7)) * [1, 1, 1, 0.3, 0.3, 0.3, 0.5]
            b2 = g.boxes2d[keep] + rng.normal(0, 2, (len(keep), 4))
            sc = rng.random(len(keep))
            names = [g.names[i] for i in keep]
            gts.append(fe.KittiGT(g.names, g.boxes2d, g.boxes, g.truncated, g.occluded))
            dets.append(fe.KittiDet(names, b2, b, sc))
            rg.append(ref.KittiGT(g.names, g.boxes2d, np.nan_to_num(g.boxes), g.truncated,
                                  g.occluded))
            rd.append(ref.KittiDet(names, b2, b, sc))
    new = fe.kitti_eval(gts, dets)
    old = ref.kitti_eval(rg, rd)
    for k in ("precision", "recall", "ap_r40", "ap_r11", "num_valid_gt"):
        assert np.array_equal(getattr(new, k), getattr(old, k)), k
    assert 0.3 < new.ap("Car", "3d") < 1.0
