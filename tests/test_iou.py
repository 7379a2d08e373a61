"""iou_2d, iou_bev, iou_3d against numpy/shapely oracles; hypothesis properties; NMS."""

from __future__ import annotations

import numpy as np
import oracles
import pytest
from conftest import SEEDS, box_arrays, random_boxes, random_rects, rect_arrays, rot_z
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp

HYP = settings(max_examples=60, deadline=None)


def clustered_boxes(rng, m, spread=3.0):
    """Boxes packed into a small area, so most pairs overlap."""
    return random_boxes(rng, m, xy=spread, size=(0.5, 4.0))


# ---- oracle agreement -------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_iou_2d_matches_oracle(seed):
    rng = np.random.default_rng(seed)
    a, b = random_rects(rng, 50, 300, 200), random_rects(rng, 70, 300, 200)
    got = fnp.iou_2d(a, b)
    assert got.shape == (50, 70) and got.dtype == np.float32
    want = oracles.iou_2d(a, b)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert (want > 0).sum() > 50  # the sets overlap


@pytest.mark.parametrize("seed", SEEDS)
def test_iou_bev_matches_shapely(seed):
    rng = np.random.default_rng(seed)
    a, b = clustered_boxes(rng, 40), clustered_boxes(rng, 50)
    got = fnp.iou_bev(a, b)
    assert got.shape == (40, 50) and got.dtype == np.float32
    want = oracles.iou_bev(a, b)
    assert np.abs(got - want).max() <= 1e-5
    assert (want > 0.05).sum() > 100


@pytest.mark.parametrize("seed", SEEDS)
def test_iou_3d_matches_shapely(seed):
    rng = np.random.default_rng(seed)
    a, b = clustered_boxes(rng, 40), clustered_boxes(rng, 50)
    got = fnp.iou_3d(a, b)
    assert got.shape == (40, 50) and got.dtype == np.float32
    want = oracles.iou_3d(a, b)
    assert np.abs(got - want).max() <= 1e-5
    assert (want > 0.05).sum() > 50


def test_iou_sparse_scene_matches_shapely():
    # mostly far-apart boxes (the circumscribed-circle rejection path) plus a few overlaps
    rng = np.random.default_rng(99)
    a = random_boxes(rng, 120, xy=60)
    b = np.concatenate([random_boxes(rng, 100, xy=60), a[:20] + np.float32(0.3)])
    assert np.abs(fnp.iou_bev(a, b) - oracles.iou_bev(a, b)).max() <= 1e-5
    assert np.abs(fnp.iou_3d(a, b) - oracles.iou_3d(a, b)).max() <= 1e-5


def test_3d_iou_equals_bev_iou_for_equal_z_ranges():
    rng = np.random.default_rng(4)
    a, b = clustered_boxes(rng, 30), clustered_boxes(rng, 30)
    b[:, 2], b[:, 5] = a[0, 2], a[0, 5]
    a[:, 2], a[:, 5] = a[0, 2], a[0, 5]
    np.testing.assert_allclose(fnp.iou_3d(a, b), fnp.iou_bev(a, b), atol=2e-6)


# ---- special pairs ----------------------------------------------------------------------


def _one(f, a, b):
    return float(f(np.array([a], np.float32), np.array([b], np.float32))[0, 0])


SQUARE = [0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]


@pytest.mark.parametrize(
    ("b", "bev", "d3"),
    [
        (SQUARE, 1.0, 1.0),  # identical
        ([2.0, 0, 0, 2, 2, 2, 0], 0.0, 0.0),  # touching along x
        ([0, -2.0, 0, 2, 2, 2, 0], 0.0, 0.0),  # touching along y
        ([2.0, 2.0, 0, 2, 2, 2, 0], 0.0, 0.0),  # touching at a corner
        ([0, 0, 2.0, 2, 2, 2, 0], 1.0, 0.0),  # stacked: touching top/bottom faces
        ([10.0, 0, 0, 2, 2, 2, 0], 0.0, 0.0),  # disjoint
        ([3.0, 0, 0, 2, 2, 2, 0.7], 0.0, 0.0),  # disjoint, close, rotated
        ([0, 0, 0, 1, 1, 1, 0], 0.25, 0.125),  # nested
        ([0.1, -0.1, 0.1, 1, 1, 1, 1.0], 0.25, 0.125),  # nested, rotated
        ([1.0, 0, 1.0, 2, 2, 2, 0], 2 / 6, 2 / 14),  # half shift in x and z
        ([0, 0, 0, 2, 2, 2, np.pi], 1.0, 1.0),  # a half turn is the same box
        ([0, 0, 0, 2, 2, 2, np.pi / 2], 1.0, 1.0),  # a square turned by 90 degrees
        ([0, 0, 0, 4, 1, 2, 0], 2 / 6, 2 / 6),  # cross: 2x2 and 4x1 share 2x1
    ],
)
def test_special_pairs(b, bev, d3):
    for f, want in ((fnp.iou_bev, bev), (fnp.iou_3d, d3)):
        assert _one(f, SQUARE, b) == pytest.approx(want, abs=2e-6)
        assert _one(f, b, SQUARE) == pytest.approx(want, abs=2e-6)


def test_square_and_itself_turned_45_degrees():
    # intersection is a regular octagon of area 2 (sqrt 2 - 1) for a unit square
    a = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]
    b = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, np.pi / 4]
    oct_area = 2 * (np.sqrt(2) - 1)
    want = oct_area / (2 - oct_area)
    assert _one(fnp.iou_bev, a, b) == pytest.approx(want, abs=1e-6)
    assert _one(fnp.iou_3d, a, b) == pytest.approx(want, abs=1e-6)
    # touching at a vertex: the 45-degree square's corner on the other's edge
    c = [0.5 + np.sqrt(0.5), 0.0, 0.0, 1.0, 1.0, 1.0, np.pi / 4]
    assert _one(fnp.iou_bev, a, c) == pytest.approx(0.0, abs=1e-6)


def test_far_away_boxes_exact_zero():
    a = random_boxes(np.random.default_rng(0), 10, xy=5)
    b = a.copy()
    b[:, 0] += 100
    assert not fnp.iou_bev(a, b).any()
    assert not fnp.iou_3d(a, b).any()


# ---- hypothesis properties --------------------------------------------------------------


@HYP
@given(box_arrays(), box_arrays())
def test_bev_and_3d_symmetric_and_in_range(a, b):
    for f in (fnp.iou_bev, fnp.iou_3d):
        ab, ba = f(a, b), f(b, a)
        assert ab.shape == (len(a), len(b))
        assert np.all((ab >= 0) & (ab <= 1))
        np.testing.assert_allclose(ab, ba.T, rtol=0, atol=1e-6)
    np.testing.assert_array_less(fnp.iou_3d(a, b) - 1e-6, 1.0)


@HYP
@given(box_arrays(max_size=8))
def test_self_iou_is_one(a):
    for f in (fnp.iou_bev, fnp.iou_3d):
        np.testing.assert_allclose(np.diag(f(a, a)), 1.0, rtol=0, atol=1e-6)


@HYP
@given(box_arrays(), box_arrays())
def test_bev_matches_shapely_hypothesis(a, b):
    assert np.abs(fnp.iou_bev(a, b) - oracles.iou_bev(a, b)).max() <= 1e-5
    assert np.abs(fnp.iou_3d(a, b) - oracles.iou_3d(a, b)).max() <= 1e-5


def _transform(boxes, theta, t):
    """Rotate about z by theta (around the origin) and translate by t (3,)."""
    b = boxes.astype(np.float64)
    out = b.copy()
    out[:, :3] = b[:, :3] @ rot_z(theta).T + t
    out[:, 6] = b[:, 6] + theta
    return out.astype(np.float32)


@HYP
@given(
    box_arrays(max_size=5),
    box_arrays(max_size=5),
    st.floats(-np.pi, np.pi),
    st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-3, 3)),
)
def test_rigid_motion_invariance(a, b, theta, t):
    # float32 rounding of the moved centres (|c| <= ~30 m -> ~2e-6 m) and headings bounds the
    # change; with sizes >= 0.2 m the IoU moves by far less than 1e-4
    ta, tb = _transform(a, theta, np.array(t)), _transform(b, theta, np.array(t))
    for f in (fnp.iou_bev, fnp.iou_3d):
        np.testing.assert_allclose(f(ta, tb), f(a, b), rtol=0, atol=1e-4)


@HYP
@given(rect_arrays(), rect_arrays())
def test_iou_2d_properties(a, b):
    ab = fnp.iou_2d(a, b)
    assert ab.shape == (len(a), len(b))
    assert np.all((ab >= 0) & (ab <= 1))
    np.testing.assert_allclose(ab, fnp.iou_2d(b, a).T, rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.diag(fnp.iou_2d(a, a)), 1.0, atol=1e-7)
    np.testing.assert_allclose(ab, oracles.iou_2d(a, b), rtol=0, atol=1e-6)
    shift = np.float32([7.0, -3.0, 7.0, -3.0])  # exact in float32 for these magnitudes
    np.testing.assert_allclose(fnp.iou_2d(a + shift, b + shift), ab, atol=1e-5)


def test_iou_2d_special_pairs():
    a = np.array([[0, 0, 2, 2]], np.float32)
    b = np.array(
        [[0, 0, 2, 2], [2, 0, 4, 2], [1, 0, 3, 2], [0.5, 0.5, 1.5, 1.5], [10, 10, 11, 11]],
        np.float32,
    )
    np.testing.assert_allclose(fnp.iou_2d(a, b)[0], [1, 0, 1 / 3, 0.25, 0], atol=1e-7)


# ---- dtypes and layouts -----------------------------------------------------------------


def test_float64_inputs_identical_to_float32():
    rng = np.random.default_rng(5)
    a64 = random_boxes(rng, 30, xy=3, dtype=np.float64) + rng.normal(0, 1e-9, (30, 7))
    b64 = random_boxes(rng, 20, xy=3, dtype=np.float64)
    a32, b32 = a64.astype(np.float32), b64.astype(np.float32)
    for f in (fnp.iou_bev, fnp.iou_3d):
        np.testing.assert_array_equal(f(a64, b64), f(a32, b32))
    r64 = random_rects(rng, 30).astype(np.float64) + 1e-9
    np.testing.assert_array_equal(
        fnp.iou_2d(r64, r64[::-1]),
        fnp.iou_2d(*(r64.astype(np.float32), r64[::-1].astype(np.float32))),
    )


def test_strided_inputs_accepted():
    rng = np.random.default_rng(6)
    a, b = clustered_boxes(rng, 30), clustered_boxes(rng, 24)
    wide = np.zeros((30, 10), np.float32)
    wide[:, 2:9] = a
    for view, ref in [
        (a[::-1], np.ascontiguousarray(a[::-1])),
        (a[::3], np.ascontiguousarray(a[::3])),
        (np.asfortranarray(a), a),
        (wide[:, 2:9], a),
        (a.astype(">f4"), a),
    ]:
        for f in (fnp.iou_bev, fnp.iou_3d):
            np.testing.assert_array_equal(f(view, b), f(ref, b))
            np.testing.assert_array_equal(f(b, view), f(b, ref))
    r = random_rects(rng, 20)
    np.testing.assert_array_equal(
        fnp.iou_2d(r[::-2], np.asfortranarray(r)), fnp.iou_2d(np.ascontiguousarray(r[::-2]), r)
    )


# ---- empty ------------------------------------------------------------------------------


@pytest.mark.parametrize("f,cols", [(fnp.iou_2d, 4), (fnp.iou_bev, 7), (fnp.iou_3d, 7)])
@pytest.mark.parametrize("na,nb", [(0, 0), (0, 3), (3, 0)])
def test_empty_iou_shapes(f, cols, na, nb):
    if cols == 4:
        one = np.array([[0, 0, 1, 1]], np.float32)
    else:
        one = np.array([[0, 0, 0, 1, 1, 1, 0]], np.float32)
    a, b = np.repeat(one, na, 0), np.repeat(one, nb, 0)
    out = f(a, b)
    assert out.shape == (na, nb), f"{f.__name__}: (Ma={na}, Mb={nb}) gave shape {out.shape}"
    assert out.dtype == np.float32


# ---- NMS --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("thr", [0.0, 0.1, 0.5, 0.7, 1.0])
def test_nms_bev_matches_oracle(seed, thr):
    rng = np.random.default_rng(seed)
    boxes = clustered_boxes(rng, 60, spread=6)
    scores = rng.uniform(0, 1, 60).astype(np.float32)
    got = fnp.nms_bev(boxes, scores, thr)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, oracles.nms(oracles.iou_bev(boxes, boxes), scores, thr))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("thr", [0.0, 0.3, 0.5, 1.0])
def test_nms_2d_matches_oracle(seed, thr):
    rng = np.random.default_rng(seed)
    boxes = random_rects(rng, 80, 300, 200)
    scores = rng.uniform(0, 1, 80).astype(np.float32)
    got = fnp.nms_2d(boxes, scores, thr)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, oracles.nms(oracles.iou_2d(boxes, boxes), scores, thr))


def test_nms_order_and_threshold_semantics():
    boxes = np.array([[0, 0, 2, 2], [0, 0, 2, 1], [5, 5, 6, 6], [0.1, 0, 2.1, 2]], np.float32)
    scores = np.array([0.2, 0.9, 0.5, 0.8], np.float32)
    # IoU(0, 1) is exactly 0.5: not suppressed at threshold 0.5 (suppress only when >)
    np.testing.assert_array_equal(fnp.nms_2d(boxes, scores, 0.5), [1, 3, 2])
    np.testing.assert_array_equal(fnp.nms_2d(boxes, scores, 0.49), [1, 3, 2])
    np.testing.assert_array_equal(fnp.nms_2d(boxes, scores, 0.4), [1, 2])
    # threshold 1 keeps everything, by descending score
    np.testing.assert_array_equal(fnp.nms_2d(boxes, scores, 1.0), [1, 3, 2, 0])
    np.testing.assert_array_equal(fnp.nms_2d(np.repeat(boxes[:1], 3, 0), [1, 2, 3], 1.0), [2, 1, 0])


def test_nms_bev_threshold_semantics():
    boxes = np.array(
        [[0, 0, 0, 2, 2, 1, 0], [0, -0.5, 0, 2, 1, 1, 0], [9, 9, 0, 1, 1, 1, 0.3]], np.float32
    )
    # IoU(0, 1) = 2 / 4 = 0.5 exactly
    assert fnp.iou_bev(boxes[:1], boxes[1:2])[0, 0] == pytest.approx(0.5, abs=1e-7)
    np.testing.assert_array_equal(fnp.nms_bev(boxes, [0.9, 0.8, 0.1], 0.5), [0, 1, 2])
    np.testing.assert_array_equal(fnp.nms_bev(boxes, [0.9, 0.8, 0.1], 0.45), [0, 2])
    np.testing.assert_array_equal(fnp.nms_bev(boxes, [0.1, 0.8, 0.9], 0.45), [2, 1])
    # BEV NMS ignores z: a box stacked on top is still suppressed
    stacked = np.array([[0, 0, 0, 2, 2, 1, 0], [0, 0, 5, 2, 2, 1, 0]], np.float32)
    np.testing.assert_array_equal(fnp.nms_bev(stacked, [0.5, 0.6], 0.5), [1])


@pytest.mark.parametrize(
    "nms,boxes",
    [
        (
            fnp.nms_2d,
            np.array([[0, 0, 1, 1], [0, 0, 1, 1], [0, 0, 1, 1], [5, 5, 6, 6]], np.float32),
        ),
        (fnp.nms_bev, np.array([[0, 0, 0, 1, 1, 1, 0]] * 3 + [[5, 5, 0, 1, 1, 1, 0]], np.float32)),
    ],
)
def test_nms_ties_keep_lower_index_first(nms, boxes):
    np.testing.assert_array_equal(nms(boxes, [0.5, 0.5, 0.5, 0.5], 0.5), [0, 3])
    np.testing.assert_array_equal(nms(boxes, [0.4, 0.5, 0.5, 0.5], 0.5), [1, 3])
    np.testing.assert_array_equal(nms(boxes, [0.5, 0.5, 0.5, 0.5], 1.0), [0, 1, 2, 3])
    np.testing.assert_array_equal(nms(boxes, [0.1, 0.7, 0.7, 0.7], 1.0), [1, 2, 3, 0])


@pytest.mark.parametrize(
    "nms,boxes",
    [
        (fnp.nms_2d, np.array([[0, 0, 1, 1], [5, 5, 6, 6]], np.float32)),
        (fnp.nms_bev, np.array([[0, 0, 0, 1, 1, 1, 0], [5, 5, 0, 1, 1, 1, 0]], np.float32)),
    ],
)
def test_nms_signed_zero_scores_are_a_tie(nms, boxes):
    # -0.0 == 0.0, so the documented tie rule (lower index first) applies
    np.testing.assert_array_equal(nms(boxes, np.array([-0.0, 0.0], np.float32), 0.5), [0, 1])


def test_nms_float64_scores_and_layouts():
    rng = np.random.default_rng(1)
    boxes = clustered_boxes(rng, 40, spread=5)
    scores = rng.uniform(0, 1, 40)
    want = fnp.nms_bev(boxes, scores.astype(np.float32), 0.3)
    np.testing.assert_array_equal(fnp.nms_bev(boxes.astype(np.float64), scores, 0.3), want)
    np.testing.assert_array_equal(
        fnp.nms_bev(np.asfortranarray(boxes), scores[:, None][:, 0], 0.3), want
    )
    rev = fnp.nms_bev(boxes[::-1], scores[::-1], 0.3)
    np.testing.assert_array_equal(39 - rev, want)


def test_nms_empty():
    out = fnp.nms_bev(np.zeros((0, 7), np.float32), np.zeros(0, np.float32), 0.5)
    assert out.shape == (0,) and out.dtype == np.int64
    out = fnp.nms_2d(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), 0.5)
    assert out.shape == (0,) and out.dtype == np.int64


@pytest.mark.parametrize("kind", ["turned", "shifted", "square_quarter_turn", "half_turn", "end"])
def test_near_degenerate_pairs_match_shapely(kind):
    # nearly coincident / parallel edges are where polygon clipping goes wrong
    rng = np.random.default_rng(42)
    n = 300
    a = random_boxes(rng, n, xy=50, size=(0.1, 6.0))
    b = a.copy()
    if kind == "turned":
        b[:, 6] += (1e-6 * rng.standard_normal(n)).astype(np.float32)
    elif kind == "shifted":
        b[:, :2] += (1e-5 * rng.standard_normal((n, 2))).astype(np.float32)
    elif kind == "square_quarter_turn":
        a[:, 4] = a[:, 3]
        b[:, 4] = b[:, 3]
        b[:, 6] += np.float32(np.pi / 2)
    elif kind == "half_turn":
        b[:, 6] += np.float32(np.pi)
    else:  # end to end along the heading: touching short sides
        b[:, 0] += b[:, 3] * np.cos(b[:, 6])
        b[:, 1] += b[:, 3] * np.sin(b[:, 6])
    for f, o in ((fnp.iou_bev, oracles.iou_bev), (fnp.iou_3d, oracles.iou_3d)):
        got, want = np.diag(f(a, b)), np.diag(o(a, b))
        assert np.abs(got - want).max() <= 1e-5
