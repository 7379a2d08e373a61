"""nuScenes keyframes: from an mmdetection3d v1.x info file, or from a devkit dataroot.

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

import json
import pickle
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.calib import Calib
from fnp.io import read_text

__all__ = [
    "CAMERAS",
    "CLASSES",
    "NuScenesCameraBoxes",
    "NuScenesFrame",
    "jpeg_size",
    "load_devkit_frame",
    "load_info_frame",
    "match_cam_instances",
    "read_pcd_bin",
]

StrPath = str | PathLike[str]

# fnp's camera order (mmdet3d v1.x info files and OpenPCDet use the same order)
CAMERAS = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)  # fmt: skip
# the 10 detection classes with mmdet3d's ids (metainfo.categories); -1 = not a detection class
CLASSES = (
    "car", "truck", "trailer", "bus", "construction_vehicle",
    "bicycle", "motorcycle", "pedestrian", "traffic_cone", "barrier",
)  # fmt: skip
DEFAULT_IMAGE_SIZE = (1600, 900)

# nuScenes category -> detection class (mmdet3d NuScenesDataset.NameMapping / devkit
# eval/detection/utils.category_to_detection_name); anything else is -1
_CATEGORY_TO_CLASS = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}


# ---------------------------------------------------------------------------------------------
# files


def read_pcd_bin(path: StrPath, num_features: int = 5) -> NDArray[np.float32]:
    """Read a nuScenes ``.pcd.bin`` -> (N, 5) float32 ``(x, y, z, intensity, ring)``.

    Raises FileNotFoundError naming the path, ValueError for a truncated file.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"nuScenes point cloud not found: {p}")
    raw = np.fromfile(p, dtype="<f4")
    if raw.size % num_features:
        raise ValueError(
            f"{p}: {raw.size * 4} bytes is not a whole number of {num_features * 4}-byte points"
        )
    return raw.reshape(-1, num_features).astype(np.float32, copy=False)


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


def _load_info(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"mmdetection3d info file not found: {path}")
    if path.suffix == ".json":
        try:
            info = json.loads(read_text(path))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON (truncated or corrupt?): {e}") from None
    else:
        with path.open("rb") as f:
            try:
                # Unpickling runs code named by the file: .pkl infos must come from a
                # trusted source (the format requires pickle; prefer the .json form).
                info = pickle.load(f)  # noqa: S301
            except Exception as e:  # a corrupt pickle can raise almost anything
                raise ValueError(
                    f"{path}: cannot read the pickled info file (truncated or corrupt?): "
                    f"{type(e).__name__}: {e}"
                ) from None
    if not isinstance(info, dict) or not isinstance(info.get("data_list"), list):
        raise ValueError(f"{path}: expected an mmdetection3d v1.x info dict with a 'data_list' list")
    return info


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


def load_info_frame(
    info_path: StrPath, index: int = 0, data_root: StrPath | None = None
) -> NuScenesFrame:
    """Load keyframe ``index`` of an mmdetection3d v1.x nuScenes info file (.pkl or .json).

    Paths are resolved as ``<data_root>/samples/<SENSOR>/<file>`` with ``data_root``
    defaulting to the info file's folder. Image sizes come from the JPEG headers,
    1600x900 when an image is missing. Raises FileNotFoundError naming a missing
    info or point-cloud file, and ValueError naming the info file and the sample
    for a corrupt file or a malformed entry (a missing key, a wrong type).
    """
    ip = Path(info_path)
    try:
        return _load_info_frame(ip, index, data_root)
    except (KeyError, TypeError, AttributeError, OverflowError) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise ValueError(f"{ip}: sample {index}: malformed info entry ({what})") from e
    except ValueError as e:
        if str(ip) in str(e):
            raise
        # numpy's own ("setting an array element with a sequence") or a calib check:
        # say which info file and sample it came from
        raise ValueError(f"{ip}: sample {index}: {e}") from e


def _check_labels(ip: Path, index: int, what: str, labels: NDArray[np.int64]) -> None:
    """Class indices must be -1 (ignore) or index `CLASSES`; anything else is a corrupt file."""
    bad = (labels < -1) | (labels >= len(CLASSES))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{ip}: sample {index}: {what} row {row}: bbox_label_3d {int(labels[row])} "
                         f"is not -1 or a class index 0..{len(CLASSES) - 1}")  # fmt: skip


def _load_info_frame(ip: Path, index: int, data_root: StrPath | None) -> NuScenesFrame:
    info = _load_info(ip)
    root = Path(data_root) if data_root is not None else ip.parent
    data_list = info["data_list"]
    if not 0 <= index < len(data_list):
        raise IndexError(f"{ip}: index {index} out of range for {len(data_list)} samples")
    d = data_list[index]
    cats: Mapping[str, int] = info.get("metainfo", {}).get("categories", {})
    if cats and tuple(sorted(cats, key=lambda k: cats[k])) != CLASSES:
        raise ValueError(f"{ip}: metainfo.categories {dict(cats)} differ from fnp's {CLASSES}")

    lidar = d["lidar_points"]
    points = read_pcd_bin(root / "samples" / "LIDAR_TOP" / Path(lidar["lidar_path"]).name)

    cameras: list[Calib] = []
    image_paths: list[Path] = []
    for cam in CAMERAS:
        im = d["images"][cam]
        path = root / "samples" / cam / Path(im["img_path"]).name
        w, h = _image_size(path)
        cameras.append(Calib.from_matrices(im["cam2img"], im["lidar2cam"], w, h, cam))
        image_paths.append(path)

    inst = d.get("instances", [])
    boxes = np.array([i["bbox_3d"] for i in inst], dtype=np.float64).reshape(-1, 7)
    labels = np.array([i["bbox_label_3d"] for i in inst], dtype=np.int64)
    _check_labels(ip, index, "instances", labels)
    n_lidar = np.array([i.get("num_lidar_pts", -1) for i in inst], dtype=np.int64)
    n_radar = np.array([i.get("num_radar_pts", -1) for i in inst], dtype=np.int64)
    vel = np.array([i.get("velocity", [np.nan, np.nan]) for i in inst], dtype=np.float64).reshape(
        -1, 2
    )

    rows: list[tuple[int, dict[str, Any]]] = [
        (c, ci) for c, cam in enumerate(CAMERAS) for ci in d.get("cam_instances", {}).get(cam, [])
    ]
    if rows:
        b3c = np.array([ci["bbox_3d"] for _, ci in rows], dtype=np.float64).reshape(-1, 7)
        lab_c = np.array([ci["bbox_label_3d"] for _, ci in rows], dtype=np.int64)
        _check_labels(ip, index, "cam_instances", lab_c)
        cam_idx = np.array([c for c, _ in rows], dtype=np.int64)
        cam_boxes = NuScenesCameraBoxes(
            boxes2d=np.array([ci["bbox"] for _, ci in rows], dtype=np.float64).reshape(-1, 4),
            labels=lab_c,
            camera=cam_idx,
            center_2d=np.array([ci["center_2d"] for _, ci in rows], dtype=np.float64),
            depth=np.array([ci["depth"] for _, ci in rows], dtype=np.float64),
            boxes_cam=b3c,
            instance=match_cam_instances(b3c, lab_c, cam_idx, cameras, boxes, labels),
        )
    else:
        cam_boxes = NuScenesCameraBoxes.empty()

    return NuScenesFrame(
        token=str(d.get("token", "")),
        points=points,
        cameras=cameras,
        image_paths=image_paths,
        boxes=boxes,
        labels=labels,
        num_lidar_pts=n_lidar,
        num_radar_pts=n_radar,
        velocity=vel,
        cam_boxes=cam_boxes,
        lidar2ego=np.array(lidar["lidar2ego"], dtype=np.float64),
        ego2global=np.array(d["ego2global"], dtype=np.float64),
    )


# ---------------------------------------------------------------------------------------------
# devkit


def _pose(translation: Sequence[float], rotation: Sequence[float]) -> NDArray[np.float64]:
    """(4, 4) from a nuScenes translation and (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in rotation)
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
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def load_devkit_frame(nusc: Any, sample_token: str, version: str = "v1.0-mini") -> NuScenesFrame:
    """Load a keyframe of a full nuScenes dataroot through ``nuscenes-devkit``.

    ``nusc`` is a ``nuscenes.NuScenes`` instance, or a dataroot path, opened as
    ``NuScenes(version, dataroot, verbose=False)``.

    Same result as `load_info_frame`, built the way mmdet3d's converter does:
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
            _pose(cs["translation"], cs["rotation"]),
            _pose(pose["translation"], pose["rotation"]),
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
        T = global2lidar @ _pose(ann["translation"], ann["rotation"])
        w, length, h = ann["size"]
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        rows.append([*T[:3, 3], length, w, h, yaw])
        name = _CATEGORY_TO_CLASS.get(ann["category_name"])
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
