"""benches/seek_quality.py: its functions on 2 frames per source (skips without shared/data),
and its scoring helpers on hand-made boxes."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fnp

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _bench() -> Any:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    import seek_quality

    return seek_quality


def test_spearman() -> None:
    sq = _bench()
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert sq.spearman(x, x**3) == pytest.approx(1.0)
    assert sq.spearman(x, -x) == pytest.approx(-1.0)
    assert np.isnan(sq.spearman(x[:2], x[:2]))
    assert np.isnan(sq.spearman(x, np.ones(5)))
    # ties get average ranks: (1, 2, 2, 3) vs (1, 2, 3, 4)
    assert sq.spearman(np.array([1.0, 2, 2, 3]), np.array([1.0, 2, 3, 4])) == pytest.approx(0.9486833)


def test_score_case_errors() -> None:
    """Heading error modulo pi, size errors, and the centre error split along / across the ray
    from the origin to the GT centre."""
    sq = _bench()
    gt = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0], [0.0, 10.0, 0.0, 1.0, 1.0, 1.0, 0.3]])
    pred = gt.copy()
    pred[0, 0] += 0.5  # along the ray (the ray points along +x)
    pred[0, 1] += 0.2  # across
    pred[0, 6] = np.pi + 0.1  # a half turn plus 0.1 rad
    pred[0, 3] = 4.4
    valid = np.array([True, False])
    res = fnp.SeekResult(
        boxes=pred.astype(np.float32), valid=valid, score=np.array([0.7, 0.0], np.float32),
        density=np.zeros(2, np.float32), iou=np.zeros(2, np.float32), n_points=np.zeros(2, np.int64),
        n_inside=np.zeros(2, np.int64), labels=["Car", "Car"], scores2d=np.ones(2, np.float32),
        cameras=np.zeros(2, np.int64), reason=["ok", "empty"], boxes2d=np.zeros((2, 4), np.float32))
    m = sq.score_case(res, gt)
    assert m["heading"][0] == pytest.approx(np.degrees(0.1), abs=1e-3)
    assert m["radial"][0] == pytest.approx(0.5, abs=1e-5)
    assert m["lateral"][0] == pytest.approx(0.2, abs=1e-5)
    np.testing.assert_allclose(m["size"][0], [0.4, 0, 0], atol=1e-5)
    assert np.isnan(m["heading"][1]) and m["iou3"][1] == 0 and m["bev"][1] == 0
    assert 0 < m["iou3"][0] < 1
    with pytest.raises(AttributeError):
        sq.score_case(res, gt, score_field="nope")


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)")
def test_bench_runs_on_two_frames(tmp_path: Path) -> None:
    sq = _bench()
    meths = {k: v for k, v in sq.methods().items() if k in ("reference", "fixed")}
    rep = sq.run(DATA, meths, limit=2, log=lambda s: None)
    srcs = set(rep["results"])
    assert {"kitti/avod", "kitti/kitti_object_vis", "kitti (pooled)"} <= srcs
    if (DATA / "nuscenes" / "scene-0523").is_dir():
        assert "nuscenes/scene-0523" in srcs
        cells = rep["results"]["nuscenes/scene-0523"]["fixed"]
        assert set(cells) <= {"vehicle", "pedestrian", "cycle", "other", "all"} and "all" in cells
    cell = rep["results"]["kitti (pooled)"]["fixed"]["Car"]
    for key in ("n", "found", "bev_0.25", "bev_0.5", "3d_0.25", "3d_0.5", "3d_0.7",
                "heading_err_deg_mod180", "size_err_m", "radial_abs_m", "lateral_abs_m",
                "spearman_score_iou3"):
        assert key in cell
    assert cell["n"] > 0 and 0 <= cell["found"] <= 1
    ap = rep["ap3d_moderate_r40"]["kitti (pooled)"]["fixed"]
    assert set(ap) == {"strict", "loose", "num_moderate_gt"}
    assert set(rep["timing_ms_per_frame"]["kitti (pooled)"]) == {"reference", "fixed"}
    # the JSON and the tables
    text = sq.tables(rep)
    assert "### kitti (pooled)" in text and "| Car | fixed |" in text
    out = tmp_path / "q.json"
    assert sq.main(["--data", str(DATA), "--methods", "fixed", "--limit", "1", "--json", str(out)]) == 0
    back = json.loads(out.read_text())
    assert back["meta"]["methods"] == ["fixed"] and back["meta"]["score_field"] == "score"
    assert sq.main(["--data", str(DATA), "--methods", "nope"]) == 2
    assert sq.main(["--data", str(DATA), "--score-field", "nope"]) == 2


def _limits() -> Any:
    _bench()
    import seek_limits

    return seek_limits


def _result(boxes: np.ndarray, valid: np.ndarray) -> fnp.SeekResult:
    k = len(boxes)
    return fnp.SeekResult(
        boxes=boxes.astype(np.float32), valid=valid, score=np.zeros(k, np.float32),
        density=np.zeros(k, np.float32), iou=np.zeros(k, np.float32), n_points=np.zeros(k, np.int64),
        n_inside=np.zeros(k, np.int64), labels=["Car"] * k, scores2d=np.ones(k, np.float32),
        cameras=np.zeros(k, np.int64), reason=["ok" if v else "empty" for v in valid],
        boxes2d=np.zeros((k, 4), np.float32))


def test_seek_limits_substitution_and_misses() -> None:
    """benches/seek_limits.py: a field substituted from the GT repairs exactly that field, and a
    miss is filed by its side along the ray and by what it sits on."""
    sl = _limits()
    gt = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],   # the found box is 3 m short
                   [20.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],   # found turned by 90 degrees
                   [7.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],    # sits where box 0 was sought
                   [0.0, 30.0, 0.0, 1.0, 1.0, 1.0, 0.0]])  # not found
    found = gt.copy()
    found[0, 0] = 7.0
    found[1, 6] = np.pi / 2
    valid = np.array([True, True, True, False])
    bev, iou3 = sl.substitute(found, gt, valid, ())
    assert bev[2] == pytest.approx(1.0) and bev[0] < 0.5 and bev[1] < 0.5 and bev[3] == 0
    bev, _ = sl.substitute(found, gt, valid, (0, 1))
    assert bev[0] == pytest.approx(1.0) and bev[1] < 0.5  # the centre repairs box 0 only
    bev, _ = sl.substitute(found, gt, valid, (6,))
    assert bev[1] == pytest.approx(1.0) and bev[0] < 0.5 and bev[3] == 0  # never finds a miss
    m = sl.misses(_result(found, valid), gt, None, near=1.0)
    assert set(m) == {0, 1}
    assert (m[0].side, m[0].on_other) == ("near", True)  # 3 m short, on object 2
    assert (m[1].side, m[1].on_other) == ("close", False)
    # the same object seen by two cameras is one object: not "on another"
    gt2 = np.array([gt[0], gt[0]])
    m2 = sl.misses(_result(np.array([found[0], gt[0]]), np.array([True, True])), gt2, None, 1.0)
    assert set(m2) == {0} and m2[0].on_other is False
    cases = [{"gt": gt, "origins": None, "classes": ["Car"] * 4}]
    row = sl.limits(cases, [_result(found, valid)], lambda c: c)["Car"]
    assert row["n"] == 4 and row["misses"]["not found"] == 1
    assert row["recall"]["found"]["bev_0.5"] == pytest.approx(0.25)
    assert row["recall"]["centre+heading"]["bev_0.5"] == pytest.approx(0.75)
    assert sum(row["misses"].values()) == 3


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is absent)")
def test_seek_limits_runs_on_one_frame(tmp_path: Path) -> None:
    sl = _limits()
    out = tmp_path / "l.json"
    assert sl.main(["--data", str(DATA), "--limit", "1", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    car = rep["sources"]["kitti (pooled)"]["Car"]
    assert set(car["recall"]) == set(sl.SUBSTITUTIONS)
    # a substitution never loses a found box's overlap on the fields it repairs together
    assert car["recall"]["all but vertical"]["bev_0.5"] >= car["recall"]["found"]["bev_0.5"]
    assert sl.main(["--data", str(tmp_path / "absent")]) == 2


def test_every_method_takes_every_label_box() -> None:
    """GT2D protocol: no method drops an input box by 2D NMS or score (the clustering
    baseline once ran with its default 2D NMS 0.4 here, and lost overlapping label boxes)."""
    sq = _bench()
    calib = fnp.Calib(np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]]),
                      np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]]), 1242, 375)
    # two overlapping boxes (IoU 0.8) with a low score each
    boxes2d = np.array([[500.0, 150, 700, 250], [510.0, 150, 710, 250]])
    pts = np.zeros((0, 4), np.float32)
    for name, fn in sq.methods().items():
        if "refit" in name:
            continue
        res = fn(points=pts, boxes2d=boxes2d, calib=calib, labels=["Car", "Car"])
        assert "removed by NMS" not in list(res.reason) and "score" not in list(res.reason), name


def test_benches_refuse_a_limit_below_one(capsys: pytest.CaptureFixture[str]) -> None:
    """``--limit -1`` once sliced the last frame of every source off silently."""
    sq, sl = _bench(), _limits()
    for main in (sq.main, sl.main):
        assert main(["--limit", "-1"]) == 2
        assert "--limit: expected N >= 1" in capsys.readouterr().err


def test_jitter_edges_moves_inner_edges_only_and_repeats_with_its_seed() -> None:
    """--edge-noise: each edge moves by sd x the box's side, an edge on the image border
    stays, the boxes stay on the image, the case itself is not changed, a seed repeats."""
    sq = _bench()
    calib = fnp.Calib(K=np.array([[700.0, 0, 600], [0, 700, 200], [0, 0, 1]]), lidar_to_cam=np.eye(4),
                      width=1200, height=400)
    boxes = np.array([[100.0, 50, 300, 250], [0, 100, 50, 399.5], [500, 100, 501, 101]], np.float32)
    case = {"kw": {"points": np.zeros((1, 4), np.float32), "boxes2d": boxes.copy(), "calib": calib,
                   "labels": ["Car"] * 3}, "gt": np.zeros((3, 7))}
    a = sq.jitter_edges(case, 0.05, np.random.default_rng(1))
    b = sq.jitter_edges(case, 0.05, np.random.default_rng(1))
    np.testing.assert_array_equal(case["kw"]["boxes2d"], boxes)  # the case is untouched
    np.testing.assert_array_equal(a["kw"]["boxes2d"], b["kw"]["boxes2d"])
    j = a["kw"]["boxes2d"]
    assert j.dtype == boxes.dtype and j.shape == boxes.shape
    assert np.all(j[0] != boxes[0]) and np.all(np.abs(j[0] - boxes[0]) < 0.05 * 200 * 5)
    # the second box's left and bottom edges are on the border: they stay
    assert j[1, 0] == 0.0 and j[1, 3] == np.float32(399.5) and j[1, 1] != 100.0
    # a 1 px box that the draws would leave under 2 px keeps its label edges
    np.testing.assert_array_equal(j[2], boxes[2])
    assert np.all(j[:, [0, 1]] >= 0) and np.all(j[:, 2] <= 1200) and np.all(j[:, 3] <= 400)
    still = sq.jitter_edges(case, 0.0, np.random.default_rng(1))
    np.testing.assert_array_equal(still["kw"]["boxes2d"], boxes)
