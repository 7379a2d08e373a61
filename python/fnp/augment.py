"""Training-time augmentation: GT sampling of base classes and global transforms.

Both run per sample in the DataLoader workers, with the sample's own
``numpy.random.Generator``; nothing here draws a random number when its switch
is off, so switching one off leaves the others' draws unchanged.

* **GT sampling** (OpenPCDet's ``gt_sampling``, the "GT Sampling" row of the
  paper's Table 5): a database of base-class GT objects (their points inside
  the box) is built once from the training frames (`GTDatabase.build`). For a
  training frame, each base class is topped up to ``count`` objects: objects are
  drawn without replacement, kept only if their BEV box overlaps nothing (IoU
  0) among the frame's boxes and the other drawn objects, and pasted at their
  recorded place: the scene points inside the pasted boxes are removed and the
  object's points added. Novel-class GT is never in the database (its labels
  come from pseudo-labels only).
* **Global augmentation** (`global_augment`, the authors' ``random_world_*``):
  flip (y -> -y about the x axis, x -> -x about the y axis, each with
  probability 1/2), rotation about z uniform in ``+-rot_range``, scaling by
  ``s`` uniform in ``scale_range`` (box centres and sizes by ``s``; the authors'
  code scales pseudo-box centres by ``s^2``, a bug, docs/reference.md 8.14),
  translation by ``N(0, translate_std^2)`` per axis. Points and every box
  (GT, pseudo-labels, pasted objects) move together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import fnp

__all__ = ["GTDatabase", "GlobalAugment", "global_augment"]


@dataclass(frozen=True)
class GlobalAugment:
    """Switches of `global_augment`: ``flip_axes`` (subset of ("x", "y"); empty =
    no flip), ``rot_range`` (rad), ``scale_range`` (min, max), ``translate_std`` (m;
    0 = off)."""

    flip_axes: tuple[str, ...] = ("x", "y")
    rot_range: float = math.pi / 4
    scale_range: tuple[float, float] = (0.95, 1.05)
    translate_std: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "flip_axes", tuple(self.flip_axes))
        object.__setattr__(self, "scale_range", tuple(self.scale_range))
        bad = [a for a in self.flip_axes if a not in ("x", "y")]
        if bad:
            raise ValueError(f"flip_axes: expected a subset of ('x', 'y'), got {self.flip_axes}")
        lo, hi = self.scale_range
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"scale_range: expected 0 < min <= max, got {self.scale_range}")
        if not (self.rot_range >= 0 and math.isfinite(self.rot_range)):
            raise ValueError(f"rot_range: expected a finite angle >= 0, got {self.rot_range}")
        if not (self.translate_std >= 0 and math.isfinite(self.translate_std)):
            raise ValueError(f"translate_std: expected >= 0 (m), got {self.translate_std}")


def global_augment(points: NDArray[np.floating], boxes: NDArray[np.float64], rng: np.random.Generator,
                   cfg: GlobalAugment) -> tuple[NDArray[np.floating], NDArray[np.float64]]:
    """Flip, rotate, scale, translate (module docstring); returns new arrays.

    Args:
        points: (N, 3+C) LiDAR points; boxes: (M, 7). Headings end in [-pi, pi].
    """
    pts = points.copy()
    b = boxes.copy()
    if "x" in cfg.flip_axes and rng.random() < 0.5:  # about the x axis: y -> -y
        pts[:, 1] *= -1
        b[:, 1] *= -1
        b[:, 6] = -b[:, 6]
    if "y" in cfg.flip_axes and rng.random() < 0.5:  # about the y axis: x -> -x
        pts[:, 0] *= -1
        b[:, 0] *= -1
        b[:, 6] = np.pi - b[:, 6]
    a = rng.uniform(-cfg.rot_range, cfg.rot_range)
    c, s = math.cos(a), math.sin(a)
    x, y = pts[:, 0].copy(), pts[:, 1].copy()
    pts[:, 0], pts[:, 1] = c * x - s * y, s * x + c * y
    bx, by = b[:, 0].copy(), b[:, 1].copy()
    b[:, 0], b[:, 1] = c * bx - s * by, s * bx + c * by
    b[:, 6] += a
    k = rng.uniform(*cfg.scale_range)
    pts[:, :3] *= k
    b[:, :6] *= k  # centres and sizes by s (not s^2: docs/reference.md 8.14)
    if cfg.translate_std > 0:
        t = rng.normal(0.0, cfg.translate_std, 3)
        pts[:, :3] += t.astype(pts.dtype)
        b[:, :3] += t
    b[:, 6] = np.angle(np.exp(1j * b[:, 6]))
    return pts, b


@dataclass(frozen=True, eq=False)
class GTDatabase:
    """GT objects of the training frames, for GT sampling.

    Attributes:
        boxes: (K, 7) float64 boxes where they were recorded (LiDAR frame).
        labels: (K,) int64 class indices.
        points: K arrays (n_k, D) of the points inside each box, LiDAR frame.
        frame_ids: K source frame ids.
    """

    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    points: tuple[NDArray[np.float32], ...]
    frame_ids: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def build(cls, n_frames: int, frame: Callable[[int], tuple[str, NDArray[np.float32],
                                                                NDArray[np.float64], NDArray[np.int64]]],
              min_points: int = 5) -> GTDatabase:
        """Collect every GT object with at least ``min_points`` points.

        Args:
            n_frames: number of training frames.
            frame: i -> (frame id, points (N, D), base-class GT boxes (G, 7), their
                class indices (G,)); called once per frame, in order.
            min_points: OpenPCDet's ``filter_by_min_points`` (5 for KITTI).
        """
        boxes: list[NDArray[np.float64]] = []
        labels: list[int] = []
        pts: list[NDArray[np.float32]] = []
        fids: list[str] = []
        for i in range(n_frames):
            fid, p, b, lab = frame(i)
            if len(b) == 0:
                continue
            offsets, idx = fnp.points_in_boxes_indices(p, b, 0.0)
            for j in range(len(b)):
                inside = idx[offsets[j] : offsets[j + 1]]
                if len(inside) < min_points:
                    continue
                boxes.append(np.asarray(b[j], np.float64))
                labels.append(int(lab[j]))
                pts.append(np.ascontiguousarray(p[inside], dtype=np.float32))
                fids.append(fid)
        return cls(np.array(boxes, np.float64).reshape(-1, 7), np.array(labels, np.int64),
                   tuple(pts), tuple(fids))

    def sample(self, points: NDArray[np.floating], scene_boxes: NDArray[np.float64],
               scene_labels: NDArray[np.int64], counts: dict[int, int], rng: np.random.Generator
               ) -> tuple[NDArray[np.floating], NDArray[np.float64], NDArray[np.int64]]:
        """Paste database objects into one frame (module docstring).

        Args:
            points: (N, D) scene points.
            scene_boxes: (M, 7) the frame's boxes (base GT and pseudo-labels): the
                collision set; scene_labels: (M,) their class indices.
            counts: class index -> wanted number of objects of that class in the
                frame (OpenPCDet's ``SAMPLE_GROUPS``); classes already at or above
                it draw nothing.
            rng: the sample's generator.

        Returns:
            (points', boxes (P, 7), labels (P,)) with the P pasted objects.
        """
        drawn: list[int] = []
        for c in sorted(counts):
            pool = np.flatnonzero(self.labels == c)
            need = int(counts[c]) - int((scene_labels == c).sum())
            if need <= 0 or len(pool) == 0:
                continue
            drawn.extend(rng.choice(pool, size=min(need, len(pool)), replace=False).tolist())
        if not drawn:
            return points, np.zeros((0, 7)), np.zeros(0, np.int64)
        cand = self.boxes[drawn]
        ok = np.ones(len(drawn), bool)
        if len(scene_boxes):
            ok &= ~(fnp.iou_bev(cand, scene_boxes) > 0).any(axis=1)
        mutual = fnp.iou_bev(cand, cand)
        np.fill_diagonal(mutual, 0.0)
        ok &= ~(mutual > 0).any(axis=1)  # OpenPCDet drops both of an overlapping pair
        keep = np.flatnonzero(ok)
        if len(keep) == 0:
            return points, np.zeros((0, 7)), np.zeros(0, np.int64)
        boxes = cand[keep]
        inside = fnp.points_in_boxes_indices(points, boxes, 0.0)[1]
        mask = np.ones(len(points), bool)
        mask[inside] = False
        d = points.shape[1]
        objs = [self._fit(self.points[drawn[k]], d, points.dtype) for k in keep]
        out = np.concatenate([points[mask], *objs], axis=0)
        return out, boxes, self.labels[np.asarray(drawn)[keep]]

    @staticmethod
    def _fit(p: NDArray[np.float32], d: int, dtype: np.dtype[np.floating] | type) -> NDArray[np.floating]:
        # Objects keep the channels of the frame they came from; a frame with more
        # channels (e.g. a time lag) gets zeros there.
        if p.shape[1] == d:
            return p.astype(dtype, copy=False)
        q = np.zeros((len(p), d), dtype)
        n = min(d, p.shape[1])
        q[:, :n] = p[:, :n]
        return q

    def class_counts(self) -> dict[int, int]:
        """Objects per class index."""
        u, n = np.unique(self.labels, return_counts=True)
        return {int(a): int(b) for a, b in zip(u, n, strict=True)}


def counts_for(class_ids: Sequence[int], count: int) -> dict[int, int]:
    """The same target ``count`` for every class in ``class_ids``."""
    return {int(c): int(count) for c in class_ids}
