"""Baseline IV, bottom-up: FGR (Wei et al., "FGR: Frustum-Aware Geometric
Reasoning for Weakly Supervised 3D Vehicle Detection", ICRA 2021).

`fgr_seek` takes the inputs of `fnp.seek` and returns the same `fnp.SeekResult`
(one row per input 2D box, in input order). The geometry runs in the Rust core
(`fnp._core.fgr`, rust/fgr.rs: frustums of a camera in parallel with the other
cameras, boxes in parallel, the GIL released). Per frame:

1. 2D pre-filters, as in the seeker: score < ``min_score`` gives "score",
   per-camera class-aware 2D NMS (``nms_2d``) "removed by NMS" (the FnP
   authors' FGR port: score >= 0.1, NMS 0.4).
2. Ground: RANSAC planes through 3 points of the lowest quarter of the sweep,
   5 rounds of 100 hypotheses, inliers within 0.2 m of each round's best plane
   (normal within acos 0.9 of up) are ground.
3. Region growing, per camera near to far (median camera depth of the
   frustum's points): from the frustum's non-ground points through the
   camera's non-ground points, at thresholds 0.1 ... 0.7 m; a region whose
   share of frustum points drops below 0.8 while growing is abandoned; the
   largest segment wins and is claimed (later frustums cannot use it). A box
   at the image border (truncated) is regrown through the whole sweep.
4. Box: the bird's-eye-view rectangle whose 10 %-shrunk core holds the fewest
   segment points (0-90 degrees in 0.5 degree steps), noisy points on the key
   vertex's sides deleted until the key vertex stops moving; height from the 2D
   box's top and bottom rows at the key vertex (truncated: the segment's top
   and the ground); the key vertex's edges extended to the frustum's sides,
   or set from the height by the anchor ratios where an edge runs along a side;
   the size prior (the authors' car ranges, scaled by the class anchor).

Reasons beyond `fnp.seeker.REASONS`: `fnp._core.FGR_REASONS` ("too few
points", "no segment", "segment too large", "height prior", "size prior",
"key vertex"). Result fields: ``score = n_inside / n_points`` (the segment's
share of the frustum points; FGR itself gives no score, the FnP authors' port
writes 1.0), ``density = n_inside / non-ground frustum points``, ``iou`` the
projected box's IoU with its 2D box, ``quality`` = ``iou``.

docs/fgr.md cites the authors' code and defaults and lists where this
port deviates from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.calib import Calib
from fnp.detections import ImageDetections, seek_inputs
from fnp.geometry import projected_iou
from fnp.seeker import (
    REASONS,
    SeekResult,
    _labels,
    check_inputs,
    cross_camera_nms,
    default_anchors,
    prefilter_2d,
)

__all__ = ["FGRConfig", "FGR_REASONS", "fgr_seek"]

#: every reason an `fgr_seek` row can give: `fnp.seeker.REASONS`, then FGR's own
FGR_REASONS: tuple[str, ...] = tuple(REASONS) + tuple(r for r in _core.FGR_REASONS if r not in REASONS)
# FGR's reason code (rust/fgr.rs) -> index into FGR_REASONS
_FROM_CORE = np.array([FGR_REASONS.index(r) for r in _core.FGR_REASONS], np.uint8)

_D = _core.fgr_defaults()


def _d(name: str) -> Any:
    return _D[name]


@dataclass(frozen=True)
class FGRConfig:
    """Every knob of FGR (`fgr_seek`), with the authors' defaults
    (weiyithu/FGR@3f794fe ``configs/config.yaml`` and the constants of
    ``save_region_grow_result.py`` / ``detect.py``; the names in brackets).

    Attributes:
        ground_threshold: RANSAC inlier distance, m (0.2, the value
            ``save_region_grow_result.py`` passes; ``THRESH_RANSAC`` 0.15 is unused there).
        ground_rounds: RANSAC rounds (5); each round's best plane marks its inliers.
        ground_iterations: plane hypotheses per round (100).
        ground_low_share: hypotheses come from this lowest share of the points (0.25).
        ground_min_cos: |cos| between a plane's normal and up must exceed this (0.9).
        seed: seed of the RANSAC's random draws (Rust splitmix64).
        min_frustum_points: frustums with fewer points are not lifted (30: the FnP
            authors' port; FGR counts the points inside the *ground-truth* box).
        grow_step: region growing thresholds are ``grow_step * (j + 1)`` m (0.1) ...
        grow_steps: ... for ``j < grow_steps`` (``THRESH_SEG_MAX`` 7).
        grow_ratio: ``REGION_GROWTH_RATIO`` (0.8).
        truncate_margin: a 2D box within this many px of the image border is
            truncated (2: ``check_truncate``).
        max_segment_points: segments with more points are skipped (4000).
        rect_shrink: ``RECT_SHRINK_THRESHOLD`` (0.1).
        angle_step_deg: step of the rectangle search over [0, 90] degrees (0.5).
        cut_rate_max, cut_rate_max_2, cut_rate_min: ``CUT_RATE_MAX`` (0.007),
            ``CUT_RATE_MAX_2`` (0.005), ``CUT_RATE_MIN`` (0.01).
        min_points: ``THRESH_MIN_POINTS_AFTER_DELETING`` (10), also the least
            points of a segment.
        delete_per_round: ``DELETE_TIMES_EVERY_EPOCH`` (2).
        key_vertex_move: ``KEY_VERTEX_MOVE_DIST_THRESH`` (0.001 m^2).
        flip_thresh: ``FINAL_POINT_FLIP_THRESH`` (-0.0001).
        anchor_fit_deg: ``ANCHOR_FIT_DEGREE_THRESH`` (10 degrees).
        height_length_rate, height_width_rate, length_width_boundary:
            ``HEIGHT_LENGTH_RATE``, ``HEIGHT_WIDTH_RATE``, ``LENGTH_WIDTH_BOUNDARY``
            for a car of ``reference_size``.
        height_range, length_range, width_range: (low, high) m for a car of
            ``reference_size`` (``MIN/MAX_HEIGHT_NORMAL`` 1-2, ``MIN/MAX_LENGTH``
            3-5, ``MIN/MAX_WIDTH`` 1.2-2.2). A class of anchor ``a`` gets each
            size knob times ``a / reference_size`` (FGR is for cars only).
        truncated_bottom, truncated_top: a truncated box's bottom / top, m below
            the camera (``MIN/MAX_TOP_TRUNCATE`` 0-5, ``MIN/MAX_BOT_TRUNCATE`` -5-5).
        reference_size: (l, w, h) of the car the size knobs are for (KITTI's Car anchor).
        nms_2d: per-camera class-aware 2D NMS IoU, None = off (0.4, the FnP port).
        min_score: 2D score threshold (0.1, the FnP port).
        cross_camera_nms: class-aware BEV NMS IoU between boxes of different
            cameras, None = off (as `fnp.SeekerConfig`).
        anchors: class -> (l, w, h) m: the classes labels may name (the seeker's
            table by default) and the size each class's priors scale to.
    """

    ground_threshold: float = _d("ground_threshold")
    ground_rounds: int = _d("ground_rounds")
    ground_iterations: int = _d("ground_iterations")
    ground_low_share: float = _d("ground_low_share")
    ground_min_cos: float = _d("ground_min_cos")
    seed: int = _d("seed")
    min_frustum_points: int = _d("min_frustum_points")
    grow_step: float = _d("grow_step")
    grow_steps: int = _d("grow_steps")
    grow_ratio: float = _d("grow_ratio")
    truncate_margin: float = _d("truncate_margin")
    max_segment_points: int = _d("max_segment_points")
    rect_shrink: float = _d("rect_shrink")
    angle_step_deg: float = _d("angle_step_deg")
    cut_rate_max: float = _d("cut_rate_max")
    cut_rate_max_2: float = _d("cut_rate_max_2")
    cut_rate_min: float = _d("cut_rate_min")
    min_points: int = _d("min_points")
    delete_per_round: int = _d("delete_per_round")
    key_vertex_move: float = _d("key_vertex_move")
    flip_thresh: float = _d("flip_thresh")
    anchor_fit_deg: float = _d("anchor_fit_deg")
    height_length_rate: float = _d("height_length_rate")
    height_width_rate: float = _d("height_width_rate")
    length_width_boundary: float = _d("length_width_boundary")
    height_range: tuple[float, float] = _d("height_range")
    length_range: tuple[float, float] = _d("length_range")
    width_range: tuple[float, float] = _d("width_range")
    truncated_bottom: tuple[float, float] = _d("truncated_bottom")
    truncated_top: tuple[float, float] = _d("truncated_top")
    reference_size: tuple[float, float, float] = tuple(_d("reference_size"))  # type: ignore[assignment]
    nms_2d: float | None = 0.4
    min_score: float = 0.1
    cross_camera_nms: float | None = None
    anchors: dict[str, tuple[float, float, float]] = field(default_factory=default_anchors)

    def __post_init__(self) -> None:
        # the core's own checks, once, here: a bad knob is a ValueError naming it
        _core.fgr_check(self.knobs())
        for name in ("nms_2d", "cross_camera_nms"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: expected None or an IoU in [0, 1], got {v!r}")
        if not (isinstance(self.min_score, int | float) and np.isfinite(self.min_score)):
            raise ValueError(f"min_score: expected a finite number, got {self.min_score!r}")
        anchors = {}
        for name, size in dict(self.anchors).items():
            s = tuple(float(v) for v in size)
            if len(s) != 3 or not all(np.isfinite(v) and v > 0 for v in s):
                raise ValueError(f"anchors[{name!r}]: expected 3 sizes (l, w, h) > 0 m, got {size}")
            if max(s) > _core.MAX_ANCHOR_SIZE:
                raise ValueError(
                    f"anchors[{name!r}]: expected sizes of at most {_core.MAX_ANCHOR_SIZE:g} m, got {size}"
                )
            anchors[str(name)] = s
        if not anchors:
            raise ValueError("anchors: expected at least one class, got none")
        object.__setattr__(self, "anchors", anchors)

    @property
    def classes(self) -> list[str]:
        return list(self.anchors)

    def knobs(self) -> dict[str, object]:
        """The core's knobs (`fnp._core.fgr_defaults` names them)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in _D}


def fgr_seek(
    points: ArrayLike,
    boxes2d: ArrayLike,
    calib: Calib | Sequence[Calib],
    labels: Sequence[str | int] | NDArray[Any] | None = None,
    scores: ArrayLike | None = None,
    cameras: ArrayLike | None = None,
    config: FGRConfig | None = None,
) -> SeekResult:
    """Baseline IV: one 3D box per 2D box by FGR (see the module docstring).

    Args:
        points: (N, 3+C) LiDAR points, metres.
        boxes2d: (K, 4) ``[x1, y1, x2, y2]`` pixels; or one frame's detections
            (`fnp.detections.ImageDetections` or ``{camera: ImageDetections}``),
            as `fnp.seek` takes them.
        calib: one `Calib`, or a list of them (a multi-camera rig).
        labels: (K,) class names of ``config.anchors``, or indices into ``config.classes``.
        scores: (K,) 2D scores; None counts as 1.
        cameras: (K,) camera index of each box (required for a rig of more than one camera).
        config: `FGRConfig`; default ``FGRConfig()``.

    Returns:
        A `fnp.SeekResult`, one row per input box, in input order; ``reason`` is
        one of `FGR_REASONS`.

    Raises:
        ValueError: an argument has the wrong shape or value (named, with the
            messages of `fnp.seek`).
    """
    cfg = config if config is not None else FGRConfig()
    if isinstance(boxes2d, ImageDetections | dict):
        if labels is not None or scores is not None or cameras is not None:
            raise ValueError("labels, scores, cameras: leave them out, the detections carry them")
        d = seek_inputs(boxes2d, calib)
        boxes2d, calib = d["boxes2d"], d["calib"]
        labels, scores, cameras = d["labels"], d["scores"], d["cameras"]
    rig, b2, s2d, cams = check_inputs(boxes2d, calib, scores, cameras)
    k = len(b2)
    names = _labels(labels, k, cfg)
    reason = prefilter_2d(b2, s2d, cams, [cfg.classes.index(n) for n in names], cfg.min_score, cfg.nms_2d)

    boxes = np.zeros((k, 7), np.float32)
    n_points = np.zeros(k, np.int64)
    n_inside = np.zeros(k, np.int64)
    n_free = np.zeros(k, np.int64)
    iou = np.zeros(k, np.float32)
    run = np.nonzero(reason == 0)[0]
    if len(run):
        anchors = np.array([cfg.anchors[names[i]] for i in run], np.float32).reshape(len(run), 3)
        out = _core.fgr(
            points,
            b2[run],
            cams[run],
            anchors,
            np.stack([c.lidar_to_image for c in rig]),
            np.array([[c.width, c.height] for c in rig], np.float64),
            cfg.knobs(),
        )
        boxes[run] = out.boxes
        n_points[run] = out.n_points
        n_inside[run] = out.n_inside
        n_free[run] = out.n_free
        reason[run] = _FROM_CORE[out.reason]
        for c in np.unique(cams[run]):
            done = run[(cams[run] == c) & (reason[run] == 0)]
            if len(done):
                iou[done] = projected_iou(boxes[done], b2[done], rig[int(c)])
    else:
        _core.points_in_boxes(points, np.zeros((0, 7), np.float32))  # the points are checked all the same
    ok = reason == 0
    score = np.where(ok, n_inside / np.maximum(n_points, 1), 0.0).astype(np.float32)
    density = np.where(ok, n_inside / np.maximum(n_free, 1), 0.0).astype(np.float32)
    if cfg.cross_camera_nms is not None:
        cross_camera_nms(boxes, score, cams, names, reason, cfg.cross_camera_nms)
    bad = reason != 0
    boxes[bad] = 0.0
    score[bad] = 0.0
    density[bad] = 0.0
    iou[bad] = 0.0
    return SeekResult(
        boxes=boxes,
        valid=~bad,
        score=score,
        density=density,
        iou=iou,
        n_points=n_points,
        n_inside=n_inside,
        labels=names,
        scores2d=s2d,
        cameras=cams,
        reason=[FGR_REASONS[r] for r in reason],
        boxes2d=b2,
    )
