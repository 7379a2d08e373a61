"""The paper's Table 4 and Table 6 protocols for the seeker, on real and synthetic KITTI.

Table 4 ("Bottom-up proposals evaluation on KITTI", GT2D): every label 2D box
of Car / Pedestrian / Cyclist is an input (no 2D detector, so no score
threshold and no 2D NMS: `fnp.seeker.with_gt2d`), the seeker returns one 3D box
per input, and the boxes are ranked by the *oracle's* score (``SeekResult.score``;
for Baseline III the cluster's share of the frustum points). AP3D is KITTI's
(`fnp.eval.kitti_eval`, R40, the label file's difficulty rules, DontCare rows
and the Van / Person_sitting neighbour rule) at 3D IoU 0.5 and 0.25 for
Pedestrian and Cyclist (Car at 0.7 and 0.5 for context). The detection's 2D box
(used only by KITTI's minimum-height rule for detections) is the input box. The
seeker presets are shown beside Baseline III (`fnp.baselines.cluster_seek`,
with its 2D filters off as well) and Baseline IV, FGR (`fnp.baselines.fgr_seek`,
the authors' defaults, 2D filters off; ranked by its segment's share of the frustum
points), the method the paper's Table 4 compares the seeker with.

Table 6 ("Ablation study on the Greedy Box Oracle"): the oracle with the
density criterion only (``iou_weight = 0``), the projected-IoU criterion only
(``density_weight = 0``) and both (the preset), for the `reference` and `fixed`
searches: the same AP3D columns and the GT2D recall of each box's own object
(BEV@0.5, 3D@0.25, 3D@0.5, as ``benches/seek_quality.py``). The IoU gate
(``min_iou``) stays in every row: it is part of the search, not of the score.

Data:

* real: the 16 labelled KITTI frames of ``../shared/data`` (``--data``);
* synthetic: ``--sim-frames`` KITTI-profile frames of `fnp.sim` per seed in
  ``--sim-seeds`` (the labelled objects and their 2D boxes as
  ``benches/sim_vs_real.py`` builds them). The sim has no KITTI occlusion or
  truncation levels: every sim object counts as occlusion 0 / truncation 0, so
  its "Moderate" is every object whose 2D box is taller than 25 px.

    python benches/seek_tables.py [--data ../shared/data] [--sim-frames 150]
        [--sim-seeds 1000 2000] [--methods reference fixed cluster] [--markdown PATH]

``--sim-frames 0`` runs the real frames only (a few seconds).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.data import kitti
from fnp.eval import KittiDet, KittiGT, kitti_eval
from fnp.seeker import SeekerConfig, SeekResult, with_gt2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import seek_quality as q  # noqa: E402

CLASSES = ("Car", "Pedestrian", "Cyclist")
#: (class, 3D IoU) columns of the AP tables: Table 4's Pedestrian / Cyclist at 0.5 and
#: 0.25, and Car at KITTI's 0.7 and 0.5 for context
AP_COLUMNS = (("Pedestrian", 0.5), ("Pedestrian", 0.25), ("Cyclist", 0.5), ("Cyclist", 0.25),
              ("Car", 0.7), ("Car", 0.5))
#: frames are repeated until every difficulty holds this many valid objects (see `evaluate`)
DENSE_MIN_GT = 80
RECALL = (("BEV@0.5", "bev", 0.5), ("3D@0.25", "iou3", 0.25), ("3D@0.5", "iou3", 0.5))

Method = Callable[..., SeekResult]


def write_text(path: Path, text: str) -> None:
    """Atomic write (`fnp.io.atomic_write_text` where this fnp has it)."""
    try:
        from fnp.io import atomic_write_text
    except ImportError:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    else:
        atomic_write_text(path, text)


@dataclass
class Case:
    """One frame: the seek() inputs (GT 2D boxes), each input's own 3D box and class,
    and the frame's full KITTI ground truth for AP."""

    name: str
    kw: dict[str, Any]
    gt: np.ndarray
    classes: list[str]
    kitti_gt: KittiGT


def real_cases(data: Path) -> list[Case]:
    """The labelled KITTI frames of ``data``: every Car / Pedestrian / Cyclist row with a
    3D box is an input; the AP ground truth is the whole label file."""
    out = []
    for d in q.KITTI_DIRS:
        root = data / d / "training"
        if not root.is_dir():
            continue
        for fid in kitti.list_frames(root):
            fr = kitti.load_frame(root, fid)
            lab = fr.labels
            if lab is None:
                continue
            keep = [i for i, n in enumerate(lab.names) if lab.has_3d[i] and n in CLASSES]
            if not keep:
                continue
            boxes = np.nan_to_num(lab.boxes, nan=0.0)
            out.append(Case(
                name=f"{d}/{fid}",
                kw=dict(points=fr.points, boxes2d=lab.boxes2d[keep], calib=fr.calib,
                        labels=[lab.names[i] for i in keep]),
                gt=lab.boxes[keep],
                classes=[lab.names[i] for i in keep],
                kitti_gt=KittiGT(names=lab.names, boxes2d=lab.boxes2d, boxes=boxes,
                                 truncated=lab.truncated, occluded=lab.occluded),
            ))
    return out


def synthetic_cases(frames: int, seed: int) -> list[Case]:
    """``frames`` KITTI-profile sim frames from ``seed`` (sim_vs_real's label protocol)."""
    from sim_vs_real import sim_cases

    cases, _ = sim_cases(frames, seed)
    out = []
    for i, c in enumerate(cases):
        n = len(c["gt"])
        out.append(Case(
            name=f"sim/{seed}/{i}", kw=c["kw"], gt=np.asarray(c["gt"], np.float64),
            classes=list(c["classes"]),
            kitti_gt=KittiGT(names=list(c["classes"]), boxes2d=np.asarray(c["kw"]["boxes2d"]),
                             boxes=np.asarray(c["gt"], np.float64), truncated=np.zeros(n),
                             occluded=np.zeros(n)),
        ))
    return out


def presets() -> dict[str, Method]:
    """Table 4's methods: the two seeker presets and Baselines III and IV, all under GT2D."""
    from fnp.baselines import ClusterConfig, FGRConfig, cluster_seek, fgr_seek

    ccfg = replace(ClusterConfig(), nms_2d=None, min_score=0.0)
    fcfg = FGRConfig(nms_2d=None, min_score=0.0)
    out: dict[str, Method] = {
        "reference": _seeker(SeekerConfig.reference()),
        "fixed, no free space": _seeker(replace(SeekerConfig.fixed(), free_space_weight=0.0)),
        "fixed, no re-centring": _seeker(replace(SeekerConfig.fixed(), recenter=False)),
        "fixed": _seeker(SeekerConfig.fixed()),
        "fixed + refit (Python)": freespace_method(SeekerConfig.fixed()),
        "cluster (Baseline III)": lambda **kw: cluster_seek(config=ccfg, **kw),
        "fgr (Baseline IV)": lambda **kw: fgr_seek(config=fcfg, **kw),
    }
    return out


def _seeker(cfg: SeekerConfig) -> Method:
    g = with_gt2d(cfg)
    return lambda **kw: fnp.seek(config=g, **kw)


def oracle_ablation(base: dict[str, SeekerConfig]) -> dict[str, Method]:
    """Table 6's rows: density only, IoU only, both, for each base configuration."""
    out: dict[str, Method] = {}
    for name, cfg in base.items():
        out[f"{name}: density only"] = _seeker(replace(cfg, iou_weight=0.0))
        out[f"{name}: IoU only"] = _seeker(replace(cfg, density_weight=0.0))
        out[f"{name}: both"] = _seeker(cfg)
    return out


@dataclass
class Scored:
    """A method's answers over a set of cases."""

    ap: dict[tuple[str, float], float]          # (class, 3D IoU) -> AP3D R40 Moderate
    ap_raw: dict[tuple[str, float], float]      # the same from KITTI's sampling as is
    ap_all: dict[tuple[str, float], tuple[float, float, float]]  # -> Easy, Moderate, Hard
    recall: dict[str, dict[str, float]]          # class -> metric -> recall
    n: dict[str, int]
    ms_per_frame: float


def evaluate(fn: Method, cases: Sequence[Case]) -> Scored:
    """Run ``fn`` on every case; KITTI AP3D of the oracle-ranked boxes and GT2D recall."""
    dets, per = [], {c: [] for c in CLASSES}
    t0 = time.perf_counter()
    results = [fn(**c.kw) for c in cases]
    ms = 1e3 * (time.perf_counter() - t0) / max(1, len(cases))
    for c, res in zip(cases, results, strict=True):
        m = q.score_case(res, c.gt)
        for i, cls in enumerate(c.classes):
            per[cls].append((m["bev"][i], m["iou3"][i]))
        v = np.nonzero(res.valid)[0]
        dets.append(KittiDet(names=[res.labels[i] for i in v], boxes2d=res.boxes2d[v],
                             boxes=res.boxes[v].astype(np.float64), scores=res.score[v]))
    gts = [c.kitti_gt for c in cases]
    ap, ap_all, ap_raw = {}, {}, {}
    for cls, thr in AP_COLUMNS:
        ov = {cls: (0.5, thr, thr)}
        r = kitti_eval(gts, dets, classes=(cls,), metrics=("3d",), overlaps=ov)
        ap_raw[(cls, thr)] = r.ap(cls, "3d", "Moderate")
        # KITTI's threshold sampling takes at most one threshold per true positive, so
        # with n < 40 valid objects AP R40 is capped at n / 40 (a perfect detector on the
        # 9 moderate real pedestrians scores 22.5 %). Repeating the frames k times leaves
        # the precision-recall curve as it is and lets the 40 recall points sample it.
        n_min = int(max(1, r.num_valid_gt[0].min()))
        k = max(1, -(-DENSE_MIN_GT // n_min))
        if k > 1:
            r = kitti_eval(gts * k, dets * k, classes=(cls,), metrics=("3d",), overlaps=ov)
        ap_all[(cls, thr)] = tuple(r.ap(cls, "3d", d) for d in ("Easy", "Moderate", "Hard"))
        ap[(cls, thr)] = ap_all[(cls, thr)][1]
    recall, n = {}, {}
    for cls in CLASSES:
        a = np.array(per[cls]).reshape(-1, 2)
        n[cls] = len(a)
        recall[cls] = {name: float((a[:, 0 if key == "bev" else 1] >= t).mean()) if len(a) else float("nan")
                       for name, key, t in RECALL}
    return Scored(ap=ap, ap_raw=ap_raw, ap_all=ap_all, recall=recall, n=n, ms_per_frame=ms)


def ap_table(title: str, scored: dict[str, Scored]) -> str:
    """Table 4 style: AP3D (R40, Moderate, percent) per (class, IoU) column, densely
    sampled, and in brackets KITTI's sampling as is (capped at n / 40 for n < 40 objects)."""
    head = "| method | " + " | ".join(f"{c} AP3D@{t}" for c, t in AP_COLUMNS) + " |"
    lines = [f"**{title}** (AP3D R40 Moderate, %; in brackets: KITTI's sampling as is)", "", head,
             "|---|" + "---:|" * len(AP_COLUMNS)]
    for name, s in scored.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{100 * s.ap[k]:.1f} ({100 * s.ap_raw[k]:.1f})" for k in AP_COLUMNS) + " |")
    return "\n".join(lines)


def ap_emh_table(title: str, scored: dict[str, Scored]) -> str:
    """Table 4's exact layout: Cyclist and Pedestrian AP3D@0.5 Easy / Moderate / Hard."""
    cols = [("Cyclist", 0.5), ("Pedestrian", 0.5)]
    head = "| method | " + " | ".join(f"{c} {d}" for c, _ in cols for d in ("Easy", "Mod.", "Hard")) + " |"
    lines = [f"**{title}** (AP3D@0.5 R40, %)", "", head, "|---|" + "---:|" * 6]
    for name, s in scored.items():
        lines.append(f"| {name} | " + " | ".join(f"{100 * v:.2f}" for k in cols for v in s.ap_all[k]) + " |")
    return "\n".join(lines)


def recall_table(title: str, scored: dict[str, Scored]) -> str:
    """GT2D recall per class, BEV@0.5 / 3D@0.25 / 3D@0.5, and the class mean of 3D@0.5."""
    first = next(iter(scored.values()))
    head = ("| method | " + " | ".join(f"{c} (n={first.n[c]})" for c in CLASSES)
            + " | mean 3D@0.5 | ms/frame |")
    lines = [f"**{title}** (GT2D recall BEV@0.5 / 3D@0.25 / 3D@0.5)", "", head,
             "|---|" + "---|" * len(CLASSES) + "---:|---:|"]
    for name, s in scored.items():
        cells = [" / ".join(f"{s.recall[c][m]:.2f}" for m, _, _ in RECALL) for c in CLASSES]
        mean = np.nanmean([s.recall[c]["3D@0.5"] for c in CLASSES])
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {mean:.3f} | {s.ms_per_frame:.1f} |")
    return "\n".join(lines)


def freespace_method(base: SeekerConfig, fcfg: Any = None) -> Method:
    """``base`` followed by the free-space re-check (`reference.freespace.refit`)."""
    from reference.freespace import refit

    g = with_gt2d(base)

    def run(**kw: Any) -> SeekResult:
        res = fnp.seek(config=g, **kw)
        return refit(res, kw["points"], kw["calib"], g, fcfg)
    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=q.DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--sim-frames", type=int, default=150, help="sim frames per seed (0: real only)")
    ap.add_argument("--sim-seeds", type=int, nargs="*", default=[1000, 2000], help="first sim seeds")
    ap.add_argument("--methods", nargs="*", help="subset of Table 4's methods (default: all)")
    ap.add_argument("--markdown", type=Path, help="also write the tables to this file")
    args = ap.parse_args(argv)
    sets: list[tuple[str, list[Case]]] = []
    if args.data.is_dir():
        sets.append(("real KITTI (../shared/data)", real_cases(args.data)))
    else:
        print(f"no data at {args.data}: synthetic frames only", file=sys.stderr)
    if args.sim_frames > 0:
        for s in args.sim_seeds:
            sets.append((f"sim KITTI, {args.sim_frames} frames from seed {s}",
                         synthetic_cases(args.sim_frames, s)))
    if not sets:
        print("nothing to measure", file=sys.stderr)
        return 2
    t4 = presets()
    if args.methods:
        t4 = {k: v for k, v in t4.items() if any(k.startswith(m) for m in args.methods)}
    t6 = oracle_ablation({"reference": SeekerConfig.reference(),
                          "fixed, no free space": replace(SeekerConfig.fixed(), free_space_weight=0.0),
                          "fixed": SeekerConfig.fixed()})
    blocks = []
    for title, cases in sets:
        s4 = {k: evaluate(fn, cases) for k, fn in t4.items()}
        s6 = {k: evaluate(fn, cases) for k, fn in t6.items()}
        blocks += [f"### {title}", "", "Table 4 protocol:", "", ap_emh_table("Table 4 layout", s4), "",
                   ap_table("AP3D, IoU 0.5 and 0.25", s4), "", recall_table("GT2D recall", s4), "",
                   "Table 6 protocol (oracle ablation):", "", ap_table("oracle ablation, AP3D", s6), "",
                   recall_table("oracle ablation, GT2D recall", s6), ""]
        print("\n".join(blocks[-16:]), flush=True)
    if args.markdown:
        write_text(args.markdown, "\n".join(blocks) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
