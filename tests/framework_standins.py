"""Stand-ins of mmdetection3d's point and box structures, and OpenPCDet-style data dicts
built from the shared infos, for the main suite (no torch, no mmdet3d).

`LiDARInstance3DBoxes` and `LiDARPoints` follow mmdetection3d v1.x
(``mmdet3d/structures/bbox_3d/base_box3d.py``, ``lidar_box3d.py``,
``mmdet3d/structures/points/base_points.py``): a float32 ``tensor`` (numpy here, torch
there), the box origin argument converted to the bottom centre (0.5, 0.5, 0) in the
constructor, ``gravity_center`` = bottom z + z_size / 2, ``new_box`` / ``new_point`` that
keep ``box_dim`` / ``with_yaw`` and ``points_dim`` / ``attribute_dims``. The real
classes are tested in tests/mmdet3d (its own venv).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fnp.data import kitti
from fnp.data.infos import load_info_file

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI_TRAINING = DATA / "kitti" / "avod" / "training"
PCDET_KITTI_INFOS = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"
NUSC_DIR = DATA / "nuscenes" / "mmdetection3d"
NUSC_INFO = NUSC_DIR / "n015-2018-07-24-11-22-45+0800.pkl"

KITTI_CLASSES = ["Car", "Pedestrian", "Cyclist"]
#: mmdetection3d / OpenPCDet's nuScenes class order
NUSC_CLASSES = ["car", "truck", "construction_vehicle", "bus", "trailer", "barrier", "motorcycle",
                "bicycle", "pedestrian", "traffic_cone"]
#: the nuScenes info's own label ids (metainfo.categories)
NUSC_INFO_CLASSES = ["car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle",
                     "pedestrian", "traffic_cone", "barrier"]


class LiDARInstance3DBoxes:
    """mmdetection3d's LiDAR boxes: (x, y, z, x_size, y_size, z_size, yaw, ...), bottom
    centre, yaw 0 along +x increasing towards +y."""

    def __init__(self, tensor: Any, box_dim: int = 7, with_yaw: bool = True,
                 origin: tuple[float, float, float] = (0.5, 0.5, 0)) -> None:
        t = np.asarray(tensor, dtype=np.float32)
        if t.size == 0:
            t = t.reshape(-1, box_dim)
        assert t.ndim == 2 and t.shape[-1] == box_dim
        self.box_dim, self.with_yaw = box_dim, with_yaw
        self.tensor = t.copy()
        if origin != (0.5, 0.5, 0):
            dst = np.array((0.5, 0.5, 0), np.float32)
            src = np.array(origin, np.float32)
            self.tensor[:, :3] += self.tensor[:, 3:6] * (dst - src)

    @property
    def gravity_center(self) -> np.ndarray:
        g = self.tensor[:, :3].copy()
        g[:, 2] = self.tensor[:, 2] + self.tensor[:, 5] * 0.5
        return g

    def new_box(self, data: Any) -> LiDARInstance3DBoxes:
        return LiDARInstance3DBoxes(np.asarray(data, np.float32), box_dim=self.box_dim,
                                    with_yaw=self.with_yaw)

    def __len__(self) -> int:
        return int(self.tensor.shape[0])


class LiDARPoints:
    """mmdetection3d's LiDAR points: a float32 (N, points_dim) tensor."""

    def __init__(self, tensor: Any, points_dim: int = 3,
                 attribute_dims: dict[str, Any] | None = None) -> None:
        t = np.asarray(tensor, dtype=np.float32)
        if t.size == 0:
            t = t.reshape(-1, points_dim)
        assert t.ndim == 2 and t.shape[-1] == points_dim
        self.tensor = t.copy()
        self.points_dim = points_dim
        self.attribute_dims = attribute_dims

    def new_point(self, data: Any) -> LiDARPoints:
        return LiDARPoints(np.asarray(data, np.float32), points_dim=self.points_dim,
                           attribute_dims=self.attribute_dims)


def gravity_boxes(boxes: LiDARInstance3DBoxes) -> np.ndarray:
    """(M, 7) fnp boxes from a box structure, through its own gravity_center."""
    out = boxes.tensor[:, :7].astype(np.float64)
    out[:, :3] = boxes.gravity_center
    return out


def kitti_points(fid: str) -> np.ndarray:
    """(N, 4) float32 velodyne points, as OpenPCDet's ``get_lidar`` / mmdet3d's
    ``LoadPointsFromFile(load_dim=4, use_dim=4)`` read them."""
    return np.fromfile(KITTI_TRAINING / "velodyne" / f"{fid}.bin", dtype=np.float32).reshape(-1, 4)


def pcdet_kitti_dicts() -> list[dict[str, Any]]:
    """OpenPCDet's KITTI training data_dicts (before its augmentor) from the shared infos:
    annos without DontCare, ``gt_boxes = gt_boxes_lidar`` (z centre), ``gt_names``, the
    ``gt_boxes_mask`` of ``prepare_data``."""
    out = []
    for info in load_info_file(PCDET_KITTI_INFOS):
        fid = info["point_cloud"]["lidar_idx"]
        annos = info["annos"]
        keep = [i for i, n in enumerate(annos["name"]) if n != "DontCare"]
        names = np.array([annos["name"][i] for i in keep])
        boxes = np.asarray(annos["gt_boxes_lidar"], np.float32).reshape(-1, 7)
        assert len(boxes) == len(names)
        out.append({"frame_id": fid, "points": kitti_points(fid), "gt_boxes": boxes, "gt_names": names,
                    "gt_boxes_mask": np.array([n in KITTI_CLASSES for n in names], np.bool_)})
    return out


def nusc_arrays() -> dict[str, Any]:
    """The shared nuScenes sample: (N, 5) keyframe points (x, y, z, intensity, time lag 0,
    as ``LoadPointsFromMultiSweeps`` / OpenPCDet set the 5th channel of the keyframe),
    (M, 9) gravity-centre boxes with velocity, names (-1 labels dropped)."""
    info = load_info_file(NUSC_INFO)
    d = info["data_list"][0]
    raw = np.fromfile(NUSC_DIR / "samples" / "LIDAR_TOP" / d["lidar_points"]["lidar_path"],
                      dtype=np.float32).reshape(-1, 5)
    pts = raw.copy()
    pts[:, 4] = 0.0
    inst = [i for i in d["instances"] if i["bbox_label_3d"] >= 0]
    boxes = np.array([list(i["bbox_3d"]) + list(i["velocity"]) for i in inst], np.float32)
    names = np.array([NUSC_INFO_CLASSES[i["bbox_label_3d"]] for i in inst])
    return {"token": d["token"], "points": pts, "boxes": boxes, "names": names}


def pcdet_nusc_dict() -> dict[str, Any]:
    n = nusc_arrays()
    return {"frame_id": n["token"], "points": n["points"], "gt_boxes": n["boxes"], "gt_names": n["names"],
            "gt_boxes_mask": np.array([x in NUSC_CLASSES for x in n["names"]], np.bool_)}


def mmdet3d_kitti_results(fid: str) -> dict[str, Any]:
    """mmdetection3d's results dict of a KITTI frame after LoadPointsFromFile and
    LoadAnnotations3D: label_2 boxes (without DontCare) as bottom-centre LiDAR boxes, labels
    = class_names index (-1 for other classes)."""
    calib = kitti.read_calib(KITTI_TRAINING / "calib" / f"{fid}.txt")
    lab = kitti.read_labels(KITTI_TRAINING / "label_2" / f"{fid}.txt", calib)
    keep = [i for i, n in enumerate(lab.names) if lab.has_3d[i]]
    boxes = np.asarray(lab.boxes, np.float64)[keep].reshape(-1, 7)
    return {"points": LiDARPoints(kitti_points(fid), points_dim=4),
            "gt_bboxes_3d": LiDARInstance3DBoxes(boxes, box_dim=7, origin=(0.5, 0.5, 0.5)),
            "gt_labels_3d": np.array([KITTI_CLASSES.index(lab.names[i]) if lab.names[i] in KITTI_CLASSES
                                      else -1 for i in keep], np.int64)}


def mmdet3d_nusc_results() -> dict[str, Any]:
    """The shared nuScenes sample as mmdetection3d loads it: gravity-centre boxes read with
    origin (0.5, 0.5, 0.5), as ``NuScenesDataset.parse_ann_info`` does."""
    n = nusc_arrays()
    return {"points": LiDARPoints(n["points"], points_dim=5),
            "gt_bboxes_3d": LiDARInstance3DBoxes(n["boxes"], box_dim=9, origin=(0.5, 0.5, 0.5)),
            "gt_labels_3d": np.array([NUSC_CLASSES.index(x) for x in n["names"]], np.int64)}
