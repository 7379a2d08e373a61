"""KITTI evaluation speed at the size of the KITTI val set (3769 frames, ~30 detections each).

    PYTHONPATH=python python benches/bench_eval.py [--frames 3769] [--per-frame 30]
        [--reference-frames 400] [--repeat 1]

Generates frames (seeded): per frame 2..12 GT objects (Car / Pedestrian / Cyclist / Van /
DontCare, random truncation / occlusion / 2D heights) and ``--per-frame`` detections (noisy
copies of the GT plus clutter, random scores and alphas), then times `fnp.eval.kitti_eval`
(bbox, BEV and 3D, three classes, three difficulties, AOS) on all frames. The reference,
the former per-frame implementation (`benches/reference/kitti_eval.py`), runs in the same
process on the first ``--reference-frames`` frames, with the batched code on the same
frames: the curves must be identical (exit status 1 otherwise), and the ratio of the two
times is the speed-up on identical work. Prints seconds, frames/s and the machine
(``lscpu`` model name). The goal: the full set in at most 10 s.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fnp.eval import KittiDet, KittiGT, kitti_eval

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import kitti_eval as ref  # noqa: E402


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
        noisy = gb[src] + rng.normal(0, 1, (per_frame, 7)) * [0.15, 0.15, 0.05, 0, 0, 0, 0.05]
        noisy[:, 3:6] *= rng.uniform(0.9, 1.1, (per_frame, 3))
        db = np.where(real[:, None], noisy,
                      np.column_stack([rng.uniform(5, 60, per_frame), rng.uniform(-20, 20, per_frame),
                                       rng.uniform(-1.5, -0.5, per_frame),
                                       rng.uniform(0.5, 4, (per_frame, 3)),
                                       rng.uniform(-np.pi, np.pi, per_frame)]))
        db[:, 3:6] = np.abs(db[:, 3:6]) + 0.1
        d2 = np.where(real[:, None], g2[src] + rng.normal(0, 1.5, (per_frame, 4)),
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
    ap.add_argument("--reference-frames", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    gts, dets = make_frames(args.frames, args.per_frame)

    def timed(fn, *a):
        best, out = np.inf, None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            out = fn(*a)
            best = min(best, time.perf_counter() - t0)
        return best, out

    best, res = timed(kitti_eval, gts, dets)
    n_ref = min(args.reference_frames, args.frames)
    ok = True
    if n_ref > 0:
        rg = [ref.KittiGT(g.names, g.boxes2d, g.boxes, g.truncated, g.occluded) for g in gts[:n_ref]]
        rd = [ref.KittiDet(d.names, d.boxes2d, d.boxes, d.scores) for d in dets[:n_ref]]
        t_ref, r_ref = timed(ref.kitti_eval, rg, rd)
        t_new, r_new = timed(kitti_eval, gts[:n_ref], dets[:n_ref])
        ok = all(np.array_equal(getattr(r_ref, k), getattr(r_new, k))
                 for k in ("precision", "recall", "ap_r40", "ap_r11", "num_valid_gt"))
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in subprocess.run(
            ["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if ln.startswith("Model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "unknown CPU"
    print(f"machine: {model}")
    print(f"kitti_eval (batched): {args.frames} frames x {args.per_frame} detections: {best:.2f} s "
          f"({args.frames / best:.0f} frames/s); goal <= 10 s: {'met' if best <= 10 else 'MISSED'}")
    if n_ref > 0:
        print(f"same {n_ref} frames: reference (per-frame) {t_ref:.2f} s, batched {t_new:.2f} s, "
              f"speed-up {t_ref / t_new:.1f}x; curves identical: {ok}")
        print(f"reference extrapolated to {args.frames} frames: {t_ref * args.frames / n_ref:.1f} s")
    print(f"Car 3D AP_R40 moderate {100 * res.ap('Car', '3d'):.2f}")
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
