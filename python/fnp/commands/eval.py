"""``fnp eval``: KITTI AP of a folder of result files, or nuScenes metrics of a results JSON.

KITTI: ``fnp eval PRED_DIR GT_DIR [--calib-dir DIR] [--split-file FILE]
[--classes Car Pedestrian ...] [--overlaps strict|loose] [--frames ID ...] [--json OUT]``

* ``PRED_DIR``: one KITTI result file per frame, ``<id>.txt``, 16 columns (the
  15 label columns and a score; ``fnp seek --out`` writes them). A frame
  without a file counts as "no detections" (a warning lists them); 15-column
  files get score 1.
* ``GT_DIR``: the ``label_2`` folder, its parent ``training/`` folder, or the KITTI
  root holding ``training/``.
  The frames are ``--frames``, else the ids of ``--split-file`` (an ImageSets
  file such as ``ImageSets/val.txt``: one id per line), else every
  ``<id>.txt`` in it.
* ``--calib-dir``: the ``calib`` folder (default: ``GT_DIR/../calib``, or
  ``GT_DIR/calib`` when GT_DIR is the split folder). The calib turns the camera
  boxes into LiDAR boxes for the IoUs. Without calib files, a fixed axis swap
  is used: the BEV and 3D IoUs are the same (both sides use the same rigid
  transform), so AP does not change.
* A prediction row with a zero or negative size (h, w, l <= 0, or a 2D box
  with x2 <= x1 or y2 <= y1) is kept as a detection that matches nothing (IoU 0,
  as in OpenPCDet's kernels), so it counts as a false positive; a warning names
  the files and lines.

Prints `fnp.eval.kitti_eval`'s table: 2D bbox, BEV and 3D AP, R11 and R40, and
AOS (when the results carry alphas), per difficulty, at the strict (Car 0.7,
Pedestrian / Cyclist 0.5) or loose (0.5 / 0.25) overlaps, and the recall at those
overlaps with every prediction counted (the figure a seeker is judged by); "n/a"
for a class without valid GT. Warnings (stderr, and ``warnings`` in ``--json``)
where AP says little: a class with fewer than 40 valid GT objects at a difficulty
(AP_R40 moves in steps of 1/40 and cannot exceed (TP - 1) / 40), or whose
predictions all have one score (no ranking: ``fnp seek`` with label boxes, or
15-column files, give every box the same score). A ``GT_DIR`` holding result
files (a 16th score column, or ``fnp seek``'s own files) is refused: the two
folders were swapped.

nuScenes: ``fnp eval --nuscenes INFO|DATAROOT --results FILE [--split mini_val]
[--setting setting1] [--json OUT] [--version v1.0-mini] [--nds auto]`` (``--split`` of a
dataroot: the devkit split, as ``--eval-set``; a setting name there is read as
``--setting``, as before)

* ``INFO``: the GT. An mmdetection3d v1.x or OpenPCDet info file of the
  validation samples (``.pkl`` files are read by a restricted unpickler that
  admits data only), or a nuScenes dataroot folder (``--version``,
  ``--eval-set``; read from its JSON tables without the devkit).
* ``--results``: a devkit results JSON (``results_nusc.json``, as ``fnp seek
  --nuscenes`` and ``fnp predict`` write it). Its samples must be the GT's.
* Metrics as nuscenes-devkit's ``DetectionEval`` (detection_cvpr_2019): mAP over
  the ten classes and four distance thresholds, ATE / ASE / AOE / AVE / AAE,
  and NDS: the official one when the results have velocities and the GT has
  velocities and attributes, else a labelled variant (``--nds`` forces one;
  docs/evaluation.md). Plus AP_B / AP_N of ``--split`` and AR_N (class-agnostic
  recall of the novel classes at 3D IoU 0.3 / 0.5 / 0.7, mean).

``--json OUT`` writes the numbers (keys in docs/evaluation.md) atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()

# velo (x fwd, y left, z up) -> camera (x right, y down, z fwd); used without calib files
_AXIS_SWAP = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
_LIST = 10  # ids / lines named in a warning


def _dirs(gt_dir: Path, calib_dir: Path | None) -> tuple[Path, Path | None]:
    from fnp.data.kitti import split_dir

    base = split_dir(gt_dir)  # KITTI root -> root/training, as fnp seek and fnp train accept it
    label = base / "label_2" if (base / "label_2").is_dir() else gt_dir
    if not label.is_dir():
        raise FileNotFoundError(f"GT label folder not found: {label}")
    if calib_dir is not None:
        if not calib_dir.is_dir():
            raise FileNotFoundError(f"calib folder not found: {calib_dir}")
        return label, calib_dir
    for cand in (label.parent / "calib", base / "calib"):
        if cand.is_dir():
            return label, cand
    return label, None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("pred_dir", type=Path, metavar="PRED_DIR", nargs="?",
                   help="KITTI: result files <id>.txt with a 16th score column")
    p.add_argument("gt_dir", type=Path, metavar="GT_DIR", nargs="?",
                   help="KITTI: the GT label_2 folder (or the training/ folder holding it)")
    p.add_argument("--calib-dir", type=Path, metavar="DIR",
                   help="KITTI: calib folder (default: next to label_2)")
    p.add_argument("--split-file", type=Path, metavar="FILE",
                   help="KITTI: ImageSets file (one frame id per line) choosing the frames")
    p.add_argument("--classes", nargs="+", default=["Car", "Pedestrian", "Cyclist"],
                   metavar="CLASS", help="KITTI classes (default: Car Pedestrian Cyclist)")
    p.add_argument("--metric", choices=("kitti",), default="kitti",
                   help="kitti: KITTI AP R11/R40, bbox/BEV/3D, AOS (default)")
    p.add_argument("--overlaps", choices=("strict", "loose"), default="strict",
                   help="KITTI IoU thresholds: strict (Car 0.7) or loose (Car 0.5)")
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI frame ids (default: every GT file)")
    p.add_argument("--nuscenes", type=Path, metavar="INFO",
                   help="nuScenes GT: an info file (.pkl: restricted unpickler, or .json) or a "
                        "dataroot folder")
    p.add_argument("--results", type=Path, metavar="FILE", help="nuScenes results JSON to evaluate")
    p.add_argument("--split", default=None, metavar="SPLIT",
                   help="nuScenes: the devkit split to evaluate (mini_val, val, ...: the same as "
                        "--eval-set), or, for compatibility, a base/novel setting (setting1-3, as "
                        "--setting)")
    p.add_argument("--setting", default=None, choices=("setting1", "setting2", "setting3"),
                   help="base/novel split for AP_B / AP_N / AR_N (default setting1)")
    p.add_argument("--version", default=None,
                   help="dataroot version folder (default: the single v1.0-* folder there)")
    p.add_argument("--eval-set", default=None,
                   help="dataroot split (default: mini_val for a mini version, else val)")
    p.add_argument("--scenes", nargs="+", metavar="NAME",
                   help="dataroot: evaluate these scenes instead of a split")
    p.add_argument("--nds", default="auto",
                   choices=("auto", "official", "no_vel", "no_attr", "no_vel_attr"),
                   help="NDS variant (default auto: the richest the inputs support)")
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the metrics as JSON")


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    from fnp.io import atomic_write_text

    atomic_write_text(path, json.dumps(payload, indent=1, allow_nan=False) + "\n")
    print(f"fnp eval: wrote {path}")


def run(args: argparse.Namespace) -> int:
    if args.nuscenes is not None or args.results is not None:
        if args.pred_dir is not None or args.gt_dir is not None:
            raise ValueError("fnp eval: give either PRED_DIR GT_DIR (KITTI) or --nuscenes INFO "
                             "--results FILE, not both")
        if args.nuscenes is None or args.results is None:
            raise ValueError("fnp eval: --nuscenes INFO and --results FILE go together")
        return _run_nuscenes(args)
    if args.pred_dir is None or args.gt_dir is None:
        raise ValueError("fnp eval: expected PRED_DIR GT_DIR (KITTI) or --nuscenes INFO "
                         "--results FILE")
    return _run_kitti(args)


def _read_ids(path: Path) -> list[str]:
    if not path.is_file():
        raise FileNotFoundError(f"split file not found: {path}")
    ids = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if not s.isdigit():
            raise ValueError(f"{path}:{lineno}: expected a frame id (digits), got {s!r}")
        ids.append(f"{int(s):06d}")
    if not ids:
        raise ValueError(f"{path}: no frame ids")
    return ids


def _degenerate_lines(path: Path, d: Any) -> list[int]:
    """File line numbers (1-based) of the rows with a zero / negative 3D size or 2D box."""
    bad = ((d.kitti7[:, :3].astype(np.float32) <= 0).any(axis=1)  # float32: the kernels' precision
           | (d.boxes2d[:, 2] <= d.boxes2d[:, 0]) | (d.boxes2d[:, 3] <= d.boxes2d[:, 1]))
    bad &= np.array([n != "DontCare" for n in d.names], dtype=bool)
    if not bad.any():
        return []
    lines = [i for i, ln in enumerate(path.read_text().splitlines(), start=1) if ln.split()]
    return [lines[i] for i in np.flatnonzero(bad)]


#: fewer valid GT objects than this make AP_R40 coarse (its 40 recall positions)
MIN_GT_FOR_AP = 40
#: files only an fnp output folder holds (fnp seek, fnp relabel)
_OUTPUT_FILES = ("seek_run.json", "scores.jsonl", "relabel_state.json")


def _swapped(args: argparse.Namespace, label_dir: Path, why: str) -> ValueError:
    return ValueError(f"GT_DIR {args.gt_dir}: {why}, so it holds predictions, not labels: the arguments "
                      f"are PRED_DIR GT_DIR, swapped here? (fnp eval {args.gt_dir} {args.pred_dir})")


def ap_warnings(res: Any, det_scores: dict[str, list[float]]) -> list[str]:
    """What makes a class's AP say little: fewer than `MIN_GT_FOR_AP` valid GT objects
    at a difficulty, or predictions that all tie. ``det_scores``: class -> the scores of
    its predictions over the whole set."""
    out = []
    for c, cls in enumerate(res.classes):
        n = [int(v) for v in res.num_valid_gt[c]]
        few = [d for d, v in zip(res.difficulties, n, strict=True) if 0 < v < MIN_GT_FOR_AP]
        if few:
            counts = " / ".join(str(v) for v in n)
            out.append(f"{cls}: {counts} valid GT objects ({' / '.join(res.difficulties)}), fewer than "
                       f"{MIN_GT_FOR_AP} at {', '.join(few)}: AP_R40 moves in steps of 1/40 there and "
                       "cannot exceed (TP - 1) / 40; read the recall, or evaluate more frames")
        s = det_scores.get(cls, [])
        if len(s) > 1 and min(s) == max(s):
            out.append(f"{cls}: all {len(s)} predictions have the score {s[0]:g}: nothing ranks them, so "
                       "AP is the precision at one recall (label 2D boxes, or files without a score column, "
                       "give every box the same score)")
    return out


def _run_kitti(args: argparse.Namespace) -> int:
    from fnp.data import kitti
    from fnp.eval import KITTI_OVERLAPS, KittiDet, KittiGT, kitti_eval
    from fnp.progress import progress

    label_dir, calib_dir = _dirs(args.gt_dir, args.calib_dir)
    if not args.pred_dir.is_dir():
        raise FileNotFoundError(f"prediction folder not found: {args.pred_dir}")
    own = [f for f in _OUTPUT_FILES if (label_dir / f).is_file()]
    if own:
        raise _swapped(args, label_dir, f"it holds {', '.join(own)} (an fnp output folder)")
    if args.frames:
        ids = [f"{int(i):06d}" if i.isdigit() else i for i in args.frames]
    elif args.split_file is not None:
        ids = _read_ids(args.split_file)
    else:
        ids = sorted(p.stem for p in label_dir.glob("*.txt"))
    if not ids:
        raise FileNotFoundError(f"no GT label files in {label_dir}")
    missing = [i for i in ids if not (label_dir / f"{i}.txt").is_file()]
    if missing:
        raise FileNotFoundError(f"no GT label file for {len(missing)} frame(s) "
                                f"{missing[:_LIST]} in {label_dir}")
    table = KITTI_OVERLAPS[args.overlaps]
    unknown = [c for c in args.classes if c not in table]
    if unknown:
        raise ValueError(f"--classes: no KITTI overlaps for {unknown}; known: {sorted(table)}")
    fallback = kitti.KittiCalib(np.hstack([np.eye(3) * 700.0, np.zeros((3, 1))]), np.eye(3),
                                _AXIS_SWAP)
    gts, dets = [], []
    n_pred = 0
    no_pred: list[str] = []
    degenerate: list[str] = []
    n_degenerate = 0
    degenerate_gt: list[str] = []
    n_degenerate_gt = 0
    det_scores: dict[str, list[float]] = {}
    for fid in progress(ids, "fnp eval: reading"):
        calib = fallback
        if calib_dir is not None:
            cpath = calib_dir / f"{fid}.txt"
            if not cpath.is_file():
                raise FileNotFoundError(f"calib file not found: {cpath}")
            calib = kitti.read_calib(cpath)
        gpath = label_dir / f"{fid}.txt"
        g = kitti.read_labels(gpath, calib)
        if g.scores is not None:
            raise _swapped(args, label_dir, f"{gpath} has a 16th score column (a result file)")
        bad_gt = _degenerate_lines(gpath, g)
        n_degenerate_gt += len(bad_gt)
        degenerate_gt += [f"{gpath}:{ln}" for ln in bad_gt[: max(0, _LIST - len(degenerate_gt))]]
        gts.append(KittiGT(g.names, g.boxes2d, g.boxes, g.truncated, g.occluded, alpha=g.alpha))
        ppath = args.pred_dir / f"{fid}.txt"
        if ppath.is_file():
            d = kitti.read_labels(ppath, calib)
            n_pred += len(d)
            bad = _degenerate_lines(ppath, d)
            n_degenerate += len(bad)
            degenerate += [f"{ppath}:{ln}" for ln in bad[: max(0, _LIST - len(degenerate))]]
            scores = d.scores if d.scores is not None else np.ones(len(d))
            dets.append(KittiDet(d.names, d.boxes2d, d.boxes, scores, alpha=d.alpha))
            for name, sc in zip(d.names, scores.tolist(), strict=True):
                det_scores.setdefault(name, []).append(float(sc))
        else:
            no_pred.append(fid)
            dets.append(KittiDet([], np.zeros((0, 4)), np.zeros((0, 7)), np.zeros(0),
                                 alpha=np.zeros(0)))
    res = kitti_eval(gts, dets, classes=args.classes, overlaps=args.overlaps)
    note = "" if calib_dir is not None else " (no calib folder: fixed axis swap, same IoUs)"
    n_files = len(ids) - len(no_pred)
    print(f"fnp eval: {len(ids)} frames, {n_files} prediction files, {n_pred} predictions, "
          f"GT {label_dir}{note}")
    print(res.format())
    if no_pred:
        more = f" (and {len(no_pred) - _LIST} more)" if len(no_pred) > _LIST else ""
        print(f"fnp eval: warning: {len(no_pred)} GT frame(s) have no prediction file in "
              f"{args.pred_dir}, counted as no detections: {', '.join(no_pred[:_LIST])}{more}",
              file=sys.stderr)
    if n_degenerate:
        print(f"fnp eval: warning: {n_degenerate} prediction row(s) with a zero or negative "
              f"size, kept as detections that match nothing: {', '.join(degenerate)}"
              f"{' ...' if n_degenerate > len(degenerate) else ''}", file=sys.stderr)
    if n_degenerate_gt:
        print(f"fnp eval: warning: {n_degenerate_gt} GT row(s) with a zero or negative size "
              f"can never be matched (they count as misses where they are valid GT): "
              f"{', '.join(degenerate_gt)}{' ...' if n_degenerate_gt > len(degenerate_gt) else ''}",
              file=sys.stderr)
    warns = ap_warnings(res, det_scores)
    for w in warns:
        print(f"fnp eval: warning: {w}", file=sys.stderr)
    if args.json is not None:
        by_class = res.to_dict()
        _write_json(args.json, {
            "dataset": "kitti", "frames": len(ids), "prediction_files": n_files,
            "predictions": n_pred, "frames_without_predictions": no_pred,
            "degenerate_predictions": n_degenerate, "degenerate_gt": n_degenerate_gt,
            "overlaps": args.overlaps,
            "classes": by_class,
            "recall": {c: e["recall"] for c, e in by_class.items()},
            "warnings": warns,
        })
    return 0


def _run_nuscenes(args: argparse.Namespace) -> int:
    from fnp.classes import SPLITS
    from fnp.data.nuscenes_results import read_results
    from fnp.eval import ar_novel, nusc_filter, nuscenes_eval, split_ap
    from fnp.eval.nuscenes_files import load_gt, results_frames

    # --split names a devkit split (the issue's `fnp eval --nuscenes DATAROOT --split
    # mini_val`) or, as before, a base/novel setting; the two vocabularies do not overlap
    setting, eval_set = args.setting, args.eval_set
    if args.split is not None and args.split in SPLITS:
        if setting is not None and setting != args.split:
            raise ValueError(f"--split {args.split} and --setting {setting} disagree; give one")
        setting = args.split
    elif args.split is not None:
        if eval_set is not None and eval_set != args.split:
            raise ValueError(f"--split {args.split} and --eval-set {eval_set} disagree; give one")
        if not args.nuscenes.is_dir():
            raise ValueError(f"--split {args.split}: a devkit split selects scenes of a dataroot, and "
                             f"{args.nuscenes} is an info file (its samples are the split); or give a "
                             f"base/novel setting {sorted(SPLITS)}")
        eval_set = args.split
    setting = setting or "setting1"
    if not args.nuscenes.exists():
        raise FileNotFoundError(f"--nuscenes: no such info file or dataroot: {args.nuscenes}")
    if args.scenes and eval_set:
        raise ValueError("give --eval-set (--split) or --scenes, not both")
    version = args.version
    if args.nuscenes.is_dir() and version is None:
        from fnp.data.devkit import resolve_version

        version = resolve_version(args.nuscenes)
    gt = load_gt(args.nuscenes, version or "v1.0-mini", eval_set, args.scenes)
    res_file = read_results(args.results)
    tokens, g, d = results_frames(res_file, gt)
    res = nuscenes_eval(g, d, nds_variant=args.nds)
    sp = split_ap(res, setting)
    gf, df = nusc_filter(g, d)
    arn = ar_novel(gf, df, setting)
    print(f"fnp eval: {len(tokens)} samples, {res_file.num_boxes} predicted boxes, "
          f"GT {gt.source}")
    print(res.format())
    print(sp.format())
    print(arn.format())
    if args.json is not None:
        out = res.to_dict()
        out.update({
            "dataset": "nuscenes",
            "samples": len(tokens),
            "split": setting,  # the base/novel setting (the key's meaning before --setting)
            "setting": setting,
            "eval_set": eval_set,
            "AP_B": None if not np.isfinite(sp.ap_b) else sp.ap_b,
            "AP_N": None if not np.isfinite(sp.ap_n) else sp.ap_n,
            "AR_N": None if not np.isfinite(arn.ar_n) else arn.ar_n,
            "AR_N_thresholds": {f"{t:g}": float(r) for t, r in
                                zip(arn.thresholds, arn.recall, strict=True)},
            "meta": res_file.meta,
        })
        _write_json(args.json, out)
    return 0
