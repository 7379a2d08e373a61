"""The pinhole window (`SeekerConfig.pinhole_window`, `DepthWindow` in rust/seek/search.rs):
the candidates' depth window goes on past the frustum's far quantile to the depth at which an
object of the class's mean height projects as tall as its 2D box.

Constructed occlusions (a car behind a car, the 18 layouts of tests/test_exclusive.py), a 2D
box cut by the image's border, and the shared nuScenes sets (skip without ``shared/data``).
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
from test_exclusive import LAYOUTS, _occluded_pair  # noqa: E402
from test_fit import DATA, needs_data  # noqa: E402

FIXED = with_gt2d(SeekerConfig.fixed())
QUANTILES = dataclasses.replace(FIXED, pinhole_window=False)


def test_on_in_fixed_off_in_reference():
    assert SeekerConfig.fixed().pinhole_window is True
    assert SeekerConfig.reference().pinhole_window is False


def _rear_cars_found(config: SeekerConfig) -> int:
    """Of the 18 occluded pairs, the rear cars found within BEV IoU 0.4 of their own box."""
    cal = make_calib()
    good = 0
    for lat, gap, seed in LAYOUTS:
        pts, rects, truth = _occluded_pair(lat, gap, seed)
        r = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=config)
        good += int(bool(r.valid[1]) and fnp.iou_bev(r.boxes[1:], truth[1:])[0, 0] >= 0.4)
    return good


def test_the_window_reaches_the_car_behind_a_car():
    """The rear car's frustum holds the front car's returns, nearer: its depth quantiles stop at
    the front car, and without the window or the claim (`exclusive_returns`) no rear car is
    found (0 of 18). The window alone finds 12, with the claim 13 (the claim alone 9)."""
    no_claim = dataclasses.replace(FIXED, exclusive_returns=False)
    assert _rear_cars_found(dataclasses.replace(no_claim, pinhole_window=False)) <= 2
    assert _rear_cars_found(no_claim) >= 10
    assert _rear_cars_found(FIXED) >= max(_rear_cars_found(QUANTILES), 10)


def test_a_box_cut_by_the_image_border_gives_no_depth():
    """A 2D box on the image's bottom (or top) border is cut: its height is not the object's,
    and the window stays the quantiles'."""
    cal = make_calib()
    pts, rects, _ = _occluded_pair(0.7, 6.0, 0)
    for row, edge in ((3, cal.height), (1, 0.0)):
        cut = rects.copy()
        cut[1, row] = edge
        a = fnp.seek(pts, cut, cal, labels=["Car", "Car"], config=FIXED)
        b = fnp.seek(pts, cut, cal, labels=["Car", "Car"], config=QUANTILES)
        np.testing.assert_array_equal(a.boxes, b.boxes)
    # and uncut it moves the rear box (the layout's rear car is found only with the window)
    a = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=dataclasses.replace(
        FIXED, exclusive_returns=False))
    b = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=dataclasses.replace(
        QUANTILES, exclusive_returns=False))
    assert not np.array_equal(a.boxes[1], b.boxes[1])


@pytest.mark.parametrize("threads", [1, 2])
def test_the_window_is_deterministic_across_threads(threads):
    pts, rects, _ = _occluded_pair(1.0, 9.0, 1)
    cal = make_calib()
    try:
        fnp.set_num_threads(threads)
        a = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=FIXED)
    finally:
        fnp.set_num_threads(0)
    b = fnp.seek(pts, rects, cal, labels=["Car", "Car"], config=FIXED)
    np.testing.assert_array_equal(a.boxes, b.boxes)


@needs_data
def test_on_both_nuscenes_sets_no_group_loses_and_the_far_ones_gain():
    """GT2D on the keyframe's info and the scene-0523 dataroot (nuScenes' 2D boxes are the
    projections of the 3D ones, as far objects' detector boxes are near enough): no group
    (vehicle, pedestrian, cycle) loses more than 1 % of its objects at BEV IoU 0.5 or 3D IoU 0.25
    with the window (the scene's vehicles: 348 -> 347 of 1062 at BEV@0.5), and over the groups
    of each set the 3D@0.25 recall rises (keyframe: vehicles 8 -> 13 of 16, pedestrians 18 -> 27
    of 33; scene: vehicles 521 -> 542 of 1062, pedestrians 63 -> 67 of 79)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    import seek_quality as sq

    sets = {"info": sq.nuscenes_cases(DATA, min_lidar_pts=1),
            "scene": sq.dataroot_cases(DATA, min_lidar_pts=1)}
    for name, cases in sets.items():
        assert cases, name
        hits: dict[str, dict[str, list[np.ndarray]]] = {"on": {}, "off": {}}
        for c in cases:
            groups = np.array([sq.NUSC_GROUPS[k] for k in c["classes"]])
            for key, cfg in (("on", FIXED), ("off", QUANTILES)):
                m = sq.score_case(fnp.seek(config=cfg, **c["kw"]), c["gt"])
                for g in ("vehicle", "pedestrian", "cycle"):
                    s = groups == g
                    hits[key].setdefault(g, []).append(np.stack([m["bev"][s] >= 0.5, m["iou3"][s] >= 0.25]))
        total = {"on": 0, "off": 0}
        for g in hits["on"]:
            on = np.concatenate(hits["on"][g], axis=1).sum(axis=1)
            off = np.concatenate(hits["off"][g], axis=1).sum(axis=1)
            n = sum(h.shape[1] for h in hits["on"][g])
            assert (on >= off - 0.01 * n).all(), (name, g, on, off)
            total["on"] += int(on[1])
            total["off"] += int(off[1])
        assert total["on"] > total["off"], (name, total)
