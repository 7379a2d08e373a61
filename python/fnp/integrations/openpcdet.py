"""``fnp_remote_propagate``: the Remote Propagator as an OpenPCDet augmentor entry.

OpenPCDet's ``DataAugmentor`` builds each ``DATA_AUGMENTOR.AUG_CONFIG_LIST`` item with
``getattr(self, cfg.NAME)(config=cfg)``. `register` adds the method
``fnp_remote_propagate`` to ``pcdet.datasets.augmentor.data_augmentor.DataAugmentor``;
after that a dataset config can list, after ``gt_sampling``::

    - NAME: fnp_remote_propagate
      BANK: ../output/round1/bank.npz
      BANK_CLASSES: ['Car', 'Pedestrian', 'Cyclist']
      PRESET: fixed
      SEED: 0
      PASTE: {N_PASTE: 10}

Call `register` before the dataset is built: two lines in ``tools/train.py``, or launch
the unchanged script through this module, which registers and then runs it::

    cd OpenPCDet/tools
    python -m fnp.integrations.openpcdet train.py --cfg_file cfgs/kitti_models/pv_rcnn.yaml

`RemotePropagateAugmentor` is the ``data_dict -> data_dict`` callable behind the entry; it
needs no pcdet. On the data dict it reads and replaces:

* ``points``: (N, 3+C) float32; scene points inside a pasted box removed, the pasted
  objects' points appended (`fnp.simulate.PasteResult.points`).
* ``gt_boxes``: (M, 7+C) ``[x, y, z, dx, dy, dz, heading, ...]``, z at the gravity
  centre: fnp's own layout, no conversion. The pasted rows are appended; extra columns
  (nuScenes' velocity) are 0 for them.
* ``gt_names``: (M,) str, the pasted objects' bank class names appended. Inside the
  augmentor (`DataAugmentor.forward`) this is how OpenPCDet names classes. A dict
  without ``gt_names`` is the layout after ``prepare_data``: the class index
  (``CLASS_NAMES.index + 1``) in the last column of ``gt_boxes``, and the pasted rows
  get theirs there.
* ``gt_boxes_mask``: when present (before ``gt_sampling`` pops it), True appended for
  the pasted boxes.

Every box of ``gt_boxes`` is in the collision set (also those masked out). Image
augmentation (``gt_boxes2d``) is not supported: a dict with it is an error.
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fnp.integrations.remote import RemotePropagator, make_config

__all__ = ["ENTRY", "RemotePropagateAugmentor", "main", "register"]

#: the ``NAME`` of the augmentor entry
ENTRY = "fnp_remote_propagate"
_KEYS = ("NAME", "BANK", "BANK_CLASSES", "PRESET", "PASTE", "DROP", "SEED")


def _get(config: Mapping[str, Any], key: str, default: Any = None) -> Any:
    for k in (key, key.lower()):
        if k in config:
            return config[k]
    return default


class RemotePropagateAugmentor:
    """The ``fnp_remote_propagate`` entry as a callable (module docstring).

    Args:
        config: the entry's keys (upper or lower case): ``BANK`` (the `fnp.MemoryBank`
            file), ``BANK_CLASSES`` (class name of each bank label), optional ``PRESET``
            (fixed / reference), ``PASTE`` / ``DROP`` (fields of `fnp.PasteConfig` /
            `fnp.DropConfig`), ``SEED``.
        class_names: the dataset's ``CLASS_NAMES``.
    """

    def __init__(self, config: Mapping[str, Any], class_names: Sequence[str]) -> None:
        unknown = [k for k in config if str(k).upper() not in _KEYS]
        if unknown:
            raise ValueError(f"{ENTRY}: unknown keys {unknown}; expected some of {list(_KEYS)}")
        for key in ("BANK", "BANK_CLASSES"):
            if _get(config, key) is None:
                raise ValueError(f"{ENTRY}: {key} is required")
        preset = str(_get(config, "PRESET", "fixed"))
        self.propagator = RemotePropagator(
            str(_get(config, "BANK")), list(_get(config, "BANK_CLASSES")), list(class_names),
            make_config(preset, _get(config, "PASTE"), _get(config, "DROP")), _get(config, "SEED"))

    def __call__(self, data_dict: dict[str, Any]) -> dict[str, Any]:
        return self.apply(data_dict, self.propagator.generator())

    def apply(self, data_dict: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """Paste with ``rng``; returns ``data_dict`` with its keys replaced."""
        for key in ("points", "gt_boxes"):
            if key not in data_dict:
                raise KeyError(f"{ENTRY}: the data_dict has no {key!r}")
        if data_dict.get("gt_boxes2d") is not None:
            raise ValueError(f"{ENTRY}: gt_boxes2d (image augmentation) is not supported")
        points = np.asarray(data_dict["points"])
        gt = np.asarray(data_dict["gt_boxes"])
        names = data_dict.get("gt_names")
        width = 7 if names is not None else 8
        if gt.ndim != 2 or gt.shape[1] < width:
            layout = "with gt_names" if names is not None else "without gt_names (class in the last column)"
            raise ValueError(f"gt_boxes: expected (M, {width}+) {layout}, got shape {gt.shape}")
        if names is not None and len(names) != gt.shape[0]:
            raise ValueError(f"gt_names: expected {gt.shape[0]} names, got {len(names)}")
        res, labels = self.propagator.apply(points, gt[:, :7], rng)
        k = res.boxes.shape[0]
        if k == 0:
            return data_dict
        pasted = np.zeros((k, gt.shape[1]), dtype=gt.dtype)
        pasted[:, :7] = res.boxes
        if names is None:
            pasted[:, -1] = labels + 1  # OpenPCDet's class index: CLASS_NAMES.index + 1
        else:
            new_names = np.array([self.propagator.classes[i] for i in labels])
            data_dict["gt_names"] = np.concatenate([np.asarray(names), new_names])
        data_dict["gt_boxes"] = np.concatenate([gt, pasted], axis=0)
        data_dict["points"] = np.ascontiguousarray(res.points, dtype=points.dtype)
        if "gt_boxes_mask" in data_dict:
            data_dict["gt_boxes_mask"] = np.concatenate(
                [np.asarray(data_dict["gt_boxes_mask"], dtype=np.bool_), np.ones(k, np.bool_)])
        return data_dict


def _entry(self: Any, data_dict: Any = None, config: Any = None) -> Any:
    """``DataAugmentor.fnp_remote_propagate``: called with ``config`` it returns the
    augmentor (as OpenPCDet's own entries return a partial)."""
    aug = RemotePropagateAugmentor(config, self.class_names)
    return aug if data_dict is None else aug(data_dict)


def register(data_augmentor: type | None = None) -> type:
    """Add ``fnp_remote_propagate`` to OpenPCDet's ``DataAugmentor`` (or to the class
    given) and return that class. ImportError naming what to install without pcdet."""
    if data_augmentor is None:
        try:
            from pcdet.datasets.augmentor.data_augmentor import DataAugmentor
        except ImportError as e:
            raise ImportError(f"fnp.integrations.openpcdet.register: OpenPCDet (pcdet) is not importable "
                              f"({e}); install OpenPCDet (python setup.py develop in its checkout) "
                              "first") from None
        data_augmentor = DataAugmentor
    setattr(data_augmentor, ENTRY, _entry)
    return data_augmentor


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fnp.integrations.openpcdet SCRIPT [ARGS...]``: `register`, then run
    SCRIPT (e.g. OpenPCDet's ``tools/train.py``) as ``__main__`` with ARGS."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: python -m fnp.integrations.openpcdet SCRIPT [ARGS...]\n"
              f"registers the {ENTRY} augmentor in OpenPCDet, then runs SCRIPT with ARGS")
        return 0 if args else 2
    script = Path(args[0])
    if not script.is_file():
        print(f"fnp.integrations.openpcdet: SCRIPT not found: {script}", file=sys.stderr)
        return 2
    try:
        register()
    except ImportError as e:
        print(str(e), file=sys.stderr)
        return 1
    sys.argv = [str(script), *args[1:]]
    sys.path.insert(0, str(script.resolve().parent))
    runpy.run_path(str(script), run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
