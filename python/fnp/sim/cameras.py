"""Camera rigs in the simulator's LiDAR frame (x forward, y left, z up).

Camera frame: x right, y down, z forward (OpenCV / KITTI). A camera with yaw
``psi`` (rad, counter-clockwise about +z, so positive = to the left) looks along
``(cos psi, sin psi, 0)``; its rows of ``lidar_to_cam`` are right =
``(sin psi, -cos psi, 0)``, down = ``(0, 0, -1)``, forward.

* KITTI: one front camera (image_2), 1242 x 375, f = 721.54, c = (609.56, 172.85),
  centre 0.27 m forward of and 0.08 m below the LiDAR.
* nuScenes: six 1600 x 900 cameras, f = 1266.4 (CAM_BACK 809.2), c = (800, 450),
  centres 0.5 m out along their yaw and 0.3 m below the LiDAR. In this y-left
  frame the *left* cameras have positive yaw: CAM_FRONT 0, CAM_FRONT_RIGHT -55,
  CAM_FRONT_LEFT +55, CAM_BACK 180, CAM_BACK_LEFT +110, CAM_BACK_RIGHT -110 deg.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fnp.calib import Calib

__all__ = ["NUSCENES_CAMERAS", "camera_centre", "kitti_cameras", "nuscenes_cameras", "pixel_rays"]

# (name, yaw deg, focal px) in nuScenes' camera order
NUSCENES_CAMERAS: tuple[tuple[str, float, float], ...] = (
    ("CAM_FRONT", 0.0, 1266.4),
    ("CAM_FRONT_RIGHT", -55.0, 1266.4),
    ("CAM_FRONT_LEFT", 55.0, 1266.4),
    ("CAM_BACK", 180.0, 809.2),
    ("CAM_BACK_LEFT", 110.0, 1266.4),
    ("CAM_BACK_RIGHT", -110.0, 1266.4),
)


def _calib(yaw: float, centre: tuple[float, float, float], f: float, cu: float, cv: float,
           width: int, height: int, name: str) -> Calib:
    cy, sy = math.cos(yaw), math.sin(yaw)
    rot = np.array([[sy, -cy, 0.0], [0.0, 0.0, -1.0], [cy, sy, 0.0]])
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = -rot @ np.asarray(centre, np.float64)
    k = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
    return Calib(k, t, width, height, name)


def kitti_cameras() -> list[Calib]:
    """[image_2]: the KITTI front colour camera."""
    return [_calib(0.0, (0.27, 0.0, -0.08), 721.54, 609.56, 172.85, 1242, 375, "image_2")]


def nuscenes_cameras() -> list[Calib]:
    """The six nuScenes cameras, in `NUSCENES_CAMERAS` order."""
    out = []
    for name, yaw_deg, f in NUSCENES_CAMERAS:
        yaw = math.radians(yaw_deg)
        centre = (0.5 * math.cos(yaw), 0.5 * math.sin(yaw), -0.3)
        out.append(_calib(yaw, centre, f, 800.0, 450.0, 1600, 900, name))
    return out


def camera_centre(calib: Calib) -> NDArray[np.float64]:
    """(3,) camera centre in the LiDAR frame (m)."""
    return np.asarray(calib.cam_to_lidar[:3, 3], np.float64)


def pixel_rays(calib: Calib, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels (u, v) (any equal shape) -> unit ray directions (..., 3) in the LiDAR frame."""
    cam = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(calib.K).T
    d = cam @ calib.cam_to_lidar[:3, :3].T
    return np.asarray(d / np.linalg.norm(d, axis=-1, keepdims=True))
