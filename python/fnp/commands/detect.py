"""``fnp detect``: run an open-vocabulary 2D detector over a dataset's camera images.

* ``fnp detect KITTI_DIR --model ID_OR_DIR --classes Car Pedestrian Cyclist --out DETS.jsonl``:
  every frame of a KITTI object folder (``image_2/``; frames are those with a calib file).
* ``fnp detect --nuscenes INFO --model ID_OR_DIR --out DETS.jsonl``: the six cameras of
  every sample of a nuScenes info file (mmdetection3d v1.x, or OpenPCDet with cams);
  ``.pkl`` infos are read by a restricted unpickler (data only, nothing runs).

``--model`` is a Hugging Face hub id or a local folder (OWLv2
``google/owlv2-base-patch16-ensemble``, OWL-ViT ``google/owlvit-base-patch32``,
Grounding DINO ``IDEA-Research/grounding-dino-tiny``); needs ``pip install 'fnp[detect]'``.
Each class is prompted with its default prompt (``traffic_cone`` -> "traffic cone")
or the prompts of ``--vocab FILE.json`` (``{"Car": ["car", "van"], ...}``).

The output is fnp's JSON Lines, one image per line (`fnp.detections`):
``{"frame", "camera", "width", "height", "boxes": [[x1, y1, x2, y2], ...], "scores",
"labels"}``, pixels of the original image, in dataset order. Boxes are clipped to
the image; those narrower or lower than ``--min-size`` pixels (default 2) are dropped,
and the summary counts them. An existing ``--out`` is
resumed: images already in it are skipped (a torn last line from a killed run is
rewritten); each image's line is flushed as soon as it is done. ``DETS.jsonl.run.json``
records the settings the detections were made with (`run_settings`: model and info file
by content); a resume with other settings is refused, naming each setting with its old
and new value. A run holds the lock of ``--out`` (`fnp.lock`): a second run on the same
file is refused, naming the first. ``--coco FILE`` also
writes COCO results and ``FILE``'s index (``<FILE stem>.index.json``) at the end.

Under ``torchrun --nproc_per_node N fnp detect ...`` the frames are split over the
ranks (``--batch`` frames per forward, batch i on rank i mod N) and rank 0 writes the
one file, identical to a single-process run with the same ``--batch`` (and threads).
The summary goes to stdout, progress to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fnp.detections import ImageCatalog, ImageRef, JsonlWriter, read_jsonl, resume_jsonl, write_coco
from fnp.lock import command_line, output_lock
from fnp.progress import progress
from fnp.resume import check_settings, file_digest, folder_digest

__all__ = ["DESCRIPTION", "add_arguments", "check_resume", "plan_batches", "run", "run_settings",
           "settings_record"]

DESCRIPTION = (__doc__ or "").split("\n", 2)[2].strip()

DEFAULT_KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kitti_dir", nargs="?", metavar="KITTI_DIR",
                   help="KITTI object folder (calib/ and image_2/, or their parent training/)")
    p.add_argument("--nuscenes", metavar="INFO|DATAROOT",
                   help="a nuScenes info file (.pkl or .json) or devkit dataroot instead: six cameras "
                        "per sample")
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="nuScenes dataroot: only these scenes")
    p.add_argument("--split", metavar="S",
                   help="nuScenes dataroot: the scenes of a devkit split (train, val, test, mini_train, "
                        "mini_val, ...; else a name in <version>/splits.json)")
    p.add_argument("--version", dest="nusc_version", metavar="V",
                   help="nuScenes dataroot: the version folder (default: the single v1.0-* folder)")
    p.add_argument("--data-root", metavar="DIR",
                   help="nuScenes data root holding samples/ (default: the info file's folder)")
    p.add_argument("--model", required=True, metavar="ID_OR_DIR",
                   help="hub id or local folder of an OWL-ViT, OWLv2 or Grounding DINO model")
    p.add_argument("--classes", nargs="+", metavar="CLASS",
                   help="class names (any words); default: the --vocab classes, else Car Pedestrian "
                        "Cyclist (KITTI) or the 10 nuScenes classes")
    p.add_argument("--vocab", metavar="FILE.json",
                   help='prompts per class: {"Car": "car", "Cyclist": ["cyclist", "biker"]}')
    p.add_argument(
        "--out", required=True, metavar="DETS.jsonl", help="output JSON Lines (resumed if it exists)"
    )
    p.add_argument("--coco", metavar="FILE.json",
                   help="also write COCO results there (and the index next to it) at the end")
    p.add_argument("--device", default=None, metavar="cpu|cuda",
                   help="torch device (default: cuda when available, else cpu; under torchrun "
                        "each rank takes cuda:LOCAL_RANK)")
    p.add_argument("--dtype", choices=("auto", "float32", "float16", "bfloat16"), default="auto",
                   help="auto: float16 autocast on CUDA, float32 on CPU")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="frames per forward pass (all cameras of each; default 1)")
    p.add_argument("--threshold", type=float, default=0.1, metavar="T", help="score threshold (default 0.1)")
    p.add_argument("--class-threshold", nargs="+", default=[], metavar="CLASS=T",
                   help="per-class score thresholds, e.g. Pedestrian=0.2")
    p.add_argument("--nms", type=float, default=0.5, metavar="IOU",
                   help="class-wise 2D NMS IoU (default 0.5; 1 turns it off)")
    p.add_argument("--max-per-image", type=int, default=300, metavar="K", help="boxes kept per image")
    p.add_argument("--min-size", type=float, default=2.0, metavar="PX",
                   help="drop boxes narrower or lower than this, in pixels of the image after clipping "
                        "(default 2; counted in the summary)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="decoding/preprocessing threads working ahead of the model (0: none)")
    p.add_argument("--processes", action="store_true",
                   help="decode in DataLoader worker processes instead of threads")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="torch CPU threads")
    p.add_argument("--frames", nargs="+", metavar="ID", help="only these frames (KITTI ids or sample tokens)")
    p.add_argument("--cameras", nargs="+", metavar="CAM",
                   help="KITTI camera folders (default image_2) or nuScenes channels (all)")


def _parse_class_thresholds(items: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for it in items:
        name, sep, val = it.rpartition("=")
        try:
            out[name] = float(val)
        except ValueError:
            name = ""
        if not sep or not name:
            raise ValueError(f"--class-threshold {it!r}: expected CLASS=T, e.g. Pedestrian=0.2")
    return out


def plan_batches(
    catalog: ImageCatalog, done: set[tuple[str, str]], batch: int, frames: Sequence[str] | None = None
) -> list[list[ImageRef]]:
    """The images still to detect, ``batch`` frames per batch, in catalog order.

    A frame's images are never split over batches; images already ``done`` are left out
    and frames with nothing left are skipped.
    """
    if batch < 1:
        raise ValueError(f"--batch must be >= 1, got {batch}")
    order = catalog.frames()
    if frames is not None:
        known = set(order)
        missing = [f for f in frames if f not in known]
        if missing:
            raise ValueError(f"--frames: {missing[:5]} not in the dataset ({len(order)} frames)")
        want = set(frames)
        order = [f for f in order if f in want]
    per_frame: dict[str, list[ImageRef]] = {}
    for (f, _), ref in catalog.refs.items():
        if (f, ref.camera) not in done:
            per_frame.setdefault(f, []).append(ref)
    todo = [per_frame[f] for f in order if f in per_frame]
    return [[r for refs in todo[i : i + batch] for r in refs] for i in range(0, len(todo), batch)]


def _dist() -> tuple[Any, int, int, int]:
    """(torch.distributed or None, rank, world size, local rank) from torchrun's variables
    (``FNP_DIST_BACKEND=gloo`` forces gloo where CUDA is available)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None, 0, 1, 0
    from fnp.deps import require

    torch = require("torch", "detect", "fnp detect under torchrun")
    dist = torch.distributed
    if not dist.is_initialized():
        backend = (
            "nccl" if torch.cuda.is_available() and os.environ.get("FNP_DIST_BACKEND") != "gloo" else "gloo"
        )
        if backend == "nccl":
            # NCCL's object collectives use the current device: one GPU per rank
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group(backend=backend)
    return dist, dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0"))


def run(args: argparse.Namespace) -> int:
    from fnp.deps import require

    # the extra first, before any file is read or locked: without it nothing below can run
    require("torch", "detect", "fnp detect")
    require("transformers", "detect", "fnp detect")
    # one writer per --out: rank 0 (the one that writes it) holds its lock (fnp.lock)
    rank0 = os.environ.get("RANK", "0") == "0"
    with output_lock(args.out, command_line(args)) if rank0 else contextlib.nullcontext():
        code = _detect(args)
    # a rank that exits with its gloo group alive can abort ("terminate called without an
    # active exception": pytorch/pytorch#190489); on success only, as torchtitan does (a
    # rank that raised may leave the others in a collective, pytorch/torchtitan#1342)
    _end_dist()
    return code


def _end_dist() -> None:
    """Destroy the process group `_dist` made, if any (torchrun ranks), before exit."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def run_settings(args: argparse.Namespace, vocab: Any, config: Any) -> dict[str, Any]:
    """What decides the detections of an image (``DETS.jsonl.run.json``, `fnp.resume`):
    the dataset (a KITTI or dataroot folder by path, an info file by content), the model
    (a local folder by the content of its files, a hub id by name), the prompts, the
    thresholds, NMS, the box cap and the autocast dtype actually used (``auto`` resolved).
    Not recorded: what only selects images (``--frames``, ``--cameras``) or changes float
    rounding at most (``--batch``, ``--threads``, ``--workers``, the device)."""
    data = Path(args.kitti_dir or args.nuscenes)
    model = Path(str(args.model)).expanduser()
    dtype = config.dtype
    if dtype == "auto":
        dtype = "float16" if str(config.device).startswith("cuda") else "float32"
    return {
        "dataset": str(data.resolve()),
        "dataset_content": file_digest(data, "--nuscenes") if data.is_file() else None,
        "data_root": str(Path(args.data_root).resolve()) if args.data_root else None,
        "model": folder_digest(model, "--model") if model.is_dir() else {"hub_id": str(args.model)},
        "prompts": {c: list(p) for c, p in vocab.prompts.items()},
        "threshold": config.threshold,
        "class_thresholds": dict(sorted(config.class_thresholds.items())),
        "nms_iou": config.nms_iou,
        "max_per_image": config.max_per_image,
        "min_size": getattr(args, "min_size", None),  # fnp detect --min-size, where the CLI has it
        "dtype": dtype,
    }


def settings_record(out: Path) -> Path:
    """``DETS.jsonl.run.json``: the settings record of the detection file ``out``."""
    return out.with_name(out.name + ".run.json")


def check_resume(out: Path, settings: dict[str, Any]) -> None:
    """Refuse to append to ``out`` under other settings than its detections were made with,
    naming each (`fnp.resume.check_settings`), or when it holds detections but no record;
    then record ``settings``. Called under the lock of ``out``."""
    record = settings_record(out)
    fresh = not out.is_file() or out.stat().st_size == 0
    if not fresh and not record.is_file():
        raise ValueError(f"{out}: holds detections but no record of the settings they were made with "
                         f"({record} is missing), so it cannot be resumed safely; pass a new --out "
                         "(or remove the file to detect again)")
    check_settings(record, settings, output=str(out), overwrite=fresh,
                   hint="pass the same options to resume it, or a new --out")


def _detect(args: argparse.Namespace) -> int:
    from fnp.deps import require
    from fnp.detect2d import DetectConfig, Detector2D, Vocabulary

    torch = require("torch", "detect", "fnp detect")  # checked by run(); here for the module
    if (args.kitti_dir is None) == (args.nuscenes is None):
        raise ValueError("give either KITTI_DIR or --nuscenes INFO")
    if args.kitti_dir is not None and (args.scenes or args.split or args.nusc_version):
        raise ValueError("--scenes / --split / --version select scenes of a nuScenes dataroot")
    if args.nuscenes is not None:
        catalog = ImageCatalog.nuscenes(args.nuscenes, args.data_root, args.nusc_version, args.scenes,
                                        args.split)
        if args.cameras:
            catalog = ImageCatalog(r for r in catalog.refs.values() if r.camera in set(args.cameras))
        default_classes: Sequence[str] | None = None
    else:
        catalog = ImageCatalog.kitti(args.kitti_dir, tuple(args.cameras or ("image_2",)))
        default_classes = DEFAULT_KITTI_CLASSES
    if len(catalog) == 0:
        if args.nuscenes is not None:
            raise ValueError(f"{args.nuscenes}: lists no camera images (OpenPCDet infos need --with_cam)")
        raise ValueError(f"{args.kitti_dir}: no images (frames are the files of calib/)")

    if args.vocab is not None:
        vocab = Vocabulary.from_json(args.vocab, args.classes)
    else:
        if args.classes is None and default_classes is None:
            from fnp.data.nuscenes import CLASSES

            default_classes = CLASSES
        vocab = Vocabulary.for_classes(list(args.classes or default_classes or ()))
    cls_thr = _parse_class_thresholds(args.class_threshold)
    unknown = sorted(set(cls_thr) - set(vocab.classes))
    if unknown:
        raise ValueError(f"--class-threshold: {unknown} are not among the classes {vocab.classes}")

    dist, rank, world, local_rank = _dist()
    device = args.device
    if device is None or (device == "cuda" and world > 1):
        cuda = torch.cuda.is_available()
        device = (f"cuda:{local_rank}" if world > 1 else "cuda") if cuda and device != "cpu" else "cpu"
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    config = DetectConfig(
        threshold=args.threshold, class_thresholds=cls_thr,
        nms_iou=None if args.nms >= 1 else args.nms, max_per_image=args.max_per_image,
        min_size=args.min_size, device=device, dtype=args.dtype, workers=args.workers,
        processes=args.processes,
    )

    out = Path(args.out)
    # rank 0 repairs and reads the existing output, then tells the others what is left
    batches: list[list[ImageRef]] = []
    n_done = 0
    err: str | None = None
    if rank == 0:
        try:
            check_resume(out, run_settings(args, vocab, config))
            existing = resume_jsonl(out, catalog)
            extra = sorted({lab for d in existing for lab in d.labels} - set(vocab.classes))
            if extra:
                raise ValueError(
                    f"{out}: holds labels {extra} that are not among the classes {vocab.classes}: "
                    "it comes from another run; pass a new --out"
                )
            n_done = len(existing)
            batches = plan_batches(catalog, set(existing.images), args.batch, args.frames)
        except (ValueError, OSError) as e:
            err = f"{type(e).__name__}: {e}"
    if dist is not None:
        box: list[Any] = [(batches, n_done, err)]
        dist.broadcast_object_list(box, src=0)
        batches, n_done, err = box[0]
    if err is not None:
        if rank == 0:
            raise ValueError(err.split(": ", 1)[1])
        return 1

    detector = Detector2D(args.model, vocab, config)
    t0 = time.perf_counter()  # the rate counts detection, not model loading
    mine = batches[rank::world]
    steps = (len(batches) + world - 1) // world
    n_images = sum(len(b) for b in batches)
    results = detector.run(mine)

    def step_results() -> Any:
        for _ in range(steps):
            yield next(results, [])

    writer = JsonlWriter(out) if rank == 0 else None
    written = 0
    try:
        if writer is not None:
            writer.__enter__()
        it = step_results()
        bar = progress(range(steps), "fnp detect", total=steps, unit="step") if rank == 0 else range(steps)
        for _ in bar:
            dets = next(it)
            if dist is not None:
                gathered: list[Any] | None = [None] * world if rank == 0 else None
                dist.gather_object(dets, gathered, dst=0)
                parts = gathered or []
            else:
                parts = [dets]
            if writer is not None:
                for part in parts:  # rank r's batch comes r-th: the single-process order
                    for d in part:
                        writer.write(d)
                        written += 1
    finally:
        if writer is not None:
            writer.close()
    stats = [detector.stats]
    if dist is not None:
        all_stats: list[Any] | None = [None] * world if rank == 0 else None
        dist.gather_object(detector.stats, all_stats, dst=0)
        stats = list(all_stats or [])
    if rank != 0:
        return 0

    total = stats[0]
    for s in stats[1:]:
        for k in vars(total):
            if k != "min_size":  # a setting, the same on every rank; the rest are counts
                setattr(total, k, getattr(total, k) + getattr(s, k))
    dt = time.perf_counter() - t0
    print(
        f"fnp detect: {written} images detected ({n_done} already in {out}), {n_images - written} left; "
        f"{total.summary()}; {written / max(dt, 1e-9):.2f} images/s on {world} process(es), {device}"
    )
    if args.coco is not None:
        final = read_jsonl(out, catalog)
        cp = Path(args.coco)
        ip = cp.with_name(cp.name.removesuffix(".json") + ".index.json")
        items = [final.images[k] for k in catalog.refs if k in final.images]
        write_coco(cp, items, ip, catalog=catalog, classes=vocab.classes)
        print(f"fnp detect: COCO results {cp}, index {ip}")
    sys.stdout.flush()
    return 0
