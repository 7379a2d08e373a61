"""benches/reference/freespace.py (the Python prototype of rust/seek/freespace.rs): the
free-space count against a brute-force ray march, and the
re-check on generated frames (a car box pulled short of its car is pushed back;
boxes without a core are never touched)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import rot_z
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
from reference.freespace import FreeSpaceConfig, free_space_counts, refit  # noqa: E402


def core(b: np.ndarray, margin: float, fraction: float) -> np.ndarray:
    c = b.copy()
    for k in (3, 4, 5):
        c[k] = max(b[k] - 2 * max(margin, fraction * b[k]), 0.0)
    return c


def march(points: np.ndarray, box: np.ndarray, margin: float = 0.3, fraction: float = 0.25) -> int:
    """Brute force: a point counts when a sample of its ray strictly before it is in the
    core and the point itself is not."""
    c = core(box, margin, fraction)
    if (c[3:6] <= 0).any():
        return 0
    t = np.linspace(0.0, 1.0, 4001)[:-1]
    n = 0
    for p in points:
        seg = t[:, None] * p[None]
        d = seg - c[:3]
        co, si = np.cos(c[6]), np.sin(c[6])
        u, v = d[:, 0] * co + d[:, 1] * si, -d[:, 0] * si + d[:, 1] * co
        ins = (np.abs(u) < c[3] / 2) & (np.abs(v) < c[4] / 2) & (np.abs(d[:, 2]) < c[5] / 2)
        q = p - c[:3]
        pu, pv = q[0] * co + q[1] * si, -q[0] * si + q[1] * co
        p_in = abs(pu) <= c[3] / 2 and abs(pv) <= c[4] / 2 and abs(q[2]) <= c[5] / 2
        n += bool(ins.any()) and not p_in
    return n


def test_counts_rays_through_the_core_only():
    box = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]])
    pts = np.array([
        [20.0, 0.0, 0.0],   # behind, ray through the core: counts
        [5.0, 0.0, 0.0],    # in front: occlusion, not evidence
        [10.0, 0.0, 0.0],   # inside
        [20.0, 5.0, 0.0],   # behind, ray passes beside the box
        [20.0, 1.8, 0.0],   # behind, ray through the box's loose rim (y = 0.9 at x = 10), not the core
        [30.0, 0.0, 0.5],   # behind, through the core
    ])
    assert free_space_counts(pts, box).tolist() == [2]
    for i, want in enumerate([1, 0, 0, 0, 0, 1]):
        assert free_space_counts(pts[i:i + 1], box).tolist() == [want]


def test_thin_boxes_have_no_core():
    ped = np.array([[8.0, 0.0, -0.8, 0.8, 0.6, 1.73, 0.3]])
    pts = np.array([[16.0, 0.0, -1.0], [20.0, 0.1, -0.5]])
    assert free_space_counts(pts, ped).tolist() == [0]
    assert free_space_counts(pts, np.zeros((0, 7))).shape == (0,)
    assert free_space_counts(np.zeros((0, 3)), ped).tolist() == [0]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_matches_a_ray_march(seed):
    rng = np.random.default_rng(seed)
    box = np.array([rng.uniform(4, 20), rng.uniform(-6, 6), rng.uniform(-1.5, 0.5),
                    rng.uniform(1.5, 6), rng.uniform(1.2, 3), rng.uniform(1.3, 3), rng.uniform(0, np.pi)])
    # points around and behind the box
    dirs = box[:3] / np.linalg.norm(box[:3])
    pts = box[:3] + rng.normal(0, 2.0, (40, 3)) + dirs * rng.uniform(-4, 12, (40, 1))
    got = free_space_counts(pts, box[None])[0]
    want = march(pts, box)
    assert abs(int(got) - want) <= 1  # a grazing ray may fall between march samples


def test_rotating_the_scene_about_the_sensor_changes_nothing():
    rng = np.random.default_rng(3)
    boxes = np.column_stack([rng.uniform(5, 15, 20), rng.uniform(-5, 5, 20), rng.uniform(-1, 0, 20),
                             rng.uniform(2, 5, 20), rng.uniform(1.5, 2.5, 20), rng.uniform(1.4, 2, 20),
                             rng.uniform(0, np.pi, 20)])
    pts = rng.uniform([0, -10, -2], [30, 10, 1], (300, 3))
    a = 0.7
    r = rot_z(a)
    b2 = boxes.copy()
    b2[:, :3] = boxes[:, :3] @ r.T
    b2[:, 6] += a
    np.testing.assert_array_equal(free_space_counts(pts, boxes), free_space_counts(pts @ r.T, b2))


def _kitti_scene(seed: int):
    from fnp.sim import KITTI_NAMES, fov_mask, make_frame

    fr = make_frame(seed, "kitti")
    cal = fr.cameras[0]
    names = np.array([KITTI_NAMES[x] for x in fr.names], dtype=object)
    rects, ok = fnp.project_boxes(fr.boxes, cal)
    keep = np.nonzero(np.isin(names, ["Car", "Pedestrian"]) & fov_mask(fr) & ok & (fr.num_points >= 30))[0]
    return fr, cal, names[keep], rects[keep], fr.boxes[keep]


@pytest.mark.parametrize("seed", [11, 12])
def test_a_car_box_pulled_short_is_pushed_back(seed):
    fr, cal, names, rects, gt = _kitti_scene(seed)
    cfg = with_gt2d(SeekerConfig.fixed())
    res = fnp.seek(fr.points, rects, cal, labels=list(names), config=cfg)
    cars = [i for i in np.nonzero(res.valid)[0] if names[i] == "Car"
            and fnp.iou_bev(res.boxes[i:i + 1], gt[i:i + 1])[0, 0] > 0.5]
    assert cars, "the scene should hold a car the seeker finds"
    moved = 0
    for i in cars:
        short = res.boxes[i].copy()
        u = short[:2] / np.linalg.norm(short[:2])
        short[:2] -= 2.5 * u  # 2.5 m toward the sensor: the car's points lie behind it
        res.boxes[i] = short
        moved += 1
    before = np.array([fnp.iou_bev(res.boxes[i:i + 1], gt[i:i + 1])[0, 0] for i in cars])
    refit(res, fr.points, cal, cfg)
    after = np.array([fnp.iou_bev(res.boxes[i:i + 1], gt[i:i + 1])[0, 0] for i in cars])
    assert moved and (after > before + 0.2).mean() >= 0.5, (before, after)


def test_pedestrians_and_unfound_boxes_are_left_alone():
    fr, cal, names, rects, _ = _kitti_scene(13)
    cfg = with_gt2d(SeekerConfig.fixed())
    res = fnp.seek(fr.points, rects, cal, labels=list(names), config=cfg)
    res.valid[0] = False
    before = res.boxes.copy()
    refit(res, fr.points, cal, cfg, FreeSpaceConfig(free_space_weight=5.0))
    ped = np.array([n == "Pedestrian" for n in names]) | ~res.valid
    assert ped.any()
    np.testing.assert_array_equal(res.boxes[ped], before[ped])


def test_the_core_reranking_helps_cars_and_leaves_pedestrians():
    """The Rust re-ranking (`SeekerConfig.free_space_weight`, on in `fixed`) on ray-cast
    KITTI-like frames: cars are found at least as well as without it, pedestrians
    (no core) get exactly the same boxes."""
    cfg_on = with_gt2d(SeekerConfig.fixed())
    assert cfg_on.free_space_weight > 0
    cfg_off = dataclasses.replace(cfg_on, free_space_weight=0.0)
    car_on, car_off = [], []
    for seed in (21, 22, 23, 24):
        fr, cal, names, rects, gt = _kitti_scene(seed)
        on = fnp.seek(fr.points, rects, cal, labels=list(names), config=cfg_on)
        off = fnp.seek(fr.points, rects, cal, labels=list(names), config=cfg_off)
        ped = np.array([n == "Pedestrian" for n in names])
        np.testing.assert_array_equal(on.boxes[ped], off.boxes[ped])
        for i in np.nonzero(~ped & on.valid & off.valid)[0]:
            car_on.append(fnp.iou_bev(on.boxes[i:i + 1], gt[i:i + 1])[0, 0])
            car_off.append(fnp.iou_bev(off.boxes[i:i + 1], gt[i:i + 1])[0, 0])
    assert len(car_on) >= 10
    assert np.mean(np.array(car_on) >= 0.5) >= np.mean(np.array(car_off) >= 0.5)
