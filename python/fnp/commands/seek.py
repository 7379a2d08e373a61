"""``fnp seek``: lift a dataset's 2D boxes (open-vocabulary detections or labels) to 3D boxes.

Inputs (exactly one dataset):

* ``fnp seek KITTI_DIR --out OUT``: a KITTI object folder (``calib/``,
  ``image_2/``, ``velodyne*/``, ``label_2/``; or its parent with ``training/``).
  Frames: ``--frames ID ...``, ``--split train|val|FILE`` (``ImageSets/*.txt``),
  else every frame (with ``--dets``) or every frame with a label file.
* ``fnp seek --nuscenes INFO --out OUT``: every sample of a nuScenes info file
  (mmdetection3d v1.x or 0.x, OpenPCDet; ``--data-root`` holds ``samples/`` and
  ``sweeps/``, default the info's folder). ``--sweeps N`` stacks the N previous
  sweeps in the keyframe's LiDAR frame (the authors use 9 + the keyframe).
  ``--nuscenes DATAROOT``: a devkit dataroot instead (tables read directly,
  `fnp.data.devkit`): the keyframes of ``--scenes`` / ``--split`` (default: all).

2D boxes:

* ``--dets DETS``: a detection file of `fnp.detections` (fnp JSON Lines, or COCO
  results with ``--coco-index``); frames are KITTI ids / sample tokens, cameras
  ``image_2`` / ``CAM_*``. The preset's 2D score threshold (``--min-score``
  overrides it) and per-camera 2D NMS apply; ``--classes`` keeps some classes;
  ``--anchors FILE.json`` gives the size of classes without a built-in anchor
  (``{"traffic light": [0.4, 0.4, 1.0], "stroller": {"size": [1.0, 0.6, 1.1],
  "spread": [0.1, 0.06, 0.1]}}``, (l, w, h) metres; any name; the optional spread, one
  standard deviation of each side, is the size prior of the fitting stage).
* without ``--dets``: the label boxes (KITTI ``label_2``; nuScenes
  ``cam_instances`` of mmdetection3d v1.x infos); DontCare rows and classes
  without an anchor are skipped and counted.

Outputs (``OUT``, every file written atomically; the format is `fnp.data.seekdir`'s):

* KITTI: ``OUT/<id>.txt``, one 16-column KITTI result line per valid 3D box.
  With ``--dets`` the score column is the ranking score ``2D score x quality``
  (`fnp.SeekResult.ranking`, in [0, 1]; as ``fnp demo`` ranks); with labels it is
  the 2D score. ``OUT/scores.jsonl`` keeps, per frame (one JSON line), the rows'
  ``labels``, ``score`` (the column), ``score_2d``, ``oracle_score``, ``quality``.
* nuScenes: ``OUT/<token>.json`` per sample (every input 2D box with its 3D box,
  validity and reason; 2D, oracle and ranking scores) and ``OUT/results_nusc.json``,
  the devkit's results format (global frame, `fnp.data.nuscenes_results`) with the
  valid boxes of the 10 detection classes scored by the ranking score.

Scale: the info file is read once; frames are read and checked ahead (on the main
thread for KITTI, on a thread for nuScenes: ``--prefetch``) and sought on the Rust
pool, two at a time (``--inflight``), while the main thread writes the finished
ones; a progress bar shows frames/s.
KITTI result files are not fsynced one by one: the file system is synced once
at the end. An interrupted run resumes: frames whose result is complete are not
sought again (a KITTI result file must have as many lines as its record in
``scores.jsonl``; the settings are kept in ``OUT/seek_run.json``, input files by
content (sha256); different settings are refused, naming each, use ``--overwrite``).
A run holds ``OUT``'s lock (`fnp.lock`): a second run on the same ``OUT`` is refused,
naming the first (pid, host, command line, start time).

Bad input (detections for frames or cameras not in the dataset, frames without
detections, classes without an anchor, missing sweep files) is an error naming
the file and what is missing; with ``--skip-missing`` it is skipped and counted
in the summary. Nothing is dropped silently.

``.pkl`` info files are read by fnp's restricted unpickler (builtin containers and
numpy arrays only; nothing in the file runs, docs/robustness.md). ``--gt2d`` is the paper's GT2D protocol for
label boxes (no 2D score threshold, no 2D NMS). Progress goes to stderr, the
one-line summary to stdout.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fnp.baselines import ClusterConfig, FGRConfig, cluster_seek, fgr_seek
from fnp.data import kitti, nuscenes, seekdir
from fnp.data.devkit import read_samples
from fnp.data.infos import malformed_entries
from fnp.data.prefetch import WriteBehind, overlapped
from fnp.deps import require
from fnp.detections import load as load_detections
from fnp.io import JSONSyntaxError, atomic_write_text, check_name, ensure_dir, load_json_file, sync_filesystem
from fnp.lock import command_line, output_lock
from fnp.progress import progress
from fnp.seeker import SeekerConfig, SeekJob, with_gt2d

__all__ = ["DESCRIPTION", "add_arguments", "load_anchor_file", "load_anchors", "load_spreads", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()
KITTI_CAMERA = "image_2"
# per-sample nuScenes results are written atomically, each waiting for two fsyncs (file,
# folder): one writer thread caps a run at ~60 frames/s on this machine's disk, below the
# seek itself; writes of different samples run side by side on WRITERS threads
WRITERS = 8


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kitti_dir", nargs="?", metavar="KITTI_DIR",
                   help="KITTI object folder (holding calib/, label_2/, velodyne*/, image_2/, "
                        "or their parent training/)")
    p.add_argument("--nuscenes", metavar="INFO|DATAROOT",
                   help="a nuScenes info file instead (mmdetection3d v1.x / 0.x or OpenPCDet, .pkl or "
                        ".json; a .pkl is read by a restricted unpickler that runs nothing), or a "
                        "nuScenes devkit dataroot (samples/, sweeps/, v1.0-*/ tables)")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuScenes dataroot: only these scenes")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuScenes dataroot: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--data-root", metavar="DIR",
                   help="nuScenes root with samples/ and sweeps/ (default: the info file's folder)")
    p.add_argument("--out", required=True, metavar="OUT", help="output folder (created)")
    p.add_argument("--dets", metavar="DETS",
                   help="2D detections (fnp JSON Lines, or COCO results with --coco-index) instead of "
                        "the label boxes")
    p.add_argument("--coco-index", metavar="FILE", help="COCO index naming the images of COCO results")
    p.add_argument("--classes", nargs="+", metavar="CLASS", help="keep only these detection classes")
    p.add_argument("--anchors", metavar="FILE.json",
                   help='anchor sizes (l, w, h) m for more classes: {"name": [l, w, h], ...} or '
                        '{"name": {"size": [l, w, h], "spread": [sl, sw, sh]}} (spread: the size prior)')
    p.add_argument("--preset", choices=("fixed", "reference"), default="fixed",
                   help="seeker preset (default: fixed); see fnp.SeekerConfig")
    p.add_argument("--method", choices=("seeker", "cluster", "fgr"), default="seeker",
                   help="seeker: the Greedy Box Seeker (default); cluster: the frustum "
                        "DBSCAN baseline (fnp.baselines.cluster_seek); fgr: FGR, the "
                        "bottom-up baseline (fnp.baselines.fgr_seek)")
    p.add_argument("--min-score", type=float, metavar="S",
                   help="2D score threshold (default: the preset's)")
    p.add_argument("--cross-camera-nms", default="0.1", metavar="IOU",
                   help="BEV IoU of the class-aware NMS between boxes found from different cameras "
                        "of a rig (default 0.1; 'none' turns it off)")
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI frame ids")
    p.add_argument("--split", metavar="NAME",
                   help="KITTI frames of ImageSets/NAME.txt (train, val, ...) or of a .txt file; "
                        "nuScenes dataroot: the scenes of a devkit split (train, val, test, mini_train, "
                        "mini_val, ...; else a name in <version>/splits.json)")
    p.add_argument("--sweeps", type=int, default=0, metavar="N",
                   help="nuScenes: stack N previous sweeps with a time-lag channel (authors: 9)")
    p.add_argument("--skip-missing", action="store_true",
                   help="skip (and count) frames, detections, classes or sweeps that are missing "
                        "instead of stopping with an error")
    p.add_argument("--overwrite", action="store_true",
                   help="seek every frame again (default: resume, keeping the frames already written)")
    p.add_argument("--prefetch", type=int, default=None, metavar="N",
                   help="frames read ahead on a thread while seeking (0 = read on the main thread "
                        "while the pool seeks; default: 0 for KITTI, whose small reads cost less "
                        "than a second Python thread's GIL hand-offs, 4 for nuScenes)")
    p.add_argument("--inflight", type=int, default=2, metavar="N",
                   help="frames sought at once on the Rust pool (default 2: the serial steps of one "
                        "overlap the parallel ones of the next; 1 = one after another)")
    p.add_argument("--gt2d", action="store_true",
                   help="GT2D protocol: no 2D score threshold, no 2D NMS")


# ---------------------------------------------------------------------------------------------
# anchors, settings, tally


def load_anchors(path: str | Path) -> dict[str, tuple[float, float, float]]:
    """``{class: (l, w, h)}`` from a JSON object ``{"name": [l, w, h]}`` or
    ``{"name": {"size": [l, w, h], "spread": [sl, sw, sh]}}`` (metres, > 0; the spread,
    optional, is `load_spreads`'). Raises ValueError naming the file and the class for a
    bad entry."""
    return load_anchor_file(path)[0]


def load_spreads(path: str | Path) -> dict[str, tuple[float, float, float]]:
    """``{class: (sl, sw, sh)}``: the ``"spread"`` entries of an ``--anchors`` file (one
    standard deviation of each side, metres, >= 0: the size prior of the seeker's fitting
    stage, `fnp.SeekerConfig.spreads`); classes without one are absent."""
    return load_anchor_file(path)[1]


def load_anchor_file(
    path: str | Path,
) -> tuple[dict[str, tuple[float, float, float]], dict[str, tuple[float, float, float]]]:
    """(anchors, spreads) of an ``--anchors`` JSON file (`load_anchors`, `load_spreads`)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--anchors: file not found: {p}")
    try:
        doc = load_json_file(p)
    except JSONSyntaxError as e:
        raise ValueError(str(e)) from None
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f'{p}: expected a JSON object {{"class": [l, w, h], ...}}, got {type(doc).__name__}')

    def triple(v: Any) -> list[float] | None:
        vals = v if isinstance(v, list) else []
        ok = len(vals) == 3 and all(isinstance(s, int | float) and not isinstance(s, bool) for s in vals)
        return vals if ok and all(math.isfinite(s) for s in vals) else None

    anchors: dict[str, tuple[float, float, float]] = {}
    spreads: dict[str, tuple[float, float, float]] = {}
    for name, v in doc.items():
        size = triple(v.get("size") if isinstance(v, dict) else v)
        if size is None or not all(s > 0 for s in size):
            raise ValueError(f"{p}: class {name!r}: expected a size [l, w, h] > 0 in metres, got {v!r}")
        anchors[str(name)] = (float(size[0]), float(size[1]), float(size[2]))
        if isinstance(v, dict) and "spread" in v:
            sd = triple(v["spread"])
            if sd is None or not all(s >= 0 for s in sd):
                raise ValueError(
                    f"{p}: class {name!r}: expected a spread [sl, sw, sh] >= 0 in metres, got {v['spread']!r}"
                )
            spreads[str(name)] = (float(sd[0]), float(sd[1]), float(sd[2]))
    return anchors, spreads


@dataclass
class Tally:
    """What a run did, for the one-line summary."""

    frames: int = 0
    resumed: int = 0
    boxes: int = 0
    valid: int = 0
    invalid: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)

    def add(self, valid: Sequence[bool], reasons: Sequence[str]) -> None:
        self.frames += 1
        self.boxes += len(valid)
        self.valid += int(sum(bool(v) for v in valid))
        self.invalid.update(r for v, r in zip(valid, reasons, strict=True) if not v)

    def summary(self, seconds: float) -> str:
        skipped = sum(self.skipped.values())
        skip = ""
        if skipped:
            skip = " (" + ", ".join(f"{k} {v}" for k, v in self.skipped.most_common()) + ")"
        inv = ", ".join(f"{k} {v}" for k, v in self.invalid.most_common()) or "none"
        resumed = f" (+{self.resumed} already written)" if self.resumed else ""
        rate = self.frames / seconds if seconds > 0 else 0.0
        notes = "".join(f"; {n}" for n in self.notes)
        return (
            f"fnp seek: {self.frames} frames{resumed}, {self.boxes} 2D boxes, {skipped} skipped{skip}, "
            f"{self.valid} valid 3D boxes, invalid: {inv}{notes}, {rate:.1f} frames/s, {seconds:.2f} s"
        )


class Missing:
    """Raise, or with ``--skip-missing`` count, one kind of missing input."""

    def __init__(self, skip: bool, tally: Tally) -> None:
        self.skip = skip
        self.tally = tally

    def __call__(self, kind: str, count: int, message: str) -> None:
        if count <= 0:
            return
        if not self.skip:
            raise ValueError(f"{message} (pass --skip-missing to skip and count them)")
        self.tally.skipped[kind] += count


class _Deferred:
    """``fn(*args, **kwargs)`` with the ``start()`` / ``result()`` of `fnp.seeker.SeekJob`
    (computed by ``result()``), for methods without a background search."""

    def __init__(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        self._call = lambda: fn(*args, **kwargs)

    def start(self) -> _Deferred:
        return self

    def result(self) -> Any:
        return self._call()


def _runner(args: argparse.Namespace, rig: bool) -> tuple[Callable[..., Any], Any, set[str]]:
    """(job maker, config, classes with an anchor) for --method/--preset/--gt2d/--anchors/
    --min-score/--cross-camera-nms. The maker takes `fnp.seek`'s arguments and returns a
    job with ``start()`` and ``result()`` (`fnp.seeker.SeekJob`), for
    `fnp.data.prefetch.overlapped`."""
    cfg = SeekerConfig.reference() if args.preset == "reference" else SeekerConfig.fixed()
    if args.anchors:
        more, spreads = load_anchor_file(args.anchors)
        cfg = replace(cfg, anchors={**cfg.anchors, **more}, spreads={**cfg.spreads, **spreads})
    if args.gt2d:
        cfg = with_gt2d(cfg)
    if args.min_score is not None:
        if not math.isfinite(args.min_score):
            raise ValueError(f"--min-score: expected a finite number, got {args.min_score}")
        cfg = replace(cfg, min_score=float(args.min_score))
    xnms = str(args.cross_camera_nms).lower()
    if rig and xnms != "none":
        try:
            iou = float(xnms)
        except ValueError:
            msg = f"--cross-camera-nms: expected an IoU in [0, 1] or 'none', got {xnms!r}"
            raise ValueError(msg) from None
        cfg = replace(cfg, cross_camera_nms=iou)
    if args.method == "cluster":
        require("sklearn", "baselines", "fnp seek --method cluster")
        ccfg = replace(ClusterConfig(), classes=tuple(cfg.anchors), cross_camera_nms=cfg.cross_camera_nms)
        ccfg = _baseline_filters(ccfg, args, cfg)
        return (lambda *a, **k: _Deferred(cluster_seek, *a, **k)), ccfg, set(cfg.anchors)
    if args.method == "fgr":
        fcfg = replace(FGRConfig(), anchors=dict(cfg.anchors), cross_camera_nms=cfg.cross_camera_nms)
        fcfg = _baseline_filters(fcfg, args, cfg)
        return (lambda *a, **k: _Deferred(fgr_seek, *a, **k)), fcfg, set(cfg.anchors)
    return SeekJob, cfg, set(cfg.anchors)


def _baseline_filters(bcfg: Any, args: argparse.Namespace, cfg: SeekerConfig) -> Any:
    """A baseline's config with the 2D filters the flags ask for: none under ``--gt2d``,
    else the seeker's ``--min-score`` when given (a baseline keeps its own NMS)."""
    if args.gt2d:
        return replace(bcfg, nms_2d=None, min_score=0.0)
    if args.min_score is not None:
        return replace(bcfg, min_score=cfg.min_score)
    return bcfg


def _settings(args: argparse.Namespace, cfg: Any) -> dict[str, Any]:
    """What decides the result files (`fnp.data.seekdir.run_settings`)."""
    return seekdir.run_settings(args.kitti_dir or args.nuscenes, args.dets, args.coco_index, args.classes,
                                args.method, cfg, args.sweeps, preset=args.preset, data_root=args.data_root)


# ---------------------------------------------------------------------------------------------
# 2D boxes of one frame


@dataclass
class Boxes2D:
    """The 2D boxes of one frame, all cameras: (K, 4) px, K labels, scores, camera index."""

    boxes: list[list[float]] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    cameras: list[int] = field(default_factory=list)


def _select_dets(
    per_camera: Mapping[str, Any],
    cam_index: Mapping[str, int],
    sizes: Mapping[str, tuple[int, int]],
    known: set[str],
    classes: set[str] | None,
    tally: Tally,
    missing: Missing,
    where: str,
) -> Boxes2D:
    """Turn a frame's `fnp.detections.ImageDetections` (camera -> detections) into seek inputs."""
    out = Boxes2D()
    for cam, d in per_camera.items():
        if cam not in cam_index:
            missing("detections for a camera not in the frame", len(d),
                    f"{where}: detections for camera {cam!r}, which frame {d.frame} does not have "
                    f"(cameras: {sorted(cam_index)})")
            continue
        w, h = sizes[cam]
        if d.width is not None and d.height is not None and (d.width, d.height) != (w, h):
            raise ValueError(
                f"{where}: frame {d.frame} camera {cam}: detections were made on a {d.width}x{d.height} "
                f"image, the dataset's is {w}x{h}"
            )
        for box, score, label in zip(d.boxes.tolist(), d.scores.tolist(), d.labels, strict=True):
            if classes is not None and label not in classes:
                tally.skipped["not in --classes"] += 1
                continue
            if label not in known:
                missing(f"no anchor for {label!r}", 1,
                        f"{where}: class {label!r} (frame {d.frame}) has no anchor; give its size (l, w, h) "
                        "with --anchors FILE.json or leave it out with --classes")
                continue
            out.boxes.append(box)
            out.labels.append(label)
            out.scores.append(score)
            out.cameras.append(cam_index[cam])
    return out


def _check_det_classes(
    dets: Any, known: set[str], classes: set[str] | None, dets_path: str, skip: bool
) -> None:
    """Every detected class (after ``--classes``) needs an anchor: checked before any seeking."""
    if skip:
        return  # counted box by box in _select_dets
    no_anchor: Counter[str] = Counter()
    for d in dets:
        no_anchor.update(lab for lab in d.labels if lab not in known and (classes is None or lab in classes))
    if no_anchor:
        listed = ", ".join(f"{k!r} ({v} boxes)" for k, v in no_anchor.most_common(8))
        raise ValueError(
            f"{dets_path}: class(es) without an anchor: {listed}; give their size (l, w, h) with "
            "--anchors FILE.json, leave them out with --classes, or pass --skip-missing to skip and "
            "count them"
        )


def _load_dets(args: argparse.Namespace, tally: Tally) -> Any:
    """The ``--dets`` file; the boxes its reader clipped to their image, or dropped for
    having no area inside it, are counted in the summary (nothing is dropped silently)."""
    dets = load_detections(args.dets, coco_index=args.coco_index)
    if dets.num_dropped or dets.num_clipped:
        # a box wholly outside is clipped (to no area), then dropped: counted in both
        tally.notes.append(f"{args.dets}: {dets.num_clipped} boxes clipped to their image, "
                           f"{dets.num_dropped} with no area inside it dropped")
    return dets


def _check_det_frames(
    dets: Any, frames: Sequence[str], all_frames: set[str], dets_path: str, missing: Missing, tally: Tally
) -> None:
    """Detections for frames not in the dataset, and selected frames without detections."""
    det_frames = set(dets.frames())
    unknown = sorted(det_frames - all_frames)
    n_unknown = sum(len(d) for f in unknown for d in dets.for_frame(f).values())  # boxes
    missing("detections for frames not in the dataset", n_unknown,
            f"{dets_path}: detections for {len(unknown)} frame(s) not in the dataset, "
            f"e.g. {unknown[:5]}")
    outside = det_frames & all_frames - set(frames)
    if outside:
        tally.notes.append(f"{len(outside)} detection frames outside the selected frames not used")
    without = [f for f in frames if f not in det_frames]
    missing("frames without detections", len(without),
            f"{dets_path}: no detections for {len(without)} selected frame(s), "
            f"e.g. {without[:5]}")


# ---------------------------------------------------------------------------------------------
# KITTI


def _kitti_frames(args: argparse.Namespace, root: Path, split: Path) -> list[str]:
    if args.frames and args.split:
        raise ValueError("give --frames or --split, not both")
    if args.frames:
        ids = [f"{int(i):06d}" if i.isdigit() else i for i in args.frames]
    elif args.split:
        ids = kitti.read_image_sets(root, args.split)
    else:
        ids = kitti.list_frames(root)
        if not args.dets:
            ids = [i for i in ids if (split / "label_2" / f"{i}.txt").is_file()]
    calib_missing = [i for i in ids if not (split / "calib" / f"{i}.txt").is_file()]
    if calib_missing:
        raise FileNotFoundError(
            f"no calib file for frame(s) {calib_missing[:10]} under {split / 'calib'}"
        )
    if not args.dets:
        no_label = [i for i in ids if not (split / "label_2" / f"{i}.txt").is_file()]
        if no_label:
            raise FileNotFoundError(f"no label_2 file for frame(s) {no_label[:10]} under {split / 'label_2'}")
    if not ids:
        raise FileNotFoundError(f"no KITTI frame to seek under {split}")
    return ids


def _seek_kitti(args: argparse.Namespace, out: Path) -> Tally:
    make_job, cfg, known = _runner(args, rig=False)
    root = Path(args.kitti_dir)
    split = kitti.split_dir(root)
    ids = _kitti_frames(args, root, split)
    tally = Tally()
    missing = Missing(args.skip_missing, tally)
    classes = set(args.classes) if args.classes else None
    dets = None
    if args.dets:
        dets = _load_dets(args, tally)
        all_frames = set(kitti.list_frames(root))
        _check_det_frames(dets, ids, all_frames, args.dets, missing, tally)
        _check_det_classes(dets, known, classes, args.dets, args.skip_missing)
        have = set(dets.frames())
        ids = [i for i in ids if i in have]
    seekdir.check_resume(out, _settings(args, cfg), args.overwrite)
    scores_file = out / seekdir.SCORES_FILE
    if args.overwrite:
        scores_file.unlink(missing_ok=True)
    seekdir.cut_torn_line(scores_file)
    done = set() if args.overwrite else seekdir.kitti_done(out, ids)
    todo = [i for i in ids if i not in done]
    tally.resumed = len(ids) - len(todo)

    with_labels = dets is None

    def boxes(fid: str, fr: Any) -> Boxes2D:
        if dets is not None:
            return _select_dets(dets.for_frame(fid), {KITTI_CAMERA: 0}, {KITTI_CAMERA: fr.image_size},
                                known, classes, tally, missing, args.dets)
        lab = fr.labels
        assert lab is not None  # label mode selects frames with a label file
        sel = Boxes2D()
        for i, name in enumerate(lab.names):
            if name == "DontCare" or name not in known or (classes is not None and name not in classes):
                tally.skipped[name] += 1
                continue
            # in float32, as the search sees it (1e11 and 1.1e11 may round to one value)
            x1, y1, x2, y2 = lab.boxes2d[i].astype(np.float32).tolist()
            if not (x2 > x1 and y2 > y1):  # the search would refuse it, naming no file
                raise ValueError(f"{split / 'label_2' / f'{fid}.txt'}: object {i + 1} ({name}): its 2D box "
                                 f"{[x1, y1, x2, y2]} has no area (expected x1 < x2, y1 < y2)")
            sel.boxes.append(lab.boxes2d[i].tolist())
            sel.labels.append(name)
            sel.scores.append(1.0 if lab.scores is None else float(lab.scores[i]))
            sel.cameras.append(0)
        return sel

    def prepare(fid: str) -> tuple[Any, Any]:
        # read the frame and check its seek: done while the previous frame is sought
        # (on the read-ahead thread, or between two searches with --prefetch 0)
        fr = kitti.load_frame(split, fid, labels=with_labels, mmap=True)  # read once, by the core
        sel = boxes(fid, fr)
        job = make_job(fr.points, np.array(sel.boxes, np.float32).reshape(-1, 4), fr.calib, labels=sel.labels,
                       scores=np.array(sel.scores, np.float32), config=cfg)
        return fr, job

    ranked = dets is not None
    out_str = os.path.abspath(out)  # once: a relative path would cost a getcwd per file written
    with scores_file.open("a", encoding="utf-8") as side_f:

        def finish(fid: str, loaded: tuple[Any, Any], res: Any) -> None:
            tally.add(res.valid.tolist(), res.reason)
            seekdir.write_kitti_frame(side_f, out_str, fid, res, loaded[0].kitti_calib, ranked)

        jobs = overlapped(todo, prepare, lambda _, loaded: loaded[1].start(), finish, args.prefetch,
                          args.inflight)
        for _ in progress(jobs, "fnp seek", total=len(todo)):
            pass
    sync_filesystem(out)  # the result files were not fsynced one by one
    return tally


# ---------------------------------------------------------------------------------------------
# nuScenes


def _seek_nuscenes(args: argparse.Namespace, out: Path) -> Tally:
    if args.frames:
        raise ValueError("--frames applies to KITTI_DIR only")
    if args.sweeps < 0:
        raise ValueError(f"--sweeps: expected N >= 0, got {args.sweeps}")
    make_job, cfg, known = _runner(args, rig=True)
    info_path = Path(args.nuscenes)
    # an info file, or a devkit dataroot (its tables read once)
    samples = read_samples(info_path, args.data_root, args.nusc_version, args.scenes, args.split,
                           max_sweeps=args.sweeps)
    if not samples:
        raise ValueError(f"{info_path}: the info file has no samples")
    no_token = [s.index for s in samples if not isinstance(s.token, str) or not s.token]
    if no_token:
        raise ValueError(
            f"{info_path}: sample {no_token[0]}: no sample token ({len(no_token)} sample(s)); "
            "results_nusc.json is keyed by it"
        )
    # OUT/<token>.json: a token is one file name, and not one of fnp seek's own files
    reserved = {Path(seekdir.RUN_FILE).stem, Path(seekdir.NUSC_RESULTS_FILE).stem}
    for s in samples:
        check_name(s.token, f"{info_path}: sample {s.index}: token")
        if s.token in reserved:
            raise ValueError(f"{info_path}: sample {s.index}: token {s.token!r} is reserved "
                             f"(OUT/{s.token}.json is fnp seek's own file)")
    no_cams = [s.token for s in samples if not s.cameras]
    if no_cams:
        raise ValueError(
            f"{info_path}: {len(no_cams)} sample(s) without camera calibration (e.g. {no_cams[0]}); "
            "OpenPCDet infos need create_nuscenes_infos --with_cam"
        )
    tally = Tally()
    missing = Missing(args.skip_missing, tally)
    classes = set(args.classes) if args.classes else None
    dets = None
    tokens = [s.token for s in samples]
    if args.dets:
        dets = _load_dets(args, tally)
        _check_det_frames(dets, tokens, set(tokens), args.dets, missing, tally)
        _check_det_classes(dets, known, classes, args.dets, args.skip_missing)
        have = set(dets.frames())
        samples = [s for s in samples if s.token in have]
    elif any(not s.cam_instances for s in samples) and samples[0].info_format != "mmdet3d-v1-nuscenes":
        raise ValueError(
            f"{info_path}: a {samples[0].info_format} info has no label 2D boxes (cam_instances); pass --dets"
        )
    elif not any(len(rows) for s in samples for rows in s.cam_instances.values()):
        # an info whose cam_instances are all empty: a run would write empty results and exit 0
        raise ValueError(
            f"{info_path}: none of its {len(samples)} samples has label 2D boxes (cam_instances are empty), "
            f"so there is nothing to lift; pass --dets DETS.jsonl (fnp detect --nuscenes {info_path} ...)"
        )
    seekdir.check_resume(out, _settings(args, cfg), args.overwrite)
    todo = [s for s in samples if args.overwrite or not (out / f"{s.token}.json").is_file()]
    tally.resumed = len(samples) - len(todo)

    def boxes(s: Any, fr: Any) -> Boxes2D:
        if dets is not None:
            cam_index = {c.name: i for i, c in enumerate(fr.cameras)}
            sizes = {c.name: (c.width, c.height) for c in fr.cameras}
            return _select_dets(dets.for_frame(s.token), cam_index, sizes, known, classes, tally, missing,
                                args.dets)
        cb = fr.cam_boxes
        sel = Boxes2D()
        for i, c in enumerate(cb.labels.tolist()):
            name = nuscenes.CLASSES[c] if c >= 0 else "ignore"
            if name not in known or (classes is not None and name not in classes):
                tally.skipped[name] += 1
                continue
            sel.boxes.append(cb.boxes2d[i].tolist())
            sel.labels.append(name)
            sel.scores.append(1.0)
            sel.cameras.append(int(cb.camera[i]))
        return sel

    def prepare(s: Any) -> tuple[Any, Any, Any]:
        # on the read-ahead thread, while the previous sample is sought
        with malformed_entries(info_path, f"sample {s.index}"):
            fr, stack = nuscenes.load_sample(s, sweeps=args.sweeps, skip_missing=args.skip_missing)
        if stack is not None and stack.missing:
            tally.skipped["missing sweep file"] += len(stack.missing)
        sel = boxes(s, fr)
        job = make_job(fr.points, np.array(sel.boxes, np.float32).reshape(-1, 4), fr.cameras,
                       labels=sel.labels, scores=np.array(sel.scores, np.float32),
                       cameras=np.array(sel.cameras, np.int64), config=cfg)
        return fr, stack, job

    with WriteBehind(depth=32, workers=WRITERS) as writer:

        def finish(s: Any, loaded: tuple[Any, Any, Any], res: Any) -> None:
            fr, stack, _ = loaded
            tally.add(res.valid.tolist(), res.reason)
            doc = seekdir.nuscenes_doc(fr, res, 0 if stack is None else stack.used)
            writer.submit(atomic_write_text, out / f"{s.token}.json", seekdir.nuscenes_doc_text(doc))

        start = lambda _, loaded: loaded[2].start()  # noqa: E731
        jobs = overlapped(todo, prepare, start, finish, args.prefetch, args.inflight)
        for _ in progress(jobs, "fnp seek", total=len(todo)):
            pass

    docs = (seekdir.read_nuscenes_doc(out / f"{s.token}.json") for s in samples)
    tally.notes += seekdir.write_nuscenes_results(out, docs)[1]
    return tally


def run(args: argparse.Namespace) -> int:
    if (args.kitti_dir is None) == (args.nuscenes is None):
        print("fnp seek: error: give exactly one of KITTI_DIR or --nuscenes INFO", file=sys.stderr)
        return 2
    if args.coco_index and not args.dets:
        print("fnp seek: error: --coco-index needs --dets", file=sys.stderr)
        return 2
    if args.kitti_dir is not None and (args.scenes or args.nusc_version):
        print("fnp seek: error: --scenes / --version select scenes of a nuScenes dataroot", file=sys.stderr)
        return 2
    if args.prefetch is None:
        args.prefetch = 0 if args.kitti_dir is not None else 4
    if args.prefetch < 0:
        raise ValueError(f"--prefetch: expected N >= 0, got {args.prefetch}")
    if args.inflight < 1:
        raise ValueError(f"--inflight: expected N >= 1, got {args.inflight}")
    t0 = time.perf_counter()
    # one writer per --out: a second run waits for nothing and mixes nothing, it is refused
    with output_lock(args.out, command_line(args)):
        out = ensure_dir(args.out, "--out")
        tally = _seek_kitti(args, out) if args.kitti_dir is not None else _seek_nuscenes(args, out)
    print(tally.summary(time.perf_counter() - t0))
    return 0
