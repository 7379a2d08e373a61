"""Box-array helpers shared by the bank, the label merge and the simulators.

Boxes are (M, 7) ``[x, y, z, dx, dy, dz, heading]`` (LiDAR frame, m, rad; see
the package docstring). The kernels themselves live in `fnp._core`; these are
the small conversions several modules need around them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core

__all__ = ["as_boxes", "iou_bev_matrix", "nonempty", "require_finite"]


def as_boxes(x: ArrayLike | None, name: str = "boxes", finite: bool = False) -> NDArray[np.float64]:
    """``x`` as an (M, 7) float64 array; None or an empty array gives (0, 7).

    A single (7,) box becomes (1, 7). Raises `ValueError` naming ``name`` for any
    other shape and for non-numeric, bool or complex input (which numpy would
    otherwise cast silently); with ``finite``, also naming the first row that
    holds a NaN or inf.
    """
    if x is None:
        return np.zeros((0, 7))
    a = np.asarray(x)
    if a.size == 0:
        return np.zeros((0, 7))
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
    if a.ndim == 1 and a.shape[0] == 7:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 7:
        raise ValueError(f"{name}: expected shape (M, 7) or (7,), got {a.shape}")
    b = a.astype(np.float64, copy=False)
    if finite:
        bad = ~np.isfinite(b).all(axis=1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{name}: row {row} is not finite: {b[row].tolist()}")
    return b


def iou_bev_matrix(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float32]:
    """(Ma, 7), (Mb, 7) boxes -> (Ma, Mb) float32 rotated BEV IoU (`fnp.iou_bev`).

    The shape is (Ma, Mb) also when either side is empty, so callers can reduce
    over either axis. Every size must be > 0 (the kernel's rule; filter with
    `nonempty` first).
    """
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]), dtype=np.float32)
    return _core.iou_bev(a, b)


def nonempty(boxes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(M, 7) boxes -> (M,) bool: every size dx, dy, dz > 0 (a box with any size <= 0
    or NaN holds no points and has no IoU)."""
    return np.asarray((boxes[:, 3:6] > 0).all(axis=1))


def require_finite(name: str, a: NDArray[Any], what: str = "") -> None:
    """ValueError naming ``name`` and the first row of ``a`` with a NaN or inf.

    A NaN score compares false with everything, so one NaN in a full queue is
    never the "weakest" and never replaced: it must not get in at all.
    """
    bad = ~np.isfinite(a)
    if bad.any():
        if a.ndim == 0:
            raise ValueError(f"{name}: expected a finite number{what}, got {a[()]}")
        row = int(np.flatnonzero(bad.reshape(a.shape[0], -1).any(axis=1))[0])
        got = a[row].tolist() if a.ndim > 1 else a[row].item()
        raise ValueError(f"{name}: row {row} is not finite{what}: {got}")
