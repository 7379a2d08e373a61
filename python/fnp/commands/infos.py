"""``fnp infos``: write OpenPCDet / mmdetection3d info files from a dataset as downloaded.

    fnp infos --kitti DIR [--split S | --frames ID ...] --format openpcdet|mmdet3d --out FILE
    fnp infos --nuscenes DATAROOT --format openpcdet|mmdet3d [--sweeps N] [--version V]
              [--scenes NAME ... | --split S] --out FILE

The files are those the frameworks' ``create_data`` step writes (see `fnp.data.make_infos`),
every field included, so ``fnp export``, ``fnp seek`` and the frameworks need nothing else:

* ``--kitti DIR``: a KITTI object folder (``calib/``, ``image_2/``, ``label_2/``,
  ``velodyne/``, or its parent holding ``training/``); frames from ``--frames``, from
  ``ImageSets/<--split>.txt``, or every frame with a calib file. ``openpcdet``:
  ``kitti_infos_<split>.pkl``; ``mmdet3d``: the v1.x ``dict(metainfo, data_list)``.
  ``num_points_in_gt`` is counted as each framework counts it, on the image field of view of
  ``velodyne/`` (or of ``velodyne_reduced/``, which holds those points, when the full scan is
  absent).
* ``--nuscenes DATAROOT``: a nuScenes devkit dataroot (``samples/``, ``sweeps/``,
  ``v1.0-*/``; tables read directly, no devkit needed); keyframes of ``--scenes`` or of the
  devkit split ``--split`` (default: every scene). ``--sweeps``: the converters'
  ``max_sweeps`` (10). ``openpcdet`` writes ``cams`` as ``--with_cam`` does.

``--out``: ``.pkl`` (a pickle of builtins and numpy arrays) or ``.json`` (the same values).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--kitti", metavar="DIR", help="a KITTI object folder (or its parent with training/)")
    src.add_argument("--nuscenes", metavar="DATAROOT", help="a nuScenes devkit dataroot")
    p.add_argument("--format", required=True, choices=("openpcdet", "mmdet3d"), help="whose infos to write")
    p.add_argument("--out", required=True, type=Path, metavar="FILE", help="the info file (.pkl or .json)")
    p.add_argument("--split", metavar="S",
                   help="KITTI: ImageSets/S.txt (or a path to such a file); nuScenes: a devkit split "
                        "(train, val, test, mini_train, mini_val, ...; else a name in "
                        "<version>/splits.json)")
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI: these frame ids")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                   help="KITTI: image size of frames without an image_2 file")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuScenes: these scenes (default: all)")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuScenes: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--sweeps", type=int, default=10, metavar="N",
                   help="nuScenes: max_sweeps of the converters (default: 10)")


def run(args: argparse.Namespace) -> int:
    from fnp.lock import command_line, output_lock

    with output_lock(args.out, command_line(args)):  # one writer per --out (fnp.lock)
        return _infos(args)


def _infos(args: argparse.Namespace) -> int:
    from fnp.data import make_infos

    if args.out.suffix not in (".pkl", ".json"):
        raise ValueError(f"--out {args.out}: expected a .pkl or .json file name")
    if args.kitti is not None:
        if args.scenes or args.nusc_version:
            print("fnp infos: error: --scenes / --version are for --nuscenes", file=sys.stderr)
            return 2
        if args.split and args.frames:
            print("fnp infos: error: give --split or --frames, not both", file=sys.stderr)
            return 2
        ids = make_infos.kitti_frame_ids(args.kitti, args.split, args.frames)
        hw = None if args.image_size is None else (args.image_size[1], args.image_size[0])
        if args.format == "openpcdet":
            obj: object = make_infos.kitti_openpcdet_infos(args.kitti, ids, hw)
        else:
            obj = make_infos.kitti_mmdet3d_infos(args.kitti, ids, hw)
        n = len(ids)
    else:
        if args.frames or args.image_size:
            print("fnp infos: error: --frames / --image-size are for --kitti", file=sys.stderr)
            return 2
        if args.sweeps < 0:
            raise ValueError(f"--sweeps: expected >= 0, got {args.sweeps}")
        if args.format == "openpcdet":
            lst = make_infos.nuscenes_openpcdet_infos(args.nuscenes, args.nusc_version, args.scenes,
                                                      args.split, max(args.sweeps, 1))
            obj, n = lst, len(lst)
        else:
            d = make_infos.nuscenes_mmdet3d_infos(args.nuscenes, args.nusc_version, args.scenes,
                                                  args.split, args.sweeps)
            obj, n = d, len(d["data_list"])
    make_infos.save_infos(obj, args.out)
    print(f"fnp infos: {n} frames -> {args.out} ({args.format})")
    return 0
