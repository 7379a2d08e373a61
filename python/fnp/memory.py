"""Memory bank Q of the Remote Propagator, and the training-time label merge.

The bank is a class-wise, fixed-capacity queue of objects (paper §3.3). Each
object keeps its box, its points **in the box frame** (translated to the box
centre, rotated by -heading, every channel kept), its class, confidence,
source and frame id. The geometry simulator (`fnp.simulate`) pastes them into
other frames.

Where this module departs from the authors' code (docs/reference.md §3.5, §8 items 13
and 15), the `fixed` preset is the default and `reference` reproduces the code:

* lifetime: one bank per process, kept across epochs. ``BankConfig.reference()``
  sets ``reset_each_epoch`` so `MemoryBank.on_epoch_start` empties it, like the
  authors' per-DataLoader-worker, per-epoch bank.
* capacity is a hard limit. The authors decide "full" from a start-of-frame
  snapshot, so a queue can briefly exceed 60; that is *not* reproduced.
* sources: ``reference`` admits detector pseudo-labels only (``COPY_ST_ONLY``);
  ``fixed`` admits all four sources of the paper (base GT, seeker, detector,
  simulated).

On-disk format (version 1), one uncompressed ``.npz`` read with
``allow_pickle=False``. Objects are stored class by class (ascending label),
each class in queue order. K = number of objects, P = total points, D = 3+C::

    header     0-d str    JSON: {"format": "fnp.MemoryBank", "version": 1,
                          "config": {...BankConfig...}, "n_objects": K,
                          "n_points": P, "point_dim": D | null,
                          "point_dtype": numpy dtype str, "schema": {...}}
    labels     (K,)   int64    class label
    boxes      (K, 7) float64  box [x, y, z, dx, dy, dz, heading] where found (m, rad)
    scores     (K,)   float64  confidence
    sources    (K,)   int8     `Source` value
    frame_ids  (K,)   str      frame the object came from
    offsets    (K+1,) int64    object k's points are points[offsets[k]:offsets[k+1]]
    points     (P, D) point_dtype  box-frame points, all channels, original order

Writes are atomic (temporary file in the same directory, fsync, `os.replace`),
so a crash mid-save leaves the previous file intact. Every zip member carries a
CRC32 that is checked on read; a truncated, corrupt or inconsistent file raises
`ValueError`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core

__all__ = [
    "BANK_FORMAT",
    "BANK_FORMAT_VERSION",
    "EGO_BOX",
    "BankConfig",
    "BankObject",
    "MemoryBank",
    "MergedLabels",
    "Source",
    "merge_pseudo_labels",
    "to_box_frame",
]

BANK_FORMAT = "fnp.MemoryBank"
BANK_FORMAT_VERSION = 1

#: The authors' fixed ego-vehicle box (LiDAR frame), ``[0, -1, -1, 5, 3, 8, pi/2]``.
EGO_BOX: NDArray[np.float64] = np.array([0.0, -1.0, -1.0, 5.0, 3.0, 8.0, np.pi / 2])
EGO_BOX.setflags(write=False)


class Source(IntEnum):
    """Where a bank object (or a pseudo-label) came from."""

    BASE_GT = 0
    SEEKER = 1
    DETECTOR = 2
    SIMULATED = 3


_SCHEMA: dict[str, str] = {
    "labels": "(K,) int64 class label",
    "boxes": "(K, 7) float64 [x, y, z, dx, dy, dz, heading], LiDAR frame, m / rad",
    "scores": "(K,) float64 confidence",
    "sources": "(K,) int8 fnp.memory.Source",
    "frame_ids": "(K,) str frame id",
    "offsets": "(K+1,) int64 CSR offsets into points",
    "points": "(P, D) point_dtype box-frame points, all channels",
}


# ---------------------------------------------------------------------------
# Objects and configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BankObject:
    """One object of the bank.

    Attributes:
        box: (7,) float64 box where the object was found, LiDAR frame (m, rad).
        points: (n, 3+C) the object's points in the box frame (origin at the
            box centre, x along the heading), every channel kept.
        label: class label.
        score: confidence in [0, 1] (any real works; higher is better).
        source: `Source`.
        frame_id: the frame it was found in.
    """

    box: NDArray[np.float64]
    points: NDArray[Any]
    label: int
    score: float
    source: Source
    frame_id: str

    def same_as(self, other: BankObject) -> bool:
        """Exact equality of every field, dtypes included."""
        return (
            self.label == other.label
            and self.score == other.score
            and self.source == other.source
            and self.frame_id == other.frame_id
            and self.points.dtype == other.points.dtype
            and np.array_equal(self.box, other.box)
            and np.array_equal(self.points, other.points)
        )


@dataclass(frozen=True)
class BankConfig:
    """Admission and lifetime rules of `MemoryBank`.

    Attributes:
        capacity: objects per class, a hard limit (authors: 60).
        min_points: an object needs at least this many points inside its box.
        min_range: and its centre at least this far from the sensor (m, 3D norm,
            as the authors' ``norm(centre) >= min_dist``).
        reset_each_epoch: `MemoryBank.on_epoch_start` empties the bank
            (``reference`` only: the authors' bank dies with the DataLoader
            workers every epoch).
        sources: sources admitted; None = all.
        classes: class labels kept; None = any. Objects of other classes are
            refused.
        margin: xy margin of the point-in-box test (m), as `fnp.points_in_boxes`.
    """

    capacity: int = 60
    min_points: int = 5
    min_range: float = 3.0
    reset_each_epoch: bool = False
    sources: frozenset[Source] | None = None
    classes: frozenset[int] | None = None
    margin: float = 0.0

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {self.capacity}")
        if self.min_points < 0:
            raise ValueError(f"min_points must be >= 0, got {self.min_points}")
        if not np.isfinite(self.min_range) or self.min_range < 0:
            raise ValueError(f"min_range must be finite and >= 0, got {self.min_range}")
        if self.sources is not None:
            object.__setattr__(self, "sources", frozenset(Source(s) for s in self.sources))
        if self.classes is not None:
            object.__setattr__(self, "classes", frozenset(int(c) for c in self.classes))

    @classmethod
    def fixed(cls, classes: Iterable[int] | None = None, capacity: int = 60) -> BankConfig:
        """Product default: persistent bank, all four sources, hard capacity."""
        return cls(
            capacity=capacity,
            classes=None if classes is None else frozenset(classes),
        )

    @classmethod
    def reference(cls, classes: Iterable[int] | None = None, capacity: int = 60) -> BankConfig:
        """The authors' code: detector labels only, reset every epoch."""
        return cls(
            capacity=capacity,
            reset_each_epoch=True,
            sources=frozenset({Source.DETECTOR}),
            classes=None if classes is None else frozenset(classes),
        )

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (used in the file header)."""
        d = dataclasses.asdict(self)
        d["sources"] = None if self.sources is None else sorted(int(s) for s in self.sources)
        d["classes"] = None if self.classes is None else sorted(self.classes)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> BankConfig:
        """Inverse of `to_json`; unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - names
        if extra:
            raise ValueError(f"unknown BankConfig keys {sorted(extra)}")
        kw = dict(d)
        if kw.get("sources") is not None:
            kw["sources"] = frozenset(Source(int(s)) for s in kw["sources"])
        if kw.get("classes") is not None:
            kw["classes"] = frozenset(int(c) for c in kw["classes"])
        return cls(**kw)


def to_box_frame(points: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """(n, 3+C) LiDAR-frame points, (7,) box -> (n, 3+C) float64 box-frame points.

    Translate by -centre, rotate by -heading about z; other channels unchanged.
    """
    p = np.array(points, dtype=np.float64, copy=True, ndmin=2)
    b = np.asarray(box, dtype=np.float64).reshape(7)
    c, s = np.cos(b[6]), np.sin(b[6])
    x = p[:, 0] - b[0]
    y = p[:, 1] - b[1]
    p[:, 0] = c * x + s * y
    p[:, 1] = -s * x + c * y
    p[:, 2] -= b[2]
    return p


# ---------------------------------------------------------------------------
# The bank
# ---------------------------------------------------------------------------


class MemoryBank:
    """Class-wise fixed-capacity queue of objects, ranked by confidence.

    Admission (`admit`): an object needs ``>= min_points`` scene points inside
    its box and its centre ``>= min_range`` m from the sensor. A class queue
    that is not full appends; a full one replaces its lowest-confidence entry
    (the first such, in queue order) only if the newcomer is strictly more
    confident. Hence, whatever the order of admissions, the kept objects of a
    class are the ``capacity`` most confident of those that passed admission
    (ties: the earlier one stays).

    Create one bank per process and keep it across epochs (`on_epoch_start`
    only empties it under ``BankConfig.reference()``).
    """

    def __init__(self, config: BankConfig | None = None) -> None:
        self._config = config if config is not None else BankConfig()
        self._queues: dict[int, list[BankObject]] = {}
        self._point_dim: int | None = None
        self._point_dtype: np.dtype[Any] | None = None

    # -- inspection ---------------------------------------------------------

    @property
    def config(self) -> BankConfig:
        return self._config

    @property
    def capacity(self) -> int:
        return self._config.capacity

    @property
    def point_dim(self) -> int | None:
        """D = 3+C of the stored points, fixed by the first object (None while empty)."""
        return self._point_dim

    @property
    def point_dtype(self) -> np.dtype[Any] | None:
        """dtype of the stored points, fixed by the first object."""
        return self._point_dtype

    def classes(self) -> tuple[int, ...]:
        """Labels that have at least one object, ascending."""
        return tuple(sorted(k for k, q in self._queues.items() if q))

    def queue(self, label: int) -> tuple[BankObject, ...]:
        """The objects of one class, in queue order (empty tuple if none)."""
        return tuple(self._queues.get(int(label), ()))

    def queues(self) -> dict[int, tuple[BankObject, ...]]:
        """{label: objects} for every non-empty class."""
        return {k: tuple(self._queues[k]) for k in self.classes()}

    def __len__(self) -> int:
        return sum(len(q) for q in self._queues.values())

    def __iter__(self) -> Iterator[BankObject]:
        for k in self.classes():
            yield from self._queues[k]

    def __repr__(self) -> str:
        sizes = {k: len(self._queues[k]) for k in self.classes()}
        return f"MemoryBank(capacity={self.capacity}, sizes={sizes})"

    def same_as(self, other: MemoryBank) -> bool:
        """Exact equality: config, queue order, every field of every object."""
        if self._config != other._config or self.classes() != other.classes():
            return False
        return all(
            len(self._queues[k]) == len(other._queues[k])
            and all(a.same_as(b) for a, b in zip(self._queues[k], other._queues[k], strict=True))
            for k in self.classes()
        )

    # -- lifetime -----------------------------------------------------------

    def clear(self) -> None:
        """Remove every object (the point dim and dtype are forgotten too)."""
        self._queues.clear()
        self._point_dim = None
        self._point_dtype = None

    def on_epoch_start(self) -> None:
        """Call at the start of each epoch: empties the bank only if
        ``config.reset_each_epoch`` (the authors' behaviour)."""
        if self._config.reset_each_epoch:
            self.clear()

    # -- admission ----------------------------------------------------------

    def add(self, obj: BankObject) -> bool:
        """Offer one already-built object (no point-count or range test).

        Applies the class / source filters and the confidence replacement
        rule. Returns True if the object is now in the bank.
        """
        cfg = self._config
        if cfg.classes is not None and obj.label not in cfg.classes:
            return False
        if cfg.sources is not None and obj.source not in cfg.sources:
            return False
        pts = obj.points
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points: expected (n, 3+C), got shape {pts.shape}")
        if self._point_dim is None:
            self._point_dim = int(pts.shape[1])
            self._point_dtype = pts.dtype
        elif pts.shape[1] != self._point_dim or pts.dtype != self._point_dtype:
            raise ValueError(
                f"points: the bank stores (n, {self._point_dim}) {self._point_dtype}, "
                f"got {pts.shape} {pts.dtype}"
            )
        q = self._queues.setdefault(int(obj.label), [])
        if len(q) < cfg.capacity:
            q.append(obj)
            return True
        # Full: the weakest entry goes only for a strictly better newcomer, so
        # equal-confidence churn cannot evict older objects.
        worst = min(range(len(q)), key=lambda i: q[i].score)
        if obj.score > q[worst].score:
            q[worst] = obj
            return True
        return False

    def admit(
        self,
        points: ArrayLike,
        boxes: ArrayLike,
        labels: ArrayLike,
        scores: ArrayLike,
        source: Source | int | ArrayLike,
        frame_id: str | int,
    ) -> NDArray[np.bool_]:
        """Offer a frame's boxes to the bank.

        Args:
            points: (N, 3+C) scene points, LiDAR frame (m); all channels are kept.
            boxes: (M, 7) candidate boxes.
            labels: (M,) int class labels.
            scores: (M,) confidences.
            source: one `Source` for all, or (M,) per box.
            frame_id: id of this frame (stored as str).

        Returns:
            (M,) bool: which boxes entered the bank. Candidates are visited in
            descending confidence (stable), as the authors do.
        """
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points: expected (N, 3+C), got shape {pts.shape}")
        b = np.asarray(boxes, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 7:
            raise ValueError(f"boxes: expected shape (M, 7), got {b.shape}")
        m = b.shape[0]
        lab_in = np.asarray(labels).reshape(-1)
        if lab_in.size and lab_in.dtype.kind not in "iu":
            raise ValueError(
                f"labels: expected integer class ids, got dtype {lab_in.dtype} ({lab_in[:3].tolist()} ...)"
            )
        lab = lab_in.astype(np.int64)
        sc = np.asarray(scores, dtype=np.float64).reshape(-1)
        src = np.broadcast_to(np.asarray(source, dtype=np.int64), (m,))
        if lab.shape[0] != m or sc.shape[0] != m:
            raise ValueError(f"labels / scores: expected ({m},), got {lab.shape} / {sc.shape}")
        admitted = np.zeros(m, dtype=np.bool_)
        if m == 0:
            return admitted
        cfg = self._config
        # Cheap vectorised gates first; only survivors go to the point kernel.
        ok = np.isfinite(b).all(axis=1) & (b[:, 3] > 0) & (b[:, 4] > 0) & (b[:, 5] > 0)
        ok &= np.linalg.norm(b[:, :3], axis=1) >= cfg.min_range
        if cfg.classes is not None:
            ok &= np.isin(lab, np.fromiter(cfg.classes, dtype=np.int64))
        if cfg.sources is not None:
            ok &= np.isin(src, np.fromiter((int(s) for s in cfg.sources), dtype=np.int64))
        cand = np.flatnonzero(ok)
        if cand.size == 0:
            return admitted
        offsets, idx = _core.points_in_boxes_indices(pts, b[cand], cfg.margin)
        counts = np.diff(offsets)
        order = np.argsort(-sc[cand], kind="stable")
        fid = str(frame_id)
        for j in order:
            if counts[j] < cfg.min_points:
                continue
            i = int(cand[j])
            inside = pts[idx[offsets[j] : offsets[j + 1]]]
            local = to_box_frame(inside, b[i]).astype(inside.dtype, copy=False)
            obj = BankObject(
                box=b[i].copy(),
                points=local,
                label=int(lab[i]),
                score=float(sc[i]),
                source=Source(int(src[i])),
                frame_id=fid,
            )
            admitted[i] = self.add(obj)
        return admitted

    # -- persistence --------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the bank atomically to ``path`` (format in the module docstring).

        The data go to a temporary file in the same directory, which is
        flushed, fsynced and then renamed over ``path`` with `os.replace`; on
        any error the temporary file is removed and ``path`` is untouched.
        """
        path = Path(path)
        objs = list(self)
        k = len(objs)
        dim = self._point_dim
        dtype = self._point_dtype if self._point_dtype is not None else np.dtype(np.float32)
        if k:
            points = np.concatenate([o.points for o in objs], axis=0)
            counts = np.array([o.points.shape[0] for o in objs], dtype=np.int64)
        else:
            points = np.zeros((0, dim or 0), dtype=dtype)
            counts = np.zeros(0, dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        header = {
            "format": BANK_FORMAT,
            "version": BANK_FORMAT_VERSION,
            "config": self._config.to_json(),
            "n_objects": k,
            "n_points": int(points.shape[0]),
            "point_dim": dim,
            "point_dtype": dtype.str,
            "schema": _SCHEMA,
        }
        frame_ids = [o.frame_id for o in objs]
        arrays: dict[str, NDArray[Any]] = {
            "header": np.array(json.dumps(header, sort_keys=True)),
            "labels": np.array([o.label for o in objs], dtype=np.int64),
            "boxes": np.array([o.box for o in objs], dtype=np.float64).reshape(k, 7),
            "scores": np.array([o.score for o in objs], dtype=np.float64),
            "sources": np.array([int(o.source) for o in objs], dtype=np.int8),
            "frame_ids": np.array(frame_ids, dtype=str) if k else np.zeros(0, dtype="<U1"),
            "offsets": offsets,
            "points": points,
        }
        directory = path.parent if str(path.parent) else Path(".")
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)  # type: ignore[arg-type]
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            # Leave nothing behind; the previous file at `path` is untouched.
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        _fsync_dir(directory)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MemoryBank:
        """Read a bank written by `save`.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is truncated, corrupt, of another format or
                version, or internally inconsistent.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no memory bank file at {path}")
        what = f"{path}: not a valid {BANK_FORMAT} file"
        try:
            with np.load(path, allow_pickle=False) as z:
                names = set(z.files)
                missing = {"header", *_SCHEMA} - names
                if missing:
                    raise ValueError(f"missing arrays {sorted(missing)}")
                data = {n: z[n] for n in ("header", *_SCHEMA)}
        except (zipfile.BadZipFile, OSError, EOFError, KeyError, ValueError) as e:
            raise ValueError(f"{what} (truncated or corrupt?): {e}") from e
        try:
            return cls._from_arrays(data)
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"{what}: {e}") from e

    @classmethod
    def _from_arrays(cls, a: Mapping[str, NDArray[Any]]) -> MemoryBank:
        header = json.loads(str(a["header"][()]))
        if not isinstance(header, dict) or header.get("format") != BANK_FORMAT:
            raise ValueError("header format field is not 'fnp.MemoryBank'")
        version = header.get("version")
        if version != BANK_FORMAT_VERSION:
            raise ValueError(f"unsupported format version {version!r} (this fnp reads 1)")
        config = BankConfig.from_json(header["config"])
        k = int(header["n_objects"])
        labels, boxes, scores = a["labels"], a["boxes"], a["scores"]
        sources, frame_ids, offsets, points = (
            a["sources"],
            a["frame_ids"],
            a["offsets"],
            a["points"],
        )
        expect = {
            "labels": (labels, (k,), np.int64),
            "boxes": (boxes, (k, 7), np.float64),
            "scores": (scores, (k,), np.float64),
            "sources": (sources, (k,), np.int8),
            "offsets": (offsets, (k + 1,), np.int64),
        }
        for name, (arr, shape, dt) in expect.items():
            if arr.shape != shape or arr.dtype != dt:
                raise ValueError(
                    f"{name}: expected {shape} {np.dtype(dt)}, got {arr.shape} {arr.dtype}"
                )
        if frame_ids.shape != (k,) or frame_ids.dtype.kind != "U":
            raise ValueError(
                f"frame_ids: expected ({k},) str, got {frame_ids.shape} {frame_ids.dtype}"
            )
        dim = header["point_dim"]
        if points.ndim != 2 or points.dtype.str != header["point_dtype"]:
            raise ValueError(
                f"points: dtype {points.dtype.str} / ndim {points.ndim} mismatch header"
            )
        if k and (dim is None or points.shape[1] != dim or dim < 3):
            raise ValueError(f"points: expected (P, {dim}), got {points.shape}")
        if points.shape[0] != int(header["n_points"]):
            raise ValueError("points: row count does not match header n_points")
        if offsets[0] != 0 or offsets[-1] != points.shape[0] or np.any(np.diff(offsets) < 0):
            raise ValueError("offsets: not a valid CSR index into points")
        if not np.isin(sources, [int(s) for s in Source]).all():
            raise ValueError("sources: unknown Source value")
        bank = cls(config)
        for i in range(k):
            obj = BankObject(
                box=boxes[i].copy(),
                points=points[offsets[i] : offsets[i + 1]].copy(),
                label=int(labels[i]),
                score=float(scores[i]),
                source=Source(int(sources[i])),
                frame_id=str(frame_ids[i]),
            )
            q = bank._queues.setdefault(obj.label, [])
            if len(q) >= config.capacity:
                raise ValueError(f"class {obj.label} holds more than capacity={config.capacity}")
            q.append(obj)
        if k:
            bank._point_dim = int(dim)
            bank._point_dtype = points.dtype
        return bank


def _fsync_dir(directory: Path) -> None:
    """fsync a directory so the rename itself is durable (POSIX; best effort)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------
# Merging seeker and detector pseudo-labels (docs/reference.md §3.4, §8 item 15)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MergedLabels:
    """Output of `merge_pseudo_labels`; all arrays are parallel, length K.

    Attributes:
        boxes: (K, 7) float64.
        scores: (K,) float64 (GLIP score for seeker boxes, detector score otherwise).
        labels: (K,) int64.
        sources: (K,) int8 `Source` (SEEKER or DETECTOR).
        index: (K,) int64 row in the seeker array (source SEEKER) or the
            detector array (source DETECTOR).
    """

    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    labels: NDArray[np.int64]
    sources: NDArray[np.int8]
    index: NDArray[np.int64] = field(repr=False)

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def select(self, source: Source) -> MergedLabels:
        """The rows of one source."""
        m = self.sources == int(source)
        return MergedLabels(
            self.boxes[m], self.scores[m], self.labels[m], self.sources[m], self.index[m]
        )


def _as_boxes(x: ArrayLike | None) -> NDArray[np.float64]:
    if x is None:
        return np.zeros((0, 7))
    return np.asarray(x, dtype=np.float64).reshape(-1, 7)


def _iou_bev(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float32]:
    # The kernel returns (0, 0) when b is empty; callers want (Ma, 0).
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]), dtype=np.float32)
    return _core.iou_bev(a, b)


def merge_pseudo_labels(
    seeker_boxes: ArrayLike,
    seeker_scores: ArrayLike,
    seeker_labels: ArrayLike,
    detector_boxes: ArrayLike,
    detector_scores: ArrayLike,
    detector_labels: ArrayLike,
    gt_boxes: ArrayLike | None = None,
    *,
    nms_iou: float = 0.1,
    gt_iou: float = 0.1,
    ego_box: ArrayLike | None = EGO_BOX,
    previous_boxes: ArrayLike | None = None,
    previous_labels: ArrayLike | None = None,
    consistency_iou: float = 0.3,
) -> MergedLabels:
    """Merge seeker and detector pseudo-labels the way the authors' loader does.

    1. (optional, off by default) cross-round consistency: when
       ``previous_boxes`` (last round's detector labels) is given, a detector
       box is kept only if a previous box *of the same class* has BEV IoU
       ``>= consistency_iou`` with it. The authors only log this statistic;
       it runs before the NMS so a dropped box cannot suppress others.
    2. Empty boxes (dx <= 0 or dy <= 0) are dropped. The authors drop them
       last, but an empty box has zero area, so it cannot suppress anything
       in the NMS: dropping first gives the same result.
    3. Class-agnostic rotated-BEV NMS at ``nms_iou`` over seeker + detector
       boxes, by raw score (GLIP and detector scores mixed, as in the code).
    4. Drop boxes whose BEV IoU with any GT box or the ego box is ``> gt_iou``.

    Args:
        seeker_boxes / detector_boxes: (Ms, 7) / (Md, 7) boxes.
        seeker_scores, seeker_labels / detector_scores, detector_labels: (Ms,) / (Md,).
        gt_boxes: (Mg, 7) known-class GT (after GT sampling), or None.
        ego_box: (7,) box also rejected against; None to skip.
        previous_boxes, previous_labels: (Mp, 7), (Mp,) last round's detector labels.

    Returns:
        `MergedLabels`, seeker rows first then detector rows, each in input order.
    """
    sb, db = _as_boxes(seeker_boxes), _as_boxes(detector_boxes)
    ss = np.asarray(seeker_scores, dtype=np.float64).reshape(-1)
    ds = np.asarray(detector_scores, dtype=np.float64).reshape(-1)
    sl = np.asarray(seeker_labels).reshape(-1).astype(np.int64)
    dl = np.asarray(detector_labels).reshape(-1).astype(np.int64)
    if ss.shape[0] != sb.shape[0] or sl.shape[0] != sb.shape[0]:
        raise ValueError("seeker boxes / scores / labels lengths differ")
    if ds.shape[0] != db.shape[0] or dl.shape[0] != db.shape[0]:
        raise ValueError("detector boxes / scores / labels lengths differ")
    det_keep = np.ones(db.shape[0], dtype=np.bool_)
    if previous_boxes is not None:
        pb = _as_boxes(previous_boxes)
        if previous_labels is None:
            raise ValueError("previous_labels is required with previous_boxes")
        pl = np.asarray(previous_labels).reshape(-1).astype(np.int64)
        if pl.shape[0] != pb.shape[0]:
            raise ValueError("previous boxes / labels lengths differ")
        pb_ok = (pb[:, 3] > 0) & (pb[:, 4] > 0)
        pb, pl = pb[pb_ok], pl[pb_ok]
        d_ok = (db[:, 3] > 0) & (db[:, 4] > 0)
        iou = np.zeros((db.shape[0], pb.shape[0]), dtype=np.float32)
        iou[d_ok] = _iou_bev(db[d_ok], pb)
        same = dl[:, None] == pl[None, :]
        det_keep &= ((iou >= consistency_iou) & same).any(axis=1)

    boxes = np.concatenate([sb, db], axis=0)
    scores = np.concatenate([ss, ds])
    labels = np.concatenate([sl, dl])
    sources = np.concatenate(
        [
            np.full(sb.shape[0], Source.SEEKER, np.int8),
            np.full(db.shape[0], Source.DETECTOR, np.int8),
        ]
    )
    index = np.concatenate([np.arange(sb.shape[0]), np.arange(db.shape[0])]).astype(np.int64)
    alive = np.concatenate([np.ones(sb.shape[0], np.bool_), det_keep])
    alive &= (boxes[:, 3] > 0) & (boxes[:, 4] > 0)
    cand = np.flatnonzero(alive)
    keep = np.zeros(boxes.shape[0], dtype=np.bool_)
    if cand.size:
        kept = _core.nms_bev(boxes[cand], scores[cand], nms_iou)
        keep[cand[kept]] = True
    rej = [_as_boxes(gt_boxes)]
    if ego_box is not None:
        rej.append(_as_boxes(ego_box))
    reject = np.concatenate(rej, axis=0)
    reject = reject[(reject[:, 3] > 0) & (reject[:, 4] > 0)]
    ki = np.flatnonzero(keep)
    if ki.size and reject.shape[0]:
        bad = (_iou_bev(boxes[ki], reject) > gt_iou).any(axis=1)
        keep[ki[bad]] = False
    return MergedLabels(boxes[keep], scores[keep], labels[keep], sources[keep], index[keep])
