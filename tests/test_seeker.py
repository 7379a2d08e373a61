"""The seeker's Python API: presets, argument checks, 2D filters, row semantics,
and the boxes it finds in small synthetic scenes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import make_calib

import fnp
from fnp import _core
from fnp.seeker import (
    KITTI_ANCHORS,
    KITTI_ANCHORS_AUTHORS,
    NUSCENES_ANCHORS,
    REASONS,
    SeekerConfig,
    with_gt2d,
)

GROUND = -1.73  # LiDAR height above the road (KITTI)
CAR = (3.9, 1.6, 1.56)
PED = (0.8, 0.6, 1.73)


# ---- synthetic scenes -----------------------------------------------------------------------


def box_on_ground(x: float, y: float, size=CAR, heading: float = 0.0) -> list[float]:
    length, width, height = size
    return [x, y, GROUND + height / 2, length, width, height, heading]


def surface_points(box, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points on the 4 sides and the top of a box (a crude LiDAR return)."""
    x, y, z, length, width, height, t = box
    loc = rng.uniform(-0.5, 0.5, (n, 3)) * np.array([length, width, height])
    face = rng.integers(0, 5, n)
    loc[face == 0, 1] = width / 2
    loc[face == 1, 1] = -width / 2
    loc[face == 2, 0] = length / 2
    loc[face == 3, 0] = -length / 2
    loc[face == 4, 2] = height / 2
    c, s = math.cos(t), math.sin(t)
    return np.column_stack(
        [x + loc[:, 0] * c - loc[:, 1] * s, y + loc[:, 0] * s + loc[:, 1] * c, z + loc[:, 2]]
    )


def make_scene(boxes, seed: int = 0, n_obj: int = 600) -> np.ndarray:
    """(N, 4) float32: a flat road grid (0.25 m) in front of the sensor plus each box's surface."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(2.0, 40.0, 0.25), np.arange(-15.0, 15.0, 0.25))
    road = np.column_stack([gx.ravel(), gy.ravel(), GROUND + rng.normal(0, 0.01, gx.size)])
    xyz = np.concatenate([road, *(surface_points(b, n_obj, rng) for b in boxes)])
    return np.column_stack([xyz, rng.uniform(0, 1, len(xyz))]).astype(np.float32)


@pytest.fixture(scope="module")
def cam() -> fnp.Calib:
    return make_calib()


@pytest.fixture(scope="module")
def two_objects(cam):
    truth = np.array([box_on_ground(15.0, 1.0, CAR, 0.3), box_on_ground(10.0, -3.0, PED, 1.0)], np.float32)
    points = make_scene(truth)
    rects, visible = fnp.project_boxes(truth, cam)
    assert visible.all()
    return points, rects, truth


GT2D_FIXED = with_gt2d(SeekerConfig.fixed())


# ---- presets --------------------------------------------------------------------------------


def test_reference_preset_exact_values():
    c = SeekerConfig.reference()
    assert c.depth_steps == 6
    assert len(c.headings) == 10
    np.testing.assert_array_equal(c.headings, np.linspace(0.0, np.pi, 10))
    assert c.headings[0] == 0.0 and c.headings[-1] == math.pi  # inclusive: the authors' duplicate
    assert c.scales == (0.957,)
    assert c.depth_quantiles == (0.0, 0.25)
    assert c.depth_range == (2.0, 50.0)
    assert c.max_range == 50.0
    assert c.min_iou == 0.3
    assert c.density_weight == 1.0 and c.iou_weight == 1.0
    assert c.inside_margin == 1e-5
    assert c.clamp_to_points is True
    assert c.nms_2d == 0.4
    assert c.min_score == 0.45
    assert c.cross_camera_nms is None
    assert c.projection == "clamp"
    assert c.height_mode == "frustum"
    if hasattr(c, "refine"):
        assert c.refine is False  # the authors' seeker has no refinement step
    assert c.free_space_weight == 0.0  # nor a free-space re-ranking
    assert c.anchors == {**NUSCENES_ANCHORS, **KITTI_ANCHORS_AUTHORS}
    assert c.anchors["Tram"] == NUSCENES_ANCHORS["construction_vehicle"]  # the port's stand-in


def test_fixed_preset_values():
    """The repairs of docs/reference.md section 8 (the tuned numbers, e.g. depth_steps, may change)."""
    c = SeekerConfig.fixed()
    assert c == SeekerConfig()  # the default
    h = np.array(c.headings)
    assert len(h) >= 2
    np.testing.assert_allclose(h, np.linspace(0.0, np.pi, len(h), endpoint=False))
    assert h.min() == 0.0 and h.max() < np.pi
    # no heading is another one plus pi (the same box): all distinct modulo pi
    assert len(set(np.round(np.mod(h, np.pi), 9).tolist())) == len(h)
    assert len(c.scales) == 4
    np.testing.assert_allclose(c.scales, np.linspace(0.957, 1.2, 4))
    assert c.projection == "clip"
    assert c.height_mode == "ground"
    assert c.depth_steps >= SeekerConfig.reference().depth_steps


def test_anchor_tables():
    assert NUSCENES_ANCHORS["car"] == (4.63, 1.97, 1.74)
    assert list(NUSCENES_ANCHORS)[:3] == ["car", "truck", "construction_vehicle"]
    assert KITTI_ANCHORS["Car"] == CAR
    assert KITTI_ANCHORS["Pedestrian"] == PED
    assert KITTI_ANCHORS["Cyclist"] == (1.76, 0.6, 1.73)
    # the authors' port and `fixed` agree on the three main classes, not on the others
    assert all(KITTI_ANCHORS[k] == KITTI_ANCHORS_AUTHORS[k] for k in ("Car", "Pedestrian", "Cyclist"))
    assert KITTI_ANCHORS["Tram"][0] > 15 and KITTI_ANCHORS_AUTHORS["Tram"][0] < 7
    assert SeekerConfig.fixed().anchors["Van"] == KITTI_ANCHORS["Van"] == (5.07, 1.90, 2.21)


def test_replace_and_coercion():
    c = dataclasses.replace(SeekerConfig.reference(), depth_steps=3, scales=[1.0, 1.1])
    assert c.depth_steps == 3
    assert c.scales == (1.0, 1.1)  # lists stored as tuples
    assert c.headings == SeekerConfig.reference().headings
    assert hash(c.scales)
    g = with_gt2d(c)
    assert g.nms_2d is None and g.min_score == 0.0 and g.depth_steps == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.depth_steps = 4  # type: ignore[misc]


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"projection": "bogus"}, "projection"),
        ({"height_mode": "bogus"}, "height_mode"),
        ({"nms_2d": 1.5}, "nms_2d"),
        ({"cross_camera_nms": -0.1}, "cross_camera_nms"),
        ({"anchors": {}}, "anchors"),
        ({"anchors": {"thing": (1.0, -1.0, 1.0)}}, "anchors"),
    ],
)
def test_config_validation(kw, word):
    with pytest.raises(ValueError, match=word):
        SeekerConfig(**kw)


def test_classes_follow_anchor_order():
    c = SeekerConfig(anchors={"b": (1.0, 1.0, 1.0), "a": (2.0, 1.0, 1.0)})
    assert c.classes == ["b", "a"]


# ---- arguments ------------------------------------------------------------------------------


def test_labels_as_names_or_indices(cam, two_objects):
    points, rects, _ = two_objects
    by_name = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D_FIXED)
    idx = [GT2D_FIXED.classes.index("Car"), GT2D_FIXED.classes.index("Pedestrian")]
    by_index = fnp.seek(points, rects, cam, labels=np.array(idx), config=GT2D_FIXED)
    assert by_index.labels == ["Car", "Pedestrian"]
    np.testing.assert_array_equal(by_name.boxes, by_index.boxes)
    np.testing.assert_array_equal(by_name.score, by_index.score)


def test_single_class_config_needs_no_labels(cam, two_objects):
    points, rects, _ = two_objects
    cfg = dataclasses.replace(GT2D_FIXED, anchors={"Car": CAR})
    res = fnp.seek(points, rects[:1], cam, config=cfg)
    assert res.labels == ["Car"]


def test_unknown_class_lists_known_classes(cam, two_objects):
    points, rects, _ = two_objects
    with pytest.raises(ValueError, match=r"unknown class 'Bogus'.*known classes.*'Car'"):
        fnp.seek(points, rects, cam, labels=["Car", "Bogus"])
    with pytest.raises(ValueError, match="known classes"):
        fnp.seek(points, rects, cam)  # several classes and no labels
    with pytest.raises(ValueError, match="out of range"):
        fnp.seek(points, rects, cam, labels=[0, 99])


#: (keyword arguments that replace good ones, the argument the error must name): the table
#: every lifter with `fnp.seek`'s inputs is checked against (tests/test_fgr.py too)
WRONG_ARGUMENTS = [
    ({"points": np.zeros((5, 2), np.float32)}, "points"),
    ({"points": np.zeros(5, np.float32)}, "points"),
    ({"points": np.full((5, 3), np.nan, np.float32)}, "points"),
    ({"boxes2d": np.zeros((2, 3), np.float32)}, "boxes2d"),
    ({"boxes2d": np.zeros(4, np.float32)}, "boxes2d"),
    ({"labels": ["Car"]}, "labels"),
    ({"scores": [0.9]}, "scores"),
    ({"scores": [0.9, np.nan]}, "scores"),
    ({"cameras": [0, 0, 0]}, "cameras"),
    ({"cameras": [0, 1]}, "cameras"),
    ({"calib": []}, "calib"),
    ({"calib": "not a calib"}, "calib"),
]


@pytest.mark.parametrize("kw, word", WRONG_ARGUMENTS)
def test_wrong_arguments_name_the_argument(cam, two_objects, kw, word):
    points, rects, _ = two_objects
    args = {"points": points, "boxes2d": rects, "calib": cam, "labels": ["Car", "Pedestrian"]}
    args.update(kw)
    with pytest.raises(ValueError, match=word):
        fnp.seek(**args)


def test_rig_requires_cameras(cam, two_objects):
    points, rects, _ = two_objects
    with pytest.raises(ValueError, match="cameras"):
        fnp.seek(points, rects, [cam, cam], labels=["Car", "Pedestrian"])
    res = fnp.seek(points, rects, [cam, cam], labels=["Car", "Pedestrian"], cameras=[1, 0])
    assert res.cameras.tolist() == [1, 0]


def test_empty_boxes(cam, two_objects):
    points, _, _ = two_objects
    res = fnp.seek(points, np.zeros((0, 4), np.float32), cam, labels=[])
    assert len(res) == 0
    assert res.boxes.shape == (0, 7) and res.boxes.dtype == np.float32
    assert res.valid.shape == (0,) and res.reason == [] and res.labels == []
    assert res.boxes2d.shape == (0, 4)
    # also with a rig
    res = fnp.seek(points, np.zeros((0, 4)), [cam, cam], labels=[], cameras=np.zeros(0, np.int64))
    assert len(res) == 0


# ---- row semantics --------------------------------------------------------------------------


def test_empty_frustum_is_kept_with_reason(cam, two_objects):
    points, rects, _ = two_objects
    sky = np.array([[10.0, 0.0, 60.0, 20.0]], np.float32)  # above the horizon: no returns
    b = np.concatenate([rects[:1], sky, rects[1:]])
    for cfg in (GT2D_FIXED, with_gt2d(SeekerConfig.reference())):
        res = fnp.seek(points, b, cam, labels=["Car", "Car", "Pedestrian"], config=cfg)
        assert len(res) == 3
        assert res.valid.tolist() == [True, False, True]
        assert res.reason == ["ok", "no points", "ok"]
        assert res.n_points[1] == 0
        np.testing.assert_array_equal(res.boxes[1], 0)
    # a frame with no points at all
    res = fnp.seek(np.zeros((0, 3), np.float32), b, cam, labels=["Car"] * 3, config=GT2D_FIXED)
    assert res.reason == ["no points"] * 3
    # a box entirely off the image
    off = np.array([[-300.0, -300.0, -200.0, -200.0]], np.float32)
    res = fnp.seek(points, off, cam, labels=["Car"], config=GT2D_FIXED)
    assert res.reason == ["no points"]


def test_gates_give_reasons(cam, two_objects):
    points, rects, _ = two_objects
    near = dataclasses.replace(GT2D_FIXED, max_range=3.0)
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=near)
    assert res.reason == ["nothing in range"] * 2 and not res.valid.any()
    strict = dataclasses.replace(GT2D_FIXED, min_iou=0.999)
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=strict)
    assert res.reason == ["IoU gate"] * 2
    assert set(res.reason) <= set(REASONS)


def test_min_score_gives_reason_score(cam, two_objects):
    points, rects, _ = two_objects
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], scores=[0.9, 0.2])
    assert res.reason == ["ok", "score"]
    assert res.valid.tolist() == [True, False]
    np.testing.assert_allclose(res.scores2d, [0.9, 0.2])
    # None counts as 1
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"])
    np.testing.assert_array_equal(res.scores2d, [1, 1])
    assert res.valid.all()
    # exactly at the threshold passes
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], scores=[0.45, 0.45])
    assert res.valid.all()


def _jittered(rect: np.ndarray, d: float) -> np.ndarray:
    return rect + np.array([d, d, d, d], np.float32)


def test_nms_2d_keeps_higher_score(cam, two_objects):
    points, rects, _ = two_objects
    car = rects[0]
    dup = np.stack([car, _jittered(car, 3.0)])
    for scores, kept in (([0.6, 0.9], 1), ([0.9, 0.6], 0)):
        res = fnp.seek(points, dup, cam, labels=["Car", "Car"], scores=scores)
        assert res.valid[kept] and res.reason[kept] == "ok"
        assert res.reason[1 - kept] == "removed by NMS"
        np.testing.assert_array_equal(res.boxes[1 - kept], 0)
    # no NMS -> both kept
    off = dataclasses.replace(SeekerConfig.fixed(), nms_2d=None)
    res = fnp.seek(points, dup, cam, labels=["Car", "Car"], scores=[0.6, 0.9], config=off)
    assert res.valid.all()
    # a box the score filter removed does not suppress another
    res = fnp.seek(points, dup, cam, labels=["Car", "Car"], scores=[0.3, 0.9])
    assert res.reason == ["score", "ok"]
    res = fnp.seek(points, dup, cam, labels=["Car", "Car"], scores=[0.9, 0.3])
    assert res.reason == ["ok", "score"]


def test_nms_2d_is_per_class_and_camera(cam, two_objects):
    points, rects, _ = two_objects
    car = rects[0]
    dup = np.stack([car, _jittered(car, 3.0)])
    res = fnp.seek(points, dup, cam, labels=["Car", "Van"], scores=[0.9, 0.8])
    assert res.reason == ["ok", "ok"]
    res = fnp.seek(points, dup, [cam, cam], labels=["Car", "Car"], scores=[0.9, 0.8], cameras=[0, 1])
    assert res.reason == ["ok", "ok"]
    # three of a class on one camera, one of another class: only the middle one is removed
    quad = np.stack([car, _jittered(car, 2.0), rects[1], _jittered(car, 1.0)])
    res = fnp.seek(points, quad, cam, labels=["Car", "Car", "Pedestrian", "Van"], scores=[0.7, 0.8, 0.9, 0.5])
    assert res.reason == ["removed by NMS", "ok", "ok", "ok"]


def test_nms_2d_never_crosses_classes_with_negative_coordinates(cam, two_objects):
    points, _, _ = two_objects
    b = np.array([[900, 900, 1000, 1000], [-100, -100, 0, 0]], np.float32)
    res = fnp.seek(points, b, cam, labels=["Car", "Pedestrian"], scores=[0.9, 0.8])
    assert "removed by NMS" not in res.reason


def test_cross_camera_nms(cam, two_objects):
    points, rects, _ = two_objects
    # the same camera twice: the same object is found from "two cameras"
    b = np.concatenate([rects, rects])
    labels = ["Car", "Pedestrian", "Car", "Pedestrian"]
    cams = [0, 0, 1, 1]
    base = fnp.seek(points, b, [cam, cam], labels=labels, cameras=cams, config=GT2D_FIXED)
    assert base.valid.all()
    cfg = dataclasses.replace(GT2D_FIXED, cross_camera_nms=0.1)
    res = fnp.seek(points, b, [cam, cam], labels=labels, cameras=cams, config=cfg)
    assert res.valid.sum() == 2
    for i, j in ((0, 2), (1, 3)):  # one of each pair, the first on a tie
        assert res.valid[i] != res.valid[j]
        loser = j if res.valid[i] else i
        assert res.reason[loser] == "removed by NMS"
        winner = i + j - loser
        assert res.score[winner] >= res.score[loser]
    # class-aware: a different class on the other camera is kept
    res = fnp.seek(
        points, b, [cam, cam], labels=["Car", "Pedestrian", "Van", "Cyclist"], cameras=cams,
        config=cfg,
    )
    assert res.valid.all()
    # boxes from the same camera are never suppressed by it
    res = fnp.seek(points, b, cam, labels=labels, config=cfg)
    assert res.valid.all()


def test_output_order_is_input_order(cam, two_objects):
    points, rects, _ = two_objects
    sky = np.array([[10.0, 0.0, 60.0, 20.0]], np.float32)
    b = np.concatenate([rects, sky])
    labels = ["Car", "Pedestrian", "Car"]
    a = fnp.seek(points, b, cam, labels=labels, config=GT2D_FIXED)
    perm = [2, 0, 1]
    p = fnp.seek(points, b[perm], cam, labels=[labels[i] for i in perm], config=GT2D_FIXED)
    np.testing.assert_array_equal(p.boxes, a.boxes[perm])
    np.testing.assert_array_equal(p.boxes2d, b[perm])
    assert p.reason == [a.reason[i] for i in perm]
    assert p.labels == [labels[i] for i in perm]


def test_seek_frames_equals_seek(cam, two_objects):
    points, rects, truth = two_objects
    frames = [
        {"points": points, "boxes2d": rects, "calib": cam, "labels": ["Car", "Pedestrian"]},
        {
            "points": points[::2],
            "boxes2d": rects[::-1],
            "calib": cam,
            "labels": ["Pedestrian", "Car"],
            "scores": [0.9, 0.3],
        },
        {
            "points": make_scene(truth[:1], seed=3),
            "boxes2d": rects[:1],
            "calib": [cam, cam],
            "labels": ["Car"],
            "cameras": [1],
        },
        {"points": points, "boxes2d": np.zeros((0, 4)), "calib": cam, "labels": []},
    ]
    cfg = SeekerConfig.reference()
    want = [fnp.seek(config=cfg, **f) for f in frames]
    for workers in (1, 2, 4):
        got = fnp.seek_frames(frames, config=cfg, workers=workers)
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            for key, value in w.to_dict().items():
                np.testing.assert_array_equal(g.to_dict()[key], value, err_msg=key)


def test_to_dict(cam, two_objects):
    points, rects, _ = two_objects
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], scores=[0.9, 0.1])
    d = res.to_dict()
    fields = {f.name for f in dataclasses.fields(fnp.SeekResult)}
    assert set(d) == fields
    assert all(isinstance(v, np.ndarray) for v in d.values())
    assert d["labels"].dtype.kind == "U" and d["labels"].tolist() == ["Car", "Pedestrian"]
    assert d["reason"].dtype.kind == "U" and d["reason"].tolist() == ["ok", "score"]
    assert d["boxes"].shape == (2, 7) and d["boxes"].dtype == np.float32
    assert d["valid"].dtype == np.bool_
    assert d["n_points"].dtype == np.int64 and d["cameras"].dtype == np.int64
    np.testing.assert_array_equal(d["boxes"], res.boxes)


def test_result_fields_are_consistent(cam, two_objects):
    points, rects, _ = two_objects
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D_FIXED)
    assert len(res) == 2
    assert (res.n_inside <= res.n_points).all() and (res.n_points > 0).all()
    assert ((res.iou > GT2D_FIXED.min_iou) & (res.iou <= 1)).all()
    assert ((res.density >= 0) & (res.density <= 1 + 1e-6)).all()
    # the density term's weight is max n / (max n + density_pseudo_count), max n = n / density
    cmax = res.n_inside / res.density
    w = cmax / (cmax + GT2D_FIXED.density_pseudo_count)
    # and the height term adds height_weight * a likelihood in [0, 1]
    rest = res.score - (w * res.density + res.iou)
    assert ((rest >= -1e-5) & (rest <= GT2D_FIXED.height_weight + 1e-5)).all(), rest
    np.testing.assert_array_equal(res.cameras, [0, 0])
    # without it the score is the other two terms exactly
    res0 = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"],
                    config=dataclasses.replace(GT2D_FIXED, height_weight=0.0))
    cmax = res0.n_inside / res0.density
    w = cmax / (cmax + GT2D_FIXED.density_pseudo_count)
    np.testing.assert_allclose(res0.score, w * res0.density + res0.iou, atol=1e-5)


# ---- the knobs: defined once, in the core ----------------------------------------------------

#: SeekerConfig's own fields: the 2D filters and the class table (not the search's knobs)
PYTHON_ONLY = ("nms_2d", "min_score", "cross_camera_nms", "anchors", "spreads")


def test_config_maps_one_to_one_onto_core_params():
    names = [f.name for f in dataclasses.fields(SeekerConfig)]
    search = [n for n in names if n not in PYTHON_ONLY]
    assert tuple(search) == _core.SeekParams.FIELDS
    assert len(set(PYTHON_ONLY) & set(_core.SeekParams.FIELDS)) == 0


def test_stub_lists_every_knob_in_table_order():
    """_core.pyi's SeekParams (its keywords and its properties) is checked against the Rust
    knob table (rust/seek/params.rs, `for_each_knob`); stubtest checks only the names it has."""
    import ast
    from pathlib import Path

    stub = ast.parse((Path(fnp.__file__).parent / "_core.pyi").read_text())
    cls = next(n for n in stub.body if isinstance(n, ast.ClassDef) and n.name == "SeekParams")
    new = next(f for f in cls.body if isinstance(f, ast.FunctionDef) and f.name == "__new__")
    assert tuple(a.arg for a in new.args.kwonlyargs) == _core.SeekParams.FIELDS
    props = [
        f.name
        for f in cls.body
        if isinstance(f, ast.FunctionDef)
        and any(getattr(d, "id", None) == "property" for d in f.decorator_list)
    ]
    assert tuple(props) == _core.SeekParams.FIELDS


def _knobs(obj) -> dict:
    out = {}
    for n in _core.SeekParams.FIELDS:
        v = getattr(obj, n)
        out[n] = tuple(v) if isinstance(v, list | tuple) else v
    return out


def test_defaults_are_the_cores():
    assert _knobs(SeekerConfig()) == _knobs(_core.SeekParams())
    # and numpy's linspace, value for value, as the presets were written
    np.testing.assert_array_equal(_core.SeekParams().scales, np.linspace(0.957, 1.2, 4))
    np.testing.assert_array_equal(
        _core.SeekParams().headings, np.linspace(0.0, np.pi, 12, endpoint=False)
    )


@pytest.mark.parametrize("preset", [SeekerConfig.fixed, SeekerConfig.reference])
def test_params_carry_every_knob(preset):
    cfg = dataclasses.replace(preset(), depth_steps=7, inside_margin=0.03, refine=True)
    assert _knobs(cfg.params()) == _knobs(cfg)


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"depth_steps": -1}, "depth_steps"),
        ({"depth_steps": 0}, "depth_steps"),
        ({"depth_steps": 2.5}, "depth_steps"),
        ({"depth_steps": True}, "depth_steps"),
        ({"scales": ()}, "scales"),
        ({"headings": (0.0, math.inf)}, "headings"),
        ({"depth_quantiles": (0.5, 0.1)}, "depth_quantiles"),
        ({"depth_quantiles": (0.5,)}, "depth_quantiles"),
        ({"depth_range": (10.0, 5.0)}, "depth_range"),
        ({"max_range": 0.0}, "max_range"),
        ({"min_iou": math.nan}, "min_iou"),
        ({"min_iou": "0.3"}, "min_iou"),
        ({"density_weight": -1.0}, "density_weight"),
        ({"iou_weight": math.nan}, "iou_weight"),
        ({"clamp_to_points": 1}, "clamp_to_points"),
        ({"inside_margin": -1e-3}, "inside_margin"),
        ({"front_temperature": 0.0}, "front_temperature"),
        ({"near_plane": math.nan}, "near_plane"),
        ({"ground_clearance": -0.1}, "ground_clearance"),
    ],
)
def test_core_checks_every_knob(kw, word):
    with pytest.raises(ValueError, match=f"^{word}: "):
        SeekerConfig(**kw)
    with pytest.raises(ValueError, match=f"^{word}: "):
        _core.SeekParams(**kw)


def test_unknown_knob_is_a_type_error():
    with pytest.raises(TypeError, match="bogus"):
        _core.SeekParams(bogus=1)


def test_reasons_are_the_cores():
    assert REASONS == _core.REASONS
    assert REASONS[0] == "ok" and fnp.seeker.REASON_NMS == 4 and fnp.seeker.REASON_SCORE == 5


def test_core_seek_returns_a_typed_output(cam, two_objects):
    points, rects, _ = two_objects
    out = _core.seek(
        points,
        rects,
        np.zeros(len(rects), np.int64),
        # (K, 6): the anchors, then the size spreads that fnp.seek passes from SeekerConfig
        np.array([(*CAR, *GT2D_FIXED.spreads["Car"]), (*PED, *GT2D_FIXED.spreads["Pedestrian"])], np.float32),
        cam.lidar_to_image[None],
        np.array([[cam.width, cam.height]], np.float64),
        GT2D_FIXED.params(),
    )
    assert isinstance(out, _core.SeekOutput) and len(out) == len(rects)
    assert out.boxes.shape == (2, 7) and out.boxes.dtype == np.float32
    for name in ("score", "density", "iou", "quality"):
        assert getattr(out, name).dtype == np.float32
    for name in ("n_points", "n_inside", "n_candidates"):
        assert getattr(out, name).dtype == np.int64
    assert out.reason.dtype == np.uint8 and (out.reason == 0).all()
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D_FIXED)
    np.testing.assert_array_equal(res.boxes, out.boxes)


# ---- quality on synthetic scenes --------------------------------------------------------------


def test_finds_the_boxes_fixed(cam, two_objects):
    points, rects, truth = two_objects
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=GT2D_FIXED)
    assert res.valid.all()
    iou = np.diag(fnp.iou_3d(res.boxes, truth))
    assert (iou > 0.5).all(), iou
    assert np.abs(res.boxes[:, :2] - truth[:, :2]).max() < 0.5
    # the bottom is on the road
    bottom = res.boxes[:, 2] - res.boxes[:, 5] / 2
    np.testing.assert_allclose(bottom, GROUND, atol=0.3)


def test_finds_the_boxes_reference(cam, two_objects):
    points, rects, truth = two_objects
    cfg = with_gt2d(SeekerConfig.reference())
    res = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"], config=cfg)
    assert res.valid.all()
    assert (np.diag(fnp.iou_bev(res.boxes, truth)) > 0.4).all()
    assert np.hypot(*(res.boxes[:, :2] - truth[:, :2]).T).max() < 1.0
    # reference: anchor size x 0.957, heading on the inclusive grid
    np.testing.assert_allclose(res.boxes[0, 3:6], np.array(CAR) * 0.957, rtol=1e-5)
    assert np.isclose(np.array(cfg.headings), res.boxes[:, 6:7]).any(axis=1).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finds_a_car_anywhere_in_view(cam, seed):
    rng = np.random.default_rng(seed)
    truth = np.array(
        [box_on_ground(rng.uniform(8, 25), rng.uniform(-3, 3), CAR, rng.uniform(-np.pi, np.pi))],
        np.float32,
    )
    points = make_scene(truth, seed=seed)
    rects, _ = fnp.project_boxes(truth, cam)
    # make_scene's LiDAR sees through the car (returns on all four sides, and the road
    # behind it is not shadowed), which the free-space re-ranking rightly holds against
    # the true box: this test is about the grid search, so it is off here
    # (tests/test_freespace.py tests the re-ranking on ray-cast frames)
    cfg = dataclasses.replace(GT2D_FIXED, free_space_weight=0.0)
    res = fnp.seek(points, rects, cam, labels=["Car"], config=cfg)
    assert res.valid[0]
    assert fnp.iou_bev(res.boxes, truth)[0, 0] > 0.5


# ---------------------------------------------------------------------------------------------
# SeekJob: the search started on the pool (fnp seek overlaps its file I/O with it)


def _same(got: fnp.SeekResult, want: fnp.SeekResult) -> None:
    for key, value in want.to_dict().items():
        np.testing.assert_array_equal(got.to_dict()[key], value, err_msg=key)


@pytest.mark.parametrize("preset", ["fixed", "reference"])
def test_seek_job_equals_seek(cam, two_objects, preset):
    from fnp.seeker import SeekJob

    points, rects, _ = two_objects
    cfg = getattr(SeekerConfig, preset)()
    kw = {"labels": ["Car", "Pedestrian"], "config": cfg}
    want = fnp.seek(points, rects, cam, **kw)
    _same(SeekJob(points, rects, cam, **kw).start().result(), want)
    job = SeekJob(points, rects, cam, **kw)
    first = job.result()  # never started: searched here, synchronously
    assert job.result() is first
    _same(first, want)
    # several in flight, waited for in reverse order; float64 and strided points are copied
    views = [points, points.astype(np.float64), np.asfortranarray(points), points[::1]]
    jobs = [SeekJob(v, rects, cam, **kw).start() for v in views]
    for j in reversed(jobs):
        _same(j.result(), want)
    # no box left by the 2D filters: nothing runs on the pool, the points are still checked
    none = SeekJob(points, np.zeros((0, 4)), cam, labels=[], config=cfg).start().result()
    assert len(none) == 0
    with pytest.raises(ValueError, match="points"):
        SeekJob(np.full((5, 4), np.nan, np.float32), np.zeros((0, 4)), cam, labels=[], config=cfg).start()


def test_seek_job_keeps_its_points_alive_and_may_be_dropped(cam, two_objects):
    import gc

    from fnp.seeker import SeekJob

    points, rects, _ = two_objects
    want = fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"])
    job = SeekJob(points.copy(), rects, cam, labels=["Car", "Pedestrian"]).start()  # the only reference
    gc.collect()
    _same(job.result(), want)
    for _ in range(5):  # dropped unwaited: the drop waits for the pool thread reading the array
        SeekJob(points.copy(), rects, cam, labels=["Car", "Pedestrian"]).start()
    gc.collect()
    _same(fnp.seek(points, rects, cam, labels=["Car", "Pedestrian"]), want)


def test_seek_job_errors_and_panics():
    job = _core.trigger_panic_job("in a job")
    with pytest.raises(_core.InternalError, match="in a job"):
        job.wait()
    with pytest.raises(RuntimeError, match="called twice"):
        job.wait()
    assert isinstance(_core.InternalError("x"), Exception)


def test_seek_job_in_a_forked_child(cam, two_objects):
    import os

    from fnp.seeker import SeekJob

    points, rects, _ = two_objects
    job = SeekJob(points, rects, cam, labels=["Car", "Pedestrian"]).start()
    raw = job._job  # the _core.SeekJob
    pid = os.fork()
    if pid == 0:  # the child has no pool thread of the parent's: waiting is an error, not a hang
        code = 3
        try:
            raw.wait()
        except RuntimeError as e:
            code = 0 if "fork" in str(e) else 4
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert job.result().valid.all()


def test_recentring_lifts_thin_objects_on_unseen_synthetic_frames():
    """`recenter` on KITTI-profile synthetic frames of a seed no constant was chosen on
    (benches/seek_tables.py's GT2D cases): pedestrians gain at 3D@0.5 (0.52 -> 0.67 when
    written; the 15 cyclists, 0.67 -> 0.80, are too few to assert on), and cars (which
    have a free-space core) keep every box."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    from seek_quality import score_case
    from seek_tables import synthetic_cases

    cases = synthetic_cases(30, 7000)
    on, off = GT2D_FIXED, dataclasses.replace(GT2D_FIXED, recenter=False)
    hits: dict[str, list[tuple[float, float]]] = {}
    for c in cases:
        a = fnp.seek(config=on, **c.kw)
        b = fnp.seek(config=off, **c.kw)
        ma, mb = score_case(a, c.gt), score_case(b, c.gt)
        for i, name in enumerate(c.classes):
            hits.setdefault(name, []).append((ma["iou3"][i] >= 0.5, mb["iou3"][i] >= 0.5))
            if name == "Car":
                np.testing.assert_array_equal(a.boxes[i], b.boxes[i])
    ped = np.array(hits["Pedestrian"], float).mean(axis=0)
    assert ped[0] >= ped[1] + 0.08, ped
    assert len(hits["Pedestrian"]) >= 30
