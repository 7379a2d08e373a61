"""``fnp seek``: lift a dataset's 2D boxes to 3D boxes with the Greedy Box Seeker.

* ``fnp seek KITTI_DIR --out OUT_DIR [--preset fixed|reference] [--frames ID ...]
  [--gt2d] [--method seeker|cluster]``: every KITTI frame with a ``label_2`` file.
  The label 2D boxes and class names are the input (there is no 2D detector
  here; a result file with a 16th score column works too, its scores are the 2D
  scores). DontCare rows and classes without an anchor (e.g. Misc) are skipped
  and counted. One KITTI result file per frame, ``OUT_DIR/<id>.txt``, holding
  the valid 3D boxes with their 2D box and the 2D score as the 16th column
  (`fnp.data.kitti.format_label_lines`); a frame without valid boxes gets an
  empty file.
* ``fnp seek --nuscenes INFO_FILE --out OUT_DIR``: every sample of an
  mmdetection3d v1.x info file, with each camera's ``cam_instances`` 2D boxes as
  the input (classes -1 skipped). nuScenes boxes are in the LIDAR_TOP frame,
  which KITTI result lines cannot express, so each sample gets
  ``OUT_DIR/<sample token>.json`` (or ``<index>.json`` without a token)::

      {"token": str, "box_layout": "x y z dx dy dz heading (LIDAR_TOP, m, rad, z centre)",
       "boxes": [[7 floats] * K], "labels": [K str], "scores": [K 2D scores],
       "oracle_scores": [K], "valid": [K bool], "reason": [K str],
       "cameras": [K camera names], "boxes2d": [[x1, y1, x2, y2] * K]}

  with one row per input 2D box (invalid rows included, boxes zero).

``--gt2d`` is the paper's GT2D protocol for label boxes: it turns the 2D score
threshold and the 2D NMS off (`fnp.seeker.with_gt2d`). Progress goes to stderr
(tqdm when installed), the one-line summary to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

from fnp.io import atomic_write_text, ensure_dir
from fnp.progress import progress

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kitti_dir", nargs="?", metavar="KITTI_DIR",
                   help="KITTI object folder (holding calib/, label_2/, velodyne*/, image_2/, "
                        "or their parent training/)")  # fmt: skip
    p.add_argument("--nuscenes", metavar="INFO_FILE",
                   help="an mmdetection3d v1.x nuScenes info file (.pkl or .json) instead; "
                        "a .pkl is unpickled, which can run code: use only trusted .pkl "
                        "files (the .json form is plain data)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="OUT_DIR", help="output folder (created)")
    p.add_argument("--preset", choices=("fixed", "reference"), default="fixed",
                   help="seeker preset (default: fixed); see fnp.SeekerConfig")  # fmt: skip
    p.add_argument("--method", choices=("seeker", "cluster"), default="seeker",
                   help="seeker: the Greedy Box Seeker (default); cluster: the frustum "
                        "DBSCAN baseline (fnp.baselines.cluster_seek)")  # fmt: skip
    p.add_argument("--frames", nargs="+", metavar="ID",
                   help="KITTI frame ids (default: every frame with a label_2 file)")  # fmt: skip
    p.add_argument("--gt2d", action="store_true",
                   help="GT2D protocol: no 2D score threshold, no 2D NMS")  # fmt: skip


def _frame_ids(ids: Iterable[str]) -> list[str]:
    return [f"{int(i):06d}" if i.isdigit() else i for i in ids]


class _Tally:
    def __init__(self) -> None:
        self.frames = 0
        self.boxes = 0
        self.valid = 0
        self.invalid: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()

    def add(self, valid: Sequence[bool], reasons: Sequence[str]) -> None:
        self.frames += 1
        self.boxes += len(valid)
        self.valid += int(sum(bool(v) for v in valid))
        self.invalid.update(r for v, r in zip(valid, reasons, strict=True) if not v)

    def summary(self, seconds: float) -> str:
        skipped = sum(self.skipped.values())
        skip = ""
        if skipped:
            skip = " (" + ", ".join(f"{k} {v}" for k, v in self.skipped.most_common()) + ")"
        inv = ", ".join(f"{k} {v}" for k, v in self.invalid.most_common()) or "none"
        return (
            f"fnp seek: {self.frames} frames, {self.boxes} 2D boxes, {skipped} skipped{skip}, "
            f"{self.valid} valid 3D boxes, invalid: {inv}, {seconds:.2f} s"
        )


def _runner(args: argparse.Namespace) -> tuple[Callable[..., Any], Any, set[str]]:
    """(function, config, class names with an anchor) for --method/--preset/--gt2d."""
    from fnp.seeker import SeekerConfig, seek, with_gt2d

    seeker_cfg = SeekerConfig.reference() if args.preset == "reference" else SeekerConfig.fixed()
    known = set(seeker_cfg.anchors)
    if args.method == "cluster":
        from fnp.baselines import ClusterConfig, cluster_seek
        from fnp.deps import require

        require("sklearn", "baselines", "fnp seek --method cluster")

        ccfg = ClusterConfig()
        if args.gt2d:
            ccfg = replace(ccfg, nms_2d=None, min_score=0.0)
        return cluster_seek, ccfg, known
    return seek, (with_gt2d(seeker_cfg) if args.gt2d else seeker_cfg), known


@contextmanager
def _frame_context(where: str) -> Iterator[None]:
    """Prefix a ValueError of the seeker (bad values read from a file) with the frame."""
    try:
        yield
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from e


def _seek_kitti(args: argparse.Namespace, out: Path) -> _Tally:
    import numpy as np

    from fnp.data import kitti

    fn, cfg, known = _runner(args)
    root = Path(args.kitti_dir)
    split = kitti._split_dir(root)
    ids = _frame_ids(args.frames) if args.frames else kitti.list_frames(root)
    with_labels = [i for i in ids if (split / "label_2" / f"{i}.txt").is_file()]
    if args.frames and len(with_labels) < len(ids):
        missing = sorted(set(ids) - set(with_labels))
        raise FileNotFoundError(f"no label_2 file for frame(s) {missing} under {split / 'label_2'}")
    if not with_labels:
        raise FileNotFoundError(f"no KITTI frame with a label_2 file under {split}")
    tally = _Tally()
    for fid in progress(with_labels, "fnp seek"):
        fr = kitti.load_frame(root, fid)
        lab = fr.labels
        assert lab is not None  # every frame here has a label file
        keep = []
        for i, name in enumerate(lab.names):
            if name == "DontCare":
                tally.skipped["DontCare"] += 1
            elif name not in known:
                tally.skipped[name] += 1
            else:
                keep.append(i)
        names = [lab.names[i] for i in keep]
        with _frame_context(f"frame {fid} ({split / 'label_2' / f'{fid}.txt'}, "
                            f"{split / 'calib' / f'{fid}.txt'})"):  # fmt: skip
            res = fn(
                fr.points,
                lab.boxes2d[keep].reshape(-1, 4),
                fr.calib,
                labels=names,
                scores=None if lab.scores is None else lab.scores[keep],
                config=cfg,
            )
        tally.add(res.valid.tolist(), res.reason)
        v = np.nonzero(res.valid)[0]
        lines = kitti.format_label_lines(
            [res.labels[i] for i in v],
            res.boxes2d[v],
            res.boxes[v],
            res.scores2d[v],
            fr.kitti_calib,
        )
        kitti.write_label_file(out / f"{fid}.txt", lines)
    return tally


def _seek_nuscenes(args: argparse.Namespace, out: Path) -> _Tally:
    from fnp.data import nuscenes

    fn, cfg, known = _runner(args)
    info_path = Path(args.nuscenes)
    n = len(nuscenes._load_info(info_path)["data_list"])
    if n == 0:
        raise ValueError(f"{info_path}: the info file has no samples")
    tally = _Tally()
    for index in progress(list(range(n)), "fnp seek"):
        fr = nuscenes.load_info_frame(info_path, index)
        cb = fr.cam_boxes
        keep = []
        for i, c in enumerate(cb.labels.tolist()):
            name = nuscenes.CLASSES[c] if c >= 0 else "ignore"
            if name not in known:
                tally.skipped[name] += 1
            else:
                keep.append(i)
        names = [nuscenes.CLASSES[int(cb.labels[i])] for i in keep]
        with _frame_context(f"{info_path}: sample {index}"):
            res = fn(
                fr.points,
                cb.boxes2d[keep].reshape(-1, 4),
                fr.cameras,
                labels=names,
                cameras=cb.camera[keep],
                config=cfg,
            )
        tally.add(res.valid.tolist(), res.reason)
        doc = {
            "token": fr.token,
            "box_layout": "x y z dx dy dz heading (LIDAR_TOP, m, rad, z centre)",
            "boxes": res.boxes.astype(float).round(5).tolist(),
            "labels": res.labels,
            "scores": res.scores2d.astype(float).tolist(),
            "oracle_scores": res.score.astype(float).round(6).tolist(),
            "valid": res.valid.tolist(),
            "reason": res.reason,
            "cameras": [fr.cameras[int(c)].name for c in res.cameras],
            "boxes2d": res.boxes2d.astype(float).round(3).tolist(),
        }
        stem = fr.token or f"{index:06d}"
        atomic_write_text(out / f"{stem}.json", json.dumps(doc, indent=1) + "\n")
    return tally


def run(args: argparse.Namespace) -> int:
    if (args.kitti_dir is None) == (args.nuscenes is None):
        print(
            "fnp seek: error: give exactly one of KITTI_DIR or --nuscenes INFO_FILE",
            file=sys.stderr,
        )
        return 2
    if args.nuscenes is not None and args.frames:
        print("fnp seek: error: --frames applies to KITTI_DIR only", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    out = ensure_dir(args.out, "--out")
    tally = _seek_kitti(args, out) if args.kitti_dir is not None else _seek_nuscenes(args, out)
    print(tally.summary(time.perf_counter() - t0))
    return 0
