"""Tests for fnp.memory: the memory bank, its file format and the label merge."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp import _core
from fnp import memory as mem
from fnp.memory import (
    EGO_BOX,
    BankConfig,
    BankObject,
    MemoryBank,
    Source,
    merge_pseudo_labels,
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
        bank.add(
            BankObject(
                box=rng.standard_normal(7),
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
# Merge
# ---------------------------------------------------------------------------


def _b(x: float, y: float, dx: float = 2.0, dy: float = 1.0, yaw: float = 0.0) -> list[float]:
    return [x, y, -1.0, dx, dy, 1.5, yaw]


def test_merge_nms_class_agnostic_across_sources() -> None:
    seeker = np.array([_b(10, 0), _b(20, 0), _b(20.1, 0)])  # last two: camera duplicates
    det = np.array([_b(10.2, 0.1), _b(30, 5), _b(40, 0)])
    m = merge_pseudo_labels(seeker, [0.6, 0.5, 0.55], [7, 7, 7], det, [0.3, 0.2, 0.9], [8, 8, 8])
    got = sorted(zip(m.sources.tolist(), m.index.tolist(), strict=True))
    # det 0 overlaps seeker 0 (higher score) although the class differs.
    assert got == [
        (Source.SEEKER, 0),
        (Source.SEEKER, 2),
        (Source.DETECTOR, 1),
        (Source.DETECTOR, 2),
    ]
    assert (m.select(Source.DETECTOR).labels == 8).all()


def test_merge_rejects_gt_and_ego_overlap_and_empty() -> None:
    gt = np.array([_b(15, 3)])
    seeker = np.array([_b(15.5, 3.2), _b(0.0, -1.0, 4.0, 2.0, np.pi / 2), _b(25, 0, 0.0, 1.0)])
    det = np.array([_b(35, 0), _b(15, 8)])
    m = merge_pseudo_labels(seeker, [0.9, 0.9, 0.9], [1, 1, 1], det, [0.2, 0.2], [1, 1], gt)
    assert sorted(zip(m.sources.tolist(), m.index.tolist(), strict=True)) == [
        (Source.DETECTOR, 0),
        (Source.DETECTOR, 1),
    ]
    iou = _core.iou_bev(m.boxes, np.concatenate([gt, EGO_BOX[None]]))
    assert (iou <= 0.1).all()
    # Without an ego box the ego-overlapping seeker box survives.
    m2 = merge_pseudo_labels(seeker, [0.9] * 3, [1] * 3, det, [0.2] * 2, [1] * 2, gt, ego_box=None)
    assert (Source.SEEKER, 1) in set(zip(m2.sources.tolist(), m2.index.tolist(), strict=True))


def test_merge_consistency_filter_off_by_default() -> None:
    det = np.array([_b(10, 0), _b(20, 0), _b(30, 0)])
    prev = np.array([_b(10.3, 0.1), _b(20, 0), _b(45, 0)])
    empty = np.zeros((0, 7))
    off = merge_pseudo_labels(empty, [], [], det, [0.5] * 3, [1, 1, 1])
    assert len(off) == 3
    on = merge_pseudo_labels(
        empty, [], [], det, [0.5] * 3, [1, 1, 1], previous_boxes=prev, previous_labels=[1, 2, 1]
    )
    # det 0 matched (same class, IoU >= 0.3); det 1 matched a box of another class.
    assert on.index.tolist() == [0]
    # A dropped detector box no longer suppresses a lower-score seeker box.
    seeker = np.array([_b(20.2, 0)])
    on2 = merge_pseudo_labels(
        seeker,
        [0.1],
        [1],
        det,
        [0.5] * 3,
        [1, 1, 1],
        previous_boxes=prev,
        previous_labels=[1, 2, 1],
    )
    assert (Source.SEEKER, 0) in set(zip(on2.sources.tolist(), on2.index.tolist(), strict=True))


def test_merge_empty_inputs() -> None:
    e = np.zeros((0, 7))
    m = merge_pseudo_labels(e, [], [], e, [], [], e)
    assert len(m) == 0 and m.boxes.shape == (0, 7)


def test_import_does_not_pull_torch() -> None:
    code = "import sys, fnp, fnp.memory, fnp.simulate; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})
