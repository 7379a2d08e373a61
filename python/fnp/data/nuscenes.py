"""nuScenes keyframes: from an info file (mmdetection3d v1.x / 0.x, OpenPCDet), or a devkit dataroot.

Frames: LIDAR_TOP sensor frame, x right, y forward, z up (metres). GT boxes are
returned in fnp's OpenPCDet layout ``[x, y, z, dx=l, dy=w, dz=h, yaw]`` with z at
the gravity centre; the info file's ``instances[].bbox_3d`` is already
``[x, y, z, l, w, h, yaw]`` with the gravity centre (mmdet3d loads it with origin
(0.5, 0.5, 0.5)), so no conversion is needed.

Cameras are `fnp.Calib` built from the info's ``cam2img`` (3, 3) and ``lidar2cam``
(4, 4). ``lidar2cam`` already holds the ego motion between the LiDAR and camera
timestamps; do not rebuild it from ``cam2ego`` and ``lidar2ego``.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.calib import RIGID_TOLERANCE, Calib, rotation_error
from fnp.classes import NUSC_CATEGORY_TO_CLASS, NUSC_MMDET3D_CLASSES
from fnp.data.pointcloud import read_points_bin
from fnp.data.sweeps import Sweep, SweepStack, stack_sweeps

__all__ = [
    "CAMERAS",
    "CLASSES",
    "NuScenesCamera",
    "NuScenesCameraBoxes",
    "NuScenesFrame",
    "NuScenesSample",
    "class_id",
    "load_sample",
    "resolve_data_path",
    "pose_matrix",
    "jpeg_size",
    "load_devkit_frame",
    "match_cam_instances",
    "read_pcd_bin",
]

StrPath = str | PathLike[str]

# fnp's camera order (mmdet3d v1.x info files and OpenPCDet use the same order)
CAMERAS = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)
# the 10 detection classes with mmdet3d's ids (metainfo.categories); -1 = not a detection class
CLASSES = NUSC_MMDET3D_CLASSES  # mmdetection3d's class ids (metainfo.categories)
DEFAULT_IMAGE_SIZE = (1600, 900)



# ---------------------------------------------------------------------------------------------
# files


def read_pcd_bin(path: StrPath, num_features: int = 5) -> NDArray[np.float32]:
    """Read a nuScenes ``.pcd.bin`` -> (N, 5) float32 ``(x, y, z, intensity, ring)``.

    Raises FileNotFoundError naming the path, ValueError when the size in bytes is
    not a whole number of 20-byte records (`fnp.data.pointcloud.read_points_bin`).
    """
    return read_points_bin(path, num_features, "nuScenes point cloud")


# SOFn markers carry the frame size; C4 (DHT), C8 (JPG), CC (DAC) share the range but do not
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(path: StrPath) -> tuple[int, int]:
    """``(width, height)`` of a JPEG from its SOF segment (walks the headers, no decode)."""
    p = Path(path)
    with p.open("rb") as f:
        if f.read(2) != b"\xff\xd8":
            raise ValueError(f"{p}: not a JPEG file")
        while True:
            b = f.read(1)
            while b and b != b"\xff":  # resync to the next marker
                b = f.read(1)
            while b == b"\xff":  # fill bytes
                b = f.read(1)
            if not b:
                raise ValueError(f"{p}: no SOF segment found")
            marker = b[0]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                continue  # stand-alone markers
            seg = f.read(2)
            if len(seg) < 2:
                raise ValueError(f"{p}: truncated JPEG header")
            (length,) = struct.unpack(">H", seg)
            if marker in _SOF:
                data = f.read(5)
                if len(data) < 5:
                    raise ValueError(f"{p}: truncated SOF segment")
                height, width = struct.unpack(">HH", data[1:5])
                return int(width), int(height)
            f.seek(length - 2, 1)


# ---------------------------------------------------------------------------------------------
# frame


@dataclass(frozen=True, eq=False)
class NuScenesCameraBoxes:
    """The 2D boxes of all 6 cameras, K rows (``cam_instances``, camera by camera).

    Attributes:
        boxes2d: (K, 4) float64 ``[x1, y1, x2, y2]`` pixels in image ``camera``.
        labels: (K,) int64 class ids (`CLASSES`), -1 = not a detection class.
        camera: (K,) int64 index into `CAMERAS` / ``NuScenesFrame.cameras``.
        center_2d: (K, 2) float64 projected 3D centre (u, v) pixels.
        depth: (K,) float64 camera-frame depth of the centre, metres.
        boxes_cam: (K, 7) float64 camera-frame box ``[x, y, z, l, h, w, ry]``
            (mmdet3d camera layout, gravity centre), metres / radians.
        instance: (K,) int64 index of the matching 3D instance in ``NuScenesFrame.boxes``,
            -1 when none was found (see `match_cam_instances`).
    """

    boxes2d: NDArray[np.float64]
    labels: NDArray[np.int64]
    camera: NDArray[np.int64]
    center_2d: NDArray[np.float64]
    depth: NDArray[np.float64]
    boxes_cam: NDArray[np.float64]
    instance: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def empty(cls) -> NuScenesCameraBoxes:
        """No 2D boxes."""
        f = np.zeros
        return cls(
            f((0, 4)), f(0, np.int64), f(0, np.int64), f((0, 2)), f(0), f((0, 7)), f(0, np.int64)
        )


@dataclass(frozen=True, eq=False)
class NuScenesFrame:
    """One nuScenes keyframe in fnp conventions.

    Attributes:
        token: sample token.
        points: (N, 5) float32 ``(x, y, z, intensity, ring)``, LIDAR_TOP frame, metres.
        cameras: 6 `fnp.Calib`, in `CAMERAS` order (``Calib.name`` = camera name).
        image_paths: 6 image paths, same order.
        boxes: (M, 7) float64 GT boxes ``[x, y, z, l, w, h, yaw]``, gravity centre, LIDAR_TOP.
        labels: (M,) int64 class ids into `CLASSES`, -1 = not a detection class.
        valid: (M,) bool, ``labels >= 0`` (the -1 rows are kept, never dropped).
        num_lidar_pts: (M,) int64 LiDAR points in each box (from the annotation).
        num_radar_pts: (M,) int64.
        velocity: (M, 2) float64 ``(vx, vy)`` m/s, LIDAR_TOP frame (NaN if unknown).
        cam_boxes: per-camera 2D boxes, `NuScenesCameraBoxes`.
        lidar2ego, ego2global: (4, 4) float64.
    """

    token: str
    points: NDArray[np.float32]
    cameras: list[Calib]
    image_paths: list[Path]
    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    num_lidar_pts: NDArray[np.int64]
    num_radar_pts: NDArray[np.int64]
    velocity: NDArray[np.float64]
    cam_boxes: NuScenesCameraBoxes
    lidar2ego: NDArray[np.float64]
    ego2global: NDArray[np.float64]
    valid: NDArray[np.bool_] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "valid", np.asarray(self.labels >= 0, dtype=np.bool_))

    @property
    def names(self) -> list[str]:
        """M class names (``"ignore"`` for -1)."""
        return [CLASSES[i] if i >= 0 else "ignore" for i in self.labels]


def match_cam_instances(
    boxes_cam: NDArray[np.float64],
    labels_cam: NDArray[np.int64],
    camera: NDArray[np.int64],
    cameras: Sequence[Calib],
    boxes: NDArray[np.float64],
    labels: NDArray[np.int64],
    tol: float = 0.05,
) -> NDArray[np.int64]:
    """Link each camera 2D box to the 3D instance it was projected from.

    The info file has no explicit link. A ``cam_instances`` entry carries its box in
    the camera frame, derived from the same annotation as ``instances[]``, so its
    centre mapped back with ``inv(lidar2cam)`` lands on the instance's centre
    (mm-level in the shared sample). Entry k is linked to the instance with the same
    label and size (l, w, h within ``tol``) whose centre is closest, if that
    distance is below ``tol`` metres; greedy by distance, at most one entry per
    instance and camera. Unmatched entries get -1.

    Args:
        boxes_cam: (K, 7) camera boxes ``[x, y, z, l, h, w, ry]`` (gravity centre).
        labels_cam: (K,) class ids; camera: (K,) index into ``cameras``.
        cameras: the frame's cameras; boxes: (M, 7) LiDAR boxes; labels: (M,).
        tol: metres.

    Returns: (K,) int64 instance index or -1.
    """
    k = len(boxes_cam)
    out = np.full(k, -1, dtype=np.int64)
    if k == 0 or len(boxes) == 0:
        return out
    centres = np.empty((k, 3))
    for c, cal in enumerate(cameras):
        sel = camera == c
        T = cal.cam_to_lidar
        centres[sel] = boxes_cam[sel, :3] @ T[:3, :3].T + T[:3, 3]
    dist = np.linalg.norm(centres[:, None, :] - boxes[None, :, :3], axis=2)  # (K, M)
    size_cam = boxes_cam[:, [3, 5, 4]]  # l, w, h
    same = (labels_cam[:, None] == labels[None, :]) & (
        np.abs(size_cam[:, None, :] - boxes[None, :, 3:6]).max(axis=2) <= tol
    )
    dist = np.where(same & (dist <= tol), dist, np.inf)
    taken: set[tuple[int, int]] = set()
    for flat in np.argsort(dist, axis=None):
        i, j = divmod(int(flat), dist.shape[1])
        if not np.isfinite(dist[i, j]):
            break
        if out[i] >= 0 or (int(camera[i]), j) in taken:
            continue
        out[i] = j
        taken.add((int(camera[i]), j))
    return out


def _image_size(path: Path) -> tuple[int, int]:
    try:
        return jpeg_size(path)
    except (OSError, ValueError):
        return DEFAULT_IMAGE_SIZE


@dataclass(frozen=True, eq=False)
class NuScenesCamera:
    """One camera of a sample as an info file gives it.

    Attributes:
        name: channel, e.g. ``"CAM_FRONT"``.
        K: (3, 3) intrinsics, pixels.
        lidar2cam: (4, 4) keyframe LIDAR_TOP -> camera (ego motion between the two
            timestamps included where the format has it).
        image_path: the JPEG (resolved against the data root; may not exist).
    """

    name: str
    K: NDArray[np.float64]
    lidar2cam: NDArray[np.float64]
    image_path: Path


@dataclass(frozen=True, eq=False)
class NuScenesSample:
    """One keyframe of a nuScenes info file, before any point cloud is read.

    The info readers (`fnp.data.infos.read_nuscenes_infos`: mmdetection3d v1.x and
    0.x, OpenPCDet) all produce this; `load_sample` turns it into a `NuScenesFrame`.

    Attributes:
        index: position in the info file.
        token: sample token.
        lidar_path: the keyframe ``.pcd.bin`` (resolved against the data root).
        timestamp: keyframe LiDAR time, seconds.
        lidar2ego, ego2global: (4, 4) float64 keyframe poses.
        cameras: the cameras the info describes, in `CAMERAS` order (may be fewer
            than 6, or none: OpenPCDet infos made without ``--with_cam``).
        boxes: (M, 7) float64 GT ``[x, y, z, l, w, h, yaw]``, gravity centre, LIDAR_TOP.
        labels: (M,) int64 into `CLASSES`, -1 = not a detection class.
        velocity: (M, 2) float64 LIDAR_TOP m/s (NaN unknown).
        num_lidar_pts, num_radar_pts: (M,) int64 (-1 unknown).
        sweeps: previous sweeps, most recent first (`fnp.data.sweeps.Sweep`).
        cam_instances: mmdetection3d v1.x ``cam_instances`` (camera -> entries), the
            label 2D boxes; empty for the other formats.
        info_format: the format it was read from (`fnp.data.infos.FORMATS`).
    """

    index: int
    token: str
    lidar_path: Path
    timestamp: float
    lidar2ego: NDArray[np.float64]
    ego2global: NDArray[np.float64]
    cameras: list[NuScenesCamera]
    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    velocity: NDArray[np.float64]
    num_lidar_pts: NDArray[np.int64]
    num_radar_pts: NDArray[np.int64]
    sweeps: list[Sweep]
    cam_instances: Mapping[str, list[dict[str, Any]]]
    info_format: str

    def __post_init__(self) -> None:
        # the keyframe's poses carry every box into the global frame (results_nusc.json):
        # checked here, where the reader names the file, not when the results are written
        for name in ("lidar2ego", "ego2global"):
            t = np.asarray(getattr(self, name), dtype=np.float64)
            if t.shape != (4, 4) or not np.isfinite(t).all():
                raise ValueError(f"sample {self.index}: {name} must be a finite (4, 4) transform, "
                                 f"got shape {t.shape}")
            off, det = rotation_error(t[:3, :3])
            if off > RIGID_TOLERANCE or det <= 0 or not np.allclose(t[3], [0, 0, 0, 1]):
                raise ValueError(f"sample {self.index}: {name} is not a rigid transform (rotation part "
                                 f"orthonormal within {RIGID_TOLERANCE:g} with determinant +1, last row "
                                 f"0 0 0 1; got max |R^T R - I| = {off:.3g})")


def resolve_data_path(root: Path, path: str, default_dir: str, what: str = "data path") -> Path:
    """Where an info file's sensor path lies under the data root ``root``.

    Info files store paths in three ways: relative to the root
    (``samples/LIDAR_TOP/x.pcd.bin``, OpenPCDet), as the converter saw them
    (``./data/nuscenes/sweeps/LIDAR_TOP/x.pcd.bin``, mmdetection3d), or as a bare
    file name (mmdetection3d v1.x keyframes). The part from the last ``samples``
    or ``sweeps`` folder on is kept and put under ``root``; a bare name goes to
    ``root/<default_dir>``. Purely lexical (no file system access). A path that
    would leave ``root`` (a ``..`` component, an absolute path elsewhere without
    ``samples``/``sweeps``, a NUL) is a ValueError naming ``what`` and the path
    (`fnp.io.under_root`).
    """
    from fnp.io import under_root

    parts = Path(path).parts
    if "\x00" not in path:
        for i in range(len(parts) - 1, -1, -1):
            if parts[i] in ("samples", "sweeps"):
                if ".." in parts[i:]:
                    break
                return under_root(root, Path(*parts[i:]), what)
        else:
            if len(parts) > 1 and Path(path).is_absolute():
                return under_root(root, path, what)
            if ".." not in parts:
                return under_root(root, Path(default_dir) / Path(path).name, what)
    raise ValueError(f"{what} {path[:200]!r} lies outside the data root {root} (refused)")


def class_id(name: str) -> int:
    """Index of a detection-class name in `CLASSES`; -1 for any other name (``ignore``)."""
    try:
        return CLASSES.index(name)
    except ValueError:
        return -1


def load_sample(
    sample: NuScenesSample,
    sweeps: int = 0,
    skip_missing: bool = False,
) -> tuple[NuScenesFrame, SweepStack | None]:
    """Read a sample's point cloud (with ``sweeps`` previous sweeps) -> `NuScenesFrame`.

    With ``sweeps=0`` the points are the keyframe's ``(N, 5) [x, y, z, intensity,
    ring]``; with ``sweeps >= 1`` they are `fnp.data.sweeps.stack_sweeps`'s
    ``[x, y, z, intensity, time_lag]`` and the `SweepStack` (counts, missing files)
    is returned too. Image sizes come from the JPEG headers (1600x900 when an image
    is missing). Raises FileNotFoundError naming a missing point-cloud file.
    """
    points = read_pcd_bin(sample.lidar_path)
    stack = None
    if sweeps > 0:
        stack = stack_sweeps(points, sample.lidar_path, sample.sweeps, sweeps, skip_missing)
        points = stack.points
    cameras: list[Calib] = []
    for cam in sample.cameras:
        w, h = _image_size(cam.image_path)
        cameras.append(Calib.from_matrices(cam.K, cam.lidar2cam, w, h, cam.name))
    names = [c.name for c in sample.cameras]
    rows: list[tuple[int, dict[str, Any]]] = [
        (c, ci) for c, cam in enumerate(names) for ci in sample.cam_instances.get(cam, [])
    ]
    if rows:
        _check_cam_instances(sample.cam_instances, names)
        b3c = np.array([ci["bbox_3d"] for _, ci in rows], dtype=np.float64).reshape(-1, 7)
        lab_c = np.array([ci["bbox_label_3d"] for _, ci in rows], dtype=np.int64)
        cam_idx = np.array([c for c, _ in rows], dtype=np.int64)
        cam_boxes = NuScenesCameraBoxes(
            boxes2d=np.array([ci["bbox"] for _, ci in rows], dtype=np.float64).reshape(-1, 4),
            labels=lab_c,
            camera=cam_idx,
            center_2d=np.array([ci["center_2d"] for _, ci in rows], dtype=np.float64),
            depth=np.array([ci["depth"] for _, ci in rows], dtype=np.float64),
            boxes_cam=b3c,
            instance=match_cam_instances(b3c, lab_c, cam_idx, cameras, sample.boxes, sample.labels),
        )
    else:
        cam_boxes = NuScenesCameraBoxes.empty()
    return frame_of(sample, points, cameras, cam_boxes), stack


_F32_MAX = float(np.finfo(np.float32).max)


def _check_cam_instances(cam_instances: Mapping[str, list[dict[str, Any]]], cameras: list[str]) -> None:
    """Finite numbers (in float32) in the fields of ``cam_instances`` that the seek reads,
    an ordered ``bbox`` and a class index in ``bbox_label_3d`` (a NaN ``bbox`` was refused
    later by the search, naming no file; a label of 50 was an IndexError): ValueError
    naming the camera, the entry and the field (`fnp.data.infos.malformed_entries` adds
    the file)."""
    sizes = {"bbox": 4, "bbox_3d": 7, "center_2d": None, "depth": None}
    for cam in cameras:
        for j, ci in enumerate(cam_instances.get(cam, [])):
            for key, n in sizes.items():
                v = np.asarray(ci[key], dtype=np.float64)
                if n is not None and v.shape != (n,):
                    raise ValueError(
                        f"cam_instances[{cam!r}][{j}]: {key!r} must be {n} numbers, got {ci[key]!r}"
                    )
                # float32 is what the seek computes in: 1e300 is finite here, inf there
                if not (np.isfinite(v).all() and (np.abs(v) <= _F32_MAX).all()):
                    raise ValueError(f"cam_instances[{cam!r}][{j}]: {key!r} is not finite in float32: "
                                     f"{ci[key]!r}")
            lab = ci["bbox_label_3d"]
            if not isinstance(lab, int | np.integer) or isinstance(lab, bool) or not -1 <= lab < len(CLASSES):
                raise ValueError(f"cam_instances[{cam!r}][{j}]: 'bbox_label_3d' must be a class index in "
                                 f"[-1, {len(CLASSES) - 1}], got {lab!r}")
            x1, y1, x2, y2 = np.asarray(ci["bbox"], dtype=np.float64).tolist()
            if x2 < x1 or y2 < y1:
                raise ValueError(f"cam_instances[{cam!r}][{j}]: 'bbox' {ci['bbox']!r} has x2 < x1 or y2 < y1 "
                                 "(expected [x1, y1, x2, y2])")


def frame_of(
    sample: NuScenesSample, points: NDArray[np.float32], cameras: list[Calib], cam_boxes: NuScenesCameraBoxes
) -> NuScenesFrame:
    """The `NuScenesFrame` of ``sample`` (boxes, labels, counts, velocity, poses) with its
    loaded ``points``, camera calibrations and per-camera 2D boxes."""
    return NuScenesFrame(
        token=sample.token,
        points=points,
        cameras=cameras,
        image_paths=[c.image_path for c in sample.cameras],
        boxes=sample.boxes,
        labels=sample.labels,
        num_lidar_pts=sample.num_lidar_pts,
        num_radar_pts=sample.num_radar_pts,
        velocity=sample.velocity,
        cam_boxes=cam_boxes,
        lidar2ego=sample.lidar2ego,
        ego2global=sample.ego2global,
    )


# ---------------------------------------------------------------------------------------------
# devkit


def pose_matrix(translation: Sequence[float], rotation: Sequence[float]) -> NDArray[np.float64]:
    """(4, 4) float64 from a nuScenes translation (m) and (w, x, y, z) quaternion.

    ValueError for a quaternion that is not 4 finite numbers of norm 1 (within
    1e-2; a zero one has no rotation) or a translation that is not 3 finite numbers."""
    q = np.asarray(rotation, dtype=np.float64).reshape(-1)
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.isfinite(q).all() or abs(float(np.linalg.norm(q)) - 1.0) > 1e-2:
        raise ValueError(f"rotation {q.tolist()}: expected a unit quaternion (w, x, y, z)")
    if t.shape != (3,) or not np.isfinite(t).all():
        raise ValueError(f"translation {t.tolist()}: expected 3 finite numbers (m)")
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    R = np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
        ]
    )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def load_devkit_frame(nusc: Any, sample_token: str, version: str = "v1.0-mini") -> NuScenesFrame:
    """Load a keyframe of a full nuScenes dataroot through ``nuscenes-devkit``.

    ``nusc`` is a ``nuscenes.NuScenes`` instance, or a dataroot path, opened as
    ``NuScenes(version, dataroot, verbose=False)``.

    Same result as `fnp.data.infos.load_info_frame`, built the way mmdet3d's converter does:
    ``lidar2cam = inv(cam2ego) @ inv(ego2global(t_cam)) @ ego2global(t_lidar) @ lidar2ego``;
    boxes are annotation centres moved to LIDAR_TOP, ``wlh`` reordered to (l, w, h),
    yaw of the box's +x axis. Velocities are NaN and no 2D boxes are produced
    (the devkit stores none; project ``boxes`` with `fnp.project_boxes` if needed).
    Raises ImportError naming ``nuscenes-devkit`` when it is not installed.
    """
    try:
        from nuscenes import NuScenes
    except ImportError as e:
        raise ImportError(
            "load_devkit_frame needs the 'nuscenes-devkit' package (pip install nuscenes-devkit); "
            "load_info_frame reads mmdetection3d info files without it"
        ) from e
    if isinstance(nusc, str | PathLike):
        nusc = NuScenes(version=version, dataroot=str(nusc), verbose=False)
    sample = nusc.get("sample", sample_token)
    root = Path(nusc.dataroot)

    def sensor(sd_token: str) -> tuple[dict[str, Any], NDArray[np.float64], NDArray[np.float64]]:
        sd = nusc.get("sample_data", sd_token)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        return (
            sd,
            pose_matrix(cs["translation"], cs["rotation"]),
            pose_matrix(pose["translation"], pose["rotation"]),
        )

    lidar_sd, lidar2ego, ego2global = sensor(sample["data"]["LIDAR_TOP"])
    lidar2global = ego2global @ lidar2ego
    points = read_pcd_bin(root / lidar_sd["filename"])

    cameras: list[Calib] = []
    image_paths: list[Path] = []
    for cam in CAMERAS:
        sd, cam2ego, cam_ego2global = sensor(sample["data"][cam])
        K = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])["camera_intrinsic"]
        lidar2cam = np.linalg.inv(cam_ego2global @ cam2ego) @ lidar2global
        w, h = int(sd.get("width") or 0), int(sd.get("height") or 0)
        if w <= 0 or h <= 0:
            w, h = DEFAULT_IMAGE_SIZE
        cameras.append(Calib.from_matrices(K, lidar2cam, w, h, cam))
        image_paths.append(root / sd["filename"])

    global2lidar = np.linalg.inv(lidar2global)
    rows = []
    labels = []
    n_lidar = []
    n_radar = []
    for ann_token in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_token)
        T = global2lidar @ pose_matrix(ann["translation"], ann["rotation"])
        w, length, h = ann["size"]
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        rows.append([*T[:3, 3], length, w, h, yaw])
        name = NUSC_CATEGORY_TO_CLASS.get(ann["category_name"])
        labels.append(CLASSES.index(name) if name is not None else -1)
        n_lidar.append(ann["num_lidar_pts"])
        n_radar.append(ann["num_radar_pts"])
    m = len(rows)
    return NuScenesFrame(
        token=sample_token,
        points=points,
        cameras=cameras,
        image_paths=image_paths,
        boxes=np.array(rows, dtype=np.float64).reshape(-1, 7),
        labels=np.array(labels, dtype=np.int64),
        num_lidar_pts=np.array(n_lidar, dtype=np.int64),
        num_radar_pts=np.array(n_radar, dtype=np.int64),
        velocity=np.full((m, 2), np.nan),
        cam_boxes=NuScenesCameraBoxes.empty(),
        lidar2ego=lidar2ego,
        ego2global=ego2global,
    )
