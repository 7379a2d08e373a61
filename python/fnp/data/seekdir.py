"""The ``fnp seek`` output folder: its one writer and its one reader.

``fnp seek`` (`fnp.commands.seek`) drives the search and hands each finished frame to
this module; ``fnp export``, ``fnp relabel`` and the training frame sources
(`fnp.frames`) read the folder back through it. Every file is written atomically.

KITTI runs (one camera, ``image_2``):

* ``OUT/<id>.txt``: one 16-column KITTI result line per valid 3D box (class, 2D box, 3D
  box in the rectified camera frame, score). The score column is the *ranking score*
  ``2D score x quality`` (`fnp.SeekResult.ranking`, in [0, 1]; as ``fnp demo`` ranks) with
  detections, the 2D score with label boxes (`write_kitti_frame`). Not fsynced one by
  one: the run syncs the file system once at its end.
* ``OUT/scores.jsonl``: per frame one JSON line (`read_scores`), aligned with the lines of
  ``OUT/<id>.txt``: ``{"frame", "score_column", "labels", "score" (the column),
  "score_2d", "oracle_score", "quality"}``.

nuScenes runs (a rig of six cameras):

* ``OUT/<token>.json`` per sample (`nuscenes_doc`): every input 2D box with its 3D box,
  validity and reason::

      {"token", "box_layout", "boxes": [[7] * K], "labels": [K], "scores": [K 2D],
       "oracle_scores": [K], "qualities": [K], "ranking_scores": [K], "valid": [K],
       "reason": [K], "cameras": [K], "boxes2d": [[4] * K], "lidar2ego": 4x4,
       "ego2global": 4x4, "sweeps": int}

  (``ranking_scores`` = ``scores x qualities``, `fnp.SeekResult.ranking`.)

* ``OUT/results_nusc.json``: the devkit's results format (`write_nuscenes_results`), the
  valid boxes of the 10 detection classes scored by the ranking score.

Both: ``OUT/seek_run.json``, the settings that decide the result files (`run_settings`);
a resumed run with other settings is refused (`check_resume`). Resume: a KITTI frame is
done when its result file has as many lines as its record in ``scores.jsonl``
(`kitti_done`), a nuScenes sample when its ``<token>.json`` exists.

Read back, a frame is a `fnp.boxset.BoxSet` of its valid rows (source `Source.SEEKER`,
class tuple: its names in order of first appearance). Scores, one vocabulary: its
``scores`` are the ranking score (KITTI: the score column; nuScenes: ``ranking_scores``);
`read_nuscenes` with ``scores="2d"`` gives the 2D detector's scores instead (the
per-sample file's ``scores`` key, kept under that name so that folders written earlier
stay readable).
"""

from __future__ import annotations

import json
import os
import warnings
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from numpy.typing import NDArray

from fnp.boxset import BoxSet, Source
from fnp.data.kitti import KittiCalib, format_label_lines, read_labels, write_label_file
from fnp.data.nuscenes import CLASSES as NUSC_CLASSES
from fnp.data.nuscenes_results import SampleDetections, WriteReport, write_results
from fnp.detections import MAX_LINE_BYTES
from fnp.io import read_text
from fnp.resume import check_settings, file_digest, jsonable

__all__ = [
    "NUSC_RESULTS_FILE",
    "RUN_FILE",
    "SCORES_FILE",
    "check_resume",
    "cut_torn_line",
    "kitti_done",
    "kitti_frames",
    "kitti_result_lines",
    "nuscenes_doc",
    "nuscenes_doc_text",
    "nuscenes_labels_doc",
    "read_kitti",
    "read_nuscenes",
    "read_nuscenes_doc",
    "read_scores",
    "run_settings",
    "write_kitti_frame",
    "write_nuscenes_results",
]

RUN_FILE = "seek_run.json"
SCORES_FILE = "scores.jsonl"
NUSC_RESULTS_FILE = "results_nusc.json"


# ---------------------------------------------------------------------------------------------
# settings and resume


def run_settings(
    dataset: str | Path,
    dets: str | Path | None,
    coco_index: str | Path | None,
    classes: Sequence[str] | None,
    method: str,
    config: Any,
    sweeps: int,
    *,
    preset: str | None = None,
    data_root: str | Path | None = None,
) -> dict[str, Any]:
    """What decides the result files (``OUT/seek_run.json``): a resumed run must use the
    same (`fnp.resume`). ``dataset``: the KITTI folder, nuScenes info file or dataroot
    (``dataset``: its resolved path; an info file also by content, ``dataset_content``);
    ``dets`` / ``coco_index``: the detection file and COCO index, by content (sha256 and
    size; None = label boxes); ``config``: the seeker's (or baseline's) config, every
    field; ``data_root``: the nuScenes ``--data-root`` (resolved path)."""
    ds = Path(dataset)
    return {
        "dataset": str(ds.resolve()),
        "dataset_content": file_digest(ds, "dataset") if ds.is_file() else None,
        "data_root": str(Path(data_root).resolve()) if data_root else None,
        "dets": file_digest(dets, "--dets") if dets else None,
        "coco_index": file_digest(coco_index, "--coco-index") if coco_index else None,
        "classes": sorted(classes) if classes else None,
        "method": method,
        "preset": preset,
        "config": jsonable(config),
        "sweeps": sweeps,
    }


def check_resume(out: Path, settings: dict[str, Any], overwrite: bool) -> None:
    """Refuse a folder holding results of other settings (unless ``overwrite``), naming
    each setting with its recorded and its new value, then write ``settings`` as its
    ``OUT/seek_run.json`` (`fnp.resume.check_settings`; called under the folder's lock)."""
    check_settings(out / RUN_FILE, settings, output=str(out), overwrite=overwrite,
                   hint="use --overwrite to redo every frame, or another --out")


# ---------------------------------------------------------------------------------------------
# KITTI


def write_kitti_frame(side_f: IO[str], out: str, fid: str, res: Any, kitti_calib: Any, ranked: bool) -> None:
    """Write one frame of a `fnp.SeekResult` ``res``: its side line to ``side_f`` (the open
    ``scores.jsonl``, buffered: written in blocks, not flushed per frame) and its result
    file ``out/<fid>.txt`` (``out`` an absolute path: a relative one would cost a getcwd
    per file). The result file is written atomically but not fsynced (the run syncs the
    file system once at its end). A resumed run counts a frame done only when its result
    file has as many lines as its side record has rows (`kitti_done`): a frame whose
    record a kill or a power cut lost, or whose file it emptied, is sought again. The
    score column is the ranking score ``2D x quality`` (`fnp.SeekResult.ranking`) when
    ``ranked``, else the 2D score."""
    bs = res.boxset()  # the valid rows, 2D scores (format_label_lines works in float64 anyway)
    v = np.nonzero(res.valid)[0]
    s2d = bs.scores
    oracle = res.score[v].astype(np.float64)
    quality = res.quality[v].astype(np.float64)
    column = s2d * quality if ranked else s2d
    # one rounding and one conversion for the score lists (this runs per frame)
    col6, s2d6, oracle6, quality6 = np.stack([column, s2d, oracle, quality]).round(6).tolist()
    side = {
        "frame": fid,
        "score_column": "2D score x quality" if ranked else "2D score",
        "labels": bs.names,
        "score": col6,
        "score_2d": s2d6,
        "oracle_score": oracle6,
        "quality": quality6,
    }
    lines = format_label_lines(side["labels"], bs.boxes2d, bs.boxes, column, kitti_calib)
    side_f.write(json.dumps(side) + "\n")
    write_label_file(os.path.join(out, f"{fid}.txt"), lines, durable=False)


def kitti_result_lines(res: Any, kitti_calib: KittiCalib | str | Path, precision: int = 4) -> list[str]:
    """KITTI result lines (16 columns: class, 2D box, 3D box in the rectified camera
    frame, score) of the valid boxes of a `fnp.SeekResult` ``res``; ``kitti_calib`` is a
    `fnp.data.kitti.KittiCalib` or a calib file path. The score is the 2D score, as the
    authors output it (``fnp seek`` with label boxes writes the same column)."""
    bs = res.boxset()
    return format_label_lines(bs.names, bs.boxes2d, bs.boxes, bs.scores, kitti_calib, precision)


def kitti_done(out: Path, ids: Sequence[str]) -> set[str]:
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
    """Drop a last line without its newline (a run killed while appending). The line is
    found from the end of the file, at most `MAX_LINE_BYTES` back: a longer last line is
    not a record this module wrote, and is a ValueError naming the file (nothing cut)."""
    if not path.is_file():
        return
    with path.open("r+b") as f:
        size = f.seek(0, os.SEEK_END)
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        pos, keep = size, None
        while keep is None and pos > 0 and size - pos <= MAX_LINE_BYTES:
            n = min(1 << 16, pos)
            pos -= n
            f.seek(pos)
            i = f.read(n).rfind(b"\n")
            if i >= 0:
                keep = pos + i + 1
        if keep is None and pos == 0 and size <= MAX_LINE_BYTES:
            keep = 0  # the only line is torn
        if keep is None:
            raise ValueError(f"{path}: its last line is longer than {MAX_LINE_BYTES} bytes: not a "
                             f"{SCORES_FILE} of fnp seek (corrupt?); rerun with --overwrite")
        f.truncate(keep)


def read_scores(out: str | Path) -> dict[str, dict[str, Any]]:
    """``OUT/scores.jsonl`` of a KITTI run: frame id -> its side record (``labels``,
    ``score`` (the result file's column), ``score_2d``, ``oracle_score``, aligned with
    the lines of ``OUT/<id>.txt``). A frame sought twice (a resumed run) keeps its
    last record; a torn last line is ignored. Streamed, a line of at most
    `MAX_LINE_BYTES` at a time; a longer or non-UTF-8 line is a ValueError naming the
    file and line."""
    p = Path(out) / SCORES_FILE
    recs: dict[str, dict[str, Any]] = {}
    if not p.is_file():
        return recs
    with p.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        for lineno, raw in enumerate(iter(lambda: f.readline(MAX_LINE_BYTES + 1), b""), start=1):
            if len(raw) > MAX_LINE_BYTES:
                raise ValueError(f"{p}:{lineno}: longer than {MAX_LINE_BYTES} bytes: not a {SCORES_FILE} "
                                 "of fnp seek (corrupt?); rerun with --overwrite")
            last = f.tell() >= size
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError:
                if last:
                    break  # torn last line
                raise ValueError(f"{p}:{lineno}: not UTF-8 text (corrupt?); rerun with --overwrite") from None
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except (json.JSONDecodeError, RecursionError):
                if last:
                    break  # torn last line
                raise ValueError(f"{p}:{lineno}: not a JSON line") from None
            if not isinstance(rec, dict) or "frame" not in rec:
                raise ValueError(f"{p}:{lineno}: not a {SCORES_FILE} record (no 'frame' key)")
            recs[str(rec["frame"])] = rec
    return recs


def kitti_frames(out_dir: str | os.PathLike[str]) -> list[str]:
    """The KITTI frame ids whose result file ``OUT/<id>.txt`` the folder holds, sorted:
    the frames an ``fnp seek`` run (or an ``fnp relabel`` round) labelled, which is the
    one split it was given. FileNotFoundError naming the folder when it is missing or
    holds no result file (a nuScenes seek writes ``<token>.json``)."""
    d = Path(out_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"pseudo-label folder not found: {d}")
    ids = sorted(p.stem for p in d.glob("*.txt") if p.is_file() and not p.name.startswith("."))
    if not ids:
        extra = " (it holds nuScenes results, <token>.json)" if (d / NUSC_RESULTS_FILE).is_file() else ""
        raise FileNotFoundError(
            f"{d}: holds no KITTI result files <id>.txt{extra}; expected the output of fnp seek KITTI_DIR"
        )
    return ids


def read_kitti(out_dir: str | Path, frame_id: str, calib: KittiCalib) -> BoxSet | None:
    """The pseudo-labels of a KITTI frame from ``OUT/<id>.txt`` (None if it has no file;
    ``fnp seek`` writes one per frame, empty when nothing was found).

    Boxes are recomputed from the file's camera columns (4 decimals) with ``calib``;
    ``scores`` is the score column, ``boxes2d`` the 2D columns, every camera ``image_2``.
    Raises ValueError naming the file when it has no score column (a 15-column label file).
    """
    p = Path(out_dir) / f"{frame_id}.txt"
    if not p.is_file():
        return None
    lab = read_labels(p, calib)
    if lab.scores is None:
        raise ValueError(
            f"{p}: a KITTI label file (15 columns, no 16th score column); "
            "expected fnp seek results (16 columns)"
        )
    return lab.to_boxset(source=Source.SEEKER)


# ---------------------------------------------------------------------------------------------
# nuScenes


# the keys a per-sample document needs for the run's results_nusc.json (resume)
_DOC_KEYS = ("token", "valid", "labels", "boxes", "ranking_scores", "lidar2ego", "ego2global")


def nuscenes_doc(fr: Any, res: Any, sweeps_used: int) -> dict[str, Any]:
    """The per-sample document (module docstring) of a `fnp.data.nuscenes.NuScenesFrame`
    ``fr`` and its `fnp.SeekResult` ``res``; ``sweeps_used``: the sweeps stacked."""
    ranking = res.ranking
    return {
        "token": fr.token,
        "box_layout": "x y z dx dy dz heading (LIDAR_TOP, m, rad, z centre)",
        "boxes": res.boxes.astype(float).round(5).tolist(),
        "labels": list(res.labels),
        "scores": res.scores2d.astype(float).tolist(),
        "oracle_scores": res.score.astype(float).round(6).tolist(),
        "qualities": res.quality.astype(float).round(6).tolist(),
        "ranking_scores": ranking.round(6).tolist(),
        "valid": res.valid.tolist(),
        "reason": list(res.reason),
        "cameras": [fr.cameras[int(c)].name for c in res.cameras],
        "boxes2d": res.boxes2d.astype(float).round(3).tolist(),
        "lidar2ego": np.asarray(fr.lidar2ego, dtype=float).tolist(),
        "ego2global": np.asarray(fr.ego2global, dtype=float).tolist(),
        "sweeps": sweeps_used,
    }


def nuscenes_labels_doc(token: str, labels: BoxSet, lidar2ego: NDArray[np.float64],
                        ego2global: NDArray[np.float64], sweeps_used: int) -> dict[str, Any]:
    """A per-sample document (module docstring) of K labels that did not come from one
    search (``fnp relabel``'s merged seeker + detector labels), so that `read_nuscenes`,
    ``fnp export`` and `write_nuscenes_results` read it as they read ``fnp seek``'s: every
    row valid, ``scores`` = ``ranking_scores`` = the label's score, no oracle score or
    quality (null). ``labels``: LIDAR_TOP boxes with their ``cameras`` and ``boxes2d`` px,
    the image each box projects into and its projected rectangle (``""`` and zeros for
    none); ValueError naming the sample when it carries neither."""
    k = len(labels)
    if labels.cameras is None:
        raise ValueError(f"{token}: labels without their cameras (the per-sample file names one per box)")
    r2 = labels.require_2d(token)
    sc = labels.scores
    return {
        "token": token,
        "box_layout": "x y z dx dy dz heading (LIDAR_TOP, m, rad, z centre)",
        "boxes": labels.boxes.round(5).tolist(),
        "labels": labels.names,
        "scores": sc.round(6).tolist(),
        "oracle_scores": [None] * k,
        "qualities": [None] * k,
        "ranking_scores": sc.round(6).tolist(),
        "valid": [True] * k,
        "reason": [""] * k,
        "cameras": list(labels.cameras),
        "boxes2d": r2.round(3).tolist(),
        "lidar2ego": np.asarray(lidar2ego, dtype=float).tolist(),
        "ego2global": np.asarray(ego2global, dtype=float).tolist(),
        "sweeps": int(sweeps_used),
    }


def nuscenes_doc_text(doc: dict[str, Any]) -> str:
    """A per-sample document as its file holds it."""
    return json.dumps(doc, indent=1) + "\n"


def read_nuscenes_doc(p: Path) -> dict[str, Any]:
    """A per-sample result written earlier (resume): a ValueError naming the file when it
    is torn, corrupt or from another version, instead of a KeyError later."""
    try:
        doc = json.loads(read_text(p))
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON (truncated or corrupt? rerun with --overwrite): {e}") from None
    missing = [k for k in _DOC_KEYS if k not in doc] if isinstance(doc, dict) else list(_DOC_KEYS)
    if missing:
        raise ValueError(
            f"{p}: not an fnp seek result of this version (missing {missing}); rerun with --overwrite"
        )
    return doc


def write_nuscenes_results(out: Path, docs: Iterable[dict[str, Any]]) -> tuple[WriteReport, list[str]]:
    """``OUT/results_nusc.json`` from per-sample documents (valid boxes of the 10 classes,
    ranking score); other classes stay in the per-sample files and are counted. Returns
    the write report and the notes for the run's summary (no velocities, classes left
    out, boxes over the per-sample cap)."""
    samples = []
    notes: list[str] = []
    other: Counter[str] = Counter()
    for doc in docs:
        keep = [i for i, v in enumerate(doc["valid"]) if v and doc["labels"][i] in NUSC_CLASSES]
        valid = [i for i, v in enumerate(doc["valid"]) if v]
        other.update(doc["labels"][i] for i in valid if doc["labels"][i] not in NUSC_CLASSES)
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
    meta = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False}
    meta["use_external"] = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = write_results(out / NUSC_RESULTS_FILE, samples, meta=meta)
    if not report.velocity_given:
        notes.append(f"{NUSC_RESULTS_FILE} has no velocities (the seeker estimates none; written as 0)")
    for w in caught:
        if "velocit" not in str(w.message):
            notes.append(str(w.message))
    if other:
        notes.append(
            f"{NUSC_RESULTS_FILE} leaves out non-nuScenes classes ("
            + ", ".join(f"{k} {v}" for k, v in other.most_common())
            + "; kept in the per-sample files)"
        )
    if report.num_cut:
        notes.append(f"{NUSC_RESULTS_FILE}: {report.num_cut} boxes over the 500-per-sample cap left out")
    return report, notes


def read_nuscenes(out_dir: str | Path, token: str,
                  scores: Literal["ranking", "2d"] = "ranking") -> BoxSet | None:
    """The valid boxes of ``OUT/<token>.json`` (None if absent), with their 2D boxes and
    camera names: ``scores`` the ranking scores (``ranking_scores``), or with
    ``scores="2d"`` the 2D scores (the file's ``scores``). Raises ValueError naming the
    file when it is not an ``fnp seek`` per-sample file or a valid row has a non-finite
    box or score (either kind)."""
    if scores not in ("ranking", "2d"):
        raise ValueError(f"scores: expected 'ranking' or '2d', got {scores!r}")
    p = Path(out_dir) / f"{token}.json"
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
        valid = [bool(v) for v in doc["valid"]]
        labels = list(doc["labels"])
        if len(labels) != len(valid):
            raise ValueError(f"{len(valid)} valid flags for {len(labels)} labels")
        v = [i for i, ok in enumerate(valid) if ok]
        boxes = np.array([doc["boxes"][i] for i in v], dtype=np.float64).reshape(-1, 7)
        ranking = np.array([doc["ranking_scores"][i] for i in v], dtype=np.float64)
        s2d = np.array([doc["scores"][i] for i in v], dtype=np.float64)
        out = BoxSet.from_names(
            boxes,
            [str(labels[i]) for i in v],
            ranking if scores == "ranking" else s2d,
            source=Source.SEEKER,
            boxes2d=np.array([doc["boxes2d"][i] for i in v], dtype=np.float64).reshape(-1, 4),
            cameras=[str(doc["cameras"][i]) for i in v] if "cameras" in doc else None,
        )
    except (json.JSONDecodeError, KeyError, IndexError, TypeError, ValueError) as e:
        raise ValueError(f"{p}: not an fnp seek per-sample file ({type(e).__name__}: {e})") from None
    finite = [np.isfinite(a).all() for a in (boxes, ranking, s2d)]
    if not all(finite):
        raise ValueError(f"{p}: non-finite box or score among the valid rows")
    return out
