"""``fnp predict``: run a detector trained by ``fnp train`` and write result files.

    fnp predict RUN/ckpt.pt --data kitti:DIR [--split val | --frame-ids ID ...] --out DIR
    fnp predict RUN/ckpt.pt --data nuscenes:INFO|DATAROOT [--sweeps N [--skip-missing]] --out DIR
    fnp predict RUN/ckpt.pt --frames SEED ... --out DIR        (synthetic frames)

* KITTI: one result file per frame, ``DIR/<id>.txt``, 16 columns (the label
  columns and the score; 2D boxes are the projected 3D boxes clipped to
  image_2; boxes that project outside the image are not written), the format
  ``fnp eval DIR KITTI_DIR`` and the KITTI devkit read. Every frame gets a file.
* nuScenes: ``DIR/results_nusc.json`` in the nuScenes devkit's detection
  results format (`fnp.data.nuscenes_results.write_results`: boxes moved to the
  global frame with each sample's ``lidar2ego`` / ``ego2global``; velocity 0 and
  the class's default attribute, since the detector predicts neither; at most
  500 boxes per sample). ``fnp eval --nuscenes INFO --results
  DIR/results_nusc.json`` evaluates it. A ``.pkl`` info is read by a restricted
  unpickler (data only, nothing runs). The points are the keyframe plus as many
  previous sweeps as the detector was trained on (the checkpoint's ``sweeps``;
  ``--sweeps N`` overrides it): a detector trained on 10-sweep clouds sees a
  tenth of the density in a keyframe alone. ``--skip-missing`` skips (and counts)
  sweep files that are absent instead of stopping at the first.
* synthetic (``--frames``): ``DIR/<seed>.txt`` with ``name x y z dx dy dz
  heading score`` per line (LiDAR frame, z centre) and ``DIR/<seed>.json``.

The checkpoint is loaded weights-only: a file crafted to run code is refused.
Needs torch (``pip install 'fnp[train]'``), imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.deps import require

__all__ = ["DESCRIPTION", "add_arguments", "kitti_result_lines", "run", "seeds"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()

def seeds(items: Sequence[str]) -> list[int]:
    """Frame seeds from ints and ``START:STOP`` ranges."""
    out: list[int] = []
    for it in items:
        try:
            if ":" in it:
                a, b = it.split(":", 1)
                out.extend(range(int(a), int(b)))
            else:
                out.append(int(it))
        except ValueError:
            raise ValueError(f"--frames: expected ints or START:STOP, got {it!r}") from None
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="ckpt.pt written by fnp train")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", metavar="kitti:DIR|nuscenes:INFO|nuscenes:DATAROOT",
                     help="real frames (a .pkl info is read by a restricted unpickler that runs "
                          "nothing; a nuScenes devkit dataroot is read from its tables)")
    src.add_argument("--frames", nargs="+", metavar="SEED",
                     help="sim frame seeds (ints or START:STOP ranges)")
    p.add_argument("--split", help="KITTI ImageSets split (default: every frame with a calib file), or "
                                   "a nuScenes dataroot's devkit split (mini_val, ...)")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuScenes dataroot: only these scenes")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuScenes dataroot: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--frame-ids", nargs="+", metavar="ID", help="KITTI frame ids")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--profile", default=None, help="sim profile (default: the checkpoint's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--score-threshold", type=float, default=None,
                   help="drop detections below this score (default: keep the detector's)")
    p.add_argument("--sweeps", type=int, default=None, metavar="N",
                   help="nuScenes: stack N previous sweeps (default: as many as the checkpoint "
                        "was trained on, its config's sweeps)")
    p.add_argument("--skip-missing", action="store_true",
                   help="nuScenes: skip (and count) absent sweep files instead of stopping")


def kitti_result_lines(boxes: NDArray[np.float64], scores: NDArray[np.float64], names: Sequence[str],
                       kitti_calib: Any, calib: Any) -> list[str]:
    """KITTI result lines (16 columns) of LiDAR boxes; boxes whose projection misses
    image_2 are left out (they cannot carry a 2D box)."""
    import fnp
    from fnp.data import kitti

    b = np.asarray(boxes, np.float64).reshape(-1, 7)
    if len(b) == 0:
        return []
    rects, visible = fnp.project_boxes(b, calib)
    r = np.asarray(rects, np.float64)
    ok = np.asarray(visible, bool) & (r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1])
    keep = np.flatnonzero(ok)
    return kitti.format_label_lines([names[int(i)] for i in keep], r[keep], b[keep],
                                    np.asarray(scores, np.float64)[keep], kitti_calib)


def run(args: argparse.Namespace) -> int:
    from fnp.lock import command_line, output_lock

    with output_lock(args.out, command_line(args)):  # one writer per --out (fnp.lock)
        return _predict(args)


def _predict(args: argparse.Namespace) -> int:
    require("torch", "train", "fnp predict")
    from fnp.io import atomic_write_text
    from fnp.train import TrainConfig, load_checkpoint

    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.score_threshold is not None and not math.isfinite(args.score_threshold):
        raise ValueError(f"--score-threshold must be a finite number, got {args.score_threshold}")
    ck = load_checkpoint(args.checkpoint, args.device)
    cfg = TrainConfig.from_json(ck["config"])
    from fnp.detector import PillarCenterNet
    from fnp.train import load_weights

    model = PillarCenterNet(cfg.detector).to(args.device)
    load_weights(model, ck["model"], args.checkpoint)
    model.eval()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    classes = cfg.detector.classes
    thr = args.score_threshold

    def keep(p: Any) -> NDArray[np.bool_]:
        return np.ones(len(p), bool) if thr is None else np.asarray(p.scores >= thr)

    if args.frames is not None:
        if args.split or args.frame_ids:
            raise ValueError("--split / --frame-ids apply to --data kitti:DIR")
        if args.sweeps or args.skip_missing:
            raise ValueError("--sweeps / --skip-missing apply to nuscenes data (its sweep files)")
        from fnp.sim import make_frame

        n = 0
        ss = seeds(args.frames)
        for s in ss:
            fr = make_frame(s, args.profile or cfg.profile)
            p = model.predict([fr.points], args.device)[0]
            k = keep(p)
            names = [classes[i] for i in p.labels[k]]
            lines = [f"{nm} " + " ".join(f"{v:.4f}" for v in b) + f" {sc:.4f}"
                     for nm, b, sc in zip(names, p.boxes[k], p.scores[k], strict=True)]
            atomic_write_text(out / f"{s}.txt", "".join(ln + "\n" for ln in lines))
            atomic_write_text(out / f"{s}.json", json.dumps({
                "seed": s, "box_layout": "x y z dx dy dz heading (LiDAR frame, m, rad, z centre)",
                "boxes": p.boxes[k].tolist(), "labels": names, "scores": p.scores[k].tolist()}))
            n += int(k.sum())
        print(json.dumps({"frames": len(ss), "detections": n, "out": str(out)}))
        return 0

    from fnp.frames import parse_data_spec

    nusc = args.data.startswith("nuscenes:")
    if args.sweeps is not None and args.sweeps < 0:
        raise ValueError(f"--sweeps: expected N >= 0, got {args.sweeps}")
    if not nusc and (args.sweeps or args.skip_missing):
        raise ValueError("--sweeps / --skip-missing apply to nuscenes data (its sweep files)")
    # the detector is run on the clouds it was trained on: the checkpoint's sweeps by default
    sweeps = (cfg.sweeps if args.sweeps is None else args.sweeps) if nusc else 0
    source = parse_data_spec(args.data, split=args.split, frames=args.frame_ids, require_labels=False,
                             scenes=args.scenes, version=args.nusc_version, sweeps=sweeps,
                             skip_missing=args.skip_missing)
    n = 0
    samples: list[Any] = []
    for j in range(0, len(source), args.batch_size):
        idx = list(range(j, min(j + args.batch_size, len(source))))
        frames = [source.frame(i) for i in idx]
        preds = model.predict([f.points for f in frames], args.device)
        for f, p in zip(frames, preds, strict=True):
            k = keep(p)
            names = [classes[i] for i in p.labels[k]]
            if source.kind == "kitti":
                lines = kitti_result_lines(p.boxes[k], p.scores[k], names, f.meta["kitti_calib"],
                                           f.meta["calib"])
                atomic_write_text(out / f"{f.frame_id}.txt", "".join(ln + "\n" for ln in lines))
                n += len(lines)
            else:
                from fnp.data.nuscenes_results import SampleDetections

                samples.append(SampleDetections(f.frame_id, p.boxes[k], p.scores[k], names,
                                                f.meta["lidar2ego"], f.meta["ego2global"]))
                n += int(k.sum())
    written = str(out)
    if source.kind == "nuscenes":
        import warnings

        from fnp.data.nuscenes_results import write_results

        with warnings.catch_warnings():  # the report's warnings are printed below, once
            warnings.simplefilter("ignore")
            rep = write_results(out / "results_nusc.json", samples,
                                meta={"use_camera": False, "use_lidar": True})
        for w in rep.warnings:
            print(f"fnp predict: warning: {w}", file=sys.stderr)
        written = str(rep.path)
        missing = sorted(getattr(source, "missing_sweeps", ()))
        if missing:
            print(f"fnp predict: warning: {len(missing)} absent sweep files skipped (--skip-missing), "
                  f"e.g. {missing[0]}", file=sys.stderr)
        print(json.dumps({"frames": len(source), "detections": n, "out": written, "sweeps": sweeps,
                          "missing_sweeps": len(missing)}))
        return 0
    print(json.dumps({"frames": len(source), "detections": n, "out": written}))
    return 0
