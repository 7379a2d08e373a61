"""Sizes that inputs drive are bounded (issue 16 item 2): image size, 2D box
coordinates, the ground grid's extent, heading / depth-step / scale counts and
anchor sizes either work with bounded memory or raise a ValueError naming the
argument and the limit; a Rust panic reaches Python as `fnp._core.InternalError`
(an `Exception`), never as pyo3's `PanicException`."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import resource
import subprocess
import sys

import numpy as np
import oracles
import pytest
from conftest import camera_points, make_calib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fnp
from fnp import _core
from fnp.seeker import SeekerConfig

K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
T = np.eye(4)
T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
CALIB = fnp.Calib(K, T, 1242, 375)
PTS = camera_points(np.random.default_rng(0), 4000)


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# ---- image size ---------------------------------------------------------------------------


@pytest.mark.parametrize("width", [10**21, 10**9, 2**31, int(_core.MAX_IMAGE_SIDE) + 1])
def test_calib_refuses_huge_images(width):
    with pytest.raises(ValueError, match=r"^width: expected at most 65536 pixels"):
        fnp.Calib(K, T, width, 375)
    with pytest.raises(ValueError, match=r"^height: expected at most 65536 pixels"):
        fnp.Calib(K, T, 1242, width)


def test_calib_takes_the_largest_image():
    c = fnp.Calib(K, T, int(_core.MAX_IMAGE_SIDE), int(_core.MAX_IMAGE_SIDE))
    o, i = fnp.crop_frustum(PTS, [[0, 0, 70000, 70000]], c)
    assert len(i) > 0


@pytest.mark.parametrize("width", [1e21, 1e20, 1e9, 65536.5])
@pytest.mark.parametrize("kernel", ["crop_frustum", "project_boxes", "seek"])
def test_core_refuses_huge_images(kernel, width):
    P = CALIB.lidar_to_image
    with pytest.raises(ValueError, match=r"^width: expected an image width of at most 65536 px"):
        if kernel == "crop_frustum":
            _core.crop_frustum(PTS, [[0, 0, 100, 100]], P, width, 375.0)
        elif kernel == "project_boxes":
            _core.project_boxes(np.array([[10, 0, 0, 1, 1, 1, 0]], np.float32), P, width, 375.0)
        else:
            _core.seek(
                PTS,
                [[0, 0, 100, 100]],
                [0],
                [[4.0, 2.0, 1.5]],
                P[None],
                [[width, 375.0]],
                _core.SeekParams(),
            )


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(1.0, 1e6),
        st.integers(-10, 10**30).map(float),
    ),
    st.floats(1.0, 1e5),
)
def test_any_image_size_works_or_names_the_argument(width, height):
    try:
        o, i = _core.crop_frustum(PTS, [[0, 0, 50, 50]], CALIB.lidar_to_image, width, height)
    except ValueError as e:
        assert str(e).startswith(("width: ", "height: ")), e
        assert not (0 < width <= _core.MAX_IMAGE_SIDE and height <= _core.MAX_IMAGE_SIDE)
    else:
        assert 0 < width <= _core.MAX_IMAGE_SIDE and o.shape == (2,)


# ---- 2D box coordinates -------------------------------------------------------------------


def _assert_crop(rects, calib=CALIB, points=PTS):
    got_o, got_i = fnp.crop_frustum(points, rects, calib)
    want_o, want_i = oracles.crop_frustum(points, rects, calib.lidar_to_image, calib.width, calib.height)
    amb = oracles.crop_frustum_ambiguous(points, rects, calib.lidar_to_image, calib.width, calib.height)
    for j in range(len(rects)):
        g = set(got_i[got_o[j] : got_o[j + 1]].tolist())
        w = set(want_i[want_o[j] : want_o[j + 1]].tolist())
        assert all(amb[j, i] for i in g ^ w), (rects[j], sorted(g ^ w)[:5])


def test_far_off_image_box_coordinates():
    # the reproducers: a slice panic, and x1 < 8 silently returning nothing
    rects = np.array(
        [[2000, 0, 1e21, 100], [5, 0, 1e21, 375], [0, 0, 1e21, 1e21], [-1e21, -1e21, 1e21, 1e21]],
        np.float32,
    )
    _assert_crop(rects)
    o, i = fnp.crop_frustum(PTS, rects, CALIB)
    whole = oracles.crop_frustum(PTS, [[0, 0, 1242, 375]], CALIB.lidar_to_image, 1242, 375)[1]
    assert o[1] == 0 and o[2] > 0.9 * len(whole)  # box 0 is right of the image: empty
    assert set(i[o[2] : o[3]].tolist()) == set(whole.tolist())


def _coord():
    mag = st.floats(-3.0, 30.0).map(lambda e: 10.0**e)
    return st.one_of(st.floats(-100.0, 1400.0), st.tuples(st.sampled_from([-1.0, 1.0]), mag).map(math.prod))


@st.composite
def wide_rects(draw):
    rows = []
    for _ in range(draw(st.integers(1, 4))):
        a, b = sorted([draw(_coord()), draw(_coord())])
        c, d = sorted([draw(_coord()), draw(_coord())])
        if not (np.float32(a) < np.float32(b) and np.float32(c) < np.float32(d)):
            a, b, c, d = 10.0, 20.0, 10.0, 20.0
        rows.append([a, c, b, d])
    return np.array(rows, np.float32)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wide_rects())
def test_crop_of_any_finite_box_matches_the_oracle(rects):
    _assert_crop(rects)


def test_seek_with_far_off_image_boxes():
    rects = np.array([[2000, 0, 1e21, 100], [5, 0, 1e21, 375], [-1e30, -1e30, 1e30, 1e30]], np.float32)
    for cfg in (SeekerConfig.fixed(), SeekerConfig.reference()):
        res = fnp.seek(PTS, rects, CALIB, labels=["Car"] * 3, config=dataclasses.replace(cfg, nms_2d=None))
        assert len(res) == 3 and res.reason[0] == "no points"


# ---- the ground grid and the range gate ----------------------------------------------------


def _scene():
    rng = np.random.default_rng(4)
    calib = make_calib()
    ground = np.column_stack([rng.uniform(3, 60, 6000), rng.uniform(-20, 20, 6000), np.full(6000, -1.73)])
    car = np.column_stack([rng.uniform(14, 18, 800), rng.uniform(-1, 1, 800), rng.uniform(-1.7, -0.2, 800)])
    pts = np.vstack([ground, car]).astype(np.float32)
    r, vis = fnp.project_boxes(np.array([[16, 0, -0.95, 3.9, 1.6, 1.56, 0]], np.float32), calib)
    assert vis.all()
    return pts, r, calib


@pytest.mark.parametrize("max_range", [1e4, 1e9, 1e19, 1e300, math.inf])
def test_huge_max_range_is_no_range_gate(max_range):
    pts, r, calib = _scene()
    before = _maxrss_mb()
    cfg = dataclasses.replace(SeekerConfig.fixed(), max_range=max_range)
    res = fnp.seek(pts, r, calib, labels=["Car"], config=cfg)
    assert _maxrss_mb() - before < 300, "the ground grid must not grow with max_range"
    assert res.valid.all() and res.n_inside[0] > 100
    # every gate beyond the scene gives the same box (the ground grid caps at 512 m)
    ref = fnp.seek(pts, r, calib, labels=["Car"], config=dataclasses.replace(cfg, max_range=600.0))
    np.testing.assert_array_equal(res.boxes, ref.boxes)


@settings(max_examples=30, deadline=None)
@given(st.one_of(st.floats(1e-3, 1e300), st.just(math.inf)), st.booleans())
def test_any_positive_max_range_works(max_range, refine):
    pts, r, calib = _scene()
    cfg = dataclasses.replace(SeekerConfig.fixed(), max_range=max_range, refine=refine)
    res = fnp.seek(pts, r, calib, labels=["Car"], config=cfg)
    assert res.reason[0] in ("ok", "nothing in range")


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, -math.inf])
def test_max_range_must_be_positive(bad):
    with pytest.raises(ValueError, match=r"^max_range: expected a value > 0"):
        SeekerConfig(max_range=bad)


# ---- counts and sizes of the candidate grid ------------------------------------------------


@pytest.mark.parametrize(
    "kw, match",
    [
        (
            {"headings": tuple(np.linspace(0, 3, 10**6))},
            r"^headings: expected at most 16384 headings x scales",
        ),
        ({"depth_steps": 200_000}, r"^depth_steps: expected at most 4096, got 200000"),
        (
            {"depth_steps": 4096, "headings": tuple(range(100))},
            r"^depth_steps: expected at most 262144 candidates",
        ),
        ({"scales": (1.0, 11.0)}, r"^scales: expected scales of at most 10"),
        ({"anchors": {"huge": (1e6, 1.0, 1.0)}}, r"^anchors\['huge'\]: expected sizes of at most 100 m"),
    ],
)
def test_candidate_grid_limits(kw, match):
    with pytest.raises(ValueError, match=match):
        SeekerConfig(**kw)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 10**7), st.integers(1, 5000), st.integers(1, 40))
def test_any_count_is_taken_or_named(steps, n_headings, n_scales):
    kw = dict(depth_steps=steps, headings=np.zeros(n_headings), scales=np.ones(n_scales))
    shapes, cands = n_headings * n_scales, steps * n_headings * n_scales
    try:
        _core.SeekParams(**kw)
    except ValueError as e:
        assert str(e).startswith(("depth_steps: ", "headings: ")), e
        assert steps > 4096 or shapes > 16384 or cands > 2**18
    else:
        assert steps <= 4096 and shapes <= 16384 and cands <= 2**18


def test_the_largest_grid_runs():
    pts, r, calib = _scene()
    cfg = dataclasses.replace(
        SeekerConfig.fixed(),
        depth_steps=64,
        headings=tuple(np.linspace(0, np.pi, 1024, endpoint=False)),
        scales=(1.0, 1.1, 1.2, 1.3),
    )
    assert cfg.depth_steps * len(cfg.headings) * len(cfg.scales) == 2**18
    res = fnp.seek(pts, r, calib, labels=["Car"], config=cfg)
    assert res.valid.all()


def test_core_refuses_huge_anchors():
    with pytest.raises(ValueError, match=r"^anchors: expected sizes of at most 100 m, got 1000"):
        _core.seek(
            PTS,
            [[0, 0, 100, 100]],
            [0],
            [[1000.0, 2.0, 1.5]],
            CALIB.lidar_to_image[None],
            [[1242.0, 375.0]],
            _core.SeekParams(),
        )


# ---- panics ---------------------------------------------------------------------------------


def test_a_panic_is_an_ordinary_exception():
    assert issubclass(_core.InternalError, RuntimeError)
    with pytest.raises(_core.InternalError, match="a Rust panic.*boom"):
        _core.trigger_panic("boom")
    try:
        _core.trigger_panic("caught")
    except Exception as e:  # noqa: BLE001 - the point: `except Exception` catches it
        assert "caught" in str(e)
    # the pool survives the panic
    assert fnp.points_in_boxes(PTS, np.array([[10, 0, 0, 50, 50, 50, 0]], np.float32))[0] > 0


def test_a_panic_prints_nothing_and_names_its_place():
    """The exception carries the message and the source place; nothing goes to stderr
    (Rust's default hook would print "thread ... panicked at ...", which reads as a crash)."""
    code = (
        "from fnp import _core\n"
        "for f in (lambda: _core.trigger_panic('boom'), lambda: _core.trigger_panic_job('job').wait()):\n"
        "    try:\n"
        "        f()\n"
        "    except _core.InternalError as e:\n"
        "        print(e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "FNP_DEBUG_PANICS"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert r.stderr == "", r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2 and "boom" in lines[0] and "job" in lines[1], r.stdout
    assert all(re.search(r"\(at rust/py\.rs:\d+\)", ln) for ln in lines), r.stdout
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**env, "FNP_DEBUG_PANICS": "1"}, check=True)
    assert "panicked at" in r.stderr


# ---- any value of any knob -----------------------------------------------------------------

ANY = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**80), 2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.lists(st.integers(-5, 5), max_size=3).map(tuple),
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(_core.SeekParams.FIELDS), ANY)
def test_any_value_of_any_knob_is_taken_or_named(knob, value):
    try:
        p = _core.SeekParams(**{knob: value})
    except ValueError as e:
        assert str(e).startswith(f"{knob}: "), e
    else:
        got = getattr(p, knob)
        if isinstance(got, tuple | list):
            assert list(got) == list(value)
        else:  # a float knob keeps the nearest float64 (2**53 + 1 -> 2**53)
            assert got == value or float(got) == float(value)


# ---- outputs too large to allocate ------------------------------------------------------------


def test_outputs_beyond_the_limit_are_a_value_error_not_an_abort():
    """A failed allocation aborts the process; the bindings refuse such requests first."""
    r2 = np.broadcast_to(np.array([[0, 0, 10, 10]], np.float32), (50_000, 4))
    b3 = np.broadcast_to(np.array([[0, 0, 0, 4, 4, 4, 0]], np.float32), (50_000, 7))
    with pytest.raises(ValueError, match=r"a \(50000\) x b \(50000\) pairs"):
        _core.iou_2d(r2, r2)
    for f in (_core.iou_bev, _core.iou_3d):
        with pytest.raises(ValueError, match=r"a \(50000\) x b \(50000\) pairs"):
            f(b3, b3)
    pts = np.zeros((1_000_000, 4), np.float32)
    with pytest.raises(ValueError, match=r"boxes: the 3000 boxes hold 3000000000 point indices"):
        _core.points_in_boxes_indices(pts, b3[:3000])
    # below the bound nothing changes, and a large bound with few real hits is fine
    assert _core.iou_2d(r2[:7], r2[:5]).shape == (7, 5)
    far = np.broadcast_to(np.array([[100, 100, 0, 1, 1, 1, 0]], np.float32), (3000, 7))
    offsets, idx = _core.points_in_boxes_indices(pts, far)
    assert offsets[-1] == 0 and len(idx) == 0


# ---- allocations that fail (issue 27 items 4 and 13) -------------------------------------------

# Each case builds inputs that fit in memory (broadcast views cost nothing) and whose result
# needs more than the child's address-space limit, which is set after the imports.
_NO_MEMORY = {
    "iou_bev": (
        "b = np.broadcast_to(np.array([[0, 0, 0, 4, 4, 4, 0]], np.float32), (40000, 7))\n"
        "fnp.iou_bev(b, b)\n",
        r"iou_bev: cannot allocate 6\.4 GB for a 40000 x 40000 result",
    ),
    "iou_2d": (
        "r = np.broadcast_to(np.array([[0, 0, 10, 10]], np.float32), (40000, 4))\n"
        "fnp.iou_2d(r, r)\n",
        r"iou_2d: cannot allocate 6\.4 GB for a 40000 x 40000 result",
    ),
    "box_corners": (
        "b = np.broadcast_to(np.array([[0, 0, 0, 4, 4, 4, 0]], np.float32), (30_000_000, 7))\n"
        "fnp.box_corners(b)\n",
        r"box_corners: cannot allocate 2\.9 GB for the corners of 30000000 boxes",
    ),
    "points_in_boxes_indices": (
        "p = np.zeros((1_000_000, 3), np.float32)\n"
        "b = np.broadcast_to(np.array([[0, 0, 0, 4, 4, 4, 0]], np.float32), (250, 7))\n"
        "fnp.points_in_boxes_indices(p, b)\n",
        r"points_in_boxes_indices: cannot allocate 2\.0 GB for 250000000 point indices in 250 boxes",
    ),
    "crop_frustum": (
        "rng = np.random.default_rng(0)\n"
        "n = 1_000_000\n"
        "p = np.column_stack([np.full(n, 10.0), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)])\n"
        "K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])\n"
        "T = np.eye(4)\n"
        "T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]\n"
        "fnp.crop_frustum(p.astype(np.float32), [[0, 0, 1242, 375]] * 250, fnp.Calib(K, T, 1242, 375))\n",
        r"crop_frustum: cannot allocate 2\.0 GB for 250000000 point indices in 250 frustums",
    ),
}


def _under_address_space_limit(body: str, headroom_gb: float = 1.5) -> subprocess.CompletedProcess:
    """Run `body` in a child whose address space may grow `headroom_gb` past what the imports
    took; the child prints a MemoryError as one line and exits 0."""
    code = (
        "import os, resource, sys\n"
        "import numpy as np\n"
        "import fnp\n"
        "fnp.set_num_threads(2)\n"
        "fnp.iou_2d(np.array([[0, 0, 1, 1]], np.float32), np.array([[0, 0, 1, 1]], np.float32))\n"
        "vsz = int(open('/proc/self/statm').read().split()[0]) * os.sysconf('SC_PAGE_SIZE')\n"
        f"lim = vsz + int({headroom_gb} * 2**30)\n"
        "resource.setrlimit(resource.RLIMIT_AS, (lim, resource.getrlimit(resource.RLIMIT_AS)[1]))\n"
        "try:\n" + "".join(f"    {ln}\n" for ln in body.splitlines()) + "except MemoryError as e:\n"
        "    print(f'MemoryError: {e}')\n"
        "    sys.exit(0)\n"
        "print('no MemoryError')\n"
        "sys.exit(3)\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")
@pytest.mark.parametrize("name", sorted(_NO_MEMORY))
def test_a_failed_allocation_is_a_memory_error_naming_the_function(name):
    body, message = _NO_MEMORY[name]
    r = _under_address_space_limit(body)
    assert r.returncode == 0, (r.returncode, r.stdout, r.stderr[-2000:])
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and re.fullmatch(rf"MemoryError: {message}.*", lines[0]), r.stdout
    assert "memory allocation of" not in r.stderr, r.stderr


@pytest.mark.parametrize("n", [2**64, 2**63, -(2**63) - 1, -(2**64), 10**40, 4097, -1])
@pytest.mark.parametrize("f", [_core.set_num_threads, fnp.set_num_threads])
def test_set_num_threads_out_of_range_is_a_value_error(f, n):
    want = rf"^n: expected a thread count in \[0, 4096\] \(0 = default\), got {n}$"
    with pytest.raises(ValueError, match=want):
        f(n)


@pytest.mark.parametrize("n", [True, 2.0, "2", None])
@pytest.mark.parametrize("f", [_core.set_num_threads, fnp.set_num_threads])
def test_set_num_threads_takes_only_integers(f, n):
    with pytest.raises(TypeError, match=r"^n: expected an integer thread count, got "):
        f(n)
