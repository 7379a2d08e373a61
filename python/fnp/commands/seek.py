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

2D boxes:

* ``--dets DETS``: a detection file of `fnp.detections` (fnp JSON Lines, or COCO
  results with ``--coco-index``); frames are KITTI ids / sample tokens, cameras
  ``image_2`` / ``CAM_*``. The preset's 2D score threshold (``--min-score``
  overrides it) and per-camera 2D NMS apply; ``--classes`` keeps some classes;
  ``--anchors FILE.json`` gives the size of classes without a built-in anchor
  (``{"traffic light": [0.4, 0.4, 1.0], "stroller": {"size": [1.0, 0.6, 1.1]}}``,
  (l, w, h) metres; any name).
* without ``--dets``: the label boxes (KITTI ``label_2``; nuScenes
  ``cam_instances`` of mmdetection3d v1.x infos); DontCare rows and classes
  without an anchor are skipped and counted.

Outputs (``OUT``, every file written atomically):

* KITTI: ``OUT/<id>.txt``, one 16-column KITTI result line per valid 3D box.
  With ``--dets`` the score column is the ranking score ``2D score x oracle
  score`` (as ``fnp demo`` ranks); with labels it is the 2D score.
  ``OUT/scores.jsonl`` keeps, per frame (one JSON line, `read_scores`), the
  rows' ``labels``, ``score`` (the column), ``score_2d``, ``oracle_score``.
* nuScenes: ``OUT/<token>.json`` per sample (every input 2D box with its 3D box,
  validity and reason, see below) and ``OUT/results_nusc.json``, the devkit's
  results format (global frame, `fnp.data.nuscenes_results`) with the valid
  boxes of the 10 detection classes scored by the ranking score::

      {"token", "box_layout", "boxes": [[7] * K], "labels": [K], "scores": [K 2D],
       "oracle_scores": [K], "ranking_scores": [K], "valid": [K], "reason": [K],
       "cameras": [K], "boxes2d": [[4] * K], "lidar2ego": 4x4, "ego2global": 4x4,
       "sweeps": int}

Scale: the info file is read once; frames are read and checked ahead (on the main
thread for KITTI, on a thread for nuScenes: ``--prefetch``) and sought on the Rust
pool, two at a time (``--inflight``), while the main thread writes the finished
ones; a progress bar shows frames/s.
KITTI result files are not fsynced one by one: the file system is synced once
at the end. An interrupted run resumes: frames whose result is complete are not
sought again (a KITTI result file must have as many lines as its record in
``scores.jsonl``; the settings are kept in ``OUT/seek_run.json``; different
settings are refused, use ``--overwrite``).

Bad input (detections for frames or cameras not in the dataset, frames without
detections, classes without an anchor, missing sweep files) is an error naming
the file and what is missing; with ``--skip-missing`` it is skipped and counted
in the summary. Nothing is dropped silently.

``.pkl`` info files are unpickled, as the OpenPCDet / mmdetection3d formats
require: use trusted files only. ``--gt2d`` is the paper's GT2D protocol for
label boxes (no 2D score threshold, no 2D NMS). Progress goes to stderr, the
one-line summary to stdout.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fnp.io import atomic_write_text, ensure_dir, read_text, sync_filesystem
from fnp.progress import progress

__all__ = ["DESCRIPTION", "add_arguments", "cut_torn_line", "load_anchors", "read_scores", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()
KITTI_CAMERA = "image_2"
RUN_FILE = "seek_run.json"
SCORES_FILE = "scores.jsonl"
# per-sample nuScenes results are written atomically, each waiting for two fsyncs (file,
# folder): one writer thread caps a run at ~60 frames/s on this machine's disk, below the
# seek itself; writes of different samples run side by side on WRITERS threads
WRITERS = 8


def _write_kitti_frame(side_f: Any, out: str, fid: str, res: Any, kitti_calib: Any, ranked: bool) -> None:
    """Write one frame: its side line (buffered: ``scores.jsonl`` is written in blocks,
    not flushed per frame) and its result file. The result file is written atomically
    but not fsynced (the run syncs the file system once at its end). A resumed run
    counts a frame done only when its result file has as many lines as its side record
    has rows (`_kitti_done`): a frame whose record a kill or a power cut lost, or whose
    file it emptied, is sought again. The score column is the ranking score
    ``2D x oracle`` when ``ranked``, else the 2D score."""
    import numpy as np

    from fnp.data.kitti import format_label_lines, write_label_file

    v = np.nonzero(res.valid)[0]
    s2d = res.scores2d[v].astype(np.float64)
    oracle = res.score[v].astype(np.float64)
    column = s2d * oracle if ranked else s2d
    # one rounding and one conversion for the three score lists (this runs per frame)
    col6, s2d6, oracle6 = np.stack([column, s2d, oracle]).round(6).tolist()
    side = {
        "frame": fid,
        "score_column": "2D score x oracle score" if ranked else "2D score",
        "labels": [res.labels[i] for i in v],
        "score": col6,
        "score_2d": s2d6,
        "oracle_score": oracle6,
    }
    lines = format_label_lines(side["labels"], res.boxes2d[v], res.boxes[v], column, kitti_calib)
    side_f.write(json.dumps(side) + "\n")
    write_label_file(os.path.join(out, f"{fid}.txt"), lines, durable=False)


def _kitti_done(out: Path, ids: Sequence[str]) -> set[str]:
    """The frames of ``ids`` that an earlier run finished: a result file whose number
    of lines matches the frame's record in ``scores.jsonl`` (a file emptied or torn by a
    power cut, or whose buffered record a kill lost, is not done)."""
    recs = read_scores(out)
    done = set()
    for fid in ids:
        p = out / f"{fid}.txt"
        rec = recs.get(fid)
        if rec is None or not p.is_file():
            continue
        n = sum(1 for ln in p.read_bytes().splitlines() if ln.strip())
        if n == len(rec.get("labels", ())):
            done.add(fid)
    return done


def cut_torn_line(path: Path) -> None:
    """Drop a last line without its newline (a run killed while appending)."""
    if not path.is_file():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        with path.open("r+b") as f:
            f.truncate(keep)


def read_scores(out: str | Path) -> dict[str, dict[str, Any]]:
    """``OUT/scores.jsonl`` of a KITTI run: frame id -> its side record (``labels``,
    ``score`` (the result file's column), ``score_2d``, ``oracle_score``, aligned with
    the lines of ``OUT/<id>.txt``). A frame sought twice (a resumed run) keeps its
    last record; a torn last line is ignored."""
    p = Path(out) / SCORES_FILE
    recs: dict[str, dict[str, Any]] = {}
    if not p.is_file():
        return recs
    lines = p.read_text(encoding="utf-8").splitlines()
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if lineno == len(lines):
                break  # torn last line
            raise ValueError(f"{p}:{lineno}: not a JSON line") from None
        if not isinstance(rec, dict) or "frame" not in rec:
            raise ValueError(f"{p}:{lineno}: not a {SCORES_FILE} record (no 'frame' key)")
        recs[str(rec["frame"])] = rec
    return recs


_DOC_KEYS = ("token", "valid", "labels", "boxes", "ranking_scores", "lidar2ego", "ego2global")


def _read_doc(p: Path) -> dict[str, Any]:
    """A per-sample result written earlier (resume): a ValueError naming the file when it
    is torn, corrupt or from another version, instead of a KeyError later."""
    try:
        doc = json.loads(read_text(p))
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON (truncated or corrupt? rerun with --overwrite): {e}") from None
    missing = [k for k in _DOC_KEYS if k not in doc] if isinstance(doc, dict) else list(_DOC_KEYS)
    if missing:
        raise ValueError(f"{p}: not an fnp seek result of this version (missing {missing}); "
                         "rerun with --overwrite")  # fmt: skip
    return doc


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kitti_dir", nargs="?", metavar="KITTI_DIR",
                   help="KITTI object folder (holding calib/, label_2/, velodyne*/, image_2/, "
                        "or their parent training/)")  # fmt: skip
    p.add_argument("--nuscenes", metavar="INFO",
                   help="a nuScenes info file instead (mmdetection3d v1.x / 0.x or OpenPCDet, .pkl or "
                        ".json; .pkl infos are unpickled as the format requires: trusted files "
                        "only)")  # fmt: skip
    p.add_argument("--data-root", metavar="DIR",
                   help="nuScenes root with samples/ and sweeps/ (default: the info file's folder)")
    p.add_argument("--out", required=True, metavar="OUT", help="output folder (created)")
    p.add_argument("--dets", metavar="DETS",
                   help="2D detections (fnp JSON Lines, or COCO results with --coco-index) instead of "
                        "the label boxes")  # fmt: skip
    p.add_argument("--coco-index", metavar="FILE", help="COCO index naming the images of COCO results")
    p.add_argument("--classes", nargs="+", metavar="CLASS", help="keep only these detection classes")
    p.add_argument("--anchors", metavar="FILE.json",
                   help='anchor sizes (l, w, h) m for more classes: {"name": [l, w, h], ...}')
    p.add_argument("--preset", choices=("fixed", "reference"), default="fixed",
                   help="seeker preset (default: fixed); see fnp.SeekerConfig")  # fmt: skip
    p.add_argument("--method", choices=("seeker", "cluster"), default="seeker",
                   help="seeker: the Greedy Box Seeker (default); cluster: the frustum "
                        "DBSCAN baseline (fnp.baselines.cluster_seek)")  # fmt: skip
    p.add_argument("--min-score", type=float, metavar="S",
                   help="2D score threshold (default: the preset's)")
    p.add_argument("--cross-camera-nms", default="0.1", metavar="IOU",
                   help="BEV IoU of the class-aware NMS between boxes found from different cameras "
                        "of a rig (default 0.1; 'none' turns it off)")  # fmt: skip
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI frame ids")
    p.add_argument("--split", metavar="NAME",
                   help="KITTI frames of ImageSets/NAME.txt (train, val, ...) or of a .txt file")
    p.add_argument("--sweeps", type=int, default=0, metavar="N",
                   help="nuScenes: stack N previous sweeps with a time-lag channel (authors: 9)")
    p.add_argument("--skip-missing", action="store_true",
                   help="skip (and count) frames, detections, classes or sweeps that are missing "
                        "instead of stopping with an error")  # fmt: skip
    p.add_argument("--overwrite", action="store_true",
                   help="seek every frame again (default: resume, keeping the frames already written)")
    p.add_argument("--prefetch", type=int, default=None, metavar="N",
                   help="frames read ahead on a thread while seeking (0 = read on the main thread "
                        "while the pool seeks; default: 0 for KITTI, whose small reads cost less "
                        "than a second Python thread's GIL hand-offs, 4 for nuScenes)")  # fmt: skip
    p.add_argument("--inflight", type=int, default=2, metavar="N",
                   help="frames sought at once on the Rust pool (default 2: the serial steps of one "
                        "overlap the parallel ones of the next; 1 = one after another)")  # fmt: skip
    p.add_argument("--gt2d", action="store_true",
                   help="GT2D protocol: no 2D score threshold, no 2D NMS")  # fmt: skip


# ---------------------------------------------------------------------------------------------
# anchors, settings, tally


def load_anchors(path: str | Path) -> dict[str, tuple[float, float, float]]:
    """``{class: (l, w, h)}`` from a JSON object ``{"name": [l, w, h]}`` or
    ``{"name": {"size": [l, w, h]}}`` (metres, > 0). Raises ValueError naming the
    file and the class for a bad entry."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--anchors: file not found: {p}")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f'{p}: expected a JSON object {{"class": [l, w, h], ...}}, got {type(doc).__name__}')
    out: dict[str, tuple[float, float, float]] = {}
    for name, v in doc.items():
        size = v.get("size") if isinstance(v, dict) else v
        vals = size if isinstance(size, list) else []
        ok = len(vals) == 3 and all(isinstance(s, int | float) and not isinstance(s, bool) for s in vals)
        if not ok or not all(math.isfinite(s) and s > 0 for s in vals):
            raise ValueError(f"{p}: class {name!r}: expected a size [l, w, h] > 0 in metres, got {v!r}")
        out[str(name)] = (float(vals[0]), float(vals[1]), float(vals[2]))
    return out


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
    from fnp.seeker import SeekerConfig, SeekJob, with_gt2d

    cfg = SeekerConfig.reference() if args.preset == "reference" else SeekerConfig.fixed()
    if args.anchors:
        cfg = replace(cfg, anchors={**cfg.anchors, **load_anchors(args.anchors)})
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
        from fnp.baselines import ClusterConfig, cluster_seek
        from fnp.deps import require

        require("sklearn", "baselines", "fnp seek --method cluster")
        ccfg = replace(ClusterConfig(), classes=tuple(cfg.anchors), cross_camera_nms=cfg.cross_camera_nms)
        if args.gt2d:
            ccfg = replace(ccfg, nms_2d=None, min_score=0.0)
        elif args.min_score is not None:
            ccfg = replace(ccfg, min_score=cfg.min_score)
        return (lambda *a, **k: _Deferred(cluster_seek, *a, **k)), ccfg, set(cfg.anchors)
    return SeekJob, cfg, set(cfg.anchors)


def _settings(args: argparse.Namespace, cfg: Any) -> dict[str, Any]:
    """What decides the result files: a resumed run must use the same."""
    dets = None
    if args.dets:
        d = Path(args.dets)
        st = d.stat()
        dets = {"path": str(d.resolve()), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
    cfg_text = repr(cfg)
    return {
        "dataset": str(Path(args.kitti_dir or args.nuscenes).resolve()),
        "dets": dets,
        "coco_index": args.coco_index,
        "classes": sorted(args.classes) if args.classes else None,
        "method": args.method,
        "config_sha1": hashlib.sha1(cfg_text.encode()).hexdigest(),
        "sweeps": args.sweeps,
    }


def _check_resume(out: Path, settings: dict[str, Any], overwrite: bool) -> None:
    run_file = out / RUN_FILE
    if run_file.is_file() and not overwrite:
        try:
            old = json.loads(run_file.read_text())
        except json.JSONDecodeError:
            old = {}
        diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
        if diff:
            raise ValueError(
                f"{out}: already holds results of fnp seek with other settings "
                f"(differs in {', '.join(diff)}); "
                "use --overwrite to redo every frame, or another --out"
            )
    atomic_write_text(run_file, json.dumps(settings, indent=1) + "\n")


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
                    f"(cameras: {sorted(cam_index)})")  # fmt: skip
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
                        "with --anchors FILE.json or leave it out with --classes")  # fmt: skip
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


def _load_dets(args: argparse.Namespace) -> Any:
    from fnp.detections import load

    return load(args.dets, coco_index=args.coco_index)


def _check_det_frames(
    dets: Any, frames: Sequence[str], all_frames: set[str], dets_path: str, missing: Missing, tally: Tally
) -> None:
    """Detections for frames not in the dataset, and selected frames without detections."""
    det_frames = set(dets.frames())
    unknown = sorted(det_frames - all_frames)
    n_unknown = sum(len(d) for f in unknown for d in dets.for_frame(f).values())  # boxes
    missing("detections for frames not in the dataset", n_unknown,
            f"{dets_path}: detections for {len(unknown)} frame(s) not in the dataset, "
            f"e.g. {unknown[:5]}")  # fmt: skip
    outside = det_frames & all_frames - set(frames)
    if outside:
        tally.notes.append(f"{len(outside)} detection frames outside the selected frames not used")
    without = [f for f in frames if f not in det_frames]
    missing("frames without detections", len(without),
            f"{dets_path}: no detections for {len(without)} selected frame(s), "
            f"e.g. {without[:5]}")  # fmt: skip


# ---------------------------------------------------------------------------------------------
# KITTI


def _kitti_frames(args: argparse.Namespace, root: Path, split: Path) -> list[str]:
    from fnp.data import kitti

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
    import numpy as np

    from fnp.data import kitti
    from fnp.data.prefetch import overlapped

    make_job, cfg, known = _runner(args, rig=False)
    root = Path(args.kitti_dir)
    split = kitti.split_dir(root)
    ids = _kitti_frames(args, root, split)
    tally = Tally()
    missing = Missing(args.skip_missing, tally)
    classes = set(args.classes) if args.classes else None
    dets = None
    if args.dets:
        dets = _load_dets(args)
        all_frames = set(kitti.list_frames(root))
        _check_det_frames(dets, ids, all_frames, args.dets, missing, tally)
        _check_det_classes(dets, known, classes, args.dets, args.skip_missing)
        have = set(dets.frames())
        ids = [i for i in ids if i in have]
    _check_resume(out, _settings(args, cfg), args.overwrite)
    scores_file = out / SCORES_FILE
    if args.overwrite:
        scores_file.unlink(missing_ok=True)
    cut_torn_line(scores_file)
    done = set() if args.overwrite else _kitti_done(out, ids)
    todo = [i for i in ids if i not in done]
    tally.resumed = len(ids) - len(todo)

    with_labels = dets is None

    def boxes(fid: str, fr: Any) -> Boxes2D:
        if dets is not None:
            return _select_dets(dets.for_frame(fid), {KITTI_CAMERA: 0}, {KITTI_CAMERA: fr.image_size},
                                known, classes, tally, missing, args.dets)  # fmt: skip
        lab = fr.labels
        assert lab is not None  # label mode selects frames with a label file
        sel = Boxes2D()
        for i, name in enumerate(lab.names):
            if name == "DontCare" or name not in known or (classes is not None and name not in classes):
                tally.skipped[name] += 1
                continue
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
                       scores=np.array(sel.scores, np.float32), config=cfg)  # fmt: skip
        return fr, job

    ranked = dets is not None
    out_str = os.path.abspath(out)  # once: a relative path would cost a getcwd per file written
    with scores_file.open("a", encoding="utf-8") as side_f:

        def finish(fid: str, loaded: tuple[Any, Any], res: Any) -> None:
            tally.add(res.valid.tolist(), res.reason)
            _write_kitti_frame(side_f, out_str, fid, res, loaded[0].kitti_calib, ranked)

        jobs = overlapped(todo, prepare, lambda _, loaded: loaded[1].start(), finish, args.prefetch,
                          args.inflight)  # fmt: skip
        for _ in progress(jobs, "fnp seek", total=len(todo)):
            pass
    sync_filesystem(out)  # the result files were not fsynced one by one
    return tally


# ---------------------------------------------------------------------------------------------
# nuScenes


def _nusc_doc(fr: Any, res: Any, sweeps_used: int) -> dict[str, Any]:
    import numpy as np

    ranking = res.scores2d.astype(np.float64) * res.score.astype(np.float64)
    return {
        "token": fr.token,
        "box_layout": "x y z dx dy dz heading (LIDAR_TOP, m, rad, z centre)",
        "boxes": res.boxes.astype(float).round(5).tolist(),
        "labels": list(res.labels),
        "scores": res.scores2d.astype(float).tolist(),
        "oracle_scores": res.score.astype(float).round(6).tolist(),
        "ranking_scores": ranking.round(6).tolist(),
        "valid": res.valid.tolist(),
        "reason": list(res.reason),
        "cameras": [fr.cameras[int(c)].name for c in res.cameras],
        "boxes2d": res.boxes2d.astype(float).round(3).tolist(),
        "lidar2ego": np.asarray(fr.lidar2ego, dtype=float).tolist(),
        "ego2global": np.asarray(fr.ego2global, dtype=float).tolist(),
        "sweeps": sweeps_used,
    }


def write_nusc_results(out: Path, docs: Iterable[dict[str, Any]], tally: Tally) -> Any:
    """``OUT/results_nusc.json`` from per-sample documents (valid boxes of the 10 classes,
    ranking score); other classes stay in the per-sample files and are counted."""
    import numpy as np

    from fnp.data.nuscenes import CLASSES
    from fnp.data.nuscenes_results import SampleDetections, write_results

    samples = []
    other: Counter[str] = Counter()
    for doc in docs:
        keep = [i for i, v in enumerate(doc["valid"]) if v and doc["labels"][i] in CLASSES]
        valid = [i for i, v in enumerate(doc["valid"]) if v]
        other.update(doc["labels"][i] for i in valid if doc["labels"][i] not in CLASSES)
        samples.append(
            SampleDetections(
                token=doc["token"],
                boxes=np.array([doc["boxes"][i] for i in keep], np.float64).reshape(-1, 7),
                scores=np.array([doc["ranking_scores"][i] for i in keep], np.float64),
                names=[doc["labels"][i] for i in keep],
                lidar2ego=np.array(doc["lidar2ego"], np.float64),
                ego2global=np.array(doc["ego2global"], np.float64),
            )
        )
    meta = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False,
            "use_external": False}  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = write_results(out / "results_nusc.json", samples, meta=meta)
    if not report.velocity_given:
        tally.notes.append("results_nusc.json has no velocities (the seeker estimates none; written as 0)")
    for w in caught:
        if "velocit" not in str(w.message):
            tally.notes.append(str(w.message))
    if other:
        tally.notes.append(
            "results_nusc.json leaves out non-nuScenes classes ("
            + ", ".join(f"{k} {v}" for k, v in other.most_common()) + "; kept in the per-sample files)"
        )
    if report.num_cut:
        tally.notes.append(f"results_nusc.json: {report.num_cut} boxes over the 500-per-sample cap left out")
    return report


def _seek_nuscenes(args: argparse.Namespace, out: Path) -> Tally:
    import numpy as np

    from fnp.data import nuscenes
    from fnp.data.infos import malformed_entries, read_nuscenes_infos
    from fnp.data.prefetch import WriteBehind, overlapped

    if args.frames or args.split:
        raise ValueError("--frames and --split apply to KITTI_DIR only")
    if args.sweeps < 0:
        raise ValueError(f"--sweeps: expected N >= 0, got {args.sweeps}")
    make_job, cfg, known = _runner(args, rig=True)
    info_path = Path(args.nuscenes)
    samples = read_nuscenes_infos(info_path, args.data_root)  # read once
    if not samples:
        raise ValueError(f"{info_path}: the info file has no samples")
    no_token = [s.index for s in samples if not isinstance(s.token, str) or not s.token]
    if no_token:
        raise ValueError(
            f"{info_path}: sample {no_token[0]}: no sample token ({len(no_token)} sample(s)); "
            "results_nusc.json is keyed by it"
        )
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
        dets = _load_dets(args)
        _check_det_frames(dets, tokens, set(tokens), args.dets, missing, tally)
        _check_det_classes(dets, known, classes, args.dets, args.skip_missing)
        have = set(dets.frames())
        samples = [s for s in samples if s.token in have]
    elif any(not s.cam_instances for s in samples) and samples[0].info_format != "mmdet3d-v1-nuscenes":
        raise ValueError(
            f"{info_path}: a {samples[0].info_format} info has no label 2D boxes (cam_instances); pass --dets"
        )
    _check_resume(out, _settings(args, cfg), args.overwrite)
    todo = [s for s in samples if args.overwrite or not (out / f"{s.token}.json").is_file()]
    tally.resumed = len(samples) - len(todo)

    def boxes(s: Any, fr: Any) -> Boxes2D:
        if dets is not None:
            cam_index = {c.name: i for i, c in enumerate(fr.cameras)}
            sizes = {c.name: (c.width, c.height) for c in fr.cameras}
            return _select_dets(dets.for_frame(s.token), cam_index, sizes, known, classes, tally, missing,
                                args.dets)  # fmt: skip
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
                       cameras=np.array(sel.cameras, np.int64), config=cfg)  # fmt: skip
        return fr, stack, job

    with WriteBehind(depth=32, workers=WRITERS) as writer:

        def finish(s: Any, loaded: tuple[Any, Any, Any], res: Any) -> None:
            fr, stack, _ = loaded
            tally.add(res.valid.tolist(), res.reason)
            doc = _nusc_doc(fr, res, 0 if stack is None else stack.used)
            writer.submit(atomic_write_text, out / f"{s.token}.json", json.dumps(doc, indent=1) + "\n")

        start = lambda _, loaded: loaded[2].start()  # noqa: E731
        jobs = overlapped(todo, prepare, start, finish, args.prefetch, args.inflight)
        for _ in progress(jobs, "fnp seek", total=len(todo)):
            pass

    docs = (_read_doc(out / f"{s.token}.json") for s in samples)
    write_nusc_results(out, docs, tally)
    return tally


def run(args: argparse.Namespace) -> int:
    if (args.kitti_dir is None) == (args.nuscenes is None):
        print("fnp seek: error: give exactly one of KITTI_DIR or --nuscenes INFO", file=sys.stderr)
        return 2
    if args.coco_index and not args.dets:
        print("fnp seek: error: --coco-index needs --dets", file=sys.stderr)
        return 2
    if args.prefetch is None:
        args.prefetch = 0 if args.kitti_dir is not None else 4
    if args.prefetch < 0:
        raise ValueError(f"--prefetch: expected N >= 0, got {args.prefetch}")
    if args.inflight < 1:
        raise ValueError(f"--inflight: expected N >= 1, got {args.inflight}")
    t0 = time.perf_counter()
    out = ensure_dir(args.out, "--out")
    tally = _seek_kitti(args, out) if args.kitti_dir is not None else _seek_nuscenes(args, out)
    print(tally.summary(time.perf_counter() - t0))
    return 0
