"""Baselines I and II beside Find n' Propagate, in the form of the paper's Table 1.

    python benches/topdown_table.py --out DIR [--frames 32] [--epochs 3] [--rounds 2]
        [--kitti ../shared/data/kitti/avod [--only-kitti]] [--vlm-model CLIP_DIR] [--markdown table.md]

Runs (each one ``fnp train`` process; a run already finished in ``DIR`` is not rerun):

* ``td-sim``: ``--method topdown-selftrain`` on synthetic nuScenes-like frames (Setting 1,
  the ``quick`` preset on a 51.2 m square grid with a small network, ``--frames``
  training frames, 12 validation frames), the simulated open-vocabulary 2D detector as
  the region scorer (``--vlm detections``): the base detector trained ``--epochs``
  epochs, then ``--rounds`` rounds of one epoch. Its ``topdown.json`` gives the rows
  Base (the detector alone), Top-down Projection with and without fusion, and Top-down
  Self-train (the last detector alone).
* ``fnp-sim``: the full method on the same frames and network, ``epochs + rounds``
  epochs with ``--epochs`` of warm-up, so both see the same number of epochs.
* with ``--kitti``: ``td-kitti`` (``topdown-selftrain``, ``--preset smoke``, ``--vlm
  clip`` with ``--vlm-model``; without it a tiny random-weight CLIP is written to
  ``DIR/tiny-clip``; ``--epochs`` epochs, then ``--rounds`` rounds of one epoch) and
  ``fnp-kitti`` (the full method, ``--preset smoke``, ``epochs + rounds`` epochs, the
  seeker on the label_2 2D boxes of the novel classes). ``--only-kitti`` skips the
  synthetic runs. The KITTI folders hold no validation
  split: these rows are measured on the training frames.

With a random-weight CLIP the KITTI top-down rows measure the pipeline, not CLIP. Metrics
are `fnp.train.evaluate`'s (nuScenes-style centre-distance AP; AP_B / AP_N over the base /
novel classes; AR_N), in percent.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SMALL = ["detector.point_cloud_range=[-25.6,-25.6,-5.0,25.6,25.6,3.0]", "detector.voxel_size=[0.4,0.4]",
         "detector.backbone_channels=[16,32,64]", "detector.neck_channels=32", "detector.head_channels=16"]


def fnp_train(out: Path, args: list[str], sets: list[str]) -> float:
    cmd = [sys.executable, "-m", "fnp", "train", *args, "--out", str(out)]
    for s in [*sets, "progress=false"]:
        cmd += ["--set", s]
    t = time.time()
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".log"), "w") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)
    return time.time() - t


def own_metrics(run: Path, kitti: str) -> dict[str, Any]:
    """The full method's KITTI run evaluates nothing itself (``smoke``): its detector on
    the training frames, with the function the loop evaluates with."""
    from fnp.frames import KittiSource
    from fnp.train import TrainConfig, evaluate, load_model

    cfg = TrainConfig.from_json(json.loads((run / "config.json").read_text()))
    src = KittiSource(kitti, novel=cfg.detector.novel)
    return evaluate(load_model(run / "ckpt.pt"), src, cfg, "cpu")  # type: ignore[arg-type]


def row(name: str, m: dict[str, Any], novel: list[str]) -> str:
    rr = m["novel_recall_by_range"]["recall"]
    per = ", ".join(f"{c} {100 * m['per_class_ap'].get(c, 0.0):.1f}" for c in novel)
    return (f"| {name} | {100 * m['AP_B']:.1f} | {100 * m['AP_N']:.1f} | {100 * m['mAP']:.1f} | "
            f"{100 * m['AR_N']:.1f} | {' / '.join(f'{100 * x:.1f}' for x in rr)} | {per} |")


def table(td: Path, fnp_metrics: dict[str, Any], source: str) -> list[str]:
    rec = json.loads((td / "topdown.json").read_text())
    novel = json.loads((td / "base" / "config.json").read_text())["detector"]["novel"]
    vlm = rec["vlm"]
    out = [f"| {source}: method | AP_B | AP_N | mAP | AR_N | novel recall 0-20 / 20-40 / 40+ m | novel AP |",
           "|---|---:|---:|---:|---:|---|---|",
           row("Base (base-only detector)", rec["base_detector_metrics"], novel)]
    for tag, m in rec["baseline1"].items():
        out.append(row(f"I: Top-down Projection, {tag}", m, novel))
    out.append(row(f"II: Top-down Self-train, {vlm}{'-f' if rec['fusion'] else ''}, {rec['rounds']} rounds",
                   rec["detector_metrics"], novel))
    out.append(row("Find n' Propagate", fnp_metrics, novel))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--epochs", type=int, default=3,
                    help="base-detector epochs (= the full method's warm-up)")
    ap.add_argument("--rounds", type=int, default=2, help="self-training rounds of one epoch")
    ap.add_argument("--kitti", help="a KITTI folder for the real-data rows")
    ap.add_argument("--only-kitti", action="store_true", help="skip the synthetic rows")
    ap.add_argument("--vlm-model", help="CLIP folder for the KITTI rows (default: a tiny random one)")
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args()
    o = a.out
    sim = ["--preset", "quick"]
    sets = [f"train_seeds=[0,{a.frames}]", "val_seeds=[100000,100012]", "log_every=0", *SMALL]
    wall: dict[str, float] = {}
    td = ["--method", "topdown-selftrain", "--rounds", str(a.rounds), "--round-epochs", "1"]
    total = a.epochs + a.rounds
    lines: list[str] = []
    if not a.only_kitti:
        if not (o / "td-sim" / "topdown.json").exists():
            wall["td-sim"] = fnp_train(o / "td-sim", [*sim, *td],
                                       [*sets, f"epochs={a.epochs}", "eval_every=0"])
        if not (o / "fnp-sim" / "metrics.jsonl").exists():
            full = [*sets, f"epochs={total}", f"warmup_epochs={a.epochs}", f"eval_every={total}"]
            wall["fnp-sim"] = fnp_train(o / "fnp-sim", sim, full)
        fm = json.loads((o / "fnp-sim" / "metrics.jsonl").read_text().splitlines()[-1])
        lines = table(o / "td-sim", fm, "synthetic, Setting 1")
    if a.kitti:
        clip = a.vlm_model
        if clip is None:
            from fnp.baselines.topdown import save_random_clip

            clip = str(o / "tiny-clip")
            if not Path(clip).is_dir():
                save_random_clip(clip, ["car", "pedestrian", "cyclist"])
        kd = ["--data", f"kitti:{a.kitti}", "--preset", "smoke"]
        if not (o / "td-kitti" / "topdown.json").exists():
            wall["td-kitti"] = fnp_train(o / "td-kitti", [*kd, *td, "--vlm", "clip", "--vlm-model", clip],
                                         [f"epochs={a.epochs}"])
        if not (o / "fnp-kitti" / "ckpt.pt").exists():
            wall["fnp-kitti"] = fnp_train(o / "fnp-kitti", kd,
                                          [f"epochs={total}", f"warmup_epochs={a.epochs}"])
        fk = own_metrics(o / "fnp-kitti", a.kitti)
        lines += ["", *table(o / "td-kitti", fk, "KITTI (training frames)")]
    if wall:
        lines += ["", "wall s: " + ", ".join(f"{k} {v:.0f}" for k, v in wall.items())]
    text = "\n".join(lines)
    print(text)
    if a.markdown:
        a.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
