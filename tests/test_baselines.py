"""Baseline III (frustum DBSCAN, fnp.baselines.cluster_seek): row semantics, the
ground fit, the box fit, and boxes on synthetic and real scenes."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import make_calib
from test_seeker import CAR, GROUND, PED, box_on_ground, make_scene

import fnp
from fnp.baselines import ClusterConfig, cluster_seek, fit_box, ground_plane_ransac

pytest.importorskip("sklearn", reason="cluster_seek needs scikit-learn (the 'test' extra)")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GT2D = ClusterConfig(nms_2d=None, min_score=0.0)


@pytest.fixture(scope="module")
def cam() -> fnp.Calib:
    return make_calib()


@pytest.fixture(scope="module")
def scene(cam):
    truth = np.array([box_on_ground(15.0, 1.0, CAR, 0.3), box_on_ground(10.0, -3.0, PED, 1.0)], np.float32)
    rects, _ = fnp.project_boxes(truth, cam)
    return make_scene(truth), rects, truth


def test_config_defaults_and_validation():
    c = ClusterConfig()
    assert (c.eps, c.min_samples, c.ground_threshold, c.heading) == (0.5, 5, 0.2, "min_area")
    assert c.ground_removal and c.heading_step_deg == 1.0 and c.max_range == 50.0
    assert c.nms_2d == 0.4 and c.min_score == 0.45 and c.min_iou is None
    assert "Car" in c.classes and "car" in c.classes
    assert dataclasses.replace(c, eps=0.3).eps == 0.3
    for kw, word in (({"eps": 0}, "eps"), ({"heading": "x"}, "heading"),
                     ({"min_samples": 0}, "min_samples"), ({"nms_2d": 2.0}, "nms_2d")):
        with pytest.raises(ValueError, match=word):
            ClusterConfig(**kw)


def test_finds_the_boxes(cam, scene):
    points, rects, truth = scene
    for heading in ("min_area", "pca"):
        cfg = dataclasses.replace(GT2D, heading=heading)
        res = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=cfg)
        assert isinstance(res, fnp.SeekResult)
        assert res.reason == ["ok", "ok"], heading
        assert (np.diag(fnp.iou_bev(res.boxes, truth)) > 0.7).all(), heading
        assert (np.diag(fnp.iou_3d(res.boxes, truth)) > 0.5).all(), heading
        assert ((res.boxes[:, 6] >= 0) & (res.boxes[:, 6] < np.pi)).all()
        assert (res.boxes[:, 3] >= res.boxes[:, 4]).all()  # dx is the longer side
        # the road under the box is not part of it: its bottom is above the ground band
        assert (res.boxes[:, 2] - res.boxes[:, 5] / 2 > GROUND + 0.15).all()
        np.testing.assert_allclose(res.score, res.n_inside / res.n_points, rtol=1e-6)
        assert ((res.density > 0) & (res.density <= 1)).all()
        assert (res.iou > 0.3).all()


def test_row_semantics_and_reasons(cam, scene):
    points, rects, _ = scene
    sky = np.array([[10.0, 0.0, 60.0, 20.0]], np.float32)
    road = np.array([[100.0, 360.0, 300.0, 374.0]], np.float32)  # only ground returns
    b = np.concatenate([rects[:1], sky, road, rects[1:]])
    res = cluster_seek(points, b, cam, labels=["Car", "Car", "Car", "Pedestrian"], config=GT2D)
    assert len(res) == 4
    assert res.reason == ["ok", "no points", "no points", "ok"]
    assert res.n_points[1] == 0 and res.n_points[2] > 0
    np.testing.assert_array_equal(res.boxes[1:3], 0)
    near = dataclasses.replace(GT2D, max_range=3.0)
    res = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=near)
    assert res.reason == ["nothing in range"] * 2
    strict = dataclasses.replace(GT2D, min_iou=0.999)
    res = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=strict)
    assert res.reason == ["IoU gate"] * 2
    sparse = dataclasses.replace(GT2D, min_samples=10_000)
    res = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=sparse)
    assert res.reason == ["no points"] * 2  # every point is DBSCAN noise


def test_2d_filters(cam, scene):
    points, rects, _ = scene
    dup = np.stack([rects[0], rects[0] + 3.0, rects[0] + 3.0])
    res = cluster_seek(points, dup, cam, labels=["Car", "Car", "Van"], scores=[0.6, 0.9, 0.8])
    assert res.reason == ["removed by NMS", "ok", "ok"]
    res = cluster_seek(points, rects, cam, labels=["Car", "Car"], scores=[0.9, 0.1])
    assert res.reason == ["ok", "score"]
    # negative coordinates never let NMS cross classes
    b = np.array([[900, 900, 1000, 1000], [-100, -100, 0, 0]], np.float32)
    res = cluster_seek(points, b, cam, labels=["Car", "Pedestrian"], scores=[0.9, 0.8])
    assert "removed by NMS" not in res.reason
    # cross-camera NMS
    two = np.concatenate([rects, rects])
    cfg = dataclasses.replace(GT2D, cross_camera_nms=0.1)
    res = cluster_seek(points, two, [cam, cam], labels=["Car", "Pedestrian"] * 2,
                       cameras=[0, 0, 1, 1], config=cfg)
    assert res.valid.sum() == 2


def test_arguments(cam, scene):
    points, rects, _ = scene
    res = cluster_seek(points, rects, cam, config=GT2D)
    assert res.labels == ["object", "object"]
    res = cluster_seek(points, rects, cam, labels=[GT2D.classes.index("Car"), 0], config=GT2D)
    assert res.labels == ["Car", GT2D.classes[0]]
    res = cluster_seek(points, rects, cam, labels=["anything", "goes"], config=GT2D)
    assert res.labels == ["anything", "goes"]
    res = cluster_seek(points, np.zeros((0, 4)), cam)
    assert len(res) == 0 and res.boxes.shape == (0, 7)
    for kw, word in (({"boxes2d": np.zeros((2, 3))}, "boxes2d"), ({"scores": [1.0]}, "scores"),
                     ({"labels": ["a"]}, "labels"), ({"labels": [0, 999]}, "labels"),
                     ({"points": np.zeros((5, 2))}, "points"), ({"calib": [cam, cam]}, "cameras"),
                     ({"cameras": [0, 5]}, "cameras"), ({"calib": []}, "calib")):
        args = {"points": points, "boxes2d": rects, "calib": cam}
        args.update(kw)
        with pytest.raises(ValueError, match=word):
            cluster_seek(**args)


def test_deterministic_and_order(cam, scene):
    points, rects, _ = scene
    a = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D)
    b = cluster_seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    r = cluster_seek(points, rects[::-1], cam, labels=["Pedestrian", "Car"], config=GT2D)
    np.testing.assert_array_equal(r.boxes, a.boxes[::-1])


def test_ground_plane_ransac():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-20, 20, (5000, 2))
    z = 0.02 * xy[:, 0] - 0.01 * xy[:, 1] - 1.7 + rng.normal(0, 0.02, 5000)
    obj = rng.uniform([5, 5, -1.2], [8, 7, 0.0], (800, 3))  # 0.5 m and more above the road
    pts = np.concatenate([np.column_stack([xy, z]), obj])
    g = ground_plane_ransac(pts, 0.2, rng=np.random.default_rng(1))
    assert g[:5000].mean() > 0.99 and not g[5000:].any()
    g2 = ground_plane_ransac(pts, 0.2, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(g, g2)  # the seed fixes the result
    # walls are not ground
    wall = np.column_stack([np.full(3000, 10.0), rng.uniform(-20, 20, 3000), rng.uniform(-2, 5, 3000)])
    assert not ground_plane_ransac(wall, 0.2).any()
    assert not ground_plane_ransac(np.zeros((2, 3))).any()


@pytest.mark.parametrize("heading", [0.0, 0.4, 1.3, 2.5, -0.7])
def test_fit_box(heading):
    rng = np.random.default_rng(1)
    box = np.array([3.0, -2.0, 0.5, 4.0, 1.8, 1.5, heading])
    inside = rng.uniform(-0.5, 0.5, (4000, 3)) * box[3:6]
    c, s = math.cos(heading), math.sin(heading)
    pts = np.column_stack([box[0] + inside[:, 0] * c - inside[:, 1] * s,
                           box[1] + inside[:, 0] * s + inside[:, 1] * c, box[2] + inside[:, 2]])
    for method, tol in (("min_area", 0.05), ("pca", 0.1)):
        got = fit_box(pts, method)
        np.testing.assert_allclose(got[:6], box[:6], atol=tol * 2)
        dh = (got[6] - heading) % np.pi
        assert min(dh, np.pi - dh) < math.radians(2 if method == "min_area" else 5), method
        assert 0 <= got[6] < np.pi
    one = fit_box(np.array([[1.0, 2.0, 3.0]]), min_extent=0.1)
    np.testing.assert_allclose(one, [1, 2, 3, 0.1, 0.1, 0.1, 0.0])
    with pytest.raises(ValueError, match="at least one point"):
        fit_box(np.zeros((0, 3)))


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)")
def test_real_kitti_frame():
    from fnp.data import kitti
    from fnp.seeker import KITTI_ANCHORS

    fr = kitti.load_frame(DATA / "kitti" / "avod", "000008")
    lab = fr.labels
    assert lab is not None
    keep = [i for i, n in enumerate(lab.names) if n in KITTI_ANCHORS and lab.has_3d[i]]
    res = cluster_seek(fr.points, lab.boxes2d[keep], fr.calib,
                       labels=[lab.names[i] for i in keep], config=GT2D)
    assert len(res) == len(keep) == 6
    assert res.valid.sum() >= 5
    iou = np.diag(fnp.iou_bev(res.boxes, lab.boxes[keep].astype(np.float32)))
    assert (iou[res.valid] > 0.3).sum() >= 4, iou
