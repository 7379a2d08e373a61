"""`BoxSet`: one frame's 3D boxes with their classes, scores and where they came from.

The one container for "boxes + labels + scores" between fnp's rooms: the seeker's
valid boxes (`fnp.SeekResult.boxset`), the pseudo-labels an ``fnp seek`` folder holds
(`fnp.data.seekdir`), a frame's pseudo-labels and GT (`fnp.frames.FrameLabels`), a
detector's predictions and a self-training round's merged labels (`fnp.selftrain`).

Layout (K rows, parallel):

* ``boxes``: (K, 7) float64 LiDAR ``[x, y, z, dx, dy, dz, heading]`` (m, rad), z at the
  gravity centre (the package docstring's convention, OpenPCDet's).
* ``labels``: (K,) int64 class ids, indices into ``classes``.
* ``classes``: the class names the ids index (a tuple, so two sets of the same
  vocabulary compare equal and a set can be concatenated only with its own kind).
* ``scores``: (K,) float64 confidence.
* ``source``: (K,) int8 `Source` values.
* ``boxes2d``: (K, 4) float64 ``[x1, y1, x2, y2]`` pixels of the 2D box each came
  from, or None.
* ``cameras``: K camera *names* (``"image_2"``, ``"CAM_FRONT"``...) the 2D boxes are
  in, or None. Names rather than indices: a name needs no camera list beside it, so a
  set read back from a file means the same as the one that was written (``""``: none).

No torch here, and nothing that reads files.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["BoxSet", "Source"]


class Source(IntEnum):
    """Where a box (a pseudo-label, a bank object) came from."""

    BASE_GT = 0
    SEEKER = 1
    DETECTOR = 2
    SIMULATED = 3


_KNOWN_SOURCES = np.array([int(s) for s in Source], np.int8)


def _real(name: str, x: Any, dtype: type, shape: tuple[int, ...], what: str) -> NDArray[Any]:
    """``x`` as ``dtype`` of exactly ``shape`` (-1 free), or a ValueError naming ``name``."""
    a = np.asarray(x)
    if a.size == 0:
        a = a.reshape(tuple(0 if s == -1 else s for s in shape))
    kinds = "iu" if np.issubdtype(dtype, np.integer) else "iuf"
    if a.dtype.kind not in kinds:
        # numpy would cast a float id 1.7 to class 1, a bool True to 1: say so instead
        raise ValueError(f"BoxSet.{name}: expected {what}, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(s not in (-1, g) for s, g in zip(shape, a.shape, strict=True)):
        want = ", ".join("K" if s == -1 else str(s) for s in shape)
        raise ValueError(f"BoxSet.{name}: expected shape ({want}{',' if len(shape) == 1 else ''}), "
                         f"got {a.shape}")
    return a.astype(dtype, copy=False)


@dataclass(frozen=True, eq=False)
class BoxSet:
    """K 3D boxes of one frame with class ids, scores and sources (module docstring).

    Construct it with arrays of the documented shapes (any real dtype is converted,
    without a copy when it is already the documented one), or with `from_names`.
    Every field is checked in ``__post_init__``: a ValueError names the field, the
    shape or range expected and what it got.
    """

    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    classes: tuple[str, ...]
    scores: NDArray[np.float64]
    source: NDArray[np.int8]
    boxes2d: NDArray[np.float64] | None = None
    cameras: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.classes, str) or not all(isinstance(c, str) for c in self.classes):
            raise ValueError(f"BoxSet.classes: expected a sequence of class names, got {self.classes!r}")
        classes = tuple(self.classes)
        if len(set(classes)) != len(classes):
            raise ValueError(f"BoxSet.classes: expected unique class names, got {list(classes)}")
        boxes = _real("boxes", self.boxes, np.float64, (-1, 7), "real numbers")
        k = boxes.shape[0]
        labels = _real("labels", self.labels, np.int64, (k,), "integer class ids")
        bad = (labels < 0) | (labels >= len(classes))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(f"BoxSet.labels: row {row} is {int(labels[row])}, expected a class id in "
                             f"[0, {len(classes)}) of classes {list(classes)}")
        scores = _real("scores", self.scores, np.float64, (k,), "real numbers")
        src = np.asarray(self.source)
        if src.ndim == 0:  # one Source for every row
            src = np.full(k, src)
        source = _real("source", src, np.int64, (k,), "integer Source values")
        unknown = ~np.isin(source, _KNOWN_SOURCES)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise ValueError(f"BoxSet.source: row {row} is {int(source[row])}, expected a Source "
                             f"{[f'{s.name}={int(s)}' for s in Source]}")
        source = source.astype(np.int8, copy=False) if source.dtype != np.int8 else source
        b2 = None if self.boxes2d is None else _real("boxes2d", self.boxes2d, np.float64, (k, 4),
                                                     "real numbers")
        cams = None
        if self.cameras is not None:
            if isinstance(self.cameras, str):
                raise ValueError(f"BoxSet.cameras: expected {k} camera names, "
                                 f"got the string {self.cameras!r}")
            cams = tuple(str(c) for c in self.cameras)
            if len(cams) != k:
                raise ValueError(f"BoxSet.cameras: expected {k} camera names, got {len(cams)}")
        for name, v in (("classes", classes), ("boxes", boxes), ("labels", labels), ("scores", scores),
                        ("source", source), ("boxes2d", b2), ("cameras", cams)):
            object.__setattr__(self, name, v)

    # -- construction ------------------------------------------------------------------

    @classmethod
    def empty(cls, classes: Sequence[str], *, with_2d: bool = False) -> BoxSet:
        """No boxes, of the class tuple ``classes`` (with ``with_2d``, empty ``boxes2d``
        and ``cameras`` too, so that it concatenates with sets that carry them)."""
        return cls(np.zeros((0, 7)), np.zeros(0, np.int64), tuple(classes), np.zeros(0), np.zeros(0, np.int8),
                   np.zeros((0, 4)) if with_2d else None, () if with_2d else None)

    @classmethod
    def from_names(cls, boxes: ArrayLike, names: Sequence[str], scores: ArrayLike | None = None, *,
                   classes: Sequence[str] | None = None, source: Source | int | ArrayLike = Source.SEEKER,
                   boxes2d: ArrayLike | None = None, cameras: Sequence[str] | None = None) -> BoxSet:
        """K boxes (K, 7) with K class ``names`` (and (K,) ``scores``, default 1).

        ``classes``: the class tuple the ids index; every name must be one of them
        (ValueError naming the first that is not). Default: the distinct names in
        order of first appearance. ``source``: one `Source` for all rows or (K,).
        """
        names = [str(n) for n in names]
        cls_t = tuple(dict.fromkeys(names)) if classes is None else tuple(classes)
        idx = {c: i for i, c in enumerate(cls_t)}
        missing = [n for n in names if n not in idx]
        if missing:
            raise ValueError(f"names: {missing[0]!r} is not one of the classes {list(cls_t)}")
        sc = np.ones(len(names)) if scores is None else scores
        return cls(np.asarray(boxes), np.array([idx[n] for n in names], np.int64), cls_t, np.asarray(sc),
                   np.asarray(source), None if boxes2d is None else np.asarray(boxes2d),
                   None if cameras is None else tuple(cameras))

    @staticmethod
    def concat(sets: Iterable[BoxSet]) -> BoxSet:
        """The rows of ``sets`` one after the other. They must share one class tuple
        (ValueError otherwise: ids of another tuple would mean other classes), and
        either all carry ``boxes2d`` (and ``cameras``) or none does."""
        parts = list(sets)
        if not parts:
            raise ValueError("BoxSet.concat: expected at least one BoxSet (its classes name the result's)")
        classes = parts[0].classes
        for i, p in enumerate(parts):
            if p.classes != classes:
                raise ValueError(f"BoxSet.concat: set {i} has classes {list(p.classes)}, "
                                 f"set 0 {list(classes)}")
        has2d = {p.boxes2d is not None for p in parts}
        hascam = {p.cameras is not None for p in parts}
        if len(has2d) > 1 or len(hascam) > 1:
            raise ValueError("BoxSet.concat: some sets carry boxes2d / cameras and some do not")
        b2 = None
        if has2d == {True}:
            b2 = np.concatenate([p.boxes2d for p in parts if p.boxes2d is not None])
        cams = None
        if hascam == {True}:
            cams = tuple(c for p in parts if p.cameras is not None for c in p.cameras)
        return BoxSet(np.concatenate([p.boxes for p in parts]), np.concatenate([p.labels for p in parts]),
                      classes, np.concatenate([p.scores for p in parts]),
                      np.concatenate([p.source for p in parts]), b2, cams)

    # -- views -------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def names(self) -> list[str]:
        """The K class names (``classes[labels[i]]``)."""
        return [self.classes[i] for i in self.labels.tolist()]

    def select(self, rows: ArrayLike) -> BoxSet:
        """The rows ``rows``: a (K,) bool mask or integer indices (in that order,
        repeats allowed). ValueError for a mask of another length."""
        r = np.asarray(rows)
        if r.dtype == np.bool_:
            if r.shape != (len(self),):
                raise ValueError(f"rows: expected a ({len(self)},) bool mask, got shape {r.shape}")
            r = np.flatnonzero(r)
        elif r.size == 0:
            r = np.zeros(0, np.int64)
        elif r.dtype.kind not in "iu":
            raise ValueError(f"rows: expected a bool mask or integer indices, got dtype {r.dtype}")
        r = r.reshape(-1)
        return BoxSet(self.boxes[r], self.labels[r], self.classes, self.scores[r], self.source[r],
                      None if self.boxes2d is None else self.boxes2d[r],
                      None if self.cameras is None else tuple(self.cameras[i] for i in r.tolist()))

    def of_classes(self, names: Iterable[str]) -> BoxSet:
        """The rows whose class is one of ``names`` (the class tuple stays)."""
        want = set(names) if not isinstance(names, str) else {names}
        ids = [i for i, c in enumerate(self.classes) if c in want]
        return self.select(np.isin(self.labels, np.array(ids, np.int64)))

    def of_source(self, source: Source) -> BoxSet:
        """The rows of one `Source`."""
        return self.select(self.source == int(source))

    def with_source(self, source: Source) -> BoxSet:
        """The same rows, every one of `Source` ``source``."""
        return BoxSet(self.boxes, self.labels, self.classes, self.scores, np.full(len(self), source, np.int8),
                      self.boxes2d, self.cameras)

    def sorted_by_score(self) -> BoxSet:
        """The rows by descending score; ties keep their order (stable)."""
        return self.select(np.argsort(-self.scores, kind="stable"))

    def with_classes(self, classes: Sequence[str]) -> BoxSet:
        """The same rows with ids into another class tuple ``classes``; rows whose
        class is not in it are dropped (a seeker class the detector does not learn)."""
        idx = {c: i for i, c in enumerate(classes)}
        new = np.array([idx.get(c, -1) for c in self.classes], np.int64)
        ids = new[self.labels] if len(self) else np.zeros(0, np.int64)
        keep = ids >= 0
        s = self.select(keep)
        return BoxSet(s.boxes, ids[keep], tuple(classes), s.scores, s.source, s.boxes2d, s.cameras)

    def require_2d(self, what: str) -> NDArray[np.float64]:
        """``boxes2d``, or a ValueError naming ``what`` when the set carries none (a
        writer that needs each box's 2D box)."""
        if self.boxes2d is None:
            raise ValueError(f"{what}: expected boxes with their 2D boxes (boxes2d), got a BoxSet without")
        return self.boxes2d

    def __repr__(self) -> str:
        return (f"BoxSet({len(self)} boxes, classes={list(self.classes)}, "
                f"boxes2d={'yes' if self.boxes2d is not None else 'no'}, "
                f"cameras={'yes' if self.cameras is not None else 'no'})")
