"""Per-frame inputs of the metrics and their coercion.

`KittiGT` / `KittiDet` hold one KITTI frame (2D boxes, LiDAR boxes, truncation,
occlusion, scores); `GTBoxes` / `DetBoxes` one frame of 3D boxes for the nuScenes metrics
and the recalls (names, (M, >=7) boxes, point counts, ego distances, and for the
devkit's TP errors velocities and attributes). Every metric accepts these or plain mappings
of their fields (`coerce`).

Boxes: (M, >=7) ``[x, y, z, dx, dy, dz, heading]`` metres / radians, (x, y, z) the centre;
2D boxes: (K, 4) ``[x1, y1, x2, y2]`` pixels.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp.boxset import BoxSet

__all__ = [
    "F64",
    "DetBoxes",
    "GTBoxes",
    "KittiDet",
    "KittiGT",
    "as_names",
    "as_rows",
    "as_vector",
    "coerce",
    "pct",
]

F64 = NDArray[np.float64]


def as_names(x: ArrayLike) -> NDArray[np.str_]:
    """Any sequence of names -> (N,) str array."""
    a = np.asarray(x, dtype=str)
    return a.reshape(-1)


def as_rows(x: ArrayLike | None, n: int, width: int, what: str) -> F64:
    """(n, >=width) float64 rows of ``x`` (zeros when None); ValueError naming ``what``."""
    if x is None:
        return np.zeros((n, width))
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0 and n == 0:
        return np.zeros((0, a.shape[-1] if a.ndim == 2 else width))
    if a.size != 0 and (a.ndim == 0 or a.size % max(n, 1) or (n == 0)):
        raise ValueError(f"{what}: expected ({n}, >={width}), got shape {a.shape}")
    a = a.reshape(n, -1)
    if a.shape[1] < width:
        raise ValueError(f"{what}: expected (N, >={width}), got {a.shape}")
    return a


def as_vector(x: ArrayLike | None, n: int, what: str, fill: float = 0.0) -> F64:
    """(n,) float64 of ``x`` (``fill`` when None); ValueError naming ``what``."""
    if x is None:
        return np.full(n, fill)
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape[0] != n:
        raise ValueError(f"{what}: expected ({n},), got {a.shape}")
    return a


@dataclass
class KittiGT:
    """One frame of KITTI ground truth (DontCare rows included).

    names: (M,) str, KITTI types ("Car", "Van", "DontCare", ...).
    boxes2d: (M, 4) float ``[x1, y1, x2, y2]`` image pixels.
    boxes: (M, 7) float LiDAR boxes (values of DontCare rows are never used).
    truncated: (M,) float in [0, 1]; occluded: (M,) int 0..3.
    alpha: (M,) observation angle (radians, label column 4) for AOS, or None.
    """

    names: Any
    boxes2d: Any
    boxes: Any = None
    truncated: Any = None
    occluded: Any = None
    alpha: Any = None

    def __post_init__(self) -> None:
        self.names = as_names(self.names)
        m = len(self.names)
        self.boxes2d = as_rows(self.boxes2d, m, 4, "boxes2d")
        self.boxes = as_rows(self.boxes, m, 7, "boxes")
        self.truncated = as_vector(self.truncated, m, "truncated")
        self.occluded = as_vector(self.occluded, m, "occluded")
        self.alpha = None if self.alpha is None else as_vector(self.alpha, m, "alpha")


@dataclass
class KittiDet:
    """One frame of KITTI-style detections.

    names: (N,) str; boxes2d: (N, 4) pixels; boxes: (N, 7) LiDAR boxes; scores: (N,) float;
    alpha: (N,) observation angle (radians) for AOS, or None (-10 in a result file: none).
    """

    names: Any
    boxes2d: Any
    boxes: Any = None
    scores: Any = None
    alpha: Any = None

    def __post_init__(self) -> None:
        self.names = as_names(self.names)
        n = len(self.names)
        self.boxes2d = as_rows(self.boxes2d, n, 4, "boxes2d")
        self.boxes = as_rows(self.boxes, n, 7, "boxes")
        self.scores = as_vector(self.scores, n, "scores")
        self.alpha = None if self.alpha is None else as_vector(self.alpha, n, "alpha")


def _velocity(x: ArrayLike | None, n: int) -> F64 | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    if a.size != 2 * n:
        raise ValueError(f"velocity: expected ({n}, 2) m/s, got shape {a.shape}")
    return a.reshape(n, 2)


def _attributes(x: ArrayLike, n: int) -> NDArray[np.str_]:
    a = as_names(x)
    if len(a) != n:
        raise ValueError(f"attributes: expected {n} names, got {len(a)}")
    return a


@dataclass
class GTBoxes:
    """One frame of 3D ground truth (nuScenes-style).

    names: (M,) str class names; boxes: (M, >=7) LiDAR/ego boxes (extra columns ignored).
    num_pts: (M,) int points inside each box, or None (unknown: nothing is dropped).
    ego_dist: (M,) float metres from the ego vehicle, or None (``hypot(x, y)`` of the box).
    velocity: (M, 2) float ``(vx, vy)`` m/s in the boxes' frame (NaN: unknown), or None.
    attributes: (M,) str nuScenes attribute names (``""``: none), or None.
    """

    names: Any
    boxes: Any
    num_pts: Any = None
    ego_dist: Any = None
    velocity: Any = None
    attributes: Any = None

    def __post_init__(self) -> None:
        self.names = as_names(self.names)
        m = len(self.names)
        self.boxes = as_rows(self.boxes, m, 7, "boxes")
        self.num_pts = None if self.num_pts is None else as_vector(self.num_pts, m, "num_pts")
        self.ego_dist = (
            np.hypot(self.boxes[:, 0], self.boxes[:, 1])
            if self.ego_dist is None
            else as_vector(self.ego_dist, m, "ego_dist")
        )
        self.velocity = _velocity(self.velocity, m)
        self.attributes = None if self.attributes is None else _attributes(self.attributes, m)

    @classmethod
    def from_boxset(cls, gt: BoxSet, num_pts: ArrayLike | None = None) -> GTBoxes:
        """The GT of a `fnp.boxset.BoxSet` (names, boxes), with ``num_pts`` (or None)."""
        return cls(gt.names, gt.boxes, num_pts)


@dataclass
class DetBoxes:
    """One frame of 3D predictions.

    names: (N,) str; boxes: (N, >=7); scores: (N,) float; ego_dist: (N,) metres or None
    (``hypot(x, y)``); velocity: (N, 2) m/s or None; attributes: (N,) str or None.
    """

    names: Any
    boxes: Any
    scores: Any = None
    ego_dist: Any = None
    velocity: Any = None
    attributes: Any = None

    def __post_init__(self) -> None:
        self.names = as_names(self.names)
        n = len(self.names)
        self.boxes = as_rows(self.boxes, n, 7, "boxes")
        self.scores = as_vector(self.scores, n, "scores", fill=1.0)
        self.ego_dist = (
            np.hypot(self.boxes[:, 0], self.boxes[:, 1])
            if self.ego_dist is None
            else as_vector(self.ego_dist, n, "ego_dist")
        )
        self.velocity = _velocity(self.velocity, n)
        self.attributes = None if self.attributes is None else _attributes(self.attributes, n)

    @classmethod
    def from_boxset(cls, preds: BoxSet) -> DetBoxes:
        """The predictions of a `fnp.boxset.BoxSet` (names, boxes, scores; no velocity or
        attributes)."""
        return cls(preds.names, preds.boxes, preds.scores)


def coerce(x: Any, cls: type) -> Any:
    """``x`` if it is a ``cls``, else ``cls(**x)`` for a mapping."""
    if isinstance(x, cls):
        return x
    if isinstance(x, Mapping):
        return cls(**x)
    raise TypeError(f"expected {cls.__name__} or a mapping, got {type(x).__name__}")


def pct(x: float) -> str:
    """A fraction as a 6-wide percentage, ``nan`` for non-finite values."""
    return "   nan" if not np.isfinite(x) else f"{100.0 * x:6.2f}"

