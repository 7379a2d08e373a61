"""The plain numpy greedy box seeker of docs/performance.md section 3.2 (`seek_frame_numpy`).

Per 2D box: frustum crop, depth window from the ``lq`` / ``uq`` quantiles clipped to
[min_depth, max_dist], frustum corners clamped per axis to the points' bounding box,
``k_d`` centres from the near to the far face, ``k_o`` headings x ``k_s`` scales of the
class anchor, each box moved so that its soft-min front point lies on its centre, range
gate, projected-IoU gate (> min_cam_iou), density = count / max count, argmax of
``dns_w * density + iou_w * IoU``. No 2D NMS, no score threshold, no refinement: the
authors' algorithm (docs/reference.md sections 1-2) on a finer default grid (600
candidates). `fnp.seek` must pick the same box (tests/test_seek_parity.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels import (
    F32,
    boxes_to_corners,
    frustum_crop_numpy,
    iou2d_paired_numpy,
    points_in_boxes_count_numpy,
)
from .workloads import Frame


@dataclass(frozen=True)
class SeekParams:
    """The reference seeker's grid, gates and weights (docs/performance.md section 3.2).

    The defaults are the benchmark grid: 10 depths x 5 scales x 12 headings = 600
    candidates per frustum. The authors' own configuration is 6 x 1 x 10 with the
    heading grid's end point included (docs/reference.md section 1.3), which this
    grid (end point excluded) cannot express exactly.
    """

    k_d: int = 10            # depth steps along the 2D box's centre ray
    k_s: int = 5             # size scales of the class anchor
    k_o: int = 12            # orientations in [0, pi) (endpoint excluded)
    lq: float = 0.0          # lower depth quantile of frustum points
    uq: float = 0.25         # upper depth quantile
    size_min: float = 0.957
    size_max: float = 1.2
    min_cam_iou: float = 0.3  # candidates with projected IoU <= this dropped
    iou_w: float = 1.0
    dns_w: float = 1.0
    min_depth: float = 2.0
    max_dist: float = 50.0
    clamp_to_points: bool = True  # clamp frustum corners to the points' AABB
    margin: float = 1e-2     # point-in-box x/y margin (z has none)


def fnp_knobs(sp: SeekParams) -> dict:
    """``sp`` as fnp's seeker knobs (`fnp.SeekerConfig` / `fnp._core.SeekParams` names):
    the same grid, gates and weights, the authors' clamped projection and mid-frustum
    height, and none of fnp's own steps (refinement, free-space re-ranking, the sweep's
    ground plane, re-centring, the fitting stage, the height term, exclusive returns, the
    box's bottom and height from the 2D box's edges, one box for two views), which
    this seeker does not have. The one
    translation the parity tests and benchmarks share."""
    return dict(
        depth_steps=sp.k_d,
        scales=tuple(np.linspace(sp.size_min, sp.size_max, sp.k_s)),
        headings=tuple(np.linspace(0.0, np.pi, sp.k_o, endpoint=False)),
        depth_quantiles=(sp.lq, sp.uq),
        depth_range=(sp.min_depth, sp.max_dist),
        max_range=sp.max_dist,
        min_iou=sp.min_cam_iou,
        density_weight=sp.dns_w,
        iou_weight=sp.iou_w,
        clamp_to_points=sp.clamp_to_points,
        inside_margin=sp.margin,
        front_temperature=1.0,
        projection="clamp",
        height_mode="frustum",
        ground_plane=False,
        refine=False,
        free_space_weight=0.0,
        recenter=False,
        fit=False,
        density_pseudo_count=0.0,
        height_weight=0.0,
        exclusive_returns=False,
        ground_sigma=0.0,
        two_views=False,
        pinhole_window=False,
        grow_cluster=False,
    )


def _base_boxes(anchor, sp: SeekParams):
    """(k_o*k_s, 7) boxes at the origin, orientation-major."""
    scales = np.linspace(sp.size_min, sp.size_max, sp.k_s)
    yaws = np.linspace(0.0, np.pi, sp.k_o, endpoint=False)
    out = np.zeros((sp.k_o, sp.k_s, 7), F32)
    out[..., 3:6] = anchor[None, None, :] * scales[None, :, None]
    out[..., 6] = yaws[:, None]
    return out.reshape(-1, 7)


def seek_candidates(fr: Frame, bi: int, pts_xyz, depths, sp: SeekParams):
    """Enumerate the k_d*k_s*k_o candidates of frustum bi.  Returns
    (boxes (K,7) f32, corners (K,8,3) f32, valid (K,) bool) or None."""
    if len(depths) == 0:
        return None
    cam = fr.cams[fr.box_cam[bi]]
    x1, y1, x2, y2 = fr.boxes2d[bi].astype(np.float64)
    d_lo = max(float(np.quantile(depths, sp.lq)), sp.min_depth)
    d_hi = min(float(np.quantile(depths, sp.uq)), sp.max_dist)
    uu = np.array([x2, x2, x1, x1, x2, x2, x1, x1])
    vv = np.array([y2, y1, y1, y2, y2, y1, y1, y2])
    dd = np.array([d_lo] * 4 + [d_hi] * 4)
    frust = cam.unproject(uu, vv, dd)                          # (8, 3)
    if sp.clamp_to_points:
        lo = np.maximum(pts_xyz.min(0), frust.min(0))
        hi = np.minimum(pts_xyz.max(0), frust.max(0))
        frust = np.minimum(np.maximum(frust, lo), hi)
    near, far = frust[:4].mean(0), frust[4:].mean(0)
    t = np.linspace(0.0, 1.0, sp.k_d)
    centres = (near[None] + (far - near)[None] * t[:, None]).astype(F32)  # (k_d, 3)
    base = _base_boxes(fr.anchors[fr.box_cls[bi]], sp)         # (k_o*k_s, 7)
    boxes = np.repeat(base[None], sp.k_d, axis=0)              # (k_d, ko*ks, 7)
    boxes[..., 0:3] += centres[:, None, :]
    boxes = boxes.reshape(-1, 7)
    corners = boxes_to_corners(boxes).astype(F32)              # (K, 8, 3)
    # move each box back so that its (soft-min) front lies on the centre ray
    nrm = np.linalg.norm(corners, axis=2)
    w = np.exp(-(nrm - nrm.min(1, keepdims=True)))
    w /= w.sum(1, keepdims=True)
    front = (w[..., None] * corners).sum(1)
    shift = boxes[:, 0:3] - front
    boxes[:, 0:3] += shift
    corners += shift[:, None, :]
    valid = np.linalg.norm(front, axis=1) < sp.max_dist
    return boxes, corners, valid


def seek_frame_numpy(fr: Frame, sp: SeekParams = SeekParams(), count_fn=None, crop=None):
    """Naive greedy seek for every 2D box of the frame.  count_fn(pts, boxes)
    -> counts may be swapped (e.g. a compiled op); default numpy.
    Returns list of (best_box (7,) or None, best_score)."""
    count_fn = count_fn or points_in_boxes_count_numpy
    crop = crop if crop is not None else frustum_crop_numpy(
        fr.points, fr.cams, fr.boxes2d, fr.box_cam)
    results = []
    for bi in range(len(fr.boxes2d)):
        idx, dep = crop[bi]
        pts = fr.points[idx]
        cand = seek_candidates(fr, bi, pts, dep, sp)
        if cand is None:
            results.append((None, -np.inf))
            continue
        boxes, corners, valid = cand
        cam = fr.cams[fr.box_cam[bi]]
        P = cam.P.astype(F32)
        uvw = corners[valid] @ P[:, :3].T + P[:, 3]
        wz = np.clip(uvw[..., 2], 1e-5, 1e5)
        u = np.clip(uvw[..., 0] / wz, 0, cam.width)
        v = np.clip(uvw[..., 1] / wz, 0, cam.height)
        rect = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], 1)
        iou = iou2d_paired_numpy(rect, fr.boxes2d[bi][None])
        keep = iou > sp.min_cam_iou
        if not keep.any():
            results.append((None, -np.inf))
            continue
        cb = boxes[valid][keep]
        counts = np.asarray(count_fn(pts, cb), np.float64)
        score = sp.dns_w * counts / (counts.max() + 1e-8) + sp.iou_w * iou[keep]
        k = int(np.argmax(score))
        results.append((cb[k], float(score[k])))
    return results


# --------------------------------------------------------------------------
# torch references (optional; own code)
