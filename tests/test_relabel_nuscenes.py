"""``fnp relabel --data nuscenes:...`` (issue 25): one self-training round through files for an
external detector on nuScenes, read from a devkit dataroot or an info file.

* on the real scene-0523 dataroot of ``../shared/data`` (``fnp seek --nuscenes DATAROOT --gt2d``
  as round 0): two rounds through files equal the in-loop round (`fnp.selftrain.relabel_round`
  on the same frames, seeker boxes and predictions, the predictions given in fnp's LiDAR frame
  while the command reads them from the devkit results file in the global frame); the output
  folder is what ``fnp seek`` writes, so `fnp.data.seekdir.read_nuscenes`, ``fnp export`` and
  the devkit results reader read it;
* the info file ``fnp infos`` makes of the same scene gives the same labels as the dataroot;
* on a synthetic dataroot (`fnp.sim.nuscenes_dataroot`): ``--split`` / ``--scenes`` choose the
  samples, and bad input is a one-line error naming the argument or file.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fnp.boxset import BoxSet, Source
from fnp.classes import NUSC_CLASSES, SPLITS
from fnp.cli import main
from fnp.data import seekdir
from fnp.data.nuscenes_results import SampleDetections, read_results, write_results
from fnp.frames import NuScenesSource
from fnp.memory import BankConfig, MemoryBank
from fnp.selftrain import RelabelConfig, round_frame

SCENE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuscenes" / "scene-0523"
needs_scene = pytest.mark.skipif(not (SCENE / "v1.0-trainval").is_dir(),
                                 reason=f"real nuScenes dataroot not found at {SCENE}")
CLASSES = NUSC_CLASSES  # the command's default: the devkit's 10 detection classes, in its order
NOVEL = SPLITS["setting1"][1]  # truck bus motorcycle traffic_cone
pytestmark = pytest.mark.filterwarnings("ignore:.*no predicted velocity:UserWarning")


def _seek(root: Path, out: Path) -> Path:
    assert main(["seek", "--nuscenes", str(root), "--gt2d", "--out", str(out)]) == 0
    return out


def _fake_predictions(src: NuScenesSource, rng: np.random.Generator) -> list[SampleDetections]:
    """Detector-like predictions per sample, LiDAR frame: jittered GT of every detection class
    (base scores high, novel ones spread over the thresholds) and two background cars, by
    descending score (the order a results file keeps)."""
    out = []
    for i in range(len(src)):
        lab = src.labels(i)
        b = lab.gt.boxes.copy()
        b[:, :2] += rng.normal(0, 0.2, (len(b), 2))
        names = lab.gt.names
        novel = np.array([n in NOVEL for n in names], bool)
        s = np.where(novel, rng.uniform(0.02, 0.6, len(b)), rng.uniform(0.6, 0.95, len(b)))
        bg = np.c_[rng.uniform(-40, 40, (2, 2)), np.full((2, 1), -1.0), np.tile([4.5, 1.9, 1.6], (2, 1)),
                   rng.uniform(-3, 3, (2, 1))]
        b = np.vstack([b, bg])
        s = np.r_[s, rng.uniform(0.1, 0.5, 2)]
        names += ["car", "car"]
        o = np.argsort(-s, kind="stable")
        out.append(SampleDetections(src.frame_id(i), b[o], s[o], [names[j] for j in o], *src.poses(i)))
    return out


def _angle_close(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    np.testing.assert_allclose(np.angle(np.exp(1j * (a - b))), 0, atol=atol)


def _boxes_close(a: np.ndarray, b: np.ndarray, atol: float = 1e-4) -> None:
    assert a.shape == b.shape
    np.testing.assert_allclose(a[:, :6], b[:, :6], atol=atol)
    _angle_close(a[:, 6], b[:, 6], atol)


def _banks_close(a: MemoryBank, b: MemoryBank) -> None:
    qa, qb = a.queues(), b.queues()
    assert sorted(qa) == sorted(qb)
    for c in qa:
        assert len(qa[c]) == len(qb[c]), c
        for x, y in zip(qa[c], qb[c], strict=True):
            _boxes_close(x.box[None], y.box[None])
            assert abs(x.score - y.score) < 1e-6 and x.source == y.source and x.frame_id == y.frame_id
            assert x.points.shape == y.points.shape


@pytest.fixture(scope="module")
def scene_seek(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not (SCENE / "v1.0-trainval").is_dir():
        pytest.skip(f"real nuScenes dataroot not found at {SCENE}")
    return _seek(SCENE, tmp_path_factory.mktemp("seek"))


@pytest.fixture(scope="module")
def scene_rounds(tmp_path_factory: pytest.TempPathFactory, scene_seek: Path) -> dict[str, Any]:
    """Two relabel rounds on the real dataroot, through the command and in the loop."""
    from fnp.selftrain import relabel_round

    tmp = tmp_path_factory.mktemp("relabel")
    src = NuScenesSource(SCENE, novel=NOVEL, pseudo="files", pseudo_dir=scene_seek)
    cls = {c: i for i, c in enumerate(CLASSES)}
    novel_ids = tuple(cls[c] for c in NOVEL)
    base_ids = tuple(i for i, c in enumerate(CLASSES) if c not in NOVEL)
    rounds = []
    for i in range(len(src)):
        lab = src.labels(i)
        rounds.append(round_frame(lab.frame_id, lab.gt, lab.pseudo, CLASSES, novel_ids, base_ids))
    assert sum(len(r.seek) for r in rounds) > 50
    cfg = RelabelConfig(novel_ids, base_ids, 0.9, 0.1, 0.8, 1.0)
    ema: dict[int, float] = {}
    bank = MemoryBank(BankConfig.fixed(novel_ids, 60))
    rng = np.random.default_rng(0)
    old, seeker_in_bank = scene_seek, False
    out: dict[str, Any] = {"src": src, "rounds": []}
    for rnd in (1, 2):
        dets = _fake_predictions(src, rng)
        pred = tmp / f"pred{rnd}.json"
        write_results(pred, dets)
        preds = [BoxSet.from_names(d.boxes, d.names, d.scores, classes=CLASSES, source=Source.DETECTOR)
                 for d in dets]
        bank.on_epoch_start()
        res = relabel_round(preds, rounds, ema, bank, seeker_in_bank, cfg, lambda i: src.frame(i).points,
                            CLASSES)
        seeker_in_bank = True
        new = tmp / f"round{rnd}"
        assert main(["relabel", "--data", f"nuscenes:{SCENE}", "--predictions", str(pred), "--pseudo-labels",
                     str(old), "--out", str(new), "--ema-momentum", "0.9"]) == 0
        out["rounds"].append({"dir": new, "pred": pred, "res": res, "ema": dict(ema),
                              "bank": MemoryBank.load(new / "bank.npz"), "oracle_bank_len": len(bank)})
        _banks_close(MemoryBank.load(new / "bank.npz"), bank)
        old = new
    return out


@needs_scene
def test_relabel_on_a_dataroot_equals_the_in_loop_round(scene_rounds: dict[str, Any]) -> None:
    src = scene_rounds["src"]
    for rnd, r in enumerate(scene_rounds["rounds"], start=1):
        res, new = r["res"], r["dir"]
        st = json.loads((new / "relabel_state.json").read_text())
        assert st["round"] == rnd and st["classes"] == list(CLASSES) and st["novel"] == list(NOVEL)
        assert st["info"]["novel_kept"] == res.info["novel_kept"] > 0
        assert st["info"]["base_threshold"] == pytest.approx(res.info["base_threshold"], abs=1e-5)
        for c, v in r["ema"].items():
            assert st["ema"][CLASSES[c]] == pytest.approx(v, abs=1e-12)
        assert r["oracle_bank_len"] > 0
        for i in range(len(src)):
            tok, lab = src.frame_id(i), res.labels[i]
            got = seekdir.read_nuscenes(new, tok)
            assert got is not None, tok
            assert got.names == [CLASSES[c] for c in lab.labels]
            _boxes_close(got.boxes, lab.boxes)
            np.testing.assert_allclose(got.scores, lab.scores, atol=1e-6)
            assert st["sources"][tok] == lab.source.tolist()
    assert scene_rounds["rounds"][-1]["res"].info["n_detector_labels"] > 0


@needs_scene
def test_relabel_output_is_an_fnp_seek_folder(scene_rounds: dict[str, Any], tmp_path: Path) -> None:
    """Every sample has its file; results_nusc.json holds the same boxes in the global frame;
    each box's camera sees it; ``fnp export`` reads the folder (the next round's training infos)."""
    src, r1 = scene_rounds["src"], scene_rounds["rounds"][0]
    new = r1["dir"]
    results = read_results(new / "results_nusc.json")
    assert set(results.samples) == {src.frame_id(i) for i in range(len(src))}
    n_labels = 0
    for i in range(len(src)):
        tok = src.frame_id(i)
        doc = json.loads((new / f"{tok}.json").read_text())
        fr = src.frame(i)
        np.testing.assert_allclose(doc["lidar2ego"], fr.meta["lidar2ego"])
        lab = seekdir.read_nuscenes(new, tok)
        assert lab is not None and lab.cameras is not None
        np.testing.assert_allclose(np.sort(results.samples[tok].scores), np.sort(lab.scores), atol=1e-6)
        cams = {c.name: c for c in fr.meta["cameras"]}
        for j, cam in enumerate(lab.cameras):
            n_labels += 1
            if cam == "":
                continue
            # the box's centre is in front of its camera and its rectangle inside the image
            c = cams[cam]
            z = (np.asarray(c.lidar_to_cam) @ np.r_[lab.boxes[j, :3], 1.0])[2]
            x1, y1, x2, y2 = lab.boxes2d[j]
            assert z > 0 and 0 <= x1 < x2 <= c.width and 0 <= y1 < y2 <= c.height, (tok, j)
    assert n_labels == sum(len(x.labels) for x in r1["res"].labels) > 0
    info = tmp_path / "infos.pkl"
    assert main(["infos", "--nuscenes", str(SCENE), "--format", "mmdet3d", "--out", str(info)]) == 0
    exp = tmp_path / "infos_fnp.pkl"
    assert main(["export", str(new), "--format", "mmdet3d", "--infos", str(info), "--data-root", str(SCENE),
                 "--novel", *NOVEL, "--out", str(exp)]) == 0
    with exp.open("rb") as f:
        data = pickle.load(f)
    novel_ids = {data["metainfo"]["categories"][c] for c in NOVEL}
    n_novel = sum(int(ins["bbox_label_3d"]) in novel_ids for e in data["data_list"] for ins in e["instances"])
    assert n_novel == n_labels


@needs_scene
def test_relabel_on_the_info_file_equals_the_dataroot(scene_rounds: dict[str, Any], scene_seek: Path,
                                                      tmp_path: Path) -> None:
    # the info's paths are relative to its folder, the data root, as mmdetection3d keeps them
    (tmp_path / "samples").symlink_to(SCENE / "samples")
    info = tmp_path / "infos.pkl"
    assert main(["infos", "--nuscenes", str(SCENE), "--format", "mmdet3d", "--out", str(info)]) == 0
    r1 = scene_rounds["rounds"][0]
    new = tmp_path / "round1"
    assert main(["relabel", "--data", f"nuscenes:{info}", "--predictions", str(r1["pred"]), "--pseudo-labels",
                 str(scene_seek), "--out", str(new), "--ema-momentum", "0.9"]) == 0
    a = json.loads((new / "relabel_state.json").read_text())
    b = json.loads((r1["dir"] / "relabel_state.json").read_text())
    assert a["sources"] == b["sources"] and a["info"] == b["info"]
    for tok in a["sources"]:
        x, y = seekdir.read_nuscenes(new, tok), seekdir.read_nuscenes(r1["dir"], tok)
        assert x is not None and y is not None and x.names == y.names and x.cameras == y.cameras
        _boxes_close(x.boxes, y.boxes)
        np.testing.assert_allclose(x.boxes2d, y.boxes2d, atol=1e-2)
    _banks_close(MemoryBank.load(new / "bank.npz"), r1["bank"])


# ---------------------------------------------------------------------------------------------
# the synthetic dataroot: splits, scenes, errors


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from fnp.sim.nuscenes_dataroot import write_dataroot

    tmp = tmp_path_factory.mktemp("synth")
    ds = write_dataroot(tmp / "root", n_scenes=3, samples_per_scene=2, seed=7, write_info=False)
    seek = _seek(ds.root, tmp / "seek")
    src = NuScenesSource(ds.root)
    pred = tmp / "pred.json"
    write_results(pred, _fake_predictions(src, np.random.default_rng(1)))
    return {"ds": ds, "seek": seek, "pred": pred, "tmp": tmp}


def _relabel(synth: dict[str, Any], out: Path, *extra: str) -> int:
    return main(["relabel", "--data", f"nuscenes:{synth['ds'].root}", "--predictions", str(synth["pred"]),
                 "--pseudo-labels", str(synth["seek"]), "--out", str(out), *extra])


def test_relabel_split_and_scenes_choose_the_samples(synth: dict[str, Any], tmp_path: Path) -> None:
    ds = synth["ds"]
    assert ds.scenes[:2] == ["scene-0103", "scene-0916"]  # mini_val, then a mini_train scene
    cases = {("--split", "mini_val"): {"scene-0103", "scene-0916"},
             ("--split", "mini_train"): {ds.scenes[2]},
             ("--scenes", "scene-0916"): {"scene-0916"},
             ("--split", "val"): {"scene-0103", "scene-0916"}}  # both are val scenes too
    for extra, scenes in cases.items():
        out = tmp_path / "_".join(extra)
        assert _relabel(synth, out, *extra) == 0, extra
        want = {s.token for s in ds.samples if s.scene in scenes}
        st = json.loads((out / "relabel_state.json").read_text())
        assert set(st["sources"]) == want, extra
        assert {p.stem for p in out.glob("*.json")} - {"relabel_state", "results_nusc"} == want
        assert set(read_results(out / "results_nusc.json").samples) == want


def test_relabel_nuscenes_classes(synth: dict[str, Any], tmp_path: Path) -> None:
    assert _relabel(synth, tmp_path / "s2", "--setting", "setting2") == 0
    st = json.loads((tmp_path / "s2" / "relabel_state.json").read_text())
    assert st["classes"] == list(CLASSES) and st["novel"] == list(SPLITS["setting2"][1])
    assert _relabel(synth, tmp_path / "n", "--novel", "pedestrian") == 0
    st = json.loads((tmp_path / "n" / "relabel_state.json").read_text())
    assert st["novel"] == ["pedestrian"] and set(st["ema"]) <= {"pedestrian"}


def test_relabel_nuscenes_errors_are_one_line(synth: dict[str, Any], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    ds = synth["ds"]
    first = ds.samples[0].token
    short = tmp_path / "short.json"
    doc = json.loads(synth["pred"].read_text())
    del doc["results"][first]
    short.write_text(json.dumps(doc))
    out = tmp_path / "new"
    cases = [
        (["--predictions", str(short)], f"no results for sample {first}"),
        (["--predictions", str(tmp_path / "nope.json")], "nope.json"),
        (["--predictions", str(tmp_path)], "results_nusc.json"),
        (["--setting", "setting2", "--novel", "bus"], "at most one of --setting and --novel"),
        (["--frames", "000001"], "--frames"),
        (["--split", "nope"], "'nope'"),
        (["--scenes", "scene-9999"], "scene-9999"),
        (["--novel", "Pedestrian"], "--novel"),
        (["--pseudo-labels", str(tmp_path)], f"{first}.json"),
    ]
    for extra, msg in cases:
        args = ["relabel", "--data", f"nuscenes:{ds.root}", "--predictions", str(synth["pred"]),
                "--pseudo-labels", str(synth["seek"]), "--out", str(out)]
        for k in range(0, len(extra), 2):  # an option given twice: argparse keeps the last
            args += extra[k:k + 2] if extra[k] != "--frames" else extra
        assert main(args) == 1, extra
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and msg in err and "Traceback" not in err, (extra, err)
    assert not out.exists()
    # kitti data takes no --setting
    assert main(["relabel", "--data", f"kitti:{tmp_path}", "--setting", "setting1", "--predictions",
                 str(tmp_path), "--pseudo-labels", str(synth["seek"]), "--out", str(out)]) == 1
    assert "--setting applies to nuscenes data" in capsys.readouterr().err


@needs_scene
def test_relabel_sweeps_absent_are_named_or_counted(
    scene_rounds: dict[str, Any], scene_seek: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """scene-0523 has no sweep files: --sweeps 2 names the first absent one, or with --skip-missing
    skips and counts them (39 keyframes with two earlier LiDAR records each; the first has none)."""
    base = ["relabel", "--data", f"nuscenes:{SCENE}", "--predictions", str(scene_rounds["rounds"][0]["pred"]),
            "--pseudo-labels", str(scene_seek), "--sweeps", "2"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sweeps/LIDAR_TOP/" in err and ".pcd.bin" in err, err
    assert main([*base, "--skip-missing", "--out", str(tmp_path / "b")]) == 0
    assert "78 absent sweep files skipped (--skip-missing)" in capsys.readouterr().out
    assert main(["relabel", "--data", f"kitti:{tmp_path}", "--skip-missing", "--predictions", str(tmp_path),
                 "--pseudo-labels", str(scene_seek), "--out", str(tmp_path / "c")]) == 1
    assert "--skip-missing applies to nuscenes data" in capsys.readouterr().err
