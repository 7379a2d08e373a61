"""Does data loading keep up with training? DataLoader frames/s vs train steps/s.

    python benches/bench_train.py [--data kitti:DIR] [--passes 3] [--steps 12] [--workers 2]
        [--threads 2] [--device cpu]

Both halves use what ``fnp train --data kitti:DIR --preset quick`` builds (the
`quick` detector with the KITTI classes and range):

* loading: `fnp.train.TrainDataset` over the real KITTI frames of the folder
  (read from disk in the workers, FOV crop), with GT sampling of base classes
  (database built from the same frames), the seeker's novel pseudo-labels
  (``fnp seek`` output, made first in a temporary folder), the Remote Propagator
  pasting memory-bank objects (the bank filled with those pseudo-labels, as
  after the first relabelling) and global augmentation; ``--workers``
  DataLoader workers, batch 2, ``--passes`` epochs over the frames. Reported:
  frames/s from the first batch on (workers started) and including the worker
  start-up of every epoch (workers are re-forked each epoch in ``fnp train``).
* training: optimiser steps/s (forward, loss, backward, AdamW + one-cycle step)
  of the quick model on pre-built batches of the same dataset, after one
  warm-up step, ``--threads`` torch threads.

The two are measured one after the other in the same process; the ratio
``loader frames/s / train steps/s`` is the figure of merit (>= 3 means the
loader could feed three times the optimiser's step rate; one step eats
``batch_size`` frames, so ``loader frames/s / (steps/s x 2)`` is also printed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    root = Path(__file__).resolve().parents[1]
    default = root.parent / "shared" / "data" / "kitti" / "avod"
    ap.add_argument("--data", default=f"kitti:{os.environ.get('FNP_KITTI', default)}")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args()

    import torch
    from torch.utils.data import DataLoader

    from fnp.cli import main as fnp_main
    from fnp.commands.train import config_from_args
    from fnp.detector import PillarCenterNet
    from fnp.memory import MemoryBank
    from fnp.train import TrainDataset, build_gt_database, make_source, round_frames
    from fnp.train import collate_batch as collate

    kitti_dir = a.data.partition(":")[2]
    tmp = Path(tempfile.mkdtemp(prefix="fnp_bench_train_"))
    seek = tmp / "seek"
    with open(os.devnull, "w") as null:
        old, sys.stdout = sys.stdout, null
        try:
            fnp_main(["seek", kitti_dir, "--out", str(seek)])
        finally:
            sys.stdout = old
    sets = [f"num_workers={a.workers}", "progress=false", "gt_sampling=true"]
    cfg = config_from_args(None, "quick", sets, data=a.data, pseudo_labels=str(seek))
    torch.set_num_threads(a.threads)
    src = make_source(cfg, "train")
    assert src is not None
    rounds = round_frames(src, cfg.detector)
    t = time.perf_counter()
    db = build_gt_database(src, rounds, cfg.gt_min_points)
    t_db = time.perf_counter() - t
    ds = TrainDataset(src, rounds, cfg, db)
    from fnp.selftrain import seed_labels

    ds.labels = seed_labels(rounds)
    bank = MemoryBank(cfg.bank_config())
    for i, lab in enumerate(ds.labels):
        bank.admit(src.frame(i).points, lab.boxes, lab.labels, lab.scores, lab.source, src.frame_id(i))
    ds.bank, ds.simulate = bank, True

    # -- loading ---------------------------------------------------------------
    n_frames = 0
    pasted = sampled = 0
    t_all = t_steady = 0.0
    for ep in range(a.passes):
        ds.epoch_seed = ep
        loader = DataLoader(ds, batch_size=cfg.batch_size, shuffle=False, num_workers=a.workers,
                            collate_fn=collate, drop_last=True)
        t0 = time.perf_counter()
        t1 = None
        k = 0
        for b in loader:
            if t1 is None:
                t1 = time.perf_counter()
            else:
                k += b["batch_size"]
            n_frames += b["batch_size"]
            pasted += b["n_pasted"]
        t_end = time.perf_counter()
        t_all += t_end - t0
        t_steady += t_end - (t1 or t_end)
        sampled += k
    load_fps_all = n_frames / t_all
    load_fps = sampled / t_steady if t_steady > 0 else float("nan")

    # -- training steps --------------------------------------------------------
    batches = [collate([ds[(2 * j + q) % len(ds)] for q in range(cfg.batch_size)]) for j in range(4)]
    dev = torch.device(a.device)
    model = PillarCenterNet(cfg.detector).to(dev).train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=a.steps + 2)

    def step(b: dict) -> None:
        out = model(b["points"].to(dev), b["batch_size"])
        loss, _ = model.loss(out, {k: v.to(dev) for k, v in b["targets"].items()})
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()

    step(batches[0])
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    for j in range(a.steps):
        step(batches[j % len(batches)])
    if dev.type == "cuda":
        torch.cuda.synchronize()
    steps_s = a.steps / (time.perf_counter() - t)

    res = {
        "machine": cpu_name(), "cpus": os.cpu_count(), "torch": torch.__version__, "device": a.device,
        "torch_threads": a.threads, "workers": a.workers, "frames": len(src),
        "points_per_frame": float(np.mean([len(src.frame(i).points) for i in range(len(src))])),
        "gt_database": db.class_counts(), "gt_database_s": round(t_db, 2), "bank": len(bank),
        "pasted_per_frame": pasted / max(n_frames, 1),
        "grid": list(cfg.detector.grid_size), "batch_size": cfg.batch_size,
        "loader_frames_s": round(load_fps, 2), "loader_frames_s_with_startup": round(load_fps_all, 2),
        "train_steps_s": round(steps_s, 3),
        "ratio_frames_per_step": round(load_fps / steps_s, 2),
        "ratio_with_startup": round(load_fps_all / steps_s, 2),
        "ratio_frames_per_consumed_frame": round(load_fps / (steps_s * cfg.batch_size), 2),
    }
    print(json.dumps(res, indent=1))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
