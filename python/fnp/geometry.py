"""The camera-facing kernels with a `Calib` argument.

Thin wrappers: each passes ``calib.lidar_to_image`` and the image size to the
Rust kernel of the same name in `fnp._core`. Shapes and rules are documented
there and in ``_core.pyi``; see the package docstring for the conventions.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.calib import Calib

__all__ = ["crop_frustum", "project_boxes", "project_points", "projected_iou"]


def _check_calib(calib: object) -> Calib:
    if not isinstance(calib, Calib):
        raise ValueError(f"calib: expected an fnp.Calib, got {type(calib).__name__}")
    return calib


def project_points(points: ArrayLike, calib: Calib) -> NDArray[np.float32]:
    """(N, 3+C) LiDAR points -> (N, 3) float32 ``(u, v, depth)``.

    ``depth`` is the camera-frame z in metres; u = v = NaN where depth <= 0.
    """
    c = _check_calib(calib)
    return _core.project_points(points, c.lidar_to_image)


def project_boxes(
    boxes: ArrayLike,
    calib: Calib,
    mode: Literal["clip", "clamp"] = "clip",
    near: float = 0.1,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """(M, 7) boxes -> ``rects`` (M, 4) ``[x1, y1, x2, y2]`` px and ``visible`` (M,).

    ``mode="clip"`` clips each box at the plane ``depth = near`` (m) before
    projecting, so a box partly behind the camera is not inflated, then clips
    the rectangle to the image. ``mode="clamp"`` is the authors' variant (corner
    depth clamped to 1e-5, corners clamped to the image). Invisible boxes get
    an all-zero rectangle.
    """
    c = _check_calib(calib)
    return _core.project_boxes(boxes, c.lidar_to_image, c.width, c.height, mode, near)


def projected_iou(boxes: ArrayLike, boxes2d: ArrayLike, calib: Calib) -> NDArray[np.float32]:
    """(M, 7) boxes, (M, 4) their 2D boxes -> (M,) float32 IoU of each box's ``clip``
    projection (`project_boxes`) with its own 2D box; 0 where the box does not project."""
    rects, visible = project_boxes(boxes, calib, mode="clip")
    return np.where(visible, _core.iou_2d_pairs(rects, boxes2d), 0.0).astype(np.float32)


def crop_frustum(
    points: ArrayLike, boxes2d: ArrayLike, calib: Calib, near: float = 1e-5
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(N, 3+C) points, (K, 4) 2D boxes -> CSR ``(offsets (K+1,), indices)``.

    Box k's frustum points are ``indices[offsets[k]:offsets[k+1]]`` (ascending
    row indices into ``points``): depth > ``near``, on the image, and
    ``x1 <= u < x2``, ``y1 <= v < y2``. All depths are kept.
    """
    c = _check_calib(calib)
    return _core.crop_frustum(points, boxes2d, c.lidar_to_image, c.width, c.height, near)
