"""GT2D recall on synthetic nuScenes frames: `reference`, `fixed`, and `fixed` without the
sweep's ground plane or without the re-centring of thin boxes.

    python benches/seek_sim_nuscenes.py [--frames 60] [--seed 5000]

Frames ``seed .. seed + frames - 1`` of `fnp.sim.make_frame` (nuScenes profile, 32 beams,
six cameras). Every object with at least 5 LiDAR points whose centre projects into a
camera is boxed in that camera (its projected 3D box, near-plane clipped) and lifted with
the GT2D protocol (`fnp.seeker.with_gt2d`); each 3D box is scored against its own object.
Columns as `benches/seek_quality.py`: found, BEV IoU >= 0.25 / 0.5, 3D IoU >= 0.25 / 0.5.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, with_gt2d
from fnp.sim import make_frame


def cases(frames: int, seed: int):
    """(frame, 2D boxes, camera per box, GT boxes, labels) per frame with an object."""
    for s in range(seed, seed + frames):
        fr = make_frame(s, "nuscenes")
        rows, cams, gts, labs = [], [], [], []
        for ci, cal in enumerate(fr.cameras):
            rects, ok = fnp.project_boxes(fr.boxes, cal, mode="clip")
            u, v, depth = fnp.project_points(fr.boxes[:, :3], cal).T
            centre_in = (depth > 0.5) & (u >= 0) & (u < cal.width) & (v >= 0) & (v < cal.height)
            size_ok = ((rects[:, 2] - rects[:, 0]) >= 1) & ((rects[:, 3] - rects[:, 1]) >= 1)
            for i in np.nonzero(ok & centre_in & size_ok & (fr.num_points >= 5))[0]:
                rows.append(rects[i])
                cams.append(ci)
                gts.append(fr.boxes[i])
                labs.append(fr.names[i])
        if rows:
            yield fr, np.array(rows, np.float32), np.array(cams), np.array(gts, np.float32), labs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=5000)
    args = ap.parse_args(argv)
    fixed = with_gt2d(SeekerConfig.fixed())
    cfgs = {"reference": with_gt2d(SeekerConfig.reference()), "fixed": fixed,
            "fixed, no ground plane": replace(fixed, ground_plane=False),
            "fixed, no re-centring": replace(fixed, recenter=False)}
    got: dict[str, list[tuple[float, float, float]]] = {k: [] for k in cfgs}
    for fr, b2, cams, gt, labs in cases(args.frames, args.seed):
        for name, cfg in cfgs.items():
            res = fnp.seek(fr.points, b2, fr.cameras, cameras=cams, labels=labs, config=cfg)
            for i in range(len(gt)):
                bev = iou3 = 0.0
                if res.valid[i]:
                    bev = float(fnp.iou_bev(res.boxes[i : i + 1], gt[i : i + 1])[0, 0])
                    iou3 = float(fnp.iou_3d(res.boxes[i : i + 1], gt[i : i + 1])[0, 0])
                got[name].append((float(res.valid[i]), bev, iou3))
    print(f"synthetic nuScenes, frames {args.seed}..{args.seed + args.frames - 1}, GT2D")
    print("| method | n | found | BEV@0.25 | BEV@0.5 | 3D@0.25 | 3D@0.5 |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, rows in got.items():
        a = np.array(rows).reshape(-1, 3)
        cells = [a[:, 0].mean(), (a[:, 1] >= 0.25).mean(), (a[:, 1] >= 0.5).mean(),
                 (a[:, 2] >= 0.25).mean(), (a[:, 2] >= 0.5).mean()]
        print(f"| {name} | {len(a)} | " + " | ".join(f"{c:.3f}" for c in cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
