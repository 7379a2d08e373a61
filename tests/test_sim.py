"""Tests of the synthetic benchmark generator `fnp.sim` (fast: a few seconds)."""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
import pytest

import fnp
from fnp.sim import (
    CLASSES,
    KITTI_NAMES,
    PROFILES,
    DetectorConfig,
    SimFrame,
    fov_mask,
    make_frame,
    make_frames,
    scan,
)
from fnp.sim.raycast import BOX, Primitives
from fnp.sim.scene import Scene


@cache
def _frames(profile: str, n: int) -> tuple[SimFrame, ...]:
    return tuple(make_frames(n, seed=100, profile=profile))  # type: ignore[arg-type]


def _arrays(fr: SimFrame) -> list[np.ndarray]:
    d = fr.detections
    return [fr.points, fr.point_labels, fr.boxes, fr.num_points, d.boxes2d, d.scores, d.cameras,
            d.object_index]


def test_determinism_by_seed() -> None:
    a, b = make_frame(7, "nuscenes"), make_frame(7, "nuscenes")
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.names == b.names and a.detections.labels == b.detections.labels


def test_different_seeds_differ() -> None:
    a, b = make_frame(1, "nuscenes"), make_frame(2, "nuscenes")
    assert a.points.shape != b.points.shape or not np.array_equal(a.points, b.points)
    assert a.boxes.shape != b.boxes.shape or not np.array_equal(a.boxes, b.boxes)


@pytest.mark.parametrize(("profile", "lo", "hi"), [("nuscenes", 27_000, 36_000),
                                                   ("kitti", 100_000, 135_000)])
def test_point_counts_and_format(profile: str, lo: int, hi: int) -> None:
    for fr in _frames(profile, 3):
        assert fr.points.dtype == np.float32 and fr.points.shape[1] == 4
        assert lo <= len(fr.points) <= hi, len(fr.points)
        assert fr.point_labels.shape == (len(fr.points),)
        r = np.linalg.norm(fr.points[:, :3], axis=1)
        assert r.max() <= PROFILES[profile].max_range + 0.2
        scale = PROFILES[profile].intensity_scale
        assert fr.points[:, 3].min() >= 0 and fr.points[:, 3].max() <= scale
        assert fr.boxes.dtype == np.float32 and fr.boxes.shape == (len(fr.names), 7)
        assert set(fr.names) <= set(CLASSES)
        np.testing.assert_array_equal(
            fr.num_points, np.bincount(fr.point_labels[fr.point_labels >= 0],
                                       minlength=len(fr.boxes)))


def test_density_falls_with_range() -> None:
    dist, pts = [], []
    for fr in _frames("nuscenes", 8):
        car = np.array([n == "car" for n in fr.names], bool)
        dist.append(np.hypot(fr.boxes[car, 0], fr.boxes[car, 1]))
        pts.append(fr.num_points[car])
    d, p = np.concatenate(dist), np.concatenate(pts)
    med = [np.median(p[(d >= a) & (d < b)]) for a, b in ((3, 15), (15, 30), (30, 60))]
    assert med[0] > med[1] > med[2], med


def _with_wall(scene: Scene, wall: list[float]) -> Scene:
    """The scene plus one background box ``wall`` = [x, y, z, dx, dy, dz, yaw]."""
    p = scene.prims
    c, s = math.cos(wall[6]), math.sin(wall[6])
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    kind = np.concatenate([[BOX], p.kind])
    order = np.argsort(kind, kind="stable")
    prims = Primitives(
        kind[order],
        np.concatenate([[wall[:3]], p.centre])[order],
        np.concatenate([rot[None], p.rot])[order],
        np.concatenate([[np.array(wall[3:6]) / 2], p.params])[order],
        np.concatenate([[-1], p.owner])[order],
        np.concatenate([[0.3], p.reflect])[order],
    )
    return dataclasses.replace(scene, prims=prims)


def test_occlusion_by_wall() -> None:
    fr = make_frame(3, "nuscenes")
    j = int(np.argmax(fr.num_points))
    assert fr.num_points[j] > 50
    x, y = (float(v) for v in fr.boxes[j, :2])
    r = math.hypot(x, y)
    az = math.atan2(y, x)
    # a tall, wide wall half-way to the object, facing the sensor
    wr = min(r / 2, 2.5 + 0.5 * (r - 2.5))
    wall = [wr * math.cos(az), wr * math.sin(az), 0.0, 0.2, 3 * float(fr.boxes[j, 3:5].max()) + 4,
            12.0, az]
    occluded = _with_wall(fr.scene, wall)
    sweep = scan(occluded, PROFILES["nuscenes"], np.random.default_rng([3, 2]))
    assert (sweep.labels == j).sum() <= 2
    # and without the wall the same sweep sees it
    sweep0 = scan(fr.scene, PROFILES["nuscenes"], np.random.default_rng([3, 2]))
    assert (sweep0.labels == j).sum() == fr.num_points[j]


@pytest.mark.parametrize("profile", ["nuscenes", "kitti"])
def test_gt_boxes_enclose_own_points(profile: str) -> None:
    for fr in _frames(profile, 3):
        boxes = fr.boxes.astype(np.float64).copy()
        boxes[:, 5] += 0.1  # points_in_boxes has no z margin; 2 cm range noise
        off, idx = fnp.points_in_boxes_indices(fr.points, boxes, margin=0.05)
        for j in np.nonzero(fr.num_points >= 10)[0]:
            inside = fr.point_labels[idx[off[j]:off[j + 1]]] == j
            # one grazing return (KITTI's soft threshold keeps some) may leave by its noise
            assert inside.sum() >= 0.98 * fr.num_points[j] - 1, (fr.names[j], inside.sum(),
                                                                   fr.num_points[j])


@pytest.mark.parametrize("profile", ["nuscenes", "kitti"])
def test_no_overlapping_boxes(profile: str) -> None:
    for fr in _frames(profile, 3):
        iou = fnp.iou_bev(fr.boxes, fr.boxes)
        np.fill_diagonal(iou, 0.0)
        assert (iou == 0).all()
        assert len(fr.boxes) >= 10


def test_boxes_stand_on_the_ground() -> None:
    for fr in _frames("nuscenes", 3):
        g = fr.scene.ground
        b = fr.boxes.astype(np.float64)
        bottom = b[:, 2] - b[:, 5] / 2
        np.testing.assert_allclose(bottom, g.surface(b[:, 0], b[:, 1]), atol=1e-3)


def test_cameras_project_objects_in_front_of_them() -> None:
    cams = make_frame(0, "nuscenes").cameras
    assert [c.name for c in cams] == ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT",
                                      "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
    # y is left: a point on the left shows in the left cameras, left of the image centre
    yaws = {"CAM_FRONT": 0, "CAM_FRONT_RIGHT": -55, "CAM_FRONT_LEFT": 55, "CAM_BACK": 180,
            "CAM_BACK_LEFT": 110, "CAM_BACK_RIGHT": -110}
    for c in cams:
        a = math.radians(yaws[c.name])
        p = np.array([[20 * math.cos(a), 20 * math.sin(a), -1.0]])  # below the camera
        u, v, d = fnp.project_points(p, c)[0]
        assert d > 0 and abs(u - 800) < 60 and 450 < v < 600
        pl = np.array([[20 * math.cos(a + 0.3), 20 * math.sin(a + 0.3), 0.0]])
        assert fnp.project_points(pl, c)[0, 0] < 800
    for fr in _frames("nuscenes", 2) + _frames("kitti", 2):
        for c in fr.cameras:
            centre = c.cam_to_lidar[:3, 3]
            yaw = math.atan2(c.cam_to_lidar[1, 2], c.cam_to_lidar[0, 2])
            rel = fr.boxes[:, :2] - centre[:2]
            daz = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - yaw)))
            front = (np.abs(daz) < math.radians(20)) & (np.hypot(rel[:, 0], rel[:, 1]) > 4)
            uvd = fnp.project_points(fr.boxes[front, :3], c)
            assert (uvd[:, 2] > 0).all()
            assert ((uvd[:, 0] >= 0) & (uvd[:, 0] < c.width)).all()
            assert ((uvd[:, 1] >= 0) & (uvd[:, 1] < c.height)).all()


def test_detections_format_and_fps() -> None:
    for fr in _frames("nuscenes", 4) + _frames("kitti", 4):
        d = fr.detections
        k = len(d)
        assert d.boxes2d.shape == (k, 4) and d.scores.shape == (k,) and len(d.labels) == k
        assert set(d.labels) <= set(CLASSES)
        assert ((d.scores > 0) & (d.scores < 1)).all()
        for ci, c in enumerate(fr.cameras):
            b = d.boxes2d[d.cameras == ci]
            assert (b[:, 0] >= 0).all() and (b[:, 1] >= 0).all()
            assert (b[:, 2] <= c.width).all() and (b[:, 3] <= c.height).all()
            assert (b[:, 2] > b[:, 0]).all() and (b[:, 3] > b[:, 1]).all()
        fp = d.object_index < 0
        assert np.isnan(d.visible[fp]).all() and (d.visible[~fp] > 0).all()
        assert (d.object_index < len(fr.boxes)).all()
    n_fp = sum(int((f.detections.object_index < 0).sum()) for f in _frames("nuscenes", 4))
    assert n_fp > 0
    # TPs score higher than FPs on average
    d = [f.detections for f in _frames("nuscenes", 4)]
    s = np.concatenate([x.scores for x in d])
    o = np.concatenate([x.object_index for x in d])
    assert s[o >= 0].mean() > s[o < 0].mean()


def test_misses_increase_with_distance() -> None:
    found: list[np.ndarray] = []
    dist: list[np.ndarray] = []
    for fr in _frames("nuscenes", 8):
        m = len(fr.boxes)
        hit = np.zeros(m, bool)
        o = fr.detections.object_index
        hit[o[o >= 0]] = True
        found.append(hit)
        dist.append(np.hypot(fr.boxes[:, 0], fr.boxes[:, 1]))
    f, d = np.concatenate(found), np.concatenate(dist)
    rate = [f[(d >= a) & (d < b)].mean() for a, b in ((0, 20), (20, 40), (40, 80))]
    assert rate[0] > rate[1] > rate[2], rate


def test_class_confusion_rate() -> None:
    cfg = DetectorConfig(confusion=(("car", (("truck", 0.3),)),), fp_per_image=0.0)
    lab: list[str] = []
    for seed in range(20):
        fr = make_frame(200 + seed, "nuscenes", detector=cfg)
        d = fr.detections
        lab += [lbl for lbl, j in zip(d.labels, d.object_index, strict=True)
                if j >= 0 and fr.names[j] == "car"]
        assert (d.object_index >= 0).all()  # no FPs configured
    rate = float(np.mean([x == "truck" for x in lab]))
    assert len(lab) > 100
    assert abs(rate - 0.3) < 0.1, rate  # binomial sd ~0.04 at n ~ 120
    # and the detector config does not change scene or points
    a = make_frame(200, "nuscenes", detector=cfg)
    b = make_frame(200, "nuscenes")
    np.testing.assert_array_equal(a.points, b.points)


def test_kitti_profile() -> None:
    assert set(KITTI_NAMES) == set(CLASSES)
    fr = _frames("kitti", 1)[0]
    assert len(fr.cameras) == 1
    c = fr.cameras[0]
    assert (c.width, c.height) == (1242, 375)
    np.testing.assert_allclose(c.K[0, 0], 721.54)
    np.testing.assert_allclose(c.cam_to_lidar[:3, 3], [0.27, 0.0, -0.08], atol=1e-12)
    names = {KITTI_NAMES[n] for f in _frames("kitti", 4) for n in f.detections.labels}
    assert "Car" in names and names <= {"Car", "Pedestrian", "Cyclist", "Truck", "Misc", "DontCare"}
    # KITTI-like: most labelled objects are cars, pedestrians and cyclists
    fov = [np.asarray(f.names)[fov_mask(f)] for f in _frames("kitti", 4)]
    allnames = np.concatenate(fov)
    assert np.isin(allnames, ["car", "pedestrian", "bicycle"]).mean() > 0.85


def test_kitti_shapes_and_ground_follow_the_real_labels() -> None:
    """The KITTI profile's realism knobs (SceneConfig.kitti, benches/sim_vs_real.py)."""
    from fnp.sim import SceneConfig
    from fnp.sim.shapes import build_shape

    nus, kit = SceneConfig.nuscenes(), SceneConfig.kitti()
    # the nuScenes profile keeps the plain shapes and a level ground on average
    assert not nus.stride_fill and not nus.rider_limbs and nus.tilt_mean == (0.0, 0.0)
    assert nus.class_far == ()
    assert kit.stride_fill and kit.rider_limbs and kit.tilt_mean[0] > 0
    # neither shape option draws from the generator
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    for rng, kw in ((a, {}), (b, {"stride_fill": True, "rider_limbs": True})):
        build_shape("bicycle", (1.76, 0.6, 1.74), rng, True, **kw)
        build_shape("pedestrian", (0.84, 0.66, 1.76), rng, **kw)
    assert a.random() == b.random()
    # a striding pedestrian spans (nearly) its drawn length; a rider has limbs
    plain = build_shape("pedestrian", (0.84, 0.66, 1.76), np.random.default_rng(0))
    walk = build_shape("pedestrian", (0.84, 0.66, 1.76), np.random.default_rng(0), stride_fill=True)
    from fnp.sim.scene import _shape_bounds
    lo, hi = _shape_bounds(walk)
    assert 0.75 <= hi[0] - lo[0] <= 0.85 + 1e-6
    rider = build_shape("bicycle", (1.76, 0.6, 1.74), np.random.default_rng(0), True,
                        rider_limbs=True)
    assert len(rider) == len(build_shape("bicycle", (1.76, 0.6, 1.74), np.random.default_rng(0),
                                         True)) + 6
    lo, hi = _shape_bounds(rider)
    assert (hi - lo <= np.array([1.76, 0.6, 1.74]) + 1e-6).all()
    assert len(plain) == len(walk)
    # KITTI frames: pedestrian boxes ~0.84 m long, ground rising ahead
    frames = _frames("kitti", 4)
    ped = np.concatenate([f.boxes[np.asarray(f.names) == "pedestrian"] for f in frames])
    assert len(ped) and 0.65 < ped[:, 3].mean() < 1.0
    g = frames[0].scene.ground
    assert g.height(40.0, 0.0) > g.height(0.0, 0.0) - 0.5


def test_kitti_far_ground_and_road_turns() -> None:
    """KITTI realism knobs measured on the real frames (benches/sim_vs_real.py): the
    HDL-64's soft detection threshold keeps the road returning beyond 20 m, and
    some frames' roads run off the ego heading (SceneConfig.p_road_turn)."""
    from fnp.sim import NUSCENES_HDL32, SceneConfig

    nus, kit = SceneConfig.nuscenes(), SceneConfig.kitti()
    assert nus.p_road_turn == 0.0 and nus.road_turn_sigma == 0.0 and kit.p_road_turn > 0
    assert NUSCENES_HDL32.signal_softness == 0.0 and PROFILES["kitti"].signal_softness > 0
    # road (ground, label -1, low) returns ahead at 25-45 m: the former hard threshold
    # left almost none; the soft one keeps the rings there
    far = 0
    for fr in _frames("kitti", 4):
        p = fr.points
        g = fr.scene.ground
        low = (fr.point_labels < 0) & (p[:, 2] < g.height(p[:, 0], p[:, 1]) + 0.05)
        r = np.hypot(p[:, 0], p[:, 1])
        far += int((low & (r > 25) & (r < 45) & (np.abs(p[:, 1]) < 0.5 * p[:, 0])).sum())
    assert far > 200, far  # 460 (the hard 0.004 threshold left 13)
    # road directions: a few degrees in most frames, some far more (bends / turns)
    from fnp.sim.scene import _layout

    yaws = np.array([abs(math.degrees(math.atan2(g.u[1], g.u[0])))
                     for g in (_layout(np.random.default_rng([s, 1]), kit) for s in range(60))])
    assert np.median(yaws) < 8 and 0.1 < (yaws > 10).mean() < 0.5, yaws


def test_annotator_pedestrian_boxes():
    """The sim's KITTI pedestrian label boxes: narrower than the silhouette, shifted
    off the projection's centre, as tall, inside the image, deterministic."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benches" / "sim_vs_real.py"
    spec = importlib.util.spec_from_file_location("sim_vs_real_t", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    n = 2000
    proj = np.tile([100.0, 50.0, 200.0, 250.0], (n, 1))
    sil = np.tile([112.5, 50.0, 187.5, 250.0], (n, 1))  # width ratio 0.75
    a = mod.annotator_boxes(sil, proj, 1242.0, np.random.default_rng(0), 0.9, 0.18, 0.12)
    b = mod.annotator_boxes(sil, proj, 1242.0, np.random.default_rng(0), 0.9, 0.18, 0.12)
    np.testing.assert_array_equal(a, b)
    wr = (a[:, 2] - a[:, 0]) / 100.0
    cx = ((a[:, 0] + a[:, 2]) / 2 - 150.0) / 100.0
    assert abs(np.median(wr) - 0.675) < 0.02 and wr.max() <= 1.0 + 1e-9
    assert abs(np.std(cx) - 0.12) < 0.01 and abs(np.mean(cx)) < 0.01
    np.testing.assert_array_equal(a[:, [1, 3]], sil[:, [1, 3]])
    # no spread: the silhouette scaled about its own centre
    c = mod.annotator_boxes(sil, proj, 1242.0, np.random.default_rng(0), 1.0, 0.0, 0.0)
    np.testing.assert_allclose(c, sil)
