"""Throughput of the synthetic benchmark generator `fnp.sim`.

Run::

    python benches/bench_sim.py            # 20 frames per profile
    python benches/bench_sim.py --frames 50

Prints frames/s for the "nuscenes" and "kitti" profiles (scene + LiDAR ray cast
+ cameras + simulated detections, one process, numpy only), a per-stage split,
and the mean point / object / detection counts.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fnp.sim import (
    PROFILES,
    SceneConfig,
    detect,
    kitti_cameras,
    make_frame,
    make_scene,
    nuscenes_cameras,
    scan,
)


def bench(profile: str, frames: int, seed: int = 1000) -> None:
    make_frame(seed - 1, profile)  # warm-up (imports, caches)
    t0 = time.perf_counter()
    pts, objs, dets = [], [], []
    for i in range(frames):
        fr = make_frame(seed + i, profile)
        pts.append(len(fr.points))
        objs.append(len(fr.boxes))
        dets.append(len(fr.detections))
    total = time.perf_counter() - t0
    # per stage, same seeds
    cfg = SceneConfig.kitti() if profile == "kitti" else SceneConfig.nuscenes()
    stage = np.zeros(3)
    for i in range(frames):
        a = time.perf_counter()
        sc = make_scene(np.random.default_rng([seed + i, 1]), cfg)
        b = time.perf_counter()
        scan(sc, PROFILES[profile], np.random.default_rng([seed + i, 2]))
        c = time.perf_counter()
        cams = kitti_cameras() if profile == "kitti" else nuscenes_cameras()
        detect(sc, cams, np.random.default_rng([seed + i, 3]))
        d = time.perf_counter()
        stage += (b - a, c - b, d - c)
    ms = 1e3 * stage / frames
    print(f"{profile:9s} {frames / total:6.1f} frames/s  ({1e3 * total / frames:.1f} ms/frame: "
          f"scene {ms[0]:.1f}, lidar {ms[1]:.1f}, cameras+detector {ms[2]:.1f} ms)  "
          f"points {np.mean(pts):.0f}, objects {np.mean(objs):.1f}, detections {np.mean(dets):.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    for profile in ("nuscenes", "kitti"):
        bench(profile, args.frames)


if __name__ == "__main__":
    main()
