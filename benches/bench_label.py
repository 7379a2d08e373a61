"""Dataset labelling from disk vs the in-memory seek, and peak memory vs frame count.

    python benches/bench_label.py [--rounds 10] [--frames 480] [--big 160]
    python benches/bench_label.py --vs CHECKOUT [--rounds 8] [--frames 480]

Frames: the 16 labelled KITTI frames of ``../shared/data`` (avod, Complex-YOLOv3,
Kazuki-Hara), put in one temporary KITTI folder as symlinks; bigger sets
repeat them (symlinked copies under new ids) to ``--frames`` (throughput) and
``--big`` (memory) frames. The 2D
detections are each frame's label boxes (DontCare and Misc left out) with score
0.9, written as an fnp JSON Lines file, so both sides seek exactly the same
boxes with the default preset.

* **in memory**: every frame loaded beforehand (`fnp.data.kitti.load_frame`);
  timed: seeking them with the same preset (2D filters included), nothing else,
  in two ways, measured side by side each round: `fnp.seek` one frame after
  another, and `fnp.seek_frames` with 2 frames in flight on the Rust pool (the
  way ``fnp seek`` runs them). The reference is the faster of the two by its
  median over the rounds, so the pipelining that ``fnp seek`` does cannot
  flatter the ratio; the ratio to one-by-one `fnp.seek` is printed too.
* **from disk**: ``fnp seek DIR --dets DETS --out OUT`` into a fresh ``OUT``, in
  the same process (``fnp.cli.main``): reading the detections, every point
  cloud, calib and PNG header, seeking, writing the result and side files and
  the final file-system sync. Frames are read ahead on a thread and each search
  runs on the Rust pool while the main thread writes the previous frame.

The two run alternately (order swapped every round), ``--rounds`` times, on
``--frames`` frames. A run has ~20 ms of fixed costs besides its frames
(argument parsing, listing the folder, the settings file, the final sync; the
detection file scales with the frames): 5 % of a 160-frame run, 1.5 % of a
480-frame one, nothing on a real split of 3712 frames, so the default is 480
(``--frames 160`` shows the short run). The reported ratio is the median of
the per-round ratios disk fps / memory fps (neighbouring runs see the same load
of this shared machine), and the ratio of the best runs (the least disturbed
ones) is given too. Peak RSS: ``fnp seek`` on 16 and on ``--big`` frames, each
in a fresh process (``VmHWM`` of /proc/self/status).

``--vs CHECKOUT`` compares instead ``fnp seek`` of this checkout with that of
another one (e.g. ``git worktree add /tmp/old <commit>``, with its ``_core``
built into ``/tmp/old/python/fnp``): each run is a fresh process with that
checkout's ``python/`` on ``PYTHONPATH`` that times only ``fnp.cli.main`` (after
one warm call), alternating, into a fresh ``OUT``; it prints the median of the
per-round ratios new / other.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import fnp  # noqa: E402
from fnp import cli  # noqa: E402
from fnp.data import kitti  # noqa: E402
from fnp.seeker import SeekerConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "kitti"
SOURCES = [
    (DATA / "avod" / "training", "velodyne"),
    (DATA / "Complex-YOLOv3" / "training", "velodyne"),
    (DATA / "Kazuki-Hara_kitti" / "training", "velodyne_in_image"),
]


def machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        model = "unknown CPU"
    return f"{model}, {os.cpu_count()} CPUs"


def build(folder: Path, n: int) -> tuple[Path, Path]:
    """A KITTI folder of ``n`` frames (symlinks; the 16 shared frames repeated) and its
    detections file."""
    base = []
    for split, velo in SOURCES:
        for calib in sorted((split / "calib").glob("*.txt")):
            base.append((split, velo, calib.stem))
    root = folder / "training"
    for sub in ("calib", "image_2", "velodyne", "label_2"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    items = []
    from fnp.detections import ImageDetections, write_jsonl

    for k in range(n):
        split, velo, fid = base[k % len(base)]
        new = f"{k:06d}"
        for sub, src_name, ext in (("calib", "calib", "txt"), ("image_2", "image_2", "png"),
                                   ("velodyne", velo, "bin"), ("label_2", "label_2", "txt")):
            dst = root / sub / f"{new}.{ext}"
            if not dst.exists():
                dst.symlink_to(split / src_name / f"{fid}.{ext}")
        lab = kitti.read_labels(root / "label_2" / f"{new}.txt", None)
        keep = [i for i, name in enumerate(lab.names) if name not in ("DontCare", "Misc")]
        w, h = kitti.image_size(root / "image_2" / f"{new}.png")
        items.append(ImageDetections(new, "image_2", lab.boxes2d[keep], np.full(len(keep), 0.9),
                                     [lab.names[i] for i in keep], w, h))
    dets = folder / "dets.jsonl"
    write_jsonl(dets, items)
    return folder, dets


_LOADED: dict[Path, list[tuple[Any, ...]]] = {}


def in_memory_fps(folder: Path, dets_path: Path, workers: int = 1) -> float:
    """Frames/s of seeking the frames held in memory: `fnp.seek` one frame after another
    (``workers=1``), or `fnp.seek_frames` with ``workers`` frames in flight (as
    ``fnp seek --inflight`` runs them). The frames are loaded once per folder."""
    from fnp.detections import load

    cfg = SeekerConfig.fixed()
    if folder not in _LOADED:
        dets = load(dets_path)
        jobs = []
        for fid in kitti.list_frames(folder):
            fr = kitti.load_frame(folder, fid)
            d = dets.get(fid, "image_2")
            jobs.append((fr.points, d.boxes.astype(np.float32), fr.calib, d.labels,
                         d.scores.astype(np.float32)))
        _LOADED.clear()  # one folder's frames at a time
        _LOADED[folder] = jobs
    jobs = _LOADED[folder]
    fnp.seek(*jobs[0][:3], labels=jobs[0][3], scores=jobs[0][4], config=cfg)  # warm
    if workers > 1:
        keys = ("points", "boxes2d", "calib", "labels", "scores")
        frames = [dict(zip(keys, job, strict=True)) for job in jobs]
        t0 = time.perf_counter()
        fnp.seek_frames(frames, config=cfg, workers=workers)
        return len(jobs) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for pts, b2, cal, labels, scores in jobs:
        fnp.seek(pts, b2, cal, labels=labels, scores=scores, config=cfg)
    return len(jobs) / (time.perf_counter() - t0)


def from_disk_fps(folder: Path, dets_path: Path, out: Path) -> float:
    """``fnp seek`` into a fresh ``out`` (a labelling run writes new files; the
    folder of an earlier round is removed first, outside the timing)."""
    import contextlib
    import io
    import shutil

    n = len(kitti.list_frames(folder))
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = cli.main(["seek", str(folder), "--dets", str(dets_path), "--out", str(out)])
    if rc != 0:
        raise SystemExit(f"fnp seek failed with {rc}")
    return n / (time.perf_counter() - t0)


def peak_rss_mb(folder: Path, dets_path: Path, out: Path) -> float:
    code = (
        "import sys, contextlib, io\n"
        "from fnp import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        f"    rc = cli.main(['seek', {str(folder)!r}, '--dets', {str(dets_path)!r}, '--out', {str(out)!r},"
        " '--overwrite'])\n"
        # VmHWM: this process's own peak (ru_maxrss would include the parent's RSS at fork time)
        "hwm = next(ln for ln in open('/proc/self/status') if ln.startswith('VmHWM'))\n"
        "print(hwm.split()[1], rc)\n"
    )
    # the fnp this process imported (a checkout with its _core built, or site-packages)
    env = {**os.environ, "PYTHONPATH": str(Path(fnp.__file__).resolve().parents[1])}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    kb, rc = r.stdout.split()
    if rc != "0":
        raise SystemExit(f"fnp seek failed: {r.stderr}")
    return int(kb) / 1024


_TIMED_RUN = r"""
import contextlib, io, shutil, sys, time
from fnp import cli
folder, dets, out = sys.argv[1:4]
args = ["seek", folder, "--dets", dets, "--out", out]
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    cli.main(args + ["--frames", "000000"])  # warm: the commands' own imports
shutil.rmtree(out, ignore_errors=True)
t0 = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    rc = cli.main(args)
print(time.perf_counter() - t0, rc)
"""


def checkout_fps(checkout: Path, folder: Path, dets_path: Path, out: Path) -> float:
    """``fnp seek`` frames/s of the fnp in ``checkout/python``, in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(checkout / "python")}
    r = subprocess.run([sys.executable, "-c", _TIMED_RUN, str(folder), str(dets_path), str(out)],
                       env=env, capture_output=True, text=True)
    if r.returncode != 0 or len(r.stdout.split()) != 2 or r.stdout.split()[1] != "0":
        raise SystemExit(f"fnp seek of {checkout} failed: {r.stderr.strip()[-500:]}")
    return len(kitti.list_frames(folder)) / float(r.stdout.split()[0])


def versus(other: Path, rounds: int, frames: int) -> int:
    with tempfile.TemporaryDirectory(prefix="fnp-bench-label-") as tmp:
        t = Path(tmp)
        folder, dets = build(t / "many", frames)
        got: dict[str, list[float]] = {"this": [], "other": []}
        for r in range(rounds):
            for name in ("this", "other") if r % 2 == 0 else ("other", "this"):
                got[name].append(checkout_fps(ROOT if name == "this" else other, folder, dets, t / "out"))
    ratios = [a / b for a, b in zip(got["this"], got["other"], strict=True)]
    print(f"machine: {machine()}; {frames} frames, {rounds} rounds")
    print(f"this checkout {statistics.median(got['this']):.1f} frames/s, {other}: "
          f"{statistics.median(got['other']):.1f} frames/s")
    print(f"this / other: median {statistics.median(ratios):.2f} (rounds "
          + ", ".join(f"{x:.2f}" for x in ratios) + ")")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--frames", type=int, default=480, help="frames of the throughput runs")
    ap.add_argument("--big", type=int, default=160, help="frames of the second peak-RSS run")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers here")
    ap.add_argument("--vs", type=Path, metavar="CHECKOUT",
                    help="compare fnp seek with that of another fnp checkout (its _core built in place)")
    a = ap.parse_args()
    if not DATA.is_dir():
        print(f"bench_label: needs the shared KITTI frames at {DATA}", file=sys.stderr)
        return 2
    if a.vs is not None:
        return versus(a.vs.resolve(), a.rounds, a.frames)
    with tempfile.TemporaryDirectory(prefix="fnp-bench-label-") as tmp:
        t = Path(tmp)
        small, small_dets = build(t / "small", 16)
        big, big_dets = build(t / "big", a.big)
        many, many_dets = build(t / "many", a.frames)
        from_disk_fps(many, many_dets, t / "out_many")  # warm: first imports (tqdm...) and page cache
        seq, flight, disk = [], [], []
        for r in range(a.rounds):
            if r % 2:  # alternate the order: a drift of the machine's load favours neither
                disk.append(from_disk_fps(many, many_dets, t / "out_many"))
                flight.append(in_memory_fps(many, many_dets, workers=2))
                seq.append(in_memory_fps(many, many_dets))
            else:
                seq.append(in_memory_fps(many, many_dets))
                flight.append(in_memory_fps(many, many_dets, workers=2))
                disk.append(from_disk_fps(many, many_dets, t / "out_many"))
        rss_small = peak_rss_mb(small, small_dets, t / "rss_small")
        rss_big = peak_rss_mb(big, big_dets, t / "rss_big")
        lines = many_dets.read_text().splitlines()
        n_boxes = sum(len(json.loads(ln)["labels"]) for ln in lines if ln.strip())
    # the reference: the faster way to seek frames in memory, chosen by its median over
    # the rounds (taking the faster of the two within each round would favour the
    # luckier measurement on a noisy machine), then paired with disk round by round
    two = statistics.median(flight) >= statistics.median(seq)
    mem = flight if two else seq
    ratios = [d / m for d, m in zip(disk, mem, strict=True)]
    res = {
        "machine": machine(),
        "fnp_threads": fnp.num_threads(),
        "frames": a.frames,
        "boxes_2d": n_boxes,
        "reference": "fnp.seek_frames, 2 in flight" if two else "fnp.seek one by one",
        "in_memory_fps_median": statistics.median(mem),
        "in_memory_one_by_one_fps_median": statistics.median(seq),
        "in_memory_two_in_flight_fps_median": statistics.median(flight),
        "from_disk_fps_median": statistics.median(disk),
        "ratio_disk_over_memory_median": statistics.median(ratios),
        "ratio_of_medians": statistics.median(disk) / statistics.median(mem),
        "ratio_disk_over_one_by_one_median": statistics.median(
            [d / m for d, m in zip(disk, seq, strict=True)]),
        "ratio_best_disk_over_best_memory": max(disk) / max(mem),
        "in_memory_fps_best": max(mem),
        "from_disk_fps_best": max(disk),
        "ratios": ratios,
        "one_by_one": seq,
        "two_in_flight": flight,
        "from_disk": disk,
        "peak_rss_mb_16": rss_small,
        f"peak_rss_mb_{a.big}": rss_big,
        "rss_growth_mb": rss_big - rss_small,
        "self_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    print(f"machine: {res['machine']}, fnp threads {res['fnp_threads']}; "
          f"{a.frames} frames, {n_boxes} 2D boxes")
    print(f"in memory : one by one {res['in_memory_one_by_one_fps_median']:.2f}, 2 in flight "
          f"{res['in_memory_two_in_flight_fps_median']:.2f} frames/s (medians of {a.rounds}); "
          f"reference: {res['reference']}")
    print(f"from disk : {res['from_disk_fps_median']:.2f} frames/s")
    print(f"ratio disk / reference: median of rounds {res['ratio_disk_over_memory_median']:.3f} (rounds: "
          + ", ".join(f"{r:.3f}" for r in ratios)
          + f"), of medians {res['ratio_of_medians']:.3f}  goal >= 0.8")
    print(f"ratio disk / one by one: median of rounds {res['ratio_disk_over_one_by_one_median']:.3f}")
    print(f"best runs: in memory {max(mem):.2f}, from disk {max(disk):.2f} frames/s, "
          f"ratio {max(disk) / max(mem):.3f}")
    print(f"load average (1, 5, 15 min): {os.getloadavg()}")
    print(f"peak RSS fnp seek: 16 frames {rss_small:.1f} MB, {a.big} frames {rss_big:.1f} MB "
          f"(growth {rss_big - rss_small:+.1f} MB)")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
