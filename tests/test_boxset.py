"""Tests for fnp.boxset.BoxSet: validation by field, the row operations (select, concat,
sorted_by_score, of_classes, with_classes) against plain-numpy oracles, names <-> ids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp
from fnp.boxset import BoxSet, Source

CLASSES = ("Car", "Pedestrian", "Cyclist")


def _set(k: int, seed: int = 0, with_2d: bool = True) -> BoxSet:
    rng = np.random.default_rng(seed)
    return BoxSet(rng.normal(size=(k, 7)), rng.integers(0, len(CLASSES), k), CLASSES,
                  rng.integers(0, 4, k) / 4.0,  # ties on purpose
                  rng.integers(0, 4, k).astype(np.int8),
                  rng.normal(size=(k, 4)) if with_2d else None,
                  tuple(f"cam{i}" for i in rng.integers(0, 3, k)) if with_2d else None)


def _valid() -> dict[str, object]:
    return {"boxes": np.ones((2, 7)), "labels": np.array([0, 2]), "classes": CLASSES,
            "scores": np.array([0.5, 0.7]), "source": np.array([1, 2], np.int8)}


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"boxes": np.ones((2, 6))}, r"BoxSet.boxes: expected shape \(K, 7\), got \(2, 6\)"),
        ({"boxes": np.ones(7)}, r"BoxSet.boxes: expected shape \(K, 7\), got \(7,\)"),
        ({"boxes": np.array([["a"] * 7] * 2)}, "BoxSet.boxes: expected real numbers, got dtype <U1"),
        ({"labels": np.array([0, 3])}, r"BoxSet.labels: row 1 is 3, expected a class id in \[0, 3\)"),
        ({"labels": np.array([-1, 0])}, r"BoxSet.labels: row 0 is -1"),
        ({"labels": np.array([0.0, 1.0])}, "BoxSet.labels: expected integer class ids, got dtype float64"),
        ({"labels": np.array([True, False])}, "BoxSet.labels: expected integer class ids, got dtype bool"),
        ({"labels": np.array([0, 1, 2])}, r"BoxSet.labels: expected shape \(2,\), got \(3,\)"),
        ({"scores": np.ones(3)}, r"BoxSet.scores: expected shape \(2,\), got \(3,\)"),
        ({"source": np.array([1, 9])}, r"BoxSet.source: row 1 is 9, expected a Source"),
        ({"source": np.array([1, 300])}, r"BoxSet.source: row 1 is 300"),  # not wrapped to int8
        ({"source": np.array([1.0, 2.0])}, "BoxSet.source: expected integer Source values"),
        ({"boxes2d": np.ones((2, 5))}, r"BoxSet.boxes2d: expected shape \(2, 4\), got \(2, 5\)"),
        ({"cameras": ("a",)}, "BoxSet.cameras: expected 2 camera names, got 1"),
        ({"cameras": "ab"}, "BoxSet.cameras: expected 2 camera names, got the string"),
        ({"classes": ("Car", "Car", "Cyclist")}, "BoxSet.classes: expected unique class names"),
        ({"classes": "Car"}, "BoxSet.classes: expected a sequence of class names"),
    ],
)
def test_validation_names_the_field(kw: dict[str, object], msg: str) -> None:
    args = _valid()
    args.update(kw)
    with pytest.raises(ValueError, match=msg):
        BoxSet(**args)  # type: ignore[arg-type]


def test_dtypes_are_the_documented_ones_and_no_copy_when_already() -> None:
    b = np.ones((2, 7))
    s = BoxSet(b, [0, 1], CLASSES, [1, 0], Source.DETECTOR)  # one Source for all rows
    assert s.boxes is b
    assert (s.boxes.dtype, s.labels.dtype, s.scores.dtype, s.source.dtype) == (
        np.float64, np.int64, np.float64, np.int8)
    assert s.source.tolist() == [2, 2]
    s32 = BoxSet(b.astype(np.float32), np.array([0, 1], np.int32), CLASSES, np.ones(2, np.float32),
                 np.array([1, 1]))
    assert s32.boxes.dtype == np.float64 and s32.labels.dtype == np.int64


def test_empty_sets() -> None:
    e = BoxSet.empty(CLASSES)
    assert len(e) == 0 and e.boxes.shape == (0, 7) and e.names == [] and e.classes == CLASSES
    assert e.boxes2d is None and e.cameras is None
    e2 = BoxSet.empty(CLASSES, with_2d=True)
    assert e2.boxes2d is not None and e2.boxes2d.shape == (0, 4) and e2.cameras == ()
    assert len(e.sorted_by_score()) == len(e.select([])) == len(e.of_classes(["Car"])) == 0
    assert len(BoxSet.concat([e, e])) == 0
    # empty lists in: (0, 7), not (0,)
    f = BoxSet.from_names([], [], [], classes=CLASSES, boxes2d=[], cameras=[])
    assert f.boxes.shape == (0, 7) and f.boxes2d is not None and f.boxes2d.shape == (0, 4)


@settings(max_examples=60, deadline=None)
@given(names=st.lists(st.sampled_from(CLASSES + ("Van",)), max_size=12))
def test_names_ids_round_trip(names: list[str]) -> None:
    boxes = np.arange(len(names) * 7, dtype=np.float64).reshape(-1, 7)
    s = BoxSet.from_names(boxes, names, np.linspace(0, 1, len(names)))
    assert s.names == names
    assert s.classes == tuple(dict.fromkeys(names))  # first appearance
    full = CLASSES + ("Van",)
    t = BoxSet.from_names(boxes, names, classes=full, source=Source.BASE_GT)
    assert t.names == names and [full[i] for i in t.labels] == names and (t.scores == 1).all()
    assert (t.source == int(Source.BASE_GT)).all()
    # into another tuple: rows of classes it lacks are dropped, the rest keep their names
    u = t.with_classes(("Cyclist", "Car"))
    assert u.names == [n for n in names if n in ("Cyclist", "Car")]
    np.testing.assert_array_equal(u.boxes, boxes[[i for i, n in enumerate(names) if n in ("Cyclist", "Car")]])


def test_from_names_rejects_a_name_outside_classes() -> None:
    with pytest.raises(ValueError, match=r"names: 'Tram' is not one of the classes \['Car'"):
        BoxSet.from_names(np.ones((1, 7)), ["Tram"], classes=CLASSES)


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 9), seed=st.integers(0, 1000), data=st.data())
def test_select_matches_numpy_indexing(k: int, seed: int, data: st.DataObject) -> None:
    s = _set(k, seed)
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=k, max_size=k)), bool)
    idx = np.array(data.draw(st.lists(st.integers(0, max(k - 1, 0)), max_size=6 if k else 0)), np.int64)
    for rows, want in ((mask, np.flatnonzero(mask)), (idx, idx)):
        t = s.select(rows)
        assert len(t) == len(want)
        np.testing.assert_array_equal(t.boxes, s.boxes[want])
        np.testing.assert_array_equal(t.labels, s.labels[want])
        np.testing.assert_array_equal(t.scores, s.scores[want])
        np.testing.assert_array_equal(t.source, s.source[want])
        assert t.boxes2d is not None and s.boxes2d is not None
        np.testing.assert_array_equal(t.boxes2d, s.boxes2d[want])
        assert t.cameras == tuple(s.cameras[i] for i in want)  # type: ignore[index]
        assert t.names == [s.names[i] for i in want]


def test_select_rejects_a_mask_of_another_length_and_float_rows() -> None:
    s = _set(3)
    with pytest.raises(ValueError, match=r"rows: expected a \(3,\) bool mask, got shape \(2,\)"):
        s.select(np.array([True, False]))
    with pytest.raises(ValueError, match="rows: expected a bool mask or integer indices, got dtype float64"):
        s.select(np.array([0.0]))


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 5), min_size=1, max_size=4), seed=st.integers(0, 1000))
def test_concat_is_row_concatenation_and_select_inverts_it(sizes: list[int], seed: int) -> None:
    parts = [_set(k, seed + i) for i, k in enumerate(sizes)]
    c = BoxSet.concat(parts)
    assert len(c) == sum(sizes)
    np.testing.assert_array_equal(c.boxes, np.concatenate([p.boxes for p in parts]))
    assert c.names == [n for p in parts for n in p.names]
    assert c.cameras == tuple(x for p in parts for x in p.cameras)  # type: ignore[union-attr]
    start = 0
    for p in parts:
        back = c.select(np.arange(start, start + len(p)))
        np.testing.assert_array_equal(back.scores, p.scores)
        np.testing.assert_array_equal(back.source, p.source)
        start += len(p)


def test_concat_refuses_other_classes_and_mixed_2d() -> None:
    a = _set(2)
    other = BoxSet(a.boxes, a.labels, ("A", "B", "C"), a.scores, a.source)
    with pytest.raises(ValueError, match=r"BoxSet.concat: set 1 has classes \['A', 'B', 'C'\]"):
        BoxSet.concat([a, other])
    with pytest.raises(ValueError, match="some sets carry boxes2d / cameras and some do not"):
        BoxSet.concat([a, _set(2, with_2d=False)])
    with pytest.raises(ValueError, match="at least one BoxSet"):
        BoxSet.concat([])


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 12), seed=st.integers(0, 1000))
def test_sorted_by_score_is_a_stable_descending_permutation(k: int, seed: int) -> None:
    s = _set(k, seed)
    t = s.sorted_by_score()
    assert (np.diff(t.scores) <= 0).all()
    # the oracle: Python's sort is stable; key -score keeps ties in input order
    order = sorted(range(k), key=lambda i: -s.scores[i])
    np.testing.assert_array_equal(t.boxes, s.boxes[order])
    assert t.cameras == tuple(s.cameras[i] for i in order)  # type: ignore[index]


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, 12), seed=st.integers(0, 1000),
       want=st.sets(st.sampled_from(CLASSES + ("Van",))))
def test_of_classes_and_of_source(k: int, seed: int, want: set[str]) -> None:
    s = _set(k, seed)
    t = s.of_classes(want)
    assert t.names == [n for n in s.names if n in want] and t.classes == s.classes
    d = s.of_source(Source.DETECTOR)
    assert (d.source == int(Source.DETECTOR)).all() and len(d) == int((s.source == 2).sum())


def test_source_lives_beside_boxset_and_fnp_exports_both() -> None:
    import fnp.memory

    assert fnp.Source is Source is fnp.memory.Source  # the bank file's schema names fnp.memory.Source
    assert fnp.BoxSet is BoxSet and {"BoxSet", "Source"} <= set(fnp.__all__)


def test_require_2d_and_with_source() -> None:
    s = _set(3)
    assert s.require_2d("x") is s.boxes2d
    with pytest.raises(ValueError, match="pseudo-labels: expected boxes with their 2D boxes"):
        _set(3, with_2d=False).require_2d("pseudo-labels")
    t = s.with_source(Source.DETECTOR)
    assert (t.source == int(Source.DETECTOR)).all() and t.boxes is s.boxes and t.cameras == s.cameras


# ---- the records that convert: SeekResult, KittiLabels, the metrics' GT / predictions ------------

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod" / "training"
needs_data = pytest.mark.skipif(not AVOD.is_dir(), reason=f"real KITTI frames not found at {AVOD}")


@needs_data
@pytest.mark.parametrize("fid", ["000001", "000008"])
def test_seek_result_boxset_is_its_valid_rows(fid: str) -> None:
    from fnp.data import kitti
    from fnp.seeker import SeekerConfig, with_gt2d

    fr = kitti.load_frame(AVOD, fid)
    lab = fr.labels
    assert lab is not None
    keep = [i for i, n in enumerate(lab.names) if n in ("Car", "Pedestrian", "Cyclist")]
    res = fnp.seek(fr.points, lab.boxes2d[keep], fr.calib, labels=[lab.names[i] for i in keep],
                   scores=np.linspace(0.9, 0.5, len(keep)), config=with_gt2d(SeekerConfig.fixed()))
    v = np.flatnonzero(res.valid)
    assert len(v) > 0
    bs = res.boxset()
    assert len(bs) == len(v) and bs.names == [res.labels[i] for i in v]
    assert bs.boxes.dtype == np.float64 and res.boxes.dtype == np.float32
    # float64 of the float32 values: back to float32 loses nothing
    np.testing.assert_array_equal(bs.boxes.astype(np.float32), res.boxes[v])
    np.testing.assert_array_equal(bs.scores, res.scores2d[v].astype(np.float64))
    assert bs.boxes2d is not None
    np.testing.assert_array_equal(bs.boxes2d, res.boxes2d[v].astype(np.float64))
    assert (bs.source == int(Source.SEEKER)).all() and bs.cameras is None
    np.testing.assert_array_equal(res.boxset(scores="ranking").scores, res.ranking[v])
    named = res.boxset(("Cyclist", "Pedestrian", "Car"), camera_names=["image_2"])
    assert named.names == bs.names and named.classes == ("Cyclist", "Pedestrian", "Car")
    assert named.cameras == ("image_2",) * len(v)
    with pytest.raises(ValueError, match="camera_names: camera index 0 out of range for 0 names"):
        res.boxset(camera_names=[])
    with pytest.raises(ValueError, match="names: '.*' is not one of the classes \\['Tram'\\]"):
        res.boxset(("Tram",))
    with pytest.raises(ValueError, match="scores: expected '2d' or 'ranking'"):
        res.boxset(scores="oracle")  # type: ignore[arg-type]
    # the KITTI result lines of the set are those of the result (the writers' path)
    from fnp.data.kitti import format_label_lines
    from fnp.data.seekdir import kitti_result_lines

    assert kitti_result_lines(res, fr.kitti_calib) == format_label_lines(
        [res.labels[i] for i in v], res.boxes2d[v], res.boxes[v], res.scores2d[v], fr.kitti_calib)


@needs_data
def test_kitti_labels_to_boxset_keeps_the_rows_with_a_3d_box() -> None:
    from fnp.data import kitti

    calib = kitti.read_calib(AVOD / "calib" / "000008.txt")
    lab = kitti.read_labels(AVOD / "label_2" / "000008.txt", calib)
    assert not lab.has_3d.all()  # DontCare rows
    bs = lab.to_boxset()
    assert bs.names == lab.names_3d and (bs.scores == 1).all() and (bs.source == int(Source.BASE_GT)).all()
    np.testing.assert_array_equal(bs.boxes, lab.boxes_3d)
    assert bs.boxes2d is not None
    np.testing.assert_array_equal(bs.boxes2d, lab.boxes2d[lab.has_3d])
    assert bs.cameras == ("image_2",) * len(bs)
    full = lab.to_boxset(("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc"),
                         Source.SEEKER)
    assert full.names == bs.names and (full.source == int(Source.SEEKER)).all()


def test_metric_records_from_a_boxset() -> None:
    from fnp.eval.frames import DetBoxes, GTBoxes

    s = _set(4)
    d = DetBoxes.from_boxset(s)
    assert list(d.names) == s.names
    assert np.array_equal(d.boxes, s.boxes) and np.array_equal(d.scores, s.scores)
    g = GTBoxes.from_boxset(s, num_pts=[1, 2, 3, 4])
    assert list(g.names) == s.names and g.num_pts.tolist() == [1, 2, 3, 4]


def test_frame_labels_hold_two_boxsets_and_check_num_points() -> None:
    from fnp.frames import FrameLabels, SimSource

    src = SimSource([3], "nuscenes", novel=("bus", "truck"))
    lab = src.labels(0)
    assert isinstance(lab.gt, BoxSet) and isinstance(lab.pseudo, BoxSet)
    assert lab.pseudo.classes == ("bus", "truck") and set(lab.pseudo.names) <= {"bus", "truck"}
    assert (lab.gt.source == int(Source.BASE_GT)).all() and (lab.pseudo.source == int(Source.SEEKER)).all()
    assert lab.num_points.shape == (len(lab.gt),)
    with pytest.raises(ValueError, match=r"frame 3: num_points \(1,\) does not match"):
        FrameLabels("3", lab.gt, np.zeros(1, np.int64), lab.pseudo)
