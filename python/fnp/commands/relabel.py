"""``fnp relabel``: one self-training round through files, for an external detector.

    fnp relabel --data kitti:DIR --predictions PRED --pseudo-labels OLD --out NEW
                [--novel CLASS ...] [--classes CLASS ...] [--split NAME | --frames ID ...]
                [--preset fixed|reference] [--base-precision P|none] [--min-score S]
                [--ema-momentum M] [--bank-capacity N]

For detectors trained in OpenPCDet or mmdetection3d: after a training round,
write the detector's predictions on the training frames as KITTI result files
(``PRED/<id>.txt``, 16 columns with the score) and run this command. It does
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
``NEW`` gets one KITTI result file per frame with the merged labels (score =
2D score for seeker boxes, detector score otherwise; train the next round on
them), ``NEW/bank.npz`` (the memory bank, `fnp.MemoryBank.load`: the file the
mmdetection3d transform and the OpenPCDet augmentor entry of `fnp.integrations` read,
docs/frameworks.md) and
``NEW/relabel_state.json`` (EMA thresholds, which rows are seeker boxes, the
round's statistics). Prediction rows of classes the detector config does not
know are counted and reported, not used. No torch needed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fnp.data import kitti, seekdir
from fnp.frames import KittiSource
from fnp.geometry import project_boxes
from fnp.io import atomic_write_text, load_json_file
from fnp.memory import BankConfig, MemoryBank
from fnp.selftrain import Predictions, RelabelConfig, RoundFrame, SelfTrainState, round_frame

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
    p.add_argument("--data", required=True, metavar="kitti:DIR", help="the training frames (KITTI)")
    p.add_argument("--predictions", required=True, metavar="PRED",
                   help="the detector's KITTI result files <id>.txt (16 columns)")
    p.add_argument("--pseudo-labels", required=True, metavar="OLD",
                   help="fnp seek output, or a previous fnp relabel --out")
    p.add_argument("--out", required=True, metavar="NEW", help="output folder (created)")
    p.add_argument("--classes", nargs="+", default=["Car", "Pedestrian", "Cyclist"], metavar="CLASS",
                   help="the detector's classes (default: Car Pedestrian Cyclist)")
    p.add_argument("--novel", nargs="+", default=["Pedestrian", "Cyclist"], metavar="CLASS",
                   help="novel classes (default: Pedestrian Cyclist)")
    p.add_argument("--split", help="KITTI ImageSets split (default: every labelled frame)")
    p.add_argument("--frames", nargs="+", metavar="ID", help="KITTI frame ids")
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


def run(args: argparse.Namespace) -> int:
    kind, _, root = args.data.partition(":")
    if kind != "kitti" or not root:
        raise ValueError(f"--data: fnp relabel reads kitti:DIR, got {args.data!r}")
    classes: Sequence[str] = tuple(args.classes)
    if len(set(classes)) != len(classes):
        raise ValueError(f"--classes must be unique, got {list(classes)}")
    bad = [c for c in args.novel if c not in classes]
    if bad:
        raise ValueError(f"--novel {bad} not in --classes {list(classes)}")
    if not math.isfinite(args.min_score):
        raise ValueError(f"--min-score must be finite, got {args.min_score}")
    cls_id = {c: i for i, c in enumerate(classes)}
    novel_ids = tuple(cls_id[c] for c in args.novel)
    base_ids = tuple(i for i, c in enumerate(classes) if c not in args.novel)
    cfg = RelabelConfig(novel_ids, base_ids, args.ema_momentum, args.min_score, args.base_precision,
                        args.calib_match_dist)
    bank_cfg = (BankConfig.reference if args.preset == "reference" else BankConfig.fixed)(
        novel_ids, args.bank_capacity)
    pred_dir, old, out = Path(args.predictions), Path(args.pseudo_labels), Path(args.out)
    for d, flag in ((pred_dir, "--predictions"), (old, "--pseudo-labels")):
        if not d.is_dir():
            raise FileNotFoundError(f"{flag} folder not found: {d}")
    if out.resolve() == old.resolve():
        raise ValueError("--out must differ from --pseudo-labels (the old round is read while writing)")

    source = KittiSource(root, split=args.split, frames=args.frames, novel=args.novel, pseudo="none")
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
    preds: list[Predictions] = []
    calibs: list[Any] = []
    unknown: dict[str, int] = {}
    for i in range(len(source)):
        fid = source.frame_id(i)
        lab = source.labels(i)
        kc = kitti.read_calib(source.split_dir / "calib" / f"{fid}.txt")
        calibs.append(kc)
        # The seeker boxes do not change between rounds (the loop keeps round 0's): read
        # them from the fnp seek output, which a relabel state names.
        ol = seekdir.read_kitti(seeker_dir, fid, kc)
        if ol is None:
            missing = seeker_dir / f"{fid}.txt"
            raise FileNotFoundError(f"pseudo-label file not found: {missing} (one per frame)")
        rounds.append(round_frame(fid, lab.gt_boxes, lab.gt_names, ol.boxes, ol.names, ol.scores, classes,
                                  novel_ids, base_ids))
        pp = pred_dir / f"{fid}.txt"
        if not pp.is_file():
            raise FileNotFoundError(f"prediction file not found: {pp} (one per training frame)")
        pl = kitti.read_labels(pp, kc)
        if pl.scores is None:
            raise ValueError(f"{pp}: prediction files need the 16th score column")
        ok = [j for j in range(len(pl)) if pl.has_3d[j] and pl.names[j] in cls_id]
        for j in range(len(pl)):
            if pl.names[j] not in cls_id:
                unknown[pl.names[j]] = unknown.get(pl.names[j], 0) + 1
        preds.append(Predictions(pl.boxes[ok].reshape(-1, 7), pl.scores[ok].astype(np.float64),
                                 np.array([cls_id[pl.names[j]] for j in ok], np.int64)))

    # a new bank lifetime (a reset in reference), then the round
    res = st.relabel(preds, rounds, cfg, lambda i: source.frame(i).points, classes)
    out.mkdir(parents=True, exist_ok=True)
    sources: dict[str, list[int]] = {}
    for i, new in enumerate(res.labels):
        fid = rounds[i].frame_id
        rects = np.zeros((len(new.boxes), 4))
        if len(new.boxes):
            # 2D boxes for the KITTI format: the projected 3D box (zeros if it misses the image)
            r, vis = project_boxes(new.boxes, source.frame(i).meta["calib"])
            rects = np.where(np.asarray(vis)[:, None], np.asarray(r, np.float64), 0.0)
        lines = kitti.format_label_lines([classes[int(c)] for c in new.labels], rects, new.boxes,
                                         new.scores, calibs[i], precision=6)
        atomic_write_text(out / f"{fid}.txt", "".join(ln + "\n" for ln in lines))
        sources[fid] = [int(s) for s in new.sources]
    st.bank.save(out / BANK_FILE)
    doc = {"format": "fnp-relabel", "classes": list(classes), "novel": list(args.novel),
           "round": int(state["round"]) + 1 if state is not None else 1,
           "ema": st.ema_by_name(classes), "seeker_in_bank": st.seeker_in_bank,
           "seeker_labels": str(seeker_dir.resolve()),
           "sources": sources, "info": res.info, "unknown_prediction_classes": unknown}
    atomic_write_text(out / STATE_FILE, json.dumps(doc, indent=1) + "\n")
    info = res.info
    print(f"fnp relabel: {len(source)} frames, {info['novel_predictions']} novel predictions, "
          f"{info['novel_kept']} kept (base threshold {info['base_threshold']}), labels: "
          f"{info['n_seeker_labels']} seeker + {info['n_detector_labels']} detector, bank {info['bank']}"
          + (f", ignored prediction classes {unknown}" if unknown else "") + f" -> {out}")
    return 0
