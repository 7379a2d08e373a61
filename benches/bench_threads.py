"""One vs two threads, back to back: the seek of bench_kernels.py without the interleaving.

    python benches/bench_threads.py [--seconds 1.0] [--rounds 3]

bench_kernels.py interleaves numpy, fnp-1t and fnp-2t calls, so fnp's pool is woken right
after a long single-threaded numpy call; on this VM an idle worker (and the second vCPU)
takes long enough to come back that its 1t / 2t column understates the scaling. Here the
thread count is fixed for a loop of ``--seconds`` per cell (after one untimed call), the
cells alternate 1t, 2t, 1t, 2t ... for ``--rounds`` rounds in one process, and the table
gives the median time per call of each cell kind.
"""

from __future__ import annotations

import argparse
import statistics
import time

import bench_kernels as bk  # sets the numpy thread variables and finds perf_reference

import fnp


def per_call(f, seconds: float) -> float:
    f()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        f()
        n += 1
    return (time.perf_counter() - t0) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    sp = bk.pr.SeekParams()
    print("| workload | 1 thread ms | 2 threads ms | speed-up |\n|---|---:|---:|---:|")
    for name in ("nusc10", "nusc1", "kitti"):
        fr = bk.frame(name)
        times: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(a.rounds):
            for t in (1, 2):
                fnp.set_num_threads(t)
                times[t].append(per_call(lambda fr=fr: bk.fnp_seek(fr, sp), a.seconds))
        t1, t2 = (statistics.median(times[t]) * 1e3 for t in (1, 2))
        print(f"| seek {name} | {t1:.2f} | {t2:.2f} | {t1 / t2:.2f}x |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
