"""``fnp export``: turn ``fnp seek`` pseudo-labels into files a training framework reads.

    fnp export OUT --format openpcdet|mmdet3d|kitti --infos INFO --novel CLASS ... --out FILE

``OUT`` is an ``fnp seek`` output folder, ``INFO`` the user's info file of the same
frames, ``--novel`` the classes whose GT is not to be used. Every format keeps the
base-class GT objects of ``INFO`` unchanged, drops the GT of the novel classes and
adds fnp's pseudo-labels of the novel classes (score = fnp's ranking score):

* ``openpcdet``: ``INFO`` = OpenPCDet ``kitti_infos_*.pkl`` (or nuScenes
  ``nuscenes_infos_10sweeps_*.pkl``: per-object ``gt_*`` rows); ``FILE`` = a copy with
  consistent ``annos`` (name, truncated, occluded, alpha, bbox, dimensions,
  location, rotation_y, score, difficulty, index, gt_boxes_lidar,
  num_points_in_gt), plus, unless ``--no-gt-database``, the GT database for GT
  sampling: ``<FILE folder>/<--db-name>/`` (default ``gt_database_fnp``) of every
  object's points and ``<FILE stem>_dbinfos.pkl``, paths relative to FILE's folder
  (put FILE in OpenPCDet's data root, ``data/kitti``).
* ``mmdet3d``: ``INFO`` = mmdetection3d v1.x infos (KITTI or nuScenes); ``FILE`` =
  a copy whose ``instances`` carry the pseudo-labels in mmdetection3d's box
  conventions (KITTI: camera box, bottom centre; nuScenes: LiDAR box, gravity centre).
* ``kitti``: ``INFO`` = any KITTI info (OpenPCDet, mmdetection3d); ``FILE`` = a folder
  of 15-column label files ``<id>.txt`` (a ``label_2`` for training).

Point clouds (for ``num_points_in_gt`` and the GT database) come from the dataset the
seek ran on (``OUT/seek_run.json``: a KITTI folder, or a nuScenes devkit dataroot, which is then
the data root of ``INFO``'s paths; ``--kitti-dir`` / ``--data-root`` override). A
frame of ``INFO`` without pseudo-labels in ``OUT`` is an error naming it, or, with
``--skip-missing``, exported with its base GT only and counted. ``.pkl`` infos are
read by a restricted unpickler (data only, nothing runs).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import pickle
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["DESCRIPTION", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("seek_out", metavar="OUT", help="an fnp seek output folder")
    p.add_argument("--format", required=True, choices=("openpcdet", "mmdet3d", "kitti"), help="what to write")
    p.add_argument("--infos", required=True, metavar="INFO",
                   help="the info file of the frames (.pkl or .json; a .pkl is read by a restricted "
                        "unpickler that runs nothing)")
    p.add_argument(
        "--novel",
        required=True,
        nargs="+",
        metavar="CLASS",
        help="classes whose GT is replaced by fnp's pseudo-labels",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="the info file (or label folder) to write")
    p.add_argument(
        "--kitti-dir", metavar="DIR", help="KITTI folder of the point clouds (default: the seek's)"
    )
    p.add_argument("--data-root", metavar="DIR", help="nuScenes root (default: the info file's folder)")
    p.add_argument("--no-gt-database", action="store_true", help="openpcdet: do not write the GT database")
    p.add_argument(
        "--db-name",
        default="gt_database_fnp",
        metavar="NAME",
        help="openpcdet: GT database folder name next to FILE (default gt_database_fnp)",
    )
    p.add_argument(
        "--skip-missing",
        action="store_true",
        help="export frames without pseudo-labels with their base GT only (counted)",
    )


def _seek_dataset(out: Path) -> str | None:
    try:
        return str(json.loads((out / "seek_run.json").read_text())["dataset"])
    except (OSError, ValueError, KeyError):
        return None


def check_novel(novel: list[str], vocabulary: tuple[str, ...], pseudo: dict[str, Any], out: Path) -> None:
    """Refuse ``--novel`` names that are no class of the dataset's vocabulary nor of the
    pseudo-labels (``pedestrian`` for ``Pedestrian``: an export that would add nothing and
    still remove nothing), naming the class it most likely means."""
    found: dict[str, int] = {}
    for p in pseudo.values():
        for n in p.names if p is not None else ():
            found[n] = found.get(n, 0) + 1
    known = set(vocabulary) | set(found)
    bad = [n for n in novel if n not in known]
    if bad:
        fold = {k.lower(): k for k in sorted(known)}
        hints = [f"{n!r} -> {fold[n.lower()]!r}" for n in bad if n.lower() in fold]
        raise ValueError(
            f"--novel {bad}: not classes of the dataset or of the pseudo-labels in {out} "
            f"({', '.join(f'{k} {v}' for k, v in sorted(found.items())) or 'none'}); class names are "
            f"case-sensitive" + (f" (did you mean {', '.join(hints)}?)" if hints else "")
        )


def _kitti_points(args: argparse.Namespace, out: Path) -> Callable[[str], Any]:
    from fnp.data import kitti

    root = args.kitti_dir or _seek_dataset(out)
    if root is None or Path(root).suffix in (".pkl", ".json"):
        raise ValueError(f"{out}: no KITTI folder recorded in seek_run.json; give --kitti-dir")

    def points(fid: str) -> Any:
        return kitti.load_frame(root, fid, labels=False).points

    return points


def _missing(args: argparse.Namespace, n: int, what: str, example: list[str]) -> None:
    if n and not args.skip_missing:
        raise ValueError(
            f"{args.seek_out}: no pseudo-labels for {n} {what} of {args.infos} (e.g. {example[:5]}); "
            "seek them first, or pass --skip-missing to export them with their base GT only"
        )


def _export_kitti_infos(args: argparse.Namespace, obj: Any, fmt: str, stats: Any) -> str:
    from fnp.classes import KITTI_TYPES
    from fnp.data import infos as infos_mod
    from fnp.data.mmdet3d import KITTI_CLASSES
    from fnp.data.seekdir import read_kitti
    from fnp.export import mmdet3d as mm
    from fnp.export import openpcdet as op
    from fnp.export.kitti import label_lines, write_kitti_labels
    from fnp.io import atomic_write_bytes
    from fnp.progress import progress

    out, novel, target = Path(args.seek_out), set(args.novel), Path(args.out)
    recs = infos_mod.read_kitti_infos(args.infos, info=obj)
    pseudo = {r.frame_id: read_kitti(out, r.frame_id, r.kitti_calib) for r in recs}
    check_novel(list(args.novel), KITTI_TYPES, pseudo, out)
    absent = [f for f, p in pseudo.items() if p is None]
    _missing(args, len(absent), "frame(s)", absent)
    stats.missing_frames = len(absent)
    stats.frames = len(recs)
    if args.format == "kitti":
        target.mkdir(parents=True, exist_ok=True)
        for r in recs:
            lines = label_lines(r.labels, novel, pseudo[r.frame_id], r.kitti_calib, stats)
            write_kitti_labels(target, r.frame_id, lines)
        return f"{len(recs)} label files in {target}"
    points = _kitti_points(args, out)
    if args.format == "openpcdet":
        if fmt != "openpcdet-kitti":
            raise ValueError(f"{args.infos}: --format openpcdet needs OpenPCDet KITTI infos, got {fmt}")
        entries = []
        for r in progress(recs, "fnp export", unit="frame"):
            e = copy.copy(r.raw)
            shape = r.image_shape or (375, 1242)
            if "annos" in r.raw:
                e["annos"] = op.merge_annos(r.raw["annos"], pseudo[r.frame_id], novel, r.kitti_calib, shape,
                                            points(r.frame_id), stats)
            entries.append(e)
        atomic_write_bytes(target, pickle.dumps(entries))
        extra = ""
        if not args.no_gt_database:
            db_dir = target.parent / args.db_name
            dbinfos = target.with_name(f"{target.stem}_dbinfos.pkl")
            op.write_gt_database(
                [e for e in entries if "annos" in e], points, db_dir, dbinfos, target.parent, stats
            )
            extra = f", GT database {db_dir} ({stats.db_objects} objects) + {dbinfos}"
        return f"{target}{extra}"
    if fmt != "mmdet3d-v1-kitti":
        raise ValueError(f"{args.infos}: --format mmdet3d needs mmdetection3d v1.x infos, got {fmt}")
    meta = dict(obj.get("metainfo") or {})
    cats = mm.categories_with(meta, novel, KITTI_CLASSES)
    id_to_name = {v: k for k, v in cats.items()}
    meta["categories"] = cats
    data = []
    for r in progress(recs, "fnp export", unit="frame"):
        e = dict(r.raw)
        e["instances"] = mm.kitti_instances(r.raw, pseudo[r.frame_id], novel, cats, id_to_name, r.kitti_calib,
                                            points(r.frame_id), stats)
        data.append(e)
    atomic_write_bytes(target, pickle.dumps({**obj, "metainfo": meta, "data_list": data}))
    return str(target)


def _export_nuscenes_infos(args: argparse.Namespace, obj: Any, fmt: str, stats: Any) -> str:
    from fnp.data import infos as infos_mod
    from fnp.data.nuscenes import CLASSES, read_pcd_bin
    from fnp.data.seekdir import read_nuscenes
    from fnp.export import mmdet3d as mm
    from fnp.io import atomic_write_bytes
    from fnp.progress import progress

    ok = (args.format, fmt) in (("mmdet3d", "mmdet3d-v1-nuscenes"), ("openpcdet", "openpcdet-nuscenes"))
    if not ok:
        raise ValueError(
            f"{args.infos}: a {fmt} info; for nuScenes fnp exports --format mmdet3d from mmdetection3d "
            "v1.x infos and --format openpcdet from OpenPCDet infos"
        )
    out, novel, target = Path(args.seek_out), set(args.novel), Path(args.out)
    data_root = args.data_root
    if data_root is None:  # a seek on a devkit dataroot recorded the folder: the infos' data root
        ds = _seek_dataset(out)
        data_root = ds if ds is not None and Path(ds).is_dir() else None
    samples = infos_mod.read_nuscenes_infos(args.infos, data_root, info=obj)
    pseudo = {s.token: read_nuscenes(out, s.token) for s in samples}
    check_novel(list(args.novel), tuple(CLASSES), pseudo, out)
    absent = [t for t, p in pseudo.items() if p is None]
    _missing(args, len(absent), "sample(s)", absent)
    stats.missing_frames = len(absent)
    stats.frames = len(samples)
    if args.format == "openpcdet":
        return _export_openpcdet_nuscenes(args, obj, samples, pseudo, stats)
    meta = dict(obj.get("metainfo") or {})
    cats = mm.categories_with(meta, novel, CLASSES)
    id_to_name = {v: k for k, v in cats.items()}
    meta["categories"] = cats
    data = []
    for s, d in progress(list(zip(samples, obj["data_list"], strict=True)), "fnp export", unit="frame"):
        e = dict(d)
        pts = read_pcd_bin(s.lidar_path) if pseudo[s.token] is not None else None
        inst, cams = mm.nuscenes_instances(d, pseudo[s.token], novel, cats, id_to_name, pts, stats)
        e["instances"], e["cam_instances"] = inst, cams
        data.append(e)
    atomic_write_bytes(target, pickle.dumps({**obj, "metainfo": meta, "data_list": data}))
    return str(target)


def _export_openpcdet_nuscenes(args: argparse.Namespace, obj: Any, samples: list[Any], pseudo: dict[str, Any],
                               stats: Any) -> str:
    from fnp.data.nuscenes import load_sample, read_pcd_bin
    from fnp.export import openpcdet as op
    from fnp.io import atomic_write_bytes
    from fnp.progress import progress

    novel, target = set(args.novel), Path(args.out)
    entries = []
    for s, e in progress(list(zip(samples, obj, strict=True)), "fnp export", unit="frame"):
        pts = read_pcd_bin(s.lidar_path) if pseudo[s.token] is not None else None
        entries.append(op.merge_nuscenes_entry(e, pseudo[s.token], novel, pts, stats))
    atomic_write_bytes(target, pickle.dumps(entries))
    if args.no_gt_database:
        return str(target)
    db_dir = target.parent / args.db_name
    dbinfos = target.with_name(f"{target.stem}_dbinfos.pkl")

    def points(i: int) -> Any:  # 10-sweep clouds, as OpenPCDet's database holds them
        return load_sample(samples[i], sweeps=9, skip_missing=args.skip_missing)[0].points

    op.write_nuscenes_gt_database(entries, points, db_dir, dbinfos, target.parent, stats)
    return f"{target}, GT database {db_dir} ({stats.db_objects} objects) + {dbinfos}"


def run(args: argparse.Namespace) -> int:
    from fnp.lock import command_line, output_lock

    # one writer per output (fnp.lock): --out, and the GT database folder beside it, which
    # exports to other --out files of the same folder would share
    with contextlib.ExitStack() as held:
        held.enter_context(output_lock(args.out, command_line(args)))
        if args.format == "openpcdet" and not args.no_gt_database:
            db = Path(args.out).parent / args.db_name
            held.enter_context(output_lock(db, command_line(args), what="--db-name"))
        return _export(args)


def _export(args: argparse.Namespace) -> int:
    from fnp.data.infos import info_format, load_info_file
    from fnp.export.openpcdet import ExportStats

    out = Path(args.seek_out)
    if not out.is_dir():
        raise FileNotFoundError(f"fnp seek output folder not found: {out}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    obj = load_info_file(args.infos)  # read once
    fmt = info_format(obj, args.infos)
    stats = ExportStats()
    if fmt.endswith("kitti"):
        where = _export_kitti_infos(args, obj, fmt, stats)
    else:
        where = _export_nuscenes_infos(args, obj, fmt, stats)
    added = ", ".join(f"{k} {v}" for k, v in stats.pseudo_added.most_common()) or "none"
    other = sum(stats.pseudo_other.values())
    notes = f", {other} pseudo-labels of non-novel classes not used" if other else ""
    if stats.cam_instances_added:
        notes += f", {stats.cam_instances_added} added to cam_instances"
    notes += "".join(f"; {n}" for n in sorted(stats.notes))
    miss = (
        f", {stats.missing_frames} frames without pseudo-labels (base GT only)"
        if stats.missing_frames
        else ""
    )
    print(
        f"fnp export: {stats.frames} frames, base GT kept {stats.base_kept}, novel GT removed "
        f"{stats.novel_gt_removed}, pseudo-labels added: {added}{notes}{miss} -> {where}"
    )
    if not stats.pseudo_added:
        print(f"fnp export: warning: no pseudo-label of the novel classes {list(args.novel)} was added "
              f"(the pseudo-labels of {out} are of {sorted(stats.pseudo_other) or 'no class'}): the export "
              "holds the base GT only", file=sys.stderr)
    return 0
