"""2D detection files: one container for a dataset's open-vocabulary 2D boxes.

A dataset's detections are a `DetectionSet` of `ImageDetections`, one per image,
keyed by ``(frame, camera)``: the KITTI frame id (``"000008"``) and camera folder
(``"image_2"``), or the nuScenes sample token and camera channel
(``"CAM_FRONT"`` ...). Boxes are ``[x1, y1, x2, y2]`` pixels of the *original*
image (not of a detector's resized or padded input).

Formats read and written:

* **fnp JSON Lines** (`read_jsonl`, `write_jsonl`, `JsonlWriter`): one image per
  line, ``{"frame", "camera", "width", "height", "boxes", "scores", "labels"}``.
  Appendable, so a long run resumes where it stopped (`resume_jsonl` drops a torn
  last line left by a kill).
* **COCO results** (`read_coco`, `write_coco`): ``[{"image_id", "category_id",
  "bbox": [x, y, w, h], "score"}]`` plus a COCO-style index (``images`` with
  ``id``, ``file_name``, ``width``, ``height``; ``categories`` with ``id``,
  ``name``) whose file names map images to frames and cameras
  (`ImageCatalog.lookup`).
* **transformers** ``post_process_*`` outputs (`from_transformers`).

Every reader validates: a bad file raises ValueError naming the file, the line
(JSON Lines, 1-based) or entry (COCO, 0-based) and the field. Boxes that reach
outside their image are clipped to it and counted (`DetectionSet.num_clipped`,
`DetectionSet.summary`); a box left with no area (entirely outside its image, or of
zero width or height) is no detection of anything in it: it is dropped and counted
(`DetectionSet.num_dropped`), never silently.
"""

from __future__ import annotations

import errno
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path, PurePosixPath
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from fnp.io import JSONSyntaxError, atomic_write_text, load_json_file, parse_json

__all__ = [
    "DetectionSet",
    "ImageCatalog",
    "ImageDetections",
    "ImageRef",
    "JsonlWriter",
    "clip_boxes",
    "from_transformers",
    "key_from_path",
    "load",
    "read_coco",
    "read_jsonl",
    "resume_jsonl",
    "seek_inputs",
    "write_coco",
    "write_jsonl",
]

StrPath = str | PathLike[str]
Key = tuple[str, str]

#: nuScenes camera channels (also `fnp.data.nuscenes.CAMERAS`; repeated here so that
#: reading a detection file does not import the nuScenes loader).
_NUSCENES_CAMERAS = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)


# ---------------------------------------------------------------------------------------------
# one image


@dataclass(eq=False)
class ImageDetections:
    """One image's 2D detections.

    Attributes:
        frame: KITTI frame id (``"000008"``) or nuScenes sample token.
        camera: KITTI camera folder (``"image_2"``) or nuScenes channel (``"CAM_FRONT"``).
        boxes: (K, 4) float64 ``[x1, y1, x2, y2]``, pixels of the original image.
        scores: (K,) float64 detector scores.
        labels: K class names.
        width, height: the original image size in pixels, None when unknown.
    """

    frame: str
    camera: str
    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    labels: list[str]
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        self.frame = str(self.frame)
        self.camera = str(self.camera)
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        self.labels = [str(s) for s in self.labels]
        if not len(self.boxes) == len(self.scores) == len(self.labels):
            raise ValueError(
                f"ImageDetections {self.frame}/{self.camera}: boxes {self.boxes.shape}, "
                f"scores ({len(self.scores)},) and labels ({len(self.labels)}) differ in length"
            )

    @property
    def key(self) -> Key:
        """``(frame, camera)``."""
        return (self.frame, self.camera)

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def empty(
        cls, frame: str, camera: str, width: int | None = None, height: int | None = None
    ) -> ImageDetections:
        """An image with no detections."""
        return cls(frame, camera, np.zeros((0, 4)), np.zeros(0), [], width, height)

    def to_json(self) -> dict[str, Any]:
        """The JSON Lines record (floats written exactly, so reading it back is lossless)."""
        return {
            "frame": self.frame,
            "camera": self.camera,
            "width": self.width,
            "height": self.height,
            "boxes": self.boxes.tolist(),
            "scores": self.scores.tolist(),
            "labels": list(self.labels),
        }


# ---------------------------------------------------------------------------------------------
# the images of a dataset


@dataclass(frozen=True)
class ImageRef:
    """One image of a dataset.

    Attributes:
        frame, camera: its key.
        file_name: the dataset-relative path used in COCO indexes
            (``image_2/000008.png``, ``samples/CAM_FRONT/<name>.jpg``).
        path: where the image is on disk (None when unknown).
        width, height: pixels, None when unknown.
    """

    frame: str
    camera: str
    file_name: str
    path: Path | None = None
    width: int | None = None
    height: int | None = None


class ImageCatalog:
    """The images of a dataset: validates detections and maps COCO file names to keys.

    Build one with `ImageCatalog.kitti` (a KITTI object folder) or
    `ImageCatalog.nuscenes` (an info file); or from any list of `ImageRef`.
    """

    def __init__(self, refs: Iterable[ImageRef]) -> None:
        self.refs: dict[Key, ImageRef] = {}
        self._by_name: dict[str, Key] = {}
        self._by_base: dict[str, list[Key]] = {}
        for r in refs:
            key = (r.frame, r.camera)
            if key in self.refs:
                raise ValueError(f"image catalog: image {key} listed twice")
            self.refs[key] = r
            name = _norm_name(r.file_name)
            self._by_name[name] = key
            self._by_base.setdefault(PurePosixPath(name).name, []).append(key)

    def __len__(self) -> int:
        return len(self.refs)

    def __contains__(self, key: object) -> bool:
        return key in self.refs

    def frames(self) -> list[str]:
        """Frame ids in catalog order, each once."""
        return list(dict.fromkeys(f for f, _ in self.refs))

    def cameras(self, frame: str) -> list[str]:
        """The cameras of ``frame`` in catalog order."""
        return [c for f, c in self.refs if f == frame]

    def lookup(self, file_name: str) -> Key | None:
        """The key of a COCO ``file_name``: its path relative to the dataset root, or
        any path ending in it, or (if unique) its base name. None when not found."""
        name = _norm_name(file_name)
        if name in self._by_name:
            return self._by_name[name]
        parts = PurePosixPath(name).parts
        for i in range(1, len(parts)):
            key = self._by_name.get("/".join(parts[i:]))
            if key is not None:
                return key
        cands = self._by_base.get(PurePosixPath(name).name, [])
        if len(cands) == 1:
            return cands[0]
        if len(cands) > 1:
            # one base name in several cameras (KITTI image_2/000008.png, image_3/000008.png):
            # the folder names the camera
            parent = PurePosixPath(name).parent.name
            hits = [k for k in cands if k[1] == parent]
            if len(hits) == 1:
                return hits[0]
        return None

    @classmethod
    def kitti(cls, root: StrPath, cameras: Sequence[str] = ("image_2",)) -> ImageCatalog:
        """The images of a KITTI object folder (``root`` or ``root/training``).

        Frames are `fnp.data.kitti.list_frames`; sizes come from the PNG headers (an
        image that is missing gets no size and no path).
        """
        from fnp.data import kitti

        r = Path(root)
        # the layout rule of fnp.data.kitti: <root>/training unless <root> holds calib/
        split = r / "training" if (r / "training").is_dir() and not (r / "calib").is_dir() else r
        refs = []
        for fid in kitti.list_frames(root):
            for cam in cameras:
                p = split / cam / f"{fid}.png"
                w, h = kitti.image_size(p) if p.is_file() else (None, None)
                refs.append(ImageRef(fid, cam, f"{cam}/{fid}.png", p if p.is_file() else None, w, h))
        return cls(refs)

    @classmethod
    def nuscenes(cls, info_path: StrPath, data_root: StrPath | None = None, version: str | None = None,
                 scenes: Sequence[str] | None = None, split: str | None = None) -> ImageCatalog:
        """The cameras of every sample of a nuScenes info file (mmdetection3d v1.x or
        0.x, OpenPCDet with cameras), read by `fnp.data.infos.read_nuscenes_infos`, or of
        the selected scenes of a devkit dataroot (a folder; ``version`` / ``scenes`` /
        ``split`` as `fnp.data.devkit.read_samples`).

        ``.pkl`` files are read by the restricted unpickler of
        `fnp.data.safe_pickle` (nothing in them runs). ``data_root`` (holding
        ``samples/``) defaults to the info's folder.
        File names are ``samples/<CAM>/<name>.jpg``; sizes come from the JPEG headers
        (1600x900 when an image is missing).
        """
        from fnp.data import nuscenes
        from fnp.data.devkit import read_samples

        refs = []
        for sample in read_samples(info_path, data_root, version, scenes, split, max_sweeps=0):
            for cam in sample.cameras:
                p = cam.image_path
                if p.is_file():
                    w, h = nuscenes.jpeg_size(p)
                else:
                    w, h = nuscenes.DEFAULT_IMAGE_SIZE
                rel = _rel_samples(str(p))
                if not rel.startswith("samples/"):
                    rel = f"samples/{cam.name}/{p.name}"
                refs.append(ImageRef(sample.token, cam.name, rel, p if p.is_file() else None, w, h))
        return cls(refs)


def _rel_samples(path: str) -> str:
    """``.../samples/CAM_FRONT/x.jpg`` -> ``samples/CAM_FRONT/x.jpg`` (OpenPCDet may store
    absolute paths)."""
    parts = PurePosixPath(path.replace("\\", "/")).parts
    if "samples" in parts:
        return "/".join(parts[len(parts) - 1 - parts[::-1].index("samples") :])
    return "/".join(parts)


def _norm_name(name: str) -> str:
    s = str(name).replace("\\", "/")
    while s.startswith("./"):
        s = s[2:]
    return s.lstrip("/")


def key_from_path(file_name: str) -> Key:
    """The key of an image path without a catalog: ``.../image_2/000008.png`` ->
    ``("000008", "image_2")``. nuScenes paths need a catalog (their frame is a sample
    token, not in the path): ValueError."""
    p = PurePosixPath(_norm_name(file_name))
    cam = p.parent.name
    if cam in _NUSCENES_CAMERAS:
        raise ValueError(
            f"{file_name!r} is a nuScenes image: pass the info file (--nuscenes INFO) to map it "
            "to its sample token"
        )
    if not cam:
        raise ValueError(f"{file_name!r} has no camera folder (expected e.g. image_2/000008.png)")
    return (p.stem, cam)


# ---------------------------------------------------------------------------------------------
# the set


@dataclass
class DetectionSet:
    """A dataset's 2D detections, keyed by ``(frame, camera)``, in file order.

    Attributes:
        images: key -> `ImageDetections`.
        num_clipped: boxes that reached outside their image and were clipped to it.
        num_dropped: boxes with no area inside their image (entirely outside it, or of
            zero width / height): dropped, and counted here.
        source: the file(s) read, for messages.
    """

    images: dict[Key, ImageDetections] = field(default_factory=dict)
    num_clipped: int = 0
    num_dropped: int = 0
    source: str = ""
    _frame_index: tuple[int, dict[str, list[Key]]] | None = field(default=None, repr=False, compare=False)

    def add(self, item: ImageDetections, where: str = "") -> None:
        """Add one image; ValueError if its key is already there."""
        if item.key in self.images:
            raise ValueError(f"{where or self.source}: image {item.frame}/{item.camera} appears twice")
        self.images[item.key] = item

    def for_frame(self, frame: str) -> dict[str, ImageDetections]:
        """camera -> detections of ``frame`` ({} if none). O(cameras of the frame): an
        index of ``images`` by frame is built once (and again whenever the number of
        images changed), so a dataset's pass over its frames stays linear."""
        index = self._frame_index
        if index is None or index[0] != len(self.images):
            by_frame: dict[str, list[Key]] = {}
            for key in self.images:
                by_frame.setdefault(key[0], []).append(key)
            index = self._frame_index = (len(self.images), by_frame)
        return {k[1]: self.images[k] for k in index[1].get(frame, ()) if k in self.images}

    def frames(self) -> list[str]:
        """Frame ids in file order, each once."""
        return list(dict.fromkeys(f for f, _ in self.images))

    def get(self, frame: str, camera: str) -> ImageDetections | None:
        """One image's detections, None if absent."""
        return self.images.get((frame, camera))

    def __contains__(self, key: object) -> bool:
        return key in self.images

    def __len__(self) -> int:
        return len(self.images)

    def __iter__(self) -> Iterator[ImageDetections]:
        return iter(self.images.values())

    @property
    def num_boxes(self) -> int:
        """Total number of boxes."""
        return sum(len(d) for d in self.images.values())

    def label_counts(self) -> dict[str, int]:
        """class -> number of boxes, most frequent first."""
        counts: dict[str, int] = {}
        for d in self.images.values():
            for lab in d.labels:
                counts[lab] = counts.get(lab, 0) + 1
        return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))

    def summary(self) -> str:
        """One line: images, frames, boxes per class, clipped boxes."""
        per = ", ".join(f"{k} {v}" for k, v in self.label_counts().items()) or "none"
        s = f"{len(self)} images of {len(self.frames())} frames, {self.num_boxes} boxes ({per})"
        if self.num_clipped:
            s += f"; {self.num_clipped} boxes clipped to their image"
        if self.num_dropped:
            s += f"; {self.num_dropped} boxes with no area inside their image dropped"
        return s

    def validate(self, catalog: ImageCatalog, where: str | None = None) -> None:
        """Check every image is in ``catalog`` and its size agrees; fill missing sizes
        from it and clip boxes to them (counted). ValueError names the image."""
        src = where or self.source
        for key, d in self.images.items():
            ref = catalog.refs.get(key)
            if ref is None:
                raise ValueError(
                    f"{src}: image {key[0]}/{key[1]} is not in the dataset ({len(catalog)} images)"
                )
            for name, got, want in (("width", d.width, ref.width), ("height", d.height, ref.height)):
                if got is not None and want is not None and got != want:
                    raise ValueError(
                        f"{src}: image {key[0]}/{key[1]}: {name} {got} differs from the dataset's {want}"
                    )
            if d.width is None or d.height is None:
                d.width = d.width if d.width is not None else ref.width
                d.height = d.height if d.height is not None else ref.height
                self._count(clip_boxes(d))

    def _count(self, clipped: tuple[int, int]) -> None:
        self.num_clipped += clipped[0]
        self.num_dropped += clipped[1]


def clip_boxes(d: ImageDetections) -> tuple[int, int]:
    """Clip ``d``'s boxes in place to ``[0, width] x [0, height]`` (when its size is
    known), then drop the boxes left with no area (and their scores and labels).

    Returns ``(clipped, dropped)``: boxes changed by clipping, boxes removed.
    """
    return _clip_all([d])


def _clip_all(items: Sequence[ImageDetections]) -> tuple[int, int]:
    """`clip_boxes` of every item, as one pass of array operations over all their boxes
    (a detection file has one record per image, with a few boxes each); the counts
    summed."""
    counts = np.array([len(d.boxes) for d in items], np.int64)
    if not counts.sum():
        return 0, 0
    b = np.concatenate([d.boxes for d in items])
    owner = np.repeat(np.arange(len(items)), counts)
    # only images of known size are clipped
    sized = np.array([d.width is not None and d.height is not None for d in items])[owner]
    w = np.array([d.width or 0 for d in items], np.float64)[owner]
    h = np.array([d.height or 0 for d in items], np.float64)[owner]
    lim = np.where(sized[:, None], np.stack([w, h, w, h], axis=1), np.inf)
    c = np.clip(b, np.where(sized[:, None], 0.0, -np.inf), lim)
    clipped = int(np.any(c != b, axis=1).sum())
    # "no area" in float32, the precision the seeker and NMS take the boxes in: a box
    # 1e-6 px wide at x = 100 has none there, and would stop the seek without a file name
    c32 = c.astype(np.float32)
    keep = (c32[:, 2] > c32[:, 0]) & (c32[:, 3] > c32[:, 1])
    ends = np.cumsum(counts)[:-1]
    for d, kb, kk in zip(items, np.split(c, ends), np.split(keep, ends), strict=True):
        if not len(kk):
            continue
        if kk.all():
            d.boxes = kb
        else:
            d.boxes, d.scores = kb[kk], d.scores[kk]
            d.labels = [lab for lab, k in zip(d.labels, kk.tolist(), strict=True) if k]
    return clipped, int((~keep).sum())


#: The largest pixel coordinate a detection file may hold: far beyond any image (boxes
#: are clipped to theirs), and exact in float32, the precision the seeker works in (a
#: 1e39 is finite in the file but infinite there).
_MAX_PIXEL = 1e7

#: the largest magnitude of a box coordinate or score: fnp seeks in float32, where a
#: larger number (1e39, finite in a JSON file) would be inf
F32_MAX = float(np.finfo(np.float32).max)
_BEYOND = f"is beyond float32 (|x| <= {F32_MAX:.4g}), the precision fnp computes in"


def _check_item(d: ImageDetections, where: str) -> None:
    """ValueError naming ``where`` and the field for a non-finite, beyond-float32,
    out-of-range or inverted box, a non-finite or beyond-float32 score or a bad size; the
    message names the image too (frame / camera) and quotes the values as the file has them."""
    if f"{d.frame}/{d.camera}" not in where:
        where = f"{where} (image {d.frame}/{d.camera})"
    for name, v in (("width", d.width), ("height", d.height)):
        if v is not None and v <= 0:
            raise ValueError(f"{where}: '{name}' must be a positive number of pixels, got {v}")
    if len(d) == 0:
        return
    bad = ~np.isfinite(d.boxes).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{where}: 'boxes'[{i}] = {d.boxes[i].tolist()} is not finite")
    big = (np.abs(d.boxes) > F32_MAX).any(axis=1)
    if big.any():
        i = int(np.argmax(big))
        raise ValueError(f"{where}: 'boxes'[{i}] = {d.boxes[i].tolist()} {_BEYOND}")
    bad = (np.abs(d.boxes) > _MAX_PIXEL).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{where}: 'boxes'[{i}] = {d.boxes[i].tolist()} is out of range "
                         f"(expected pixel coordinates within +-{_MAX_PIXEL:g})")
    inv = (d.boxes[:, 2] < d.boxes[:, 0]) | (d.boxes[:, 3] < d.boxes[:, 1])
    if inv.any():
        i = int(np.argmax(inv))
        x1, y1, x2, y2 = d.boxes[i].tolist()
        which = "x2 < x1" if x2 < x1 else "y2 < y1"
        raise ValueError(
            f"{where}: 'boxes'[{i}] = {[x1, y1, x2, y2]} has {which} (expected [x1, y1, x2, y2])"
        )
    bad = ~np.isfinite(d.scores)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{where}: 'scores'[{i}] = {d.scores[i]} is not finite")
    big = np.abs(d.scores) > F32_MAX
    if big.any():
        i = int(np.argmax(big))
        raise ValueError(f"{where}: 'scores'[{i}] = {d.scores[i]} {_BEYOND}")
    for i, lab in enumerate(d.labels):
        if not lab:
            raise ValueError(f"{where}: 'labels'[{i}] is empty")


# ---------------------------------------------------------------------------------------------
# JSON Lines

_FIELDS = ("frame", "camera", "boxes", "scores", "labels")


def _parse_record(rec: Any, where: str, check: bool = True) -> ImageDetections:
    if not isinstance(rec, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(rec).__name__}")
    for k in _FIELDS:
        if k not in rec:
            raise ValueError(f"{where}: missing field '{k}'")
    for k in ("frame", "camera"):
        if not isinstance(rec[k], str | int) or isinstance(rec[k], bool) or rec[k] == "":
            raise ValueError(f"{where}: '{k}' must be a non-empty string, got {rec[k]!r}")
    size: dict[str, int | None] = {}
    for k in ("width", "height"):
        v = rec.get(k)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool)):
            raise ValueError(f"{where}: '{k}' must be an integer number of pixels or null, got {v!r}")
        size[k] = v
    boxes, scores, labels = rec["boxes"], rec["scores"], rec["labels"]
    if not isinstance(boxes, list) or not all(
        type(b) is list and len(b) == 4 and all(type(x) in _NUMBER_TYPES for x in b) for b in boxes
    ):
        raise ValueError(f"{where}: 'boxes' must be a list of [x1, y1, x2, y2] numbers")
    if not isinstance(scores, list) or not all(type(x) in _NUMBER_TYPES for x in scores):
        raise ValueError(f"{where}: 'scores' must be a list of numbers")
    if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
        raise ValueError(f"{where}: 'labels' must be a list of class names")
    if not len(boxes) == len(scores) == len(labels):
        raise ValueError(
            f"{where}: 'boxes' ({len(boxes)}), 'scores' ({len(scores)}) and 'labels' ({len(labels)}) "
            "must have the same length"
        )
    d = ImageDetections(
        str(rec["frame"]), str(rec["camera"]),
        np.array(boxes, dtype=np.float64).reshape(-1, 4), np.array(scores, dtype=np.float64),
        labels, size["width"], size["height"],
    )
    if check:
        _check_item(d, where)
    return d


def _check_and_clip_all(items: Sequence[tuple[str, ImageDetections]]) -> tuple[int, int]:
    """`_check_item` of every ``(where, item)`` as one array pass over all boxes (the
    first bad item, in file order, raises `_check_item`'s message), then `_clip_all`."""
    for where, d in items:  # sizes and labels: plain Python, cheap
        if (d.width is not None and d.width <= 0) or (d.height is not None and d.height <= 0) or (
            "" in d.labels
        ):
            _check_item(d, where)
    counts = np.array([len(d) for _, d in items], np.int64)
    if counts.sum():
        b = np.concatenate([d.boxes for _, d in items])
        sc = np.concatenate([d.scores for _, d in items])
        bad = (~np.isfinite(b).all(axis=1) | (np.abs(b) > _MAX_PIXEL).any(axis=1) | (b[:, 2] < b[:, 0])
               | (b[:, 3] < b[:, 1]) | ~np.isfinite(sc))
        bad |= np.abs(sc) > F32_MAX
        if bad.any():
            where, d = items[int(np.repeat(np.arange(len(items)), counts)[int(np.argmax(bad))])]
            _check_item(d, where)  # raises, naming the line and the field
    return _clip_all([d for _, d in items])


def _is_num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


# what json.loads gives for a JSON number: exactly int or float (so bool is not one); a
# type lookup per value instead of two isinstance calls (a record has 4 numbers per box)
_NUMBER_TYPES = frozenset((int, float))


#: The longest line `read_jsonl` reads (one image's detections are kilobytes).
MAX_LINE_BYTES = 16 * 1024 * 1024


def read_jsonl(path: StrPath, catalog: ImageCatalog | None = None) -> DetectionSet:
    """Read an fnp JSON Lines detection file (blank lines are skipped).

    Args:
        path: the file.
        catalog: the dataset; when given every image must be in it (sizes are
            filled from it where the file has none).

    Raises FileNotFoundError, or ValueError naming the file, the 1-based line and the
    field. An image listed twice is an error. Boxes are clipped to the image (counted).
    The file is streamed, one line of at most `MAX_LINE_BYTES` at a time.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"detection file not found: {p}")
    items, _ = _read_jsonl_items(p, torn_tail=False)
    return _detection_set(p, items, catalog)


def _read_jsonl_items(p: Path, torn_tail: bool) -> tuple[list[tuple[str, ImageDetections]], int | None]:
    """The records of JSON Lines file ``p``, streamed with a bounded line length, and, with
    ``torn_tail``, the byte offset of a torn last line (no final newline, or not JSON: the
    write a kill or a full disk interrupted) that is left out (None if there is none)."""
    items: list[tuple[str, ImageDetections]] = []
    with p.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        n = 0
        while True:
            pos = f.tell()
            # a bounded readline: a 1 GB file without a newline (sparse, binary) is
            # refused after MAX_LINE_BYTES instead of being read whole into memory
            raw = f.readline(MAX_LINE_BYTES + 1)
            if not raw:
                return items, None
            n += 1
            where = f"{p}: line {n}"
            if len(raw) > MAX_LINE_BYTES:
                raise ValueError(f"{where}: longer than {MAX_LINE_BYTES} bytes: not an fnp JSON Lines "
                                 "detection file (one image per line)")
            last = f.tell() >= size
            if torn_tail and last and not raw.endswith(b"\n"):
                return items, pos
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                if torn_tail and last:
                    return items, pos
                raise ValueError(f"{where}: not UTF-8 text (byte {e.start + 1} of the line is "
                                 f"{raw[e.start]:#04x}); corrupt or binary?") from None
            if not line.strip():
                continue
            try:
                rec = parse_json(line, where)
            except JSONSyntaxError:
                if torn_tail and last:
                    return items, pos  # complete-looking, but garbage: the disk filled up mid-write
                raise
            items.append((where, _parse_record(rec, where, check=False)))


def _detection_set(
    p: Path, items: Sequence[tuple[str, ImageDetections]], catalog: ImageCatalog | None
) -> DetectionSet:
    out = DetectionSet(source=str(p))
    out._count(_check_and_clip_all(items))
    for where, d in items:
        out.add(d, where)
    if catalog is not None:
        out.validate(catalog)
    return out


def _dumps(d: ImageDetections) -> str:
    _check_item(d, f"image {d.frame}/{d.camera}")
    # allow_nan=False: a NaN that slipped past the check would write invalid JSON
    return json.dumps(d.to_json(), separators=(", ", ": "), allow_nan=False)


def write_jsonl(path: StrPath, items: Iterable[ImageDetections], *, append: bool = False) -> None:
    """Write detections as fnp JSON Lines, one image per line.

    Without ``append`` the file is replaced atomically; with it the lines are added
    at the end (each flushed as written; see `JsonlWriter`). ValueError for a
    non-finite or inverted box before anything is written.
    """
    lines = [_dumps(d) + "\n" for d in items]
    if not append:
        atomic_write_text(path, "".join(lines))
        return
    with JsonlWriter(path) as w:
        for line in lines:
            w.write_line(line)


class JsonlWriter:
    """Appends images to a JSON Lines file, one flushed line each, so a killed run
    loses at most the line being written (`resume_jsonl` removes it).

    Use as a context manager; ``fsync=True`` also survives a power loss (slower)."""

    def __init__(self, path: StrPath, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._f: TextIO | None = None

    def __enter__(self) -> JsonlWriter:
        self._f = self.path.open("a", encoding="utf-8")
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, d: ImageDetections) -> None:
        """Append one image."""
        self.write_line(_dumps(d) + "\n")

    def write_line(self, line: str) -> None:
        """Append one prepared line (ending in a newline)."""
        if self._f is None:
            raise ValueError(f"{self.path}: JsonlWriter is not open (use it in a with block)")
        self._f.write(line)
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        """Flush and close."""
        if self._f is not None:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()
            self._f = None


def resume_jsonl(path: StrPath, catalog: ImageCatalog | None = None) -> DetectionSet:
    """Prepare a JSON Lines file for appending after an interrupted run.

    A missing file gives an empty set. A last line that is torn (no final newline,
    or not valid JSON: the write a kill interrupted) is cut off the file, so that
    image is detected again; a bad line anywhere else is an error (ValueError as
    `read_jsonl`), and then nothing is cut. The file is streamed as `read_jsonl` reads
    it (a line of at most `MAX_LINE_BYTES`), never read whole. Returns what the file
    holds after the repair.
    """
    p = Path(path)
    if not p.exists():
        return DetectionSet(source=str(p))
    if not p.is_file():
        raise IsADirectoryError(errno.EISDIR, "expected a detection file (JSON Lines), got a folder", str(p))
    items, cut = _read_jsonl_items(p, torn_tail=True)
    if cut is not None:
        with p.open("r+b") as f:
            f.truncate(cut)
            f.flush()
            os.fsync(f.fileno())
    return _detection_set(p, items, catalog)


# ---------------------------------------------------------------------------------------------
# COCO


def _load_json(path: StrPath | Mapping[str, Any] | Sequence[Any], what: str) -> tuple[Any, str]:
    if isinstance(path, str | PathLike):
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{what} not found: {p}")
        try:
            return load_json_file(p), str(p)
        except JSONSyntaxError as e:
            raise ValueError(str(e)) from None
    return path, f"<{what}>"


def _coco_id(v: Any, where: str, name: str) -> Any:
    """A COCO id: an integer or a string (a list or object is no id)."""
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise ValueError(f"{where}: '{name}' must be an integer or a string, got {v!r:.60}")
    return v


def read_coco(
    results: StrPath | Sequence[Mapping[str, Any]],
    index: StrPath | Mapping[str, Any],
    catalog: ImageCatalog | None = None,
) -> DetectionSet:
    """Read COCO detection results with the COCO-style index that names their images.

    Args:
        results: a file (or list) of ``{"image_id", "category_id", "bbox": [x, y, w, h],
            "score"}`` (pixels; w = x2 - x1).
        index: a file (or dict) with ``images`` (``id``, ``file_name``, optional
            ``width``, ``height``) and ``categories`` (``id``, ``name``).
        catalog: the dataset. File names are looked up in it (`ImageCatalog.lookup`)
            and an image not in it is an error; without it the path gives the key
            (``image_2/000008.png`` -> frame 000008, camera image_2; nuScenes
            images need the catalog).

    Every index image is in the result, with no boxes if no entry names it.
    ValueError names the file, the entry and the field.
    """
    res, rsrc = _load_json(results, "COCO results file")
    idx, isrc = _load_json(index, "COCO index file")
    if not isinstance(idx, dict) or not isinstance(idx.get("images"), list):
        raise ValueError(f"{isrc}: expected a COCO index object with an 'images' list")
    if not isinstance(idx.get("categories"), list):
        raise ValueError(f"{isrc}: expected a COCO index with a 'categories' list")
    if isinstance(res, dict) and "annotations" in res:
        res = res["annotations"]  # a GT-style file: its annotations are the boxes
    if not isinstance(res, list):
        raise ValueError(f"{rsrc}: expected a list of COCO result entries")

    cats: dict[Any, str] = {}
    for i, c in enumerate(idx["categories"]):
        if not isinstance(c, dict) or "id" not in c or not isinstance(c.get("name"), str):
            raise ValueError(f"{isrc}: categories[{i}] needs an 'id' and a 'name'")
        cats[_coco_id(c["id"], f"{isrc}: categories[{i}]", "id")] = c["name"]

    out = DetectionSet(source=rsrc)
    by_id: dict[Any, tuple[Key, int | None, int | None]] = {}
    for i, im in enumerate(idx["images"]):
        where = f"{isrc}: images[{i}]"
        if not isinstance(im, dict) or "id" not in im or not isinstance(im.get("file_name"), str):
            raise ValueError(f"{where}: needs an 'id' and a 'file_name'")
        _coco_id(im["id"], where, "id")
        if im["id"] in by_id:
            raise ValueError(f"{where}: image id {im['id']!r} appears twice")
        if catalog is not None:
            key = catalog.lookup(im["file_name"])
            if key is None:
                raise ValueError(f"{where}: file_name {im['file_name']!r} is not an image of the dataset")
        else:
            try:
                key = key_from_path(im["file_name"])
            except ValueError as err:
                raise ValueError(f"{where}: {err}") from None
        w, h = im.get("width"), im.get("height")
        for name, v in (("width", w), ("height", h)):
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v <= 0):
                raise ValueError(f"{where}: '{name}' must be a positive integer, got {v!r}")
        by_id[im["id"]] = (key, w, h)

    rows: dict[Any, list[tuple[list[float], float, str]]] = {k: [] for k in by_id}
    for i, e in enumerate(res):
        where = f"{rsrc}: entry {i}"
        if not isinstance(e, dict):
            raise ValueError(f"{where}: expected an object")
        for k in ("image_id", "category_id", "bbox", "score"):
            if k not in e:
                raise ValueError(f"{where}: missing field '{k}'")
        _coco_id(e["image_id"], where, "image_id")
        _coco_id(e["category_id"], where, "category_id")
        if e["image_id"] not in by_id:
            raise ValueError(f"{where}: 'image_id' {e['image_id']!r} is not in the index {isrc}")
        if e["category_id"] not in cats:
            raise ValueError(
                f"{where}: unknown 'category_id' {e['category_id']!r} (the index has {sorted(cats, key=str)})"
            )
        bb = e["bbox"]
        if not isinstance(bb, list) or len(bb) != 4 or not all(_is_num(x) for x in bb):
            raise ValueError(f"{where}: 'bbox' must be [x, y, w, h] numbers, got {bb!r}")
        x, y, w, h = (float(v) for v in bb)
        if not all(math.isfinite(v) for v in (x, y, w, h)):
            raise ValueError(f"{where}: 'bbox' {bb} is not finite")
        if not all(abs(v) <= F32_MAX for v in (x, y, x + w, y + h)):
            raise ValueError(f"{where}: 'bbox' {bb} {_BEYOND}")
        if w < 0 or h < 0:
            raise ValueError(
                f"{where}: 'bbox' {bb} has a negative {'w (x2 < x1)' if w < 0 else 'h (y2 < y1)'}"
            )
        s = e["score"]
        if not _is_num(s) or not math.isfinite(float(s)):
            raise ValueError(f"{where}: 'score' must be a finite number, got {s!r}")
        if abs(float(s)) > F32_MAX:
            raise ValueError(f"{where}: 'score' {s!r} {_BEYOND}")
        rows[e["image_id"]].append(([x, y, x + w, y + h], float(s), cats[e["category_id"]]))

    for iid, (key, w, h) in by_id.items():
        r = rows[iid]
        d = ImageDetections(
            key[0], key[1], np.array([b for b, _, _ in r], dtype=np.float64).reshape(-1, 4),
            np.array([s for _, s, _ in r], dtype=np.float64), [c for _, _, c in r], w, h,
        )
        out._count(clip_boxes(d))
        out.add(d, f"{isrc}: image {key[0]}/{key[1]}")
    if catalog is not None:
        out.validate(catalog)
    return out


def write_coco(
    results_path: StrPath,
    items: Iterable[ImageDetections],
    index_path: StrPath | None = None,
    *,
    catalog: ImageCatalog | None = None,
    classes: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Write COCO results (``bbox`` = [x, y, w, h], w = x2 - x1) and, optionally, the index.

    Image ids are 1.. in item order; category ids 1.. in ``classes`` order (default:
    class names sorted). File names come from ``catalog`` (the dataset-relative
    path) or are ``<camera>/<frame>.png``. Both files are written atomically.

    Returns the index dict.
    """
    items = list(items)
    names = list(classes) if classes is not None else sorted({lab for d in items for lab in d.labels})
    cat_id = {n: i + 1 for i, n in enumerate(names)}
    images, res = [], []
    for i, d in enumerate(items, start=1):
        _check_item(d, f"image {d.frame}/{d.camera}")
        ref = catalog.refs.get(d.key) if catalog is not None else None
        if catalog is not None and ref is None:
            raise ValueError(f"write_coco: image {d.frame}/{d.camera} is not in the dataset")
        images.append({
            "id": i,
            "file_name": ref.file_name if ref is not None else f"{d.camera}/{d.frame}.png",
            "width": d.width, "height": d.height, "frame": d.frame, "camera": d.camera,
        })
        for b, s, lab in zip(d.boxes.tolist(), d.scores.tolist(), d.labels, strict=True):
            if lab not in cat_id:
                raise ValueError(
                    f"write_coco: image {d.frame}/{d.camera}: label {lab!r} not in classes {names}"
                )
            res.append({
                "image_id": i, "category_id": cat_id[lab],
                "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "score": s,
            })
    index = {"images": images, "categories": [{"id": cat_id[n], "name": n} for n in names]}
    atomic_write_text(results_path, json.dumps(res, allow_nan=False))
    if index_path is not None:
        atomic_write_text(index_path, json.dumps(index, allow_nan=False))
    return index


# ---------------------------------------------------------------------------------------------
# transformers


def _to_numpy(x: Any) -> NDArray[Any]:
    if hasattr(x, "detach"):  # a torch tensor, without importing torch
        x = x.detach().float().cpu().numpy() if x.is_floating_point() else x.detach().cpu().numpy()
    return np.asarray(x)


def from_transformers(
    result: Mapping[str, Any],
    frame: str,
    camera: str,
    *,
    classes: Sequence[str] | None = None,
    text_to_class: Mapping[str, str] | None = None,
    width: int | None = None,
    height: int | None = None,
) -> ImageDetections:
    """One image's ``post_process_*`` output (a dict of ``boxes`` (K, 4) xyxy,
    ``scores`` (K,), ``labels`` (K,) and/or ``text_labels``) as `ImageDetections`.

    The class of box k is, in order: ``classes[labels[k]]`` when ``classes`` is
    given and labels are query indices (OWL-ViT / OWLv2: one entry per prompt,
    mapping prompt -> class); else ``text_to_class[text_labels[k]]`` (Grounding DINO
    returns phrases); else the text label or label itself. Boxes must already be in
    original-image pixels (pass ``target_sizes``); with ``width`` / ``height`` they
    are clipped to the image. ValueError for a label with no class.
    """
    boxes = _to_numpy(result["boxes"]).astype(np.float64).reshape(-1, 4)
    scores = _to_numpy(result["scores"]).astype(np.float64).reshape(-1)
    k = len(scores)
    raw_labels = result.get("labels")
    texts = result.get("text_labels")
    names: list[str] = []
    for i in range(k):
        if classes is not None and raw_labels is not None and not isinstance(raw_labels, list | tuple):
            q = int(_to_numpy(raw_labels).reshape(-1)[i])
            if not 0 <= q < len(classes):
                raise ValueError(f"from_transformers: label {q} out of range for {len(classes)} prompts")
            names.append(classes[q])
            continue
        t = texts[i] if texts is not None else (raw_labels[i] if raw_labels is not None else None)
        if t is None:
            raise ValueError(f"from_transformers: box {i} has no label or text label")
        t = str(t) if not hasattr(t, "item") else str(t.item())
        if text_to_class is not None:
            if t not in text_to_class:
                raise ValueError(f"from_transformers: text label {t!r} maps to no class")
            t = text_to_class[t]
        names.append(t)
    d = ImageDetections(frame, camera, boxes, scores, names, width, height)
    _check_item(d, f"from_transformers {frame}/{camera}")
    clip_boxes(d)
    return d


# ---------------------------------------------------------------------------------------------
# into the seeker


def seek_inputs(dets: ImageDetections | Mapping[str, ImageDetections], calib: Any) -> dict[str, Any]:
    """One frame's detections as `fnp.seek` keyword arguments.

    Args:
        dets: one image's `ImageDetections`, or camera -> `ImageDetections` for a rig.
        calib: one `fnp.Calib`, a list of them, or camera -> `Calib`. With several
            cameras each detection's camera is found by name (``Calib.name`` or the
            dict key); a single camera takes any detections.

    Returns ``{"boxes2d": (K, 4), "labels": K names, "scores": (K,), "cameras": (K,)
    indices into "calib", "calib": the list of cameras}``, the images concatenated in
    ``dets`` order. ValueError names a camera that the rig lacks.
    """
    from fnp.calib import Calib

    if isinstance(dets, ImageDetections):
        items = [dets]
    elif isinstance(dets, Mapping):
        items = list(dets.values())
        for cam, d in dets.items():
            if not isinstance(d, ImageDetections) or d.camera != cam:
                raise ValueError(f"dets[{cam!r}]: expected that camera's ImageDetections, got {d!r:.80}")
    else:
        raise ValueError(
            f"dets: expected ImageDetections or {{camera: ImageDetections}}, got {type(dets).__name__}"
        )
    if isinstance(calib, Calib):
        rig, names = [calib], [calib.name]
    elif isinstance(calib, Mapping):
        rig, names = list(calib.values()), [str(k) for k in calib]
    else:
        rig = list(calib)
        names = [getattr(c, "name", "") for c in rig]
    if len(rig) == 1:
        index = {d.camera: 0 for d in items}  # one camera: every image is its image
        if len(items) > 1:
            raise ValueError(f"dets: {len(items)} cameras' detections for one calib; pass the rig")
    else:
        index = {n: i for i, n in enumerate(names)}
        if len(index) != len(rig) or "" in index:
            raise ValueError(f"calib: a rig of {len(rig)} cameras needs distinct camera names, got {names}")
    cams: list[int] = []
    for d in items:
        if d.camera not in index:
            raise ValueError(f"dets: camera {d.camera!r} (frame {d.frame}) is not in the rig {names}")
        cams.extend([index[d.camera]] * len(d))
    return {
        "boxes2d": np.concatenate([d.boxes for d in items]) if items else np.zeros((0, 4)),
        "labels": [lab for d in items for lab in d.labels],
        "scores": np.concatenate([d.scores for d in items]) if items else np.zeros(0),
        "cameras": np.asarray(cams, dtype=np.int64),
        "calib": rig,
    }


# ---------------------------------------------------------------------------------------------
# any file


def load(
    path: StrPath,
    *,
    coco_index: StrPath | Mapping[str, Any] | None = None,
    catalog: ImageCatalog | None = None,
) -> DetectionSet:
    """Read a detection file: fnp JSON Lines or COCO results, told apart by content.

    A file whose first non-blank character is ``[`` is COCO results (and needs
    ``coco_index``); a ``.json`` file holding one object with ``annotations`` is
    COCO too; anything else is JSON Lines. ``catalog`` validates the images (see
    `read_jsonl`, `read_coco`).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"detection file not found: {p}")
    with p.open("rb") as f:
        head = f.read(4096).lstrip()
    is_coco = head.startswith(b"[")
    if not is_coco and p.suffix == ".json" and head.startswith(b"{"):
        try:
            obj = load_json_file(p)
            is_coco = isinstance(obj, dict) and "annotations" in obj
        except JSONSyntaxError:
            is_coco = False
    if is_coco:
        if coco_index is None:
            raise ValueError(
                f"{p}: COCO results need the COCO index that names their images (coco_index=, --coco-index)"
            )
        return read_coco(p, coco_index, catalog)
    return read_jsonl(p, catalog)
