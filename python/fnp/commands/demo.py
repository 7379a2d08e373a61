"""``fnp demo``: the seeker on a synthetic urban benchmark (no data needed); see `fnp.demo`."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import fnp.demo

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (fnp.demo.__doc__ or "").split("\n", 2)[2].strip()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=30, metavar="N",
                   help="synthetic frames to generate (default: 30)")
    p.add_argument("--split", choices=("setting1", "setting2", "setting3"), default="setting1",
                   help="base/novel split of fnp.eval.SPLITS; only the novel classes' 2D "
                        "detections are lifted (default: setting1)")
    p.add_argument("--profile", choices=("nuscenes", "kitti"), default="nuscenes",
                   help="nuscenes: 6 cameras + 32-beam LiDAR; kitti: front camera + 64-beam "
                        "(default: nuscenes)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the pictures and results.md (default: a new temporary folder, "
                        "printed at the end)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the first frame; frame i uses S + i (default: 0)")
    p.add_argument("--pictures", type=int, default=3, metavar="K",
                   help="frames to draw (a BEV and a camera PNG each; default: 3, 0 = none)")


def run(args: argparse.Namespace) -> int:
    # never the current folder unasked: a fresh temporary folder unless --out says where
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="fnp-demo-"))
    res = fnp.demo.run_demo(args.frames, args.split, args.profile, out, args.seed, args.pictures)
    print(res.table)
    names = ", ".join(["results.md", *(p.name for p in res.pictures)])
    print(f"\nwritten to {out}/: {names}")
    return 0

