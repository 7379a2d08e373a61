"""OpenPCDet infos (KITTI, nuScenes) carrying fnp's pseudo-labels, and their GT databases.

`merge_annos` rewrites one info entry's ``annos`` (layout of OpenPCDet
``kitti_dataset.py`` ``get_infos``): rows of the base classes stay exactly as they
were; rows of the ``novel`` classes are replaced by the pseudo-labels; DontCare
rows stay last. Every per-object field is rebuilt consistently, in the dtype the
input has:

==================  ===========================================================
field               pseudo-label rows
==================  ===========================================================
name                the class
truncated/occluded  0 (unknown)
alpha               ``-atan2(-y, x) + ry`` (OpenPCDet's prediction formula)
bbox                the 2D box the pseudo-label was sought from
dimensions          ``l, h, w``
location            bottom centre, rectified camera 0
rotation_y          ``-heading - pi/2`` wrapped to [-pi, pi)
score               fnp's ranking score (GT rows keep -1)
difficulty          ``get_kitti_obj_level`` (2D height + 1, truncation, occlusion)
index               0..M-1 for every non-DontCare row, -1 after
gt_boxes_lidar      (M, 7) recomputed from the camera columns (as OpenPCDet does)
num_points_in_gt    image-FOV points inside the box (as OpenPCDet counts)
==================  ===========================================================

`write_gt_database` writes OpenPCDet's ``create_groundtruth_database`` layout:
``gt_database/<lidar_idx>_<name>_<i>.bin`` with the full-scan points inside each
box (float32 x, y, z, r; xyz relative to the box centre) and the db-infos pickle
``{class: [{name, path, image_idx, gt_idx, box3d_lidar, num_points_in_gt,
difficulty, bbox, score}]}``; ``path`` is relative to the info file's folder,
which OpenPCDet takes as the data root.
"""

from __future__ import annotations

import glob
import os
import pickle
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp import _core
from fnp.boxset import BoxSet
from fnp.data.kitti import KittiCalib, fov_mask, kitti_difficulty
from fnp.export.kitti import camera_fields
from fnp.export.stats import ExportStats
from fnp.io import atomic_write_bytes, check_name

__all__ = [
    "ExportStats",
    "merge_annos",
    "merge_nuscenes_entry",
    "num_points_fov",
    "write_gt_database",
    "write_nuscenes_gt_database",
]

#: per-object annos fields of OpenPCDet's KITTI infos (N rows) besides gt_boxes_lidar (M rows)
ROW_FIELDS = ("name", "truncated", "occluded", "alpha", "bbox", "dimensions", "location",
              "rotation_y", "score", "difficulty", "index", "num_points_in_gt")


def remove_stale_dirs(target: Path) -> list[Path]:
    """Remove the ``<target>.fnp-tmp-<pid>`` / ``.fnp-old-<pid>`` folders of exports
    whose process is gone (a kill -9 during the GT-database phase leaves them, and no
    later run would otherwise remove them). Returns the folders removed."""
    from fnp.io import _pid_alive

    gone: list[Path] = []
    if not target.parent.is_dir():
        return gone
    for kind in ("tmp", "old"):
        for d in target.parent.glob(f"{glob.escape(target.name)}.fnp-{kind}-*"):
            pid = d.name.rsplit("-", 1)[1]
            if d.is_dir() and pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)
                gone.append(d)
    return gone


def fresh_tmp_dir(target: Path) -> Path:
    """An empty ``<target>.fnp-tmp-<pid>`` folder, after `remove_stale_dirs`."""
    remove_stale_dirs(target)
    tmp = target.with_name(f"{target.name}.fnp-tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def swap_in_dir(tmp: Path, target: Path) -> None:
    """Put the finished folder ``tmp`` at ``target``, replacing an old one: renames, so a
    reader sees the old folder or the new one, and the old one is removed only after."""
    if target.exists():
        old = target.with_name(f"{target.name}.fnp-old-{os.getpid()}")
        target.rename(old)
        tmp.rename(target)
        shutil.rmtree(old)
    else:
        tmp.rename(target)


def _write_db_file(path: Path, data: bytes, db_dir: Path) -> None:
    """One object's points into the temporary database folder. A failed ``write`` (a full
    disk) raises an OSError without a file name: it gets the file and the database it was
    for, so the CLI's one line says where the disk filled up."""
    try:
        path.write_bytes(data)
    except OSError as e:
        if e.filename is not None or e.errno is None:
            raise
        why = f"{e.strerror or os.strerror(e.errno)} (writing the GT database {db_dir}; the old one is kept)"
        raise type(e)(e.errno, why, str(path)) from None


def num_points_fov(points: NDArray[np.float32], boxes: NDArray[np.float64], calib: KittiCalib,
                   image_shape: tuple[int, int]) -> NDArray[np.int32]:
    """(M,) int32 points of the image_2 field of view inside each box: OpenPCDet's
    ``num_points_in_gt`` (``get_fov_flag`` then points in the box)."""
    if len(boxes) == 0:
        return np.zeros(0, np.int32)
    h, w = image_shape
    fov = points[fov_mask(points, calib, w, h)]
    return _core.points_in_boxes(fov, np.asarray(boxes, np.float32)).astype(np.int32)


def _col(annos: Mapping[str, Any], key: str, n: int) -> NDArray[Any]:
    a = np.asarray(annos[key])
    if len(a) != n:
        raise ValueError(f"annos.{key} has {len(a)} rows, expected {n} (one per annos.name)")
    return a


def merge_annos(
    annos: Mapping[str, Any],
    pseudo: BoxSet | None,
    novel: set[str],
    calib: KittiCalib,
    image_shape: tuple[int, int],
    points: NDArray[np.float32] | None,
    stats: ExportStats,
) -> dict[str, Any]:
    """A new ``annos`` dict: base GT rows unchanged, novel GT rows replaced by ``pseudo``
    (only its ``novel`` classes), DontCare last. ``points`` (the frame's full scan) is
    needed for ``num_points_in_gt`` of the pseudo rows; None writes -1 there."""
    names = [str(n) for n in annos["name"]]
    n = len(names)
    m = len(np.asarray(annos.get("gt_boxes_lidar", np.zeros((0, 7)))).reshape(-1, 7))
    if any(nm == "DontCare" for nm in names[:m]) or any(nm != "DontCare" for nm in names[m:]):
        raise ValueError("annos: DontCare rows must come last (after the gt_boxes_lidar rows)")
    base = [i for i in range(m) if names[i] not in novel]
    dont = list(range(m, n))
    stats.base_kept += len(base)
    stats.novel_gt_removed += m - len(base)
    p = pseudo.of_classes(novel) if pseudo is not None else None
    if pseudo is not None:
        stats.pseudo_other.update(nm for nm in pseudo.names if nm not in novel)
    k = 0 if p is None else len(p)
    if p is not None:
        stats.pseudo_added.update(p.names)
        cf = camera_fields(p.boxes, calib)
        k7 = cf.kitti7
        b2 = p.require_2d("pseudo-labels")
        fresh = {
            "name": np.array(p.names),
            "truncated": np.zeros(k),
            "occluded": np.zeros(k),
            "alpha": cf.alpha,
            "bbox": b2,
            "dimensions": k7[:, [2, 0, 1]],  # l, h, w
            "location": k7[:, 3:6],
            "rotation_y": k7[:, 6],
            "score": p.scores,
            "difficulty": kitti_difficulty(b2, np.zeros(k), np.zeros(k)),
            "num_points_in_gt": (
                np.full(k, -1)
                if points is None
                else num_points_fov(points, cf.boxes_lidar, calib, image_shape)
            ),
        }
    out: dict[str, Any] = {}
    for key in ROW_FIELDS:
        if key not in annos:
            continue
        orig = _col(annos, key, n)
        if key == "index":
            out[key] = np.concatenate([np.arange(len(base) + k), np.full(len(dont), -1)]).astype(orig.dtype)
            continue
        if key == "name":
            out[key] = np.array(
                [names[i] for i in base] + ([] if p is None else p.names) + [names[i] for i in dont]
            )
            continue
        parts = [orig[base]]
        if p is not None:
            parts.append(np.asarray(fresh[key]).astype(orig.dtype).reshape((k, *orig.shape[1:])))
        parts.append(orig[dont])
        out[key] = np.concatenate(parts, axis=0).astype(orig.dtype)
    gt = np.asarray(annos.get("gt_boxes_lidar", np.zeros((0, 7))))
    gt_parts = [gt.reshape(-1, 7)[base]]
    if p is not None:
        gt_parts.append(cf.boxes_lidar.astype(gt.dtype if gt.size else np.float64))
    out["gt_boxes_lidar"] = np.concatenate(gt_parts, axis=0).astype(gt.dtype if gt.size else np.float64)
    for key, v in annos.items():  # other per-frame or per-row keys (e.g. group_ids of mmdet3d 0.x)
        if key in out:
            continue
        a = np.asarray(v)
        if a.ndim >= 1 and len(a) == n:
            fill = np.full((k, *a.shape[1:]), -1, dtype=a.dtype) if k else a[:0]
            out[key] = np.concatenate([a[base], fill, a[dont]], axis=0)
        else:
            out[key] = v
    if "group_ids" in out:  # mmdet3d 0.x: one group per object
        out["group_ids"] = np.arange(len(out["name"]), dtype=np.asarray(annos["group_ids"]).dtype)
    return out


def write_gt_database(
    entries: list[dict[str, Any]],
    points_of: Callable[[str], NDArray[np.float32]],
    db_dir: Path,
    dbinfos_path: Path,
    root: Path,
    stats: ExportStats,
) -> None:
    """OpenPCDet's GT database of ``entries`` (info entries with merged annos).

    Writes into a fresh ``<db_dir>.fnp-tmp-<pid>`` folder and moves it into place at
    the end, so an interrupted export never leaves a half database under ``db_dir``.
    ``root``: the folder ``path`` is relative to (OpenPCDet's data root).
    """
    tmp = fresh_tmp_dir(db_dir)
    db: dict[str, list[dict[str, Any]]] = {}
    try:
        for e in entries:
            a = e["annos"]
            boxes = np.asarray(a["gt_boxes_lidar"], dtype=np.float64).reshape(-1, 7)
            if not len(boxes):
                continue
            lidar_idx = check_name(str(e["point_cloud"]["lidar_idx"]), "point_cloud.lidar_idx")
            pts = points_of(lidar_idx)
            offsets, idx = _core.points_in_boxes_indices(pts, boxes.astype(np.float32))
            for i in range(len(boxes)):
                name = check_name(str(a["name"][i]), f"frame {lidar_idx}: annos.name[{i}]")
                inside = pts[idx[offsets[i] : offsets[i + 1]]].astype(np.float32, copy=True)
                inside[:, :3] -= boxes[i, :3].astype(np.float32)
                fname = f"{lidar_idx}_{name}_{i}.bin"
                _write_db_file(tmp / fname, inside.tobytes(), db_dir)
                db.setdefault(name, []).append({
                    "name": name,
                    "path": os.path.relpath(db_dir / fname, root),
                    "image_idx": str(e["image"]["image_idx"]),
                    "gt_idx": i,
                    "box3d_lidar": boxes[i].copy(),
                    "num_points_in_gt": int(len(inside)),
                    "difficulty": int(a["difficulty"][i]),
                    "bbox": np.asarray(a["bbox"][i]).copy(),
                    "score": float(a["score"][i]),
                })
                stats.db_objects += 1
        swap_in_dir(tmp, db_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_bytes(dbinfos_path, pickle.dumps(db))


# ---------------------------------------------------------------------------------------------
# nuScenes (OpenPCDet nuscenes_infos_10sweeps_*.pkl)

#: per-object keys of OpenPCDet's nuScenes infos (``fill_trainval_infos``)
NUSC_ROW_FIELDS = (
    "gt_boxes",
    "gt_boxes_velocity",
    "gt_names",
    "gt_boxes_token",
    "num_lidar_pts",
    "num_radar_pts",
)


def merge_nuscenes_entry(
    entry: Mapping[str, Any],
    pseudo: BoxSet | None,
    novel: set[str],
    points: NDArray[np.float32] | None,
    stats: ExportStats,
) -> dict[str, Any]:
    """A copy of one OpenPCDet nuScenes info entry: GT rows of the base classes unchanged,
    those of ``novel`` replaced by the pseudo-labels. Pseudo rows: ``gt_boxes`` (K, 9) =
    fnp's box (centre, l, w, h, yaw; LIDAR_TOP) + velocity 0, ``gt_boxes_velocity`` 0,
    ``gt_boxes_token`` ``"fnp-<i>"``, ``num_lidar_pts`` keyframe points in the box (``points``;
    -1 without), ``num_radar_pts`` 0. Other per-object keys get -1 / empty rows."""
    out = dict(entry)
    names = [str(n) for n in entry.get("gt_names", [])]
    n = len(names)
    keep = [i for i, nm in enumerate(names) if nm not in novel]
    stats.base_kept += len(keep)
    stats.novel_gt_removed += n - len(keep)
    p = None
    if pseudo is not None:
        stats.pseudo_other.update(nm for nm in pseudo.names if nm not in novel)
        p = pseudo.of_classes(novel)
        stats.pseudo_added.update(p.names)
    k = 0 if p is None else len(p)
    gt = np.asarray(entry.get("gt_boxes", np.zeros((0, 9))), dtype=np.float64).reshape(n, -1)
    fresh: dict[str, NDArray[Any]] = {}
    if p is not None:
        vel_cols = max(gt.shape[1] - 7, 0) if n else 2
        fresh = {
            "gt_boxes": np.concatenate([p.boxes, np.zeros((k, vel_cols))], axis=1),
            "gt_boxes_velocity": np.zeros((k, 3)),
            "gt_names": np.array(p.names),
            "gt_boxes_token": np.array([f"fnp-{j}" for j in range(k)]),
            "num_lidar_pts": (
                np.full(k, -1)
                if points is None
                else _core.points_in_boxes(points, p.boxes.astype(np.float32))
            ),
            "num_radar_pts": np.zeros(k, np.int64),
        }
    for key, v in entry.items():
        if not (key in NUSC_ROW_FIELDS or key.startswith("gt_")):
            continue
        a = np.asarray(v)
        if a.ndim < 1 or len(a) != n:
            raise ValueError(f"{key}: {len(a) if a.ndim else 'no'} rows, expected {n} (one per gt_names)")
        if a.dtype.kind in "US":
            add_s = [str(x) for x in fresh[key]] if key in fresh else [""] * k
            out[key] = np.array([str(x) for x in a[keep]] + add_s)
            continue
        add = fresh[key] if key in fresh else np.full((k, *a.shape[1:]), -1)
        out[key] = np.concatenate(
            [a[keep], np.asarray(add).reshape((k, *a.shape[1:])).astype(a.dtype)], axis=0
        )
    for key in NUSC_ROW_FIELDS:  # an entry without GT (e.g. all filtered) still gets the rows
        if key not in out and p is not None:
            out[key] = fresh[key]
    return out


def write_nuscenes_gt_database(
    entries: list[dict[str, Any]],
    points_of: Callable[[int], NDArray[np.float32]],
    db_dir: Path,
    dbinfos_path: Path,
    root: Path,
    stats: ExportStats,
) -> None:
    """OpenPCDet's nuScenes GT database: ``<db_dir>/<info index>_<name>_<i>.bin`` with the
    multi-sweep points (x, y, z, intensity, time lag; float32, xyz minus the box centre)
    inside each box and ``{class: [{name, path, image_idx (info index), gt_idx, box3d_lidar
    (9,), num_points_in_gt}]}``. ``points_of(i)``: entry i's stacked cloud (N, 5)."""
    tmp = fresh_tmp_dir(db_dir)
    db: dict[str, list[dict[str, Any]]] = {}
    try:
        for idx, e in enumerate(entries):
            boxes = np.asarray(e.get("gt_boxes", np.zeros((0, 9))), dtype=np.float64)
            if not len(boxes):
                continue
            pts = points_of(idx)
            offsets, ids = _core.points_in_boxes_indices(pts, boxes[:, :7].astype(np.float32))
            for i in range(len(boxes)):
                name = check_name(str(e["gt_names"][i]), f"entry {idx}: gt_names[{i}]")
                inside = pts[ids[offsets[i] : offsets[i + 1]]].astype(np.float32, copy=True)
                inside[:, :3] -= boxes[i, :3].astype(np.float32)
                fname = f"{idx}_{name}_{i}.bin"
                _write_db_file(tmp / fname, inside.tobytes(), db_dir)
                db.setdefault(name, []).append({
                    "name": name,
                    "path": os.path.relpath(db_dir / fname, root),
                    "image_idx": idx,
                    "gt_idx": i,
                    "box3d_lidar": boxes[i].copy(),
                    "num_points_in_gt": int(len(inside)),
                })
                stats.db_objects += 1
        swap_in_dir(tmp, db_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_bytes(dbinfos_path, pickle.dumps(db))
