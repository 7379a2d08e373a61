"""Raw float32 point-cloud files (KITTI ``velodyne/*.bin``, nuScenes ``*.pcd.bin``).

Both formats are bare little-endian float32 records with no header: KITTI has 4
floats per point ``(x, y, z, reflectance)``, nuScenes 5 ``(x, y, z, intensity,
ring)``. The only integrity check such a file allows is its size, so it is
checked in **bytes**: a size that is not a whole number of records means a
truncated or foreign file and is an error. Counting floats instead would let
trailing bytes through (``np.fromfile`` drops a partial float), e.g. a KITTI file
of 1 000 003 bytes would read as 62 500 points.
"""

from __future__ import annotations

import os
from os import PathLike
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["read_points_bin"]

FLOAT_BYTES = 4


def read_points_bin(
    path: str | PathLike[str], num_features: int, what: str = "point cloud"
) -> NDArray[np.float32]:
    """Read a headerless float32 point file -> (N, num_features) float32.

    Args:
        path: the ``.bin`` file.
        num_features: floats per point (4 for KITTI, 5 for nuScenes).
        what: how the file is named in errors (``"KITTI point cloud"``).

    Raises:
        FileNotFoundError: naming the path when it is not a file.
        ValueError: naming the path, its size in bytes and the record size when the
            size is not a whole number of ``4 * num_features``-byte points.
    """
    if num_features < 1:
        raise ValueError(f"num_features: expected >= 1, got {num_features}")
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what} not found: {p}")
    record = FLOAT_BYTES * num_features
    size = os.stat(p).st_size
    if size % record:
        raise ValueError(
            f"{p}: {size} bytes is not a whole number of {record}-byte points "
            f"({num_features} float32 each): {size // record} points and {size % record} "
            "bytes left over (truncated or not this format)"
        )
    raw = np.fromfile(p, dtype="<f4")
    if raw.size * FLOAT_BYTES != size:  # the file changed between stat and read
        raise ValueError(f"{p}: read {raw.size * FLOAT_BYTES} bytes, expected {size}")
    return raw.reshape(-1, num_features).astype(np.float32, copy=False)
