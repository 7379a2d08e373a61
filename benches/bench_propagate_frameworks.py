"""Per-frame cost of the Remote Propagator transform vs the framework's own GT sampling.

Run:  python benches/bench_propagate_frameworks.py [--repeats 30] [--pastes 10]
      .venv-mmdet3d/bin/python benches/bench_propagate_frameworks.py   (adds mmdet3d's ObjectSample)

Frames: the shared KITTI frames 000000-000009 (full velodyne scans, ~120k points, 4 channels).
Objects: the ground-truth Car / Pedestrian / Cyclist of those frames with >= 5 points, in
both an fnp bank (`fnp.MemoryBank`, admitted as BASE_GT) and a GT database (points relative
to the box's bottom centre, as mmdetection3d's ``create_gt_database`` writes them). Each
frame asks for ``--pastes`` objects either way (GT sampling: ``--pastes`` split over the
three classes as ``sample_groups``).

Timed per frame, median over the repeats, side by side in one run:

* ``fnp``: `fnp.integrations.mmdet3d.RemotePropagate.apply` on an mmdetection3d-style
  results dict (the stand-in structures of tests/framework_standins.py in the main env,
  the real ``LiDARPoints`` / ``LiDARInstance3DBoxes`` in .venv-mmdet3d);
* ``gt-sampling reference``: mmdetection3d's ObjectSample + DataBaseSampler algorithm
  written out in numpy here (BatchSampler order, the BEV-corner collision test of
  ``box_collision_test`` as a separating-axis test, ``points_in_rbbox`` removal by the 6
  faces of each box, points concatenated), database points in memory;
* ``mmdet3d ObjectSample`` (only where mmdet3d is importable): the real transform with its
  DataBaseSampler on a database written to a temporary folder (it reads each sampled
  object's ``.bin`` file per paste, as in training).

The printed ratios are time / time of the fnp transform on the same frames. The machine
is said at the top of the output.
"""

from __future__ import annotations

import argparse
import os
import pickle
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.data import kitti
from fnp.integrations.mmdet3d import RemotePropagate

REPO = Path(__file__).resolve().parents[1]
TRAINING = REPO.parent / "shared" / "data" / "kitti" / "avod" / "training"
CLASSES = ["Car", "Pedestrian", "Cyclist"]
FRAMES = [f"{i:06d}" for i in range(10)]


def load_frames() -> list[dict[str, Any]]:
    out = []
    for fid in FRAMES:
        calib = kitti.read_calib(TRAINING / "calib" / f"{fid}.txt")
        lab = kitti.read_labels(TRAINING / "label_2" / f"{fid}.txt", calib)
        keep = [i for i in range(len(lab.names)) if lab.has_3d[i]]
        pts = np.fromfile(TRAINING / "velodyne" / f"{fid}.bin", np.float32).reshape(-1, 4)
        boxes = np.asarray(lab.boxes, np.float64)[keep].reshape(-1, 7)
        out.append({"fid": fid, "points": pts, "boxes": boxes, "names": [lab.names[i] for i in keep]})
    return out


def build_objects(frames: list[dict[str, Any]]) -> tuple[fnp.MemoryBank, dict[str, list[dict[str, Any]]]]:
    bank = fnp.MemoryBank(fnp.BankConfig.fixed(range(3), capacity=1000))
    db: dict[str, list[dict[str, Any]]] = {c: [] for c in CLASSES}
    for f in frames:
        k = [i for i, n in enumerate(f["names"]) if n in CLASSES]
        boxes = f["boxes"][k]
        labels = [CLASSES.index(f["names"][i]) for i in k]
        bank.admit(f["points"], boxes, labels, np.ones(len(k)), fnp.Source.BASE_GT, f["fid"])
        offs, idx = fnp.points_in_boxes_indices(f["points"], boxes)
        for j, i in enumerate(k):
            inside = f["points"][idx[offs[j]:offs[j + 1]]].copy()
            if len(inside) < 5:
                continue
            bottom = boxes[j].copy()
            bottom[2] -= bottom[5] / 2
            inside[:, :3] -= bottom[:3].astype(np.float32)
            db[f["names"][i]].append({"name": f["names"][i], "box3d_lidar": bottom.astype(np.float32),
                                      "points": inside, "num_points_in_gt": len(inside), "difficulty": 0,
                                      "path": f"{f['fid']}_{f['names'][i]}_{j}.bin", "group_id": j})
    return bank, db


# ---------------------------------------------------------------------------------------------
# the GT-sampling reference: mmdetection3d's DataBaseSampler.sample_all + ObjectSample in numpy


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(M, 7+) -> (M, 4, 2) BEV corners (center_to_corner_box2d)."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    hx, hy = boxes[:, 3] / 2, boxes[:, 4] / 2
    loc = np.stack([np.stack([-hx, -hy], 1), np.stack([-hx, hy], 1), np.stack([hx, hy], 1),
                    np.stack([hx, -hy], 1)], axis=1)
    rot = np.stack([np.stack([c, -s], 1), np.stack([s, c], 1)], axis=1)  # (M, 2, 2)
    return np.einsum("mij,mkj->mki", rot, loc) + boxes[:, None, :2]


def _axes(poly: np.ndarray) -> np.ndarray:
    """(M, 4, 2) rectangles -> (M, 2, 2) the normals of two adjacent edges."""
    e = poly[:, 1:3] - poly[:, 0:2]
    return np.stack([-e[..., 1], e[..., 0]], axis=-1)


def _separated(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(Mp, Mq) bool: one of p[i]'s axes separates p[i] from q[j]."""
    ax = _axes(p)
    pp = np.einsum("mkd,mad->mak", p, ax)  # (Mp, 2, 4)
    qq = np.einsum("nkd,mad->mnak", q, ax)  # (Mp, Mq, 2, 4)
    sep = (pp.max(-1)[:, None] < qq.min(-1)) | (qq.max(-1) < pp.min(-1)[:, None])
    return sep.any(-1)


def collision_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Ma, 4, 2), (Mb, 4, 2) rectangles -> (Ma, Mb) bool: they intersect (separating axes)."""
    return ~(_separated(a, b) | _separated(b, a).T)


def points_in_rbbox(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, 3+), (M, 7) bottom-centre boxes -> (N, M) bool (box_np_ops.points_in_rbbox: each
    box's faces, origin (0.5, 0.5, 0))."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    dx = points[:, None, 0] - boxes[None, :, 0]
    dy = points[:, None, 1] - boxes[None, :, 1]
    dz = points[:, None, 2] - boxes[None, :, 2]
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    return (np.abs(lx) < boxes[:, 3] / 2) & (np.abs(ly) < boxes[:, 4] / 2) & (dz > 0) & (dz < boxes[:, 5])


class GTSamplingReference:
    def __init__(self, db: dict[str, list[dict[str, Any]]], sample_groups: dict[str, int],
                 rng: np.random.Generator) -> None:
        self.db, self.groups, self.rng = db, sample_groups, rng
        self.order = {c: rng.permutation(len(v)) for c, v in db.items()}
        self.pos = dict.fromkeys(db, 0)

    def _take(self, name: str, num: int) -> list[dict[str, Any]]:  # BatchSampler._sample
        idx, p, n = self.order[name], self.pos[name], len(self.db[name])
        if p + num >= n:
            ret = idx[p:].copy()
            self.order[name], self.pos[name] = self.rng.permutation(n), 0
        else:
            ret = idx[p:p + num]
            self.pos[name] = p + num
        return [self.db[name][i] for i in ret]

    def __call__(self, points: np.ndarray, gt_bottom: np.ndarray, gt_names: list[str]) -> tuple[Any, ...]:
        avoid = gt_bottom
        sampled: list[dict[str, Any]] = []
        for name, max_num in self.groups.items():
            num = max_num - sum(n == name for n in gt_names)
            if num <= 0 or not self.db[name]:
                continue
            cand = self._take(name, num)
            sp = np.stack([c["box3d_lidar"] for c in cand]).astype(np.float64)
            allb = bev_corners(np.concatenate([avoid, sp]))
            coll = collision_matrix(allb, allb)
            np.fill_diagonal(coll, False)
            m = avoid.shape[0]
            valid = []
            for i in range(m, m + len(cand)):
                if coll[i].any():
                    coll[i] = False
                    coll[:, i] = False
                else:
                    valid.append(cand[i - m])
            if valid:
                sampled += valid
                avoid = np.concatenate([avoid, np.stack([v["box3d_lidar"] for v in valid])])
        if not sampled:
            return points, gt_bottom
        boxes = np.stack([s["box3d_lidar"] for s in sampled]).astype(np.float64)
        s_pts = [s["points"].copy() for s in sampled]
        for p, s in zip(s_pts, sampled, strict=True):
            p[:, :3] += s["box3d_lidar"][:3]
        keep = ~points_in_rbbox(points, boxes).any(axis=1)
        return np.concatenate([np.concatenate(s_pts), points[keep]]), np.concatenate([gt_bottom, boxes])


# ---------------------------------------------------------------------------------------------


def median_ms(fn: Any, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--pastes", type=int, default=10)
    args = ap.parse_args()
    if not TRAINING.is_dir():
        print(f"the shared KITTI frames are not at {TRAINING}", file=sys.stderr)
        return 1
    real = False
    try:
        import torch
        from mmdet3d.structures import LiDARInstance3DBoxes, LiDARPoints
        real = True
    except ImportError:
        sys.path.insert(0, str(REPO / "tests"))
        from framework_standins import LiDARInstance3DBoxes, LiDARPoints  # type: ignore[no-redef]
    cpu = platform.processor() or platform.machine()
    print(f"machine: {os.cpu_count()} CPUs ({cpu}), fnp threads {fnp.num_threads()}, simd {fnp.simd_isa()}; "
          f"structures: {'mmdet3d (real)' if real else 'tests/framework_standins.py'}")
    frames = load_frames()
    bank, db = build_objects(frames)
    print(f"frames {len(frames)} (mean {np.mean([len(f['points']) for f in frames]):.0f} points), "
          f"objects {[len(db[c]) for c in CLASSES]} ({'/'.join(CLASSES)}), "
          f"pastes asked per frame {args.pastes}")
    groups = {c: args.pastes // 3 + (1 if i < args.pastes % 3 else 0) for i, c in enumerate(CLASSES)}
    t = RemotePropagate(bank=bank, bank_classes=CLASSES, classes=CLASSES, paste=dict(n_paste=args.pastes))
    ref = GTSamplingReference(db, groups, np.random.default_rng(0))
    rng = np.random.default_rng(0)

    def results_of(f: dict[str, Any]) -> dict[str, Any]:
        bottom = f["boxes"].copy()
        bottom[:, 2] -= bottom[:, 5] / 2
        return {"points": LiDARPoints(f["points"], points_dim=4),
                "gt_bboxes_3d": LiDARInstance3DBoxes(bottom.astype(np.float32)),
                "gt_labels_3d": np.array([CLASSES.index(n) if n in CLASSES else -1 for n in f["names"]])}

    rows = []
    pasted = {"fnp": [], "reference": []}
    for f in frames:
        made = [results_of(f) for _ in range(args.repeats)]
        it = iter(made)
        before = len(f["boxes"])
        out = t.apply(results_of(f), np.random.default_rng(1))
        pasted["fnp"].append(len(out["gt_bboxes_3d"]) - before)
        fnp_ms = median_ms(lambda it=it: t.apply(next(it), rng), args.repeats)
        bottom = f["boxes"].copy()
        bottom[:, 2] -= bottom[:, 5] / 2
        _, b = ref(f["points"], bottom, f["names"])
        pasted["reference"].append(len(b) - before)
        ref_ms = median_ms(lambda f=f, bottom=bottom: ref(f["points"], bottom, f["names"]), args.repeats)
        rows.append((f["fid"], fnp_ms, ref_ms))
    obj_ms = None
    if real:
        obj_ms = bench_object_sample(frames, db, groups, results_of, args.repeats, torch)
    print(f"\n{'frame':>8} {'fnp ms':>9} {'ref ms':>9} {'ref/fnp':>8}" + (f" {'ObjSmp ms':>10} {'/fnp':>6}"
                                                                         if obj_ms else ""))
    for i, (fid, a, b) in enumerate(rows):
        line = f"{fid:>8} {a:9.2f} {b:9.2f} {b / a:8.2f}"
        if obj_ms:
            line += f" {obj_ms[i]:10.2f} {obj_ms[i] / a:6.2f}"
        print(line)
    fa = statistics.median([r[1] for r in rows])
    fb = statistics.median([r[2] for r in rows])
    print(f"{'median':>8} {fa:9.2f} {fb:9.2f} {fb / fa:8.2f}" +
          (f" {statistics.median(obj_ms):10.2f} {statistics.median(obj_ms) / fa:6.2f}" if obj_ms else ""))
    print(f"objects pasted per frame (one draw): fnp {pasted['fnp']}, reference {pasted['reference']}")
    return 0


def bench_object_sample(frames: list[dict[str, Any]], db: dict[str, list[dict[str, Any]]],
                        groups: dict[str, int], results_of: Any, repeats: int, torch: Any) -> list[float]:
    """mmdetection3d's own ObjectSample on a database written to a temporary folder."""
    if not hasattr(np, "long"):
        # mmdet3d 1.4.0's DataBaseSampler writes dtype=np.long, which numpy 1.24-1.26 lack
        np.long = np.int64  # type: ignore[attr-defined]
    from mmdet3d.datasets.transforms import ObjectSample
    from mmengine.registry import init_default_scope

    init_default_scope("mmdet3d")
    tmp = Path(tempfile.mkdtemp(prefix="fnp-bench-db-"))
    infos: dict[str, list[dict[str, Any]]] = {}
    for name, objs in db.items():
        infos[name] = []
        for o in objs:
            o["points"].astype(np.float32).tofile(tmp / o["path"])
            infos[name].append({k: v for k, v in o.items() if k != "points"})
    with (tmp / "dbinfos.pkl").open("wb") as fh:
        pickle.dump(infos, fh)
    sampler = dict(data_root=str(tmp) + "/", info_path=str(tmp / "dbinfos.pkl"), rate=1.0,
                   prepare=dict(filter_by_difficulty=[-1], filter_by_min_points={c: 5 for c in CLASSES}),
                   classes=CLASSES, sample_groups=groups,
                   points_loader=dict(type="LoadPointsFromFile", coord_type="LIDAR", load_dim=4, use_dim=4))
    t = ObjectSample(db_sampler=sampler)
    out = []
    for f in frames:
        made = iter([results_of(f) for _ in range(repeats)])
        out.append(median_ms(lambda made=made: t.transform(next(made)), repeats))
    return out


if __name__ == "__main__":
    sys.exit(main())
