"""Memory bank Q of the Remote Propagator.

The bank is a class-wise, fixed-capacity queue of objects (paper §4.3). Each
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

Writes are atomic (`fnp.io.atomic_writer`: temporary file in the same
directory, fsync, `os.replace`), so a crash mid-save leaves the previous file
intact; a temporary left by a killed save is removed by the next save of the
same file, a replaced file keeps its mode, and a symlink is written through.
Every zip member carries a CRC32 that is checked on read; a truncated, corrupt
or inconsistent file raises `ValueError`, and so does a CRC-valid file whose
contents break the schema (NaN or inf boxes, scores or points, string or object
arrays, non-float points, unknown sources).

Trust: nothing here runs code. The arrays are read with ``allow_pickle=False``
and the header is JSON, so a crafted bank file can at worst be rejected.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.boxes import nonempty, require_finite
from fnp.boxset import Source
from fnp.config import dataclass_from_json
from fnp.io import atomic_writer, load_npz

__all__ = [
    "BANK_FORMAT",
    "BANK_FORMAT_VERSION",
    "EGO_BOX",
    "BankConfig",
    "BankObject",
    "MemoryBank",
    "Source",  # re-exported: the bank file's schema names it fnp.memory.Source
    "to_box_frame",
]

BANK_FORMAT = "fnp.MemoryBank"
BANK_FORMAT_VERSION = 1

#: The authors' fixed ego-vehicle box (LiDAR frame), ``[0, -1, -1, 5, 3, 8, pi/2]``.
EGO_BOX: NDArray[np.float64] = np.array([0.0, -1.0, -1.0, 5.0, 3.0, 8.0, np.pi / 2])
EGO_BOX.setflags(write=False)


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


def check_storable_boxes(name: str, boxes: NDArray[np.float64]) -> None:
    """The one test of a box the bank may hold, shared by `MemoryBank.add` (and so
    `MemoryBank.admit`) and `MemoryBank.load`: finite, every size dx, dy, dz > 0.
    ValueError naming ``name`` and the first row that fails."""
    require_finite(name, boxes)
    bad = ~nonempty(boxes)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: row {row} has a size <= 0 ({boxes[row, 3:6].tolist()}); the bank holds "
                         "only boxes with dx, dy, dz > 0")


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
        for name in ("capacity", "min_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be an int, got {v!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin must be finite, got {self.margin}")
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
        """Inverse of `to_json` (`fnp.config.dataclass_from_json`): unknown keys and
        wrongly typed values are a `ValueError` naming the key."""
        return dataclass_from_json(cls, d)


def _require_float_points(name: str, pts: NDArray[Any]) -> None:
    if pts.dtype.kind != "f":
        raise ValueError(
            f"{name}: expected a float array (float16 / float32 / float64), got dtype {pts.dtype}"
        )


def to_box_frame(points: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """(n, 3+C) LiDAR-frame points, (7,) box -> (n, 3+C) float64 box-frame points.

    Translate by -centre, rotate by -heading about z; other channels unchanged.
    """
    p = np.array(points, dtype=np.float64, copy=True, ndmin=2)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points: expected (n, 3+C), got shape {p.shape}")
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (7,):
        raise ValueError(f"box: expected shape (7,), got {b.shape}")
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

        Raises:
            ValueError: a non-finite box, score or point, a box that is not (7,),
                points that are not an (n, 3+C) float array, or points whose
                width or dtype differ from the bank's.
        """
        cfg = self._config
        box = np.asarray(obj.box)
        if box.shape != (7,) or box.dtype.kind not in "iuf":
            raise ValueError(f"box: expected a (7,) real array, got {box.shape} {box.dtype}")
        check_storable_boxes("box", box.astype(np.float64).reshape(1, 7))
        require_finite("score", np.asarray(obj.score, dtype=np.float64))
        pts = obj.points
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points: expected (n, 3+C), got shape {pts.shape}")
        _require_float_points("points", pts)
        require_finite("points", pts, f" (object of frame {obj.frame_id!r})")
        if cfg.classes is not None and obj.label not in cfg.classes:
            return False
        if cfg.sources is not None and obj.source not in cfg.sources:
            return False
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
            descending confidence (stable), as the authors do. Boxes with a size
            <= 0, too few points or too close to the sensor are not admitted
            (False), which is an admission rule, not an error.

        Raises:
            ValueError: naming the argument (and row) for a NaN or inf in
                ``boxes`` or ``scores`` or in a point inside an admitted box;
                for wrong shapes; for non-integer labels or sources (a float
                source is not truncated) or an unknown `Source` value; for
                points that are not a float array.
        """
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points: expected (N, 3+C), got shape {pts.shape}")
        _require_float_points("points", pts)
        b_in = np.asarray(boxes)
        if b_in.size == 0:
            b_in = np.zeros((0, 7))  # [] or an empty frame, whatever its shape
        if b_in.ndim != 2 or b_in.shape[1] != 7:
            raise ValueError(f"boxes: expected shape (M, 7), got {b_in.shape}")
        if b_in.size and b_in.dtype.kind not in "iuf":
            raise ValueError(f"boxes: expected real numbers, got dtype {b_in.dtype}")
        b = b_in.astype(np.float64, copy=False)
        require_finite("boxes", b)
        m = b.shape[0]
        lab_in = np.asarray(labels).reshape(-1)
        if lab_in.size and lab_in.dtype.kind not in "iu":
            raise ValueError(
                f"labels: expected integer class ids, got dtype {lab_in.dtype} ({lab_in[:3].tolist()} ...)"
            )
        lab = lab_in.astype(np.int64)
        sc_in = np.asarray(scores).reshape(-1)
        if sc_in.size and sc_in.dtype.kind not in "iuf":
            raise ValueError(f"scores: expected real numbers, got dtype {sc_in.dtype}")
        sc = sc_in.astype(np.float64)
        if lab.shape[0] != m or sc.shape[0] != m:
            raise ValueError(f"labels / scores: expected ({m},), got {lab.shape} / {sc.shape}")
        require_finite("scores", sc)
        src_in = np.asarray(source)
        if src_in.dtype.kind not in "iu":
            raise ValueError(f"source: expected a Source or integer Source values, got {src_in.dtype}")
        src = np.broadcast_to(src_in.astype(np.int64), (m,)) if src_in.ndim == 0 else src_in.astype(np.int64)
        if src.shape != (m,):
            raise ValueError(f"source: expected one Source or ({m},), got shape {src_in.shape}")
        known_src = np.array([int(v) for v in Source])
        unknown = ~np.isin(src, known_src)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise ValueError(f"source: row {row} is {int(src[row])}, not a Source {known_src.tolist()}")
        admitted = np.zeros(m, dtype=np.bool_)
        if m == 0:
            return admitted
        cfg = self._config
        # Cheap vectorised gates first; only survivors go to the point kernel.
        ok = nonempty(b)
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
        # Points inside a candidate box would be stored and pasted elsewhere: a NaN
        # channel there (xyz are finite, they fell in the box) must not get in.
        # Checked before any object is added, so an error leaves the bank as it was.
        bad = ~np.isfinite(pts[idx]).all(axis=1) if pts.dtype.kind == "f" else np.zeros(0, bool)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            j_box = int(np.searchsorted(offsets, k, side="right") - 1)
            raise ValueError(
                f"points: row {int(idx[k])} (inside boxes row {int(cand[j_box])}) is not "
                f"finite: {pts[idx[k]].tolist()}"
            )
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

    @classmethod
    def from_seek(
        cls,
        seek_dir: str | os.PathLike[str],
        classes: Iterable[str],
        data: str | None = None,
        config: BankConfig | None = None,
    ) -> MemoryBank:
        """A bank built from ``fnp seek`` output, for a detector trained outside fnp.

        Each frame's points are read and every pseudo-label of ``classes`` is offered
        with `admit` (source `Source.SEEKER`, score = the ranking score), so the bank's
        own rules decide what stays: points inside, range, capacity, confidence.

        Args:
            seek_dir: the ``fnp seek --out`` folder (read by `fnp.data.seekdir`).
            classes: the class name of each bank label (label i = ``classes[i]``); other
                classes' pseudo-labels are left out. The framework entries take the same
                list as ``bank_classes``.
            data: ``kitti:DIR`` or ``nuscenes:INFO`` (as ``--data``), the frames the
                folder was sought on; default: the dataset its ``seek_run.json`` names.
                Points: KITTI's whole ``velodyne`` scan (x, y, z, reflectance); nuScenes the
                keyframe (x, y, z, intensity, 0 time lag), as the frameworks load them.
            config: default ``BankConfig.fixed(range(len(classes)))``.

        Raises:
            FileNotFoundError: no folder, no ``seek_run.json`` (and no ``data``), or a
                frame's file missing. ValueError: repeated class names, a bad ``data``.
        """
        # the frame readers sit above the bank in the import order (frames -> fnp -> memory):
        # imported on call, only by this one reader of files
        from fnp.data import kitti, seekdir
        from fnp.frames import KittiSource, parse_data_spec
        from fnp.io import load_json_file

        names = list(classes)
        if isinstance(classes, str) or not names or len(set(names)) != len(names):
            raise ValueError(f"classes: expected unique class names, got {classes!r}")
        out = Path(seek_dir)
        if not out.is_dir():
            raise FileNotFoundError(f"seek_dir: fnp seek output folder not found: {out}")
        kitti_run = (out / seekdir.SCORES_FILE).is_file()
        if data is None:
            run_file = out / seekdir.RUN_FILE
            if not run_file.is_file():
                raise FileNotFoundError(f"{run_file}: not found; pass data='kitti:DIR' or 'nuscenes:INFO'")
            dataset = load_json_file(run_file).get("dataset")
            if not isinstance(dataset, str):
                raise ValueError(f"{run_file}: no 'dataset' path; pass data='kitti:DIR' or 'nuscenes:INFO'")
            data = f"{'kitti' if kitti_run else 'nuscenes'}:{dataset}"
        source: Any
        if data.startswith("kitti:") and data[len("kitti:"):]:
            # the frames fnp seek did, and the whole scan: an object at the image border keeps
            # the points outside the camera's view (the frameworks' GT databases do too)
            done = sorted(seekdir.read_scores(out)) if kitti_run else None
            source = KittiSource(data[len("kitti:"):], frames=done, require_labels=False, fov_only=False)
        else:
            source = parse_data_spec(data)
        cfg = config if config is not None else BankConfig.fixed(range(len(names)))
        bank = cls(cfg)
        for i in range(len(source)):
            fid = source.frame_id(i)
            if source.kind == "kitti":
                calib = kitti.read_calib(Path(source.split_dir) / "calib" / f"{fid}.txt")  # type: ignore[attr-defined]
                pl = seekdir.read_kitti(out, fid, calib)
            else:
                pl = seekdir.read_nuscenes(out, fid)
            if pl is None:
                raise FileNotFoundError(f"{out}: no pseudo-label file for frame {fid} (fnp seek writes "
                                        "one per frame)")
            pl = pl.with_classes(names)  # bank label i = names[i]; other classes left out
            if not len(pl):
                continue
            bank.admit(source.frame(i).points, pl.boxes, pl.labels, pl.scores, Source.SEEKER, fid)
        return bank

    # -- persistence --------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the bank atomically to ``path`` (format in the module docstring).

        `fnp.io.atomic_writer`: the data go to a temporary file in the same
        directory, which is fsynced and renamed over ``path``; on any error the
        temporary is removed and ``path`` is untouched. A temporary left by a
        save that was killed (``kill -9``) is removed by the next save of the
        same ``path``. A replaced file keeps its mode; a symlink is written
        through.

        Raises:
            OSError: naming ``path`` (no space, no permission, a folder there).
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
        with atomic_writer(path) as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MemoryBank:
        """Read a bank written by `save`.

        Nothing in the file can run code (``allow_pickle=False``, a JSON
        header), and every array is checked against the schema before the bank
        is built, so a crafted file is rejected rather than loaded.

        Raises:
            FileNotFoundError: no file at ``path``.
            IsADirectoryError: ``path`` is a folder.
            ValueError: naming ``path``: the file is truncated, corrupt, of
                another format or version, or internally inconsistent, or its
                (CRC-valid) contents break the schema: NaN or inf boxes, scores
                or points, string / object / non-float arrays, unknown sources,
                objects of a class or source the config does not keep.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no memory bank file at {path}")
        what = f"not a valid {BANK_FORMAT} file"
        data = load_npz(path, ("header", *_SCHEMA), what)
        what = f"{path}: {what}"
        try:
            return cls._from_arrays(data)
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"{what}: {e}") from e

    @classmethod
    def _from_arrays(cls, a: Mapping[str, NDArray[Any]]) -> MemoryBank:
        h = a["header"]
        if h.shape != () or h.dtype.kind != "U":
            raise ValueError(f"header: expected a 0-d str array, got {h.shape} {h.dtype}")
        header = json.loads(str(h[()]))
        if not isinstance(header, dict) or header.get("format") != BANK_FORMAT:
            raise ValueError("header format field is not 'fnp.MemoryBank'")
        version = header.get("version")
        if version != BANK_FORMAT_VERSION:
            raise ValueError(f"unsupported format version {version!r} (this fnp reads 1)")
        config = BankConfig.from_json(header["config"])
        for key in ("n_objects", "n_points"):
            v = header[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"header {key}: expected an int >= 0, got {v!r}")
        dim = header["point_dim"]
        if dim is not None and (isinstance(dim, bool) or not isinstance(dim, int)):
            raise ValueError(f"header point_dim: expected an int or null, got {dim!r}")
        k = header["n_objects"]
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
        if points.ndim != 2 or points.dtype.str != header["point_dtype"]:
            raise ValueError(
                f"points: dtype {points.dtype.str} / ndim {points.ndim} mismatch header"
            )
        # A CRC protects against bit rot, not against a file written wrong (or on
        # purpose): string points would pass the dtype-vs-header check above, and
        # a NaN score would stick in its queue forever (see `add`).
        _require_float_points("points", points)
        check_storable_boxes("boxes", boxes)  # what add() (and so admit()) refuses
        require_finite("scores", scores)
        require_finite("points", points)
        if k and (dim is None or points.shape[1] != dim or dim < 3):
            raise ValueError(f"points: expected (P, {dim}), got {points.shape}")
        if points.shape[0] != int(header["n_points"]):
            raise ValueError("points: row count does not match header n_points")
        if offsets[0] != 0 or offsets[-1] != points.shape[0] or np.any(np.diff(offsets) < 0):
            raise ValueError("offsets: not a valid CSR index into points")
        if not np.isin(sources, [int(s) for s in Source]).all():
            raise ValueError("sources: unknown Source value")
        if config.classes is not None:
            stray = ~np.isin(labels, np.fromiter(config.classes, dtype=np.int64))
            if stray.any():
                row = int(np.flatnonzero(stray)[0])
                raise ValueError(f"labels: row {row} is class {int(labels[row])}, which the "
                                 f"config does not keep ({sorted(config.classes)})")
        if config.sources is not None:
            stray = ~np.isin(sources, [int(v) for v in config.sources])
            if stray.any():
                row = int(np.flatnonzero(stray)[0])
                raise ValueError(f"sources: row {row} is {Source(int(sources[row])).name}, which "
                                 f"the config does not admit")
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
        if k and dim is not None:  # dim is an int >= 3 here (checked above)
            bank._point_dim = dim
            bank._point_dtype = points.dtype
        return bank
