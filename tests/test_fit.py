"""The seeker's fitting stage (`SeekerConfig.fit`, rust/seek/fit.rs) and `SeekResult.quality`.

Constructed scenes (hypothesis): a fitted box never leaves its frustum and still explains
its 2D box; real frames (skip without ``shared/data``): the issue-24 goals on the KITTI
drives and the quality ranking.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import make_calib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")
FIXED = with_gt2d(SeekerConfig.fixed())
NO_FIT = dataclasses.replace(FIXED, fit=False)
#: `fixed` as it was before issue 24: no fitting stage, the density not weighed by its returns,
#: no height term, no exclusive returns, no second view, the quantiles' depth window
BEFORE = dataclasses.replace(FIXED, fit=False, density_pseudo_count=0.0, height_weight=0.0,
                             exclusive_returns=False, two_views=False, pinhole_window=False,
                             grow_cluster=False)


def _surface(box: np.ndarray, rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """Returns on the sensor-facing faces of ``box`` (x, y, z, dx, dy, dz, yaw), a flat road
    at its bottom, and some clutter: what a LiDAR sees of a car."""
    x, y, z, dx, dy, dz, yaw = box
    c, s = np.cos(yaw), np.sin(yaw)
    to_box = np.array([[c, s], [-s, c]])
    sensor = to_box @ -np.array([x, y])  # the sensor in the box frame
    faces = []
    for axis, half in ((0, dx / 2), (1, dy / 2)):
        side = np.sign(sensor[axis]) * half
        t = rng.uniform(-1, 1, n)
        h = rng.uniform(-dz / 2 + 0.3, dz / 2, n)
        uv = np.zeros((n, 2))
        uv[:, axis] = side
        uv[:, 1 - axis] = t * (dy / 2 if axis == 0 else dx / 2)
        faces.append(np.column_stack([uv @ to_box + [x, y], z + h]))
    g = rng.uniform(-12, 12, (1500, 2)) + [x, y]
    road = np.column_stack([g, np.full(len(g), z - dz / 2)])
    clutter = np.column_stack([rng.uniform(3, 50, 40), rng.uniform(-15, 15, 40), rng.uniform(-1.5, 1, 40)])
    pts = np.vstack(faces + [road, clutter]).astype(np.float32)
    return np.column_stack([pts, np.zeros(len(pts), np.float32)])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=st.floats(8, 35),
    y=st.floats(-6, 6),
    yaw=st.floats(-np.pi, np.pi),
    size=st.tuples(st.floats(3.3, 4.8), st.floats(1.45, 1.9), st.floats(1.4, 1.8)),
    cls=st.sampled_from(["Car", "Pedestrian", "Cyclist"]),
    jitter=st.floats(0, 8),
    seed=st.integers(0, 2**16),
)
def test_a_fitted_box_stays_in_its_frustum(x, y, yaw, size, cls, jitter, seed):
    """Whatever the returns, a box the fitting stage moved keeps its centre inside its 2D box
    (seen from its camera; beyond a side on the image border only) and its projection above
    the IoU gate."""
    rng = np.random.default_rng(seed)
    cal = make_calib()
    dims = size if cls == "Car" else dict(Pedestrian=(0.8, 0.6, 1.73), Cyclist=(1.76, 0.6, 1.73))[cls]
    box = np.array([x, y, -1.73 + dims[2] / 2, *dims, yaw], np.float64)
    pts = _surface(box, rng)
    rects, visible = fnp.project_boxes(box[None].astype(np.float32), cal)
    if not visible[0]:
        return
    rect = rects[0].astype(np.float64) + rng.uniform(-jitter, jitter, 4)
    rect = np.clip(rect, [0, 0, 0, 0], [cal.width - 1, cal.height - 1, cal.width, cal.height])
    if rect[2] - rect[0] < 4 or rect[3] - rect[1] < 4:
        return
    res = fnp.seek(pts, rect[None].astype(np.float32), cal, labels=[cls], config=FIXED)
    if not res.valid[0]:
        return
    b = res.boxes[0].astype(np.float64)
    u, v, w = cal.lidar_to_image @ np.append(b[:3], 1.0)
    assert w > 0
    # a side of the 2D box on the image border is open: the object is cut by the image there
    lo = [-np.inf if rect[0] <= 1 else rect[0], -np.inf if rect[1] <= 1 else rect[1]]
    hi = [np.inf if rect[2] >= cal.width - 1 else rect[2], np.inf if rect[3] >= cal.height - 1 else rect[3]]
    assert lo[0] - 1e-3 <= u / w <= hi[0] + 1e-3 and lo[1] - 1e-3 <= v / w <= hi[1] + 1e-3
    proj = fnp.project_boxes(res.boxes[:1], cal)[0]
    assert fnp.iou_2d(proj, rect[None].astype(np.float32))[0, 0] > FIXED.min_iou - 1e-3
    assert 0.0 <= res.quality[0] <= 1.0


def test_quality_is_in_unit_range_and_zero_where_not_found():
    cal = make_calib()
    rng = np.random.default_rng(3)
    box = np.array([15.0, 1.0, -0.95, 4.2, 1.7, 1.55, 0.4])
    pts = _surface(box, rng)
    rect = fnp.project_boxes(box[None].astype(np.float32), cal)[0][0]
    sky = [10.0, 0.0, 30.0, 5.0]  # above the horizon: no point
    res = fnp.seek(pts, np.array([rect, sky], np.float32), cal, labels=["Car", "Car"], config=FIXED)
    assert res.valid.tolist() == [True, False]
    assert 0.0 < res.quality[0] <= 1.0 and res.quality[1] == 0.0
    np.testing.assert_allclose(res.ranking, res.scores2d * res.quality)


def test_the_fit_tightens_an_l_shaped_car():
    """A car seen on two faces: the grid's mean-size box on a 15-degree heading grid against
    the fitted one (heading, size and centre from the returns)."""
    cal = make_calib()
    rng = np.random.default_rng(0)
    box = np.array([14.0, 2.5, -0.95, 4.5, 1.8, 1.55, 0.35])
    pts = _surface(box, rng, n=800)
    rect = fnp.project_boxes(box[None].astype(np.float32), cal)[0]
    gt = box[None].astype(np.float32)
    fit = fnp.seek(pts, rect, cal, labels=["Car"], config=FIXED)
    grid = fnp.seek(pts, rect, cal, labels=["Car"], config=NO_FIT)
    iou_fit, iou_grid = fnp.iou_3d(fit.boxes, gt)[0, 0], fnp.iou_3d(grid.boxes, gt)[0, 0]
    assert iou_fit >= 0.7 and iou_fit > iou_grid, (iou_fit, iou_grid)


def test_spreads_are_checked_where_they_come_in():
    with pytest.raises(ValueError, match=r"spreads\['Car'\]: expected \(l, w, h\) >= 0"):
        SeekerConfig(spreads={"Car": (-0.1, 0.1, 0.1)})
    with pytest.raises(ValueError, match=r"spreads\['Car'\]"):
        SeekerConfig(spreads={"Car": (0.1, float("nan"), 0.1)})
    cal = make_calib()
    pts = np.zeros((10, 4), np.float32)
    args = (pts, np.array([[10, 10, 50, 50]], np.float32), np.zeros(1, np.int64))
    rig = (cal.lidar_to_image[None], np.array([[cal.width, cal.height]], np.float64), FIXED.params())
    with pytest.raises(ValueError, match=r"anchors: expected \(1, 3\) positive sizes, or \(1, 6\)"):
        fnp._core.seek(*args, np.ones((1, 5), np.float32), *rig)
    with pytest.raises(ValueError, match=r"anchors: expected finite spreads >= 0 in columns 3..6, got -1"):
        fnp._core.seek(*args, np.array([[4, 2, 1.5, 0.1, -1, 0.1]], np.float32), *rig)


# ---- real frames ---------------------------------------------------------------------------


def _seek_quality() -> Any:
    bench = Path(__file__).resolve().parents[1] / "benches"
    if str(bench) not in sys.path:
        sys.path.insert(0, str(bench))
    import seek_quality

    return seek_quality


def shared_sources() -> dict[str, list[dict]]:
    """The GT2D cases of every shared source, by source: each KITTI folder, the nuScenes
    keyframe's info (``nuscenes/info``) and the scene's dataroot (``nuscenes/scene``)."""
    sq = _seek_quality()
    sets: dict[str, list[dict]] = {}
    for c in sq.kitti_cases(DATA, sq.kitti_sources(DATA)):
        sets.setdefault(c["source"], []).append(c)
    sets["nuscenes/info"] = sq.nuscenes_cases(DATA, min_lidar_pts=1)
    sets["nuscenes/scene"] = sq.dataroot_cases(DATA, min_lidar_pts=1)
    return sets


def assert_no_cell_loses(on: SeekerConfig, off: SeekerConfig, column: int) -> tuple[int, int]:
    """GT2D on every shared source with config ``on`` against ``off``: no class (KITTI) or
    group (nuScenes) of a source loses more than 1 % of its objects at BEV IoU 0.5, 3D IoU
    0.25 or 3D IoU 0.5 (columns 0, 1, 2). Returns the objects found at ``column`` over every
    source and cell, with ``on`` and with ``off``."""
    sq = _seek_quality()
    total = [0, 0]
    for name, cases in shared_sources().items():
        assert cases, name
        hits: dict[tuple[str, int], np.ndarray] = {}
        for c in cases:
            for key, cfg in enumerate((on, off)):
                m = sq.score_case(fnp.seek(config=cfg, **c["kw"]), c["gt"])
                for i, k in enumerate(c["classes"]):
                    cell = k if name.startswith("kitti") else sq.NUSC_GROUPS[k]
                    row = np.array([m["bev"][i] >= 0.5, m["iou3"][i] >= 0.25, m["iou3"][i] >= 0.5, 1])
                    hits[(cell, key)] = hits.get((cell, key), np.zeros(4, int)) + row
        for cell in {c for c, _ in hits}:
            a, b = hits[(cell, 0)], hits[(cell, 1)]
            assert (a[:3] >= b[:3] - 0.01 * a[3]).all(), (name, cell, a, b)
            total[0] += int(a[column])
            total[1] += int(b[column])
    return total[0], total[1]


def _per_source(config: SeekerConfig) -> dict[str, dict[str, np.ndarray]]:
    """KITTI source -> class -> 3D IoU of each label box's own 3D box (GT2D protocol)."""
    sq = _seek_quality()
    out: dict[str, dict[str, list[float]]] = {}
    for c in sq.kitti_cases(DATA, sq.kitti_sources(DATA)):
        m = sq.score_case(fnp.seek(**c["kw"], config=config), c["gt"])
        for i, name in enumerate(c["classes"]):
            out.setdefault(c["source"], {}).setdefault(name, []).append(m["iou3"][i])
    return {s: {k: np.array(v) for k, v in d.items()} for s, d in out.items()}


def _mean_3d05(per: dict[str, np.ndarray]) -> float:
    return float(np.mean([(per[c] >= 0.5).mean() for c in ("Car", "Pedestrian", "Cyclist") if c in per]))


@needs_data
def test_kitti_goals_pooled_and_every_drive_better():
    """Issue 24 on the shared KITTI drives: pooled Car 3D@0.7 >= 0.45 and mean 3D@0.5 >= 0.70
    (before: 0.16 and 0.56); against `fixed` as issue 15 left it, every drive's mean 3D@0.5
    is higher (since the 2D box's edges set the boxes' bottom and height, seek::elevation:
    avod 0.81 -> 0.83 was the last to pass, Kazuki-Hara 0.33 -> 0.67), no drive's Car 3D@0.7
    is lower, and no drive loses more than two objects of a class at 3D@0.5 (avod's
    pedestrians 12 -> 11 of 14 against issue 15: the square hedge, docs/seeker-fidelity.md)."""
    on, off = _per_source(FIXED), _per_source(BEFORE)
    pooled: dict[str, list[np.ndarray]] = {}
    for src, per in on.items():
        for k, v in per.items():
            pooled.setdefault(k, []).append(v)
            if k in ("Car", "Pedestrian", "Cyclist"):
                assert (v >= 0.5).sum() >= (off[src][k] >= 0.5).sum() - 2, (src, k)
        if "Car" in per:
            assert (per["Car"] >= 0.7).mean() >= (off[src]["Car"] >= 0.7).mean() - 1e-9, src
        assert _mean_3d05(per) > _mean_3d05(off[src]), (src, _mean_3d05(per), _mean_3d05(off[src]))
    p = {k: np.concatenate(v) for k, v in pooled.items()}
    assert (p["Car"] >= 0.7).mean() >= 0.45
    assert _mean_3d05(p) >= 0.70


@needs_data
def test_quality_ranks_kitti_cars_and_cyclists_by_their_iou_better_than_the_oracle_score():
    sq = _seek_quality()
    rows: dict[str, list[tuple[float, float, float]]] = {}
    for c in sq.kitti_cases(DATA, sq.kitti_sources(DATA)):
        res = fnp.seek(**c["kw"], config=FIXED)
        m = sq.score_case(res, c["gt"])
        for i, name in enumerate(c["classes"]):
            if res.valid[i] and name in ("Car", "Pedestrian", "Cyclist"):
                rows.setdefault(name, []).append((m["iou3"][i], res.quality[i], res.score[i]))
    # KITTI's pedestrians are 32 boxes, 15 of them one Sensor-Fusion person in near-duplicate
    # frames whose boxes all lie at 3D IoU 0.49-0.54 since the bottom edge sets their height
    # (seek::elevation): a rank within that band is noise. They are ranked pooled with the
    # nuScenes pedestrians, and there the oracle score ranks as well (docs/seeker-fidelity.md)
    for c in sq.nuscenes_cases(DATA, min_lidar_pts=1) + sq.dataroot_cases(DATA, min_lidar_pts=1):
        res = fnp.seek(**c["kw"], config=FIXED)
        m = sq.score_case(res, c["gt"])
        for i, name in enumerate(c["classes"]):
            if res.valid[i] and sq.NUSC_GROUPS[name] == "pedestrian":
                rows["Pedestrian"].append((m["iou3"][i], res.quality[i], res.score[i]))
    for name, r in rows.items():
        a = np.array(r)
        rho_q, rho_s = sq.spearman(a[:, 1], a[:, 0]), sq.spearman(a[:, 2], a[:, 0])
        assert rho_q > 0.3, (name, rho_q, rho_s)
        if name != "Pedestrian":
            assert rho_q > rho_s, (name, rho_q, rho_s)


@needs_data
def test_the_bottom_edge_puts_boxes_at_their_objects_height_on_every_source():
    """seek::elevation on the shared data: with the 2D box's bottom edge weighed against the
    ground (``ground_sigma`` 0.2 m), the median error of the found boxes' bottom height falls
    to 0.55 of the ground's alone or less, on every KITTI source and both nuScenes sets (it
    fell 2-12 x: 0.04-0.14 m -> 0.01 m on KITTI, 0.097 -> 0.044 m on the keyframe, 0.164 ->
    0.084 m on the scene)."""
    groups = shared_sources()
    ground_alone = dataclasses.replace(FIXED, ground_sigma=0.0)
    for src, cases in groups.items():
        err = {}
        for name, config in (("edge", FIXED), ("ground", ground_alone)):
            e = []
            for c in cases:
                res = fnp.seek(**c["kw"], config=config)
                b, g = res.boxes[res.valid], c["gt"][res.valid]
                e.append(np.abs((b[:, 2] - b[:, 5] / 2) - (g[:, 2] - g[:, 5] / 2)))
            err[name] = float(np.median(np.concatenate(e)))
        assert err["edge"] <= 0.55 * err["ground"], (src, err)
