"""project_points and project_boxes (clip and clamp modes) against the numpy oracles."""

from __future__ import annotations

import numpy as np
import oracles
import pytest
from conftest import SEEDS, camera_boxes, camera_points, make_calib, points_near_boxes, simple_calib

import fnp


def calibs():
    yield "kitti_like", make_calib()
    for s in (1, 2, 3):
        yield f"random{s}", make_calib(np.random.default_rng(100 + s))
    yield "small_square", make_calib(np.random.default_rng(7), width=320, height=320, f=200)


CALIBS = dict(calibs())


# ---- project_points ---------------------------------------------------------------------


def assert_uvd_close(got, points, P, eps=1e-6):
    """(u, v, depth) agree with the float64 oracle to ``eps`` relative to the magnitude of the
    terms of each homogeneous coordinate: exact for a float64 kernel, and as tight as a float32
    one can be (depth error <= eps * scale_w, and u*w within eps * (scale_u + |u| scale_w))."""
    xyz = oracles.f32(points)[:, :3]
    h = oracles.homogeneous(xyz, P)
    scale = oracles.homogeneous(np.abs(xyz), np.abs(P))  # sum of |terms| per row
    w = h[:, 2]
    assert np.all(np.abs(got[:, 2] - w) <= eps * scale[:, 2])
    front = w > eps * scale[:, 2]
    behind = w <= -eps * scale[:, 2]
    assert np.isnan(got[behind, :2]).all()
    assert np.isfinite(got[front, :2]).all()
    for k in (0, 1):
        g = got[front, k].astype(np.float64)
        err = np.abs(g * w[front] - h[front, k])
        assert np.all(err <= eps * (scale[front, k] + np.abs(g) * scale[front, 2]))
    return front, behind


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("cname", list(CALIBS))
def test_project_points_matches_oracle(seed, cname):
    calib = CALIBS[cname]
    pts = camera_points(np.random.default_rng(seed), 3000)
    got = fnp.project_points(pts, calib)
    assert got.shape == (3000, 3) and got.dtype == np.float32
    front, behind = assert_uvd_close(got, pts, calib.lidar_to_image)
    assert behind.sum() > 100 and front.sum() > 1000
    assert np.isfinite(got[:, 2]).all()  # depth is reported for every point, behind ones too
    # on-image points are accurate to a millipixel
    want = oracles.project_points(pts, calib.lidar_to_image)
    on = front & (want[:, 2] > 1) & (np.abs(want[:, 0]) < 2e3) & (np.abs(want[:, 1]) < 2e3)
    np.testing.assert_allclose(got[on, :2], want[on, :2], rtol=0, atol=1e-3)


def test_project_points_depth_is_camera_z():
    calib = make_calib(np.random.default_rng(3))
    pts = camera_points(np.random.default_rng(3), 500)
    cam = pts[:, :3].astype(np.float64) @ calib.lidar_to_cam[:3, :3].T + calib.lidar_to_cam[:3, 3]
    np.testing.assert_allclose(
        fnp.project_points(pts, calib)[:, 2], cam[:, 2], rtol=1e-6, atol=1e-5
    )


def test_project_points_simple_values():
    calib = simple_calib()
    pts = np.array([[10, 0, 0], [10, -2, 0], [10, 0, 1], [-1, 0, 0], [0, 3, 0]], np.float32)
    got = fnp.project_points(pts, calib)
    np.testing.assert_array_equal(got[0], [50, 50, 10])
    np.testing.assert_array_equal(got[1], [60, 50, 10])  # -y is right in the image
    np.testing.assert_array_equal(got[2], [50, 45, 10])  # +z is up
    assert np.isnan(got[3, :2]).all() and got[3, 2] == -1
    assert np.isnan(got[4, :2]).all() and got[4, 2] == 0  # depth exactly 0 is "behind"


def test_project_points_unproject_roundtrip():
    calib = make_calib(np.random.default_rng(4))
    pts = camera_points(np.random.default_rng(4), 1000)
    uvd = fnp.project_points(pts, calib).astype(np.float64)
    front = uvd[:, 2] > 1.0
    back = calib.unproject(uvd[front, 0], uvd[front, 1], uvd[front, 2])
    np.testing.assert_allclose(back, pts[front, :3], atol=5e-3)


def test_project_points_inputs_forms():
    calib = make_calib(np.random.default_rng(5))
    rng = np.random.default_rng(5)
    pts = camera_points(rng, 1000, channels=4)
    ref = fnp.project_points(np.ascontiguousarray(pts[:, :3]), calib)
    np.testing.assert_array_equal(fnp.project_points(pts, calib), ref)  # extra channels
    wide = np.zeros((1000, 9), np.float32)
    wide[:, 1:8] = pts
    for view in (
        wide[:, 1:8],
        np.asfortranarray(pts),
        pts.astype(np.float64),
        pts.astype(">f4"),
        pts[:, :3],
    ):
        np.testing.assert_array_equal(fnp.project_points(view, calib), ref)
    np.testing.assert_array_equal(fnp.project_points(pts[::-3], calib), ref[::-3])
    p64 = pts.astype(np.float64) + 1e-9
    np.testing.assert_array_equal(
        fnp.project_points(p64, calib), fnp.project_points(p64.astype(np.float32), calib)
    )


def test_project_points_empty():
    out = fnp.project_points(np.zeros((0, 4), np.float32), make_calib())
    assert out.shape == (0, 3) and out.dtype == np.float32


# ---- project_boxes ----------------------------------------------------------------------


def _check_boxes(boxes, calib, mode, near=0.1):
    if mode == "clip":
        rects, vis = fnp.project_boxes(boxes, calib, mode=mode, near=near)
    else:
        rects, vis = fnp.project_boxes(boxes, calib, mode=mode)
    assert rects.shape == (len(boxes), 4) and rects.dtype == np.float32
    assert vis.shape == (len(boxes),) and vis.dtype == np.bool_
    want_r, want_v = oracles.project_boxes(
        boxes, calib.lidar_to_image, calib.width, calib.height, mode, near
    )
    np.testing.assert_array_equal(vis, want_v)
    np.testing.assert_allclose(rects, want_r, rtol=1e-6, atol=1e-3)
    assert not rects[~vis].any()  # invisible boxes get an all-zero rectangle
    r = rects[vis]
    assert np.all((r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1]))
    assert np.all((r[:, [0, 2]] >= 0) & (r[:, [0, 2]] <= calib.width))
    assert np.all((r[:, [1, 3]] >= 0) & (r[:, [1, 3]] <= calib.height))
    return rects, vis


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("cname", list(CALIBS))
@pytest.mark.parametrize("mode", ["clip", "clamp"])
def test_project_boxes_matches_oracle(seed, cname, mode):
    boxes = camera_boxes(np.random.default_rng(seed), 200)
    rects, vis = _check_boxes(boxes, CALIBS[cname], mode)
    assert vis.sum() > 10 and (~vis).sum() > 10  # both kinds occur


@pytest.mark.parametrize("near", [1e-3, 0.1, 1.0, 5.0])
def test_project_boxes_clip_near_matches_oracle(near):
    boxes = camera_boxes(np.random.default_rng(17), 300)
    _check_boxes(boxes, make_calib(np.random.default_rng(17)), "clip", near)


def test_clip_equals_clamp_for_boxes_in_front():
    # with every corner in front of the near plane the two modes agree
    calib = make_calib(np.random.default_rng(9))
    boxes = camera_boxes(np.random.default_rng(9), 400)
    depth = oracles.homogeneous(oracles.corners(boxes), calib.lidar_to_image)[..., 2]
    front = depth.min(axis=1) > 0.1
    assert front.sum() > 100
    rc, vc = fnp.project_boxes(boxes[front], calib, "clip")
    rm, vm = fnp.project_boxes(boxes[front], calib, "clamp")
    np.testing.assert_array_equal(vc, vm)
    np.testing.assert_allclose(rc, rm, atol=1e-3)


def test_clip_rect_contains_every_visible_part_of_the_box():
    # sample the box volume densely: every sample in front of the near plane projects into
    # the clip-mode rectangle (after clipping to the image)
    calib = make_calib(np.random.default_rng(10))
    rng = np.random.default_rng(10)
    boxes = camera_boxes(rng, 60)
    rects, vis = fnp.project_boxes(boxes, calib, "clip", near=0.1)
    P = calib.lidar_to_image
    for b, r, v in zip(boxes.astype(np.float64), rects, vis, strict=True):
        local = rng.uniform(-0.5, 0.5, (4000, 3)) * b[3:6]
        c, s = np.cos(b[6]), np.sin(b[6])
        xyz = np.column_stack(
            [
                b[0] + local[:, 0] * c - local[:, 1] * s,
                b[1] + local[:, 0] * s + local[:, 1] * c,
                b[2] + local[:, 2],
            ]
        )
        h = oracles.homogeneous(xyz, P)
        ok = h[:, 2] >= 0.1
        u = np.clip(h[ok, 0] / h[ok, 2], 0, calib.width)
        w = np.clip(h[ok, 1] / h[ok, 2], 0, calib.height)
        on = (u > 0) & (u < calib.width) & (w > 0) & (w < calib.height)
        if on.any():
            assert v
            assert u.min() >= r[0] - 1e-3 and u.max() <= r[2] + 1e-3
            assert w.min() >= r[1] - 1e-3 and w.max() <= r[3] + 1e-3


def test_box_straddling_the_camera_clip_vs_clamp():
    calib = simple_calib()
    around = np.array([[0.5, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]], np.float32)
    r, v = fnp.project_boxes(around, calib, "clip", near=0.1)
    assert v[0]
    np.testing.assert_allclose(r[0], [0, 0, 100, 100])  # covers the whole image, no inflation
    r, v = fnp.project_boxes(around, calib, "clamp")
    # corners at depth 2.5 land on 30 / 70; the behind-camera corners are squeezed to 0
    assert v[0]
    np.testing.assert_allclose(r[0], [0, 0, 70, 70], atol=1e-4)


def test_box_centred_in_front():
    calib = simple_calib()
    r, v = fnp.project_boxes(np.array([[10.0, 0, 0, 2, 2, 2, 0]], np.float32), calib)
    e = 50 / 9  # nearest face at depth 9
    assert v[0]
    np.testing.assert_allclose(r[0], [50 - e, 50 - e, 50 + e, 50 + e], atol=1e-4)


@pytest.mark.parametrize("mode", ["clip", "clamp"])
def test_invisible_boxes(mode):
    calib = simple_calib()
    boxes = np.array(
        [
            [-10.0, 0, 0, 2, 2, 2, 0],  # behind the camera
            [10.0, 100.0, 0, 2, 2, 2, 0],  # in front, far off to the left
            [10.0, 0, -100.0, 2, 2, 2, 0.3],  # far below
        ],
        np.float32,
    )
    r, v = fnp.project_boxes(boxes, calib, mode)
    assert not v.any()
    assert not r.any()


def test_box_between_camera_and_near_plane():
    calib = simple_calib()
    tiny = np.array([[0.3, 0, 0, 0.1, 0.1, 0.1, 0]], np.float32)  # depth 0.25 .. 0.35
    r, v = fnp.project_boxes(tiny, calib, "clip", near=0.5)
    assert not v[0] and not r.any()
    r, v = fnp.project_boxes(tiny, calib, "clip", near=0.1)
    assert v[0]
    r, v = fnp.project_boxes(tiny, calib, "clamp")
    assert v[0]


def test_project_boxes_inputs_forms():
    calib = make_calib(np.random.default_rng(2))
    boxes = camera_boxes(np.random.default_rng(2), 100)
    ref = fnp.project_boxes(boxes, calib)
    wide = np.zeros((100, 9), np.float32)
    wide[:, 1:8] = boxes
    for view in (
        wide[:, 1:8],
        np.asfortranarray(boxes),
        boxes.astype(np.float64),
        boxes.astype(">f4"),
        boxes.tolist(),
    ):
        got = fnp.project_boxes(view, calib)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
    got = fnp.project_boxes(boxes[::-2], calib)
    np.testing.assert_array_equal(got[0], ref[0][::-2])
    b64 = boxes.astype(np.float64) + 1e-9
    for mode in ("clip", "clamp"):
        a = fnp.project_boxes(b64, calib, mode)
        b = fnp.project_boxes(b64.astype(np.float32), calib, mode)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("mode", ["clip", "clamp"])
def test_project_boxes_empty(mode):
    r, v = fnp.project_boxes(np.zeros((0, 7), np.float32), make_calib(), mode)
    assert r.shape == (0, 4) and r.dtype == np.float32
    assert v.shape == (0,) and v.dtype == np.bool_


def test_points_in_a_box_project_into_its_rect():
    # cross-kernel consistency: points_in_boxes_indices + project_points vs project_boxes
    rng = np.random.default_rng(21)
    calib = make_calib(rng)
    boxes = camera_boxes(rng, 80)
    pts = points_near_boxes(rng, boxes, 20000, xy=40)
    offsets, idx = fnp.points_in_boxes_indices(pts, boxes)
    uvd = fnp.project_points(pts, calib)
    rects, vis = fnp.project_boxes(boxes, calib, "clip", near=0.1)
    checked = 0
    for m in range(len(boxes)):
        q = uvd[idx[offsets[m] : offsets[m + 1]]]
        q = q[
            (q[:, 2] > 0.1)
            & (q[:, 0] >= 0)
            & (q[:, 0] < calib.width)
            & (q[:, 1] >= 0)
            & (q[:, 1] < calib.height)
        ]
        if len(q):
            assert vis[m]
            r = rects[m]
            assert np.all((q[:, 0] >= r[0] - 1e-2) & (q[:, 0] <= r[2] + 1e-2))
            assert np.all((q[:, 1] >= r[1] - 1e-2) & (q[:, 1] <= r[3] + 1e-2))
            checked += len(q)
    assert checked > 500


@pytest.mark.parametrize("mode", ["clip", "clamp"])
def test_far_boxes_match_oracle(mode):
    # depths beyond the clamp variant's 1e5 cap and far-off, huge boxes
    rng = np.random.default_rng(33)
    boxes = camera_boxes(rng, 60)
    boxes[:20, 0] = rng.uniform(5e4, 5e6, 20)
    boxes[:20, 1] = rng.uniform(-5e3, 5e3, 20)
    boxes[20:30, 3:6] = rng.uniform(100, 1e4, (10, 3))
    _check_boxes(boxes, make_calib(rng), mode)
