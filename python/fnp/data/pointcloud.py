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

import mmap as _mmap
import os
import stat
from os import PathLike

import numpy as np
from numpy.typing import NDArray

__all__ = ["read_points_bin"]

FLOAT_BYTES = 4
_WILLNEED = getattr(_mmap, "MADV_WILLNEED", None)


def read_points_bin(
    path: str | PathLike[str], num_features: int, what: str = "point cloud", mmap: bool = False
) -> NDArray[np.float32]:
    """Read a headerless float32 point file -> (N, num_features) float32.

    Args:
        path: the ``.bin`` file.
        num_features: floats per point (4 for KITTI, 5 for nuScenes).
        what: how the file is named in errors (``"KITTI point cloud"``).
        mmap: map the file instead of reading it: a read-only array over the page
            cache, with no copy and no fresh memory to fault in (``fnp seek`` reads
            each scan once, in the Rust core); the kernel is asked to read the
            file ahead (``MADV_WILLNEED``) so that a scan not yet cached arrives
            while earlier frames are sought. The file must not be truncated
            while the array is alive (the process would get SIGBUS), as with
            any memory map, and each mapped array holds one file descriptor
            until it is freed (Python's ``mmap`` keeps a duplicate): map the
            frames being processed, not a whole dataset at once. An empty file
            is read, not mapped.

    Raises:
        FileNotFoundError: naming the path when it is not a file.
        ValueError: naming the path, its size in bytes and the record size when the
            size is not a whole number of ``4 * num_features``-byte points.
    """
    if num_features < 1:
        raise ValueError(f"num_features: expected >= 1, got {num_features}")
    p = os.fspath(path)
    try:
        fd = os.open(p, os.O_RDONLY)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {p}") from None
    except IsADirectoryError:
        raise FileNotFoundError(f"{what} not found: {p} (a folder)") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileNotFoundError(f"{what} not found: {p} (not a regular file)")
        record = FLOAT_BYTES * num_features
        size = st.st_size
        if size % record:
            raise ValueError(
                f"{p}: {size} bytes is not a whole number of {record}-byte points "
                f"({num_features} float32 each): {size // record} points and {size % record} "
                "bytes left over (truncated or not this format)"
            )
        if mmap and size:
            m = _mmap.mmap(fd, size, access=_mmap.ACCESS_READ)
            if _WILLNEED is not None:
                # start reading a file not in the page cache now, in the background: the
                # pages are touched later, by the search, which should not wait for the disk
                m.madvise(_WILLNEED)
            raw = np.frombuffer(m, dtype="<f4")
        else:
            with os.fdopen(os.dup(fd), "rb") as f:
                raw = np.fromfile(f, dtype="<f4")
            if raw.size * FLOAT_BYTES != size:  # the file changed between stat and read
                raise ValueError(f"{p}: read {raw.size * FLOAT_BYTES} bytes, expected {size}")
    finally:
        os.close(fd)
    return raw.reshape(-1, num_features).astype(np.float32, copy=False)
