"""Readers for real driving data: KITTI 3D-object files and mmdetection3d nuScenes infos.

* `fnp.data.kitti`: ``read_velodyne``, ``read_calib``, ``read_labels``, ``load_frame``,
  ``list_frames``, the label <-> LiDAR box conversion and a KITTI result writer.
* `fnp.data.infos`: ``load_info_frame`` (one keyframe of an mmdetection3d / OpenPCDet
  nuScenes info file: points, 6 cameras, GT boxes, per-camera 2D boxes);
  `fnp.data.nuscenes`: the samples, frames and ``load_devkit_frame`` (needs
  ``nuscenes-devkit``); `fnp.data.devkit`: devkit dataroots read from their tables.

Everything returns fnp conventions: LiDAR points (N, 3+C) float32, boxes (M, 7)
``[x, y, z, dx, dy, dz, heading]`` with z at the gravity centre, cameras as `fnp.Calib`.
"""

from fnp.data import kitti, nuscenes
from fnp.data.kitti import KittiCalib, KittiFrame, KittiLabels
from fnp.data.nuscenes import NuScenesFrame

__all__ = ["KittiCalib", "KittiFrame", "KittiLabels", "NuScenesFrame", "kitti", "nuscenes"]
