"""What limits the seeker's boxes: the GT value put into each found box, one field at a time.

For every real source of ``../shared/data`` (the sources and the GT2D protocol of
`seek_quality`), each found box gets the true value of one group of fields from its own
object while the others stay as found, and the recall at BEV IoU 0.5 / 3D IoU 0.5 (and
0.7 for cars) is measured again. The field groups (LiDAR box ``[x, y, z, dx, dy, dz,
heading]``):

* ``centre`` = x, y (the BEV centre); ``heading``; ``footprint`` = dx, dy; ``vertical`` =
  z, dz; and the pairs ``centre+heading``, ``centre+footprint``, and ``all but vertical``.

A field whose substitution lifts recall most is what the seeker gets wrong most; a
substitution that lifts nothing is not the limit. Boxes the seeker did not find stay
missed (no substitution finds them): ``found`` is the ceiling of every row.

Below it, the **misses** of each group (found boxes under BEV IoU 0.5) by where the box
went: along the ray from the box's camera to the GT centre more than ``--near`` metres
short (``near``) or long (``far``) or within it (``close``), and whether the found box
sits on another labelled object of the frame (BEV IoU > 0.1 with a different GT box:
``on another``) or on unlabelled returns (``on clutter``); objects seen by two cameras
count as one object here.

    python benches/seek_limits.py [--data ../shared/data] [--preset fixed|reference]
        [--limit N] [--json PATH]

Reads every source once (about a minute on a 2-vCPU machine) and seeks once per source.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, SeekResult, with_gt2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import seek_quality as sq  # noqa: E402  (the bench folder is not a package)

#: Field groups substituted from the GT box (column indices of the 7-column box).
SUBSTITUTIONS: dict[str, tuple[int, ...]] = {
    "found": (),
    "centre": (0, 1),
    "heading": (6,),
    "footprint": (3, 4),
    "vertical": (2, 5),
    "centre+heading": (0, 1, 6),
    "centre+footprint": (0, 1, 3, 4),
    "all but vertical": (0, 1, 3, 4, 6),
}  # fmt: skip
#: BEV IoU above which a found box is said to sit on another labelled object.
ON_OTHER_IOU = 0.1


def substitute(found: np.ndarray, gt: np.ndarray, valid: np.ndarray,
               cols: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(K, 7) found boxes with columns ``cols`` from ``gt`` (K, 7) -> per-box BEV and 3D IoU
    with their own GT box, float64 (K,), 0 where not ``valid``."""
    b = np.asarray(found, np.float64).copy()
    g = np.asarray(gt, np.float64)[:, :7]
    v = np.asarray(valid, bool)
    b[~v] = g[~v]  # any box with positive sizes: the kernels reject empty ones; zeroed below
    b[:, list(cols)] = g[:, list(cols)]
    bev = np.zeros(len(b))
    iou3 = np.zeros(len(b))
    if v.any():
        bf, gf = b[v].astype(np.float32), g[v].astype(np.float32)
        bev[v] = np.diagonal(fnp.iou_bev(bf, gf))
        iou3[v] = np.diagonal(fnp.iou_3d(bf, gf))
    return bev, iou3


@dataclass
class Miss:
    """Where one missed (found, BEV IoU < 0.5) box went: ``side`` near / far / close,
    ``on_other`` whether it sits on another labelled object."""
    side: str
    on_other: bool


def misses(res: SeekResult, gt: np.ndarray, origins: np.ndarray | None, near: float
           ) -> dict[int, Miss]:
    """The misses of one frame: box index -> `Miss`, for the valid boxes under BEV IoU 0.5.

    ``gt`` (K, 7) is each input's own object; inputs with the same GT box (one object, two
    cameras) are one object, so a box on its own object seen by the other camera is not
    "on another"."""
    g = np.asarray(gt, np.float64)[:, :7]
    m = sq.score_case(res, g, origins)
    v = np.flatnonzero(res.valid & (m["bev"] < 0.5))
    out: dict[int, Miss] = {}
    if not len(v):
        return out
    over = fnp.iou_bev(np.asarray(res.boxes[v], np.float32), g.astype(np.float32))
    for row, i in enumerate(v):
        same = np.all(np.abs(g - g[i]) < 1e-6, axis=1)
        on_other = bool((over[row][~same] > ON_OTHER_IOU).any())
        r = m["radial"][i]
        side = "near" if r < -near else "far" if r > near else "close"
        out[int(i)] = Miss(side, on_other)
    return out


def limits(cases: list[dict], results: list[SeekResult], key: Callable[[str], str],
           near: float = 1.0) -> dict[str, dict[str, Any]]:
    """Per group (``key(class)``): n, the recall of every substitution and the miss counts."""
    per: dict[str, dict[str, list]] = {}
    for c, r in zip(cases, results, strict=True):
        gt = np.asarray(c["gt"], np.float64)
        subs = {name: substitute(r.boxes, gt, r.valid, cols) for name, cols in SUBSTITUTIONS.items()}
        miss = misses(r, gt, c["origins"], near)
        for i, cls in enumerate(c["classes"]):
            d = per.setdefault(key(cls), {"cls": [], "valid": [], "miss": [],
                                          **{n: [] for n in SUBSTITUTIONS}})
            d["cls"].append(cls)
            d["valid"].append(bool(r.valid[i]))
            for name, (bev, iou3) in subs.items():
                d[name].append((bev[i], iou3[i]))
            d["miss"].append(miss.get(i))
    out: dict[str, dict[str, Any]] = {}
    for grp, d in per.items():
        cars = np.array([c in ("Car", "car") for c in d["cls"]])
        row: dict[str, Any] = {"n": len(d["cls"]), "recall": {}}
        for name in SUBSTITUTIONS:
            a = np.array(d[name], np.float64).reshape(-1, 2)
            cell = {"bev_0.5": float(np.mean(a[:, 0] >= 0.5)), "3d_0.5": float(np.mean(a[:, 1] >= 0.5))}
            if cars.all():
                cell["3d_0.7"] = float(np.mean(a[:, 1] >= 0.7))
            row["recall"][name] = cell
        ms = [x for x in d["miss"] if x is not None]
        row["misses"] = {
            f"{side} / {'on another' if other else 'on clutter'}":
                sum(1 for x in ms if x.side == side and x.on_other == other)
            for side in ("near", "close", "far") for other in (True, False)
        }  # fmt: skip
        row["misses"]["not found"] = len(d["valid"]) - sum(d["valid"])
        out[grp] = row
    return out


def run(data: Path, preset: str = "fixed", limit: int | None = None,
        log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every source of ``data``: `limits` of the preset's boxes, KITTI also pooled."""
    cfg = with_gt2d(getattr(SeekerConfig, preset)())
    sources: dict[str, list[dict]] = {}
    for d in sq.kitti_sources(data):
        cs = sq.kitti_cases(data, [d], limit)
        if cs:
            sources[d] = cs
    info = sq.nuscenes_cases(data, min_lidar_pts=1)[:limit]
    if info:
        sources["nuscenes/info"] = info
    for c in sq.dataroot_cases(data, min_lidar_pts=1, limit=limit):
        sources.setdefault(c["source"], []).append(c)
    report: dict[str, Any] = {"meta": {"data": str(data), "preset": preset, "protocol": "GT2D",
                                       "limit": limit}, "sources": {}}
    pooled: tuple[list[dict], list[SeekResult]] = ([], [])
    for src, cases in sources.items():
        res = [fnp.seek(config=cfg, **c["kw"]) for c in cases]
        is_kitti = src.startswith("kitti/")
        key = (lambda c: c) if is_kitti else (lambda c: sq.NUSC_GROUPS[c])
        report["sources"][src] = limits(cases, res, key)
        if is_kitti:
            pooled[0].extend(cases)
            pooled[1].extend(res)
        log(f"  {src}: {len(cases)} frames")
    if pooled[0]:
        report["sources"]["kitti (pooled)"] = limits(pooled[0], pooled[1], lambda c: c)
    return report


def tables(report: dict[str, Any]) -> str:
    """The report as markdown: one recall table and one miss table per source."""
    lines = [f"preset `{report['meta']['preset']}`, GT2D protocol; recall BEV@0.5 / 3D@0.5 "
             "(/ 3D@0.7 for cars) with the GT value put into the found box", ""]
    names = list(SUBSTITUTIONS)
    for src, groups in report["sources"].items():
        lines += [f"### {src}", "", "| group | n | " + " | ".join(names) + " |",
                  "|---|---|" + "---|" * len(names)]
        for grp, row in groups.items():
            cells = ["/".join(f"{v:.2f}" for v in row["recall"][n].values()) for n in names]
            lines.append(f"| {grp} | {row['n']} | " + " | ".join(cells) + " |")
        kinds = list(next(iter(groups.values()))["misses"])
        lines += ["", "| group | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
        for grp, row in groups.items():
            lines.append(f"| {grp} | " + " | ".join(str(row["misses"][k]) for k in kinds) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=sq.DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--preset", choices=("fixed", "reference"), default="fixed")
    ap.add_argument("--limit", type=int, help="at most this many frames per source (a quick run)")
    ap.add_argument("--json", type=Path, help="write every figure to this file")
    args = ap.parse_args(argv)
    if (err := sq.input_error(args.data, args.limit)) is not None:
        print(err, file=sys.stderr)
        return 2
    report = run(args.data, args.preset, args.limit, log=lambda s: print(s, file=sys.stderr))
    print(tables(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
