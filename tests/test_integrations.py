"""The Remote Propagator inside mmdetection3d and OpenPCDet (issue 28), main suite.

The mmdetection3d transform runs here on stand-ins of its structures
(tests/framework_standins.py); tests/mmdet3d runs it on the real package in its own venv.
Frames: the shared KITTI frames (OpenPCDet's infos, label_2) and the nuScenes sample; the
banks: `fnp.MemoryBank.from_seek` on ``fnp seek`` output of the shared frames.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp
from fnp.integrations.mmdet3d import RemotePropagate
from fnp.integrations.openpcdet import ENTRY, RemotePropagateAugmentor, register
from fnp.integrations.remote import RemotePropagator, make_config
from fnp.memory import to_box_frame

from framework_standins import (  # isort: skip
    DATA, KITTI_CLASSES, KITTI_TRAINING, NUSC_CLASSES, NUSC_INFO, LiDARInstance3DBoxes, LiDARPoints,
    gravity_boxes,
    mmdet3d_kitti_results, mmdet3d_nusc_results, pcdet_kitti_dicts, pcdet_nusc_dict,
)

pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")

KITTI_SEEK_FRAMES = [f"{i:06d}" for i in range(10)]
# nuScenes classes the seeker finds on the shared sample, as the bank's label order
NUSC_BANK = ["car", "truck", "bus", "pedestrian", "barrier", "traffic_cone", "bicycle"]
MANY = {"n_paste": 20, "max_tries": 20}  # enough tries that most frames get pastes


@pytest.fixture(scope="module")
def banks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """bank files from ``fnp seek`` (label 2D boxes) + `MemoryBank.from_seek`."""
    from fnp.cli import main

    root = tmp_path_factory.mktemp("seek")
    assert main(["seek", str(KITTI_TRAINING), "--out", str(root / "k"), "--frames", *KITTI_SEEK_FRAMES]) == 0
    assert main(["seek", "--nuscenes", str(NUSC_INFO), "--out", str(root / "n")]) == 0
    out = {}
    for key, classes in (("kitti", KITTI_CLASSES), ("nuscenes", NUSC_BANK)):
        bank = fnp.MemoryBank.from_seek(root / key[0], classes)
        assert len(bank) > 0
        out[key] = root / f"bank_{key}.npz"
        bank.save(out[key])
    out["kitti_seek"], out["nuscenes_seek"] = root / "k", root / "n"
    return out


# ---------------------------------------------------------------------------------------------
# MemoryBank.from_seek


def test_from_seek_admits_each_pseudo_label_under_the_bank_rules(banks: dict[str, Path]) -> None:
    from fnp.data import kitti, seekdir

    bank = fnp.MemoryBank.load(banks["kitti"])
    # the independent rebuild: every valid seek box of the three classes offered with admit
    ref = fnp.MemoryBank(fnp.BankConfig.fixed(range(3)))
    for fid in KITTI_SEEK_FRAMES:
        calib = kitti.read_calib(KITTI_TRAINING / "calib" / f"{fid}.txt")
        pl = seekdir.read_kitti(banks["kitti_seek"], fid, calib)
        assert pl is not None
        pts = np.fromfile(KITTI_TRAINING / "velodyne" / f"{fid}.bin", np.float32).reshape(-1, 4)
        k = [j for j, n in enumerate(pl.names) if n in KITTI_CLASSES]
        ref.admit(pts, pl.boxes[k], [KITTI_CLASSES.index(pl.names[j]) for j in k], pl.scores[k],
                  fnp.Source.SEEKER, fid)
    assert bank.same_as(ref)
    assert {o.source for o in bank} == {fnp.Source.SEEKER}
    for o in bank:  # every stored point is inside its box (box frame: |x| <= dx / 2 ...)
        assert o.points.shape[0] >= bank.config.min_points
        assert (np.abs(o.points[:, :3]) <= o.box[3:6] / 2 + 1e-4).all()


def test_from_seek_nuscenes_keeps_the_frameworks_point_layout(banks: dict[str, Path]) -> None:
    bank = fnp.MemoryBank.load(banks["nuscenes"])
    assert bank.point_dim == 5 and bank.point_dtype == np.float32
    assert all((o.points[:, 4] == 0).all() for o in bank)  # the keyframe's time lag


def test_from_seek_errors(tmp_path: Path, banks: dict[str, Path]) -> None:
    with pytest.raises(FileNotFoundError, match="seek_dir"):
        fnp.MemoryBank.from_seek(tmp_path / "none", KITTI_CLASSES)
    with pytest.raises(FileNotFoundError, match="seek_run.json"):
        fnp.MemoryBank.from_seek(tmp_path, KITTI_CLASSES)
    with pytest.raises(ValueError, match="classes"):
        fnp.MemoryBank.from_seek(banks["kitti_seek"], ["Car", "Car"])
    with pytest.raises(ValueError, match="--data"):
        fnp.MemoryBank.from_seek(banks["kitti_seek"], KITTI_CLASSES, data="waymo:/x")


# ---------------------------------------------------------------------------------------------
# the properties of a paste, on every entry point's output


def _check_paste(points: np.ndarray, n_scene: int, before: np.ndarray, pasted: np.ndarray,
                 res: fnp.simulate.PasteResult) -> None:
    """points: (N', D) the output; n_scene: scene points kept; before: (M, 7) the input boxes;
    pasted: (K, 7) the pasted boxes as read back from the framework's output (fnp layout)."""
    k = pasted.shape[0]
    assert k == len(res.objects)
    # never an overlap: with the frame's boxes, nor with each other (touching is IoU 0)
    assert (fnp.iou_bev(pasted, before) == 0).all() if len(before) else True
    iou = np.asarray(fnp.iou_bev(pasted, pasted))
    assert (iou[~np.eye(k, dtype=bool)] == 0).all()
    grown, shrunk = pasted.copy(), pasted.copy()
    grown[:, 3:6] += 2e-3  # float32 round trip of the box and its points: 1 mm either way
    shrunk[:, 3:6] -= 2e-3
    inside_grown = np.asarray(fnp.points_in_boxes_indices(points, grown)[1])
    offs, inside_shrunk = fnp.points_in_boxes_indices(points, shrunk)
    go, _ = fnp.points_in_boxes_indices(points, grown)
    for j, obj in enumerate(res.objects):
        lo, hi = n_scene + int(res.offsets[j]), n_scene + int(res.offsets[j + 1])
        block = points[lo:hi]
        # every point of the block is in its box, and no other point is
        mine = np.asarray(inside_grown[go[j]:go[j + 1]])
        assert set(range(lo, hi)) <= set(mine.tolist())
        others = [i for i in np.asarray(inside_shrunk[offs[j]:offs[j + 1]]).tolist() if not lo <= i < hi]
        assert others == [], f"box {j}: {len(others)} points of something else inside"
        # they are the bank object's points (box frame), thinned without replacement in
        # order: a subsequence of at least N - floor(N / 2) of them (DropConfig.fixed)
        local = to_box_frame(block.astype(np.float64), pasted[j])
        n = obj.points.shape[0]
        assert n - n // 2 <= len(block) <= n
        src = obj.points.astype(np.float64)
        pos = 0
        for row in local:
            while pos < n and not np.allclose(src[pos], row, atol=2e-3):
                pos += 1
            assert pos < n, f"box {j}: a pasted point that is not the bank object's"
            pos += 1


def _pcdet(bank: Path, classes: list[str], seed: int | None = None,
           **paste: object) -> RemotePropagateAugmentor:
    cfg = {"NAME": ENTRY, "BANK": str(bank), "BANK_CLASSES": classes, "PASTE": {k.upper(): v for k, v in
                                                                               {**MANY, **paste}.items()}}
    if seed is not None:
        cfg["SEED"] = seed
    return RemotePropagateAugmentor(cfg, classes if classes is KITTI_CLASSES else NUSC_CLASSES)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_openpcdet_kitti_pastes(banks: dict[str, Path], seed: int) -> None:
    aug = _pcdet(banks["kitti"], KITTI_CLASSES)
    total = 0
    for dd in pcdet_kitti_dicts():
        before = dd["gt_boxes"].copy()
        m, names = len(before), dd["gt_names"].copy()
        rng = np.random.default_rng([seed, int(dd["frame_id"])])
        res, _ = aug.propagator.apply(dd["points"], before,
                                      np.random.default_rng([seed, int(dd["frame_id"])]))
        out = aug.apply(dd, rng)
        k = len(res.objects)
        total += k
        assert out["gt_boxes"].shape == (m + k, 7) and out["gt_boxes"].dtype == np.float32
        assert np.array_equal(out["gt_boxes"][:m], before)
        assert list(out["gt_names"][:m]) == list(names)
        assert list(out["gt_names"][m:]) == [KITTI_CLASSES[o.label] for o in res.objects]
        assert out["gt_boxes_mask"].shape == (m + k,) and out["gt_boxes_mask"][m:].all()
        assert out["points"].dtype == np.float32
        _check_paste(out["points"], res.n_scene_kept, before, out["gt_boxes"][m:].astype(np.float64), res)
    assert total > 0


def test_openpcdet_nuscenes_pastes_with_velocity_columns(banks: dict[str, Path]) -> None:
    aug = _pcdet(banks["nuscenes"], NUSC_BANK)
    dd = pcdet_nusc_dict()
    before, m = dd["gt_boxes"].copy(), len(dd["gt_boxes"])
    res, _ = aug.propagator.apply(dd["points"], before[:, :7], np.random.default_rng(5))
    out = aug.apply(dd, np.random.default_rng(5))
    k = len(res.objects)
    assert k > 0
    assert out["gt_boxes"].shape == (m + k, 9)
    assert (out["gt_boxes"][m:, 7:] == 0).all()  # a pasted object is static
    _check_paste(out["points"], res.n_scene_kept, before[:, :7], out["gt_boxes"][m:, :7].astype(np.float64),
                 res)


def test_openpcdet_class_column_layout(banks: dict[str, Path]) -> None:
    """Without gt_names (after prepare_data) the class index + 1 is the last column."""
    aug = _pcdet(banks["kitti"], KITTI_CLASSES)
    dd = pcdet_kitti_dicts()[2]
    keep = dd["gt_boxes_mask"]
    cls = np.array([KITTI_CLASSES.index(n) + 1 for n in dd["gt_names"][keep]], np.float32)
    boxes = np.concatenate([dd["gt_boxes"][keep], cls[:, None]], axis=1)
    m = len(boxes)
    out = aug.apply({"points": dd["points"], "gt_boxes": boxes.copy()}, np.random.default_rng(3))
    res, labels = aug.propagator.apply(dd["points"], boxes[:, :7], np.random.default_rng(3))
    assert len(res.objects) > 0
    assert np.array_equal(out["gt_boxes"][m:, -1], labels + 1)
    assert [KITTI_CLASSES[int(c) - 1] for c in out["gt_boxes"][m:, -1]] == \
        [KITTI_CLASSES[o.label] for o in res.objects]


@pytest.mark.parametrize("fid", ["000002", "000008", "000009"])
def test_mmdet3d_kitti_origin_and_pastes(banks: dict[str, Path], fid: str) -> None:
    t = RemotePropagate(bank=str(banks["kitti"]), bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES,
                        paste=MANY)
    results = mmdet3d_kitti_results(fid)
    before_boxes = results["gt_bboxes_3d"]
    before = gravity_boxes(before_boxes)
    m = len(before_boxes)
    res, labels = t.propagator.apply(results["points"].tensor, before, np.random.default_rng(11))
    out = t.apply(results, np.random.default_rng(11))
    k = len(res.objects)
    assert k > 0
    boxes = out["gt_bboxes_3d"]
    assert isinstance(boxes, LiDARInstance3DBoxes) and boxes.box_dim == 7 and len(boxes) == m + k
    assert np.array_equal(boxes.tensor[:m], before_boxes.tensor)
    assert np.array_equal(out["gt_labels_3d"][m:], labels) and out["gt_labels_3d"].dtype == np.int64
    assert [KITTI_CLASSES[c] for c in out["gt_labels_3d"][m:]] == \
        [KITTI_CLASSES[o.label] for o in res.objects]
    # the origin: the structure's own gravity centre gives back fnp's boxes
    pasted = gravity_boxes(boxes)[m:]
    np.testing.assert_allclose(pasted, res.boxes, atol=1e-5)
    pts = out["points"].tensor
    assert out["points"].points_dim == 4
    _check_paste(pts, res.n_scene_kept, before, pasted, res)
    # counted in the returned boxes: a pasted box holds exactly its object's points...
    counts = np.asarray(fnp.points_in_boxes(pts, pasted))
    assert (np.abs(counts - np.diff(res.offsets)) <= 1).all()
    # ...and reading the bottom-centre z as a centre (no conversion) would not
    wrong = boxes.tensor[m:, :7].astype(np.float64)
    assert (np.asarray(fnp.points_in_boxes(pts, wrong)) < np.diff(res.offsets)).any()


def test_mmdet3d_nuscenes_origin_and_pastes(banks: dict[str, Path]) -> None:
    t = RemotePropagate(bank=str(banks["nuscenes"]), bank_classes=NUSC_BANK, classes=NUSC_CLASSES, paste=MANY)
    results = mmdet3d_nusc_results()
    before = gravity_boxes(results["gt_bboxes_3d"])
    m = before.shape[0]
    res, _ = t.propagator.apply(results["points"].tensor, before, np.random.default_rng(2))
    out = t.apply(results, np.random.default_rng(2))
    k = len(res.objects)
    assert k > 0
    boxes = out["gt_bboxes_3d"]
    assert boxes.box_dim == 9 and (boxes.tensor[m:, 7:] == 0).all()
    assert [NUSC_CLASSES[c] for c in out["gt_labels_3d"][m:]] == [NUSC_BANK[o.label] for o in res.objects]
    pasted = gravity_boxes(boxes)[m:]
    _check_paste(out["points"].tensor, res.n_scene_kept, before, pasted, res)


# ---------------------------------------------------------------------------------------------
# one implementation: the same rng gives the same output through all three entry points


@pytest.mark.parametrize("seed", [0, 7])
def test_same_rng_same_output_everywhere_kitti(banks: dict[str, Path], seed: int) -> None:
    bank = fnp.MemoryBank.load(banks["kitti"])
    cfg = make_config("fixed", MANY)
    t = RemotePropagate(bank=str(banks["kitti"]), bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES,
                        paste=MANY)
    aug = _pcdet(banks["kitti"], KITTI_CLASSES)
    for dd in pcdet_kitti_dicts():
        fid = dd["frame_id"]
        results = mmdet3d_kitti_results(fid)
        # the two frameworks' boxes of the frame are the same boxes (z: centre vs bottom)
        np.testing.assert_allclose(gravity_boxes(results["gt_bboxes_3d"]),
                                   dd["gt_boxes"], atol=2e-5)
        scene = dd["gt_boxes"].astype(np.float64)
        ref = fnp.propagate(dd["points"], scene, bank, np.random.default_rng(seed), cfg)
        a = aug.apply({**dd, "gt_boxes": dd["gt_boxes"].copy()}, np.random.default_rng(seed))
        # the mmdet3d entry sees the same boxes (its gravity centres are the float32 of OpenPCDet's)
        results["gt_bboxes_3d"] = LiDARInstance3DBoxes(dd["gt_boxes"], origin=(0.5, 0.5, 0.5))
        b = t.apply(results, np.random.default_rng(seed))
        m = len(scene)
        assert np.array_equal(a["points"], ref.points)
        np.testing.assert_array_equal(b["points"].tensor, ref.points)
        np.testing.assert_array_equal(a["gt_boxes"][m:], ref.boxes.astype(np.float32))
        np.testing.assert_allclose(gravity_boxes(b["gt_bboxes_3d"])[m:], ref.boxes, atol=1e-5)
        assert list(a["gt_names"][m:]) == [KITTI_CLASSES[c] for c in ref.labels]
        assert list(b["gt_labels_3d"][m:]) == list(ref.labels)


def test_same_rng_same_output_everywhere_nuscenes(banks: dict[str, Path]) -> None:
    bank = fnp.MemoryBank.load(banks["nuscenes"])
    t = RemotePropagate(bank=str(banks["nuscenes"]), bank_classes=NUSC_BANK, classes=NUSC_CLASSES)
    aug = _pcdet(banks["nuscenes"], NUSC_BANK, **{"n_paste": 10, "max_tries": 10})
    dd = pcdet_nusc_dict()
    ref = fnp.propagate(dd["points"], dd["gt_boxes"][:, :7], bank, np.random.default_rng(4))
    a = aug.apply(dd, np.random.default_rng(4))
    results = mmdet3d_nusc_results()
    results["gt_bboxes_3d"] = LiDARInstance3DBoxes(pcdet_nusc_dict()["gt_boxes"], box_dim=9,
                                                   origin=(0.5, 0.5, 0.5))
    b = t.apply(results, np.random.default_rng(4))
    assert len(ref.boxes) > 0
    assert np.array_equal(a["points"], ref.points)
    np.testing.assert_array_equal(b["points"].tensor, ref.points)


def test_seeded_generator_is_default_rng_in_the_main_process(banks: dict[str, Path]) -> None:
    t = RemotePropagate(bank=str(banks["kitti"]), bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES, seed=3)
    results = mmdet3d_kitti_results("000009")
    ref = mmdet3d_kitti_results("000009")
    out = t.transform(results)
    exp = t.apply(ref, np.random.default_rng(3))
    np.testing.assert_array_equal(out["points"].tensor, exp["points"].tensor)
    # the generator goes on: the next frame is not a repeat of the first
    g = t.propagator.generator()
    assert g is t.propagator.generator()
    # a pickled copy (a spawned DataLoader worker) makes its own
    clone = pickle.loads(pickle.dumps(t))
    assert clone.propagator._rng is None


def test_worker_seeds_differ(monkeypatch: pytest.MonkeyPatch, banks: dict[str, Path]) -> None:
    """In a torch DataLoader worker the generator mixes in torch's worker seed."""
    import types

    from fnp.integrations import remote

    p = RemotePropagator(banks["kitti"], KITTI_CLASSES, KITTI_CLASSES, seed=5)
    draws = {}
    for wseed in (100, 101):
        monkeypatch.setattr(remote, "_torch_worker_seed", lambda s=wseed: s)
        p._rng = None
        draws[wseed] = p.generator().random()
        assert draws[wseed] == np.random.default_rng([5, wseed]).random()
    assert draws[100] != draws[101]
    monkeypatch.setattr(remote, "_torch_worker_seed", lambda: None)
    assert isinstance(p.generator(), np.random.Generator)
    del types


# ---------------------------------------------------------------------------------------------
# OpenPCDet's dispatch


class _EasyDict(dict):  # what OpenPCDet's yaml loader gives: keys as attributes
    __getattr__ = dict.__getitem__


class _DataAugmentor:
    """OpenPCDet's DataAugmentor dispatch (pcdet/datasets/augmentor/data_augmentor.py):
    ``getattr(self, cfg.NAME)(config=cfg)`` per AUG_CONFIG_LIST item, then ``forward``
    runs the queue and applies ``gt_boxes_mask``."""

    def __init__(self, augmentor_configs: _EasyDict, class_names: list[str]) -> None:
        self.class_names = class_names
        self.data_augmentor_queue = []
        for cur_cfg in augmentor_configs.AUG_CONFIG_LIST:
            if cur_cfg.NAME in augmentor_configs.DISABLE_AUG_LIST:
                continue
            self.data_augmentor_queue.append(getattr(self, cur_cfg.NAME)(config=cur_cfg))

    def forward(self, data_dict: dict) -> dict:
        for aug in self.data_augmentor_queue:
            data_dict = aug(data_dict=data_dict)
        mask = data_dict.pop("gt_boxes_mask")
        data_dict["gt_boxes"] = data_dict["gt_boxes"][mask]
        data_dict["gt_names"] = data_dict["gt_names"][mask]
        return data_dict


def test_register_on_the_dispatch(banks: dict[str, Path]) -> None:
    cls = register(_DataAugmentor)
    assert cls is _DataAugmentor and hasattr(_DataAugmentor, ENTRY)
    item = _EasyDict(NAME=ENTRY, BANK=str(banks["kitti"]), BANK_CLASSES=KITTI_CLASSES, SEED=9,
                     PASTE=_EasyDict(N_PASTE=20, MAX_TRIES=20))
    da = _DataAugmentor(_EasyDict(AUG_CONFIG_LIST=[item], DISABLE_AUG_LIST=[]), KITTI_CLASSES)
    (aug,) = da.data_augmentor_queue
    assert isinstance(aug, RemotePropagateAugmentor)
    dd = pcdet_kitti_dicts()[2]  # Misc + Car: the Misc box is masked out at the end
    ref = RemotePropagateAugmentor(item, KITTI_CLASSES).apply({**dd}, np.random.default_rng(9))
    out = da.forward(dd)
    k = len(ref["gt_boxes"]) - 2
    assert k > 0
    assert list(out["gt_names"]) == ["Car"] + list(ref["gt_names"][2:])
    np.testing.assert_array_equal(out["points"], ref["points"])
    assert pickle.loads(pickle.dumps(da)).data_augmentor_queue[0].propagator.seed == 9


def test_register_without_pcdet_names_what_to_install() -> None:
    try:
        import pcdet  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="install OpenPCDet"):
            register()
    else:
        pytest.skip("pcdet is installed here")


def test_launcher_usage_and_missing_script(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fnp.integrations.openpcdet import main

    assert main([]) == 2 and "usage" in capsys.readouterr().out
    assert main([str(tmp_path / "train.py")]) == 2
    assert "SCRIPT not found" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# errors: one clear line naming the argument


def test_errors(banks: dict[str, Path], tmp_path: Path) -> None:
    k = str(banks["kitti"])
    with pytest.raises(FileNotFoundError, match="no memory bank file"):
        RemotePropagate(bank=str(tmp_path / "bank.npz"), bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES)
    with pytest.raises(ValueError, match="labels \\[1, 2\\] have no name in bank_classes"):
        RemotePropagate(bank=k, bank_classes=["Car"], classes=KITTI_CLASSES)
    with pytest.raises(ValueError, match="none of its classes"):
        RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=["car", "truck"])
    with pytest.raises(ValueError, match="preset"):
        RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES, preset="paper")
    with pytest.raises(ValueError, match="paste: unknown key 'n_pastes'"):
        RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES, paste={"n_pastes": 3})
    with pytest.raises(ValueError, match="n_paste"):
        RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES, paste={"n_paste": -1})
    with pytest.raises(ValueError, match="seed"):
        RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES, seed=-1)
    with pytest.raises(ValueError, match="bank_classes: class names must be unique"):
        RemotePropagate(bank=k, bank_classes=["Car", "Car", "Cyclist"], classes=KITTI_CLASSES)
    t = RemotePropagate(bank=k, bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES)
    r = mmdet3d_kitti_results("000002")
    r5 = dict(r, points=type(r["points"])(np.zeros((10, 5), np.float32), points_dim=5))
    with pytest.raises(ValueError, match="points: the frame's points have 5 channels.*stores objects with 4"):
        t.apply(r5, np.random.default_rng(0))
    with pytest.raises(KeyError, match="gt_labels_3d"):
        t.apply({"points": r["points"], "gt_bboxes_3d": r["gt_bboxes_3d"]}, np.random.default_rng(0))

    class CameraInstance3DBoxes(LiDARInstance3DBoxes):
        pass

    with pytest.raises(ValueError, match="gt_bboxes_3d: expected LiDARInstance3DBoxes"):
        t.apply(dict(r, gt_bboxes_3d=CameraInstance3DBoxes(np.zeros((0, 7)))), np.random.default_rng(0))
    with pytest.raises(ValueError, match="gt_labels_3d: expected \\(2,\\)"):
        t.apply(dict(r, gt_labels_3d=np.zeros(3, np.int64)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown keys \\['BANKS'\\]"):
        RemotePropagateAugmentor({"BANKS": k, "BANK": k, "BANK_CLASSES": KITTI_CLASSES}, KITTI_CLASSES)
    with pytest.raises(ValueError, match="BANK_CLASSES is required"):
        RemotePropagateAugmentor({"BANK": k}, KITTI_CLASSES)
    aug = RemotePropagateAugmentor({"BANK": k, "BANK_CLASSES": KITTI_CLASSES}, KITTI_CLASSES)
    dd = pcdet_kitti_dicts()[0]
    with pytest.raises(ValueError, match="gt_boxes2d"):
        aug.apply(dict(dd, gt_boxes2d=np.zeros((1, 4))), np.random.default_rng(0))
    with pytest.raises(ValueError, match="gt_boxes: expected \\(M, 8\\+\\) without gt_names"):
        aug.apply({"points": dd["points"], "gt_boxes": dd["gt_boxes"]}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="gt_names: expected 1 names, got 2"):
        aug.apply(dict(dd, gt_names=np.array(["Car", "Car"])), np.random.default_rng(0))


def test_bank_of_unknown_and_empty_classes(banks: dict[str, Path]) -> None:
    """Only bank classes the framework trains are drawn; an empty bank pastes nothing."""
    t = RemotePropagate(bank=str(banks["kitti"]), bank_classes=KITTI_CLASSES, classes=["Pedestrian", "Car"],
                        paste=MANY)
    assert t.propagator.draw_labels == (0, 1)
    out = t.apply(mmdet3d_kitti_results("000002"), np.random.default_rng(1))
    assert set(out["gt_labels_3d"][2:].tolist()) <= {0, 1}
    empty = RemotePropagate(bank=fnp.MemoryBank(fnp.BankConfig.fixed(range(3))), bank_classes=KITTI_CLASSES,
                            classes=KITTI_CLASSES)
    r = mmdet3d_kitti_results("000002")
    pts = r["points"]
    assert empty.apply(r, np.random.default_rng(0))["points"] is pts


def test_import_fnp_and_integrations_import_no_framework() -> None:
    code = ("import sys, fnp, fnp.integrations, fnp.integrations.remote, fnp.integrations.openpcdet, "
            "fnp.integrations.mmdet3d\n"
            "bad = [m for m in ('torch', 'mmcv', 'mmdet3d', 'mmengine', 'pcdet') if m in sys.modules]\n"
            "import importlib.util\n"
            "if importlib.util.find_spec('mmdet3d') is None: assert not bad, bad\n"
            "else: assert 'pcdet' not in bad\n"
            "import fnp as f2; import subprocess\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-c", "import sys, fnp; assert 'torch' not in sys.modules"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# ---------------------------------------------------------------------------------------------
# the bank files: docs/frameworks.md's block, and fnp relabel's bank.npz


def test_docs_bank_block_runs_as_written(tmp_path: Path) -> None:
    import os
    import re

    repo = Path(__file__).resolve().parents[1]
    text = (repo / "docs" / "frameworks.md").read_text()
    m = re.search(r"<!-- tested: bank -->\s*```bash\n(.*?)```", text, re.S)
    assert m, "docs/frameworks.md: no block marked <!-- tested: bank -->"
    script = f'fnp() {{ "{sys.executable}" -m fnp "$@"; }}\npython() {{ "{sys.executable}" "$@"; }}\n' \
             f"set -euo pipefail\n{m.group(1)}"
    env = {**os.environ, "KITTI": str(KITTI_TRAINING), "PYTHONPATH": str(repo / "python")}
    r = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    bank = fnp.MemoryBank.load(tmp_path / "bank_round0.npz")
    assert len(bank.queue(0)) > 0  # cars of frames 000000-000005
    t = RemotePropagate(bank=str(tmp_path / "bank_round0.npz"), bank_classes=["Car", "Pedestrian", "Cyclist"],
                        classes=KITTI_CLASSES, paste=MANY)
    out = t.apply(mmdet3d_kitti_results("000009"), np.random.default_rng(0))
    assert len(out["gt_bboxes_3d"]) > len(mmdet3d_kitti_results("000009")["gt_bboxes_3d"])


def test_relabel_writes_the_bank_the_entries_read(banks: dict[str, Path], tmp_path: Path) -> None:
    """fnp relabel --predictions: its NEW/bank.npz is what RemotePropagate / the OpenPCDet
    entry load (the seek results stand in for a detector's 16-column predictions)."""
    from fnp.cli import main

    out = tmp_path / "round2"
    assert main(["relabel", "--data", f"kitti:{KITTI_TRAINING}", "--predictions", str(banks["kitti_seek"]),
                 "--pseudo-labels", str(banks["kitti_seek"]), "--out", str(out),
                 "--frames", *KITTI_SEEK_FRAMES]) == 0
    bank = fnp.MemoryBank.load(out / "bank.npz")
    assert len(bank) > 0 and bank.point_dim == 4
    aug = RemotePropagateAugmentor({"BANK": str(out / "bank.npz"), "BANK_CLASSES": KITTI_CLASSES,
                                    "PASTE": {"N_PASTE": 20, "MAX_TRIES": 20}}, KITTI_CLASSES)
    assert set(aug.propagator.draw_labels) <= {1, 2}  # relabel's bank: the novel classes
    dd = pcdet_kitti_dicts()[3]
    m = len(dd["gt_boxes"])
    res = aug.apply(dd, np.random.default_rng(1))
    assert set(res["gt_names"][m:]) <= {"Pedestrian", "Cyclist"}


# ---------------------------------------------------------------------------------------------
# a property over synthetic frames: all three entries agree, for any seed, scene and config


def _synthetic(seed: int, n_boxes: int, dim: int) -> tuple[np.ndarray, np.ndarray, fnp.MemoryBank]:
    rng = np.random.default_rng(seed)
    r = 3.0 + 40.0 * np.sqrt(rng.random(20000))
    a = rng.uniform(-np.pi, np.pi, 20000)
    xyz = np.stack([r * np.cos(a), r * np.sin(a), -1.7 + 0.03 * rng.standard_normal(20000)], 1)
    pts = np.concatenate([xyz, rng.random((20000, dim - 3))], axis=1).astype(np.float32)
    ang = rng.uniform(-np.pi, np.pi, n_boxes)
    rb = rng.uniform(5, 35, n_boxes)
    boxes = np.stack([rb * np.cos(ang), rb * np.sin(ang), np.full(n_boxes, -0.9), rng.uniform(3, 5, n_boxes),
                      rng.uniform(1.5, 2, n_boxes), rng.uniform(1.4, 1.8, n_boxes),
                      rng.uniform(-np.pi, np.pi, n_boxes)], 1)
    bank = fnp.MemoryBank(fnp.BankConfig.fixed(range(3)))
    for label in range(3):
        for i in range(5):
            box = np.array([8.0 + 3 * i, 6.0 * label - 6, -0.9, 1.0 + label, 0.8, 1.5, 0.4 * i])
            local = (rng.random((80, 3)) - 0.5) * box[3:6] * 0.9
            obj = np.concatenate([local, rng.random((80, dim - 3))], 1).astype(np.float32)
            c, s = np.cos(box[6]), np.sin(box[6])
            world = obj.copy()
            world[:, 0] = c * obj[:, 0] - s * obj[:, 1] + box[0]
            world[:, 1] = s * obj[:, 0] + c * obj[:, 1] + box[1]
            world[:, 2] = obj[:, 2] + box[2]
            bank.admit(world, box[None], [label], [rng.random()], fnp.Source.SEEKER, f"{label}-{i}")
    return pts, boxes, bank


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), n_boxes=st.integers(0, 12), dim=st.sampled_from([4, 5]),
       preset=st.sampled_from(["fixed", "reference"]), n_paste=st.integers(0, 12))
def test_entries_agree_with_propagate(seed: int, n_boxes: int, dim: int, preset: str, n_paste: int) -> None:
    pts, boxes, bank = _synthetic(seed, n_boxes, dim)
    names = ["a", "b", "c"]
    structure = LiDARInstance3DBoxes(boxes, origin=(0.5, 0.5, 0.5))  # float32, bottom centre
    # the gravity-centre boxes every entry sees: the transform's own conversion of the structure
    scene = structure.tensor.astype(np.float64)
    scene[:, 2] += scene[:, 5] / 2
    cfg = make_config(preset, {"n_paste": n_paste})
    ref = fnp.propagate(pts, scene, bank, np.random.default_rng(seed), cfg)
    k = len(ref.boxes)
    t = RemotePropagate(bank=bank, bank_classes=names, classes=names, preset=preset,
                        paste={"n_paste": n_paste})
    r = t.apply({"points": LiDARPoints(pts, points_dim=dim), "gt_bboxes_3d": structure,
                 "gt_labels_3d": np.zeros(n_boxes, np.int64)}, np.random.default_rng(seed))
    pc = RemotePropagateAugmentor.__new__(RemotePropagateAugmentor)  # the bank is in memory here
    pc.propagator = RemotePropagator(bank, names, names, cfg)
    d = pc.apply({"points": pts, "gt_boxes": scene.copy(), "gt_names": np.array(["a"] * n_boxes)},
                 np.random.default_rng(seed))
    np.testing.assert_array_equal(r["points"].tensor, ref.points)
    np.testing.assert_array_equal(d["points"], ref.points)
    assert len(r["gt_bboxes_3d"]) == len(d["gt_boxes"]) == n_boxes + k
    np.testing.assert_array_equal(d["gt_boxes"][n_boxes:], ref.boxes)
    back = r["gt_bboxes_3d"].tensor[n_boxes:].astype(np.float64)
    back[:, 2] += back[:, 5] / 2
    np.testing.assert_allclose(back, ref.boxes, atol=1e-5)  # float32 storage of mmdet3d's tensor
    assert list(r["gt_labels_3d"][n_boxes:]) == list(ref.labels)
    assert list(d["gt_names"][n_boxes:]) == [names[c] for c in ref.labels]


def test_launcher_registers_then_runs_the_script(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``python -m fnp.integrations.openpcdet train.py ARGS``: on a pcdet package laid out like
    OpenPCDet's (pcdet/datasets/augmentor/data_augmentor.py), the script sees the entry and
    its own arguments."""
    from fnp.integrations.openpcdet import main

    pkg = tmp_path / "site" / "pcdet" / "datasets" / "augmentor"
    pkg.mkdir(parents=True)
    for d in (pkg, pkg.parent, pkg.parent.parent):
        (d / "__init__.py").write_text("")
    (pkg / "data_augmentor.py").write_text("class DataAugmentor:\n    pass\n")
    tools = tmp_path / "tools"
    tools.mkdir()
    (tools / "helper.py").write_text("VALUE = 'from tools/'\n")
    (tools / "train.py").write_text(
        "import sys\nfrom pathlib import Path\nimport helper\n"
        "from pcdet.datasets.augmentor.data_augmentor import DataAugmentor\n"
        "if __name__ == '__main__':\n"
        "    Path(sys.argv[2]).write_text(f\"{hasattr(DataAugmentor, 'fnp_remote_propagate')} {sys.argv[1]} "
        "{helper.VALUE}\")\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.setattr(sys, "argv", sys.argv[:])
    monkeypatch.setattr(sys, "path", sys.path[:])
    out = tmp_path / "seen.txt"
    assert main([str(tools / "train.py"), "--cfg_file", str(out)]) == 0
    assert out.read_text() == "True --cfg_file from tools/"
    for m in [m for m in sys.modules if m == "pcdet" or m.startswith("pcdet.") or m == "helper"]:
        del sys.modules[m]


class _Frames:
    """A map-style dataset whose items are the transform's pastes of one frame."""

    def __init__(self, t: RemotePropagate) -> None:
        self.t = t

    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int) -> np.ndarray:
        out = self.t.transform(mmdet3d_kitti_results("000009"))
        return np.asarray(out["gt_bboxes_3d"].tensor[:, :2], np.float64).round(4)


def test_dataloader_workers_draw_their_own_pastes(banks: dict[str, Path]) -> None:
    """In torch DataLoader workers each worker draws its own pastes from (seed, torch's worker
    seed): two workers differ, and the same torch seed repeats the run."""
    torch = pytest.importorskip("torch")
    t = RemotePropagate(bank=str(banks["kitti"]), bank_classes=KITTI_CLASSES, classes=KITTI_CLASSES,
                        paste=MANY, seed=1)

    def run() -> list[np.ndarray]:
        g = torch.Generator()
        g.manual_seed(123)
        dl = torch.utils.data.DataLoader(_Frames(t), batch_size=None, num_workers=2, generator=g,
                                         multiprocessing_context="fork")
        return [np.asarray(x) for x in dl]

    a, b = run(), run()
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    # items 0, 2 come from worker 0 and 1, 3 from worker 1: their first pastes differ
    assert not np.array_equal(a[0], a[1])
