"""Cost of the seeker-fidelity steps (issue 15): `fixed` before them, with each, same run.

The workloads of ``benches/bench_kernels.py`` (its nuScenes 10-sweep, 1-sweep
and KITTI frames, built by ``bench_kernels.frame``), seeked by the Rust core
with the `fixed` knobs (`fnp._core.SeekParams()`) three ways, interleaved
round by round on one thread: without the free-space re-ranking and without
the sweep's ground plane (``free_space_weight = 0, ground_plane = False``:
`fixed` before issue 15), with the re-ranking only, and as the default (both);
the median per frame and the ratios to the first (the issue's budget: at most
1.5 x).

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
    print("| workload | before: no free space, no plane (ms) | + free space (ms) | fixed: + plane (ms) "
          "| ratio free space | ratio fixed |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in ("nusc10", "nusc1", "kitti"):
        fr = bk.frame(name)
        kw = dict(points=fr.points, boxes2d=fr.boxes2d, cameras=fr.box_cam,
                  anchors=np.ascontiguousarray(fr.anchors[fr.box_cls]),
                  lidar_to_image=np.stack([c.P for c in fr.cams]),
                  image_sizes=np.array([[c.width, c.height] for c in fr.cams], np.float64))
        params = {"before": _core.SeekParams(free_space_weight=0.0, ground_plane=False),
                  "free space": _core.SeekParams(ground_plane=False), "fixed": _core.SeekParams()}
        times: dict[str, list[float]] = {k: [] for k in params}
        for _ in range(args.repeat):
            for k, p in params.items():
                t0 = time.perf_counter()
                _core.seek(params=p, **kw)
                times[k].append(time.perf_counter() - t0)
        before, fs, fixed = (1e3 * float(np.median(times[k])) for k in params)
        cells = (f"{before:.2f}", f"{fs:.2f}", f"{fixed:.2f}", f"{fs / before:.2f}", f"{fixed / before:.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
