"""``fnp relabel``: one self-training round through files, for an external detector.

    fnp relabel --data kitti:DIR --predictions PRED --pseudo-labels OLD --out NEW
                [--novel CLASS ...] [--classes CLASS ...] [--split NAME | --frames ID ...]
                [--preset fixed|reference] [--base-precision P|none] [--min-score S]
                [--ema-momentum M] [--bank-capacity N]
    fnp relabel --data nuscenes:INFO|nuscenes:DATAROOT --predictions RESULTS.json
                --pseudo-labels OLD --out NEW [--setting setting1|setting2|setting3 | --novel CLASS ...]
                [--split S | --scenes NAME ...] [--version V] [--sweeps N [--skip-missing]] ...

For detectors trained in OpenPCDet or mmdetection3d: after a training round,
write the detector's predictions on the training frames and run this command:
KITTI, as KITTI result files (``PRED/<id>.txt``, 16 columns with the score);
nuScenes, as the devkit's results file (``results_nusc.json``, global frame, what
mmdetection3d / OpenPCDet write for the devkit's evaluation, or a folder holding
one), with every training sample in it. The frames are read as ``fnp train``
reads them (`fnp.frames.parse_data_spec`: a KITTI folder, a nuScenes info file,
or a devkit dataroot with ``--split`` / ``--scenes`` / ``--version``). It does
what ``fnp train`` does between two rounds (`fnp.selftrain.relabel_round`):

1. the base-calibrated threshold (``--base-precision``, default 0.8; ``none``
   = the authors' rule only) from the predictions of the base classes against
   ``label_2``;
2. the per-class EMA threshold over the novel predictions, in file order;
3. the merge with the seeker boxes (class-agnostic BEV NMS 0.1, removal of
   boxes overlapping base GT or the ego box);
4. the memory bank: the merged boxes are offered to it (seeker boxes once).

``OLD`` is the output of ``fnp seek`` (round 1) or of a previous
``fnp relabel`` (whose bank and EMA thresholds it continues; the seeker boxes
are read again from the ``fnp seek`` folder its state names, since they do
not change between rounds).
The round's frames are those ``OLD`` holds (one ``fnp seek`` split), unless
``--split`` or ``--frames`` chooses them; ``PRED`` needs a file (KITTI) or a results entry
(nuScenes) for each.
``NEW`` gets the merged labels (score = 2D score for seeker boxes, detector
score otherwise; train the next round on them, e.g. through ``fnp export``) in
the ``fnp seek`` folder's format (`fnp.data.seekdir`): KITTI, one result file
per frame (2D box = the projected 3D box); nuScenes, ``NEW/<token>.json`` per
sample (each box with the camera it projects into most and that rectangle) and
``NEW/results_nusc.json``. Also ``NEW/bank.npz`` (the memory bank, `fnp.MemoryBank.load`: the
file the mmdetection3d transform and the OpenPCDet augmentor entry of `fnp.integrations`
read, docs/frameworks.md) and
``NEW/relabel_state.json`` (EMA thresholds, which rows are seeker boxes, the
round's statistics). Prediction rows of classes the detector config does not
know are counted and reported, not used. Classes: KITTI Car Pedestrian Cyclist
with novel Pedestrian Cyclist; nuScenes the 10 detection classes with the novel
classes of ``--setting`` (default setting1), as ``fnp train``. No torch needed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.boxset import BoxSet, Source
from fnp.classes import NUSC_CLASSES, SPLITS
from fnp.data import kitti, seekdir
from fnp.data.nuscenes_results import NuscenesResults, read_results, results_to_lidar
from fnp.frames import FrameSource, KittiSource, NuScenesSource, parse_data_spec
from fnp.geometry import project_boxes
from fnp.io import atomic_write_text, json_safe, load_json_file
from fnp.lock import command_line, output_lock
from fnp.memory import BankConfig, MemoryBank
from fnp.selftrain import RelabelConfig, RoundFrame, SelfTrainState, inert_round, round_frame

__all__ = ["DESCRIPTION", "STATE_FILE", "add_arguments", "run"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()
STATE_FILE = "relabel_state.json"
BANK_FILE = "bank.npz"


def _precision(v: str) -> float | None:
    if v.lower() == "none":
        return None
    try:
        return float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1] or none, got {v!r}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="kitti:DIR|nuscenes:INFO|nuscenes:DATAROOT",
                   help="the training frames (a .pkl info is read by a restricted unpickler)")
    p.add_argument("--predictions", required=True, metavar="PRED",
                   help="KITTI: the detector's result files <id>.txt (16 columns); nuScenes: its "
                        "devkit results file (results_nusc.json, or a folder holding one)")
    p.add_argument("--pseudo-labels", required=True, metavar="OLD",
                   help="fnp seek output, or a previous fnp relabel --out")
    p.add_argument("--out", required=True, metavar="NEW", help="output folder (created)")
    p.add_argument("--classes", nargs="+", default=None, metavar="CLASS",
                   help="the detector's classes (default: KITTI Car Pedestrian Cyclist; nuScenes the "
                        "10 detection classes)")
    p.add_argument("--novel", nargs="+", default=None, metavar="CLASS",
                   help="novel classes (default: KITTI Pedestrian Cyclist; nuScenes those of --setting)")
    p.add_argument("--setting", choices=tuple(SPLITS),
                   help="nuScenes base/novel split giving --novel (default: setting1)")
    p.add_argument("--split", help="KITTI ImageSets split (default: the frames --pseudo-labels holds), or "
                                   "the devkit split of a nuscenes:DATAROOT (train, val, mini_train, ...)")
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI frame ids")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuscenes:DATAROOT: only these scenes")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuscenes:DATAROOT: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--sweeps", type=int, default=0, metavar="N",
                   help="nuScenes: previous sweeps stacked into the points the bank cuts (default 0)")
    p.add_argument("--skip-missing", action="store_true",
                   help="nuScenes: skip sweep files that are absent (counted), instead of an error")
    p.add_argument("--preset", choices=("fixed", "reference"), default="fixed",
                   help="bank preset (reference: bank and EMA reset every round)")
    p.add_argument("--base-precision", type=_precision, default=0.8, metavar="P|none")
    p.add_argument("--min-score", type=float, default=0.1)
    p.add_argument("--ema-momentum", type=float, default=0.9997)
    p.add_argument("--calib-match-dist", type=float, default=1.0, metavar="M")
    p.add_argument("--bank-capacity", type=int, default=60)


def _read_state(old: Path) -> dict[str, Any] | None:
    p = old / STATE_FILE
    if not p.is_file():
        return None
    try:
        st = load_json_file(p)
        if st.get("format") != "fnp-relabel":
            raise ValueError("no format=fnp-relabel key")
    except (ValueError, AttributeError) as e:
        raise ValueError(f"{p}: not an fnp relabel state file ({e})") from None
    return dict(st)


def _classes(args: argparse.Namespace, kind: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(classes, novel) of the command line, with the dataset's defaults (module docstring)."""
    if kind == "kitti":
        if args.setting is not None:
            raise ValueError("--setting applies to nuscenes data; give --novel for kitti:DIR")
        classes = tuple(args.classes or ("Car", "Pedestrian", "Cyclist"))
        novel = args.novel if args.novel is not None else [c for c in ("Pedestrian", "Cyclist")
                                                           if c in classes]
        return classes, tuple(novel)
    if args.setting is not None and args.novel is not None:
        raise ValueError("give at most one of --setting and --novel")
    classes = tuple(args.classes or NUSC_CLASSES)
    novel = args.novel if args.novel is not None else SPLITS[args.setting or "setting1"][1]
    return classes, tuple(novel)


def _nuscenes_predictions(path: Path) -> NuscenesResults:
    """The detector's devkit results file (``PRED`` itself or ``PRED/results_nusc.json``)."""
    f = path / seekdir.NUSC_RESULTS_FILE if path.is_dir() else path
    if not f.is_file():
        raise FileNotFoundError(f"--predictions: nuScenes results file not found: {f} (the detector's "
                                f"devkit results JSON, or a folder holding {seekdir.NUSC_RESULTS_FILE})")
    # no 500-box cap: these are training-frame predictions, not a leaderboard submission
    return read_results(f, max_boxes=None)


def _frame_predictions(source: FrameSource, i: int, pred: Path, results: NuscenesResults | None,
                       kitti_calib: Any) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str],
                                               NDArray[np.bool_]]:
    """Frame ``i``'s predictions: boxes (K, 7) LiDAR frame, scores (K,), K names and which
    rows have a 3D box (KITTI result lines may have none)."""
    fid = source.frame_id(i)
    if results is None:  # KITTI result files
        pp = pred / f"{fid}.txt"
        if not pp.is_file():
            raise FileNotFoundError(f"prediction file not found: {pp} (one per training frame: predict the "
                                    "frames of --pseudo-labels, or choose frames with --split / --frames)")
        pl = kitti.read_labels(pp, kitti_calib)
        if pl.scores is None:
            raise ValueError(f"{pp}: prediction files need the 16th score column")
        return (pl.boxes.reshape(-1, 7), pl.scores.astype(np.float64), list(pl.names),
                np.asarray(pl.has_3d, bool))
    smp = results.samples.get(fid)
    if smp is None:
        raise ValueError(f"{results.path}: no results for sample {fid} (the predictions must cover every "
                         "training sample, as the devkit's results format does for its split)")
    assert isinstance(source, NuScenesSource)
    det = results_to_lidar(smp, *source.poses(i))
    return det.boxes, det.scores, list(det.names), np.ones(len(det.names), bool)


def _nuscenes_doc(token: str, labels: BoxSet, meta: Any, sweeps: int) -> dict[str, Any]:
    """The per-sample file of the merged labels: each box with the camera whose image
    holds the largest part of its projection (none: ``""``, zeros)."""
    k = len(labels)
    cams = [""] * k
    rects = np.zeros((k, 4))
    best = np.zeros(k)
    for cal in meta["cameras"] if k else ():
        r, vis = project_boxes(labels.boxes, cal)
        r = np.asarray(r, np.float64)
        area = np.where(np.asarray(vis), (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1]), 0.0)
        for j in np.flatnonzero(area > best):
            cams[j], rects[j], best[j] = cal.name, r[j], area[j]
    with_2d = BoxSet(labels.boxes, labels.labels, labels.classes, labels.scores, labels.source, rects,
                     tuple(cams))
    return seekdir.nuscenes_labels_doc(token, with_2d, meta["lidar2ego"], meta["ego2global"], sweeps)


def run(args: argparse.Namespace) -> int:
    with output_lock(args.out, command_line(args)):  # one writer per --out (fnp.lock)
        return _relabel(args)


def _relabel(args: argparse.Namespace) -> int:
    kind = args.data.partition(":")[0]
    if kind not in ("kitti", "nuscenes"):
        raise ValueError(f"--data: expected kitti:DIR, nuscenes:INFO or nuscenes:DATAROOT, got {args.data!r}")
    classes, novel = _classes(args, kind)
    if len(set(classes)) != len(classes):
        raise ValueError(f"--classes must be unique, got {list(classes)}")
    bad = [c for c in novel if c not in classes]
    if bad:
        raise ValueError(f"--novel {bad} not in --classes {list(classes)}")
    if not math.isfinite(args.min_score):
        raise ValueError(f"--min-score must be finite, got {args.min_score}")
    if args.sweeps < 0:
        raise ValueError(f"--sweeps must be >= 0, got {args.sweeps}")
    cls_id = {c: i for i, c in enumerate(classes)}
    novel_ids = tuple(cls_id[c] for c in novel)
    base_ids = tuple(i for i, c in enumerate(classes) if c not in novel)
    cfg = RelabelConfig(novel_ids, base_ids, args.ema_momentum, args.min_score, args.base_precision,
                        args.calib_match_dist)
    bank_cfg = (BankConfig.reference if args.preset == "reference" else BankConfig.fixed)(
        novel_ids, args.bank_capacity)
    pred_dir, old, out = Path(args.predictions), Path(args.pseudo_labels), Path(args.out)
    for d, flag in ((pred_dir, "--predictions"), (old, "--pseudo-labels")):
        if not d.is_dir() and not (flag == "--predictions" and kind == "nuscenes"):
            raise FileNotFoundError(f"{flag} folder not found: {d}")
    if out.resolve() == old.resolve():
        raise ValueError("--out must differ from --pseudo-labels (the old round is read while writing)")

    # the frames as fnp train reads them (ground truth only: the seeker boxes come from OLD)
    if args.skip_missing and kind != "nuscenes":
        raise ValueError("--skip-missing applies to nuscenes data (its sweep files)")
    frames = args.frames
    if kind == "kitti" and frames is None and args.split is None:
        # the round's frames are those of its input (one fnp seek split), not every
        # labelled frame of the dataset
        frames = seekdir.kitti_frames(old)
    source = parse_data_spec(args.data, split=args.split, frames=frames, novel=novel,
                             sweeps=args.sweeps, scenes=args.scenes, version=args.nusc_version,
                             skip_missing=args.skip_missing)
    results = _nuscenes_predictions(pred_dir) if source.kind == "nuscenes" else None
    state = _read_state(old)
    if state is not None and list(state.get("classes", [])) != list(classes):
        raise ValueError(f"{old / STATE_FILE}: classes {state.get('classes')} differ from --classes "
                         f"{list(classes)}")
    if state is not None:
        for key in ("seeker_labels", "ema", "seeker_in_bank", "round"):
            if key not in state:
                raise ValueError(f"{old / STATE_FILE}: no {key!r} key (not a relabel state fnp wrote?)")
        if not isinstance(state["round"], int) or isinstance(state["round"], bool) or state["round"] < 1:
            raise ValueError(f"{old / STATE_FILE}: 'round' must be an integer >= 1, got {state['round']!r}")
    seeker_dir = old if state is None else Path(str(state["seeker_labels"]))
    if not seeker_dir.is_dir():
        raise FileNotFoundError(f"{old / STATE_FILE}: its seeker pseudo-label folder {seeker_dir} is gone")
    st = SelfTrainState(MemoryBank(bank_cfg))
    if state is not None:
        st.ema = SelfTrainState.ema_from_names(state["ema"], classes)
        st.seeker_in_bank = bool(state["seeker_in_bank"])
        # the previous round always writes its bank: a missing one is a lost file, and
        # starting from an empty bank would silently change what this round pastes
        if not (old / BANK_FILE).is_file():
            raise FileNotFoundError(f"{old / BANK_FILE}: the memory bank of relabel round {state['round']} "
                                    f"is missing (its {STATE_FILE} is there); restore it, or relabel "
                                    "again from that round's input")
        st.bank = MemoryBank.load(old / BANK_FILE)

    rounds: list[RoundFrame] = []
    preds: list[BoxSet] = []
    calibs: list[Any] = []
    unknown: dict[str, int] = {}
    for i in range(len(source)):
        fid = source.frame_id(i)
        lab = source.labels(i)
        # The seeker boxes do not change between rounds (the loop keeps round 0's): read
        # them from the fnp seek output, which a relabel state names.
        if isinstance(source, KittiSource):
            kc = kitti.read_calib(source.split_dir / "calib" / f"{fid}.txt")
            calibs.append(kc)
            ol = seekdir.read_kitti(seeker_dir, fid, kc)
            missing = seeker_dir / f"{fid}.txt"
        else:
            kc = None
            # the 2D scores, as `fnp.frames.NuScenesSource` gives the training loop
            ol = seekdir.read_nuscenes(seeker_dir, fid, scores="2d")
            missing = seeker_dir / f"{fid}.json"
        if ol is None:
            raise FileNotFoundError(f"pseudo-label file not found: {missing} (one per frame)")
        rounds.append(round_frame(fid, lab.gt, ol, classes, novel_ids, base_ids))
        pb, ps, pn, has_3d = _frame_predictions(source, i, pred_dir, results, kc)
        ok = [j for j, n in enumerate(pn) if has_3d[j] and n in cls_id]
        for n in pn:
            if n not in cls_id:
                unknown[n] = unknown.get(n, 0) + 1
        preds.append(BoxSet(pb[ok].reshape(-1, 7), np.array([cls_id[pn[j]] for j in ok], np.int64), classes,
                            ps[ok], np.full(len(ok), Source.DETECTOR, np.int8)))

    # a new bank lifetime (a reset in reference), then the round
    res = st.relabel(preds, rounds, cfg, lambda i: source.frame(i).points, classes)
    out.mkdir(parents=True, exist_ok=True)
    sources: dict[str, list[int]] = {}
    docs: list[dict[str, Any]] = []
    for i, new in enumerate(res.labels):
        fid = rounds[i].frame_id
        if source.kind == "nuscenes":
            doc = _nuscenes_doc(fid, new, source.frame(i).meta, args.sweeps)
            atomic_write_text(out / f"{fid}.json", seekdir.nuscenes_doc_text(doc))
            docs.append(doc)
        else:
            rects = np.zeros((len(new.boxes), 4))
            if len(new.boxes):
                # 2D boxes for the KITTI format: the projected 3D box (zeros if it misses the image)
                r, vis = project_boxes(new.boxes, source.frame(i).meta["calib"])
                rects = np.where(np.asarray(vis)[:, None], np.asarray(r, np.float64), 0.0)
            lines = kitti.format_label_lines(new.names, rects, new.boxes, new.scores, calibs[i], precision=6)
            atomic_write_text(out / f"{fid}.txt", "".join(ln + "\n" for ln in lines))
        sources[fid] = [int(s) for s in new.source]
    notes: list[str] = []
    if isinstance(source, NuScenesSource) and source.missing_sweeps:
        notes.append(f"{len(source.missing_sweeps)} absent sweep files skipped (--skip-missing), e.g. "
                     f"{min(source.missing_sweeps)}")
    if docs:  # the devkit's results format too (fnp eval --nuscenes), as fnp seek writes it
        notes += [n for n in seekdir.write_nuscenes_results(out, docs)[1] if "velocit" not in n]
    st.bank.save(out / BANK_FILE)
    doc = {"format": "fnp-relabel", "classes": list(classes), "novel": list(novel),
           "round": int(state["round"]) + 1 if state is not None else 1,
           "ema": st.ema_by_name(classes), "seeker_in_bank": st.seeker_in_bank,
           "seeker_labels": str(seeker_dir.resolve()),
           "sources": sources, "info": res.info, "unknown_prediction_classes": unknown}
    atomic_write_text(out / STATE_FILE, json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n")
    info = res.info
    print(f"fnp relabel: {len(source)} frames, {info['novel_predictions']} novel predictions, "
          f"{info['novel_kept']} kept (base threshold {info['base_threshold']}), labels: "
          f"{info['n_seeker_labels']} seeker + {info['n_detector_labels']} detector, bank {info['bank']}"
          + (f", ignored prediction classes {unknown}" if unknown else "") + f" -> {out}")
    for n in notes:
        print(f"fnp relabel: note: {n}")
    inert = inert_round(info)
    if inert is not None:
        print(f"fnp relabel: warning: {inert}", file=sys.stderr)
    return 0
