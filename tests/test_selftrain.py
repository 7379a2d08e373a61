"""Tests for fnp.selftrain: the seeker / detector label merge, the round's frames and the
state a round carries to the next (EMA thresholds, bank, seeker-in-bank)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp import _core
from fnp.boxset import BoxSet, Source
from fnp.memory import EGO_BOX, BankConfig, MemoryBank
from fnp.selftrain import (
    MERGE_DROP_KEYS,
    RelabelConfig,
    RoundFrame,
    SelfTrainState,
    merge_pseudo_labels,
    relabel_round,
    round_frame,
)


def _b(x: float, y: float, dx: float = 2.0, dy: float = 1.0, yaw: float = 0.0) -> list[float]:
    return [x, y, -1.0, dx, dy, 1.5, yaw]


_size = st.sampled_from([-1.0, 0.0, 1e-3, 0.5, 2.0])
IDS = tuple(str(i) for i in range(10))  # class ids 0-9 by name


def _bs(boxes: object, scores: object, labels: object, source: Source = Source.SEEKER) -> BoxSet:
    lab = np.asarray(labels, np.int64).reshape(-1)
    return BoxSet(np.asarray(boxes, np.float64).reshape(-1, 7), lab, IDS, np.asarray(scores, np.float64),
                  np.full(len(lab), source, np.int8))


def _merge(sb: object, ss: object, sl: object, db: object, ds: object, dl: object, gt: object = None,
           prev: tuple[object, object] | None = None, **kw: object) -> tuple[BoxSet, dict[str, int]]:
    """`merge_pseudo_labels` of plain arrays (seeker boxes / scores / ids, detector ...)."""
    previous = None if prev is None else _bs(prev[0], np.ones(len(np.asarray(prev[1]))), prev[1],
                                             Source.DETECTOR)
    return merge_pseudo_labels(_bs(sb, ss, sl), _bs(db, ds, dl, Source.DETECTOR), gt,  # type: ignore[arg-type]
                               previous=previous, **kw)


def _rows(m: BoxSet, sb: np.ndarray, db: np.ndarray) -> list[tuple[int, int]]:
    """(source, input row) of each merged row, the row found by its box (the oracle:
    every input box here is distinct)."""
    out = []
    for box, src in zip(m.boxes, m.source.tolist(), strict=True):
        inp = sb if src == Source.SEEKER else db
        hit = np.flatnonzero((inp == box).all(axis=1))
        assert len(hit) == 1
        out.append((src, int(hit[0])))
    return sorted(out)


def test_merge_nms_class_agnostic_across_sources() -> None:
    seeker = np.array([_b(10, 0), _b(20, 0), _b(20.1, 0)])  # last two: camera duplicates
    det = np.array([_b(10.2, 0.1), _b(30, 5), _b(40, 0)])
    m, _ = _merge(seeker, [0.6, 0.5, 0.55], [7, 7, 7], det, [0.3, 0.2, 0.9], [8, 8, 8])
    # det 0 overlaps seeker 0 (higher score) although the class differs.
    assert _rows(m, seeker, det) == [
        (Source.SEEKER, 0),
        (Source.SEEKER, 2),
        (Source.DETECTOR, 1),
        (Source.DETECTOR, 2),
    ]
    assert (m.of_source(Source.DETECTOR).labels == 8).all() and m.classes == IDS
    # seeker rows first, then detector rows, each in input order
    assert m.source.tolist() == [1, 1, 2, 2] and m.scores.tolist() == [0.6, 0.55, 0.2, 0.9]


def test_merge_rejects_gt_and_ego_overlap_and_empty() -> None:
    gt = np.array([_b(15, 3)])
    seeker = np.array([_b(15.5, 3.2), _b(0.0, -1.0, 4.0, 2.0, np.pi / 2), _b(25, 0, 0.0, 1.0)])
    det = np.array([_b(35, 0), _b(15, 8)])
    m, _ = _merge(seeker, [0.9, 0.9, 0.9], [1, 1, 1], det, [0.2, 0.2], [1, 1], gt)
    assert _rows(m, seeker, det) == [
        (Source.DETECTOR, 0),
        (Source.DETECTOR, 1),
    ]
    iou = _core.iou_bev(m.boxes, np.concatenate([gt, EGO_BOX[None]]))
    assert (iou <= 0.1).all()
    # Without an ego box the ego-overlapping seeker box survives.
    m2, _ = _merge(seeker, [0.9] * 3, [1] * 3, det, [0.2] * 2, [1] * 2, gt, ego_box=None)
    assert (Source.SEEKER, 1) in set(_rows(m2, seeker, det))


def test_merge_consistency_filter_off_by_default() -> None:
    det = np.array([_b(10, 0), _b(20, 0), _b(30, 0)])
    prev = np.array([_b(10.3, 0.1), _b(20, 0), _b(45, 0)])
    empty = np.zeros((0, 7))
    off, _ = _merge(empty, [], [], det, [0.5] * 3, [1, 1, 1])
    assert len(off) == 3
    on, dropped = _merge(empty, [], [], det, [0.5] * 3, [1, 1, 1], prev=(prev, [1, 2, 1]))
    # det 0 matched (same class, IoU >= 0.3); det 1 matched a box of another class.
    assert _rows(on, empty, det) == [(Source.DETECTOR, 0)] and dropped["inconsistent"] == 2
    # A dropped detector box no longer suppresses a lower-score seeker box.
    seeker = np.array([_b(20.2, 0)])
    on2, _ = _merge(seeker, [0.1], [1], det, [0.5] * 3, [1, 1, 1], prev=(prev, [1, 2, 1]))
    assert (Source.SEEKER, 0) in set(_rows(on2, seeker, det))


def test_merge_empty_inputs() -> None:
    e = np.zeros((0, 7))
    m, dropped = _merge(e, [], [], e, [], [], e)
    assert len(m) == 0 and m.boxes.shape == (0, 7) and sum(dropped.values()) == 0


def test_merge_drops_and_counts_zero_height_detector_boxes() -> None:
    # dz <= 0 used to pass the dx / dy filter and stop training inside nms_bev
    det = np.array([_b(10, 0), [20, 0, -1, 2, 1, 0.0, 0], [30, 0, -1, 2, 1, -1.0, 0]])
    m, dropped = _merge(np.zeros((0, 7)), [], [], det, [0.5, 0.6, 0.7], [1, 1, 1])
    assert _rows(m, np.zeros((0, 7)), det) == [(Source.DETECTOR, 0)]
    assert dropped["empty_detector"] == 2 and dropped["empty_seeker"] == 0
    assert set(dropped) == set(MERGE_DROP_KEYS)


@settings(max_examples=80, deadline=None)
@given(
    seeker=st.lists(st.tuples(_size, _size, _size), max_size=5),
    det=st.lists(st.tuples(_size, _size, _size), max_size=5),
    gt=st.lists(st.tuples(_size, _size, _size), max_size=2),
    prev=st.booleans(),
)
def test_merge_any_sizes(seeker, det, gt, prev) -> None:  # type: ignore[no-untyped-def]
    """Over every mix of sizes (negative, zero, tiny, normal, any axis), the merge
    never raises, keeps only boxes with all sizes > 0 and counts every empty box."""

    def boxes(sizes, x0):  # type: ignore[no-untyped-def]
        return np.array([[x0 + 7 * i, 0, -1, *s, 0.1 * i] for i, s in enumerate(sizes)]).reshape(-1, 7)

    sb, db, gb = boxes(seeker, 10), boxes(det, 12), boxes(gt, 50)
    m, dropped = _merge(sb, [0.5] * len(seeker), [1] * len(seeker), db, [0.4] * len(det), [1] * len(det), gb,
                        prev=(db, [1] * len(det)) if prev else None)
    assert (m.boxes[:, 3:6] > 0).all()
    assert dropped["empty_seeker"] == sum(min(s) <= 0 for s in seeker)
    assert dropped["empty_detector"] == sum(min(s) <= 0 for s in det)
    n_in = len(seeker) + len(det)
    assert len(m) == n_in - sum(dropped.values())


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"detector": _bs([[10, 0, 0, 2, 1, np.nan, 0]], [0.5], [1])}, "detector.boxes: row 0 is not finite"),
        ({"seeker": _bs([[np.inf, 0, 0, 2, 1, 1, 0]], [0.5], [1])}, r"seeker.boxes: row 0 is not finite"),
        ({"detector": _bs([_b(10, 0)], [np.nan], [1])}, r"detector.scores: row 0 is not finite"),
        ({"gt_boxes": [[10, 0, 0, 2, 1, 1, np.nan]]}, r"gt_boxes: row 0 is not finite"),
        ({"gt_boxes": np.ones((1, 8))}, r"gt_boxes: expected shape \(M, 7\)"),
        ({"detector": BoxSet.empty(("a",))}, r"detector: classes \['a'\] differ from the seeker's"),
        ({"detector": np.ones((1, 7))}, "detector: expected a fnp.BoxSet, got ndarray"),
        ({"previous": _bs([[0, 0, 0, 1, 1, 1, np.nan]], [1], [1])}, r"previous.boxes: row 0 is not finite"),
    ],
)
def test_merge_rejects_bad_input_by_name(kw: dict[str, object], msg: str) -> None:
    args: dict[str, object] = {"seeker": _bs(np.zeros((0, 7)), [], []),
                               "detector": _bs([_b(10, 0)], [0.5], [1])}
    args.update(kw)
    with pytest.raises(ValueError, match=msg):
        merge_pseudo_labels(**args)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# The round's frames and state
# ---------------------------------------------------------------------------


def test_round_frame_keeps_base_gt_and_novel_seeker_boxes() -> None:
    classes = ("Car", "Pedestrian", "Cyclist")
    gt = np.array([_b(0, 0), _b(5, 0), _b(9, 0)])
    seek = np.array([_b(1, 1), _b(2, 2), _b(3, 3), _b(4, 4)])
    rf = round_frame("7", BoxSet.from_names(gt, ["Car", "Pedestrian", "Van"], source=Source.BASE_GT),
                     BoxSet.from_names(seek, ["Pedestrian", "Car", "Tram", "Cyclist"], [0.9, 0.8, 0.7, 0.6]),
                     classes, novel_ids=(1, 2), base_ids=(0,))
    assert rf.frame_id == "7"
    np.testing.assert_array_equal(rf.base.boxes, gt[:1])
    assert rf.base.labels.tolist() == [0] and rf.base.classes == rf.seek.classes == classes
    np.testing.assert_array_equal(rf.seek.boxes, seek[[0, 3]])
    assert rf.seek.labels.tolist() == [1, 2] and rf.seek.scores.tolist() == [0.9, 0.6]
    assert (rf.base.source == int(Source.BASE_GT)).all() and (rf.seek.source == int(Source.SEEKER)).all()


def _points_in(box: list[float], n: int = 12) -> np.ndarray:
    rng = np.random.default_rng(0)
    b = np.asarray(box)
    local = (rng.random((n, 3)) - 0.5) * b[3:6] * 0.8
    return np.concatenate([local + b[:3], np.zeros((n, 1))], axis=1).astype(np.float32)


def _one_frame() -> tuple[RoundFrame, BoxSet, np.ndarray]:
    seek = np.array([_b(10, 5, 0.8, 0.8)])
    rf = RoundFrame("0", _bs(np.zeros((0, 7)), [], [], Source.BASE_GT), _bs(seek, [0.7], [1]))
    det = np.array([_b(20, -5, 0.8, 0.8)])
    pred = _bs(det, [0.95], [1], Source.DETECTOR)
    pts = np.concatenate([_points_in(seek[0].tolist()), _points_in(det[0].tolist())])
    return rf, pred, pts


@pytest.mark.parametrize("preset", ["fixed", "reference"])
def test_state_relabel_equals_the_round_with_its_lifetime_rule(preset: str) -> None:
    """`SelfTrainState.relabel` is `relabel_round` after a new bank lifetime: the reference
    bank (reset each epoch) restarts the EMA and takes the seeker boxes again, the fixed one
    keeps both."""
    rf, pred, pts = _one_frame()
    cfg = RelabelConfig(novel_ids=(1,), base_ids=(0,), ema_momentum=0.5, min_score=0.1, base_precision=None)
    bank_cfg = (BankConfig.reference if preset == "reference" else BankConfig.fixed)((1,), 4)
    st = SelfTrainState(MemoryBank(bank_cfg))
    for _ in range(2):
        ema_before = dict(st.ema)
        res = st.relabel([pred], [rf], cfg, lambda i: pts, ("Car", "Ped"))
        assert st.seeker_in_bank
        reset = bank_cfg.reset_each_epoch
        e0 = cfg.min_score if reset or not ema_before else ema_before[1]
        assert st.ema[1] == pytest.approx(0.5 * e0 + 0.5 * 0.95)
        if reset:  # emptied, then this round's detector box (reference keeps detector boxes only)
            assert [o.source for o in st.bank] == [Source.DETECTOR]
        assert res.info["novel_kept"] == 1 and res.info["n_seeker_labels"] == 1
    assert any(o.source == Source.DETECTOR for o in st.bank)


def test_state_relabel_offers_seeker_boxes_once_per_lifetime() -> None:
    rf, pred, pts = _one_frame()
    cfg = RelabelConfig(novel_ids=(1,), base_ids=(0,), base_precision=None)
    st = SelfTrainState(MemoryBank(BankConfig.fixed((1,), 4)))
    st.relabel([pred], [rf], cfg, lambda i: pts)
    n_seeker = sum(o.source == Source.SEEKER for o in st.bank)
    st.relabel([pred], [rf], cfg, lambda i: pts)
    assert sum(o.source == Source.SEEKER for o in st.bank) == n_seeker == 1
    # the round alone, told the seeker boxes are not in the bank, offers them again
    again = relabel_round([pred], [rf], dict(st.ema), st.bank, False, cfg, lambda i: pts)
    assert again.info["n_seeker_labels"] == 1
