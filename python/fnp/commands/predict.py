"""``fnp predict``: run a detector trained by ``fnp train`` and write result files.

    fnp predict RUN/ckpt.pt --data kitti:DIR [--split val | --frame-ids ID ...] --out DIR
    fnp predict RUN/ckpt.pt --data nuscenes:INFO --out DIR
    fnp predict RUN/ckpt.pt --frames SEED ... --out DIR        (synthetic frames)

* KITTI: one result file per frame, ``DIR/<id>.txt``, 16 columns (the label
  columns and the score; 2D boxes are the projected 3D boxes clipped to
  image_2; boxes that project outside the image are not written), the format
  ``fnp eval DIR KITTI_DIR`` and the KITTI devkit read. Every frame gets a file.
* nuScenes: ``DIR/results_nusc.json`` in the nuScenes devkit's detection
  results format (boxes moved to the global frame with each sample's
  ``lidar2ego`` / ``ego2global``; size ``[w, l, h]``, rotation a ``[w, x, y, z]``
  quaternion; velocity 0 and each class's default attribute, since the detector
  predicts neither). A ``.pkl`` info is unpickled: use only trusted info files.
* synthetic (``--frames``): ``DIR/<seed>.txt`` with ``name x y z dx dy dz
  heading score`` per line (LiDAR frame, z centre) and ``DIR/<seed>.json``.

The checkpoint is loaded weights-only: a file crafted to run code is refused.
Needs torch (``pip install 'fnp[train]'``), imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.deps import require

__all__ = ["DESCRIPTION", "add_arguments", "kitti_result_lines", "nuscenes_result_boxes", "run", "seeds"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()

#: nuScenes devkit: the attribute written for each class when none is predicted
#: (mmdetection3d's NuScenesDataset.DefaultAttribute).
NUSC_DEFAULT_ATTRIBUTE = {
    "car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
    "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider", "barrier": "",
    "traffic_cone": "",
}  # fmt: skip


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
    src.add_argument("--data", metavar="kitti:DIR|nuscenes:INFO",
                     help="real frames (a .pkl info is unpickled: trusted files only)")
    src.add_argument("--frames", nargs="+", metavar="SEED",
                     help="sim frame seeds (ints or START:STOP ranges)")
    p.add_argument("--split", help="KITTI ImageSets split (default: every frame with a calib file)")
    p.add_argument("--frame-ids", nargs="+", metavar="ID", help="KITTI frame ids")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--profile", default=None, help="sim profile (default: the checkpoint's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--score-threshold", type=float, default=None,
                   help="drop detections below this score (default: keep the detector's)")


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


def _quaternion(rot: NDArray[np.float64]) -> list[float]:
    """(3, 3) rotation -> ``[w, x, y, z]`` (Shepperd's method, w >= 0)."""
    m = rot
    t = m[0, 0] + m[1, 1] + m[2, 2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    if q[0] < 0:
        q = [-v for v in q]
    return [float(v) for v in q]


def nuscenes_result_boxes(token: str, boxes: NDArray[np.float64], scores: NDArray[np.float64],
                          names: Sequence[str], lidar2ego: NDArray[np.float64],
                          ego2global: NDArray[np.float64]) -> list[dict[str, Any]]:
    """Devkit result boxes of one sample from LIDAR_TOP boxes (gravity centre)."""
    t = np.asarray(ego2global, np.float64) @ np.asarray(lidar2ego, np.float64)  # LiDAR -> global
    out = []
    for b, s, n in zip(np.asarray(boxes, np.float64).reshape(-1, 7), scores, names, strict=True):
        c, h = math.cos(b[6]), math.sin(b[6])
        rz = np.array([[c, -h, 0.0], [h, c, 0.0], [0.0, 0.0, 1.0]])
        out.append({
            "sample_token": token,
            "translation": (t[:3, :3] @ b[:3] + t[:3, 3]).tolist(),
            "size": [float(b[4]), float(b[3]), float(b[5])],  # devkit: w, l, h
            "rotation": _quaternion(t[:3, :3] @ rz),
            "velocity": [0.0, 0.0],
            "detection_name": n,
            "detection_score": float(s),
            "attribute_name": NUSC_DEFAULT_ATTRIBUTE.get(n, ""),
        })
    return out


def run(args: argparse.Namespace) -> int:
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

    model = PillarCenterNet(cfg.detector).to(args.device)
    model.load_state_dict(ck["model"])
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

    source = parse_data_spec(args.data, split=args.split, frames=args.frame_ids, require_labels=False)
    n = 0
    results: dict[str, list[dict[str, Any]]] = {}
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
                results[f.frame_id] = nuscenes_result_boxes(
                    f.frame_id, p.boxes[k], p.scores[k], names, f.meta["lidar2ego"], f.meta["ego2global"])
                n += int(k.sum())
    written = str(out)
    if source.kind == "nuscenes":
        doc = {"meta": {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False,
                        "use_external": False}, "results": results}
        written = str(atomic_write_text(out / "results_nusc.json", json.dumps(doc)))
    print(json.dumps({"frames": len(source), "detections": n, "out": written}))
    return 0
