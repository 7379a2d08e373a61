"""box_corners, points_in_boxes, points_in_boxes_indices against the numpy oracles."""

from __future__ import annotations

import numpy as np
import oracles
import pytest
from conftest import SEEDS, points_near_boxes, random_boxes, scene

import fnp


def assert_csr_equal(got, want):
    (go, gi), (wo, wi) = got, want
    assert go.dtype == np.int64 and gi.dtype == np.int64
    np.testing.assert_array_equal(go, wo)
    np.testing.assert_array_equal(gi, wi)


# ---- corners ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_corners_match_oracle(seed):
    boxes = random_boxes(np.random.default_rng(seed), 200, xy=50)
    got = fnp.box_corners(boxes)
    assert got.shape == (200, 8, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, oracles.corners(boxes), rtol=0, atol=2e-5)


def test_corner_order_is_openpcdet():
    # heading 0: corner k = centre + signs * half-size, signs from the package docstring
    b = np.array([[10.0, 20.0, 1.0, 4.0, 2.0, 1.5, 0.0]], np.float32)
    c = fnp.box_corners(b)[0]
    half = np.array([2.0, 1.0, 0.75])
    signs = [(1, 1, -1), (1, -1, -1), (-1, -1, -1), (-1, 1, -1)]
    signs += [(sx, sy, 1) for sx, sy, _ in signs]
    want = np.array([10.0, 20.0, 1.0]) + np.array(signs) * half
    np.testing.assert_allclose(c, want, atol=1e-6)


def test_corners_heading_rotates_counter_clockwise():
    # a 4 x 2 box turned by +90 degrees: its length now runs along +y
    b = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, np.pi / 2]], np.float32)
    c = fnp.box_corners(b)[0]
    # corner 0 = R(90) (2, 1, -1) = (-1, 2, -1)
    np.testing.assert_allclose(c[0], [-1.0, 2.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(c[:, 0].max() - c[:, 0].min(), 2.0, atol=1e-6)
    np.testing.assert_allclose(c[:, 1].max() - c[:, 1].min(), 4.0, atol=1e-6)


def test_corners_geometry_invariants():
    boxes = random_boxes(np.random.default_rng(7), 50)
    c = fnp.box_corners(boxes).astype(np.float64)
    # centre is the corner mean; edge lengths are dx, dy, dz
    np.testing.assert_allclose(c.mean(1), boxes[:, :3], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(c[:, 0] - c[:, 3], axis=1), boxes[:, 3], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(c[:, 0] - c[:, 1], axis=1), boxes[:, 4], atol=1e-4)
    np.testing.assert_allclose(c[:, 4, 2] - c[:, 0, 2], boxes[:, 5], atol=1e-4)


# ---- points in boxes --------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("margin", [0.0, 1e-5, 0.01, 0.3])
def test_counts_match_oracle(seed, margin):
    points, boxes = scene(seed)
    got = fnp.points_in_boxes(points, boxes, margin=margin)
    assert got.dtype == np.int64 and got.shape == (len(boxes),)
    np.testing.assert_array_equal(got, oracles.points_in_boxes(points, boxes, margin))
    assert got.sum() > 0  # the scene puts points into boxes


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("margin", [0.0, 0.01])
def test_indices_match_oracle(seed, margin):
    points, boxes = scene(seed)
    got = fnp.points_in_boxes_indices(points, boxes, margin=margin)
    assert_csr_equal(got, oracles.points_in_boxes_indices(points, boxes, margin))
    offsets, idx = got
    assert offsets.shape == (len(boxes) + 1,) and offsets[0] == 0
    # ascending within each box, and the counts agree with points_in_boxes
    for m in range(len(boxes)):
        assert np.all(np.diff(idx[offsets[m] : offsets[m + 1]]) > 0)
    np.testing.assert_array_equal(np.diff(offsets), fnp.points_in_boxes(points, boxes, margin))


@pytest.mark.parametrize("m", [1, 3, 15, 16, 17, 100, 400])
def test_counts_both_parallel_paths(m):
    # few boxes (parallel over point tiles) and many boxes (parallel over box chunks)
    # both agree with the oracle, with N spanning several 2048-point tiles plus a remainder
    rng = np.random.default_rng(m)
    boxes = random_boxes(rng, m, xy=10)
    points = points_near_boxes(rng, boxes, 3 * 2048 + 77, xy=10)
    np.testing.assert_array_equal(
        fnp.points_in_boxes(points, boxes, 0.01), oracles.points_in_boxes(points, boxes, 0.01)
    )


def test_inside_rule_on_faces():
    # |z - cz| <= dz/2 (closed), |x'| < dx/2 + margin (open), |y'| < dy/2 + margin (open)
    box = np.array([[0.0, 0.0, 0.0, 2.0, 4.0, 2.0, 0.0]], np.float32)
    pts = np.array(
        [
            [0.0, 0.0, 1.0],  # on the top face: inside
            [0.0, 0.0, -1.0],  # on the bottom face: inside
            [1.0, 0.0, 0.0],  # on the +x face: outside
            [-1.0, 0.0, 0.0],  # on the -x face: outside
            [0.0, 2.0, 0.0],  # on the +y face: outside
            [0.5, 1.5, 0.5],  # strictly inside
            [0.0, 0.0, 1.001],  # just above
        ],
        np.float32,
    )
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, box), [3])
    _, idx = fnp.points_in_boxes_indices(pts, box)
    np.testing.assert_array_equal(idx, [0, 1, 5])
    # the margin opens the x and y faces but not z
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, box, margin=0.01), [6])
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, box, margin=0.1), [6])


def test_rotated_box_and_double_counting():
    boxes = np.array(
        [[0, 0, 0, 4.0, 1.0, 1.0, np.pi / 2], [0, 0, 0, 4.0, 1.0, 1.0, 0.0]], np.float32
    )
    pts = np.array([[0.0, 1.5, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, boxes), [2, 2])
    o, i = fnp.points_in_boxes_indices(pts, boxes)
    np.testing.assert_array_equal(o, [0, 2, 4])
    np.testing.assert_array_equal(i, [0, 2, 1, 2])


def test_identical_boxes_count_the_same_points():
    points, boxes = scene(11, m=5)
    dup = np.concatenate([boxes, boxes[::-1]])
    c = fnp.points_in_boxes(points, dup)
    np.testing.assert_array_equal(c[:5], c[5:][::-1])


def test_heading_periodic():
    points, boxes = scene(12, m=20)
    turned = boxes.copy()
    turned[:, 6] += np.float32(np.pi)  # a half turn maps a box onto itself
    a = fnp.points_in_boxes(points, boxes)
    b = fnp.points_in_boxes(points, turned)
    # counts can only differ for points within float32 rounding of a face
    assert np.abs(a - b).max() <= 2


# ---- input forms ------------------------------------------------------------------------


def test_extra_channels_ignored():
    rng = np.random.default_rng(3)
    boxes = random_boxes(rng, 30)
    pts = points_near_boxes(rng, boxes, 2000, channels=5)
    want = fnp.points_in_boxes(pts[:, :3].copy(), boxes)
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, boxes), want)
    noisy = pts.copy()
    noisy[:, 3:] = rng.normal(0, 1e6, (len(pts), 5))
    np.testing.assert_array_equal(fnp.points_in_boxes(noisy, boxes), want)
    # extra channels are carried along untouched, so even a NaN there is not looked at
    noisy[::7, 4] = np.nan
    np.testing.assert_array_equal(fnp.points_in_boxes(noisy, boxes), want)
    assert_csr_equal(
        fnp.points_in_boxes_indices(noisy, boxes), fnp.points_in_boxes_indices(pts[:, :3], boxes)
    )


def _views(points: np.ndarray):
    """(name, view, contiguous copy) of several strided layouts of the same data."""
    wide = np.zeros((len(points), points.shape[1] + 3), np.float32)
    wide[:, 2 : 2 + points.shape[1]] = points
    yield "reversed", points[::-1], np.ascontiguousarray(points[::-1])
    yield "every_other_row", points[::2], np.ascontiguousarray(points[::2])
    yield "fortran", np.asfortranarray(points), np.ascontiguousarray(points)
    yield "column_subset_view", wide[:, 2 : 2 + points.shape[1]], points
    yield "xyz_only_view", points[:, :3], np.ascontiguousarray(points[:, :3])
    yield "slice_all", points[:, ::1], points
    yield "big_endian", points.astype(">f4"), points
    yield "float64", points.astype(np.float64), points
    ro = points.copy()
    ro.setflags(write=False)
    yield "read_only", ro, points


@pytest.mark.parametrize("kind", [n for n, _, _ in _views(np.zeros((4, 4), np.float32))])
def test_point_layouts_accepted(kind):
    points, boxes = scene(5, n=2500)
    view, ref = next((v, r) for n, v, r in _views(points) if n == kind)
    np.testing.assert_array_equal(fnp.points_in_boxes(view, boxes), fnp.points_in_boxes(ref, boxes))
    assert_csr_equal(
        fnp.points_in_boxes_indices(view, boxes), fnp.points_in_boxes_indices(ref, boxes)
    )
    # and the oracle agrees on the reference
    np.testing.assert_array_equal(
        fnp.points_in_boxes(ref, boxes), oracles.points_in_boxes(ref, boxes)
    )


BOX_LAYOUTS = [n for n, _, _ in _views(np.zeros((4, 7), np.float32)) if n != "xyz_only_view"]


@pytest.mark.parametrize("kind", BOX_LAYOUTS)
def test_box_layouts_accepted(kind):
    points, boxes = scene(6, m=30)
    view, ref = next((v, r) for n, v, r in _views(boxes) if n == kind)
    np.testing.assert_array_equal(
        fnp.points_in_boxes(points, view), fnp.points_in_boxes(points, ref)
    )
    np.testing.assert_array_equal(fnp.box_corners(view), fnp.box_corners(ref))


def test_float64_input_equals_float32_rounding():
    rng = np.random.default_rng(8)
    boxes64 = random_boxes(rng, 40, dtype=np.float64) + rng.normal(0, 1e-9, (40, 7))
    pts64 = points_near_boxes(rng, boxes64.astype(np.float32), 3000).astype(np.float64)
    pts64 += rng.normal(0, 1e-9, pts64.shape)
    b32, p32 = boxes64.astype(np.float32), pts64.astype(np.float32)
    np.testing.assert_array_equal(
        fnp.points_in_boxes(pts64, boxes64), fnp.points_in_boxes(p32, b32)
    )
    assert_csr_equal(
        fnp.points_in_boxes_indices(pts64, boxes64), fnp.points_in_boxes_indices(p32, b32)
    )
    np.testing.assert_array_equal(fnp.box_corners(boxes64), fnp.box_corners(b32))


def test_lists_and_ints_accepted():
    boxes = [[0, 0, 0, 2, 2, 2, 0]]
    pts = [[0, 0, 0], [5, 5, 5], [0.5, 0.5, 0.5]]
    np.testing.assert_array_equal(fnp.points_in_boxes(pts, boxes), [2])
    np.testing.assert_array_equal(fnp.points_in_boxes(np.array(pts, np.int64), boxes), [2])


# ---- empty ------------------------------------------------------------------------------


def test_empty_inputs():
    boxes = random_boxes(np.random.default_rng(0), 3)
    pts = np.zeros((0, 4), np.float32)
    c = fnp.points_in_boxes(pts, boxes)
    assert c.shape == (3,) and c.dtype == np.int64 and not c.any()
    o, i = fnp.points_in_boxes_indices(pts, boxes)
    np.testing.assert_array_equal(o, [0, 0, 0, 0])
    assert i.shape == (0,) and i.dtype == np.int64 and o.dtype == np.int64

    no_boxes = np.zeros((0, 7), np.float32)
    pts = np.ones((10, 3), np.float32)
    c = fnp.points_in_boxes(pts, no_boxes)
    assert c.shape == (0,) and c.dtype == np.int64
    o, i = fnp.points_in_boxes_indices(pts, no_boxes)
    np.testing.assert_array_equal(o, [0])
    assert i.shape == (0,) and o.dtype == np.int64 and i.dtype == np.int64
    assert fnp.points_in_boxes(np.zeros((0, 3)), no_boxes).shape == (0,)

    corners = fnp.box_corners(no_boxes)
    assert corners.shape == (0, 8, 3) and corners.dtype == np.float32


@pytest.mark.parametrize("seed", SEEDS)
def test_counts_bit_exact_on_faces(seed):
    # points placed on the faces, edges and corners of rotated boxes, where float32 rounding
    # decides in or out: the kernel must reproduce OpenPCDet's float32 arithmetic exactly
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, 64, xy=30)
    b = boxes.astype(np.float64)
    k = 4000
    which = rng.integers(0, len(b), k)
    local = rng.uniform(-0.5, 0.5, (k, 3))
    # snap one or two coordinates onto a face (+-1/2) or just beside it
    for axis in range(3):
        snap = rng.uniform(size=k) < 0.5
        side = rng.choice([-0.5, 0.5], k)
        local[snap, axis] = side[snap] * (1 + rng.choice([0.0, 1e-7, -1e-7], snap.sum()))
    local *= b[which, 3:6]
    c, s = np.cos(b[which, 6]), np.sin(b[which, 6])
    pts = np.column_stack(
        [
            b[which, 0] + local[:, 0] * c - local[:, 1] * s,
            b[which, 1] + local[:, 0] * s + local[:, 1] * c,
            b[which, 2] + local[:, 2],
        ]
    ).astype(np.float32)
    for margin in (0.0, 1e-5, 0.01):
        np.testing.assert_array_equal(
            fnp.points_in_boxes(pts, boxes, margin), oracles.points_in_boxes(pts, boxes, margin)
        )
        assert_csr_equal(
            fnp.points_in_boxes_indices(pts, boxes, margin),
            oracles.points_in_boxes_indices(pts, boxes, margin),
        )
