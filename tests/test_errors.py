"""Every documented bad input raises ValueError naming the argument, what was expected and
what was got; no input, however odd, lets a Rust panic reach Python."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_calib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fnp
from fnp import _core

CALIB = make_calib()
P = CALIB.lidar_to_image
PTS = np.zeros((5, 4), np.float32)
BOX = np.array([[10.0, 0, 0, 2, 2, 2, 0]] * 3, np.float32)
R2 = np.array([[0, 0, 10, 10]] * 3, np.float32)
S3 = np.ones(3, np.float32)


def nan_at(a, row, col, value=np.nan):
    a = np.array(a, np.float64)
    a[row, col] = value
    return a


# (id, thunk, regex) ---------------------------------------------------------------------
POINTS_KERNELS = {
    "points_in_boxes": lambda p: fnp.points_in_boxes(p, BOX),
    "points_in_boxes_indices": lambda p: fnp.points_in_boxes_indices(p, BOX),
    "project_points": lambda p: fnp.project_points(p, CALIB),
    "crop_frustum": lambda p: fnp.crop_frustum(p, R2, CALIB),
    # the seek checks the points in its crop pass, the empty seek through the core
    "seek": lambda p: fnp.seek(p, R2[:1], CALIB, labels=["Car"]),
    "seek_empty": lambda p: fnp.seek(p, R2[:0], CALIB, labels=[]),
}
BOXES3D_KERNELS = {
    "points_in_boxes": ("boxes", lambda b: fnp.points_in_boxes(PTS, b)),
    "points_in_boxes_indices": ("boxes", lambda b: fnp.points_in_boxes_indices(PTS, b)),
    "box_corners": ("boxes", lambda b: fnp.box_corners(b)),
    "project_boxes": ("boxes", lambda b: fnp.project_boxes(b, CALIB)),
    "project_boxes_clamp": ("boxes", lambda b: fnp.project_boxes(b, CALIB, "clamp")),
    "iou_bev_a": ("a", lambda b: fnp.iou_bev(b, BOX)),
    "iou_bev_b": ("b", lambda b: fnp.iou_bev(BOX, b)),
    "iou_3d_a": ("a", lambda b: fnp.iou_3d(b, BOX)),
    "iou_3d_b": ("b", lambda b: fnp.iou_3d(BOX, b)),
    "nms_bev": ("boxes", lambda b: fnp.nms_bev(b, np.ones(len(np.atleast_2d(b))), 0.5)),
}
BOXES2D_KERNELS = {
    "crop_frustum": ("boxes2d", lambda r: fnp.crop_frustum(PTS, r, CALIB)),
    "iou_2d_a": ("a", lambda r: fnp.iou_2d(r, R2)),
    "iou_2d_b": ("b", lambda r: fnp.iou_2d(R2, r)),
    "nms_2d": ("boxes", lambda r: fnp.nms_2d(r, np.ones(len(np.atleast_2d(r))), 0.5)),
}


# ---- points ------------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", list(POINTS_KERNELS))
@pytest.mark.parametrize(
    ("bad", "got"),
    [
        (np.zeros((5, 2)), r"\(5, 2\)"),
        (np.zeros((5, 0)), r"\(5, 0\)"),
        (np.zeros(3), r"\(3,\)"),
        (np.zeros((0,)), r"\(0,\)"),
        (np.zeros((2, 3, 4)), r"\(2, 3, 4\)"),
        (np.float32(1.0), r"\(\)"),
    ],
)
def test_points_bad_shape(kernel, bad, got):
    with pytest.raises(ValueError, match=r"^points: expected shape \(N, 3\+C\), got " + got):
        POINTS_KERNELS[kernel](bad)


@pytest.mark.parametrize("kernel", list(POINTS_KERNELS))
@pytest.mark.parametrize(("value", "text"), [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "-inf")])
@pytest.mark.parametrize("col", [0, 1, 2])
def test_points_non_finite(kernel, value, text, col):
    bad = nan_at(np.zeros((5, 4)), 3, col, value)
    with pytest.raises(ValueError, match=rf"^points: expected finite values, got {text} in row 3"):
        POINTS_KERNELS[kernel](bad)


# ---- 3D boxes ----------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", list(BOXES3D_KERNELS))
@pytest.mark.parametrize(
    ("bad", "got"),
    [
        (np.ones((3, 6)), r"\(3, 6\)"),
        (np.ones((3, 8)), r"\(3, 8\)"),
        (np.ones(7), r"\(7,\)"),
        (np.ones((1, 3, 7)), r"\(1, 3, 7\)"),
    ],
)
def test_boxes_bad_shape(kernel, bad, got):
    name, f = BOXES3D_KERNELS[kernel]
    with pytest.raises(ValueError, match=rf"^{name}: expected shape \(M, 7\), got {got}"):
        f(bad)


@pytest.mark.parametrize("kernel", list(BOXES3D_KERNELS))
@pytest.mark.parametrize("col", range(7))
def test_boxes_non_finite(kernel, col):
    name, f = BOXES3D_KERNELS[kernel]
    with pytest.raises(ValueError, match=rf"^{name}: expected finite values, got NaN in row 2"):
        f(nan_at(BOX, 2, col))
    with pytest.raises(ValueError, match=rf"^{name}: expected finite values, got inf in row 1"):
        f(nan_at(BOX, 1, col, np.inf))


@pytest.mark.parametrize("kernel", list(BOXES3D_KERNELS))
@pytest.mark.parametrize(
    ("sizes", "text"),
    [
        ((0.0, 1.0, 1.0), r"\(0, 1, 1\)"),
        ((1.0, -1.0, 1.0), r"\(1, -1, 1\)"),
        ((1.0, 1.0, 0.0), r"\(1, 1, 0\)"),
        ((-0.5, -2.0, -3.0), r"\(-0.5, -2, -3\)"),
        ((1e-50, 1.0, 1.0), r"\(0, 1, 1\)"),  # underflows to 0 in float32
    ],
)
def test_boxes_non_positive_sizes(kernel, sizes, text):
    name, f = BOXES3D_KERNELS[kernel]
    bad = np.array(BOX, np.float64)
    bad[1, 3:6] = sizes
    with pytest.raises(
        ValueError, match=rf"^{name}: expected sizes dx, dy, dz > 0, got {text} in row 1"
    ):
        f(bad)


# ---- 2D boxes ----------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", list(BOXES2D_KERNELS))
@pytest.mark.parametrize(
    ("bad", "got"),
    [(np.ones((2, 5)), r"\(2, 5\)"), (np.ones(4), r"\(4,\)"), (np.ones((2, 3)), r"\(2, 3\)")],
)
def test_boxes2d_bad_shape(kernel, bad, got):
    name, f = BOXES2D_KERNELS[kernel]
    with pytest.raises(ValueError, match=rf"^{name}: expected shape \(K, 4\), got {got}"):
        f(bad)


@pytest.mark.parametrize("kernel", list(BOXES2D_KERNELS))
@pytest.mark.parametrize(
    ("row", "text"),
    [
        ([5, 0, 5, 1], r"\[5, 0, 5, 1\]"),  # x2 == x1
        ([6, 0, 5, 1], r"\[6, 0, 5, 1\]"),  # x2 < x1
        ([0, 2, 1, 2], r"\[0, 2, 1, 2\]"),  # y2 == y1
        ([0, 3.5, 1, 2], r"\[0, 3.5, 1, 2\]"),  # y2 < y1
    ],
)
def test_boxes2d_inverted(kernel, row, text):
    name, f = BOXES2D_KERNELS[kernel]
    bad = np.array(R2, np.float64)
    bad[2] = row
    with pytest.raises(
        ValueError, match=rf"^{name}: expected x2 > x1 and y2 > y1, got {text} in row 2"
    ):
        f(bad)


@pytest.mark.parametrize("kernel", list(BOXES2D_KERNELS))
def test_boxes2d_non_finite(kernel):
    name, f = BOXES2D_KERNELS[kernel]
    with pytest.raises(ValueError, match=rf"^{name}: expected finite values, got NaN in row 0"):
        f(nan_at(R2, 0, 2))
    with pytest.raises(ValueError, match=rf"^{name}: expected finite values, got inf in row 1"):
        f(nan_at(R2, 1, 3, np.inf))


# ---- scalar options ----------------------------------------------------------------------


@pytest.mark.parametrize("f", [fnp.points_in_boxes, fnp.points_in_boxes_indices])
@pytest.mark.parametrize(
    ("margin", "text"), [(-0.1, "-0.1"), (np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "-inf")]
)
def test_bad_margin(f, margin, text):
    with pytest.raises(ValueError, match=rf"^margin: expected a finite value >= 0, got {text}"):
        f(PTS, BOX, margin=margin)


@pytest.mark.parametrize("mode", ["CLIP", "clip ", "", "nearest"])
def test_bad_mode(mode):
    with pytest.raises(ValueError, match=rf"^mode: expected 'clip' or 'clamp', got \"{mode}\""):
        fnp.project_boxes(BOX, CALIB, mode=mode)


@pytest.mark.parametrize(
    ("near", "text"), [(0.0, "0"), (-1.0, "-1"), (np.nan, "NaN"), (np.inf, "inf")]
)
def test_bad_clip_near(near, text):
    with pytest.raises(
        ValueError, match=rf"^near: expected a positive near-plane depth, got {text}"
    ):
        fnp.project_boxes(BOX, CALIB, "clip", near=near)


@pytest.mark.parametrize(("near", "text"), [(-1e-3, "-0.001"), (np.nan, "NaN"), (np.inf, "inf")])
def test_bad_frustum_near(near, text):
    with pytest.raises(ValueError, match=rf"^near: expected a finite value >= 0, got {text}"):
        fnp.crop_frustum(PTS, R2, CALIB, near=near)


@pytest.mark.parametrize(
    "f,boxes", [(fnp.nms_bev, BOX), (fnp.nms_2d, R2)], ids=["nms_bev", "nms_2d"]
)
@pytest.mark.parametrize(("thr", "text"), [(-0.1, "-0.1"), (1.5, "1.5"), (np.nan, "NaN")])
def test_bad_threshold(f, boxes, thr, text):
    with pytest.raises(ValueError, match=rf"^threshold: expected a value in \[0, 1\], got {text}"):
        f(boxes, S3, thr)


@pytest.mark.parametrize(
    "f,boxes", [(fnp.nms_bev, BOX), (fnp.nms_2d, R2)], ids=["nms_bev", "nms_2d"]
)
def test_bad_scores(f, boxes):
    with pytest.raises(ValueError, match=r"^scores: expected shape \(3,\), got \(2,\)"):
        f(boxes, np.ones(2), 0.5)
    with pytest.raises(ValueError, match=r"^scores: expected shape \(3,\), got \(3, 1\)"):
        f(boxes, np.ones((3, 1)), 0.5)
    with pytest.raises(ValueError, match=r"^scores: expected shape \(3,\), got \(\)"):
        f(boxes, 0.5, 0.5)
    with pytest.raises(ValueError, match=r"^scores: expected finite values, got NaN"):
        f(boxes, [1.0, np.nan, 0.0], 0.5)
    with pytest.raises(ValueError, match=r"^scores: expected finite values, got -inf"):
        f(boxes, [1.0, -np.inf, 0.0], 0.5)


# ---- calibration -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call",
    [
        lambda c: fnp.project_points(PTS, c),
        lambda c: fnp.project_boxes(BOX, c),
        lambda c: fnp.crop_frustum(PTS, R2, c),
    ],
    ids=["project_points", "project_boxes", "crop_frustum"],
)
@pytest.mark.parametrize(
    ("calib", "tname"), [(P, "ndarray"), (None, "NoneType"), ({"K": 1}, "dict")]
)
def test_not_a_calib(call, calib, tname):
    with pytest.raises(ValueError, match=rf"^calib: expected an fnp.Calib, got {tname}"):
        call(calib)


CORE_CAMERA_KERNELS = {
    "project_points": lambda p: _core.project_points(PTS, p),
    "project_boxes": lambda p: _core.project_boxes(BOX, p, 100.0, 100.0),
    "crop_frustum": lambda p: _core.crop_frustum(PTS, R2, p, 100.0, 100.0),
}


@pytest.mark.parametrize("kernel", list(CORE_CAMERA_KERNELS))
def test_core_projection_matrix_errors(kernel):
    f = CORE_CAMERA_KERNELS[kernel]
    with pytest.raises(ValueError, match=r"^lidar_to_image: expected shape \(3, 4\), got \(4, 4\)"):
        f(np.eye(4))
    with pytest.raises(ValueError, match=r"^lidar_to_image: expected shape \(3, 4\), got \(12,\)"):
        f(np.ravel(P))
    finite = r"^lidar_to_image: expected a finite \(3, 4\) matrix, got (NaN|inf)"
    with pytest.raises(ValueError, match=finite):
        f(nan_at(P, 1, 3))
    with pytest.raises(ValueError, match=finite):
        f(nan_at(P, 0, 0, np.inf))
    singular = np.array(P)
    singular[2, :3] = singular[0, :3]
    with pytest.raises(ValueError, match=r"^lidar_to_image: expected an invertible left 3x3 block"):
        f(singular)
    with pytest.raises(ValueError, match=r"^lidar_to_image: expected an invertible left 3x3 block"):
        f(np.zeros((3, 4)))


@pytest.mark.parametrize("kernel", ["project_boxes", "crop_frustum"])
@pytest.mark.parametrize(
    ("w", "h", "match"),
    [
        (0.0, 10.0, r"^width: expected a positive image width, got 0"),
        (-3.0, 10.0, r"^width: expected a positive image width, got -3"),
        (np.nan, 10.0, r"^width: expected a positive image width, got NaN"),
        (10.0, 0.0, r"^height: expected a positive image height, got 0"),
        (10.0, np.inf, r"^height: expected a positive image height, got inf"),
    ],
)
def test_core_image_size_errors(kernel, w, h, match):
    with pytest.raises(ValueError, match=match):
        if kernel == "project_boxes":
            _core.project_boxes(BOX, P, w, h)
        else:
            _core.crop_frustum(PTS, R2, P, w, h)


@pytest.mark.parametrize("n", [-1, -(2**40), 10**6])
def test_set_num_threads_out_of_range_is_a_value_error(n):
    before = fnp.num_threads()
    with pytest.raises(ValueError, match=r"^n: expected a thread count"):
        fnp.set_num_threads(n)
    assert fnp.num_threads() == before


# ---- fuzz: only ValueError (or success) may come out -------------------------------------

ODD = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    2.0,
    1e-45,
    -1e-30,
    1e6,
    -1e6,
    1e30,
    3e38,
    -3e38,
    1e39,
    np.nan,
    np.inf,
    -np.inf,
]


@st.composite
def odd_arrays(draw, cols: int | None = None):
    ndim = draw(st.sampled_from([0, 1, 2, 2, 2, 2, 3]))
    if ndim == 2:
        rows = draw(st.integers(0, 5))
        c = cols if (cols is not None and draw(st.booleans())) else draw(st.integers(0, 9))
        shape = (rows, c)
    else:
        shape = tuple(draw(st.integers(0, 4)) for _ in range(ndim))
    n = int(np.prod(shape))
    vals = draw(
        st.lists(st.one_of(st.sampled_from(ODD), st.floats(-50, 50)), min_size=n, max_size=n)
    )
    a = np.array(vals, np.float64).reshape(shape)
    kind = draw(st.sampled_from(["f32", "f64", "i64", "f64F", "f32rev"]))
    if kind == "f32":
        with np.errstate(over="ignore"):
            a = a.astype(np.float32)
    elif kind == "i64":
        a = np.nan_to_num(a, posinf=0, neginf=0).clip(-1e9, 1e9).astype(np.int64)
    elif kind == "f64F":
        a = np.asfortranarray(a)
    elif kind == "f32rev" and a.ndim >= 1:
        with np.errstate(over="ignore"):
            a = a.astype(np.float32)[::-1]
    return a


def _only_value_error(thunk):
    try:
        return thunk()
    except ValueError:
        return None
    except BaseException as e:  # a pyo3 PanicException derives from BaseException
        pytest.fail(f"{type(e).__module__}.{type(e).__name__} escaped: {e}")


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ODD_SCALARS = st.sampled_from(
    [0.0, -0.0, 1e-30, 0.1, 0.5, 1.0, 1.5, -1.0, 1e300, np.nan, np.inf, -np.inf]
)


@FUZZ
@given(odd_arrays(3), odd_arrays(7), ODD_SCALARS)
def test_fuzz_points_and_boxes(points, boxes, scalar):
    with np.errstate(all="ignore"):
        for out in (
            _only_value_error(lambda: fnp.points_in_boxes(points, boxes, margin=scalar)),
            _only_value_error(lambda: fnp.points_in_boxes_indices(points, boxes, margin=scalar)),
        ):
            if out is not None:
                m = boxes.shape[0]
                counts = out if isinstance(out, np.ndarray) else np.diff(out[0])
                assert counts.shape == (m,) and np.all(counts >= 0)
                assert np.all(counts <= points.shape[0])
        c = _only_value_error(lambda: fnp.box_corners(boxes))
        if c is not None:
            assert c.shape == (boxes.shape[0], 8, 3)
        _only_value_error(lambda: fnp.project_points(points, CALIB))
        for mode in ("clip", "clamp"):
            r = _only_value_error(lambda m=mode: fnp.project_boxes(boxes, CALIB, m, near=scalar))
            if r is not None:
                assert r[0].shape == (boxes.shape[0], 4)
        _only_value_error(lambda: fnp.nms_bev(boxes, np.ones(len(np.atleast_1d(boxes))), scalar))


@FUZZ
@given(odd_arrays(7), odd_arrays(7))
def test_fuzz_iou3d(a, b):
    with np.errstate(all="ignore"):
        for f in (fnp.iou_bev, fnp.iou_3d):
            out = _only_value_error(lambda f=f: f(a, b))
            if out is not None:
                assert out.shape == (a.shape[0], b.shape[0])
                fin = out[np.isfinite(out)]
                assert np.all((fin >= 0) & (fin <= 1))


@FUZZ
@given(odd_arrays(3), odd_arrays(4), odd_arrays(4), ODD_SCALARS)
def test_fuzz_2d(points, r1, r2, scalar):
    with np.errstate(all="ignore"):
        out = _only_value_error(lambda: fnp.crop_frustum(points, r1, CALIB, near=scalar))
        if out is not None:
            assert out[0].shape == (r1.shape[0] + 1,)
        out = _only_value_error(lambda: fnp.iou_2d(r1, r2))
        if out is not None:
            assert out.shape == (r1.shape[0], r2.shape[0])
        _only_value_error(lambda: fnp.nms_2d(r1, np.ones(len(np.atleast_1d(r1))), scalar))


@FUZZ
@given(
    st.lists(st.one_of(st.sampled_from(ODD), st.floats(-1e3, 1e3)), min_size=12, max_size=12),
    st.sampled_from([None, 0, 1, 2]),
)
def test_fuzz_projection_matrix(vals, copy_row):
    p = np.array(vals, np.float64).reshape(3, 4)
    if copy_row is not None:  # make the left block (nearly) singular
        p[copy_row, :3] = p[(copy_row + 1) % 3, :3] * 2
    with np.errstate(all="ignore"):
        for mode in ("clip", "clamp"):
            _only_value_error(lambda m=mode: _core.project_boxes(BOX, p, 100.0, 50.0, m))
        _only_value_error(lambda: _core.project_points(PTS, p))
        _only_value_error(lambda: _core.crop_frustum(PTS, R2, p, 100.0, 50.0))


# ---- silently wrong data and misleading errors (issue 16 items 5 and 7) ----------------------

ALL_ARRAY_KERNELS = {
    **{f"points/{k}": ("points", f) for k, f in POINTS_KERNELS.items() if k != "seek_empty"},
    **{f"boxes/{k}": v for k, v in BOXES3D_KERNELS.items()},
    **{f"boxes2d/{k}": v for k, v in BOXES2D_KERNELS.items()},
}


def _as(kind: str, shape_of: np.ndarray) -> np.ndarray:
    a = np.ones_like(np.asarray(shape_of, np.float64))
    return a.astype(bool) if kind == "bool" else a.astype(np.complex128) + 1j


@pytest.mark.parametrize("kind", ["bool", "complex"])
@pytest.mark.parametrize("kernel", list(ALL_ARRAY_KERNELS))
def test_bool_and_complex_arrays_are_not_coordinates(kernel, kind):
    arg, f = ALL_ARRAY_KERNELS[kernel]
    three_d = "iou_bev" in kernel or "iou_3d" in kernel
    like = {"points": np.zeros((5, 4)), "boxes": BOX, "a": BOX if three_d else R2}
    like |= {"b": like["a"], "boxes2d": R2}
    if kernel.startswith("boxes2d/") or kernel in ("boxes/nms_2d",):
        like["a"] = like["b"] = like["boxes"] = R2
    bad = _as(kind, like[arg])
    with pytest.raises(ValueError, match=rf"^{arg}: expected real numbers, got dtype {bad.dtype}"):
        f(bad)


@pytest.mark.parametrize("kind", ["bool", "complex"])
def test_bool_and_complex_matrices_and_scores(kind):
    with pytest.raises(ValueError, match=r"^lidar_to_image: expected real numbers"):
        _core.project_points(PTS, _as(kind, P))
    with pytest.raises(ValueError, match=r"^scores: expected real numbers"):
        fnp.nms_bev(BOX, _as(kind, S3), 0.5)
    with pytest.raises(ValueError, match=r"^K: expected real numbers"):
        fnp.Calib(_as(kind, CALIB.K), CALIB.lidar_to_cam, 100, 100)


def test_float_camera_indices_are_not_truncated():
    pts = np.zeros((5, 4), np.float32)
    with pytest.raises(ValueError, match=r"^cameras: expected integer indices, got \[1.7\]"):
        fnp.seek(pts, R2[:2], [CALIB, CALIB], labels=["Car", "Car"], cameras=[0.0, 1.7])
    # integral floats are indices
    res = fnp.seek(pts, R2[:2], [CALIB, CALIB], labels=["Car", "Car"], cameras=[0.0, 1.0])
    assert res.cameras.tolist() == [0, 1]
    with pytest.raises(ValueError, match=r"^cameras: expected integers, got dtype float64"):
        _core.seek(
            pts, R2[:1], np.array([0.0]), [[4.0, 2.0, 1.5]], P[None], [[100.0, 100.0]], _core.SeekParams()
        )


@pytest.mark.parametrize("labels", [[True, False, True], np.array([True, False, True])])
def test_bool_labels_are_not_class_indices(labels):
    with pytest.raises(ValueError, match=r"^labels: expected class names or integer indices, got True"):
        fnp.seek(PTS, R2, CALIB, labels=labels)


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"min_score": np.nan}, "min_score"),
        ({"min_score": "0.5"}, "min_score"),
        ({"nms_2d": np.nan}, "nms_2d"),
        ({"cross_camera_nms": np.nan}, "cross_camera_nms"),
        ({"min_iou": np.nan}, "min_iou"),
        ({"max_range": np.nan}, "max_range"),
        ({"depth_quantiles": (np.nan, 0.5)}, "depth_quantiles"),
        ({"depth_range": (2.0, np.nan)}, "depth_range"),
        ({"density_weight": np.nan}, "density_weight"),
        ({"iou_weight": np.nan}, "iou_weight"),
        ({"inside_margin": np.nan}, "inside_margin"),
        ({"front_temperature": np.nan}, "front_temperature"),
        ({"near_plane": np.nan}, "near_plane"),
        ({"ground_clearance": np.nan}, "ground_clearance"),
        ({"scales": (np.nan,)}, "scales"),
        ({"headings": (np.nan,)}, "headings"),
        ({"anchors": {"Car": (np.nan, 1.0, 1.0)}}, "anchors"),
    ],
)
def test_nan_thresholds_are_rejected(kw, word):
    with pytest.raises(ValueError, match=rf"^{word}\b"):
        fnp.SeekerConfig(**kw)


def test_inverted_box_is_reported_with_its_own_coordinates():
    # the 2D NMS shifts the boxes per camera and class: the check runs before it
    boxes = np.array([[0, 0, 10, 10], [100, 100, 50, 200]], np.float32)
    for cfg in (fnp.SeekerConfig(), fnp.SeekerConfig(nms_2d=None)):
        want = r"^boxes2d: expected x2 > x1 and y2 > y1, got \[100, 100, 50, 200\] in row 1$"
        with pytest.raises(ValueError, match=want):
            fnp.seek(PTS, boxes, CALIB, labels=["Car", "Car"], config=cfg)
    with pytest.raises(ValueError, match=r"^boxes2d: expected finite values, got \[0, 0, inf, 10\] in row 0"):
        fnp.seek(PTS, [[0, 0, np.inf, 10]], CALIB, labels=["Car"])


@pytest.mark.parametrize("steps", [-1, -(2**70), 2.0, "3", None, True])
def test_depth_steps_errors_name_the_field(steps):
    with pytest.raises(ValueError, match=r"^depth_steps: expected an integer >= 1, got"):
        fnp.SeekerConfig(depth_steps=steps)


@pytest.mark.parametrize("calib", [None, 3, object()])
def test_a_missing_calib_is_a_clear_error(calib):
    with pytest.raises(ValueError, match=r"^calib: expected an fnp.Calib or a non-empty list of them"):
        fnp.seek(PTS, R2, calib, labels=["Car"] * 3)
    with pytest.raises(ValueError, match=r"^calib: expected an fnp.Calib"):
        fnp.crop_frustum(PTS, R2, calib)


def _rigid(R, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


@pytest.mark.parametrize(
    "T",
    [
        _rigid(np.diag([2.0, 1.0, 1.0])),  # scaled
        _rigid([[1.0, 0.3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # sheared
        _rigid(np.diag([1.0, 1.0, -1.0])),  # a reflection: orthonormal, det -1
        _rigid(np.eye(3) * 1.001),
    ],
)
def test_non_rigid_lidar_to_cam_is_rejected(T):
    with pytest.raises(ValueError, match=r"^lidar_to_cam: expected a rigid transform"):
        fnp.Calib(CALIB.K, T, 100, 100)


@pytest.mark.parametrize(
    "K",
    [
        [[700.0, 0, 50], [10.0, 700, 50], [0, 0, 1]],  # not upper triangular
        [[700.0, 0, 50], [0, 700, 50], [0.001, 0, 1]],
        [[700.0, 0, 50], [0, 700, 50], [0, 0, 2]],  # K[2] != [0, 0, 1]
        [[-700.0, 0, 50], [0, 700, 50], [0, 0, 1]],  # negative focal
        [[700.0, 0, 50], [0, -700, 50], [0, 0, 1]],
    ],
)
def test_non_pinhole_k_is_rejected(K):
    with pytest.raises(ValueError, match=r"^K: expected pinhole intrinsics"):
        fnp.Calib(K, CALIB.lidar_to_cam, 100, 100)


def test_rigid_with_skew_is_accepted():
    K = np.array([[700.0, 1.5, 50], [0, 690, 50], [0, 0, 1]])
    c = fnp.Calib(K, _rigid(np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]), (0.1, -0.2, 0.3)), 100, 100)
    assert c.width == 100


def test_kitti_calib_errors_name_the_file(tmp_path):
    f = tmp_path / "000123.txt"
    good = "P2: 700 0 600 45 0 700 180 0 0 0 1 0.003\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
    f.write_text(good + "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 x 0\n")
    with pytest.raises(ValueError, match=rf"^{f}, line 3: Tr_velo_to_cam: expected numbers, got '0 -1"):
        fnp.Calib.from_kitti(f, 1242, 375)
    f.write_text(good + "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 nan 0\n")
    with pytest.raises(ValueError, match=rf"^{f}, line 3: Tr_velo_to_cam: expected finite numbers"):
        fnp.Calib.from_kitti(f, 1242, 375)
    f.write_text(good + "Tr_velo_to_cam: 0 -2 0 0 0 0 -1 0 1 0 0 0\n")  # not rigid
    with pytest.raises(ValueError, match=rf"^{f}: lidar_to_cam: expected a rigid transform"):
        fnp.Calib.from_kitti(f, 1242, 375)
    f.write_text(good + "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n")
    assert fnp.Calib.from_kitti(f, 1242, 375).width == 1242


def test_seek_scores_beyond_float32_name_the_range():
    """Issue 27 item 11: a 2D score of 1e39 is finite as written but not as float32; the error
    says so and shows the value given, not the inf of the conversion."""
    cal = make_calib()
    pts = np.zeros((5, 4), np.float32)
    rect = np.array([[10, 10, 50, 50]], np.float32)
    with pytest.raises(ValueError, match=r"^scores: expected values within float32's range .*got \[1e\+39\]"):
        fnp.seek(pts, rect, cal, labels=["Car"], scores=[1e39])
