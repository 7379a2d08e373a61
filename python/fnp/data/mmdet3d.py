"""mmdetection3d info files -> fnp records (v1.x ``info_version 1.1`` and the 0.x layout).

Box conventions (``docs/pseudo-labels.md`` has the table):

* v1.x KITTI ``instances[].bbox_3d``: camera box ``[x, y, z, l, h, w, ry]``,
  rectified camera 0, **bottom** centre (the label's columns, reordered);
  DontCare rows have label -1 and the placeholder box.
* v1.x nuScenes ``instances[].bbox_3d``: ``[x, y, z, l, w, h, yaw]`` LIDAR_TOP,
  **gravity** centre: fnp's layout already.
* 0.x nuScenes ``gt_boxes``: the same as v1.x from mmdetection3d 1.0.0rc0 on; up to
  0.18.1 ``[x, y, z, w, l, h, -yaw - pi/2]`` (the old LiDAR box convention).
* 0.x KITTI ``annos``: OpenPCDet's columns (`fnp.data.openpcdet.annos_to_labels`).

Keys follow mmdetection3d's converters (``update_infos_to_v2.py``,
``nuscenes_converter.py``, ``kitti_converter.py``); where its docs and code
disagree (sweep keys) the code is followed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.data.kitti import KittiCalib, KittiInfo, make_labels
from fnp.data.nuscenes import (
    CAMERAS,
    NuScenesCamera,
    NuScenesSample,
    class_id,
    pose_matrix,
    resolve_data_path,
)
from fnp.data.openpcdet import annos_to_labels, field, inverse, kitti_calib_4x4, matrix, rigid_from_rt, text
from fnp.data.sweeps import Sweep
from fnp.io import check_name

__all__ = [
    "KITTI_CLASSES",
    "kitti_infos_v0",
    "kitti_infos_v1",
    "nuscenes_infos_v0",
    "nuscenes_infos_v1",
]

#: mmdetection3d's KITTI label ids (``KittiDataset.METAINFO``), used when an info
#: has no ``metainfo.categories`` (the demo info); -1 = DontCare.
KITTI_CLASSES = ("Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc")


def _id_to_name(meta: Mapping[str, Any], default: tuple[str, ...]) -> dict[int, str]:
    cats = meta.get("categories") or {}
    if cats:
        return {int(v): str(k) for k, v in cats.items() if int(v) >= 0}
    return dict(enumerate(default))


def kitti_infos_v1(info: Mapping[str, Any], path: Path) -> list[KittiInfo]:
    """mmdetection3d v1.x KITTI ``data_list`` -> `KittiInfo` (both ``sample_idx`` and the
    demo info's older ``sample_id``)."""
    names_of = _id_to_name(info.get("metainfo") or {}, KITTI_CLASSES)
    out = []
    for i, d in enumerate(info["data_list"]):
        sid = d.get("sample_idx", d.get("sample_id"))
        if sid is None:
            raise ValueError(f"{path}: entry {i} has neither 'sample_idx' nor 'sample_id'")
        images = field(d, "images", path, i)
        cam2 = field(images, "CAM2", path, i)
        lp = field(d, "lidar_points", path, i)
        calib = KittiCalib(
            matrix(field(cam2, "cam2img", path, i), (4, 4), "images.CAM2.cam2img", path, i)[:3],
            matrix(field(images, "R0_rect", path, i), (4, 4), "images.R0_rect", path, i)[:3, :3],
            matrix(field(lp, "Tr_velo_to_cam", path, i), (4, 4), "lidar_points.Tr_velo_to_cam", path, i)[:3],
        )
        inst = d.get("instances", [])
        names = []
        for j, ins in enumerate(inst):
            lab = int(ins.get("bbox_label_3d", ins.get("bbox_label", -1)))
            if lab >= 0 and lab not in names_of:
                raise ValueError(f"{path}: entry {i} instance {j}: label {lab} not in categories {names_of}")
            names.append(names_of[lab] if lab >= 0 else "DontCare")
        b3 = np.array([ins["bbox_3d"] for ins in inst], dtype=np.float64).reshape(-1, 7)
        kitti7 = b3[:, [4, 5, 3, 0, 1, 2, 6]]  # [x,y,z,l,h,w,ry] -> [h,w,l,x,y,z,ry]

        def col(key: str, default: float, inst: list[dict[str, Any]] = inst) -> NDArray[np.float64]:
            return np.array([ins.get(key, default) for ins in inst], dtype=np.float64)

        labels = make_labels(
            names,
            col("truncated", 0.0),
            col("occluded", 0.0),
            col("alpha", -10.0),
            np.array([ins.get("bbox", [0, 0, 0, 0]) for ins in inst], dtype=np.float64).reshape(-1, 4),
            kitti7,
            calib,
            difficulty=col("difficulty", -1).astype(np.int64),
        )
        h, w = cam2.get("height"), cam2.get("width")
        out.append(
            KittiInfo(
                frame_id=f"{int(sid):06d}",
                kitti_calib=calib,
                image_shape=None if h is None or w is None else (int(h), int(w)),
                labels=labels,
                lidar_path=text(lp, "lidar_path", path, i) if lp.get("lidar_path") is not None else None,
                num_points_in_gt=col("num_lidar_pts", -1).astype(np.int64),
                raw=d,
            )
        )
    return out


def kitti_infos_v0(entries: list[Any], path: Path) -> list[KittiInfo]:
    """mmdetection3d 0.x KITTI infos (``image.image_idx`` int, ``point_cloud.velodyne_path``,
    ``calib.P0..P3`` 4x4, OpenPCDet-style ``annos`` without ``gt_boxes_lidar``)."""
    out = []
    for i, e in enumerate(entries):
        image = field(e, "image", path, i)
        pc = field(e, "point_cloud", path, i)
        calib = kitti_calib_4x4(field(e, "calib", path, i), path, i)
        annos = e.get("annos")
        shape = image.get("image_shape")
        out.append(
            KittiInfo(
                frame_id=f"{int(field(image, 'image_idx', path, i)):06d}",
                kitti_calib=calib,
                image_shape=None if shape is None else (int(shape[0]), int(shape[1])),
                labels=None if annos is None else annos_to_labels(annos, calib, path, i),
                lidar_path=text(pc, "velodyne_path", path, i),
                num_points_in_gt=None
                if annos is None or "num_points_in_gt" not in annos
                else np.asarray(annos["num_points_in_gt"], dtype=np.int64),
                raw=e,
            )
        )
    return out


def _sweep_v1(
    s: Mapping[str, Any], key_l2e: NDArray[np.float64], key_e2g: NDArray[np.float64], t_key: float,
    root: Path, path: Path, index: int,
) -> Sweep:
    lp = field(s, "lidar_points", path, index)
    l2e, e2g = lp.get("lidar2ego"), s.get("ego2global")
    if l2e is not None and e2g is not None:
        s2l = inverse(key_e2g @ key_l2e) @ (
            matrix(e2g, (4, 4), "lidar_sweeps[].ego2global", path, index)
            @ matrix(l2e, (4, 4), "lidar_sweeps[].lidar_points.lidar2ego", path, index)
        )
    else:
        s2l = inverse(matrix(field(lp, "lidar2sensor", path, index), (4, 4), "lidar2sensor", path, index))
    return Sweep(
        resolve_data_path(root, text(lp, "lidar_path", path, index), "sweeps/LIDAR_TOP",
            f"entry {index}: sweeps: lidar_path"),
        s2l,
        t_key - float(field(s, "timestamp", path, index)),
    )


def nuscenes_infos_v1(info: Mapping[str, Any], path: Path, root: Path) -> list[NuScenesSample]:
    """mmdetection3d v1.x nuScenes ``data_list`` -> `NuScenesSample` records.

    Labels are mapped by name through ``metainfo.categories`` (an info with another
    class order is remapped, not rejected). Cameras use the info's ``lidar2cam``
    (ego motion included). Sweeps: `_sweep_v1`.
    """
    names_of = _id_to_name(info.get("metainfo") or {}, tuple())
    out = []
    for i, d in enumerate(info["data_list"]):
        lp = field(d, "lidar_points", path, i)
        l2e = matrix(field(lp, "lidar2ego", path, i), (4, 4), "lidar_points.lidar2ego", path, i)
        e2g = matrix(field(d, "ego2global", path, i), (4, 4), "ego2global", path, i)
        t_key = float(d.get("timestamp", 0.0))
        images = d.get("images") or {}
        cams = []
        for name in CAMERAS:
            im = images.get(name)
            if im is None:
                continue
            cams.append(
                NuScenesCamera(
                    name,
                    matrix(field(im, "cam2img", path, i), (3, 3), f"images.{name}.cam2img", path, i),
                    matrix(field(im, "lidar2cam", path, i), (4, 4), f"images.{name}.lidar2cam", path, i),
                    resolve_data_path(root, text(im, "img_path", path, i), f"samples/{name}",
                        f"entry {i}: {name} img_path"),
                )
            )
        inst = d.get("instances", [])
        labels = []
        for ins in inst:
            lab = int(ins.get("bbox_label_3d", -1))
            labels.append(class_id(names_of.get(lab, "")) if names_of else lab)
        m = len(inst)
        out.append(
            NuScenesSample(
                index=i,
                token=_token(d, i),
                lidar_path=resolve_data_path(root, text(lp, "lidar_path", path, i), "samples/LIDAR_TOP",
                    f"entry {i}: lidar_path"),
                timestamp=t_key,
                lidar2ego=l2e,
                ego2global=e2g,
                cameras=cams,
                boxes=np.array([ins["bbox_3d"] for ins in inst], dtype=np.float64).reshape(-1, 7),
                labels=np.array(labels, dtype=np.int64),
                velocity=np.array(
                    [ins.get("velocity", [np.nan, np.nan]) for ins in inst], dtype=np.float64
                ).reshape(m, 2),
                num_lidar_pts=np.array([ins.get("num_lidar_pts", -1) for ins in inst], dtype=np.int64),
                num_radar_pts=np.array([ins.get("num_radar_pts", -1) for ins in inst], dtype=np.int64),
                sweeps=[_sweep_v1(s, l2e, e2g, t_key, root, path, i) for s in d.get("lidar_sweeps") or []],
                cam_instances=_cam_instances(d, path, i),
                info_format="mmdet3d-v1-nuscenes",
            )
        )
    return out


def _cam_instances(d: Mapping[str, Any], path: Path, i: int) -> dict[str, list[dict[str, Any]]]:
    """A v1.x entry's ``cam_instances`` (camera name -> list of 2D instances; ``{}`` when it has
    none), checked for that shape: a damaged one is a ValueError naming the file, the entry and
    the camera, not an error of whatever reads it later. The instances' fields are checked
    where the seek reads them (`fnp.data.nuscenes`)."""
    ci = d.get("cam_instances")
    if ci is None or (isinstance(ci, (list, dict)) and not ci):
        return {}
    if not isinstance(ci, Mapping):
        raise ValueError(f"{path}: entry {i}: cam_instances must be a mapping camera -> list of "
                         f"instances, got {type(ci).__name__} {ci!r:.40}")
    for cam, rows in ci.items():
        if not isinstance(rows, list) or not all(isinstance(r, Mapping) for r in rows):
            raise ValueError(f"{path}: entry {i}: cam_instances[{cam!r}] must be a list of instance "
                             f"mappings, got {rows!r:.40}")
    return dict(ci)


def _token(d: Mapping[str, Any], i: int) -> str:
    """A v1.x entry's sample token ("" when it has none, which ``fnp seek`` refuses),
    checked to be a file name."""
    t = str(d.get("token", ""))
    return check_name(t, f"entry {i}: token") if t else t


def _wrap(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray((a + math.pi) % (2 * math.pi) - math.pi, dtype=np.float64)


def nuscenes_infos_v0(
    info: Mapping[str, Any], path: Path, root: Path, legacy_boxes: bool | None = None
) -> list[NuScenesSample]:
    """mmdetection3d 0.x nuScenes ``dict(infos, metadata)`` -> `NuScenesSample` records.

    Poses come from ``lidar2ego_*`` / ``ego2global_*`` (translation + w, x, y, z
    quaternion); a camera's ``lidar2cam = inv([R | T])`` of its ``sensor2lidar_*``
    (p_lidar = R p + T); a sweep's transform is ``[R | T]`` of its ``sensor2lidar_*``
    and its lag ``(t_key - t_sweep) * 1e-6`` (timestamps in microseconds).
    ``legacy_boxes``: see `fnp.data.infos.read_nuscenes_infos`.
    """
    entries = info["infos"]
    out = []
    for i, e in enumerate(entries):
        l2e = pose_matrix(field(e, "lidar2ego_translation", path, i), field(e, "lidar2ego_rotation", path, i))
        e2g = pose_matrix(
            field(e, "ego2global_translation", path, i), field(e, "ego2global_rotation", path, i)
        )
        t_key = float(field(e, "timestamp", path, i))
        cams = []
        for name in CAMERAS:
            c = (e.get("cams") or {}).get(name)
            if c is None:
                continue
            s2l = rigid_from_rt(
                field(c, "sensor2lidar_rotation", path, i), field(c, "sensor2lidar_translation", path, i)
            )
            cams.append(
                NuScenesCamera(
                    name,
                    matrix(field(c, "cam_intrinsic", path, i), (3, 3), f"cams.{name}.cam_intrinsic", path, i),
                    inverse(s2l),
                    resolve_data_path(root, text(c, "data_path", path, i), f"samples/{name}",
                        f"entry {i}: {name} data_path"),
                )
            )
        sweeps = [
            Sweep(
                resolve_data_path(root, text(s, "data_path", path, i), "sweeps/LIDAR_TOP",
                    f"entry {i}: sweeps: data_path"),
                rigid_from_rt(
                    field(s, "sensor2lidar_rotation", path, i), field(s, "sensor2lidar_translation", path, i)
                ),
                (t_key - float(field(s, "timestamp", path, i))) * 1e-6,
            )
            for s in e.get("sweeps") or []
        ]
        gt = np.asarray(e.get("gt_boxes", np.zeros((0, 7))), dtype=np.float64).reshape(-1, 7)
        legacy = ("num_features" not in e) if legacy_boxes is None else legacy_boxes
        if legacy:
            gt = np.concatenate([gt[:, :3], gt[:, [4, 3, 5]], _wrap(-gt[:, 6:7] - math.pi / 2)], axis=1)
        m = len(gt)
        names = [str(n) for n in e.get("gt_names", [])]
        if len(names) != m:
            raise ValueError(f"{path}: entry {i}: {len(names)} gt_names for {m} gt_boxes")
        vel = np.asarray(e.get("gt_velocity", np.full((m, 2), np.nan)), dtype=np.float64).reshape(m, 2)
        out.append(
            NuScenesSample(
                index=i,
                token=check_name(text(e, "token", path, i), f"entry {i}: token"),
                lidar_path=resolve_data_path(root, text(e, "lidar_path", path, i), "samples/LIDAR_TOP",
                    f"entry {i}: lidar_path"),
                timestamp=t_key * 1e-6,
                lidar2ego=l2e,
                ego2global=e2g,
                cameras=cams,
                boxes=gt,
                labels=np.array([class_id(n) for n in names], dtype=np.int64),
                velocity=vel,
                num_lidar_pts=np.asarray(e.get("num_lidar_pts", np.full(m, -1)), dtype=np.int64).reshape(m),
                num_radar_pts=np.asarray(e.get("num_radar_pts", np.full(m, -1)), dtype=np.int64).reshape(m),
                sweeps=sweeps,
                cam_instances={},
                info_format="mmdet3d-v0-nuscenes",
            )
        )
    return out
