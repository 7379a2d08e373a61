"""Tests for fnp.boxset.BoxSet: validation by field, the row operations (select, concat,
sorted_by_score, of_classes, with_classes) against plain-numpy oracles, names <-> ids."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
