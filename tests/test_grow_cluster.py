"""The grown cluster (`SeekerConfig.grow_cluster`, `grown_cluster` in rust/seek/fit.rs): a
vehicle's fit also reads the whole connected component of its returns where the cluster near
its grid box goes on beyond the footprint, and the component is no larger than a plausible
object of the class.

Presets, threads and every source of the shared data (skip without ``shared/data``); the
constructed trailer the grid box lies across, the car beside a wall and the far side whose
extent only bounds the size are Rust tests (`a_trailer_the_grid_box_lies_across_is_found_whole`,
`a_car_beside_a_wall_keeps_its_near_cluster`, `a_grown_clusters_extent_bounds_the_sides_from_below`).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).parent))
from test_fit import DATA, _seek_quality, assert_no_cell_loses, needs_data  # noqa: E402

FIXED = with_gt2d(SeekerConfig.fixed())
NEAR = dataclasses.replace(FIXED, grow_cluster=False)


def test_on_in_fixed_off_in_reference():
    assert SeekerConfig.fixed().grow_cluster is True
    assert SeekerConfig.reference().grow_cluster is False


def test_without_the_fit_the_knob_changes_nothing():
    """The grown cluster is a step of the fitting stage: with ``fit=False`` both settings
    give the same boxes (a constructed car, its L of returns on a flat road)."""
    from conftest import make_calib
    from test_fit import _surface

    cal = make_calib()
    gt = np.array([20.0, 1.0, -0.9, 4.4, 1.8, 1.6, 0.4])
    pts = _surface(gt, np.random.default_rng(0))
    rects, _ = fnp.project_boxes(gt[None].astype(np.float32), cal)
    cfgs = [dataclasses.replace(FIXED, fit=False, grow_cluster=g) for g in (True, False)]
    a, b = (fnp.seek(pts, rects, cal, labels=["Car"], config=c) for c in cfgs)
    np.testing.assert_array_equal(a.boxes, b.boxes)


@needs_data
@pytest.mark.parametrize("threads", [1, 2])
def test_the_grown_fit_is_deterministic_across_threads(threads):
    """A keyframe of the scene with a yard of trailers (frames whose boxes the step moves)
    seeks the same boxes at ``threads`` threads as at fnp's default."""
    sq = _seek_quality()
    cases = [c for c in sq.dataroot_cases(DATA, min_lidar_pts=1)
             if "trailer" in c["classes"]][:2]
    assert cases
    for c in cases:
        try:
            fnp.set_num_threads(threads)
            a = fnp.seek(config=FIXED, **c["kw"])
        finally:
            fnp.set_num_threads(0)
        b = fnp.seek(config=FIXED, **c["kw"])
        np.testing.assert_array_equal(a.boxes, b.boxes)


@needs_data
def test_on_every_source_no_class_loses_and_the_long_vehicles_gain():
    """GT2D on every KITTI drive and both nuScenes sets: no class (KITTI) or group (nuScenes)
    loses more than 1 % of its objects at BEV IoU 0.5, 3D IoU 0.25 or 3D IoU 0.5 with the
    grown cluster (the scene's barriers and cones 1 of 727 at 3D@0.25; every other cell equal
    or higher), and over all of them more objects are found at BEV@0.5 (the scene's vehicles
    352 -> 363 of 1062, the keyframe's 4 -> 6 of 16, KITTI's trams 25 -> 28 of 51)."""
    found_on, found_off = assert_no_cell_loses(FIXED, NEAR, column=0)
    assert found_on > found_off, (found_on, found_off)
