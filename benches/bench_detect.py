"""Images per second of the 2D detection pipeline: decoding alone, the model alone, both overlapped.

    python benches/bench_detect.py [--family owlv2] [--image-size 256] [--rounds 5]
                                   [--threads 1] [--workers 1] [--processes]

On the real images of ``../shared/data`` (the 13 KITTI ``image_2`` PNGs, 2 frames per
batch, and the six nuScenes cameras of the sample, one batch), with a tiny
randomly initialised detector of ``--family`` (`fnp.detect2d.save_random_detector`; no
weights are downloaded), on the CPU:

* **decode**: `Preprocessor` (PNG / JPEG decode + the model's image processor) over every
  batch, on the main thread;
* **model**: `Detector2D.detect_batch` (forward + output mapping, thresholds, NMS) over
  the same batches, prepared beforehand;
* **pipeline**: `Detector2D.run`, which prepares the next batches on ``--workers``
  threads (or DataLoader processes with ``--processes``) while the model runs.

Rounds are interleaved (decode, model, pipeline, decode, ...) and the table gives
medians. The goal is pipeline >= 0.8 x min(decode, model): the slower stage sets the
pace once the other is hidden behind it. ``--image-size`` sets the tiny model's input
side (OWL) or shortest edge (Grounding DINO), which moves the balance between the stages.
The machine (``lscpu``), the load average and the machine's *parallel capacity*
(`parallel_capacity`, measured between rounds: 2.0 = two free cores) are printed with
the table, because overlap can only show where a second core is free; "cores
busy" is this process's CPU seconds per wall second (worker processes not included), so
a pipeline near 2 with threads overlaps, and values well under 1 mean other jobs held
the cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return platform.processor() or "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def parallel_capacity(seconds: float = 1.0) -> float:
    """How much faster two independent CPU jobs (a torch matmul loop and a scipy blur
    loop, the two stages' kind of work) finish on two threads than one after the other:
    2.0 when two cores are free, 1.0 or less when other jobs hold them. Overlap can only
    pay when this is well above 1."""
    import threading

    import numpy as np
    import torch
    from scipy import ndimage

    x = torch.randn(384, 384)
    img = np.random.default_rng(0).random((900, 900), dtype=np.float32)

    def mm(n: int) -> None:
        for _ in range(n):
            x @ x

    def blur(n: int) -> None:
        for _ in range(n):
            ndimage.gaussian_filter(img, 2.0)

    t0 = time.perf_counter()
    mm(5)
    per_mm = (time.perf_counter() - t0) / 5
    t0 = time.perf_counter()
    blur(2)
    per_blur = (time.perf_counter() - t0) / 2
    n_mm, n_blur = max(1, round(seconds / 2 / per_mm)), max(1, round(seconds / 2 / per_blur))
    t0 = time.perf_counter()
    mm(n_mm)
    blur(n_blur)
    serial = time.perf_counter() - t0
    th = threading.Thread(target=blur, args=(n_blur,))
    t0 = time.perf_counter()
    th.start()
    mm(n_mm)
    th.join()
    return serial / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="owlv2", choices=("owlvit", "owlv2", "grounding-dino"))
    ap.add_argument("--image-size", type=int, default=960)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads for the model")
    ap.add_argument("--workers", type=int, default=1, help="preprocessing threads / processes")
    ap.add_argument("--processes", action="store_true", help="DataLoader worker processes")
    a = ap.parse_args()
    if not DATA.is_dir():
        print(f"bench_detect: real images not found at {DATA}", file=sys.stderr)
        return 2

    import torch

    from fnp.detect2d import DetectConfig, Detector2D, Vocabulary, save_random_detector
    from fnp.detections import ImageCatalog

    torch.set_num_threads(a.threads)
    kitti = ImageCatalog.kitti(DATA / "kitti" / "avod")
    nusc = ImageCatalog.nuscenes(DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl")
    frames = kitti.frames()
    batches = [[kitti.refs[(f, "image_2")] for f in frames[i : i + 2]] for i in range(0, len(frames), 2)]
    batches += [[nusc.refs[(t, c)] for c in nusc.cameras(t)] for t in nusc.frames()]
    n_images = sum(len(b) for b in batches)
    vocab = Vocabulary.for_classes(["car", "pedestrian", "cyclist", "traffic_cone", "barrier", "truck"])

    with tempfile.TemporaryDirectory() as tmp:
        words = [p for ps in vocab.prompts.values() for p in ps]
        path = save_random_detector(a.family, Path(tmp) / a.family, words, image_size=a.image_size)
        cfg = DetectConfig(threshold=0.05, workers=a.workers, processes=a.processes)
        det = Detector2D(path, vocab, cfg)
        prepared = [det.preprocessor(b) for b in batches]  # warm-up and the model's inputs
        for pb in prepared:
            det.detect_batch(pb)

        def decode() -> None:
            for b in batches:
                det.preprocessor(b)

        def model() -> None:
            for pb in prepared:
                det.detect_batch(pb)

        def pipeline() -> None:
            for _ in det.run(batches):
                pass

        times: dict[str, list[float]] = {"decode": [], "model": [], "pipeline": []}
        cpu: dict[str, list[float]] = {k: [] for k in times}
        fns = {"decode": decode, "model": model, "pipeline": pipeline}
        load0 = os.getloadavg()[0]
        capacity = [parallel_capacity()]
        for _ in range(a.rounds):
            for name, f in fns.items():
                t0, c0 = time.perf_counter(), time.process_time()
                f()
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)  # all threads of this process
            capacity.append(parallel_capacity())
        load1 = os.getloadavg()[0]

    rate = {k: n_images / statistics.median(v) for k, v in times.items()}
    slower = min(rate["decode"], rate["model"])
    ratio = rate["pipeline"] / slower
    mode = f"{a.workers} {'process' if a.processes else 'thread'}(s)"
    print(f"bench_detect: {a.family}, input {a.image_size}, {n_images} real images in {len(batches)} "
          f"batches, torch threads {a.threads}, preprocessing {mode}, {a.rounds} rounds")
    print(f"machine: {cpu_name()}, {os.cpu_count()} CPUs, load average {load0:.1f} -> {load1:.1f}, "
          f"parallel capacity {statistics.median(capacity):.2f} (min {min(capacity):.2f}, 2 = two free "
          "cores)")
    print(
        "| stage | images/s | s per round (median) | CPU s per round | cores busy |\n"
        "|---|---:|---:|---:|---:|"
    )
    for k in ("decode", "model", "pipeline"):
        w, c = statistics.median(times[k]), statistics.median(cpu[k])
        print(f"| {k} | {rate[k]:.2f} | {w:.3f} | {c:.3f} | {c / w:.2f} |")
    serial = 1 / (1 / rate["decode"] + 1 / rate["model"])  # the rate with no overlap at all
    print(f"pipeline / min(decode, model) = {ratio:.2f} (goal >= 0.8); "
          f"pipeline / no-overlap rate = {rate['pipeline'] / serial:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
