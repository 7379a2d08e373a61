"""``fnp train``: train the pillar detector with the paper's self-training rounds.

The training module (`fnp.train`, torch) is imported only when the command
runs; torch comes with the ``train`` extra (``pip install 'fnp[train]'``).
"""

from __future__ import annotations

import argparse

from fnp.deps import require

__all__ = ["PRESET_NAMES", "add_arguments", "run"]

PRESET_NAMES = ("fixed", "quick", "reference")


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--config", help="TrainConfig as JSON (keys of fnp.train.TrainConfig)")
    g.add_argument("--preset", choices=PRESET_NAMES, help="a named configuration")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="override one field, e.g. --set epochs=4 --set detector.voxel_size=[0.4,0.4]")
    p.add_argument("--out", default="runs/train", help="output directory (default runs/train)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/ckpt.pt")


def run(args: argparse.Namespace) -> int:
    require("torch", "train", "fnp train")
    from fnp.train import run_train_command

    return run_train_command(args)
