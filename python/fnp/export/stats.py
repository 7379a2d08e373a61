"""The counts of one ``fnp export`` run, shared by its writers (`fnp.export.kitti`,
`fnp.export.openpcdet`, `fnp.export.mmdet3d`) for the command's summary."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ["ExportStats"]


@dataclass
class ExportStats:
    """Counts for the summary of ``fnp export``."""

    frames: int = 0
    base_kept: int = 0
    novel_gt_removed: int = 0
    pseudo_added: Counter[str] = field(default_factory=Counter)
    pseudo_other: Counter[str] = field(default_factory=Counter)
    missing_frames: int = 0
    db_objects: int = 0
    #: mmdet3d nuScenes: pseudo-labels added to their camera's ``cam_instances``
    cam_instances_added: int = 0
    #: things the summary should say once (e.g. why some rows got no cam_instances)
    notes: set[str] = field(default_factory=set)
