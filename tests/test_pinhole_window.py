"""The pinhole window (`SeekerConfig.pinhole_window`, `DepthWindow` in rust/seek/search.rs):
the candidates' depth window goes on past the frustum's far quantile to the nearest depth its
2D box's height allows, where the class's shortest plausible object projects as tall as it.

Threads and every source of the shared data (skip without ``shared/data``); the constructed
car behind a wall and the depth of a box cut by the image's border are Rust tests
(`the_pinhole_window_reaches_a_car_behind_a_wall`, `the_pinhole_depth_of_a_box_and_of_a_cut_one`).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).parent))
from test_exclusive import assert_same_boxes_at  # noqa: E402
from test_fit import assert_no_cell_loses, needs_data  # noqa: E402

FIXED = with_gt2d(SeekerConfig.fixed())
QUANTILES = dataclasses.replace(FIXED, pinhole_window=False)


def test_on_in_fixed_off_in_reference():
    assert SeekerConfig.fixed().pinhole_window is True
    assert SeekerConfig.reference().pinhole_window is False


@pytest.mark.parametrize("threads", [1, 2])
def test_the_window_is_deterministic_across_threads(threads):
    assert_same_boxes_at(threads, FIXED, (1.0, 9.0, 0))  # a layout the window moves


@needs_data
def test_on_every_source_no_class_loses_and_the_far_ones_gain():
    """GT2D on every KITTI drive and both nuScenes sets: no class (KITTI) or group (nuScenes)
    loses more than 1 % of its objects at BEV IoU 0.5, 3D IoU 0.25 or 3D IoU 0.5 with the
    window (the scene's barriers and cones 424 -> 422 of 727 at 3D@0.25; every other cell
    equal or higher), and over all of them more objects are found at 3D@0.25 (the keyframe's
    pedestrians 18 -> 22 of 33 and the scene's vehicles 521 -> 535 of 1062)."""
    found_on, found_off = assert_no_cell_loses(FIXED, QUANTILES, column=1)
    assert found_on > found_off, (found_on, found_off)
