"""Cost of the seeker-fidelity steps (issue 15): `fixed` before them, with each, same run.

The workloads of ``benches/bench_kernels.py`` (its nuScenes 10-sweep, 1-sweep
and KITTI frames, built by ``bench_kernels.frame``), seeked by the Rust core
with the `fixed` knobs (`fnp._core.SeekParams()`) four ways, interleaved
round by round on one thread: `fixed` before issue 15 (no free-space
re-ranking, no sweep's ground plane, no re-centring of thin boxes), then
adding the re-ranking, the plane and the re-centring one after the other (the
last is the default); the median per frame and the ratios to the first (the
issue's budget: at most 1.5 x).

    python benches/bench_free_space.py [--repeat 15] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

import fnp
from fnp import _core

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_kernels as bk  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=15, help="interleaved rounds (default 15)")
    ap.add_argument("--threads", type=int, default=1, help="fnp threads (default 1)")
    args = ap.parse_args(argv)
    fnp.set_num_threads(args.threads)
    print(f"machine: {platform.processor() or platform.machine()}, fnp threads {args.threads}, "
          f"SIMD {fnp.simd_isa()}")
    settings = {
        "before": dict(free_space_weight=0.0, ground_plane=False, recenter=False),
        "+ free space": dict(ground_plane=False, recenter=False),
        "+ plane": dict(recenter=False),
        "fixed: + re-centring": {},
    }
    names = list(settings)
    print("| workload | " + " | ".join(f"{k} (ms)" for k in names) + " | "
          + " | ".join(f"ratio {k}" for k in names[1:]) + " |")
    print("|---|" + "---:|" * (2 * len(names) - 1))
    for name in ("nusc10", "nusc1", "kitti"):
        fr = bk.frame(name)
        kw = dict(points=fr.points, boxes2d=fr.boxes2d, cameras=fr.box_cam,
                  anchors=np.ascontiguousarray(fr.anchors[fr.box_cls]),
                  lidar_to_image=np.stack([c.P for c in fr.cams]),
                  image_sizes=np.array([[c.width, c.height] for c in fr.cams], np.float64))
        params = {k: _core.SeekParams(**v) for k, v in settings.items()}
        times: dict[str, list[float]] = {k: [] for k in params}
        for _ in range(args.repeat):
            for k, p in params.items():
                t0 = time.perf_counter()
                _core.seek(params=p, **kw)
                times[k].append(time.perf_counter() - t0)
        ms = [1e3 * float(np.median(times[k])) for k in names]
        cells = [f"{m:.2f}" for m in ms] + [f"{m / ms[0]:.2f}" for m in ms[1:]]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
