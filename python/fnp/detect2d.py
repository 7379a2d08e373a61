"""Open-vocabulary 2D detectors on Hugging Face transformers: OWL-ViT, OWLv2, Grounding DINO.

`Detector2D` loads ``AutoProcessor`` + ``AutoModelForZeroShotObjectDetection`` from a hub
id or a local folder (the same ``from_pretrained`` call) and turns images into
`fnp.detections.ImageDetections`: boxes in pixels of the original image, one class name
per box. ``transformers`` and ``torch`` are imported only when a detector is built
(``pip install 'fnp[detect]'``).

Classes and prompts: a `Vocabulary` maps each class to one or more text prompts
(``traffic_cone -> "traffic cone"``). A box's score for a class is the best of its
prompts; each box gets its best class, then per-class score thresholds and
class-wise 2D NMS (`fnp.nms_2d`) select the output.

From model outputs back to the original image (the part that is easy to get wrong):

* OWL-ViT resizes the image to a fixed square (aspect not kept): a normalised box
  maps to pixels by ``(x * W, y * H)``.
* OWLv2 pads the image to a square of side ``S = max(W, H)`` at the bottom / right
  (with a constant colour), then resizes: normalised boxes are fractions of that square, ``(x * S, y * S)``,
  and are clipped to ``W x H`` (transformers' own post-processing does not undo
  the padding: ``Owlv2ImageProcessor.pad`` and ``post_process_object_detection`` in
  huggingface/transformers ``src/transformers/models/owlv2/image_processing_owlv2.py``).
* Grounding DINO resizes keeping the aspect ratio and pads a batch to its largest
  image; boxes are fractions of the *unpadded* image, ``(x * W, y * H)``. fnp runs
  each distinct input size as its own forward (images of one size, e.g. the six
  nuScenes cameras, share one), so a box never depends on what else was in the
  batch.

Grounding DINO's prompts are joined into one caption (``"car. traffic cone."``,
lowercase, as its processor does); the score of prompt p for a box is the highest
token probability inside p's token span (the processor's phrase score restricted
to that phrase), so boxes map back to prompts, not to decoded phrases.

Speed: `Detector2D.run` decodes and preprocesses the next batches on background
threads (or DataLoader worker processes) while the model runs.
"""

from __future__ import annotations

import math
import queue
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from fnp import nms_2d
from fnp.detections import ImageDetections, ImageRef
from fnp.io import JSONSyntaxError, load_json_file

__all__ = [
    "FAMILIES",
    "KITTI_PROMPTS",
    "NUSCENES_PROMPTS",
    "DetectConfig",
    "DetectStats",
    "Detector2D",
    "PreparedBatch",
    "Preprocessor",
    "Vocabulary",
    "box_scale",
    "prefetch",
    "save_random_detector",
    "select_boxes",
]

StrPath = str | PathLike[str]
T = TypeVar("T")
U = TypeVar("U")

#: transformers ``model_type`` -> fnp's name for the output mapping
FAMILIES = {"owlvit": "owlvit", "owlv2": "owlv2", "grounding-dino": "grounding-dino"}

#: default prompts of the KITTI classes
KITTI_PROMPTS: dict[str, tuple[str, ...]] = {
    "Car": ("car",),
    "Van": ("van",),
    "Truck": ("truck",),
    "Pedestrian": ("pedestrian",),
    "Person_sitting": ("person sitting",),
    "Cyclist": ("cyclist",),
    "Tram": ("tram",),
    "Misc": ("trailer",),
}

#: default prompts of the nuScenes detection classes
NUSCENES_PROMPTS: dict[str, tuple[str, ...]] = {
    "car": ("car",),
    "truck": ("truck",),
    "trailer": ("trailer",),
    "bus": ("bus",),
    "construction_vehicle": ("construction vehicle",),
    "bicycle": ("bicycle",),
    "motorcycle": ("motorcycle",),
    "pedestrian": ("pedestrian",),
    "traffic_cone": ("traffic cone",),
    "barrier": ("barrier",),
}


# ---------------------------------------------------------------------------------------------
# vocabulary


def default_prompt(name: str) -> str:
    """A class name as a prompt: ``traffic_cone`` -> ``traffic cone``, ``Person_sitting``
    -> ``person sitting``."""
    return " ".join(name.replace("_", " ").replace("-", " ").split()).lower()


@dataclass(frozen=True)
class Vocabulary:
    """Classes and their prompts, in class order.

    Attributes:
        prompts: class -> one or more prompts (non-empty strings).
    """

    prompts: Mapping[str, tuple[str, ...]]

    def __post_init__(self) -> None:
        if not self.prompts:
            raise ValueError("vocabulary: no classes")
        fixed: dict[str, tuple[str, ...]] = {}
        for c, ps in self.prompts.items():
            ps = (ps,) if isinstance(ps, str) else tuple(ps)
            if not c or not ps or not all(isinstance(p, str) and p.strip() for p in ps):
                raise ValueError(f"vocabulary: class {c!r} needs one or more non-empty prompts, got {ps!r}")
            fixed[str(c)] = tuple(p.strip() for p in ps)
        object.__setattr__(self, "prompts", fixed)

    @property
    def classes(self) -> list[str]:
        """Class names in order."""
        return list(self.prompts)

    def flat(self) -> tuple[list[str], list[int]]:
        """All prompts in order and, for each, the index of its class."""
        texts: list[str] = []
        owner: list[int] = []
        for i, ps in enumerate(self.prompts.values()):
            texts.extend(ps)
            owner.extend([i] * len(ps))
        return texts, owner

    @classmethod
    def for_classes(
        cls, classes: Sequence[str], overrides: Mapping[str, str | Sequence[str]] | None = None
    ) -> Vocabulary:
        """The prompts of ``classes``: from ``overrides`` (e.g. a ``--vocab`` file), else the
        KITTI / nuScenes defaults, else the class name itself (`default_prompt`)."""
        if not classes:
            raise ValueError("vocabulary: no classes given")
        if len(set(classes)) != len(classes):
            raise ValueError(f"vocabulary: classes listed twice in {list(classes)}")
        out: dict[str, tuple[str, ...]] = {}
        for c in classes:
            if overrides is not None and c in overrides:
                v = overrides[c]
                out[c] = (v,) if isinstance(v, str) else tuple(v)
            else:
                out[c] = KITTI_PROMPTS.get(c) or NUSCENES_PROMPTS.get(c) or (default_prompt(c),)
        return cls(out)

    @classmethod
    def from_json(cls, path: StrPath, classes: Sequence[str] | None = None) -> Vocabulary:
        """Read ``{"class": "prompt" | ["prompt", ...], ...}``; with ``classes`` only those
        (in that order; classes the file lacks get the defaults), else all of the file's."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"vocabulary file not found: {p}")
        try:
            data = load_json_file(p)
        except JSONSyntaxError as e:
            raise ValueError(str(e)) from None
        if not isinstance(data, dict) or not data:
            raise ValueError(f"{p}: expected an object {{class: prompt or [prompts]}}")
        for c, v in data.items():
            ok = isinstance(v, str) or (isinstance(v, list) and v and all(isinstance(s, str) for s in v))
            if not ok:
                raise ValueError(f"{p}: class {c!r}: expected a prompt string or a list of them, got {v!r}")
        try:
            return cls.for_classes(list(classes) if classes else list(data), data)
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None


# ---------------------------------------------------------------------------------------------
# config


@dataclass(frozen=True)
class DetectConfig:
    """How `Detector2D` runs and selects boxes.

    Attributes:
        threshold: minimum score of a kept box (all classes).
        class_thresholds: class -> its own minimum score (overrides ``threshold``).
        nms_iou: class-wise 2D NMS IoU threshold (None: no NMS).
        max_per_image: keep at most this many boxes per image, best first.
        min_size: boxes narrower or lower than this many pixels (after clipping to the
            image) are dropped and counted (`DetectStats.small`): a box under a pixel
            or two is no object the seeker can lift (its frustum holds no return) and a
            float32 consumer may see it as having no width at all.
        device: torch device (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
        dtype: ``"auto"`` = float16 autocast on CUDA, float32 on CPU; or ``"float32"``,
            ``"float16"``, ``"bfloat16"`` (autocast).
        workers: preprocessing threads (or processes) working ahead of the model; 0
            decodes in line with the model (no overlap).
        processes: use DataLoader worker processes instead of threads.
        prefetch: batches prepared ahead per worker.
    """

    threshold: float = 0.1
    class_thresholds: Mapping[str, float] = field(default_factory=dict)
    nms_iou: float | None = 0.5
    max_per_image: int = 300
    min_size: float = 2.0
    device: str = "cpu"
    dtype: Literal["auto", "float32", "float16", "bfloat16"] = "auto"
    workers: int = 1
    processes: bool = False
    prefetch: int = 2

    def __post_init__(self) -> None:
        for name, v in [("threshold", self.threshold), *self.class_thresholds.items()]:
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"detect: threshold of {name!r} must be in [0, 1], got {v!r}")
        if self.nms_iou is not None and not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"detect: nms_iou must be in [0, 1] or None, got {self.nms_iou}")
        if self.max_per_image < 1:
            raise ValueError(f"detect: max_per_image must be >= 1, got {self.max_per_image}")
        m = self.min_size
        if not (isinstance(m, int | float) and math.isfinite(m) and m >= 0):
            raise ValueError(f"detect: min_size must be a finite number of pixels >= 0, got {m!r}")
        if self.workers < 0 or self.prefetch < 1:
            raise ValueError(
                f"detect: workers must be >= 0 and prefetch >= 1, got {self.workers}, {self.prefetch}"
            )
        if self.dtype not in ("auto", "float32", "float16", "bfloat16"):
            raise ValueError(f"detect: dtype must be auto, float32, float16 or bfloat16, got {self.dtype!r}")

    def threshold_of(self, cls: str) -> float:
        """The score threshold of class ``cls``."""
        return float(self.class_thresholds.get(cls, self.threshold))


@dataclass
class DetectStats:
    """What `Detector2D.select` did, summed over the images it saw.

    Attributes:
        images: images processed.
        above_threshold: candidate boxes whose best class passed its threshold.
        clipped: of those, boxes reaching outside the image (clipped to it).
        outside: of those, boxes entirely outside (no area left; dropped).
        small: of those, boxes inside the image but narrower or lower than
            ``DetectConfig.min_size`` (dropped).
        nms_removed: boxes removed by class-wise NMS.
        boxes: boxes written.
    """

    images: int = 0
    above_threshold: int = 0
    clipped: int = 0
    outside: int = 0
    small: int = 0
    nms_removed: int = 0
    boxes: int = 0
    min_size: float = 0.0  # the minimum the `small` boxes missed (for the summary)

    def summary(self) -> str:
        """One line for the command's report."""
        return (
            f"{self.images} images, {self.boxes} boxes ({self.above_threshold} above threshold, "
            f"{self.clipped} clipped to the image, {self.outside} entirely outside and dropped, "
            f"{self.small} under {self.min_size:g} px wide or high and dropped, "
            f"{self.nms_removed} removed by NMS)"
        )


# ---------------------------------------------------------------------------------------------
# geometry


def box_scale(family: str, width: int, height: int) -> tuple[float, float]:
    """``(sx, sy)``: multiply a normalised model box ``(x, y)`` by these to get pixels of
    the original ``width x height`` image (see the module docstring)."""
    if family == "owlv2":
        s = float(max(width, height))
        return s, s
    if family in ("owlvit", "grounding-dino"):
        return float(width), float(height)
    raise ValueError(f"unknown detector family {family!r}; expected one of {sorted(FAMILIES)}")


def _cxcywh_to_xyxy(b: NDArray[np.float32]) -> NDArray[np.float64]:
    b = b.astype(np.float64)
    half = b[:, 2:] / 2
    return np.concatenate([b[:, :2] - half, b[:, :2] + half], axis=1)


def select_boxes(
    boxes: NDArray[np.float64],
    scores: NDArray[np.float64],
    classes: Sequence[str],
    config: DetectConfig,
    width: int,
    height: int,
    stats: DetectStats | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
    """Best class per box, per-class thresholds, clip to the image (boxes left with
    no area are dropped and counted, and so are boxes narrower or lower than
    ``config.min_size``), class-wise NMS, best ``max_per_image``.

    Args:
        boxes: (N, 4) xyxy pixels of the original image; scores: (N, C) class scores.
        classes: the C class names; config: thresholds, NMS, max_per_image.
        width, height: the original image, pixels.
        stats: counts to update.

    Returns boxes (K, 4), scores (K,), labels, best first.
    """
    cfg = config
    st = stats if stats is not None else DetectStats()
    best = scores.argmax(axis=1)
    s = scores[np.arange(len(scores)), best]
    thr = np.array([cfg.threshold_of(c) for c in classes])[best]
    keep = np.nonzero(s >= thr)[0]
    lim = np.array([width, height, width, height], dtype=np.float64)
    b = np.clip(boxes[keep], 0.0, lim)
    s, lab = s[keep], best[keep]
    st.above_threshold += len(keep)
    st.clipped += int(np.any(b != boxes[keep], axis=1).sum())
    # a box with no area left inside the image (in float32, as NMS sees it) is no
    # detection of anything in it: dropped, and counted in `stats.outside`
    b32 = b.astype(np.float32)
    inside = (b32[:, 2] > b32[:, 0]) & (b32[:, 3] > b32[:, 1])
    st.outside += int((~inside).sum())
    # then the slivers: a box under min_size px is noise of the detector (a random
    # model writes boxes 1e-12 px wide), not an object; counted apart from `outside`
    big = ((b[:, 2] - b[:, 0]) >= cfg.min_size) & ((b[:, 3] - b[:, 1]) >= cfg.min_size)
    st.small += int((inside & ~big).sum())
    st.min_size = cfg.min_size
    inside &= big
    b, s, lab, b32 = b[inside], s[inside], lab[inside], b32[inside]
    if cfg.nms_iou is not None and len(b):
        kept: list[NDArray[np.int64]] = []
        for c in np.unique(lab):
            idx = np.nonzero(lab == c)[0]
            k = nms_2d(b32[idx], s[idx].astype(np.float32), cfg.nms_iou)
            kept.append(idx[np.asarray(k, dtype=np.int64)])
        sel = np.concatenate(kept)
        st.nms_removed += len(b) - len(sel)
        b, s, lab = b[sel], s[sel], lab[sel]
    # best first; ties by box coordinates so the order never depends on NMS internals
    order = np.lexsort((b[:, 3], b[:, 2], b[:, 1], b[:, 0], -s))[: cfg.max_per_image]
    st.images += 1
    st.boxes += len(order)
    return b[order], s[order], [classes[i] for i in lab[order]]


# ---------------------------------------------------------------------------------------------
# preprocessing (runs on worker threads / processes: numpy only, no torch)


@dataclass
class PreparedBatch:
    """Images decoded and preprocessed for one forward (or one per input size).

    Attributes:
        refs: the images, in order.
        sizes: (W, H) of each original image, pixels.
        groups: ``(indices into refs, pixel_values (n, 3, h, w) float32, pixel_mask
            (n, h, w) int64 or None)``: images of one input size.
    """

    refs: list[ImageRef]
    sizes: list[tuple[int, int]]
    groups: list[tuple[list[int], NDArray[np.float32], NDArray[np.int64] | None]]


def load_rgb(path: StrPath) -> Any:
    """Decode an image file to an RGB PIL image (FileNotFoundError naming the path)."""
    from PIL import Image

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"image not found: {p}")
    with Image.open(p) as im:
        return im.convert("RGB")


class Preprocessor:
    """Decodes images and runs the model's image processor on them (picklable, so it
    also runs in DataLoader worker processes)."""

    def __init__(self, image_processor: Any, family: str) -> None:
        self.image_processor = image_processor
        self.family = family

    def __call__(self, refs: Sequence[ImageRef]) -> PreparedBatch:
        images = []
        for r in refs:
            if r.path is None:
                raise FileNotFoundError(f"image {r.frame}/{r.camera} ({r.file_name}) not found")
            images.append(load_rgb(r.path))
        return self.prepare(list(refs), images)

    def prepare(self, refs: list[ImageRef], images: Sequence[Any]) -> PreparedBatch:
        """Preprocess already decoded images (PIL or (H, W, 3) uint8 arrays)."""
        from PIL import Image

        pil = [im if isinstance(im, Image.Image) else Image.fromarray(np.asarray(im)) for im in images]
        sizes = [im.size for im in pil]
        for r, (w, h) in zip(refs, sizes, strict=True):
            if (r.width, r.height) != (None, None) and (r.width, r.height) != (w, h):
                raise ValueError(
                    f"image {r.frame}/{r.camera}: decoded size {w}x{h} differs from the dataset's "
                    f"{r.width}x{r.height}"
                )
        groups: list[tuple[list[int], NDArray[np.float32], NDArray[np.int64] | None]] = []
        if not pil:
            return PreparedBatch(refs, sizes, groups)
        if self.family == "grounding-dino":
            # one image at a time: no padding to other images of the batch (see module doc)
            by_shape: dict[tuple[int, ...], list[int]] = {}
            outs = []
            for i, im in enumerate(pil):
                o = self.image_processor(images=[im], return_tensors="np")
                outs.append(o)
                by_shape.setdefault(tuple(o["pixel_values"].shape[1:]), []).append(i)
            for idx in by_shape.values():
                pv = np.concatenate([outs[i]["pixel_values"] for i in idx]).astype(np.float32)
                pm = np.concatenate([outs[i]["pixel_mask"] for i in idx]).astype(np.int64)
                groups.append((idx, pv, pm))
        else:
            o = self.image_processor(images=pil, return_tensors="np")
            groups.append((list(range(len(pil))), np.asarray(o["pixel_values"], dtype=np.float32), None))
        return PreparedBatch(refs, sizes, groups)


def prefetch(fn: Callable[[T], U], items: Iterable[T], workers: int = 1, depth: int = 2) -> Iterator[U]:
    """``map(fn, items)`` in order, with up to ``workers * depth`` results computed ahead
    on ``workers`` threads (``workers = 0``: in line). An exception in ``fn`` is raised
    when its item is reached."""
    if workers <= 0:
        yield from map(fn, items)
        return
    from concurrent.futures import Future, ThreadPoolExecutor

    it = iter(items)
    pending: queue.SimpleQueue[Future[U]] = queue.SimpleQueue()
    n = 0
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fnp-prefetch") as ex:
        for x in it:
            pending.put(ex.submit(fn, x))
            n += 1
            if n >= workers * depth:
                break
        while n:
            fut = pending.get()
            n -= 1
            nxt = next(it, _END)
            if nxt is not _END:
                pending.put(ex.submit(fn, nxt))  # type: ignore[arg-type]
                n += 1
            yield fut.result()


_END = object()


def _identity(x: T) -> T:
    return x


class _BatchDataset:
    """A map-style dataset of prepared batches (for DataLoader worker processes)."""

    def __init__(self, batches: Sequence[Sequence[ImageRef]], pre: Preprocessor) -> None:
        self.batches = batches
        self.pre = pre

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, i: int) -> PreparedBatch:
        import torch

        pb = self.pre(self.batches[i])
        # as torch tensors the pixels cross to the main process through shared memory;
        # numpy arrays would be pickled through the pipe (80 MB for six nuScenes cameras)
        pb.groups = [
            (idx, torch.from_numpy(pv), None if pm is None else torch.from_numpy(pm))  # type: ignore[misc]
            for idx, pv, pm in pb.groups
        ]
        return pb


# ---------------------------------------------------------------------------------------------
# detector


class Detector2D:
    """An open-vocabulary 2D detector: OWL-ViT, OWLv2 or Grounding DINO.

    Args:
        model: a hub id (``google/owlv2-base-patch16-ensemble``) or a local folder
            written by ``save_pretrained``.
        vocab: the classes and their prompts.
        config: thresholds, NMS, device, dtype, workers.
    """

    def __init__(self, model: StrPath, vocab: Vocabulary, config: DetectConfig | None = None) -> None:
        from fnp.deps import require

        self.config = config if config is not None else DetectConfig()
        self.vocab = vocab
        torch = require("torch", "detect", "fnp detect")
        transformers = require("transformers", "detect", "fnp detect")
        self._torch = torch
        transformers.logging.set_verbosity_error()
        transformers.utils.logging.disable_progress_bar()
        src = str(model)
        path = Path(src).expanduser()
        looks_local = path.is_absolute() or src.startswith((".", "~")) or src.count("/") > 1
        if path.exists() and not path.is_dir():
            raise ValueError(f"--model {src}: expected a hub id or a folder written by save_pretrained")
        if looks_local and not path.exists():
            raise FileNotFoundError(f"--model {src}: no such folder (and not a hub id like org/name)")
        try:
            self.processor = transformers.AutoProcessor.from_pretrained(str(path) if path.exists() else src)
            net = transformers.AutoModelForZeroShotObjectDetection.from_pretrained(
                str(path) if path.exists() else src
            )
        except (OSError, ValueError) as e:
            raise ValueError(
                f"--model {src}: cannot load a detector from it ({str(e).splitlines()[0]})"
            ) from None
        mt = net.config.model_type
        if mt not in FAMILIES:
            raise ValueError(
                f"--model {src}: model type {mt!r} is not supported; fnp.detect2d runs {sorted(FAMILIES)}"
            )
        self.family = FAMILIES[mt]
        self.device = torch.device(self.config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda: torch sees no CUDA device")
        self.model = net.to(self.device).eval()
        dt = self.config.dtype
        if dt == "auto":
            dt = "float16" if self.device.type == "cuda" else "float32"
        self.autocast_dtype = None if dt == "float32" else getattr(torch, dt)
        self.stats = DetectStats(min_size=self.config.min_size)
        self.preprocessor = Preprocessor(self.processor.image_processor, self.family)
        self._texts, owner = vocab.flat()
        self._owner = np.asarray(owner, dtype=np.int64)
        self._encode_text()

    # -- text ---------------------------------------------------------------------------------

    def _encode_text(self) -> None:
        tok = self.processor.tokenizer
        torch = self._torch
        if self.family == "grounding-dino":
            # the processor's caption: lowercase prompts joined by ". " with a final "."
            parts, spans, pos = [], [], 0
            for t in self._texts:
                t = t.strip().lower()
                spans.append((pos, pos + len(t)))
                parts.append(t)
                pos += len(t) + 2
            caption = ". ".join(parts) + "."
            enc = tok(caption, return_offsets_mapping=True, return_token_type_ids=True)
            max_len = int(self.model.config.max_text_len)
            if len(enc["input_ids"]) > max_len:
                raise ValueError(
                    f"the caption of {len(self._texts)} prompts is {len(enc['input_ids'])} tokens; "
                    f"this Grounding DINO reads at most {max_len}: use fewer or shorter prompts"
                )
            # positive map: which token positions belong to which prompt
            posmap = np.zeros((len(self._texts), max_len), dtype=bool)
            for j, (a, b) in enumerate(enc["offset_mapping"]):
                if b <= a:
                    continue  # special tokens
                for p, (s, e) in enumerate(spans):
                    if a >= s and b <= e:
                        posmap[p, j] = True
            empty = [self._texts[p] for p in range(len(spans)) if not posmap[p].any()]
            if empty:
                raise ValueError(f"prompts {empty} give no tokens with this model's tokenizer")
            self._posmap = posmap
            self._text_inputs = {
                k: torch.tensor([enc[k]], dtype=torch.long)
                for k in ("input_ids", "attention_mask", "token_type_ids")
            }
        else:
            max_len = int(getattr(tok, "model_max_length", 16) or 16)
            max_len = min(max_len, int(self.model.config.text_config.max_position_embeddings))
            enc = tok(
                self._texts, padding="max_length", max_length=max_len, truncation=False, return_tensors="np"
            )
            if enc["input_ids"].shape[1] > max_len:
                lens = enc["attention_mask"].sum(1)
                bad = [t for t, n in zip(self._texts, lens, strict=True) if n > max_len]
                raise ValueError(f"prompts {bad} are longer than this model's {max_len} text tokens")
            self._text_inputs = {
                "input_ids": torch.from_numpy(enc["input_ids"].astype(np.int64)),
                "attention_mask": torch.from_numpy(enc["attention_mask"].astype(np.int64)),
            }

    # -- model --------------------------------------------------------------------------------

    def forward(
        self, pixel_values: NDArray[np.float32], pixel_mask: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """One forward on n preprocessed images of one size.

        Returns ``(logits (n, N, Q or T), pred_boxes (n, N, 4))`` as float32 numpy: per
        candidate box, the logit of each prompt (OWL) or text token (Grounding DINO), and
        the normalised ``(cx, cy, w, h)`` box.
        """
        torch = self._torch
        n = len(pixel_values)

        def as_tensor(x: Any, dtype: Any) -> Any:  # a DataLoader worker already sent a tensor
            return (
                x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x, dtype=dtype))
            )

        inputs: dict[str, Any] = {"pixel_values": as_tensor(pixel_values, np.float32)}
        if self.family == "grounding-dino":
            inputs["pixel_mask"] = as_tensor(pixel_mask, np.int64)
            for k, v in self._text_inputs.items():
                inputs[k] = v.expand(n, -1)
        else:
            for k, v in self._text_inputs.items():
                inputs[k] = v.repeat(n, 1)  # (n * Q, L): the queries of each image
        inputs = {k: v.to(self.device) for k, v in inputs.items()}
        with torch.inference_mode():
            if self.autocast_dtype is not None:
                with torch.autocast(self.device.type, dtype=self.autocast_dtype):
                    out = self.model(**inputs)
            else:
                out = self.model(**inputs)
        return out.logits.float().cpu().numpy(), out.pred_boxes.float().cpu().numpy()

    def decode(
        self, logits: NDArray[np.float32], pred_boxes: NDArray[np.float32], width: int, height: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One image's raw outputs -> ``(boxes (N, 4) xyxy pixels of the original image,
        unclipped; class scores (N, C))``, C = the vocabulary's classes."""
        lg = logits.astype(np.float64)
        prob = 1.0 / (1.0 + np.exp(-lg))  # (N, Q) or (N, T)
        if self.family == "grounding-dino":
            t = min(prob.shape[1], self._posmap.shape[1])
            pm = self._posmap[:, :t]
            prompt = np.stack(
                [np.where(pm[p], prob[:, :t], -np.inf).max(axis=1) for p in range(len(pm))], axis=1
            )
        else:
            prompt = prob[:, : len(self._texts)]
        nc = len(self.vocab.classes)
        scores = np.full((len(prob), nc), -np.inf)
        for c in range(nc):
            scores[:, c] = prompt[:, self._owner == c].max(axis=1)
        sx, sy = box_scale(self.family, width, height)
        boxes = _cxcywh_to_xyxy(pred_boxes) * np.array([sx, sy, sx, sy])
        return boxes, scores

    def select(
        self, boxes: NDArray[np.float64], scores: NDArray[np.float64], width: int, height: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        """`select_boxes` with this detector's classes and config; updates `stats`."""
        return select_boxes(boxes, scores, self.vocab.classes, self.config, width, height, self.stats)

    def detect_batch(self, batch: PreparedBatch) -> list[ImageDetections]:
        """Run a prepared batch (one forward per input size) -> one `ImageDetections` per image."""
        out: list[ImageDetections | None] = [None] * len(batch.refs)
        for idx, pv, pm in batch.groups:
            logits, pred = self.forward(pv, pm)
            for j, i in enumerate(idx):
                w, h = batch.sizes[i]
                r = batch.refs[i]
                b, s = self.decode(logits[j], pred[j], w, h)
                bb, ss, ll = self.select(b, s, w, h)
                out[i] = ImageDetections(r.frame, r.camera, bb, ss, ll, w, h)
        return [d for d in out if d is not None]

    def detect(
        self, images: Sequence[Any], keys: Sequence[tuple[str, str]] | None = None
    ) -> list[ImageDetections]:
        """Detect on decoded images (PIL or (H, W, 3) uint8), all in one batch.

        ``keys`` are ``(frame, camera)`` per image (default ``("0", "0")``, ``("1", "0")``...).
        """
        keys = list(keys) if keys is not None else [(str(i), "0") for i in range(len(images))]
        refs = [ImageRef(f, c, f"{c}/{f}") for f, c in keys]
        return self.detect_batch(self.preprocessor.prepare(refs, images))

    def run(self, batches: Sequence[Sequence[ImageRef]]) -> Iterator[list[ImageDetections]]:
        """Detect batch after batch, preparing the next ones while the model runs.

        Each batch (e.g. all cameras of one or more frames) is decoded and preprocessed
        on ``config.workers`` threads (or DataLoader processes), then goes through the
        model; yields each batch's detections in order.
        """
        cfg = self.config
        if cfg.processes and cfg.workers > 0:
            torch = self._torch
            loader = torch.utils.data.DataLoader(
                _BatchDataset(batches, self.preprocessor),
                batch_size=None,
                shuffle=False,
                num_workers=cfg.workers,
                collate_fn=_identity,
                prefetch_factor=cfg.prefetch,
            )
            prepared: Iterable[PreparedBatch] = iter(loader)
        else:
            prepared = prefetch(self.preprocessor, batches, cfg.workers, cfg.prefetch)
        for pb in prepared:
            yield self.detect_batch(pb)


# ---------------------------------------------------------------------------------------------
# tiny random models (tests and benchmarks; no downloaded weights)


def _clip_tokenizer(words: Sequence[str], max_len: int) -> Any:
    """A CLIP BPE tokenizer whose merges spell exactly ``words`` (other text falls back
    to single letters). Ids: ``!`` = 0 as in CLIP (OWL treats a query whose first id is
    0 as padding), start / end of text last."""
    from transformers import CLIPTokenizer

    vocab: dict[str, int] = {"!": 0}
    merges: list[tuple[str, str]] = []
    for ch in "abcdefghijklmnopqrstuvwxyz0123456789.,-'":
        for t in (ch, ch + "</w>"):
            vocab.setdefault(t, len(vocab))
    for w in sorted({w.lower() for text in words for w in text.split()}):
        cur = w[0] if len(w) > 1 else w + "</w>"
        for i, ch in enumerate(w[1:], start=1):
            nxt = ch + ("</w>" if i == len(w) - 1 else "")
            if (cur, nxt) not in merges:
                merges.append((cur, nxt))
            cur += nxt
            vocab.setdefault(cur, len(vocab))
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    # tokenizers' BPE takes (left, right) pairs; transformers' annotation says list[str]
    return CLIPTokenizer(vocab=vocab, merges=merges, model_max_length=max_len)  # type: ignore[arg-type]


def _bert_tokenizer(words: Sequence[str], folder: Path) -> Any:
    from transformers import BertTokenizer

    toks = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", ",", "-"]
    toks += sorted({w.lower() for text in words for w in text.split()})
    toks += list("abcdefghijklmnopqrstuvwxyz0123456789") + [
        f"##{c}" for c in "abcdefghijklmnopqrstuvwxyz0123456789"
    ]
    toks = list(dict.fromkeys(toks))
    folder.mkdir(parents=True, exist_ok=True)
    vf = folder / "vocab.txt"
    vf.write_text("\n".join(toks) + "\n", encoding="utf-8")
    return BertTokenizer(str(vf))


def save_random_detector(
    family: str, folder: StrPath, words: Sequence[str], *, seed: int = 0, image_size: int = 64
) -> Path:
    """Write a tiny, randomly initialised detector of ``family`` (``owlvit``, ``owlv2``,
    ``grounding-dino``) with a tokenizer built from ``words`` to ``folder``.

    For tests and benchmarks: it exercises the whole pipeline (processor, model, output
    mapping) through the same ``from_pretrained(folder)`` a hub id takes, without
    downloading weights. Its boxes are meaningless. ``image_size``: the OWL input side,
    or Grounding DINO's shortest edge (longest = 2x).
    """
    from fnp.deps import require

    torch = require("torch", "detect", "save_random_detector")
    tf = require("transformers", "detect", "save_random_detector")
    tf.logging.set_verbosity_error()
    tf.utils.logging.disable_progress_bar()
    out = Path(folder)
    torch.manual_seed(seed)
    if family in ("owlvit", "owlv2"):
        tok = _clip_tokenizer(words, 16)
        v = len(tok)
        text = dict(
            vocab_size=v, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
            max_position_embeddings=16, bos_token_id=v - 2, eos_token_id=v - 1, pad_token_id=v - 1,
        )
        vision = dict(
            hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
            image_size=image_size, patch_size=16,
        )
        size = {"height": image_size, "width": image_size}
        if family == "owlvit":
            cfg = tf.OwlViTConfig(text_config=text, vision_config=vision, projection_dim=32)
            model = tf.OwlViTForObjectDetection(cfg)
            ip = tf.OwlViTImageProcessor(size=size, crop_size=size, do_center_crop=False)
            proc = tf.OwlViTProcessor(image_processor=ip, tokenizer=tok)
        else:
            cfg = tf.Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)
            model = tf.Owlv2ForObjectDetection(cfg)
            ip = tf.Owlv2ImageProcessor(size=size)
            proc = tf.Owlv2Processor(image_processor=ip, tokenizer=tok)
    elif family == "grounding-dino":
        tok = _bert_tokenizer(words, out / "_vocab")
        backbone = tf.SwinConfig(
            embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4, image_size=image_size,
            out_indices=[2, 3, 4],
        )
        text_cfg = tf.BertConfig(
            vocab_size=len(tok), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
            intermediate_size=64, max_position_embeddings=256,
        )
        cfg = tf.GroundingDinoConfig(
            backbone_config=backbone, text_config=text_cfg, d_model=32, encoder_layers=1, decoder_layers=2,
            encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2, decoder_attention_heads=2,
            num_queries=30, max_text_len=256, encoder_n_points=2, decoder_n_points=2,
        )
        model = tf.GroundingDinoForObjectDetection(cfg)
        ip = tf.GroundingDinoImageProcessor(
            size={"shortest_edge": image_size, "longest_edge": 2 * image_size}
        )
        proc = tf.GroundingDinoProcessor(image_processor=ip, tokenizer=tok)
    else:
        raise ValueError(f"unknown detector family {family!r}; expected one of {sorted(FAMILIES)}")
    if family in ("owlvit", "owlv2"):
        # transformers initialises OWL's heads with unit-variance weights, which saturates
        # every box and score; trained-like small weights keep boxes near their patch
        # anchors and scores spread, so clipping, thresholds and NMS see real cases
        for head in (model.box_head, model.class_head):
            for m in head.modules():
                if isinstance(m, torch.nn.Linear):
                    torch.nn.init.normal_(m.weight, std=0.02)
                    torch.nn.init.zeros_(m.bias)
    model.eval()
    model.save_pretrained(out)
    proc.save_pretrained(out)
    return out
