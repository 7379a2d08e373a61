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
gets the next free id. nuScenes ``cam_instances`` (mono-3D targets) of novel
classes are removed; each pseudo-label is added to the ``cam_instances`` of the
camera it was sought from, as mmdetection3d's ``get_nuscenes_2d_boxes`` lays
them out: ``bbox_3d`` ``[x, y, z, l, h, w, yaw]`` in that camera's frame at the
gravity centre (``lidar2cam``; yaw such that the heading is ``(cos yaw, 0,
-sin yaw)``), ``center_2d`` / ``depth`` its ``cam2img`` projection, ``velocity``
``[0, 0]``, ``attr_label`` the class default (`DEFAULT_ATTRIBUTE`) in mmdetection3d's
attribute order. Their ``bbox`` is the 2D detection the box was sought from (the
converter's is the projected GT box, clipped to the image). Checked against the
fixture's own ``cam_instances``: the GT boxes converted this way match them.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp import _core
from fnp.boxset import BoxSet
from fnp.data.kitti import KittiCalib
from fnp.data.mmdet3d import KITTI_CLASSES
from fnp.data.nuscenes import CLASSES as NUSC_CLASSES
from fnp.data.nuscenes_results import DEFAULT_ATTRIBUTE
from fnp.export.kitti import camera_fields
from fnp.export.openpcdet import num_points_fov
from fnp.export.stats import ExportStats

__all__ = [
    "MMDET3D_NUSCENES_ATTRIBUTES",
    "categories_with",
    "lidar_to_cam_box",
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
                       occluded: NDArray[np.float64]) -> NDArray[np.int64]:
    """mmdetection3d ``add_difficulty_to_annos``: a level needs 2D height (y2 - y1) > 40 / 25 / 25
    px, occlusion <= 0 / 1 / 2 and truncation <= 0.15 / 0.3 / 0.5; -1 if none fits."""
    h = boxes2d[:, 3] - boxes2d[:, 1]
    out = np.full(len(h), -1, np.int64)
    for lvl, (min_h, max_o, max_t) in reversed(list(enumerate(((40, 0, 0.15), (25, 1, 0.3), (25, 2, 0.5))))):
        out[(h > min_h) & (occluded <= max_o) & (truncated <= max_t)] = lvl
    return out


def kitti_instances(
    entry: Mapping[str, Any],
    pseudo: BoxSet | None,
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
        p = pseudo.of_classes(novel)
        stats.pseudo_added.update(p.names)
        cam = to_mmdet3d_camera(p.boxes, calib)
        cf = camera_fields(p.boxes, calib)
        # gravity centre = bottom centre moved up by h/2 (camera y points down)
        centre = cam[:, :3] - np.stack([np.zeros(len(p)), cam[:, 4] / 2, np.zeros(len(p))], axis=1)
        uvw = np.concatenate([centre, np.ones((len(p), 1))], axis=1) @ calib.P2.T
        b2 = p.require_2d("pseudo-labels")
        diff = mmdet3d_difficulty(b2, np.zeros(len(p)), np.zeros(len(p)))
        shape = entry.get("images", {}).get("CAM2", {})
        hw = (int(shape.get("height", 375)), int(shape.get("width", 1242)))
        npts = np.full(len(p), -1) if points is None else num_points_fov(points, cf.boxes_lidar, calib, hw)
        for i, name in enumerate(p.names):
            cid = int(categories[name])
            new.append({
                "bbox": [float(v) for v in b2[i]],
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
            })
    out = base + new
    for j, ins in enumerate(out):  # mmdet3d numbers the objects, DontCare -1
        ins["index"] = j
        ins["group_id"] = j
    for j, ins in enumerate(dont):
        ins["index"] = -1
        ins["group_id"] = len(out) + j
    return out + dont


#: mmdetection3d's ``attr_label`` order (``convert_utils.get_nuscenes_2d_boxes``; not the
#: devkit's); the last, "None", is for classes without attributes
MMDET3D_NUSCENES_ATTRIBUTES = (
    "cycle.with_rider", "cycle.without_rider", "pedestrian.moving", "pedestrian.standing",
    "pedestrian.sitting_lying_down", "vehicle.moving", "vehicle.parked", "vehicle.stopped", "None",
)


def lidar_to_cam_box(boxes: NDArray[np.float64], lidar2cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 7) fnp LiDAR boxes (gravity centre) -> (K, 7) camera boxes ``[x, y, z, l, h, w,
    yaw]`` at the gravity centre, ``lidar2cam`` (4, 4): the heading ``(cos t, sin t, 0)``
    maps to ``R (cos t, sin t, 0)``, and ``yaw = atan2(-d_z, d_x)`` of it (the camera box's
    heading is ``(cos yaw, 0, -sin yaw)``, as in KITTI's ``rotation_y``)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 7)
    t = np.asarray(lidar2cam, np.float64)
    c = b[:, :3] @ t[:3, :3].T + t[:3, 3]
    d = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], axis=1) @ t[:3, :3].T
    yaw = np.arctan2(-d[:, 2], d[:, 0])
    return np.concatenate([c, b[:, [3, 5, 4]], yaw[:, None]], axis=1)


def _cam_instances(
    entry: Mapping[str, Any], p: BoxSet, categories: Mapping[str, int], stats: ExportStats
) -> dict[str, list[dict[str, Any]]]:
    """camera -> the ``cam_instances`` rows of the pseudo-labels ``p`` (see the module docstring)."""
    out: dict[str, list[dict[str, Any]]] = {}
    if p.cameras is None:
        stats.notes.add("pseudo-labels without their cameras (an older fnp seek file): "
                        "no cam_instances added")
        return out
    images = entry.get("images") or {}
    names, b2 = p.names, p.require_2d("pseudo-labels")
    for i, cam in enumerate(p.cameras):
        img = images.get(cam) or {}
        if "lidar2cam" not in img or "cam2img" not in img:
            stats.notes.add(f"no lidar2cam / cam2img for {cam}: its pseudo-labels get no cam_instances")
            continue
        box = lidar_to_cam_box(p.boxes[i : i + 1], np.asarray(img["lidar2cam"]))[0]
        if box[2] <= 0:  # behind the camera: not a mono-3D target of it
            continue
        k = np.asarray(img["cam2img"], np.float64)[:3, :3]
        uvw = k @ box[:3]
        name = names[i]
        attr = DEFAULT_ATTRIBUTE.get(name, "") or "None"
        cid = int(categories[name])
        out.setdefault(cam, []).append({
            "bbox_label": cid,
            "bbox_label_3d": cid,
            "bbox": [float(v) for v in b2[i]],
            "bbox_3d_isvalid": True,
            "bbox_3d": [float(v) for v in box],
            "velocity": [0.0, 0.0],
            "center_2d": [float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])],
            "depth": float(uvw[2]),
            "attr_label": MMDET3D_NUSCENES_ATTRIBUTES.index(attr)
            if attr in MMDET3D_NUSCENES_ATTRIBUTES else len(MMDET3D_NUSCENES_ATTRIBUTES) - 1,
            "score": float(p.scores[i]),
        })
    return out


def nuscenes_instances(
    entry: Mapping[str, Any],
    pseudo: BoxSet | None,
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
        p = pseudo.of_classes(novel)
        stats.pseudo_added.update(p.names)
        npts = (np.full(len(p), -1) if points is None
                else _core.points_in_boxes(points, p.boxes.astype(np.float32)))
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
            })
        for cam, rows in _cam_instances(entry, p, categories, stats).items():
            cam_inst.setdefault(cam, []).extend(rows)
            stats.cam_instances_added += len(rows)
    return base, cam_inst


DEFAULT_CATEGORIES = {"kitti": KITTI_CLASSES, "nuscenes": NUSC_CLASSES}
