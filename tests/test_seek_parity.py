"""fnp.seek against the plain numpy seeker of benches/reference (`seek_frame_numpy`).

With a `SeekerConfig` equal to the reference's ``SeekParams()`` (its candidate
grid, gates and weights; no 2D filters; the clamped projection and the
mid-frustum height of the authors' code; no refinement), `fnp.seek` must choose
the same box as ``seek_frame_numpy`` for every frustum of the nusc1, nusc10 and
kitti frames. "Same box" is 3D IoU >= 0.999 (so headings h and h + pi/2 of a
square footprint, and 0 vs pi, count as the same box) and the same validity.
The reference lives in the repository, so these tests need nothing beside it.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import fnp
from fnp.seeker import KITTI_ANCHORS_AUTHORS, NUSCENES_ANCHORS, SeekerConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
import reference as pr  # noqa: E402  (benches/reference: workloads, numpy kernels, numpy seeker)

EXPECTED = {"nusc1": 40, "nusc10": 40, "kitti": 15}


def calibs(fr) -> list[fnp.Calib]:
    out = []
    for cam in fr.cams:
        T = np.eye(4)
        T[:3, :3] = cam.R
        T[:3, 3] = -cam.R @ cam.c
        out.append(fnp.Calib(cam.K, T, cam.width, cam.height, cam.name))
    return out


def config_for(fr, sp) -> SeekerConfig:
    if fr.spec.cams == "kitti1":
        table = {k.lower(): v for k, v in KITTI_ANCHORS_AUTHORS.items()}
        classes = pr.KITTI_CLASSES
    else:
        table = dict(NUSCENES_ANCHORS)
        classes = pr.NUSC_CLASSES
    anchors = {name: table[name] for name in classes}
    # the anchors are the same numbers in both tables
    np.testing.assert_allclose(np.array(list(anchors.values())), fr.anchors, rtol=0, atol=1e-6)
    return SeekerConfig(**pr.fnp_knobs(sp), nms_2d=None, min_score=0.0, anchors=anchors)


def differing(ref, res) -> list[str]:
    """One line per frustum where `res` is not the same box as the numpy seeker's ``ref``."""
    bad = []
    for i, (box, score) in enumerate(ref):
        if box is None:
            same = not res.valid[i]
            iou = float("nan")
        else:
            iou = float(fnp.iou_3d(np.asarray(box, np.float32)[None], res.boxes[i : i + 1])[0, 0])
            same = bool(res.valid[i]) and iou >= 0.999
        if not same:
            bad.append(
                f"frustum {i}: reference box {None if box is None else np.round(box, 4).tolist()} "
                f"score {score:.6f}; fnp box {np.round(res.boxes[i], 4).tolist()} score "
                f"{res.score[i]:.6f} valid {bool(res.valid[i])} reason {res.reason[i]!r} "
                f"3D IoU {iou:.5f}"
            )
    return bad


@pytest.fixture(scope="module", params=list(EXPECTED))
def case(request):
    fr = pr.make_frame(request.param)
    sp = pr.SeekParams()
    return request.param, fr, sp, pr.seek_frame_numpy(fr, sp)


def test_same_box_every_frustum(case):
    name, fr, sp, ref = case
    cfg = config_for(fr, sp)
    res = fnp.seek(
        fr.points,
        fr.boxes2d,
        calibs(fr),
        labels=[cfg.classes[int(c)] for c in fr.box_cls],
        cameras=fr.box_cam,
        config=cfg,
    )
    assert len(res) == len(ref) == EXPECTED[name]
    bad = differing(ref, res)
    matched = len(ref) - len(bad)
    assert not bad, f"{name}: {matched}/{len(ref)} frustums match\n" + "\n".join(bad)


def test_scores_agree(case):
    """The oracle score of the chosen box is the reference's (float32 vs float64)."""
    name, fr, sp, ref = case
    cfg = config_for(fr, sp)
    res = fnp.seek(
        fr.points, fr.boxes2d, calibs(fr), labels=fr.box_cls.tolist(), cameras=fr.box_cam, config=cfg
    )
    want = np.array([s if b is not None else np.nan for b, s in ref])
    ok = np.isfinite(want)
    np.testing.assert_allclose(res.score[ok], want[ok], atol=2e-5, err_msg=name)


@pytest.mark.parametrize("spec", ["nusc1", "kitti"])
@pytest.mark.parametrize("seed", [11, 14, 15])  # (KITTI seeds 12, 13 place too few objects)
def test_same_box_on_other_scenes(spec, seed):
    """The same comparison on scenes the benchmark never times (other seeds of the
    workload generators): the per-candidate depth windows, the region filter of the
    crop and the block kernels must not depend on the three benchmark frames."""
    fs = dataclasses.replace(pr.FRAMES[spec], seed=seed, name=f"{spec}-{seed}")
    fr = pr.make_frame(fs)
    sp = pr.SeekParams()
    ref = pr.seek_frame_numpy(fr, sp)
    cfg = config_for(fr, sp)
    res = fnp.seek(fr.points, fr.boxes2d, calibs(fr), labels=fr.box_cls.tolist(), cameras=fr.box_cam,
                   config=cfg)
    bad = differing(ref, res)
    assert not bad, f"{fs.name}: {len(ref) - len(bad)}/{len(ref)} frustums match\n" + "\n".join(bad)


# docs/performance.md section 3.4: the workload fingerprints (float64 sums of the points and
# of the 2D boxes, total frustum points), so the in-repo workloads are the documented ones.
FINGERPRINTS = {
    "nusc1": (-17077.503569, 107463.4459, 9529),
    "kitti": (-255999.476345, 21308.1407, 7312),
}


@pytest.mark.parametrize("name", list(FINGERPRINTS))
def test_workload_fingerprints(name):
    fr = pr.make_frame(name)
    pts_sum, boxes_sum, frustum_points = FINGERPRINTS[name]
    assert fr.points.shape == (pr.FRAMES[name].n_points, 3)
    assert float(np.sum(fr.points, dtype=np.float64)) == pytest.approx(pts_sum, abs=1e-6)
    assert float(np.sum(fr.boxes2d, dtype=np.float64)) == pytest.approx(boxes_sum, abs=1e-4)
    crop = pr.frustum_crop_numpy(fr.points, fr.cams, fr.boxes2d, fr.box_cam)
    assert sum(len(idx) for idx, _ in crop) == frustum_points
