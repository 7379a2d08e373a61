"""Exclusive returns (`SeekerConfig.exclusive_returns`, rust/seek/exclusive.rs): a LiDAR
return belongs to one object, so a box that sits on the returns of a better box of its
camera is searched again without them.

Constructed occlusions (a car partly hidden behind another, 18 layouts), boxes of two
cameras, and the shared real KITTI frames (skip without ``shared/data``): only claimed
boxes move, and the moved ones get closer to their objects.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import make_calib

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).parent))
from test_fit import DATA, _surface, needs_data  # noqa: E402

ON = with_gt2d(SeekerConfig.fixed())
OFF = dataclasses.replace(ON, exclusive_returns=False)


def _occluded_pair(lateral: float, gap: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A car 10 m ahead and a second one ``gap`` m behind it, ``lateral`` m to the side: the
    rear car's 2D box (its whole projection, as nuScenes' converter draws it) holds the front
    car's returns, and of its own only those no ray to the front car hides. Returns points,
    2D boxes (2, 4) [front, rear] and the true boxes (2, 7)."""
    rng = np.random.default_rng(seed)
    front = np.array([10.0, 0.0, -0.95, 4.2, 1.8, 1.55, 0.0])
    rear = np.array([10.0 + gap, lateral, -0.95, 4.2, 1.8, 1.55, 0.0])
    pts_f = _surface(front, rng, n=600)
    pts_r = _surface(rear, rng, n=600)
    # the rear car's returns whose bearing the front car covers, below its roof, are hidden
    bearing = np.arctan2(pts_r[:, 1], pts_r[:, 0])
    corners = fnp.box_corners(front[None].astype(np.float32))[0][:, :2]
    span = np.arctan2(corners[:, 1], corners[:, 0])
    hidden = (bearing >= span.min()) & (bearing <= span.max()) & (pts_r[:, 2] < front[2] + 0.5 * front[5])
    truth = np.stack([front, rear]).astype(np.float32)
    rects, visible = fnp.project_boxes(truth, make_calib())
    assert visible.all()
    return np.vstack([pts_f, pts_r[~hidden]]), rects, truth


LAYOUTS = [(lat, gap, seed) for lat in (0.4, 0.7, 1.0) for gap in (4.0, 6.0, 9.0) for seed in (0, 1)]


def test_a_car_behind_a_car_leaves_the_front_cars_returns():
    """Over 18 layouts: without the claim the rear box sits on the front car's returns and
    is never within BEV IoU 0.4 of its own car; with it, no rear box overlaps the front car
    and most find their own. The front box never changes."""
    cal = make_calib()
    good = {"off": 0, "on": 0}
    apart = 0
    for lat, gap, seed in LAYOUTS:
        pts, rects, truth = _occluded_pair(lat, gap, seed)
        res = {name: fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=cfg)
               for name, cfg in (("off", OFF), ("on", ON))}
        np.testing.assert_array_equal(res["on"].boxes[0], res["off"].boxes[0])
        overlap = {}
        for name, r in res.items():
            assert r.valid[0]
            if r.valid[1]:
                good[name] += int(fnp.iou_bev(r.boxes[1:], truth[1:])[0, 0] >= 0.4)
            overlap[name] = fnp.iou_bev(r.boxes[1:], r.boxes[:1])[0, 0] if r.valid[1] else 0.0
        # the claim never pushes the rear box further onto the front one
        assert overlap["on"] <= overlap["off"] + 1e-6, (lat, gap, seed, overlap)
        apart += int(overlap["on"] < 1e-3)
    assert good["off"] <= 2 and good["on"] >= 8, good
    assert apart >= 12, apart


def test_boxes_of_other_cameras_never_claim():
    """The same object seen by two cameras gives two 2D boxes; both must find it. In one
    camera the second of two equal boxes is claimed by the first (ties: lower index)."""
    pts, rects, _ = _occluded_pair(0.7, 6.0, 0)
    cal = make_calib()
    both = np.stack([rects[0], rects[0]])
    kw = dict(labels=["Car", "Car"], cameras=[0, 1])
    res = fnp.seek(pts, both, [cal, cal], config=ON, **kw)
    ref = fnp.seek(pts, both, [cal, cal], config=OFF, **kw)
    np.testing.assert_array_equal(res.boxes, ref.boxes)
    one = fnp.seek(pts, both, cal, labels=["Car", "Car"], config=ON)
    np.testing.assert_array_equal(one.boxes[0], ref.boxes[0])
    assert not one.valid[1] or fnp.iou_bev(one.boxes[1:], one.boxes[:1])[0, 0] < 1e-3


def test_reference_has_no_claim():
    assert SeekerConfig.reference().exclusive_returns is False
    assert SeekerConfig.fixed().exclusive_returns is True


@needs_data
def test_on_the_shared_kitti_frames_only_claimed_boxes_move_and_they_improve():
    """Every shared KITTI frame: a box that moves with the claim on was claimed (most of its
    frustum returns lie in a box of higher quality), and the moved boxes' 3D IoU with their
    own objects rises in sum."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    import seek_quality as sq

    cases = sq.kitti_cases(DATA, sq.kitti_sources(DATA))
    assert cases
    moved, gain = 0, 0.0
    for c in cases:
        a = fnp.seek(config=OFF, **c["kw"])
        b = fnp.seek(config=ON, **c["kw"])
        same = (a.boxes == b.boxes).all(axis=1) & (a.valid == b.valid)
        if same.all():
            continue
        pts = np.asarray(c["kw"]["points"])
        off, idx = fnp.crop_frustum(pts, c["kw"]["boxes2d"], c["kw"]["calib"])
        returns = []
        for k in range(len(a)):
            f = idx[off[k] : off[k + 1]]
            if not a.valid[k]:
                returns.append(set())
                continue
            o, ins = fnp.points_in_boxes_indices(pts[f], a.boxes[k : k + 1], margin=0.1)  # fit::COUNT_MARGIN
            returns.append(set(f[ins[o[0] : o[1]]].tolist()))
        for k in np.nonzero(~same)[0]:
            rk = returns[k]
            assert rk, (c["name"], k)
            # 5 % slack: the strict and the closed inside tests differ on the faces
            held = [j for j in range(len(a)) if j != k and a.valid[j]
                    and (a.quality[j], -j) > (a.quality[k], -k)
                    and len(rk & returns[j]) > 0.45 * len(rk)]
            assert held, (c["name"], int(k))
            g = c["gt"][k : k + 1].astype(np.float32)
            before = fnp.iou_3d(a.boxes[k : k + 1], g)[0, 0]
            after = fnp.iou_3d(b.boxes[k : k + 1], g)[0, 0] if b.valid[k] else 0.0
            moved += 1
            gain += float(after - before)
    assert moved > 0
    assert gain > 0, (moved, gain)


def assert_same_boxes_at(threads: int, config: SeekerConfig, layout: tuple[float, float, int]) -> None:
    """The occluded pair ``layout`` (`_occluded_pair`'s arguments) seeks the same boxes at
    ``threads`` threads as at fnp's default thread count."""
    pts, rects, _ = _occluded_pair(*layout)
    cal = make_calib()
    try:
        fnp.set_num_threads(threads)
        a = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=config)
    finally:
        fnp.set_num_threads(0)
    b = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=config)
    np.testing.assert_array_equal(a.boxes, b.boxes)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_claim_is_deterministic_across_threads(threads):
    assert_same_boxes_at(threads, ON, (0.7, 9.0, 0))
