"""The scene splits fnp embeds (`fnp.data.nuscenes_splits`) are nuscenes-devkit's, and fnp
resolves a split name as the devkit does.

* the embedded lists equal ``create_splits_scenes()`` (names, order, the same seven splits), and
  the module is exactly what ``scripts/nuscenes_splits.py`` writes from the installed devkit;
* `fnp.data.devkit.split_scene_names` gives what the devkit's ``get_scenes_of_split`` gives,
  predefined names before ``<version>/splits.json`` (which may not override them);
* on the real scene-0523 dataroot (a ``val`` scene), fnp's GT of ``eval_set="val"`` holds the
  samples the devkit's ``load_gt`` picks for ``val``.

Runs in the devkit environment (see test_nuscenes_devkit.py); skipped where nuscenes-devkit or
the data is absent.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed (bash scripts/test makes .venv-devkit)")

from nuscenes.utils import splits as dk  # noqa: E402

from fnp.data import nuscenes_splits  # noqa: E402
from fnp.data.devkit import split_scene_names  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SCENE = REPO.parent / "shared" / "data" / "nuscenes" / "scene-0523"


def test_embedded_lists_equal_create_splits_scenes() -> None:
    theirs = dk.create_splits_scenes()
    assert list(nuscenes_splits.SCENE_SPLITS) == list(theirs)
    for name, scenes in theirs.items():
        assert list(nuscenes_splits.SCENE_SPLITS[name]) == list(scenes), name


def test_module_is_what_the_script_writes() -> None:
    spec = importlib.util.spec_from_file_location("gen", REPO / "scripts" / "nuscenes_splits.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    version = importlib.metadata.version("nuscenes-devkit")
    text = gen.render({k: list(v) for k, v in dk.create_splits_scenes().items()}, version)
    path = Path(nuscenes_splits.__file__)
    if nuscenes_splits.DEVKIT_VERSION != version:
        pytest.fail(f"{path} was generated from nuscenes-devkit {nuscenes_splits.DEVKIT_VERSION}, the "
                    f"installed one is {version}: regenerate it with scripts/nuscenes_splits.py")
    assert path.read_text(encoding="utf-8") == text


def test_resolution_order_is_the_devkits(tmp_path: Path) -> None:
    version = "v1.0-trainval"
    (tmp_path / version).mkdir()
    custom = {"val": ["scene-0523"], "mine": ["scene-0001"]}  # "val" may not override the devkit's
    (tmp_path / version / "splits.json").write_text(json.dumps(custom))
    nusc = SimpleNamespace(dataroot=str(tmp_path), version=version)  # all get_scenes_of_split reads
    for name in ("val", "train", "mini_val", "mine"):
        theirs = dk.get_scenes_of_split(name, nusc)
        assert list(split_scene_names(name, tmp_path, version)) == list(theirs), name
    with pytest.raises(ValueError):
        dk.get_scenes_of_split("nope", nusc)
    with pytest.raises(ValueError, match="nope"):
        split_scene_names("nope", tmp_path, version)


@pytest.mark.skipif(not (SCENE / "v1.0-trainval").is_dir(), reason=f"no dataroot at {SCENE}")
def test_val_of_the_real_scene_is_the_devkits() -> None:
    from nuscenes import NuScenes
    from nuscenes.eval.common.loaders import load_gt
    from nuscenes.eval.detection.data_classes import DetectionBox

    from fnp.eval.nuscenes_files import load_gt_dataroot

    nusc = NuScenes(version="v1.0-trainval", dataroot=str(SCENE), verbose=False)
    theirs = load_gt(nusc, "val", DetectionBox, verbose=False)
    mine = load_gt_dataroot(SCENE, "v1.0-trainval", "val")
    assert len(theirs.sample_tokens) == 40
    assert sorted(mine.tokens) == sorted(theirs.sample_tokens)
    for tok in theirs.sample_tokens:
        assert len(mine.frames[tok].boxes) == len(theirs[tok]), tok
