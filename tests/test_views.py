"""One object, two cameras (`SeekerConfig.two_views`, rust/seek/views.rs): the 2D boxes of one
object in two cameras' views share its returns and get one box.

On the shared real data (skips without ``shared/data``): the nuScenes scene's class groups
find their objects at least as often with it, its vehicles more often; a single-camera KITTI
frame is unchanged; the `reference` preset has it off.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).parent))
from test_fit import DATA, _seek_quality, needs_data  # noqa: E402

ON = with_gt2d(SeekerConfig.fixed())
OFF = dataclasses.replace(ON, two_views=False)


def test_presets() -> None:
    assert SeekerConfig.fixed().two_views is True
    assert SeekerConfig.reference().two_views is False


@needs_data
def test_the_scene_finds_its_objects_at_least_as_often_and_its_vehicles_more_often() -> None:
    """Measured 2026-12-24: scene-0523 BEV@0.5 vehicles 0.30 -> 0.33, pedestrians 0.47 -> 0.49,
    cycles 0.28 = 0.28; 3D@0.5 over the three 0.31 -> 0.33. With the grown cluster
    (`grow_cluster`, seventh session), which finds some objects cut by a border whole from one
    view: vehicles 0.326 -> 0.341, pedestrians 0.468 -> 0.494; 3D@0.5 0.322 -> 0.337. Each box
    that took its pair's box is that box, in its own camera."""
    sq = _seek_quality()
    hits: dict[str, dict[str, list[bool]]] = {"on": {}, "off": {}}
    shared = 0
    for c in sq.dataroot_cases(DATA, min_lidar_pts=1):
        on, off = fnp.seek(**c["kw"], config=ON), fnp.seek(**c["kw"], config=OFF)
        for name, res in (("on", on), ("off", off)):
            m = sq.score_case(res, c["gt"], c["origins"])
            for i, cls in enumerate(c["classes"]):
                hits[name].setdefault(sq.NUSC_GROUPS[cls], []).append(bool(m["bev"][i] >= 0.5))
        moved = np.nonzero(np.any(on.boxes != off.boxes, axis=1))[0]
        for i in moved:
            # a moved box is another row's box of another camera and the same class
            twins = [j for j in range(len(on.boxes)) if j != i and np.array_equal(on.boxes[j], on.boxes[i])]
            assert twins, (c["name"], i)
            assert all(on.cameras[j] != on.cameras[i] and on.labels[j] == on.labels[i] for j in twins)
            shared += 1
    assert shared > 50
    for group in ("vehicle", "pedestrian", "cycle"):
        assert np.mean(hits["on"][group]) >= np.mean(hits["off"][group]), group
    assert np.mean(hits["on"]["vehicle"]) >= np.mean(hits["off"]["vehicle"]) + 0.01


@needs_data
def test_a_kitti_frame_has_one_camera_and_is_unchanged() -> None:
    sq = _seek_quality()
    for c in sq.kitti_cases(DATA, sq.kitti_sources(DATA), limit=1):
        on, off = fnp.seek(**c["kw"], config=ON), fnp.seek(**c["kw"], config=OFF)
        np.testing.assert_array_equal(on.boxes, off.boxes)
        np.testing.assert_array_equal(on.quality, off.quality)
