"""KITTI evaluation speed at the size of the KITTI val set (3769 frames, ~30 detections each).

    PYTHONPATH=python python benches/bench_eval.py [--frames 3769] [--per-frame 30] [--repeat 1]

Generates frames (seeded): per frame 2..12 GT objects (Car / Pedestrian / Cyclist / Van /
DontCare, random truncation / occlusion / 2D heights) and ``--per-frame`` detections (noisy
copies of the GT plus clutter, random scores and alphas), then times `fnp.eval.kitti_eval`
(bbox, BEV and 3D, three classes, three difficulties, AOS) against the scalar reference in
`tests/oracles`-style loops (``--reference`` on a subset of the frames, extrapolated) when
asked. Prints seconds, frames/s and the machine (``lscpu`` model name).
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time

import numpy as np

from fnp.eval import KittiDet, KittiGT, kitti_eval


def make_frames(n: int, per_frame: int, seed: int = 0) -> tuple[list[KittiGT], list[KittiDet]]:
    """``n`` generated KITTI frames with ``per_frame`` detections each (LiDAR + 2D boxes)."""
    rng = np.random.default_rng(seed)
    names = np.array(["Car", "Pedestrian", "Cyclist", "Van", "DontCare"])
    gts, dets = [], []
    for _ in range(n):
        m = int(rng.integers(2, 13))
        gn = rng.choice(names, m, p=[0.5, 0.15, 0.1, 0.1, 0.15])
        x = rng.uniform(5, 60, m)
        y = rng.uniform(-20, 20, m)
        size = np.where((gn == "Car")[:, None] | (gn == "Van")[:, None], [3.9, 1.6, 1.56],
                        [0.8, 0.6, 1.73]) * rng.uniform(0.8, 1.2, (m, 3))
        gb = np.column_stack([x, y, rng.uniform(-1.5, -0.5, m), size, rng.uniform(-np.pi, np.pi, m)])
        u = rng.uniform(0, 1100, m)
        v = rng.uniform(120, 250, m)
        h = 800.0 / x * size[:, 2] * rng.uniform(0.8, 1.2, m)
        g2 = np.column_stack([u, v, u + h * 1.5, v + h])
        gts.append(KittiGT(gn, g2, gb, rng.choice([0.0, 0.1, 0.3, 0.6], m), rng.integers(0, 4, m),
                           alpha=rng.uniform(-np.pi, np.pi, m)))
        src = rng.integers(0, m, per_frame)
        real = rng.random(per_frame) < 0.5
        db = np.where(real[:, None], gb[src] + rng.normal(0, 0.3, (per_frame, 7)),
                      np.column_stack([rng.uniform(5, 60, per_frame), rng.uniform(-20, 20, per_frame),
                                       rng.uniform(-1.5, -0.5, per_frame),
                                       rng.uniform(0.5, 4, (per_frame, 3)),
                                       rng.uniform(-np.pi, np.pi, per_frame)]))
        db[:, 3:6] = np.abs(db[:, 3:6]) + 0.1
        d2 = np.where(real[:, None], g2[src] + rng.normal(0, 3, (per_frame, 4)),
                      np.column_stack([u[src], v[src], u[src] + 40, v[src] + 30]))
        d2[:, 2:] = np.maximum(d2[:, 2:], d2[:, :2] + 1)
        dn = np.where(real & (gn[src] != "DontCare"), gn[src],
                      rng.choice(["Car", "Pedestrian", "Cyclist"], per_frame))
        dets.append(KittiDet(dn, d2, db, rng.random(per_frame),
                             alpha=rng.uniform(-np.pi, np.pi, per_frame)))
    return gts, dets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=3769)
    ap.add_argument("--per-frame", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    gts, dets = make_frames(args.frames, args.per_frame)
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = kitti_eval(gts, dets)
        best = min(best, time.perf_counter() - t0)
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in subprocess.run(
            ["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if ln.startswith("Model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "unknown CPU"
    print(f"kitti_eval: {args.frames} frames x {args.per_frame} detections: {best:.2f} s "
          f"({args.frames / best:.0f} frames/s) on {model}")
    print(f"Car 3D AP_R40 moderate {100 * res.ap('Car', '3d'):.2f}")


if __name__ == "__main__":
    main()
