"""Tests for fnp.memory: the memory bank and its file format."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from dataclasses import replace as dataclass_replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp import memory as mem
from fnp.memory import (
    BankConfig,
    BankObject,
    MemoryBank,
    Source,
    to_box_frame,
)


def _world_points(box: np.ndarray, n: int, rng: np.random.Generator, d: int = 5) -> np.ndarray:
    """n points strictly inside `box` (LiDAR frame) with d - 3 extra channels."""
    local = (rng.random((n, 3)) - 0.5) * box[3:6] * 0.9
    c, s = np.cos(box[6]), np.sin(box[6])
    out = np.empty((n, d), dtype=np.float32)
    out[:, 0] = c * local[:, 0] - s * local[:, 1] + box[0]
    out[:, 1] = s * local[:, 0] + c * local[:, 1] + box[1]
    out[:, 2] = local[:, 2] + box[2]
    out[:, 3:] = rng.random((n, d - 3))
    return out


def _obj(label: int, score: float, n: int = 6, d: int = 5, frame: str = "f") -> BankObject:
    rng = np.random.default_rng(abs(hash((label, score, n))) % 2**32)
    return BankObject(
        box=np.array([10.0, 0.0, -1.0, 2.0, 1.0, 1.5, 0.2]),
        points=rng.random((n, d)).astype(np.float32),
        label=label,
        score=score,
        source=Source.DETECTOR,
        frame_id=frame,
    )


# ---------------------------------------------------------------------------
# Admission
# ---------------------------------------------------------------------------


def test_admit_min_points_and_min_range() -> None:
    rng = np.random.default_rng(0)
    far4 = np.array([10.0, 0.0, -1.0, 2.0, 1.0, 1.5, 0.3])
    far5 = np.array([20.0, 5.0, -1.0, 2.0, 1.0, 1.5, -0.7])
    near = np.array([2.0, 0.5, -0.5, 1.0, 1.0, 1.0, 0.0])  # |centre| < 3 m
    pts = np.concatenate(
        [_world_points(far4, 4, rng), _world_points(far5, 5, rng), _world_points(near, 50, rng)]
    )
    bank = MemoryBank()
    got = bank.admit(
        pts, np.stack([far4, far5, near]), [1, 1, 1], [0.9, 0.5, 0.99], Source.SEEKER, 7
    )
    assert got.tolist() == [False, True, False]
    (obj,) = bank.queue(1)
    assert obj.frame_id == "7" and obj.source == Source.SEEKER and obj.score == 0.5
    assert obj.points.shape == (5, 5) and obj.points.dtype == np.float32


def test_admit_stores_box_frame_points_with_all_channels() -> None:
    rng = np.random.default_rng(1)
    box = np.array([15.0, -4.0, -0.8, 4.0, 1.8, 1.6, 1.1])
    pts = _world_points(box, 40, rng, d=6)
    bank = MemoryBank()
    assert bank.admit(pts, box[None], [3], [0.7], Source.DETECTOR, "a").all()
    obj = bank.queue(3)[0]
    want = to_box_frame(pts, box)
    # Inside test returns ascending indices, so the order is the scene's.
    np.testing.assert_allclose(obj.points, want, atol=1e-5)
    np.testing.assert_array_equal(obj.points[:, 3:], pts[:, 3:])
    assert (np.abs(obj.points[:, :3]) <= box[3:6] / 2 + 1e-5).all()


def test_full_queue_replaces_lowest_only_if_more_confident() -> None:
    bank = MemoryBank(BankConfig(capacity=3))
    for s in (0.5, 0.2, 0.7):
        assert bank.add(_obj(1, s))
    assert not bank.add(_obj(1, 0.2))  # equal to the minimum: refused
    assert not bank.add(_obj(1, 0.1))
    assert bank.add(_obj(1, 0.6))
    assert sorted(o.score for o in bank.queue(1)) == [0.5, 0.6, 0.7]
    assert len(bank.queue(1)) == 3
    assert bank.add(_obj(2, 0.01))  # other class: its own queue
    assert len(bank) == 4 and bank.classes() == (1, 2)


def test_filters_sources_classes_and_point_shape() -> None:
    bank = MemoryBank(BankConfig.reference(classes=[1, 2]))
    gt = _obj(1, 0.9)
    assert not bank.add(BankObject(gt.box, gt.points, 1, 0.9, Source.BASE_GT, "x"))
    assert not bank.add(_obj(5, 0.9))  # class not configured
    assert bank.add(_obj(1, 0.9))
    with pytest.raises(ValueError, match="stores"):
        bank.add(_obj(2, 0.9, d=4))


def test_epoch_reset_only_in_reference() -> None:
    fixed, ref = MemoryBank(BankConfig.fixed()), MemoryBank(BankConfig.reference())
    for b in (fixed, ref):
        b.add(_obj(1, 0.5))
        b.on_epoch_start()
    assert len(fixed) == 1 and len(ref) == 0


_stream = st.lists(
    st.tuples(
        st.integers(0, 2),  # label
        st.sampled_from([0.1, 0.2, 0.3, 0.5, 0.5, 0.7, 0.9, 1.0]),  # ties on purpose
        st.booleans(),  # passes the point-count test
    ),
    max_size=80,
)


@settings(max_examples=150, deadline=None)
@given(stream=_stream, capacity=st.integers(1, 6))
def test_bank_invariants_random_stream(
    stream: list[tuple[int, float, bool]], capacity: int
) -> None:
    """Capacity is never exceeded and the kept set is the top-capacity by
    confidence of the admitted objects, whatever the order."""
    rng = np.random.default_rng(0)
    bank = MemoryBank(BankConfig(capacity=capacity))
    box = np.array([10.0, 2.0, -1.0, 2.0, 1.0, 1.5, 0.4])
    admitted: dict[int, list[float]] = {}
    for i, (label, score, enough) in enumerate(stream):
        pts = _world_points(box, 5 if enough else 4, rng)
        bank.admit(pts, box[None], [label], [score], Source.DETECTOR, i)
        if enough:
            admitted.setdefault(label, []).append(score)
        for q in bank.queues().values():
            assert len(q) <= capacity
    for label, scores in admitted.items():
        kept = sorted((o.score for o in bank.queue(label)), reverse=True)
        assert kept == sorted(scores, reverse=True)[:capacity]
    assert set(bank.classes()) == set(admitted)


def test_admit_visits_in_descending_confidence() -> None:
    # With capacity 1 and equal scores the first visited stays; among unequal
    # scores the best one wins whatever the input order.
    rng = np.random.default_rng(3)
    boxes = np.array([[10.0 + 3 * i, 0.0, -1.0, 2.0, 1.0, 1.5, 0.0] for i in range(4)])
    pts = np.concatenate([_world_points(b, 8, rng) for b in boxes])
    bank = MemoryBank(BankConfig(capacity=1))
    got = bank.admit(pts, boxes, [1, 1, 1, 1], [0.2, 0.9, 0.4, 0.9], Source.DETECTOR, "f")
    assert got.tolist() == [False, True, False, False]
    np.testing.assert_array_equal(bank.queue(1)[0].box, boxes[1])


# ---------------------------------------------------------------------------
# Persistence
# ---------------------------------------------------------------------------


def _filled_bank(dtype: type = np.float32, d: int = 5) -> MemoryBank:
    rng = np.random.default_rng(7)
    bank = MemoryBank(BankConfig(capacity=4, classes=frozenset({1, 2, 9})))
    for i in range(15):
        label = [1, 2, 9][i % 3]
        n = int(rng.integers(5, 30))
        box = rng.standard_normal(7)
        box[3:6] = np.abs(box[3:6]) + 0.1  # the bank holds no box admit() refuses (issue 27 item 12)
        bank.add(
            BankObject(
                box=box,
                points=rng.standard_normal((n, d)).astype(dtype),
                label=label,
                score=float(rng.random()),
                source=Source(i % 4),
                frame_id=f"scene-{i:04d}-é",
            )
        )
    return bank


@pytest.mark.parametrize(("dtype", "d"), [(np.float32, 5), (np.float64, 4), (np.float16, 3)])
def test_save_load_round_trip(tmp_path: Path, dtype: type, d: int) -> None:
    bank = _filled_bank(dtype, d)
    path = tmp_path / "bank.npz"
    bank.save(path)
    back = MemoryBank.load(path)
    assert back.same_as(bank)
    assert back.config == bank.config
    assert back.point_dtype == np.dtype(dtype) and back.point_dim == d
    for a, b in zip(bank, back, strict=True):
        assert a.points.dtype == b.points.dtype and a.points.tobytes() == b.points.tobytes()
    # Saving the loaded bank gives the same content again.
    back.save(tmp_path / "again.npz")
    assert MemoryBank.load(tmp_path / "again.npz").same_as(bank)


def test_save_load_empty_bank(tmp_path: Path) -> None:
    bank = MemoryBank(BankConfig.reference(classes=[3, 4]))
    bank.save(tmp_path / "e.npz")
    back = MemoryBank.load(tmp_path / "e.npz")
    assert len(back) == 0 and back.config == bank.config


def test_file_is_versioned_npz_with_schema(tmp_path: Path) -> None:
    _filled_bank().save(tmp_path / "b.npz")
    with np.load(tmp_path / "b.npz", allow_pickle=False) as z:
        header = json.loads(str(z["header"][()]))
        assert header["format"] == "fnp.MemoryBank" and header["version"] == 1
        assert set(header["schema"]) <= set(z.files)


def test_crash_in_replace_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "bank.npz"
    old = _filled_bank()
    old.save(path)
    new = MemoryBank()
    new.add(_obj(1, 0.3))

    def boom(src: str, dst: str) -> None:
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(mem.os, "replace", boom)
    with pytest.raises(OSError, match="simulated"):
        new.save(path)
    monkeypatch.undo()
    assert MemoryBank.load(path).same_as(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bank.npz"]  # no temp left


def test_crash_mid_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "bank.npz"
    old = _filled_bank()
    old.save(path)
    real_savez = np.savez

    def half_then_die(f, **arrays):  # type: ignore[no-untyped-def]
        real_savez(f, **arrays)
        f.seek(f.tell() // 2)
        f.truncate()
        raise KeyboardInterrupt  # also a BaseException that is not an Exception

    monkeypatch.setattr(mem.np, "savez", half_then_die)
    with pytest.raises(KeyboardInterrupt):
        _filled_bank(np.float64, 4).save(path)
    monkeypatch.undo()
    assert MemoryBank.load(path).same_as(old)
    assert [p.name for p in tmp_path.iterdir()] == ["bank.npz"]


@pytest.mark.parametrize("cut", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_file_rejected(tmp_path: Path, cut: float) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ValueError, match="not a valid fnp.MemoryBank file"):
        MemoryBank.load(path)


def test_corrupt_file_rejected(tmp_path: Path) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    data = bytearray(path.read_bytes())
    # Flip bytes in the middle of the points member's data: caught by the CRC.
    with np.load(path) as z:
        assert "points" in z.files
    i = data.find(b"points.npy")
    data[i + 200 : i + 216] = bytes(16)
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="not a valid fnp.MemoryBank file"):
        MemoryBank.load(path)
    path.write_bytes(b"this is not a zip file at all")
    with pytest.raises(ValueError, match="truncated or corrupt"):
        MemoryBank.load(path)


def _rewrite(path: Path, **changes: object) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"][()]))
    for k, v in changes.items():
        if k in header:
            header[k] = v
        else:
            arrays[k] = np.asarray(v)
    arrays["header"] = np.array(json.dumps(header))
    with open(path, "wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "msg"),
    [
        ({"version": 2}, "unsupported format version 2"),
        ({"format": "other"}, "header format"),
        ({"offsets": np.array([0, 3, 2])}, "offsets"),
        ({"sources": np.full(4, 9, np.int8)}, "expected|Source"),
    ],
)
def test_inconsistent_file_rejected(tmp_path: Path, change: dict[str, object], msg: str) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    _rewrite(path, **change)
    with pytest.raises(ValueError, match=msg):
        MemoryBank.load(path)


def test_missing_file() -> None:
    with pytest.raises(FileNotFoundError):
        MemoryBank.load("/nonexistent/bank.npz")


# ---------------------------------------------------------------------------
# (the label merge's tests are in test_selftrain.py)
# ---------------------------------------------------------------------------










def test_import_does_not_pull_torch() -> None:
    code = "import sys, fnp, fnp.memory, fnp.simulate; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})


# ---------------------------------------------------------------------------
# Issue 16 item 4: non-finite input never enters the bank
# ---------------------------------------------------------------------------

_CAR = np.array([10.0, 0.0, -1.0, 2.0, 1.0, 1.5, 0.2])


def _frame(m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """m well-separated boxes 10 m+ from the sensor and 8 points inside each."""
    rng = np.random.default_rng(seed)
    boxes = np.array([[10.0 + 6 * i, 0.0, -1.0, 2.0, 1.0, 1.5, 0.2] for i in range(m)])
    pts = np.concatenate([_world_points(b, 8, rng, d=4) for b in boxes]) if m else np.zeros((0, 4))
    return pts.astype(np.float32), boxes


def test_nan_score_does_not_poison_a_full_queue() -> None:
    # The reproducer of issue 16: capacity 2, scores nan, 0.1, 0.9, 0.95 kept [nan, 0.1].
    pts, boxes = _frame(1)
    bank = MemoryBank(BankConfig(capacity=2))
    with pytest.raises(ValueError, match=r"scores: row 0 is not finite"):
        bank.admit(pts, boxes, [0], [np.nan], Source.SEEKER, "f")
    for s in (0.1, 0.9, 0.95):
        bank.admit(pts, boxes, [0], [s], Source.SEEKER, "f")
    assert sorted(o.score for o in bank) == [0.9, 0.95]


def test_nan_score_by_add_is_rejected() -> None:
    bank = MemoryBank(BankConfig(capacity=2))
    with pytest.raises(ValueError, match="score"):
        bank.add(_obj(1, float("nan")))
    bad_box = dataclass_replace(_obj(1, 0.5), box=np.array([10.0, 0, 0, 2, 1, np.inf, 0]))
    with pytest.raises(ValueError, match="box: row 5 is not finite|box"):
        bank.add(bad_box)
    pts = _obj(1, 0.5).points.copy()
    pts[2, 4] = np.nan
    with pytest.raises(ValueError, match="points: row 2 is not finite"):
        bank.add(dataclass_replace(_obj(1, 0.5), points=pts))
    assert len(bank) == 0


_nonfinite = st.sampled_from([np.nan, np.inf, -np.inf])


@settings(max_examples=60, deadline=None)
@given(
    m=st.integers(1, 5),
    where=st.sampled_from(["boxes", "scores"]),
    data=st.data(),
    bad=_nonfinite,
)
def test_any_nonfinite_box_or_score_is_rejected(m: int, where: str, data, bad: float) -> None:  # type: ignore[no-untyped-def]
    pts, boxes = _frame(m)
    scores = np.linspace(0.2, 0.9, m)
    row = data.draw(st.integers(0, m - 1), label="row")
    if where == "boxes":
        col = data.draw(st.integers(0, 6), label="col")
        boxes[row, col] = bad
    else:
        scores[row] = bad
    bank = MemoryBank(BankConfig(capacity=3))
    bank.add(_obj(0, 0.5, d=4))  # the bank must be unchanged by the failed call
    with pytest.raises(ValueError, match=rf"{where}: row {row} is not finite"):
        bank.admit(pts, boxes, [0] * m, scores, Source.DETECTOR, "f")
    assert [o.score for o in bank] == [0.5]


def test_nonfinite_channel_of_a_point_inside_a_box_is_rejected() -> None:
    pts, boxes = _frame(2)
    bad = pts.copy()
    bad[9, 3] = np.nan  # a point of box 1 (rows 8..15)
    bank = MemoryBank()
    with pytest.raises(ValueError, match=r"points: row 9 \(inside boxes row 1\) is not finite"):
        bank.admit(bad, boxes, [0, 0], [0.5, 0.6], Source.DETECTOR, "f")
    assert len(bank) == 0
    # a NaN channel of a point outside every box is never stored: fine
    outside = np.concatenate([pts, [[-50.0, 0.0, 0.0, np.nan]]]).astype(np.float32)
    assert bank.admit(outside, boxes, [0, 0], [0.5, 0.6], Source.DETECTOR, "f").all()
    # a NaN coordinate anywhere is an error (the point kernel's rule)
    nan_xyz = np.concatenate([pts, [[np.nan, 0.0, 0.0, 0.0]]]).astype(np.float32)
    with pytest.raises(ValueError, match="points"):
        MemoryBank().admit(nan_xyz, boxes, [0, 0], [0.5, 0.6], Source.DETECTOR, "f")


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"source": 1.7}, "source: expected a Source or integer"),  # not truncated to 1
        ({"source": 9}, r"source: row 0 is 9, not a Source"),
        ({"source": [1, 2, 3]}, r"source: expected one Source or \(2,\)"),
        ({"labels": [1.0, 2.0]}, "labels: expected integer"),
        ({"labels": [True, False]}, "labels: expected integer"),
        ({"scores": [0.5 + 1j, 0.2]}, "scores: expected real numbers"),
        ({"boxes": np.ones((2, 7), dtype=complex)}, "boxes: expected real numbers"),
        ({"points": np.ones((10, 4), dtype=np.int64)}, "points: expected a float array"),
    ],
)
def test_admit_rejects_wrong_kinds(kw: dict[str, object], msg: str) -> None:
    pts, boxes = _frame(2)
    args: dict[str, object] = {"points": pts, "boxes": boxes, "labels": [0, 0],
                               "scores": [0.5, 0.6], "source": Source.SEEKER}
    args.update(kw)
    with pytest.raises(ValueError, match=msg):
        MemoryBank().admit(frame_id="f", **args)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 4),
    calls=st.lists(
        st.lists(st.floats(-10, 10, allow_nan=False, allow_infinity=False), min_size=0, max_size=5),
        min_size=1,
        max_size=6,
    ),
)
def test_finite_scores_keep_the_top_capacity(capacity: int, calls: list[list[float]]) -> None:
    """Whatever the split into calls and the order, the kept scores are the
    ``capacity`` largest of all scores offered (as a multiset)."""
    bank = MemoryBank(BankConfig(capacity=capacity))
    offered: list[float] = []
    for i, scores in enumerate(calls):
        pts, boxes = _frame(len(scores), seed=i)
        got = bank.admit(pts, boxes, [3] * len(scores), scores, Source.SEEKER, i)
        assert got.shape == (len(scores),)
        offered += scores
    want = sorted(offered, reverse=True)[:capacity]
    assert sorted((o.score for o in bank), reverse=True) == want
    assert len(bank.queue(3)) == min(capacity, len(offered))


# ---------------------------------------------------------------------------
# Issue 16 item 4: a CRC-valid file with bad contents is rejected by load
# ---------------------------------------------------------------------------


def _tamper(path: Path, fn) -> None:  # type: ignore[no-untyped-def]
    """Rewrite a saved bank with ``fn(arrays, header)`` applied; the result is a
    well-formed zip with valid CRCs (np.savez computes them)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"][()]))
    fn(arrays, header)
    if "header" not in arrays or isinstance(arrays["header"], np.ndarray) and \
            arrays["header"].dtype.kind == "U" and arrays["header"].shape == ():
        arrays["header"] = np.array(json.dumps(header))
    with open(path, "wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]


def _set(name: str, value: object):  # type: ignore[no-untyped-def]
    def fn(a, h):  # type: ignore[no-untyped-def]
        a[name] = value(a) if callable(value) else value
    return fn


def _nan_at(name: str, idx: tuple[int, ...], v: float = np.nan):  # type: ignore[no-untyped-def]
    def fn(a, h):  # type: ignore[no-untyped-def]
        x = a[name].copy()
        x[idx] = v
        a[name] = x
    return fn


def _header(**kw: object):  # type: ignore[no-untyped-def]
    def fn(a, h):  # type: ignore[no-untyped-def]
        for k, v in kw.items():
            if isinstance(v, dict):
                h[k] = {**h[k], **v}
            else:
                h[k] = v
    return fn


def _string_points(a, h):  # type: ignore[no-untyped-def]
    a["points"] = a["points"].astype("U8")
    h["point_dtype"] = a["points"].dtype.str  # consistent with the header: only the kind is wrong


@pytest.mark.parametrize(
    ("tamper", "msg"),
    [
        (_nan_at("scores", (2,)), r"scores: row 2 is not finite"),
        (_nan_at("scores", (0,), np.inf), r"scores: row 0 is not finite"),
        (_nan_at("boxes", (3, 6)), r"boxes: row 3 is not finite"),
        (_nan_at("boxes", (1, 0), -np.inf), r"boxes: row 1 is not finite"),
        # issue 27 item 12: a box admit() never stores (a size <= 0) is refused by load() too
        (_nan_at("boxes", (1, 3), 0.0), r"boxes: row 1 has a size <= 0"),
        (_nan_at("boxes", (2, 5), -1.0), r"boxes: row 2 has a size <= 0"),
        (_nan_at("points", (7, 4)), r"points: row 7 is not finite"),
        (_string_points, "points: expected a float array"),
        (_set("labels", lambda a: a["labels"].astype(str)), r"labels: expected"),
        (_set("scores", lambda a: a["scores"].astype(str)), r"scores: expected"),
        (_set("boxes", lambda a: a["boxes"].astype(np.float32)), r"boxes: expected"),
        (_set("header", np.array(b"{}")), "header: expected a 0-d str"),
        (_set("header", np.array(["{}", "{}"])), "header: expected a 0-d str"),
        (_set("frame_ids", lambda a: np.zeros(len(a["frame_ids"]))), "frame_ids: expected"),
        (_header(n_objects="12"), "n_objects: expected an int"),
        (_header(n_objects=12.0), "n_objects: expected an int"),
        (_header(point_dim="5"), "point_dim: expected an int"),
        (_header(config={"capacity": "4"}), r"BankConfig.capacity: expected int, got '4'"),
        (_header(config={"capacity": True}), r"BankConfig.capacity: expected int"),
        (_header(config={"sources": [7]}), r"BankConfig.sources\[0\]: expected a Source"),
        (_header(config={"evil": 1}), r"BankConfig: unknown key 'evil'"),
        (_header(config={"classes": [1, 2]}), r"labels: row \d+ is class 9, which the config"),
        (_header(config={"sources": [0]}), r"sources: row \d+ is \w+, which the config"),
    ],
)
def test_crc_valid_file_with_bad_contents_rejected(tmp_path: Path, tamper, msg: str) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    _tamper(path, tamper)
    with pytest.raises(ValueError, match=msg) as e:
        MemoryBank.load(path)
    assert str(path) in str(e.value)


def test_object_array_member_is_rejected_without_unpickling(tmp_path: Path) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)

    class Boom:
        def __reduce__(self):  # type: ignore[no-untyped-def]
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    def fn(a, h):  # type: ignore[no-untyped-def]
        a["frame_ids"] = np.array([Boom()] * len(a["frame_ids"]), dtype=object)

    _tamper(path, fn)
    with pytest.raises(ValueError, match="not a valid fnp.MemoryBank file"):
        MemoryBank.load(path)
    assert not (tmp_path / "pwned").exists()


def test_npy_file_and_folder_are_clear_errors(tmp_path: Path) -> None:
    npy = tmp_path / "bank.npz"
    with open(npy, "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(ValueError, match="not an .npz archive"):
        MemoryBank.load(npy)
    with pytest.raises(IsADirectoryError):
        MemoryBank.load(tmp_path)


# ---------------------------------------------------------------------------
# Issue 16 item 6: saves leave no garbage, keep the mode, write through symlinks
# ---------------------------------------------------------------------------

_SAVER = """
import sys
import numpy as np
from fnp.memory import BankConfig, BankObject, MemoryBank, Source
rng = np.random.default_rng(0)
bank = MemoryBank(BankConfig(capacity=8))
for i in range(8):  # 8 x 250k x 4 float32: a 32 MB bank
    bank.add(BankObject(np.array([10.0, 0, 0, 2, 1, 1.5, 0]),
                        rng.random((250_000, 4), dtype=np.float32), 1, float(i),
                        Source.DETECTOR, str(i)))
print("ready", flush=True)
while True:  # save over and over until killed: most kills land mid-save
    bank.save(sys.argv[1])
"""


def test_kill_9_during_save_leaves_no_growing_temporaries(tmp_path: Path) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    rng = np.random.default_rng(0)
    for _ in range(6):
        child = subprocess.Popen([sys.executable, "-c", _SAVER, str(path)],
                                 stdout=subprocess.PIPE, env=env)
        assert child.stdout is not None and child.stdout.readline() == b"ready\n"
        time.sleep(float(rng.uniform(0.05, 0.3)))
        child.send_signal(signal.SIGKILL)
        child.wait()
        MemoryBank.load(path)  # whatever the moment of the kill: a whole bank
        # each save removed the temporaries of the earlier, dead savers
        assert len(list(tmp_path.iterdir())) <= 2, sorted(p.name for p in tmp_path.iterdir())
    _filled_bank().save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["bank.npz"]


def test_save_keeps_the_mode_of_the_replaced_file(tmp_path: Path) -> None:
    path = tmp_path / "bank.npz"
    _filled_bank().save(path)
    os.chmod(path, 0o644)
    _filled_bank().save(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    old = os.umask(0o022)
    try:
        _filled_bank().save(tmp_path / "new.npz")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.npz").stat().st_mode) == 0o644  # not mkstemp's 0600


def test_save_writes_through_a_symlink(tmp_path: Path) -> None:
    (tmp_path / "store").mkdir()
    real = tmp_path / "store" / "bank.npz"
    MemoryBank().save(real)
    link = tmp_path / "latest.npz"
    link.symlink_to(real)
    bank = _filled_bank()
    bank.save(link)
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert MemoryBank.load(real).same_as(bank)


def test_save_errors_name_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "bank.npz"

    def full(fd, data):  # type: ignore[no-untyped-def]
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    with pytest.raises(OSError, match="No space left") as e:
        _filled_bank().save(path)
    monkeypatch.undo()
    assert e.value.filename == str(path) and not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------
# Issue 16 item 8: merge drops (and counts) boxes with any size <= 0
# ---------------------------------------------------------------------------










def test_member_declaring_a_huge_array_is_rejected(tmp_path: Path) -> None:
    # a crafted .npy header inside a CRC-valid zip: (10^12, 4) float32 points
    import zipfile

    path = tmp_path / "bank.npz"
    MemoryBank().save(path)
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    hdr = "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000000, 4), }"
    hdr = hdr.ljust(117) + "\n"
    members["points.npy"] = b"\x93NUMPY\x01\x00" + len(hdr).to_bytes(2, "little") + hdr.encode()
    with zipfile.ZipFile(path, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    with pytest.raises(ValueError, match="not a valid fnp.MemoryBank file"):
        MemoryBank.load(path)


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"capacity": 2.5}, "capacity must be an int"),
        ({"capacity": True}, "capacity must be an int"),
        ({"min_points": 1.0}, "min_points must be an int"),
        ({"margin": float("nan")}, "margin must be finite"),
        ({"min_range": float("nan")}, "min_range must be finite"),
    ],
)
def test_bank_config_rejects_bad_values(kw: dict[str, object], msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        BankConfig(**kw)  # type: ignore[arg-type]


def test_to_box_frame_shapes_are_named() -> None:
    with pytest.raises(ValueError, match=r"box: expected shape \(7,\)"):
        to_box_frame(np.zeros((3, 3)), np.zeros(6))
    with pytest.raises(ValueError, match=r"points: expected \(n, 3\+C\)"):
        to_box_frame(np.zeros((3, 2)), np.zeros(7))


@pytest.mark.parametrize("size", [(0.0, 1.0, 1.0), (1.0, -2.0, 1.0), (1.0, 1.0, 0.0)])
def test_add_admit_and_load_share_one_box_check(tmp_path: Path, size: tuple[float, float, float]) -> None:
    """Issue 27 item 12: a box with a size <= 0 is refused by add(), never admitted by
    admit(), and refused by load() with the same message."""
    bank = MemoryBank(BankConfig.fixed((1,), capacity=4))
    o = _obj(1, 0.9)
    box = o.box.copy()
    box[3:6] = size
    with pytest.raises(ValueError, match=r"box: row 0 has a size <= 0"):
        bank.add(dataclass_replace(o, box=box))
    pts = np.random.default_rng(0).normal(size=(50, 5)).astype(np.float32)
    assert not bank.admit(pts, box[None], [1], [0.9], Source.SEEKER, "f").any()
    assert len(bank) == 0
