"""``fnp predict``: run a detector trained by ``fnp train`` on frames, write result files.

Needs torch (``pip install 'fnp[train]'``), imported only when the command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from fnp.deps import require

__all__ = ["add_arguments", "run", "seeds"]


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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="ckpt.pt written by fnp train")
    p.add_argument("--frames", nargs="+", required=True, metavar="SEED",
                   help="sim frame seeds (ints or START:STOP ranges)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--profile", default=None, help="sim profile (default: the checkpoint's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--score-threshold", type=float, default=None)


def run(args: argparse.Namespace) -> int:
    require("torch", "train", "fnp predict")
    from fnp.train import run_predict_command

    return run_predict_command(args)
