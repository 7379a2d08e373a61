"""fnp's own numpy references: the benchmark workloads, reference kernels and a greedy seeker.

An adapted copy of the project's performance-research script (``perf_reference.py``, the
source of the figures in docs/performance.md), kept in the repository so that a clone runs
the parity tests (tests/test_seek_parity.py) and the benchmarks (benches/bench_kernels.py,
benches/bench_threads.py) without anything beside it. Only the workloads, the numpy / shapely
reference kernels and the numpy seeker are kept; the timing harness, the torch references
and the C microkernels that measured the machine's limits are not (their figures are in
docs/performance.md). The numerical behaviour is unchanged, bit for bit: same seeds, same
arrays, same chosen boxes.

Import it with ``benches/`` on ``sys.path`` (``import reference as pr``); the benchmark
scripts have it there already, the tests put it there.

Modules: `reference.workloads` (frames and kernel inputs), `reference.kernels` (numpy
kernels), `reference.seeker` (`SeekParams`, `seek_frame_numpy`), `reference.freespace`
(the Python prototype of the seeker's free-space re-ranking, rust/seek/freespace.rs, used by
the seek benches' "fixed + refit (Python)" method).
"""

from .kernels import (
    F32,
    bev_iou_numpy,
    bev_overlap_numpy,
    boxes_to_corners,
    frustum_crop_numpy,
    iou2d_paired_numpy,
    iou3d_from_bev_overlap,
    iou3d_numpy,
    points_in_boxes_count_numpy,
    project_iou_numpy,
    project_rects_numpy,
    shapely_refs,
)
from .seeker import SeekParams, fnp_knobs, seek_candidates, seek_frame_numpy
from .workloads import (
    FRAMES,
    KITTI,
    KITTI_ANCHORS,
    KITTI_CLASSES,
    NUSC1,
    NUSC10,
    NUSC_ANCHORS,
    NUSC_CLASSES,
    Camera,
    Frame,
    FrameSpec,
    make_bev_boxes,
    make_cameras,
    make_frame,
    make_pib_inputs,
    make_proj_inputs,
)

__all__ = [
    "F32",
    "FRAMES",
    "KITTI",
    "KITTI_ANCHORS",
    "KITTI_CLASSES",
    "NUSC1",
    "NUSC10",
    "NUSC_ANCHORS",
    "NUSC_CLASSES",
    "Camera",
    "Frame",
    "FrameSpec",
    "SeekParams",
    "bev_iou_numpy",
    "bev_overlap_numpy",
    "boxes_to_corners",
    "fnp_knobs",
    "frustum_crop_numpy",
    "iou2d_paired_numpy",
    "iou3d_from_bev_overlap",
    "iou3d_numpy",
    "make_bev_boxes",
    "make_cameras",
    "make_frame",
    "make_pib_inputs",
    "make_proj_inputs",
    "points_in_boxes_count_numpy",
    "project_iou_numpy",
    "project_rects_numpy",
    "seek_candidates",
    "seek_frame_numpy",
    "shapely_refs",
]
