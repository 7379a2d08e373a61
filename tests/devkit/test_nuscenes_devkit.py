"""fnp.eval's nuScenes metric against the official nuscenes-devkit, on random scenes.

nuscenes-devkit pins numpy < 2, so these tests run in their own environment: ``bash
scripts/test`` makes ``.venv-devkit`` (nuscenes-devkit, numpy < 2, pytest and the fnp wheel it
has just built) and runs this folder there; the main suite runs on the numpy that ``pip
install .`` gives and does not collect this folder (``norecursedirs`` in pyproject.toml). By
hand: ``.venv-devkit/bin/python -m pytest --confcutdir=tests/devkit tests/devkit``.
"""

from __future__ import annotations

import numpy as np
import pytest

from fnp import eval as fe

pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed (bash scripts/test makes .venv-devkit)")


def _random_scene(rng: np.random.Generator, n_frames: int, classes: tuple[str, ...]):
    gts, dets = [], []
    for _ in range(n_frames):
        m = int(rng.integers(0, 8))
        gb = np.column_stack([
            rng.uniform(-40, 40, (m, 2)), rng.uniform(-1, 1, m),
            rng.uniform(0.5, 5, (m, 3)), rng.uniform(-np.pi, np.pi, m),
        ])
        gn = rng.choice(classes, m)
        # predictions: noisy copies of some GT (right or wrong class) plus clutter
        keep = rng.random(m) < 0.8
        pb = gb[keep].copy()
        pb[:, :2] += rng.normal(0, 0.8, (len(pb), 2))
        pb[:, 3:6] *= rng.uniform(0.7, 1.3, (len(pb), 3))
        pb[:, 6] += rng.normal(0, 0.5, len(pb))
        pn = np.where(rng.random(len(pb)) < 0.85, gn[keep], rng.choice(classes, len(pb)))
        k = int(rng.integers(0, 5))
        cb = np.column_stack([
            rng.uniform(-40, 40, (k, 2)), rng.uniform(-1, 1, k),
            rng.uniform(0.5, 5, (k, 3)), rng.uniform(-np.pi, np.pi, k),
        ])
        pb = np.vstack([pb, cb])
        pn = np.concatenate([pn, rng.choice(classes, k)])
        scores = np.round(rng.random(len(pb)), 1)  # coarse: many ties
        gts.append(fe.GTBoxes(gn, gb, num_pts=rng.integers(1, 50, m)))
        dets.append(fe.DetBoxes(pn, pb, scores))
    return gts, dets


def _to_devkit(gts, dets):
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.data_classes import DetectionBox
    from pyquaternion import Quaternion

    def mk(token, name, b, score, npts):
        return DetectionBox(
            sample_token=token,
            translation=tuple(float(v) for v in b[:3]),
            size=(float(b[4]), float(b[3]), float(b[5])),  # (w, l, h)
            rotation=tuple(float(v) for v in Quaternion(axis=[0, 0, 1], angle=float(b[6]))),
            ego_translation=tuple(float(v) for v in b[:3]),
            num_pts=int(npts),
            detection_name=str(name),
            detection_score=float(score),
        )

    gt_eb, pr_eb = EvalBoxes(), EvalBoxes()
    for f, (g, d) in enumerate(zip(gts, dets, strict=True)):
        tok = f"s{f}"
        gt_eb.add_boxes(tok, [mk(tok, n, b, -1.0, p)
                              for n, b, p in zip(g.names, g.boxes, g.num_pts, strict=True)])
        pr_eb.add_boxes(tok, [mk(tok, n, b, s, -1)
                              for n, b, s in zip(d.names, d.boxes, d.scores, strict=True)])
    return gt_eb, pr_eb


@pytest.mark.parametrize("seed", [0, 1])
def test_nusc_matches_devkit(seed):
    algo = pytest.importorskip(
        "nuscenes.eval.detection.algo",
        reason="nuscenes-devkit not installed (pip install nuscenes-devkit)",
    )
    from nuscenes.eval.common.utils import center_distance

    rng = np.random.default_rng(seed)
    classes = ("car", "pedestrian", "barrier", "traffic_cone")
    gts, dets = _random_scene(rng, 40, classes)
    gt_eb, pr_eb = _to_devkit(gts, dets)
    checked = 0
    for cls in classes:
        for th in fe.NUSC_DIST_THS:
            ref = algo.accumulate(gt_eb, pr_eb, cls, center_distance, th)
            ours = fe.nusc_accumulate(gts, dets, cls, th)
            for key in ("recall", "precision", "confidence", "trans_err", "scale_err",
                        "orient_err"):
                np.testing.assert_allclose(getattr(ours, key), getattr(ref, key),
                                           rtol=1e-9, atol=1e-9, err_msg=f"{cls} {th} {key}")
            assert fe.nusc_calc_ap(ours, 0.1, 0.1) == pytest.approx(
                algo.calc_ap(ref, 0.1, 0.1), abs=1e-12)
            for m in fe.NUSC_TP_METRICS:
                assert fe.nusc_calc_tp(ours, 0.1, m) == pytest.approx(
                    algo.calc_tp(ref, 0.1, m), abs=1e-9)
            checked += ref.max_recall_ind > 0
    assert checked >= 8  # the comparison saw real matches, not only "no predictions"


def test_nusc_filter_matches_devkit():
    pytest.importorskip("nuscenes.eval.common.loaders",
                        reason="nuscenes-devkit not installed (pip install nuscenes-devkit)")
    from nuscenes.eval.common.loaders import filter_eval_boxes

    rng = np.random.default_rng(3)
    gts, dets = _random_scene(rng, 10, ("car", "pedestrian", "barrier"))
    for g in gts:  # make the range and point filters bite
        g.boxes[:, :2] *= 1.6
        g.ego_dist = np.hypot(g.boxes[:, 0], g.boxes[:, 1])
        g.num_pts[::3] = 0
    gt_eb, _ = _to_devkit(gts, dets)
    class _NoBikeRacks:  # the bike-rack step reads sample annotations; give it none
        def get(self, table, token):
            return {"anns": []}

    ref = filter_eval_boxes(_NoBikeRacks(), gt_eb, dict(fe.NUSC_CLASS_RANGE))
    ours, _ = fe.nusc_filter(gts, dets)
    for f, g in enumerate(ours):
        assert [b.detection_name for b in ref[f"s{f}"]] == g.names.tolist()
        np.testing.assert_allclose(
            np.reshape([b.translation[:2] for b in ref[f"s{f}"]], (-1, 2)), g.boxes[:, :2]
        )


def test_nuscenes_eval_matches_devkit_pipeline():
    """End to end: devkit filter + accumulate + calc_ap/calc_tp per class vs nuscenes_eval."""
    algo = pytest.importorskip(
        "nuscenes.eval.detection.algo",
        reason="nuscenes-devkit not installed (pip install nuscenes-devkit)",
    )
    from nuscenes.eval.common.loaders import filter_eval_boxes
    from nuscenes.eval.common.utils import center_distance

    class _NoBikeRacks:
        def get(self, table, token):
            return {"anns": []}

    rng = np.random.default_rng(7)
    gts, dets = _random_scene(rng, 30, fe.NUSC_CLASSES)
    for g, d in zip(gts, dets, strict=True):
        g.boxes[:, :2] *= 1.4
        g.ego_dist = np.hypot(g.boxes[:, 0], g.boxes[:, 1])
        d.boxes[:, :2] *= 1.4
        d.ego_dist = np.hypot(d.boxes[:, 0], d.boxes[:, 1])
    gt_eb, pr_eb = _to_devkit(gts, dets)
    rng_map = dict(fe.NUSC_CLASS_RANGE)
    gt_eb = filter_eval_boxes(_NoBikeRacks(), gt_eb, rng_map)
    pr_eb = filter_eval_boxes(_NoBikeRacks(), pr_eb, rng_map)
    ours = fe.nuscenes_eval(gts, dets)
    for c, cls in enumerate(fe.NUSC_CLASSES):
        aps = [algo.calc_ap(algo.accumulate(gt_eb, pr_eb, cls, center_distance, th), 0.1, 0.1)
               for th in fe.NUSC_DIST_THS]
        np.testing.assert_allclose(ours.ap[c], aps, atol=1e-12, err_msg=cls)
        md = algo.accumulate(gt_eb, pr_eb, cls, center_distance, 2.0)
        for m in fe.NUSC_TP_METRICS:
            if cls == "traffic_cone" and m == "orient_err":
                continue
            assert ours.tp_errors[m][c] == pytest.approx(algo.calc_tp(md, 0.1, m), abs=1e-9)
    assert 0.0 < ours.mean_ap < 1.0
    tp_scores = [max(0.0, 1 - ours.mean_tp_errors[m]) for m in fe.NUSC_TP_METRICS]
    assert ours.nds_no_vel_attr == pytest.approx((5 * ours.mean_ap + sum(tp_scores)) / 8)
