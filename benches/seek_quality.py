"""Seeker quality on all the real frames of ../shared/data, GT2D protocol.

Every label 2D box is an input (the paper's GT2D protocol: no 2D detector, so no score
threshold and no duplicate NMS), and the 3D box found for it is compared with *its own*
object. Methods side by side: the authors' seeker (`reference`), the repaired one (`fixed`,
with its free-space re-ranking, its re-centring of thin boxes, its fitting stage, its
density weighed by its returns, its height term, its exclusive returns, its bottom and
height from the 2D box's edges, one box for an object two cameras see, its depth window
reaching the nearest depth its 2D box's height allows and its vehicles' fit to their whole
cluster; `fixed, no free space`, `fixed, no re-centring`, `fixed, no fit`, `fixed, no height
term`, `fixed, no claim`, `fixed, no edges`, `fixed, one view`, `fixed, quantile window` and
`fixed, near cluster` without each; `fixed, issue 15` without every
step of issue 24, as issue 15 left it), `fixed` followed by the Python prototype
`benches/reference/freespace.refit`, the frustum-clustering Baseline III (`cluster`) and the
bottom-up Baseline IV, FGR (`fgr`,
`fnp.baselines.fgr_seek` with the authors' defaults and the GT2D protocol).

Sources (each reported on its own; the KITTI folders also pooled):

* ``kitti/<folder>``: every folder ``kitti/*/training`` with labels (one folder = one drive or
  a handful of frames; the frames of a drive are near-duplicates, so judge per drive). Every
  label row with a 3D box whose class has an anchor (Car, Pedestrian, Cyclist, Van, Truck,
  Tram, Person_sitting). Frames without ``image_2`` use 1242 x 376 (the data README).
* ``nuscenes/info``: the mmdetection3d info fixture's ``cam_instances`` (one keyframe).
* ``nuscenes/scene-0523``: the devkit dataroot through `fnp.data.devkit` (40 keyframes;
  2D boxes made as mmdetection3d's converter makes them).
  Both nuScenes sources keep the 2D boxes of objects with at least one LiDAR point (the GT
  filter of mmdetection3d's nuScenes dataset and of the devkit's evaluation; a box with no
  point cannot be found) and report the class groups vehicle (car, truck, bus, trailer,
  construction_vehicle), pedestrian, cycle (bicycle, motorcycle) and other (barrier,
  traffic_cone). An object seen by two cameras gives two inputs.

Columns, per source, class and method: n, found, recall at BEV IoU 0.25 / 0.5 and 3D IoU
0.25 / 0.5 / 0.7 (0.7 shown for cars, the KITTI car threshold), and over the found boxes the
medians of: the heading error in degrees *modulo 180* (the seeker's candidate boxes are
symmetric under a half turn, so a flipped heading is not an error here; range 0-90), the size
errors |dx - gt dx|, |dy - gt dy|, |dz - gt dz| (m), and the centre error in BEV split along
the ray from the box's camera to the GT centre (radial: |along|; lateral: |across|, m).
``rho``: Spearman correlation of the per-box score (``--score-field``, default
``SeekResult.score``) with the 3D IoU over the found boxes. Summaries: the mean 3D@0.5 over
Car / Pedestrian / Cyclist per KITTI source and pooled (over the classes present), over the
class groups for nuScenes; KITTI AP3D (Moderate, R40, strict overlaps 0.7 / 0.5 / 0.5; the
GT2D pseudo-labels with their input 2D boxes, ranked by the score field) per drive and
pooled (`fnp.eval.kitti.kitti_eval`). ``--json PATH`` writes every figure with stable keys.

    python benches/seek_quality.py [--data ../shared/data] [--markdown PATH] [--json PATH]
        [--methods reference fixed ...] [--score-field score] [--limit N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.data import infos, kitti, nuscenes
from fnp.seeker import SeekerConfig, SeekResult, authors_anchors, with_gt2d

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: The KITTI folders of the first shared data (other benches and tests use this set).
KITTI_DIRS = ("kitti/avod", "kitti/Complex-YOLOv3", "kitti/Kazuki-Hara_kitti")
KITTI_NO_IMAGE_WH = (1242, 376)  # the data README: KITTI's largest image size
KITTI_MAIN = ("Car", "Pedestrian", "Cyclist")
NUSC_GROUPS = {
    "car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle",
    "construction_vehicle": "vehicle", "pedestrian": "pedestrian", "bicycle": "cycle",
    "motorcycle": "cycle", "barrier": "other", "traffic_cone": "other",
}  # fmt: skip
GROUP_ORDER = ("vehicle", "pedestrian", "cycle", "other")
DEFAULT_METHODS = ("reference", "fixed", "fixed, no free space", "fixed, no re-centring",
                   "fixed, no fit", "fixed, no height term", "fixed, no claim", "fixed, no edges",
                   "fixed, one view", "fixed, quantile window", "fixed, near cluster",
                   "fixed, issue 15",
                   "fixed + refit (Python)", "cluster", "fgr")

Method = Callable[..., SeekResult]

#: `fixed` less one of its steps: the method's name -> the knobs that turn the step off
ABLATIONS: dict[str, dict[str, Any]] = {
    "fixed, no free space": {"free_space_weight": 0.0},
    "fixed, no re-centring": {"recenter": False},
    "fixed, no fit": {"fit": False},
    "fixed, no height term": {"height_weight": 0.0},
    "fixed, no claim": {"exclusive_returns": False},
    "fixed, no edges": {"ground_sigma": 0.0},
    "fixed, one view": {"two_views": False},
    "fixed, quantile window": {"pinhole_window": False},
    "fixed, near cluster": {"grow_cluster": False},
}


def issue_15() -> SeekerConfig:
    """`fixed` as issue 15 left it: every step of issue 24 off (the fitting stage, the density
    weighed by its returns, the height term, the exclusive returns, the edges, the two views,
    the pinhole window, the grown cluster, KITTI's own sizes for Van, Truck, Tram and
    Person_sitting)."""
    return replace(SeekerConfig.fixed(), fit=False, density_pseudo_count=0.0, height_weight=0.0,
                   exclusive_returns=False, ground_sigma=0.0, two_views=False,
                   pinhole_window=False, grow_cluster=False, anchors=authors_anchors())


def methods(overrides: dict[str, Any] | None = None) -> dict[str, Method]:
    """The methods by name; ``overrides`` (knob -> value, ``--set``) change `fixed` and every
    `fixed, ...` variant (not `reference` nor `fixed, issue 15`)."""
    base = replace(SeekerConfig.fixed(), **(overrides or {}))

    def seeker(config: SeekerConfig) -> Method:
        gt2d = with_gt2d(config)
        return lambda **kw: fnp.seek(config=gt2d, **kw)

    out: dict[str, Method] = {
        "reference": seeker(SeekerConfig.reference()),
        "fixed": seeker(base),
        **{name: seeker(replace(base, **off)) for name, off in ABLATIONS.items()},
        "fixed, issue 15": seeker(issue_15()),
        "fixed + refit (Python)": lambda **kw: _freespace(base, **kw),
    }
    try:
        from fnp.baselines import ClusterConfig, cluster_seek
    except ImportError:
        print("fnp.baselines not available: skipping the clustering baseline", file=sys.stderr)
    else:
        cluster_gt2d = ClusterConfig(nms_2d=None, min_score=0.0)  # GT2D: no 2D filters
        out["cluster"] = lambda **kw: cluster_seek(config=cluster_gt2d, **kw)
    from fnp.baselines import FGRConfig, fgr_seek

    fgr_gt2d = FGRConfig(nms_2d=None, min_score=0.0)  # GT2D: no 2D filters
    out["fgr"] = lambda **kw: fgr_seek(config=fgr_gt2d, **kw)
    return out


def _freespace(config: SeekerConfig, **kw: Any) -> SeekResult:
    """`fixed`, then the free-space re-check of `fnp.freespace` (the Python prototype:
    a local grid and a deeper sweep around the box, ~10x the seek's time)."""
    from reference.freespace import refit

    cfg = with_gt2d(config)
    return refit(fnp.seek(config=cfg, **kw), kw["points"], kw["calib"], cfg)


# ---------------------------------------------------------------------------------------------
# cases


def kitti_sources(data: Path) -> list[str]:
    """Every ``kitti/<folder>`` under ``data`` whose ``training/label_2`` holds labels."""
    out = []
    for d in sorted((data / "kitti").glob("*/training/label_2")):
        if any(d.glob("*.txt")):
            out.append(f"kitti/{d.parent.parent.name}")
    return out


def kitti_cases(data: Path, dirs: Sequence[str] = KITTI_DIRS, limit: int | None = None) -> list[dict]:
    """One case per labelled KITTI frame of ``dirs``: the seek() inputs and each box's own GT
    (plus ``source``, the KITTI labels of the whole frame for AP, and the camera centre)."""
    cases = []
    for d in dirs:
        root = data / d / "training"
        if not root.is_dir():
            continue
        n = 0
        for fid in kitti.list_frames(root):
            if limit is not None and n >= limit:
                break
            has_image = (root / "image_2" / f"{fid}.png").is_file()
            fr = kitti.load_frame(root, fid, image_wh=None if has_image else KITTI_NO_IMAGE_WH)
            lab = fr.labels
            if lab is None:
                continue
            keep = [i for i, n_ in enumerate(lab.names) if lab.has_3d[i] and n_ in fnp.seeker.KITTI_ANCHORS]
            if not keep:
                continue
            n += 1
            cases.append(
                dict(
                    name=f"kitti/{fid}",
                    source=d,
                    kw=dict(
                        points=fr.points,
                        boxes2d=lab.boxes2d[keep],
                        calib=fr.calib,
                        labels=[lab.names[i] for i in keep],
                    ),
                    gt=lab.boxes[keep],
                    classes=[lab.names[i] for i in keep],
                    origins=np.repeat(fr.calib.cam_to_lidar[None, :3, 3], len(keep), axis=0),
                    labels=lab,
                )
            )
    return cases


def _nusc_case(name: str, source: str, fr: nuscenes.NuScenesFrame, min_lidar_pts: int) -> dict | None:
    cb = fr.cam_boxes
    ok = (cb.instance >= 0) & (cb.labels >= 0)
    ok[ok] &= fr.num_lidar_pts[cb.instance[ok]] >= min_lidar_pts
    keep = np.nonzero(ok)[0]
    if not len(keep):
        return None
    names = [nuscenes.CLASSES[cb.labels[i]] for i in keep]
    origins = np.array([fr.cameras[cb.camera[i]].cam_to_lidar[:3, 3] for i in keep])
    return dict(
        name=name,
        source=source,
        kw=dict(points=fr.points, boxes2d=cb.boxes2d[keep], calib=fr.cameras, labels=names,
                cameras=cb.camera[keep]),
        gt=fr.boxes[cb.instance[keep]],
        classes=names,
        origins=origins,
    )


def nuscenes_cases(data: Path, min_lidar_pts: int = 0) -> list[dict]:
    """The mmdetection3d info files under ``data/nuscenes``: one case per keyframe, its
    ``cam_instances`` linked to an instance (with ``min_lidar_pts`` points or more)."""
    cases = []
    for info in sorted((data / "nuscenes").rglob("*.pkl")):
        fr = infos.load_info_frame(info)
        c = _nusc_case(f"nuscenes/{fr.token[:8]}", "nuscenes/info", fr, min_lidar_pts)
        if c is not None:
            cases.append(c)
    return cases


def dataroot_cases(data: Path, min_lidar_pts: int = 1, limit: int | None = None) -> list[dict]:
    """Every keyframe of each devkit dataroot ``data/nuscenes/<name>/v1.0-*`` (through
    `fnp.data.devkit`), 2D boxes of objects with ``min_lidar_pts`` points or more."""
    from fnp.data.devkit import Dataroot

    cases = []
    for vdir in sorted((data / "nuscenes").glob("*/v1.0-*")):
        dr = Dataroot(vdir.parent, vdir.name)
        toks = dr.sample_tokens()[:limit]
        for tok in toks:
            fr = dr.load_frame(tok)
            c = _nusc_case(f"nuscenes/{tok[:8]}", f"nuscenes/{vdir.parent.name}", fr, min_lidar_pts)
            if c is not None:
                cases.append(c)
    return cases


# ---------------------------------------------------------------------------------------------
# scoring


def score_case(res: SeekResult, gt: np.ndarray, origins: np.ndarray | None = None,
               score_field: str = "score") -> dict[str, np.ndarray]:
    """Per box: BEV and 3D IoU with its own GT (0 when not found), 3D centre error, and (NaN
    when not found) heading error modulo pi, size errors (K, 3) abs and relative, the BEV
    centre error along / across the ray from ``origins`` (K, 3; default the LiDAR origin) to
    the GT centre, and the score field."""
    k = len(gt)
    bev = np.zeros(k)
    iou3 = np.zeros(k)
    err = np.full(k, np.nan)
    head = np.full(k, np.nan)
    size = np.full((k, 3), np.nan)
    rel = np.full((k, 3), np.nan)
    radial = np.full(k, np.nan)
    lateral = np.full(k, np.nan)
    v = np.nonzero(res.valid)[0]
    if len(v):
        b = np.asarray(res.boxes[v], dtype=np.float32)
        g = np.asarray(gt[v], dtype=np.float32)
        bev[v] = np.diagonal(fnp.iou_bev(b, g))
        iou3[v] = np.diagonal(fnp.iou_3d(b, g))
        b64, g64 = b.astype(np.float64), gt[v].astype(np.float64)
        err[v] = np.linalg.norm(b64[:, :3] - g64[:, :3], axis=1)
        d = np.mod(b64[:, 6] - g64[:, 6], np.pi)
        head[v] = np.degrees(np.minimum(d, np.pi - d))
        size[v] = np.abs(b64[:, 3:6] - g64[:, 3:6])
        rel[v] = size[v] / g64[:, 3:6]
        o = np.zeros((len(v), 3)) if origins is None else np.asarray(origins, np.float64)[v]
        ray = g64[:, :2] - o[:, :2]
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        dxy = b64[:, :2] - g64[:, :2]
        radial[v] = (dxy * ray).sum(axis=1)
        lateral[v] = dxy[:, 0] * -ray[:, 1] + dxy[:, 1] * ray[:, 0]
    score = np.asarray(getattr(res, score_field), dtype=np.float64).reshape(-1)
    if score.shape != (k,):
        raise ValueError(f"--score-field {score_field!r}: expected ({k},) per box, got {score.shape}")
    return dict(bev=bev, iou3=iou3, err=err, valid=res.valid.copy(), heading=head, size=size,
                size_rel=rel, radial=radial, lateral=lateral, score=score)


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (average ranks for ties); NaN below 3 pairs or no spread."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 3:
        return float("nan")

    def ranks(a: np.ndarray) -> np.ndarray:
        order = np.argsort(a, kind="mergesort")
        r = np.empty(len(a))
        r[order] = np.arange(len(a), dtype=np.float64)
        s = a[order]
        # average the ranks of ties
        start = 0
        for i in range(1, len(a) + 1):
            if i == len(a) or s[i] != s[start]:
                if i - start > 1:
                    r[order[start:i]] = (start + i - 1) / 2
                start = i
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def _med(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.median(a)) if len(a) else float("nan")


def summarise(m: dict[str, np.ndarray]) -> dict[str, Any]:
    """The figures of one (source, class, method) cell, JSON-ready (NaN -> None later)."""
    v = m["valid"]
    found = v.astype(bool)
    return {
        "n": int(len(v)),
        "found": float(v.mean()) if len(v) else float("nan"),
        "bev_0.25": float((m["bev"] >= 0.25).mean()) if len(v) else float("nan"),
        "bev_0.5": float((m["bev"] >= 0.5).mean()) if len(v) else float("nan"),
        "3d_0.25": float((m["iou3"] >= 0.25).mean()) if len(v) else float("nan"),
        "3d_0.5": float((m["iou3"] >= 0.5).mean()) if len(v) else float("nan"),
        "3d_0.7": float((m["iou3"] >= 0.7).mean()) if len(v) else float("nan"),
        "heading_err_deg_mod180": _med(m["heading"]),
        "size_err_m": [_med(m["size"][:, i]) for i in range(3)],
        "size_err_rel": [_med(m["size_rel"][:, i]) for i in range(3)],
        "radial_abs_m": _med(np.abs(m["radial"])),
        "radial_signed_m": _med(m["radial"]),
        "lateral_abs_m": _med(np.abs(m["lateral"])),
        "centre_err_3d_m": _med(m["err"]),
        "spearman_score_iou3": spearman(m["score"][found], m["iou3"][found]),
    }


def kitti_ap(cases: list[dict], results: list[SeekResult], score_field: str) -> dict[str, Any]:
    """AP3D Moderate R40 of the GT2D pseudo-labels, per KITTI class, with the strict
    (0.7 / 0.5 / 0.5) and the loose (0.5 / 0.25 / 0.25) overlaps: ``{set: {class: AP}}``,
    None where the class has no Moderate GT."""
    from fnp.eval.frames import KittiDet, KittiGT
    from fnp.eval.kitti import kitti_eval

    gts, dets = [], []
    for c, r in zip(cases, results, strict=True):
        lab = c["labels"]
        boxes = np.where(lab.has_3d[:, None], lab.boxes, 0.0)
        gts.append(KittiGT(lab.names, lab.boxes2d, boxes, lab.truncated, lab.occluded, lab.alpha))
        v = np.nonzero(r.valid)[0]
        score = np.asarray(getattr(r, score_field), dtype=np.float64)[v]
        dets.append(KittiDet([r.labels[i] for i in v], np.asarray(r.boxes2d)[v], np.asarray(r.boxes)[v],
                             score))
    out: dict[str, Any] = {}
    for ov in ("strict", "loose"):
        res = kitti_eval(gts, dets, classes=KITTI_MAIN, metrics=("3d",), overlaps=ov, difficulties=(1,))
        out[ov] = {cls: None if res.num_valid_gt[ci, 0] == 0 else float(res.ap_r40[ci, 0, 0])
                   for ci, cls in enumerate(KITTI_MAIN)}
        out["num_moderate_gt"] = {cls: int(res.num_valid_gt[ci, 0]) for ci, cls in enumerate(KITTI_MAIN)}
    return out


# ---------------------------------------------------------------------------------------------
# run and report


def jitter_edges(case: dict, noise: float, rng: np.random.Generator) -> dict:
    """``case`` with each edge of its 2D boxes moved by a normal draw of sd ``noise`` x the
    box's width (left, right) or height (top, bottom): the boxes as a 2D detector draws them.
    An edge on the image border stays there (the image cut it); the boxes stay on the image,
    and a box the draws left under 2 px wide or high keeps its label edges."""
    kw = dict(case["kw"])
    b = np.asarray(kw["boxes2d"], np.float64).copy()
    calibs = kw["calib"] if isinstance(kw["calib"], list) else [kw["calib"]]
    cams = np.asarray(kw.get("cameras", np.zeros(len(b), np.int64)))
    w = np.array([calibs[k].width for k in cams], np.float64)
    h = np.array([calibs[k].height for k in cams], np.float64)
    side = np.stack([b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]] * 2, 1)  # w, h, w, h per edge
    lim = np.stack([w, h, w, h], 1)
    border = (b <= 1.0) | (b >= lim - 1.0)
    moved = np.where(border, b, b + noise * side * rng.standard_normal(b.shape))
    moved = np.clip(moved, 0.0, lim)
    small = (moved[:, 2] - moved[:, 0] < 2.0) | (moved[:, 3] - moved[:, 1] < 2.0)
    moved[small] = b[small]
    kw["boxes2d"] = moved.astype(np.asarray(kw["boxes2d"]).dtype)
    return {**case, "kw": kw}


def run(data: Path, meths: dict[str, Method], score_field: str = "score",
        limit: int | None = None, log: Callable[[str], None] = print,
        edge_noise: float = 0.0, seed: int = 0) -> dict[str, Any]:
    """Every source x method: per-box figures, summaries, AP, timing -> the JSON report.
    ``edge_noise`` > 0 jitters the label 2D boxes first (`jitter_edges`, one draw per box
    from ``numpy.random.default_rng(seed)``, the same for every method)."""
    sources: dict[str, list[dict]] = {}
    t0 = time.perf_counter()
    for d in kitti_sources(data):
        cs = kitti_cases(data, [d], limit)
        if cs:
            sources[d] = cs
    info = nuscenes_cases(data, min_lidar_pts=1)[:limit]
    if info:
        sources["nuscenes/info"] = info
    for c in dataroot_cases(data, min_lidar_pts=1, limit=limit):
        sources.setdefault(c["source"], []).append(c)
    log(f"read {sum(map(len, sources.values()))} frames of {len(sources)} sources in "
        f"{time.perf_counter() - t0:.1f} s")
    if edge_noise > 0:
        rng = np.random.default_rng(seed)
        sources = {s: [jitter_edges(c, edge_noise, rng) for c in cs] for s, cs in sources.items()}
    report: dict[str, Any] = {
        "meta": {"data": str(data), "methods": list(meths), "score_field": score_field,
                 "limit": limit, "protocol": "GT2D", "heading": "error modulo 180 degrees",
                 "edge_noise": edge_noise, "seed": seed,
                 "frames": {s: len(c) for s, c in sources.items()}},
        "results": {}, "mean_3d_0.5": {}, "ap3d_moderate_r40": {}, "timing_ms_per_frame": {},
    }
    pooled: dict[str, list[tuple[str, dict]]] = {}  # method -> per-box dicts of all KITTI
    pooled_ap: dict[str, tuple[list[dict], list[SeekResult]]] = {}
    warm: set[str] = set()
    for src, cases in sources.items():
        is_kitti = src.startswith("kitti/")
        for mname, fn in meths.items():
            if mname not in warm:  # the first call of a method imports and allocates: untimed
                fn(**cases[0]["kw"])
                warm.add(mname)
            t = time.perf_counter()
            res = [fn(**c["kw"]) for c in cases]
            ms = 1e3 * (time.perf_counter() - t) / len(cases)
            report["timing_ms_per_frame"].setdefault(src, {})[mname] = ms
            boxes: list[tuple[str, dict]] = []
            for c, r in zip(cases, res, strict=True):
                m = score_case(r, c["gt"], c["origins"], score_field)
                for i, cls in enumerate(c["classes"]):
                    key = cls if is_kitti else NUSC_GROUPS[cls]
                    boxes.append((key, {k: v[i : i + 1] for k, v in m.items()}))
            report["results"].setdefault(src, {})[mname] = _cells(boxes, is_kitti)
            report["mean_3d_0.5"].setdefault(src, {})[mname] = _mean_main(
                report["results"][src][mname], KITTI_MAIN if is_kitti else GROUP_ORDER)
            if is_kitti:
                report["ap3d_moderate_r40"].setdefault(src, {})[mname] = kitti_ap(cases, res, score_field)
                pooled.setdefault(mname, []).extend(boxes)
                pc, pr = pooled_ap.setdefault(mname, ([], []))
                pc.extend(cases)
                pr.extend(res)
            log(f"  {src} {mname}: {ms:.1f} ms/frame")
    if pooled:
        src = "kitti (pooled)"
        for mname in meths:
            report["results"].setdefault(src, {})[mname] = _cells(pooled[mname], True)
            report["mean_3d_0.5"].setdefault(src, {})[mname] = _mean_main(
                report["results"][src][mname], KITTI_MAIN)
            pc, pr = pooled_ap[mname]
            report["ap3d_moderate_r40"].setdefault(src, {})[mname] = kitti_ap(pc, pr, score_field)
        ks = [s for s in sources if s.startswith("kitti/")]
        for mname in meths:
            tot = sum(report["timing_ms_per_frame"][s][mname] * len(sources[s]) for s in ks)
            report["timing_ms_per_frame"].setdefault(src, {})[mname] = tot / sum(len(sources[s]) for s in ks)
    return report


def _cells(boxes: list[tuple[str, dict]], is_kitti: bool) -> dict[str, Any]:
    by: dict[str, list[dict]] = {}
    for key, m in boxes:
        by.setdefault(key, []).append(m)
    if is_kitti:
        order = sorted(by, key=lambda c: (c not in KITTI_MAIN, KITTI_MAIN.index(c) if c in KITTI_MAIN else 0,
                                          -len(by[c]), c))
    else:
        order = [g for g in GROUP_ORDER if g in by]
    out: dict[str, Any] = {}
    for cls in [*order, "all"]:
        items = [x for c in order for x in by[c]] if cls == "all" else by[cls]
        merged = {k: np.concatenate([x[k] for x in items]) for k in items[0]}
        out[cls] = summarise(merged)
    return out


def _mean_main(cells: dict[str, Any], classes: Sequence[str]) -> float:
    vals = [cells[c]["3d_0.5"] for c in classes if c in cells]
    return float(np.mean(vals)) if vals else float("nan")


def _f(x: Any, nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}"


def tables(report: dict[str, Any]) -> str:
    """Markdown: one table per source (class x method), then the summaries and timing."""
    meths = report["meta"]["methods"]
    out = []
    head = ("| class | method | n | found | BEV@0.25 | BEV@0.5 | 3D@0.25 | 3D@0.5 | 3D@0.7 | heading° "
            "| \\|Δdx\\| | \\|Δdy\\| | \\|Δdz\\| | radial | lateral | ρ(score, IoU) |")
    for src, per_m in report["results"].items():
        n_frames = report["meta"]["frames"].get(src)
        out.append(f"\n### {src}" + (f" ({n_frames} frames)" if n_frames else ""))
        out += ["", head, "|" + "---|" * 16]
        classes = list(next(iter(per_m.values())))
        for cls in classes:
            for mname in meths:
                c = per_m[mname].get(cls)
                if c is None:
                    continue
                car = cls in ("Car", "vehicle")
                out.append(
                    f"| {cls} | {mname} | {c['n']} | {_f(c['found'])} | {_f(c['bev_0.25'])} | "
                    f"{_f(c['bev_0.5'])} | {_f(c['3d_0.25'])} | {_f(c['3d_0.5'])} | "
                    f"{_f(c['3d_0.7']) if car else '-'} | {_f(c['heading_err_deg_mod180'], 1)} | "
                    f"{_f(c['size_err_m'][0])} | {_f(c['size_err_m'][1])} | {_f(c['size_err_m'][2])} | "
                    f"{_f(c['radial_abs_m'])} | {_f(c['lateral_abs_m'])} | "
                    f"{_f(c['spearman_score_iou3'])} |"
                )
    srcs = list(report["mean_3d_0.5"])
    out += ["", "### mean 3D@0.5 (KITTI: Car / Pedestrian / Cyclist; nuScenes: the class groups)", "",
            "| method | " + " | ".join(srcs) + " |", "|" + "---|" * (len(srcs) + 1)]
    for mname in meths:
        out.append(f"| {mname} | " + " | ".join(_f(report["mean_3d_0.5"][s][mname]) for s in srcs) + " |")
    aps = report["ap3d_moderate_r40"]
    if aps:
        score = report["meta"]["score_field"]
        out += ["", f"### KITTI AP3D Moderate R40, GT2D pseudo-labels ranked by `{score}`", "",
                "strict: IoU 0.7 / 0.5 / 0.5, loose: 0.5 / 0.25 / 0.25; n: Moderate GT (fewer than "
                "~80 GT cap R40 below 1 even for perfect boxes: KITTI's threshold sampling)", "",
                "| source | method | n Car / Ped / Cyc | Car | Pedestrian | Cyclist | Car loose "
                "| Ped. loose | Cyc. loose |", "|" + "---|" * 9]
        for s, per_m in aps.items():
            for mname in meths:
                a = per_m[mname]
                n = " / ".join(str(a["num_moderate_gt"][c]) for c in KITTI_MAIN)
                out.append(f"| {s} | {mname} | {n} | " + " | ".join(_f(a["strict"][c]) for c in KITTI_MAIN)
                           + " | " + " | ".join(_f(a["loose"][c]) for c in KITTI_MAIN) + " |")
    tm = report["timing_ms_per_frame"]
    out += ["", "### ms/frame", "", "| method | " + " | ".join(tm) + " |", "|" + "---|" * (len(tm) + 1)]
    for mname in meths:
        out.append(f"| {mname} | " + " | ".join(_f(tm[s][mname], 1) for s in tm) + " |")
    return "\n".join(out).lstrip("\n")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def input_error(data: Path, limit: int | None) -> str | None:
    """Why a bench run on ``data`` with ``--limit`` ``limit`` measures nothing, or None
    (`seek_quality` and `seek_limits` share it)."""
    if limit is not None and limit < 1:
        return f"--limit: expected N >= 1 frames per source, got {limit}"
    if not data.is_dir():
        return f"no data at {data}: nothing to measure"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--markdown", type=Path, help="also write the tables to this file")
    ap.add_argument("--json", type=Path, help="write every figure (stable keys) to this file")
    ap.add_argument("--methods", nargs="*",
                    help="subset of: reference fixed 'fixed, no free space' 'fixed, no re-centring' "
                         "'fixed, no fit' 'fixed, no height term' 'fixed, no claim' 'fixed, no edges' "
                         "'fixed, one view' 'fixed, quantile window' 'fixed, near cluster' "
                         "'fixed, issue 15' "
                         "'fixed + refit (Python)' cluster fgr "
                         "(default: all)")
    ap.add_argument("--score-field", default="score",
                    help="the float array attribute of SeekResult that ranks the boxes (default score)")
    ap.add_argument("--limit", type=int, help="at most this many frames per source (a quick run)")
    ap.add_argument("--edge-noise", type=float, default=0.0,
                    help="move each edge of the label 2D boxes by a normal draw of this sd times "
                         "the box's width or height, as a 2D detector draws them (default 0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of --edge-noise's draws (default 0)")
    ap.add_argument("--set", action="append", default=[], metavar="KNOB=VALUE",
                    help="change a SeekerConfig knob of `fixed` and its variants, e.g. "
                         "--set ground_sigma=0.1 (VALUE as JSON; repeatable)")
    args = ap.parse_args(argv)
    if (err := input_error(args.data, args.limit)) is not None:
        print(err, file=sys.stderr)
        return 2
    if not (math.isfinite(args.edge_noise) and 0.0 <= args.edge_noise <= 1.0):
        print(f"--edge-noise: expected a fraction in [0, 1], got {args.edge_noise}", file=sys.stderr)
        return 2
    overrides: dict[str, Any] = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or key not in SeekerConfig.__dataclass_fields__:
            print(f"--set {item!r}: expected KNOB=VALUE with a SeekerConfig field as KNOB", file=sys.stderr)
            return 2
        try:
            overrides[key] = json.loads(value)
            replace(SeekerConfig.fixed(), **overrides)
        except (ValueError, TypeError) as e:
            print(f"--set {item!r}: {e}", file=sys.stderr)
            return 2
    meths = methods(overrides)
    if args.methods:
        unknown = [m for m in args.methods if m not in meths]
        if unknown:
            print(f"unknown method(s) {unknown}; known: {list(meths)}", file=sys.stderr)
            return 2
        meths = {k: meths[k] for k in args.methods}
    probe = SeekResult.__dataclass_fields__.get(args.score_field)
    if probe is None:
        print(f"--score-field {args.score_field!r}: not a field of SeekResult "
              f"({sorted(SeekResult.__dataclass_fields__)})", file=sys.stderr)
        return 2
    report = run(args.data, meths, args.score_field, args.limit,
                 log=lambda s: print(s, file=sys.stderr), edge_noise=args.edge_noise, seed=args.seed)
    report["meta"]["set"] = overrides
    out = tables(report)
    print(out)
    if args.markdown:
        args.markdown.write_text(out + "\n")
    if args.json:
        args.json.write_text(json.dumps(_jsonable(report), indent=1, sort_keys=False) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
