"""``fnp demo``: the seeker on a synthetic urban benchmark, no data needed.

``fnp demo [--frames N] [--split setting1|setting2|setting3] [--profile nuscenes|kitti]
[--out DIR] [--seed S] [--pictures K]``

1. Generates N synthetic frames with `fnp.sim` (seeds S, S+1, ...; the
   nuScenes profile is a 6-camera rig and a 32-beam LiDAR, the KITTI profile one
   front camera and a 64-beam LiDAR).
2. Keeps the simulated open-vocabulary 2D detections whose label is a *novel*
   class of the split (`fnp.eval.SPLITS`; the seeker's job is to label the
   classes that no 3D detector was trained on), false positives and confusions
   included, and lifts them to 3D with three methods: the repaired seeker
   (``fixed``), the authors' seeker (``reference``), and the frustum DBSCAN
   baseline (``cluster``, `fnp.baselines.cluster_seek`; skipped with a note when
   scikit-learn is not installed). Each uses its preset's 2D filters (score >=
   0.45, 2D NMS 0.4).
3. Scores them against the novel-class GT of the objects in the cameras' view
   (`fnp.sim.fov_mask`) with at least one LiDAR point:

   * recall: class-agnostic, a GT is found when any box has 3D IoU > 0.25 /
     > 0.5 with it (`fnp.eval.class_agnostic_recall`), and by range from the
     sensor, 0-20 / 20-40 / 40+ m, at IoU > 0.25 (`fnp.eval.recall_by_range`);
   * nuScenes-style AP by centre distance (0.5 / 1 / 2 / 4 m,
     `fnp.eval.nuscenes_eval` on the novel classes, with its class ranges),
     per class, and AP_N, their mean. A found box's score is its ranking
     score ``2D score x quality`` (`fnp.SeekResult.ranking`; the baseline's
     quality is its projected IoU): the 2D score says "is it that class", the
     quality "is the 3D box right".

4. Prints the table and writes pictures under ``--out`` (default: a new temporary
   folder, whose path it prints; it never writes into the current folder unasked):
   ``bev_<seed>.png`` (bird's-eye view: points by height, GT green, found boxes
   per method, range rings) and ``cam_<seed>.png`` (the camera of that frame
   with the most novel detections: projected points by depth, GT and found 3D
   wireframes, the 2D detections) for the first ``--pictures`` frames, and
   ``results.md`` (the table).

Takes about 5 s for the default 30 frames on two cores (the simulator is
the slow part, the seeker a few ms per frame).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.io import atomic_write_text
from fnp.progress import progress

__all__ = ["DemoResult", "run_demo"]

RANGE_EDGES = (0.0, 20.0, 40.0, math.inf)


@dataclass
class _Acc:
    gts: list[dict[str, Any]] = field(default_factory=list)
    dets: dict[str, list[Any]] = field(default_factory=dict)  # DetBoxes per frame
    n_found: dict[str, int] = field(default_factory=dict)
    n_class: dict[str, dict[str, int]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass
class DemoResult:
    """What `run_demo` measured (fractions in [0, 1]).

    rows: method -> {"found", "R@0.25", "R@0.5", "R 0-20m", "R 20-40m", "R 40m+",
    "AP_N", "<class> AP" ...}; table: the printed text; pictures: files written.
    """

    rows: dict[str, dict[str, float]]
    table: str
    pictures: list[Path]
    novel: tuple[str, ...]
    num_gt: int
    num_2d: int
    seconds: float


def _methods(notes: list[str]) -> dict[str, Any]:
    from fnp.seeker import SeekerConfig, seek

    out: dict[str, Any] = {
        "fixed": lambda **kw: seek(config=SeekerConfig.fixed(), **kw),
        "reference": lambda **kw: seek(config=SeekerConfig.reference(), **kw),
    }
    try:
        import sklearn  # noqa: F401
    except ImportError:
        from fnp.deps import MissingDependency

        notes.append(f"{MissingDependency('sklearn', 'baselines', 'the clustering baseline')}: skipped")
    else:
        from fnp.baselines import cluster_seek

        out["cluster"] = lambda **kw: cluster_seek(**kw)
    return out


def _pct(x: float) -> str:
    return "   -" if not np.isfinite(x) else f"{100 * x:5.1f}"


def _format(rows: dict[str, dict[str, float]], novel: tuple[str, ...], header: str,
            num_gt: dict[str, int]) -> str:
    main = ["found", "R@0.25", "R@0.5", "R 0-20m", "R 20-40m", "R 40m+", "AP_N"]
    lines = [header, ""]
    lines.append(f"{'method':<10}" + "".join(f"{c:>10}" for c in main))
    for m, r in rows.items():
        cells = [f"{int(r['found']):>10d}"] + [f"{_pct(r[c]):>10}" for c in main[1:]]
        lines.append(f"{m:<10}" + "".join(cells))
    lines.append("")
    lines.append("nuScenes AP (centre distance 0.5/1/2/4 m, mean), % per novel class:")
    w = max(12, max(len(c) for c in novel) + 2)
    lines.append(f"{'method':<10}" + "".join(f"{c:>{w}}" for c in novel))
    for m, r in rows.items():
        lines.append(f"{m:<10}" + "".join(f"{_pct(r[c + ' AP']):>{w}}" for c in novel))
    lines.append("")
    lines.append("boxes found / novel GT objects, per class (what each AP above rests on):")
    lines.append(f"{'method':<10}" + "".join(f"{c:>{w}}" for c in novel))
    for m, r in rows.items():
        cells = [f"{int(r[c + ' found'])}/{num_gt[c]}" for c in novel]
        lines.append(f"{m:<10}" + "".join(f"{x:>{w}}" for x in cells))
    lines.append("")
    lines.append("found: valid 3D boxes; R@t: class-agnostic recall of the novel GT, 3D IoU > t; "
                 "R a-b m: at IoU > 0.25 by range;")
    lines.append("AP_N: mean AP over the novel classes; box score = 2D score x quality (in [0, 1]). "
                 "Recall and AP in %.")
    lines.append("AP matches by centre distance only (no size, no heading), and a class with a few "
                 "boxes moves by tens of points")
    lines.append("with one box placed a few metres off: AP_N can put reference above fixed on "
                 "few frames; R@0.5 (3D IoU) judges the boxes.")
    return "\n".join(lines)


def run_demo(frames: int = 30, split: str = "setting1", profile: str = "nuscenes",
             out: Path | None = None, seed: int = 0, pictures: int = 3,
             quiet: bool = False) -> DemoResult:
    """The whole demo (see the module docstring); ``out=None`` writes nothing."""
    from fnp.eval import SPLITS, DetBoxes, class_agnostic_recall, nuscenes_eval, recall_by_range
    from fnp.sim import fov_mask, make_frame

    if split not in SPLITS:
        raise ValueError(f"split: expected one of {sorted(SPLITS)}, got {split!r}")
    if profile not in ("nuscenes", "kitti"):
        raise ValueError(f"profile: expected 'nuscenes' or 'kitti', got {profile!r}")
    if frames < 1:
        raise ValueError(f"frames: expected at least 1, got {frames}")
    novel = tuple(SPLITS[split][1])
    t_start = time.perf_counter()
    notes: list[str] = []
    methods = _methods(notes)
    for n in notes:
        print(f"fnp demo: {n}", file=sys.stderr)
    acc = _Acc(dets={m: [] for m in methods}, n_found={m: 0 for m in methods},
               n_class={m: {} for m in methods},
               seconds={m: 0.0 for m in methods} | {"sim": 0.0, "pictures": 0.0})
    pics: list[Path] = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    num_2d = 0
    seeds = list(range(seed, seed + frames))
    it = progress(seeds, "fnp demo") if not quiet else iter(seeds)
    for s in it:
        t0 = time.perf_counter()
        fr = make_frame(s, profile)  # type: ignore[arg-type]
        acc.seconds["sim"] += time.perf_counter() - t0
        d = fr.detections
        keep = np.array([lab in novel for lab in d.labels], bool).reshape(-1)
        idx = np.nonzero(keep)[0]
        num_2d += len(idx)
        kw = dict(points=fr.points, boxes2d=d.boxes2d[idx], calib=fr.cameras,
                  labels=[d.labels[i] for i in idx], scores=d.scores[idx], cameras=d.cameras[idx])
        gmask = fov_mask(fr) & np.isin(fr.names, novel)
        acc.gts.append(dict(names=np.asarray(fr.names)[gmask], boxes=fr.boxes[gmask],
                            num_pts=fr.num_points[gmask]))
        found: dict[str, NDArray[np.float32]] = {}
        for m, fn in methods.items():
            t0 = time.perf_counter()
            res = fn(**kw)
            acc.seconds[m] += time.perf_counter() - t0
            bs = res.boxset(scores="ranking")
            acc.n_found[m] += len(bs)
            for n in bs.names:
                acc.n_class[m][n] = acc.n_class[m].get(n, 0) + 1
            found[m] = bs.boxes.astype(np.float32)  # the seeker's float32 values, exactly
            acc.dets[m].append(DetBoxes.from_boxset(bs))
        if out is not None and len(pics) < 2 * pictures:
            t0 = time.perf_counter()
            pics += _pictures(fr, found, novel, idx, out, split)
            acc.seconds["pictures"] += time.perf_counter() - t0

    rows: dict[str, dict[str, float]] = {}
    num_gt = 0
    for m in methods:
        rec = class_agnostic_recall(acc.gts, acc.dets[m], novel, (0.25, 0.5))
        rr = recall_by_range(acc.gts, acc.dets[m], novel, 0.25, edges=RANGE_EDGES)
        ne = nuscenes_eval(acc.gts, acc.dets[m], classes=novel)
        num_gt = rec.num_gt
        row = {"found": float(acc.n_found[m]), "R@0.25": float(rec.recall[0]),
               "R@0.5": float(rec.recall[1]), "R 0-20m": float(rr.recall[0]),
               "R 20-40m": float(rr.recall[1]), "R 40m+": float(rr.recall[2]),
               "AP_N": float(ne.mean_ap)}
        row |= {f"{c} AP": float(a) for c, a in zip(ne.classes, ne.class_ap, strict=True)}
        row |= {f"{c} found": float(acc.n_class[m].get(c, 0)) for c in novel}
        rows[m] = row
    elapsed = time.perf_counter() - t_start
    timing = ", ".join(f"{k} {v:.1f} s" for k, v in acc.seconds.items())
    header = (f"fnp demo: {frames} synthetic {profile} frames (seeds {seed}..{seed + frames - 1}), "
              f"split {split}, novel classes: {', '.join(novel)}\n"
              f"{num_2d} novel-class 2D detections in, {num_gt} novel GT objects "
              f"(in view, >= 1 LiDAR point); {elapsed:.1f} s ({timing})")
    # the objects the recall counts: in view, at least one LiDAR point
    per_class = {c: sum(int(np.sum((np.asarray(g["names"]) == c) & (np.asarray(g["num_pts"]) >= 1)))
                        for g in acc.gts) for c in novel}
    table = _format(rows, novel, header, per_class)
    if out is not None:
        atomic_write_text(out / "results.md", "```\n" + table + "\n```\n" + "".join(
            f"\n![{p.stem}]({p.name})\n" for p in pics))
    return DemoResult(rows=rows, table=table, pictures=pics, novel=novel, num_gt=num_gt,
                      num_2d=num_2d, seconds=elapsed)


def _pictures(fr: Any, found: dict[str, NDArray[np.float32]], novel: tuple[str, ...],
              idx: NDArray[np.int64], out: Path, split: str) -> list[Path]:
    try:
        from fnp import viz
        bev_range = ((-55.0, 55.0), (-55.0, 55.0)) if fr.profile == "nuscenes" else (
            (-10.0, 70.0), (-40.0, 40.0))
        title = f"seed {fr.seed}, {fr.profile}, {split}: novel {', '.join(novel)}"
        bev = viz.bev_image(fr.points, fr.boxes, fr.names, found, highlight=novel,
                            x_range=bev_range[0], y_range=bev_range[1],
                            px_per_m=9.0 if fr.profile == "nuscenes" else 11.0, title=title)
    except ImportError as e:
        print(f"fnp demo: no pictures: {e}", file=sys.stderr)
        return []
    p_bev = out / f"bev_{fr.seed:04d}.png"
    bev.save(p_bev)
    d = fr.detections
    cams = d.cameras[idx]
    ci = int(np.bincount(cams, minlength=len(fr.cameras)).argmax()) if len(cams) else 0
    cal = fr.cameras[ci]
    sel = idx[cams == ci]
    # found boxes of this camera's detections only (other cameras' boxes would clutter it)
    cam_found = {}
    for m, boxes in found.items():
        cam_found[m] = boxes
    cam = viz.camera_image(cal, fr.points, fr.boxes, fr.names, cam_found, d.boxes2d[sel],
                           [d.labels[i] for i in sel], d.scores[sel], highlight=novel,
                           title=f"seed {fr.seed}, {cal.name or 'camera'}: novel 2D detections "
                                 "(white), 3D boxes")
    p_cam = out / f"cam_{fr.seed:04d}.png"
    cam.save(p_cam)
    return [p_bev, p_cam]
