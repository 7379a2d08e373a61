"""docs/datasets.md: the blocks marked ``<!-- tested: NAME -->`` run as written, on the real frames
of ../shared/data (skipped where absent): KITTI frames 000000-000005 as a download with an
ImageSets/train.txt, the nuScenes scene-0523 dataroot."""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fnp

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "datasets.md"
DATA = REPO.parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod" / "training"
SCENE = DATA / "nuscenes" / "scene-0523"


def doc_block(name: str) -> str:
    text = DOC.read_text()
    m = re.search(rf"<!-- tested: {name} -->\s*```bash\n(.*?)```", text, re.S)
    assert m, f"{DOC}: no block marked <!-- tested: {name} -->"
    return m.group(1)


def run_block(block: str, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    # `fnp` as the installed entry point would run it: this interpreter, this checkout
    script = f'fnp() {{ "{sys.executable}" -m fnp "$@"; }}\nset -euo pipefail\n{block}'
    full = {**os.environ, **env, "PYTHONPATH": str(Path(fnp.__file__).resolve().parents[1])}
    return subprocess.run(["bash", "-c", script], cwd=cwd, env=full, capture_output=True, text=True,
                          timeout=600)


def test_the_doc_marks_both_blocks() -> None:
    assert "fnp infos --kitti" in doc_block("kitti")
    assert "fnp infos --nuscenes" in doc_block("nuscenes")


@pytest.mark.skipif(not (AVOD / "velodyne").is_dir(), reason=f"KITTI frames not found at {AVOD}")
def test_kitti_block_runs_as_written(tmp_path: Path) -> None:
    kitti = tmp_path / "kitti"
    (kitti / "training").mkdir(parents=True)
    for sub in ("calib", "image_2", "label_2", "velodyne"):
        (kitti / "training" / sub).symlink_to(AVOD / sub)
    (kitti / "ImageSets").mkdir()
    (kitti / "ImageSets" / "train.txt").write_text("\n".join(f"{i:06d}" for i in range(6)))
    work = tmp_path / "work"
    work.mkdir()
    r = run_block(doc_block("kitti"), work, {"KITTI": str(kitti)})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert sorted(p.stem for p in (work / "seek_kitti").glob("*.txt")) == [f"{i:06d}" for i in range(6)]
    assert "Car" in r.stdout  # the AP table
    with (kitti / "kitti_infos_train_fnp.pkl").open("rb") as f:
        infos = pickle.load(f)  # noqa: S301 - written by this test
    assert len(infos) == 6 and (kitti / "gt_database_fnp").is_dir()


@pytest.mark.skipif(not (SCENE / "v1.0-trainval").is_dir(), reason=f"nuScenes dataroot not found at {SCENE}")
def test_nuscenes_block_runs_as_written(tmp_path: Path) -> None:
    import json

    r = run_block(doc_block("nuscenes"), tmp_path, {"NUSCENES": str(SCENE), "SCENES": "scene-0523"})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    res = json.loads((tmp_path / "seek_nusc" / "results_nusc.json").read_text())
    assert len(res["results"]) == 40
    assert json.loads((tmp_path / "seek_nusc" / "metrics.json").read_text())["samples"] == 40
    with (tmp_path / "nuscenes_infos_fnp.pkl").open("rb") as f:
        info = pickle.load(f)  # noqa: S301 - written by this test
    assert len(info["data_list"]) == 40
