"""Tests for fnp.simulate: geometry and density simulators."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from fnp import _core
from fnp.memory import EGO_BOX, BankConfig, BankObject, MemoryBank, Source, to_box_frame
from fnp.simulate import (
    DropConfig,
    PasteConfig,
    PropagatorConfig,
    RemoteConfig,
    choose_objects,
    dropout_indices,
    paste_objects,
    propagate,
    thin_for_range,
)

GROUND = -1.8


def _object(
    rng: np.random.Generator, x: float, y: float, n: int = 60, label: int = 1, score: float = 0.5
) -> BankObject:
    dims = np.array([rng.uniform(1.0, 4.5), rng.uniform(0.6, 2.0), rng.uniform(1.0, 1.8)])
    box = np.array([x, y, GROUND + dims[2] / 2, *dims, rng.uniform(-np.pi, np.pi)])
    local = np.empty((n, 5), dtype=np.float32)
    local[:, :3] = (rng.random((n, 3)) - 0.5) * dims * 0.9
    local[:, 3:] = rng.random((n, 2))
    return BankObject(box, local, label, score, Source.DETECTOR, "src")


def _scene(
    rng: np.random.Generator, n: int = 20000, n_boxes: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    r = 3.0 + 40.0 * np.sqrt(rng.random(n))
    a = rng.uniform(-np.pi, np.pi, n)
    pts = np.empty((n, 5), dtype=np.float32)
    pts[:, 0], pts[:, 1] = r * np.cos(a), r * np.sin(a)
    pts[:, 2] = GROUND + 0.02 * rng.standard_normal(n)
    pts[:, 2] += rng.random(n) < 0.2  # some points above ground
    pts[:, 3:] = rng.random((n, 2))
    rb, ab = rng.uniform(6, 35, n_boxes), rng.uniform(-np.pi, np.pi, n_boxes)
    boxes = np.stack(
        [
            rb * np.cos(ab),
            rb * np.sin(ab),
            np.full(n_boxes, -1.0),
            rng.uniform(3.5, 5.0, n_boxes),
            rng.uniform(1.6, 2.0, n_boxes),
            np.full(n_boxes, 1.6),
            rng.uniform(-np.pi, np.pi, n_boxes),
        ],
        axis=1,
    )
    return pts, boxes


def _bank_objects(rng: np.random.Generator, k: int = 12) -> list[BankObject]:
    return [
        _object(rng, rng.uniform(8, 30), rng.uniform(-15, 15), int(rng.integers(5, 120)))
        for _ in range(k)
    ]


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def _single_pastes(cfg: PasteConfig, draws: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Paste one object `draws` times into an empty scene: (base box, pasted box) pairs."""
    rng = np.random.default_rng(seed)
    obj = _object(rng, 20.0, 10.0)
    empty = np.zeros((0, 5), dtype=np.float32)
    none = np.zeros((0, 7))
    got = []
    for _ in range(draws):
        res = paste_objects(empty, none, [obj], rng, cfg)
        assert len(res.boxes) == 1 and res.tries[0] == 0
        got.append(res.boxes[0])
    return obj.box, np.array(got)


# ---------------------------------------------------------------------------
# Noise distributions
# ---------------------------------------------------------------------------


def test_fixed_noise_distributions() -> None:
    base, boxes = _single_pastes(PasteConfig.fixed(), 3000)
    dx, dy = boxes[:, 0] - base[0], boxes[:, 1] - base[1]
    dyaw = _wrap(boxes[:, 6] - base[6])
    for v in (dx, dy):
        assert stats.kstest(v, "norm", args=(0.0, 1.0)).pvalue > 1e-3
    assert stats.kstest(dyaw, "norm", args=(0.0, math.pi / 4)).pvalue > 1e-3
    # Two-sided: about half the heading changes are negative.
    assert 0.45 < (dyaw < 0).mean() < 0.55
    # Empty scene: the ground fallback keeps the original bottom.
    np.testing.assert_allclose(boxes[:, 2], base[2])
    np.testing.assert_allclose(boxes[:, 3:6], np.broadcast_to(base[3:6], (len(boxes), 3)))


def test_reference_noise_one_sided_uniform_heading_and_z_noise() -> None:
    base, boxes = _single_pastes(PasteConfig.reference(), 3000, seed=1)
    dyaw = np.mod(boxes[:, 6] - base[6], 2 * np.pi)
    assert dyaw.min() >= 0.0 and dyaw.max() < 0.785
    assert stats.kstest(dyaw / 0.785, "uniform").pvalue > 1e-3
    for i in range(3):  # the code noises z as well
        assert stats.kstest(boxes[:, i] - base[i], "norm", args=(0.0, 1.0)).pvalue > 1e-3


def test_sigma_and_keep_z_options() -> None:
    cfg = replace(PasteConfig.fixed(), sigma_xyz=0.25, sigma_theta=0.1, z_mode="keep")
    base, boxes = _single_pastes(cfg, 2000, seed=2)
    assert stats.kstest(boxes[:, 0] - base[0], "norm", args=(0.0, 0.25)).pvalue > 1e-3
    assert stats.kstest(_wrap(boxes[:, 6] - base[6]), "norm", args=(0.0, 0.1)).pvalue > 1e-3
    np.testing.assert_array_equal(boxes[:, 2], base[2])


def test_min_range_respected() -> None:
    rng = np.random.default_rng(3)
    obj = _object(rng, 3.5, 0.0)  # near the 3 m limit: many tries fail
    empty = np.zeros((0, 5), dtype=np.float32)
    cfg = replace(PasteConfig.fixed(), include_ego=False)
    ranges = []
    for _ in range(500):
        res = paste_objects(empty, np.zeros((0, 7)), [obj], rng, cfg)
        ranges.extend(np.hypot(res.boxes[:, 0], res.boxes[:, 1]).tolist())
    assert len(ranges) > 300 and min(ranges) >= 3.0


# ---------------------------------------------------------------------------
# Density simulator
# ---------------------------------------------------------------------------


def test_fixed_dropout_distribution() -> None:
    rng = np.random.default_rng(4)
    cfg = DropConfig.fixed()
    n, draws = 21, 20000
    n_drop = np.empty(draws, dtype=np.int64)
    for i in range(draws):
        idx = dropout_indices(n, rng, cfg)
        assert np.all(np.diff(idx) > 0)  # without replacement, order kept
        n_drop[i] = n - idx.size
    # P(0) = 0.8 + 0.2/11, P(k) = 0.2/11 for k = 1..10: chi-square.
    p = np.full(11, 0.2 / 11)
    p[0] += 0.8
    observed = np.bincount(n_drop, minlength=11)
    assert observed.size == 11  # never more than floor(N/2)
    assert stats.chisquare(observed, p * draws).pvalue > 1e-3
    # Tiny objects are thinned too (min_points = 0), within floor(N/2).
    assert all(dropout_indices(3, rng, DropConfig(p_drop=1.0)).size >= 2 for _ in range(100))


def test_reference_dropout_with_replacement() -> None:
    rng = np.random.default_rng(5)
    cfg = DropConfig.reference()
    n, draws = 40, 10000
    kept, applied, dup = [], 0, 0
    for _ in range(draws):
        idx = dropout_indices(n, rng, cfg)
        if idx.size == n and np.array_equal(idx, np.arange(n)):
            continue
        applied += 1
        kept.append(idx.size)
        dup += np.unique(idx).size < idx.size
    assert abs(applied / draws - 0.5) < 0.02  # p actually used by the code
    kept_a = np.array(kept)
    assert kept_a.min() >= n // 2 and kept_a.max() <= n - 1
    assert stats.chisquare(np.bincount(kept_a - n // 2, minlength=n - n // 2)).pvalue > 1e-3
    assert dup / applied > 0.9  # with replacement: duplicates almost always
    # N <= 10: untouched.
    for _ in range(200):
        np.testing.assert_array_equal(dropout_indices(10, rng, cfg), np.arange(10))


def test_dropout_applied_in_paste_counts() -> None:
    rng = np.random.default_rng(6)
    objs = _bank_objects(rng, 6)
    pts, boxes = _scene(rng, 2000, 0)
    res = paste_objects(pts, boxes, objs, rng, PasteConfig.fixed(), DropConfig(p_drop=1.0))
    for k, o in enumerate(res.objects):
        got = int(res.offsets[k + 1] - res.offsets[k])
        n = o.points.shape[0]
        assert n - n // 2 <= got <= n


# ---------------------------------------------------------------------------
# Collisions and point accounting
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_fixed_no_collision_and_exact_point_accounting(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts, boxes = _scene(rng, 20000, 14)
    seeker = _scene(rng, 0, 6)[1]
    objs = _bank_objects(rng, 15)
    res = paste_objects(pts, boxes, objs, rng, PasteConfig.fixed(), seeker_boxes=seeker)
    k = len(res.boxes)
    assert k >= 5
    # No collision: pasted boxes overlap nothing, not even each other.
    others = np.concatenate([boxes, seeker, EGO_BOX[None]])
    assert (_core.iou_bev(res.boxes, others) == 0).all()
    iou = _core.iou_bev(res.boxes, res.boxes)
    assert (iou[~np.eye(k, dtype=bool)] == 0).all()
    # Removed scene points = exactly those inside the pasted boxes.
    _, inside = _core.points_in_boxes_indices(pts, res.boxes, 0.0)
    np.testing.assert_array_equal(res.removed, np.unique(inside))
    keep = np.ones(len(pts), dtype=bool)
    keep[res.removed] = False
    np.testing.assert_array_equal(res.points[: res.n_scene_kept], pts[keep])
    # Pasted points: one block per object, same count, same box-frame geometry.
    assert res.points.shape[0] == keep.sum() + sum(o.points.shape[0] for o in res.objects)
    for j, o in enumerate(res.objects):
        block = res.pasted_points[res.offsets[j] : res.offsets[j + 1]]
        assert block.shape == o.points.shape and block.dtype == pts.dtype
        np.testing.assert_allclose(to_box_frame(block, res.boxes[j]), o.points, atol=1e-4)
    assert (_core.points_in_boxes(res.pasted_points, res.boxes, 1e-3).sum()) == res.offsets[-1]
    np.testing.assert_array_equal(res.labels, [o.label for o in res.objects])


@pytest.mark.parametrize("seed", range(5))
def test_reference_collision_rule_and_points_kept(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    pts, boxes = _scene(rng, 5000, 14)
    seeker = _scene(rng, 0, 6)[1]
    objs = _bank_objects(rng, 15)
    res = paste_objects(pts, boxes, objs, rng, PasteConfig.reference(), seeker_boxes=seeker)
    assert (_core.iou_bev(res.boxes, np.concatenate([boxes, EGO_BOX[None]])) < 0.1).all()
    iou = _core.iou_bev(res.boxes, res.boxes)
    assert (iou[~np.eye(len(res.boxes), dtype=bool)] < 0.1).all()
    assert res.removed.size == 0
    np.testing.assert_array_equal(res.points[: len(pts)], pts)
    assert res.points.shape[0] == len(pts) + sum(o.points.shape[0] for o in res.objects)


def test_reference_ignores_seeker_boxes_fixed_does_not() -> None:
    rng = np.random.default_rng(8)
    obj = _object(rng, 20.0, 0.0)
    blocker = obj.box[None].copy()  # same footprint: IoU near 1 for small noise
    empty = np.zeros((0, 5), dtype=np.float32)
    none = np.zeros((0, 7))
    cfg_f = replace(PasteConfig.fixed(), sigma_xyz=0.1)
    cfg_r = replace(PasteConfig.reference(), sigma_xyz=0.1)
    assert len(paste_objects(empty, none, [obj], rng, cfg_f, seeker_boxes=blocker).boxes) == 0
    assert len(paste_objects(empty, none, [obj], rng, cfg_r, seeker_boxes=blocker).boxes) == 1
    # A scene box blocks both; a blocked object is retried max_tries times then dropped.
    res = paste_objects(empty, blocker, [obj], rng, replace(cfg_r, sigma_theta=0.0))
    assert len(res.boxes) == 0 and res.attempted == 1
    # The code's IoU rule misses a small object fully inside a big box (IoU < 0.1);
    # the fixed rule (any overlap) does not.
    big = np.array([[20.0, 0.0, -1.0, 12.0, 12.0, 2.0, 0.0]])
    assert len(paste_objects(empty, big, [obj], rng, cfg_r).boxes) == 1
    assert len(paste_objects(empty, big, [obj], rng, cfg_f).boxes) == 0


def test_ground_height() -> None:
    rng = np.random.default_rng(9)
    pts, _ = _scene(rng, 60000, 0)
    slope = 0.05  # ground rises with x
    pts[:, 2] += (slope * pts[:, 0]).astype(np.float32)
    objs = _bank_objects(rng, 10)
    res = paste_objects(pts, np.zeros((0, 7)), objs, rng, PasteConfig.fixed())
    bottom = res.boxes[:, 2] - res.boxes[:, 5] / 2
    np.testing.assert_allclose(bottom, GROUND + slope * res.boxes[:, 0], atol=0.15)


def test_determinism_by_seed() -> None:
    rng = np.random.default_rng(10)
    pts, boxes = _scene(rng, 8000, 10)
    bank = MemoryBank(BankConfig.fixed())
    for o in _bank_objects(rng, 20):
        bank.add(o)
    for cfg in (PropagatorConfig.fixed(), PropagatorConfig.reference()):
        a = propagate(pts, boxes, bank, np.random.default_rng(42), cfg)
        b = propagate(pts, boxes, bank, np.random.default_rng(42), cfg)
        c = propagate(pts, boxes, bank, np.random.default_rng(43), cfg)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.boxes, b.boxes)
        np.testing.assert_array_equal(a.removed, b.removed)
        assert not np.array_equal(a.boxes, c.boxes)


def test_empty_inputs() -> None:
    rng = np.random.default_rng(11)
    pts, boxes = _scene(rng, 100, 3)
    res = paste_objects(pts, boxes, [], rng)
    assert len(res.boxes) == 0 and res.boxes.shape == (0, 7)
    np.testing.assert_array_equal(res.points, pts)
    res = propagate(pts, boxes, MemoryBank(), rng)
    assert len(res.boxes) == 0 and res.attempted == 0


def test_channel_mismatch_rejected() -> None:
    rng = np.random.default_rng(12)
    pts = np.zeros((10, 4), dtype=np.float32)
    with pytest.raises(ValueError, match="D = 4"):
        paste_objects(pts, np.zeros((0, 7)), [_object(rng, 10, 0)], rng)


# ---------------------------------------------------------------------------
# Choosing objects
# ---------------------------------------------------------------------------


def test_choose_objects_classes_and_limits() -> None:
    rng = np.random.default_rng(13)
    queues = {
        1: [_object(rng, 10, 0, label=1) for _ in range(3)],
        2: [],
        3: [_object(rng, 10, 0, label=3)],
    }
    # fixed: among non-empty classes only, all n attempts produce an object.
    got = choose_objects(queues, 2000, rng)
    labels = np.array([o.label for o in got])
    assert len(got) == 2000 and set(labels) == {1, 3}
    assert abs((labels == 1).mean() - 0.5) < 0.05
    # reference: draw over all classes, skip the empty one.
    got = choose_objects(queues, 3000, rng, skip_empty=True)
    assert abs(len(got) / 3000 - 2 / 3) < 0.04
    # The code's per-class cap.
    got = choose_objects(queues, 50, rng, class_counts={1: 1}, class_limit=3)
    labels = np.array([o.label for o in got])
    assert (labels == 1).sum() == 2 and (labels == 3).sum() == 3


# ---------------------------------------------------------------------------
# Remote placement
# ---------------------------------------------------------------------------


def _wall(x: float, n_y: int = 200, n_z: int = 100) -> np.ndarray:
    yy, zz = np.meshgrid(np.linspace(-1, 1, n_y), np.linspace(-0.5, 0.5, n_z))
    return np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], axis=1)


def test_thinning_scales_with_inverse_square_range() -> None:
    rng = np.random.default_rng(14)
    cfg = RemoteConfig()
    counts = {}
    for r in (10.0, 20.0):
        wall = _wall(r)
        keep = [thin_for_range(wall, np.zeros(len(wall)), rng, cfg).size for _ in range(20)]
        counts[r] = float(np.mean(keep))
    # Expected cells: (2 / r / az_res) * (1 / r / el_res).
    expect10 = (2 / 10 / cfg.azimuth_res) * (1 / 10 / cfg.elevation_res)
    assert 0.8 * expect10 < counts[10.0] < 1.3 * expect10
    assert 3.0 < counts[10.0] / counts[20.0] < 5.0
    # Groups never share a cell: two identical objects keep twice as many points.
    two = np.concatenate([_wall(10.0), _wall(10.0)])
    grp = np.repeat([0, 1], len(two) // 2)
    assert thin_for_range(two, grp, rng, replace(cfg, points_per_cell=1)).size > 1.6 * counts[10.0]


def test_remote_placement_pushes_out_and_thins() -> None:
    rng = np.random.default_rng(15)
    wall_obj = BankObject(
        box=np.array([10.0, 0.0, 0.0, 0.2, 2.0, 1.0, 0.0]),
        points=np.concatenate([_wall(0.0), np.zeros((20000, 2))], axis=1).astype(np.float32),
        label=1,
        score=0.9,
        source=Source.DETECTOR,
        frame_id="w",
    )
    remote = RemoteConfig(p_far=1.0, scale=(2.0, 2.0))
    cfg = replace(PasteConfig.fixed(), sigma_xyz=0.0, sigma_theta=0.0, z_mode="keep", remote=remote)
    res = paste_objects(np.zeros((0, 5), np.float32), np.zeros((0, 7)), [wall_obj], rng, cfg)
    assert res.far.tolist() == [True]
    np.testing.assert_allclose(res.boxes[0, :2], [20.0, 0.0])
    n_kept = int(res.offsets[-1])
    # One point per grid cell the wall covers: between floor and ceil + 1 cells per axis.
    n_az, n_el = 2 / 20 / remote.azimuth_res, 1 / 20 / remote.elevation_res
    assert (
        math.floor(n_az) * math.floor(n_el)
        <= n_kept
        <= (math.ceil(n_az) + 1) * (math.ceil(n_el) + 1)
    )
    assert _core.points_in_boxes(res.pasted_points, res.boxes, 1e-3)[0] == n_kept
    # Off by default: nothing is thinned.
    cfg0 = replace(cfg, remote=None)
    res0 = paste_objects(np.zeros((0, 5), np.float32), np.zeros((0, 7)), [wall_obj], rng, cfg0)
    assert int(res0.offsets[-1]) == 20000 and not res0.far.any()


def test_presets() -> None:
    f, r = PropagatorConfig.fixed(), PropagatorConfig.reference()
    assert f.paste.heading_noise == "gaussian" and f.paste.sigma_theta == pytest.approx(math.pi / 4)
    assert r.paste.heading_noise == "uniform" and r.paste.sigma_theta == 0.785
    assert (f.drop.p_drop, f.drop.with_replacement) == (0.2, False)
    assert (r.drop.p_drop, r.drop.with_replacement, r.drop.min_points) == (0.5, True, 10)
    assert f.paste.remove_points and not r.paste.remove_points
    assert f.paste.n_paste == r.paste.n_paste == 10 and f.paste.max_tries == 10
    with pytest.raises(ValueError):
        DropConfig(p_drop=1.5)
    with pytest.raises(ValueError):
        PasteConfig(z_mode="float")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# Issue 16: bad input is an error naming the field, never a silently disabled rule
# ---------------------------------------------------------------------------

_PASTE_FLOATS = ["sigma_xyz", "sigma_theta", "min_range", "collision_iou", "ground_margin",
                 "ground_percentile"]


@pytest.mark.parametrize("name", _PASTE_FLOATS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_paste_config_floats_must_be_finite(name: str, bad: float) -> None:
    # collision_iou = nan made every try collision-free (iou > nan is False)
    with pytest.raises(ValueError, match=rf"PasteConfig\.{name} must be a finite number"):
        PasteConfig(**{name: bad})


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"max_tries": 10**9}, r"max_tries must be in \[1, 1000\]"),
        ({"max_tries": 0}, r"max_tries must be in \[1, 1000\]"),
        ({"n_paste": 10**7}, r"n_paste must be in \[0, 10000\]"),
        ({"n_paste": 2.5}, "n_paste must be an int"),
        ({"max_tries": True}, "max_tries must be an int"),
    ],
)
def test_paste_config_counts_are_bounded(kw: dict[str, object], msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        PasteConfig(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"max_range": math.nan}, r"RemoteConfig\.max_range must be a finite number"),
        ({"azimuth_res": math.inf}, r"RemoteConfig\.azimuth_res must be a finite number"),
        ({"scale": (1.0, math.nan)}, r"RemoteConfig\.scale must be a finite number"),
        ({"points_per_cell": 1.5}, "points_per_cell must be an int"),
    ],
)
def test_remote_config_rejects_nonfinite(kw: dict[str, object], msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        RemoteConfig(**kw)  # type: ignore[arg-type]


def test_drop_config_and_choose_objects_reject_nan() -> None:
    with pytest.raises(ValueError, match="p_drop"):
        DropConfig(p_drop=math.nan)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="class_limit"):
        choose_objects({1: [_object(rng, 10, 0)]}, 3, rng, class_limit=math.nan)


@pytest.mark.parametrize("which", ["scene_boxes", "seeker_boxes"])
def test_nonfinite_obstacle_is_an_error(which: str) -> None:
    # a NaN obstacle used to drop out of the collision test without a word
    rng = np.random.default_rng(3)
    pts, boxes = _scene(rng, 500, 3)
    bad = boxes.copy()
    bad[1, 0] = np.nan
    kw = {"scene_boxes": bad} if which == "scene_boxes" else {"scene_boxes": boxes, "seeker_boxes": bad}
    with pytest.raises(ValueError, match=rf"{which}: row 1 is not finite"):
        paste_objects(pts, objects=_bank_objects(rng, 3), rng=rng, **kw)  # type: ignore[arg-type]


def test_zero_height_boxes_do_not_stop_pasting() -> None:
    # dz <= 0 passed the old dx / dy filter and reached the IoU kernel, which rejects it
    rng = np.random.default_rng(4)
    pts, boxes = _scene(rng, 2000, 4)
    boxes[0, 5] = 0.0  # an empty scene box: cannot be hit
    objs = _bank_objects(rng, 4)
    flat = replace(objs[0], box=np.concatenate([objs[0].box[:5], [0.0], objs[0].box[6:]]))
    res = paste_objects(pts, boxes, [flat, *objs[1:]], rng, seeker_boxes=boxes[:1])
    assert len(res.boxes) >= 1
    assert all(o is not flat for o in res.objects)  # an empty object is never placed
    assert (res.boxes[:, 3:6] > 0).all()
