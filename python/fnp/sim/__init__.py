"""fnp.sim: a synthetic urban benchmark generator (numpy only).

A frame is a procedurally generated street scene (`fnp.sim.scene`), one sweep of
a ray-cast spinning LiDAR (`fnp.sim.lidar`), a camera rig
(`fnp.sim.cameras`) and the output of a simulated open-vocabulary 2D detector
(`fnp.sim.detector`), with the GT 3D boxes and per-point object labels.

Frame: LiDAR frame, x forward, y left, z up, metres (KITTI's Velodyne frame;
used for the nuScenes profile too, with its cameras built in the same frame).
Boxes: (M, 7) ``[x, y, z, dx, dy, dz, heading]``, z = box centre (OpenPCDet).

Determinism: ``make_frame(seed, ...)`` uses only generators
``np.random.default_rng([seed, stream])`` (stream 1 scene, 2 LiDAR, 3
detector), so the same seed gives identical arrays and changing the detector
config leaves scene and points unchanged.

Example::

    from fnp.sim import make_frame
    fr = make_frame(0, "nuscenes")
    fr.points            # (N, 4) float32 x, y, z, intensity
    fr.boxes, fr.names   # GT
    fr.detections.boxes2d, fr.detections.cameras   # 2D boxes per camera
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

import fnp
from fnp.calib import Calib
from fnp.sim.cameras import kitti_cameras, nuscenes_cameras
from fnp.sim.detector import Detections, DetectorConfig, detect
from fnp.sim.lidar import KITTI_HDL64, NUSCENES_HDL32, PROFILES, LidarProfile, scan
from fnp.sim.scene import CLASS_SIZES, CLASSES, KITTI_NAMES, Scene, SceneConfig, make_scene

__all__ = [
    "CLASSES",
    "CLASS_SIZES",
    "KITTI_HDL64",
    "KITTI_NAMES",
    "NUSCENES_HDL32",
    "PROFILES",
    "DetectorConfig",
    "Detections",
    "LidarProfile",
    "Scene",
    "SceneConfig",
    "SimFrame",
    "detect",
    "fov_mask",
    "kitti_cameras",
    "make_frame",
    "make_frames",
    "make_scene",
    "nuscenes_cameras",
    "scan",
]

Profile = Literal["nuscenes", "kitti"]


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One synthetic frame.

    Attributes:
        seed: the frame's seed; profile: "nuscenes" or "kitti".
        points: (N, 4) float32 ``(x, y, z, intensity)``, LiDAR frame (m);
            intensity in [0, 1] (kitti) or [0, 255] (nuscenes).
        point_labels: (N,) int64 object index per point, -1 background.
        boxes: (M, 7) float32 GT boxes (OpenPCDet convention).
        names: M nuScenes class names (`CLASSES`; `KITTI_NAMES` maps to KITTI).
        cameras: the rig, list of `fnp.Calib` (1 for kitti, 6 for nuscenes).
        detections: simulated 2D detections (`Detections`).
        num_points: (M,) int64 LiDAR points labelled with each object.
        scene: the generated `Scene` (primitives, ground, clutter).
    """

    seed: int
    profile: str
    points: NDArray[np.float32]
    point_labels: NDArray[np.int64]
    boxes: NDArray[np.float32]
    names: list[str]
    cameras: list[Calib]
    detections: Detections
    num_points: NDArray[np.int64]
    scene: Scene


def make_frame(seed: int, profile: Profile = "nuscenes", config: SceneConfig | None = None,
               detector: DetectorConfig | None = None, lidar: LidarProfile | None = None
               ) -> SimFrame:
    """Generate the frame of ``seed`` for ``profile`` ("nuscenes" or "kitti").

    ``config`` / ``detector`` / ``lidar`` default to the profile's presets
    (`SceneConfig.nuscenes()` / `.kitti()`, `DetectorConfig()`, `NUSCENES_HDL32`
    / `KITTI_HDL64`).
    """
    if profile not in PROFILES:
        raise ValueError(f"profile: expected 'nuscenes' or 'kitti', got {profile!r}")
    lid = lidar if lidar is not None else PROFILES[profile]
    if config is None:
        config = SceneConfig.kitti() if profile == "kitti" else SceneConfig.nuscenes()
    scene = make_scene(np.random.default_rng([seed, 1]), config)
    sweep = scan(scene, lid, np.random.default_rng([seed, 2]))
    cams = kitti_cameras() if profile == "kitti" else nuscenes_cameras()
    dets = detect(scene, cams, np.random.default_rng([seed, 3]), detector)
    m = len(scene.boxes)
    counts = np.bincount(sweep.labels[sweep.labels >= 0], minlength=m).astype(np.int64)
    return SimFrame(
        seed=seed,
        profile=profile,
        points=sweep.points,
        point_labels=sweep.labels,
        boxes=scene.boxes.astype(np.float32),
        names=list(scene.names),
        cameras=cams,
        detections=dets,
        num_points=counts,
        scene=scene,
    )


def make_frames(n: int, seed: int = 0, profile: Profile = "nuscenes",
                config: SceneConfig | None = None, detector: DetectorConfig | None = None
                ) -> list[SimFrame]:
    """``n`` frames with seeds ``seed, seed + 1, ...``."""
    return [make_frame(seed + i, profile, config, detector) for i in range(n)]


def fov_mask(frame: SimFrame, min_depth: float = 0.5) -> NDArray[np.bool_]:
    """(M,) True where the GT box centre projects inside at least one camera image
    with camera depth > ``min_depth`` (m): KITTI-style "labelled" objects."""
    m = len(frame.boxes)
    out = np.zeros(m, bool)
    for cal in frame.cameras:
        uvd = fnp.project_points(frame.boxes[:, :3], cal)
        with np.errstate(invalid="ignore"):
            out |= ((uvd[:, 2] > min_depth) & (uvd[:, 0] >= 0) & (uvd[:, 0] < cal.width)
                    & (uvd[:, 1] >= 0) & (uvd[:, 1] < cal.height))
    return out
