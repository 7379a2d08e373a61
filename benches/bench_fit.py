"""Cost of issue 24's steps: `fixed` as issue 15 left it and today's, same run.

Every labelled frame of the shared real data (each KITTI folder, the nuScenes keyframe's
info and the scene-0523 dataroot; GT2D protocol, as ``benches/seek_quality.py`` reads
them: real returns are what the fit works on), seeked by `fnp.seek` with
``SeekerConfig.fixed()`` and with it less issue 24's steps (``seek_quality.issue_15()``:
``fit=False``, ``density_pseudo_count=0``, ``height_weight=0``, ``exclusive_returns=False``,
``ground_sigma=0``, ``two_views=False``, ``pinhole_window=False``, ``grow_cluster=False``:
the default before issue 24), interleaved round by round on one thread. Printed: the median
time per frame of each and their ratio (the issue's budget: at most 1.5 x), and the ratio of
the fastest rounds (``min ratio``: on a shared VM, where a round's time swings by a third, the
least disturbed round of each is the steadier comparison).

    python benches/bench_fit.py [--data ../shared/data] [--repeat 7] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import seek_quality as sq  # noqa: E402


def workloads(data: Path) -> dict[str, list[dict]]:
    """name -> the `fnp.seek` keyword arguments of each frame."""
    out: dict[str, list[dict]] = {}
    if data.is_dir():
        for c in sq.kitti_cases(data, sq.kitti_sources(data)):
            out.setdefault(c["source"], []).append(c["kw"])
        for c in sq.nuscenes_cases(data) + sq.dataroot_cases(data):
            out.setdefault(c["source"], []).append(c["kw"])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=sq.DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--repeat", type=int, default=7, help="interleaved rounds (default 7)")
    ap.add_argument("--threads", type=int, default=1, help="fnp threads (default 1)")
    args = ap.parse_args(argv)
    fnp.set_num_threads(args.threads)
    print(f"machine: {platform.processor() or platform.machine()}, fnp threads {args.threads}, "
          f"SIMD {fnp.simd_isa()}")
    fixed = with_gt2d(SeekerConfig.fixed())
    configs = {"fixed, issue 15": with_gt2d(sq.issue_15()), "fixed": fixed}
    print("| workload | frames | fixed, issue 15 (ms/frame) | fixed (ms/frame) | ratio | min ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, frames in workloads(args.data).items():
        times: dict[str, list[float]] = {k: [] for k in configs}
        for _ in range(args.repeat):
            for k, cfg in configs.items():
                t0 = time.perf_counter()
                for kw in frames:
                    fnp.seek(config=cfg, **kw)
                times[k].append((time.perf_counter() - t0) / len(frames))
        med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
        low = {k: min(v) for k, v in times.items()}
        print(f"| {name} | {len(frames)} | {med['fixed, issue 15']:.2f} | {med['fixed']:.2f} | "
              f"{med['fixed'] / med['fixed, issue 15']:.2f} | {low['fixed'] / low['fixed, issue 15']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
