"""mmdetection3d v1.x infos carrying fnp's pseudo-labels as ``instances``.

mmdetection3d's own box conventions (``fnp.data.mmdet3d``) are written:

* KITTI ``instances[].bbox_3d``: the **camera** box ``[x, y, z, l, h, w, ry]``,
  rectified camera 0, bottom centre (``CameraInstance3DBoxes`` origin (0.5, 1, 0.5));
  ``center_2d`` is the P2 projection of the gravity centre and ``depth`` its
  projective depth, as ``update_infos_to_v2.py`` computes them; ``difficulty``
  follows mmdetection3d's ``add_difficulty_to_annos`` (2D height > 40 / 25 px, no
  +1 as in OpenPCDet).
* nuScenes ``instances[].bbox_3d``: ``[x, y, z, l, w, h, yaw]`` LIDAR_TOP with the
  **gravity** centre (loaded with origin (0.5, 0.5, 0.5)) = fnp's box; ``velocity``
  ``[0, 0]`` (the seeker estimates none), ``num_radar_pts`` 0, ``bbox_3d_isvalid`` True.

Base-class instances stay as they were, instances of the ``novel`` classes are
replaced by pseudo-labels (``score`` = fnp's ranking score), DontCare / ``-1``
instances stay (KITTI: last). A novel class missing from ``metainfo.categories``
gets the next free id. nuScenes ``cam_instances`` of novel classes are removed
and none are added for pseudo-labels (they are mono-3D targets; fnp has no
per-camera boxes for them).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp import _core
from fnp.data.kitti import KittiCalib
from fnp.data.mmdet3d import KITTI_CLASSES
from fnp.data.nuscenes import CLASSES as NUSC_CLASSES
from fnp.export.kitti import camera_fields
from fnp.export.openpcdet import ExportStats, num_points_fov
from fnp.export.pseudo import PseudoLabels

__all__ = [
    "categories_with",
    "kitti_instances",
    "mmdet3d_difficulty",
    "nuscenes_instances",
    "to_mmdet3d_camera",
]


def categories_with(metainfo: Mapping[str, Any], novel: set[str], default: tuple[str, ...]) -> dict[str, int]:
    """``metainfo.categories`` (or ``default`` when absent) plus the novel classes it lacks."""
    cats = {str(k): int(v) for k, v in (metainfo.get("categories") or {}).items()}
    if not cats:
        cats = {name: i for i, name in enumerate(default)}
    nxt = max([v for v in cats.values()] + [-1]) + 1
    for name in sorted(novel):
        if name not in cats:
            cats[name] = nxt
            nxt += 1
    return cats


def to_mmdet3d_camera(boxes: NDArray[np.float64], calib: KittiCalib) -> NDArray[np.float64]:
    """(K, 7) fnp LiDAR boxes -> (K, 7) mmdetection3d KITTI ``bbox_3d`` ``[x, y, z, l, h, w, ry]``."""
    k7 = camera_fields(boxes, calib).kitti7  # h, w, l, x, y, z, ry
    return k7[:, [3, 4, 5, 2, 0, 1, 6]]


def mmdet3d_difficulty(boxes2d: NDArray[np.float64], truncated: NDArray[np.float64],
                       occluded: NDArray[np.float64]) -> NDArray[np.int64]:  # fmt: skip
    """mmdetection3d ``add_difficulty_to_annos``: a level needs 2D height (y2 - y1) > 40 / 25 / 25
    px, occlusion <= 0 / 1 / 2 and truncation <= 0.15 / 0.3 / 0.5; -1 if none fits."""
    h = boxes2d[:, 3] - boxes2d[:, 1]
    out = np.full(len(h), -1, np.int64)
    for lvl, (min_h, max_o, max_t) in reversed(list(enumerate(((40, 0, 0.15), (25, 1, 0.3), (25, 2, 0.5))))):
        out[(h > min_h) & (occluded <= max_o) & (truncated <= max_t)] = lvl
    return out


def kitti_instances(
    entry: Mapping[str, Any],
    pseudo: PseudoLabels | None,
    novel: set[str],
    categories: Mapping[str, int],
    id_to_name: Mapping[int, str],
    calib: KittiCalib,
    points: NDArray[np.float32] | None,
    stats: ExportStats,
) -> list[dict[str, Any]]:
    """A v1.x KITTI entry's new ``instances``: base kept, novel replaced, DontCare last."""
    old = entry.get("instances", [])
    base, dont = [], []
    for ins in old:
        lab = int(ins.get("bbox_label_3d", ins.get("bbox_label", -1)))
        if lab < 0:
            dont.append(copy.deepcopy(ins))
        elif id_to_name.get(lab) in novel:
            stats.novel_gt_removed += 1
        else:
            base.append(copy.deepcopy(ins))
    stats.base_kept += len(base)
    new: list[dict[str, Any]] = []
    if pseudo is not None:
        stats.pseudo_other.update(n for n in pseudo.names if n not in novel)
        p = pseudo.select(novel)
        stats.pseudo_added.update(p.names)
        cam = to_mmdet3d_camera(p.boxes, calib)
        cf = camera_fields(p.boxes, calib)
        # gravity centre = bottom centre moved up by h/2 (camera y points down)
        centre = cam[:, :3] - np.stack([np.zeros(len(p)), cam[:, 4] / 2, np.zeros(len(p))], axis=1)
        uvw = np.concatenate([centre, np.ones((len(p), 1))], axis=1) @ calib.P2.T
        diff = mmdet3d_difficulty(p.boxes2d, np.zeros(len(p)), np.zeros(len(p)))
        shape = entry.get("images", {}).get("CAM2", {})
        hw = (int(shape.get("height", 375)), int(shape.get("width", 1242)))
        npts = np.full(len(p), -1) if points is None else num_points_fov(points, cf.boxes_lidar, calib, hw)
        for i, name in enumerate(p.names):
            cid = int(categories[name])
            new.append({
                "bbox": [float(v) for v in p.boxes2d[i]],
                "bbox_label": cid,
                "bbox_3d": [float(v) for v in cam[i]],
                "bbox_label_3d": cid,
                "depth": float(uvw[i, 2]),
                "center_2d": [float(uvw[i, 0] / uvw[i, 2]), float(uvw[i, 1] / uvw[i, 2])],
                "num_lidar_pts": int(npts[i]),
                "difficulty": int(diff[i]),
                "truncated": 0.0,
                "occluded": 0,
                "alpha": float(cf.alpha[i]),
                "score": float(p.scores[i]),
            })  # fmt: skip
    out = base + new
    for j, ins in enumerate(out):  # mmdet3d numbers the objects, DontCare -1
        ins["index"] = j
        ins["group_id"] = j
    for j, ins in enumerate(dont):
        ins["index"] = -1
        ins["group_id"] = len(out) + j
    return out + dont


def nuscenes_instances(
    entry: Mapping[str, Any],
    pseudo: PseudoLabels | None,
    novel: set[str],
    categories: Mapping[str, int],
    id_to_name: Mapping[int, str],
    points: NDArray[np.float32] | None,
    stats: ExportStats,
) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """A v1.x nuScenes entry's new ``instances`` and ``cam_instances``."""
    base = []
    for ins in entry.get("instances", []):
        lab = int(ins.get("bbox_label_3d", -1))
        if lab >= 0 and id_to_name.get(lab) in novel:
            stats.novel_gt_removed += 1
        else:
            base.append(copy.deepcopy(ins))
    stats.base_kept += len(base)
    cam_inst = {
        cam: [
            copy.deepcopy(ci) for ci in rows if id_to_name.get(int(ci.get("bbox_label_3d", -1))) not in novel
        ]
        for cam, rows in (entry.get("cam_instances") or {}).items()
    }
    if pseudo is not None:
        stats.pseudo_other.update(n for n in pseudo.names if n not in novel)
        p = pseudo.select(novel)
        stats.pseudo_added.update(p.names)
        npts = (np.full(len(p), -1) if points is None
                else _core.points_in_boxes(points, p.boxes.astype(np.float32)))  # fmt: skip
        for i, name in enumerate(p.names):
            cid = int(categories[name])
            base.append({
                "bbox_label": cid,
                "bbox_3d": [float(v) for v in p.boxes[i]],
                "bbox_3d_isvalid": np.bool_(True),
                "bbox_label_3d": cid,
                "num_lidar_pts": np.int64(npts[i]),
                "num_radar_pts": np.int64(0),
                "velocity": [0.0, 0.0],
                "score": float(p.scores[i]),
            })  # fmt: skip
    return base, cam_inst


DEFAULT_CATEGORIES = {"kitti": KITTI_CLASSES, "nuscenes": NUSC_CLASSES}
