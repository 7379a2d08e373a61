"""crop_frustum against the numpy oracle, and its half-open / near-plane rules."""

from __future__ import annotations

import numpy as np
import oracles
import pytest
from conftest import SEEDS, camera_points, make_calib, random_rects, simple_calib

import fnp


def assert_csr_equal(got, want):
    (go, gi), (wo, wi) = got, want
    assert go.dtype == np.int64 and gi.dtype == np.int64
    np.testing.assert_array_equal(go, wo)
    np.testing.assert_array_equal(gi, wi)


def assert_crop_matches(got, points, rects, calib, near):
    """Exact CSR agreement with the oracle, except for points within rounding (1e-3 px) of a
    decision boundary, where float32 and float64 arithmetic may legitimately differ. Indices
    must be ascending within each box."""
    offsets, idx = got
    assert offsets.dtype == np.int64 and idx.dtype == np.int64
    k = len(rects)
    assert offsets.shape == (k + 1,) and offsets[0] == 0 and offsets[-1] == len(idx)
    assert np.all(np.diff(offsets) >= 0)
    wo, wi = oracles.crop_frustum(
        points, rects, calib.lidar_to_image, calib.width, calib.height, near
    )
    amb = oracles.crop_frustum_ambiguous(
        points, rects, calib.lidar_to_image, calib.width, calib.height, near
    )
    assert amb.sum() <= max(5, 0.001 * amb.size)  # the band is thin
    for j in range(k):
        g = idx[offsets[j] : offsets[j + 1]]
        assert np.all(np.diff(g) > 0), f"box {j}: indices not strictly ascending"
        want = set(wi[wo[j] : wo[j + 1]].tolist())
        diff = set(g.tolist()) ^ want
        assert all(amb[j, i] for i in diff), f"box {j}: {sorted(diff)[:10]} differ"


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("near", [1e-5, 0.0, 2.0, 15.0])
def test_crop_matches_oracle(seed, near):
    rng = np.random.default_rng(seed)
    calib = make_calib(rng)
    pts = camera_points(rng, 5000)
    rects = random_rects(rng, 30, calib.width, calib.height)
    got = fnp.crop_frustum(pts, rects, calib, near=near)
    assert_crop_matches(got, pts, rects, calib, near)
    if near < 1:
        assert len(got[1]) > 100


def test_crop_default_near():
    rng = np.random.default_rng(3)
    calib = make_calib()
    pts = camera_points(rng, 3000)
    rects = random_rects(rng, 10)
    assert_crop_matches(fnp.crop_frustum(pts, rects, calib), pts, rects, calib, 1e-5)


def test_crop_whole_image_is_the_on_image_set():
    rng = np.random.default_rng(4)
    calib = make_calib(rng)
    pts = camera_points(rng, 4000)
    whole = np.array([[0, 0, calib.width, calib.height]], np.float32)
    offsets, idx = fnp.crop_frustum(pts, whole, calib, near=0.5)
    uvd = fnp.project_points(pts, calib).astype(np.float64)
    on = (
        (uvd[:, 2] > 0.5)
        & (uvd[:, 0] >= 0)
        & (uvd[:, 0] < calib.width)
        & (uvd[:, 1] >= 0)
        & (uvd[:, 1] < calib.height)
    )
    # project_points rounds to float32, so only compare away from the image border
    inner = (uvd[:, 0] > 1e-3) & (uvd[:, 0] < calib.width - 1e-3)
    inner &= (uvd[:, 1] > 1e-3) & (uvd[:, 1] < calib.height - 1e-3)
    got = np.zeros(len(pts), bool)
    got[idx] = True
    np.testing.assert_array_equal(got[inner], on[inner])
    assert offsets.tolist() == [0, len(idx)] and len(idx) > 200


def test_half_open_box_and_image_edges():
    calib = simple_calib()  # (u, v) = (50 - 50 y / x, 50 - 50 z / x), depth x
    pts = np.array(
        [
            [10, 0, 0],  # (50, 50)
            [-10, 0, 0],  # behind
            [10, -2, 0],  # (60, 50): on x2 -> out
            [10, 2, 0],  # (40, 50): on x1 -> in
            [10, 0, 2],  # (50, 40): on y1 -> in
            [10, 0, -2],  # (50, 60): on y2 -> out
            [20, 0, 0],  # (50, 50) again, farther
            [10, 30, 0],  # off the image
            [10, 10, 0],  # (0, 50): on the image's left edge -> in
            [10, -10, 0],  # (100, 50): on the right edge (u == W) -> out
        ],
        np.float32,
    )
    boxes = np.array(
        [[40, 40, 60, 60], [0, 0, 1, 1], [-10, 40, 5, 60], [95, 40, 120, 60]], np.float32
    )
    offsets, idx = fnp.crop_frustum(pts, boxes, calib)
    np.testing.assert_array_equal(offsets, [0, 4, 4, 5, 5])
    np.testing.assert_array_equal(idx, [0, 3, 4, 6, 8])


def test_near_is_strict():
    calib = simple_calib()
    pts = np.array([[2.0, 0, 0], [2.5, 0, 0], [3.0, 0, 0], [0.0, 0, 0]], np.float32)
    box = np.array([[0, 0, 100, 100]], np.float32)
    np.testing.assert_array_equal(fnp.crop_frustum(pts, box, calib, near=2.5)[1], [2])
    np.testing.assert_array_equal(fnp.crop_frustum(pts, box, calib, near=0.0)[1], [0, 1, 2])


def test_boxes_off_image_are_empty():
    rng = np.random.default_rng(5)
    calib = make_calib()
    pts = camera_points(rng, 2000)
    far = np.array([[-500, -500, -1, -1], [calib.width, 0, calib.width + 100, 100]], np.float32)
    offsets, idx = fnp.crop_frustum(pts, far, calib)
    np.testing.assert_array_equal(offsets, [0, 0, 0])
    assert idx.shape == (0,)


def test_overlapping_boxes_share_points():
    rng = np.random.default_rng(6)
    calib = make_calib()
    pts = camera_points(rng, 3000)
    r = random_rects(rng, 5)
    dup = np.concatenate([r, r])
    offsets, idx = fnp.crop_frustum(pts, dup, calib)
    for k in range(5):
        np.testing.assert_array_equal(
            idx[offsets[k] : offsets[k + 1]], idx[offsets[k + 5] : offsets[k + 6]]
        )


def test_crop_input_forms():
    rng = np.random.default_rng(7)
    calib = make_calib(rng)
    pts = camera_points(rng, 3000, channels=3)
    rects = random_rects(rng, 12)
    ref = fnp.crop_frustum(np.ascontiguousarray(pts[:, :3]), rects, calib)
    wide = np.zeros((3000, 8), np.float32)
    wide[:, 2:8] = pts
    for view in (
        pts,
        wide[:, 2:8],
        np.asfortranarray(pts),
        pts.astype(np.float64),
        pts.astype(">f4"),
        pts[:, :3],
    ):
        assert_csr_equal(fnp.crop_frustum(view, rects, calib), ref)
    noisy = pts.copy()
    noisy[:, 3:] = np.nan  # extra channels are not looked at
    assert_csr_equal(fnp.crop_frustum(noisy, rects, calib), ref)
    wr = np.zeros((12, 6), np.float32)
    wr[:, 1:5] = rects
    for bview in (wr[:, 1:5], np.asfortranarray(rects), rects.astype(np.float64), rects.tolist()):
        assert_csr_equal(fnp.crop_frustum(pts, bview, calib), ref)
    # reversed point order: same point sets, indices mapped through the reversal
    ro, ri = fnp.crop_frustum(pts[::-1], rects, calib)
    np.testing.assert_array_equal(ro, ref[0])
    for k in range(12):
        np.testing.assert_array_equal(
            np.sort(2999 - ri[ro[k] : ro[k + 1]]), ref[1][ref[0][k] : ref[0][k + 1]]
        )
    p64 = pts.astype(np.float64) + 1e-9
    r64 = rects.astype(np.float64) + 1e-7
    assert_csr_equal(
        fnp.crop_frustum(p64, r64, calib),
        fnp.crop_frustum(p64.astype(np.float32), r64.astype(np.float32), calib),
    )


def test_crop_empty():
    calib = make_calib()
    rects = random_rects(np.random.default_rng(0), 3)
    o, i = fnp.crop_frustum(np.zeros((0, 4), np.float32), rects, calib)
    np.testing.assert_array_equal(o, [0, 0, 0, 0])
    assert i.shape == (0,) and i.dtype == np.int64 and o.dtype == np.int64
    o, i = fnp.crop_frustum(
        camera_points(np.random.default_rng(0), 100), np.zeros((0, 4), np.float32), calib
    )
    np.testing.assert_array_equal(o, [0])
    assert i.shape == (0,) and i.dtype == np.int64 and o.dtype == np.int64
