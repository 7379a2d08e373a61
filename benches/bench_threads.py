"""One vs two threads, in paired blocks: the seek of bench_kernels.py without the interleaving.

    python benches/bench_threads.py [--rounds 40] [--block 0.1]

bench_kernels.py interleaves numpy, fnp-1t and fnp-2t calls, so fnp's pool is woken right
after a long single-threaded numpy call; on this VM an idle worker (and the second vCPU)
takes long enough to come back that its 1t / 2t column understates the scaling.

Here each round times one block of back-to-back calls (about ``--block`` seconds, after one
untimed call) at 1 thread and one at 2 threads, next to each other, in alternating order
(1t 2t, 2t 1t, ...). The machine is shared and its speed drifts over seconds, so a pair of
neighbouring blocks sees the same machine; the table gives the median time per call of each
thread count and the median and quartiles of the per-round ratios 1t / 2t.
"""

from __future__ import annotations

import argparse
import statistics
import time

import bench_kernels as bk  # sets the numpy thread variables and imports benches/reference

import fnp


def block(f, n: int) -> float:
    """Seconds per call of ``n`` back-to-back calls (after one untimed call)."""
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--block", type=float, default=0.1, help="seconds per timed block")
    a = ap.parse_args()
    sp = bk.pr.SeekParams()
    print(
        "| workload | 1 thread ms | 2 threads ms | speed-up (median of rounds) | quartiles |\n"
        "|---|---:|---:|---:|---|"
    )
    for name in ("nusc10", "nusc1", "kitti"):
        fr = bk.frame(name)

        def f(fr=fr):
            return bk.fnp_seek(fr, sp)

        fnp.set_num_threads(1)
        n = max(3, round(a.block / block(f, 5)))
        times: dict[int, list[float]] = {1: [], 2: []}
        for r in range(a.rounds):
            for t in (1, 2) if r % 2 == 0 else (2, 1):
                fnp.set_num_threads(t)
                times[t].append(block(f, n))
        ratios = sorted(t1 / t2 for t1, t2 in zip(times[1], times[2], strict=True))
        q1, med, q3 = statistics.quantiles(ratios, n=4)
        t1, t2 = (statistics.median(times[t]) * 1e3 for t in (1, 2))
        print(f"| seek {name} | {t1:.2f} | {t2:.2f} | {med:.2f}x | {q1:.2f}-{q3:.2f}x |", flush=True)
    fnp.set_num_threads(0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
