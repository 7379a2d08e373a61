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
