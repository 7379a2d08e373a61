"""Free-space re-check of the seeker's boxes (a prototype stage after `fnp.seek`).

A LiDAR return is evidence that the space on its ray between the sensor and the
return is empty. A candidate box whose solid core is crossed by rays that end
*behind* it cannot be there: the object would have stopped those rays. Returns
in front of a box are no evidence against it (an occluder explains them).

The seeker's oracle (``n / max n + IoU``) has no such term, and its most common
gross error on cars is a box placed metres short of the object, on what lies in
front of it (a kerb, a pole, a bush, the car in front): its projection still
passes the IoU gate and the clutter fills it. `refit` looks again at every box
the seeker found:

1. candidates: the seeker's box; a local grid around it (steps along the
   viewing ray and across it, headings over [0, pi), three scales); and a
   global sweep along the ray through the 2D box centre (front face at every
   ``depth_step`` of the object points' 0-90 % camera-depth window, the
   headings, scale 1), all standing on the ground the seeker found (the
   chosen box's bottom);
2. each candidate is scored ``IoU + (n - free_space_weight * f) / max n``,
   with ``n`` the object points inside (frustum points more than
   ``clearance`` above the ground) and ``f`` the frustum points whose ray from
   the sensor crosses the candidate's *core* and ends beyond it; the IoU gate
   of the seeker applies;
3. the best candidate replaces the seeker's box only if it scores higher and
   is crossed by fewer rays (by at least ``min_fs_drop`` x the seeker box's
   ``n``): the stage acts on evidence against the seeker's box, never on the
   count alone (which prefers the largest box that passes the gate).

The core is the box shrunk on every side by ``max(core_margin, core_fraction
x the side)``: label boxes are loose, and thin or porous objects (pedestrians,
cyclists, whose boxes hold legs, arms and wheels that rays pass between) have
no core, so the stage leaves them as the seeker found them.

All in numpy and fnp's kernels; cost is about a millisecond per box per
thousand candidates x points (a prototype, measured in docs/seeker-fidelity.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fnp import _core
from fnp.calib import Calib
from fnp.seeker import SeekerConfig, SeekResult

__all__ = ["FreeSpaceConfig", "free_space_counts", "refit"]


@dataclass(frozen=True)
class FreeSpaceConfig:
    """Knobs of `refit` (tuned on the synthetic KITTI benchmark, seed 1000).

    Attributes:
        free_space_weight: weight of one crossing ray against one inside point.
        min_fs_drop: the replacement must be crossed by fewer rays than the
            seeker's box by at least this fraction of that box's inside count.
        core_margin, core_fraction: the core is the box shrunk per side by
            ``max(core_margin, core_fraction * side)`` (m, fraction).
        local_steps, local_lateral, headings, scales: the local grid (steps
            along the ray over +-(0.4 l + 0.3) m, across over +-(0.2 l + 0.2) m,
            headings over [0, pi), anchor scales).
        depth_step: global sweep step along the ray (m), at most ``max_depth_steps``.
        depth_quantile: far end of the global sweep (quantile of the object
            points' camera depth).
        clearance: points less than this above the ground are road (m).
        max_points: free-space rays are a random subset of at most this many
            frustum points (weighted back to the full count).
        min_iou: IoU gate on the candidates' projection.
        rerank_top: None = free space on every candidate; k = only on the seeker's
            box and the k best candidates by ``IoU + n / max n`` (the others
            cannot win), which is what makes the stage cheap.
        rescore: replace ``SeekResult.score`` of every re-checked box by its
            score here (the oracle's terms with the free-space penalty), so that
            boxes crossed by rays rank lower.
        seed: seed of the subset's `numpy.random.Generator`.
    """

    free_space_weight: float = 2.0
    min_fs_drop: float = 0.01
    core_margin: float = 0.4
    core_fraction: float = 0.25
    local_steps: int = 7
    local_lateral: int = 3
    headings: int = 12
    scales: tuple[float, ...] = (0.957, 1.0, 1.1)
    depth_step: float = 0.3
    max_depth_steps: int = 80
    depth_quantile: float = 0.9
    clearance: float = 0.2
    max_points: int = 128
    min_iou: float = 0.3
    rerank_top: int | None = 64
    rescore: bool = False
    seed: int = 0


def _box_frame(pts: NDArray[np.float64], boxes: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """(N, 3) points, (M, 7) boxes -> u, v, w (M, N) in each box's frame, and the
    sensor (the LiDAR origin) in each box's frame: su, sv, sw (M, 1)."""
    cos, sin = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    dx = pts[None, :, 0] - boxes[:, 0:1]
    dy = pts[None, :, 1] - boxes[:, 1:2]
    u = dx * cos + dy * sin
    v = -dx * sin + dy * cos
    w = pts[None, :, 2] - boxes[:, 2:3]
    su = -boxes[:, 0:1] * cos - boxes[:, 1:2] * sin
    sv = boxes[:, 0:1] * sin - boxes[:, 1:2] * cos
    return u, v, w, su, sv, -boxes[:, 2:3]


def free_space_counts(points: NDArray[np.float64], boxes: NDArray[np.float64], margin: float = 0.3,
                      fraction: float = 0.25) -> NDArray[np.int64]:
    """(M,) how many of the (N, 3) points lie on a ray from the LiDAR origin that
    crosses box m's core and ends beyond it (the core: the box shrunk per side by
    ``max(margin, fraction * side)``; a box with no core counts 0)."""
    m = len(boxes)
    if m == 0 or len(points) == 0:
        return np.zeros(m, np.int64)
    u, v, w, su, sv, sw = _box_frame(points, boxes)
    half = [np.maximum(boxes[:, k:k + 1] / 2 - np.maximum(margin, fraction * boxes[:, k:k + 1]), 0.0)
            for k in (3, 4, 5)]
    t_in = np.zeros_like(u)
    t_out = np.ones_like(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        for o, e, h in ((su, u, half[0]), (sv, v, half[1]), (sw, w, half[2])):
            d = e - o
            t1 = (-h - o) / d
            t2 = (h - o) / d
            par = np.abs(d) < 1e-12
            inside = np.abs(o) <= h
            lo = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            hi = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            t_in = np.maximum(t_in, lo)
            t_out = np.minimum(t_out, hi)
    # a core thinner than a millimetre is float noise of a side equal to twice the margin
    has_core = (half[0] > 1e-3) & (half[1] > 1e-3) & (half[2] > 1e-3)
    through = (t_in < t_out) & (t_out < 1.0 - 1e-6) & has_core
    return through.sum(axis=1).astype(np.int64)


def _unproject(calib: Calib, u: float, v: float, d: NDArray[np.float64]) -> NDArray[np.float64]:
    """(D,) camera depths at pixel (u, v) -> (D, 3) LiDAR points."""
    m = calib.lidar_to_image
    rhs = np.stack([d * u, d * v, d], -1) - m[:, 3]
    return np.asarray(np.linalg.solve(m[:, :3], rhs.T).T, dtype=np.float64)


def _local(b0: NDArray[np.float64], anchor: Sequence[float], cfg: FreeSpaceConfig) -> NDArray[np.float64]:
    r = math.hypot(b0[0], b0[1])
    ux, uy = b0[0] / r, b0[1] / r
    length = float(anchor[0])
    dr = np.linspace(-1, 1, cfg.local_steps) * (0.4 * length + 0.3)
    dt = np.linspace(-1, 1, cfg.local_lateral) * (0.2 * length + 0.2)
    hs = (b0[6] + np.arange(cfg.headings) * math.pi / cfg.headings) % math.pi
    gz = b0[2] - b0[5] / 2
    s, a, t, h = np.meshgrid(np.asarray(cfg.scales), dr, dt, hs, indexing="ij")
    s, a, t, h = s.ravel(), a.ravel(), t.ravel(), h.ravel()
    dims = np.asarray(anchor, np.float64)[None] * s[:, None]
    return np.stack([b0[0] + a * ux - t * uy, b0[1] + a * uy + t * ux, gz + dims[:, 2] / 2,
                     dims[:, 0], dims[:, 1], dims[:, 2], h], 1)


def _sweep(depths: NDArray[np.float64], box2d: NDArray[np.float64], calib: Calib,
           anchor: Sequence[float], gz: float, cfg: FreeSpaceConfig) -> NDArray[np.float64]:
    if len(depths) == 0:
        return np.zeros((0, 7))
    lo = max(float(np.quantile(depths, 0.0)), 1.0)
    hi = max(float(np.quantile(depths, cfg.depth_quantile)), lo + 0.01)
    n = int(min(cfg.max_depth_steps, max(2, math.ceil((hi - lo) / cfg.depth_step) + 1)))
    ds = np.linspace(lo, hi, n)
    front = _unproject(calib, 0.5 * (box2d[0] + box2d[2]), 0.5 * (box2d[1] + box2d[3]), ds)
    r = np.hypot(front[:, 0], front[:, 1])
    ux, uy = (front[:, 0] / r)[:, None], (front[:, 1] / r)[:, None]
    hs = (np.arange(cfg.headings) * math.pi / cfg.headings)[None]
    dims = np.asarray(anchor, np.float64)
    a = hs - np.arctan2(uy, ux)
    # the front face at the sample depth: the centre half the box's extent along the ray behind it
    ext = 0.5 * (np.abs(dims[0] * np.cos(a)) + np.abs(dims[1] * np.sin(a)))
    cx, cy = front[:, 0:1] + ext * ux, front[:, 1:2] + ext * uy
    k = cx.size
    return np.stack([cx.ravel(), cy.ravel(), np.full(k, gz + dims[2] / 2), np.full(k, dims[0]),
                     np.full(k, dims[1]), np.full(k, dims[2]), np.broadcast_to(hs, cx.shape).ravel()], 1)


def refit_one(points: NDArray[np.float32], box2d: NDArray[np.float64], calib: Calib,
              b0: NDArray[np.float64], anchor: Sequence[float], cfg: FreeSpaceConfig,
              rng: np.random.Generator, projection: str = "clip"
              ) -> tuple[NDArray[np.float64], float, bool, float | None]:
    """One box: (7,) the box to keep, its projected IoU, whether it was replaced, and
    its score with the free-space term (None where the box could not be re-checked)."""
    w2, h2 = box2d[2] - box2d[0], box2d[3] - box2d[1]
    rects2 = np.array([box2d, [box2d[0] - 0.1 * w2, box2d[1] - 0.1 * h2, box2d[2] + 0.1 * w2,
                               box2d[3] + 0.1 * h2]], np.float32)
    off, idx = _core.crop_frustum(points, rects2, calib.lidar_to_image, calib.width, calib.height, 1e-5)
    gz = b0[2] - b0[5] / 2
    inner = np.asarray(points[idx[off[0]:off[1]], :3], np.float64)
    obj = inner[inner[:, 2] > gz + cfg.clearance]
    rays = np.asarray(points[idx[off[1]:off[2]], :3], np.float64)
    if len(obj) < 3 or len(rays) == 0:
        return b0, 0.0, False, None
    depths = _core.project_points(obj, calib.lidar_to_image)[:, 2].astype(np.float64)
    cands = np.vstack([b0[None], _local(b0, anchor, cfg), _sweep(depths, box2d, calib, anchor, gz, cfg)])
    c32 = cands.astype(np.float32)
    rects, vis = _core.project_boxes(c32, calib.lidar_to_image, calib.width, calib.height, projection, 0.1)
    rects[~vis] = (0.0, 0.0, 1.0, 1.0)  # invisible: any valid rectangle, IoU zeroed below
    iou = _core.iou_2d_pairs(rects, np.repeat(box2d[None].astype(np.float32), len(cands), 0)) * vis
    n = _core.points_in_boxes(obj.astype(np.float32), c32, 0.0).astype(np.float64)
    weight = 1.0
    if len(rays) > cfg.max_points:
        weight = len(rays) / cfg.max_points
        rays = rays[rng.choice(len(rays), cfg.max_points, replace=False)]
    base = np.where(iou > cfg.min_iou, iou + n / max(n.max(), 1e-6), -np.inf)
    f = np.full(len(cands), np.inf)
    if cfg.rerank_top is None:
        top = np.arange(len(cands))
    else:
        top = np.union1d([0], np.argsort(-base, kind="stable")[: cfg.rerank_top])
    f[top] = free_space_counts(rays, cands[top], cfg.core_margin, cfg.core_fraction) * weight
    score = np.where(np.isfinite(f), base - cfg.free_space_weight * f / max(n.max(), 1e-6), -np.inf)
    i = int(np.argmax(score))
    better = np.isfinite(score[i]) and score[i] > score[0] and f[i] < f[0] - cfg.min_fs_drop * max(n[0], 1.0)
    if not better:
        return b0, float(iou[0]), False, float(score[0]) if np.isfinite(score[0]) else None
    return cands[i], float(iou[i]), True, float(score[i])


def refit(result: SeekResult, points: NDArray[np.float32], calib: Calib | Sequence[Calib],
          config: SeekerConfig, cfg: FreeSpaceConfig | None = None) -> SeekResult:
    """Re-check, in place, every valid box of ``result`` (from ``fnp.seek(points, ...,
    calib, config=config)``) against free space; returns ``result``. Replaced boxes
    get their new projected IoU in ``result.iou``; ``score`` stays the oracle's unless
    ``cfg.rescore``."""
    fcfg = cfg if cfg is not None else FreeSpaceConfig()
    rig = [calib] if isinstance(calib, Calib) else list(calib)
    pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float32)
    rng = np.random.default_rng(fcfg.seed)
    for i in np.nonzero(result.valid)[0]:
        cam = rig[int(result.cameras[i])]
        b, iou, changed, sc = refit_one(pts, result.boxes2d[i].astype(np.float64), cam,
                                    result.boxes[i].astype(np.float64), config.anchors[result.labels[i]],
                                    fcfg, rng, config.projection)
        if changed:
            result.boxes[i] = b.astype(np.float32)
            result.iou[i] = iou
        if fcfg.rescore and sc is not None:
            result.score[i] = sc
    return result
