"""Baselines that compete with the Greedy Box Seeker on the same inputs.

`cluster_seek` is the paper's Baseline III, "Top-down Clustering", in its
frustum form (the authors' ``FrustumOV3DET`` / ``FrustumDBSCAN`` heads,
``docs/reference.md`` section 4): per 2D box, cluster the LiDAR points
of its frustum and fit a box to the largest cluster. It takes the same inputs
as `fnp.seek` and returns the same `fnp.SeekResult` (one row per input 2D box,
in input order, ``valid`` and ``reason`` per row), so the two can be evaluated
side by side.

Per 2D box (camera by camera):

1. 2D pre-filters, as in the seeker: boxes with score < ``min_score`` get reason
   "score"; per-camera class-aware 2D NMS (``nms_2d``) gives "removed by NMS".
2. Frustum points: `fnp.crop_frustum` (all depths). None -> "no points".
3. Ground removal (``ground_removal``): one RANSAC plane fitted to the *whole
   sweep* (not per frustum) with an explicit ``numpy.random.Generator(seed)``;
   points within ``ground_threshold`` (0.2 m) of the plane are ground and are
   dropped. No non-ground point left -> "no points".
4. Range gate: points at Euclidean range >= ``max_range`` from the LiDAR origin
   are dropped. None left -> "nothing in range".
5. DBSCAN (``sklearn.cluster.DBSCAN(eps, min_samples)``) on the xyz of what is
   left; the largest cluster (noise excluded) is the object. Every point noise
   -> "no points" (there are no object points to fit).
6. Box fit on the cluster: heading by the minimum-area BEV rectangle over
   ``0 .. 90`` degrees in ``heading_step_deg`` steps (``heading="min_area"``,
   the default) or the first principal axis of the BEV points
   (``heading="pca"``, OV-3DET's ``compute_bbox``); extents and centre from the
   points in that frame; z from the cluster's min / max z. ``dx`` is the longer
   side, the heading is wrapped to ``[0, pi)`` and every extent is at least
   ``min_extent``.
7. Optional IoU gate (``min_iou``): the fitted box's projection ("clip" mode)
   must overlap the 2D box with IoU > ``min_iou``, else "IoU gate". Off by
   default; ``SeekResult.iou`` is filled either way.

Result fields: ``score = cluster size / frustum points`` (ground included),
``density = cluster size / points left after ground removal and range gate``,
``n_points`` = frustum points, ``n_inside`` = cluster size.

scikit-learn is an optional dependency (the ``test`` extra); it is imported
only when `cluster_seek` runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.calib import Calib
from fnp.deps import require
from fnp.geometry import crop_frustum, projected_iou
from fnp.seeker import REASONS, SeekResult, check_inputs, cross_camera_nms, default_anchors, prefilter_2d

__all__ = ["ClusterConfig", "cluster_seek", "fit_box", "ground_plane_ransac"]

_R = {name: i for i, name in enumerate(REASONS)}


@dataclass(frozen=True)
class ClusterConfig:
    """Every knob of the frustum-clustering baseline (`cluster_seek`).

    Attributes:
        eps: DBSCAN neighbourhood radius, metres (0.5 m: about a LiDAR ring's
            spacing at 30-40 m, smaller than the gap between parked cars).
        min_samples: DBSCAN core-point neighbour count (itself included).
        ground_removal: drop the points of one RANSAC ground plane of the sweep.
        ground_threshold: plane inlier distance, metres (0.2 m, FGR's value).
        ransac_iterations: plane hypotheses (3-point samples).
        ransac_max_tilt_deg: hypotheses whose normal is more than this from the
            LiDAR z axis are rejected (walls are not ground).
        ransac_sample: at most this many points (a random subset) score the
            hypotheses; the final inlier test uses every point.
        seed: seed of the ``numpy.random.Generator`` of the RANSAC.
        max_range: points at this Euclidean range from the LiDAR or farther are
            ignored, metres (the seeker's range gate).
        heading: "min_area" (minimum-area BEV rectangle) or "pca".
        heading_step_deg: angular step of the "min_area" search over [0, 90) deg.
        min_extent: floor of every fitted extent, metres (a one-point cluster
            still gives a proper box).
        min_iou: None = no gate; else a fitted box whose projected IoU with its
            2D box is <= this gets reason "IoU gate".
        nms_2d: per-camera class-aware 2D NMS IoU on the input boxes, None = off.
        min_score: 2D score threshold; boxes given without scores count as 1.
        cross_camera_nms: class-aware BEV NMS IoU between boxes found from
            different cameras, None = off (as `fnp.SeekerConfig`).
        classes: class names that integer labels index (the seeker's default
            class order); string labels may be any name.
    """

    eps: float = 0.5
    min_samples: int = 5
    ground_removal: bool = True
    ground_threshold: float = 0.2
    ransac_iterations: int = 100
    ransac_max_tilt_deg: float = 20.0
    ransac_sample: int = 20_000
    seed: int = 0
    max_range: float = 50.0
    heading: Literal["min_area", "pca"] = "min_area"
    heading_step_deg: float = 1.0
    min_extent: float = 0.1
    min_iou: float | None = None
    nms_2d: float | None = 0.4
    min_score: float = 0.45
    cross_camera_nms: float | None = None
    classes: tuple[str, ...] = field(default_factory=lambda: tuple(default_anchors()))

    def __post_init__(self) -> None:
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        if not self.eps > 0:
            raise ValueError(f"eps: expected a positive radius in metres, got {self.eps}")
        if self.min_samples < 1:
            raise ValueError(f"min_samples: expected >= 1, got {self.min_samples}")
        if self.heading not in ("min_area", "pca"):
            raise ValueError(f"heading: expected 'min_area' or 'pca', got {self.heading!r}")
        if not 0 < self.heading_step_deg <= 90:
            raise ValueError(f"heading_step_deg: expected (0, 90], got {self.heading_step_deg}")
        if self.ransac_iterations < 1:
            raise ValueError(f"ransac_iterations: expected >= 1, got {self.ransac_iterations}")
        for name in ("nms_2d", "cross_camera_nms", "min_iou"):
            v = getattr(self, name)
            if v is not None and not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: expected None or an IoU in [0, 1], got {v}")


# ---------------------------------------------------------------------------------------------
# ground


def ground_plane_ransac(
    xyz: ArrayLike,
    threshold: float = 0.2,
    iterations: int = 100,
    max_tilt_deg: float = 20.0,
    sample: int = 20_000,
    rng: np.random.Generator | None = None,
) -> NDArray[np.bool_]:
    """(N, 3+) points -> (N,) bool ground mask of one RANSAC plane.

    Hypotheses are planes through 3 random points whose normal is within
    ``max_tilt_deg`` of +z; each is scored by its inliers (``|distance| <=
    threshold`` m) among at most ``sample`` random points; the best one is refit
    by least squares on its inliers and every point within ``threshold`` of it
    is ground. With no acceptable hypothesis (or fewer than 3 points) nothing is
    ground. ``rng`` defaults to ``np.random.default_rng(0)``.
    """
    p = np.asarray(xyz, dtype=np.float64)[:, :3]
    n = len(p)
    mask = np.zeros(n, dtype=np.bool_)
    if n < 3:
        return mask
    g = rng if rng is not None else np.random.default_rng(0)
    sub = p if n <= sample else p[g.choice(n, sample, replace=False)]
    tri = sub[g.integers(0, len(sub), (iterations, 3))]  # (I, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 1e-9
    normal[ok] /= norm[ok, None]
    ok &= np.abs(normal[:, 2]) >= math.cos(math.radians(max_tilt_deg))
    if not ok.any():
        return mask
    normal, tri = normal[ok], tri[ok]
    offset = -(normal * tri[:, 0]).sum(1)
    counts = (np.abs(sub @ normal.T + offset) <= threshold).sum(0)
    best = int(np.argmax(counts))  # first maximum: deterministic
    inl = np.abs(p @ normal[best] + offset[best]) <= threshold
    if inl.sum() >= 3:  # least-squares refit z = a x + b y + c on the inliers
        q = p[inl]
        a, b, c = np.linalg.lstsq(np.column_stack([q[:, 0], q[:, 1], np.ones(len(q))]), q[:, 2], rcond=None)[
            0
        ]
        nrm = np.array([-a, -b, 1.0]) / math.sqrt(a * a + b * b + 1.0)
        inl = np.abs(p @ nrm - c * nrm[2]) <= threshold
    return np.asarray(inl, dtype=np.bool_)


# ---------------------------------------------------------------------------------------------
# box fit


def fit_box(
    xyz: ArrayLike,
    heading: Literal["min_area", "pca"] = "min_area",
    step_deg: float = 1.0,
    min_extent: float = 0.1,
) -> NDArray[np.float64]:
    """(n >= 1, 3+) cluster points -> (7,) box ``[x, y, z, dx, dy, dz, heading]``.

    "min_area": the heading in ``{0, step, 2 step, ...} < 90`` degrees whose
    BEV rectangle (extents of the points rotated into that frame) has the
    smallest area, first minimum on ties. "pca": the first principal axis of the
    BEV points. Then ``dx >= dy`` (swap and add 90 degrees if needed), heading in
    ``[0, pi)``, extents floored at ``min_extent``; z spans min..max z.
    """
    p = np.asarray(xyz, dtype=np.float64)[:, :3]
    if len(p) == 0:
        raise ValueError("fit_box: expected at least one point, got none")
    xy = p[:, :2]
    mean = xy.mean(0)
    if heading == "pca":
        cov = np.cov((xy - mean).T) if len(xy) > 1 else np.zeros((2, 2))
        w, v = np.linalg.eigh(cov)
        axis = v[:, int(np.argmax(w))]
        theta = math.atan2(axis[1], axis[0])
    else:
        angles = np.radians(np.arange(0.0, 90.0, step_deg))
        c, s = np.cos(angles), np.sin(angles)
        d = xy - mean
        u = d[:, 0:1] * c + d[:, 1:2] * s  # (n, A) along the heading
        w_ = -d[:, 0:1] * s + d[:, 1:2] * c  # across
        area = (u.max(0) - u.min(0)) * (w_.max(0) - w_.min(0))
        theta = float(angles[int(np.argmin(area))])
    c, s = math.cos(theta), math.sin(theta)
    d = xy - mean
    u = d[:, 0] * c + d[:, 1] * s
    w_ = -d[:, 0] * s + d[:, 1] * c
    lu, hu, lw, hw = u.min(), u.max(), w_.min(), w_.max()
    cu, cw = (lu + hu) / 2, (lw + hw) / 2
    cx, cy = mean[0] + cu * c - cw * s, mean[1] + cu * s + cw * c
    dx, dy = hu - lu, hw - lw
    if dy > dx:
        dx, dy, theta = dy, dx, theta + math.pi / 2
    theta = theta % math.pi
    z0, z1 = float(p[:, 2].min()), float(p[:, 2].max())
    return np.array(
        [cx, cy, (z0 + z1) / 2, max(dx, min_extent), max(dy, min_extent),
         max(z1 - z0, min_extent), theta]
    )


# ---------------------------------------------------------------------------------------------
# the baseline


def _names(labels: Sequence[str | int] | NDArray[Any] | None, k: int, cfg: ClusterConfig) -> list[str]:
    if labels is None:
        return ["object"] * k
    labels = list(labels)
    if len(labels) != k:
        raise ValueError(f"labels: expected {k} labels (one per 2D box), got {len(labels)}")
    out = []
    for lab in labels:
        if isinstance(lab, int | np.integer):
            if not 0 <= int(lab) < len(cfg.classes):
                raise ValueError(
                    f"labels: index {lab} out of range for {len(cfg.classes)} classes {list(cfg.classes)}"
                )
            out.append(cfg.classes[int(lab)])
        else:
            out.append(str(lab))
    return out


def cluster_seek(
    points: ArrayLike,
    boxes2d: ArrayLike,
    calib: Calib | Sequence[Calib],
    labels: Sequence[str | int] | NDArray[Any] | None = None,
    scores: ArrayLike | None = None,
    cameras: ArrayLike | None = None,
    config: ClusterConfig | None = None,
) -> SeekResult:
    """Baseline III: one 3D box per 2D box from the largest DBSCAN cluster of
    its frustum (see the module docstring for the steps and reasons).

    Args:
        points: (N, 3+C) LiDAR points, metres.
        boxes2d: (K, 4) ``[x1, y1, x2, y2]`` pixels.
        calib: one `Calib`, or a list of them (a multi-camera rig).
        labels: (K,) class names (any), or indices into ``config.classes``;
            None labels every box ``"object"``.
        scores: (K,) 2D scores; None counts as 1.
        cameras: (K,) camera index of each box (required for a rig of more than
            one camera).
        config: `ClusterConfig`; default ``ClusterConfig()``.

    Returns:
        A `fnp.SeekResult`, one row per input box, in input order.

    Raises:
        fnp.deps.MissingDependency: scikit-learn is not installed (``fnp[baselines]``).
        ValueError: an argument has the wrong shape or value (named).
    """
    DBSCAN = require("sklearn.cluster", "baselines", "fnp.baselines.cluster_seek").DBSCAN

    cfg = config if config is not None else ClusterConfig()
    rig, b2, s2d, cams = check_inputs(boxes2d, calib, scores, cameras)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points: expected shape (N, 3+C), got {pts.shape}")
    if pts.dtype.kind not in "fiu" or not np.isfinite(pts[:, :3]).all():
        raise ValueError("points: expected finite numbers")
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    k = len(b2)
    names = _names(labels, k, cfg)

    # the same 2D filters as the seeker; class ids only need to tell classes apart
    ids: dict[str, int] = {}
    class_ids = [ids.setdefault(n, len(ids)) for n in names]
    reason = prefilter_2d(b2, s2d, cams, class_ids, cfg.min_score, cfg.nms_2d)

    boxes = np.zeros((k, 7), np.float32)
    score = np.zeros(k, np.float32)
    density = np.zeros(k, np.float32)
    iou = np.zeros(k, np.float32)
    n_points = np.zeros(k, np.int64)
    n_inside = np.zeros(k, np.int64)

    run = np.nonzero(reason == 0)[0]
    if len(run):
        if cfg.ground_removal:
            ground = ground_plane_ransac(
                pts, cfg.ground_threshold, cfg.ransac_iterations, cfg.ransac_max_tilt_deg,
                cfg.ransac_sample, np.random.default_rng(cfg.seed),
            )
        else:
            ground = np.zeros(len(pts), np.bool_)
        in_range = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1) < cfg.max_range
        dbscan = DBSCAN(eps=cfg.eps, min_samples=cfg.min_samples)
        for c in np.unique(cams[run]):
            sel = run[cams[run] == c]
            offsets, indices = crop_frustum(pts, b2[sel], rig[int(c)])
            for j, i in enumerate(sel):
                idx = indices[offsets[j] : offsets[j + 1]]
                n_points[i] = len(idx)
                if not len(idx):
                    reason[i] = _R["no points"]
                    continue
                idx = idx[~ground[idx]]
                if not len(idx):
                    reason[i] = _R["no points"]
                    continue
                idx = idx[in_range[idx]]
                if not len(idx):
                    reason[i] = _R["nothing in range"]
                    continue
                lab = dbscan.fit_predict(pts[idx, :3].astype(np.float64))
                ok = lab >= 0
                if not ok.any():
                    reason[i] = _R["no points"]
                    continue
                best = int(np.argmax(np.bincount(lab[ok])))  # largest; lowest id on ties
                member = idx[lab == best]
                boxes[i] = fit_box(pts[member], cfg.heading, cfg.heading_step_deg, cfg.min_extent)
                n_inside[i] = len(member)
                score[i] = len(member) / n_points[i]
                density[i] = len(member) / len(idx)
            done = sel[reason[sel] == 0]
            if len(done):
                iou[done] = projected_iou(boxes[done], b2[done], rig[int(c)])
                if cfg.min_iou is not None:
                    reason[done[iou[done] <= cfg.min_iou]] = _R["IoU gate"]
    else:
        _core.points_in_boxes(pts, np.zeros((0, 7), np.float32))  # validates points

    if cfg.cross_camera_nms is not None:
        cross_camera_nms(boxes, score, cams, names, reason, cfg.cross_camera_nms)
    bad = reason != 0
    boxes[bad] = 0.0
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
        reason=[REASONS[r] for r in reason],
        boxes2d=b2,
    )
