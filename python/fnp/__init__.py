"""fnp: Find n' Propagate, open-vocabulary 3D boxes from 2D detections and LiDAR.

Conventions (the same everywhere in fnp):

* points: (N, 3+C) float, LiDAR frame, metres; extra channels are carried along.
* boxes: (M, 7) ``[x, y, z, dx, dy, dz, heading]`` in the LiDAR frame
  (OpenPCDet): (x, y, z) is the box centre, dx the length along the heading,
  dy the width, dz the height; heading about +z from +x, counter-clockwise.
* corners: (M, 8, 3), OpenPCDet's order::

        7 -------- 4
       /|         /|
      6 -------- 5 .
      | |        | |
      . 3 -------- 0
      |/         |/
      2 -------- 1

  0-3 is the bottom face, 4-7 the top; 0 = (+dx/2, +dy/2, -dz/2) in the box
  frame, 1 = (+, -, -), 2 = (-, -, -), 3 = (-, +, -).
* 2D boxes: (K, 4) ``[x1, y1, x2, y2]`` pixels.
* float32 and float64 inputs are both accepted; float32 is the zero-copy path.
  Counts and indices are int64.

``import fnp`` never imports torch.
"""

import fnp._numpy_first  # noqa: F401  (first: numpy under a Ctrl-C guard, see that module)
from fnp._core import (
    __version__,
    box_corners,
    iou_2d,
    iou_2d_pairs,
    iou_3d,
    iou_bev,
    nms_2d,
    nms_bev,
    num_threads,
    points_in_boxes,
    points_in_boxes_indices,
    simd_isa,
)
from fnp._core import set_num_threads as _set_num_threads
from fnp.boxset import BoxSet, Source
from fnp.calib import Calib
from fnp.geometry import crop_frustum, project_boxes, project_points
from fnp.memory import BankConfig, MemoryBank
from fnp.seeker import SeekerConfig, SeekResult, seek, seek_frames
from fnp.selftrain import merge_pseudo_labels
from fnp.simulate import DropConfig, PasteConfig, PropagatorConfig, drop_points, paste_objects, propagate


def set_num_threads(n: int) -> None:
    """Use ``n`` threads from now on (0 restores the default). ``n`` must be an
    integer (not a bool) in [0, 4096]: anything else is a ValueError (TypeError
    for a non-integer), never an OverflowError from the conversion to C
    (``fnp._core.set_num_threads`` checks the same, with the same messages)."""
    import operator

    if isinstance(n, bool):
        raise TypeError(f"n: expected an integer thread count, got {n!r} (bool)")
    try:
        k = operator.index(n)
    except TypeError:
        raise TypeError(f"n: expected an integer thread count, got {n!r} ({type(n).__name__})") from None
    if not 0 <= k <= 4096:
        raise ValueError(f"n: expected a thread count in [0, 4096] (0 = default), got {k}")
    _set_num_threads(k)


__all__ = [
    "BankConfig",
    "BoxSet",
    "Calib",
    "DropConfig",
    "MemoryBank",
    "PasteConfig",
    "PropagatorConfig",
    "SeekResult",
    "SeekerConfig",
    "Source",
    "__version__",
    "box_corners",
    "crop_frustum",
    "drop_points",
    "iou_2d",
    "iou_2d_pairs",
    "iou_3d",
    "iou_bev",
    "nms_2d",
    "merge_pseudo_labels",
    "nms_bev",
    "num_threads",
    "paste_objects",
    "points_in_boxes",
    "points_in_boxes_indices",
    "project_boxes",
    "project_points",
    "propagate",
    "seek",
    "seek_frames",
    "set_num_threads",
    "simd_isa",
]
