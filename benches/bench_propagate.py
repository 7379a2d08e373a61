"""Time the Remote Propagator on a synthetic 120k-point frame.

Run:  python benches/bench_propagate.py [--points 120000] [--pastes 10] [--repeats 200]

The frame: 120k points (x, y, z, intensity, time; float32) on a ground plane
at z = -1.8 m out to 54 m, 30 scene boxes; a bank of 3 classes x 60 objects of
~200 points each. Prints the median wall time of `fnp.simulate.propagate`
(fixed and reference presets) over the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from fnp import _core
from fnp.memory import BankConfig, MemoryBank, Source
from fnp.simulate import PropagatorConfig, propagate


def make_frame(rng: np.random.Generator, n: int, n_boxes: int) -> tuple[np.ndarray, np.ndarray]:
    r = 3.0 + 51.0 * np.sqrt(rng.random(n))
    a = rng.uniform(-np.pi, np.pi, n)
    pts = np.empty((n, 5), dtype=np.float32)
    pts[:, 0] = r * np.cos(a)
    pts[:, 1] = r * np.sin(a)
    pts[:, 2] = -1.8 + 0.05 * rng.standard_normal(n)
    pts[:, 3] = rng.random(n)
    pts[:, 4] = rng.random(n) * 0.5
    rb = rng.uniform(5, 50, n_boxes)
    ab = rng.uniform(-np.pi, np.pi, n_boxes)
    boxes = np.stack(
        [
            rb * np.cos(ab),
            rb * np.sin(ab),
            np.full(n_boxes, -1.0),
            rng.uniform(3.5, 5.0, n_boxes),
            rng.uniform(1.6, 2.0, n_boxes),
            rng.uniform(1.4, 1.8, n_boxes),
            rng.uniform(-np.pi, np.pi, n_boxes),
        ],
        axis=1,
    )
    return pts, boxes


def make_bank(rng: np.random.Generator, per_class: int = 60, n_pts: int = 200) -> MemoryBank:
    bank = MemoryBank(BankConfig.fixed())
    for label in (1, 2, 3):
        for i in range(per_class):
            box = np.array([10.0 + i * 0.5, 5.0 * label, -1.0, 1.0, 0.8, 1.2, 0.3])
            local = (rng.random((n_pts, 3)) - 0.5) * box[3:6] * 0.95
            pts = np.concatenate([local, rng.random((n_pts, 2))], axis=1).astype(np.float32)
            c, s = np.cos(box[6]), np.sin(box[6])
            world = pts.copy()
            world[:, 0] = c * pts[:, 0] - s * pts[:, 1] + box[0]
            world[:, 1] = s * pts[:, 0] + c * pts[:, 1] + box[1]
            world[:, 2] = pts[:, 2] + box[2]
            bank.admit(world, box[None], [label], [rng.random()], Source.DETECTOR, f"f{i}")
    return bank


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=120_000)
    ap.add_argument("--pastes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    pts, boxes = make_frame(rng, args.points, 30)
    bank = make_bank(rng)
    cmd = (
        f"python benches/bench_propagate.py --points {args.points} "
        f"--pastes {args.pastes} --repeats {args.repeats}"
    )
    for name, cfg in (
        ("fixed", PropagatorConfig.fixed()),
        ("reference", PropagatorConfig.reference()),
    ):
        from dataclasses import replace

        cfg = replace(cfg, paste=replace(cfg.paste, n_paste=args.pastes))
        gen = np.random.default_rng(1)
        for _ in range(10):  # warm-up (thread pool, caches)
            propagate(pts, boxes, bank, gen, cfg)
        times = []
        pasted = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = propagate(pts, boxes, bank, gen, cfg)
            times.append(time.perf_counter() - t0)
            pasted.append(len(res.boxes))
        med = statistics.median(times) * 1e3
        print(
            f"propagate[{name}]: {args.points} points, {args.pastes} paste attempts "
            f"({statistics.mean(pasted):.1f} pasted on average): median {med:.2f} ms "
            f"over {args.repeats} repeats ({_core.num_threads()} threads, {_core.simd_isa()})"
        )
    print(f"reproduce: {cmd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
