"""Is the synthetic benchmark as hard as real data? Seeker recall, sim vs real KITTI.

GT2D protocol on both sides (no 2D detector: every labelled object's 2D box is an
input, no score threshold, no 2D NMS, `fnp.seeker.with_gt2d`), and each found
box is compared with *its own* object (as ``benches/seek_quality.py``): recall
at BEV IoU 0.5 and 3D IoU 0.25 / 0.5, per class Car / Pedestrian / Cyclist, for
the `reference` and `fixed` seekers.

* real: the labelled KITTI frames of ``../shared/data`` (``seek_quality.kitti_cases``:
  every ``label_2`` row with a 3D box and an anchor), Car / Pedestrian / Cyclist
  rows only. The label 2D boxes are the inputs.
* synthetic: ``--frames`` KITTI-profile frames of `fnp.sim` (seeds ``--seed``,
  ``--seed + 1``, ...). The labelled objects are the ones a KITTI annotator
  would have labelled:

  - class: `fnp.sim.KITTI_NAMES` maps to Car / Pedestrian / Cyclist; KITTI's
    Cyclist is a person riding, so only ridden bicycles are Cyclists (the real
    cyclists here are 1.74 +- 0.08 m tall: none is a parked bike); parked
    bicycles, trucks and the rest are left out, as KITTI's Van / Truck / Misc
    rows are not in these three classes;
  - in the camera's field of view (`fnp.sim.fov_mask`: the box centre projects
    into image_2, depth > 0.5 m);
  - at least ``--min-points`` (5) LiDAR points on the object (KITTI objects
    were annotated in the point cloud; objects without points are not labelled);
  - not heavily occluded: visible fraction (camera ray casting, the simulated
    detector's ``_visibility``) above ``--min-visible`` (0.2; KITTI's
    "occluded = 2, largely occluded" objects stay, nearly hidden ones go);
  - small *and* occluded objects are not labelled (KITTI leaves them out or
    marks them DontCare): an object less than ``--full-visible`` (0.7)
    visible needs ``--min-visible-px`` (300) visible image pixels (visible
    fraction x clipped projected box area). Measured on ../shared/data: the
    share of a label box's above-ground returns that hit something > 2.5 m in
    front of the car is > 0.5 for 6 / 31 / 30 / 10 % of the real cars at
    0-20 / 20-30 / 30-45 / 45+ m (7 of the 10 real cars beyond 45 m are
    "fully visible"); the sim without this rule gave 9 / 26 / 40-47 / 47-54 %
    (seeds 1000 / 2000; far cars half hidden behind the cars in front), with
    it 9 / 26 / 36-42 / 18-20 %.

  The input 2D box follows what the real label boxes are (``--label-box kitti``,
  measured on the real frames of ../shared/data against the projection of
  their own 3D box): Car and Cyclist label boxes *are* the 3D box's projection
  clipped to the image (median IoU 0.99, every cyclist in 0.98-1.00), so the
  sim uses the clipped projection; Pedestrian label boxes are as tall as the
  projection but narrower (width ratio 0.68, IoU ~0.65: drawn around the
  person, not the 3D box), so the sim uses the object's *silhouette* box (its
  own image extent, occluders ignored, from a 16 x 16 camera-ray bundle
  through the projected box, `fnp.sim.detector.visibility`; width ratio 0.75)
  redrawn as an annotator would (`annotator_boxes`): width x 0.9 x lognormal
  (0.18) (real ratio 0.68, log sd 0.23), centre shifted by N(0, 0.12) x the
  projected width (real rms offset 0.12; ``--ped-width-scale``,
  ``--ped-width-sigma``, ``--ped-shift-sigma``; the real seeker's lateral error
  follows that offset). ``--label-box silhouette`` / ``projection`` use one
  rule for every class (no redrawing).

    python benches/sim_vs_real.py [--data ../shared/data] [--frames 150] [--seed 1000]

Prints the real and synthetic tables and their difference (sim - real); the
goal is |difference| <= ~0.1 per class and metric. The real set is small
(51 cars, 17 pedestrians, 8 cyclists), so one object moves the cyclist
recall by 0.12; the script prints the real numbers' binomial 95 % (Wilson)
intervals: a sim value inside them is as close as the real sample can tell.
150 sim frames give ~800 cars, ~330 pedestrians and ~80 cyclists (40 frames
gave ~40 cyclists, whose recall moved by up to 0.15 between seeds).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, with_gt2d
from fnp.sim import KITTI_NAMES, fov_mask, make_frame
from fnp.sim.detector import visibility

sys.path.insert(0, str(Path(__file__).resolve().parent))
from seek_quality import DEFAULT_DATA, kitti_cases  # noqa: E402

CLASSES = ("Car", "Pedestrian", "Cyclist")
METRICS = ("BEV@0.5", "3D@0.25", "3D@0.5")
PRESETS = {"reference": SeekerConfig.reference, "fixed": SeekerConfig.fixed}


def own_ious(boxes: np.ndarray, valid: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K,) BEV and 3D IoU of each found box with its own GT (0 where not valid)."""
    k = len(gt)
    bev, iou3 = np.zeros(k), np.zeros(k)
    for i in np.nonzero(valid)[0]:
        b, g = boxes[i : i + 1].astype(np.float32), gt[i : i + 1].astype(np.float32)
        bev[i] = fnp.iou_bev(b, g)[0, 0]
        iou3[i] = fnp.iou_3d(b, g)[0, 0]
    return bev, iou3


def real_cases(data: Path) -> list[dict[str, Any]]:
    """seek_quality's KITTI cases restricted to Car / Pedestrian / Cyclist."""
    out = []
    for c in kitti_cases(data):
        keep = [i for i, n in enumerate(c["classes"]) if n in CLASSES]
        if not keep:
            continue
        kw = dict(c["kw"])
        kw["boxes2d"] = np.asarray(kw["boxes2d"])[keep]
        kw["labels"] = [kw["labels"][i] for i in keep]
        out.append(dict(kw=kw, gt=np.asarray(c["gt"])[keep], classes=[c["classes"][i] for i in keep]))
    return out


def sim_cases(n: int, seed: int, min_points: int = 5, min_visible: float = 0.2,
              label_box: str = "kitti", min_visible_px: float = 300.0,
              full_visible: float = 0.7, ped_width_scale: float = 0.9,
              ped_width_sigma: float = 0.18, ped_shift_sigma: float = 0.12,
              ) -> tuple[list[dict[str, Any]], dict[str, int]]:
    """``n`` KITTI-profile frames as cases (see the module docstring for the filter),
    and the count of objects each filter step dropped."""
    cases = []
    dropped = {"class": 0, "fov": 0, "points": 0, "occluded": 0, "small+occluded": 0, "2d box": 0}
    for s in range(seed, seed + n):
        fr = make_frame(s, "kitti")
        cal = fr.cameras[0]
        names = np.array([KITTI_NAMES[x] for x in fr.names], dtype=object)
        # KITTI's Cyclist is a person riding a bicycle: parked bicycles are not labelled
        names[(np.asarray(fr.names) == "bicycle") & ~fr.scene.riders] = "DontCare"
        is_cls = np.isin(names, CLASSES)
        fov = fov_mask(fr)
        pts = fr.num_points >= min_points
        rects, ok = fnp.project_boxes(fr.boxes, cal, mode="clip")
        ok &= ((rects[:, 2] - rects[:, 0]) >= 1) & ((rects[:, 3] - rects[:, 1]) >= 1)
        cand = np.nonzero(is_cls & fov & pts & ok)[0]
        vis = np.zeros(len(fr.boxes))
        box2d = rects.astype(np.float64)
        area = (box2d[:, 2] - box2d[:, 0]) * (box2d[:, 3] - box2d[:, 1])
        if len(cand):
            vis[cand], _, sil = visibility(fr.scene, cal, cand, box2d[cand], 16)
            use = np.ones(len(cand), bool) if label_box == "silhouette" else (
                np.zeros(len(cand), bool) if label_box == "projection"
                else names[cand] == "Pedestrian")
            box2d[cand[use]] = sil[use]
            ped = cand[names[cand] == "Pedestrian"] if label_box == "kitti" else cand[:0]
            if len(ped):
                box2d[ped] = annotator_boxes(box2d[ped], rects[ped], cal.width,
                                             np.random.default_rng([s, 2]), ped_width_scale,
                                             ped_width_sigma, ped_shift_sigma)
        seen = is_cls & fov & pts & ok & (vis > min_visible)
        small = (vis < full_visible) & (vis * area < min_visible_px)
        keep = seen & ~small
        dropped["class"] += int((~is_cls).sum())
        dropped["fov"] += int((is_cls & ~fov).sum())
        dropped["points"] += int((is_cls & fov & ~pts).sum())
        dropped["2d box"] += int((is_cls & fov & pts & ~ok).sum())
        dropped["occluded"] += int((is_cls & fov & pts & ok & (vis <= min_visible)).sum())
        dropped["small+occluded"] += int((seen & small).sum())
        idx = np.nonzero(keep)[0]
        if not len(idx):
            continue
        cases.append(dict(
            kw=dict(points=fr.points, boxes2d=box2d[idx], calib=cal, labels=list(names[idx])),
            gt=fr.boxes[idx], classes=list(names[idx]),
            dist=np.hypot(fr.boxes[idx, 0], fr.boxes[idx, 1]), npts=fr.num_points[idx],
        ))
    return cases, dropped


def annotator_boxes(sil: np.ndarray, proj: np.ndarray, width: float, rng: np.random.Generator,
                    scale: float, sigma: float, shift: float) -> np.ndarray:
    """KITTI-annotator pedestrian 2D boxes from silhouette boxes ``sil`` (B, 4).

    A KITTI pedestrian's 2D box was drawn in the image, around the body, apart
    from its 3D box (drawn in the point cloud around the stride and arms).
    Measured on the 17 real pedestrians of ../shared/data against their own 3D
    box's projection ``proj`` (width ``wp``): the label box is as tall, its
    width is 0.68 wp (geometric mean; log sd 0.23; the sim's silhouette 0.75,
    log sd ~0.14) and its centre is off the projection's by 0.12 wp (rms;
    median |offset| 0.09 wp; the silhouette's 0.01 wp). The seeker's lateral
    error follows that offset (real median 0.13 m, silhouette boxes 0.03 m).
    So: width x ``scale`` x lognormal(``sigma``), at most ``wp``; centre
    shifted by N(0, ``shift``) x ``wp``; clipped to the image.
    """
    out = sil.astype(np.float64).copy()
    if not len(out):
        return out
    wp = proj[:, 2] - proj[:, 0]
    w = np.minimum((out[:, 2] - out[:, 0]) * scale * np.exp(sigma * rng.standard_normal(len(out))), wp)
    c = 0.5 * (out[:, 0] + out[:, 2]) + shift * wp * rng.standard_normal(len(out))
    out[:, 0] = np.clip(c - w / 2, 0.0, width - 1.0)
    out[:, 2] = np.clip(c + w / 2, out[:, 0] + 1.0, width)
    return out


def recall_table(cases: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float]]:
    """(preset, class) -> {n, metric: recall}."""
    out: dict[tuple[str, str], dict[str, float]] = {}
    for pname, make in PRESETS.items():
        cfg = with_gt2d(make())
        per: dict[str, list[tuple[float, float]]] = {c: [] for c in CLASSES}
        for c in cases:
            res = fnp.seek(config=cfg, **c["kw"])
            bev, iou3 = own_ious(res.boxes, res.valid, c["gt"])
            for i, cls in enumerate(c["classes"]):
                per[cls].append((bev[i], iou3[i]))
        for cls in CLASSES:
            a = np.array(per[cls]).reshape(-1, 2)
            n = len(a)
            out[(pname, cls)] = {
                "n": float(n),
                "BEV@0.5": float((a[:, 0] >= 0.5).mean()) if n else float("nan"),
                "3D@0.25": float((a[:, 1] >= 0.25).mean()) if n else float("nan"),
                "3D@0.5": float((a[:, 1] >= 0.5).mean()) if n else float("nan"),
            }
    return out


def wilson(p: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """Binomial 95 % (Wilson score) interval of a recall ``p`` measured on ``n`` objects."""
    if not n or not np.isfinite(p):
        return float("nan"), float("nan")
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, c - h), min(1.0, c + h)


def format_intervals(real: dict[tuple[str, str], dict[str, float]],
                     sim: dict[tuple[str, str], dict[str, float]]) -> str:
    """Per cell: the real recall's 95 % interval, and whether the sim value is inside."""
    lines = ["| preset | class | n real | " + " | ".join(f"{m} real 95 % | sim inside" for m in METRICS)
             + " |", "|" + "---|" * (3 + 2 * len(METRICS))]
    for key in real:
        r, s = real[key], sim[key]
        cells = []
        for m in METRICS:
            lo, hi = wilson(r[m], r["n"])
            cells.append(f"{lo:.2f}-{hi:.2f} | {'yes' if lo <= s[m] <= hi else 'no'}")
        lines.append(f"| {key[0]} | {key[1]} | {int(r['n'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_tables(real: dict[tuple[str, str], dict[str, float]],
                  sim: dict[tuple[str, str], dict[str, float]]) -> str:
    head = ("| preset | class | n real | n sim | " + " | ".join(
        f"{m} real | {m} sim | diff" for m in METRICS) + " |")
    lines = [head, "|" + "---|" * (4 + 3 * len(METRICS))]
    worst = 0.0
    for key in real:
        r, s = real[key], sim[key]
        cells = []
        for m in METRICS:
            d = s[m] - r[m]
            if np.isfinite(d):
                worst = max(worst, abs(d))
            cells.append(f"{r[m]:.2f} | {s[m]:.2f} | {d:+.2f}")
        lines.append(f"| {key[0]} | {key[1]} | {int(r['n'])} | {int(s['n'])} | " + " | ".join(cells) + " |")
    lines.append(f"\nlargest |sim - real|: {worst:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--frames", type=int, default=150, help="synthetic KITTI frames (default 150)")
    ap.add_argument("--seed", type=int, default=1000, help="first synthetic seed (default 1000)")
    ap.add_argument("--min-points", type=int, default=5, help="sim label filter: LiDAR points")
    ap.add_argument("--min-visible", type=float, default=0.2, help="sim label filter: visible fraction")
    ap.add_argument("--min-visible-px", type=float, default=300.0,
                    help="sim label filter: visible image pixels needed below --full-visible")
    ap.add_argument("--full-visible", type=float, default=0.7,
                    help="sim label filter: visible fraction that is labelled at any size")
    ap.add_argument("--label-box", choices=("kitti", "silhouette", "projection"), default="kitti",
                    help="sim input 2D boxes: KITTI's (projection for Car / Cyclist, "
                         "silhouette for Pedestrian; default), or one rule for all")
    ap.add_argument("--ped-width-scale", type=float, default=0.9,
                    help="kitti label boxes: pedestrian box width / silhouette width (median)")
    ap.add_argument("--ped-width-sigma", type=float, default=0.18,
                    help="kitti label boxes: log sd of that width factor")
    ap.add_argument("--ped-shift-sigma", type=float, default=0.12,
                    help="kitti label boxes: sd of the pedestrian box centre offset "
                         "(fraction of the projected width)")
    ap.add_argument("--markdown", type=Path, help="also write the table to this file")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}: nothing to compare with", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rc = real_cases(args.data)
    sc, dropped = sim_cases(args.frames, args.seed, args.min_points, args.min_visible,
                           args.label_box, args.min_visible_px, args.full_visible,
                           args.ped_width_scale, args.ped_width_sigma, args.ped_shift_sigma)
    t1 = time.perf_counter()
    real, sim = recall_table(rc), recall_table(sc)
    out = format_tables(real, sim) + "\n\n" + format_intervals(real, sim)
    print(out)
    dist = np.concatenate([c["dist"] for c in sc]) if sc else np.zeros(0)
    cls = np.concatenate([c["classes"] for c in sc]) if sc else np.zeros(0, str)
    for name in CLASSES:
        d = dist[cls == name]
        if len(d):
            print(f"sim {name}: range median {np.median(d):.1f} m, 90% {np.percentile(d, 90):.1f} m")
    print(f"sim filter dropped: {dropped}")
    print(f"{len(rc)} real frames, {len(sc)} sim frames; sim {t1 - t0:.1f} s, "
          f"seek {time.perf_counter() - t1:.1f} s")
    if args.markdown:
        args.markdown.write_text(out + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
