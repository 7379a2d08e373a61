"""``fnp eval PRED_DIR GT_DIR``: KITTI AP of a folder of result files.

``fnp eval PRED_DIR GT_DIR [--calib-dir DIR] [--classes Car Pedestrian ...]
[--metric kitti] [--overlaps strict|loose] [--frames ID ...]``

* ``PRED_DIR``: one KITTI result file per frame, ``<id>.txt``, 16 columns (the
  15 label columns and a score; ``fnp seek --out`` writes them). A frame
  without a file counts as "no detections"; 15-column files get score 1.
* ``GT_DIR``: the ``label_2`` folder (or its parent ``training/`` folder).
  Every ``<id>.txt`` in it is a frame (``--frames`` picks some).
* ``--calib-dir``: the ``calib`` folder (default: ``GT_DIR/../calib``, or
  ``GT_DIR/calib`` when GT_DIR is the split folder). The calib turns the camera
  boxes into LiDAR boxes for the IoUs. Without calib files, a fixed axis swap
  is used: the BEV and 3D IoUs are the same (both sides use the same rigid
  transform), so AP does not change.

Prints `fnp.eval.kitti_eval`'s table: 2D bbox, BEV and 3D AP, R11 and R40, per
difficulty (Easy / Moderate / Hard), at the strict (Car 0.7, Pedestrian /
Cyclist 0.5) or loose (0.5 / 0.25) overlaps. ``--metric kitti`` is the only
metric for KITTI folders (nuScenes results are JSON, see ``fnp seek``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()

# velo (x fwd, y left, z up) -> camera (x right, y down, z fwd); used without calib files
_AXIS_SWAP = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def _dirs(gt_dir: Path, calib_dir: Path | None) -> tuple[Path, Path | None]:
    label = gt_dir / "label_2" if (gt_dir / "label_2").is_dir() else gt_dir
    if not label.is_dir():
        raise FileNotFoundError(f"GT label folder not found: {label}")
    if calib_dir is not None:
        if not calib_dir.is_dir():
            raise FileNotFoundError(f"calib folder not found: {calib_dir}")
        return label, calib_dir
    for cand in (label.parent / "calib", gt_dir / "calib"):
        if cand.is_dir():
            return label, cand
    return label, None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("pred_dir", type=Path, metavar="PRED_DIR",
                   help="KITTI result files <id>.txt with a 16th score column")  # fmt: skip
    p.add_argument("gt_dir", type=Path, metavar="GT_DIR",
                   help="the GT label_2 folder (or the training/ folder holding it)")  # fmt: skip
    p.add_argument("--calib-dir", type=Path, metavar="DIR",
                   help="calib folder (default: next to label_2)")  # fmt: skip
    p.add_argument("--classes", nargs="+", default=["Car", "Pedestrian", "Cyclist"],
                   metavar="CLASS", help="KITTI classes (default: Car Pedestrian Cyclist)")  # fmt: skip
    p.add_argument("--metric", choices=("kitti",), default="kitti",
                   help="kitti: KITTI AP R11/R40, bbox/BEV/3D (default)")  # fmt: skip
    p.add_argument("--overlaps", choices=("strict", "loose"), default="strict",
                   help="IoU thresholds: strict (Car 0.7) or loose (Car 0.5) (default: strict)")  # fmt: skip
    p.add_argument("--frames", nargs="+", metavar="ID", help="frame ids (default: every GT file)")


def run(args: argparse.Namespace) -> int:
    from fnp.data import kitti
    from fnp.eval import KITTI_OVERLAPS, KittiDet, KittiGT, kitti_eval

    label_dir, calib_dir = _dirs(args.gt_dir, args.calib_dir)
    if not args.pred_dir.is_dir():
        raise FileNotFoundError(f"prediction folder not found: {args.pred_dir}")
    if args.frames:
        ids = [f"{int(i):06d}" if i.isdigit() else i for i in args.frames]
        missing = [i for i in ids if not (label_dir / f"{i}.txt").is_file()]
        if missing:
            raise FileNotFoundError(f"no GT label file for frame(s) {missing} in {label_dir}")
    else:
        ids = sorted(p.stem for p in label_dir.glob("*.txt"))
    if not ids:
        raise FileNotFoundError(f"no GT label files in {label_dir}")
    table = KITTI_OVERLAPS[args.overlaps]
    unknown = [c for c in args.classes if c not in table]
    if unknown:
        raise ValueError(f"--classes: no KITTI overlaps for {unknown}; known: {sorted(table)}")
    fallback = kitti.KittiCalib(np.hstack([np.eye(3) * 700.0, np.zeros((3, 1))]), np.eye(3),
                                _AXIS_SWAP)
    gts, dets = [], []
    n_pred_files = n_pred = 0
    for fid in ids:
        calib = fallback
        if calib_dir is not None:
            cpath = calib_dir / f"{fid}.txt"
            if not cpath.is_file():
                raise FileNotFoundError(f"calib file not found: {cpath}")
            calib = kitti.read_calib(cpath)
        g = kitti.read_labels(label_dir / f"{fid}.txt", calib)
        gts.append(KittiGT(g.names, g.boxes2d, np.nan_to_num(g.boxes), g.truncated, g.occluded))
        ppath = args.pred_dir / f"{fid}.txt"
        if ppath.is_file():
            n_pred_files += 1
            d = kitti.read_labels(ppath, calib)
            n_pred += len(d)
            scores = d.scores if d.scores is not None else np.ones(len(d))
            dets.append(KittiDet(d.names, d.boxes2d, np.nan_to_num(d.boxes), scores))
        else:
            dets.append(KittiDet([], np.zeros((0, 4)), np.zeros((0, 7)), np.zeros(0)))
    res = kitti_eval(gts, dets, classes=args.classes, overlaps=args.overlaps)
    note = "" if calib_dir is not None else " (no calib folder: fixed axis swap, same IoUs)"
    print(f"fnp eval: {len(ids)} frames, {n_pred_files} prediction files, {n_pred} predictions, "
          f"GT {label_dir}{note}")
    print(res.format())
    if n_pred_files == 0:
        print(f"fnp eval: warning: no prediction file in {args.pred_dir} matches a GT frame",
              file=sys.stderr)
    return 0

