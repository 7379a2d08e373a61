"""KITTI 3D-object files: point clouds, calibration, labels and result files.

Layout (``<root>/training`` or ``<root>`` itself)::

    calib/NNNNNN.txt  image_2/NNNNNN.png  label_2/NNNNNN.txt
    velodyne/NNNNNN.bin  (or velodyne_in_image/, velodyne_reduced/)

Frames: LiDAR (Velodyne) x forward, y left, z up; label boxes live in the
*rectified* camera-0 frame (x right, y down, z forward) with the location at the
**bottom centre**. fnp boxes are OpenPCDet's ``[x, y, z, dx, dy, dz, heading]``
in the LiDAR frame with z at the gravity centre. The conversion is
docs/conventions.md 1.5 (OpenPCDet ``boxes3d_kitti_camera_to_lidar``)::

    p_L = inv(R0_rect @ Tr_velo_to_cam) @ [x, y, z, 1]
    box = [p_L.x, p_L.y, p_L.z + h/2, l, w, h, -(ry + pi/2)]

Camera-box arrays in this module use the label's column order
``[h, w, l, x, y, z, ry]`` (metres, radians), called "kitti7" below.
"""

from __future__ import annotations

import functools
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp._core import MAX_IMAGE_SIDE
from fnp.boxset import BoxSet, Source
from fnp.calib import Calib, read_kitti_calib
from fnp.data.pointcloud import read_points_bin
from fnp.io import atomic_store_text, read_text

__all__ = [
    "KITTI_CLASSES",
    "KittiCalib",
    "KittiFrame",
    "KittiLabels",
    "boxes_to_kitti_camera",
    "fov_mask",
    "format_label_lines",
    "image_size",
    "kitti_camera_to_boxes",
    "kitti_difficulty",
    "list_frames",
    "load_frame",
    "parse_label_lines",
    "read_calib",
    "read_labels",
    "read_image_sets",
    "read_velodyne",
    "split_dir",
    "make_labels",
    "KittiInfo",
    "write_label_file",
]

StrPath = str | PathLike[str]

KITTI_CLASSES = (
    "Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare",
)
VELODYNE_DIRS = ("velodyne", "velodyne_in_image", "velodyne_reduced")


# ---------------------------------------------------------------------------------------------
# point clouds and images


def read_velodyne(path: StrPath, num_features: int = 4, mmap: bool = False) -> NDArray[np.float32]:
    """Read a KITTI ``.bin`` point cloud -> (N, num_features) float32.

    Records are little-endian float32 ``(x, y, z, reflectance)`` (16 bytes), LiDAR
    frame, metres; reflectance 0..1. Raises FileNotFoundError naming the path, and
    ValueError when the size in bytes is not a whole number of records
    (`fnp.data.pointcloud.read_points_bin`; ``mmap``: a read-only mapped array).
    """
    return read_points_bin(path, num_features, "KITTI point cloud", mmap)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _read_head(path: str, size: int) -> bytes:
    """Up to ``size`` bytes from the start of ``path``, in three syscalls (``open`` adds
    four more: fstat, ioctl, lseek...; this runs for every frame of a dataset)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        return os.read(fd, size)
    finally:
        os.close(fd)


def _read_all(path: str) -> bytes:
    """The whole (small) file at ``path`` with ``os`` calls, not ``open`` (see `_read_head`)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        parts = []
        while chunk := os.read(fd, 1 << 16):
            parts.append(chunk)
        return b"".join(parts)
    finally:
        os.close(fd)


def image_size(png_path: StrPath) -> tuple[int, int]:
    """``(width, height)`` in pixels from a PNG's IHDR chunk (reads 24 bytes, no decode)."""
    p = os.fspath(png_path)
    try:
        head = _read_head(p, 24)
    except (FileNotFoundError, IsADirectoryError):
        raise FileNotFoundError(f"image not found: {p}") from None
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError(f"{p}: not a PNG file (no IHDR header)")
    width, height = struct.unpack(">II", head[16:24])
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE):
        # a damaged or crafted header; the crop's column buckets scale with the width
        raise ValueError(
            f"{p}: PNG header gives {width} x {height} px; expected 1..{MAX_IMAGE_SIDE} per side"
        )
    return int(width), int(height)


# ---------------------------------------------------------------------------------------------
# calibration


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """The raw KITTI calib matrices the label conversion needs.

    Attributes:
        P2: (3, 4) rectified projection of image_2 (pixels).
        R0_rect: (3, 3) rectifying rotation of camera 0.
        Tr_velo_to_cam: (3, 4) ``[R | t]`` Velodyne -> unrectified camera 0 (metres).
    """

    P2: NDArray[np.float64]
    R0_rect: NDArray[np.float64]
    Tr_velo_to_cam: NDArray[np.float64]

    @classmethod
    def from_file(cls, path: StrPath) -> KittiCalib:
        """Parse ``calib/NNNNNN.txt`` (see `fnp.calib.read_kitti_calib`)."""
        c = read_kitti_calib(path)
        return cls(c["P2"], c["R0_rect"][:3, :3], c["Tr_velo_to_cam"][:3])

    @functools.cached_property
    def lidar_to_rect(self) -> NDArray[np.float64]:
        """(4, 4) ``R0_rect(4x4) @ Tr_velo_to_cam(4x4)``: LiDAR -> rectified camera 0
        (computed once: the matrices of a calib are never changed, and a calib file's
        object is shared by its frames)."""
        r0 = np.eye(4)
        r0[:3, :3] = self.R0_rect
        v2c = np.eye(4)
        v2c[:3] = self.Tr_velo_to_cam
        return r0 @ v2c

    @property
    def rect_to_lidar(self) -> NDArray[np.float64]:
        """(4, 4) ``inv(lidar_to_rect)`` (OpenPCDet ``rect_to_lidar``)."""
        return np.asarray(np.linalg.inv(self.lidar_to_rect), dtype=np.float64)

    def to_calib(self, width: int, height: int) -> Calib:
        """The image_2 camera as an `fnp.Calib`; projects like ``P2 @ lidar_to_rect``."""
        return Calib.from_projection(self.P2, self.lidar_to_rect, width, height, "image_2")


def read_calib(path: StrPath) -> KittiCalib:
    """Read a KITTI calib file into a `KittiCalib` (FileNotFoundError if missing)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"KITTI calib file not found: {p}")
    return KittiCalib.from_file(p)


def _as_kitti_calib(calib: KittiCalib | StrPath) -> KittiCalib:
    return calib if isinstance(calib, KittiCalib) else read_calib(calib)


# ---------------------------------------------------------------------------------------------
# box conversion


def _wrap_angle(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrap to [-pi, pi)."""
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi, dtype=np.float64)


def kitti_camera_to_boxes(kitti7: ArrayLike, calib: KittiCalib | StrPath) -> NDArray[np.float64]:
    """(K, 7) camera boxes ``[h, w, l, x, y, z_bottom, ry]`` -> (K, 7) float64 LiDAR boxes.

    Output is OpenPCDet's ``[x, y, z_centre, dx=l, dy=w, dz=h, heading]`` with
    ``heading = -(ry + pi/2)`` (not wrapped, as OpenPCDet). Metres and radians.
    """
    c = _as_kitti_calib(calib)
    k = np.asarray(kitti7, dtype=np.float64).reshape(-1, 7)
    h, w, length = k[:, 0], k[:, 1], k[:, 2]
    loc = np.concatenate([k[:, 3:6], np.ones((len(k), 1))], axis=1)
    p = loc @ c.rect_to_lidar.T
    return np.stack(
        [p[:, 0], p[:, 1], p[:, 2] + h / 2, length, w, h, -(k[:, 6] + np.pi / 2)], axis=1
    )


def boxes_to_kitti_camera(boxes: ArrayLike, calib: KittiCalib | StrPath) -> NDArray[np.float64]:
    """(M, 7) LiDAR boxes -> (M, 7) float64 KITTI camera boxes ``[h, w, l, x, y, z, ry]``.

    The inverse of `kitti_camera_to_boxes`: location is the bottom centre in the
    rectified camera-0 frame (m), ``ry = -heading - pi/2`` wrapped to [-pi, pi).
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = np.empty((len(b), 7))
    _camera_columns(b, _as_kitti_calib(calib).lidar_to_rect, out)
    return out


def _camera_columns(b: NDArray[np.float64], m: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """`boxes_to_kitti_camera` of (M, 7) float64 LiDAR boxes ``b`` into the first 7
    columns of ``out`` (a view of a wider table is fine); ``m`` the (4, 4)
    ``lidar_to_rect``. Few numpy calls: the KITTI writer runs this once per frame."""
    out[:, :3] = b[:, 5:2:-1]  # h, w, l
    # bottom centre: the gravity centre lowered by h / 2 along LiDAR z
    bottom = b[:, :3].copy()
    bottom[:, 2] -= 0.5 * b[:, 5]
    out[:, 3:6] = bottom @ m[:3, :3].T + m[:3, 3]
    out[:, 6] = _wrap_angle(-b[:, 6] - np.pi / 2)  # ry


# ---------------------------------------------------------------------------------------------
# labels


@dataclass(frozen=True, eq=False)
class KittiLabels:
    """The objects of one ``label_2`` (or result) file, K rows in file order.

    Every row keeps its 2D fields; rows without a 3D box (DontCare, or placeholder
    dimensions) have ``has_3d`` False and NaN in ``boxes``. Use ``boxes[has_3d]``
    (OpenPCDet's ``gt_boxes_lidar``) before calling a kernel.

    Attributes:
        names: K class names as written (``"Car"``, ``"DontCare"``, ...).
        truncated: (K,) float64, 0..1 (-1 for DontCare / results).
        occluded: (K,) int64, 0..3 (-1 for DontCare / results).
        alpha: (K,) float64 observation angle, radians.
        boxes2d: (K, 4) float64 ``[x1, y1, x2, y2]`` image_2 pixels.
        kitti7: (K, 7) float64 raw camera box ``[h, w, l, x, y, z_bottom, ry]``.
        boxes: (K, 7) float64 LiDAR boxes (OpenPCDet layout), NaN where not ``has_3d``.
        has_3d: (K,) bool.
        difficulty: (K,) int64 Easy/Moderate/Hard = 0/1/2, -1 unknown, by OpenPCDet's
            ``get_kitti_obj_level`` (height = y2 - y1 + 1). It is applied to every row,
            DontCare included, exactly as OpenPCDet's info files do.
        scores: (K,) float64 from a 16th column, or None when the file has 15.
    """

    names: list[str]
    truncated: NDArray[np.float64]
    occluded: NDArray[np.int64]
    alpha: NDArray[np.float64]
    boxes2d: NDArray[np.float64]
    kitti7: NDArray[np.float64]
    boxes: NDArray[np.float64]
    has_3d: NDArray[np.bool_]
    difficulty: NDArray[np.int64]
    scores: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return len(self.names)

    @property
    def boxes_3d(self) -> NDArray[np.float64]:
        """(M, 7) the valid LiDAR boxes, ``boxes[has_3d]``."""
        return self.boxes[self.has_3d]

    @property
    def names_3d(self) -> list[str]:
        """M names of the rows with a 3D box, aligned with `boxes_3d`."""
        return [n for n, ok in zip(self.names, self.has_3d, strict=True) if ok]

    def to_boxset(self, classes: Sequence[str] | None = None, source: Source = Source.BASE_GT) -> BoxSet:
        """The M rows with a 3D box as a `fnp.boxset.BoxSet`: LiDAR boxes, their 2D boxes,
        camera ``image_2``, the 16th column's scores (1 for a 15-column label file).
        ``classes``: the class tuple (every 3D row's name must be in it); default the names
        in order of first appearance."""
        k = self.has_3d
        sc = None if self.scores is None else self.scores[k]
        return BoxSet.from_names(self.boxes[k].reshape(-1, 7), self.names_3d, sc, classes=classes,
                                 source=source, boxes2d=self.boxes2d[k].reshape(-1, 4),
                                 cameras=("image_2",) * int(k.sum()))


# (min 2D height px, max truncation, max occlusion) for Easy, Moderate, Hard (OpenPCDet)
_LEVELS = ((40, 0.15, 0), (25, 0.3, 1), (25, 0.5, 2))


def kitti_difficulty(
    boxes2d: ArrayLike, truncated: ArrayLike, occluded: ArrayLike
) -> NDArray[np.int64]:
    """(K, 4), (K,), (K,) -> (K,) int64 level, OpenPCDet ``get_kitti_obj_level``.

    Easy (0): height >= 40, truncated <= 0.15, occluded <= 0; Moderate (1): 25, 0.3, 1;
    Hard (2): 25, 0.5, 2; else -1. height = y2 - y1 + 1 pixels.
    """
    b = np.asarray(boxes2d, dtype=np.float64).reshape(-1, 4)
    t = np.asarray(truncated, dtype=np.float64)
    o = np.asarray(occluded, dtype=np.float64)
    height = b[:, 3] - b[:, 1] + 1
    level = np.full(len(b), -1, dtype=np.int64)
    # walk Hard -> Easy so the easiest matching level wins, like OpenPCDet's if-chain
    for lvl in (2, 1, 0):
        min_h, max_t, max_o = _LEVELS[lvl]
        level[(height >= min_h) & (t <= max_t) & (o <= max_o)] = lvl
    return level


def parse_label_lines(
    lines: Sequence[str], calib: KittiCalib | StrPath | None, source: str = "<labels>"
) -> KittiLabels:
    """Parse KITTI label/result lines (15 or 16 columns; blank lines skipped).

    ``calib`` (a `KittiCalib` or a calib file path) is needed for ``boxes``; with
    None every ``has_3d`` is False. Raises ValueError naming ``source`` and the
    1-based line number for a wrong column count, a non-number, or a mix of 15-
    and 16-column lines.
    """
    names: list[str] = []
    rows: list[list[float]] = []
    ncols: int | None = None
    for lineno, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise ValueError(
                f"{source}:{lineno}: expected 15 or 16 columns (16 with a score), "
                f"got {len(parts)}: {line.strip()!r}"
            )
        if ncols is not None and len(parts) != ncols:
            raise ValueError(
                f"{source}:{lineno}: {len(parts)} columns after {ncols}-column lines "
                "(a score column must be on every line or none)"
            )
        ncols = len(parts)
        try:
            vals = [float(v) for v in parts[1:]]
        except ValueError as e:
            raise ValueError(f"{source}:{lineno}: {e}: {line.strip()!r}") from None
        # beyond float32 (1e300) is inf in the seek's float32 boxes: refused here, by line
        if not all(math.isfinite(v) and abs(v) <= _F32_MAX for v in vals):
            raise ValueError(f"{source}:{lineno}: non-finite number (or one beyond float32) in "
                             f"{line.strip()!r}")
        names.append(parts[0])
        rows.append(vals)

    a = np.array(rows, dtype=np.float64).reshape(-1, 15 if ncols is None else ncols - 1)
    return make_labels(
        names,
        a[:, 0],
        a[:, 1],
        a[:, 2],
        a[:, 3:7],
        a[:, 7:14],
        calib,
        scores=a[:, 14].copy() if ncols == 16 else None,
    )


def make_labels(
    names: Sequence[str],
    truncated: ArrayLike,
    occluded: ArrayLike,
    alpha: ArrayLike,
    boxes2d: ArrayLike,
    kitti7: ArrayLike,
    calib: KittiCalib | StrPath | None,
    scores: ArrayLike | None = None,
    difficulty: ArrayLike | None = None,
) -> KittiLabels:
    """`KittiLabels` from the label columns of K objects (a file, or an info's annos).

    Args:
        names: K class names; truncated, occluded, alpha: (K,).
        boxes2d: (K, 4) ``[x1, y1, x2, y2]`` px; kitti7: (K, 7) ``[h, w, l, x, y, z, ry]``.
        calib: for the LiDAR boxes (None: no row has a 3D box).
        scores: (K,) or None; difficulty: (K,) levels as stored (default: OpenPCDet's rule).

    A row has a 3D box unless it is DontCare or its dimensions are placeholders (<= 0).
    """
    names = [str(n) for n in names]
    k = len(names)
    b2 = np.asarray(boxes2d, dtype=np.float64).reshape(k, 4)
    k7 = np.asarray(kitti7, dtype=np.float64).reshape(k, 7)
    trunc = np.asarray(truncated, dtype=np.float64).reshape(k)
    occ = np.asarray(occluded, dtype=np.float64).reshape(k).astype(np.int64)
    dont_care = np.array([n == "DontCare" for n in names], dtype=bool)
    has_3d = ~dont_care & (k7[:, :3] > 0).all(axis=1)
    boxes = np.full((k, 7), np.nan)
    if calib is None:
        has_3d[:] = False
    elif has_3d.any():
        boxes[has_3d] = kitti_camera_to_boxes(k7[has_3d], calib)
    diff = (
        kitti_difficulty(b2, trunc, occ)
        if difficulty is None
        else np.asarray(difficulty, dtype=np.int64).reshape(k)
    )
    return KittiLabels(
        names=names,
        truncated=trunc,
        occluded=occ,
        alpha=np.asarray(alpha, dtype=np.float64).reshape(k),
        boxes2d=b2,
        kitti7=k7,
        boxes=boxes,
        has_3d=has_3d,
        difficulty=diff,
        scores=None if scores is None else np.asarray(scores, dtype=np.float64).reshape(k),
    )


def read_labels(path: StrPath, calib: KittiCalib | StrPath | None) -> KittiLabels:
    """Read ``label_2/NNNNNN.txt`` (or a result file) -> `KittiLabels`.

    ``calib`` is a `KittiCalib` or a path to the frame's calib file. Raises
    FileNotFoundError naming a missing file and ValueError ``"<path>:<line>: ..."``
    for a malformed line.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"KITTI label file not found: {p}")
    return parse_label_lines(read_text(p).splitlines(), calib, source=str(p))


def format_label_lines(
    names: Sequence[str],
    boxes2d: ArrayLike,
    boxes_lidar: ArrayLike,
    scores: ArrayLike | None,
    kitti_calib: KittiCalib | StrPath,
    precision: int = 4,
) -> list[str]:
    """KITTI result lines for M detections, as OpenPCDet writes them.

    Args:
        names: M class names.
        boxes2d: (M, 4) ``[x1, y1, x2, y2]`` image_2 pixels.
        boxes_lidar: (M, 7) LiDAR boxes (OpenPCDet layout).
        scores: (M,) confidences -> a 16th column; None writes 15-column label lines.
        kitti_calib: the frame's `KittiCalib` or calib path.
        precision: decimals (OpenPCDet writes 4).

    Columns: ``name -1 -1 alpha x1 y1 x2 y2 h w l x y z ry [score]``; truncated and
    occluded are -1, ``alpha = -atan2(-y_lidar, x_lidar) + ry`` (OpenPCDet
    ``generate_prediction_dicts``), ry in [-pi, pi).
    """
    b2 = np.asarray(boxes2d, dtype=np.float64).reshape(-1, 4)
    b3 = np.asarray(boxes_lidar, dtype=np.float64).reshape(-1, 7)
    m = len(names)
    if len(b2) != m or len(b3) != m:
        raise ValueError(
            f"format_label_lines: expected {m} rows (one per name), got boxes2d {b2.shape}, "
            f"boxes_lidar {b3.shape}"
        )
    s = None if scores is None else np.asarray(scores, dtype=np.float64).reshape(-1)
    if s is not None and len(s) != m:
        raise ValueError(f"format_label_lines: expected {m} scores, got {len(s)}")
    for name in names:
        if name.split() != [name]:  # empty, or with white space
            raise ValueError(f"format_label_lines: class name {name!r} is empty or has spaces")
    # one table: alpha, bbox (4), h w l x y z ry [, score]
    t = np.empty((m, 12 if s is None else 13))
    t[:, 1:5] = b2
    _camera_columns(b3, _as_kitti_calib(kitti_calib).lidar_to_rect, t[:, 5:12])
    t[:, 0] = -np.arctan2(-b3[:, 1], b3[:, 0]) + t[:, 11]
    if s is not None:
        t[:, 12] = s
    table = t.tolist()
    # one format string per row: alpha, bbox (4), h w l, x y z, ry [, score]
    fmt = "%s -1 -1 " + " ".join([f"%.{int(precision)}f"] * (12 if s is None else 13))
    return [fmt % (name, *row) for name, row in zip(names, table, strict=True)]


def write_label_file(path: StrPath, lines: Sequence[str], durable: bool = True) -> None:
    """Write lines from `format_label_lines` to ``path`` (one per line; parent created),
    atomically (`fnp.io.atomic_write_text`; ``durable=False`` skips its fsyncs): a
    crash leaves the old file or the new one."""
    text = "".join(line + "\n" for line in lines)
    try:
        atomic_store_text(path, text, durable=durable)
    except FileNotFoundError:
        # the parent is looked for only when missing: this runs once per frame
        parent = os.path.dirname(os.fspath(path))
        if not parent or os.path.isdir(parent):
            raise
        os.makedirs(parent, exist_ok=True)
        atomic_store_text(path, text, durable=durable)


def fov_mask(points: ArrayLike, calib: KittiCalib, width: int, height: int) -> NDArray[np.bool_]:
    """(N, 3+C) LiDAR points -> (N,) bool: inside image_2, OpenPCDet ``get_fov_flag``.

    ``0 <= u < width``, ``0 <= v < height`` and rectified depth ``z_rect >= 0``.
    This is the point set OpenPCDet counts ``num_points_in_gt`` on.
    """
    pts = np.asarray(points, dtype=np.float64)
    rect = pts[:, :3] @ calib.lidar_to_rect[:3, :3].T + calib.lidar_to_rect[:3, 3]
    img = rect @ calib.P2[:, :3].T + calib.P2[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = img[:, 0] / img[:, 2], img[:, 1] / img[:, 2]
    depth = img[:, 2] - calib.P2[2, 3]
    return np.asarray(
        (u >= 0) & (u < width) & (v >= 0) & (v < height) & (depth >= 0), dtype=np.bool_
    )


# ---------------------------------------------------------------------------------------------
# info records (OpenPCDet / mmdetection3d KITTI infos; see fnp.data.infos)


@dataclass(frozen=True, eq=False)
class KittiInfo:
    """One frame of a KITTI info file, in fnp conventions.

    Attributes:
        frame_id: six-digit id.
        kitti_calib: P2 / R0_rect / Tr_velo_to_cam of the frame.
        image_shape: ``(height, width)`` px, None when the info has none.
        labels: the GT objects of the info (`KittiLabels`, LiDAR boxes included), None
            for a test split without annotations.
        lidar_path: the point-cloud path as the info writes it (relative), or None.
        num_points_in_gt: (K,) int64 as stored, or None.
        raw: the entry exactly as unpickled (exports copy it).
    """

    frame_id: str
    kitti_calib: KittiCalib
    image_shape: tuple[int, int] | None
    labels: KittiLabels | None
    lidar_path: str | None
    num_points_in_gt: NDArray[np.int64] | None
    raw: dict[str, Any]


# ---------------------------------------------------------------------------------------------
# frames


@dataclass(frozen=True, eq=False)
class KittiFrame:
    """One KITTI frame.

    Attributes:
        frame_id: six-digit id, e.g. ``"000008"``.
        points: (N, 4) float32 ``(x, y, z, reflectance)``, LiDAR frame, metres.
        calib: the image_2 camera (`fnp.Calib`, from ``Calib.from_kitti``).
        kitti_calib: raw P2 / R0_rect / Tr_velo_to_cam.
        labels: the frame's `KittiLabels`, None when it has no label file (test split).
        image_path: the image_2 PNG (may not exist when an image size was given).
        velodyne_path: the point cloud file that was read.
    """

    frame_id: str
    points: NDArray[np.float32]
    calib: Calib
    kitti_calib: KittiCalib
    labels: KittiLabels | None
    image_path: Path
    velodyne_path: Path

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` pixels."""
        return self.calib.width, self.calib.height


def split_dir(root: StrPath) -> Path:
    """The folder holding ``calib/``, ``label_2/``...: ``root/training`` when ``root`` has
    a ``training/`` folder and no ``calib/``, else ``root``."""
    return Path(_split_dir(os.fspath(root)))


def _split_dir(r: str) -> str:
    training = os.path.join(r, "training")
    return training if os.path.isdir(training) and not os.path.isdir(os.path.join(r, "calib")) else r


def read_image_sets(root: StrPath, split: str) -> list[str]:
    """Frame ids of ``ImageSets/<split>.txt`` (one id per line, as OpenPCDet ships them).

    The file is looked up in ``root``, ``root/..`` (``root`` = ``training/``) and
    ``split_dir(root)``; ``split`` may also be a path to such a file. Raises
    FileNotFoundError naming the places tried, ValueError naming the file and line
    of an id that is not a number.
    """
    p = Path(split)
    r = Path(root)
    if not r.is_dir():
        # the folder itself, not the split, is what is missing
        what = "not a folder" if r.exists() else "not found"
        raise FileNotFoundError(f"KITTI folder {what}: {r}")
    tried = [p] if p.suffix == ".txt" else []
    for t in (r / "ImageSets" / f"{split}.txt", r.parent / "ImageSets" / f"{split}.txt",
              split_dir(r) / "ImageSets" / f"{split}.txt"):
        if t not in tried:  # split_dir(r) is r itself when r has no training/
            tried.append(t)
    f = next((t for t in tried if t.is_file()), None)
    if f is None:
        raise FileNotFoundError(f"KITTI split {split!r} not found; tried " + ", ".join(map(str, tried)))
    ids = []
    for lineno, line in enumerate(f.read_text().splitlines(), start=1):
        tok = line.strip()
        if not tok:
            continue
        if not tok.isdigit():
            raise ValueError(f"{f}:{lineno}: expected a frame id (digits), got {tok!r}")
        ids.append(f"{int(tok):06d}")
    return ids


def _frame_id(frame_id: str | int) -> str:
    return f"{frame_id:06d}" if isinstance(frame_id, int) else str(frame_id)


def list_frames(root: StrPath) -> list[str]:
    """Sorted frame ids under ``root`` (or ``root/training``) that have a calib file."""
    calib_dir = split_dir(root) / "calib"
    if not calib_dir.is_dir():
        raise FileNotFoundError(f"no KITTI calib folder at {calib_dir}")
    return sorted(p.stem for p in calib_dir.glob("*.txt"))


_F32_MAX = float(np.finfo(np.float32).max)

# KITTI has 4 distinct calibration files over 7481 frames: parsing each frame's file
# again and decomposing P2 costs more Python time than reading its point cloud.
# The cache is keyed on the file's bytes (so an edited file is re-parsed); both
# objects are immutable.
_CALIB_CACHE: dict[tuple[bytes, int, int], tuple[KittiCalib, Calib]] = {}
_CALIB_CACHE_MAX = 64


def _calib_pair(path: str, width: int, height: int) -> tuple[KittiCalib, Calib]:
    try:
        key = (_read_all(path), width, height)
    except (FileNotFoundError, IsADirectoryError):
        raise FileNotFoundError(f"KITTI calib file not found: {path}") from None
    hit = _CALIB_CACHE.get(key)
    if hit is None:
        kc = read_calib(path)
        try:
            hit = (kc, kc.to_calib(width, height))  # = Calib.from_kitti(path, width, height)
        except ValueError as e:  # a singular or overflowing camera: name its file
            raise ValueError(f"{path}: {e}") from None
        if len(_CALIB_CACHE) >= _CALIB_CACHE_MAX:
            _CALIB_CACHE.clear()
        _CALIB_CACHE[key] = hit
    return hit


def load_frame(
    root: StrPath,
    frame_id: str | int,
    velodyne_dirs: Sequence[str] = VELODYNE_DIRS,
    image_wh: tuple[int, int] | None = None,
    labels: bool = True,
    mmap: bool = False,
) -> KittiFrame:
    """Load points, calibration and labels of one frame.

    Args:
        root: a KITTI object folder holding ``calib/`` etc., or its parent with ``training/``.
        frame_id: ``"000008"`` or 8.
        velodyne_dirs: point-cloud folders tried in order (first existing file wins).
        image_wh: ``(width, height)``; by default read from ``image_2/<id>.png``.
        labels: False skips the label file (``KittiFrame.labels`` None).
        mmap: map the point cloud read-only instead of reading it (`read_velodyne`).

    Raises FileNotFoundError naming the missing calib, image or every point-cloud
    path tried.
    """
    # strings and one open per file, not pathlib and is_file(): this runs per frame
    split = _split_dir(os.fspath(root))
    fid = _frame_id(frame_id)
    tried, velo, points = [], None, None
    for d in velodyne_dirs:
        tried.append(os.path.join(split, d, f"{fid}.bin"))
        try:
            points = read_velodyne(tried[-1], mmap=mmap)
        except FileNotFoundError:
            continue
        velo = tried[-1]
        break
    if velo is None or points is None:
        raise FileNotFoundError(f"KITTI point cloud for frame {fid} not found; tried " + ", ".join(tried))
    image_path = os.path.join(split, "image_2", f"{fid}.png")
    width, height = image_wh if image_wh is not None else image_size(image_path)
    kc, cal = _calib_pair(os.path.join(split, "calib", f"{fid}.txt"), width, height)
    label_path = os.path.join(split, "label_2", f"{fid}.txt")
    objects = read_labels(label_path, kc) if labels and os.path.isfile(label_path) else None
    return KittiFrame(
        frame_id=fid,
        points=points,
        calib=cal,
        kitti_calib=kc,
        labels=objects,
        image_path=Path(image_path),
        velodyne_path=Path(velo),
    )
