"""End to end against the official evaluation: a synthetic dataroot (fnp.sim.nuscenes_dataroot),
a results file written by fnp (fnp.data.nuscenes_results), nuscenes-devkit's ``NuScenes`` +
``DetectionEval`` on them, and ``fnp eval --nuscenes`` on the same files: mAP, per-class AP,
TP errors and NDS agree to 1e-6.

Runs in the devkit environment (numpy < 2 + nuscenes-devkit; see test_nuscenes_devkit.py);
skipped where nuscenes-devkit is not installed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed (bash scripts/test makes .venv-devkit)")

from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.detection.config import config_factory  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402

from fnp import cli  # noqa: E402
from fnp.classes import NUSC_CLASS_ATTRIBUTES, NUSC_CLASSES  # noqa: E402
from fnp.data.nuscenes_results import SampleDetections, write_results  # noqa: E402
from fnp.eval import nuscenes_eval  # noqa: E402
from fnp.eval.nuscenes_files import load_gt, results_frames  # noqa: E402
from fnp.sim.nuscenes_dataroot import write_dataroot  # noqa: E402

TOL = 1e-6


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc")
    return write_dataroot(root, n_scenes=3, samples_per_scene=3, seed=1)


def _detections(ds, rng, velocity=True, attributes=True, extra=0):
    """Noisy copies of most GT (some with the wrong class), clutter, coarse (tied) scores."""
    out = []
    for s in ds.eval_samples():
        m = len(s.boxes)
        keep = rng.random(m) < 0.85
        b = s.boxes[keep].copy()
        b[:, :2] += rng.normal(0, 0.4, (len(b), 2))
        b[:, 2] += rng.normal(0, 0.1, len(b))
        b[:, 3:6] *= rng.uniform(0.8, 1.25, (len(b), 3))
        b[:, 6] += rng.normal(0, 0.3, len(b))
        names = [n if rng.random() < 0.9 else str(rng.choice(NUSC_CLASSES))
                 for n in np.asarray(s.names)[keep]]
        vel = s.velocity[keep] + rng.normal(0, 0.7, (len(b), 2))
        k = 6 + extra
        clutter = np.column_stack([rng.uniform(-45, 45, (k, 2)), rng.uniform(-2, 0, k),
                                   rng.uniform(0.4, 6, (k, 3)), rng.uniform(-np.pi, np.pi, k)])
        b = np.vstack([b, clutter])
        names += list(rng.choice(NUSC_CLASSES, k))
        vel = np.vstack([vel, rng.normal(0, 2, (k, 2))])
        attrs = None
        if attributes:
            attrs = [str(rng.choice(NUSC_CLASS_ATTRIBUTES[n])) if NUSC_CLASS_ATTRIBUTES[n] else ""
                     for n in names]
            gt_attr = dict(zip(range(m), s.attributes, strict=True))
            for r, j in enumerate(np.flatnonzero(keep)):  # mostly right where the class is
                if names[r] == s.names[j] and rng.random() < 0.7:
                    attrs[r] = gt_attr[j]
        scores = np.round(rng.random(len(b)), 2)
        out.append(SampleDetections(s.token, b, scores, names, s.lidar2ego, s.ego2global,
                                    velocity=vel if velocity else None, attributes=attrs))
    return out


def _devkit(ds, results, out):
    nusc = NuScenes(version=ds.version, dataroot=str(ds.root), verbose=False)
    ev = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(results), ds.eval_set,
                       str(out), verbose=False)
    return ev.main(plot_examples=0, render_curves=False)


def _compare(summary, res):
    assert res.mean_ap == pytest.approx(summary["mean_ap"], abs=TOL)
    for c, cls in enumerate(res.classes):
        for t, th in enumerate(res.dist_ths):
            assert res.ap[c, t] == pytest.approx(summary["label_aps"][cls][th], abs=TOL), (cls, th)
        for m, v in summary["label_tp_errors"][cls].items():
            ours = res.tp_errors[m][c]
            if np.isnan(v):
                assert np.isnan(ours), (cls, m)
            else:
                assert ours == pytest.approx(v, abs=TOL), (cls, m)
    for m, v in summary["tp_errors"].items():
        assert res.mean_tp_errors[m] == pytest.approx(v, abs=TOL), m
    assert res.nds_devkit == pytest.approx(summary["nd_score"], abs=TOL)


def test_official_nds_matches_devkit(dataroot, tmp_path):
    rng = np.random.default_rng(0)
    results = tmp_path / "results_nusc.json"
    rep = write_results(results, _detections(dataroot, rng))
    assert rep.velocity_given and rep.num_boxes > 50
    summary = _devkit(dataroot, results, tmp_path / "devkit")
    assert 0.05 < summary["mean_ap"] < 0.95  # a real mix of TPs, FPs and misses
    gt = load_gt(dataroot.root, dataroot.version, dataroot.eval_set)
    _, g, d = results_frames(results, gt)
    res = nuscenes_eval(g, d)
    _compare(summary, res)
    assert res.nds_variant == "official"
    assert res.nds == pytest.approx(summary["nd_score"], abs=TOL)
    # the CLI prints and writes the same numbers
    out = tmp_path / "metrics.json"
    assert cli.main(["eval", "--nuscenes", str(dataroot.root), "--results", str(results),
                     "--json", str(out)]) == 0
    js = json.loads(out.read_text())
    assert js["mAP"] == pytest.approx(summary["mean_ap"], abs=TOL)
    assert js["NDS"] == pytest.approx(summary["nd_score"], abs=TOL)
    assert js["NDS_variant"] == "official"
    for m, v in summary["tp_errors"].items():
        assert js["tp_errors"][m] == pytest.approx(v, abs=TOL)
    for cls, ap in summary["mean_dist_aps"].items():
        assert js["per_class"][cls]["AP"] == pytest.approx(ap, abs=TOL)


def test_defaults_without_velocity_or_attributes(dataroot, tmp_path):
    """Writer defaults (zero velocity, the baselines' attributes): the devkit's numbers are
    still reproduced, and fnp's NDS drops to the labelled no-velocity variant."""
    rng = np.random.default_rng(1)
    results = tmp_path / "results_nusc.json"
    with pytest.warns(UserWarning, match="mAVE"):
        write_results(results, _detections(dataroot, rng, velocity=False, attributes=False))
    summary = _devkit(dataroot, results, tmp_path / "devkit")
    gt = load_gt(dataroot.root, dataroot.version, dataroot.eval_set)
    res = nuscenes_eval(*results_frames(results, gt)[1:])
    _compare(summary, res)
    assert res.nds_variant == "no_vel"
    assert res.nds != pytest.approx(summary["nd_score"], abs=TOL)


def test_info_file_gt_matches_devkit(dataroot, tmp_path):
    """GT from the mmdetection3d info file of the same keyframes: mAP and the geometric and
    velocity errors equal the devkit's (infos carry no attributes: AAE is 1, NDS no_attr)."""
    rng = np.random.default_rng(2)
    results = tmp_path / "results_nusc.json"
    write_results(results, _detections(dataroot, rng))
    summary = _devkit(dataroot, results, tmp_path / "devkit")
    gt = load_gt(dataroot.info_path)
    res = nuscenes_eval(*results_frames(results, gt)[1:])
    assert res.mean_ap == pytest.approx(summary["mean_ap"], abs=TOL)
    for m in ("trans_err", "scale_err", "orient_err", "vel_err"):
        assert res.mean_tp_errors[m] == pytest.approx(summary["tp_errors"][m], abs=TOL), m
    assert res.nds_variant == "no_attr"


def test_box_cap_is_accepted_by_the_devkit(dataroot, tmp_path):
    rng = np.random.default_rng(3)
    dets = _detections(dataroot, rng, extra=600)
    results = tmp_path / "results_nusc.json"
    with pytest.warns(UserWarning, match="500-per-sample"):
        rep = write_results(results, dets)
    assert rep.num_cut > 0
    summary = _devkit(dataroot, results, tmp_path / "devkit")  # load_prediction's 500 check
    gt = load_gt(dataroot.root, dataroot.version, dataroot.eval_set)
    _compare(summary, nuscenes_eval(*results_frames(results, gt)[1:]))
