"""sha256 of every output that a behaviour-preserving refactor must leave unchanged.

    PYTHONPATH=python python scripts/output_hashes.py [--data ../shared/data] [--skip-train]

Prints one ``name  sha256`` row per output (a table to diff before / after a change):

* ``seek/<source>/<frame>/<preset>/t<threads>``: every field of the `fnp.SeekResult` of
  the label 2D boxes (GT2D protocol) of every shared real KITTI frame
  (``kitti/*/training``; frames without an ``image_2`` file at 1242x376) and of the nuScenes
  keyframe (``nuscenes/mmdetection3d``), presets ``fixed`` and ``reference``, at 1 and 2
  threads (`fnp.set_num_threads`);
* ``cli/seek-*/<file>``: the files of ``fnp seek`` output folders (KITTI frames
  000000-000008 of ``avod`` with label boxes, the same frames with a detections file made
  from the labels, and the nuScenes keyframe);
* ``cli/export-*``: ``fnp export`` of the label-box folder to openpcdet / mmdet3d / kitti;
* ``cli/relabel-*``: two ``fnp relabel`` rounds (predictions = the detections folder);
* ``frames/*``: the pseudo-labels that `fnp.frames.KittiSource` / `NuScenesSource` read
  from those folders;
* ``cli/eval-*``: ``fnp eval --json`` of the detections folder against ``label_2``;
* ``cli/train/*``: a tiny synthetic ``fnp train`` (deterministic, CPU, fixed seed): every
  tensor of the checkpoint's model state, and its metrics.

Files whose bytes hold a time (``bank.npz``: zip member dates) are hashed by content.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import fnp
from fnp.data import kitti
from fnp.data.infos import read_nuscenes_infos
from fnp.data.nuscenes import CLASSES as NUSC_CLASSES
from fnp.data.nuscenes import load_sample
from fnp.seeker import SeekerConfig, with_gt2d

REPO = Path(__file__).resolve().parent.parent
SEEK_FRAMES = [f"{i:06d}" for i in range(9)]


def h(obj: Any) -> str:
    """sha256 of an array (dtype, shape, bytes), bytes, or anything JSON can write."""
    d = hashlib.sha256()
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        d.update(f"{a.dtype.str}{a.shape}".encode())
        d.update(a.tobytes())
    elif isinstance(obj, bytes):
        d.update(obj)
    else:
        d.update(json.dumps(obj, sort_keys=True, default=str).encode())
    return d.hexdigest()


def h_tree(obj: Any) -> str:
    """sha256 of nested dicts / lists of tensors, arrays and plain values."""
    import torch

    if isinstance(obj, torch.Tensor):
        return h(obj.detach().cpu().numpy())
    if isinstance(obj, np.ndarray):
        return h(obj)
    if isinstance(obj, dict):
        return h([[str(k), h_tree(v)] for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))])
    if isinstance(obj, list | tuple):
        return h([h_tree(v) for v in obj])
    return h(obj)


def h_result(res: Any) -> str:
    d = hashlib.sha256()
    for k, v in sorted(res.to_dict().items()):
        d.update(k.encode())
        d.update(h(v).encode())
    return d.hexdigest()


def rows_seek(data: Path) -> list[tuple[str, str]]:
    rows = []
    presets = {"fixed": with_gt2d(SeekerConfig.fixed()), "reference": with_gt2d(SeekerConfig.reference())}
    inputs: list[tuple[str, dict[str, Any]]] = []
    for split in sorted(data.glob("kitti/*/training")):
        for fid in kitti.list_frames(split):
            if not (split / "label_2" / f"{fid}.txt").is_file():
                continue
            wh = None if (split / "image_2" / f"{fid}.png").is_file() else (1242, 376)
            fr = kitti.load_frame(split, fid, image_wh=wh)
            lab = fr.labels
            assert lab is not None
            keep = [i for i, n in enumerate(lab.names) if n in presets["fixed"].anchors]
            kw = {"points": fr.points, "boxes2d": lab.boxes2d[keep].reshape(-1, 4), "calib": fr.calib,
                  "labels": [lab.names[i] for i in keep]}
            inputs.append((f"{split.parent.name}/{fid}", kw))
    for info in sorted(data.glob("nuscenes/mmdetection3d/*.json")):
        for s in read_nuscenes_infos(info):
            fr, _ = load_sample(s)
            cb = fr.cam_boxes
            sel = [j for j, c in enumerate(cb.labels.tolist()) if c >= 0]
            kw = {"points": fr.points, "boxes2d": cb.boxes2d[sel].reshape(-1, 4), "calib": fr.cameras,
                  "labels": [NUSC_CLASSES[int(cb.labels[j])] for j in sel], "cameras": cb.camera[sel]}
            inputs.append((f"nuscenes/{s.token}", kw))
    for threads in (1, 2):
        fnp.set_num_threads(threads)
        for name, kw in inputs:
            for preset, cfg in presets.items():
                rows.append((f"seek/{name}/{preset}/t{threads}", h_result(fnp.seek(config=cfg, **kw))))
    fnp.set_num_threads(2)
    return rows


def fnp_cli(*args: str, cwd: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(Path(fnp.__file__).resolve().parents[1]))  # this fnp
    r = subprocess.run([sys.executable, "-m", "fnp", *args], cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"fnp {' '.join(args)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")


def rows_dir(name: str, d: Path, base: Path) -> list[tuple[str, str]]:
    rows = []
    for p in sorted(x for x in d.rglob("*") if x.is_file()):
        rel = p.relative_to(d).as_posix()
        if p.suffix == ".npz":
            with np.load(p) as z:
                val = h({k: h(z[k]) for k in sorted(z.files)})
        elif p.name == "seek_run.json":
            # the temporary folder's path is not an output (nor, in folders of fnp before
            # content hashes, the detections file's mtime)
            doc = json.loads(p.read_text())
            if doc.get("dets"):
                doc["dets"] = {k: v for k, v in doc["dets"].items() if k != "mtime_ns"}
                if "path" in doc["dets"]:
                    doc["dets"]["path"] = Path(doc["dets"]["path"]).name
            val = h(doc)
        elif p.suffix == ".json" and p.name == "relabel_state.json":
            doc = json.loads(p.read_text())
            doc["seeker_labels"] = Path(doc["seeker_labels"]).name
            val = h(doc)
        else:
            val = h(p.read_bytes().replace(str(base).encode(), b"<TMP>"))
        rows.append((f"cli/{name}/{rel}", val))
    return rows


def make_dets(split: Path, out: Path) -> None:
    """A detections file from the labels: every non-DontCare row, score 0.95 - 0.1 * (row % 6)."""
    lines = []
    for fid in SEEK_FRAMES:
        lab = kitti.read_labels(split / "label_2" / f"{fid}.txt", None)
        w, hgt = kitti.image_size(split / "image_2" / f"{fid}.png")
        keep = [i for i, n in enumerate(lab.names) if n != "DontCare"]
        lines.append(json.dumps({
            "frame": fid, "camera": "image_2", "width": w, "height": hgt,
            "boxes": lab.boxes2d[keep].tolist(), "scores": [0.95 - 0.1 * (i % 6) for i in keep],
            "labels": [lab.names[i] for i in keep]}))
    out.write_text("\n".join(lines) + "\n")


def rows_frames(data: Path, seek_lab: Path, seek_dets: Path, seek_nusc: Path) -> list[tuple[str, str]]:
    from fnp.frames import KittiSource, NuScenesSource

    rows = []
    root = data / "kitti/avod"
    for name, d in (("labels", seek_lab), ("dets", seek_dets)):
        src = KittiSource(root, frames=SEEK_FRAMES, novel=("Pedestrian", "Cyclist", "Car"), pseudo="files",
                          pseudo_dir=d)
        for i in range(len(src)):
            lab = src.labels(i)
            rows.append((f"frames/kitti-{name}/{lab.frame_id}",
                         h([h(lab.gt.boxes), lab.gt.names, h(lab.num_points), h(lab.pseudo.boxes),
                            lab.pseudo.names, h(lab.pseudo.scores)])))
    info = next(iter(sorted(data.glob("nuscenes/mmdetection3d/*.json"))))
    src2 = NuScenesSource(info, novel=tuple(NUSC_CLASSES), pseudo="files", pseudo_dir=seek_nusc)
    for i in range(len(src2)):
        lab = src2.labels(i)
        rows.append((f"frames/nuscenes/{lab.frame_id}",
                     h([h(lab.gt.boxes), lab.gt.names, h(lab.pseudo.boxes), lab.pseudo.names,
                        h(lab.pseudo.scores)])))
    return rows


def rows_cli(data: Path, tmp: Path) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    root = data / "kitti/avod"
    split = root / "training"
    lab_dir, dets_dir, nusc_dir = tmp / "seek-labels", tmp / "seek-dets", tmp / "seek-nusc"
    fnp_cli("seek", str(root), "--frames", *SEEK_FRAMES, "--gt2d", "--out", str(lab_dir), cwd=tmp)
    rows += rows_dir("seek-labels", lab_dir, tmp)
    make_dets(split, tmp / "dets.jsonl")
    fnp_cli("seek", str(root), "--frames", *SEEK_FRAMES, "--dets", str(tmp / "dets.jsonl"),
            "--skip-missing", "--out", str(dets_dir), cwd=tmp)
    rows += rows_dir("seek-dets", dets_dir, tmp)
    info = next(iter(sorted(data.glob("nuscenes/mmdetection3d/*.json"))))
    fnp_cli("seek", "--nuscenes", str(info), "--out", str(nusc_dir), cwd=tmp)
    rows += rows_dir("seek-nusc", nusc_dir, tmp)
    fnp_cli("seek", "--nuscenes", str(info), "--preset", "reference", "--out", str(tmp / "seek-nusc-ref"),
            cwd=tmp)
    rows += rows_dir("seek-nusc-ref", tmp / "seek-nusc-ref", tmp)

    ex = tmp / "export"
    opcd = data / "kitti/OpenPCDet/kitti_infos_train.pkl"
    mmd = data / "kitti/mmdetection3d/000008.pkl"
    fnp_cli("export", str(lab_dir), "--format", "openpcdet", "--infos", str(opcd), "--novel", "Pedestrian",
            "Cyclist", "--out", str(ex / "opcd/infos_fnp.pkl"), cwd=tmp)
    fnp_cli("export", str(dets_dir), "--format", "mmdet3d", "--infos", str(mmd), "--novel", "Pedestrian",
            "Cyclist", "--out", str(ex / "mmdet3d/infos_fnp.pkl"), cwd=tmp)
    fnp_cli("export", str(lab_dir), "--format", "kitti", "--infos", str(opcd), "--novel", "Pedestrian",
            "Cyclist", "--out", str(ex / "kitti"), cwd=tmp)
    for sub in ("opcd", "mmdet3d", "kitti"):
        for p in sorted(x for x in (ex / sub).rglob("*") if x.is_file()):
            if p.suffix == ".pkl":
                with p.open("rb") as f:
                    val = h(repr(pickle.load(f)).replace(str(tmp), "<TMP>"))  # noqa: S301 (our own file)
            else:
                val = h(p.read_bytes())
            rows.append((f"cli/export-{sub}/{p.relative_to(ex / sub).as_posix()}", val))

    fnp_cli("relabel", "--data", f"kitti:{root}", "--frames", *SEEK_FRAMES, "--predictions", str(dets_dir),
            "--pseudo-labels", str(lab_dir), "--out", str(tmp / "r1"), cwd=tmp)
    fnp_cli("relabel", "--data", f"kitti:{root}", "--frames", *SEEK_FRAMES, "--predictions", str(dets_dir),
            "--pseudo-labels", str(tmp / "r1"), "--out", str(tmp / "r2"), "--base-precision", "none", cwd=tmp)
    fnp_cli("relabel", "--data", f"kitti:{root}", "--frames", *SEEK_FRAMES, "--predictions", str(dets_dir),
            "--pseudo-labels", str(tmp / "r1"), "--out", str(tmp / "r2ref"), "--preset", "reference", cwd=tmp)
    for r in ("r1", "r2", "r2ref"):
        rows += rows_dir(f"relabel-{r}", tmp / r, tmp)

    fnp_cli("eval", str(dets_dir), str(split), "--frames", *SEEK_FRAMES, "--json", str(tmp / "eval.json"),
            cwd=tmp)
    rows.append(("cli/eval-kitti/eval.json", h((tmp / "eval.json").read_bytes())))
    fnp_cli("eval", str(lab_dir), str(split), "--frames", *SEEK_FRAMES, "--overlaps", "loose", "--json",
            str(tmp / "eval-loose.json"), cwd=tmp)
    rows.append(("cli/eval-kitti/eval-loose.json", h((tmp / "eval-loose.json").read_bytes())))
    rows += rows_frames(data, lab_dir, dets_dir, nusc_dir)
    return rows


TRAIN_SETS = ["train_seeds=[0,4]", "val_seeds=[100000,100002]", "epochs=3", "warmup_epochs=1",
              "deterministic=true", "device=\"cpu\"", "num_workers=0", "batch_size=2", "progress=false",
              "eval_every=3", "bank_capacity=8", "base_precision=null",
              "detector.pfn_channels=8", "detector.backbone_channels=[8,16,16]",
              "detector.backbone_layers=[1,1,1]", "detector.neck_channels=8", "detector.head_channels=8"]


def rows_train(tmp: Path) -> list[tuple[str, str]]:
    import torch

    rows = []
    run = tmp / "train"
    args = ["train", "--preset", "quick", "--out", str(run)]
    for s in TRAIN_SETS:
        args += ["--set", s]
    fnp_cli(*args, cwd=tmp)
    ck = torch.load(run / "ckpt.pt", map_location="cpu", weights_only=True)
    for k in sorted(ck["model"]):
        rows.append((f"cli/train/model/{k}", h(ck["model"][k].detach().cpu().numpy())))
    for k in sorted(ck):
        if k == "state":  # its history has the epochs' durations (``epoch_s``, ``eval_s``)
            st = dict(ck[k])
            st["history"] = [{a: b for a, b in e.items() if not a.endswith("_s")} for e in st["history"]]
            rows.append((f"cli/train/ckpt/{k}", h_tree(st)))
        elif k != "model":
            rows.append((f"cli/train/ckpt/{k}", h_tree(ck[k])))
    config = (run / "config.json").read_bytes().replace(str(tmp).encode(), b"")
    rows.append(("cli/train/config.json", h(config)))
    metrics = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines() if ln.strip()]
    for m in metrics:
        for k in [k for k in m if "time" in k or k.endswith("_s")]:
            m.pop(k)
    rows.append(("cli/train/metrics.jsonl", h(metrics)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared/data"))
    ap.add_argument("--skip-train", action="store_true")
    args = ap.parse_args()
    data = Path(args.data)
    rows = rows_seek(data)
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        rows += rows_cli(data, tmp)
        if not args.skip_train:
            rows += rows_train(tmp)
    width = max(len(n) for n, _ in rows)
    for n, v in rows:
        print(f"{n:<{width}}  {v}")
    print(f"{'TOTAL (' + str(len(rows)) + ' rows)':<{width}}  {h(rows)}")


if __name__ == "__main__":
    main()
