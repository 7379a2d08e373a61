"""What each difference between the `reference` and `fixed` seeker presets does.

GT2D protocol on the real frames of ../shared/data (see seek_quality.py).
Starting from `reference`, each row switches on one repair of `fixed`
(cumulatively), then `fixed` with `refine=True` is shown for completeness,
and `fixed` followed by the Python prototype of the free-space re-check
(`reference.freespace.refit`, docs/seeker-fidelity.md). Cells are recall at BEV IoU 0.5 / 3D IoU 0.5 /
3D IoU 0.25.

    python benches/seek_ablation.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

import fnp
from fnp.seeker import SeekerConfig, with_gt2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import seek_quality as q  # noqa: E402

GROUPS = {
    "KITTI Car": ["Car"],
    "KITTI Ped": ["Pedestrian"],
    "KITTI Cyc": ["Cyclist"],
    "nuScenes all": list(fnp.seeker.NUSCENES_ANCHORS),
}


def steps() -> list[tuple[str, SeekerConfig]]:
    """The cumulative configurations from `reference` to `fixed`, then `fixed + refine`."""
    r, f = with_gt2d(SeekerConfig.reference()), with_gt2d(SeekerConfig.fixed())
    out = [("reference", r)]
    c = replace(r, headings=f.headings)
    out.append(("+ 12 headings in [0, pi)", c))
    c = replace(c, scales=f.scales)
    out.append(("+ 4 scales [0.957, 1.2]", c))
    c = replace(c, projection="clip")
    out.append(("+ near-plane clipping", c))
    c = replace(c, height_mode="ground")
    out.append(("+ ground height, road returns out", c))
    c = replace(c, depth_quantiles=f.depth_quantiles, depth_steps=f.depth_steps)
    out.append(("+ depth window q0-q50, 20 steps", c))
    c = replace(c, max_range=f.max_range, depth_range=f.depth_range)
    out.append(("+ 70 m range (fixed without free space)", c))
    c = replace(c, free_space_weight=f.free_space_weight, free_space_core=f.free_space_core,
                free_space_quantile=f.free_space_quantile)
    out.append(("+ free-space re-ranking", c))
    c = replace(c, ground_plane=f.ground_plane)
    out.append(("+ ground capped by the sweep's plane", c))
    c = replace(c, recenter=f.recenter)
    out.append(("+ thin boxes re-centred on their returns", c))
    c = replace(c, fit=f.fit)
    out.append(("+ the fitting stage", c))
    c = replace(c, density_pseudo_count=f.density_pseudo_count)
    out.append(("+ the density weighed by its returns (= fixed)", c))
    assert c == f, "the cumulative steps must end at the fixed preset"
    out.append(("fixed + refine", replace(f, refine=True)))
    return out


def runs() -> list[tuple[str, Callable[..., fnp.SeekResult]]]:
    """Every row's seeker: the steps, then `fixed` + the free-space re-check."""
    from reference.freespace import refit

    out: list[tuple[str, Callable[..., fnp.SeekResult]]] = [
        (name, lambda cfg=cfg, **kw: fnp.seek(config=cfg, **kw)) for name, cfg in steps()]
    f = with_gt2d(SeekerConfig.fixed())
    out.append(("fixed + Python refit (prototype)",
                lambda **kw: refit(fnp.seek(config=f, **kw), kw["points"], kw["calib"], f)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=q.DEFAULT_DATA, help="the shared data folder")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}", file=sys.stderr)
        return 2
    cases = q.kitti_cases(args.data) + q.nuscenes_cases(args.data)
    print("| configuration | " + " | ".join(GROUPS) + " |")
    print("|---|" + "---|" * len(GROUPS))
    for name, fn in runs():
        per: dict[str, list[tuple[float, float]]] = {}
        for c in cases:
            m = q.score_case(fn(**c["kw"]), c["gt"])
            for i, cls in enumerate(c["classes"]):
                per.setdefault(cls, []).append((m["bev"][i], m["iou3"][i]))
        cells = []
        for cl in GROUPS.values():
            a = np.array([x for c in cl for x in per.get(c, [])])
            bev5, d5, d25 = np.mean(a[:, 0] >= 0.5), np.mean(a[:, 1] >= 0.5), np.mean(a[:, 1] >= 0.25)
            cells.append(f"{bev5:.2f} / {d5:.2f} / {d25:.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
