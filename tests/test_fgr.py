"""Baseline IV, FGR (fnp.baselines.fgr_seek, rust/fgr.rs): the authors' defaults, the input
checks and messages of fnp.seek, each step's effect on constructed scenes, properties over
random scenes, and real KITTI frames. The Rust units test each step on constructed points
(`cargo test fgr`)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import make_calib
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from test_seeker import GROUND, WRONG_ARGUMENTS, box_on_ground

import fnp
from fnp import _core
from fnp.baselines import FGR_REASONS, FGRConfig, fgr_seek
from fnp.seeker import REASONS

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CAR = (3.9, 1.6, 1.56)
GT2D = FGRConfig(nms_2d=None, min_score=0.0)


def visible_surface(box, n: int, rng: np.random.Generator) -> np.ndarray:
    """n returns on the faces of ``box`` that face the sensor at the origin (and its top):
    the L a LiDAR sees of a car (an independent, crude visibility model)."""
    x, y, z, length, width, height, t = box
    c, s = math.cos(t), math.sin(t)
    out = []
    faces = [((1, 0), length / 2, width), ((-1, 0), length / 2, width), ((0, 1), width / 2, length),
             ((0, -1), width / 2, length)]
    seen = []
    for (a, b), off, span in faces:
        nx, ny = a * c - b * s, a * s + b * c  # outward normal in the LiDAR frame
        cx, cy = x + nx * off, y + ny * off
        if nx * -cx + ny * -cy > 0:  # faces the sensor
            seen.append(((a, b), off, span))
    for k in range(n):
        (a, b), off, span = seen[k % len(seen)]
        along = rng.uniform(-0.5, 0.5) * span
        u, v = (a * off, along) if a else (along, b * off)
        h = rng.uniform(0.15, 1.0) * height - height / 2
        out.append([x + u * c - v * s, y + u * s + v * c, z + h])
    return np.array(out)


def road(rng: np.random.Generator) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(2.0, 45.0, 0.25), np.arange(-15.0, 15.0, 0.25))
    return np.column_stack([gx.ravel(), gy.ravel(), GROUND + rng.normal(0, 0.01, gx.size)])


def scene(boxes, seed: int = 0, n_obj: int = 800) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = np.concatenate([road(rng), *(visible_surface(b, n_obj, rng) for b in boxes)])
    return np.column_stack([xyz, rng.uniform(0, 1, len(xyz))]).astype(np.float32)


@pytest.fixture(scope="module")
def cam() -> fnp.Calib:
    return make_calib()


@pytest.fixture(scope="module")
def cars(cam):
    truth = np.array([box_on_ground(15.0, 1.5, CAR, 0.4), box_on_ground(22.0, -4.0, CAR, -0.3)], np.float32)
    rects, visible = fnp.project_boxes(truth, cam)
    assert visible.all()
    return scene(truth), rects, truth


# ---- the authors' defaults -------------------------------------------------------------------


def test_defaults_are_the_authors():
    """weiyithu/FGR@3f794fe configs/config.yaml, typed in here (not read from the core)."""
    c = FGRConfig()
    assert (c.rect_shrink, c.cut_rate_max, c.cut_rate_max_2, c.cut_rate_min) == (0.1, 0.007, 0.005, 0.01)
    assert (c.min_points, c.delete_per_round, c.flip_thresh, c.anchor_fit_deg) == (10, 2, -0.0001, 10)
    assert (c.height_length_rate, c.height_width_rate) == (0.3969212090597959, 0.9305644265920366)
    assert (c.key_vertex_move, c.height_range, c.length_range, c.width_range) == (
        0.001, (1, 2), (3.0, 5.0), (1.2, 2.2))
    assert (c.truncated_bottom, c.truncated_top, c.length_width_boundary) == ((0, 5), (-5, 5), 2.2)
    assert (c.grow_steps, c.grow_ratio, c.grow_step) == (7, 0.8, 0.1)
    # save_region_grow_result.py / detect.py / kitti_utils_official.py constants
    assert (c.ground_threshold, c.ground_rounds, c.ground_iterations) == (0.2, 5, 100)
    assert (c.ground_low_share, c.ground_min_cos, c.angle_step_deg) == (0.25, 0.9, 0.5)
    assert (c.max_segment_points, c.truncate_margin) == (4000, 2)
    # the FnP authors' port of it
    assert (c.nms_2d, c.min_score, c.min_frustum_points) == (0.4, 0.1, 30)
    assert c.reference_size == (3.9, 1.6, 1.56) == fnp.seeker.KITTI_ANCHORS["Car"]
    assert set(c.knobs()) == set(_core.fgr_defaults())
    assert "Car" in c.classes and "pedestrian" in c.classes


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"grow_step": 0.0}, r"^grow_step: expected a number > 0, got 0"),
        ({"grow_steps": 101}, r"^grow_steps: expected an integer in \[0, 100\], got 101"),
        ({"angle_step_deg": 91.0}, r"^angle_step_deg: expected a step in \(0, 90\] degrees, got 91"),
        ({"ground_threshold": math.nan}, r"^ground_threshold: expected a finite number, got NaN"),
        ({"ground_low_share": 0.0}, r"^ground_low_share: expected a share in \(0, 1\], got 0"),
        ({"length_range": (5.0, 3.0)}, r"^length_range: expected finite \(low, high\) with low <= high"),
        ({"reference_size": (3.9, 0.0, 1.5)}, r"^reference_size: expected 3 sizes"),
        ({"seed": -1}, r"^seed: expected an integer in \[0, 2\*\*64\)"),
        ({"min_points": True}, r"^min_points: expected an integer"),
        ({"nms_2d": 1.5}, r"^nms_2d: expected None or an IoU in \[0, 1\]"),
        ({"min_score": math.nan}, r"^min_score: expected a finite number"),
        ({"anchors": {"Car": (3.9, -1.0, 1.5)}}, r"^anchors\['Car'\]: expected 3 sizes"),
        ({"anchors": {}}, r"^anchors: expected at least one class"),
    ],
)
def test_config_errors_name_the_knob(kw, match):
    with pytest.raises(ValueError, match=match):
        FGRConfig(**kw)


def test_unknown_core_knob_is_named():
    with pytest.raises(ValueError, match=r'^knobs: unknown FGR knob "bogus"'):
        _core.fgr_check({"bogus": 1})


# ---- the inputs and messages of fnp.seek -----------------------------------------------------


def _message(f, **args) -> str:
    with pytest.raises(ValueError) as e:
        f(**args)
    return str(e.value)


@pytest.mark.parametrize("kw, word", WRONG_ARGUMENTS)
def test_wrong_arguments_give_fnp_seeks_messages(cam, cars, kw, word):
    points, rects, _ = cars
    args = {"points": points, "boxes2d": rects, "calib": cam, "labels": ["Car", "Pedestrian"]} | kw
    got = _message(fgr_seek, **args)
    assert got.startswith(word), got
    assert got == _message(fnp.seek, **args)


@pytest.mark.parametrize(
    "kw",
    [
        {"points": np.array([[1.0, 2.0, np.inf, 0.0]] * 4, np.float32)},
        {"points": np.zeros((3, 4), bool)},
        {"boxes2d": [[0, 0, 10, 10], [100, 100, 50, 200]]},
        {"boxes2d": [[0, 0, np.inf, 10], [0, 0, 5, 5]]},
        {"labels": [True, False]},
        {"labels": ["Car", "Bogus"]},
        {"labels": [0, 99]},
        {"labels": None},
        {"cameras": [0.0, 1.7], "calib": "rig"},
        {"scores": [1e39, 1.0]},
    ],
)
def test_more_errors_match_fnp_seek(cam, cars, kw):
    points, rects, _ = cars
    args = {"points": points, "boxes2d": rects, "calib": cam, "labels": ["Car", "Car"]} | kw
    if args["calib"] == "rig":
        args["calib"] = [cam, cam]
    assert _message(fgr_seek, **args) == _message(fnp.seek, **args)


def test_empty_inputs(cam, cars):
    points, _, _ = cars
    res = fgr_seek(points, np.zeros((0, 4)), cam, labels=[])
    assert len(res) == 0 and res.boxes.shape == (0, 7) and res.reason == []
    res = fgr_seek(np.zeros((0, 3), np.float32), [[10, 10, 50, 50]], cam, labels=["Car"], config=GT2D)
    assert res.reason == ["no points"]
    # with no box left the points are checked all the same
    with pytest.raises(ValueError, match=r"^points: expected shape \(N, 3\+C\)"):
        fgr_seek(np.zeros((5, 2), np.float32), np.zeros((0, 4)), cam, labels=[])


# ---- the steps on constructed scenes ---------------------------------------------------------


def test_finds_cars(cam, cars):
    points, rects, truth = cars
    res = fgr_seek(points, rects, cam, labels=["Car", "Car"], config=GT2D)
    assert isinstance(res, fnp.SeekResult)
    assert res.reason == ["ok", "ok"], res.reason
    assert (np.diag(fnp.iou_bev(res.boxes, truth)) > 0.7).all(), fnp.iou_bev(res.boxes, truth)
    # ground removal: the road under a car is not in its segment, the box stands on the
    # 2D box's bottom row (about the road)
    assert (np.abs(res.boxes[:, 2] - res.boxes[:, 5] / 2 - GROUND) < 0.25).all(), res.boxes
    assert ((res.boxes[:, 6] >= 0) & (res.boxes[:, 6] < np.pi)).all()
    assert (res.boxes[:, 3] >= res.boxes[:, 4]).all()
    np.testing.assert_allclose(res.score, res.n_inside / res.n_points, rtol=1e-6)
    assert ((res.density > 0) & (res.density <= 1)).all() and (res.score < res.density).all()
    assert (res.iou > 0.5).all()
    np.testing.assert_array_equal(res.quality, res.iou)
    # segments hold object points only: no road return (z below GROUND + 0.1) counts
    assert (res.n_inside <= 800).all()


def test_reasons_and_size_priors(cam, cars):
    points, rects, _ = cars
    sky = [10.0, 0.0, 60.0, 20.0]
    road_only = [700.0, 260.0, 1200.0, 370.0]  # right of both cars: road returns only
    b = np.array([rects[0], sky, road_only, rects[1]], np.float32)
    res = fgr_seek(points, b, cam, labels=["Car", "Car", "Car", "Pedestrian"], config=GT2D)
    assert res.reason[:3] == ["ok", "no points", "no segment"], res.reason
    # a car-sized object is outside a pedestrian's priors
    assert res.reason[3] in ("size prior", "height prior", "key vertex"), res.reason
    assert all(r in FGR_REASONS for r in res.reason)
    np.testing.assert_array_equal(res.boxes[1:], 0)
    assert res.n_points[1] == 0 and res.n_points[2] > 0 and res.n_inside[2] == 0
    few = dataclasses.replace(GT2D, min_frustum_points=10**6)
    assert fgr_seek(points, rects, cam, labels=["Car", "Car"], config=few).reason == ["too few points"] * 2
    small = dataclasses.replace(GT2D, max_segment_points=20)
    res = fgr_seek(points, rects, cam, labels=["Car", "Car"], config=small)
    assert res.reason == ["segment too large"] * 2
    # the size knobs scale with the anchor: a class twice the car's size refuses the car
    big = dataclasses.replace(GT2D, anchors={"Big": (7.8, 3.2, 3.12)})
    res = fgr_seek(points, rects, cam, labels=["Big", "Big"], config=big)
    assert not res.valid.any() and set(res.reason) <= {"size prior", "height prior"}, res.reason


def test_segments_are_claimed_near_to_far(cam):
    """Region growing: two cars one behind the other in overlapping frustums; the near one
    is grown first and claims its points, so the far one's segment holds none of them."""
    truth = np.array([box_on_ground(12.0, 0.0, CAR, 0.2), box_on_ground(20.0, 0.8, CAR, 0.1)], np.float32)
    points = scene(truth, seed=3)
    rects, _ = fnp.project_boxes(truth, cam)
    res = fgr_seek(points, rects, cam, labels=["Car", "Car"], config=GT2D)
    far_pts = fnp.points_in_boxes(points, truth[1:] * [1, 1, 1, 1.1, 1.1, 1.1, 1])[0]
    assert res.reason[0] == "ok"
    assert res.n_inside[1] <= far_pts + 5, (res.n_inside, far_pts)
    if res.valid[1]:
        assert fnp.iou_bev(res.boxes[1:], truth[1:])[0, 0] > 0.5
    # the input order does not change the claims (they go by depth)
    back = fgr_seek(points, rects[::-1], cam, labels=["Car", "Car"], config=GT2D)
    np.testing.assert_array_equal(back.boxes, res.boxes[::-1])


def test_truncated_box_is_regrown_outside_the_image(cam):
    """A car cut by the image's left border: its 2D box touches the border, so its segment
    is regrown through the returns outside the image too."""
    truth = np.array([box_on_ground(9.0, 5.5, CAR, 0.1)], np.float32)
    points = scene(truth, seed=4)
    rect, _ = fnp.project_boxes(truth, cam, mode="clip")
    assert rect[0, 0] <= 1.0  # cut by the border
    res = fgr_seek(points, rect, cam, labels=["Car"], config=GT2D)
    # the same box taken as not truncated: its segment stays inside the frustum
    never = dataclasses.replace(GT2D, truncate_margin=-1e9)
    plain = fgr_seek(points, rect, cam, labels=["Car"], config=never)
    on_car = fnp.points_in_boxes(points, truth * [1, 1, 1, 1.05, 1.05, 1.05, 1])[0]
    assert res.n_inside[0] > plain.n_inside[0] > 0, (res.n_inside, plain.n_inside)
    assert res.n_inside[0] <= on_car  # it grew along the car, not into the scene


def test_2d_filters_and_cross_camera_nms(cam, cars):
    points, rects, _ = cars
    dup = np.stack([rects[0], rects[0] + 3.0])
    res = fgr_seek(points, dup, cam, labels=["Car", "Car"], scores=[0.6, 0.9])
    assert res.reason[0] == "removed by NMS"
    res = fgr_seek(points, rects, cam, labels=["Car", "Car"], scores=[0.9, 0.05])
    assert res.reason[1] == "score"
    two = np.concatenate([rects, rects])
    cfg = dataclasses.replace(GT2D, cross_camera_nms=0.1)
    res = fgr_seek(points, two, [cam, cam], labels=["Car"] * 4, cameras=[0, 0, 1, 1], config=cfg)
    assert res.valid.sum() == 2 and res.reason.count("removed by NMS") == 2
    assert FGR_REASONS[: len(REASONS)] == REASONS


def test_detections_as_input(cam, cars):
    from fnp.detections import ImageDetections

    points, rects, _ = cars
    dets = ImageDetections("000000", "image_2", rects, [0.9, 0.8], ["Car", "Car"])
    a = fgr_seek(points, dets, cam, config=GT2D)
    b = fgr_seek(points, rects, cam, labels=["Car", "Car"], scores=[0.9, 0.8], config=GT2D)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert a.labels == ["Car", "Car"] and a.scores2d.tolist() == pytest.approx([0.9, 0.8])
    msg = "labels, scores, cameras: leave them out, the detections carry them"
    assert _message(fgr_seek, points=points, boxes2d=dets, calib=cam, labels=["Car"] * 2) == msg


# ---- properties ------------------------------------------------------------------------------


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(x=st.floats(10.0, 28.0), y=st.floats(-3.0, 3.0), yaw=st.floats(-math.pi, math.pi),
       seed=st.integers(0, 2**16))
# a car seen end-on whose returns lie on one line (the rear face): FGR's rectangle had two sides
# of float noise and the box went 4 m in front of the face (found by this property)
@example(x=13.0, y=1.0, yaw=0.1047, seed=223)
def test_valid_boxes_obey_the_priors(cam, x, y, yaw, seed):
    truth = np.array([box_on_ground(x, y, CAR, yaw)], np.float32)
    points = scene(truth, seed=seed, n_obj=500)
    rect, visible = fnp.project_boxes(truth, cam, mode="clip")
    res = fgr_seek(points, rect, cam, labels=["Car"], config=GT2D)
    assert res.reason[0] in FGR_REASONS
    if res.valid[0]:
        dx, dy, dz = res.boxes[0, 3:6]
        eps = 1e-4
        assert 3.0 - eps <= dx <= 5.0 + eps and 1.2 - eps <= dy <= 2.2 + eps and 1.0 - eps <= dz <= 2.0 + eps
        assert 0 <= res.boxes[0, 6] < np.pi
        # the box is on the object
        assert fnp.iou_bev(res.boxes, truth)[0, 0] > 0.2
    else:
        np.testing.assert_array_equal(res.boxes[0], 0)
    # deterministic, and the same on one thread as on several
    _core.set_num_threads(1)
    try:
        one = fgr_seek(points, rect, cam, labels=["Car"], config=GT2D)
    finally:
        _core.set_num_threads(0)
    np.testing.assert_array_equal(one.boxes, res.boxes)
    assert one.reason == res.reason


def test_a_face_seen_square_on_is_not_extended_toward_the_camera(cam):
    """The returns of a car seen end-on lie on its rear face, one line: the rectangle around them
    has two sides of float noise, and the authors' edge extension follows the noise's sign. At
    yaw 0.1047 it pointed at the camera and the box stood 4 m in front of the car (BEV IoU 2e-6);
    at yaw pi / 30, 2e-5 rad away, behind the face, on the car. A flat edge now points away from
    the camera (`rust/fgr.rs::open_flat`): no box in front of the face."""
    face = 13.0 - CAR[0] / 2  # the rear face's x
    for yaw in (0.1047, math.pi / 30):
        truth = np.array([box_on_ground(13.0, 1.0, CAR, yaw)], np.float32)
        points = scene(truth, seed=223, n_obj=500)
        rect, _ = fnp.project_boxes(truth, cam, mode="clip")
        res = fgr_seek(points, rect, cam, labels=["Car"], config=GT2D)
        if res.valid[0]:
            assert res.boxes[0, 0] > face, (yaw, res.boxes[0])
            assert fnp.iou_bev(res.boxes, truth)[0, 0] > 0.5, yaw
        else:
            assert res.reason[0] == "key vertex", (yaw, res.reason)  # the line's far end was the key vertex
    assert fgr_seek(points, rect, cam, labels=["Car"], config=GT2D).valid[0]  # pi / 30: found


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["same", "line", "plane", "random"]), n=st.integers(0, 400),
       seed=st.integers(0, 2**16), rect=st.tuples(st.floats(0, 1200), st.floats(0, 360),
                                                  st.floats(1, 600), st.floats(1, 300)))
def test_degenerate_clouds_never_crash(cam, kind, n, seed, rect):
    """Identical, collinear, coplanar or random returns in any box: a row with a reason,
    never an exception (a Rust panic would be an InternalError)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform([5, -5, -2], [30, 5, 1], (1, 3))
    if kind == "same":
        xyz = np.repeat(base, n, axis=0)
    elif kind == "line":
        xyz = base + np.outer(rng.uniform(0, 3, n), [1.0, 0.5, 0.0])
    elif kind == "plane":
        xyz = base + np.column_stack([rng.uniform(0, 3, n), rng.uniform(0, 3, n), np.zeros(n)])
    else:
        xyz = rng.uniform([3, -10, -2], [40, 10, 2], (n, 3))
    pts = np.column_stack([xyz, np.zeros(n)]).astype(np.float32)
    x1, y1, w, h = rect
    boxes = [[x1, y1, x1 + w, y1 + h]]
    uv = fnp.project_points(pts, cam)[:, :2] if n else np.zeros((0, 2))
    uv = uv[np.isfinite(uv).all(1)]
    if len(uv):  # and the box around the returns
        boxes.append([*(uv.min(0) - 2), *(uv.max(0) + 2)])
    for label in ("Car", "Pedestrian"):
        res = fgr_seek(pts, np.array(boxes, np.float32), cam, labels=[label] * len(boxes), config=GT2D)
        assert set(res.reason) <= set(FGR_REASONS)
        assert np.isfinite(res.boxes).all()
        assert res.valid.tolist() == [r == "ok" for r in res.reason]


# ---- real KITTI ------------------------------------------------------------------------------


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)")
def test_real_kitti_cars_good_pedestrians_poor():
    """Its published behaviour in kind: cars found at BEV, pedestrians mostly refused."""
    from fnp.data import kitti
    from fnp.seeker import KITTI_ANCHORS

    car_iou, ped_valid, n_ped = [], 0, 0
    for src, fid in (("avod", "000008"), ("Complex-YOLOv3", "000010"), ("avod", "000076")):
        fr = kitti.load_frame(DATA / "kitti" / src, fid)
        lab = fr.labels
        assert lab is not None
        keep = [i for i, n in enumerate(lab.names) if n in KITTI_ANCHORS and lab.has_3d[i]]
        names = [lab.names[i] for i in keep]
        res = fgr_seek(fr.points, lab.boxes2d[keep], fr.calib, labels=names, config=GT2D)
        gt = lab.boxes[keep].astype(np.float32)
        for j, n in enumerate(names):
            if n == "Car" and res.valid[j]:
                car_iou.append(fnp.iou_bev(res.boxes[j : j + 1], gt[j : j + 1])[0, 0])
            if n == "Pedestrian":
                n_ped += 1
                ped_valid += bool(res.valid[j])
    assert len(car_iou) >= 8 and np.median(car_iou) > 0.8, car_iou
    assert n_ped >= 9 and ped_valid <= n_ped // 2, (ped_valid, n_ped)


# ---- fnp seek --method fgr -------------------------------------------------------------------


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)")
def test_cli_method_fgr(capsys, tmp_path):
    from fnp import cli
    from fnp.data import kitti
    from fnp.seeker import KITTI_ANCHORS

    avod = DATA / "kitti" / "avod"
    assert cli.main(["seek", str(avod), "--out", str(tmp_path / "k"), "--frames", "8", "--method", "fgr",
                     "--gt2d"]) == 0
    out = capsys.readouterr().out
    lines = (tmp_path / "k" / "000008.txt").read_text().splitlines()
    fr = kitti.load_frame(avod, "000008")
    lab = fr.labels
    assert lab is not None
    keep = [i for i, n in enumerate(lab.names) if n in KITTI_ANCHORS and lab.has_3d[i]]
    res = fgr_seek(fr.points, lab.boxes2d[keep], fr.calib, labels=[lab.names[i] for i in keep], config=GT2D)
    assert len(lines) == res.valid.sum() > 0 and all(len(ln.split()) == 16 for ln in lines)
    assert f"{res.valid.sum()} valid 3D boxes" in out
    # a nuScenes rig (six cameras) through the same path
    info = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
    assert cli.main(["seek", "--nuscenes", str(info), "--out", str(tmp_path / "n"), "--method", "fgr"]) == 0
    assert "valid 3D boxes" in capsys.readouterr().out
    assert (tmp_path / "n" / "results_nusc.json").is_file()
