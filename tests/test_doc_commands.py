"""Every shell block of README.md and docs/*.md runs as written (issue 26).

Each ```bash / ```sh block is run by bash (``set -euo pipefail``) in a fresh folder
laid out as the docs assume, on the real data of ``../shared/data``:

* ``KITTI/`` (also ``data/kitti``): three real KITTI frames (``kitti/avod`` 000000-000002:
  ``training/{calib,image_2,label_2,velodyne}``) and ``ImageSets/train.txt`` (000000, 000001),
  ``val.txt`` (000002); ``$KITTI`` points at it;
* ``data/nuscenes/nuscenes_infos_train.pkl`` and ``INFO.pkl``: the real nuScenes sample's
  mmdetection3d info (``nuscenes/mmdetection3d``) with its ``samples/``;
* ``$NUSCENES``: the real scene-0523 devkit dataroot, ``$SCENES=scene-0523``;
* placeholders the docs name for a user's own files: ``PRED`` (a detector's predictions:
  the folder the block's ``fnp predict`` writes), ``preds/r1``, ``preds/r2`` (another
  detector's predictions on the training frames: the labels with a score, ``label_2``'s
  boxes, as a stand-in).

What is substituted, and only that: ``fnp`` is this interpreter's ``-m fnp`` on the fnp
under test; the hub ids of ``--model`` are tiny random local models of the same family
(`fnp.detect2d.save_random_detector`: no download; their boxes are noise). What is not run
(listed in `NOT_RUN`, each with its reason): package installs, the test suite itself,
benchmarks, an 8-rank torchrun. Each block's entry in `PLAN` says what it must write.
A block without an entry fails `test_every_block_has_a_plan`, so a new doc block is run
from the day it is written. Blocks that fail only because of a point of issue 26 that
another change fixes are marked ``xfail(strict=True)`` with that point: they must flip.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import fnp

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod" / "training"
NUSC_INFO_DIR = DATA / "nuscenes" / "mmdetection3d"
NUSC_INFO = NUSC_INFO_DIR / "n015-2018-07-24-11-22-45+0800.pkl"
SCENE = DATA / "nuscenes" / "scene-0523"
FRAMES = [f"{i:06d}" for i in range(3)]  # few: the training blocks run the full loop on them
TRAIN, VAL = FRAMES[:2], FRAMES[2:]
# the fnp this process imported (site-packages or a built checkout), for the blocks' `fnp`
FNP_PATH = str(Path(fnp.__file__).resolve().parents[1])

#: command prefixes that are not run, and why
NOT_RUN = {
    "pip install": "installs fnp: the test runs the fnp already installed",
    "bash scripts/test": "the whole test suite, of which this test is part",
    "python benches/": "a benchmark (minutes each; benches/README.md), run by hand",
    "torchrun --nproc_per_node 8": "8 ranks; tests/test_detect2d.py runs this command on 2 gloo ranks",
}
#: hub ids in the docs -> the family of the tiny random model that stands in for it
MODELS = {
    "google/owlv2-base-patch16-ensemble": "owlv2",
    "IDEA-Research/grounding-dino-tiny": "grounding-dino",
}


@dataclass(frozen=True)
class Block:
    doc: str  # path relative to the repository
    line: int  # 1-based line of the opening fence
    text: str

    @property
    def key(self) -> tuple[str, str]:
        """(doc, its first command), the block's name in `PLAN`."""
        cmds = [c for c in commands(self.text) if not re.match(r"^[A-Z_]+=", c)]
        return self.doc, cmds[0][:50] if cmds else ""


def commands(text: str) -> list[str]:
    """The block's commands: comments dropped, backslash continuations joined."""
    out: list[str] = []
    cur = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not cur and (not line or line.startswith("#")):
            continue
        cur = f"{cur} {line}" if cur else line
        if cur.endswith("\\"):
            cur = cur[:-1].rstrip()
            continue
        out.append(re.sub(r"\s+#.*$", "", cur))
        cur = ""
    return out


def doc_blocks() -> list[Block]:
    docs = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    found = []
    for d in docs:
        text = d.read_text()
        for m in re.finditer(r"^```(bash|sh|shell)\n(.*?)^```", text, re.M | re.S):
            found.append(Block(str(d.relative_to(REPO)), text[: m.start()].count("\n") + 1, m.group(2)))
    return found


@dataclass(frozen=True)
class Plan:
    """What a block needs and must write. ``check(cwd, stdout)`` asserts its outputs."""

    check: Callable[[Path, str], None]
    needs: tuple[str, ...] = ()  # "kitti", "nuscenes-info", "scene", "kitti-infos", "torch", "models"
    xfail: str | None = None
    skip: str | None = None  # the whole block is not run, and why
    env: dict[str, str] = field(default_factory=dict)


# ------------------------------------------------------------------------------------------
# what each block must write


def _kitti_results(folder: Path, frames: list[str], columns: int = 16) -> None:
    got = sorted(p.stem for p in folder.glob("*.txt"))
    assert got == frames, (folder, got)
    for f in folder.glob("*.txt"):
        for line in f.read_text().splitlines():
            assert len(line.split()) == columns, (f, line)


def _pickle(path: Path) -> object:
    with path.open("rb") as f:
        return pickle.load(f)  # noqa: S301 - written by the block under test


def check_readme_install(cwd: Path, out: str) -> None:
    pass  # every line is an install (NOT_RUN); the block is listed so that a new line is seen


def check_readme_two_commands(cwd: Path, out: str) -> None:
    assert re.search(r"^fixed\s+\d+", out, re.M), out[-2000:]
    m = re.search(r"^written to (.+)/: results.md", out, re.M)
    assert m and (Path(m.group(1)) / "results.md").is_file(), out[-500:]
    assert Path(m.group(1)).parent == cwd.parent / "tmp"  # $TMPDIR, not the working folder
    assert list(cwd.iterdir()) == []


def check_readme_dataset(cwd: Path, out: str) -> None:
    assert (cwd / "dets.jsonl").is_file()
    _kitti_results(cwd / "seek", TRAIN)
    assert len(_pickle(cwd / "KITTI" / "kitti_infos_train_fnp.pkl")) == len(TRAIN)  # type: ignore[arg-type]
    assert (cwd / "runs" / "kitti" / "ckpt.pt").is_file()
    _kitti_results(cwd / "runs" / "pred", VAL)
    assert "recall" in json.loads((cwd / "kitti.json").read_text())
    assert (cwd / "round1").is_dir()


def check_datasets_kitti(cwd: Path, out: str) -> None:
    _kitti_results(cwd / "seek_kitti", TRAIN)
    assert "Car" in out  # the AP table
    kitti = cwd / "KITTI"
    assert len(_pickle(kitti / "kitti_infos_train.pkl")) == len(TRAIN)  # type: ignore[arg-type]
    assert len(_pickle(kitti / "kitti_infos_train_fnp.pkl")) == len(TRAIN)  # type: ignore[arg-type]
    assert (kitti / "gt_database_fnp").is_dir()


def check_datasets_detect(cwd: Path, out: str) -> None:
    assert len((cwd / "dets.jsonl").read_text().splitlines()) == len(FRAMES)
    _kitti_results(cwd / "seek_kitti", TRAIN)


def check_datasets_nuscenes(cwd: Path, out: str) -> None:
    res = json.loads((cwd / "seek_nusc" / "results_nusc.json").read_text())
    assert len(res["results"]) == 40
    assert json.loads((cwd / "seek_nusc" / "metrics.json").read_text())["samples"] == 40
    assert len(_pickle(cwd / "nuscenes_infos.pkl")["data_list"]) == 40  # type: ignore[index]
    assert len(_pickle(cwd / "nuscenes_infos_fnp.pkl")["data_list"]) == 40  # type: ignore[index]


def check_detect_md(cwd: Path, out: str) -> None:
    assert len((cwd / "dets.jsonl").read_text().splitlines()) == len(FRAMES)
    _kitti_results(cwd / "seek_kitti", FRAMES)
    assert len((cwd / "dets_nus.jsonl").read_text().splitlines()) == 6  # one sample, six cameras
    assert (cwd / "seek_nus" / "results_nusc.json").is_file()


def check_detect_torchrun(cwd: Path, out: str) -> None:
    pass  # NOT_RUN; listed so that the block is seen


def check_pseudo_labels(cwd: Path, out: str) -> None:
    _kitti_results(cwd / "seek_kitti", TRAIN)
    assert len(_pickle(cwd / "data" / "kitti" / "kitti_infos_train_fnp.pkl")) == len(TRAIN)  # type: ignore[arg-type]
    assert (cwd / "seek_nus" / "results_nusc.json").is_file()
    assert len(_pickle(cwd / "data" / "nuscenes" / "nuscenes_infos_train_fnp.pkl")["data_list"]) == 1  # type: ignore[index]


def check_benches(cwd: Path, out: str) -> None:
    pass  # NOT_RUN


def check_training_kitti(cwd: Path, out: str) -> None:
    _kitti_results(cwd / "runs" / "seek", FRAMES)
    assert (cwd / "runs" / "kitti_smoke" / "ckpt.pt").is_file()
    _kitti_results(cwd / "runs" / "kitti_pred", FRAMES)
    assert "Car" in out


def check_training_nuscenes(cwd: Path, out: str) -> None:
    assert (cwd / "runs" / "nusc" / "ckpt.pt").is_file()
    assert (cwd / "runs" / "nusc_pred" / "results_nusc.json").is_file()
    assert "mAP" in out


def check_training_init(cwd: Path, out: str) -> None:
    assert (cwd / "runs" / "kitti_more" / "ckpt.pt").is_file()


def check_training_relabel(cwd: Path, out: str) -> None:
    _kitti_results(cwd / "rounds" / "r0", FRAMES)
    for r in ("r1", "r2"):
        assert sorted(p.stem for p in (cwd / "rounds" / r).glob("*.txt")) == FRAMES, r


PLAN: dict[tuple[str, str], Plan] = {
    ("README.md", "pip install ."): Plan(check_readme_install),
    ("README.md", "pip install . && fnp demo"): Plan(check_readme_two_commands),
    ("README.md", "fnp detect KITTI/training --model google/owlv2-bas"): Plan(
        check_readme_dataset, needs=("kitti", "kitti-infos", "models", "torch")),
    ("docs/datasets.md", "fnp infos --kitti $KITTI --split train --format op"): Plan(
        check_datasets_kitti, needs=("kitti",)),
    ("docs/datasets.md", "fnp detect $KITTI --model google/owlv2-base-patch1"): Plan(
        check_datasets_detect, needs=("kitti", "models", "torch")),
    ("docs/datasets.md", "fnp seek --nuscenes $NUSCENES --scenes $SCENES --g"): Plan(
        check_datasets_nuscenes, needs=("scene",)),
    ("docs/detect.md", "pip install 'fnp[detect]'"): Plan(
        check_detect_md, needs=("kitti", "nuscenes-info", "models", "torch")),
    ("docs/detect.md", "torchrun --nproc_per_node 8 -m fnp detect --nuscen"): Plan(
        check_detect_torchrun),
    ("docs/pseudo-labels.md", "fnp detect data/kitti/training --model google/owlv"): Plan(
        check_pseudo_labels, needs=("kitti", "kitti-infos", "nuscenes-info", "models", "torch")),
    ("docs/seeker-fidelity.md", "python benches/seek_quality.py --data ../shared/da"): Plan(check_benches),
    ("docs/training.md", "fnp seek KITTI/training --out runs/seek"): Plan(
        check_training_kitti, needs=("kitti", "torch")),
    ("docs/training.md", "fnp seek --nuscenes INFO.pkl --out runs/seek_nusc"): Plan(
        check_training_nuscenes, needs=("nuscenes-info", "torch"),
        skip="fnp train without --preset is the paper's 20-epoch schedule of the full network: "
             "8 minutes for two synthetic samples on this 2-core machine (each command of the block "
             "runs elsewhere on a real info: tests/test_train_real.py trains on nuScenes infos with "
             "seek JSON and predicts results_nusc.json, tests/test_eval_files.py scores it)"),
    ("docs/training.md", "fnp train --data kitti:KITTI --preset smoke --set "): Plan(
        check_training_init, needs=("kitti", "torch", "smoke-run")),
    ("docs/training.md", "fnp seek KITTI/training --out rounds/r0"): Plan(
        check_training_relabel, needs=("kitti", "preds")),
    ("docs/frameworks.md", "fnp seek $KITTI --frames 000000 000001 000002 0000"): Plan(
        check_benches,
        skip="its KITTI is a training folder of frames 000000-000005; tests/test_integrations.py "
             "runs this block as written (test marked <!-- tested: bank -->) on a KITTI layout of them"),
    ("docs/frameworks.md", "cd OpenPCDet/tools"): Plan(
        check_benches, skip="needs an OpenPCDet checkout and its training (not on PyPI); the launcher is "
                            "tested against a stand-in of its DataAugmentor (tests/test_integrations.py)"),
    ("docs/frameworks.md", "fnp seek $KITTI --split train --dets dets.jsonl --"): Plan(
        check_benches, skip="its rounds are an external framework's own train / test commands; each fnp "
                            "step of it (seek, export, MemoryBank.from_seek, relabel) runs in "
                            "tests/test_integrations.py and tests/test_train_real.py"),
    ("docs/training.md", "fnp train --method topdown --data kitti:KITTI --pr"): Plan(
        check_benches, skip="CLIP_DIR / OWL_DIR are the user's local model folders (no download here); "
                            "tests/test_topdown.py runs these commands with tiny random CLIP / OWL folders "
                            "on real KITTI and synthetic frames"),
    ("docs/training.md", "fnp seek --nuscenes NUSCENES --split train --gt2d "): Plan(
        check_benches,
        skip="its middle step is an external detector's training and prediction on a nuScenes train "
             "split (the shared scene is a val scene); the same seek -> relabel -> export chain runs "
             "through files on the real scene-0523 in tests/test_relabel_nuscenes.py"),
}

# ------------------------------------------------------------------------------------------
# the layout


def _link_kitti(root: Path) -> None:
    for sub in ("calib", "image_2", "label_2", "velodyne"):
        (root / "training" / sub).mkdir(parents=True)
        ext = {"image_2": ".png", "velodyne": ".bin"}.get(sub, ".txt")
        for fid in FRAMES:
            (root / "training" / sub / f"{fid}{ext}").symlink_to(AVOD / sub / f"{fid}{ext}")
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "train.txt").write_text("\n".join(TRAIN) + "\n")
    (root / "ImageSets" / "val.txt").write_text("\n".join(VAL) + "\n")


def _predictions(labels: Path, out: Path) -> None:
    """Another detector's predictions, as a stand-in: label_2's objects with a score."""
    out.mkdir(parents=True)
    for fid in FRAMES:
        rows = [ln.split() for ln in (labels / f"{fid}.txt").read_text().splitlines()]
        (out / f"{fid}.txt").write_text("".join(
            " ".join([*r[:15], "0.9"]) + "\n" for r in rows if r and r[0] != "DontCare"))


def fnp_cli(cwd: Path, *args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "fnp", *args], cwd=cwd, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": FNP_PATH}, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]


def layout(cwd: Path, needs: tuple[str, ...]) -> dict[str, str]:
    """Build what the block needs in ``cwd``; the environment variables the docs use."""
    env: dict[str, str] = {}
    if "kitti" in needs:
        _link_kitti(cwd / "KITTI")
        (cwd / "data").mkdir(exist_ok=True)
        (cwd / "data" / "kitti").symlink_to(cwd / "KITTI")
        env["KITTI"] = str(cwd / "KITTI")
        (cwd / "PRED").symlink_to(cwd / "runs" / "pred")  # the README's: what its fnp predict writes
    if "kitti-infos" in needs:
        fnp_cli(cwd, "infos", "--kitti", "KITTI", "--split", "train", "--format", "openpcdet",
                "--out", "KITTI/kitti_infos_train.pkl")
    if "preds" in needs:
        for r in ("r1", "r2"):
            _predictions(AVOD / "label_2", cwd / "preds" / r)
    if "smoke-run" in needs:
        # the run the block's --init names (training.md's first block makes it, 6 epochs)
        fnp_cli(cwd, "train", "--data", "kitti:KITTI", "--novel", "Pedestrian", "Cyclist", "--preset",
                "smoke", "--set", "epochs=2", "--set", "warmup_epochs=1", "--out", "runs/kitti_smoke")
    if "nuscenes-info" in needs:
        nus = cwd / "data" / "nuscenes"
        nus.mkdir(parents=True)
        (nus / "samples").symlink_to(NUSC_INFO_DIR / "samples")
        (nus / "nuscenes_infos_train.pkl").symlink_to(NUSC_INFO)
        (cwd / "INFO.pkl").symlink_to(NUSC_INFO)
        (cwd / "samples").symlink_to(NUSC_INFO_DIR / "samples")
    if "scene" in needs:
        env |= {"NUSCENES": str(SCENE), "SCENES": "scene-0523"}
    return env


def script(block: Block, models: dict[str, Path]) -> str:
    """The block as bash runs it: `fnp` is this interpreter's fnp; NOT_RUN lines are
    commented out with their reason; hub ids name the stand-in models."""
    lines = []
    for cmd in commands(block.text):
        parts = [p for p in cmd.split(" && ")]
        kept = []
        for p in parts:
            why = next((r for pre, r in NOT_RUN.items() if p.startswith(pre)), None)
            if why:
                lines.append(f"# not run: {p}  ({why})")
            else:
                kept.append(p)
        if not kept:
            continue
        cmd = " && ".join(kept)
        for hub, family in MODELS.items():
            if hub in cmd:
                cmd = cmd.replace(hub, str(models[family]))
        lines.append(cmd)
    return "\n".join(lines) + "\n"


def run_block(block: Block, cwd: Path, env: dict[str, str], models: dict[str, Path]
              ) -> subprocess.CompletedProcess[str]:
    head = (f'fnp() {{ "{sys.executable}" -m fnp "$@"; }}\n'
            f'torchrun() {{ "{sys.executable}" -m torch.distributed.run "$@"; }}\n'
            "set -euo pipefail\n")
    full = {**os.environ, **env, "PYTHONPATH": FNP_PATH, "OMP_NUM_THREADS": "2"}
    return subprocess.run(["bash", "-c", head + script(block, models)], cwd=cwd, env=full,
                          capture_output=True, text=True, timeout=900)


# ------------------------------------------------------------------------------------------
# the tests


def test_every_block_has_a_plan() -> None:
    keys = [b.key for b in doc_blocks()]
    missing = [f"{k}" for k in keys if k not in PLAN]
    stale = [f"{k}" for k in PLAN if k not in keys]
    assert not missing, f"doc blocks without an entry in PLAN: {missing}"
    assert not stale, f"PLAN entries whose block is gone (edited?): {stale}"
    assert len(keys) == len(set(keys)), "two blocks with the same first command"


def test_commands_joins_continuations_and_drops_comments() -> None:
    text = "# one\nfnp seek A \\\n    --out B   # why\n\nX=1  # v\nfnp eval B\n"
    assert commands(text) == ["fnp seek A --out B", "X=1", "fnp eval B"]
    b = Block("d.md", 1, "pip install . && fnp demo\nbash scripts/test\n")
    s = script(b, {})
    assert "\nfnp demo\n" in s and "# not run: pip install ." in s and "# not run: bash scripts/test" in s


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny random stand-ins for the docs' hub ids (needs fnp[detect])."""
    try:
        import torch  # noqa: F401
        import transformers  # noqa: F401
    except ImportError:
        return {}
    from fnp.detect2d import NUSCENES_PROMPTS, save_random_detector

    words = ["car", "pedestrian", "cyclist", *(p for ps in NUSCENES_PROMPTS.values() for p in ps)]
    base = tmp_path_factory.mktemp("doc_models")
    return {f: save_random_detector(f, base / f, words, seed=1) for f in sorted(set(MODELS.values()))}


def _params() -> list[object]:
    out = []
    for b in doc_blocks():
        plan = PLAN.get(b.key)
        marks = [pytest.mark.xfail(strict=True, reason=plan.xfail)] if plan and plan.xfail else []
        out.append(pytest.param(b, id=f"{b.doc}:{b.line}", marks=marks))
    return out


@pytest.mark.parametrize("block", _params())
def test_block_runs_as_written(block: Block, tmp_path: Path, models: dict[str, Path]) -> None:
    plan = PLAN.get(block.key)
    if plan is None:
        pytest.fail(f"{block.doc}:{block.line}: no entry in PLAN for {block.key}")
    if plan.skip:
        pytest.skip(plan.skip)
    needs = plan.needs
    if any(n in needs for n in ("kitti", "kitti-infos", "preds")) and not (AVOD / "velodyne").is_dir():
        pytest.skip(f"KITTI frames not found at {AVOD}")
    if "nuscenes-info" in needs and not NUSC_INFO.is_file():
        pytest.skip(f"nuScenes info not found at {NUSC_INFO}")
    if "scene" in needs and not (SCENE / "v1.0-trainval").is_dir():
        pytest.skip(f"nuScenes dataroot not found at {SCENE}")
    if ("torch" in needs or "models" in needs) and not models:
        pytest.skip("torch / transformers not installed (pip install 'fnp[detect]')")
    cwd, tmp = tmp_path / "work", tmp_path / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    env = layout(cwd, needs) | {"TMPDIR": str(tmp)} | plan.env
    r = run_block(block, cwd, env, models)
    assert r.returncode == 0, (f"{block.doc}:{block.line} exited {r.returncode}\n--- script\n"
                               f"{script(block, models)}--- stderr\n{r.stderr[-4000:]}")
    plan.check(cwd, r.stdout)
