"""``fnp eval --nuscenes DATAROOT`` on the real scene-0523 dataroot of ../shared/data equals
nuscenes-devkit's ``DetectionEval`` (detection_cvpr_2019) on mAP, per-class AP at every distance,
the TP errors and NDS, to 1e-6, for the results ``fnp seek --nuscenes DATAROOT --gt2d`` writes.

The devkit evaluates an ``eval_set`` named in ``<version>/splits.json`` (devkit >= 1.2), so the
test builds a dataroot of links to the shared tables and samples plus such a file; fnp evaluates
the shared dataroot itself with ``--scenes``. Runs in the devkit environment (see
test_nuscenes_devkit.py); skipped where nuscenes-devkit or the data is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed (bash scripts/test makes .venv-devkit)")

from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.detection.config import config_factory  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402

from fnp import cli  # noqa: E402

SCENE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "nuscenes" / "scene-0523"
VERSION = "v1.0-trainval"
TOL = 1e-6
pytestmark = pytest.mark.skipif(not (SCENE / VERSION).is_dir(), reason=f"no dataroot at {SCENE}")


@pytest.fixture(scope="module")
def seek_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("seek")
    assert cli.main(["seek", "--nuscenes", str(SCENE), "--gt2d", "--out", str(out)]) == 0
    return out / "results_nusc.json"


def _devkit_root(tmp: Path) -> Path:
    root = tmp / "root"
    (root / VERSION).mkdir(parents=True)
    for t in (SCENE / VERSION).glob("*.json"):
        (root / VERSION / t.name).symlink_to(t)
    (root / VERSION / "splits.json").write_text(json.dumps({"scene0523": ["scene-0523"]}))
    (root / "samples").symlink_to(SCENE / "samples")
    return root


def test_fnp_eval_equals_detection_eval_on_the_real_scene(seek_results: Path, tmp_path: Path) -> None:
    root = _devkit_root(tmp_path)
    nusc = NuScenes(version=VERSION, dataroot=str(root), verbose=False)
    ev = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(seek_results), "scene0523",
                       str(tmp_path / "devkit"), verbose=False)
    summary = ev.main(plot_examples=0, render_curves=False)
    assert 0.05 < summary["mean_ap"] < 0.95
    out = tmp_path / "fnp.json"
    assert cli.main(["eval", "--nuscenes", str(SCENE), "--results", str(seek_results),
                     "--scenes", "scene-0523", "--nds", "official", "--json", str(out)]) == 0
    js = json.loads(out.read_text())
    assert js["samples"] == 40
    assert js["mAP"] == pytest.approx(summary["mean_ap"], abs=TOL)
    assert js["NDS"] == pytest.approx(summary["nd_score"], abs=TOL)
    for m, v in summary["tp_errors"].items():
        assert js["tp_errors"][m] == pytest.approx(v, abs=TOL), m
    for cls, ap in summary["mean_dist_aps"].items():
        assert js["per_class"][cls]["AP"] == pytest.approx(ap, abs=TOL), cls
    # per class, every distance threshold and TP error
    from fnp.eval import nuscenes_eval
    from fnp.eval.nuscenes_files import load_gt, results_frames

    res = nuscenes_eval(*results_frames(seek_results, load_gt(SCENE, VERSION, scenes=["scene-0523"]))[1:])
    for c, cls in enumerate(res.classes):
        for t, th in enumerate(res.dist_ths):
            assert res.ap[c, t] == pytest.approx(summary["label_aps"][cls][th], abs=TOL), (cls, th)
        for m, v in summary["label_tp_errors"][cls].items():
            ours = res.tp_errors[m][c]
            assert (np.isnan(ours) and np.isnan(v)) or ours == pytest.approx(v, abs=TOL), (cls, m)
    # the same eval set through splits.json, as the devkit reads it
    out2 = tmp_path / "fnp2.json"
    assert cli.main(["eval", "--nuscenes", str(root), "--results", str(seek_results),
                     "--eval-set", "scene0523", "--nds", "official", "--json", str(out2)]) == 0
    assert json.loads(out2.read_text())["mAP"] == pytest.approx(summary["mean_ap"], abs=TOL)
