"""``RemotePropagate``: the Remote Propagator as an mmdetection3d (v1.x) data transform.

A config loads it with ``custom_imports`` and puts it after ``ObjectSample``::

    custom_imports = dict(imports=['fnp.integrations.mmdet3d'], allow_failed_imports=False)
    train_pipeline = [
        dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim=5, use_dim=5),
        dict(type='LoadAnnotations3D', with_bbox_3d=True, with_label_3d=True),
        dict(type='ObjectSample', db_sampler=db_sampler),
        dict(type='RemotePropagate', bank='work_dirs/round1/bank.npz',
             bank_classes=['car', 'pedestrian'], classes=class_names, seed=0),
        ...
    ]

(docs/frameworks.md has the whole TransFusion-L / CenterPoint snippet.)

On the results dict it reads and replaces:

* ``points``: `LiDARPoints`, (N, D) float32; the scene points inside a pasted box are
  removed and the pasted objects' points appended (`fnp.simulate.PasteResult.points`),
  as a new points object of the same type and attribute dims (``points.new_point``).
* ``gt_bboxes_3d``: `LiDARInstance3DBoxes`, ``(x, y, z, x_size, y_size, z_size, yaw, ...)``
  with the **bottom-centre** origin (0.5, 0.5, 0) and the yaw of OpenPCDet (0 along +x,
  counter-clockwise to +y, mmdet3d >= 1.0). fnp's boxes have z at the gravity centre, so
  z + z_size / 2 goes in and the pasted boxes come back with z - z_size / 2; sizes and yaw
  are the same numbers. The pasted rows are appended (``new_box``); extra columns
  (nuScenes' velocity) are 0 for them: a pasted object is static.
* ``gt_labels_3d``: (M,) int64, the pasted objects' labels (``classes.index`` of their
  bank class name) appended.

Every box of the frame (also labels -1 that ``ObjectNameFilter`` drops later) is in the
collision set, so a pasted box never overlaps one. 2D boxes (``gt_bboxes``,
multi-modal pipelines) are not extended: use it in LiDAR-only pipelines.

`RemotePropagate` subclasses mmcv's ``BaseTransform`` and is registered in
``mmdet3d.registry.TRANSFORMS`` when mmdet3d is installed; without it the class still
works on any results dict whose ``points`` / ``gt_bboxes_3d`` have mmdet3d's ``tensor``,
``new_point`` and ``new_box`` (the main test suite's stand-in).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.integrations.remote import RemotePropagator, make_config
from fnp.memory import MemoryBank

__all__ = ["RemotePropagate", "registered"]



def _installed(name: str) -> bool:
    """``name`` is an installed package, not absent nor only a folder of that name on sys.path
    (a namespace package, e.g. the tests/mmdet3d folder when tests/ is on the path)."""
    spec = importlib.util.find_spec(name)
    return spec is not None and spec.origin is not None


if _installed("mmcv"):
    from mmcv.transforms import BaseTransform as _Base
else:  # plain object: __call__ below does what BaseTransform.__call__ does
    _Base = object


def _numpy(x: Any) -> NDArray[Any]:
    """A torch tensor (or anything array-like) as a numpy array, without a copy on CPU."""
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()  # type: ignore[no-any-return]
    return np.asarray(x)


class RemotePropagate(_Base):  # type: ignore[misc, valid-type]
    """mmdetection3d transform: paste bank objects into the frame (module docstring).

    Args:
        bank: path of the `fnp.MemoryBank` file (``fnp relabel``'s ``bank.npz``).
        bank_classes: class name of each bank label (``fnp relabel --classes``).
        classes: the dataset's class names, in label order (the config's
            ``class_names``).
        preset: ``'fixed'`` (default) or ``'reference'`` (`fnp.PropagatorConfig`).
        paste / drop: fields of `fnp.PasteConfig` / `fnp.DropConfig` to change, e.g.
            ``paste=dict(n_paste=5, remote=dict(p_far=0.5))``.
        seed: the generator's seed (`fnp.integrations.remote`); None = fresh entropy.
    """

    def __init__(self, bank: str | os.PathLike[str] | MemoryBank, bank_classes: Sequence[str],
                 classes: Sequence[str], preset: str = "fixed", paste: Mapping[str, Any] | None = None,
                 drop: Mapping[str, Any] | None = None, seed: int | None = None) -> None:
        self.propagator = RemotePropagator(bank, list(bank_classes), list(classes),
                                           make_config(preset, paste, drop), seed)
        self.preset = preset

    def __call__(self, results: dict[str, Any]) -> dict[str, Any]:
        return self.transform(results)

    def transform(self, results: dict[str, Any]) -> dict[str, Any]:
        """Paste with this process's generator."""
        return self.apply(results, self.propagator.generator())

    def apply(self, results: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """Paste with ``rng``; returns ``results`` with the three keys replaced."""
        for key in ("points", "gt_bboxes_3d", "gt_labels_3d"):
            if key not in results:
                raise KeyError(f"RemotePropagate: the results dict has no {key!r} (put it after "
                               "LoadPointsFromFile and LoadAnnotations3D)")
        points, boxes = results["points"], results["gt_bboxes_3d"]
        if type(boxes).__name__ != "LiDARInstance3DBoxes":
            raise ValueError(f"gt_bboxes_3d: expected LiDARInstance3DBoxes (box_type_3d='LiDAR'), "
                             f"got {type(boxes).__name__}")
        pts = _numpy(points.tensor)
        bt = _numpy(boxes.tensor)
        if bt.ndim != 2 or bt.shape[1] < 7:
            raise ValueError(f"gt_bboxes_3d: expected (M, 7+) boxes, got shape {bt.shape}")
        labels = np.asarray(results["gt_labels_3d"])
        if labels.shape != (bt.shape[0],):
            raise ValueError(f"gt_labels_3d: expected ({bt.shape[0]},) labels, got shape {labels.shape}")
        centre = bt[:, :7].astype(np.float64)
        centre[:, 2] += centre[:, 5] / 2.0  # bottom centre -> gravity centre
        res, new_labels = self.propagator.apply(pts, centre, rng)
        k = res.boxes.shape[0]
        if k == 0:
            return results
        pasted = np.zeros((k, bt.shape[1]), dtype=bt.dtype)
        pasted[:, :7] = res.boxes
        pasted[:, 2] -= res.boxes[:, 5] / 2.0  # gravity centre -> bottom centre
        results["gt_bboxes_3d"] = boxes.new_box(np.concatenate([bt, pasted], axis=0))
        results["gt_labels_3d"] = np.concatenate([labels.astype(np.int64), new_labels])
        results["points"] = points.new_point(np.ascontiguousarray(res.points, dtype=pts.dtype))
        return results

    def __repr__(self) -> str:
        p = self.propagator
        return (f"RemotePropagate(bank={str(p.bank_path)!r}, bank_classes={list(p.bank_classes)}, "
                f"preset={self.preset!r}, seed={p.seed})")


def _register() -> bool:
    """Register `RemotePropagate` in mmdet3d's TRANSFORMS (True), or nothing when mmdet3d
    is not installed (False). An installed but broken mmdet3d raises its own error."""
    if not _installed("mmdet3d"):
        return False
    from mmdet3d.registry import TRANSFORMS

    TRANSFORMS.register_module(module=RemotePropagate, force=True)
    return True


#: whether this import registered `RemotePropagate` in mmdet3d's TRANSFORMS
registered = _register()
