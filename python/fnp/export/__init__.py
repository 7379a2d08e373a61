"""Pseudo-labels for training frameworks: ``fnp seek`` results -> OpenPCDet / mmdetection3d
infos and KITTI label files (``fnp export``).

* the ``fnp seek`` output folder is read with `fnp.data.seekdir` (per frame a `fnp.boxset.BoxSet`).
* `fnp.export.openpcdet`: OpenPCDet KITTI infos with pseudo-labelled novel classes, and
  the GT database (``gt_database/`` + db-infos) for GT sampling.
* `fnp.export.mmdet3d`: mmdetection3d v1.x infos (KITTI and nuScenes) with the
  pseudo-labels as ``instances``.
* `fnp.export.kitti`: 15-column KITTI label files.

Every export keeps the base-class GT objects of the user's infos unchanged, drops the
GT of the ``novel`` classes (in the open-vocabulary setting nothing is known about them)
and adds fnp's pseudo-labels for those classes. ``docs/pseudo-labels.md`` describes
the layouts and how to point the frameworks' configs at the files.
"""
