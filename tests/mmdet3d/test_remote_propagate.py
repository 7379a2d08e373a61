"""fnp.integrations.mmdet3d.RemotePropagate in the real mmdetection3d (issue 28).

Runs in .venv-mmdet3d (scripts/mmdet3d-venv, made by scripts/test): mmdet3d 1.4.0, mmcv
2.1.0 with its CPU ops, torch 2.1.2, numpy < 2, and the fnp wheel. The transform is built
from a config through ``custom_imports`` and mmdet3d's TRANSFORMS registry, inside
mmdet3d's own KittiDataset / NuScenesDataset with its loading transforms, on the shared
KITTI frame 000008 and the nuScenes sample. Points in the returned boxes are counted on the
returned structure's tensor (bottom centre) by mmcv's CPU op ``points_in_boxes_cpu`` (the CPU
twin of the CUDA-only op behind ``LiDARInstance3DBoxes.points_in_boxes_all``) and by
``box_np_ops.points_in_rbbox``, which mmdet3d's ObjectSample uses.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.utils import import_modules_from_strings

import fnp

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
KITTI = DATA / "kitti"
NUSC = DATA / "nuscenes" / "mmdetection3d"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")

KITTI_CLASSES = ["Pedestrian", "Cyclist", "Car"]  # mmdet3d's KITTI configs' order
NUSC_CLASSES = ["car", "truck", "construction_vehicle", "bus", "trailer", "barrier", "motorcycle", "bicycle",
                "pedestrian", "traffic_cone"]
BANK_KITTI = ["Car", "Pedestrian", "Cyclist"]  # fnp relabel's default --classes order
BANK_NUSC = ["car", "truck", "bus", "pedestrian", "barrier", "traffic_cone", "bicycle"]

CONFIG = """
custom_imports = dict(imports=['fnp.integrations.mmdet3d'], allow_failed_imports=False)
class_names = {classes!r}
train_pipeline = [
    dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim={dim}, use_dim={dim}),
    dict(type='LoadAnnotations3D', with_bbox_3d=True, with_label_3d=True),
    dict(type='RemotePropagate', bank={bank!r}, bank_classes={bank_classes!r}, classes=class_names,
         paste=dict(n_paste=20, max_tries=20), seed={seed}),
]
train_dataset = dict(type={dataset!r}, data_root={root!r}, ann_file={ann!r}, data_prefix={prefix!r},
                     pipeline=train_pipeline, metainfo=dict(classes=class_names),
                     modality=dict(use_lidar=True, use_camera=False), box_type_3d='LiDAR',
                     test_mode=False, filter_empty_gt=False)  # no Pack3DDetInputs here
"""


@pytest.fixture(scope="module")
def banks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from fnp.cli import main

    root = tmp_path_factory.mktemp("seek")
    frames = [f"{i:06d}" for i in range(10)]
    assert main(["seek", str(KITTI / "avod" / "training"), "--out", str(root / "k"),
                 "--frames", *frames]) == 0
    assert main(["seek", "--nuscenes", str(NUSC / "n015-2018-07-24-11-22-45+0800.pkl"), "--out",
                 str(root / "n")]) == 0
    out = {}
    for key, classes in (("kitti", BANK_KITTI), ("nuscenes", BANK_NUSC)):
        out[key] = root / f"{key}.npz"
        fnp.MemoryBank.from_seek(root / key[0], classes).save(out[key])
    return out


def _dataset(kind: str, bank: Path, seed: int, with_transform: bool = True):
    from mmdet3d.registry import DATASETS

    if kind == "kitti":
        fmt = dict(classes=KITTI_CLASSES, dim=4, bank=str(bank), bank_classes=BANK_KITTI, seed=seed,
                   dataset="KittiDataset", root=str(KITTI), ann=str(KITTI / "mmdetection3d" / "000008.pkl"),
                   prefix=dict(pts="avod/training/velodyne"))
    else:
        fmt = dict(classes=NUSC_CLASSES, dim=5, bank=str(bank), bank_classes=BANK_NUSC, seed=seed,
                   dataset="NuScenesDataset", root=str(NUSC), ann="n015-2018-07-24-11-22-45+0800.pkl",
                   prefix=dict(pts="samples/LIDAR_TOP", sweeps="sweeps/LIDAR_TOP"))
    cfg = Config.fromstring(CONFIG.format(**fmt), ".py")
    import_modules_from_strings(**cfg.custom_imports)
    init_default_scope("mmdet3d")
    ds_cfg = copy.deepcopy(cfg.train_dataset)
    if not with_transform:
        ds_cfg["pipeline"] = ds_cfg["pipeline"][:-1]
    return DATASETS.build(ds_cfg)


def _inside(xyz: torch.Tensor, boxes: torch.Tensor) -> np.ndarray:
    """(N, T) bool: point n is in bottom-centre box t (mmcv.ops.points_in_boxes_cpu)."""
    from mmcv.ops import points_in_boxes_cpu

    return points_in_boxes_cpu(xyz[None].contiguous(), boxes[None].contiguous())[0].numpy().astype(bool)


def _gravity(boxes) -> np.ndarray:
    """(M, 7) fnp boxes from mmdet3d's structure, through its own gravity_center."""
    out = boxes.tensor[:, :7].numpy().astype(np.float64)
    out[:, :3] = boxes.gravity_center.numpy()
    return out


def test_registered_through_custom_imports(banks: dict[str, Path]) -> None:
    from mmdet3d.registry import TRANSFORMS

    from fnp.integrations.mmdet3d import RemotePropagate

    ds = _dataset("kitti", banks["kitti"], 0)
    assert TRANSFORMS.get("RemotePropagate") is RemotePropagate
    assert isinstance(ds.pipeline.transforms[-1], RemotePropagate)


@pytest.mark.parametrize("kind", ["kitti", "nuscenes"])
@pytest.mark.parametrize("seed", [0, 3])
def test_pastes_in_mmdet3d(banks: dict[str, Path], kind: str, seed: int) -> None:
    from mmdet3d.structures import LiDARInstance3DBoxes, LiDARPoints

    from fnp.integrations.openpcdet import RemotePropagateAugmentor

    before = _dataset(kind, banks[kind], seed, with_transform=False)[0]
    ds = _dataset(kind, banks[kind], seed)
    out = ds[0]  # the first frame of this process: the transform's generator is default_rng(seed)
    t = ds.pipeline.transforms[-1]
    classes = KITTI_CLASSES if kind == "kitti" else NUSC_CLASSES
    bank_classes = BANK_KITTI if kind == "kitti" else BANK_NUSC

    boxes0 = before["gt_bboxes_3d"]
    m = len(boxes0)
    scene = _gravity(boxes0)
    pts0 = before["points"].tensor.numpy()
    ref = fnp.propagate(pts0, scene, fnp.MemoryBank.load(banks[kind]), np.random.default_rng(seed),
                        t.propagator.config, classes=t.propagator.draw_labels)
    k = len(ref.objects)
    assert k > 0

    boxes, points = out["gt_bboxes_3d"], out["points"]
    assert isinstance(boxes, LiDARInstance3DBoxes) and isinstance(points, LiDARPoints)
    assert len(boxes) == m + k and boxes.box_dim == boxes0.box_dim
    assert torch.equal(boxes.tensor[:m], boxes0.tensor)
    # one implementation: the same rng gives fnp.propagate's output ...
    np.testing.assert_array_equal(points.tensor.numpy(), ref.points)
    np.testing.assert_allclose(_gravity(boxes)[m:], ref.boxes, atol=1e-5)
    assert [classes[c] for c in out["gt_labels_3d"][m:]] == [bank_classes[c] for c in ref.labels]
    # ... and the OpenPCDet entry's, on the same frame in its layout
    aug = RemotePropagateAugmentor({"BANK": str(banks[kind]), "BANK_CLASSES": bank_classes,
                                    "PASTE": {"N_PASTE": 20, "MAX_TRIES": 20}}, classes)
    names = np.array([classes[c] if c >= 0 else "ignore" for c in before["gt_labels_3d"]])
    dd = aug.apply({"points": pts0.copy(), "gt_boxes": scene.astype(np.float32), "gt_names": names},
                   np.random.default_rng(seed))
    np.testing.assert_array_equal(dd["points"], ref.points)

    # never an overlap with the frame's boxes or each other
    pasted = _gravity(boxes)[m:]
    assert (np.asarray(fnp.iou_bev(pasted, scene)) == 0).all()
    iou = np.asarray(fnp.iou_bev(pasted, pasted))
    assert (iou[~np.eye(k, dtype=bool)] == 0).all()

    # counted in mmdet3d's own box tensor (bottom centre) by mmcv's op: each pasted box holds
    # all of its object's points and nothing else (1 mm either way for float32)
    xyz = points.tensor[:, :3]
    t7 = boxes.tensor[m:, :7].clone()
    grown, shrunk = t7.clone(), t7.clone()
    grown[:, 3:6] += 2e-3
    grown[:, 2] -= 1e-3
    shrunk[:, 3:6] -= 2e-3
    shrunk[:, 2] += 1e-3
    from mmdet3d.structures.ops import box_np_ops

    n_scene = ref.n_scene_kept
    # mmcv's op, and mmdet3d's numpy test (the one ObjectSample removes points with)
    for count in (_inside, lambda p, b: box_np_ops.points_in_rbbox(p.numpy(), b.numpy())):
        in_grown, in_shrunk = count(xyz, grown), count(xyz, shrunk)
        for j in range(k):
            lo, hi = n_scene + int(ref.offsets[j]), n_scene + int(ref.offsets[j + 1])
            block = np.zeros(len(xyz), bool)
            block[lo:hi] = True
            assert in_grown[block, j].all(), f"box {j}: its own points are not all inside"
            assert not in_shrunk[~block, j].any(), f"box {j}: points of something else inside"
    for j in range(k):
        # the density simulator: at least N - floor(N / 2) of the object's N points
        n = ref.objects[j].points.shape[0]
        assert n - n // 2 <= int(ref.offsets[j + 1] - ref.offsets[j]) <= n
    # the origin: the same numbers read as gravity centres (no conversion) miss points
    wrong = LiDARInstance3DBoxes(torch.as_tensor(ref.boxes, dtype=torch.float32), origin=(0.5, 0.5, 0))
    counts = _inside(xyz, wrong.tensor[:, :7]).sum(axis=0)
    assert (counts < np.diff(ref.offsets)).any()
