"""Write the info files of OpenPCDet and mmdetection3d from the datasets as users download them.

`fnp infos` (``fnp.commands.infos``) calls these. Each writer builds, from the raw dataset, the
entries that framework's ``create_data`` step writes, field by field, so that the framework (and
``fnp export``, ``fnp seek``) needs nothing else. The layouts are those of ``docs`` FORMATS §1-3
(sources: OpenPCDet ``pcdet/datasets/kitti/kitti_dataset.py`` ``get_infos`` and
``pcdet/datasets/nuscenes/nuscenes_utils.py`` ``fill_trainval_infos``; mmdetection3d v1.x
``tools/dataset_converters/kitti_converter.py``, ``kitti_data_utils.py``,
``nuscenes_converter.py`` and ``update_infos_to_v2.py``). The code here is fnp's own.

* `kitti_openpcdet_infos`: OpenPCDet ``kitti_infos_<split>.pkl`` (a list of dicts; ``calib`` P2 /
  R0_rect / Tr_velo_to_cam 4x4; ``annos`` with ``gt_boxes_lidar`` (M, 7) and ``num_points_in_gt``
  counted on the image_2 field-of-view points of ``velodyne/`` (or ``velodyne_reduced/``) inside
  each box; difficulty with
  the 2D height ``y2 - y1 + 1``).
* `kitti_mmdet3d_infos`: mmdetection3d v1.x ``dict(metainfo, data_list)`` (``sample_idx``,
  ``images.CAM0..CAM3`` + ``R0_rect``, ``lidar_points``, ``instances`` (camera box, bottom
  centre), ``cam_instances.CAM2``); ``num_lidar_pts`` counted on the points inside mmdetection3d's
  image frustum (depth 0.001 .. 100 m), difficulty with the 2D height ``y2 - y1`` (a level
  fails at ``h <= min``).
* `nuscenes_mmdet3d_infos`: mmdetection3d v1.x nuScenes infos from a devkit dataroot
  (`fnp.data.devkit.Dataroot`): every annotation kept (``bbox_3d_isvalid`` = lidar + radar
  points > 0), ``lidar_sweeps`` from the ``sample_data`` chain, ``images`` with ``lidar2cam``
  holding the ego motion, ``cam_instances`` as the converter's ``get_nuscenes_2d_boxes``.
* `nuscenes_openpcdet_infos`: OpenPCDet ``nuscenes_infos_<N>sweeps_<split>.pkl`` (annotations with
  lidar + radar points > 0; ``sweeps`` exactly ``N - 1``, padded as OpenPCDet pads; ``cams``
  as ``--with_cam`` writes them).

`save_infos` writes ``.pkl`` (pickled builtins and numpy arrays only) or ``.json`` (arrays as
lists). Errors name the file, the table or the field.
"""

from __future__ import annotations

import json
import math
import pickle
from collections.abc import Sequence
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.calib import read_kitti_calib
from fnp.classes import NUSC_CATEGORY_TO_CLASS
from fnp.data import kitti
from fnp.data.devkit import Dataroot, _rigid_inv, hull_box_in_image
from fnp.data.nuscenes import CAMERAS, CLASSES

__all__ = [
    "KITTI_MMDET3D_CLASSES",
    "kitti_frame_ids",
    "kitti_mmdet3d_infos",
    "kitti_openpcdet_infos",
    "nuscenes_mmdet3d_infos",
    "nuscenes_openpcdet_infos",
    "save_infos",
]

StrPath = str | PathLike[str]
F64 = NDArray[np.float64]

#: mmdetection3d's KITTI class ids (``update_kitti_infos`` METAINFO); other names get -1.
KITTI_MMDET3D_CLASSES = ("Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc")


# ---------------------------------------------------------------------------------------------
# KITTI


def kitti_frame_ids(root: StrPath, split: str | None = None,
                    frames: Sequence[str] | None = None) -> list[str]:
    """The frame ids to write: ``frames`` (six-digit ids or numbers), the ids of
    ``ImageSets/<split>.txt`` (`fnp.data.kitti.read_image_sets`), or every frame with a calib file."""
    if frames:
        out = []
        for f in frames:
            s = str(f).strip()
            if not s.isdigit():
                raise ValueError(f"--frames: expected frame ids (digits), got {f!r}")
            out.append(f"{int(s):06d}")
        return out
    if split is not None:
        return kitti.read_image_sets(root, split)
    return kitti.list_frames(root)


def _kitti_label_rows(path: Path) -> list[list[str]]:
    """The label file's rows (15 columns, or 16 with a score); errors name file and line."""
    if not path.is_file():
        raise FileNotFoundError(f"KITTI label file not found: {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise ValueError(f"{path}:{lineno}: expected 15 or 16 columns, got {len(parts)}")
        try:
            [float(v) for v in parts[1:]]
        except ValueError as e:
            raise ValueError(f"{path}:{lineno}: {e}") from None
        rows.append(parts)
    return rows


def _kitti_annos(rows: list[list[str]], path: Path, occluded_dtype: type,
                 float_dtype: type = np.float32) -> dict[str, Any]:
    """The label columns as OpenPCDet's ``Object3d`` / mmdetection3d's ``get_label_anno`` hold
    them (``float_dtype``: OpenPCDet's bbox / location are float32, mmdetection3d's float64);
    DontCare rows must come last (both frameworks take the first M rows as the 3D
    objects)."""
    names = [r[0] for r in rows]
    m = sum(n != "DontCare" for n in names)
    if any(n == "DontCare" for n in names[:m]):
        raise ValueError(f"{path}: DontCare rows must come last (OpenPCDet and mmdetection3d take the "
                         "first rows as the objects with a 3D box)")
    vals = np.array([[float(v) for v in r[1:15]] for r in rows], dtype=np.float64).reshape(-1, 14)
    score = np.array([float(r[15]) if len(r) == 16 else -1.0 for r in rows], dtype=np.float64)
    return {
        "name": np.array(names),
        "truncated": vals[:, 0].copy(),
        "occluded": vals[:, 1].astype(occluded_dtype),
        "alpha": vals[:, 2].copy(),
        "bbox": vals[:, 3:7].astype(float_dtype),
        "dimensions": vals[:, [9, 7, 8]].copy(),  # label h w l -> l h w
        "location": vals[:, 10:13].astype(float_dtype),
        "rotation_y": vals[:, 13].copy(),
        "score": score,
        "_m": m,
    }


def _calib_4x4(path: Path) -> dict[str, F64]:
    """Every matrix of a KITTI calib file, padded to 4 x 4, as float32 values (both frameworks
    parse the file as float32)."""
    if not path.is_file():
        raise FileNotFoundError(f"KITTI calib file not found: {path}")
    raw = read_kitti_calib(path)
    out: dict[str, F64] = {}
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        if key not in raw:
            raise ValueError(f"{path}: no {key} line")
        a = np.asarray(raw[key], dtype=np.float32).astype(np.float64)
        m = np.eye(4)
        r, c = a.shape
        m[:r, :c] = a
        out[key] = m
    return out


def _image_hw(root: Path, fid: str, image_hw: tuple[int, int] | None) -> tuple[int, int]:
    png = root / "image_2" / f"{fid}.png"
    if png.is_file():
        w, h = kitti.image_size(png)
        return h, w
    if image_hw is not None:
        return image_hw
    raise FileNotFoundError(f"KITTI image not found: {png} (its size is part of the info; give "
                            "--image-size W H for frames without images)")


def _lidar_boxes(annos: dict[str, Any], lidar_to_rect: F64) -> F64:
    """OpenPCDet ``gt_boxes_lidar`` of the first M rows: ``[x, y, z_centre, l, w, h, -(ry + pi/2)]``."""
    m = annos["_m"]
    loc = annos["location"][:m].astype(np.float64)
    dx, h, w = (annos["dimensions"][:m, i] for i in range(3))
    p = np.concatenate([loc, np.ones((m, 1))], axis=1) @ np.linalg.inv(lidar_to_rect).T
    return np.stack([p[:, 0], p[:, 1], p[:, 2] + h / 2, dx, w, h, -(np.pi / 2 + annos["rotation_y"][:m])],
                    axis=1).reshape(-1, 7)


def _count_in_boxes(points: NDArray[Any], boxes: F64, z_bottom: bool = False) -> NDArray[np.int32]:
    """Points (N, >= 3) inside each yaw box (M, 7) ``[x, y, z, l, w, h, yaw]`` (z the centre, or
    the bottom with ``z_bottom``), faces inclusive (the frameworks' ``in_hull`` /
    ``points_in_rbbox``)."""
    p = np.asarray(points[:, :3], dtype=np.float64)
    out = np.zeros(len(boxes), dtype=np.int32)
    for j, (x, y, z, dx, w, h, yaw) in enumerate(np.asarray(boxes, dtype=np.float64)):
        zc = z + h / 2 if z_bottom else z
        d = p - (x, y, zc)
        c, s = math.cos(yaw), math.sin(yaw)
        u = d[:, 0] * c + d[:, 1] * s
        v = -d[:, 0] * s + d[:, 1] * c
        inside = (np.abs(u) <= dx / 2) & (np.abs(v) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
        out[j] = int(np.count_nonzero(inside))
    return out


def _velodyne(root: Path, fid: str) -> NDArray[np.float32]:
    """The full scan ``velodyne/``, else the reduced one ``velodyne_reduced/`` (the scan cut to the
    image_2 field of view, OpenPCDet's reduced cloud): both frameworks count the points inside
    the image's field of view, which the reduced cloud holds, so the counts are the same."""
    tried = [root / d / f"{fid}.bin" for d in ("velodyne", "velodyne_reduced")]
    for path in tried:
        if path.is_file():
            return kitti.read_velodyne(path)
    raise FileNotFoundError(f"KITTI point cloud for frame {fid} not found; tried "
                            + ", ".join(map(str, tried)))


def _difficulty(bbox: NDArray[Any], truncated: F64, occluded: F64, plus_one: bool) -> NDArray[np.int32]:
    """OpenPCDet ``get_kitti_obj_level`` (``plus_one``: h = y2 - y1 + 1, ``h >= min``) or
    mmdetection3d ``add_difficulty_to_annos`` (h = y2 - y1, ``h > min``)."""
    b = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    if plus_one:
        return kitti.kitti_difficulty(b, truncated, occluded).astype(np.int32)
    h = b[:, 3] - b[:, 1]
    out = np.full(len(b), -1, dtype=np.int32)
    for lvl, (min_h, max_t, max_o) in reversed(list(enumerate(((40, 0.15, 0), (25, 0.3, 1), (25, 0.5, 2))))):
        out[(h > min_h) & (truncated <= max_t) & (occluded <= max_o)] = lvl
    return out


def kitti_openpcdet_infos(root: StrPath, frame_ids: Sequence[str],
                          image_hw: tuple[int, int] | None = None) -> list[dict[str, Any]]:
    """OpenPCDet's ``kitti_infos_<split>.pkl`` entries of ``frame_ids`` under the KITTI object
    folder ``root`` (or its parent holding ``training/``). Frames without a ``label_2`` file get
    no ``annos`` (OpenPCDet's test split)."""
    split = kitti.split_dir(root)
    out = []
    for fid in frame_ids:
        calib = _calib_4x4(split / "calib" / f"{fid}.txt")
        h, w = _image_hw(split, fid, image_hw)
        info: dict[str, Any] = {
            "point_cloud": {"num_features": 4, "lidar_idx": fid},
            "image": {"image_idx": fid, "image_shape": np.array([h, w], dtype=np.int32)},
            "calib": {"P2": calib["P2"], "R0_rect": calib["R0_rect"].astype(np.float32),
                      "Tr_velo_to_cam": calib["Tr_velo_to_cam"]},
        }
        label = split / "label_2" / f"{fid}.txt"
        if label.is_file():
            annos = _kitti_annos(_kitti_label_rows(label), label, np.float64)
            m, n = annos.pop("_m"), len(annos["name"])
            annos["difficulty"] = _difficulty(annos["bbox"], annos["truncated"], annos["occluded"], True)
            annos["index"] = np.array(list(range(m)) + [-1] * (n - m), dtype=np.int32)
            l2r = calib["R0_rect"] @ calib["Tr_velo_to_cam"]
            annos["_m"] = m
            boxes = _lidar_boxes(annos, l2r)
            del annos["_m"]
            annos["gt_boxes_lidar"] = boxes
            points = _velodyne(split, fid)
            kc = kitti.KittiCalib(calib["P2"][:3], calib["R0_rect"][:3, :3], calib["Tr_velo_to_cam"][:3])
            fov = points[kitti.fov_mask(points, kc, w, h)]
            counts = np.full(n, -1, dtype=np.int32)
            counts[:m] = _count_in_boxes(fov, boxes)
            annos["num_points_in_gt"] = counts
            info["annos"] = annos
        out.append(info)
    return out


def _mmdet3d_frustum_mask(points: NDArray[Any], calib: dict[str, F64], w: int, h: int) -> NDArray[np.bool_]:
    """mmdetection3d ``remove_outside_points``: the points inside the image_2 frustum (image
    ``[0, w] x [0, h]``, camera depth 0.001 .. 100 m)."""
    p = np.asarray(points[:, :3], dtype=np.float64)
    rect = p @ (calib["R0_rect"] @ calib["Tr_velo_to_cam"])[:3, :3].T + \
        (calib["R0_rect"] @ calib["Tr_velo_to_cam"])[:3, 3]
    P = calib["P2"][:3]
    K = P[:, :3]
    T = np.linalg.solve(K, P[:, 3])  # P2 = K [I | T] (KITTI's P2 has an upper-triangular K)
    q = rect + T
    img = q @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = img[:, 0] / img[:, 2], img[:, 1] / img[:, 2]
    return np.asarray((q[:, 2] >= 0.001) & (q[:, 2] <= 100) & (u >= 0) & (u <= w) & (v >= 0) & (v <= h),
                      dtype=np.bool_)


def kitti_mmdet3d_infos(root: StrPath, frame_ids: Sequence[str],
                        image_hw: tuple[int, int] | None = None) -> dict[str, Any]:
    """mmdetection3d v1.x KITTI infos (``create_data.py kitti`` then ``update_kitti_infos``) of
    ``frame_ids``: ``dict(metainfo, data_list)``."""
    split = kitti.split_dir(root)
    data_list = []
    ignored: set[str] = set()
    for fid in frame_ids:
        c = _calib_4x4(split / "calib" / f"{fid}.txt")
        h, w = _image_hw(split, fid, image_hw)
        r0, v2c = c["R0_rect"].astype(np.float32), c["Tr_velo_to_cam"].astype(np.float32)
        lidar2cam = (r0 @ v2c).astype(np.float64)  # the converter multiplies in float32
        images: dict[str, Any] = {}
        for i in range(4):
            images[f"CAM{i}"] = {"cam2img": c[f"P{i}"].tolist(),
                                 "lidar2img": (c[f"P{i}"] @ lidar2cam).tolist()}
        images["CAM2"] = {"img_path": f"{fid}.png", "height": np.int32(h), "width": np.int32(w),
                          "cam2img": c["P2"].tolist(),
                          "lidar2cam": lidar2cam.tolist(), "lidar2img": (c["P2"] @ lidar2cam).tolist()}
        images["R0_rect"] = c["R0_rect"].astype(np.float32).tolist()
        entry: dict[str, Any] = {
            "sample_idx": int(fid),
            "images": images,
            "lidar_points": {"num_pts_feats": 4, "lidar_path": f"{fid}.bin",
                             "Tr_velo_to_cam": c["Tr_velo_to_cam"].astype(np.float32).tolist(),
                             "Tr_imu_to_velo": c["Tr_imu_to_velo"].astype(np.float32).tolist()},
        }
        label = split / "label_2" / f"{fid}.txt"
        if label.is_file():
            rows = _kitti_label_rows(label)
            a = _kitti_annos(rows, label, np.int64, np.float64)
            m, n = a.pop("_m"), len(a["name"])
            score = np.array([float(r[15]) if len(r) == 16 else 0.0 for r in rows])
            diff = _difficulty(a["bbox"], a["truncated"], a["occluded"], False)
            # num_points_in_gt: the full scan cut to the image frustum, points in the bottom-centred boxes
            points = _velodyne(split, fid)
            pts = points[_mmdet3d_frustum_mask(points, c, w, h)]
            a["_m"] = m
            boxes = _lidar_boxes(a, c["R0_rect"] @ c["Tr_velo_to_cam"])
            counts = np.full(n, -1, dtype=np.int64)
            counts[:m] = _count_in_boxes(pts, boxes)
            instances = []
            P2 = c["P2"]
            for k in range(n):
                name = str(a["name"][k])
                label_id = KITTI_MMDET3D_CLASSES.index(name) if name in KITTI_MMDET3D_CLASSES else -1
                if label_id < 0:
                    ignored.add(name)
                loc = a["location"][k].astype(np.float64)
                dims = a["dimensions"][k]
                centre = loc + dims * np.array([0.0, -0.5, 0.0])
                proj = P2[:3] @ np.append(centre, 1.0)
                instances.append({
                    "bbox": a["bbox"][k].tolist(),
                    "bbox_label": label_id,
                    "bbox_3d": [*a["location"][k].tolist(), *dims.tolist(), float(a["rotation_y"][k])],
                    "bbox_label_3d": label_id,
                    "depth": float(proj[2]),
                    "center_2d": [float(proj[0] / proj[2]), float(proj[1] / proj[2])],
                    "num_lidar_pts": int(counts[k]),
                    "difficulty": int(diff[k]),
                    "truncated": float(a["truncated"][k]),
                    "occluded": int(a["occluded"][k]),
                    "alpha": float(a["alpha"][k]),
                    "score": float(score[k]),
                    "index": k if k < m else -1,
                    "group_id": k,
                })
            entry["instances"] = instances
            entry["cam_instances"] = {"CAM2": _kitti_cam_instances(a, P2, w, h)}
        data_list.append(entry)
    cats = {name: i for i, name in enumerate(KITTI_MMDET3D_CLASSES)}
    for name in sorted(ignored):
        cats[name] = -1
    meta = {"categories": cats, "dataset": "kitti", "info_version": "1.1"}
    return {"metainfo": meta, "data_list": data_list}


def _kitti_cam_instances(a: dict[str, Any], P2: F64, w: int, h: int) -> list[dict[str, Any]]:
    """mmdetection3d ``get_kitti_style_2d_boxes`` (occluded 0..3, mono3d): per object with a box
    the 8 corners (gravity centre, camera frame) in front of the camera projected with P2, the
    convex hull cut by the image; ``bbox_3d`` the bottom-centred camera box; depth > 0 only."""
    out = []
    for k in range(len(a["name"])):
        if int(a["occluded"][k]) not in (0, 1, 2, 3):
            continue
        name = str(a["name"][k])
        if name not in KITTI_MMDET3D_CLASSES:
            continue  # generate_record drops names outside the categories
        loc = a["location"][k].astype(np.float32).astype(np.float64)
        dx, hh, ww = (float(v) for v in a["dimensions"][k])
        ry = float(a["rotation_y"][k])
        centre = loc + np.array([0.0, -hh / 2, 0.0])
        # corners of a camera box: l along x, h along y, w along z, rotated about y by ry
        xs = np.array([1, 1, 1, 1, -1, -1, -1, -1]) * dx / 2
        ys = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * hh / 2
        zs = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * ww / 2
        cr, sr = math.cos(ry), math.sin(ry)
        corners = np.stack([cr * xs + sr * zs, ys, -sr * xs + cr * zs], axis=1) + centre
        front = corners[corners[:, 2] > 0]
        if len(front) == 0:
            continue
        hom = np.concatenate([front, np.ones((len(front), 1))], axis=1) @ P2[:3].T
        uv = hom[:, :2] / hom[:, 2:3]
        bb = hull_box_in_image(uv, w, h)
        if bb is None:
            continue
        proj = P2[:3] @ np.append(centre, 1.0)
        depth = float(proj[2])
        if depth <= 0:
            continue
        label_id = KITTI_MMDET3D_CLASSES.index(name)
        out.append({
            "bbox": list(bb),
            "bbox_label": label_id,
            "bbox_3d": [*loc.tolist(), dx, hh, ww, ry],
            "bbox_label_3d": label_id,
            "bbox_3d_isvalid": True,
            "velocity": -1,
            "center_2d": [float(proj[0] / depth), float(proj[1] / depth)],
            "depth": depth,
        })
    return out


# ---------------------------------------------------------------------------------------------
# nuScenes (devkit dataroot)


def _lidar_keyframe(root: Dataroot, token: str) -> dict[str, Any]:
    sd = root._keyframe(token, "LIDAR_TOP")
    if sd is None:
        raise ValueError(f"{root._path('sample_data')}: sample {token!r} has no LIDAR_TOP keyframe record")
    return sd


def _check_lidar_file(root: Dataroot, sd: dict[str, Any]) -> None:
    # both converters check the keyframe point cloud exists (mmdet3d check_file_exist,
    # OpenPCDet get_available_scenes); the sweeps are not checked
    path = root.root / str(sd["filename"])
    if not path.is_file():
        raise FileNotFoundError(f"nuScenes point cloud not found: {path} (sample_data {sd['token']!r})")


def _sweep_chain(root: Dataroot, sd: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Up to ``n`` LIDAR_TOP sample_data records before ``sd`` (the ``prev`` chain)."""
    out: list[dict[str, Any]] = []
    while len(out) < n and sd["prev"] != "":
        sd = root._ref("sample_data", sd, "prev", "sample_data")
        out.append(sd)
    return out


def _raw_name(root: Dataroot, ann: dict[str, Any]) -> str:
    inst = root._ref("sample_annotation", ann, "instance_token", "instance")
    return str(root._ref("instance", inst, "category_token", "category")["name"])


def nuscenes_mmdet3d_infos(root: StrPath | Dataroot, version: str | None = None,
                           scenes: Sequence[str] | None = None, split: str | None = None,
                           sweeps: int = 10) -> dict[str, Any]:
    """mmdetection3d v1.x nuScenes infos (``create_data.py nuscenes`` then
    ``update_nuscenes_infos``) of the selected scenes of a devkit dataroot, keyframes scene by
    scene in time order: ``dict(metainfo, data_list)``. ``sweeps``: the converter's
    ``max_sweeps`` (10)."""
    dr = root if isinstance(root, Dataroot) else Dataroot(root, version)
    data_list = []
    ignored: set[str] = set()
    for idx, token in enumerate(dr.sample_tokens(scenes, split)):
        smp = dr.sample(token, max_sweeps=0)
        lidar_sd = _lidar_keyframe(dr, token)
        _check_lidar_file(dr, lidar_sd)
        l2e, e2g = dr._sensor_pose(lidar_sd)
        l2g = e2g @ l2e
        g2l = _rigid_inv(l2g)
        lidar_sweeps = []
        for sd in _sweep_chain(dr, lidar_sd, sweeps):
            s2e, s_e2g = dr._sensor_pose(sd)
            lidar_sweeps.append({
                "timestamp": 1e-6 * dr._int("sample_data", sd, "timestamp"),
                "ego2global": s_e2g.tolist(),
                "lidar_points": {
                    "lidar_path": str(sd["filename"]),
                    "lidar2ego": s2e.tolist(),
                    # the converter's inverse of (sweep -> keyframe LiDAR); it rounds to float32,
                    # written here in full precision (as lidar2cam below)
                    "lidar2sensor": _rigid_inv(g2l @ s_e2g @ s2e).tolist(),
                },
                "sample_data_token": str(sd["token"]),
            })
        images = {}
        for cam in smp.cameras:
            sd = dr._keyframe(token, cam.name) or {}
            c2e, _ = dr._sensor_pose(sd)
            images[cam.name] = {
                "img_path": Path(str(sd["filename"])).name,
                "cam2img": cam.K.tolist(),
                "cam2ego": c2e.tolist(),
                "sample_data_token": str(sd["token"]),
                "timestamp": 1e-6 * dr._int("sample_data", sd, "timestamp"),
                # the converter rounds lidar2cam to float32; written here in full precision, so that
                # reading these infos gives the dataroot's cameras exactly (the seeker's discrete
                # choices can flip on a 1e-7 change of a camera)
                "lidar2cam": cam.lidar2cam.tolist(),
            }
        instances = []
        R = (l2e[:3, :3].T @ e2g[:3, :3].T)
        for j, ann in enumerate(dr._anns.get(token, [])):
            label = int(smp.labels[j])
            if label < 0:
                ignored.add(_raw_name(dr, ann))
            v = dr._velocity(ann)
            v = np.array([v[0], v[1], 0.0]) @ R.T  # the converter drops vz before rotating
            instances.append({
                "bbox_label": label,
                "bbox_3d": smp.boxes[j].tolist(),
                "bbox_3d_isvalid": bool(smp.num_lidar_pts[j] + smp.num_radar_pts[j] > 0),
                "bbox_label_3d": label,
                "num_lidar_pts": int(smp.num_lidar_pts[j]),
                "num_radar_pts": int(smp.num_radar_pts[j]),
                "velocity": [float(v[0]), float(v[1])],
            })
        cam_instances = {cam: [{k: e[k] for k in e if k != "instance"} for e in entries]
                         for cam, entries in smp.cam_instances.items()}
        entry: dict[str, Any] = {
            "sample_idx": idx,
            "token": token,
            "timestamp": smp.timestamp,
            "ego2global": e2g.tolist(),
            "images": images,
            "lidar_points": {"num_pts_feats": 5, "lidar_path": Path(str(lidar_sd["filename"])).name,
                             "lidar2ego": l2e.tolist()},
        }
        if lidar_sweeps:
            entry["lidar_sweeps"] = lidar_sweeps
        entry["instances"] = instances
        entry["cam_instances"] = cam_instances
        data_list.append(entry)
    cats = {name: i for i, name in enumerate(CLASSES)}
    for name in sorted(ignored):
        cats[name] = -1
    meta = {"categories": cats, "dataset": "nuscenes", "version": dr.version, "info_version": "1.1"}
    return {"metainfo": meta, "data_list": data_list}


def _quat_yaw(R: F64) -> float:
    """The devkit's ``quaternion_yaw``: the heading of the rotated x axis."""
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


def nuscenes_openpcdet_infos(root: StrPath | Dataroot, version: str | None = None,
                             scenes: Sequence[str] | None = None, split: str | None = None,
                             sweeps: int = 10, with_cam: bool = True) -> list[dict[str, Any]]:
    """OpenPCDet ``nuscenes_infos_<sweeps>sweeps_<split>.pkl`` entries (``fill_trainval_infos``;
    ``with_cam``: the ``cams`` of ``--with_cam``, which fnp needs for its cameras)."""
    if sweeps < 1:
        raise ValueError(f"sweeps: OpenPCDet's max_sweeps must be >= 1, got {sweeps}")
    dr = root if isinstance(root, Dataroot) else Dataroot(root, version)
    out: list[dict[str, Any]] = []
    for token in dr.sample_tokens(scenes, split):
        lidar_sd = _lidar_keyframe(dr, token)
        _check_lidar_file(dr, lidar_sd)
        l2e, e2g = dr._sensor_pose(lidar_sd)
        ref_from_car, car_from_global = _rigid_inv(l2e), _rigid_inv(e2g)
        ref_time = 1e-6 * dr._int("sample_data", lidar_sd, "timestamp")
        front = dr._keyframe(token, "CAM_FRONT")
        if front is None:
            raise ValueError(f"{dr._path('sample_data')}: sample {token!r} has no CAM_FRONT keyframe record")
        front_cs = dr._ref("sample_data", front, "calibrated_sensor_token", "calibrated_sensor")
        info: dict[str, Any] = {
            "lidar_path": str(lidar_sd["filename"]),
            "cam_front_path": str(front["filename"]),
            "cam_intrinsic": np.asarray(front_cs["camera_intrinsic"], dtype=np.float64),
            "token": token,
            "sweeps": [],
            "ref_from_car": ref_from_car,
            "car_from_global": car_from_global,
            "timestamp": ref_time,
        }
        if with_cam:
            cams = {}
            for cam in CAMERAS:
                sd = dr._keyframe(token, cam)
                if sd is None:
                    raise ValueError(f"{dr._path('sample_data')}: sample {token!r} has no {cam} "
                                     "keyframe record")
                cs = dr._ref("sample_data", sd, "calibrated_sensor_token", "calibrated_sensor")
                ep = dr._ref("sample_data", sd, "ego_pose_token", "ego_pose")
                c2e, c_e2g = dr._sensor_pose(sd)
                c2l = _rigid_inv(e2g @ l2e) @ c_e2g @ c2e
                cams[cam] = {
                    "data_path": str(sd["filename"]),
                    "type": cam,
                    "sample_data_token": str(sd["token"]),
                    "sensor2ego_translation": list(cs["translation"]),
                    "sensor2ego_rotation": list(cs["rotation"]),
                    "ego2global_translation": list(ep["translation"]),
                    "ego2global_rotation": list(ep["rotation"]),
                    "timestamp": dr._int("sample_data", sd, "timestamp"),
                    "sensor2lidar_rotation": c2l[:3, :3],
                    "sensor2lidar_translation": c2l[:3, 3],
                    "camera_intrinsics": np.asarray(cs["camera_intrinsic"], dtype=np.float64),
                }
            info["cams"] = cams
        chain = _sweep_chain(dr, lidar_sd, sweeps - 1)
        sw: list[dict[str, Any]] = []
        for sd in chain:
            s2e, s_e2g = dr._sensor_pose(sd)
            sw.append({
                "lidar_path": str(sd["filename"]),
                "sample_data_token": str(sd["token"]),
                "transform_matrix": ref_from_car @ car_from_global @ s_e2g @ s2e,
                "global_from_car": s_e2g,
                "car_from_current": s2e,
                "time_lag": ref_time - 1e-6 * dr._int("sample_data", sd, "timestamp"),
            })
        if not sw:
            sw.append({"lidar_path": str(lidar_sd["filename"]), "sample_data_token": str(lidar_sd["token"]),
                       "transform_matrix": None, "time_lag": 0})
        while len(sw) < sweeps - 1:
            sw.append(sw[-1])  # OpenPCDet repeats the last sweep of a short chain
        info["sweeps"] = sw[: sweeps - 1]
        anns = dr._anns.get(token, [])
        g2l = _rigid_inv(e2g @ l2e)
        rows, vels, names, tokens, n_l, n_r = [], [], [], [], [], []
        for ann in anns:
            T = g2l @ dr._pose_of("sample_annotation", ann)
            w, length, h = dr._vec("sample_annotation", ann, "size", 3)
            v = g2l[:3, :3] @ dr._velocity(ann)
            rows.append([*T[:3, 3], length, w, h, _quat_yaw(T[:3, :3]), v[0], v[1]])
            vels.append(v)
            names.append(NUSC_CATEGORY_TO_CLASS.get(_raw_name(dr, ann), "ignore"))
            tokens.append(str(ann["token"]))
            n_l.append(dr._int("sample_annotation", ann, "num_lidar_pts"))
            n_r.append(dr._int("sample_annotation", ann, "num_radar_pts"))
        nl, nr = np.array(n_l, dtype=np.int64), np.array(n_r, dtype=np.int64)
        mask = nl + nr > 0
        info["gt_boxes"] = np.array(rows, dtype=np.float64).reshape(-1, 9)[mask]
        info["gt_boxes_velocity"] = np.array(vels, dtype=np.float64).reshape(-1, 3)[mask]
        info["gt_names"] = np.array(names)[mask]
        info["gt_boxes_token"] = np.array(tokens)[mask]
        info["num_lidar_pts"] = nl[mask]
        info["num_radar_pts"] = nr[mask]
        out.append(info)
    return out


# ---------------------------------------------------------------------------------------------
# files


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def save_infos(obj: Any, path: StrPath) -> Path:
    """Write infos to ``path``: ``.pkl`` (pickle of builtins and numpy arrays, as the
    frameworks write it) or ``.json`` (arrays as lists, NaN as ``NaN``), atomically."""
    from fnp.io import atomic_write_bytes

    p = Path(path)
    if p.suffix == ".pkl":
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    elif p.suffix == ".json":
        data = json.dumps(_jsonable(obj)).encode()
    else:
        raise ValueError(f"--out {p}: expected a .pkl or .json file name")
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(p, data)
    return p
