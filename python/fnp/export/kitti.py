"""KITTI label files (15 columns) for training, and the camera-frame fields of pseudo-labels
that the KITTI-based info exports share.

A label line is ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry``
(location = bottom centre in the rectified camera-0 frame). Pseudo-labels get
``truncated 0`` and ``occluded 0`` (unknown; these are what KITTI's
difficulty levels read, so a pseudo-label's level follows its 2D height only)
and ``alpha = -atan2(-y_lidar, x_lidar) + ry`` as OpenPCDet writes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fnp.boxset import BoxSet
from fnp.data.kitti import (
    KittiCalib,
    KittiLabels,
    boxes_to_kitti_camera,
    kitti_camera_to_boxes,
    write_label_file,
)
from fnp.export.stats import ExportStats
from fnp.io import check_name

__all__ = ["CameraFields", "camera_fields", "label_lines", "write_kitti_labels"]


@dataclass(frozen=True, eq=False)
class CameraFields:
    """KITTI camera-frame columns of K boxes.

    Attributes:
        kitti7: (K, 7) ``[h, w, l, x, y, z_bottom, ry]`` (label column order).
        alpha: (K,) observation angle, radians.
        boxes_lidar: (K, 7) LiDAR boxes recomputed from ``kitti7`` as OpenPCDet does
            (heading ``-(ry + pi/2)``, not wrapped): consistent with the camera columns.
    """

    kitti7: NDArray[np.float64]
    alpha: NDArray[np.float64]
    boxes_lidar: NDArray[np.float64]


def camera_fields(boxes: NDArray[np.float64], calib: KittiCalib) -> CameraFields:
    """(K, 7) fnp LiDAR boxes -> their KITTI camera columns."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    k7 = boxes_to_kitti_camera(b, calib)
    alpha = -np.arctan2(-b[:, 1], b[:, 0]) + k7[:, 6]
    return CameraFields(k7, alpha, kitti_camera_to_boxes(k7, calib))


def _line(name: str, trunc: float, occ: int, alpha: float, b2: Sequence[float], k7: Sequence[float]) -> str:
    if not name or any(ch.isspace() for ch in name):
        raise ValueError(f"class name {name!r} is empty or has spaces: not writable to a KITTI label")
    vals = [alpha, *b2, *k7]
    return " ".join([name, f"{trunc:.2f}", str(int(occ))] + [f"{v:.4f}" for v in vals])


def label_lines(
    base: KittiLabels | None,
    novel: set[str],
    pseudo: BoxSet | None,
    calib: KittiCalib,
    stats: ExportStats | None = None,
) -> list[str]:
    """One frame's training labels: the base-class GT rows of ``base`` (its rows whose
    class is not in ``novel``) unchanged, then the pseudo-labels of the ``novel`` classes
    (pseudo-labels of other classes are not used: those classes keep their GT), then
    DontCare rows (KITTI keeps them last). ``stats`` counts what was kept, removed, added."""
    out: list[str] = []
    dont_care: list[str] = []
    if base is not None:
        for i, name in enumerate(base.names):
            if name in novel:
                if stats is not None:
                    stats.novel_gt_removed += 1
                continue
            row = _line(
                name, base.truncated[i], base.occluded[i], base.alpha[i], base.boxes2d[i], base.kitti7[i]
            )
            if name == "DontCare":
                dont_care.append(row)
            else:
                out.append(row)
                if stats is not None:
                    stats.base_kept += 1
    if pseudo is not None and len(pseudo):
        if stats is not None:
            stats.pseudo_other.update(n for n in pseudo.names if n not in novel)
        p = pseudo.of_classes(novel)
        if stats is not None:
            stats.pseudo_added.update(p.names)
        if len(p):
            cf = camera_fields(p.boxes, calib)
            b2 = p.require_2d("pseudo-labels")
            for i, name in enumerate(p.names):
                out.append(_line(name, 0.0, 0, cf.alpha[i], b2[i], cf.kitti7[i]))
    return out + dont_care


def write_kitti_labels(folder: Path, frame_id: str, lines: list[str]) -> Path:
    """``folder/<id>.txt`` (atomic)."""
    p = folder / f"{check_name(frame_id, 'frame id')}.txt"
    write_label_file(p, lines)
    return p
