"""`fnp train` and `fnp predict`: the command-line side of `fnp.train`.

Kept apart from `fnp.train` so that the CLI (`fnp --help`, `fnp demo`) does not
import torch: the training module is imported only when one of these two
subcommands runs. torch comes with the ``train`` extra (``pip install fnp[train]``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from fnp.cli import Subcommand, register

__all__ = ["seeds"]

PRESET_NAMES = ("fixed", "quick", "reference")


def seeds(items: Sequence[str]) -> list[int]:
    """Frame seeds from ints and ``START:STOP`` ranges."""
    out: list[int] = []
    for it in items:
        if ":" in it:
            a, b = it.split(":", 1)
            out.extend(range(int(a), int(b)))
        else:
            out.append(int(it))
    return out


def _train_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--config", help="TrainConfig as JSON (keys of fnp.train.TrainConfig)")
    g.add_argument("--preset", choices=PRESET_NAMES, help="a named configuration")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="override one field, e.g. --set epochs=4 --set detector.voxel_size=[0.4,0.4]")
    p.add_argument("--out", default="runs/train", help="output directory (default runs/train)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/ckpt.pt")


def _predict_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="ckpt.pt written by fnp train")
    p.add_argument("--frames", nargs="+", required=True, metavar="SEED",
                   help="sim frame seeds (ints or START:STOP ranges)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--profile", default=None, help="sim profile (default: the checkpoint's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--score-threshold", type=float, default=None)


def _train(args: argparse.Namespace) -> int:
    from fnp.train import run_train_command

    return run_train_command(args)


def _predict(args: argparse.Namespace) -> int:
    from fnp.train import run_predict_command

    return run_predict_command(args)


register(Subcommand("train", "train the pillar detector with self-training (needs torch)",
                    _train_args, _train))
register(Subcommand("predict", "run a trained detector on sim frames, write LiDAR-frame labels",
                    _predict_args, _predict))
