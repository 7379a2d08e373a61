"""The self-training ablation of benches/train_results.md (the paper's Table 1 / 5 form).

    python benches/train_ablation.py --out /tmp/fnp_ablation [--frames 160] [--epochs 10]
        [--rows base seeker st geo full ref] [--set KEY=JSON ...] [--markdown table.md]

Rows, all on synthetic nuScenes-like frames, Setting 1, the `quick` preset sized by
``--frames`` / ``--epochs`` (``--set`` adds `fnp train` overrides to every row):

* ``base``: base-only detector (base GT, no novel labels): a fresh run;
* ``seeker``: seeker labels for the novel classes, no self-training;
* ``st``: + self-training (relabelling every epoch after the warm-up), no simulators;
* ``geo``: + geometry simulator (copy-paste from the memory bank);
* ``full``: + density simulator (the full method);
* ``ref``: the full method with the ``reference`` presets (the authors' code: seeker,
  bank reset every epoch, one-sided heading noise, p_drop 0.5, EMA threshold only): a
  fresh run;
* ``gts``: the full method with GT sampling of the base classes (the "GT Sampling" row of
  the paper's Table 5): a fresh run (GT sampling acts from the first epoch).

``seeker``, ``st``, ``geo`` and ``full`` share their first ``warmup_epochs`` epochs (seeker labels only; the
options that differ act only after the warm-up), so they are trained once (``warm``,
stopped after the warm-up's last step, which leaves the checkpoint of the warm-up's end)
and each row resumes from a copy of that checkpoint. A resumed run is the run it would
have been uninterrupted (tests/test_train.py checks exact resume).

Each row is one ``fnp train`` process (its log in ``OUT/<row>/train.log``); the table
reads the last line of ``OUT/<row>/metrics.jsonl``. Rows already finished in ``OUT`` are
not rerun. The wall time column is each process's own (the warm-up is counted once, in
its own line).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROWS = {
    "base": ("base-only detector (base GT, no novel labels)", ["novel_labels=none", "self_train=false"]),
    "seeker": ("seeker labels, no self-training", ["self_train=false"]),
    "st": ("self-training, no simulators", ["geometry_sim=false", "density_sim=false"]),
    "geo": ("+ geometry simulator", ["density_sim=false"]),
    "full": ("+ density simulator (full method)", []),
    "ref": ("full method, `reference` presets", ["preset=reference", "base_precision=null"]),
    "gts": ("full method + GT sampling of base classes", ["gt_sampling=true"]),
}
FRESH = ("base", "ref", "gts")  # rows that do not share the warm-up


def fnp_train(out: Path, sets: list[str], resume: bool) -> float:
    cmd = [sys.executable, "-m", "fnp", "train", "--preset", "quick", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    if resume:
        # the rows change options that act only after the shared warm-up: a deliberate
        # config change on resume, which fnp train refuses without --force
        cmd += ["--resume", "--force"]
    t = time.time()
    with open(out.with_suffix(".stdout"), "w") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)
    return time.time() - t


def finished(d: Path, epochs: int) -> bool:
    m = d / "metrics.jsonl"
    return m.exists() and any(json.loads(ln)["epoch"] == epochs - 1 for ln in m.read_text().splitlines())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=160, help="training frames (seeds 0..N-1)")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3, help="warm-up epochs")
    ap.add_argument("--rows", nargs="+", choices=list(ROWS), default=list(ROWS)[:5])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON")
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    common = [f"train_seeds=[0,{a.frames}]", f"epochs={a.epochs}", f"warmup_epochs={a.warmup}",
              f"cache_dir={a.out / 'cache'}", "progress=false", *a.set]
    # steps per epoch = frames // batch_size (2, the preset's, unless --set changes it)
    bs = next((int(s.split("=", 1)[1]) for s in a.set if s.startswith("batch_size=")), 2)
    warm_steps = a.warmup * (a.frames // bs)
    wall: dict[str, float] = {}
    warm = a.out / "warm"
    if any(r not in FRESH for r in a.rows) and not (warm / "ckpt.pt").exists():
        warm.mkdir(exist_ok=True)
        print(f"warm-up: {a.warmup} epochs", flush=True)
        wall["warm"] = fnp_train(warm, [*common, f"stop_after_steps={warm_steps + 1}"], resume=False)
    for r in a.rows:
        d = a.out / r
        if finished(d, a.epochs):
            continue
        print(f"row {r}: {ROWS[r][0]}", flush=True)
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir()
        if r not in FRESH:
            shutil.copy(warm / "ckpt.pt", d / "ckpt.pt")
        wall[r] = fnp_train(d, [*common, *ROWS[r][1]], resume=r not in FRESH)
    lines = ["| row | AP_B | AP_N | AR_N (IoU 0.3/0.5/0.7) | novel recall 0-20 m | 20-40 m | 40 m+ | "
             "novel AP per class | wall s |", "|---|---:|---:|---|---:|---:|---:|---|---:|"]
    for r in a.rows:
        m = json.loads((a.out / r / "metrics.jsonl").read_text().splitlines()[-1])
        rr = m["novel_recall_by_range"]
        at = "/".join(f"{100 * x:.1f}" for x in m["AR_N_at"])
        rec = " | ".join(f"{100 * x:.1f} ({n})" for x, n in zip(rr["recall"], rr["num_gt"], strict=True))
        novel = json.loads((a.out / r / "config.json").read_text())["detector"]["novel"]
        per = ", ".join(f"{c} {100 * m['per_class_ap'].get(c, 0.0):.1f}" for c in novel)
        w = f"{wall[r]:.0f}" if r in wall else "-"
        lines.append(f"| {ROWS[r][0]} | {100 * m['AP_B']:.1f} | {100 * m['AP_N']:.1f} | "
                     f"{100 * m['AR_N']:.1f} ({at}) | {rec} | {per} | {w} |")
    if "warm" in wall:
        lines.append(f"\nshared warm-up ({a.warmup} epochs): {wall['warm']:.0f} s")
    text = "\n".join(lines)
    print(text)
    if a.markdown:
        a.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
