"""Seeker quality on the real frames of ../shared/data, GT2D protocol.

Every label 2D box is an input (the paper's GT2D protocol: no 2D detector, so
no score threshold and no duplicate NMS), and the 3D box found for it is
compared with *its own* object: recall at BEV IoU 0.25 / 0.5 and 3D IoU
0.25 / 0.5, and the median centre distance (3D, metres, over the boxes that
were found). Methods side by side: the authors' seeker (`reference`), the
repaired one (`fixed`, with its free-space re-ranking and its re-centring of
thin boxes; `fixed, no free space` and `fixed, no re-centring` without each),
`fixed` followed by the Python prototype `fnp.freespace.refit`,
and the frustum-clustering Baseline III (`cluster`).

    python benches/seek_quality.py [--data ../shared/data] [--markdown PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.data import kitti, nuscenes
from fnp.seeker import SeekerConfig, SeekResult, with_gt2d

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI_DIRS = ("kitti/avod", "kitti/Complex-YOLOv3", "kitti/Kazuki-Hara_kitti")

Method = Callable[..., SeekResult]


def methods() -> dict[str, Method]:
    out: dict[str, Method] = {
        "reference": lambda **kw: fnp.seek(config=with_gt2d(SeekerConfig.reference()), **kw),
        "fixed": lambda **kw: fnp.seek(config=with_gt2d(SeekerConfig.fixed()), **kw),
        "fixed, no free space": lambda **kw: fnp.seek(
            config=with_gt2d(replace(SeekerConfig.fixed(), free_space_weight=0.0)), **kw),
        "fixed, no re-centring": lambda **kw: fnp.seek(
            config=with_gt2d(replace(SeekerConfig.fixed(), recenter=False)), **kw),
        "fixed + refit (Python)": _freespace,
    }
    try:
        from fnp.baselines import cluster_seek
    except ImportError:
        print("fnp.baselines not available: skipping the clustering baseline", file=sys.stderr)
    else:
        out["cluster"] = lambda **kw: cluster_seek(**kw)
    return out


def _freespace(**kw: Any) -> SeekResult:
    """`fixed`, then the free-space re-check of `fnp.freespace` (the Python prototype:
    a local grid and a deeper sweep around the box, ~10x the seek's time)."""
    from reference.freespace import refit

    cfg = with_gt2d(SeekerConfig.fixed())
    return refit(fnp.seek(config=cfg, **kw), kw["points"], kw["calib"], cfg)


def kitti_cases(data: Path) -> list[dict]:
    """One case per labelled KITTI frame: the seek() inputs and each box's own GT."""
    cases = []
    for d in KITTI_DIRS:
        root = data / d / "training"
        if not root.is_dir():
            continue
        for fid in kitti.list_frames(root):
            fr = kitti.load_frame(root, fid)
            lab = fr.labels
            if lab is None:
                continue
            keep = [i for i, n in enumerate(lab.names) if lab.has_3d[i] and n in fnp.seeker.KITTI_ANCHORS]
            if not keep:
                continue
            cases.append(
                dict(
                    name=f"kitti/{fid}",
                    kw=dict(
                        points=fr.points,
                        boxes2d=lab.boxes2d[keep],
                        calib=fr.calib,
                        labels=[lab.names[i] for i in keep],
                    ),
                    gt=lab.boxes[keep],
                    classes=[lab.names[i] for i in keep],
                )
            )
    return cases


def nuscenes_cases(data: Path) -> list[dict]:
    cases = []
    for info in sorted((data / "nuscenes").rglob("*.pkl")):
        fr = nuscenes.load_info_frame(info)
        cb = fr.cam_boxes
        keep = np.nonzero((cb.instance >= 0) & (cb.labels >= 0))[0]
        names = [nuscenes.CLASSES[cb.labels[i]] for i in keep]
        cases.append(
            dict(
                name=f"nuscenes/{fr.token[:8]}",
                kw=dict(
                    points=fr.points,
                    boxes2d=cb.boxes2d[keep],
                    calib=fr.cameras,
                    labels=names,
                    cameras=cb.camera[keep],
                ),
                gt=fr.boxes[cb.instance[keep]],
                classes=names,
            )
        )
    return cases


def score_case(res: SeekResult, gt: np.ndarray) -> dict[str, np.ndarray]:
    """Per box: BEV and 3D IoU with its own GT (0 when not found), centre error."""
    k = len(gt)
    bev = np.zeros(k)
    iou3 = np.zeros(k)
    err = np.full(k, np.nan)
    for i in np.nonzero(res.valid)[0]:
        b = res.boxes[i : i + 1]
        g = gt[i : i + 1].astype(np.float32)
        bev[i] = fnp.iou_bev(b, g)[0, 0]
        iou3[i] = fnp.iou_3d(b, g)[0, 0]
        err[i] = float(np.linalg.norm(b[0, :3] - g[0, :3]))
    return dict(bev=bev, iou3=iou3, err=err, valid=res.valid.copy())


def table(rows: list[tuple[str, str, str, dict]]) -> str:
    head = (
        "| data | class | method | n | found | BEV@0.25 | BEV@0.5 | 3D@0.25 | 3D@0.5 "
        "| median centre err (m) |"
    )
    lines = [head, "|" + "---|" * 10]
    for data, cls, meth, m in rows:
        n = len(m["bev"])
        med = np.nanmedian(m["err"]) if np.isfinite(m["err"]).any() else float("nan")
        lines.append(
            f"| {data} | {cls} | {meth} | {n} | {m['valid'].mean():.2f} | {(m['bev'] >= 0.25).mean():.2f} | "
            f"{(m['bev'] >= 0.5).mean():.2f} | {(m['iou3'] >= 0.25).mean():.2f} | "
            f"{(m['iou3'] >= 0.5).mean():.2f} | {med:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--markdown", type=Path, help="also write the table to this file")
    ap.add_argument("--methods", nargs="*",
                    help="subset of: reference fixed 'fixed, no free space' 'fixed, no re-centring' "
                         "'fixed + refit (Python)' cluster")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}: nothing to measure", file=sys.stderr)
        return 2
    meths = methods()
    if args.methods:
        meths = {k: v for k, v in meths.items() if k in args.methods}
    rows = []
    timing = []
    for dname, cases in (("KITTI", kitti_cases(args.data)), ("nuScenes", nuscenes_cases(args.data))):
        if not cases:
            continue
        for mname, fn in meths.items():
            per: dict[str, list[dict]] = {}
            t0 = time.perf_counter()
            for c in cases:
                m = score_case(fn(**c["kw"]), c["gt"])
                for i, cls in enumerate(c["classes"]):
                    per.setdefault(cls, []).append({k: v[i : i + 1] for k, v in m.items()})
            timing.append(f"{dname} {mname}: {1e3 * (time.perf_counter() - t0) / len(cases):.1f} ms/frame")
            order = sorted(per, key=lambda c: -len(per[c]))
            for cls in order + ["all"]:
                items = [x for c in order for x in per[c]] if cls == "all" else per[cls]
                merged = {k: np.concatenate([x[k] for x in items]) for k in items[0]}
                rows.append((dname, cls, mname, merged))
    rows.sort(key=lambda r: (r[0], r[1] == "all", r[1], list(meths).index(r[2])))
    out = table(rows)
    print(out)
    print("\n" + "\n".join(timing))
    if args.markdown:
        args.markdown.write_text(out + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
