"""Detection metrics: KITTI AP (R11/R40) and AOS, nuScenes mAP / TP errors / NDS,
AP_B / AP_N, AR_N and recall by range.

Pure numpy over per-frame arrays; the IoUs come from fnp's kernels (``fnp.iou_2d``,
``fnp.iou_bev``, ``fnp.iou_3d``). Boxes are (M, 7) ``[x, y, z, dx, dy, dz, heading]``,
metres / radians, (x, y, z) the box centre (extra columns are allowed and ignored). 2D boxes
are (K, 4) ``[x1, y1, x2, y2]`` pixels. All AP / recall values are fractions in [0, 1]; the
``format()`` tables print percent.

Modules: `fnp.eval.frames` (per-frame inputs), `fnp.eval.kitti` (OpenPCDet's KITTI
evaluation), `fnp.eval.nuscenes` (the devkit's detection metrics on arrays, AP_B / AP_N),
`fnp.eval.nuscenes_files` (GT from info files or a dataroot, results files, in the
global frame as ``DetectionEval`` sees them), `fnp.eval.recall` (AR_N, recall by range).
Every public name is re-exported here, so ``from fnp.eval import kitti_eval`` works. The
class lists live in `fnp.classes`.
"""

from __future__ import annotations

from fnp.classes import NUSC_CLASSES, SPLITS
from fnp.eval.frames import DetBoxes, GTBoxes, KittiDet, KittiGT
from fnp.eval.kitti import (
    DIFFICULTIES,
    KITTI_CLASSES,
    KITTI_METRICS,
    KITTI_OVERLAPS,
    MAX_OCCLUSION,
    MAX_TRUNCATION,
    MIN_HEIGHT,
    KittiResult,
    kitti_ap_r11,
    kitti_ap_r40,
    kitti_eval,
    kitti_thresholds,
)
from fnp.eval.nuscenes import (
    NDS_VARIANTS,
    NUSC_ALL_TP_METRICS,
    NUSC_CLASS_RANGE,
    NUSC_DIST_THS,
    NUSC_TP_METRICS,
    NuscMetricData,
    NuscResult,
    SplitAPResult,
    nds,
    nusc_accumulate,
    nusc_calc_ap,
    nusc_calc_tp,
    nusc_filter,
    nuscenes_eval,
    split_ap,
)
from fnp.eval.nuscenes_files import NuscenesGT, load_gt, results_frames
from fnp.eval.recall import (
    RangeRecallResult,
    RecallResult,
    ar_novel,
    class_agnostic_recall,
    recall_by_range,
)

__all__ = [
    "DIFFICULTIES",
    "DetBoxes",
    "GTBoxes",
    "KITTI_CLASSES",
    "KITTI_METRICS",
    "KITTI_OVERLAPS",
    "KittiDet",
    "KittiGT",
    "KittiResult",
    "MAX_OCCLUSION",
    "MAX_TRUNCATION",
    "MIN_HEIGHT",
    "NDS_VARIANTS",
    "NUSC_ALL_TP_METRICS",
    "NUSC_CLASSES",
    "NUSC_CLASS_RANGE",
    "NUSC_DIST_THS",
    "NUSC_TP_METRICS",
    "NuscMetricData",
    "NuscResult",
    "NuscenesGT",
    "RangeRecallResult",
    "RecallResult",
    "SPLITS",
    "SplitAPResult",
    "ar_novel",
    "class_agnostic_recall",
    "kitti_ap_r11",
    "kitti_ap_r40",
    "kitti_eval",
    "kitti_thresholds",
    "load_gt",
    "nds",
    "nusc_accumulate",
    "nusc_calc_ap",
    "nusc_calc_tp",
    "nusc_filter",
    "nuscenes_eval",
    "recall_by_range",
    "results_frames",
    "split_ap",
]
