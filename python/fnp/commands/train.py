"""``fnp train``: train the pillar detector with the paper's self-training rounds.

    fnp train --data kitti:DIR [--split train] [--pseudo-labels SEEK_DIR] [--novel CLASS ...]
              [--preset smoke|quick|fixed|reference | --config FILE.json] [--set KEY=JSON ...]
              --out RUN [--resume | --force] [--resume --force] [--init CKPT]
    fnp train --data nuscenes:INFO [--setting setting1|setting2|setting3] [--sweeps N [--skip-missing]] ...
    fnp train --preset quick --out RUN          (no --data: the synthetic benchmark)
    fnp train --method topdown|topdown-selftrain [--vlm clip|owl|detections --vlm-model DIR
              --fusion --rounds N --round-epochs E] ...   (the paper's Baselines I and II)

Writes ``RUN/ckpt.pt`` (a data-only checkpoint, see docs/training.md),
``RUN/config.json``, ``RUN/train.log`` and ``RUN/metrics.jsonl`` (one JSON line
per finished epoch: loss, evaluation metrics when evaluated, the self-training
round's record). A RUN folder that already holds a run is refused: ``--resume``
continues it, ``--force`` starts a new run there (the old run's files are
removed first).

Data: KITTI base classes come from ``label_2``; the novel classes (``--novel``,
default Pedestrian Cyclist, so base = Car) from ``--pseudo-labels``, the KITTI
result files written by ``fnp seek``, or, without it, from the seeker run on
the fly on the label 2D boxes. nuScenes: ``--setting`` picks the paper's split
(setting1 default); pseudo-labels from ``fnp seek --nuscenes`` JSON files. A
nuScenes ``.pkl`` info file is read by a restricted unpickler that admits data
only (docs/robustness.md).

Configuration: ``--preset`` (default fixed) or ``--config``, then the
dataset's defaults (classes, point-cloud range), then ``--set KEY=JSON``
overrides (``--set epochs=4 --set detector.voxel_size=[0.4,0.4]``).
``--resume`` continues RUN exactly; it refuses a config that differs from the
checkpoint's (listing the keys) unless ``--force`` is given too. A finished run cannot be
extended (the one-cycle schedule spans its epochs): train a new run from its
weights with ``--init RUN/ckpt.pt --out NEW_RUN``.

Method (``--method``): ``fnp`` (default) is Find n' Propagate; ``topdown`` is
Baseline I (a base-only detector's class-agnostic proposals named by a
vision-language model, ``--fusion`` for "-f") and ``topdown-selftrain``
Baseline II (self-training rounds on those names); see
`fnp.baselines.topdown`. They write ``RUN/topdown.json`` besides the run.

The training module (`fnp.train`, torch) is imported only when the command
runs; torch comes with the ``train`` extra (``pip install 'fnp[train]'``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fnp.deps import require
from fnp.io import JSONSyntaxError, load_json_file, parse_json
from fnp.lock import command_line, output_lock

__all__ = ["DESCRIPTION", "METHODS", "PRESET_NAMES", "add_arguments", "config_from_args", "data_defaults",
           "parse_set", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()
PRESET_NAMES = ("smoke", "quick", "fixed", "reference")
METHODS = ("fnp", "topdown", "topdown-selftrain")
KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")
KITTI_RANGE = (0.0, -39.68, -3.0, 69.12, 39.68, 1.0)
NUSC_RANGE = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--config", help="TrainConfig as JSON (keys of fnp.train.TrainConfig)")
    g.add_argument("--preset", choices=PRESET_NAMES, help="a named configuration (default: fixed)")
    p.add_argument("--data", metavar="kitti:DIR|nuscenes:INFO",
                   help="training data (default: synthetic frames); a .pkl info is read by a "
                        "restricted unpickler")
    p.add_argument("--split", help="KITTI ImageSets split to train on (default: the frames --pseudo-labels "
                                   "holds, else every labelled frame), or the devkit split of a "
                                   "nuscenes:DATAROOT")
    p.add_argument("--frames", nargs="+", metavar="ID",
                   help="KITTI frame ids to train on (instead of --split)")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuscenes:DATAROOT: only these scenes")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuscenes:DATAROOT: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--pseudo-labels", metavar="DIR",
                   help="novel-class pseudo-labels written by fnp seek (default: run the seeker now)")
    p.add_argument("--novel", nargs="+", metavar="CLASS",
                   help="KITTI novel classes (default: Pedestrian Cyclist); the others are base")
    p.add_argument("--classes", nargs="+", metavar="CLASS",
                   help="KITTI classes the detector predicts (default: Car Pedestrian Cyclist)")
    p.add_argument("--setting", choices=("setting1", "setting2", "setting3"),
                   help="nuScenes base/novel split (default: setting1)")
    p.add_argument("--sweeps", type=int, default=None, help="nuScenes sweeps per keyframe")
    p.add_argument("--skip-missing", action="store_true", default=None,
                   help="nuScenes: skip (and count) absent sweep files instead of stopping")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="override one field, e.g. --set epochs=4 --set detector.voxel_size=[0.4,0.4]")
    p.add_argument("--out", default="runs/train", help="output directory (default runs/train)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/ckpt.pt")
    p.add_argument("--force", action="store_true",
                   help="alone: start a new run in an OUT that holds one (its files are removed); "
                        "with --resume: continue although the config differs from the checkpoint's")
    p.add_argument("--init", metavar="CKPT", help="start from this checkpoint's weights (new schedule)")
    p.add_argument("--method", choices=METHODS, default="fnp",
                   help="fnp (default: Find n' Propagate), topdown (Baseline I) or topdown-selftrain "
                        "(Baseline II); see fnp.baselines.topdown")
    from fnp.baselines.topdown import add_arguments as add_topdown_arguments

    add_topdown_arguments(p)


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=JSON`` items -> overrides (``detector.KEY`` into a nested dict); a value
    that is not JSON is taken as a string."""
    out: dict[str, Any] = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k:
            raise ValueError(f"--set expects KEY=JSON, got {it!r}")
        try:
            val = parse_json(v, f"--set {k}")
        except JSONSyntaxError:
            val = v
        if k.startswith("detector."):
            out.setdefault("detector", {})[k.split(".", 1)[1]] = val
        else:
            out[k] = val
    return out


def data_defaults(data: str | None, *, split: str | None = None, frames: Sequence[str] | None = None,
                  pseudo_labels: str | None = None,
                  novel: Sequence[str] | None = None, classes: Sequence[str] | None = None,
                  setting: str | None = None, sweeps: int | None = None, skip_missing: bool | None = None,
                  preset: dict[str, Any] | None = None, scenes: Sequence[str] | None = None,
                  version: str | None = None) -> dict[str, Any]:
    """The config keys the dataset decides (classes, range, augmentation axes)."""
    if data is None:
        if any(v is not None for v in (split, frames, pseudo_labels, novel, classes, setting, sweeps,
                                       scenes, version, skip_missing)):
            raise ValueError("--split / --frames / --pseudo-labels / --novel / --classes / --setting / "
                             "--sweeps / --skip-missing / --scenes / --version need --data")
        return {}
    kind = data.partition(":")[0]
    if split is not None and frames:
        raise ValueError("give at most one of --split and --frames")
    if (scenes or version is not None) and not (kind == "nuscenes" and Path(data.partition(":")[2]).is_dir()):
        raise ValueError("--scenes / --version apply to nuscenes:DATAROOT (a devkit dataroot folder)")
    out: dict[str, Any] = {"data": data, "data_split": split, "pseudo_labels": pseudo_labels,
                           "data_frames": list(frames) if frames else None}
    if scenes or version is not None:
        out.update(data_scenes=list(scenes) if scenes else None, data_version=version)
    det = dict((preset or {}).get("detector", {}))
    if kind == "kitti":
        if setting is not None or sweeps is not None or skip_missing is not None:
            raise ValueError("--setting / --sweeps / --skip-missing apply to nuscenes data")
        cls = tuple(classes) if classes else KITTI_CLASSES
        nov = tuple(novel) if novel is not None else tuple(c for c in ("Pedestrian", "Cyclist") if c in cls)
        bad = [c for c in nov if c not in cls]
        if bad:
            raise ValueError(f"--novel {bad} not in the detector's classes {list(cls)} (see --classes)")
        det.update(classes=list(cls), novel=list(nov), intensity_scale=1.0)
        if float(det.get("point_cloud_range", [-1.0])[0]) < 0:
            # a range reaching behind the sensor (the nuScenes default) becomes the camera's
            # field of view (OpenPCDet's KITTI range); a front-only range is kept
            det["point_cloud_range"] = list(KITTI_RANGE)
        out.update(split="custom", flip_axes=["x"], detector=det)
    elif kind == "nuscenes":
        if split is not None and not Path(data.partition(":")[2]).is_dir():
            raise ValueError("--split applies to kitti data and nuscenes:DATAROOT (a devkit split); "
                             "an info file holds its split")
        if frames or novel is not None or classes is not None:
            raise ValueError("--frames / --novel / --classes apply to kitti data; use --setting")
        from fnp.eval import NUSC_CLASSES, SPLITS

        s = setting or "setting1"
        det.update(classes=list(NUSC_CLASSES), novel=list(SPLITS[s][1]), intensity_scale=1.0 / 255.0)
        if float(det.get("point_cloud_range", [0.0])[0]) >= 0:
            det["point_cloud_range"] = list(NUSC_RANGE)  # a front-only (KITTI) range: all around
        det["point_features"] = 5  # x, y, z, intensity, time lag (the sweeps' timing)
        out.update(split=s, detector=det, sweeps=sweeps or 0, flip_axes=["x", "y"])
        if skip_missing:
            out["skip_missing"] = True
    else:
        raise ValueError(f"--data: expected kitti:DIR or nuscenes:INFO_FILE, got {data!r}")
    return out


def config_from_args(config: str | None, preset: str | None, sets: Sequence[str],
                     **data: Any) -> Any:
    """``--config FILE.json`` or ``--preset NAME`` (default fixed), then the data's
    defaults (`data_defaults`), then ``--set KEY=JSON`` overrides -> `TrainConfig`."""
    from fnp.train import PRESETS, TrainConfig

    if config is not None and preset is not None:
        raise ValueError("give at most one of --config and --preset")
    if config is not None:
        p = Path(config)
        try:
            base = load_json_file(p)
        except JSONSyntaxError as e:
            raise ValueError(f"--config {e}") from None
        if not isinstance(base, dict):
            raise ValueError(f"--config {p}: expected a JSON object of settings, got a {type(base).__name__}")
    else:
        base = PRESETS[preset or "fixed"].to_json()
    base.update(data_defaults(data.pop("data", None), preset=base, **data))
    over = parse_set(sets)
    det = dict(base.get("detector", {}))
    det.update(over.pop("detector", {}))
    base.update(over)
    base["detector"] = det
    return TrainConfig.from_json(base)


def run(args: argparse.Namespace) -> int:
    require("torch", "train", "fnp train")
    import torch.distributed as dist

    from fnp.train import train

    cfg = config_from_args(args.config, args.preset, args.set, data=args.data, split=args.split,
                           frames=args.frames, pseudo_labels=args.pseudo_labels, novel=args.novel,
                           classes=args.classes, setting=args.setting, sweeps=args.sweeps,
                           skip_missing=args.skip_missing,
                           scenes=args.scenes, version=args.nusc_version)
    from fnp.baselines.topdown import run_from_args

    # one writer per run folder (fnp.lock); under torchrun rank 0 writes it and holds it
    rank0 = os.environ.get("RANK", "0") == "0"
    with output_lock(args.out, command_line(args)) if rank0 else contextlib.nullcontext():
        if run_from_args(args, cfg):  # --method topdown / topdown-selftrain (checks the flags of each)
            return 0
        res = train(cfg, args.out, resume=args.resume, force=args.force, init=args.init)
    if int(os.environ.get("RANK", "0")) == 0:
        m = res.metrics or {}
        last = res.history[-1]["train_loss"] if res.history else None
        print(json.dumps({k: m.get(k) for k in ("AP_B", "AP_N", "mAP", "AR_N")}
                         | {"train_loss": last, "out": str(res.out_dir),
                            "checkpoint": str(Path(res.out_dir) / "ckpt.pt")}))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0
