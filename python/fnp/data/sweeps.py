"""Multi-sweep nuScenes point clouds: previous LiDAR sweeps moved into the keyframe.

A nuScenes keyframe cloud (~35k points at 20 Hz) is sparse; detectors trained in
OpenPCDet and mmdetection3d stack the previous sweeps (the authors use 10, i.e.
the keyframe + 9) after moving each into the keyframe's LIDAR_TOP frame, and add
a time-lag channel so a network can tell old points from new ones.

`Sweep` is one previous sweep as the info formats describe it, reduced to what
the stacking needs: the file, the 4x4 transform *sweep LiDAR -> keyframe LiDAR*
and the time lag ``t_key - t_sweep >= 0`` in seconds. The info readers build it
from

* OpenPCDet: ``transform_matrix`` (= ref_from_car . car_from_global .
  global_from_car . car_from_current; None means the keyframe itself) and
  ``time_lag`` (s);
* mmdetection3d 0.x: ``sensor2lidar_rotation`` R and ``_translation`` T
  (p_key = R p + T) and the timestamps in microseconds;
* mmdetection3d v1.x: the chain ``inv(lidar2ego_key) inv(ego2global_key)
  ego2global_sweep lidar2ego_sweep`` of the float64 poses the info stores, or
  ``inv(lidar2sensor)`` when a pose is missing (mmdetection3d's own v1.x loader
  applies ``lidar2sensor`` with a mis-rotated translation, issue #3054; fnp uses
  the inverse), timestamps in seconds.

`stack_sweeps` reads the files, drops each sweep's points within 1 m of its own
sensor in x and y (the ego vehicle's roof returns, as both frameworks do),
applies the transform and returns ``(N, 5) [x, y, z, intensity, time_lag]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fnp.calib import RIGID_TOLERANCE, rotation_error
from fnp.data.pointcloud import read_points_bin

__all__ = ["Sweep", "SweepStack", "absent_sweeps", "stack_sweeps"]

NUSCENES_FEATURES = 5  # x, y, z, intensity, ring in the .pcd.bin files


#: How far (s) a sweep may be from its keyframe: nuScenes sweeps are 0.05 s apart and
#: a 10-sweep stack spans 0.5 s; a lag of hours is a broken timestamp.
MAX_TIME_LAG = 60.0


@dataclass(frozen=True, eq=False)
class Sweep:
    """One previous LiDAR sweep of a keyframe.

    Attributes:
        path: the ``.pcd.bin`` file (resolved against the data root).
        sensor2lidar: (4, 4) float64, sweep LiDAR frame -> keyframe LiDAR frame.
        time_lag: keyframe time minus sweep time, seconds (>= 0).
    """

    path: Path
    sensor2lidar: NDArray[np.float64]
    time_lag: float

    def __post_init__(self) -> None:
        t = np.asarray(self.sensor2lidar, dtype=np.float64)
        if t.shape != (4, 4) or not np.isfinite(t).all():
            raise ValueError(f"sweep {self.path}: sensor2lidar must be a finite (4, 4), got {t.shape}")
        # the same rule as a keyframe's transforms: rigid (a proper rotation, no scale
        # or reflection, last row 0 0 0 1); a scaled ego2global or a reflected
        # lidar2ego of a sweep would move its points anywhere
        off, det = rotation_error(t[:3, :3])
        if off > RIGID_TOLERANCE or det <= 0 or not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise ValueError(f"sweep {self.path}: sensor2lidar is not a rigid transform (its rotation "
                             "part is scaled, reflected or not a rotation)")
        object.__setattr__(self, "sensor2lidar", t)
        if not np.isfinite(self.time_lag) or abs(self.time_lag) > MAX_TIME_LAG:
            raise ValueError(f"sweep {self.path}: time_lag must be finite and within {MAX_TIME_LAG:g} s of "
                             f"the keyframe, got {self.time_lag}")


@dataclass(frozen=True)
class SweepStack:
    """The result of `stack_sweeps`.

    Attributes:
        points: (N, 5) float32 ``[x, y, z, intensity, time_lag]`` in the keyframe's
            LiDAR frame (metres, seconds; the keyframe's own points have lag 0).
        used: how many previous sweeps were stacked.
        missing: the sweep files that were not found (only with ``skip_missing``).
        duplicates: sweeps skipped because their file was already stacked (OpenPCDet
            pads a short chain by repeating its last sweep or the keyframe).
    """

    points: NDArray[np.float32]
    used: int
    missing: tuple[Path, ...]
    duplicates: int


def _walk(key_path: Path | None, sweeps: Sequence[Sweep], n: int,
          skip_missing: bool) -> tuple[list[Sweep], list[Path], int]:
    """The sweeps `stack_sweeps` reads (its ``n`` first previous ones, a file listed twice or
    the keyframe's own once), the absent files it skips with ``skip_missing`` (one ``stat``
    each; without it an absent file is read, and its error names it), and the duplicates."""
    seen: set[Path] = {Path(key_path)} if key_path is not None else set()
    read: list[Sweep] = []
    missing: list[Path] = []
    dups = 0
    for sw in sweeps:
        if len(read) >= n:
            break
        if sw.path in seen:
            dups += 1
            continue
        seen.add(sw.path)
        if skip_missing and not sw.path.is_file():
            missing.append(sw.path)
            continue
        read.append(sw)
    return read, missing, dups


def absent_sweeps(key_path: Path | None, sweeps: Sequence[Sweep], n: int) -> list[Path]:
    """The sweep files `stack_sweeps` with ``skip_missing`` would skip for this sample,
    found without reading any: one ``stat`` per file. For a run to say up front what it
    will skip."""
    return _walk(key_path, sweeps, n, skip_missing=True)[1]


def stack_sweeps(
    key_points: NDArray[np.float32],
    key_path: Path | None,
    sweeps: Sequence[Sweep],
    n: int,
    skip_missing: bool = False,
    close_radius: float = 1.0,
) -> SweepStack:
    """The keyframe plus its ``n`` first (most recent) previous sweeps, in its frame.

    Args:
        key_points: (N0, >= 4) keyframe points (x, y, z, intensity, ...).
        key_path: the keyframe's file (a sweep naming the same file is a duplicate).
        sweeps: the sample's sweeps, most recent first (as both formats list them).
        n: previous sweeps to stack (the authors use 9 + the keyframe = "10 sweeps").
        skip_missing: a sweep file that does not exist is skipped and reported in
            ``missing`` instead of raising FileNotFoundError naming it.
        close_radius: points of a sweep with ``|x| < r and |y| < r`` in its own frame
            are dropped (0 keeps all).

    Fewer than ``n`` listed sweeps stack what there is (``used`` says how many).
    """
    if n < 0:
        raise ValueError(f"sweeps: expected n >= 0, got {n}")
    kp = np.asarray(key_points, dtype=np.float32)
    if kp.ndim != 2 or kp.shape[1] < 4:
        raise ValueError(f"key_points: expected (N, >= 4), got {kp.shape}")
    parts = [np.concatenate([kp[:, :4], np.zeros((len(kp), 1), np.float32)], axis=1)]
    read, missing, dups = _walk(key_path, sweeps, n, skip_missing)
    for sw in read:
        try:
            pts = read_points_bin(sw.path, NUSCENES_FEATURES, "nuScenes sweep point cloud")
        except FileNotFoundError as e:
            raise FileNotFoundError(
                f"{e} (listed in the sample's sweeps; fnp seek, train, predict, relabel and export skip "
                "and count missing sweeps with --skip-missing)"
            ) from None
        if close_radius > 0:
            far = ~((np.abs(pts[:, 0]) < close_radius) & (np.abs(pts[:, 1]) < close_radius))
            pts = pts[far]
        T = sw.sensor2lidar
        xyz = pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        lag = np.full((len(pts), 1), sw.time_lag, np.float32)
        parts.append(np.concatenate([xyz.astype(np.float32), pts[:, 3:4], lag], axis=1))
    return SweepStack(np.concatenate(parts, axis=0), len(read), tuple(missing), dups)
