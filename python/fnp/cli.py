"""The ``fnp`` command line (also ``python -m fnp``).

Each subcommand lives in its own module of `fnp.commands`, listed in
`COMMANDS` with its one-line help. A command module defines
``add_arguments(parser)`` and ``run(args) -> int`` (and may set ``DESCRIPTION``
for ``fnp NAME --help``). Only the module of the command being run is imported,
so ``fnp --help`` is fast and a missing optional dependency (torch,
transformers, scikit-learn) affects only the commands that need it.

Errors a user can cause (bad arguments or files, unwritable output, a full
disk, a missing extra) are printed as one line ``fnp CMD: error: ...`` with exit
code 1 (2 for usage errors and missing extras), never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from collections.abc import Sequence
from types import ModuleType

from fnp.deps import MissingDependency

__all__ = ["COMMANDS", "build_parser", "main"]

#: name -> (module, one-line help), in the order of ``fnp --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fnp.commands.demo",
             "run the seeker on a synthetic urban benchmark and print recall / AP (no data needed)"),
    "detect": ("fnp.commands.detect",
               "run an open-vocabulary 2D detector (OWLv2, OWL-ViT, Grounding DINO) over a dataset's images"),
    "seek": ("fnp.commands.seek", "lift 2D boxes (labels or detections) to 3D boxes for a dataset"),
    "infos": ("fnp.commands.infos",
              "write OpenPCDet / mmdet3d info files from KITTI folders or a nuScenes devkit dataroot"),
    "export": ("fnp.commands.export", "write pseudo-labels as OpenPCDet / mmdet3d infos or KITTI labels"),
    "eval": ("fnp.commands.eval", "evaluate results (KITTI AP / AOS, nuScenes mAP / NDS)"),
    "train": ("fnp.commands.train", "train the pillar detector with self-training (needs fnp[train])"),
    "predict": ("fnp.commands.predict", "run a trained detector on frames and write result files"),
    "relabel": ("fnp.commands.relabel",
                "one self-training round through files (EMA threshold, merge, memory bank) for an "
                "external detector's predictions"),
}


def _load(name: str) -> ModuleType:
    return importlib.import_module(COMMANDS[name][0])


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``fnp`` parser; only ``command``'s module is imported for its arguments."""
    from fnp import __version__

    parser = argparse.ArgumentParser(
        prog="fnp",
        description="Find n' Propagate: open-vocabulary 3D boxes from 2D boxes and LiDAR.",
    )
    parser.add_argument("--version", action="version", version=f"fnp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        if name != command:
            sub.add_parser(name, help=help_)
            continue
        mod = _load(name)
        p = sub.add_parser(
            name,
            help=help_,
            description=getattr(mod, "DESCRIPTION", None) or help_,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fnp`` / ``python -m fnp``; returns the exit code.

    Ctrl-C anywhere in here, the command module's imports included, is the one line
    ``fnp CMD: interrupted`` and exit code 130 (128 + SIGINT, as a shell reports it)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in args_list if not a.startswith("-")), None)
    if command not in COMMANDS:
        command = None
    try:
        return _main(command, args_list)
    except KeyboardInterrupt:
        print(f"fnp {command}: interrupted" if command else "fnp: interrupted", file=sys.stderr)
        return 130


def _main(command: str | None, args_list: list[str]) -> int:
    try:
        parser = build_parser(command)
    except MissingDependency as e:
        print(f"fnp {command}: error: {e}", file=sys.stderr)
        return 2
    args = parser.parse_args(args_list)
    run = getattr(args, "_run", None)
    # for the holder record of output locks (fnp.lock): who writes an output, started how
    args._command_line = shlex.join(["fnp", *args_list])
    if run is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(run(args))
    except MissingDependency as e:
        print(f"fnp {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, OSError, EOFError) as e:
        # OSError covers a missing file, an unwritable or full --out, a directory
        # where a file was expected; ValueError covers bad values and corrupt files.
        print(f"fnp {args.command}: error: {e}", file=sys.stderr)
        return 1
