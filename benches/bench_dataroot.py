"""Reading a nuScenes devkit dataroot: the tables are read once for any number of scenes.

    python benches/bench_dataroot.py [--scenes N] [--samples K] [--repeat R]

against the installed fnp (or a checkout's, with ``PYTHONPATH=python`` where its ``_core`` is built).

A synthetic dataroot of N scenes x K keyframes (`fnp.sim.nuscenes_dataroot.write_dataroot`,
in a temporary folder), then: the table reads (count and time) of ``Dataroot(root)``, of
`fnp.data.devkit.read_samples` for one scene and for all N, and of `fnp.data.make_infos`'
mmdetection3d infos of all N. Prints one markdown line per case (medians of R runs); the table
files opened are counted, so "each table once" is a number, not a timing. The real
``../shared/data/nuscenes/scene-0523`` is added when present.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fnp.data import devkit, make_infos
from fnp.sim.nuscenes_dataroot import write_dataroot

SCENE = Path(__file__).resolve().parents[2] / "shared" / "data" / "nuscenes" / "scene-0523"


def timed(fn: Callable[[], Any], repeat: int) -> tuple[float, int, Any]:
    """(median seconds, table files opened per run, last result)."""
    real = devkit._read_json
    opened: list[str] = []

    def counting(path: Path) -> Any:
        opened.append(path.name)
        return real(path)

    devkit._read_json = counting  # type: ignore[assignment]
    try:
        times, out = [], None
        for _ in range(repeat):
            opened.clear()
            t0 = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times), len(opened), out
    finally:
        devkit._read_json = real  # type: ignore[assignment]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ds = write_dataroot(Path(tmp) / "root", n_scenes=a.scenes, samples_per_scene=a.samples, seed=0,
                            write_info=False, images=False)
        roots = [("synthetic", ds.root)] + ([("scene-0523", SCENE)] if SCENE.is_dir() else [])
        print("| dataroot | case | keyframes | table files opened | median ms |")
        print("|---|---|---:|---:|---:|")
        for label, root in roots:
            names = devkit.Dataroot(root).scene_names
            cases: list[tuple[str, Callable[[], Any]]] = [
                ("Dataroot(root)", lambda root=root: devkit.Dataroot(root)),
                ("read_samples, 1 scene",
                 lambda root=root, first=names[:1]: devkit.read_samples(root, scenes=first)),
                (f"read_samples, all {len(names)} scenes", lambda root=root: devkit.read_samples(root)),
                ("make_infos mmdet3d, all scenes",
                 lambda root=root: make_infos.nuscenes_mmdet3d_infos(root)["data_list"]),
            ]
            for case, fn in cases:
                sec, opened, out = timed(fn, a.repeat)
                n = len(out) if isinstance(out, list) else len(out.sample_tokens())
                print(f"| {label} | {case} | {n} | {opened} | {1e3 * sec:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
