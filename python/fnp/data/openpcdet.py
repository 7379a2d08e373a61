"""OpenPCDet info files -> fnp records (KITTI ``kitti_infos_*.pkl``, nuScenes
``nuscenes_infos_10sweeps_*.pkl``).

Layouts (OpenPCDet ``kitti_dataset.py`` ``get_infos`` and ``nuscenes_utils.py``
``fill_trainval_infos``):

* KITTI: a list of ``{point_cloud{num_features, lidar_idx}, image{image_idx,
  image_shape (H, W)}, calib{P2, R0_rect, Tr_velo_to_cam} (4x4), annos{name,
  truncated, occluded, alpha, bbox, dimensions (l, h, w), location (bottom
  centre, rectified camera), rotation_y, score, difficulty, index,
  gt_boxes_lidar (M, 7), num_points_in_gt}}``; DontCare rows come last and have
  no ``gt_boxes_lidar`` row.
* nuScenes: a list of ``{lidar_path (relative), cam_front_path, cam_intrinsic,
  token, sweeps[], ref_from_car (ego -> lidar), car_from_global (global -> ego),
  timestamp (s), cams{} (with ``--with_cam`` only), gt_boxes (K, 9) [x, y, z
  (centre), l, w, h, yaw, vx, vy] LIDAR_TOP, gt_names, num_lidar_pts,
  num_radar_pts, ...}``; a sweep is ``{lidar_path, transform_matrix (sweep ->
  keyframe LiDAR, None for the keyframe itself), time_lag (s)}``.

fnp's boxes are OpenPCDet's LiDAR boxes (gravity = geometric centre), so the GT
needs no conversion; the KITTI LiDAR boxes are recomputed from the camera
columns with `fnp.data.kitti.kitti_camera_to_boxes` (identical to
``gt_boxes_lidar`` to 1e-5 m on the shared infos, heading unwrapped as there).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.data.kitti import KittiCalib, KittiInfo, KittiLabels, make_labels
from fnp.data.nuscenes import (
    CAMERAS,
    NuScenesCamera,
    NuScenesSample,
    class_id,
    resolve_data_path,
)
from fnp.data.sweeps import Sweep
from fnp.io import check_name

__all__ = ["annos_to_labels", "field", "inverse", "kitti_infos", "matrix", "nuscenes_infos", "rigid_from_rt"]


def field(entry: Mapping[str, Any], key: str, path: Path, index: int) -> Any:
    """``entry[key]`` or a ValueError naming the file, entry and missing key."""
    try:
        return entry[key]
    except (KeyError, TypeError):
        have = sorted(entry)[:16] if isinstance(entry, Mapping) else type(entry).__name__
        raise ValueError(f"{path}: entry {index} has no {key!r} (has {have})") from None


def text(entry: Mapping[str, Any], key: str, path: Path, index: int) -> str:
    """``entry[key]`` as a non-empty string (a file path or a token), or a ValueError naming the
    file, entry and key: ``str()`` of a damaged value (``None``, a number, a list) would name a
    file or token that does not exist."""
    value = field(entry, key, path, index)
    if not isinstance(value, str) or not value:
        raise ValueError(f"{path}: entry {index}: {key!r} must be a non-empty string, got {value!r:.60}")
    return value


def matrix(value: Any, shape: tuple[int, int], what: str, path: Path, index: int) -> NDArray[np.float64]:
    """A float64 matrix of ``shape`` (or a ValueError naming file, entry and field)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape or not np.isfinite(a).all():
        raise ValueError(f"{path}: entry {index}: {what} must be a finite {shape} matrix, got {a.shape}")
    return a


def inverse(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """The inverse of a (4, 4) transform, float64."""
    return np.asarray(np.linalg.inv(a), dtype=np.float64)


def rigid_from_rt(rotation: Any, translation: Any) -> NDArray[np.float64]:
    """(4, 4) ``[R | T]`` from a (3, 3) rotation and a (3,) translation (p' = R p + T)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return T


def kitti_calib_4x4(calib: Mapping[str, Any], path: Path, index: int) -> KittiCalib:
    """`KittiCalib` from an info's 4x4-padded ``P2``, ``R0_rect``, ``Tr_velo_to_cam``."""
    return KittiCalib(
        matrix(field(calib, "P2", path, index), (4, 4), "calib.P2", path, index)[:3],
        matrix(field(calib, "R0_rect", path, index), (4, 4), "calib.R0_rect", path, index)[:3, :3],
        matrix(field(calib, "Tr_velo_to_cam", path, index), (4, 4), "calib.Tr_velo_to_cam", path, index)[:3],
    )


def annos_to_labels(annos: Mapping[str, Any], calib: KittiCalib, path: Path, index: int) -> KittiLabels:
    """`KittiLabels` from an OpenPCDet / mmdetection3d 0.x ``annos`` dict (N rows)."""
    names = [str(n) for n in field(annos, "name", path, index)]
    n = len(names)

    def col(key: str, width: int | None) -> NDArray[np.float64]:
        a = np.asarray(field(annos, key, path, index), dtype=np.float64)
        want = (n,) if width is None else (n, width)
        if a.size == 0 and n == 0:
            return a.reshape(want)
        if a.shape != want:
            raise ValueError(f"{path}: entry {index}: annos.{key} has shape {a.shape}, expected {want}")
        return a

    dims = col("dimensions", 3)  # l, h, w
    loc = col("location", 3)
    kitti7 = np.concatenate([dims[:, [1, 2, 0]], loc, col("rotation_y", None)[:, None]], axis=1)
    diff = annos.get("difficulty")
    return make_labels(
        names,
        col("truncated", None),
        col("occluded", None),
        col("alpha", None),
        col("bbox", 4),
        kitti7,
        calib,
        difficulty=None if diff is None else np.asarray(diff).reshape(n),
    )


def kitti_infos(entries: list[Any], path: Path) -> list[KittiInfo]:
    """OpenPCDet ``kitti_infos_*.pkl`` entries -> `KittiInfo` (test splits: labels None)."""
    out = []
    for i, e in enumerate(entries):
        pc = field(e, "point_cloud", path, i)
        image = field(e, "image", path, i)
        calib = kitti_calib_4x4(field(e, "calib", path, i), path, i)
        fid = check_name(str(field(pc, "lidar_idx", path, i)), f"entry {i}: point_cloud.lidar_idx")
        shape = image.get("image_shape")
        annos = e.get("annos")
        labels = None if annos is None else annos_to_labels(annos, calib, path, i)
        npts = (
            None
            if annos is None or "num_points_in_gt" not in annos
            else np.asarray(annos["num_points_in_gt"], dtype=np.int64)
        )
        out.append(
            KittiInfo(
                frame_id=fid,
                kitti_calib=calib,
                image_shape=None if shape is None else (int(shape[0]), int(shape[1])),
                labels=labels,
                lidar_path=f"velodyne/{fid}.bin",
                num_points_in_gt=npts,
                raw=e,
            )
        )
    return out


def _gt_arrays(boxes: Any, n_cols: int, path: Path, index: int) -> NDArray[np.float64]:
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, n_cols))
    if b.ndim != 2 or b.shape[1] < n_cols:
        raise ValueError(f"{path}: entry {index}: gt_boxes has shape {b.shape}, expected (K, >= {n_cols})")
    return b


def nuscenes_infos(entries: list[Any], path: Path, root: Path) -> list[NuScenesSample]:
    """OpenPCDet nuScenes info entries -> `NuScenesSample` records.

    ``cams`` (``--with_cam``) gives the camera rigs: ``lidar2cam = inv([R | T])`` of
    ``sensor2lidar_rotation / _translation`` (p_lidar = R p_cam + T, ego motion
    included as the converter computes it through the global frame). Without it
    the sample has no cameras. ``gt_names`` are OpenPCDet's mapped names (``ignore``
    -> label -1).
    """
    out = []
    for i, e in enumerate(entries):
        lidar2ego = inverse(matrix(field(e, "ref_from_car", path, i), (4, 4), "ref_from_car", path, i))
        ego2global = inverse(matrix(field(e, "car_from_global", path, i), (4, 4), "car_from_global", path, i))
        cams = []
        for name in CAMERAS:
            c = (e.get("cams") or {}).get(name)
            if c is None:
                continue
            s2l = rigid_from_rt(
                field(c, "sensor2lidar_rotation", path, i), field(c, "sensor2lidar_translation", path, i)
            )
            K = matrix(
                c.get("camera_intrinsics", c.get("cam_intrinsic")), (3, 3), f"cams.{name} intrinsics", path, i
            )
            cams.append(
                NuScenesCamera(
                    name,
                    K,
                    inverse(s2l),
                    resolve_data_path(root, text(c, "data_path", path, i), f"samples/{name}",
                        f"entry {i}: {name} data_path"),
                )
            )
        sweeps = []
        for s in e.get("sweeps") or []:
            tm = s.get("transform_matrix")
            sweeps.append(
                Sweep(
                    resolve_data_path(root, text(s, "lidar_path", path, i), "sweeps/LIDAR_TOP",
                        f"entry {i}: sweeps: lidar_path"),
                    np.eye(4) if tm is None else np.asarray(tm, dtype=np.float64),
                    float(s.get("time_lag", 0.0)),
                )
            )
        gt = _gt_arrays(e.get("gt_boxes", []), 7, path, i)
        names = [str(n) for n in e.get("gt_names", [])]
        m = len(gt)
        if len(names) != m:
            raise ValueError(f"{path}: entry {i}: {len(names)} gt_names for {m} gt_boxes")
        vel = gt[:, 7:9] if gt.shape[1] >= 9 else np.full((m, 2), np.nan)
        out.append(
            NuScenesSample(
                index=i,
                token=check_name(text(e, "token", path, i), f"entry {i}: token"),
                lidar_path=resolve_data_path(root, text(e, "lidar_path", path, i), "samples/LIDAR_TOP",
                    f"entry {i}: lidar_path"),
                timestamp=float(e.get("timestamp", 0.0)),
                lidar2ego=lidar2ego,
                ego2global=ego2global,
                cameras=cams,
                boxes=gt[:, :7].copy(),
                labels=np.array([class_id(n) for n in names], dtype=np.int64),
                velocity=np.asarray(vel, dtype=np.float64),
                num_lidar_pts=np.asarray(e.get("num_lidar_pts", np.full(m, -1)), dtype=np.int64).reshape(m),
                num_radar_pts=np.asarray(e.get("num_radar_pts", np.full(m, -1)), dtype=np.int64).reshape(m),
                sweeps=sweeps,
                cam_instances={},
                info_format="openpcdet-nuscenes",
            )
        )
    return out
